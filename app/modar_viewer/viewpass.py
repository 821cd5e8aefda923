"""One pass of the viewer's worker: the view that the current parameters ask for.

The sweep (Algorithm 1's steps 1–3) folds the engine's cached per-frame responses — of the
frames aligned as the measure's ``registration`` says, as ``modar depth`` aligns them — into
:func:`modar.pipeline.accumulator`, whose state is keyed by the frames it saw and the measure.
Everything after it — steps 4–6 (:func:`modar.pipeline.refine`) and the pictures, the cloud and
the focus curve made from the result — goes through the engine's one :class:`~modar.memo.Memo`:
each stage is a function of its inputs and a frozen config, so a result computed under other
settings can never be served, and a change reruns only the stages downstream of it. A pass
publishes only what the GUI does not show yet.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from modar.focus import noise_sigma, to_gray
from modar.method import Method, adapt_to_noise, get_method, make_measure
from modar.pipeline import DepthResult, accumulator, measure_frame, refine, sweep
from modar.stages import fit_peak, measured_only
from modar.sweep import FocusAccumulator, FocusState

from . import compute
from .params import COMPARE_METHOD, OUTPUTS, Params, Status, measure_controls, method_of
from .sources import Frame

if TYPE_CHECKING:  # the engine runs the pass; the pass reads the engine's caches
    from .engine import Engine

__all__ = [
    "ViewPass",
    "DepthConfig",
    "PictureConfig",
    "CloudConfig",
    "CurveConfig",
    "composite_picture",
    "depth_picture",
    "cloud",
    "compare_cloud",
    "cloud_colors",
    "known_range",
    "shows",
]


# --------------------------------------------------------------------------- stages of a view


@dataclass(frozen=True)
class DepthConfig:
    """Steps 4–6 as shown: the method, and which map ``depth_mm`` is (:data:`OUTPUTS`)."""

    method: Method
    output: str

    def __post_init__(self) -> None:
        if self.output not in OUTPUTS:
            raise ValueError(f"output must be one of {', '.join(OUTPUTS)}, got {self.output!r}")


@dataclass(frozen=True)
class PictureConfig:
    """The depth picture: a colormap, the range it spans (``None``: automatic), and whether the
    pixels the selection rejected are hatched."""

    colormap: str
    range_mm: tuple[float, float] | None
    mark_rejected: bool = False


@dataclass(frozen=True)
class CloudConfig:
    """The cloud: at most ``max_points`` (a ``preview`` takes them evenly spaced) through ``K``,
    coloured by the composite or, given a ``colormap``, by depth over the depth picture's range;
    ``tint_rejected``: the pixels the selection rejected tinted (:func:`compute.mark_rejected`)."""

    max_points: int
    preview: bool
    K: tuple[tuple[float, ...], ...]
    colormap: str | None = None
    tint_rejected: bool = False


@dataclass(frozen=True)
class CurveConfig:
    """The pixel (column, row) whose focus curve is shown."""

    u: int
    v: int


def composite_picture(state: FocusState, width_px: int) -> np.ndarray:
    """The all-in-focus composite, sized for the panel."""
    return compute.to_display_rgb(state.composite, width=width_px)


def depth_picture(
    result: DepthResult, config: PictureConfig
) -> tuple[np.ndarray, tuple[float, float]]:
    """The panel's depth picture with its colour bar, and the range it maps."""
    return compute.depth_picture(
        result.depth_mm,
        colormap=config.colormap,
        range_mm=config.range_mm,
        rejected=~result.valid if config.mark_rejected else None,
    )


