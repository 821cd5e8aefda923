"""The viewer's depth methods (modar.methods): presets, post-sweep choices, dense | sparse output.

What each change costs is checked by counting focus-measure calls (``Engine.measure_calls``);
every wait is bounded and no assertion is on wall time.
"""

from __future__ import annotations

import numpy as np
import pytest

from modar.methods import DEFAULT_METHOD, METHODS, choices
from modar_viewer import compute
from modar_viewer.engine import Engine, Params, default_params, method_fields, method_of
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


def test_the_viewer_opens_with_the_library_default_method(engine, stack):
    p = engine.params
    assert p.method == DEFAULT_METHOD and p.output == "dense"
    assert method_of(p) == METHODS[DEFAULT_METHOD]  # every control at the preset's value
    assert method_of(default_params(RecordedSource(stack), method="thesis")) == METHODS["thesis"]
    v = engine.view
    assert v.status.method == DEFAULT_METHOD and v.status.fill_rate == 1.0
    assert v.status.measured_fill_rate < 1.0  # the dense map fills what was not reliable
    assert v.cloud_points_m.shape[0] == 160 * 120
    assert v.result.blended is not None and v.result.composite is v.result.blended  # the blended composite is shown
    assert set(compute.MEASURES) == set(choices()["measure"])  # the dropdown offers every measure


def test_switching_to_thesis_and_back_changes_the_fill_rate(engine):
    dense = engine.view.status.fill_rate
    engine.select_method("thesis")
    assert engine.wait_idle(TIMEOUT_S)
    v = engine.view
    assert v.status.method == "thesis" and v.params.measure == "log" and v.params.window == "none"
    assert v.status.fill_rate < dense == 1.0
    assert v.result.depth_dense_mm is None and v.status.fill_rate == pytest.approx(float(v.result.valid.mean()))
    engine.select_method(DEFAULT_METHOD)
    assert engine.wait_idle(TIMEOUT_S)
    assert engine.view.status.fill_rate == 1.0 and engine.view.status.method == DEFAULT_METHOD


def test_post_sweep_choices_do_not_measure_again(engine):
    calls = engine.measure_calls
    state = engine._memo["state"][1]
    sparse = engine.view.result.depth_sparse_mm
    settle(engine, densify="pushpull")
    assert engine.view.status.fill_rate == 1.0 and engine.view.status.method == "default*"
    settle(engine, densify="none")
    assert engine.view.status.fill_rate < 1.0  # nothing fills the unreliable pixels
    settle(engine, densify="fgs", min_reliability_db=4.0)
    assert engine.view.result.valid.sum() < np.isfinite(sparse).sum()  # a stricter reliability threshold
    settle(engine, interpolation="centroid", output="sparse", colormap="viridis")  # another wide fit
    assert engine.measure_calls == calls
    assert engine._memo["state"][1] is state  # the same streaming pass: refine only
    settle(engine, interpolation="parabola")  # a 3-point fit keeps fewer neighbours: a new streaming key …
    assert engine._memo["state"][1] is not state
    assert engine.measure_calls == calls  # … built from the cached responses


def test_the_output_toggle_changes_the_exported_ply(engine, tmp_path):
    import trimesh

    def ply_points(name: str) -> int:
        path = tmp_path / name
        path.write_bytes(engine.export("PLY")[1])
        return len(trimesh.load(path).vertices)

    calls = engine.measure_calls
    n_dense = ply_points("dense.ply")
    settle(engine, output="sparse")
    n_sparse = ply_points("sparse.ply")
    assert n_dense == 160 * 120 > n_sparse == int(engine.view.result.valid.sum()) > 0
    assert engine.view.cloud_points_m.shape[0] == n_sparse
    assert engine.measure_calls == calls


def test_a_measure_or_window_change_measures_every_frame_again(engine, stack):
    calls = engine.measure_calls
    settle(engine, measure="sml", sigma=0.0)
    assert engine.measure_calls - calls == len(stack)  # the live frame shares the cache
    r_sml = engine.view.result.best_response
    curve_calls = engine.measure_calls
    settle(engine, pick_px=(80, 60))
    c = engine.view.curve
    assert engine.measure_calls == curve_calls  # the curve reads the cached responses …
    sml = compute.MEASURES["sml"](0.0, window=engine.params.window, window_px=engine.params.window_px)
    from modar.focus import measure_scale, to_gray

    expect = float(sml(to_gray(stack.image(3)))[60, 80]) / measure_scale(sml)
    assert c.response[3] == pytest.approx(expect, rel=1e-5)  # … of the chosen measure
    settle(engine, window_px=9)
    assert engine.measure_calls - curve_calls == len(stack)
    assert not np.array_equal(engine.view.result.best_response, r_sml)


def test_a_sweep_range_change_reuses_the_responses_with_the_default_method(engine, stack):
    calls = engine.measure_calls
    settle(engine, sweep_lo=float(stack.settings[1]), sweep_hi=float(stack.settings[6]))
    assert engine.view.status.n_used == 6 and engine.measure_calls == calls
    assert engine.view.status.fill_rate == 1.0


def test_a_sigma_change_measures_again_but_keeps_the_blended_composite(engine, stack):
    """Sigma tunes the depth: new responses and depth, the same composite (not blended again)
    and the fill's factorisation reused with it. A window change blends again."""
    before = engine.view.result
    assert before.blended is not None
    calls = engine.measure_calls
    settle(engine, sigma=1.0)
    after = engine.view.result
    assert engine.measure_calls - calls == len(stack)
    assert not np.array_equal(after.best_response, before.best_response)
    assert after.blended is before.blended
    assert "blend_s" not in after.timings_s  # the accumulator did not blend
    assert engine._memo["fill_cache"][1]  # one factorisation, shared by both states
    settle(engine, window_px=9)
    assert engine.view.result.blended is not before.blended


def test_method_fields_round_trip_every_preset():
    for name in METHODS:
        p = Params(setting=0.0, sweep_lo=0.0, sweep_hi=1.0, planes=8, **method_fields(name))
        assert method_of(p).name == name


def test_a_threshold_drag_previews_without_the_fill_and_settles_dense(engine, monkeypatch):
    import time

    used: list[str] = []
    real = engine._refine

    def spy(p, method, state, timings, *rest):
        used.append(method.densify)
        return real(p, method, state, timings, *rest)

    monkeypatch.setattr(engine, "_refine", spy)
    engine.settle_s = 1.0  # a generous drag window, so the worker surely runs passes inside it
    for k in range(40):  # a drag of the reliability slider: changes far closer than settle_s
        engine.set(min_reliability_db=1.6 + 0.05 * k)
        time.sleep(0.02)
        if "none" in used:
            break
    assert "none" in used, "a pass during the drag skipped the fill"
    assert engine.wait_idle(TIMEOUT_S)
    assert used[-1] == METHODS[DEFAULT_METHOD].densify  # once still, the full method again
    assert engine.view.status.fill_rate == 1.0 and not engine.view.status.preview


def test_a_point_size_drag_never_recomputes_depth(engine, monkeypatch):
    import time

    calls: list[str] = []
    monkeypatch.setattr(engine, "_refine", lambda *a: calls.append("refine"))
    engine.settle_s = 1.0
    for k in range(10):
        engine.set(point_size_mm=2.0 + 0.2 * k)
        time.sleep(0.02)
    assert engine.wait_idle(TIMEOUT_S)
    assert calls == [] and engine.view.status.error is None
