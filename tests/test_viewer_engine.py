"""The viewer's engine and pure computations, without a browser or a viser server.

Every wait is bounded by a timeout; no assertion is on wall time.
"""

from __future__ import annotations

import io
import math

import cv2
import numpy as np
import pytest

from modar.optics import A25H0_DEFAULT, LiquidLens
from modar.stack import load_stack
from modar_viewer import compute
from modar_viewer.engine import Engine
from modar_viewer.params import default_params
from modar_viewer.sources import (
    Frame,
    RecordedSource,
    SimulatedSource,
    Source,
    finite_focus_limits,
)
from modar_viewer.testing import simulated_stack

TIMEOUT_S = 60.0


@pytest.fixture(scope="module")
def stack():
    return simulated_stack(width=160, height=120, n_planes=8)


@pytest.fixture
def engine(stack):
    # The thesis method (per-pixel LoG, winning plane, gray-level threshold): these tests check
    # Algorithm 1's exact answers; tests/test_viewer_methods.py checks the other presets.
    eng = Engine(
        RecordedSource(stack), params=default_params(RecordedSource(stack), method="thesis")
    )
    eng.start()
    assert eng.wait_idle(TIMEOUT_S)
    yield eng
    eng.stop()


def settle(engine: Engine, **changes) -> None:
    engine.set(**changes)
    assert engine.wait_idle(TIMEOUT_S), "the worker did not go idle"


# --------------------------------------------------------------------------- pure functions


def test_select_frames_keeps_the_range_and_thins_evenly():
    settings = np.array([30.0, 31.0, 32.0, 33.0, 34.0, 35.0])
    assert compute.select_frames(settings, 31.0, 34.0, 10) == [1, 2, 3, 4]
    assert compute.select_frames(settings, 34.0, 31.0, 10) == [1, 2, 3, 4]  # either order
    assert compute.select_frames(settings, 30.0, 35.0, 3) == [0, 2, 5] or compute.select_frames(
        settings, 30.0, 35.0, 3
    ) == [0, 3, 5]
    with pytest.raises(ValueError, match="holds 1 frame"):
        compute.select_frames(settings, 31.9, 32.1, 5)


def test_pick_pixel_finds_the_pixel_a_ray_goes_through():
    K = np.array([[100.0, 0.0, 15.5], [0.0, 100.0, 11.5], [0.0, 0.0, 1.0]])
    depth = np.full((24, 32), 800.0, np.float32)
    depth[:, 20:] = 500.0  # a nearer block must win when it is in the way
    from modar.cloud import points_from_depth

    pts_mm, _ = points_from_depth(depth, K)
    pts_m = pts_mm * 1e-3

    def through(u: int, v: int) -> np.ndarray:
        z = depth[v, u] * 1e-3
        return np.array([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])

    origin = np.array([-0.3, -0.2, -0.5])  # behind, above and left of the rig
    for u, v in [(3, 4), (25, 20), (16, 12)]:
        assert compute.pick_pixel(origin, through(u, v) - origin, pts_m, K, depth.shape) == (u, v)
    # Seen from the right, the near block (u ≥ 20, 500 mm) hides pixel (16, 12) of the far wall:
    # the ray stops at the block, at its pixel (30, 3).
    right = np.array([0.3, -0.2, -0.5])
    assert compute.pick_pixel(right, through(16, 12) - right, pts_m, K, depth.shape) == (30, 3)
    assert compute.pick_pixel((0, 0, 0), (0, 0, -1), pts_m, K, depth.shape) is None  # looking away


