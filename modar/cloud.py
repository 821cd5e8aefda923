"""Depth maps to point clouds, pictures of them, and files for other tools.

Step 6 of Algorithm 1: a depth map (float32 mm, NaN = unknown) and the camera intrinsics ``K``
become a metric point cloud in the OpenCV camera frame (x right, y down, z forward, mm; z is the
depth, not the ray length). Around that sit the pictures a user looks at — a colour-mapped depth
image with its colour bar and a top-down ("overhead") view of the cloud, as in the thesis'
Figures 29–30 — and the exports other tools read:

- ``write_ply`` / ``read_ply``: binary little-endian PLY with per-vertex RGB(A) colour;
- ``write_depth_png`` / ``read_depth_png``: 16-bit PNG, one count per mm, 0 = unknown
  (the RealSense / ROS convention);
- ``write_depth_color_png`` and ``write_png``: 8-bit pictures.

Every file is written atomically (temporary sibling, then :func:`os.replace`).
"""

from __future__ import annotations

import functools
import io
import math
import os
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np

from .stack import atomic_write_bytes, read_image, write_image

__all__ = [
    "COLORMAPS",
    "points_from_depth",
    "colorize_depth",
    "colorbar_image",
    "depth_with_colorbar",
    "overhead_image",
    "write_ply",
    "read_ply",
    "write_depth_png",
    "read_depth_png",
    "write_depth_color_png",
    "write_png",
]

_CV_COLORMAPS: dict[str, int | None] = {
    "turbo": cv2.COLORMAP_TURBO,
    "viridis": cv2.COLORMAP_VIRIDIS,
    "inferno": cv2.COLORMAP_INFERNO,
    "magma": cv2.COLORMAP_MAGMA,
    "plasma": cv2.COLORMAP_PLASMA,
    "jet": cv2.COLORMAP_JET,
    "gray": None,  # linear ramp, no OpenCV table needed
}
COLORMAPS: tuple[str, ...] = tuple(_CV_COLORMAPS)
"""Names accepted by every ``colormap=`` argument in this module."""

_BACKGROUND_RGB = (24, 24, 24)
_GRID_RGB = (58, 58, 58)
_AXIS_RGB = (96, 96, 96)
_TEXT_RGB = (215, 215, 215)
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_DEPTH_PNG_MAX = 65535


# --------------------------------------------------------------------------- boundary checks


def _shape_str(shape: Sequence[int]) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def _check_depth(depth_mm: Any, name: str = "depth_mm") -> np.ndarray:
    """Return ``depth_mm`` as a float32 H×W array or raise a ValueError naming the problem."""
    d = np.asarray(depth_mm)
    if d.ndim != 2:
        raise ValueError(f"{name} must be H×W, got shape {_shape_str(d.shape)}")
    if d.dtype == np.bool_ or not (np.issubdtype(d.dtype, np.floating) or np.issubdtype(d.dtype, np.integer)):
        raise ValueError(f"{name} must hold real numbers (float32 mm, NaN = unknown), got dtype {d.dtype}")
    return d.astype(np.float32, copy=False)


def _valid_depth(d: np.ndarray) -> np.ndarray:
    """Known depth: finite and positive (NaN, ±inf and ≤ 0 are unknown)."""
    valid = d > 0  # False for NaN
    valid &= d < np.inf
    return valid


