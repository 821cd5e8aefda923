"""Tests for modar.cloud: back-projection, colour maps, overhead view and exports."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from modar import cloud
from modar.cloud import (
    COLORMAPS,
    colorbar_image,
    colorize_depth,
    depth_with_colorbar,
    overhead_image,
    points_from_depth,
    read_depth_png,
    read_ply,
    write_depth_color_png,
    write_depth_png,
    write_ply,
    write_png,
)
from modar.stack import Camera, read_image

# Small focal lengths so that "fx pixels to the right of the principal point" is inside a 7×7 image.
K_SMALL = np.array([[4.0, 0.0, 2.0], [0.0, 5.0, 1.0], [0.0, 0.0, 1.0]])


def _low_high(colormap: str) -> tuple[np.ndarray, np.ndarray]:
    """The colormap's two ends in RGB, straight from OpenCV (independent of cloud's table)."""
    if colormap == "gray":
        return np.zeros(3, np.uint8), np.full(3, 255, np.uint8)
    code = getattr(cv2, f"COLORMAP_{colormap.upper()}")
    bgr = cv2.applyColorMap(np.array([[0], [255]], np.uint8), code).reshape(2, 3)
    return bgr[0, ::-1].copy(), bgr[1, ::-1].copy()


def _pixel_of(points: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project points back to (u, v), for checking alignment."""
    u = points[:, 0] * K[0, 0] / points[:, 2] + K[0, 2]
    v = points[:, 1] * K[1, 1] / points[:, 2] + K[1, 2]
    return np.rint(u).astype(int), np.rint(v).astype(int)


# --------------------------------------------------------------------------- points_from_depth


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.uint16])
def test_fronto_parallel_plane_is_exact(dtype):
    depth = np.full((7, 7), 1000, dtype=dtype)
    pts, colors = points_from_depth(depth, K_SMALL)
    assert colors is None
    assert pts.dtype == np.float32 and pts.shape == (49, 3)
    assert np.all(pts[:, 2] == 1000.0)
    grid = pts.reshape(7, 7, 3)  # raster order: row v, column u
    assert grid[1, 2].tolist() == [0.0, 0.0, 1000.0]  # principal pixel (u=2, v=1)
    assert grid[1, 6].tolist() == [1000.0, 0.0, 1000.0]  # fx = 4 px to the right
    assert grid[6, 2].tolist() == [0.0, 1000.0, 1000.0]  # fy = 5 px down: y is down
    assert grid[1, 0, 0] == -500.0  # left of centre is negative x
    v, u = np.mgrid[0:7, 0:7]
    np.testing.assert_allclose(grid[..., 0], (u - 2.0) * 1000.0 / 4.0, rtol=1e-6)
    np.testing.assert_allclose(grid[..., 1], (v - 1.0) * 1000.0 / 5.0, rtol=1e-6)


def test_z_is_depth_not_ray_length():
    K = Camera(focal_length_mm=12.0, pixel_pitch_mm=0.006).intrinsics(64, 48)
    depth = np.random.default_rng(1).uniform(300, 3000, (48, 64)).astype(np.float32)
    pts, _ = points_from_depth(depth, K)
    np.testing.assert_array_equal(pts[:, 2], depth.ravel())
    u, v = _pixel_of(pts, K)
    v_ref, u_ref = np.divmod(np.arange(depth.size), 64)
    np.testing.assert_array_equal(u, u_ref)
    np.testing.assert_array_equal(v, v_ref)


def test_skew_is_honoured():
    K = np.array([[100.0, 10.0, 3.0], [0.0, 100.0, 2.0], [0.0, 0.0, 1.0]])
    pts, _ = points_from_depth(np.full((5, 6), 500.0, np.float32), K)
    proj = (K @ (pts.astype(np.float64) / pts[:, 2:3]).T).T  # back to homogeneous pixels
    v, u = np.divmod(np.arange(30), 6)
    np.testing.assert_allclose(proj[:, 0], u, atol=1e-4)
    np.testing.assert_allclose(proj[:, 1], v, atol=1e-4)


def _index_colors(h: int, w: int) -> np.ndarray:
    v, u = np.mgrid[0:h, 0:w]
    return np.stack([u, v, np.full_like(u, 7)], axis=-1).astype(np.uint8)


