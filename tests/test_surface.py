"""The dense map's surface fit (modar.surface): exact on smooth surfaces, never across a step."""

from __future__ import annotations

import numpy as np
import pytest

from modar.method import PRESETS
from modar.pipeline import refine, sweep
from modar.surface import SurfaceConfig, savgol_taps, smooth_surface


def _reference(z: np.ndarray, config: SurfaceConfig) -> np.ndarray:
    """The fit written out: every pixel's biquadratic by least squares over its window of the
    odd-reflected map, its centre value kept where it is within the bound."""
    r = config.size_px // 2
    p = np.pad(z.astype(np.float64), r, mode="reflect", reflect_type="odd")
    u = np.arange(-r, r + 1, dtype=np.float64)
    uu, vv = np.meshgrid(u, u, indexing="ij")
    A = np.stack([uu**a * vv**b for a in range(3) for b in range(3)], -1).reshape(-1, 9)
    centre = np.linalg.pinv(A)[0]  # the coefficient c00 = the fit's value at the centre
    out = z.astype(np.float64).copy()
    for y in range(z.shape[0]):
        for x in range(z.shape[1]):
            q = centre @ p[y : y + 2 * r + 1, x : x + 2 * r + 1].ravel()
            if abs(q - z[y, x]) <= config.max_change_planes:
                out[y, x] = q
    return out


def test_the_taps_fit_a_quadratic_exactly() -> None:
    for size in (3, 7, 15, 63):
        t = savgol_taps(size).astype(np.float64)
        u = np.arange(size) - size // 2
        assert t.sum() == pytest.approx(1.0)
        for coef in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.5, -0.2, 0.03)):
            poly = coef[0] + coef[1] * u + coef[2] * u**2
            assert t @ poly == pytest.approx(coef[0], abs=1e-6)


def test_a_biquadratic_surface_is_kept_and_a_plane_even_at_the_border() -> None:
    y, x = np.mgrid[0:90, 0:70].astype(np.float64)
    plane = (1.0 + 0.02 * x - 0.03 * y).astype(np.float32)
    np.testing.assert_allclose(smooth_surface(plane, SurfaceConfig()), plane, atol=1e-5)
    curved = (2.0 + 0.01 * x + 2e-4 * (x - 30) ** 2 - 1e-4 * (y - 40) * (x - 20)).astype(np.float32)
    inner = np.s_[7:-7, 7:-7]  # the odd reflection reproduces a plane, not a curvature
    np.testing.assert_allclose(
        smooth_surface(curved, SurfaceConfig())[inner], curved[inner], atol=1e-5
    )


def test_noise_on_a_slope_is_averaged_away() -> None:
    rng = np.random.default_rng(1)
    y, x = np.mgrid[0:120, 0:160].astype(np.float32)
    truth = 0.02 * x + 0.01 * y
    noisy = (truth + rng.normal(0.0, 0.1, truth.shape)).astype(np.float32)
    fitted = smooth_surface(noisy, SurfaceConfig(15, 0.5))
    assert np.abs(fitted - truth).mean() < 0.25 * np.abs(noisy - truth).mean()


def test_a_step_stays_where_it_is_and_no_pixel_moves_past_the_bound() -> None:
    z = np.zeros((60, 80), np.float32)
    z[:, 40:] = 3.0  # a step of three planes
    out = smooth_surface(z, SurfaceConfig(15, 0.5))
    np.testing.assert_allclose(out[:, :33], z[:, :33], atol=1e-5)  # out of the window's reach
    np.testing.assert_allclose(out[:, 47:], z[:, 47:], atol=1e-5)
    at_step = np.abs(out - z)[:, 38:42]  # the fit there is half of either side: refused
    assert at_step.max() == 0.0
    rng = np.random.default_rng(2)
    noisy = (z + rng.normal(0.0, 0.05, z.shape)).astype(np.float32)
    out = smooth_surface(noisy, SurfaceConfig(15, 0.5))
    assert np.abs(out - noisy).max() <= 0.5 + 1e-6  # within reach, at most the bound
    assert np.all(out[:, :40] < 1.0) and np.all(out[:, 40:] > 2.0)  # the step stays where it is


