"""Control (docs/controller-file.md): design, the controller file, the compensator, references,
judging, and ``ident design`` / ``rig run controller`` end to end."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math

import control
import numpy as np
import pytest
from conftest import one_sentence, run_cli, run_rig
from control_plants import sim_linear_model, small_plant, write_controller

import ident
from ident.cli import main as ident_main
from ident.design import (DesignError, DesignWeights, closed_loop_poles, controller_file,
                          default_weights, design_lqg)
from rig.compensator import Compensator
from rig.config import load_config
from rig.judging import judge, switches
from rig.recording import read_recording
from rig.recording.controller_file import (ControllerFile, ControllerFileError,
                                           parse_controller, read_controller)
from rig.references import ReferenceSpec
from rig.safety import SafetySupervisor


# ---- design against known plants --------------------------------------------------------------
@pytest.mark.parametrize("rolloff", [None, 5.0])
@pytest.mark.parametrize("tracking", ["integral", "feedforward", "leaky"])
@pytest.mark.parametrize("plant", ["small", "sim"])
def test_closed_loop_poles_are_where_the_design_says(tracking, plant, rolloff):
    model = small_plant() if plant == "small" else sim_linear_model()
    leak = 0.5 if tracking == "leaky" else None  # integral tracking with a leak
    tracking = "integral" if tracking == "leaky" else tracking
    design = design_lqg(model, default_weights(model.outputs), tracking=tracking,
                        rolloff_hz=rolloff, integral_leak_s=leak)
    assert design.integral_leak_s == leak
    ctrl = controller_file(design)
    # python-control, independently: the plant and the compensator (as the file holds it)
    # in a loop, closed over the measured outputs
    p = control.ss(model.A, model.B, model.C, model.D, model.dt, inputs=["command_v"],
                   outputs=list(model.outputs), name="plant")
    c = ctrl.to_control()
    c.name = "comp"
    loop = control.interconnect([p, c], inputs=["reference_v"],
                                outputs=["command_v"] + list(model.outputs))
    got = np.sort_complex(loop.poles())
    # separation principle: the regulator's poles (dlqr on the design's plant) and the
    # estimator's (dlqe), each computed here again by python-control
    n = model.n
    a, b = model.A, model.B
    # the plant behind the roll-off u = alpha w + (1 - alpha) v, w(k+1) = u(k)
    alpha = math.exp(-2 * math.pi * rolloff * model.dt) if rolloff else 0.0
    aa, ba = a, (1 - alpha) * b
    if rolloff:
        aa = np.block([[a, alpha * b], [np.zeros((1, n)), np.full((1, 1), alpha)]])
        ba = np.vstack([ba, [[1 - alpha]]])
    if tracking == "integral":
        ia = list(model.outputs).index("hub_angle_v")
        row = np.zeros((1, aa.shape[0] + 1))
        row[0, :n] = model.dt * model.C[ia]
        row[0, -1] = math.exp(-model.dt / leak) if leak else 1.0
        aa = np.vstack([np.hstack([aa, np.zeros((aa.shape[0], 1))]), row])
        ba = np.vstack([ba, [[0.0]]])
    reg = np.linalg.eigvals(aa - ba @ design.K)
    w = design.weights
    # the estimator's disturbances: with the command (process_noise) and on every state the
    # outputs see (state_noise, on by default), each scaled to move the outputs by that much
    assert w.state_noise > 0
    seen = [i for i in range(n) if np.linalg.norm(model.C[:, i]) > 0]
    g = np.zeros((n, len(seen)))
    for j, i in enumerate(seen):
        g[i, j] = 1.0 / np.linalg.norm(model.C[:, i])
    qn = np.diag([w.process_noise ** 2] + [w.state_noise ** 2] * len(seen))
    rn = np.diag([w.estimator_noise[s] ** 2 for s in model.outputs])
    l_gain, _, est = control.dlqe(a, np.hstack([b, g]), model.C, qn, rn)
    np.testing.assert_allclose(ctrl.estimator_L, l_gain, rtol=1e-6, atol=1e-9)
    want = np.sort_complex(np.concatenate([reg, est]))
    assert got.size == want.size == design.closed_loop_poles.size
    np.testing.assert_allclose(np.sort(np.abs(got)), np.sort(np.abs(want)), atol=1e-7)
    for z in want:  # every predicted pole is a pole of the interconnection
        assert np.min(np.abs(got - z)) < 1e-5
    assert np.all(np.abs(got) < 1)


def test_without_state_noise_the_estimator_is_dlqe_with_the_command_noise_alone():
    model = small_plant()
    weights = dataclasses.replace(default_weights(model.outputs), state_noise=0.0)
    design = design_lqg(model, weights)
    rn = np.diag([weights.estimator_noise[s] ** 2 for s in model.outputs])
    l_gain, _, est = control.dlqe(model.A, model.B, model.C,
                                  np.array([[weights.process_noise ** 2]]), rn)
    np.testing.assert_allclose(design.L, l_gain, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(np.sort(np.abs(design.estimator_poles)), np.sort(np.abs(est)))
    # and the default's disturbance on every state makes a different (faster) estimator
    default = design_lqg(model, default_weights(model.outputs))
    assert not np.allclose(default.L, l_gain)
    with pytest.raises(DesignError, match="state_noise") as info:
        design_lqg(model, dataclasses.replace(weights, state_noise=-1.0))
    assert info.value.parameter == "state_noise"


@pytest.mark.parametrize("tracking", ["integral", "feedforward"])
def test_the_designed_loop_tracks_the_reference_without_steady_error(tracking):
    model = small_plant()
    design = design_lqg(model, DesignWeights(q_outputs={"hub_angle_v": 10.0,
                                                        "base_strain_v": 10.0}),
                        tracking=tracking)
    ctrl = controller_file(design)
    p = control.ss(model.A, model.B, model.C, model.D, model.dt, inputs=["command_v"],
                   outputs=list(model.outputs), name="plant")
    c = ctrl.to_control()
    c.name = "comp"
    loop = control.interconnect([p, c], inputs=["reference_v"], outputs=["hub_angle_v"])
    t = np.arange(3000) * model.dt
    resp = control.forced_response(loop, t, np.ones_like(t))
    assert resp.outputs[-1] == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize("leak", [0.0, -1.0, math.inf, math.nan])
def test_a_bad_integral_leak_is_refused_naming_the_parameter(leak):
    with pytest.raises(DesignError, match="integral_leak_s") as info:
        design_lqg(small_plant(), integral_leak_s=leak)
    assert info.value.parameter == "integral_leak_s"


def test_a_plant_the_command_cannot_stabilise_is_refused():
    # an unstable mode the command does not reach: no regulator can stabilise it
    a = np.diag([1.02, 0.9])
    b = np.array([[0.0], [1.0]])
    c = np.array([[1.0, 1.0]])
    model = ident.Model(a, b, c, np.zeros((1, 1)), 0.01, ("command_v",), ("hub_angle_v",))
    with pytest.raises(DesignError) as exc:
        design_lqg(model)
    assert exc.value.parameter == "model" and "regulator" in str(exc.value)


def test_ident_design_refuses_such_a_plant_with_one_sentence(tmp_path, capsys):
    a = np.diag([1.02, 0.9])
    model = tmp_path / "m.json"
    ident.save_model(ident.Model(a, np.array([[0.0], [1.0]]), np.array([[1.0, 1.0]]),
                                 np.zeros((1, 1)), 1 / 300, ("command_v",), ("hub_angle_v",)),
                     model)
    code, stdout, err = run_cli(ident_main, capsys, "design", model, "--out",
                                tmp_path / "c.json", "--json")
    assert code == 2 and "regulator cannot be designed" in one_sentence(err)
    assert stdout == "" and not (tmp_path / "c.json").exists()


def test_predicted_closed_loop_poles_match_python_control_for_any_compensator():
    rng = np.random.default_rng(3)
    model = small_plant()
    nz = 3
    ac, bc = rng.normal(size=(nz, nz)) * 0.5, rng.normal(size=(nz, 3))
    cc, dc = rng.normal(size=(1, nz)), rng.normal(size=(1, 3))
    got = closed_loop_poles(model.A, model.B, model.C, ac, bc, cc, dc)
    p = control.ss(model.A, model.B, model.C, model.D, model.dt, inputs=["u"],
                   outputs=["y1", "y2"], name="p")
    k = control.ss(ac, bc, cc, dc, model.dt, inputs=["r", "y1", "y2"], outputs=["u"], name="k")
    loop = control.interconnect([p, k], inputs=["r"], outputs=["u"])
    np.testing.assert_allclose(np.sort(np.abs(got)), np.sort(np.abs(loop.poles())), atol=1e-9)


def test_ident_design_refuses_bad_weights_and_an_existing_out(tmp_path, capsys):
    model = tmp_path / "m.json"
    ident.save_model(small_plant(), model)
    out = tmp_path / "c.json"
    code, _, err = run_cli(ident_main, capsys, "design", model, "--out", out, "--r-effort", "0")
    assert code == 2 and "--r-effort" in one_sentence(err) and not out.exists()
    code, _, err = run_cli(ident_main, capsys, "design", model, "--out", out,
                           "--outputs", "nope")
    assert code == 2 and "nope" in one_sentence(err)
    code, stdout, err = run_cli(ident_main, capsys, "design", model, "--out", out, "--json")
    assert code == 0, err
    summary = json.loads(stdout)
    assert summary["sha256"] == hashlib.sha256(out.read_bytes()).hexdigest()
    assert summary["model_sha256"] == hashlib.sha256(model.read_bytes()).hexdigest()
    assert summary["stable"] and max(p["abs"] for p in summary["poles"]["closed_loop"]) < 1
    assert len(summary["poles"]["open_loop"]) == 3  # two real poles and a pair, once each
    code, _, err = run_cli(ident_main, capsys, "design", model, "--out", out)
    assert code == 2 and "--force" in one_sentence(err)
    code, _, err = run_cli(ident_main, capsys, "design", model, "--out", model, "--force")
    assert code == 2 and "model file" in one_sentence(err)
    code, stdout, _ = run_cli(ident_main, capsys, "design", model, "--out", out, "--force")
    assert code == 0 and "open loop (model)" in stdout and "closed loop (predicted)" in stdout
    code, _, err = run_cli(ident_main, capsys, "design", model, "--out", out, "--force",
                           "--integral-leak", "-1")
    assert code == 2 and "--integral-leak" in one_sentence(err)
    code, stdout, err = run_cli(ident_main, capsys, "design", model, "--out", out, "--force",
                                "--integral-leak", "0.5", "--json")
    assert code == 0, err
    assert json.loads(stdout)["integral_leak_s"] == 0.5
    assert read_controller(out)[0].source["integral_leak_s"] == 0.5
    assert read_controller(out)[0].A[-1, -1] == pytest.approx(math.exp(-small_plant().dt / 0.5))
    # the defaults: a 1 s leak; --integral-leak 0 is a pure integrator
    code, stdout, err = run_cli(ident_main, capsys, "design", model, "--out", out, "--force",
                                "--json")
    assert code == 0 and json.loads(stdout)["integral_leak_s"] == 1.0
    code, stdout, err = run_cli(ident_main, capsys, "design", model, "--out", out, "--force",
                                "--integral-leak", "0", "--json")
    assert code == 0 and json.loads(stdout)["integral_leak_s"] is None
    assert read_controller(out)[0].A[-1, -1] == 1.0
    # --state-noise: refused when negative (one sentence naming the flag), recorded, used
    code, _, err = run_cli(ident_main, capsys, "design", model, "--out", out, "--force",
                           "--state-noise", "-0.1")
    assert code == 2 and "--state-noise" in one_sentence(err)
    code, stdout, err = run_cli(ident_main, capsys, "design", model, "--out", out, "--force",
                                "--state-noise", "0.01", "--json")
    assert code == 0 and json.loads(stdout)["weights"]["state_noise"] == 0.01
    ctrl = read_controller(out)[0]
    assert ctrl.source["weights"]["state_noise"] == 0.01
    weights = dataclasses.replace(default_weights(small_plant().outputs), state_noise=0.01)
    np.testing.assert_allclose(ctrl.estimator_L, design_lqg(small_plant(), weights).L)


# ---- the controller file ----------------------------------------------------------------------
def test_controller_file_round_trips_and_loads_into_scipy_and_control(tmp_path):
    path = write_controller(tmp_path / "c.json", small_plant(), measure_s=0.2)
    ctrl, data = read_controller(path)
    again = ControllerFile.from_dict(json.loads(data))
    for name in ("A", "B", "C", "D", "E"):
        np.testing.assert_array_equal(getattr(ctrl, name), getattr(again, name))
    sys_c = ctrl.to_control()
    assert sys_c.dt == ctrl.dt and sys_c.ninputs == 3 and sys_c.noutputs == 1
    d = ctrl.to_dlti()
    np.testing.assert_array_equal(d.A, ctrl.A)
    assert ctrl.operating_point.measured() == ("base_strain_v",)
    assert ctrl.source["poles"]["closed_loop"]


def _bad(data: dict, **changes) -> dict:
    d = json.loads(json.dumps(data))
    for k, v in changes.items():
        if v is None:
            d.pop(k)
        else:
            d[k] = v
    return d


BAD_FILES = {
    "format": (dict(format="flexrig.model/1"), "format"),
    "missing": (dict(E=None), "lacks E"),
    "nan": (dict(A="nan"), "A"),
    "shape": (dict(D=[[0.0]]), "D has shape"),
    "reference": (dict(inputs=["hub_angle_v", "reference_v", "base_strain_v"]),
                  "first input must be reference_v"),
    "outputs": (dict(outputs=["torque"]), "outputs"),
    "offset": (dict(operating_point={"measure_s": 0.2, "offsets": {"base_strain_v": "x"}}),
               "offset of base_strain_v"),
    "measure": (dict(operating_point={"measure_s": 0,
                                      "offsets": {"base_strain_v": "measured"}}), "measure_s"),
    "tracking": (dict(tracking="pid"), "tracking"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_controller_files_are_refused_with_one_sentence(case, tmp_path, capsys):
    good = write_controller(tmp_path / "good.json", small_plant()).read_text()
    changes, words = BAD_FILES[case]
    data = json.loads(good)
    if case == "nan":
        data["A"][0][0] = float("nan")
        text = json.dumps(data)
    else:
        text = json.dumps(_bad(data, **changes))
    with pytest.raises(ControllerFileError):
        parse_controller(text.encode())
    path = tmp_path / "bad.json"
    path.write_text(text)
    code, _, err = run_rig(capsys, "run", "controller", path, "--duration", "1", "--out",
                           tmp_path / "r.mcap")
    line = one_sentence(err)
    assert code == 2 and words in line, line
    assert not (tmp_path / "r.mcap").exists()


def test_a_file_that_does_not_fit_the_run_is_refused(tmp_path, capsys):
    ok = write_controller(tmp_path / "c.json", small_plant())  # dt = 0.01 s, not 1/300
    code, _, err = run_rig(capsys, "run", "controller", ok, "--duration", "1", "--out",
                           tmp_path / "r.mcap")
    assert code == 2 and "loop period" in one_sentence(err)
    # unknown channel
    data = json.loads(write_controller(tmp_path / "s.json").read_text())
    data["inputs"][2] = "torque_v"
    data["operating_point"]["offsets"] = {}
    (tmp_path / "u.json").write_text(json.dumps(data))
    code, _, err = run_rig(capsys, "run", "controller", tmp_path / "u.json", "--duration", "1",
                           "--out", tmp_path / "r.mcap")
    assert code == 2 and "torque_v" in one_sentence(err)
    # an estimator whose error dynamics are unstable
    data = json.loads(write_controller(tmp_path / "s.json").read_text())
    data["estimator"]["L"] = np.zeros_like(np.array(data["estimator"]["L"])).tolist()
    data["estimator"]["A"][0][0] = 1.5
    (tmp_path / "e.json").write_text(json.dumps(data))
    code, _, err = run_rig(capsys, "run", "controller", tmp_path / "e.json", "--duration", "1",
                           "--out", tmp_path / "r.mcap")
    assert code == 2 and "estimator is unstable" in one_sentence(err)
    code, _, err = run_rig(capsys, "run", "controller", tmp_path / "missing.json", "--duration",
                           "1", "--out", tmp_path / "r.mcap")
    assert code == 2 and "does not exist" in one_sentence(err)
    assert not (tmp_path / "r.mcap").exists()


# ---- the compensator and anti-windup ------------------------------------------------------------
def _run_plant(model: ident.Model, ctrl: ControllerFile, reference: float, n: int,
               limit_v: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The compensator against ``model`` with the command limited at ``limit_v`` (as the
    safety layer limits it): angle, applied command and the largest |integrator state|."""
    comp = Compensator(ctrl, ReferenceSpec("step", reference), 1.0 / model.dt)
    x = np.zeros(model.n)
    names = list(model.outputs)
    angles, commands, worst = [], [], 0.0
    for k in range(n):
        y = model.C @ x
        sample = [0.0, 0.0, 0.0, 0.0]
        for name, v in zip(names, y, strict=True):
            sample[["hub_angle_v", "motor_speed_v", "base_strain_v",
                    "mid_strain_v"].index(name)] = float(v)
        u, _ = comp.command_sample(k, *sample)
        applied = max(-limit_v, min(limit_v, u))
        comp.applied(applied)
        x = model.A @ x + model.B[:, 0] * applied
        angles.append(y[0])
        commands.append(applied)
        worst = max(worst, abs(float(comp.z[-1])))
    return np.array(angles), np.array(commands), worst


