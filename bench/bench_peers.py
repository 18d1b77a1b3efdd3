"""Benchmark: ``ident fit`` (ORSE) against other Python subspace identification tools.

Same data for every tool: the simulator's ``linear`` setting (n = 10 true, r = 1,
m = 4) driven by the paper's varying square wave (1.5 V), 1 % white output noise
(:func:`workloads.plant_data`). Every tool fits n = 10 with the block
rows its documentation suggests:

- ``flexrig ORSE``: :func:`ident.fit`, q = 5n = 50 (the paper), of the section-6
  preprocessing only the output scaling (SIPPY scales its channels too); ``flexrig ORSE
  unscaled`` with every step off (on a long record its near-1 rigid-body pole then
  lands a little outside the unit circle and the open-loop simulation drifts);
- ``nfoursid``: ``nfoursid.nfoursid.NFourSID`` (PO-MOESP/N4SID), ``num_block_rows=10``
  (its example), ``system_identification(rank=10)``;
- ``SIPPY N4SID``, ``SIPPY MOESP``, ``SIPPY CVA``: ``sippy_unipi.system_identification``
  with ``SS_fixed_order=10`` and its default horizon ``SS_f=20``.

Each tool runs in its own worker process, at K = 1500, 3000 and then larger records
(10k, 30k, 100k, 300k, 1.08M) while the next one is predicted (from how time and
memory grew so far) to fit within the budget (~60 s and 4 GiB per fit). Per fit:
wall time (median of 3 up to K = 3000), peak RSS of the worker during the fit (and how
much of it the fit itself added), and the mean prediction-error ratio of eq (40),
``delta_i = RMS(y_i - y_hat_i) / RMS(y_i)``, with ``y_hat`` the model simulated open loop
from a zero state on the same input, against the measured (noisy) outputs and against
the noise-free ones.

    python bench/bench_peers.py [--quick] [--budget S] [--json PATH]
"""

from __future__ import annotations

import benchlib  # first: pins the BLAS threads before numpy is imported

import argparse
import math
import time

import numpy as np

from benchlib import Figure, Report, emit, fmt, run_worker
from workloads import DT, delta, plant_data

ORDER = 10
SIZES = (1500, 3000, 10_000, 30_000, 100_000, 300_000, 1_080_000)
QUICK_SIZES = (1500, 3000)
TOOLS = ("flexrig ORSE", "flexrig ORSE unscaled", "nfoursid", "SIPPY N4SID", "SIPPY MOESP",
         "SIPPY CVA")
MEM_CAP_MIB = 4096.0


# ---- the tools: each returns a fit function (u, y) -> (A, B, C, D) ------------------------------
def _ours(scale: bool):
    def make():
        import dataclasses

        import ident

        options = dataclasses.replace(ident.PreprocessOptions.off(), scale=scale)

        def fit(u, y):
            m = ident.fit(u, y, DT, ORDER, 5 * ORDER, preprocess_options=options).model
            return m.A, m.B, m.C, m.D
        what = ("only the paper's output scaling on (C unscaled after)" if scale else
                "every preprocessing step off")
        return fit, f"ident.fit n={ORDER} q={5 * ORDER}, {what}"
    return make


def _nfoursid():
    import pandas as pd
    from nfoursid.nfoursid import NFourSID

    outs = ["y0", "y1", "y2", "y3"]

    def fit(u, y):
        frame = pd.DataFrame(np.hstack([u, y]), columns=["u0", *outs])
        n4 = NFourSID(frame, output_columns=outs, input_columns=["u0"], num_block_rows=10)
        n4.subspace_identification()
        ss, _ = n4.system_identification(rank=ORDER)
        return ss.a, ss.b, ss.c, ss.d
    return fit, f"NFourSID num_block_rows=10, rank={ORDER}"


def _sippy(method: str):
    def make():
        import sippy_unipi

        def fit(u, y):
            m = sippy_unipi.system_identification(y.T, u.T, method, SS_fixed_order=ORDER,
                                                  SS_f=20)
            return (np.asarray(m.A), np.asarray(m.B), np.asarray(m.C), np.asarray(m.D))
        return fit, f"sippy_unipi.system_identification('{method}', SS_fixed_order={ORDER}, " \
                    "SS_f=20)"
    return make


