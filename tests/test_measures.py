"""Focus measures: protocol, units, windows, and each one finding the sharp frame."""

import cv2
import numpy as np
import pytest

from modar.focus import (
    PRESMOOTHING_TAIL,
    FocusMeasure,
    LaplacianEnergy,
    LoG,
    gaussian_ksize,
    presmoothing_kernel,
    to_gray,
    window_mean,
)
from modar.measures import MEASURES, make_measure
from modar.method import PRESETS
from modar.pipeline import refine
from modar.stages import FillConfig, PeakConfig, SelectConfig
from modar.sweep import FocusAccumulator

#: The 3×3 Laplacian kernel of the thesis (Algorithm 1). OpenCV's ``Laplacian(ksize=1)`` is the
#: same kernel with the opposite sign, which the absolute response does not see.
THESIS_LAPLACIAN = np.array([[0, -1, 0], [-1, 4, -1], [0, -1, 0]], dtype=np.float32)


@pytest.fixture
def texture(rng):
    return cv2.GaussianBlur((rng.random((48, 64)) * 255).astype(np.uint8), (0, 0), 0.8)


@pytest.mark.parametrize("name", list(MEASURES))
def test_every_measure_fits_the_protocol_and_prefers_sharp(name, texture):
    m = make_measure(name, window="box", window_px=7)
    assert isinstance(m, FocusMeasure) and m.name == name and m.scale > 0
    sharp = m(texture).astype(np.float64).copy()
    blurred = m(cv2.GaussianBlur(texture, (0, 0), 2.0)).astype(np.float64)
    assert sharp.shape == texture.shape
    assert (sharp[8:-8, 8:-8] > blurred[8:-8, 8:-8]).mean() > 0.95


@pytest.mark.parametrize("name", list(MEASURES))
def test_uint8_uint16_and_float_inputs_agree_in_gray_levels(name, texture):
    m = make_measure(name, window="box", window_px=5)
    a = m(to_gray(texture)).astype(np.float64) / m.scale
    b = m(to_gray(texture.astype(np.uint16) * 257)).astype(np.float64) / m.scale
    c = m(to_gray(texture.astype(np.float32) / 255.0)).astype(np.float64) / m.scale
    inner = (slice(6, -6), slice(6, -6))
    tol = 0.02 * float(np.abs(a[inner]).max()) + 0.2  # int16 means round to 1/8 gray level
    assert np.abs(a - b)[inner].max() < tol and np.abs(a - c)[inner].max() < tol


def test_log_without_window_is_the_thesis_measure_and_windowed_is_its_mean(texture):
    thesis = LoG(1.5)(texture).copy()
    assert np.array_equal(make_measure("log", 1.5, window="none")(texture), thesis)
    boxed = LoG(1.5, window="box", window_px=5)(texture)
    assert np.array_equal(boxed, window_mean(thesis, window="box", window_px=5))
    assert repr(LoG(1.5)) == "LoG(sigma=1.5)"


def test_thesis_kernel_and_fast_path_agree_with_float_reference(rng):
    img = (rng.random((50, 60)) * 255).astype(np.uint8)
    ref = np.abs(
        cv2.filter2D(
            cv2.GaussianBlur(img.astype(np.float64), (7, 7), 1.0, borderType=cv2.BORDER_REPLICATE),
            -1,
            THESIS_LAPLACIAN.astype(np.float64),
            borderType=cv2.BORDER_REPLICATE,
        )
    )
    fast = LoG(1.0)(img).astype(np.float64) / LoG.scale
    flt = LoG(1.0)(img.astype(np.float32) / 255.0 * 255.0).astype(np.float64) / LoG.scale
    inner = (slice(4, -4), slice(4, -4))
    assert np.abs(fast - ref)[inner].max() < 0.2  # int16 path: within 1/5 gray level
    assert np.abs(flt - ref)[inner].max() < 1e-3


def test_windowed_measures_reject_bad_windows():
    with pytest.raises(ValueError, match="window"):
        make_measure("glv", window="none")
    with pytest.raises(ValueError, match="odd"):
        make_measure("sml", window_px=8)
    with pytest.raises(ValueError, match="unknown focus measure"):
        make_measure("nope")


