"""Pure computations of the viewer: arrays in, arrays out, no threads, no viser.

Everything the engine shows is made here from a :class:`modar.pipeline.DepthResult` and the
frames: which frames a sweep range selects, the pictures (sized for the control panel), the
point cloud in metres for the 3D view, the focus curve of one pixel, the pixel under a click
ray, a good initial camera pose, and the bytes of the exported files.
"""

from __future__ import annotations

import functools
import math
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from modar.cloud import (
    colorize_depth,
    depth_with_colorbar,
    overhead_image,
    points_from_depth,
    write_depth_png,
    write_ply,
    write_png,
)
from modar.pipeline import DepthResult
from modar.stack import Camera
from modar.stackmeta import assumed_intrinsics
from modar.stages import SelectConfig, response_floor
from modar.sweep import FocusState

__all__ = [
    "DISPLAY_WIDTH_PX",
    "OVERHEAD_MAX_POINTS",
    "select_frames",
    "intrinsics_or_guess",
    "to_display_rgb",
    "response_image",
    "depth_picture",
    "REJECTED_RGB",
    "COMPARE_RGB",
    "COMPARE_COLOUR",
    "hatch_rejected",
    "mark_rejected",
    "depth_colors",
    "depth_range",
    "cloud_stride",
    "cloud_points",
    "overhead_picture",
    "FocusCurve",
    "focus_curve",
    "winner_floor",
    "pick_pixel",
    "camera_pose_for",
    "export_bytes",
    "EXPORTS",
]

#: Width of the pictures sent to the image panel: the panel's width (``gui.IMAGES_WIDTH_PX``),
#: the size they are shown at; larger only costs encoding time and bandwidth on every change.
DISPLAY_WIDTH_PX = 320

#: The overhead picture is a panel wide: more points than this only overdraw the same pixels.
OVERHEAD_MAX_POINTS = 40_000

#: Width of the colour bar beside the depth picture.
_COLORBAR_PX = 72

#: The colour that marks rejected pixels: magenta stripes on the depth picture, a magenta tint in
#: the cloud (a hue that no photo and neither end of the turbo / viridis colormaps is made of).
REJECTED_RGB = (255, 0, 255)

#: The colour of the compared method's cloud (the compare toggle), and its name in the texts.
COMPARE_RGB = (0, 200, 255)
COMPARE_COLOUR = "cyan"

#: Width of a hatching stripe, picture pixels: every other diagonal band of the rejected pixels is
#: painted, so the filled depth shows through between the stripes.
_HATCH_PX = 3

#: Share of the marker colour in a rejected point's colour (the rest is its own colour).
_TINT = 0.6


def select_frames(settings: np.ndarray, lo: float, hi: float, planes: int) -> list[int]:
    """Indices (distance order) of the frames whose setting lies in ``[lo, hi]``, thinned to ``planes``.

    When more frames than ``planes`` lie inside the range, ``planes`` of them are taken evenly
    spaced in index (the ends included), so the sweep still covers the whole range.

    Raises ``ValueError`` when fewer than two frames remain (depth from focus needs two).

    Examples
    --------
    >>> select_frames(np.array([30.0, 31.0, 32.0, 33.0, 34.0]), 30.5, 34.0, 2)
    [1, 4]
    """
    s = np.asarray(settings, dtype=np.float64)
    lo, hi = min(lo, hi), max(lo, hi)
    span = max(abs(float(s.max()) - float(s.min())), 1e-9)
    eps = 1e-6 * span  # slider values are rounded to their step: do not lose an end frame to that
    inside = np.flatnonzero((s >= lo - eps) & (s <= hi + eps))
    if inside.size < 2:
        raise ValueError(
            f"the sweep range {lo:g} … {hi:g} holds {inside.size} frame(s); widen it (depth from "
            "focus needs at least 2)"
        )
    planes = max(2, int(planes))
    if inside.size > planes:
        pick = np.unique(np.rint(np.linspace(0, inside.size - 1, planes)).astype(int))
        inside = inside[pick]
    return [int(i) for i in inside]


def intrinsics_or_guess(camera: Camera | None, width: int, height: int) -> tuple[np.ndarray, bool]:
    """The camera's 3×3 K, or the guess ``modar depth`` makes (:data:`modar.stackmeta.ASSUMED_HFOV_DEG`
    wide, centred): both clouds of a stack have one shape. The flag says which."""
    if camera is not None:
        try:
            return camera.intrinsics(width, height), False
        except ValueError:
            pass
    return assumed_intrinsics(width, height), True


