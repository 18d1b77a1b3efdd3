"""Innovation form of an identified model and its k-step-ahead predictions.

ORSE (section 3) gives the deterministic part ``(A, B, C, D)``. Every peer (MATLAB
``n4sid``, nfoursid, SIPPY) also returns the innovation form

    x(k+1) = A x(k) + B u(k) + K e(k),    y(k) = C x(k) + D u(k) + e(k),

with the Kalman gain ``K`` and the innovation covariance ``Re = E[e e^T]``, and judges
a model by its k-step-ahead predictions. Here, after the fit, with ``A`` and ``C`` kept:

1. the output-error residual ``v = y - y_sim`` (the simulation of the deterministic
   model) is the coloured noise ``v = (I + C (zI - A)^-1 K) e``;
2. a long ARX model of ``y`` on its past and on ``u`` (multivariable least squares)
   gives first estimates ``e_hat`` of the innovations (Hannan and Rissanen's first
   step);
3. ``K`` follows by linear least squares from ``v(k) - e_hat(k) = C sum_j A^(j-1) K
   e_hat(k - j)``, computed in modal co-ordinates (one first-order filter per mode and
   output; pairs in real and imaginary parts so ``K`` stays real), and ``Re`` is the
   covariance of its residual; for small models (``n m <= 24``) ``K`` is then refined
   by minimising the one-step prediction error itself (``scipy.optimize.least_squares``);
4. the noise covariances ``Q = K Re K^T``, ``S = K Re``, ``R = Re`` of that model go
   through the Kalman filter's algebraic Riccati equation
   (``scipy.linalg.solve_discrete_are``): its stabilising solution ``P`` gives the
   gain ``K = (A P C^T + S)(C P C^T + R)^-1``, equal to step 3's when its predictor
   ``A - K C`` is stable, and a stable predictor when it is not.

:func:`predict` runs the Kalman predictor ``x(k+1|k) = A x(k|k-1) + B u(k) +
K (y(k) - C x(k|k-1) - D u(k))`` and propagates it ``horizon - 1`` steps with the
known inputs: ``horizon = 1`` is the one-step-ahead prediction, ``horizon = inf`` the
simulation (output error) that :func:`ident.validate.validate` computes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import DataError, ModelFileError

#: step 3b (a prediction-error refinement of K) runs for models with at most this many
#: entries in K (n m); larger ones keep step 3's least-squares gain
REFINE_PARAMETERS = 24
#: ... on at most this many samples
REFINE_SAMPLES = 4000
#: K is estimated on at most this many (the first) samples: a long record adds little
MAX_SAMPLES = 30_000
#: default order of the ARX model of step 2: ``max(AR_MIN, n)``, bounded by the data
AR_MIN = 10


@dataclass(frozen=True)
class Innovation:
    """Kalman gain and innovation covariance of a model on some data.

    Attributes
    ----------
    K : ndarray, shape (n, m)
        In the model's own state co-ordinates.
    covariance : ndarray, shape (m, m)
        ``Re``, in the data's output units.
    predictor_radius : float
        Spectral radius of ``A - K C`` (below 1: a stable predictor).
    """

    K: np.ndarray
    covariance: np.ndarray
    predictor_radius: float


def _matrices(model):
    if isinstance(model, tuple):
        a, b, c, d = (np.asarray(x, dtype=float) for x in model)
        return a, b, c, d, 1.0
    return (np.asarray(model.A, float), np.asarray(model.B, float),
            np.asarray(model.C, float), np.asarray(model.D, float), float(model.dt))


def _least_squares(phi: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``argmin || phi x - target ||`` by the normal equations (Cholesky; the SVD solver of
    the small normal matrix when it is singular): the tall problems here have many more
    rows than unknowns."""
    import scipy.linalg

    scale = np.sqrt(np.maximum(np.sum(phi * phi, axis=0), 1e-300))
    q = phi / scale
    normal = q.T @ q
    rhs = q.T @ target
    try:
        x = scipy.linalg.cho_solve(scipy.linalg.cho_factor(normal, check_finite=False), rhs,
                                   check_finite=False)
    except (np.linalg.LinAlgError, ValueError):
        x = np.linalg.lstsq(normal, rhs, rcond=None)[0]
    return (x.T / scale).T


def _autoregression_residual(v: np.ndarray, order: int, u: np.ndarray | None = None
                             ) -> np.ndarray:
    """One-step residuals of a multivariable least-squares ARX(order) fit of ``v`` (on its
    own past and, when given, the past and present of ``u``)."""
    k = v.shape[0]
    blocks = [v[order - j:k - j] for j in range(1, order + 1)]
    if u is not None:
        blocks += [u[order - j:k - j] for j in range(0, order + 1)]
    phi = np.hstack(blocks)
    coef = _least_squares(phi, v[order:])
    e = np.zeros_like(v)
    e[order:] = v[order:] - phi @ coef
    return e


