"""Step 5 and 6 of Algorithm 1: plane index → distance in focus, and the depth map's result type."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .stripes import stripes

__all__ = ["DepthResult", "index_to_mm"]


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
    for rows in stripes(x.shape[0]):
        mm[rows] = _index_to_mm(x[rows], dpt, planes_mm)
        if valid is not None:  # masked after: NaN inputs would cost the conversion twice its time
            np.putmask(mm[rows], ~valid[rows], np.float32(np.nan))
    return mm


def _index_to_mm(x: np.ndarray, dpt: np.ndarray, planes_mm: np.ndarray) -> np.ndarray:
    known = np.isfinite(x)
    if not known.all():
        x = np.where(known, x, np.float32(0.0))
    i0 = np.clip(np.floor(x), 0, dpt.size - 2).astype(np.int32)
    frac = x - i0  # beyond the ends: < 0 or > 1, continuing the end spacings
    out = dpt[i0]
    out += frac * (dpt[i0 + 1] - out)
    with np.errstate(divide="ignore", invalid="ignore"):
        mm = np.where(out > 0, np.float32(1000.0) / out, np.float32(np.inf)).astype(np.float32)
    on_plane = frac == 0  # a plane's own distance exactly, not through a float32 round trip
    mm[on_plane] = planes_mm[i0[on_plane]]
    mm[~known] = np.nan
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
        return float(np.isfinite(self.depth_mm).mean())

    @property
    def measured_rate(self) -> float:
        return float(self.valid.mean())
