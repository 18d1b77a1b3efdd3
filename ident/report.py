"""Readable text tables for ``ident``'s commands, laid out like the paper's tables."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .data import Dataset
from .fit import FitResult
from .model_file import Model
from .stability_diagram import StabilizationDiagram
from .validate import Validation
from .workflow import ModeTable, Reduction


def _num(x: float | None, width: int = 8, digits: int = 4) -> str:
    if x is None:
        return "-".rjust(width)
    if not np.isfinite(x):
        return str(x).rjust(width)
    if x != 0 and (abs(x) >= 1e5 or abs(x) < 1e-3):
        text = f"{x:.{digits - 1}e}"
        # keep a space between columns: fewer digits when the exponent form is wide
        while len(text) >= width and digits > 1:
            digits -= 1
            text = f"{x:.{digits - 1}e}"
        return text.rjust(width)
    return f"{x:.{digits}f}".rjust(width)


def _window(data: Dataset) -> str:
    return (f"{data.samples} samples ({data.duration:.3f} s from {data.start:.3f} s of "
            f"{data.path})")


def _deltas(names: Sequence[str], delta: np.ndarray, mean: float) -> list[str]:
    lines = [f"  {name:<16}{_num(float(d))}" for name, d in zip(names, delta, strict=True)]
    lines.append(f"  {'mean':<16}{_num(mean)}")
    return lines


def _stability(res: FitResult) -> str:
    unstable = res.modal.unstable_modes()
    text = f"{res.n_real}/{'Y' if res.stable else 'N'}"
    if unstable:
        text += ", " + ", ".join(
            f"lambda_{mode.label} = {mode.lam.real:.4f}"
            + (f" +- j{abs(mode.lam.imag):.5f}" if mode.is_pair else "")
            for mode in unstable)
    return text


def _std(spread, label: str, attr: str, width: int, digits: int) -> str:
    """A standard deviation cell, ``-`` when unknown."""
    s = (spread or {}).get(label)
    value = getattr(s, attr, None) if s is not None else None
    return _num(value, width, digits) if value is not None else f"{'-':>{width}}"


def mode_lines(res: FitResult) -> list[str]:
    """The modal table of one fit: label, lambda, |lambda|, f, zeta (and their standard
    deviations from data segments, when computed)."""
    spread = getattr(res, "spread", None)
    head = f"  {'mode':<7}{'lambda':>24}{'|lambda|':>10}{'f (Hz)':>10}{'zeta':>9}"
    if spread is not None:
        head += f"{'sd f':>9}{'sd zeta':>9}"
    lines = [head]
    for mode in res.modal.modes:
        lam = f"{mode.lam.real:.6f}{mode.lam.imag:+.6f}j" if mode.is_pair else \
            f"{mode.lam.real:.6f}"
        line = (f"  {mode.label:<7}{lam:>24}{mode.abs:>10.6f}"
                f"{_num(mode.freq_hz, 10, 3)}{_num(mode.zeta, 9, 4)}")
        if spread is not None:
            line += _std(spread, mode.label, "freq_std", 9, 3) + \
                _std(spread, mode.label, "zeta_std", 9, 4)
        lines.append(line)
    if spread is not None:
        s = next(iter(spread.values()), None)
        count = s.segments if s is not None else 0
        lines.append(f"  sd: standard deviations from {count} independent data segments"
                     if count else "  sd: the data are too short for independent segments")
    return lines


def fit_text(res: FitResult, data: Dataset) -> str:
    """``ident fit`` output."""
    src = res.model.source
    extras = [what for what, on in (("D estimated", src.get("estimate_d")),
                                    ("initial state estimated", src.get("estimate_x0"))) if on]
    prep = res.prep.options.preset if res.prep.options.enabled else "none"
    refined = src.get("prediction_refinement")
    if refined is not None:
        extras.append("focus prediction: refined for one-step prediction" if refined["refined"]
                      else "focus prediction: no refinement improved ORSE's model (kept)")
    lines = [f"ORSE model: order {res.order}, block rows {res.block_rows}, {_window(data)}",
             f"sample rate {1 / data.dt:g} Hz; preprocessing {prep}"
             + "".join(f"; {e}" for e in extras),
             "prediction-error ratios (eq 40, preprocessed data) and fit percent:"]
    lines += [f"  {name:<16}{_num(float(d))}{_num(float(f), 9, 2)}" for name, d, f in
              zip(res.model.outputs, res.delta, res.fit_percent, strict=True)]
    lines.append(f"  {'mean':<16}{_num(res.delta_mean)}")
    lines.append(f"real eigenvalues / stable: {_stability(res)}")
    lines += mode_lines(res)
    sv = ", ".join(f"{v:.4g}" for v in res.singular_values[: min(len(res.singular_values),
                                                                  res.order + 4)])
    lines.append(f"leading singular values of R: {sv}")
    return "\n".join(lines)


def sweep_text(results: Sequence[FitResult], data: Dataset) -> str:
    """``ident sweep`` output, like the paper's Tables 2-4."""
    names = results[0].model.outputs
    head = f"{'n':>4}{'q':>5}" + "".join(f"{'delta_' + str(i + 1):>9}" for i in range(len(names)))
    lines = [f"prediction errors, {_window(data)}",
             "outputs: " + ", ".join(f"{i + 1} = {n}" for i, n in enumerate(names)),
             head + f"{'mean':>9}  real/stable"]
    for res in results:
        cells = "".join(_num(float(d), 9) for d in res.delta)
        lines.append(f"{res.order:>4}{res.block_rows:>5}{cells}{_num(res.delta_mean, 9)}  "
                     f"{_stability(res)}")
    return "\n".join(lines)


