"""A folder of outputs written as one set: staged in a sibling, moved into place whole.

``modar depth -o OUT`` writes nine files and ``modar simulate`` / ``capture`` a stack folder; a
kill halfway, or a second run on the same folder, must never leave files of two runs side by
side (with a ``summary.json`` describing the other one), nor stale files of an earlier run, nor
cost a file that is not ours. So a writer:

1. checks the target *before any work* (:meth:`OutputSet.check`): not empty, not the input
   (nor a folder holding any input file), and — when it exists — a folder the writer may
   replace (the caller's ``replaceable`` rule: a previous run's outputs, a stack its
   ``stack.json`` lists completely, an empty folder);
2. writes every file into a fresh sibling ``.OUT.modar-new-<pid>-<random>`` (:meth:`OutputSet.file`);
3. on success swaps it in: the old folder is renamed aside, the new one renamed to ``OUT``, the
   old one removed. On any failure (Ctrl-C included) the sibling is removed and ``OUT`` is
   untouched.

Steps 2–3 run under an advisory lock on the parent folder (``fcntl.flock``), so two runs never
interleave their swaps, and at the start of step 2 every ``.OUT.modar-*`` sibling left by a
killed run is cleaned up: a half-written new set is removed, a previous set caught between the
two renames is put back first.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

try:  # POSIX; elsewhere the swap still works, unlocked
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]


def _token() -> str:
    """Eight random hex digits for a staging name (``os.urandom``: the ``secrets`` module's
    source, without the 7 ms its import costs every command)."""
    return os.urandom(4).hex()


__all__ = ["OutputError", "OutputSet", "check_target", "output_folder_rule", "locked_folder"]


class OutputError(ValueError):
    """An output target that must not be written; the message names it and says why."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def check_target(
    target: str | os.PathLike,
    *,
    inputs: Iterable[str | os.PathLike] = (),
    what: str = "output folder",
) -> Path:
    """``target`` as a path, refused when empty or when it is, or contains, any of ``inputs``.

    ``inputs`` are the files and folders a command reads (a stack folder, its frames, its
    ground truth): an output set replaces its whole folder, so none of them may be in it.
    """
    text = os.fspath(target)
    if not str(text).strip():
        raise OutputError(
            f"the {what} is empty: give a folder name (the current folder is never written into)"
        )
    path = Path(text)
    resolved = path.resolve()
    for item in inputs:
        src = Path(item).resolve()
        if _inside(src, resolved):
            rel = "is" if src == resolved else "contains"
            raise OutputError(
                f"{path}: the {what} {rel} the input {item}; choose another folder "
                "(the outputs would replace what they are computed from)"
            )
    if resolved.parent == resolved:
        raise OutputError(f"{path}: a file-system root cannot be an {what}")
    return path


def output_folder_rule(names: Iterable[str]) -> Callable[[Path], None]:
    """A ``replaceable`` rule: an existing folder holding only files named in ``names``.

    Anything else in the folder — another file, a subfolder, a symlink — refuses the
    replacement, so nothing that is not an output is ever deleted. (The names are the writer's
    own, never read from the folder: a file there cannot widen what may be deleted.)
    """
    allowed = frozenset(names)

    def rule(folder: Path) -> None:
        for entry in sorted(folder.iterdir()):
            if entry.name not in allowed or entry.is_symlink() or not entry.is_file():
                raise OutputError(
                    f"{folder}: holds {entry.name!r}, which is not an output of an earlier run; "
                    "refusing to replace the folder (choose a new or empty folder)"
                )

    return rule


@contextlib.contextmanager
def locked_folder(folder: Path) -> Iterator[None]:
    """An exclusive advisory lock on ``folder`` (waits for another holder; a no-op without fcntl)."""
    if fcntl is None:  # pragma: no cover
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def _leftovers(target: Path, kind: str) -> list[Path]:
    prefix = f".{target.name}.modar-{kind}-"
    try:
        return sorted(
            p
            for p in target.parent.iterdir()
            if p.name.startswith(prefix) and p.is_dir() and not p.is_symlink()
        )
    except FileNotFoundError:
        return []


