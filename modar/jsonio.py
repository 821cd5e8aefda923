"""JSON in and out: strict on the way out, bounded on the way in.

Out (:func:`dumps`): every file MODAR writes is standard JSON (RFC 8259), which has no NaN or
Infinity: a non-finite number becomes ``null`` ("unknown"), and ``allow_nan=False`` makes any
value that slipped through an error here rather than a file other tools cannot read. numpy
scalars and arrays and paths are converted.

In (:func:`read_json`, :func:`loads`): the file's size is bounded before it is read, and the
nesting depth of the document after parsing (the C parser itself stops at the interpreter's
recursion limit, which becomes the same error, never a ``RecursionError``). Every failure is
one ``ValueError`` (or the subclass the caller asks for) naming the file.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["dumps", "loads", "read_json", "strict", "MAX_JSON_BYTES", "MAX_JSON_DEPTH"]

#: Largest JSON file read (a 1000-frame stack.json with per-frame metadata is well under 1 MiB).
MAX_JSON_BYTES = 16 * 1024 * 1024
#: Deepest nesting of arrays and objects accepted (a stack.json needs 5).
MAX_JSON_DEPTH = 64


def strict(obj: Any) -> Any:
    """``obj`` with non-finite floats as ``None`` and numpy / path values as plain Python."""
    if isinstance(obj, dict):
        return {str(k) if not isinstance(k, str) else k: strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj


def dumps(obj: Any, *, indent: int | None = 2) -> str:
    """Standard JSON text of ``obj`` (non-finite numbers as ``null``), ending in a newline."""
    return json.dumps(strict(obj), indent=indent, allow_nan=False) + "\n"


def _depth(obj: Any) -> int:
    """Deepest nesting of lists and dicts in a parsed document (iterative: no recursion)."""
    deepest, todo = 0, [(obj, 1)]
    while todo:
        node, level = todo.pop()
        if isinstance(node, (list, dict)):
            deepest = max(deepest, level)
            todo.extend(
                (child, level + 1) for child in (node.values() if isinstance(node, dict) else node)
            )
    return deepest


def loads(
    data: bytes | str,
    *,
    where: str,
    max_depth: int = MAX_JSON_DEPTH,
    error: type[ValueError] = ValueError,
) -> Any:
    """Parse JSON ``data`` nested at most ``max_depth`` deep; ``error`` names ``where``."""
    try:
        text = data.decode("utf-8") if isinstance(data, (bytes, bytearray)) else str(data)
    except UnicodeDecodeError:
        raise error(f"{where}: not UTF-8 text") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(
            f"{where}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}"
        ) from None
    except RecursionError:
        # The C parser stops at the interpreter's recursion limit (~1000 levels): fast, no memory.
        raise error(
            f"{where}: JSON nested too deeply (at most {max_depth} levels accepted)"
        ) from None
    depth = _depth(doc)
    if depth > max_depth:
        raise error(f"{where}: JSON nested {depth} levels deep (at most {max_depth} accepted)")
    return doc


def read_json(
    path: str | os.PathLike,
    *,
    max_bytes: int = MAX_JSON_BYTES,
    max_depth: int = MAX_JSON_DEPTH,
    error: type[ValueError] = ValueError,
) -> Any:
    """Read and parse the JSON file ``path`` within the size and depth bounds.

    Raises
    ------
    error
        (``ValueError`` by default) naming the file: missing, unreadable, too large, too deep,
        not UTF-8, or not JSON.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size > max_bytes:
                raise error(
                    f"{path}: {size} bytes is too large for a JSON file here (at most {max_bytes})"
                )
            # What the file holds (read(n) allocates n bytes up front), and a file that grows
            # meanwhile is still bounded.
            data = fh.read(min(size, max_bytes) + 1)
            if len(data) > size:
                data += fh.read(max_bytes + 1 - len(data))
    except FileNotFoundError:
        raise error(f"{path}: not found") from None
    except IsADirectoryError:
        raise error(f"{path}: is a folder, not a JSON file") from None
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror or exc})") from None
    if len(data) > max_bytes:
        raise error(f"{path}: too large for a JSON file here (at most {max_bytes} bytes)")
    return loads(data, where=str(path), max_depth=max_depth, error=error)
