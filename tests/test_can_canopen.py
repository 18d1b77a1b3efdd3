"""The can backend against an independent CANopen stack (canopen LocalNode drive and IO module).

The stack (``tests/canopen_stack.py``) shares nothing with flexrig's protocol module,
so these tests catch a misreading of CiA 301/401/402 that the project's own
simulated nodes would repeat. Every test runs on its own python-can ``virtual``
channel, with the nodes on their own threads, as on a real bus (wall-clock SYNC).
"""

from __future__ import annotations

import time

import can
import pytest

import canopen_stack as cs
from canopen_rig import open_stack, stack_backend, stack_config_text
from rig.errors import BackendError, ReadError, TimeoutFault

RATE = 300.0
PERIOD = 1 / RATE


def _ticks(b, n: int, command: float = 0.2) -> list[bool]:
    fresh = []
    for _ in range(n):
        b.wait_tick()
        b.read()
        fresh.append(b.last_read_fresh)
        b.write(command)
    return fresh


@pytest.fixture
def stack():
    """A stack of well-behaved nodes, closed after the test (its threads must not have failed)."""
    s = open_stack()
    yield s
    s.close()
    assert not s.errors, s.errors


# ---- the normal path --------------------------------------------------------------------------
def test_configures_the_standard_nodes_and_runs(stack):
    with stack_backend(stack) as b:
        b.start(RATE)
        fresh = _ticks(b, 60, 0.5)
        assert any(fresh)
        # what the drive holds: CST, 0.5 V = 0.5 A = 100 per mille of 5 A
        assert stack.drive.get(0x6060) == cs.CST and stack.drive.get(0x6071) == 100
        assert stack.drive.state == cs.OPERATION_ENABLED
    assert stack.drive.state == cs.SWITCH_ON_DISABLED
    assert stack.drive.get(0x6071) == 0


# ---- 1: any starting state --------------------------------------------------------------------
@pytest.mark.parametrize("state", [cs.SWITCH_ON_DISABLED, cs.READY_TO_SWITCH_ON, cs.SWITCHED_ON,
                                   cs.OPERATION_ENABLED, cs.QUICK_STOP_ACTIVE])
def test_starts_from_any_state(state):
    with open_stack(drive=cs.Behaviour(start_state=state)) as stack:
        with stack_backend(stack) as b:
            b.start(RATE)
            _ticks(b, 20)
            assert stack.drive.state == cs.OPERATION_ENABLED
        assert stack.drive.state == cs.SWITCH_ON_DISABLED
        assert not stack.errors


def test_a_drive_in_fault_is_refused_with_a_sentence():
    with open_stack(drive=cs.Behaviour(start_state=cs.FAULT)) as stack:
        with stack_backend(stack) as b:
            with pytest.raises(BackendError, match=r"drive \(node 1\) is in fault") as e:
                b.start(RATE)
            assert "fault_reset" in str(e.value)  # says how to let the backend reset it
        assert stack.drive.state == cs.FAULT
        assert 0x0080 not in stack.drive.controlwords  # never reset unless asked


def test_a_drive_in_fault_is_reset_when_the_config_allows_it():
    with open_stack(drive=cs.Behaviour(start_state=cs.FAULT)) as stack:
        with stack_backend(stack, fault_reset=True) as b:
            b.start(RATE)
            _ticks(b, 10)
            assert stack.drive.state == cs.OPERATION_ENABLED
        assert stack.drive.history[:2] == [cs.FAULT, cs.SWITCH_ON_DISABLED]


# ---- 2: a stop never re-enables ---------------------------------------------------------------
def _enable_commands(controlwords: list[int]) -> list[int]:
    return [cw for cw in controlwords if cw & 0x0F == 0x0F and not cw & 0x80]