def _display_size(shape: Sequence[int], width: int) -> tuple[int, int]:
    h, w = int(shape[0]), int(shape[1])
    if w <= width:
        return w, h
    return width, max(1, round(h * width / w))


def to_display_rgb(image: np.ndarray, *, width: int = DISPLAY_WIDTH_PX) -> np.ndarray:
    """An 8-bit RGB copy of a frame (gray / RGB, uint8 / uint16), at most ``width`` pixels wide."""
    img = np.asarray(image)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        img = np.clip(np.asarray(img, dtype=np.float32) * 255.0, 0, 255).astype(np.uint8)
    size = _display_size(img.shape, width)
    if size != (img.shape[1], img.shape[0]):
        img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    return np.ascontiguousarray(img)


def response_image(
    response: np.ndarray, *, width: int = DISPLAY_WIDTH_PX
) -> tuple[np.ndarray, float]:
    """Picture of a focus response (inferno colormap) and its top value in the measure's units.

    The colormap spans 0 … the 99.5th percentile of the response, so one glint does not turn
    the rest of the picture black.
    """
    r = np.asarray(response, dtype=np.float32)
    size = _display_size(r.shape, width)
    small = (
        cv2.resize(r, size, interpolation=cv2.INTER_AREA) if size != (r.shape[1], r.shape[0]) else r
    )
    top = float(np.percentile(small, 99.5)) if small.size else 0.0
    top = top if top > 0 else 1.0
    levels = np.clip(small * np.float32(255.0 / top), 0, 255).astype(np.uint8)
    bgr = cv2.applyColorMap(levels, cv2.COLORMAP_INFERNO)
    return np.ascontiguousarray(bgr[:, :, ::-1]), top


def depth_picture(
    depth_mm: np.ndarray,
    *,
    colormap: str,
    range_mm: tuple[float, float] | None,
    rejected: np.ndarray | None = None,
    width: int = DISPLAY_WIDTH_PX,
) -> tuple[np.ndarray, tuple[float, float]]:
    """The panel's depth picture, with a colour bar labelled in mm, and the range it maps.

    The depth is subsampled (nearest pixel) to the picture's size first: colour-mapping
    the full frame would cost 3× more for pixels nobody sees. The automatic range (1st–99th
    percentile of the known depths) comes from that subsample, which is an unbiased sample of
    the frame's pixels.

    Parameters
    ----------
    depth_mm : H×W float32, NaN = unknown.
    colormap : one of :data:`modar.cloud.COLORMAPS`.
    range_mm : (near, far) mapped to the colormap's ends, or ``None`` for automatic.
    rejected : H×W bool, optional: pixels to hatch (:func:`hatch_rejected`), sampled as the depth.

    Returns
    -------
    picture : at most ``width`` wide, RGB uint8; black = no depth; hatched = ``rejected``.
    range_mm : the range used (NaN when automatic and nothing is known).
    """
    vmin, vmax = (None, None) if range_mm is None else (float(min(range_mm)), float(max(range_mm)))
    size = _display_size(depth_mm.shape, width - _COLORBAR_PX)
    resize = size != depth_mm.shape[::-1]
    small = cv2.resize(depth_mm, size, interpolation=cv2.INTER_NEAREST) if resize else depth_mm
    rgb, lo, hi = colorize_depth(small, vmin_mm=vmin, vmax_mm=vmax, colormap=colormap)
    if rejected is not None:
        mask = np.asarray(rejected, dtype=np.uint8)
        # The same nearest-pixel grid as the depth: a stripe marks exactly the pixels shown.
        mask = cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST) if resize else mask
        rgb = hatch_rejected(rgb, mask.astype(bool))
    if math.isfinite(lo) and math.isfinite(hi):
        rgb = depth_with_colorbar(rgb, lo, hi, colormap, bar_width=_COLORBAR_PX)
    return np.ascontiguousarray(rgb), (lo, hi)


