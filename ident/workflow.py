"""A saved model meets data: rank its modes, reduce and update it, validate it.

These are the steps ``ident modes``, ``ident reduce`` and ``ident validate`` run (and
``rig reproduce`` calls) on a model file and a recording. The data are
preprocessed the way the model's fit preprocessed its data, as recorded in
``model.source["preprocess"]`` (including the fit's scale factors), so rankings
and updates happen in the fit's scaled units, as in the paper's Tables 5-10; the
resulting models are stored in volts again.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .auto import AutoOptions, Reason, auto_select
from .errors import DataError, LabelError, ModelFileError
from .modal import ModalForm, modal_form
from .model_file import Model, model_from_modal
from .orse import as_signals, default_block_rows
from .preprocess import PreprocessOptions, PreprocessResult, prepare_input, preprocess
from .ranking import hankel_singular_values, mrm, msv, ranks
from .reduce import reduce_modes, select_by_rank
from .stability_diagram import StabilizationDiagram
from .stabilize import stabilize as stabilize_modal
from .lstsq import solve_input_matrix
from .update import update_c
from .validate import Validation, validate

#: how ``reduce_model`` may choose modes (besides a list of labels)
RANKINGS = ("mrm", "msv", "auto")
#: initial-state choices of the validations and the B update
X0_CHOICES = ("zero", "estimate")


def recorded_options(model: Model) -> PreprocessOptions:
    """The preprocessing recorded in the model's source; none when it records nothing."""
    data = model.source.get("preprocess")
    if not isinstance(data, dict):
        return PreprocessOptions.off()
    return PreprocessOptions.from_dict(data)


def prepare(model: Model, u: np.ndarray, y: np.ndarray,
            options: PreprocessOptions | None = None) -> PreprocessResult:
    """Preprocess ``(u, y)`` as the model's fit did (or with ``options``)."""
    u, y = as_signals(u, y)
    if y.shape[1] != model.m or u.shape[1] != model.r:
        raise DataError(f"the data have {u.shape[1]} input(s) and {y.shape[1]} output(s), the "
                        f"model {model.r} and {model.m}")
    return preprocess(u, y, model.dt, options or recorded_options(model))


def model_modal(model: Model, stabilize: bool = False) -> ModalForm:
    """The model's modal form, optionally stabilised (real eigenvalue -> 1, pairs reflected)."""
    modal = modal_form(model.A, model.B, model.C, model.D, model.dt)
    return stabilize_modal(modal) if stabilize else modal


@dataclass(frozen=True)
class ModeTable:
    """MRM and MSV of every mode (the paper's Tables 5, 7, 9).

    Attributes
    ----------
    modal : ModalForm
        The model's modal form (volts; stabilised if asked).
    mrm, msv : ndarray
        Per mode, in the fit's scaled units.
    mrm_rank, msv_rank : ndarray of int
        1 = most important.
    hankel : ndarray
        Hankel singular values of the stable part (scaled units).
    spread : dict or None
        Label -> :class:`ident.uncertainty.ModeSpread`, when computed
        (:func:`mode_spread`).
    """

    modal: ModalForm
    mrm: np.ndarray
    mrm_rank: np.ndarray
    msv: np.ndarray
    msv_rank: np.ndarray
    hankel: np.ndarray
    spread: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        """The ``ident modes --json`` object: :func:`ident.cli_json.modes_json`."""
        from .cli_json import modes_json

        return modes_json(self)


def mode_table(model: Model, u: np.ndarray, *, stabilize: bool = False,
               options: PreprocessOptions | None = None,
               y: np.ndarray | None = None) -> ModeTable:
    """Rank the model's modes by MRM (26) and MSV (22) for input ``u`` (K, r).

    Rankings use the fit's scale factors recorded in the model (none recorded: volts).
    ``options`` overrides the recorded preprocessing; when it computes new scale
    factors, the outputs ``y`` they come from are needed too.
    """
    if y is not None:
        as_signals(u, y)  # the refusals fit and validate make: NaNs, a constant input
    if options is None:
        options = recorded_options(model)
    elif options.scale and options.scales is None:
        if y is None:
            raise DataError("new scale factors need the outputs as well as the input")
        options = prepare(model, u, y, options).options
    u = prepare_input(u, options)
    modal = model_modal(model, stabilize)
    scales = options.scales
    scaled = modal.scale_outputs(np.asarray(scales)) if scales else modal
    a, b = mrm(scaled, u), msv(scaled, u.shape[0])
    return ModeTable(modal, a, ranks(a), b, ranks(b), hankel_singular_values(scaled))


