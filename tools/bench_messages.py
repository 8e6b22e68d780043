"""Benchmark of runtime.bus.messages: encode and decode throughput of each message kind.

For each message (a master pose, a setpoint, a slave state, stats, and trajectories of 200
and 2000 two-arm samples) it times ``encode``, ``decode`` (with the expected class) and, for
reference, a bare ``msgpack.unpackb`` of the same payload, and prints microseconds per call,
calls per second and the payload size. ``--json PATH`` writes the same numbers.

Usage::

    .venv/bin/python tools/bench_messages.py --seconds 0.5 --json out/bench_messages.json
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from runtime.bus.messages import (
    MasterPose,
    Message,
    Setpoint,
    SlaveState,
    Stats,
    TrajectoryMsg,
    decode,
    encode,
)


def _trajectory(n: int) -> TrajectoryMsg:
    t = np.linspace(0.0, 10.0, n)
    states = np.column_stack([np.sin(t + k) * 0.01 for k in range(6)])
    return TrajectoryMsg(seq=1, times=t, states=states, arms=("right", "left"), planner="dtw_lwr")


def samples() -> dict[str, Message]:
    """The benchmarked messages by name."""
    return {
        "master_pose": MasterPose(seq=1, arm="right", position=(0.01, 0.02, 0.03), grip=0.2),
        "setpoint": Setpoint(
            seq=1,
            arm="left",
            position=(0.01, 0.02, 0.03),
            velocity=(0.1, 0.0, -0.1),
            acceleration=(1.0, 0.0, 0.0),
            source="teleop",
        ),
        "slave_state": SlaveState(
            seq=1,
            arm="right",
            position=(0.01, 0.02, 0.03),
            joint_positions=(0.1, 0.2, 0.08),
            joint_velocities=(0.0, 0.0, 0.0),
            setpoint_position=(0.01, 0.02, 0.03),
        ),
        "stats": Stats(seq=1, node="interp", rate_hz=1000.0, ticks=10, counters={"rx": 1}),
        "trajectory_200": _trajectory(200),
        "trajectory_2000": _trajectory(2000),
    }


def time_per_call(fn: Callable[[], Any], seconds: float) -> float:
    """Seconds per call of ``fn``, the best of 5 batches each lasting about ``seconds / 5``."""
    n = 1
    while True:  # calibrate a batch size lasting about 1/5 of the budget
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        dt = time.perf_counter() - t0
        if dt > seconds / 50 or n > 10**7:
            break
        n *= 4
    batch = max(1, int(n * (seconds / 5) / max(dt, 1e-9)))
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(batch):
            fn()
        best = min(best, (time.perf_counter() - t0) / batch)
    return best


def run(seconds: float) -> list[dict[str, Any]]:
    """Measure every sample; one row per (message, operation)."""
    rows = []
    for name, msg in samples().items():
        payload = encode(msg)
        cls = type(msg)
        ops: dict[str, Callable[[], Any]] = {
            "encode": lambda m=msg: encode(m),
            "decode": lambda p=payload, c=cls: decode(p, c),
            "unpackb_only": lambda p=payload: msgpack.unpackb(p, raw=False),
        }
        for op, fn in ops.items():
            s = time_per_call(fn, seconds)
            rows.append(
                {
                    "message": name,
                    "op": op,
                    "us_per_call": s * 1e6,
                    "calls_per_s": 1.0 / s,
                    "payload_bytes": len(payload),
                }
            )
    return rows


def print_table(rows: list[dict[str, Any]]) -> None:
    print(f"{'message':<16} {'op':<13} {'us/call':>9} {'calls/s':>11} {'bytes':>7}")
    for r in rows:
        print(
            f"{r['message']:<16} {r['op']:<13} {r['us_per_call']:>9.2f} "
            f"{r['calls_per_s']:>11.0f} {r['payload_bytes']:>7d}"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seconds", type=float, default=0.5, help="time budget per measurement (s)"
    )
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    if not args.seconds > 0:
        parser.error(f"--seconds must be > 0, got {args.seconds}")
    rows = run(args.seconds)
    print_table(rows)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "python": sys.version.split()[0],
            "msgpack": ".".join(map(str, msgpack.version)),
            "machine": platform.machine(),
            "seconds_per_measurement": args.seconds,
        }
        args.json.write_text(json.dumps({"meta": meta, "results": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
