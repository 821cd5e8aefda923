"""Step 6 of Algorithm 1: a depth map and the camera intrinsics become a metric point cloud.

The cloud is in the OpenCV camera frame (x right, y down, z forward, mm); z is the depth, not
the ray length.
"""

from __future__ import annotations

import functools

import numpy as np

from ..checks import check_depth, check_image, check_int, check_intrinsics, rows_to_rgb, to_uint8

__all__ = ["points_from_depth", "valid_depth"]


def valid_depth(d: np.ndarray) -> np.ndarray:
    """Known depth: finite and positive (NaN, ±inf and ≤ 0 are unknown)."""
    valid = d > 0  # False for NaN
    valid &= d < np.inf
    return valid


def points_from_depth(
    depth_mm: np.ndarray,
    K: np.ndarray,
    *,
    colors: np.ndarray | None = None,
    stride: int = 1,
    max_points: int | None = None,
    seed: int | None = 0,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Back-project a depth map into a point cloud in the camera frame.

    For a pixel (u, v) (column, row) with depth z the point is
    ``x = (u − cx)·z/fx``, ``y = (v − cy)·z/fy`` (with a skew ``s = K[0, 1]``,
    ``x = (u − cx − s·y/z)·z/fx``), ``z = depth`` — OpenCV's frame: x right, y down, z forward.
    z is the depth itself, not the length of the ray.

    Parameters
    ----------
    depth_mm : ndarray, H×W
        Depth in mm (float32 preferred; any real dtype accepted). NaN, ±inf and values ≤ 0 are
        unknown and give no point.
    K : ndarray, 3×3
        Intrinsic matrix in pixels, ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``
        (see :meth:`modar.stack.Camera.intrinsics`).
    colors : ndarray, optional
        H×W (gray) or H×W×3 (RGB) image aligned with the depth map: uint8, uint16 or float in
        [0, 1]. An alpha channel, if any, is dropped. With ``stride`` > 1 it may also be the
        colours of the stride's grid alone (⌈H/stride⌉×⌈W/stride⌉: pixels (0, 0), (0, stride) …),
        for a caller that colours only the pixels it keeps.
    stride : int
        Use every ``stride``-th row and column of the pixel grid (starting at pixel (0, 0)).
    max_points : int, optional
        If more points remain, keep exactly ``max_points`` of them, in raster order.
    seed : int or None
        How ``max_points`` decimates: an integer picks a seeded random subset (the same seed
        gives the same subset; random avoids the moiré of a regular pattern); ``None`` picks
        evenly spaced points.

    Returns
    -------
    points : ndarray, N×3 float32
        (x, y, z) in mm, in raster order (row by row) of the pixels they come from.
    colors : ndarray, N×3 uint8 or None
        RGB colour of each point, aligned with ``points``; ``None`` when ``colors`` is not given.

    Examples
    --------
    >>> K = np.array([[500.0, 0, 2], [0, 500.0, 1], [0, 0, 1]])
    >>> pts, _ = points_from_depth(np.full((3, 5), 1000.0, np.float32), K)
    >>> pts[7].tolist()  # pixel (u=2, v=1), the principal point
    [0.0, 0.0, 1000.0]
    """
    d = check_depth(depth_mm)
    k = check_intrinsics(K)
    stride = check_int(stride, "stride", minimum=1)
    if max_points is not None:
        max_points = check_int(max_points, "max_points", minimum=0)
    if seed is not None:
        seed = check_int(seed, "seed", minimum=0)
    grid = (-(-d.shape[0] // stride), -(-d.shape[1] // stride))
    on_grid = colors is not None and stride > 1 and np.shape(colors)[:2] == grid
    col_img = (
        None if colors is None else check_image(colors, "colors", hw=grid if on_grid else d.shape)
    )

    if stride > 1:
        d = d[::stride, ::stride]
        if col_img is not None and not on_grid:
            col_img = col_img[::stride, ::stride]
    h, w = d.shape
    valid = valid_depth(d)
    idx = np.flatnonzero(valid)
    if max_points is not None and idx.size > max_points:
        if seed is None:
            idx = idx[(np.arange(max_points, dtype=np.int64) * idx.size) // max_points]
        else:
            # Every pixel has a fixed random rank (a seeded permutation, cached per size): keep
            # the valid pixels of the lowest ranks. Exact, in raster order, and the same pixels
            # stay chosen while the valid set changes a little (a threshold moving).
            ranks = _pixel_ranks(h * w, seed)
            if idx.size == h * w:
                idx = np.flatnonzero(ranks < max_points)
            else:
                r = ranks[idx]
                idx = (
                    idx[r <= np.partition(r, max_points - 1)[max_points - 1]]
                    if max_points
                    else idx[:0]
                )

    fx, s, cx = k[0]
    fy, cy = k[1, 1], k[1, 2]
    # Per-column and per-row ray slopes (tiny arrays) in float64, then one float32 product each.
    us = np.arange(0, w * stride, stride, dtype=np.float64)
    vs = np.arange(0, h * stride, stride, dtype=np.float64)
    y_slope = ((vs - cy) / fy).astype(np.float32)
    x_slope = ((us - cx) / fx).astype(np.float32)

    # Whole-image products then one gather each: cheaper than unravelling idx into (v, u).
    x_rays = (
        x_slope[None, :] if s == 0 else x_slope[None, :] - np.float32(s / fx) * y_slope[:, None]
    )
    pts = np.empty((idx.size, 3), dtype=np.float32)
    pts[:, 0] = np.take((d * x_rays).ravel(), idx)
    pts[:, 1] = np.take((d * y_slope[:, None]).ravel(), idx)
    pts[:, 2] = np.take(d.ravel(), idx)

    out_colors = None
    if col_img is not None:
        rows = np.take(col_img.reshape(h * w, col_img.shape[2]), idx, axis=0)
        out_colors = rows_to_rgb(to_uint8(rows, "colors"))
    return pts, out_colors


@functools.lru_cache(maxsize=4)
def _pixel_ranks(n: int, seed: int) -> np.ndarray:
    """A seeded random permutation of 0 … n−1 (read-only, cached: one per image size)."""
    r = np.random.default_rng(seed).permutation(n).astype(np.int32 if n < 2**31 else np.int64)
    r.setflags(write=False)
    return r
