"""Model validation (paper section 6): prediction-error ratios, projection, matching, Bode.

* :func:`prediction_error` is eq (40), ``delta_i = RMS(y_i - y_hat_i) / RMS(y_i)``
  and their mean; :func:`fit_percent` is the familiar ``100 (1 - ||y - y_hat|| /
  ||y - mean(y)||)`` per output.
* **Data projection**: simulate past the identification window (the paper shows
  twice its length) and compare; :func:`data_projection` reports the whole window
  and the part beyond the fit.
* **Data matching**: drive the model with another recording's input and compare
  with that recording's outputs; that is :func:`validate` on the other data.
* :func:`frequency_response` gives ``C (zI - A)^-1 B + D`` on the unit circle per
  output and input (the paper's Figure 12).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import DataError
from .modal import ModalForm
from .model import jsonable
from .simulate import ModelLike, simulate


def _pair(y: np.ndarray, y_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray(y, dtype=float)
    y_hat = np.asarray(y_hat, dtype=float)
    if y.ndim == 1:
        y, y_hat = y[:, None], y_hat.reshape(-1, 1)
    if y.shape != y_hat.shape:
        raise DataError(f"measured outputs have shape {y.shape}, simulated {y_hat.shape}")
    return y, y_hat


def prediction_error(y: np.ndarray, y_hat: np.ndarray) -> tuple[np.ndarray, float]:
    """RMS prediction-error ratios (eq 40).

    Parameters
    ----------
    y : ndarray, shape (K, m)
        Measured (preprocessed) outputs.
    y_hat : ndarray, shape (K, m)
        Model outputs.

    Returns
    -------
    delta : ndarray, shape (m,)
        ``RMS(y_i - y_hat_i) / RMS(y_i)``.
    delta_mean : float
        Their mean, ``delta_bar``.

    Raises
    ------
    DataError
        When an output is identically zero (its ratio is undefined).

    Examples
    --------
    >>> y = np.array([[1.0], [-1.0]])
    >>> prediction_error(y, 0.9 * y)[0].round(6).tolist()
    [0.1]
    """
    y, y_hat = _pair(y, y_hat)
    rms = np.sqrt(np.mean(y * y, axis=0))
    if np.any(rms == 0):
        raise DataError(f"output {int(np.argmin(rms)) + 1} is zero; its prediction-error "
                        "ratio is undefined")
    with np.errstate(over="ignore", invalid="ignore"):  # an unstable model may overflow: inf
        delta = np.sqrt(np.mean((y - y_hat) ** 2, axis=0)) / rms
    return delta, float(np.mean(delta))


def fit_percent(y: np.ndarray, y_hat: np.ndarray) -> np.ndarray:
    """Normalised fit ``100 (1 - ||y_i - y_hat_i|| / ||y_i - mean(y_i)||)`` per output."""
    y, y_hat = _pair(y, y_hat)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        spread = np.linalg.norm(y - y.mean(axis=0), axis=0)
        err = np.linalg.norm(y - y_hat, axis=0)
        return np.where(spread > 0, 100.0 * (1.0 - err / spread), np.nan)


@dataclass(frozen=True)
class Validation:
    """A model compared with data.

    Attributes
    ----------
    samples : int
    delta : ndarray, shape (m,)
        Eq (40) ratios.
    delta_mean : float
    fit_percent : ndarray, shape (m,)
    y_hat : ndarray, shape (K, m)
        The model's output.
    """

    samples: int
    delta: np.ndarray
    delta_mean: float
    fit_percent: np.ndarray
    y_hat: np.ndarray

    def to_json(self) -> dict:
        """``{"samples", "delta", "delta_mean"}`` as ``ident validate --json`` prints it."""
        return jsonable({"samples": int(self.samples), "delta": [float(x) for x in self.delta],
                         "delta_mean": float(self.delta_mean)})


def compare(y: np.ndarray, y_hat: np.ndarray) -> Validation:
    """:class:`Validation` of given model outputs against measured ones."""
    y, y_hat = _pair(y, y_hat)
    delta, mean = prediction_error(y, y_hat)
    return Validation(y.shape[0], delta, mean, fit_percent(y, y_hat), y_hat)


def validate(model: ModelLike, u: np.ndarray, y: np.ndarray,
             x0: np.ndarray | None = None) -> Validation:
    """Simulate ``model`` with ``u`` and compare with ``y`` (eq 40).

    With another recording's data this is the paper's data-matching validation.

    Parameters
    ----------
    model : Model, ModalForm or (A, B, C, D)
    u : ndarray, shape (K, r)
    y : ndarray, shape (K, m)
        In the model's output units.
    x0 : ndarray, optional
        Initial state (zero: the model starts at rest).
    """
    return compare(y, simulate(model, u, x0))


@dataclass(frozen=True)
class Projection:
    """Data projection: the whole window and the part after the identification data."""

    whole: Validation
    beyond: Validation | None


def data_projection(model: ModelLike, u: np.ndarray, y: np.ndarray,
                    fit_samples: int) -> Projection:
    """Simulate past the identification window and compare (section 6).

    Parameters
    ----------
    model : Model, ModalForm or (A, B, C, D)
    u, y : ndarray
        A window that starts where the identification data started and runs longer
        (the paper: twice as long).
    fit_samples : int
        Length of the identification data; ``beyond`` compares the samples after it.
    """
    whole = validate(model, u, y)
    k = int(fit_samples)
    beyond = compare(np.asarray(y)[k:], whole.y_hat[k:]) if 0 < k < whole.samples else None
    return Projection(whole, beyond)


def frequency_response(model: ModelLike, freqs_hz: np.ndarray) -> np.ndarray:
    """``H(e^{j 2 pi f dt}) = C (zI - A)^-1 B + D`` at each frequency.

    Parameters
    ----------
    model : Model, ModalForm or (A, B, C, D)
        A tuple is taken to have ``dt = 1``.
    freqs_hz : ndarray, shape (F,)

    Returns
    -------
    ndarray, shape (F, m, r), complex

    Examples
    --------
    >>> a, b, c, d = np.array([[0.5]]), np.array([[1.0]]), np.array([[0.5]]), np.zeros((1, 1))
    >>> complex(frequency_response((a, b, c, d), np.array([0.0]))[0, 0, 0])
    (1+0j)
    """
    freqs = np.atleast_1d(np.asarray(freqs_hz, dtype=float))
    if isinstance(model, ModalForm):
        z = np.exp(2j * np.pi * freqs * model.dt)
        resolvent = 1.0 / (z[:, None] - model.lam[None, :])  # (F, n)
        return np.einsum("mn,fn,nr->fmr", model.C, resolvent, model.B) + model.D[None]
    if isinstance(model, tuple):
        a, b, c, d = (np.asarray(x, dtype=float) for x in model)
        dt = 1.0
    else:
        a, b, c, d, dt = model.A, model.B, model.C, model.D, model.dt
    z = np.exp(2j * np.pi * freqs * dt)
    eye = np.eye(a.shape[0])
    out = np.empty((len(freqs), c.shape[0], b.shape[1]), dtype=complex)
    for i, zi in enumerate(z):
        out[i] = c @ np.linalg.solve(zi * eye - a, b) + d
    return out
