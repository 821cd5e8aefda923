"""Sub-plane peak fits, reliability and uncertainty — and the running statistics they need."""

import cv2
import numpy as np
import pytest

from modar.depth import FocusAccumulator, FocusState
from modar.focus import LoG, to_gray
from modar.measures import make_measure
from modar.refine import (MIN_NOISE_SCALE, fit_peak, near_clipped, noise_response, noise_scale, noise_sigma, plane_diopters, reliability_db,
                          uncertainty_mm)


def _state(curve, dpt, *, K=1):
    """A one-pixel FocusState from a full focus curve (responses per plane) and plane diopters."""
    curve = np.asarray(curve, np.float32)
    k = int(np.argmax(curve))
    n = len(curve)
    px = lambda i: np.full((1, 1), curve[i] if 0 <= i < n else 0.0, np.float32)  # noqa: E731
    return FocusState(
        best=px(k), index=np.full((1, 1), k, np.uint8), prev=px(k - 1), next=px(k + 1), composite=None,
        distances_mm=list(1000.0 / np.asarray(dpt)), scale=1.0, measure="test",
        sum=np.full((1, 1), curve.sum(), np.float32),
        second=np.full((1, 1), max([curve[i] for i in range(n) if abs(i - k) >= 2] or [0.0]), np.float32),
        min=np.full((1, 1), curve.min(), np.float32),
        more_prev=[px(k - j) for j in range(2, K + 1)], more_next=[px(k + j) for j in range(2, K + 1)],
    )


@pytest.mark.parametrize("peak", [2.0, 2.3, 2.49, 1.6])
def test_gaussian_fit_recovers_a_gaussian_peak_with_non_uniform_spacing(peak):
    dpt = np.array([4.0, 3.2, 2.5, 1.9, 1.4, 1.0])  # spacing shrinks: not uniform
    # The curve is Gaussian in diopters around the peak's diopter.
    mu = np.interp(peak, np.arange(6), dpt)
    curve = 50 * np.exp(-((dpt - mu) ** 2) / (2 * 0.6**2))
    fit = fit_peak(_state(curve, dpt), interpolation="gauss")
    assert fit.interpolated[0, 0]
    assert float(fit.dpt[0, 0]) == pytest.approx(mu, abs=1e-4)
    assert float(fit.depth_mm[0, 0]) == pytest.approx(1000 / mu, rel=1e-4)


def test_parabola_fit_is_exact_on_a_parabola_and_none_keeps_the_plane():
    dpt = np.array([3.0, 2.5, 2.0, 1.5])
    curve = 100 - 40 * (dpt - 2.2) ** 2
    assert float(fit_peak(_state(curve, dpt), interpolation="parabola").dpt[0, 0]) == pytest.approx(2.2, abs=1e-5)
    none = fit_peak(_state(curve, dpt), interpolation="none")
    assert float(none.dpt[0, 0]) == 2.0 and not none.interpolated[0, 0]


@pytest.mark.parametrize("kind", ["gauss-lsq", "centroid", "hybrid"])
def test_wide_fits_recover_a_flat_topped_curve(kind):
    # A plateau three planes wide (the point-sampled disk renderer makes these): the 3-point fit
    # only sees the top, the wide fits see the flanks.
    dpt = 3.0 - 0.1 * np.arange(16)
    true = 7.4
    x = np.arange(16) - true
    curve = 80 / (1 + np.maximum(np.abs(x) - 1.5, 0) ** 2)
    curve[7] *= 1.01  # noise decides the winner inside the plateau
    wide = fit_peak(_state(curve, dpt, K=4), interpolation=kind)
    three = fit_peak(_state(curve, dpt), interpolation="gauss")
    truth = 3.0 - 0.1 * true
    assert abs(float(wide.dpt[0, 0]) - truth) < 0.01
    assert abs(float(wide.dpt[0, 0]) - truth) < abs(float(three.dpt[0, 0]) - truth)


