"""The paper's identification, end to end: preprocess (section 6), ORSE (section 3), unscale.

:func:`fit` is what ``ident fit`` runs and :func:`sweep` what ``ident sweep`` runs
(the paper's Tables 2-4). Both return :class:`FitResult` objects holding the
model in volts, its modal form and the prediction-error ratios (40) against the
data as preprocessed for the fit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from .choices import FOCUS_CHOICES
from .errors import DataError
from .modal import ModalForm
from .model_file import Model, default_names, model_from_modal
from .orse import N_SINGULAR_VALUES, OrseResult, as_signals, orse, orse_sweep
from .preprocess import PreprocessOptions, PreprocessResult, preprocess
from .validate import Validation, compare

#: eq (40) ratios above which the least-squares squared errors are used as they are; a
#: nearly exact fit's ratio is computed from its simulated output instead
SSE_RELIABLE = 1e-4


@dataclass(frozen=True)
class FitResult:
    """An identified model and how well it fits its identification data.

    Attributes
    ----------
    model : Model
        The identified model in volts as a real block-diagonal modal realisation
        (modes in the paper's order), with provenance in ``source``; built from
        ``modal`` when first asked for (``given_model`` when it is not the modal form's
        own). The range-space realisation ``A_bar, B_bar, C_bar`` is in ``orse`` (scaled
        units).
    modal : ModalForm
        Its modal form (volts), modes labelled as the paper does.
    orse : OrseResult
        The raw ORSE result, in the fit's scaled units.
    prep : PreprocessResult
        The preprocessed identification outputs and the scale factors.
    validation : Validation
        Eq (40) on the identification data (scaled units; the ratios are unit-free),
        with the model's simulated output; computed when first asked for. ``delta``,
        ``delta_mean`` and ``fit_percent`` come from the least-squares solution's
        squared errors without simulating (a sweep needs nothing else).
    spread : dict or None
        Label -> :class:`ident.uncertainty.ModeSpread` (standard deviations of each
        mode's frequency and damping from independent data segments), when asked.
    innovation : Innovation or None
        The Kalman gain and innovation covariance (also in ``model``), when asked.
    y_hat : ndarray or None
        The simulated output (scaled units) of ``model`` when it is not ORSE's own (focus
        prediction: :func:`with_prediction_focus`); ``validation`` and the ratios use it.
    """

    modal: ModalForm
    orse: OrseResult
    prep: PreprocessResult
    spread: dict[str, Any] | None = None
    innovation: Any = None
    y_hat: np.ndarray | None = None
    #: the model when it is not the modal form's own (an innovation model, a refinement)
    given_model: Model | None = field(default=None, repr=False)
    #: ``(inputs, outputs, provenance)`` of the model built from ``modal``
    recipe: tuple | None = field(default=None, repr=False, compare=False)

    @cached_property
    def model(self) -> Model:
        """The model (see the class description); built from ``modal`` when first asked
        for, as :attr:`validation` is (a sweep's rows need neither)."""
        if self.given_model is not None:
            return self.given_model
        inputs, outputs, provenance = self.recipe
        return model_from_modal(self.modal, inputs, outputs, provenance)

    @cached_property
    def validation(self) -> Validation:
        """Eq (40), the fit percent and the simulated output on the identification data."""
        return compare(self.prep.y, self.orse.y_hat if self.y_hat is None else self.y_hat)

    @cached_property
    def _ratios(self) -> tuple[np.ndarray, np.ndarray]:
        fit = self.orse.input_fit
        with np.errstate(divide="ignore", invalid="ignore"):
            delta = np.sqrt(fit.sse / fit.yy)
            percent = 100.0 * (1.0 - np.sqrt(fit.sse / fit.y_centred))
        percent[~(fit.y_centred > 0)] = np.nan
        if fit.method != "moments" or not (delta > SSE_RELIABLE).all() or self.y_hat is not None:
            # nearly exact fits: the normal equations' squared errors lose their digits
            return self.validation.delta, self.validation.fit_percent
        return delta, percent

    @property
    def order(self) -> int:
        """Model order ``n``."""
        return self.orse.order

    @property
    def block_rows(self) -> int:
        """``q``."""
        return self.orse.block_rows

    @property
    def samples(self) -> int:
        """``K``."""
        return int(self.prep.y.shape[0])

    @property
    def singular_values(self) -> np.ndarray:
        """Leading singular values of ``R`` (Figure 4)."""
        return self.orse.singular_values

    @property
    def delta(self) -> np.ndarray:
        """Eq (40) ratios per output."""
        return self._ratios[0]

    @property
    def delta_mean(self) -> float:
        """Their mean."""
        return float(np.mean(self._ratios[0]))

    @property
    def fit_percent(self) -> np.ndarray:
        """The fit percent per output (:func:`ident.validate.fit_percent`)."""
        return self._ratios[1]

    @property
    def stable(self) -> bool:
        """Every ``|lambda| < 1``."""
        return self.modal.stable

    @property
    def n_real(self) -> int:
        """Number of real eigenvalues (the paper's "No. of real lambda_i")."""
        return self.modal.n_real

    def to_json(self, n_singular_values: int = N_SINGULAR_VALUES) -> dict[str, Any]:
        """The ``ident fit --json`` object: :func:`ident.cli_json.fit_json`."""
        from .cli_json import fit_json

        return fit_json(self, n_singular_values)


def _names(u, y, inputs, outputs):
    ins, outs = default_names(u.shape[1], y.shape[1])
    return tuple(inputs) or ins, tuple(outputs) or outs


def _result(res: OrseResult, prep: PreprocessResult, dt: float, inputs, outputs,
            source: Mapping[str, Any] | None, estimate_d: bool, estimate_x0: bool) -> FitResult:
    provenance = {
        "method": "orse",
        "order": res.order,
        "block_rows": res.block_rows,
        "samples": int(prep.y.shape[0]),
        "preprocess": prep.to_dict(),
        "estimate_d": estimate_d,
        "estimate_x0": estimate_x0,
    }
    if estimate_x0:  # in the saved model's (real modal) co-ordinates
        provenance["x0"] = [float(x) for x in res.modal.real_state(res.eta0)]
    provenance.update(source or {})
    provenance["realisation"] = "real block-diagonal modal form, modes in paper order"
    modal = res.modal.scale_outputs(1.0 / prep.scales)
    out = FitResult(modal, res, prep, recipe=(tuple(inputs), tuple(outputs), provenance))
    if not (np.isfinite(modal.B).all() and np.isfinite(modal.C).all()
            and np.isfinite(modal.D).all()):
        out.model  # noqa: B018 (raises ModelFileError now, as building the model would)
    return out


def with_innovation(result: FitResult) -> FitResult:
    """``result`` with the Kalman gain and innovation covariance of its model estimated on
    its identification data (:mod:`ident.innovation`, after the fit) and stored in the model.

    When the data cannot support the estimate (too short, a diverging simulation) the
    result comes back unchanged.
    """
    from .errors import IdentError
    from .innovation import innovation_model

    x0 = result.model.source.get("x0")
    try:
        inn = innovation_model(result.model, result.prep.u, result.prep.volts,
                               x0=None if x0 is None else np.asarray(x0, dtype=float))
    except (IdentError, np.linalg.LinAlgError):
        return result
    model = dataclasses.replace(result.model, K=inn.K, innovation_covariance=inn.covariance)
    return dataclasses.replace(result, given_model=model, innovation=inn)


def with_prediction_focus(result: FitResult) -> FitResult:
    """``result`` with its innovation model refined for one-step prediction
    (:func:`ident.pem.refine_for_prediction`, from the ORSE model and its Kalman gain) and
    brought back to the real block-diagonal modal form, modes in paper order.

    The provenance records ``focus: "prediction"`` and the refinement's costs. A result
    without a Kalman gain (the data could not support it) is refined from ``K = 0``.

    Raises
    ------
    OrderError
        A model with more parameters than :data:`ident.pem.MAX_PARAMETERS` (``focus``).
    """
    from .modal import modal_decomposition
    from .pem import refine_for_prediction

    m0 = result.model
    k0 = m0.K if m0.has_innovation else np.zeros((m0.n, m0.m))
    x0 = m0.source.get("x0")
    ref = refine_for_prediction(m0.A, m0.B, m0.C, m0.D, k0, result.prep.u, result.prep.volts,
                                x0=None if x0 is None else np.asarray(x0, dtype=float),
                                estimate_d=bool(m0.source.get("estimate_d")))
    source = dict(m0.source)
    source["focus"] = "prediction"
    source["prediction_refinement"] = {
        "refined": ref.kept, "evaluations": ref.evaluations,
        "cost_before": ref.cost_before, "cost_after": ref.cost_after,
    }
    if not ref.kept:
        return dataclasses.replace(result, given_model=dataclasses.replace(m0, source=source))
    from .innovation import Innovation, _one_step_residual, _radius
    from .pem import BURN_IN

    modal, _ = modal_decomposition(ref.A, ref.B, ref.C, ref.D, m0.dt)
    new = model_from_modal(modal, m0.inputs, m0.outputs, source)
    # x_new = T x_old: T from the observability matrices of the two realisations
    obs_old = np.vstack([ref.C @ np.linalg.matrix_power(ref.A, i) for i in range(m0.n)])
    obs_new = np.vstack([new.C @ np.linalg.matrix_power(new.A, i) for i in range(m0.n)])
    t = np.linalg.lstsq(obs_new, obs_old, rcond=None)[0]
    k_new = t @ ref.K
    if ref.x0 is not None:
        source["x0"] = [float(x) for x in t @ ref.x0]
    start = None if ref.x0 is None else np.asarray(source["x0"])
    resid = _one_step_residual(new.A, new.B, new.C, new.D, k_new, result.prep.u,
                               result.prep.volts, start)
    re = np.atleast_2d(np.cov(resid[0 if start is not None else BURN_IN:].T))
    re = 0.5 * (re + re.T)
    new = dataclasses.replace(new, K=k_new, innovation_covariance=re, source=source)
    inn = Innovation(k_new, re, _radius(new.A - k_new @ new.C))
    from .simulate import simulate

    y_hat = simulate(new, result.prep.u, start) * result.prep.scales
    return dataclasses.replace(result, given_model=new, modal=modal, innovation=inn,
                               y_hat=y_hat)


def with_spread(result: FitResult, segments: int | None = None) -> FitResult:
    """``result`` with the standard deviations of its modes' frequencies and damping ratios
    from independent segments of its data (:func:`ident.uncertainty.segment_spread`)."""
    from .uncertainty import segment_spread

    spread = segment_spread(result.modal, result.prep.u, result.prep.y, result.order,
                            result.block_rows, segments=segments)
    return dataclasses.replace(result, spread=spread)


def fit(
    u: np.ndarray,
    y: np.ndarray,
    dt: float,
    order: int,
    block_rows: int | None = None,
    *,
    preprocess_options: PreprocessOptions | None = None,
    inputs: Sequence[str] = (),
    outputs: Sequence[str] = (),
    estimate_d: bool = False,
    estimate_x0: bool = False,
    source: Mapping[str, Any] | None = None,
    innovation: bool = False,
    uncertainty: bool = False,
    focus: str = "simulation",
) -> FitResult:
    """Identify a model the paper's way: section-6 preprocessing, ORSE, unscaling.

    Parameters
    ----------
    u : ndarray, shape (K, r)
        Input (volts).
    y : ndarray, shape (K, m)
        Measured outputs (volts).
    dt : float
        Sample period (s), 1/300 on the rig.
    order : int
        Model order ``n``.
    block_rows : int, optional
        ``q > n``; ``5 n`` by default (section 6).
    preprocess_options : PreprocessOptions, optional
        Default: all of the paper's steps, with the outputs named ``*strain*`` made zero
        mean. ``PreprocessOptions.off()`` disables everything.
    inputs, outputs : sequence of str
        Signal names (the rig's for 1 input and 4 outputs by default).
    estimate_d, estimate_x0 : bool
        Passed to :func:`ident.orse.orse`.
    source : mapping, optional
        Extra provenance (recording path, window) for the model file.
    innovation : bool
        Also estimate the Kalman gain and innovation covariance (:func:`with_innovation`;
        ``ident fit`` does).
    uncertainty : bool
        Also estimate each mode's frequency and damping spread from data segments
        (:func:`with_spread`; ``ident fit`` does).
    focus : {"simulation", "prediction"}
        What the model is estimated for. ``"simulation"`` (the default): ORSE's model,
        estimated for simulation (output error), with its Kalman gain fitted after it.
        ``"prediction"`` (as MATLAB's ``n4sidOptions('Focus', 'prediction')``): that
        model and gain are then refined together for one-step prediction
        (:func:`with_prediction_focus`, :mod:`ident.pem`); the result always carries a
        Kalman gain.

    Returns
    -------
    FitResult

    Raises
    ------
    OrderError, DataError
        For impossible orders or block rows, too few samples, NaNs, a constant input; an
        OrderError for a focus-prediction model too large to refine.
        A DataError for an unknown ``focus``.
    """
    if focus not in FOCUS_CHOICES:
        raise DataError(f"`focus` must be 'simulation' or 'prediction', got {focus!r}",
                        parameter="focus")
    u, y = as_signals(u, y)
    inputs, outputs = _names(u, y, inputs, outputs)
    options = preprocess_options or PreprocessOptions.for_outputs(outputs)
    prep = preprocess(u, y, dt, options)
    res = orse(prep.u, prep.y, order, block_rows, dt=dt, estimate_d=estimate_d,
               estimate_x0=estimate_x0)
    result = _result(res, prep, dt, inputs, outputs, source, estimate_d, estimate_x0)
    if innovation or focus == "prediction":
        result = with_innovation(result)
    if focus == "prediction":
        result = with_prediction_focus(result)
    if uncertainty:
        result = with_spread(result)
    return result


def sweep(
    u: np.ndarray,
    y: np.ndarray,
    dt: float,
    orders: Sequence[int],
    block_rows: int | str | None = None,
    *,
    preprocess_options: PreprocessOptions | None = None,
    inputs: Sequence[str] = (),
    outputs: Sequence[str] = (),
    estimate_d: bool = False,
    estimate_x0: bool = False,
    source: Mapping[str, Any] | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[FitResult]:
    """:func:`fit` at several orders (the paper's Tables 2-4), sharing the common work.

    Parameters
    ----------
    u, y, dt, preprocess_options, inputs, outputs, estimate_d, estimate_x0, source
        As for :func:`fit`.
    orders : sequence of int
        Model orders.
    block_rows : int or "5n", optional
        By default one ``q = 5 max(orders)`` for every order, so a single ``R`` and
        one decomposition serve them all (``bench/README.md``: the sweep costs about one fit at
        the largest order). ``"5n"`` gives each order the paper's ``q = 5 n`` (as in
        its Tables 2-4); an integer is used for every order.
    progress : callable, optional
        Called with each order when it is done.

    Returns
    -------
    list of FitResult
        One per order, each equal to :func:`fit` at that order and its ``block_rows``
        (reported in each row).
    """
    u, y = as_signals(u, y)
    inputs, outputs = _names(u, y, inputs, outputs)
    options = preprocess_options or PreprocessOptions.for_outputs(outputs)
    prep = preprocess(u, y, dt, options)
    results = orse_sweep(prep.u, prep.y, orders, block_rows, dt=dt, estimate_d=estimate_d,
                         estimate_x0=estimate_x0, progress=progress)
    return [_result(res, prep, dt, inputs, outputs, source, estimate_d, estimate_x0)
            for res in results]
