"""Benchmark (issue 17): flexrig against Octave's ``moen4`` (control package, SLICOT).

Targets: ``bench/README.md``.

The same data (the linear simulator model, n = 10, r = 1, m = 4, the paper's varying
square wave, 1 % output noise; :mod:`workloads`) at K = 300,000 (3,000 with
``--quick``), order n = 20, fitted

- by ``ident.fit`` with no preprocessing (``q = 100``), in a fresh Python worker;
- by Octave's ``moen4(iddata(y, u, dt), 20, 's', 100)`` (the same block rows: the
  same Hankel size; the targets apply to it) and with moen4's default block rows (for
  information), each in a fresh ``octave`` (Debian packages ``octave`` and
  ``octave-control``).

Figures: the time of the fit itself (``tic``/``toc`` around ``moen4``; the
``ident.fit`` call), the median of three fits on each side, each side in its own
fresh process (first fits included in neither: Octave's three are timed in one
process like flexrig's), the whole process's peak resident memory (``ru_maxrss``
of each child, interpreter and packages included), both as ratios, and each
model's mean eq (40) ratio (simulated from rest in Python). Targets: >= 50x faster,
>= 10x less memory. Without Octave (or its control package) the figures say so and
the rest goes on.

Like with like: ``moen4`` (SLICOT IB01AD/IB01BD/IB01CD) returns A, B, C, D, the
initial state, the Kalman gain and the noise covariances; flexrig's bare fit returns
A, B, C (D = 0, starting at rest) and its eq-40 prediction errors. The headline
ratio is the bare fit's (the identification both do); flexrig with ``estimate_d``,
``estimate_x0`` and ``innovation`` (the Kalman gain, :mod:`ident.innovation`) is
timed as well, for information.

    python bench/bench_octave.py [--quick] [--json PATH]
"""

from __future__ import annotations

import benchlib  # first: pins the BLAS threads before numpy is imported

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import Figure, Report, emit, fmt
from workloads import DT, plant_data

ORDER, Q = 20, 100

#: fits timed on each side (the median is reported; each side in one fresh process)
REPEAT = 3

OCTAVE_SCRIPT = """
pkg load control
d = load('{data}');
dat = iddata(d.y, d.u, {dt});
t = zeros(1, {repeat});
cpu = zeros(1, {repeat});
for i = 1:{repeat}
  c0 = cputime; tic; [sys, x0, info] = moen4(dat, {order}{opts}); t(i) = toc;
  cpu(i) = cputime - c0;
end
[a, b, c, dd] = ssdata(sys);
save('-v7', '{out}', 'a', 'b', 'c', 'dd', 't', 'cpu');
"""