def test_anti_windup_keeps_the_integrator_and_the_overshoot_small_under_the_limit():
    model = small_plant()
    # a pure integrator (the default's leak bounds the integral by itself)
    design = design_lqg(model, DesignWeights(q_outputs={"hub_angle_v": 50.0}, q_integral=200.0),
                        integral_leak_s=None)
    ctrl = controller_file(design, measure_s=0.0, offsets={})
    data = ctrl.to_dict()
    data["E"] = [[float(v)] for v in ctrl.E[:-1, 0]] + [[0.0]]  # the integrator unprotected
    no_aw = ControllerFile.from_dict(data)
    kw = dict(reference=4.0, n=1500, limit_v=0.5)
    y_aw, u_aw, xi_aw = _run_plant(model, ctrl, **kw)
    y_no, u_no, xi_no = _run_plant(model, no_aw, **kw)
    assert np.max(np.abs(u_aw)) == pytest.approx(0.5)  # the limit was active
    assert np.sum(np.abs(u_aw) >= 0.5) > 50
    # without back-calculation the integrator winds up and the angle overshoots
    assert xi_aw < 0.5 * xi_no
    overshoot_aw, overshoot_no = y_aw.max() - 4.0, y_no.max() - 4.0
    assert overshoot_aw < 0.5 * overshoot_no
    assert y_aw[-1] == pytest.approx(4.0, abs=0.02)