def test_rejected_pixels_are_hatched_on_the_picture_and_tinted_in_the_cloud_colours():
    rejected = np.zeros((40, 60), bool)
    rejected[10:30, 20:50] = True
    depth = np.linspace(400, 800, 40 * 60, dtype=np.float32).reshape(40, 60)  # dense: all known
    plain, rng = compute.depth_picture(depth, colormap="turbo", range_mm=None)
    marked, rng2 = compute.depth_picture(depth, colormap="turbo", range_mm=None, rejected=rejected)
    assert rng == rng2
    painted = (marked != plain).any(axis=-1)
    assert (marked[painted] == compute.REJECTED_RGB).all()
    assert (
        painted[:, :60][rejected].mean() == pytest.approx(0.5, abs=0.05)
        and not painted[:, :60][~rejected].any()
    )
    assert not painted[:, 60:].any()  # the colour bar is left alone
    # A frame wider than the panel: the mask is sampled on the depth's own grid.
    big = np.kron(rejected, np.ones((20, 20), bool))
    wide, _ = compute.depth_picture(
        np.kron(depth, np.ones((20, 20), np.float32)), colormap="turbo", range_mm=rng, rejected=big
    )
    small = cv2.resize(
        big.astype(np.uint8), (wide.shape[1] - 72, wide.shape[0]), interpolation=cv2.INTER_NEAREST
    )
    hit = (wide[:, : small.shape[1]] == compute.REJECTED_RGB).all(axis=-1)
    assert hit.any() and not hit[small == 0].any()
    # The cloud's colours: uint16 gray in, 8-bit RGB out; only the rejected pixels change.
    gray16 = np.full((40, 60), 40_000, np.uint16)
    out = compute.mark_rejected(gray16, rejected)
    assert out.shape == (40, 60, 3) and out.dtype == np.uint8
    assert (out[~rejected] == 40_000 >> 8).all()
    tint = out[rejected][0].astype(int)
    assert tint[0] > 156 and tint[1] < 156 and tint[2] > 156  # towards magenta
    rgb = np.full((40, 60, 3), 7, np.uint8)
    assert compute.mark_rejected(rgb, rejected) is not rgb and (rgb == 7).all()  # a copy


def test_camera_pose_is_behind_and_above_the_rig():
    pts = np.array([[0.0, 0.0, 1.0], [0.1, 0.05, 1.2]], np.float32)
    position, look_at = compute.camera_pose_for(pts)
    assert position[2] < 0 and position[1] < 0  # behind (−z) and above (−y, the frame's y is down)
    assert look_at[2] > 0.9


# --------------------------------------------------------------------------- sources


def test_recorded_source_picks_the_nearest_frame(stack):
    src = RecordedSource(stack)
    assert isinstance(src, Source)
    for k in (0, 3, len(stack) - 1):
        frame = src.frame_at(float(stack.settings[k]) + 1e-3)
        assert isinstance(frame, Frame) and frame.index == k
        assert frame.focus_distance_mm == pytest.approx(stack.distances_mm[k])
    sub = src.sweep(stack.settings[[1, 2, 5]])
    assert list(sub.distances_mm) == list(stack.distances_mm[[1, 2, 5]])


def test_simulated_source_renders_at_the_lens_focus():
    src = SimulatedSource("thesis-scene", width=96, height=72, n_layers=12)
    assert isinstance(src, Source) and src.can_capture and src.stack is None
    lo, hi = src.setting_limits
    assert src.lens.min_volts <= lo < hi <= src.lens.max_volts
    frame = src.frame_at(34.0)
    assert frame.image.shape == (72, 96, 3) and frame.image.dtype == np.uint8
    assert frame.focus_distance_mm == pytest.approx(src.lens.focus_distance_mm(34.0))
    swept = src.sweep([33.0, 34.0, 35.0])
    assert len(swept) == 3 and src.stack is swept and swept.setting_kind == "volts"


def test_the_simulated_rig_spans_only_volts_with_a_real_plane_in_focus():
    lens = A25H0_DEFAULT  # −3 dpt focuses at infinity: 29.11 V; 24 V would be beyond it
    assert finite_focus_limits(lens, (24.0, 70.0)) == (29.2, 70.0)
    assert math.isfinite(lens.focus_distance_mm(29.2)) and math.isinf(lens.focus_distance_mm(29.1))
    assert finite_focus_limits(lens, (30.0, 70.0)) == (30.0, 70.0)  # finite at both ends
    assert finite_focus_limits(lens, (24.0, 29.0)) == (24.0, 29.0)  # never finite: left alone
    falling = LiquidLens(volts_to_dpt=(13.0 + 24.0 * 18.0 / 46.0, -18.0 / 46.0))  # power falls
    lo, hi = finite_focus_limits(falling, (24.0, 70.0))
    assert lo == 24.0 and hi == pytest.approx(64.8) and math.isfinite(falling.focus_distance_mm(hi))
    assert math.isinf(falling.focus_distance_mm(hi + 0.1))
    src = SimulatedSource("thesis-scene", width=96, height=72, n_layers=12)
    assert src.setting_limits == (29.2, 70.0) and src.rig.limits == (24.0, 70.0)


# --------------------------------------------------------------------------- engine effects


