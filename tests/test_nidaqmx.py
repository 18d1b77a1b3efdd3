"""The NI-DAQmx backend against an autospec'd fake of its seam (no driver, no board)."""

from __future__ import annotations

import inspect
import logging
import math
import subprocess
import sys
from unittest import mock

import numpy as np
import pytest
from fakes_daqmx import (SEAM_METHODS, FakeBoard, config_with, make_fake_nidaqmx_backend,
                         make_fake_seam, rig_signals)

from drivers.daqmx_seam import DaqmxSeam, HwtspUnsupported
from drivers.nidaqmx_backend import MIN_LATE_S, NidaqmxBackend
from rig.backend import CHANNELS
from rig.config import load_config
from rig.errors import BackendError, BackendUnavailable, ReadError

RATE = 300.0
P_NS = 1e9 / RATE


def fake_backend(config=None, **board_options):
    b = make_fake_nidaqmx_backend(config, **board_options)
    return b, b.fake_seam, b.fake_board


def names(seam):
    return [c[0] for c in seam.mock_calls]


# ---- the fake itself ----------------------------------------------------------------------
def test_the_fake_board_has_the_seams_signatures():
    for name in SEAM_METHODS:
        real = inspect.signature(getattr(DaqmxSeam, name))
        fake = inspect.signature(getattr(FakeBoard, name))
        assert list(real.parameters) == list(fake.parameters), name


