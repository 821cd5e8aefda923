"""The viewer's layout and controls in a real browser (headless Chromium, software WebGL).

At 1280×720 and 1600×1000 the controls that matter (lens, sweep, sigma, threshold) are on screen
without scrolling and the 3D view is the widest panel; the screenshots go to $MODAR_ARTIFACTS
(else pytest's tmp dir). Then, as a visitor: a number box refuses what it cannot take, the lens
slider's frame shows in the Result tab, the sweep's caption follows its ends, and no tooltip
stays open over the controls after a drag. Skipped only when /usr/bin/chromium is absent.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
from test_viewer_browser import ARGS, CHROMIUM, TIMEOUT_MS, slider_thumb

from modar_viewer.gui import PICTURES
from modar_viewer.sources import SimulatedSource
from modar_viewer.testing import running_viewer, simulated_stack, wait_for

pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists(),
    reason="needs Debian's chromium at /usr/bin/chromium (apt-get install chromium)",
)

#: The four controls a visitor reaches for first (the default method's labels).
KEY_CONTROLS = ("Lens voltage (V)", "Sweep (V)", "Energy window sigma (px)", "Peak threshold (dB)")


@pytest.fixture(scope="module")
def stack():
    # Small: SwiftShader draws every point and pixel of the viewport on each redraw.
    return simulated_stack(width=128, height=96, n_planes=12)


@pytest.fixture
def viewer(stack):
    with running_viewer(stack) as running:
        yield running


@pytest.fixture(scope="module")
def browser():
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            yield b
        finally:
            b.close()


def open_page(browser, server, width: int, height: int, frames: int = 12):
    page = browser.new_page(viewport={"width": width, "height": height})
    page.set_default_timeout(TIMEOUT_MS)
    page.goto(f"http://127.0.0.1:{server.get_port()}/")
    page.get_by_text(re.compile(rf"of {frames} frames")).first.wait_for()
    page.get_by_text(KEY_CONTROLS[-1], exact=True).first.wait_for()
    return page


def control_box(page, label: str) -> dict:
    """The box around a control's label and its input (viser ties them by id)."""
    lab = page.get_by_text(label, exact=True).first
    target = lab.get_attribute("for")
    boxes = [lab.bounding_box(), page.locator(f"[id='{target}']").bounding_box()]
    x0, y0 = min(b["x"] for b in boxes), min(b["y"] for b in boxes)
    x1 = max(b["x"] + b["width"] for b in boxes)
    y1 = max(b["y"] + b["height"] for b in boxes)
    return {"x": x0, "y": y0, "width": x1 - x0, "height": y1 - y0}


def number_box(page, label: str):
    """The number box beside the slider labelled ``label``."""
    target = page.get_by_text(label, exact=True).first.get_attribute("for")
    return page.locator(f"[id='{target}']").locator("xpath=..").locator("input[type=text]")


def artifacts_dir(tmp_path: Path) -> Path:
    """Where screenshots go: $MODAR_ARTIFACTS (CI keeps them), else pytest's tmp dir."""
    out = Path(os.environ.get("MODAR_ARTIFACTS", tmp_path))
    out.mkdir(parents=True, exist_ok=True)
    return out


def visible_tooltips(page) -> list[str]:
    return [t.inner_text() for t in page.locator("[role=tooltip]").all() if t.is_visible()]


def drag(page, thumb, dx: float) -> None:
    """Press on ``thumb``, move it by ``dx`` px in steps, release."""
    box = thumb.bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    for k in range(1, 6):
        page.mouse.move(x + k * dx / 5, y)
    page.mouse.up()


def rest_on(page, thumb) -> list[str]:
    """Rest the pointer on ``thumb`` where it is now, past viser's 500 ms tooltip delay; returns
    the tooltips then open."""
    box = thumb.bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x + 1, y)
    page.mouse.move(x, y)
    page.wait_for_timeout(1200)
    return visible_tooltips(page)


@pytest.mark.parametrize("size", [(1280, 720), (1600, 1000)], ids=["1280x720", "1600x1000"])
def test_the_key_controls_are_on_screen_and_the_3d_view_is_widest(viewer, browser, size, tmp_path):
    server, gui, engine = viewer
    width, height = size
    page = open_page(browser, server, width, height)
    try:
        assert_on_screen(page, KEY_CONTROLS, width, height)
        # The 3D canvas fills the space between the docked panels: wider than each of them.
        canvas = page.locator("canvas").first.bounding_box()
        left, right = canvas["x"], width - (canvas["x"] + canvas["width"])
        assert canvas["width"] > max(left, right) and left > 0 and right > 0, (canvas, left, right)
        # About starts collapsed: its text is not on screen, its folder is.
        page.get_by_text("About MODAR").first.wait_for()
        assert not page.get_by_text("measures depth from focus").first.is_visible()

        shot = artifacts_dir(tmp_path) / f"modar-viewer-{width}x{height}.png"
        page.screenshot(path=str(shot))
        print(f"\nmodar-viewer screenshot: {shot}")
    finally:
        page.close()


def assert_on_screen(page, labels, width: int, height: int) -> None:
    for label in labels:
        box = control_box(page, label)
        assert box["x"] >= 0 and box["x"] + box["width"] <= width, (label, box)
        assert box["y"] >= 0 and box["y"] + box["height"] <= height, (label, box)


