"""The viser GUI in-process: set handle values as a browser would, check the handles that follow.

A real server runs on a free port; there is no browser here (see test_viewer_browser.py).
Every wait is bounded; no assertion is on wall time.
"""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from modar.stack import load_stack
from modar_viewer.files import DataDir
from modar_viewer.gui import PICTURES
from modar_viewer.params import View
from modar_viewer.sources import SimulatedSource
from modar_viewer.testing import http_ok, published_after, running_viewer, simulated_stack, wait_for
from modar_viewer.texts import live_caption, out_of_range

TIMEOUT_S = 60.0


@pytest.fixture(scope="module")
def stack():
    return simulated_stack(width=160, height=120, n_planes=8)


@pytest.fixture
def viewer(stack):
    with running_viewer(stack) as (server, gui, engine):
        yield server, gui, engine


def change(engine, handle, value):
    """Set a GUI handle as a browser would and wait for the view that answers it."""
    rev = engine.view.revision
    handle.value = value
    return published_after(engine, rev, TIMEOUT_S)


def test_first_load_fills_every_handle(viewer, stack):
    server, gui, engine = viewer
    assert http_ok(server.get_port())
    assert (
        gui._cloud is not None
        and gui._cloud.points.shape[0] == engine.view.cloud_points_m.shape[0] > 0
    )
    assert gui.composite.image.shape[1] == 160 and gui.depth.image.shape[1] > 160  # + colour bar
    assert "8** of 8 frames" in gui.status.content and "fill" in gui.status.content
    assert "LoG" in gui.about.content and "f = 12 mm" in gui.about.content
    assert gui.setting.min <= stack.settings.min() and gui.setting.max >= stack.settings.max()
    assert tuple(server.initial_camera.look_at) == pytest.approx(tuple(engine.view.camera_pose[1]))


def test_threshold_lowers_the_point_count_and_fill_rate(viewer):
    server, gui, engine = viewer
    change(
        engine, gui.method, "thesis"
    )  # one click away; the default method's dense output fills every pixel
    assert (
        engine.params.measure == "log" and gui.measure.value == "log" and gui.peak.value == "none"
    )
    assert gui.threshold.label == "Threshold (gray levels)" and gui.sigma.label == "LoG sigma (px)"
    change(engine, gui.threshold, 0.5)
    n0, fill0 = gui._cloud.points.shape[0], engine.view.status.fill_rate
    status0 = gui.status.content
    change(engine, gui.threshold, 10.0)
    assert gui._cloud.points.shape[0] < n0
    assert engine.view.status.fill_rate < fill0
    assert (
        gui.status.content != status0
        and f"{100 * engine.view.status.fill_rate:.1f} %" in gui.status.content
    )
    assert gui._cloud.colors.shape == gui._cloud.points.shape  # points and colours from one message


def test_sigma_changes_the_response_image(viewer):
    server, gui, engine = viewer
    before = gui.response.image.copy()
    change(engine, gui.sigma, 3.5)
    assert not np.array_equal(gui.response.image, before)
    assert (
        engine.view.result.method.measure.window_sigma_px == 3.5
    )  # the default's: the energy's window
    assert "gray levels²" in gui.response_text.content


def test_the_measure_dropdown_relabels_sigma_and_threshold(viewer):
    server, gui, engine = viewer
    assert (
        gui.sigma.label == "Energy window sigma (px)"
        and gui.threshold.label == "Peak threshold (dB)"
    )
    change(engine, gui.measure, "log")
    assert gui.sigma.label == "LoG sigma (px)" and gui.threshold.label == "Threshold (gray levels)"
    assert (
        gui.sigma.value == engine.params.sigma_px == 1.5
        and gui.threshold.value == engine.params.threshold == 1.0
    )
    assert (
        engine.view.result.method.measure.kind == "log" and engine.view.status.method == "default*"
    )
    change(engine, gui.threshold, 6.0)
    assert engine.view.result.method.select.min_response == 6.0
    change(
        engine, gui.method, "thesis"
    )  # the dropdown still says "default": another preset, then back
    change(engine, gui.method, "default")
    assert gui.measure.value == "laplacian-energy" and gui.threshold.label == "Peak threshold (dB)"
    assert engine.view.status.method == "default"


