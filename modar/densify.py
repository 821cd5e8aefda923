"""Denoising and densification of a sparse depth map, guided by the all-in-focus image.

Two steps, both on a value map (MODAR uses diopters: a plane is affine in inverse depth, and
the focus measurements are evenly spaced in diopters) with a per-pixel confidence:

1. *outlier removal* — :func:`despeckle` (``cv2.filterSpeckles``: small connected blobs that
   disagree with their surroundings by more than ``max_diff``) and :func:`median_outliers`
   (pixels that disagree with the median of their reliable neighbours) set the confidence of
   isolated wrong pixels to zero;
2. *edge-aware, confidence-weighted filling* — every pixel gets a value, propagated from the
   reliable ones along the image, stopping at the composite's edges:

   ``"fgs"``     fast global smoother (Min et al. 2014): the weighted-least-squares smoother
                 ``(I + λ·L_w) u = f`` split into 1-D tridiagonal solves along rows and columns,
                 applied to ``c·f`` and ``c`` and divided (normalised convolution), two
                 iterations with decreasing λ. Fills holes of any size; O(H·W) per pass.
                 The solver's factorisation depends on the guide only: with a ``cache`` a
                 re-fill after a threshold change costs the two substitutions per line.
   ``"guided"``  confidence-weighted guided filter (He et al. 2013; the window's regression is
                 weighted by the confidence), coarse to fine over an image pyramid so holes
                 larger than the window are filled. Box filters only.
   ``"pushpull"``  not edge-aware: confidence-weighted pyramid down/up sampling (the fallback
                 for what the others leave empty, and the baseline).
   ``"none"``    keep the sparse map.

   With ``detrend=True`` the fill works on the residual from the confidence-weighted best plane
   (:func:`affine_trend`): in diopters a slanted scene plane is a plane in the image, so holes
   in it are extrapolated along its slope instead of flattened.

Chosen by measurement (benchmark scenes, 156 stacks; dense MAE in plane spacings over all of
them / over the low-texture scenes, where most pixels are filled): FGS 0.297 / 0.619, guided
0.299 / 0.562, push-pull is worst (0.755 with a stricter threshold), FGS + detrend 0.311 vs
0.321 on the nominal/high-noise half — FGS with detrending is the default: it never loses to
the others by more than noise, keeps occlusion edges best (0.63 vs 0.73 for the guided filter)
and runs in ~60 ms at 728×544 on one core. Timings are in ``tests/benchmarks/RESULTS-accuracy.md``.

Then made cheap (240 stacks of the textured / edges / low-texture groups; dense MAE in plane
spacings): two FGS iterations instead of three, 0.1244 / 0.621 / 0.559 vs 0.1244 / 0.622 / 0.560;
filling at half resolution (``downscale=2``), 0.1232 / 0.629 / 0.554; the factorisation cached
per guide; lines of ≥ 96 samples solved by a partitioned solver. Re-filling the demo after a
threshold change: 60 ms → ~8 ms on one core. ``depth_edges`` makes the smoother stop at steps of
the measured depth too (the composite shows none where one textured surface stands before
another): edges 0.629 → 0.548, textured 0.1232 → 0.1198 planes (``sigma_depth`` 1; the default
method uses 2, which costs the demo room less). Interpolating the half-resolution result back
with each measured pixel's taps weighted by their closeness to its own value (``sigma_data``,
joint bilateral upsampling) keeps the measured steps as sharp as at full resolution: textured /
edges 0.1008 / 0.414 → 0.0998 / 0.397 on seeds 0–1, 0.1231 / 0.444 → 0.1222 / 0.426 on the
held-out seed 2 (σ 0.3 … 0.75 plane spacings alike; 0.5 chosen), ~5 ms at 728×544.

After the fill, :func:`sharpen_steps` moves the dense map's large steps (more than 4 plane
spacings within 15 px) to where the composite's colours change: a colour-weighted median where
the colours clearly favour one side. Seeds 0–1 / held-out seed 2, dense MAE in plane spacings:
textured 0.0966 → 0.0861 / 0.1019 → 0.0915, edges 0.395 → 0.267 / 0.423 → 0.261; on gray
composites (where only the textures differ) it still helps a little, 0.0966 → 0.0938 / 0.395 →
0.372, where an ungated median would have made the edges worse (0.48). Window 12 px (the median
on the half-resolution grid, every pixel there), colours σ 8 gray levels, 2:1 majority; ~50 ms
at 1456×1088 where 6 % of the pixels are near a step, ~1 ms where there is none.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = [
    "FILLS",
    "fill_checked",
    "despeckle",
    "median_outliers",
    "guide_image",
    "fgs_fill",
    "guided_fill",
    "pushpull_fill",
    "affine_trend",
    "fill",
    "step_zones",
    "sharpen_steps",
]

FILLS = ("none", "fgs", "guided", "pushpull")


def _check_pair(values: np.ndarray, confidence: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """float32 values and confidence of one shape; confidence 0 where the value is not finite
    or the confidence is not positive (NaN included), value 0 there."""
    v = np.asarray(values, dtype=np.float32)
    c = np.asarray(confidence, dtype=np.float32)
    if v.ndim != 2 or v.shape != c.shape:
        raise ValueError(f"values and confidence must be H×W of the same shape, got {v.shape} and {c.shape}")
    keep = np.isfinite(v)
    keep &= c > 0
    zero = np.float32(0.0)
    return np.where(keep, v, zero), np.where(keep, c, zero)


def despeckle(values: np.ndarray, valid: np.ndarray, *, max_size: int, max_diff: float, quantum: float) -> np.ndarray:
    """Drop small blobs that disagree with their surroundings (``cv2.filterSpeckles``).

    Neighbouring pixels whose values differ by at most ``max_diff`` are connected; connected
    blobs of fewer than ``max_size`` pixels are removed from ``valid``. Values are quantised to
    ``quantum`` (int16) for OpenCV.

    Parameters
    ----------
    values : float H×W
    valid : bool H×W
    max_size : int
        Largest blob (pixels) considered a speckle.
    max_diff : float
        Largest step between neighbours inside one blob (units of ``values``).
    quantum : float
        Quantisation step (units of ``values``).

    Returns
    -------
    bool H×W, the new validity.
    """
    if max_size <= 0:
        return valid.copy()
    v = np.asarray(values, dtype=np.float64)
    ok = valid & np.isfinite(v)
    q = np.zeros(v.shape, np.int16)
    lo = float(np.min(v[ok])) if ok.any() else 0.0
    qv = np.rint((v - lo) / quantum)
    q[ok] = np.clip(qv[ok], 0, 32000).astype(np.int16)
    # Invalid pixels become a value no valid one can be connected to.
    bad = np.int16(-32000)
    q[~ok] = bad
    cv2.filterSpeckles(q, int(bad), int(max_size), int(max(1, round(max_diff / quantum))))
    return ok & (q != bad)


def median_outliers(values: np.ndarray, valid: np.ndarray, *, ksize: int = 5, max_diff: float) -> np.ndarray:
    """Drop pixels that differ by more than ``max_diff`` from the median of their ``ksize``²
    neighbourhood (``cv2.medianBlur`` on float32: ksize 3 or 5).

    Invalid neighbours must not pull the median: each one first takes the mean of the valid
    pixels in its own ``ksize``² window (a normalised box filter). Every invalid pixel inside a
    valid pixel's window has one, so every tested window is complete.
    """
    if ksize not in (3, 5):
        raise ValueError(f"ksize must be 3 or 5 (float32 median), got {ksize}")
    v = np.asarray(values, dtype=np.float32)
    ok = valid & np.isfinite(v)
    if not ok.any():
        return ok
    ok8 = ok.view(np.uint8)
    vz = np.zeros(v.shape, np.float32)
    cv2.copyTo(v, ok8, vz)
    num = cv2.boxFilter(vz, -1, (ksize, ksize), normalize=False, borderType=cv2.BORDER_REFLECT)
    den = cv2.boxFilter(ok8, cv2.CV_32F, (ksize, ksize), normalize=False, borderType=cv2.BORDER_REFLECT)
    filled = cv2.divide(num, cv2.max(den, 0.5))
    cv2.copyTo(v, ok8, filled)
    med = cv2.medianBlur(filled, ksize)
    near = cv2.compare(cv2.absdiff(v, med), float(max_diff), cv2.CMP_LE)  # 0 / 255
    return cv2.bitwise_and(ok8, near).view(bool)  # 0 / 1 bytes: a proper bool array


def _gray_level_scale(img: np.ndarray) -> float:
    """What turns ``img``'s values into 8-bit gray levels: 1/257 for uint16, 255 for a float
    image in [0, 1] (a float image with larger values is taken to be in gray levels already)."""
    if img.dtype == np.uint16:
        return 1.0 / 257.0
    if img.dtype.kind == "f" and not float(np.nanmax(img, initial=0.0)) > 1.0:
        return 255.0
    return 1.0


def guide_image(image: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray | None:
    """The composite as a float32 gray guide in gray levels (``None`` stays ``None``)."""
    if image is None:
        return None
    img = np.asarray(image)
    if img.shape[:2] != tuple(shape):
        raise ValueError(f"guide image is {img.shape[:2]}, expected {tuple(shape)}")
    scale = _gray_level_scale(img)
    if img.ndim == 3:
        img = cv2.cvtColor(img if img.dtype in (np.uint8, np.uint16, np.float32) else img.astype(np.float32), cv2.COLOR_RGB2GRAY)
    g = img.astype(np.float32)
    if scale != 1.0:
        g *= np.float32(scale)
    return g


# --------------------------------------------------------------------------- fast global smoother


def _edge_weights(guide: np.ndarray, sigma_color: float) -> tuple[np.ndarray, np.ndarray]:
    """exp(−|ΔI|/σ) between horizontal and vertical neighbours (H×(W−1), (H−1)×W)."""
    wx = np.exp(-np.abs(np.diff(guide, axis=1)) / np.float32(sigma_color)).astype(np.float32)
    wy = np.exp(-np.abs(np.diff(guide, axis=0)) / np.float32(sigma_color)).astype(np.float32)
    return wx, wy


def _factor_rows(w: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thomas factors of ``(I + λ·L_w)`` along the first axis, for every line at once.

    ``w`` is (N−1)×M (weights between consecutive samples of M independent lines). Returns
    ``(cp, beta, inv)``: ``inv_i = 1/m_i`` (the eliminated diagonal), ``beta_i = a_{i−1}/m_i``
    (forward factor) and ``cp_i = a_i/m_i`` (backward factor), with ``a = −λ·w``. They depend
    on the weights only, so a caller that solves many right-hand sides with one guide keeps them.
    """
    n = w.shape[0] + 1
    a = np.multiply(w, np.float32(-lam), dtype=np.float32)  # off-diagonal between i and i+1
    b = np.ones((n,) + w.shape[1:], np.float32)
    b[:-1] -= a
    b[1:] -= a
    cp = np.empty_like(a)
    beta = np.empty_like(b)
    inv = np.empty_like(b)
    tmp = np.empty(w.shape[1:], np.float32)
    np.divide(np.float32(1.0), b[0], out=inv[0])
    if n > 1:
        np.multiply(a[0], inv[0], out=cp[0])
    beta[0] = 0.0
    for i in range(1, n):
        np.multiply(a[i - 1], cp[i - 1], out=tmp)
        np.subtract(b[i], tmp, out=tmp)
        np.divide(np.float32(1.0), tmp, out=inv[i])
        np.multiply(a[i - 1], inv[i], out=beta[i])
        if i < n - 1:
            np.multiply(a[i], inv[i], out=cp[i])
    return cp, beta, inv


