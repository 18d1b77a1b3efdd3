"""``rig reproduce``: the paper's section-6 campaign, end to end, as a report.

1. The data sets of Table 1 are recorded on the backend (the simulator by default,
   every non-ideal part on) into ``DIR/data/`` exactly as ``recordings/README.md``
   records them, or taken from ``--from DIR`` (files ``set1*.mcap`` .. ``set4*.mcap``).
2. ``rig.reproduce_analysis`` runs the identification through ``ident``'s API:
   sweeps (Tables 2-4), singular values (Figure 4), data projection and matching
   (Figures 5-10), MRM/MSV tables (5, 7, 9), reduction and updating (6, 8, 10).
3. ``rig.reproduce_figures`` writes Figures 2-12 as PNG, ``rig.reproduce_verdicts``
   tests the paper's conclusions on the numbers, and ``rig.reproduce_report`` writes
   ``DIR/report.md``; everything is also in ``DIR/results.json``.

Progress goes to standard error, one line per step (``--quiet`` silences it).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import sys
import time
from pathlib import Path
from typing import Any

import ident
import rig
from rig import (
    registry,
    reproduce_analysis,
    reproduce_campaign,
    reproduce_figures,
    reproduce_modes,
    reproduce_paper,
    reproduce_report,
    reproduce_verdicts,
)
from rig.commands import resolve
from rig.config import load_config, parse_config
from rig.errors import ConfigError, RigError

FORMAT = "flexrig.reproduce/1"


class Progress:
    """One line per step on standard error, with the time since the start."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.t0 = time.perf_counter()

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def __call__(self, text: str) -> None:
        if not self.quiet:
            print(f"rig reproduce [{self.elapsed():6.1f} s] {text}", file=sys.stderr, flush=True)


def _data_sets(args: argparse.Namespace, out: Path, step: Progress) -> tuple[dict[int, Path],
                                                                              str, str]:
    """The four recordings, and sentences saying where they came from."""
    if args.from_dir is not None:
        step(f"data sets 1-4 from {args.from_dir}")
        paths = reproduce_campaign.find(args.from_dir)
        return (paths, f"data sets 1-4 taken from `{args.from_dir}`",
                f"not written (the data sets were taken from `{args.from_dir}`)")
    backend, config = resolve(args.backend, args.config)
    data_dir = out / "data"
    paths = {}
    for ds in reproduce_campaign.DATA_SETS:
        step(f"data set {ds.number}: recording '{ds.command}' on the {backend} backend")
        paths[ds.number] = reproduce_campaign.record(ds, backend, config, data_dir)
    return (paths, f"data sets 1-4 recorded on the `{backend}` backend (config "
                   f"`{config.name}`), 10 s each",
            "the four recordings (`set1-*.mcap` .. `set4-*.mcap`); pass `--from DIR/data` "
            "to analyse them again")


def _shown(path: Path, out: Path) -> Path:
    """``path`` relative to the report's directory when it lies inside it."""
    try:
        return Path(path).resolve().relative_to(out.resolve())
    except ValueError:
        return Path(path)


def _bending(recording: Any) -> tuple[tuple[float, ...], str]:
    """The arm's reference frequencies: the simulator's modes for simulated data."""
    if recording.metadata.get("backend") != "sim":
        return reproduce_modes.reference_frequencies(None)
    config = None
    for name, text in recording.attachments.items():
        if name.endswith(".toml"):
            try:
                config = parse_config(text.decode("utf-8"), source=name)
            except (ConfigError, UnicodeDecodeError):
                config = None
            break
    cls = registry.backend_class("sim")
    modes_json = getattr(cls, "modes_json", None)
    if modes_json is None:
        return reproduce_modes.reference_frequencies(None)
    return reproduce_modes.reference_frequencies(modes_json(config or load_config("sim")))


