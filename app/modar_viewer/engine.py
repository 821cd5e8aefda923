"""The viewer's engine: the caches and the one worker thread that does the work.

GUI callbacks only call :meth:`Engine.set` (record the new value, wake the worker) or queue an
action (:meth:`Engine.capture`, :meth:`Engine.save_stack`, :meth:`Engine.open_stack`). The worker
takes the latest parameters and runs a :class:`~.viewpass.ViewPass`, which recomputes only what
they invalidate and hands a complete :class:`~.params.View` to the *sink* (the GUI), which updates
the viser handles in one atomic batch.

Two kinds of cache. Before the sweep, the engine keeps each frame's pixels (and, when the
method registers the frames, their warped copies), its focus response for one
:class:`~modar.method.MeasureConfig` at a time, and the last sweep's state,
keyed by :func:`modar.pipeline.accumulator` (the frames it folded and their measure). After the
sweep everything goes through one :class:`~modar.memo.Memo` (:attr:`Engine.memo`), keyed by each
stage's config and its inputs' keys. What each change costs:

==========================  ===================================================================
change                      work
==========================  ===================================================================
lens setting                one frame (recorded: cached; live: the lens moves, settles, one grab;
                            simulated: one render) and its response
measure / sigma             every selected frame's response (cached per frame for that measure;
                            measured on the helper thread one frame ahead of the accumulator)
sweep range / planes /      the accumulator over the cached responses (no focus measure); a peak
peak model                  model keeps as many neighbours as it fits over
threshold / fill            the selection and the fill (the peak fit is reused from the memo) +
                            cloud + pictures
dense | sparse              cloud + pictures (both maps come from the same refine)
mark rejected               the depth picture (hatching) + the cloud (its colours tinted)
compare on                  the thesis' own sweep of the selected frames (once per selection;
                            none when the method is the thesis), its stages, picture and cloud;
                            off: nothing
colormap / depth range      pictures (+ cloud colours when colouring by depth)
max points / colour by      cloud + overhead picture
point size                  nothing but the handle
==========================  ===================================================================

Latest values win: the worker checks between frames and stages whether the parameters moved on,
and if so drops the pass (the caches keep what was done) and starts over with the new values, so
the GUI never shows a result computed from a mix of old and new parameters. While a control is
being dragged (changes less than ``settle_s`` apart) the cloud is a decimated preview; the full
cloud follows once the control has been still for ``settle_s``.
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import math
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from modar.heap import release_free_memory
from modar.memo import Memo
from modar.method import PRESETS, MeasureConfig
from modar.pipeline import measure_frame
from modar.register import Registration, register_stack, warp
from modar.stack import FocalStack

from . import compute
from .params import (
    MAX_CAPTURE_PLANES,
    THRESHOLD_FIELDS,
    Params,
    PublishRecord,
    SourceInfo,
    Tuning,
    View,
    default_params,
    switch_measure,
    switch_method,
)
from .sources import SETTING_LABELS, Source, SweepCancelled, frame_settings, open_recorded
from .viewpass import ViewPass, add_time, one_line

__all__ = ["Engine", "Sink"]


#: Seconds without a change after which the worker gives the freed heap back to the system
#: (``malloc_trim``; after a pass that swept, at once). Trimming after every pass made the next
#: one fault its pages in afresh: a threshold change on the 3 MP pcb stack 146 -> 135 ms (median
#: of 9) when it reuses them.
TRIM_IDLE_S = 1.0

#: What the memo may hold (bytes of arrays): about two settings' results of a 3 MP stack.
MEMO_BYTES = 192 * 2**20


class _Stale(Exception):
    """The parameters changed under a pass: drop it (caches keep what was done)."""


Sink = Callable[[View, frozenset[str]], None]


class Engine:
    """State, caches and the worker thread of the viewer.

    Parameters
    ----------
    source : Source
        Where the frames come from. A simulated or live source is swept once at start. The
        engine owns it: :meth:`stop` (and opening another stack) calls its ``close()``, if it
        has one, which puts a live rig's lens in standby.
    params : Params, optional
        Initial parameters (default: :func:`default_params`).
    sink : callable, optional
        ``sink(view, changed)`` is called by the worker after each pass, with the names of the
        :class:`View` fields that changed. It runs on the worker thread.
    settle_s : float
        A control still for this long counts as settled: the full cloud replaces the preview.
    preview_points : int
        Points of the cloud while a control is being dragged.
    opencv_threads : int or None
        Sets OpenCV's thread pool (process-wide; ``None`` leaves it alone). The engine runs its
        own two threads (the worker and a helper that measures frames one ahead); OpenCV
        splitting each small call over the same two cores as well costs more than it gains:
        threshold latency on the demo 59.6 → 44.2 ms (median of 9) with 1.
    """

    def __init__(
        self,
        source: Source,
        *,
        params: Params | None = None,
        sink: Sink | None = None,
        settle_s: float = 0.25,
        preview_points: int = 40_000,
        opencv_threads: int | None = 1,
    ) -> None:
        self.settle_s = float(settle_s)
        self.preview_points = int(preview_points)
        self._sink = sink
        self._cond = threading.Condition()
        self._source = source
        self._params = params or default_params(source)
        self._gen = 0  # bumped by every parameter change
        self._done_gen = -1  # generation of the last finished (or failed) pass
        self._actions: collections.deque[tuple[str, Callable[[], None]]] = collections.deque()
        self._stop = False
        self._idle = False
        self._last_change_t = time.perf_counter()
        self._burst = False  # the newest change came soon after the previous one (a drag)
        self._threshold_drag = False  # ... and it moved only threshold-type controls
        self._settle_at: float | None = None
        self._trim_at: float | None = None  # when the freed heap goes back (see TRIM_IDLE_S)
        self._thread: threading.Thread | None = None
        self._view = View()
        self.last_publish: PublishRecord | None = None
        self.publish_log: collections.deque[PublishRecord] = collections.deque(
            maxlen=1000
        )  # for benchmarks
        self.measure_calls = 0  # focus measures computed (tests check the caches with it)
        #: The one cache of everything after the sweep (steps 4–6, pictures, cloud, focus curve),
        #: bounded in bytes: a 728×544 stack keeps dozens of settings, a 3 MP one a few.
        self.memo = Memo(max_bytes=MEMO_BYTES)
        self._count_lock = threading.Lock()
        self._capture_error: str | None = None  # why the last capture failed, if it did
        self._tuning: Tuning = {}  # the user's sigma / threshold per measure (survive a switch)
        # After a failed sweep the lens stays in standby until the lens setting is changed: the
        # live frame is not grabbed again at this setting (None: no hold).
        self._live_hold: float | None = None
        self._live_epoch = 0  # bumped by a failed sweep: the cached live frame is history
        # One helper thread for work that overlaps the worker's (OpenCV and numpy release the GIL).
        self._helper = concurrent.futures.ThreadPoolExecutor(
            1, thread_name_prefix="modar-viewer-helper"
        )
        if opencv_threads is not None:
            cv2.setNumThreads(int(opencv_threads))
        self._reset_caches()
        if source.stack is None and source.can_capture:
            self._actions.append(("capture", self._capture_now))

    # ------------------------------------------------------------------ public API (any thread)
    @property
    def params(self) -> Params:
        with self._cond:
            return self._params

    @property
    def view(self) -> View:
        """The last published view (immutable)."""
        return self._view

    @property
    def source(self) -> Source:
        return self._source

    def connect(self, sink: Sink | None) -> None:
        """Send every later view to ``sink(view, changed)`` (on the worker thread)."""
        self._sink = sink

    def set(self, **changes: Any) -> None:
        """Record new parameter values and wake the worker; unchanged values are ignored."""
        with self._cond:
            new = dataclasses.replace(self._params, **changes)
            if new == self._params:
                return
            changed = {k for k in changes if getattr(new, k) != getattr(self._params, k)}
            self._params = new
            self._bump_locked()
            # A drag of a threshold-type control: its previews may skip the fill (see ViewPass.depth).
            self._threshold_drag = self._burst and changed <= THRESHOLD_FIELDS

    def capture(self) -> None:
        """Queue a sweep of the current range (simulated / live sources)."""
        self._queue("capture", self._capture_now)

    def save_stack(
        self,
        path: str,
        *,
        overwrite: bool = False,
        name: str | None = None,
        on_error: Callable[[Exception], None] | None = None,
    ) -> None:
        """Queue writing the frames of the current sweep to the stack folder ``path`` (atomic).

        ``name`` is how messages call the folder (default its absolute path); with
        ``on_error``, a failure goes there instead of the status every visitor sees.
        """
        self._queue("save", _answered(lambda: self._save_now(path, overwrite, name), on_error))

    def open_stack(
        self,
        path: str,
        *,
        name: str | None = None,
        on_error: Callable[[Exception], None] | None = None,
    ) -> None:
        """Queue replacing the source by the recorded stack at ``path``.

        ``name`` and ``on_error`` as for :meth:`save_stack`."""
        self._queue("open", _answered(lambda: self._open_now(path, name), on_error))

    def pick_ray(
        self, origin: tuple[float, float, float], direction: tuple[float, float, float]
    ) -> bool:
        """Select the pixel under a click ray (3D view, metres); ``False`` when it hits no point."""
        view = self._view
        if view.cloud_points_m is None or view.K is None or view.result is None:
            return False
        px = compute.pick_pixel(
            origin, direction, view.cloud_points_m, view.K, view.result.depth_mm.shape
        )
        if px is None:
            return False
        self.set(pick_px=px)
        return True

    def export(self, kind: str) -> tuple[str, bytes]:
        """File name and bytes of an export of the last result (see :data:`compute.EXPORTS`)."""
        view = self._view
        if view.result is None or view.K is None:
            raise ValueError("nothing to export yet: no depth result")
        return compute.export_bytes(kind, view.result, view.K)

    def select_method(self, name: str) -> str | None:
        """Switch to the preset ``name``: every method control takes the preset's value, except a
        sigma and threshold the user tuned for its measure (:func:`~.params.switch_method`).
        Returns what the switch kept, restored or reset (also the status' message), or ``None``."""
        if name not in PRESETS:
            raise ValueError(f"unknown depth method {name!r}; known: {', '.join(PRESETS)}")
        return self._switch(switch_method, name)

    def select_measure(self, kind: str) -> str | None:
        """Switch the focus measure: sigma and threshold take its own values (their units change)
        or the ones the user set under it before; returns the note as :meth:`select_method`."""
        return self._switch(switch_measure, kind)

    def _switch(self, how: Callable[[Params, Tuning, str], Any], target: str) -> str | None:
        with self._cond:
            changes, self._tuning, note = how(self._params, self._tuning, target)
        self.set(**changes)
        if note:  # after the parameters: the pass that answers them carries the message on
            self._queue("message", lambda: self._set_message(note))
        return note

    def start(self) -> Engine:
        if self._thread is None:
            self._thread = threading.Thread(
                target=self._run, name="modar-viewer-engine", daemon=True
            )
            self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the worker (a sweep in progress is cancelled) and close the source (lens to standby)."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)
        self._helper.shutdown(wait=False)
        _close_source(self._source)

    def wait_idle(self, timeout: float = 30.0) -> bool:
        """Block until the worker has nothing left to do (``False`` on timeout)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while not (
                self._idle
                and self._done_gen == self._gen
                and not self._actions
                and self._settle_at is None
            ):
                left = deadline - time.monotonic()
                if left <= 0 or self._stop:
                    return False
                self._cond.wait(left)
            return True

    # ------------------------------------------------------------------ worker
    def _queue(self, name: str, fn: Callable[[], None]) -> None:
        with self._cond:
            self._actions.append((name, fn))
            self._idle = False
            self._cond.notify_all()

    def _bump_locked(self) -> None:
        now = time.perf_counter()
        self._burst = (now - self._last_change_t) < self.settle_s
        self._last_change_t = now
        self._gen += 1
        self._idle = False
        self._cond.notify_all()

    def _next_job(self) -> tuple[str, Any] | None:
        """Wait for work; returns ("action", fn), ("pass", (params, gen)) or None to stop."""
        with self._cond:
            while True:
                if self._stop:
                    return None
                if self._actions:
                    self._idle = False
                    return "action", self._actions.popleft()
                due = self._settle_at is not None and time.perf_counter() >= self._settle_at
                if self._done_gen != self._gen or due:
                    self._idle = False
                    if due:
                        self._settle_at = None
                    return "pass", (self._params, self._gen)
                self._idle = True
                self._cond.notify_all()
                now = time.perf_counter()
                if self._trim_at is not None and now >= self._trim_at:
                    self._trim_at = None
                    return "trim", None  # idle: no pass will reuse the pages soon
                due_at = [t for t in (self._settle_at, self._trim_at) if t is not None]
                self._cond.wait(max(0.0, min(due_at) - now) if due_at else None)

    def _run(self) -> None:
        while True:
            job = self._next_job()
            if job is None:
                return
            kind, payload = job
            try:
                if kind == "trim":
                    release_free_memory()
                elif kind == "action":
                    name, fn = payload
                    fn()
                else:
                    params, gen = payload
                    swept = self._pass(params, gen)
                    self._finish(gen)
                    # The pass's temporaries are freed: their pages go back to the system, so
                    # that the viewer holds its caches and not the high-water mark of every
                    # pass — at once after a sweep (the largest temporaries), else once the
                    # controls rest (meanwhile the next pass reuses them: no page faults).
                    if swept:
                        release_free_memory()
                    with self._cond:
                        self._trim_at = None if swept else time.perf_counter() + TRIM_IDLE_S
            except _Stale:
                continue
            except SweepCancelled:
                if self._stop:
                    continue  # shutting down: nothing to report
                self._report_error(ValueError("the sweep was cancelled"), None)
            except Exception as exc:  # the viewer must survive any one bad request
                try:
                    self._report_error(exc, payload[1] if kind == "pass" else None)
                except Exception:
                    traceback.print_exc()

    def _finish(self, gen: int) -> None:
        with self._cond:
            self._done_gen = max(self._done_gen, gen)
            self._cond.notify_all()

    def _check(self, gen: int) -> None:
        if self._gen != gen or self._stop:
            raise _Stale

    def _report_error(self, exc: BaseException, gen: int | None) -> None:
        message = one_line(exc)
        if not isinstance(exc, (ValueError, OSError)):
            traceback.print_exception(exc)  # unexpected: keep the trace for the terminal
        with self._cond:
            if gen is not None:
                self._done_gen = max(self._done_gen, gen)
            self._cond.notify_all()
        self._publish({"status": dataclasses.replace(self._view.status, error=message, busy=None)})

    def _publish(self, fields: dict[str, Any], *, change_t: float | None = None) -> None:
        """Replace the view with ``fields`` changed and hand it to the sink."""
        if not fields:
            return
        view = dataclasses.replace(self._view, revision=self._view.revision + 1, **fields)
        self._view = view
        changed = frozenset(fields)
        if self._sink is not None:
            try:
                self._sink(view, changed)
            except Exception:  # a failing display must not stop the worker; keep the trace
                traceback.print_exc()
        change_t = change_t if change_t is not None else time.perf_counter()
        self.last_publish = PublishRecord(
            view.revision, changed, change_t, time.perf_counter(), view.cloud_preview
        )
        self.publish_log.append(self.last_publish)

    # ------------------------------------------------------------------ caches
    def _reset_caches(self) -> None:
        """Forget everything derived from the current stack (a new stack or source)."""
        self._stack_id = getattr(self, "_stack_id", 0) + 1
        self._images: dict[int, np.ndarray] = {}
        self._warped: dict[int, np.ndarray] = {}  # the frames warped by _warped_by
        self._warped_by: Registration | None = None
        self._responses: dict[int, np.ndarray] = {}
        self._response_key: MeasureConfig | None = None
        # What has been computed before the sweep (stage -> (key, value)), and what the GUI has
        # been shown (stage -> key). A dropped pass may compute without publishing; the next
        # pass then publishes from the caches.
        self._before_sweep: dict[str, tuple[Any, Any]] = {}
        self._published: dict[str, Any] = {}
        self.memo.clear()

    def _cached(self, stage: str, key: Any, fn: Callable[[], Any]) -> Any:
        """Value of ``stage`` for ``key``: the last one, or computed (and kept) now."""
        hit = self._before_sweep.get(stage)
        if hit is not None and hit[0] == key:
            return hit[1]
        value = fn()
        self._before_sweep[stage] = (key, value)
        return value

    def _image(self, i: int, stack: FocalStack, timings: dict[str, float]) -> np.ndarray:
        img = self._images.get(i)
        if img is None:
            t = time.perf_counter()
            img = stack.image(i)
            self._images[i] = img
            add_time(timings, "load_s", t)
        return img

    def _registration(
        self, stack: FocalStack, kind: str, timings: dict[str, float]
    ) -> Registration | None:
        """How the frames are aligned before they are measured (:func:`modar.register.register_stack`,
        as ``modar depth`` aligns them), once per stack and kind; ``None``: as recorded."""

        def register() -> Registration | None:
            t = time.perf_counter()
            reg = register_stack(stack, kind)
            add_time(timings, "register_s", t)
            return reg

        return self._cached("registration", (self._stack_id, kind), register)

    def _frame(
        self, i: int, stack: FocalStack, reg: Registration | None, timings: dict[str, float]
    ) -> np.ndarray:
        """Stack frame ``i`` as the measure sees it: warped onto the reference frame by ``reg``."""
        if reg is None:
            return self._image(i, stack, timings)
        if reg is not self._warped_by:  # another registration: the warped frames are someone else's
            self._warped, self._warped_by = {}, reg
        img = self._warped.get(i)
        if img is None:
            img = warp(self._image(i, stack, timings), reg.matrices[i])
            self._warped[i] = img
        return img

    def _use_measure(self, config: MeasureConfig) -> None:
        """Point the response caches at ``config`` (one measure at a time: they are
        O(frames · H · W)); another measure empties them."""
        if config != self._response_key:
            self._responses = {}
            self._response_key = config

    def _response(
        self,
        i: int,
        image: np.ndarray,
        config: MeasureConfig,
        measure: Callable[[np.ndarray], np.ndarray],
        timings: dict[str, float],
    ) -> np.ndarray:
        """The cached focus response of stack frame ``i`` under ``config`` (``measure`` is made from it)."""
        self._use_measure(config)
        r = self._responses.get(i)
        if r is None:
            t = time.perf_counter()
            r = np.array(
                measure_frame(image, measure, config), copy=True
            )  # a measure may reuse its buffer
            with self._count_lock:  # the helper thread measures too
                self.measure_calls += 1
            self._responses[i] = r
            add_time(timings, "measure_s", t)
        return r

    # ------------------------------------------------------------------ one pass
    def _pass(self, p: Params, gen: int) -> bool:
        """Recompute what ``p`` invalidates, then publish it all at once (unless stale); whether
        the pass ran a sweep."""
        view_pass = ViewPass(self, p, gen)
        view_pass.run()
        return "best_s" in view_pass.timings

    def _source_info(self, stack: FocalStack) -> SourceInfo:
        src = self._source
        h, w = stack.shape[:2]
        K, guessed = compute.intrinsics_or_guess(src.camera, w, h)
        label, unit = SETTING_LABELS.get(src.setting_kind, (src.setting_kind, ""))
        d = stack.distances_mm
        return SourceInfo(
            kind=src.kind,
            name=src.name,
            setting_kind=src.setting_kind,
            setting_label=label,
            setting_unit=unit,
            setting_limits=(float(src.setting_limits[0]), float(src.setting_limits[1])),
            can_capture=src.can_capture,
            max_planes=len(stack) if not src.can_capture else MAX_CAPTURE_PLANES,
            n_frames=len(stack),
            width=w,
            height=h,
            distance_range_mm=(float(d.min()), float(d.max())),
            focal_length_mm=src.camera.focal_length_mm if src.camera else None,
            f_number=src.camera.f_number if src.camera else None,
            lens=src.lens,
            intrinsics_guessed=guessed,
            fov_y_rad=float(2 * math.atan2(h / 2, K[1, 1])),
            about=getattr(src, "about", ""),
        )

    def _K(self, stack: FocalStack) -> np.ndarray:
        h, w = stack.shape[:2]
        return compute.intrinsics_or_guess(self._source.camera, w, h)[0]

    def _settings(self, stack: FocalStack) -> np.ndarray:
        """Each frame's setting in the source's units (what the sweep range is given in)."""
        return self._cached("settings", self._stack_id, lambda: frame_settings(self._source, stack))

    # ------------------------------------------------------------------ actions (worker thread)
    def _capture_now(self) -> None:
        src = self._source
        if not src.can_capture:
            raise ValueError(
                f"{src.name}: a recorded stack cannot capture; open a simulated or live rig"
            )
        p = self.params
        volts = np.linspace(
            min(p.sweep_lo, p.sweep_hi), max(p.sweep_lo, p.sweep_hi), max(2, int(p.planes))
        )
        t0 = time.perf_counter()

        def progress(done: int, total: int) -> None:
            if self._stop:
                raise SweepCancelled("the viewer is stopping")
            self._publish(
                {
                    "status": dataclasses.replace(
                        self._view.status, busy=f"capturing frame {done}/{total}…"
                    )
                }
            )

        try:
            stack = src.sweep([float(v) for v in volts], progress=progress)
        except SweepCancelled:
            raise
        except Exception as exc:
            # A failed sweep leaves the lens in standby: it stays there (and the status keeps
            # saying why) until the lens setting is changed or a sweep succeeds.
            self._capture_error = one_line(exc)
            self._live_hold = float(self.params.setting)
            self._live_epoch += 1
            raise
        self._capture_error, self._live_hold = None, None
        # Use every captured frame: the lens may have rounded the ends of the range outwards
        # (unless the range was moved during the sweep: the newest choice wins).
        s = frame_settings(src, stack)
        with self._cond:
            cur = self._params
            if (cur.sweep_lo, cur.sweep_hi) == (p.sweep_lo, p.sweep_hi):
                lo = min(p.sweep_lo, p.sweep_hi, float(s.min()))
                hi = max(p.sweep_lo, p.sweep_hi, float(s.max()))
                self._params = dataclasses.replace(cur, sweep_lo=lo, sweep_hi=hi)
        self._new_stack(message=f"captured {len(stack)} frames in {time.perf_counter() - t0:.1f} s")

    def _save_now(self, path: str, overwrite: bool, name: str | None = None) -> None:
        if not str(path).strip():
            raise ValueError("type a folder to save the stack to")
        stack = self._source.stack
        if stack is None:
            raise ValueError("no frames to save yet")
        sel = list(self._view.selection) or list(range(len(stack)))
        out = stack.subset(sel).save(str(path).strip(), overwrite=overwrite)
        self._set_message(
            f"saved {len(sel)} frames to {name if name is not None else out.resolve()}"
        )

    def _open_now(self, path: str, name: str | None = None) -> None:
        source = open_recorded(
            path, name=name
        )  # raises StackError (a ValueError) naming the problem
        source.stack.image(0)  # a first decode catches unreadable frames before switching
        old, self._source = self._source, source
        _close_source(old)  # a live rig goes to standby: the viewer shows a recording now
        with self._cond:
            self._params = default_params(source)
            self._tuning = {}  # another stack: tuned thresholds were the old one's
            self._bump_locked()
        self._new_stack(message=f"opened {source.name}")

    def _new_stack(self, *, message: str) -> None:
        """The source's stack changed: drop the caches and recompute everything."""
        self._reset_caches()
        with self._cond:
            self._bump_locked()
        self._set_message(message)

    def _set_message(self, message: str) -> None:
        self._publish(
            {
                "status": dataclasses.replace(
                    self._view.status, message=message, error=None, busy=None
                )
            }
        )


def _answered(
    fn: Callable[[], None], on_error: Callable[[Exception], None] | None
) -> Callable[[], None]:
    """``fn`` with its failure handed to ``on_error`` (the one who asked), when given."""
    if on_error is None:
        return fn

    def run() -> None:
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 - reported to the requester instead of everyone
            on_error(exc)

    return run


def _close_source(source: Any) -> None:
    """``source.close()`` if it has one (a live rig: lens to standby); a failure is printed, not raised."""
    close = getattr(source, "close", None)
    if callable(close):
        try:
            close()
        except Exception:  # the lens driver already tried its best; keep the trace for the terminal
            traceback.print_exc()
