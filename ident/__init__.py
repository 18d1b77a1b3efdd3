"""flexrig's offline identifier: the paper's method on numpy/scipy arrays.

ORSE subspace identification (section 3), the modal form and its labels (eqs
19-21), mode ranking by MRM (26) and MSV (22), stabilising, reduction (27-29),
least-squares updating of the reduced input or output matrix (30-39) and
validation (40, and the fit percent), plus the model file (``docs/model-file.md``). For anyone's
data: any numbers of inputs and outputs at any sample rate, stabilisation
diagrams (:mod:`ident.stability_diagram`) and automatic mode selection (``ident.auto``).
``ident.cli`` is the command line; ``ident.data`` loads recordings and text, NPZ
and MAT files; ``ident.plots`` draws the paper's figures and the diagram;
``ident.stream`` fits a recording read piece by piece (``fit_stream``).

Public names are imported on first use (``_LAZY`` below), so ``import ident`` and
``ident --help`` import neither numpy nor scipy; a new public name goes into
``_LAZY`` (and ``__all__``), not into an import at the top.

Examples
--------
>>> import numpy as np, ident
>>> rng = np.random.default_rng(0)
>>> u = np.sign(np.sin(np.arange(600) / 40.0))[:, None]
>>> a, b, c = np.array([[0.9]]), np.array([[1.0]]), np.array([[0.5], [-0.2]])
>>> y = ident.simulate((a, b, c, np.zeros((2, 1))), u)
>>> res = ident.fit(u, y, dt=0.01, order=1, preprocess_options=ident.PreprocessOptions.off())
>>> round(float(res.modal.lam[0].real), 6), round(res.delta_mean, 9)
(0.9, 0.0)
"""

import importlib
import sys
import types
from typing import TYPE_CHECKING, Any

from ._malloc import keep_freed_memory

keep_freed_memory()  # arrays freed between passes are reused, not faulted in again

#: where each public name lives: ``ident.NAME`` imports its module on first use, so
#: ``import ident`` (and ``ident --help``) does not pay for numpy, scipy and every submodule
_LAZY = {
    "AutoOptions": "auto",
    "AutoSelection": "auto",
    "Reason": "auto",
    "auto_select": "auto",
    "jsonable": "cli_json",
    "Dataset": "data",
    "load_data": "data",
    "DataError": "errors",
    "IdentError": "errors",
    "LabelError": "errors",
    "ModelFileError": "errors",
    "OrderError": "errors",
    "ResourceError": "errors",
    "ClusterOptions": "clustering",
    "Clustering": "clustering",
    "cluster_poles": "clustering",
    "MeasuredResponse": "frf",
    "h1_estimate": "frf",
    "Innovation": "innovation",
    "innovation_model": "innovation",
    "predict": "innovation",
    "ModeSpread": "uncertainty",
    "segment_spread": "uncertainty",
    "mode_spread": "workflow",
    "FitResult": "fit",
    "fit": "fit",
    "sweep": "fit",
    "hankel_products": "hankel",
    "hankel_products_direct": "hankel",
    "ModalForm": "modal",
    "Mode": "modal",
    "freq_damping": "modal",
    "modal_form": "modal",
    "Model": "model_file",
    "load_model": "model_file",
    "model_from_modal": "model_file",
    "save_model": "model_file",
    "OrseResult": "orse",
    "orse": "orse",
    "orse_sweep": "orse",
    "singular_values": "orse",
    "PreprocessOptions": "preprocess",
    "PreprocessResult": "preprocess",
    "preprocess": "preprocess",
    "hankel_singular_values": "ranking",
    "mrm": "ranking",
    "msv": "ranking",
    "ranks": "ranking",
    "reduce_modes": "reduce",
    "select_by_rank": "reduce",
    "simulate": "simulate",
    "Cluster": "stability_diagram",
    "Pole": "stability_diagram",
    "StabilizationDiagram": "stability_diagram",
    "Tolerances": "stability_diagram",
    "mac": "stability_diagram",
    "stabilization": "stability_diagram",
    "stabilize": "stabilize",
    "StreamFit": "stream",
    "fit_stream": "stream",
    "sweep_stream": "stream",
    "update_b": "update",
    "update_c": "update",
    "Validation": "validate",
    "data_projection": "validate",
    "estimate_x0": "validate",
    "fit_percent": "validate",
    "frequency_response": "validate",
    "prediction_error": "validate",
    "validate": "validate",
    "ModeTable": "workflow",
    "Reduction": "workflow",
    "mode_table": "workflow",
    "reduce_model": "workflow",
    "validate_model": "workflow",
}

