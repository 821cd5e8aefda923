"""What issue 16's threshold overlay and compare toggle cost on the bundled demo (728×544×24).

Run:  python tests/benchmarks/bench_overlay.py [--repeats 9] [--out tests/benchmarks/RESULTS-overlay.md]

Three measurements, the default method, threshold around 5.5 dB (about 40 % of the demo's pixels
rejected, then filled):

- the overlay's own work, per call (median of 41, with and without in turn): the hatching of the depth picture and the
  tint of the cloud's colour image, against the picture and the cloud they go with;
- a threshold change through the GUI (value set → handles updated, as bench_viewer.py times it),
  with "Mark rejected pixels" on and off, interleaved, a new value each time;
- the compare toggle: the first switch on (the thesis' own sweep of every frame), and a threshold
  change while it is on (the thesis' result comes from the memo).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from modar_viewer import compute
from modar_viewer.testing import running_viewer

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_viewer import demo_stack, time_change  # noqa: E402 (the same stack and clock)


def per_call(
    without: Callable[[], Any], with_: Callable[[], Any], n: int = 41
) -> tuple[float, float]:
    """Median seconds of ``without()`` and ``with_()``, called in turn (the machine is shared: a
    load that comes and goes hits both alike)."""
    a, b = [], []
    for _ in range(n):
        for fn, times in ((without, a), (with_, b)):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
    return statistics.median(a), statistics.median(b)


def encode(rgb: np.ndarray) -> bytes:
    """An RGB picture as the GUI sends it: JPEG, quality 92."""
    _, data = cv2.imencode(
        ".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, 92]
    )
    return data.tobytes()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--out", type=Path, default=HERE / "RESULTS-overlay.md")
    args = ap.parse_args()
    label, stack = demo_stack()
    h, w = stack.shape[:2]
    rows: list[tuple[str, float, float]] = []  # (what, without, with)
    with running_viewer(stack, timeout=300) as (server, gui, engine):
        settle_s = engine.settle_s
        time_change(engine, gui.threshold, 5.5, settle_s)
        v = engine.view
        r, K = v.result, v.K
        rejected = ~r.valid
        print(f"{label}: {100 * rejected.mean():.1f} % rejected at 5.5 dB", flush=True)
        rng = v.depth_range_mm

        def picture(mark: bool) -> Any:
            return compute.depth_picture(
                r.depth_mm, colormap="turbo", range_mm=None, rejected=rejected if mark else None
            )

        rows.append(
            (
                "depth picture (+ its hatching)",
                *per_call(lambda: picture(False), lambda: picture(True)),
            )
        )

        plain, marked = (picture(m)[0] for m in (False, True))
        rows.append(
            (
                "depth picture as JPEG (q 92)",
                *per_call(lambda: encode(plain), lambda: encode(marked)),
            )
        )
        sizes = (len(encode(plain)), len(encode(marked)))

        def cloud(tinted: bool) -> Any:
            colors = compute.mark_rejected(r.composite, rejected) if tinted else r.composite
            return compute.cloud_points(r.depth_mm, K, colors, max_points=200_000)

        rows.append(
            ("cloud (+ its colours tinted)", *per_call(lambda: cloud(False), lambda: cloud(True)))
        )
        # A threshold change end to end, the overlay on and off (interleaved: the machine is shared).
        on, off = [], []
        for i in range(args.repeats):
            for mark, times in ((True, on), (False, off)):
                if gui.mark_rejected.value != mark:
                    time_change(engine, gui.mark_rejected, mark, settle_s)
                times.append(
                    time_change(
                        engine, gui.threshold, round(5.0 + 0.05 * i + 0.02 * mark, 2), settle_s
                    )
                )
        rows.append(
            ("threshold change, GUI to handles", statistics.median(off), statistics.median(on))
        )
        # The compare toggle.
        first = time_change(engine, gui.compare, True, settle_s)
        with_compare = [
            time_change(engine, gui.threshold, round(5.6 + 0.05 * i, 2), settle_s)
            for i in range(args.repeats)
        ]
        assert engine.view.compare_result is not None and np.isfinite(rng[0])
    print(f"  compare on (first): {1000 * first:.0f} ms", flush=True)
    lines = [
        "# Issue 16's overlay and compare toggle: what they cost",
        "",
        f"`python tests/benchmarks/bench_overlay.py` on the {label}, {w}×{h}×{len(stack)}, the",
        f"default method at 5.5 dB ({100 * rejected.mean():.0f} % of the pixels rejected, then filled).",
        "Per-call rows: median of 41, off and on called in turn; threshold rows: median of",
        f"{args.repeats} isolated changes each, off and on in turn, value set → viser handles updated,",
        "in process, no browser (as RESULTS-viewer.md).",
        "",
        f"Machine: {platform.machine()}, 2 cores (shared), Python {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d')}.",
        "",
        "| what | overlay off | overlay on | added |",
        "|---|---:|---:|---:|",
    ]
    for what, without, with_ in rows:
        lines.append(
            f"| {what} | {1000 * without:.1f} ms | {1000 * with_:.1f} ms | {1000 * (with_ - without):+.1f} ms |"
        )
    lines += [
        "",
        f"The hatched picture's JPEG is {sizes[1] / 1000:.0f} kB against {sizes[0] / 1000:.0f} kB plain (sent once per",
        "change). The threshold row is the whole pass: its fill varies more from one value to the next,",
        "and with the machine's load, than the overlay costs — read the overlay's cost from the rows",
        "above it.",
        "",
        "| compare toggle | time |",
        "|---|---:|",
        f"| switched on (the thesis' own sweep of {len(stack)} frames, its stages, picture, cloud) | "
        f"{1000 * first:.0f} ms |",
        f"| threshold change while on (overlay on) | {1000 * statistics.median(with_compare):.0f} ms |",
        f"| threshold change while off (overlay on, above) | {1000 * statistics.median(on):.0f} ms |",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    args.out.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
