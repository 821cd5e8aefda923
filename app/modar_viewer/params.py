"""What the viewer's user can change (:class:`Params`) and what it shows (:class:`View`).

The depth method is a preset of :data:`modar.method.PRESETS` with the viewer's controls applied
(:func:`method_of`). Two controls mean what the focus measure makes of them
(:data:`MEASURE_CONTROLS`): the *sigma* slider is the LoG's ``measure.sigma_px`` (the thesis) or
the Laplacian energy's ``measure.window_sigma_px`` (the default); the *threshold* is
``select.min_response`` in gray levels (LoG) or ``select.min_peak_db`` in dB (Laplacian energy).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from modar.method import MEASURE_KINDS, PRESETS, Method, get_method
from modar.optics import LiquidLens
from modar.pipeline import DepthResult
from modar.sweep import FocusState

from . import compute
from .sources import Frame, Source

__all__ = [
    "Params",
    "SourceInfo",
    "Status",
    "View",
    "PublishRecord",
    "MeasureControls",
    "MEASURE_CONTROLS",
    "measure_controls",
    "method_fields",
    "measure_fields",
    "method_of",
    "default_params",
    "OUTPUTS",
    "DEFAULT_METHOD",
    "MAX_CAPTURE_PLANES",
    "THRESHOLD_FIELDS",
    "TUNED_FIELDS",
    "Tuning",
    "remember_tuning",
    "switch_method",
    "switch_measure",
    "COMPARE_METHOD",
    "SURFACE_CHOICES",
    "surface_label",
]

ColorBy = Literal["image", "depth"]

#: What the cloud, the depth picture and the exports use: the dense (filled) or the measured map.
OUTPUTS = ("dense", "sparse")

#: The surface fit's control: its label → ``SurfaceConfig.size_px`` (0 = off; 15 px is the default's).
SURFACE_CHOICES = {"off": 0, "11 px": 11, "15 px": 15, "21 px": 21}


def surface_label(size_px: int) -> str:
    """The control's label of a surface fit's size (a size the control does not list: ``"N px"``)."""
    return next((k for k, v in SURFACE_CHOICES.items() if v == size_px), f"{size_px} px")


#: The preset the viewer opens with.
DEFAULT_METHOD = "default"

#: The method the compare toggle shows beside the current one: Algorithm 1 as the thesis ran it.
COMPARE_METHOD = "thesis"

#: Most planes a capture may take (the planes slider's top for simulated and live rigs).
MAX_CAPTURE_PLANES = 64


@dataclass(frozen=True)
class MeasureControls:
    """What the sigma and threshold controls set for one kind of focus measure.

    ``*_field`` names the :class:`~modar.method.MeasureConfig` / :class:`~modar.stages.SelectConfig`
    field; ``*_range`` is the slider's (min, max, step); ``response_unit`` the measure's units.
    """

    sigma_field: str
    sigma_label: str
    sigma_range: tuple[float, float, float]
    threshold_field: str
    threshold_label: str
    threshold_range: tuple[float, float, float]
    response_unit: str


MEASURE_CONTROLS: dict[str, MeasureControls] = {
    "log": MeasureControls(
        "sigma_px",
        "LoG sigma (px)",
        (0.0, 5.0, 0.1),
        "min_response",
        "Threshold (gray levels)",
        (0.0, 20.0, 0.25),
        "gray levels",
    ),
    # The energy's window must be > 0 px; its threshold is the peak over the focus curve's mean.
    "laplacian-energy": MeasureControls(
        "window_sigma_px",
        "Energy window sigma (px)",
        (0.25, 5.0, 0.05),
        "min_peak_db",
        "Peak threshold (dB)",
        (0.0, 15.0, 0.25),
        "gray levels²",
    ),
}
assert set(MEASURE_CONTROLS) == set(MEASURE_KINDS), "every focus measure needs its controls"


def measure_controls(kind: str) -> MeasureControls:
    """The controls of measure ``kind``; a ``ValueError`` names the known kinds."""
    try:
        return MEASURE_CONTROLS[kind]
    except KeyError:
        raise ValueError(
            f"unknown focus measure {kind!r}; known: {', '.join(MEASURE_KINDS)}"
        ) from None


def _reference(base: Method, kind: str) -> Method:
    """Where a measure's settings come from: ``base`` when it uses that measure, else the first
    preset that does (the thesis for the LoG, the default for the Laplacian energy)."""
    measure_controls(kind)
    if base.measure.kind == kind:
        return base
    return next(m for m in PRESETS.values() if m.measure.kind == kind)


def measure_fields(kind: str, preset: str = DEFAULT_METHOD) -> dict[str, Any]:
    """The :class:`Params` values that switching preset ``preset`` to measure ``kind`` sets:
    the measure and its own sigma and threshold (their units change with it)."""
    ref, ctl = _reference(get_method(preset), kind), measure_controls(kind)
    return {
        "measure": kind,
        "sigma_px": float(getattr(ref.measure, ctl.sigma_field)),
        "threshold": float(getattr(ref.select, ctl.threshold_field)),
    }


def method_fields(name: str) -> dict[str, Any]:
    """The :class:`Params` values of the preset ``name`` of :data:`modar.method.PRESETS`."""
    m = get_method(name)
    return {
        "method": m.name,
        **measure_fields(m.measure.kind, m.name),
        "peak": m.peak.model,
        "fill": m.fill.kind,
        "surface_px": m.surface.size_px,
    }


_DEFAULT = method_fields(DEFAULT_METHOD)


@dataclass(frozen=True)
class Params:
    """Everything the user can change. Units are in the names; settings are in the source's units."""

    setting: float  # lens setting of the live frame
    sweep_lo: float  # sweep range (settings), either order
    sweep_hi: float
    planes: int  # at most this many planes from the range
    # The depth method: a preset and the controls that map onto its fields (see method_of).
    method: str = _DEFAULT["method"]
    measure: str = _DEFAULT["measure"]  # MeasureConfig.kind
    sigma_px: float = _DEFAULT["sigma_px"]  # LoG: sigma_px; Laplacian energy: window_sigma_px
    threshold: float = _DEFAULT[
        "threshold"
    ]  # LoG: min_response, gray levels; energy: min_peak_db, dB
    peak: str = _DEFAULT["peak"]  # PeakConfig.model
    fill: str = _DEFAULT["fill"]  # FillConfig.kind
    surface_px: int = _DEFAULT["surface_px"]  # SurfaceConfig.size_px (0 = off)
    output: str = "dense"  # cloud / depth picture / exports: "dense" or "sparse" (OUTPUTS)
    colormap: str = "turbo"
    depth_auto: bool = True
    depth_range_mm: tuple[float, float] = (0.0, 0.0)  # used when depth_auto is off
    point_size_mm: float = 3.0
    max_points: int = 100_000
    color_by: ColorBy = "image"
    pick_px: tuple[int, int] | None = None  # (u, v) pixel whose focus curve is shown
    mark_rejected: bool = True  # hatch / tint the pixels the threshold rejected (before the fill)
    compare: bool = False  # the COMPARE_METHOD's depth map and cloud beside the method's