def test_evenly_spaced_fast_path_matches_the_general_fits(rng):
    # Random focus curves (winners everywhere, the ends included) on an even sweep: the paired,
    # float32 path for evenly spaced planes gives the general path's fits.
    from modar import refine as R

    n, K, h, w = 12, 4, 30, 40
    dpt = 3.0 - 0.125 * np.arange(n)
    mu = rng.uniform(-0.4, n - 0.6, (h, w))
    width = rng.uniform(1.0, 4.0, (h, w))
    k = np.arange(n)[:, None, None]
    full = (200 * np.exp(-((k - mu) ** 2) / (2 * width**2)) + rng.uniform(0, 3, (n, h, w))).astype(np.float32)
    full = np.round(full).astype(np.uint16)
    idx = np.argmax(full, 0)
    take = lambda j: np.where((idx + j >= 0) & (idx + j < n), np.take_along_axis(full, np.clip(idx + j, 0, n - 1)[None], 0)[0], 0).astype(np.uint16)  # noqa: E731
    st = FocusState(best=take(0), index=idx.astype(np.uint8), prev=take(-1), next=take(1), composite=None,
                    distances_mm=list(1000.0 / dpt), scale=1.0, measure="test",
                    more_prev=[take(-j) for j in range(2, K + 1)], more_next=[take(j) for j in range(2, K + 1)])
    D = R.plane_diopters(st.distances_mm).astype(np.float32).astype(np.float64)
    assert R._evenly_spaced(D) and not R._evenly_spaced(D * np.linspace(1.0, 1.01, n))
    general = R._wide_offsets_band(st, D, idx, ("gauss-lsq", "centroid"))
    fast = R._wide_offsets_uniform(st, n, idx, ("gauss-lsq", "centroid"))
    for kind in ("gauss-lsq", "centroid"):
        (oa, ka, ca), (ob, kb, cb) = general[kind], fast[kind]
        assert (ka == kb).mean() > 0.998, kind
        both = ka & kb
        assert np.abs(oa - ob)[both].max() < 2e-3, kind
        assert np.allclose(ca[both], cb[both], rtol=1e-3, atol=1e-5), kind
    assert (idx == 0).any() and (idx == n - 1).any()  # the one-sided ends were exercised


def test_wide_fit_keeps_a_symmetric_window_at_the_ends():
    dpt = 3.0 - 0.1 * np.arange(10)
    curve = 80 * np.exp(-((np.arange(10) - 0.8) ** 2) / 2.0)
    fit = fit_peak(_state(curve, dpt, K=4), interpolation="centroid")
    # Winner is plane 1: one sample on each side only, so the peak stays between planes 0 and 2.
    assert 2.8 <= float(fit.dpt[0, 0]) <= 3.0


def _state_of_curves(full, dpt, K):
    """A FocusState from full focus curves (n×H×W): the winner and K neighbours on each side."""
    n = full.shape[0]
    idx = np.argmax(full, 0)

    def take(j):
        inside = (idx + j >= 0) & (idx + j < n)
        return np.where(inside, np.take_along_axis(full, np.clip(idx + j, 0, n - 1)[None], 0)[0], 0).astype(np.float32)

    return FocusState(best=take(0), index=idx.astype(np.uint8), prev=take(-1), next=take(1), composite=None,
                      distances_mm=list(1000.0 / dpt), scale=1.0, measure="test",
                      more_prev=[take(-j) for j in range(2, K + 1)], more_next=[take(j) for j in range(2, K + 1)])


