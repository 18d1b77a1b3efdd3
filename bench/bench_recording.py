"""Benchmark: write and read a one-hour flexrig recording (SPEC 7 and 12).

Prints the write time (300 Hz samples fed as fast as possible through
``RecordingWriter.write_sample``), the project's fast read, its per-record read, and
the official ``mcap`` reader iterating the same messages (the baseline), with ratios.

    /tmp/venv/bin/python bench/bench_recording.py [--seconds 3600] [--official-decoder]
"""

from __future__ import annotations

import argparse
import os
import statistics
import struct
import tempfile
import time

import numpy as np

from rig.recording import RecordingWriter, read_recording


def write(path: str, seconds: float) -> tuple[float, float, int]:
    n = int(round(seconds * 300))
    rng = np.random.default_rng(0)
    cols = [rng.normal(0, 1, n).tolist() for _ in range(6)]
    cmd, ref, hub, tach, base, mid = cols
    t0_ns = 1_700_000_000_000_000_000
    start = time.perf_counter()
    with RecordingWriter(path, metadata={"mode": "open-loop", "sample_rate_hz": "300"},
                         config_text="[rig]\n", start_time_ns=t0_ns) as w:
        ws = w.write_sample
        for i in range(n):
            ws(i, i / 300, cmd[i], ref[i], hub[i], tach[i], base[i], mid[i],
               t0_ns + i * 3_333_333)
            if i % 300 == 0:
                w.write_status({"tick": i, "overruns": 0}, t0_ns + i * 3_333_333)
        fed = time.perf_counter() - start
    return time.perf_counter() - start, fed, n


def paced_cost(path: str, seconds: float = 3.0) -> np.ndarray:
    """Per-call cost of write_sample (us) in a loop paced at 300 Hz, as the bench runs."""
    costs = []
    with RecordingWriter(path, metadata={}) as w:
        start = time.perf_counter()
        for i in range(int(seconds * 300)):
            target = start + i / 300
            remaining = target - time.perf_counter()
            if remaining > 0.0005:
                time.sleep(remaining - 0.0004)
            while time.perf_counter() < target:
                pass
            t0 = time.perf_counter_ns()
            w.write_sample(i, i / 300, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, time.time_ns())
            costs.append(time.perf_counter_ns() - t0)
    return np.array(costs) / 1000.0


def official(path: str, decode: bool) -> float:
    from mcap.reader import make_reader

    start = time.perf_counter()
    unpack = struct.Struct("<Q7d").unpack_from
    rows = []
    with open(path, "rb") as fh:
        if decode:
            from mcap_ros2.decoder import DecoderFactory

            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _, _, _, msg in reader.iter_decoded_messages(topics=["/rig/io"]):
                rows.append((msg.tick, msg.t, msg.command_v, msg.hub_angle_v))
        else:
            reader = make_reader(fh)
            for _, _, message in reader.iter_messages(topics=["/rig/io"]):
                rows.append(unpack(message.data, 4))
    np.array(rows)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3600.0, help="recording length")
    parser.add_argument("--repeat", type=int, default=3, help="fast-read repetitions")
    parser.add_argument("--official-decoder", action="store_true",
                        help="baseline decodes with mcap_ros2 (slower) instead of struct")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "hour.mcap")
        total, fed, n = write(path, args.seconds)
        size = os.path.getsize(path)
        print(f"samples                {n}")
        print(f"file size              {size / 1e6:.1f} MB ({size / n:.1f} B/sample)")
        print(f"write (fed / closed)   {fed:.2f} s / {total:.2f} s  "
              f"({total / n * 1e6:.2f} us per sample)")
        fast = []
        for _ in range(args.repeat):
            start = time.perf_counter()
            rec = read_recording(path)
            fast.append(time.perf_counter() - start)
        assert rec.n_samples == n and rec.complete
        fast_s = statistics.median(fast)
        start = time.perf_counter()
        read_recording(path, fast=False)
        slow_s = time.perf_counter() - start
        print(f"fast read (median {args.repeat})  {fast_s:.3f} s   target <= 3 s")
        print(f"per-record read        {slow_s:.3f} s")
        base = official(path, args.official_decoder)
        what = "mcap + mcap_ros2 decode" if args.official_decoder else "mcap iter + struct"
        print(f"official reader        {base:.3f} s   ({what})")
        print(f"ratio official / fast  {base / fast_s:.1f} x")
        c = paced_cost(os.path.join(tmp, "paced.mcap"))
        print(f"write_sample at 300 Hz median {np.median(c):.2f} us, mean {c.mean():.2f} us, "
              f"p99 {np.percentile(c, 99):.1f} us, max {c.max():.1f} us (batch hand-over)")


if __name__ == "__main__":
    main()
