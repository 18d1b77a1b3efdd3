"""MRM (26), MSV (22), Hankel singular values and rank-based mode selection (Tables 5, 7)."""

import numpy as np
import pytest
import scipy.linalg
from test_ident_support import DT, plant, response, varying_square

from ident.errors import OrderError
from ident.modal import ModalForm, Mode, freq_damping, modal_form
from ident.ranking import hankel_singular_values, mrm, msv, ranks
from ident.reduce import reduce_modes, select_by_rank

# the paper's Table 5 (13th-order model of data set 2) and Table 7 (19th order)
TABLE5 = {"f": [22.39, 18.30, 9.623, 8.120, 0.3578, 3.121],
          "zeta": [0.0477, 0.0244, 0.0174, 0.0784, 0.7881, 0.1390],
          "mrm": [0.2085, 0.0848, 0.0760, 0.4110, 0.4822, 0.1789, 0.3593],
          "mrm_rank": [4, 6, 7, 2, 1, 5, 3],
          "msv": [1.1269, 0.9515, 1.2110, 1.1515, 0.5293, 0.5597, 1.3696],
          "msv_rank": [4, 5, 2, 3, 7, 6, 1]}
TABLE7 = {"f": [46.66, 22.97, 21.38, 17.44, 10.62, 8.917, 6.974, 0.424, 2.5480],
          "zeta": [0.0232, 0.0156, 0.0483, 0.0130, 0.0287, 0.0289, 0.1201, 0.8407, 0.1978],
          "mrm": [0.0880, 0.0316, 0.1468, 0.0076, 0.1134, 0.1725, 0.3041, 0.5053, 0.1648, 0.4321],
          "msv": [1.1328, 0.7920, 0.9688, 0.4042, 1.0399, 1.1668, 0.8602, 0.5420, 0.4594, 1.5018]}


def paper_modal(freqs, zetas, reals):
    """A modal form with the given pairs and real eigenvalues, labelled as the paper does."""
    lam, modes, k = [], [], 0
    for f, z in zip(freqs, zetas, strict=True):
        w = np.exp((-z + 1j * np.sqrt(1 - z * z)) * 2 * np.pi * f * DT)
        lam += [w, np.conj(w)]
        modes.append(Mode(f"{k + 1}/{k + 2}", (k, k + 1), w, *freq_damping(w, DT)))
        k += 2
    for r in reals:
        lam.append(complex(r))
        modes.append(Mode(f"{k + 1}", (k,), complex(r), None, None))
        k += 1
    n = len(lam)
    return ModalForm(np.array(lam), np.ones((n, 1), complex), np.ones((1, n), complex),
                     np.zeros((1, 1)), DT, tuple(modes))


def test_ranks_reproduce_table_5():
    assert ranks(TABLE5["mrm"]).tolist() == TABLE5["mrm_rank"]
    assert ranks(TABLE5["msv"]).tolist() == TABLE5["msv_rank"]


def test_rank_selection_reproduces_tables_5_and_6():
    mf = paper_modal(TABLE5["f"], TABLE5["zeta"], [1.0])
    assert sorted(select_by_rank(mf, TABLE5["mrm"], 7)) == sorted(["1/2", "7/8", "9/10", "13"])
    assert sorted(select_by_rank(mf, TABLE5["msv"], 7)) == sorted(["1/2", "5/6", "7/8", "13"])


def test_rank_selection_reproduces_tables_7_and_8():
    mf = paper_modal(TABLE7["f"], TABLE7["zeta"], [1.0])
    assert mf.labels[-1] == "19"
    by_mrm = select_by_rank(mf, TABLE7["mrm"], 11)
    assert sorted(by_mrm) == sorted(["5/6", "11/12", "13/14", "15/16", "17/18", "19"])
    by_msv = select_by_rank(mf, TABLE7["msv"], 11)
    assert sorted(by_msv) == sorted(["1/2", "5/6", "9/10", "11/12", "13/14", "19"])


