"""The public sets with ground truth, with sensor-like noise added: how MODAR's noise adaptation
holds on frames it did not render.

Run:  python tests/benchmarks/public/bench_noise.py [--sets stone backgammon] [--levels 1.4 2.7]
                                                     [--seed 7] [--write]

Each set's frames (8-bit) get white Gaussian noise of each level (gray levels; 0 = as laid out),
rounded and clipped, the same noisy frames for every method. Methods: ``adapted`` — MODAR's
default as ``modar depth`` runs it (its energy's pre-smoothing set from the first frame's noise,
:func:`modar.method.for_frame`); ``fixed`` — the default with no adaptation; ``widened`` — the
rule it replaced (the energy window × noise / reference, at most 8 px); ``sml`` — the SML anchor
of ``bench_public``. Scores as ``bench_public`` (plane spacings, 100 % fill). ``--write``
regenerates ``tests/benchmarks/RESULTS-noise.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from bench_public import anchor_depth, load_sets, machine_note, modar_depth, score  # noqa: E402

from modar.focus import noise_sigma, to_gray  # noqa: E402
from modar.method import NOISE_REF_GRAY, PRESETS, Method  # noqa: E402
from modar.stack import FocalStack  # noqa: E402

RESULTS = HERE.parent / "RESULTS-noise.md"
METHODS = ("adapted", "fixed", "widened", "sml")


def widened(noise_gray: float) -> Method:
    """The default with the rule used until 2026-12-22: the window grown with the noise."""
    d = PRESETS["default"]
    w = min(8.0, d.measure.window_sigma_px * max(1.0, noise_gray / NOISE_REF_GRAY))
    return d.replace(measure__window_sigma_px=round(w, 2), measure__noise_adaptive=False)


def noisy_stack(stack: FocalStack, level: float, rng: np.random.Generator) -> FocalStack:
    """``stack``'s frames with white Gaussian noise of ``level`` gray levels (8-bit frames)."""
    images = []
    for i, img in enumerate(stack.iter_images()):
        if img.dtype != np.uint8:
            raise ValueError(f"frame {i}: bench_noise adds noise to 8-bit frames, got {img.dtype}")
        if level > 0:
            img = np.clip(np.rint(img + rng.normal(0.0, level, img.shape)), 0, 255).astype(np.uint8)
        images.append(img)
    return FocalStack.from_arrays(images, settings=list(stack.distances_mm))


def run(names: list[str], levels: list[float], seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    rows = []
    for s in load_sets(names=names):
        if s.gt_index is None:
            raise ValueError(f"{s.name}: no ground truth to score against")
        for level in levels:
            st = noisy_stack(s.stack, level, rng)
            noise = float(noise_sigma(to_gray(st.image(0))))
            fns = {
                "adapted": lambda st: modar_depth(st, "default"),
                "fixed": lambda st: modar_depth(
                    st, PRESETS["default"].replace(measure__noise_adaptive=False)
                ),
                "widened": lambda st, n=noise: modar_depth(st, widened(n)),
                "sml": lambda st: anchor_depth(st, "sml"),
            }
            row = {"set": s.name, "added": level, "noise": noise}
            for name in METHODS:
                row[name] = score(s.to_index(fns[name](st)), s.gt_index)
            rows.append(row)
            print(format_row(row), flush=True)
    return rows


def format_row(row: dict) -> str:
    cells = [
        f"{row[m]['mae']:.3f} / {row[m]['median']:.3f} / {row[m]['bad1']:.3f}" for m in METHODS
    ]
    return f"| {row['set']} | {row['added']:g} | {row['noise']:.2f} | " + " | ".join(cells) + " |"


def table(rows: list[dict]) -> str:
    head = "| set | noise added | noise measured | " + " | ".join(METHODS) + " |"
    rule = "|---|---:|---:|" + "---:|" * len(METHODS)
    return "\n".join([head, rule, *(format_row(r) for r in rows)])


def write_results(rows: list[dict], argv: list[str], total_s: float) -> None:
    text = "\n".join(
        [
            "# Noise adaptation on public frames",
            "",
            f"Produced by `python tests/benchmarks/public/bench_noise.py {' '.join(argv)}` in "
            f"{total_s:.0f} s on {machine_note()}.",
            "",
            "White Gaussian noise added to the laid-out frames (gray levels; *noise measured* is "
            "`modar.focus.noise_sigma` of the first noisy frame, what the adaptation sees; the "
            f"reference is {NOISE_REF_GRAY} gray levels). Each cell: MAE / median |error| / bad-1 "
            "in plane spacings, 100 % fill. `adapted`: MODAR's default (pre-smoothing from the "
            "noise); `fixed`: no adaptation; `widened`: the window × noise / reference, the rule "
            "until 2026-12-22; `sml`: SML 9×9 + Gaussian interpolation.",
            "",
            table(rows),
            "",
        ]
    )
    tmp = RESULTS.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(RESULTS)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sets", nargs="+", default=["stone", "backgammon"])
    p.add_argument("--levels", nargs="+", type=float, default=[0.0, 1.4, 2.7])
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--write", action="store_true")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    rows = run(args.sets, args.levels, args.seed)
    if args.write:
        write_results(rows, argv, time.perf_counter() - t0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
