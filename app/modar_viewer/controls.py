"""The viewer's control panel, one folder per function (built onto a :class:`~.gui.ViewerGui`,
whose callbacks :meth:`~.gui.ViewerGui._bind` connects): what each control is, its range,
its caption. ``g`` is the GUI object that keeps the handles; ``gui`` its server's GUI API."""

from __future__ import annotations

from typing import Any

import numpy as np
import viser
import viser.uplot

from modar.cloud import COLORMAPS
from modar.method import MEASURE_KINDS, PRESETS
from modar.stages import FILL_KINDS, PEAK_MODELS

from . import compute
from .params import OUTPUTS, SURFACE_CHOICES, Params, measure_controls, surface_label
from .texts import method_caption


def pixel_folder(g: Any, gui: Any) -> None:
    """The pixel's focus curve: a folder that appears above the lens controls once a point is picked."""
    g.pixel_folder = gui.add_folder("Pixel", expand_by_default=True, visible=False)
    with g.pixel_folder:
        g.curve = gui.add_uplot(
            (
                np.array([0.0, 1.0]),
                np.array([0.0, 0.0]),
                np.array([np.nan, np.nan]),
                np.array([0.0, 0.0]),
            ),
            (
                viser.uplot.Series(label="focus distance (mm)"),
                viser.uplot.Series(label="response", stroke="#f0a030", width=2),
                viser.uplot.Series(
                    label="winner",
                    stroke="#ff4040",
                    width=0,
                    points=viser.uplot.Series_Points(show=True, size=9, fill="#ff4040"),
                ),
                viser.uplot.Series(label="threshold", stroke="#8888aa", width=1, dash=(4.0, 4.0)),
            ),
            title="Click a point of the cloud",
            scales={
                "x": viser.uplot.Scale(time=False, auto=True),
                "y": viser.uplot.Scale(auto=True),
            },
            legend=viser.uplot.Legend(show=True, live=False),
            axes=(
                viser.uplot.Axis(label="focus distance (mm)", stroke="#bbb"),
                viser.uplot.Axis(label="response", stroke="#bbb"),
            ),
            height=200,
            visible=False,
        )
        g.pixel = gui.add_vector2(
            "Pixel (u, v)",
            (0.0, 0.0),
            step=1.0,
            hint="Inspect a pixel of the frames by its column and row",
        )


def lens_folder(g: Any, gui: Any, p: Params) -> None:
    """Lens & sweep: the lens setting (a frame, for a recording), the sweep's range and planes."""
    with gui.add_folder("Lens & sweep"):
        # No hint= on a slider: viser's tooltip reopens under a pointer resting on the slider
        # after a drag (a range slider keeps it open during the drag) and covers the
        # controls above it; the captions under the sliders say what the hints said.
        g.setting = gui.add_slider("Lens (V)", 0.0, 1.0, 0.01, 0.5)
        g.live_line = gui.add_markdown("")
        g.sweep = gui.add_multi_slider("Sweep (V)", 0.0, 1.0, 0.01, (0.0, 1.0), min_range=0.01)
        g.sweep_line = gui.add_markdown("")
        g.planes = gui.add_slider("Planes", 2, 64, 1, int(p.planes))
        g.capture = gui.add_button("Capture sweep", icon=viser.Icon.CAMERA, visible=False)


