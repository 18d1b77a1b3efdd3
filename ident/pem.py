"""Prediction focus: the whole innovation model refined for one-step prediction.

ORSE (section 3) estimates ``A, B, C (, D)`` for simulation (output error) and
:mod:`ident.innovation` then fits the Kalman gain ``K`` with ``A`` and ``C`` kept. With
``focus="prediction"`` (as MATLAB's ``n4sidOptions('Focus', 'prediction')``) that model
is the starting point of a prediction-error method: every parameter of the innovation
form

    x(k+1) = A x(k) + B u(k) + K e(k),    y(k) = C x(k) + D u(k) + e(k)

is refined together to minimise the one-step prediction error ``y(k) - y(k|k-1)`` of the
Kalman predictor (:func:`ident.innovation.predictor_states`) on the identification data,
by ``scipy.optimize.least_squares``. The model is kept in its real block-diagonal modal
co-ordinates (one real ``a`` per real mode, ``[[a, -b], [b, a]]`` per pair), so ``A``
has ``n`` parameters, and ``B``, ``C``, ``K`` (``D`` and ``x0`` when estimated) are free.
A refined model is kept only when its predictor ``A - K C`` is stable and its one-step
error is below the starting model's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import OrderError

#: the refinement runs for models with at most this many parameters (larger ones are
#: refused: a finite-difference Jacobian of that many columns is too slow)
MAX_PARAMETERS = 160
#: ... and uses at most this many (the first) samples
MAX_SAMPLES = 6000
#: predictions before this sample are not compared when the initial state is not estimated
BURN_IN = 20
#: residual evaluations (about one per iteration; the finite-difference Jacobian's ``p``
#: more are not counted): the process-noise test cases converge within 35
MAX_EVALUATIONS = 100
#: ``least_squares`` tolerances (ftol, xtol, gtol)
TOL = 1e-10


@dataclass(frozen=True)
class Refinement:
    """Outcome of the prediction-error refinement.

    Attributes
    ----------
    A, B, C, D, K : ndarray
        The refined innovation model (the starting one when ``kept`` is False).
    x0 : ndarray or None
        The refined initial state (when estimated).
    cost_before, cost_after : float
        Mean squared one-step error (outputs scaled by their standard deviations) of the
        starting and the returned model.
    evaluations : int
        Residual evaluations used.
    kept : bool
        Whether the refined model replaced the starting one.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    K: np.ndarray
    x0: np.ndarray | None
    cost_before: float
    cost_after: float
    evaluations: int
    kept: bool


def _blocks(a: np.ndarray) -> list[tuple[int, ...]]:
    """The diagonal blocks (1x1 or 2x2) of a real block-diagonal ``A``."""
    n, i, out = a.shape[0], 0, []
    while i < n:
        if i + 1 < n and (a[i, i + 1] != 0 or a[i + 1, i] != 0):
            out.append((i, i + 1))
            i += 2
        else:
            out.append((i,))
            i += 1
    return out


def parameter_count(n: int, m: int, r: int, estimate_d: bool, estimate_x0: bool) -> int:
    """Number of parameters refined for an order-``n`` model with ``m`` outputs, ``r``
    inputs."""
    return n + n * r + m * n + n * m + (m * r if estimate_d else 0) + (n if estimate_x0 else 0)


