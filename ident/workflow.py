"""A saved model meets data: rank its modes, reduce and update it, validate it.

These are the steps ``ident modes``, ``ident reduce`` and ``ident validate`` run (and
``rig reproduce`` calls) on a model file and a recording. The data are
preprocessed the way the model's fit preprocessed its data, as recorded in
``model.source["preprocess"]`` (including the fit's scale factors), so rankings
and updates happen in the fit's scaled units, as in the paper's Tables 5-10; the
resulting models are stored in volts again.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import DataError, LabelError
from .modal import ModalForm, modal_form
from .model import Model, jsonable, model_from_modal
from .orse import as_signals
from .preprocess import PreprocessOptions, PreprocessResult, preprocess
from .ranking import hankel_singular_values, mrm, msv, ranks
from .reduce import reduce_modes, select_by_rank
from .stabilize import stabilize as stabilize_modal
from .update import update_b, update_c
from .validate import Validation, validate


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
    """

    modal: ModalForm
    mrm: np.ndarray
    mrm_rank: np.ndarray
    msv: np.ndarray
    msv_rank: np.ndarray
    hankel: np.ndarray

    def to_json(self) -> dict[str, Any]:
        """The ``ident modes --json`` object."""
        rows = []
        for i, mode in enumerate(self.modal.modes):
            rows.append({
                "label": mode.label, "freq_hz": mode.freq_hz, "zeta": mode.zeta,
                "abs": mode.abs, "mrm": float(self.mrm[i]), "mrm_rank": int(self.mrm_rank[i]),
                "msv": float(self.msv[i]), "msv_rank": int(self.msv_rank[i]),
            })
        return jsonable({"modes": rows})


def mode_table(model: Model, u: np.ndarray, *, stabilize: bool = False) -> ModeTable:
    """Rank the model's modes by MRM (26) and MSV (22) for input ``u`` (K, r).

    Rankings use the fit's scale factors recorded in the model (none recorded: volts).
    """
    u = np.asarray(u, dtype=float)
    u = u[:, None] if u.ndim == 1 else u
    modal = model_modal(model, stabilize)
    scales = recorded_options(model).scales
    scaled = modal.scale_outputs(np.asarray(scales)) if scales else modal
    a, b = mrm(scaled, u), msv(scaled, u.shape[0])
    return ModeTable(modal, a, ranks(a), b, ranks(b), hankel_singular_values(scaled))


@dataclass(frozen=True)
class Reduction:
    """A reduced (and updated) model and how the three models fit the data (Tables 6, 8, 10).

    Attributes
    ----------
    kept : list of str
        Labels of the kept modes (the original model's labels).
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
    """

    kept: list[str]
    order: int
    update: str
    rows: list[tuple[str, int, Validation]]
    model: Model
    modal: ModalForm
    y: np.ndarray
    scales: np.ndarray

    def to_json(self) -> dict[str, Any]:
        """The ``ident reduce --json`` object."""
        return jsonable({
            "kept": list(self.kept), "order": self.order, "update": self.update,
            "rows": [{"model": name, "order": order, "delta": [float(x) for x in v.delta],
                      "delta_mean": float(v.delta_mean)} for name, order, v in self.rows],
        })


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
) -> Reduction:
    """Reduce a model in modal co-ordinates and update it (section 5), on data ``(u, y)``.

    Parameters
    ----------
    model : Model
    u, y : ndarray
        Identification data (raw volts); preprocessed as the model's fit recorded.
    keep : sequence of str, optional
        Labels to keep; or
    by : {"mrm", "msv"}, optional
        rank the modes and keep the top ones up to ``order`` states.
    update : {"B", "C", "none"}
        Recompute the reduced input matrix (30-38), output matrix (39), or neither.
    stabilize : bool
        Stabilise before ranking and reducing (the paper sets an unstable real
        eigenvalue to 1 before Table 5).
    options : PreprocessOptions, optional
        Override the recorded preprocessing.

    Returns
    -------
    Reduction
    """
    if (keep is None) == (by is None):
        raise LabelError("give either the labels to keep or a ranking (mrm or msv) and an order")
    if update not in ("B", "C", "none"):
        raise ValueError(f"update must be 'B', 'C' or 'none', got {update!r}")
    prep = prepare(model, u, y, options)
    u = np.asarray(u, dtype=float)
    u = u[:, None] if u.ndim == 1 else u
    scales = prep.scales
    original = model_modal(model)
    rows = [("original", model.n, validate(original.scale_outputs(scales), u, prep.y))]
    scaled = model_modal(model, stabilize).scale_outputs(scales)
    if keep is None:
        if by not in ("mrm", "msv"):
            raise ValueError(f"rank by 'mrm' or 'msv', got {by!r}")
        if order is None:
            raise ValueError("ranking needs a target order")
        values = mrm(scaled, u) if by == "mrm" else msv(scaled, u.shape[0])
        keep = select_by_rank(scaled, values, order)
    reduced = reduce_modes(scaled, list(keep))
    rows.append(("reduced", reduced.n, validate(reduced, u, prep.y)))
    final = reduced
    if update != "none":
        final = (update_b if update == "B" else update_c)(reduced, u, prep.y)
        rows.append(("updated", final.n, validate(final, u, prep.y)))
    volts = final.scale_outputs(1.0 / scales)
    source = dict(model.source)
    source.pop("x0", None)  # the parent's initial state has the parent's order
    source.update({
        "parent_order": model.n, "kept": list(keep), "update": update, "stabilized": stabilize,
        "order": final.n, "ranking": by,
    })
    reduced_model = model_from_modal(volts, model.inputs, model.outputs, source)
    return Reduction(list(keep), final.n, update, rows, reduced_model, volts, prep.y, scales)


def validate_model(model: Model, u: np.ndarray, y: np.ndarray, *,
                   options: PreprocessOptions | None = None) -> tuple[Validation,
                                                                      PreprocessResult]:
    """Compare the model's simulation with data preprocessed as the fit recorded (eq 40).

    Returns the validation (outputs in volts) and the preprocessed data.
    """
    prep = prepare(model, u, y, options)
    u = np.asarray(u, dtype=float)
    u = u[:, None] if u.ndim == 1 else u
    return validate(model, u, prep.volts), prep
