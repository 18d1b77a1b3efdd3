"""Per-channel reductions of records laid out as ``(K, c)`` arrays, at memory speed.

numpy reduces a C-ordered ``(K, c)`` array along its first axis with an inner loop
of ``c`` (a few channels) per sample, tens of times slower than the same number of
values reduced along a contiguous axis: ``y.min(axis=0)`` of a million samples of
four outputs takes about as long as a Hankel product of them. These helpers view
the record as ``rows`` samples per row (inner loops ``rows c`` long) or use one
matrix-vector product, with the same results (sums to rounding: a sum along the
first axis is sequential in numpy as well).
"""

from __future__ import annotations

import numpy as np

#: samples per row of the wide view
ROWS = 256


def _wide(x: np.ndarray, rows: int) -> tuple[np.ndarray | None, np.ndarray]:
    """``x[:cut]`` viewed as (cut / rows, rows c) and the remaining rows (None: no view)."""
    k, c = x.shape
    cut = k - k % rows
    if cut == 0 or not x.flags.c_contiguous:
        return None, x
    return x[:cut].reshape(-1, rows * c), x[cut:]


def column_range(x: np.ndarray, rows: int = ROWS) -> tuple[np.ndarray, np.ndarray]:
    """Each column's min and max (NaN for a column that holds one).

    Examples
    --------
    >>> x = np.arange(1000.0).reshape(500, 2)
    >>> [v.tolist() for v in column_range(x)]
    [[0.0, 1.0], [998.0, 999.0]]
    """
    c = x.shape[1]
    wide, rest = _wide(x, rows)
    if wide is None:
        return x.min(axis=0), x.max(axis=0)
    low = wide.min(axis=0).reshape(rows, c).min(axis=0)
    high = wide.max(axis=0).reshape(rows, c).max(axis=0)
    if rest.shape[0]:
        low = np.minimum(low, rest.min(axis=0))
        high = np.maximum(high, rest.max(axis=0))
    return low, high


def column_peak(x: np.ndarray) -> np.ndarray:
    """Each column's largest magnitude, ``max_k |x[k, c]|``."""
    low, high = column_range(x)
    return np.maximum(np.abs(low), np.abs(high))


def column_sum(x: np.ndarray) -> np.ndarray:
    """Each column's sum (one matrix-vector product)."""
    return np.ones(x.shape[0]) @ x if x.shape[0] else np.zeros(x.shape[1])


def column_mean(x: np.ndarray) -> np.ndarray:
    """Each column's mean.

    Examples
    --------
    >>> column_mean(np.array([[1.0, 2.0], [3.0, 6.0]])).tolist()
    [2.0, 4.0]
    """
    return column_sum(x) / x.shape[0]