def _gain_least_squares(a: np.ndarray, c: np.ndarray, v: np.ndarray, e: np.ndarray,
                        start: int) -> np.ndarray:
    """Step 3: the real ``K`` minimising ``|| v - e - C sum_j A^(j-1) K e(k-j) ||``."""
    import scipy.signal

    n, m = a.shape[0], c.shape[0]
    lam, psi = np.linalg.eig(a)
    if np.linalg.cond(psi) > 1e12:
        raise ModelFileError("the model's A has no modal form, so its Kalman gain cannot be "
                             "estimated")
    c_modal = c @ psi
    # a pair is kept once (positive imaginary part); its conjugate's terms are conjugates
    keep = [i for i in range(n) if lam[i].imag > 0 or abs(lam[i].imag) <= 1e-12 * abs(lam[i])]
    columns, where = [], []
    for i in keep:
        real = abs(lam[i].imag) <= 1e-12 * abs(lam[i])
        for b in range(m):
            with np.errstate(all="ignore"):  # sum lam^(j-1) e(k-j); an unstable mode grows
                g = scipy.signal.lfilter([0.0, 1.0], [1.0, -lam[i]], e[:, b])
            with np.errstate(all="ignore"):
                resp = np.outer(g[start:], c_modal[:, i])  # (rows, m): C psi_i g
            if real:
                columns.append(resp.real)
                where.append((i, b, 1.0))
            else:
                columns.append(2 * resp.real)
                where.append((i, b, 1.0))
                columns.append(-2 * resp.imag)
                where.append((i, b, 1j))
    phi = np.stack([col.reshape(-1) for col in columns], axis=1)
    if not np.all(np.isfinite(phi)) or np.abs(phi).max() > 1e150:
        raise DataError("the model has a mode that grows so fast on these data that its "
                        "Kalman gain cannot be estimated")
    target = (v[start:] - e[start:]).reshape(-1)
    theta = _least_squares(phi, target)
    k_modal = np.zeros((n, m), dtype=complex)
    for value, (i, b, unit) in zip(theta, where, strict=True):
        k_modal[i, b] += value * unit
    for i in keep:  # the conjugate member of each pair
        if lam[i].imag > 0:
            j = int(np.argmin(np.abs(lam - np.conj(lam[i])) + (np.arange(n) == i)))
            k_modal[j] = np.conj(k_modal[i])
    return np.real(psi @ k_modal)


