"""A fake NI-DAQmx board behind an autospec'd :class:`drivers.daqmx_seam.DaqmxSeam`.

:class:`FakeBoard` models what the backend relies on, in virtual time: a sample
clock whose edges fall at ``t0 + (k + 1) * period`` after the AI task starts,
``DAQmxWaitForNextSampleClock`` (waits for the next edge, or returns at once with
``isLate`` when an edge passed since the previous wait), a buffered AI task (a
read blocks until enough samples exist; the buffer overflows past its size),
four slowly varying channels, and a log of every AO write. A test makes the
loop "slow" with :meth:`FakeBoard.advance`.

:func:`make_fake_seam` wraps a board in ``create_autospec(DaqmxSeam,
instance=True)`` so every call is checked against the real seam's signatures and
recorded in ``seam.mock_calls``; :func:`make_fake_nidaqmx_backend` returns an
unopened :class:`NidaqmxBackend` wired to one (for the backend contract suite).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable
from unittest import mock

import numpy as np

from drivers.daqmx_seam import DaqmxSeam, HwtspUnsupported
from drivers.nidaqmx_backend import NidaqmxBackend
from rig.config import RigConfig, load_config
from rig.errors import BackendError, ReadError, TimeoutFault

#: the seam's operations (everything public on DaqmxSeam)
SEAM_METHODS = tuple(n for n in vars(DaqmxSeam) if not n.startswith("_"))


@dataclass(eq=False)
class FakeTask:
    """One DAQmx task as the fake board sees it."""

    label: str
    kind: str = ""  # "ai" or "ao" once a channel is added
    channels: list[dict[str, Any]] = field(default_factory=list)
    timing: dict[str, Any] | None = None
    late_to_warnings: bool = False
    committed: bool = False
    running: bool = False
    closed: bool = False

    def __repr__(self) -> str:
        return f"FakeTask({self.label!r}, {self.kind or 'empty'})"


def rig_signals(t: float) -> np.ndarray:
    """Slowly varying volts for the four channels at time ``t`` (small, within limits)."""
    w = 2 * math.pi
    return np.array([0.3 * math.sin(w * 0.5 * t), 0.05 * math.cos(w * 0.5 * t),
                     0.02 * math.sin(w * 8.9 * t), 0.01 * math.sin(w * 24.58 * t)])


class FakeBoard:
    """Virtual-time NI board; its public methods mirror :class:`DaqmxSeam`'s."""

    def __init__(self, *, devices: dict[str, str] | None = None, hwtsp: bool = True,
                 reject_hwtsp_at: str = "configure", signals: Callable[[float], np.ndarray] =
                 rig_signals) -> None:
        self.device_table = {"Dev1": "PCI-MIO-16E-4"} if devices is None else devices
        self.hwtsp = hwtsp
        self.reject_hwtsp_at = reject_hwtsp_at  # "configure", "commit" or "start"
        self.signals = signals
        self.now_ns = 1_000_000_000
        self._epoch_ns = time.time_ns() - self.now_ns
        self.tasks: list[FakeTask] = []
        #: every AO write: (virtual time ns, task label, volts)
        self.writes: list[tuple[int, str, float]] = []
        #: make a write fail: called with (task, volts); True -> BackendError
        self.fail_write: Callable[[FakeTask, float], bool] | None = None
        self._clock: FakeTask | None = None  # the running AI task whose clock ticks
        self._t0 = 0
        self._waited = -1  # last edge a wait returned for
        self._read = 0  # buffered samples read so far

    # ---- virtual time ---------------------------------------------------------------------
    def clock_ns(self) -> int:
        return self.now_ns

    def wall_ns(self) -> int:
        """Wall-clock time: the real time the board was made, plus virtual time."""
        return self._epoch_ns + self.now_ns

    def advance(self, seconds: float) -> None:
        """The loop spends ``seconds`` of work (virtual time passes)."""
        self.now_ns += round(seconds * 1e9)

    @property
    def period_ns(self) -> float:
        assert self._clock is not None and self._clock.timing is not None
        return 1e9 / self._clock.timing["rate_hz"]

    def _edge_ns(self, k: int) -> int:
        return self._t0 + round((k + 1) * self.period_ns)

    def _last_edge(self) -> int:
        return int((self.now_ns - self._t0) // self.period_ns) - 1

    # ---- helpers --------------------------------------------------------------------------
    def _live(self, task: FakeTask, kind: str = "") -> FakeTask:
        if task.closed:
            raise BackendError(f"fake DAQmx: task {task.label} is closed")
        if kind and task.kind != kind:
            raise BackendError(f"fake DAQmx: task {task.label} is not an {kind.upper()} task")
        return task

    def task(self, kind: str) -> FakeTask:
        """The most recent open task of a kind (``"ai"``/``"ao"``)."""
        return [t for t in self.tasks if t.kind == kind and not t.closed][-1]

    def values_written(self) -> list[float]:
        return [v for _, _, v in self.writes]

    # ---- the seam's operations ------------------------------------------------------------
    def check_driver(self) -> None:
        return None

    def devices(self) -> dict[str, str]:
        return dict(self.device_table)

    def create_task(self, name: str = "") -> FakeTask:
        t = FakeTask(name or f"task{len(self.tasks)}")
        self.tasks.append(t)
        return t

    def add_ai_voltage_channel(self, task: FakeTask, physical: str, name: str, terminal: str,
                               min_v: float, max_v: float) -> None:
        self._live(task)
        if task.kind not in ("", "ai"):
            raise BackendError("fake DAQmx: AI channel added to an AO task")
        task.kind = "ai"
        task.channels.append(dict(physical=physical, name=name, terminal=terminal,
                                  range=(min_v, max_v)))

    def add_ao_voltage_channel(self, task: FakeTask, physical: str, name: str, min_v: float,
                               max_v: float) -> None:
        self._live(task)
        if task.kind not in ("", "ao"):
            raise BackendError("fake DAQmx: AO channel added to an AI task")
        task.kind = "ao"
        task.channels.append(dict(physical=physical, name=name, range=(min_v, max_v)))

    def configure_sample_clock(self, task: FakeTask, rate_hz: float, *, source: str, mode: str,
                               buffer_size: int) -> None:
        self._live(task)
        if task.running:
            raise BackendError("fake DAQmx: timing changed on a running task")
        if mode == "hwtsp" and not self.hwtsp and self.reject_hwtsp_at == "configure":
            raise HwtspUnsupported("fake DAQmx: error -209857")
        task.timing = dict(rate_hz=rate_hz, source=source, mode=mode, buffer_size=buffer_size)

    def set_late_errors_to_warnings(self, task: FakeTask) -> None:
        self._live(task).late_to_warnings = True

    def _reject(self, task: FakeTask, stage: str) -> None:
        if (task.timing and task.timing["mode"] == "hwtsp" and not self.hwtsp
                and self.reject_hwtsp_at == stage):
            raise HwtspUnsupported("fake DAQmx: error -209857")

    def commit(self, task: FakeTask) -> None:
        self._reject(self._live(task), "commit")
        task.committed = True

    def start(self, task: FakeTask) -> None:
        self._reject(self._live(task), "start")
        task.running = True
        if task.kind == "ai" and task.timing:
            self._clock, self._t0, self._waited, self._read = task, self.now_ns, -1, 0

    def stop(self, task: FakeTask) -> None:
        self._live(task).running = False
        if task is self._clock:
            self._clock = None

    def close(self, task: FakeTask) -> None:
        if task is self._clock:
            self._clock = None
        task.running = False
        task.closed = True

    def read(self, task: FakeTask, samples_per_channel: int, timeout_s: float) -> np.ndarray:
        self._live(task, "ai")
        if task.timing is None:  # on demand: one sample now
            return np.column_stack([self.signals(self.now_ns / 1e9)] * samples_per_channel)
        if not task.running:
            raise ReadError("fake DAQmx: read from a timed task that is not running")
        if task.timing["mode"] == "hwtsp":
            k = max(self._waited, 0)
            return np.column_stack([self.signals(self._edge_ns(k) / 1e9)] * samples_per_channel)
        if self._last_edge() + 1 - self._read > task.timing["buffer_size"]:
            raise ReadError("fake DAQmx: the AI buffer overflowed")
        need = self._read + samples_per_channel - 1  # the last sample this read returns
        if self._last_edge() < need:
            wait = self._edge_ns(need) - self.now_ns
            if wait > timeout_s * 1e9:
                raise TimeoutFault("fake DAQmx: read timed out")
            self.now_ns = self._edge_ns(need)
        ks = range(self._read, self._read + samples_per_channel)
        self._read += samples_per_channel
        return np.column_stack([self.signals(self._edge_ns(k) / 1e9) for k in ks])

    def write(self, task: FakeTask, value_v: float, timeout_s: float) -> None:
        self._live(task, "ao")
        if self.fail_write is not None and self.fail_write(task, value_v):
            raise BackendError(f"fake DAQmx: writing {value_v} V failed")
        self.writes.append((self.now_ns, task.label, float(value_v)))

    def wait_for_next_sample_clock(self, task: FakeTask, timeout_s: float) -> bool:
        self._live(task)
        if self._clock is None or not task.running:
            raise TimeoutFault("fake DAQmx: no sample clock is running")
        last = self._last_edge()
        if last > self._waited:  # an edge passed since the previous wait: late
            self._waited = last
            return True
        self._waited += 1
        self.now_ns = self._edge_ns(self._waited)
        return False

    def available_samples(self, task: FakeTask) -> int:
        self._live(task, "ai")
        if task is not self._clock:
            return 0
        return max(0, self._last_edge() + 1 - self._read)


def make_fake_seam(board: FakeBoard | None = None) -> tuple[Any, FakeBoard]:
    """An autospec'd DaqmxSeam whose methods run on ``board`` (a new one by default)."""
    board = board or FakeBoard()
    seam = mock.create_autospec(DaqmxSeam, instance=True)
    for name in SEAM_METHODS:
        getattr(seam, name).side_effect = getattr(board, name)
    return seam, board


def make_fake_nidaqmx_backend(config: RigConfig | None = None, **board_options: Any
                              ) -> NidaqmxBackend:
    """An unopened NidaqmxBackend on a fake board (``backend.fake_board``, ``backend.fake_seam``).

    The board simulates four slowly varying channels in virtual time and records
    every AO write in ``backend.fake_board.writes``.
    """
    seam, board = make_fake_seam(FakeBoard(**board_options))
    backend = NidaqmxBackend(config or load_config("pci-mio-16e-4"), seam=seam,
                             clock_ns=board.clock_ns, wall_clock_ns=board.wall_ns)
    backend.fake_board = board  # type: ignore[attr-defined]
    backend.fake_seam = seam  # type: ignore[attr-defined]
    return backend


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def _dump_toml(data: dict[str, Any], prefix: str = "") -> str:
    plain = {k: v for k, v in data.items() if not isinstance(v, dict)}
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    out = [f"[{prefix}]"] if prefix and plain else []
    out += [f"{k} = {_toml_value(v)}" for k, v in plain.items()]
    for k, v in tables.items():
        out.append(_dump_toml(v, f"{prefix}.{k}" if prefix else k))
    return "\n".join(out) + "\n"


def config_with(*, channels: dict[str, dict[str, Any] | None] | None = None,
                daq: dict[str, Any] | None = None) -> RigConfig:
    """The shipped pci-mio-16e-4 configuration with some channels or [daq] keys replaced.

    A channel given as ``None`` is removed; a ``[daq]`` key given as ``None`` is removed.
    """
    from rig.config import parse_config, tomllib

    data = tomllib.loads(load_config("pci-mio-16e-4").text)
    for name, table in (channels or {}).items():
        if table is None:
            data["channels"].pop(name, None)
        else:
            data["channels"][name] = {**data["channels"].get(name, {}), **table}
    for key, value in (daq or {}).items():
        if value is None:
            data["daq"].pop(key, None)
        else:
            data["daq"][key] = value
    return parse_config(_dump_toml(data), source="test-config")
