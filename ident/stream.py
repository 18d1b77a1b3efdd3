"""ORSE on a record read piece by piece: memory bounded by the piece and ``q``, not by ``K``.

Everything a fit needs is a sum over the record (``docs/architecture.md``, Performance):
the lag sums of ``[y, u]`` behind the Hankel products (:mod:`ident.hankel`), and the
statistics behind the least-squares ``B``, ``D`` and initial state
(:mod:`ident.moments`); eq (40) follows from the least-squares squared errors. So
:func:`fit_stream` passes over the record twice (lag sums, edges and the statistics
together; then each order's sums against its poles, one pass per order) and never holds
it whole. The result equals :func:`ident.orse.orse` on the same data to rounding.

The record comes as a :data:`ident.moments.Chunks` source (a callable returning an
iterator of ``(u, y)`` pieces); :func:`ident.data.recording_chunks` makes one from a
flexrig recording through :class:`rig.recording.SampleStream`. :func:`preprocessed`
applies the section-6 steps that a pass can gather (a causal low-pass, bias, zero mean,
zero initial output, scaling to the peak; removing the means): one more pass finds
their parameters, then every piece is transformed as it is read, equal to
:func:`ident.preprocess.preprocess` to rounding. The zero-phase filter and linear
detrending need the whole record at once and are refused.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import DataError, OrderError
from .hankel import (HankelProducts, SpectralLagSums, _block_lags, _split, lag_method,
                     products_from_edges)
from .lstsq import InputFit, solve_input_matrices
from .modal import ModalForm
from .moments import Chunks, moments_from_chunks, reblock
from .preprocess import PreprocessOptions, rest_length
from .orse import (N_SINGULAR_VALUES, _range_space, check_order, default_block_rows,
                   leading_eig, reduced_r)

__all__ = ["StreamFit", "fit_stream", "preprocessed", "reblock", "stabilization_stream",
           "sweep_stream"]


@dataclass(frozen=True)
class StreamFit:
    """A model fitted from a streamed record.

    Attributes
    ----------
    modal : ModalForm
        The model in modal co-ordinates (units of the data).
    A, B, C, D : ndarray
        The range-space realisation (``A_bar``, ``B_bar``, ``C_bar``, ``D``).
    x0 : ndarray
    singular_values : ndarray
    order, block_rows, samples : int
    input_fit : InputFit
        The least-squares solution (its ``sse``; no simulated output is kept).
    """

    modal: ModalForm
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    x0: np.ndarray
    singular_values: np.ndarray
    order: int
    block_rows: int
    samples: int
    input_fit: InputFit

    @property
    def delta(self) -> np.ndarray:
        """Eq (40) ratios per output, from the least-squares squared errors."""
        return np.sqrt(self.input_fit.sse / self.input_fit.yy)

    @property
    def delta_mean(self) -> float:
        """Their mean."""
        return float(np.mean(self.delta))

    @property
    def stable(self) -> bool:
        """Every ``|lambda| < 1``."""
        return self.modal.stable

    @property
    def n_real(self) -> int:
        """Number of real eigenvalues."""
        return self.modal.n_real


def preprocessed(chunks: Chunks, dt: float, options: PreprocessOptions
                 ) -> tuple[Chunks, np.ndarray, np.ndarray]:
    """The record preprocessed piece by piece as :func:`ident.preprocess.preprocess` does.

    Returns the transformed source, the scale factors and the offsets (as
    :class:`~ident.preprocess.PreprocessResult` has them).

    Raises
    ------
    DataError
        For the zero-phase filter or linear detrending (they need the whole record).
    """
    import scipy.signal

    if options.lowpass and options.mode != "causal":
        raise DataError("a streamed record can be low-pass filtered only causally (mode "
                        "'causal'); the zero-phase filter needs the whole record")
    if options.detrend == "linear":
        raise DataError("a streamed record cannot be detrended by a line (it needs the whole "
                        "record); remove the means instead (detrend 'constant')")
    sos = None
    if options.lowpass:
        nyquist = 0.5 / dt
        if not 0 < options.cutoff_hz < nyquist:
            raise DataError(f"the low-pass cut-off {options.cutoff_hz:g} Hz is not below the "
                            f"Nyquist frequency {nyquist:g} Hz of these data")
        sos = scipy.signal.butter(options.filter_order, options.cutoff_hz, fs=1.0 / dt,
                                  output="sos")

    def detrended_and_filtered(means):
        """Pieces with the means removed (when asked) and the causal filter run."""
        zi = None
        for u, y in chunks():
            if means is not None:
                u, y = u - means[0], y - means[1]
            if sos is not None:
                if zi is None:
                    zi = scipy.signal.sosfilt_zi(sos)[:, :, None] * y[0][None, None, :]
                y, zi = scipy.signal.sosfilt(sos, y, axis=0, zi=zi)
            yield u, y

    # pass 1: the means (detrending), then pass 2: the parameters of the other steps
    means = None
    if options.detrend == "constant":
        count, su, sy = 0, 0.0, 0.0
        for u, y in chunks():
            count += u.shape[0]
            su = su + u.sum(axis=0)
            sy = sy + y.sum(axis=0)
        means = (su / count, sy / count)
    count, head_u, head_y = 0, [], []
    total = peak_u = y_max = y_min = y_first = None
    for u, y in detrended_and_filtered(means):
        if count < options.bias_samples:
            head_u.append(u[: options.bias_samples - count])
            head_y.append(y[: options.bias_samples - count])
        if y_first is None:
            y_first = y[0].copy()
            total = np.zeros(y.shape[1])
            peak_u, y_max, y_min = 0.0, np.full(y.shape[1], -np.inf), np.full(y.shape[1], np.inf)
        total += y.sum(axis=0)
        peak_u = max(peak_u, float(np.max(np.abs(u))) if u.size else 0.0)
        y_max = np.maximum(y_max, y.max(axis=0))
        y_min = np.minimum(y_min, y.min(axis=0))
        count += u.shape[0]
    if y_first is None:
        raise DataError("the record is empty")
    m = y_first.shape[0]
    bad = [i for i in options.zero_mean if not 0 <= i < m]
    if bad:
        raise DataError(f"zero-mean output index {bad[0]} is out of range for {m} outputs")
    offsets = np.zeros(m) if means is None else means[1].copy()
    shift = np.zeros(m)  # subtracted from the filtered outputs
    if options.bias:
        hu, hy = np.vstack(head_u), np.vstack(head_y)
        bias = hy[: rest_length(hu, options.bias_samples)].mean(axis=0)
        shift += bias
    if options.zero_mean:
        idx = list(options.zero_mean)
        shift[idx] += total[idx] / count - shift[idx]
    if options.zero_initial:
        idx = [i for i in range(m) if i not in options.zero_mean]
        shift[idx] = y_first[idx]
    offsets += shift
    scales = np.ones(m)
    if options.scale:
        if options.scales is not None:
            scales = np.array(options.scales, dtype=float)
        else:
            if peak_u == 0:
                raise DataError("the input is zero, so the outputs cannot be scaled to its peak")
            peak = np.maximum(y_max - shift, shift - y_min)
            dead = np.flatnonzero(peak == 0)
            if dead.size:
                raise DataError(f"output {dead[0] + 1} is zero after preprocessing; it cannot "
                                "be scaled")
            scales = peak_u / peak

    def source():
        for u, y in detrended_and_filtered(means):
            yield u, (y - shift) * scales

    return source, scales, offsets


#: the streamed lag sums cut the record into blocks of ``q / STREAM_LAG_SPLIT`` samples: each
#: block against itself (a symmetric product, half the work) and the next
#: ``STREAM_LAG_SPLIT`` blocks covers every lag below ``q``, so the products cost
#: ``(S + 1/2) / S`` of those needed instead of :func:`ident.hankel.lag_sums`'s 2 (its
#: ``LAG_SPLIT = 1`` keeps the in-memory rounding); equal to it to rounding
STREAM_LAG_SPLIT = 2


class _LagPass:
    """Lag sums of ``z = [y, u]`` over pieces, and the record's first and last samples.

    The blocks run on across the pieces (a piece's last, incomplete blocks wait for the
    next), so there is no seam to correct and the accumulator is reduced to lag sums
    once, at the end. By the method :func:`ident.hankel.lag_method` picks for ``q`` and
    ``p`` on a long record: block cross-spectra (:class:`ident.hankel.SpectralLagSums`,
    ``(L + 1) x 2p x 2p`` doubles) or dense block products (``(q p) x ((S + 1) q p /
    S)`` doubles), whatever the record's length.
    """

    def __init__(self, q: int, split: int | None = None, method: str | None = None) -> None:
        self.q = int(q)
        self.split = max(1, min(self.q, int(split or STREAM_LAG_SPLIT)))
        self.span = -(-self.q // self.split)
        self.method = method
        self.spectral: SpectralLagSums | None = None
        self.acc: np.ndarray | None = None
        self.head: np.ndarray | None = None
        self.held: np.ndarray | None = None  # samples of the blocks not yet summed
        self.n_samples = 0
        self._lags: np.ndarray | None = None
        self._end: np.ndarray | None = None

    def __call__(self, u: np.ndarray, y: np.ndarray) -> None:
        q, span, split = self.q, self.span, self.split
        k = y.shape[0]
        if k == 0:
            return
        m = y.shape[1]
        p = m + u.shape[1]
        if self.held is None:
            if self.method is None:  # a streamed record is long: the rule for q and p
                self.method = lag_method(np.iinfo(np.int64).max, q, p)
            if self.method == "fft":
                self.spectral = SpectralLagSums(q, p)
            else:
                self.acc = np.zeros((span * p, (split + 1) * span * p))
            self.held = np.zeros((0, p))
        bad = ~np.isfinite(y)
        bad_u = ~np.isfinite(u)
        if bad.any() or bad_u.any():
            z = np.hstack([y, u])
            i, ch = np.argwhere(~np.isfinite(z))[0]
            raise DataError(f"sample {self.n_samples + i} of the record is not finite (column "
                            f"{ch + 1})")
        held = self.held.shape[0]
        buf = np.empty((held + k, p))
        buf[:held] = self.held
        buf[held:, :m] = y
        buf[held:, m:] = u
        if self.head is None or self.head.shape[0] < q - 1:
            have = self.head if self.head is not None else np.zeros((0, p))
            self.head = np.vstack([have, buf[held:][: q - 1 - have.shape[0]]])
        self.n_samples += k
        self._lags = None
        if self.spectral is not None:
            self.held = self.spectral.add(buf).copy()
        else:
            self.held = self._sum_blocks(buf, final=False)

    def _sum_blocks(self, buf: np.ndarray, final: bool) -> np.ndarray:
        """Add the products of every block of ``buf`` whose following blocks are there (all
        of them when ``final``: zeros follow the record); returns the samples left."""
        span, split, p = self.span, self.split, buf.shape[1]
        width = span * p
        n_full = buf.shape[0] // span
        if final:
            n_head = -(-buf.shape[0] // span)
            padded = np.zeros(((n_head + split) * span, p))
            padded[: buf.shape[0]] = buf
            buf, n_full = padded, n_head + split
        else:
            n_head = n_full - split
        if n_head <= 0:
            return buf if not final else buf[:0]
        blocks = buf[: n_full * span].reshape(n_full, width)
        head = blocks[:n_head]
        acc = self.acc
        acc[:, :width] += head.T @ head  # symmetric: BLAS does half the work
        for i in range(1, split + 1):
            acc[:, i * width:(i + 1) * width] += head.T @ blocks[i:i + n_head]
        return buf[n_head * span:].copy()

    def _finish(self) -> None:
        if self._lags is not None:
            return
        q, span, split = self.q, self.span, self.split
        held = self.held
        p = held.shape[1]
        self._end = held[max(0, held.shape[0] - (q - 1)):].copy() if q > 1 else held[:0]
        if self._end.shape[0] < q - 1:
            raise DataError(f"the record has {self.n_samples} samples, too few for {q} block "
                            "rows")
        if self.spectral is not None:  # on a copy: more pieces may follow
            saved = self.spectral.acc.copy()
            self.spectral.add(held, final=True)
            self._lags = self.spectral.lags()
            self.spectral.acc = saved
            return
        acc = self.acc.copy()
        saved, self.acc = self.acc, acc
        self._sum_blocks(held, final=True)
        self.acc = saved
        self._lags = _block_lags(acc, span, p, split + 1, q)

    @property
    def lags(self) -> np.ndarray:
        """``G(l)`` for ``l < q``, shape (q, p, p) (:func:`ident.hankel.lag_sums`)."""
        self._finish()
        return self._lags

    @property
    def end(self) -> np.ndarray:
        """The record's last ``q - 1`` samples."""
        self._finish()
        return self._end


