"""Exact percentiles of large float arrays, without sorting them: what the depth pictures' colour
range and the overhead view's extent need (NumPy's default, linear, percentiles).

A percentile needs the values at two ranks. For an array of more than :data:`SAMPLED_ABOVE`
values a regular sample brackets each rank's value between two of its own quantiles; one count
gives how many values lie below the bracket, and only the values inside it are partitioned. The
result is the value at the rank exactly; a bracket that misses its rank (a sample unlike the
array) falls back to partitioning everything. ``np.percentile`` partitions all of a 3 MP map
(28 ms) and its first call imports ``numpy.ma`` (11 ms of every ``modar depth``); the bracketed
selection takes ~6 ms.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["percentiles", "SAMPLED_ABOVE"]

#: Arrays up to this many values are partitioned whole.
SAMPLED_ABOVE = 1 << 18
#: The sample's size (about), and how far (in the sample's ranks) a bracket reaches each side.
_SAMPLE = 1 << 14
_MARGIN = 64


def percentiles(values: np.ndarray, qs: Sequence[float]) -> list[float]:
    """The ``qs`` percentiles (0 … 100) of the finite 1-D array ``values``, as ``np.percentile``'s
    default method gives them; ``values`` may be reordered in place."""
    n = values.size
    if n == 0:
        raise ValueError("percentiles of no values")
    pos = [min(max(float(q), 0.0), 100.0) / 100.0 * (n - 1) for q in qs]
    ranks = sorted({min(int(p) + d, n - 1) for p in pos for d in (0, 1)})
    at = _by_brackets(values, ranks) if n > SAMPLED_ABOVE else None
    if at is None:
        values.partition(ranks)
        at = {r: float(values[r]) for r in ranks}
    out = []
    for p in pos:
        i = int(p)
        a, b = at[i], at[min(i + 1, n - 1)]
        out.append(a + (b - a) * (p - i))
    return out


def _by_brackets(values: np.ndarray, ranks: list[int]) -> dict[int, float] | None:
    """The values at ``ranks`` through sample brackets (one for each run of adjacent ranks: a
    percentile's two), or None when a bracket misses."""
    n = values.size
    step = max(1, n // _SAMPLE)
    sample = np.sort(values[::step])
    m = sample.size
    runs: list[list[int]] = []
    for r in ranks:
        if runs and r == runs[-1][-1] + 1:
            runs[-1].append(r)
        else:
            runs.append([r])
    out: dict[int, float] = {}
    for run in runs:
        k0, k1 = (r * (m - 1) / (n - 1) for r in (run[0], run[-1]))
        lo = sample[max(0, int(k0) - _MARGIN)]
        hi = sample[min(m - 1, int(k1) + _MARGIN + 1)]
        below = int(np.count_nonzero(values < lo))
        inside = values[(values >= lo) & (values <= hi)]
        js = [r - below for r in run]
        if js[0] < 0 or js[-1] >= inside.size:
            return None
        inside.partition(js)
        out.update((r, float(inside[j])) for r, j in zip(run, js))
    return out
