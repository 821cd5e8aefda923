"""A depth-from-focus method: the focus measure (streaming) and the post-sweep stages' configs.

A :class:`Method` is five frozen, hashable configs — one per stage — whose fields carry their
units; :data:`PRESETS` names three: ``thesis`` (Algorithm 1 exactly: |LoG|, the winning plane, the
gray-level floor), ``default`` (the method chosen on the public development suite:
``tests/benchmarks/RESULTS-public.md``) and ``fast`` (the cheapest sub-plane method).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .focus import LaplacianEnergy, LoG, noise_sigma, presmoothing_kernel, to_gray
from .stages import FillConfig, PeakConfig, SelectConfig
from .surface import SurfaceConfig

__all__ = [
    "MeasureConfig",
    "Method",
    "PRESETS",
    "get_method",
    "make_measure",
    "MEASURE_KINDS",
    "adapt_to_noise",
    "for_frame",
    "NOISE_REF_GRAY",
    "laplacian_noise_gain",
]

MEASURE_KINDS = ("log", "laplacian-energy")


def make_measure(config: MeasureConfig) -> Callable[[np.ndarray], np.ndarray]:
    """Step 2 as a function ``gray -> float32 response`` (gray levels; energy: squared)."""
    if config.kind == "log":
        return _GrayLevels(LoG(config.sigma_px))
    return LaplacianEnergy(config.window_sigma_px, sigma=config.sigma_px)


class _GrayLevels:
    """A measure's response as float32 in gray levels (``/ scale``), with the measure's halo."""

    def __init__(self, measure: LoG) -> None:
        self.measure = measure
        self.halo = measure.halo

    def __call__(self, gray: np.ndarray) -> np.ndarray:
        out = self.measure(gray).astype(np.float32)
        out *= np.float32(1.0 / self.measure.scale)  # in place: one float copy, not two
        return out


@dataclass(frozen=True)
class MeasureConfig:
    """Step 2. kind ``"log"``: |Laplacian of Gaussian(sigma_px)| per pixel (the thesis);
    ``"laplacian-energy"``: the squared Laplacian over a Gaussian window of ``window_sigma_px``
    (after an optional ``sigma_px`` pre-smoothing). ``registration``: how frames are aligned
    before measuring (:data:`modar.register.REGISTRATIONS`; used for stacks on disk)."""

    kind: str = "laplacian-energy"
    sigma_px: float = 0.0
    window_sigma_px: float = 1.5
    registration: str = "optics"
    #: The energy's pre-smoothing grows with the sensor noise (see :func:`adapt_to_noise`);
    #: ``False``: ``sigma_px`` as given (also what a resolved config says).
    noise_adaptive: bool = True

    def __post_init__(self) -> None:
        if self.kind not in MEASURE_KINDS:
            raise ValueError(
                f"measure must be one of {', '.join(MEASURE_KINDS)}, got {self.kind!r}"
            )
        make_measure(self)  # validates the numbers


@dataclass(frozen=True)
class Method:
    """A depth-from-focus method: the measure (streaming) and the four post-sweep stages."""

    name: str = "custom"
    measure: MeasureConfig = MeasureConfig()
    peak: PeakConfig = PeakConfig()
    select: SelectConfig = SelectConfig()
    fill: FillConfig = FillConfig()
    surface: SurfaceConfig = SurfaceConfig()

    def replace(self, **changes: Any) -> Method:
        """A copy; ``stage__field=value`` changes one field of one stage (``peak__model="gauss3"``)."""
        parts: dict[str, Any] = {}
        for name, value in changes.items():
            stage, _, fld = name.partition("__")
            if fld:
                parts[stage] = dataclasses.replace(
                    parts.get(stage, getattr(self, stage)), **{fld: value}
                )
            else:
                parts[stage] = value
        return dataclasses.replace(self, **parts)

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


PRESETS: dict[str, Method] = {
    "thesis": Method(
        "thesis",
        MeasureConfig("log", sigma_px=1.5, registration="none"),
        PeakConfig("none"),
        SelectConfig(min_response=1.0),
        FillConfig("none"),
        SurfaceConfig(0),
    ),
    "default": Method("default"),
    "fast": Method(
        "fast",
        MeasureConfig(registration="none"),
        PeakConfig("gauss3"),
        SelectConfig(),
        FillConfig("none"),
        SurfaceConfig(0),
    ),
}


#: Noise (gray levels, :func:`modar.focus.noise_sigma`) up to which the energy measures the frames
#: as they are: the public development suite's sets lie at 0.28 … 0.61 (first frames; vdff-sim at
#: 4.4), where the measure was chosen; our renderer's noise levels lie at 0.8 / 1.4 / 2.8 (low /
#: nominal / high, textured scenes).
NOISE_REF_GRAY = 0.6


def laplacian_noise_gain(sigma_px: float) -> float:
    """The Laplacian energy's response to white noise of unit variance after a Gaussian
    pre-smoothing of ``sigma_px`` (the kernel :class:`~modar.focus.LaplacianEnergy` applies: the
    sum of its squared coefficients): 20 without smoothing, falling as ~sigma⁻⁶."""
    g = np.ones(1)
    if sigma_px > 0:
        g = presmoothing_kernel(sigma_px).astype(np.float64).ravel()
    k = np.pad(np.outer(g, g), 1)
    lap = -4.0 * k
    lap[1:] += k[:-1]
    lap[:-1] += k[1:]
    lap[:, 1:] += k[:, :-1]
    lap[:, :-1] += k[:, 1:]
    return float((lap * lap).sum())


# Keyed by the noise alone (the reference is a constant): the viewer asks on every pass.
@functools.lru_cache(maxsize=256)
def _presmoothing_for(noise_gray: float) -> float:
    """The pre-smoothing (px) whose noise gain is ``(NOISE_REF_GRAY / noise)²`` of the unsmoothed
    Laplacian's (bisection; 0 at or below the reference)."""
    ratio = float(noise_gray) / NOISE_REF_GRAY
    if ratio <= 1.0:
        return 0.0
    target = laplacian_noise_gain(0.0) / (ratio * ratio)
    lo, hi = 0.0, 4.0
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if laplacian_noise_gain(mid) > target else (lo, mid)
    return hi