def test_voltage_slider_picks_the_expected_frame(viewer, stack):
    server, gui, engine = viewer
    k = 2
    change(engine, gui.setting, round(float(stack.settings[k]), 2))
    assert engine.view.live_frame.index == k
    assert f"frame {k + 1}/8" in gui.live_line.content
    assert f"{stack.distances_mm[k]:.0f} mm" in gui.live_line.content


def test_point_size_touches_only_the_handle(viewer):
    server, gui, engine = viewer
    cloud = gui._cloud
    change(engine, gui.point_size, 7.0)
    assert gui._cloud is cloud and cloud.point_size == pytest.approx(0.007)


def test_export_sends_a_ply_download(viewer, tmp_path):
    import trimesh

    server, gui, engine = viewer
    sent = []
    server.send_file_download = lambda name, data, *a, **k: sent.append((name, data))
    gui.export.value = "Depth PNG"  # a button group answers each new value
    gui.export.value = "PLY"
    assert [name for name, _ in sent] == ["modar-depth-mm.png", "modar-cloud.ply"]
    (tmp_path / "cloud.ply").write_bytes(sent[-1][1])
    # The default method's dense output: every pixel; the sparse output: the measured ones.
    assert (
        len(trimesh.load(tmp_path / "cloud.ply").vertices)
        == int(np.isfinite(engine.view.result.depth_mm).sum())
        == 160 * 120
    )
    change(engine, gui.threshold, 1.0)  # dB: the default measures every pixel at 0
    change(engine, gui.output, "sparse")
    gui.export.value = "Depth PNG"
    gui.export.value = "PLY"
    (tmp_path / "sparse.ply").write_bytes(sent[-1][1])
    assert (
        len(trimesh.load(tmp_path / "sparse.ply").vertices)
        == int(engine.view.result.valid.sum())
        < 160 * 120
    )


def test_a_bad_stack_path_is_told_to_the_one_who_asked_and_the_server_keeps_serving(
    viewer, tmp_path
):
    server, gui, engine = viewer
    gui.files = DataDir(tmp_path)
    gui.open_path.value = "no-such-stack"
    gui.open_button.value = True  # a click
    assert engine.wait_idle(TIMEOUT_S)
    assert (
        "no-such-stack: no such stack folder" in gui.notices[-1][2]
        and str(tmp_path) not in gui.notices[-1][2]
    )
    assert "Error" not in gui.status.content  # not on every visitor's screen
    assert http_ok(server.get_port())
    # … and a good one opens, resizing the controls to it.
    other = simulated_stack(width=96, height=72, n_planes=5, seed=2)
    other.save(tmp_path / "good")
    gui.open_path.value = str(tmp_path / "good")  # an absolute name inside the data folder is fine
    gui.open_button.value = True
    assert engine.wait_idle(TIMEOUT_S)
    assert "Error" not in gui.status.content and "5** of 5 frames" in gui.status.content
    assert gui.planes.max == 5 and gui.composite.image.shape[1] == 96
    assert (
        "opened good" in gui.status.content
        and str(tmp_path) not in gui.status.content + gui.about.content
    )


def test_clicking_the_cloud_shows_the_focus_curve(viewer):
    server, gui, engine = viewer
    assert not gui.pixel_folder.visible  # it appears, above the lens controls, with a pick
    v = engine.view
    i = int(np.argmin(v.cloud_points_m[:, 2]))  # aim at the nearest point: nothing can hide it
    target = v.cloud_points_m[i].astype(float)
    origin = np.zeros(3)  # from the rig's own centre of projection
    rev = v.revision
    gui._on_scene_click(
        SimpleNamespace(ray_origin=tuple(origin), ray_direction=tuple(target - origin), client=None)
    )
    published_after(engine, rev, TIMEOUT_S)
    c = engine.view.curve
    assert c is not None and gui.curve.visible and "mm" in gui.curve.title
    assert gui.pixel_folder.visible
    assert c.depth_mm == pytest.approx(target[2] * 1000, rel=1e-3)
    assert tuple(gui.pixel.value) == (c.u, c.v)
    assert len(gui.curve.data[0]) == engine.view.status.n_used


