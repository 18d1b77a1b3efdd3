"""The seam's translation of NI-DAQmx errors, with the real ``nidaqmx.errors`` classes.

``nidaqmx`` (the Python package) imports without the NI driver, so its error
classes are real here; the C library is replaced where a test needs it.
"""

from __future__ import annotations

import ctypes
import types

import nidaqmx.errors as nie
import pytest

from drivers import daqmx_seam
from drivers.daqmx_seam import UNAVAILABLE, DaqmxSeam, HwtspUnsupported, translate_error
from rig.errors import (BackendError, BackendUnavailable, ReadError, RigError,
                        TimeoutFault)


def daq_error(code, text="Something went wrong."):
    return nie.DaqError(f"{text}\nProperty: whatever\n\nTask Name: _unnamedTask<0>", code)


def one_sentence(msg):
    return "\n" not in msg and ". " not in msg and msg[:1].isalpha()


@pytest.fixture
def seam(monkeypatch):
    """A real DaqmxSeam whose driver check is skipped (this machine has no NI-DAQmx)."""
    monkeypatch.setattr(DaqmxSeam, "check_driver", lambda self: None)
    return DaqmxSeam()


# ---- translate_error ----------------------------------------------------------------------
def test_daq_not_found_is_not_a_daq_error_and_still_becomes_unavailable():
    exc = nie.DaqNotFoundError("Could not find an installation of NI-DAQmx.")
    assert not isinstance(exc, nie.DaqError)
    err = translate_error(exc, "creating a task")
    assert isinstance(err, BackendUnavailable)
    msg = str(err)
    assert msg == UNAVAILABLE and one_sentence(msg)
    for part in ("NI-DAQmx", "pip install nidaqmx", "ni.com", "python -m nidaqmx installdriver"):
        assert part in msg


def test_unsupported_platform_and_missing_library_are_unavailable():
    assert isinstance(translate_error(nie.DaqNotSupportedError("darwin"), "x"),
                      BackendUnavailable)
    assert isinstance(translate_error(OSError("libnidaqmx.so: cannot open"), "x"),
                      BackendUnavailable)
    old = translate_error(nie.DaqFunctionNotSupportedError('"DAQmxFoo" is not supported.'), "x")
    assert isinstance(old, BackendUnavailable) and "DAQmxFoo" in str(old)


@pytest.mark.parametrize("code, cls", [
    (-209857, HwtspUnsupported),
    (-200220, BackendUnavailable),  # invalid device identifier: no such device
    (-201003, BackendUnavailable),  # device cannot be accessed
    (-200474, TimeoutFault),
    (-200284, TimeoutFault),
    (-200279, ReadError),  # the buffer overflowed
    (-50103, BackendError),  # reserved by another program
    (-200077, BackendError),
])
def test_daq_errors_map_to_the_projects_errors(code, cls):
    err = translate_error(daq_error(code, "The thing is not supported."), "configuring timing")
    assert type(err) is cls
    msg = str(err)
    assert str(code) in msg and "configuring timing" in msg
    assert "Task Name" not in msg and "Status Code" not in msg and "\n" not in msg


def test_an_ordinary_daq_error_keeps_its_code_and_short_message():
    err = translate_error(daq_error(-200077, "Requested value is not a supported value."),
                          "configuring the sample clock")
    assert type(err) is BackendError
    assert str(err) == ("NI-DAQmx error -200077: Requested value is not a supported value "
                        "while configuring the sample clock")


def test_the_failure_class_is_the_callers_for_ordinary_errors_only():
    assert type(translate_error(daq_error(-200019), "reading", ReadError)) is ReadError
    assert type(translate_error(daq_error(-200474), "reading", ReadError)) is TimeoutFault
    assert type(translate_error(nie.DaqNotFoundError("x"), "reading", ReadError)) \
        is BackendUnavailable


def test_hwtsp_rejection_tells_the_user_how_to_avoid_it():
    msg = str(translate_error(daq_error(-209857), "starting the task"))
    assert "timing" in msg and "buffered" in msg and one_sentence(msg)


def test_non_nidaqmx_exceptions_are_not_swallowed():
    assert translate_error(ValueError("a bug"), "x") is None
    assert isinstance(translate_error(nie.RpcError(1, "rpc down"), "x"), BackendError)


# ---- the real seam on this machine --------------------------------------------------------
def test_constructing_the_seam_here_says_ni_daqmx_is_missing():
    with pytest.raises(BackendUnavailable) as err:
        DaqmxSeam()
    assert str(err.value) == UNAVAILABLE


def test_creating_a_task_here_raises_unavailable_not_daqnotfound(seam):
    # nidaqmx.Task() raises DaqNotFoundError without the driver; the seam translates it
    with pytest.raises(BackendUnavailable) as err:
        seam.create_task("")
    assert "NI-DAQmx" in str(err.value)
    assert isinstance(err.value.__cause__, nie.DaqNotFoundError)


