"""What every flexrig benchmark shares: thread settings, timing, peak memory, figures.

Import this module before numpy (first thing in a benchmark script): it pins the BLAS
and OpenMP thread pools to one thread, because on the project's 2-core machine
OpenBLAS's threads make the many small matrix operations of a fit slower, and a
benchmark sharing the machine with other work should not fight it for both cores.
``BENCH_THREADS=N`` in the environment chooses another count.

A benchmark collects :class:`Figure` objects in a :class:`Report`, which prints each
one as it is measured (value, target, PASS/MISS, baseline and ratio) and, with
``--json PATH``, writes them for ``bench/run_all.py``'s summary table.
"""

from __future__ import annotations

import os

THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
               "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")
THREADS = os.environ.get("BENCH_THREADS", "1")
for _name in THREAD_VARS:
    os.environ[_name] = THREADS

# numpy et al. only after the thread pools are pinned (noqa: E402 on purpose)
import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from dataclasses import asdict, dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

BENCH_DIR = Path(__file__).resolve().parent
ROOT = BENCH_DIR.parent


# ---- figures -----------------------------------------------------------------------------------
@dataclass
class Figure:
    """One benchmark figure and how it compares with its target and its baseline.

    ``target`` and ``sense`` (``"<="`` or ``">="``) judge ``value`` (PASS/MISS);
    without a target the figure is for information. ``baseline`` says what was measured
    as the reference in the same run, and ``ratio`` with ``ratio_text`` how the figure
    compares with it (for example ``"12.3x faster"``).
    """

    name: str
    value: float
    unit: str
    target: float | None = None
    sense: str = "<="
    baseline: str = ""
    ratio: float | None = None
    ratio_text: str = ""
    note: str = ""
    group: str = ""

    @property
    def status(self) -> str:
        if self.target is None or not math.isfinite(self.value):
            return "info" if self.target is None else "MISS"
        ok = self.value <= self.target if self.sense == "<=" else self.value >= self.target
        return "PASS" if ok else "MISS"

    def measured_text(self) -> str:
        return f"{fmt(self.value)} {self.unit}".strip()

    def target_text(self) -> str:
        if self.target is None:
            return "-"
        return f"{self.sense} {fmt(self.target)} {self.unit}".strip()

    def line(self) -> str:
        parts = [f"{self.name:<44s} {self.measured_text():>16s}",
                 f"target {self.target_text():<14s}", f"{self.status:<4s}"]
        if self.baseline:
            parts.append(f"baseline {self.baseline}")
        if self.ratio_text:
            parts.append(f"-> {self.ratio_text}")
        text = "  ".join(parts)
        if self.note:
            text += f"\n{'':46s}({self.note})"
        return text


def fmt(x: float | None) -> str:
    """A number with three significant figures (four for 1000-9999), no exponent."""
    if x is None:
        return "-"
    if not math.isfinite(x):
        return str(x)
    a = abs(x)
    if a >= 1000 or a == int(a):
        return f"{x:,.0f}"
    if a >= 100:
        return f"{x:.0f}"
    if a >= 10:
        return f"{x:.1f}"
    if a >= 1:
        return f"{x:.2f}"
    if a >= 0.01:
        return f"{x:.3f}"
    return f"{x:.2g}"


def faster(baseline_s: float, measured_s: float) -> tuple[float, str]:
    """``(ratio, text)`` for a time against a baseline time: ``baseline / measured``."""
    r = baseline_s / measured_s
    return r, (f"{fmt(r)}x faster than baseline" if r >= 1 else
               f"{fmt(1 / r)}x slower than baseline")


@dataclass
class Report:
    """The figures of one benchmark script, printed as they come and saved as JSON."""

    title: str
    quick: bool = False
    figures: list[Figure] = field(default_factory=list)
    #: extra markdown sections for results.md (title -> text)
    sections: dict[str, str] = field(default_factory=dict)
    started: float = field(default_factory=time.perf_counter)
    #: wall-clock start (ISO 8601) and the load average then
    started_at: str = field(default_factory=lambda: time.strftime("%Y-%m-%dT%H:%M:%S"))
    load_start: tuple = field(default_factory=os.getloadavg)

    def header(self) -> None:
        print(f"== {self.title} ({'quick' if self.quick else 'full'} run)")
        print(f"   {environment_line()}")
        print(f"   {load_line()}")

    def add(self, figure: Figure) -> Figure:
        figure.group = figure.group or self.title
        self.figures.append(figure)
        print(figure.line(), flush=True)
        return figure

    def section(self, title: str, text: str) -> None:
        self.sections[title] = text
        print(f"\n-- {title}\n{text}\n", flush=True)

    def save(self, path: str | None) -> None:
        elapsed = time.perf_counter() - self.started
        print(f"== {self.title}: done in {elapsed:.1f} s; {load_line()}", flush=True)
        if not path:
            return
        data = {"title": self.title, "quick": self.quick, "elapsed_s": elapsed,
                "figures": [asdict(f) for f in self.figures], "sections": self.sections,
                "started_at": self.started_at, "load_start": list(self.load_start),
                "load_end": list(os.getloadavg())}
        Path(path).write_text(json.dumps(data, indent=1))


