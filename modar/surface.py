"""The dense map's last stage: a local surface fit where the map is one smooth surface.

The colour-weighted median (:func:`modar.stages.fill_median`) keeps steps and drops outliers, but
a median is piecewise flat: on a slanted or curved surface its plane index moves in small jumps,
and the measured pixels it keeps carry their own peak-fit noise. Over each pixel's
``size_px``² neighbourhood a least-squares biquadratic ``z ≈ Σ c_ab u^a v^b`` (a, b ≤ 2) is fitted
and its value at the centre taken — where it lies within ``max_change_planes`` of the map. Where
it does not, the neighbourhood is not one smooth surface (a step, a thin structure in front of a
far plane) and the pixel keeps its value: a step stays where it is, and no pixel moves by more
than the bound (beside a step the fit's ringing can stay under it).

With uniform weights the centre value of that fit is a fixed separable filter (the 2-D
Savitzky–Golay smoother: Savitzky & Golay 1964), two 1-D passes of ``size_px`` taps. Outside the
frame the map is continued by odd reflection (``2·z(edge) − z(mirror)``), which a plane's fit
reproduces exactly, so a slope keeps its value at the border.

Chosen on the public development suite (``tests/benchmarks/RESULTS-ablation.md``, *surface*):
15 px and 0.5 plane. Against no fit: the stone 0.383 -> 0.379 plane (less the truth's constant
−0.33-plane offset, 0.174 -> 0.151), stone-shipped 0.443 -> 0.437, backgammon 2.483 -> 2.488, the
pcb card 1.75 -> 1.74; unbounded, the fit takes backgammon to 3.40 (its comb's teeth smoothed away).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from .stripes import each_stripe

__all__ = ["SurfaceConfig", "smooth_surface", "savgol_taps"]


@dataclass(frozen=True)
class SurfaceConfig:
    """The surface fit of the dense map (see the module).

    size_px : the fit's square neighbourhood, pixels of the frame: odd, 3 … 63; 0 = off.
    max_change_planes : the fit replaces a pixel's plane index only when it lies this close to it
        (plane spacings, > 0).
    """

    size_px: int = 15
    max_change_planes: float = 0.5

    def __post_init__(self) -> None:
        s = self.size_px
        if (
            isinstance(s, bool)
            or not isinstance(s, int)
            or not (s == 0 or (3 <= s <= 63 and s % 2))
        ):
            raise ValueError(
                f"surface size_px must be 0 (off) or an odd integer in 3 … 63, got {s!r}"
            )
        d = self.max_change_planes
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not (np.isfinite(d) and d > 0):
            raise ValueError(f"surface max_change_planes must be > 0, got {d!r}")

    @property
    def enabled(self) -> bool:
        return self.size_px > 0


@functools.cache
def savgol_taps(size_px: int) -> np.ndarray:
    """The 1-D taps giving the centre value of a least-squares quadratic over ``size_px`` samples
    (symmetric, summing to 1; the biquadratic's filter is their outer product)."""
    r = size_px // 2
    u = np.arange(-r, r + 1, dtype=np.float64)
    s2, s4, n = float(np.sum(u**2)), float(np.sum(u**4)), float(size_px)
    taps = (s4 - s2 * u**2) / (n * s4 - s2 * s2)
    out = taps.astype(np.float32)
    out.flags.writeable = False
    return out


def smooth_surface(index: np.ndarray, config: SurfaceConfig) -> np.ndarray:
    """``index`` (float32 H×W plane index) with the surface fit applied (a new array; ``index``
    itself when the fit is off or the map smaller than the neighbourhood). A pixel whose
    neighbourhood holds an unknown (NaN) pixel keeps its value. Row stripes on the stripe
    threads: the temporaries are a stripe's."""
    z = np.asarray(index, np.float32)
    r = config.size_px // 2
    if not config.enabled or z.ndim != 2 or min(z.shape) <= r:
        return z
    taps = savgol_taps(config.size_px)
    out = np.empty_like(z)
    h = z.shape[0]
    bound = float(np.float32(config.max_change_planes))

    def run(rows: slice) -> None:
        a0, a1 = max(0, rows.start - r), min(h, rows.stop + r)
        block = z[a0:a1]
        pad = ((r - (rows.start - a0), r - (a1 - rows.stop)), (r, r))
        padded = np.pad(block, pad, mode="reflect", reflect_type="odd")  # block: > r rows, cols
        q = cv2.sepFilter2D(padded, cv2.CV_32F, taps, taps)[r:-r, r:-r]
        own = z[rows]
        near = cv2.compare(cv2.absdiff(q, own), bound, cv2.CMP_LE)  # NaN compares false
        out[rows] = own
        cv2.copyTo(q, near, out[rows])

    each_stripe(run, h)
    return out
