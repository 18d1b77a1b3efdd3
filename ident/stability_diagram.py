"""Stabilisation diagram: the poles of every model order, and which of them are physical.

Modal analysts tell physical poles from computational ones by fitting many orders
and watching which poles stay put. Here all orders come from one ``R`` and one
decomposition (ORSE, section 3, with one ``q`` for all orders): order ``n`` uses
the first ``n`` singular vectors, ``A`` and ``C`` follow by shift invariance (16)
and the poles are the eigenvalues of ``A`` (a complex pair counted once, by its
member with positive imaginary part). Its mode shape is ``phi = C psi``, the
eigenvector seen at the outputs.

Each pole is compared with the closest pole of the same kind (pair or real) at
the previous order and classed:

``new``
    no pole within the frequency tolerance at the previous order;
``frequency``
    frequency within ``freq`` (relative, 1 % by default);
``damping``
    frequency and damping ratio within ``damping`` (relative, 5 %);
``shape``
    frequency and mode shape (MAC above ``mac``, 0.95);
``stable``
    all three.

A real pole has no oscillation frequency: its one parameter is a decay rate
(its "natural frequency" ``|ln lambda| / (2 pi dt)``, with damping 1), which data
determine about as well as a pair's decay rate ``zeta omega``, not as well as an
oscillation frequency. So a real pole's rate is held to the damping tolerance, and
its damping test is vacuous; its mode shape is tested as a pair's.

The classes are for reading the diagram. Which poles are physical is decided by
clustering all orders' poles together in frequency, damping and mode shape
(:mod:`ident.clustering`, hierarchical clustering with tolerances taken from the
data): a cluster that passes its size and spread rules is a physical pole, and each
of its member poles points to it. Frequency and damping follow the paper, ``lambda =
exp((-zeta + j sqrt(1 - zeta^2)) 2 pi f dt)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .clustering import (
    Cluster,
    ClusterOptions,
    Clustering,
    cluster_poles,
    significance_share,
    with_significance,
)
from .errors import OrderError
from .hankel import hankel_products
from .modal import freq_damping
from .orse import (
    N_SINGULAR_VALUES,
    as_signals,
    check_order,
    default_block_rows,
    leading_eig,
    reduced_r,
    shift_invariance,
)

#: pole classes, from least to most stable
CLASSES = ("new", "frequency", "damping", "shape", "stable")
#: default share of the diagram's orders at which a physical pole is stable (``--min-fraction``)
MIN_FRACTION = 0.5


@dataclass(frozen=True)
class Tolerances:
    """Stability tolerances from one order to the next.

    Attributes
    ----------
    freq : float
        Largest relative change of natural frequency (0.01 = 1 %).
    damping : float
        Largest relative change of damping ratio (0.05 = 5 %).
    mac : float
        Smallest modal assurance criterion between the mode shapes (0.95).
    """

    freq: float = 0.01
    damping: float = 0.05
    mac: float = 0.95

    def __post_init__(self) -> None:
        if not (self.freq > 0 and self.damping > 0):
            raise OrderError("the frequency and damping tolerances must be positive")
        if not 0 < self.mac <= 1:
            raise OrderError(f"the MAC threshold must be within (0, 1], got {self.mac:g}")


@dataclass(frozen=True)
class Pole:
    """One pole of one order of the diagram.

    Attributes
    ----------
    order : int
    lam : complex
        The discrete eigenvalue (imaginary part >= 0).
    freq_hz, zeta : float
        Natural frequency and damping ratio (a real pole in (0, 1) has ``zeta = 1``).
    shape : ndarray, shape (m,), complex
        ``C psi``, the mode shape at the outputs.
    cls : str
        One of :data:`CLASSES`.
    mac : float or None
        MAC with the matched pole of the previous order.
    cluster : int or None
        Index into :attr:`StabilizationDiagram.clusters` of its physical cluster.
    """

    order: int
    lam: complex
    freq_hz: float
    zeta: float
    shape: np.ndarray
    cls: str = "new"
    mac: float | None = None
    cluster: int | None = None

    @property
    def is_real(self) -> bool:
        """True for a real eigenvalue."""
        return self.lam.imag == 0


@dataclass(frozen=True)
class StabilizationDiagram:
    """The poles of every order, their classes and the physical clusters.

    Attributes
    ----------
    orders : tuple of int
    block_rows : int
        The one ``q`` all orders share.
    samples : int
    dt : float
    singular_values : ndarray
        Leading singular values of ``R``.
    poles : tuple of tuple of Pole
        Per order, in ``orders``' order.
    clusters : tuple of Cluster
        The physical poles, by frequency.
    tolerances : Tolerances
    min_count : int
        Orders a cluster must span to be physical (the clustering's size threshold).
    clustering : Clustering or None
        Every cluster (physical or not) and the clustering's settings.
    """

    orders: tuple[int, ...]
    block_rows: int
    samples: int
    dt: float
    singular_values: np.ndarray
    poles: tuple[tuple[Pole, ...], ...]
    clusters: tuple[Cluster, ...]
    tolerances: Tolerances
    min_count: int
    clustering: Clustering | None = None

    def at(self, order: int) -> tuple[Pole, ...]:
        """The poles of one order."""
        return self.poles[self.orders.index(int(order))]

    def to_json(self) -> dict[str, Any]:
        """The ``ident stabilization --json`` object: :func:`ident.cli_json.stabilization_json`."""
        from .cli_json import stabilization_json

        return stabilization_json(self)


def mac(a: np.ndarray, b: np.ndarray) -> float:
    """Modal assurance criterion ``|a^H b|^2 / ((a^H a)(b^H b))`` of two mode shapes.

    Examples
    --------
    >>> round(mac(np.array([1.0, 2.0]), np.array([2.0, 4.0 + 0j])), 12)
    1.0
    """
    den = float(np.vdot(a, a).real * np.vdot(b, b).real)
    return float(abs(np.vdot(a, b)) ** 2 / den) if den > 0 else 0.0


def _order_poles(vectors: np.ndarray, order: int, m: int, dt: float) -> list[Pole]:
    obs = vectors[:, :order]
    a = shift_invariance(obs, m)
    w, psi = np.linalg.eig(a)
    shapes = obs[:m] @ psi
    poles = []
    for i in np.flatnonzero(w.imag >= 0):
        lam = complex(w[i])
        if abs(lam.imag) <= 1e-13 * max(abs(lam), 1e-300):
            lam = complex(lam.real)
        f, z = freq_damping(lam, dt)
        poles.append(Pole(order, lam, f, z, shapes[:, i]))
    poles.sort(key=lambda p: (p.freq_hz, p.is_real))
    return poles


def freq_distance(f1: float, f2: float) -> float:
    """Relative difference of two natural frequencies (or decay rates)."""
    return abs(f1 - f2) / max(f1, f2, 1e-300)


def freq_tolerance(is_real: bool, tol: Tolerances) -> float:
    """The frequency tolerance of a pair, the damping tolerance of a real pole's rate."""
    return tol.damping if is_real else tol.freq


def _matches(p: Pole, q: Pole, tol: Tolerances) -> tuple[bool, bool, float]:
    """(frequency ok, damping ok, MAC) of pole ``p`` against pole ``q`` of the same kind."""
    okf = freq_distance(p.freq_hz, q.freq_hz) <= freq_tolerance(p.is_real, tol)
    if p.is_real:
        okz = np.sign(p.zeta) == np.sign(q.zeta)  # both decaying or both growing
    else:
        okz = abs(p.zeta - q.zeta) <= tol.damping * max(abs(p.zeta), abs(q.zeta), 1e-300)
    return bool(okf), bool(okz), mac(p.shape, q.shape)


def classify(current: list[Pole], previous: list[Pole], tol: Tolerances) -> list[Pole]:
    """Class each pole of one order against the previous order's (one-to-one, closest first)."""
    pairs = []
    for i, p in enumerate(current):
        for j, q in enumerate(previous):
            if p.is_real == q.is_real:
                pairs.append((freq_distance(p.freq_hz, q.freq_hz), i, j))
    pairs.sort()
    taken_i: set[int] = set()
    taken_j: set[int] = set()
    out = list(current)
    for dist, i, j in pairs:
        if i in taken_i or j in taken_j or dist > freq_tolerance(current[i].is_real, tol):
            continue
        taken_i.add(i)
        taken_j.add(j)
        okf, okz, value = _matches(current[i], previous[j], tol)
        okv = value >= tol.mac
        cls = "stable" if okz and okv else "damping" if okz else "shape" if okv else "frequency"
        out[i] = Pole(current[i].order, current[i].lam, current[i].freq_hz, current[i].zeta,
                      current[i].shape, cls, value)
    return out


def _cluster_shares(grouped: Clustering, u, y, vectors, q, sv, dt, fraction
                    ) -> tuple[dict[int, float], dict[int, float]]:
    """MRM share of each physical cluster's mode in the ORSE model of its highest order,
    and the smallest share kept there."""
    from .moments import moments
    from .orse import _realise_many
    from .ranking import mrm_top
    from .validate import prediction_error

    by_order: dict[int, list[int]] = {}
    for i, c in enumerate(grouped.clusters):
        if c.physical:
            by_order.setdefault(c.orders[-1], []).append(i)
    shares, limits = {}, {}
    stats = moments(u, y) if by_order else None  # one pass serves every order
    # every order's least squares from one evaluation of the statistics
    fits = _realise_many(u, y, [(vectors, n, q, sv) for n in by_order], dt, False, False,
                         stats) if by_order else []
    for (n, members), fit in zip(by_order.items(), fits, strict=True):
        modal = fit.modal
        if fraction is None:
            with np.errstate(all="ignore"):
                limit = significance_share(_mean_delta(fit, y, prediction_error))
        else:
            limit = float(fraction)
        nearest = []
        for i in members:
            lam = next(mb.lam for mb in grouped.clusters[i].members if mb.order == n)
            nearest.append(int(np.argmin([abs(mo.lam - lam) if mo.lam.imag >= 0
                                          else abs(np.conj(mo.lam) - lam)
                                          for mo in modal.modes])))
        # only the members' MRMs and the largest are needed: mrm_top simulates few modes
        values, top = mrm_top(modal, u, nearest, stats)
        top = top if top > 0 else 1.0
        for i, value in zip(members, values, strict=True):
            shares[i] = float(value) / top
            limits[i] = limit
    return shares, limits


def _mean_delta(fit, y, prediction_error) -> float:
    """Mean eq-40 ratio of an ORSE fit: from its least-squares squared errors (no
    simulation) unless they are unreliable (a nearly exact fit, a QR solution), as
    :class:`ident.fit.FitResult` decides."""
    from .fit import SSE_RELIABLE

    lsq = fit.input_fit
    with np.errstate(divide="ignore", invalid="ignore"):
        delta = np.sqrt(lsq.sse / lsq.yy)
    if lsq.method == "moments" and np.all(delta > SSE_RELIABLE):
        return float(np.mean(delta))
    return prediction_error(y, fit.y_hat)[1]


def default_min_count(n_orders: int, fraction: float = MIN_FRACTION) -> int:
    """Orders at which a physical pole must be stable: a share of the diagram's, at least 3.

    Examples
    --------
    >>> default_min_count(37), default_min_count(4)
    (19, 3)
    """
    return min(max(3, math.ceil(fraction * n_orders - 1e-9)), max(int(n_orders), 1))


def stabilization(
    u: np.ndarray,
    y: np.ndarray,
    dt: float,
    orders: Sequence[int],
    block_rows: int | None = None,
    *,
    tolerances: Tolerances | None = None,
    min_count: int | None = None,
    clustering: ClusterOptions | None = None,
    mrm_fraction: float | None = None,
    significance: bool = True,
) -> StabilizationDiagram:
    """The stabilisation diagram of ORSE models of every order in ``orders``.

    Parameters
    ----------
    u : ndarray, shape (K, r)
        Inputs (preprocessed as wished).
    y : ndarray, shape (K, m)
        Outputs.
    dt : float
        Sample period (s).
    orders : sequence of int
        Model orders, e.g. ``range(4, 41)``; sorted and made unique.
    block_rows : int, optional
        One ``q`` for all orders (one ``R``, one decomposition); ``5 max(orders)``
        by default.
    tolerances : Tolerances, optional
        1 % frequency, 5 % damping, MAC 0.95 by default.
    min_count : int, optional
        Orders a cluster must span to count as physical; from the cluster sizes by
        default (:mod:`ident.clustering`).
    clustering : ClusterOptions, optional
        Other clustering settings (linkage distance, frequency resolution).
    mrm_fraction : float, optional
        A physical cluster whose mode's MRM (eq 26, in the ORSE model of the cluster's
        highest order) is below this share of the largest mode's is dropped; by default
        a tenth of that model's mean prediction-error ratio (eq 40), within 0.01-0.1
        (:func:`ident.clustering.significance_share`).
    significance : bool
        Apply that test (``--by auto`` tests the model it reduces instead).

    Returns
    -------
    StabilizationDiagram

    Raises
    ------
    OrderError, DataError
        Orders or block rows the data cannot support, bad data.

    Examples
    --------
    >>> lam = 0.98 * np.exp(1j * 0.3)
    >>> a = np.array([[lam.real, -lam.imag], [lam.imag, lam.real]])
    >>> u = np.random.default_rng(0).standard_normal((800, 1))
    >>> x, y = np.zeros(2), np.zeros((800, 1))
    >>> for k in range(800):
    ...     y[k] = x[0]
    ...     x = a @ x + [1.0, 0.0] * u[k]
    >>> sd = stabilization(u, y, 1.0, range(2, 9))
    >>> [round(c.freq_hz, 4) for c in sd.clusters], sd.clusters[0].count
    ([0.0479], 7)
    """
    u, y = as_signals(u, y)
    orders = sorted({int(n) for n in orders})
    if not orders:
        raise OrderError("no model orders given")
    q = default_block_rows(max(orders)) if block_rows is None else int(block_rows)
    for n in orders:
        check_order(n, q, y.shape[0], u.shape[1])
    tol = tolerances or Tolerances()
    if min_count is not None and int(min_count) < 1:
        raise OrderError(f"the minimum count of orders must be at least 1, got {min_count}")
    options = clustering or ClusterOptions()
    if min_count is not None:
        options = ClusterOptions(options.distance, int(min_count), options.resolution_hz)
    r = reduced_r(hankel_products(u, y, q))
    sv, vectors = leading_eig(r, max(max(orders), N_SINGULAR_VALUES), vectors=max(orders))
    m = y.shape[1]
    poles: list[list[Pole]] = []
    for n in orders:
        current = _order_poles(vectors, n, m, dt)
        poles.append(classify(current, poles[-1], tol) if poles else current)
    grouped = cluster_poles(poles, dt, int(y.shape[0]), options)
    if significance:
        shares, limits = _cluster_shares(grouped, u, y, vectors, q, sv, dt, mrm_fraction)
        grouped = with_significance(grouped, shares, limits)
    return diagram_of(orders, poles, grouped, q, int(y.shape[0]), dt, sv, tol)


def diagram_of(orders, poles, grouped, q: int, n_samples: int, dt: float, sv, tol
               ) -> StabilizationDiagram:
    """The diagram of the classified ``poles`` of each order, each pole marked with the
    physical cluster of ``grouped`` it belongs to (shared with ``ident.stream``)."""
    clusters = grouped.physical
    where = {(orders.index(mb.order), mb.index): ci for ci, c in enumerate(clusters)
             for mb in c.members}
    final = tuple(
        tuple(Pole(p.order, p.lam, p.freq_hz, p.zeta, p.shape, p.cls, p.mac, where.get((k, i)))
              for i, p in enumerate(order_poles))
        for k, order_poles in enumerate(poles))
    return StabilizationDiagram(tuple(orders), q, int(n_samples), float(dt), sv, final,
                                tuple(clusters), tol, grouped.min_support, grouped)
