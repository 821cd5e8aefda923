"""After the sweep: a short line of pure stages, each ``stage(inputs…, config) -> output``.

Every config is a frozen, hashable dataclass whose fields carry their units, so a cache keyed by
the config (and by the keys of the stage's inputs: :class:`modar.memo.Memo`) can never serve a
result computed under other settings. The line, for the default method::

    FocusState ──► fit_peak ──► select ──► fill_median ──► (fill_to_full, the surface fit
                  sub-plane     reliable    colour-weighted     of modar.surface and index →
                  index         pixels      median of the       distance: modar.depthmap)
                                            reliable neighbours on a coarser grid, holes
                                            filled coarse to fine

The median's guide (``fill_guide``: the composite on the fill's grid, its colours clustered as
the median clusters them) depends on the sweep alone, so a new threshold reuses it.

Depth stays in *plane index* (0 = the nearest plane, fractional between planes) until the very
end: the peak model is fitted on the sampled planes, and every threshold reads in plane spacings.

References
----------
Nayar & Nakagawa (1994), shape from focus, 3-point Gaussian interpolation; Caruana's algorithm
(a parabola through log y) for Gaussian peaks, fitted over more than three samples; Zhang, Xu &
Jia (2014), the 100+ times faster weighted median filter (OpenCV's ``ximgproc.weightedMedianFilter``).
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass

import cv2
import numpy as np

from .checks import to_uint8
from .lut import LUT_SIZE, lookup, lut_tables
from .quantiles import percentiles
from .stripes import STRIPE_ROWS, each_stripe, stripes
from .sweep import LOG_OFFSET, LOG_STEPS, FocusState, decode_log, encode_log, neighbour_window

__all__ = [
    "PeakConfig",
    "Peak",
    "fit_peak",
    "SelectConfig",
    "select",
    "response_floor",
    "FillConfig",
    "CoarseFill",
    "fill",
    "fill_median",
    "fill_guide",
    "FillGuide",
    "cluster_colours",
    "fill_to_full",
    "PEAK_MODELS",
    "FILL_KINDS",
    "ROBUST_MAX_PERCENTILE",
    "guide_8bit",
    "measured_only",
]

PEAK_MODELS = ("none", "gauss3", "log-parabola")
FILL_KINDS = ("none", "median")
#: The "maximum" that ``SelectConfig.min_fraction`` refers to: a percentile, so that a few hot
#: pixels cannot raise the threshold.
ROBUST_MAX_PERCENTILE = 99.5
#: Farthest the fitted apex may lie from the winning plane (plane spacings): a noisy winner can
#: be a plane or two off a broad curve's true peak (2 measured best on the public suite).
MAX_SHIFT_PLANES = 2.0
#: The main lobe of a focus curve: the planes outwards from the peak whose response stays above this
#: share of it (1/5: on the public suite 0.2 fitted the stone's narrow curves over ~3 planes and
#: the light field's broad ones over ~10; 0.35 and 0.5 narrowed the broad ones too much).
LOBE_FLOOR = 0.2


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(message)


@dataclass(frozen=True)
class PeakConfig:
    """Sub-plane peak of each pixel's focus curve.

    model : ``"none"`` (the winning plane, the thesis), ``"gauss3"`` (a Gaussian through the
        winner and its two neighbours, Nayar) or ``"log-parabola"`` (a Gaussian fitted by least
        squares to the logged samples of the peak's main lobe: the winner, its neighbours and, up
        to ``half_width_planes`` on each side, the planes outwards while their response stays
        above a fifth of the peak — a broad curve is fitted over many planes, a narrow one over
        three, and the tails, where the Gaussian model fails and noise rules, not at all).
    """

    model: str = "log-parabola"
    half_width_planes: int = 5

    def __post_init__(self) -> None:
        _check(
            self.model in PEAK_MODELS,
            f"peak model must be one of {', '.join(PEAK_MODELS)}, got {self.model!r}",
        )
        _check(
            isinstance(self.half_width_planes, int) and 1 <= self.half_width_planes <= 16,
            f"half_width_planes must be an integer in 1 … 16, got {self.half_width_planes!r}",
        )

    @property
    def neighbours(self) -> int:
        """Planes the sweep must keep on each side of the winner (0 = none)."""
        return {"none": 0, "gauss3": 1}.get(self.model, self.half_width_planes)


@dataclass
class Peak:
    """Per pixel: ``index`` float32, the focus curve's peak in plane index (0 = nearest plane);
    ``peak_db`` float32, the winner over the curve's mean in dB (inf without the curve's sum)."""

    index: np.ndarray
    peak_db: np.ndarray


def _lobe_solvers(k: int) -> np.ndarray:
    """float32 (k+1)²×2×3: for a main lobe reaching ``a`` planes left and ``b`` right (row a·(k+1)+b),
    the rows of the inverse normal matrix that give c1 and c2 from the sums Σ L·x^p — the design
    depends on (a, b) only, so it is solved once per shape, not once per pixel. NaN: too few
    samples for a parabola."""
    out = np.full(((k + 1) ** 2, 2, 3), np.nan, np.float32)
    for left in range(k + 1):
        for right in range(k + 1):
            x = np.arange(-left, right + 1, dtype=np.float64)
            if x.size < 3:
                continue
            design = np.stack([np.ones_like(x), x, x * x], axis=1)
            inverse = np.linalg.inv(design.T @ design)
            out[left * (k + 1) + right] = inverse[1:].astype(np.float32)
    return out


@functools.cache
def _solver_columns(k: int) -> tuple[np.ndarray, ...]:
    """:func:`_lobe_solvers`' six coefficients, each a table over the lobe shapes
    (:func:`modar.lut.lut_tables`, NaN past the shapes): solved and laid out once per ``k``, not
    per stripe."""
    solvers = _lobe_solvers(k).reshape(-1, 6)
    return lut_tables([solvers[:, i] for i in range(6)], fill=np.nan)


def _log_parabola(codes: np.ndarray, best: np.ndarray) -> np.ndarray:
    """Offset of the least-squares parabola's apex through the logged samples of the main lobe: the
    winner, its two neighbours, and further planes outwards while their response stays above
    :data:`LOBE_FLOOR` of the peak. Works on the log codes (:func:`modar.sweep.encode_log`) as
    integers: the sums are exact, and nothing is decoded."""
    k = (codes.shape[0] - 1) // 2
    c0 = encode_log(best)
    # A sample is in the lobe above this code (never below 0: code 0 means no such plane).
    lobe = -int(round(np.log(LOBE_FLOOR) * LOG_STEPS)) if LOBE_FLOOR > 0 else 255
    floor = cv2.subtract(c0, min(lobe, 255))
    sums, reach = [], []
    for side in (-1, 1):
        drops, count = _lobe_side([codes[k + side * j] for j in range(1, k + 1)], c0, floor)
        sums.append(drops)
        reach.append(count)
    # t_p = Σ (code − code0)·x^p over the lobe, x = side · j: exact integers in float32.
    (l0, l1, l2), (r0, r1, r2) = sums
    tf = [-(l0 + r0), l1 - r1, -(l2 + r2)]
    # The inverse normal matrix's two rows depend on the lobe's reach alone: six small tables.
    if (k + 1) ** 2 <= LUT_SIZE:  # an 8-bit shape id
        shape_id = cv2.add(cv2.multiply(reach[0], k + 1), reach[1])
    else:
        shape_id = reach[0].astype(np.intp) * (k + 1) + reach[1]
    r = [lookup(shape_id, column) for column in _solver_columns(k)]
    c1 = r[0] * tf[0] + r[1] * tf[1] + r[2] * tf[2]
    c2 = r[3] * tf[0] + r[4] * tf[1] + r[5] * tf[2]
    ok = np.isfinite(c2) & (c2 < 0)
    off = np.divide(-c1, 2 * c2, out=np.zeros(best.shape, np.float32), where=ok)
    return np.clip(off, -MAX_SHIFT_PLANES, MAX_SHIFT_PLANES).astype(np.float32)


def _lobe_side(
    side: list[np.ndarray], c0: np.ndarray, floor: np.ndarray
) -> tuple[list[np.ndarray], np.ndarray]:
    """One side of the lobe (``side[j − 1]``: the codes j planes out): the sums Σ drop·j^p
    (p = 0, 1, 2; drop = code0 − code_j, float32, exact) over the planes while they stay in the
    lobe, and how many do (uint8). Three running sums of masked adds give them: P = Σ_{i≤j} drop_i,
    Q = Σ P, R = Σ Q, then Σ j·drop = (k+1)·P − Q and Σ j²·drop = 2R − (k+1)(k+2)·P + (2k+3)·Σ j·drop
    (OpenCV's saturating uint8 arithmetic and masked accumulate; with them the whole fit of a
    256-row stripe of the 3 MP pcb went 18.4 -> 14.2 ms from NumPy's int32 sums, the same offsets)."""
    k, shape = len(side), c0.shape
    alive = np.full(shape, 255, np.uint8)
    inside, drop = np.empty(shape, np.uint8), np.empty(shape, np.uint8)
    count = np.zeros(shape, np.uint8)
    p, q, r = (np.zeros(shape, np.float32) for _ in range(3))
    for j, cj in enumerate(side, start=1):
        if j == 1:
            cv2.compare(cj, 0, cv2.CMP_GT, dst=inside)
        else:
            cv2.compare(cj, floor, cv2.CMP_GT, dst=inside)
        cv2.bitwise_and(alive, inside, dst=alive)
        # code0 − code, saturated at 0 (the winner is the curve's maximum: it is ≥ 0 anyway).
        cv2.subtract(c0, cj, dst=drop)
        cv2.accumulate(drop, p, mask=alive)
        cv2.add(count, 1, dst=count, mask=alive)
        cv2.add(q, p, dst=q)
        cv2.add(r, q, dst=r)
    s1 = (k + 1) * p - q
    s2 = 2 * r - ((k + 1) * (k + 2)) * p + (2 * k + 3) * s1
    return [p, s1, s2], count


def _gauss3(logs: np.ndarray, l0: np.ndarray) -> np.ndarray:
    """Nayar's 3-point Gaussian: the apex of the parabola through the logs of three samples."""
    lm, lp = logs[0], logs[2]
    den = lm - 2 * l0 + lp
    ok = np.isfinite(lm) & np.isfinite(lp) & (den < 0)
    off = np.divide(lm - lp, 2 * den, out=np.zeros_like(l0), where=ok)
    return np.clip(off, -0.5, 0.5).astype(np.float32)


#: Rows per stripe of the peak fit: its temporaries are ~80 bytes a pixel (the window's codes,
#: the lobe sums, each pixel's solver rows), half a stripe keeps them ~5 MB at 2048 pixels wide.
FIT_ROWS = STRIPE_ROWS // 2


def fit_peak(state: FocusState, config: PeakConfig) -> Peak:
    """The sub-plane peak of every pixel's focus curve (see :class:`PeakConfig`), in row stripes."""
    index = state.index.astype(np.float32)
    if config.model != "none":
        k = config.neighbours
        if neighbour_window(state, k, slice(0, 1)) is None:
            raise ValueError(
                f"peak model {config.model!r} needs the responses of {k} planes on each side of the winner "
                "(a sweep with the Neighbours tracker)"
            )
        floor = np.float32(np.exp(-LOG_OFFSET + 1.0))

        def fit(rows: slice) -> None:
            codes = neighbour_window(state, k, rows)
            if config.model == "gauss3":
                index[rows] += _gauss3(
                    decode_log(codes), np.log(np.maximum(state.best[rows], floor))
                )
            else:
                index[rows] += _log_parabola(codes, state.best[rows])

        each_stripe(fit, state.shape[0], FIT_ROWS)  # 3 MP, 7 planes, 2 threads: 153 -> 130 ms
        np.clip(index, -0.5, state.n_frames - 0.5, out=index)
    return Peak(index, _peak_db(state))


def _peak_db(state: FocusState) -> np.ndarray:
    """The winner over its focus curve's mean, dB (inf without the curve's sum; 0 where undefined)."""
    total = state.extras.get("sum")
    if total is None:  # a read-only view of one value, not a map
        return np.broadcast_to(np.float32(np.inf), state.shape)
    peak_db = np.empty(state.shape, np.float32)
    for rows in stripes(state.shape[0]):
        mean = total[rows] / np.float32(state.n_frames)
        with np.errstate(divide="ignore", invalid="ignore"):
            db = (10.0 * np.log10(state.best[rows] / mean)).astype(np.float32)
        db[~np.isfinite(db)] = 0.0
        peak_db[rows] = db
    return peak_db


@dataclass(frozen=True)
class SelectConfig:
    """Which pixels count as measured.

    min_response : the thesis' floor on the strongest response, in the measure's gray-level units.
    min_fraction : a floor as a fraction of the 99.5th percentile of the strongest responses (0 = off).
    min_peak_db : the winner must stand this far above its focus curve's mean, dB (0 = off).
    """

    min_response: float = 0.0
    min_fraction: float = 0.0
    min_peak_db: float = 0.0

    def __post_init__(self) -> None:
        for name in ("min_response", "min_fraction", "min_peak_db"):
            v = getattr(self, name)
            _check(
                isinstance(v, (int, float)) and np.isfinite(v) and v >= 0,
                f"{name} must be a finite number ≥ 0, got {v!r}",
            )
        _check(self.min_fraction <= 1, f"min_fraction must be in [0, 1], got {self.min_fraction!r}")


def response_floor(state: FocusState, config: SelectConfig) -> float:
    """The floor on the strongest response that :func:`select` applies, in the measure's units:
    ``min_response``, or ``min_fraction`` of the robust maximum when that is higher."""
    floor = float(config.min_response)
    if config.min_fraction > 0:
        sample = state.best[:: max(1, state.shape[0] // 256), :: max(1, state.shape[1] // 256)]
        sample = sample[np.isfinite(sample)]  # a copy: the percentile reorders it
        if sample.size:
            top = percentiles(sample, (ROBUST_MAX_PERCENTILE,))[0]
            floor = max(floor, config.min_fraction * top)
    return floor


def select(state: FocusState, peak: Peak, config: SelectConfig) -> np.ndarray:
    """bool H×W: the pixels whose depth is measured (the rest are unknown or filled)."""
    valid = np.isfinite(peak.index) & np.isfinite(state.best)
    floor = response_floor(state, config)
    if floor > 0:
        valid &= state.best >= np.float32(floor)
    if config.min_peak_db > 0:
        valid &= peak.peak_db >= np.float32(config.min_peak_db)
    return valid


@dataclass(frozen=True)
class FillConfig:
    """Dense depth from the measured pixels.

    kind : ``"none"`` (unknown stays unknown) or ``"median"``: the weighted median of the measured
        plane indices within ``radius_px``, each neighbour weighted by its colour likeness in the
        composite (``exp(-|ΔI|/sigma_color)``, I in 8-bit levels). A median keeps steps where the
        colours change and drops outliers instead of averaging them in. It runs on a grid
        ``downscale`` times coarser — coarser still for a frame whose grid would exceed
        ``max_grid_px`` pixels (None: no bound), so that a 3 MP frame costs what a 1 MP one
        does; back at full resolution a measured pixel within
        ``keep_planes`` of it keeps its own value (the detail), the others take the median.
        Pixels with no measured neighbour in reach are filled coarse to fine (push-pull).
    """

    kind: str = "median"
    radius_px: int = 7
    sigma_color: float = 25.5
    downscale: int = 2
    keep_planes: float = 0.5
    max_grid_px: int | None = 300_000

    def __post_init__(self) -> None:
        _check(
            self.kind in FILL_KINDS,
            f"fill kind must be one of {', '.join(FILL_KINDS)}, got {self.kind!r}",
        )
        _check(
            isinstance(self.radius_px, int) and 1 <= self.radius_px <= 64,
            f"radius_px must be an integer in 1 … 64, got {self.radius_px!r}",
        )
        _check(
            np.isfinite(self.sigma_color) and self.sigma_color > 0,
            f"sigma_color must be > 0, got {self.sigma_color!r}",
        )
        _check(
            isinstance(self.downscale, int) and 1 <= self.downscale <= 8,
            f"downscale must be an integer in 1 … 8, got {self.downscale!r}",
        )
        _check(
            np.isfinite(self.keep_planes) and self.keep_planes >= 0,
            f"keep_planes must be ≥ 0, got {self.keep_planes!r}",
        )
        _check(
            self.max_grid_px is None
            or (
                isinstance(self.max_grid_px, int)
                and not isinstance(self.max_grid_px, bool)
                and self.max_grid_px >= 1024
            ),
            f"max_grid_px must be None or an integer ≥ 1024, got {self.max_grid_px!r}",
        )


def guide_8bit(image: np.ndarray) -> np.ndarray:
    """A uint8 frame for the colour weights, by the project's one colour rule
    (:func:`modar.checks.to_uint8`: uint16 and floats in [0, 1] scaled to 0 … 255)."""
    return np.ascontiguousarray(to_uint8(np.asarray(image), "composite"))


def push_pull(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill the unknown pixels from the known ones, coarse to fine (normalised pyramids)."""
    v = np.where(known, values, 0).astype(np.float32)
    c = known.astype(np.float32)
    levels = [(v, c)]
    while min(levels[-1][0].shape) > 2 and levels[-1][1].min() <= 1e-6:
        levels.append((cv2.pyrDown(levels[-1][0]), cv2.pyrDown(levels[-1][1])))
    v, c = levels[-1]
    est = np.divide(
        v,
        c,
        out=np.full_like(v, float(values[known].mean()) if known.any() else 0.0),
        where=c > 1e-6,
    )
    for v, c in reversed(levels[:-1]):
        up = cv2.resize(est, (v.shape[1], v.shape[0]), interpolation=cv2.INTER_LINEAR)
        w = np.minimum(c, 1.0)
        est = w * np.divide(v, c, out=np.zeros_like(v), where=c > 1e-6) + (1.0 - w) * up
    return np.where(known, values, est).astype(np.float32)


#: OpenCV's weighted median with a colour guide is not safe on two threads at once: two
#: concurrent calls corrupt its heap and the process dies (``malloc(): invalid size``, SIGSEGV;
#: OpenCV 5.1.0). One call at a time in the process, so that two maps may be made side by side.
_WMF_LOCK = threading.Lock()
#: The seed of the colour clustering (the filter's and :func:`cluster_colours`'): OpenCV starts it
#: at random, and a cache, and a test, must see the same map twice.
_WMF_SEED = 0


def _weighted_median(
    index: np.ndarray, valid: np.ndarray, guide: np.ndarray, radius: int, sigma: float
) -> np.ndarray:
    """Colour-weighted median of the valid pixels (push-pull where none is in reach).

    The indices go in as 256 levels over their range: OpenCV's filter bins float values into 256
    levels anyway, and given the levels it skips that step (the 3 MP pcb: the filter 86 -> 69 ms,
    fill_median 108 -> 95 ms in one A/B; the public suite's scores the same to ±0.002)."""
    mask = valid.astype(np.uint8)
    lo, hi, _, _ = cv2.minMaxLoc(np.asarray(index, np.float32), mask=mask)
    scale = 255.0 / (hi - lo) if hi > lo else 1.0
    levels = cv2.convertScaleAbs(np.asarray(index, np.float32), alpha=scale, beta=-lo * scale)
    src = cv2.copyTo(levels, mask, np.zeros(levels.shape, np.uint8))
    with _WMF_LOCK:
        cv2.setRNGSeed(_WMF_SEED)
        med = cv2.ximgproc.weightedMedianFilter(
            guide, src, radius, sigma=float(sigma), weightType=cv2.ximgproc.WMF_EXP, mask=mask
        )
    med = med.astype(np.float32) * np.float32(1.0 / scale) + np.float32(lo)
    size = 2 * radius + 1
    reach = cv2.boxFilter(valid.astype(np.float32), -1, (size, size), normalize=False) > 0.5
    return med if reach.all() else push_pull(med, reach)


#: Colours OpenCV's weighted median clusters a colour guide into (its ``nF``), and the bits a
#: channel keeps before it clusters (6: 64 levels, ``256 >> 2``).
WMF_CLUSTERS = 256
WMF_CHANNEL_BITS = 6


@dataclass
class FillGuide:
    """The fill's guide on its grid: the composite ``factor`` times coarser (uint8), its colours
    already the clusters the weighted median would make of them (:func:`cluster_colours`)."""

    image: np.ndarray
    factor: int


def fill_guide(state: FocusState, config: FillConfig) -> FillGuide | None:
    """The composite as the fill's guide, on the fill's grid and clustered (the part of the fill
    that the measured pixels do not change: a threshold reuses it). ``None`` for ``kind="none"``
    and for a state without a composite (:func:`fill_median` says so if it has to fill)."""
    if config.kind == "none" or state.composite is None:
        return None
    guide = guide_8bit(state.composite)
    f = fill_factor(guide.shape[:2], config.downscale, config.max_grid_px)
    if f > 1:
        guide = cv2.resize(guide, fill_grid(guide.shape[:2], f), interpolation=cv2.INTER_AREA)
    return FillGuide(cluster_colours(guide), f)


def cluster_colours(guide: np.ndarray) -> np.ndarray:
    """A colour guide with each pixel replaced by its cluster's colour, as OpenCV's weighted
    median clusters it (Zhang et al. 2014: the channels cut to 6 bits, the distinct colours
    k-means++ clustered into 256 from a seed of 0, one attempt), the centres rounded to the
    6-bit grid; given the result, the filter finds at most 256 colours and clusters no more.
    The clustering is half the filter's time at the 3 MP fill's grid, and the guide is the same
    under every threshold. A gray guide, or one of at most 256 distinct 6-bit colours, is
    returned as it is (the filter's clustering would leave it so)."""
    if guide.ndim != 3:
        return guide
    shift = 8 - WMF_CHANNEL_BITS
    low = (guide >> shift).astype(np.int32)
    codes = (low[..., 0] << 2 * WMF_CHANNEL_BITS) | (low[..., 1] << WMF_CHANNEL_BITS) | low[..., 2]
    present = np.flatnonzero(np.bincount(codes.ravel(), minlength=1 << 3 * WMF_CHANNEL_BITS))
    if present.size <= WMF_CLUSTERS:
        return guide
    top = (1 << WMF_CHANNEL_BITS) - 1
    samples = np.stack(
        [present >> 2 * WMF_CHANNEL_BITS, (present >> WMF_CHANNEL_BITS) & top, present & top], 1
    ).astype(np.float32)  # in the filter's order: the first channel slowest
    criteria = (cv2.TERM_CRITERIA_MAX_ITER | cv2.TERM_CRITERIA_EPS, 0, 10000.0)  # the filter's
    cv2.setRNGSeed(_WMF_SEED)
    _, labels, centres = cv2.kmeans(samples, WMF_CLUSTERS, None, criteria, 1, cv2.KMEANS_PP_CENTERS)
    palette = np.clip(np.rint(centres), 0, top).astype(np.uint8) << shift
    table = np.zeros((1 << 3 * WMF_CHANNEL_BITS, 3), np.uint8)
    table[present] = palette[labels.ravel()]
    return table[codes]


def fill_factor(shape: tuple[int, int], downscale: int, max_grid_px: int | None = None) -> int:
    """How much coarser the fill's grid is than a frame of ``shape``: ``downscale``, more where
    that grid would exceed ``max_grid_px`` pixels (at most 8), 1 for a frame too small to
    coarsen."""
    h, w = shape
    f = int(downscale)
    if max_grid_px is not None:
        f = min(max(f, math.ceil(math.sqrt(h * w / max_grid_px))), 8)
    while f > 1 and min(h, w) < 16 * f:
        f -= 1
    return f


def fill_grid(shape: tuple[int, int], factor: int) -> tuple[int, int]:
    """The (width, height) of the fill's grid for a frame of ``shape`` (H, W) at ``factor``."""
    h, w = shape
    return max(1, w // factor), max(1, h // factor)


@dataclass
class CoarseFill:
    """The fill before it returns to full resolution: ``median``, the colour-weighted median of the
    measured plane indices on a grid ``factor`` times coarser than the frame (``None``: nothing to
    fill — kind ``"none"``, or no pixel measured)."""

    median: np.ndarray | None
    factor: int


def fill(state: FocusState, peak: Peak, valid: np.ndarray, config: FillConfig) -> np.ndarray:
    """float32 H×W plane index at every pixel (``kind="none"``: NaN where not measured):
    :func:`fill_guide`, :func:`fill_median`, then :func:`fill_to_full`."""
    coarse = fill_median(state, peak, valid, fill_guide(state, config), config)
    return fill_to_full(coarse, peak.index, valid, config)[0]


def fill_median(
    state: FocusState, peak: Peak, valid: np.ndarray, guide: FillGuide | None, config: FillConfig
) -> CoarseFill:
    """The fill's median on its grid (see :class:`FillConfig`; ``guide``: :func:`fill_guide` of
    the same state and config): the costly part of the fill."""
    index = peak.index
    if config.kind == "none" or not valid.any():
        # Nothing measured, nothing to fill from: the map says so (all NaN), as a method without a
        # fill does; the caller reports the 0 % (the viewer shows every pixel as rejected).
        return CoarseFill(None, 1)
    if guide is None:
        raise ValueError("fill: the colour-weighted median needs the sweep's composite")
    h, w = index.shape
    f, image = guide.factor, guide.image
    size = fill_grid((h, w), f)
    if image.shape[1::-1] != size:
        raise ValueError(
            f"fill: the guide is {image.shape[1]}×{image.shape[0]}, not the {size[0]}×{size[1]} "
            f"grid of a {w}×{h} map at 1/{f}: it was made for another state (fill_guide)"
        )
    if f > 1:
        low_valid = cv2.resize(
            valid.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST
        ).astype(bool)
        low_index = cv2.resize(index, size, interpolation=cv2.INTER_NEAREST)
        if not low_valid.any():  # too few measured pixels to coarsen: stay fine
            low_valid, low_index, f = valid, index, 1
            image = cluster_colours(guide_8bit(state.composite))
    else:
        low_valid, low_index = valid, index
    med = _weighted_median(
        low_index, low_valid, image, max(1, -(-config.radius_px // f)), config.sigma_color
    )
    return CoarseFill(med, f)


def fill_to_full(
    coarse: CoarseFill,
    index: np.ndarray,
    valid: np.ndarray,
    config: FillConfig,
    *pairs: tuple[np.ndarray | None, np.ndarray],
) -> list[np.ndarray]:
    """The fill at full resolution (float32 H×W plane index; nothing to fill: ``index`` with NaN
    where not measured), then each ``(coarse map, full map)`` of ``pairs`` put together alike:
    pixel by pixel the same choice, the full map's value where the fill keeps the pixel's own
    index, else the coarse map's. So a pointwise function of the plane index (its distance,
    :func:`modar.depthmap.index_to_mm`) can be computed on the coarse median and the peak alone:
    the same values as on the fill's map, for a fraction of the pixels."""
    if coarse.median is None:
        return [measured_only(m, valid) for m in (index, *(full for _, full in pairs))]
    med, f = coarse.median, coarse.factor
    if f == 1:
        keep = valid & (np.abs(index - med) <= np.float32(config.keep_planes))
        return [np.where(keep, full, c).astype(np.float32) for c, full in ((med, index), *pairs)]
    return _upsample_to_data(med, index, valid, f, config.keep_planes, pairs)


def measured_only(values: np.ndarray, valid: np.ndarray, fill: float = np.nan) -> np.ndarray:
    """A float32 copy of ``values`` where measured, ``fill`` (NaN) elsewhere: a fill and OpenCV's
    masked copy (8x ``np.where`` on a 3 MP map with a scattered mask)."""
    out = np.full(np.shape(values), fill, np.float32)
    if out.size == 0:
        return out
    cv2.copyTo(np.asarray(values, np.float32), np.asarray(valid, bool).view(np.uint8), out)
    return out


def _upsample_to_data(
    med: np.ndarray,
    index: np.ndarray,
    valid: np.ndarray,
    f: int,
    keep_planes: float,
    pairs: tuple[tuple[np.ndarray | None, np.ndarray], ...] = (),
) -> list[np.ndarray]:
    """The coarse median back at full resolution, nearest neighbour (a step stays a step, with no
    invented depths between its sides); a measured pixel within ``keep_planes`` of it keeps its
    own value (and ``pairs`` alike: :func:`fill_to_full`). (Bilinear, or keeping pixels close to
    any of the four coarse neighbours, measured worse on the light field's thin structures:
    RESULTS-public.md.)"""
    h, w = index.shape
    up = cv2.resize(med, (w, h), interpolation=cv2.INTER_NEAREST)
    ups = [cv2.resize(c, (w, h), interpolation=cv2.INTER_NEAREST) for c, _ in pairs]
    index = np.asarray(index, np.float32)
    fulls = [np.asarray(full, np.float32) for _, full in pairs]
    measured = np.asarray(valid, bool).view(np.uint8)  # 0/1: the mask of cv2.copyTo
    keep = float(np.float32(keep_planes))  # the float32 bound, as a float32 comparison reads it
    # ``up`` becomes the result, stripe by stripe in place: no full-size temporary. OpenCV's
    # absdiff, compare and masked copy (a NaN compares false, as in NumPy) are ~4x NumPy's here.
    for rows in stripes(h):
        near = cv2.compare(cv2.absdiff(index[rows], up[rows]), keep, cv2.CMP_LE)
        cv2.bitwise_and(near, measured[rows], dst=near)
        cv2.copyTo(index[rows], near, up[rows])
        for other, full in zip(ups, fulls):
            cv2.copyTo(full[rows], near, other[rows])
    return [up, *ups]