def innovation_model(model, u: np.ndarray, y: np.ndarray, *, x0: np.ndarray | None = None,
                     ar_order: int | None = None) -> Innovation:
    """Estimate the Kalman gain ``K`` and the innovation covariance of ``model`` on data.

    Parameters
    ----------
    model : Model or (A, B, C, D)
        The deterministic model (its ``A``, ``C`` kept).
    u : ndarray, shape (K, r)
    y : ndarray, shape (K, m)
        Identification data, in the model's units (the first :data:`MAX_SAMPLES` are
        used).
    x0 : ndarray, optional
        Initial state of the output-error simulation (zero by default).
    ar_order : int, optional
        Order of the ARX model of step 2 (``max(10, n)`` by default, at most a
        tenth of the samples).

    Returns
    -------
    Innovation

    Raises
    ------
    DataError
        Too few samples for the autoregression.
    ModelFileError
        A non-diagonalisable ``A``.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> a, c, k = np.array([[0.9]]), np.array([[1.0]]), np.array([[0.5]])
    >>> e = 0.1 * rng.standard_normal((5000, 1))
    >>> x, y = np.zeros(1), np.zeros((5000, 1))
    >>> for t in range(5000):
    ...     y[t] = c @ x + e[t]
    ...     x = a @ x + k @ e[t]
    >>> inn = innovation_model((a, np.zeros((1, 1)), c, np.zeros((1, 1))), np.ones((5000, 1)), y)
    >>> round(float(inn.K[0, 0]), 1), round(float(inn.covariance[0, 0]) ** 0.5, 2)
    (0.5, 0.1)
    """
    import scipy.linalg

    from .simulate import simulate

    u = np.asarray(u, dtype=float).reshape(len(u), -1)[:MAX_SAMPLES]
    y = np.asarray(y, dtype=float).reshape(len(y), -1)[:MAX_SAMPLES]
    a, b, c, d, _ = _matrices(model)
    n, m = a.shape[0], c.shape[0]
    v = y - simulate((a, b, c, d), u, x0)
    if not np.all(np.isfinite(v)):
        raise DataError("the model's simulation diverges on these data; its Kalman gain "
                        "cannot be estimated")
    p = max(AR_MIN, n) if ar_order is None else int(ar_order)
    p = min(p, v.shape[0] // 10)
    if p < 1 or v.shape[0] - 2 * p < 10 * n * m:
        raise DataError(f"{v.shape[0]} samples are too few to estimate the Kalman gain of an "
                        f"order-{n} model with {m} output(s)")
    e = _autoregression_residual(y, p, u)
    start = 2 * p
    k_ls = _gain_least_squares(a, c, v, e, start)
    if n * m <= REFINE_PARAMETERS:
        k_ls = _refine(a, b, c, d, k_ls, u, y, x0, start)
    resid = _one_step_residual(a, b, c, d, k_ls, u, y, x0)
    if np.all(np.isfinite(resid)) and _radius(a - k_ls @ c) < 1:
        re = np.cov(resid[start:].T).reshape(m, m)
    else:
        re = np.cov(e[start:].T).reshape(m, m)
    re = 0.5 * (re + re.T)
    q, s, r = k_ls @ re @ k_ls.T, k_ls @ re, re
    try:
        pmat = scipy.linalg.solve_discrete_are(a.T, c.T, q, r, s=s)
        gain = (a @ pmat @ c.T + s) @ np.linalg.inv(c @ pmat @ c.T + r)
        cov = c @ pmat @ c.T + r
    except (np.linalg.LinAlgError, ValueError):
        gain, cov = k_ls, re  # no stabilising solution (e.g. a pole on the unit circle)
    radius = _radius(a - gain @ c) if n else 0.0
    return Innovation(gain, 0.5 * (cov + cov.T), radius)


def _radius(a: np.ndarray) -> float:
    return float(max(abs(np.linalg.eigvals(a)))) if a.size else 0.0


def _one_step_residual(a, b, c, d, k, u, y, x0=None) -> np.ndarray:
    """``y - y(k|k-1)`` of the Kalman predictor."""
    with np.errstate(all="ignore"):
        states = predictor_states((a, b, c, d), k, u, y, x0)
        return y - states @ c.T - u @ d.T


def _refine(a, b, c, d, k0, u, y, x0, start) -> np.ndarray:
    """Step 3b: ``K`` minimising the one-step prediction error itself (prediction-error
    method over ``K`` alone, from step 3's gain; kept only if it predicts better)."""
    import scipy.optimize

    n, m = k0.shape
    u, y = u[:start + REFINE_SAMPLES], y[:start + REFINE_SAMPLES]
    scale = np.maximum(np.std(y, axis=0), 1e-300)

    def residual(theta):
        with np.errstate(over="ignore", invalid="ignore"):  # clipped below
            r = _one_step_residual(a, b, c, d, theta.reshape(n, m), u, y, x0)[start:] / scale
        return np.clip(np.nan_to_num(r, nan=1e6, posinf=1e6, neginf=-1e6), -1e6, 1e6).reshape(-1)

    base = residual(k0.reshape(-1))
    try:
        sol = scipy.optimize.least_squares(residual, k0.reshape(-1), method="lm",
                                           max_nfev=8 * (n * m + 1))
    except (ValueError, np.linalg.LinAlgError):
        return k0
    k1 = sol.x.reshape(n, m)
    if _radius(a - k1 @ c) < 1 and np.sum(sol.fun ** 2) < np.sum(base ** 2):
        return k1
    return k0


def predictor_states(model, k: np.ndarray, u: np.ndarray, y: np.ndarray,
                     x0: np.ndarray | None = None) -> np.ndarray:
    """The Kalman predictor's states ``x(t|t-1)``, shape (K, n), from ``x(0|-1) = x0``.

    ``x(t+1) = (A - K C) x(t) + (B - K D) u(t) + K y(t)`` is run as one compiled
    first-order filter per eigenvalue of ``A - K C`` (the plain recursion when that
    matrix is not diagonalisable).
    """
    import scipy.signal

    from .simulate import simulate

    a, b, c, d, _ = _matrices(model)
    n = a.shape[0]
    if n == 0:
        return np.zeros((y.shape[0], 0))
    ap = a - k @ c
    bp = np.hstack([b - k @ d, k])
    w = np.hstack([u, y])
    start = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float)
    lam, vec = np.linalg.eig(ap)
    if np.linalg.cond(vec) > 1e10:
        return simulate((ap, bp, np.eye(n), np.zeros((n, w.shape[1]))), w, start)
    inv = np.linalg.inv(vec)
    drive = w @ (inv @ bp).T  # (K, n) complex
    eta0 = inv @ start
    eta = np.empty_like(drive)
    with np.errstate(all="ignore"):
        for i in range(n):
            zi = np.array([lam[i] * eta0[i]])
            out, _ = scipy.signal.lfilter([1.0], [1.0, -lam[i]], drive[:-1, i], zi=zi)
            eta[0, i] = eta0[i]
            eta[1:, i] = out
        return np.real(eta @ vec.T)


