"""Pictures of depth and clouds: colour-mapped depth, its colour bar, and the overhead view.

The overhead view is the top-down picture of the cloud of the thesis' Figures 29–30. Every
picture is RGB uint8, drawn with OpenCV on a dark background.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from ..checks import (
    check_choice,
    check_depth,
    check_int,
    check_number,
    check_point_colors,
    check_points,
    check_range,
    check_rgb,
    shape_str,
)
from ..quantiles import percentiles
from ..stripes import stripes
from .geometry import valid_depth

__all__ = [
    "COLORMAPS",
    "colorize_depth",
    "depth_levels",
    "paint_levels",
    "colormap_palette",
    "colorbar_image",
    "depth_with_colorbar",
    "overhead_image",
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


@functools.cache
def _lut(colormap: str) -> np.ndarray:
    """256×3 uint8 RGB table of a colormap; index 0 is the low end."""
    ramp = np.arange(256, dtype=np.uint8)
    code = _CV_COLORMAPS[colormap]
    if code is None:
        table = np.repeat(ramp[:, None], 3, axis=1)
    else:
        bgr = cv2.applyColorMap(ramp.reshape(256, 1), code).reshape(256, 3)
        table = np.ascontiguousarray(bgr[:, ::-1])
    table.setflags(write=False)
    return table


def _colormap_lut(colormap: Any) -> np.ndarray:
    """The table of the colormap named ``colormap`` (checked against :data:`COLORMAPS`)."""
    return _lut(check_choice(colormap, COLORMAPS, "colormap"))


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
    _colormap_lut(colormap)  # checked before the work
    check_rgb(invalid_rgb, "invalid_rgb")
    levels, valid, lo, hi = depth_levels(depth_mm, vmin_mm=vmin_mm, vmax_mm=vmax_mm)
    return paint_levels(levels, valid, colormap, invalid_rgb), lo, hi


def paint_levels(
    levels: np.ndarray,
    valid: np.ndarray,
    colormap: str = "turbo",
    invalid_rgb: tuple[int, int, int] = (0, 0, 0),
) -> np.ndarray:
    """The RGB picture of :func:`depth_levels`' output: each known pixel its level's colour, the
    others ``invalid_rgb``."""
    lut = _colormap_lut(colormap)
    invalid = check_rgb(invalid_rgb, "invalid_rgb")
    if levels.size == 0:
        return np.zeros((*levels.shape, 3), np.uint8)
    # OpenCV's table lookup (6x NumPy's gather at 3 MP); the unknown pixels painted after.
    flat = levels.reshape(-1, 1) if levels.ndim != 2 else levels
    rgb = cv2.applyColorMap(flat, np.ascontiguousarray(lut, np.uint8).reshape(256, 1, 3))
    rgb = rgb.reshape(*levels.shape, 3)
    unknown = (~valid).view(np.uint8).reshape(levels.shape[0], -1)  # 0/1: a mask for OpenCV
    if unknown.any():  # masked: zeroed, then given the colour (NumPy's masked assignment: 10x)
        img = rgb.reshape(unknown.shape[0], unknown.shape[1], 3)
        cv2.subtract(img, img, dst=img, mask=unknown)
        cv2.add(img, (*(float(c) for c in invalid), 0.0), dst=img, mask=unknown)
    return rgb


def depth_levels(
    depth_mm: np.ndarray, *, vmin_mm: float | None = None, vmax_mm: float | None = None
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """What :func:`colorize_depth` paints: each pixel's colormap index (uint8, 0 where unknown),
    the known pixels (bool), and the range used (see there)."""
    d = check_depth(depth_mm)
    valid = valid_depth(d)
    need_auto = vmin_mm is None or vmax_mm is None
    lo, hi = _resolve_range(d[valid] if need_auto else d[:0], vmin_mm, vmax_mm)
    levels = np.zeros(d.shape, dtype=np.uint8)
    if d.size and math.isfinite(lo) and math.isfinite(hi):
        with np.errstate(invalid="ignore"):
            for rows in stripes(d.shape[0]) if d.ndim == 2 else [slice(None)]:
                levels[rows] = _levels(d[rows], lo, hi)
    return levels, valid, lo, hi


def colormap_palette(colormap: str = "turbo") -> np.ndarray:
    """The 256×3 uint8 RGB table of a colormap (one of :data:`COLORMAPS`), index 0 the near end:
    :func:`colorize_depth`'s colours, as an indexed PNG's palette."""
    return _colormap_lut(colormap)


def _resolve_range(
    values: np.ndarray, vmin: float | None, vmax: float | None
) -> tuple[float, float]:
    lo = None if vmin is None else check_number(vmin, "vmin_mm")
    hi = None if vmax is None else check_number(vmax, "vmax_mm")
    if lo is None or hi is None:
        if values.size:
            # ``values`` is the caller's copy of the known depths: reordered in place, not copied again.
            p1, p99 = percentiles(values, (1.0, 99.0))
        else:
            p1 = p99 = float("nan")
        lo = p1 if lo is None else lo
        hi = p99 if hi is None else hi
    if hi < lo:
        raise ValueError(
            f"depth range: vmin_mm = {lo:g} is above vmax_mm = {hi:g}"
            + (
                ""
                if vmin is not None and vmax is not None
                else " (the missing bound is a percentile of the depths)"
            )
        )
    return lo, hi


def _fit_font(
    texts: Sequence[str],
    max_width: int,
    max_height: int,
    *,
    largest: float = 0.45,
    smallest: float = 0.25,
) -> tuple[float, int, int] | None:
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
    lo = check_number(vmin_mm, "vmin_mm")
    hi = check_number(vmax_mm, "vmax_mm")
    if hi < lo:
        raise ValueError(f"vmin_mm = {lo:g} must not exceed vmax_mm = {hi:g}")
    lut = _colormap_lut(colormap)
    height = check_int(height, "height", minimum=2)
    width = check_int(width, "width", minimum=2)
    n_ticks = check_int(n_ticks, "n_ticks", minimum=2)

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
    img[y0 : y1 + 1, x_bar : x_bar + bar_w] = lut[np.rint(t * 255).astype(np.uint8)][:, None, :]
    if fit is not None:
        scale, _, th = fit
        cv2.putText(img, "mm", (label_x, th + 3), _FONT, scale, _TEXT_RGB, 1, cv2.LINE_AA)
        for i, text in enumerate(labels):
            r = int(round(y1 - (y1 - y0) * i / (n_ticks - 1)))
            cv2.putText(img, text, (label_x, r + th // 2), _FONT, scale, _TEXT_RGB, 1, cv2.LINE_AA)
    return img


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
        raise ValueError(f"depth_rgb must be H×W×3, got shape {shape_str(img.shape)}")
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
    p = check_points(points_mm)
    n = p.shape[0]
    rgb = None if colors is None else check_point_colors(colors, n)
    lut = _colormap_lut(colormap)
    try:
        width, height = (int(v) for v in size_px)
    except (TypeError, ValueError):
        raise ValueError(f"size_px must be (width, height) in pixels, got {size_px!r}") from None
    if width < 16 or height < 16:
        raise ValueError(f"size_px must be at least 16×16, got {width}×{height}")
    radius = check_int(point_radius_px, "point_radius_px", minimum=0)
    xr = check_range(x_range_mm, "x_range_mm")
    zr = check_range(z_range_mm, "z_range_mm")
    grid = None
    if grid_mm is not None:
        g = check_number(grid_mm, "grid_mm")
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
    sample = (
        p if p.shape[0] <= 200_000 else p[:: p.shape[0] // 100_000 + 1]
    )  # percentiles need not see every point
    qx = qz = None
    if (xr is None or zr is None) and sample.shape[0]:
        qx, qz = (percentiles(sample[:, c].copy(), (1.0, 99.0)) for c in (0, 2))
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
        flat = np.compress(
            inside, ((height - 1) - rf.astype(np.int32)) * width + cf.astype(np.int32)
        )
        yi = np.compress(inside, y).astype(np.float64)
        if rgb is None:
            up = -yi
            lo, hi = percentiles(up.copy(), (1.0, 99.0)) if up.size else (0.0, 0.0)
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
        dy, dx = np.mgrid[-radius : radius + 1, -radius : radius + 1]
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
        tri = np.array(
            [[cam_c, cam_r - 2 * s], [cam_c - s, cam_r], [cam_c + s, cam_r]], dtype=np.int32
        )
        cv2.fillPoly(img, [tri], (240, 240, 240), cv2.LINE_AA)
    _label_lines(img, x_lines, step, step / mm_per_px, axis="x", font_scale=font_scale, th=th)
    _label_lines(img, z_lines, step, step / mm_per_px, axis="z", font_scale=font_scale, th=th)
    w_title = cv2.getTextSize("x [mm]", _FONT, font_scale, 1)[0][0]
    cv2.putText(
        img,
        "x [mm]",
        (width - w_title - 4, height - th - 10),
        _FONT,
        font_scale,
        _TEXT_RGB,
        1,
        cv2.LINE_AA,
    )
    cv2.putText(img, "z [mm]", (4, th + 4), _FONT, font_scale, _TEXT_RGB, 1, cv2.LINE_AA)
    return img


def _marker_px(img: np.ndarray) -> int:
    """Half-width of the camera marker in the overhead view."""
    return max(4, min(img.shape[:2]) // 64)


def _label_lines(
    img: np.ndarray,
    lines: list[tuple[int, int]],
    step: float,
    spacing_px: float,
    *,
    axis: str,
    font_scale: float,
    th: int,
) -> None:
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
