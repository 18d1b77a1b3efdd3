"""Modes you can trust (issue 16): uncertainty, measured frequency response, innovation form.

Automatic picking on the simulated rig's own recording is in test_ident_rig_picking.py;
the clustering on the hidden-truth plants in test_ident_auto.py and
test_ident_stability_diagram.py.
"""

import json
import math

import numpy as np
import pytest
import scipy.signal
from ident_plants import add_noise, modal_plant, random_input

import ident
from ident.cli import main
from ident.errors import DataError, ModelFileError, OrderError
from ident.frf import h1_estimate
from ident.innovation import innovation_model, predict
from ident.modal import freq_damping
from ident.model_file import Model, load_model, save_model
from ident.orse import orse
from ident.pem import refine_for_prediction
from ident.uncertainty import segment_spread
from ident.validate import fit_percent
from ident.workflow import validate_model

OFF = ident.PreprocessOptions.off()
PNG = b"\x89PNG\r\n\x1a\n"
#: the bending modes of the coverage plant (f Hz, zeta)
BENDING = [(3.0, 0.03), (11.0, 0.02), (27.0, 0.01)]


def run_json(capsys, argv):
    capsys.readouterr()
    assert main([str(a) for a in argv]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    return json.loads(out)


# ---- uncertainty -------------------------------------------------------------------------


def true_freq_damping(f, z, dt):
    lam = np.exp((-z + 1j * np.sqrt(1 - z * z)) * 2 * np.pi * f * dt)
    return freq_damping(lam, dt)


def coverage(seeds):
    """Share of (seed, bending mode) cases whose true f (and zeta) lie within 3 sd, and the
    normalised errors ``(estimate - truth) / sd`` of both."""
    hits_f, hits_z, norm_f, norm_z = [], [], [], []
    for seed in seeds:
        p = modal_plant(BENDING, reals=[-20.0], r=1, m=3, rate=100.0, seed=seed)
        u = random_input(6000, 1, seed=seed + 100)
        y = add_noise(p.simulate(u), 0.05, seed=seed + 200)
        res = ident.fit(u, y, p.dt, 7, preprocess_options=OFF, uncertainty=True)
        assert res.spread is not None
        for f, z in BENDING:
            mode = min((m for m in res.modal.modes if m.is_pair),
                       key=lambda m: abs(m.freq_hz - f))
            s = res.spread[mode.label]
            assert s.segments == 8 and s.found == 8
            assert 0 < s.freq_std < 0.01 * f and 0 < s.zeta_std < 0.5 * z
            ft, zt = true_freq_damping(f, z, p.dt)
            hits_f.append(abs(mode.freq_hz - ft) <= 3 * s.freq_std)
            hits_z.append(abs(mode.zeta - zt) <= 3 * s.zeta_std)
            norm_f.append((mode.freq_hz - ft) / s.freq_std)
            norm_z.append((mode.zeta - zt) / s.zeta_std)
    return float(np.mean(hits_f)), float(np.mean(hits_z)), np.array(norm_f), np.array(norm_z)


def honest(norm, n_segments=8):
    """The standard deviation is neither inflated nor too small: the normalised errors
    spread like a t distribution with ``S - 1`` degrees of freedom (batch means of ``S``
    segments): about 2/3 within one sd, RMS about ``sqrt((S - 1) / (S - 3))`` (1.18)."""
    within_one = float(np.mean(np.abs(norm) <= 1))
    rms = float(np.sqrt(np.mean(norm ** 2)))
    target = math.sqrt((n_segments - 1) / (n_segments - 3))
    return within_one, rms, target


def test_true_frequencies_lie_within_three_sigma():
    f_cov, z_cov, nf, nz = coverage(range(8))  # 24 cases: at most one outside 3 sigma
    assert f_cov >= 0.95
    assert z_cov >= 0.9
    for norm in (nf, nz):  # an inflated sd would put nearly every case within one sd
        within_one, rms, target = honest(norm)
        assert 0.4 <= within_one <= 0.9 and 0.6 * target <= rms <= 1.6 * target


@pytest.mark.slow
def test_true_frequencies_lie_within_three_sigma_many_seeds():
    f_cov, z_cov, nf, nz = coverage(range(100, 160))  # 180 cases
    assert f_cov >= 0.95
    assert z_cov >= 0.9
    # measured: 67 % (frequency) and 68 % (damping) within one sd, RMS 1.20 and 1.04
    for norm in (nf, nz):
        within_one, rms, target = honest(norm)
        assert 0.55 <= within_one <= 0.8 and 0.75 * target <= rms <= 1.3 * target
        assert abs(norm.mean()) < 3 * norm.std() / math.sqrt(len(norm))  # no bias


def test_segments_spread_shrinks_with_the_noise():
    p = modal_plant(BENDING, r=1, m=2, rate=100.0, seed=1)
    u = random_input(6000, 1, seed=2)
    y = p.simulate(u)
    spreads = []
    for noise in (0.01, 0.1):
        yn = add_noise(y, noise, seed=3)
        res = ident.fit(u, yn, p.dt, 6, preprocess_options=OFF)
        spreads.append(segment_spread(res.modal, u, yn, 6, res.block_rows))
    for label in spreads[0]:
        assert spreads[0][label].freq_std < spreads[1][label].freq_std
    # too short for segments: no spread, no error
    short = ident.fit(u[:250], y[:250], p.dt, 6, preprocess_options=OFF, uncertainty=True)
    assert all(s.freq_std is None and s.segments == 0 for s in short.spread.values())


def test_fit_and_modes_tables_and_json_carry_the_spread(capsys, tmp_path):
    p = modal_plant(BENDING, reals=[-20.0], r=1, m=3, rate=100.0, seed=4)
    u = random_input(6000, 1, seed=5)
    y = add_noise(p.simulate(u), 0.05, seed=6)
    data = tmp_path / "d.npz"
    np.savez(data, u=u, y=y, dt=p.dt)
    model = tmp_path / "m.json"
    obj = run_json(capsys, ["fit", data, "--order", 7, "--out", model, "--json"])
    pairs = [m for m in obj["modes"] if m["freq_hz"] is not None]
    assert len(pairs) == 3 and all(m["freq_std"] > 0 and m["zeta_std"] > 0 for m in pairs)
    assert all(m["freq_std"] is None for m in obj["modes"] if m["freq_hz"] is None)
    assert obj["innovation"]["predictor_radius"] < 1
    assert len(obj["innovation"]["covariance"]) == 3
    modes = run_json(capsys, ["modes", model, "--data", data, "--json"])["modes"]
    for row, fitted in zip(modes, obj["modes"], strict=True):
        assert row["label"] == fitted["label"]
        if row["freq_hz"] is not None:  # the same segments, the same spread
            assert row["freq_std"] == pytest.approx(fitted["freq_std"], rel=1e-6)
    assert main(["fit", str(data), "--order", "7"]) == 0
    text = capsys.readouterr().out
    assert "sd f" in text and "from 8 independent data segments" in text
    assert main(["modes", str(model), "--data", str(data), "--no-uncertainty", "--json"]) == 0
    assert all(r["freq_std"] is None for r in json.loads(capsys.readouterr().out)["modes"])


# ---- measured frequency response -----------------------------------------------------------


@pytest.mark.parametrize("r", [1, 2])
def test_h1_matches_the_exact_response_of_a_known_plant(r):
    p = modal_plant([(4.0, 0.08), (15.0, 0.06)], reals=[-30.0], r=r, m=2, rate=100.0, seed=7)
    rng = np.random.default_rng(8)
    u = rng.standard_normal((2 ** 16, r))
    y = p.simulate(u)
    est = h1_estimate(u, y, p.dt, 1024)
    w = 2 * np.pi * est.freqs_hz * p.dt
    assert est.H.shape == (len(w), 2, r) and est.segment == 1024 and est.averages == 127
    for j in range(r):
        exact = np.stack([scipy.signal.dfreqresp(scipy.signal.dlti(
            p.A, p.B[:, [j]], p.C[[i]], p.D[[i]][:, [j]], dt=p.dt), w)[1] for i in range(2)],
            axis=1)  # (F, m), scipy's SISO responses
        band = (est.freqs_hz > 0.5) & (est.freqs_hz < 40)
        err = np.abs(est.H[band, :, j] - exact[band]) / np.abs(exact[band])
        assert np.median(err) < 0.01 and np.quantile(err, 0.95) < 0.05
        if r == 1:  # one input explains the outputs exactly
            assert np.median(est.coherence[band, :, j]) > 0.999
            assert np.quantile(est.coherence[band, :, j], 0.02) > 0.95


def test_coherence_drops_with_output_noise():
    p = modal_plant([(4.0, 0.05)], r=1, m=1, rate=100.0, seed=1)
    u = np.random.default_rng(2).standard_normal((8192, 1))
    y = p.simulate(u)
    clean = h1_estimate(u, y, p.dt).coherence[1:, 0, 0]
    noisy = h1_estimate(u, add_noise(y, 1.0, seed=3), p.dt).coherence[1:, 0, 0]
    assert np.median(noisy) < 0.8 < np.median(clean)


def test_frf_and_bode_with_data_on_the_command_line(capsys, tmp_path):
    p = modal_plant([(4.0, 0.08), (15.0, 0.06)], r=1, m=2, rate=100.0, seed=7)
    u = random_input(8192, 1, seed=9, hold=1)
    y = p.simulate(u)
    data = tmp_path / "d.npz"
    np.savez(data, u=u, y=y, dt=p.dt)
    png = tmp_path / "frf.png"
    obj = run_json(capsys, ["frf", data, "--segment", 512, "--plot", png, "--json"])
    assert png.read_bytes().startswith(PNG)
    assert obj["segment"] == 512 and len(obj["freqs_hz"]) == 257
    assert obj["resolution_hz"] == pytest.approx(100.0 / 512)
    assert [(q["input"], q["output"]) for q in obj["pairs"]] == [("u1", "y1"), ("u1", "y2")]
    assert set(obj["pairs"][0]) == {"input", "output", "magnitude_db", "phase_deg", "re", "im",
                                    "coherence"}
    model = tmp_path / "m.json"
    assert main(["fit", str(data), "--order", "4", "--out", str(model)]) == 0
    bode = tmp_path / "bode.png"
    assert main(["bode", str(model), "--data", str(data), "--plot", str(bode)]) == 0
    assert bode.read_bytes().startswith(PNG)
    capsys.readouterr()
    assert main(["frf", str(data), "--segment", "100000"]) == 2
    assert "longer than the data" in capsys.readouterr().err


# ---- innovation form and k-step prediction ------------------------------------------------


def plant_with_output_noise(seed, n=4000):
    p = modal_plant([(2.0, 0.05), (7.0, 0.03)], reals=[-5.0], r=1, m=2, rate=50.0, seed=seed)
    u = random_input(n, 1, seed=seed + 1)
    rng = np.random.default_rng(seed)
    y = p.simulate(u) + 0.2 * rng.standard_normal((n, 2)) * p.simulate(u).std(axis=0)
    return p, u, y


def nfoursid_one_step(u, y, half, order, q):
    """nfoursid's model and Kalman filter, the one-step predictions on the second half."""
    pd = pytest.importorskip("pandas")
    nf_mod = pytest.importorskip("nfoursid.nfoursid")
    kalman = pytest.importorskip("nfoursid.kalman")
    cols = [f"y{i}" for i in range(y.shape[1])]
    frame = pd.DataFrame({"u": u[:half, 0], **{c: y[:half, i] for i, c in enumerate(cols)}})
    nf = nf_mod.NFourSID(frame, output_columns=cols, input_columns=["u"], num_block_rows=q)
    nf.subspace_identification()
    ss, cov = nf.system_identification(rank=order)
    kf = kalman.Kalman(ss, cov)
    preds = []
    for t in range(half, len(u)):
        x = kf.x_predicteds[-1] if kf.x_predicteds else np.zeros((order, 1))
        preds.append((ss.c @ x + ss.d @ u[t].reshape(-1, 1)).ravel())
        kf.step(y[t].reshape(-1, 1), u[t].reshape(-1, 1))
    return np.array(preds)


def one_step_against_nfoursid(seed):
    p, u, y = plant_with_output_noise(seed)
    half = len(u) // 2
    res = ident.fit(u[:half], y[:half], p.dt, 5, preprocess_options=OFF, estimate_x0=True,
                    innovation=True)
    assert res.model.has_innovation and res.innovation.predictor_radius < 1
    ours, _ = validate_model(res.model, u[half:], y[half:], options=OFF, x0="estimate",
                             horizon=1)
    theirs = fit_percent(y[half:], nfoursid_one_step(u, y, half, 5, 20))
    return ours.fit_percent, theirs


def test_one_step_prediction_as_good_as_nfoursid():
    ours, theirs = one_step_against_nfoursid(0)
    assert np.all(ours >= theirs - 1e-9), (ours, theirs)


@pytest.mark.slow
def test_one_step_prediction_as_good_as_nfoursid_more_seeds():
    for seed in (1, 2):
        ours, theirs = one_step_against_nfoursid(seed)
        assert np.all(ours >= theirs - 1e-9), (seed, ours, theirs)


def plant_with_process_noise(seed, q_scale, n=4000):
    """An innovation-form plant: process noise ``Q = q_scale I`` and 5 % measurement noise
    through the steady-state Kalman gain (``scipy.linalg.solve_discrete_are``); the plant,
    the data and the true gain."""
    import scipy.linalg

    rng = np.random.default_rng(seed)
    p = modal_plant([(2.0, 0.05), (7.0, 0.03)], reals=[-5.0], r=1, m=2, rate=50.0, seed=seed)
    u = random_input(n, 1, seed=seed + 1)
    r = np.diag((0.05 * p.simulate(u).std(axis=0)) ** 2)
    pmat = scipy.linalg.solve_discrete_are(p.A.T, p.C.T, q_scale * np.eye(p.order), r)
    re = p.C @ pmat @ p.C.T + r
    k = p.A @ pmat @ p.C.T @ np.linalg.inv(re)
    e = rng.standard_normal((n, 2)) @ np.linalg.cholesky(re).T
    x, y = np.zeros(p.order), np.zeros((n, 2))
    for t in range(n):
        y[t] = p.C @ x + p.D @ u[t] + e[t]
        x = p.A @ x + p.B @ u[t] + k @ e[t]
    return p, u, y, k


def process_noise_case(seed, q_scale):
    """One-step fit percent on the second half: flexrig's model and gain, nfoursid's (None
    when its Kalman filter fails), the true model with the true gain, flexrig's model
    with the gain fitted on the second half itself (the best gain for that model), and
    flexrig's model with focus prediction."""
    p, u, y, k_true = plant_with_process_noise(seed, q_scale)
    half = len(u) // 2
    res = ident.fit(u[:half], y[:half], p.dt, 5, preprocess_options=OFF, estimate_x0=True,
                    innovation=True)
    ours, _ = validate_model(res.model, u[half:], y[half:], options=OFF, x0="estimate",
                             horizon=1)
    try:
        theirs = fit_percent(y[half:], nfoursid_one_step(u, y, half, 5, 20))
    except np.linalg.LinAlgError:  # nfoursid's filter: "SVD did not converge"
        theirs = None
    best = fit_percent(y[half:], predict(p.ss, k_true, u, y, 1)[half:])
    m = res.model
    k_best = innovation_model(m, u[half:], y[half:]).K
    own = fit_percent(y[half:], predict((m.A, m.B, m.C, m.D), m.K, u, y, 1)[half:])
    oracle = fit_percent(y[half:], predict((m.A, m.B, m.C, m.D), k_best, u, y, 1)[half:])
    focused = prediction_focus_one_step(u, y, half, p.dt)
    return ours.fit_percent, theirs, best, own, oracle, focused


def prediction_focus_one_step(u, y, half, dt):
    """One-step fit percent on the second half of the focus-prediction model of the first."""
    res = ident.fit(u[:half], y[:half], dt, 5, preprocess_options=OFF, estimate_x0=True,
                    focus="prediction")
    assert res.model.source["focus"] == "prediction"
    assert res.model.source["prediction_refinement"]["refined"]
    assert res.innovation.predictor_radius < 1
    v, _ = validate_model(res.model, u[half:], y[half:], options=OFF, x0="estimate",
                          horizon=1)
    return v.fit_percent


def test_one_step_with_process_noise_as_good_as_nfoursid():
    """Noise through K (the case a Kalman gain is for): flexrig's one-step prediction is
    at least nfoursid's, and within half a point of the true predictor's (focus
    prediction: within 0.1 point)."""
    ours, theirs, best, _, _, focused = process_noise_case(0, 1e-3)
    assert theirs is not None and np.all(ours >= theirs - 1e-9), (ours, theirs)
    assert np.all(ours >= best - 0.5), (ours, best)
    assert np.all(focused >= theirs) and np.all(focused >= best - 0.1), (focused, best)


@pytest.mark.slow
def test_one_step_with_process_noise_many_cases():
    """Six seeds at two process-noise levels. Measured (fit percent, mean of both outputs):
    flexrig at or above nfoursid on 8 of the 10 cases nfoursid's filter can run (its
    filter fails on the other two), 0.07 and 0.20 points below it on one output in two
    (seeds 3 and 5 at Q = 0.01 I; 0.08 and 0.22 when the predictor started from the
    simulation's initial state instead of its own). flexrig's gain is not what limits
    it: a gain fitted on the validation half itself gains at most 0.07 points; the rest is
    ORSE's deterministic part (A, B, C estimated for simulation, not for prediction). With
    focus prediction (A, B, C, K refined together for one-step prediction) flexrig is at
    or above nfoursid on every output of every comparable case, and within 0.06 points of
    the true predictor."""
    rows = []
    for seed in range(6):
        for q_scale in (1e-3, 1e-2):
            rows.append(process_noise_case(seed, q_scale))
    compared = [(row[0], row[1], row[5]) for row in rows if row[1] is not None]
    assert len(compared) >= 8
    ours = np.array([o for o, _, _ in compared])
    theirs = np.array([t for _, t, _ in compared])
    focused = np.array([f for _, _, f in compared])
    assert ours.mean() >= theirs.mean()
    assert np.mean(np.all(ours >= theirs - 1e-9, axis=1)) >= 0.75
    assert np.all(ours >= theirs - 0.3)
    assert np.all(focused >= theirs), (focused, theirs)  # focus prediction: every case
    for o, _, best, own, oracle, f in rows:
        assert np.all(o >= best - 0.5)  # within half a point of the true predictor
        assert np.all(own >= oracle - 0.1)  # the gain is (nearly) the best for the model
        assert np.all(f >= best - 0.1)


def test_prediction_focus_beats_nfoursid_where_simulation_focus_did_not():
    """Seed 5 at Q = 0.01 I: the simulation-focus model predicts 0.2 points below nfoursid
    on its first output; refined for prediction it is at or above nfoursid on both, and
    within 0.05 points of the true predictor (measured: 93.43 / 93.03 against nfoursid's
    93.39 / 92.79 and the truth's 93.46 / 93.05)."""
    p, u, y, k_true = plant_with_process_noise(5, 1e-2)
    half = len(u) // 2
    sim = ident.fit(u[:half], y[:half], p.dt, 5, preprocess_options=OFF, estimate_x0=True,
                    innovation=True)
    ours, _ = validate_model(sim.model, u[half:], y[half:], options=OFF, x0="estimate",
                             horizon=1)
    theirs = fit_percent(y[half:], nfoursid_one_step(u, y, half, 5, 20))
    best = fit_percent(y[half:], predict(p.ss, k_true, u, y, 1)[half:])
    focused = prediction_focus_one_step(u, y, half, p.dt)
    assert ours.fit_percent[0] < theirs[0]  # the case the focus is for
    assert np.all(focused >= theirs), (focused, theirs)
    assert np.all(focused >= best - 0.05), (focused, best)


def test_focus_simulation_is_the_orse_model():
    p, u, y, _ = plant_with_process_noise(2, 1e-3)
    default = ident.fit(u, y, p.dt, 5, preprocess_options=OFF, innovation=True)
    sim = ident.fit(u, y, p.dt, 5, preprocess_options=OFF, innovation=True,
                    focus="simulation")
    # ORSE's own model (OFF: no scaling), as fit wrote it before the focus existed
    orse_model = orse(u, y, 5).modal.to_real()
    for res in (default, sim):
        assert "focus" not in res.model.source and res.y_hat is None
        for got, want in zip((res.model.A, res.model.B, res.model.C, res.model.D), orse_model,
                             strict=True):
            assert np.array_equal(got, want)
    assert np.array_equal(sim.model.K, default.model.K)
    assert np.array_equal(sim.fit_percent, default.fit_percent)
    pred = ident.fit(u, y, p.dt, 5, preprocess_options=OFF, focus="prediction")
    assert not np.allclose(pred.model.A, sim.model.A)
    # the stored model's simulation is what the fit table reports
    assert np.allclose(pred.validation.y_hat, ident.simulate(pred.model, u))
    with pytest.raises(DataError, match="`focus`") as err:
        ident.fit(u, y, p.dt, 5, focus="predict")
    assert err.value.parameter == "focus"
    # too many parameters for the refinement: refused, naming the parameter
    n = 30
    with pytest.raises(OrderError, match="`focus`.*at most 160") as err:
        refine_for_prediction(np.eye(n) * 0.5, np.ones((n, 1)), np.ones((2, n)),
                              np.zeros((2, 1)), np.zeros((n, 2)), u, y)
    assert err.value.parameter == "focus"


def test_fit_focus_prediction_on_the_command_line(capsys, tmp_path):
    p, u, y, _ = plant_with_process_noise(1, 1e-2, n=2000)
    data = tmp_path / "d.npz"
    np.savez(data, u=u, y=y, dt=p.dt)
    sim_path, pred_path = tmp_path / "s.json", tmp_path / "p.json"
    sim = run_json(capsys, ["fit", data, "--order", 5, "--no-uncertainty", "--out", sim_path,
                            "--json"])
    pred = run_json(capsys, ["fit", data, "--order", 5, "--no-uncertainty", "--focus",
                             "prediction", "--out", pred_path, "--json"])
    assert sim["focus"] == "simulation" and pred["focus"] == "prediction"
    assert pred["innovation"]["predictor_radius"] < 1
    stored = json.loads(pred_path.read_text())
    assert stored["source"]["focus"] == "prediction"
    assert stored["source"]["prediction_refinement"]["refined"] is True
    # the modes table follows from the refined model
    modes = run_json(capsys, ["modes", pred_path, "--data", data, "--no-uncertainty",
                              "--json"])["modes"]
    assert [m["freq_hz"] for m in modes] == pytest.approx([m["freq_hz"] for m in pred["modes"]])
    one = [run_json(capsys, ["validate", path, "--data", data, "--horizon", 1, "--json"])
           for path in (sim_path, pred_path)]
    assert one[1]["delta_mean"] < one[0]["delta_mean"]
    # an older reader: the refined model loads without the new provenance
    del stored["source"]["focus"], stored["source"]["prediction_refinement"]
    assert np.allclose(Model.from_dict(stored).A, load_model(pred_path).A)
    capsys.readouterr()
    assert main(["fit", str(data), "--order", "5", "--focus", "prediction"]) == 0
    assert "focus prediction: refined for one-step prediction" in capsys.readouterr().out
    assert main(["fit", str(data), "--order", "5", "--focus", "predict"]) == 2
    err = capsys.readouterr().err
    assert "--focus" in err and err.count("\n") == 1
    assert main(["fit", str(data), "--order", "5", "--focus", "prediction",
                 "--no-innovation"]) == 2
    err = capsys.readouterr().err
    assert "--focus prediction" in err and err.count("\n") == 1


def test_gain_of_a_known_innovation_model_and_the_horizons():
    import scipy.linalg

    rng = np.random.default_rng(3)
    p = modal_plant([(3.0, 0.05)], reals=[-8.0], r=1, m=2, rate=50.0, seed=3)
    # the steady-state Kalman predictor of process noise Q and measurement noise R
    q, r = 1e-3 * np.eye(3), 0.05 ** 2 * np.eye(2)
    pmat = scipy.linalg.solve_discrete_are(p.A.T, p.C.T, q, r)
    re_true = p.C @ pmat @ p.C.T + r
    k_true = p.A @ pmat @ p.C.T @ np.linalg.inv(re_true)
    assert max(abs(np.linalg.eigvals(p.A - k_true @ p.C))) < 1
    n = 20000
    u = random_input(n, 1, seed=4)
    e = rng.standard_normal((n, 2)) @ np.linalg.cholesky(re_true).T
    x, y = np.zeros(3), np.zeros((n, 2))
    for t in range(n):
        y[t] = p.C @ x + e[t]
        x = p.A @ x + p.B @ u[t] + k_true @ e[t]
    inn = innovation_model(p.ss, u, y)
    # the true model's gain and covariance come back (same co-ordinates: the true A, C) ...
    assert np.allclose(inn.K, k_true, atol=0.25 * np.abs(k_true).max())
    assert np.allclose(inn.covariance, re_true, rtol=0.1, atol=0.1 * np.abs(re_true).max())
    # ... and predict one step ahead within 1 % of the optimal (true) predictor's error
    best = np.mean((y - predict(p.ss, k_true, u, y, 1)) ** 2)
    assert np.mean((y - predict(p.ss, inn.K, u, y, 1)) ** 2) <= 1.01 * best
    fits = {h: fit_percent(y, predict(p.ss, inn.K, u, y, h)).mean() for h in (1, 5, math.inf)}
    assert fits[1] > fits[5] > fits[math.inf]
    # horizon inf is the simulation; horizon 1 the Kalman predictor written out
    assert np.allclose(predict(p.ss, inn.K, u, y, math.inf), ident.simulate(p.ss, u))
    xh, ref = np.zeros(3), np.zeros_like(y)
    for t in range(200):
        ref[t] = p.C @ xh
        xh = p.A @ xh + p.B @ u[t] + inn.K @ (y[t] - ref[t])
    assert np.allclose(predict(p.ss, inn.K, u[:200], y[:200], 1), ref[:200])


def test_model_file_keeps_k_and_reads_older_files(tmp_path):
    p, u, y = plant_with_output_noise(5, 2000)
    res = ident.fit(u, y, p.dt, 5, preprocess_options=OFF, innovation=True)
    path = tmp_path / "m.json"
    save_model(res.model, path)
    data = json.loads(path.read_text())
    assert np.array(data["K"]).shape == (5, 2)
    assert np.array(data["innovation_covariance"]).shape == (2, 2)
    back = load_model(path)
    assert np.allclose(back.K, res.model.K) and back.has_innovation
    # an older file (no K) still loads, and simulation validation works as before
    del data["K"], data["innovation_covariance"]
    old = tmp_path / "old.json"
    old.write_text(json.dumps(data))
    legacy = load_model(old)
    assert not legacy.has_innovation and np.allclose(legacy.A, res.model.A)
    with pytest.raises(ModelFileError, match="K"):
        Model(res.model.A, res.model.B, res.model.C, res.model.D, p.dt, K=np.zeros((4, 2)),
              innovation_covariance=np.eye(2))
    with pytest.raises(ModelFileError, match="together"):
        Model(res.model.A, res.model.B, res.model.C, res.model.D, p.dt, K=res.model.K)


def test_validate_horizon_on_the_command_line(capsys, tmp_path):
    p, u, y = plant_with_output_noise(6, 3000)
    data = tmp_path / "d.npz"
    np.savez(data, u=u, y=y, dt=p.dt)
    model = tmp_path / "m.json"
    assert main(["fit", str(data), "--order", "5", "--duration", "30", "--out", str(model)]) == 0
    sim = run_json(capsys, ["validate", model, "--data", data, "--json"])
    inf = run_json(capsys, ["validate", model, "--data", data, "--horizon", "inf", "--json"])
    one = run_json(capsys, ["validate", model, "--data", data, "--horizon", 1, "--json"])
    assert sim == inf and sim["horizon"] is None and one["horizon"] == 1
    assert list(one) == ["samples", "delta", "delta_mean", "fit_percent", "horizon"]
    assert one["delta_mean"] < sim["delta_mean"]
    capsys.readouterr()
    assert main(["validate", str(model), "--data", str(data), "--horizon", "1"]) == 0
    assert "1-step-ahead prediction" in capsys.readouterr().out
    # a model without K cannot predict; bad horizons are refused
    legacy = tmp_path / "legacy.json"
    obj = json.loads(model.read_text())
    del obj["K"], obj["innovation_covariance"]
    legacy.write_text(json.dumps(obj))
    assert main(["validate", str(legacy), "--data", str(data), "--horizon", "3"]) == 2
    err = capsys.readouterr().err
    assert "no Kalman gain" in err and "--horizon" in err and err.count("\n") == 1
    assert main(["validate", str(model), "--data", str(data), "--horizon", "0"]) == 2
    assert "horizon" in capsys.readouterr().err