#: Controls that only change the selection of measured pixels (no focus measure, no running best).
THRESHOLD_FIELDS = frozenset({"threshold"})


def method_of(p: Params) -> Method:
    """The :class:`~modar.method.Method` that ``p`` describes: its preset with the viewer's controls
    applied (named after the preset, with ``*`` when a control differs from it)."""
    base = get_method(p.method)
    ref, ctl = _reference(base, p.measure), measure_controls(p.measure)
    measure = dataclasses.replace(
        ref.measure, registration=base.measure.registration, **{ctl.sigma_field: float(p.sigma_px)}
    )
    # A window the user sets keeps the noise adaptation (it pre-smooths the frames and leaves the
    # window as set), as ``modar depth --window-sigma`` does.
    # Both floors are in the measure's terms: the one the threshold does not set comes with it.
    floors = {
        "min_response": ref.select.min_response,
        "min_peak_db": ref.select.min_peak_db,
        ctl.threshold_field: float(p.threshold),
    }
    select = dataclasses.replace(base.select, **floors)
    m = dataclasses.replace(
        base,
        measure=measure,
        select=select,
        peak=dataclasses.replace(base.peak, model=p.peak),
        fill=dataclasses.replace(base.fill, kind=p.fill),
        surface=dataclasses.replace(base.surface, size_px=int(p.surface_px)),
    )
    return m if m == base else dataclasses.replace(m, name=base.name + "*")


#: The controls whose meaning (and units) depend on the focus measure: a method switch keeps the
#: user's values for the measure they were set under.
TUNED_FIELDS = ("sigma_px", "threshold")

