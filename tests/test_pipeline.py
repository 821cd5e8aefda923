"""The depth pipeline: Algorithm 1's six calls, the running best's trackers, the post-sweep stages and
their memo (synthetic data with exact answers)."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

import modar.stages as stages
from modar.memo import Memo
from modar.method import PRESETS, Method
from modar.pipeline import depth_from_focus, depth_from_stack, index_to_mm, refine, sweep
from modar.stages import (
    FillConfig,
    Peak,
    PeakConfig,
    SelectConfig,
    cluster_colours,
    fill,
    fit_peak,
    response_floor,
    select,
)
from modar.surface import SurfaceConfig
from modar.sweep import (
    LOG_OFFSET,
    LOG_STEPS,
    CurveSum,
    FocusAccumulator,
    FocusState,
    Neighbours,
    decode_log,
    encode_log,
    neighbour_window,
)


def _stack(
    sharp_at: int = 3, n: int = 7, size: int = 48, seed: int = 0
) -> tuple[list[np.ndarray], list[float]]:
    rng = np.random.default_rng(seed)
    texture = (rng.random((size, size, 3)) * 255).astype(np.uint8)
    frames = [
        cv2.GaussianBlur(texture, (0, 0), 0.3 + 0.9 * abs(i - sharp_at))
        if i != sharp_at
        else texture
        for i in range(n)
    ]
    distances = [1000.0 / (10.0 - 0.5 * i) for i in range(n)]  # evenly spaced in diopters
    return frames, distances


@pytest.mark.parametrize("preset", ["thesis", "fast", "default"])
def test_every_preset_finds_the_sharp_frame(preset: str) -> None:
    frames, distances = _stack(sharp_at=3)
    r = depth_from_focus(frames, distances, preset)
    core = r.index[8:-8, 8:-8]
    assert np.nanmedian(np.abs(core - 3.0)) < (0.01 if preset == "thesis" else 0.35)
    assert r.depth_mm.dtype == np.float32 and r.depth_mm.shape == (48, 48)
    np.testing.assert_allclose(np.nanmedian(r.depth_mm[8:-8, 8:-8]), distances[3], rtol=0.02)


def test_a_far_to_near_sweep_gives_the_same_map() -> None:
    frames, distances = _stack(sharp_at=2)
    near_to_far = depth_from_focus(frames, distances, "default")
    far_to_near = depth_from_focus(frames[::-1], distances[::-1], "default")
    np.testing.assert_allclose(far_to_near.depth_mm, near_to_far.depth_mm, rtol=1e-5)


def _curves(values: np.ndarray) -> list[np.ndarray]:
    """One 1×len(values) frame per plane: pixel x has focus curve values[:, x]."""
    return [
        np.ascontiguousarray(values[i][None, :], dtype=np.float32) for i in range(values.shape[0])
    ]


@pytest.mark.parametrize("n_frames", [None, 9])
def test_neighbours_are_the_winners_planes_both_ways(n_frames) -> None:
    """Both stores: the winner's window and ring (any sweep), every plane (a short known sweep)."""
    rng = np.random.default_rng(1)
    values = rng.random((9, 6)).astype(np.float32)
    for order in (range(9), range(8, -1, -1)):
        tracker = Neighbours(3, n_frames)
        assert tracker.name == ("window" if n_frames is None else "planes")
        acc = FocusAccumulator(keep_composite=False, trackers=[tracker, CurveSum()])
        for i in order:
            acc.add(_curves(values)[i], None, 100.0 + i)
        st = acc.state()
        win = values.argmax(0)
        np.testing.assert_array_equal(st.index[0], win)
        codes = neighbour_window(st, 3, slice(0, 1))
        nb = decode_log(codes[:, 0, :])  # ln of the responses, NaN = no plane
        for x in range(6):
            for j in range(-3, 4):
                plane = win[x] + j
                if j == 0:
                    assert np.isnan(nb[3, x])
                elif 0 <= plane < 9:
                    assert abs(nb[j + 3, x] - np.log(values[plane, x])) <= 0.5 / LOG_STEPS + 1e-6
                else:
                    assert np.isnan(nb[j + 3, x])
        np.testing.assert_allclose(st.extras["sum"][0], values.sum(0), rtol=1e-6)


def test_log_codes_span_1_to_255_and_round_to_the_nearest_step() -> None:
    """0 means "no plane", so no response encodes to it: zero and anything below the floor give 1,
    the largest energies saturate at 255, and in between the code is the nearest step of ln."""
    lo, hi = float(np.exp(-LOG_OFFSET)), float(np.exp(255 / LOG_STEPS - LOG_OFFSET))
    values = np.array([[0.0, 1e-12, lo, 1.0, 10.0, 1040.0**2, hi * 2, 3e38]], np.float32)
    codes = encode_log(values)[0]
    assert codes.dtype == np.uint8 and list(codes[[0, 1, 2]]) == [1, 1, 1]
    assert list(codes[[6, 7]]) == [255, 255] and codes[5] < 255
    inner = values[0, 3:6]
    assert np.array_equal(codes[3:6], np.round(LOG_STEPS * (np.log(inner) + LOG_OFFSET)))


