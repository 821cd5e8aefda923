"""Depth from focus: Algorithm 1 of the thesis, in six calls (``sweep`` and ``refine``).

1. acquire a stack — frames one at a time (a list, a generator, a camera, a stack on disk);
2. focus measure — each frame's response (the thesis: |LoG|; the default: Laplacian energy);
3. running best — per pixel the strongest response, its frame, the composite (O(H·W) memory);
4. peak and threshold — the winning plane (the thesis) or the focus curve's sub-plane peak, and
   the pixels whose peak counts as measured;
5. plane index → focus setting → distance in focus (mm);
6. depth map: the dense one filled, then fitted where it is one smooth surface (the point
   cloud follows in :mod:`modar.cloud`).

The CLI, the viewer and the benchmarks all run these two functions; the post-sweep stages go
through one :class:`~modar.memo.Memo`, so a viewer that moves one slider reruns only what depends
on it. A :class:`~modar.method.Method` is five frozen configs; ``PRESETS`` names three.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

import numpy as np

from .depthmap import DepthResult, depth_maps, index_to_mm, peak_mm
from .focus import to_gray
from .frames import as_frame
from .memo import Memo
from .method import (
    MeasureConfig,
    Method,
    for_frame,
    get_method,
    make_measure,
)
from .stages import fill_guide, fill_median, fit_peak, select
from .sweep import CurveSum, FocusAccumulator, FocusState, Neighbours

__all__ = [
    "sweep",
    "refine",
    "accumulator",
    "measure_frame",
    "depth_from_stack",
    "depth_from_focus",
    "DepthResult",
    "index_to_mm",
]


def accumulator(
    method: str | Method = "default",
    *,
    key: Any = None,
    n_frames: int | None = None,
    curve_sum: bool = True,
) -> FocusAccumulator:
    """Step 3's running best with the trackers ``method``'s stages need. ``key`` names the sweep
    (its frames); the state's key adds the measure, so equal keys mean equal states. A sweep
    that knows its length (``n_frames``) lets a short one keep every plane's codes, the smaller
    store (:class:`~modar.sweep.Neighbours`). ``curve_sum=False``: no focus-curve sum (4 bytes a
    pixel), for a one-shot run whose selection does not read the peak's dB."""
    m = get_method(method)
    k = m.peak.neighbours
    trackers = ([Neighbours(k, n_frames)] if k else []) + ([CurveSum()] if curve_sum else [])
    return FocusAccumulator(
        trackers=trackers, key=(key or uuid.uuid4().hex, m.measure, k, curve_sum)
    )


def measure_frame(
    image: np.ndarray, measure: Callable[[np.ndarray], np.ndarray], config: MeasureConfig
) -> np.ndarray:
    """Step 2 on one frame: its luma measured (8-bit frames stay 8-bit: rounding the luma moved no
    score of the public suite, and a float copy of a colour frame costs 12 bytes a pixel)."""
    return measure(to_gray(image))


def sweep(
    frames: Iterable[np.ndarray],
    distances_mm: Sequence[float],
    method: str | Method = "default",
    *,
    key: Any = None,
    progress: Callable[[int, int], None] | None = None,
    curve_sum: bool = True,
) -> FocusState:
    """Steps 1–3: every frame measured and folded into the running best, one at a time. A
    noise-adaptive measure takes its pre-smoothing from the first frame's noise (the state's key and
    ``refine``'s result carry the resolved method)."""
    m = get_method(method)
    acc = measure = None
    total = len(distances_mm)
    like = None  # the first frame's dtype: one sweep keeps one
    for n, image in enumerate(frames):  # 1. acquire
        if n >= total:
            raise ValueError(f"more than {total} frames for {total} focus distances")
        image = as_frame(image, name=f"frame {n}", like=like)
        like = image.dtype
        if acc is None:
            m = for_frame(m, image)
            acc = accumulator(m, key=key, n_frames=total, curve_sum=curve_sum)
            measure = make_measure(m.measure)
        # 2. focus measure and 3. running best, stripe by stripe (no full-frame response)
        acc.add_frame(image, measure, distances_mm[n])
        del image  # not held while the next frame is read
        if progress is not None:
            progress(acc.n_frames, total)
    if acc is None or acc.n_frames != total:
        raise ValueError(
            f"got {0 if acc is None else acc.n_frames} frames for {total} focus distances"
        )
    state = acc.state(copy=False)
    state.method = m
    return state