@pytest.mark.parametrize("kind", ["uint8", "uint16", "float32", "gray"])
def test_unknown_pixels_dropped_and_colours_stay_aligned(kind):
    h, w = 6, 9
    depth = np.full((h, w), 800.0, np.float32)
    bad = [(0, 0), (2, 3), (5, 8), (4, 1), (3, 3)]
    depth[0, 0] = np.nan
    depth[2, 3] = 0.0
    depth[5, 8] = -4.0
    depth[4, 1] = np.inf
    depth[3, 3] = np.nan
    rgb8 = _index_colors(h, w)
    colors = {
        "uint8": rgb8,
        "uint16": rgb8.astype(np.uint16) * 257,
        "float32": rgb8.astype(np.float32) / 255.0,
        "gray": rgb8[:, :, 0],
    }[kind]
    K = np.array([[10.0, 0, 4.0], [0, 10.0, 2.5], [0, 0, 1]])
    pts, cols = points_from_depth(depth, K, colors=colors)
    assert pts.shape == (h * w - len(bad), 3)
    assert cols.dtype == np.uint8 and cols.shape == (pts.shape[0], 3)
    u, v = _pixel_of(pts, K)
    assert not any((vv, uu) in bad for uu, vv in zip(u, v))
    np.testing.assert_array_equal(cols[:, 0], u)
    if kind == "gray":
        np.testing.assert_array_equal(cols[:, 1], u)
        np.testing.assert_array_equal(cols[:, 2], u)
    else:
        np.testing.assert_array_equal(cols[:, 1], v)
        np.testing.assert_array_equal(cols[:, 2], 7)


def test_all_unknown_gives_empty_cloud():
    pts, cols = points_from_depth(
        np.full((3, 4), np.nan, np.float32), K_SMALL, colors=np.zeros((3, 4, 3), np.uint8)
    )
    assert pts.shape == (0, 3) and pts.dtype == np.float32
    assert cols.shape == (0, 3) and cols.dtype == np.uint8


@pytest.mark.parametrize("stride, expected", [(1, 7 * 10), (2, 4 * 5), (3, 3 * 4), (20, 1)])
def test_stride_counts_and_pixel_positions(stride, expected):
    depth = np.full((7, 10), 1000.0, np.float32)
    K = np.array([[1.0, 0, 0.0], [0, 1.0, 0.0], [0, 0, 1]])  # x = u·z, y = v·z
    pts, _ = points_from_depth(depth, K, stride=stride)
    assert len(pts) == expected
    us = sorted(set((pts[:, 0] / 1000.0).astype(int).tolist()))
    vs = sorted(set((pts[:, 1] / 1000.0).astype(int).tolist()))
    assert us == list(range(0, 10, stride))
    assert vs == list(range(0, 7, stride))


def test_colours_of_the_stride_grid_alone_colour_the_same_points():
    """A caller that colours only the pixels a stride keeps (⌈H/s⌉×⌈W/s⌉) gets the cloud it would
    get from the whole image; any other size is refused."""
    rng = np.random.default_rng(4)
    depth = rng.uniform(500, 900, (7, 10)).astype(np.float32)
    depth[rng.random((7, 10)) < 0.3] = np.nan
    image = (rng.random((7, 10, 3)) * 255).astype(np.uint8)
    whole = points_from_depth(depth, K_SMALL, colors=image, stride=3, max_points=5, seed=None)
    grid = points_from_depth(
        depth, K_SMALL, colors=image[::3, ::3], stride=3, max_points=5, seed=None
    )
    for a, b in zip(whole, grid):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="colors is 3×2"):
        points_from_depth(depth, K_SMALL, colors=image[::4, ::4], stride=3)


@pytest.mark.parametrize("seed", [0, 5, None])
def test_max_points_is_exact_and_deterministic(seed):
    rng = np.random.default_rng(3)
    depth = rng.uniform(500, 900, (20, 30)).astype(np.float32)
    depth[rng.random((20, 30)) < 0.2] = np.nan
    full, full_c = points_from_depth(depth, K_SMALL, colors=_index_colors(20, 30))
    a, ac = points_from_depth(
        depth, K_SMALL, colors=_index_colors(20, 30), max_points=100, seed=seed
    )
    b, _ = points_from_depth(
        depth, K_SMALL, colors=_index_colors(20, 30), max_points=100, seed=seed
    )
    assert len(a) == 100 and len(ac) == 100
    np.testing.assert_array_equal(a, b)
    # a subset of the full cloud, in the same (raster) order, colours still aligned
    rows = {tuple(p): i for i, p in enumerate(full.tolist())}
    where = [rows[tuple(p)] for p in a.tolist()]
    assert where == sorted(where) and len(set(where)) == 100
    np.testing.assert_array_equal(ac, full_c[where])
    if seed is None:  # evenly spaced
        steps = np.diff(where)
        assert steps.max() - steps.min() <= 1
    more, _ = points_from_depth(depth, K_SMALL, max_points=10**6)
    assert len(more) == len(full)
    assert len(points_from_depth(depth, K_SMALL, max_points=0)[0]) == 0


