"""The streaming part on one core: ``modar.pipeline.sweep`` in ms per frame, by preset and size.

Run:  python tests/benchmarks/bench_stream.py [--base REV] [--rounds 7] [--write]

The real-time part of depth from focus — each frame's focus measure folded into the running best
and the trackers its preset needs — timed per frame with OpenCV on ONE thread (the issues'
targets are per core: ≤ 3 ms per 728×544 frame, ≤ 8 ms per 1456×1088 frame, the IMX296's
full size at 60 fps). Frames are synthesised in memory (``bench_pipeline.synth_frames``: a
texture blurred by varying amounts), 30 a sweep, so no decoding is timed; the *RGB + noise* rows
add white noise (:data:`NOISE_GRAY`), as a camera's frames have: the default then pre-smooths
them, and the winners of flat pixels jump about the sweep as they do on real stacks. ``default`` is the
preset as ``modar depth`` runs it; ``default + sum`` adds the focus curve's sum the viewer keeps
for its dB threshold.

``--base REV`` also times the ``modar`` package of a git revision (``git archive`` into a
temporary folder, imported as ``modar_base``) in the same process, rounds interleaved, and gives
the ratio base / now. ``--write`` replaces RESULTS-stream.md.
"""

from __future__ import annotations

import argparse
import importlib
import platform
import subprocess
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_pipeline import synth_frames  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
RESULTS = Path(__file__).parent / "RESULTS-stream.md"
SIZES = ((544, 728), (1088, 1456))
#: (label, preset, keep the curve's sum)
RUNS = (
    ("default", "default", False),
    ("default + sum", "default", True),
    ("thesis", "thesis", False),
    ("fast", "fast", False),
)
N_FRAMES = 30


def base_package(rev: str, into: Path) -> str:
    """The ``modar`` package of ``rev`` unpacked as ``modar_base`` in ``into``; its module name."""
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, "modar"], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    (into / "modar").rename(into / "modar_base")
    sys.path.insert(0, str(into))
    return "modar_base"


#: Gray levels of white noise in the noisy rows: a camera's frames (the pcb stack reads 1.4 at
#: 1024×768), above the 0.6 the default's measure adapts to (``modar.method.adapt_to_noise``:
#: its frames are pre-smoothed), and enough to move flat pixels' winners about the sweep.
NOISE_GRAY = 2.0


def noisy(frames: list[np.ndarray]) -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    return [
        np.clip(f + rng.normal(0.0, NOISE_GRAY, f.shape), 0, 255).astype(np.uint8) for f in frames
    ]


def time_sweep(pipeline, frames, distances, preset: str, curve_sum: bool) -> float:
    t = time.perf_counter()
    pipeline.sweep(frames, distances, preset, curve_sum=curve_sum)
    return (time.perf_counter() - t) / len(frames) * 1e3


def measure(packages: dict[str, object], rounds: int) -> list[dict]:
    rows = []
    distances = list(np.linspace(300.0, 1200.0, N_FRAMES))
    for h, w in SIZES:
        for colour in ("RGB", "gray", "RGB + noise"):
            frames = synth_frames(h, w, N_FRAMES, color=colour != "gray")
            if colour == "RGB + noise":
                frames = noisy(frames)
            for label, preset, curve_sum in RUNS:
                times: dict[str, list[float]] = {name: [] for name in packages}
                for _ in range(rounds):
                    for name, pipeline in packages.items():
                        times[name].append(
                            time_sweep(pipeline, frames, distances, preset, curve_sum)
                        )
                row = {"size": f"{w}×{h}", "colour": colour, "run": label}
                row.update({name: float(np.median(t)) for name, t in times.items()})
                rows.append(row)
                print(_line(row, list(packages)), flush=True)
    return rows


def _line(row: dict, names: list[str]) -> str:
    cells = [row["size"], row["colour"], row["run"]] + [f"{row[n]:.2f}" for n in names]
    if len(names) == 2:
        cells.append(f"{row[names[0]] / row[names[1]]:.2f}×")  # base / now
    return "| " + " | ".join(cells) + " |"


def table(rows: list[dict], names: list[str], base: str | None) -> str:
    head = ["size", "frames", "run", "ms/frame"]
    if base:
        head = ["size", "frames", "run", f"{base} ms/frame", "ms/frame", "base / now"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * 3 + "---:|" * (len(head) - 3)]
    return "\n".join(lines + [_line(r, names) for r in rows])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", help="also time this git revision's modar, in the same process")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--write", action="store_true", help=f"replace {RESULTS.name}")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        packages = {}
        if args.base:
            packages["base"] = importlib.import_module(
                f"{base_package(args.base, Path(tmp))}.pipeline"
            )
        packages["now"] = importlib.import_module("modar.pipeline")
        rows = measure(packages, args.rounds)
    text = table(rows, list(packages), args.base)
    if args.write:
        RESULTS.write_text(
            f"# The streaming part on one core ({date.today().isoformat()})\n\n"
            f"`python tests/benchmarks/bench_stream.py{' --base ' + args.base if args.base else ''}"
            f" --rounds {args.rounds} --write`: `modar.pipeline.sweep` on {N_FRAMES} synthetic "
            f"frames in memory (*RGB + noise*: with {NOISE_GRAY:g} gray levels of white noise, "
            "which the default pre-smooths), OpenCV on one thread, medians of the rounds "
            "(interleaved with the "
            f"base's); {platform.processor() or platform.machine()}, Python "
            f"{platform.python_version()}, OpenCV {cv2.__version__}, 2 cores shared with other "
            "work. Targets: ≤ 3 ms per 728×544 frame (issue 12), ≤ 8 ms per 1456×1088 frame "
            "(issue 13), for the default.\n\n" + text + "\n"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
