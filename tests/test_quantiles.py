"""modar.quantiles: NumPy's percentiles, exactly, from a partition of a bracket."""

from __future__ import annotations

import numpy as np
import pytest

import modar.quantiles as quantiles
from modar.quantiles import SAMPLED_ABOVE, percentiles

QS = (0.0, 1.0, 37.5, 50.0, 99.0, 100.0)


@pytest.mark.parametrize("n", [1, 2, 7, 1000, SAMPLED_ABOVE + 1, 1_000_003])
@pytest.mark.parametrize("kind", ["normal", "ties", "sorted", "half constant"])
def test_the_percentiles_are_numpys(n: int, kind: str) -> None:
    rng = np.random.default_rng(n)
    v = {
        "normal": lambda: rng.normal(300.0, 40.0, n),
        "ties": lambda: rng.integers(0, 5, n).astype(float),
        "sorted": lambda: np.sort(rng.uniform(0.0, 1.0, n)),
        "half constant": lambda: np.concatenate(
            [np.full(n // 2, 7.0), rng.exponential(1.0, n - n // 2)]
        ),
    }[kind]().astype(np.float32)
    got = percentiles(v.copy(), QS)
    np.testing.assert_allclose(got, np.percentile(v, QS), rtol=1e-6, atol=1e-6)


def test_a_sample_unlike_the_array_falls_back_to_the_whole_partition(monkeypatch) -> None:
    n = 1 << 20
    step = n // quantiles._SAMPLE  # the sample reads every step-th value: all zeros here
    v = np.random.default_rng(0).uniform(100.0, 200.0, n).astype(np.float32)
    v[::step] = 0.0
    calls = []
    original = quantiles._by_brackets
    monkeypatch.setattr(
        quantiles, "_by_brackets", lambda *a: calls.append(original(*a)) or calls[-1]
    )
    got = percentiles(v.copy(), (1.0, 99.0))
    assert calls == [None]  # the bracket missed
    np.testing.assert_allclose(got, np.percentile(v, [1.0, 99.0]), rtol=1e-6)


def test_no_values_is_an_error() -> None:
    with pytest.raises(ValueError, match="no values"):
        percentiles(np.array([], np.float32), (50.0,))