if TYPE_CHECKING:  # the names, for type checkers and readers
    from .auto import AutoOptions, AutoSelection, Reason, auto_select
    from .cli_json import jsonable
    from .data import Dataset, load_data
    from .clustering import ClusterOptions, Clustering, cluster_poles
    from .errors import (DataError, IdentError, LabelError, ModelFileError, OrderError,
                         ResourceError)
    from .frf import MeasuredResponse, h1_estimate
    from .innovation import Innovation, innovation_model, predict
    from .uncertainty import ModeSpread, segment_spread
    from .fit import FitResult, fit, sweep
    from .hankel import hankel_products, hankel_products_direct
    from .modal import ModalForm, Mode, freq_damping, modal_form
    from .model_file import Model, load_model, model_from_modal, save_model
    from .orse import OrseResult, orse, orse_sweep, singular_values
    from .preprocess import PreprocessOptions, PreprocessResult, preprocess
    from .ranking import hankel_singular_values, mrm, msv, ranks
    from .reduce import reduce_modes, select_by_rank
    from .simulate import simulate
    from .stability_diagram import (Cluster, Pole, StabilizationDiagram, Tolerances, mac,
                                    stabilization)
    from .stabilize import stabilize
    from .stream import StreamFit, fit_stream, sweep_stream
    from .update import update_b, update_c
    from .validate import (
        Validation,
        data_projection,
        estimate_x0,
        fit_percent,
        frequency_response,
        prediction_error,
        validate,
    )
    from .workflow import (ModeTable, Reduction, mode_spread, mode_table, reduce_model,
                           validate_model)

__all__ = [
    "AutoOptions", "AutoSelection", "Cluster", "DataError", "Dataset", "FitResult",
    "IdentError", "LabelError", "ModalForm", "Mode", "ModeTable", "Model", "ModelFileError",
    "OrderError", "OrseResult", "Pole", "PreprocessOptions", "PreprocessResult", "Reason",
    "ResourceError",
    "Reduction", "StabilizationDiagram", "StreamFit", "Tolerances", "Validation",
    "auto_select", "fit_stream", "sweep_stream",
    "data_projection", "estimate_x0", "fit", "fit_percent", "freq_damping",
    "frequency_response", "hankel_products", "hankel_products_direct",
    "hankel_singular_values", "jsonable", "load_data", "load_model", "mac", "modal_form",
    "mode_table",
    "model_from_modal", "mrm", "msv", "orse", "orse_sweep", "prediction_error", "preprocess",
    "ranks", "reduce_model", "reduce_modes", "save_model", "select_by_rank", "simulate",
    "singular_values", "stabilization", "stabilize", "sweep", "update_b", "update_c",
    "validate", "validate_model",
    "ClusterOptions", "Clustering", "Innovation", "MeasuredResponse", "ModeSpread",
    "cluster_poles", "h1_estimate", "innovation_model", "mode_spread", "predict",
    "segment_spread",
]


def __getattr__(name: str) -> Any:
    """Import the module of a public name on first use (PEP 562) and cache the name."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'ident' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"ident.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


class _Package(types.ModuleType):
    """``ident`` itself: a submodule named like its public function stays that function.

    Importing ``ident.fit`` (the module) sets the package attribute ``fit`` to the module;
    the eager ``from .fit import fit`` used to overwrite it with the function, and so does
    this hook, so ``ident.fit``, ``ident.orse``, ``ident.preprocess``, ``ident.simulate``,
    ``ident.stabilize`` and ``ident.validate`` are the functions whatever was imported first.
    """

    def __setattr__(self, name: str, value: Any) -> None:
        if (isinstance(value, types.ModuleType) and _LAZY.get(name) == name
                and value.__name__ == f"{__name__}.{name}"):
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
