"""Physical poles of a stabilisation diagram by hierarchical clustering (automated modal analysis).

The poles of every order of a diagram (:mod:`ident.stability_diagram`) are grouped the way
the automated operational-modal-analysis literature does (Magalhaes et al. 2009;
Reynders, Houbrechts and De Roeck 2012): the same physical pole, seen at many orders,
forms a tight group in frequency, damping and mode shape; computational poles and the
artefacts of a nonlinear rig (backlash, Coulomb friction) scatter or show up at few
orders. The steps, each with a default taken from the data:

1. **Candidates.** Pairs with positive damping and real poles whose decay rate is not
   below ``-resolution`` (a rigid-body pole may come out very slightly unstable).
2. **Distance** between two poles of the same kind and different orders::

       d = |f_i - f_j| / max(f_i, f_j) + |zeta_i - zeta_j| + (1 - MAC)

   ``f`` is the natural frequency of a pair and, for a real pole, its decay rate
   ``-ln|lambda| / (2 pi dt)`` (its damping term is 0) but never less than ``res``, the
   slowest rate told apart: ``6 / T`` for a record of ``T`` seconds by default (0.1 Hz
   for a minute of data). On a rig with friction and backlash the rigid-body pole's
   rate wanders between about 0.001 and 0.1 Hz from order to order in a minute of
   data; with the floor it stays one pole. Poles of the same order or of different
   kinds are never grouped.
3. **Likely-physical poles**: each pole's distance to its nearest pole one or two orders
   away; a two-group split (k-means on the logarithm) separates the small distances of
   poles that recur from the large ones of poles that do not. The cut-off distance is
   ``mean + 2 std`` of the recurring poles' distances (on the log scale; Reynders et
   al.'s rule) with the median and the scaled median absolute deviation in their place
   (:func:`robust_cut`: the long lower tail of a rig's distances inflated the plain
   standard deviation), kept within [0.01, 0.1]; poles farther than both the split and
   the cut-off from any pole of a neighbouring order are dropped.
4. **Hierarchical clustering** (``scipy.cluster.hierarchy``, average linkage) of the
   remaining poles, cut at that distance. A cluster keeps one pole
   per order (the one nearest its median).
5. **Rules on size and spread**: a cluster is physical when its support (the number of
   orders it spans) reaches the size threshold - 30 % of the best-supported cluster's
   of the same kind (pairs, real poles), at least 3: a physical pole appears at most
   orders above its own, a computational one at few, so the threshold scales with the
   order range of the diagram; a slow real pole (a rigid-body mode) trades places with
   a heavily damped pair from one order to the next, so real poles are compared with
   real poles - and its
   relative frequency spread (standard deviation over median) is within the cut distance
   and its relative damping spread within ten times that (damping ratios are estimated
   about ten times less precisely than frequencies; a noise pole's damping wanders).
   Of two physical clusters of the same kind whose medians are within the cut distance
   of each other, the one found at fewer orders is not physical (one resonance of a
   nonlinear rig seen as two nearby poles; :func:`_without_shadows`).

6. **Significance** (:func:`with_significance`): a physical cluster whose mode's MRM (eq 26)
   is below a share of the largest mode's, in the ORSE model of the cluster's highest
   order, is dropped; the share defaults to a tenth of that model's mean
   prediction-error ratio (eq 40), within 1-10 % (:func:`significance_share`)
   (``ident stabilization``; ``--by auto`` applies the same rule with the model being
   reduced).
Each cluster carries the mean and standard deviation of its members' frequency and
damping: the spread part of a mode's uncertainty (:mod:`ident.uncertainty`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import OrderError

# The fixed constants below stay fixed; why (measured on the simulated rig's recordings,
# README "What --by auto still gets wrong"):
#: bounds of the data-derived linkage cut-off distance: the upper is the largest distance
#: at which two poles are called the same (``ident.uncertainty.MATCH_DISTANCE``); the
#: lower keeps the spread rules from rejecting well-identified modes on clean data,
#: whose nearest-neighbour distances are tiny
CUT_BOUNDS = (0.01, 0.1)
#: real poles decaying more slowly than ``RESOLUTION_CYCLES / T`` Hz are not told apart
#: (a decay of a few cycles per record cannot be told from an integrator's)
RESOLUTION_CYCLES = 6.0
#: a physical cluster spans at least this share of the best-supported cluster's orders
#: (a rig's cluster supports form a continuum: no split of them separates noise clusters)
SUPPORT_SHARE = 0.3
#: damping is estimated about ten times less precisely than frequency: its spread limit
DAMPING_SPREAD = 10.0
#: bounds of the default smallest MRM share (a tenth of the unexplained output share)
SIGNIFICANCE = (0.01, 0.1)
#: distance standing for "never in the same cluster"
NEVER = 1e3


@dataclass(frozen=True)
class ClusterOptions:
    """Settings of the pole clustering; every ``None`` is taken from the data.

    Attributes
    ----------
    distance : float, optional
        Linkage cut-off distance (default: from the nearest-neighbour distances).
    min_support : int, optional
        Orders a physical cluster must span (default: from the cluster supports).
    resolution_hz : float, optional
        Real poles decaying more slowly than this (Hz) are not told apart
        (default ``6 / T``).
    """

    distance: float | None = None
    min_support: int | None = None
    resolution_hz: float | None = None

    def __post_init__(self) -> None:
        if self.distance is not None and not self.distance > 0:
            raise OrderError(f"the cluster distance must be positive, got {self.distance:g}")
        if self.min_support is not None and self.min_support < 1:
            raise OrderError(f"the cluster support must be at least 1 order, got "
                             f"{self.min_support}")
        if self.resolution_hz is not None and not self.resolution_hz >= 0:
            raise OrderError(f"the frequency resolution must be at least 0, got "
                             f"{self.resolution_hz:g}")


@dataclass(frozen=True)
class Member:
    """One pole of a cluster: its order, its index among that order's poles, its values."""

    order: int
    index: int
    freq_hz: float
    zeta: float
    lam: complex = 0j


