"""B, D and x0 from the record's statistics (ident.moments) against the QR solution.

The statistics path must give the same least-squares solution as forming the
regressors and factorising them by QR (``method="qr"``, the previous implementation),
on several plants, with and without a direct term and an initial state, and with the
record given in pieces of any size.
"""

from __future__ import annotations

import numpy as np
import pytest
from ident_plants import add_noise, modal_plant, random_input

import ident
from ident import moments as mom
from ident.lstsq import solve_input_matrix
from ident.simulate import first_order

PLANTS = {
    "two pairs, 1 in 2 out": dict(pairs=[(3.0, 0.02), (11.0, 0.05)], reals=(), r=1, m=2),
    "pair and real, 2 in 3 out": dict(pairs=[(5.0, 0.03)], reals=(-4.0,), r=2, m=3),
    "slow real pole near 1": dict(pairs=[(2.0, 0.01), (7.0, 0.1)], reals=(-0.002,), r=1, m=2),
    "lightly damped, 1 in 4 out": dict(pairs=[(1.5, 0.002), (9.0, 0.01), (23.0, 0.02)],
                                       reals=(), r=1, m=4),
}


def _data(spec, n_samples=3000, seed=0, x0=False):
    plant = modal_plant(seed=seed, **spec)
    u = random_input(n_samples, plant.B.shape[1], seed=seed + 1)
    start = np.random.default_rng(seed).standard_normal(plant.order) if x0 else None
    y = add_noise(plant.simulate(u, start), 0.02, seed=seed + 2)
    return plant, u, y


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.mark.parametrize("lam", [0.7 + 0.2j, 0.999 + 0.01j, 0.3, -0.5, 1.0001, 0.99999])
@pytest.mark.parametrize("chunk", [64, 640, 10 ** 6])
def test_evaluate_equals_sums_of_the_signals(lam, chunk):
    rng = np.random.default_rng(3)
    u, y = rng.standard_normal((1001, 2)), rng.standard_normal((1001, 3))
    mo = mom.moments_from_chunks(mom.in_memory(u, y, chunk))
    v = mo.evaluate(np.array([lam]))[0]
    lay = mo.layout
    g = np.power(complex(lam), np.arange(1001))
    for s in range(2):
        h = first_order(lam, u[:, s])
        assert _rel(v[lay["ruu"]].reshape(2, 2)[s], h @ u) < 1e-12
        assert _rel(v[lay["ruy"]].reshape(2, 3)[s], h @ y) < 1e-12
        assert abs(v[lay["last"]][s] - h[-1]) <= 1e-12 * abs(h[-1])
    assert _rel(v[lay["u"]], g @ u) < 1e-12
    assert _rel(v[lay["y"]], g @ y) < 1e-12
    assert np.allclose(mo.uu, u.T @ u) and np.allclose(mo.uy, u.T @ y)
    assert np.allclose(mo.y_centred, ((y - y.mean(axis=0)) ** 2).sum(axis=0))


@pytest.mark.parametrize("name", sorted(PLANTS))
@pytest.mark.parametrize("estimate_d, estimate_x0", [(False, False), (True, False),
                                                     (False, True), (True, True)])
def test_statistics_solution_equals_the_qr_solution(name, estimate_d, estimate_x0):
    plant, u, y = _data(PLANTS[name], x0=estimate_x0)
    modal = ident.orse(u, y, plant.order, 5 * plant.order, estimate_d=estimate_d,
                       estimate_x0=estimate_x0).modal
    fast = solve_input_matrix(modal, u, y, estimate_d=estimate_d, estimate_x0=estimate_x0)
    slow = solve_input_matrix(modal, u, y, estimate_d=estimate_d, estimate_x0=estimate_x0,
                              method="qr")
    assert fast.method == "moments" and slow.method == "qr"
    assert _rel(fast.B, slow.B) < 1e-7
    assert _rel(fast.D, slow.D) < 1e-7 if estimate_d else np.all(fast.D == 0)
    if estimate_x0:
        assert _rel(fast.eta0, slow.eta0) < 1e-6
    assert _rel(fast.sse, slow.sse) < 1e-6  # eq (40) from the squared errors
    assert _rel(fast.y_hat, slow.y_hat) < 1e-7
    # the squared errors the statistics give are those of the simulated model
    assert _rel(fast.sse, ((y - fast.y_hat) ** 2).sum(axis=0)) < 1e-6


