"""Small in-process test doubles for the loop: a scripted backend and a recorder."""

from __future__ import annotations

import numpy as np

from rig.backend import Backend, Capabilities, TickInfo
from rig.errors import ReadError


class ScriptedBackend(Backend):
    """An integrator plant: the hub angle integrates the command; every write is kept."""

    name = "scripted"

    def __init__(self, config, *, realtime=False, fail_read_at=None, fail_write_at=None,
                 late_from=None, gain=0.01, tach_scale=1.0, **options):
        super().__init__(config, realtime=realtime, **options)
        self.fail_read_at = fail_read_at
        self.fail_write_at = fail_write_at
        self.late_from = late_from
        self.gain = gain
        self.tach_scale = tach_scale
        self.writes: list[float] = []
        self.angle = 0.0
        self.tick = -1
        self.closed_with_zero = None

    @property
    def capabilities(self):
        return Capabilities(name=self.name, hardware_clock=False, clock="virtual")

    def _open(self):
        pass

    def _start(self, rate_hz):
        self.tick = -1

    def _wait_tick(self):
        if self.tick >= 0:
            self.angle += self.gain * self.last_command_v
        self.tick += 1
        late = self.late_from is not None and self.tick >= self.late_from
        return TickInfo(self.tick, 0.01 if late else 0.0, 1 if late else 0, 0)

    def _read(self):
        if self.fail_read_at is not None and self.tick >= self.fail_read_at:
            raise ReadError("simulated read failure")
        # a tachometer that agrees with the pot (hub rate -> motor rate -> volts)
        cal = self.config.calibration
        hub_deg_s = self.gain * self.last_command_v * 300.0 / cal.volts_per_degree
        speed = np.radians(hub_deg_s) * (cal.gear_ratio or 1.0) * cal.volts_per_rad_s
        return np.array([self.angle, speed * self.tach_scale, 0.1 * np.sin(self.tick), 0.0])

    def _write(self, v):
        if self.fail_write_at is not None and self.tick == self.fail_write_at and v != 0.0:
            raise RuntimeError("boom")
        self.writes.append(v)

    def _close(self):
        self.closed_with_zero = self.writes[-1] == 0.0 if self.writes else None


class ListRecorder:
    def __init__(self):
        self.samples: list[tuple] = []
        self.statuses: list[dict] = []
        self.logs: list[tuple[str, str]] = []

    def write_sample(self, *fields):
        self.samples.append(fields)

    def write_status(self, status, log_time_ns):
        self.statuses.append(status)

    def write_log(self, level, message, **kw):
        self.logs.append((level, message))