def cloud_colors(
    result: DepthResult,
    picture: tuple[np.ndarray, tuple[float, float]] | None,
    config: CloudConfig,
) -> np.ndarray | None:
    """The colours of the pixels the cloud keeps (its grid, :func:`compute.cloud_stride`): the
    composite's, or the depth's over ``picture``'s range (``config.colormap``), the rejected
    pixels tinted (``config.tint_rejected``: here filled, so in the cloud). Each is a pixel's own
    colour: the grid's alone are computed, as the full image's would be at those pixels."""
    s = compute.cloud_stride(result.depth_mm.shape, config.max_points)
    grid = (slice(None, None, s), slice(None, None, s))
    colors = None if result.composite is None else result.composite[grid]
    if config.colormap is not None and picture is not None:
        lo, hi = picture[1]
        if math.isfinite(lo) and math.isfinite(hi):
            colors = compute.depth_colors(
                result.depth_mm[grid], colormap=config.colormap, range_mm=(lo, hi)
            )
        else:  # an automatic range over every known pixel of the map, as the picture's is not known
            colors = compute.depth_colors(
                result.depth_mm, colormap=config.colormap, range_mm=(lo, hi)
            )[grid]
    if config.tint_rejected:
        colors = compute.mark_rejected(colors, ~result.valid[grid])
    return colors


def compare_cloud(result: DepthResult, config: CloudConfig) -> np.ndarray:
    """The compared method's cloud: points in metres (one colour for all: the GUI's)."""
    return compute.cloud_points(
        result.depth_mm, np.array(config.K), None, max_points=config.max_points
    )[1]


def shows(result: DepthResult, output: str) -> str:
    """What the picture and the cloud show: ``"dense"`` (the method filled the rejected pixels)
    or ``"sparse"`` (the measured pixels only: the sparse output, or a method with no fill)."""
    return "dense" if output == "dense" and result.method.fill.kind != "none" else "sparse"


def cloud(
    result: DepthResult,
    picture: tuple[np.ndarray, tuple[float, float]] | None,
    config: CloudConfig,
) -> dict[str, Any]:
    """The 3D cloud in metres (coloured as :func:`cloud_colors` says) and its overhead picture."""
    pts_mm, pts_m, col = compute.cloud_points(
        result.depth_mm,
        np.array(config.K),
        cloud_colors(result, picture, config),
        max_points=config.max_points,
        preview=config.preview,
    )
    return {
        "cloud_points_m": pts_m,
        "cloud_colors": col,
        "cloud_preview": config.preview,
        "overhead_image": compute.overhead_picture(pts_mm, col),
    }


#: The config of a stage that has no settings.
NO_SETTINGS = ()


def known_range(result: DepthResult, config: tuple) -> tuple[float, float] | None:
    """Nearest and farthest known depth of the map shown (mm)."""
    return compute.depth_range(result.depth_mm)


# --------------------------------------------------------------------------- the pass


