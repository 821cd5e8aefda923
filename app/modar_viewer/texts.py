"""The viewer's texts: the status line, the About panel, the live-frame caption and the curve title
(pure functions of a view; the GUI shows them)."""

from __future__ import annotations

import math
from typing import Any

from modar.method import get_method
from modar.stackmeta import ASSUMED_HFOV_DEG

from .compute import COMPARE_COLOUR
from .params import SourceInfo, Status, View

#: Stage timings shown in the status line, in pipeline order.
_STAGES = (
    ("load_s", "load"),
    ("register_s", "register"),
    ("live_s", "live"),
    ("measure_s", "measure"),
    ("best_s", "best"),
    ("refine_s", "refine"),
    ("cloud_s", "cloud"),
    ("pictures_s", "pictures"),
    ("compare_s", "compare"),
)


def _fmt_s(seconds: float) -> str:
    return f"{seconds * 1000:.0f} ms" if seconds < 10 else f"{seconds:.1f} s"


def _pct(rate: float) -> str:
    return f"{100 * rate:.1f} %"


def shows_text(status: Status) -> str:
    """What the depth picture and the cloud show, and how the rejected pixels look in them: one
    phrase for the status and the picture's legend (they must say the same thing)."""
    rejected = (
        _pct(1.0 - status.measured_fill_rate) if math.isfinite(status.measured_fill_rate) else "?"
    )
    if status.shows == "dense" and status.measured_fill_rate == 1.0:
        return "dense: every pixel passed the threshold, none is filled"
    if status.shows == "dense":
        how = (
            "hatched magenta on the map, tinted magenta in the cloud"
            if status.mark_rejected
            else "not marked (Mark rejected pixels is off)"
        )
        return f"dense: the {rejected} rejected are filled from measured neighbours, {how}"
    why = ""
    if status.output == "dense":
        why = (
            " (the method fills nothing)"
            if status.fill == "none"
            else " (the fill follows once the threshold stops)"
        )
    hatch = ", hatched magenta" if status.mark_rejected else ""
    return f"measured pixels only{why}: the {rejected} rejected are black{hatch}, not in the cloud"


def depth_legend(status: Status) -> str:
    """The depth picture's caption: the colour bar and :func:`shows_text`."""
    return "**Depth map** (colour bar in mm) · " + shows_text(status)


def method_summary(name: str) -> str:
    """A preset in a few words: ``"log measure, peak none, fill none"`` (and ``", surface 15 px"``
    when it fits a surface to a filled map)."""
    m = get_method(name)
    text = f"{m.measure.kind} measure, peak {m.peak.model}, fill {m.fill.kind}"
    if m.fill.kind != "none" and m.surface.enabled:
        text += f", surface {m.surface.size_px} px"
    return text


def compare_caption(status: Status) -> str:
    """The compared method's depth picture caption (empty while the compare toggle is off)."""
    if not status.compare_method:
        return ""
    hatch = ", hatched" if status.mark_rejected else ""
    return (
        f"**{status.compare_method}** ({method_summary(status.compare_method)}) · measured "
        f"{_pct(status.compare_measured_rate)}, the rest black{hatch} · the colour range above · "
        f"its cloud in {COMPARE_COLOUR}"
    )


