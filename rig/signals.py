"""Open-loop excitation signals, seeded and reproducible.

Each signal is a function of the tick index, so the loop asks for one value a
tick and a test can ask for a whole sequence. ``varying-square`` is the paper's
choice (section 6): alternating +level / -level pulses whose durations are each
uniform at random in [0.25, 1.5] s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.errors import ConfigError

SIGNALS = ("varying-square", "square", "periodic-random", "random", "prbs", "chirp")


@dataclass(frozen=True)
class SignalSpec:
    kind: str
    level: float
    seed: int = 0
    rate_hz: float = 300.0
    #: square: half-period (one pulse) in s; periodic-random: period in s; prbs: bit time in s
    period_s: float | None = None
    min_pulse_s: float = 0.25
    max_pulse_s: float = 1.5
    #: periodic-random / chirp: highest frequency, Hz
    f_max_hz: float = 50.0
    #: chirp: sweep duration, s
    duration_s: float = 10.0


class Excitation:
    """A precomputed excitation sequence, extended on demand."""

    def __init__(self, spec: SignalSpec) -> None:
        if spec.kind not in SIGNALS:
            raise ConfigError(f"unknown signal '{spec.kind}': choose one of {', '.join(SIGNALS)}")
        if not np.isfinite(spec.level) or spec.level <= 0:
            raise ConfigError(f"the signal level must be a positive number of volts, "
                              f"not {spec.level}")
        self.spec = spec
        self._rng = np.random.default_rng(spec.seed)
        self._values = np.empty(0)
        self._ensure(int(spec.rate_hz * 10))

    # -- generation -------------------------------------------------------------------------
    def _ensure(self, n: int) -> None:
        if n <= self._values.size:
            return
        n = max(n, 2 * self._values.size)
        self._values = getattr(self, "_gen_" + self.spec.kind.replace("-", "_"))(n)

    def _pulses(self, n: int, durations: np.ndarray) -> np.ndarray:
        """Alternating +level/-level pulses with the given durations (s), first one positive."""
        ticks = np.round(durations * self.spec.rate_hz)
        edges = np.concatenate(([0], np.cumsum(ticks).astype(int)))
        signs = np.where(np.arange(durations.size) % 2 == 0, 1.0, -1.0)
        idx = np.searchsorted(edges, np.arange(n), side="right") - 1
        return self.spec.level * signs[idx]

    def _gen_varying_square(self, n: int) -> np.ndarray:
        if not hasattr(self, "_durations"):
            self._durations = np.empty(0)
        s = self.spec
        need = n / s.rate_hz
        while self._durations.sum() <= need:
            more = self._rng.uniform(s.min_pulse_s, s.max_pulse_s, size=64)
            self._durations = np.concatenate((self._durations, more))
        return self._pulses(n, self._durations)

    def _gen_square(self, n: int) -> np.ndarray:
        half = self.spec.period_s or 1.0
        count = int(np.ceil(n / (half * self.spec.rate_hz))) + 1
        return self._pulses(n, np.full(count, half))

    def _gen_periodic_random(self, n: int) -> np.ndarray:
        # random-phase multisine with a flat spectrum up to f_max, repeated each period
        s = self.spec
        if not hasattr(self, "_period"):
            p = int(round((s.period_s or 2.0) * s.rate_hz))
            k_max = max(1, int(s.f_max_hz * p / s.rate_hz))
            spectrum = np.zeros(p // 2 + 1, complex)
            spectrum[1:k_max + 1] = np.exp(2j * np.pi * self._rng.uniform(size=k_max))
            period = np.fft.irfft(spectrum, n=p)
            self._period = s.level * period / np.max(np.abs(period))
        reps = int(np.ceil(n / self._period.size))
        return np.tile(self._period, reps)[:n]

    def _blocks(self, n: int, block: int, draw) -> np.ndarray:
        # fixed-size blocks, each from its own seeded stream, so a value depends only on
        # (seed, tick) and never on how far ahead the sequence was requested
        count = -(-n // block)
        parts = [draw(np.random.default_rng([self.spec.seed, b]), block) for b in range(count)]
        return np.concatenate(parts)[:n]

    def _gen_random(self, n: int) -> np.ndarray:
        lvl = self.spec.level
        return self._blocks(n, 3000, lambda g, k: g.uniform(-lvl, lvl, size=k))

    def _gen_prbs(self, n: int) -> np.ndarray:
        bit = max(1, int(round((self.spec.period_s or 0.1) * self.spec.rate_hz)))
        lvl = self.spec.level
        bits = self._blocks(-(-n // bit), 1000, lambda g, k: g.choice([-lvl, lvl], size=k))
        return np.repeat(bits, bit)[:n]

    def _gen_chirp(self, n: int) -> np.ndarray:
        s = self.spec
        t = np.arange(n) / s.rate_hz
        f0, f1, T = 0.1, s.f_max_hz, s.duration_s
        tt = np.mod(t, T)
        phase = 2 * np.pi * (f0 * tt + (f1 - f0) * tt**2 / (2 * T))
        return s.level * np.sin(phase)

    # -- access -----------------------------------------------------------------------------
    def value(self, tick: int) -> float:
        if tick >= self._values.size:
            self._ensure(tick + 1)
        return float(self._values[tick])

    def samples(self, n: int) -> np.ndarray:
        self._ensure(n)
        return self._values[:n].copy()