def _run_on_the_nonlinear_sim(leak: float | None, seconds: float = 24.0) -> tuple[np.ndarray,
                                                                                 np.ndarray]:
    """The default design (with ``integral_leak_s = leak``) from the simulator's linear model,
    run through the compensator against the simulator's physics with its gear backlash and
    Coulomb friction (noise off): the applied commands and hub angles, per tick."""
    from sim_backend.params import SimParams
    from sim_backend.physics import RigPhysics

    model = sim_linear_model()
    design = design_lqg(model, default_weights(model.outputs), integral_leak_s=leak)
    ctrl = controller_file(design, measure_s=0.0, offsets={s: 0.0 for s in model.outputs})
    comp = Compensator(ctrl, ReferenceSpec("step", 1.0), 300.0)
    params = SimParams.from_config(load_config("sim")).with_(noise=False, quantization=False)
    assert params.backlash and params.coulomb
    physics = RigPhysics(params, 1.0 / 300.0)
    commands, angles = [], []
    for k in range(int(seconds * 300)):
        y = physics.sensor_list()
        u, _ = comp.command_sample(k, *y)
        u = max(-5.0, min(5.0, u))  # the current limit, as the safety layer applies it
        comp.applied(u)
        physics.advance(u)
        commands.append(u)
        angles.append(y[0])
    return np.array(commands), np.array(angles)


