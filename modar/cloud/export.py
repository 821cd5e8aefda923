"""Files for other tools: PLY clouds, 16-bit depth PNGs and 8-bit pictures.

- ``write_ply`` / ``read_ply``: binary little-endian PLY with per-vertex RGB(A) colour;
- ``write_depth_png`` / ``read_depth_png``: 16-bit PNG, one count per mm, 0 = unknown
  (the RealSense / ROS convention);
- ``write_depth_color_png`` and ``write_png``: 8-bit pictures.

Every file is written atomically (temporary sibling, then :func:`os.replace`).
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path

import numpy as np

from ..checks import check_depth, check_output_path, check_point_colors, check_points, shape_str
from ..png import encode_png
from ..stack import atomic_write_bytes, read_image, write_image
from ..stripes import stripes
from .geometry import valid_depth
from .pictures import (
    colormap_palette,
    depth_levels,
    depth_with_colorbar,
    paint_levels,
)

__all__ = [
    "write_ply",
    "read_ply",
    "write_depth_png",
    "read_depth_png",
    "write_depth_color_png",
    "write_png",
]

_DEPTH_PNG_MAX = 65535


def _ply_bytes(points: np.ndarray, rgb: np.ndarray | None) -> bytes:
    """Binary little-endian PLY: float32 x y z (and uchar red green blue alpha) per vertex."""
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    props = ["property float x", "property float y", "property float z"]
    if rgb is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")]
        props += [
            "property uchar red",
            "property uchar green",
            "property uchar blue",
            "property uchar alpha",
        ]
    header = (
        "\n".join(
            [
                "ply",
                "format binary_little_endian 1.0",
                f"element vertex {points.shape[0]}",
                *props,
                "end_header",
            ]
        )
        + "\n"
    )
    rows = np.empty(points.shape[0], dtype=fields)
    for i, axis in enumerate("xyz"):
        rows[axis] = points[:, i]
    if rgb is not None:
        for i, channel in enumerate(("red", "green", "blue")):
            rows[channel] = rgb[:, i]
        rows["alpha"] = 255
    return header.encode("ascii") + rows.tobytes()


def write_ply(
    path: str | os.PathLike, points_mm: np.ndarray, colors: np.ndarray | None = None
) -> Path:
    """Write a point cloud as binary little-endian PLY (float32 x y z in mm, uchar RGBA colour).

    Written atomically (temporary sibling, then rename); parent folders are created. Opens in
    MeshLab, CloudCompare, Open3D, Blender and trimesh.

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
    p = check_points(points_mm)
    bad = int(np.count_nonzero(~np.isfinite(p).all(axis=1)))
    if bad:
        raise ValueError(f"points_mm has {bad} row(s) with NaN/inf; drop them before writing a PLY")
    rgb = None if colors is None else check_point_colors(colors, p.shape[0])
    path = check_output_path(path, (".ply",), "PLY")
    atomic_write_bytes(path, _ply_bytes(p, rgb))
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
            return np.zeros((0, 3), np.float32), (
                np.zeros((0, 3), np.uint8) if with_colors else None
            )
        raise ValueError(
            f"{path}: holds a scene of {len(loaded.geometry)} geometries, expected one cloud or mesh"
        )
    vertices = np.asarray(loaded.vertices, dtype=np.float32).reshape(-1, 3)
    colors = None
    if isinstance(loaded, trimesh.PointCloud):
        c = np.asarray(loaded.colors)
        if c.size:
            colors = c
    elif (
        getattr(loaded, "visual", None) is not None
        and getattr(loaded.visual, "kind", None) == "vertex"
    ):
        colors = np.asarray(loaded.visual.vertex_colors)
    if colors is not None:
        colors = np.ascontiguousarray(colors.reshape(len(vertices), -1)[:, :3].astype(np.uint8))
    return np.ascontiguousarray(vertices), colors


def _depth_to_u16(depth_mm: np.ndarray) -> np.ndarray:
    depth = check_depth(depth_mm)
    out = np.empty(depth.shape, dtype=np.uint16)
    for rows in stripes(depth.shape[0]):  # float64 temporaries of a stripe, not of the map
        d = depth[rows].astype(np.float64)
        unknown = ~valid_depth(d)
        # Round half up, keep a known depth known (≥ 1) and clip at the format's ceiling; in
        # place over the whole stripe (gathering the known pixels first took 1.5x as long).
        with np.errstate(invalid="ignore"):
            np.add(d, 0.5, out=d)
            np.floor(d, out=d)
            np.clip(d, 1, _DEPTH_PNG_MAX, out=d)
        np.putmask(d, unknown, 0.0)
        out[rows] = d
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
    path = check_output_path(path, (".png",), "depth PNG")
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
        raise ValueError(
            f"{path}: a depth PNG must be single-channel 16-bit, got {ch} channel(s) of {img.dtype}"
        )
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

    The file decodes to :func:`colorize_depth`'s pixels. With every pixel known and no colour
    bar it is an indexed PNG (the colormap as its palette, a third of the RGB file's bytes);
    otherwise RGB.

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
    path = check_output_path(path, (".png",), "PNG")
    palette = colormap_palette(colormap)
    levels, valid, lo, hi = depth_levels(depth_mm, vmin_mm=vmin_mm, vmax_mm=vmax_mm)
    if not colorbar and levels.ndim == 2 and levels.size and valid.all():
        # Every pixel known: the picture is the colormap's colours alone, an indexed PNG (the
        # same pixels decoded; the 3 MP pcb's 3.0 -> 1.2 MB, its encode 21 -> 10 ms).
        atomic_write_bytes(path, encode_png(levels, palette=palette))
        return lo, hi
    rgb = paint_levels(levels, valid, colormap)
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
        raise ValueError(
            f"image must be H×W (gray) or H×W×3 (RGB), got shape {shape_str(img.shape)}"
        )
    path = check_output_path(path, (".png",), "PNG")
    write_image(path, img)
    return path
