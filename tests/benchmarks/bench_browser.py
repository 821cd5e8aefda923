"""Viewer latency in a real browser: mouse-up → final picture, per control, median of 5.

Run:  python tests/benchmarks/bench_browser.py [--repeats 5] [--stack DIR] [--out RESULTS-viewer.md]

The viewer runs in this process on the bundled demo (or ``--stack``); Debian's Chromium
(``/usr/bin/chromium``, headless, software WebGL through SwiftShader) opens it through Playwright.
A probe injected before the page loads records, on the page's own clock (``performance.now()``):

- every ``pointerup`` (the user's mouse-up on a slider track or a dropdown option),
- every message batch the viser client's websocket worker hands to the page,
- two animation frames after each batch (viser applies a batch on its next frame, the frame after
  shows it), and every ``<img>`` load (the pictures decode asynchronously).

One change = one click on a slider track (or a dropdown option) at a value not seen before (the
memo answers a revisited value at once; the dropdowns cycle). Its latency is the time from the
mouse-up to the last of those paints and image loads once the server is idle and no batch came
for a quiet period. That is what a user waits for: the server's pass, the websocket, the
client's decoding and the redraw. Targets (issue 16, this 2-core machine, software WebGL):
≤ 1 s for threshold, colormap and point size; ≤ 2 s for sigma and method.

The table replaces the section between the ``browser`` markers of RESULTS-viewer.md (the
in-process table above it is bench_viewer.py's).
"""

from __future__ import annotations

import argparse
import functools
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from modar_viewer.testing import CHROMIUM
from modar_viewer.testing import CHROMIUM_ARGS as ARGS

HERE = Path(__file__).resolve().parent
BEGIN, END = "<!-- browser: begin -->", "<!-- browser: end -->"
TARGETS = {"threshold": 1.0, "colormap": 1.0, "point size": 1.0, "sigma": 2.0, "method": 2.0}

# Runs in the page before viser's scripts: wraps Worker so every worker gets a listener that
# stamps message batches (registered before viser's own onmessage, so it sees them first).
PROBE = """
(() => {
  const P = (window.__modarProbe = { ups: [], batches: [], paints: [], loads: [] });
  const paint = () => requestAnimationFrame(() => requestAnimationFrame(
    () => P.paints.push(performance.now())));
  const Base = window.Worker;
  window.Worker = class extends Base {
    constructor(...args) {
      super(...args);
      this.addEventListener("message", (e) => {
        if (e.data && e.data.type === "message_batch") {
          P.batches.push(performance.now());
          paint();
        }
      });
    }
  };
  window.addEventListener("pointerup", (e) => P.ups.push(e.timeStamp), true);
  document.addEventListener("load", (e) => {
    if (e.target && e.target.tagName === "IMG") P.loads.push(performance.now());
  }, true);
})();
"""


def launch(p: Any, width: int = 1600, height: int = 1000) -> tuple[Any, Any]:
    """A headless Chromium with the probe installed; returns (browser, page)."""
    browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
    page = browser.new_page(viewport={"width": width, "height": height})
    page.set_default_timeout(60_000)
    page.add_init_script(PROBE)
    return browser, page


def reset_probe(page: Any) -> None:
    page.evaluate("() => { const P = window.__modarProbe; for (const k in P) P[k].length = 0; }")


def read_probe(page: Any) -> dict[str, list[float]]:
    return page.evaluate("() => window.__modarProbe")


