"""The ``modar`` command line: thin wrappers that parse, call the library and print.

Expected errors (bad input, bad stack) print one line ``modar: error: …`` and exit with 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from . import __version__
from .argtypes import fraction as _fraction
from .argtypes import nonneg_float as _nonneg_float
from .argtypes import nonneg_int as _nonneg_int
from .argtypes import planes as _planes
from .argtypes import positive_float as _positive_float
from .argtypes import positive_int as _positive_int
from .cli_common import (  # noqa: F401  (re-exported: the CLI's helpers keep their old home)
    DEFAULT_CLOUD_POINTS,
    DEPTH_OUTPUTS,
    EXIT_USAGE,
    CliError,
    Progress,
    _dumps,
    _fmt_mm,
    _inputs_parent,
    _load_stack_args,
    _max_pixels,
    _stack_inputs,
    _write_json,
    add_demo_argument,
    stack_or_demo,
)
from .cli_depth import add_method_arguments, cmd_depth, cmd_mesh, method_from_args  # noqa: F401
from .stackmeta import ASSUMED_HFOV_DEG

# --------------------------------------------------------------------------- simulate


def cmd_simulate(args: argparse.Namespace) -> int:
    from . import simulate
    from .stack import StackError, check_stack_target

    check_stack_target(
        args.output, overwrite=args.force
    )  # before the render: --force's rule, -o ""
    kw: dict[str, Any] = {"seed": args.seed}
    if args.width:
        kw["width"] = args.width
    if args.height:
        kw["height"] = args.height
    scene = simulate.render_scene(args.scene, **kw)
    if args.volts_from is not None or args.volts_to is not None:
        if args.volts_from is None or args.volts_to is None:
            raise CliError("--from and --to go together")
        lo, hi = scene.lens.min_volts, scene.lens.max_volts
        for name, v in (("--from", args.volts_from), ("--to", args.volts_to)):
            if not lo <= v <= hi:
                raise CliError(f"{name} {v} V is outside the lens' drive range {lo} … {hi} V")
        volts = np.linspace(args.volts_from, args.volts_to, args.planes)
    else:
        volts = simulate.default_sweep_volts(scene, n_planes=args.planes)
    progress = Progress(f"simulate {args.scene}", enabled=None if not args.quiet else False)
    stack = simulate.simulate_stack(
        scene,
        volts=volts,
        noise=not args.no_noise,
        bits=args.bits,
        seed=args.seed,
        progress=progress,
    )
    progress.close()
    command = "modar simulate " + " ".join(args.argv_for_meta)
    stack.meta["command"] = command
    try:
        path = stack.save(args.output, image_format=args.format, overwrite=args.force)
    except StackError as exc:
        raise CliError(str(exc)) from None
    d = stack.distances_mm
    print(
        f"wrote {path}/: {len(stack)} frames {stack.shape[1]}×{stack.shape[0]}, "
        f"{volts.min():.2f} … {volts.max():.2f} V, "
        f"focus {d[0]:.0f} … {d[-1]:.0f} mm, ground truth gt_depth.npy"
    )
    return 0


# --------------------------------------------------------------------------- dof


def _broadcast(name_values: dict[str, list[float]]) -> int:
    n = max(len(v) for v in name_values.values())
    for name, v in name_values.items():
        if len(v) not in (1, n):
            raise CliError(f"{name}: give 1 or {n} values, got {len(v)}")
    return n


def cmd_dof(args: argparse.Namespace) -> int:
    from .optics import depth_of_field_limits_mm, image_distance_mm, magnification

    if args.aperture is None and args.f_number is None:
        raise CliError("give --aperture (diameter, mm) or --f-number")
    if args.aperture is not None and args.f_number is not None:
        raise CliError("give --aperture or --f-number, not both")
    values = {"--focal-length": args.focal_length, "--distance": args.distance, "--coc": args.coc}
    values["--aperture" if args.aperture is not None else "--f-number"] = (
        args.aperture or args.f_number
    )
    n = _broadcast(values)
    pick = lambda v, i: v[0] if len(v) == 1 else v[i]  # noqa: E731
    rows = []
    for i in range(n):
        f, d_o, c = pick(args.focal_length, i), pick(args.distance, i), pick(args.coc, i)
        a = pick(args.aperture, i) if args.aperture is not None else f / pick(args.f_number, i)
        d_i = image_distance_mm(f, d_o)
        near, far = depth_of_field_limits_mm(f, d_i, aperture_mm=a, coc_mm=c)
        rows.append(
            {
                "focal_length_mm": f,
                "aperture_mm": a,
                "f_number": f / a,
                "distance_mm": d_o,
                "coc_mm": c,
                "image_distance_mm": d_i,
                "near_mm": near,
                "far_mm": far,
                "dof_mm": far - near,
                "magnification": magnification(d_o, d_i),
            }
        )
    if args.json:
        print(_dumps(rows), end="")  # an infinite far limit is null: standard JSON has no Infinity
        return 0
    head = (
        f"{'f mm':>7} {'A mm':>8} {'N':>6} {'d_o mm':>8} {'C mm':>7} {'d_i mm':>9} {'near mm':>10} {'far mm':>10} "
        f"{'DoF mm':>10} {'m':>8}"
    )
    print(head)
    for r in rows:
        print(
            f"{r['focal_length_mm']:7g} {r['aperture_mm']:8.4g} {r['f_number']:6.3g} {r['distance_mm']:8g} "
            f"{r['coc_mm']:7g} {r['image_distance_mm']:9.5f} {_fmt_mm(r['near_mm']):>10} {_fmt_mm(r['far_mm']):>10} "
            f"{_fmt_mm(r['dof_mm']):>10} {r['magnification']:8.5f}"
        )
    return 0


# --------------------------------------------------------------------------- info


def cmd_info(args: argparse.Namespace) -> int:
    stack_path = stack_or_demo(args.stack, args.demo)
    stack = _load_stack_args(args, stack_path)
    stack.validate_images()
    shape = stack.shape
    img = stack.image(0)
    channels = 1 if len(shape) == 2 else shape[2]
    info: dict[str, Any] = {
        "stack": str(stack_path),
        "frames": len(stack),
        "size": [shape[1], shape[0]],
        "channels": channels,
        "dtype": str(img.dtype),
        "setting": stack.setting_kind,
        "focus_range_mm": [float(stack.distances_mm[0]), float(stack.distances_mm[-1])],
        "camera": stack.camera.to_json() if stack.camera else None,
        "calibration": stack.calibration.to_json() if stack.calibration else None,
        "ground_truth": stack.ground_truth_file,
        "frames_list": [
            {"file": f.file, f.setting: f.value, "distance_mm": round(f.distance_mm, 3)}
            for f in stack.frames
        ],
    }
    if args.json:
        print(_dumps(info), end="")
        return 0
    print(
        f"{stack_path}: {len(stack)} frames, {shape[1]}×{shape[0]}, {channels} channel(s), {img.dtype}"
    )
    print(
        f"focus setting: {stack.setting_kind}; focus {stack.distances_mm[0]:.1f} … {stack.distances_mm[-1]:.1f} mm"
    )
    if stack.camera:
        print("camera: " + ", ".join(f"{k} {v}" for k, v in stack.camera.to_json().items()))
    if stack.calibration:
        print(
            "calibration: " + ", ".join(f"{k} {v}" for k, v in stack.calibration.to_json().items())
        )
    print(f"ground truth: {stack.ground_truth_file or 'none'}")
    units = {
        "distance_mm": "mm",
        "volts": "V",
        "diopters": "dpt",
        "lens_to_sensor_mm": "mm",
        "rail_mm": "mm",
    }
    unit = units[stack.setting_kind]
    for i, f in enumerate(stack.frames):
        setting = "" if f.setting == "distance_mm" else f"  {f.value:10.4f} {unit}"
        print(f"  {i:3d}  {f.file:24s}{setting}  → {f.distance_mm:9.2f} mm")
    return 0


# --------------------------------------------------------------------------- stack init


def cmd_stack_init(args: argparse.Namespace) -> int:
    from .stackinit import init_stack

    calibration = None
    if args.calibration is not None:
        if args.volts is None:
            raise CliError(
                "--calibration goes with --volts A B (it turns the voltages into distances)"
            )
        from .hardware.calibration import (
            load_calibration,  # the calibration file format lives with the rig
        )

        calibration = load_calibration(args.calibration, unit="V")
    if args.volts is not None and calibration is None:
        raise CliError(
            "--volts needs --calibration FILE (the lens model that turns volts into distances)"
        )
    done = init_stack(
        args.folder,
        near_mm=args.near,
        far_mm=args.far,
        distances_mm=args.distances,
        volts=tuple(args.volts) if args.volts else None,
        calibration=calibration,
        reverse=args.reverse,
        pattern=args.glob,
        overwrite=args.force,
    )
    source = {
        "near/far": "evenly in diopters from --near to --far",
        "distances": f"from {args.distances}",
        "volts": f"{done.values[0]:g} … {done.values[-1]:g} V through the calibration",
        "exif": "from the images' EXIF",
    }[done.source]
    d = done.distances_mm
    print(
        f"wrote {done.path}: {len(done.files)} frames {done.size[0]}×{done.size[1]}, "
        f"focus {min(d):.1f} … {max(d):.1f} mm ({source})"
    )
    print(f"next: modar depth {args.folder} -o OUT")
    return 0


# --------------------------------------------------------------------------- parser


def _add_info_parser(sub: Any, name: str, *, alias: bool = False) -> None:
    i = sub.add_parser(
        name,
        parents=[_inputs_parent()],
        help="describe and validate a stack" + (" (same as `modar stack info`)" if alias else ""),
        description="Validate a stack folder and list its frames.",
    )
    i.add_argument("stack", nargs="?", help="stack folder; default: the bundled demo")
    add_demo_argument(i)
    i.add_argument("--json", action="store_true", help="print JSON")
    i.set_defaults(func=cmd_info)


def _add_depth_parser(sub: Any) -> None:
    from .cloud import COLORMAPS

    limits = _inputs_parent()
    d = sub.add_parser(
        "depth",
        parents=[limits],
        help="depth map, composite and point cloud from a focal stack",
        description="Depth from focus on a stack folder: streaming focus measure and running best, "
        "sub-plane peak fit, selection and a colour-weighted median fill (--method thesis is Algorithm 1). "
        "Writes composite.png, depth.png (uint16 mm, 0 = unknown), depth_color.png, "
        "depth.npy (float32 mm, NaN = unknown; the --dense or --sparse map; "
        "--both-maps adds the other), cloud.ply, overhead.png and summary.json.",
    )
    d.add_argument(
        "stack", nargs="?", help="stack folder (with stack.json); default: the bundled demo"
    )
    add_demo_argument(d)
    d.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="DIR",
        help="output folder, written as one set (created, or replaced when it holds only an earlier "
        "run's outputs)",
    )
    d.add_argument(
        "--sigma",
        type=_nonneg_float,
        default=None,
        metavar="PX",
        help="pre-smoothing sigma of the focus measure, pixels (default: the method's; "
        "the thesis' LoG: 1.5)",
    )
    d.add_argument(
        "--min-response",
        type=_nonneg_float,
        default=None,
        metavar="LEVELS",
        help="absolute threshold: minimum best response in 8-bit gray levels (default: the method's; "
        "thesis 1.0)",
    )
    d.add_argument(
        "--min-fraction",
        type=_fraction,
        default=None,
        metavar="F",
        help="relative threshold: fraction of the 99.5th-percentile response (default 0 = off)",
    )
    d.add_argument(
        "--colormap",
        choices=COLORMAPS,
        default="turbo",
        help="colormap of depth_color.png (default turbo)",
    )
    d.add_argument(
        "--vmin",
        type=_positive_float,
        metavar="MM",
        help="depth colour range start, mm (default: the 1st percentile)",
    )
    d.add_argument(
        "--vmax",
        type=_positive_float,
        metavar="MM",
        help="depth colour range end, mm (default: the 99th percentile)",
    )
    d.add_argument(
        "--both-maps",
        action="store_true",
        help="also write the other depth map beside depth.npy (depth_sparse.npy or depth_dense.npy)",
    )
    d.add_argument(
        "--max-points",
        type=_nonneg_int,
        default=DEFAULT_CLOUD_POINTS,
        metavar="N",
        help=f"decimate cloud.ply to at most N points, evenly over the image (default {DEFAULT_CLOUD_POINTS}, "
        "what a viewer or a mesher uses; 0 = every pixel with a depth)",
    )
    d.add_argument(
        "--assume-hfov-deg",
        type=_positive_float,
        default=ASSUMED_HFOV_DEG,
        metavar="DEG",
        help="horizontal field of view assumed for the cloud when the stack has no camera block "
        f"(default {ASSUMED_HFOV_DEG:g})",
    )
    d.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    add_method_arguments(d)
    d.set_defaults(func=cmd_depth, output_kind=None)


def _add_simulate_parser(sub: Any) -> None:
    from .simulate.registry import scene_names

    simulate_scenes = scene_names()
    s = sub.add_parser(
        "simulate",
        help="render a focal stack of a built-in scene (with ground truth)",
        description="Thin-lens defocus simulation of a liquid-lens sweep over a built-in scene.",
    )
    s.add_argument(
        "scene",
        choices=simulate_scenes,
        metavar="SCENE",
        help="built-in scene: " + ", ".join(simulate_scenes),
    )
    s.add_argument(
        "-o", "--output", required=True, metavar="DIR", help="stack folder to write (atomically)"
    )
    s.add_argument(
        "--planes", type=_planes, default=24, metavar="N", help="number of frames (default 24)"
    )
    s.add_argument(
        "--from",
        dest="volts_from",
        type=float,
        metavar="V",
        help="first lens voltage (V RMS; with --to); default: a sweep over the scene's depths",
    )
    s.add_argument(
        "--to", dest="volts_to", type=float, metavar="V", help="last lens voltage (V RMS)"
    )
    s.add_argument("--width", type=int, metavar="PX", help="image width (default per scene)")
    s.add_argument("--height", type=int, metavar="PX", help="image height (default per scene)")
    s.add_argument(
        "--bits",
        type=int,
        choices=(8, 10, 12, 16),
        default=8,
        help="sensor quantisation (default 8)",
    )
    s.add_argument("--no-noise", action="store_true", help="no sensor noise")
    s.add_argument(
        "--seed", type=int, default=0, help="random seed of the textures and the noise (default 0)"
    )
    s.add_argument(
        "--format",
        choices=("png", "tif", "jpg"),
        default="png",
        help="frame image format (default png)",
    )
    s.add_argument("--force", action="store_true", help="replace an existing stack folder")
    s.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_simulate)


def _add_dof_parser(sub: Any) -> None:
    f = sub.add_parser(
        "dof",
        help="depth-of-field table (thesis Eq. 2)",
        description="Near/far limits of acceptable focus and depth of field. Lists are paired "
        "element-wise; a single value applies to every row.",
    )
    f.add_argument(
        "--focal-length",
        type=_positive_float,
        nargs="+",
        required=True,
        metavar="MM",
        help="focal length(s), mm",
    )
    f.add_argument(
        "--aperture", type=_positive_float, nargs="+", metavar="MM", help="aperture diameter(s), mm"
    )
    f.add_argument(
        "--f-number",
        type=_positive_float,
        nargs="+",
        metavar="N",
        help="f-number(s), instead of --aperture",
    )
    f.add_argument(
        "--distance",
        type=_positive_float,
        nargs="+",
        required=True,
        metavar="MM",
        help="focus distance(s), mm",
    )
    f.add_argument(
        "--coc",
        type=_positive_float,
        nargs="+",
        default=[0.007],
        metavar="MM",
        help="circle of confusion, mm (default 0.007)",
    )
    f.add_argument("--json", action="store_true", help="print JSON")
    f.set_defaults(func=cmd_dof)


def _add_stack_parser(sub: Any) -> None:
    st = sub.add_parser(
        "stack",
        help="stack tools: write a stack.json for a folder of images, describe a stack",
        description="Tools for stack folders (frame images + stack.json).",
    )
    st_sub = st.add_subparsers(dest="stack_command", metavar="TOOL")
    st_sub.required = True
    _add_info_parser(st_sub, "info")
    si = st_sub.add_parser(
        "init",
        help="write stack.json for a folder of images",
        description="Write stack.json for a folder of images taken in natural order of their names (img_2 before "
        "img_10). The focus settings come from --near/--far, --distances, --volts with --calibration, "
        "or else from the focus distance the camera wrote into each JPEG's EXIF (SubjectDistance). "
        "All images must have one size, channel count and bit depth.",
    )
    si.add_argument("folder", help="folder of PNG, TIFF or JPEG frames")
    si.add_argument(
        "--near",
        type=_positive_float,
        metavar="MM",
        help="focus distance of the first image, mm (with --far; the others evenly in diopters)",
    )
    si.add_argument(
        "--far", type=_positive_float, metavar="MM", help="focus distance of the last image, mm"
    )
    si.add_argument(
        "--distances",
        metavar="FILE",
        help="focus distances in mm, one per image in order: one per line or a JSON list",
    )
    si.add_argument(
        "--volts",
        type=float,
        nargs=2,
        metavar=("A", "B"),
        help="lens voltage of the first and last image, evenly spaced (needs --calibration)",
    )
    si.add_argument(
        "--calibration",
        metavar="FILE",
        help="calibration file written by `modar calibrate` (volts to distances)",
    )
    si.add_argument("--reverse", action="store_true", help="the images run from far to near")
    si.add_argument(
        "--glob", metavar="PATTERN", help="use only the files matching PATTERN, e.g. '*.jpg'"
    )
    si.add_argument("--force", action="store_true", help="replace an existing stack.json")
    si.set_defaults(func=cmd_stack_init)


def _add_mesh_parser(sub: Any) -> None:
    m = sub.add_parser(
        "mesh",
        help="triangle mesh of a depth map (PLY, OBJ or GLB)",
        description="A mesh of the depth map: the pixel grid triangulated, with the triangles that bridge a depth "
        "step cut, coloured by the composite. With --poisson (needs the open3d extra: "
        "pip install 'modar[open3d]'): statistical outlier removal, normals and a Poisson surface of "
        "the point cloud. The input is a stack folder (depth is estimated first, with the same method "
        "options as `modar depth`), the output folder of `modar depth`, or a depth file.",
    )
    m.add_argument(
        "input",
        nargs="?",
        help="stack folder, `modar depth` output folder, or depth file (.npy mm / 16-bit .png); "
        "default: the bundled demo",
    )
    add_demo_argument(m, what="input")
    m.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="FILE",
        help="mesh file: .ply, .obj or .glb (vertices in mm)",
    )
    m.add_argument(
        "--max-step",
        type=_positive_float,
        default=0.05,
        metavar="FRACTION",
        help="cut triangles whose depth changes along an edge by more than this fraction of the nearer "
        "depth (default 0.05)",
    )
    m.add_argument(
        "--stride",
        type=_positive_int,
        default=1,
        metavar="N",
        help="use every N-th pixel row and column (default 1)",
    )
    m.add_argument(
        "--colors",
        metavar="IMAGE",
        help="vertex colours for a depth file (default: composite.png beside it, when there)",
    )
    m.add_argument(
        "--assume-hfov-deg",
        type=_positive_float,
        default=ASSUMED_HFOV_DEG,
        metavar="DEG",
        help="horizontal field of view assumed when neither a camera block nor summary.json gives one "
        f"(default {ASSUMED_HFOV_DEG:g})",
    )
    m.add_argument(
        "--poisson",
        action="store_true",
        help="Poisson surface of the cloud instead of the grid (needs the open3d extra)",
    )
    m.add_argument(
        "--poisson-depth",
        type=_positive_int,
        default=8,
        metavar="LEVELS",
        help="octree depth of the Poisson surface: more is finer and slower (default 8)",
    )
    m.add_argument(
        "--max-points",
        type=_positive_int,
        default=300_000,
        metavar="N",
        help="decimate the cloud to at most this many points before --poisson (default 300000)",
    )
    m.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    add_method_arguments(m)
    m.set_defaults(func=cmd_mesh, output_kind=None)


def _add_info_alias(sub: Any) -> None:
    # `modar info` predates the stack group; kept as an alias of `modar stack info`.
    _add_info_parser(sub, "info", alias=True)


def _add_hardware_parsers(sub: Any) -> None:
    # Hardware: capture, lens, calibrate (drivers import their libraries lazily).
    from .hardware.cli import register

    register(sub)


def _add_tool_parsers(sub: Any) -> None:
    # Depth-method tools: plan, experiment, bench.
    from .commands import register

    register(sub)


#: Each top-level command → the function that adds its parser, in ``modar --help``'s order. A
#: command's own run builds its parser alone (``build_parser(command)``): ``modar depth`` does not
#: import the hardware drivers or build twenty parsers it will not read (~25 ms a run).
COMMANDS: dict[str, Callable[[Any], None]] = {
    "depth": _add_depth_parser,
    "simulate": _add_simulate_parser,
    "dof": _add_dof_parser,
    "stack": _add_stack_parser,
    "mesh": _add_mesh_parser,
    "info": _add_info_alias,
    **dict.fromkeys(("capture", "lens", "calibrate"), _add_hardware_parsers),
    **dict.fromkeys(("plan", "experiment", "bench"), _add_tool_parsers),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """``modar``'s parser: every command's, or ``command``'s alone (with its group's)."""
    p = argparse.ArgumentParser(
        prog="modar", description="MODAR — depth from focus with a focus-tunable lens."
    )
    p.add_argument("--version", action="version", version=f"modar {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    adders = [COMMANDS[command]] if command in COMMANDS else list(dict.fromkeys(COMMANDS.values()))
    for add in adders:
        add(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv[0] if argv else None)
    args = parser.parse_args(argv)
    args.argv_for_meta = argv[1:]
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError) as exc:
        # ValueError covers StackError and the library's input checks; OSError a full disk,
        # a permission problem. Both are the user's to fix: one line, no traceback. An error
        # may carry its own exit code (a failed lens standby: 3).
        msg = (
            str(exc)
            if not isinstance(exc, OSError) or not exc.filename
            else f"{exc.filename}: {exc.strerror}"
        )
        print(f"modar: error: {_one_line(msg)}", file=sys.stderr)
        return int(getattr(exc, "exit_code", EXIT_USAGE))
    except KeyboardInterrupt as exc:
        # Ctrl-C, or SIGTERM / SIGHUP / SIGQUIT turned into one by the hardware commands.
        signum = getattr(exc, "signum", None)
        print(
            "modar: interrupted"
            if signum in (None, 2)
            else f"modar: stopped by {_signal_name(signum)}",
            file=sys.stderr,
        )
        return 130 if signum is None else 128 + int(signum)
    except MemoryError:
        print(
            "modar: error: out of memory (a frame or output too large for this machine?)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    except (
        Exception
    ) as exc:  # a bug, but never a traceback for the user (MODAR_TRACEBACK=1 shows it)
        if os.environ.get("MODAR_TRACEBACK"):
            raise
        print(
            f"modar: error: unexpected {type(exc).__name__}: {_one_line(str(exc))} "
            "(set MODAR_TRACEBACK=1 for the details and please report it)",
            file=sys.stderr,
        )
        return EXIT_USAGE


def _one_line(text: str) -> str:
    lines = [ln.strip() for ln in str(text).strip().splitlines() if ln.strip()]
    return " ".join(lines) if lines else "(no message)"


def _signal_name(signum: int) -> str:
    import signal

    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
