"""Helpers for the viewer's tests and benchmark: small stacks and an in-process server.

Nothing here is used by the viewer itself.
"""

from __future__ import annotations

import contextlib
import socket
import urllib.request
from collections.abc import Iterator
from pathlib import Path

from modar.stack import FocalStack

from .engine import Engine
from .gui import ViewerGui, serve, wait_for
from .params import View
from .sources import RecordedSource, Source

__all__ = [
    "CHROMIUM",
    "CHROMIUM_ARGS",
    "simulated_stack",
    "free_port",
    "running_viewer",
    "wait_for",
    "published_after",
    "http_ok",
]


#: Debian's Chromium, which the browser tests and benchmarks drive (never a downloaded browser).
CHROMIUM = Path("/usr/bin/chromium")
#: Headless in a container: no sandbox, software WebGL (SwiftShader), nothing fetched.
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--disable-sync",
    "--enable-unsafe-swiftshader",
]


def simulated_stack(
    *,
    width: int = 160,
    height: int = 120,
    n_planes: int = 8,
    seed: int = 0,
    scene: str = "thesis-scene",
) -> FocalStack:
    """A small simulated stack (volts settings, calibration, ground truth) in memory."""
    from modar.simulate import render_scene, simulate_stack

    return simulate_stack(
        render_scene(scene, width=width, height=height, seed=seed), n_planes=n_planes, seed=seed
    )


def free_port() -> int:
    """A TCP port that was free a moment ago on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def running_viewer(
    source: Source | FocalStack, *, timeout: float = 60.0, files=None, **engine_kw
) -> Iterator[tuple[object, ViewerGui, Engine]]:
    """Serve ``source`` on a free port in this process; yields (server, gui, engine), stops after.

    ``files`` is the GUI's :class:`~modar_viewer.files.DataDir` (default: the working folder).
    """
    if isinstance(source, FocalStack):
        source = RecordedSource(source)
    engine = Engine(source, **engine_kw)
    server, gui = serve(engine, host="127.0.0.1", port=0, files=files)
    try:
        if not engine.wait_idle(timeout):
            raise TimeoutError(f"the viewer's worker did not go idle within {timeout} s")
        yield server, gui, engine
    finally:
        engine.stop()
        server.stop()


def published_after(engine: Engine, revision: int, timeout: float = 30.0) -> View:
    """Wait until the engine is idle with a view newer than ``revision``; returns that view."""
    ok = wait_for(lambda: engine.view.revision > revision, timeout) and engine.wait_idle(timeout)
    if not ok:
        raise TimeoutError(f"no new view after revision {revision} within {timeout} s")
    return engine.view


def http_ok(port: int, timeout: float = 5.0) -> bool:
    """Whether the viewer's page answers on ``port``."""
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=timeout) as r:
            return r.status == 200
    except OSError:
        return False


def save(stack: FocalStack, path: Path) -> Path:
    """Write ``stack`` to ``path`` (a stack folder) and return the path."""
    stack.save(path)
    return path