def quiet(page: Any, quiet_ms: float = 800.0, timeout_s: float = 60.0) -> None:
    """Wait until no message batch arrived for ``quiet_ms`` and the last paint has happened."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        state = page.evaluate(
            "() => { const P = window.__modarProbe; const now = performance.now();"
            " const b = P.batches.length ? P.batches[P.batches.length - 1] : -1e9;"
            " const p = P.paints.length ? P.paints[P.paints.length - 1] : -1e9;"
            " return [now - b, p >= b]; }"
        )
        if state[0] >= quiet_ms and state[1]:
            return
        time.sleep(0.05)
    raise TimeoutError("the page kept receiving updates")


def wait_for(predicate: Callable[[], bool], timeout_s: float) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def latency(page: Any, engine: Any, act: Callable[[], None]) -> tuple[float, float]:
    """Seconds from the mouse-up of ``act`` to the final paint or picture load it caused, and
    the server's share: from the change reaching the engine to its last publish."""
    quiet(page)
    reset_probe(page)
    rev = engine.view.revision
    act()
    # The click travels to the server over the websocket: wait for the view it causes first.
    if not (wait_for(lambda: engine.view.revision > rev, 120) and engine.wait_idle(120)):
        raise RuntimeError("the change was not answered by a new view")
    if not wait_for(lambda: page.evaluate("() => window.__modarProbe.batches.length > 0"), 30):
        raise RuntimeError(f"no update reached the page (status: {engine.view.status})")
    quiet(page)
    probe = read_probe(page)
    if not probe["ups"]:
        raise RuntimeError("no mouse-up reached the page")
    up = probe["ups"][-1]
    after = [t for t in probe["batches"] if t > up]
    if not after:
        raise RuntimeError("no update reached the page after the mouse-up")
    last = max(t for t in probe["paints"] + probe["loads"] if t > up)
    answers = [r for r in list(engine.publish_log) if r.revision > rev]
    server = max(r.done_t for r in answers) - min(r.change_t for r in answers)
    return (last - up) / 1000.0, server


def control_for(page: Any, label: str) -> Any:
    """The element viser ties to the label ``label`` (by the label's ``for`` id)."""
    # the <label> itself: a notification may carry the same words (the method switch's does)
    target = page.locator("label").filter(has_text=label).first.get_attribute("for")
    return page.locator(f"[id='{target}']")


def click_slider(page: Any, label: str, fraction: float) -> None:
    """One click (mouse down and up) on the slider's track at ``fraction`` of its width."""
    track = control_for(page, label)
    track.scroll_into_view_if_needed()
    box = track.bounding_box()
    page.mouse.click(box["x"] + fraction * box["width"], box["y"] + box["height"] / 2)


def pick_option(page: Any, label: str, option: str) -> None:
    """Open the dropdown labelled ``label`` and click ``option``."""
    box = control_for(page, label)
    box.scroll_into_view_if_needed()
    box.click()
    page.get_by_role("option", name=option, exact=True).first.click()


def controls(gui: Any, repeats: int) -> list[tuple[str, str, Callable[[Any, int], None]]]:
    """(row name, label, action(page, i)) for each control measured; each i a new value."""
    from modar.cloud import COLORMAPS

    def slider(label: str, lo: float, hi: float) -> Callable[[Any, int], None]:
        return lambda page, i: click_slider(page, label, lo + (hi - lo) * i / max(1, repeats - 1))

    methods = [m for m in ("thesis", "fast", "default") if m in gui.method.options]
    colormaps = [c for c in COLORMAPS if c != gui.colormap.value]
    return [
        ("threshold", gui.threshold.label, slider(gui.threshold.label, 0.1, 0.3)),
        (
            "colormap",
            "Colormap",
            lambda page, i: pick_option(page, "Colormap", colormaps[i % len(colormaps)]),
        ),
        ("point size", gui.point_size.label, slider(gui.point_size.label, 0.05, 0.2)),
        ("lens setting", gui.setting.label, slider(gui.setting.label, 0.2, 0.8)),
        ("sigma", gui.sigma.label, slider(gui.sigma.label, 0.25, 0.6)),
        (
            "method",
            "Method",
            lambda page, i: pick_option(page, "Method", methods[i % len(methods)]),
        ),
    ]


