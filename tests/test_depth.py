import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest

from modar.depth import FocusAccumulator, depth_from_focus, depth_from_stack, finalize
from modar.simulate import blur_series_stack
from modar.focus import THESIS_LAPLACIAN, LoG, to_gray

ASSETS = Path(__file__).resolve().parents[1] / "assets"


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
        frames.append((img * top).round().astype(dtype) if dtype != np.float32 else img.astype(np.float32))
    return frames, labels


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_argmax_is_exact_on_known_per_pixel_sharp_frames(dtype):
    frames, labels = _per_pixel_stack(dtype=dtype)
    distances = [100.0 + 50 * i for i in range(len(frames))]
    r = depth_from_focus(frames, distances, sigma=0.0, min_response=0.0)
    # Away from the region boundaries (the 3×3 kernel straddles them) the answer is exact.
    inner = np.ones_like(labels, bool)
    edges = np.diff(labels, axis=1) != 0
    inner[:, 1:] &= ~edges
    inner[:, :-1] &= ~edges
    assert np.array_equal(r.index[inner], labels[inner])
    assert np.array_equal(r.depth_mm[inner], np.asarray(distances, np.float32)[labels[inner]])


def test_composite_takes_the_winning_frames_pixels():
    frames, labels = _per_pixel_stack(n=4)
    rgb = [np.dstack([f, f // 2, 255 - f]) for f in frames]
    r = depth_from_focus(rgb, [1.0, 2.0, 3.0, 4.0], sigma=0.0)
    expected = np.take_along_axis(np.stack(rgb), r.index[None, :, :, None].astype(np.intp), 0)[0]
    assert np.array_equal(r.composite, expected)
    assert r.composite.shape == rgb[0].shape


def test_sharp_frame_of_the_blur_series_is_found_20_of_20():
    image = cv2.imread(str(ASSETS / "images" / "pcb_pins_512.png"), cv2.IMREAD_GRAYSCALE)
    assert image is not None
    rng = np.random.default_rng(2023)
    hits = 0
    for _ in range(20):
        n = 10
        sharp = int(rng.integers(n))
        stack = blur_series_stack(image, n_frames=n, sharp_index=sharp)
        r = depth_from_stack(stack, sigma=1.0, min_response=0.0)
        votes = np.bincount(r.index.ravel(), minlength=n)
        hits += int(np.argmax(votes) == sharp)
    assert hits == 20


def test_thesis_kernel_and_fast_path_agree_with_float_reference(rng):
    img = (rng.random((50, 60)) * 255).astype(np.uint8)
    ref = np.abs(cv2.filter2D(cv2.GaussianBlur(img.astype(np.float64), (7, 7), 1.0, borderType=cv2.BORDER_REPLICATE),
                              -1, THESIS_LAPLACIAN.astype(np.float64), borderType=cv2.BORDER_REPLICATE))
    fast = LoG(1.0)(img).astype(np.float64) / LoG.scale
    flt = LoG(1.0)(img.astype(np.float32) / 255.0 * 255.0).astype(np.float64) / LoG.scale
    inner = (slice(4, -4), slice(4, -4))
    assert np.abs(fast - ref)[inner].max() < 0.2  # int16 path: within 1/5 gray level
    assert np.abs(flt - ref)[inner].max() < 1e-3


def test_neighbour_responses_match_the_full_stack(rng):
    base = (rng.random((30, 40)) * 255).astype(np.uint8)
    frames = [cv2.GaussianBlur(base, (0, 0), s) for s in (2.0, 1.2, 0.6, 0.3, 0.9, 1.8)]
    m = LoG(1.0)
    full = np.stack([m(to_gray(f)).astype(np.float32) / m.scale for f in frames])
    acc = FocusAccumulator(LoG(1.0))
    for i, f in enumerate(frames):
        acc.add(f, 10.0 + i)
    r = finalize(acc.state(), min_response=0.0)
    idx = r.index.astype(int)
    assert np.array_equal(idx, np.argmax(full, axis=0))
    n = len(frames)
    prev = np.where(idx > 0, np.take_along_axis(full, np.clip(idx - 1, 0, n - 1)[None], 0)[0], 0)
    nxt = np.where(idx < n - 1, np.take_along_axis(full, np.clip(idx + 1, 0, n - 1)[None], 0)[0], 0)
    assert np.array_equal(r.prev_response, prev.astype(np.float32))
    assert np.array_equal(r.next_response, nxt.astype(np.float32))


def test_far_to_near_sweep_gives_the_same_depth(rng):
    base = (rng.random((30, 40)) * 255).astype(np.uint8)
    frames = [cv2.GaussianBlur(base, (0, 0), s) for s in (2.0, 1.0, 0.4, 1.5)]
    d = [100.0, 200.0, 300.0, 400.0]
    a = depth_from_focus(frames, d, sigma=1.0, min_response=0.0)
    b = depth_from_focus(frames[::-1], d[::-1], sigma=1.0, min_response=0.0)
    assert np.array_equal(a.depth_mm, b.depth_mm)
    assert np.array_equal(a.prev_response, b.prev_response) and np.array_equal(a.next_response, b.next_response)


def test_frames_out_of_order_are_rejected(textures):
    acc = FocusAccumulator()
    acc.add(textures[0], 100.0)
    acc.add(textures[1], 200.0)
    with pytest.raises(ValueError, match="monotonic focus-distance order"):
        acc.add(textures[2], 150.0)
    with pytest.raises(ValueError, match="shape"):
        acc.add(textures[2][:10], 300.0)


def test_thresholds_reject_flat_regions_and_rise_monotonically(rng):
    base = (rng.random((40, 80)) * 255).astype(np.uint8)
    base[:, :40] = 128  # textureless half: no focus to find
    frames = [cv2.GaussianBlur(base, (0, 0), s) for s in (1.5, 0.3, 1.5)]
    r = depth_from_focus(frames, [1.0, 2.0, 3.0], sigma=1.0, min_response=1.0)
    assert np.isnan(r.depth_mm[:, :30]).all()
    assert np.isfinite(r.depth_mm[:, 50:]).mean() > 0.9
    acc = FocusAccumulator(LoG(1.0))
    acc.extend(frames, [1.0, 2.0, 3.0])
    state = acc.state()
    fills = [finalize(state, min_response=t).fill_rate for t in (0.5, 5, 20, 60)]
    assert all(a >= b for a, b in zip(fills, fills[1:])) and fills[0] > fills[-1]
    fr = [finalize(state, min_fraction=f).fill_rate for f in (0.0, 0.3, 0.9)]
    assert fr[0] > fr[1] > fr[2]
    with pytest.raises(ValueError, match="min_fraction"):
        finalize(state, min_fraction=1.5)


def test_generator_input_and_frame_count_mismatch(textures):
    gen = (t for t in textures)
    r = depth_from_focus(gen, [1.0, 2.0, 3.0], sigma=1.0)
    assert r.depth_mm.shape == textures[0].shape
    with pytest.raises(ValueError, match="got 2 frames for 3"):
        depth_from_focus(iter(textures[:2]), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="at least 2 frames"):
        depth_from_focus(textures[:1], [1.0])


def test_memory_does_not_grow_with_frame_count():
    h, w = 120, 160
    rng = np.random.default_rng(0)
    base = (rng.random((h, w, 3)) * 255).astype(np.uint8)

    def frames(n):
        # A generator: only the frame being processed exists at any time.
        for i in range(n):
            yield np.roll(base, i, axis=1)

    def peak(n):
        tracemalloc.start()
        depth_from_focus(frames(n), [100.0 + i for i in range(n)], sigma=1.0)
        _, top = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return top

    p10, p100 = peak(10), peak(100)
    assert p100 < 1.5 * p10, (p10, p100)
    assert p100 < 80 * h * w, "tens of bytes per pixel, not per pixel per frame"


def test_precomputed_responses_give_the_same_result(rng):
    base = (rng.random((30, 40, 3)) * 255).astype(np.uint8)
    frames = [cv2.GaussianBlur(base, (0, 0), s) for s in (2.0, 1.0, 0.4, 1.5)]
    d = [100.0, 200.0, 300.0, 400.0]
    direct = depth_from_focus(frames, d, sigma=1.0, min_response=0.0)
    m = LoG(1.0)
    acc = FocusAccumulator(m)
    for f, dist in zip(frames, d):
        acc.add_response(m(to_gray(f)).copy(), f, dist)
    cached = finalize(acc.state(), min_response=0.0)
    for name in ("depth_mm", "index", "best_response", "prev_response", "next_response", "composite"):
        assert np.array_equal(getattr(direct, name), getattr(cached, name), equal_nan=name == "depth_mm"), name


def test_flat_pixels_take_their_colour_from_the_index_frame_not_black():
    flat = np.full((20, 30, 3), 200, np.uint8)
    frames = [flat, flat + 10, flat + 20]  # no texture: every response is zero
    r = depth_from_focus(frames, [1.0, 2.0, 3.0], sigma=1.0, min_response=0.0)
    assert (r.index == 0).all() and np.array_equal(r.composite, frames[0])


def test_fine_index_finds_the_sharp_frame_pixel_by_pixel_in_either_sweep_direction(rng):
    """Left half sharp in frame 1, right half in frame 3: the fine winner follows the pixels
    (the 15 px window bleeds a few pixels across the boundary, the fine one hardly at all)."""
    from modar.measures import Tenengrad

    h, w = 40, 64
    tex = (rng.random((h, w)) * 255).astype(np.uint8)
    tex[:, 32:] = (128 + (tex[:, 32:].astype(np.int16) - 128) // 4).astype(np.uint8)  # weaker on the right
    sharp = {1: np.s_[:, :32], 3: np.s_[:, 32:]}
    frames = []
    for i in range(5):
        f = cv2.GaussianBlur(tex, (0, 0), 3.0)
        for j, sl in sharp.items():
            if i == j:
                f[sl] = tex[sl]
        frames.append(f)
    for order in (1, -1):
        acc = FocusAccumulator(Tenengrad(window="gauss", window_px=15, fine_sigma=1.0), fine=True)
        for f, d in list(zip(frames, [100.0, 110.0, 120.0, 130.0, 140.0]))[::order]:
            acc.add(f, d)
        st = acc.state()
        assert st.fine_index is not None and st.fine_index.shape == (h // 2, w // 2)  # the half-size grid
        assert (st.fine_index[:, 1:15] == 1).mean() > 0.95
        assert (st.fine_index[:, 18:31] == 3).mean() > 0.95
        # The strong left texture wins the wide window up to 6 px into the right half (x 32–37);
        # the fine window gets x 36–37 (half-size column 18) right already.
        assert (st.index[:, 32:38] == 1).mean() > 0.9
        assert (st.fine_index[:, 18] == 3).mean() > 0.9


def test_fine_neighbours_match_the_full_stack_in_either_sweep_direction(rng):
    from modar.measures import Tenengrad

    base = (rng.random((24, 36)) * 255).astype(np.uint8)
    frames = [cv2.GaussianBlur(base, (0, 0), s) for s in (2.0, 1.4, 0.9, 0.4, 0.7, 1.5, 2.2)]
    m = Tenengrad(window="gauss", window_px=15, fine_sigma=1.0)
    full = []
    for f in frames:
        m(f)
        full.append(m.last_fine.copy())
    full = np.stack(full)
    n = len(frames)
    for order in (1, -1):
        acc = FocusAccumulator(Tenengrad(window="gauss", window_px=15, fine_sigma=1.0), fine=True)
        for i in list(range(n))[::order]:
            acc.add(frames[i], 100.0 + 10 * i)
        st = acc.state()
        fi = st.fine_index.astype(int)
        assert np.array_equal(np.take_along_axis(full, fi[None], 0)[0], full.max(0))
        for sign, got in ((-1, st.fine_prev), (1, st.fine_next)):
            k = fi + sign
            exp = np.where((k >= 0) & (k < n), np.take_along_axis(full, np.clip(k, 0, n - 1)[None], 0)[0], 0)
            assert np.array_equal(got, exp), (order, sign)


def test_fine_without_fine_responses_has_no_fine_index_and_a_gap_is_an_error(rng):
    from modar.measures import Tenengrad

    frames = [(rng.random((20, 20)) * 255).astype(np.uint8) for _ in range(3)]
    acc = FocusAccumulator(Tenengrad(window="gauss", window_px=15), fine=True)  # fine_sigma 0: none
    for f, d in zip(frames, (100.0, 110.0, 120.0)):
        acc.add(f, d)
    assert acc.state().fine_index is None
    m = Tenengrad(window="gauss", window_px=15, fine_sigma=1.0)
    acc = FocusAccumulator(m, fine=True)
    r0 = m(frames[0]).copy()
    acc.add_response(r0, frames[0], 100.0, m.last_fine.copy())
    with pytest.raises(ValueError, match="frame 1: no fine response"):
        acc.add_response(r0, frames[1], 110.0, None)
