"""The ``modar-viewer`` command: open a stack, the live rig or a simulated rig, and serve the viewer.

Expected errors (a bad stack, a taken port, a missing I2C bus or camera) print one line
``modar-viewer: error: …`` and exit with status 2, never a traceback. ``--device`` and
``--simulate`` both run a :class:`~modar_viewer.sources.LiveSource` over
:func:`modar.hardware.open_rig`; the lens is in standby once the viewer has stopped (Ctrl-C,
SIGTERM, SIGHUP, SIGQUIT or an error at start-up); if that standby fails the viewer says so
and exits with 3.
"""

from __future__ import annotations

import argparse
import errno
import math
import socket
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from modar.argtypes import image_size as _size

EXIT_USAGE = 2
EXIT_STANDBY_FAILED = 3  # the lens may still be driven
EXIT_INTERRUPTED = 130  # the shell's code for a Ctrl-C
PROG = "modar-viewer"


class ViewerError(ValueError):
    """An expected, user-facing error: one line on stderr, exit code 2."""


#: ``--device`` given without a value: the lens' default device.
_DEFAULT_DEVICE = ""


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"expected a number of seconds ≥ 0, got {text!r}")
    return v


def _demos() -> dict:
    """The bundled demos by ``--demo`` name (package ``modar_assets``; empty when not installed)."""
    try:
        from modar_assets import DEMOS
    except ImportError:  # pragma: no cover - broken install
        return {}
    return DEMOS


def build_parser() -> argparse.ArgumentParser:
    from modar.hardware.rig import CAMERA_KINDS, DEFAULT_DEVICES, LENS_KINDS
    from modar.simulate import scene_names

    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Browser viewer for MODAR depth from focus: the all-in-focus composite, the depth map and the "
        "3D point cloud of a focal stack, with the lens, sweep, LoG and threshold as live controls. "
        "Without arguments it opens the bundled rendered demo stack (--demo pcb: real photos); "
        "--device runs the live rig (the lens slider drives the lens, 'Capture sweep' records a new "
        "stack), --simulate the same with a simulated lens and camera.",
    )
    what = parser.add_mutually_exclusive_group()
    what.add_argument(
        "--stack", metavar="DIR", help="open a recorded stack (a folder with stack.json)"
    )
    what.add_argument(
        "--demo",
        choices=list(_demos()),
        metavar="NAME",
        help=f"open a bundled demo stack: {' or '.join(_demos())} (the default without --stack, "
        "--simulate or --device: render, a simulated scene with ground truth; pcb: real photos of a "
        "circuit board, no ground truth)",
    )
    what.add_argument(
        "--simulate",
        nargs="?",
        const="thesis-scene",
        metavar="SCENE",
        choices=scene_names(),
        help=f"run a simulated rig (liquid lens + camera) in front of a built-in scene: "
        f"{', '.join(scene_names())} (default thesis-scene)",
    )
    what.add_argument(
        "--device",
        nargs="?",
        const=_DEFAULT_DEVICE,
        metavar="DEV",
        help="run the live rig with the lens on DEV (default: "
        + ", ".join(f"{k} {v}" for k, v in DEFAULT_DEVICES.items())
        + "); the thesis rig is "
        "--lens max14574 --camera picamera2 on /dev/i2c-1",
    )
    rig = parser.add_argument_group(
        "rig (with --device or --simulate; --lens or --camera alone imply --device)"
    )
    rig.add_argument(
        "--lens",
        choices=LENS_KINDS,
        default=None,
        help="focus device (default max14574, the thesis rig; simulated with --simulate)",
    )
    rig.add_argument(
        "--camera",
        choices=CAMERA_KINDS,
        default=None,
        help="camera backend (default: picamera2; opencv for --lens webcam; simulated for simulated lenses)",
    )
    rig.add_argument(
        "--camera-device", metavar="N", help="camera number (picamera2) or index/path (opencv)"
    )
    rig.add_argument(
        "--calibration", metavar="FILE", help="calibration file written by `modar calibrate`"
    )
    rig.add_argument(
        "--settle",
        type=_seconds,
        metavar="SECONDS",
        help="wait after each lens change (default per lens)",
    )
    rig.add_argument(
        "--size", type=_size, metavar="WxH", help="image size (simulated: the scene's default)"
    )
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on (default 127.0.0.1, this machine only; use 0.0.0.0 to show it on your LAN)",
    )
    parser.add_argument("--port", type=int, default=8080, help="TCP port (default 8080)")
    files = parser.add_argument_group("files (Open stack / Save stack in the browser)")
    files.add_argument(
        "--data-dir",
        metavar="DIR",
        default=".",
        help="the only folder visitors may open stacks from and save them to (default: the current "
        "folder); names are resolved inside it, paths outside are refused",
    )
    files.add_argument(
        "--allow-files",
        action="store_true",
        help="allow Open / Save when --host reaches beyond this machine (off by default: the viewer "
        "has no login)",
    )
    return parser