def bench(
    stack: Any, repeats: int, width: int, height: int, only: list[str] | None = None
) -> dict[str, list[tuple[float, float]]]:
    """(browser, server) latencies (s) per control on ``stack`` in a page of ``width``×``height``."""
    from playwright.sync_api import sync_playwright

    from modar_viewer.testing import running_viewer

    out: dict[str, list[tuple[float, float]]] = {}
    with running_viewer(stack, timeout=300) as (server, gui, engine), sync_playwright() as p:
        browser, page = launch(p, width, height)
        try:
            page.goto(f"http://127.0.0.1:{server.get_port()}/")
            page.locator("canvas").first.wait_for()
            engine.wait_idle(120)
            quiet(page, quiet_ms=1500)
            for name, _label, act in controls(gui, repeats):
                if only and name not in only:
                    continue
                times = []
                for i in range(repeats):
                    times.append(latency(page, engine, functools.partial(act, page, i)))
                out[name] = times
                browser_s = [t[0] for t in times]
                print(
                    f"  {name:14s} median {1000 * statistics.median(browser_s):7.0f} ms "
                    f"(min {1000 * min(browser_s):.0f}, max {1000 * max(browser_s):.0f}; server "
                    f"{1000 * statistics.median(t[1] for t in times):.0f} ms)",
                    flush=True,
                )
                if name == "method" and gui.method.value != "default":
                    gui.method.value = "default"
                    engine.wait_idle(120)
        finally:
            browser.close()
    return out


def table(
    label: str, results: dict[str, list[tuple[float, float]]], repeats: int, size: tuple[int, int]
) -> str:
    lines = [
        BEGIN,
        "## In the browser: mouse-up → final picture",
        "",
        "`python tests/benchmarks/bench_browser.py`: headless Chromium (Debian's, software WebGL)",
        "drives the page; the clock runs from the mouse-up on the control to the last paint or",
        "picture load it caused (see the module's docstring for the probe). Each change is a",
        "value not seen before, except the method row, which cycles thesis → fast → default.",
        "The server column is the engine's part: from the change reaching it to its last publish.",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()},"
        f" {time.strftime('%Y-%m-%d')}. Stack: {label}; page {size[0]}×{size[1]}; median of {repeats}.",
        "",
        "| control | browser: median | min | max | server: median | target |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for name, pairs in results.items():
        times, server = [t[0] for t in pairs], [t[1] for t in pairs]
        target = f"≤ {TARGETS[name]:g} s" if name in TARGETS else ""
        lines.append(
            f"| {name} | {1000 * statistics.median(times):.0f} ms | {1000 * min(times):.0f} ms |"
            f" {1000 * max(times):.0f} ms | {1000 * statistics.median(server):.0f} ms | {target} |"
        )
    lines.append(END)
    return "\n".join(lines) + "\n"


def write_section(path: Path, section: str, markers: tuple[str, str] = (BEGIN, END)) -> None:
    """Replace the section between ``markers`` of ``path`` (or append it), atomically."""
    begin, end = markers
    text = path.read_text() if path.exists() else ""
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        text = head + section + rest.split(end, 1)[1].lstrip("\n")
    else:
        text = text.rstrip("\n") + "\n\n" + section
    tmp = path.with_suffix(".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--stack", type=Path, help="a stack folder (default: the bundled demo)")
    ap.add_argument("--size", default="1600x1000", help="page size, e.g. 1280x720")
    ap.add_argument("--out", type=Path, default=HERE / "RESULTS-viewer.md")
    ap.add_argument("--only", nargs="+", help="rows to measure (e.g. sigma method); default all")
    args = ap.parse_args(argv)
    if not CHROMIUM.exists():
        ap.error(f"{CHROMIUM} is missing (apt-get install chromium)")
    from modar.stack import load_stack

    if args.stack is None:
        from modar_assets import DEMO_STACK

        args.stack = Path(DEMO_STACK)
    stack = load_stack(args.stack)
    w, h = (int(v) for v in args.size.lower().split("x"))
    label = f"{args.stack.name} ({stack.shape[1]}×{stack.shape[0]}×{len(stack)}), method default"
    print(label, flush=True)
    results = bench(stack, args.repeats, w, h, args.only)
    write_section(args.out, table(label, results, args.repeats, (w, h)))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
