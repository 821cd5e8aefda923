"""The viewer's depth methods (modar.method presets): the controls, dense | sparse output, and the
one memo behind everything after the sweep.

What each change costs is checked by counting focus-measure calls (``Engine.measure_calls``);
every wait is bounded and no assertion is on wall time.
"""

from __future__ import annotations

import numpy as np
import pytest

from modar.method import MEASURE_KINDS, PRESETS, for_frame, make_measure
from modar.pipeline import measure_frame, refine, sweep
from modar_viewer.engine import Engine
from modar_viewer.params import (
    DEFAULT_METHOD,
    MEASURE_CONTROLS,
    Params,
    default_params,
    measure_fields,
    method_fields,
    method_of,
)
from modar_viewer.sources import RecordedSource
from modar_viewer.testing import simulated_stack

TIMEOUT_S = 60.0


@pytest.fixture(scope="module")
def stack():
    return simulated_stack(width=160, height=120, n_planes=8)


@pytest.fixture
def engine(stack):
    eng = Engine(RecordedSource(stack)).start()  # the viewer's own defaults
    assert eng.wait_idle(TIMEOUT_S)
    yield eng
    eng.stop()


def settle(engine: Engine, **changes) -> None:
    engine.set(**changes)
    assert engine.wait_idle(TIMEOUT_S), "the worker did not go idle"
    assert engine.view.status.error is None, engine.view.status.error


def fresh(stack, p: Params, sel) -> object:
    """The result of the pipeline run from scratch (no memo, no viewer) for ``p`` on frames ``sel``."""
    # The window resolved for the stack's noise as the viewer resolves it (its first frame).
    method = for_frame(method_of(p), stack.image(0))
    state = sweep(
        (stack.image(i) for i in sel), [float(stack.distances_mm[i]) for i in sel], method
    )
    return refine(state, method)


def test_the_viewer_opens_with_the_library_default_method(engine, stack):
    p = engine.params
    assert p.method == DEFAULT_METHOD and p.output == "dense"
    assert method_of(p) == PRESETS[DEFAULT_METHOD]  # every control at the preset's value
    assert method_of(default_params(RecordedSource(stack), method="thesis")) == PRESETS["thesis"]
    v = engine.view
    assert v.status.method == DEFAULT_METHOD and v.status.fill_rate == 1.0
    assert v.cloud_points_m.shape[0] == 160 * 120
    assert v.result.composite is v.state.composite  # the sweep's composite is what is shown
    assert set(MEASURE_CONTROLS) == set(MEASURE_KINDS)  # every measure has its sigma and threshold
    settle(engine, threshold=1.0)  # dB over the focus curve's mean
    assert (
        engine.view.status.measured_fill_rate < 1.0 == engine.view.status.fill_rate
    )  # the fill fills the rest


def test_switching_to_thesis_and_back_changes_the_fill_rate(engine):
    dense = engine.view.status.fill_rate
    engine.select_method("thesis")
    assert engine.wait_idle(TIMEOUT_S)
    v = engine.view
    assert v.status.method == "thesis" and v.params.measure == "log" and v.params.peak == "none"
    assert v.status.fill_rate < dense == 1.0
    assert v.result.method.fill.kind == "none" and v.status.fill_rate == pytest.approx(
        float(v.result.valid.mean())
    )
    engine.select_method(DEFAULT_METHOD)
    assert engine.wait_idle(TIMEOUT_S)
    assert engine.view.status.fill_rate == 1.0 and engine.view.status.method == DEFAULT_METHOD


def test_post_sweep_choices_do_not_measure_again(engine):
    settle(engine, threshold=0.5)
    calls = engine.measure_calls
    state = engine.view.state
    measured = engine.view.result.valid.copy()
    settle(engine, fill="none")
    assert (
        engine.view.status.fill_rate < 1.0 and engine.view.status.method == "default*"
    )  # nothing fills
    settle(engine, fill="median", threshold=1.0)
    assert engine.view.result.valid.sum() < measured.sum()  # a stricter threshold
    settle(engine, output="sparse", colormap="viridis")
    assert engine.measure_calls == calls
    assert engine.view.state is state  # the same sweep: the stages after it only
    settle(engine, peak="gauss3")  # a 3-point fit keeps fewer neighbours: a new state …
    assert engine.view.state is not state and engine.view.state.key != state.key
    assert engine.measure_calls == calls  # … built from the cached responses