def test_first_view_has_everything_a_visitor_sees(engine, stack):
    v = engine.view
    assert (
        v.composite_image is not None and v.depth_image is not None and v.overhead_image is not None
    )
    assert v.cloud_points_m is not None and v.cloud_points_m.shape[0] > 0
    assert v.cloud_colors.shape == v.cloud_points_m.shape and v.cloud_colors.dtype == np.uint8
    assert v.camera_pose is not None and v.source.n_frames == len(stack)
    assert v.status.n_used == len(stack) and v.status.error is None
    # metres in the camera frame: z = depth / 1000
    z = v.cloud_points_m[:, 2]
    d0, d1 = stack.distances_mm.min() / 1000, stack.distances_mm.max() / 1000
    assert z.min() >= d0 - 1e-3 and z.max() <= d1 + 1e-3


def test_raising_the_threshold_lowers_points_and_fill_without_new_focus_measures(engine):
    settle(engine, threshold=0.5)
    before = engine.view
    calls = engine.measure_calls
    settle(engine, threshold=8.0)
    after = engine.view
    assert after.status.fill_rate < before.status.fill_rate
    assert after.cloud_points_m.shape[0] < before.cloud_points_m.shape[0]
    assert after.result.method.select.min_response == 8.0  # the thesis' threshold is in gray levels
    assert after.state is before.state  # the selection only: the same sweep
    assert engine.measure_calls == calls  # no frame was measured again


def test_a_sigma_change_changes_the_response_map(engine, stack):
    before = engine.view
    calls = engine.measure_calls
    settle(engine, sigma_px=3.0)
    after = engine.view
    assert not np.array_equal(after.live_response_image, before.live_response_image)
    assert not np.array_equal(after.state.best, before.state.best)
    assert engine.measure_calls - calls == len(stack)  # every frame once, the live one shared
    assert after.result.method.measure.sigma_px == 3.0  # the thesis' sigma is the LoG's


def test_sweep_range_change_reuses_the_cached_responses(engine, stack):
    calls = engine.measure_calls
    lo, hi = float(stack.settings[2]), float(stack.settings[5])
    settle(engine, sweep_lo=lo, sweep_hi=hi)
    v = engine.view
    assert v.status.n_used == 4 and list(v.selection) == [2, 3, 4, 5]
    assert engine.measure_calls == calls
    assert v.result.distances_mm.tolist() == pytest.approx(stack.distances_mm[2:6].tolist())


def test_display_changes_do_not_measure_again(engine):
    calls = engine.measure_calls
    cloud = engine.view.cloud_points_m
    settle(engine, point_size_mm=6.0)
    assert engine.view.cloud_points_m is cloud  # point size: the handle only
    assert engine.view.point_size_m == pytest.approx(0.006)
    depth_before = engine.view.depth_image
    settle(engine, colormap="viridis")
    assert not np.array_equal(engine.view.depth_image, depth_before)
    settle(engine, depth_auto=False, depth_range_mm=(300.0, 900.0))
    assert engine.view.depth_range_mm == (300.0, 900.0)
    settle(engine, color_by="depth", max_points=5_000)
    assert engine.view.cloud_points_m.shape[0] <= 5_000
    assert engine.measure_calls == calls


def test_the_voltage_setting_picks_the_expected_frame(engine, stack):
    for k in (1, 6):
        settle(engine, setting=float(stack.settings[k]) + 0.004)
        frame = engine.view.live_frame
        assert frame.index == k
        assert frame.focus_distance_mm == pytest.approx(stack.distances_mm[k])
        assert np.array_equal(frame.image, stack.image(k))


def test_focus_curve_of_a_pixel_marks_the_winner(engine):
    settle(engine, threshold=0.0)
    r, best = engine.view.result, engine.view.state.best
    v_, u_ = np.unravel_index(np.argmax(best), best.shape)
    settle(engine, pick_px=(int(u_), int(v_)))
    c = engine.view.curve
    assert (c.u, c.v) == (u_, v_)
    assert len(c.response) == len(r.distances_mm)
    assert (
        c.winner == int(np.argmax(c.response)) == int(r.index[v_, u_])
    )  # the thesis: the winning plane
    assert c.depth_mm == pytest.approx(r.distances_mm[c.winner])
    assert c.response[c.winner] == pytest.approx(best[v_, u_])
    assert c.measured and c.unit == "gray levels"
    settle(
        engine, threshold=float(best[v_, u_]) + 1.0
    )  # above the winner: not measured, the line above it
    c = engine.view.curve
    assert (
        not c.measured
        and np.isnan(c.depth_mm)
        and c.threshold == pytest.approx(float(best[v_, u_]) + 1.0)
    )


def test_latest_values_win(engine):
    for s in (0.5, 1.0, 2.0, 2.5, 1.25):
        engine.set(sigma_px=s)
    assert engine.wait_idle(TIMEOUT_S)
    v = engine.view
    assert v.params.sigma_px == 1.25 and v.result.method.measure.sigma_px == 1.25