def test_max_points_seeds_differ():
    depth = np.full((30, 30), 700.0, np.float32)
    a, _ = points_from_depth(depth, K_SMALL, max_points=50, seed=1)
    b, _ = points_from_depth(depth, K_SMALL, max_points=50, seed=2)
    assert not np.array_equal(a, b)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(depth_mm=np.zeros((3, 4, 5))), r"depth_mm must be H×W, got shape \(3, 4, 5\)"),
        (dict(depth_mm=np.zeros((3, 4), bool)), "depth_mm must hold real numbers"),
        (dict(K=np.eye(3)[:2]), r"K must be 3×3"),
        (dict(K=np.diag([0.0, 1.0, 1.0])), "focal lengths"),
        (dict(K=np.array([[1.0, 0, 0], [0, 1, 0], [0.1, 0, 1]])), "upper triangular"),
        (dict(colors=np.zeros((3, 5, 3), np.uint8)), "colors is 5×3 but depth_mm is 4×3"),
        (dict(colors=np.zeros((3, 4, 2), np.uint8)), "colors must be an H×W or H×W×3 image"),
        (dict(colors=np.zeros((3, 4, 3), np.int32)), "colors must be uint8, uint16 or float"),
        (dict(colors=np.full((3, 4, 3), 200.0)), r"float colours must lie in \[0, 1\]"),
        (dict(stride=0), "stride must be ≥ 1"),
        (dict(stride=1.5), "stride must be an integer"),
        (dict(max_points=-1), "max_points must be ≥ 0"),
    ],
)
def test_points_from_depth_rejects_bad_input(kwargs, message):
    args = dict(depth_mm=np.ones((3, 4), np.float32), K=K_SMALL)
    args.update(kwargs)
    depth, K = args.pop("depth_mm"), args.pop("K")
    with pytest.raises(ValueError, match=message):
        points_from_depth(depth, K, **args)


# --------------------------------------------------------------------------- colour maps


@pytest.mark.parametrize("colormap", COLORMAPS)
def test_colorize_near_is_low_end_and_nan_is_invalid(colormap):
    depth = np.array([[500.0, np.nan, 750.0], [1000.0, 0.0, 2000.0]], np.float32)
    rgb, lo, hi = colorize_depth(
        depth, vmin_mm=500.0, vmax_mm=1000.0, colormap=colormap, invalid_rgb=(255, 0, 255)
    )
    low, high = _low_high(colormap)
    assert rgb.shape == (2, 3, 3) and rgb.dtype == np.uint8
    assert (lo, hi) == (500.0, 1000.0)
    np.testing.assert_array_equal(rgb[0, 0], low)  # nearest
    np.testing.assert_array_equal(rgb[1, 0], high)
    np.testing.assert_array_equal(rgb[1, 2], high)  # beyond vmax: clipped
    assert rgb[0, 1].tolist() == [255, 0, 255]  # NaN
    assert rgb[1, 1].tolist() == [255, 0, 255]  # 0 = unknown


def test_colorize_gray_is_linear():
    depth = np.array([[0.5, 100.0, 200.0, 300.0]], np.float32)
    rgb, _, _ = colorize_depth(depth, vmin_mm=100.0, vmax_mm=300.0, colormap="gray")
    assert rgb[0, 1].tolist() == [0, 0, 0]
    assert rgb[0, 2].tolist() == [128, 128, 128]  # 127.5 rounds to even → 128
    assert rgb[0, 3].tolist() == [255, 255, 255]
    assert rgb[0, 0].tolist() == [0, 0, 0]  # below vmin: clipped to the low end