def parse_args(description: str, argv: Sequence[str] | None = None,
               extra: Callable[[argparse.ArgumentParser], None] | None = None
               ) -> argparse.Namespace:
    """The common command line: ``--quick`` (smaller, faster) and ``--json PATH``."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--quick", action="store_true", help="fewer repetitions, smaller sizes")
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON here")
    if extra is not None:
        extra(parser)
    return parser.parse_args(argv)


# ---- environment --------------------------------------------------------------------------------
def environment_line() -> str:
    threads = " ".join(f"{v}={os.environ.get(v)}" for v in THREAD_VARS[:3])
    return (f"python {platform.python_version()}, {os.cpu_count()} CPUs ({cpu_model()}); "
            f"BLAS/OpenMP threads pinned before numpy was imported: {threads}")


def load_line() -> str:
    one, five, fifteen = os.getloadavg()
    busy = "  (machine busy: figures may be pessimistic)" if one > 0.5 * (os.cpu_count() or 1) \
        else ""
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f}{busy}"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


# ---- timing -------------------------------------------------------------------------------------
def median_time(fn: Callable[[], object], repeat: int, warmup: int = 1) -> float:
    """Median wall time (s) of ``repeat`` calls of ``fn`` after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def median_times(fn: Callable[[], object], repeat: int, warmup: int = 1) -> tuple[float, float]:
    """Median wall time and median CPU time of this process (s) of ``repeat`` calls.

    The CPU time counts only this process's work, so on a machine shared with other
    work it moves less than the wall time (the BLAS threads are pinned to 1 here; memory
    bandwidth and caches are still shared, so it is not immune).
    """
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(max(1, repeat)):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def paired_times(base: Callable[[], object], other: Callable[[], object], repeat: int,
                 warmup: int = 1) -> dict[str, float]:
    """``other`` against ``base``, the two run alternately ``repeat`` times each.

    On a shared machine the speed drifts over seconds; timing one function's runs and
    then the other's puts that drift into their ratio. Alternating them, each pair sees
    the same machine, and the median of the pairs' ratios is the steadier estimate.
    Returns the medians of both (wall and CPU time, s) and of the pairs' ratios.
    """
    for _ in range(warmup):
        base()
        other()
    rows = []
    for _ in range(max(1, repeat)):
        t0, c0 = time.perf_counter(), time.process_time()
        base()
        t1, c1 = time.perf_counter(), time.process_time()
        other()
        t2, c2 = time.perf_counter(), time.process_time()
        rows.append((t1 - t0, c1 - c0, t2 - t1, c2 - c1))
    base_s, base_cpu, other_s, other_cpu = (statistics.median(col)
                                            for col in zip(*rows, strict=True))
    return {"base_s": base_s, "base_cpu": base_cpu, "other_s": other_s, "other_cpu": other_cpu,
            "ratio": statistics.median(o / b for b, _, o, _ in rows),
            "ratio_cpu": statistics.median(o / b for _, b, _, o in rows)}


# ---- memory -------------------------------------------------------------------------------------
def _status_kib(key: str) -> float | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return float(line.split()[1])
    except OSError:
        pass
    return None


def reset_peak_rss() -> bool:
    """Reset this process's peak RSS (Linux ``clear_refs``); False where that is refused."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def peak_rss_mib() -> float:
    """Peak resident set size of this process (MiB), since start or the last reset."""
    kib = _status_kib("VmHWM")
    if kib is None:  # not Linux: ru_maxrss (KiB on Linux, bytes on macOS)
        kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        kib = kib / 1024 if sys.platform == "darwin" else kib
    return kib / 1024


def maxrss_mib() -> float:
    """``resource.getrusage(RUSAGE_SELF).ru_maxrss`` in MiB (never reset)."""
    kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return (kib / 1024 if sys.platform == "darwin" else kib) / 1024


def rss_mib() -> float:
    """Current resident set size (MiB)."""
    kib = _status_kib("VmRSS")
    return math.nan if kib is None else kib / 1024


# ---- worker processes ---------------------------------------------------------------------------
def run_worker(script: str, args: Sequence[str], timeout_s: float = 600.0,
               on_line: Callable[[dict], None] | None = None) -> list[dict]:
    """Run ``python bench/SCRIPT ARGS`` and return the JSON objects it printed, one a line.

    Workers print one JSON object per line on stdout (anything else is passed through to
    our stdout); each is handed to ``on_line`` as it arrives. A worker that outlives
    ``timeout_s`` is killed (only that process) and a ``{"error": "timeout"}`` object
    appended; a failing worker gives ``{"error": <its last stderr line>}``.
    """
    cmd = [sys.executable, str(BENCH_DIR / script), *args]
    out: list[dict] = []
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=str(ROOT))
    deadline = time.monotonic() + timeout_s
    timer = threading.Timer(timeout_s, proc.kill)
    timer.start()
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            line = line.strip()
            if line.startswith("{"):
                obj = json.loads(line)
                out.append(obj)
                if on_line is not None:
                    on_line(obj)
            elif line:
                print(f"   [{script}] {line}")
        err = proc.stderr.read() if proc.stderr else ""
        code = proc.wait()
    finally:
        timer.cancel()
        if proc.stdout:
            proc.stdout.close()
        if proc.stderr:
            proc.stderr.close()
    if code != 0:
        if time.monotonic() >= deadline:
            out.append({"error": f"timeout after {timeout_s:.0f} s"})
        else:
            last = [s for s in err.strip().splitlines() if s.strip()]
            out.append({"error": last[-1] if last else f"exit status {code}"})
    return out


def emit(obj: dict) -> None:
    """A worker's result line (see :func:`run_worker`)."""
    print(json.dumps(obj), flush=True)