@dataclass(frozen=True)
class Cluster:
    """A group of poles of several orders: one physical pole when it passes the rules.

    Attributes
    ----------
    freq_hz, zeta : float
        Medians over the members (a real pole: its decay rate, ``zeta = 1``).
    freq_std, zeta_std : float
        Standard deviations over the members (the cluster's spread).
    lam : complex
        The member pole nearest the medians (imaginary part >= 0).
    is_real : bool
    orders : tuple of int
        The orders of its members, ascending.
    shape : ndarray, complex
        The mode shape of the member of the highest order.
    members : tuple of Member
    physical : bool
        Passes the size and spread rules.
    why : str
        One sentence: why it is physical or not.
    """

    freq_hz: float
    zeta: float
    lam: complex
    is_real: bool
    orders: tuple[int, ...]
    shape: np.ndarray = field(repr=False)
    freq_std: float = 0.0
    zeta_std: float = 0.0
    members: tuple[Member, ...] = ()
    physical: bool = True
    why: str = ""

    @property
    def count(self) -> int:
        """Number of orders at which the pole is found (its support)."""
        return len(self.orders)

    def to_json(self) -> dict[str, Any]:
        """A ``clusters`` entry of ``ident stabilization --json`` (``cli_json.cluster_json``)."""
        from .cli_json import cluster_json

        return cluster_json(self)


@dataclass(frozen=True)
class Clustering:
    """The outcome: every cluster of two or more poles, and the settings used.

    Attributes
    ----------
    clusters : tuple of Cluster
        Physical ones first (by frequency), then the others (by support, descending).
    distance : float
        The linkage cut-off used.
    min_support : int
        The size threshold of pairs.
    resolution_hz : float
    candidates : int
        Poles left after steps 1 and 3.
    min_support_real : int
        The size threshold of real poles.
    """

    clusters: tuple[Cluster, ...]
    distance: float
    min_support: int
    resolution_hz: float
    candidates: int
    min_support_real: int = 3

    @property
    def physical(self) -> tuple[Cluster, ...]:
        """The physical clusters, by frequency."""
        return tuple(c for c in self.clusters if c.physical)

    def settings_json(self) -> dict[str, Any]:
        """The settings, for ``--json``."""
        return {"distance": self.distance, "min_support": self.min_support,
                "min_support_real": self.min_support_real,
                "resolution_hz": self.resolution_hz, "candidates": self.candidates}


def signed_rate(lam: complex, dt: float) -> float:
    """Decay rate ``-ln|lambda| / (2 pi dt)`` of a real pole, in Hz (negative if unstable)."""
    return -math.log(max(abs(lam), 1e-300)) / (2 * math.pi * dt)


