"""modar.lut: one lookup, by OpenCV's LUT or NumPy's take, with the same floats."""

from __future__ import annotations

import numpy as np

from modar.lut import LUT_SIZE, lookup, lut_tables


def test_an_8_bit_lookup_reads_what_take_reads() -> None:
    rng = np.random.default_rng(0)
    column = rng.normal(size=40).astype(np.float32)
    (table,) = lut_tables([column], fill=np.nan)
    assert table.size == LUT_SIZE and np.isnan(table[40:]).all()
    ids = rng.integers(0, 40, (33, 17)).astype(np.uint8)
    by_lut = lookup(ids, table)
    np.testing.assert_array_equal(by_lut, np.take(column, ids))
    np.testing.assert_array_equal(lookup(ids.astype(np.int32), table), by_lut)  # take


def test_a_table_past_256_entries_keeps_its_length_and_takes() -> None:
    a, b = np.arange(300, dtype=np.float32), np.arange(5, dtype=np.float32)
    ta, tb = lut_tables([a, b], fill=-1.0)
    assert ta.size == tb.size == 300 and tb[5] == -1.0
    ids = np.array([[0, 299], [150, 7]], np.int64)
    np.testing.assert_array_equal(lookup(ids, ta), a[ids])
