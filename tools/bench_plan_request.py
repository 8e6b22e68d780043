"""Plan requests over Zenoh against the planner node, beside the in-process plan; swap times.

The benchmark opens a rendezvous session (loopback, multicast off), starts one planner node
process (``python -m runtime.bus.node_main``, as the launcher does) serving ``--task`` from
the built-in tasks' generated demonstrations, and measures, for each planner of
``--planners`` (swapped in live, in that order):

- ``inproc``: ``plan(ic)`` of the same planner fitted in this process on the same
  demonstrations (the planner alone);
- ``service``: :meth:`runtime.planning.service.PlannerService.plan` in this process (the
  node's core: checks, coverage, plan);
- ``rtt``: a :class:`~runtime.bus.messages.PlanRequest` query to ``{prefix}/planner/plan``
  and its decoded :class:`~runtime.bus.messages.PlanReply` (encode, two Zenoh hops, decode
  and validation on both sides, the plan), sequentially, ``--count`` times;
- ``node_plan_ms``: the reply's own ``plan_ms`` (the core's time inside the node);
- the swap: a :class:`~runtime.bus.messages.PlannerSelect` query until its Ack (the refit of
  every task in the node), from another planner, ``--swaps`` times per planner, beside the
  in-process ``fit``.

Initial conditions are the training ones plus a seeded offset of 2 mm (inside the coverage).
Times in milliseconds; the ratios ``rtt_p50 / inproc_p50`` and ``swap / fit`` are what to
compare between machines, with the speed probe that :class:`benchlib.Report` prints.

Usage::

    .venv/bin/python tools/bench_plan_request.py --count 500 --json out/bench_plan_request.json
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from bench_roundtrip import NodeProc, free_port, wait_alive
from benchlib import Column, Report, add_json_argument, loadavg

from runtime.bus.keys import Keys
from runtime.bus.messages import Ack, PlannerSelect, PlanReply, PlanRequest
from runtime.bus.query import Requester
from runtime.bus.zenoh_config import ZenohSection
from runtime.planning import available_planners, get_planner
from runtime.planning.service import PlannerService
from sim.tasks import TASKS, generate_demonstrations

N_DEMOS, SEED = 9, 0
TIMEOUT_S = 60.0


def percentiles(samples_ms: list[float]) -> dict[str, float]:
    """p50, p99 and max of the samples (ms), rounded to the microsecond."""
    a = np.asarray(samples_ms, dtype=float)
    p50, p99 = np.percentile(a, [50, 99])
    return {"p50": round(float(p50), 3), "p99": round(float(p99), 3), "max": round(a.max(), 3)}


def timed(fn: Any, *args: Any) -> tuple[float, Any]:
    """(milliseconds, result) of one call."""
    start = time.perf_counter()
    out = fn(*args)
    return (time.perf_counter() - start) * 1e3, out


def queries(task: str, count: int, seed: int) -> list[np.ndarray]:
    """``count`` initial conditions: training ones plus a 2 mm offset in a random direction."""
    demos = generate_demonstrations(task, n_demos=N_DEMOS, seed=SEED)
    ics = np.stack([d.initial_condition for d in demos])
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        step = rng.normal(size=3)
        out.append(ics[i % len(ics)] + 0.002 * step / np.linalg.norm(step))
    return out


def in_process(task: str, planner: str, ics: list[np.ndarray]) -> dict[str, Any]:
    """Fit time, and plan time of the planner alone and of the node's core, in this process."""
    demos = generate_demonstrations(task, n_demos=N_DEMOS, seed=SEED)
    fit_ms, fitted = timed(get_planner(planner).fit, demos)
    service = PlannerService()
    service.add_demonstrations(task, demos, "bench")
    service.select(planner)
    for ic in ics[:20]:  # warm caches
        fitted.plan(ic)
    plan_ms = [timed(fitted.plan, ic)[0] for ic in ics]
    service_ms = [timed(service.plan, task, ic)[0] for ic in ics]
    return {
        "fit_ms": round(fit_ms, 3),
        "inproc": percentiles(plan_ms),
        "service": percentiles(service_ms),
    }


def over_zenoh(
    session: zenoh.Session,
    keys: Keys,
    planner: str,
    other: str,
    ics: list[np.ndarray],
    swaps: int,
    task: str,
) -> dict[str, Any]:
    """Swap the node from ``other`` to ``planner`` (timed, ``swaps`` times), then time
    ``len(ics)`` plan requests."""
    select = Requester(session, keys.planner_select(), Ack, TIMEOUT_S)
    plan = Requester(session, keys.planner_plan(), PlanReply, TIMEOUT_S)
    try:
        swap_ms = []
        for i in range(swaps):  # from another planner each time: a swap to the same is a no-op
            for target in (other, planner):
                ms, ack = timed(select.ask, PlannerSelect(request_id=f"s{i}", planner=target))
                if not ack.ok:
                    raise RuntimeError(f"swap to {target} refused: {ack.error}")
            swap_ms.append(ms)
        rtt, node_ms = [], []
        warm = ics[:20]  # warm-up requests, not timed
        for i, ic in enumerate([*warm, *ics]):
            request = PlanRequest(request_id=f"p{i}", task=task, initial_condition=tuple(ic))
            ms, reply = timed(plan.ask, request)
            if not reply.ok or reply.planner != planner:
                raise RuntimeError(f"plan refused or wrong planner: {reply.code} {reply.error}")
            if i >= len(warm):
                rtt.append(ms)
                node_ms.append(reply.plan_ms)
    finally:
        select.close()
        plan.close()
    return {
        "swap": percentiles(swap_ms),
        "rtt": percentiles(rtt),
        "node_plan_ms": percentiles(node_ms),
    }


