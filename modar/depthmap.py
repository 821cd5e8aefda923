"""Step 5 and 6 of Algorithm 1: plane index → distance in focus, and the depth map's result type."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .lut import LUT_SIZE, lookup, lut_tables
from .stages import CoarseFill, FillConfig, Peak, fill_to_full, measured_only
from .stripes import each_stripe
from .surface import SurfaceConfig, smooth_surface
from .sweep import FocusState

__all__ = ["DepthResult", "index_to_mm", "peak_mm", "depth_maps"]


def index_to_mm(
    index: np.ndarray, distances_mm: np.ndarray, *, valid: np.ndarray | None = None
) -> np.ndarray:
    """Step 5: plane index → distance in focus, linear in diopters between the planes (and beyond
    the ends along the first / last spacing); float32, NaN where the index is (and, given
    ``valid``, where it is False). In row stripes: the map is the only full-size array."""
    dpt = (1000.0 / np.asarray(distances_mm, np.float64)).astype(np.float32)
    planes_mm = np.asarray(distances_mm, np.float32)
    x = np.asarray(index, np.float32)
    mm = np.empty(x.shape, np.float32)
    if x.ndim != 2:
        x = x if valid is None else np.where(valid, x, np.float32(np.nan))
        mm[...] = _index_to_mm(x, dpt, planes_mm)
        return mm

    def convert(rows: slice) -> None:
        mm[rows] = _index_to_mm(x[rows], dpt, planes_mm)
        if valid is not None:  # masked after: NaN inputs would cost the conversion twice its time
            np.putmask(mm[rows], ~valid[rows], np.float32(np.nan))

    each_stripe(convert, x.shape[0])
    return mm


def peak_mm(state: FocusState, peak: Peak, config: tuple = ()) -> np.ndarray:
    """Step 5 for the fitted peak: each pixel's distance in focus, measured or not. A stage of its
    own (``config``: none, ``()``), so that a cache converts it once per peak fit: the threshold
    and the fill only choose among its values (:func:`depth_maps`)."""
    return index_to_mm(peak.index, state.distances_mm)


def depth_maps(
    state: FocusState,
    peak: Peak,
    valid: np.ndarray,
    coarse: CoarseFill,
    peak_distances_mm: np.ndarray,
    config: FillConfig,
    surface: SurfaceConfig | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fill's plane index, the depth map and the measured pixels' map (mm) at full resolution.
    Without a surface fit: what ``index_to_mm`` of the fill's map and of the measured peak give,
    converting only the coarse median (:func:`~modar.stages.fill_to_full`) — the conversion is
    pointwise, so the same choice of the same values gives the same map. With one
    (:mod:`modar.surface`) the fitted map is converted whole. Without a fill (or nothing to fill
    from) the depth map is the measured pixels' map: one array for both."""
    sparse = measured_only(peak_distances_mm, valid)
    if coarse.median is None:
        return fill_to_full(coarse, peak.index, valid, config)[0], sparse, sparse
    if surface is not None and surface.enabled:
        index = smooth_surface(fill_to_full(coarse, peak.index, valid, config)[0], surface)
        return index, index_to_mm(index, state.distances_mm), sparse
    coarse_mm = index_to_mm(coarse.median, state.distances_mm)
    index, depth = fill_to_full(coarse, peak.index, valid, config, (coarse_mm, peak_distances_mm))
    return index, depth, sparse


def _index_to_mm(x: np.ndarray, dpt: np.ndarray, planes_mm: np.ndarray) -> np.ndarray:
    if dpt.size < 2:  # one plane: its distance wherever the index is known
        return np.where(np.isfinite(x), planes_mm[0], np.float32(np.nan)).astype(np.float32)
    last = dpt.size - 2
    steps = dpt[1:] - dpt[:-1]  # float32, as dpt[i0 + 1] − dpt[i0] pixel by pixel
    i0f = np.floor(x)
    tables = lut_tables((steps, dpt, planes_mm))
    if tables[0].size == LUT_SIZE and x.ndim == 2:
        # Each pixel's interval as uint8, its tables read by OpenCV's LUT (:mod:`modar.lut`) — a
        # map's rows; other shapes take. NaN picks some interval; its result is NaN anyway.
        np.clip(i0f, np.float32(0), np.float32(last), out=i0f)
        with np.errstate(invalid="ignore"):
            i0 = i0f.astype(np.uint8)
    else:
        # NaN picks plane 0 (fmax ignores NaN).
        i0f = np.fmin(np.fmax(i0f, np.float32(0)), np.float32(last))
        i0 = i0f.astype(np.int32)

    frac = x - i0f  # beyond the ends: < 0 or > 1, continuing the end spacings; NaN stays NaN
    out = lookup(i0, tables[0])
    out *= frac
    out += lookup(i0, tables[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        mm = np.divide(np.float32(1000.0), out, dtype=np.float32)
        np.copyto(mm, np.float32(np.inf), where=out <= 0)  # beyond the far end: infinitely far
    on_plane = frac == 0  # a plane's own distance exactly, not through a float32 round trip
    np.copyto(mm, lookup(i0, tables[2]), where=on_plane)
    np.copyto(mm, planes_mm[-1], where=x == np.float32(last + 1))  # the last plane (frac 1)
    known = np.isfinite(x)
    if not known.all():  # ±inf in: unknown out, as NaN is
        np.copyto(mm, np.float32(np.nan), where=~known)
    return mm


@dataclass
class DepthResult:
    """What ``refine`` returns. ``depth_mm``: the method's output (dense when it fills, else
    sparse; float32 mm, NaN = unknown); ``sparse_mm``: measured pixels only; ``index``: plane
    index behind ``depth_mm``; ``valid``: the measured pixels; ``peak_db``: each peak over its
    curve's mean (inf, a read-only view, when the sweep kept no curve sum: a one-shot
    :func:`~modar.pipeline.depth_from_stack` whose selection does not read it)."""

    depth_mm: np.ndarray
    sparse_mm: np.ndarray
    index: np.ndarray
    valid: np.ndarray
    peak_db: np.ndarray
    composite: np.ndarray | None
    distances_mm: np.ndarray
    method: Any  # modar.method.Method, as run
    timings_s: dict[str, float]

    @property
    def fill_rate(self) -> float:
        return np.count_nonzero(np.isfinite(self.depth_mm)) / self.depth_mm.size

    @property
    def measured_rate(self) -> float:
        return np.count_nonzero(self.valid) / self.valid.size