def status_markdown(status: Status, source: SourceInfo | None) -> str:
    """The status block: frames, fill rate, depth range, stage timings, and any message or error."""
    lines = []
    if status.error:
        lines.append(f"**⚠ Error:** {status.error}")
    if status.busy:
        lines.append(f"⏳ {status.busy}")
    if status.n_frames:
        rng = status.depth_range_mm
        depth = f"{rng[0]:.0f}–{rng[1]:.0f} mm" if rng else "none"
        points = f"{status.n_points:,}".replace(",", " ")  # thin grouping, no locale commas
        if status.method:
            measured = status.measured_fill_rate
            if math.isfinite(measured):
                lines.append(
                    f"method **{status.method}** · measured **{_pct(measured)}** "
                    "(passed the threshold, before any fill)"
                )
            lines.append(f"shows {shows_text(status)}")
            if status.compare_method:
                lines.append(
                    f"compare: **{status.compare_method}** measured "
                    f"{_pct(status.compare_measured_rate)} (below the depth map; its cloud in "
                    f"{COMPARE_COLOUR})"
                )
        lines.append(
            f"**{status.n_used}** of {status.n_frames} frames · fill **{100 * status.fill_rate:.1f} %** · "
            f"depth **{depth}** · {points} points{' (preview)' if status.preview else ''}"
        )
        t = status.timings_s
        if "total_s" in t:
            parts = [f"{label} {t[key] * 1000:.0f}" for key, label in _STAGES if key in t]
            lines.append(f"last recompute {_fmt_s(t['total_s'])}: " + " · ".join(parts) + " ms")
    elif not status.error and not status.busy:
        lines.append("⏳ starting…")
    if status.message:
        lines.append(f"✓ {status.message}")
    if source is not None and source.intrinsics_guessed:
        lines.append(
            f"_camera intrinsics unknown: the cloud assumes a {ASSUMED_HFOV_DEG:g}° horizontal "
            "field of view (as modar depth)_"
        )
    return "  \n".join(lines)


def about_markdown(
    source: SourceInfo | None,
    sweep: tuple[float, float] | None = None,
    sweep_mm: tuple[float, float] | None = None,
    planes: int | None = None,
) -> str:
    """What MODAR does, in six steps, what the stack on show is (a bundled demo: rendered or real
    photos) and the optics of the rig (with the current sweep)."""
    text = (
        "**MODAR** measures depth from focus: a liquid lens sweeps the focus and one camera films it.\n\n"
        "1. acquire a focal stack, one frame per lens setting\n"
        "2. a focus measure on each frame: sharpness per pixel (the thesis: LoG, Laplacian of Gaussian; "
        "the default method: the Laplacian's energy over a small window)\n"
        "3. keep each pixel's strongest response (and its neighbours, for a sub-plane peak fit)\n"
        "4. its frame index gives the lens setting\n"
        "5. the thin-lens calibration turns the setting into a distance\n"
        "6. depth map (unmeasured pixels filled from measured ones of like colour, unless the output is sparse) "
        "→ point cloud "
        "(metres in the 3D view)\n"
    )
    if source is None:
        return text
    optics = []
    if source.focal_length_mm:
        optics.append(f"f = {source.focal_length_mm:g} mm")
    if source.f_number:
        optics.append(f"f/{source.f_number:g}")
    if source.lens is not None:
        optics.append(f"liquid lens {source.lens.min_volts:g}–{source.lens.max_volts:g} V")
    unit = source.setting_unit
    if sweep is not None and sweep_mm is not None:
        lo, hi = min(sweep), max(sweep)
        optics.append(
            f"sweep {lo:.2f}–{hi:.2f} {unit} = {sweep_mm[0]:.0f}–{sweep_mm[1]:.0f} mm"
            + (f", {planes} planes" if planes else "")
        )
    else:
        d0, d1 = source.distance_range_mm
        optics.append(f"{source.n_frames} frames, {d0:.0f}–{d1:.0f} mm")
    what = f"\n{source.about}\n" if source.about else ""
    return text + what + "\n**Rig:** " + " · ".join(optics) + f"  \n_{source.kind} · {source.name}_"


def distance_text(d_mm: float) -> str:
    """A focus distance as people read it: mm up to 10 m, metres beyond, ∞ at infinity."""
    if math.isinf(d_mm):
        return "∞"
    return f"{d_mm:.0f} mm" if d_mm < 10_000 else f"{d_mm / 1000:.1f} m"


def distance_span(a_mm: float, b_mm: float) -> str:
    """Two distances, the unit once when both are in mm: ``311–1204 mm``."""
    a, b = distance_text(a_mm), distance_text(b_mm)
    if a.endswith(" mm") and b.endswith(" mm"):
        return f"{a[:-3]}–{b}"
    return f"{a} – {b}"