@pytest.mark.parametrize("shape", ["gaussian", "flat-top"])
def test_sweep_ends_are_fitted_against_the_sweeps_own_curve(rng, monkeypatch, shape):
    # Peaks everywhere, the two ends included (up to half a plane beyond them): the symmetric
    # wide fit has no support at an end plane; the template learnt from the interior pixels
    # recovers those peaks, and leaves every other pixel as it was. The depth varies smoothly
    # across the image, as a windowed measure makes it (the end fit shares one fit among the
    # pixels of a 2×2 block with the same winner).
    import modar.refine as mr

    n, K, h, w = 14, 4, 60, 80
    dpt = 3.0 - 0.125 * np.arange(n)
    yy, xx = np.mgrid[0:h, 0:w]
    ramp = (xx + 0.3 * yy + 2.0 * np.sin(yy / 5.0)) / (w - 1 + 0.3 * (h - 1) + 2.0)
    mu = -0.45 + (n - 0.1) * np.clip((ramp - 0.08) / 0.84, 0, 1) + rng.uniform(-0.05, 0.05, (h, w))
    k = np.arange(n)[:, None, None]
    if shape == "gaussian":
        clean = 200 * np.exp(-((k - mu) ** 2) / (2 * (1.5 + 0.3 * np.sin(xx / 7.0)) ** 2))
    else:  # the point-sampled disk renderer: exactly sharp within ±1.2 planes
        clean = 200 / (1 + (np.maximum(np.abs(k - mu) - 1.2, 0) / 1.5) ** 2)
    full = (clean * (1 + 0.01 * rng.standard_normal((n, h, w)))).astype(np.float32)
    st = _state_of_curves(full, dpt, K)
    idx = st.index.astype(int)
    pc = lambda fit: np.interp(-fit.dpt, -dpt, np.arange(n), left=np.nan, right=np.nan)  # noqa: E731
    ext = lambda fit: (3.0 - fit.dpt) / 0.125  # noqa: E731  (plane coordinate, also beyond the ends)
    with_ends = fit_peak(st, interpolation="hybrid")
    monkeypatch.setattr(mr, "_fit_ends", lambda *a: None)
    without = fit_peak(st, interpolation="hybrid")
    ends = (idx == 0) | (idx == n - 1)
    assert ends.sum() > 200 and (idx == 0).any() and (idx == n - 1).any()
    err_with = np.abs(ext(with_ends) - mu)
    err_without = np.abs(ext(without) - mu)
    assert err_with[ends].mean() < 0.5 * err_without[ends].mean()
    assert err_with[ends].mean() < 0.15
    # Interior pixels (full support) are the wide fit's own.
    inner = (idx >= K) & (idx <= n - 1 - K)
    assert np.array_equal(with_ends.dpt[inner], without.dpt[inner])
    assert np.isfinite(pc(with_ends)[inner]).all()


def test_sweep_end_fit_never_crosses_infinity(rng):
    # The last plane at 10 m, half a spacing (0.125 dpt) beyond it would be past infinity: the
    # far pixels stay finite, at most half-way from that plane to infinity.
    n, h, w = 8, 60, 60
    dpt = 0.1 + 0.25 * np.arange(n)[::-1]
    peak = rng.uniform(-0.7, n - 1 + 0.7, (h, w))
    k = np.arange(n)[:, None, None]
    st = _state_of_curves((100 * np.exp(-((k - peak) ** 2) / (2 * 1.2**2))).astype(np.float32), dpt, 2)
    fit = fit_peak(st, interpolation="hybrid")
    last = st.index == n - 1
    assert last.sum() > 100
    assert np.isfinite(fit.depth_mm).all() and float(fit.dpt[last].min()) >= 0.05 - 1e-6
    assert float(fit.dpt[last].min()) < 0.1  # it does move beyond the plane, just not past infinity


def test_sweep_end_fit_needs_interior_pixels_to_learn_from():
    # One pixel at an end plane and nothing to learn the curve from: the fit stays on the plane.
    dpt = 3.0 - 0.1 * np.arange(10)
    curve = 80 * np.exp(-((np.arange(10) - 0.3) ** 2) / 2.0)
    fit = fit_peak(_state(curve, dpt, K=4), interpolation="hybrid")
    assert float(fit.dpt[0, 0]) == pytest.approx(3.0)