def _solve_factored(data: np.ndarray, factors: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    """Solve along the first axis of ``data`` (N×K×M: K channels share the matrix) in place,
    with :func:`_factor_rows`' factors: two array operations per step forward, two back."""
    cp, beta, inv = factors
    n = data.shape[0]
    data *= inv[:, None, :]
    t2 = np.empty(data.shape[1:], np.float32)
    for i in range(1, n):
        np.multiply(beta[i], data[i - 1], out=t2)
        np.subtract(data[i], t2, out=data[i])
    for i in range(n - 2, -1, -1):
        np.multiply(cp[i], data[i + 1], out=t2)
        np.subtract(data[i], t2, out=data[i])
    return data


def _solve_rows(data: np.ndarray, w: np.ndarray, lam: float) -> np.ndarray:
    """Solve ``(I + λ·L_w) u = d`` independently along the first axis of ``data``, in place
    (N×K×M data, (N−1)×M weights; Thomas algorithm vectorised over the M lines)."""
    return _solve_factored(data, _factor_rows(w, lam))


class _LineSolver:
    """``(I + λ·L_w) x = d`` along the first axis of N×K×M data for M lines, partitioned so
    that numpy runs ~4·√N vectorised steps instead of the Thomas algorithm's 2·N.

    Each line is cut into P periods of L interior samples and one separator. The interior
    blocks are solved all at once (Thomas over L steps, vectorised over P·K·M); the separators
    then obey a tridiagonal system of their own (the Schur complement, P steps), and a final
    correction with the blocks' two "spikes" (their response to a unit value at either
    separator) gives the interior. Exact up to rounding; the factorisation depends on the
    weights only (:func:`fgs_fill` caches it).
    """

    def __init__(self, w: np.ndarray, lam: float) -> None:
        w = np.asarray(w, np.float32)
        n, M = w.shape[0] + 1, w.shape[1]
        L = max(2, int(round(math.sqrt(n))) - 1)
        Q = L + 1
        P = -(-n // Q)
        N = P * Q
        self.n, self.L, self.P, self.N = n, L, P, N
        a = np.zeros((N, M), np.float32)  # a[i] couples samples i and i+1 (padding: uncoupled)
        a[: n - 1] = w * np.float32(-lam)
        b = np.ones((N, M), np.float32)
        b[:-1] -= a[:-1]
        b[1:] -= a[:-1]
        a3, b3 = a.reshape(P, Q, M), b.reshape(P, Q, M)
        e = np.ascontiguousarray(a3[:, : L - 1].transpose(1, 0, 2))  # (L−1)×P×M inside the blocks
        bi = np.ascontiguousarray(b3[:, :L].transpose(1, 0, 2))
        beta = np.ascontiguousarray(a3[:, L - 1])  # last interior sample of block s — separator s
        alpha = np.zeros((P, M), np.float32)  # separator s−1 — first interior sample of block s
        alpha[1:] = a3[:-1, L]
        inv = np.empty((L, P, M), np.float32)
        cp = np.empty((L - 1, P, M), np.float32)
        inv[0] = 1.0 / bi[0]
        for j in range(1, L):
            cp[j - 1] = e[j - 1] * inv[j - 1]
            inv[j] = 1.0 / (bi[j] - e[j - 1] * cp[j - 1])
        self.inv, self.cp, self.e = inv[:, :, None, :], cp[:, :, None, :], e[:, :, None, :]
        V = np.zeros((L, P, 1, M), np.float32)  # α·A⁻¹e₀ and β·A⁻¹e_{L−1}: the spikes
        V[0, :, 0] = alpha
        Wk = np.zeros((L, P, 1, M), np.float32)
        Wk[L - 1, :, 0] = beta
        self._interior(V)
        self._interior(Wk)
        self.V, self.W = V, Wk
        diag = b3[:, L] - beta * Wk[L - 1, :, 0]
        diag[:-1] -= alpha[1:] * V[0, 1:, 0]
        up = np.zeros((P, M), np.float32)
        up[:-1] = -alpha[1:] * Wk[0, 1:, 0]
        rinv = np.empty((P, M), np.float32)
        rcp = np.zeros((P, M), np.float32)
        rinv[0] = 1.0 / diag[0]
        for k in range(1, P):
            rcp[k - 1] = up[k - 1] * rinv[k - 1]
            rinv[k] = 1.0 / (diag[k] - up[k - 1] * rcp[k - 1])
        self.up, self.rinv, self.rcp = up[:, None, :], rinv[:, None, :], rcp[:, None, :]
        self.alpha, self.beta = alpha[:, None, :], beta[:, None, :]

    def _interior(self, y: np.ndarray) -> None:
        """Solve every interior block in place; ``y`` is L×P×K×M."""
        inv, cp, e = self.inv, self.cp, self.e
        tmp = np.empty(y.shape[1:], np.float32)
        y[0] *= inv[0]
        for j in range(1, self.L):
            np.multiply(e[j - 1], y[j - 1], out=tmp)
            np.subtract(y[j], tmp, out=y[j])
            y[j] *= inv[j]
        for j in range(self.L - 2, -1, -1):
            np.multiply(cp[j], y[j + 1], out=tmp)
            np.subtract(y[j], tmp, out=y[j])

    def solve(self, data: np.ndarray) -> np.ndarray:
        """Solve for N×K×M ``data`` (returns a new array)."""
        n, K, M = data.shape
        L, P, N = self.L, self.P, self.N
        full = data if N == n else np.concatenate([data, np.zeros((N - n, K, M), np.float32)])
        d3 = full.reshape(P, L + 1, K, M)
        y = np.ascontiguousarray(d3[:, :L].transpose(1, 0, 2, 3))  # L×P×K×M
        self._interior(y)
        r = d3[:, L] - self.beta * y[L - 1]  # separators' right-hand side, P×K×M
        r[:-1] -= self.alpha[1:] * y[0, 1:]
        up, rinv, rcp = self.up, self.rinv, self.rcp
        r[0] *= rinv[0]
        for k in range(1, P):
            r[k] -= up[k - 1] * r[k - 1]
            r[k] *= rinv[k]
        for k in range(P - 2, -1, -1):
            r[k] -= rcp[k] * r[k + 1]
        y -= self.W * r[None]
        y[:, 1:] -= self.V[:, 1:] * r[None, :-1]
        out = np.empty((P, L + 1, K, M), np.float32)
        out[:, :L] = y.transpose(1, 0, 2, 3)
        out[:, L] = r
        return out.reshape(N, K, M)[:n]


#: Lines at least this long use :class:`_LineSolver`; shorter ones the plain Thomas algorithm.
_PARTITION_MIN = 96


class _Tridiagonal:
    """The factorisation of one pass of the smoother, whichever solver suits the line length."""

    def __init__(self, w: np.ndarray, lam: float) -> None:
        self.part = _LineSolver(w, lam) if w.shape[0] + 1 >= _PARTITION_MIN else None
        self.thomas = None if self.part is not None else _factor_rows(w, lam)

    def solve(self, data: np.ndarray) -> np.ndarray:
        if self.part is not None:
            return self.part.solve(data)
        return _solve_factored(data, self.thomas)


def _fgs_lambdas(lam: float, iterations: int) -> list[float]:
    """The paper's decreasing schedule ``λ_t = 1.5·4^(T−t)/(4^T − 1)·λ``."""
    T = int(iterations)
    return [1.5 * 4.0 ** (T - t) / (4.0**T - 1.0) * lam for t in range(1, T + 1)]


def fgs_fill(
    values: np.ndarray,
    confidence: np.ndarray,
    guide: np.ndarray | None,
    *,
    lam: float = 30.0,
    sigma_color: float = 8.0,
    iterations: int = 2,
    cache: dict | None = None,
) -> np.ndarray:
    """Fast global smoother (Min et al. 2014) as normalised convolution: ``FGS(c·v) / FGS(c)``.

    Parameters
    ----------
    values : float32 H×W
        Values where ``confidence > 0`` (others ignored).
    confidence : float32 H×W
        Weight of each measurement (0 = unknown).
    guide : float32 H×W or None
        Gray guide in gray levels (smoothing stops at its edges); ``None`` = not edge-aware.
    lam : float
        Smoothness λ (larger spreads further and smooths more).
    sigma_color : float
        Edge sensitivity, gray levels: neighbours differing by σ are coupled by ``e^-1``.
    iterations : int
        Row/column sweeps, with λ decreasing as in the paper (``λ_t = 1.5·4^(T−t)/(4^T − 1)·λ``).
        The paper uses 3; 2 gives the same benchmark accuracy (textured 0.1244 planes either
        way, edges 0.621 vs 0.622, low texture 0.559 vs 0.560) for two thirds of the cost.
    cache : dict, optional
        Keeps the solver's factorisation, which depends on the guide and the parameters only:
        pass the same dict with the same guide (e.g. a viewer re-filling after a threshold
        change) and every later call skips it (about half the cost) and ignores ``guide``. The
        caller owns the dict and must not reuse it with another guide. Costs
        6·iterations float32 maps of the solve's size.

    Returns
    -------
    float32 H×W, filled everywhere confidence reaches (NaN where nothing reaches: a row and
    column with no data at all).
    """
    v, c = _check_pair(values, confidence)
    lam, sigma_color, iterations = float(lam), float(sigma_color), int(iterations)
    return _fgs(v, c, guide, lam, sigma_color, iterations, cache, ("fgs", v.shape, lam, sigma_color, iterations))


def _depth_weights(d: np.ndarray, ok: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """exp(−|Δd|/σ) between neighbours that are both trusted (``ok``), 1 elsewhere."""
    s = np.float32(sigma)
    wx = np.exp(-np.abs(np.diff(d, axis=1)) / s).astype(np.float32)
    wy = np.exp(-np.abs(np.diff(d, axis=0)) / s).astype(np.float32)
    wx[~(ok[:, 1:] & ok[:, :-1])] = 1.0
    wy[~(ok[1:, :] & ok[:-1, :])] = 1.0
    return wx, wy


def _fgs(v: np.ndarray, c: np.ndarray, guide: np.ndarray | None, lam: float, sigma_color: float, iterations: int,
         cache: dict | None, key: tuple, depth_edges: tuple[np.ndarray, np.ndarray, float] | None = None) -> np.ndarray:
    """The smoother itself on checked float32 arrays (see :func:`fgs_fill`)."""
    h, w = v.shape
    factors = None if cache is None else cache.get(key)
    if factors is None:
        g = np.zeros((h, w), np.float32) if guide is None else np.asarray(guide, np.float32)
        if g.shape != (h, w):
            raise ValueError(f"guide is {g.shape}, expected {(h, w)}")
        wx, wy = _edge_weights(g, sigma_color)
        if depth_edges is not None:
            dx, dy = _depth_weights(*depth_edges)
            wx *= dx
            wy *= dy
        wxt = np.ascontiguousarray(wx.T)
        factors = [(_Tridiagonal(wxt, lam_t), _Tridiagonal(wy, lam_t)) for lam_t in _fgs_lambdas(lam, iterations)]
        if cache is not None:
            cache[key] = factors
    # Columns pass: H×2×W (rows of the image lead, each step a contiguous 2×W block); rows pass:
    # the transpose, W×2×H, so that each step again touches contiguous memory.
    cols = np.empty((h, 2, w), np.float32)
    np.multiply(c, v, out=cols[:, 0, :])
    cols[:, 1, :] = c
    for row_f, col_f in factors:
        rows = row_f.solve(np.ascontiguousarray(cols.transpose(2, 1, 0)))  # W×2×H
        cols = col_f.solve(np.ascontiguousarray(rows.transpose(2, 1, 0)))
    num, den = cols[:, 0, :], cols[:, 1, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        # Both channels decay alike away from the data, so their ratio stays exact far out;
        # only where the confidence never arrived (0, or float32 underflow) is there nothing.
        out = np.where(den > 1e-30, num / den, np.float32(np.nan))
    return out.astype(np.float32, copy=False)


# --------------------------------------------------------------------------- guided filter


def _box(x: np.ndarray, r: int) -> np.ndarray:
    return cv2.boxFilter(x, -1, (2 * r + 1, 2 * r + 1), normalize=True, borderType=cv2.BORDER_REFLECT)


def _weighted_guided(v: np.ndarray, c: np.ndarray, g: np.ndarray, r: int, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Confidence-weighted guided filter: the window's linear fit ``v ≈ a·g + b`` weighted by c.
    Returns the output and the window's total confidence (0 = the window had no data)."""
    W = _box(c, r)
    Wn = np.maximum(W, np.float32(1e-6))
    mg = _box(c * g, r) / Wn
    mv = _box(c * v, r) / Wn
    mgg = _box(c * g * g, r) / Wn
    mgv = _box(c * g * v, r) / Wn
    var = np.maximum(mgg - mg * mg, 0.0)
    cov = mgv - mg * mv
    a = cov / (var + np.float32(eps))
    b = mv - a * mg
    has = (W > 1e-4).astype(np.float32)
    # Average the fits of the windows that had data only.
    n = _box(has, r)
    nn = np.maximum(n, np.float32(1e-6))
    out = (_box(a * has, r) / nn) * g + _box(b * has, r) / nn
    return out.astype(np.float32), W


def guided_fill(
    values: np.ndarray,
    confidence: np.ndarray,
    guide: np.ndarray | None,
    *,
    radius: int = 4,
    eps: float = 100.0,
    min_weight: float = 0.5,
) -> np.ndarray:
    """Confidence-weighted guided filter, coarse to fine, so every hole is filled.

    At each pyramid level (half the size each time, confidence-weighted downsampling) the
    filter gives values where its windows had data; the coarser level fills the rest and is
    blended in where the window's confidence is below ``min_weight`` (pixels' worth).

    Parameters
    ----------
    values, confidence : float32 H×W
    guide : float32 H×W gray levels, or None (then a plain normalised box filter)
    radius : int
        Window radius (pixels) at each level.
    eps : float
        Regularisation of the guided filter (gray levels²): larger ignores weaker guide edges
        (and copies less texture into the depth).
    min_weight : float
        Window confidence (in pixels of full confidence) below which the coarser level is used.
    """
    v, c = _check_pair(values, confidence)
    g = np.zeros(v.shape, np.float32) if guide is None else np.asarray(guide, np.float32)

    def level(v: np.ndarray, c: np.ndarray, g: np.ndarray, depth: int) -> np.ndarray:
        out, W = _weighted_guided(v, c, g, radius, eps)
        h, w = v.shape
        if min(h, w) <= 2 * radius + 2 or depth > 12:
            fallback = float((v * c).sum() / max(float(c.sum()), 1e-6))
            return np.where(W > 1e-4, out, fallback).astype(np.float32)
        # Confidence-weighted half-size versions.
        cs = cv2.resize(c, ((w + 1) // 2, (h + 1) // 2), interpolation=cv2.INTER_AREA)
        vs = cv2.resize(c * v, ((w + 1) // 2, (h + 1) // 2), interpolation=cv2.INTER_AREA)
        vs = np.where(cs > 1e-6, vs / np.maximum(cs, 1e-6), 0.0).astype(np.float32)
        gs = cv2.resize(g, ((w + 1) // 2, (h + 1) // 2), interpolation=cv2.INTER_AREA)
        coarse = level(vs, cs, gs, depth + 1)
        up = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR)
        # The coarse answer becomes weak data where nothing was measured, and one more guided
        # pass at this resolution aligns it with the guide's edges.
        weak = np.float32(0.05)
        v2 = np.where(c > 0, v, up).astype(np.float32)
        c2 = np.maximum(c, weak)
        out2, _ = _weighted_guided(v2, c2, g, radius, eps)
        alpha = np.clip(W * np.float32((2 * radius + 1) ** 2) / np.float32(min_weight), 0.0, 1.0)
        return (alpha * out + (1.0 - alpha) * out2).astype(np.float32)

    return level(v, c, g, 0)


# --------------------------------------------------------------------------- push-pull


def pushpull_fill(values: np.ndarray, confidence: np.ndarray) -> np.ndarray:
    """Confidence-weighted pyramid fill (not edge-aware): each pixel without data gets the
    weighted mean of the nearest coarser level that has some. Keeps the data where it is."""
    v, c = _check_pair(values, confidence)

    def level(v: np.ndarray, c: np.ndarray, depth: int) -> np.ndarray:
        h, w = v.shape
        if c.min() > 0 or min(h, w) <= 1 or depth > 16:
            fallback = float((v * c).sum() / max(float(c.sum()), 1e-6))
            return np.where(c > 0, v, fallback).astype(np.float32)
        size = ((w + 1) // 2, (h + 1) // 2)
        cs = cv2.resize(c, size, interpolation=cv2.INTER_AREA)
        vs = cv2.resize(c * v, size, interpolation=cv2.INTER_AREA)
        vs = np.where(cs > 0, vs / np.maximum(cs, 1e-12), 0.0).astype(np.float32)
        coarse = level(vs, cs, depth + 1)
        up = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR)
        alpha = np.clip(c, 0.0, 1.0)
        return (alpha * v + (1.0 - alpha) * up).astype(np.float32)

    return level(v, c, 0)


def affine_trend(values: np.ndarray, confidence: np.ndarray, *, step: int = 4) -> np.ndarray:
    """The confidence-weighted least-squares plane ``a + b·x + c·y`` through the values (on a
    ``step``-subsampled grid), evaluated everywhere. In diopters a plane in the scene is exactly
    such a plane in the image, so filling the residual from it extrapolates slanted surfaces
    instead of flattening them."""
    v, c = _check_pair(values, confidence)
    return _affine_trend(v, c, step)


def _affine_trend(v: np.ndarray, c: np.ndarray, step: int = 4) -> np.ndarray:
    h, w = v.shape
    cs = c[::step, ::step].astype(np.float64)
    keep = cs > 0
    if keep.sum() < 3:
        return np.full(v.shape, float((v * c).sum() / max(float(c.sum()), 1e-6)), np.float32)
    ys, xs = np.nonzero(keep)
    sw = np.sqrt(cs[keep])
    A = np.stack([np.ones(ys.size), xs * (step / w), ys * (step / h)], axis=1)
    coef, *_ = np.linalg.lstsq(A * sw[:, None], v[::step, ::step][keep] * sw, rcond=None)
    row = (coef[0] + coef[1] * np.arange(w) / w).astype(np.float32)
    col = (coef[2] * np.arange(h) / h).astype(np.float32)
    return col[:, None] + row[None, :]


def fill(
    values: np.ndarray,
    confidence: np.ndarray,
    guide: np.ndarray | None,
    *,
    method: str = "fgs",
    detrend: bool = False,
    downscale: int = 1,
    cache: dict | None = None,
    **kw: float,
) -> np.ndarray:
    """Dense map from sparse ``values`` by ``method`` (one of :data:`FILLS`).

    Whatever the method leaves empty is filled by :func:`pushpull_fill`; "none" returns the
    values with NaN where the confidence is 0.

    Parameters
    ----------
    values, confidence : float32 H×W
    guide : float32 H×W gray levels, or None
    method : str
    detrend : bool
        Fill the residual from :func:`affine_trend` (slanted planes extrapolate along their slope).
    downscale : int
        Fill on a grid this many times coarser — confidence-weighted area averages of the data,
        the area-averaged guide, the smoothing's reach scaled to match (``λ/downscale²`` for
        FGS, the window radius over ``downscale`` for the guided filter) — and interpolate the
        result back bilinearly. 2 costs about a third of full resolution and is as accurate on
        the benchmark (see :data:`modar.methods.METHODS`).
    cache : dict, optional
        Handed to :func:`fgs_fill` (same guide on every call with one dict); also keeps the
        downscaled guide.
    depth_edges : (H×W float32, H×W bool), optional
        FGS only: a depth map in plane spacings and where it is trusted. Between two trusted
        neighbours the smoothing weight is also multiplied by ``exp(−|Δd|/sigma_depth)``, so the
        fill does not smear a depth step the composite shows no edge for (a textured surface in
        front of another). The factorisation then depends on it too: give a cache per depth map.
    sigma_depth : float
        Depth step (plane spacings) that divides the coupling by e.
    sigma_data : float
        With ``downscale`` > 1 and > 0: the coarse result is interpolated back with each
        pixel's four bilinear taps also weighted by ``exp(−(tap − value)²/2σ²)`` where the pixel
        has data (joint bilateral upsampling, the data as the guide; σ in the values' units), so
        a pixel next to a depth step takes the taps of its own side instead of a blend of both.
    **kw
        The method's own parameters.
    """
    if method not in FILLS:
        raise ValueError(f"densification must be one of {', '.join(FILLS)}, got {method!r}")
    f = int(downscale)
    if f != downscale or f < 1:
        raise ValueError(f"downscale must be an integer ≥ 1, got {downscale!r}")
    v, c = _check_pair(values, confidence)
    if method == "none":
        return np.where(c > 0, v, np.float32(np.nan))
    return fill_checked(v, c, guide, method=method, detrend=detrend, downscale=f, cache=cache, **kw)


def _weighted_taps(taps: list[tuple[np.ndarray, np.ndarray | float]], v: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Σ wᵢ·gᵢ·tapᵢ / Σ wᵢ·gᵢ with ``gᵢ = exp(k·(tapᵢ − v)²) + 1e-6`` (the small floor: far from
    every tap the bilinear weights decide, not 0/0). OpenCV's element-wise calls: ~1.5× numpy's
    on float32 images."""
    v, k = np.ascontiguousarray(v), np.ascontiguousarray(k)
    num = np.zeros(v.shape, np.float32)
    den = np.zeros(v.shape, np.float32)
    d = np.empty(v.shape, np.float32)
    for tap, wt in taps:
        cv2.subtract(tap, v, dst=d)
        cv2.multiply(d, d, dst=d)
        cv2.multiply(d, k, dst=d)
        cv2.exp(d, d)
        if np.ndim(wt) == 0:
            cv2.addWeighted(d, float(wt), d, 0.0, 1e-6 * float(wt), dst=d)
        else:
            d += np.float32(1e-6)
            d *= wt
        cv2.accumulate(d, den)
        cv2.accumulateProduct(d, tap, num)
    cv2.divide(num, den, dst=num)
    return num


def _upsample_to_data(low: np.ndarray, shape: tuple[int, int], v: np.ndarray, c: np.ndarray, sigma: float) -> np.ndarray:
    """Bilinear upsampling of ``low`` to ``shape`` whose four taps are also weighted, at the
    pixels with data (``c > 0``), by how close each is to the pixel's own value
    (``exp(−(tap − value)²/2σ²)``: joint bilateral upsampling with the data as the guide). Next
    to a depth step a pixel takes the taps of its own side instead of a blend of both."""
    h, w = shape
    hl, wl = low.shape
    # −1/2σ² where the pixel has data, 0 (weight 1: plain bilinear) where it has none.
    k = np.where(c > 0, np.float32(-0.5 / (sigma * sigma)), np.float32(0.0))
    if (h, w) == (2 * hl, 2 * wl):
        # Exact 2×: output column 2j samples j − ¼ (taps j − 1 and j, weights ¼ and ¾), 2j + 1
        # samples j + ¼ (taps j and j + 1, ¾ and ¼); rows alike. Each of the four parity
        # sub-grids is low-res sized and its taps are shifted views of the edge-padded input.
        pad = np.pad(low, 1, mode="edge")
        out = np.empty((h, w), np.float32)
        sl = {0: ((0, 0.25), (1, 0.75)), 1: ((1, 0.75), (2, 0.25))}
        for py in (0, 1):
            for px in (0, 1):
                taps = [(pad[oy:oy + hl, ox:ox + wl], np.float32(wy * wx)) for oy, wy in sl[py] for ox, wx in sl[px]]
                out[py::2, px::2] = _weighted_taps(taps, v[py::2, px::2], k[py::2, px::2])
        return out
    # Any other size: cv2's INTER_LINEAR positions, the edge taps clamped as its replicated
    # border is; the taps as full-size images.
    sy = (np.arange(h, dtype=np.float64) + 0.5) * (hl / h) - 0.5
    sx = (np.arange(w, dtype=np.float64) + 0.5) * (wl / w) - 0.5
    y0, x0 = np.floor(sy), np.floor(sx)
    fy = (sy - y0).astype(np.float32)[:, None]
    fx = (sx - x0).astype(np.float32)[None, :]
    y0, x0 = y0.astype(np.intp), x0.astype(np.intp)
    taps = []
    for ry, wy in ((np.clip(y0, 0, hl - 1), 1 - fy), (np.clip(y0 + 1, 0, hl - 1), fy)):
        band = low[ry]
        for cx, wx in ((np.clip(x0, 0, wl - 1), 1 - fx), (np.clip(x0 + 1, 0, wl - 1), fx)):
            taps.append((np.take(band, cx, axis=1), wy * wx))
    return _weighted_taps(taps, v, k)


def fill_checked(
    v: np.ndarray,
    c: np.ndarray,
    guide: np.ndarray | None,
    *,
    method: str = "fgs",
    detrend: bool = False,
    downscale: int = 1,
    cache: dict | None = None,
    depth_edges: tuple[np.ndarray, np.ndarray] | None = None,
    sigma_depth: float = 1.0,
    sigma_data: float = 0.0,
    **kw: float,
) -> np.ndarray:
    """:func:`fill` without the input checks, for callers that guarantee them: float32 H×W
    ``v`` finite everywhere and ``c ≥ 0`` finite (a refinement re-filling after each threshold
    change saves the passes over the image). ``method`` must not be "none"."""
    if not c.any():
        return np.full(v.shape, np.nan, np.float32)
    f = int(downscale)
    trend = None
    if detrend:
        trend = _affine_trend(v, c)
        v = v - trend  # values where c = 0 are never used (every method weighs by c)
    h, w = v.shape
    f = min(f, max(1, min(h, w) // 8))
    vs, cs, gs = v, c, guide
    if f > 1:
        size = (-(-w // f), -(-h // f))
        cs = cv2.resize(c, size, interpolation=cv2.INTER_AREA)
        vs = cv2.resize(cv2.multiply(c, v), size, interpolation=cv2.INTER_AREA)
        vs = np.where(cs > 0, vs / np.maximum(cs, np.float32(1e-12)), np.float32(0.0))
        if guide is not None:
            gkey = ("guide", f, (h, w))
            gs = None if cache is None else cache.get(gkey)
            if gs is None:
                gs = cv2.resize(np.asarray(guide, np.float32), size, interpolation=cv2.INTER_AREA)
                if cache is not None:
                    cache[gkey] = gs
        if depth_edges is not None:
            depth_edges = (cv2.resize(depth_edges[0], size, interpolation=cv2.INTER_NEAREST),
                           cv2.resize(depth_edges[1].view(np.uint8), size, interpolation=cv2.INTER_NEAREST).view(bool))
        if method == "fgs":
            kw = {**kw, "lam": float(kw.get("lam", 30.0)) / f**2}
        elif method == "guided":
            kw = {**kw, "radius": max(1, int(round(int(kw.get("radius", 4)) / f)))}
    if method == "fgs":
        lam, sigma_color, iterations = float(kw.pop("lam", 30.0)), float(kw.pop("sigma_color", 8.0)), int(kw.pop("iterations", 2))
        if kw:
            raise TypeError(f"fgs: unexpected parameters {', '.join(kw)}")
        de = None if depth_edges is None or not sigma_depth > 0 else (depth_edges[0], depth_edges[1], float(sigma_depth))
        out = _fgs(vs, cs, gs, lam, sigma_color, iterations, cache,
                   ("fgs", vs.shape, lam, sigma_color, iterations, None if de is None else float(sigma_depth)), de)
    elif method == "guided":
        out = guided_fill(vs, cs, gs, **kw)
    else:
        out = pushpull_fill(vs, cs)
    holes = ~np.isfinite(out)
    if holes.any():
        out = np.where(holes, pushpull_fill(vs, cs), out).astype(np.float32)
    if f > 1:
        if sigma_data > 0:
            out = _upsample_to_data(out, (h, w), v, c, float(sigma_data))
        else:
            out = cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)
    if trend is not None:
        out += trend
    return out


# --------------------------------------------------------------------------- depth steps


#: Most window samples :func:`sharpen_steps` evaluates (zone pixels × window samples) before it
#: moves to a coarser grid: ~60 ms on this machine.
STEP_BUDGET = 3_000_000
#: :func:`sharpen_steps` leaves the pixels within this fraction of the step from the nearer of
#: the window's extremes (measured: 0.05 / 0.1 of the step cost nothing in accuracy and halve
#: the work at 1456×1088).
STEP_KEEP = 0.1


def step_zones(values: np.ndarray, *, radius_px: int, min_step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where a depth step lies within ``radius_px`` (a (2r+1)² box) of a pixel: the box's
    largest and smallest values differ by more than ``min_step`` (units of ``values``). Returns
    ``(zone, hi, lo)``, the mask and the box's extremes (float32 H×W)."""
    v = np.asarray(values, np.float32)
    k = np.ones((2 * int(radius_px) + 1,) * 2, np.uint8)
    hi, lo = cv2.dilate(v, k), cv2.erode(v, k)
    return cv2.subtract(hi, lo) > np.float32(min_step), hi, lo


def _colour_weighted_median(v: np.ndarray, img: np.ndarray, ys: np.ndarray, xs: np.ndarray, mid: np.ndarray, *,
                            radius: int, stride: int, sigma_color: float, majority: float,
                            iterations: int = 5, chunk: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """The colour-weighted median of ``v`` over a (2·radius+1)² window (every ``stride``-th
    pixel) at the pixels ``(ys, xs)``, where the samples on one side of ``mid`` carry at least
    ``majority`` of the weight. Returns ``(median, decided)``; undecided pixels get NaN.

    Weights ``exp(−|ΔI|²/2σ²)`` from the colour difference to the centre pixel (``img`` H×W×C
    float32). With the decided side holding more than half of the weight, the weighted median
    lies between ``mid`` and that side's extreme: found by bisection on the value (``iterations``
    halvings of that interval), without sorting.
    """
    r = int(radius)
    vp = cv2.copyMakeBorder(v, r, r, r, r, cv2.BORDER_REPLICATE)
    ip = cv2.copyMakeBorder(img, r, r, r, r, cv2.BORDER_REPLICATE)
    if ip.ndim == 2:
        ip = ip[:, :, None]
    wp = vp.shape[1]
    vflat = vp.ravel()
    # The channels packed into one int32 per pixel: one gather instead of one per channel.
    nch = ip.shape[2]
    packed = np.zeros(ip.shape[:2], np.int32)
    for c in range(nch):
        packed |= ip[:, :, c].astype(np.int32) << (8 * c)
    pflat = packed.ravel()
    steps = np.arange(-r, r + 1, int(stride))
    offs = (steps[:, None] * wp + steps[None, :]).ravel()
    inv2s2 = np.float32(-0.5 / (sigma_color * sigma_color))
    out = np.full(ys.size, np.nan, np.float32)
    decided = np.zeros(ys.size, bool)
    for s in range(0, ys.size, chunk):
        base = (ys[s:s + chunk] + r) * wp + (xs[s:s + chunk] + r)
        idx = base[:, None] + offs[None, :]
        vals = vflat[idx]  # n × m
        got = pflat[idx]
        own = pflat[base][:, None]
        d2 = np.zeros(idx.shape, np.int32)
        for c in range(nch):
            diff = (got >> (8 * c)) & 255
            diff -= (own >> (8 * c)) & 255
            diff *= diff
            d2 += diff
        w = d2.astype(np.float32)
        w *= inv2s2
        np.exp(w, out=w)
        m = mid[s:s + chunk, None]
        total = w.sum(1)
        upper = np.einsum("ij,ij->i", w, (vals > m).astype(np.float32)) / total
        up, down = upper >= majority, upper <= 1.0 - majority
        ok = up | down
        if not ok.any():
            continue
        vals, w, total, m, up = vals[ok], w[ok], total[ok], m[ok, 0], up[ok]
        # Bisection for the smallest t with Σ w·[v ≤ t] ≥ total/2, inside the decided side.
        a = np.where(up, m, vals.min(1))
        b = np.where(up, vals.max(1), m)
        half = np.float32(0.5) * total
        for _ in range(iterations):
            t = np.float32(0.5) * (a + b)
            below = np.einsum("ij,ij->i", w, (vals <= t[:, None]).astype(np.float32))
            enough = below >= half
            b = np.where(enough, t, b)
            a = np.where(enough, a, t)
        sel = np.flatnonzero(ok) + s
        out[sel] = np.float32(0.5) * (a + b)
        decided[sel] = True
    return out, decided


def sharpen_steps(values: np.ndarray, image: np.ndarray, *, min_step: float, zone_px: int = 7, radius_px: int = 12,
                  stride: int = 2, sigma_color: float = 8.0, majority: float = 2.0 / 3.0, downscale: int = 2,
                  sigma_up: float = 6.0) -> np.ndarray:
    """Move a dense depth map's steps to where the colours change.

    A focus window that straddles a depth step sees the near side's sharp texture and reads the
    near depth a few pixels into the far side (and a little of the far depth into the near side):
    the step comes out as a ramp, a few pixels off. Near a step (:func:`step_zones`: the values
    within ``zone_px`` span more than ``min_step``) each pixel takes the weighted median of the
    values around it (``radius_px``, every ``stride``-th pixel), weighted by how alike their
    colours are to its own (``sigma_color``, gray levels per channel) — the colour-weighted
    median used against the "fattening" of stereo maps at occlusions — but only where the
    colours say clearly which side it belongs to: the samples on one side of the step carry at
    least ``majority`` of the weight. Where both sides look alike (a gray image, one paint on
    both surfaces) the pixel keeps its value, and so does a pixel already at one of the window's
    extremes (within :data:`STEP_KEEP` of the step).

    The median runs on a grid ``downscale`` times coarser (the image area-averaged; the window
    scaled to match) and comes back by joint bilateral upsampling: each zone pixel's four
    bilinear taps weighted by how alike the coarse pixels' colours are to its own (``sigma_up``).
    Where more than :data:`STEP_BUDGET` window samples would be needed (a map full of steps) the
    grid is coarsened further, so the cost stays bounded.

    Parameters
    ----------
    values : float32 H×W, finite (a dense map; MODAR uses diopters)
    image : H×W×3 or H×W, the all-in-focus composite (uint8 / uint16 / float in [0, 1])
    min_step : float
        Step (units of ``values``) that makes a zone.

    Returns
    -------
    float32 H×W, a new array (``values`` where nothing changes).
    """
    v = np.asarray(values, np.float32)
    if v.ndim != 2:
        raise ValueError(f"values must be H×W, got shape {v.shape}")
    img = np.asarray(image)
    if img.shape[:2] != v.shape:
        raise ValueError(f"image is {img.shape[:2]}, values are {v.shape}")
    if not 0.5 < majority <= 1.0:
        raise ValueError(f"majority must be in (0.5, 1], got {majority!r}")
    for name, x in (("min_step", min_step), ("sigma_color", sigma_color), ("sigma_up", sigma_up)):
        if not np.isfinite(x) or x <= 0:
            raise ValueError(f"{name} must be a finite number > 0, got {x!r}")
    out = v.copy()
    h, w = v.shape
    f = max(1, min(int(downscale), min(h, w) // 8))
    while True:
        size = (-(-w // f), -(-h // f))
        vs = v if f == 1 else cv2.resize(v, size, interpolation=cv2.INTER_AREA)
        zs, his, los = step_zones(vs, radius_px=max(1, zone_px // f), min_step=min_step)
        # A pixel already at one side's extreme is left as it is (the step's two levels): ~½ the work.
        tol = np.float32(STEP_KEEP * min_step)
        zs &= (cv2.absdiff(vs, his) > tol) & (cv2.absdiff(vs, los) > tol)
        sy, sx = np.nonzero(zs)
        samples = sy.size * (2 * (max(1, radius_px // f) // max(1, stride // f)) + 1) ** 2
        # A map full of steps (foliage, clutter) would cost seconds: a coarser grid bounds the work.
        if samples <= STEP_BUDGET or min(h, w) // (2 * f) < 8:
            break
        f *= 2
    if sy.size == 0:
        return out
    if img.dtype == np.uint8:
        colour = img
    else:  # 8-bit gray levels, as sigma_color (and as guide_image reads them)
        g = np.nan_to_num(img.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        g *= np.float32(_gray_level_scale(img))
        colour = np.clip(np.rint(g), 0, 255).astype(np.uint8)
    cs = colour if f == 1 else cv2.resize(colour, size, interpolation=cv2.INTER_AREA)
    if cs.ndim == 2:
        cs = cs[:, :, None]
    med, ok = _colour_weighted_median(vs, cs, sy, sx, np.float32(0.5) * (his[sy, sx] + los[sy, sx]),
                                      radius=max(1, radius_px // f), stride=max(1, stride // f), sigma_color=sigma_color,
                                      majority=majority)
    if f == 1 or not ok.any():
        out[sy[ok], sx[ok]] = med[ok]
        return out
    coarse = vs.copy()
    coarse[sy[ok], sx[ok]] = med[ok]
    # Full-resolution pixels keep their own values but next to a coarse pixel that moved.
    moved = ok & (np.abs(med - vs[sy, sx]) > np.float32(min_step / 16.0))
    if not moved.any():
        return out
    changed = np.zeros(zs.shape, np.uint8)
    changed[sy[moved], sx[moved]] = 1
    # Joint bilateral upsampling at the zone pixels next to a changed coarse pixel.
    near = cv2.dilate(changed, np.ones((3, 3), np.uint8))
    ys, xs = np.nonzero(cv2.resize(near, (w, h), interpolation=cv2.INTER_NEAREST))
    if ys.size == 0:
        return out
    # Pixel centres on the coarse grid (its size is rounded up: the scale is size/h, not 1/f).
    fy = (ys + np.float32(0.5)) * np.float32(size[1] / h) - np.float32(0.5)
    fx = (xs + np.float32(0.5)) * np.float32(size[0] / w) - np.float32(0.5)
    y0, x0 = np.floor(fy).astype(np.intp), np.floor(fx).astype(np.intp)
    ty, tx = fy - y0, fx - x0
    # One flat index per tap, and the colours as contiguous float32 planes: one gather each.
    nch = cs.shape[2]
    own = [colour[ys, xs].astype(np.float32)] if colour.ndim == 2 else [colour[ys, xs, c].astype(np.float32) for c in range(nch)]
    planes = [cs[:, :, c].astype(np.float32).ravel() for c in range(nch)]
    cflat = coarse.ravel()
    inv2s2 = np.float32(-0.5 / (sigma_up * sigma_up))
    num = np.zeros(ys.size, np.float32)
    den = np.zeros(ys.size, np.float32)
    for dy in (0, 1):
        row = np.clip(y0 + dy, 0, size[1] - 1) * size[0]
        wy = ty if dy else np.float32(1.0) - ty
        for dx in (0, 1):
            idx = row + np.clip(x0 + dx, 0, size[0] - 1)
            wx = tx if dx else np.float32(1.0) - tx
            d2 = np.zeros(ys.size, np.float32)
            for plane, mine in zip(planes, own):
                diff = plane[idx]
                diff -= mine
                diff *= diff
                d2 += diff
            d2 *= inv2s2
            wt = np.exp(d2, out=d2)
            wt *= wy
            wt *= wx
            wt += np.float32(1e-12)
            num += wt * cflat[idx]
            den += wt
    out[ys, xs] = num / den
    return out