def test_the_striped_fit_is_the_fit_written_out() -> None:
    rng = np.random.default_rng(3)
    y, x = np.mgrid[0:300, 0:37].astype(np.float32)
    z = (0.01 * x + 0.004 * y + rng.normal(0.0, 0.3, x.shape)).astype(np.float32)
    z[100:140, 10:20] += 2.0  # a block in front: its edges refused
    config = SurfaceConfig(7, 0.5)
    np.testing.assert_allclose(smooth_surface(z, config), _reference(z, config), atol=2e-5)


def test_an_unknown_pixel_stays_unknown_and_its_neighbours_keep_their_values() -> None:
    rng = np.random.default_rng(4)
    z = rng.normal(5.0, 0.1, (40, 40)).astype(np.float32)
    z[20, 20] = np.nan
    out = smooth_surface(z, SurfaceConfig(9, 0.5))
    assert np.isnan(out[20, 20]) and np.isfinite(np.delete(out.ravel(), 20 * 40 + 20)).all()
    np.testing.assert_array_equal(out[16:25, 16:25], z[16:25, 16:25])  # the NaN in reach
    assert not np.array_equal(out[:8], z[:8])  # away from it, fitted


def test_off_and_too_small_return_the_map_itself() -> None:
    z = np.ones((5, 5), np.float32)
    assert smooth_surface(z, SurfaceConfig(0)) is z
    assert smooth_surface(z, SurfaceConfig(15)) is z  # smaller than the neighbourhood


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"size_px": 4}, "odd integer"),
        ({"size_px": 65}, "odd integer"),
        ({"size_px": 1}, "odd integer"),
        ({"size_px": True}, "odd integer"),
        ({"size_px": 7.0}, "odd integer"),
        ({"max_change_planes": 0.0}, "max_change_planes"),
        ({"max_change_planes": float("nan")}, "max_change_planes"),
    ],
)
def test_a_bad_config_is_refused_by_name(kw, match) -> None:
    with pytest.raises(ValueError, match=match):
        SurfaceConfig(**kw)


def test_the_default_runs_the_fit_on_its_filled_map_and_the_thesis_not() -> None:
    rng = np.random.default_rng(5)
    h, w, n = 48, 64, 7
    texture = rng.random((h, w)).astype(np.float32)
    frames = []
    for i in range(n):  # a slope: the sharp frame moves across the columns
        sharp_col = (i + 0.5) * w / n
        sigma = np.abs(np.arange(w) - sharp_col)[None, :] / 12.0 + 0.3
        blurred = np.empty_like(texture)
        for j in range(w):
            k = int(min(6, max(0, round(sigma[0, j] * 2))))
            lo, hi = max(0, j - k), min(w, j + k + 1)
            blurred[:, j] = texture[:, lo:hi].mean(axis=1)
        frames.append(np.repeat((blurred * 255).astype(np.uint8)[..., None], 3, axis=2))
    distances = [300.0 + 20.0 * i for i in range(n)]
    default = PRESETS["default"]
    state = sweep(frames, distances, default)
    fitted = refine(state, default)
    plain = refine(state, default.replace(surface=SurfaceConfig(0)))
    assert fitted.method.surface == SurfaceConfig()
    np.testing.assert_array_equal(fitted.index, smooth_surface(plain.index, SurfaceConfig()))
    assert not np.array_equal(fitted.index, plain.index)
    np.testing.assert_array_equal(fitted.sparse_mm, plain.sparse_mm)  # the measured map: unfitted
    thesis = refine(sweep(frames, distances, "thesis"), "thesis")
    assert thesis.method.surface.size_px == 0
