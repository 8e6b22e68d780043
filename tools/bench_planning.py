"""Benchmark of the dtw_lwr planner: planning latency, learning time and DTW speed.

- planning latency: ``plan`` on a fitted planner (8 demonstrations; N = 200 and 1000 steps;
  D = 3 and 6), median and 99th percentile over ``--calls`` calls, from initial conditions
  inside the training cloud; beside it, in the same run and interleaved call by call, a
  plain weighted sum of the same time-normalised demonstrations (``w @ Y``, the least any
  planner of this kind must do), and the ratio of the two medians (robust on a shared
  machine: aim at most 3);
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
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from benchlib import machine_info

from plugins.dtw_lwr import DTWLWRPlanner, dtw
from runtime.planning import Demonstration

PLAN_TARGET_MS = 0.1  # at N = 1000, D = 6, M = 8
PLAN_TARGET_RATIO = 3.0  # plan median / plain weighted sum median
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
    flat = planner.lwr_states_.reshape(planner.lwr_states_.shape[0], -1)
    weights = np.full(flat.shape[0], 1.0 / flat.shape[0])
    for q in queries[:8]:  # warm-up
        planner.plan(q)
        weights @ flat
    times, sums = [], []
    for i in range(calls):
        q = queries[i % len(queries)]
        start = time.perf_counter()
        planner.plan(q)
        mid = time.perf_counter()
        weights @ flat
        sums.append(time.perf_counter() - mid)
        times.append(mid - start)
    ms, sum_ms = np.array(times) * 1e3, np.array(sums) * 1e3
    return {
        "n_steps": n_steps,
        "n_dims": n_dims,
        "n_demos": n_demos,
        "calls": calls,
        "median_ms": float(np.median(ms)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        "weighted_sum_median_ms": float(np.median(sum_ms)),
        "ratio_to_weighted_sum": float(np.median(ms) / np.median(sum_ms)),
        "target_ms": PLAN_TARGET_MS,
        "target_ratio": PLAN_TARGET_RATIO,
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
        "d": planner.d_,
        "reg": planner.reg_,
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
        "machine_info": machine_info(loadavg=list(os.getloadavg()), numpy=np.__version__),
        "plan": plan_rows,
        "fit": fit_row,
        "dtw": dtw_rows,
    }


def print_table(report: dict[str, Any]) -> None:
    """The report as three small tables."""
    print(
        f"{'plan: N':>10} {'D':>3} {'M':>3} {'calls':>6} {'median ms':>10} {'p99 ms':>8} "
        f"{'w@Y ms':>8} {'ratio':>6}"
    )
    for r in report["plan"]:
        print(
            f"{r['n_steps']:>10} {r['n_dims']:>3} {r['n_demos']:>3} {r['calls']:>6} "
            f"{r['median_ms']:>10.4f} {r['p99_ms']:>8.4f} {r['weighted_sum_median_ms']:>8.4f} "
            f"{r['ratio_to_weighted_sum']:>6.2f}"
        )
    f = report["fit"]
    print(
        f"fit: {f['n_demos']} demos x {f['n_samples']} samples, D = {f['n_dims']}, "
        f"N = {f['n_steps']}: median {f['median_s']:.3f} s (max {f['max_s']:.3f} s, "
        f"{f['n_iter']} rounds, converged {f['converged']})"
    )
    print(
        f"{'dtw: n':>10} {'d':>3} {'ours ms':>9} {'dd matrix+path':>15} {'ratio':>6} "
        f"{'dd path':>8} {'ratio':>6}"
    )
    for r in report["dtw"]:
        mp = r.get("dtaidistance_matrix_path_ms", float("nan"))
        p = r.get("dtaidistance_path_ms", float("nan"))
        print(
            f"{r['n_samples']:>10} {r['n_dims']:>3} {r['ours_ms']:>9.3f} {mp:>15.3f} "
            f"{r.get('ratio_matrix_path', float('nan')):>6.2f} {p:>8.3f} "
            f"{r.get('ratio_path', float('nan')):>6.2f}"
        )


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
    parser.add_argument("--json", type=Path, default=None, help="write the report here")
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
    report = run(args)
    print_table(report)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
