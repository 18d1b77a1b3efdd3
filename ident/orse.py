"""Observability Range Space Extraction (paper section 3, eqs 10-18).

From the Hankel matrices ``Y`` (10) and ``U`` (11), ``Y = O_q X + H_q U`` (12).
Post-multiplying by ``U_perp`` (17) removes the input term (18); in practice the
observability range space is taken from the SVD of

    R = Y U_perp Y^T = Y Y^T - Y U^T (U U^T)^+ (Y U^T)^T,

which needs only the three products of :mod:`ident.hankel` (``U_perp``, a
``d x d`` matrix, is never formed). ``R`` is symmetric positive semi-definite, so
its SVD is an eigendecomposition. The first ``n`` singular vectors span
``range(O_q)`` (16); ``C_bar`` is its first block row and ``A_bar`` solves the
shift-invariance relation ``O_q[m:] = O_q[:-m] A_bar`` in least squares. ``B_bar``
(and optionally ``D`` and the initial state) then follow by linear least squares
on the data, computed in modal co-ordinates (see :mod:`ident.lstsq`).

:func:`orse_sweep` fits several orders from one ``R`` and one decomposition (by
default ``q = 5 max(n)`` for all of them), or with the paper's ``q = 5 n`` per
order (``block_rows="5n"``) from shared lag sums.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from .choices import PER_ORDER
from .errors import DataError, ModelFileError, OrderError
from .hankel import hankel_products, lag_sums
from .modal import ModalForm, modal_decomposition
from .lstsq import InputFit, solve_input_matrices
from .moments import moments
from .reductions import column_range

#: default number of leading singular values kept (the paper's Figure 4 shows 50)
N_SINGULAR_VALUES = 50


@dataclass(frozen=True)
class OrseResult:
    """An ORSE model in the co-ordinates of the extracted range space.

    Attributes
    ----------
    A, B, C, D : ndarray
        ``A_bar`` (n, n), ``B_bar`` (n, r), ``C_bar`` (m, n), ``D`` (m, r), in the units
        of the data given (the fit's scaled units when called from :func:`ident.fit`).
    x0 : ndarray, shape (n,)
        Initial state (zero unless estimated).
    singular_values : ndarray
        Leading singular values of ``R`` (at least ``n`` of them).
    order : int
    block_rows : int
    input_fit : InputFit
        The least-squares solution of ``B_hat`` (and ``D``, the initial state): its
        squared errors per output (``sse``) and how it was solved.
    modal : ModalForm
        The same model in modal co-ordinates (19)-(21), with the least-squares
        ``B_hat`` exactly as solved. Prefer it for simulating: an unstable mode whose
        input row least squares set to zero stays exactly zero here, while the
        range-space basis mixes rounding errors into it.
    eta0 : ndarray, shape (n,), complex
        Initial modal state (zero unless estimated).
    y_hat : ndarray, shape (K, m)
        The model's output on the identification data (simulated when first asked for:
        a sweep needs only ``input_fit.sse``).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    x0: np.ndarray
    singular_values: np.ndarray
    order: int
    block_rows: int
    input_fit: InputFit = field(repr=False)
    modal: ModalForm
    eta0: np.ndarray

    @property
    def y_hat(self) -> np.ndarray:
        """The model's output on the identification data."""
        return self.input_fit.y_hat


def default_block_rows(order: int) -> int:
    """The paper's block rows, ``q = 5 n`` (section 6)."""
    return 5 * int(order)


def sweep_block_rows(orders: Sequence[int], block_rows: int | str | None) -> list[int]:
    """The block rows of each order of a sweep.

    ``None`` (the default) shares ``q = 5 max(orders)`` among all orders, so one ``R``
    and one decomposition serve them all; ``"5n"`` gives each order the paper's
    ``q = 5 n``; an integer is used for every order.

    Examples
    --------
    >>> sweep_block_rows([13, 20], None), sweep_block_rows([13, 20], "5n")
    ([100, 100], [65, 100])
    """
    orders = [int(n) for n in orders]
    if block_rows is None:
        return [default_block_rows(max(orders))] * len(orders)
    if isinstance(block_rows, str):
        if block_rows.strip().lower() != PER_ORDER:
            try:
                block_rows = int(block_rows)
            except ValueError:
                raise OrderError(f"block rows must be a number or {PER_ORDER!r} (the paper's "
                                 f"q = 5n per order), got {block_rows!r}") from None
        else:
            return [default_block_rows(n) for n in orders]
    return [int(block_rows)] * len(orders)