def test_the_leaky_integral_stops_hunting_through_friction_and_backlash():
    """With a pure integrator the hub, stuck by the gear's Coulomb friction a little off the
    reference, gets its command ramped until the friction breaks away, again and again (the
    hunting that re-excites the arm); the default leak lets the integral settle, so after
    settling (after a slide or two) the command stops moving (docs/controller-file.md)."""
    assert design_lqg(small_plant()).integral_leak_s == 1.0  # the default has the leak
    after = slice(12 * 300, 24 * 300)  # from 12 s: both have long reached the reference
    u_leak, y_leak = _run_on_the_nonlinear_sim(1.0)
    u_pure, y_pure = _run_on_the_nonlinear_sim(None)
    assert np.all(np.abs(y_leak[3 * 300:] - 1.0) < 0.05)  # settled (5 % of the step) by 3 s
    assert np.all(np.abs(y_pure[3 * 300:] - 1.0) < 0.05)
    # the leaky command only drifts (a few hundredths of a volt, smoothly) while the pure
    # integrator's keeps swinging through the friction band and moving the hub
    assert np.ptp(u_leak[after]) < 0.1
    assert np.ptp(u_pure[after]) > 3 * np.ptp(u_leak[after])
    assert np.ptp(y_pure[after]) > 3 * np.ptp(y_leak[after])


