"""Modal form of a discrete state-space model (paper eqs 19-21), labels, frequency, damping.

The eigendecomposition ``A_bar = Psi Lambda Psi^-1`` (19) gives modal states
``eta = Psi^-1 z`` (20) and the modal model (21)

    eta(k+1) = Lambda eta(k) + B_hat u(k),    y(k) = C_hat eta(k) + D u(k),

with ``B_hat = Psi^-1 B_bar`` and ``C_hat = C_bar Psi`` (the paper prints
``C_bar Psi^-1``, a typo: ``y = C_bar z = C_bar Psi eta``).

Ordering and labels follow the paper (Tables 5, 7, 9): complex pairs first, sorted
by natural frequency from high to low and labelled ``"1/2"``, ``"3/4"``, ...; then the
real modes, sorted by ``|lambda|`` from high to low and labelled ``"n1+1"``, ... . A
pair occupies two consecutive modal states, ``lambda`` (positive imaginary part) then
its conjugate, and its ``B_hat`` rows and ``C_hat`` columns are exact conjugates.

Natural frequency and damping come from ``lambda = exp((-zeta + j sqrt(1 - zeta^2))
2 pi f dt)`` (section 6), i.e. from ``s = log(lambda) / dt``: ``f = |s| / (2 pi)``,
``zeta = -Re(s) / |s|`` (negative for an unstable pair).
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

import numpy as np

from .errors import LabelError, ModelFileError

#: eigenvector condition number above which A is treated as not diagonalisable
MAX_EIGVEC_COND = 1e12


@dataclass(frozen=True)
class Mode:
    """One mode of a modal form: a complex pair or a real eigenvalue.

    Attributes
    ----------
    label : str
        ``"1/2"`` style for a pair, ``"13"`` style for a real mode.
    index : tuple of int
        The modal state(s) it occupies (two for a pair).
    lam : complex
        The eigenvalue (for a pair, the member with positive imaginary part).
    freq_hz, zeta : float or None
        Natural frequency and damping ratio; ``None`` for a real mode.
    """

    label: str
    index: tuple[int, ...]
    lam: complex
    freq_hz: float | None
    zeta: float | None

    @property
    def is_pair(self) -> bool:
        """True for a complex-conjugate pair."""
        return len(self.index) == 2

    @property
    def size(self) -> int:
        """Number of states (2 for a pair, 1 for a real mode)."""
        return len(self.index)

    @property
    def abs(self) -> float:
        """``|lambda|``."""
        return float(abs(self.lam))


def freq_damping(lam: complex, dt: float) -> tuple[float, float]:
    """Natural frequency (Hz) and damping ratio of a discrete eigenvalue (section 6).

    Parameters
    ----------
    lam : complex
        Discrete-time eigenvalue, ``lambda = exp(s dt)``.
    dt : float
        Sample period in seconds.

    Returns
    -------
    freq_hz, zeta : float
        ``f = |s| / 2 pi`` and ``zeta = -Re(s) / |s|`` with ``s = log(lambda) / dt``.

    Examples
    --------
    >>> f, z = 8.9, 0.02
    >>> lam = np.exp((-z + 1j * np.sqrt(1 - z * z)) * 2 * np.pi * f / 300)
    >>> [round(v, 6) for v in freq_damping(lam, 1 / 300)]
    [8.9, 0.02]
    """
    lam = complex(lam)
    s = (cmath.log(lam) if lam != 0 else np.log(lam)) / dt
    wn = abs(s)
    if wn == 0.0:
        return 0.0, 1.0
    return float(wn / (2 * np.pi)), float(-s.real / wn)


def mode_slots(lam: np.ndarray) -> list[tuple[int, ...]]:
    """Group the states of a modal-ordered eigenvalue vector into pairs and reals."""
    slots: list[tuple[int, ...]] = []
    i = 0
    while i < len(lam):
        if lam[i].imag > 0:
            if i + 1 >= len(lam) or lam[i + 1] != np.conj(lam[i]):
                raise ValueError(f"modal state {i} is complex but not followed by its conjugate")
            slots.append((i, i + 1))
            i += 2
        elif lam[i].imag == 0:
            slots.append((i,))
            i += 1
        else:
            raise ValueError(f"modal state {i} has a negative imaginary part out of pair order")
    return slots


@dataclass(frozen=True)
class ModalForm:
    """A model in modal co-ordinates (21): diagonal ``Lambda``, ``B_hat``, ``C_hat``, ``D``.

    Attributes
    ----------
    lam : ndarray, shape (n,), complex
        Diagonal of ``Lambda`` in paper order (pairs as ``lambda, conj(lambda)``).
    B : ndarray, shape (n, r), complex
        ``B_hat``; the second row of a pair is the conjugate of the first (31).
    C : ndarray, shape (m, n), complex
        ``C_hat``; the second column of a pair is the conjugate of the first.
    D : ndarray, shape (m, r)
        Direct feed-through (real).
    dt : float
        Sample period in seconds.
    modes : tuple of Mode
        The modes in order, with their labels.
    """

    lam: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    modes: tuple[Mode, ...]

    @property
    def n(self) -> int:
        """Model order."""
        return int(self.lam.shape[0])

    @property
    def m(self) -> int:
        """Number of outputs."""
        return int(self.C.shape[0])

    @property
    def r(self) -> int:
        """Number of inputs."""
        return int(self.B.shape[1])

    @property
    def labels(self) -> list[str]:
        """Mode labels in order."""
        return [mode.label for mode in self.modes]

    @property
    def n_real(self) -> int:
        """Number of real eigenvalues."""
        return sum(1 for mode in self.modes if not mode.is_pair)

    @property
    def stable(self) -> bool:
        """True when every ``|lambda| < 1``."""
        return bool(np.all(np.abs(self.lam) < 1.0))

    def unstable_modes(self) -> list[Mode]:
        """The modes with ``|lambda| >= 1``."""
        return [mode for mode in self.modes if mode.abs >= 1.0]

    def mode(self, label: str) -> Mode:
        """The mode with this label; :class:`LabelError` listing the valid ones otherwise."""
        for mode in self.modes:
            if mode.label == label:
                return mode
        raise LabelError(
            f"no mode labelled {label!r}; the model's modes are {', '.join(self.labels)}"
        )

    def scale_outputs(self, scales: np.ndarray) -> ModalForm:
        """The same model with output ``i`` multiplied by ``scales[i]`` (rows of C and D)."""
        s = np.asarray(scales, dtype=float).reshape(-1, 1)
        return ModalForm(self.lam, self.B, self.C * s, self.D * s, self.dt, self.modes)

    def real_state(self, eta: np.ndarray) -> np.ndarray:
        """A modal state in the co-ordinates of :meth:`to_real` (``x1, x2 = Re, Im eta``)."""
        x = np.zeros(self.n)
        for mode in self.modes:
            i = mode.index[0]
            x[i] = eta[i].real
            if mode.is_pair:
                x[mode.index[1]] = eta[i].imag
        return x

    def to_real(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """A real block-diagonal realisation ``(A, B, C, D)`` of this modal form.

        A pair ``lambda = a + j b`` with modal state ``eta = x1 + j x2`` becomes the
        block ``[[a, -b], [b, a]]`` with input rows ``[Re b_hat; Im b_hat]`` and output
        columns ``[2 Re c_hat, -2 Im c_hat]`` (the pair contributes ``2 Re(c_hat eta)``).
        """
        n = self.n
        a = np.zeros((n, n))
        first, second, reals = _pair_index(self.modes)
        lam = np.asarray(self.lam)
        bm, cm = np.asarray(self.B), np.asarray(self.C)
        n_pair = 2 * len(first)
        if first == list(range(0, n_pair, 2)) and reals == list(range(n_pair, n)):
            # the paper's order (pairs first, then the real modes): strided views, no gather
            lp, lr = lam[0:n_pair:2], lam[n_pair:]
            flat = a.reshape(-1)
            diag, upper, lower = flat[:: n + 1], flat[1 :: n + 1], flat[n :: n + 1]
            diag[0:n_pair:2] = diag[1:n_pair:2] = lp.real
            diag[n_pair:] = lr.real
            upper[0:n_pair:2], lower[0:n_pair:2] = -lp.imag, lp.imag
            b = np.empty((n, self.r))
            b[0:n_pair:2], b[1:n_pair:2] = bm[0:n_pair:2].real, bm[0:n_pair:2].imag
            b[n_pair:] = bm[n_pair:].real
            c = np.empty((self.m, n))
            pairs_c = cm[:, 0:n_pair:2]
            c[:, 0:n_pair:2], c[:, 1:n_pair:2] = 2 * pairs_c.real, -2 * pairs_c.imag
            c[:, n_pair:] = cm[:, n_pair:].real
            return a, b, c, np.array(self.D, dtype=float)
        a[first, first] = a[second, second] = lam[first].real
        a[first, second], a[second, first] = -lam[first].imag, lam[first].imag
        a[reals, reals] = lam[reals].real
        b = np.zeros((n, self.r))
        b[first], b[second], b[reals] = bm[first].real, bm[first].imag, bm[reals].real
        c = np.zeros((self.m, n))
        c[:, first], c[:, second] = 2 * cm[:, first].real, -2 * cm[:, first].imag
        c[:, reals] = cm[:, reals].real
        return a, b, c, np.array(self.D, dtype=float)


def _mode(label: str, index: tuple[int, ...], lam: complex, freq_hz, zeta) -> Mode:
    """A :class:`Mode` without the frozen dataclass's per-field ``__setattr__`` (the modal
    form of every order builds a dozen; the fields are as :class:`Mode` would set them)."""
    mode = object.__new__(Mode)
    mode.__dict__.update(label=label, index=index, lam=lam, freq_hz=freq_hz, zeta=zeta)
    return mode


def _singular_values(x: np.ndarray) -> np.ndarray:
    """Singular values of a real or complex matrix, descending (LAPACK ``dgesdd`` or
    ``zgesdd`` directly)."""
    from scipy.linalg import lapack

    gesdd = lapack.zgesdd if np.iscomplexobj(x) else lapack.dgesdd
    _, s, _, info = gesdd(x, compute_uv=0)
    if info != 0:
        return np.linalg.svd(x, compute_uv=False)
    return s


def _eig(a: np.ndarray) -> tuple[np.ndarray, bool, np.ndarray]:
    """Eigenvalues of a real square ``a`` and its right eigenvectors.

    Returns ``(w, packed, vectors)``: with ``packed`` the vectors are LAPACK's real
    packing (a pair ``w[j], w[j + 1] = conj`` has vectors ``v[:, j] +- i v[:, j + 1]``),
    which saves forming complex vectors that are then reordered; otherwise complex.
    """
    from scipy.linalg import lapack

    if not np.isfinite(a).all():
        np.linalg.eig(a)  # raises numpy's LinAlgError
    wr, wi, _, vr, info = lapack.dgeev(a, compute_vl=0)
    w = wr + 1j * wi
    if info == 0 and np.isfinite(w).all():
        return w, True, vr
    w, v = np.linalg.eig(a)  # the same LAPACK routine: raises as numpy does
    return np.asarray(w, dtype=complex), False, np.asarray(v, dtype=complex)


def eigen_modal(a: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, tuple[Mode, ...]]:
    """Eigenvalues and eigenvectors of a real ``A`` in paper order, and the labelled modes.

    Returns
    -------
    lam : ndarray, shape (n,), complex
    psi : ndarray, shape (n, n), complex
        ``A = Psi diag(lam) Psi^-1``; pair columns are exact conjugates.
    modes : tuple of Mode

    Raises
    ------
    ModelFileError
        When ``A`` is not diagonalisable (eigenvector condition number above 1e12).
    """
    return _eigen(a, dt)[:3]


def _eigen(a: np.ndarray, dt: float):
    """:func:`eigen_modal` and the real vectors behind ``Psi``: ``(lam, psi, modes,
    packed)``, ``packed`` the real matrix ``V`` in paper order with ``Psi[:, 2k], Psi[:, 2k
    + 1] = V[:, 2k] +- i V[:, 2k + 1]`` for the ``k``-th pair and the real modes' columns
    as they are (or None)."""
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    if n == 0:
        return np.zeros(0, complex), np.zeros((0, 0), complex), (), None
    w, pairs, vectors = _eig(a)
    # small n: plain Python lists beat a dozen tiny array operations
    wl = w.tolist()
    upper, flat = [], []
    for j, z in enumerate(wl):
        if z.imag > 0:
            upper.append(j)
        elif z.imag == 0:
            flat.append(j)
    if 2 * len(upper) + len(flat) != n:
        raise ModelFileError("the eigenvalues of A do not come in conjugate pairs; is A real?")
    two_pi = 2 * math.pi
    fd = {}
    for j in upper:
        s_ = cmath.log(wl[j]) / dt
        wn = abs(s_)
        fd[j] = (wn / two_pi, -s_.real / wn, -abs(wl[j]))
    # pairs by falling frequency, then falling |lambda|; real modes by falling |lambda|
    pos = sorted(upper, key=lambda j: (-fd[j][0], fd[j][2]))
    real = sorted(flat, key=lambda j: -abs(wl[j].real))
    n_pair = 2 * len(pos)
    # the columns in paper order: (j, j + 1) for every pair, then the real modes
    perm = [i for j in pos for i in (j, j + 1)] + real
    lam = w[perm]
    if pairs:  # LAPACK's packing: a pair's vector is column j + i column j + 1
        cols = vectors[:, perm]
        psi = cols.astype(complex)
        psi.imag[:, 0:n_pair:2] = cols[:, 1:n_pair:2]
        psi[:, 1:n_pair:2] = np.conj(psi[:, 0:n_pair:2])
    else:  # LAPACK's own eigenvalues come as exact conjugates; numpy's are made so
        lam[1:n_pair:2] = np.conj(lam[0:n_pair:2])
        lam[n_pair:] = lam[n_pair:].real
        psi = np.empty((n, n), complex)
        ip, ir = np.array(pos, dtype=int), np.array(real, dtype=int)
        psi[:, 0:n_pair:2], psi[:, 1:n_pair:2] = vectors[:, ip], np.conj(vectors[:, ip])
        psi[:, n_pair:] = vectors[:, ir].real
    modes = [_mode(f"{k + 1}/{k + 2}", (k, k + 1), wl[j], fd[j][0], fd[j][1])
             for k, j in zip(range(0, n_pair, 2), pos, strict=True)]
    modes += [_mode(f"{k + 1}", (k,), complex(wl[j].real), None, None)
              for k, j in zip(range(n_pair, n), real, strict=True)]
    if pairs:
        # a pair's columns are [v_j, v_j+1] [[1, 1], [i, -i]], and that 2 x 2 factor is sqrt 2
        # times a unitary one: Psi has the singular values of the real vectors with the
        # pairs' columns scaled by sqrt 2 (a real SVD, half the work of a complex one)
        scale = np.ones(n)
        scale[:n_pair] = math.sqrt(2.0)
        sv = _singular_values(cols * scale)
    else:
        sv = _singular_values(psi)  # the 2-norm condition number
    cond = sv[0] / sv[-1] if sv[-1] > 0 else np.inf
    if not np.isfinite(cond) or cond > MAX_EIGVEC_COND:
        raise ModelFileError(
            f"A is not diagonalisable (eigenvector condition number {cond:.3g}), "
            "so it has no modal form"
        )
    return lam, psi, tuple(modes), (cols if pairs else None)


def _conjugate_pairs(x: np.ndarray, modes: tuple[Mode, ...], axis: int,
                     where: tuple | None = None) -> np.ndarray:
    """Make pair members exact conjugates and real modes exactly real (along ``axis``).

    ``where`` is :func:`_pair_index` of ``modes`` when the caller has it."""
    x = np.array(x, dtype=complex)
    first, second, reals = where if where is not None else _pair_index(modes)
    if axis == 0:
        x[second] = np.conj(x[first])
        x[reals] = x[reals].real
    else:
        view = np.moveaxis(x, axis, 0)
        view[second] = np.conj(view[first])
        view[reals] = view[reals].real
    return x


def _pair_index(modes: tuple[Mode, ...]) -> tuple[list[int], list[int], list[int]]:
    """The first and second members of every pair, and the real modes' indices."""
    first, second, reals = [], [], []
    for mode in modes:
        if len(mode.index) == 2:
            first.append(mode.index[0])
            second.append(mode.index[1])
        else:
            reals.append(mode.index[0])
    return first, second, reals