def test_fixed_direct_term_enters_the_target():
    plant, u, y = _data(PLANTS["pair and real, 2 in 3 out"])
    modal = ident.orse(u, y, plant.order, 5 * plant.order).modal
    rng = np.random.default_rng(5)
    with_d = type(modal)(**{**modal.__dict__, "D": rng.standard_normal((3, 2))})
    fast = solve_input_matrix(with_d, u, y)
    slow = solve_input_matrix(with_d, u, y, method="qr")
    assert _rel(fast.B, slow.B) < 1e-7 and _rel(fast.sse, slow.sse) < 1e-7


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_fit_prediction_errors_within_one_percent_of_qr(name):
    plant, u, y = _data(PLANTS[name], n_samples=4000, seed=4)
    res = ident.fit(u, y, plant.dt, plant.order, preprocess_options=ident.PreprocessOptions.off())
    qr = solve_input_matrix(res.orse.modal, u, y, method="qr")
    delta_qr = np.sqrt(qr.sse / (y * y).sum(axis=0))
    assert res.orse.input_fit.method == "moments"
    assert np.all(np.abs(res.delta - delta_qr) <= 0.01 * delta_qr)
    # and the lazily simulated validation agrees with the ratios from the statistics
    assert np.allclose(res.validation.delta, res.delta, rtol=1e-6)


def test_ill_conditioned_gram_falls_back_to_qr():
    plant, u, y = _data(PLANTS["two pairs, 1 in 2 out"])
    modal = ident.orse(u, y, plant.order, 20).modal
    # a duplicated pole makes two regressors identical: the Gram matrix is singular
    lam = modal.lam.copy()
    lam[2:4] = lam[0:2]
    twin = type(modal)(**{**modal.__dict__, "lam": lam})
    fit = solve_input_matrix(twin, u, y)
    assert fit.method == "qr" and np.all(np.isfinite(fit.y_hat))


@pytest.mark.parametrize("n", [1, 2, 7, 20, 60])
def test_gram_conditioning_decided_as_the_eigenvalues_decide(n):
    """The cheap test (a triangular inverse's bounds, eigenvalues only in between) accepts
    and rejects exactly as the eigenvalue ratio against ``MAX_GRAM_COND`` does."""
    import scipy.linalg

    from ident.lstsq import MAX_GRAM_COND, _well_conditioned

    rng = np.random.default_rng(n)
    for cond in np.geomspace(1.0, 1e14, 57):
        if abs(np.log10(cond / MAX_GRAM_COND)) < 0.01:
            continue  # within rounding of the threshold either answer is right
        q, _ = np.linalg.qr(rng.standard_normal((n, n)))
        ev = np.geomspace(1.0, 1.0 / cond, n) if n > 1 else np.ones(1)
        gram = (q * ev) @ q.T
        scale = 1.0 / np.sqrt(np.diag(gram))
        normed = gram * scale[:, None] * scale[None, :]
        normed = 0.5 * (normed + normed.T)
        exact = np.linalg.eigvalsh(normed)
        chol, info = scipy.linalg.lapack.dpotrf(normed, lower=0, clean=1)
        if info != 0:
            assert exact[0] <= exact[-1] / MAX_GRAM_COND
            continue
        assert _well_conditioned(normed, chol) == bool(exact[0] > exact[-1] / MAX_GRAM_COND)


def test_sweep_rows_equal_single_fits_and_need_no_simulation():
    plant, u, y = _data(PLANTS["lightly damped, 1 in 4 out"])
    rows = ident.sweep(u, y, plant.dt, [5, 6, 7], block_rows=35,
                       preprocess_options=ident.PreprocessOptions.off())
    for row in rows:
        assert "y_hat" not in row.orse.input_fit.__dict__  # nothing simulated yet
        single = ident.fit(u, y, plant.dt, row.order, 35,
                           preprocess_options=ident.PreprocessOptions.off())
        assert np.allclose(row.delta, single.delta, rtol=1e-9)