def test_save_stack_button_writes_an_atomic_stack(viewer, tmp_path):
    server, gui, engine = viewer
    gui.files = DataDir(tmp_path)
    gui.save_path.value = "saved"
    gui.save_button.value = True
    assert engine.wait_idle(TIMEOUT_S)
    assert "saved 8 frames to saved" in gui.status.content
    assert len(load_stack(tmp_path / "saved")) == 8


def test_toggles_hide_layers(viewer):
    server, gui, engine = viewer
    gui.show_cloud.value = False
    gui.show_frustum.value = False
    assert gui._cloud.visible is False and gui.frustum.visible is False
    change(engine, gui.threshold, 6.0)  # a new cloud keeps the choice
    assert gui._cloud.visible is False


def test_simulated_rig_captures_a_sweep():
    src = SimulatedSource("thesis-scene", width=96, height=72, n_layers=12)
    with running_viewer(src) as (server, gui, engine):
        assert gui.capture.visible and "24** of 24 frames" in gui.status.content
        gui.planes.value = 6
        gui.capture.value = True
        assert wait_for(lambda: engine.view.status.n_frames == 6, TIMEOUT_S) and engine.wait_idle(
            TIMEOUT_S
        )
        assert "6** of 6 frames" in gui.status.content and "captured 6 frames" in gui.status.content
        rev = engine.view.revision
        gui.setting.value = 35.0  # the live frame follows the lens
        published_after(engine, rev, TIMEOUT_S)
        assert engine.view.live_frame.setting == pytest.approx(35.0)
        assert "live frame · 35.00 V" in gui.live_line.content


def test_the_curve_title_says_measured_filled_or_not_measured():
    from modar_viewer.compute import FocusCurve
    from modar_viewer.gui import _curve_title
    from modar_viewer.params import View

    def title(depth_mm: float, measured: bool) -> str:
        c = FocusCurve(
            3,
            4,
            np.array([100.0, 200.0]),
            np.array([1.0, 2.0]),
            1,
            2.5,
            depth_mm,
            measured,
            "gray levels²",
        )
        return _curve_title(View(curve=c))

    assert title(200.0, True) == "pixel (3, 4): 200 mm"
    assert title(200.0, False) == "pixel (3, 4): 200 mm (filled)"
    assert (
        title(float("nan"), False)
        == "pixel (3, 4): not measured (its peak had to reach 2.5 gray levels²)"
    )


def test_the_3d_overlays_and_points_scale_with_the_scene():
    from modar_viewer.compute import point_footprint_mm, scene_scale_m

    # A PCB 100 mm away and a room 5 m away: the rig's overlays in proportion to each.
    assert scene_scale_m((100.0, 150.0)) == pytest.approx(100.0 / 15000.0)
    assert scene_scale_m((5000.0, 8000.0)) == pytest.approx(50 * scene_scale_m((100.0, 150.0)))
    # A point covers its pixel at the middle distance (3 MP, a 53° field, 200 000 points → stride 4).
    small = point_footprint_mm((100.0, 150.0), math.radians(53), (2048, 1536), 200_000)
    big = point_footprint_mm((4000.0, 6000.0), math.radians(53), (2048, 1536), 200_000)
    assert 0.1 <= small < 1.0 and 35 <= big / small <= 45  # 40× the distance (0.1 mm rounding)


def test_a_stack_opens_with_its_own_point_size_and_overlay_scale(viewer):
    server, gui, engine = viewer
    src = engine.view.source
    assert gui.frustum.scale == pytest.approx(src.distance_range_mm[0] / 15000.0)
    assert gui.point_size.value == engine.params.point_size_mm != 3.0
    # The slider spans up to ten footprints (at least 2 mm): the useful sizes fill its track.
    assert gui.point_size.max == max(2.0, math.ceil(10 * gui.point_size.value))


# --------------------------------------------------------------------------- issue 16: thresholds


def magenta(image: np.ndarray) -> np.ndarray:
    """The pixels painted in the rejected pixels' colour."""
    from modar_viewer.compute import REJECTED_RGB

    return (image == np.array(REJECTED_RGB, np.uint8)).all(axis=-1)