#: The user's tuned sigma / threshold per focus measure: kind → {field: value} (only the values
#: that differ from the preset's own).
Tuning = dict[str, dict[str, float]]


def remember_tuning(p: Params, tuning: Tuning) -> Tuning:
    """``tuning`` with ``p``'s sigma and threshold recorded for its measure where they differ from
    its preset's own (where they equal it, a remembered value is forgotten: it is the preset's)."""
    own = measure_fields(p.measure, p.method)
    tuned = {f: float(getattr(p, f)) for f in TUNED_FIELDS if float(getattr(p, f)) != own[f]}
    return {**tuning, p.measure: tuned}


def _say(kind: str, fld: str, value: float) -> str:
    """``"peak threshold 3 dB"``: a control's name (from its label) with its value and unit."""
    ctl = measure_controls(kind)
    label = ctl.sigma_label if fld == "sigma_px" else ctl.threshold_label
    name, _, unit = label.partition(" (")
    first = name.split()[0]
    name = name[0].lower() + name[1:] if first[1:].islower() else name  # "LoG" stays "LoG"
    return f"{name} {value:g} {unit.rstrip(')')}"


def _carry(
    p: Params, tuning: Tuning, target: dict[str, Any], whose: str
) -> tuple[dict[str, Any], Tuning, list[str]]:
    """``target`` (the Params values of a switch) with the user's tuned sigma / threshold of the
    target measure applied; the remembered tuning; what the switch did with the tuned values."""
    tuning = remember_tuning(p, tuning)
    kind, notes = target["measure"], []
    mine = tuning.get(kind, {})
    changes = {**target, **mine}
    if mine:
        verb = "kept" if kind == p.measure else "restored"
        notes.append(f"{verb} your " + " and ".join(_say(kind, f, v) for f, v in mine.items()))
    left = tuning.get(p.measure, {}) if kind != p.measure else {}
    if left:  # other units: they cannot carry over, and come back with their measure
        own = " and ".join(_say(kind, f, changes[f]) for f in left if f not in mine)
        yours = " and ".join(_say(p.measure, f, v) for f, v in left.items())
        notes.append(
            (f"{own} ({whose}); " if own else "")
            + f"kept for the {p.measure} measure: your {yours}"
        )
    return changes, tuning, notes


def switch_method(
    p: Params, tuning: Tuning, name: str
) -> tuple[dict[str, Any], Tuning, str | None]:
    """What switching ``p`` to preset ``name`` sets: the preset's values, with the user's tuned
    sigma and threshold of its measure kept (the same measure) or restored (set before, under this
    measure). Returns the changes, the remembered tuning, and a note saying what was kept, restored
    or reset (``None`` when no tuned value was involved)."""
    target = method_fields(name)
    changes, tuning, notes = _carry(p, tuning, target, "the preset's")
    base = get_method(p.method)
    shown = {"surface_px": surface_label}  # how a field's value reads in the note
    reset = [
        f"{label} {shown.get(key, str)(getattr(p, key))} → {shown.get(key, str)(target[key])}"
        for key, label, own in (
            ("peak", "peak model", base.peak.model),
            ("fill", "fill", base.fill.kind),
            ("surface_px", "surface fit", base.surface.size_px),
        )
        if getattr(p, key) != own and getattr(p, key) != target[key]
    ]
    if reset:
        notes.append(", ".join(reset) + " (the preset's)")
    return changes, tuning, (f"{name}: " + "; ".join(notes)) if notes else None


def switch_measure(
    p: Params, tuning: Tuning, kind: str
) -> tuple[dict[str, Any], Tuning, str | None]:
    """What switching ``p``'s focus measure to ``kind`` sets: its own sigma and threshold (their
    units change), or the ones the user set under it before; as :func:`switch_method`."""
    changes, tuning, notes = _carry(p, tuning, measure_fields(kind, p.method), "the measure's own")
    return changes, tuning, (f"{kind}: " + "; ".join(notes)) if notes else None