def test_colorize_auto_range_is_percentiles():
    rng = np.random.default_rng(0)
    depth = rng.uniform(400, 1600, (50, 60)).astype(np.float32)
    depth[:5] = np.nan
    depth[10, 10] = 1e6  # an outlier does not set the range
    rgb, lo, hi = colorize_depth(depth)
    valid = depth[np.isfinite(depth)]
    assert lo == pytest.approx(np.percentile(valid, 1))
    assert hi == pytest.approx(np.percentile(valid, 99))
    assert hi < 2000
    low, _ = _low_high("turbo")
    np.testing.assert_array_equal(rgb[np.unravel_index(np.nanargmin(depth), depth.shape)], low)
    assert np.all(rgb[:5] == 0)
    # one bound given, the other automatic
    _, lo2, hi2 = colorize_depth(depth, vmin_mm=300.0)
    assert lo2 == 300.0 and hi2 == pytest.approx(hi)


def test_colorize_edge_cases():
    rgb, lo, hi = colorize_depth(np.full((2, 2), np.nan, np.float32))
    assert math.isnan(lo) and math.isnan(hi) and np.all(rgb == 0)
    rgb, lo, hi = colorize_depth(np.full((2, 2), 800.0, np.float32))  # flat: all low end
    assert lo == hi == 800.0
    assert np.all(rgb == _low_high("turbo")[0])


def test_colorize_rejects_bad_input():
    with pytest.raises(ValueError, match="colormap 'hsvx' is not known; use one of turbo, viridis"):
        colorize_depth(np.ones((2, 2), np.float32), colormap="hsvx")
    with pytest.raises(ValueError, match="depth_mm must be H×W"):
        colorize_depth(np.ones((2, 2, 3), np.float32))
    with pytest.raises(ValueError, match="vmin_mm = 900 is above vmax_mm = 800"):
        colorize_depth(np.ones((2, 2), np.float32), vmin_mm=900, vmax_mm=800)
    with pytest.raises(ValueError, match="invalid_rgb"):
        colorize_depth(np.ones((2, 2), np.float32), invalid_rgb=(0, 0, 300))


def test_colormaps_list():
    assert COLORMAPS == ("turbo", "viridis", "inferno", "magma", "plasma", "jet", "gray")


@pytest.mark.parametrize("colormap", ["turbo", "viridis", "gray"])
def test_colorbar_low_at_bottom(colormap):
    bar = colorbar_image(500.0, 1500.0, colormap=colormap, height=200, width=64)
    assert bar.shape == (200, 64, 3) and bar.dtype == np.uint8
    low, high = _low_high(colormap)
    low_rows = np.nonzero(np.all(bar == low, axis=2).any(axis=1))[0]
    high_rows = np.nonzero(np.all(bar == high, axis=2).any(axis=1))[0]
    assert low_rows.size and high_rows.size
    assert low_rows.min() > high_rows.max()  # near (low) at the bottom, far at the top
    # labels drawn: light text pixels right of the bar
    assert (bar[:, 30:].max(axis=2) > 150).sum() > 50


def test_colorbar_tiny_and_errors():
    assert colorbar_image(0.0, 1.0, height=4, width=3).shape == (4, 3, 3)
    with pytest.raises(ValueError, match="must not exceed"):
        colorbar_image(2.0, 1.0)
    with pytest.raises(ValueError, match="finite"):
        colorbar_image(float("nan"), 1.0)
    with pytest.raises(ValueError, match="n_ticks"):
        colorbar_image(0.0, 1.0, n_ticks=1)


def test_depth_with_colorbar_shape():
    rgb, lo, hi = colorize_depth(np.linspace(400, 900, 120 * 90, dtype=np.float32).reshape(90, 120))
    out = depth_with_colorbar(rgb, lo, hi, "turbo")
    assert out.shape == (90, 120 + 64, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out[:, :120], rgb)
    with pytest.raises(ValueError, match="depth_rgb must be uint8"):
        depth_with_colorbar(rgb.astype(np.float32), lo, hi)


# --------------------------------------------------------------------------- overhead view


def _cluster(x_mm: float, z_mm: float, n: int = 50) -> np.ndarray:
    rng = np.random.default_rng(0)
    return np.column_stack(
        [x_mm + rng.normal(0, 5, n), rng.normal(0, 50, n), z_mm + rng.normal(0, 5, n)]
    ).astype(np.float32)