def modal_decomposition(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray | None, dt: float
) -> tuple[ModalForm, np.ndarray]:
    """:func:`modal_form` plus the eigenvector matrix ``Psi`` (19), so ``z = Psi eta`` (20)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c = np.asarray(c, dtype=float)
    d = np.zeros((c.shape[0], b.shape[1])) if d is None else np.asarray(d, dtype=float)
    lam, psi, modes, packed = _eigen(a, dt)
    n_pair = 2 * sum(1 for mode in modes if len(mode.index) == 2)
    where = (list(range(0, n_pair, 2)), list(range(1, n_pair, 2)),  # paper order
             list(range(n_pair, lam.shape[0])))
    if np.any(b):
        b_hat = _conjugate_pairs(np.linalg.solve(psi, b), modes, axis=0, where=where)
    else:  # no input yet (ORSE solves B_hat afterwards): nothing to transform
        b_hat = np.zeros(b.shape, complex)
    if packed is not None:  # C Psi from the real vectors: one real product
        cv = c @ packed
        c_hat = cv.astype(complex)
        c_hat.real[:, 1:n_pair:2] = cv[:, 0:n_pair:2]
        c_hat.imag[:, 0:n_pair:2] = cv[:, 1:n_pair:2]
        c_hat.imag[:, 1:n_pair:2] = -cv[:, 1:n_pair:2]
    else:
        c_hat = _conjugate_pairs((c @ psi).T, modes, axis=0, where=where).T
    return ModalForm(lam, b_hat, c_hat, d, float(dt), modes), psi


def modal_form(
    a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray | None, dt: float
) -> ModalForm:
    """Transform a real state-space model to modal co-ordinates (eqs 19-21).

    Parameters
    ----------
    a, b, c, d : ndarray
        ``A_bar`` (n, n), ``B_bar`` (n, r), ``C_bar`` (m, n), ``D`` (m, r) or None for zero.
    dt : float
        Sample period in seconds.

    Returns
    -------
    ModalForm
        With ``B_hat = Psi^-1 B_bar`` and ``C_hat = C_bar Psi`` (the paper's eq 21 with its
        typo fixed), modes ordered and labelled as in the paper.

    Raises
    ------
    ModelFileError
        When ``A`` is not diagonalisable.

    Examples
    --------
    >>> lam = 0.95 * np.exp(1j * 0.2)
    >>> a = np.array([[lam.real, -lam.imag, 0], [lam.imag, lam.real, 0], [0, 0, 0.5]])
    >>> mf = modal_form(a, np.ones((3, 1)), np.ones((1, 3)), None, 1 / 300)
    >>> mf.labels
    ['1/2', '3']
    """
    return modal_decomposition(a, b, c, d, dt)[0]


def relabel(modal: ModalForm) -> ModalForm:
    """Re-derive paper-order labels for a modal form (e.g. after reduction)."""
    a, b, c, d = modal.to_real()
    return modal_form(a, b, c, d, modal.dt)
