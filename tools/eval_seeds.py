"""Leave-one-out on the emulated surgeon over several seeds: success counts and mean errors.

For each task and seed, 9 demonstrations (``sim.tasks.generate_demonstrations``); each held
out in turn, the planner learns on the other 8 and plans from the held-out initial
condition; the plan is judged by ``sim.tasks.task_success`` against the held-out start (the
same success function as ``lfd eval``), as planned and as executed (after the executive's
contact clearance, :data:`CONTACT_CLEARANCE`). Beside the registered planners, the plain mean of
the other demonstrations (in normalised time) is scored the same way (``mean``), and the
residual of a global affine fit of the clean scripts (``sim.tasks.affine_residual``) is
printed per task.

    .venv/bin/python tools/eval_seeds.py --seeds 0 1 2 3 4 [--json out/eval_seeds.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from runtime.planning import Trajectory, parse_param
from runtime.planning.evaluation import leave_one_out
from runtime.planning.metrics import mean_error, time_normalise
from sim.evaluation import task_success_fn
from sim.tasks import TASKS, affine_residual, generate_demonstrations, return_tolerance

N_STEPS = 200
CONTACT_CLEARANCE = 0.0008
"""The executive's default ``contact_clearance`` (m): "as executed" judges each plan after
:func:`sim.execution.keep_clearance`, as the executive sends it to the slave."""


def mean_of_others(demos: list, success, executed) -> tuple[float, int, int]:
    """Mean error (m), successes as planned and as executed of the plain mean of the other
    demonstrations."""
    errors, successes, executed_successes = [], 0, 0
    for j, held in enumerate(demos):
        others = [time_normalise(d.t, d.states, N_STEPS) for i, d in enumerate(demos) if i != j]
        states = np.mean(others, axis=0)
        errors.append(mean_error(states, time_normalise(held.t, held.states, N_STEPS)))
        plan = Trajectory(np.linspace(0.0, 1.0, N_STEPS), states)
        successes += bool(success(plan, held)["success"])
        executed_successes += bool(executed(plan, held)["success"])
    return float(np.mean(errors)), successes, executed_successes


def evaluate(tasks, seeds, planners, params) -> dict[str, Any]:
    """Per task and planner: successes and mean error per seed."""
    results: dict[str, Any] = {}
    for task in tasks:
        results[task] = {
            name: {"successes": [], "executed_successes": [], "mean_error": []}
            for name in [*planners, "mean"]
        }
        for seed in seeds:
            demos = generate_demonstrations(task, 9, seed)
            success = task_success_fn(task, return_tolerance(demos))
            executed = task_success_fn(task, return_tolerance(demos), CONTACT_CLEARANCE)
            for name in planners:
                summary, plans = leave_one_out(
                    demos, name, params.get(name), success_fn=success, timing_repeats=1
                )
                trials = summary.trials
                results[task][name]["successes"].append(sum(bool(t.success) for t in trials))
                results[task][name]["executed_successes"].append(
                    sum(
                        bool(executed(plan, held)["success"])
                        for plan, held in zip(plans, demos, strict=True)
                        if plan is not None
                    )
                )
                results[task][name]["mean_error"].append(summary.aggregate()["mean_error"])
            err, ok, ok_executed = mean_of_others(demos, success, executed)
            results[task]["mean"]["successes"].append(ok)
            results[task]["mean"]["executed_successes"].append(ok_executed)
            results[task]["mean"]["mean_error"].append(err)
        results[task]["affine_residual"] = [affine_residual(task, 9, s) for s in seeds]
    return results


def table(results: dict[str, Any]) -> str:
    lines = [
        "| task | planner | successes per seed (of 9) | total | as executed, per seed | total "
        "| mean error (mm) |",
        "|---|---|---|---:|---|---:|---:|",
    ]
    for task, per in results.items():
        for name, r in per.items():
            if name == "affine_residual":
                continue
            n = 9 * len(r["successes"])
            counts = " ".join(str(c) for c in r["successes"])
            executed = " ".join(str(c) for c in r["executed_successes"])
            lines.append(
                f"| {task} | {name} | {counts} | {sum(r['successes'])}/{n} | {executed} "
                f"| {sum(r['executed_successes'])}/{n} "
                f"| {1e3 * float(np.mean(r['mean_error'])):.2f} |"
            )
    lines += [
        "",
        "| task | global affine LOO residual (mm, per seed) | local 1 cm (mm, max) |",
        "|---|---|---:|",
    ]
    for task, per in results.items():
        res = per["affine_residual"]
        glob = " ".join(f"{1e3 * r['global_mean']:.2f}" for r in res)
        local = max(r["local_max"] for r in res)
        lines.append(f"| {task} | {glob} | {1e3 * local:.3f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--tasks", nargs="+", choices=TASKS, default=list(TASKS))
    parser.add_argument("--planners", nargs="+", default=["dtw_lwr", "nearest", "promp"])
    parser.add_argument("--param", action="append", default=[], metavar="PLANNER.KEY=VALUE")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    params: dict[str, dict[str, Any]] = {}
    for item in args.param:
        key, value = parse_param(item)
        name, _, param = key.partition(".")
        params.setdefault(name, {})[param] = value
    results = evaluate(args.tasks, args.seeds, args.planners, params)
    print(table(results))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"seeds": args.seeds, "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