def test_a_changed_select_or_fill_config_gives_the_fresh_result_not_a_cached_one(engine, stack):
    """Issue 12's stale result: refine with the default, then with another select or fill config
    — the viewer must show what a fresh pipeline gives for the new config, not the first result."""
    sel = list(engine.view.selection)
    first = engine.view.result
    np.testing.assert_array_equal(first.depth_mm, fresh(stack, engine.params, sel).depth_mm)
    for changes in (
        {"threshold": 1.5},
        {"threshold": 1.5, "fill": "none"},
        {"threshold": 0.5, "fill": "median"},
    ):
        settle(engine, **changes)
        shown, want = engine.view.result, fresh(stack, engine.params, sel)
        assert shown.method == want.method
        np.testing.assert_array_equal(shown.valid, want.valid)
        np.testing.assert_array_equal(shown.depth_mm, want.depth_mm)
        assert not np.array_equal(shown.valid, first.valid)
    settle(
        engine, threshold=0.0, fill="median"
    )  # back to the preset: its result again, equal to the first
    assert engine.params == default_params(RecordedSource(stack))
    np.testing.assert_array_equal(engine.view.result.depth_mm, first.depth_mm)
    assert engine.memo.hits > 0  # … and the memo did serve what it could


def test_the_output_toggle_changes_the_exported_ply(engine, tmp_path):
    import trimesh

    def ply_points(name: str) -> int:
        path = tmp_path / name
        path.write_bytes(engine.export("PLY")[1])
        return len(trimesh.load(path).vertices)

    settle(engine, threshold=0.5)
    calls = engine.measure_calls
    n_dense = ply_points("dense.ply")
    settle(engine, output="sparse")
    n_sparse = ply_points("sparse.ply")
    assert n_dense == 160 * 120 > n_sparse == int(engine.view.result.valid.sum()) > 0
    assert engine.view.cloud_points_m.shape[0] == n_sparse
    assert np.isnan(
        engine.view.result.index[~engine.view.result.valid]
    ).all()  # the sparse map's own index
    assert engine.measure_calls == calls


def test_a_measure_or_sigma_change_measures_every_frame_again(engine, stack):
    calls = engine.measure_calls
    settle(engine, sigma_px=2.5)  # the default's sigma is the Laplacian energy's window
    assert engine.view.result.method.measure.window_sigma_px == 2.5
    assert engine.measure_calls - calls == len(stack)  # the live frame shares the cache
    best = engine.view.state.best
    curve_calls = engine.measure_calls
    settle(engine, pick_px=(80, 60))
    c = engine.view.curve
    assert engine.measure_calls == curve_calls  # the curve reads the cached responses …
    config = engine.view.result.method.measure
    expect = float(measure_frame(stack.image(3), make_measure(config), config)[60, 80])
    assert c.response[3] == pytest.approx(expect, rel=1e-5)  # … of the chosen measure
    assert c.unit == MEASURE_CONTROLS["laplacian-energy"].response_unit
    engine.select_measure("log")
    assert engine.wait_idle(TIMEOUT_S) and engine.view.status.error is None
    assert engine.params.sigma_px == PRESETS["thesis"].measure.sigma_px  # the LoG's own sigma, …
    assert (
        engine.params.threshold == PRESETS["thesis"].select.min_response
    )  # … and its gray-level threshold
    assert engine.measure_calls - curve_calls == len(stack)
    assert not np.array_equal(engine.view.state.best, best)


def test_a_sweep_range_change_reuses_the_responses_with_the_default_method(engine, stack):
    calls = engine.measure_calls
    settle(engine, sweep_lo=float(stack.settings[1]), sweep_hi=float(stack.settings[6]))
    assert engine.view.status.n_used == 6 and engine.measure_calls == calls
    assert engine.view.status.fill_rate == 1.0


def test_method_fields_round_trip_every_preset():
    for name in PRESETS:
        p = Params(setting=0.0, sweep_lo=0.0, sweep_hi=1.0, planes=8, **method_fields(name))
        assert method_of(p) == PRESETS[name] and method_of(p).name == name
        changed = method_of(
            Params(
                setting=0.0,
                sweep_lo=0.0,
                sweep_hi=1.0,
                planes=8,
                **{**method_fields(name), "threshold": 7.0},
            )
        )
        assert changed.name == name + "*"


