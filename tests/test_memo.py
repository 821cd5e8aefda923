"""The memo's bounds: by entries and by bytes of arrays held (a 3 MP viewer must not grow)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from modar.memo import Memo, nbytes


@dataclasses.dataclass(frozen=True)
class Config:
    n: int


@dataclasses.dataclass
class Result:
    a: np.ndarray
    b: tuple
    name: str = "x"


def make(config: Config) -> np.ndarray:
    return np.zeros(config.n, np.uint8)


class Source:
    key = "src"


def stage(src: Source, config: Config) -> np.ndarray:
    return make(config)


def test_nbytes_counts_arrays_in_dataclasses_tuples_and_dicts():
    r = Result(np.zeros(10, np.float32), (np.zeros(3, np.uint8), {"k": np.zeros(2, np.int64)}))
    assert nbytes(r) == 40 + 3 + 16
    assert nbytes("text") == 0 and nbytes(None) == 0


def test_a_byte_budget_drops_the_oldest_results_first_and_keeps_the_newest():
    memo = Memo(max_entries=100, max_bytes=2500)
    src = Source()
    for n in (1000, 1001, 1002):
        memo.run(stage, src, Config(n))
    assert len(memo) == 2 and memo.nbytes == 1001 + 1002  # the first went
    misses = memo.misses
    memo.run(stage, src, Config(1002))
    assert memo.misses == misses  # the newest is still there
    memo.run(stage, src, Config(1000))
    assert memo.misses == misses + 1  # the oldest was computed again
    big = memo.run(stage, src, Config(10_000))  # over the whole budget alone: kept, alone
    assert len(memo) == 1 and memo.nbytes == big.nbytes
    memo.clear()
    assert memo.nbytes == 0 and len(memo) == 0


def test_a_negative_budget_is_refused():
    with pytest.raises(ValueError, match="max_bytes"):
        Memo(max_bytes=-1)


def test_after_a_mark_the_current_work_is_never_evicted_so_its_keys_stay_valid():
    memo = Memo(max_entries=100, max_bytes=1500)
    src = Source()
    memo.run(stage, src, Config(1000))  # before the mark: may go
    memo.mark()
    a = memo.run(stage, src, Config(1001))  # evicts the old one, stays itself
    b = memo.run(stage, src, Config(1002))  # over the budget, but this unit's: kept
    assert len(memo) == 2 and memo.nbytes == 2003
    assert memo.key(a) != memo.key(b)  # both can still be named as inputs
    memo.mark()  # the next unit: the old ones may go again
    memo.run(stage, src, Config(1003))
    assert len(memo) == 1 and memo.nbytes == 1003