def default_params(source: Source, method: str = DEFAULT_METHOD) -> Params:
    """Parameters a source opens with: its default sweep, the live frame mid-sweep, ``method``."""
    lo, hi, planes = source.default_sweep()
    stack = source.stack
    if stack is not None:
        setting = float(stack.settings[len(stack) // 2])
        d = stack.distances_mm
        near, far = float(d.min()), float(d.max())
    else:
        setting = round(0.5 * (lo + hi), 2)
        near, far = (
            sorted(float(source.lens.focus_distance_mm(v)) for v in (lo, hi))
            if source.lens
            else (0.0, 0.0)
        )
        if not (math.isfinite(near) and math.isfinite(far)):  # a sweep reaching beyond infinity
            near, far = 0.0, 0.0
    point_size = Params.point_size_mm
    if stack is not None and near > 0:
        h, w = stack.shape[:2]
        K, _ = compute.intrinsics_or_guess(source.camera, w, h)
        fov = float(2 * math.atan2(h / 2, K[1, 1]))
        point_size = compute.point_footprint_mm((near, far), fov, (w, h), Params.max_points)
    return Params(
        setting=setting,
        sweep_lo=lo,
        sweep_hi=hi,
        planes=planes,
        depth_range_mm=(float(math.floor(near)), float(math.ceil(far))),
        point_size_mm=point_size,
        **method_fields(method),
    )


@dataclass(frozen=True)
class SourceInfo:
    """What the GUI needs to lay out controls for a source."""

    kind: str
    name: str
    setting_kind: str
    setting_label: str
    setting_unit: str
    setting_limits: tuple[float, float]
    can_capture: bool
    max_planes: int
    n_frames: int
    width: int
    height: int
    distance_range_mm: tuple[float, float]
    focal_length_mm: float | None
    f_number: float | None
    lens: LiquidLens | None
    intrinsics_guessed: bool
    fov_y_rad: float
    about: str = ""  # what the stack is (a bundled demo's description), for the About panel


@dataclass(frozen=True)
class Status:
    """The status line: what was computed last, how long it took, and any error."""

    n_frames: int = 0
    n_used: int = 0
    fill_rate: float = float("nan")
    depth_range_mm: tuple[float, float] | None = None
    method: str = ""
    output: str = "dense"  # the output control
    shows: str = "dense"  # what the picture and cloud show: "sparse" when the method fills nothing
    fill: str = ""  # the method's FillConfig.kind
    mark_rejected: bool = True  # the rejected pixels are hatched (picture) and tinted (cloud)
    measured_fill_rate: float = float("nan")  # measured (sparse) pixels, whatever the output
    compare_method: str | None = None  # the method shown beside it (compare toggle), if any
    compare_measured_rate: float = float("nan")  # … and its measured pixels
    n_points: int = 0
    preview: bool = False
    sweep_mm: tuple[float, float] | None = None
    timings_s: dict[str, float] = field(default_factory=dict)
    busy: str | None = None
    message: str | None = None
    error: str | None = None


@dataclass(frozen=True)
class View:
    """A complete, immutable picture of what the viewer shows (arrays are never mutated later).

    ``revision`` increases with every publish. Pictures are RGB uint8 sized for the panel.
    ``result`` is the depth as shown: its ``depth_mm`` is the chosen output (dense or sparse);
    ``state`` is the sweep's running best it was refined from.
    """

    revision: int = 0
    params: Params | None = None
    source: SourceInfo | None = None
    live_image: np.ndarray | None = None
    live_frame: Frame | None = None
    live_response_image: np.ndarray | None = None
    live_response_top: float = 0.0
    selection: tuple[int, ...] = ()
    state: FocusState | None = None
    result: DepthResult | None = None
    K: np.ndarray | None = None
    composite_image: np.ndarray | None = None
    depth_image: np.ndarray | None = None
    depth_range_mm: tuple[float, float] | None = None
    cloud_points_m: np.ndarray | None = None
    cloud_colors: np.ndarray | None = None
    cloud_preview: bool = False
    point_size_m: float = 0.003
    overhead_image: np.ndarray | None = None
    curve: compute.FocusCurve | None = None
    camera_pose: tuple[np.ndarray, np.ndarray] | None = None  # (position, look_at), metres
    # The compare toggle: COMPARE_METHOD's result on the same frames, its depth picture (same
    # colour range) and its cloud (metres); None while the toggle is off.
    compare_result: DepthResult | None = None
    compare_image: np.ndarray | None = None
    compare_points_m: np.ndarray | None = None
    status: Status = field(default_factory=Status)


@dataclass(frozen=True)
class PublishRecord:
    """When the last publish happened and which change it answered (for benchmarks)."""

    revision: int
    changed: frozenset[str]
    change_t: float  # perf_counter of the newest parameter change it includes
    done_t: float  # perf_counter when the sink returned
    preview: bool
