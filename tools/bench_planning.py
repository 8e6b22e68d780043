"""Benchmark of the dtw_lwr planner: planning latency, learning time and DTW speed.

- planning latency: ``plan`` on a fitted planner (8 demonstrations; N = 200 and 1000 steps;
  D = 3 and 6), median and 99th percentile over ``--calls`` calls, from initial conditions
  inside the training cloud;
- learning time: ``fit`` on 9 demonstrations of 1000 samples (median of ``--repeat``);
- DTW of two 1000-sample sequences (D = 3 and D = 1): :func:`plugins.dtw_lwr.dtw` (eq. 6,
  cost + path) beside dtaidistance's C DTW on the same data, and the ratio ours / theirs.
  dtaidistance is timed for the full matrix + path (``warping_paths(..., use_c=True)`` then
  ``best_path``) and for its C path routine (``warping_path(..., use_c=True)``); it uses the
  standard step pattern over the full matrix, ours the banded eq. 6.

Printed as a table; ``--json PATH`` writes every number. The machine is shared, so compare
ratios measured in one run.

Usage::

    .venv/bin/python tools/bench_planning.py --json out/bench_planning.json
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from benchlib import Column, Report, add_json_argument

from plugins.dtw_lwr import DTWLWRPlanner, dtw
from runtime.planning import Demonstration

PLAN_TARGET_MS = 1.0
FIT_TARGET_S = 1.0
DTW_TARGET_RATIO = 2.0


def make_demos(
    n_demos: int, n_samples: int, n_dims: int, seed: int = 0, n_features: int = 3
) -> list[Demonstration]:
    """Demonstrations of a looping motion whose size and offset depend on the condition.

    Each has its own duration (8-12 s), a smooth random time warp and its initial condition
    xi in [-0.02, 0.02]^K metres.
    """
    rng = np.random.default_rng(seed)
    demos = []
    for j in range(n_demos):
        xi = rng.uniform(-0.02, 0.02, n_features)
        duration = rng.uniform(8.0, 12.0)
        t = np.linspace(0.0, duration, n_samples)
        s = t / duration
        phase = s + rng.uniform(-0.05, 0.05) * np.sin(np.pi * s) ** 2
        columns = []
        for k in range(n_dims):
            amp = 0.02 * (1.0 + 10.0 * xi[k % n_features])
            columns.append(amp * np.sin(2.0 * np.pi * (k % 3 + 1) * phase) + xi[k % n_features])
        meta = {"name": f"bench[{j}]"}
        demos.append(Demonstration(t, np.column_stack(columns), xi, meta))
    return demos


def _timed(fn: Callable[[], Any], repeat: int) -> list[float]:
    """Wall times in seconds of ``repeat`` calls of ``fn``."""
    out = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        out.append(time.perf_counter() - start)
    return out


def bench_plan(n_steps: int, n_dims: int, n_demos: int, calls: int, seed: int) -> dict[str, Any]:
    """Latency of ``plan`` in ms (median, p99, max) for one configuration."""
    demos = make_demos(n_demos, max(n_steps, 200), n_dims, seed)
    planner = DTWLWRPlanner(n_steps=n_steps).fit(demos)
    rng = np.random.default_rng(seed + 1)
    ics = planner.initial_conditions_
    queries = [
        ics.mean(axis=0) + 0.5 * (ics[rng.integers(len(ics))] - ics.mean(axis=0))
        for _ in range(min(calls, 64))
    ]
    for q in queries[:8]:  # warm-up
        planner.plan(q)
    times = []
    for i in range(calls):
        q = queries[i % len(queries)]
        start = time.perf_counter()
        planner.plan(q)
        times.append(time.perf_counter() - start)
    ms = np.array(times) * 1e3
    return {
        "n_steps": n_steps,
        "n_dims": n_dims,
        "n_demos": n_demos,
        "calls": calls,
        "median_ms": float(np.median(ms)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        "target_ms": PLAN_TARGET_MS,
    }


def bench_fit(
    n_demos: int, n_samples: int, n_dims: int, n_steps: int, repeat: int, seed: int
) -> dict[str, Any]:
    """Time of ``fit`` (default parameters but ``n_steps``) in seconds."""
    demos = make_demos(n_demos, n_samples, n_dims, seed)
    planner = DTWLWRPlanner(n_steps=n_steps)
    times = _timed(lambda: planner.fit(demos), repeat)
    return {
        "n_demos": n_demos,
        "n_samples": n_samples,
        "n_dims": n_dims,
        "n_steps": planner.n_steps,
        "n_iter": planner.n_iter_,
        "converged": planner.converged_,
        "median_s": float(np.median(times)),
        "max_s": float(max(times)),
        "target_s": FIT_TARGET_S,
    }


def _dtaidistance_calls(x: np.ndarray, y: np.ndarray) -> dict[str, Callable[[], Any]]:
    """dtaidistance's C routines on (x, y), or {} when it is not installed."""
    try:
        from dtaidistance import dtw as dd
        from dtaidistance import dtw_ndim
    except ImportError:  # pragma: no cover - optional dev dependency
        return {}
    if x.ndim == 1:
        return {
            "matrix_path": lambda: dd.best_path(dd.warping_paths(x, y, use_c=True)[1]),
            "path": lambda: dd.warping_path(x, y, use_c=True),
            "distance": lambda: dd.distance_fast(x, y),
        }
    return {
        "matrix_path": lambda: dd.best_path(dtw_ndim.warping_paths(x, y, use_c=True)[1]),
        "path": lambda: dtw_ndim.warping_path(x, y, use_c=True),
        "distance": lambda: dtw_ndim.distance_fast(x, y),
    }


