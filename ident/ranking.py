"""Ranking the modes: MRM (eq 26), MSV (eq 22) and Hankel singular values.

* **MRM**, the modal response magnitude (26): for each mode (a pair counted once,
  as its real response 2 Re(c_hat eta), eq 24; a real mode by eq 25), the largest
  over the outputs of the mean absolute response to the *actual* input,
  ``max_o (1/K) sum_k |y_eta_i(k)_o|``. It measures what a mode contributes to
  the data.
* **MSV**, the mode singular value (22), ``sqrt(|c_hat_i| (1 + |lambda_i| + ... +
  |lambda_i|^(k-2)) |b_hat_i|)``, ``|c_hat_i|`` the norm of the modal output column,
  ``|b_hat_i|`` of the modal input row and ``k`` the number of samples. It measures
  the mode's pulse response, so a heavily damped mode the input drives hard ranks
  low (the paper's Table 5, pair 9/10).
* **Hankel singular values** of the stable part, the balanced-truncation view the
  paper argues against, for comparison.

Rankings are invariant to how the eigenvectors are normalised. The paper's tables
are in the fit's scaled units: pass ``output_scale`` (a fit's scale factors) to
rank in them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.linalg

from .modal import ModalForm
from .simulate import first_order, mode_responses


def _scaled(modal: ModalForm, output_scale: Sequence[float] | None) -> ModalForm:
    return modal if output_scale is None else modal.scale_outputs(np.asarray(output_scale))


def mrm(modal: ModalForm, u: np.ndarray, output_scale: Sequence[float] | None = None
        ) -> np.ndarray:
    """Modal response magnitudes (eq 26), one per mode in ``modal.modes`` order.

    Parameters
    ----------
    modal : ModalForm
    u : ndarray, shape (K, r)
        The actual input (the identification input in the paper).
    output_scale : sequence of float, optional
        Multiply output ``i`` by ``output_scale[i]`` first (the fit's scale factors).

    Returns
    -------
    ndarray, shape (modes,)

    Examples
    --------
    >>> from ident.modal import modal_form
    >>> mf = modal_form(np.diag([0.5, 0.9]), np.ones((2, 1)), np.array([[1.0, 0.1]]), None, 1.0)
    >>> [round(float(v), 4) for v in mrm(mf, np.ones((2000, 1)))]
    [0.995, 1.998]
    """
    modal = _scaled(modal, output_scale)
    u = _checked_input(modal, u)
    return np.array([_mode_mrm(modal, mode, u) for mode in modal.modes])


def _checked_input(modal: ModalForm, u: np.ndarray) -> np.ndarray:
    u = np.asarray(u, dtype=float)
    u = u[:, None] if u.ndim == 1 else u
    if u.ndim != 2 or u.shape[1] != modal.r:  # the same refusal as the simulation
        next(mode_responses(modal, u), None)
    return u


def _mode_mrm(modal: ModalForm, mode, u: np.ndarray, bounds: np.ndarray | None = None
              ) -> float:
    """One mode's MRM (eq 26) from its simulated response.

    ``bounds`` (one per output, at least that output's mean absolute response): the
    outputs that cannot hold the largest are not summed.
    """
    n = u.shape[0]
    i = mode.index[0]
    if bounds is not None:
        return _mode_mrm_real(modal, mode, u, bounds)
    if mode.is_pair:
        eta = np.ascontiguousarray(first_order(modal.lam[i], u @ modal.B[i]), dtype=complex)
        # 2 Re(c eta) for every output at once: [Re eta, Im eta] (K, 2) - the complex
        # array's own memory, no copy - times (2, m)
        parts = eta.view(np.float64).reshape(n, 2)
        weights = np.vstack([2.0 * modal.C[:, i].real, -2.0 * modal.C[:, i].imag])
    else:
        parts = first_order(modal.lam[i].real, u @ modal.B[i].real)[:, None]
        weights = modal.C[:, i].real[None, :]
    return float(np.max(_abs_sums(parts, weights))) / n


def _mode_mrm_real(modal: ModalForm, mode, u: np.ndarray, bounds: np.ndarray) -> float:
    """:func:`_mode_mrm` in real arithmetic, the outputs that cannot hold the largest
    skipped (``bounds``: one per output, at least its mean absolute response).

    A real mode's response is ``c_o eta`` for every output, so its MRM is ``max_o |c_o|``
    times the mean of ``|eta|``: one filter. A pair's response at output ``o``, ``2 Re(c_o
    eta)``, is the real second-order filter ``(2 Re g z^-1 - 2 Re(g conj(lam)) z^-2) / (1 -
    2 Re(lam) z^-1 + |lam|^2 z^-2)`` of each input (``g = c_o b_s``): one real filter per
    output and input, the outputs in falling order of their bounds.
    """
    from scipy.signal import lfilter

    n = u.shape[0]
    i = mode.index[0]
    lam = complex(modal.lam[i])
    if not mode.is_pair:
        eta = first_order(lam.real, u @ modal.B[i].real)
        with np.errstate(over="ignore", invalid="ignore"):
            return float(np.max(np.abs(modal.C[:, i].real)) * np.abs(eta).sum()) / n
    den = np.array([1.0, -2.0 * lam.real, abs(lam) ** 2])

    def mean_abs(o: int) -> float:
        y = np.zeros(n)
        for s in range(modal.r):
            g = complex(modal.C[o, i]) * complex(modal.B[i, s])
            num = np.array([0.0, 2.0 * g.real, -2.0 * (g * lam.conjugate()).real])
            y += lfilter(num, den, u[:, s])
        with np.errstate(over="ignore", invalid="ignore"):
            return float(np.abs(y).sum()) / n

    best = -np.inf
    for o in np.argsort(-np.asarray(bounds), kind="stable"):
        if bounds[o] <= best:
            break
        best = max(best, mean_abs(int(o)))
    return best


def _abs_sums(parts: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``sum_k |parts(k) @ weights|`` per column of ``weights``."""
    n = parts.shape[0]
    ones = np.ones(min(n, _MRM_BLOCK))
    total = np.zeros(weights.shape[1])
    with np.errstate(over="ignore", invalid="ignore"):  # a growing mode: inf
        # in blocks that stay in cache: the response, its magnitude and its sum along
        # the record (one product: numpy's first-axis sum is slow)
        for a in range(0, n, _MRM_BLOCK):
            resp = parts[a:a + _MRM_BLOCK] @ weights  # (block, columns)
            np.abs(resp, out=resp)
            total += ones[:resp.shape[0]] @ resp
    return total


def mrm_top(modal: ModalForm, u: np.ndarray, wanted: Sequence[int], stats
            ) -> tuple[np.ndarray, float]:
    """The MRMs (eq 26) of the modes ``wanted`` (indices into ``modal.modes``) and the
    largest MRM of all the modes, simulating as few modes as it can.

    Parameters
    ----------
    modal : ModalForm
    u : ndarray, shape (K, r)
        The actual input.
    wanted : sequence of int
        Modes whose MRM is returned.
    stats : ident.moments.Moments
        Statistics of a record with this input (:func:`ident.moments.moments`).

    Returns
    -------
    values : ndarray, shape (len(wanted),)
        Equal to ``mrm(modal, u)[wanted]``.
    top : float
        Equal to ``mrm(modal, u).max()``.

    Notes
    -----
    A mean absolute value is at most the root mean square, so each mode's MRM is at
    most ``max_o sqrt(sum_k y_o^2 / K)``, and those energies come from the statistics
    without a simulation (:func:`ident.lstsq.mode_energies`). The modes are simulated
    in falling order of that bound until the next bound cannot beat the largest MRM
    found, and inside a mode its outputs in falling order of theirs: the result is the
    full ranking's, not an estimate.
    """
    from .lstsq import mode_energies

    u = _checked_input(modal, u)
    n = u.shape[0]
    with np.errstate(all="ignore"):
        per_output = np.sqrt(mode_energies(modal, stats) / n)  # (modes, m)
    per_output = np.where(np.isfinite(per_output), per_output * (1.0 + 1e-6) + 1e-300, np.inf)
    bound = per_output.max(axis=1)
    known: dict[int, float] = {}
    for i in wanted:
        known[int(i)] = _mode_mrm(modal, modal.modes[int(i)], u, per_output[int(i)])
    top = max(known.values(), default=0.0)
    for i in np.argsort(-bound, kind="stable"):
        if bound[i] <= top:
            break
        if int(i) not in known:
            known[int(i)] = _mode_mrm(modal, modal.modes[int(i)], u, per_output[int(i)])
            top = max(top, known[int(i)])
    return np.array([known[int(i)] for i in wanted]), float(top)


#: samples per block of :func:`mrm`'s sums (a block's response fits in the cache)
_MRM_BLOCK = 32_768


def msv(modal: ModalForm, n_samples: int, output_scale: Sequence[float] | None = None
        ) -> np.ndarray:
    """Mode singular values (eq 22), one per mode (a pair's two members share one value).

    Parameters
    ----------
    modal : ModalForm
    n_samples : int
        ``k`` of eq (22), the number of samples used.
    output_scale : sequence of float, optional
        As for :func:`mrm`.

    Returns
    -------
    ndarray, shape (modes,)
    """
    modal = _scaled(modal, output_scale)
    out = []
    for mode in modal.modes:
        i = mode.index[0]
        c_norm = float(np.linalg.norm(modal.C[:, i]))
        b_norm = float(np.linalg.norm(modal.B[i]))
        if c_norm == 0.0 or b_norm == 0.0:
            out.append(0.0)
            continue
        # in logarithms: for |lambda| > 1 the series overflows on long records
        log_terms = np.log(c_norm) + _log_series(abs(modal.lam[i]), n_samples) + np.log(b_norm)
        out.append(float(np.exp(0.5 * log_terms)) if log_terms < 1400 else np.inf)
    return np.array(out)


def _log_series(mag: float, n_samples: int) -> float:
    """``log(1 + mag + ... + mag^(k-2))`` without overflow."""
    terms = max(int(n_samples) - 1, 1)
    if mag == 1.0:
        return float(np.log(terms))
    if mag < 1.0:
        return float(np.log1p(-mag ** terms) - np.log1p(-mag))
    # (mag^terms - 1) / (mag - 1) = mag^terms (1 - mag^-terms) / (mag - 1)
    return float(terms * np.log(mag) + np.log1p(-mag ** -terms) - np.log(mag - 1.0))


def ranks(values: Sequence[float]) -> np.ndarray:
    """Ranks, 1 for the largest value (ties keep their order).

    Examples
    --------
    >>> ranks([0.2085, 0.0848, 0.4822]).tolist()
    [2, 3, 1]
    """
    order = np.argsort(-np.asarray(values, dtype=float), kind="stable")
    out = np.empty(len(order), dtype=int)
    out[order] = np.arange(1, len(order) + 1)
    return out


def hankel_singular_values(modal: ModalForm, output_scale: Sequence[float] | None = None
                           ) -> np.ndarray:
    """Hankel singular values of the model's stable part (modes with ``|lambda| < 1``).

    Returns
    -------
    ndarray
        Descending; empty when no mode is stable.
    """
    modal = _scaled(modal, output_scale)
    keep = [mode for mode in modal.modes if mode.abs < 1.0]
    if not keep:
        return np.zeros(0)
    from .reduce import reduce_modes

    a, b, c, _ = reduce_modes(modal, [mode.label for mode in keep]).to_real()
    wc = scipy.linalg.solve_discrete_lyapunov(a, b @ b.T)
    wo = scipy.linalg.solve_discrete_lyapunov(a.T, c.T @ c)
    ev = np.linalg.eigvals(wc @ wo)
    return np.sort(np.sqrt(np.clip(ev.real, 0.0, None)))[::-1]
