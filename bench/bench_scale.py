"""Benchmark (issue 17): sweeps and diagrams at the cost of one fit, start-up, a streamed day.

Targets: ``bench/README.md``.

Figures (medians; every ratio against a fit measured in the same run, the two alternated
and the ratio the median of the pairs' ratios, :func:`benchlib.paired_times`):

- ``sweep 13-20 / one fit, K=...``: :func:`ident.sweep` over orders 13-20 (default
  ``q = 100``, prediction errors included) divided by :func:`ident.fit` at n = 20,
  q = 100, at K = 1,500 (the paper's data set 1, first 5 s), 90,000 and 1,080,000
  (the linear simulator model, 1 % noise; :mod:`workloads`); target <= 1.3.
- ``stabilisation diagram 2-40 / one fit, 1 h``: preprocessing plus
  :func:`ident.stabilization` over orders 2-40 (``q = 200``) on the hour, divided by
  one fit (n = 20, q = 100) on it; target <= 2.
- ``ident --help``, ``rig --help``: wall time of the command in a fresh interpreter
  (median of 7); target <= 0.2 s; baseline ``python -c pass``.
- ``streamed fit of a day``: ``ident.stream.fit_stream`` (n = 20, q = 100, data as
  recorded) on 26 million samples written once as a recording into
  ``$FLEXRIG_BENCH_CACHE`` (default ``~/.cache/flexrig-bench``, outside the
  repository), in a fresh worker; time and peak RSS; targets <= 30 s and <= 1 GiB.
  Only with ``--day`` (writing the day takes minutes the first time); never in
  ``--quick``.

    python bench/bench_scale.py [--quick] [--day] [--json PATH]
"""

from __future__ import annotations

import benchlib  # first: pins the BLAS threads before numpy is imported

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from benchlib import Figure, Report, emit, fmt, paired_times, run_worker
from workloads import DT, HOUR_SAMPLES, paper_window, plant_data

ORDERS = range(13, 21)
TOP, Q = 20, 100
DAY_SAMPLES = 26_000_000
GIB_MIB = 1024.0


def _cache_dir() -> Path:
    return Path(os.environ.get("FLEXRIG_BENCH_CACHE",
                               Path.home() / ".cache" / "flexrig-bench")).expanduser()


def day_recording(n_samples: int = DAY_SAMPLES, path: Path | None = None,
                  piece: int = 1 << 20) -> tuple[Path, float]:
    """The day's recording, written once (returns its path and the seconds writing took).

    The linear plant is simulated piece by piece in modal co-ordinates (each mode's
    state carried from piece to piece), so writing a day needs memory for the input
    and one piece, not for the day's outputs.
    """
    import numpy as np

    import ident
    from ident.modal import modal_decomposition
    from ident.simulate import first_order
    from rig.recording import RecordingWriter
    from workloads import RATE_HZ, excitation, linear_plant

    path = path or _cache_dir() / f"day-{n_samples}.mcap"
    if path.exists():
        return path, 0.0
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".partial.mcap")
    start = time.perf_counter()
    a, b, c, d = linear_plant()
    modal, _ = modal_decomposition(a, b, c, d, DT)
    u = excitation(n_samples)
    scale = ident.simulate((a, b, c, d), u[:HOUR_SAMPLES]).std(axis=0)  # the noise's level
    rng = np.random.default_rng(7)
    eta = {mode.label: 0.0j for mode in modal.modes}
    t0_ns = 1_700_000_000_000_000_000
    period_ns = round(1e9 / RATE_HZ)
    nan = float("nan")
    meta = {"mode": "open-loop", "signal": "varying-square", "backend": "bench-linear-model",
            "sample_rate_hz": f"{RATE_HZ:g}"}
    with RecordingWriter(tmp, metadata=meta, config_text="[bench]\n",
                         start_time_ns=t0_ns) as w:
        ws = w.write_sample
        for k0 in range(0, n_samples, piece):
            up = u[k0 : k0 + piece, 0]
            y = np.zeros((up.shape[0], 4))
            for mode in modal.modes:
                i = mode.index[0]
                lam, drive = modal.lam[i], up * modal.B[i, 0]
                state = eta[mode.label] if mode.is_pair else eta[mode.label].real
                x = first_order(lam if mode.is_pair else lam.real,
                                drive if mode.is_pair else drive.real, state)
                eta[mode.label] = complex(lam * x[-1] + drive[-1])
                y += (2.0 * np.real(np.outer(x, modal.C[:, i])) if mode.is_pair
                      else np.outer(np.real(x), modal.C[:, i].real))
            y += 0.01 * scale * rng.standard_normal(y.shape)
            cmd = up.tolist()
            cols = [y[:, j].tolist() for j in range(4)]
            for j in range(up.shape[0]):
                i = k0 + j
                ws(i, i / RATE_HZ, cmd[j], nan, cols[0][j], cols[1][j], cols[2][j], cols[3][j],
                   t0_ns + i * period_ns)
                if i % 300 == 299:
                    w.write_status({"tick": i, "samples": i + 1, "overruns": 0},
                                   t0_ns + i * period_ns)
    tmp.rename(path)
    return path, time.perf_counter() - start


