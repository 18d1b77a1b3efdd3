"""The control section of ``rig reproduce``: is the identified model good for control?

The paper identifies and reduces the rig's model in order to design controllers, and
warns (section 6) that the 7th-order model kept by MRM "may not be acceptable for
controller design" when it drops the second vibratory mode. This section runs, on the
campaign's backend (the simulated rig by default), against the same reference, the
+-3 V square wave with a 12 s period. ``rig run controller``'s default period, 4 s, is too
short for the comparison: the simulated rig moves as fast as the paper's (its closed loop
swings the hub +-35 degrees with a period of about 2 s; P with Kp = 1 rises from 10 to 90 %
of a 6 V step in 0.55 s), but P with Kp = 1 overshoots by 22 % and settles in 2.8 s, and
within a 2 s half period an angle must be in its 2 % band by 1.6 s (the judging's last
fifth) to count as settled; at 4 s P never settles (it is still 0.6 V off at the switch)
and the LQG, at about 2 s, does not either, so there is no residual to compare. The judging's
dwell is not the obstacle: P is not done within 2 s. From 8 s on both settle:

* the paper's P feedback with Kp = 0.7 and Kp = 1;
* LQG controllers (``ident design`` with its default weights) designed from (a) the
  full identified model (Table 6's 13th-order model of data set 2, its unstable
  eigenvalues stabilised), (b) Table 6's MRM-reduced 7th-order model (I, updated B)
  and (c) its MSV-reduced one (II); and (d), when Table 6's MRM model kept the second
  vibratory mode, the paper's case itself: the same MRM ranking with the second
  vibratory mode left out, 7 states (:func:`without_second_mode_keep`, B updated);

judges every run (``rig.judging``) and decides, by the explicit rules of
:func:`verdict`, whether the paper's warning holds here. A refused design or a safety
trip is a result and is reported as such.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

import ident
from ident.design import DesignError, controller_file, default_weights, design_lqg
from rig.config import RigConfig
from rig.judging import judge_recording, switches
from rig.recording import read_recording
from rig.recording.controller_file import save_controller
from rig.references import ReferenceSpec
from rig.runner import (build_experiment, closed_loop_controller, designed_controller, execute)

from .analysis import REDUCTIONS

#: the reference every controller runs against
REFERENCE = ReferenceSpec("square", 3.0, 12.0)
#: seconds of each run (quick: two full switches)
SECONDS, QUICK_SECONDS = 36.0, 18.0
#: the verdict's tolerances: the reduced model's LQG is "as good" as the full model's when
#: its residual base-strain vibration is at most this many dB worse and its settling time
#: at most this factor longer
WORSE_DB, SLOWER = 3.0, 1.5
#: the target of docs/architecture.md's issue: the full model's LQG against P with Kp = 1
TARGET_DB = 10.0
#: the bands of the residual's breakdown, Hz: below the first bending mode, around it
#: (9.6 Hz on the simulated rig), around the second (24.6 Hz), above
BANDS_HZ = (("below 6 Hz", 0.0, 6.0), ("6-15 Hz (mode 1)", 6.0, 15.0),
            ("15-40 Hz (mode 2)", 15.0, 40.0), ("above 40 Hz", 40.0, math.inf))


@dataclass
class ControlRun:
    """One controller's run and judgement (or why there is none)."""

    key: str
    name: str
    kind: str  # "p" or "lqg"
    model: str | None = None
    order: int | None = None
    kept: list[str] = field(default_factory=list)
    refused: str | None = None
    trip: str | None = None
    recording: str | None = None
    controller_file: str | None = None
    judgement: dict[str, Any] | None = None
    poles: list[dict[str, Any]] = field(default_factory=list)
    samples: Any = None  # (t, angle, base strain, reference) for the figure
    #: why the residual is what it is (:func:`residual_breakdown`)
    breakdown: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        s = (self.judgement or {}).get("summary", {})
        return {"key": self.key, "name": self.name, "kind": self.kind, "model": self.model,
                "order": self.order, "kept": self.kept, "refused": self.refused,
                "trip": self.trip, "recording": self.recording,
                "controller_file": self.controller_file, "summary": s,
                "breakdown": self.breakdown, "closed_loop_poles": self.poles}