def test_rejected_pixels_show_in_dense_output_and_the_legend_says_what_the_status_says(viewer):
    from modar_viewer.compute import mark_rejected
    from modar_viewer.texts import shows_text

    server, gui, engine = viewer
    assert gui.mark_rejected.value is True  # on by default: the threshold's effect is visible
    change(engine, gui.threshold, 1.0)  # dB: rejects about a third of this stack
    v = engine.view
    rejected = ~v.result.valid
    assert v.status.fill_rate == 1.0 and 0.1 < rejected.mean() < 0.9  # dense: every pixel filled
    # The picture is the frame's own grid (160 px wide) beside its colour bar: the stripes lie on
    # rejected pixels only, and on about half of them (every other diagonal band).
    hatched = magenta(gui.depth.image[:, :160])
    assert hatched.any() and not (hatched & ~rejected).any()
    assert hatched.sum() == pytest.approx(0.5 * rejected.sum(), rel=0.1)
    # In the cloud (every pixel a point, raster order) the rejected points are tinted, the rest not.
    colors = np.asarray(gui._cloud.colors)
    want = mark_rejected(v.result.composite, rejected).reshape(-1, 3)
    np.testing.assert_array_equal(colors, want)
    assert not np.array_equal(colors[rejected.ravel()], v.result.composite[rejected].reshape(-1, 3))
    # One phrase in the status and in the legend: the measured share and how the rest looks.
    phrase = shows_text(v.status)
    assert phrase in gui.status.content and phrase in gui.depth_legend.content
    assert f"measured **{100 * v.status.measured_fill_rate:.1f} %**" in gui.status.content
    assert (
        f"the {100 * rejected.mean():.1f} % rejected are filled" in phrase and "hatched" in phrase
    )
    change(engine, gui.mark_rejected, False)
    assert not magenta(gui.depth.image[:, :160]).any()
    np.testing.assert_array_equal(np.asarray(gui._cloud.colors), v.result.composite.reshape(-1, 3))
    assert "not marked" in gui.depth_legend.content and "not marked" in gui.status.content


def test_a_threshold_that_rejects_everything_shows_an_empty_map_not_an_error(viewer):
    server, gui, engine = viewer
    change(engine, gui.threshold, float(gui.threshold.max))  # no focus curve passes
    v = engine.view
    assert v.status.error is None
    assert v.status.fill_rate == 0.0 and v.status.measured_fill_rate == 0.0
    assert not v.result.valid.any() and np.isnan(v.result.depth_mm).all()
    assert "0.0 %" in gui.status.content
    change(engine, gui.threshold, 0.0)  # and back: the map returns
    assert engine.view.status.fill_rate == 1.0 and engine.view.status.error is None


def test_a_method_without_fill_says_measured_only_in_the_status_and_the_legend(viewer):
    server, gui, engine = viewer
    change(engine, gui.method, "thesis")
    assert gui.output.value == "dense"  # the control, …
    for text in (gui.status.content, gui.depth_legend.content):  # … and what is actually shown
        assert "measured pixels only (the method fills nothing)" in text and "dense:" not in text
    rejected = ~engine.view.result.valid
    assert rejected.any() and magenta(gui.depth.image[:, :160])[rejected].any()


def test_a_method_switch_keeps_the_tuned_sigma_and_threshold_or_says_what_it_reset(viewer):
    server, gui, engine = viewer
    change(engine, gui.sigma, 2.5)
    change(engine, gui.threshold, 1.0)  # the default's energy window and dB threshold, tuned
    change(engine, gui.method, "fast")  # the same measure: both carry over
    assert (
        (gui.sigma.value, gui.threshold.value)
        == (2.5, 1.0)
        == (
            engine.params.sigma_px,
            engine.params.threshold,
        )
    )
    assert "kept your energy window sigma 2.5 px and peak threshold 1 dB" in gui.notices[-1][2]
    change(engine, gui.method, "thesis")  # the LoG: other units, the thesis' own values …
    assert (gui.sigma.value, gui.threshold.value) == (1.5, 1.0)
    note = gui.notices[-1][2]
    assert "LoG sigma 1.5 px" in note and "your energy window sigma 2.5 px" in note  # … said so
    assert note in gui.status.content  # every visitor's status says it too
    change(engine, gui.threshold, 6.0)  # the thesis' gray-level threshold, tuned
    change(engine, gui.method, "default")
    assert (gui.sigma.value, gui.threshold.value) == (2.5, 1.0)
    assert "restored your energy window sigma 2.5 px" in gui.notices[-1][2]
    change(engine, gui.method, "thesis")
    assert gui.threshold.value == engine.params.threshold == 6.0
    assert engine.view.result.method.select.min_response == 6.0


