"""ident.reductions: per-channel reductions equal numpy's, on every layout."""

from __future__ import annotations

import numpy as np
import pytest

from ident.orse import as_signals
from ident.errors import DataError
from ident.reductions import column_mean, column_peak, column_range, column_sum


@pytest.mark.parametrize("k", [1, 255, 256, 257, 10_001])
@pytest.mark.parametrize("c", [1, 4])
def test_equal_numpy_reductions(k, c):
    x = np.random.default_rng(k + c).standard_normal((k, c)) * 10.0
    low, high = column_range(x)
    assert np.array_equal(low, x.min(axis=0)) and np.array_equal(high, x.max(axis=0))
    assert np.array_equal(column_peak(x), np.abs(x).max(axis=0))
    assert np.allclose(column_sum(x), x.sum(axis=0), rtol=1e-12, atol=1e-9)
    assert np.allclose(column_mean(x), x.mean(axis=0), rtol=1e-12, atol=1e-12)


def test_non_contiguous_and_nan():
    x = np.random.default_rng(0).standard_normal((5000, 6))
    view = x[:, ::2]  # not C-contiguous
    low, high = column_range(view)
    assert np.array_equal(low, view.min(axis=0)) and np.array_equal(high, view.max(axis=0))
    x[4321, 3] = np.nan
    low, high = column_range(x)
    assert np.isnan(low[3]) and np.isnan(high[3]) and np.all(np.isfinite(low[[0, 1, 2, 4, 5]]))


def test_input_checks_still_name_the_sample():
    u = np.random.default_rng(1).standard_normal((3000, 1))
    y = np.random.default_rng(2).standard_normal((3000, 2))
    y[2345, 1] = np.inf
    with pytest.raises(DataError, match="output 2 is not finite .* at sample 2345"):
        as_signals(u, y)
    y[2345, 1] = 1e200
    with pytest.raises(DataError, match="output 2 reaches 1e\\+200"):
        as_signals(u, y)
    y[2345, 1] = 0.0
    with pytest.raises(DataError, match="input 1 is constant"):
        as_signals(np.full((3000, 1), 0.5), y)
    with pytest.raises(DataError, match="every output is zero"):
        as_signals(u, np.zeros((3000, 2)))
    y[:, 0] = 3.0
    with pytest.raises(DataError, match="output 1 is constant"):
        as_signals(u, y)