@pytest.mark.parametrize("model", ["gauss3", "log-parabola"])
def test_a_gaussian_focus_curve_peak_is_recovered(model: str) -> None:
    planes = np.arange(15, dtype=np.float64)
    peaks = np.array([4.0, 6.3, 7.5, 9.81])
    values = np.exp(-0.5 * ((planes[:, None] - peaks[None, :]) / 1.7) ** 2)
    st = FocusState(
        best=values.max(0)[None, :].astype(np.float32),
        index=values.argmax(0)[None, :].astype(np.uint8),
        composite=None,
        distances_mm=100.0 + planes,
        key="gauss",
    )
    k = 1 if model == "gauss3" else 5
    m = 2 * k + 1
    nb = np.zeros((m, 1, peaks.size), np.uint8)  # plane p in slot p mod m, index−k … index+k
    for x in range(peaks.size):
        w = int(values[:, x].argmax())
        for j in range(-k, k + 1):
            if 0 <= w + j < planes.size:
                code = encode_log(np.array([[values[w + j, x]]], np.float32))[0, 0]
                nb[(w + j) % m, 0, x] = code
    st.extras["window"] = nb
    peak = fit_peak(st, PeakConfig(model))
    # The samples are kept as 8-bit logs in steps of 1/12 (±0.042 in ln): this curve drops 0.17
    # from its peak to the next plane, so three samples place the apex to about a tenth of a plane
    # and the lobe's ~9 to a few hundredths.
    np.testing.assert_allclose(peak.index[0], peaks, atol=0.15 if model == "gauss3" else 0.03)


def test_select_applies_each_threshold() -> None:
    best = np.array([[0.5, 2.0, 4.0, 8.0]], np.float32)
    st = FocusState(
        best=best,
        index=np.zeros((1, 4), np.uint8),
        composite=None,
        distances_mm=np.array([1.0, 2.0]),
    )
    peak = Peak(np.zeros((1, 4), np.float32), np.array([[1.0, 3.0, 0.5, 9.0]], np.float32))
    assert select(st, peak, SelectConfig(min_response=1.0)).tolist() == [[False, True, True, True]]
    assert select(st, peak, SelectConfig(min_peak_db=2.0)).tolist() == [[False, True, False, True]]
    # The floor select applies, as the viewer draws it on a focus curve: the higher of the two.
    assert response_floor(st, SelectConfig(min_response=1.0)) == 1.0
    frac = response_floor(st, SelectConfig(min_response=1.0, min_fraction=0.5))
    assert frac == pytest.approx(0.5 * float(np.percentile(best, 99.5)))
    assert select(st, peak, SelectConfig(min_response=1.0, min_fraction=0.5)).tolist() == [
        [False, False, True, True]
    ]


def test_the_fill_keeps_a_step_where_the_colours_change() -> None:
    h, w = 40, 40
    composite = np.zeros((h, w, 3), np.uint8)
    composite[:, 20:] = 200
    truth = np.where(np.arange(w)[None, :] < 20, 2.0, 8.0).repeat(h, 0).astype(np.float32)
    rng = np.random.default_rng(2)
    valid = rng.random((h, w)) > 0.5
    noisy = truth.copy()
    outliers = rng.random((h, w)) < 0.05
    noisy[outliers] = 5.0  # measured, but wrong: the median must drop them
    st = FocusState(
        best=np.ones((h, w), np.float32),
        index=np.zeros((h, w), np.uint8),
        composite=composite,
        distances_mm=np.arange(1.0, 11.0),
    )
    dense = fill(
        st, Peak(noisy, np.zeros((h, w), np.float32)), valid, FillConfig("median", radius_px=4)
    )
    assert np.isfinite(dense).all()
    assert np.mean(np.abs(dense - truth) < 1e-3) > 0.97
    sparse = fill(st, Peak(noisy, np.zeros((h, w), np.float32)), valid, FillConfig("none"))
    assert np.isnan(sparse[~valid]).all() and np.array_equal(sparse[valid], noisy[valid])