def pole_distance(f: np.ndarray, z: np.ndarray, shapes: np.ndarray, real: np.ndarray,
                  order: np.ndarray, resolution: float) -> np.ndarray:
    """The matrix of step 2 (``NEVER`` between poles of one order or of different kinds).

    ``f`` holds pairs' frequencies and real poles' signed rates; a rate below
    ``resolution`` counts as ``resolution``.

    Examples
    --------
    >>> f, z = np.array([10.0, 10.1, 10.0]), np.array([0.02, 0.02, 0.03])
    >>> s = np.ones((3, 2), dtype=complex)
    >>> d = pole_distance(f, z, s, np.zeros(3, bool), np.array([1, 2, 1]), 0.0)
    >>> [round(float(x), 4) for x in d[0]]
    [0.0, 0.0099, 1000.0]
    """
    f = np.where(real, np.maximum(f, resolution), f)
    unit = shapes / np.maximum(np.linalg.norm(shapes, axis=1, keepdims=True), 1e-300)
    mac = np.abs(unit.conj() @ unit.T) ** 2
    scale = np.maximum(np.maximum(np.abs(f)[:, None], np.abs(f)[None, :]), 1e-300)
    d = (np.abs(f[:, None] - f[None, :]) / scale + np.abs(z[:, None] - z[None, :])
         + np.clip(1.0 - mac, 0.0, None))
    d[real[:, None] != real[None, :]] = NEVER
    d[order[:, None] == order[None, :]] = NEVER
    np.fill_diagonal(d, 0.0)
    return d


def two_groups(values: np.ndarray) -> float:
    """The split point of a one-dimensional two-means clustering (the midpoint of the centres).

    Examples
    --------
    >>> round(two_groups(np.array([1.0, 1.2, 0.9, 9.0, 10.0])), 4)
    5.2667
    """
    v = np.asarray(values, dtype=float)
    lo, hi = float(v.min()), float(v.max())
    if lo == hi:
        return lo
    centres = np.array([lo, hi])
    for _ in range(100):
        upper = np.abs(v - centres[0]) > np.abs(v - centres[1])
        new = np.array([v[~upper].mean(), v[upper].mean()])
        if np.allclose(new, centres):
            break
        centres = new
    return float(centres.mean())


def robust_cut(log_distances: np.ndarray) -> float:
    """Reynders et al.'s cut ``mean + 2 std`` of the recurring poles' log distances, with
    the median and the scaled median absolute deviation (``1.4826 MAD``) in place of the
    mean and the standard deviation.

    The lower tail of those distances (poles that repeat almost exactly from one order
    to the next, down to 1e-5) is long on a rig's data and inflated the plain standard
    deviation two- to threefold, so the cut grew with how exactly the best poles
    repeat rather than with how far a physical pole's members spread (seeds 2 and 3 of
    the simulated rig: 0.044 and 0.053, which held a drifting artefact together).

    Examples
    --------
    >>> ln = np.log([1e-3, 2e-3, 1.5e-3, 1e-3, 2e-3, 1.2e-3, 1.8e-3, 1e-5])
    >>> round(robust_cut(ln), 4), round(math.exp(ln.mean() + 2 * ln.std()), 4)
    (0.0032, 0.0217)
    """
    v = np.asarray(log_distances, dtype=float)
    med = float(np.median(v))
    mad = 1.4826 * float(np.median(np.abs(v - med)))
    return math.exp(med + 2.0 * mad)


