"""The running best (modar.sweep) and the thesis' Algorithm 1 through it (modar.pipeline, preset
``thesis``): exact winners, the composite, the checks on the frames, streaming memory."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest

from modar.method import PRESETS, make_measure
from modar.pipeline import (
    accumulator,
    depth_from_focus,
    depth_from_stack,
    measure_frame,
    refine,
    sweep,
)
from modar.simulate import blur_series_stack
from modar.sweep import FocusAccumulator, neighbour_window

ASSETS = Path(__file__).resolve().parents[1] / "assets"


def thesis(sigma_px: float = 1.5, min_response: float = 1.0):
    """Algorithm 1: |LoG| per pixel, the winning plane, a floor in gray levels."""
    return PRESETS["thesis"].replace(measure__sigma_px=sigma_px, select__min_response=min_response)


def _checker(h, w):
    # The highest-frequency pattern: every pixel has the maximal Laplacian, so the sharpest
    # frame wins at every pixel, with no ties.
    y, x = np.mgrid[0:h, 0:w]
    return ((x + y) % 2).astype(np.float32)


def _per_pixel_stack(n=6, h=40, w=120, dtype=np.uint8):
    labels = (np.arange(w)[None, :] * n // w).repeat(h, 0)
    pattern = _checker(h, w)
    frames = []
    for i in range(n):
        contrast = 1.0 / (1.0 + 2.0 * np.abs(labels - i))  # sharp region k in frame k
        img = 0.5 + 0.45 * (2 * pattern - 1) * contrast
        top = np.iinfo(dtype).max if dtype != np.float32 else 1.0
        frames.append(
            (img * top).round().astype(dtype) if dtype != np.float32 else img.astype(np.float32)
        )
    return frames, labels


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_argmax_is_exact_on_known_per_pixel_sharp_frames(dtype):
    frames, labels = _per_pixel_stack(dtype=dtype)
    distances = [100.0 + 50 * i for i in range(len(frames))]
    r = depth_from_focus(frames, distances, thesis(sigma_px=0.0, min_response=0.0))
    # Away from the region boundaries (the 3×3 kernel straddles them) the answer is exact.
    inner = np.ones_like(labels, bool)
    edges = np.diff(labels, axis=1) != 0
    inner[:, 1:] &= ~edges
    inner[:, :-1] &= ~edges
    assert np.array_equal(r.index[inner], labels[inner])
    np.testing.assert_allclose(
        r.depth_mm[inner], np.asarray(distances, np.float32)[labels[inner]], rtol=1e-6
    )


def test_composite_takes_the_winning_frames_pixels():
    frames, labels = _per_pixel_stack(n=4)
    rgb = [np.dstack([f, f // 2, 255 - f]) for f in frames]
    state = sweep(rgb, [1.0, 2.0, 3.0, 4.0], thesis(sigma_px=0.0))
    expected = np.take_along_axis(np.stack(rgb), state.index[None, :, :, None].astype(np.intp), 0)[
        0
    ]
    assert np.array_equal(state.composite, expected)
    assert state.composite.shape == rgb[0].shape


def test_sharp_frame_of_the_blur_series_is_found_20_of_20():
    image = cv2.imread(str(ASSETS / "images" / "pcb_pins_512.png"), cv2.IMREAD_GRAYSCALE)
    assert image is not None
    rng = np.random.default_rng(2023)
    hits = 0
    for _ in range(20):
        n = 10
        sharp = int(rng.integers(n))
        stack = blur_series_stack(image, n_frames=n, sharp_index=sharp)
        r, _ = depth_from_stack(stack, thesis(sigma_px=1.0, min_response=0.0))
        votes = np.bincount(r.index.astype(int).ravel(), minlength=n)
        hits += int(np.argmax(votes) == sharp)
    assert hits == 20


def test_frames_out_of_order_are_rejected(textures):
    acc = FocusAccumulator(keep_composite=False)
    m = make_measure(thesis().measure)
    for img, d in ((textures[0], 100.0), (textures[1], 200.0)):
        acc.add(measure_frame(img, m, thesis().measure), None, d)
    r = measure_frame(textures[2], m, thesis().measure)
    with pytest.raises(ValueError, match="monotonic focus-distance order"):
        acc.add(r, None, 150.0)
    with pytest.raises(ValueError, match="same focus distance"):
        acc.add(r, None, 200.0)
    with pytest.raises(ValueError, match="shape"):
        acc.add(r[:10], None, 300.0)
    with pytest.raises(ValueError, match="float32"):
        acc.add(r.astype(np.float64), None, 300.0)


def test_thresholds_reject_flat_regions_and_rise_monotonically(rng):
    base = (rng.random((40, 80)) * 255).astype(np.uint8)
    base[:, :40] = 128  # textureless half: no focus to find
    frames = [cv2.GaussianBlur(base, (0, 0), s) for s in (1.5, 0.3, 1.5)]
    r = depth_from_focus(frames, [1.0, 2.0, 3.0], thesis(sigma_px=1.0, min_response=1.0))
    assert np.isnan(r.depth_mm[:, :30]).all()
    assert np.isfinite(r.depth_mm[:, 50:]).mean() > 0.9
    state = sweep(frames, [1.0, 2.0, 3.0], thesis(sigma_px=1.0))
    fills = [refine(state, thesis(1.0, t)).fill_rate for t in (0.5, 5, 20, 60)]
    assert all(a >= b for a, b in zip(fills, fills[1:])) and fills[0] > fills[-1]
    fr = [
        refine(state, thesis(1.0, 0.0).replace(select__min_fraction=f)).fill_rate
        for f in (0.0, 0.3, 0.9)
    ]
    assert fr[0] > fr[1] > fr[2]
    with pytest.raises(ValueError, match="min_fraction"):
        thesis().replace(select__min_fraction=1.5)


def test_generator_input_and_too_few_frames(textures):
    gen = (t for t in textures)
    r = depth_from_focus(gen, [1.0, 2.0, 3.0], thesis(sigma_px=1.0))
    assert r.depth_mm.shape == textures[0].shape
    with pytest.raises(ValueError, match="got 2 frames for 3"):
        depth_from_focus(iter(textures[:2]), [1.0, 2.0, 3.0], "thesis")
    with pytest.raises(ValueError, match="at least 2 frames"):
        depth_from_focus(textures[:1], [1.0], "thesis")


@pytest.mark.parametrize("preset", ["thesis", "default"])
def test_memory_does_not_grow_with_frame_count(preset):
    h, w = 120, 160
    rng = np.random.default_rng(0)
    base = (rng.random((h, w, 3)) * 255).astype(np.uint8)

    def frames(n):
        # A generator: only the frame being processed exists at any time.
        for i in range(n):
            yield np.roll(base, i, axis=1)

    def peak(n):
        tracemalloc.start()
        depth_from_focus(frames(n), [100.0 + i for i in range(n)], preset)
        _, top = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return top

    p10, p100 = peak(12), peak(100)
    assert p100 < 1.5 * p10, (p10, p100)
    # Tens of bytes per pixel (the default keeps 2×5 neighbour planes), not bytes per pixel per frame.
    assert p100 < (80 if preset == "thesis" else 200) * h * w


@pytest.mark.parametrize("preset", ["thesis", "default"])
def test_responses_folded_in_by_hand_give_the_same_result(rng, preset):
    """What a caller that caches responses does (the viewer): accumulator + measure_frame."""
    base = (rng.random((30, 40, 3)) * 255).astype(np.uint8)
    frames = [cv2.GaussianBlur(base, (0, 0), s) for s in (2.0, 1.0, 0.4, 1.5, 2.5)]
    d = [100.0, 200.0, 300.0, 400.0, 500.0]
    m = PRESETS[preset]
    direct = sweep(frames, d, m)
    acc = accumulator(m, key="by hand")
    measure = make_measure(m.measure)
    for f, dist in zip(frames, d):
        acc.add(measure_frame(f, measure, m.measure).copy(), f, dist)
    cached = acc.state()
    for name in ("best", "index", "composite"):
        assert np.array_equal(getattr(direct, name), getattr(cached, name)), name
    # The sweep knows its length and keeps every plane; the cached fold keeps the winner's window:
    # the peak fit reads the same codes from either.
    assert np.array_equal(direct.extras["sum"], cached.extras["sum"])
    k = m.peak.neighbours
    if k:
        assert set(direct.extras) == {"planes", "sum"} and set(cached.extras) == {"window", "sum"}
        rows = slice(0, direct.shape[0])
        assert np.array_equal(neighbour_window(direct, k, rows), neighbour_window(cached, k, rows))
    np.testing.assert_array_equal(refine(direct, m).depth_mm, refine(cached, m).depth_mm)


def test_flat_pixels_take_their_colour_from_the_index_frame_not_black():
    flat = np.full((20, 30, 3), 200, np.uint8)
    frames = [flat, flat + 10, flat + 20]  # no texture: every response is zero
    state = sweep(frames, [1.0, 2.0, 3.0], thesis(sigma_px=1.0))
    assert (state.index == 0).all() and np.array_equal(state.composite, frames[0])
    assert np.isnan(refine(state, thesis(1.0, 1.0)).depth_mm).all()  # and none of them is measured


def test_more_than_255_frames_keep_their_index():
    rng = np.random.default_rng(3)
    base = (rng.random((8, 10)) * 255).astype(np.float32)
    n, sharp = 300, 280
    acc = FocusAccumulator(keep_composite=False)
    for i in range(n):
        acc.add(base * np.float32(1.0 / (1.0 + abs(i - sharp))), None, 100.0 + i)
    state = acc.state()
    assert state.index.dtype == np.uint16 and (state.index == sharp).all()