def test_greedy_selection_skips_a_pair_that_would_overshoot():
    mf = paper_modal([10.0, 5.0], [0.05, 0.05], [0.9])
    # ranks: 1/2 first (2 states), then 3/4 would make 4 > 3, so the real mode fills the order
    assert select_by_rank(mf, [3.0, 2.0, 1.0], 3) == ["1/2", "5"]
    for bad in (0, 6, 2.5):
        with pytest.raises(OrderError):
            select_by_rank(mf, [3.0, 2.0, 1.0], bad)


def test_mrm_is_the_largest_mean_absolute_modal_response():
    a, b, c, d, _ = plant()
    mf = modal_form(a, b, c, d, DT)
    u = varying_square(1200, seed=3)
    got = mrm(mf, u)
    for mode, value in zip(mf.modes, got, strict=True):
        ar, br, cr, dr = reduce_modes(mf, [mode.label]).to_real()
        alone = response(ar, br, cr, dr, u)  # the pair counted once: both members
        assert np.isclose(value, np.abs(alone).mean(axis=0).max(), rtol=1e-9)
    scale = np.array([1.0, 2.0, 3.0, 4.0])
    scaled = mrm(mf, u, output_scale=scale)
    assert np.all(scaled >= got) and np.all(scaled <= 4 * got + 1e-12)


def test_msv_is_eq_22():
    a, b, c, d, _ = plant()
    mf = modal_form(a, b, c, d, DT)
    got = msv(mf, 1500)
    for mode, value in zip(mf.modes, got, strict=True):
        i = mode.index[0]
        mag = abs(mf.lam[i])
        series = sum(mag ** t for t in range(1499))  # 1 + |l| + ... + |l|^(k-2)
        expected = np.sqrt(np.linalg.norm(mf.C[:, i]) * series * np.linalg.norm(mf.B[i]))
        assert np.isclose(value, expected, rtol=1e-9)
    # invariant to how the eigenvectors are scaled
    t = np.diag(np.arange(1.0, 11.0))
    other = modal_form(np.linalg.solve(t, a @ t), np.linalg.solve(t, b), c @ t, d, DT)
    assert np.allclose(msv(other, 1500), got) and np.allclose(mrm(other, varying_square(300)),
                                                              mrm(mf, varying_square(300)))
    # an unstable mode on a long record: no overflow
    unstable = paper_modal([5.0], [-0.01], [1.001])
    assert np.all(np.isfinite(msv(unstable, 1_000_000)))


def test_heavily_damped_mode_ranks_high_by_mrm_and_low_by_msv():
    """Table 5's observation: pair 9/10 (0.36 Hz, zeta 0.79) is first by MRM, seventh by MSV."""
    gains = [3.0, 3.0] + [1.0] * 8
    a, b, c, d, _ = plant(gains=gains)
    mf = modal_form(a, b, c, d, DT)
    slow = next(i for i, m in enumerate(mf.modes) if m.is_pair and m.zeta > 0.5)
    u = varying_square(1500, seed=1)
    by_mrm, by_msv = ranks(mrm(mf, u)), ranks(msv(mf, 1500))
    assert by_mrm[slow] == 1
    assert by_msv[slow] >= 4
    bending = [i for i, m in enumerate(mf.modes) if m.is_pair and m.zeta < 0.1]
    assert all(by_msv[i] < by_msv[slow] for i in bending)


def test_hankel_singular_values_of_the_stable_part():
    a, b, c, d, _ = plant()
    wc = scipy.linalg.solve_discrete_lyapunov(a, b @ b.T)
    wo = scipy.linalg.solve_discrete_lyapunov(a.T, c.T @ c)
    expected = np.sort(np.sqrt(np.linalg.eigvals(wc @ wo).real))[::-1]
    mf = modal_form(a, b, c, d, DT)
    assert np.allclose(hankel_singular_values(mf), expected, rtol=1e-6)
    # an unstable mode is left out
    big = np.zeros((11, 11))
    big[:10, :10], big[10, 10] = a, 1.0008
    unstable = modal_form(big, np.vstack([b, [[1.0]]]), np.hstack([c, np.ones((4, 1))]),
                          d, DT)
    assert np.allclose(hankel_singular_values(unstable), expected, rtol=1e-6)