class ViewPass:
    """Recompute what ``p`` invalidates, then publish it all at once (unless the parameters moved on).

    Parameters
    ----------
    engine : Engine
        Owns the caches (frames, responses, the memo) and the worker this runs on.
    p : Params
        The parameters of this pass.
    gen : int
        Their generation: when the engine's moves on, the pass stops (the engine drops it).
    """

    def __init__(self, engine: Engine, p: Params, gen: int) -> None:
        self.e, self.p, self.gen = engine, p, gen
        self.memo = engine.memo
        self.timings: dict[str, float] = {}
        self.out: dict[str, Any] = {}
        self.shown: dict[str, Any] = {}  # stage -> key, recorded as published once the sink has it

    def run(self) -> None:
        e, p = self.e, self.p
        t_start, change_t = time.perf_counter(), e._last_change_t
        self.memo.mark()  # this pass's results stay while it runs, whatever the memo's bounds
        self.stack = stack = e.source.stack
        if stack is None:
            raise ValueError(f"no frames yet: {e._capture_error or 'capture a sweep'}")
        # The controls' method (a ValueError shows in the status), its energy pre-smoothing resolved
        # for the stack's noise as modar depth resolves it (first frame, cached per stack).
        self.method = adapt_to_noise(
            method_of(p),
            e._cached("noise", e._stack_id, lambda: noise_sigma(to_gray(stack.image(0)))),
        )
        self.config = DepthConfig(self.method, p.output)
        self.measure = make_measure(self.method.measure)
        self.reg = e._registration(stack, self.method.measure.registration, self.timings)
        sid = e._stack_id
        self.offer("source", sid, source=e._cached("source", sid, lambda: e._source_info(stack)))
        live_error = self.live()
        e._check(self.gen)
        self.sel = compute.select_frames(e._settings(stack), p.sweep_lo, p.sweep_hi, p.planes)
        state = self.sweep()
        result = self.depth(state)
        e._check(self.gen)
        K = e._K(stack)
        picture = self.pictures(state, result)
        self.cloud(result, picture, K)
        self.compare(state, picture, K)
        self.offer("point_size", float(p.point_size_mm), point_size_m=float(p.point_size_mm) * 1e-3)
        self.curve(state, result)
        if e._published.get("pose") != sid and "cloud_points_m" in self.out:
            self.offer("pose", sid, camera_pose=compute.camera_pose_for(self.out["cloud_points_m"]))
        e._check(self.gen)
        self.out.update(params=p, selection=tuple(self.sel), state=state, result=result, K=K)
        self.timings["total_s"] = time.perf_counter() - t_start
        self.out["status"] = dataclasses.replace(self.status(result), error=live_error)
        if self.out.get("cloud_preview"):
            with e._cond:
                e._settle_at = e._last_change_t + e.settle_s
        e._publish(self.out, change_t=change_t)
        e._published.update(self.shown)

    def offer(self, stage: str, key: Any, **fields: Any) -> None:
        """Publish ``fields`` unless the GUI already shows ``stage`` for ``key``."""
        if self.e._published.get(stage) != key:
            self.out.update(fields)
            self.shown[stage] = key

    def stage(self, timing: str, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(*args)`` through the memo; its seconds (when it ran) are added to ``timing``."""
        value = self.memo.run(fn, *args)
        seconds = self.memo.timings_s.get(fn.__name__, 0.0)
        if seconds:
            self.timings[timing] = self.timings.get(timing, 0.0) + seconds
        return value

    # ------------------------------------------------------------------ before the sweep
    def live(self) -> str | None:
        """The live (current) frame at the lens setting, and its focus response.

        Returns the error the status should show: the one-line error when a rig could not
        deliver the frame (a bus fault, a camera timeout) — the rest of the pass goes on and the
        next pass tries the lens again — or, while the lens rests in standby after a failed
        sweep, why that sweep failed. The last good live frame stays on show meanwhile.
        """
        e, p = self.e, self.p
        if e._live_hold is not None:
            if float(p.setting) == e._live_hold:
                return e._capture_error  # leave the lens in standby until it is asked to move
            e._live_hold = None
        key = (e._stack_id, e._live_epoch, float(p.setting))
        try:
            frame, image = e._cached("live", key, self.grab)
        except (ValueError, OSError) as exc:
            if e.source.kind == "recorded":
                raise
            return f"lens: {one_line(exc)}"
        self.offer("live", key, live_frame=frame, live_image=image)
        e._capture_error = None  # the lens answers again: the failed sweep is history
        config = self.method.measure

        def respond() -> tuple[np.ndarray, float]:
            if frame.index is not None:  # a recorded frame: the sweep's own response (registered)
                image = e._frame(frame.index, self.stack, self.reg, self.timings)
                r = e._response(frame.index, image, config, self.measure, self.timings)
            else:
                t = time.perf_counter()
                r = measure_frame(frame.image, self.measure, config)
                add_time(self.timings, "measure_s", t)
            return compute.response_image(r)

        rkey = (key, config)
        img, top = e._cached("live_response", rkey, respond)
        self.offer("live_response", rkey, live_response_image=img, live_response_top=top)
        return None

    def grab(self) -> tuple[Frame, np.ndarray]:
        """The frame at the lens setting: the nearest recorded one, or one from the rig."""
        e, p, stack = self.e, self.p, self.stack
        t = time.perf_counter()
        if e.source.kind == "recorded":
            i = int(np.argmin(np.abs(stack.settings - p.setting)))
            frame = Frame(
                e._image(i, stack, self.timings),
                float(stack.distances_mm[i]),
                float(stack.settings[i]),
                i,
            )
        else:
            frame = e.source.frame_at(p.setting)
        add_time(self.timings, "live_s", t)
        return frame, compute.to_display_rgb(frame.image)

    # ------------------------------------------------------------------ steps 1–3
    def sweep(self) -> FocusState:
        """The running best over the selected frames (cached by the state's key: the frames and
        the measure); a method change that keeps them keeps the state."""
        e = self.e
        # The sweep's length is known: a short one keeps every plane's codes (the smaller store).
        acc = accumulator(self.method, key=(e._stack_id, tuple(self.sel)), n_frames=len(self.sel))
        return e._cached("state", acc.key, lambda: self.fold(acc))

    def fold(self, acc: FocusAccumulator) -> FocusState:
        """Fold the selected frames into ``acc`` from the per-frame response caches.

        Frames still to be measured are loaded and measured by the helper thread one frame
        ahead, while this thread folds the previous one in: the two halves of the per-frame work
        run on the two cores.
        """
        e, sel, stack, config = self.e, self.sel, self.stack, self.method.measure
        e._use_measure(config)  # before the helper thread touches the caches
        missing = {i for i in sel if i not in e._responses}
        if len(missing) >= 4:
            busy = f"computing the focus measure of {len(missing)} frames…"
            e._publish({"status": dataclasses.replace(e.view.status, busy=busy)})
        helper_timings: dict[str, float] = {}
        helper_measure = make_measure(
            config
        )  # its own scratch buffers: the threads never share one

        def load_and_measure(i: int) -> tuple[np.ndarray, np.ndarray]:
            img = e._frame(i, stack, self.reg, helper_timings)
            return img, e._response(i, img, config, helper_measure, helper_timings)

        ahead: dict[int, Any] = {}
        try:
            for k, i in enumerate(sel):
                e._check(
                    self.gen
                )  # between frames: a stale pass stops here, the cache keeps its frames
                for j in sel[k + 1 : k + 2]:
                    if j in missing and j not in ahead:
                        ahead[j] = e._helper.submit(load_and_measure, j)
                if i in ahead:
                    img, r = ahead.pop(i).result()
                else:
                    img = e._frame(i, stack, self.reg, self.timings)
                    r = e._response(i, img, config, self.measure, self.timings)
                t = time.perf_counter()
                acc.add(r, img, float(stack.distances_mm[i]))
                add_time(self.timings, "best_s", t)
        finally:
            for f in ahead.values():  # never leave the helper measuring into this pass' buffers
                f.result() if not f.cancel() else None
            for name, v in helper_timings.items():
                self.timings[name] = self.timings.get(name, 0.0) + v
        return acc.state()

    # ------------------------------------------------------------------ steps 4–6 and the pictures
    def depth(self, state: FocusState) -> DepthResult:
        """Steps 4–6 through the memo. While a threshold is dragged the measured depth follows
        it without the fill (most of the cost); the dense map replaces it once it settles."""
        e, config = self.e, self.config
        dragging = e._threshold_drag and (time.perf_counter() - e._last_change_t) < e.settle_s
        if dragging and config.method.fill.kind != "none":
            config = dataclasses.replace(config, method=config.method.replace(fill__kind="none"))
        return self.stage("refine_s", self.refined, state, config)

    def refined(self, state: FocusState, config: DepthConfig) -> DepthResult:
        """:func:`modar.pipeline.refine` (its stages through the same memo), as shown: the
        sparse output is the measured map and its plane index."""
        result = refine(state, config.method, memo=self.memo)
        if config.output == "dense":
            return result
        peak = self.memo.run(fit_peak, state, config.method.peak)  # refine's own, from the memo
        index = measured_only(peak.index, result.valid)
        return dataclasses.replace(result, depth_mm=result.sparse_mm, index=index)

    def pictures(
        self, state: FocusState, result: DepthResult
    ) -> tuple[np.ndarray, tuple[float, float]]:
        """The composite and the depth picture (returned: the cloud may wear its colours)."""
        p = self.p
        if state.composite is not None:
            comp = self.stage("pictures_s", composite_picture, state, compute.DISPLAY_WIDTH_PX)
            self.offer("composite", self.memo.key(comp), composite_image=comp)
        rng = None if p.depth_auto else (float(p.depth_range_mm[0]), float(p.depth_range_mm[1]))
        config = PictureConfig(p.colormap, rng, bool(p.mark_rejected))
        picture = self.stage("pictures_s", depth_picture, result, config)
        self.offer(
            "depth", self.memo.key(picture), depth_image=picture[0], depth_range_mm=picture[1]
        )
        return picture

    def cloud(
        self, result: DepthResult, picture: tuple[np.ndarray, tuple[float, float]], K: np.ndarray
    ) -> None:
        """The 3D cloud (a preview while a control is dragged) and the overhead picture from it."""
        e, p = self.e, self.p
        by_depth = p.color_by == "depth"
        tint = bool(p.mark_rejected and shows(result, p.output) == "dense")
        tint = tint and not result.valid.all()
        preview = e._burst and (time.perf_counter() - e._last_change_t) < e.settle_s
        paint = (p.colormap if by_depth else None, tint)
        base = (self.memo.key(result), self.memo.key(picture) if by_depth else None, paint)
        base = (*base, int(p.max_points))
        on_show = e._published.get("cloud")
        if on_show is not None and on_show[0] == base and (preview or not on_show[1]):
            return  # what is shown is current (a preview stays until the control settles)
        n = min(int(p.max_points), e.preview_points) if preview else int(p.max_points)
        config = CloudConfig(n, preview, _k_tuple(K), *paint)
        fields = self.stage("cloud_s", cloud, result, picture if by_depth else None, config)
        self.offer("cloud", (base, preview), **fields)

    # ------------------------------------------------------------------ the compared method
    def compare(
        self, state: FocusState, picture: tuple[np.ndarray, tuple[float, float]], K: np.ndarray
    ) -> None:
        """While the compare toggle is on: :data:`COMPARE_METHOD`'s result on the same frames,
        its depth picture over the same colour range as the method's, and its cloud; nothing is
        computed while it is off."""
        p = self.p
        if not p.compare:
            self.offer("compare", None, compare_result=None)
            self.offer("compare_picture", None, compare_image=None)
            self.offer("compare_cloud", None, compare_points_m=None)
            return
        m = get_method(COMPARE_METHOD)
        result = self.stage(
            "compare_s", self.refined, self.compare_state(m, state), DepthConfig(m, "dense")
        )
        self.offer("compare", self.memo.key(result), compare_result=result)
        lo, hi = picture[1]
        rng = (lo, hi) if np.isfinite(lo) and np.isfinite(hi) else None
        config = PictureConfig(p.colormap, rng, bool(p.mark_rejected))
        picture = self.stage("compare_s", depth_picture, result, config)
        self.offer("compare_picture", self.memo.key(picture), compare_image=picture[0])
        # Half the method's points: the browser draws both clouds. (Sent only when it changes:
        # a threshold of the method changes the pictures' range, not the thesis' cloud.)
        n = max(1, int(p.max_points) // 2)
        points = self.stage("compare_s", compare_cloud, result, CloudConfig(n, False, _k_tuple(K)))
        self.offer("compare_cloud", self.memo.key(points), compare_points_m=points)

    def compare_state(self, m: Method, state: FocusState) -> FocusState:
        """The compared method's sweep over this pass' frames: the method's own state when it
        measures as ``m`` does, else one sweep of :func:`modar.pipeline.sweep` (cached per stack,
        frames and measure; each frame's measure is not kept). The thesis measures the frames as
        recorded (registration ``none``)."""
        e, sel, stack = self.e, self.sel, self.stack
        if m.measure.registration != "none":
            raise ValueError(
                f"compare: {m.name} registers its frames; the viewer compares raw frames only"
            )
        acc = accumulator(m, key=(e._stack_id, tuple(sel)))
        if acc.key == state.key:
            return state

        def between_frames(done: int, total: int) -> None:
            e._check(self.gen)  # a stale pass stops here (nothing is cached of it)

        def run() -> FocusState:
            busy = f"computing the {m.name} method to compare…"
            e._publish({"status": dataclasses.replace(e.view.status, busy=busy)})
            frames = (e._image(i, stack, self.timings) for i in sel)
            distances = [float(stack.distances_mm[i]) for i in sel]
            t = time.perf_counter()
            s = sweep(frames, distances, m, key=(e._stack_id, tuple(sel)), progress=between_frames)
            add_time(self.timings, "compare_s", t)
            return s

        return e._cached("compare_state", acc.key, run)

    def curve(self, state: FocusState, result: DepthResult) -> None:
        if self.p.pick_px is None:
            self.offer("curve", None, curve=None)
            return
        u, v = self.p.pick_px
        c = self.stage("pictures_s", self.focus_curve, state, result, CurveConfig(int(u), int(v)))
        self.offer("curve", self.memo.key(c), curve=c)

    def focus_curve(
        self, state: FocusState, result: DepthResult, config: CurveConfig
    ) -> compute.FocusCurve:
        """The curve of one pixel from the cached responses of ``state``'s frames (its key names
        them and their measure: they are this pass' selection and measure)."""
        e, stack = self.e, self.stack
        responses = [
            e._response(
                i,
                e._frame(i, stack, self.reg, self.timings),
                self.method.measure,
                self.measure,
                self.timings,
            )
            for i in self.sel
        ]
        unit = measure_controls(self.method.measure.kind).response_unit
        return compute.focus_curve(config.u, config.v, responses, state, result, unit=unit)

    def status(self, result: DepthResult) -> Status:
        e = self.e
        pts = self.out.get("cloud_points_m", e.view.cloud_points_m)
        d = self.stack.distances_mm[self.sel]
        timings = self.timings
        compared = self.out.get("compare_result", e.view.compare_result) if self.p.compare else None
        if set(timings) <= {"total_s"} and e.view.status.timings_s:
            timings = e.view.status.timings_s  # nothing was recomputed: keep the last recompute's
        return Status(
            n_frames=len(self.stack),
            n_used=len(self.sel),
            fill_rate=result.fill_rate,
            depth_range_mm=self.memo.run(known_range, result, NO_SETTINGS),
            method=result.method.name,
            output=self.p.output,
            shows=shows(result, self.p.output),
            fill=self.p.fill,
            mark_rejected=bool(self.p.mark_rejected),
            measured_fill_rate=result.measured_rate,
            compare_method=COMPARE_METHOD if compared is not None else None,
            compare_measured_rate=compared.measured_rate if compared is not None else float("nan"),
            n_points=0 if pts is None else int(pts.shape[0]),
            preview=bool(self.out.get("cloud_preview", e.view.cloud_preview)),
            sweep_mm=(float(d.min()), float(d.max())),
            timings_s=timings,
            message=e.view.status.message,
        )


def _k_tuple(K: np.ndarray) -> tuple[tuple[float, ...], ...]:
    """``K`` as a hashable config field."""
    return tuple(tuple(float(x) for x in row) for row in K)


def add_time(timings: dict[str, float], key: str, t0: float) -> None:
    timings[key] = timings.get(key, 0.0) + time.perf_counter() - t0


def one_line(exc: BaseException) -> str:
    """An error as the status shows it: its first line (with its type unless it is the user's)."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text if isinstance(exc, (ValueError, OSError)) else f"{type(exc).__name__}: {text}"