def svd_text(values: np.ndarray, q: int, data: Dataset) -> str:
    """``ident svd`` output."""
    lines = [f"singular values of YY'-YU'(UU')+UY', q = {q}, {_window(data)}"]
    lines += [f"  {i + 1:>4}  {v:.6g}" for i, v in enumerate(values)]
    return "\n".join(lines)


def modes_text(table: ModeTable, model: Model) -> str:
    """``ident modes`` output, like the paper's Tables 5, 7, 9."""
    scaled = "the fit's scaled units" if model.source.get("preprocess", {}).get("scales") \
        else "the outputs' units"
    spread = getattr(table, "spread", None)
    head = (f"  {'mode':<7}{'MRM/rank':>14}{'MSV/rank':>16}{'f (Hz)':>10}{'zeta':>9}"
            f"{'|lambda|':>10}")
    if spread is not None:
        head += f"{'sd f':>9}{'sd zeta':>9}"
    lines = [f"modes of the order-{model.n} model (MRM and MSV in {scaled})", head]
    for i, mode in enumerate(table.modal.modes):
        mrm = f"{_num(float(table.mrm[i]), 9)}/{table.mrm_rank[i]:<3}"
        msv = f"{_num(float(table.msv[i]), 10)}/{table.msv_rank[i]:<3}"
        line = (f"  {mode.label:<7}{mrm:>14}{msv:>16}{_num(mode.freq_hz, 10, 3)}"
                f"{_num(mode.zeta, 9)}{mode.abs:>10.6f}")
        if spread is not None:
            line += _std(spread, mode.label, "freq_std", 9, 3) + \
                _std(spread, mode.label, "zeta_std", 9, 4)
        lines.append(line)
    if table.hankel.size:
        hsv = ", ".join(f"{v:.4g}" for v in table.hankel)
        lines.append(f"Hankel singular values of the stable part: {hsv}")
    else:
        lines.append("no stable modes, so no Hankel singular values")
    return "\n".join(lines)


def reduce_text(red: Reduction, model: Model) -> str:
    """``ident reduce`` output, like the paper's Tables 6, 8, 10."""
    m = model.m
    lines = [f"kept modes: {', '.join(red.kept)} (order {red.order}); update: {red.update}",
             "outputs: " + ", ".join(f"{i + 1} = {n}" for i, n in enumerate(model.outputs)),
             f"  {'model':<10}{'n':>4}" + "".join(f"{'delta_' + str(i + 1):>9}"
                                                  for i in range(m)) + f"{'mean':>9}"]
    for name, order, v in red.rows:
        cells = "".join(_num(float(d), 9) for d in v.delta)
        lines.append(f"  {name:<10}{order:>4}{cells}{_num(v.delta_mean, 9)}")
    if red.reasons:
        lines.append("modes:")
        lines += [f"  {r.label:<7}{'real' if r.freq_hz is None else f'{r.freq_hz:.4g} Hz':>10}"
                  f"  {r.why}" for r in red.reasons]
    return "\n".join(lines)