def test_the_state_noise_does_not_depend_on_the_states_units():
    """The estimator's disturbance on every state is scaled to volts at the outputs, so a
    model with a state in other units (x_1 -> 1000 x_1) gives the same compensator."""
    model = small_plant()
    t = np.diag([1000.0, 1.0, 1.0, 1.0])
    ti = np.linalg.inv(t)
    scaled = ident.Model(t @ model.A @ ti, t @ model.B, model.C @ ti, model.D, model.dt,
                         model.inputs, model.outputs)
    d1 = design_lqg(model, default_weights(model.outputs))
    d2 = design_lqg(scaled, default_weights(model.outputs))
    np.testing.assert_allclose(np.sort(np.abs(d1.estimator_poles)),
                               np.sort(np.abs(d2.estimator_poles)), rtol=1e-7)
    # (the regulator's 1e-9 weight on every state, which keeps dlqr well posed, is the one
    # unit-dependent part: it moves the poles by ~1e-7)
    np.testing.assert_allclose(np.sort_complex(d1.closed_loop_poles),
                               np.sort_complex(d2.closed_loop_poles), atol=1e-5)
    c1, c2 = controller_file(d1).to_control(), controller_file(d2).to_control()
    for z in (np.exp(0.05j), np.exp(0.5j), -1.0):  # the same transfer from [r, y] to u
        np.testing.assert_allclose(c1(z), c2(z), rtol=1e-4, atol=1e-6)
    # without the scaling (the same disturbance on x_1 in both units) they would differ
    from ident.design import state_noise_input

    g, _ = state_noise_input(model.B, model.C, 1.0, 0.1)
    g2, _ = state_noise_input(scaled.B, scaled.C, 1.0, 0.1)
    np.testing.assert_allclose(g2, t @ g)


