"""Where frames come from: a recorded stack, or a rig (live hardware or simulated).

The viewer talks to every kind of rig through the small :class:`Source` protocol: set the lens
to a setting and grab a frame (:meth:`Source.frame_at`), and sweep the lens over a list of
settings (:meth:`Source.sweep`). :class:`LiveSource` wraps a :class:`modar.hardware.Rig`, and
the simulated rig of ``--simulate`` is the same class over the simulated lens and camera
(:class:`SimulatedSource`), so the simulation exercises the code that drives real hardware.

A *setting* is the lens drive in the units named by :attr:`Source.setting_kind`: volts RMS for a
liquid lens (the thesis rig, the simulated rig and the demo stack), a driver code or motor steps
for the other lenses, or whatever a recorded stack was written with (``distance_mm``,
``diopters`` …), see :data:`modar.stack.SETTING_KINDS`.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from modar.hardware import HardwareError, Rig, open_rig
from modar.hardware.errors import StandbyError
from modar.optics import LiquidLens
from modar.stack import Calibration, Camera, FocalStack, StackError, load_stack

__all__ = [
    "SETTING_LABELS",
    "Frame",
    "Source",
    "SweepCancelled",
    "RecordedSource",
    "LiveSource",
    "SimulatedSource",
    "open_recorded",
    "open_live",
    "frame_settings",
    "finite_focus_limits",
]

SourceKind = Literal["recorded", "simulated", "live"]

#: GUI label and unit of each kind of focus setting.
SETTING_LABELS: dict[str, tuple[str, str]] = {
    "volts": ("Lens voltage", "V"),
    "distance_mm": ("Focus distance", "mm"),
    "diopters": ("Lens power", "dpt"),
    "lens_to_sensor_mm": ("Lens to sensor", "mm"),
    "rail_mm": ("Rail position", "mm"),
    # Native units of live lenses that are not set in volts (the stack records distances).
    "code": ("Lens position", "code"),
    "steps": ("Stepper position", "steps"),
}

#: A live liquid lens without a scene to look at starts with the sweep that focuses between
#: these distances (below ~30 V the A-25H0 model focuses beyond infinity: no use for a sweep).
DEFAULT_REACH_MM = (150.0, 5000.0)
SIMULATED_REACH_MM = DEFAULT_REACH_MM  # the name of earlier versions
#: Planes of the first sweep of a rig.
DEFAULT_PLANES = 24


class SweepCancelled(RuntimeError):
    """A sweep was cancelled (the viewer is shutting down or the request went stale)."""


@dataclass(frozen=True)
class Frame:
    """One frame as the rig delivered it.

    Attributes
    ----------
    image : H×W or H×W×3 uint8/uint16 (RGB).
    focus_distance_mm : distance of the plane in focus.
    setting : the setting actually applied (a recorded stack answers with its nearest frame's;
        a real lens may round to its driver's resolution).
    index : the frame's position in a recorded stack (distance order), ``None`` for a live grab.
    """

    image: np.ndarray
    focus_distance_mm: float
    setting: float
    index: int | None = None


@runtime_checkable
class Source(Protocol):
    """What the viewer needs of a rig (recorded, simulated or live).

    Attributes
    ----------
    kind : ``"recorded"`` (frames on disk, nothing to capture), ``"simulated"`` or ``"live"``.
    name : short description for the status line (a path, a scene name, a device).
    setting_kind : units of every setting (``"volts"`` for a liquid lens).
    setting_limits : (low, high) range the lens slider spans, in ``setting_kind`` units.
    lens : the liquid-lens model (drive limits ``min_volts`` / ``max_volts``, volts ↔ mm), or
        ``None`` when the focus settings are not volts.
    camera : what is known of the camera (intrinsics for the point cloud, f-number).
    calibration : how settings become distances, saved with captured stacks.
    stack : the current stack: the recorded frames, or the last sweep of a live/simulated rig
        (``None`` before the first sweep).
    can_capture : whether :meth:`sweep` acquires new frames (a recorded source only selects).

    A source may also have ``close()`` (the engine calls it when it stops or drops the source:
    a live rig puts its lens in standby) and ``frame_settings(stack)`` (each frame's setting in
    ``setting_kind`` units when the stack records them in other units), see
    :func:`frame_settings`.
    """

    kind: SourceKind
    name: str
    setting_kind: str
    setting_limits: tuple[float, float]
    lens: LiquidLens | None
    camera: Camera
    calibration: Calibration | None
    stack: FocalStack | None
    can_capture: bool

    def frame_at(self, setting: float) -> Frame:
        """Set the lens to ``setting`` and return the frame seen there."""
        ...

    def sweep(
        self,
        settings: Sequence[float],
        *,
        progress: Callable[[int, int], None] | None = None,
    ) -> FocalStack:
        """Capture one frame per setting and return them as a stack (near to far).

        ``progress(done, total)`` is called after each frame and may raise
        :class:`SweepCancelled` to stop the sweep. On a simulated or live rig the result becomes
        :attr:`stack`; a recorded source returns the subset of its frames nearest to ``settings``
        and keeps its stack.
        """
        ...

    def default_sweep(self) -> tuple[float, float, int]:
        """(low, high, planes): the sweep the viewer starts with."""
        ...


def _nearest_index(values: np.ndarray, value: float) -> int:
    """Index of the entry of ``values`` nearest to ``value`` (first one on a tie)."""
    return int(np.argmin(np.abs(np.asarray(values, dtype=np.float64) - float(value))))


class RecordedSource:
    """A recorded focal stack: the lens slider picks the nearest frame, a sweep selects frames.

    Parameters
    ----------
    stack : FocalStack
        Frames near to far. Decoded frames are not cached here (the engine caches them).
    name : str, optional
        Shown in the status line; defaults to the stack's folder.
    about : str, optional
        What the stack is, for the About panel (Markdown; a bundled demo says whether it is
        rendered or real photos, its source, licence and ground truth).
    """

    kind: SourceKind = "recorded"
    can_capture = False

    def __init__(self, stack: FocalStack, *, name: str | None = None, about: str = "") -> None:
        self.stack = stack
        self.name = name or (str(stack.root) if stack.root is not None else "in-memory stack")
        self.about = about
        self.setting_kind = stack.setting_kind
        settings = stack.settings
        self.setting_limits = (float(settings.min()), float(settings.max()))
        self.calibration = stack.calibration
        self.lens = (
            stack.calibration.lens()
            if stack.calibration is not None and self.setting_kind == "volts"
            else None
        )
        self.camera = stack.camera if stack.camera is not None else Camera()

    def frame_at(self, setting: float) -> Frame:
        i = _nearest_index(self.stack.settings, setting)
        return Frame(
            self.stack.image(i), float(self.stack.distances_mm[i]), float(self.stack.settings[i]), i
        )

    def sweep(
        self, settings: Sequence[float], *, progress: Callable[[int, int], None] | None = None
    ) -> FocalStack:
        """The recorded frames nearest to ``settings`` (each frame at most once)."""
        idx = sorted({_nearest_index(self.stack.settings, s) for s in settings})
        if len(idx) < 2:
            raise StackError(
                f"{self.name}: a sweep needs at least 2 distinct frames, the settings pick {len(idx)}"
            )
        if progress is not None:
            progress(len(idx), len(idx))  # nothing to wait for: the frames are on disk
        return self.stack.subset(idx)

    def default_sweep(self) -> tuple[float, float, int]:
        return self.setting_limits[0], self.setting_limits[1], len(self.stack)


def open_recorded(path: str | Path, *, name: str | None = None, about: str = "") -> RecordedSource:
    """Load the stack folder (or stack.json) at ``path``; raises :class:`StackError` naming it.

    ``name`` is what the status line calls it (default the path as given); ``~`` is not
    expanded (the shell does that for a command line; a visitor's name never reaches here raw).
    ``about`` says what the stack is (a bundled demo's description) in the About panel.
    """
    if not str(path).strip():
        raise StackError("no stack path given (type the folder that holds stack.json)")
    p = Path(path)
    return RecordedSource(load_stack(p), name=name if name is not None else str(p), about=about)


def frame_settings(source: Source, stack: FocalStack) -> np.ndarray:
    """Each frame's setting in ``source.setting_kind`` units (distance order).

    The sweep range is chosen in the lens' units; a stack records volts, or distances when the
    lens is set in codes or steps, so a live source may translate (``frame_settings`` method).
    """
    translate = getattr(source, "frame_settings", None)
    return np.asarray(translate(stack) if callable(translate) else stack.settings, dtype=np.float64)


class LiveSource:
    """A rig of :mod:`modar.hardware` — a real lens and camera, or simulated ones — as a source.

    :meth:`frame_at` drives the lens (clamped to :attr:`setting_limits`, which lie inside the
    driver's limits; the driver clamps again), waits the rig's settle time and grabs a frame
    exposed after it; :meth:`sweep` is :meth:`modar.hardware.Rig.sweep`, which ends with the lens
    in standby whether it succeeds, fails or is cancelled. :meth:`close` puts the lens in
    standby and releases the rig. Hardware faults surface as :class:`~modar.hardware.HardwareError`
    (a ``ValueError``), which the engine shows in the status line and survives.

    Parameters
    ----------
    rig : modar.hardware.Rig
        An open rig; the source owns it from now on (:meth:`close` closes it).
    name : str, optional
        For the status line; default names the lens, its device and the camera.
    simulated : bool, optional
        Whether lens and camera are both simulated (:attr:`kind` ``"simulated"``); default: the
        rig's lens and camera kinds say so (:func:`open_live` knows from the kinds it opened).

    Examples
    --------
    >>> from modar.hardware import open_rig
    >>> with LiveSource(open_rig("simulated", "simulated", scene="steps")) as src:
    ...     src.kind, src.setting_kind, src.frame_at(35.0).setting
    ('simulated', 'volts', 35.0)
    """

    can_capture = True

    def __init__(self, rig: Rig, *, name: str | None = None, simulated: bool | None = None) -> None:
        self.rig = rig
        if simulated is None:
            simulated = rig.lens.kind.startswith("simulated") and rig.camera.kind == "simulated"
        self.kind: SourceKind = "simulated" if simulated else "live"
        self.setting_kind = "volts" if rig.unit == "V" else rig.unit
        self.calibration = rig.calibration
        cal = rig.calibration
        self.lens: LiquidLens | None = (
            cal.lens()
            if rig.unit == "V" and cal is not None and cal.volts_to_dpt is not None
            else None
        )
        self.camera = rig.camera.info or Camera()
        self.scene: Any = getattr(rig.camera, "scene", None)  # what a simulated camera looks at
        self.setting_limits = self._limits()
        self.stack: FocalStack | None = None
        self.last_meta: dict[
            str, Any
        ] = {}  # the camera's metadata of the last live frame (exposure start …)
        self.name = name or self._describe()
        self._lock = (
            threading.RLock()
        )  # the engine's worker drives the rig; close() may come from elsewhere
        self._closed = False
        self.close_error: StandbyError | None = None  # a standby that failed at close()

    def _limits(self) -> tuple[float, float]:
        """The driver's limits, narrowed to what the calibration covers (when it overlaps them)."""
        lo, hi = (float(v) for v in self.rig.limits)
        if self.lens is not None and max(lo, self.lens.min_volts) < min(hi, self.lens.max_volts):
            lo, hi = max(lo, self.lens.min_volts), min(hi, self.lens.max_volts)
        return lo, hi

    def _describe(self) -> str:
        rig = self.rig
        if self.kind == "simulated":
            lens = (
                rig.lens.kind
                if rig.lens.kind.startswith("simulated")
                else f"simulated {rig.lens.kind}"
            )
            return f"{lens} lens and camera" + (
                f", scene {self.scene.name!r}" if self.scene is not None else ""
            )
        device = rig.meta.get("lens_device")
        return (
            f"{rig.lens.kind}"
            + (f" on {device}" if device else "")
            + f" + {rig.camera.kind} camera"
        )

    # -- the Source protocol ---------------------------------------------------------------------
    def _clamp(self, setting: float) -> float:
        v = float(setting)
        if not math.isfinite(v):
            raise ValueError(f"lens setting must be a finite number, got {setting!r}")
        lo, hi = self.setting_limits
        return min(max(v, lo), hi)

    def _open_rig(self) -> Rig:
        if self._closed:
            raise HardwareError(f"{self.name}: the rig is closed (its lens is in standby)")
        return self.rig

    def frame_at(self, setting: float) -> Frame:
        """Drive the lens to ``setting`` (clamped), wait the settle time, grab a fresh frame."""
        with self._lock:
            rig = self._open_rig()
            applied = rig.set(self._clamp(setting))
            image, self.last_meta = rig.frame()
        return Frame(image, self._distance_mm(applied), float(applied))

    def _distance_mm(self, setting: float) -> float:
        """Where the lens focuses (``inf`` beyond infinity, NaN without a calibration)."""
        try:
            d = float(self.rig.distance_mm(setting))
        except HardwareError:  # no calibration: the frame is still worth showing
            return math.nan
        return d if d > 0 else math.inf  # a negative distance is a virtual object: beyond infinity

    def sweep(
        self, settings: Sequence[float], *, progress: Callable[[int, int], None] | None = None
    ) -> FocalStack:
        """One settled frame per setting (clamped to :attr:`setting_limits`); the lens ends in standby."""
        values = [self._clamp(v) for v in settings]
        with self._lock:
            rig = self._open_rig()
            try:
                stack = rig.sweep(values, progress=progress, meta={"command": "modar-viewer"})
            except HardwareError as exc:
                if rig.lens.value is None:  # the rig stopped mid-sweep: say where the lens is
                    raise HardwareError(f"sweep stopped: {exc} (the lens is in standby)") from None
                raise
        self.stack = stack
        return stack

    def frame_settings(self, stack: FocalStack) -> np.ndarray:
        """The lens setting of each frame of ``stack`` (the native unit the rig recorded per frame)."""
        if stack.setting_kind == self.setting_kind:
            return stack.settings
        values = [f.meta.get("setting") for f in stack.frames]
        if any(not isinstance(v, (int, float)) for v in values):
            return stack.settings  # not one of our sweeps
        return np.array(values, dtype=np.float64)

    def default_sweep(self) -> tuple[float, float, int]:
        """The sweep the viewer starts with: over the scene's depths for a simulated camera,
        else over :data:`DEFAULT_REACH_MM` (through the calibration), else the whole range."""
        lo, hi = self.setting_limits
        depth = getattr(self.scene, "depth_mm", None)
        if self.setting_kind == "volts" and depth is not None:
            from modar.simulate import default_sweep_volts

            v = np.clip(default_sweep_volts(self.scene, n_planes=DEFAULT_PLANES), lo, hi)
            ends = (float(v.min()), float(v.max()))
        else:
            reach = DEFAULT_REACH_MM
            if depth is not None and np.isfinite(depth).any():
                reach = (0.9 * float(np.nanmin(depth)), 1.1 * float(np.nanmax(depth)))
            ends = tuple(sorted(self._setting_for(d, reach) for d in reach))  # type: ignore[assignment]
        digits = 2 if self.setting_kind == "volts" else 0  # codes and steps are whole numbers
        a, b = (min(max(round(e, digits), lo), hi) for e in ends)
        if not a < b:
            a, b = lo, hi
        planes = DEFAULT_PLANES
        if self.setting_kind in ("code", "steps"):  # integer drives: no more planes than positions
            planes = int(max(2, min(planes, math.floor(b - a) + 1)))
        return a, b, planes

    def _setting_for(self, distance_mm: float, reach: tuple[float, float]) -> float:
        """The setting focusing at ``distance_mm``; an end of the range when out of reach."""
        try:
            return float(self.rig.setting_for_distance(distance_mm))
        except ValueError:  # out of reach, or no calibration (HardwareError): the range's end
            d_lo, d_hi = self._range_distances()
            near = distance_mm <= reach[0]
            # Which end of the range focuses nearer depends on the lens and its calibration.
            return self.setting_limits[0 if (d_lo < d_hi) == near else 1]

    def _range_distances(self) -> tuple[float, float]:
        lo, hi = self.setting_limits
        d = [self._distance_mm(v) for v in (lo, hi)]
        d = [x if math.isfinite(x) else math.inf for x in d]  # NaN (unknown) counts as far
        return d[0], d[1]

    # -- lifetime --------------------------------------------------------------------------------
    @property
    def closed(self) -> bool:
        return self._closed

    def close(self, timeout: float = 5.0) -> None:
        """Put the lens in standby and release the rig (idempotent).

        Waits up to ``timeout`` for a frame or sweep in progress; the lens goes to standby even
        if that one does not finish (a hung camera must not keep the lens driven). A standby
        that fails is kept in :attr:`close_error` (a :class:`~modar.hardware.errors.StandbyError`:
        the viewer exits with status 3 naming it) rather than raised into the engine's shutdown;
        the ``with`` form raises it.
        """
        if self._closed:
            return
        locked = self._lock.acquire(timeout=timeout)
        try:
            if self._closed:
                return
            self._closed = True
            try:
                self.rig.close()
            except StandbyError as exc:
                self.close_error = exc
        finally:
            if locked:
                self._lock.release()

    def __enter__(self) -> LiveSource:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
        if self.close_error is not None:
            raise self.close_error


def open_live(
    lens_kind: str = "max14574",
    camera_kind: str | None = None,
    *,
    name: str | None = None,
    **rig_options: Any,
) -> LiveSource:
    """:func:`modar.hardware.open_rig` as a :class:`LiveSource`; raises ``HardwareError`` (a
    ``ValueError``) naming the device when it cannot be opened."""
    from modar.hardware.rig import default_camera_kind

    simulated = (
        lens_kind.startswith("simulated")
        and (camera_kind or default_camera_kind(lens_kind)) == "simulated"
    )
    return LiveSource(
        open_rig(lens_kind, camera_kind, **rig_options), name=name, simulated=simulated
    )


class SimulatedSource(LiveSource):
    """The simulated rig: :class:`LiveSource` over the simulated liquid lens and camera.

    The simulated camera renders the scene with the thin-lens defocus model wherever the
    simulated lens focuses at that instant, adds sensor noise (new noise each frame, as a real
    sensor) and quantises to 8 bits, so the voltage slider and sweeps run the same code as on
    the real rig. Its clock is virtual: the rig's settle time is honoured without waiting.

    Parameters
    ----------
    scene : str or modar.simulate.Scene
        A registered scene's name (:func:`modar.simulate.scene_names`), or a rendered scene.
    width, height : int, optional
        Image size (the scene's default otherwise).
    seed : int
        Seed of the scene's textures and of the sensor noise.
    n_layers : int
        Depth slabs of the renderer (fewer is faster and coarser).
    rig_options
        More :func:`modar.hardware.open_rig` arguments (``calibration``, ``settle_s`` …).
    """

    def __init__(
        self,
        scene: Any = "thesis-scene",
        *,
        width: int | None = None,
        height: int | None = None,
        seed: int = 0,
        n_layers: int = 48,
        **rig_options: Any,
    ) -> None:
        from modar.simulate import render_scene  # the renderer is only needed for simulated rigs

        if not hasattr(scene, "rgb"):
            scene = render_scene(scene, width=width, height=height, seed=seed)
        camera_options = {"n_layers": int(n_layers), **rig_options.pop("camera_options", {})}
        lens_kind = rig_options.pop("lens_kind", "simulated")
        if not str(lens_kind).startswith("simulated"):
            raise ValueError(f"a simulated rig needs a simulated lens, not {lens_kind!r}")
        rig = open_rig(
            lens_kind,
            "simulated",
            scene=scene,
            seed=seed,
            camera_options=camera_options,
            **rig_options,
        )
        super().__init__(rig, name=scene.name, simulated=True)
        if self.lens is not None:
            self.setting_limits = finite_focus_limits(self.lens, self.setting_limits)


def finite_focus_limits(
    lens: LiquidLens, limits: tuple[float, float], step: float = 0.1
) -> tuple[float, float]:
    """The part of ``limits`` (volts) where ``lens`` focuses at a finite distance.

    The simulated lens below ~29.1 V focuses beyond infinity: the simulated scene is blurred
    everywhere and the slider's caption can only say so, so the simulated rig's slider starts
    where the focus is real. The end is the volts that focus at infinity, moved ``step`` inside
    (the 0.1 V past it focuses ~29 m away on the default model). Limits that are finite at both
    ends, or never, are returned as they are. (A real lens keeps its driver's limits.)
    """
    lo, hi = (float(v) for v in limits)
    far = [math.isinf(lens.focus_distance_mm(v)) for v in (lo, hi)]
    if far[0] == far[1]:
        return lo, hi
    try:
        v_inf = lens.volts_for_distance(math.inf)
    except ValueError:  # no root inside the model's drive range: leave the limits alone
        return lo, hi
    if far[0]:
        lo = max(lo, round(math.floor(v_inf / step + 1.0 + 1e-9) * step, 9))
    else:
        hi = min(hi, round(math.ceil(v_inf / step - 1.0 - 1e-9) * step, 9))
    return (lo, hi) if lo < hi else tuple(float(v) for v in limits)  # type: ignore[return-value]
