"""Depth-from-focus methods: one small dataclass of choices, and the functions that apply it.

A :class:`DepthMethod` names the focus measure and its window (what the streaming pass
computes), and what happens after the sweep: sub-plane interpolation, the reliability
threshold, outlier removal and densification. The split matters for an interactive viewer:

* :func:`accumulator` builds the :class:`~modar.depth.FocusAccumulator` for the *streaming* part
  (measure, window, running statistics) — change those and every frame is measured again;
* :func:`refine` turns its :class:`~modar.depth.FocusState` into depth — change the
  interpolation, threshold or densification and only this runs (tens of ms), never the frames.

For a viewer: :func:`choices` lists every option per field; build the accumulator once per
streaming choice (``method.streaming_key()``) with the sweep's distances and
:func:`dof_half_width_dpt_of` (camera, calibration) so the wide fits get their neighbours;
feed it frames (``add``) or cached responses (``add_response``, from ``method.make_measure()``);
call :func:`refine` on its state whenever a post-sweep choice moves (the peak fit is cached on
the state, so a threshold or densification change costs the reliability mask and the fill only).

Examples
--------
>>> from modar.methods import METHODS, accumulator, refine
>>> method = METHODS["default"]
>>> acc = accumulator(method)                          # doctest: +SKIP
>>> for image, d in zip(frames, distances_mm):         # doctest: +SKIP
...     acc.add(image, d)
>>> result = refine(acc.state(), method)               # doctest: +SKIP
>>> looser = refine(acc.state(), method.replace(min_reliability_db=2.0))  # doctest: +SKIP
>>> result.depth_dense_mm, result.depth_sparse_mm, result.uncertainty_mm  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import cv2
import numpy as np

from .depth import DepthResult, FocusAccumulator, FocusState, finalize
from .densify import FILLS, despeckle, fill_checked, guide_image, median_outliers, sharpen_steps
from .focus import WINDOWS, FocusMeasure, check_window
from .measures import MEASURES, make_measure
from .refine import (INTERPOLATIONS, RELIABILITIES, PeakFit, fit_peak, near_clipped, noise_response, noise_scale, noise_sigma,
                     plane_diopters, reliability_db, shoulder, shoulder_reference, uncertainty_mm)

__all__ = ["DepthMethod", "RefinedDepth", "METHODS", "DEFAULT_METHOD", "get_method", "accumulator", "refine", "estimate",
           "estimate_stack", "add_method_arguments", "method_from_args", "resolve_neighbours", "dof_half_width_dpt_of",
           "choices"]


@dataclass(frozen=True)
class DepthMethod:
    """Every choice of a depth-from-focus method (JSON-friendly, immutable; use :meth:`replace`).

    Streaming part (changing these needs the frames again)

    measure : str
        Key of :data:`modar.measures.MEASURES`.
    sigma : float or None
        Pre-smoothing of the measure, pixels (``None``: the measure's default).
    window : {"none", "box", "gauss"}
        Aggregation of the per-pixel response.
    window_px : int
        Odd window size, pixels.
    blend_power : float
        > 0: also build the seam-free blended composite with weights ``response**p``.
    blend_levels : int
        Bands of the multi-band blend (:class:`modar.composite.PyramidBlender`; 0 = one).
    neighbours : int
        Responses kept on each side of the winner for the wide fits ("gauss-lsq", "centroid", "hybrid");
        0 = automatic (:func:`resolve_neighbours`: about two half-depths-of-field of planes when
        the optics are known, else 3). The 3-point fits need 1.
    registration : {"none", "optics", "ecc", "optics+ecc"}
        How frames are registered before measuring (:mod:`modar.register`; used by
        :func:`estimate_stack`, which knows the stack's optics). "optics" does nothing when
        the stack carries no model of its image scale.

    After the sweep (cheap: :func:`refine` from a FocusState)

    interpolation : {"none", "gauss", "parabola"}
        Sub-plane peak fit (in diopters).
    reliability : {"none", "floor", "second", "neighbour"}
        Peakedness measure in dB (:func:`modar.refine.reliability_db`).
    min_reliability_db : float
        Pixels below are unreliable (not measured; filled by densification).
    min_shoulder : float
        With a reliability that keeps the running statistics: pixels whose
        :func:`~modar.refine.shoulder` (the winner's neighbours above the curve's floor, as a
        fraction of the peak above it) is below this fraction of the sweep's typical one
        (:func:`~modar.refine.shoulder_reference`) are unreliable too — a noise spike on a flat
        curve, where the texture is too faint to measure (0 = off).
    noise_factor : float
        With the "floor" reliability: ``min_reliability_db`` holds in full for curves whose floor
        (their mean away from the peak) is within this factor of the measure's response to the
        sensor noise alone (estimated from the composite: :func:`~modar.refine.noise_sigma`,
        :func:`~modar.refine.noise_response`), and falls as ``factor·noise/floor`` above it, to a
        quarter at most (:func:`~modar.refine.noise_scale`; ``confidence_db`` scales alike). The
        threshold is there to stand above the noise's random peaks; a texture far above the noise
        has a smooth curve even when it is broad (its contrast in coarse detail, its response
        falling slowly with defocus), so a small peak-to-floor ratio does not make it unreliable
        (0 = the threshold in full everywhere).
    min_response, min_fraction : float
        The thesis' response floor (gray levels) and relative floor (see :func:`modar.depth.finalize`).
    despeckle_px : int
        Remove connected blobs smaller than this (pixels) that step by more than
        ``despeckle_planes`` from their surroundings (0 = off).
    despeckle_planes : float
        Largest step (plane spacings) inside one blob.
    median_planes : float
        Reject pixels farther than this (plane spacings) from their 5×5 median (0 = off).
    densify : {"none", "fgs", "guided", "pushpull"}
        How unreliable pixels are filled (see :mod:`modar.densify`).
    fill_params : dict
        Keyword arguments of :func:`modar.densify.fill` (e.g. ``{"lam": 30, "sigma_color": 8}``;
        default ``{"detrend": True, "downscale": 2, "sigma_depth": 2.0, "sigma_data": 0.5}``:
        fill the residual from the best plane in diopters, at half resolution, and stop the
        smoothing where the measured depth of two reliable neighbours differs by a few plane
        spacings, as it stops at the composite's edges (``sigma_depth`` 0 = the composite's
        edges only); back at full resolution each measured pixel takes the half-resolution
        values nearest its own (``sigma_data``, plane spacings; 0 = plain bilinear).
    confidence_db : float
        > 0: measured pixels weigh into the fill from 0 at the threshold to 1 at
        ``min_reliability_db + confidence_db`` (a soft threshold); 0: every kept pixel weighs 1.
    fine_planes : float
        > 0 (streaming; Tenengrad over a window of 5 px or more): also keep the winner of a fine
        (~2 px) window, and near a depth step — where the window's depth varies by more than
        two planes — reject pixels whose depth is more than this many planes from the fine
        winner's: the window borrowed the other side's sharpness (it "bleeds" a few pixels
        across every step). The fill then takes them from the side the fine winner agrees with.
        Near larger steps (more than :data:`FINE_STEP_PLANES` within one window) the fine
        window's own 3-point peak also replaces the window's: a window straddling a step mixes
        two focus peaks and its fit is pulled towards the other side.
    sharpen_planes : float
        > 0 (with densification): where the dense map steps by more than this many plane
        spacings, move the step to where the composite's colours change
        (:func:`modar.densify.sharpen_steps`: a colour-weighted median, only where the colours
        clearly favour one side). Even the fine window reads the near side's depth a few pixels
        into the far side of an occlusion (its sharp texture is within reach); 0 = off.
    """

    name: str = "custom"
    measure: str = "tenengrad"
    sigma: float | None = 0.0
    window: str = "gauss"
    window_px: int = 15
    blend_power: float = 16.0
    blend_levels: int = 4
    neighbours: int = 0
    registration: str = "optics"
    interpolation: str = "hybrid"
    reliability: str = "floor"
    min_reliability_db: float = 1.5
    min_shoulder: float = 0.75
    noise_factor: float = 2.0
    min_response: float = 0.0
    min_fraction: float = 0.0
    despeckle_px: int = 0
    despeckle_planes: float = 1.0
    median_planes: float = 1.0
    densify: str = "fgs"
    fill_params: dict[str, Any] = field(default_factory=lambda: {"detrend": True, "downscale": 2, "sigma_depth": 2.0,
                                                                 "sigma_data": 0.5})
    confidence_db: float = 3.0
    fine_planes: float = 1.5
    sharpen_planes: float = 4.0

    def __post_init__(self) -> None:
        if self.measure not in MEASURES:
            raise ValueError(f"unknown focus measure {self.measure!r}; known: {', '.join(MEASURES)}")
        check_window(self.window, self.window_px)
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"interpolation must be one of {', '.join(INTERPOLATIONS)}, got {self.interpolation!r}")
        if self.reliability not in RELIABILITIES:
            raise ValueError(f"reliability must be one of {', '.join(RELIABILITIES)}, got {self.reliability!r}")
        from .register import REGISTRATIONS

        if self.registration not in REGISTRATIONS:
            raise ValueError(f"registration must be one of {', '.join(REGISTRATIONS)}, got {self.registration!r}")
        if self.densify not in FILLS:
            raise ValueError(f"densify must be one of {', '.join(FILLS)}, got {self.densify!r}")
        for name in ("min_reliability_db", "min_response", "min_fraction", "despeckle_planes", "median_planes", "blend_power",
                     "confidence_db", "fine_planes", "min_shoulder", "noise_factor", "sharpen_planes"):
            v = getattr(self, name)
            if not np.isfinite(v) or (name != "min_reliability_db" and v < 0):
                raise ValueError(f"{name} must be a finite number" + ("" if name == "min_reliability_db" else " ≥ 0") + f", got {v!r}")
        if not 0 <= self.min_fraction <= 1:
            raise ValueError(f"min_fraction must be in [0, 1], got {self.min_fraction}")
        if int(self.despeckle_px) != self.despeckle_px or self.despeckle_px < 0:
            raise ValueError(f"despeckle_px must be an integer ≥ 0, got {self.despeckle_px!r}")
        if self.sigma is not None and (not np.isfinite(self.sigma) or self.sigma < 0):
            raise ValueError(f"sigma must be None or a finite number ≥ 0, got {self.sigma!r}")
        object.__setattr__(self, "fill_params", dict(self.fill_params))

    def replace(self, **changes: Any) -> "DepthMethod":
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def needs_stats(self) -> bool:
        return self.reliability in ("floor", "contrast", "second")

    def streaming_key(self) -> tuple:
        """What the streaming pass depends on: equal keys can share one FocusState."""
        k: Any = self.neighbours or ("auto", self.interpolation in ("gauss-lsq", "centroid", "hybrid"))
        return (self.measure, self.sigma, self.window, self.window_px, self.needs_stats, self.blend_power, self.blend_levels, k,
                self.registration, self.uses_fine)

    @property
    def uses_fine(self) -> bool:
        """Whether the streaming pass keeps the fine winner (see ``fine_planes``)."""
        return self.fine_planes > 0 and self.measure == "tenengrad" and self.window != "none" and self.window_px >= 5

    def make_measure(self) -> FocusMeasure:
        m = make_measure(self.measure, self.sigma, window=self.window, window_px=self.window_px)
        if self.uses_fine:
            m.fine_sigma = FINE_SIGMA_HALF_PX  # type: ignore[attr-defined]
        return m


@dataclass
class RefinedDepth(DepthResult):
    """A :class:`~modar.depth.DepthResult` (``depth_mm`` is the method's chosen output: the
    dense map when it densifies, else the sparse one) with the refinement's extra maps.

    Attributes
    ----------
    depth_sparse_mm : float32 H×W, the measured depth (NaN where unreliable).
    depth_dense_mm : float32 H×W or None, every pixel filled (None without densification).
    reliability_db : float32 H×W, the focus curve's peakedness (inf without a reliability).
    uncertainty_mm : float32 H×W, one-sigma depth uncertainty of the measured pixels (mm).
    peak : PeakFit, the sub-plane fit.
    method : DepthMethod
    blended : the blended composite when the accumulator made one.
    """

    depth_sparse_mm: np.ndarray | None = None
    depth_dense_mm: np.ndarray | None = None
    reliability_db: np.ndarray | None = None
    uncertainty_mm: np.ndarray | None = None
    peak: PeakFit | None = None
    method: DepthMethod | None = None
    blended: np.ndarray | None = None

    def depth(self, which: str = "dense") -> np.ndarray:
        """``"dense"`` (falls back to sparse without densification) or ``"sparse"``."""
        if which not in ("dense", "sparse"):
            raise ValueError(f"expected 'dense' or 'sparse', got {which!r}")
        if which == "dense" and self.depth_dense_mm is not None:
            return self.depth_dense_mm
        assert self.depth_sparse_mm is not None
        return self.depth_sparse_mm


#: Sigma of the fine window on the measure's half-size grid (1.0 ≈ 2 px of the frame).
FINE_SIGMA_HALF_PX = 1.0
#: Depth step (plane spacings between the extremes of one window's depths, after a 5×5
#: median) beyond which the fine window's peak replaces the window's (``DepthMethod.fine_planes``).
#: Measured on the benchmark's textured and edge scenes: 3 and 4 planes do alike; 2 puts zones
#: on steep, noisy relief, where the fine fit is the noisier one.
FINE_STEP_PLANES = 4.0


#: Named methods. ``thesis`` is Algorithm 1 as the thesis ran it (per-pixel LoG, winning
#: plane, response floor, winner's composite). ``default`` is the measured best real-time method:
#: Tenengrad over a Gaussian window, the hybrid wide peak fit, a mild reliability threshold,
#: median outlier rejection, fast-global-smoother densification and the multi-band composite
#: (tests/benchmarks/RESULTS-accuracy.md has the numbers behind every choice). ``fast`` is the
#: cheapest sub-plane method (SML over a box, 3-point Gaussian fit). The others are the default
#: pipeline with another focus measure, for comparison.
METHODS: dict[str, DepthMethod] = {
    "thesis": DepthMethod(name="thesis", measure="log", sigma=1.5, window="none", interpolation="none",
                          reliability="none", min_reliability_db=0.0, min_response=1.0, densify="none",
                          registration="none", median_planes=0.0, blend_power=0.0, blend_levels=0, confidence_db=0.0),
    "default": DepthMethod(name="default"),
    "fast": DepthMethod(name="fast", measure="sml", window="box", window_px=9, interpolation="gauss", blend_power=0.0,
                        blend_levels=0),
    **{name: DepthMethod(name=name, measure=name, sigma=None) for name in ("log", "sml", "tenv", "glv", "rms", "michelson")},
}
DEFAULT_METHOD = "default"


def choices() -> dict[str, tuple[str, ...]]:
    """Every choice a GUI can offer, by :class:`DepthMethod` field (for dropdowns)."""
    from .register import REGISTRATIONS

    return {"method": tuple(METHODS), "measure": tuple(MEASURES), "window": tuple(WINDOWS),
            "interpolation": tuple(INTERPOLATIONS), "reliability": tuple(RELIABILITIES), "densify": tuple(FILLS),
            "registration": tuple(REGISTRATIONS)}


def get_method(name_or_method: str | DepthMethod) -> DepthMethod:
    """A method by name (:data:`METHODS`) or the method itself."""
    if isinstance(name_or_method, DepthMethod):
        return name_or_method
    try:
        return METHODS[name_or_method]
    except (KeyError, TypeError):
        raise ValueError(f"unknown depth method {name_or_method!r}; known: {', '.join(METHODS)}") from None


#: Largest automatic neighbour count (each costs ~0.15 ms per 728×544 frame).
MAX_AUTO_NEIGHBOURS = 6


def dof_half_width_dpt_of(camera: Any, calibration: Any = None) -> float | None:
    """Half the depth of field in diopters, ``1000·C/(A·d_i)`` with one pixel as the circle of
    confusion, from a stack's camera (pixel pitch, f-number, focal length) and calibration
    (lens-to-sensor distance); ``None`` when they do not say."""
    if camera is None or camera.pixel_pitch_mm is None or camera.aperture_mm is None:
        return None
    d_i = getattr(calibration, "lens_to_sensor_mm", None) or camera.focal_length_mm
    if not d_i:
        return None
    return 1000.0 * float(camera.pixel_pitch_mm) / (float(camera.aperture_mm) * float(d_i))


def resolve_neighbours(method: str | DepthMethod, distances_mm: Sequence[float] | None = None, *,
                       dof_half_dpt: float | None = None) -> int:
    """How many responses to keep on each side of the winner.

    An explicit ``method.neighbours`` wins. Automatic (0): 1 for the 3-point fits; for the wide
    fits, enough planes to reach two half-depths-of-field on each side of the peak (where
    the focus curve has fallen well below its top: ``ceil(2·H/Δ)``, ``Δ`` the median plane
    spacing in diopters), between 2 and :data:`MAX_AUTO_NEIGHBOURS`; 3 when the optics are unknown.
    """
    m = get_method(method)
    if m.neighbours > 0:
        return int(m.neighbours)
    if m.interpolation not in ("gauss-lsq", "centroid", "hybrid"):
        return 1
    if dof_half_dpt is None or distances_mm is None or len(distances_mm) < 2:
        return 3
    D = plane_diopters(np.asarray(distances_mm, dtype=np.float64))
    step = float(np.median(np.abs(np.diff(D))))
    if not step > 0:
        return 3
    return int(np.clip(math.ceil(2.0 * dof_half_dpt / step - 1e-9), 2, MAX_AUTO_NEIGHBOURS))


def accumulator(method: str | DepthMethod = DEFAULT_METHOD, *, keep_composite: bool = True,
                distances_mm: Sequence[float] | None = None, dof_half_dpt: float | None = None) -> FocusAccumulator:
    """The streaming part of ``method``: a FocusAccumulator with its measure and statistics
    (``distances_mm`` and ``dof_half_dpt`` resolve automatic neighbours, see
    :func:`resolve_neighbours`)."""
    m = get_method(method)
    k = resolve_neighbours(m, distances_mm, dof_half_dpt=dof_half_dpt)
    return FocusAccumulator(m.make_measure(), keep_composite=keep_composite, stats=m.needs_stats, blend_power=m.blend_power,
                            blend_levels=m.blend_levels, neighbours=k, second_peak=m.reliability == "second", fine=m.uses_fine)


def _plane_coordinate(dpt: np.ndarray, planes_dpt: np.ndarray) -> np.ndarray:
    """Continuous plane index of a diopter value (piecewise linear between the planes)."""
    # Diopters decrease with the index; np.interp wants increasing x.
    k = np.arange(planes_dpt.size, dtype=np.float64)
    return np.interp(dpt, planes_dpt[::-1], k[::-1]).astype(np.float32)


def _fine_plane_coordinate(state: FocusState) -> np.ndarray:
    """The fine response's peak as a plane coordinate on its grid: a 3-point Gaussian (parabola
    through the logs) around the fine winner, in plane-index units; the winner itself at the
    first and last planes and where the top is not concave."""
    assert state.fine_index is not None and state.fine_best is not None
    assert state.fine_prev is not None and state.fine_next is not None
    n = state.n_frames
    fi = state.fine_index.astype(np.float32)
    floor = np.maximum(state.fine_best.astype(np.float32), np.float32(1.0)) * np.float32(1e-3)
    y0, ym, yp = (np.log(np.maximum(a.astype(np.float32), floor)) for a in (state.fine_best, state.fine_prev, state.fine_next))
    den = ym - y0 - y0 + yp
    ok = (den < 0) & (state.fine_index > 0) & (state.fine_index < n - 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(ok, np.float32(0.5) * (ym - yp) / np.where(ok, den, np.float32(-1.0)), np.float32(0.0))
    return fi + np.clip(off, np.float32(-0.5), np.float32(0.5))


def _fine_at_steps(fit: PeakFit, state: FocusState, planes_dpt: np.ndarray, window_px: int,
                   trusted: np.ndarray | None) -> PeakFit:
    """``fit`` with the fine window's peak where one window spans a depth step of more than
    :data:`FINE_STEP_PLANES` (see ``DepthMethod.fine_planes``).

    Worked out on the fine grid (half size; the window there is half as wide): the window's
    depths are median-filtered (3×3 there, ~6 px: isolated outliers make no step) and the
    extremes of the ``trusted`` ones (reliable; None = all) within one window found —
    untextured places, whose depths are noise, make no step. The fine peak is brought back to
    full size bilinearly (in diopters).
    """
    h, w = fit.dpt.shape
    fh, fw = state.fine_index.shape  # type: ignore[union-attr]
    # Everything on the fine grid (every second pixel: its cells are 2×2 blocks of the frame).
    half = (fw, fh) != (w, h)

    def to_fine_grid(a: np.ndarray) -> np.ndarray:
        if not half:
            return a
        if a[::2, ::2].shape == (fh, fw):  # Tenengrad's grid: every second pixel
            return a[::2, ::2]
        return cv2.resize(a, (fw, fh), interpolation=cv2.INTER_NEAREST)  # a caller's own grid

    pc = np.nan_to_num(_plane_coordinate(to_fine_grid(fit.dpt), planes_dpt), nan=0.0)
    med = cv2.medianBlur(pc, 3 if half else 5) if min(fh, fw) >= 5 else pc
    big = np.float32(1e6)
    hi_src, lo_src = med, med
    if trusted is not None:
        t = to_fine_grid(trusted.view(np.uint8)).view(bool)
        hi_src, lo_src = np.where(t, med, -big), np.where(t, med, big)
    r = max(1, int(round(window_px * fw / w))) | 1
    k = np.ones((r, r), np.uint8)
    zone = (cv2.dilate(hi_src, k) - cv2.erode(lo_src, k)) > np.float32(FINE_STEP_PLANES)
    if not zone.any():
        return fit
    fine_dpt = np.interp(_fine_plane_coordinate(state), np.arange(planes_dpt.size, dtype=np.float64), planes_dpt).astype(np.float32)
    if half:
        zone = cv2.resize(zone.view(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).view(bool)
        fine_dpt = cv2.resize(fine_dpt, (w, h), interpolation=cv2.INTER_LINEAR)
    dpt = np.where(zone, fine_dpt, fit.dpt)
    with np.errstate(divide="ignore"):
        depth = np.where(zone, np.float32(1000.0) / fine_dpt, fit.depth_mm)
    return dataclasses.replace(fit, dpt=dpt, depth_mm=depth, interpolated=fit.interpolated | zone)


def _bleeding(pc: np.ndarray, fine_index: np.ndarray, keep: np.ndarray | None, window_px: int,
              max_planes: float) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    """Pixels where the window bled across a depth step (see ``DepthMethod.fine_planes``).

    Worked out on the fine winner's grid (half size; the window there is half as wide) and
    brought back to full size. Returns ``((fine_pc, bleeding), keep)``: the fine winner's plane
    at full size, the bleeding pixels, and ``keep`` without them.
    """
    h, w = pc.shape
    fh, fw = fine_index.shape
    fine_pc = cv2.resize(fine_index, (w, h), interpolation=cv2.INTER_NEAREST).astype(np.float32)
    # The two sides of a step: the extremes of the reliable depths within one window.
    big = np.float32(1e6)
    small = (fw, fh) != (w, h)
    pcs = cv2.resize(pc, (fw, fh), interpolation=cv2.INTER_NEAREST) if small else pc
    ks = None if keep is None else (cv2.resize(keep.view(np.uint8), (fw, fh), interpolation=cv2.INTER_NEAREST).view(bool) if small else keep)
    r = max(1, int(round(window_px * fw / w))) | 1
    k = np.ones((r, r), np.uint8)
    hi = cv2.dilate(pcs if ks is None else np.where(ks, pcs, -big), k)
    lo = cv2.erode(pcs if ks is None else np.where(ks, pcs, big), k)
    fi = fine_index.astype(np.float32)
    # Where the fine winner is the other side of a step (not noise: on weak texture the fine
    # window is noisy) ...
    tol = np.float32(1.0)
    candidate = ((hi - lo) > np.float32(2.0)) & ((np.abs(fi - hi) <= tol) | (np.abs(fi - lo) <= tol))
    if small:
        candidate = cv2.resize(candidate.view(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).view(bool)
    # ... and the window's depth is far from it: the window borrowed that side's sharpness.
    bleeding = candidate & (np.abs(pc - fine_pc) > np.float32(max_planes))
    kept = ~bleeding if keep is None else keep & ~bleeding
    return (fine_pc, bleeding), kept


def refine(state: FocusState, method: str | DepthMethod = DEFAULT_METHOD, *, guide: np.ndarray | None = None,
           fill_cache: dict | None = None) -> RefinedDepth:
    """Depth from a FocusState with ``method``'s interpolation, reliability and densification.

    Parameters
    ----------
    state : FocusState
        From :meth:`FocusAccumulator.state` (built by :func:`accumulator` for the same method, or
        any accumulator with the statistics the reliability needs).
    method : DepthMethod or str
    guide : H×W(×3) image, optional
        Guide of the densification; default the blended composite, else the winners' composite.
    fill_cache : dict, optional
        Where the densification keeps the guide and its factorisation (default: on the state).
        Pass one dict to the refinements of several states that share their guide (a viewer
        whose sigma changed: new responses, same composite) and they factor it once.

    Returns
    -------
    RefinedDepth
    """
    m = get_method(method)
    if m.needs_stats and (state.sum is None or state.min is None or (m.reliability == "second" and state.second is None)):
        raise ValueError(f"method {m.name!r}: reliability {m.reliability!r} needs FocusAccumulator(stats=True)")
    t0 = time.perf_counter()
    base = finalize(state, min_response=m.min_response, min_fraction=m.min_fraction)
    t1 = time.perf_counter()
    # Everything that does not move with the thresholds is kept on the state — the peak fit
    # (state and interpolation only), the reliability, the pixels the fit leaves finite, those
    # above the reliability threshold, the plane coordinates — so a new threshold or fill (the
    # viewer's sliders) fits nothing again. ``None`` is a cached value too ("every pixel").
    cache = state.__dict__.setdefault("_refine_cache", {})

    def cached(key: tuple, make: Callable[[], Any]) -> Any:
        if key not in cache:
            cache[key] = make()
        return cache[key]

    planes_dpt = plane_diopters(state.distances_mm)
    # The fit, with the fine window's peak at large depth steps when the state has it; ``ikey``
    # names that choice in every cache entry derived from the fit.
    steps = (m.fine_planes > 0 and m.window != "none" and m.interpolation != "none"
             and state.fine_index is not None and state.fine_best is not None)
    ikey: Any = ((m.interpolation, "fine-steps", m.window_px, m.reliability, float(m.min_reliability_db), float(m.noise_factor))
                 if steps else m.interpolation)
    fit = cached(("fit", m.interpolation), lambda: fit_peak(state, interpolation=m.interpolation))
    rel = cached(("rel", m.reliability), lambda: reliability_db(state, kind=m.reliability))
    # The threshold's share each pixel needs (1 = all of it): less where the curve's floor stands
    # far above what the sensor noise alone makes the measure answer (see noise_scale).
    rel_scale: Any = None
    if m.noise_factor > 0 and m.reliability == "floor" and m.min_reliability_db > 0 and state.sum is not None:
        image = state.composite if state.composite is not None else state.blended
        if image is not None:
            def scale() -> np.ndarray:
                n_resp = noise_response(m.make_measure(), noise_sigma(image))
                sc = noise_scale(state, n_resp, m.noise_factor)
                # Within a window of a clipped pixel (a specular highlight) the response is the
                # highlight's, not the texture's: the threshold in full there.
                sc[near_clipped(image, m.window_px // 2 + 1)] = 1.0
                return sc

            rel_scale = cached(("rel-scale", m.noise_factor, m.streaming_key()), scale)
    thr: Any = np.float32(m.min_reliability_db) if rel_scale is None else np.float32(m.min_reliability_db) * rel_scale
    if steps:
        def fine_steps() -> PeakFit:
            trusted = None if m.reliability == "none" else (rel >= thr) & np.isfinite(fit.dpt)
            return _fine_at_steps(fit, state, planes_dpt, m.window_px, trusted)

        fit = cached(("fit", ikey), fine_steps)

    def finite_mask() -> np.ndarray | None:
        ok = np.isfinite(fit.dpt) & np.isfinite(fit.depth_mm)
        return None if ok.all() else ok

    finite = cached(("finite", ikey), finite_mask)

    def reliable() -> np.ndarray | None:
        if m.reliability == "none":
            return finite
        above = rel >= thr
        if m.min_shoulder > 0 and state.sum is not None:
            sh = cached(("shoulder",), lambda: shoulder(state))
            ref = cached(("shoulder-ref", m.reliability), lambda: shoulder_reference(sh, rel))
            if np.isfinite(ref) and ref > 0:
                above &= sh >= np.float32(m.min_shoulder * ref)
        return above if finite is None else above & finite

    okey = ("rel_ok", ikey, m.reliability, float(m.min_reliability_db), float(m.min_shoulder), float(m.noise_factor))
    rel_ok = cached(okey, reliable)
    t2 = time.perf_counter()

    def plane_coordinate() -> np.ndarray:
        return cached(("pc", ikey), lambda: _plane_coordinate(fit.dpt, planes_dpt))

    # Outliers are judged among the reliable pixels, before the response floor (the thesis'
    # threshold, the viewer's slider): moving the floor then costs one mask, not the filters.
    outl_ok = None
    if m.despeckle_px > 0 or m.median_planes > 0:
        def outliers_removed() -> np.ndarray:
            pc = plane_coordinate()
            ok = np.ones(pc.shape, bool) if rel_ok is None else rel_ok
            if m.despeckle_px > 0:
                ok = despeckle(pc, ok, max_size=int(m.despeckle_px), max_diff=m.despeckle_planes, quantum=1.0 / 16.0)
            if m.median_planes > 0:
                ok = median_outliers(pc, ok, ksize=5, max_diff=m.median_planes)
            return ok

        outl_ok = cached(("outliers", okey, m.despeckle_px, m.despeckle_planes, m.median_planes), outliers_removed)
    keep = outl_ok if outl_ok is not None else rel_ok
    bleed = None
    if m.fine_planes > 0 and state.fine_index is not None and m.window != "none":
        bleed, keep = cached(("bleed", okey, m.fine_planes, m.window_px),
                             lambda: _bleeding(plane_coordinate(), state.fine_index, keep, m.window_px, m.fine_planes))
    valid = base.valid & keep if keep is not None else base.valid.copy()
    t3 = time.perf_counter()
    if m.interpolation == "none":
        lut = np.asarray(state.distances_mm, dtype=np.float32)
        sparse = np.where(valid, lut[state.index], np.float32(np.nan))
    else:
        sparse = np.where(valid, fit.depth_mm, np.float32(np.nan))
    unc = cached(("unc", ikey, m.reliability == "floor"),
                 lambda: uncertainty_mm(fit, rel if m.reliability == "floor" else None))
    unc = np.where(valid, unc, np.float32(np.nan))
    dense = None
    if m.densify != "none":
        # The guide and the fill's factorisation depend on the state's composite only: kept on
        # the state too (not when the caller passes its own guide).
        if fill_cache is None:
            fill_cache = cache.setdefault("fill", {}) if guide is None else None
        g = None if fill_cache is None else fill_cache.get("guide")
        if g is None:
            g_img = guide if guide is not None else (state.blended if state.blended is not None else state.composite)
            g = guide_image(g_img, valid.shape) if g_img is not None else None
            if fill_cache is not None:
                fill_cache["guide"] = g
        if m.confidence_db > 0 and m.reliability != "none":
            def soft_weight() -> np.ndarray:
                # From the pixel's own threshold, over the same share of confidence_db.
                if rel_scale is None:
                    r = np.clip((rel - thr) / np.float32(m.confidence_db), 0.0, 1.0)
                else:
                    r = np.clip((rel - thr) / (np.float32(m.confidence_db) * rel_scale), 0.0, 1.0)
                return np.maximum(r, np.float32(0.02)).astype(np.float32)

            ramp = cached(("ramp", m.reliability, m.min_reliability_db, m.confidence_db, m.noise_factor), soft_weight)
            conf = np.where(valid, ramp, np.float32(0.0))
        else:
            conf = valid.astype(np.float32)
        # fit.dpt is finite where conf > 0 (valid excludes the rest); elsewhere it is zeroed once.
        dpt = fit.dpt if finite is None else cache.setdefault(("dpt0", ikey), np.where(finite, fit.dpt, np.float32(0.0)))
        params = dict(m.fill_params)
        depth_edges = None
        if float(params.get("sigma_depth", 0.0)) > 0 and m.densify == "fgs":
            # Depth-edge aware: the smoother's weights also fall where the measured depth jumps
            # between two reliable pixels (the composite may show no edge there). They depend on
            # this state's fit, so the factorisation is kept on the state, not in a shared cache.
            pc = plane_coordinate()
            ok = keep if keep is not None else np.ones(pc.shape, bool)
            if bleed is not None:
                # A rejected bleeding pixel still says which side it belongs to: its fine winner.
                fine_pc, where = bleed
                depth_edges = (np.where(where, fine_pc, pc), ok | where)
            else:
                depth_edges = (pc, ok)
            state_fill = cache.setdefault(("fill-depth", okey, m.fine_planes if bleed is not None else 0.0), {})
            if fill_cache is not None and "guide" in fill_cache:
                state_fill.setdefault("guide", fill_cache["guide"])
            fill_cache = state_fill
        # The fill's and the step sharpening's parameters are in plane spacings in the method,
        # in diopters for densify.
        spacing = float(np.median(np.abs(np.diff(planes_dpt)))) if planes_dpt.size > 1 else 0.0
        if float(params.get("sigma_data", 0.0)) > 0:
            params["sigma_data"] = float(params["sigma_data"]) * spacing
        d_dpt = fill_checked(dpt, conf, g, method=m.densify, cache=fill_cache, depth_edges=depth_edges, **params)
        if m.sharpen_planes > 0 and spacing > 0:
            colour = guide if guide is not None else (state.blended if state.blended is not None else state.composite)
            if colour is not None and np.isfinite(d_dpt).all():
                d_dpt = sharpen_steps(d_dpt, colour, min_step=m.sharpen_planes * spacing)
        lo, hi = float(planes_dpt.min()), float(planes_dpt.max())
        half = 0.5 * (hi - lo) / max(1, planes_dpt.size - 1)
        np.clip(d_dpt, max(lo - half, 1e-6), hi + half, out=d_dpt)
        dense = np.divide(np.float32(1000.0), d_dpt, out=d_dpt)
    t4 = time.perf_counter()
    timings = dict(base.timings_s)
    timings.update({"fit_s": t2 - t1, "outliers_s": t3 - t2, "densify_s": t4 - t3, "refine_s": t4 - t0})
    chosen = dense if dense is not None else sparse
    params = {**base.params, **state.meta, "method": m.to_json()}
    return RefinedDepth(
        depth_mm=chosen,
        index=state.index,
        best_response=base.best_response,
        prev_response=base.prev_response,
        next_response=base.next_response,
        valid=valid,
        composite=state.composite,
        distances_mm=base.distances_mm,
        fill_rate=float(np.count_nonzero(valid)) / valid.size if chosen is sparse else (1.0 if valid.any() else 0.0),
        threshold=base.threshold,
        params=params,
        timings_s=timings,
        depth_sparse_mm=sparse,
        depth_dense_mm=dense,
        reliability_db=rel,
        uncertainty_mm=unc,
        peak=fit,
        method=m,
        blended=state.blended,
    )


def estimate(
    frames: Iterable[np.ndarray],
    distances_mm: Sequence[float],
    method: str | DepthMethod = DEFAULT_METHOD,
    *,
    registration: Any = None,
    dof_half_dpt: float | None = None,
    keep_composite: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> RefinedDepth:
    """Streaming pass and refinement in one call (frames consumed one at a time).

    Parameters
    ----------
    frames, distances_mm :
        The sweep, in sweep order.
    method : DepthMethod or name
    registration : modar.register.Registration, optional
        Warps applied to the frames before measuring (``method.registration`` needs a stack:
        see :func:`estimate_stack`).
    dof_half_dpt : float, optional
        Half depth of field (diopters) for automatic neighbours (:func:`resolve_neighbours`).

    Examples
    --------
    >>> import numpy as np, cv2
    >>> rng = np.random.default_rng(0)
    >>> sharp = (rng.random((40, 40)) * 255).astype(np.uint8)
    >>> frames = [cv2.GaussianBlur(sharp, (0, 0), s) for s in (2.0, 1.0, 0.3, 1.0, 2.0)]
    >>> r = estimate(frames, [100.0, 110.0, 120.0, 130.0, 140.0], "default")
    >>> abs(float(np.nanmedian(r.depth_mm)) - 120.0) < 2.0
    True
    """
    from .register import warp_frames

    acc = accumulator(method, keep_composite=keep_composite, distances_mm=distances_mm, dof_half_dpt=dof_half_dpt)
    acc.extend(warp_frames(frames, registration), distances_mm, progress=progress)
    return refine(acc.state(), method)


def estimate_stack(
    stack: Any,
    method: str | DepthMethod = DEFAULT_METHOD,
    *,
    registration: Any = "method",
    **kw: Any,
) -> RefinedDepth:
    """:func:`estimate` on a :class:`~modar.stack.FocalStack` (frames streamed from disk).

    ``registration`` is ``"method"`` (the method's own choice), a mode of
    :data:`modar.register.REGISTRATIONS` or a ready :class:`~modar.register.Registration`.
    The registration used is in ``result.params["registration"]`` (``None`` = none).
    """
    from .register import Registration, register_stack

    m = get_method(method)
    t0 = time.perf_counter()
    reg = registration
    if isinstance(reg, str):
        reg = register_stack(stack, m.registration if reg == "method" else reg)
    elif reg is not None and not isinstance(reg, Registration):
        raise ValueError(f"registration must be a mode name or a Registration, got {type(reg).__name__}")
    t1 = time.perf_counter()
    kw.setdefault("dof_half_dpt", dof_half_width_dpt_of(stack.camera, stack.calibration))
    r = estimate(stack.iter_images(), list(stack.distances_mm), m, registration=reg, **kw)
    r.timings_s["register_s"] = t1 - t0
    r.timings_s["total_s"] = time.perf_counter() - t0
    r.params["registration"] = None if reg is None else reg.to_json()
    return r


# --------------------------------------------------------------------------- CLI helpers


def add_method_arguments(parser: Any) -> None:
    """The method options of ``modar depth`` (every one defaults to the chosen method's value)."""
    from .register import REGISTRATIONS

    g = parser.add_argument_group("method", "the depth-from-focus method; each option overrides the --method preset")
    g.add_argument("--method", default=DEFAULT_METHOD, choices=list(METHODS),
                   help=f"preset (default {DEFAULT_METHOD}; 'thesis' is the thesis' Algorithm 1)")
    g.add_argument("--measure", choices=list(MEASURES), help="focus measure")
    g.add_argument("--window", choices=list(WINDOWS), help="aggregation window of the measure")
    g.add_argument("--window-px", type=int, help="window size, odd pixels")
    g.add_argument("--neighbours", type=int, help="responses kept on each side of the winner (for the wide peak fits)")
    g.add_argument("--interpolation", choices=list(INTERPOLATIONS), help="sub-plane peak fit")
    g.add_argument("--reliability", choices=list(RELIABILITIES), help="reliability measure")
    g.add_argument("--min-reliability", type=float, help="reliability threshold, dB")
    g.add_argument("--min-shoulder", type=float,
                   help="reject noise spikes: the winner's neighbours must stand this fraction of the sweep's typical "
                        "height on the peak (0 = off)")
    g.add_argument("--noise-factor", type=float,
                   help="the reliability threshold holds in full for focus curves whose floor is within this factor of "
                        "the sensor noise's response, less above it (0 = everywhere in full)")
    g.add_argument("--densify", choices=list(FILLS), help="filling of unreliable pixels")
    g.add_argument("--register", dest="registration", choices=list(REGISTRATIONS), help="frame registration")
    g.add_argument("--blend-power", type=float, help="composite blending power (0 = the winners' pixels)")
    out = g.add_mutually_exclusive_group()
    out.add_argument("--dense", dest="output_kind", action="store_const", const="dense",
                     help="depth.npy/png and the cloud from the dense map (default when the method densifies)")
    out.add_argument("--sparse", dest="output_kind", action="store_const", const="sparse",
                     help="… from the measured (sparse) map, NaN where unreliable")


def method_from_args(args: Any) -> DepthMethod:
    """The :class:`DepthMethod` that ``modar depth``'s options describe."""
    m = get_method(args.method)
    changes: dict[str, Any] = {}
    for arg, fld in (("measure", "measure"), ("window", "window"), ("window_px", "window_px"), ("neighbours", "neighbours"),
                     ("interpolation", "interpolation"), ("reliability", "reliability"), ("min_reliability", "min_reliability_db"),
                     ("min_shoulder", "min_shoulder"), ("noise_factor", "noise_factor"), ("densify", "densify"), ("registration", "registration"), ("blend_power", "blend_power"),
                     ("sigma", "sigma"), ("min_response", "min_response"), ("min_fraction", "min_fraction")):
        v = getattr(args, arg, None)
        if v is not None:
            changes[fld] = v
    if "measure" in changes and "sigma" not in changes and changes["measure"] != m.measure:
        changes["sigma"] = None  # the new measure's own default
    if changes:
        m = m.replace(name=m.name + "*", **changes)
    return m
