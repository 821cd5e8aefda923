"""The viser GUI: controls that feed the engine, and handles that show its views.

Every control and scene node is server-scoped, so all browser tabs share one state. Callbacks
follow one pattern — read the control, ask the engine — and the engine's worker calls
:meth:`ViewerGui.show` with a new :class:`~modar_viewer.engine.View`, which updates the handles
inside one ``server.atomic()`` block (points and colours of the cloud travel in one message).

3D view units: metres, in the camera frame of the rig (OpenCV: x right, y down, z forward); the
scene's up direction is −y so the view is upright.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

import numpy as np
import viser
import viser.uplot

from . import compute, controls
from .engine import Engine
from .files import DataDir, files_allowed
from .params import MEASURE_CONTROLS, SURFACE_CHOICES, View, measure_controls, surface_label
from .texts import (  # noqa: F401 (_curve_title re-exported)
    _curve_title,
    about_markdown,
    compare_caption,
    depth_legend,
    live_caption,
    method_caption,
    out_of_range,
    status_markdown,
    sweep_caption,
)

__all__ = ["ViewerGui", "serve", "wait_for", "status_markdown", "about_markdown", "live_caption"]

#: Widths of the docked panels (CSS px): the 3D view between them stays the widest panel from a
#: 1280 px wide window up (1280 − 320 − 340 = 620 px).
IMAGES_WIDTH_PX = 320
CONTROLS_WIDTH_PX = 340
#: What the Result tab's first picture shows.
PICTURES = ("all-in-focus composite", "frame at the lens setting")

#: Colours of the 3D overlays (RGB).
_FRUSTUM_RGB = (255, 200, 60)
_PICK_RGB = (255, 70, 70)


class ViewerGui:
    """Builds the controls on ``server`` and keeps the handles in step with ``engine``.

    Parameters
    ----------
    server : viser.ViserServer
    engine : Engine
        Not started yet, or started: the GUI shows its current view at once and every later one.
    """

    def __init__(
        self, server: viser.ViserServer, engine: Engine, *, files: DataDir | None = None
    ) -> None:
        self.server = server
        self.engine = engine
        self.files = files if files is not None else DataDir()  # Open / Save stay inside it
        self.notices: list[
            tuple[Any, str, str]
        ] = []  # (client, title, text) of every notification, for tests and logs
        self._show_lock = threading.Lock()  # the worker, and once __init__, update the handles
        self._cloud: viser.PointCloudHandle | None = None
        self._compare_cloud: viser.PointCloudHandle | None = None
        self._pick_nodes: list[Any] = []
        self._last_error: str | None = None
        # Controls whose last typed value was out of range (by id) → the notification saying so.
        self._refused: dict[int, Any] = {}
        self.downloads: list[tuple[str, int]] = []  # (file name, bytes) sent, for tests and logs
        self._configure_server()
        self._build_images()
        self._build_controls()
        self._build_scene()
        engine.connect(self.show)  # from now on every view comes here
        if engine.view.revision:
            self.show(engine.view, frozenset(f.name for f in dataclasses.fields(View)))

    # ------------------------------------------------------------------ layout
    def _configure_server(self) -> None:
        s = self.server
        s.gui.configure_theme(
            dark_mode=True,
            control_width="medium",
            show_share_button=False,
            brand_color=(230, 160, 40),
        )
        s.gui.set_panel_label("MODAR viewer")
        s.scene.set_up_direction("-y")  # OpenCV camera frame: y points down
        s.initial_camera.up = (0.0, -1.0, 0.0)
        s.initial_camera.fov = math.radians(50.0)
        s.initial_camera.near = 0.005
        s.initial_camera.far = 100.0
        s.gui.main_panel.dock_right()
        s.gui.main_panel.set_width(CONTROLS_WIDTH_PX)

    def _build_images(self) -> None:
        """The left panel: result pictures (shown on first load) and the live lens view.

        The Result tab opens with the status; its first picture is the composite or the frame the
        lens slider selects (:attr:`picture`): moving the slider shows the frame, so its effect is
        never on a hidden tab.
        """
        gui = self.server.gui
        blank = np.zeros((8, 8, 3), np.uint8)
        self.images_panel = gui.add_panel()
        with self.images_panel.add_tab("Result", viser.Icon.PHOTO):
            # The status heads the results, not the controls: its lines come and go with each
            # pass, and above the controls they moved the sliders under the visitor's pointer.
            self.status = gui.add_markdown("⏳ starting…")
            self.picture = gui.add_dropdown("Picture", PICTURES, initial_value=PICTURES[0])
            self.composite_text = gui.add_markdown("**All-in-focus composite**")
            self.composite = gui.add_image(blank, format="jpeg", jpeg_quality=88)
            self.frame_text = gui.add_markdown("**Frame**", visible=False)
            self.frame = gui.add_image(blank, format="jpeg", jpeg_quality=88, visible=False)
            self.depth_legend = gui.add_markdown("**Depth map** (colour bar in mm)")
            self.depth = gui.add_image(blank, format="jpeg", jpeg_quality=92)
            # The compare toggle's picture, under the method's (same width, same colour range).
            self.compare_text = gui.add_markdown("", visible=False)
            self.compare_depth = gui.add_image(blank, format="jpeg", jpeg_quality=92, visible=False)
            gui.add_markdown("**Overhead view** (top-down, far is up, grid in mm)")
            self.overhead = gui.add_image(blank, format="png")
        with self.images_panel.add_tab("Lens", viser.Icon.CAMERA):
            self.live_text = gui.add_markdown("**Live frame**")
            self.live = gui.add_image(blank, format="jpeg", jpeg_quality=88)
            self.response_text = gui.add_markdown("**Focus response of this frame**")
            self.response = gui.add_image(blank, format="jpeg", jpeg_quality=88)
        self.images_panel.dock_left()
        self.images_panel.set_width(IMAGES_WIDTH_PX)

    def _build_controls(self) -> None:
        gui, p = self.server.gui, self.engine.params
        # About starts collapsed: expanded, it filled the panel and pushed every control out of sight.
        with gui.add_folder("About MODAR", expand_by_default=False):
            self.about = gui.add_markdown(about_markdown(None))
        # The pixel's focus curve appears above the lens controls once a point is picked.
        controls.pixel_folder(self, gui)
        controls.lens_folder(self, gui, p)
        controls.method_folder(self, gui, p)
        controls.display_folder(self, gui, p)
        controls.files_folder(self, gui)
        self._bind()

    def _bind(self) -> None:
        """Callbacks: read the control, ask the engine. The handles follow in :meth:`show`.

        Every callback is guarded: an exception becomes a notification to whoever clicked.
        """
        e, g, r = self.engine, self._guard, self._in_range
        self.setting.on_update(g(r(self.setting, self._on_setting)))
        self.picture.on_update(g(lambda _: self._show_picture()))
        self.sweep.on_update(
            g(
                lambda _: e.set(
                    sweep_lo=float(self.sweep.value[0]), sweep_hi=float(self.sweep.value[1])
                )
            )
        )
        self.planes.on_update(g(r(self.planes, lambda _: e.set(planes=int(self.planes.value)))))
        self.capture.on_click(g(lambda _: e.capture()))
        self.method.on_update(g(self._on_method))
        self.measure.on_update(g(self._on_measure))
        self.sigma.on_update(g(r(self.sigma, lambda _: e.set(sigma_px=float(self.sigma.value)))))
        self.peak.on_update(g(lambda _: e.set(peak=self.peak.value)))
        self.threshold.on_update(
            g(r(self.threshold, lambda _: e.set(threshold=float(self.threshold.value))))
        )
        self.fill.on_update(g(lambda _: e.set(fill=self.fill.value)))
        self.surface.on_update(g(lambda _: e.set(surface_px=SURFACE_CHOICES[self.surface.value])))
        self.output.on_update(g(lambda _: e.set(output=self.output.value)))
        self.mark_rejected.on_update(
            g(lambda _: e.set(mark_rejected=bool(self.mark_rejected.value)))
        )
        self.compare.on_update(g(self._on_compare))
        self.show_compare_cloud.on_update(
            g(lambda _: self._set_visible(self._compare_cloud, self.show_compare_cloud.value))
        )
        self.colormap.on_update(g(lambda _: e.set(colormap=self.colormap.value)))
        self.depth_auto.on_update(g(self._on_depth_auto))
        self.depth_range.on_update(
            g(lambda _: e.set(depth_range_mm=tuple(float(v) for v in self.depth_range.value)))
        )
        self.point_size.on_update(
            g(r(self.point_size, lambda _: e.set(point_size_mm=float(self.point_size.value))))
        )
        self.max_points.on_update(
            g(r(self.max_points, lambda _: e.set(max_points=int(self.max_points.value))))
        )
        self.color_by.on_update(g(lambda _: e.set(color_by=self.color_by.value)))
        self.pixel.on_update(
            g(
                r(
                    self.pixel,
                    lambda _: e.set(pick_px=(int(self.pixel.value[0]), int(self.pixel.value[1]))),
                )
            )
        )
        self.show_cloud.on_update(
            g(lambda _: self._set_visible(self._cloud, self.show_cloud.value))
        )
        self.show_frustum.on_update(
            g(lambda _: self._set_visible(self.frustum, self.show_frustum.value))
        )
        self.reset_view.on_click(g(lambda event: self._reset_cameras(event.client)))
        self.open_button.on_click(g(self._on_open))
        self.save_button.on_click(g(self._on_save))
        self.export.on_click(g(self._on_export))
        self.server.scene.on_click()(g(self._on_scene_click))

    def _build_scene(self) -> None:
        scene = self.server.scene
        self.rig = scene.add_frame("/rig", show_axes=True, axes_length=0.025, axes_radius=0.001)
        self.frustum = scene.add_camera_frustum(
            "/rig/camera",
            fov=math.radians(40),
            aspect=4 / 3,
            scale=0.03,
            color=_FRUSTUM_RGB,
            thickness=0.0015,
        )

    # ------------------------------------------------------------------ callbacks with more than three lines
    def _guard(self, fn: Callable[[Any], None]) -> Callable[[Any], None]:
        """Wrap a callback: an exception becomes a notification, never a dead control."""

        def wrapped(event: Any) -> None:
            try:
                fn(event)
            except Exception as exc:  # report to the one who clicked; the server carries on
                self._tell(getattr(event, "client", None))(exc)
                if not isinstance(exc, (ValueError, OSError)):
                    traceback.print_exc()

        return wrapped

    def _tell(self, client: viser.ClientHandle | None) -> Callable[[Exception], None]:
        """Report an error to ``client`` only (never to every visitor), without server paths."""

        def tell(exc: Exception) -> None:
            text = self.files.public_text(str(exc).strip() or type(exc).__name__) or ""
            self._notify(client, "Error", text, error=True, everyone=False)

        return tell

    def _on_open(self, event: Any) -> None:
        """Open a stack of the data folder; a failure goes to this visitor alone."""
        path = self.files.for_open(self.open_path.value)
        self.engine.open_stack(
            str(path), name=self.files.public(path), on_error=self._tell(event.client)
        )

    def _on_save(self, event: Any) -> None:
        """Save into the data folder (checked now: the visitor hears at once what is refused)."""
        path = self.files.for_save(self.save_path.value, overwrite=bool(self.overwrite.value))
        self.engine.save_stack(
            str(path),
            overwrite=bool(self.overwrite.value),
            name=self.files.public(path),
            on_error=self._tell(event.client),
        )

    def _in_range(self, handle: Any, fn: Callable[[Any], None]) -> Callable[[Any], None]:
        """Wrap the callback of a control with a number box: a typed value outside the control's
        range is not applied, and the visitor who typed it is told (one notification per control
        on screen: each refused keystroke replaces the last one's).

        viser's number boxes (Mantine's NumberInput) send every keystroke and drop what is not a
        digit, a sign or a decimal point — ``1e9`` arrives as 1, then 19 — and clamp into the range
        only when the box loses focus. Values the server assigns itself pass unchecked.
        """

        def checked(event: Any) -> None:
            client = getattr(event, "client", None)
            refusal = out_of_range(handle.label, handle.value, handle.min, handle.max)
            if client is None or refusal is None:
                self._refused.pop(id(handle), None)  # the last notice closes by itself
                fn(event)
                return
            last = self._refused.pop(id(handle), None)
            if last is not None:
                try:
                    last.remove()
                except Exception:  # the tab went away meanwhile
                    pass
            self._refused[id(handle)] = self._notify(
                client, "Not applied", refusal, error=True, everyone=False
            )

        return checked

    def _on_compare(self, _: Any) -> None:
        self.show_compare_cloud.visible = bool(self.compare.value)
        self.engine.set(compare=bool(self.compare.value))

    def _on_setting(self, event: Any) -> None:
        """The lens slider: the engine frames the setting; a visitor's move shows that frame."""
        self.engine.set(setting=float(self.setting.value))
        if getattr(event, "client", None) is not None and self.picture.value != PICTURES[1]:
            self.picture.value = PICTURES[1]  # its callback shows the frame

    def _show_picture(self) -> None:
        """The Result tab's first picture: the composite, or the frame at the lens setting."""
        frame = self.picture.value == PICTURES[1]
        view = self.engine.view
        with self._show_lock, self.server.atomic():
            if frame and view.live_image is not None:
                self.frame.image = view.live_image
            for handle, visible in (
                (self.composite_text, not frame),
                (self.composite, not frame),
                (self.frame_text, frame),
                (self.frame, frame),
            ):
                handle.visible = visible

    def _on_method(self, event: Any) -> None:
        """A preset: every method control takes its value (their callbacks then change nothing),
        but a tuned sigma / threshold of its measure; the one who switched hears what changed."""
        note = self.engine.select_method(self.method.value)
        self._sync_method_controls()
        if note:
            self._notify(getattr(event, "client", None), "Method", note, everyone=False)

    def _on_measure(self, event: Any) -> None:
        """Another measure brings its own sigma and threshold (their meaning and units change),
        or the ones set under it before."""
        if self.measure.value != self.engine.params.measure:
            note = self.engine.select_measure(self.measure.value)
            self._sync_method_controls()
            if note:
                self._notify(getattr(event, "client", None), "Focus measure", note, everyone=False)

    def _sync_method_controls(self) -> None:
        """The method controls show the engine's values; sigma and threshold are labelled and
        ranged for the measure (ranges first, so a value is never clamped to the old range)."""
        p = self.engine.params
        ctl = measure_controls(p.measure)
        for handle, label, (lo, hi, step) in (
            (self.sigma, ctl.sigma_label, ctl.sigma_range),
            (self.threshold, ctl.threshold_label, ctl.threshold_range),
        ):
            handle.label, handle.min, handle.max, handle.step = label, lo, hi, step
            handle.precision = len(f"{step:g}".partition(".")[2])
        self.method_line.content = method_caption(p.measure)
        for handle, key in (
            (self.measure, "measure"),
            (self.sigma, "sigma_px"),
            (self.peak, "peak"),
            (self.threshold, "threshold"),
            (self.fill, "fill"),
        ):
            if handle.value != getattr(p, key):
                handle.value = getattr(p, key)
        if self.surface.value != surface_label(p.surface_px):
            self.surface.value = surface_label(p.surface_px)

    def _on_depth_auto(self, _: Any) -> None:
        self.depth_range.disabled = self.depth_auto.value
        self.engine.set(depth_auto=bool(self.depth_auto.value))

    def _on_export(self, event: Any) -> None:
        name, data = self.engine.export(event.target.value)
        target = event.client if event.client is not None else self.server
        target.send_file_download(name, data, save_immediately=True)
        self.downloads.append((name, len(data)))

    def _on_scene_click(self, event: viser.SceneClickEvent) -> None:
        if not self.engine.pick_ray(event.ray_origin, event.ray_direction):
            self._notify(
                event.client, "No point there", "Click on a point of the cloud.", auto_close_s=2.0
            )

    def _notify(
        self,
        client: viser.ClientHandle | None,
        title: str,
        body: str,
        *,
        error: bool = False,
        auto_close_s: float | None = 6.0,
        everyone: bool = True,
    ) -> Any:
        """A notification to ``client``, or (``client`` None and ``everyone``) to every visitor;
        returns the last one's handle (None if none was sent)."""
        self.notices.append((client, title, body))
        clients = (
            [client]
            if client is not None
            else (list(self.server.get_clients().values()) if everyone else [])
        )
        sent = None
        for c in clients:
            try:
                sent = c.add_notification(
                    title, body, auto_close_seconds=auto_close_s, color="red" if error else None
                )
            except Exception:  # a tab closing under us is not an error
                pass
        return sent

    @staticmethod
    def _set_visible(handle: Any, visible: bool) -> None:
        if handle is not None:
            handle.visible = bool(visible)

    def _reset_cameras(self, client: viser.ClientHandle | None) -> None:
        """Move one client's (or every client's) camera back to the initial view."""
        pose = self.engine.view.camera_pose
        if pose is None:
            return
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            try:
                with c.atomic():
                    c.camera.up_direction = (0.0, -1.0, 0.0)
                    c.camera.position = tuple(pose[0])
                    c.camera.look_at = tuple(pose[1])
            except Exception:  # disconnected meanwhile
                pass

    # ------------------------------------------------------------------ engine → handles
    def show(self, view: View, changed: frozenset[str]) -> None:
        """Apply a new view: every changed handle in one atomic batch (runs on the worker)."""
        with self._show_lock, self.server.atomic():
            if "source" in changed and view.source is not None:
                self._show_source(view)
            if "live_image" in changed:
                self.live.image = view.live_image
                if self.frame.visible:  # sent when it is shown (see _show_picture)
                    self.frame.image = view.live_image
                self.live_text.content = f"**Live frame** · {live_caption(view)}"
                self.frame_text.content = f"**Frame** · {live_caption(view)}"
                self.live_line.content = live_caption(view)
                self.frustum.image = compute.to_display_rgb(view.live_frame.image, width=200)
            if "live_response_image" in changed:
                self.response.image = view.live_response_image
                label = view.params.measure if view.params is not None else "focus"
                unit = MEASURE_CONTROLS[label].response_unit if label in MEASURE_CONTROLS else ""
                self.response_text.content = (
                    f"**{label} response of this frame** "
                    f"(inferno, 0 … {view.live_response_top:.3g} {unit})"
                )
            if "composite_image" in changed:
                self.composite.image = view.composite_image
            if "depth_image" in changed:
                self.depth.image = view.depth_image
            if "overhead_image" in changed:
                self.overhead.image = view.overhead_image
            if "cloud_points_m" in changed:
                self._show_cloud(view)
            elif "point_size_m" in changed and self._cloud is not None:
                self._cloud.point_size = view.point_size_m
            if "compare_image" in changed:
                on = view.compare_image is not None
                if on:
                    self.compare_depth.image = view.compare_image
                self.compare_text.visible = self.compare_depth.visible = on
            if "compare_points_m" in changed:
                self._show_compare_cloud(view)
            elif "point_size_m" in changed and self._compare_cloud is not None:
                self._compare_cloud.point_size = view.point_size_m
            if "curve" in changed:
                self._show_curve(view)
            if "camera_pose" in changed and view.camera_pose is not None:
                self._show_pose(view)
            caption = sweep_caption(view)
            if caption != self.sweep_line.content:
                self.sweep_line.content = caption
            if ("params" in changed or "source" in changed) and view.params is not None:
                p = view.params
                self.about.content = about_markdown(
                    view.source, (p.sweep_lo, p.sweep_hi), view.status.sweep_mm, view.status.n_used
                )
            # What every visitor sees names files relative to the data folder at most.
            shown = dataclasses.replace(
                view.status,
                error=self.files.public_text(view.status.error),
                message=self.files.public_text(view.status.message),
            )
            self.status.content = status_markdown(shown, view.source)
            if view.status.method:  # the legend says what the status says
                for handle, text in (
                    (self.depth_legend, depth_legend(view.status)),
                    (self.compare_text, compare_caption(view.status)),
                ):
                    if handle.content != text:  # one message only when it changes
                        handle.content = text
        error = shown.error
        if (
            "status" in changed and error and error != self._last_error
        ):  # once per new error, not per pass
            self._notify(None, "MODAR viewer", error, error=True)
        self._last_error = error

    def _show_source(self, view: View) -> None:
        """A new source or stack: slider ranges, labels, About, frustum shape."""
        src, p = view.source, self.engine.params
        step, digits = (0.01, 2) if src.setting_unit in ("V", "dpt") else (1.0, 0)
        if src.can_capture:
            # A lens: limits rounded inward, so the slider never asks beyond the driver's limits.
            lo = math.ceil(src.setting_limits[0] / step - 1e-6) * step
            hi = math.floor(src.setting_limits[1] / step + 1e-6) * step
        else:
            # Recorded frames: rounded outward, so the end frames stay inside; the labels stay short.
            lo = math.floor(src.setting_limits[0] / step + 1e-9) * step
            hi = math.ceil(src.setting_limits[1] / step - 1e-9) * step
        for handle, label in ((self.setting, src.setting_label), (self.sweep, "Sweep")):
            handle.min, handle.max, handle.step, handle.precision = (
                round(lo, digits),
                round(hi, digits),
                step,
                digits,
            )
            handle.label = f"{label} ({src.setting_unit})"
        self.setting.value = p.setting
        self.sweep.value = (min(p.sweep_lo, p.sweep_hi), max(p.sweep_lo, p.sweep_hi))
        self.planes.max = src.max_planes
        self.planes.value = int(min(p.planes, src.max_planes))
        self.capture.visible = src.can_capture
        d0, d1 = src.distance_range_mm
        self.depth_range.min, self.depth_range.max = (
            float(math.floor(d0 * 0.8)),
            float(math.ceil(d1 * 1.2)),
        )
        self.depth_range.value = tuple(float(v) for v in p.depth_range_mm)
        self.frustum.fov = src.fov_y_rad
        self.frustum.aspect = src.width / src.height
        # Overlays in proportion to the scene: a 30 mm frustum would fill a view of a PCB 100 mm away.
        scale = compute.scene_scale_m(src.distance_range_mm)
        self.frustum.scale = scale
        self.rig.axes_length, self.rig.axes_radius = 0.8 * scale, 0.03 * scale
        # The new stack's pixel footprint, on a slider that spans what is useful around it (up to
        # ten footprints: bigger points only blur, and cost a software renderer dearly).
        self.point_size.max = max(2.0, math.ceil(10.0 * float(p.point_size_mm)))
        self.point_size.value = float(p.point_size_mm)
        self.pixel.max = (float(src.width - 1), float(src.height - 1))
        self.pixel.min = (0.0, 0.0)

    def _add_cloud(self, name: str, points: Any, colors: Any, size_m: float, visible: bool) -> Any:
        # One add_point_cloud message carries points and colours together: a client can never
        # draw new points with old colours. Re-adding under the same name replaces the node.
        return self.server.scene.add_point_cloud(
            name,
            points,
            colors,
            point_size=size_m,
            point_shape="rounded",
            point_shading="flat",
            precision="float16",
            visible=visible,
        )

    def _show_cloud(self, view: View) -> None:
        self._cloud = self._add_cloud(
            "/rig/cloud",
            view.cloud_points_m,
            view.cloud_colors,
            view.point_size_m,
            bool(self.show_cloud.value),
        )

    def _show_compare_cloud(self, view: View) -> None:
        """The compared method's cloud (one colour), or none (the compare toggle off)."""
        if self._compare_cloud is not None:
            self._compare_cloud.remove()
            self._compare_cloud = None
        if view.compare_points_m is not None:
            self._compare_cloud = self._add_cloud(
                "/rig/compare_cloud",
                view.compare_points_m,
                compute.COMPARE_RGB,
                view.point_size_m,
                bool(self.show_compare_cloud.value),
            )

    def _show_curve(self, view: View) -> None:
        c = view.curve
        for node in self._pick_nodes:
            node.remove()
        self._pick_nodes = []
        if c is None:
            self.curve.visible = False
            self.pixel_folder.visible = False
            return
        winner = np.full(c.response.shape, np.nan)
        winner[c.winner] = c.response[c.winner]
        self.curve.data = (
            c.distances_mm,
            c.response,
            winner,
            np.full(c.response.shape, c.threshold),
        )
        # A fixed y range: uPlot's auto range would trip over the NaN gaps of the winner series.
        top = 1.15 * max(float(np.nanmax(c.response)), c.threshold, 1e-3)
        self.curve.scales = {
            "x": viser.uplot.Scale(time=False, auto=True),
            "y": viser.uplot.Scale(auto=False, range=(0.0, top)),
        }
        self.curve.title = _curve_title(view)
        self.curve.visible = True
        self.pixel_folder.visible = True
        self.pixel.value = (float(c.u), float(c.v))
        if math.isfinite(c.depth_mm) and view.K is not None:
            K = view.K
            z = c.depth_mm * 1e-3
            xyz = ((c.u - K[0, 2]) * z / K[0, 0], (c.v - K[1, 2]) * z / K[1, 1], z)
            scene = self.server.scene
            self._pick_nodes = [
                scene.add_icosphere(
                    "/pick/marker",
                    radius=max(0.004, 2 * view.point_size_m),
                    color=_PICK_RGB,
                    position=xyz,
                ),
                scene.add_label(
                    "/pick/label", f"{c.depth_mm:.0f} mm", position=xyz, anchor="bottom-center"
                ),
            ]

    def _show_pose(self, view: View) -> None:
        position, look_at = view.camera_pose
        cam = self.server.initial_camera
        cam.position = tuple(float(v) for v in position)
        cam.look_at = tuple(float(v) for v in look_at)
        if self.server.get_clients():  # a new stack opened while people are watching
            self._reset_cameras(None)


def serve(
    engine: Engine,
    *,
    host: str = "127.0.0.1",
    port: int = 8080,
    verbose: bool = False,
    files: DataDir | None = None,
) -> tuple[viser.ViserServer, ViewerGui]:
    """Start a viser server showing ``engine`` (started here if needed); returns server and GUI.

    ``files`` is the data folder of Open / Save (default: the working folder, with file
    operations off when ``host`` reaches beyond this machine).
    """
    if files is None:
        on, why = files_allowed(host)
        files = DataDir(enabled=on, reason=why)
    server = viser.ViserServer(host=host, port=port, label="MODAR viewer", verbose=verbose)
    gui = ViewerGui(server, engine, files=files)
    engine.start()
    return server, gui


def wait_for(predicate: Callable[[], bool], timeout: float = 10.0, interval: float = 0.02) -> bool:
    """Poll ``predicate`` until true or ``timeout`` (tests and the benchmark use this)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()