def test_drag_sends_a_preview_then_the_full_cloud(stack):
    seen: list[tuple[int, bool]] = []
    eng = Engine(RecordedSource(stack), settle_s=0.3, preview_points=500)
    eng.connect(
        lambda view, changed: (
            seen.append((view.cloud_points_m.shape[0], view.cloud_preview))
            if "cloud_points_m" in changed
            else None
        )
    )
    eng.start()
    try:
        assert eng.wait_idle(TIMEOUT_S)
        seen.clear()
        eng.set(threshold=1.0)
        eng.set(threshold=1.5)  # at once after the first: a drag
        assert eng.wait_idle(TIMEOUT_S)
        assert seen and seen[-1][1] is False  # it ends on the full cloud
        if len(seen) > 1:  # the preview, when the worker saw the drag in time, is decimated
            assert all(n <= 500 for n, preview in seen if preview)
        assert eng.view.cloud_points_m.shape[0] > 500
    finally:
        eng.stop()


def test_a_bad_request_shows_an_error_and_the_worker_carries_on(engine, stack):
    s = float(stack.settings[3])
    settle(engine, sweep_lo=s, sweep_hi=s)  # one frame: no depth from focus
    assert "widen it" in engine.view.status.error
    settle(engine, sweep_lo=float(stack.settings[0]), sweep_hi=float(stack.settings[-1]))
    assert engine.view.status.error is None and engine.view.status.n_used == len(stack)


def test_open_stack_bad_path_is_an_error_good_path_switches(engine, tmp_path, stack):
    engine.open_stack(str(tmp_path / "nowhere"))
    assert engine.wait_idle(TIMEOUT_S)
    assert "no such stack folder" in engine.view.status.error
    other = simulated_stack(width=96, height=72, n_planes=5, seed=3)
    other.save(tmp_path / "other")
    engine.open_stack(str(tmp_path / "other"))
    assert engine.wait_idle(TIMEOUT_S)
    v = engine.view
    assert v.status.error is None and v.source.n_frames == 5 and v.result.depth_mm.shape == (72, 96)


def test_save_stack_writes_the_frames_in_use(engine, stack, tmp_path):
    settle(engine, sweep_lo=float(stack.settings[1]), sweep_hi=float(stack.settings[4]))
    engine.save_stack(str(tmp_path / "saved"))
    assert engine.wait_idle(TIMEOUT_S)
    assert "saved 4 frames" in engine.view.status.message
    back = load_stack(tmp_path / "saved")
    assert back.distances_mm.tolist() == pytest.approx(stack.distances_mm[1:5].tolist())
    engine.save_stack(str(tmp_path / "saved"))  # exists: refused without overwrite
    assert engine.wait_idle(TIMEOUT_S)
    assert "already exists" in engine.view.status.error


def test_export_ply_reads_back_with_every_measured_pixel(engine, tmp_path):
    import trimesh

    name, data = engine.export("PLY")
    path = tmp_path / name
    path.write_bytes(data)
    mesh = trimesh.load(path)
    result = engine.view.result
    assert len(mesh.vertices) == int(result.valid.sum())
    assert np.nanmax(result.depth_mm) == pytest.approx(float(np.max(mesh.vertices[:, 2])), rel=1e-5)

    name, data = engine.export("Depth PNG")
    depth = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == result.depth_mm.shape
    assert ((depth > 0) == result.valid).all()
    name, data = engine.export("Composite PNG")
    assert (
        cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR).shape[:2]
        == result.depth_mm.shape
    )
    name, data = engine.export("Mesh GLB")
    import trimesh

    mesh = trimesh.load(io.BytesIO(data), file_type="glb", force="mesh")
    assert name.endswith(".glb") and len(mesh.faces) > 0
    depth = engine.view.result.depth_mm
    assert (
        np.nanmin(depth) - 1
        <= mesh.vertices[:, 2].min()
        <= mesh.vertices[:, 2].max()
        <= np.nanmax(depth) + 1
    )
    with pytest.raises(ValueError, match="unknown export"):
        engine.export("OBJ")


def test_simulated_engine_captures_on_start_and_on_request():
    src = SimulatedSource("thesis-scene", width=96, height=72, n_layers=12)
    eng = Engine(src)
    eng.start()
    try:
        assert eng.wait_idle(TIMEOUT_S)
        assert eng.view.status.n_frames == 24 and "captured 24 frames" in eng.view.status.message
        live = eng.view.live_frame
        assert live.index is None and live.focus_distance_mm == pytest.approx(
            src.lens.focus_distance_mm(live.setting)
        )
        eng.set(planes=6)
        eng.capture()
        assert eng.wait_idle(TIMEOUT_S)
        assert (
            eng.view.status.n_frames == 6
            and eng.view.result is not None
            and len(eng.view.result.distances_mm) == 6
        )
    finally:
        eng.stop()