def _db(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or a <= 0 or b <= 0:
        return None
    return 20 * math.log10(a / b)


def run_control(analysis: Any, out: Path, backend: str, config: RigConfig, *, quick: bool,
                step: Callable[[str], None], shown: Callable[[Path], Path]) -> dict[str, Any]:
    """Design, run and judge every controller; the section's ``results.json`` object."""
    seconds = QUICK_SECONDS if quick else SECONDS
    rate = float(config.loop.rate_hz)
    data_dir, ctrl_dir = out / "control", out / "controllers"
    data_dir.mkdir(parents=True, exist_ok=True)
    ctrl_dir.mkdir(parents=True, exist_ok=True)
    runs: list[ControlRun] = [ControlRun("p0.7", "P, Kp = 0.7", "p"),
                              ControlRun("p1", "P, Kp = 1", "p")]
    for run in runs:
        gain = 0.7 if run.key == "p0.7" else 1.0
        step(f"control: {run.name} against the square reference on the {backend} backend")
        controller, describe = closed_loop_controller(gain, REFERENCE.magnitude_v,
                                                      reference=REFERENCE, rate_hz=rate)
        _execute(run, controller, describe, (), backend, config, seconds, data_dir, shown)
    fit13 = analysis.fits[2][13]
    full = ident.model_from_modal(ident.stabilize(fit13.modal), fit13.model.inputs,
                                  fit13.model.outputs, fit13.model.source)
    reductions = analysis.reductions.get("6", {})
    models = [("lqg-full", "LQG, full model", full, None)]
    for roman, key, what in (("I", "lqg-mrm", "MRM"), ("II", "lqg-msv", "MSV")):
        red = reductions.get(roman)
        if red is not None:
            models.append((key, f"LQG, {what}-reduced model ({roman})", red.model,
                           list(red.kept)))
    no2 = _without_second_mode(analysis, reductions.get("I"))
    if no2 is not None:
        models.append(("lqg-mrm-no2", "LQG, MRM-ranked model without the second vibratory mode",
                       no2.model, list(no2.kept)))
    for key, name, model, kept in models:
        run = ControlRun(key, name, "lqg", order=model.n, kept=kept or [])
        runs.append(run)
        model_path = ctrl_dir / f"{key}-model.json"
        ident.save_model(model, model_path)
        run.model = str(shown(model_path))
        step(f"control: design {name} (order {model.n})")
        try:
            design = design_lqg(model, default_weights(model.outputs))
        except DesignError as exc:
            run.refused = str(exc)
            continue
        run.poles = design.pole_table("closed_loop")
        path = ctrl_dir / f"{key}.json"
        save_controller(controller_file(design, source={"model": run.model,
                                                        "campaign": "rig reproduce"}), path)
        run.controller_file = str(shown(path))
        try:
            controller, describe, attach = designed_controller(path, REFERENCE, rate_hz=rate)
        except ValueError as exc:  # ControllerFileError: the rig refuses the file
            run.refused = str(exc)
            continue
        step(f"control: {name} against the square reference")
        _execute(run, controller, describe, attach, backend, config, seconds, data_dir, shown)
    section = {"reference": REFERENCE.describe(), "seconds": seconds, "backend": backend,
               "runs": [r.to_json() for r in runs]}
    _common_window(runs)
    section["noise_floor_v"] = _noise_floor(runs)
    section["comparison"] = _comparison(runs)
    section["verdict"] = verdict(runs, analysis)
    section["_runs"] = runs  # for the figure; removed before results.json
    return section


def without_second_mode_keep(modes: list[dict[str, Any]], roles: dict[str, str],
                             order: int) -> list[str] | None:
    """The paper's case: the modes MRM ranks highest, the second vibratory mode left out.

    Table 5's modes in MRM order (rank 1 first), each added while the states stay within
    ``order`` (a pair is two states, a real mode one; a mode that no longer fits is
    passed over), skipping the mode whose role is ``arm mode 2``: the 7th-order MRM model
    of the paper's section 6 that "will not contain the dynamics of the second vibratory
    mode". None when no mode is labelled the second vibratory mode.
    """
    second = next((k for k, v in roles.items() if str(v).startswith("arm mode 2")), None)
    if second is None:
        return None
    keep, states = [], 0
    for m in sorted(modes, key=lambda m: m["mrm_rank"]):
        size = 2 if "/" in m["label"] else 1
        if m["label"] == second or states + size > order:
            continue
        keep.append(m["label"])
        states += size
    return keep


def _without_second_mode(analysis: Any, mrm: Any) -> Any:
    """Table 6's MRM reduction redone without the second vibratory mode (B updated, the
    order-13 model of data set 2 stabilised, as Table 6), or None when Table 6's MRM
    model already lacks that mode (it is then the paper's case itself) or no mode is
    labelled so."""
    plan = REDUCTIONS["6"]
    table = analysis.tables.get(plan.modes_table, {})
    order = next(t for _, how, t in plan.models if how == "mrm")
    keep = without_second_mode_keep(table.get("modes", []), table.get("roles", {}), order)
    if keep is None or (mrm is not None and _second_mode(analysis, list(mrm.kept)) is False):
        return None
    fit = analysis.fits[plan.data_set][plan.order]
    win = analysis.windows[plan.data_set]
    return ident.reduce_model(fit.model, win.u, win.y, keep=keep, update="B",
                              stabilize=plan.stabilize)


def _execute(run: ControlRun, controller: Any, describe: dict, attachments: tuple,
             backend: str, config: RigConfig, seconds: float, data_dir: Path,
             shown: Callable[[Path], Path]) -> None:
    path = data_dir / f"{run.key}.mcap"
    path.unlink(missing_ok=True)  # the campaign's own output directory: a rerun replaces it
    exp = build_experiment(backend, config, controller, describe, duration_s=seconds, out=path,
                           attachments=attachments)
    outcome = execute(exp)
    run.recording = str(shown(path))
    if outcome.loop.trip is not None:
        run.trip = outcome.loop.trip.message
    rec = read_recording(path)
    run.judgement = judge_recording(rec)
    run.samples = (rec.t, rec.hub_angle_v, rec.base_strain_v, rec.reference_v)
    run.breakdown = residual_breakdown(rec.t, rec.reference_v, rec.base_strain_v, rec.command_v,
                                       run.judgement)


def _intervals(t: np.ndarray, ref: np.ndarray, start: Callable[[int, dict], float | None],
               judgement: dict[str, Any] | None) -> list[tuple[int, int]]:
    """(first, end) sample of each judged switch's window from ``start(j, row)`` seconds
    after the switch to the next switch (the step from rest excluded, as rig.judging)."""
    rows = (judgement or {}).get("switches", [])
    idx = np.asarray(switches(ref), dtype=int)
    out = []
    for j, row in enumerate(rows):
        s0 = start(j, row)
        if row.get("from_rest") or s0 is None:
            continue
        k0 = int(np.searchsorted(t, float(row["t_s"]) - 1e-9))
        later = idx[idx > k0]
        k1 = int(later[0]) if later.size else t.size
        k = k0 + int(np.searchsorted(t[k0:k1] - t[k0], s0 - 1e-9))
        if k1 - k > 1:
            out.append((k, k1))
    return out


def _pooled_rms(x: np.ndarray, windows: list[tuple[int, int]]) -> float | None:
    parts = [x[a:b] - np.mean(x[a:b]) for a, b in windows]
    n = sum(p.size for p in parts)
    return math.sqrt(sum(float(np.sum(p * p)) for p in parts) / n) if n else None


def residual_breakdown(t: np.ndarray, reference_v: np.ndarray, strain_v: np.ndarray,
                       command_v: np.ndarray, judgement: dict[str, Any] | None
                       ) -> dict[str, Any] | None:
    """What the judged residual (RMS from each switch's settling time to the next switch)
    is made of: the share of its variance in each of :data:`BANDS_HZ` (periodogram of each
    window, mean removed, pooled), the frequency of the largest peak, and the command's
    RMS about its mean over the same windows (a controller still moving after settling).
    None without a settled switch."""
    t = np.asarray(t, dtype=float)
    ref = np.asarray(reference_v, dtype=float)
    x = np.asarray(strain_v, dtype=float)
    windows = _intervals(t, ref, lambda j, row: row.get("settling_s"), judgement)
    if not windows:
        return None
    dt = float(np.median(np.diff(t)))
    share = dict.fromkeys((b[0] for b in BANDS_HZ), 0.0)
    total, peak, peak_f = 0.0, -1.0, None
    for a, b in windows:
        w = x[a:b] - np.mean(x[a:b])
        power = np.abs(np.fft.rfft(w)) ** 2
        f = np.fft.rfftfreq(w.size, dt)
        total += float(power.sum())
        for name, lo, hi in BANDS_HZ:
            share[name] += float(power[(f >= lo) & (f < hi)].sum())
        if power.size > 1 and float(power[1:].max()) > peak:
            peak = float(power[1:].max())
            peak_f = float(f[1 + int(np.argmax(power[1:]))])
    return {"bands": {k: (v / total if total > 0 else None) for k, v in share.items()},
            "peak_hz": peak_f,
            "command_rms_v": _pooled_rms(np.asarray(command_v, dtype=float), windows)}


def _common_window(runs: list[ControlRun]) -> None:
    """The residual of every run over one window: from the latest median settling time
    of the runs that ran to the next switch, so no run's window holds another's
    transient (the judged residual starts at each run's own settling time)."""
    settle = [_summary(r).get("settling_s") for r in runs if r.samples is not None]
    settle = [s for s in settle if s is not None]
    if not settle:
        return
    start = max(settle)
    for r in runs:
        if r.samples is None or r.breakdown is None:
            continue
        t, _, base, ref = (np.asarray(v, dtype=float) for v in r.samples)
        windows = _intervals(t, ref, lambda j, row: start, r.judgement)
        r.breakdown["common_from_s"] = start
        r.breakdown["common_rms_v"] = _pooled_rms(base, windows)


def _noise_floor(runs: list[ControlRun]) -> float | None:
    """The base strain's RMS about its mean at rest (the controllers' 0 V window at the
    start, reference NaN): the sensor noise that no controller can remove, median over
    the runs that have the window."""
    floors = []
    for r in runs:
        if r.samples is None:
            continue
        _, _, base, ref = (np.asarray(v, dtype=float) for v in r.samples)
        rest = int(np.argmax(np.isfinite(ref))) if np.any(np.isfinite(ref)) else 0
        if rest > 10:
            floors.append(float(np.std(base[:rest])))
    return float(np.median(floors)) if floors else None


def _summary(run: ControlRun) -> dict[str, Any]:
    return (run.judgement or {}).get("summary", {})


def _base(run: ControlRun) -> float | None:
    return _summary(run).get("residual_rms_v", {}).get("base_strain_v")


def _comparison(runs: list[ControlRun]) -> dict[str, Any]:
    by = {r.key: r for r in runs}
    p1, full = by.get("p1"), by.get("lqg-full")
    out: dict[str, Any] = {"target_db": TARGET_DB}
    if p1 is None or full is None or full.judgement is None:
        out["met"] = False
        out["text"] = "no run of the full model's LQG to compare"
        return out
    gain = _db(_base(p1), _base(full))
    s_p, s_f = _summary(p1).get("settling_s"), _summary(full).get("settling_s")
    settle_ok = s_f is not None and (s_p is None or s_f <= s_p + 1e-9)
    met = bool(gain is not None and gain >= TARGET_DB and settle_ok and full.trip is None)
    # beside it, the same quantity over one window for both (from the latest settling time
    # of all runs, _common_window): a controller that settles sooner is not charged for the
    # end of its own move, which its own window holds and the later one's does not
    common = _db((p1.breakdown or {}).get("common_rms_v"),
                 (full.breakdown or {}).get("common_rms_v"))
    start = (full.breakdown or {}).get("common_from_s")
    out.update({"reduction_db": gain, "settling_s": {"p1": s_p, "lqg-full": s_f},
                "settling_ok": settle_ok, "trip": full.trip, "met": met,
                "common_window_db": common, "common_from_s": start})
    out["text"] = (f"the full model's LQG reduces the residual base-strain vibration by "
                   f"{_num(gain, ' dB', 1)} against P with Kp = 1 (target >= {TARGET_DB:g} dB), "
                   f"settling in {_num(s_f, ' s')} against {_num(s_p, ' s')}"
                   f"{'' if full.trip is None else ', and tripped the safety layer'}: target "
                   f"{'met' if met else 'not met'} (decided on each run's residual from its own "
                   f"settling time, as judged; over the common window from "
                   f"{_num(start, ' s')} after each switch the reduction is "
                   f"{_num(common, ' dB', 1)})")
    return out


def _num(v: float | None, unit: str = "", digits: int = 3) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{digits}f}{unit}"


