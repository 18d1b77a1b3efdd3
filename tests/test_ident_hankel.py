"""The fast Hankel products (lag sums + edge corrections) against the explicit matrices."""

import numpy as np
import pytest

import ident.hankel as hankel
from ident.hankel import block_hankel, hankel_products, hankel_products_direct, lag_sums


@pytest.mark.parametrize("k, q, m, r", [
    (40, 5, 2, 1), (13, 7, 3, 2), (7, 7, 1, 1), (500, 30, 4, 1), (100, 1, 2, 1),
    (31, 16, 2, 2), (1000, 100, 4, 1),
])
def test_fast_products_equal_direct_to_rounding(k, q, m, r):
    rng = np.random.default_rng(k + q)
    u = rng.standard_normal((k, r))
    y = rng.standard_normal((k, m)) + 3.0  # an offset makes the cancellations harder
    fast, slow = hankel_products(u, y, q), hankel_products_direct(u, y, q)
    assert fast.columns == slow.columns == k - q + 1
    scale = np.abs(slow.YY).max()
    for name in ("YY", "YU", "UU"):
        a, b = getattr(fast, name), getattr(slow, name)
        assert a.shape == b.shape
        assert np.abs(a - b).max() <= 1e-13 * scale, name


def test_chunked_lag_sums_equal_one_pass(monkeypatch):
    rng = np.random.default_rng(2)
    z = rng.standard_normal((1234, 3))
    whole = lag_sums(z, 11)
    monkeypatch.setattr(hankel, "CHUNK_SAMPLES", 50)
    chunked = lag_sums(z, 11)
    direct = np.array([z[: len(z) - lag].T @ z[lag:] for lag in range(11)])
    assert np.allclose(chunked, direct, rtol=0, atol=1e-11)
    assert np.allclose(whole, direct, rtol=0, atol=1e-11)


def test_shared_lag_sums_serve_smaller_block_rows():
    rng = np.random.default_rng(3)
    u, y = rng.standard_normal((300, 1)), rng.standard_normal((300, 4))
    lags = lag_sums(np.hstack([y, u]), 40)
    for q in (10, 25, 40):
        shared = hankel_products(u, y, q, lags=lags)
        assert np.allclose(shared.YY, hankel_products_direct(u, y, q).YY, atol=1e-11)


def test_block_hankel_is_eq_10():
    y = np.arange(12.0).reshape(6, 2)
    big = block_hankel(y, 3)
    assert big.shape == (6, 4)
    assert np.array_equal(big[:2], y[:4].T)
    assert np.array_equal(big[4:], y[2:6].T)


def test_block_rows_out_of_range():
    with pytest.raises(ValueError):
        hankel_products(np.ones((5, 1)), np.ones((5, 1)), 6)
