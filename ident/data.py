"""Loading identification data into arrays: recordings (``.mcap``) and ``.npz`` files.

This is the one module of ``ident`` that touches the rig side: it reads a flexrig
recording through :func:`rig.recording.read_recording` (imported only when a
recording is opened). Everything else in ``ident`` works on the arrays returned
here. An ``.npz`` file with arrays ``u`` (K, r) or (K,), ``y`` (K, m) and scalar
``dt`` (optionally ``inputs`` and ``outputs`` name arrays) is accepted too.

A window is chosen in seconds: ``start`` from the first sample and ``duration``
(the paper fits the first 5 s, K = 1500 at 300 Hz).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import DataError
from .model import default_names


@dataclass(frozen=True)
class Dataset:
    """A window of input/output data.

    Attributes
    ----------
    u : ndarray, shape (K, r)
    y : ndarray, shape (K, m)
    dt : float
    inputs, outputs : tuple of str
    path : str
    start : float
        Window start (s) from the file's first sample.
    duration : float
        Window length (s), ``K dt``.
    total_samples : int
        Samples in the whole file.
    note : str
        Non-empty when the file was incomplete (what was lost).
    metadata : dict
    """

    u: np.ndarray
    y: np.ndarray
    dt: float
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    path: str
    start: float = 0.0
    duration: float = 0.0
    total_samples: int = 0
    note: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def samples(self) -> int:
        """``K``."""
        return int(self.y.shape[0])

    @property
    def t(self) -> np.ndarray:
        """Sample times (s) from the file's first sample."""
        return self.start + np.arange(self.samples) * self.dt

    def source(self) -> dict[str, Any]:
        """Provenance for a model file."""
        return {"recording": self.path, "start": self.start, "duration": self.duration,
                "samples": self.samples}


def _load_npz(path: str):
    try:
        with np.load(path, allow_pickle=False) as npz:
            missing = [k for k in ("u", "y", "dt") if k not in npz.files]
            if missing:
                raise DataError(f"{path} lacks the array(s) {', '.join(missing)} (needs u, y, dt)")
            u, y, dt = np.array(npz["u"]), np.array(npz["y"]), np.array(npz["dt"])
            inputs = tuple(str(s) for s in npz["inputs"]) if "inputs" in npz.files else ()
            outputs = tuple(str(s) for s in npz["outputs"]) if "outputs" in npz.files else ()
    except DataError:
        raise
    except (OSError, ValueError, EOFError) as exc:
        raise DataError(f"{path} is not a readable .npz file ({exc})") from None
    if dt.size != 1 or not np.issubdtype(dt.dtype, np.number):
        raise DataError(f"{path}: dt must be one number")
    u = u[:, None] if u.ndim == 1 else u
    y = y[:, None] if y.ndim == 1 else y
    if u.ndim != 2 or y.ndim != 2 or u.shape[0] != y.shape[0]:
        raise DataError(f"{path}: u {u.shape} and y {y.shape} must be (K, r) and (K, m)")
    try:
        u, y = u.astype(float), y.astype(float)
    except (TypeError, ValueError):
        raise DataError(f"{path}: u and y must be numeric") from None
    return u, y, float(dt.ravel()[0]), inputs, outputs, "", {}


def _load_recording(path: str):
    try:
        from rig.errors import RecordingError
        from rig.recording import read_recording
    except ImportError as exc:
        raise DataError(f"reading recordings needs rig.recording, which is unavailable ({exc})"
                        ) from None
    try:
        rec = read_recording(path)
    except RecordingError as exc:
        raise DataError(str(exc).rstrip(".")) from None
    u = np.asarray(rec.inputs, dtype=float).reshape(-1, 1)
    y = np.asarray(rec.outputs, dtype=float)
    ins, outs = default_names(1, 4)
    return (u, y, 1.0 / float(rec.sample_rate_hz), ins, outs,
            "" if rec.complete else rec.lost_note, dict(rec.metadata))


def load_data(path: str | os.PathLike, start: float | None = None,
              duration: float | None = None) -> Dataset:
    """Read a recording or ``.npz`` file and cut the window ``[start, start + duration)``.

    Parameters
    ----------
    path : str or path-like
        ``.mcap`` (a flexrig recording) or ``.npz`` (arrays ``u``, ``y``, ``dt``).
    start : float, optional
        Seconds from the first sample (0 by default).
    duration : float, optional
        Seconds; to the end of the file by default.

    Returns
    -------
    Dataset

    Raises
    ------
    DataError
        Missing or unreadable file, unknown type, a window outside the data, or
        non-finite samples in the window.
    """
    path = os.fspath(path)
    if not Path(path).exists():
        raise DataError(f"data file {path} does not exist")
    if Path(path).is_dir():
        raise DataError(f"{path} is a directory, not a data file")
    suffix = Path(path).suffix.lower()
    if suffix == ".npz":
        u, y, dt, inputs, outputs, note, meta = _load_npz(path)
    elif suffix == ".mcap":
        u, y, dt, inputs, outputs, note, meta = _load_recording(path)
    else:
        raise DataError(f"{path}: unknown data file type {suffix or '(none)'}; use .mcap or .npz")
    if not (np.isfinite(dt) and dt > 0):
        raise DataError(f"{path}: the sample period must be positive, got {dt}")
    ins, outs = default_names(u.shape[1], y.shape[1])
    inputs, outputs = inputs or ins, outputs or outs
    if len(inputs) != u.shape[1] or len(outputs) != y.shape[1]:
        raise DataError(f"{path}: the signal names do not match the arrays' widths")
    total = u.shape[0]
    i0, count = window(total, dt, start, duration, path)
    u, y = u[i0:i0 + count], y[i0:i0 + count]
    for name, x, names in (("input", u, inputs), ("output", y, outputs)):
        bad = ~np.isfinite(x)
        if bad.any():
            k, ch = np.argwhere(bad)[0]
            raise DataError(f"{path}: {name} {names[ch]} is NaN or infinite at "
                            f"t = {(i0 + k) * dt:.4f} s")
    return Dataset(u, y, dt, tuple(inputs), tuple(outputs), path, i0 * dt, count * dt, total,
                   note, meta)


def window(total: int, dt: float, start: float | None, duration: float | None,
           path: str = "the data") -> tuple[int, int]:
    """First sample and sample count of a ``[start, start + duration)`` window (seconds)."""
    start = 0.0 if start is None else float(start)
    if not np.isfinite(start) or start < 0:
        raise DataError(f"--start must be zero or positive, got {start}")
    i0 = int(round(start / dt))
    if i0 >= total:
        raise DataError(f"{path} holds {total * dt:.3f} s; --start {start:g} is past its end")
    if duration is None:
        return i0, total - i0
    duration = float(duration)
    if not np.isfinite(duration) or duration <= 0:
        raise DataError(f"--duration must be positive, got {duration}")
    count = int(round(duration / dt))
    if count < 1:
        raise DataError(f"--duration {duration:g} s is shorter than one sample")
    if i0 + count > total:
        raise DataError(
            f"{path} holds {total * dt:.3f} s; the window {start:g} s + {duration:g} s runs past "
            "its end"
        )
    return i0, count
