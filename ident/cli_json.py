"""The ``--json`` objects of the ``ident`` commands (the CLI/report layer).

One function per shape, documented in ``docs/cli-json.md``: :func:`fit_json`
(``ident fit`` and each row of ``ident sweep``), :func:`svd_json`, :func:`stabilization_json`,
:func:`modes_json`, :func:`reduce_json` (with :func:`reason_json`) and
:func:`validation_json`; :func:`mode_json` is the ``modes`` list of a fit. Every
object is passed through :func:`jsonable`, so non-finite numbers become ``null`` and
``json.dumps(..., allow_nan=False)`` always succeeds (an unstable model's error ratio
may be infinite).

The library's result types keep a ``to_json()`` method that calls these functions, so
``res.to_json()`` and ``ident.cli_json.fit_json(res)`` are the same object. This module
imports no result type (it reads their attributes), so the library never depends on it
at import time.

Examples
--------
>>> import numpy as np, ident
>>> from ident.cli_json import fit_json
>>> u = np.sign(np.sin(np.arange(600) / 40.0))[:, None]
>>> y = ident.simulate((np.array([[0.9]]), np.array([[1.0]]), np.array([[0.5]]),
...                     np.zeros((1, 1))), u)
>>> obj = fit_json(ident.fit(u, y, dt=0.01, order=1,
...                          preprocess_options=ident.PreprocessOptions.off()))
>>> sorted(obj)
['block_rows', 'delta', 'delta_mean', 'focus', 'innovation', 'modes', 'n_real', 'order', \
'samples', 'singular_values', 'stable']
>>> obj["modes"][0]["label"], round(obj["modes"][0]["lambda_re"], 6)
('1', 0.9)
"""

from __future__ import annotations

from typing import Any

from .model_file import jsonable
from .orse import N_SINGULAR_VALUES

__all__ = ["N_SINGULAR_VALUES", "cluster_json", "fit_json", "frf_json", "innovation_json",
           "jsonable", "mode_json", "modes_json", "reason_json", "reduce_json",
           "stabilization_json", "svd_json", "sweep_json", "validation_json"]


def _spread_json(spread: Any, label: str) -> dict[str, Any]:
    """``freq_std``, ``zeta_std`` (null when unknown) of one mode."""
    s = (spread or {}).get(label)
    return {"freq_std": None if s is None else s.freq_std,
            "zeta_std": None if s is None else s.zeta_std}


def mode_json(modal: Any, spread: Any = None) -> list[dict[str, Any]]:
    """The ``modes`` list of ``ident fit --json``: label, lambda, |lambda|, f, zeta and the
    standard deviations of f and zeta (null when not computed, and for real modes).

    ``modal`` is an :class:`ident.ModalForm`; ``spread`` maps labels to
    :class:`ident.uncertainty.ModeSpread`.
    """
    return [
        {"label": mode.label, "lambda_re": float(mode.lam.real),
         "lambda_im": float(mode.lam.imag), "abs": mode.abs,
         "freq_hz": mode.freq_hz, "zeta": mode.zeta, **_spread_json(spread, mode.label)}
        for mode in modal.modes
    ]


def innovation_json(model: Any, innovation: Any = None) -> dict[str, Any] | None:
    """The ``innovation`` object of ``ident fit --json``: the innovation covariance and
    the predictor's spectral radius, or null when the model carries no Kalman gain."""
    if getattr(model, "K", None) is None:
        return None
    return jsonable({"covariance": model.innovation_covariance,
                     "predictor_radius": getattr(innovation, "predictor_radius", None)})


def fit_json(res: Any, n_singular_values: int = N_SINGULAR_VALUES) -> dict[str, Any]:
    """The ``ident fit --json`` object of an :class:`ident.FitResult`."""
    return jsonable({
        "order": res.order,
        "block_rows": res.block_rows,
        "samples": res.samples,
        "delta": [float(x) for x in res.delta],
        "delta_mean": float(res.delta_mean),
        "stable": res.stable,
        "n_real": res.n_real,
        "singular_values": [float(x) for x in res.singular_values[:n_singular_values]],
        "modes": mode_json(res.modal, getattr(res, "spread", None)),
        "innovation": innovation_json(getattr(res, "model", None),
                                      getattr(res, "innovation", None)),
        "focus": _focus(getattr(res, "model", None)),
    })


def _focus(model: Any) -> str:
    """What the model was estimated for (``ident fit --focus``; older models: simulation)."""
    source = getattr(model, "source", None) or {}
    return str(source.get("focus", "simulation"))


def sweep_json(results: Any) -> dict[str, Any]:
    """The ``ident sweep --json`` object: ``{"rows": [fit_json(res), ...]}``."""
    return {"rows": [fit_json(res) for res in results]}


def svd_json(values: Any, block_rows: int, samples: int) -> dict[str, Any]:
    """The ``ident svd --json`` object: ``block_rows``, ``samples`` and ``singular_values``."""
    return {"block_rows": block_rows, "samples": samples,
            "singular_values": [float(v) for v in values]}


def _pole_json(p: Any) -> dict[str, Any]:
    return {"lambda_re": p.lam.real, "lambda_im": p.lam.imag, "abs": abs(p.lam),
            "freq_hz": p.freq_hz, "zeta": p.zeta, "real": p.is_real, "class": p.cls,
            "mac": p.mac, "cluster": p.cluster}