def _region_stack(n=5, h=40, w=100, seed=3):
    """Frame k is sharp in column band k and blurred elsewhere (blur grows with |band − k|)."""
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur((rng.random((h, w)) * 255).astype(np.uint8), (0, 0), 0.7)
    bands = (np.arange(w)[None, :] * n // w).repeat(h, 0)
    frames = []
    for k in range(n):
        out = np.empty_like(base)
        for b in range(n):
            s = 0.0 if b == k else 1.2 * abs(b - k)
            img = base if s == 0 else cv2.GaussianBlur(base, (0, 0), s)
            out[bands == b] = img[bands == b]
        frames.append(out)
    return frames, bands


@pytest.mark.parametrize("name", list(MEASURES))
def test_each_measure_recovers_the_sharp_band_through_the_accumulator(name):
    frames, bands = _region_stack()
    dist = [100.0, 110.0, 120.0, 130.0, 140.0]
    m = make_measure(name, window="box", window_px=5)
    acc = FocusAccumulator(
        key=name
    )  # any measure's responses (float32, gray levels) fold into the running best
    for f, d in zip(frames, dist):
        acc.add((m(to_gray(f)).astype(np.float32) / np.float32(m.scale)), f, d)
    winner = PRESETS["thesis"].replace(
        peak=PeakConfig("none"), select=SelectConfig(), fill=FillConfig("none")
    )
    r = refine(acc.state(), winner)
    inner = np.zeros(bands.shape, bool)
    for b in range(5):
        cols = np.flatnonzero(bands[0] == b)
        inner[4:-4, cols[0] + 5 : cols[-1] - 4] = True
    assert (r.index[inner] == bands[inner]).mean() > 0.97
    assert np.median(np.abs(r.depth_mm[inner] - np.asarray(dist, np.float32)[bands[inner]])) == 0.0


def _whole_frame_log(gray, m: LoG) -> np.ndarray:
    """The LoG as one full-frame OpenCV call chain (what the striped measure must equal)."""
    ddepth = cv2.CV_16S if gray.dtype == np.uint8 else cv2.CV_32F
    lap = cv2.Laplacian(gray, ddepth, ksize=1, scale=m.scale, borderType=cv2.BORDER_REPLICATE)
    if m.sigma > 0:
        k = gaussian_ksize(m.sigma)
        lap = cv2.GaussianBlur(lap, (k, k), m.sigma, borderType=cv2.BORDER_REPLICATE)
    return window_mean(np.abs(lap), window=m.window, window_px=m.window_px)


def _whole_frame_energy(gray, m: LaplacianEnergy) -> np.ndarray:
    src = gray
    if m.sigma > 0:
        g = presmoothing_kernel(m.sigma)
        src = cv2.sepFilter2D(gray, cv2.CV_32F, g, g, borderType=cv2.BORDER_REPLICATE)
    lap = cv2.Laplacian(src, cv2.CV_32F, ksize=1, borderType=cv2.BORDER_REPLICATE)
    k = m.window_ksize
    return cv2.GaussianBlur(lap * lap, (k, k), m.window_sigma_px, borderType=cv2.BORDER_REFLECT)


@pytest.mark.parametrize("sigma", [0.3, 0.53, 0.64, 0.68, 0.8, 1.1, 2.5])
def test_the_pre_smoothing_keeps_the_fewest_taps_that_hold_all_but_the_tail(sigma):
    k = presmoothing_kernel(sigma).ravel().astype(np.float64)
    assert k.size % 2 == 1 and k.size >= 3 and k.sum() == pytest.approx(1.0, abs=1e-6)
    assert np.allclose(k, k[::-1]) and np.all(np.diff(k[: k.size // 2 + 1]) > 0)
    x = np.arange(-40, 41)
    g = np.exp(-0.5 * (x / sigma) ** 2)
    g /= g.sum()
    beyond = lambda r: g[np.abs(x) > r].sum()  # noqa: E731
    r = k.size // 2
    assert beyond(r) < PRESMOOTHING_TAIL and (r == 1 or beyond(r - 1) >= PRESMOOTHING_TAIL)
    # The kept taps are the sampled Gaussian's, renormalised.
    assert np.allclose(k, g[np.abs(x) <= r] / g[np.abs(x) <= r].sum(), atol=1e-7)
    # The usual ±3 sigma kernel never has fewer taps.
    assert k.size <= gaussian_ksize(sigma)


@pytest.mark.parametrize(
    "measure",
    [
        LoG(1.5),
        LoG(0.0),
        LoG(1.0, window="box", window_px=9),
        LoG(1.0, window="gauss", window_px=7),
        LaplacianEnergy(1.75),
        LaplacianEnergy(3.0, sigma=1.0),
    ],
    ids=repr,
)
@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_measures_in_row_stripes_equal_the_whole_frame_bit_for_bit(rng, measure, dtype):
    """Frames taller than several stripes: the halo makes every stripe's rows the full frame's."""
    gray = cv2.GaussianBlur((rng.random((300, 70)) * 255).astype(np.uint8), (0, 0), 0.8)
    gray = gray if dtype == np.uint8 else gray.astype(np.float32)
    whole = (_whole_frame_log if isinstance(measure, LoG) else _whole_frame_energy)(gray, measure)
    striped = measure(gray)
    assert striped.dtype == whole.dtype and np.array_equal(striped, whole)
    assert np.array_equal(measure(gray[:20]), measure(gray[:20].copy()))  # shorter than a stripe
