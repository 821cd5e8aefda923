"""Step 3 of Algorithm 1: the running best over a sweep, one frame at a time.

:class:`FocusAccumulator` keeps, per pixel, the strongest focus response so far, the index of
the frame that gave it and (optionally) that frame's colour — the all-in-focus composite.
Memory is O(H·W) whatever the number of frames. Small optional *trackers* are fed the same
arguments after each update and keep what the post-sweep stages need:

* :class:`Neighbours` — the responses of the K planes on each side of the winner (peak fits);
* :class:`CurveSum` — the sum of every frame's response (the focus curve's mean, for the
  peak-to-mean ratio).

Frames must arrive in monotonic focus-distance order (a sweep), so that the neighbours of the
winning frame in the stream are its neighbouring planes. A far-to-near sweep is flipped when the
state is taken, so a :class:`FocusState` always runs near to far.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import cv2
import numpy as np

from .frames import as_frame
from .stripes import STRIPE_ROWS, halo_stripes, stripes

__all__ = [
    "FocusAccumulator",
    "FocusState",
    "Tracker",
    "Neighbours",
    "CurveSum",
    "encode_log",
    "decode_log",
    "neighbour_window",
]


@dataclass
class FocusState:
    """What the running best keeps, near to far (index 0 = the nearest plane).

    Attributes
    ----------
    best : float32 H×W, the strongest response per pixel (the measure's units).
    index : uint8 or uint16 H×W, the frame index of the strongest response.
    composite : H×W(×3) or None, the winning frame's pixels.
    distances_mm : focus distance of each plane, increasing.
    extras : what the trackers kept, by name (``"window"``: uint8 (2K+1)×H×W log codes —
        :func:`decode_log` — of the responses of planes index−K … index+K, plane p in slot
        p mod 2K+1; or, from a short sweep, ``"planes"``: uint8 n×H×W codes of every plane —
        read either through :func:`neighbour_window`; ``"sum"``: float32 H×W).
    key : hashable; equal keys mean equal states (the sweep's identity and its measure).
    """

    best: np.ndarray
    index: np.ndarray
    composite: np.ndarray | None
    distances_mm: np.ndarray
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    key: Any = None
    #: The method whose measure made the state, as resolved for the data (its noise-adapted
    #: window), when the sweep knows it (``modar.pipeline.sweep`` sets it).
    method: Any = None

    @property
    def n_frames(self) -> int:
        return int(self.distances_mm.size)

    @property
    def shape(self) -> tuple[int, int]:
        return self.best.shape  # type: ignore[return-value]


class Tracker(Protocol):
    """An optional part of the running best: told of every frame, stripe by stripe, after the
    winners of the stripe moved."""

    name: str

    def start(self, shape: tuple[int, int]) -> None:
        """Before the first frame: the frames' H×W."""

    def update(
        self, rows: slice, response: np.ndarray, n: int, won: np.ndarray, index: np.ndarray
    ) -> None:
        """Frame ``n`` over ``rows``: its response there, the pixels it won (uint8 mask) and the
        running best's index after the update (both of the stripe only)."""

    def result(self, n_frames: int, flip: bool, index: np.ndarray, copy: bool = True) -> np.ndarray:
        """What the state keeps; ``index`` is the running best's final index (sweep order)."""


#: The neighbours' samples are kept as ``round(LOG_STEPS · (ln(response) + LOG_OFFSET))`` in uint8
#: (0 = no such plane): a quarter of the memory of float32, and the peak fits work on logs anyway.
#: A step of 1/12 in ln is 8 % of the response (0.36 dB). Codes 1 … 255 span e^-7 … e^14.25, in
#: squared gray levels 0.0009 … 1.5e6: below, a Laplacian of 0.03 gray levels (8-bit rounding
#: alone gives ~1); above, the largest energy an 8-bit image has (4 · 255)². Responses past
#: either end take the end's code. On the public suite these codes and uint16 codes at a step of
#: 1/256 gave the same MAE to ±0.001 plane (stone, backgammon, stone-shipped) and the pcb card's
#: plane RMS 1.749 -> 1.746.
LOG_STEPS = 12.0
LOG_OFFSET = 7.0
_DECODE = np.float32(np.arange(256) / LOG_STEPS - LOG_OFFSET)
_DECODE[0] = np.nan


def encode_log(
    response: np.ndarray, out: np.ndarray | None = None, scratch: np.ndarray | None = None
) -> np.ndarray:
    """uint8 codes of a float32 response (see :data:`LOG_STEPS`); never 0 (that means "none")."""
    scratch = cv2.max(response, float(np.exp(-LOG_OFFSET + 1.0 / LOG_STEPS)), dst=scratch)
    cv2.log(scratch, dst=scratch)
    # 12·ln + 84 ≥ 1 after the clamp, so the absolute value is a no-op: the one-input scale and
    # round (the same codes as a weighted add, 20 % faster).
    return cv2.convertScaleAbs(scratch, dst=out, alpha=LOG_STEPS, beta=LOG_STEPS * LOG_OFFSET)


def decode_log(codes: np.ndarray) -> np.ndarray:
    """ln(response) as float32 from :func:`encode_log` codes; NaN where the code is 0 (no plane)."""
    return _DECODE[codes]


class Neighbours:
    """The responses of the ``k`` planes on each side of each pixel's winner, as log codes.

    Two stores, one result for the peak fit (:func:`neighbour_window`):

    * ``n_frames`` given and at most ``3k`` (a short sweep): every frame's codes, n×H×W uint8,
      one encode per frame and nothing else; the state holds them as ``extras["planes"]``.
    * otherwise a circular window of ``m = 2k + 1`` slots: frame ``f``'s codes go to slot
      ``f mod m`` of the pixels still *live* — whose winner is at most ``k`` frames back, so that
      ``f`` lies in its window — with one masked copy a frame. A winner that stays the winner
      stops being written ``k`` frames later, its slots holding exactly planes index−k …
      index+k. A new winner's planes before are there if the pixel was live at the frame
      before; a pixel that wins again after more than ``k`` frames takes them from a ring of
      every pixel's last ``k`` frames (skipped in stripes where none did). The state holds the
      slots as ``extras["window"]``, near to far (a far-to-near sweep's slots are reordered).

    The memory is ``min(n, 3k + 1)`` bytes a pixel (and one for the live mask), whatever the
    number of frames; the temporaries are a stripe (:mod:`modar.stripes`). The circular window
    replaced a window of 2k planes filled by 2k masked copies a frame: the default's 1456×1088
    streaming 8.9 -> 7.9 ms a frame in one A/B run (k = 5; +3 bytes a pixel).
    """

    def __init__(self, k: int, n_frames: int | None = None) -> None:
        if isinstance(k, bool) or int(k) != k or not 1 <= k <= 16:
            raise ValueError(f"neighbours: k must be an integer in 1 … 16, got {k!r}")
        if n_frames is not None and (
            isinstance(n_frames, bool) or int(n_frames) != n_frames or n_frames < 1
        ):
            raise ValueError(
                f"neighbours: n_frames must be a positive integer or None, got {n_frames!r}"
            )
        self.k = int(k)
        self.n_frames = None if n_frames is None else int(n_frames)
        self.every_plane = self.n_frames is not None and self.n_frames <= 3 * self.k
        self.name = "planes" if self.every_plane else "window"
        self._planes: np.ndarray | None = None

    def start(self, shape: tuple[int, int]) -> None:
        rows = min(STRIPE_ROWS, shape[0])
        self._scratch = np.empty((rows, shape[1]), np.float32)
        if self.every_plane:
            self._planes = np.zeros((self.n_frames, *shape), np.uint8)
            return
        self._planes = np.zeros((2 * self.k + 1, *shape), np.uint8)  # frame f in slot f mod m
        self._ring = np.zeros((self.k, *shape), np.uint8)  # every pixel's frame f in slot f mod k
        self._live = np.zeros(shape, np.uint8)  # 255: the last frame went to the pixel's slots
        self._gap = np.empty((rows, shape[1]), np.uint8)

    def update(
        self, rows: slice, response: np.ndarray, n: int, won: np.ndarray, index: np.ndarray
    ) -> None:
        r = rows.stop - rows.start
        if self.every_plane:
            if n >= self.n_frames:
                raise ValueError(f"neighbours: frame {n} of a sweep of {self.n_frames} frames")
            encode_log(response, out=self._planes[n][rows], scratch=self._scratch[:r])
            return
        k, slots, ring, live = self.k, self._planes, self._ring, self._live[rows]
        m = slots.shape[0]
        if n > k + 1:  # before, every pixel was live (any winner within k frames)
            # Winners whose slots missed frame n − 1: frames n − k … n − 1 from the ring (its
            # slot n mod k still holds frame n − k).
            gap = cv2.subtract(won, live, dst=self._gap[:r])
            if cv2.countNonZero(gap):
                for j in range(1, k + 1):
                    cv2.copyTo(ring[(n - j) % k][rows], gap, slots[(n - j) % m][rows])
        codes = encode_log(response, out=ring[n % k][rows], scratch=self._scratch[:r])
        cv2.compare(index, n - k, cv2.CMP_GE, dst=live)  # frame n within the winner's window
        cv2.copyTo(codes, live, slots[n % m][rows])

    def result(self, n_frames: int, flip: bool, index: np.ndarray, copy: bool = True) -> np.ndarray:
        """Every plane's codes (n×H×W, near to far), or the circular window: uint8 m×H×W, plane
        p's codes in slot p mod m for the planes index−k … index+k (other slots: stale; read
        through :func:`neighbour_window`). ``copy=False`` hands over the tracker's own array (the
        sweep is over) and frees the ring."""
        assert self._planes is not None
        if self.every_plane:  # the frames so far (a state taken mid-sweep has fewer)
            out = self._planes[:n_frames].copy() if copy else self._planes[:n_frames]
            return out[::-1] if flip else out
        m = self._planes.shape[0]
        # Near to far, plane p is sweep frame n − 1 − p: slot s takes slot (n − 1 − s) mod m.
        order = [(n_frames - 1 - s) % m for s in range(m)] if flip else list(range(m))
        if copy:
            return self._planes[order]
        del self._ring, self._live
        out = self._planes
        for s, t in enumerate(order):  # a reflection: pairs of slots swap
            if s < t:
                held = out[s].copy()
                out[s] = out[t]
                out[t] = held
        return out


def neighbour_window(state: FocusState, k: int, rows: slice) -> np.ndarray:
    """uint8 (2k+1)×rows×W log codes of planes index−k … index+k over ``rows`` of a state (0: no
    such plane or the winner itself), from either store of :class:`Neighbours`; ``None`` when the
    sweep kept no neighbours, or fewer than ``k`` on each side."""
    window = state.extras.get("window")
    store = window if window is not None else state.extras.get("planes")
    if store is None or (window is not None and window.shape[0] < 2 * k + 1):
        return None
    # slot[j + k, i]: where plane i + j of a pixel won by plane i is (the zero plane past the
    # store where there is no such plane): slot (i + j) mod m of the circular window, or
    # plane i + j itself.
    n, m = state.n_frames, store.shape[0]
    planes = np.arange(n)[None, :] + np.arange(-k, k + 1)[:, None]
    slot = np.where((planes >= 0) & (planes < n), planes % m, m)
    index = state.index[rows]
    # One mask per winning plane and its 2k masked copies, or one remap per offset: the masks win
    # while there are few planes (n·2k copies against 2k remaps). 64×2048 stripes, one thread:
    # the pcb's 7 planes 2.31 -> 0.87 ms, 10 planes 2.38 -> 1.08 ms; the stone's 34 planes,
    # 1000 wide, 1.18 -> 2.44 ms (so the remap there).
    if index.dtype == np.uint8 and n <= 2 * k + 1:
        return _gather_masked(store[:, rows], index, k, slot)
    return _gather(store[:, rows], index, k, slot)


def _gather_masked(planes: np.ndarray, index: np.ndarray, k: int, slot: np.ndarray) -> np.ndarray:
    """:func:`_gather` for an 8-bit index and few planes: the pixels won by each plane at once, a
    masked copy of each of their neighbour planes (the same result)."""
    m, (r, w) = planes.shape[0], index.shape
    out = np.zeros((2 * k + 1, r, w), planes.dtype)
    lut, won = np.zeros(256, np.uint8), np.empty((r, w), np.uint8)
    for i in range(slot.shape[1]):
        lut[i] = 255
        cv2.LUT(index, lut, dst=won)
        lut[i] = 0
        if not cv2.countNonZero(won):
            continue
        for j in range(-k, k + 1):
            s = int(slot[j + k, i])
            if j and s < m:
                cv2.copyTo(planes[s], won, out[k + j])
    return out


#: cv2.remap's limit on its source's rows and columns (SHRT_MAX).
_REMAP_MAX = 32767


def _gather(planes: np.ndarray, index: np.ndarray, k: int, slot: np.ndarray) -> np.ndarray:
    """``out[k + j] = planes[slot[k + j, index]]`` per pixel of a stripe (j = −k … k, j ≠ 0;
    slot ``len(planes)`` reads 0; the winner's own row stays 0). One gather per offset from the
    stripe's planes and a zero plane stacked as one tall image: a nearest-neighbour remap at
    whole-pixel rows (exact), 1.5× NumPy's flat take, which serves images past remap's limit."""
    n, (r, w) = planes.shape[0], index.shape
    out = np.zeros((2 * k + 1, r, w), planes.dtype)
    tall = np.zeros(((n + 1) * r, w), planes.dtype)
    tall[: n * r] = planes.reshape(n * r, w)
    if max((n + 1) * r, w) >= _REMAP_MAX:
        flat, base = tall.reshape(-1), np.arange(r * w, dtype=np.intp).reshape(r, w)
        for j in range(-k, k + 1):
            if j:
                at = slot[j + k].astype(np.intp).take(index) * (r * w) + base
                np.take(flat, at, out=out[k + j])
        return out
    map_x = np.broadcast_to(np.arange(w, dtype=np.float32), (r, w)).copy()
    ramp = np.repeat(np.arange(r, dtype=np.float32)[:, None], w, axis=1)
    map_y = np.empty((r, w), np.float32)
    lut = np.zeros(256, np.float32)  # an 8-bit index looks its row up (2.3x NumPy's take)
    for j in range(-k, k + 1):
        if j:
            first_row = slot[j + k].astype(np.float32) * np.float32(r)
            if index.dtype == np.uint8:
                lut[: first_row.size] = first_row
                cv2.add(cv2.LUT(index, lut, dst=map_y), ramp, dst=map_y)
            else:
                np.add(first_row.take(index), ramp, out=map_y)
            cv2.remap(tall, map_x, map_y, cv2.INTER_NEAREST, dst=out[k + j])
    return out


class CurveSum:
    """The sum of every frame's response (``sum / n_frames`` is the focus curve's mean)."""

    name = "sum"

    def __init__(self) -> None:
        self._sum: np.ndarray | None = None

    def start(self, shape: tuple[int, int]) -> None:
        self._sum = np.zeros(shape, np.float32)

    def update(
        self, rows: slice, response: np.ndarray, n: int, won: np.ndarray, index: np.ndarray
    ) -> None:
        total = self._sum[rows]
        cv2.add(total, response, dst=total, dtype=cv2.CV_32F)

    def result(self, n_frames: int, flip: bool, index: np.ndarray, copy: bool = True) -> np.ndarray:
        assert self._sum is not None
        return self._sum.copy() if copy else self._sum


class FocusAccumulator:
    """Fold focus responses in, one frame at a time; keep the running best.

    Each frame is folded in row stripes (:mod:`modar.stripes`): the masks are a stripe, and
    :meth:`add_frame` measures the frame stripe by stripe too, so that no full-frame response,
    gray copy or mask exists at any time — only the running best, the composite and what the
    trackers keep.

    Parameters
    ----------
    keep_composite : bool
        Also keep the winning frame's pixels (the all-in-focus composite).
    trackers : sequence of Tracker
        Optional extras, e.g. ``[Neighbours(5), CurveSum()]``.
    key : hashable, optional
        Identity of this sweep and its measure, passed on to the state (for caches).

    Examples
    --------
    >>> acc = FocusAccumulator(trackers=[CurveSum()])
    >>> for image, d in zip(frames, distances):          # doctest: +SKIP
    ...     acc.add_frame(image, measure, d)              # or acc.add(measure(to_gray(image)), image, d)
    >>> state = acc.state()                               # doctest: +SKIP
    """

    def __init__(self, *, keep_composite: bool = True, trackers: Any = (), key: Any = None) -> None:
        self.keep_composite = bool(keep_composite)
        self.trackers = list(trackers)
        self.key = key
        self.distances_mm: list[float] = []
        self._best: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return len(self.distances_mm)

    def _where(self, distance_mm: float) -> str:
        return f"frame {self.n_frames} ({distance_mm} mm)"

    def _check(self, shape: tuple[int, ...], image: np.ndarray | None, distance_mm: float) -> None:
        n, where = self.n_frames, self._where(distance_mm)
        if not np.isfinite(distance_mm) or distance_mm <= 0:
            raise ValueError(f"{where}: focus distance must be positive and finite")
        d = self.distances_mm
        if n >= 1 and distance_mm == d[-1]:
            raise ValueError(f"{where}: same focus distance as the frame before")
        if n >= 2 and (distance_mm - d[-1]) * (d[1] - d[0]) < 0:
            raise ValueError(
                f"{where}: frames must arrive in monotonic focus-distance order (previous {d[-1]} mm)"
            )
        if len(shape) == 2 and shape[1] < 2:
            # (OpenCV would read a 4×1 or 1×1 stripe as the scalar it is compared with)
            raise ValueError(f"{where}: frames must be at least 2 pixels wide, got {tuple(shape)}")
        if self._best is not None and tuple(shape) != self._best.shape:
            raise ValueError(
                f"{where}: shape {tuple(shape)} differs from the first frame's {self._best.shape}"
            )
        if image is not None and image.shape[:2] != tuple(shape):
            raise ValueError(
                f"{where}: image shape {image.shape} does not match its response {tuple(shape)}"
            )
        if self.keep_composite and image is None:
            raise ValueError(
                f"{where}: an image is needed for the composite (or keep_composite=False)"
            )
        if (
            self._composite is not None
            and image is not None
            and (image.shape != self._composite.shape or image.dtype != self._composite.dtype)
        ):
            raise ValueError(
                f"{where}: {image.dtype}{image.shape} differs from the first frame's "
                f"{self._composite.dtype}{self._composite.shape}"
            )

    def _check_response(self, response: np.ndarray, distance_mm: float) -> None:
        if response.ndim != 2 or response.dtype != np.float32:
            raise ValueError(
                f"{self._where(distance_mm)}: the focus response must be float32 H×W, got "
                f"{response.dtype}{response.shape}"
            )

    _composite: np.ndarray | None = None
    _taken = False

    def _begin(self, shape: tuple[int, int], image: np.ndarray | None) -> np.ndarray | None:
        """Checks done: the frame normalised, the arrays made on the first frame."""
        if self._taken:
            raise ValueError(
                "this sweep's state was taken without a copy (state(copy=False)): start a new accumulator"
            )
        if self._best is None:
            rows = min(STRIPE_ROWS, shape[0])
            self._best = np.full(shape, -np.inf, np.float32)
            self._index = np.zeros(shape, np.uint8)
            self._won = np.empty((rows, shape[1]), np.uint8)  # masks of a stripe
            self._const = np.empty((rows, shape[1]), np.uint8)
            if self.keep_composite:
                self._composite = np.array(image, copy=True)
            for tracker in self.trackers:
                tracker.start(shape)
        if self.n_frames == 255:
            self._index, self._const = self._index.astype(np.uint16), self._const.astype(np.uint16)
        return image

    def _fold(self, rows: slice, response: np.ndarray, image: np.ndarray | None, cmp: int) -> None:
        """One stripe of frame ``n_frames``: the running best, its index, the composite, trackers."""
        n, r = self.n_frames, rows.stop - rows.start
        won, const, best, index = (
            self._won[:r],
            self._const[:r],
            self._best[rows],
            self._index[rows],
        )
        cv2.compare(response, best, cmp, dst=won)
        cv2.max(response, best, dst=best)
        # Masked copies through OpenCV: numpy's where= is far slower on a random mask.
        const.fill(n)
        cv2.copyTo(const, won, index)
        if self._composite is not None:
            cv2.copyTo(image[rows], won, self._composite[rows])
        for tracker in self.trackers:
            tracker.update(rows, response, n, won, index)

    def _compare(self, distance_mm: float) -> int:
        # Ties go to the nearer plane whichever way the sweep runs.
        far_to_near = self.n_frames >= 1 and distance_mm < self.distances_mm[0]
        return cv2.CMP_GE if far_to_near else cv2.CMP_GT

    def _frame(self, image: Any) -> np.ndarray | None:
        if image is None:
            return None
        like = None if self._composite is None else self._composite.dtype
        return as_frame(image, name=f"frame {self.n_frames}", like=like)

    def add(self, response: np.ndarray, image: np.ndarray | None, distance_mm: float) -> None:
        """Fold one frame's focus response (float32 H×W) and its pixels in (normalised by
        :func:`modar.frames.as_frame`: C order, uint8 / uint16 / float32, one dtype per sweep)."""
        response = np.asarray(response)
        image = self._frame(image)
        self._check_response(response, distance_mm)
        self._check(response.shape, image, distance_mm)
        image = self._begin(response.shape, image)
        cmp = self._compare(distance_mm)
        for rows in stripes(response.shape[0]):
            self._fold(rows, response[rows], image, cmp)
        self.distances_mm.append(float(distance_mm))

    def add_frame(self, image: np.ndarray, measure: Any, distance_mm: float) -> None:
        """Measure a frame (its luma, :func:`modar.focus.to_gray`) and fold it in, stripe by
        stripe: ``measure`` runs on each stripe widened by its ``halo`` rows, which gives the
        full-frame response exactly (the measures of :mod:`modar.focus` have one). A measure
        without a ``halo`` runs on the whole frame."""
        from .focus import to_gray

        image = self._frame(image)
        if image is None:
            raise ValueError(f"{self._where(distance_mm)}: add_frame needs the frame's pixels")
        halo = getattr(measure, "halo", None)
        if halo is None:
            self.add(measure(to_gray(image)), image, distance_mm)
            return
        shape = image.shape[:2]
        self._check(shape, image, distance_mm)
        cmp = self._compare(distance_mm)
        for rows, src, crop in halo_stripes(shape[0], int(halo)):
            response = measure(to_gray(image[src]))[crop]
            self._check_response(response, distance_mm)
            if rows.start == 0:
                image = self._begin(shape, image)
            self._fold(rows, response, image, cmp)
        self.distances_mm.append(float(distance_mm))

    def state(self, *, copy: bool = True) -> FocusState:
        """A snapshot, near to far: copies (the accumulator can go on), or with ``copy=False``
        the accumulator's own arrays, without a second copy in memory (the sweep is over: add
        no more frames)."""
        n = self.n_frames
        if self._best is None or n < 2:
            raise ValueError(f"depth from focus needs at least 2 frames, got {n}")
        if self._taken:
            raise ValueError("this sweep's state was already taken without a copy")
        flip = self.distances_mm[-1] < self.distances_mm[0]
        keep = (lambda a: a.copy()) if copy else (lambda a: a)
        index = keep(self._index)
        distances = np.asarray(self.distances_mm, np.float64)
        if flip:
            index = (n - 1 - index.astype(np.int32)).astype(index.dtype)
            distances = distances[::-1].copy()
        extras = {t.name: t.result(n, flip, self._index, copy) for t in self.trackers}
        composite = None if self._composite is None else keep(self._composite)
        best = keep(self._best)
        if not copy:
            self._taken = True
        return FocusState(best, index, composite, distances, extras, self.key)