@pytest.mark.parametrize("with_colors", [True, False])
def test_overhead_cluster_lands_right_and_up(with_colors):
    pts = _cluster(200.0, 800.0)
    colors = np.tile(np.array([[255, 0, 255]], np.uint8), (len(pts), 1)) if with_colors else None
    img = overhead_image(pts, colors, size_px=(320, 240), grid_mm=None)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    if with_colors:
        mask = np.all(img == (255, 0, 255), axis=2)
    else:  # coloured by height: saturated pixels, unlike the gray background, text and marker
        mask = img.max(axis=2).astype(int) - img.min(axis=2) > 60
    rows, cols = np.nonzero(mask)
    assert rows.size > 0
    assert cols.mean() > 160  # right of centre
    assert rows.mean() < 120  # upper part: far is up


def test_overhead_exact_pixel_and_highest_point_wins():
    pts = np.array(
        [[200.0, 10.0, 400.0], [200.0, -50.0, 400.0], [200.0, 30.0, 400.0], [-390.0, 0.0, 10.0]],
        np.float32,
    )
    colors = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0]], np.uint8)
    img = overhead_image(
        pts,
        colors,
        size_px=(400, 400),
        x_range_mm=(-400, 400),
        z_range_mm=(0, 800),
        point_radius_px=0,
        grid_mm=None,
    )
    # 2 mm per pixel; x = 200 → column 300; z = 400 → row 399 − 200 = 199
    assert img[199, 300].tolist() == [0, 255, 0]  # smallest y (highest) is seen from above
    assert np.all(img == (0, 255, 0), axis=2).sum() == 1
    assert img[399 - 5, 5].tolist() == [255, 255, 0]
    grown = overhead_image(
        pts,
        colors,
        size_px=(400, 400),
        x_range_mm=(-400, 400),
        z_range_mm=(0, 800),
        point_radius_px=1,
        grid_mm=None,
    )
    assert np.all(grown[198:201, 299:302] == (0, 255, 0))  # a 3×3 disc


def test_overhead_equal_scale_and_camera_at_bottom_centre():
    # a wide, near cloud: x sets the scale, z is widened upwards
    pts = np.array([[-1000.0, 0, 100.0], [1000.0, 0, 100.0]], np.float32)
    colors = np.array([[255, 0, 0], [0, 0, 255]], np.uint8)
    img = overhead_image(pts, colors, size_px=(200, 200), point_radius_px=0, grid_mm=None)
    r_red, c_red = np.argwhere(np.all(img == (255, 0, 0), axis=2))[0]
    r_blue, c_blue = np.argwhere(np.all(img == (0, 0, 255), axis=2))[0]
    assert r_red == r_blue and c_red < 100 < c_blue
    assert abs((c_red + c_blue) / 2 - 99.5) <= 1
    # 2200 mm over 200 px = 11 mm/px; z = 100 mm is ~9 px above the bottom edge
    assert 199 - r_red == pytest.approx(100 / 11, abs=1)


def test_overhead_handles_nan_rows_and_rejects_bad_input():
    pts = np.array([[0.0, 0, 500.0], [np.nan, 0, 1.0]], np.float32)
    assert overhead_image(pts).shape == (512, 512, 3)
    with pytest.raises(ValueError, match=r"points_mm must be N×3"):
        overhead_image(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="colors has 3 rows but there are 2 points"):
        overhead_image(pts, np.zeros((3, 3), np.uint8))
    with pytest.raises(ValueError, match="x_range_mm"):
        overhead_image(pts, x_range_mm=(5, 1))
    with pytest.raises(ValueError, match="size_px"):
        overhead_image(pts, size_px=(8, 8))


# --------------------------------------------------------------------------- exports


def _assert_no_temp_files(folder: Path, expected: set[str]) -> None:
    assert {p.name for p in folder.iterdir()} == expected


def test_ply_round_trip_binary(tmp_path):
    rng = np.random.default_rng(7)
    pts = rng.uniform(-2000, 2000, (1000, 3)).astype(np.float32)
    pts[1] = pts[0]  # duplicates are kept
    cols = rng.integers(0, 256, (1000, 3), dtype=np.uint8)
    path = write_ply(tmp_path / "cloud.ply", pts, cols)
    assert path == tmp_path / "cloud.ply"
    raw = path.read_bytes()
    header = raw[: raw.index(b"end_header")].decode("ascii")
    assert "format binary_little_endian 1.0" in header
    assert "element vertex 1000" in header
    back, back_c = read_ply(path)
    assert back.dtype == np.float32 and back.shape == (1000, 3)
    np.testing.assert_array_equal(back, pts)  # float32 on disk: exact
    np.testing.assert_array_equal(back_c, cols)
    _assert_no_temp_files(tmp_path, {"cloud.ply"})


