"""The first view of real photos in a real browser, with no control touched (issue 16).

The bundled pcb demo (1024×768) and, when the shared data folder is on this machine, the same
stack at its full 3 MP open in headless Chromium at 1280×720 and 1600×1000: the key controls are
on screen, the cloud fills the 3D view (not a speck behind a frustum, not blobs) and the
screenshots go to $MODAR_ARTIFACTS for a person to look at. Skipped when /usr/bin/chromium is
absent; the 3 MP case also when ../shared/data/focus-stack-pcb is.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_viewer_browser import ARGS, CHROMIUM, TIMEOUT_MS
from test_viewer_browser_layout import artifacts_dir, assert_on_screen

from modar.stack import load_stack
from modar.stackinit import init_stack
from modar_viewer.testing import running_viewer, wait_for

pytestmark = pytest.mark.skipif(
    not CHROMIUM.exists(),
    reason="needs Debian's chromium at /usr/bin/chromium (apt-get install chromium)",
)

ROOT = Path(__file__).resolve().parents[1]
SHARED_PCB = [
    ROOT.parent / "shared" / "data" / "focus-stack-pcb",
    Path("/work/shared/data/focus-stack-pcb"),
]
SIZES = [(1280, 720), (1600, 1000)]


def pcb_3mp(tmp: Path) -> Path | None:
    """The shared pcb stack (7 × 2048×1536 JPEG) in ``tmp`` with a nominal stack.json, if here."""
    src = next((p for p in SHARED_PCB if p.is_dir()), None)
    if src is None:
        return None
    tmp.mkdir(parents=True, exist_ok=True)
    for p in sorted(src.glob("*.jpg")):
        shutil.copy(p, tmp / p.name)
    init_stack(tmp, near_mm=250.0, far_mm=400.0)
    return tmp


def cloud_share(png: bytes) -> float:
    """Share of the 3D canvas that is not its dark clear colour: how much of the view the cloud
    (and the overlays) fill."""
    import cv2

    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(np.int16)
    background = np.median(img[:8, :8].reshape(-1, 3), axis=0)  # a corner: the clear colour
    return float((np.abs(img - background).max(axis=2) > 24).mean())


def look(browser, server, gui, stack, name: str, size: tuple[int, int], tmp_path: Path) -> None:
    """Open the page at ``size``, check the first view, keep its screenshot.

    A page whose cloud stays under a third of the view is kept as an artefact and opened once
    more: in 2 of 10 full runs of the suite on 2026-12-25 (never alone, never under load alone)
    Chromium's software WebGL drew the 3 MP cloud at 1600×1000 over 27 % of the view for the
    whole minute, where every other run drew 53 %. A view that is wrong on every page still
    fails."""
    width, height = size
    for attempt, wait_s in ((1, 30), (2, 60)):
        page = browser.new_page(viewport={"width": width, "height": height})
        try:
            low = _low_cover(page, server, gui, stack, size, wait_s)
            tail = "" if low is None else f"-low-{attempt}"
            shot = artifacts_dir(tmp_path) / f"modar-viewer-{name}-{width}x{height}{tail}.png"
            page.screenshot(path=str(shot))
        finally:
            page.close()
        if low is None:
            print(f"\nmodar-viewer first view of {name}: {shot}")
            return
        print(f"\n{name} at {width}×{height}, page {attempt}: the cloud fills {low:.0%}: {shot}")
    pytest.fail(
        f"{name} at {width}×{height}: the cloud fills {low:.0%} of the 3D view on two pages"
    )


def _low_cover(page, server, gui, stack, size: tuple[int, int], wait_s: float) -> float | None:
    """Load the page and check its controls; ``None`` once the cloud fills over a third of the
    3D view (it arrives after the page), else the share it filled after ``wait_s``."""
    width, height = size
    page.set_default_timeout(TIMEOUT_MS)
    page.goto(f"http://127.0.0.1:{server.get_port()}/")
    page.get_by_text(re.compile(rf"of {len(stack)} frames")).first.wait_for()
    labels = [gui.setting.label, gui.sweep.label, gui.sigma.label, gui.threshold.label]
    assert_on_screen(page, labels, width, height)
    canvas = page.locator("canvas").first
    share = lambda: cloud_share(canvas.screenshot(type="png"))  # noqa: E731
    return None if wait_for(lambda: share() > 0.3, wait_s) else share()


def first_view(stack_path: Path, name: str, tmp_path: Path) -> None:
    sync_api = pytest.importorskip("playwright.sync_api")
    stack = load_stack(stack_path)
    with (
        running_viewer(stack, timeout=300) as (server, gui, engine),
        sync_api.sync_playwright() as p,
    ):
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            for size in SIZES:
                look(browser, server, gui, stack, name, size, tmp_path)
        finally:
            browser.close()
    # Points sized to cover their cell of the decimation grid, at the stack's pixel footprint;
    # the camera's frustum small beside the scene.
    assert gui.point_size.value == pytest.approx(engine.params.point_size_mm)
    assert gui.frustum.scale < 0.1 * float(stack.distances_mm.min()) / 1000.0


def test_the_bundled_pcb_demo_opens_to_a_readable_view(tmp_path):
    from modar_assets import PCB_STACK

    first_view(Path(PCB_STACK), "pcb-demo", tmp_path)


def test_a_3mp_real_stack_opens_to_a_readable_view(tmp_path):
    stack = pcb_3mp(tmp_path / "pcb")
    if stack is None:
        pytest.skip("../shared/data/focus-stack-pcb is not on this machine")
    first_view(stack, "pcb-3mp", tmp_path)