def test_sweep_rows_build_their_model_only_when_asked():
    """A sweep's table needs the ratios only: each row's model is built on first use, and
    is then the model of its modal form, with the row's provenance."""
    from ident.model_file import model_from_modal

    plant, u, y = _data(PLANTS["lightly damped, 1 in 4 out"])
    rows = ident.sweep(u, y, plant.dt, [5, 6], block_rows=35,
                       preprocess_options=ident.PreprocessOptions.off())
    for row in rows:
        assert "model" not in row.__dict__
        model = row.model
        assert row.model is model  # built once
        expected = model_from_modal(row.modal, model.inputs, model.outputs)
        for name in "ABCD":
            assert np.array_equal(getattr(model, name), getattr(expected, name))
        assert model.source["order"] == row.order and model.source["method"] == "orse"


@pytest.mark.parametrize("estimate_d, estimate_x0", [(False, False), (True, True)])
def test_several_models_solved_together_equal_each_solved_alone(estimate_d, estimate_x0):
    """One evaluation for every model's poles (a sweep) gives each model's own solution."""
    from ident.lstsq import solve_input_matrices

    plant, u, y = _data(PLANTS["slow real pole near 1"], x0=estimate_x0)
    modals = [ident.orse(u, y, n, 30).modal for n in (3, 4, 5, 6)]
    stats = mom.moments(u, y)
    together = solve_input_matrices(modals, u, y, estimate_d=estimate_d,
                                    estimate_x0=estimate_x0, stats=stats)
    assert len(together) == len(modals)
    for modal, joint in zip(modals, together, strict=True):
        alone = solve_input_matrix(modal, u, y, estimate_d=estimate_d, estimate_x0=estimate_x0,
                                   stats=stats)
        qr = solve_input_matrix(modal, u, y, estimate_d=estimate_d, estimate_x0=estimate_x0,
                                method="qr")
        assert joint.method == alone.method == "moments"
        assert _rel(joint.B, alone.B) < 1e-10 and _rel(joint.sse, alone.sse) < 1e-10
        assert _rel(joint.B, qr.B) < 1e-6 and _rel(joint.sse, qr.sse) < 1e-6
        if estimate_x0:
            assert _rel(joint.eta0, alone.eta0) < 1e-10


@pytest.mark.parametrize("n_samples, source", [(3000, "chunks"), (3008, "chunks"),
                                               (3000, "memory"), (64, "memory"),
                                               (5, "chunks")])
def test_near_unit_sums_batched_in_one_pass_equal_the_signals(n_samples, source):
    """The blocked direct sums (no Stein relation) against the atoms' signals, every kind,
    plain and conjugated, with and without a partial last block, read in pieces or held."""
    rng = np.random.default_rng(8)
    u, y = rng.standard_normal((n_samples, 2)), rng.standard_normal((n_samples, 1))
    u[:, 1] += 0.3  # a mean: the integrator-like atoms grow
    mo = (mom.moments_from_chunks(mom.in_memory(u, y, 640)) if source == "chunks"
          else mom.moments(u, y))
    atoms = [("h", 1.0 - 1e-9 + 0j, 0), ("h", 0.999 + 0.04j, 1), ("g", 0.99 + 0.0j, None),
             ("u", None, 1), ("h", 1.0 + 2e-9 + 0j, 1), ("h", np.exp(0.3j), 0),
             ("g", 0.9995 * np.exp(-0.2j), None)]
    requests = [(a, b, conj) for a in atoms for b in atoms for conj in (False, True)]
    batched = mo.direct_sums(requests)

    def signal(atom):
        kind, lam, s = atom
        if kind == "h":
            return first_order(lam, u[:, s])
        if kind == "g":
            return np.power(lam, np.arange(n_samples))
        return u[:, s]

    for (a, b, conj), value in zip(requests, batched, strict=True):
        other = np.conj(signal(b)) if conj else signal(b)
        expected = complex(np.sum(signal(a) * other))
        assert abs(value - expected) <= 1e-12 * max(abs(expected), 1.0)