def _save_models(analysis: reproduce_analysis.Analysis, directory: Path) -> list[str]:
    directory.mkdir(parents=True, exist_ok=True)
    used = {(s, n) for s, n in reproduce_analysis.PROJECTIONS.values()}
    used |= {(s, n) for _, s, n in reproduce_analysis.MATCHING.values()}
    used |= {(p.data_set, p.order) for p in reproduce_analysis.REDUCTIONS.values()}
    names = []
    for s, n in sorted(used):
        name = f"set{s}-n{n}.json"
        ident.save_model(analysis.fits[s][n].model, directory / name)
        names.append(name)
    for table, reductions in analysis.reductions.items():
        for roman, red in reductions.items():
            name = f"table{table}-{roman}-updated.json"
            ident.save_model(red.model, directory / name)
            names.append(name)
    return names


def reproduce(args: argparse.Namespace) -> int:
    """Run ``rig reproduce`` (arguments as ``rig.cli`` parses them); 0 on success."""
    step = Progress(bool(getattr(args, "quiet", False)))
    started = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RigError(f"cannot create the output directory {out}: {exc.strerror}") from None
    paths, data_text, data_files_text = _data_sets(args, out, step)
    recordings = {n: reproduce_campaign.read(p) for n, p in paths.items()}
    table1 = [reproduce_campaign.describe(ds, _shown(paths[ds.number], out),
                                          recordings[ds.number])
              for ds in reproduce_campaign.DATA_SETS]
    t_data = step.elapsed()

    bending = _bending(recordings[2])
    if args.quick:
        orders = dict(reproduce_analysis.QUICK_ORDERS)
    else:
        orders = {s: reproduce_analysis.FULL_ORDERS for s in (1, 2, 4)}
    analysis = reproduce_analysis.analyse(paths, orders, bending, step)
    model_files = _save_models(analysis, out / "models")
    t_identify = step.elapsed() - t_data

    figures = reproduce_figures.write_figures(analysis, recordings, out, step)
    facts = reproduce_figures.figure_facts(analysis, recordings)
    t_figures = step.elapsed() - t_data - t_identify

    tables = {"1": {"rows": reproduce_analysis.plain(table1)}}
    for key in sorted(analysis.tables, key=int):
        tables[key] = analysis.tables[key]
    conclusions = reproduce_verdicts.conclusions(tables, bending[0], reproduce_paper.tables(),
                                                 reproduce_paper.BENDING_HZ)
    results = {
        "format": FORMAT,
        "campaign": {
            "backend": args.backend if args.from_dir is None else
            str(recordings[1].metadata.get("backend", "unknown")),
            "from": str(args.from_dir) if args.from_dir is not None else None,
            "data_text": data_text, "data_files_text": data_files_text,
            "quick": bool(args.quick), "orders": {str(k): list(v) for k, v in orders.items()},
            "fit_seconds": reproduce_analysis.FIT_SECONDS,
            "bending_hz": list(bending[0]), "bending_source": bending[1],
            "software_version": f"flexrig {rig.__version__}", "started": started,
            "models": model_files,
            "seconds": {"data": t_data, "identify": t_identify, "figures": t_figures,
                        "total": step.elapsed()},
        },
        "tables": tables,
        "figures": {k: {"file": name, **facts.get(k, {})} for k, name in figures.items()},
        "conclusions": conclusions,
    }
    results = reproduce_analysis.plain(results)
    step("writing report.md and results.json")
    results["campaign"]["seconds"]["total"] = step.elapsed()
    try:
        (out / "results.json").write_text(json.dumps(results, indent=1, allow_nan=False) + "\n",
                                          encoding="utf-8")
        (out / "report.md").write_text(reproduce_report.render(results), encoding="utf-8")
    except OSError as exc:
        raise RigError(f"cannot write the report into {out}: {exc.strerror}") from None
    held = sum(1 for c in conclusions if c["verdict"] == "holds")
    step(f"done: {out / 'report.md'} ({len(figures)} figures, {held} of {len(conclusions)} "
         f"conclusions hold)")
    print(reproduce_report.console_summary(results, reproduce_paper.tables()))
    print(f"report written to {out / 'report.md'}; results in {out / 'results.json'}")
    return 0