def mode_spread(model: Model, u: np.ndarray, y: np.ndarray, *,
                options: PreprocessOptions | None = None,
                segments: int | None = None) -> dict[str, Any]:
    """Standard deviations of the model's mode frequencies and damping ratios from
    independent segments of data ``(u, y)`` (raw volts), each fitted at the order and block
    rows of the model's fit (a reduced model: its parent's), preprocessed as recorded.

    Returns
    -------
    dict
        Label -> :class:`ident.uncertainty.ModeSpread`.
    """
    from .uncertainty import segment_spread

    prep = prepare(model, u, y, options)
    src = model.source
    order = int(src.get("parent_order") or src.get("order") or model.n)
    q = int(src.get("block_rows") or default_block_rows(order))
    return segment_spread(model_modal(model), prep.u, prep.y, order, q, segments=segments)


@dataclass(frozen=True)
class Reduction:
    """A reduced (and updated) model and how the three models fit the data (Tables 6, 8, 10).

    Attributes
    ----------
    kept : list of str
        Labels of the kept modes (the original model's labels; with ``by="auto"``, a
        mode borrowed from another order of the diagram gets the next label after
        them, see :mod:`ident.auto`).
    order : int
    update : str
        ``"B"``, ``"C"`` or ``"none"``.
    rows : list of (str, int, Validation)
        ``("original" | "reduced" | "updated", order, validation)`` on the data.
    model : Model
        The final model (updated, or reduced when ``update == "none"``), in volts,
        as a real block-diagonal modal realisation.
    modal : ModalForm
        Its modal form, with the original labels.
    y : ndarray, shape (K, m)
        The preprocessed data the rows compare with (the fit's scaled units).
    scales : ndarray, shape (m,)
        The scale factors (divide ``y`` and the rows' ``y_hat`` by them for volts).
    reasons : list of Reason
        Why each mode of the original model was kept or dropped (then the borrowed
        modes', whose ``from_order`` says where they come from).
    diagram : StabilizationDiagram or None
        The stabilisation diagram ``by="auto"`` used.
    """

    kept: list[str]
    order: int
    update: str
    rows: list[tuple[str, int, Validation]]
    model: Model
    modal: ModalForm
    y: np.ndarray
    scales: np.ndarray
    reasons: list[Reason] = field(default_factory=list)
    diagram: StabilizationDiagram | None = None

    def to_json(self) -> dict[str, Any]:
        """The ``ident reduce --json`` object: :func:`ident.cli_json.reduce_json`."""
        from .cli_json import reduce_json

        return reduce_json(self)


def _listed_reasons(modal: ModalForm, keep: Sequence[str], values: np.ndarray,
                    why_kept: str, why_dropped: str) -> list[Reason]:
    top = float(np.max(values)) if values.size and np.max(values) > 0 else 1.0
    out = []
    for mode, value in zip(modal.modes, values, strict=True):
        kept = mode.label in keep
        size = f"MRM {value:.4g} is {100 * value / top:.3g}% of the largest"
        out.append(Reason(mode.label, kept, mode.freq_hz, mode.zeta, None, float(value),
                          float(value) / top, f"{why_kept if kept else why_dropped}; {size}"))
    return out


def _rank_reasons(modal: ModalForm, keep: Sequence[str], by: str, scores: np.ndarray,
                  mrm_values: np.ndarray, order: int) -> list[Reason]:
    rank = ranks(scores)
    top = float(np.max(mrm_values)) if mrm_values.size and np.max(mrm_values) > 0 else 1.0
    out = []
    for i, mode in enumerate(modal.modes):
        kept = mode.label in keep
        how = f"rank {rank[i]} by {by.upper()} ({scores[i]:.4g})"
        why = f"kept: {how}, within order {order}" if kept else \
            f"dropped: {how}, no room left in order {order}"
        out.append(Reason(mode.label, kept, mode.freq_hz, mode.zeta, None, float(mrm_values[i]),
                          float(mrm_values[i]) / top, why))
    return out