def test_the_compensator_measures_its_offsets_and_resets_at_the_start():
    ctrl = ControllerFile.from_dict(json.loads(
        json.dumps(controller_file(design_lqg(small_plant()), measure_s=0.1).to_dict())))
    comp = Compensator(ctrl, ReferenceSpec("square", 2.0, 0.4), 100.0)
    out = [comp.command_sample(k, 0.0, 0.0, 0.25, 0.0) for k in range(10)]
    assert all(u == 0.0 and math.isnan(r) for u, r in out)  # held at 0 V while measuring
    u, r = comp.command_sample(10, 0.0, 0.0, 0.25, 0.0)
    assert r == 2.0 and comp.offsets[list(ctrl.measured_inputs).index("base_strain_v")] == 0.25
    comp.applied(u)
    assert np.any(comp.z != 0)
    refs = [comp.command_sample(11 + k, 0.0, 0.0, 0.25, 0.0)[1] for k in range(40)]
    assert refs[:19] == [2.0] * 19 and refs[19:39] == [-2.0] * 20  # half period 20 ticks
    comp.reset()
    assert np.all(comp.z == 0) and comp.command_sample(0, 0, 0, 0, 0) == (0.0, pytest.approx(
        float("nan"), nan_ok=True))


def test_the_compensator_announces_its_operating_point_once():
    ctrl = ControllerFile.from_dict(json.loads(
        json.dumps(controller_file(design_lqg(small_plant()), measure_s=0.1).to_dict())))
    comp = Compensator(ctrl, ReferenceSpec("square", 2.0, 0.4), 100.0)
    seen: list = []
    comp.on_operating_point = lambda tick, point: seen.append((tick, point))
    for k in range(30):
        comp.command_sample(100 + k, 0.0, 0.5 + 0.01 * (k % 2), 0.25, 0.0)
        comp.applied(0.0)
    assert len(seen) == 1
    tick, point = seen[0]
    assert tick == 110  # the first tick after the 10 measured ones
    names = list(ctrl.measured_inputs)
    for j, name in enumerate(names):
        assert float(point[name]) == pytest.approx(comp.offsets[j])
    assert point["samples"] == "10" and point["measure_s"] == "0.1"
    assert set(point["offsets_measured"].split(",")) == {
        s for s in names if ctrl.operating_point.offsets[s] == "measured"}