def cluster_poles(poles: Sequence[Sequence[Any]], dt: float, samples: int,
                  options: ClusterOptions | None = None) -> Clustering:
    """Cluster the poles of a stabilisation diagram and mark the physical clusters.

    Parameters
    ----------
    poles : sequence of sequence of Pole
        Per order, the diagram's poles (each with ``order``, ``lam``, ``freq_hz``,
        ``zeta``, ``shape``, ``is_real``).
    dt : float
        Sample period (s).
    samples : int
        Record length ``K`` (for the default resolution ``6 / (K dt)``).
    options : ClusterOptions, optional

    Returns
    -------
    Clustering
    """
    from scipy.cluster.hierarchy import fcluster, linkage
    from scipy.spatial.distance import squareform

    options = options or ClusterOptions()
    res = (RESOLUTION_CYCLES / (samples * dt) if options.resolution_hz is None
           else float(options.resolution_hz))
    flat = []
    for k, order_poles in enumerate(poles):
        for i, p in enumerate(order_poles):
            if p.is_real:
                rate = signed_rate(p.lam, dt)
                if rate >= 0 or rate > -res:
                    flat.append((k, i, p, rate, 0.0))
            elif p.zeta > 0:
                flat.append((k, i, p, p.freq_hz, p.zeta))
    if len(flat) < 2:
        return Clustering((), float(options.distance or CUT_BOUNDS[0]),
                          int(options.min_support or 3), res, len(flat))
    f = np.array([x[3] for x in flat])
    f = np.where([x[2].is_real for x in flat], np.maximum(f, res), f)  # rates floored at res
    z = np.array([x[4] for x in flat])
    real = np.array([x[2].is_real for x in flat])
    order = np.array([x[2].order for x in flat])
    m = max(len(x[2].shape) for x in flat)
    shapes = np.zeros((len(flat), m), dtype=complex)
    for j, x in enumerate(flat):
        shapes[j, :len(x[2].shape)] = x[2].shape
    d = pole_distance(f, z, shapes, real, order, res)
    near = np.full(len(flat), np.inf)
    gap = np.abs(order[:, None] - order[None, :])
    window = (gap >= 1) & (gap <= 2)
    for j in range(len(flat)):
        if window[j].any():
            near[j] = d[j, window[j]].min()
    log_near = np.log(np.clip(near, 1e-9, NEVER))
    finite = near < NEVER
    split = two_groups(log_near[finite]) if finite.any() else -np.inf
    tight = finite & (log_near <= split)
    if options.distance is not None:
        cut = float(options.distance)
    elif tight.sum() >= 2:
        cut = float(np.clip(robust_cut(log_near[tight]), *CUT_BOUNDS))
    else:
        cut = CUT_BOUNDS[0]
    # never stricter than the cut: a very tight group must not shed physical poles
    likely = finite & (log_near <= max(split, math.log(cut)))
    idx = np.flatnonzero(likely)
    if len(idx) < 2:
        return Clustering((), cut, int(options.min_support or 3), res, len(idx))
    tree = linkage(squareform(d[np.ix_(idx, idx)], checks=False), "average")
    labels = fcluster(tree, cut, "distance")
    groups = []
    for lab in np.unique(labels):
        mem = idx[labels == lab]
        fm, zm = float(np.median(f[mem])), float(np.median(z[mem]))
        best: dict[int, tuple[float, int]] = {}
        for j in mem:  # one pole per order: the one nearest the medians
            key = int(order[j])
            score = abs(f[j] - fm) / max(abs(fm), res, 1e-300) + abs(z[j] - zm)
            if key not in best or score < best[key][0]:
                best[key] = (score, j)
        mem = np.array(sorted(j for _, j in best.values()), dtype=int)
        if len(mem) >= 2:
            groups.append(mem)
    needs = {}
    for kind in (False, True):  # pairs, real poles
        supports = [len(g) for g in groups if bool(real[g[0]]) == kind] or [1]
        needs[kind] = (int(options.min_support) if options.min_support is not None
                       else max(3, math.ceil(SUPPORT_SHARE * max(supports) - 1e-9)))
    clusters = []
    for mem in groups:
        clusters.append(_make_cluster(mem, flat, f, z, order, res, cut, needs[bool(real[mem[0]])]))
    clusters = _without_shadows(clusters, cut, res)
    phys = sorted((c for c in clusters if c.physical), key=lambda c: (c.freq_hz, c.is_real))
    rest = sorted((c for c in clusters if not c.physical), key=lambda c: -c.count)
    return Clustering(tuple(phys + rest), cut, needs[False], res, int(len(idx)), needs[True])


