"""Giving freed memory back: glibc keeps the heap pages of freed arrays for reuse by the same
thread's arena, so a process that frees a few hundred MB and then writes its outputs on other
threads (each with an arena of its own) would hold both. :func:`release_free_memory` returns the
free pages to the system (``malloc_trim``); elsewhere than glibc it does nothing.

Measured on the 3 MP pcb stack (``modar depth``, two writer threads): peak RSS 219 MiB without,
177 MiB with a release before the export — the compute's own peak.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools

__all__ = ["release_free_memory"]


@functools.cache
def _trim():  # -> the C function, or None
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
    except OSError:
        return None
    return getattr(libc, "malloc_trim", None)


def release_free_memory() -> bool:
    """Return the heap's free pages to the system; ``True`` when the allocator could be asked."""
    trim = _trim()
    if trim is None:
        return False
    trim(0)
    return True
