"""Focus measures: image in, per-pixel response map out (larger = sharper).

A focus measure is any callable ``measure(gray, out=None) -> response`` with two attributes:

``name``
    a short identifier (``"log"``);
``scale``
    response units per 8-bit gray level, so thresholds can be stated in gray levels whatever
    the measure's internal representation (the fast LoG keeps an integer response ×8).

Plain functions work too (``scale`` defaults to 1: :func:`measure_scale`). Inputs are
gray images from :func:`to_gray`: uint8 stays uint8 (the fast integer path), anything else is
float32 in 8-bit gray levels (uint16 / 257, float ×255).
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from .stripes import STRIPE_ROWS, halo_stripes, stripes

__all__ = [
    "FocusMeasure",
    "LoG",
    "LaplacianEnergy",
    "to_gray",
    "noise_sigma",
    "gaussian_ksize",
    "presmoothing_kernel",
    "measure_scale",
    "WINDOWS",
    "window_mean",
    "check_window",
]

#: Window aggregations of a per-pixel focus response: ``"none"`` (per pixel, the thesis),
#: ``"box"`` (mean over a ``window_px`` square) and ``"gauss"`` (Gaussian weights with the same
#: second moment as that box: sigma = window_px / sqrt(12)).
WINDOWS = ("none", "box", "gauss")


@runtime_checkable
class FocusMeasure(Protocol):
    """What the pipeline needs of a focus measure."""

    name: str
    scale: float

    def __call__(self, gray: np.ndarray, out: np.ndarray | None = None) -> np.ndarray: ...


def measure_scale(measure: object) -> float:
    return float(getattr(measure, "scale", 1.0))


def to_gray(image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Luma of an RGB or gray frame: uint8 stays uint8, other types become float32 gray levels.

    Parameters
    ----------
    image : ndarray
        H×W or H×W×3 (RGB), uint8, uint16 or float (float in [0, 1]).
    out : ndarray, optional
        Buffer to reuse (uint8 for uint8 input, float32 otherwise).
    """
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        if image.dtype == np.uint8:
            return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY, dst=out)
        src = image if image.dtype in (np.uint16, np.float32) else image.astype(np.float32)
        g = cv2.cvtColor(src, cv2.COLOR_RGB2GRAY)
    elif image.ndim == 2:
        if image.dtype == np.uint8:
            return image
        g = image
    else:
        raise ValueError(f"expected an H×W or H×W×3 image, got shape {image.shape}")
    factor = 1.0 / 257.0 if g.dtype == np.uint16 else (255.0 if g.dtype.kind == "f" else 1.0)
    if g.dtype.kind not in "uif":
        raise ValueError(f"unsupported image dtype {g.dtype}")
    if out is None or out.dtype != np.float32 or out.shape != g.shape:
        out = np.empty(g.shape, np.float32)
    np.multiply(g, factor, out=out, casting="unsafe")
    return out


def noise_sigma(gray: np.ndarray) -> float:
    """The sensor noise of a frame, gray levels (Immerkær 1996: the mean absolute response of a
    kernel that cancels smooth image structure, ``sqrt(pi/2)/6 · mean|I ⊛ N|``). A defocused frame
    — the first of a sweep, usually — gives the cleanest estimate; texture only raises it."""
    g = np.asarray(gray)
    if g.ndim != 2 or min(g.shape) < 3:
        raise ValueError(
            f"noise_sigma: expected a gray H×W frame of at least 3×3, got shape {g.shape}"
        )
    src = g if g.dtype in (np.uint8, np.float32) else g.astype(np.float32)
    # The interior's mean |I ⊛ N| in row stripes (each read with a row either side), in float64.
    h, total = g.shape[0], 0.0
    for rows in stripes(h - 2):
        y0, y1 = rows.start + 1, rows.stop + 1  # interior rows y0 … y1 − 1
        r = cv2.filter2D(
            src[y0 - 1 : y1 + 1], cv2.CV_32F, _IMMERKAER, borderType=cv2.BORDER_REFLECT
        )
        total += float(np.abs(r[1:-1, 1:-1]).sum(dtype=np.float64))
    return float(np.sqrt(np.pi / 2.0) / 6.0 * total / ((h - 2) * (g.shape[1] - 2)))


#: The Laplacian energy's window radius in sigmas (see :class:`LaplacianEnergy`).
WINDOW_RADIUS_SIGMAS = 2.5

_IMMERKAER = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)


