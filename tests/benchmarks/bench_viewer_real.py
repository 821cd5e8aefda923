"""The viewer on a real 3 MP stack: time to the first picture, memory after 50 changes, threshold.

Run:  python tests/benchmarks/bench_viewer_real.py [--stack DIR] [--changes 50] [--out RESULTS-viewer.md]

The stack defaults to ../shared/data/focus-stack-pcb (7 × 2048×1536 JPEG, MIT), copied into a
temporary folder with a nominal stack.json (`modar stack init --near 250 --far 400`, as
bench_real.py does). Three figures (issue 13's viewer targets):

- first picture: ``modar-viewer --stack DIR`` is started as its own process (it computes the
  first view before it listens) and Chromium opens the page as soon as the port answers; the
  clock runs from the page opening to the first paint of the cloud, and to the last picture of
  the side panel decoded; the latter also from the process start;
- memory: in a second process, the viewer's engine and GUI run in-process and take 50 control
  changes (threshold, sigma, colormap, point size, sweep, method, in turn, each a new value,
  each waited for); its resident set (VmRSS) and peak (VmHWM) after them;
  — at the last change, and at rest (``TRIM_IDLE_S`` later, when the viewer has given its
  freed heap back);
- threshold: then, in the same process, the server's time for a threshold change, median of 5,
  with the default method (whose fill reruns) and with the thesis (no fill). Each is an isolated
  change (1.5 × the settle time after the last, as bench_viewer.py's): one made while the last
  answer is under the settle time old is a drag, answered by a preview and, once it settles, the
  full cloud. The default's also each after a rest (its pass faults its pages in afresh).

Targets: first picture ≤ 3 s after the page opens; RSS ≤ 500 MiB after 50 changes; threshold
≤ 150 ms server-side. The table replaces the section between the ``viewer-3mp`` markers of
RESULTS-viewer.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from modar_viewer.engine import TRIM_IDLE_S

HERE = Path(__file__).resolve().parent
PCB = HERE.parents[2] / "shared" / "data" / "focus-stack-pcb"
BEGIN, END = "<!-- viewer-3mp: begin -->", "<!-- viewer-3mp: end -->"


def prepare(src: Path, work: Path) -> Path:
    """``src``'s frames in ``work/stack`` with a nominal stack.json."""
    from modar.stackinit import init_stack

    stack = work / "stack"
    stack.mkdir()
    for p in sorted(src.iterdir()):
        if p.suffix.lower() in (".jpg", ".jpeg", ".png", ".tif"):
            shutil.copy(p, stack / p.name)
    init_stack(stack, near_mm=250.0, far_mm=400.0)
    return stack


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def first_picture(stack: Path) -> dict[str, float]:
    """Seconds from the page opening (and from the process start) to the first picture drawn."""
    sys.path.insert(0, str(HERE))
    import bench_browser as bb
    from playwright.sync_api import sync_playwright

    port = free_port()
    viewer = str(Path(sys.executable).with_name("modar-viewer"))
    t_start = time.monotonic()
    proc = subprocess.Popen(
        [viewer, "--stack", str(stack), "--port", str(port), "--host", "127.0.0.1"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        while True:  # the port answers once the server listens (the pass may still run)
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                if proc.poll() is not None or time.monotonic() - t_start > 120:
                    raise RuntimeError("modar-viewer did not start") from None
                time.sleep(0.02)
        with sync_playwright() as p:
            browser, page = bb.launch(p, 1600, 1000)
            try:
                t_open = time.monotonic()
                page.goto(f"http://127.0.0.1:{port}/")
                # The first result: the status names the frames once a pass has published, and
                # the pictures and the cloud arrive in the same batch; wait for their paint.
                page.get_by_text("of 7 frames", exact=False).first.wait_for(timeout=120_000)
                bb.quiet(page, quiet_ms=300)
                probe = bb.read_probe(page)
                # performance.now() counts from the navigation's start, i.e. from goto. The
                # first paint after the first batch shows the cloud; the side panel's pictures
                # decode a little later.
                first = t_open + min(probe["paints"]) / 1000.0
                done = t_open + max(probe["paints"] + probe["loads"]) / 1000.0
            finally:
                browser.close()
    finally:
        proc.terminate()
        proc.wait(30)
    return {
        "first_paint_s": first - t_open,
        "from_page_s": done - t_open,
        "from_start_s": done - t_start,
    }


def memory_after_changes(stack: Path, changes: int) -> dict[str, float]:
    """Run :func:`_changes` in a fresh process (its RSS is the viewer's alone)."""
    code = (
        "import json, sys; sys.path.insert(0, sys.argv[1]); import bench_viewer_real as b; "
        "print(json.dumps(b._changes(sys.argv[2], int(sys.argv[3]))))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(HERE), str(stack), str(changes)],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def _rss_mib() -> tuple[float, float]:
    fields = dict(line.split(":", 1) for line in Path("/proc/self/status").read_text().splitlines())
    return (int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024)


def _changes(stack_dir: str, n: int) -> dict[str, float]:
    from modar.cloud import COLORMAPS
    from modar.stack import load_stack
    from modar_viewer.testing import running_viewer

    stack = load_stack(stack_dir)
    thresholds: dict[str, float] = {}
    with running_viewer(stack, timeout=600) as (server, gui, engine):
        start_rss = _rss_mib()[0]
        s = sorted(float(v) for v in stack.settings)
        steps = [
            ("threshold", lambda i: gui.threshold, lambda i: round(0.5 + 0.25 * (i % 12), 2)),
            ("sigma", lambda i: gui.sigma, lambda i: round(1.5 + 0.1 * (i % 10), 2)),
            ("colormap", lambda i: gui.colormap, lambda i: COLORMAPS[i % len(COLORMAPS)]),
            ("point size", lambda i: gui.point_size, lambda i: round(0.4 + 0.1 * (i % 8), 1)),
            ("sweep", lambda i: gui.sweep, lambda i: (s[i % 2], s[-1 - (i // 2) % 2])),
            ("method", lambda i: gui.method, lambda i: ("thesis", "fast", "default")[i % 3]),
        ]
        for i in range(n):
            name, handle, value = steps[i % len(steps)]
            handle(i).value = value(i // len(steps))
            engine.wait_idle(600)
        busy_rss, hwm = _rss_mib()
        time.sleep(TRIM_IDLE_S + 0.5)  # at rest: the freed heap given back
        rss = _rss_mib()[0]
        # Then the threshold alone, per method (its cost is the method's: the default fills),
        # isolated changes while the controls are in use, and (default) each after a rest.
        for method, pause in (
            ("default", engine.settle_s * 1.5),
            ("thesis", engine.settle_s * 1.5),
            ("default after a rest", TRIM_IDLE_S + 0.5),
        ):
            gui.method.value = method.split()[0]
            engine.wait_idle(600)
            times = []
            for k in range(5):
                time.sleep(pause)  # an isolated change, not part of a drag
                rev = engine.view.revision
                gui.threshold.value = round(0.3 + 0.2 * k, 2) if method != "thesis" else 1.5 + k
                engine.wait_idle(600)
                answers = [r for r in list(engine.publish_log) if r.revision > rev]
                times.append(max(r.done_t for r in answers) - min(r.change_t for r in answers))
            thresholds[method] = statistics.median(times)
    return {
        "start_rss_mib": start_rss,
        "busy_rss_mib": busy_rss,
        "rss_mib": rss,
        "hwm_mib": hwm,
        "threshold_s": thresholds["default"],
        "threshold_thesis_s": thresholds["thesis"],
        "threshold_rested_s": thresholds["default after a rest"],
        "changes": n,
    }


def section(label: str, first: dict[str, float], mem: dict[str, float]) -> str:
    lines = [
        BEGIN,
        "## A real 3 MP stack in the viewer",
        "",
        "`python tests/benchmarks/bench_viewer_real.py`: the pcb stack (7 × 2048×1536 JPEG, MIT),",
        "method default. First picture: `modar-viewer` as its own process, headless Chromium",
        "opening the page as soon as the port answers. Memory and threshold: the viewer's engine",
        f"and GUI in a fresh process taking {mem['changes']} control changes in turn (threshold,",
        "sigma, colormap, point size, sweep, method).",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()},"
        f" {time.strftime('%Y-%m-%d')}. Stack: {label}.",
        "",
        "| figure | value | target |",
        "|---|---:|---|",
        f"| first picture (the cloud drawn), from the page opening | {first['first_paint_s']:.2f} s"
        " | ≤ 3 s |",
        f"| every picture in, from the page opening | {first['from_page_s']:.2f} s |  |",
        f"| every picture in, from the process start | {first['from_start_s']:.2f} s |  |",
        f"| RSS after the first picture | {mem['start_rss_mib']:.0f} MiB |  |",
        f"| RSS at the last of {mem['changes']} changes | {mem['busy_rss_mib']:.0f} MiB |  |",
        f"| RSS after {mem['changes']} changes, at rest ({TRIM_IDLE_S:g} s on) | {mem['rss_mib']:.0f}"
        " MiB | ≤ 500 MiB |",
        f"| peak RSS over them | {mem['hwm_mib']:.0f} MiB |  |",
        f"| threshold change, server, default (median of 5) | {1000 * mem['threshold_s']:.0f} ms"
        " | ≤ 150 ms |",
        f"| threshold change, server, thesis (median of 5) | {1000 * mem['threshold_thesis_s']:.0f}"
        " ms |  |",
        f"| threshold change, server, default, each after a rest (median of 5) | "
        f"{1000 * mem['threshold_rested_s']:.0f} ms |  |",
        END,
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stack", type=Path, default=PCB, help="a folder of frames (default: pcb)")
    ap.add_argument("--changes", type=int, default=50)
    ap.add_argument("--out", type=Path, default=HERE / "RESULTS-viewer.md")
    args = ap.parse_args(argv)
    if not args.stack.is_dir():
        ap.error(f"{args.stack}: no such folder")
    sys.path.insert(0, str(HERE))
    import bench_browser as bb

    with tempfile.TemporaryDirectory() as tmp:
        stack = prepare(args.stack, Path(tmp))
        first = first_picture(stack)
        print(f"first picture: {first}", flush=True)
        mem = memory_after_changes(stack, args.changes)
        print(f"memory: {mem}", flush=True)
    label = f"{args.stack.name}, 7 × 2048×1536"
    bb.write_section(args.out, section(label, first, mem), (BEGIN, END))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
