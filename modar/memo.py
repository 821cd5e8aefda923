"""One cache for the post-sweep stages, keyed so that it cannot serve a stale result.

A stage's key is its name, its (frozen, hashable) config and the keys of its inputs: a
:class:`~modar.sweep.FocusState` brings its own ``key``; any other input must be a value this
memo produced, whose key it remembers. Change one field of one config and every stage downstream
of it — and only those — runs again.
"""

from __future__ import annotations

import dataclasses
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["Memo", "nbytes"]


class Memo:
    """A bounded least-recently-used cache of stage results.

    Parameters
    ----------
    max_entries : int
        Results kept; the oldest go first (a viewer keeps a few settings' worth).
    max_bytes : int, optional
        Bytes of arrays kept (:func:`nbytes` of each result): the oldest go first, so a 3 MP
        stack keeps a few settings and a small one many. The newest result is always kept.

    Examples
    --------
    >>> memo = Memo()
    >>> peak = memo.run(fit_peak, state, PeakConfig())          # doctest: +SKIP
    >>> valid = memo.run(select, state, peak, SelectConfig())   # doctest: +SKIP
    """

    def __init__(self, max_entries: int = 48, max_bytes: int | None = None) -> None:
        if int(max_entries) < 1:
            raise ValueError(f"max_entries must be ≥ 1, got {max_entries!r}")
        if max_bytes is not None and int(max_bytes) < 0:
            raise ValueError(f"max_bytes must be ≥ 0, got {max_bytes!r}")
        self.max_entries = int(max_entries)
        self.max_bytes = None if max_bytes is None else int(max_bytes)
        self._results: OrderedDict[tuple, Any] = OrderedDict()
        self._sizes: dict[tuple, int] = {}
        self._used: dict[tuple, int] = {}  # key -> when it was last run or served (a counter)
        self._clock = 0
        self._protect_from: int | None = None  # see mark()
        #: Bytes of arrays held now.
        self.nbytes = 0
        self._key_of: dict[int, tuple] = {}
        #: Seconds each stage took in the last call that ran it (0.0 when served from the cache).
        self.timings_s: dict[str, float] = {}
        self.hits = 0
        self.misses = 0

    def key(self, value: Any) -> Any:
        """The key of an input: a state's own, or the one this memo gave the value."""
        if value is None:
            return None
        k = self._key_of.get(id(value))
        if k is not None:
            return k
        state_key = getattr(value, "key", None)
        if state_key is not None:
            return ("state", state_key)
        raise ValueError(
            f"memo: an input of type {type(value).__name__} has no key (pass a FocusState or a value "
            "this memo produced)"
        )

    def run(self, stage: Callable[..., Any], *args: Any) -> Any:
        """``stage(*inputs, config)``, cached; the last argument is the stage's config."""
        *inputs, config = args
        hash(config)  # a config must be hashable (frozen): fail here, not in a lookup
        key = (stage.__module__, stage.__qualname__, config, tuple(self.key(v) for v in inputs))
        name = stage.__name__
        self._clock += 1
        if key in self._results:
            self._results.move_to_end(key)
            self._used[key] = self._clock
            self.hits += 1
            self.timings_s[name] = 0.0
            return self._results[key]
        t0 = time.perf_counter()
        value = stage(*inputs, config)
        self.timings_s[name] = time.perf_counter() - t0
        self.misses += 1
        self._results[key] = value
        self._key_of[id(value)] = key
        self._used[key] = self._clock
        self._sizes[key] = size = nbytes(value)
        self.nbytes += size
        self._evict()
        return value

    def mark(self) -> None:
        """Start of a unit of work (a viewer's pass): what it runs or is served from now on stays
        until the next mark, over the bounds if need be, so that a later stage of the same pass
        can always name its inputs (:meth:`key`). Without a mark nothing is protected."""
        self._protect_from = self._clock + 1

    def _evict(self) -> None:
        """Drop the least recently used results while over a bound (the newest always stays)."""
        while len(self._results) > 1 and (
            len(self._results) > self.max_entries
            or (self.max_bytes is not None and self.nbytes > self.max_bytes)
        ):
            old_key = next(iter(self._results))
            if self._protect_from is not None and self._used[old_key] >= self._protect_from:
                return  # every result left is this unit of work's
            old = self._results.pop(old_key)
            self._key_of.pop(id(old), None)
            self.nbytes -= self._sizes.pop(old_key)
            del self._used[old_key]

    def clear(self) -> None:
        self._results.clear()
        self._key_of.clear()
        self._sizes.clear()
        self._used.clear()
        self.nbytes = 0

    def __len__(self) -> int:
        return len(self._results)


def nbytes(value: Any, _depth: int = 0) -> int:
    """Bytes of the numpy arrays a stage result holds: an array, or arrays in the fields of a
    dataclass, a tuple, list or dict (three levels deep); anything else counts 0. Views count
    their base's bytes once per view: a bound, not an exact figure."""
    if isinstance(value, np.ndarray):
        return int(value.nbytes)
    if _depth >= 3:
        return 0
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        parts = (getattr(value, f.name, None) for f in dataclasses.fields(value))
    elif isinstance(value, (tuple, list)):
        parts = iter(value)
    elif isinstance(value, dict):
        parts = iter(value.values())
    else:
        return 0
    return sum(nbytes(v, _depth + 1) for v in parts)