def run(args: argparse.Namespace, tmp: Path) -> list[dict[str, Any]]:
    """One row per planner."""
    prefix = f"bench_plan_{os.getpid()}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    ics = queries(args.task, args.count, args.seed)
    rows = []
    with zenoh.open(ZenohSection(listen=[endpoint]).to_zenoh_config()) as session:
        spec = {
            "name": "planner",
            "kind": "planner",
            "params": {
                "planner": args.planners[0],
                "tasks": [args.task],
                "n_demos": N_DEMOS,
                "seed": SEED,
            },
            "prefix": prefix,
            "zenoh": ZenohSection(connect=[endpoint]).to_dict(),
            "output_dir": str(tmp),
            "log_level": "WARNING",
        }
        node = NodeProc(tmp, spec)
        try:
            wait_alive(session, prefix, ["planner"], [node], timeout=60.0)
            for planner in args.planners:
                local = in_process(args.task, planner, ics)
                other = next((p for p in args.planners if p != planner), "nearest")
                if other == planner:
                    other = "dtw_lwr"
                keys = Keys(prefix)
                remote = over_zenoh(session, keys, planner, other, ics, args.swaps, args.task)
                rows.append(row_of(planner, args.task, local, remote))
                print(f"done {planner}", file=sys.stderr)
        finally:
            code = node.stop()
            if code not in (0, None):
                print(f"warning: planner node exited {code}:\n{node.log()}", file=sys.stderr)
    return rows


def row_of(
    planner: str, task: str, local: dict[str, Any], remote: dict[str, Any]
) -> dict[str, Any]:
    """The table row of one planner."""
    inproc, rtt = local["inproc"], remote["rtt"]
    return {
        "planner": planner,
        "task": task,
        "inproc_p50_ms": inproc["p50"],
        "inproc_p99_ms": inproc["p99"],
        "service_p50_ms": local["service"]["p50"],
        "node_plan_p50_ms": remote["node_plan_ms"]["p50"],
        "rtt_p50_ms": rtt["p50"],
        "rtt_p99_ms": rtt["p99"],
        "rtt_max_ms": rtt["max"],
        "rtt_over_inproc_p50": round(rtt["p50"] / max(inproc["p50"], 1e-6), 1),
        "fit_ms": local["fit_ms"],
        "swap_p50_ms": remote["swap"]["p50"],
        "swap_max_ms": remote["swap"]["max"],
        "swap_over_fit": round(remote["swap"]["p50"] / max(local["fit_ms"], 1e-6), 2),
        "loadavg_1min": round(os.getloadavg()[0], 2),
    }


COLUMNS = [
    Column("planner"),
    Column("inproc p50 ms", "inproc_p50_ms", "{:.3f}"),
    Column("node plan p50 ms", "node_plan_p50_ms", "{:.3f}"),
    Column("rtt p50 ms", "rtt_p50_ms", "{:.3f}"),
    Column("rtt p99 ms", "rtt_p99_ms", "{:.3f}"),
    Column("rtt/inproc p50", "rtt_over_inproc_p50", "{:.1f}"),
    Column("fit ms", "fit_ms", "{:.1f}"),
    Column("swap p50 ms", "swap_p50_ms", "{:.1f}"),
    Column("swap/fit", "swap_over_fit", "{:.2f}"),
]


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=500, help="plan requests per planner")
    parser.add_argument("--swaps", type=int, default=5, help="timed swaps per planner")
    parser.add_argument("--task", default="looping_two_arms", choices=TASKS)
    parser.add_argument(
        "--planners", default="dtw_lwr,nearest", help="comma-separated, swapped in this order"
    )
    parser.add_argument("--seed", type=int, default=1, help="seed of the query offsets")
    add_json_argument(parser)
    args = parser.parse_args(argv)
    if args.count < 1:
        parser.error(f"--count must be >= 1, got {args.count}")
    if args.swaps < 1:
        parser.error(f"--swaps must be >= 1, got {args.swaps}")
    args.planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    unknown = [p for p in args.planners if p not in available_planners()]
    if unknown or not args.planners:
        parser.error(f"unknown planner(s) {unknown}; known: {', '.join(available_planners())}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_plan_") as tmp:
        rows = run(args, Path(tmp))
    report = Report(
        {
            "benchmark": "plan_request",
            "count": args.count,
            "swaps": args.swaps,
            "task": args.task,
            "rows": rows,
        },
        loadavg=loadavg(),
    )
    report.add_table(rows, COLUMNS)
    report.emit(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