def check_port_free(host: str, port: int) -> None:
    """Raise :class:`ViewerError` naming the port when it cannot be bound on ``host``.

    viser would silently move to the next free port; a viewer that is not where the user
    typed is worse than a clear error.
    """
    if not 0 <= port <= 65535:
        raise ViewerError(f"--port {port}: a TCP port is 0…65535")
    if port == 0:
        return  # the OS picks a free one
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        # Same option as the server's listener, so a port lingering in TIME_WAIT is not "taken".
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise ViewerError(
                    f"port {port} on {host} is already in use (another viewer?); choose another with --port"
                ) from None
            if exc.errno == errno.EACCES:
                raise ViewerError(
                    f"port {port} on {host}: permission denied (ports below 1024 need root); choose another with --port"
                ) from None
            raise ViewerError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None


def demo_of(args: argparse.Namespace):
    """The bundled demo (:class:`modar_assets.Demo`) the arguments open: ``--demo`` or the default."""
    try:
        import modar_assets
    except ImportError:  # pragma: no cover - broken install
        raise ViewerError(
            "the bundled demo stacks (package modar_assets) are not installed; use --stack DIR or --simulate"
        ) from None
    try:
        return modar_assets.demo(getattr(args, "demo", None) or modar_assets.DEFAULT_DEMO)
    except ValueError as exc:
        raise ViewerError(str(exc)) from None


def demo_stack_path(args: argparse.Namespace) -> Path:
    """The folder of the bundled demo the arguments open (default: the rendered one)."""
    demo = demo_of(args)
    if not (Path(demo.path) / "stack.json").is_file():
        raise ViewerError(f"{demo.path}: {demo.title} is missing; use --stack DIR or --simulate")
    return Path(demo.path)


_RIG_OPTIONS = ("lens", "camera", "camera_device", "calibration", "settle", "size")


def source_mode(args: argparse.Namespace) -> str:
    """``"recorded"``, ``"simulated"`` or ``"live"``: what the arguments ask to open."""
    given = [
        f"--{name.replace('_', '-')}"
        for name in _RIG_OPTIONS
        if getattr(args, name, None) is not None
    ]
    opened = (
        "--stack" if args.stack is not None else "--demo" if getattr(args, "demo", None) else None
    )
    if opened:
        if given:
            raise ViewerError(
                f"{' '.join(given)}: rig options need --device or --simulate, not {opened}"
            )
        return "recorded"
    if args.simulate:
        if args.lens is not None and not args.lens.startswith("simulated"):
            raise ViewerError(
                f"--simulate runs a simulated lens, not --lens {args.lens}; for real hardware use --device"
            )
        if args.camera not in (None, "simulated"):
            raise ViewerError(
                f"--simulate runs the simulated camera, not --camera {args.camera}; for real hardware use --device"
            )
        return "simulated"
    return (
        "live"
        if args.device is not None or args.lens is not None or args.camera is not None
        else "recorded"
    )


def _describe(args: argparse.Namespace) -> str:
    mode = source_mode(args)
    if mode == "simulated":
        return f"the simulated rig ({args.simulate})"
    if mode == "live":
        from modar.hardware.rig import DEFAULT_DEVICES, default_camera_kind

        lens = args.lens or "max14574"
        device = args.device or DEFAULT_DEVICES.get(lens)
        return (
            f"the {lens} lens"
            + (f" on {device}" if device else "")
            + f" and the {args.camera or default_camera_kind(lens)} camera"
        )
    return str(args.stack) if args.stack is not None else demo_of(args).title


def open_source(args: argparse.Namespace):
    """The source the arguments ask for; expected problems raise :class:`ViewerError`.

    A missing bus, camera or driver library is a :class:`~modar.hardware.HardwareError` whose
    message says what to do (enable I2C with raspi-config, join the i2c group, install
    picamera2 …); it becomes one line and exit code 2.
    """
    from .sources import SimulatedSource, open_live, open_recorded

    mode = source_mode(args)
    try:
        if mode == "simulated":
            w, h = args.size if args.size is not None else (None, None)
            return SimulatedSource(
                args.simulate,
                width=w,
                height=h,
                lens_kind=args.lens or "simulated",
                calibration=args.calibration,
                settle_s=args.settle,
            )
        if mode == "live":
            return open_live(
                args.lens or "max14574",
                args.camera,
                device=args.device or None,
                camera_device=args.camera_device,
                calibration=args.calibration,
                settle_s=args.settle,
                size=args.size,
            )
        if args.stack is not None:
            return open_recorded(args.stack, name=_public_name(args, args.stack))
        demo = demo_of(args)  # shown by its title, not its install path
        return open_recorded(demo_stack_path(args), name=demo.title, about=demo.about)
    except ViewerError:
        raise
    except (ValueError, OSError) as exc:  # StackError and HardwareError are ValueErrors
        text = str(exc).strip() or type(exc).__name__
        raise ViewerError(text.splitlines()[0]) from None
    except ImportError as exc:  # a driver library the hardware layer imports directly (gpiozero)
        raise ViewerError(f"{exc}; install the hardware extras: pip install '.[pi]'") from None