def worker_flexrig(data: str) -> None:
    import numpy as np

    import ident

    z = np.load(data)
    u, y = z["u"], z["y"]
    off = ident.PreprocessOptions.off()
    import scipy.signal  # noqa: F401  imported lazily by ident: not part of the fit's time

    ident.fit(u[:3000], y[:3000], DT, ORDER, Q, preprocess_options=off)  # warm: lazy imports
    times, cpu = [], []
    for _ in range(REPEAT):
        t0, c0 = time.perf_counter(), time.process_time()
        res = ident.fit(u, y, DT, ORDER, Q, preprocess_options=off)
        delta = res.delta_mean
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    emit({"fit_s": sorted(times)[len(times) // 2], "delta_mean": delta,
          "fit_cpu_s": sorted(cpu)[len(cpu) // 2]})


def worker_full(data: str) -> None:
    """What moen4 returns besides A, B, C: D, the initial state and the Kalman gain (with
    the noise covariances); in its own worker, so the bare fit's peak memory is its own."""
    import numpy as np

    import ident

    z = np.load(data)
    u, y = z["u"], z["y"]
    off = ident.PreprocessOptions.off()
    import scipy.signal  # noqa: F401

    opts = dict(preprocess_options=off, estimate_d=True, estimate_x0=True, innovation=True)
    ident.fit(u[:3000], y[:3000], DT, ORDER, Q, **opts)
    full = []
    for _ in range(REPEAT):
        t0 = time.perf_counter()
        res_full = ident.fit(u, y, DT, ORDER, Q, **opts)
        full_delta = res_full.delta_mean
        full.append(time.perf_counter() - t0)
    emit({"full_s": sorted(full)[len(full) // 2], "full_delta_mean": full_delta,
          "full_kalman": res_full.innovation is not None})


def _child_peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0


def _run_measured(cmd: list[str], timeout_s: float) -> tuple[subprocess.CompletedProcess, float]:
    """Run one child through a tiny wrapper so that its ru_maxrss is its own."""
    wrapper = ("import resource, subprocess, sys, json\n"
               "p = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
               "peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0\n"
               "sys.stdout.write(p.stdout)\n"
               "sys.stderr.write(p.stderr)\n"
               "print(json.dumps({'child_peak_mib': peak, 'code': p.returncode}))\n")
    proc = subprocess.run([sys.executable, "-c", wrapper, *cmd], capture_output=True,
                          text=True, timeout=timeout_s, cwd=benchlib.ROOT,
                          env=dict(os.environ, PYTHONPATH=str(benchlib.ROOT)))
    last = [line for line in proc.stdout.splitlines() if line.startswith("{\"child_peak_mib\"")]
    peak = json.loads(last[-1])["child_peak_mib"] if last else float("nan")
    return proc, peak


def _worker_row(flag: str, npz: Path, key: str, name: str) -> tuple[dict, float]:
    """Run this file's ``flag`` worker on ``npz``: its last JSON row holding ``key``, and
    the worker's peak memory (MiB)."""
    proc, peak = _run_measured([sys.executable, str(Path(__file__)), flag, str(npz)], 600)
    rows = [json.loads(line) for line in proc.stdout.splitlines()
            if line.startswith(f'{{"{key}"')]
    if not rows:
        raise SystemExit(f"{name} failed: {proc.stderr[-500:]}")
    return rows[-1], peak


def _octave_ok() -> str:
    exe = shutil.which("octave-cli") or shutil.which("octave")
    if exe is None:
        return ""
    probe = subprocess.run([exe, "--no-gui", "--quiet", "--eval",
                            "pkg load control; disp(exist('moen4'))"],
                           capture_output=True, text=True, timeout=300)
    return exe if probe.stdout.strip().endswith("2") else ""


def main(argv=None) -> None:
    def extra(p: argparse.ArgumentParser) -> None:
        p.add_argument("--worker", metavar="NPZ", help=argparse.SUPPRESS)
        p.add_argument("--worker-full", metavar="NPZ", help=argparse.SUPPRESS)

    args = benchlib.parse_args(__doc__.splitlines()[0], argv, extra)
    if args.worker:
        worker_flexrig(args.worker)
        return
    if args.worker_full:
        worker_full(args.worker_full)
        return
    import numpy as np
    import scipy.io

    import ident

    rep = Report("flexrig against Octave moen4 (issue 17)", quick=args.quick)
    rep.header()
    k = 3_000 if args.quick else 300_000
    u, y, _ = plant_data(k)
    with tempfile.TemporaryDirectory(prefix="flexrig-octave-") as tmp:
        npz = Path(tmp) / "data.npz"
        np.savez(npz, u=u, y=y)
        flex, flex_peak = _worker_row("--worker", npz, "fit_s", "flexrig worker")
        full, _ = _worker_row("--worker-full", npz, "full_s", "flexrig worker (full)")
        flex.update(full)
        rep.add(Figure(f"flexrig ident.fit K={k:,} n={ORDER} q={Q}", flex["fit_s"], "s",
                       note=f"no preprocessing, median of {REPEAT} after a warm-up fit of "
                            "3,000 samples (imports); A, B, C (D = 0, starting at rest) and "
                            f"the eq-40 prediction errors; peak RSS {fmt(flex_peak)} MiB "
                            f"(whole process); mean delta {fmt(flex['delta_mean'])}"))
        rep.add(Figure(f"flexrig ident.fit K={k:,} n={ORDER} q={Q}, D + x0 + Kalman gain",
                       flex["full_s"], "s",
                       note="what moen4 also returns: estimate_d, estimate_x0 and innovation "
                            f"(Kalman gain and innovation covariance; "
                            f"{'estimated' if flex['full_kalman'] else 'not estimated'}); "
                            f"median of {REPEAT}; mean delta {fmt(flex['full_delta_mean'])}"))
        exe = _octave_ok()
        if not exe:
            rep.add(Figure(f"Octave moen4 K={k:,} n={ORDER}", float("nan"), "s",
                           note="Octave or its control package is not installed (Debian: "
                                "apt-get install octave octave-control); not measured"))
            rep.save(args.json)
            return
        mat = Path(tmp) / "data.mat"
        scipy.io.savemat(mat, {"u": u, "y": y})
        base_proc, oct_base = _run_measured([exe, "--no-gui", "--quiet", "--eval",
                                             "pkg load control"], 600)
        for label, opts in ((f"s={Q} (flexrig's q)", f", 's', {Q}"), ("default s", "")):
            out = Path(tmp) / f"model-{len(opts)}.mat"
            script = OCTAVE_SCRIPT.format(data=mat, dt=DT, order=ORDER, out=out, opts=opts,
                                          repeat=REPEAT)
            t0 = time.perf_counter()
            oproc, oct_peak = _run_measured([exe, "--no-gui", "--quiet", "--eval", script],
                                            3600)
            wall = time.perf_counter() - t0
            name = f"Octave moen4 K={k:,} n={ORDER}, {label}"
            if not out.exists():
                rep.add(Figure(name, float("nan"), "s",
                               note=f"moen4 failed: {(oproc.stderr or oproc.stdout)[-300:]}"))
                continue
            m = scipy.io.loadmat(out)
            oct_s = float(np.median(np.ravel(m["t"])))
            oct_cpu = float(np.median(np.ravel(m["cpu"])))
            y_hat = ident.simulate((m["a"], m["b"], m["c"], m["dd"]), u)
            oct_delta = ident.prediction_error(y, y_hat)[1]
            ratio = oct_s / flex["fit_s"]
            rep.add(Figure(name, oct_s, "s",
                           note=f"moen4's own time (tic/toc), median of {REPEAT} in one octave "
                                f"process ({fmt(wall)} s wall); moen4 also returns D, x0, the "
                                "Kalman gain and the noise covariances; "
                                f"peak RSS {fmt(oct_peak)} MiB ({fmt(oct_base)} MiB for octave "
                                f"and the control package alone); mean delta {fmt(oct_delta)} "
                                "(simulated from rest)"))
            headline = bool(opts)  # the same Hankel size as flexrig's fit: the targets
            rep.add(Figure(f"flexrig vs Octave moen4 ({label}), time", ratio, "x faster",
                           50.0 if headline else None, sense=">=",
                           baseline=f"Octave moen4 {fmt(oct_s)} s", ratio=ratio,
                           ratio_text=f"flexrig {fmt(ratio)}x faster",
                           note=f"same data and order, K={k:,}; flexrig {fmt(flex['fit_s'])} s "
                                f"(q={Q}); in each process's CPU time (less moved by other "
                                f"work): Octave {fmt(oct_cpu)} s, flexrig "
                                f"{fmt(flex['fit_cpu_s'])} s, "
                                f"{fmt(oct_cpu / flex['fit_cpu_s'])}x"))
            if headline:
                full = oct_s / flex["full_s"]
                rep.add(Figure(f"flexrig (D + x0 + Kalman gain) vs Octave moen4 ({label}), time",
                               full, "x faster", baseline=f"Octave moen4 {fmt(oct_s)} s",
                               ratio=full, ratio_text=f"flexrig {fmt(full)}x faster",
                               note=f"flexrig returning what moen4 returns: "
                                    f"{fmt(flex['full_s'])} s"))
            mem = oct_peak / flex_peak
            rep.add(Figure(f"flexrig vs Octave moen4 ({label}), peak memory", mem, "x less",
                           10.0 if headline else None, sense=">=",
                           baseline=f"Octave {fmt(oct_peak)} MiB", ratio=mem,
                           ratio_text=f"flexrig {fmt(mem)}x less",
                           note=f"whole-process peak RSS: flexrig {fmt(flex_peak)} MiB "
                                f"(python, numpy, scipy included), Octave {fmt(oct_peak)} MiB"))
    rep.save(args.json)


if __name__ == "__main__":
    main()