def test_recorded_source_cannot_capture(engine):
    engine.capture()
    assert engine.wait_idle(TIMEOUT_S)
    assert "cannot capture" in engine.view.status.error


def test_unknown_measure_is_an_error(engine):
    settle(engine, measure="nope")
    assert "unknown focus measure" in engine.view.status.error
    settle(engine, measure="log")
    assert engine.view.status.error is None


def test_stack_without_camera_gets_a_guessed_intrinsics(stack):
    from modar.stack import FocalStack

    bare = FocalStack.from_arrays(
        [stack.image(i) for i in range(len(stack))], settings=list(stack.distances_mm)
    )
    eng = Engine(RecordedSource(bare)).start()
    try:
        assert eng.wait_idle(TIMEOUT_S)
        assert eng.view.source.intrinsics_guessed and eng.view.cloud_points_m.shape[0] > 0
        assert math.isclose(eng.view.source.fov_y_rad, eng.view.source.fov_y_rad)
    finally:
        eng.stop()


def test_pictures_are_made_at_the_width_the_image_panel_shows_them():
    from modar_viewer import compute
    from modar_viewer.gui import IMAGES_WIDTH_PX

    assert compute.DISPLAY_WIDTH_PX == IMAGES_WIDTH_PX  # no bigger picture than the panel shows
    big = np.zeros((1536, 2048, 3), np.uint8)
    assert compute.to_display_rgb(big).shape == (240, IMAGES_WIDTH_PX, 3)
    small = np.zeros((96, 128, 3), np.uint8)
    assert compute.to_display_rgb(small).shape == (96, 128, 3)  # never blown up


def test_the_memo_holds_no_more_than_its_byte_budget_however_many_changes(engine):
    """Each new threshold adds results; the memo drops the oldest so that what it holds stays
    within its budget plus the running pass's own (a 3 MP stack would otherwise grow by a result
    per change), and every pass still succeeds."""
    from modar_viewer.engine import MEMO_BYTES

    assert engine.memo.max_bytes == MEMO_BYTES
    engine.memo.clear()
    settle(engine, threshold=1.25)
    one_pass = engine.memo.nbytes  # everything one pass computes on this 160×120 stack
    assert one_pass > 0
    engine.memo.max_bytes = int(2.5 * one_pass)
    for i in range(12):
        settle(engine, threshold=1.5 + 0.5 * i)
        assert engine.view.status.error is None
        assert engine.memo.nbytes <= engine.memo.max_bytes + one_pass


def test_without_a_camera_block_the_viewer_guesses_the_intrinsics_modar_depth_does():
    from modar.cli_depth import _intrinsics
    from modar.stackmeta import ASSUMED_HFOV_DEG

    K, guessed = compute.intrinsics_or_guess(None, 1024, 768)
    assert guessed
    np.testing.assert_allclose(K, _intrinsics(None, 1024, 768, ASSUMED_HFOV_DEG, []))
    assert K[0, 0] == pytest.approx(512 / np.tan(np.radians(ASSUMED_HFOV_DEG / 2)))


def test_the_freed_heap_goes_back_once_the_viewer_rests(engine, monkeypatch):
    """Not after every pass (the next one would fault its pages in afresh) but when no change
    came for TRIM_IDLE_S, or at once after a pass that swept."""
    import time

    import modar_viewer.engine as engine_module

    trims: list[float] = []
    monkeypatch.setattr(engine_module, "release_free_memory", lambda: trims.append(1.0) or True)
    monkeypatch.setattr(engine_module, "TRIM_IDLE_S", 600.0)
    for t in (1.0, 2.0, 3.0):
        settle(engine, threshold=t)
    assert trims == []  # three passes, no rest yet
    settle(engine, sigma_px=1.25)  # a new sweep: its temporaries go back at once
    assert trims == [1.0]
    trims.clear()
    monkeypatch.setattr(engine_module, "TRIM_IDLE_S", 0.0)
    settle(engine, threshold=4.0)
    deadline = time.monotonic() + TIMEOUT_S
    while not trims and time.monotonic() < deadline:
        time.sleep(0.01)
    assert trims  # the rest came: given back
    assert engine.wait_idle(TIMEOUT_S) and engine.view.result is not None