def clean_leftovers(target: Path) -> None:
    """Remove the staging folders a killed run left beside ``target`` (call under the lock)."""
    old = _leftovers(target, "old")
    if not target.exists() and old:
        os.replace(old[-1], target)  # killed between the two renames: the previous set goes back
        old = old[:-1]
    for p in old + _leftovers(target, "new"):
        shutil.rmtree(p, ignore_errors=True)


class OutputSet:
    """Write files into a staging sibling of ``target``; on success, swap it in as one set.

    Parameters
    ----------
    target : path
        The folder that will hold exactly this run's files.
    replaceable : callable, optional
        ``replaceable(folder)`` raises when an existing ``target`` must not be replaced; the
        default allows only an empty folder.
    inputs : paths
        What the run reads; ``target`` may neither be nor contain any of them.
    what : str
        For messages ("output folder", "stack folder").

    Examples
    --------
    >>> import tempfile
    >>> out = Path(tempfile.mkdtemp()) / "out"
    >>> with OutputSet(out) as s:
    ...     _ = s.file("a.txt").write_text("one set")
    >>> sorted(p.name for p in out.iterdir())
    ['a.txt']
    """

    def __init__(
        self,
        target: str | os.PathLike,
        *,
        replaceable: Callable[[Path], None] | None = None,
        inputs: Iterable[str | os.PathLike] = (),
        what: str = "output folder",
    ) -> None:
        self.what = what
        self.inputs = [Path(p) for p in inputs]
        self.target = check_target(target, inputs=self.inputs, what=what)
        self.replaceable = replaceable or output_folder_rule(())
        self.staging: Path | None = None
        self._lock: contextlib.ExitStack | None = None

    def check(self) -> None:
        """Refuse now (before any work) what :meth:`commit` would refuse later."""
        t = self.target
        if t.is_symlink() or (t.exists() and not t.is_dir()):
            raise OutputError(
                f"{t}: exists and is a symlink or not a folder; refusing to replace it"
            )
        if t.is_dir():
            self.replaceable(t)

    def __enter__(self) -> OutputSet:
        self.check()
        parent = self.target.parent
        parent.mkdir(parents=True, exist_ok=True)
        self._lock = contextlib.ExitStack()
        try:
            self._lock.enter_context(locked_folder(parent))
            clean_leftovers(self.target)
            name = f".{self.target.name}.modar-new-{os.getpid()}-{_token()}"
            self.staging = parent / name
            self.staging.mkdir()
            os.chmod(self.staging, 0o777 & ~_umask())
        except BaseException:
            self._lock.close()
            raise
        return self

    def file(self, name: str) -> Path:
        """Where to write the output ``name`` (a plain file name) during the run."""
        if self.staging is None:
            raise RuntimeError("OutputSet.file outside its with-block")
        if not name or Path(name).name != name or name in (".", ".."):
            raise ValueError(f"output names are plain file names, got {name!r}")
        return self.staging / name

    def files(self) -> list[str]:
        """The names written so far (sorted)."""
        return sorted(p.name for p in self.staging.iterdir()) if self.staging is not None else []

    def commit(self) -> Path:
        """Move the staged set into place (``target`` is replaced whole)."""
        assert self.staging is not None
        self.check()  # again, under the lock: the folder may have changed while we computed
        t = self.target
        if t.is_dir():
            old = t.parent / f".{t.name}.modar-old-{os.getpid()}-{_token()}"
            os.replace(t, old)
            os.replace(self.staging, t)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(self.staging, t)
        self.staging = None
        return t

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        try:
            if exc_type is None:
                self.commit()
        finally:
            if self.staging is not None:
                shutil.rmtree(self.staging, ignore_errors=True)
                self.staging = None
            if self._lock is not None:
                self._lock.close()
                self._lock = None