def test_the_controls_map_onto_the_measures_own_fields():
    """sigma: the LoG's sigma_px or the energy's window; threshold: gray levels or dB."""
    base = dict(setting=0.0, sweep_lo=0.0, sweep_hi=1.0, planes=8)
    log = method_of(
        Params(**base, **{**method_fields("thesis"), "sigma_px": 2.0, "threshold": 3.0})
    )
    assert (
        log.measure.kind,
        log.measure.sigma_px,
        log.select.min_response,
        log.select.min_peak_db,
    ) == ("log", 2.0, 3.0, 0.0)
    energy = method_of(
        Params(
            **base,
            **{
                **method_fields("thesis"),
                **measure_fields("laplacian-energy", "thesis"),
                "sigma_px": 2.0,
                "threshold": 3.0,
            },
        )
    )
    default = PRESETS["default"]
    assert energy.measure == default.measure.__class__(
        "laplacian-energy",
        sigma_px=default.measure.sigma_px,
        window_sigma_px=2.0,
        registration=PRESETS["thesis"].measure.registration,
        noise_adaptive=default.measure.noise_adaptive,
    )  # a set window is as given, and the frames' noise still sets the pre-smoothing
    from modar.method import adapt_to_noise

    noisy = adapt_to_noise(energy, 2.8).measure
    assert (
        noisy.window_sigma_px == 2.0
        and noisy.sigma_px == adapt_to_noise(default, 2.8).measure.sigma_px > 0
    )
    assert (energy.select.min_peak_db, energy.select.min_response) == (
        3.0,
        default.select.min_response,
    )
    with pytest.raises(ValueError, match="unknown focus measure"):
        method_of(Params(**base, measure="nope"))
    with pytest.raises(ValueError, match="window_sigma_px"):
        method_of(Params(**base, sigma_px=0.0))  # the energy's window must be > 0


def test_a_threshold_drag_previews_without_the_fill_and_settles_dense(engine, monkeypatch):
    import time

    import modar_viewer.viewpass as viewpass

    used: list[str] = []
    real = viewpass.refine

    def spy(state, method, **kw):
        used.append(method.fill.kind)
        return real(state, method, **kw)

    monkeypatch.setattr(viewpass, "refine", spy)
    engine.settle_s = 1.0  # a generous drag window, so the worker surely runs passes inside it
    for k in range(40):  # a drag of the threshold slider: changes far closer than settle_s
        engine.set(threshold=0.6 + 0.05 * k)
        time.sleep(0.02)
        if "none" in used:
            break
    assert "none" in used, "a pass during the drag skipped the fill"
    assert engine.wait_idle(TIMEOUT_S)
    assert used[-1] == PRESETS[DEFAULT_METHOD].fill.kind  # once still, the full method again
    assert engine.view.status.fill_rate == 1.0 and not engine.view.status.preview


def test_a_point_size_drag_never_recomputes_depth(engine, monkeypatch):
    import time

    import modar_viewer.viewpass as viewpass

    calls: list[str] = []
    monkeypatch.setattr(viewpass, "refine", lambda *a, **k: calls.append("refine"))
    engine.settle_s = 1.0
    for k in range(10):
        engine.set(point_size_mm=2.0 + 0.2 * k)
        time.sleep(0.02)
    assert engine.wait_idle(TIMEOUT_S)
    assert calls == [] and engine.view.status.error is None


def test_the_viewer_registers_the_frames_as_modar_depth_does():
    """A stack whose image scale breathes with focus: the default aligns its frames (optics), the
    thesis does not; either way the viewer shows what ``modar depth``'s pipeline gives."""
    from modar.pipeline import depth_from_stack
    from modar.simulate import render_scene, simulate_stack

    stack = simulate_stack(
        render_scene("steps", width=96, height=64),
        n_planes=8,
        n_layers=16,
        seed=1,
        liquid_lens_offset_mm=20.0,
    )
    src = RecordedSource(stack)
    for preset in ("default", "thesis"):
        eng = Engine(src, params=default_params(src, preset)).start()
        try:
            assert eng.wait_idle(TIMEOUT_S) and eng.view.status.error is None
            want, reg = depth_from_stack(stack, preset)
            assert (reg is not None) == (preset == "default") and (
                reg is None or not reg.is_identity()
            )
            np.testing.assert_array_equal(eng.view.state.composite, want.composite)
            np.testing.assert_array_equal(eng.view.result.depth_mm, want.depth_mm)
        finally:
            eng.stop()


