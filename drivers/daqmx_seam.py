"""The narrow seam between the NI-DAQmx backend and the ``nidaqmx`` package.

:class:`DaqmxSeam` is the handful of NI-DAQmx operations the backend needs and
nothing more, so the backend can be tested against an autospec'd fake of this
class (``unittest.mock.create_autospec(DaqmxSeam, instance=True)``) with no
driver, board or ``nidaqmx`` behaviour in the way. Tasks are opaque to the
backend: whatever :meth:`DaqmxSeam.create_task` returns is handed back.

``nidaqmx`` is imported lazily (inside methods), so importing this module needs
neither the package nor the NI driver. Every NI error leaves this module as one
of the project's errors (:func:`translate_error`):

- no NI-DAQmx library (``nidaqmx.errors.DaqNotFoundError``, which is *not* a
  ``DaqError``), an unsupported platform, or no such device ->
  :class:`rig.errors.BackendUnavailable`, one sentence saying how to install it;
- error -209857 (the board rejects hardware-timed single point) ->
  :class:`HwtspUnsupported`, on which the backend falls back to buffered timing;
- time-outs -> :class:`rig.errors.TimeoutFault`; failed reads ->
  :class:`rig.errors.ReadError`; any other DAQmx error ->
  :class:`rig.errors.BackendError` with its code and short message.

The Python package has no ``DAQmxWaitForNextSampleClock``; it is called through
ctypes on the task's handle, from the C library that ``nidaqmx`` itself loaded
(``nidaqmx._lib.lib_importer``).
"""

from __future__ import annotations

import ctypes
import warnings
from contextlib import contextmanager
from typing import Any, Iterator

import numpy as np

from rig.errors import (BackendError, BackendUnavailable, ReadError, RigError,
                        TimeoutFault)

#: the one sentence a user without the NI driver (or without a board) gets
UNAVAILABLE = ("NI-DAQmx (the NI driver) is not installed or no device is present: install "
               "the driver and its Python package with `pip install nidaqmx` and NI-DAQmx from "
               "ni.com (or `python -m nidaqmx installdriver`), then check that the board is "
               "listed in NI MAX")

#: DAQmx status codes the backend treats specially
HWTSP_UNSUPPORTED = -209857  # DEVICE_DOES_NOT_SUPPORT_HWTSP
MISSED_SAMPLE_CLOCK = -209802  # WAIT_FOR_NEXT_SAMP_CLK_DETECTED_MISSED_SAMP_CLK
_DEVICE_MISSING = {-200220, -201003, -88705, -88717}  # invalid id, cannot be accessed, not found
_TIMEOUTS = {-200474, -200284}  # operation timed out, samples not yet available
_OVERFLOW = {-200279}  # samples no longer available: the AI buffer overflowed
_RESERVED = {-50103, -200022}  # resource reserved by another task or program


class HwtspUnsupported(BackendError):
    """The board rejected hardware-timed single-point timing (DAQmx error -209857)."""


def _short(exc: BaseException) -> str:
    """The first meaningful line of an NI message, without its trailing period."""
    for line in str(exc).splitlines():
        line = line.strip()
        if line and not line.startswith(("Status Code", "Task Name")):
            return line.rstrip(".")
    return type(exc).__name__


def translate_error(exc: BaseException, action: str,
                    failure: type[BackendError] = BackendError) -> RigError | None:
    """The project's error for an exception raised by ``nidaqmx`` or the C library.

    Parameters
    ----------
    exc : BaseException
        What ``nidaqmx`` (or ctypes) raised.
    action : str
        What the backend was doing, for the sentence ("reading the sensors").
    failure : type
        The class for an ordinary DAQmx error (``ReadError`` while reading).

    Returns
    -------
    RigError or None
        ``None`` if ``exc`` did not come from NI-DAQmx (the caller re-raises it).
    """
    import nidaqmx.errors as nie

    if isinstance(exc, (nie.DaqNotFoundError, nie.DaqNotSupportedError)):
        return BackendUnavailable(UNAVAILABLE)
    if isinstance(exc, nie.DaqFunctionNotSupportedError):
        return BackendUnavailable(f"the installed NI-DAQmx is too old for the nidaqmx backend "
                                  f"({_short(exc)}); install a current NI-DAQmx from ni.com")
    if isinstance(exc, nie.DaqError):
        code = int(exc.error_code)
        detail = f"NI-DAQmx error {code}: {_short(exc)}"
        if code == HWTSP_UNSUPPORTED:
            return HwtspUnsupported(f"the board rejects hardware-timed single-point timing while "
                                    f"{action} ({detail}); set [daq] timing = \"auto\" or "
                                    f"\"buffered\" in the rig configuration")
        if code in _DEVICE_MISSING:
            return BackendUnavailable(f"no NI-DAQmx device answered while {action} ({detail}); "
                                      f"check that the board is installed and that [daq] device "
                                      f"names it as NI MAX does")
        if code in _TIMEOUTS:
            return TimeoutFault(f"the DAQ timed out while {action} ({detail}); is the sample "
                                f"clock running?")
        if code in _OVERFLOW:
            return ReadError(f"the loop fell so far behind that the AI buffer overflowed while "
                             f"{action} ({detail}); raise [daq] buffer_size or reduce the load")
        if code in _RESERVED:
            return failure(f"the board is in use by another task or program while {action} "
                           f"({detail}); close NI MAX test panels and other DAQ programs")
        return failure(f"{detail} while {action}")
    if isinstance(exc, nie.Error):
        return failure(f"NI-DAQmx failed while {action} ({_short(exc)})")
    if isinstance(exc, OSError):  # ctypes could not load or call the library
        return BackendUnavailable(UNAVAILABLE)
    return None


