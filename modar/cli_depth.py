"""``modar depth`` and ``modar mesh``: depth from a stack on the command line, and its options."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .argtypes import nonneg_float as _nonneg_float
from .argtypes import positive_float as _positive_float
from .cli_common import (
    DEPTH_OUTPUTS,
    CliError,
    Progress,
    _load_stack_args,
    _stack_inputs,
    _write_json,
    stack_or_demo,
)

# --------------------------------------------------------------------------- depth


def _intrinsics(camera: Any, w: int, h: int, hfov_deg: float, notes: list[str]) -> np.ndarray:
    """The stack camera's K, or one for an assumed horizontal field of view (noted in ``notes``)."""
    if camera is not None and (
        camera.K is not None or (camera.focal_length_mm and camera.pixel_pitch_mm)
    ):
        return camera.intrinsics(w, h)
    from .stackmeta import assumed_intrinsics

    # Without a camera block the cloud's scale across the image is a guess; say so.
    notes.append(
        f"no camera block: the cloud assumes a {hfov_deg:g}° horizontal field of view (--assume-hfov-deg)"
    )
    return assumed_intrinsics(w, h, hfov_deg)


def cmd_depth(args: argparse.Namespace) -> int:
    from concurrent.futures import ThreadPoolExecutor

    from .heap import release_free_memory
    from .imageio import encode_image
    from .outputs import OutputSet, output_folder_rule
    from .pipeline import depth_from_stack

    stack_path = stack_or_demo(args.stack, args.demo)
    stack = _load_stack_args(args, stack_path)
    method = method_from_args(args)
    # Everything is checked before the work and before the first byte: the output folder (not
    # the input, replaceable as a set), the ground truth (its header, shape and data).
    outputs = OutputSet(
        args.output, replaceable=output_folder_rule(DEPTH_OUTPUTS), inputs=_stack_inputs(stack)
    )
    outputs.check()
    out = outputs.target
    stack.ground_truth()

    with ThreadPoolExecutor(WRITERS, thread_name_prefix="modar-write") as pool:
        encoded: dict[str, Any] = {}

        def fitted(state: Any) -> None:
            # The composite is final and the sweep's codes are gone: it encodes while the fill
            # runs (during the peak fit it would add to the run's peak memory).
            encoded["composite.png"] = pool.submit(encode_image, "composite.png", state.composite)

        progress = Progress("depth", enabled=None if not args.quiet else False)
        t0 = time.perf_counter()
        result, registration = depth_from_stack(stack, method, progress=progress, after_peak=fitted)
        progress.close()
        t_depth = time.perf_counter() - t0
        which, depth = _chosen_map(args, result)
        # The export keeps what it writes: the index, the measured mask and the peak's dB go now.
        composite, maps = result.composite, {"sparse": result.sparse_mm, "dense": result.depth_mm}
        run_method, timings = result.method, result.timings_s
        del result

        t1 = time.perf_counter()
        summary, points, colors = _summary(args, stack, stack_path, which, depth, maps, composite)
        summary.update(
            method=run_method.to_json(),  # as run: the window resolved for the frames' noise
            registration=None if registration is None else registration.to_json(),
            timings_s={
                **{k: round(v, 4) for k, v in timings.items()},
                "depth_s": round(t_depth, 4),
            },
        )
        _ground_truth(summary, stack, registration, depth, maps, method.fill.kind != "none")
        # The writers' threads allocate from arenas of their own: the compute's freed heap goes
        # back to the system first (modar.heap), or the process would hold both.
        release_free_memory()
        with outputs:  # into a staging sibling, moved into place as one set once every file is in
            files = {n: maps[k] for n, k in summary["files"].items()} | {"depth.npy": depth}
            vmin, vmax = _write_files(outputs, pool, args, files, encoded, points, colors)
            summary["depth_color_range_mm"] = [vmin, vmax]
            summary["timings_s"]["export_s"] = round(time.perf_counter() - t1, 4)
            summary["outputs"] = outputs.files() + ["summary.json"]  # exactly this run's files
            _write_json(outputs.file("summary.json"), summary)

    h, w = depth.shape
    rng, fill = summary["depth_range_mm"], summary["fill_rate"]
    print(
        f"{len(stack)} frames {w}×{h}, method {method.name} ({method.measure.kind}, {which}): fill "
        f"rate {fill:.1%}, depth "
        + (f"{rng[0]:.0f} … {rng[1]:.0f} mm" if rng else "none")
        + f", {t_depth:.2f} s"
    )
    e = summary.get("ground_truth")
    if e is not None and e["mae_mm"] is not None:
        print(
            f"against ground truth: MAE {e['mae_mm']:.1f} mm ({e['mae_planes']:.2f} plane spacings), "
            f"RMSE {e['rmse_mm']:.1f} mm, "
            f"AbsRel {e['absrel']:.3f} over {e['coverage']:.1%} of pixels"
        )
    for n in summary["notes"]:
        print(f"note: {n}")
    print(
        f"wrote {out}/: composite.png depth.png depth_color.png"
        + (f" ({vmin:.0f}–{vmax:.0f} mm) " if rng else " (empty) ")
        + f"{' '.join(summary['files'])} cloud.ply overhead.png summary.json"
    )
    return 0