def test_the_compare_toggle_shows_the_thesis_depth_map_and_cloud(viewer):
    from modar_viewer.compute import COMPARE_RGB

    server, gui, engine = viewer
    assert not gui.compare.value and not gui.compare_depth.visible and gui._compare_cloud is None
    assert not gui.show_compare_cloud.visible  # its checkbox only comes with the compare
    change(engine, gui.compare, True)
    v = engine.view
    assert gui.compare_depth.visible and gui.compare_text.visible and gui.show_compare_cloud.visible
    assert gui.compare_depth.image.shape == gui.depth.image.shape
    assert v.compare_result.method.name == "thesis" and v.result.method.name == "default"
    n = int(v.compare_result.valid.sum())
    assert gui._compare_cloud.points.shape[0] == n  # the thesis' measured pixels (no fill)
    assert tuple(np.asarray(gui._compare_cloud.colors).ravel()) == COMPARE_RGB  # one colour
    assert f"{100 * n / v.compare_result.valid.size:.1f} %" in gui.compare_text.content
    assert "thesis" in gui.status.content.partition("compare:")[2]
    cloud, picture = gui._compare_cloud, gui.compare_depth.image
    change(
        engine, gui.threshold, 1.0
    )  # the method's threshold: the thesis' cloud is not sent again
    assert gui._compare_cloud is cloud and engine.view.compare_result is v.compare_result
    change(engine, gui.colormap, "viridis")  # … its picture follows the colormap
    assert not np.array_equal(gui.compare_depth.image, picture)
    gui.show_compare_cloud.value = False
    assert gui._compare_cloud.visible is False and gui._cloud.visible is True
    change(engine, gui.compare, False)
    assert not gui.compare_depth.visible and gui._compare_cloud is None
    assert "compare:" not in gui.status.content


def test_the_sweep_caption_gives_its_ends_and_what_they_select(viewer, stack):
    server, gui, engine = viewer
    lo, hi = stack.settings.min(), stack.settings.max()
    d = stack.distances_mm
    assert gui.sweep_line.content == (
        f"**{lo:.2f}–{hi:.2f} V** · {d.min():.0f}–{d.max():.0f} mm · all 8 frames"
    )
    ends = (round(float(np.sort(stack.settings)[2]), 2), round(float(hi), 2))
    change(engine, gui.sweep, ends)
    n = engine.view.status.n_used
    assert n < 8 and gui.sweep_line.content.startswith(f"**{ends[0]:.2f}–{ends[1]:.2f} V** · ")
    assert gui.sweep_line.content.endswith(f" · {n} of 8 frames")


def test_a_visitor_moving_the_lens_sees_its_frame_in_the_result_tab(viewer, stack):
    server, gui, engine = viewer
    assert gui.picture.value == PICTURES[0] and gui.composite.visible and not gui.frame.visible
    change(engine, gui.setting, round(float(stack.settings[2]), 2))  # the server's own: no switch
    assert gui.picture.value == PICTURES[0]
    gui._on_setting(SimpleNamespace(client=object()))  # … a visitor's move shows the frame
    assert gui.picture.value == PICTURES[1] and gui.frame.visible and gui.frame_text.visible
    assert not gui.composite.visible and not gui.composite_text.visible
    assert np.array_equal(gui.frame.image, gui.live.image)
    assert gui.frame_text.content == f"**Frame** · {gui.live_line.content}"
    assert "frame 3/8" in gui.frame_text.content
    gui.picture.value = PICTURES[0]
    assert gui.composite.visible and not gui.frame.visible


class _Client:
    """Stands for a browser tab: keeps the notifications it was sent, and which are on screen."""

    def __init__(self) -> None:
        self.sent: list[SimpleNamespace] = []

    def add_notification(self, title, body, **_):
        n = SimpleNamespace(title=title, body=body, shown=True)
        n.remove = lambda: setattr(n, "shown", False)
        self.sent.append(n)
        return n

    def shown(self) -> list[str]:
        return [n.body for n in self.sent if n.shown]