def _check_x0(x0: str) -> str:
    if x0 not in X0_CHOICES:
        raise ValueError(f"x0 must be 'zero' or 'estimate', got {x0!r}")
    return x0


def _update(final: ModalForm, u: np.ndarray, y: np.ndarray, update: str, x0: str) -> ModalForm:
    """The B (30-38, jointly with the initial state if asked) or C (39) update."""
    if update == "B":
        fit = solve_input_matrix(final, u, y, estimate_x0=x0 == "estimate")
        return dataclasses.replace(final, B=fit.B)
    return update_c(final, u, y)


def reduce_model(
    model: Model,
    u: np.ndarray,
    y: np.ndarray,
    *,
    keep: Sequence[str] | None = None,
    by: str | None = None,
    order: int | None = None,
    update: str = "B",
    stabilize: bool = False,
    options: PreprocessOptions | None = None,
    auto: AutoOptions | None = None,
    x0: str = "zero",
) -> Reduction:
    """Reduce a model in modal co-ordinates and update it (section 5), on data ``(u, y)``.

    Parameters
    ----------
    model : Model
    u, y : ndarray
        Identification data (raw volts); preprocessed as the model's fit recorded.
    keep : sequence of str, optional
        Labels to keep; or
    by : {"mrm", "msv", "auto"}, optional
        rank the modes and keep the top ones up to ``order`` states, or (``"auto"``)
        keep the modes that are stable across orders of a stabilisation diagram of
        the same data and significant by MRM (:mod:`ident.auto`; no ``order``).
    update : {"B", "C", "none"}
        Recompute the reduced input matrix (30-38), output matrix (39), or neither.
    stabilize : bool
        Stabilise before ranking and reducing (the paper sets an unstable real
        eigenvalue to 1 before Table 5).
    options : PreprocessOptions, optional
        Override the recorded preprocessing.
    auto : AutoOptions, optional
        Settings of ``by="auto"``.
    x0 : {"zero", "estimate"}
        Initial state of the compared simulations: at rest (the paper's), or the
        least-squares one (then the B update estimates it jointly with B).

    Returns
    -------
    Reduction
        With a reason for every mode of the original model.
    """
    if (keep is None) == (by is None):
        raise LabelError("give either the labels to keep, a ranking (mrm or msv) and an order, "
                         "or auto")
    if update not in ("B", "C", "none"):
        raise ValueError(f"update must be 'B', 'C' or 'none', got {update!r}")
    _check_x0(x0)
    prep = prepare(model, u, y, options)
    u = prep.u
    scales = prep.scales
    original = model_modal(model)
    rows = [("original", model.n, validate(original.scale_outputs(scales), u, prep.y, x0))]
    scaled = model_modal(model, stabilize).scale_outputs(scales)
    values = mrm(scaled, u)
    diagram = None
    if keep is not None:
        keep = list(keep)
        reduce_modes(scaled, keep)  # unknown labels fail here, before the reasons
        reasons = _listed_reasons(scaled, keep, values, "kept: listed", "dropped: not listed")
    elif by == "auto":
        q = int(model.source.get("block_rows") or default_block_rows(model.n))
        chosen = auto_select(original, values, u, prep.y, q, options=auto,
                             delta_mean=rows[0][2].delta_mean)
        keep, reasons, diagram = chosen.kept, chosen.reasons, chosen.diagram
        scaled = with_borrowed(scaled, chosen.borrowed)
        if stabilize and chosen.borrowed:
            scaled = stabilize_modal(scaled)
    else:
        if by not in ("mrm", "msv"):
            raise ValueError(f"rank by one of {', '.join(RANKINGS)}, got {by!r}")
        if order is None:
            raise ValueError("ranking needs a target order")
        scores = values if by == "mrm" else msv(scaled, u.shape[0])
        keep = select_by_rank(scaled, scores, order)
        reasons = _rank_reasons(scaled, keep, by, scores, values, order)
    reduced = reduce_modes(scaled, list(keep))
    rows.append(("reduced", reduced.n, validate(reduced, u, prep.y, x0)))
    final = reduced
    if update != "none":
        final = _update(reduced, u, prep.y, update, x0)
        rows.append(("updated", final.n, validate(final, u, prep.y, x0)))
    volts = final.scale_outputs(1.0 / scales)
    source = dict(model.source)
    source.pop("x0", None)  # the parent's initial state has the parent's order
    source.update({
        "parent_order": model.n, "kept": list(keep), "update": update, "stabilized": stabilize,
        "order": final.n, "ranking": by, "estimate_x0": x0 == "estimate",
    })
    borrowed = {r.label: r.from_order for r in reasons if getattr(r, "from_order", None)}
    if borrowed:
        source["borrowed"] = borrowed
    reduced_model = model_from_modal(volts, model.inputs, model.outputs, source)
    reduced_model = _innovation_of(reduced_model, u, prep.volts)
    return Reduction(list(keep), final.n, update, rows, reduced_model, volts, prep.y, scales,
                     reasons, diagram)