def refine_for_prediction(a, b, c, d, k, u, y, *, x0=None, estimate_d: bool = False,
                          max_evaluations: int | None = None) -> Refinement:
    """Refine the innovation model ``(A, B, C, D, K)`` for one-step prediction.

    Parameters
    ----------
    a, b, c, d : ndarray
        The model, ``A`` real block-diagonal (:meth:`ident.modal.ModalForm.to_real`).
    k : ndarray, shape (n, m)
        Its Kalman gain (the starting point; :func:`ident.innovation.innovation_model`).
    u : ndarray, shape (K, r)
    y : ndarray, shape (K, m)
        Identification data in the model's units.
    x0 : ndarray, optional
        Initial state; refined too when given.
    estimate_d : bool
        Refine ``D`` too (kept otherwise).
    max_evaluations : int, optional
        Residual evaluations allowed, besides the Jacobian's (:data:`MAX_EVALUATIONS` by
        default).

    Returns
    -------
    Refinement

    Raises
    ------
    OrderError
        More than :data:`MAX_PARAMETERS` parameters (parameter ``focus``).
    """
    import scipy.optimize

    from .innovation import _one_step_residual, _radius

    a, b, c, d, k = (np.asarray(x, dtype=float) for x in (a, b, c, d, k))
    n, r, m = a.shape[0], b.shape[1], c.shape[0]
    p = parameter_count(n, m, r, estimate_d, x0 is not None)
    if p > MAX_PARAMETERS:
        raise OrderError(f"`focus` 'prediction' refines at most {MAX_PARAMETERS} parameters; "
                         f"an order-{n} model with {m} output(s) and {r} input(s) has {p}",
                         parameter="focus")
    u = np.asarray(u, dtype=float).reshape(len(u), -1)[:MAX_SAMPLES]
    y = np.asarray(y, dtype=float).reshape(len(y), -1)[:MAX_SAMPLES]
    start = 0 if x0 is not None else min(BURN_IN, y.shape[0] // 10)
    scale = np.maximum(np.std(y, axis=0), 1e-300)
    blocks = _blocks(a)

    def pack(a_, b_, c_, d_, k_, x_):
        head = []
        for blk in blocks:
            i = blk[0]
            head += [a_[i, i]] if len(blk) == 1 else [a_[i, i], a_[blk[1], i]]
        parts = [np.array(head), b_.ravel(), c_.ravel(), k_.ravel()]
        if estimate_d:
            parts.append(d_.ravel())
        if x_ is not None:
            parts.append(np.asarray(x_, dtype=float).ravel())
        return np.concatenate(parts)

    def unpack(theta):
        a_ = np.zeros((n, n))
        pos = 0
        for blk in blocks:
            i = blk[0]
            if len(blk) == 1:
                a_[i, i] = theta[pos]
                pos += 1
            else:
                j = blk[1]
                a_[i, i] = a_[j, j] = theta[pos]
                a_[j, i], a_[i, j] = theta[pos + 1], -theta[pos + 1]
                pos += 2
        b_ = theta[pos:pos + n * r].reshape(n, r)
        pos += n * r
        c_ = theta[pos:pos + m * n].reshape(m, n)
        pos += m * n
        k_ = theta[pos:pos + n * m].reshape(n, m)
        pos += n * m
        d_ = d
        if estimate_d:
            d_ = theta[pos:pos + m * r].reshape(m, r)
            pos += m * r
        x_ = theta[pos:pos + n] if x0 is not None else None
        return a_, b_, c_, d_, k_, x_

    def raw(theta):
        a_, b_, c_, d_, k_, x_ = unpack(theta)
        with np.errstate(all="ignore"):  # a diverging predictor: clipped below
            return _one_step_residual(a_, b_, c_, d_, k_, u, y, x_)[start:]

    def residual(theta):
        a_, _, c_, _, k_, _ = unpack(theta)
        if _radius(a_ - k_ @ c_) >= 1:  # an unstable predictor: the step is rejected
            return np.full(m * (y.shape[0] - start), 1e6)
        res = np.nan_to_num(raw(theta) / scale, nan=1e6, posinf=1e6, neginf=-1e6)
        return np.clip(res, -1e6, 1e6).reshape(-1)

    theta0 = pack(a, b, c, d, k, x0)
    base = residual(theta0)
    cost0 = float(np.mean(base ** 2))
    keep = Refinement(a, b, c, d, k, None if x0 is None else np.asarray(x0, float),
                      cost0, cost0, 1, False)
    if not np.all(np.isfinite(theta0)) or _radius(a - k @ c) >= 1:
        return keep
    budget = max_evaluations or MAX_EVALUATIONS
    try:
        sol = scipy.optimize.least_squares(residual, theta0, method="trf", x_scale="jac",
                                           ftol=TOL, xtol=TOL, gtol=TOL,
                                           max_nfev=budget)
    except (ValueError, np.linalg.LinAlgError):
        return keep
    a1, b1, c1, d1, k1, x1 = unpack(sol.x)
    cost1 = float(np.mean(sol.fun ** 2))
    if not (np.all(np.isfinite(sol.x)) and _radius(a1 - k1 @ c1) < 1 and cost1 < cost0):
        return keep
    return Refinement(a1, b1, c1, d1, k1, x1, cost0, cost1, int(sol.nfev), True)
