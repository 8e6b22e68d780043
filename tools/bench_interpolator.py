"""Benchmark of the interpolator core (runtime.control.interpolation): the 1 kHz tick of both arms.

Both arms follow a smooth path with tremor (2 cm, about 0.1 m/s, 70 um at 9-11 Hz) given as
200 Hz samples, as master poses would arrive. Timed, per tick:

- ``tick[both]``: what the node's loop does with the core each tick: ``set_target`` for each
  arm on the ticks with a new sample (every 5th), ``Interpolator.tick`` (one Ruckig update per
  arm plus prediction, clamping, state and fault bookkeeping) and ``Interpolator.faults``;
- ``tick+encode[both]``: the same plus building and encoding the two Setpoint messages, i.e.
  the node's whole tick except the Zenoh put;
- ``set_target[one]``: one ``set_target`` (validation, velocity estimate);
- ``ruckig_update[one]``: a bare ``Ruckig.update`` + ``pass_to_input`` of one arm on the same
  targets, the floor under the core's bookkeeping.

Also reports the tracking quality of the default horizon and of ``horizon_s = 0`` (largest
and mean ``|setpoint - path|`` after the first second, peak acceleration), which is why the
horizon exists (see runtime/interpolation.py). Prints a table; ``--json PATH`` writes it all.

    .venv/bin/python tools/bench_interpolator.py --ticks 20000 --json out/bench_interpolator.json
"""

from __future__ import annotations

import argparse
import gc
import platform
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import ruckig
from benchlib import Report, add_json_argument, named_rows, timing_columns

from runtime.bus.messages import Setpoint, encode
from runtime.control.interpolation import ArmInterpolator, Interpolator, Limits

RATE_HZ = 1000.0
INPUT_EVERY = 5  # 200 Hz samples
ARMS = ("right", "left")
_W = 2 * np.pi * np.array([0.5, 0.8, 0.3])
_A = np.array([0.02, 0.015, 0.01])
_WT = 2 * np.pi * np.array([9.0, 10.5, 11.3])
_OFFSET = {"right": np.array([0.03, 0.0, 0.01]), "left": np.array([-0.03, 0.0, -0.01])}


def path(arm: str, t: float) -> np.ndarray:
    """Tip position (3,) of ``arm`` at ``t`` s: three sines and a tremor, around its offset."""
    sign = 1.0 if arm == "right" else -1.0
    smooth = _A * np.sin(sign * _W * t + np.array([0.0, 0.0, np.pi / 2]))
    return _OFFSET[arm] + smooth + 70e-6 * np.sin(_WT * t)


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


def _samples(n: int) -> dict[str, list[list[float]]]:
    return {arm: [path(arm, k / RATE_HZ).tolist() for k in range(n)] for arm in ARMS}


def bench_ticks(ticks: int, warmup: int, encode_setpoints: bool) -> list[int]:
    """Per-tick time (ns) of the core for both arms, optionally with the Setpoint encoding."""
    n = warmup + ticks
    samples = _samples(n)
    interp = Interpolator(arms=ARMS, limits=Limits(), rate_hz=RATE_HZ)
    clock = time.perf_counter_ns
    out = []
    for k in range(n):
        now = k / RATE_HZ
        t0 = clock()
        if k % INPUT_EVERY == 0:
            for arm in ARMS:
                interp.set_target(arm, samples[arm][k], now)
        states = interp.tick(now)
        interp.faults(now)
        if encode_setpoints:
            for arm, sp in states.items():
                if sp is not None:
                    msg = Setpoint(
                        arm=arm,
                        position=sp.position,
                        velocity=sp.velocity,
                        acceleration=sp.acceleration,
                        source=sp.source,
                    )
                    encode(msg.stamped(k))
        t1 = clock()
        if k >= warmup:
            out.append(t1 - t0)
    return out


def bench_set_target(ticks: int, warmup: int) -> list[int]:
    """Time (ns) of one ``set_target`` of one arm, samples 5 ms apart."""
    n = warmup + ticks
    samples = _samples(n)["right"]
    arm = ArmInterpolator(Limits(), RATE_HZ)
    clock = time.perf_counter_ns
    out = []
    for k in range(n):
        t0 = clock()
        arm.set_target(samples[k], k * INPUT_EVERY / RATE_HZ)
        t1 = clock()
        if k >= warmup:
            out.append(t1 - t0)
    return out