def worker_day(path: str) -> None:
    import ident.stream as st
    from ident.data import recording_chunks

    benchlib.reset_peak_rss()
    before = benchlib.rss_mib()
    t0 = time.perf_counter()
    chunks, stream = recording_chunks(path)
    res = st.fit_stream(chunks, lambda: 1.0 / stream.sample_rate_hz, TOP, Q)
    total = time.perf_counter() - t0
    emit({"total_s": total, "peak_rss_mib": benchlib.peak_rss_mib(), "rss_before_mib": before,
          "samples": res.samples, "delta_mean": res.delta_mean})


def _startup(argv: list[str], repeat: int) -> float:
    env = dict(os.environ, PYTHONPATH=str(benchlib.ROOT))
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, *argv], env=env, cwd=benchlib.ROOT, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _sweep_ratio(rep: Report, u, y, dt, label: str, repeat: int) -> None:
    import ident

    def one_fit():
        return ident.fit(u, y, dt, TOP, Q).delta

    def one_sweep():
        return [r.delta for r in ident.sweep(u, y, dt, ORDERS)]

    t = paired_times(one_fit, one_sweep, repeat)
    ratio = t["ratio"]
    rep.add(Figure(f"sweep 13-20 / one fit, K={u.shape[0]:,}", ratio, "x one fit", 1.3,
                   baseline=f"one fit n={TOP} q={Q} {fmt(t['base_s'] * 1e3)} ms", ratio=ratio,
                   ratio_text=f"{fmt(ratio)}x the fit",
                   note=f"{label}; sweep {fmt(t['other_s'] * 1e3)} ms, prediction errors of "
                        f"every order included; fit and sweep alternated {repeat} times, the "
                        f"median of the pairs' ratios; in this process's CPU time (less moved "
                        f"by other work) fit {fmt(t['base_cpu'] * 1e3)} ms, sweep "
                        f"{fmt(t['other_cpu'] * 1e3)} ms, {fmt(t['ratio_cpu'])}x"))


