"""A depth-from-focus method: the focus measure (streaming) and the post-sweep stages' configs.

A :class:`Method` is four frozen, hashable configs — one per stage — whose fields carry their
units; :data:`PRESETS` names three: ``thesis`` (Algorithm 1 exactly: |LoG|, the winning plane, the
gray-level floor), ``default`` (the method chosen on the public development suite:
``tests/benchmarks/RESULTS-public.md``) and ``fast`` (the cheapest sub-plane method).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .focus import LaplacianEnergy, LoG, noise_sigma, to_gray
from .stages import FillConfig, PeakConfig, SelectConfig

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
    #: The energy window grows with the sensor noise (see :func:`adapt_to_noise`); ``False``:
    #: ``window_sigma_px`` as given (also what a resolved config says).
    noise_adaptive: bool = True

    def __post_init__(self) -> None:
        if self.kind not in MEASURE_KINDS:
            raise ValueError(
                f"measure must be one of {', '.join(MEASURE_KINDS)}, got {self.kind!r}"
            )
        make_measure(self)  # validates the numbers


@dataclass(frozen=True)
class Method:
    """A depth-from-focus method: the measure (streaming) and the three post-sweep stages."""

    name: str = "custom"
    measure: MeasureConfig = MeasureConfig()
    peak: PeakConfig = PeakConfig()
    select: SelectConfig = SelectConfig()
    fill: FillConfig = FillConfig()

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
    ),
    "default": Method("default"),
    "fast": Method(
        "fast",
        MeasureConfig(registration="none"),
        PeakConfig("gauss3"),
        SelectConfig(),
        FillConfig("none"),
    ),
}


#: Noise (gray levels, :func:`modar.focus.noise_sigma`) up to which the energy window stays at
#: ``window_sigma_px``: the public development suite's sets lie at 0.3 … 0.55, where 1.5 px was
#: chosen; our renderer's noise levels lie at 0.8 / 1.4 / 2.7 (low / nominal / high).
NOISE_REF_GRAY = 0.6
#: The largest window the noise may ask for, pixels.
MAX_WINDOW_SIGMA_PX = 8.0


def adapt_to_noise(method: str | Method, noise_gray: float) -> Method:
    """``method`` with its energy window set for frames of this noise level.

    The windowed energy of pure noise fluctuates as 1/√(window area); keeping that share of a
    faint texture's energy the same at a higher noise means a window whose radius grows in
    proportion to the noise: ``window × max(1, noise / NOISE_REF_GRAY)``, at most
    :data:`MAX_WINDOW_SIGMA_PX`. The result is resolved (``noise_adaptive=False``): measuring with it
    needs no noise estimate, and its config keys the frames' responses. (Our renderer, textured
    scenes, dense MAE in planes at low / nominal / high noise: 0.142 / 0.395 / 0.826 with the
    fixed window (1.75 px then), 0.137 / 0.242 / 0.544 adapted; RESULTS-accuracy.md.)
    """
    m = get_method(method)
    mc = m.measure
    if mc.kind != "laplacian-energy" or not mc.noise_adaptive:
        return m
    if not np.isfinite(noise_gray) or noise_gray < 0:
        raise ValueError(f"noise_gray must be a finite number ≥ 0, got {noise_gray!r}")
    window = min(
        MAX_WINDOW_SIGMA_PX, mc.window_sigma_px * max(1.0, float(noise_gray) / NOISE_REF_GRAY)
    )
    return m.replace(measure__window_sigma_px=round(window, 2), measure__noise_adaptive=False)


def for_frame(method: str | Method, image: np.ndarray) -> Method:
    """``method`` resolved for frames like ``image`` (the sweep's first, as recorded): its energy
    window adapted to their noise (:func:`adapt_to_noise`). One rule for the CLI, the viewer and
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