def data_dir(args: argparse.Namespace):
    """The data folder of the browser's Open / Save (:class:`~modar_viewer.files.DataDir`)."""
    from .files import DataDir, FileAccessError, files_allowed

    on, why = files_allowed(args.host, getattr(args, "allow_files", False))
    try:
        return DataDir(getattr(args, "data_dir", None) or ".", enabled=on, reason=why)
    except FileAccessError as exc:
        raise ViewerError(str(exc)) from None


def _public_name(args: argparse.Namespace, path: str | Path) -> str:
    """How visitors see a stack the operator named: relative to the data folder, else its folder name."""
    from .files import DataDir, FileAccessError

    try:
        d = DataDir(getattr(args, "data_dir", None) or ".")
    except FileAccessError:
        return Path(path).name
    return d.public(path)


def start(args: argparse.Namespace, *, out: TextIO | None = None, announce: bool = True):
    """Open the source, compute the first view, serve it; returns (server, gui, engine, url).

    ``announce`` prints the URL line; :func:`main` prints it itself once Ctrl-C / SIGTERM
    count as a normal stop, so a signal right after the line can't look like an aborted start.
    """
    out = out if out is not None else sys.stdout
    source_mode(args)  # contradictory options first: no port or device is touched for them
    files = data_dir(args)
    check_port_free(args.host, args.port)
    from .engine import Engine

    print(f"{PROG}: opening {_describe(args)} …", file=out, flush=True)
    source = open_source(args)
    engine = Engine(source)
    try:
        engine.start()
        # The first result before the first visitor: they see the cloud from a good viewpoint at once.
        engine.wait_idle(timeout=120)
        status = engine.view.status
        if engine.view.result is None:
            raise ViewerError(f"{source.name}: {status.error or 'no depth result'}")
        check_port_free(args.host, args.port)  # it may have been taken while we computed
        from .gui import serve

        server, gui = serve(engine, host=args.host, port=args.port, files=files)
    except BaseException:
        engine.stop()  # closes the source: a live lens goes to standby
        failed = getattr(engine.source, "close_error", None)
        if failed is not None:
            raise failed from None  # the lens may still be driven: that, not why we stopped
        raise
    host = "localhost" if args.host in ("0.0.0.0", "::") else args.host
    url = f"http://{host}:{server.get_port()}"
    if announce:
        _announce(args, engine.source, server, url, out)
    return server, gui, engine, url


def _announce(args: argparse.Namespace, source, server, url: str, out: TextIO | None) -> None:
    """Print the URL the server really listens on (viser moves to the next port silently)."""
    out = out if out is not None else sys.stdout
    if args.port and server.get_port() != args.port:
        print(
            f"{PROG}: warning: port {args.port} was taken meanwhile; serving on {server.get_port()}",
            file=out,
        )
    print(
        f"{PROG}: {source.kind} {source.name} — open {url}"
        + (" (listening on all interfaces)" if args.host in ("0.0.0.0", "::") else ""),
        file=out,
        flush=True,
    )
    if source.kind == "live":
        print(
            f"{PROG}: the lens goes to standby when the viewer stops (Ctrl-C)", file=out, flush=True
        )


def _wait_forever() -> None:
    """Serve until Ctrl-C (or SIGTERM / SIGHUP / SIGQUIT, turned into one)."""
    while True:
        time.sleep(3600)


class _LensOf:
    """What the exit hook stands by: the live rig the engine shows at that moment (if any)."""

    def __init__(self, engine: object) -> None:
        self.engine = engine

    def standby(self) -> None:
        rig = getattr(getattr(self.engine, "source", None), "rig", None)
        if rig is not None:
            rig.standby()


def _standby_failed(source: object) -> int | None:
    """Exit status 3 and one line when closing the live source could not stand the lens by."""
    error = getattr(source, "close_error", None)
    if error is None:
        return None
    print(f"{PROG}: error: {error}", file=sys.stderr)
    return int(getattr(error, "exit_code", EXIT_STANDBY_FAILED))


def main(argv: Sequence[str] | None = None) -> int:
    from modar.hardware.errors import StandbyError
    from modar.hardware.shutdown import StandbyGuard

    args = build_parser().parse_args(argv)
    # From here on SIGTERM (kill, systemd), SIGHUP (the SSH session closed) and SIGQUIT stop the
    # viewer like Ctrl-C, and the lens goes to standby; at interpreter exit too (atexit).
    with StandbyGuard() as guard:
        try:
            server, _gui, engine, url = start(args, announce=False)
        except ViewerError as exc:
            print(f"{PROG}: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        except StandbyError as exc:
            print(f"{PROG}: error: {exc}", file=sys.stderr)
            return EXIT_STANDBY_FAILED
        except KeyboardInterrupt:  # during the first sweep: start() has stopped the rig already
            print(f"\n{PROG}: stopped", file=sys.stderr)
            return EXIT_INTERRUPTED
        guard.attach(_LensOf(engine))
        try:
            _announce(args, engine.source, server, url, None)
            _wait_forever()
        except KeyboardInterrupt:
            print(f"\n{PROG}: stopping", file=sys.stderr)
        finally:
            engine.stop()  # first: the worker stops, then the lens goes to standby
            server.stop()
        failed = _standby_failed(engine.source)
        return 0 if failed is None else failed


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