def gaussian_ksize(sigma: float) -> int:
    """Odd kernel size covering ±3 sigma (at least 3)."""
    return max(3, 2 * int(math.ceil(3.0 * sigma)) + 1)


#: The Laplacian energy's pre-smoothing drops the outer taps that together carry less than this
#: share of its weight (see :func:`presmoothing_kernel`): what its window's ±2.5 sigma leaves out.
PRESMOOTHING_TAIL = math.erfc(WINDOW_RADIUS_SIGMAS / math.sqrt(2.0))


def presmoothing_kernel(sigma: float) -> np.ndarray:
    """The 1-D Gaussian (float32 column, sum 1) of :class:`LaplacianEnergy`'s pre-smoothing: the
    fewest taps (at least 3) outside of which the sampled Gaussian has less than
    :data:`PRESMOOTHING_TAIL` of its weight. The noise-adapted sigmas are small — 0.41 … 0.80 px
    for 0.8 … 4.4 gray levels of noise (:func:`modar.method.adapt_to_noise`) — where a ±3 sigma
    kernel spends 5 or 7 taps on weights of 0.3 % and less: 3 taps up to sigma ≈ 0.64, 5 up to
    ≈ 1.05. At 1456×1088 the 3-tap pass takes 0.5 ms a frame against the 5-tap's 1.2."""
    if not math.isfinite(sigma) or sigma <= 0:
        raise ValueError(f"presmoothing_kernel: sigma must be a finite number > 0, got {sigma!r}")
    radius = int(math.ceil(4.0 * sigma)) + 1
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    g = np.exp(-0.5 * (x / sigma) ** 2)
    g /= g.sum()
    r = 1
    while g[: radius - r].sum() * 2.0 >= PRESMOOTHING_TAIL:  # the weight beyond ±r
        r += 1
    kept = g[radius - r : radius + r + 1]
    return (kept / kept.sum()).astype(np.float32).reshape(-1, 1)


def check_window(window: str, window_px: int) -> tuple[str, int]:
    """Validate a window choice; returns ``(window, window_px)`` with ``window_px`` odd ≥ 1."""
    if window not in WINDOWS:
        raise ValueError(f"window must be one of {', '.join(WINDOWS)}, got {window!r}")
    if isinstance(window_px, bool) or int(window_px) != window_px or window_px < 1:
        raise ValueError(f"window_px must be a positive integer, got {window_px!r}")
    window_px = int(window_px)
    if window_px % 2 == 0:
        raise ValueError(f"window_px must be odd (a centred window), got {window_px}")
    return window, window_px


def window_mean(
    src: np.ndarray, *, window: str, window_px: int, dst: np.ndarray | None = None
) -> np.ndarray:
    """Aggregate a per-pixel response over a window (mean, so units are kept).

    ``"box"`` is a running-sum box filter (O(1) per pixel whatever the size, ~0.3 ms for an int16
    728×544 frame on one core); ``"gauss"`` a separable Gaussian of sigma ``window_px/√12``
    (O(window) per pixel, ~0.3–0.5 ms for 9 px). int16 input stays int16 (rounded means).
    ``"none"`` returns ``src`` itself (or copies it into ``dst``).
    """
    if window == "none" or window_px <= 1:
        if dst is None or dst is src:
            return src
        np.copyto(dst, src)
        return dst
    if dst is None:
        dst = np.empty_like(src)
    if window == "box":
        cv2.blur(src, (window_px, window_px), dst=dst, borderType=cv2.BORDER_REFLECT)
    elif window == "gauss":
        sw = window_px / math.sqrt(12.0)
        k = gaussian_ksize(sw)
        cv2.GaussianBlur(src, (k, k), sw, dst=dst, borderType=cv2.BORDER_REFLECT)
    else:
        raise ValueError(f"window must be one of {', '.join(WINDOWS)}, got {window!r}")
    return dst


def _stripe_rows(height: int, halo: int) -> int:
    """Rows a measure makes per pass: all of a frame that fits one stripe and its halo (a stripe
    handed over by :meth:`modar.sweep.FocusAccumulator.add_frame`), else :data:`STRIPE_ROWS`."""
    return height if height <= STRIPE_ROWS + 2 * halo else STRIPE_ROWS


