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
unit circle) the relation cancels, and those few sums are summed block by block instead
(:data:`NEAR_UNIT`, :meth:`Moments.direct_sums`: the same block recursion, the record's
block Gram ``sum_b u_b u_b^T`` gathered in the first pass, no signal formed), all in one
more pass. Evaluated poles are remembered (:attr:`Moments.memo`), so a later step on the
same poles (the MRM check of the stabilisation diagram) costs no pass.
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


def _segments(uc: np.ndarray, yc: np.ndarray) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """A piece ``(u, y)`` cut into blocks of :data:`BLOCK` samples, shapes (nb, L, r) and
    (nb, L, m): the whole blocks as views of the piece (no copy), then a partial last
    block, zero-padded, as a segment of its own."""
    k = uc.shape[0]
    whole = k // BLOCK
    if whole:
        stop = whole * BLOCK
        yield (uc[:stop].reshape(whole, BLOCK, uc.shape[1]),
               yc[:stop].reshape(whole, BLOCK, yc.shape[1]))
    if k > whole * BLOCK:
        ut = np.zeros((1, BLOCK, uc.shape[1]))
        yt = np.zeros((1, BLOCK, yc.shape[1]))
        ut[0, : k - whole * BLOCK] = uc[whole * BLOCK:]
        yt[0, : k - whole * BLOCK] = yc[whole * BLOCK:]
        yield ut, yt


def _as_piece(uc, yc) -> tuple[np.ndarray, np.ndarray]:
    uc = np.ascontiguousarray(uc, dtype=float)
    yc = np.ascontiguousarray(yc, dtype=float)
    return uc.reshape(len(uc), -1), yc.reshape(len(yc), -1)


