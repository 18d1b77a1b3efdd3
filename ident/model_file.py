"""The model file (``docs/model-file.md``) and conversions to scipy.signal and python-control.

A model file is JSON::

    {"format": "flexrig.model/1", "dt": 0.0033333333333333335,
     "A": [[...]], "B": [[...]], "C": [[...]], "D": [[...]],
     "inputs": ["command_v"],
     "outputs": ["hub_angle_v", "motor_speed_v", "base_strain_v", "mid_strain_v"],
     "source": {...}}

with real matrices in volts (the fit's output scaling undone) and ``source``
holding the provenance: recording, window, order, block rows, preprocessing
(including the scale factors), kept modes, update.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import IdentError, ModelFileError

FORMAT = "flexrig.model/1"
#: names of the rig's signals (``docs/recording-format.md``), used when data carry no names
RIG_INPUTS = ("command_v",)
RIG_OUTPUTS = ("hub_angle_v", "motor_speed_v", "base_strain_v", "mid_strain_v")


def default_names(n_inputs: int, n_outputs: int) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The rig's signal names for 1 input and 4 outputs, else ``u1..``, ``y1..``."""
    if (n_inputs, n_outputs) == (1, 4):
        return RIG_INPUTS, RIG_OUTPUTS
    return (tuple(f"u{i + 1}" for i in range(n_inputs)),
            tuple(f"y{i + 1}" for i in range(n_outputs)))


def _matrix(name: str, value: Any, shape: tuple[int | None, int | None]) -> np.ndarray:
    if type(value) is np.ndarray and value.dtype == np.float64 and value.ndim == 2:
        # the common case (a model built from arrays): a copy, the checks below
        x = value.copy()
    else:
        try:
            x = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise ModelFileError(f"{name} is not a matrix of numbers") from None
    if x.ndim == 1 and x.size == 0:
        x = x.reshape(shape[0] or 0, shape[1] or 0)
    if x.ndim != 2:
        raise ModelFileError(f"{name} must be a 2-D matrix, got an array of shape {x.shape}")
    expected = tuple(x.shape[i] if s is None else s for i, s in enumerate(shape))
    if x.shape != expected:
        raise ModelFileError(f"{name} has shape {x.shape}, expected {expected}")
    if not np.isfinite(x).all():
        raise ModelFileError(f"{name} contains NaN or infinite entries")
    return x


def check_matrices(a: Any, b: Any, c: Any, d: Any) -> tuple[np.ndarray, ...]:
    """Validate ``A`` (n, n), ``B`` (n, r), ``C`` (m, n), ``D`` (m, r); say actual and expected."""
    a = _matrix("A", a, (None, None))
    n = a.shape[0]
    if a.shape != (n, n):
        raise ModelFileError(f"A has shape {a.shape}, expected a square ({n}, {n}) matrix")
    b = _matrix("B", b, (n, None))
    c = _matrix("C", c, (None, n))
    d = _matrix("D", d, (c.shape[0], b.shape[1]))
    return a, b, c, d