MAKERS = {"flexrig ORSE": _ours(True), "flexrig ORSE unscaled": _ours(False),
          "nfoursid": _nfoursid, "SIPPY N4SID": _sippy("N4SID"), "SIPPY MOESP": _sippy("MOESP"),
          "SIPPY CVA": _sippy("CVA")}


# ---- the worker ---------------------------------------------------------------------------------
def _grow(xs: list[float], ks: list[int], k_next: int, lo: float, hi: float) -> float:
    """Extrapolate the last value to ``k_next`` with the growth exponent seen so far."""
    if len(xs) < 2 or xs[-2] <= 0 or xs[-1] <= 0:
        p = lo
    else:
        p = math.log(xs[-1] / xs[-2]) / math.log(ks[-1] / ks[-2])
    p = min(hi, max(lo, p))
    return xs[-1] * (k_next / ks[-1]) ** p


def _simulate_delta(abcd, u, y, y_true) -> tuple[float, float, bool]:
    import ident

    radius = float(np.abs(np.linalg.eigvals(np.asarray(abcd[0]))).max())
    with np.errstate(all="ignore"):
        y_hat = ident.simulate(tuple(np.asarray(m, dtype=float) for m in abcd), u)
        return delta(y, y_hat)[1], delta(y_true, y_hat)[1], radius


def worker(tool: str, sizes: list[int], budget_s: float) -> None:
    try:
        fit, how = MAKERS[tool]()
        u, y, _ = plant_data(600)
        fit(u, y)  # warm-up: imports, first-call costs
    except Exception as exc:  # noqa: BLE001 - reported, the benchmark goes on
        emit({"tool": tool, "error": f"{type(exc).__name__}: {exc}"})
        return
    emit({"tool": tool, "how": how})
    done_k: list[int] = []
    times: list[float] = []
    extras: list[float] = []
    for k in sizes:
        if done_k:
            t_pred = _grow(times, done_k, k, 1.0, 3.0)
            m_pred = _grow(extras, done_k, k, 1.0, 2.0)
            if t_pred > budget_s or m_pred > MEM_CAP_MIB:
                emit({"tool": tool, "K": k, "skipped": f"predicted {fmt(t_pred)} s, "
                      f"{fmt(m_pred)} MiB"})
                break
        u, y, y_true = plant_data(k)
        benchlib.reset_peak_rss()
        rss0 = benchlib.rss_mib()
        runs = []
        try:
            for _ in range(3 if k <= 3000 else 1):
                t0 = time.perf_counter()
                abcd = fit(u, y)
                runs.append(time.perf_counter() - t0)
        except Exception as exc:  # noqa: BLE001
            emit({"tool": tool, "K": k, "error": f"{type(exc).__name__}: {exc}"})
            break
        peak = benchlib.peak_rss_mib()
        d, d_true, radius = _simulate_delta(abcd, u, y, y_true)
        t = float(np.median(runs))
        done_k.append(k)
        times.append(t)
        extras.append(max(peak - rss0, 1.0))
        emit({"tool": tool, "K": k, "time_s": t, "peak_rss_mib": peak,
              "fit_mib": peak - rss0, "delta_mean": d, "delta_true": d_true,
              "max_abs_lambda": radius, "runs": len(runs)})


