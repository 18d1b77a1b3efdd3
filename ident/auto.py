"""Automatic mode selection: keep the modes that are physical and that matter.

A modal analyst keeps a mode of an over-parameterised model when two things hold:

1. **it is physical**: in the stabilisation diagram of the same data (one ``R``, one
   decomposition, orders 1 to ``2 n`` by default, see :mod:`ident.stability_diagram`) its
   pole belongs to a physical cluster - a tight group in frequency, damping and mode
   shape found at many orders (:mod:`ident.clustering`, tolerances from the data);
   computational modes and the artefacts of a nonlinear rig wander or recur at few
   orders;
2. **it is significant**: its modal response magnitude (MRM, eq 26) to the actual
   input is at least a share of the largest mode's (by default a tenth of the model's
   mean prediction-error ratio, within 1-10 %: what the model leaves unexplained -
   noise, nonlinearity - sets how small a mode can be and still be told apart), so it
   contributes to the data (a stable but tiny mode - a noise artefact or a mode
   the input hardly excites - is dropped).

A mode of the model is tied to the diagram through its own pole: when the model
is the ORSE model of these data at an order of the diagram, its poles are exactly
that order's poles; otherwise the nearest physical cluster within the tolerances
is used. A physical cluster keeps at most one mode (the one whose pole is its member,
or the nearest). Every mode gets a reason, kept or dropped.

**The rigid-body pole from another order.** A slow real pole (decay rate below the
clustering's resolution ``res``, an integrator as far as the record can tell: a
rigid-body mode) is found at many orders of a rig's diagram, yet the model being
reduced may lack it: on the simulated rig's data an order-30 fit can merge it with
the motor pole into one heavily damped pair (about 0.15 Hz, zeta 0.9) that is in no
physical cluster. When no mode of the model stands for such a physical real cluster,
the best-supported one is *borrowed*: its pole, input row and output column are taken
from the ORSE model of the same data at the cluster's order nearest the model's
(:class:`Borrowed`), it is kept when significant by MRM in that model, and the
reduced model's input (or output) matrix is then re-fitted with it as with every
kept mode (``ident.workflow.reduce_model``). Its reason says so; its label is the
next one after the model's.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import LabelError
from .modal import ModalForm, Mode, freq_damping
from .orse import min_samples
from .clustering import Cluster, ClusterOptions, signed_rate, significance_share
from .stability_diagram import (
    StabilizationDiagram,
    Tolerances,
    default_min_count,
    stabilization,
)


@dataclass(frozen=True)
class AutoOptions:
    """Settings of ``--by auto``.

    Attributes
    ----------
    tolerances : Tolerances
        The diagram's order-to-order classes (for reading it; they do not decide).
    min_fraction : float, optional
        Share of the diagram's orders a physical cluster must span; by default the
        size threshold comes from the cluster sizes (:mod:`ident.clustering`).
    mrm_fraction : float, optional
        Smallest MRM kept, as a share of the largest; by default a tenth of the
        model's mean prediction-error ratio on the data, within 0.01-0.1
        (:func:`ident.clustering.significance_share`).
    max_order : int, optional
        Highest order of the diagram; ``2 n`` (bounded by the block rows and the
        data) by default.
    clustering : ClusterOptions, optional
        Linkage distance, support, frequency resolution (default: from the data).
    """

    tolerances: Tolerances = field(default_factory=Tolerances)
    min_fraction: float | None = None
    mrm_fraction: float | None = None
    max_order: int | None = None
    clustering: ClusterOptions | None = None

    def __post_init__(self) -> None:
        if self.min_fraction is not None and not 0 < self.min_fraction <= 1:
            raise LabelError(f"the share of stable orders must be within (0, 1], got "
                             f"{self.min_fraction:g}")
        if self.mrm_fraction is not None and not 0 <= self.mrm_fraction < 1:
            raise LabelError(f"the MRM share must be within [0, 1), got {self.mrm_fraction:g}")


@dataclass(frozen=True)
class Reason:
    """Why one mode was kept or dropped.

    Attributes
    ----------
    label : str
    kept : bool
    freq_hz, zeta : float or None
        The mode's (None for a real mode).
    stable_orders : int
        Orders of the diagram at which its pole is stable (0: no physical cluster).
    mrm : float
    mrm_share : float
        ``mrm / max(mrm)``.
    why : str
        One sentence.
    cluster : int or None
        ``--by auto``: index of the mode's physical cluster in the diagram's clusters.
    from_order : int or None
        For a mode borrowed from another order of the diagram (:class:`Borrowed`), that
        order; None for the model's own modes.
    """

    label: str
    kept: bool
    freq_hz: float | None
    zeta: float | None
    stable_orders: int
    mrm: float
    mrm_share: float
    why: str
    cluster: int | None = None
    from_order: int | None = None

    def to_json(self) -> dict[str, Any]:
        """An entry of ``ident reduce --json`` reasons: :func:`ident.cli_json.reason_json`."""
        from .cli_json import reason_json

        return reason_json(self)


@dataclass(frozen=True)
class Borrowed:
    """A mode of another order's ORSE model of the same data, kept in the reduction.

    Attributes
    ----------
    label : str
        The label it gets (the next after the reduced model's).
    order : int
        The order of the model it is taken from.
    cluster : int
        Its physical cluster in the diagram's clusters.
    lam : complex
    b : ndarray, shape (r,), complex
        Its row of ``B_hat`` in that model (the data's units).
    c : ndarray, shape (m,), complex
        Its column of ``C_hat``.
    """

    label: str
    order: int
    cluster: int
    lam: complex
    b: np.ndarray
    c: np.ndarray


@dataclass(frozen=True)
class AutoSelection:
    """The modes ``--by auto`` keeps, a reason for every mode, and the diagram used.

    ``borrowed`` holds the modes taken from another order of the diagram (the
    rigid-body pole the model lacks); their labels are in ``kept`` and ``reasons``.
    """

    kept: list[str]
    reasons: list[Reason]
    diagram: StabilizationDiagram
    borrowed: tuple[Borrowed, ...] = ()


def diagram_orders(order: int, block_rows: int, n_samples: int, n_inputs: int,
                   max_order: int | None = None) -> list[int]:
    """Orders ``1 .. 2 n`` (or ``max_order``), cut to what ``q`` and the data allow."""
    top = 2 * int(order) if max_order is None else int(max_order)
    top = min(top, int(block_rows) - 1)
    while top > order and min_samples(top, block_rows, n_inputs) > n_samples:
        top -= 1
    return list(range(1, max(top, int(order)) + 1))


def _mode_distance(mode: Mode, c: Cluster, dt: float, res: float) -> float:
    """Frequency-and-damping part of the clustering distance from a mode to a cluster."""
    lam = mode.lam if mode.lam.imag >= 0 else np.conj(mode.lam)
    if c.is_real:
        f, fc = max(signed_rate(lam, dt), res), max(signed_rate(c.lam, dt), res)
        z = zc = 0.0
    else:
        (f, z), fc, zc = freq_damping(lam, dt), c.freq_hz, c.zeta
    return abs(f - fc) / max(abs(f), abs(fc), 1e-300) + abs(z - zc)


def _cluster_of(mode: Mode, diagram: StabilizationDiagram, order: int) -> tuple[int | None,
                                                                                 bool]:
    """The physical cluster a model mode belongs to (or None), and whether its pole is a
    member (rather than only near the cluster)."""
    lam = mode.lam if mode.lam.imag >= 0 else np.conj(mode.lam)
    if order in diagram.orders:
        same = [p for p in diagram.at(order) if p.is_real == (not mode.is_pair)]
        if same:
            p = min(same, key=lambda p: abs(p.lam - lam))
            if abs(p.lam - lam) <= 1e-6 * max(1.0, abs(lam)) and p.cluster is not None:
                return p.cluster, True
    grouped = diagram.clustering
    if grouped is None:
        return None, False
    best, best_d = None, grouped.distance
    for i, c in enumerate(diagram.clusters):
        if c.is_real == mode.is_pair:
            continue
        d = _mode_distance(mode, c, diagram.dt, grouped.resolution_hz)
        if d <= best_d:
            best, best_d = i, d
    return best, False


def auto_select(modal: ModalForm, mrm_values: np.ndarray, u: np.ndarray, y: np.ndarray,
                block_rows: int, *, order: int | None = None,
                options: AutoOptions | None = None,
                delta_mean: float | None = None) -> AutoSelection:
    """Choose the modes of ``modal`` that are physical (clustered) and significant by MRM.

    Parameters
    ----------
    modal : ModalForm
        The model (its poles as identified, before any stabilising).
    mrm_values : ndarray
        MRM (26) of each of its modes.
    u : ndarray, shape (K, r)
    y : ndarray, shape (K, m)
        The identification data, preprocessed as for the model's fit.
    block_rows : int
        ``q`` of the diagram (the model's own, so its poles appear in the diagram).
    order : int, optional
        The order at which the model's poles are looked up in the diagram
        (``modal.n`` by default).
    options : AutoOptions, optional
    delta_mean : float, optional
        The model's mean prediction-error ratio on the data (eq 40), for the default
        MRM share; 0.1 (a share of 1 %) when not given.

    Returns
    -------
    AutoSelection

    Raises
    ------
    LabelError
        When no mode is both physical and significant.
    """
    options = options or AutoOptions()
    order = modal.n if order is None else int(order)
    orders = diagram_orders(order, block_rows, y.shape[0], u.shape[1], options.max_order)
    need = (None if options.min_fraction is None
            else default_min_count(len(orders), options.min_fraction))
    diagram = stabilization(u, y, modal.dt, orders, block_rows,
                            tolerances=options.tolerances, min_count=need,
                            clustering=options.clustering, significance=False)
    share_min = (options.mrm_fraction if options.mrm_fraction is not None
                 else significance_share(0.1 if delta_mean is None else delta_mean))
    values = np.asarray(mrm_values, dtype=float)
    top = float(np.max(values)) if values.size and np.max(values) > 0 else 1.0
    found = [_cluster_of(mode, diagram, order) for mode in modal.modes]
    # one mode per physical cluster: its member, else the nearest one
    owner: dict[int, int] = {}
    for i, (cluster, member) in enumerate(found):
        if cluster is None:
            continue
        j = owner.get(cluster)
        if j is None or (member and not found[j][1]) or (
                member == found[j][1] and _mode_distance(
                    modal.modes[i], diagram.clusters[cluster], diagram.dt, _res(diagram))
                < _mode_distance(modal.modes[j], diagram.clusters[cluster], diagram.dt,
                                 _res(diagram))):
            owner[cluster] = i
    kept, reasons = [], []
    for i, (mode, value) in enumerate(zip(modal.modes, values, strict=True)):
        cluster, _ = found[i]
        c = diagram.clusters[cluster] if cluster is not None else None
        count = c.count if c is not None else 0
        share = float(value) / top
        physical = c is not None and owner.get(cluster) == i
        significant = share >= share_min
        size = f"MRM {value:.4g} is {100 * share:.3g}% of the largest"
        if c is None:
            where = (f"not in a physical cluster (physical poles are found at "
                     f"{diagram.min_count} or more of the {len(orders)} orders, tightly)")
        elif not physical:
            where = (f"another mode ({modal.modes[owner[cluster]].label}) stands for the same "
                     f"physical pole at {_cluster_name(c)}")
        else:
            where = f"stable at {count} of {len(orders)} orders ({_cluster_name(c)})"
        if physical and significant:
            why = f"kept: {where} and {size}"
        elif physical:
            why = f"dropped: {where} but {size} (below {100 * share_min:.3g}%)"
        else:
            why = f"dropped: {where}; {size}"
        if physical and significant:
            kept.append(mode.label)
        reasons.append(Reason(mode.label, physical and significant, mode.freq_hz, mode.zeta,
                              count if physical else 0, float(value), share, why,
                              cluster if physical else None))
    borrowed = _borrow_rigid(modal, u, y, block_rows, diagram, owner, order, share_min)
    for extra, reason in borrowed:
        kept.append(extra.label)
        reasons.append(reason)
    if not kept:
        raise LabelError("no mode is both stable across orders and significant by MRM; "
                         "loosen the clustering or choose the modes with `keep`",
                         parameter="keep")
    return AutoSelection(kept, reasons, diagram, tuple(b for b, _ in borrowed))


def _rigid_clusters(diagram: StabilizationDiagram) -> list[int]:
    """Physical clusters of real poles slower than the resolution (rigid-body poles),
    best supported first."""
    res = _res(diagram)
    found = [i for i, c in enumerate(diagram.clusters)
             if c.is_real and signed_rate(c.lam, diagram.dt) <= res]
    return sorted(found, key=lambda i: -diagram.clusters[i].count)


def _borrow_rigid(modal: ModalForm, u: np.ndarray, y: np.ndarray, block_rows: int,
                  diagram: StabilizationDiagram, owner: dict[int, int], order: int,
                  share_min: float) -> list[tuple[Borrowed, Reason]]:
    """The rigid-body pole of the diagram when no mode of ``modal`` stands for one."""
    from .orse import orse
    from .ranking import mrm

    rigid = _rigid_clusters(diagram)
    if not rigid or any(i in owner for i in rigid):
        return []
    ci = rigid[0]
    c = diagram.clusters[ci]
    at = min(c.orders, key=lambda k: (abs(k - order), -k))
    lam = next(mb.lam for mb in c.members if mb.order == at)
    other = orse(u, y, at, block_rows, dt=modal.dt).modal
    j = int(np.argmin([abs(mo.lam - lam) if mo.is_pair is False else np.inf
                       for mo in other.modes]))
    mode = other.modes[j]
    values = mrm(other, u)
    top = float(values.max()) if values.size and values.max() > 0 else 1.0
    share = float(values[j]) / top
    if share < share_min:
        return []
    label = str(modal.n + 1)
    (k,) = mode.index
    pair = [m for m in modal.modes if m.is_pair and m.zeta is not None and m.zeta > 0.5
            and m.freq_hz is not None and m.freq_hz < 10 * max(_res(diagram), c.freq_hz)]
    instead = (f" (its slow poles form the heavily damped pair {pair[0].label}, "
               f"{pair[0].freq_hz:.3g} Hz, zeta {pair[0].zeta:.2f})" if pair else "")
    why = (f"kept: the rigid-body pole ({_cluster_name(c)}, stable at {c.count} of "
           f"{len(diagram.orders)} orders) is not among the order-{order} model's poles"
           f"{instead}; taken from the order-{at} model of the same data, whose MRM "
           f"{values[j]:.4g} is {100 * share:.3g}% of its largest")
    extra = Borrowed(label, int(at), ci, complex(mode.lam.real), np.array(other.B[k]),
                     np.array(other.C[:, k]))
    return [(extra, Reason(label, True, None, None, c.count, float(values[j]), share, why,
                           ci, int(at)))]


def _res(diagram: StabilizationDiagram) -> float:
    return diagram.clustering.resolution_hz if diagram.clustering else 0.0


def _cluster_name(c: Cluster) -> str:
    if c.is_real:
        return f"the real pole of rate {c.freq_hz:.3g} Hz"
    return f"the pole at {c.freq_hz:.4g} Hz"
