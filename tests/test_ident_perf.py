"""SPEC 12 benchmarks of the identifier (slow; run with ``pytest -m slow -s``).

They print the medians against SPEC 12's targets and assert looser bounds, so a
busy machine does not fail them. On a loaded 2-core machine OpenBLAS's threads
make the many small matrix operations of a K = 1500 fit much slower; set
``OPENBLAS_NUM_THREADS=1`` for representative numbers there.
"""

import time
import tracemalloc

import numpy as np
import pytest
from test_ident_support import DT, plant, varying_square

import ident
from ident.simulate import simulate

pytestmark = pytest.mark.slow


def median_time(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def plant_data(n_samples, seed=2):
    a, b, c, d, _ = plant()
    u = varying_square(n_samples, seed=seed)
    y = simulate((a, b, c, d), u)
    return u, y + 0.01 * y.std(axis=0) * np.random.default_rng(0).standard_normal(y.shape)


def test_fit_and_sweep_at_the_papers_size():
    u, y = plant_data(1500)
    ident.fit(u, y, DT, 20, 100)  # warm up
    fit = median_time(lambda: ident.fit(u, y, DT, 20, 100), 21)
    shared = median_time(lambda: ident.sweep(u, y, DT, range(13, 21), 100), 11)
    paper = median_time(lambda: ident.sweep(u, y, DT, range(13, 21)), 5)
    print(f"\nfit K=1500 n=20 q=100: {fit * 1e3:.1f} ms (target 50 ms)")
    print(f"sweep 13-20, q=100 for all: {shared * 1e3:.1f} ms = {shared / fit:.2f} x fit "
          "(target 1.5)")
    print(f"sweep 13-20, q=5n per order: {paper * 1e3:.1f} ms = {paper / fit:.2f} x fit")
    assert fit < 0.5
    assert shared / fit < 3.0


def test_fit_one_hour_of_data():
    u, y = plant_data(1_080_000)
    tracemalloc.start()
    t0 = time.perf_counter()
    res = ident.fit(u, y, DT, 20, 100)
    first = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rest = median_time(lambda: ident.fit(u, y, DT, 20, 100), 2)
    print(f"\nfit K=1,080,000 n=20 q=100: {min(first, rest):.2f} s (target 3 s); "
          f"peak allocations {peak / 2 ** 20:.0f} MiB (target 1 GiB)")
    assert res.delta_mean < 0.1
    assert min(first, rest) < 10.0
    assert peak < 2 ** 30
