"""Model reduction in modal co-ordinates (paper eqs 27-29).

A reduced model keeps chosen modes: the corresponding entries of ``Lambda`` (27),
rows of ``B_hat`` (28) and columns of ``C_hat`` (29). A complex pair is kept or
dropped as a whole, so the reduced model stays real. Modes are chosen by label,
or greedily by rank (MRM or MSV): walk the modes from rank 1 down and keep each
one that still fits in the target order (a pair needs two states; a pair that
would overshoot is skipped and the walk goes on to smaller modes).

With the paper's Table 5 values, order 7 by MRM keeps 1/2, 7/8, 9/10, 13 and by
MSV keeps 1/2, 5/6, 7/8, 13.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from .errors import LabelError, OrderError
from .modal import ModalForm, Mode


def parse_labels(text: str) -> list[str]:
    """Split a ``--keep`` list such as ``"1/2,7/8,9/10,13"`` into labels."""
    labels = [part.strip() for part in text.split(",") if part.strip()]
    if not labels:
        raise LabelError("no mode labels given")
    return labels


def reduce_modes(modal: ModalForm, labels: Sequence[str]) -> ModalForm:
    """The reduced modal model (27)-(29) with only the labelled modes.

    Parameters
    ----------
    modal : ModalForm
    labels : sequence of str
        Labels as in ``modal.labels`` (``"1/2"`` for a pair, ``"13"`` for a real mode).

    Returns
    -------
    ModalForm
        The kept modes in their original order, keeping their original labels.

    Raises
    ------
    LabelError
        For an unknown label (the message lists the valid ones), half a pair, a
        repeated label or an empty selection.
    """
    valid = {mode.label: mode for mode in modal.modes}
    chosen: list[Mode] = []
    for label in labels:
        if label not in valid:
            hint = ""
            for mode in modal.modes:
                if mode.is_pair and label in mode.label.split("/"):
                    hint = f" (it is half of the pair {mode.label}; pairs stay together)"
            raise LabelError(
                f"no mode labelled {label!r}{hint}; valid labels are {', '.join(valid)}"
            )
        if valid[label] in chosen:
            raise LabelError(f"mode {label} is listed twice")
        chosen.append(valid[label])
    if not chosen:
        raise LabelError("no modes selected")
    chosen.sort(key=lambda mode: mode.index[0])
    states = [i for mode in chosen for i in mode.index]
    modes, k = [], 0
    for mode in chosen:
        index = tuple(range(k, k + mode.size))
        modes.append(dataclasses.replace(mode, index=index))
        k += mode.size
    return ModalForm(modal.lam[states], modal.B[states], modal.C[:, states], modal.D,
                     modal.dt, tuple(modes))


def select_by_rank(modal: ModalForm, values: Sequence[float], order: int) -> list[str]:
    """Labels of the top-ranked modes that fit in ``order`` states (greedy, pairs count 2).

    Parameters
    ----------
    modal : ModalForm
    values : sequence of float
        One score per mode (MRM or MSV); larger is more important.
    order : int
        Target order, ``1 <= order <= modal.n``.

    Returns
    -------
    list of str
        The chosen labels in rank order.

    Raises
    ------
    OrderError
        When ``order`` is out of range or no mode fits.

    Examples
    --------
    >>> from ident.modal import modal_form
    >>> mf = modal_form(np.diag([0.9, 0.5, 0.2]), np.ones((3, 1)), np.ones((1, 3)), None, 1.0)
    >>> select_by_rank(mf, [0.1, 0.3, 0.2], 2)
    ['2', '3']
    """
    if len(values) != len(modal.modes):
        raise ValueError(f"{len(values)} scores for {len(modal.modes)} modes")
    if int(order) != order or not 1 <= order <= modal.n:
        raise OrderError(f"the reduced order must be within 1..{modal.n}, got {order}")
    kept, room = [], int(order)
    for i in np.argsort(-np.asarray(values, dtype=float), kind="stable"):
        mode = modal.modes[i]
        if mode.size <= room:
            kept.append(mode.label)
            room -= mode.size
        if room == 0:
            break
    if not kept:
        raise OrderError(f"no mode fits in order {order}")
    return kept