def test_reliability_rejects_a_flat_region_and_accepts_texture(rng):
    h, w = 40, 80
    base = cv2.GaussianBlur((rng.random((h, w)) * 255).astype(np.float32), (0, 0), 0.8)
    base[:, : w // 2] = 128.0  # flat left half
    acc = FocusAccumulator(make_measure("sml", window="box", window_px=7), stats=True)
    for i, s in enumerate([2.5, 1.8, 1.1, 0.4, 1.1, 1.8, 2.5, 3.2]):
        img = cv2.GaussianBlur(base, (0, 0), s) + rng.normal(0, 1.0, (h, w)).astype(np.float32)
        acc.add(np.clip(img, 0, 255).astype(np.uint8), 100.0 + 10 * i)
    st = acc.state()
    for kind in ("floor", "contrast", "second", "neighbour"):
        r = reliability_db(st, kind=kind)
        flat, tex = r[8:-8, 8: w // 2 - 8], r[8:-8, w // 2 + 8:-8]
        assert np.median(tex) > np.median(flat) + 3.0, kind
    r = reliability_db(st, kind="floor")
    assert (r[8:-8, 8: w // 2 - 8] < 3.0).mean() > 0.95  # the default threshold rejects the flat half
    assert (r[8:-8, w // 2 + 8:-8] >= 3.0).mean() > 0.95
    assert np.isinf(reliability_db(st, kind="none")).all()


@pytest.mark.parametrize("sigma", [1.0, 2.5, 6.0])
def test_noise_sigma_sees_the_noise_under_smooth_content(rng, sigma):
    h, w = 120, 160
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    smooth = 60.0 + 0.5 * xx + 0.3 * yy + 20.0 * np.sin(xx / 25.0)  # locally ~linear: cancelled
    img = np.clip(np.rint(smooth + rng.normal(0, sigma, (h, w))), 0, 255).astype(np.uint8)
    assert noise_sigma(img) == pytest.approx(np.hypot(sigma, 1 / np.sqrt(12)), rel=0.15)
    rgb = np.repeat(img[:, :, None], 3, axis=2)
    assert noise_sigma(rgb) == pytest.approx(noise_sigma(img), rel=0.02)
    # Noise-free content is floored at the quantisation noise.
    assert noise_sigma(np.clip(np.rint(smooth), 0, 255).astype(np.uint8)) >= 0.3
    with pytest.raises(ValueError, match="3×3"):
        noise_sigma(np.zeros((2, 5), np.uint8))


def test_noise_response_scales_with_the_noise_and_sets_the_threshold_share():
    m = make_measure("tenengrad", 0.0, window="gauss", window_px=15)
    r1, r4 = noise_response(m, 1.0), noise_response(m, 4.0)
    assert r1 > 0 and r4 == pytest.approx(4.0 * r1, rel=0.15)  # an amplitude measure: linear in sigma
    assert noise_response(m, 2.0) == noise_response(m, 2.0)  # deterministic
    with pytest.raises(ValueError, match="sigma"):
        noise_response(m, float("nan"))
    # Floors at, 4× and 100× the noise's response: the full threshold, half of it, the smallest share.
    curve = lambda fl: [fl, fl, fl, fl, 2 * fl, fl, fl, fl]  # noqa: E731
    shares = [float(noise_scale(_state(curve(f * r1), np.linspace(5, 3, 8)), r1, 2.0)[0, 0]) for f in (1.0, 4.0, 100.0)]
    assert shares[0] == 1.0 and shares[1] == pytest.approx(0.5, rel=0.02) and shares[2] == MIN_NOISE_SCALE


def test_reliability_needs_the_running_statistics(rng):
    acc = FocusAccumulator(LoG(1.0))
    for i in range(3):
        acc.add((rng.random((8, 8)) * 255).astype(np.uint8), 10.0 + i)
    with pytest.raises(ValueError, match="stats=True"):
        reliability_db(acc.state(), kind="floor")


def test_running_statistics_and_neighbours_match_the_full_stack(rng):
    base = (rng.random((20, 30)) * 255).astype(np.uint8)
    frames = [cv2.GaussianBlur(base, (0, 0), s) for s in (2.0, 1.5, 1.2, 0.6, 0.3, 0.9, 1.8, 2.5, 0.5)]
    full = np.stack([LoG(1.0)(to_gray(f)).astype(np.float32) for f in frames])
    n = len(frames)
    for order in (1, -1):  # near → far and far → near sweeps
        acc = FocusAccumulator(LoG(1.0), neighbours=3, stats=True)
        for i in list(range(n))[::order]:
            acc.add(frames[i], 10.0 + i)
        st = acc.state()
        idx = st.index.astype(int)
        for j in (1, 2, 3):
            for sign, got in ((-1, st.prev if j == 1 else st.more_prev[j - 2]), (1, st.next if j == 1 else st.more_next[j - 2])):
                k = idx + sign * j
                exp = np.where((k >= 0) & (k < n), np.take_along_axis(full, np.clip(k, 0, n - 1)[None], 0)[0], 0)
                assert np.array_equal(got, exp), (order, j, sign)
        assert np.allclose(st.sum, full.sum(0))
        far = np.abs(np.arange(n)[:, None, None] - idx[None]) >= 2
        assert np.array_equal(st.second, np.where(far, full, 0).max(0))


def test_uncertainty_grows_with_depth_squared_and_falls_with_reliability():
    dpt = np.array([4.0, 3.0, 2.0, 1.0, 0.5])
    curve = 100 * np.exp(-((np.arange(5) - 2.2) ** 2) / 2.0)
    fit = fit_peak(_state(curve, dpt), interpolation="gauss")
    lo = uncertainty_mm(fit, np.full((1, 1), 30.0, np.float32))
    hi = uncertainty_mm(fit, np.full((1, 1), 3.0, np.float32))
    assert 0 < float(lo[0, 0]) < float(hi[0, 0])
    # Never worse than the quantisation of the planes (Δ/√12 in diopters, then z²/1000).
    z = float(fit.depth_mm[0, 0])
    assert float(hi[0, 0]) <= 1.0 / np.sqrt(12) * z * z / 1000 + 1e-3
    none = fit_peak(_state(curve, dpt), interpolation="none")
    assert float(uncertainty_mm(none)[0, 0]) == pytest.approx(1.0 / np.sqrt(12) * 500**2 / 1000, rel=1e-4)


def test_plane_diopters():
    assert plane_diopters([250.0, 500.0, np.inf]).tolist() == [4.0, 2.0, 0.0]
    with pytest.raises(ValueError):
        plane_diopters([100.0])


@pytest.mark.parametrize("kind", ["hybrid", "gauss-lsq", "centroid"])
def test_wide_fits_in_bands_of_rows_equal_the_whole_image(rng, monkeypatch, kind):
    import dataclasses

    import modar.refine as mr

    base = (rng.random((37, 23)) * 255).astype(np.uint8)
    frames = [cv2.GaussianBlur(base, (0, 0), s) for s in (2.0, 1.5, 1.0, 0.4, 0.8, 1.6, 2.2)]
    acc = FocusAccumulator(LoG(1.0), neighbours=3, stats=True)
    for i, f in enumerate(frames):
        acc.add(f, 100.0 + 20 * i)
    st = acc.state()
    whole = fit_peak(st, interpolation=kind)
    monkeypatch.setattr(mr, "_BAND_PX", 5 * 23)  # 5-row bands, the last one partial
    banded = fit_peak(st, interpolation=kind)
    for f in dataclasses.fields(whole):
        a, b = getattr(whole, f.name), getattr(banded, f.name)
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b, equal_nan=True), f.name


def test_near_clipped_marks_a_window_around_saturated_pixels():
    img = np.full((20, 30, 3), 120, np.uint8)
    img[10, 15, 2] = 250
    m = near_clipped(img, 3)
    assert m[7:14, 12:19].all() and m.sum() == 49
    assert not near_clipped(np.full((20, 30), 249, np.uint8), 3).any()
    assert near_clipped(np.full((4, 4), 1.0, np.float32), 0).all()
    assert near_clipped(np.full((4, 4), 65535, np.uint16), 1).all()


def test_noise_helpers_survive_nan_pixels_and_blind_measures():
    img = np.full((40, 40), 0.5, np.float32)
    img[5, 5] = np.nan
    assert noise_sigma(img) == pytest.approx(0.3)  # flat: the floor, not NaN
    st = _state([1.0, 1.0, 3.0, 1.0, 1.0], np.linspace(5, 3, 5))
    assert (noise_scale(st, 0.0, 2.0) == 1.0).all() and (noise_scale(st, float("nan"), 2.0) == 1.0).all()