@contextmanager
def _daqmx(action: str, failure: type[BackendError] = BackendError) -> Iterator[None]:
    try:
        yield
    except RigError:
        raise
    except Exception as exc:
        err = translate_error(exc, action, failure)
        if err is None:
            raise
        raise err from exc


class DaqmxSeam:
    """The NI-DAQmx operations the backend uses, on the real ``nidaqmx`` package.

    Constructing one imports ``nidaqmx`` and loads the NI-DAQmx C library, so a
    machine without the driver fails here, before any file is created, with
    :class:`rig.errors.BackendUnavailable`.
    """

    def __init__(self) -> None:
        # per task: a stream reader or writer and a one-sample buffer, made once
        self._streams: dict[int, tuple[Any, np.ndarray | None]] = {}
        self._wait_fn: Any = None
        self.check_driver()

    # ---- driver and devices ---------------------------------------------------------------
    def check_driver(self) -> None:
        """Raise BackendUnavailable unless ``nidaqmx`` and the NI-DAQmx library load."""
        try:
            import nidaqmx  # noqa: F401
        except ImportError:
            raise BackendUnavailable(UNAVAILABLE) from None
        with _daqmx("loading the NI-DAQmx library"):
            self._library()

    @staticmethod
    def _library() -> Any:
        try:
            from nidaqmx._lib import lib_importer  # nidaqmx's own loader finds the library
        except ImportError:
            raise BackendUnavailable("this version of the nidaqmx package has no library loader "
                                     "(nidaqmx._lib); install nidaqmx 1.x with `pip install "
                                     "nidaqmx`") from None
        return lib_importer.windll  # stdcall on 32-bit Windows, as nidaqmx calls it

    def devices(self) -> dict[str, str]:
        """Device name -> product type of every device NI-DAQmx knows."""
        import nidaqmx.system

        with _daqmx("listing the DAQ devices"):
            return {d.name: d.product_type for d in nidaqmx.system.System.local().devices}

    # ---- tasks and channels ---------------------------------------------------------------
    def create_task(self, name: str = "") -> Any:
        import nidaqmx

        with _daqmx("creating a DAQmx task"):
            return nidaqmx.Task(name)

    def add_ai_voltage_channel(self, task: Any, physical: str, name: str, terminal: str,
                               min_v: float, max_v: float) -> None:
        from nidaqmx.constants import TerminalConfiguration

        with _daqmx(f"adding the AI channel {name} on {physical} ({terminal})"):
            task.ai_channels.add_ai_voltage_chan(
                physical, name_to_assign_to_channel=name,
                terminal_config=TerminalConfiguration[terminal], min_val=min_v, max_val=max_v)

    def add_ao_voltage_channel(self, task: Any, physical: str, name: str, min_v: float,
                               max_v: float) -> None:
        with _daqmx(f"adding the AO channel {name} on {physical}"):
            task.ao_channels.add_ao_voltage_chan(physical, name_to_assign_to_channel=name,
                                                 min_val=min_v, max_val=max_v)

    # ---- timing ---------------------------------------------------------------------------
    def configure_sample_clock(self, task: Any, rate_hz: float, *, source: str, mode: str,
                               buffer_size: int) -> None:
        """Hardware sample clock at ``rate_hz`` from ``source`` ("" = onboard clock).

        ``mode`` is ``"hwtsp"`` (hardware-timed single point, no buffer) or
        ``"continuous"`` (buffered, ``buffer_size`` samples per channel).
        """
        from nidaqmx.constants import AcquisitionType

        if mode not in ("hwtsp", "continuous"):
            raise BackendError(f"unknown sample-clock mode '{mode}'")
        kind = (AcquisitionType.HW_TIMED_SINGLE_POINT if mode == "hwtsp"
                else AcquisitionType.CONTINUOUS)
        with _daqmx(f"configuring the {mode} sample clock at {rate_hz:g} Hz"
                    + (f" from {source}" if source else "")):
            task.timing.cfg_samp_clk_timing(rate_hz, source=source, sample_mode=kind,
                                            samps_per_chan=buffer_size)

    def set_late_errors_to_warnings(self, task: Any) -> None:
        """HWTSP: report a late loop through ``isLate`` rather than error -209802."""
        with _daqmx("asking NI-DAQmx to report late samples as warnings"):
            fn = self._library().DAQmxSetRealTimeConvLateErrorsToWarnings
            fn.argtypes = [ctypes.c_void_p, ctypes.c_uint]
            self._check(fn(task._handle, 1))

    def commit(self, task: Any) -> None:
        """Verify and reserve the task now, so timing the board rejects fails early."""
        from nidaqmx.constants import TaskMode

        with _daqmx("committing the DAQmx task"):
            task.control(TaskMode.TASK_COMMIT)

    def start(self, task: Any) -> None:
        with _daqmx("starting the DAQmx task"):
            task.start()

    def stop(self, task: Any) -> None:
        with _daqmx("stopping the DAQmx task"):
            task.stop()

    def close(self, task: Any) -> None:
        self._streams.pop(id(task), None)
        with _daqmx("closing the DAQmx task"):
            task.close()

    # ---- the loop -------------------------------------------------------------------------
    def read(self, task: Any, samples_per_channel: int, timeout_s: float) -> np.ndarray:
        """``samples_per_channel`` samples of every AI channel, shape (channels, samples)."""
        from nidaqmx.errors import DaqWarning
        from nidaqmx.stream_readers import AnalogMultiChannelReader

        with _daqmx("reading the sensors", ReadError), warnings.catch_warnings():
            # a late HWTSP read warns; the lateness is reported by the wait instead
            warnings.simplefilter("ignore", DaqWarning)
            cached = self._streams.get(id(task))
            if cached is None:
                cached = self._streams[id(task)] = (AnalogMultiChannelReader(task.in_stream),
                                                    np.zeros(task.number_of_channels))
            reader, buf = cached
            if samples_per_channel == 1:
                reader.read_one_sample(buf, timeout=timeout_s)
                return buf.reshape(-1, 1).copy()
            out = np.zeros((buf.size, samples_per_channel))
            reader.read_many_sample(out, samples_per_channel, timeout=timeout_s)
            return out

    def write(self, task: Any, value_v: float, timeout_s: float) -> None:
        """Write one AO sample (started HWTSP task: output on the next clock edge)."""
        from nidaqmx.errors import DaqWarning
        from nidaqmx.stream_writers import AnalogSingleChannelWriter

        with _daqmx("writing the command"), warnings.catch_warnings():
            warnings.simplefilter("ignore", DaqWarning)
            cached = self._streams.get(id(task))
            if cached is None:
                cached = self._streams[id(task)] = (AnalogSingleChannelWriter(task.out_stream),
                                                    None)
            cached[0].write_one_sample(value_v, timeout=timeout_s)

    def wait_for_next_sample_clock(self, task: Any, timeout_s: float) -> bool:
        """Block until the task's next sample clock; True if that clock was already missed."""
        with _daqmx("waiting for the next sample clock"):
            if self._wait_fn is None:
                from nidaqmx._lib import c_bool32

                fn = self._library().DAQmxWaitForNextSampleClock
                fn.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.POINTER(c_bool32)]
                self._wait_fn = (fn, c_bool32)
            fn, c_bool32 = self._wait_fn
            is_late = c_bool32()
            code = fn(task._handle, timeout_s, ctypes.byref(is_late))
            if code == MISSED_SAMPLE_CLOCK or code == -MISSED_SAMPLE_CLOCK:
                return True  # late, reported as an error (or warning) rather than isLate
            self._check(code)
            return bool(is_late.value)

    def available_samples(self, task: Any) -> int:
        """Samples per channel waiting in the AI buffer (buffered mode)."""
        with _daqmx("querying the AI buffer", ReadError):
            return int(task.in_stream.avail_samp_per_chan)

    # ---- helpers --------------------------------------------------------------------------
    def _check(self, code: int) -> None:
        """Raise a ``nidaqmx`` DaqError for a negative status from a direct C call."""
        if code >= 0:
            return
        from nidaqmx.errors import DaqError

        buf = ctypes.create_string_buffer(2048)
        try:
            fn = self._library().DAQmxGetExtendedErrorInfo
            fn.argtypes = [ctypes.c_char_p, ctypes.c_uint]
            fn(buf, len(buf))
            message = buf.value.decode("utf-8", "replace")
        except Exception:  # noqa: BLE001 - the code alone still says what failed
            message = ""
        raise DaqError(message, code)
