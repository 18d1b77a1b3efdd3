"""Clocks that pace the loop: virtual time, and wall-clock deadlines.

Backends own their clock. The simulator and replay use :class:`VirtualClock`
(as fast as possible, every tick exactly on time) unless ``--realtime`` asks for
:class:`DeadlineClock`, which sleeps to absolute deadlines and reports lateness
and missed ticks honestly. :func:`enter_realtime` applies SCHED_FIFO, CPU
pinning and ``gc.freeze()`` where the OS permits and says which it could not.
"""

from __future__ import annotations

import gc
import os
import time
from dataclasses import dataclass, field

from rig.backend import TickInfo


class VirtualClock:
    """Virtual time: tick k happens at exactly k / rate; nothing waits."""

    kind = "virtual"

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self._tick = -1
        self._t0_ns = 0

    def start(self) -> None:
        self._tick = -1
        self._t0_ns = time.time_ns()

    def wait(self) -> TickInfo:
        self._tick += 1
        # log_time for virtual runs: run start + virtual time, so files are reproducible
        # in layout and still carry a plausible wall-clock stamp
        return TickInfo(self._tick, 0.0, 0, self._t0_ns + round(self._tick * self.period_s * 1e9))


class DeadlineClock:
    """Wall-clock pacing to absolute deadlines ``t0 + k * period``.

    A tick whose deadline has already passed by more than one period is counted
    as missed (the clock skips to the current period rather than bursting).
    """

    kind = "realtime-software"

    def __init__(self, rate_hz: float, *, spin_s: float = 0.0002) -> None:
        self.period_ns = round(1e9 / rate_hz)
        self.spin_ns = round(spin_s * 1e9)
        self._tick = -1
        self._t0 = 0

    def start(self) -> None:
        self._t0 = time.perf_counter_ns() + self.period_ns
        self._tick = -1
        self._wall0 = time.time_ns() - time.perf_counter_ns()

    def wait(self) -> TickInfo:
        nxt = self._tick + 1
        deadline = self._t0 + nxt * self.period_ns
        now = time.perf_counter_ns()
        missed = 0
        if now > deadline + self.period_ns:
            missed = (now - deadline) // self.period_ns
            nxt += missed
            deadline = self._t0 + nxt * self.period_ns
        # coarse sleep, then spin for the last fraction of a millisecond
        remaining = deadline - now
        if remaining > self.spin_ns:
            time.sleep((remaining - self.spin_ns) / 1e9)
        while (now := time.perf_counter_ns()) < deadline:
            pass
        self._tick = nxt
        return TickInfo(nxt, (now - deadline) / 1e9, int(missed), self._wall0 + now)


def make_clock(realtime: bool, rate_hz: float) -> VirtualClock | DeadlineClock:
    return DeadlineClock(rate_hz) if realtime else VirtualClock(rate_hz)


@dataclass
class RealtimeStatus:
    """What :func:`enter_realtime` managed to apply, for the run's status."""

    sched_fifo: bool = False
    cpu_pinned: bool = False
    gc_frozen: bool = False
    notes: list[str] = field(default_factory=list)

    def summary(self) -> str:
        parts = [f"SCHED_FIFO {'on' if self.sched_fifo else 'off'}",
                 f"CPU pinning {'on' if self.cpu_pinned else 'off'}",
                 f"gc.freeze {'on' if self.gc_frozen else 'off'}"]
        return ", ".join(parts) + ("" if not self.notes else " (" + "; ".join(self.notes) + ")")


def enter_realtime(priority: int = 50, cpu: int | None = None) -> RealtimeStatus:
    """Apply what real-time measures this process is permitted to use."""
    st = RealtimeStatus()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        st.sched_fifo = True
    except (AttributeError, PermissionError, OSError) as exc:
        st.notes.append(f"SCHED_FIFO not permitted ({exc.__class__.__name__})")
    try:
        cpus = sorted(os.sched_getaffinity(0))
        target = cpu if cpu is not None else cpus[-1]
        os.sched_setaffinity(0, {target})
        st.cpu_pinned = True
    except (AttributeError, OSError) as exc:
        st.notes.append(f"CPU pinning not permitted ({exc.__class__.__name__})")
    gc.collect()
    gc.freeze()
    st.gc_frozen = True
    return st


def leave_realtime(status: RealtimeStatus, affinity: set[int] | None = None) -> None:
    """Undo :func:`enter_realtime` (used when a run ends inside a longer process)."""
    if status.sched_fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass
    if status.cpu_pinned and affinity:
        try:
            os.sched_setaffinity(0, affinity)
        except OSError:
            pass
    if status.gc_frozen:
        gc.unfreeze()