def test_ply_without_colours_and_empty(tmp_path):
    pts = np.array([[1.5, -2.0, 300.25]], np.float64)
    write_ply(tmp_path / "a.ply", pts)
    back, back_c = read_ply(tmp_path / "a.ply")
    assert back_c is None
    np.testing.assert_array_equal(back, pts.astype(np.float32))
    write_ply(tmp_path / "empty.ply", np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8))
    back, back_c = read_ply(tmp_path / "empty.ply")
    assert back.shape == (0, 3) and back_c.shape == (0, 3)
    assert b"format binary_little_endian" in (tmp_path / "empty.ply").read_bytes()


def test_ply_from_points_from_depth(tmp_path):
    depth = np.full((4, 5), 1000.0, np.float32)
    depth[0, 0] = np.nan
    pts, cols = points_from_depth(depth, K_SMALL, colors=_index_colors(4, 5))
    write_ply(tmp_path / "sub" / "c.ply", pts, cols)  # parent folders are created
    back, back_c = read_ply(tmp_path / "sub" / "c.ply")
    assert len(back) == 19
    np.testing.assert_array_equal(back, pts)
    np.testing.assert_array_equal(back_c, cols)


def test_ply_errors(tmp_path):
    with pytest.raises(ValueError, match="NaN/inf"):
        write_ply(tmp_path / "x.ply", np.array([[np.nan, 0, 0]]))
    with pytest.raises(ValueError, match=r"\.ply"):
        write_ply(tmp_path / "x.txt", np.zeros((1, 3)))
    with pytest.raises(ValueError, match="colors has 2 rows but there are 1 points"):
        write_ply(tmp_path / "x.ply", np.zeros((1, 3)), np.zeros((2, 3), np.uint8))
    with pytest.raises(ValueError, match="not found"):
        read_ply(tmp_path / "missing.ply")
    (tmp_path / "junk.ply").write_bytes(b"this is not a ply file")
    with pytest.raises(ValueError, match="junk.ply"):
        read_ply(tmp_path / "junk.ply")
    _assert_no_temp_files(tmp_path, {"junk.ply"})


def test_depth_png_round_trip(tmp_path):
    depth = np.array(
        [[1000.4, 1000.6, 1000.5, np.nan], [0.0, -3.0, 70000.0, 65535.4], [0.3, 12.0, np.inf, 2.5]],
        np.float32,
    )
    path = write_depth_png(tmp_path / "depth.png", depth)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.shape == (3, 4)
    assert raw.tolist() == [[1000, 1001, 1001, 0], [0, 0, 65535, 65535], [1, 12, 0, 3]]
    back = read_depth_png(path)
    assert back.dtype == np.float32
    assert (
        np.isnan(back[0, 3])
        and np.isnan(back[1, 0])
        and np.isnan(back[1, 1])
        and np.isnan(back[2, 2])
    )
    assert back[0, 0] == 1000.0 and back[1, 2] == 65535.0 and back[2, 0] == 1.0
    _assert_no_temp_files(tmp_path, {"depth.png"})


def test_depth_png_exact_for_whole_mm(tmp_path):
    depth = np.random.default_rng(2).integers(1, 65536, (17, 23)).astype(np.float32)
    depth[3, 4] = np.nan
    write_depth_png(tmp_path / "d.png", depth)
    np.testing.assert_array_equal(read_depth_png(tmp_path / "d.png"), depth)


def test_depth_png_errors(tmp_path):
    with pytest.raises(ValueError, match="depth_mm must be H×W"):
        write_depth_png(tmp_path / "d.png", np.zeros((2, 2, 3)))
    with pytest.raises(ValueError, match=r"\.png"):
        write_depth_png(tmp_path / "d.jpg", np.ones((2, 2)))
    write_png(tmp_path / "eight.png", np.zeros((2, 2), np.uint8))
    with pytest.raises(ValueError, match="single-channel 16-bit"):
        read_depth_png(tmp_path / "eight.png")
    with pytest.raises(ValueError, match="not found"):
        read_depth_png(tmp_path / "missing.png")