def test_seam_operations_translate_errors_raised_by_nidaqmx(seam):
    def raises(code):
        def f(*a, **k):
            raise daq_error(code)
        return f

    task = types.SimpleNamespace(
        timing=types.SimpleNamespace(cfg_samp_clk_timing=raises(-209857)),
        ai_channels=types.SimpleNamespace(add_ai_voltage_chan=raises(-200170)),
        start=raises(-50103), stop=raises(-200088), close=raises(-200088),
        in_stream=types.SimpleNamespace())
    with pytest.raises(HwtspUnsupported):
        seam.configure_sample_clock(task, 300.0, source="", mode="hwtsp", buffer_size=1)
    with pytest.raises(BackendError, match=r"-200170.*Dev1/ai2 \(DIFF\)"):
        seam.add_ai_voltage_channel(task, "Dev1/ai2", "base_strain_v", "DIFF", -10.0, 10.0)
    with pytest.raises(BackendError, match="in use by another"):
        seam.start(task)
    with pytest.raises(BackendError, match="-200088"):
        seam.stop(task)
    with pytest.raises(BackendError, match="unknown sample-clock mode"):
        seam.configure_sample_clock(task, 300.0, source="", mode="finite", buffer_size=1)


def test_seam_passes_configuration_to_nidaqmx(seam):
    from nidaqmx.constants import AcquisitionType, TerminalConfiguration

    got = {}
    task = types.SimpleNamespace(
        timing=types.SimpleNamespace(cfg_samp_clk_timing=lambda *a, **k: got.update(clk=(a, k))),
        ai_channels=types.SimpleNamespace(
            add_ai_voltage_chan=lambda *a, **k: got.update(ai=(a, k))),
        ao_channels=types.SimpleNamespace(
            add_ao_voltage_chan=lambda *a, **k: got.update(ao=(a, k))))
    seam.add_ai_voltage_channel(task, "Dev1/ai2", "base_strain_v", "DIFF", -2.0, 2.0)
    assert got["ai"] == (("Dev1/ai2",), dict(name_to_assign_to_channel="base_strain_v",
                                             terminal_config=TerminalConfiguration.DIFF,
                                             min_val=-2.0, max_val=2.0))
    seam.add_ao_voltage_channel(task, "Dev1/ao0", "command", -5.0, 5.0)
    assert got["ao"] == (("Dev1/ao0",), dict(name_to_assign_to_channel="command",
                                             min_val=-5.0, max_val=5.0))
    seam.configure_sample_clock(task, 300.0, source="/Dev1/ai/SampleClock", mode="hwtsp",
                                buffer_size=1)
    assert got["clk"][1]["sample_mode"] is AcquisitionType.HW_TIMED_SINGLE_POINT
    assert got["clk"][1]["source"] == "/Dev1/ai/SampleClock"
    seam.configure_sample_clock(task, 300.0, source="", mode="continuous", buffer_size=3000)
    assert got["clk"] == ((300.0,), dict(source="", sample_mode=AcquisitionType.CONTINUOUS,
                                         samps_per_chan=3000))


class FakeLibrary:
    """Stands in for the NI-DAQmx C library: the two functions the seam calls via ctypes."""

    def __init__(self, code=0, late=False):
        self.code, self.late, self.calls = code, late, []

        def wait(handle, timeout, is_late):
            self.calls.append((handle, timeout))
            is_late._obj.value = self.late  # ctypes.byref(c_bool32) -> the c_bool32
            return self.code

        def info(buf, size):
            msg = b"Wait for Next Sample Clock timed out."
            ctypes.memmove(buf, msg, len(msg))
            return 0

        self.DAQmxWaitForNextSampleClock = wait
        self.DAQmxGetExtendedErrorInfo = info


@pytest.mark.parametrize("code, late, expected", [
    (0, False, False),
    (0, True, True),
    (209802, True, True),  # late converted to a warning
    (-209802, False, True),  # late reported as an error (conversion off)
])
def test_wait_for_next_sample_clock_through_ctypes(seam, monkeypatch, code, late, expected):
    lib = FakeLibrary(code, late)
    monkeypatch.setattr(DaqmxSeam, "_library", staticmethod(lambda: lib))
    task = types.SimpleNamespace(_handle=ctypes.c_void_p(1234))
    assert seam.wait_for_next_sample_clock(task, 0.5) is expected
    assert lib.calls == [(task._handle, 0.5)]


def test_a_wait_error_is_translated_with_the_drivers_message(seam, monkeypatch):
    lib = FakeLibrary(-200474)
    monkeypatch.setattr(DaqmxSeam, "_library", staticmethod(lambda: lib))
    task = types.SimpleNamespace(_handle=ctypes.c_void_p(1))
    with pytest.raises(TimeoutFault) as err:
        seam.wait_for_next_sample_clock(task, 0.5)
    assert "-200474" in str(err.value) and "timed out" in str(err.value)


def test_the_library_loader_is_nidaqmxs_own(monkeypatch):
    import nidaqmx._lib as lib

    monkeypatch.setattr(lib.lib_importer, "_windll", "the loaded library")
    assert DaqmxSeam._library() == "the loaded library"


def test_every_seam_error_is_a_rig_error():
    for code in (-209857, -200220, -200474, -200279, -1):
        assert isinstance(translate_error(daq_error(code), "x"), RigError)
    assert daqmx_seam.HWTSP_UNSUPPORTED == -209857
