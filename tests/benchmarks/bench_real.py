"""`modar depth` on a real 3 MP stack against enfuse's all-in-focus composite, whole processes.

    python tests/benchmarks/bench_real.py [--stack DIR] [--runs 3] [--baseline MODAR] [--long] [--write]

The stack defaults to ../shared/data/focus-stack-pcb (7 × 2048×1536 JPEG, MIT): its frames are
copied into a temporary folder and given a stack.json by `modar stack init --near 250 --far 400`
(the focus distances were not recorded; nominal ones change nothing in the timing). Each command
runs as its own process under GNU time (`/usr/bin/time -f "%e %M"`): wall seconds and peak RSS.
Medians of ``--runs`` runs, every command once per round so that a noisy moment of the shared
machine hits them alike, each round starting one command later than the last (so that no
command always follows enfuse, the longest). enfuse (`apt-get install enfuse`) runs with the
contrast-only weights that make it a focus stacker: `--exposure-weight=0 --saturation-weight=0
--contrast-weight=1 --hard-mask`. ``--baseline`` times another ``modar`` executable (e.g. main's, from a worktree of
its own) in the same rounds: before and after under the same load. ``--long`` adds a 21-plane
stack made of each frame three times (the same focus range): the memory beyond the short-sweep
store (:class:`modar.sweep.Neighbours` keeps every plane up to 15). ``--write`` regenerates
tests/benchmarks/RESULTS-real.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
# ../shared beside the checkout (/work/main), or beside the folder of worktrees (/work/wt/NAME).
DEFAULT_STACK = next(
    (
        d / "shared" / "data" / "focus-stack-pcb"
        for d in HERE.parents[2:4]
        if (d / "shared" / "data" / "focus-stack-pcb").is_dir()
    ),
    HERE.parents[2] / "shared" / "data" / "focus-stack-pcb",
)
RESULTS = HERE / "RESULTS-real.md"


def timed(cmd: list[str], cwd: Path) -> tuple[float, float]:
    """(wall seconds, peak RSS MiB) of one process run."""
    out = subprocess.run(
        ["/usr/bin/time", "-f", "%e %M", *cmd], cwd=cwd, capture_output=True, text=True
    )
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{out.stderr}")
    wall, kb = out.stderr.strip().splitlines()[-1].split()
    return float(wall), float(kb) / 1024.0


def prepare(src: Path, work: Path, modar: str, *, name: str = "stack", repeat: int = 1) -> Path:
    stack = work / name
    stack.mkdir()
    frames = sorted(
        p for p in src.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png", ".tif")
    )
    for i, p in enumerate(frames):
        for r in range(repeat):  # named in sweep order: stack init spreads them near to far
            shutil.copy(p, stack / f"{i * repeat + r:03d}_{p.name}")
    subprocess.run(
        [modar, "stack", "init", str(stack), "--near", "250", "--far", "400"],
        check=True,
        capture_output=True,
    )
    return stack


def depth_cmd(modar: str, stack: Path, out: Path, method: str) -> list[str]:
    return [modar, "depth", str(stack), "-o", str(out), "-q", "--method", method]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--stack",
        type=Path,
        default=DEFAULT_STACK,
        help="folder of frames (default: the pcb stack)",
    )
    p.add_argument("--runs", type=int, default=3)
    p.add_argument(
        "--baseline",
        help="another modar executable timed in the same rounds (e.g. main's: before / after)",
    )
    p.add_argument("--baseline-label", default="main", help="its name in the table (default main)")
    p.add_argument("--long", action="store_true", help="also a 21-plane stack (each frame 3×)")
    p.add_argument("--write", action="store_true", help=f"regenerate {RESULTS.name}")
    args = p.parse_args(argv)
    modar = str(Path(sys.executable).with_name("modar"))
    enfuse = shutil.which("enfuse")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        stack = prepare(args.stack, work, modar)
        frames = sorted(
            f.name for f in stack.iterdir() if f.suffix.lower() in (".jpg", ".jpeg", ".png", ".tif")
        )
        stacks = {"": stack}
        if args.long:
            stacks[f", {3 * len(frames)} planes"] = prepare(
                args.stack, work, modar, name="long", repeat=3
            )
        builds = {"": modar} | (
            {f", {args.baseline_label}": args.baseline} if args.baseline else {}
        )
        cmds: dict[str, list[str]] = {}
        outs: dict[str, Path] = {}
        for planes, st in stacks.items():
            for build, exe in builds.items():
                for method in ("default", "thesis"):
                    label = "modar depth" + (
                        " --method thesis" if method == "thesis" else " (default)"
                    )
                    name = f"{label}{build}{planes}"
                    outs[name] = work / f"out-{len(cmds)}"
                    cmds[name] = depth_cmd(exe, st, outs[name], method)
        if enfuse:
            cmds["enfuse 4.2 (composite only)"] = [
                enfuse,
                "--exposure-weight=0",
                "--saturation-weight=0",
                "--contrast-weight=1",
                "--hard-mask",
                "-o",
                str(work / "enf.tif"),
                *[str(stack / f) for f in frames],
            ]
        runs: dict[str, list[tuple[float, float]]] = {k: [] for k in cmds}
        export: dict[str, list[float]] = {k: [] for k in outs}
        names = list(cmds)
        for r in range(args.runs):
            # Each round starts one command later: what runs right after enfuse (the longest
            # run) measured 0.1–0.2 s slower than the same command elsewhere in the round.
            for name in names[r % len(names) :] + names[: r % len(names)]:
                runs[name].append(timed(cmds[name], work))
                if name in outs:  # the run's own export time over its whole wall time
                    t = json.loads((outs[name] / "summary.json").read_text())["timings_s"]
                    export[name].append(t.get("export_s", 0.0) / runs[name][-1][0])
        summary = json.loads((outs["modar depth (default)"] / "summary.json").read_text())
        h, w = np.asarray(cv2.imread(str(stack / frames[0]), cv2.IMREAD_GRAYSCALE)).shape
    med = {
        k: (statistics.median(w for w, _ in v), statistics.median(m for _, m in v))
        for k, v in runs.items()
    }
    base = med.get("enfuse 4.2 (composite only)")
    lines = [
        "| run | wall (median) | peak RSS (median) | bytes / pixel | export / wall | vs enfuse |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, (wall, mib) in med.items():
        ratio = f"{base[0] / wall:.2f}× faster" if base and not name.startswith("enfuse") else "—"
        share = f"{100 * statistics.median(export[name]):.0f} %" if name in export else "—"
        per_px = f"{mib * 2**20 / (w * h):.0f}"
        lines.append(f"| {name} | {wall:.2f} s | {mib:.0f} MiB | {per_px} | {share} | {ratio} |")
    table = "\n".join(lines)
    print(table)
    t = summary["timings_s"]
    detail = (
        f"Inside the default run (its own summary.json, last round): peak fit {t.get('fit_peak_s', 0):.2f} s, "
        f"fill {t.get('fill_s', 0):.2f} s, depth (read + measure + refine) {t.get('depth_s', 0):.2f} s, "
        f"export {t.get('export_s', 0):.2f} s."
    )
    print(detail)
    columns = (
        "*bytes / pixel*: the whole process's peak RSS (the interpreter, numpy and OpenCV take "
        f"~54 MiB of it, {54 * 2**20 / (w * h):.0f} B/px at this size) over the frame's pixels. "
        "*export / wall*: the run's own `export_s` (summary.json: from the depth map to the last "
        "file) over its wall time; the composite's PNG starts earlier, while the fill runs. "
        "The machine's load shows in enfuse's wall time, the same command every session."
    )
    if args.write:
        RESULTS.write_text(
            "\n".join(
                [
                    f"# A real 3 MP stack: `modar depth` against enfuse ({datetime.date.today().isoformat()})",
                    "",
                    f"`python tests/benchmarks/bench_real.py"
                    f"{' --baseline MODAR --baseline-label ' + repr(args.baseline_label) if args.baseline else ''}"
                    f"{' --long' if args.long else ''} --write`: {len(frames)} frames of {args.stack.name} "
                    f"({w}×{h}), "
                    f"medians of {args.runs} rounds, each command a whole process (imports, "
                    "decoding, writing included) "
                    f"under GNU time; {os.cpu_count()} cores shared with other jobs, Python "
                    f"{platform.python_version()}.",
                    "",
                    table,
                    "",
                    columns,
                    "",
                    detail,
                    "",
                ]
            )
            + "\n"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
