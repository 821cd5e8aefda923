"""Sub-plane depth and per-pixel reliability from the running best of a focal sweep.

Everything here works from a :class:`modar.depth.FocusState` — the O(H·W) summary that
:class:`~modar.depth.FocusAccumulator` keeps while the frames stream past — so a change of
interpolation or threshold never touches the frames again.

Sub-plane depth
    The focus curve of a pixel (its response against the plane) peaks at the plane in focus.
    Between the planes its peak is found by fitting a curve through the winner and its two
    neighbours — a Gaussian (a parabola through the logarithms of the three responses; Nayar &
    Nakagawa 1994; the fit is unchanged by any power of the measure, so energy and amplitude
    measures agree) or a parabola through the responses themselves. When planes are denser than
    the depth of field the top of the curve is flat over several planes and three samples say
    little: the wide fits use K planes on each side (``FocusAccumulator(neighbours=K)``) — a
    weighted least-squares Gaussian, the centroid above the samples' minimum, or their mean
    ("hybrid", the default: the two have biases of opposite sign). Their support is symmetric
    about the winner, so at the first and last planes there is none: there (and where the
    3-point fit one plane from the end runs off its winner) the one-sided samples are matched
    against the sweep's own focus-curve template, learnt from its interior pixels
    (:func:`end_template`). The fit is done in diopters:
    defocus blur is linear in ``1/distance`` (``blur = A·d_i·|1/u − 1/s|``), so the focus curve is
    symmetric in diopters, not in millimetres. Plane spacing may be non-uniform.

Reliability
    How well the curve is peaked, in dB (an amplitude ratio: every measure of
    :mod:`modar.measures` is in gray-level units). ``"floor"``: the peak over the mean of the curve
    away from the peak (the winner and its two neighbours left out) — in the spirit of the
    reliability of Pertuz, Puig & Garcia (2013), whose fit residual would need a second pass over
    the stack; a flat curve (no texture: noise only) is near 0 dB. ``"second"``: the peak over the
    strongest response at least two planes away (a second focus peak: a mixed pixel, a
    reflection, or noise). ``"contrast"``: the peak over the curve's minimum (its floor far from
    focus). ``"neighbour"``: the peak over the larger neighbour (no running statistics needed,
    but it depends on the plane spacing). ``floor``, ``contrast`` and ``second`` need
    ``FocusAccumulator(stats=True)`` (running sum, minimum and second peak: O(H·W)). Ranking
    pixels by each against their true error on the benchmark scenes, ``floor`` sorts them best
    (``contrast`` close behind); ``second`` and ``neighbour`` are weak. Broad focus curves (planes
    much denser than the depth of field) have a small peak-to-floor ratio however good they
    are, and so does a noise spike on the flat curve of a too-faint texture; :func:`shoulder`
    (how high the winner's neighbours stand on its peak) tells those two apart. So does the
    curve's floor against the sensor noise's own response (:func:`noise_sigma`,
    :func:`noise_response`): a threshold has to stand above the noise's random peaks only where
    the noise is a good part of the response, and :func:`noise_scale` says by how much less
    each pixel needs (``DepthMethod.noise_factor``).

Uncertainty
    One standard deviation of the peak position, propagated from the fit: with ``y = ln f``, a
    curvature ``c = 2·y0 − y− − y+`` and a relative noise ``σ_y`` on the neighbours, the peak moves
    by ``σ = Δ·σ_y / (√2·c)`` (Δ the local plane spacing in diopters); ``σ_y`` is estimated as the
    floor-to-peak ratio, and a floor of :data:`MODEL_ERROR_PLANES` spacings covers the curve not
    being exactly Gaussian; the result is scaled by :data:`UNCERTAINTY_CALIBRATION` (measured).
    Without interpolation it is the quantisation error ``Δ/√12``. Diopters become millimetres
    through ``|dz/dD| = z²/1000``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from .depth import FocusState

__all__ = [
    "INTERPOLATIONS",
    "RELIABILITIES",
    "MODEL_ERROR_PLANES",
    "UNCERTAINTY_CALIBRATION",
    "PeakFit",
    "plane_diopters",
    "fit_peak",
    "reliability_db",
    "shoulder",
    "shoulder_reference",
    "noise_sigma",
    "noise_response",
    "noise_scale",
    "near_clipped",
    "uncertainty_mm",
    "end_template",
]

#: Sub-plane interpolations: none (the winning plane), 3-point Gaussian, 3-point parabola, and
#: over all the kept neighbours (``FocusAccumulator(neighbours=K)``, 2K+1 samples): a weighted
#: least-squares Gaussian ("gauss-lsq"), the centroid above the samples' minimum ("centroid") and
#: the mean of the two ("hybrid": their biases have opposite signs).
INTERPOLATIONS = ("none", "gauss", "parabola", "gauss-lsq", "centroid", "hybrid")
#: Reliability measures (see the module docstring).
RELIABILITIES = ("none", "floor", "contrast", "second", "neighbour")
#: Error of the 3-point fit itself, in plane spacings, added in quadrature to the propagated
#: noise (measured on noise-free simulated sweeps: the bias of the Gaussian model; see
#: tests/benchmarks/RESULTS-accuracy.md).
MODEL_ERROR_PLANES = 0.05
#: Empirical scale of the propagated uncertainty of the fits, so that it is a calibrated one
#: sigma: on the benchmark scenes (seed 1, not used for tuning) 70 % of the errors of the
#: default method fall within ±1σ and 89 % within ±2σ (heavier tails than a Gaussian).
UNCERTAINTY_CALIBRATION = 0.5

_TINY = np.float32(1e-6)

#: The sweep-end fit (:func:`_fit_ends`): widths of the template tried (relative to the sweep's
#: own curve: the curve is narrower on fine texture, wider on coarse) and the peak positions
#: tried, in plane spacings from the end plane towards the middle of the sweep (beyond the end by
#: at most half a spacing: the winner is the end plane; inwards by up to 1.5: on a flat-topped
#: curve the end plane can win by noise from a peak one plane in).
END_TEMPLATE_SCALES = tuple(float(v) for v in 2.0 ** np.linspace(-1.0, 1.0, 7))
END_TEMPLATE_SHIFTS = tuple(float(v) for v in np.round(np.arange(-0.5, 1.5 + 1e-9, 0.1), 6))
#: A 3-point fit one plane from the end whose vertex lies farther than this from its winner
#: (plane spacings) has run off its support: the sweep-end fit replaces it.
END_RUNOFF_PLANES = 0.4
#: One-sided samples cannot tell a wide curve peaking at the end plane from a narrow one
#: peaking inside (a flat top seen from one side): each width is charged this fraction of the
#: pixel's own sample variance per octave² away from the sweep's template.
END_WIDTH_PRIOR = 0.1
#: Template bins (plane spacings), calibration pixels and pixels per block of the end fit.
_TEMPLATE_BIN = 0.1
_TEMPLATE_PIXELS = 30000
_END_BLOCK = 8192


def plane_diopters(distances_mm: np.ndarray | list[float]) -> np.ndarray:
    """Diopters (1000 / mm) of the planes in focus; ``inf`` distance is 0 dpt."""
    d = np.asarray(distances_mm, dtype=np.float64)
    if d.ndim != 1 or d.size < 2:
        raise ValueError(f"distances_mm: expected at least 2 focus distances, got shape {d.shape}")
    if not np.all(d > 0):
        raise ValueError("distances_mm: focus distances must be positive")
    with np.errstate(divide="ignore"):
        return np.where(np.isinf(d), 0.0, 1000.0 / d)


@dataclass
class PeakFit:
    """The focus-curve peak of every pixel.

    Attributes
    ----------
    dpt : float32 H×W, peak position in diopters (continuous between planes).
    depth_mm : float32 H×W, ``1000 / dpt`` (``inf`` at 0 dpt).
    offset_planes : float32 H×W, the peak's offset from the winning plane in local plane
        spacings (towards the far planes positive; |offset| ≤ 0.5 by construction).
    curvature : float32 H×W, ``c = 2·y0 − y− − y+`` of the log responses at unit spacing
        (0 where the fit was not possible: first / last plane, flat curve).
    width_planes : float32 H×W, the fitted Gaussian's sigma in plane spacings (``inf`` where
        not peaked); the focus curve's width.
    spacing_dpt : float32 H×W, the local plane spacing (diopters) at the winner.
    interpolated : bool H×W, where a 3-point fit was made.
    interpolation : str
    """

    dpt: np.ndarray
    depth_mm: np.ndarray
    offset_planes: np.ndarray
    curvature: np.ndarray
    width_planes: np.ndarray
    spacing_dpt: np.ndarray
    interpolated: np.ndarray
    interpolation: str


def _check_state(state: FocusState) -> None:
    if state.best.shape != state.index.shape or state.prev.shape != state.index.shape or state.next.shape != state.index.shape:
        raise ValueError("FocusState: best, index, prev and next must have the same shape")
    if state.n_frames < 2:
        raise ValueError(f"FocusState: needs at least 2 planes, got {state.n_frames}")


def fit_peak(state: FocusState, *, interpolation: str = "gauss") -> PeakFit:
    """Locate the focus-curve peak of every pixel between the planes (diopters).

    Parameters
    ----------
    state : FocusState
        From :meth:`modar.depth.FocusAccumulator.state` (distances increasing).
    interpolation : {"gauss", "parabola", "none"}
        3-point fit through the winner and its neighbours: a Gaussian (parabola through the
        log responses) or a parabola through the responses. "none" keeps the winning plane.

    Returns
    -------
    PeakFit

    Examples
    --------
    A Gaussian focus curve of sigma 0.8 planes centred 0.3 planes beyond plane 2:

    >>> import numpy as np
    >>> from modar.depth import FocusState
    >>> f = lambda k: np.full((1, 1), 100 * np.exp(-((k - 2.3) ** 2) / (2 * 0.8**2)), np.float32)
    >>> dpt = np.array([4.0, 3.0, 2.0, 1.0, 0.5])  # non-uniform beyond plane 3
    >>> s = FocusState(best=f(2), index=np.full((1, 1), 2, np.uint8), prev=f(1), next=f(3),
    ...                composite=None, distances_mm=list(1000 / dpt), scale=1.0, measure="test")
    >>> round(float(fit_peak(s).dpt[0, 0]), 3)
    1.7
    """
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be one of {', '.join(INTERPOLATIONS)}, got {interpolation!r}")
    _check_state(state)
    D = plane_diopters(state.distances_mm).astype(np.float32)
    n = D.size
    idx = state.index.astype(np.intp)
    x0 = D[idx]
    # Local spacing: between the neighbours (one-sided at the ends).
    D_ext = np.concatenate([[2 * D[0] - D[1]], D, [2 * D[-1] - D[-2]]]).astype(np.float32)
    xm, xp = D_ext[idx], D_ext[idx + 2]  # planes index−1 and index+1 (extrapolated at the ends)
    spacing = np.abs(xm - xp) * np.float32(0.5)
    shape = idx.shape
    if interpolation == "none":
        zeros = np.zeros(shape, np.float32)
        return PeakFit(x0, _to_mm(x0), zeros, zeros.copy(), np.full(shape, np.inf, np.float32), spacing,
                       np.zeros(shape, bool), interpolation)
    if interpolation in ("gauss-lsq", "centroid", "hybrid"):
        return _fit_wide(state, D.astype(np.float64), idx, x0, spacing, interpolation)
    inner = (idx > 0) & (idx < n - 1)
    f0 = state.best.astype(np.float32)
    fm = state.prev.astype(np.float32)
    fp = state.next.astype(np.float32)
    if interpolation == "gauss":
        # Responses of 0 (int16 rounding of a flat window) would be −inf: floor them at a tiny
        # fraction of the peak, which makes the fit stay at the winner.
        floor = np.maximum(f0, _TINY) * np.float32(1e-3)
        y0 = np.log(np.maximum(f0, floor))
        ym = np.log(np.maximum(fm, floor))
        yp = np.log(np.maximum(fp, floor))
    else:
        y0, ym, yp = f0, fm, fp
    # Parabola through (xm, ym), (x0, y0), (xp, yp) with any spacing: the derivative is d1 at the
    # first midpoint and d2 at the second; the vertex is where the linear derivative is zero.
    with np.errstate(divide="ignore", invalid="ignore"):
        h1 = x0 - xm
        h2 = xp - x0
        d1 = (y0 - ym) / h1
        d2 = (yp - y0) / h2
        m1 = xm + np.float32(0.5) * h1
        m2 = x0 + np.float32(0.5) * h2
        dd = d2 - d1
        ok = inner & (dd * (m2 - m1) < 0) & np.isfinite(dd)  # concave: a maximum
        mu = np.where(ok, m1 - d1 * (m2 - m1) / dd, x0)
    lo, hi = np.minimum(m1, m2), np.maximum(m1, m2)
    mu = np.clip(mu, lo, hi).astype(np.float32)
    mu = np.where(ok, mu, x0).astype(np.float32)
    # Curvature of y at unit spacing, and the Gaussian width in planes.
    a = np.where(ok, dd / (m2 - m1), 0.0)  # y'' in 1/dpt²
    curv = (-a * spacing * spacing).astype(np.float32)
    if interpolation != "gauss":
        # For the parabola on f the curvature is relative to the peak, to stay unit-free.
        curv = np.where(ok, curv / np.maximum(f0, _TINY), 0.0).astype(np.float32)
    with np.errstate(divide="ignore"):
        width = np.where(curv > 0, 1.0 / np.sqrt(np.maximum(curv, 1e-12)), np.inf).astype(np.float32)
    # Offset from the winner towards the far planes (lower diopters), in local spacings.
    with np.errstate(divide="ignore", invalid="ignore"):
        offset = np.where(spacing > 0, (x0 - mu) / spacing, 0.0).astype(np.float32)
    return PeakFit(mu, _to_mm(mu), offset, curv, width, spacing.astype(np.float32), ok, interpolation)


class _Rows:
    """The per-pixel arrays of a FocusState restricted to rows ``y0:y1`` (views, no copies)."""

    def __init__(self, state: FocusState, y0: int, y1: int) -> None:
        rows = slice(y0, y1)
        self.best, self.prev, self.next = state.best[rows], state.prev[rows], state.next[rows]
        self.more_prev = [a[rows] for a in state.more_prev]
        self.more_next = [a[rows] for a in state.more_next]


#: Pixels per band of the wide fits: a band's dozens of float32 temporaries stay in cache and
#: are reused by the allocator, instead of faulting in fresh full-size arrays (3× faster on 3 MP).
_BAND_PX = 1 << 16


def _evenly_spaced(D: np.ndarray) -> bool:
    """Whether the planes are evenly spaced in diopters (to 1e-4 of the spacing: float32
    diopters of an even sweep differ by ~1e-6)."""
    d = np.diff(D)
    return bool(d.size > 0 and np.all(np.abs(d - d[0]) <= 1e-4 * abs(d[0])) and d[0] != 0)


def _band_fits(state: FocusState, D: np.ndarray, kinds: tuple[str, ...]) -> Callable[[FocusState | _Rows, np.ndarray], dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    """The per-band fitter: :func:`_wide_offsets_uniform` for evenly spaced planes, else
    :func:`_wide_offsets_band`."""
    if _evenly_spaced(D):
        n = D.size
        return lambda st, ix: _wide_offsets_uniform(st, n, ix, kinds)
    return lambda st, ix: _wide_offsets_band(st, D, ix, kinds)


def _wide_offsets_band(state: FocusState | _Rows, D: np.ndarray, idx: np.ndarray, kinds: tuple[str, ...]) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Peak offsets (local plane spacings, towards far planes positive) of the wide fits over
    the winner and every kept neighbour — 2K+1 samples, as many on each side — in one pass.

    Returns ``{kind: (offset, ok, curvature)}`` for ``kind`` in "gauss-lsq" / "centroid".
    """
    n = D.size
    K = 1 + len(state.more_prev)
    shape = idx.shape
    f0 = state.best.astype(np.float32)
    inv0 = np.float32(1.0) / np.maximum(f0, _TINY)
    # Symmetric support: near the first and last planes the fit uses as many samples on each
    # side (a one-sided window would pull the peak towards the middle of the sweep).
    reach = np.minimum(np.minimum(idx, n - 1 - idx), K)
    # Sample positions in local spacings from a per-plane table (exact for any spacing).
    Dext = np.concatenate([[2 * D[0] - D[1]], D, [2 * D[-1] - D[-2]]]).astype(np.float64)
    sp_tab = np.maximum(np.abs(Dext[2:] - Dext[:-2]) * 0.5, 1e-12)
    samples = []
    for j in range(-K, K + 1):
        f = f0 if j == 0 else _sample(state, j).astype(np.float32)
        x_tab = ((D - D[np.clip(np.arange(n) + j, 0, n - 1)]) / sp_tab).astype(np.float32)
        present = abs(j) <= reach
        samples.append((x_tab[idx], f, present))
    out: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    if "centroid" in kinds:
        fmin = np.full(shape, np.inf, np.float32)
        for _, f, pr in samples:
            np.minimum(fmin, np.where(pr, f, np.inf), out=fmin)
        num = np.zeros(shape, np.float32)
        den = np.zeros(shape, np.float32)
        for x, f, pr in samples:
            w = np.where(pr, f - fmin, np.float32(0.0))
            num += w * x
            den += w
        ok = den > 0
        off = np.where(ok, num / np.maximum(den, _TINY), 0.0).astype(np.float32)
        out["centroid"] = (off, ok, _curv3(samples[K - 1][1], f0, samples[K + 1][1]))
    if "gauss-lsq" in kinds:
        # Weighted least squares of ln f = a + b·x + c·x² with weights (f/f0)² (Caruana's
        # weighting: the tails, where the log amplifies noise, count less). float32 sums,
        # the 3×3 solve (Cramer's rule) in float64.
        S = [np.zeros(shape, np.float32) for _ in range(5)]
        T = [np.zeros(shape, np.float32) for _ in range(3)]
        count = np.zeros(shape, np.int16)
        for x, f, pr in samples:
            r = f * inv0
            use = pr & (f > 0)
            w = np.where(use, r * r, np.float32(0.0))
            y = np.log(np.maximum(r, np.float32(1e-3)))
            wx = w * x
            wx2 = wx * x
            S[0] += w
            S[1] += wx
            S[2] += wx2
            S[3] += wx2 * x
            S[4] += wx2 * x * x
            T[0] += w * y
            T[1] += wx * y
            T[2] += wx2 * y
            count += use
        a11, a12, a13, a23, a33 = (v.astype(np.float64) for v in (S[0], S[1], S[2], S[3], S[4]))
        a22 = a13
        t0, t1, t2 = (v.astype(np.float64) for v in T)
        det = a11 * (a22 * a33 - a23 * a23) - a12 * (a12 * a33 - a23 * a13) + a13 * (a12 * a23 - a22 * a13)
        with np.errstate(divide="ignore", invalid="ignore"):
            db = a11 * (t1 * a33 - a23 * t2) - t0 * (a12 * a33 - a23 * a13) + a13 * (a12 * t2 - t1 * a13)
            dc = a11 * (a22 * t2 - t1 * a23) - a12 * (a12 * t2 - t1 * a13) + t0 * (a12 * a23 - a22 * a13)
            b, c = db / det, dc / det
            ok = (count >= 3) & np.isfinite(b) & np.isfinite(c) & (c < 0) & (np.abs(det) > 1e-12)
            off = np.where(ok, -b / (2 * c), 0.0).astype(np.float32)
        out["gauss-lsq"] = (off, ok, np.where(ok, -2.0 * c, 0.0).astype(np.float32))
    for k, (off, ok, c3) in out.items():
        out[k] = (np.clip(off, -float(K), float(K)).astype(np.float32), ok, c3)
    return out