def _decompose(lp: _LagPass, m: int, q: int, count: int, vectors: int | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    p = lp.head.shape[1]
    full = products_from_edges(lp.lags, lp.head, lp.end, lp.n_samples, q)
    yy, yu, uu = _split(full, m, q, p - m)
    products = HankelProducts(yy, yu, uu, q, lp.n_samples - q + 1)
    return leading_eig(reduced_r(products), count, vectors)


def _realise(vectors, sv, order, q, m, r, dt, stats, estimate_d, estimate_x0) -> StreamFit:
    return _realise_many(vectors, [sv], [order], q, m, r, dt, stats, estimate_d,
                         estimate_x0)[0]


def _realise_many(vectors, svs, orders, q, m, r, dt, stats, estimate_d, estimate_x0
                  ) -> list[StreamFit]:
    """The streamed ORSE model of each order, their least squares solved together (one
    more pass over the record for all their poles, :func:`ident.lstsq.solve_input_matrices`)."""
    cross = vectors[:-m].T @ vectors[m:] if len(orders) > 1 else None  # shared by the orders
    parts = [(order, *_range_space(vectors, order, m, r, dt, cross)) for order in orders]
    fits = solve_input_matrices([p[3] for p in parts], None, None, estimate_d=estimate_d,
                                estimate_x0=estimate_x0, stats=stats)
    out = []
    for (order, a, c, modal, psi), fit, sv in zip(parts, fits, svs, strict=True):
        modal = dataclasses.replace(modal, B=fit.B, D=fit.D)
        out.append(StreamFit(modal, a, np.real(psi @ fit.B), c, fit.D,
                             np.real(psi @ fit.eta0), sv, int(order), int(q), stats.n_samples,
                             fit))
    return out


def sweep_stream(chunks: Chunks, dt: float | Callable[[], float], orders: Sequence[int],
                 block_rows: int | None = None, *, estimate_d: bool = False,
                 estimate_x0: bool = False, n_singular_values: int = N_SINGULAR_VALUES
                 ) -> list[StreamFit]:
    """ORSE at several orders of a streamed record (one ``q`` for all, one decomposition).

    Parameters
    ----------
    chunks : Chunks
        The record, piece by piece, already preprocessed as wished.
    dt : float or callable
        Sample period (s), for the modal form's frequencies; a callable is asked after
        the first pass (a recording's rate is known once it has been read).
    orders : sequence of int
    block_rows : int, optional
        ``5 max(orders)`` by default.
    estimate_d, estimate_x0 : bool
        As for :func:`ident.orse.orse`.

    Returns
    -------
    list of StreamFit
        Equal to :func:`ident.orse.orse` at each order on the whole record, to rounding.
    """
    orders, q, stats, sv, vectors = _first_pass(chunks, orders, block_rows, n_singular_values)
    r, m = stats.r, stats.m
    dt = float(dt() if callable(dt) else dt)
    svs = [sv[:max(n, min(n_singular_values, len(sv)))] for n in orders]
    return _realise_many(vectors, svs, orders, q, m, r, dt, stats, estimate_d, estimate_x0)


def fit_stream(chunks: Chunks, dt: float | Callable[[], float], order: int,
               block_rows: int | None = None, *, estimate_d: bool = False,
               estimate_x0: bool = False) -> StreamFit:
    """ORSE of order ``n`` on a streamed record (see :func:`sweep_stream`).

    Examples
    --------
    >>> from ident.moments import in_memory
    >>> rng = np.random.default_rng(1)
    >>> u = rng.standard_normal((4000, 1))
    >>> y = np.zeros((4000, 2))
    >>> for k in range(1, 4000):
    ...     y[k] = 0.9 * y[k - 1] + [1.0, -0.5] * u[k - 1]
    >>> res = fit_stream(in_memory(u, y, 640), 1.0, order=1, block_rows=4)
    >>> round(float(res.A[0, 0]), 8), res.delta_mean < 1e-6
    (0.9, True)
    """
    return sweep_stream(chunks, dt, [order], block_rows, estimate_d=estimate_d,
                        estimate_x0=estimate_x0)[0]


def _first_pass(chunks: Chunks, orders: Sequence[int], block_rows: int | None,
                n_singular_values: int):
    """The one pass every streamed fit starts with: statistics, lag sums, decomposition."""
    orders = [int(n) for n in orders]
    if not orders:
        raise OrderError("no model orders given")
    q = default_block_rows(max(orders)) if block_rows is None else int(block_rows)
    if q < 2:
        raise OrderError(f"block rows q = {q} must be greater than the order")
    lp = _LagPass(q)
    stats = moments_from_chunks(chunks, each=lp)  # one pass: statistics and lag sums
    for n in orders:
        check_order(n, q, stats.n_samples, stats.r)
    sv, vectors = _decompose(lp, stats.m, q, max(max(orders), n_singular_values), max(orders))
    return orders, q, stats, sv, vectors


def _mrm_stream(modal: ModalForm, chunks: Chunks) -> np.ndarray:
    """:func:`ident.ranking.mrm` (eq 26) of ``modal`` driven by the streamed input: each
    mode's first-order recursion carried from piece to piece, one pass."""
    from .simulate import first_order

    modes = list(modal.modes)
    states = [0.0j if mode.is_pair else 0.0 for mode in modes]
    totals = np.zeros((len(modes), modal.C.shape[0]))
    count = 0
    for u, _ in chunks():
        u = np.asarray(u, dtype=float).reshape(len(u), -1)
        if not len(u):
            continue
        for j, mode in enumerate(modes):
            i = mode.index[0]
            if mode.is_pair:
                lam, drive = complex(modal.lam[i]), u @ modal.B[i]
                eta = first_order(lam, drive, states[j])
                resp = 2.0 * np.real(np.outer(eta, modal.C[:, i]))
            else:
                lam, drive = float(modal.lam[i].real), u @ modal.B[i].real
                eta = first_order(lam, drive, states[j])
                resp = np.outer(eta, modal.C[:, i].real)
            states[j] = lam * eta[-1] + drive[-1]  # the state at the next piece's start
            totals[j] += np.abs(resp).sum(axis=0)
        count += len(u)
    return (totals / max(count, 1)).max(axis=1) if len(modes) else np.zeros(0)


def stabilization_stream(chunks: Chunks, dt: float | Callable[[], float], orders: Sequence[int],
                         block_rows: int | None = None, *, tolerances=None,
                         min_count: int | None = None, clustering=None,
                         mrm_fraction: float | None = None, significance: bool = True):
    """:func:`ident.stability_diagram.stabilization` of a streamed record.

    The diagram's ``R`` comes from the same lag sums as :func:`sweep_stream` (one pass);
    the significance test (MRM of each physical cluster's mode in the model of the
    cluster's highest order, against that model's eq-40 error) takes the model's error
    from the least-squares statistics and one more pass per such order for the MRM.
    Parameters and result as for ``stabilization``; equal to it on the whole record, to
    rounding.
    """
    from .clustering import ClusterOptions, cluster_poles, significance_share, with_significance
    from .stability_diagram import Tolerances, _order_poles, classify, diagram_of

    orders = sorted({int(n) for n in orders})
    if min_count is not None and int(min_count) < 1:
        raise OrderError(f"the minimum count of orders must be at least 1, got {min_count}")
    orders, q, stats, sv, vectors = _first_pass(chunks, orders, block_rows, N_SINGULAR_VALUES)
    dt = float(dt() if callable(dt) else dt)
    tol = tolerances or Tolerances()
    options = clustering or ClusterOptions()
    if min_count is not None:
        options = ClusterOptions(options.distance, int(min_count), options.resolution_hz)
    m, r, k = stats.m, stats.r, stats.n_samples
    poles: list[list] = []
    for n in orders:
        current = _order_poles(vectors, n, m, dt)
        poles.append(classify(current, poles[-1], tol) if poles else current)
    grouped = cluster_poles(poles, dt, int(k), options)
    if significance:
        by_order: dict[int, list[int]] = {}
        for i, c in enumerate(grouped.clusters):
            if c.physical:
                by_order.setdefault(c.orders[-1], []).append(i)
        shares, limits = {}, {}
        for n, members in by_order.items():
            fit = _realise(vectors, sv, n, q, m, r, dt, stats, False, False)
            modal = fit.modal
            if mrm_fraction is None:
                with np.errstate(all="ignore"):
                    limit = significance_share(fit.delta_mean)
            else:
                limit = float(mrm_fraction)
            values = _mrm_stream(modal, chunks)
            top = float(values.max()) if values.size and values.max() > 0 else 1.0
            for i in members:
                lam = next(mb.lam for mb in grouped.clusters[i].members if mb.order == n)
                j = int(np.argmin([abs(mo.lam - lam) if mo.lam.imag >= 0
                                   else abs(np.conj(mo.lam) - lam) for mo in modal.modes]))
                shares[i] = float(values[j]) / top
                limits[i] = limit
        grouped = with_significance(grouped, shares, limits)
    return diagram_of(orders, poles, grouped, q, int(k), dt, sv, tol)