def test_importing_the_backend_does_not_import_nidaqmx():
    code = ("import sys, drivers.nidaqmx_backend, drivers.daqmx_seam, drivers.daqmx_settings; "
            "print('nidaqmx' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# ---- channel set-up -----------------------------------------------------------------------
def test_channels_are_set_up_as_the_config_says():
    cfg = config_with(channels={"motor_speed_v": {"terminal": "NRSE", "range": [-5.0, 5.0]},
                                "base_strain_v": {"range": [-2.0, 2.0]},
                                "command": {"range": [-6.0, 6.0]}})
    b, seam, board = fake_backend(cfg)
    with b:
        ai, ao = board.task("ai"), board.task("ao")
        assert seam.add_ai_voltage_channel.call_args_list == [
            mock.call(ai, "Dev1/ai0", "hub_angle_v", "RSE", -10.0, 10.0),
            mock.call(ai, "Dev1/ai1", "motor_speed_v", "NRSE", -5.0, 5.0),
            mock.call(ai, "Dev1/ai2", "base_strain_v", "DIFF", -2.0, 2.0),
            mock.call(ai, "Dev1/ai3", "mid_strain_v", "DIFF", -10.0, 10.0),
        ]
        seam.add_ao_voltage_channel.assert_called_once_with(ao, "Dev1/ao0", "command", -6.0, 6.0)
        caps = b.capabilities
        assert caps.output_range_v == (-6.0, 6.0)
        assert caps.input_range_v == (-10.0, 10.0)
        assert caps.channels == CHANNELS
        assert caps.hardware_clock is True and caps.clock == "daq-sample-clock"
        assert caps.extra["channel.base_strain_v"] == "Dev1/ai2+/ai10- DIFF [-2, 2] V"
        assert caps.extra["device"] == "Dev1" and caps.extra["product"] == "PCI-MIO-16E-4"
        # the output is set to 0 V as soon as its task exists, before any timing
        assert board.writes[0][1:] == (ao.label, 0.0)


def test_a_missing_device_is_unavailable_in_one_sentence():
    b, seam, board = fake_backend(devices={"Dev3": "PCI-6251"})
    with pytest.raises(BackendUnavailable) as err:
        b.open()
    msg = str(err.value)
    assert "'Dev1'" in msg and "Dev3" in msg and "NI MAX" in msg and "\n" not in msg
    seam.create_task.assert_not_called()
    b.close()


def test_another_board_is_logged_not_refused(caplog):
    b, seam, board = fake_backend(devices={"Dev1": "PCI-6221"})
    with caplog.at_level(logging.WARNING, logger="drivers.nidaqmx_backend"), b:
        assert b.capabilities.extra["product"] == "PCI-6221"
    assert "PCI-6221" in caplog.text and "PCI-MIO-16E-4" in caplog.text


def test_a_failure_while_opening_releases_every_task():
    b, seam, board = fake_backend()
    seam.add_ao_voltage_channel.side_effect = BackendError("NI-DAQmx error -200170: no ao0")
    with pytest.raises(BackendError, match="-200170"):
        b.open()
    assert board.tasks and all(t.closed for t in board.tasks)
    assert not b.is_open
    b.close()


# ---- timing -------------------------------------------------------------------------------
def test_hwtsp_at_300_hz_with_ao_on_the_ai_sample_clock():
    b, seam, board = fake_backend()
    with b:
        b.start(RATE)
        ai, ao = board.task("ai"), board.task("ao")
        assert seam.configure_sample_clock.call_args_list == [
            mock.call(ai, RATE, source="", mode="hwtsp", buffer_size=1),
            mock.call(ao, RATE, source="/Dev1/ai/SampleClock", mode="hwtsp",
                      buffer_size=1),
        ]
        seam.set_late_errors_to_warnings.assert_any_call(ai)
        starts = [c.args[0] for c in seam.start.call_args_list]
        assert starts == [ao, ai]  # AO first: it waits for the AI clock's edges
        assert b.capabilities.extra["timing"] == "hwtsp"
        assert b.capabilities.extra["ao_timing"] == "hwtsp on /Dev1/ai/SampleClock"


def test_the_timing_is_resolved_at_open_so_the_recording_metadata_has_it():
    b, seam, board = fake_backend()
    assert b.capabilities.extra["timing"] == "auto"
    with b:
        assert b.capabilities.extra["timing"] == "hwtsp"  # before start, as the runner reads it
        assert all(t.committed for t in board.tasks if not t.closed)


def test_clock_sources_and_rate_come_from_the_config_and_start():
    cfg = config_with(daq={"ai_clock_source": "/Dev1/PFI2", "ao_clock_source": "/Dev1/PFI7"})
    b, seam, board = fake_backend(cfg)
    with b:
        b.start(250.0)
        ai, ao = board.task("ai"), board.task("ao")
        assert ai.timing == dict(rate_hz=250.0, source="/Dev1/PFI2", mode="hwtsp", buffer_size=1)
        assert ao.timing["source"] == "/Dev1/PFI7" and ao.timing["rate_hz"] == 250.0
        assert b.capabilities.rate_hz == 250.0


def test_late_errors_stay_errors_when_the_config_says_so():
    b, seam, board = fake_backend(config_with(daq={"late_errors_to_warnings": False}))
    with b:
        b.start(RATE)
        seam.set_late_errors_to_warnings.assert_not_called()


def test_forced_buffered_timing_never_tries_hwtsp():
    b, seam, board = fake_backend(config_with(daq={"timing": "buffered", "buffer_size": 900}))
    with b:
        b.start(RATE)
        ai, ao = board.task("ai"), board.task("ao")
        seam.configure_sample_clock.assert_called_once_with(
            ai, RATE, source="", mode="continuous", buffer_size=900)
        assert ao.timing is None  # AO on demand, right after each sample
        assert [c.args[0] for c in seam.start.call_args_list] == [ao, ai]
        assert b.capabilities.extra["timing"] == "buffered"


# ---- HWTSP rejected: the fallback ---------------------------------------------------------
@pytest.mark.parametrize("stage", ["configure", "commit", "start"])
def test_auto_falls_back_to_buffered_when_the_board_rejects_hwtsp(stage, caplog):
    b, seam, board = fake_backend(hwtsp=False, reject_hwtsp_at=stage)
    with caplog.at_level(logging.WARNING, logger="drivers.nidaqmx_backend"), b:
        b.start(RATE)
        assert b.timing == "buffered"
        caps = b.capabilities
        assert caps.extra["timing"] == "buffered"
        assert "-209857" in caps.extra["timing_fallback"]
        first_ai, first_ao = board.tasks[0], board.tasks[1]
        assert first_ai.closed and first_ao.closed  # the HWTSP tasks were released
        ai, ao = board.task("ai"), board.task("ao")
        assert ai.timing["mode"] == "continuous" and ai.timing["buffer_size"] == 3000
        assert ao.timing is None and ai.running and ao.running
        assert [c.physical for c in b.settings.inputs] == [c["physical"] for c in ai.channels]
        info = b.wait_tick()
        assert (info.tick, info.missed, info.late_s) == (0, 0, 0.0)
        b.write(1.0)
    assert "falling back to buffered" in caplog.text
    assert all(t.closed for t in board.tasks)


def test_forced_hwtsp_on_a_board_that_rejects_it_fails_and_leaks_nothing():
    b, seam, board = fake_backend(config_with(daq={"timing": "hwtsp"}), hwtsp=False)
    with pytest.raises(HwtspUnsupported):
        b.open()
    assert isinstance(HwtspUnsupported("x"), BackendError)
    assert all(t.closed for t in board.tasks)
    b.close()


def test_fallback_on_a_seam_error_scripted_directly():
    seam, board = make_fake_seam()
    calls = []

    def reject_hwtsp(task, rate_hz, *, source, mode, buffer_size):
        calls.append(mode)
        if mode == "hwtsp":
            raise HwtspUnsupported("NI-DAQmx error -209857: HWTSP is not supported")
        return board.configure_sample_clock(task, rate_hz, source=source, mode=mode,
                                            buffer_size=buffer_size)

    seam.configure_sample_clock.side_effect = reject_hwtsp
    with NidaqmxBackend(load_config("pci-mio-16e-4"), seam=seam,
                        clock_ns=board.clock_ns) as b:
        assert calls == ["hwtsp", "continuous"]
        assert b.capabilities.extra["timing"] == "buffered"


# ---- the loop -----------------------------------------------------------------------------
@pytest.mark.parametrize("timing", ["hwtsp", "buffered"])
def test_reads_and_writes_through_the_loop(timing):
    b, seam, board = fake_backend(config_with(daq={"timing": timing}))
    commands = [0.5 * k - 2.0 for k in range(10)]
    with b:
        b.start(RATE)
        t0 = board.now_ns
        for k, v in enumerate(commands):
            info = b.wait_tick()
            assert (info.tick, info.missed, info.late_s) == (k, 0, 0.0)
            assert info.wall_time_ns == board.wall_ns()
            y = b.read()
            assert y.shape == (4,) and y.dtype == np.float64
            # the sample of edge k, rows in CHANNELS order
            np.testing.assert_allclose(y, rig_signals((t0 + (k + 1) * P_NS) / 1e9), atol=1e-9)
            b.write(v)
        ao = board.task("ao").label
        loop_writes = [w for w in board.writes if w[1] == ao][1:len(commands) + 1]
        assert [w[2] for w in loop_writes] == commands
        assert b.last_command_v == commands[-1]
    assert board.values_written()[-1] == 0.0


def test_the_command_is_clamped_to_the_ao_range_as_a_last_line_of_defence(caplog):
    b, seam, board = fake_backend(config_with(channels={"command": {"range": [-5.0, 5.0]}}))
    with caplog.at_level(logging.WARNING, logger="drivers.nidaqmx_backend"), b:
        b.start(RATE)
        b.wait_tick()
        for v in (12.0, -7.5, math.nan, 4.0):
            b.write(v)
        assert board.values_written()[-4:] == [5.0, -5.0, 0.0, 4.0]
        assert b.clamped_writes == 3
    assert caplog.text.count("outside the AO range") == 1  # counted, logged once


def test_hwtsp_writes_before_start_only_allow_zero():
    b, seam, board = fake_backend()
    with b:
        before = len(board.writes)
        b.write(0.0)  # already 0 V: nothing to send to a task that is not running
        assert len(board.writes) == before
        with pytest.raises(BackendError, match="started"):
            b.write(1.0)


def test_the_loop_must_be_started_before_ticks_or_reads():
    b, seam, board = fake_backend()
    with b:
        with pytest.raises(BackendError, match="start"):
            b.wait_tick()
        with pytest.raises(BackendError, match="start"):
            b.read()


def test_a_failed_read_is_a_read_error():
    b, seam, board = fake_backend()
    with b:
        b.start(RATE)
        b.wait_tick()
        seam.read.side_effect = ReadError("NI-DAQmx error -200019 while reading the sensors")
        with pytest.raises(ReadError, match="-200019"):
            b.read()


# ---- late samples -------------------------------------------------------------------------
def scripted_backend(clock, late, config=None):
    """A backend on a bare autospec'd seam, with the clock and the waits scripted."""
    seam = mock.create_autospec(DaqmxSeam, instance=True)
    seam.devices.return_value = {"Dev1": "PCI-MIO-16E-4"}
    seam.create_task.side_effect = ["ai-task", "ao-task"]
    seam.read.return_value = np.arange(4.0).reshape(4, 1)
    seam.wait_for_next_sample_clock.side_effect = late
    b = NidaqmxBackend(config or load_config("pci-mio-16e-4"), seam=seam,
                       clock_ns=iter(clock).__next__, wall_clock_ns=lambda: 42)
    return b, seam


def test_hwtsp_late_sample_is_reported_with_missed_ticks():
    # start at 0; ticks 0 and 1 on their edges; then the loop comes back 3.5 periods later
    clock = [0, P_NS, 2 * P_NS, 5.5 * P_NS, 6.5 * P_NS]
    b, seam = scripted_backend(clock, [False, False, True, False])
    with b:
        b.start(RATE)
        t0, t1, late, after = (b.wait_tick() for _ in range(4))
        assert (t0.tick, t1.tick) == (0, 1) and t0.late_s == t1.late_s == 0.0
        assert late.tick == 4 and late.missed == 2
        assert late.late_s == pytest.approx(0.5 / RATE)
        assert (after.tick, after.missed, after.late_s) == (5, 0, 0.0)
        assert t0.wall_time_ns == 42  # on time: taken now
        assert late.wall_time_ns == 42 - round(0.5 * P_NS)  # late: taken on the missed edge
        assert b.late_ticks == 1
        seam.wait_for_next_sample_clock.assert_called_with("ai-task", 1.0)
        np.testing.assert_array_equal(b.read(), [0.0, 1.0, 2.0, 3.0])


def test_hwtsp_late_by_less_than_a_period_is_still_late():
    clock = [0, P_NS, P_NS + 1.0 * P_NS]  # the hardware says late; the wall clock barely sees it
    b, seam = scripted_backend(clock, [False, True])
    with b:
        b.start(RATE)
        b.wait_tick()
        info = b.wait_tick()
        assert info.tick == 1 and info.missed == 0
        assert info.late_s >= MIN_LATE_S > 0


def test_hwtsp_lateness_on_the_fake_board_matches_the_true_edges():
    b, seam, board = fake_backend()
    with b:
        b.start(RATE)
        b.wait_tick()
        board.advance(2.25 / RATE)  # the loop's work overran by 2.25 periods
        info = b.wait_tick()
        assert info.tick == 2 and info.missed == 1
        assert info.late_s == pytest.approx(0.25 / RATE, abs=1e-9)
        nxt = b.wait_tick()  # back on the clock
        assert (nxt.tick, nxt.missed, nxt.late_s) == (3, 0, 0.0)


def test_buffered_samples_left_in_the_buffer_mean_the_loop_is_behind():
    b, seam, board = fake_backend(config_with(daq={"timing": "buffered"}))
    with b:
        b.start(RATE)
        t0 = board.now_ns
        b.wait_tick()
        board.advance(3.5 / RATE)  # three samples pile up
        info = b.wait_tick()
        assert info.tick == 3 and info.missed == 2
        assert info.late_s == pytest.approx(0.5 / RATE, abs=1e-9)
        # the newest sample is the one served, not a stale one
        np.testing.assert_allclose(b.read(), rig_signals((t0 + 4 * P_NS) / 1e9), atol=1e-9)
        seam.read.assert_called_with(board.task("ai"), 3, 1.0)
        assert b.late_ticks == 1
        nxt = b.wait_tick()
        assert (nxt.tick, nxt.missed, nxt.late_s) == (4, 0, 0.0)


def test_buffer_overflow_is_a_read_error():
    b, seam, board = fake_backend(config_with(daq={"timing": "buffered", "buffer_size": 10}))
    with b:
        b.start(RATE)
        board.advance(20 / RATE)
        with pytest.raises(ReadError, match="overflow"):
            b.wait_tick()


def test_late_ticks_reach_the_loops_overrun_count():
    from rig.closed_loop import ClosedLoop
    from rig.loop import StopFlag, run_loop
    from rig.safety import SafetySupervisor

    class Recorder:
        def __init__(self):
            self.samples = []

        def write_sample(self, *fields):
            self.samples.append(fields)
            if len(self.samples) == 10:
                board.advance(2.5 / RATE)  # one slow tick: the edge of tick 10 passes unseen

        def write_status(self, status, log_time_ns):
            pass

        def write_log(self, level, message, **kw):
            pass

    b, seam, board = fake_backend()
    rec = Recorder()
    cfg = b.config
    with b:
        res = run_loop(b, ClosedLoop(0.7), SafetySupervisor(cfg, RATE), rec, n_ticks=30,
                       rate_hz=RATE, stop=StopFlag())
    assert res.trip is None
    assert res.overruns >= 1
    ticks = [int(s[0]) for s in rec.samples]
    assert ticks[:10] == list(range(10)) and ticks[10] == 11  # tick 10 was missed
    assert board.values_written()[-1] == 0.0


# ---- close --------------------------------------------------------------------------------
def test_zero_is_written_before_the_tasks_stop_and_close():
    b, seam, board = fake_backend()
    b.open()
    b.start(RATE)
    b.wait_tick()
    b.write(3.0)
    seam.reset_mock()
    b.close()
    calls = names(seam)
    ao = board.tasks[1]
    zero = [i for i, c in enumerate(seam.mock_calls) if c == mock.call.write(ao, 0.0, 1.0)]
    assert zero, calls
    first_stop = min(i for i, n in enumerate(calls) if n in ("stop", "close"))
    assert zero[0] < first_stop
    # HWTSP: the 0 V sample goes out on the next edge, so the close waits for it first
    wait = calls.index("wait_for_next_sample_clock")
    assert zero[-1] < wait < first_stop
    assert sorted(c.args[0].label for c in seam.close.call_args_list) == ["task0", "task1"]
    assert board.values_written()[-1] == 0.0
    assert all(t.closed for t in board.tasks)


def test_close_is_idempotent():
    b, seam, board = fake_backend()
    with b:
        b.start(RATE)
    n = len(seam.mock_calls)
    b.close()
    b.close()
    assert len(seam.mock_calls) == n
    assert seam.close.call_count == 2
    with pytest.raises(BackendError):
        b.open()


def test_zero_on_close_even_when_an_earlier_write_failed():
    b, seam, board = fake_backend()
    board.fail_write = lambda task, v: v == 2.0
    with pytest.raises(BackendError):
        with b:
            b.start(RATE)
            b.wait_tick()
            b.write(2.0)
    assert board.values_written()[-1] == 0.0
    assert all(t.closed for t in board.tasks)


def test_zero_falls_back_to_a_fresh_task_when_the_running_one_will_not_take_it(caplog):
    b, seam, board = fake_backend()
    with caplog.at_level(logging.WARNING, logger="drivers.nidaqmx_backend"):
        with b:
            b.start(RATE)
            b.wait_tick()
            b.write(2.5)
            ao = board.task("ao")
            board.fail_write = lambda task, v: task is ao
        # close did not raise; a new untimed task wrote 0 V after the old ones closed
    fresh = board.tasks[-1]
    assert fresh not in (board.tasks[0], ao) and fresh.kind == "ao" and fresh.timing is None
    assert board.writes[-1][1:] == (fresh.label, 0.0)
    assert all(t.closed for t in board.tasks)
    assert "fresh task" in caplog.text


def test_a_zero_that_fails_once_on_close_is_retried_on_the_same_task():
    b, seam, board = fake_backend()
    with b:
        b.start(RATE)
        b.wait_tick()
        b.write(2.5)
        ao = board.task("ao")
        failures = [True]  # the first 0 V write on close fails, the retry succeeds
        board.fail_write = lambda task, v: bool(failures) and failures.pop()
    assert len(board.tasks) == 2  # no fresh task was needed
    assert board.writes[-1][1:] == (ao.label, 0.0)


def test_a_stopped_sample_clock_on_close_still_gets_the_output_to_zero():
    # HWTSP generates the 0 V sample on the next edge; if no edge comes, a fresh task writes it
    b, seam, board = fake_backend()
    with b:
        b.start(RATE)
        b.wait_tick()
        b.write(3.0)
        seam.wait_for_next_sample_clock.side_effect = BackendError("the AI clock stopped")
    fresh = board.tasks[-1]
    assert len(board.tasks) == 3 and fresh.timing is None
    assert board.writes[-1][1:] == (fresh.label, 0.0)


def test_close_never_raises_even_if_everything_fails(caplog):
    b, seam, board = fake_backend()
    b.open()
    b.start(RATE)
    board.fail_write = lambda task, v: True
    for name in ("stop", "close", "wait_for_next_sample_clock", "create_task"):
        getattr(seam, name).side_effect = BackendError(f"{name} failed")
    with caplog.at_level(logging.ERROR, logger="drivers.nidaqmx_backend"):
        b.close()
    assert not b.is_open
    assert seam.close.call_count == 2  # both tasks were still asked to close
    assert "switch the amplifier off" in caplog.text


def test_an_unclosed_backend_warns_and_zeroes_when_collected():
    b, seam, board = fake_backend()
    b.open()
    b.start(RATE)
    b.wait_tick()
    b.write(1.0)
    with pytest.warns(ResourceWarning):
        b.__del__()
    assert board.values_written()[-1] == 0.0
    assert not b.is_open


def test_the_real_backend_here_says_ni_daqmx_is_missing():
    # this machine has nidaqmx (the Python package) but not the NI driver
    with pytest.raises(BackendUnavailable) as err:
        NidaqmxBackend(load_config("pci-mio-16e-4"))
    msg = str(err.value)
    assert "NI-DAQmx" in msg and "pip install nidaqmx" in msg and "installdriver" in msg
    assert "\n" not in msg and ". " not in msg  # one sentence


def test_the_registry_finds_the_backend_and_it_fails_cleanly():
    from rig import registry

    cls = registry.backend_class("nidaqmx")
    assert cls is NidaqmxBackend
    with pytest.raises(BackendUnavailable, match="NI-DAQmx"):
        cls(load_config("pci-mio-16e-4"), realtime=True)