def live_caption(view: View) -> str:
    """One line under the live frame: which frame, which setting, where the focus is."""
    frame, src = view.live_frame, view.source
    if frame is None or src is None:
        return ""
    which = f"frame {frame.index + 1}/{src.n_frames}" if frame.index is not None else "live frame"
    d = frame.focus_distance_mm
    if math.isnan(d):
        where = "focus distance unknown (no calibration)"
    elif math.isinf(d):
        # The lens is weaker than infinity needs (a live lens may be driven there): no real
        # object distance is imaged sharply.
        where = "focus **beyond infinity**: nothing in view is sharp"
    else:
        where = f"in focus at **{distance_text(d)}**"
    value = f"{frame.setting:.2f}" if src.setting_unit in ("V", "dpt") else f"{frame.setting:g}"
    return f"{which} · {value} {src.setting_unit} · {where}"


def sweep_caption(view: View) -> str:
    """One line under the sweep slider: its two ends (the slider shows only its range's), what
    they focus at, and what they select (recorded) or capture next (a rig)."""
    p, src = view.params, view.source
    if p is None or src is None:
        return ""
    lo, hi = sorted((p.sweep_lo, p.sweep_hi))
    digits = 2 if src.setting_unit in ("V", "dpt") else 0
    ends = f"**{lo:.{digits}f}–{hi:.{digits}f} {src.setting_unit}**"
    if not src.can_capture:
        mm = view.status.sweep_mm
        reach = f" · {distance_span(*mm)}" if mm else ""
        n, total = view.status.n_used, src.n_frames
        return f"{ends}{reach} · " + (f"all {n} frames" if n == total else f"{n} of {total} frames")
    reach = ""
    if src.lens is not None:
        d = sorted(src.lens.focus_distance_mm(v) for v in (lo, hi))
        reach = f" · {distance_span(*d)}"
    return f"next capture {ends}{reach} · {p.planes} planes"


def method_caption(measure: str) -> str:
    """What the sigma and threshold sliders set for ``measure`` (a caption, not a tooltip)."""
    if measure == "log":
        return (
            "_Sigma: the LoG's Gaussian. Threshold: a pixel's best response (gray levels); "
            "below it the pixel is not measured._"
        )
    return (
        "_Sigma: the Laplacian energy's window. Threshold: a pixel's focus peak over its "
        "curve's mean (dB); below it the pixel is not measured._"
    )


def out_of_range(label: str, value: Any, lo: Any, hi: Any) -> str | None:
    """Why a typed ``value`` is refused by a control spanning ``lo`` … ``hi`` (None: it fits).

    Vectors (a pixel's u, v) are checked per component; a bound of None is no bound.
    """
    values, los, his = (v if isinstance(v, (tuple, list)) else (v,) for v in (value, lo, hi))
    for k, v in enumerate(values):
        a = los[k] if lo is not None else None
        b = his[k] if hi is not None else None
        if (a is None or v >= a - 1e-9) and (b is None or v <= b + 1e-9):
            continue
        if a is not None and b is not None:
            span = f"outside {a:g} … {b:g}"
        else:
            span = f"below {a:g}" if a is not None else f"above {b:g}"
        return (
            f"{label}: {v:g} is {span}, not applied; leaving the box sets the nearest end. "
            "Number boxes drop letters: 1e9 arrives as 19."
        )
    return None


def _curve_title(view: View) -> str:
    c = view.curve
    if c is None:
        return "Click a point of the cloud"
    if math.isfinite(c.depth_mm):
        return f"pixel ({c.u}, {c.v}): {c.depth_mm:.0f} mm" + ("" if c.measured else " (filled)")
    return f"pixel ({c.u}, {c.v}): not measured (its peak had to reach {c.threshold:.3g} {c.unit})"


# --------------------------------------------------------------------------- the GUI