def estimate_predictor_x0(model, k: np.ndarray, u: np.ndarray, y: np.ndarray,
                          horizon: float = 1) -> np.ndarray:
    """Least-squares initial state ``x(0|-1)`` of the ``horizon``-step-ahead predictions.

    The predictions are affine in the initial state, so the columns of their free
    response are :func:`predict` from each unit state minus :func:`predict` from zero; the
    state minimising ``|| y - y(t|t-horizon) ||`` follows by linear least squares. This
    is the initial state to compare predictions with (the simulation's,
    :func:`ident.validate.estimate_x0`, starts the predictor off its best start).

    Examples
    --------
    >>> a, b, c, d = np.array([[0.9]]), np.array([[1.0]]), np.array([[1.0]]), np.zeros((1, 1))
    >>> u = np.zeros((30, 1))
    >>> y = 2.0 * 0.9 ** np.arange(30.0)[:, None]
    >>> round(float(estimate_predictor_x0((a, b, c, d), np.array([[0.5]]), u, y)[0]), 6)
    2.0
    """
    a = _matrices(model)[0]
    n = a.shape[0]
    y = np.asarray(y, dtype=float).reshape(len(y), -1)
    base = predict(model, k, u, y, horizon)
    if n == 0:
        return np.zeros(0)
    phi = np.stack([predict(model, k, u, y, horizon, np.eye(n)[i]) - base for i in range(n)],
                   axis=-1)  # (K, m, n)
    x0, *_ = np.linalg.lstsq(phi.reshape(-1, n), (y - base).reshape(-1), rcond=None)
    return x0


def predict(model, k: np.ndarray, u: np.ndarray, y: np.ndarray, horizon: float,
            x0: np.ndarray | None = None) -> np.ndarray:
    """The ``horizon``-step-ahead predictions ``y(t | t - horizon)`` of the innovation model.

    Parameters
    ----------
    model : Model or (A, B, C, D)
    k : ndarray, shape (n, m)
        Kalman gain.
    u : ndarray, shape (K, r)
    y : ndarray, shape (K, m)
    horizon : int or float
        Steps ahead, at least 1; ``math.inf`` gives the simulation.
    x0 : ndarray, optional
        The predictor's initial state (zero by default).

    Returns
    -------
    ndarray, shape (K, m)
        For ``t < horizon`` the prediction from ``x0`` at time 0.

    Examples
    --------
    >>> a, b, c, d = np.array([[0.5]]), np.array([[1.0]]), np.array([[1.0]]), np.zeros((1, 1))
    >>> u, y = np.ones((4, 1)), np.array([[0.0], [1.0], [2.0], [2.0]])
    >>> predict((a, b, c, d), np.array([[0.5]]), u, y, 1).ravel().tolist()
    [0.0, 1.0, 1.5, 2.0]
    """
    from .simulate import simulate

    u = np.asarray(u, dtype=float).reshape(len(u), -1)
    y = np.asarray(y, dtype=float).reshape(len(y), -1)
    if u.shape[0] != y.shape[0]:
        raise DataError(f"the input has {u.shape[0]} samples but the output has {y.shape[0]}")
    a, b, c, d, _ = _matrices(model)
    if horizon != math.inf and (int(horizon) != horizon or horizon < 1):
        raise ValueError(f"the horizon must be a positive whole number of steps or inf, got "
                         f"{horizon!r}")
    if horizon == math.inf or horizon >= y.shape[0]:
        return simulate((a, b, c, d), u, x0)
    h = int(horizon)
    states = predictor_states((a, b, c, d), np.asarray(k, dtype=float), u, y, x0)
    start = np.zeros(a.shape[0]) if x0 is None else np.asarray(x0, dtype=float)
    # propagate every x(t|t-1) h - 1 steps with the known inputs: x(t + h - 1 | t - 1)
    for _ in range(h - 1):
        nxt = np.empty_like(states)
        nxt[0] = start
        nxt[1:] = states[:-1] @ a.T + u[:-1] @ b.T
        states = nxt
    return states @ c.T + u @ d.T