def bench_dtw(n_samples: int, n_dims: int, repeat: int, seed: int) -> dict[str, Any]:
    """Our eq. 6 DTW beside dtaidistance's C DTW on two random-walk sequences."""
    rng = np.random.default_rng(seed)
    shape = (n_samples,) if n_dims == 1 else (n_samples, n_dims)
    x = np.cumsum(rng.normal(size=shape), axis=0)
    y = np.cumsum(rng.normal(size=shape), axis=0)
    ours = float(np.median(_timed(lambda: dtw(x, y), repeat))) * 1e3
    row: dict[str, Any] = {"n_samples": n_samples, "n_dims": n_dims, "ours_ms": ours}
    for name, fn in _dtaidistance_calls(x, y).items():
        fn()  # warm-up (loads the C library)
        theirs = float(np.median(_timed(fn, repeat))) * 1e3
        row[f"dtaidistance_{name}_ms"] = theirs
        row[f"ratio_{name}"] = ours / theirs
    row["target_ratio"] = DTW_TARGET_RATIO
    return row


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Every measurement, as one JSON-able dict."""
    plan_rows = [
        bench_plan(n, d, args.demos, args.calls, args.seed) for n in args.steps for d in args.dims
    ]
    fit_row = bench_fit(args.fit_demos, args.fit_samples, 6, args.fit_steps, args.repeat, args.seed)
    dtw_rows = [bench_dtw(args.dtw_samples, d, args.repeat, args.seed) for d in (3, 1)]
    return {
        "benchmark": "bench_planning",
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "machine": platform.machine(),
        "plan": plan_rows,
        "fit": fit_row,
        "dtw": dtw_rows,
    }


PLAN_COLUMNS = [
    Column("plan: N", "n_steps", align=">"),
    Column("D", "n_dims"),
    Column("M", "n_demos"),
    Column("calls"),
    Column("median ms", "median_ms", "{:.4f}"),
    Column("p99 ms", "p99_ms", "{:.4f}"),
]
DTW_COLUMNS = [
    Column("dtw: n", "n_samples", align=">"),
    Column("d", "n_dims"),
    Column("ours ms", "ours_ms", "{:.3f}"),
    Column("dd matrix+path", "dtaidistance_matrix_path_ms", "{:.3f}"),
    Column("ratio", "ratio_matrix_path", "{:.2f}"),
    Column("dd path", "dtaidistance_path_ms", "{:.3f}"),
    Column("ratio", "ratio_path", "{:.2f}"),
]


def report_of(data: dict[str, Any]) -> Report:
    """The report as two small tables and a line about the fit."""
    out = Report(data, machine_key="machine_info")
    out.add_table(data["plan"], PLAN_COLUMNS)
    f = data["fit"]
    out.add_text(
        f"fit: {f['n_demos']} demos x {f['n_samples']} samples, D = {f['n_dims']}, "
        f"N = {f['n_steps']}: median {f['median_s']:.3f} s (max {f['max_s']:.3f} s, "
        f"{f['n_iter']} rounds, converged {f['converged']})"
    )
    out.add_table(data["dtw"], DTW_COLUMNS)
    return out


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=2000, help="plan calls per configuration")
    parser.add_argument("--steps", type=int, nargs="+", default=[200, 1000], help="N values")
    parser.add_argument("--dims", type=int, nargs="+", default=[3, 6], help="D values")
    parser.add_argument("--demos", type=int, default=8, help="demonstrations for planning")
    parser.add_argument("--fit-demos", type=int, default=9)
    parser.add_argument("--fit-samples", type=int, default=1000)
    parser.add_argument("--fit-steps", type=int, default=200, help="n_steps of the fit")
    parser.add_argument("--dtw-samples", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=5, help="repeats of fit and of DTW")
    parser.add_argument("--seed", type=int, default=0)
    add_json_argument(parser)
    args = parser.parse_args(argv)
    for name in ("calls", "demos", "fit_demos", "repeat"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")
    if min(*args.steps, args.fit_steps) < 3 or min(args.fit_samples, args.dtw_samples) < 3:
        parser.error("--steps, --fit-steps, --fit-samples and --dtw-samples must be >= 3")
    if args.demos < 2 or args.fit_demos < 2:
        parser.error("--demos and --fit-demos must be >= 2")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    report_of(run(args)).emit(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