@dataclass(frozen=True)
class Model:
    """A discrete-time state-space model ``x(k+1) = A x + B u``, ``y = C x + D u``, in volts.

    Attributes
    ----------
    A, B, C, D : ndarray
        Real matrices, shapes (n, n), (n, r), (m, n), (m, r).
    dt : float
        Sample period (s).
    inputs, outputs : tuple of str
        Signal names, ``r`` and ``m`` of them.
    source : dict
        Provenance (free form, JSON-serialisable).
    K : ndarray or None
        Kalman gain (n, m) of the innovation form ``x(k+1) = A x + B u + K e``,
        ``y = C x + D u + e`` (:mod:`ident.innovation`), when estimated.
    innovation_covariance : ndarray or None
        ``E[e e^T]`` (m, m), volts squared, with ``K``.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    source: dict[str, Any] = field(default_factory=dict)
    K: np.ndarray | None = None
    innovation_covariance: np.ndarray | None = None

    def __post_init__(self) -> None:
        a, b, c, d = check_matrices(self.A, self.B, self.C, self.D)
        for name, x in (("A", a), ("B", b), ("C", c), ("D", d)):
            x.setflags(write=False)
            object.__setattr__(self, name, x)
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise ModelFileError(f"dt must be a positive number of seconds, got {self.dt!r}")
        object.__setattr__(self, "dt", float(self.dt))
        inputs = tuple(map(str, self.inputs))
        outputs = tuple(map(str, self.outputs))
        if not inputs or not outputs:
            ins, outs = default_names(b.shape[1], c.shape[0])
            inputs, outputs = inputs or ins, outputs or outs
        if len(inputs) != b.shape[1]:
            raise ModelFileError(f"{len(inputs)} input names for {b.shape[1]} input(s)")
        if len(outputs) != c.shape[0]:
            raise ModelFileError(f"{len(outputs)} output names for {c.shape[0]} output(s)")
        object.__setattr__(self, "inputs", inputs)
        object.__setattr__(self, "outputs", outputs)
        object.__setattr__(self, "source", dict(self.source))
        if (self.K is None) != (self.innovation_covariance is None):
            raise ModelFileError("K and innovation_covariance come together: give both or "
                                 "neither")
        if self.K is not None:
            k = _matrix("K", self.K, (a.shape[0], c.shape[0]))
            re = _matrix("innovation_covariance", self.innovation_covariance,
                         (c.shape[0], c.shape[0]))
            for x in (k, re):
                x.setflags(write=False)
            object.__setattr__(self, "K", k)
            object.__setattr__(self, "innovation_covariance", re)

    @property
    def n(self) -> int:
        """Order."""
        return int(self.A.shape[0])

    @property
    def m(self) -> int:
        """Number of outputs."""
        return int(self.C.shape[0])

    @property
    def r(self) -> int:
        """Number of inputs."""
        return int(self.B.shape[1])

    def to_dict(self) -> dict[str, Any]:
        """The ``flexrig.model/1`` JSON object (``docs/model-file.md``)."""
        return {
            "format": FORMAT,
            "dt": self.dt,
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "C": self.C.tolist(),
            "D": self.D.tolist(),
            "inputs": list(self.inputs),
            "outputs": list(self.outputs),
            "source": jsonable(self.source),
            **({} if self.K is None else {
                "K": self.K.tolist(),
                "innovation_covariance": self.innovation_covariance.tolist()}),
        }

    @property
    def has_innovation(self) -> bool:
        """True when the model carries a Kalman gain and an innovation covariance."""
        return self.K is not None

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Model:
        """Build from a ``flexrig.model/1`` object; :class:`ModelFileError` says what is wrong."""
        if not isinstance(data, Mapping):
            raise ModelFileError("a model file must hold a JSON object")
        if data.get("format") != FORMAT:
            raise ModelFileError(
                f"format is {data.get('format')!r}, expected {FORMAT!r}")
        missing = [k for k in ("dt", "A", "B", "C", "D") if k not in data]
        if missing:
            raise ModelFileError(f"the model lacks {', '.join(missing)}")
        names = {}
        for key in ("inputs", "outputs"):
            value = data.get(key, [])
            if not isinstance(value, Sequence) or isinstance(value, str):
                raise ModelFileError(f"{key} must be a list of names")
            names[key] = tuple(str(v) for v in value)
        source = data.get("source", {})
        if not isinstance(source, Mapping):
            raise ModelFileError("source must be a JSON object")
        dt = data["dt"]
        if isinstance(dt, bool) or not isinstance(dt, (int, float)):
            raise ModelFileError(f"dt must be a number, got {dt!r}")
        # K and its covariance are optional (files written before them load as before)
        return cls(data["A"], data["B"], data["C"], data["D"], float(dt), names["inputs"],
                   names["outputs"], dict(source), data.get("K"),
                   data.get("innovation_covariance"))

    def to_dlti(self):
        """The model as :class:`scipy.signal.dlti` (a discrete ``StateSpace``)."""
        import scipy.signal

        return scipy.signal.dlti(self.A, self.B, self.C, self.D, dt=self.dt)

    def to_control(self):
        """The model as a python-control ``StateSpace`` with ``dt`` and signal names.

        Raises
        ------
        IdentError
            When python-control is not installed.
        """
        try:
            import control
        except ImportError:
            raise IdentError("python-control is not installed (pip install control)") from None
        return control.ss(self.A, self.B, self.C, self.D, self.dt,
                          inputs=list(self.inputs), outputs=list(self.outputs))


def jsonable(value: Any) -> Any:
    """Plain JSON values: numpy scalars and arrays converted, NaN and infinities as None.

    The ``to_json`` objects of the results use it, so ``json.dumps(..., allow_nan=False)``
    always succeeds (an unstable model's error ratio may be infinite).
    """
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def save_model(model: Model, path: str | Path) -> None:
    """Write ``model`` as a ``flexrig.model/1`` JSON file (``docs/model-file.md``).

    Raises
    ------
    ModelFileError
        When the file cannot be written.
    """
    text = json.dumps(model.to_dict(), indent=1, allow_nan=False)
    try:
        Path(path).write_text(text + "\n", encoding="utf-8")
    except OSError as exc:
        raise ModelFileError(f"cannot write the model file {path}: {exc.strerror}") from None


def load_model(path: str | Path) -> Model:
    """Read and validate a ``flexrig.model/1`` model file (``docs/model-file.md``).

    Raises
    ------
    ModelFileError
        Missing or unreadable file, invalid JSON, wrong format or inconsistent shapes
        (the message gives the actual and expected shape).
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ModelFileError(f"model file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"cannot read the model file {path}: {exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"model file {path} is not valid JSON ({exc.msg}, line "
                             f"{exc.lineno})") from None
    try:
        return Model.from_dict(data)
    except ModelFileError as exc:
        raise ModelFileError(f"model file {path}: {exc}") from None


def model_from_modal(modal, inputs: Sequence[str] = (), outputs: Sequence[str] = (),
                     source: Mapping[str, Any] | None = None) -> Model:
    """A real block-diagonal :class:`Model` of a :class:`~ident.modal.ModalForm`."""
    a, b, c, d = modal.to_real()
    return Model(a, b, c, d, modal.dt, tuple(inputs), tuple(outputs), dict(source or {}))