@functools.lru_cache(maxsize=8)
def _hatch(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """The hatching's bands (uint8 1 on every other diagonal band) and a picture of the marker
    colour, for one picture size (the panel's pictures keep one size: made once)."""
    band = ((np.arange(h)[:, None] + np.arange(w)[None, :]) // _HATCH_PX % 2 == 0).astype(np.uint8)
    marker = np.empty((h, w, 3), np.uint8)
    marker[:] = REJECTED_RGB
    return band, marker


#: Per channel, a value's tinted value (cv2.LUT: one table look-up a pixel).
_TINT_LUT = np.clip(
    np.rint(np.arange(256.0)[:, None] * (1.0 - _TINT) + _TINT * np.array(REJECTED_RGB)), 0, 255
).astype(np.uint8)[:, None, :]


def hatch_rejected(rgb: np.ndarray, rejected: np.ndarray) -> np.ndarray:
    """``rgb`` (H×W×3 uint8, changed in place and returned) with diagonal :data:`REJECTED_RGB`
    stripes over the ``rejected`` pixels (H×W bool): a filled pixel keeps its colour between the
    stripes, an unknown one stays black between them."""
    band, marker = _hatch(*rejected.shape)
    mask = cv2.bitwise_and(np.asarray(rejected, np.uint8), band)
    return cv2.copyTo(marker, mask, rgb)


def mark_rejected(colors: np.ndarray, rejected: np.ndarray) -> np.ndarray:
    """A copy of the cloud's colour image (H×W gray or RGB; uint8, uint16 or float in [0, 1]) as
    8-bit RGB, its ``rejected`` pixels tinted towards :data:`REJECTED_RGB`."""
    out = to_display_rgb(colors, width=colors.shape[1])  # 8-bit RGB, same size
    out = out.copy() if out is colors else out
    return cv2.copyTo(cv2.LUT(out, _TINT_LUT), np.asarray(rejected, np.uint8), out)


def depth_colors(
    depth_mm: np.ndarray, *, colormap: str, range_mm: tuple[float, float]
) -> np.ndarray:
    """Full-size colour-mapped depth (to colour the cloud by depth) with the picture's range."""
    lo, hi = range_mm
    known = math.isfinite(lo) and math.isfinite(hi)
    rgb, _, _ = colorize_depth(
        depth_mm, vmin_mm=lo if known else None, vmax_mm=hi if known else None, colormap=colormap
    )
    return rgb


def depth_range(depth_mm: np.ndarray) -> tuple[float, float] | None:
    """Nearest and farthest known depth (mm), or ``None`` when nothing is known."""
    if depth_mm.size == 0:
        return None
    lo, hi = np.fmin.reduce(depth_mm, axis=None), np.fmax.reduce(depth_mm, axis=None)
    if np.isfinite(lo) and np.isfinite(hi):  # two passes that skip NaN, no copy of the map
        return float(lo), float(hi)
    finite = depth_mm[np.isfinite(depth_mm)]  # all unknown, or ±inf to leave out
    return (float(finite.min()), float(finite.max())) if finite.size else None


def cloud_stride(shape: tuple[int, ...], max_points: int | None) -> int:
    """The rows and columns :func:`cloud_points` keeps: every ``stride``-th, for ``max_points``."""
    size = int(np.prod(shape[:2]))
    return max(1, math.ceil(math.sqrt(size / max_points))) if max_points else 1


def cloud_points(
    depth_mm: np.ndarray,
    K: np.ndarray,
    colors: np.ndarray | None,
    *,
    max_points: int | None,
    preview: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Back-project depth to a cloud: points in mm, the same in metres (float32), colours.

    Decimated on a regular grid first (every ``stride``-th row and column, so the points tile the
    surface: :func:`point_footprint_mm` sizes them to cover their cell, and a random subset of the
    same count would leave a third of the surface uncovered), then evenly spaced to the cap.
    A preview (while a slider is being dragged) does the same; its cap is lower. ``colors`` is
    the frame's size, or that grid's alone (:func:`cloud_stride`: only its pixels are shown).
    """
    stride = cloud_stride(depth_mm.shape, max_points)
    pts_mm, col = points_from_depth(
        depth_mm, K, colors=colors, stride=stride, max_points=max_points, seed=None
    )
    if col is None:
        col = np.full((pts_mm.shape[0], 3), 200, np.uint8)
    pts_m = pts_mm * np.float32(1e-3)
    return pts_mm, pts_m, col


def overhead_picture(
    points_mm: np.ndarray,
    colors: np.ndarray,
    *,
    size_px: tuple[int, int] = (DISPLAY_WIDTH_PX, DISPLAY_WIDTH_PX * 5 // 6),
) -> np.ndarray:
    """Top-down picture of the cloud (far at the top), from at most :data:`OVERHEAD_MAX_POINTS` points."""
    step = max(1, math.ceil(points_mm.shape[0] / OVERHEAD_MAX_POINTS))
    return overhead_image(points_mm[::step], colors[::step], size_px=size_px)


@dataclass(frozen=True)
class FocusCurve:
    """The focus response of one pixel across the planes of the sweep.

    Attributes
    ----------
    u, v : the pixel (column, row) in the frames.
    distances_mm : focus distance of each plane used, increasing.
    response : the pixel's response on each plane, in the measure's units (``unit``).
    winner : index (into ``distances_mm``) of the strongest response.
    threshold : the level the winner must reach to count as measured: the response floor, or
        the curve's mean raised by the peak threshold (dB), whichever is higher.
    depth_mm : the pixel's depth as shown, NaN when unknown.
    measured : whether the pixel passed the selection (a dense map fills the others).
    unit : the measure's units (``"gray levels"`` …).
    """

    u: int
    v: int
    distances_mm: np.ndarray
    response: np.ndarray
    winner: int
    threshold: float
    depth_mm: float
    measured: bool
    unit: str


def winner_floor(state: FocusState, select: SelectConfig, u: int, v: int) -> float:
    """What pixel (u, v)'s strongest response must reach for :func:`modar.stages.select`:
    the response floor, and ``mean · 10^(dB/10)`` for a peak threshold (peak over the mean)."""
    floor = response_floor(state, select)
    total = state.extras.get("sum")
    if select.min_peak_db > 0 and total is not None:
        mean = float(total[v, u]) / state.n_frames
        floor = max(floor, mean * 10.0 ** (select.min_peak_db / 10.0))
    return floor


def focus_curve(
    u: int,
    v: int,
    responses: Sequence[np.ndarray],
    state: FocusState,
    result: DepthResult,
    *,
    unit: str,
) -> FocusCurve:
    """The focus curve of pixel (u, v) from the per-plane responses of ``state``'s sweep."""
    h, w = result.depth_mm.shape
    u = int(min(max(u, 0), w - 1))
    v = int(min(max(v, 0), h - 1))
    values = np.array([float(r[v, u]) for r in responses], dtype=np.float64)
    return FocusCurve(
        u=u,
        v=v,
        distances_mm=np.asarray(state.distances_mm, dtype=np.float64),
        response=values,
        winner=int(state.index[v, u]),
        threshold=winner_floor(state, result.method.select, u, v),
        depth_mm=float(result.depth_mm[v, u]),
        measured=bool(result.valid[v, u]),
        unit=unit,
    )


#: Points up to this fraction farther than the first hit along a click ray count as the same surface.
_PICK_DEPTH_MARGIN = 0.03


def pick_pixel(
    ray_origin: Sequence[float],
    ray_direction: Sequence[float],
    points_m: np.ndarray,
    K: np.ndarray,
    shape: tuple[int, int],
    *,
    tolerance_rad: float = 0.006,
) -> tuple[int, int] | None:
    """The pixel (u, v) of the cloud point a click ray hits first, or ``None`` for a miss.

    A point is hit when it lies within ``tolerance_rad`` of the ray as seen from the ray's
    origin (about a point's width on screen); among the hits the nearest to the origin wins,
    as the eye sees it (within :data:`_PICK_DEPTH_MARGIN`), and on that surface the point nearest
    the ray. The point is projected back through ``K`` to its pixel.
    """
    if points_m.shape[0] == 0:
        return None
    o = np.asarray(ray_origin, dtype=np.float64)
    d = np.asarray(ray_direction, dtype=np.float64)
    d = d / max(np.linalg.norm(d), 1e-12)
    rel = points_m.astype(np.float64) - o
    along = rel @ d
    ahead = along > 1e-6
    if not ahead.any():
        return None
    off = np.linalg.norm(rel - along[:, None] * d[None, :], axis=1)
    hits = np.flatnonzero(ahead & (off <= tolerance_rad * np.maximum(along, 1e-6)))
    if hits.size == 0:
        return None
    # The first surface along the ray wins (what the eye sees); on that surface, the point
    # nearest the ray (an oblique ray grazes its neighbours first).
    first = float(along[hits].min())
    front = hits[along[hits] <= first * (1.0 + _PICK_DEPTH_MARGIN)]
    best = front[np.argmin(off[front] / along[front])]
    x, y, z = (float(c) for c in points_m[best])
    u = K[0, 0] * x / z + K[0, 1] * y / z + K[0, 2]
    v = K[1, 1] * y / z + K[1, 2]
    h, w = shape
    return int(min(max(round(u), 0), w - 1)), int(min(max(round(v), 0), h - 1))


def camera_pose_for(points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A viewpoint (position, look-at) behind and above the rig, looking into the cloud.

    The camera frame is OpenCV's (y down), so "above" is −y and "behind" is −z. The look-at
    point is the cloud's median, robust to stray far points.
    """
    if points_m.shape[0] == 0:
        centre = np.array([0.0, 0.0, 1.0])
    else:
        sample = points_m[:: max(1, points_m.shape[0] // 20_000)].astype(np.float64)
        centre = np.median(sample, axis=0)
    reach = max(float(np.linalg.norm(centre)), 0.05)
    position = np.array([0.18 * reach, -0.28 * reach, -0.45 * reach])
    return position, centre


def scene_scale_m(distance_range_mm: tuple[float, float]) -> float:
    """The size of the 3D overlays (camera frustum, axes): a fifteenth of the nearest focus distance,
    so a PCB 100 mm away and a room 5 m away both open with the rig in proportion."""
    near = float(distance_range_mm[0])
    return max(0.002, (near if math.isfinite(near) and near > 0 else 300.0) / 15000.0)


def point_footprint_mm(
    distance_range_mm: tuple[float, float], fov_y_rad: float, size: tuple[int, int], max_points: int
) -> float:
    """A cloud point's size that covers its pixel at the middle focus distance: the pixel's
    footprint there, times the decimation of a cloud capped at ``max_points`` points, rounded to
    0.1 mm (at least 0.1 mm)."""
    near, far = (float(v) for v in distance_range_mm)
    mid = 0.5 * (near + far) if math.isfinite(far) and far > 0 else near
    w, h = size
    pixel_mm = max(mid, 1.0) * 2.0 * math.tan(0.5 * fov_y_rad) / max(1, h)
    stride = max(1.0, math.sqrt(w * h / max(1, max_points)))
    return max(0.1, round(pixel_mm * stride, 1))


#: Export kinds: GUI label → (file name, what it holds).
EXPORTS: dict[str, tuple[str, str]] = {
    "PLY": (
        "modar-cloud.ply",
        "every pixel with a depth (dense or measured, per the output), mm, coloured by the composite",
    ),
    "Mesh GLB": (
        "modar-mesh.glb",
        "the depth map as a triangle mesh (pixel grid, cut at depth steps), mm, coloured",
    ),
    "Depth PNG": ("modar-depth-mm.png", "16-bit, 1 count = 1 mm, 0 = unknown"),
    "Composite PNG": ("modar-composite.png", "the all-in-focus image"),
}


def export_bytes(kind: str, result: DepthResult, K: np.ndarray) -> tuple[str, bytes]:
    """File name and content of an export (see :data:`EXPORTS`) of ``result``.

    The PLY holds every pixel with a finite ``result.depth_mm`` (no decimation: the dense map, or
    the measured pixels that passed the thresholds), in mm in the OpenCV
    camera frame, coloured by the all-in-focus composite.
    """
    if kind not in EXPORTS:
        raise ValueError(f"unknown export {kind!r}; choose one of {', '.join(EXPORTS)}")
    name = EXPORTS[kind][0]
    with tempfile.TemporaryDirectory(prefix="modar-viewer-") as tmp:
        path = Path(tmp) / name
        if kind == "PLY":
            pts, col = points_from_depth(result.depth_mm, K, colors=result.composite)
            write_ply(path, pts, col)
        elif kind == "Mesh GLB":
            from modar.mesh import grid_mesh, write_mesh

            write_mesh(path, grid_mesh(result.depth_mm, K, colors=result.composite))
        elif kind == "Depth PNG":
            write_depth_png(path, result.depth_mm)
        else:
            if result.composite is None:
                raise ValueError("this result has no all-in-focus composite")
            write_png(path, result.composite)
        return name, path.read_bytes()