# --------------------------------------------------------------------------- issue 16


def test_switch_method_keeps_restores_or_names_the_tuned_values():
    import dataclasses

    from modar_viewer.params import switch_measure, switch_method

    p = Params(setting=0.0, sweep_lo=0.0, sweep_hi=1.0, planes=8, sigma_px=2.5)  # window tuned
    changes, tuning, note = switch_method(p, {}, "fast")
    assert changes["sigma_px"] == 2.5 and changes["peak"] == PRESETS["fast"].peak.model
    assert note == "fast: kept your energy window sigma 2.5 px"
    p = dataclasses.replace(p, **changes)
    changes, tuning, note = switch_method(p, tuning, "thesis")  # other units: the LoG's own
    assert (changes["sigma_px"], changes["threshold"]) == (1.5, 1.0)
    assert "LoG sigma 1.5 px (the preset's)" in note and "your energy window sigma 2.5 px" in note
    p = dataclasses.replace(p, **{**changes, "threshold": 4.0, "peak": "gauss3"})  # LoG, peak tuned
    changes, tuning, note = switch_method(p, tuning, "default")
    assert changes["sigma_px"] == 2.5 and changes["threshold"] == 0.0
    assert "restored your energy window sigma 2.5 px" in note and "threshold 4 gray levels" in note
    assert "peak model gauss3 → log-parabola (the preset's)" in note
    p = dataclasses.replace(p, **changes)
    changes, tuning, note = switch_measure(p, tuning, "log")  # the measure dropdown, the same rule
    assert changes["threshold"] == 4.0 and "restored your threshold 4 gray levels" in note
    # Untouched controls: a plain switch, nothing to say.
    fresh_p = Params(setting=0.0, sweep_lo=0.0, sweep_hi=1.0, planes=8)
    assert switch_method(fresh_p, {}, "thesis")[2] is None
    # A value set back to the preset's is the preset's again (not remembered as tuned).
    p = dataclasses.replace(fresh_p, sigma_px=2.5)
    _, tuning, _ = switch_method(p, {}, "thesis")
    _, tuning, _ = switch_method(
        dataclasses.replace(fresh_p, **method_fields("default")), tuning, "thesis"
    )
    assert (
        switch_method(dataclasses.replace(fresh_p, **method_fields("thesis")), tuning, "default")[
            0
        ]["sigma_px"]
        == PRESETS["default"].measure.window_sigma_px
    )


def test_select_method_reports_the_switch_in_the_status(engine):
    settle(engine, threshold=1.0)
    note = engine.select_method("thesis")
    assert engine.wait_idle(TIMEOUT_S)
    assert "peak threshold 1 dB" in note and engine.view.status.message == note
    assert engine.select_method("default") == "default: restored your peak threshold 1 dB"
    assert engine.wait_idle(TIMEOUT_S)
    assert engine.view.result.method.select.min_peak_db == 1.0