_SYMBOL = {"new": "o", "frequency": "f", "damping": "d", "shape": "v", "stable": "s"}


def _clustering_line(sd: StabilizationDiagram) -> str:
    c = sd.clustering
    if c is None:
        return f"physical: found at {sd.min_count} or more orders"
    return (f"physical: clusters in frequency, damping and mode shape (cut-off distance "
            f"{c.distance:.3g}) found at {c.min_support} or more orders ({c.min_support_real} "
            f"for real poles), tight, and significant by MRM")


def stabilization_text(sd: StabilizationDiagram, data: Dataset) -> str:
    """``ident stabilization`` output: the physical poles, then the diagram row by row."""
    tol = sd.tolerances
    lines = [f"stabilisation diagram, orders {sd.orders[0]}-{sd.orders[-1]}, block rows "
             f"{sd.block_rows}, {_window(data)}",
             f"classes: frequency within {100 * tol.freq:g}%, damping within "
             f"{100 * tol.damping:g}%, MAC above {tol.mac:g} from one order to the next",
             _clustering_line(sd),
             f"physical poles ({len(sd.clusters)}; sd: spread of the cluster across orders):",
             f"  {'f (Hz)':>10}{'zeta':>9}{'kind':>6}{'orders':>8}{'sd f':>9}{'sd zeta':>9}"]
    for c in sd.clusters:
        sd_f = f"{'-':>9}" if c.is_real else _num(c.freq_std, 9, 3)
        sd_z = f"{'-':>9}" if c.is_real else _num(c.zeta_std, 9, 4)
        lines.append(f"  {_num(c.freq_hz, 10, 3)}{_num(c.zeta, 9)}"
                     f"{'real' if c.is_real else 'pair':>6}{c.count:>8}{sd_f}{sd_z}")
    lines.append("poles by order, frequency (Hz) and class: o new, f stable frequency, d and "
                 "damping, v and mode shape, s all three; r real; * physical:")
    for n, poles in zip(sd.orders, sd.poles, strict=True):
        cells = "  ".join(f"{p.freq_hz:.4g}{'r' if p.is_real else ''}{_SYMBOL[p.cls]}"
                          f"{'*' if p.cluster is not None else ''}" for p in poles)
        lines.append(f"  {n:>4}  {cells}")
    return "\n".join(lines)


def validate_text(result: Validation, model: Model, data: Dataset) -> str:
    """``ident validate`` output."""
    horizon = getattr(result, "horizon", float("inf"))
    how = "simulation" if horizon == float("inf") else f"{int(horizon)}-step-ahead prediction"
    lines = [f"order-{model.n} model ({how}) against {_window(data)}",
             f"  {'output':<16}{'delta':>8}{'fit %':>9}"]
    for name, d, f in zip(model.outputs, result.delta, result.fit_percent, strict=True):
        lines.append(f"  {name:<16}{_num(float(d))}{_num(float(f), 9, 2)}")
    lines.append(f"  {'mean':<16}{_num(result.delta_mean)}")
    return "\n".join(lines)


def frf_text(measured, data: Dataset) -> str:
    """``ident frf`` output: per pair, the response at the frequencies of highest gain."""
    f = measured.freqs_hz
    lines = [f"measured frequency response (H1, Welch: {measured.segment}-sample segments, "
             f"{measured.averages} averages, resolution {f[1] - f[0]:.4g} Hz), {_window(data)}"]
    for j, u in enumerate(measured.inputs):
        for i, y in enumerate(measured.outputs):
            h = np.abs(measured.H[:, i, j])
            coh = measured.coherence[:, i, j]
            lines.append(f"  {y} / {u}: mean coherence {np.nanmean(coh[1:]):.3f}; peaks "
                         "(Hz, dB, coherence):")
            inner = np.flatnonzero((h[1:-1] > h[:-2]) & (h[1:-1] >= h[2:])) + 1
            top = inner[np.argsort(h[inner])[::-1][:5]] if inner.size else []
            for k in sorted(top):
                lines.append(f"    {f[k]:>9.3f}{20 * np.log10(max(h[k], 1e-300)):>9.2f}"
                             f"{coh[k]:>8.3f}")
    return "\n".join(lines)