def test_the_zero_command_after_a_drop_does_not_re_enable():
    # the drive drops to switched on by itself at SYNC 11 (an internal event, another master)
    with open_stack(drive=cs.Behaviour(state_at_sync={11: cs.SWITCHED_ON})) as stack:
        b = stack_backend(stack)
        with b:
            b.start(RATE)
            _ticks(b, 10)
            # the drop shows a tick or two after SYNC 11; a loaded host may deliver the
            # drive's statusword later (what is checked is what follows it, not when)
            with pytest.raises(BackendError, match="switched on"):
                _ticks(b, 300)
            b.write(0.0)  # what the loop does on every exit path
            b.write(0.0)
        after = stack.drive.controlwords[stack.drive.dropped_after:]
        assert _enable_commands(after) == [], [hex(c) for c in after]
        assert stack.drive.history[stack.drive.dropped_at] == cs.SWITCHED_ON
        assert cs.OPERATION_ENABLED not in stack.drive.history[stack.drive.dropped_at:]
        assert stack.drive.state == cs.SWITCH_ON_DISABLED


def test_frames_and_state_sequence_of_a_stop(stack):
    sniffer = can.Bus(interface="virtual", channel=stack.channel)
    try:
        with stack_backend(stack) as b:
            b.start(RATE)
            _ticks(b, 10, 0.5)
            while sniffer.recv(0.0) is not None:
                pass
            history = len(stack.drive.history)
            b.safe_stop()
            frames = []
            while (m := sniffer.recv(0.0)) is not None:
                frames.append((m.arbitration_id, bytes(m.data)))
    finally:
        sniffer.shutdown()
    # the master's frames to the drive: RPDO1 (controlword, torque) and SDO requests
    rpdo = [d for cob, d in frames if cob == 0x201]
    sdo = [d for cob, d in frames if cob == 0x601]
    cw_writes = [int.from_bytes(d[4:6], "little") for d in sdo
                 if d[0] & 0xE0 == 0x20 and d[1:4] == bytes((0x40, 0x60, 0x00))]
    assert rpdo and all(d[2:4] == b"\0\0" for d in rpdo)  # zero torque throughout
    assert all(not (int.from_bytes(d[0:2], "little") & 0x0F == 0x0F) for d in rpdo)
    assert int.from_bytes(rpdo[0][0:2], "little") == 0x0002  # quick stop, by PDO first
    assert cw_writes == [0x0002, 0x0000]  # then quick stop and disable voltage by SDO
    assert stack.drive.history[history - 1:] == [cs.OPERATION_ENABLED, cs.QUICK_STOP_ACTIVE,
                                                 cs.SWITCH_ON_DISABLED]


@pytest.mark.parametrize("state", [cs.SWITCHED_ON, cs.READY_TO_SWITCH_ON, cs.QUICK_STOP_ACTIVE,
                                   cs.SWITCH_ON_DISABLED, cs.FAULT])
def test_the_stop_is_the_same_from_every_state(state):
    with open_stack(drive=cs.Behaviour(state_at_sync={6: state})) as stack:
        with stack_backend(stack) as b:
            b.start(RATE)
            _ticks(b, 5)
            with pytest.raises(BackendError, match=f"'{state}'"):
                _ticks(b, 300)  # or sooner: a loaded host may deliver it late
            b.safe_stop()
        sent = stack.drive.controlwords[stack.drive.dropped_after:]
        # RPDO quick stops (the zero command and the stop's own), then the SDO sequence
        assert set(sent[:-2]) == {0x0002} and sent[-2:] == [0x0002, 0x0000], [hex(c) for c in sent]
        assert stack.drive.state == (cs.FAULT if state == cs.FAULT else cs.SWITCH_ON_DISABLED)
        assert cs.OPERATION_ENABLED not in stack.drive.history[stack.drive.dropped_at:]