def cluster_json(c: Any) -> dict[str, Any]:
    """One entry of the ``clusters`` (and ``rejected``) lists of ``ident stabilization
    --json``: an :class:`ident.clustering.Cluster` with its member poles."""
    return jsonable({
        "freq_hz": c.freq_hz, "zeta": c.zeta, "count": c.count, "real": c.is_real,
        "freq_std": c.freq_std, "zeta_std": c.zeta_std,
        "lambda_re": c.lam.real, "lambda_im": c.lam.imag, "orders": list(c.orders),
        "physical": c.physical, "why": c.why,
        "members": [{"order": m.order, "index": m.index, "freq_hz": m.freq_hz,
                     "zeta": m.zeta} for m in c.members]})


def stabilization_json(diagram: Any) -> dict[str, Any]:
    """The ``ident stabilization --json`` object of an :class:`ident.StabilizationDiagram`."""
    tol = diagram.tolerances
    return jsonable({
        "block_rows": diagram.block_rows, "samples": diagram.samples,
        "tolerances": {"freq": tol.freq, "damping": tol.damping, "mac": tol.mac},
        "min_count": diagram.min_count,
        "orders": [{"order": n, "poles": [_pole_json(p) for p in poles]}
                   for n, poles in zip(diagram.orders, diagram.poles, strict=True)],
        "clustering": (diagram.clustering.settings_json() if diagram.clustering is not None
                       else None),
        "clusters": [cluster_json(c) for c in diagram.clusters],
        "rejected": [cluster_json(c) for c in (diagram.clustering.clusters
                                               if diagram.clustering is not None else ())
                     if not c.physical and c.count >= 3],
        "singular_values": [float(v) for v in diagram.singular_values],
    })


def modes_json(table: Any) -> dict[str, Any]:
    """The ``ident modes --json`` object of an :class:`ident.ModeTable`."""
    rows = []
    for i, mode in enumerate(table.modal.modes):
        rows.append({
            "label": mode.label, "freq_hz": mode.freq_hz, "zeta": mode.zeta,
            "abs": mode.abs, "mrm": float(table.mrm[i]), "mrm_rank": int(table.mrm_rank[i]),
            "msv": float(table.msv[i]), "msv_rank": int(table.msv_rank[i]),
            **_spread_json(getattr(table, "spread", None), mode.label),
        })
    return jsonable({"modes": rows})


def reason_json(reason: Any) -> dict[str, Any]:
    """One entry of the ``reasons`` list of ``ident reduce --json`` (an :class:`ident.Reason`)."""
    return jsonable({"label": reason.label, "kept": reason.kept, "freq_hz": reason.freq_hz,
                     "zeta": reason.zeta, "stable_orders": reason.stable_orders,
                     "mrm": reason.mrm, "mrm_share": reason.mrm_share, "why": reason.why,
                     "cluster": getattr(reason, "cluster", None),
                     "from_order": getattr(reason, "from_order", None)})


def reduce_json(red: Any) -> dict[str, Any]:
    """The ``ident reduce --json`` object of an :class:`ident.Reduction`."""
    return jsonable({
        "kept": list(red.kept), "order": red.order, "update": red.update,
        "rows": [{"model": name, "order": order, "delta": [float(x) for x in v.delta],
                  "delta_mean": float(v.delta_mean),
                  "fit_percent": [float(x) for x in v.fit_percent]}
                 for name, order, v in red.rows],
        "reasons": [reason_json(r) for r in red.reasons],
        "clusters": ([cluster_json(c) for c in red.diagram.clusters]
                     if getattr(red, "diagram", None) is not None else None),
    })


def validation_json(v: Any) -> dict[str, Any]:
    """``{"samples", "delta", "delta_mean", "fit_percent", "horizon"}`` (``ident validate
    --json``); ``horizon`` is the prediction's steps ahead, null for the simulation."""
    horizon = getattr(v, "horizon", float("inf"))
    return jsonable({"samples": int(v.samples), "delta": [float(x) for x in v.delta],
                     "delta_mean": float(v.delta_mean),
                     "fit_percent": [float(x) for x in v.fit_percent],
                     "horizon": None if horizon == float("inf") else int(horizon)})


def frf_json(measured: Any) -> dict[str, Any]:
    """The ``ident frf --json`` object of an :class:`ident.frf.MeasuredResponse`: the
    Welch segment, the averages, the resolution, the frequencies and, per input-output
    pair, magnitude (dB), phase (degrees), real and imaginary parts and coherence."""
    import numpy as np

    pairs = []
    for j, u in enumerate(measured.inputs):
        for i, y in enumerate(measured.outputs):
            h = measured.H[:, i, j]
            pairs.append({"input": u, "output": y,
                          "magnitude_db": 20 * np.log10(np.maximum(np.abs(h), 1e-300)),
                          "phase_deg": np.degrees(np.angle(h)), "re": h.real, "im": h.imag,
                          "coherence": measured.coherence[:, i, j]})
    f = measured.freqs_hz
    return jsonable({"segment": measured.segment, "averages": measured.averages,
                     "resolution_hz": float(f[1] - f[0]) if len(f) > 1 else None,
                     "freqs_hz": f, "pairs": pairs})