def adapt_to_noise(method: str | Method, noise_gray: float) -> Method:
    """``method`` with its energy's pre-smoothing set for frames of this noise level.

    The 3×3 Laplacian's response to white noise of sigma n is n²·20 (:func:`laplacian_noise_gain`)
    — a floor under every plane's energy, and its fluctuation, that flattens a faint texture's
    focus curve. A Gaussian pre-smoothing of sigma s scales it by gain(s)/20, falling as ~s⁻⁶,
    while a texture's energy falls far slower, so the smallest s with n²·gain(s) = ref²·20 keeps
    the noise's share of the energy what it was at :data:`NOISE_REF_GRAY`, where the measure was
    chosen: 0.41 / 0.53 / 0.68 / 0.80 px at noise 0.8 / 1.4 / 2.8 / 4.4 (``sigma_px`` if that is
    larger). The window stays as configured: widening it (the rule this replaces, window × noise /
    ref) only averages the fluctuation, at the cost of mixing neighbouring depths. The result is
    resolved (``noise_adaptive=False``): measuring with it needs no noise estimate, and its config
    keys the frames' responses. The public suite's stone and backgammon with white noise of 1.4 /
    2.7 gray levels added (RESULTS-noise.md), MAE in planes: widening the window 0.410 / 0.507 and
    3.46 / 5.32, no adaptation 0.413 / 0.511 and 2.53 / 3.48, so 0.372 / 0.382 and 2.64 / 2.92
    (SML 0.439 / 0.504 and 4.09 / 4.86). Our renderer's textured stacks, dense MAE at low /
    nominal / high noise: 0.169 / 0.254 / 0.510 widening the window, 0.163 / 0.188 / 0.240 so.
    """
    m = get_method(method)
    mc = m.measure
    if mc.kind != "laplacian-energy" or not mc.noise_adaptive:
        return m
    if not np.isfinite(noise_gray) or noise_gray < 0:
        raise ValueError(f"noise_gray must be a finite number ≥ 0, got {noise_gray!r}")
    sigma = max(mc.sigma_px, round(_presmoothing_for(float(noise_gray)), 2))
    return m.replace(measure__sigma_px=sigma, measure__noise_adaptive=False)


def for_frame(method: str | Method, image: np.ndarray) -> Method:
    """``method`` resolved for frames like ``image`` (the sweep's first, as recorded): its energy's
    pre-smoothing adapted to their noise (:func:`adapt_to_noise`). One rule for the CLI, the viewer and
    the benchmarks. A method that does not adapt comes back as it is, with no noise estimate."""
    m = get_method(method)
    if m.measure.kind != "laplacian-energy" or not m.measure.noise_adaptive:
        return m
    return adapt_to_noise(m, noise_sigma(to_gray(image)))


def get_method(method: str | Method) -> Method:
    if isinstance(method, Method):
        return method
    if method not in PRESETS:
        raise ValueError(f"unknown depth method {method!r}; known: {', '.join(PRESETS)}")
    return PRESETS[method]
