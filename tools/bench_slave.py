"""Benchmark of the slave core (sim.instruments): the full 1 kHz step and its parts.

Both arms follow a looping path (circles around their nominal tips). Timed, per step:

- ``step_full[<method>]``: command(right) + command(left) + step(), the whole slave cycle
  (validation, IK, collision pre-check, motor targets, stepSimulation, read-back, distance
  check), once for each collision method;
- ``commands[<method>]`` and ``step[<method>]``: the two halves of that cycle;
- ``ik_point`` (the scalar IK the command path uses) and ``ik_checked`` (the array API with
  the limit check), one arm;
- ``distance_analytic`` (capsule segment distance from the measured tips) and
  ``distance_pybullet`` (getClosestPoints between the two shaft links within the query
  distance), at the configurations of the path;
- ``stepSimulation``: PyBullet's step alone.

Also reports the tracking error (measured tip against the setpoint of the same step) and how
many setpoints were refused (0 expected). Prints a table; ``--json PATH`` writes the numbers.

    .venv/bin/python tools/bench_slave.py --steps 5000 --json out/bench_slave.json
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pybullet as pb
from benchlib import Report, add_json_argument, named_rows, timing_columns

from sim.instruments import COLLISION_METHODS, SlaveSim
from sim.scene import DEFAULT_SCENE, NOMINAL_LEFT_TIP, NOMINAL_RIGHT_TIP

LOOP_RADII = (0.01, 0.006)
"""Radius of the right and left circles (m)."""
LOOP_PERIODS = (1.0, 1.5)
"""Period of the right and left circles (s)."""


def loop_path(t: float) -> tuple[np.ndarray, np.ndarray]:
    """Right and left tip setpoints (3,) at time ``t`` (s): circles in the y-z plane.

    Each circle starts at its nominal tip and loops around a centre one radius below it.
    """
    tips = []
    for nominal, radius, period in zip(
        (NOMINAL_RIGHT_TIP, NOMINAL_LEFT_TIP), LOOP_RADII, LOOP_PERIODS, strict=True
    ):
        phase = 2.0 * math.pi * t / period
        offset = np.array([0.0, radius * math.sin(phase), radius * (math.cos(phase) - 1.0)])
        tips.append(nominal + offset)
    return tips[0], tips[1]


def summarize(samples_ns: Sequence[int]) -> dict[str, float]:
    """p50, p99, max and mean of timings in ns, returned in microseconds."""
    us = np.asarray(samples_ns, dtype=float) / 1e3
    return {
        "n": int(us.size),
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
        "mean_us": float(us.mean()),
    }


def _time_each(fn: Callable[[int], object], n: int) -> list[int]:
    clock = time.perf_counter_ns
    out = []
    for k in range(n):
        t0 = clock()
        fn(k)
        out.append(clock() - t0)
    return out


def bench_cycle(method: str, steps: int, warmup: int, rate_hz: float) -> dict[str, object]:
    """Time the full slave cycle along the loop path with one collision method."""
    clock = time.perf_counter_ns
    full, commands, stepping = [], [], []
    max_error, refused = 0.0, 0
    with SlaveSim(DEFAULT_SCENE, rate_hz=rate_hz, collision_method=method) as sim:
        for k in range(warmup + steps):
            right, left = loop_path((k + 1) / rate_hz)
            t0 = clock()
            faults = (sim.command("right", right), sim.command("left", left))
            t1 = clock()
            state = sim.step()
            t2 = clock()
            if k < warmup:
                continue
            full.append(t2 - t0)
            commands.append(t1 - t0)
            stepping.append(t2 - t1)
            refused += sum(f is not None for f in faults)
            error = max(
                float(np.linalg.norm(state.tips[0] - right)),
                float(np.linalg.norm(state.tips[1] - left)),
            )
            max_error = max(max_error, error)
    return {
        "timings": {
            f"step_full[{method}]": summarize(full),
            f"commands[{method}]": summarize(commands),
            f"step[{method}]": summarize(stepping),
        },
        "tracking": {"max_error_m": max_error, "refused": refused},
    }


def bench_parts(steps: int, rate_hz: float) -> dict[str, dict[str, float]]:
    """Time IK, both distance methods and stepSimulation alone."""
    path = [loop_path((k + 1) / rate_hz) for k in range(steps)]
    with SlaveSim(DEFAULT_SCENE, rate_hz=rate_hz) as sim:
        kin = sim.kinematics["right"]
        results = {
            "ik_point": summarize(_time_each(lambda k: kin.ik_point(path[k][0]), steps)),
            "ik_checked": summarize(_time_each(lambda k: kin.ik(path[k][0]), steps)),
        }
        analytic, pybullet, physics = [], [], []
        clock = time.perf_counter_ns
        for right, left in path:
            sim.command("right", right)
            sim.command("left", left)
            sim.step()
            t0 = clock()
            sim.analytic_distance()
            t1 = clock()
            sim.pybullet_distance()
            t2 = clock()
            analytic.append(t1 - t0)
            pybullet.append(t2 - t1)
        cid = sim.client_id
        for _ in range(steps):
            t0 = clock()
            pb.stepSimulation(physicsClientId=cid)
            physics.append(clock() - t0)
        results["distance_analytic"] = summarize(analytic)
        results["distance_pybullet"] = summarize(pybullet)
        results["stepSimulation"] = summarize(physics)
    return results


def run(steps: int = 5000, warmup: int = 200, rate_hz: float = 1000.0) -> dict[str, object]:
    """Run every measurement; return the JSON-able report."""
    if steps < 1 or warmup < 0:
        raise ValueError(f"steps must be >= 1 and warmup >= 0, got {steps}, {warmup}")
    timings: dict[str, dict[str, float]] = {}
    tracking: dict[str, dict[str, float]] = {}
    for method in COLLISION_METHODS:
        cycle = bench_cycle(method, steps, warmup, rate_hz)
        timings.update(cycle["timings"])
        tracking[method] = cycle["tracking"]
    timings.update(bench_parts(steps, rate_hz))
    return {
        "benchmark": "bench_slave",
        "config": {
            "steps": steps,
            "warmup": warmup,
            "rate_hz": rate_hz,
            "path": {"radii_m": LOOP_RADII, "periods_s": LOOP_PERIODS},
        },
        "timings_us": timings,
        "tracking": tracking,
        "platform": {"python": platform.python_version(), "machine": platform.machine()},
    }


def report_of(data: dict[str, Any]) -> Report:
    """The timings as a table, then the tracking summary."""
    out = Report(data)
    out.add_table(named_rows(data["timings_us"]), timing_columns())
    for method, row in data["tracking"].items():
        out.add_text(
            f"tracking[{method}]: max |measured tip - setpoint| = {row['max_error_m']:.3g} m, "
            f"refused setpoints = {row['refused']}"
        )
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``--steps N --warmup N --rate HZ --json PATH``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=5000, help="timed steps per measurement")
    parser.add_argument("--warmup", type=int, default=200, help="untimed steps first")
    parser.add_argument("--rate", type=float, default=1000.0, help="step rate (Hz)")
    add_json_argument(parser)
    args = parser.parse_args(argv)
    if args.steps < 1 or args.warmup < 0 or not args.rate > 0:
        parser.error(
            f"steps must be >= 1, warmup >= 0 and rate > 0, got {args.steps}, "
            f"{args.warmup}, {args.rate}"
        )
    report_of(run(args.steps, args.warmup, args.rate)).emit(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