def test_a_simulated_rig_shows_its_controls_and_a_lens_range_in_focus(browser, tmp_path):
    src = SimulatedSource("thesis-scene", width=96, height=72, n_layers=12)
    with running_viewer(src) as (server, gui, engine):
        page = open_page(browser, server, 1280, 720, frames=24)
        try:
            assert_on_screen(page, KEY_CONTROLS, 1280, 720)
            capture = page.get_by_role("button", name="Capture sweep")
            box = capture.bounding_box()
            assert capture.is_visible() and box["y"] + box["height"] <= 720
            page.get_by_text(
                re.compile(r"^next capture \d+\.\d\d–\d+\.\d\d V · .* · 24 planes")
            ).first.wait_for()
            # The slider starts where the simulated lens focuses at a real distance (29.2 V).
            page.get_by_text("29.2", exact=True).first.wait_for()
            assert gui.setting.min == 29.2
            shot = artifacts_dir(tmp_path) / "modar-viewer-simulated-1280x720.png"
            page.screenshot(path=str(shot))
            print(f"\nmodar-viewer screenshot: {shot}")
        finally:
            page.close()


def test_a_number_box_refuses_what_it_cannot_take(viewer, browser):
    server, gui, engine = viewer
    page = open_page(browser, server, 1280, 720)
    try:
        before = engine.params.setting
        box = number_box(page, "Lens voltage (V)")
        box.click()
        box.press("Control+a")
        box.press_sequentially("1e9", delay=30)  # the box drops the 'e': 1, then 19 arrive
        page.get_by_text(re.compile(r"19 is outside .* not applied")).first.wait_for()
        page.get_by_text(re.compile(r": 1 is outside")).first.wait_for(state="hidden")  # replaced
        assert engine.wait_idle(30) and engine.params.setting == before
        box.press("Tab")  # leaving the box clamps it into the range: that value is applied
        assert wait_for(lambda: engine.params.setting == gui.setting.min, 20)
        assert engine.wait_idle(30)
        assert engine.view.live_frame.setting == pytest.approx(engine.source.stack.settings.min())

        box = number_box(page, "Peak threshold (dB)")
        box.click()
        box.press("Control+a")
        box.press_sequentially("1e9", delay=30)
        page.get_by_text(
            re.compile(r"Peak threshold \(dB\): 19 is outside 0 … 15")
        ).first.wait_for()
        assert engine.params.threshold != 19
        box.press("Tab")
        assert wait_for(lambda: engine.params.threshold == 15.0, 20)
        assert engine.wait_idle(30)
    finally:
        page.close()


def test_the_lens_frame_shows_in_the_result_tab_and_tooltips_close(viewer, browser, tmp_path):
    server, gui, engine = viewer
    page = open_page(browser, server, 1280, 720)
    try:
        gui.picture.value = PICTURES[0]
        page.get_by_text("All-in-focus composite", exact=True).first.wait_for()
        # Drag the lens slider and leave the pointer on it: the selected frame replaces the
        # composite in the Result tab (the tab that is open), and no tooltip covers the panel.
        k0 = engine.view.live_frame.index
        drag(page, slider_thumb(page, "Lens voltage (V)"), -60)  # lower volts: a farther frame
        page.get_by_text(re.compile(r"^Frame · frame \d+/12")).first.wait_for()
        assert engine.wait_idle(30)
        k = engine.view.live_frame.index
        assert k > k0 and gui.picture.value == PICTURES[1] and gui.frame.visible
        assert not gui.composite.visible
        page.get_by_text(re.compile(rf"^Frame · frame {k + 1}/12")).first.wait_for()
        shot = artifacts_dir(tmp_path) / "modar-viewer-frame-1280x720.png"
        page.screenshot(path=str(shot))
        print(f"\nmodar-viewer screenshot: {shot}")
        assert rest_on(page, slider_thumb(page, "Lens voltage (V)")) == []

        # The sweep's caption gives its ends; dragging the low end moves it.
        lo0 = engine.params.sweep_lo
        page.get_by_text(re.compile(rf"^{lo0:.2f}–\d+\.\d\d V · .* all 12 frames")).first.wait_for()
        target = page.get_by_text("Sweep (V)", exact=True).first.get_attribute("for")
        low_end = page.locator(f"[id='{target}'] .multi-slider-thumb").first
        drag(page, low_end, 80)
        assert wait_for(lambda: engine.params.sweep_lo > lo0, 20) and engine.wait_idle(30)
        lo1 = min(engine.params.sweep_lo, engine.params.sweep_hi)
        page.get_by_text(
            re.compile(rf"^{lo1:.2f}–\d+\.\d\d V · .* \d+ of 12 frames")
        ).first.wait_for()
        assert rest_on(page, low_end) == []

        for label in KEY_CONTROLS[2:]:
            drag(page, slider_thumb(page, label), 25)
            assert engine.wait_idle(30)
            assert rest_on(page, slider_thumb(page, label)) == [], label

        # A dropdown keeps its hint: it opens on a resting pointer and closes when it leaves.
        method = page.locator(
            f"[id='{page.get_by_text('Method', exact=True).first.get_attribute('for')}']"
        )
        assert rest_on(page, method) != []
        page.mouse.move(600, 400)  # onto the 3D view
        page.wait_for_timeout(600)
        assert visible_tooltips(page) == []

        # Back to the composite from the dropdown, as a visitor would.
        target = page.get_by_text("Picture", exact=True).first.get_attribute("for")
        page.locator(f"[id='{target}']").click()
        page.get_by_role("option", name=PICTURES[0]).click()
        assert wait_for(lambda: gui.picture.value == PICTURES[0], 20)
        page.get_by_text("All-in-focus composite", exact=True).first.wait_for()
        assert gui.composite.visible and not gui.frame.visible
    finally:
        page.close()
