"""Data preprocessing before ORSE (paper section 6), each step switchable, and presets.

Presets (``ident --preprocess``): ``paper`` is every step below, the default for
rig data; ``none`` is no step, the default for other data; ``detrend`` removes a
least-squares straight line from every input and output (``mean`` removes only
their means), the usual first step for data that do not start at rest.

The paper's steps, in its order:

1. **Low-pass**: a second-order Butterworth filter, cut-off 50 Hz, on the outputs.
   By default it runs forwards and backwards (zero phase, ``sosfiltfilt``): the
   filtered outputs keep the plant's phase, so the identified model does not have
   to spend states on the filter's own poles, and offline there is no causality to
   respect. ``mode="causal"`` runs it once forwards (starting in steady state at the
   first sample), as a real-time filter would; the model then includes the filter
   (a 50 Hz pair with zeta 0.71). The paper's 19th-order model (Table 7) lists no
   such mode, which suggests it filtered with zero phase too.
   Note that zero-phase filtering squares the magnitude response (-6 dB at the
   cut-off instead of -3 dB).
2. **Bias removal**: each output's sensor offset is subtracted: its mean over the
   leading rest samples, those before the input first leaves zero (at most
   ``bias_samples``); with no rest period, the first sample. Causality (``D = 0``)
   makes the outputs at those samples the sensor offsets.
3. **Zero mean**: the listed outputs (the rig's strain bridges, outputs 3 and 4)
   have their mean over the window removed, which absorbs bridge drift.
4. **Zero initial output**: ``y(1) = 0`` for the other outputs (the identified model
   starts at rest). It is not applied to the zero-mean outputs, whose mean the paper
   fixes explicitly; subtracting their first sample as well would undo it.
5. **Scaling**: each output is multiplied by ``s_i = max|u| / max|y_i|`` so every
   output has the input's peak magnitude; this keeps the least-squares steps from
   favouring the largest signals [6]. The identified ``C`` is divided by ``s_i``
   afterwards (the model is stored in volts); the factors are kept so that rankings
   can be expressed in the fit's scaled units, as the paper's Tables 5, 7, 9 are.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .choices import PRESETS
from .errors import DataError
from .reductions import column_mean, column_peak

#: detrending choices: nothing, the mean, or a straight line (inputs and outputs alike)
DETREND = ("none", "constant", "linear")


@dataclass(frozen=True)
class PreprocessOptions:
    """Which section-6 steps to apply, and their settings.

    Attributes
    ----------
    lowpass : bool
        Apply the Butterworth low-pass to the outputs.
    cutoff_hz : float
        Its cut-off frequency (50 Hz in the paper).
    filter_order : int
        Its order (2 in the paper).
    mode : str
        ``"zero-phase"`` (default) or ``"causal"``.
    bias : bool
        Remove each output's sensor offset.
    bias_samples : int
        Longest leading rest segment averaged for the offset.
    zero_mean : tuple of int
        Outputs (0-based) made zero mean; the rig's strain bridges are ``(2, 3)``.
    zero_initial : bool
        Force ``y(1) = 0`` on the outputs not in ``zero_mean``.
    scale : bool
        Scale every output to the input's peak magnitude.
    scales : tuple of float, optional
        Fixed scale factors (a fit's), used instead of computing them.
    detrend : str
        ``"none"``, ``"constant"`` (remove the means) or ``"linear"`` (remove a
        least-squares line), applied to the inputs and the outputs before any other step.
    preset : str
        The preset these options came from (``"paper"``, ``"none"``, ...), for the record.
    """

    lowpass: bool = True
    cutoff_hz: float = 50.0
    filter_order: int = 2
    mode: str = "zero-phase"
    bias: bool = True
    bias_samples: int = 300
    zero_mean: tuple[int, ...] = ()
    zero_initial: bool = True
    scale: bool = True
    scales: tuple[float, ...] | None = None
    detrend: str = "none"
    preset: str = "paper"

    def __post_init__(self) -> None:
        if self.detrend not in DETREND:
            raise DataError(f"detrend must be one of {', '.join(DETREND)}, got {self.detrend!r}")
        if self.mode not in ("zero-phase", "causal"):
            raise DataError(f"filter mode must be 'zero-phase' or 'causal', got {self.mode!r}")
        if self.lowpass and not (self.cutoff_hz > 0 and self.filter_order >= 1):
            raise DataError("the low-pass filter needs a positive cut-off and order")
        object.__setattr__(self, "zero_mean", tuple(int(i) for i in self.zero_mean))
        if self.scales is not None:
            object.__setattr__(self, "scales", tuple(float(s) for s in self.scales))

    @classmethod
    def off(cls) -> PreprocessOptions:
        """Every step disabled (``--preprocess none``, ``--no-preprocess``)."""
        return cls(lowpass=False, bias=False, zero_mean=(), zero_initial=False, scale=False,
                   preset="none")

    @classmethod
    def preset_named(cls, name: str, outputs: Sequence[str] = (), **changes: Any
                     ) -> PreprocessOptions:
        """The options of a ``--preprocess`` preset.

        Parameters
        ----------
        name : {"paper", "none", "detrend", "mean"}
        outputs : sequence of str
            Output names (``paper`` makes the ``*strain*`` outputs zero mean).
        **changes
            Settings of the paper's steps (``lowpass``, ``cutoff_hz``, ...) for ``paper``.

        Examples
        --------
        >>> PreprocessOptions.preset_named("detrend").detrend
        'linear'
        """
        if name not in PRESETS:
            raise DataError(f"unknown preprocessing {name!r}; choose one of {', '.join(PRESETS)}")
        if name == "paper":
            return cls.for_outputs(outputs, **changes)
        off = cls.off()
        return dataclasses.replace(off, detrend={"none": "none", "detrend": "linear",
                                                 "mean": "constant"}[name], preset=name)

    @classmethod
    def for_outputs(cls, outputs: Sequence[str], **changes: Any) -> PreprocessOptions:
        """The paper's steps, with the outputs named ``*strain*`` made zero mean."""
        strain = tuple(i for i, name in enumerate(outputs) if "strain" in name.lower())
        return cls(zero_mean=strain, **changes)

    @property
    def enabled(self) -> bool:
        """True when any step is on."""
        return (self.lowpass or self.bias or bool(self.zero_mean) or self.zero_initial
                or self.scale or self.detrend != "none")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (stored in a model file's ``source``)."""
        return {
            "lowpass": {"enabled": self.lowpass, "cutoff_hz": self.cutoff_hz,
                        "order": self.filter_order, "mode": self.mode},
            "bias": {"enabled": self.bias, "max_samples": self.bias_samples},
            "zero_mean": list(self.zero_mean),
            "zero_initial": self.zero_initial,
            "scale": self.scale,
            "scales": None if self.scales is None else list(self.scales),
            "detrend": self.detrend,
            "preset": self.preset,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PreprocessOptions:
        """Inverse of :meth:`to_dict` (missing keys take the defaults)."""
        try:
            low = data.get("lowpass", {})
            bias = data.get("bias", {})
            scales = data.get("scales")
            return cls(
                lowpass=bool(low.get("enabled", True)),
                cutoff_hz=float(low.get("cutoff_hz", 50.0)),
                filter_order=int(low.get("order", 2)),
                mode=str(low.get("mode", "zero-phase")),
                bias=bool(bias.get("enabled", True)),
                bias_samples=int(bias.get("max_samples", 300)),
                zero_mean=tuple(int(i) for i in data.get("zero_mean", ())),
                zero_initial=bool(data.get("zero_initial", True)),
                scale=bool(data.get("scale", True)),
                scales=None if scales is None else tuple(float(s) for s in scales),
                detrend=str(data.get("detrend", "none")),
                preset=str(data.get("preset", "paper")),
            )
        except (AttributeError, TypeError, ValueError) as exc:
            raise DataError(f"the recorded preprocessing settings are malformed ({exc})") from None


@dataclass(frozen=True)
class PreprocessResult:
    """Preprocessed outputs and what was done to them.

    Attributes
    ----------
    y : ndarray, shape (K, m)
        Outputs after every enabled step (scaled units when scaling is on).
    scales : ndarray, shape (m,)
        ``s_i``; ones when scaling is off. ``y = s * (filtered y - offsets)``.
    offsets : ndarray, shape (m,)
        Total constant removed from each (filtered) output, in volts.
    options : PreprocessOptions
        The options, with ``scales`` filled in.
    u : ndarray, shape (K, r)
        The inputs as the model sees them (detrended if asked; otherwise as given).
    """

    y: np.ndarray
    scales: np.ndarray
    offsets: np.ndarray
    options: PreprocessOptions
    u: np.ndarray | None = None

    @property
    def volts(self) -> np.ndarray:
        """The preprocessed outputs before scaling (volts)."""
        return self.y / self.scales

    def to_dict(self) -> dict[str, Any]:
        """Options plus the offsets, for a model's provenance."""
        out = self.options.to_dict()
        out["offsets"] = [float(x) for x in self.offsets]
        return out


def lowpass(y: np.ndarray, dt: float, cutoff_hz: float = 50.0, order: int = 2,
            mode: str = "zero-phase") -> np.ndarray:
    """Butterworth low-pass of each column of ``y`` (section 6).

    Parameters
    ----------
    y : ndarray, shape (K, m)
    dt : float
        Sample period (s).
    cutoff_hz : float
        Cut-off, below the Nyquist frequency ``1 / (2 dt)``.
    order : int
        Filter order.
    mode : str
        ``"zero-phase"`` (forward-backward) or ``"causal"`` (forward, from steady state).

    Raises
    ------
    DataError
        When the cut-off is not below the Nyquist frequency or the record is too short
        for the zero-phase filter's padding.
    """
    nyquist = 0.5 / dt
    if not 0 < cutoff_hz < nyquist:
        raise DataError(
            f"the low-pass cut-off {cutoff_hz:g} Hz is not below the Nyquist frequency "
            f"{nyquist:g} Hz of these data"
        )
    import scipy.signal  # here, not at import: `ident --help` stays fast

    sos = scipy.signal.butter(order, cutoff_hz, fs=1.0 / dt, output="sos")
    if mode == "causal":
        zi = scipy.signal.sosfilt_zi(sos)[:, :, None] * y[0][None, None, :]
        return scipy.signal.sosfilt(sos, y, axis=0, zi=zi)[0]
    try:
        return scipy.signal.sosfiltfilt(sos, y, axis=0)
    except ValueError:
        raise DataError(f"{y.shape[0]} samples are too few for the zero-phase filter") from None


def detrend(x: np.ndarray, kind: str = "linear") -> np.ndarray:
    """Each column of ``x`` less its mean (``"constant"``) or least-squares line (``"linear"``).

    Examples
    --------
    >>> detrend(np.c_[[1.0, 2.0, 3.0]]).round(12).ravel().tolist()
    [0.0, 0.0, 0.0]
    """
    x = np.asarray(x, dtype=float)
    if kind == "none":
        return x.copy()
    if kind == "constant":
        return x - x.mean(axis=0)
    if kind != "linear":
        raise DataError(f"detrend must be one of {', '.join(DETREND)}, got {kind!r}")
    k = np.linspace(-1.0, 1.0, x.shape[0])[:, None]  # centred: mean and slope decouple
    slope = (k * (x - x.mean(axis=0))).sum(axis=0) / max(float((k * k).sum()), 1e-300)
    return x - x.mean(axis=0) - k * slope


def prepare_input(u: np.ndarray, options: PreprocessOptions) -> np.ndarray:
    """The inputs as a model fitted with ``options`` saw them (detrended when asked)."""
    u = np.asarray(u, dtype=float)
    u = u[:, None] if u.ndim == 1 else u
    return detrend(u, options.detrend) if options.detrend != "none" else u


def rest_length(u: np.ndarray, limit: int) -> int:
    """Leading samples before the input first leaves zero (at most ``limit``, at least 1)."""
    moving = np.flatnonzero(np.any(u != 0, axis=1))
    first = moving[0] if moving.size else u.shape[0]
    return int(max(1, min(first, limit)))


def preprocess(u: np.ndarray, y: np.ndarray, dt: float,
               options: PreprocessOptions | None = None) -> PreprocessResult:
    """Apply the paper's section-6 preprocessing to the outputs.

    Parameters
    ----------
    u : ndarray, shape (K, r)
        Inputs (used for the rest period and the scaling; never modified).
    y : ndarray, shape (K, m)
        Measured outputs (volts).
    dt : float
        Sample period (s).
    options : PreprocessOptions, optional
        Steps to apply; all of the paper's (without zero-mean outputs) by default.

    Returns
    -------
    PreprocessResult

    Examples
    --------
    >>> u = np.r_[np.zeros(5), np.ones(5)][:, None]
    >>> y = np.c_[np.r_[np.full(6, 2.0), np.arange(4.0) + 3]]
    >>> opts = PreprocessOptions(lowpass=False)
    >>> preprocess(u, y, 0.01, opts).y.ravel()
    array([0.  , 0.  , 0.  , 0.  , 0.  , 0.  , 0.25, 0.5 , 0.75, 1.  ])
    """
    options = options or PreprocessOptions()
    with np.errstate(all="ignore"):  # overflow is checked on the result, in words
        result = _preprocess(u, y, dt, options)
    bad = ~np.isfinite(result.y)
    if bad.any():
        k, ch = np.argwhere(bad)[0]
        raise DataError(f"output {ch + 1} is not finite after preprocessing (from sample {k}): "
                        "its values are too large or too small for the steps (scale factor "
                        f"{result.scales[ch]:.3g}); rescale the data")
    return result


def _preprocess(u: np.ndarray, y: np.ndarray, dt: float,
                options: PreprocessOptions) -> PreprocessResult:
    u = np.asarray(u, dtype=float)
    y = np.array(y, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    m = y.shape[1]
    bad = [i for i in options.zero_mean if not 0 <= i < m]
    if bad:
        raise DataError(f"zero-mean output index {bad[0]} is out of range for {m} outputs")
    offsets = np.zeros(m)
    if options.detrend != "none":
        raw = y
        u, y = prepare_input(u, options), detrend(y, options.detrend)
        offsets += (raw - y).mean(axis=0)
    if options.lowpass:
        y = lowpass(y, dt, options.cutoff_hz, options.filter_order, options.mode)
    if options.bias:
        bias = column_mean(y[: rest_length(u, options.bias_samples)])
        y -= bias
        offsets += bias
    if options.zero_mean:
        idx = list(options.zero_mean)
        mean = column_mean(y)[idx]
        y[:, idx] -= mean
        offsets[idx] += mean
    if options.zero_initial:
        idx = [i for i in range(m) if i not in options.zero_mean]
        first = y[0, idx].copy()
        y[:, idx] -= first
        offsets[idx] += first
    scales = np.ones(m)
    if options.scale:
        if options.scales is not None:
            if len(options.scales) != m:
                raise DataError(f"{len(options.scales)} recorded scale factors for {m} outputs")
            scales = np.array(options.scales)
        else:
            if not np.any(u):
                raise DataError("the input is zero, so the outputs cannot be scaled to its peak")
            peak = column_peak(y)
            dead = np.flatnonzero(peak == 0)
            if dead.size:
                raise DataError(f"output {dead[0] + 1} is zero after preprocessing; it cannot "
                                "be scaled")
            scales = np.max(np.abs(u)) / peak
        y *= scales
    options = dataclasses.replace(options, scales=tuple(float(s) for s in scales)
                                  if options.scale else None)
    return PreprocessResult(y, scales, offsets, options, u)