def _acceptable(run: ControlRun, full: ControlRun) -> tuple[bool, str]:
    if run.refused:
        return False, f"its design was refused ({run.refused})"
    if run.trip:
        return False, f"its run tripped the safety layer ({run.trip})"
    s, f = _summary(run), _summary(full)
    if not s or s.get("switches", 0) == 0:
        return False, "its run has no full reference switch to judge"
    if s.get("settled", 0) < s.get("switches", 0):
        return False, (f"the hub angle settled after only {s.get('settled')} of "
                       f"{s.get('switches')} switches")
    worse = _db(_base(run), _base(full))
    if worse is not None and worse > WORSE_DB:
        return False, (f"its residual base-strain vibration is {worse:.1f} dB above the full "
                       f"model's LQG (tolerance {WORSE_DB:g} dB)")
    ts, tf = s.get("settling_s"), f.get("settling_s")
    if ts is not None and tf is not None and ts > SLOWER * tf:
        return False, (f"it settles in {ts:.3f} s, more than {SLOWER:g} x the full model's "
                       f"{tf:.3f} s")
    return True, (f"no trip, every switch settled, residual base-strain vibration "
                  f"{_num(worse, ' dB', 1)} against the full model's LQG, settling "
                  f"{_num(ts, ' s')} against {_num(tf, ' s')}")


