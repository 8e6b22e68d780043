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
import platform
import sys
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np
from benchlib import Column, Report, add_json_argument, time_per_call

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


COLUMNS = [
    Column("message"),
    Column("op", align="<"),
    Column("us/call", "us_per_call", "{:.2f}"),
    Column("calls/s", "calls_per_s", "{:.0f}"),
    Column("bytes", "payload_bytes"),
]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seconds", type=float, default=0.5, help="time budget per measurement (s)"
    )
    add_json_argument(parser)
    args = parser.parse_args(argv)
    if not args.seconds > 0:
        parser.error(f"--seconds must be > 0, got {args.seconds}")
    rows = run(args.seconds)
    meta = {
        "python": sys.version.split()[0],
        "msgpack": ".".join(map(str, msgpack.version)),
        "machine": platform.machine(),
        "seconds_per_measurement": args.seconds,
    }
    out = Report({"meta": meta, "results": rows}, machine_key="meta")
    out.add_table(rows, COLUMNS)
    out.emit(args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