def _summary(
    args: argparse.Namespace,
    stack: Any,
    stack_path: Path,
    which: str,
    depth: np.ndarray,
    maps: dict[str, np.ndarray],
    composite: np.ndarray,
) -> tuple[dict[str, Any], np.ndarray, np.ndarray | None]:
    """summary.json's description of the run's maps and cloud, and the cloud itself."""
    from . import cloud

    h, w = depth.shape
    notes: list[str] = []
    K = _intrinsics(stack.camera, w, h, args.assume_hfov_deg, notes)
    # Decimated on a regular grid first (no per-pixel index arrays over a 3 MP map), then to the cap.
    stride = max(1, math.ceil(math.sqrt(depth.size / args.max_points))) if args.max_points else 1
    points, colors = cloud.points_from_depth(
        depth, K, colors=composite, stride=stride, max_points=args.max_points or None
    )
    # depth.npy is the chosen map; the other one only when asked (--both-maps): no duplicate copy.
    fills = maps["dense"] is not maps["sparse"]
    files = {"depth.npy": which}
    if args.both_maps:
        files.update({"depth_sparse.npy": "sparse"} if which == "dense" else {})
        files.update({"depth_dense.npy": "dense"} if which == "sparse" and fills else {})
    known = np.isfinite(depth)
    rng = [float(np.nanmin(depth)), float(np.nanmax(depth))] if known.any() else None
    if rng is None:
        notes.append("every focus curve was rejected (fill 0 %); lower the thresholds")
    summary: dict[str, Any] = {
        "modar_version": __version__,
        "stack": str(stack_path),
        "frames": len(stack),
        "size": [w, h],
        "focus_distances_mm": [round(float(d), 3) for d in stack.distances_mm],
        "method": None,
        "output": which,
        "files": files,
        "registration": None,
        "fill_rate": float(known.mean()),
        "fill_rate_sparse": float(np.isfinite(maps["sparse"]).mean()),
        "depth_range_mm": rng,
        "depth_color_range_mm": None,  # set when depth_color.png is written
        "colormap": args.colormap,
        "points": int(len(points)),
        "intrinsics": K.tolist(),
        "timings_s": {},
        "notes": notes,
    }
    return summary, points, colors


def _ground_truth(
    summary: dict[str, Any],
    stack: Any,
    registration: Any,
    depth: np.ndarray,
    maps: dict[str, np.ndarray],
    fills: bool,
) -> None:
    """The maps against the stack's ground truth, into ``summary`` (before any file is written:
    a bad truth costs no file)."""
    from .metrics import evaluate
    from .register import reference_truth

    gt = stack.ground_truth()
    if gt is None:
        return
    truth = reference_truth(gt, stack, registration)
    dist = list(stack.distances_mm)
    summary["ground_truth"] = evaluate(depth, truth, dist)
    summary["ground_truth"]["median_plane_spacing_mm"] = float(np.median(np.diff(dist)))
    summary["ground_truth_sparse"] = evaluate(maps["sparse"], truth, dist)
    if fills:
        summary["ground_truth_dense"] = evaluate(maps["dense"], truth, dist)


#: Threads that write ``modar depth``'s files: the PNG encoders and the file writes release the
#: GIL, so two write side by side (the composite, the two depth pictures and the cloud). The
#: composite starts as soon as the peak is fitted, while the fill runs.
WRITERS = 2