def _wide_offsets_uniform(state: FocusState | _Rows, n: int, idx: np.ndarray, kinds: tuple[str, ...]) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """:func:`_wide_offsets_band` for planes evenly spaced in diopters, where sample ``j`` sits
    at ``x = j`` local spacings for every pixel: no per-pixel positions, each sample is paired
    with its mirror ``−j`` (present together), and the least-squares sums are taken at
    ``x / K`` (values in [−1, 1] keep the 3×3 solve well conditioned in float32). Same results
    as the general path to ~1e-4 plane spacings, about twice as fast."""
    K = 1 + len(state.more_prev)
    shape = idx.shape
    f32 = np.float32
    f0 = state.best.astype(f32)
    reach = np.minimum(np.minimum(idx, n - 1 - idx), K)
    partial = bool((reach < K).any())
    pairs = []
    for j in range(1, K + 1):
        a, b = (state.next, state.prev) if j == 1 else (state.more_next[j - 2], state.more_prev[j - 2])
        fa, fb = a.astype(f32), b.astype(f32)
        if partial:
            # A pixel whose reach is below j has neither sample (zero weight in both fits).
            pres = (reach >= j).astype(f32)
            fa *= pres
            fb *= pres
            pairs.append((j, fa, fb, pres))
        else:
            pairs.append((j, fa, fb, None))
    out: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    tmp = np.empty(shape, f32)
    if "centroid" in kinds:
        # Σ x·(f − min) over the samples: the minimum cancels between mirror samples.
        fmin = f0.copy()
        tot = f0.copy()
        cnt = np.ones(shape, f32)
        num = np.zeros(shape, f32)
        big = f32(np.inf)
        for j, fa, fb, pres in pairs:
            np.minimum(fa, fb, out=tmp)
            if pres is not None:
                tmp[pres == 0] = big
                cnt += f32(2.0) * pres
            else:
                cnt += f32(2.0)
            np.minimum(fmin, tmp, out=fmin)
            tot += fa
            tot += fb
            np.subtract(fa, fb, out=tmp)
            tmp *= f32(j)
            num += tmp
        cnt *= fmin
        tot -= cnt
        ok = tot > 0
        np.maximum(tot, _TINY, out=tot)
        np.divide(num, tot, out=num)
        num[~ok] = 0.0
        out["centroid"] = (num, ok, _curv3(state.prev.astype(f32), f0, state.next.astype(f32)))
    if "gauss-lsq" in kinds:
        # Weighted least squares of ln r = a + b·u + c·u² (u = x/K, r = f/f0, weights r²).
        inv0 = f32(1.0) / np.maximum(f0, _TINY)
        S0 = np.ones(shape, f32)
        S1, S2, S3, S4, T0, T1, T2 = (np.zeros(shape, f32) for _ in range(7))
        count = (f0 > 0).astype(f32)
        w2 = [np.empty(shape, f32) for _ in range(2)]
        wy2 = [np.empty(shape, f32) for _ in range(2)]
        p, m = np.empty(shape, f32), np.empty(shape, f32)
        for j, fa, fb, _ in pairs:
            for f, w, wy in ((fa, w2[0], wy2[0]), (fb, w2[1], wy2[1])):
                np.multiply(f, inv0, out=tmp)  # r (0 where absent)
                count += tmp > 0
                np.multiply(tmp, tmp, out=w)
                np.maximum(tmp, f32(1e-3), out=tmp)
                np.log(tmp, out=tmp)
                np.multiply(w, tmp, out=wy)
            u = f32(j / K)
            u2 = u * u
            np.add(w2[0], w2[1], out=p)
            np.subtract(w2[0], w2[1], out=m)
            S0 += p
            S1 += u * m
            S2 += u2 * p
            S3 += (u * u2) * m
            S4 += (u2 * u2) * p
            np.add(wy2[0], wy2[1], out=p)
            np.subtract(wy2[0], wy2[1], out=m)
            T0 += p
            T1 += u * m
            T2 += u2 * p
        # Cramer's rule; det cancels in the vertex −b/(2c) = −db/(2·dc).
        m22 = S2 * S4 - S3 * S3
        m12 = S1 * S4 - S3 * S2
        m11 = S1 * S3 - S2 * S2
        det = S0 * m22 - S1 * m12 + S2 * m11
        db = S0 * (T1 * S4 - S3 * T2) - T0 * m12 + S2 * (S1 * T2 - T1 * S2)
        dc = S0 * (S2 * T2 - T1 * S3) - S1 * (S1 * T2 - T1 * S2) + T0 * m11
        with np.errstate(divide="ignore", invalid="ignore"):
            ok = (count >= 3) & (det > f32(1e-6) * S0 * S0 * S0) & (dc < 0)
            off = np.where(ok, f32(-0.5 * K) * db / dc, f32(0.0)).astype(f32)
            c3 = np.where(ok, f32(-2.0 / (K * K)) * dc / det, f32(0.0)).astype(f32)
        out["gauss-lsq"] = (off, ok, c3)
    for k, (off, ok, c3) in out.items():
        out[k] = (np.clip(off, -float(K), float(K)).astype(f32), ok, c3)
    return out


