"""ORSE (paper section 3) on known systems: exact data, noisy data, over-parameterisation."""

import numpy as np
import pytest
from test_ident_support import DT, PAIRS, nearest, plant, response, varying_square

from ident.errors import DataError, OrderError
from ident.modal import modal_form
from ident.orse import orse, orse_sweep, singular_values


@pytest.fixture(scope="module")
def exact():
    a, b, c, d, lam = plant()
    u = varying_square(1500, seed=1)
    return u, response(a, b, c, d, u), lam


@pytest.fixture(scope="module")
def noisy():
    a, b, c, d, lam = plant()
    u = varying_square(1500, seed=1)
    y = response(a, b, c, d, u)
    rng = np.random.default_rng(11)
    return u, y + 0.01 * y.std(axis=0) * rng.standard_normal(y.shape), lam


def test_noise_free_data_give_the_true_eigenvalues(exact):
    u, y, lam = exact
    res = orse(u, y, 10)
    assert res.block_rows == 50  # the paper's q = 5n
    assert nearest(np.linalg.eigvals(res.A), lam).max() < 1e-6
    # B by least squares: the model reproduces the data
    assert np.abs(res.y_hat - y).max() < 1e-6 * np.abs(y).max()
    # the singular values drop by many decades after the true order
    sv = res.singular_values
    assert sv[9] / sv[10] > 1e6


def test_one_percent_noise_bending_modes_within_tolerance(noisy):
    u, y, lam = noisy
    res = orse(u, y, 10)
    mf = modal_form(res.A, res.B, res.C, res.D, DT)
    pairs = [m for m in mf.modes if m.is_pair]
    for f_true, z_true in PAIRS[1:]:  # the bending modes
        best = min(pairs, key=lambda m: abs(m.freq_hz - f_true))
        assert abs(best.freq_hz - f_true) / f_true < 0.005
        assert abs(best.zeta - z_true) / z_true < 0.30
    resid = np.sqrt(np.mean((y - res.y_hat) ** 2, axis=0)) / y.std(axis=0)
    assert np.all(resid < 0.03)  # about the noise level


def test_over_parameterised_fit_contains_the_true_modes(exact, noisy):
    u, y, lam = exact
    res = orse(u, y, 16)
    assert res.A.shape == (16, 16)
    assert nearest(np.linalg.eigvals(res.A), lam).max() < 1e-5
    u, y, lam = noisy
    mf = modal_form(*(lambda r: (r.A, r.B, r.C, r.D))(orse(u, y, 16)), DT)
    freqs = np.array([m.freq_hz for m in mf.modes if m.is_pair])
    for f_true, _ in PAIRS[1:]:
        assert np.min(np.abs(freqs - f_true)) / f_true < 0.005


def test_sweep_equals_individual_fits(noisy):
    u, y, _ = noisy
    orders = [8, 10, 12]
    for q in ("5n", 60, None):  # None: one q = 5 max(n) = 60 for all
        rows = orse_sweep(u, y, orders, q)
        for n, row in zip(orders, rows, strict=True):
            single = orse(u, y, n, 60 if q is None else None if q == "5n" else q)
            assert row.order == n and row.block_rows == single.block_rows
            assert np.allclose(np.sort_complex(np.linalg.eigvals(row.A)),
                               np.sort_complex(np.linalg.eigvals(single.A)), atol=1e-10)
            assert np.allclose(row.y_hat, single.y_hat, atol=1e-9 * np.abs(y).max())
            assert np.allclose(row.singular_values, single.singular_values, rtol=1e-10)


def test_initial_state_and_direct_term_estimates():
    a, b, c, _, lam = plant()
    d = np.array([[0.2], [0.0], [-0.1], [0.05]])
    u = varying_square(1200, seed=5)
    x0 = np.linspace(-1, 1, 10)
    y = response(a, b, c, d, u, x0)
    res = orse(u, y, 10, estimate_d=True, estimate_x0=True)
    assert np.allclose(res.D, d, atol=1e-6)
    assert np.abs(res.y_hat - y).max() < 1e-5 * np.abs(y).max()
    plain = orse(u, y, 10)  # without x0 and D the fit is visibly worse
    assert np.abs(plain.y_hat - y).max() > 100 * np.abs(res.y_hat - y).max()


