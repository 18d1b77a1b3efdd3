"""An observer-based (LQG) controller designed from an identified model.

The model (``docs/model-file.md``) is ``x(k+1) = A x + B u``, ``y = C x`` with the
command ``u`` and the rig's outputs ``y`` in volts. The design has two halves, each
solved by python-control (no Riccati solver of our own):

* the regulator, ``control.dlqr``: state weight ``C' W C`` (``W`` = the output
  weights: hub angle, motor speed, strains) plus ``q_integral`` on the integral of the
  hub-angle error when tracking is ``integral``, and ``r_effort`` on the command;
* the estimator, ``control.dlqe``: a Kalman filter for process noise entering with
  the command (``process_noise`` volts, standard deviation), a small white disturbance
  on every state (``state_noise``, scaled to volts at the outputs: model uncertainty) and
  measurement noise on the outputs it reads (``estimator_noise`` volts each).

The estimator runs in "current" form (the command of tick k uses the measurement of
tick k, which the loop reads before it writes): ``x_c = x_p + M (y - C x_p)`` with
``M = P C' (C P C' + R)^-1`` from dlqe's ``P`` (so ``L = A M`` is dlqe's gain and the
estimator's poles are dlqe's). The reference enters as a feed-forward to the steady
state that holds the hub angle at the reference (``x_r``, ``u_r`` from ``A x_r + B u_r
= x_r``, ``C_angle x_r = 1``), and, with ``integral`` tracking, through the integral
of ``angle - reference``.

The command is rolled off above ``rolloff_hz`` (first order, 4 Hz by default): the
design's plant is the model behind the filter ``u = alpha w + (1 - alpha) v``,
``w(k+1) = u(k)``, so the regulator's gain is ``v = -K [x; w; xi]`` and the filter's
state is the previous applied command. Without it the compensator's gain at the arm's
third bending mode (48 Hz on the simulated rig), which the identified models do not
contain (the paper's 50 Hz low-pass hides it), excites that mode: spillover.

The compensator (from ``[reference, y_used...]`` to the command) is what
``rig.recording.controller_file`` stores; its anti-windup column ``E`` feeds back the
difference between the command the safety layer let through and the computed one:
the estimator is told the command actually applied and the integrator is
back-calculated so it does not wind up while the command is limited.

Examples
--------
>>> import numpy as np, ident
>>> dt = 0.01
>>> a = np.array([[1.0, dt], [0.0, 0.95]]); b = np.array([[0.0], [dt]])
>>> c = np.array([[1.0, 0.0], [0.0, 1.0]])
>>> m = ident.Model(a, b, c, np.zeros((2, 1)), dt, ("u",), ("angle", "speed"))
>>> d = design_lqg(m, DesignWeights(q_outputs={"angle": 100.0}), angle_output="angle")
>>> bool(np.all(np.abs(d.closed_loop_poles) < 1))
True
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import IdentError
from .modal import freq_damping
from .model_file import Model

from .choices import (  # noqa: E402 - the command line's defaults, importable without numpy
    ANGLE,
    DEFAULT_ANGLE_NOISE,
    DEFAULT_INTEGRAL_LEAK_S,
    DEFAULT_OTHER_NOISE,
    DEFAULT_PROCESS_NOISE,
    DEFAULT_Q_ANGLE,
    DEFAULT_Q_INTEGRAL,
    DEFAULT_Q_STRAIN,
    DEFAULT_R_EFFORT,
    DEFAULT_ROLLOFF_HZ,
    DEFAULT_STATE_NOISE,
    STRAINS,
    TRACKING,
)


def default_weights(outputs: Sequence[str], angle_output: str = ANGLE) -> DesignWeights:
    """The default weights for a model with these outputs (the rig's names get theirs)."""
    q = {angle_output: DEFAULT_Q_ANGLE}
    q.update({s: DEFAULT_Q_STRAIN for s in STRAINS if s in outputs})
    return DesignWeights(q_outputs={k: v for k, v in q.items() if k in outputs},
                         r_effort=DEFAULT_R_EFFORT, q_integral=DEFAULT_Q_INTEGRAL,
                         process_noise=DEFAULT_PROCESS_NOISE,
                         state_noise=DEFAULT_STATE_NOISE,
                         estimator_noise={s: DEFAULT_ANGLE_NOISE if s == angle_output
                                          else DEFAULT_OTHER_NOISE for s in outputs})


class DesignError(IdentError, ValueError):
    """A controller cannot be designed from this model with these weights."""


@dataclass(frozen=True)
class DesignWeights:
    """What a user tunes.

    Attributes
    ----------
    q_outputs : mapping
        Output name -> weight on its square (per V^2) in the regulator's cost.
    r_effort : float
        Weight on the command's square (per V^2).
    q_integral : float
        Weight on the square of the integral of the hub-angle error (per V^2 s^2);
        used with integral tracking.
    process_noise : float
        Standard deviation (V) of the disturbance entering with the command, for the
        estimator.
    estimator_noise : float or mapping
        Standard deviation (V) of the measurement noise of each output the estimator
        reads (one number for all, or output name -> number).
    state_noise : float
        Standard deviation (V) of a white disturbance on every state the outputs read, each
        scaled to move the outputs by this much (:func:`state_noise_input`; 0: none).
        Model uncertainty: without it the estimate of a mode the command hardly drives (an
        identified model's spurious, lightly damped pairs) runs on the model alone and
        rings in the compensator.
    """

    q_outputs: Mapping[str, float] = field(default_factory=dict)
    r_effort: float = 1.0
    q_integral: float = 10.0
    process_noise: float = 1.0
    estimator_noise: float | Mapping[str, float] = 0.01
    state_noise: float = 0.0

    def to_json(self) -> dict[str, Any]:
        noise = self.estimator_noise
        return {"q_outputs": dict(self.q_outputs), "r_effort": self.r_effort,
                "q_integral": self.q_integral, "process_noise": self.process_noise,
                "state_noise": self.state_noise,
                "estimator_noise": dict(noise) if isinstance(noise, Mapping) else noise}


@dataclass(frozen=True)
class Design:
    """The result of :func:`design_lqg`: gains, compensator and predicted poles.

    The compensator is ``z(k+1) = Ac z + Bc v + Ec (u_applied - u)``,
    ``u = Cc z + Dc v``, ``v = [reference, y_used...]``; its state is the estimator's
    predicted state followed (integral tracking) by the integral of the angle error.
    """

    Ac: np.ndarray
    Bc: np.ndarray
    Cc: np.ndarray
    Dc: np.ndarray
    Ec: np.ndarray
    dt: float
    inputs: tuple[str, ...]
    tracking: str
    K: np.ndarray
    L: np.ndarray
    M: np.ndarray
    estimator_A: np.ndarray
    estimator_C: np.ndarray
    open_loop_poles: np.ndarray
    regulator_poles: np.ndarray
    estimator_poles: np.ndarray
    closed_loop_poles: np.ndarray
    weights: DesignWeights
    #: the command's roll-off corner, Hz (None: none)
    rolloff_hz: float | None = None
    #: the time constant of the integral's leak, s (None: a pure integrator)
    integral_leak_s: float | None = None

    @property
    def stable(self) -> bool:
        return bool(np.all(np.abs(self.closed_loop_poles) < 1.0))

    def pole_table(self, which: str) -> list[dict[str, Any]]:
        """``open_loop``, ``closed_loop``, ``regulator`` or ``estimator`` poles as rows."""
        return pole_rows(getattr(self, f"{which}_poles"), self.dt)


def pole_rows(poles: np.ndarray, dt: float) -> list[dict[str, Any]]:
    """Poles as ``{"re", "im", "abs", "freq_hz", "zeta"}`` rows (one row per pair, im >= 0),
    by frequency from high to low then real poles by magnitude, as the paper orders modes."""
    rows = []
    for p in poles:
        p = complex(p)
        if p.imag < -1e-12:
            continue
        if abs(p.imag) <= 1e-12:
            rows.append({"re": p.real, "im": 0.0, "abs": abs(p), "freq_hz": None, "zeta": None})
        else:
            f, z = freq_damping(p, dt)
            rows.append({"re": p.real, "im": p.imag, "abs": abs(p), "freq_hz": float(f),
                         "zeta": float(z)})
    rows.sort(key=lambda r: (r["freq_hz"] is None, -(r["freq_hz"] or r["abs"]),
                             -r["abs"]))
    return rows


def _positive(name: str, value: float, zero_ok: bool = True) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0 or (value == 0 and not zero_ok):
        raise DesignError(f"`{name}` must be a {'non-negative' if zero_ok else 'positive'} "
                          f"finite number, got {value}", parameter=name)
    return value


def design_lqg(model: Model, weights: DesignWeights | None = None, *,
               tracking: str = "integral", outputs: Sequence[str] | None = None,
               angle_output: str = ANGLE, anti_windup: float = 0.5,
               rolloff_hz: float | None = DEFAULT_ROLLOFF_HZ,
               integral_leak_s: float | None = DEFAULT_INTEGRAL_LEAK_S) -> Design:
    """Design an LQG controller for ``model`` (single input) that tracks ``angle_output``.

    Parameters
    ----------
    model : Model
        The identified model (one input, the command).
    weights : DesignWeights
        Regulator and estimator weights; default: 1 on the hub angle, nothing else.
    tracking : {"integral", "feedforward"}
        Integral action on the angle error (with the feed-forward) or feed-forward only.
    outputs : sequence of str, optional
        The outputs the estimator reads (default: all of the model's).
    angle_output : str
        The output that follows the reference.
    anti_windup : float
        Share (0..1] of a limited command's excess that one tick of back-calculation
        takes off the integrator.
    rolloff_hz : float or None
        Corner frequency of the command's first-order roll-off (None: none).
    integral_leak_s : float or None
        Time constant (s) of a leak on the integral of the angle error (integral
        tracking): ``xi(k+1) = lambda xi + dt e`` with ``lambda = exp(-dt / leak)``
        (None: a pure integrator, ``lambda = 1``). The regulator is designed with it.

    Returns
    -------
    Design

    Raises
    ------
    DesignError
        A model with more than one input, an unknown output name, weights that are not
        finite and non-negative, a plant the regulator or estimator cannot stabilise, or
        a predicted closed loop that is unstable (the message gives the worst pole).
    """
    import control

    weights = weights or DesignWeights(q_outputs={angle_output: 1.0})
    if model.r != 1:
        raise DesignError(f"the design needs a model with one input (the command), this one "
                          f"has {model.r}", parameter="model")
    if tracking not in TRACKING:
        raise DesignError(f"`tracking` must be integral or feedforward, not {tracking!r}",
                          parameter="tracking")
    names = list(model.outputs)
    if angle_output not in names:
        raise DesignError(f"the model has no output {angle_output} to track (outputs: "
                          f"{', '.join(names)})", parameter="angle_output")
    used = list(outputs) if outputs else names
    unknown = [s for s in used if s not in names]
    if unknown or len(set(used)) != len(used):
        raise DesignError(f"`outputs` must name distinct outputs of the model "
                          f"({', '.join(names)}), got {', '.join(used)}", parameter="outputs")
    for k, v in weights.q_outputs.items():
        if k not in names:
            raise DesignError(f"a weight names {k}, which is not an output of the model "
                              f"({', '.join(names)})", parameter="weights")
        _positive(f"weight of {k}", v)
    r_eff = _positive("r_effort", weights.r_effort, zero_ok=False)
    q_int = _positive("q_integral", weights.q_integral)
    w_proc = _positive("process_noise", weights.process_noise, zero_ok=False)
    w_state = _positive("state_noise", weights.state_noise)
    noise = weights.estimator_noise
    noise_of = {s: _positive("estimator_noise", noise[s] if isinstance(noise, Mapping)
                             and s in noise else (noise if not isinstance(noise, Mapping)
                                                  else 0.01), zero_ok=False) for s in used}
    if rolloff_hz is not None and not (math.isfinite(rolloff_hz)
                                       and 0 < rolloff_hz < 0.5 / model.dt):
        raise DesignError(f"`rolloff_hz` must lie between 0 and the Nyquist frequency "
                          f"{0.5 / model.dt:g} Hz, got {rolloff_hz}", parameter="rolloff_hz")
    if integral_leak_s is not None and not (math.isfinite(integral_leak_s)
                                            and integral_leak_s > 0):
        raise DesignError(f"`integral_leak_s` must be a positive number of seconds, got "
                          f"{integral_leak_s}", parameter="integral_leak_s")
    if not 0 < anti_windup <= 1:
        raise DesignError(f"`anti_windup` must lie in (0, 1], got {anti_windup}",
                          parameter="anti_windup")

    a, b, c = (np.array(x, dtype=float) for x in (model.A, model.B, model.C))
    n, dt = model.n, model.dt
    ia = names.index(angle_output)
    c_angle = c[ia:ia + 1]
    sel = [names.index(s) for s in used]
    c_used = c[sel]

    w = np.diag([float(weights.q_outputs.get(s, 0.0)) for s in names])
    q = c.T @ w @ c
    # a tiny weight on every state keeps dlqr's problem well posed for states the outputs
    # hardly see (it changes the gains negligibly)
    q = q + 1e-9 * max(1.0, float(np.trace(q)) / n) * np.eye(n)
    q = 0.5 * (q + q.T)

    # the steady state that holds the angle at 1 V (x_r, u_r): [A - I, B; C_a, 0] [x; u] = [0; 1]
    lhs = np.block([[a - np.eye(n), b], [c_angle, np.zeros((1, 1))]])
    rhs = np.zeros(n + 1)
    rhs[-1] = 1.0
    try:
        sol = np.linalg.solve(lhs, rhs)
    except np.linalg.LinAlgError:
        raise DesignError("the model's hub angle cannot be held at a reference by a constant "
                          "command (a zero at z = 1 from command to angle)",
                          parameter="model") from None
    x_r, u_r = sol[:n], float(sol[n])

    integral = tracking == "integral"
    leak = math.exp(-model.dt / integral_leak_s) if integral_leak_s is not None else 1.0
    # the command's roll-off: u = alpha w + (1 - alpha) v, w(k+1) = u(k), so w is the
    # previous applied command (known to the compensator) and the plant sees v low-passed
    filtered = rolloff_hz is not None
    alpha = math.exp(-2 * math.pi * rolloff_hz * dt) if filtered else 0.0
    g = 1.0 - alpha
    nw, ni = (1 if filtered else 0), (1 if integral else 0)
    ns = n + nw + ni
    aa = np.zeros((ns, ns))
    ba = np.zeros((ns, 1))
    qa = np.zeros((ns, ns))
    aa[:n, :n], ba[:n] = a, g * b
    qa[:n, :n] = q
    if filtered:
        aa[:n, n:n + 1] = alpha * b
        aa[n, n], ba[n, 0] = alpha, g
        qa[n, n] = 1e-9 * max(1.0, float(np.trace(q)) / n)
    if integral:
        aa[-1, :n], aa[-1, -1] = dt * c_angle[0], leak
        qa[-1, -1] = max(q_int, 1e-12)
    try:
        k, _, reg_poles = control.dlqr(aa, ba, qa, np.array([[r_eff]]))
    except Exception as exc:  # python-control raises ValueError or its own ControlArgument
        raise DesignError(f"the regulator cannot be designed ({_reason(exc)}): is every unstable "
                          f"mode of the model reachable from the command?",
                          parameter="model") from None
    k = np.asarray(k, dtype=float).reshape(1, -1)
    kx, kw, ki = k[:, :n], k[:, n:n + nw], k[:, n + nw:]

    # the disturbances the estimator expects: w_proc with the command and, when asked, one
    # on every state the outputs read, scaled so that it moves them by w_state volts:
    # G = [B, diag(1 / |C_i|)] (C_i: state i's column of the outputs read), Qn = diag(w_proc^2,
    # w_state^2 I). The scaling keeps the choice independent of each state's unit.
    g_noise, qn = b, np.array([[w_proc ** 2]])
    if w_state > 0:
        g_noise, qn = state_noise_input(b, c_used, w_proc, w_state)
    rn = np.diag([noise_of[s] ** 2 for s in used])
    try:
        l_gain, p_cov, est_poles = control.dlqe(a, g_noise, c_used, qn, rn)
    except Exception as exc:
        raise DesignError(f"the estimator cannot be designed ({_reason(exc)}): is every "
                          f"unstable mode seen by the outputs {', '.join(used)}?",
                          parameter="outputs") from None
    p_cov = np.asarray(p_cov, dtype=float)
    m_gain = p_cov @ c_used.T @ np.linalg.inv(c_used @ p_cov @ c_used.T + rn)
    if integral and angle_output not in used:
        raise DesignError(f"integral tracking needs the estimator to read {angle_output}",
                          parameter="outputs")

    # the compensator, state z = [x_p; w (roll-off); xi (integral)]; v = -K s + N r with the
    # current estimate x_c = (I - M C) x_p + M y, and u = alpha w + g v
    nu = len(used)
    nz = ns
    i_mc = np.eye(n) - m_gain @ c_used
    cc = np.zeros((1, nz))
    cc[:, :n] = -g * kx @ i_mc
    if filtered:
        cc[0, n] = alpha - g * float(kw[0, 0])
    if integral:
        cc[0, -1] = -g * float(ki[0, 0])
    n_ref = u_r + float((kx @ x_r).item()) + (float(kw[0, 0]) * u_r if filtered else 0.0)
    dc = np.zeros((1, 1 + nu))
    dc[0, 0] = g * n_ref
    dc[:, 1:] = -g * kx @ m_gain
    ac = np.zeros((nz, nz))
    bc = np.zeros((nz, 1 + nu))
    ac[:n, :n] = a @ i_mc
    bc[:n, 1:] = a @ m_gain
    ac[:n, :] += b @ cc
    bc[:n, :] += b @ dc
    ec = np.zeros((nz, 1))
    ec[:n, 0] = b[:, 0]
    if filtered:
        ac[n, :], bc[n, :], ec[n, 0] = cc[0], dc[0], 1.0  # w(k+1) = the applied command
    if integral:
        ac[-1, -1] = leak
        bc[-1, 0] = -dt
        bc[-1, 1 + used.index(angle_output)] = dt
        # back-calculation: a command limited by du = u_applied - u moves the integrator so
        # that its share of the command takes anti_windup * du back (docs/controller-file.md)
        gi = g * float(ki[0, 0])
        ec[-1, 0] = -anti_windup / gi if abs(gi) > 0 else 0.0

    cl = closed_loop_poles(a, b, c_used, ac, bc, cc, dc)
    design = Design(ac, bc, cc, dc, ec, dt, ("reference_v", *used), tracking, k,
                    np.asarray(l_gain, dtype=float), m_gain, a, c_used,
                    np.linalg.eigvals(a), np.asarray(reg_poles), np.asarray(est_poles), cl,
                    weights, rolloff_hz, integral_leak_s if integral else None)
    worst = float(np.max(np.abs(cl)))
    if worst >= 1.0:
        exc = DesignError(f"the predicted closed loop is unstable (a pole of magnitude "
                          f"{worst:.6f}); change the weights or the model", parameter="model")
        exc.design = design  # the CLI prints its poles beside the refusal
        raise exc
    return design


def state_noise_input(b: np.ndarray, c_used: np.ndarray, process_noise: float,
                      state_noise: float) -> tuple[np.ndarray, np.ndarray]:
    """The estimator's disturbance input ``G`` and covariance ``Qn`` (for ``control.dlqe``).

    ``G = [B, diag(1 / |C_i|)]`` and ``Qn = diag(process_noise^2, state_noise^2, ...)``: the
    disturbance with the command plus one on every state ``i`` whose column ``C_i`` of the
    outputs read is not zero, scaled so that alone it moves those outputs by ``state_noise``
    volts (RMS over the outputs' norm). Rescaling a state (another unit) rescales its column
    of ``G`` alike, so the estimator does not depend on the states' units.
    """
    n = b.shape[0]
    col = np.linalg.norm(c_used, axis=0)
    seen = np.flatnonzero(col > 1e-12 * max(float(col.max(initial=0.0)), 1e-300))
    g_state = np.zeros((n, seen.size))
    g_state[seen, np.arange(seen.size)] = 1.0 / col[seen]
    return (np.hstack([b, g_state]),
            np.diag([process_noise ** 2] + [state_noise ** 2] * seen.size))


def closed_loop_poles(a: np.ndarray, b: np.ndarray, c_used: np.ndarray, ac: np.ndarray,
                      bc: np.ndarray, cc: np.ndarray, dc: np.ndarray) -> np.ndarray:
    """Poles of the plant ``(a, b, c_used)`` in a loop with the compensator (no limiting)."""
    by, dy = bc[:, 1:], dc[:, 1:]
    top = np.hstack([a + b @ dy @ c_used, b @ cc])
    bottom = np.hstack([by @ c_used, ac])
    return np.linalg.eigvals(np.vstack([top, bottom]))


def _reason(exc: Exception) -> str:
    text = " ".join(str(exc).split())
    return text[:160] or type(exc).__name__


def controller_file(design: Design, *, measure_s: float = 0.2,
                    offsets: Mapping[str, float | str] | None = None,
                    source: Mapping[str, Any] | None = None):
    """The design as a ``flexrig.controller/1`` object (``rig.recording.controller_file``).

    ``offsets`` default: the hub angle taken as measured (0 V offset, the reference is in
    potentiometer volts) and every other output's offset measured over the first
    ``measure_s`` seconds of the run (the identification removed those biases).
    """
    from rig.recording.controller_file import MEASURED, ControllerFile, OperatingPoint

    measured = design.inputs[1:]
    if offsets is None:
        offsets = {s: (0.0 if s == ANGLE else MEASURED) for s in measured}
    src = {"method": "lqg", "tool": "ident design", "tracking": design.tracking,
           "rolloff_hz": design.rolloff_hz, "integral_leak_s": design.integral_leak_s,
           "weights": design.weights.to_json(),
           "poles": {w: design.pole_table(w)
                     for w in ("open_loop", "closed_loop", "regulator", "estimator")}}
    src.update(source or {})
    try:
        return ControllerFile(design.Ac, design.Bc, design.Cc, design.Dc, design.Ec, design.dt,
                              design.inputs, design.estimator_A, design.estimator_C, design.L,
                              OperatingPoint(float(measure_s), dict(offsets)), design.tracking,
                              source=src)
    except ValueError as exc:  # the rig side's ControllerFileError: an unusable setting
        raise DesignError(str(exc), parameter="measure_s") from None