def refine(
    state: FocusState,
    method: str | Method = "default",
    *,
    memo: Memo | None = None,
    release: bool = False,
    after_peak: Callable[[FocusState], None] | None = None,
) -> DepthResult:
    """Steps 4–6 from a sweep's state (cheap to rerun with other thresholds through ``memo``).
    ``release``: a one-shot run (the CLI) — the state is spent: each of its arrays is dropped
    from it as soon as no later stage reads it (the neighbour codes after the peak fit, the
    running best and the curve's sum after the selection), so that the fill and index → mm run
    without them; only ``composite`` and ``distances_mm`` remain. ``after_peak(state)`` is told
    once the peak is fitted (and the codes dropped): the CLI starts writing the composite then."""
    m = get_method(method)
    made = getattr(state, "method", None)
    if made is not None and m.measure.noise_adaptive and made.measure.kind == m.measure.kind:
        m = m.replace(measure=made.measure)  # report the window the sweep resolved for these frames
    memo = Memo() if memo is None else memo
    peak = memo.run(fit_peak, state, m.peak)  # 4. peak and threshold
    if release:
        _release(state, "window", "planes")
    if after_peak is not None:
        after_peak(state)
    valid = memo.run(select, state, peak, m.select)
    if release:
        _release(state, "sum", "best", "index")  # the fill reads the composite only
    guide = memo.run(fill_guide, state, m.fill)  # the composite's part: a threshold keeps it
    coarse = memo.run(fill_median, state, peak, valid, guide, m.fill)
    # 5. index → setting → distance: the peak's once per peak (a threshold does not change it),
    # the fill's on its coarse grid, or the surface fit's map whole; 6. the depth maps.
    distances = memo.run(peak_mm, state, peak, ())
    t0 = time.perf_counter()
    index, depth, sparse = depth_maps(state, peak, valid, coarse, distances, m.fill, m.surface)
    to_full_s = time.perf_counter() - t0
    timings = {f"{k}_s": memo.timings_s.get(k, 0.0) for k in ("fit_peak", "select")}
    fill_s = sum(memo.timings_s.get(k, 0.0) for k in ("fill_guide", "fill_median"))
    timings["fill_s"] = fill_s + to_full_s
    return DepthResult(
        depth, sparse, index, valid, peak.peak_db, state.composite, state.distances_mm, m, timings
    )


def _release(state: FocusState, *names: str) -> None:
    """Drop arrays of a spent state (a one-shot refine): its extras, or its ``best`` / ``index``."""
    for name in names:
        if name in ("best", "index"):
            setattr(state, name, None)
        else:
            state.extras.pop(name, None)


def depth_from_stack(
    stack: Any,
    method: str | Method = "default",
    *,
    progress: Callable[[int, int], None] | None = None,
    after_peak: Callable[[FocusState], None] | None = None,
) -> tuple[DepthResult, Any]:
    """All six steps on a :class:`~modar.stack.FocalStack` (frames read one at a time), with the
    frames registered first as the method says; returns the result and the registration.
    ``after_peak``: see :func:`refine` (the state's composite is final then)."""
    from .prefetch import prefetched
    from .register import register_stack, warp_frames

    m = get_method(method)
    reg = register_stack(stack, m.measure.registration)
    images = stack.iter_images()
    if reg is not None:  # the noise of the first frame as recorded: a registration smooths it
        first = [next(images)]  # (unregistered, the sweep resolves it on that frame)
        m = for_frame(m, first[0])
        images = _after(first, images)  # decoded once
    frames = prefetched(warp_frames(images, reg))  # decoded one ahead, on a thread
    # One shot: the focus curve's sum only when the selection reads the peak's dB.
    need_sum = m.select.min_peak_db > 0
    state = sweep(frames, list(stack.distances_mm), m, progress=progress, curve_sum=need_sum)
    return refine(state, m, release=True, after_peak=after_peak), reg


def _after(first: list[np.ndarray], rest: Iterator[np.ndarray]) -> Iterator[np.ndarray]:
    """``first``'s one frame, then ``rest``: the list is emptied as it is yielded, so the frame is
    not held while the others are measured."""
    yield first.pop()
    yield from rest


def depth_from_focus(
    frames: Iterable[np.ndarray],
    distances_mm: Sequence[float],
    method: str | Method = "default",
    **kw: Any,
) -> DepthResult:
    """All six steps in one call."""
    return refine(sweep(frames, distances_mm, method, **kw), method)
