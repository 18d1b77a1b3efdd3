"""Least-squares kernels: input and output matrices in real modal parameters (eqs 30-39).

With ``Lambda`` and ``C_hat`` fixed the outputs are linear in the modal input
matrix ``B_hat``. Writing each pair's row as ``b^R + j b^I`` (and its conjugate,
31), the response to a unit ``b^R`` is the pair driven through ``I^R = (1, 1)``
(32) and to a unit ``b^I`` through ``I^I = (j, -j)`` (33); a real mode's row is
real (34). Stacking these responses gives ``y(k) = Phi(k) Theta`` (35, 36) and the
least-squares ``Theta = Phi^+ y`` (37, 38) is one real linear problem, so the
updated model stays real. The output matrix (39) is the same with the roles of
``B_hat`` and ``C_hat`` swapped.

The same solver gives ORSE its input matrix (and optionally ``D`` and the initial
state, :mod:`ident.orse`), the reduced model its updated ``B_hat`` or ``C_hat``
(:mod:`ident.update`) and validation its initial state (:mod:`ident.validate`), so
identification, updating and validation share one implementation; this module comes
before all of them in the pipeline and imports none of them.

Numerics: the regressors are built from a few basis signals (each mode's
response to each input channel, as real and imaginary parts), ``Phi(k) = sum_t
W_t h_t(k)``. One QR factorisation of ``[h^T, y]`` (chunked, so a million samples
never need the full ``(K m) x n`` matrix ``Phi``) reduces the problem to a small
dense one of ``(basis x m)`` rows with the same solution and no squaring of the
condition number.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.linalg
import scipy.linalg.lapack

from .errors import DataError
from .modal import ModalForm
from .moments import NEAR_UNIT
from .simulate import first_order, free_response, simulate_modal

#: rows per QR chunk in :func:`qr_project`
QR_CHUNK = 1 << 16
#: growth (decades) over the record beyond which an unstable mode is left out of the fit
MAX_GROWTH_DECADES = 100.0


def qr_project(basis: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangular factor of ``[basis^T, y]``: ``R11`` and ``R12 = Q1^T y``.

    Parameters
    ----------
    basis : ndarray, shape (nb, K)
        Regressor signals, one per row.
    y : ndarray, shape (K, m)
        Targets.

    Returns
    -------
    r11 : ndarray, shape (nb, nb)
    r12 : ndarray, shape (nb, m)
        With ``basis^T = Q1 R11``: ``min ||y - basis^T w||`` equals ``min ||R12 - R11 w||``.
    """
    nb, n_samples = basis.shape
    width = nb + y.shape[1]
    r = np.zeros((width, width))
    geqrf, geqrf_lwork = scipy.linalg.lapack.get_lapack_funcs(("geqrf", "geqrf_lwork"), (r,))
    for a in range(0, n_samples, QR_CHUNK):
        b = min(n_samples, a + QR_CHUNK)
        # [R so far; this chunk] in Fortran order, factorised in place
        block = np.empty((width + b - a, width), order="F")
        block[:width] = r
        block[width:, :nb] = basis[:, a:b].T
        block[width:, nb:] = y[a:b]
        lwork = int(geqrf_lwork(block.shape[0], width)[0])
        qr, _, _, info = geqrf(block, lwork=lwork, overwrite_a=True)
        if info != 0:
            raise np.linalg.LinAlgError(f"QR factorisation failed (info {info})")
        r = np.triu(qr[:width])
    return r[:nb, :nb], r[:nb, nb:]


def _lstsq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``lstsq`` with the columns equilibrated first.

    The regressors of a slowly decaying mode and of a fast one (or of a slightly
    unstable computational mode) differ in size by many orders of magnitude;
    without equilibration the rank cut-off, relative to the largest singular value,
    would discard the small but well-determined ones.
    """
    norms = np.sqrt(np.einsum("ij,ij->j", a, a))
    norms[norms == 0] = 1.0
    # gelsy: QR with column pivoting, rank-revealing like the SVD but a few times cheaper
    # (LAPACK directly: scipy.linalg.lstsq's checks cost a small problem as much again)
    theta = _gelsy(a / norms, b)
    return theta / (norms if b.ndim == 1 else norms[:, None])


def _gelsy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Minimum-norm least squares by LAPACK ``dgelsy`` (``scipy.linalg.lstsq``'s driver and
    rank cut-off, ``rcond = eps``)."""
    m, n = a.shape
    vector = b.ndim == 1
    rhs = b[:, None] if vector else b
    nrhs = rhs.shape[1]
    work = np.zeros((max(m, n), nrhs))
    work[:m] = rhs
    if a.dtype == np.float64:
        gelsy = scipy.linalg.lapack.dgelsy
        # LAPACK's optimal workspace with a block size of 64 (no workspace query)
        mn = min(m, n)
        lwork = max(1, mn + 2 * n + 64 * (n + 1), 2 * mn + 64 * nrhs)
    else:
        gelsy, gelsy_lwork = scipy.linalg.lapack.get_lapack_funcs(("gelsy", "gelsy_lwork"),
                                                                   (a,))
        lwork = int(gelsy_lwork(m, n, nrhs, np.finfo(float).eps)[0])
    jptv = np.zeros(n, dtype=np.int32)
    _, x, _, _, info = gelsy(a, work, jptv, _EPS, lwork)
    if info != 0:  # not reached for finite input; the checked path says why
        return scipy.linalg.lstsq(a, b, lapack_driver="gelsy", check_finite=False)[0]
    return x[:n, 0] if vector else x[:n]


