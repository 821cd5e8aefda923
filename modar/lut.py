"""Per-pixel lookups in small float tables: OpenCV's LUT for 8-bit ids, NumPy's take otherwise.

Two stages read a table entry per pixel by a small integer id: the peak fit (its solver rows by
the lobe's shape) and index → mm (the interval's diopters and distances by the plane). For ids
that fit in uint8, ``cv2.LUT`` on a 256-entry table is ~3x ``np.take``; tables longer than 256
entries, or ids of another dtype, go through ``np.take``.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

__all__ = ["LUT_SIZE", "lut_tables", "lookup"]

#: Entries of an 8-bit table (what ``cv2.LUT`` reads).
LUT_SIZE = 256


def lut_tables(columns: Sequence[np.ndarray], fill: float = 0.0) -> tuple[np.ndarray, ...]:
    """Each column as a contiguous float32 table: padded with ``fill`` to :data:`LUT_SIZE` entries
    when every column fits in one (ids past a column's length then read ``fill``), as it is
    otherwise."""
    rows = max(len(c) for c in columns)
    size = LUT_SIZE if rows <= LUT_SIZE else rows
    out = []
    for c in columns:
        table = np.full(size, fill, np.float32)
        table[: len(c)] = c
        out.append(table)
    return tuple(out)


def lookup(ids: np.ndarray, table: np.ndarray) -> np.ndarray:
    """``table[ids]`` as float32: ``cv2.LUT`` for uint8 H×W ids and a 256-entry table, else
    ``np.take``."""
    if ids.dtype == np.uint8 and ids.ndim == 2 and table.size == LUT_SIZE:
        return cv2.LUT(ids, table)
    return np.take(table, ids)