def test_the_guide_s_colours_are_clustered_once_as_the_median_would_cluster_them() -> None:
    """cluster_colours gives the weighted median a guide of at most 256 colours on its 6-bit grid
    (so the filter clusters no more), each pixel near its own colour; a gray guide and one with
    few colours pass unchanged; and the fill it guides is the fill OpenCV's own clustering guides."""
    rng = np.random.default_rng(5)
    h, w = 96, 128
    centres = np.array([[200, 40, 40], [40, 160, 60], [50, 60, 210], [230, 220, 90]], np.float32)
    region = (np.arange(w)[None, :] * 4 // w + np.zeros((h, 1), int)).astype(int)
    noisy = np.clip(centres[region] + rng.normal(0, 6, (h, w, 3)), 0, 255).astype(np.uint8)
    low = noisy >> 2
    assert len(np.unique(low.reshape(-1, 3), axis=0)) > 256  # the filter would cluster these
    out = cluster_colours(noisy)
    assert out.shape == noisy.shape and out.dtype == np.uint8
    assert len(np.unique(out.reshape(-1, 3), axis=0)) <= 256 and not (out % 4).any()
    assert np.abs(out.astype(int) - noisy).max() <= 40  # a nearby colour, not another region's
    assert np.array_equal(out, cluster_colours(noisy))  # seeded: the same guide every run
    few, gray = centres[region].astype(np.uint8), noisy[..., 0]
    assert cluster_colours(few) is few and cluster_colours(gray) is gray

    truth = np.asarray([1.0, 3.0, 5.0, 7.0], np.float32)[region]
    index = truth + rng.normal(0, 0.2, (h, w)).astype(np.float32)
    valid = rng.random((h, w)) < 0.5
    st = FocusState(
        best=np.ones((h, w), np.float32),
        index=np.zeros((h, w), np.uint8),
        composite=noisy,
        distances_mm=np.arange(1.0, 11.0),
    )
    config = FillConfig("median", radius_px=3, downscale=1)
    ours = fill(st, Peak(index, np.zeros((h, w), np.float32)), valid, config)
    theirs = stages._weighted_median(index, valid, noisy, 3, config.sigma_color)
    theirs = np.where(valid & (np.abs(index - theirs) <= config.keep_planes), index, theirs)
    diff = np.abs(ours - theirs)  # the weights differ by the centres' rounding alone
    assert np.mean(diff < 1e-6) > 0.97 and np.mean(diff < 0.25) > 0.995
    assert np.mean(np.abs(ours - truth) < 0.5) > 0.99  # and both keep the steps
    wrong = stages.fill_guide(dataclasses.replace(st, composite=noisy[:, :-4]), config)
    with pytest.raises(ValueError, match="another state"):  # a guide made for another frame
        stages.fill_median(st, Peak(index, np.zeros((h, w), np.float32)), valid, wrong, config)


def test_index_to_mm_hits_the_planes_and_is_linear_in_diopters() -> None:
    distances = np.array([200.0, 250.0, 400.0, 1000.0])
    np.testing.assert_allclose(index_to_mm(np.arange(4.0), distances), distances, rtol=1e-6)
    mid = index_to_mm(np.array([0.5]), distances)[0]
    np.testing.assert_allclose(1000.0 / mid, 0.5 * (5.0 + 4.0), rtol=1e-6)


def test_index_to_mm_gives_every_plane_its_own_distance_and_takes_one_plane() -> None:
    """Each plane exactly, the last too (its interval's fraction is 1, not 0), across a span where
    float32 diopters would miss it by 5 %; a stack of one plane has that distance everywhere."""
    distances = np.array([100.0, 1e9])
    assert index_to_mm(np.array([0.0, 1.0]), distances).tolist() == [100.0, 1e9]
    one = index_to_mm(np.array([[0.0, np.nan]]), np.array([420.0]))
    assert one[0, 0] == 420.0 and np.isnan(one[0, 1])


def test_memo_reruns_only_what_a_change_reaches_and_never_serves_a_stale_result() -> None:
    frames, distances = _stack(sharp_at=4, n=9)
    state = sweep(frames, distances, "default")
    memo = Memo()
    first = refine(state, "default", memo=memo)
    # the peak fit, the selection, the fill's guide and median, the peak's distances
    assert memo.misses == 5
    strict = PRESETS["default"].replace(select__min_peak_db=float(np.median(first.peak_db)))
    second = refine(state, strict, memo=memo)
    # The peak fit, its distances and the fill's guide were reused; the selection and the
    # fill's median ran again.
    assert memo.misses == 7 and memo.hits == 3
    fresh = refine(state, strict)
    np.testing.assert_array_equal(second.valid, fresh.valid)
    np.testing.assert_array_equal(second.depth_mm, fresh.depth_mm)
    assert not np.array_equal(first.valid, second.valid)
    again = refine(state, "default", memo=memo)
    np.testing.assert_array_equal(again.depth_mm, first.depth_mm)


@pytest.mark.parametrize("preset", ["default", "default without the surface fit", "thesis"])
def test_a_threshold_change_converts_only_the_map_it_changes_to_mm(request, preset: str) -> None:
    """The peak's index → mm does not depend on the threshold: it is converted once per peak fit
    (the memo's). A threshold change converts the fill's coarse median only — or, with the
    surface fit, which moves the pixels it fits, the fitted map once — and gives the same maps."""
    frames, distances = _stack(sharp_at=4, n=9, size=64)
    method = PRESETS[preset.split()[0]]
    if "without" in preset:
        method = method.replace(surface=SurfaceConfig(0))
    state = sweep(frames, distances, method)
    memo = Memo()
    first = refine(state, method, memo=memo)
    if method.fill.kind != "none":  # a threshold that rejects about half of the pixels
        other = method.replace(select__min_peak_db=float(np.median(first.peak_db)))
    else:
        other = method.replace(select__min_response=float(np.median(state.best)))
    shapes = request.getfixturevalue("mm_conversions")  # from now on
    r = refine(state, other, memo=memo)
    want = {"default": [(64, 64)], "default without the surface fit": [(32, 32)], "thesis": []}
    assert shapes == want[preset]  # never the peak's map again
    fresh = refine(sweep(frames, distances, method), other)
    for name in ("depth_mm", "sparse_mm", "index", "valid"):
        np.testing.assert_array_equal(getattr(r, name), getattr(fresh, name))
    assert 0 < r.valid.mean() < 1


def _fill_case(h: int, w: int, n: int, seed: int) -> tuple[FocusState, Peak, np.ndarray]:
    rng = np.random.default_rng(seed)
    composite = (rng.random((h, w, 3)) * 255).astype(np.uint8)
    composite[:, w // 2 :] //= 3  # two regions of colour: the median keeps a step
    index = rng.uniform(-0.5, n - 0.5, (h, w)).astype(np.float32)
    index[rng.random((h, w)) < 0.2] = rng.integers(0, n, 1)[0]  # on a plane: its own distance
    st = FocusState(
        best=np.ones((h, w), np.float32),
        index=np.zeros((h, w), np.uint8),
        composite=composite,
        distances_mm=np.array([1000.0 / (8.0 - 0.7 * i) for i in range(n)]),
        key=("fill-case", h, w, seed),
    )
    return st, Peak(index, np.zeros((h, w), np.float32)), rng.random((h, w)) < 0.6


@pytest.mark.parametrize(
    ("h", "w", "config"),
    [
        (20, 26, FillConfig(radius_px=3)),  # too small to coarsen: the median at full size
        (48, 64, FillConfig(radius_px=3)),  # twice coarser
        (61, 95, FillConfig(radius_px=3, max_grid_px=1024)),  # 3x, the sizes not multiples of 3
        (48, 64, FillConfig("none")),
    ],
)
def test_the_depth_maps_are_index_to_mm_of_the_fill_and_of_the_peak_bit_for_bit(h, w, config):
    """depth_maps converts the coarse median and the peak, not the fill's map: the same floats."""
    from modar.depthmap import depth_maps, peak_mm
    from modar.stages import fill_guide, fill_median

    st, peak, valid = _fill_case(h, w, 7, seed=h)
    for measured in (valid, np.zeros_like(valid)):
        coarse = fill_median(st, peak, measured, fill_guide(st, config), config)
        index, depth, sparse = depth_maps(st, peak, measured, coarse, peak_mm(st, peak), config)
        want_index = fill(st, peak, measured, config)
        for got, want in (
            (index, want_index),
            (depth, index_to_mm(want_index, st.distances_mm)),
            (sparse, index_to_mm(peak.index, st.distances_mm, valid=measured)),
        ):
            assert got.dtype == np.float32 and got.shape == (h, w)
            np.testing.assert_array_equal(got.view(np.uint32), want.view(np.uint32))


def test_memo_refuses_an_input_without_a_key() -> None:
    with pytest.raises(ValueError, match="no key"):
        Memo().run(select, object(), object(), SelectConfig())


def test_method_replace_changes_one_field_of_one_stage() -> None:
    m = PRESETS["default"].replace(peak__model="gauss3", fill__radius_px=3)
    assert (
        m.peak == PeakConfig("gauss3")
        and m.fill.radius_px == 3
        and m.measure == PRESETS["default"].measure
    )
    with pytest.raises(ValueError, match="peak model"):
        Method().replace(peak__model="cubic")


def test_sweep_refuses_a_frame_count_that_does_not_match() -> None:
    frames, distances = _stack()
    with pytest.raises(ValueError, match="7 frames for 8 focus distances"):
        sweep(frames, distances + [500.0], "default")


def test_cli_depth_method_options_and_sparse_output(tmp_path, capsys):
    import json

    from modar.cli import main
    from modar.stack import FocalStack

    frames, distances = _stack(sharp_at=3, n=7, size=40)
    for f in frames:
        f[:12, :12] = 128  # a blank patch: flat focus curves, rejected by --min-peak-db
    folder = FocalStack.from_arrays(frames, settings=distances).save(tmp_path / "s")
    code = main(
        [
            "depth",
            str(folder),
            "-o",
            str(tmp_path / "o"),
            "-q",
            "--sparse",
            "--both-maps",
            "--window-sigma",
            "2",
            "--peak",
            "gauss3",
            "--min-peak-db",
            "0.5",
            "--fill-radius",
            "3",
            "--register",
            "none",
        ]
    )
    assert code == 0, capsys.readouterr()
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["output"] == "sparse" and s["files"] == {
        "depth.npy": "sparse",
        "depth_dense.npy": "dense",
    }
    m = s["method"]
    assert (
        m["measure"]["window_sigma_px"],
        m["peak"]["model"],
        m["select"]["min_peak_db"],
        m["fill"]["radius_px"],
        m["measure"]["registration"],
    ) == (2.0, "gauss3", 0.5, 3, "none")
    depth = np.load(tmp_path / "o" / "depth.npy")
    assert np.isnan(depth).any() and np.isfinite(np.load(tmp_path / "o" / "depth_dense.npy")).all()
    assert (
        main(
            ["depth", str(folder), "-o", str(tmp_path / "t"), "-q", "--method", "thesis", "--dense"]
        )
        == 2
    )
    assert "does not fill" in capsys.readouterr().err


def test_a_state_taken_without_a_copy_ends_the_sweep() -> None:
    acc = FocusAccumulator(keep_composite=False, trackers=[Neighbours(2)])
    for i in range(3):
        acc.add(np.full((4, 4), float(i), np.float32), None, 100.0 + i)
    copied = acc.state()
    taken = acc.state(copy=False)
    assert np.array_equal(copied.index, taken.index) and np.array_equal(
        copied.extras["window"], taken.extras["window"]
    )
    with pytest.raises(ValueError, match="taken without a copy"):
        acc.add(np.zeros((4, 4), np.float32), None, 110.0)


def test_prefetched_keeps_order_and_raises_where_the_source_did() -> None:
    from modar.prefetch import prefetched

    assert list(prefetched(iter(range(5)))) == [0, 1, 2, 3, 4]

    def broken():
        yield 1
        raise ValueError("frame 1: unreadable")

    got = []
    with pytest.raises(ValueError, match="frame 1: unreadable"):
        for item in prefetched(broken()):
            got.append(item)
    assert got == [1]
    early = prefetched(iter(range(100)))
    assert next(early) == 0
    early.close()  # a consumer that stops early stops the producer


def test_prefetched_holds_at_most_two_items() -> None:
    """The one being used and the next one being made: a decoded frame is megabytes."""
    import time

    from modar.prefetch import prefetched

    class Item:
        alive = peak = 0

        def __init__(self) -> None:
            Item.alive += 1
            Item.peak = max(Item.peak, Item.alive)

        def __del__(self) -> None:
            Item.alive -= 1

    def source():
        for _ in range(8):
            yield Item()

    for item in prefetched(source()):
        time.sleep(0.01)  # a slow consumer: the producer would run ahead if it could
        del item  # as the sweep does: nothing of the last item is held while the next is fetched
    assert Item.peak == 2


@pytest.fixture(scope="module")
def slanted():
    from modar.simulate import render_scene, simulate_stack

    scene = render_scene("slanted-plane", width=96, height=72, seed=2)
    return simulate_stack(scene, n_planes=12, psf="optical", n_layers=64, seed=3)


def test_default_recovers_the_slanted_plane_to_a_fraction_of_a_plane(slanted):
    from modar.bench import evaluate
    from modar.pipeline import depth_from_stack

    truth, dist = slanted.ground_truth(), list(slanted.distances_mm)
    d, _ = depth_from_stack(slanted, "default")
    t, _ = depth_from_stack(slanted, "thesis")
    e_d, e_t = evaluate(d.depth_mm, truth, dist), evaluate(t.sparse_mm, truth, dist)
    assert (
        e_d["fill"] == 1.0
        and e_d["mae_planes"] < 0.25
        and e_d["mae_planes"] < 0.3 * e_t["mae_planes"]
    )
    # The result names the method as run: the default with its window resolved for this noise.
    assert d.method.replace(measure=PRESETS["default"].measure) == PRESETS["default"]
    assert (
        not d.method.measure.noise_adaptive
        and d.method.measure.window_sigma_px >= PRESETS["default"].measure.window_sigma_px
    )
    assert set(d.timings_s) == {"fit_peak_s", "select_s", "fill_s"}


def test_one_state_refines_under_new_thresholds_fills_and_peak_models(slanted):
    m = PRESETS["default"]
    state = sweep(slanted.iter_images(), list(slanted.distances_mm), m)
    first = refine(state, m)
    strict = refine(state, m.replace(select__min_peak_db=float(np.percentile(first.peak_db, 60))))
    assert strict.measured_rate < first.measured_rate
    assert np.isfinite(strict.depth_mm).all()  # the fill fills what the threshold drops
    sparse = refine(state, m.replace(fill__kind="none"))
    np.testing.assert_array_equal(sparse.depth_mm, sparse.sparse_mm)
    for model in ("none", "gauss3", "log-parabola"):  # fewer neighbours than the state keeps: fine
        assert np.isfinite(refine(state, m.replace(peak__model=model)).depth_mm).any()
    few = sweep(slanted.iter_images(), list(slanted.distances_mm), "fast")  # one neighbour a side
    with pytest.raises(ValueError, match="needs the responses of 5 planes"):
        refine(few, m)


def test_method_configs_refuse_unknown_choices():
    from modar.method import MeasureConfig

    with pytest.raises(ValueError, match="measure must be one of"):
        MeasureConfig("nope")
    with pytest.raises(ValueError, match="fill kind"):
        FillConfig("magic")
    with pytest.raises(ValueError, match="min_peak_db"):
        SelectConfig(min_peak_db=-1.0)
    with pytest.raises(ValueError, match="unknown depth method"):
        refine(None, "nope")  # type: ignore[arg-type]


def test_the_default_takes_float_frames_with_a_nan_pixel(rng):
    tex = rng.random((48, 64)).astype(np.float32)
    frames = [
        cv2.GaussianBlur(tex, (0, 0), s) if s else tex.copy()
        for s in (2.0, 1.0, 0.0, 1.0, 2.0, 3.0)
    ]
    for f in frames:
        f[10, 10] = np.nan
    r = depth_from_focus(frames, [100.0 + 10 * i for i in range(6)], "default")
    assert np.nanmedian(r.sparse_mm) == pytest.approx(120.0, abs=5.0)
    assert np.isfinite(r.depth_mm).mean() > 0.99


def test_the_default_runs_on_tiny_frames(rng):
    tex = (rng.random((6, 6)) * 255).astype(np.uint8)
    frames = [cv2.GaussianBlur(tex, (0, 0), s) if s else tex for s in (1.5, 0.0, 1.5, 3.0)]
    r = depth_from_focus(frames, [100.0, 110.0, 120.0, 130.0], "default")
    assert r.depth_mm.shape == (6, 6)
    assert np.nanmedian(r.sparse_mm) == pytest.approx(110.0, abs=10.0)


def test_the_fill_reaches_pixels_far_from_any_measured_one():
    """Where no measured pixel is within the median's reach, the fill fills coarse to fine: one
    measured pixel gives its plane to the whole map; none leaves the whole map unmeasured (NaN)."""
    h, w = 40, 60
    st = FocusState(
        best=np.ones((h, w), np.float32),
        index=np.zeros((h, w), np.uint8),
        composite=np.full((h, w, 3), 120, np.uint8),
        distances_mm=np.arange(1.0, 11.0),
        key="one",
    )
    index = np.full((h, w), 5.0, np.float32)
    valid = np.zeros((h, w), bool)
    valid[3, 4] = True
    dense = fill(
        st, Peak(index, np.zeros((h, w), np.float32)), valid, FillConfig("median", radius_px=3)
    )
    np.testing.assert_allclose(dense, 5.0, atol=1e-4)
    none = fill(
        st, Peak(index, np.zeros((h, w), np.float32)), np.zeros((h, w), bool), FillConfig("median")
    )
    assert none.dtype == np.float32 and np.isnan(none).all()


def test_the_energy_pre_smoothing_grows_with_the_noise_and_only_then() -> None:
    from modar.focus import noise_sigma
    from modar.method import NOISE_REF_GRAY, adapt_to_noise, laplacian_noise_gain

    d = PRESETS["default"]
    assert laplacian_noise_gain(0.0) == pytest.approx(20.0)
    quiet = adapt_to_noise(d, 0.3).measure
    assert quiet.sigma_px == 0.0 and quiet.window_sigma_px == d.measure.window_sigma_px
    loud = adapt_to_noise(d, 2 * NOISE_REF_GRAY).measure
    # The noise's energy brought back to the reference's; the window left as configured.
    assert laplacian_noise_gain(loud.sigma_px) == pytest.approx(20.0 / 4, rel=0.03)
    assert loud.window_sigma_px == d.measure.window_sigma_px and not loud.noise_adaptive
    assert 2.0 < adapt_to_noise(d, 100.0).measure.sigma_px < 3.0  # gain ~s⁻⁶: it grows slowly
    assert adapt_to_noise(d.replace(measure__sigma_px=1.5), 2.0).measure.sigma_px == 1.5
    assert adapt_to_noise(PRESETS["thesis"], 5.0) == PRESETS["thesis"]
    rng = np.random.default_rng(0)
    flat = 128 + rng.normal(0, 2.0, (200, 200))
    assert noise_sigma(flat) == pytest.approx(2.0, rel=0.05)
    frames, distances = _stack(sharp_at=3)
    noisy = [np.clip(f + rng.normal(0, 3.0, f.shape), 0, 255).astype(np.uint8) for f in frames]
    state = sweep(noisy, distances, "default")
    assert state.method.measure.sigma_px > 0 and state.key[1] == state.method.measure


def test_the_adapted_energy_of_noise_stays_at_the_reference_level() -> None:
    """White noise 4x the reference, measured as adapted, gives the energy that noise at the
    reference gives unsmoothed (the principle of :func:`modar.method.adapt_to_noise`)."""
    from modar.method import NOISE_REF_GRAY, adapt_to_noise, make_measure

    rng = np.random.default_rng(1)
    shape = (256, 256)
    ref = make_measure(PRESETS["default"].measure)(
        (128 + rng.normal(0, NOISE_REF_GRAY, shape)).astype(np.float32)
    )
    adapted = adapt_to_noise("default", 4 * NOISE_REF_GRAY)
    loud = make_measure(adapted.measure)(
        (128 + rng.normal(0, 4 * NOISE_REF_GRAY, shape)).astype(np.float32)
    )
    inner = (slice(8, -8), slice(8, -8))
    assert float(loud[inner].mean()) == pytest.approx(float(ref[inner].mean()), rel=0.1)


@pytest.mark.parametrize("n", [8, 11, 14, 40, 300])
def test_both_neighbour_stores_give_the_same_window_on_a_long_sweep(n) -> None:
    """Frames taller than a stripe, winners that move (and come back after more than k frames),
    both sweep directions, an index past uint8 (300): the circular window and every plane (up to
    3k planes) read the codes of planes index−k … index+k, as computed here by brute force —
    gathered by masks (n ≤ 2k + 1) or by remaps."""
    rng = np.random.default_rng(4)
    k = 5
    values = rng.random((n, 300, 7)).astype(np.float32) + 0.01
    win = values.argmax(0)
    expect = np.zeros((2 * k + 1, 300, 7), np.uint16)
    codes = encode_log(values.reshape(n * 300, 7)).reshape(n, 300, 7)
    for j in range(-k, k + 1):
        p = win + j
        ok = (p >= 0) & (p < n) & (j != 0)
        expect[k + j][ok] = np.take_along_axis(codes, np.clip(p, 0, n - 1)[None], 0)[0][ok]
    for order in (range(n), range(n - 1, -1, -1)):
        for tracker in (Neighbours(k), Neighbours(k, n_frames=n)):
            acc = FocusAccumulator(keep_composite=False, trackers=[tracker])
            for i in order:
                acc.add(values[i], None, 100.0 + i)
            st = acc.state(copy=False)
            assert list(st.extras) == [tracker.name]
            np.testing.assert_array_equal(neighbour_window(st, k, slice(0, 300)), expect)


def test_a_far_to_near_short_sweep_taken_midway_reads_the_frames_so_far() -> None:
    """The every-plane store holds planes for the whole declared sweep: a state copied after
    three of six frames (far to near) flips the three, not the six."""
    v = np.random.default_rng(0).random((6, 2, 3)).astype(np.float32) + 0.01
    acc = FocusAccumulator(keep_composite=False, trackers=[Neighbours(2, n_frames=6)])
    for i in (5, 4, 3):
        acc.add(v[i], None, 100.0 + i)
    st = acc.state()
    codes = encode_log(v[3:].reshape(-1, 3)).reshape(3, 2, 3)  # planes 0 … 2 are frames 3 … 5
    window = neighbour_window(st, 2, slice(0, 2))
    win = v[3:].argmax(0)
    for j in (-2, -1, 1, 2):
        p = win + j
        ok = (p >= 0) & (p < 3)
        expect = np.where(ok, np.take_along_axis(codes, np.clip(p, 0, 2)[None], 0)[0], 0)
        np.testing.assert_array_equal(window[2 + j], expect)


def test_frames_one_pixel_wide_and_a_second_handover_are_refused() -> None:
    acc = FocusAccumulator(keep_composite=False, trackers=[Neighbours(1)])
    with pytest.raises(ValueError, match="frame 0 .*at least 2 pixels wide"):
        acc.add(np.ones((4, 1), np.float32), None, 100.0)
    for i in range(3):
        acc.add(np.full((4, 2), float(i), np.float32), None, 100.0 + i)
    acc.state(copy=False)
    with pytest.raises(ValueError, match="already taken"):
        acc.state(copy=False)


@pytest.mark.parametrize("n_frames", [12, None])
def test_the_window_past_cv2_remaps_size_limit_is_the_same(monkeypatch, n_frames) -> None:
    """Frames wider (or stripes taller) than cv2.remap takes gather by a flat take instead: the
    same window from either store (the limit lowered here, so that small frames cross it)."""
    import importlib

    sweep_module = importlib.import_module("modar.sweep")  # (modar.sweep is also a function)
    rng = np.random.default_rng(8)
    n, k = 12, 4  # more than 2k + 1 planes: gathered by remaps, not by masks
    values = rng.random((n, 40, 9)).astype(np.float32) + 0.01
    acc = FocusAccumulator(keep_composite=False, trackers=[Neighbours(k, n_frames=n_frames)])
    for i in range(n):
        acc.add(values[i], None, 100.0 + i)
    st = acc.state(copy=False)
    remapped = neighbour_window(st, k, slice(0, 40))
    monkeypatch.setattr(sweep_module, "_REMAP_MAX", 8)
    np.testing.assert_array_equal(neighbour_window(st, k, slice(0, 40)), remapped)


def test_the_lobe_fit_finds_broad_peaks_with_the_widest_window() -> None:
    """half_width_planes up to 16: the lobe's integer sums stay exact (drop · j² needs int32), so
    a broad Gaussian focus curve's peak comes back to about a tenth of a plane (it drops less than
    one 8-bit log code a plane near its peak)."""
    from modar.stages import PeakConfig, fit_peak

    n, true = 60, np.array([[20.3, 31.75, 40.5]], np.float32)
    planes = np.arange(n, dtype=np.float32)[:, None, None]
    values = (1e4 * np.exp(-0.5 * ((planes - true) / 9.0) ** 2)).astype(np.float32)
    acc = FocusAccumulator(keep_composite=False, trackers=[Neighbours(16)])
    for i in range(n):
        acc.add(values[i], None, 100.0 + i)
    st = acc.state(copy=False)
    peak = fit_peak(st, PeakConfig(half_width_planes=16))
    np.testing.assert_allclose(peak.index, true, atol=0.15)


def test_a_one_shot_refine_gives_the_same_map_and_spends_the_state(slanted) -> None:
    """release=True (the CLI's path) drops each array once no stage reads it; the result is the same."""
    m = PRESETS["default"]
    frames, dist = list(slanted.iter_images()), list(slanted.distances_mm)
    kept = refine(sweep(frames, dist, m), m)
    state = sweep(frames, dist, m)
    told = []
    spent = refine(state, m, release=True, after_peak=lambda st: told.append(sorted(st.extras)))
    np.testing.assert_array_equal(spent.depth_mm, kept.depth_mm)
    np.testing.assert_array_equal(spent.sparse_mm, kept.sparse_mm)
    assert told == [["sum"]]  # the codes were gone when the peak was fitted
    assert state.best is None and state.index is None and not state.extras
    assert state.composite is not None  # what the result hands on


def test_a_sweep_without_the_curve_sum_refines_alike_unless_the_selection_reads_it(slanted) -> None:
    m = PRESETS["default"]
    frames, dist = list(slanted.iter_images()), list(slanted.distances_mm)
    with_sum, without = sweep(frames, dist, m), sweep(frames, dist, m, curve_sum=False)
    assert "sum" in with_sum.extras and "sum" not in without.extras
    r = refine(without, m)
    np.testing.assert_array_equal(r.depth_mm, refine(with_sum, m).depth_mm)
    assert np.isinf(r.peak_db).all() and not r.peak_db.flags.writeable  # a view, not a map
    strict = m.replace(select__min_peak_db=3.0)
    d, _ = depth_from_stack(slanted, strict)  # keeps the sum because the selection reads it
    assert np.isfinite(d.peak_db).any()
    np.testing.assert_array_equal(d.depth_mm, refine(sweep(frames, dist, strict), strict).depth_mm)


def test_the_fill_grid_is_coarser_for_big_frames_so_its_cost_stays_bounded():
    from modar.stages import FillConfig, fill_factor

    grid = FillConfig().max_grid_px
    assert fill_factor((544, 728), 2, grid) == 2  # the demo, and every public set up to 1 MP
    assert fill_factor((1000, 1000), 2, grid) == 2
    assert fill_factor((1536, 2048), 2, grid) == 4  # 3 MP: the median sees ~200 000 pixels
    assert (1536 // 4) * (2048 // 4) <= grid
    assert fill_factor((6000, 8000), 2, grid) == 8  # capped
    assert fill_factor((20, 30), 2, grid) == 1  # too small to coarsen
    assert fill_factor((1536, 2048), 1, None) == 1  # no bound: the grid asked for
    with pytest.raises(ValueError, match="max_grid_px"):
        FillConfig(max_grid_px=10)


@pytest.mark.parametrize("n", [3, 5, 6, 11])
def test_the_ring_store_is_right_when_taken_mid_sweep_and_after(n) -> None:
    """The circular window: a state taken with a copy before the sweep ends (the slots of the
    last frames' winners not yet complete), the sweep going on, and sweeps no longer than k all
    read the brute-force window."""
    rng = np.random.default_rng(n)
    k, total = 5, n + 4
    values = rng.random((total, 40, 9)).astype(np.float32) + 0.01
    codes = encode_log(values.reshape(-1, 9)).reshape(values.shape)

    def expected(m: int) -> np.ndarray:
        win = values[:m].argmax(0)
        out = np.zeros((2 * k + 1, 40, 9), np.uint16)
        for j in range(-k, k + 1):
            p = win + j
            ok = (p >= 0) & (p < m) & (j != 0)
            out[k + j][ok] = np.take_along_axis(codes[:m], np.clip(p, 0, m - 1)[None], 0)[0][ok]
        return out

    acc = FocusAccumulator(keep_composite=False, trackers=[Neighbours(k)])
    for i in range(n):
        acc.add(values[i], None, 100.0 + i)
    np.testing.assert_array_equal(neighbour_window(acc.state(), k, slice(0, 40)), expected(n))
    for i in range(n, total):
        acc.add(values[i], None, 100.0 + i)
    np.testing.assert_array_equal(
        neighbour_window(acc.state(copy=False), k, slice(0, 40)), expected(total)
    )


def test_measured_only_is_np_where_for_any_layout() -> None:
    from modar.stages import measured_only

    rng = np.random.default_rng(3)
    values = rng.random((40, 60)).astype(np.float32)
    values[5, 7] = np.nan
    valid = rng.random((40, 60)) > 0.4
    for v, m in ((values, valid), (values[::2, 1::3], valid[::2, 1::3]), (values.T, valid.T)):
        assert np.array_equal(measured_only(v, m), np.where(m, v, np.nan), equal_nan=True)
        assert np.array_equal(measured_only(v, m, 0.0), np.where(m, v, 0.0), equal_nan=True)
    assert measured_only(values[:0], valid[:0]).shape == (0, 60)


def test_a_registered_stack_decodes_each_frame_once(monkeypatch) -> None:
    """The noise of the first frame as recorded (before the warp) is read from the frame the
    sweep measures: no second decode of frame 0."""
    from modar.pipeline import depth_from_stack
    from modar.register import register_stack
    from modar.stack import FocalStack

    frames, distances = _stack(sharp_at=3)
    rng = np.random.default_rng(5)
    noisy = [np.clip(f + rng.normal(0, 3.0, f.shape), 0, 255).astype(np.uint8) for f in frames]
    meta = [{"magnification": 1.0 + 0.002 * i} for i in range(len(noisy))]
    stack = FocalStack.from_arrays(noisy, settings=distances, frame_meta=meta)
    assert register_stack(stack, PRESETS["default"].measure.registration) is not None
    calls: list[int] = []
    image = FocalStack.image
    monkeypatch.setattr(FocalStack, "image", lambda self, i: calls.append(i) or image(self, i))
    result, reg = depth_from_stack(stack, "default")
    assert reg is not None and sorted(calls) == list(range(len(stack)))
    assert result.method.measure.sigma_px > 0  # resolved for the frames' noise, as recorded


@pytest.mark.parametrize("n", [2, 7, 44, 300])
def test_index_to_mm_reads_its_tables_alike_by_lut_and_by_take(n: int) -> None:
    """A map's rows read the interval tables by OpenCV's LUT (up to 256 planes), a flat array by
    NumPy's take: the same floats, bit for bit, for indices between, on, beyond the planes, NaN
    and ±inf."""
    rng = np.random.default_rng(n)
    d = np.sort(rng.uniform(150.0, 2000.0, n))
    distances = d if n % 2 else d[::-1].copy()  # near to far and far to near
    x = rng.uniform(-2.0, n + 1.0, (37, 53)).astype(np.float32)
    x[rng.random(x.shape) < 0.2] = rng.integers(0, n, 1)[0]  # on a plane
    x[0, :6] = [np.nan, np.inf, -np.inf, n - 1, 0, n - 0.5]
    by_lut = index_to_mm(x, distances)
    by_take = index_to_mm(x.ravel(), distances).reshape(x.shape)
    np.testing.assert_array_equal(by_lut.view(np.uint32), by_take.view(np.uint32))


def test_two_fills_run_side_by_side_and_give_the_maps_they_give_alone():
    """OpenCV's colour-guided weighted median corrupts its heap when two threads call it at once
    (the process aborts): two depth maps made on two threads must both finish, each the map it
    is alone. In a child process, so that an abort is this test's failure, not the run's end."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(
        """
        from concurrent.futures import ThreadPoolExecutor
        import numpy as np
        from modar.stages import FillConfig, Peak, fill
        from modar.sweep import FocusState

        rng = np.random.default_rng(0)
        h, w = 160, 200
        st = FocusState(
            best=np.ones((h, w), np.float32),
            index=np.zeros((h, w), np.uint8),
            composite=rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
            distances_mm=np.arange(1.0, 11.0),
        )
        peak = Peak(rng.uniform(0, 9, (h, w)).astype(np.float32), np.zeros((h, w), np.float32))
        valid = rng.random((h, w)) < 0.6
        config = FillConfig("median", radius_px=2, downscale=1)
        alone = fill(st, peak, valid, config)
        with ThreadPoolExecutor(2) as pool:
            for _ in range(8):
                maps = list(pool.map(lambda _: fill(st, peak, valid, config), range(2)))
                assert all(np.array_equal(m, alone, equal_nan=True) for m in maps)
        print("ok")
        """
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0 and run.stdout.strip() == "ok", (run.returncode, run.stderr[-2000:])