class LoG:
    """Laplacian of Gaussian, the thesis' focus measure: ``|Laplacian(Gaussian_sigma(I))|``.

    Both operators are linear and shift-invariant, so they commute; the fast path applies the
    3×3 Laplacian to the 8-bit image first (exact in int16, scaled ×8 for three extra bits of
    precision) and then the Gaussian in int16. That is 4× more precise than blurring in uint8
    and about 1 ms per 728×544 frame on one core. Other input types use float32.

    With a ``window`` the absolute response is then averaged over a window (see
    :func:`window_mean`): the per-pixel LoG is dominated by noise on weak texture, its mean over a
    window is not. ``window="none"`` (the default) is the thesis' per-pixel measure.

    Parameters
    ----------
    sigma : float
        Standard deviation of the Gaussian in pixels (0 = no smoothing).
    window : {"none", "box", "gauss"}
        Aggregation of ``|LoG|`` over a window (keyword-only).
    window_px : int
        Window size (odd), pixels.

    Attributes
    ----------
    scale : float
        Response units per gray level: 8 for uint8 input, where the response is int16.
    """

    name = "log"
    scale = 8.0

    def __init__(self, sigma: float = 1.5, *, window: str = "none", window_px: int = 9) -> None:
        sigma = float(sigma)
        if not math.isfinite(sigma) or sigma < 0:
            raise ValueError(f"LoG sigma must be a finite number ≥ 0, got {sigma!r}")
        self.sigma = sigma
        self.window, self.window_px = check_window(window, window_px)
        self._ksize = gaussian_ksize(sigma) if sigma > 0 else 0
        self._lap: np.ndarray | None = None

    def __repr__(self) -> str:
        if self.window == "none":
            return f"LoG(sigma={self.sigma:g})"
        return f"LoG(sigma={self.sigma:g}, window={self.window!r}, window_px={self.window_px})"

    @property
    def halo(self) -> int:
        """Rows each side a stripe needs to come out as in the full frame (Laplacian, Gaussian, window)."""
        win = 0 if self.window == "none" else self.window_px // 2
        if self.window == "gauss":
            win = gaussian_ksize(self.window_px / math.sqrt(12.0)) // 2
        return 1 + self._ksize // 2 + win

    def __call__(self, gray: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        if gray.ndim != 2:
            raise ValueError(f"LoG expects a gray H×W image, got shape {gray.shape}")
        if gray.dtype == np.uint8:
            ddepth, dtype = cv2.CV_16S, np.int16
        else:
            ddepth, dtype = cv2.CV_32F, np.float32
            if gray.dtype != np.float32:
                gray = gray.astype(np.float32)
        if out is None or out.shape != gray.shape or out.dtype != dtype:
            out = np.empty(gray.shape, dtype)
        # In row stripes with their halo: the buffers are a stripe, the result the full frame's.
        halo, stripe = self.halo, _stripe_rows(gray.shape[0], self.halo)
        rows = min(gray.shape[0], stripe + 2 * halo)
        if (
            self._lap is None
            or self._lap.shape != (rows, gray.shape[1])
            or self._lap.dtype != dtype
        ):
            self._lap = np.empty((rows, gray.shape[1]), dtype)
            self._blur = np.empty_like(self._lap)
        if stripe == gray.shape[0]:  # one pass (a stripe of a sweep): straight into ``out``
            self._stripe(gray, ddepth, self._lap, out)
            return out
        for dst, src, crop in halo_stripes(gray.shape[0], halo, stripe):
            n = src.stop - src.start
            out[dst] = self._stripe(gray[src], ddepth, self._lap[:n], self._blur[:n])[crop]
        return out

    def _stripe(
        self, gray: np.ndarray, ddepth: int, lap: np.ndarray, blur: np.ndarray
    ) -> np.ndarray:
        cv2.Laplacian(
            gray, ddepth, dst=lap, ksize=1, scale=self.scale, borderType=cv2.BORDER_REPLICATE
        )
        if self._ksize:
            k = self._ksize
            cv2.GaussianBlur(lap, (k, k), self.sigma, dst=blur, borderType=cv2.BORDER_REPLICATE)
        else:
            blur[...] = lap
        if self.window != "none" and self.window_px > 1:
            # |LoG| into the Laplacian's buffer, its window mean back into ``blur``.
            np.abs(blur, out=lap)
            return window_mean(lap, window=self.window, window_px=self.window_px, dst=blur)
        return np.abs(blur, out=blur)


class LaplacianEnergy:
    """Local energy of the Laplacian: the squared 3×3 Laplacian, averaged over a Gaussian window.

    The squared response is what a focused edge concentrates and defocus spreads out (its sum
    over an edge's neighbourhood falls with the blur), so the windowed energy peaks at focus
    even a few pixels beside an edge — where the per-pixel LoG of the thesis peaks at the
    defocused plane whose blur reaches the pixel. The window is small (sigma 1.5 px in the default method):
    larger windows mix the depths of neighbouring surfaces.

    Parameters
    ----------
    window_sigma_px : float
        Standard deviation of the Gaussian window, pixels (> 0).
    sigma : float
        Optional pre-smoothing of the image, pixels (0 = none).

    Returns float32 energy in squared 8-bit gray levels (``scale`` 1).
    """

    name = "laplacian-energy"
    scale = 1.0

    def __init__(self, window_sigma_px: float = 1.5, *, sigma: float = 0.0) -> None:
        for label, v in (("window_sigma_px", window_sigma_px), ("sigma", sigma)):
            if not math.isfinite(float(v)) or float(v) < 0:
                raise ValueError(f"LaplacianEnergy: {label} must be a finite number ≥ 0, got {v!r}")
        if not float(window_sigma_px) > 0:
            raise ValueError(
                f"LaplacianEnergy: window_sigma_px must be > 0, got {window_sigma_px!r}"
            )
        self.window_sigma_px = float(window_sigma_px)
        self.sigma = float(sigma)
        #: The window's kernel covers ±2.5 sigma (98.8 % of its weight on each axis; the
        #: public suite's scores moved by < 1e-3 from ±3 sigma, our renderer's bundled demo
        #: 33.6 -> 34.7 mm): 9 taps at 1.5 px, not 11 — 15 % of the window's time.
        self.window_ksize = max(
            3, 2 * int(math.ceil(WINDOW_RADIUS_SIGMAS * self.window_sigma_px)) + 1
        )
        self._pre_kernel = presmoothing_kernel(self.sigma) if self.sigma > 0 else None
        self._buf: np.ndarray | None = None

    def __repr__(self) -> str:
        return f"LaplacianEnergy(window_sigma_px={self.window_sigma_px:g}, sigma={self.sigma:g})"

    @property
    def halo(self) -> int:
        """Rows each side a stripe needs to come out as in the full frame (smoothing, Laplacian, window)."""
        pre = len(self._pre_kernel) // 2 if self._pre_kernel is not None else 0
        return pre + 1 + self.window_ksize // 2

    def __call__(self, gray: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        if gray.ndim != 2:
            raise ValueError(f"LaplacianEnergy expects a gray H×W image, got shape {gray.shape}")
        if out is None or out.shape != gray.shape or out.dtype != np.float32:
            out = np.empty(gray.shape, np.float32)
        # In row stripes with their halo: the buffers are a stripe, the result the full frame's.
        halo, stripe = self.halo, _stripe_rows(gray.shape[0], self.halo)
        rows = min(gray.shape[0], stripe + 2 * halo)
        if self._buf is None or self._buf.shape != (rows, gray.shape[1]):
            self._buf = np.empty((rows, gray.shape[1]), np.float32)
            self._blur = np.empty_like(self._buf)
            self._as_float = np.empty_like(self._buf)
        if stripe == gray.shape[0]:  # one pass (a stripe of a sweep): straight into ``out``
            self._stripe(gray, self._buf, out)
            return out
        for dst, src, crop in halo_stripes(gray.shape[0], halo, stripe):
            n = src.stop - src.start
            out[dst] = self._stripe(gray[src], self._buf[:n], self._blur[:n])[crop]
        return out

    def _stripe(self, gray: np.ndarray, buf: np.ndarray, blur: np.ndarray) -> np.ndarray:
        src = gray
        if self.sigma > 0:  # straight from the frame's dtype to float32 (no converted copy)
            g = self._pre_kernel
            src = cv2.sepFilter2D(gray, cv2.CV_32F, g, g, borderType=cv2.BORDER_REPLICATE)
        if src.dtype != np.float32:
            # 8-bit luma as float32 first: OpenCV's float Laplacian is SIMD, its 8-bit -> int16
            # one a general 3×3 filter; converting and all is 1.4× faster, and exact (integers).
            src = self._as_float[: src.shape[0]]
            np.copyto(src, gray)
        cv2.Laplacian(src, cv2.CV_32F, dst=buf, ksize=1, borderType=cv2.BORDER_REPLICATE)
        cv2.multiply(buf, buf, dst=buf)
        k = self.window_ksize
        return cv2.GaussianBlur(
            buf, (k, k), self.window_sigma_px, dst=blur, borderType=cv2.BORDER_REFLECT
        )
