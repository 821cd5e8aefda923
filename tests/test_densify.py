"""Outlier removal and edge-aware, confidence-weighted filling."""

import numpy as np
import pytest

from modar.densify import FILLS, despeckle, fgs_fill, fill, guided_fill, median_outliers, pushpull_fill


@pytest.fixture
def scene(rng):
    """Two planes meeting at a vertical edge that the guide image shows, sparse samples."""
    h, w = 60, 90
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    truth = np.where(xx < 45, 2.0 + 0.01 * xx, 1.0 + 0.005 * yy).astype(np.float32)
    guide = np.where(xx < 45, 60.0, 180.0).astype(np.float32) + rng.normal(0, 1.0, (h, w)).astype(np.float32)
    conf = (rng.random((h, w)) < 0.3).astype(np.float32)
    conf[15:40, 10:35] = 0.0  # a big hole inside the left plane
    conf[:, 40:50] = 0.0  # nothing measured along the edge
    return truth, guide, conf


@pytest.mark.parametrize("method", ["fgs", "guided"])
def test_edge_aware_fill_recovers_both_planes_and_keeps_the_edge(scene, method):
    truth, guide, conf = scene
    out = fill(truth, conf, guide, method=method)
    assert np.isfinite(out).all()
    err = np.abs(out - truth)
    assert np.median(err) < 0.01
    assert err[15:40, 10:35].mean() < 0.05  # the hole
    # Across the unmeasured edge band the guide keeps the two planes apart; the push-pull
    # baseline (not edge-aware) blurs them together.
    band = (slice(5, -5), slice(40, 50))
    base = np.abs(pushpull_fill(truth, conf) - truth)[band].mean()
    # The global smoother propagates along the guide's edges across the whole gap; the guided
    # filter, a local window, only partly.
    assert err[band].mean() < (0.15 if method == "fgs" else 0.6) * base


def test_fill_none_leaves_the_holes_and_everything_fills_every_pixel(scene):
    truth, guide, conf = scene
    assert np.isnan(fill(truth, conf, guide, method="none")[conf == 0]).all()
    for m in FILLS[1:]:
        assert np.isfinite(fill(truth, conf, guide, method=m)).all(), m
    with pytest.raises(ValueError, match="densification"):
        fill(truth, conf, guide, method="magic")


def test_fgs_without_data_somewhere_is_nan_and_fill_falls_back():
    v = np.zeros((10, 12), np.float32)
    c = np.zeros((10, 12), np.float32)
    c[2, 3] = 1.0
    v[2, 3] = 5.0
    assert np.isfinite(fgs_fill(v, c, None)).any()
    assert np.allclose(fill(v, c, None, method="fgs"), 5.0, atol=1e-4)
    assert np.allclose(guided_fill(v, c, None), 5.0, atol=1e-4)


def test_fgs_cache_reuses_the_factorisation_with_identical_results(scene):
    """A cache keeps the guide's factorisation: new confidences (a threshold change) give
    exactly what a fresh solve gives, and the thomas solver matches a dense solve."""
    truth, guide, conf = scene
    cache: dict = {}
    first = fgs_fill(truth, conf, guide, cache=cache)
    assert len(cache) == 1
    other = np.where(conf > 0, conf * 0.5, 0.0).astype(np.float32)
    other[:, :20] = 0.0
    cached = fgs_fill(truth, other, guide, cache=cache)
    assert np.array_equal(cached, fgs_fill(truth, other, guide))
    assert np.array_equal(first, fgs_fill(truth, conf, guide, cache=cache))
    assert len(cache) == 1
    fgs_fill(truth, conf, guide, cache=cache, lam=10.0)
    assert len(cache) == 2  # other parameters, another factorisation


