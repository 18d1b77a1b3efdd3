"""Reading other people's data files into named signals: CSV/text, NPZ and MATLAB ``.mat``.

A file becomes a :class:`Table`: named signals of one common length (1-D, or 2-D
with one column per channel), plus the sample rate if the file states one.

* **Text** (``.csv``, ``.txt``, ``.dat``, ``.tsv``, ``.asc``): columns separated by
  commas, semicolons, tabs or white space; an optional header line of names; lines
  starting with ``#`` or ``%`` are comments. A headerless file's columns are named
  ``col0``, ``col1``, ... and may be chosen by 0-based number as well.
* **NPZ** (``numpy.savez``): every array of the common length is a signal (keys as
  names); scalars are settings.
* **MAT** (``scipy.io.loadmat``, MATLAB v4 to v7): every numeric variable of the
  common length is a signal; row vectors are accepted, and a 2-D variable holds
  its samples along its longer side.

The sample rate comes from a scalar entry (``dt``, ``Ts``: seconds per sample;
``rate``, ``fs``, ``rate_hz``, ``sample_rate_hz``: Hz) or from a time column
(``t``, ``time``, ``time_s``, ...) that must be uniformly spaced. This module only
reads; :mod:`ident.data` chooses the inputs and outputs.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import DataError

TEXT_SUFFIXES = (".csv", ".txt", ".dat", ".tsv", ".asc")
#: scalar entries holding the sample period (s) and the sample rate (Hz)
PERIOD_KEYS = ("dt", "ts", "sample_time", "sample_period")
RATE_KEYS = ("rate", "fs", "rate_hz", "sample_rate", "sample_rate_hz", "sampling_rate")
#: names taken to be a time column (compared case-insensitively)
TIME_NAMES = ("t", "time", "time_s", "t_s", "time (s)", "time[s]", "seconds", "timestamp")
#: largest relative deviation of one time step from the median step
TIME_JITTER = 0.01


@dataclass(frozen=True)
class Table:
    """Named signals read from one file.

    Attributes
    ----------
    path : str
    kind : str
        ``"text"``, ``"npz"`` or ``"mat"``.
    signals : dict of str to ndarray
        Each of shape (K,) or (K, p), in file order.
    rate_hz : float or None
        The sample rate the file states (a scalar entry), if any.
    rate_from : str
        Where ``rate_hz`` came from (for messages).
    time : str or None
        The signal taken as the time column (excluded from default selections).
    numbered : bool
        True for a text file: its columns may also be chosen by 0-based number.
    labels : dict of str to tuple of str
        Channel names stored beside a 2-D signal (an NPZ's ``inputs`` for ``u``, ...).
    """

    path: str
    kind: str
    signals: dict[str, np.ndarray]
    rate_hz: float | None = None
    rate_from: str = ""
    time: str | None = None
    numbered: bool = False
    labels: dict[str, tuple[str, ...]] = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        """Signal names in file order."""
        return list(self.signals)

    @property
    def samples(self) -> int:
        """Length of the signals."""
        return int(next(iter(self.signals.values())).shape[0]) if self.signals else 0


def read_table(path: str) -> Table:
    """Read a text, NPZ or MAT file (by its suffix) into a :class:`Table`.

    Raises
    ------
    DataError
        For an unknown suffix, an unreadable or malformed file, signals of
        different lengths, or a time column that is not uniformly spaced.
    """
    suffix = Path(path).suffix.lower()
    if suffix in TEXT_SUFFIXES:
        table = _read_text(path)
    elif suffix == ".npz":
        table = _read_npz(path)
    elif suffix == ".mat":
        table = _read_mat(path)
    else:
        raise DataError(f"{path}: unknown data file type {suffix or '(none)'}; use .mcap, .csv, "
                        ".txt, .npz or .mat")
    if not table.signals:
        raise DataError(f"{path} holds no signals")
    return table


def time_rate(t: np.ndarray, path: str, name: str) -> float:
    """The sample rate of a uniformly spaced, increasing time column."""
    t = np.asarray(t, dtype=float).ravel()
    if t.size < 2:
        raise DataError(f"{path}: the time column {name} has fewer than two samples")
    if not np.all(np.isfinite(t)):
        raise DataError(f"{path}: the time column {name} holds NaN or infinite values")
    steps = np.diff(t)
    step = float(np.median(steps))
    if step <= 0:
        raise DataError(f"{path}: the time column {name} does not increase")
    worst = int(np.argmax(np.abs(steps - step)))
    if abs(steps[worst] - step) > TIME_JITTER * step:
        raise DataError(
            f"{path}: the time column {name} is not uniformly spaced (step {steps[worst]:.6g} s "
            f"at sample {worst + 1}, typical step {step:.6g} s); resample the data first"
        )
    return 1.0 / step


# -- text ------------------------------------------------------------------------------


def _data_lines(path: str) -> tuple[list[str], int, str]:
    """The first few non-comment lines, the lines before them, and the last comment line."""
    try:
        with open(path, encoding="utf-8-sig") as fh:
            lines, skipped, comment = [], 0, ""
            for line in fh:
                text = line.strip()
                if not lines and (not text or text[0] in "#%"):
                    skipped += 1
                    comment = text.lstrip("#% ") if text else comment
                    continue
                if text and text[0] not in "#%":
                    lines.append(text)
                if len(lines) >= 3:
                    break
    except UnicodeDecodeError:
        raise DataError(f"{path} is not a text file (it is not UTF-8 text)") from None
    except OSError as exc:
        raise DataError(f"cannot read {path}: {exc.strerror or exc}") from None
    return lines, skipped, comment


def _delimiter(line: str) -> str | None:
    # semicolons first: files that use them often write decimal commas inside the fields
    for sep in (";", "\t", ","):
        if sep in line:
            return sep
    return None  # white space


def _split(line: str, sep: str | None) -> list[str]:
    return [tok.strip().strip('"').strip("'").strip() for tok in
            (line.split(sep) if sep else line.split())]


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _read_text(path: str) -> Table:
    lines, skipped, comment = _data_lines(path)
    if not lines:
        raise DataError(f"{path} holds no data lines")
    sep = _delimiter(lines[0])
    first = _split(lines[0], sep)
    header = not all(_is_number(tok) for tok in first if tok)
    names = first if header else []
    if not header and comment:
        # numpy.savetxt(header=...) writes the names as a comment line just above the data
        named = _split(comment, sep)
        if len(named) == len(first) and not any(_is_number(tok) for tok in named):
            names = named
    if names:
        names = [tok or f"col{i}" for i, tok in enumerate(names)]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise DataError(f"{path}: the header names the column {dupes[0]!r} twice")
    try:
        values = np.loadtxt(path, delimiter=sep, comments=("#", "%"), ndmin=2,
                            skiprows=skipped + (1 if header else 0), encoding="utf-8-sig")
    except ValueError as exc:
        raise DataError(f"{path}: {_loadtxt_message(exc)}") from None
    except OSError as exc:
        raise DataError(f"cannot read {path}: {exc.strerror or exc}") from None
    if values.size == 0:
        raise DataError(f"{path} holds no data rows")
    if not names:
        names = [f"col{i}" for i in range(values.shape[1])]
    if len(names) != values.shape[1]:
        raise DataError(f"{path}: the header names {len(names)} columns but the rows hold "
                        f"{values.shape[1]}")
    signals = {name: values[:, i] for i, name in enumerate(names)}
    time = next((n for n in names if n.lower() in TIME_NAMES), None)
    return Table(path, "text", signals, time=time, numbered=True)


def _loadtxt_message(exc: ValueError) -> str:
    text = str(exc).split(";")[0].strip().rstrip(".")
    match = re.search(r"columns changed from (\d+) to (\d+) at row (\d+)", text)
    if match:
        return (f"rows have different numbers of columns ({match.group(1)}, then "
                f"{match.group(2)} at data row {match.group(3)})")
    return text or "cannot parse the numbers"


# -- NPZ and MAT ---------------------------------------------------------------------------


def _settings(arrays: dict[str, np.ndarray], path: str) -> tuple[float | None, str]:
    """The sample rate stated by scalar entries (period or rate), checked for agreement."""
    found: list[tuple[float, str]] = []
    for key, value in arrays.items():
        low = key.lower()
        if low not in PERIOD_KEYS and low not in RATE_KEYS:
            continue
        if value.size != 1 or not np.issubdtype(value.dtype, np.number):
            raise DataError(f"{path}: {key} must be one number")
        x = float(np.real(value.ravel()[0]))
        if not (np.isfinite(x) and x > 0):
            kind = "sample period" if low in PERIOD_KEYS else "sample rate"
            raise DataError(f"{path}: the {kind} must be positive, got {key} = {x:g}")
        found.append((1.0 / x if low in PERIOD_KEYS else x, key))
    if not found:
        return None, ""
    rate, key = found[0]
    for other, other_key in found[1:]:
        if abs(other - rate) > 1e-6 * rate:
            raise DataError(f"{path}: {key} and {other_key} state different sample rates "
                            f"({rate:g} and {other:g} Hz)")
    return rate, f"the {key} entry"


def _keyed(path: str, kind: str, arrays: dict[str, np.ndarray]) -> Table:
    """Signals from named arrays: numeric, not scalar, with the file's common length."""
    rate, rate_from = _settings(arrays, path)
    candidates = {}
    for key, value in arrays.items():
        if value.size <= 1 or not (np.issubdtype(value.dtype, np.number)
                                   or value.dtype == bool):
            continue
        if value.ndim > 2:
            continue
        if kind == "mat" and value.ndim == 2 and value.shape[0] < value.shape[1]:
            value = value.T  # MATLAB row vectors and channels-by-samples matrices
        if value.ndim == 2 and value.shape[1] == 1:
            value = value[:, 0]
        if np.iscomplexobj(value):
            continue
        candidates[key] = value.astype(float)
    labels = {}
    for key, names_key in (("u", "inputs"), ("y", "outputs")):
        if names_key in arrays and key in candidates:
            names = tuple(str(s).strip() for s in np.ravel(arrays[names_key]))
            width = 1 if candidates[key].ndim == 1 else candidates[key].shape[1]
            if len(names) == width:
                labels[key] = names
    time = next((k for k in candidates if k.lower() in TIME_NAMES and candidates[k].ndim == 1),
                None)
    return Table(path, kind, candidates, rate, rate_from, time, False, labels)


def _read_npz(path: str) -> Table:
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {key: np.array(npz[key]) for key in npz.files}
    except (OSError, ValueError, EOFError) as exc:
        raise DataError(f"{path} is not a readable .npz file ({exc})") from None
    return _keyed(path, "npz", arrays)


def _read_mat(path: str) -> Table:
    import scipy.io

    try:
        raw = scipy.io.loadmat(path, squeeze_me=False, chars_as_strings=True)
    except NotImplementedError:
        raise DataError(f"{path} is a MATLAB v7.3 (HDF5) file, which scipy cannot read; save it "
                        "with save(..., '-v7') or export it as CSV") from None
    except (OSError, ValueError, TypeError, EOFError) as exc:
        raise DataError(f"{path} is not a readable MATLAB .mat file ({exc})") from None
    arrays = {}
    for key, value in raw.items():
        if key.startswith("__") or not isinstance(value, np.ndarray):
            continue
        if value.dtype.kind in "USO":  # strings and cell arrays (channel names)
            if key in ("inputs", "outputs"):
                arrays[key] = np.array([_mat_string(v) for v in np.ravel(value)])
            continue
        if value.dtype.names is not None:  # MATLAB structs are not signals
            continue
        arrays[key] = value
    return _keyed(path, "mat", arrays)


def _mat_string(value) -> str:
    while isinstance(value, np.ndarray) and value.size == 1 and value.dtype.kind == "O":
        value = value.ravel()[0]
    if isinstance(value, np.ndarray):
        return "".join(str(v) for v in np.ravel(value))
    return str(value)
