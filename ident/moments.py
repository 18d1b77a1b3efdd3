"""Record statistics that give the modal least-squares problem without its regressors.

The least-squares kernels (:mod:`ident.lstsq`, eqs 30-38) regress the outputs on
signals of three kinds, all driven by the record's input ``u`` (K, r):

``h(lam, s)``
    the first-order filter ``h(k+1) = lam h(k) + u_s(k)``, ``h(0) = 0`` (a mode's
    response to input ``s``, the columns of ``Phi`` for ``B_hat``, 32-34);
``g(lam)``
    the free response ``lam^k`` (the initial state);
``u_s``
    the input itself (the direct term ``D``).

Their Gram matrix and their products with the outputs are sums over the record,
and every one of them follows from a few statistics gathered once per record, for
any set of poles:

* the input's auto- and input-output cross-correlations at **every** lag,
  ``R_uu(a) = sum_k u(k-a) u(k)^T`` and ``R_uy(a) = sum_k u(k-a) y(k)^T`` (by FFT, the
  exact finite-record sums), so that ``sum_k h(lam, s)(k) y(k) = sum_a lam^(a-1)
  R_uy(a)`` is a polynomial in ``lam``;
* the record's last samples, which close the first-order recursions: multiplying
  ``h_lam(k+1) h_mu(k+1)`` out and summing over the record gives the Stein relation

      (1 - lam mu) sum_k h_lam h_mu = - lam mu h_lam(K-1) h_mu(K-1)
                                      + lam sum' h_lam u + mu sum' h_mu u + sum' u u

  (``sum'`` over ``k < K-1``), and the same for ``sum_k lam^k h_mu(k)``.

The polynomials of degree ``K`` are evaluated at all poles at once in blocks of
:data:`BLOCK` samples: each filter's value at every block start comes from one
recursion over the blocks, and its sums against the record are one matrix product
per piece, the record's long axis inside (``M[c, t] = sum_b x_c(b, t) h_b``), then
``sum_t lam^t M[c, t]``. A model's least-squares problem thus costs ``O(K n)``
multiply-adds in dense products instead of ``n`` recursive filters and a QR of a
``K x n`` matrix, and a sweep evaluates every order's poles in one call (one pass,
:func:`ident.lstsq.solve_input_matrices`). Where ``1 - lam mu`` is tiny (poles on the
unit circle) the relation cancels, and those few sums are computed from the signals
instead (:data:`NEAR_UNIT`), all in one more pass.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from .errors import DataError

#: samples per block of the blocked sums (a multiple of it per chunk)
BLOCK = 64
#: samples per chunk of an in-memory record (bounds the temporaries)
CHUNK = BLOCK * 4096
#: ``|1 - lam mu|`` below which a Stein relation is not used (the sum is computed directly)
NEAR_UNIT = 1e-6

#: a source of the record in chunks: called afresh for every pass, it yields ``(u, y)``
#: pieces of shapes (k, r), (k, m) in order; every piece but the last a multiple of BLOCK
Chunks = Callable[[], Iterable[tuple[np.ndarray, np.ndarray]]]


def in_memory(u: np.ndarray, y: np.ndarray, chunk: int = CHUNK) -> Chunks:
    """A :data:`Chunks` source over arrays held in memory."""
    chunk = max(BLOCK, chunk - chunk % BLOCK)

    def chunks() -> Iterator[tuple[np.ndarray, np.ndarray]]:
        for a in range(0, u.shape[0], chunk):
            yield u[a : a + chunk], y[a : a + chunk]

    return chunks


def reblock(chunks: Callable[[], Iterator[tuple[np.ndarray, np.ndarray]]],
            size: int = CHUNK) -> Chunks:
    """Pieces of any lengths regrouped into pieces of ``size`` samples (a multiple of BLOCK)."""
    size = max(BLOCK, size - size % BLOCK)

    def source() -> Iterator[tuple[np.ndarray, np.ndarray]]:
        held_u: list[np.ndarray] = []
        held_y: list[np.ndarray] = []
        count = 0
        for u, y in chunks():
            u = np.asarray(u, dtype=float).reshape(len(u), -1)
            y = np.asarray(y, dtype=float).reshape(len(y), -1)
            if u.shape[0] != y.shape[0]:
                raise DataError(f"a piece has {u.shape[0]} input samples but {y.shape[0]} "
                                "output samples")
            held_u.append(u)
            held_y.append(y)
            count += u.shape[0]
            while count >= size:
                uu, yy = np.vstack(held_u), np.vstack(held_y)
                yield uu[:size], yy[:size]
                held_u, held_y, count = [uu[size:]], [yy[size:]], count - size
        if count:
            yield np.vstack(held_u), np.vstack(held_y)

    return source


def _blocks(x: np.ndarray) -> np.ndarray:
    """``x`` (k, c) as zero-padded blocks, shape (c, blocks, BLOCK)."""
    k, c = x.shape
    n_blocks = -(-k // BLOCK)
    out = np.zeros((c, n_blocks * BLOCK))
    out[:, :k] = x.T
    return out.reshape(c, n_blocks, BLOCK)


@dataclass(frozen=True)
class Moments:
    """The statistics of one record ``(u, y)`` (see the module's description).

    Build with :func:`moments` (arrays) or :func:`moments_from_chunks` (a record read
    piece by piece); share between the orders of a sweep. :meth:`evaluate` passes
    over the record once more per call (one dense product per piece).

    Attributes
    ----------
    n_samples : int
    uu : ndarray, shape (r, r)
        ``sum_k u(k) u(k)^T``.
    uy : ndarray, shape (r, m)
        ``sum_k u(k) y(k)^T``.
    yy : ndarray, shape (m,)
        ``sum_k y_c(k)^2``.
    y_centred : ndarray, shape (m,)
        ``sum_k (y_c(k) - mean y_c)^2`` (the fit percent's denominator).
    last_u : ndarray, shape (r,)
        ``u(K - 1)``.
    within_uu, within_uy : ndarray, shape (BLOCK, r, r) and (BLOCK, r, m)
        Lagged sums inside the blocks: ``[l, s, c] = sum_blocks sum_j u_s(j) v_c(j + l)``.
    chunks : Chunks
        The record, again, for :meth:`evaluate` and the direct sums.
    """

    n_samples: int
    uu: np.ndarray
    uy: np.ndarray
    yy: np.ndarray
    y_centred: np.ndarray
    last_u: np.ndarray
    within_uu: np.ndarray = field(repr=False)
    within_uy: np.ndarray = field(repr=False)
    chunks: Chunks = field(repr=False)
    layout: dict = field(repr=False)
    #: the pieces already cut into blocks (records held in memory: no re-blocking per order)
    blocked: list | None = field(default=None, repr=False, compare=False)

    def _pieces(self):
        """``(u blocks, y blocks)`` of every piece, shapes (r, nb, L) and (m, nb, L)."""
        if self.blocked is not None:
            yield from self.blocked
            return
        for uc, yc in self.chunks():
            yield _blocks(uc), _blocks(yc)

    @property
    def r(self) -> int:
        return int(self.uu.shape[0])

    @property
    def m(self) -> int:
        return int(self.uy.shape[1])

    def evaluate(self, lams: np.ndarray, with_free: bool = True) -> np.ndarray:
        """Every pole's sums against the record, shape ``(len(lams), columns)`` (complex).

        Columns (:attr:`layout`): ``ruu[s, t]`` = ``sum_k h(lam, s)(k) u_t(k)``,
        ``ruy[s, c]`` = ``sum_k h(lam, s)(k) y_c(k)``, ``last[s]`` = ``h(lam, s)(K - 1)``
        and, ``with_free``, ``u[t]`` = ``sum_k lam^k u_t(k)``, ``y[c]`` = ``sum_k lam^k
        y_c(k)``.
        """
        lams = np.asarray(lams, dtype=complex).ravel()
        p, r, m, span = lams.shape[0], self.r, self.m, BLOCK
        t = np.arange(span)
        with np.errstate(over="ignore", under="ignore", invalid="ignore"):
            powers = np.power(lams[None, :], t[:, None])  # (L, p): lam^t
            reverse = powers[::-1]  # lam^(L-1-t)
            step = np.power(lams, span)  # lam^L
        both_rev = np.hstack([reverse.real, reverse.imag])
        state = np.zeros((p, r), complex)  # h(lam, s) at the start of the current block
        start_pow = np.ones(p, complex)  # lam^(first sample of the current block)
        ph_u = np.zeros((p, r, r), complex)
        ph_y = np.zeros((p, r, m), complex)
        free_u = np.zeros((p, r), complex)
        free_y = np.zeros((p, m), complex)
        last_state = np.zeros((p, r), complex)
        last_block = np.zeros((r, span))
        # sums over blocks first, as products with the record's long axis inside (BLAS at
        # its best): M[c, t, s, p] = sum_b x_c(b, t) h_b(lam_p, s); then sum_t lam_p^t M
        # (the same sums as sum_b h_b sum_t lam^t x_b(t), in another order)
        m_h = np.zeros((r + m, span, 2 * r * p))
        m_free = np.zeros((r + m, span, 2 * p)) if with_free else None
        for ub, yb in self._pieces():  # (r, nb, L), (m, nb, L)
            nb = ub.shape[1]
            rev = _gemm(ub, both_rev, p)  # sum_j lam^(L-1-j) u_b(j)
            # h at every block start: H_{b+1} = lam^L H_b + rev_b (a recursion over blocks)
            h = np.empty((nb, r, p), complex)
            for s in range(r):
                h[:, s, :] = _block_recursion(step, rev[s], state[:, s])
            h2 = np.concatenate([h.real.reshape(nb, r * p), h.imag.reshape(nb, r * p)], axis=1)
            xb = np.concatenate([ub, yb])  # (r + m, nb, L)
            # a growing pole's sums overflow to inf: the Gram check then falls back to QR
            with np.errstate(over="ignore", invalid="ignore"):
                m_h += np.matmul(xb.transpose(0, 2, 1), h2)
            if with_free:
                with np.errstate(over="ignore", under="ignore", invalid="ignore"):
                    lead = start_pow[None, :] * np.power(step[None, :], np.arange(nb)[:, None])
                    start_pow = start_pow * np.power(step, nb)
                    m_free += np.matmul(xb.transpose(0, 2, 1),
                                        np.concatenate([lead.real, lead.imag], axis=1))
            last_state = h[-1].T  # (p, r)
            last_block = ub[:, -1, :]
            state = step[:, None] * last_state + rev[:, -1, :].T
        mh = (m_h[:, :, : r * p] + 1j * m_h[:, :, r * p:]).reshape(r + m, span, r, p)
        ph = np.einsum("tp,ctsp->psc", powers, mh)  # (p, r, r + m)
        ph_u += ph[:, :, :r]
        ph_y += ph[:, :, r:]
        if with_free:
            mf = m_free[:, :, :p] + 1j * m_free[:, :, p:]  # (r + m, L, p)
            fr = np.einsum("tp,ctp->pc", powers, mf)
            free_u += fr[:, :r]
            free_y += fr[:, r:]
        # the sums inside the blocks: sum_l lam^(l-1) within(l)
        inside = np.zeros((p, span), complex)
        inside[:, 1:] = powers[:-1].T
        ph_u += np.einsum("pl,lst->pst", inside, self.within_uu)
        ph_y += np.einsum("pl,lsc->psc", inside, self.within_uy)
        # h(K-1): the last block's start state carried to its last real sample
        tail = (self.n_samples - 1) % span
        last = powers[tail][:, None] * last_state
        if tail:
            last = last + np.einsum("sj,jp->ps", last_block[:, :tail], reverse[span - tail:])
        cols = [ph_u.reshape(p, r * r), ph_y.reshape(p, r * m), last]
        if with_free:
            cols += [free_u, free_y]
        return np.hstack(cols)

    def direct_sum(self, a: tuple, b: tuple, conj: bool) -> complex:
        """``sum_k A(k) B(k)`` (``conj B`` when asked) of two atoms from their samples."""
        return self.direct_sums([(a, b, conj)])[0]

    def direct_sums(self, requests: list[tuple[tuple, tuple, bool]]) -> list[complex]:
        """:meth:`direct_sum` of several ``(a, b, conj)`` in one pass over the record
        (each atom's signal formed once per piece, real for a real pole)."""
        from .simulate import first_order

        totals = [0.0 + 0.0j] * len(requests)
        if not requests:
            return totals
        atoms = list(dict.fromkeys(atom for a, b, _ in requests for atom in (a, b)))
        offset = 0
        states: dict[tuple, complex] = {}
        for uc, _ in self.chunks():
            k = uc.shape[0]
            signals = {}
            for atom in atoms:
                kind, lam, s = atom
                real = lam is not None and complex(lam).imag == 0
                pole = float(np.real(lam)) if real else lam
                if kind == "h":
                    x = first_order(pole, uc[:, s], states.get(atom, 0.0))
                    nxt = pole * x[-1] + uc[-1, s]  # h at the next piece's start
                    states[atom] = float(nxt) if real else complex(nxt)
                elif kind == "g":
                    x = np.power(pole, offset + np.arange(k))
                else:
                    x = uc[:, s]
                signals[atom] = x
            for i, (a, b, conj) in enumerate(requests):
                other = np.conj(signals[b]) if conj else signals[b]
                totals[i] += complex(np.dot(signals[a], other))
            offset += k
        return totals


def _gemm(xb: np.ndarray, mat: np.ndarray, p: int) -> np.ndarray:
    """Blocks (c, nb, L) times ``[Re V, Im V]`` (L, 2p), as complex (c, nb, p)."""
    c, nb, span = xb.shape
    out = xb.reshape(-1, span) @ mat
    return (out[:, :p] + 1j * out[:, p:]).reshape(c, nb, p)


#: blocks per group in :func:`_block_recursion`
GROUP = 32


def _block_recursion(step: np.ndarray, drive: np.ndarray, start: np.ndarray) -> np.ndarray:
    """``H_0 = start``, ``H_{b+1} = step H_b + drive_b``: every ``H_b``, shape (nb, p).

    In groups of :data:`GROUP` blocks: inside a group the recursion is a small
    triangular product (every pole at once), and only the group starts are carried
    one after the other.
    """
    nb, p = drive.shape
    n_groups = -(-nb // GROUP)
    padded = np.zeros((n_groups * GROUP, p), complex)
    padded[:nb] = drive
    grouped = padded.reshape(n_groups, GROUP, p).transpose(2, 1, 0)  # (p, G, groups)
    i = np.arange(GROUP + 1)[:, None]
    j = np.arange(GROUP)[None, :]
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        expo = np.where(j < i, i - 1 - j, 0)
        tri = np.where((j < i)[None], np.power(step[:, None, None], expo[None]), 0.0)  # (p,G+1,G)
        lead = np.power(step[:, None], np.arange(GROUP + 1)[None, :])  # (p, G+1)
    with np.errstate(over="ignore", invalid="ignore"):  # a growing pole: inf, caught later
        partial = tri @ grouped  # (p, G+1, groups): sum_{j<i} step^(i-1-j) drive_(g, j)
    starts = np.empty((p, n_groups), complex)
    s = np.asarray(start, dtype=complex)
    for g in range(n_groups):
        starts[:, g] = s
        s = lead[:, GROUP] * s + partial[:, GROUP, g]
    h = lead[:, :GROUP, None] * starts[:, None, :] + partial[:, :GROUP, :]  # (p, G, groups)
    return h.transpose(2, 1, 0).reshape(n_groups * GROUP, p)[:nb]


def _layout(r: int, m: int) -> dict[str, slice]:
    a = r * r + r * m
    return {"ruu": slice(0, r * r), "ruy": slice(r * r, a), "last": slice(a, a + r),
            "u": slice(a + r, a + 2 * r), "y": slice(a + 2 * r, a + 2 * r + m)}


def moments_from_chunks(chunks: Chunks,
                        each: Callable[[np.ndarray, np.ndarray], None] | None = None,
                        keep_blocks: bool = False) -> Moments:
    """The statistics of a record given piece by piece (one pass over it).

    Memory is bounded by the pieces' size, not by the record's length. ``each`` is
    called with every piece as well (another accumulation sharing the pass).
    ``keep_blocks`` keeps the pieces cut into blocks for :meth:`Moments.evaluate` (for a
    record held in memory anyway: about its size again, saved on every order).
    """
    kept = [] if keep_blocks else None
    total = 0
    uu = uy = yy = ysum = within_uu = within_uy = shift = last_u = None
    for uc, yc in chunks():
        uc = np.asarray(uc, dtype=float)
        yc = np.asarray(yc, dtype=float)
        if uu is None:
            r, m = uc.shape[1], yc.shape[1]
            uu, uy = np.zeros((r, r)), np.zeros((r, m))
            yy, ysum = np.zeros(m), np.zeros(m)
            within_uu, within_uy = np.zeros((BLOCK, r, r)), np.zeros((BLOCK, r, m))
            shift = yc[0].copy()  # centred sums about the first sample (no cancellation)
            ysq = np.zeros(m)
        if uc.shape[0] == 0:
            continue
        if each is not None:
            each(uc, yc)
        uu += uc.T @ uc
        uy += uc.T @ yc
        yy += np.einsum("kc,kc->c", yc, yc)
        d = yc - shift
        ysum += np.ones(d.shape[0]) @ d  # (a sum along the first axis is slow in numpy)
        ysq += np.einsum("kc,kc->c", d, d)
        ub, yb = _blocks(uc), _blocks(yc)  # (c, nb, L)
        if kept is not None:
            kept.append((ub, yb))
        nb = ub.shape[1]
        left = ub.transpose(1, 0, 2).reshape(nb, r * BLOCK)
        right = np.concatenate([ub, yb]).transpose(1, 0, 2).reshape(nb, (r + m) * BLOCK)
        prod = (left.T @ right).reshape(r, BLOCK, r + m, BLOCK)  # [s, j, c, j']
        for lag in range(1, BLOCK):
            diag = prod.diagonal(offset=lag, axis1=1, axis2=3).sum(axis=-1)  # (r, r + m)
            within_uu[lag] += diag[:, :r]
            within_uy[lag] += diag[:, r:]
        total += uc.shape[0]
        last_u = uc[-1].copy()
    if uu is None or total == 0:
        raise ValueError("the record is empty")
    centred = ysq - ysum * ysum / total
    return Moments(total, uu, uy, yy, np.maximum(centred, 0.0), last_u, within_uu, within_uy,
                   chunks, _layout(uu.shape[0], uy.shape[1]), kept)


def moments(u: np.ndarray, y: np.ndarray) -> Moments:
    """The statistics of ``u`` (K, r) and ``y`` (K, m) for :func:`ident.lstsq.solve_input_matrix`.

    One pass over the record; the result serves any model on these data.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> u, y = rng.standard_normal((150, 1)), rng.standard_normal((150, 2))
    >>> mo = moments(u, y)
    >>> lam = 0.7 + 0.2j
    >>> h = np.zeros(150, complex)
    >>> for k in range(149):
    ...     h[k + 1] = lam * h[k] + u[k, 0]
    >>> values = mo.evaluate(np.array([lam]))
    >>> bool(np.allclose(values[0, mo.layout["ruy"]], h @ y))
    True
    >>> bool(np.isclose(values[0, mo.layout["last"]][0], h[-1]))
    True
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    return moments_from_chunks(in_memory(u, y), keep_blocks=True)
