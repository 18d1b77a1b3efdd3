"""The fast Hankel products (lag sums + edge corrections) against the explicit matrices,
and the lag sums by both methods (dense block products, block cross-spectra) against
the explicit sums."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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


# --- the two lag-sum methods: dense block products and block cross-spectra (FFT) ---

def _explicit_lags(z, q):
    return np.array([z[: max(len(z) - lag, 0)].T @ z[lag:] for lag in range(q)])


@pytest.mark.parametrize("method", ["gemm", "fft"])
@pytest.mark.parametrize("k, q, p", [
    (1, 1, 1), (5, 9, 2), (127, 128, 3), (128, 129, 1), (129, 130, 2), (1000, 100, 5),
    (3000, 257, 2), (5000, 40, 4), (40_000, 100, 5),
])
def test_both_methods_equal_the_explicit_lag_sums(method, k, q, p):
    """Finite-record sums: no wrap-around at the record's end, lags beyond K are zero."""
    rng = np.random.default_rng(k + 7 * q + p)
    z = rng.standard_normal((k, p)) + 2.0  # an offset makes the cancellations harder
    got = lag_sums(z, q, method=method)
    want = _explicit_lags(z, q)
    assert got.shape == (q, p, p)
    assert np.abs(got - want).max() <= 1e-14 * (z * z).sum()


def test_fft_lag_sums_agree_with_the_dense_products_at_the_crossover():
    """Either side of where :func:`lag_method` switches, the two agree to rounding."""
    rng = np.random.default_rng(5)
    z = rng.standard_normal((30_000, 5)) * [1.0, 3.0, 0.1, 10.0, 1.0]
    crossover = (hankel.FFT_PER_SIGNAL * 5 + hankel.FFT_FIXED) // 25
    below, above = crossover, crossover + 1
    assert hankel.lag_method(len(z), below, 5) == "gemm"
    assert hankel.lag_method(len(z), above, 5) == "fft"
    for q in (below, above):
        dense, spectral = lag_sums(z, q, method="gemm"), lag_sums(z, q, method="fft")
        assert np.abs(dense - spectral).max() <= 1e-14 * (z * z).sum()
        assert np.array_equal(lag_sums(z, q), dense if q == below else spectral)


def test_lag_method_keeps_dense_products_for_short_records_and_few_lags():
    assert hankel.lag_method(300_000, 100, 5) == "fft"
    assert hankel.lag_method(300_000, 10, 5) == "gemm"
    assert hankel.lag_method(300_000, 100, 1) == "gemm"
    assert hankel.lag_method(hankel.FFT_MIN_SAMPLES - 1, 400, 5) == "gemm"
    with pytest.raises(ValueError, match="method"):
        lag_sums(np.ones((10, 1)), 2, method="fast")


def test_fft_lag_sums_in_small_chunks_equal_one_pass(monkeypatch):
    """Chunks of one block each (and a record ending mid-block) change nothing."""
    rng = np.random.default_rng(6)
    z = rng.standard_normal((2345, 3))
    whole = lag_sums(z, 50, method="fft")
    monkeypatch.setattr(hankel, "FFT_CHUNK_SAMPLES", 1)
    chunked = lag_sums(z, 50, method="fft")
    assert np.abs(chunked - whole).max() <= 1e-13 * (z * z).sum()
    assert np.abs(chunked - _explicit_lags(z, 50)).max() <= 1e-14 * (z * z).sum()


@settings(max_examples=60, deadline=None)
@given(k=st.integers(1, 700), q=st.integers(1, 300), p=st.integers(1, 4),
       seed=st.integers(0, 2**16), offset=st.floats(-5, 5))
def test_lag_sums_property_both_methods(k, q, p, seed, offset):
    """Random sizes, including ``q > K`` and records shorter than one FFT block."""
    z = np.random.default_rng(seed).standard_normal((k, p)) + offset
    want = _explicit_lags(z, q)
    scale = max((z * z).sum(), 1e-300)
    for method in ("gemm", "fft"):
        got = lag_sums(z, q, method=method)
        assert np.abs(got - want).max() <= 1e-14 * scale, method
        side_by_side = lag_sums((z[:, : p // 2], z[:, p // 2:]), q, method=method)
        assert np.abs(side_by_side - want).max() <= 1e-14 * scale, method


def test_hankel_products_through_the_fft_method_equal_direct():
    """The full product assembly on FFT lag sums (the path long records take)."""
    rng = np.random.default_rng(8)
    u = rng.standard_normal((3000, 1))
    y = rng.standard_normal((3000, 4)) + 3.0
    z = np.hstack([y, u])
    fast = hankel_products(u, y, 60, lags=lag_sums(z, 60, method="fft"))
    slow = hankel_products_direct(u, y, 60)
    scale = np.abs(slow.YY).max()
    for name in ("YY", "YU", "UU"):
        assert np.abs(getattr(fast, name) - getattr(slow, name)).max() <= 1e-13 * scale, name


def test_signals_side_by_side_equal_their_stack(monkeypatch):
    """``lag_sums((y, u))`` is ``lag_sums([y, u])``, in chunks of a few blocks too."""
    rng = np.random.default_rng(9)
    y, u = rng.standard_normal((5000, 4)), rng.standard_normal((5000, 1))
    z = np.hstack([y, u])
    monkeypatch.setattr(hankel, "FFT_CHUNK_SAMPLES", 300)
    for method in ("gemm", "fft"):
        assert np.allclose(lag_sums((y, u), 100, method=method),
                           lag_sums(z, 100, method=method), rtol=0, atol=1e-15 * (z * z).sum())
    with pytest.raises(ValueError, match="one length"):
        lag_sums((y, u[:-1]), 10)


def test_fft_rounding_is_relative_to_each_pair_of_channels():
    """Channels of very different sizes: each pair's sums keep their own precision (the
    transforms are per channel, so a large channel's rounding does not leak into a small
    one's sums)."""
    rng = np.random.default_rng(11)
    z = rng.standard_normal((20_000, 3)) * [1e-6, 1.0, 1e6] + [0.0, 5.0, 0.0]
    spectral = lag_sums(z, 120, method="fft")
    want = _explicit_lags(z, 120)
    energy = (z * z).sum(axis=0)
    pair_scale = np.sqrt(np.outer(energy, energy))
    assert np.all(np.abs(spectral - want) <= 1e-14 * pair_scale)