# ---- 3: each sample belongs to its SYNC -------------------------------------------------------
def test_a_late_tpdo_is_never_fresh_for_the_next_sync():
    """The IO module answers 1.2 ms after SYNC (within its window, half a period), after the
    read stopped waiting (0.5 ms); the loop stalls now and then, so two SYNCs go out closer
    than that. Input 4 carries the SYNC number the module answered."""
    io = cs.Behaviour(tpdo_delay_s=0.0012, stamp_input=4, drop_beyond_cycle=True)
    with open_stack(io=io) as stack:
        # (a generous PDO timeout: a stalled host makes the module drop many frames)
        with stack_backend(stack, pdo_wait_ms=0.5, pdo_timeout_syncs=300) as b:
            b.start(RATE)
            wrong, fresh_reads, stale = [], 0, 0
            t_wait = time.perf_counter()
            for k in range(300):
                if k % 7 == 3:  # a stall of 2.5 ms past the next deadline
                    end = t_wait + PERIOD + 0.0025
                    while time.perf_counter() < end:
                        pass
                b.wait_tick()
                t_wait = time.perf_counter()
                y = b.read()
                sync = b.stats.syncs
                if b.last_read_fresh:
                    answered = round(y[3] / b.settings.io_full_scale_v * 32767)
                    fresh_reads += 1
                    if answered != sync:
                        wrong.append((sync, answered))
                else:
                    stale += 1
                b.write(0.0)
            status = b.status()
        assert wrong == [], f"{len(wrong)} reads returned an older SYNC's data as fresh"
        assert status["stale_reads"] == stale


def test_tpdos_after_the_synchronous_window_are_never_fresh():
    """A module answering after the next SYNC: it drops them once told the window (0x1007);
    the reads are stale, then a timeout. (A device that ignores 0x1007 and answers more than
    a period late cannot be told from a prompt answer to the next SYNC: see docs/can-frames.md.)
    """
    io = cs.Behaviour(tpdo_delay_s=1.3 * PERIOD, stamp_input=4, drop_beyond_cycle=True)
    with open_stack(io=io) as stack:
        with stack_backend(stack, pdo_timeout_syncs=3) as b:
            b.start(RATE)
            with pytest.raises(TimeoutFault, match=r"IO module \(node 2\)"):
                for _ in range(30):
                    b.wait_tick()
                    y = b.read()
                    assert not b.last_read_fresh or round(y[3] / 10 * 32767) == b.stats.syncs
                    b.write(0.0)
            assert b.status()["stale_reads"] >= 1
        assert stack.io.discarded


def test_the_window_is_written_and_honoured():
    with open_stack() as stack:
        with stack_backend(stack, sync_window_us=2500) as b:
            b.start(RATE)
            _ticks(b, 3)
            assert stack.io.get(0x1007) == 2500 and stack.drive.get(0x1007) == 2500


# ---- 4 and 5: bounded, configurable waits --------------------------------------------------
def test_a_lagging_mode_display_is_waited_for():
    with open_stack(drive=cs.Behaviour(mode_display_lag_s=0.05)) as stack:
        with stack_backend(stack) as b:
            b.start(RATE)
            _ticks(b, 5)


def test_a_mode_display_that_never_follows_names_what_it_shows():
    with open_stack(drive=cs.Behaviour(mode_display_lag_s=60)) as stack:
        b = stack_backend(stack, mode_display_timeout_ms=100)
        with pytest.raises(BackendError, match=r"0x6061.*0 .*100 ms.*mode_display_timeout_ms"):
            b.open()
        b.close()


def test_slow_transitions_are_waited_for():
    # 300 ms a transition, longer than the SDO timeout (the default 200 ms)
    with open_stack(drive=cs.Behaviour(transition_delay_s=0.3)) as stack:
        with stack_backend(stack, sdo_timeout_ms=200.0) as b:
            b.start(RATE)
            _ticks(b, 3)
            assert stack.drive.state == cs.OPERATION_ENABLED
        assert stack.drive.state == cs.SWITCH_ON_DISABLED


def test_a_transition_timeout_says_what_the_drive_reports():
    with open_stack(drive=cs.Behaviour(transition_delay_s=60)) as stack:
        b = stack_backend(stack, transition_timeout_ms=100)
        b.open()
        with pytest.raises(BackendError) as e:
            b.start(RATE)
        msg = str(e.value)
        assert "still reports 'switch on disabled'" in msg and "'ready to switch on'" in msg
        assert "0x0006" in msg and "transition_timeout_ms" in msg
        b.close()