def test_general_sizes_two_inputs_three_outputs():
    rng = np.random.default_rng(4)
    a = np.diag([0.95, 0.5, -0.3])
    a[:2, :2] = [[0.9, -0.3], [0.3, 0.9]]
    b, c = rng.standard_normal((3, 2)), rng.standard_normal((3, 3))
    u = rng.standard_normal((600, 2))
    y = response(a, b, c, np.zeros((3, 2)), u)
    res = orse(u, y, 3, 8)
    assert res.B.shape == (3, 2) and res.C.shape == (3, 3)
    assert nearest(np.linalg.eigvals(res.A), np.linalg.eigvals(a)).max() < 1e-8
    assert np.abs(res.y_hat - y).max() < 1e-8 * np.abs(y).max()


def test_singular_values_count_and_order(exact):
    u, y, _ = exact
    sv = singular_values(u, y, 30)
    assert sv.shape == (120,) and np.all(np.diff(sv) <= 1e-9 * sv[0])
    assert np.allclose(singular_values(u, y, 30, count=12), sv[:12], rtol=1e-9)


@pytest.mark.parametrize("order, q, error", [
    (0, 5, OrderError), (10, 10, OrderError), (10, 8, OrderError), (2.5, 10, OrderError),
])
def test_impossible_orders(exact, order, q, error):
    u, y, _ = exact
    with pytest.raises(error):
        orse(u, y, order, q)


def test_bad_data(exact):
    u, y, _ = exact
    with pytest.raises(DataError, match="at least"):
        orse(u[240:340], y[240:340], 10, 50)
    with pytest.raises(DataError, match="constant"):
        orse(np.full_like(u, 1.5), y, 4)
    with pytest.raises(DataError, match="constant"):
        orse(np.zeros_like(u), y, 4)
    bad = y.copy()
    bad[7, 2] = np.nan
    with pytest.raises(DataError, match="output 3 is not finite"):
        orse(u, bad, 4)
    with pytest.raises(DataError, match="samples"):
        orse(u[:-1], y, 4)


@pytest.mark.parametrize("size, count, vectors", [
    (400, 50, 20), (400, 50, 0), (60, 50, 7), (3, 5, 2), (1, 4, 1), (30, 30, 30), (30, 10, None),
])
def test_leading_eig_with_fewer_vectors_than_values_equals_eigh(size, count, vectors):
    """The tridiagonal path (values of all, vectors of a few) against scipy's eigh."""
    import scipy.linalg

    from ident.orse import leading_eig

    rng = np.random.default_rng(size + count)
    q, _ = np.linalg.qr(rng.standard_normal((size, size)))
    # a few separated eigenvalues over a cluster of small ones, as R has
    spectrum = np.concatenate([np.logspace(3, 0, min(20, size)), 1e-6 * rng.random(size)])
    r = (q * spectrum[:size]) @ q.T
    r = 0.5 * (r + r.T)
    values, vecs = leading_eig(r, count, vectors)
    w, v = scipy.linalg.eigh(r)
    k = min(count, size)
    want_vectors = k if vectors is None else vectors
    assert values.shape == (k,) and vecs.shape == (size, want_vectors)
    assert np.allclose(values, np.clip(w[::-1][:k], 0, None), rtol=0, atol=1e-12 * w.max())
    for j in range(want_vectors):  # the same vectors up to sign, largest entry positive
        ref = v[:, -1 - j] * np.sign(v[np.argmax(np.abs(v[:, -1 - j])), -1 - j])
        assert np.allclose(vecs[:, j], ref, atol=1e-9)
        assert vecs[np.argmax(np.abs(vecs[:, j])), j] > 0