def test_the_compare_toggle_runs_the_thesis_through_the_same_pipeline_only_while_on(
    engine, stack, monkeypatch
):
    import modar_viewer.viewpass as viewpass
    from modar_viewer.viewpass import PictureConfig, depth_picture

    sweeps: list[str] = []
    real = viewpass.sweep

    def spy(frames, distances_mm, method, **kw):
        sweeps.append(method.name)
        return real(frames, distances_mm, method, **kw)

    monkeypatch.setattr(viewpass, "sweep", spy)
    settle(engine, threshold=1.0)
    settle(engine, sigma_px=2.0)
    assert sweeps == [] and engine.view.compare_result is None  # off: nothing computed
    settle(engine, compare=True)
    v = engine.view
    sel = list(v.selection)
    want = fresh(stack, Params(**{**engine.params.__dict__, **method_fields("thesis")}), sel)
    np.testing.assert_array_equal(v.compare_result.depth_mm, want.depth_mm)
    np.testing.assert_array_equal(v.compare_result.valid, want.valid)
    assert v.result.method.name == "default*" and sweeps == ["thesis"]
    # Its picture spans the method's colour range (the two compare pixel for pixel).
    pic = depth_picture(
        v.compare_result, PictureConfig(engine.params.colormap, v.depth_range_mm, True)
    )
    np.testing.assert_array_equal(v.compare_image, pic[0])
    assert v.status.compare_method == "thesis"
    assert v.status.compare_measured_rate == pytest.approx(float(want.valid.mean()))
    settle(engine, threshold=1.5)  # the method's threshold: the thesis' sweep is kept …
    settle(engine, colormap="viridis")
    assert (
        sweeps == ["thesis"] and engine.view.compare_result is v.compare_result
    )  # … from the memo
    assert not np.array_equal(engine.view.compare_image, v.compare_image)  # the new colormap
    settle(engine, compare=False)
    settle(engine, threshold=2.0)
    assert engine.view.compare_image is None and engine.view.status.compare_method is None
    assert sweeps == ["thesis"]
    engine.select_method("thesis")  # the thesis itself: its own sweep is the compared one
    settle(engine, compare=True)
    assert sweeps == ["thesis"] and engine.view.compare_result is engine.view.result


def test_marking_the_rejected_pixels_leaves_the_result_and_the_exports_alone(engine, tmp_path):
    settle(engine, threshold=1.0)
    marked = engine.view
    ply = engine.export("PLY")[1]
    settle(engine, mark_rejected=False)
    plain = engine.view
    assert plain.result is marked.result and engine.export("PLY")[1] == ply
    assert not np.array_equal(plain.depth_image, marked.depth_image)
    assert not np.array_equal(plain.cloud_colors, marked.cloud_colors)
    np.testing.assert_array_equal(plain.cloud_points_m, marked.cloud_points_m)


def test_a_threshold_change_in_the_viewer_converts_only_the_fitted_map_to_mm(engine, request):
    """The peak's distances are the memo's, once per peak fit: a threshold change converts only
    the surface-fitted map, once, and the maps shown are index_to_mm of that map and the peak."""
    import modar.depthmap
    import modar.pipeline

    settle(engine, threshold=0.5)
    original = modar.depthmap.index_to_mm
    shapes = request.getfixturevalue("mm_conversions")  # from now on
    settle(engine, threshold=1.0)
    r = engine.view.result
    assert 0 < r.measured_rate < 1 and shapes == [(120, 160)]
    peak = engine.memo.run(modar.pipeline.fit_peak, engine.view.state, r.method.peak)
    d = r.distances_mm
    np.testing.assert_array_equal(r.depth_mm, original(r.index, d))
    np.testing.assert_array_equal(r.sparse_mm, original(peak.index, d, valid=r.valid))


@pytest.mark.parametrize(("color_by", "tint"), [("image", True), ("depth", True), ("depth", False)])
def test_the_cloud_colours_only_the_pixels_it_keeps_as_the_whole_image_would(
    engine, color_by, tint
):
    """The cloud's colours (depth colours, the rejected tint) are computed on its grid alone: the
    same points and colours as from the full-size colour image."""
    from modar_viewer import compute
    from modar_viewer.viewpass import CloudConfig, _k_tuple, cloud

    settle(engine, threshold=1.0)
    v = engine.view
    r, K = v.result, v.K
    picture = (v.depth_image, v.depth_range_mm)
    config = CloudConfig(2_000, False, _k_tuple(K), "turbo" if color_by == "depth" else None, tint)
    assert compute.cloud_stride(r.depth_mm.shape, 2_000) > 1
    full = r.composite
    if color_by == "depth":
        full = compute.depth_colors(r.depth_mm, colormap="turbo", range_mm=v.depth_range_mm)
    if tint:
        full = compute.mark_rejected(full, ~r.valid)
    _, want_m, want_colors = compute.cloud_points(r.depth_mm, K, full, max_points=2_000)
    got = cloud(r, picture if color_by == "depth" else None, config)
    np.testing.assert_array_equal(got["cloud_points_m"], want_m)
    np.testing.assert_array_equal(got["cloud_colors"], want_colors)
