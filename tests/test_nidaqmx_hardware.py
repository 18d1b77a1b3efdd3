"""The NI-DAQmx backend on the real board. Opt in with ``FLEXRIG_HARDWARE=1``.

Run: ``FLEXRIG_HARDWARE=1 pytest -m hardware tests/test_nidaqmx_hardware.py``

Connect first (see ``rig/configs/pci-mio-16e-4.toml``): the PCI-MIO-16E-4 as
Dev1 in NI MAX; the hub potentiometer on AI 0 (RSE), the tachometer on AI 1
(RSE), the base strain bridge on AI 2/AI 10 and the middle bridge on AI 3/AI 11
(DIFF), and AO 0 to the amplifier input -- with the amplifier DISABLED (or the
motor disconnected): these tests write only 0 V and small probe levels, but the
rig must not move.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from rig.config import load_config
from rig.errors import BackendUnavailable

pytestmark = pytest.mark.hardware

WHAT_TO_CONNECT = ("connect the PCI-MIO-16E-4 as Dev1 (NI MAX) with the pot on ai0, the tach on "
                   "ai1, the bridges on ai2/ai10 and ai3/ai11 (DIFF) and ao0 to the amplifier "
                   "input (amplifier disabled), then run with FLEXRIG_HARDWARE=1")


@pytest.fixture
def backend():
    if os.environ.get("FLEXRIG_HARDWARE") != "1":
        pytest.skip(WHAT_TO_CONNECT)
    from drivers.nidaqmx_backend import NidaqmxBackend

    try:
        b = NidaqmxBackend(load_config("pci-mio-16e-4"))
        b.open()
    except BackendUnavailable as exc:
        pytest.skip(f"{exc}; {WHAT_TO_CONNECT}")
    try:
        yield b
    finally:
        b.close()


def test_one_second_on_the_hardware_clock(backend):
    backend.start(300.0)
    assert backend.capabilities.extra["timing"] in ("hwtsp", "buffered")
    ticks, t = [], []
    for _ in range(300):
        info = backend.wait_tick()
        y = backend.read()
        backend.write(0.0)
        ticks.append(info.tick)
        t.append(time.perf_counter())
        assert y.shape == (4,) and np.all(np.isfinite(y)) and np.all(np.abs(y) <= 10.0)
    assert ticks == list(range(ticks[0], ticks[0] + 300)), "ticks were missed on an idle loop"
    period = np.median(np.diff(t))
    assert period == pytest.approx(1 / 300, rel=0.05)


def test_a_slow_tick_is_reported_late(backend):
    backend.start(300.0)
    for _ in range(10):
        backend.wait_tick()
        backend.read()
        backend.write(0.0)
    time.sleep(0.012)  # about 3.6 periods
    info = backend.wait_tick()
    assert info.missed >= 2 and info.late_s > 0