def bench_bare_ruckig(ticks: int, warmup: int) -> list[int]:
    """Time (ns) of a bare Ruckig update + pass_to_input of one arm on the path."""
    n = warmup + ticks
    samples = _samples(n)["right"]
    limits = Limits()
    otg = ruckig.Ruckig(3, 1.0 / RATE_HZ)
    inp, out_param = ruckig.InputParameter(3), ruckig.OutputParameter(3)
    inp.max_velocity = [limits.max_velocity] * 3
    inp.max_acceleration = [limits.max_acceleration] * 3
    inp.max_jerk = [limits.max_jerk] * 3
    inp.current_position = samples[0]
    inp.minimum_duration = 0.08
    clock = time.perf_counter_ns
    out = []
    for k in range(n):
        inp.target_position = samples[k]
        t0 = clock()
        otg.update(inp, out_param)
        out_param.pass_to_input(inp)
        t1 = clock()
        if k >= warmup:
            out.append(t1 - t0)
    return out


def tracking(horizon_s: float, ticks: int) -> dict[str, float]:
    """Tracking quality of one arm on the path with ``horizon_s``, after the first second."""
    arm = ArmInterpolator(Limits(), RATE_HZ, horizon_s=horizon_s)
    samples = _samples(ticks)["right"]
    errors, peak_acc = [], 0.0
    settle = int(RATE_HZ)
    for k in range(ticks):
        now = k / RATE_HZ
        if k % INPUT_EVERY == 0:
            arm.set_target(samples[k], now)
        sp = arm.tick(now)
        if k >= settle and sp is not None:
            errors.append(float(np.linalg.norm(np.asarray(sp.position) - samples[k])))
            peak_acc = max(peak_acc, float(np.abs(sp.acceleration).max()))
    if not errors:
        raise ValueError(f"tracking: needs more than {settle} ticks, got {ticks}")
    return {
        "horizon_s": horizon_s,
        "max_error_m": max(errors),
        "mean_error_m": sum(errors) / len(errors),
        "peak_acceleration_m_s2": peak_acc,
    }


def run(ticks: int = 20_000, warmup: int = 500) -> dict[str, object]:
    """Run every measurement; return the JSON-able report."""
    if ticks < 1 or warmup < 0:
        raise ValueError(f"ticks must be >= 1 and warmup >= 0, got {ticks}, {warmup}")
    gc.collect()
    timings = {
        "tick[both]": summarize(bench_ticks(ticks, warmup, encode_setpoints=False)),
        "tick+encode[both]": summarize(bench_ticks(ticks, warmup, encode_setpoints=True)),
        "set_target[one]": summarize(bench_set_target(ticks, warmup)),
        "ruckig_update[one]": summarize(bench_bare_ruckig(ticks, warmup)),
    }
    track_ticks = max(ticks, 2 * int(RATE_HZ))
    default_horizon = ArmInterpolator().horizon_s
    return {
        "benchmark": "bench_interpolator",
        "config": {
            "ticks": ticks,
            "warmup": warmup,
            "rate_hz": RATE_HZ,
            "input_hz": RATE_HZ / INPUT_EVERY,
            "limits": Limits().__dict__,
        },
        "timings_us": timings,
        "tracking": {
            "default": tracking(default_horizon, track_ticks),
            "no_horizon": tracking(0.0, track_ticks),
        },
        "platform": {
            "python": platform.python_version(),
            "machine": platform.machine(),
            "ruckig": getattr(ruckig, "__version__", "0.19"),
        },
    }


def report_of(data: dict[str, Any]) -> Report:
    """The timings as a table, then the tracking summary."""
    out = Report(data)
    out.add_table(named_rows(data["timings_us"]), timing_columns())
    for name, row in data["tracking"].items():
        out.add_text(
            f"tracking[{name}, horizon {row['horizon_s']:.3f} s]: "
            f"max {row['max_error_m'] * 1e3:.3f} mm, mean {row['mean_error_m'] * 1e3:.3f} mm, "
            f"peak acceleration {row['peak_acceleration_m_s2']:.2f} m/s^2"
        )
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``--ticks N --warmup N --json PATH``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ticks", type=int, default=20_000, help="timed ticks per measurement")
    parser.add_argument("--warmup", type=int, default=500, help="untimed ticks first")
    add_json_argument(parser)
    args = parser.parse_args(argv)
    if args.ticks < 1 or args.warmup < 0:
        parser.error(f"ticks must be >= 1 and warmup >= 0, got {args.ticks}, {args.warmup}")
    report_of(run(args.ticks, args.warmup)).emit(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