# ---- 6: messages -------------------------------------------------------------------------------
def test_mapping_values_are_printed_in_hex():
    with open_stack(io=cs.Behaviour(analog_inputs=2)) as stack:
        b = stack_backend(stack)
        with pytest.raises(BackendError, match=r"0x1A00:03 = 0x64010310") as e:
            b.open()
        assert "1677787920" not in str(e.value)
        b.close()


def test_a_drive_fault_during_a_run_names_the_drive():
    drive = cs.Behaviour(emcy_at_sync={10: 0x2310})
    with open_stack(drive=drive) as stack:
        with stack_backend(stack) as b:
            b.start(RATE)
            with pytest.raises(BackendError) as e:
                _ticks(b, 300)  # or sooner: a loaded host may deliver it late
        assert not isinstance(e.value, ReadError)
        assert "drive (node 1)" in str(e.value) and "0x2310" in str(e.value)


# ---- what already worked, kept working ---------------------------------------------------------
def test_swapped_node_ids_are_named():
    with open_stack(drive_id=2, io_id=1) as stack:
        b = stack_backend(stack)
        with pytest.raises(BackendError, match=r"not a CiA 402 device.*node ids"):
            b.open()
        b.close()


def test_a_silent_sdo_server_is_a_timeout():
    with open_stack(io=cs.Behaviour(sdo_silent=True)) as stack:
        b = stack_backend(stack)
        with pytest.raises(TimeoutFault, match=r"IO module \(node 2\) did not answer the SDO"):
            b.open()
        b.close()


def test_missing_optional_objects_are_fine():
    missing = (0x1006, 0x1007, 0x1019, 0x605A)
    with open_stack(drive=cs.Behaviour(missing=missing), io=cs.Behaviour(missing=missing)) as st:
        with stack_backend(st, sync_counter=16) as b:
            b.start(RATE)
            _ticks(b, 5)


def test_a_lost_heartbeat_is_a_timeout():
    with open_stack(io=cs.Behaviour(heartbeat_loss_at_sync=5)) as stack:
        with stack_backend(stack, heartbeat_timeout_ms=150) as b:
            b.start(RATE)
            with pytest.raises(TimeoutFault, match=r"heartbeat from the CAN IO module"):
                for _ in range(int(0.5 * RATE)):
                    b.wait_tick()
                    b.read()
                    b.write(0.0)


def test_an_io_emergency_is_a_read_error():
    with open_stack(io=cs.Behaviour(emcy_at_sync={5: 0x5000})) as stack:
        with stack_backend(stack) as b:
            b.start(RATE)
            with pytest.raises(ReadError, match="0x5000"):
                _ticks(b, 40)


def test_lost_pdos_are_counted_stale():
    with open_stack(io=cs.Behaviour(pdo_loss={5, 9})) as stack:
        with stack_backend(stack) as b:
            b.start(RATE)
            fresh = _ticks(b, 20)
            assert not fresh[4] and not fresh[8]
            assert b.status()["stale_reads"] == fresh.count(False)


# ---- rig run --backend can against the stack, from each starting state ------------------------
@pytest.mark.parametrize("state", [cs.SWITCH_ON_DISABLED, cs.READY_TO_SWITCH_ON, cs.SWITCHED_ON,
                                   cs.OPERATION_ENABLED, cs.QUICK_STOP_ACTIVE, cs.FAULT])