def main(argv=None) -> None:
    def extra(p: argparse.ArgumentParser) -> None:
        p.add_argument("--day", action="store_true", help="also the streamed day (long)")
        p.add_argument("--worker-day", metavar="PATH", help=argparse.SUPPRESS)
        p.add_argument("--write-day", action="store_true", help=argparse.SUPPRESS)

    args = benchlib.parse_args(__doc__.splitlines()[0], argv, extra)
    if args.worker_day:
        worker_day(args.worker_day)
        return
    if args.write_day:
        print(day_recording())
        return
    import ident

    rep = Report("sweeps, diagrams, start-up, a day (issue 17)", quick=args.quick)
    rep.header()

    # start-up first, while nothing is cached in this process
    repeat = 3 if args.quick else 7
    base = _startup(["-c", "pass"], repeat)
    for name, cmd in (("ident --help", ["-m", "ident", "--help"]),
                      ("rig --help", ["-m", "rig", "--help"])):
        t = _startup(cmd, repeat)
        rep.add(Figure(f"{name} (fresh interpreter)", t, "s", 0.2,
                       baseline=f"python -c pass {fmt(base)} s", ratio=t / base,
                       ratio_text=f"{fmt(t / base)}x the bare interpreter",
                       note=f"median of {repeat}; tests/test_startup.py checks it imports no "
                            "numpy, scipy, matplotlib or mcap"))

    data = paper_window(5.0)
    _sweep_ratio(rep, data.u, data.y, data.dt, "data set 1, first 5 s", 7 if args.quick else 21)
    sizes = (90_000,) if args.quick else (90_000, HOUR_SAMPLES)
    for k in sizes:
        u, y, _ = plant_data(k)
        _sweep_ratio(rep, u, y, DT, "linear simulator model, 1 % noise",
                     5 if k > 100_000 else 9)

    if not args.quick:
        from ident.model_file import default_names

        outputs = default_names(1, 4)[1]  # the rig's names: the strain outputs zero mean

        def one_fit():
            return ident.fit(u, y, DT, TOP, Q).delta

        def diagram():
            prep = ident.preprocess(u, y, DT, ident.PreprocessOptions.for_outputs(outputs))
            return ident.stabilization(prep.u, prep.y, DT, range(2, 41))

        t = paired_times(one_fit, diagram, 5)
        fit_s, fit_cpu, diag_s, diag_cpu = t["base_s"], t["base_cpu"], t["other_s"], t["other_cpu"]
        sd = diagram()
        ratio = t["ratio"]
        physical = sum(1 for c in sd.clusters if c.physical)
        rep.add(Figure("stabilisation diagram 2-40 / one fit, 1 h", ratio, "x one fit", 2.0,
                       baseline=f"one fit n={TOP} q={Q} {fmt(fit_s)} s", ratio=ratio,
                       ratio_text=f"{fmt(ratio)}x the fit",
                       note=f"preprocessing + ident.stabilization, q={sd.block_rows}, "
                            f"{physical} physical poles (each checked by its MRM in the model "
                            f"of its highest order, simulated); {fmt(diag_s)} s; fit and "
                            f"diagram alternated 5 times, the median of the pairs' ratios; "
                            f"in this process's CPU time fit {fmt(fit_cpu)} s, diagram "
                            f"{fmt(diag_cpu)} s, {fmt(t['ratio_cpu'])}x"))

    if args.day and not args.quick:
        path, write_s = day_recording()
        how = f"written in {fmt(write_s)} s" if write_s else "cached"
        print(f"   the day: {path} ({how})", flush=True)
        rows = run_worker(Path(__file__).name, ["--worker-day", str(path)], timeout_s=1800)
        row = rows[-1] if rows else {"error": "no output"}
        if "error" in row:
            rep.add(Figure("streamed fit of a day, n=20 q=100", float("nan"), "s", 30.0,
                           note=f"failed: {row['error']}"))
        else:
            written = f"written in {fmt(write_s)} s this run" if write_s else "cached"
            rep.add(Figure("streamed fit of a day, n=20 q=100", row["total_s"], "s", 30.0,
                           note=f"{row['samples']:,} samples, {path.stat().st_size / 2**30:.2f} "
                                f"GiB file ({written}); ident.stream.fit_stream, data as "
                                f"recorded; delta_mean {fmt(row['delta_mean'])}"))
            rep.add(Figure("peak RSS, streamed fit of a day", row["peak_rss_mib"], "MiB",
                           GIB_MIB, note=f"VmHWM of the worker, imports included "
                                         f"({fmt(row['rss_before_mib'])} MiB before reading)"))
    rep.save(args.json)


if __name__ == "__main__":
    main()