def test_line_solver_matches_a_dense_solve(rng):
    from modar.densify import _solve_rows

    n, m, lam = 9, 4, 3.0
    w = rng.random((n - 1, m)).astype(np.float32)
    d = rng.random((n, 2, m)).astype(np.float32)
    got = _solve_rows(d.copy(), w, lam)
    for j in range(m):
        A = np.eye(n)
        for i in range(n - 1):
            a = lam * w[i, j]
            A[i, i] += a
            A[i + 1, i + 1] += a
            A[i, i + 1] -= a
            A[i + 1, i] -= a
        for k in range(2):
            assert np.allclose(got[:, k, j], np.linalg.solve(A, d[:, k, j]), atol=1e-5)


@pytest.mark.parametrize("n", [96, 97, 150, 401])
def test_partitioned_solver_matches_thomas(rng, n):
    """The partitioned solver (long lines) gives the Thomas algorithm's answer, padding included."""
    from modar.densify import _LineSolver, _solve_rows

    m = 7
    w = (rng.random((n - 1, m)) ** 4).astype(np.float32)
    w[n // 3] = 0.0  # an edge: no coupling at all
    d = rng.random((n, 2, m)).astype(np.float32)
    ref = _solve_rows(d.copy(), w, 11.0)
    got = _LineSolver(w, 11.0).solve(d.copy())
    assert got.shape == ref.shape
    assert np.allclose(got, ref, atol=2e-5)


def test_depth_edges_keep_a_step_the_guide_does_not_show(rng):
    """Two planes 6 plane spacings apart behind one continuous texture: guided by the texture
    alone the smoother blurs the step; with the measured depth as a second guide it stays sharp."""
    h, w = 40, 80
    xx = np.mgrid[0:h, 0:w][1]
    truth = np.where(xx < 40, 2.0, 8.0).astype(np.float32)
    guide = rng.normal(128, 3, (h, w)).astype(np.float32)  # texture, no edge at x = 40
    noisy = truth + rng.normal(0, 0.1, (h, w)).astype(np.float32)
    conf = np.ones((h, w), np.float32)
    ok = np.ones((h, w), bool)
    plain = fill(noisy, conf, guide, method="fgs", lam=200.0)
    aware = fill(noisy, conf, guide, method="fgs", lam=200.0, depth_edges=(noisy, ok))
    band = (slice(None), slice(36, 44))
    assert np.abs(plain - truth)[band].mean() > 0.5
    assert np.abs(aware - truth)[band].mean() < 0.2 < 0.5 < np.abs(plain - truth)[band].mean()
    # Inside each plane both still smooth the noise.
    inner = (slice(None), slice(5, 30))
    assert np.abs(aware - truth)[inner].std() < 0.5 * np.abs(noisy - truth)[inner].std()


def test_despeckle_removes_small_blobs_only():
    v = np.full((40, 40), 10.0, np.float32)
    v[5:7, 5:7] = 14.0  # a 4-pixel blob 4 planes off
    v[20:35, 20:35] = 14.0  # a large region: a real surface
    valid = np.ones(v.shape, bool)
    out = despeckle(v, valid, max_size=20, max_diff=1.0, quantum=1 / 16)
    assert not out[5:7, 5:7].any() and out[20:35, 20:35].all() and out[0, 0]


def test_median_outliers_rejects_spikes(rng):
    v = (1.0 + 0.01 * rng.standard_normal((30, 30))).astype(np.float32)
    v[10, 10] = 5.0
    valid = np.ones(v.shape, bool)
    valid[0:3, :] = False
    out = median_outliers(v, valid, max_diff=0.5)
    assert not out[10, 10] and out[15:, :].all() and not out[0:3].any()


@pytest.mark.parametrize("shape", [(40, 80), (39, 81)])  # the exact 2× path and any other size
def test_upsampling_to_the_data_is_bilinear_without_data_and_keeps_a_step(rng, shape):
    # A half-resolution fill straddles a step (its boundary cell mixes both sides); bilinear
    # interpolation back spreads that mix over two full-resolution pixels each side, the
    # data-weighted one puts every measured pixel on its own side.
    import cv2

    from modar.densify import _upsample_to_data

    h, w = shape
    low_shape = (-(-h // 2), -(-w // 2))
    low = rng.normal(0.0, 1.0, low_shape).astype(np.float32)
    none = np.zeros((h, w), np.float32)
    assert np.allclose(_upsample_to_data(low, (h, w), low[:1, :1].repeat(h, 0).repeat(w, 1), none, 0.5),
                       cv2.resize(low, (w, h), interpolation=cv2.INTER_LINEAR), atol=1e-6)
    xx = np.mgrid[0:h, 0:w][1]
    truth = np.where(xx < 41, 2.0, 8.0).astype(np.float32)
    noisy = truth + rng.normal(0, 0.05, (h, w)).astype(np.float32)
    coarse = cv2.resize(truth, (low_shape[1], low_shape[0]), interpolation=cv2.INTER_AREA)
    bilinear = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR)
    ones = np.ones((h, w), np.float32)
    ours = _upsample_to_data(coarse, (h, w), noisy, ones, 0.5)
    band = (slice(None), slice(38, 44))
    assert np.abs(bilinear - truth)[band].mean() > 0.5
    assert np.abs(ours - truth)[band].mean() < 0.5 * np.abs(bilinear - truth)[band].mean()
    if shape == (40, 80):  # cells aligned with the step: no tap has to mix both sides
        assert np.abs(ours - truth)[band].mean() < 0.1
    # Away from the step it is the bilinear result (the taps agree with the data).
    assert np.allclose(ours[:, 5:30], bilinear[:, 5:30], atol=1e-3)


def test_fill_at_half_resolution_keeps_measured_steps_sharp(rng):
    h, w = 40, 80
    xx = np.mgrid[0:h, 0:w][1]
    truth = np.where(xx < 41, 2.0, 8.0).astype(np.float32)
    noisy = truth + rng.normal(0, 0.05, (h, w)).astype(np.float32)
    guide = rng.normal(128, 3, (h, w)).astype(np.float32)
    conf = np.ones((h, w), np.float32)
    ok = np.ones((h, w), bool)
    kw = dict(method="fgs", lam=200.0, downscale=2, depth_edges=(noisy, ok))
    plain = fill(noisy, conf, guide, **kw)
    sharp = fill(noisy, conf, guide, sigma_data=0.5, **kw)
    band = (slice(None), slice(38, 44))
    assert np.abs(sharp - truth)[band].mean() < 0.5 * np.abs(plain - truth)[band].mean()


def _two_surfaces(rng, *, colour: bool):
    """A near surface (left, 3 dpt) before a far one (right, 2 dpt) meeting at x = 48, both with
    busy texture; the measured depth ramps over the far side's first five pixels (the focus
    window's bleeding). With ``colour`` the two differ in hue, else only their textures differ."""
    h, w = 64, 96
    xx = np.arange(w)
    truth = np.where(xx < 48, 3.0, 2.0).astype(np.float32)[None, :].repeat(h, 0)
    measured = truth.copy()
    measured[:, 48:53] = np.linspace(2.85, 2.15, 5, dtype=np.float32)[None, :]
    lum = rng.normal(0.0, 25.0, (h, w))
    img = np.empty((h, w, 3), np.float32)
    tint = np.where(xx < 48, 1.0, -1.0)[None, :] * (40.0 if colour else 0.0)
    img[:, :, 0] = 128 + lum + tint
    img[:, :, 1] = 128 + lum
    img[:, :, 2] = 128 + lum - tint
    return truth, measured, np.clip(img, 0, 255).astype(np.uint8)


def test_sharpen_steps_moves_a_ramped_step_to_the_colour_edge(rng):
    from modar.densify import sharpen_steps

    truth, measured, img = _two_surfaces(rng, colour=True)
    out = sharpen_steps(measured, img, min_step=0.4)
    band = np.s_[:, 44:58]
    before, after = np.abs(measured - truth)[band].mean(), np.abs(out - truth)[band].mean()
    assert after < 0.3 * before
    assert np.array_equal(out[:, :30], measured[:, :30]) and np.array_equal(out[:, 70:], measured[:, 70:])
    # Same on the full-resolution path.
    out1 = sharpen_steps(measured, img, min_step=0.4, downscale=1)
    assert np.abs(out1 - truth)[band].mean() < 0.3 * before
    # uint16 and float images are the same colours.
    out16 = sharpen_steps(measured, img.astype(np.uint16) * 257, min_step=0.4)
    outf = sharpen_steps(measured, img.astype(np.float32) / 255.0, min_step=0.4)
    assert np.allclose(out16, out) and np.allclose(outf, out)


def test_sharpen_steps_leaves_steps_the_colours_do_not_show(rng):
    from modar.densify import sharpen_steps

    truth, measured, img = _two_surfaces(rng, colour=False)
    out = sharpen_steps(measured, img, min_step=0.4)
    assert np.abs(out - truth).mean() <= 1.05 * np.abs(measured - truth).mean()
    gray = img[:, :, 1]
    assert np.abs(sharpen_steps(measured, gray, min_step=0.4) - truth).mean() <= 1.05 * np.abs(measured - truth).mean()
    # No step larger than min_step: nothing to do.
    smooth = np.linspace(2.0, 3.0, 96, dtype=np.float32)[None, :].repeat(64, 0)
    assert np.array_equal(sharpen_steps(smooth, img, min_step=0.4), smooth)


def test_sharpen_steps_checks_its_input(rng):
    from modar.densify import sharpen_steps

    v = np.zeros((16, 16), np.float32)
    with pytest.raises(ValueError, match="image is"):
        sharpen_steps(v, np.zeros((8, 16, 3), np.uint8), min_step=1.0)
    with pytest.raises(ValueError, match="majority"):
        sharpen_steps(v, np.zeros((16, 16, 3), np.uint8), min_step=1.0, majority=0.5)
    with pytest.raises(ValueError, match="min_step"):
        sharpen_steps(v, np.zeros((16, 16, 3), np.uint8), min_step=0.0)
    with pytest.raises(ValueError, match="H×W"):
        sharpen_steps(np.zeros((16, 16, 2), np.float32), np.zeros((16, 16, 3), np.uint8), min_step=1.0)


def test_sharpen_steps_bounds_its_work_and_reads_float_images_either_way(rng, monkeypatch):
    import modar.densify as densify
    from modar.densify import sharpen_steps

    truth, measured, img = _two_surfaces(rng, colour=True)
    ref = sharpen_steps(measured, img, min_step=0.4)
    # Float colours in gray levels (as guide_image takes them) are the uint8 colours.
    assert np.allclose(sharpen_steps(measured, img.astype(np.float32), min_step=0.4), ref)
    # A NaN in the image does not break it.
    bad = img.astype(np.float32) / 255.0
    bad[3, 3, 0] = np.nan
    assert np.isfinite(sharpen_steps(measured, bad, min_step=0.4)).all()
    band = np.s_[:, 44:58]
    # Odd sizes: the step is found at the same place on a map one pixel narrower.
    odd = sharpen_steps(measured[:, :-1], img[:, :-1], min_step=0.4)
    assert np.abs(odd - truth[:, :-1])[band].mean() < 0.3 * np.abs(measured - truth)[band].mean()
    # Over the budget the grid coarsens: still done, still better than the ramp.
    monkeypatch.setattr(densify, "STEP_BUDGET", 1000)
    coarse = sharpen_steps(measured, img, min_step=0.4)
    assert np.abs(coarse - truth)[band].mean() < 0.6 * np.abs(measured - truth)[band].mean()