# ---- the benchmark ------------------------------------------------------------------------------
def _table(rows: list[dict]) -> str:
    lines = ["| tool | K | time | peak RSS (MiB) | fit's own memory (MiB) | mean delta (eq 40) "
             "| delta vs noise-free | max abs(lambda) |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "time_s" in r:
            lines.append(f"| {r['tool']} | {r['K']:,} | {fmt(r['time_s'])} s | "
                         f"{fmt(r['peak_rss_mib'])} | {fmt(r['fit_mib'])} | "
                         f"{fmt(r['delta_mean'])} | {fmt(r['delta_true'])} | "
                         f"{r['max_abs_lambda']:.6f} |")
        elif "skipped" in r:
            lines.append(f"| {r['tool']} | {r['K']:,} | not run: {r['skipped']} | | | | | |")
        elif "error" in r:
            lines.append(f"| {r['tool']} | {r.get('K', '-')} | failed: {r['error']} | | | | | |")
    return "\n".join(lines)


def main(argv=None) -> None:
    def extra(p: argparse.ArgumentParser) -> None:
        p.add_argument("--budget", type=float, default=60.0,
                       help="seconds a single fit may be predicted to take (default 60)")
        p.add_argument("--tools", default=",".join(TOOLS), help="comma-separated subset")
        p.add_argument("--worker", help=argparse.SUPPRESS)
        p.add_argument("--sizes", help=argparse.SUPPRESS)

    args = benchlib.parse_args(__doc__.splitlines()[0], argv, extra)
    if args.worker:
        return worker(args.worker, [int(s) for s in args.sizes.split(",")], args.budget)
    rep = Report("peers (subspace identification tools)", quick=args.quick)
    rep.header()
    sizes = QUICK_SIZES if args.quick else SIZES
    rows: list[dict] = []
    hows: dict[str, str] = {}

    def show(obj: dict) -> None:
        if "how" in obj:
            hows[obj["tool"]] = obj["how"]
        elif "time_s" in obj:
            print(f"   {obj['tool']:<21s} K={obj['K']:>9,}  {fmt(obj['time_s']):>6s} s  "
                  f"peak {fmt(obj['peak_rss_mib']):>6s} MiB  delta {fmt(obj['delta_mean'])}",
                  flush=True)
        else:
            print(f"   {obj.get('tool', '?'):<21s} {obj}", flush=True)

    for tool in [t.strip() for t in args.tools.split(",") if t.strip()]:
        out = run_worker("bench_peers.py", ["--worker", tool, "--budget", str(args.budget),
                                            "--sizes", ",".join(map(str, sizes))],
                         timeout_s=6 * args.budget, on_line=show)
        for obj in out:
            obj.setdefault("tool", tool)
        rows += [o for o in out if "how" not in o]
    ours = {r["K"]: r for r in rows if r["tool"] == "flexrig ORSE" and "time_s" in r}
    for tool in dict.fromkeys(r["tool"] for r in rows):
        mine = [r for r in rows if r["tool"] == tool and "time_s" in r]
        if not mine:
            err = next((r.get("error") for r in rows if r["tool"] == tool), "no result")
            rep.add(Figure(f"peer {tool}: unavailable", math.nan, "", note=str(err)))
            continue
        for r in (mine[0], mine[-1]) if len(mine) > 1 else (mine[0],):
            base = ours.get(r["K"]) if tool != "flexrig ORSE" else None
            ratio = r["time_s"] / base["time_s"] if base else None
            text = "" if not ratio else (f"flexrig ORSE {fmt(ratio)}x faster" if ratio >= 1
                                         else f"flexrig ORSE {fmt(1 / ratio)}x slower")
            rep.add(Figure(f"{tool} fit K={r['K']:,}", r["time_s"], "s",
                           baseline=(f"flexrig ORSE {fmt(base['time_s'])} s" if base else ""),
                           ratio=ratio, ratio_text=text,
                           note=f"peak RSS {fmt(r['peak_rss_mib'])} MiB, mean delta "
                                f"{fmt(r['delta_mean'])}"
                                + ("; largest K within the budget" if r is mine[-1] and
                                   len(mine) > 1 else "")))
    rep.section("peers: every fit", _table(rows))
    rep.section("peers: settings", "\n".join(f"- {t}: {h}" for t, h in hows.items()) +
                f"\n- budget per fit {args.budget:g} s (predicted), {MEM_CAP_MIB:g} MiB; "
                f"sizes tried {', '.join(f'{k:,}' for k in sizes)}")
    rep.save(args.json)


if __name__ == "__main__":
    main()