def _peak_into(out: PeakFit, rows: slice, x0: np.ndarray, spacing: np.ndarray, off: np.ndarray, ok: np.ndarray,
               c3: np.ndarray) -> None:
    """Write one band's peak (position, depth, curvature, width) into ``out``'s arrays."""
    mu = x0 - off * spacing
    out.dpt[rows] = mu
    out.depth_mm[rows] = _to_mm(mu)
    out.offset_planes[rows] = off
    curv = np.maximum(c3, np.float32(0.0))
    out.curvature[rows] = curv
    with np.errstate(divide="ignore"):
        out.width_planes[rows] = np.where(curv > 0, np.float32(1.0) / np.sqrt(np.maximum(curv, np.float32(1e-12))), np.float32(np.inf))
    out.interpolated[rows] = ok


def _fit_wide(state: FocusState, D: np.ndarray, idx: np.ndarray, x0: np.ndarray, spacing: np.ndarray, kind: str) -> PeakFit:
    """Peak fits over the winner and every kept neighbour (2K+1 samples, fewer at the ends),
    band by band of rows: each band's dozens of float32 temporaries stay in cache (see
    :data:`_BAND_PX`) and its results go straight into the full-size arrays."""
    shape = idx.shape
    out = PeakFit(*(np.empty(shape, np.float32) for _ in range(5)), spacing.astype(np.float32),
                  np.empty(shape, bool), kind)
    # The least-squares Gaussian over-shoots away from the planes where the curve is flatter
    # than a Gaussian, the centroid is pulled towards them: their mean cancels most of both
    # biases (measured on the benchmark scenes, see RESULTS-accuracy.md). With one sample on
    # each side the centroid above their minimum is degenerate (the minimum gets no weight):
    # there the least-squares Gaussian alone.
    kinds = ("gauss-lsq", "centroid") if kind == "hybrid" else (kind,)
    fits = _band_fits(state, D, kinds)
    n = D.size
    h, w = shape
    step = max(1, _BAND_PX // max(1, w))
    for y in range(0, h, step):
        rows = slice(y, min(h, y + step))
        ix = idx[rows]
        f = fits(state if h <= step else _Rows(state, y, y + step), ix)
        if kind == "hybrid":
            (oa, ka, ca), (ob, kb, _) = f["gauss-lsq"], f["centroid"]
            both = ka & kb & (np.minimum(ix, n - 1 - ix) >= 2)
            off = np.where(both, np.float32(0.5) * (oa + ob), np.where(ka, oa, ob))
            ok, c3 = ka | kb, ca
        else:
            off, ok, c3 = f[kind]
        _peak_into(out, rows, x0[rows], out.spacing_dpt[rows], off, ok, c3)
    _fit_ends(state, D, idx, out)
    return out


def _sample(state: FocusState | _Rows, j: int) -> np.ndarray:
    """The kept response ``j`` planes from the winner (−K…K)."""
    if j == 0:
        return state.best
    if abs(j) == 1:
        return state.prev if j < 0 else state.next
    return (state.more_prev if j < 0 else state.more_next)[abs(j) - 2]


def _log_samples(state: FocusState, flat: np.ndarray, offsets: range | list[int]) -> np.ndarray:
    """``ln(f_j / f_0)`` for each ``j`` of ``offsets`` (planes from the winner, within ±K) at the
    flat pixel indices ``flat``: len(offsets)×P float32."""
    f0 = np.maximum(state.best.ravel()[flat].astype(np.float32), _TINY)
    out = np.empty((len(offsets), flat.size), np.float32)
    for row, j in enumerate(offsets):
        f = _sample(state, j).ravel()[flat].astype(np.float32)
        out[row] = np.log(np.maximum(f, f0 * np.float32(1e-3)) / f0)
    return out


def end_template(logs: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The sweep's focus curve, learnt from pixels with full support.

    Parameters
    ----------
    logs : (2K+1)×P array
        ``ln(f_j / f_0)`` of each pixel's samples j = −K…K about its winner.
    offsets : P array
        Each pixel's fitted peak, in plane spacings from its winner.

    Returns
    -------
    (x, T) : arrays
        ``T(x)``: the mean log response at ``x`` plane spacings from the peak (bins of
        0.1), made non-increasing in ``x`` and 0 at the peak. Measure, window, optics and plane
        spacing all shape the curve (a point-sampled disk blur is flat-topped, diffraction
        rounds it); learning it from the sweep itself needs none of them.

    Examples
    --------
    Gaussian curves of sigma 1.5 planes, peaks anywhere within half a plane of the winner:

    >>> import numpy as np
    >>> p = np.linspace(-0.5, 0.5, 1000)
    >>> j = np.arange(-3, 4)[:, None]
    >>> x, T = end_template(-((j - p) ** 2 - p**2) / (2 * 1.5**2), p)
    >>> round(float(np.interp(1.5, x, T)), 1)  # −1/2 at one sigma
    -0.5
    """
    K = (logs.shape[0] - 1) // 2
    d = np.abs(np.arange(-K, K + 1, dtype=np.float32)[:, None] - offsets[None, :].astype(np.float32)).ravel()
    # The samples are relative to the winner, not the peak: at the peak the curve is T(0) higher
    # than at the winner, a constant the fit's free level absorbs — only the shape matters.
    nb = int(math.ceil((K + 1) / _TEMPLATE_BIN)) + 1
    b = np.minimum((d / _TEMPLATE_BIN).astype(np.intp), nb - 1)
    cnt = np.bincount(b, minlength=nb)
    tot = np.bincount(b, weights=logs.ravel().astype(np.float64), minlength=nb)
    x = (np.arange(nb) + 0.5) * _TEMPLATE_BIN
    good = cnt >= 30
    if good.sum() < 2:
        raise ValueError("end_template: too few samples to learn the focus curve")
    T = np.interp(x, x[good], tot[good] / cnt[good])
    T = np.minimum.accumulate(T)
    return x, T - T[0]


def _fit_ends(state: FocusState, D: np.ndarray, idx: np.ndarray, out: PeakFit) -> None:
    """Peaks of the pixels that the symmetric wide fits leave without support, in place.

    At the first and last planes the symmetric support is the winner alone (the fit stays on
    the winning plane: ±0.5 spacing, up to 1.5 where a flat top lets the end plane win by
    noise); one plane in it is three samples, whose fit on a flat-topped curve can run off its
    winner. There, the samples towards the middle of the sweep are matched (weighted least
    squares, weights ``(f/f0)²`` as the wide fit's) against :func:`end_template` shifted by each
    of :data:`END_TEMPLATE_SHIFTS` and widened by each of :data:`END_TEMPLATE_SCALES` (with
    :data:`END_WIDTH_PRIOR` against widths far from the template's), with a free level; the
    best match wins, its shift refined to 0.1 plane. The template needs ≥ 500 pixels with full
    support and K ≥ 2 neighbours; otherwise nothing changes. Measured on the benchmark's
    textured scenes (seeds 0 and 1, dense map, away from depth steps): the error of the pixels
    won by an end plane drops from 0.36 to 0.16 plane spacings (disk renderer) and from 0.15 to
    0.10 (optical), one plane in from 0.24 to 0.18 (disk); over all pixels textured 0.114 →
    0.101, edges 0.476 → 0.414. Costs ~27 ms at 728×544 when a sixth of the pixels sit at an
    end plane, ~75 ms at 1456×1088 (sharing one fit within 2×2 blocks: 0.0998 → 0.0999).
    """
    n = D.size
    K = 1 + len(state.more_prev)
    if K < 2 or n < 3:
        return
    ix = state.index  # uint8: cheaper masks than on the intp copy
    runoff = np.abs(out.offset_planes) > np.float32(END_RUNOFF_PLANES)
    target = (ix == 0) | (ix == n - 1) | (((ix == 1) | (ix == n - 2)) & runoff)
    calib = (ix >= K) & (ix <= n - 1 - K) & out.interpolated
    n_cal = int(np.count_nonzero(calib))
    if n_cal < 500 or not target.any():
        return
    # The template from the better-contrasted half of the fully supported pixels (a regular
    # subsample: the curve's mean shape needs tens of thousands of samples, not millions).
    flat = np.flatnonzero(calib.ravel())
    flat = flat[:: max(1, flat.size // (2 * _TEMPLATE_PIXELS))]
    logs = _log_samples(state, flat, range(-K, K + 1))
    drop = -logs.min(axis=0)
    keep = drop >= np.partition(drop, drop.size // 2)[drop.size // 2]
    flat, logs = flat[keep], logs[:, keep]
    step = max(1, flat.size // _TEMPLATE_PIXELS)
    try:
        x, T = end_template(logs[:, ::step], out.offset_planes.ravel()[flat[::step]])
    except ValueError:  # offsets so odd that no bin has samples enough: leave the ends alone
        return
    # Samples oriented towards the middle of the sweep: j = −1 (beyond the end plane: absent
    # there, the one outer sample of a pixel one plane in) … K.
    js = np.arange(-1, K + 1)
    shifts = np.asarray(END_TEMPLATE_SHIFTS)
    G = shifts.size
    # The template at every sample for every (width, shift): (S·G)×J. Beyond its learnt range it
    # keeps falling (by one e-fold), so a sample far from the peak never fits as if at the top.
    tab = np.stack([np.interp(np.abs(js - g) / sc, x, T, right=T[-1] - 1.0)
                    for sc in END_TEMPLATE_SCALES for g in shifts]).astype(np.float32)
    # Coarse pass on every other shift, then the two shifts either side of the best one.
    coarse = np.flatnonzero(np.arange(tab.shape[0]) % G % 2 == 0)
    tab_c = tab[coarse]
    pen = np.repeat(np.log2(np.asarray(END_TEMPLATE_SCALES)) ** 2, G).astype(np.float32)  # octaves²
    tab_both = np.concatenate([tab_c * tab_c, tab_c, pen[coarse][:, None]], axis=1)  # M×(2J+1)
    tab_t = np.ascontiguousarray(tab.T)  # J×(S·G)
    Dext = np.concatenate([[2 * D[0] - D[1]], D, [2 * D[-1] - D[-2]]])
    dpt_floor = 0.5 * float(D.min())  # 0 when a plane is at infinity: that plane's own depth
    # The windowed responses change little from one pixel to the next (the window is several
    # pixels wide, the measure aggregated on a coarser grid): a target pixel whose 2×2 block's
    # first pixel (even row, even column) is a target with the same winner takes that pixel's
    # peak — the fit runs on a quarter of the targets where the depth is smooth.
    h, w = ix.shape
    anchor_t, anchor_i = target[::2, ::2], ix[::2, ::2]
    follows = []
    fit_here = target.copy()
    for py, px in ((0, 1), (1, 0), (1, 1)):
        sub_t = target[py::2, px::2]
        hh, ww = sub_t.shape
        f = sub_t & anchor_t[:hh, :ww] & (ix[py::2, px::2] == anchor_i[:hh, :ww])
        fit_here[py::2, px::2] &= ~f
        follows.append((py, px, f))
    tflat = np.flatnonzero(fit_here.ravel())
    for b0 in range(0, tflat.size, _END_BLOCK):
        tf = tflat[b0:b0 + _END_BLOCK]
        i0 = idx.ravel()[tf]
        inward = i0 < n - 1 - i0
        sgn = np.where(inward, 1, -1)
        Y = np.empty((js.size, tf.size), np.float32)
        Y[:, inward] = _log_samples(state, tf[inward], list(js))
        Y[:, ~inward] = _log_samples(state, tf[~inward], list(-js))
        plane = i0[None, :] + sgn[None, :] * js[:, None]
        avail = (plane >= 0) & (plane <= n - 1)
        # Weighted least squares with a free level: with weights w normalised to sum 1 and
        # z = w·(y − ȳ), Σw(y − ȳ − t + t̄)² = Σwt² − (Σwt)² − 2·Σzt + const.
        W = np.where(avail, np.exp(np.float32(2.0) * Y), np.float32(0.0))
        W /= np.maximum(W.sum(axis=0), _TINY)
        Y[~avail] = 0.0
        Z2 = W * (Y - (W * Y).sum(axis=0))
        Z2 *= np.float32(-2.0)
        # The width prior is END_WIDTH_PRIOR · Σw(y − ȳ)² per octave²: one more row of the
        # product (data) and column (table). Pixels × candidates for the search (numpy's argmin
        # is fastest along contiguous rows), samples × pixels for the refinement's sums.
        prior = np.float32(END_WIDTH_PRIOR) * (Z2 * Y).sum(axis=0) * np.float32(-0.5)
        m1 = W.T @ tab_c.T
        np.square(m1, out=m1)
        cost = np.concatenate([W, Z2, prior[None, :]], axis=0).T @ tab_both.T
        cost -= m1
        k = np.argmin(cost, axis=1)
        best_cost = np.take_along_axis(cost, k[:, None], axis=1)[:, 0]
        best = coarse[k]
        gi = best % G
        for d in (-1, 1):
            ok = (gi + d >= 0) & (gi + d < G)
            cand = np.where(ok, best + d, best)
            t = tab_t[:, cand]
            wt = W * t
            s1 = wt.sum(axis=0)
            wt *= t
            wt += Z2 * t
            c = wt.sum(axis=0) - s1 * s1 + prior * pen[cand]
            better = ok & (c < best_cost)
            best = np.where(better, cand, best)
            best_cost = np.where(better, c, best_cost)
        pc = i0 + sgn * shifts[best % G]
        dpt = np.interp(pc, np.arange(-1, n + 1, dtype=np.float64), Dext)
        # Half a spacing beyond a plane near infinity would cross 0 dpt: stop half-way there.
        dpt = np.maximum(dpt, dpt_floor).astype(np.float32)
        yy, xx = np.unravel_index(tf, idx.shape)
        out.dpt[yy, xx] = dpt
        out.depth_mm[yy, xx] = _to_mm(dpt)
        # As fit_peak's: from the winner towards the far planes, in local spacings.
        sp = out.spacing_dpt[yy, xx]
        out.offset_planes[yy, xx] = np.where(sp > 0, (D[i0] - dpt) / np.maximum(sp, _TINY), 0.0).astype(np.float32)
        out.interpolated[yy, xx] = True
    for py, px, f in follows:
        hh, ww = f.shape
        for a in (out.dpt, out.depth_mm, out.offset_planes, out.interpolated):
            np.copyto(a[py::2, px::2], a[::2, ::2][:hh, :ww], where=f)


def _curv3(fm: np.ndarray, f0: np.ndarray, fp: np.ndarray) -> np.ndarray:
    floor = np.maximum(f0, _TINY) * np.float32(1e-3)
    y0, ym, yp = (np.log(np.maximum(v, floor)) for v in (f0, fm, fp))
    return np.maximum(2 * y0 - ym - yp, 0.0).astype(np.float32)


def _to_mm(dpt: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.where(dpt > 0, np.float32(1000.0) / np.maximum(dpt, _TINY), np.inf).astype(np.float32)


def _floor(state: FocusState) -> np.ndarray:
    """Mean response away from the peak (the winner and its neighbours left out)."""
    if state.sum is None:
        raise ValueError("reliability 'floor' needs the running sum: FocusAccumulator(stats=True)")
    n = state.n_frames
    idx = state.index
    k = 1 + (idx > 0).astype(np.float32) + (idx < n - 1).astype(np.float32)
    rest = state.sum - state.best.astype(np.float32) - state.prev.astype(np.float32) - state.next.astype(np.float32)
    count = np.float32(n) - k
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = np.where(count > 0, np.maximum(rest, 0.0) / np.maximum(count, 1.0), 0.0)
    return mean.astype(np.float32)


def shoulder(state: FocusState) -> np.ndarray:
    """How high the winner's neighbours stand on its peak: ``(n̄ − m) / (f0 − m)`` with ``f0``
    the winning response, ``n̄`` the mean of its two neighbours (the one there is at the first
    and last planes) and ``m`` the curve's mean away from the peak (as the "floor" reliability).

    Defocus changes the image smoothly, so a focus peak is smooth: on the benchmark's sweeps the
    winners' neighbours stand at 0.6–1 of the peak above the floor. Where the texture is too
    faint for the measure, every frame looks alike but for sensor noise, the winner is a noise
    spike and its neighbours are at the floor (around 0, often below). The "floor" reliability
    cannot tell the two apart when the curves are broad (a faint, noisy curve and a broad real
    one have the same peak-to-mean ratio); this can. Needs ``FocusAccumulator(stats=True)``.
    """
    n = state.n_frames
    idx = state.index
    f0 = state.best.astype(np.float32)
    fm, fp = state.prev.astype(np.float32), state.next.astype(np.float32)
    nb = fm + fp
    nb *= np.float32(0.5)
    first, last = idx == 0, idx == n - 1  # one neighbour only
    nb[first] = fp[first]
    nb[last] = fm[last]
    m = _floor(state)
    nb -= m
    f0 -= m
    np.maximum(f0, _TINY, out=f0)
    nb /= f0
    return nb


def _subsample(a: np.ndarray) -> np.ndarray:
    """A regular subsample of ~64k pixels of an H×W map: a robust statistic (a median, a
    percentile) does not need them all."""
    k = max(1, int(math.sqrt(a.size / 65536.0)))
    return a[::k, ::k]


def shoulder_reference(sh: np.ndarray, rel_db: np.ndarray) -> float:
    """The sweep's typical :func:`shoulder`: its median over the most reliable tenth of the
    pixels (how broad the focus curves are depends on the plane spacing, the optics and the
    texture, so a threshold on it is set relative to this). NaN when nothing is finite."""
    sh, rel_db = _subsample(sh), _subsample(rel_db)
    fin = np.isfinite(rel_db) & np.isfinite(sh)
    if not fin.any():
        return float("nan")
    r = rel_db[fin]
    top = r >= np.percentile(r, 90)
    return float(np.median(sh[fin][top]))


#: Smallest sensor-noise estimate (gray levels): the quantisation noise of 8-bit frames (1/√12),
#: so noise-free renders do not make every curve look far above the noise.
MIN_NOISE_SIGMA = 0.3
#: Smallest factor :func:`noise_scale` lowers the reliability threshold by.
MIN_NOISE_SCALE = 0.25


def noise_sigma(image: np.ndarray) -> float:
    """The sensor noise of an image, gray levels (one sigma): Immerkær's (1996) estimator — the
    image convolved with the difference of two 3×3 Laplacians, which cancels any locally linear
    signal, so what is left is mostly noise (6σ for white noise) — with the median of its
    absolute value (robust to the texture edges that leak through; ×1/0.6745 for a Gaussian).

    On a textured image the estimate is high (texture leaks through), which only makes
    :func:`noise_scale` more cautious. At least :data:`MIN_NOISE_SIGMA`.
    """
    from .focus import to_gray

    g = to_gray(np.asarray(image))
    if g.ndim != 2 or min(g.shape) < 3:
        raise ValueError(f"noise_sigma needs an image of at least 3×3 pixels, got shape {np.asarray(image).shape}")
    kernel = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    r = cv2.filter2D(g.astype(np.float32, copy=False), -1, kernel, borderType=cv2.BORDER_REFLECT)[1:-1, 1:-1]
    a = np.abs(_subsample(r))
    a = a[np.isfinite(a)]  # a NaN or inf pixel (a float composite) spoils only its neighbours
    sigma = float(np.median(a)) / (0.6745 * 6.0) if a.size else 0.0
    return max(sigma, MIN_NOISE_SIGMA)


def noise_response(measure: Callable[[np.ndarray], np.ndarray], sigma: float, *, size: int = 128) -> float:
    """What ``measure`` answers to white Gaussian noise of ``sigma`` gray levels on a mid-gray
    uint8 frame (the median over the frame's interior, away from the window's border) — the
    response a textureless pixel has in every frame. Deterministic (a fixed seed)."""
    if not np.isfinite(sigma) or sigma < 0:
        raise ValueError(f"sigma must be a finite number ≥ 0, got {sigma!r}")
    rng = np.random.default_rng(12345)
    frame = np.clip(np.rint(128.0 + sigma * rng.standard_normal((size, size))), 0, 255).astype(np.uint8)
    resp = np.asarray(measure(frame), dtype=np.float32)
    m = size // 4
    return float(np.median(resp[m:-m, m:-m]))


def noise_scale(state: FocusState, noise_resp: float, factor: float) -> np.ndarray:
    """How much of the "floor" reliability threshold each pixel needs: ``min(1, factor·N/floor)``
    with ``N`` the measure's response to the sensor noise alone (:func:`noise_response`) and
    ``floor`` the curve's mean away from its peak; at least :data:`MIN_NOISE_SCALE`; all 1 where
    ``N`` is not positive.

    The threshold is there for the noise: on a curve of noise alone the peak-to-floor ratio is the
    largest of the frames' random excursions, and it takes ~1.5 dB to be above them. Where the
    texture's own response is far above the noise's, the frames' excursions are smaller in
    proportion (the noise enters the measure through its cross term with the texture's gradient):
    the curve is smooth even when it is broad — a texture whose contrast lies in coarse detail,
    whose response falls slowly with defocus — and a low peak-to-floor ratio is no sign of an
    unreliable peak there.
    """
    fl = _floor(state)
    if not (np.isfinite(noise_resp) and noise_resp > 0):
        # A measure blind to this noise (an unwindowed LoG quantised to 0) says nothing about it.
        return np.ones(fl.shape, np.float32)
    s = np.float32(factor * noise_resp) / np.maximum(fl, _TINY)
    np.clip(s, MIN_NOISE_SCALE, 1.0, out=s)
    return s.astype(np.float32, copy=False)


def near_clipped(image: np.ndarray, radius_px: int) -> np.ndarray:
    """Pixels within ``radius_px`` (a square) of a clipped one: any channel at 98 % of its range
    or more (250 of 255 in 8 bits; float images in [0, 1]). Bool H×W."""
    img = np.asarray(image)
    top = img.max(axis=2) if img.ndim == 3 else img
    full = 255.0 if img.dtype == np.uint8 else (65535.0 if img.dtype == np.uint16 else 1.0)
    limit = math.ceil(0.98 * full) if top.dtype.kind in "ui" else 0.98 * full
    clipped = (top >= limit).view(np.uint8)
    r = max(0, int(radius_px))
    if r == 0 or not clipped.any():
        return clipped.view(bool)
    return cv2.dilate(clipped, np.ones((2 * r + 1, 2 * r + 1), np.uint8)).view(bool)


def reliability_db(state: FocusState, *, kind: str = "floor") -> np.ndarray:
    """How well each pixel's focus curve is peaked, in dB (``20·log10`` of an amplitude ratio).

    Parameters
    ----------
    state : FocusState
    kind : {"floor", "second", "neighbour", "none"}
        See the module docstring. "none" returns +inf everywhere (every pixel reliable).

    Returns
    -------
    float32 H×W
        Larger is more reliable; about 0 dB for a flat curve; +inf for a clean peak over a
        zero floor.
    """
    if kind not in RELIABILITIES:
        raise ValueError(f"reliability must be one of {', '.join(RELIABILITIES)}, got {kind!r}")
    best = state.best.astype(np.float32)
    if kind == "none":
        return np.full(best.shape, np.inf, np.float32)
    if kind == "floor":
        ref = _floor(state)
    elif kind == "contrast":
        if state.min is None:
            raise ValueError("reliability 'contrast' needs the running minimum: FocusAccumulator(stats=True)")
        ref = state.min.astype(np.float32)
    elif kind == "second":
        if state.second is None:
            raise ValueError("reliability 'second' needs the second peak: FocusAccumulator(stats=True)")
        ref = state.second.astype(np.float32)
    else:
        ref = np.maximum(state.prev.astype(np.float32), state.next.astype(np.float32))
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.float32(20.0) * np.log10(np.maximum(best, _TINY) / np.maximum(ref, _TINY * 1e-3))
    r[best <= 0] = 0.0
    return r.astype(np.float32)


def uncertainty_mm(fit: PeakFit, rel_db: np.ndarray | None = None, *, model_error_planes: float = MODEL_ERROR_PLANES) -> np.ndarray:
    """One-sigma uncertainty of each pixel's depth, mm (see the module docstring).

    Parameters
    ----------
    fit : PeakFit
    rel_db : float32 H×W, optional
        Reliability in dB from :func:`reliability_db` ("floor" is the one the noise model
        assumes); without it the relative noise is taken as 10 % of the peak.
    model_error_planes : float
        Floor for the fit's own error, in plane spacings.

    Returns
    -------
    float32 H×W, mm (``inf`` where the depth is at infinity).
    """
    spacing = fit.spacing_dpt.astype(np.float32)
    if rel_db is None:
        sigma_y = np.full(spacing.shape, 0.1, np.float32)
    else:
        sigma_y = np.power(np.float32(10.0), -np.clip(rel_db, 0.0, 80.0) / np.float32(20.0)).astype(np.float32)
    quant = spacing / np.float32(math.sqrt(12.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        noise = spacing * sigma_y / (np.float32(math.sqrt(2.0)) * np.maximum(fit.curvature, np.float32(1e-3)))
    sigma_dpt = np.float32(UNCERTAINTY_CALIBRATION) * np.sqrt(noise * noise + (np.float32(model_error_planes) * spacing) ** 2)
    # The fit cannot be worse than not fitting at all.
    sigma_dpt = np.where(fit.interpolated, np.minimum(sigma_dpt, quant), quant)
    z = fit.depth_mm
    return (sigma_dpt * z * z / np.float32(1000.0)).astype(np.float32)
