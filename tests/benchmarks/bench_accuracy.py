"""Accuracy and speed of MODAR's depth methods; writes tests/benchmarks/RESULTS-accuracy.md.

Run:  python tests/benchmarks/bench_accuracy.py [--seeds 0 1] [--quick] [--out tests/benchmarks/RESULTS-accuracy.md]

Sections (each also available on its own with --only):

* accuracy — ``modar.bench`` on the simulated scenes (textured surfaces, occlusion edges,
  low texture, specular highlights, the thesis' room) × sweeps (even 24 planes, planned 2 per
  depth of field) × renderers (optical PSF, point-sampled disk) × noise (low, nominal, high)
  × seeds, plus the bundled demo stack; every method of ``modar.methods.METHODS``;
* measures — the focus measures in the default pipeline, by noise level (Pertuz et al.'s
  question: Laplacian family vs statistics);
* speed — streaming ms/frame (measure + running best + statistics), composite blending and
  refinement at 728×544 on ONE core, medians of repeats, ratios to the thesis method measured
  in the same run;
* composite — the all-in-focus composite of the real pcb stack (../shared/data/focus-stack-pcb,
  MIT): thesis (per-pixel LoG winner, unregistered) vs registered and blended;
* experiments — the thesis' blur-cells and sharp-frame tables on the bundled photographs.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from modar.bench import EDGE_BAND_PX, BenchCase, format_tables, run, simulated_cases, stack_case, summarise
from modar.methods import METHODS, accumulator, refine

ROOT = Path(__file__).resolve().parents[2]
PCB = ROOT.parent / "shared" / "data" / "focus-stack-pcb"


def section_accuracy(args: argparse.Namespace, lines: list[str]) -> dict:
    methods = list(METHODS)
    cases: list[BenchCase] = [stack_case(ROOT / "assets" / "demo")]
    cases[0].label, cases[0].group = "demo (thesis-scene 728×544, 24 frames)", "stack"
    t0 = time.perf_counter()

    def all_cases():
        yield from cases
        yield from simulated_cases(seeds=args.seeds, quick=args.quick, progress=lambda s: print("  " + s, file=sys.stderr))

    rows = run(all_cases(), methods)
    summary = summarise(rows)
    lines += ["## Accuracy", "",
              f"{len({r['case'] for r in rows})} stacks × {len(methods)} methods ({time.perf_counter() - t0:.0f} s). "
              "Errors in plane spacings are diopter errors over the local spacing of the sweep; `sparse` is the measured "
              "map (NaN where unreliable), `dense` the filled one. ms/frame is the streaming part at the case's size "
              "(the 728×544 figures are in *Speed*).", ""]
    lines.append(format_tables(summary))
    # The target: textured surfaces, dense, by renderer / sweep / noise.
    tex = [r for r in rows if r["group"] == "textured" and r["method"] in ("thesis", "default")]
    if tex:
        lines += ["### textured surfaces by renderer, sweep and noise (MAE in plane spacings)", "",
                  "`dense, surface` leaves out the edge band (pixels within "
                  f"{EDGE_BAND_PX} px of a depth step of the ground truth: the `steps` scene's three steps).", "",
                  "| renderer | sweep | noise | thesis (sparse) | default (sparse) | default (dense) | dense, surface | dense fill |",
                  "|---|---|---|---|---|---|---|---|"]
        keys = sorted({(r["renderer"], r["sweep"], r["noise"]) for r in tex},
                      key=lambda k: (k[0], k[1], ["low", "nominal", "high", "none"].index(k[2])))
        for k in keys:
            sel = lambda m, o, key="mae_planes": [r[key] for r in tex if (r["renderer"], r["sweep"], r["noise"]) == k and r["method"] == m and r["output"] == o]  # noqa: E731
            fill = [r["fill"] for r in tex if (r["renderer"], r["sweep"], r["noise"]) == k and r["method"] == "default" and r["output"] == "dense"]
            lines.append(f"| {k[0]} | {k[1]} | {k[2]} | {np.mean(sel('thesis', 'sparse')):.3f} | {np.mean(sel('default', 'sparse')):.3f} | "
                         f"{np.mean(sel('default', 'dense')):.3f} | {np.mean(sel('default', 'dense', 'mae_surface_planes')):.3f} | {np.mean(fill):.3f} |")
        lines.append("")
    return {"rows": rows, "summary": summary}


def section_measures(args: argparse.Namespace, lines: list[str]) -> None:
    from modar.measures import MEASURES

    # Every pixel counts (no reliability threshold, no fill), so the measures are compared at
    # equal (full) coverage: a threshold would keep different pixels for each.
    base = METHODS["default"].replace(reliability="none", densify="none", median_planes=0.0, blend_power=0.0, blend_levels=0)
    ms = [base.replace(name=f"{name}", measure=name, sigma=0.0 if name in ("sml", "log", "tenengrad") else None)
          for name in MEASURES]
    ms += [base.replace(name="sml σ=1", measure="sml", sigma=1.0), base.replace(name="log σ=1", measure="log", sigma=1.0)]
    rows = run(simulated_cases(seeds=args.seeds[:1], quick=args.quick, groups=["textured", "edges", "specular"]), ms, outputs=("sparse",))
    lines += ["## Focus measures, by noise level", "",
              "MAE in plane spacings (median |error| in brackets) of every pixel (no reliability threshold, no fill) over "
              f"the textured, edge and specular scenes, both sweeps and renderers, seed {args.seeds[0]}; each measure with "
              "the default window (Gaussian 15 px) and peak fit; σ is the pre-smoothing.", "",
              "| measure | low noise | nominal | high noise |", "|---|---|---|---|"]
    for m in ms:
        cells = []
        m_label = m.name if m.name not in ("sml", "log", "tenengrad") else f"{m.name} σ=0"
        for lv in ("low", "nominal", "high"):
            v = [r for r in rows if r["method"] == m.name and r["noise"] == lv]
            cells.append(f"{np.mean([r['mae_planes'] for r in v]):.3f} ({np.mean([r['median_planes'] for r in v]):.3f})" if v else "—")
        lines.append(f"| {m_label} | " + " | ".join(cells) + " |")
    lines.append("")


def _synth(h: int, w: int, n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur((rng.random((h, w)) * 255).astype(np.uint8), (0, 0), 0.8)
    return [np.dstack([cv2.GaussianBlur(base, (0, 0), 0.3 + 2.0 * abs(i - n / 2) / n)] * 3) for i in range(n)]


def section_speed(args: argparse.Namespace, lines: list[str]) -> None:
    cv2.setNumThreads(1)
    frames = _synth(544, 728, 24)
    dist = [300.0 + 10 * i for i in range(len(frames))]
    dof = 0.139  # half depth of field (dpt) of the 12 mm f/6 lens with 3.45 µm pixels
    lines += ["## Speed (728×544 RGB, 24 frames, OpenCV on one thread)", "",
              f"Medians of {args.repeats} runs; frames in memory (no decoding); neighbours resolved for a sweep of "
              f"{dist[1] - dist[0]:g} mm steps at 300 mm with a half depth of field of {dof} dpt. "
              "*stream* = focus measure + running best + neighbours + statistics (the real-time part), "
              "*blend* = the multi-band composite, *refine* = fit + reliability + outliers + densification of the whole map.", "",
              "| method | neighbours | stream ms/frame | ratio to thesis | measure | select | blend ms/frame | refine ms | of which densify ms |",
              "|---|---|---|---|---|---|---|---|---|"]
    base = None
    todo = [(name, METHODS[name]) for name in METHODS]
    # The depth alone: the blended composite off (its cache traffic slows the running best too).
    todo.insert(2, ("default, winners' composite", METHODS["default"].replace(blend_power=0.0, blend_levels=0)))
    for name, m in todo:
        runs = []
        for rep in range(args.repeats + 1):  # the first run warms up (allocation, caches) and is dropped
            acc = accumulator(m, distances_mm=dist, dof_half_dpt=dof)
            for f, d in zip(frames, dist):
                acc.add(f, d)
            t = acc._timings
            if rep:
                runs.append((t["measure_s"] / len(frames), t["select_s"] / len(frames), t.get("blend_s", 0.0) / len(frames)))
        meas = statistics.median(r[0] for r in runs) * 1e3
        sel = statistics.median(r[1] for r in runs) * 1e3
        bl = statistics.median(r[2] for r in runs) * 1e3
        st = acc.state()
        ref = []
        for _ in range(3):
            st.__dict__.pop("_refine_cache", None)  # time the fit too, not just a cache hit
            st.__dict__.pop("_finalize_cache", None)
            r = refine(st, m)
            ref.append((r.timings_s["refine_s"], r.timings_s["densify_s"]))
        stream = meas + sel
        base = stream if name == "thesis" else base
        lines.append(f"| {name} | {acc.neighbours} | {stream:.2f} | {stream / base:.2f}× | {meas:.2f} | {sel:.2f} | {bl:.2f} | "
                     f"{1e3 * statistics.median(x[0] for x in ref):.1f} | {1e3 * statistics.median(x[1] for x in ref):.1f} |")
    lines.append("")


def section_composite(args: argparse.Namespace, lines: list[str]) -> None:
    if not PCB.is_dir():
        lines += ["## Composite", "", "(../shared/data/focus-stack-pcb not present: skipped)", ""]
        return
    from modar.composite import all_in_focus, composite_quality
    from modar.focus import LoG
    from modar.register import estimate_ecc, warp_frames

    cv2.setNumThreads(0)
    files = sorted(PCB.glob("pcb_*.jpg"))
    frames = [cv2.resize(cv2.imread(str(f))[:, :, ::-1], (1024, 768), interpolation=cv2.INTER_AREA) for f in files]
    d = [100.0 + 10 * i for i in range(len(frames))]
    reg = estimate_ecc(frames, max_size=640)
    aligned = list(warp_frames(frames, reg))
    m = METHODS["default"]
    dm = m.make_measure()
    cases = [
        ("thesis: per-pixel LoG winner, unregistered", frames, LoG(1.5), None),
        ("per-pixel LoG winner, ECC-registered", aligned, LoG(1.5), None),
        ("default measure, winner, registered", aligned, dm, None),
        ("default measure, blended p=8, one band", aligned, dm, (8.0, 0)),
        ("default measure, blended p=16, one band", aligned, dm, (16.0, 0)),
        (f"default: blended p={m.blend_power:g}, {m.blend_levels} bands", aligned, dm, (m.blend_power, m.blend_levels)),
    ]
    lines += ["## Composite of the real pcb stack (7 × 2048×1536 JPEG, downscaled to 1024×768)", "",
              f"ECC registration (scale + shift, chained, middle frame): scales {', '.join(f'{s:.4f}' for s in reg.scales)}. "
              "*excess*: local RMS gradient (5×5) above the sharpest frame's at that place — seams, ghost edges, speckle "
              "(gray levels/px; 0 is best); *retained*: median ratio of the composite's local gradient to the sharpest "
              "frame's on textured pixels (1 is best).", "",
              "| composite | excess mean | excess p99 | at winner boundaries | retained |", "|---|---|---|---|---|"]
    for label, fr, meas, blend in cases:
        win, bl, idx = all_in_focus(fr, d, meas, blend_power=blend[0] if blend else 1.0, blend_levels=blend[1] if blend else 0)
        comp = bl if blend else win
        q = composite_quality(comp, fr, index=idx)
        lines.append(f"| {label} | {q['excess_mean']:.3f} | {q['excess_p99']:.2f} | {q['boundary_excess_mean']:.3f} | {q['retained_median']:.3f} |")
        if args.png:
            cv2.imwrite(str(Path(args.png) / f"pcb_{label.split(':')[0].replace(' ', '_').replace(',', '')}.png"), comp[:, :, ::-1])
    lines.append("")


def section_experiments(args: argparse.Namespace, lines: list[str]) -> None:
    from modar.experiments import blur_cells, default_metrics, format_accuracy, sharp_frame

    images = ["pcb_pins_512.png", "astronaut_512.png", "camera_512.png"]
    res_w, res_a, res_f = {}, {}, {}
    for name in images:
        img = cv2.imread(str(ROOT / "assets" / "images" / name), cv2.IMREAD_GRAYSCALE)
        res_w[name] = blur_cells(img, epochs=args.epochs, mode="within", metrics=default_metrics())
        res_a[name] = blur_cells(img, epochs=args.epochs, mode="across", metrics=default_metrics())
        sf = sharp_frame(img, epochs=args.epochs, metrics=default_metrics())
        res_f[f"{name} frame"] = {k: v["frame"] for k, v in sf.items()}
        res_f[f"{name} pixels"] = {k: v["pixels"] for k, v in sf.items()}
    lines += ["## The thesis' experiments", "",
              f"`modar experiment blur-cells` ({args.epochs} epochs, 4×4 cells, sigma U(0.5, 3) px): *within* — the "
              "thesis' Table 1, find the sharp cell among an image's cells; *across* — for each cell, find the image in "
              "which it is sharp. Images: pcb_pins_512 (MIT, blurred background), astronaut_512 (public domain, "
              "feature-rich), camera_512 (CC0, mostly blank sky).", "",
              "Within an image:", "", format_accuracy(res_w, columns=images), "",
              "Across images:", "", format_accuracy(res_a, columns=images), "",
              f"`modar experiment sharp-frame` ({args.epochs} epochs, 10 frames, sigma 0.6·(i+1)):", "",
              format_accuracy(res_f, columns=list(res_f)), ""]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--only", nargs="+", choices=["accuracy", "measures", "speed", "composite", "experiments"])
    ap.add_argument("--png", help="folder for the composite PNGs")
    ap.add_argument("--json", type=Path, help="write the accuracy rows as JSON")
    ap.add_argument("--out", type=Path, default=None, help="write the Markdown here")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    lines = [f"# Depth-method benchmark ({time.strftime('%Y-%m-%d')}, OpenCV {cv2.__version__}, numpy {np.__version__})", "",
             "Produced by `python tests/benchmarks/bench_accuracy.py` (`modar bench accuracy` prints the accuracy "
             "tables alone). Methods: " + "; ".join(f"`{k}`" for k in METHODS) + " (see `modar.methods.METHODS`).", ""]
    sections = args.only or ["speed", "accuracy", "measures", "composite", "experiments"]
    acc = None
    for s in sections:
        print(f"[{s}]", file=sys.stderr)
        if s == "accuracy":
            acc = section_accuracy(args, lines)
        else:
            {"measures": section_measures, "speed": section_speed, "composite": section_composite,
             "experiments": section_experiments}[s](args, lines)
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)
    if args.json and acc is not None:
        import json

        args.json.write_text(json.dumps(acc, indent=1, default=lambda o: o.item() if hasattr(o, "item") else str(o)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