# ---- references and judging -------------------------------------------------------------
def test_reference_specs_and_their_refusals():
    sq = ReferenceSpec("square", 1.5, 1.0).build(10.0)
    assert [sq.value(k, 0.0) for k in range(12)] == [1.5] * 5 + [-1.5] * 5 + [1.5] * 2
    assert ReferenceSpec("step", 2.0).build(300).value(10_000, -5.0) == 2.0
    bb = ReferenceSpec().build(300)
    assert [bb.value(0, a) for a in (0.0, 3.1, 0.0, -3.1)] == [3.0, -3.0, -3.0, 3.0]
    for kwargs, word in ((dict(kind="ramp"), "reference_signal"),
                         (dict(kind="step", period_s=2.0), "period_s"),
                         (dict(magnitude_v=-1.0), "reference_v")):
        with pytest.raises(ValueError) as exc:
            ReferenceSpec(**kwargs)
        assert exc.value.parameter == word


def test_judging_agrees_with_python_control_step_info():
    # an underdamped second-order step response, judged by us and by control.step_info
    sys2 = control.c2d(control.tf([4.0], [1.0, 0.8, 4.0]), 0.01)
    t = np.arange(2000) * 0.01
    resp = control.step_response(sys2, t)
    y = 3.0 * np.squeeze(resp.outputs)
    j = judge(t, np.full(t.size, 3.0), y, np.zeros_like(t), {"base_strain_v": np.zeros_like(t)})
    row = j["switches"][0]
    # the same final value for both (ours: the mean of the interval's last 5 %)
    info = control.step_info(y, t, yfinal=row["final_v"], SettlingTimeThreshold=0.02,
                             RiseTimeLimits=(0.1, 0.9))
    assert row["from_rest"]
    assert row["rise_s"] == pytest.approx(info["RiseTime"], abs=0.011)
    assert row["settling_s"] == pytest.approx(info["SettlingTime"], abs=0.011)
    assert row["overshoot_pct"] == pytest.approx(info["Overshoot"], rel=0.01)
    assert switches(np.array([np.nan, 1, 1, -1, -1, np.nan, -1])) == [1, 3, 6]


def test_judging_the_residual_strain_and_the_limited_commands():
    t = np.arange(1200) / 300
    ref = np.where(t < 2, 3.0, -3.0)
    angle = np.where(t < 2, 3.0, -3.0)  # settled at once
    strain = np.where(t < 2, 0.0, 0.1 * np.sin(2 * np.pi * 9 * t))
    cmd = np.where((t > 2) & (t < 2.1), 5.0, 0.0)
    j = judge(t, ref, angle, cmd, {"base_strain_v": strain}, command_limit_v=5.0)
    s = j["summary"]
    assert s["switches"] == 1 and s["settling_s"] == 0.0
    assert s["residual_rms_v"]["base_strain_v"] == pytest.approx(0.1 / math.sqrt(2), rel=0.01)
    assert s["limited"] == int(np.sum(cmd >= 5.0)) and s["peak_command_v"] == 5.0