def test_write_depth_color_png_returns_range(tmp_path):
    depth = np.linspace(500, 1500, 40 * 30, dtype=np.float32).reshape(30, 40)
    depth[0, 0] = np.nan
    lo, hi = write_depth_color_png(
        tmp_path / "c.png", depth, vmin_mm=500, vmax_mm=1500, colormap="viridis"
    )
    assert (lo, hi) == (500.0, 1500.0)
    img = read_image(tmp_path / "c.png")
    expected, _, _ = colorize_depth(depth, vmin_mm=500, vmax_mm=1500, colormap="viridis")
    np.testing.assert_array_equal(img, expected)
    lo, hi = write_depth_color_png(tmp_path / "auto.png", depth, colorbar=True)
    assert lo == pytest.approx(np.nanpercentile(depth, 1)) and hi == pytest.approx(
        np.nanpercentile(depth, 99)
    )
    assert read_image(tmp_path / "auto.png").shape == (30, 40 + 64, 3)
    _assert_no_temp_files(tmp_path, {"c.png", "auto.png"})


def test_a_fully_known_depth_picture_is_an_indexed_png_of_the_same_pixels(tmp_path):
    """Every pixel known: depth_color.png holds colormap indices and the colormap as its palette
    (a third of the bytes), decoded to what colorize_depth paints; with an unknown pixel, RGB."""
    depth = np.linspace(500, 1500, 40 * 30, dtype=np.float32).reshape(30, 40)
    for name, d in (("full.png", depth), ("holes.png", np.where(depth > 1400, np.nan, depth))):
        lo, hi = write_depth_color_png(tmp_path / name, d, colormap="turbo")
        expected, elo, ehi = colorize_depth(d, colormap="turbo")
        assert (lo, hi) == (elo, ehi)
        np.testing.assert_array_equal(read_image(tmp_path / name), expected)
    colour_type = lambda name: (tmp_path / name).read_bytes()[25]  # noqa: E731 (IHDR's byte)
    assert colour_type("full.png") == 3 and colour_type("holes.png") == 2
    _assert_no_temp_files(tmp_path, {"full.png", "holes.png"})


@pytest.mark.parametrize(
    "image",
    [
        np.arange(24, dtype=np.uint8).reshape(2, 4, 3),
        np.arange(8, dtype=np.uint8).reshape(2, 4),
        (np.arange(24, dtype=np.uint16) * 1000).reshape(2, 4, 3),
    ],
)
def test_write_png_round_trip(tmp_path, image):
    write_png(tmp_path / "i.png", image)
    back = read_image(tmp_path / "i.png")
    assert back.dtype == image.dtype
    np.testing.assert_array_equal(back, image)
    _assert_no_temp_files(tmp_path, {"i.png"})


def test_write_png_errors(tmp_path):
    with pytest.raises(ValueError, match="uint8 or uint16"):
        write_png(tmp_path / "i.png", np.zeros((2, 2), np.float32))
    with pytest.raises(ValueError, match="H×W"):
        write_png(tmp_path / "i.png", np.zeros((2, 2, 2), np.uint8))


def test_overwrite_is_atomic_and_clean(tmp_path):
    pts = np.zeros((3, 3), np.float32)
    for i in range(3):
        write_ply(tmp_path / "c.ply", pts + i)
        write_depth_png(tmp_path / "d.png", np.full((2, 2), 100.0 + i))
        write_png(tmp_path / "o.png", overhead_image(pts + [0, 0, 100 + i], size_px=(64, 64)))
    assert read_ply(tmp_path / "c.ply")[0][0, 0] == 2.0
    assert read_depth_png(tmp_path / "d.png")[0, 0] == 102.0
    _assert_no_temp_files(tmp_path, {"c.ply", "d.png", "o.png"})


def test_public_api_is_listed():
    for name in cloud.__all__:
        assert hasattr(cloud, name)


def test_an_empty_depth_map_colours_to_an_empty_picture():
    for shape in ((0, 5), (0, 0)):
        rgb, lo, hi = colorize_depth(np.zeros(shape, np.float32), vmin_mm=1.0, vmax_mm=2.0)
        assert rgb.shape == (*shape, 3) and rgb.dtype == np.uint8 and (lo, hi) == (1.0, 2.0)