def _write_files(
    outputs: Any,
    pool: Any,
    args: argparse.Namespace,
    maps: dict[str, np.ndarray],
    encoded: dict[str, Any],
    points: np.ndarray,
    colors: np.ndarray | None,
) -> tuple[float, float]:
    """Every file but summary.json into the output set, on the writer threads (``encoded``: files
    whose bytes are being made already); returns the colour range of depth_color.png. Every
    write is done (or one has failed, raised here) before this returns, so that the set is
    committed whole or not at all."""
    from . import cloud
    from .stack import atomic_write_bytes, write_npy

    depth = maps["depth.npy"]  # depth.npy / depth.png are the chosen map
    color = pool.submit(
        cloud.write_depth_color_png,
        outputs.file("depth_color.png"),
        depth,
        vmin_mm=args.vmin,
        vmax_mm=args.vmax,
        colormap=args.colormap,
    )
    jobs = [
        color,
        pool.submit(cloud.write_depth_png, outputs.file("depth.png"), depth),
        pool.submit(cloud.write_ply, outputs.file("cloud.ply"), points, colors),
        pool.submit(
            lambda: cloud.write_png(
                outputs.file("overhead.png"), cloud.overhead_image(points, colors)
            )
        ),
    ]
    jobs += [
        pool.submit(write_npy, outputs.file(name), m.astype(np.float32, copy=False))
        for name, m in maps.items()
    ]
    jobs += [
        pool.submit(lambda n=name, b=made: atomic_write_bytes(outputs.file(n), b.result()))
        for name, made in encoded.items()
    ]
    failed = None
    for job in jobs:  # wait for every job: none may still write when the set is committed
        if job.exception() is not None and failed is None:
            failed = job.exception()
    if failed is not None:
        raise failed
    return color.result()


def _chosen_map(args: argparse.Namespace, result: Any) -> tuple[str, np.ndarray]:
    """Which map --dense / --sparse asks for (default: dense when the method fills), and that map."""
    fills = result.method.fill.kind != "none"
    which = args.output_kind or ("dense" if fills else "sparse")
    if which == "dense" and not fills:
        raise CliError(f"--dense: method {result.method.name!r} does not fill (give --fill median)")
    return which, result.depth_mm if which == "dense" else result.sparse_mm


def add_method_arguments(parser: argparse.ArgumentParser) -> None:
    """The method options of ``modar depth``; each overrides one field of the --method preset."""
    from .method import MEASURE_KINDS, PRESETS
    from .register import REGISTRATIONS
    from .stages import FILL_KINDS, PEAK_MODELS

    g = parser.add_argument_group(
        "method", "the depth-from-focus method; each option overrides the --method preset"
    )
    g.add_argument(
        "--method",
        default="default",
        choices=list(PRESETS),
        help="preset (default 'default'; 'thesis' is the thesis' Algorithm 1, 'fast' the cheapest sub-plane one)",
    )
    g.add_argument("--measure", choices=MEASURE_KINDS, help="focus measure")
    g.add_argument(
        "--window-sigma",
        type=_positive_float,
        help="Gaussian window of the Laplacian energy, pixels",
    )
    g.add_argument("--peak", choices=PEAK_MODELS, help="sub-plane peak model")
    g.add_argument(
        "--peak-planes",
        type=int,
        help="planes on each side of the winner the log-parabola is fitted over",
    )
    g.add_argument(
        "--min-peak-db",
        type=_nonneg_float,
        help="a pixel is measured when its peak stands this far above its focus curve's mean, dB (0 = off)",
    )
    g.add_argument(
        "--fill",
        choices=FILL_KINDS,
        help="dense depth: colour-weighted median of the measured pixels, or none",
    )
    g.add_argument("--fill-radius", type=int, help="reach of the colour-weighted median, pixels")
    g.add_argument(
        "--surface",
        type=int,
        metavar="PX",
        help="local surface fit of the dense map over PX×PX pixels (odd; 0 = off)",
    )
    g.add_argument(
        "--register", dest="registration", choices=list(REGISTRATIONS), help="frame registration"
    )
    out = g.add_mutually_exclusive_group()
    out.add_argument(
        "--dense",
        dest="output_kind",
        action="store_const",
        const="dense",
        help="depth.npy/png and the cloud from the filled map (default when the method fills)",
    )
    out.add_argument(
        "--sparse",
        dest="output_kind",
        action="store_const",
        const="sparse",
        help="depth.npy/png and the cloud from the measured pixels only (NaN elsewhere)",
    )


#: ``modar depth`` option → the method field it sets (stage__field).
_METHOD_OPTIONS = {
    "measure": "measure__kind",
    "sigma": "measure__sigma_px",
    "window_sigma": "measure__window_sigma_px",
    "registration": "measure__registration",
    "peak": "peak__model",
    "peak_planes": "peak__half_width_planes",
    "min_response": "select__min_response",
    "min_fraction": "select__min_fraction",
    "min_peak_db": "select__min_peak_db",
    "fill": "fill__kind",
    "fill_radius": "fill__radius_px",
    "surface": "surface__size_px",
}


