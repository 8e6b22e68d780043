"""Leave-one-out evaluation of planners, as in the paper's Section IV-A.

Every demonstration is held out in turn: the planner learns on the others, plans from the
held-out initial condition, and the plan is compared with the held-out demonstration in
normalised time (see :mod:`runtime.planning.metrics`). A task-specific success check can be
passed in, so this module stays free of any particular task or simulator.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from runtime.planning import Demonstration, Planner, PlanningError, Trajectory, get_planner
from runtime.planning.metrics import jerk_norm, mean_error, rms_error, time_normalise

SuccessFn = Callable[[Trajectory, Demonstration], dict[str, Any]]
ProgressFn = Callable[[str], None]


@dataclass
class Trial:
    """One held-out trial: the index held out, the metrics, the success details and what the
    planner's ``fit`` chose (:meth:`runtime.planning.Planner.fit_report`)."""

    held_out: int
    mean_error: float
    rms_error: float
    jerk_planned: float
    jerk_demonstrated: float
    plan_ms: float
    success: bool | None = None
    details: dict[str, Any] = field(default_factory=dict)
    error: str | None = None
    fit: dict[str, Any] = field(default_factory=dict)


@dataclass
class PlannerSummary:
    """The trials of one planner on one data set and their aggregates."""

    planner: str
    trials: list[Trial]

    def aggregate(self) -> dict[str, Any]:
        """Means over the trials that planned, the median planning time, the success rate."""
        ok = [t for t in self.trials if t.error is None]
        n = len(self.trials)

        def mean_of(name: str) -> float | None:
            return float(np.mean([getattr(t, name) for t in ok])) if ok else None

        judged = [t for t in self.trials if t.success is not None or t.error is not None]
        successes = sum(1 for t in judged if t.success)
        return {
            "mean_error": mean_of("mean_error"),
            "rms_error": mean_of("rms_error"),
            "jerk_planned": mean_of("jerk_planned"),
            "jerk_demonstrated": mean_of("jerk_demonstrated"),
            "plan_ms_p50": float(np.median([t.plan_ms for t in ok])) if ok else None,
            "success": successes / len(judged) if judged else None,
            "n_trials": n,
            "n_failed_to_plan": n - len(ok),
        }

    def as_dict(self) -> dict[str, Any]:
        """Aggregates plus every trial, JSON-ready."""
        return {**self.aggregate(), "trials": [asdict(t) for t in self.trials]}


def time_plan(planner: Planner, query: np.ndarray, repeats: int) -> tuple[Trajectory, float]:
    """Plan ``repeats`` times and return the plan and the median time in milliseconds."""
    times = []
    traj = None
    for _ in range(max(1, repeats)):
        start = time.perf_counter()
        traj = planner.plan(query)
        times.append((time.perf_counter() - start) * 1e3)
    assert traj is not None
    return traj, float(np.median(times))


def evaluate_trial(
    planner: Planner,
    train: Sequence[Demonstration],
    held_out: Demonstration,
    index: int,
    success_fn: SuccessFn | None = None,
    timing_repeats: int = 5,
) -> tuple[Trial, Trajectory | None]:
    """Fit on ``train``, plan from ``held_out``'s initial condition and score the plan."""
    try:
        planner.fit(list(train))
        traj, plan_ms = time_plan(planner, held_out.initial_condition, timing_repeats)
    except PlanningError as exc:
        nan = float("nan")
        trial = Trial(index, nan, nan, nan, nan, nan, success=False, error=str(exc))
        return trial, None
    n = traj.states.shape[0]
    demo = time_normalise(held_out.t, held_out.states, n)
    fit = planner.fit_report()
    trial = Trial(
        held_out=index,
        mean_error=mean_error(traj.states, demo),
        rms_error=rms_error(traj.states, demo),
        jerk_planned=jerk_norm(traj.states),
        jerk_demonstrated=jerk_norm(demo),
        plan_ms=plan_ms,
        fit=fit,
    )
    if success_fn is not None:
        details = success_fn(traj, held_out)
        trial.success = bool(details.get("success"))
        trial.details = {k: v for k, v in details.items() if k != "success"}
    return trial, traj


def leave_one_out(
    demos: Sequence[Demonstration],
    planner_name: str,
    params: dict[str, Any] | None = None,
    success_fn: SuccessFn | None = None,
    progress: ProgressFn | None = None,
    timing_repeats: int = 5,
) -> tuple[PlannerSummary, list[Trajectory | None]]:
    """Hold out each demonstration in turn and evaluate ``planner_name`` on it.

    Parameters
    ----------
    demos : list of Demonstration
        The data set (M demonstrations); each trial trains on M - 1.
    planner_name : str
        A registered planner.
    params : dict, optional
        Parameters of the planner.
    success_fn : callable, optional
        ``success_fn(trajectory, held_out) -> dict`` with at least ``success``.
    progress : callable, optional
        Called with a short line after each trial.

    Returns
    -------
    summary : PlannerSummary
        Per-trial metrics and aggregates.
    plans : list of Trajectory or None
        The plan of each trial (None where planning failed), in held-out order.
    """
    trials: list[Trial] = []
    plans: list[Trajectory | None] = []
    for j, held in enumerate(demos):
        planner = get_planner(planner_name, **(params or {}))
        train = [d for i, d in enumerate(demos) if i != j]
        trial, traj = evaluate_trial(planner, train, held, j, success_fn, timing_repeats)
        trials.append(trial)
        plans.append(traj)
        if progress is not None:
            status = "error" if trial.error else f"mean error {trial.mean_error:.4g}"
            progress(f"{planner_name}: trial {j + 1}/{len(demos)} {status}")
    return PlannerSummary(planner_name, trials), plans