def with_borrowed(modal: ModalForm, borrowed: Sequence[Any]) -> ModalForm:
    """``modal`` with the modes ``--by auto`` took from another order of its diagram
    appended (:class:`ident.auto.Borrowed`; a real pole each)."""
    from .modal import Mode

    if not borrowed:
        return modal
    lam, b, c, modes = list(modal.lam), list(modal.B), list(modal.C.T), list(modal.modes)
    for extra in borrowed:
        modes.append(Mode(extra.label, (len(lam),), complex(extra.lam.real), None, None))
        lam.append(complex(extra.lam.real))
        b.append(np.asarray(extra.b, dtype=complex))
        c.append(np.asarray(extra.c, dtype=complex))
    return dataclasses.replace(modal, lam=np.array(lam), B=np.array(b), C=np.array(c).T,
                               modes=tuple(modes))


def _innovation_of(model: Model, u: np.ndarray, y: np.ndarray) -> Model:
    """``model`` with its Kalman gain estimated on ``(u, y)`` (volts), or as it is when the
    data cannot support one (:mod:`ident.innovation`)."""
    from .errors import IdentError
    from .innovation import innovation_model

    try:
        inn = innovation_model(model, u, y)
    except (IdentError, np.linalg.LinAlgError):
        return model
    return dataclasses.replace(model, K=inn.K, innovation_covariance=inn.covariance)


def validate_model(model: Model, u: np.ndarray, y: np.ndarray, *,
                   options: PreprocessOptions | None = None,
                   x0: str = "zero", horizon: float = math.inf
                   ) -> tuple[Validation, PreprocessResult]:
    """Compare the model's simulation (or its ``horizon``-step-ahead predictions) with data
    preprocessed as the fit recorded (eq 40).

    Parameters
    ----------
    model : Model
    u, y : ndarray
        Raw data (volts).
    options : PreprocessOptions, optional
        Override the recorded preprocessing.
    x0 : {"zero", "estimate"}
        Start the simulation (or the predictor) at rest, or from the least-squares initial
        state (of the predictions compared, for a finite ``horizon``:
        :func:`ident.innovation.estimate_predictor_x0`).
    horizon : int or math.inf
        Steps ahead: ``inf`` (the default) compares the simulation (output error); a
        whole number ``k >= 1`` the ``k``-step-ahead predictions of the model's
        innovation form (:func:`ident.innovation.predict`; the model must carry ``K``).

    Returns
    -------
    Validation, PreprocessResult
        The validation (outputs in volts; ratios, fit percent) and the preprocessed data.

    Raises
    ------
    ModelFileError
        A finite ``horizon`` for a model without a Kalman gain.
    """
    prep = prepare(model, u, y, options)
    _check_x0(x0)
    if horizon == math.inf:
        return validate(model, prep.u, prep.volts, x0), prep
    if int(horizon) != horizon or horizon < 1:
        raise DataError(f"`horizon` must be a whole number of steps, at least 1, or inf; got "
                        f"{horizon!r}", parameter="horizon")
    if not model.has_innovation:
        raise ModelFileError("the model carries no Kalman gain K, so it cannot predict "
                             "`horizon` steps ahead; refit it with ident fit (which estimates "
                             "K) or validate by simulation", parameter="horizon")
    from .innovation import estimate_predictor_x0, predict
    from .validate import compare

    # "estimate": the predictor's own least-squares initial state x(0|-1)
    start = (estimate_predictor_x0(model, model.K, prep.u, prep.volts, horizon)
             if x0 == "estimate" else None)
    y_hat = predict(model, model.K, prep.u, prep.volts, horizon, start)
    v = compare(prep.volts, y_hat)
    return dataclasses.replace(v, x0=start, horizon=int(horizon)), prep