def verdict(runs: list[ControlRun], analysis: Any) -> dict[str, Any]:
    """Does the paper's warning hold: is a 7th-order MRM model without the second
    vibratory mode unfit for control?

    Rules: the full model's LQG must itself run (no refusal, no trip), else no verdict.
    The model the warning is about is the 7th-order MRM-ranked model without the second
    vibratory mode: Table 6's MRM model when it dropped that mode, else the same MRM
    ranking with that mode left out (``lqg-mrm-no2``). Its LQG is *acceptable* when its
    design is not refused, its run does not trip, every switch settles, its residual
    base-strain RMS is at most ``WORSE_DB`` dB above the full model's LQG and its
    settling time at most ``SLOWER`` x the full model's. The warning *holds* when that
    model is not acceptable; it *does not hold here* when it is. Table 6's MRM and MSV
    models are judged by the same rule beside the verdict.
    """
    by = {r.key: r for r in runs}
    full, mrm, msv = by.get("lqg-full"), by.get("lqg-mrm"), by.get("lqg-msv")
    second = _second_mode(analysis, mrm.kept if mrm else [])
    case = mrm if second is False else by.get("lqg-mrm-no2")
    out = {"key": "mrm-model-for-control", "claim": "the MRM-reduced 7th-order model without "
           "the second vibratory mode may not be acceptable for controller design (section 6)",
           "second_mode_kept": second, "case": case.key if case is not None else None}
    if full is None or full.refused or full.trip or case is None:
        out["verdict"] = "undecided"
        why = ("the full model's design was refused" if full is not None and full.refused
               else "the full model's LQG tripped the safety layer" if full is not None
               and full.trip else "no MRM-ranked model without the second vibratory mode "
               "(Table 5 names no second vibratory mode)")
        out["text"] = f"undecided: {why}"
        return out
    ok, why = _acceptable(case, full)
    out["verdict"] = "does not hold here" if ok else "holds"
    which = ("Table 6's MRM model, which dropped the second vibratory mode" if case is mrm
             else f"the MRM-ranked 7th-order model without the second vibratory mode "
                  f"(kept {', '.join(case.kept)})")
    out["text"] = (f"{out['verdict']}: the LQG of {which} is "
                   f"{'acceptable' if ok else 'not acceptable'}: {why}")
    for key, run, what in (("mrm", mrm if case is not mrm else None,
                            "Table 6's MRM model (it kept the second vibratory mode)"),
                           ("msv", msv, "Table 6's MSV model")):
        if run is not None:
            ok2, why2 = _acceptable(run, full)
            out[key] = {"acceptable": ok2, "text": why2}
            out["text"] += (f". The LQG of {what} is "
                            f"{'acceptable' if ok2 else 'not acceptable'}: {why2}")
    return out