def test_rig_run_completes_from_each_starting_state(state, tmp_path, capsys):
    from rig.cli import main
    from rig.recording import read_recording

    with open_stack(drive=cs.Behaviour(start_state=state)) as stack:
        config = tmp_path / "stack.toml"
        # a drive found in Fault is reset only where the configuration says so
        config.write_text(stack_config_text(stack.channel, fault_reset=state == cs.FAULT))
        out = tmp_path / "run.mcap"
        code = main(["run", "closed-loop", "--backend", "can", "--config", str(config),
                     "--gain", "0.7", "--duration", "0.5", "--quiet", "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 0, err
        assert stack.drive.state == cs.SWITCH_ON_DISABLED
        assert cs.OPERATION_ENABLED in stack.drive.history
        assert not stack.errors
    rec = read_recording(out)
    assert rec.complete and rec.n_samples >= 0.25 * RATE  # (a loaded host may skip ticks)


def test_rig_run_names_a_drive_fault_during_the_run(tmp_path, capsys):
    from rig.cli import main

    with open_stack(drive=cs.Behaviour(emcy_at_sync={60: 0x2310})) as stack:
        config = tmp_path / "stack.toml"
        config.write_text(stack_config_text(stack.channel))
        code = main(["run", "closed-loop", "--backend", "can", "--config", str(config),
                     "--gain", "0.7", "--duration", "1", "--quiet",
                     "--out", str(tmp_path / "run.mcap")])
        err = capsys.readouterr().err
    assert code != 0
    assert "sensor read failed" not in err
    assert "drive (node 1)" in err and "0x2310" in err


# ---- rig can scan ------------------------------------------------------------------------------
def _scan(capsys, *argv):
    from rig.cli import main

    code = main(["can", "scan", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_can_scan_lists_the_nodes_and_the_configuration_they_fit(stack, capsys):
    stack.drive.node.nmt.start_heartbeat(50)  # the drive has a heartbeat, the module none
    before = {n: dict(s.node.data_store) for n, s in (("d", stack.drive), ("io", stack.io))}
    code, out, err = _scan(capsys, "--interface", "virtual", "--channel", stack.channel)
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0] == f"CAN scan of virtual channel '{stack.channel}': 2 nodes answer"
    assert lines[1] == ("  node 1: CiA 402 drive (device type 0x00020192); vendor 0x00000F1E, "
                        "product 0x04020001, revision 0x00010003, serial 0x12345678; "
                        "NMT pre-operational")
    assert lines[2].startswith("  node 2: CiA 401 I/O module (device type 0x00040191); vendor "
                               "0x00000A10") and "heartbeat off" in lines[2]
    assert lines[3] == ("configuration 'can-sim' fits: the drive (CiA 402) is node 1 and the IO "
                        "module (CiA 401) node 2")
    # a scan only reads
    assert before == {n: dict(s.node.data_store) for n, s in (("d", stack.drive), ("io", stack.io))}


def test_can_scan_says_how_swapped_ids_misfit(capsys):
    with open_stack(drive_id=2, io_id=1) as stack:
        code, out, err = _scan(capsys, "--interface", "virtual", "--channel", stack.channel)
    assert code == 3 and "fit none of the configurations checked (can-sim)" in err
    assert ("configuration 'can-sim' does not fit: the drive should be node 1 (CiA 402) but it "
            "is a CiA 401 I/O module; a CiA 402 device answers as node 2: set [can] "
            "drive_node_id = 2") in out


def test_can_scan_of_a_silent_bus_is_one_sentence(capsys):
    from canopen_rig import new_channel

    channel = new_channel()
    code, out, err = _scan(capsys, "--interface", "virtual", "--channel", channel)
    assert code == 3 and out == ""
    assert err == (f"rig: error: no CANopen node answered on virtual channel '{channel}' (check "
                   f"power, wiring, the 120 ohm terminations, the bitrate and the interface)\n")


def test_can_scan_checks_a_given_configuration(stack, capsys, tmp_path):
    cfg = tmp_path / "lab.toml"
    cfg.write_text(stack_config_text(stack.channel, drive_node_id=5))
    code, out, err = _scan(capsys, "--config", str(cfg))  # interface and channel from it
    assert code == 3
    assert f"configuration '{cfg}' does not fit: the drive should be node 5 (CiA 402) but " \
           f"nothing answers there; a CiA 402 device answers as node 1" in out


def test_the_sync_counter_is_produced_where_configured(stack):
    with stack_backend(stack, sync_counter=4) as b:
        b.start(RATE)
        _ticks(b, 10)
        assert stack.io.get(0x1019) == 4 and stack.drive.get(0x1019) == 4
    assert stack.io.sync_counters[:10] == [1, 2, 3, 4, 1, 2, 3, 4, 1, 2]


def test_a_tpdo_later_than_a_period_with_no_newer_sync_is_counted_late():
    """A module that ignores 0x1007 answers 1.3 periods late while the loop is slow: its
    frames fit no SYNC, are not used, and the status counts them."""
    io = cs.Behaviour(tpdo_delay_s=1.3 * PERIOD, honour_window=False)
    with open_stack(io=io) as stack:
        with stack_backend(stack) as b:
            b.start(RATE)
            for _ in range(10):
                b.wait_tick()
                b.read()
                b.write(0.0)
                time.sleep(3 * PERIOD)
            status = b.status()
    assert status["late_pdos"] >= 1 and status["stale_reads"] >= 1


def test_a_drive_that_faults_without_an_emergency_is_named_with_its_error_code():
    with open_stack() as stack:
        with stack_backend(stack) as b:
            b.start(RATE)
            _ticks(b, 5)
            with stack.drive.lock:  # a fault whose EMCY got lost: only the statusword tells
                stack.drive.put(0x603F, 0, 0x3210)
                stack.drive.force_state(cs.FAULT)
            with pytest.raises(BackendError) as e:
                _ticks(b, 300)  # or sooner: a loaded host may deliver it late
    assert str(e.value) == ("the CAN drive (node 1) left operation enabled (it reports 'fault', "
                            "error code 0x603F = 0x3210 (DC link over-voltage))")


def test_a_slow_boot_is_waited_for_and_a_missing_one_named():
    with open_stack(drive=cs.Behaviour(boot_delay_s=0.2)) as stack:
        with stack_backend(stack) as b:
            b.start(RATE)
            _ticks(b, 3)
    with open_stack(io=cs.Behaviour(boot_delay_s=30)) as stack:
        b = stack_backend(stack, boot_timeout_ms=100)
        with pytest.raises(TimeoutFault, match=r"the CAN IO module \(node 2\) did not boot .* "
                                               r"within 100 ms of the NMT reset"):
            b.open()
        b.close()


def test_the_drive_faults_when_the_master_heartbeat_stops():
    """The nodes consume the master's heartbeat (0x1016:01 as the backend wrote it)."""
    with open_stack() as stack:
        b = stack_backend(stack, heartbeat_timeout_ms=150)
        with b:
            b.start(RATE)
            _ticks(b, 5)
            assert stack.drive.get(0x1016, 1) == (0x7F << 16) | 150
            time.sleep(0.4)  # the PC stops: no SYNC and no heartbeat
            with pytest.raises(BackendError, match=r"drive \(node 1\) sent emergency 0x8130"):
                _ticks(b, 300)  # or sooner: a loaded host may deliver it late
        assert stack.drive.state == cs.FAULT


def test_no_enable_command_goes_out_while_the_drive_state_is_unknown():
    """The drive drops out at SYNC 11 and its TPDO1 of that SYNC is lost: the command after
    that read is held back rather than sent with 0x000F, which would re-enable it."""
    drive = cs.Behaviour(state_at_sync={11: cs.SWITCHED_ON}, pdo_loss={11})
    with open_stack(drive=drive) as stack:
        with stack_backend(stack) as b:
            b.start(RATE)
            _ticks(b, 10)
            with pytest.raises(BackendError, match="switched on"):
                _ticks(b, 300)  # or sooner: a loaded host may deliver it late
            assert b.status()["held_commands"] >= 1
        after = stack.drive.controlwords[stack.drive.dropped_after:]
        assert _enable_commands(after) == [], [hex(c) for c in after]
        assert cs.OPERATION_ENABLED not in stack.drive.history[stack.drive.dropped_at:]


def test_can_scan_of_an_unknown_interface_is_one_sentence(capsys):
    code, out, err = _scan(capsys, "--interface", "nosuch", "--channel", "x")
    assert code == 3 and out == "" and err.count("\n") == 1
    assert err.startswith("rig: error: the CAN interface 'nosuch' channel 'x' could not be opened")