def method_from_args(args: argparse.Namespace):  # -> modar.pipeline.Method
    """The :class:`~modar.pipeline.Method` that ``modar depth``'s options describe."""
    from .method import get_method

    m = get_method(args.method)
    changes = {
        fld: getattr(args, opt)
        for opt, fld in _METHOD_OPTIONS.items()
        if getattr(args, opt, None) is not None
    }
    return m.replace(name=m.name + "*", **changes) if changes else m


# --------------------------------------------------------------------------- mesh


def _depth_from_stack(
    args: argparse.Namespace, stack_path: Path
) -> tuple[np.ndarray, np.ndarray, Any, list[str]]:
    from .pipeline import depth_from_stack
    from .stack import load_stack

    stack = load_stack(stack_path)
    progress = Progress("depth", enabled=None if not args.quiet else False)
    result, _ = depth_from_stack(stack, method_from_args(args), progress=progress)
    progress.close()
    _, depth = _chosen_map(args, result)
    notes: list[str] = []
    K = _intrinsics(stack.camera, depth.shape[1], depth.shape[0], args.assume_hfov_deg, notes)
    return depth, K, result.composite, notes


def _depth_from_file(
    args: argparse.Namespace, src: Path
) -> tuple[np.ndarray, np.ndarray, Any, list[str]]:
    """A depth file, or the depth.npy of a `modar depth` output folder, with its K and composite."""
    from .cloud import read_depth_png
    from .stack import read_image

    path = src / "depth.npy" if src.is_dir() else src
    if not path.is_file():
        raise CliError(
            f"{src}: expected a stack folder (with stack.json), a `modar depth` output folder "
            "(with depth.npy) or a depth file (.npy in mm, or a 16-bit .png)"
        )
    if path.suffix.lower() == ".npy":
        depth = np.load(path, allow_pickle=False)
        if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.number):
            raise CliError(
                f"{path}: expected an H×W array of depths in mm, got {depth.dtype} {depth.shape}"
            )
        depth = depth.astype(np.float32)
    elif path.suffix.lower() == ".png":
        depth = read_depth_png(path)
    else:
        raise CliError(
            f"{path}: a depth file is .npy (float mm, NaN = unknown) or .png (16-bit mm, 0 = unknown)"
        )
    h, w = depth.shape
    notes: list[str] = []
    summary = path.parent / "summary.json"
    K = None
    if summary.is_file():
        from .jsonio import read_json

        try:
            K = np.array(read_json(summary).get("intrinsics"), np.float64)
        except (ValueError, TypeError, AttributeError):
            K = None
        if K is not None and K.shape != (3, 3):
            K = None
    if K is None:
        K = _intrinsics(None, w, h, args.assume_hfov_deg, notes)
    colors_path = Path(args.colors) if args.colors else path.parent / "composite.png"
    colors = None
    if colors_path.is_file():
        colors = read_image(colors_path)
        if colors.shape[:2] != (h, w):
            if args.colors:
                raise CliError(
                    f"{colors_path}: is {colors.shape[1]}×{colors.shape[0]}, the depth map {w}×{h}"
                )
            colors = None
    elif args.colors:
        raise CliError(f"{colors_path}: colour image not found")
    return depth, K, colors, notes


def cmd_mesh(args: argparse.Namespace) -> int:
    from . import mesh as meshing
    from .cloud import points_from_depth

    out = Path(args.output)
    if out.suffix.lower() not in meshing.MESH_SUFFIXES:
        raise CliError(f"{out}: the mesh file must end in {', '.join(meshing.MESH_SUFFIXES)}")
    src = stack_or_demo(args.input, args.demo, what="input")
    if src.is_dir() and (src / "stack.json").is_file():
        depth, K, colors, notes = _depth_from_stack(args, src)
    else:
        depth, K, colors, notes = _depth_from_file(args, src)
    if args.poisson:
        try:
            meshing.require_open3d()
        except ImportError as exc:
            raise CliError(str(exc)) from None
        points, rgb = points_from_depth(depth, K, colors=colors, max_points=args.max_points)
        result = meshing.poisson_mesh(points, rgb, depth=args.poisson_depth)
        how = f"Poisson surface (octree depth {args.poisson_depth}) of {len(points)} points"
    else:
        result = meshing.grid_mesh(
            depth, K, colors=colors, max_step=args.max_step, stride=args.stride
        )
        how = f"pixel grid, triangles across depth steps over {args.max_step:.0%} cut"
    meshing.write_mesh(out, result)
    for n in notes:
        print(f"note: {n}")
    print(f"wrote {out}: {len(result.vertices)} vertices, {len(result.faces)} triangles ({how})")
    return 0