@pytest.mark.parametrize("name", list(PLANTS))
def test_mode_energies_equal_the_simulated_responses(name):
    """Each mode's output energy from the statistics against its simulated response."""
    from ident.lstsq import mode_energies
    from ident.simulate import mode_responses

    plant, u, y = _data(PLANTS[name])
    modal = ident.orse(u, y, plant.order, 30).modal
    energies = mode_energies(modal, mom.moments(u, y))
    simulated = np.array([np.sum(resp ** 2, axis=0) for _, resp in mode_responses(modal, u)])
    assert energies.shape == simulated.shape == (len(modal.modes), y.shape[1])
    assert np.allclose(energies, simulated, rtol=1e-9, atol=1e-12 * simulated.max())


@pytest.mark.parametrize("name", list(PLANTS))
def test_mrm_top_equals_the_full_ranking(name):
    """The members' MRMs and the largest MRM equal the full ranking's, whichever modes
    are asked for (including none), with fewer modes simulated than there are."""
    from ident import ranking

    plant, u, y = _data(PLANTS[name])
    modal = ident.orse(u, y, plant.order + 2, 30).modal  # two spurious modes as well
    stats = mom.moments(u, y)
    full = ranking.mrm(modal, u)
    n_modes = len(modal.modes)
    for wanted in ([], [n_modes - 1], list(range(n_modes))[::2]):
        values, top = ranking.mrm_top(modal, u, wanted, stats)
        assert np.allclose(values, full[wanted], rtol=1e-12)
        assert np.isclose(top, full.max(), rtol=1e-12)


def test_mrm_top_simulates_a_growing_mode_and_stops_early():
    """An unstable mode's energy overflows: it is simulated, never skipped; a mode whose
    bound cannot beat the largest MRM is not simulated."""
    from ident import ranking
    from ident.modal import modal_form

    a = np.diag([0.5, 0.99, 1.002])
    modal = modal_form(a, np.ones((3, 1)), np.array([[1.0, 0.05, 1e-3]]), None, 0.01)
    u = random_input(4000, 1, seed=3)
    stats = mom.moments(u, np.zeros((4000, 1)))
    calls = []
    original = ranking._mode_mrm

    def counting(modal_, mode, u_, *bounds):
        calls.append(mode.label)
        return original(modal_, mode, u_, *bounds)

    ranking._mode_mrm = counting
    try:
        values, top = ranking.mrm_top(modal, u, [], stats)
    finally:
        ranking._mode_mrm = original
    full = ranking.mrm(modal, u)
    assert np.isclose(top, full.max(), rtol=1e-12)
    growing = next(m.label for m in modal.modes if m.abs > 1)
    assert growing in calls and len(calls) < len(modal.modes)


@pytest.mark.parametrize("n_blocks", [1, 7, 8, 9, mom.LOOP_BLOCKS, mom.LOOP_BLOCKS + 1, 64, 65,
                                      400, 1000])
@pytest.mark.parametrize("real", [False, True])
def test_block_recursion_equals_the_plain_recursion(n_blocks, real):
    """Looped, or grouped and carried up a level at a time, the block states equal the
    recursion ``H_{b+1} = step H_b + drive_b`` taken one block after the other (complex
    poles, and real poles in real arithmetic)."""
    rng = np.random.default_rng(n_blocks)
    step = np.array([0.999 * np.exp(0.3j), 0.5, 1.0 + 1e-9, -0.9 + 0.1j])
    drive = rng.standard_normal((4, n_blocks)) + 1j * rng.standard_normal((4, n_blocks))
    start = rng.standard_normal(4) + 0j
    if real:
        step, drive, start = np.array([0.999, 0.5, 1.0 + 1e-9, -0.9]), drive.real.copy(), start.real
    expected = np.empty_like(drive)
    h = start.copy()
    for b in range(n_blocks):
        expected[:, b] = h
        h = step * h + drive[:, b]
    got = mom._block_recursion(step, drive, start)
    assert got.shape == (4, n_blocks)
    assert got.dtype == (float if real else complex)
    assert np.allclose(got, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