def _second_mode(analysis: Any, kept: list[str]) -> bool | None:
    roles = analysis.tables.get("5", {}).get("roles", {})
    label = next((k for k, v in roles.items() if str(v).startswith("arm mode 2")), None)
    if label is None:
        return None
    return label in kept


def write_figure(section: dict[str, Any], path: Path) -> None:
    """Hub angle and base strain against time, every controller that ran, one figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [r for r in section["_runs"] if r.samples is not None]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    ref_drawn = False
    for r in runs:
        t, angle, base, ref = r.samples
        if not ref_drawn:
            ax1.plot(t, ref, "k--", lw=0.8, label="reference")
            ref_drawn = True
        ax1.plot(t, angle, lw=0.9, label=r.name)
        ax2.plot(t, base, lw=0.7, label=r.name)
    ax1.set_ylabel("hub angle (V)")
    ax2.set_ylabel("base strain (V)")
    ax2.set_xlabel("time (s)")
    ax1.legend(fontsize=7, loc="upper right")
    ax1.set_title(f"Controllers against the +-3 V square reference, "
                  f"{float(section['reference']['period_s']):g} s period")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def report_lines(section: dict[str, Any]) -> list[str]:
    """The report's control section (markdown)."""
    lines = ["## Control: controllers designed from the identified models", "",
             f"Every controller runs {section['seconds']:g} s on the `{section['backend']}` "
             f"backend against the same reference (square wave, +-3 V, "
             f"{float(section['reference']['period_s']):g} s period: at `rig run controller`'s "
             f"default 4 s P with Kp = 1, which settles in about 2.8 s, never settles within a "
             f"2 s half period, so no residual could be compared). Per "
             f"reference switch (the step from rest excluded): rise time (10-90 %), settling "
             f"time (2 % band around the final angle, held for the last fifth of the interval at "
             f"least), overshoot, the steady error to the "
             f"reference, the residual RMS of the base strain from settling to the next "
             f"switch, the peak command and the ticks at the command limit (medians over the "
             f"switches; the RMS pooled).", "",
             _design_text(), "",
             "| controller | model order (kept modes) | rise (s) | settling (s) | settled "
             "| overshoot (%) | steady error (V) | residual base strain RMS (V) "
             "| vs P Kp=1 (dB) | peak command (V) | ticks at limit | result |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    runs = {r["key"]: r for r in section["runs"]}
    p1 = runs.get("p1", {}).get("summary", {}).get("residual_rms_v", {}).get("base_strain_v")
    for r in section["runs"]:
        s = r["summary"] or {}
        base = (s.get("residual_rms_v") or {}).get("base_strain_v")
        if r["refused"]:
            result = f"design refused: {r['refused']}"
        elif r["trip"]:
            result = f"safety trip: {r['trip']}"
        else:
            result = "ran"
        gain = _db(p1, base) if r["key"] != "p1" else None
        lines.append(
            f"| {r['name']} | {r['order'] if r['order'] is not None else '-'}"
            f"{' (' + ', '.join(r['kept']) + ')' if r['kept'] else ''} | "
            f"{_num(s.get('rise_s'))} | {_num(s.get('settling_s'))} | "
            f"{s.get('settled', '-')}/{s.get('switches', '-')} | "
            f"{_num(s.get('overshoot_pct'), '', 1)} | {_num(s.get('error_v'))} | "
            f"{_num(base, '', 4)} | {_num(gain, '', 1)} | {_num(s.get('peak_command_v'), '', 2)} "
            f"| {s.get('limited', '-')} | {result} |")
    lines += ["", *_breakdown_lines(section, p1)]
    lines += ["", f"Target: {section['comparison']['text']}.", "",
              f"**The paper's warning** ({section['verdict']['claim']}): "
              f"{section['verdict']['text']}.", "",
              f"Rules: {_rules_text()}", "",
              "![Control](control.png)", ""]
    return lines


def _design_text() -> str:
    """The LQG designs' settings: ``ident design``'s defaults (ident.choices)."""
    from ident import choices as c

    return (f"Every LQG is `ident design` with its defaults (docs/controller-file.md): weights "
            f"{c.DEFAULT_Q_ANGLE:g} on the hub angle, {c.DEFAULT_Q_STRAIN:g} on each strain, "
            f"{c.DEFAULT_R_EFFORT:g} on the command and {c.DEFAULT_Q_INTEGRAL:g} on the integral "
            f"of the angle error, whose leak has a {c.DEFAULT_INTEGRAL_LEAK_S:g} s time constant "
            f"(a pure integrator hunts through the gear's friction and backlash after "
            f"settling); the command rolled off above {c.DEFAULT_ROLLOFF_HZ:g} Hz; the estimator "
            f"expects {c.DEFAULT_PROCESS_NOISE:g} V of disturbance with the command, "
            f"{c.DEFAULT_STATE_NOISE:g} V on every state and {c.DEFAULT_ANGLE_NOISE:g} V "
            f"({c.DEFAULT_OTHER_NOISE:g} V) of noise on the hub angle (the other outputs).")


def _breakdown_lines(section: dict[str, Any], p1: float | None) -> list[str]:
    """Why the residual is what it is: its bands, the common window, the noise floor."""
    runs = [r for r in section["runs"] if r.get("breakdown")]
    if not runs:
        return []
    common = next((r["breakdown"].get("common_from_s") for r in runs), None)
    p1_common = next((r["breakdown"].get("common_rms_v") for r in runs if r["key"] == "p1"),
                     None)
    floor = section.get("noise_floor_v")
    lines = [f"What the residual is made of: the share of its variance in each band "
             f"(from each run's own settling time, as judged), the largest peak, the "
             f"command's RMS over the same windows, and the residual over one common window "
             f"(from {_num(common, ' s')} after each switch, the latest settling time of "
             f"all runs, so that no run's window holds its own transient while another's "
             f"does not).", "",
             "| controller | " + " | ".join(b[0] for b in BANDS_HZ)
             + " | peak (Hz) | command RMS after settling (V) | common-window residual (V) "
             "| vs P Kp=1, common window (dB) |",
             "|---" * (len(BANDS_HZ) + 5) + "|"]
    for r in runs:
        b = r["breakdown"]
        shares = " | ".join(_num(100 * v if v is not None else None, "", 0)
                            + ("%" if v is not None else "") for v in b["bands"].values())
        gain = _db(p1_common, b.get("common_rms_v")) if r["key"] != "p1" else None
        lines.append(f"| {r['name']} | {shares} | {_num(b['peak_hz'], '', 2)} | "
                     f"{_num(b['command_rms_v'], '', 4)} | {_num(b.get('common_rms_v'), '', 4)}"
                     f" | {_num(gain, '', 1)} |")
    if floor is not None:
        bound = _db(p1, floor)
        lines += ["", f"The base strain's noise at rest (the controllers' 0 V window at the "
                      f"start) is {floor:.4f} V RMS: no controller can take the judged "
                      f"residual below it, so against P with Kp = 1 no more than "
                      f"{_num(bound, ' dB', 1)} is possible."]
    return lines


def _rules_text() -> str:
    text = " ".join(verdict.__doc__.split("Rules:")[1].split())
    return (text.replace("``WORSE_DB`` dB", f"{WORSE_DB:g} dB")
            .replace("``SLOWER`` x", f"{SLOWER:g} x"))


def plain_section(section: dict[str, Any]) -> dict[str, Any]:
    """The section without its in-memory samples (for results.json)."""
    return {k: v for k, v in section.items() if not k.startswith("_")}


__all__ = ["ControlRun", "REFERENCE", "plain_section", "report_lines", "run_control", "verdict",
           "without_second_mode_keep", "write_figure"]
