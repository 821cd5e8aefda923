"""Ablation of MODAR's default on the public development suite: one stage changed at a time.

    python tests/benchmarks/public/ablation.py [--cache DIR] [--write]

Every row is the default with one choice replaced (a config field, or — for choices that are
module constants, not knobs — the constant patched for that run only), scored as
``bench_public.py`` scores: MAE / median / bad-1 in plane spacings on the sets with ground truth,
plane RMS of the pcb's barcode card, and the time of the whole call. A stage stays in the
library only if removing it costs on this suite. ``--write`` regenerates
``tests/benchmarks/RESULTS-ablation.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_public import load_sets, machine_note, modar_depth, score  # noqa: E402
from scoring import plane_rms  # noqa: E402

import modar.stages as stages  # noqa: E402
from modar.method import PRESETS  # noqa: E402

RESULTS = HERE.parent / "RESULTS-ablation.md"
D = PRESETS["default"]


@contextlib.contextmanager
def patched(obj: Any, name: str, value: Any) -> Iterator[None]:
    old = getattr(obj, name)
    setattr(obj, name, value)
    try:
        yield
    finally:
        setattr(obj, name, old)


def _gray_guide(image: np.ndarray) -> np.ndarray:
    import cv2

    g = (
        stages.guide_8bit.__wrapped__(image)
        if hasattr(stages.guide_8bit, "__wrapped__")
        else _GUIDE(image)
    )
    return cv2.cvtColor(g, cv2.COLOR_RGB2GRAY) if g.ndim == 3 else g


_GUIDE = stages.guide_8bit

#: name → (what changes, method, patches [(object, attribute, value)]).
VARIANTS: dict[str, tuple[str, Any, list[tuple[Any, str, Any]]]] = {
    "default": ("—", D, []),
    "thesis": ("Algorithm 1 as the thesis ran it", PRESETS["thesis"], []),
    "fast": ("the fast preset (3-point Gaussian, no fill)", PRESETS["fast"], []),
    "measure: thesis |LoG|": (
        "per-pixel |LoG(1.5)| instead of the Laplacian energy",
        D.replace(measure__kind="log", measure__sigma_px=1.5),
        [],
    ),
    "measure: window 1.0 px": (
        "energy window sigma 1.0 px",
        D.replace(measure__window_sigma_px=1.0),
        [],
    ),
    "measure: window 1.75 px": (
        "energy window sigma 1.75 px (the default until 2026-12-22)",
        D.replace(measure__window_sigma_px=1.75),
        [],
    ),
    "measure: window 3.0 px": (
        "energy window sigma 3.0 px",
        D.replace(measure__window_sigma_px=3.0),
        [],
    ),
    "peak: winning plane": ("no sub-plane fit", D.replace(peak__model="none"), []),
    "peak: 3-point Gaussian": ("Nayar's 3-point Gaussian", D.replace(peak__model="gauss3"), []),
    "peak: fixed ±5 planes": (
        "log-parabola over all ±5 planes (no main-lobe selection)",
        D,
        [(stages, "LOBE_FLOOR", 0.0)],
    ),
    "peak: lobe above 1/2": (
        "main lobe = planes above half the peak",
        D,
        [(stages, "LOBE_FLOOR", 0.5)],
    ),
    "fill: none": (
        "no colour-weighted median (every pixel measured, raw)",
        D.replace(fill__kind="none"),
        [],
    ),
    "fill: full resolution": (
        "the median on the full grid",
        D.replace(fill__downscale=1, fill__max_grid_px=None),
        [],
    ),
    "fill: gray guide": (
        "the median weighted by luma, not colour",
        D,
        [(stages, "guide_8bit", _gray_guide)],
    ),
    "surface: off": (
        "no surface fit (the median's map as it is)",
        D.replace(surface__size_px=0),
        [],
    ),
    "surface: 11 px": ("the surface fit over 11 px", D.replace(surface__size_px=11), []),
    "surface: 21 px": ("the surface fit over 21 px", D.replace(surface__size_px=21), []),
    "surface: within 1 plane": (
        "the fit taken within 1 plane of the map (not 0.5)",
        D.replace(surface__max_change_planes=1.0),
        [],
    ),
    "surface: unbounded": (
        "the fit taken everywhere (no bound: it smooths across steps)",
        D.replace(surface__max_change_planes=1e9),
        [],
    ),
    "select: peak ≥ 3 dB": (
        "pixels below 3 dB over their curve's mean refilled",
        D.replace(select__min_peak_db=3.0),
        [],
    ),
}


#: Tried on this suite while the default was chosen and dropped, with the figures that dropped them
#: (MAE in planes, stone / backgammon, and the pcb card's plane RMS; the stone of these early runs
#: was laid out at 500² where marked, the default of the time in brackets).
DROPPED = [
    "Measured only where the composite has an edge (|∇(G_s ∗ luma)| ≥ τ gray levels a pixel, s 1 / 2 "
    "px, τ 0.5–8), then the same fill and surface fit: the pcb card 1.737 -> 1.74–1.80, and 1.66 / "
    "1.17 only at 28 / 14 % measured, where the stone goes 0.379 -> 0.88 / 3.79 and backgammon "
    "2.488 -> 12.4 / 12.9; at τ 0.5, s 1 backgammon already 2.534. The renders' surfaces have "
    "gradients under a gray level a pixel, and on the card even the bar edges' own peaks are right "
    "for only two thirds of them (67 % within half a plane of the card's frame). Dropped.",
    "Rejecting pixels under k × the floor of their winning frame (the q-th percentile of that frame's "
    "energy over the image, every 4th pixel), then the same fill and surface fit. In the pcb card's "
    "bars the defocused frames carry the camera's grain (median RMS Laplacian 2.0–3.0 gray levels in "
    "frames 0–5) and the card's own frame 2.7–2.8 away from the bar edges: the interiors have no "
    "focus signal. q 10 / 30 / 50, k 2–16: the card 1.737 -> 1.51 (q 50, k 8; 52 % measured) and "
    "0.73 (q 50, k 16; 33 %), but backgammon 2.488 -> 4.05 / 4.18; where backgammon holds (q 10, "
    "k ≤ 4; q 30, k 2) the card stays at 1.74–1.76. The stone keeps 0.376–0.380 down to 31 % "
    "measured. Dropped.",
    "The surface fit (modar.surface) as a full quadratic (6 terms, solved per pixel) instead of the "
    "separable biquadratic, 11 px, within 0.5 plane: stone 0.378 / backgammon 2.485 / stone-shipped "
    "0.436 / pcb card 1.737 against 0.377 / 2.487 / 0.436 / 1.736, at many times the cost: dropped. "
    "Re-weighted by each pixel's residual to a first fit (IRLS, τ 0.5 / 1 plane) instead of the bound: "
    "backgammon 2.483 -> 2.58–3.08 (the comb's teeth smoothed into the far plane): dropped.",
    "Cost-volume filtering (Hosni et al. 2013): the energy volume filtered slice by slice with a guided "
    "filter guided by the composite, r 2–8 px, eps 25–2500: stone (500²) 0.506–0.986, backgammon 3.65–5.98 "
    "(unfiltered 0.517 / 3.77). Self-guided per frame: 0.597–0.960 / 3.99–5.22.",
    "Confidence-weighted global smoothing instead of the median (OpenCV's fast global smoother as "
    "normalised convolution, confidence = peak over mean or the fit's curvature, λ 10–1000): stone (500²) "
    "0.458–1.93, backgammon 3.52–5.02 (median: 0.451 / 1.81).",
    "A confidence threshold before the median (the 5th–30th percentile of peak-over-mean): backgammon "
    "1.74 -> 1.82–2.17 (thin teeth have weak peaks); kept as the viewer's threshold, 0 by default.",
    "Rejecting pixels far below their neighbourhood's strongest response (R 8–32 px, 10–20 dB): "
    "backgammon 2.84 -> 3.02–3.54, pcb card 1.87 -> 1.83–1.89.",
    "Two scales (a coarse energy, σ 8/16/32 px; reject or replace the fine estimate where it is weaker): "
    "pcb card 1.83 -> 0.83 at best (σ 32, replace) but backgammon 2.66 -> 6.05 and stone 0.382 -> 0.407; "
    "with a −3 dB margin pcb 1.38, backgammon 3.45.",
    "Pre-smoothing before the Laplacian, 0.7 / 1.0 / 1.5 px: stone 0.372 / 0.390 / 0.490, backgammon "
    "3.40 / 3.98 / 4.96, pcb card 1.87 / 1.80 / 1.52.",
    "The fit's width from each pixel's 3-point curvature (±c·σ, c 1–3) instead of the main lobe: "
    "backgammon 2.87–3.18 (lobe 2.84); weights (f/f_max)^p within the lobe, p = 1: stone 0.389 vs 0.391 "
    "at 1.5 px, backgammon alike, the bundled demo worse (0.415 vs 0.390): unweighted kept.",
    "The coarse median back by bilinear interpolation: stone 0.376, backgammon 2.81 (nearest: 0.382 / "
    "2.66); keeping a measured pixel close to any of its four coarse neighbours: backgammon 3.02.",
    "The measure on unrounded float luma instead of 8-bit luma: backgammon 2.659 vs 2.666, the demo "
    "0.306 both, at 12 more bytes a pixel: dropped.",
    "The old default (Tenengrad over a 15 px window, wide fits, reliability in dB, FGS fill, step "
    "sharpening, blended composite): stone 0.529, backgammon 5.50 (RESULTS-public.md before this pipeline).",
    "Fewer neighbour planes kept by the sweep (k = 4 / 3 instead of 5; the window 1.75 px then): "
    "backgammon 2.683 / 2.768, bad-1 0.172 / 0.212 (k = 5: 2.666, 0.140): k stays 5.",
    "A narrower energy window than 1.5 px, 1.33 / 1.25 px: stone 0.387 / 0.391 (past 0.9 × SML's "
    "0.429 = 0.386), backgammon 2.333 / 2.294, pcb card 1.724 / 1.71 (1.75 px: 0.382 / 2.666 / 1.788; "
    "1.5 px, chosen: 0.384 / 2.481 / 1.750).",
    "The barcode card, diagnosed (default, 1.75 px): 55 % of the card's pixels peak more than one plane "
    "from the card's plane, and their winning energy is only ~4 dB (median) below the correct pixels' "
    "(−9.9 against −6.0 dB under the strongest response within 32 px; peak over mean 3.7 against 4.7 "
    "dB): no threshold on either separates them. Rejecting pixels more than 10–20 dB under the "
    "strongest within 16–32 px, then the same fill: card 1.786 / 1.716 / 1.752 (R16/10 dB, R32/10 dB, "
    "R32/20 dB) against 1.788: dropped.",
    "The energy window widened with the noise (window × noise / 0.6 gray levels, at most 8 px; the rule "
    "until 2026-12-22), replaced by a pre-smoothing that holds the noise's energy at the reference level: "
    "with 1.4 / 2.7 gray levels of noise added (bench_noise.py) stone 0.411 / 0.508 and backgammon "
    "3.48 / 5.35, worse than no adaptation (0.413 / 0.510, 2.52 / 3.46); the pre-smoothing 0.372 / 0.382, "
    "2.63 / 2.91. vdff-sim (noise 4.4, no ground truth) odd/even 0.410 -> 0.474: the 8 px window it "
    "had smoothed, which that score rewards.",
    "Rejecting pixels whose focus curve has a second peak within the ±5 kept planes (a dip of b dB, "
    "then a rise to within a dB of the winner: the bleed beside an edge is two-sided), then the same "
    "fill; a/b 3/3, 6/3, 6/6, 10/3 dB: stone 0.383 -> 0.383–0.393 (7–27 % rejected), backgammon "
    "2.480 -> 2.479–2.480 (0.1 %), pcb card 1.749 -> 1.78–1.84; only our renderer's demo gains "
    "(34.7 -> 30.5–33.8 mm): dropped.",
    "The barcode card's wrong pixels (the light bars, winners at frames 0–4 of 7) peak as sharply as "
    "focused texture (3-point curvature of ln energy −2.1 per plane², median) and their winners "
    "scatter over frames 0–3 along one bar: a test rejecting broad peaks would keep them (not run).",
    "The energy window's kernel cut at ±2 sigma (7 taps at 1.5 px, for 1456×1088 streaming "
    "8.48 -> 8.05 ms a frame): stone 0.383 -> 0.385 (0.90 × SML's 0.429, the bar), odd/even worse "
    "on every set (stone 0.799 -> 0.809, backgammon 0.511 -> 0.531, dino 0.359 -> 0.373), against "
    "backgammon 2.480 -> 2.415, pcb card 1.749 -> 1.739, stone-shipped 0.442 -> 0.437: a narrower "
    "window by another name; ±2.5 sigma kept.",
    "Leaving out of the energy window the 3×3 stencils that cross a JPEG 8×8 block boundary "
    "(normalised convolution; pcb only, the one JPEG set): at the boundaries the Laplacian energy is"
    " 3× the blocks' interior in the pcb's defocused frames (1.7× in the sharp one), yet the barcode"
    " card goes 1.749 -> 1.746, odd/even 1.272 -> 1.281. Inside the light bars the defocused frames "
    "still hold 5–10 dB more energy than the sharp frame, whose bars are flat (JPEG codes them by "
    "their DC; its noise estimate there is 0.26 gray levels): the codec's noise around blurred "
    "edges, not the edges' own blur (which, 20 px away, gives ~−16 dB). Dropped.",
    "The circular neighbour window without its ring (a winner that returns after more than k frames "
    "gets no planes before it; 10 bytes a pixel less, the 21-plane pcb run's 232 MiB to about 200): "
    "stone 0.383 -> 0.413 (past 0.9 × SML), stone-shipped 0.442 -> 0.465, backgammon 2.480 -> 2.479,"
    " odd/even stone 0.799 -> 0.885: the stone's second peaks need their planes; the ring stays.",
    "Rejecting bleed by the noise floor (then the same fill): a pixel whose winner is more than one "
    "plane from the winner of the strongest response within R px (its neighbourhood's focused "
    "plane) and whose energy at that plane is under c × 20σ² (the 3×3 Laplacian's energy of "
    "white noise, σ from the first frame): on the barcode card the wrong pixels' median energy at "
    "the card's plane is 1.1× that floor, the right ones' 15×, and with the card's plane known "
    "(an oracle) c = 1 / 2 / 4 takes the card 1.746 -> 1.53 / 1.32 / 0.99. With the neighbourhood's "
    "plane (R 16–32 px, c 1–4): card 1.14–1.79, but stone 0.383 -> 0.384–0.599 and stone-shipped "
    "0.443 -> 0.444–0.653 (a slope's pixels are defocused at their neighbourhood's plane too: 15–25 % "
    "of the stone rejected); also requiring the pixel 6 / 10 / 15 dB under that strongest "
    "response (R 32, c 4): card 1.32 / 1.57 / 1.71, stone 0.529 / 0.449 / 0.390. No setting helps "
    "the card without costing the stone: dropped.",
    "An edge-aware smoothing of the dense map after the median, guided by the composite (MAE / "
    "bad-1): OpenCV's guided filter, r 1 / 2 px, eps 10: stone 0.383 -> 0.376 / 0.378, "
    "stone-shipped 0.443 -> 0.434 / 0.434, card 1.746 -> 1.69 / 1.64, but backgammon 2.482 / 0.134 "
    "-> 2.525 / 0.182 and 2.588 / 0.218 (the comb's teeth smoothed into the far plane; r 4–8 worse "
    "still); a joint bilateral filter (5 px, sigma colour 10, space 2): stone 0.376, stone-shipped "
    "0.434, card 1.70, backgammon 2.486 / 0.149. A second edge-aware stage beside the median, for "
    "2 % on the stone and 11 % more of backgammon's pixels off by a plane: dropped.",
    "The stone, diagnosed (errors less the −0.33-plane offset of its truth): the default's MAE "
    "0.174 against SML's 0.199, but SML is the more precise in the bulk (median 0.080 against "
    "0.089, 90th percentile 0.235 against 0.289) and the default wins on the tail (99th percentile "
    "1.5 against 1.8 planes): its 1.5 px window is noisier than a 9×9 one, the median removes the "
    "outliers. Keeping more of the measured values beside the median (keep_planes 0 / 0.15 / 0.3 / "
    "0.5 / 1.0): stone 0.396 / 0.391 / 0.387 / 0.383 / 0.380, backgammon 2.472 / 2.473 / 2.477 / "
    "2.482 / 2.489, card 1.73 / 1.73 / 1.73 / 1.75 / 1.80; the median's radius 4 / 7 / 11 / 15 px: "
    "stone 0.406 / 0.383 / 0.401 / 0.440, backgammon 2.73 / 2.48 / 2.77 / 2.95: 0.5 and 7 stay.",
]


def run_variant(sets: list, method: Any, patches: list) -> dict[str, Any]:
    row: dict[str, Any] = {}
    with contextlib.ExitStack() as stack:
        for obj, name, value in patches:
            stack.enter_context(patched(obj, name, value))
        for s in sets:
            t0 = time.perf_counter()
            est = s.to_index(modar_depth(s.stack, method))
            row[f"{s.name}:time"] = time.perf_counter() - t0
            if s.gt_index is not None:
                sc = score(est, s.gt_index)
                row.update({f"{s.name}:{k}": sc[k] for k in ("mae", "median", "bad1", "fill")})
            for mask in s.regions.values():
                row[f"{s.name}:plane"] = plane_rms(est, mask)["rms"]
    return row


def table(rows: dict[str, dict[str, Any]], sets: list) -> str:
    cols = []
    for s in sets:
        if s.gt_index is not None:
            cols += [
                (f"{s.name} MAE", f"{s.name}:mae", "{:.3f}"),
                (f"{s.name} med", f"{s.name}:median", "{:.3f}"),
                (f"{s.name} bad-1", f"{s.name}:bad1", "{:.3f}"),
            ]
        if s.regions:
            cols.append((f"{s.name} plane RMS", f"{s.name}:plane", "{:.2f}"))
    cols += [("time (s, all sets)", "time", "{:.1f}")]
    out = [
        "| variant | change | " + " | ".join(c[0] for c in cols) + " |",
        "|---|---|" + "---:|" * len(cols),
    ]
    for name, row in rows.items():
        row["time"] = sum(v for k, v in row.items() if k.endswith(":time"))
        cells = [c[2].format(row[c[1]]) if row.get(c[1]) is not None else "—" for c in cols]
        out.append(f"| {name} | {VARIANTS[name][0]} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cache", help="laid-out sets (default as bench_public.py)")
    p.add_argument("--sets", nargs="+", default=["stone", "backgammon", "pcb"])
    p.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    p.add_argument("--write", action="store_true", help=f"regenerate {RESULTS.name}")
    args = p.parse_args(argv)
    sets = load_sets(args.cache, args.sets)
    t0 = time.perf_counter()
    rows: dict[str, dict[str, Any]] = {}
    for name in args.variants:
        print(f"  {name} …", file=sys.stderr, flush=True)
        _, method, patches = VARIANTS[name]
        rows[name] = run_variant(sets, method, patches)
    text = table(rows, sets)
    print(text)
    if args.write:
        RESULTS.write_text(
            "\n".join(
                [
                    f"# Ablation of the default on the public development suite ({datetime.date.today().isoformat()})",
                    "",
                    f"`python tests/benchmarks/public/ablation.py --write` in {time.perf_counter() - t0:.0f} s on "
                    f"{machine_note()}. Each row is MODAR's default with one choice changed; scores as in "
                    "RESULTS-public.md (plane spacings; the stone's truth carries a constant −0.33-plane offset, so "
                    "compare its rows by their differences).",
                    "",
                    text,
                    "",
                    "## Tried and dropped",
                    "",
                    *[f"* {d}" for d in DROPPED],
                    "",
                ]
            )
            + "\n"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