def method_folder(g: Any, gui: Any, p: Params) -> None:
    """Depth from focus: the method and the controls of its stages."""
    with gui.add_folder("Depth from focus"):
        ctl = measure_controls(p.measure)
        g.method = gui.add_dropdown(
            "Method",
            tuple(PRESETS),
            initial_value=p.method,
            hint="A preset of every choice below: 'default' is the measured best "
            "(dense); 'thesis' is Algorithm 1 as the thesis ran it",
        )
        g.measure = gui.add_dropdown(
            "Focus measure",
            MEASURE_KINDS,
            initial_value=p.measure,
            hint="log: |Laplacian of Gaussian| per pixel (the thesis) · "
            "laplacian-energy: the squared Laplacian over a Gaussian window",
        )
        g.sigma = gui.add_slider(ctl.sigma_label, *ctl.sigma_range, float(p.sigma_px))
        g.threshold = gui.add_slider(ctl.threshold_label, *ctl.threshold_range, float(p.threshold))
        g.method_line = gui.add_markdown(method_caption(p.measure))
        g.peak = gui.add_dropdown(
            "Peak model",
            PEAK_MODELS,
            initial_value=p.peak,
            hint="Sub-plane peak of each pixel's focus curve (none: the winning plane)",
        )
        g.fill = gui.add_dropdown(
            "Fill",
            FILL_KINDS,
            initial_value=p.fill,
            hint="How unmeasured pixels are filled (none: they stay empty)",
        )
        g.surface = gui.add_dropdown(
            "Surface fit",
            tuple(SURFACE_CHOICES),
            initial_value=surface_label(p.surface_px),
            hint="A local biquadratic over the filled map, taken where it stays within half a plane "
            "of it (never across a step; off: the fill's map as it is)",
        )
        g.output = gui.add_dropdown(
            "Cloud / export uses",
            OUTPUTS,
            initial_value=p.output,
            hint="dense: every pixel (filled) · sparse: the measured pixels only",
        )
        g.mark_rejected = gui.add_checkbox(
            "Mark rejected pixels",
            p.mark_rejected,
            hint="Hatch the pixels the threshold rejected on the depth map (magenta) and tint "
            "them in the cloud — in dense output they are filled, so nothing else shows them",
        )
        g.compare = gui.add_checkbox(
            "Compare with the thesis",
            p.compare,
            hint="The thesis method (Algorithm 1) on the same frames: its depth map under "
            "this one, over the same colour range, and its cloud in "
            f"{compute.COMPARE_COLOUR}",
        )
        g.show_compare_cloud = gui.add_checkbox(
            "Show thesis cloud",
            True,
            hint=f"The compared cloud ({compute.COMPARE_COLOUR})",
            visible=bool(p.compare),  # only beside the compare toggle that makes it
        )


def display_folder(g: Any, gui: Any, p: Params) -> None:
    """Display: colours, depth range, the cloud's points and the 3D overlays."""
    with gui.add_folder("Display"):
        gui.add_markdown(
            "_3D view in metres, in the rig's camera frame: x right, y down, z forward. "
            "Click a point of the cloud to see its depth and focus curve._"
        )
        g.colormap = gui.add_dropdown("Colormap", COLORMAPS, initial_value=p.colormap)
        g.depth_auto = gui.add_checkbox(
            "Auto depth range", p.depth_auto, hint="1st–99th percentile of the measured depths"
        )
        lo, hi = p.depth_range_mm
        g.depth_range = gui.add_multi_slider(
            "Depth range (mm)",
            0.0,
            max(float(hi), 1.0),
            1.0,
            (float(lo), float(hi)),
            min_range=1.0,
            disabled=p.depth_auto,
        )
        g.point_size = gui.add_slider("Point size (mm)", 0.1, 20.0, 0.1, float(p.point_size_mm))
        g.max_points = gui.add_slider("Max points", 10_000, 400_000, 10_000, int(p.max_points))
        g.color_by = gui.add_dropdown(
            "Colour cloud by", ("image", "depth"), initial_value=p.color_by
        )
        g.show_cloud = gui.add_checkbox("Show cloud", True)
        g.show_frustum = gui.add_checkbox("Show camera", True)
        g.reset_view = gui.add_button("Reset view", icon=viser.Icon.HOME)


def files_folder(g: Any, gui: Any) -> None:
    """Files: open, save and export (disabled, with the reason, when the viewer has no data folder)."""
    with gui.add_folder("Files", expand_by_default=False):
        off = not g.files.enabled
        gui.add_markdown(
            f"_{g.files.reason}_"
            if off
            else "_Folder names are relative to the viewer's data folder._"
        )
        g.open_path = gui.add_text(
            "Stack folder",
            "",
            hint="A folder with stack.json and its frames, in the data folder",
            disabled=off,
        )
        g.open_button = gui.add_button("Open stack", icon=viser.Icon.FOLDER_OPEN, disabled=off)
        g.save_path = gui.add_text(
            "Save to folder",
            "modar-stack",
            disabled=off,
            hint="Writes the frames of the current sweep (atomic) into the data folder",
        )
        g.overwrite = gui.add_checkbox(
            "Replace an existing stack",
            False,
            disabled=off,
            hint="Only a folder holding nothing but a stack its stack.json lists",
        )
        g.save_button = gui.add_button("Save stack", icon=viser.Icon.DEVICE_FLOPPY, disabled=off)
        g.export = gui.add_button_group(
            "Export",
            tuple(compute.EXPORTS),
            hint="PLY: every pixel of the chosen output (dense or sparse) in mm · mesh: the depth "
            "map triangulated, cut at depth steps (GLB, mm) · depth PNG: 16-bit mm, 0 = unknown",
        )