def _make_cluster(mem, flat, f, z, order, res, cut, need) -> Cluster:
    fs, zs = f[mem], z[mem]
    real = bool(flat[mem[0]][2].is_real)
    fm, zm = float(np.median(fs)), float(np.median(zs))
    f_std = float(np.std(fs, ddof=1)) if len(mem) > 1 else 0.0
    z_std = float(np.std(zs, ddof=1)) if len(mem) > 1 else 0.0
    rep = min(mem, key=lambda j: abs(f[j] - fm) / max(abs(fm), res, 1e-300) + abs(z[j] - zm))
    top = max(mem, key=lambda j: order[j])
    rel = f_std / max(abs(fm), res if real else 0.0, 1e-300)
    z_rel = 0.0 if real else z_std / max(abs(zm), 1e-300)
    if len(mem) < need:
        physical, why = False, f"found at {len(mem)} orders, fewer than {need}"
    elif rel > cut or z_rel > DAMPING_SPREAD * cut:
        physical, why = False, (f"spread too wide (frequency {100 * rel:.2g}%, damping "
                                f"{100 * z_rel:.2g}%; limits {100 * cut:.2g}% and "
                                f"{100 * DAMPING_SPREAD * cut:.2g}%)")
    else:
        physical, why = True, f"found at {len(mem)} orders (at least {need}), tight"
    members = tuple(Member(int(order[j]), int(flat[j][1]), float(flat[j][2].freq_hz),
                           float(flat[j][2].zeta), complex(flat[j][2].lam)) for j in mem)
    # a real pole is reported by its rate (the diagram's "frequency"), damping 1
    freq = float(np.median([flat[j][2].freq_hz for j in mem])) if real else fm
    return Cluster(freq, 1.0 if real else zm, complex(flat[rep][2].lam), real,
                   tuple(int(order[j]) for j in mem), flat[top][2].shape, f_std,
                   0.0 if real else z_std, members, physical, why)


def _without_shadows(clusters: list[Cluster], cut: float, res: float) -> list[Cluster]:
    """Step 5b: of two physical clusters of the same kind whose medians are within the cut
    distance (frequency and damping), the one found at fewer orders is not physical.

    A nonlinear rig's mode can come out as two nearby poles at the same orders (the
    linear model spends two poles on a resonance whose frequency moves with the
    amplitude); only one is the physical pole, the best-supported.
    """
    out = list(clusters)
    ranked = sorted(range(len(out)), key=lambda i: -out[i].count)
    for pos, i in enumerate(ranked):
        c = out[i]
        if not c.physical:
            continue
        for j in ranked[:pos]:
            o = out[j]
            if not o.physical or o.is_real != c.is_real:
                continue
            fc, fo = (max(c.freq_hz, res), max(o.freq_hz, res)) if c.is_real else (
                c.freq_hz, o.freq_hz)
            d = abs(fc - fo) / max(fc, fo, 1e-300) + abs(c.zeta - o.zeta)
            if d <= cut:
                out[i] = dataclasses.replace(c, physical=False, why=(
                    f"{c.why}, but within the cut distance of the pole at {o.freq_hz:.4g} Hz, "
                    f"found at more orders ({o.count}): the same physical pole"))
                break
    return out


def significance_share(delta_mean: float) -> float:
    """The default smallest MRM share of a kept mode: a tenth of the model's unexplained
    output (its mean prediction-error ratio, eq 40), within [0.01, 0.1].

    A mode whose response is small beside what the model leaves unexplained (noise,
    nonlinearity) cannot be told from it; on clean data the floor 1 % applies.

    Examples
    --------
    >>> [round(significance_share(d), 4) for d in (0.002, 0.39, 3.0)]
    [0.01, 0.039, 0.1]
    """
    value = 0.1 * float(delta_mean) if math.isfinite(delta_mean) else SIGNIFICANCE[1]
    return float(min(max(value, SIGNIFICANCE[0]), SIGNIFICANCE[1]))


def with_significance(grouped: Clustering, shares: dict[int, float],
                      fraction: float | dict[int, float]) -> Clustering:
    """Mark the physical clusters whose MRM share is below ``fraction`` as not physical.

    Parameters
    ----------
    grouped : Clustering
    shares : dict
        Index into ``grouped.clusters`` -> MRM (eq 26) of the cluster's mode as a share of
        the largest mode's, in a model of one of its orders.
    fraction : float or dict
        Smallest share kept (or one per cluster index).
    """
    out = []
    for i, c in enumerate(grouped.clusters):
        share = shares.get(i)
        limit = fraction.get(i, 0.0) if isinstance(fraction, dict) else fraction
        if c.physical and share is not None and share < limit:
            c = dataclasses.replace(c, physical=False, why=(
                f"{c.why}, but its MRM is {100 * share:.3g}% of the largest mode's (below "
                f"{100 * limit:.3g}%)"))
        elif c.physical and share is not None:
            c = dataclasses.replace(c, why=f"{c.why}; MRM {100 * share:.3g}% of the largest")
        out.append(c)
    phys = sorted((c for c in out if c.physical), key=lambda c: (c.freq_hz, c.is_real))
    rest = sorted((c for c in out if not c.physical), key=lambda c: -c.count)
    return dataclasses.replace(grouped, clusters=tuple(phys + rest))