#: rows per slice of the plain sums in :func:`moments_from_chunks` (temporaries in cache)
SLICE = 16_384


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
    #: ``sum_b u_b u_b^T`` over the record's blocks (the last zero-padded), shape (r, L, r, L)
    block_uu: np.ndarray | None = field(default=None, repr=False, compare=False)
    #: :meth:`evaluate`'s rows already computed, by ``(pole, with_free)`` (a pass saved
    #: when a later step asks for the same poles: the ranking after the fit)
    memo: dict = field(default_factory=dict, repr=False, compare=False)

    def _pieces(self):
        """The record's blocks, ``(u, y)`` of shapes (nb, L, r), (nb, L, m) per segment
        (:func:`_segments`: views of the pieces but for a partial last block)."""
        for uc, yc in self.chunks():
            yield from _segments(*_as_piece(uc, yc))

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
        y_c(k)``. Poles evaluated before (:attr:`memo`) are not summed again.
        """
        lams = np.asarray(lams, dtype=complex).ravel()
        width = self.layout["y"].stop if with_free else self.layout["last"].stop
        out = np.empty((lams.shape[0], width), complex)
        keys = lams.tolist()
        todo = []
        for i, z in enumerate(keys):
            row = self.memo.get((z, with_free))
            if row is None and not with_free:
                row = self.memo.get((z, True))
            if row is None:
                todo.append(i)
            else:
                out[i] = row[:width]
        if todo:
            fresh = self._evaluate(lams[todo], with_free)
            out[todo] = fresh
            self.memo.update(zip(((keys[i], with_free) for i in todo), fresh, strict=True))
        return out

    def _evaluate(self, lams: np.ndarray, with_free: bool) -> np.ndarray:
        """:meth:`evaluate` without the memo: one pass over the record."""
        # the real poles after the complex ones: their filters are real, so their block
        # recursion and their products with the record are real (half the work)
        order = np.argsort(lams.imag == 0, kind="stable")
        lams = lams[order]
        n_cx = int(np.count_nonzero(lams.imag != 0))
        p, r, m, span = lams.shape[0], self.r, self.m, BLOCK
        with np.errstate(over="ignore", under="ignore", invalid="ignore"):
            powers = _powers(lams, span)  # (L, p): lam^t
            reverse = powers[::-1]  # lam^(L-1-t)
            step = np.power(lams, span)  # lam^L
        cx, re = slice(0, n_cx), slice(n_cx, p)
        rev_re = np.ascontiguousarray(reverse[:, re].real)
        step_re = step[re].real
        state = np.zeros((p, r), complex)  # h(lam, s) at the start of the current block
        start_pow = np.ones(p, complex)  # lam^(first sample of the current block)
        ph_u = np.zeros((p, r, r), complex)
        ph_y = np.zeros((p, r, m), complex)
        free_u = np.zeros((p, r), complex)
        free_y = np.zeros((p, m), complex)
        last_state = np.zeros((p, r), complex)
        last_block = np.zeros((span, r))
        # rows: Re h (s, complex poles), Im h (s, complex poles), h (s, real poles)
        rows = r * (2 * n_cx + (p - n_cx))
        m_u = np.zeros((rows, span * r))
        m_y = np.zeros((rows, span * m))
        f_u = np.zeros((2 * p, span * r)) if with_free else None
        f_y = np.zeros((2 * p, span * m)) if with_free else None
        for ub, yb in self._pieces():  # (nb, L, r), (nb, L, m)
            nb = ub.shape[0]
            # h at every block start: H_{b+1} = lam^L H_b + rev_b (a recursion over blocks),
            # rev_b = sum_j lam^(L-1-j) u_b(j)
            h = np.empty((rows, nb))
            h_cx = h[: 2 * r * n_cx].reshape(2, r, n_cx, nb)
            h_re = h[2 * r * n_cx:].reshape(r, p - n_cx, nb)
            rev_end = np.empty((p, r), complex)
            for s in range(r):
                if n_cx:
                    rev = _block_drive(reverse[:, cx], ub[:, :, s])  # (complex poles, nb)
                    hs = _block_recursion(step[cx], rev, state[cx, s])
                    h_cx[0, s], h_cx[1, s] = hs.real, hs.imag
                    last_state[cx, s] = hs[:, -1]
                    rev_end[cx, s] = rev[:, -1]
                if p > n_cx:
                    rev = rev_re.T @ ub[:, :, s].T  # (real poles, nb), real
                    hs = _block_recursion(step_re, rev, state[re, s].real)
                    h_re[s] = hs
                    last_state[re, s] = hs[:, -1]
                    rev_end[re, s] = rev[:, -1]
            u_flat, y_flat = ub.reshape(nb, span * r), yb.reshape(nb, span * m)
            # a growing pole's sums overflow to inf: the Gram check then falls back to QR
            with np.errstate(over="ignore", invalid="ignore"):
                m_u += h @ u_flat
                m_y += h @ y_flat
            if with_free:
                with np.errstate(over="ignore", under="ignore", invalid="ignore"):
                    lead = start_pow[:, None] * _powers(step, nb).T
                    start_pow = start_pow * np.power(step, nb)
                    lead2 = np.concatenate([lead.real, lead.imag])  # (2p, nb)
                    f_u += lead2 @ u_flat
                    f_y += lead2 @ y_flat
            last_block = ub[-1]  # (L, r)
            state = step[:, None] * last_state + rev_end
        # M[t, c, s, p] = sum_b x_c(b, t) h_b(lam_p, s); then sum_t lam_p^t M (the same sums
        # as sum_b h_b sum_t lam^t x_b(t), in another order: the long axis inside BLAS)
        # (per pole a row vector lam^t times its (L, r * width) block: one batched product)
        row_pows = powers.T[:, None, :]  # (p, 1, L)
        for mat, width, out in ((m_u, r, ph_u), (m_y, m, ph_y)):
            mh = np.empty((p, span, r, width), complex)  # [p, t, s, c]
            both = mat[: 2 * r * n_cx].reshape(2, r, n_cx, span, width)
            mh[cx].real = both[0].transpose(1, 2, 0, 3)
            mh[cx].imag = both[1].transpose(1, 2, 0, 3)
            mh[re] = mat[2 * r * n_cx:].reshape(r, p - n_cx, span, width).transpose(1, 2, 0, 3)
            out += np.matmul(row_pows, mh.reshape(p, span, r * width)).reshape(p, r, width)
        if with_free:
            for mat, width, out in ((f_u, r, free_u), (f_y, m, free_y)):
                mf = (mat[:p] + 1j * mat[p:]).reshape(p, span, width)
                out += np.matmul(row_pows, mf)[:, 0]
        # the sums inside the blocks: sum_l lam^(l-1) within(l)
        inside = np.zeros((p, span), complex)
        inside[:, 1:] = powers[:-1].T
        ph_u += (inside @ self.within_uu.reshape(span, r * r)).reshape(p, r, r)
        ph_y += (inside @ self.within_uy.reshape(span, r * m)).reshape(p, r, m)
        # h(K-1): the last block's start state carried to its last real sample
        tail = (self.n_samples - 1) % span
        last = powers[tail][:, None] * last_state
        if tail:
            last = last + reverse[span - tail:].T @ last_block[:tail]
        cols = [ph_u.reshape(p, r * r), ph_y.reshape(p, r * m), last]
        if with_free:
            cols += [free_u, free_y]
        out = np.empty((p, sum(c.shape[1] for c in cols)), complex)
        out[order] = np.hstack(cols)  # back in the order asked
        return out

    def direct_sum(self, a: tuple, b: tuple, conj: bool) -> complex:
        """``sum_k A(k) B(k)`` (``conj B`` when asked) of two atoms, without the relations."""
        return self.direct_sums([(a, b, conj)])[0]

    def direct_sums(self, requests: list[tuple[tuple, tuple, bool]]) -> list[complex]:
        """:meth:`direct_sum` of several ``(a, b, conj)`` in one pass over the record.

        No Stein relation, so nothing cancels near the unit circle, and no atom's signal
        is formed: in block ``b`` every atom is ``x_b(t) = A_b lam^t + (K u_b)(t)``, with
        ``A_b`` its state at the block's start (the filter's value ``h(bL)``, the free
        response ``lam^(bL)``, 0 for an input) and ``K`` a fixed ``L x L`` matrix
        (``lam^(t-1-j)`` below the diagonal, 0, the identity). A pair's sum over the
        blocks is then

            e(lam mu) sum_b A_b B_b + w_ab . sum_b A_b u_b + w_ba . sum_b B_b u_b
            + <K_a^T K_b, sum_b u_b u_b^T>,

        with ``e(z) = sum_t z^t`` and ``w_ab = K_b^T lam^t``: per pair a few sums over the
        blocks (the states come from the block recursion of :meth:`evaluate`) and the
        record's block Gram :attr:`block_uu`, gathered in the first pass. Only a partial
        last block is summed sample by sample.
        """
        out = np.zeros(len(requests), complex)
        if not requests:
            return []
        pairs = []
        for a, b, conj in requests:
            if conj and b[1] is not None:  # the input is real: conj h_mu = h_conj(mu)
                b = (b[0], complex(np.conj(complex(b[1]))), b[2])
            pairs.append((a, b))
        atoms = list(dict.fromkeys(x for pair in pairs for x in pair))
        where = {atom: i for i, atom in enumerate(atoms)}
        ia = np.array([where[a] for a, _ in pairs])
        ib = np.array([where[b] for _, b in pairs])
        kinds = np.array([a[0] for a in atoms])
        lams = np.array([complex(a[1]) if a[1] is not None else 0.0 for a in atoms])
        src = np.array([a[2] if a[2] is not None else 0 for a in atoms])
        n_atoms, r, span = len(atoms), self.r, BLOCK
        with np.errstate(over="ignore", under="ignore", invalid="ignore"):
            powers = _powers(lams, span)  # (L, atoms): lam^t
            step = np.power(lams, span)
        is_h, is_g = kinds == "h", kinds == "g"
        h_idx = np.flatnonzero(is_h)
        g_idx = np.flatnonzero(is_g)
        n_total = -(-self.n_samples // span)
        tail = self.n_samples - (n_total - 1) * span  # samples in the last block, 1..L
        state = np.zeros(h_idx.size, complex)
        start_pow = np.ones(g_idx.size, complex)
        ab = np.zeros(len(pairs), complex)  # sum_b A_b B_b over the whole blocks
        v = np.zeros((n_atoms, r, span), complex)  # sum_b A_b u_b over the whole blocks
        gram = self.block_uu.copy()  # (r, L, r, L), whole blocks only once the last is out
        mats = _block_kernels(kinds, powers)  # (atoms, L, L): K
        seen = 0
        for ub, _ in self._pieces():  # (nb, L, r)
            nb = ub.shape[0]
            lead = np.zeros((n_atoms, nb), complex)
            if h_idx.size:
                rev = np.empty((h_idx.size, nb), complex)
                for s in np.unique(src[h_idx]):
                    cols = np.flatnonzero(src[h_idx] == s)
                    rev[cols] = _block_drive(powers[::-1][:, h_idx[cols]], ub[:, :, s])
                with np.errstate(over="ignore", invalid="ignore"):
                    starts = _block_recursion(step[h_idx], rev, state)  # (atoms h, nb)
                    state = step[h_idx] * starts[:, -1] + rev[:, -1]
                lead[h_idx] = starts
            if g_idx.size:
                with np.errstate(over="ignore", under="ignore", invalid="ignore"):
                    lead[g_idx] = (start_pow[:, None]
                                   * _powers(step[g_idx], nb).T)
                    start_pow = start_pow * np.power(step[g_idx], nb)
            seen += nb
            whole = nb - 1 if (seen == n_total and tail < span) else nb
            with np.errstate(over="ignore", invalid="ignore"):
                ab += np.einsum("ib,ib->i", lead[ia, :whole], lead[ib, :whole])
                for s in range(r):
                    part = ub[:whole, :, s]
                    v[:, s] += lead[:, :whole].real @ part + 1j * (lead[:, :whole].imag @ part)
            if whole < nb:  # the partial last block, sample by sample
                last_u = ub[-1].T  # (r, L)
                gram -= np.einsum("sj,tk->sjtk", last_u, last_u)
                x = lead[:, -1][:, None] * powers.T  # (atoms, L): A lam^t
                x = x + np.matmul(mats, last_u[src][:, :, None])[:, :, 0]
                out += np.einsum("it,it->i", x[ia, :tail], x[ib, :tail])
        with np.errstate(over="ignore", under="ignore", invalid="ignore"):
            e = np.einsum("ti,ti->i", powers[:, ia], powers[:, ib])
            w_ab = _kernel_weights(lams[ia], lams[ib], powers[:, ia], kinds[ib])
            w_ba = _kernel_weights(lams[ib], lams[ia], powers[:, ib], kinds[ia])
            # <K_a^T K_b, G> = sum (K_a G) * K_b, K_a G once per atom and input (real
            # products: G is real)
            kg = np.empty((n_atoms, r, span, span), complex)
            for sa in range(r):
                mine = np.flatnonzero(src == sa)
                flat = mats[mine].reshape(-1, span)
                real = not np.any(lams[mine].imag)  # real poles: real kernels
                for sb in range(r):
                    g_ab = gram[sa, :, sb, :]
                    prod = flat.real @ g_ab if real else (flat.real @ g_ab
                                                          + 1j * (flat.imag @ g_ab))
                    kg[mine, sb] = prod.reshape(mine.size, span, span)
            out += (e * ab + np.einsum("ij,ij->i", w_ab, v[ia, src[ib]])
                    + np.einsum("ij,ij->i", w_ba, v[ib, src[ia]])
                    + np.einsum("itk,itk->i", kg[ia, src[ib]], mats[ib]))
        return [complex(x) for x in out]


def _powers(x: np.ndarray, count: int) -> np.ndarray:
    """``x^t`` for ``t = 0 .. count - 1``, shape (count, len(x)), by doubling: rows
    ``[k, 2k)`` are rows ``[0, k)`` times ``x^k`` (a few products in all, and as accurate
    as ``np.power``, which takes a complex logarithm and exponential per entry)."""
    x = np.asarray(x)
    out = np.empty((count, x.shape[0]), dtype=np.result_type(x, 1.0))
    if count == 0:
        return out
    out[0] = 1.0
    k, factor = 1, x
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        while k < count:
            size = min(k, count - k)
            np.multiply(out[:size], factor, out=out[k : k + size])
            k += size
            factor = factor * factor
    return out


def _kernel_weights(lam: np.ndarray, mu: np.ndarray, lam_powers: np.ndarray,
                    mu_kinds: np.ndarray) -> np.ndarray:
    """``K_mu^T lam^t`` of :meth:`Moments.direct_sums` for pairs of poles, shape (pairs, L).

    ``K_mu[t, j] = mu^(t-1-j)`` below the diagonal, so entry ``j`` is ``sum_(t > j) lam^t
    mu^(t-1-j) = lam^(j+1) sum_(d <= L-2-j) (lam mu)^d``: partial geometric sums, summed
    term by term (no ``1 - lam mu`` division, which cancels near the unit circle).
    ``lam_powers`` is ``lam^t`` (L, pairs); ``mu_kinds`` the kinds of ``mu``'s atoms
    (``K = 0`` for a free response, the identity for an input).
    """
    span = lam_powers.shape[0]
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        z = _powers(lam * mu, span - 1)  # (L-1, pairs)
        partial = np.cumsum(z, axis=0)[::-1]  # row j: sum_(d <= L-2-j)
        out = np.zeros((lam.shape[0], span), complex)
        out[:, : span - 1] = (lam_powers[1:] * partial).T
    out[mu_kinds == "g"] = 0.0
    plain = mu_kinds == "u"
    out[plain] = lam_powers.T[plain]
    return out


def _block_kernels(kinds: np.ndarray, powers: np.ndarray) -> np.ndarray:
    """Each atom's ``K`` (atoms, L, L) of :meth:`Moments.direct_sums`: ``(K u_b)(t)`` is
    the block's own input's share of the atom at sample ``t`` of the block."""
    span = powers.shape[0]
    mats = np.zeros((len(kinds), span, span), complex)
    h = np.flatnonzero(kinds == "h")
    if h.size:
        # K[t, j] = lam^(t-1-j) below the diagonal: a Toeplitz matrix, read from the
        # zero-padded powers [0 .. 0, 0, 1, lam, .., lam^(L-2)] walked backwards
        padded = np.zeros((h.size, 2 * span), complex)
        padded[:, span + 1:] = powers[: span - 1, h].T
        s0, s1 = padded.strides
        mats[h] = np.lib.stride_tricks.as_strided(padded[:, span:], shape=(h.size, span, span),
                                                  strides=(s0, s1, -s1), writeable=False)
    mats[kinds == "u"] = np.eye(span)
    return mats


def _block_drive(reverse: np.ndarray, us: np.ndarray) -> np.ndarray:
    """Each block's drive of the block recursion, ``sum_j lam^(L-1-j) u_b(j)``, shape (p, nb):
    ``reverse`` (L, p) holds ``lam^(L-1-j)``, ``us`` (nb, L) one input's blocks."""
    p = reverse.shape[1]
    both = np.hstack([reverse.real, reverse.imag]).T @ us.T  # (2p, nb), real products
    out = np.empty((p, us.shape[0]), complex)
    out.real, out.imag = both[:p], both[p:]
    return out


