"""What the ``modar`` commands share: the error type, the progress bar, input limits and helpers."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

from .argtypes import positive_float as _positive_float

EXIT_USAGE = 2


class CliError(ValueError):
    """An expected, user-facing error: printed as one line, exit code 2."""


# --------------------------------------------------------------------------- small helpers


class Progress:
    """A one-line progress bar on stderr; silent when stderr is not a TTY or the work is short."""

    def __init__(self, label: str, *, enabled: bool | None = None, delay_s: float = 1.0) -> None:
        self.label = label
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.delay_s = delay_s
        self.t0 = time.monotonic()
        self.shown = False

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        elapsed = time.monotonic() - self.t0
        if elapsed < self.delay_s and done < total:
            return
        if not self.shown and done >= total and elapsed < self.delay_s:
            return
        width = 30
        filled = int(width * done / max(1, total))
        sys.stderr.write(
            f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] {done}/{total} {elapsed:5.1f} s"
        )
        sys.stderr.flush()
        self.shown = True
        if done >= total:
            self.close()

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\n")
            sys.stderr.flush()
            self.shown = False


def demo_stack_path(name: str | None = None) -> Path:
    """The bundled demo stack ``name`` (default: the rendered one), installed with ``modar_assets``."""
    import modar_assets

    demo = modar_assets.demo(name or modar_assets.DEFAULT_DEMO)
    if not (demo.path / "stack.json").is_file():
        raise CliError(f"{demo.path}: {demo.title} is missing (reinstall MODAR)")
    return demo.path


def add_demo_argument(parser: argparse.ArgumentParser, what: str = "stack") -> None:
    """``--demo NAME``: one of the bundled demo stacks instead of a ``what`` argument."""
    import modar_assets

    choices = list(modar_assets.DEMOS)
    parser.add_argument(
        "--demo",
        choices=choices,
        metavar="NAME",
        help=f"run on a bundled demo stack instead of a {what}: {' or '.join(choices)} "
        f"(default when no {what} is given: {modar_assets.DEFAULT_DEMO}, the rendered scene with "
        "ground truth; pcb: real photos of a circuit board)",
    )


def stack_or_demo(given: str | None, demo: str | None, what: str = "stack") -> Path:
    """The folder a command reads: ``given``, else the bundled demo (``--demo`` or the default).

    Both at once is an error; the demo used is announced on stderr.
    """
    import modar_assets

    if given and demo:
        raise CliError(f"--demo {demo} and the {what} {given!r}: give one or the other")
    if given:
        return Path(given)
    path = demo_stack_path(demo)
    d = modar_assets.demo(demo or modar_assets.DEFAULT_DEMO)
    how = f"--demo {demo}" if demo else f"no {what} given"
    note = f" ({d.note})" if d.note else ""
    print(f"modar: {how}, using {d.title} {path}{note}", file=sys.stderr)
    return path


def _write_json(path: Path, obj: Any) -> None:
    """Standard JSON (NaN and infinities as null), written atomically."""
    from .jsonio import dumps
    from .stack import atomic_write_bytes

    atomic_write_bytes(path, dumps(obj).encode())


#: Every file `modar depth` writes (a folder holding only these may be replaced by a new run).
#: cloud.ply's default size: what a viewer draws smoothly and a mesher wants (a 3 MP map is 3 M points).
DEFAULT_CLOUD_POINTS = 500_000

DEPTH_OUTPUTS = (
    "cloud.ply",
    "composite.png",
    "depth.png",
    "depth.npy",
    "depth_sparse.npy",
    "depth_dense.npy",
    "depth_color.png",
    "overhead.png",
    "summary.json",
)


def _dumps(obj: Any) -> str:
    from .jsonio import dumps

    return dumps(obj)


def _inputs_parent() -> argparse.ArgumentParser:
    """Options of every command that reads a stack: the pixel budget and path confinement."""
    from .headers import DEFAULT_MAX_MEGAPIXELS

    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("input limits")
    g.add_argument(
        "--max-megapixels",
        type=_positive_float,
        default=DEFAULT_MAX_MEGAPIXELS,
        metavar="MP",
        help="refuse frames above this size, read from their headers before decoding "
        f"(default {DEFAULT_MAX_MEGAPIXELS:g})",
    )
    g.add_argument(
        "--allow-outside",
        action="store_true",
        help="let frame and ground-truth paths lead outside the stack folder ('..', symlinks)",
    )
    return p


def _max_pixels(args: argparse.Namespace) -> int:
    return int(round(args.max_megapixels * 1e6))


def _load_stack_args(args: argparse.Namespace, path: Path) -> Any:
    from .stack import load_stack

    return load_stack(path, max_pixels=_max_pixels(args), allow_outside=args.allow_outside)


def _stack_inputs(stack: Any) -> list[Path]:
    """The files a stack is read from: an output folder may hold none of them."""
    root = stack.root
    files = [root, *(root / f.file for f in stack.frames)]
    return files + ([root / stack.ground_truth_file] if stack.ground_truth_file else [])


def _fmt_mm(v: float) -> str:
    return "inf" if math.isinf(v) else f"{v:.4f}"