_EPS = float(np.finfo(float).eps)


def negligible(lam: complex, n_samples: int) -> bool:
    """True for a mode whose free response grows by more than 1e100 over the record.

    Real data are bounded, so least squares drives such a mode's input (or initial
    state) to zero within double precision; it is left out of the regression, which
    also keeps its response from overflowing.
    """
    mag = abs(complex(lam))
    return mag > 1.0 and (n_samples - 1) * np.log10(mag) > MAX_GROWTH_DECADES


#: an atom of the regression: ``("h", lam, s)`` the filter of input ``s`` (32-34),
#: ``("g", lam, None)`` the free response ``lam^k``, ``("u", None, s)`` input ``s`` itself
Atom = tuple

#: largest condition number of the equilibrated Gram matrix solved from statistics;
#: beyond it the regressors are formed and factorised by QR instead
MAX_GRAM_COND = 1e10


def atom_signal(atom: Atom, u: np.ndarray) -> np.ndarray:
    """The samples of one regression atom on input ``u`` (K, r)."""
    kind, lam, s = atom
    if kind == "h":
        return first_order(lam, u[:, s])
    if kind == "g":
        return free_response(lam, u.shape[0])
    return u[:, s]


class _Design:
    """Regressors ``Phi(k)[:, j] = sum_t W[:, j, t] h_t(k)``, built up mode by mode.

    Each basis signal ``h_t`` is the real or imaginary part of an atom
    (:func:`atom_signal`); :meth:`solve` forms them and factorises by QR
    (:func:`qr_project`), :meth:`solve_moments` gets the same triangular factor from
    the record's statistics (:mod:`ident.moments`) without forming them.
    """

    def __init__(self, m: int, table: np.ndarray | None = None) -> None:
        self.m = m
        self.rows: list[tuple[Atom, int]] = []  # (atom, 0 real part | 1 imaginary part)
        self.entries: list[tuple[int, int, np.ndarray]] = []
        self.n_params = 0
        #: weight vectors by reference, ``table[kind, :, column]`` (:meth:`modal_pair`,
        #: :meth:`modal_real`): (params, rows, kinds, columns), gathered once
        self.table = table
        self.refs: tuple[list[int], list[int], list[int], list[int]] = ([], [], [], [])

    @staticmethod
    def modal_table(c_hat: np.ndarray) -> np.ndarray:
        """The weight vectors of every modal column at once, shape (4, m, n): ``2 Re c``,
        ``-2 Im c``, ``-2 Re c`` (a pair's, :meth:`pair`) and ``Re c`` (a real mode's)."""
        doubled = 2.0 * np.asarray(c_hat)
        return np.stack([doubled.real, -doubled.imag, -doubled.real, np.real(c_hat)])

    def modal_pair(self, atom: Atom, column: int) -> int:
        """:meth:`pair` with ``c`` the ``column`` of the design's :meth:`modal_table`."""
        t, j = self.n_rows, self.n_params
        self.rows += [(atom, 0), (atom, 1)]
        js, ts, kinds, cols = self.refs
        js += [j, j, j + 1, j + 1]
        ts += [t, t + 1, t, t + 1]
        kinds += [0, 1, 1, 2]
        cols += [column] * 4
        self.n_params += 2
        return j

    def modal_real(self, atom: Atom, column: int) -> int:
        """:meth:`real` with ``c`` the ``column`` of the design's :meth:`modal_table`."""
        t, j = self.n_rows, self.n_params
        kind, lam, s = atom
        self.rows.append(((kind, None if lam is None else float(np.real(lam)), s), 0))
        js, ts, kinds, cols = self.refs
        js.append(j)
        ts.append(t)
        kinds.append(3)
        cols.append(column)
        self.n_params += 1
        return j

    @property
    def n_rows(self) -> int:
        return len(self.rows)

    def pair(self, atom: Atom, c: np.ndarray) -> int:
        """Add ``2 Re(c g theta)`` for ``theta = theta_R + j theta_I``; return theta_R's index."""
        t, j = self.n_rows, self.n_params
        self.rows += [(atom, 0), (atom, 1)]
        cr, ci = 2.0 * c.real, 2.0 * c.imag
        # 2 Re(c g (tR + j tI)) = tR (2 Re c Re g - 2 Im c Im g) + tI (-2 Im c Re g - 2 Re c Im g)
        self.entries += [(j, t, cr), (j, t + 1, -ci), (j + 1, t, -ci), (j + 1, t + 1, -cr)]
        self.n_params += 2
        return j

    def real(self, atom: Atom, c: np.ndarray) -> int:
        """Add ``c g theta`` for a real ``theta``; return its index."""
        t, j = self.n_rows, self.n_params
        kind, lam, s = atom
        self.rows.append(((kind, None if lam is None else float(np.real(lam)), s), 0))
        self.entries.append((j, t, np.real(c)))
        self.n_params += 1
        return j

    def shared(self, atom: Atom, cs: np.ndarray) -> list[int]:
        """Add one signal with a real parameter per column of ``cs`` (``D``'s entries)."""
        t = self.n_rows
        self.rows.append((atom, 0))
        index = []
        for k in range(cs.shape[1]):
            self.entries.append((self.n_params, t, cs[:, k]))
            index.append(self.n_params)
            self.n_params += 1
        return index

    def _weights(self) -> np.ndarray:
        """``W`` laid out (rows, m, params): ``Phi(k)[c, j] = sum_t W[t, c, j] h_t(k)``."""
        w = np.zeros((self.n_rows, self.m, self.n_params))
        # entries never repeat a (j, t): one scattered assignment each
        if self.refs[0]:
            js, ts, kinds, cols = self.refs
            w[ts, :, js] = self.table[kinds, :, cols]
        if self.entries:
            js, ts, vecs = zip(*self.entries, strict=True)
            w[np.array(ts), :, np.array(js)] = np.array(vecs, dtype=float)
        return w

    def _times(self, r11: np.ndarray) -> np.ndarray:
        """``R11 W`` stacked by row then output, shape (rows m, params): one product."""
        w = self._weights()
        return (r11 @ w.reshape(self.n_rows, -1)).reshape(-1, self.n_params)

    def basis(self, u: np.ndarray) -> np.ndarray:
        """The basis signals, shape (rows, K)."""
        out = np.empty((self.n_rows, u.shape[0]))
        done: dict[Atom, np.ndarray] = {}
        for t, (atom, part) in enumerate(self.rows):
            if atom not in done:
                done[atom] = atom_signal(atom, u)
            out[t] = done[atom].imag if part else done[atom].real
        return out

    def solve(self, u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Least-squares parameters and the fitted output ``Phi theta`` (K, m), by QR."""
        if self.n_params == 0:
            return np.zeros(0), np.zeros_like(y)
        basis = self.basis(u)
        r11, r12 = qr_project(basis, y)
        small = self._times(r11)  # R11 w
        theta = _lstsq(small, r12.reshape(-1))
        y_hat = basis.T @ (self._weights() @ theta)
        return theta, y_hat

    def solve_moments(self, mo, d_fixed: np.ndarray | None = None, normal=None
                      ) -> tuple[np.ndarray, np.ndarray] | None:
        """Parameters and per-output squared errors from statistics; ``None`` to use QR.

        ``mo`` is :func:`ident.moments.moments` of the record; the target is
        ``y - u d_fixed^T`` (``y`` without a fixed direct term). ``None`` when the
        Gram matrix is too ill-conditioned for the normal equations
        (:data:`MAX_GRAM_COND`). ``normal`` is this design's normal equations from
        :meth:`_UnionSums.normal_equations` (several models evaluated together); computed
        when not given.
        """
        if self.n_params == 0:
            return np.zeros(0), mo.yy.copy()
        if normal is None:
            normal = _UnionSums([self.rows], mo).normal_equations([self], mo, [d_fixed])[0]
        gram, cross, yy, scale, normed = normal
        if scale is None:  # a Gram matrix that cannot be equilibrated: not finite, or a zero row
            return None
        chol, info = scipy.linalg.lapack.dpotrf(normed, lower=0, clean=1)
        if info != 0:  # not positive definite
            return None
        if not _well_conditioned(normed, chol):
            return None
        r11 = chol / scale[None, :]
        r12, info = scipy.linalg.lapack.dtrtrs(r11, cross, lower=0, trans=1)
        if info != 0:
            return None
        small = self._times(r11)  # R11 w
        theta = _lstsq(small, r12.reshape(-1))
        fitted = small.reshape(self.n_rows, self.m, self.n_params) @ theta  # R11 w_c theta
        miss = r12 - fitted
        sse = yy - np.einsum("tc,tc->c", r12, r12) + np.einsum("tc,tc->c", miss, miss)
        return theta, np.maximum(sse, 0.0)


def _well_conditioned(normed: np.ndarray, chol: np.ndarray) -> bool:
    """Whether ``normed`` (unit diagonal, Cholesky factor ``chol``) has a condition number
    below :data:`MAX_GRAM_COND`.

    ``trace(normed^-1) = ||chol^-1||_F^2 = sum 1 / lambda_i`` lies in ``[1, n] / lambda_min``
    and ``lambda_max`` in ``[1, n]`` (the trace is ``n``), so the condition number lies in
    ``[S / n, n S]`` with ``S`` that trace: a triangular inverse decides nearly always, the
    eigenvalues (a symmetric eigensolver, several times dearer) only in between.
    """
    n = normed.shape[0]
    inv, info = scipy.linalg.lapack.dtrtri(chol, lower=0)
    if info == 0:
        with np.errstate(over="ignore", invalid="ignore"):
            total = float(np.sum(inv * inv))
        if n * total < MAX_GRAM_COND:
            return True
        if total / n >= MAX_GRAM_COND:
            return False
    ev, _, info = scipy.linalg.lapack.dsyevd(normed, compute_v=0)  # ascending
    return info == 0 and ev[0] > ev[-1] / MAX_GRAM_COND


class _UnionSums:
    """The bilinear sums of the atoms of several designs, from one pass over the record.

    Every design's atoms (and the record's input atoms, for a fixed ``D``) are
    evaluated together: one :meth:`ident.moments.Moments.evaluate` for all their poles,
    one vectorised set of pairwise sums, for the pairs within a design and those with an
    input atom only (the sums between atoms of different designs are never needed).
    """

    def __init__(self, designs_rows, mo) -> None:
        atoms: list[Atom] = []
        group: list[int] = []
        self.local: list[dict[Atom, int]] = []
        for g, rows in enumerate(designs_rows):
            here: dict[Atom, int] = {}
            for atom, _ in rows:
                if atom not in here:
                    here[atom] = len(atoms)
                    atoms.append(atom)
                    group.append(g)
            self.local.append(here)
        self.u_index = []
        for t in range(mo.r):
            self.u_index.append(len(atoms))
            atoms.append(("u", None, t))
            group.append(-1)
        self.plain, self.conj, self.sy = _atom_sums(atoms, mo, np.array(group))

    def normal_equations(self, designs, mo, d_fixed) -> list[tuple]:
        """Every design's ``(gram, cross, yy, scale, normed)``: its rows' real Gram matrix,
        their products with the target ``y - u D^T`` (``d_fixed[g]``, None for none), the
        target's norms, and the Gram matrix equilibrated, ``scale_i scale_j gram_ij`` with
        ``scale = diag^-1/2`` (both None unless the Gram matrix is finite with a positive
        diagonal), gathered for all designs at once (each design's own block only, one
        flat gather for them all)."""
        a_idx = np.array([self.local[g][atom] for g, design in enumerate(designs)
                          for atom, _ in design.rows], dtype=int)
        part = np.array([p for design in designs for _, p in design.rows], dtype=int)
        # a row is Re (part 0) or Im (part 1) of its atom: Re z = Re(1 z), Im z = Re(-j z),
        # so with rho = 1 or -j, the sum of two rows' products is Re(rho_a rho_b S(a, b) +
        # rho_a conj(rho_b) S(a, conj b)) / 2
        rho = np.where(part == 0, 1.0 + 0j, -1j)
        # each design's own block only, flattened: entry (i, j) of design g at
        # flat[at[g] + i n_g + j], rows counted from its first row first[g]
        sizes = np.array([design.n_rows for design in designs], dtype=int)
        first = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int)
        at = np.concatenate([[0], np.cumsum(sizes * sizes)[:-1]]).astype(int)
        owner = np.repeat(np.arange(len(designs)), sizes * sizes)
        local = np.arange(int(np.sum(sizes * sizes))) - at[owner]
        n_own = sizes[owner]
        ri = first[owner] + local // n_own  # global row of each entry, and its column
        ci = first[owner] + local % n_own
        ai, aj = a_idx[ri], a_idx[ci]
        flat = 0.5 * (rho[ri] * (self.plain[ai, aj] * rho[ci]
                                 + self.conj[ai, aj] * np.conj(rho[ci]))).real
        # symmetric to rounding: the mean with the transpose makes it exactly so
        flat = 0.5 * (flat + flat[at[owner] + (local % n_own) * n_own + local // n_own])
        cross = (rho[:, None] * self.sy[a_idx]).real
        # equilibrated (unit diagonal) for the conditioning check and the factorisation
        diag = flat[ri == ci]  # every design's diagonal, in row order
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = 1.0 / np.sqrt(diag)
            normed = flat * scale[ri] * scale[ci]
        usable = np.ones(len(designs), bool)  # finite, with a positive diagonal
        usable[owner[~np.isfinite(flat)]] = False
        usable[np.repeat(np.arange(len(designs)), sizes)[~(diag > 0)]] = False
        out, start = [], 0
        for g, (design, d) in enumerate(zip(designs, d_fixed, strict=True)):
            stop = start + design.n_rows
            block = slice(at[g], at[g] + design.n_rows ** 2)
            shape = (design.n_rows, design.n_rows)
            g_cross, yy = cross[start:stop], mo.yy
            if d is not None and d.any():
                # target y - u D^T: products with the inputs enter through the u atoms
                here = a_idx[start:stop]
                g_cross = g_cross - (rho[start:stop, None] * (
                    self.plain[here[:, None], np.array(self.u_index)[None, :]] @ d.T)).real
                yy = (mo.yy - 2.0 * np.einsum("sc,cs->c", mo.uy, d)
                      + np.einsum("cs,st,ct->c", d, mo.uu, d))
            ok = usable[g]
            out.append((flat[block].reshape(shape), g_cross, yy,
                        scale[start:stop] if ok else None,
                        normed[block].reshape(shape) if ok else None))
            start = stop
        return out


def _atom_sums(atoms, mo, group=None):
    """Bilinear sums ``S(a, b)``, ``S(a, conj b)`` and ``S(a, y)`` of every pair of atoms.

    ``group`` (one integer per atom, -1 for an input atom): pairs from different groups
    are not needed, so they are not computed (left zero); pairs with an input atom are.
    """
    k = mo.n_samples
    r, m_out = mo.r, mo.m
    n = len(atoms)
    kinds = [a[0] for a in atoms]
    lams = np.array([complex(a[1]) if a[1] is not None else 0.0 for a in atoms])
    src = np.array([a[2] if a[2] is not None else 0 for a in atoms])
    need_free = "g" in kinds
    poles = sorted({a[1] for a in atoms if a[1] is not None}, key=lambda z: (z.real, z.imag)
                   if isinstance(z, complex) else (z, 0.0))
    pole_index = {z: i for i, z in enumerate(poles)}
    values = mo.evaluate(np.array([complex(z) for z in poles]), with_free=need_free) \
        if poles else np.zeros((0, 0), complex)
    lay = mo.layout
    last_u = mo.last_u

    # per atom: F = h(K-1), P[t] = sum h u_t, Y[c] = sum h y_c (h atoms); W[t], Y[c] (g atoms)
    f = np.zeros(n, complex)
    p = np.zeros((n, r), complex)
    sy = np.zeros((n, m_out), complex)
    kind_arr = np.array(kinds)
    row = np.array([pole_index[a[1]] if a[1] is not None else 0 for a in atoms], dtype=int)
    ins, outs = np.arange(r)[None, :], np.arange(m_out)[None, :]
    hi = np.flatnonzero(kind_arr == "h")
    if hi.size:
        at, sh = row[hi][:, None], src[hi][:, None]
        f[hi] = values[row[hi], lay["last"].start + src[hi]]
        p[hi] = values[at, lay["ruu"].start + sh * r + ins]
        sy[hi] = values[at, lay["ruy"].start + sh * m_out + outs]
    gi = np.flatnonzero(kind_arr == "g")
    if gi.size:
        p[gi] = values[row[gi][:, None], lay["u"].start + ins]
        sy[gi] = values[row[gi][:, None], lay["y"].start + outs]
    ui = np.flatnonzero(kind_arr == "u")
    p[ui] = mo.uu[src[ui]]
    sy[ui] = mo.uy[src[ui]]
    is_h = np.array([kd == "h" for kd in kinds])
    is_g = np.array([kd == "g" for kd in kinds])
    is_u = np.array([kd == "u" for kd in kinds])
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        lam_k = np.power(lams, k)

    # the pairs needed: within a group, and every pair with an input atom (group -1)
    if group is None:
        ia, ib = np.divmod(np.arange(n * n), n)
    else:
        g = np.asarray(group)
        ia, ib = np.nonzero((g[:, None] == g[None, :]) | (g[:, None] < 0) | (g[None, :] < 0))
    sa, sb = src[ia], src[ib]
    la, uu_ab = lams[ia], mo.uu[sa, sb]
    ul_a, ul_b = last_u[sa], last_u[sb]
    h_a, h_b, g_a, g_b, u_a, u_b = is_h[ia], is_h[ib], is_g[ia], is_g[ib], is_u[ia], is_u[ib]
    p_ab = p[ia, sb]  # row a's sum with column b's input (h or g row, u column)
    free = np.flatnonzero(g_a & g_b)

    def sums(conj: bool) -> tuple[np.ndarray, list]:
        lb = np.conj(lams[ib]) if conj else lams[ib]
        fa = f[ia]
        fb = np.conj(f[ib]) if conj else f[ib]
        p_ba = np.conj(p[ib, sa]) if conj else p[ib, sa]
        one = 1.0 - la * lb
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            # h-h: the Stein relation of the module's description
            hh = (-la * lb * fa * fb + la * (p_ab - fa * ul_b) + lb * (p_ba - fb * ul_a)
                  + (uu_ab - ul_a * ul_b)) / one
            if need_free:
                lbk = np.conj(lam_k[ib]) if conj else lam_k[ib]
                # h (row) - g (column): sum_k mu^k h_lam(k)
                hg = (-lbk * la * fa + lb * p_ba - lbk * ul_a) / one
                # g (row) - h (column)
                gh = (-lam_k[ia] * lb * fb + la * p_ab - lam_k[ia] * ul_b) / one
                # g - g: geometric sums (only between free responses: complex powers are dear)
                z = la[free] * lb[free]
                block = np.where(np.abs(1.0 - z) < 1e-3,
                                 np.expm1(k * np.log(np.where(z == 0, 1.0, z))) / (z - 1.0),
                                 (1.0 - np.power(z, k)) / (1.0 - z))
                gg = np.zeros(ia.shape, complex)
                gg[free] = np.where(z == 1.0, float(k), block)
            else:  # no free responses: those sums are never selected
                hg = gh = gg = 0.0
        out = np.zeros((n, n), complex)
        out[ia, ib] = np.select([h_a & h_b, h_a & g_b, g_a & h_b, g_a & g_b, ~u_a & u_b,
                                 u_a & ~u_b], [hh, hg, gh, gg, p_ab, p_ba], uu_ab)
        # the relations cancel near the unit circle: those few are summed from the signals
        near = np.flatnonzero((np.abs(one) < NEAR_UNIT) & ~u_a & ~u_b)
        return out, list(zip(ia[near].tolist(), ib[near].tolist(), strict=True))

    real_atom = np.array([a[1] is None or complex(a[1]).imag == 0 for a in atoms])
    plain, near_plain = sums(False)
    conj, near_conj = sums(True)
    near_set = set(near_plain)
    mirrored = [(i, j) for i, j in near_plain if i > j and (j, i) in near_set]
    near_plain = [(i, j) for i, j in near_plain if not (i > j and (j, i) in near_set)]
    requests = [(atoms[i], atoms[j], False) for i, j in near_plain]
    # conjugating a real signal changes nothing: those come from the plain sums
    from_plain = [(i, j) for i, j in near_conj if real_atom[i] and real_atom[j]]
    rest = [(i, j) for i, j in near_conj if not (real_atom[i] and real_atom[j])]
    requests += [(atoms[i], atoms[j], True) for i, j in rest]
    values = mo.direct_sums(requests) if requests else []
    for (i, j), v in zip(near_plain, values[: len(near_plain)], strict=True):
        plain[i, j] = v
    for (i, j), v in zip(rest, values[len(near_plain):], strict=True):
        conj[i, j] = v
    for i, j in mirrored:  # S(a, b) = S(b, a)
        plain[i, j] = plain[j, i]
    for i, j in from_plain:
        conj[i, j] = plain[i, j]
    return plain, conj, sy


def mode_energies(modal: ModalForm, mo) -> np.ndarray:
    """``sum_k y_i(k)_o^2`` of every mode's response to the record's input, from statistics.

    Parameters
    ----------
    modal : ModalForm
    mo : ident.moments.Moments
        The record's statistics (its input drives the modes, from rest).

    Returns
    -------
    ndarray, shape (modes, m)
        Row ``i`` for ``modal.modes[i]``: a pair's real response ``2 Re(c_hat eta)``
        (eq 24), a real mode's ``c_hat eta`` (eq 25), ``eta`` the mode driven by
        ``B_hat u`` from rest, as :func:`ident.ranking.mrm` simulates them.

    Notes
    -----
    With ``eta = sum_s b_s h_s`` (``h_s`` the pole's filter of input ``s``, an atom of
    :func:`_atom_sums`), ``sum (2 Re c eta)^2 = 2 Re(c^2 sum eta^2) + 2 |c|^2 sum |eta|^2``:
    one evaluation of the statistics for every pole, no signal formed.
    """
    r = mo.r
    atoms, group = [], []
    for g, mode in enumerate(modal.modes):
        lam = complex(modal.lam[mode.index[0]])
        lam = lam if mode.is_pair else lam.real
        for s in range(r):
            atoms.append(("h", lam, s))
            group.append(g)
    plain, conj, _ = _atom_sums(atoms, mo, np.array(group))
    out = np.zeros((len(modal.modes), modal.m))
    for g, mode in enumerate(modal.modes):
        i = mode.index[0]
        sl = slice(g * r, (g + 1) * r)
        b = np.asarray(modal.B[i], dtype=complex)
        c = np.asarray(modal.C[:, i], dtype=complex)
        sq = b @ plain[sl, sl] @ b  # sum eta^2
        ab = (b @ conj[sl, sl] @ np.conj(b)).real  # sum |eta|^2
        if mode.is_pair:
            out[g] = 2.0 * (c * c * sq).real + 2.0 * np.abs(c) ** 2 * ab
        else:
            out[g] = c.real ** 2 * sq.real
    return np.maximum(out, 0.0)


@dataclass(frozen=True)
class InputFit:
    """Result of :func:`solve_input_matrix`.

    Attributes
    ----------
    B : ndarray, shape (n, r), complex
        Modal input matrix ``B_hat`` (conjugate rows for pairs).
    D : ndarray, shape (m, r)
    eta0 : ndarray, shape (n,), complex
        Modal initial state (zero unless estimated).
    sse : ndarray, shape (m,)
        Sum of squared errors per output, ``sum_k (y_c - y_hat_c)^2``: from the
        normal equations when solved from statistics (no simulation needed), else from
        ``y_hat``.
    method : str
        ``"moments"`` (statistics, :mod:`ident.moments`) or ``"qr"`` (regressors formed).
    yy, y_centred : ndarray, shape (m,)
        ``sum_k y_c(k)^2`` and ``sum_k (y_c(k) - mean y_c)^2`` of the data fitted, so that
        eq (40) and the fit percent follow from ``sse`` alone.
    y_hat : ndarray, shape (K, m)
        The fitted model's output on the data; simulated when first asked for.
    """

    B: np.ndarray
    D: np.ndarray
    eta0: np.ndarray
    sse: np.ndarray
    method: str
    yy: np.ndarray
    y_centred: np.ndarray
    model: ModalForm = field(repr=False, compare=False)
    inputs: np.ndarray = field(repr=False, compare=False)

    @cached_property
    def y_hat(self) -> np.ndarray:
        """The model (``B``, ``D``, ``eta0``) simulated on the inputs."""
        if self.inputs is None:
            raise DataError("the record was streamed: its model output was not kept; simulate "
                            "the model on the data instead")
        start = self.eta0 if np.any(self.eta0) else None
        return simulate_modal(self.model, self.inputs, start)


def _check(u: np.ndarray, y: np.ndarray, modal: ModalForm) -> tuple[np.ndarray, np.ndarray]:
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    if y.ndim == 1:
        y = y[:, None]
    if u.shape[0] != y.shape[0]:
        raise DataError(f"input has {u.shape[0]} samples but output has {y.shape[0]}")
    if u.shape[1] != modal.r or y.shape[1] != modal.m:
        raise DataError(
            f"data have {u.shape[1]} input(s) and {y.shape[1]} output(s); "
            f"the model has {modal.r} and {modal.m}"
        )
    return u, y


#: ``method`` values of :func:`solve_input_matrix`
METHODS = ("auto", "moments", "qr")


def solve_input_matrix(
    modal: ModalForm,
    u: np.ndarray,
    y: np.ndarray,
    *,
    estimate_d: bool = False,
    estimate_x0: bool = False,
    method: str = "auto",
    stats=None,
) -> InputFit:
    """Least-squares modal input matrix for fixed ``Lambda`` and ``C_hat`` (eqs 30-38).

    Parameters
    ----------
    modal : ModalForm
        Supplies ``Lambda``, ``C_hat`` and (unless ``estimate_d``) ``D``; its ``B`` is ignored.
    u : ndarray, shape (K, r)
    y : ndarray, shape (K, m)
    estimate_d : bool
        Also fit the direct term ``D`` (the rig's is zero).
    estimate_x0 : bool
        Also fit the initial modal state (otherwise the model starts at rest).
    method : {"auto", "moments", "qr"}
        ``"moments"`` solves the normal equations from the record's statistics
        (:mod:`ident.moments`: no regressor is formed, no filter run); ``"qr"`` forms the
        regressors and factorises them by QR. ``"auto"`` (default) uses the statistics
        unless their Gram matrix is too ill-conditioned (:data:`MAX_GRAM_COND`), then QR;
        so does ``"moments"``.
    stats : Moments, optional
        :func:`ident.moments.moments` of ``(u, y)``, to share between several models on
        the same data (an order sweep); computed when needed and not given.

    Returns
    -------
    InputFit
    """
    return solve_input_matrices([modal], u, y, estimate_d=estimate_d, estimate_x0=estimate_x0,
                                method=method, stats=stats)[0]


def solve_input_matrices(
    modals,
    u: np.ndarray,
    y: np.ndarray,
    *,
    estimate_d: bool = False,
    estimate_x0: bool = False,
    method: str = "auto",
    stats=None,
) -> list[InputFit]:
    """:func:`solve_input_matrix` for several models on the same record, together.

    With the statistics, every model's sums come from one evaluation over the record
    (one pass for all their poles, :class:`_UnionSums`) instead of a pass per model:
    an order sweep pays the record's length once. Each result equals
    :func:`solve_input_matrix` of that model, to rounding.

    Parameters
    ----------
    modals : sequence of ModalForm
    u, y, estimate_d, estimate_x0, method, stats
        As for :func:`solve_input_matrix`.

    Returns
    -------
    list of InputFit
        In the order of ``modals``.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    modals = list(modals)
    if u is None or y is None:  # a record given by its statistics alone (streamed)
        if stats is None or method == "qr":
            raise ValueError("without u and y, solve_input_matrix needs stats (and no QR)")
        n_samples = stats.n_samples
    else:
        for modal in modals:
            u, y = _check(u, y, modal)
        n_samples = u.shape[0]
    plans = [_plan(modal, n_samples, estimate_d, estimate_x0) for modal in modals]
    solved: list = [None] * len(modals)
    if method != "qr" and modals:
        if stats is None:
            from .moments import moments

            stats = moments(u, y)
        union = _UnionSums([plan[0].rows for plan in plans], stats)
        d_fixed = [None if estimate_d else np.asarray(modal.D, dtype=float) for modal in modals]
        designs = [plan[0] for plan in plans]
        normal = union.normal_equations(designs, stats, d_fixed)
        for g, design in enumerate(designs):
            solved[g] = design.solve_moments(stats, d_fixed[g], normal[g])
    return [_finish(modal, plan, solved[g], u, y, estimate_d, estimate_x0, stats)
            for g, (modal, plan) in enumerate(zip(modals, plans, strict=True))]


def _plan(modal: ModalForm, n_samples: int, estimate_d: bool, estimate_x0: bool):
    """The design of one model's least-squares problem and where its parameters go."""
    design = _Design(modal.m, _Design.modal_table(modal.C))
    b_index, x_index, d_index = [], [], []
    lams = modal.lam.tolist()
    inputs = range(modal.r)
    for mode in modal.modes:
        i = mode.index[0]
        lam = lams[i]
        if negligible(lam, n_samples):
            b_index.append([None] * modal.r)
            x_index.append(None)
            continue
        add = design.modal_pair if len(mode.index) == 2 else design.modal_real
        b_index.append([add(("h", lam, s), i) for s in inputs])
        if estimate_x0:
            x_index.append(add(("g", lam, None), i))
    if estimate_d:
        by_input = [design.shared(("u", None, s), np.eye(modal.m)) for s in range(modal.r)]
        d_index = [[by_input[s][o] for s in range(modal.r)] for o in range(modal.m)]
    return design, b_index, x_index, d_index


def _finish(modal, plan, solved, u, y, estimate_d, estimate_x0, stats) -> InputFit:
    """The input fit from the solved parameters (or by QR when the statistics could not)."""
    design, b_index, x_index, d_index = plan
    d_fixed = None if estimate_d else np.asarray(modal.D, dtype=float)
    y_hat = None
    if solved is not None:
        theta, sse = solved
        used = "moments"
    elif u is None:
        raise DataError("the least-squares problem for B is too ill-conditioned to solve from "
                        "the record's statistics; fit the record in memory")
    else:
        target = y if d_fixed is None else y - u @ d_fixed.T
        theta, y_hat = design.solve(u, target)
        used = "qr"

    where = _mode_slots(modal)
    b = np.zeros((modal.n, modal.r), complex)
    for s in range(modal.r):
        _scatter(b[:, s], where, [row[s] for row in b_index], theta)
    eta0 = np.zeros(modal.n, complex)
    if estimate_x0:
        _scatter(eta0, where, x_index, theta)
    if estimate_d:
        d = np.array([[theta[j] for j in row] for row in d_index])
    else:
        d = np.array(modal.D, dtype=float)
    model = ModalForm(modal.lam, b, modal.C, d, modal.dt, modal.modes)
    if y_hat is not None:
        y_hat = y_hat + u @ d.T if not estimate_d else y_hat
        sse = np.sum((y - y_hat) ** 2, axis=0)
    if stats is not None:
        yy, centred = stats.yy, stats.y_centred
    else:
        yy, centred = np.sum(y * y, axis=0), np.sum((y - y.mean(axis=0)) ** 2, axis=0)
    out = InputFit(b, d, eta0, sse, used, yy, centred, model, u)
    if y_hat is not None:
        out.__dict__["y_hat"] = y_hat  # the QR path has it already
    return out


def solve_initial_state(modal: ModalForm, u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray,
                                                                                 np.ndarray]:
    """Least-squares initial modal state for a fixed model (its B, C and D kept).

    The model's output from rest is subtracted and the remainder fitted by the free
    responses ``C_hat_i lambda_i^k eta_i(0)``, in real parameters (a pair's initial
    state as real and imaginary parts), so the state stays that of a real model.

    Parameters
    ----------
    modal : ModalForm
    u : ndarray, shape (K, r)
    y : ndarray, shape (K, m)

    Returns
    -------
    eta0 : ndarray, shape (n,), complex
        Conjugate entries for pairs; zero for modes growing too fast to fit.
    y_hat : ndarray, shape (K, m)
        The model's output from ``eta0``.
    """
    u, y = _check(u, y, modal)
    forced = simulate_modal(modal, u)
    keep = [mode for mode in modal.modes if not negligible(mode.lam, u.shape[0])]
    design = _Design(modal.m)
    index = {}
    for mode in keep:
        i = mode.index[0]
        add = design.pair if mode.is_pair else design.real
        index[mode.label] = add(("g", complex(modal.lam[i]), None), modal.C[:, i])
    theta, free = design.solve(u, y - forced)
    eta0 = np.zeros(modal.n, complex)
    for mode in keep:
        j = index[mode.label]
        _put(eta0, mode, complex(theta[j], theta[j + 1]) if mode.is_pair else complex(theta[j]))
    return eta0, forced + free


def _mode_slots(modal: ModalForm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every mode's first and last modal state, and whether it is a pair."""
    first = np.array([mode.index[0] for mode in modal.modes], dtype=int)
    last = np.array([mode.index[-1] for mode in modal.modes], dtype=int)
    return first, last, last != first


def _scatter(vec: np.ndarray, where, index: list, theta: np.ndarray) -> None:
    """Put every mode's parameter into ``vec`` (a pair: ``theta[j] + i theta[j + 1]`` and
    its conjugate; a real mode ``theta[j]``; ``None``: zero)."""
    first, last, pair = where
    j = np.array([-1 if x is None else x for x in index], dtype=int)
    used = j >= 0
    if not used.any():
        return
    vec.real[first[used]] = theta[j[used]]
    both = used & pair
    im = theta[j[both] + 1]
    vec.real[last[both]] = theta[j[both]]
    vec.imag[first[both]] = im
    vec.imag[last[both]] = -im


def _put(vec: np.ndarray, mode, value: complex) -> None:
    vec[mode.index[0]] = value
    if mode.is_pair:
        vec[mode.index[1]] = np.conj(value)


def solve_output_matrix(modal: ModalForm, u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray,
                                                                                np.ndarray]:
    """Least-squares modal output matrix for fixed ``Lambda`` and ``B_hat`` (eq 39).

    Returns
    -------
    C : ndarray, shape (m, n), complex
        ``C_hat`` with conjugate columns for pairs.
    y_hat : ndarray, shape (K, m)
        The updated model's output on the data.
    """
    u, y = _check(u, y, modal)
    rows, where = [], []
    for mode in modal.modes:
        i = mode.index[0]
        if negligible(modal.lam[i], u.shape[0]):
            where.append(None)
            continue
        if mode.is_pair:
            eta = first_order(modal.lam[i], u @ modal.B[i])
            # 2 Re(c eta) = Re(c) (2 Re eta) + Im(c) (-2 Im eta)
            rows += [2.0 * eta.real, -2.0 * eta.imag]
        else:
            rows.append(first_order(modal.lam[i].real, u @ modal.B[i].real))
        where.append(len(rows) - mode.size)
    basis = np.array(rows).reshape(len(rows), u.shape[0])
    target = y - u @ modal.D.T
    r11, r12 = qr_project(basis, target)
    theta = _lstsq(r11, r12)  # (params, m): one LS problem with m right-hand sides
    c = np.zeros((modal.m, modal.n), complex)
    for t, mode in zip(where, modal.modes, strict=True):
        if t is None:
            continue
        if mode.is_pair:
            i, j = mode.index
            c[:, i] = theta[t] + 1j * theta[t + 1]
            c[:, j] = np.conj(c[:, i])
        else:
            c[:, mode.index[0]] = theta[t]
    y_hat = basis.T @ theta + u @ modal.D.T
    return c, y_hat
