"""Time stepping of the simulated rig, one loop period at a time.

Three propagators, each exact (zero-order hold, paper eq. 5) for the linear
dynamics it covers:

* **linear** -- no backlash and no Coulomb friction: the discrete model of
  :func:`sim_backend.linear.discrete_model`, so the ``linear`` setting gives the
  outputs of ``scipy.signal.dlsim`` to rounding.
* **engaged** -- gear teeth in contact: the same coupled model with a second
  input, the Coulomb friction torque on the motor. That torque is held over the
  step and chosen implicitly: the torque that stops the shaft by the step's end
  if it is within +-T_c, else +-T_c (stiction and sliding, no chattering).
* **free** -- teeth apart in the backlash dead band: motor and hub move
  separately (:func:`sim_backend.linear.free_system`), in ``substeps`` sub-steps
  near a flank. A closing gap ends in a rigid, inelastic impact (the angular
  impulse that equalises motor and hub speed) and the engaged propagator takes
  over; the teeth part again when the torque through the gear changes sign.

Speed: each step is one matrix-vector product on a buffer that holds the state,
the input slots, the four sensor outputs and the gear torque, so a tick costs a
couple of numpy calls and a few scalar operations. The current limit clips the
amplifier current at the start of each (sub-)step. Sensors add seeded white
noise and 12-bit +-10 V quantisation when enabled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from rig.errors import ConfigError
from sim_backend import linear
from sim_backend.params import SimParams

_NOISE_BLOCK = 4096
#: a shaft slower than this (rad/s) at the start of a step counts as at rest
_AT_REST = 1e-9


@dataclass(frozen=True)
class _Step:
    """One propagator for one step length.

    ``g`` maps the buffer ``[x, i_cmd, t_motor, t_hub, y(4), torque]`` at the step's
    start to the buffer at its end (input slots come back as 0): the state, the
    current command (A), the friction torque on the motor and the end-stop torque
    on the hub (N m), the four sensor voltages and the torque through the gear.
    ``speed_row`` gives the end-of-step speed where friction acts with
    ``t_motor = 0``; ``speed_per_tf`` its change per unit friction torque.
    """

    g: np.ndarray
    speed_row: np.ndarray
    speed_per_tf: float


def _step(a: np.ndarray, b2: np.ndarray, c: np.ndarray, torque: np.ndarray | None,
          speed_index: int, h: float) -> _Step:
    nx = a.shape[0]
    ad, bd = linear.zoh(a, b2, h)
    size = nx + 3 + 4 + 1
    g = np.zeros((size, size))
    g[:nx, :nx], g[:nx, nx:nx + 3] = ad, bd
    g[nx + 3:nx + 7, :nx], g[nx + 3:nx + 7, nx:nx + 3] = c @ ad, c @ bd
    if torque is not None:
        g[nx + 7, :nx] = torque[:nx] @ ad
        g[nx + 7, nx:nx + 3] = torque[:nx] @ bd + torque[nx:]
    return _Step(g, g[speed_index].copy(), float(g[speed_index, nx + 1]))


@dataclass(frozen=True)
class _Compiled:
    """Everything precomputed for one (params, dt)."""

    lin_g: np.ndarray  # [x, u_volts, y(4)] -> next
    eng_tick: _Step
    eng_sub: _Step
    eng_rest: tuple[_Step, ...]  # engaged steps of j sub-steps, j = 0 .. substeps
    free_tick: _Step
    free_sub: _Step
    c_eng: np.ndarray
    c_free: np.ndarray
    torque: np.ndarray
    hub_impulse: np.ndarray
    j_w: float


@lru_cache(maxsize=16)
def _compile(p: SimParams, dt: float) -> _Compiled:
    a, b, c, _ = linear.discrete_model(p, dt)
    nx = a.shape[0]
    lin = np.zeros((nx + 5, nx + 5))
    lin[:nx, :nx], lin[:nx, nx] = a, b[:, 0]
    lin[nx + 1:, :nx], lin[nx + 1:, nx] = c @ a, c @ b[:, 0]
    ae, be, ce, torque = linear.engaged_system(p)
    af, bf, cf, hub_impulse = linear.free_system(p)
    nq = p.n_modes + 1
    h = dt / p.substeps
    return _Compiled(
        lin_g=lin,
        eng_tick=_step(ae, be, ce, torque, nq, dt), eng_sub=_step(ae, be, ce, torque, nq, h),
        eng_rest=tuple(_step(ae, be, ce, torque, nq, j * h) for j in range(p.substeps + 1)),
        free_tick=_step(af, bf, cf, None, 2 * nq, dt), free_sub=_step(af, bf, cf, None, 2 * nq, h),
        c_eng=ce, c_free=cf, torque=torque, hub_impulse=hub_impulse,
        j_w=p.gear_ratio ** 2 * p.motor_inertia_kg_m2,
    )


def _quantiser(bits: int, range_v: float) -> tuple[float, int, int]:
    lsb = 2.0 * range_v / (1 << bits)
    return lsb, -(1 << (bits - 1)), (1 << (bits - 1)) - 1


class RigPhysics:
    """The simulated rig's physics: hold a command for one period, read the sensors.

    ``advance(u)`` holds ``u`` (DAC-quantised if enabled) for one period ``dt``
    and integrates; ``sensors()`` returns the four channel voltages of the
    current state (noise and ADC quantisation if enabled; the same values until
    the next ``advance``). With :meth:`SimParams.linear` and the rig at rest the
    outputs are those of :func:`sim_backend.linear.discrete_model`.
    """

    def __init__(self, params: SimParams, dt: float = 1.0 / 300.0,
                 seed: int | None = None) -> None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ConfigError(f"the simulator time step must be positive, not {dt}")
        self.params = params
        self.dt = float(dt)
        self.seed = params.seed if seed is None else int(seed)
        self._m = _compile(params, self.dt)
        p = params
        nq = p.n_modes + 1
        self._nq = nq
        self._nx = 2 * nq + 1 + (1 if p.tach_filter else 0)  # engaged / linear state size
        self._kv = p.volts_per_amp
        self._imax = p.amp_current_limit_a if p.current_limit else math.inf
        self._tc = p.motor_coulomb_nm * p.gear_ratio if p.coulomb else 0.0
        self._half = p.backlash_rad / 2.0 if p.backlash else 0.0
        self._stop_at = math.radians(p.end_stop_deg) if p.end_stops else math.inf
        self._stop_k = p.end_stop_nm_per_rad
        self._adc = _quantiser(p.adc_bits, p.adc_range_v)
        self._dac = _quantiser(p.dac_bits, p.dac_range_v)
        sig = (p.noise_angle_v, p.noise_speed_v, p.noise_base_strain_v, p.noise_mid_strain_v)
        self._sigma = np.array(sig) if p.noise else None
        self.reset()

    # ---- state ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to rest at zero angle (gear centred in its dead band), tick 0, noise restarted."""
        p = self.params
        self._tick = 0
        self._u = 0.0
        self._side = 0.0  # +1 / -1: teeth in contact on that flank
        if not (p.backlash or p.coulomb or p.end_stops):
            self._set_mode("linear", np.zeros(self._m.lin_g.shape[0]))
        elif self._half > 0:
            self._set_mode("free", np.zeros(self._m.free_tick.g.shape[0]))
        else:
            self._set_mode("engaged", np.zeros(self._m.eng_tick.g.shape[0]))
        self._rng = np.random.default_rng(self.seed)
        self._noise: list[list[float]] = []
        self._noise_block = -1
        self._cache_tick = -1
        self._cache: list[float] = [0.0] * 4

    def _set_mode(self, mode: str, buf: np.ndarray) -> None:
        self._mode, self._s = mode, buf
        nxf = self._nx + 2
        self._yi = {"linear": self._nx + 1, "engaged": self._nx + 3, "free": nxf + 3}[mode]

    @property
    def time_s(self) -> float:
        return self._tick * self.dt

    @property
    def tick(self) -> int:
        return self._tick

    @property
    def mode(self) -> str:
        """``linear``, ``engaged`` (teeth in contact) or ``free`` (in the dead band)."""
        return self._mode

    @property
    def state(self) -> np.ndarray:
        """Physical state, laid out as :func:`sim_backend.linear.state_names` says."""
        s, nq = self._s, self._nq
        if self._mode != "free":
            return s[:self._nx].copy()
        return np.concatenate((s[:2 * nq], s[2 * nq + 2:self._nx + 2]))

    def set_state(self, x: np.ndarray) -> None:
        """Put the rig in physical state ``x`` (the layout of :attr:`state`); in the
        dead band the motor is given the hub's speed and the gap is kept."""
        x = np.asarray(x, dtype=float).ravel()
        if x.shape != (self._nx,):
            raise ValueError(f"a state of the simulated rig has {self._nx} entries, not {x.size}")
        s, nq, nx, m = self._s, self._nq, self._nx, self._m
        if self._mode == "linear":
            s[:nx], s[nx + 1:nx + 5] = x, m.c_eng @ x
        elif self._mode == "engaged":
            s[:nx], s[nx + 3:nx + 7] = x, m.c_eng @ x
        else:
            s[:2 * nq], s[2 * nq], s[2 * nq + 2:nx + 2] = x[:2 * nq], x[nq], x[2 * nq:]
            s[nx + 5:nx + 9] = m.c_free @ s[:nx + 2]
        self._cache_tick = -1

    @property
    def gap_rad(self) -> float:
        """Motor (through the gear) minus hub angle, rad at the hub; within +-backlash/2."""
        if self._mode == "free":
            return float(self._s[2 * self._nq + 1])
        return self._side * self._half

    def hub_angle_deg(self) -> float:
        return math.degrees(float(self._s[0]))

    def motor_speed_rad_s(self) -> float:
        """Motor shaft speed (before the tachometer filter)."""
        i = 2 * self._nq if self._mode == "free" else self._nq
        return float(self._s[i]) * self.params.gear_ratio

    def motor_angle_rad(self) -> float:
        """Motor shaft angle: the gear ratio times (hub angle + gap)."""
        return self.params.gear_ratio * (float(self._s[0]) + self.gap_rad)

    def motor_current_a(self) -> float:
        """Motor current now, for the command being held (after the amplifier limit)."""
        ie = float(self.state[2 * self._nq])
        return min(self._imax, max(-self._imax, self._u / self._kv - ie))

    # ---- stepping --------------------------------------------------------------------------
    def advance(self, command_v: float) -> None:
        """Hold ``command_v`` for one period ``dt`` and integrate the physics."""
        u = float(command_v)
        if not math.isfinite(u):
            raise ValueError(f"the command must be a finite number of volts, not {command_v}")
        if self.params.quantization:
            lsb, lo, hi = self._dac
            k = round(u / lsb)
            u = (hi if k > hi else lo if k < lo else k) * lsb
        self._u = u
        mode = self._mode
        if mode == "linear":
            s = self._s
            nx = self._nx
            if self._imax < math.inf:
                ie = s.item(2 * self._nq)
                u = (min(self._imax, max(-self._imax, u / self._kv - ie)) + ie) * self._kv
            s[nx] = u
            self._s = self._m.lin_g.dot(s)
        elif mode == "engaged":
            self._s = self._engaged(self._s, u / self._kv, self._m.eng_tick)
            if self._half > 0:
                self._check_separation()
        else:
            self._free_tick(u / self._kv)
        self._tick += 1

    def _engaged(self, s: np.ndarray, ir: float, step: _Step) -> np.ndarray:
        """One engaged step on buffer ``s`` (state in ``s[:nx]``)."""
        nx = self._nx
        if self._imax < math.inf:
            ie = s.item(2 * self._nq)
            ir = min(self._imax, max(-self._imax, ir - ie)) + ie
        s[nx] = ir
        s[nx + 1] = 0.0
        theta = s.item(0)
        s[nx + 2] = self._stop_torque(theta) if abs(theta) > self._stop_at else 0.0
        tc = self._tc
        if tc > 0:
            tf = -step.speed_row.dot(s) / step.speed_per_tf
            if -tc < tf < tc and abs(s.item(self._nq)) < _AT_REST:
                # stiction: a shaft at rest that stays at rest keeps its angle exactly
                s[nx + 1] = tf
                out = step.g.dot(s)
                out[0] = theta
                return out
            s[nx + 1] = tc if tf > tc else -tc if tf < -tc else tf
        return step.g.dot(s)

    def _stop_torque(self, theta: float) -> float:
        """The wound-up cables push the hub back beyond +-end_stop_deg."""
        over = abs(theta) - self._stop_at
        if over <= 0.0:
            return 0.0
        return -self._stop_k * over if theta > 0 else self._stop_k * over

    def _check_separation(self) -> None:
        """The teeth part when the torque through the gear would pull instead of push."""
        s = self._s
        if s.item(self._nx + 7) * self._side < 0.0:
            nq, nx = self._nq, self._nx
            f = np.zeros(self._m.free_tick.g.shape[0])
            f[:2 * nq] = s[:2 * nq]
            f[2 * nq] = s[nq]
            f[2 * nq + 1] = self._side * self._half
            f[2 * nq + 2:nx + 2] = s[2 * nq:nx]
            f[nx + 5:nx + 9] = s[nx + 3:nx + 7]
            self._side = 0.0
            self._set_mode("free", f)

    def _free(self, s: np.ndarray, ir: float, step: _Step) -> np.ndarray:
        nq, nxf = self._nq, self._nx + 2
        if self._imax < math.inf:
            ie = s.item(2 * nq + 2)
            ir = min(self._imax, max(-self._imax, ir - ie)) + ie
        s[nxf] = ir
        s[nxf + 1] = 0.0
        s[nxf + 2] = self._stop_torque(s.item(0))
        tc = self._tc
        if tc > 0:
            tf = -step.speed_row.dot(s) / step.speed_per_tf
            if -tc < tf < tc and abs(s.item(2 * nq)) < _AT_REST:
                # stiction: the motor shaft keeps its angle, so the gap takes up the hub's move
                motor = s.item(0) + s.item(2 * nq + 1)
                s[nxf + 1] = tf
                out = step.g.dot(s)
                out[2 * nq + 1] = motor - out.item(0)
                return out
            s[nxf + 1] = tc if tf > tc else -tc if tf < -tc else tf
        return step.g.dot(s)

    def _free_tick(self, ir: float) -> None:
        m, nq, half = self._m, self._nq, self._half
        iw, ig = 2 * nq, 2 * nq + 1
        s = self._s
        # first try the whole tick in one step: good if neither its end nor the turning
        # point of the gap (quadratic over the tick) reached a flank
        g0, r0 = s.item(ig), s.item(iw) - s.item(nq)
        nxt = self._free(s.copy(), ir, m.free_tick)
        g1, r1 = nxt.item(ig), nxt.item(iw) - nxt.item(nq)
        if abs(g1) < half:
            if r0 * r1 >= 0.0 or abs(g0 - 0.5 * r0 * r0 * self.dt / (r1 - r0)) < half:
                self._s = nxt
                return
        steps = self.params.substeps
        for j in range(steps):
            s = self._free(s, ir, m.free_sub)
            gap = s.item(ig)
            if abs(gap) >= half:
                side = 1.0 if gap > 0 else -1.0
                s[ig] = side * half
                rel = s.item(iw) - s.item(nq)
                if rel * side > 0:
                    self._impact(s, side, rel, ir, steps - j - 1)
                    return
        self._s = s

    def _impact(self, f: np.ndarray, side: float, rel: float, ir: float, steps_left: int) -> None:
        """Rigid inelastic contact: the impulse that makes motor and hub speeds equal,
        then the rest of the tick engaged."""
        m, nq, nx = self._m, self._nq, self._nx
        impulse = rel / (1.0 / m.j_w + m.hub_impulse[0])
        f[nq:2 * nq] += impulse * m.hub_impulse
        e = np.zeros(m.eng_tick.g.shape[0])
        e[:2 * nq] = f[:2 * nq]
        e[2 * nq:nx] = f[2 * nq + 2:nx + 2]
        self._side = side
        self._set_mode("engaged", e)
        if steps_left == 0:
            # outputs and gear torque of the state just after the impact
            e[nx + 3:nx + 7] = m.c_eng @ e[:nx]
            e[nx + 7] = m.torque[:nx] @ e[:nx] + m.torque[nx] * ir
        if steps_left:
            e = self._engaged(e, ir, m.eng_rest[steps_left])
        self._s = e
        self._check_separation()

    # ---- sensors ---------------------------------------------------------------------------
    def _noise_row(self, k: int) -> list[float]:
        block = k // _NOISE_BLOCK
        while self._noise_block < block:
            self._noise = (self._rng.standard_normal((_NOISE_BLOCK, 4)) * self._sigma).tolist()
            self._noise_block += 1
        return self._noise[k - block * _NOISE_BLOCK]

    def sensor_list(self) -> list[float]:
        """:meth:`sensors` as a list of four floats (cheaper for a per-tick caller)."""
        if self._cache_tick == self._tick:
            return list(self._cache)
        yi = self._yi
        a, b, c, d = self._s[yi:yi + 4].tolist()
        if self._sigma is not None:
            k = self._tick - self._noise_block * _NOISE_BLOCK
            e = self._noise[k] if 0 <= k < _NOISE_BLOCK else self._noise_row(self._tick)
            a, b, c, d = a + e[0], b + e[1], c + e[2], d + e[3]
        if self.params.quantization:
            lsb, lo, hi = self._adc
            ka, kb, kc, kd = round(a / lsb), round(b / lsb), round(c / lsb), round(d / lsb)
            a = (hi if ka > hi else lo if ka < lo else ka) * lsb
            b = (hi if kb > hi else lo if kb < lo else kb) * lsb
            c = (hi if kc > hi else lo if kc < lo else kc) * lsb
            d = (hi if kd > hi else lo if kd < lo else kd) * lsb
        y = [a, b, c, d]
        self._cache, self._cache_tick = y, self._tick
        return list(y)

    def sensors(self) -> np.ndarray:
        """``[hub_angle_v, motor_speed_v, base_strain_v, mid_strain_v]`` of the current state."""
        return np.array(self.sensor_list())

    def run(self, commands: np.ndarray) -> np.ndarray:
        """Open-loop batch from the current state: ``Y[k] = sensors()`` then
        ``advance(commands[k])`` -- the same numbers as the per-tick calls."""
        u = np.asarray(commands, dtype=float).ravel().tolist()
        out = []
        for uk in u:
            out.append(self.sensor_list())
            self.advance(uk)
        return np.array(out).reshape(len(u), 4)