#: blocks per group in :func:`_block_recursion`
GROUP = 8
#: blocks up to which :func:`_block_recursion` loops over them (a few vector operations
#: each: cheaper than the grouped products' set-up for a short record)
LOOP_BLOCKS = 48


def _block_recursion(step: np.ndarray, drive: np.ndarray, start: np.ndarray) -> np.ndarray:
    """``H_0 = start``, ``H_{b+1} = step H_b + drive_b``: every ``H_b``, shape (p, nb).

    ``drive`` is pole-major, shape (p, nb). In groups of :data:`GROUP` blocks: inside a
    group the recursion is a small triangular product (every pole at once), and the
    group starts follow the same recursion one level up (``step^G``, each group's sum as
    its drive): about ``G + 1`` multiply-adds a block and pole, no loop over the blocks.
    """
    p, nb = drive.shape
    kind = np.result_type(step, drive, start)  # real poles and drive: real arithmetic
    s = np.asarray(start, dtype=kind)
    if nb <= LOOP_BLOCKS:  # a short record: the recursion itself, every pole at once
        out = np.empty((p, nb), kind)
        with np.errstate(over="ignore", invalid="ignore"):
            for b in range(nb):
                out[:, b] = s
                s = step * s + drive[:, b]
        return out
    n_groups = -(-nb // GROUP)
    if nb == n_groups * GROUP and drive.flags.c_contiguous:
        grouped = drive.reshape(p, n_groups, GROUP)  # (p, groups, G), a view
    else:
        padded = np.zeros((p, n_groups * GROUP), kind)
        padded[:, :nb] = drive
        grouped = padded.reshape(p, n_groups, GROUP)
    i = np.arange(GROUP + 1)[None, :]
    j = np.arange(GROUP)[:, None]
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        expo = np.where(j < i, i - 1 - j, 0)  # (G, G+1)
        lead = _powers(step, GROUP + 1).T  # (p, G+1)
        tri = np.where((j < i)[None], lead[:, expo], 0.0)  # (p, G, G+1): step^(i-1-j)
    with np.errstate(over="ignore", invalid="ignore"):  # a growing pole: inf, caught later
        partial = grouped @ tri  # (p, groups, G+1): sum_{j<i} step^(i-1-j) drive_(g, j)
        starts = _block_recursion(lead[:, GROUP], np.ascontiguousarray(partial[:, :, GROUP]), s)
        h = np.multiply(starts[:, :, None], lead[:, None, :GROUP])  # (p, groups, G)
        h += partial[:, :, :GROUP]
    return h.reshape(p, n_groups * GROUP)[:, :nb]


def _layout(r: int, m: int) -> dict[str, slice]:
    a = r * r + r * m
    return {"ruu": slice(0, r * r), "ruy": slice(r * r, a), "last": slice(a, a + r),
            "u": slice(a + r, a + 2 * r), "y": slice(a + 2 * r, a + 2 * r + m)}


def _lag_diagonals(prod: np.ndarray, n_lags: int) -> np.ndarray:
    """``out[l] = sum_j prod[j, :, j + l, :]`` for ``l < n_lags`` (terms inside ``prod``).

    ``prod`` has shape (J, a, J', b); the result (n_lags, a, b). One strided view of the
    zero-padded products walks every diagonal at once.
    """
    j, a, jp, b = prod.shape
    padded = np.zeros((j, a, jp + n_lags, b))
    padded[:, :, :jp] = prod
    s0, s1, s2, s3 = padded.strides
    view = np.lib.stride_tricks.as_strided(padded, shape=(n_lags, a, b, j),
                                           strides=(s2, s1, s3, s0 + s2), writeable=False)
    return view.sum(axis=-1)


def moments_from_chunks(chunks: Chunks,
                        each: Callable[[np.ndarray, np.ndarray], None] | None = None) -> Moments:
    """The statistics of a record given piece by piece (one pass over it).

    Memory is bounded by the pieces' size, not by the record's length. ``each`` is
    called with every piece as well (another accumulation sharing the pass).
    The blocks are views of the pieces, so :meth:`Moments.evaluate` cuts them again for free.
    """
    total = 0
    uu = uy = yy = ysum = within_uu = within_uy = shift = last_u = block_uu = None
    span = BLOCK
    for uc, yc in chunks():
        uc, yc = _as_piece(uc, yc)
        if uu is None:
            r, m = uc.shape[1], yc.shape[1]
            uu, uy = np.zeros((r, r)), np.zeros((r, m))
            yy, ysum = np.zeros(m), np.zeros(m)
            within_uu, within_uy = np.zeros((span, r, r)), np.zeros((span, r, m))
            block_uu = np.zeros((r, span, r, span))
            shift = yc[0].copy()  # centred sums about the first sample (no cancellation)
            ysq = np.zeros(m)
            ones = np.ones(SLICE)
        if uc.shape[0] == 0:
            continue
        if each is not None:
            each(uc, yc)
        # the output's plain and centred sums, in slices (small temporaries, no page faults)
        for a in range(0, yc.shape[0], SLICE):
            ys = yc[a:a + SLICE]
            yy += np.diag(ys.T @ ys)
            d = ys - shift
            ysum += ones[: d.shape[0]] @ d  # (a sum along the first axis is slow in numpy)
            ysq += np.diag(d.T @ d)
        half = span // 2
        for ub, yb in _segments(uc, yc):  # (nb, L, r), (nb, L, m)
            u_flat = ub.reshape(ub.shape[0], span * r)
            y_flat = yb.reshape(yb.shape[0], span * m)
            # [j, s, j', c] = sum_b u_s(b, j) v_c(b, j'): every lag inside the blocks
            puu = (u_flat.T @ u_flat).reshape(span, r, span, r)
            block_uu += puu.transpose(1, 0, 3, 2)
            # the outputs only at lags >= 0: the first half of each block against all of
            # it, the second half against the second half (3/4 of the full product)
            early = (u_flat[:, : half * r].T @ y_flat).reshape(half, r, span, m)
            late = (u_flat[:, half * r:].T @ y_flat[:, half * m:]).reshape(half, r, half, m)
            by_lag_uu = _lag_diagonals(puu, span)  # lag 0: the plain sums
            by_lag_uy = _lag_diagonals(early, span)
            by_lag_uy[:half] += _lag_diagonals(late, half)
            uu += by_lag_uu[0]
            uy += by_lag_uy[0]
            within_uu[1:] += by_lag_uu[1:]
            within_uy[1:] += by_lag_uy[1:]
        total += uc.shape[0]
        last_u = uc[-1].copy()
    if uu is None or total == 0:
        raise ValueError("the record is empty")
    centred = ysq - ysum * ysum / total
    return Moments(total, uu, uy, yy, np.maximum(centred, 0.0), last_u, within_uu, within_uy,
                   chunks, _layout(uu.shape[0], uy.shape[1]), block_uu)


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
    # C order once: every pass then cuts its blocks as views (no copy per pass)
    u = np.ascontiguousarray(u, dtype=float)
    y = np.ascontiguousarray(y, dtype=float)
    return moments_from_chunks(in_memory(u, y))