def _check_K(K: Any) -> np.ndarray:
    k = np.asarray(K)
    if k.shape != (3, 3):
        raise ValueError(f"K must be 3×3 (pixels), got shape {_shape_str(k.shape)}")
    if k.dtype == np.bool_ or not (np.issubdtype(k.dtype, np.floating) or np.issubdtype(k.dtype, np.integer)):
        raise ValueError(f"K must hold real numbers, got dtype {k.dtype}")
    k = k.astype(np.float64)
    if not np.all(np.isfinite(k)):
        raise ValueError("K must be finite")
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ValueError(f"K: focal lengths fx = K[0, 0] and fy = K[1, 1] must be positive, got {k[0, 0]}, {k[1, 1]}")
    if k[1, 0] != 0 or k[2, 0] != 0 or k[2, 1] != 0 or k[2, 2] != 1:
        raise ValueError("K must be upper triangular with K[2] = (0, 0, 1): [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    return k


def _check_int(name: str, value: Any, *, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be ≥ {minimum}, got {value}")
    return int(value)


def _check_range(name: str, value: Any) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (low, high) in mm, got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        raise ValueError(f"{name} must be finite with low < high, got {value!r}")
    return lo, hi


def _check_rgb_tuple(name: str, value: Any) -> tuple[int, int, int]:
    try:
        rgb = tuple(int(v) for v in value)
    except (TypeError, ValueError):
        rgb = ()
    if len(rgb) != 3 or any(not 0 <= v <= 255 for v in rgb):
        raise ValueError(f"{name} must be three integers in 0…255, got {value!r}")
    return rgb  # type: ignore[return-value]


def _to_uint8(values: np.ndarray, name: str) -> np.ndarray:
    """Convert uint8 / uint16 / float-in-[0, 1] colour values to uint8, keeping the shape."""
    if values.dtype == np.uint8:
        return values
    if values.dtype == np.uint16:
        # 0 → 0, 65535 → 255, rounded to nearest
        return ((values.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)
    if np.issubdtype(values.dtype, np.floating):
        v = values.astype(np.float32, copy=False)
        finite = v[np.isfinite(v)]
        if finite.size:
            lo, hi = float(finite.min()), float(finite.max())
            if lo < -1e-3 or hi > 1.0 + 1e-3:
                raise ValueError(
                    f"{name}: float colours must lie in [0, 1], got values in [{lo:g}, {hi:g}] "
                    "(pass uint8 for 0…255 or uint16 for 0…65535)"
                )
        v = np.nan_to_num(v, nan=0.0, posinf=1.0, neginf=0.0)
        return np.rint(np.clip(v, 0.0, 1.0) * 255.0).astype(np.uint8)
    raise ValueError(f"{name} must be uint8, uint16 or float in [0, 1], got dtype {values.dtype}")


def _check_image_colors(colors: Any, hw: tuple[int, int]) -> np.ndarray:
    """An H×W, H×W×1, H×W×3 or H×W×4 image matching ``hw``; returned as H×W×C (C = 1, 3 or 4)."""
    c = np.asarray(colors)
    ok = c.ndim == 2 or (c.ndim == 3 and c.shape[2] in (1, 3, 4))
    if not ok:
        raise ValueError(f"colors must be an H×W or H×W×3 image, got shape {_shape_str(c.shape)}")
    if c.shape[:2] != hw:
        raise ValueError(f"colors is {c.shape[1]}×{c.shape[0]} but depth_mm is {hw[1]}×{hw[0]} (W×H); they must match")
    if c.ndim == 2:
        c = c[:, :, None]
    return c


def _rows_to_rgb(c: np.ndarray) -> np.ndarray:
    """N×C uint8 rows (C = 1, 3, 4) → N×3 RGB."""
    if c.shape[1] == 1:
        return np.repeat(c, 3, axis=1)
    return np.ascontiguousarray(c[:, :3])


def _check_points(points_mm: Any, name: str = "points_mm") -> np.ndarray:
    p = np.asarray(points_mm)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must be N×3 (x, y, z in mm), got shape {_shape_str(p.shape)}")
    if p.dtype == np.bool_ or not (np.issubdtype(p.dtype, np.floating) or np.issubdtype(p.dtype, np.integer)):
        raise ValueError(f"{name} must hold real numbers, got dtype {p.dtype}")
    return p


def _check_point_colors(colors: Any, n: int, name: str = "colors") -> np.ndarray:
    """N×3 / N×4 / N (gray) per-point colours → N×3 uint8 RGB."""
    c = np.asarray(colors)
    if c.ndim == 1:
        c = c[:, None]
    if c.ndim != 2 or c.shape[1] not in (1, 3, 4):
        raise ValueError(f"{name} must be N×3 (RGB) per point, got shape {_shape_str(np.shape(colors))}")
    if c.shape[0] != n:
        raise ValueError(f"{name} has {c.shape[0]} rows but there are {n} points")
    return _rows_to_rgb(_to_uint8(c, name))


def _prepare_path(path: str | os.PathLike, suffixes: Sequence[str], what: str) -> Path:
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise ValueError(f"{p}: a {what} file must end in {' or '.join(suffixes)}, got {p.suffix or 'no suffix'!r}")
    if p.is_dir():
        raise ValueError(f"{p}: is a folder, expected a file name")
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


# --------------------------------------------------------------------------- depth → points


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
        [0, 1]. An alpha channel, if any, is dropped.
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
    d = _check_depth(depth_mm)
    k = _check_K(K)
    stride = _check_int("stride", stride, minimum=1)
    if max_points is not None:
        max_points = _check_int("max_points", max_points, minimum=0)
    if seed is not None:
        seed = _check_int("seed", seed, minimum=0)
    col_img = None if colors is None else _check_image_colors(colors, d.shape)

    if stride > 1:
        d = d[::stride, ::stride]
        if col_img is not None:
            col_img = col_img[::stride, ::stride]
    h, w = d.shape
    valid = _valid_depth(d)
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
                idx = idx[r <= np.partition(r, max_points - 1)[max_points - 1]] if max_points else idx[:0]

    fx, s, cx = k[0]
    fy, cy = k[1, 1], k[1, 2]
    # Per-column and per-row ray slopes (tiny arrays) in float64, then one float32 product each.
    us = np.arange(0, w * stride, stride, dtype=np.float64)
    vs = np.arange(0, h * stride, stride, dtype=np.float64)
    y_slope = ((vs - cy) / fy).astype(np.float32)
    x_slope = ((us - cx) / fx).astype(np.float32)

    # Whole-image products then one gather each: cheaper than unravelling idx into (v, u).
    x_rays = x_slope[None, :] if s == 0 else x_slope[None, :] - np.float32(s / fx) * y_slope[:, None]
    pts = np.empty((idx.size, 3), dtype=np.float32)
    pts[:, 0] = np.take((d * x_rays).ravel(), idx)
    pts[:, 1] = np.take((d * y_slope[:, None]).ravel(), idx)
    pts[:, 2] = np.take(d.ravel(), idx)

    out_colors = None
    if col_img is not None:
        rows = np.take(col_img.reshape(h * w, col_img.shape[2]), idx, axis=0)
        out_colors = _rows_to_rgb(_to_uint8(rows, "colors"))
    return pts, out_colors


@functools.lru_cache(maxsize=4)
def _pixel_ranks(n: int, seed: int) -> np.ndarray:
    """A seeded random permutation of 0 … n−1 (read-only, cached: one per image size)."""
    r = np.random.default_rng(seed).permutation(n).astype(np.int32 if n < 2**31 else np.int64)
    r.setflags(write=False)
    return r


# --------------------------------------------------------------------------- colour maps


@functools.lru_cache(maxsize=None)
def _lut(colormap: str) -> np.ndarray:
    """256×3 uint8 RGB table of a colormap; index 0 is the low end."""
    if colormap not in _CV_COLORMAPS:
        raise ValueError(f"colormap {colormap!r} is not known; use one of {', '.join(COLORMAPS)}")
    ramp = np.arange(256, dtype=np.uint8)
    code = _CV_COLORMAPS[colormap]
    if code is None:
        table = np.repeat(ramp[:, None], 3, axis=1)
    else:
        bgr = cv2.applyColorMap(ramp.reshape(256, 1), code).reshape(256, 3)
        table = np.ascontiguousarray(bgr[:, ::-1])
    table.setflags(write=False)
    return table


def _check_colormap(colormap: Any) -> np.ndarray:
    if not isinstance(colormap, str):
        raise ValueError(f"colormap must be a name, one of {', '.join(COLORMAPS)}; got {colormap!r}")
    return _lut(colormap)


def _levels(values: np.ndarray, vmin: float, vmax: float, *, dtype: type = np.uint8) -> np.ndarray:
    """Map values linearly to 0…255 table indices (vmin → 0, vmax → 255, clipped; NaN → 0)."""
    span = vmax - vmin
    if span <= 0:
        return np.zeros(values.shape, dtype=dtype)
    t = (values.astype(np.float32, copy=False) - np.float32(vmin)) * np.float32(255.0 / span)
    np.clip(t, 0.0, 255.0, out=t)
    np.rint(t, out=t)
    t[np.isnan(t)] = 0.0
    return t.astype(dtype)


def colorize_depth(
    depth_mm: np.ndarray,
    *,
    vmin_mm: float | None = None,
    vmax_mm: float | None = None,
    colormap: str = "turbo",
    invalid_rgb: tuple[int, int, int] = (0, 0, 0),
) -> tuple[np.ndarray, float, float]:
    """Colour-map a depth map for display: near is the colormap's low end.

    Parameters
    ----------
    depth_mm : ndarray, H×W
        Depth in mm; NaN, ±inf and ≤ 0 are unknown.
    vmin_mm, vmax_mm : float, optional
        Depths mapped to the low and high end of the colormap (values outside are clipped).
        Each one not given is the 1st (resp. 99th) percentile of the known depths, so a few
        outliers do not wash out the picture.
    colormap : str
        One of :data:`COLORMAPS` (OpenCV's tables; ``"gray"`` is a linear black → white ramp).
    invalid_rgb : tuple of 3 int
        Colour of unknown pixels.

    Returns
    -------
    rgb : ndarray, H×W×3 uint8
        The picture (RGB).
    vmin_mm, vmax_mm : float
        The range used (NaN for an automatic bound when no pixel is known). When
        ``vmin_mm == vmax_mm`` every known pixel gets the low end.

    Examples
    --------
    >>> rgb, lo, hi = colorize_depth(np.array([[500.0, np.nan], [1000.0, 1500.0]]), vmin_mm=500, vmax_mm=1500)
    >>> rgb[0, 1].tolist(), (lo, hi)
    ([0, 0, 0], (500.0, 1500.0))
    """
    d = _check_depth(depth_mm)
    lut = _check_colormap(colormap)
    invalid = _check_rgb_tuple("invalid_rgb", invalid_rgb)
    valid = _valid_depth(d)
    need_auto = vmin_mm is None or vmax_mm is None
    lo, hi = _resolve_range(d[valid] if need_auto else d[:0], vmin_mm, vmax_mm)
    # One gather through a 257-entry table whose last entry is the "unknown" colour.
    table = np.vstack([lut, np.array(invalid, dtype=np.uint8)[None, :]])
    if math.isfinite(lo) and math.isfinite(hi):
        with np.errstate(invalid="ignore"):
            levels = _levels(d, lo, hi, dtype=np.uint16)
    else:
        levels = np.zeros(d.shape, dtype=np.uint16)
    levels[~valid] = 256
    return np.take(table, levels, axis=0), lo, hi


def _resolve_range(values: np.ndarray, vmin: float | None, vmax: float | None) -> tuple[float, float]:
    given = []
    for name, v in (("vmin_mm", vmin), ("vmax_mm", vmax)):
        if v is not None:
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(float(v)):
                raise ValueError(f"{name} must be a finite number of mm, got {v!r}")
        given.append(None if v is None else float(v))
    lo, hi = given
    if lo is None or hi is None:
        if values.size:
            p1, p99 = (float(q) for q in np.percentile(values, [1.0, 99.0]))
        else:
            p1 = p99 = float("nan")
        lo = p1 if lo is None else lo
        hi = p99 if hi is None else hi
    if hi < lo:
        raise ValueError(
            f"depth range: vmin_mm = {lo:g} is above vmax_mm = {hi:g}"
            + ("" if vmin is not None and vmax is not None else " (the missing bound is a percentile of the depths)")
        )
    return lo, hi


def _fit_font(texts: Sequence[str], max_width: int, max_height: int, *, largest: float = 0.45,
              smallest: float = 0.25) -> tuple[float, int, int] | None:
    """Largest font scale (≤ ``largest``) whose widest text fits; ``None`` when nothing fits."""
    scale = largest
    while scale >= smallest - 1e-9:
        sizes = [cv2.getTextSize(t, _FONT, scale, 1)[0] for t in texts]
        tw = max(s[0] for s in sizes)
        th = max(s[1] for s in sizes)
        if tw <= max_width and th <= max_height:
            return scale, tw, th
        scale -= 0.05
    return None


def _tick_labels(values: Sequence[float]) -> list[str]:
    """Format evenly spaced tick values with just enough decimals for their spacing (≤ 3)."""
    step = abs(values[1] - values[0]) if len(values) > 1 else 0.0
    decimals = 0 if step == 0 or step >= 1 else min(3, math.ceil(-math.log10(step) - 1e-9))
    return [_fmt_mm(round(v, decimals), decimals) for v in values]


def colorbar_image(
    vmin_mm: float,
    vmax_mm: float,
    *,
    colormap: str = "turbo",
    height: int = 256,
    width: int = 64,
    n_ticks: int = 5,
) -> np.ndarray:
    """A vertical colour bar with tick labels in mm, to sit beside a colour-mapped depth image.

    The low (near) value ``vmin_mm`` is at the **bottom** and the high (far) value at the
    **top**, like the overhead view where far is up. The unit, "mm", is written above the bar.
    Labels shrink to fit and are left out when the bar is too small to hold them.

    Parameters
    ----------
    vmin_mm, vmax_mm : float
        The range of the colormap (as returned by :func:`colorize_depth`); ``vmin_mm ≤ vmax_mm``.
    colormap : str
        One of :data:`COLORMAPS`.
    height, width : int
        Size of the picture in pixels.
    n_ticks : int
        Number of labelled ticks, evenly spaced from ``vmin_mm`` to ``vmax_mm`` (≥ 2).

    Returns
    -------
    ndarray, height×width×3 uint8
        RGB picture on a dark background.

    Examples
    --------
    >>> colorbar_image(500.0, 1500.0, height=200, width=64).shape
    (200, 64, 3)
    """
    lo = _finite("vmin_mm", vmin_mm)
    hi = _finite("vmax_mm", vmax_mm)
    if hi < lo:
        raise ValueError(f"vmin_mm = {lo:g} must not exceed vmax_mm = {hi:g}")
    lut = _check_colormap(colormap)
    height = _check_int("height", height, minimum=2)
    width = _check_int("width", width, minimum=2)
    n_ticks = _check_int("n_ticks", n_ticks, minimum=2)

    img = np.empty((height, width, 3), dtype=np.uint8)
    img[:] = np.asarray(_BACKGROUND_RGB, np.uint8)
    values = [lo + (hi - lo) * i / (n_ticks - 1) for i in range(n_ticks)]
    labels = _tick_labels(values)
    bar_w = max(4, min(24, width // 4))
    x_bar = min(3, max(0, width - bar_w))
    label_x = x_bar + bar_w + 4
    fit = _fit_font(labels + ["mm"], width - label_x - 1, height // (2 * n_ticks + 2))
    if fit is None:
        # No room for text: the whole picture is the bar.
        y0, y1, x_bar, bar_w = 0, height - 1, 0, width
    else:
        _, _, th = fit
        y0 = th + 6 + (th + 1) // 2 + 2  # below the "mm" title, room for the top label
        y1 = height - 1 - (th + 1) // 2 - 2
        if y1 - y0 < 2 * n_ticks:
            fit = None
            y0, y1, x_bar, bar_w = 0, height - 1, 0, width
    rows = np.arange(y0, y1 + 1)
    t = (y1 - rows) / max(y1 - y0, 1)  # 1 at the top (far), 0 at the bottom (near)
    img[y0:y1 + 1, x_bar:x_bar + bar_w] = lut[np.rint(t * 255).astype(np.uint8)][:, None, :]
    if fit is not None:
        scale, _, th = fit
        cv2.putText(img, "mm", (label_x, th + 3), _FONT, scale, _TEXT_RGB, 1, cv2.LINE_AA)
        for i, text in enumerate(labels):
            r = int(round(y1 - (y1 - y0) * i / (n_ticks - 1)))
            cv2.putText(img, text, (label_x, r + th // 2), _FONT, scale, _TEXT_RGB, 1, cv2.LINE_AA)
    return img


def _finite(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def depth_with_colorbar(
    depth_rgb: np.ndarray,
    vmin_mm: float,
    vmax_mm: float,
    colormap: str = "turbo",
    *,
    bar_width: int = 64,
) -> np.ndarray:
    """Put a colour bar (same height) to the right of a colour-mapped depth picture.

    Parameters
    ----------
    depth_rgb : ndarray, H×W×3 uint8
        Output of :func:`colorize_depth` (an H×W uint8 gray picture is also accepted).
    vmin_mm, vmax_mm, colormap
        The range and colormap the picture was made with.
    bar_width : int
        Width of the colour bar in pixels.

    Returns
    -------
    ndarray, H×(W + bar_width)×3 uint8

    Examples
    --------
    >>> rgb, lo, hi = colorize_depth(np.full((100, 120), 800.0, np.float32), vmin_mm=500, vmax_mm=1500)
    >>> depth_with_colorbar(rgb, lo, hi).shape
    (100, 184, 3)
    """
    img = np.asarray(depth_rgb)
    if img.dtype != np.uint8:
        raise ValueError(f"depth_rgb must be uint8 (from colorize_depth), got dtype {img.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"depth_rgb must be H×W×3, got shape {_shape_str(img.shape)}")
    if img.shape[0] < 2:
        raise ValueError(f"depth_rgb must be at least 2 pixels tall, got {img.shape[0]}")
    bar = colorbar_image(vmin_mm, vmax_mm, colormap=colormap, height=img.shape[0], width=bar_width)
    return np.hstack([img, bar])


# --------------------------------------------------------------------------- overhead view


def _nice_step(step: float) -> float:
    """Smallest 1-2-5 × 10^k value ≥ ``step``."""
    exp = math.floor(math.log10(step))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10**exp >= step * (1 - 1e-9):
            return m * 10**exp
    return 10.0 ** (exp + 1)


def _fmt_mm(v: float, decimals: int | None = None) -> str:
    text = f"{v:.6g}" if decimals is None else f"{v:.{decimals}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def overhead_image(
    points_mm: np.ndarray,
    colors: np.ndarray | None = None,
    *,
    size_px: tuple[int, int] = (512, 512),
    x_range_mm: tuple[float, float] | None = None,
    z_range_mm: tuple[float, float] | None = None,
    point_radius_px: int = 1,
    grid_mm: float | None = 100.0,
    colormap: str = "turbo",
) -> np.ndarray:
    """A top-down picture of a point cloud (the thesis' Figures 29–30).

    x (right) runs left → right and z (distance from the camera) bottom → top, far at the top,
    with one scale (mm per pixel) for both axes. With automatic ranges the camera sits at the
    bottom centre (drawn as a small triangle). Where several points fall on one pixel the
    highest one (smallest y, as seen from above) is shown.

    Parameters
    ----------
    points_mm : ndarray, N×3
        Points (x, y, z) in mm in the camera frame; rows with NaN/inf are skipped.
    colors : ndarray, N×3, optional
        RGB per point (uint8, uint16 or float in [0, 1]). Without it, points are coloured by
        height (−y) with ``colormap``: low → the colormap's low end.
    size_px : (int, int)
        (width, height) of the picture in pixels.
    x_range_mm, z_range_mm : (float, float), optional
        Extent shown. Automatic: x symmetric about the camera, covering the 1st–99th
        percentile of |x|; z from 0 (or the 1st percentile if lower) to the 99th percentile,
        each with a 10 % margin. The ranges are then widened so both axes share one scale:
        x about its centre, z upwards (its low end stays at the bottom edge).
    point_radius_px : int
        Each point is a disc of this radius (0 = one pixel).
    grid_mm : float or None
        Grid spacing in mm (coarsened to a 1-2-5 step when lines would be closer than 8 px);
        ``None`` or 0 draws no grid. Grid lines are labelled in mm.
    colormap : str
        Colormap for the height colouring (one of :data:`COLORMAPS`).

    Returns
    -------
    ndarray, height×width×3 uint8
        RGB picture on a dark background.

    Examples
    --------
    >>> pts = np.array([[200.0, 0.0, 800.0]], np.float32)
    >>> overhead_image(pts, size_px=(256, 256)).shape
    (256, 256, 3)
    """
    p = _check_points(points_mm)
    n = p.shape[0]
    rgb = None if colors is None else _check_point_colors(colors, n)
    lut = _check_colormap(colormap)
    try:
        width, height = (int(v) for v in size_px)
    except (TypeError, ValueError):
        raise ValueError(f"size_px must be (width, height) in pixels, got {size_px!r}") from None
    if width < 16 or height < 16:
        raise ValueError(f"size_px must be at least 16×16, got {width}×{height}")
    radius = _check_int("point_radius_px", point_radius_px, minimum=0)
    xr = _check_range("x_range_mm", x_range_mm)
    zr = _check_range("z_range_mm", z_range_mm)
    grid = None
    if grid_mm is not None:
        g = _finite("grid_mm", grid_mm)
        if g < 0:
            raise ValueError(f"grid_mm must be positive (or None for no grid), got {grid_mm!r}")
        grid = g or None

    p = p.astype(np.float32, copy=False)
    if not np.isfinite(p).all():
        finite = np.isfinite(p[:, 0]) & np.isfinite(p[:, 1]) & np.isfinite(p[:, 2])
        p = np.compress(finite, p, axis=0)
        if rgb is not None:
            rgb = np.compress(finite, rgb, axis=0)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]

    # -- extent, one scale for both axes
    sample = p if p.shape[0] <= 200_000 else p[:: p.shape[0] // 100_000 + 1]  # percentiles need not see every point
    qx = qz = None
    if (xr is None or zr is None) and sample.shape[0]:
        both = np.percentile(sample[:, ::2], [1.0, 99.0], axis=0)  # columns x and z at once
        qx, qz = both[:, 0], both[:, 1]
    if xr is None:
        half = 0.0
        if qx is not None:
            half = 1.1 * float(max(abs(qx[0]), abs(qx[1])))
        xr = (-half, half) if half > 0 else (-500.0, 500.0)
    if zr is None:
        z_lo, z_hi = 0.0, 1000.0
        if qz is not None:
            q = qz
            z_lo = min(0.0, float(q[0]))
            z_hi = 1.1 * float(q[1])
            if z_hi <= z_lo:
                z_hi = z_lo + 1000.0
        zr = (z_lo, z_hi)
    mm_per_px = max((xr[1] - xr[0]) / width, (zr[1] - zr[0]) / height)
    x_mid = 0.5 * (xr[0] + xr[1])
    x0 = x_mid - 0.5 * width * mm_per_px
    z0 = zr[0]

    # -- background and grid
    img = np.empty((height, width, 3), dtype=np.uint8)
    img[:] = np.asarray(_BACKGROUND_RGB, np.uint8)
    font_scale = max(0.3, min(0.45, min(width, height) / 1150))
    th = cv2.getTextSize("0", _FONT, font_scale, 1)[0][1]

    def col_of(xv: float) -> int:
        return int(math.floor((xv - x0) / mm_per_px))

    def row_of(zv: float) -> int:
        return height - 1 - int(math.floor((zv - z0) / mm_per_px))

    x_lines: list[tuple[int, int]] = []  # (pixel column, k) for the line at x = k·step
    z_lines: list[tuple[int, int]] = []
    step = 0.0
    if grid is not None:
        step = grid if grid / mm_per_px >= 8 else _nice_step(8 * mm_per_px)
        for k in range(math.ceil(x0 / step), math.floor((x0 + width * mm_per_px) / step) + 1):
            c = col_of(k * step)
            if 0 <= c < width:
                x_lines.append((c, k))
                img[:, c] = _AXIS_RGB if k == 0 else _GRID_RGB
        for k in range(math.ceil(z0 / step), math.floor((z0 + height * mm_per_px) / step) + 1):
            r = row_of(k * step)
            if 0 <= r < height:
                z_lines.append((r, k))
                img[r, :] = _AXIS_RGB if k == 0 else _GRID_RGB

    # -- points. Every pixel holds one float64 key, (height rank)·2^24 + RGB, exact below 2^53,
    # so one min-reduction keeps the highest point (smallest y, as seen from above) together with
    # its colour: np.minimum.at is the z-buffer and a min filter (cv2.erode) grows the discs.
    to_key = np.array([1.0, 256.0, 65536.0])
    keybuf = np.full(height * width, np.inf)
    if p.shape[0]:
        inv = np.float32(1.0 / mm_per_px)
        cf = (x - np.float32(x0)) * inv
        rf = (z - np.float32(z0)) * inv
        inside = (cf >= 0) & (cf < width) & (rf >= 0) & (rf < height)
        flat = np.compress(inside, ((height - 1) - rf.astype(np.int32)) * width + cf.astype(np.int32))
        yi = np.compress(inside, y).astype(np.float64)
        if rgb is None:
            up = -yi
            lo, hi = (float(v) for v in np.percentile(up, [1.0, 99.0])) if up.size else (0.0, 0.0)
            pc = np.take(lut, _levels(up, lo, hi), axis=0)
        else:
            pc = np.compress(inside, rgb, axis=0)
        key = pc @ to_key
        if yi.size:
            y_lo, y_hi = float(yi.min()), float(yi.max())
            if y_hi > y_lo:
                rank = np.floor((yi - y_lo) * ((2**24 - 1) / (y_hi - y_lo)))
                key += rank * 2.0**24
        np.minimum.at(keybuf, flat, key)
    keybuf = keybuf.reshape(height, width)
    if radius > 0 and p.shape[0]:
        dy, dx = np.mgrid[-radius:radius + 1, -radius:radius + 1]
        disc = (dx * dx + dy * dy <= radius * radius + radius).astype(np.uint8)  # r = 1: 3×3
        keybuf = cv2.erode(keybuf, disc, borderType=cv2.BORDER_CONSTANT, borderValue=np.inf)
    drawn = keybuf < np.inf
    rgb24 = (np.where(drawn, keybuf, 0.0).astype(np.int64) & 0xFFFFFF).astype("<u4")
    rgb3 = np.ascontiguousarray(rgb24.view(np.uint8).reshape(height, width, 4)[:, :, :3])
    cv2.copyTo(rgb3, drawn.view(np.uint8), img)

    # -- camera marker, labels
    cam_c, cam_r = col_of(0.0), row_of(0.0)
    if 0 <= cam_c < width and 0 <= cam_r < height:
        s = _marker_px(img)
        tri = np.array([[cam_c, cam_r - 2 * s], [cam_c - s, cam_r], [cam_c + s, cam_r]], dtype=np.int32)
        cv2.fillPoly(img, [tri], (240, 240, 240), cv2.LINE_AA)
    _label_lines(img, x_lines, step, step / mm_per_px, axis="x", font_scale=font_scale, th=th)
    _label_lines(img, z_lines, step, step / mm_per_px, axis="z", font_scale=font_scale, th=th)
    w_title = cv2.getTextSize("x [mm]", _FONT, font_scale, 1)[0][0]
    cv2.putText(img, "x [mm]", (width - w_title - 4, height - th - 10), _FONT, font_scale, _TEXT_RGB, 1, cv2.LINE_AA)
    cv2.putText(img, "z [mm]", (4, th + 4), _FONT, font_scale, _TEXT_RGB, 1, cv2.LINE_AA)
    return img


def _marker_px(img: np.ndarray) -> int:
    """Half-width of the camera marker in the overhead view."""
    return max(4, min(img.shape[:2]) // 64)


def _label_lines(img: np.ndarray, lines: list[tuple[int, int]], step: float, spacing_px: float, *, axis: str,
                 font_scale: float, th: int) -> None:
    """Label grid lines in mm, every ``n``-th one so that labels do not overlap."""
    if not lines:
        return
    height, width = img.shape[:2]
    texts = [_fmt_mm(k * step) for _, k in lines]
    tw = max(cv2.getTextSize(t, _FONT, font_scale, 1)[0][0] for t in texts)
    need_px = (tw + 10) if axis == "x" else (3 * th + 4)
    every = max(1, math.ceil(need_px / max(spacing_px, 1.0)))
    for (pos, k), text in zip(lines, texts):
        if k % every:
            continue
        w = cv2.getTextSize(text, _FONT, font_scale, 1)[0][0]
        if axis == "x":
            left = pos + _marker_px(img) + 3 if k == 0 else pos - w // 2  # 0 sits beside the camera
            org = (min(max(left, 2), width - w - 2), height - 4)
        else:
            if pos - 3 - th < 2 * th + 8 or pos > height - 2 * th - 10:
                continue  # keep clear of the axis title (top) and the x labels (bottom)
            org = (4, pos - 3)
        cv2.putText(img, text, org, _FONT, font_scale, _TEXT_RGB, 1, cv2.LINE_AA)


# --------------------------------------------------------------------------- exports


def _ply_empty_header(with_colors: bool) -> bytes:
    lines = ["ply", "format binary_little_endian 1.0", "element vertex 0",
             "property float x", "property float y", "property float z"]
    if with_colors:
        lines += ["property uchar red", "property uchar green", "property uchar blue", "property uchar alpha"]
    return ("\n".join(lines + ["end_header"]) + "\n").encode("ascii")


def write_ply(path: str | os.PathLike, points_mm: np.ndarray, colors: np.ndarray | None = None) -> Path:
    """Write a point cloud as binary little-endian PLY (float32 x y z in mm, uchar RGBA colour).

    Written through trimesh, atomically (temporary sibling, then rename); parent folders are
    created. Opens in MeshLab, CloudCompare, Open3D and Blender.

    Parameters
    ----------
    path : path-like
        Destination, ending in ``.ply``.
    points_mm : ndarray, N×3
        Finite points in mm.
    colors : ndarray, N×3, optional
        RGB per point (uint8, uint16 or float in [0, 1]); stored as RGBA with alpha 255.

    Returns
    -------
    Path
        The written file.

    Examples
    --------
    >>> write_ply("cloud.ply", pts, colors)  # doctest: +SKIP
    """
    import trimesh  # heavy import; only the exporters need it

    p = _check_points(points_mm)
    bad = int(np.count_nonzero(~np.isfinite(p).all(axis=1)))
    if bad:
        raise ValueError(f"points_mm has {bad} row(s) with NaN/inf; drop them before writing a PLY")
    rgb = None if colors is None else _check_point_colors(colors, p.shape[0])
    path = _prepare_path(path, (".ply",), "PLY")
    if p.shape[0] == 0:
        data = _ply_empty_header(rgb is not None)  # trimesh cannot export an empty cloud
    else:
        cloud = trimesh.PointCloud(p.astype(np.float64), colors=rgb)
        data = cloud.export(file_type="ply", encoding="binary")
    atomic_write_bytes(path, data)
    return path


def read_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray | None]:
    """Read the vertices (and vertex colours) of a PLY file.

    Parameters
    ----------
    path : path-like
        A PLY file (binary or ASCII; a mesh's vertices are returned, its faces ignored).

    Returns
    -------
    points : ndarray, N×3 float32
        Vertices in the file's units (mm for MODAR's clouds).
    colors : ndarray, N×3 uint8 or None
        RGB per vertex (alpha dropped), or ``None`` when the file has no vertex colours.

    Examples
    --------
    >>> points, colors = read_ply("cloud.ply")  # doctest: +SKIP
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: PLY file not found")
    data = path.read_bytes()
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type="ply", process=False)
    except Exception as exc:  # trimesh raises many types for a bad file
        raise ValueError(f"{path}: not a readable PLY file ({exc})") from None
    if isinstance(loaded, trimesh.Scene):
        if len(loaded.geometry) == 0:
            with_colors = b"property uchar red" in data.split(b"end_header", 1)[0]
            return np.zeros((0, 3), np.float32), (np.zeros((0, 3), np.uint8) if with_colors else None)
        raise ValueError(f"{path}: holds a scene of {len(loaded.geometry)} geometries, expected one cloud or mesh")
    vertices = np.asarray(loaded.vertices, dtype=np.float32).reshape(-1, 3)
    colors = None
    if isinstance(loaded, trimesh.PointCloud):
        c = np.asarray(loaded.colors)
        if c.size:
            colors = c
    elif getattr(loaded, "visual", None) is not None and getattr(loaded.visual, "kind", None) == "vertex":
        colors = np.asarray(loaded.visual.vertex_colors)
    if colors is not None:
        colors = np.ascontiguousarray(colors.reshape(len(vertices), -1)[:, :3].astype(np.uint8))
    return np.ascontiguousarray(vertices), colors


def _depth_to_u16(depth_mm: np.ndarray) -> np.ndarray:
    d = _check_depth(depth_mm).astype(np.float64)
    valid = _valid_depth(d)
    out = np.zeros(d.shape, dtype=np.uint16)
    # Round half up, keep a known depth known (≥ 1) and clip at the format's ceiling.
    out[valid] = np.clip(np.floor(d[valid] + 0.5), 1, _DEPTH_PNG_MAX).astype(np.uint16)
    return out


def write_depth_png(path: str | os.PathLike, depth_mm: np.ndarray) -> Path:
    """Write depth as a 16-bit PNG in whole mm with 0 = unknown (the RealSense / ROS convention).

    Each known pixel stores ``round(depth_mm)`` (half up), at least 1 so that a known depth
    stays known, and at most 65535 (clipped). NaN, ±inf and ≤ 0 store 0. Written atomically.

    Parameters
    ----------
    path : path-like
        Destination, ending in ``.png``.
    depth_mm : ndarray, H×W
        Depth in mm.

    Returns
    -------
    Path
        The written file.

    Examples
    --------
    >>> write_depth_png("depth.png", depth_mm)  # doctest: +SKIP
    """
    u16 = _depth_to_u16(depth_mm)
    path = _prepare_path(path, (".png",), "depth PNG")
    write_image(path, u16)
    return path


def read_depth_png(path: str | os.PathLike) -> np.ndarray:
    """Read a 16-bit depth PNG (mm, 0 = unknown) as float32 mm with NaN for unknown.

    Parameters
    ----------
    path : path-like
        A single-channel 16-bit PNG, e.g. from :func:`write_depth_png` or a RealSense camera.

    Returns
    -------
    ndarray, H×W float32

    Examples
    --------
    >>> depth_mm = read_depth_png("depth.png")  # doctest: +SKIP
    """
    img = read_image(path)
    if img.ndim != 2 or img.dtype != np.uint16:
        ch = 1 if img.ndim == 2 else img.shape[2]
        raise ValueError(f"{path}: a depth PNG must be single-channel 16-bit, got {ch} channel(s) of {img.dtype}")
    depth = img.astype(np.float32)
    depth[img == 0] = np.nan
    return depth


def write_depth_color_png(
    path: str | os.PathLike,
    depth_mm: np.ndarray,
    *,
    vmin_mm: float | None = None,
    vmax_mm: float | None = None,
    colormap: str = "turbo",
    colorbar: bool = False,
) -> tuple[float, float]:
    """Write a colour-mapped picture of a depth map (see :func:`colorize_depth`) as a PNG.

    Parameters
    ----------
    path : path-like
        Destination, ending in ``.png``.
    depth_mm : ndarray, H×W
        Depth in mm; unknown pixels are black.
    vmin_mm, vmax_mm : float, optional
        Colour range; automatic bounds are the 1st / 99th percentile of the known depths.
    colormap : str
        One of :data:`COLORMAPS`.
    colorbar : bool
        Append a colour bar on the right (see :func:`depth_with_colorbar`).

    Returns
    -------
    vmin_mm, vmax_mm : float
        The range used, for the caller's summary or legend.

    Examples
    --------
    >>> lo, hi = write_depth_color_png("depth_color.png", depth_mm)  # doctest: +SKIP
    """
    rgb, lo, hi = colorize_depth(depth_mm, vmin_mm=vmin_mm, vmax_mm=vmax_mm, colormap=colormap)
    path = _prepare_path(path, (".png",), "PNG")
    if colorbar and math.isfinite(lo) and math.isfinite(hi):
        rgb = depth_with_colorbar(rgb, lo, hi, colormap)
    write_image(path, rgb)
    return lo, hi


def write_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write an RGB (H×W×3) or gray (H×W) uint8 / uint16 image as PNG, atomically.

    Parameters
    ----------
    path : path-like
        Destination, ending in ``.png``.
    image : ndarray
        RGB order (converted to OpenCV's BGR on the way out).

    Returns
    -------
    Path
        The written file.

    Examples
    --------
    >>> write_png("overhead.png", overhead_image(points, colors))  # doctest: +SKIP
    """
    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"image must be uint8 or uint16, got dtype {img.dtype}")
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
        raise ValueError(f"image must be H×W (gray) or H×W×3 (RGB), got shape {_shape_str(img.shape)}")
    path = _prepare_path(path, (".png",), "PNG")
    write_image(path, img)
    return path
