"""Stall distribution of this machine: how late a sleeping fixed-rate loop wakes up.

The teleoperation chain's time-outs (the interpolator's ``stale_after_s``, the slave's
``watchdog_s``) must be longer than the stalls a healthy but loaded machine produces, and no
longer than that: a longer watchdog is a longer time on a stale command. This benchmark runs a
sleep-only :class:`~runtime.control.loop.FixedRateLoop` (like the master at 200 Hz and the
nodes of ``configs/record.toml``) in a child process for ``--seconds``, idle and, with
``--hog``, again beside a CPU hog process pinned to one core, and reports the tick lateness
distribution (every tick kept, not a histogram): p99, p99.9, p99.99, max, and how many stalls
exceeded 10, 20, 50, 100, 200 and 500 ms. With ``--rt-priority N`` the loop runs under
SCHED_FIFO N.

    .venv/bin/python tools/bench_stalls.py --seconds 60 --hog --json out/bench_stalls.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from typing import Any

import numpy as np
from bench_teleop import Hog
from benchlib import Column, Report, add_json_argument, loadavg

THRESHOLDS_MS = (10, 20, 50, 100, 200, 500)
CHILD = """
import json, sys
from runtime.control.loop import FixedRateLoop, set_process_realtime
rate, seconds, rt = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
applied = set_process_realtime(rt) if rt else None
loop = FixedRateLoop(rate, spin_us=0, name="stalls")
late = [loop.wait().lateness_ns for _ in range(int(rate * seconds))]
print(json.dumps({"late": late, "rt_threads": applied}))
"""


def measure(rate_hz: float, seconds: float, rt_priority: int | None) -> dict[str, Any]:
    """Run the loop in a child process; the lateness summary of its ticks."""
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(rate_hz), str(seconds), str(rt_priority or 0)],
        capture_output=True,
        text=True,
        timeout=seconds * 3 + 60,
        check=True,
    )
    data = json.loads(out.stdout)
    return summarise(np.asarray(data["late"], dtype=float) / 1e6, rate_hz, data["rt_threads"])


def summarise(late_ms: np.ndarray, rate_hz: float, rt_threads: int | None) -> dict[str, Any]:
    """Percentiles, maximum and counts above the thresholds of lateness samples (ms)."""
    q = np.percentile(late_ms, [50, 99, 99.9, 99.99])
    row: dict[str, Any] = {
        "rate_hz": rate_hz,
        "ticks": int(late_ms.size),
        "p50_ms": round(float(q[0]), 3),
        "p99_ms": round(float(q[1]), 3),
        "p999_ms": round(float(q[2]), 3),
        "p9999_ms": round(float(q[3]), 3),
        "max_ms": round(float(late_ms.max()), 3),
        "rt_threads": rt_threads,
    }
    for t in THRESHOLDS_MS:
        row[f"over_{t}ms"] = int(np.sum(late_ms > t))
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="per measurement (s)")
    parser.add_argument("--rate-hz", type=float, default=200.0, help="loop rate (Hz)")
    parser.add_argument("--hog", action="store_true", help="also beside a CPU hog on one core")
    parser.add_argument("--rt-priority", type=int, default=None, help="SCHED_FIFO priority")
    add_json_argument(parser)
    args = parser.parse_args(argv)
    if not 0 < args.seconds <= 3600 or not 1 <= args.rate_hz <= 10_000:
        parser.error("--seconds in (0, 3600], --rate-hz in [1, 10000]")
    results = {"idle": measure(args.rate_hz, args.seconds, args.rt_priority)}
    if args.hog:
        with Hog():
            results["hog"] = measure(args.rate_hz, args.seconds, args.rt_priority)
    report = Report({"benchmark": "stalls", "results": results}, loadavg=loadavg())
    rows = [{"name": name, **row} for name, row in results.items()]
    columns = [
        Column("run", "name"),
        Column("ticks"),
        *(Column(k.replace("_ms", " ms"), k) for k in ("p99_ms", "p999_ms", "p9999_ms", "max_ms")),
        *(Column(f">{t} ms", f"over_{t}ms") for t in THRESHOLDS_MS),
    ]
    report.add_table(rows, columns)
    report.add_text(f"load average {loadavg()}; rt threads {results['idle']['rt_threads']}")
    report.emit(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
