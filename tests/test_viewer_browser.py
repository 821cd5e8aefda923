"""A real browser: headless Chromium loads the viewer, moves the threshold, sees the page follow.

Skipped only when /usr/bin/chromium is absent (CI installs Debian's chromium). The screenshot
goes to $MODAR_ARTIFACTS when set, else to pytest's tmp dir; its path is printed.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest

from modar_viewer.params import default_params
from modar_viewer.sources import RecordedSource
from modar_viewer.testing import (
    CHROMIUM,
    CHROMIUM_ARGS,
    running_viewer,
    simulated_stack,
    wait_for,
)

TIMEOUT_MS = 30_000
ARGS = CHROMIUM_ARGS

pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists(),
    reason="needs Debian's chromium at /usr/bin/chromium (apt-get install chromium)",
)


def status_text(page) -> str:
    """The status block: the markdown that reports the frames and the fill rate."""
    return page.get_by_text(re.compile(r"of \d+ frames")).first.inner_text()


def slider_thumb(page, label: str):
    """The thumb of the slider labelled ``label`` (viser ties label and slider by id)."""
    target = page.get_by_text(label, exact=True).first.get_attribute("for")
    return page.locator(f"[id='{target}'] [role='slider']")


def canvas_contrast(canvas) -> float:
    """Gray-level spread of the 3D canvas (a blank clear colour has none)."""
    import cv2

    img = cv2.imdecode(np.frombuffer(canvas.screenshot(type="png"), np.uint8), cv2.IMREAD_COLOR)
    return float(img.std()) if img is not None else 0.0


def test_the_page_shows_controls_and_follows_the_threshold(tmp_path):
    sync_api = pytest.importorskip("playwright.sync_api")
    artifacts = Path(os.environ.get("MODAR_ARTIFACTS", tmp_path))
    artifacts.mkdir(parents=True, exist_ok=True)
    # A small stack: the browser renders the cloud in software (SwiftShader), so every point and
    # every pixel of the viewport costs time on each redraw; 128×96 still shows every control.
    stack = simulated_stack(width=128, height=96, n_planes=12)
    thesis = default_params(
        RecordedSource(stack), method="thesis"
    )  # its fill rate follows the threshold
    with (
        running_viewer(stack, params=thesis) as (server, gui, engine),
        sync_api.sync_playwright() as p,
    ):
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.set_default_timeout(TIMEOUT_MS)
            page.goto(f"http://127.0.0.1:{server.get_port()}/")

            # The controls exist …
            for label in (
                "Threshold (gray levels)",
                "LoG sigma (px)",
                "Lens voltage (V)",
                "Point size (mm)",
            ):
                page.get_by_text(label, exact=True).first.wait_for()
            page.get_by_text(
                "Capture sweep"
            ).count()  # hidden for a recorded stack; no error either way
            page.get_by_text("About MODAR").first.wait_for()
            page.get_by_text(re.compile(r"of 12 frames")).first.wait_for()
            # … and a 3D canvas is drawn (not a blank clear colour).
            canvas = page.locator("canvas").first
            canvas.wait_for()
            assert wait_for(lambda: len(server.get_clients()) >= 1, 20)
            assert wait_for(lambda: canvas_contrast(canvas) > 5.0, 20), "the 3D canvas looks blank"

            # Drag the threshold from the page, as a user would (arrow keys would also fly the
            # 3D camera: viser's keyboard navigation listens on the whole window).
            before = status_text(page)
            fill_before = engine.view.status.fill_rate
            thumb = slider_thumb(page, "Threshold (gray levels)")
            thumb.scroll_into_view_if_needed()  # the method controls above push it down the panel
            box = thumb.bounding_box()
            track = page.locator(
                f"[id='{page.get_by_text('Threshold (gray levels)', exact=True).first.get_attribute('for')}']"
            ).bounding_box()
            y = box["y"] + box["height"] / 2
            page.mouse.move(box["x"] + box["width"] / 2, y)
            page.mouse.down()
            for k in range(
                1, 6
            ):  # a drag: several intermediate values, the worker keeps the latest
                page.mouse.move(
                    box["x"] + box["width"] / 2 + k * 0.08 * track["width"], y
                )  # the thesis' 1 → 9
            page.mouse.up()
            assert wait_for(lambda: engine.params.threshold > 6.0, 20)
            assert engine.wait_idle(30)
            page.wait_for_function(
                "before => [...document.querySelectorAll('p, div')].some(e => /of 12 "
                "frames/.test(e.innerText) && e.innerText !== before)",
                arg=before,
            )
            after = status_text(page)
            assert after != before and engine.view.status.fill_rate < fill_before
            assert f"{100 * engine.view.status.fill_rate:.1f} %" in after

            # A second tab sees the same state (everything is server-scoped).
            other = browser.new_page(viewport={"width": 1024, "height": 700})
            other.set_default_timeout(TIMEOUT_MS)
            other.goto(f"http://127.0.0.1:{server.get_port()}/")
            other.get_by_text(
                f"{100 * engine.view.status.fill_rate:.1f} %", exact=False
            ).first.wait_for()
            # A tab that goes away in the middle of an update does not hurt the others.
            gui.sigma.value = 2.5
            other.close()
            assert engine.wait_idle(30)
            page.get_by_text(re.compile(r"of 12 frames")).first.wait_for()

            shot = artifacts / "modar-viewer.png"
            page.screenshot(path=str(shot))
            print(f"\nmodar-viewer screenshot: {shot}")
        finally:
            browser.close()


def test_the_browser_latency_probe_sees_the_mouse_up_the_update_and_its_paint():
    """bench_browser's clock (RESULTS-viewer.md): one click on the threshold's track is seen as a
    mouse-up, then the update it causes arrives as a message batch, then a paint or a picture load
    follows it; the server's part is inside the browser's span. Order only, no wall-clock bound."""
    pytest.importorskip("playwright.sync_api")
    import importlib.util

    from playwright.sync_api import sync_playwright

    path = Path(__file__).resolve().parent / "benchmarks" / "bench_browser.py"
    spec = importlib.util.spec_from_file_location("bench_browser", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)

    stack = simulated_stack(width=128, height=96, n_planes=12)
    with running_viewer(stack) as (server, gui, engine), sync_playwright() as p:
        browser, page = bench.launch(p, 1280, 720)
        try:
            page.goto(f"http://127.0.0.1:{server.get_port()}/")
            page.locator("canvas").first.wait_for()
            assert engine.wait_idle(30)
            before = engine.params.threshold
            total, server_s = bench.latency(
                page, engine, lambda: bench.click_slider(page, gui.threshold.label, 0.3)
            )
            assert engine.params.threshold != before
            probe = bench.read_probe(page)
            up = probe["ups"][-1]
            first_batch = min(t for t in probe["batches"] if t > up)
            assert max(probe["paints"] + probe["loads"]) > first_batch > up
            assert 0 < server_s < total
        finally:
            browser.close()