#: largest magnitude of a sample: the squares summed over a long record (the Hankel
#: products) must stay within double precision
MAX_MAGNITUDE = 1e150


def min_samples(order: int, block_rows: int, n_inputs: int) -> int:
    """Fewest samples for which ``Y U_perp`` can have rank ``n``: ``d >= q r + n``."""
    return int(block_rows) * (int(n_inputs) + 1) + int(order) - 1


def as_signals(u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate and shape data as ``u`` (K, r), ``y`` (K, m) float arrays.

    Raises
    ------
    DataError
        On mismatched lengths, non-finite or huge values (beyond ``MAX_MAGNITUDE``), an
        empty record, a constant input or a constant output.
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    if y.ndim == 1:
        y = y[:, None]
    if u.ndim != 2 or y.ndim != 2:
        raise DataError(f"inputs and outputs must be 2-D (K, r) and (K, m), got {u.shape}, "
                        f"{y.shape}")
    if u.shape[0] != y.shape[0]:
        raise DataError(f"the input has {u.shape[0]} samples but the output has {y.shape[0]}")
    if u.shape[0] == 0 or u.shape[1] == 0 or y.shape[1] == 0:
        raise DataError("the data are empty")
    # one min and one max per channel answer every check below (NaN propagates through
    # both); the slower searches run only to name a sample that failed
    (u_low, u_high), (y_low, y_high) = column_range(u), column_range(y)
    lows, highs = {"input": u_low, "output": y_low}, {"input": u_high, "output": y_high}
    for name, x in (("input", u), ("output", y)):
        if not (np.all(np.isfinite(lows[name])) and np.all(np.isfinite(highs[name]))):
            k, ch = np.argwhere(~np.isfinite(x))[0]
            raise DataError(f"{name} {ch + 1} is not finite (NaN or infinite) at sample {k}")
    for name in ("input", "output"):
        peak = np.maximum(np.abs(lows[name]), np.abs(highs[name]))
        if np.any(peak > MAX_MAGNITUDE):
            ch = int(np.argmax(peak))
            raise DataError(f"{name} {ch + 1} reaches {peak[ch]:.3g}; values beyond "
                            f"{MAX_MAGNITUDE:g} overflow the products ORSE forms, so rescale "
                            "the data")
    flat = _flat(lows["input"], highs["input"])
    if flat.any():
        ch = int(np.argmax(flat))
        raise DataError(
            f"input {ch + 1} is constant ({_constant(lows['input'][ch], highs['input'][ch])}) "
            "over the data; ORSE needs a varying (persistently exciting) input"
        )
    if np.all((lows["output"] == 0) & (highs["output"] == 0)):
        raise DataError("every output is zero over the data")
    flat = _flat(lows["output"], highs["output"])
    if flat.any():
        ch = int(np.argmax(flat))
        raise DataError(
            f"output {ch + 1} is constant ({_constant(lows['output'][ch], highs['output'][ch])})"
            " over the data, so it holds no response to identify; leave it out of the outputs"
        )
    return u, y


#: a channel whose range is at most this share of its magnitude is constant: what varies is
#: below any converter's resolution (16 bits resolve 1.5e-5 of full scale) and, once the
#: mean is removed, what is left is the rounding of the products ORSE forms
FLAT_SHARE = 1e-9


def _flat(low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Channels whose range ``high - low`` is zero or at most :data:`FLAT_SHARE` of their peak."""
    peak = np.maximum(np.abs(low), np.abs(high))
    return (high - low) <= FLAT_SHARE * peak


def _constant(low: float, high: float) -> str:
    if low == high:
        return f"{low:g}"
    return f"{low:.12g} to {high:.12g}, a range of {high - low:.2g}"


def check_order(order: int, block_rows: int, n_samples: int, n_inputs: int) -> None:
    """Raise :class:`OrderError` or :class:`DataError` if ``(n, q)`` cannot be fitted."""
    if int(order) != order or order < 1:
        raise OrderError(f"the model order must be a positive integer, got {order}")
    if int(block_rows) != block_rows or block_rows <= order:
        raise OrderError(
            f"block rows q = {block_rows} must be greater than the order n = {order} "
            "(the paper uses q = 5n)"
        )
    need = min_samples(order, block_rows, n_inputs)
    if n_samples < need:
        raise DataError(
            f"order {order} with {block_rows} block rows needs at least {need} samples, "
            f"got {n_samples}"
        )


def reduced_r(products) -> np.ndarray:
    """``R = YY^T - YU^T (UU^T)^+ (YU^T)^T`` (section 3), symmetrised."""
    w, v = np.linalg.eigh(products.UU)
    keep = w > w.max() * max(products.UU.shape) * np.finfo(float).eps
    f = products.YU @ (v[:, keep] / np.sqrt(w[keep]))
    r = products.YY - f @ f.T
    return 0.5 * (r + r.T)


def leading_eig(r: np.ndarray, count: int, vectors: int | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """The ``count`` largest eigenvalues (clipped at 0), descending, and eigenvectors.

    ``vectors`` (``count`` by default) is how many of the leading eigenvectors to
    compute: a fit needs ``n`` of them, but reports ``N_SINGULAR_VALUES`` values. With
    fewer vectors than values the matrix is reduced to tridiagonal form once, all its
    eigenvalues follow from that (``dsterf``) and only the wanted vectors are computed
    (``dstemr``, then the reduction's reflectors applied): the vectors of the clustered
    small eigenvalues, which cost ``dsyevr`` most of its time, are never formed (400 x 400,
    50 values, 20 vectors: about 10 ms against 12.5 ms, one thread).
    """
    size = r.shape[0]
    count = min(int(count), size)
    want = count if vectors is None else max(0, min(int(vectors), count))
    found = _leading_tridiagonal(r, count, want) if want < count else None
    if found is None:
        w, v = scipy.linalg.eigh(r, subset_by_index=[size - count, size - 1],
                                 check_finite=False)
        w, v = w[::-1], v[:, ::-1][:, :want]
    else:
        w, v = found
    # fix each vector's sign (largest entry positive) so the realised basis is reproducible
    if v.shape[1]:
        big = np.argmax(np.abs(v), axis=0)
        v = v * np.sign(v[big, np.arange(v.shape[1])])
    return np.clip(w, 0.0, None), v


def _leading_tridiagonal(r: np.ndarray, count: int, want: int
                         ) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`leading_eig` through one tridiagonal reduction (None if LAPACK fails)."""
    from scipy.linalg import lapack

    size = r.shape[0]
    if size < 2:
        return None
    lwork = int(lapack.dsytrd_lwork(size, lower=1)[0])
    c, d, e, tau, info = lapack.dsytrd(r, lower=1, lwork=max(lwork, size))
    if info != 0:
        return None
    w, info = lapack.dsterf(d, e)
    if info != 0:
        return None
    values = np.sort(w)[::-1][:count]
    if want == 0:
        return values, np.zeros((size, 0))
    found, _, z, info = lapack.dstemr(d, np.r_[e, 0.0], 2, 0.0, 0.0, size - want + 1, size)
    if info != 0 or found != want:
        return None
    # the reflectors of the reduction (lower: Q = H(1) ... H(n-1), acting on rows 1..n-1)
    back, _, info = lapack.dormqr("L", "N", c[1:, :-1], tau, z[1:, :want],
                                  lwork=max(1, 64 * want))
    if info != 0:
        return None
    v = np.vstack([z[:1, :want], back])
    return values, v[:, ::-1]


def shift_invariance(obs: np.ndarray, m: int, cross: np.ndarray | None = None) -> np.ndarray:
    """Least-squares ``A`` in ``obs[m:] = obs[:-m] A`` (the shift structure of eq 16).

    ``obs`` has orthonormal columns, so the normal matrix of the upper part is
    ``I - L^T L`` with ``L`` the last block row: well conditioned unless that block
    carries nearly all of some column, in which case the SVD-based solver is used.
    ``cross`` is ``obs[:-m].T @ obs[m:]`` when the caller has it (the leading block of
    the product for more columns: a sweep forms it once).
    """
    last = obs[-m:]
    n = obs.shape[1]
    if cross is None:
        cross = obs[:-m].T @ obs[m:]
    if n > m:
        # I - L^T L has eigenvalues 1 (n - m times) and 1 - s^2 for the singular values s
        # of L (m x n): its condition number and its inverse (Woodbury) from L L^T alone.
        # s^2 < 1 - 1e-8 for every s exactly when (1 - 1e-8) I - L L^T has a Cholesky factor
        from scipy.linalg import lapack

        rest = np.eye(m) - last @ last.T
        _, margin = lapack.dpotrf(rest - 1e-8 * np.eye(m), lower=0, clean=0)
        chol, info = lapack.dpotrf(rest, lower=0, clean=1)
        if margin == 0 and info == 0:
            inner, info = lapack.dpotrs(chol, last @ cross, lower=0)
            if info == 0:
                return cross + last.T @ inner
    else:
        normal = np.eye(n) - last.T @ last
        ev = np.linalg.eigvalsh(normal)  # symmetric: its condition number from its eigenvalues
        if ev[0] > 0 and ev[-1] < 1e8 * ev[0]:
            return np.linalg.solve(normal, cross)
    return np.linalg.lstsq(obs[:-m], obs[m:], rcond=None)[0]


def _range_space(vectors, order, m, r, dt, cross=None):
    """``A``, ``C`` from the range space (16) and their modal form (B still zero).

    ``cross`` is ``vectors[:-m].T @ vectors[m:]`` (for at least ``order`` columns), when
    several orders share the vectors."""
    obs = vectors[:, :order]
    c = obs[:m].copy()
    a = shift_invariance(obs, m, None if cross is None else cross[:order, :order])
    try:
        modal, psi = modal_decomposition(a, np.zeros((order, r)), c, None, dt)
    except ModelFileError:
        raise DataError(f"the order-{order} ORSE model has a defective A (no modal form); "
                        "try another order") from None
    return a, c, modal, psi


def _result(a, c, modal, psi, fit, sv, order, q) -> OrseResult:
    modal = fit.model  # the modal form with the solved B and D
    b = np.real(psi @ fit.B)
    x0 = np.real(psi @ fit.eta0)
    return OrseResult(a, b, c, fit.D, x0, sv, int(order), int(q), fit, modal, fit.eta0)


def _realise(u, y, vectors, order, q, sv, dt, estimate_d, estimate_x0, stats) -> OrseResult:
    """A, C from the range space (16); B, D, x0 by least squares in modal co-ordinates."""
    return _realise_many(u, y, [(vectors, order, q, sv)], dt, estimate_d, estimate_x0,
                         stats)[0]


def _realise_many(u, y, jobs, dt, estimate_d, estimate_x0, stats) -> list[OrseResult]:
    """:func:`_realise` of several ``(vectors, order, q, sv)``, their least squares solved
    together (one evaluation of the statistics for every model's poles)."""
    m, r = y.shape[1], u.shape[1]
    crosses: dict[int, np.ndarray] = {}  # one product per set of vectors (a sweep shares one)
    for vectors, _, _, _ in jobs:
        if id(vectors) not in crosses:
            crosses[id(vectors)] = vectors[:-m].T @ vectors[m:] if len(jobs) > 1 else None
    parts = [_range_space(vectors, order, m, r, dt, crosses[id(vectors)])
             for vectors, order, _, _ in jobs]
    fits = solve_input_matrices([part[2] for part in parts], u, y, estimate_d=estimate_d,
                                estimate_x0=estimate_x0, stats=stats)
    return [_result(*part, fit, sv, order, q)
            for part, fit, (_, order, q, sv) in zip(parts, fits, jobs, strict=True)]


def orse(
    u: np.ndarray,
    y: np.ndarray,
    order: int,
    block_rows: int | None = None,
    *,
    dt: float = 1.0,
    estimate_d: bool = False,
    estimate_x0: bool = False,
    n_singular_values: int = N_SINGULAR_VALUES,
) -> OrseResult:
    """Identify a discrete state-space model by ORSE (eqs 10-18).

    Parameters
    ----------
    u : ndarray, shape (K, r)
        Input samples (preprocessed as the caller wishes; :func:`ident.fit` applies the
        paper's section 6 steps first).
    y : ndarray, shape (K, m)
        Output samples.
    order : int
        Model order ``n``.
    block_rows : int, optional
        ``q``, greater than ``n``; the paper's ``5 n`` by default.
    dt : float
        Sample period; used only for the modal form's frequencies.
    estimate_d : bool
        Fit a direct term ``D`` (zero otherwise, as for the rig).
    estimate_x0 : bool
        Fit the initial state (zero otherwise: the data are taken to start at rest).
    n_singular_values : int
        How many leading singular values of ``R`` to keep in the result.

    Returns
    -------
    OrseResult

    Raises
    ------
    OrderError
        ``n < 1`` or ``q <= n``.
    DataError
        Too few samples (``K - q + 1 < q r + n``), non-finite data, a constant input.

    Examples
    --------
    >>> rng = np.random.default_rng(1)
    >>> u = rng.standard_normal((400, 1))
    >>> y = np.zeros((400, 2))
    >>> for k in range(1, 400):
    ...     y[k] = 0.9 * y[k - 1] + [1.0, -0.5] * u[k - 1]
    >>> fit = orse(u, y, order=1, block_rows=4)
    >>> round(float(fit.A[0, 0]), 8)
    0.9
    """
    u, y = as_signals(u, y)
    q = default_block_rows(order) if block_rows is None else block_rows
    check_order(order, q, y.shape[0], u.shape[1])
    r = reduced_r(hankel_products(u, y, q))
    sv, vectors = leading_eig(r, max(order, n_singular_values), vectors=order)
    return _realise(u, y, vectors, order, q, sv, dt, estimate_d, estimate_x0, moments(u, y))


def singular_values(
    u: np.ndarray, y: np.ndarray, block_rows: int, count: int | None = None
) -> np.ndarray:
    """Leading singular values of ``Y Y^T - Y U^T (U U^T)^+ (Y U^T)^T`` (Figure 4).

    Parameters
    ----------
    u, y : ndarray
        Input (K, r) and output (K, m).
    block_rows : int
        ``q``.
    count : int, optional
        How many to return (all ``q m`` by default).
    """
    u, y = as_signals(u, y)
    q = int(block_rows)
    if q < 1:
        raise OrderError(f"block rows must be a positive integer, got {block_rows}")
    if y.shape[0] - q + 1 < q * (u.shape[1] + 1):
        raise DataError(f"{q} block rows need at least {q * (u.shape[1] + 2) - 1} samples, got "
                        f"{y.shape[0]}")
    r = reduced_r(hankel_products(u, y, q))
    if count is None or count >= r.shape[0]:
        return np.clip(np.linalg.eigvalsh(r)[::-1], 0.0, None)
    return leading_eig(r, count, vectors=0)[0]


def orse_sweep(
    u: np.ndarray,
    y: np.ndarray,
    orders: Sequence[int],
    block_rows: int | str | None = None,
    *,
    dt: float = 1.0,
    estimate_d: bool = False,
    estimate_x0: bool = False,
    n_singular_values: int = N_SINGULAR_VALUES,
    progress: Callable[[int], None] | None = None,
) -> list[OrseResult]:
    """ORSE at several orders, sharing the expensive work; equal to separate :func:`orse` calls.

    Parameters
    ----------
    u, y : ndarray
        Input (K, r) and output (K, m).
    orders : sequence of int
        Model orders.
    block_rows : int or "5n", optional
        One ``q`` for every order, ``5 max(orders)`` by default: one ``R`` and one
        decomposition serve all orders (the cheap sweep). ``"5n"`` gives each order
        the paper's ``q = 5 n`` (a decomposition per order; the lag sums, the pass
        over the data, are still shared).
    progress : callable, optional
        Called with each order once it is fitted (long records); the orders' least
        squares are solved together (one pass over the record for all of them), so the
        calls come once that is done.

    Returns
    -------
    list of OrseResult
        In the order of ``orders``.
    """
    u, y = as_signals(u, y)
    orders = [int(n) for n in orders]
    if not orders:
        raise OrderError("no model orders given")
    qs = sweep_block_rows(orders, block_rows)
    for n, q in zip(orders, qs, strict=True):
        check_order(n, q, y.shape[0], u.shape[1])
    lags = lag_sums((y, u), max(qs))
    decomposed: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for q in sorted(set(qs)):
        want = max(max(n for n, qq in zip(orders, qs, strict=True) if qq == q), n_singular_values)
        most = max(n for n, qq in zip(orders, qs, strict=True) if qq == q)
        decomposed[q] = leading_eig(reduced_r(hankel_products(u, y, q, lags=lags)), want,
                                    vectors=most)
    stats = moments(u, y)  # the least-squares statistics, shared by every order
    jobs = []
    for n, q in zip(orders, qs, strict=True):
        sv, vectors = decomposed[q]
        keep = max(n, min(n_singular_values, len(sv)))
        jobs.append((vectors, n, q, sv[:keep]))
    results = _realise_many(u, y, jobs, dt, estimate_d, estimate_x0, stats)
    if progress is not None:
        for n in orders:
            progress(n)
    return results