def test_a_typed_value_outside_a_control_is_refused_with_one_notification(viewer):
    server, gui, engine = viewer
    applied = []
    box = SimpleNamespace(label="Planes", value=1, min=2, max=12)  # what a number box holds
    checked = gui._in_range(box, lambda _: applied.append(box.value))
    tab = _Client()
    for typed in (1, 19):  # "1e9" typed: the box drops the e and sends 1, then 19
        box.value = typed
        checked(SimpleNamespace(client=tab))
    assert applied == [] and all(n.title == "Not applied" for n in tab.sent)
    [notice] = tab.shown()  # the second replaced the first
    assert notice.startswith("Planes: 19 is outside 2 … 12, not applied")
    box.value = 12  # leaving the box clamps it into the range: applied
    checked(SimpleNamespace(client=tab))
    assert applied == [12]
    box.value = 40  # the server's own values are never refused
    checked(SimpleNamespace(client=None))
    assert applied == [12, 40] and len(tab.sent) == 2


def test_out_of_range_checks_every_component_and_open_bounds():
    assert out_of_range("Lens voltage (V)", 30.0, 24.0, 70.0) is None
    assert out_of_range("Lens voltage (V)", 70.0 + 1e-12, 24.0, 70.0) is None  # float noise fits
    text = out_of_range("Lens voltage (V)", 19.0, 24.0, 70.0)
    assert text.startswith("Lens voltage (V): 19 is outside 24 … 70, not applied")
    assert "1e9 arrives as 19" in text
    assert out_of_range("Pixel (u, v)", (19.0, 200.0), (0.0, 0.0), (127.0, 95.0)).startswith(
        "Pixel (u, v): 200 is outside 0 … 95"
    )
    assert out_of_range("Pixel (u, v)", (19.0, 200.0), None, None) is None
    assert "-1 is below 0" in out_of_range("x", -1.0, 0.0, None)


def test_the_simulated_lens_slider_starts_where_the_focus_is_finite():
    src = SimulatedSource("thesis-scene", width=96, height=72, n_layers=12)
    v_inf = src.lens.volts_for_distance(math.inf)  # ~29.1 V: below it, focus beyond infinity
    with running_viewer(src) as (server, gui, engine):
        assert v_inf < gui.setting.min < v_inf + 0.11 and gui.sweep.min == gui.setting.min
        rev = engine.view.revision
        gui.setting.value = gui.setting.min
        published_after(engine, rev, TIMEOUT_S)
        d = src.lens.focus_distance_mm(gui.setting.min)
        assert math.isfinite(d) and f"in focus at **{d / 1000:.1f} m**" in gui.live_line.content


def test_the_live_caption_says_what_a_focus_beyond_infinity_means(viewer):
    from modar_viewer.sources import Frame

    info = viewer[2].view.source
    frame = Frame(np.zeros((2, 2, 3), np.uint8), math.inf, 25.0)
    assert live_caption(View(live_frame=frame, source=info)) == (
        "live frame · 25.00 V · focus **beyond infinity**: nothing in view is sharp"
    )
    far = dataclasses.replace(frame, focus_distance_mm=28_700.0)
    assert "in focus at **28.7 m**" in live_caption(View(live_frame=far, source=info))


def test_the_surface_fit_dropdown_sets_the_fit_and_a_method_switch_says_it_reset_it(viewer):
    server, gui, engine = viewer
    assert gui.surface.value == "15 px" and engine.view.result.method.surface.size_px == 15
    fitted = engine.view.result.index.copy()
    change(engine, gui.surface, "off")
    r = engine.view.result
    assert engine.params.surface_px == 0 and r.method.surface.size_px == 0
    assert r.method.name == "default*" and not np.array_equal(r.index, fitted)
    change(engine, gui.surface, "21 px")
    assert engine.view.result.method.surface.size_px == 21
    change(engine, gui.method, "thesis")  # no fill, no fit: the control follows the preset
    assert gui.surface.value == "off" and engine.params.surface_px == 0
    assert "surface fit 21 px → off (the preset's)" in gui.notices[-1][2]
    change(engine, gui.method, "default")
    assert gui.surface.value == "15 px" and engine.view.result.method.surface.size_px == 15