# ---- end to end on the simulator ---------------------------------------------------------------
def test_rig_run_controller_on_the_simulator(tmp_path, capsys):
    ctrl = write_controller(tmp_path / "ctrl.json")
    out = tmp_path / "run.mcap"
    code, stdout, err = run_rig(capsys, "run", "controller", ctrl, "--duration", "4", "--out",
                                out, "--period", "2", "--reference", "1")
    assert code == 0, err
    assert "judgement over" in stdout and "residual strain RMS" in stdout
    rec = read_recording(out)
    meta = rec.metadata
    assert meta["mode"] == "controller" and meta["reference_signal"] == "square"
    assert meta["controller_sha256"] == hashlib.sha256(ctrl.read_bytes()).hexdigest()
    assert rec.attachments["ctrl.json"] == ctrl.read_bytes()
    measure = int(round(0.1 * 300))
    assert np.all(np.isnan(rec.reference_v[:measure])) and np.all(rec.command_v[:measure] == 0)
    assert set(np.unique(rec.reference_v[measure:])) == {1.0, -1.0}
    # the loop follows the reference: at the end of every half period the hub angle is near
    # it (the controller does its job on the simulator, backlash and friction included)
    for end in (1.05, 2.05, 3.05, 3.99):
        k = int(np.searchsorted(rec.t, end)) - 1
        assert rec.hub_angle_v[k] == pytest.approx(rec.reference_v[k], abs=0.5), end
    # the operating point measured at the start is recorded: a metadata record (merged into
    # the metadata as operating_point.*) and a /rig/log entry at the tick it was known
    op = {k.split(".", 1)[1]: v for k, v in meta.items() if k.startswith("operating_point.")}
    assert op["tick"] == str(measure) and op["samples"] == str(measure)
    for name in ("motor_speed_v", "base_strain_v", "mid_strain_v"):
        assert float(op[name]) == pytest.approx(float(np.mean(getattr(rec, name)[:measure])))
    assert float(op["hub_angle_v"]) == 0.0
    entry = [e for e in rec.logs if e.name == "rig.operating_point"]
    assert len(entry) == 1 and "base_strain_v" in entry[0].message
    from mcap.reader import make_reader  # the official reader sees the record too

    with open(out, "rb") as fh:
        records = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    assert records["rig.operating_point"]["base_strain_v"] == op["base_strain_v"]
    code, stdout, err = run_rig(capsys, "info", out, "--json")
    assert code == 0, err
    judgement = json.loads(stdout)["judgement"]
    assert judgement["summary"]["switches"] >= 2
    assert judgement["summary"]["peak_command_v"] == pytest.approx(
        float(np.max(np.abs(rec.command_v))))


def test_closed_loop_takes_the_square_reference(tmp_path, capsys):
    out = tmp_path / "p.mcap"
    code, stdout, err = run_rig(capsys, "run", "closed-loop", "--gain", "1", "--duration", "3",
                                "--reference-signal", "square", "--period", "2", "--out", out)
    assert code == 0, err
    rec = read_recording(out)
    assert rec.metadata["reference_signal"] == "square" and rec.metadata["period_s"] == "2"
    half = rec.t < 1.0 - 1e-9
    assert np.all(rec.reference_v[half] == 3.0) and np.all(rec.reference_v[~half & (rec.t < 2)]
                                                           == -3.0)
    np.testing.assert_allclose(rec.command_v[1:50], (rec.reference_v - rec.hub_angle_v)[1:50],
                               atol=1e-9)
    assert "judgement over" in stdout
    code, _, err = run_rig(capsys, "run", "closed-loop", "--gain", "1", "--duration", "3",
                           "--period", "2", "--out", tmp_path / "q.mcap")
    assert code == 2 and "square" in one_sentence(err)


def test_safety_limits_the_controller_as_every_run(tmp_path):
    ctrl, _ = read_controller(write_controller(tmp_path / "c.json"))
    comp = Compensator(ctrl, ReferenceSpec("step", 3.0), 300.0)
    safety = SafetySupervisor(load_config("sim"), 300.0)
    comp.command_sample(0, 0.0, 0.0, 0.0, 0.0)
    for k in range(1, 40):
        u, _ = comp.command_sample(k, 0.0, 0.0, 0.0, 0.0)
        cmd, _ = safety.limit(u)
        comp.applied(cmd)
    assert safety.counters.limited > 0  # a 3 V step with the arm held asks for more than 5 A
