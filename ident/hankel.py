"""Hankel-matrix products of ORSE (paper eqs 10, 11) without forming the Hankel matrices.

ORSE needs only the three products ``Y Y^T``, ``Y U^T`` and ``U U^T`` of the block
Hankel matrices (10) and (11). Block ``(i, j)`` of ``Y Y^T`` is a lagged sum

    sum_{k=i}^{i+d-1} y(k) y(k + j - i)^T,

which is the lag-``l`` sum over the whole record, ``G(l) = sum_k y(k) y(k+l)^T``,
minus a short head (``k < i``) and a short tail (the last ``q - 1 - j`` terms). So
the products cost one pass over the data for the ``q`` lag sums plus ``O(q^2)``
edge corrections, instead of the ``O(q^2 m^2 d)`` work (and ``q m d`` memory) of
the explicit matrices: an hour at 300 Hz with ``q = 100`` would need a 400 x
1,080,000 matrix per signal.

The lag sums are computed one of two ways (:func:`lag_method` picks the cheaper):

- dense matrix products per chunk: with the signal cut into blocks of ``L = q / s``
  samples (:data:`LAG_SPLIT`) and ``X`` holding one block per row, ``X^T [X, X_next,
  ..., X_(s)]`` contains every product ``z(k) z(k + l)^T`` with ``l < q``, and the lag
  sums are its diagonal sums. This keeps BLAS busy with large matrix products rather
  than ``q`` thin ones, at ``O(K q p^2)``;
- block cross-spectra (:class:`SpectralLagSums`): each block's transform against that
  of itself and the next block, summed over the record in the frequency domain, one
  inverse transform at the end; ``O(K p log q + K p^2)``, so long records with many
  lags (``q = 100``, five signals: 2.5 x faster) take this way.

Both give the exact sums of the finite record (no wrap-around), equal to rounding.

:func:`hankel_products_direct` forms the matrices explicitly; it exists so tests can
check the fast products against it on small data.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .errors import ResourceError

#: samples processed per chunk by :func:`lag_sums` (bounds the temporary copies)
CHUNK_SAMPLES = 1 << 17
#: :func:`lag_sums` cuts the signal into blocks of ``q / LAG_SPLIT`` samples: each block
#: against itself and the next ``LAG_SPLIT`` blocks holds every lag below ``q``. 2 forms
#: ``1 + 1/SPLIT`` times the products needed instead of 2 times (about 1.3x faster than
#: 1); larger splits make the blocks too small for BLAS to gain more. The sums' order
#: differs between splits only in rounding (the diagram's computational poles on exact
#: data are rounding: the docstring example of
#: :func:`ident.stability_diagram.stabilization` keeps its one physical pole with 2)
LAG_SPLIT = 2


@dataclass(frozen=True)
class HankelProducts:
    """The products of the block Hankel matrices (10) and (11).

    Attributes
    ----------
    YY : ndarray, shape (q m, q m)
        ``Y Y^T``.
    YU : ndarray, shape (q m, q r)
        ``Y U^T``.
    UU : ndarray, shape (q r, q r)
        ``U U^T``.
    block_rows : int
        ``q``.
    columns : int
        ``d = K - q + 1``.
    """

    YY: np.ndarray
    YU: np.ndarray
    UU: np.ndarray
    block_rows: int
    columns: int


def lag_sums(z: np.ndarray | Sequence[np.ndarray], max_lag: int, method: str | None = None
             ) -> np.ndarray:
    """Lagged sums ``G(l) = sum_{k=0}^{K-1-l} z(k) z(k+l)^T`` for ``l < max_lag``.

    Parameters
    ----------
    z : ndarray, shape (K, p), or a sequence of arrays (K, p_i)
        Signals, one column per channel; a sequence is taken side by side (``(y, u)``
        for ``[y, u]``, without the copy when the FFT method is used).
    max_lag : int
        Number of lags (``q`` for Hankel matrices of ``q`` block rows).
    method : {None, "gemm", "fft"}
        ``"gemm"``: dense products of blocks (:func:`_lag_sums_gemm`, ``O(K q p^2)``);
        ``"fft"``: cross-spectra of blocks (:class:`SpectralLagSums`, ``O(K p log q +
        K p^2)``); None picks the cheaper by :func:`lag_method`. Both are exact sums of
        the finite record and agree to rounding.

    Returns
    -------
    ndarray, shape (max_lag, p, p)
        ``G[l, a, b] = sum_k z[k, a] z[k + l, b]``.

    Examples
    --------
    >>> z = np.arange(6.0).reshape(3, 2)
    >>> g = lag_sums(z, 2)
    >>> bool(np.allclose(g[1], z[:2].T @ z[1:]))
    True
    """
    if isinstance(z, np.ndarray):
        z = np.asarray(z, dtype=float)
        n_samples, p = z.shape
    else:
        z = [np.asarray(part, dtype=float) for part in z]
        if len({part.shape[0] for part in z}) != 1 or any(part.ndim != 2 for part in z):
            raise ValueError("the signals must be 2-D arrays of one length")
        n_samples, p = z[0].shape[0], sum(part.shape[1] for part in z)
    q = int(max_lag)
    if q < 1:
        raise ValueError(f"max_lag must be at least 1, got {max_lag}")
    check_memory(q, p)
    if method is None:
        method = lag_method(n_samples, q, p)
    if method == "gemm":
        return _lag_sums_gemm(z if isinstance(z, np.ndarray) else np.hstack(z), q)
    if method != "fft":
        raise ValueError(f"method must be 'gemm' or 'fft', got {method!r}")
    acc = SpectralLagSums(q, p)
    acc.add(z, final=True)
    return acc.lags()


#: :func:`lag_method` picks the FFT method when ``q p^2 > FFT_PER_SIGNAL p +
#: FFT_FIXED``: the dense products cost ``(1 + 1/LAG_SPLIT) q p^2`` multiply-adds per
#: sample, the FFT method about ``p (4 log2 N + 4 p)`` flops and more time per flop
#: (small products per frequency); the constants are the crossover measured on the
#: project's 2-core machine (one thread, K = 1e5 and 3e5: about q = 50 for p = 5, 25
#: for p = 9, 175 for p = 2)
FFT_PER_SIGNAL = 175
FFT_FIXED = 350
#: below this many samples the dense products are kept whatever ``q``: both methods take
#: well under a millisecond there, and the dense rounding is that of the explicit products
FFT_MIN_SAMPLES = 1 << 10


def lag_method(n_samples: int, max_lag: int, signals: int) -> str:
    """``"fft"`` or ``"gemm"``: the cheaper method of :func:`lag_sums` for this size.

    Examples
    --------
    >>> lag_method(300_000, 100, 5), lag_method(300_000, 100, 2), lag_method(500, 100, 5)
    ('fft', 'gemm', 'gemm')
    """
    k, q, p = int(n_samples), int(max_lag), int(signals)
    if k < FFT_MIN_SAMPLES:
        return "gemm"
    return "fft" if q * p * p > FFT_PER_SIGNAL * p + FFT_FIXED else "gemm"


#: the FFT method's blocks have at least this many samples (shorter ones make many small
#: transforms for no saving: its cost per sample hardly depends on the block)
FFT_MIN_BLOCK = 128
#: samples whose spectra the FFT method holds at once (two complex arrays of about
#: ``FFT_CHUNK_SAMPLES p`` values: 2.5 MiB for 5 signals; 8k-16k measured fastest, larger
#: chunks fall out of the cache)
FFT_CHUNK_SAMPLES = 1 << 14


def fft_block(max_lag: int) -> int:
    """Samples per block of the FFT method: at least ``q - 1``, a fast transform length."""
    import scipy.fft

    return int(scipy.fft.next_fast_len(max(int(max_lag) - 1, FFT_MIN_BLOCK)))


class SpectralLagSums:
    """Lag sums accumulated as cross-spectra of blocks (the FFT method of :func:`lag_sums`).

    The record is cut into blocks of ``L >= q - 1`` samples (:func:`fft_block`). With
    ``X_b`` the ``N = 2 L``-point transform of block ``b`` zero-padded and ``Y_b`` that of
    blocks ``b`` and ``b + 1`` together, ``conj(X_b) Y_b`` is the transform of the
    circular correlation of the two, which for lags ``0 .. L`` (the padding keeps them
    from wrapping) is ``sum_k z_b(k) z(k + l)^T`` over the block's ``k``: every term of
    ``G(l)`` whose first sample is in block ``b``. Summing ``S(f) = sum_b X_b(f)^H
    Y_b(f)`` over the blocks and one inverse transform at the end gives ``G(l)``; as the
    second block starts ``L`` samples (half the transform) later, ``Y_b = X_b + (-1)^f
    X_(b+1)``: one transform per block. Zeros after the record's last sample make the
    sums those of the finite record.

    Parameters
    ----------
    max_lag : int
        ``q``.
    signals : int
        ``p``.
    """

    def __init__(self, max_lag: int, signals: int) -> None:
        self.q = int(max_lag)
        self.p = int(signals)
        self.block = fft_block(self.q)
        # acc[0, f] = sum_b W_b(f)^T W_b(f) and acc[1, f] = sum_b W_b(f)^T W_(b+1)(f), W_b
        # the real view (re, im per channel) of X_b(f): Y_b's two terms, summed apart (two
        # products cost less than forming Y_b), shape (2, L + 1, 2 p, 2 p)
        self.acc = np.zeros((2, self.block + 1, 2 * self.p, 2 * self.p))
        self._spectra: np.ndarray | None = None
        self._product: np.ndarray | None = None

    def add(self, x: np.ndarray | Sequence[np.ndarray], final: bool = False):
        """Add the blocks of ``x`` (shape (n, p)) whose following block is there too.

        ``x`` may be a sequence of arrays (n, p_i) taken side by side. With ``final``,
        ``x`` ends the record: every block is added, zeros after it. Returns the samples
        not added (views of ``x``, a sequence for a sequence): a streamed record puts them
        before its next piece.
        """
        span, p = self.block, self.p
        parts = [x] if isinstance(x, np.ndarray) else list(x)
        n = parts[0].shape[0]
        n_blocks = -(-n // span) if final else max(n // span - 1, 0)
        per_chunk = max(1, FFT_CHUNK_SAMPLES // span)
        buffer = None
        for b0 in range(0, n_blocks, per_chunk):
            b1 = min(n_blocks, b0 + per_chunk)
            start, stop = b0 * span, (b1 + 1) * span
            if stop <= n:  # these blocks and the next one: views
                self.add_blocks([part[start:stop].reshape(b1 + 1 - b0, span, part.shape[1])
                                 for part in parts])
                continue
            # the record's end, zeros after it: a copy
            if buffer is None or buffer.shape[0] != stop - start:
                buffer = np.empty((stop - start, p))
            rows = min(n, stop) - start
            col = 0
            for part in parts:
                buffer[:rows, col:col + part.shape[1]] = part[start:start + rows]
                col += part.shape[1]
            buffer[rows:] = 0.0
            self.add_blocks(buffer.reshape(b1 + 1 - b0, span, p))
        done = n if final else n_blocks * span
        rest = [part[done:] for part in parts]
        return rest[0] if isinstance(x, np.ndarray) else rest

    def add_blocks(self, blocks: np.ndarray | Sequence[np.ndarray]) -> None:
        """Add the terms of every block of ``blocks`` but the last, which only follows.

        ``blocks`` has shape ``(c + 1, L, p)``: ``c`` consecutive blocks and the one
        after them (zeros after the record's end); or it is a sequence of such arrays
        ``(c + 1, L, p_i)``, the signals side by side.
        """
        parts = [blocks] if isinstance(blocks, np.ndarray) else list(blocks)
        c = parts[0].shape[0] - 1
        if c < 1:
            return
        size = 2 * self.block
        shape = (self.block + 1, c + 1, self.p)
        if self._spectra is None or self._spectra.shape != shape:
            # kept between calls: fresh large arrays per chunk cost page faults
            self._spectra = np.empty(shape, dtype=complex)
            self._product = np.empty(self.acc.shape[1:])
        # spectra[f, b] = X_b(f): frequency-major, so each frequency's blocks are one
        # contiguous matrix for the products
        spectra = self._spectra
        col = 0
        for part in parts:
            width = part.shape[2]
            _rfft(part.transpose(1, 0, 2), size, spectra[:, :, col:col + width])
            col += width
        real = spectra.view(float)  # (L + 1, c + 1, 2 p)
        first = real[:, :-1].transpose(0, 2, 1)
        for i, later in enumerate((real[:, :-1], real[:, 1:])):
            np.matmul(first, later, out=self._product)
            self.acc[i] += self._product

    def lags(self) -> np.ndarray:
        """``G(l)``, shape (q, p, p), of the blocks added so far."""
        import scipy.fft

        acc = self.acc[0].copy()  # Y_b = X_b + (-1)^f X_(b+1)
        acc[0::2] += self.acc[1, 0::2]
        acc[1::2] -= self.acc[1, 1::2]
        cross = (acc[:, 0::2, 0::2] + acc[:, 1::2, 1::2]) + 1j * (
            acc[:, 0::2, 1::2] - acc[:, 1::2, 0::2])
        g = scipy.fft.irfft(cross, n=2 * self.block, axis=0)
        return np.ascontiguousarray(g[: self.q])


def _rfft(x: np.ndarray, size: int, out: np.ndarray) -> None:
    """``out[...] = rfft(x, size, axis=0)``, in place where numpy can (numpy >= 2)."""
    try:
        np.fft.rfft(x, n=size, axis=0, out=out)
    except TypeError:  # numpy < 2: no out
        import scipy.fft

        out[...] = scipy.fft.rfft(x, n=size, axis=0)


def _lag_sums_gemm(z: np.ndarray, q: int) -> np.ndarray:
    """:func:`lag_sums` by dense products of blocks (see the module's notes)."""
    n_samples, p = z.shape
    # blocks of L = q / SPLIT samples; block b against blocks b .. b + SPLIT covers lags < q
    span = -(-q // LAG_SPLIT)
    win = LAG_SPLIT + 1
    n_blocks = -(-n_samples // span)
    per_chunk = max(1, CHUNK_SAMPLES // span)
    # acc[t, a, s, b] = sum over blocks of z(block + t)_a z(block + s)_b, s < win L
    acc = np.zeros((span * p, win * span * p))
    width = span * p
    for b0 in range(0, n_blocks, per_chunk):
        b1 = min(n_blocks, b0 + per_chunk)
        nb = b1 - b0
        piece = np.zeros(((nb + LAG_SPLIT) * span, p))  # this chunk's blocks and the next ones
        stop = min(n_samples, (b1 + LAG_SPLIT) * span)
        piece[: stop - b0 * span] = z[b0 * span : stop]
        blocks = piece.reshape(nb + LAG_SPLIT, width)
        head = blocks[:nb].T
        for i in range(win):
            acc[:, i * width : (i + 1) * width] += head @ blocks[i : i + nb]
    return _block_lags(acc, span, p, win, q)


def _block_lags(acc: np.ndarray, span: int, p: int, win: int, q: int) -> np.ndarray:
    """``G(l)`` for ``l < q``, shape (q, p, p), from the blocks' product accumulator
    ``acc`` (``(span p) x (win span p)``: block ``b`` against blocks ``b .. b + win - 1``)."""
    acc = np.ascontiguousarray(acc.reshape(span, p, win * span, p).transpose(1, 3, 0, 2))
    # G(l)[a, b] = sum_t acc[a, b, t, t + l]: a strided view walks those diagonals
    s0, s1, s2, s3 = acc.strides
    diagonals = np.lib.stride_tricks.as_strided(
        acc, shape=(p, p, q, span), strides=(s0, s1, s3, s2 + s3), writeable=False
    )
    return np.ascontiguousarray(diagonals.sum(axis=3).transpose(2, 0, 1))




def memory_needed(block_rows: int, signals: int) -> int:
    """Bytes the Hankel products of ``signals`` channels at ``block_rows`` hold at once.

    The lag sums' accumulator is ``(q p) x (2 q p)``, the assembled products
    ``(q p)^2`` and the three split blocks and their reduction about three more:
    six ``(q p)^2`` arrays of doubles in all.
    """
    side = int(block_rows) * int(signals)
    return 6 * 8 * side * side


def available_memory() -> int | None:
    """Bytes of memory available now (Linux ``MemAvailable``), or None when unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        import os

        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(block_rows: int, signals: int) -> None:
    """Refuse (:class:`ResourceError`) products that would not fit in the memory available."""
    need = memory_needed(block_rows, signals)
    if need < 1 << 28:  # below 256 MiB: not worth a look
        return
    have = available_memory()
    if have is not None and need > have:
        raise ResourceError(
            f"{block_rows} block rows of {signals} signals need about {need / 2**30:.1f} GiB "
            f"of memory for the Hankel products, more than the {have / 2**30:.1f} GiB "
            "available; use fewer outputs or block rows (a lower order)"
        )


def products_from_lags(lags: np.ndarray, z: np.ndarray, block_rows: int) -> np.ndarray:
    """Assemble the full Hankel product ``Z Z^T`` (block rows ``q``) from lag sums.

    Parameters
    ----------
    lags : ndarray, shape (L, p, p)
        :func:`lag_sums` of ``z`` with ``L >= block_rows``.
    z : ndarray, shape (K, p)
        The same signals (only the first and last ``2 q`` samples are read).
    block_rows : int
        ``q``.

    Returns
    -------
    ndarray, shape (q, p, q, p)
        Block ``[i, :, j, :]`` is ``M(i, j) = sum_{k=0}^{d-1} z(i + k) z(j + k)^T``,
        ``d = K - q + 1``.

    Notes
    -----
    The first block row is the lag sum less its tail, ``M(0, j) = G(j) - sum_{k=d}^{K-1-j}
    z(k) z(k+j)^T``; moving one block down a diagonal drops the first term and adds the
    next, ``M(i+1, j+1) = M(i, j) - z(i) z(j)^T + z(i+d) z(j+d)^T``.
    """
    q = int(block_rows)
    n_samples = z.shape[0]
    return products_from_edges(lags, z[: q - 1], z[n_samples - q + 1 :], n_samples, q)


def products_from_edges(lags: np.ndarray, head: np.ndarray, end: np.ndarray, n_samples: int,
                        block_rows: int) -> np.ndarray:
    """:func:`products_from_lags` from the record's first and last ``q - 1`` samples alone.

    ``head`` is ``z[:q-1]`` and ``end`` is ``z[K-q+1:]``: all a streamed record needs
    to keep besides its lag sums.
    """
    q = int(block_rows)
    p = head.shape[1]
    if lags.shape[0] < q:
        raise ValueError(f"need {q} lag sums, got {lags.shape[0]}")
    check_memory(q, p)
    full = np.empty((q, p, q, p))
    for j in range(q):
        tail = end[: q - 1 - j].T @ end[j:]
        full[0, :, j, :] = lags[j] - tail
    full[1:, :, 0, :] = full[0, :, 1:, :].transpose(1, 2, 0)
    late = end
    for i in range(q - 1):
        full[i + 1, :, 1:, :] = (
            full[i, :, :-1, :]
            - head[i][:, None, None] * head[None, :, :]
            + late[i][:, None, None] * late[None, :, :]
        )
    return full


def _split(full: np.ndarray, m: int, q: int, r: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    yy = full[:, :m, :, :m].reshape(q * m, q * m)
    yu = full[:, :m, :, m:].reshape(q * m, q * r)
    uu = full[:, m:, :, m:].reshape(q * r, q * r)
    return yy, yu, uu


def hankel_products(
    u: np.ndarray, y: np.ndarray, block_rows: int, lags: np.ndarray | None = None
) -> HankelProducts:
    """``Y Y^T``, ``Y U^T``, ``U U^T`` of the Hankel matrices (10), (11), computed fast.

    Parameters
    ----------
    u : ndarray, shape (K, r)
        Inputs.
    y : ndarray, shape (K, m)
        Outputs.
    block_rows : int
        ``q``; the Hankel matrices have ``d = K - q + 1`` columns.
    lags : ndarray, optional
        :func:`lag_sums` of ``[y, u]`` with at least ``q`` lags, to share between
        several ``q`` (order sweeps); computed when not given.

    Returns
    -------
    HankelProducts
        Equal to :func:`hankel_products_direct` up to rounding.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> u, y = rng.standard_normal((40, 1)), rng.standard_normal((40, 2))
    >>> fast, slow = hankel_products(u, y, 5), hankel_products_direct(u, y, 5)
    >>> bool(np.allclose(fast.YY, slow.YY) and np.allclose(fast.YU, slow.YU))
    True
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    q = int(block_rows)
    n_samples, m = y.shape
    r = u.shape[1]
    if not 1 <= q <= n_samples:
        raise ValueError(f"block rows must be within 1..{n_samples}, got {q}")
    if lags is None:
        lags = lag_sums((y, u), q)
    head = np.hstack([y[: q - 1], u[: q - 1]])
    end = np.hstack([y[n_samples - q + 1:], u[n_samples - q + 1:]])
    yy, yu, uu = _split(products_from_edges(lags, head, end, n_samples, q), m, q, r)
    return HankelProducts(yy, yu, uu, q, n_samples - q + 1)


def block_hankel(x: np.ndarray, block_rows: int) -> np.ndarray:
    """The block Hankel matrix (10)/(11) of ``x`` (shape (K, c)): ``(q c) x (K - q + 1)``."""
    x = np.asarray(x, dtype=float)
    q = int(block_rows)
    d = x.shape[0] - q + 1
    return np.vstack([x[i : i + d].T for i in range(q)])


def hankel_products_direct(u: np.ndarray, y: np.ndarray, block_rows: int) -> HankelProducts:
    """The same products by forming the Hankel matrices explicitly (small data, tests)."""
    big_y = block_hankel(y, block_rows)
    big_u = block_hankel(u, block_rows)
    return HankelProducts(
        big_y @ big_y.T, big_y @ big_u.T, big_u @ big_u.T, int(block_rows), big_y.shape[1]
    )
