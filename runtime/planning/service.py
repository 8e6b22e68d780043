"""The planning service: one planner plugin, one model per task, plans and live swaps.

The pure core of the planner node (:mod:`runtime.nodes.planner`), usable without a bus.

- :meth:`PlannerService.add_demonstrations` stores a task's demonstrations (what a swap
  refits on); :meth:`PlannerService.select` builds every task's model with one planner
  (fitted on the stored demonstrations, or loaded from saved models) and swaps them in at
  once. A swap that fails (unknown planner, bad parameter, unreadable model, a fit that
  fails) raises :class:`SelectError` and leaves the models being served untouched.
- :meth:`PlannerService.plan` plans for a task from an initial condition, after checking its
  dimension and that it lies within the demonstrations' coverage; every refusal is a
  :class:`PlanRefused` with a stable ``code`` and a message naming the problem.

Thread safety: what is served is one immutable :class:`Served` snapshot, replaced by a
single assignment under a lock. A plan reads the snapshot once at its start, so a plan that
is being computed during a swap finishes with the planner it started with; swaps are
serialised among themselves.

Coverage: a task accepts an initial condition whose distance to the nearest training initial
condition is at most its coverage radius: the node's ``coverage_radius`` when set, else
:func:`auto_coverage_radius` of the training initial conditions (the largest distance from
one of them to its nearest neighbour: a query is then never further from the data than the
loneliest demonstration is from the others).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from runtime.planning.contract import (
    Demonstration,
    Planner,
    PlanningError,
    Trajectory,
    get_planner,
)

TIP_ARMS = ("right", "left")
"""Arm of each block of 3 state columns: the right tip, then the left tip (eq. 14)."""


class SelectError(PlanningError):
    """A swap that could not be made; the message says why (the old planner keeps serving)."""


class PlanRefused(PlanningError):
    """A plan request that cannot be served.

    Parameters
    ----------
    code : str
        Stable identifier: ``unknown_task``, ``wrong_planner``, ``no_model``,
        ``bad_dimension``, ``outside_coverage``, ``planner_error``.
    message : str
        What is wrong, naming the task, the values and the limits.
    facts : float
        Numbers a client may use (``nearest_distance``, ``coverage_radius``).
    """

    def __init__(self, code: str, message: str, **facts: float) -> None:
        super().__init__(message)
        self.code = code
        self.facts = facts


def auto_coverage_radius(initial_conditions: np.ndarray) -> float | None:
    """The largest nearest-neighbour distance among the training initial conditions.

    Parameters
    ----------
    initial_conditions : ndarray of shape (M, K)

    Returns
    -------
    radius : float or None
        None for fewer than two demonstrations (no spacing to measure: not checked).
    """
    ics = np.asarray(initial_conditions, dtype=np.float64)
    if ics.shape[0] < 2:
        return None
    dist = np.linalg.norm(ics[:, None, :] - ics[None, :, :], axis=2)
    np.fill_diagonal(dist, np.inf)
    return float(dist.min(axis=1).max())


def resample_trajectory(trajectory: Trajectory, n_steps: int) -> Trajectory:
    """The trajectory at ``n_steps`` times evenly spaced over its span (linear interpolation).

    Parameters
    ----------
    trajectory : Trajectory
        ``times`` (N,), ``states`` (N, D).
    n_steps : int
        Number of samples (>= 2).

    Returns
    -------
    Trajectory
        ``times`` (n_steps,) from the first to the last time, ``states`` (n_steps, D), the
        same diagnostics.
    """
    if n_steps < 2:
        raise PlanningError(f"n_steps: need at least 2, got {n_steps}")
    t = trajectory.times
    times = np.linspace(t[0], t[-1], int(n_steps))
    states = np.column_stack(
        [np.interp(times, t, trajectory.states[:, j]) for j in range(trajectory.states.shape[1])]
    )
    return Trajectory(times=times, states=states, diagnostics=dict(trajectory.diagnostics))


@dataclass(frozen=True)
class TaskModel:
    """The fitted planner of one task and what the node knows of its training data.

    Attributes
    ----------
    task : str
    planner : Planner
        Fitted.
    initial_conditions : ndarray of shape (M, K)
        The training initial conditions.
    durations : ndarray of shape (M,)
        The training demonstrations' durations (s).
    arms : tuple of str
        Arm of each block of 3 state columns of a plan.
    source : str
        Where the model came from (``model:PATH``, ``generated:...``, ``sessions:...``).
    coverage_radius : float or None
        Largest accepted distance to the nearest training initial condition (None: unchecked).
    """

    task: str
    planner: Planner
    initial_conditions: np.ndarray
    durations: np.ndarray
    arms: tuple[str, ...]
    source: str
    coverage_radius: float | None

    @property
    def n_features(self) -> int:
        """Length K of the initial condition."""
        return int(self.initial_conditions.shape[1])

    @property
    def n_demos(self) -> int:
        """Number M of training demonstrations."""
        return int(self.initial_conditions.shape[0])

    @property
    def min_duration(self) -> float:
        """Duration of the shortest training demonstration (s)."""
        return float(np.min(self.durations))

    def describe(self) -> dict[str, Any]:
        """JSON-able summary (for status and session events)."""
        return {
            "task": self.task,
            "source": self.source,
            "n_demos": self.n_demos,
            "n_features": self.n_features,
            "arms": list(self.arms),
            "min_demo_duration_s": self.min_duration,
            "coverage_radius": self.coverage_radius,
        }


@dataclass(frozen=True)
class Served:
    """What the service serves: one planner (name, parameters) and a model per task."""

    planner: str
    params: dict[str, Any]
    models: dict[str, TaskModel]

    @property
    def tasks(self) -> list[str]:
        """The tasks served, sorted."""
        return sorted(self.models)


@dataclass(frozen=True)
class PlanResult:
    """A served plan and the facts the reply carries.

    Attributes
    ----------
    task, planner : str
    params : dict
        The planner's parameters.
    trajectory : Trajectory
        ``times`` (N,), ``states`` (N, D = 3 * len(arms)).
    arms : tuple of str
    initial_condition : ndarray of shape (K,)
    plan_ms : float
        Time of :meth:`PlannerService.plan` (checks, plan, resampling), ms.
    weights : ndarray of shape (M,)
        Equivalent weight of each training demonstration (empty if the planner gives none).
    n_in_kernel : int or None
    nearest_distance : float
    coverage_radius : float or None
    min_demo_duration_s : float
    n_demos : int
    """

    task: str
    planner: str
    params: dict[str, Any]
    trajectory: Trajectory
    arms: tuple[str, ...]
    initial_condition: np.ndarray
    plan_ms: float
    weights: np.ndarray
    n_in_kernel: int | None
    nearest_distance: float
    coverage_radius: float | None
    min_demo_duration_s: float
    n_demos: int


@dataclass
class _Counts:
    served: int = 0
    refused: int = 0
    by_code: dict[str, int] = field(default_factory=dict)
    swaps: int = 0
    failed_swaps: int = 0


class PlannerService:
    """One planner plugin serving a model per task; plans and live swaps (thread-safe).

    Parameters
    ----------
    coverage_radius : float or None
        Largest distance from a query to the nearest training initial condition, for every
        task (> 0); None: each task's :func:`auto_coverage_radius`.
    """

    def __init__(self, coverage_radius: float | None = None) -> None:
        if coverage_radius is not None and not (
            isinstance(coverage_radius, int | float) and coverage_radius > 0
        ):
            raise ValueError(
                f"coverage_radius: expected a number > 0 or None, got {coverage_radius!r}"
            )
        self.coverage_radius = None if coverage_radius is None else float(coverage_radius)
        self._demos: dict[str, tuple[list[Demonstration], str]] = {}
        self._served: Served | None = None
        self._lock = threading.Lock()
        self._select_lock = threading.Lock()
        self._selecting = False
        self._counts = _Counts()
        self.last_swap = "none yet"

    # -- data ---------------------------------------------------------------------------
    def add_demonstrations(self, task: str, demos: Sequence[Demonstration], source: str) -> None:
        """Store the demonstrations of ``task`` that swaps refit on (``source`` describes them)."""
        if not isinstance(task, str) or not task:
            raise ValueError(f"task: expected a non-empty name, got {task!r}")
        if not demos:
            raise ValueError(f"task {task!r}: no demonstrations ({source})")
        self._demos[task] = (list(demos), source)

    @property
    def served(self) -> Served | None:
        """The current snapshot (None before the first successful :meth:`select`)."""
        return self._served

    @property
    def selecting(self) -> bool:
        """A swap is being prepared."""
        return self._selecting

    def demo_tasks(self) -> list[str]:
        """Tasks with stored demonstrations."""
        return sorted(self._demos)

    # -- swaps --------------------------------------------------------------------------
    def select(
        self,
        planner: str,
        params: Mapping[str, Any] | None = None,
        model_paths: Sequence[str | Path] = (),
    ) -> Served:
        """Serve every task with ``planner``; swap only when every task's model is ready.

        Each task given a model in ``model_paths`` (its task is the model's metadata
        ``tasks``) loads it; every other task keeps its current model when that is already
        ``planner`` with the same parameters, else is fitted on its stored demonstrations.

        Parameters
        ----------
        planner : str
            Registered planner name.
        params : mapping, optional
            Its constructor parameters (with ``model_paths``: empty, or the models' own).
        model_paths : sequence of path
            Saved models (``lfd learn``), at most one per task.

        Returns
        -------
        Served
            The new snapshot.

        Raises
        ------
        SelectError
            Naming what failed; what was served before is still served.
        """
        with self._select_lock:
            self._selecting = True
            start = time.perf_counter()
            try:
                new = self._prepare(planner, dict(params or {}), list(model_paths))
            except SelectError as exc:
                with self._lock:
                    self._counts.failed_swaps += 1
                self.last_swap = f"failed: {exc}"
                raise
            finally:
                self._selecting = False
            with self._lock:
                self._served = new
                self._counts.swaps += 1
            took = time.perf_counter() - start
            self.last_swap = f"{planner} serving {', '.join(new.tasks)} (ready in {took:.3f} s)"
            return new

    def _prepare(self, planner: str, params: dict[str, Any], paths: list[Any]) -> Served:
        try:
            probe = get_planner(planner, **params)
        except (PlanningError, ValueError, TypeError) as exc:
            raise SelectError(f"planner {planner!r}: {exc}") from None
        loaded: dict[str, TaskModel] = {}
        for path in paths:
            model = self._load(Path(path), planner)
            if model.task in loaded:
                raise SelectError(
                    f"task {model.task!r}: two models given ({loaded[model.task].source}, "
                    f"{model.source})"
                )
            if params and model.planner.get_params() != probe.get_params():
                raise SelectError(
                    f"{path}: the model's parameters {model.planner.get_params()} differ from "
                    f"the parameters asked for {params} (a model keeps its own)"
                )
            loaded[model.task] = model
        effective = (
            next(iter(loaded.values())).planner.get_params() if loaded else probe.get_params()
        )
        current = self._served
        tasks = sorted(set(self._demos) | set(current.models if current else ()) | set(loaded))
        models: dict[str, TaskModel] = {}
        for task in tasks:
            models[task] = loaded.get(task) or self._model_for(task, probe, effective, current)
        if not models:
            raise SelectError("no task to serve: no demonstrations and no model given")
        return Served(planner=planner, params=effective, models=models)

    def _model_for(
        self, task: str, probe: Planner, params: dict[str, Any], current: Served | None
    ) -> TaskModel:
        """The current model of ``task`` if it is already ``probe``'s planner with ``params``,
        else a new one fitted on the stored demonstrations."""
        planner = probe.name
        old = current.models.get(task) if current else None
        if (
            old is not None
            and type(old.planner) is type(probe)
            and old.planner.get_params() == params
        ):
            return old
        if task not in self._demos:
            origin = old.source if old else "nowhere"
            raise SelectError(
                f"task {task!r}: no demonstrations to fit {planner} on (its model came from "
                f"{origin}); give a model of that task"
            )
        demos, source = self._demos[task]
        try:
            fitted = type(probe)(**params).fit(demos)  # the class found once, by _prepare
        except (PlanningError, ValueError) as exc:
            raise SelectError(f"task {task!r}: fitting {planner} failed: {exc}") from None
        ics = np.stack([d.initial_condition for d in demos])
        durations = np.array([d.duration for d in demos])
        arms = demos[0].metadata.get("arms")
        return self._checked(task, fitted, ics, durations, arms, source)

    def _load(self, path: Path, planner: str) -> TaskModel:
        try:
            model = Planner.load(path)
        except (OSError, PlanningError, ValueError, KeyError, TypeError) as exc:
            raise SelectError(f"model {path}: cannot be read: {exc}") from None
        if model.name != planner:
            raise SelectError(f"model {path}: a {model.name} model, not {planner}")
        meta = model.model_metadata
        tasks = meta.get("tasks") or ([meta["task"]] if meta.get("task") else [])
        if len(tasks) != 1 or not isinstance(tasks[0], str) or not tasks[0]:
            raise SelectError(
                f"model {path}: learned on tasks {tasks}; the planner node needs a model of "
                "exactly one task (lfd learn --task TASK)"
            )
        ics = meta.get("initial_conditions", getattr(model, "initial_conditions_", None))
        durations = meta.get("durations", getattr(model, "durations_", None))
        if ics is None or durations is None:
            raise SelectError(
                f"model {path}: no training initial conditions or durations in its metadata "
                "(learn it again with lfd learn)"
            )
        ics = np.atleast_2d(np.asarray(ics, dtype=np.float64))
        durations = np.asarray(durations, dtype=np.float64).ravel()
        return self._checked(
            str(tasks[0]), model, ics, durations, meta.get("arms"), f"model:{path}"
        )

    def _checked(
        self,
        task: str,
        planner: Planner,
        ics: np.ndarray,
        durations: np.ndarray,
        arms: Any,
        source: str,
    ) -> TaskModel:
        """A TaskModel after one probe plan from the first training initial condition."""
        if ics.shape[0] != durations.shape[0] or ics.shape[0] < 1:
            raise SelectError(
                f"task {task!r} ({source}): {ics.shape[0]} initial conditions for "
                f"{durations.shape[0]} durations"
            )
        try:
            probe = planner.plan(ics[0])
        except PlanningError as exc:
            raise SelectError(f"task {task!r} ({source}): the model cannot plan: {exc}") from None
        n_dims = probe.states.shape[1]
        if arms is None:
            arms = TIP_ARMS[: n_dims // 3] if n_dims in (3, 6) else ()
        arms = tuple(arms)
        if not arms or n_dims != 3 * len(arms) or any(a not in TIP_ARMS for a in arms):
            raise SelectError(
                f"task {task!r} ({source}): plans of dimension {n_dims} with arms {list(arms)}; "
                "the planner node serves tip positions, 3 columns per arm (right, then left)"
            )
        radius = self.coverage_radius
        return TaskModel(
            task=task,
            planner=planner,
            initial_conditions=ics,
            durations=durations,
            arms=arms,
            source=source,
            coverage_radius=auto_coverage_radius(ics) if radius is None else radius,
        )

    # -- plans --------------------------------------------------------------------------
    def plan(
        self,
        task: str,
        initial_condition: Any,
        n_steps: int | None = None,
        planner: str | None = None,
    ) -> PlanResult:
        """Plan for ``task`` from ``initial_condition`` with the planner being served.

        Parameters
        ----------
        task : str
            A served task; empty for the only one when a single task is served.
        initial_condition : array-like of shape (K,)
        n_steps : int, optional
            Resample the plan to this many samples (>= 2).
        planner : str, optional
            When given, the plan is refused unless this planner is being served.

        Raises
        ------
        PlanRefused
            With its ``code`` (the request is counted as refused).
        """
        start = time.perf_counter()
        try:
            result = self._plan(task, initial_condition, n_steps, planner, start)
        except PlanRefused as exc:
            self.count_refused(exc.code)
            raise
        with self._lock:
            self._counts.served += 1
        return result

    def count_refused(self, code: str) -> None:
        """Count a refused request (also those the messaging shell refuses itself)."""
        with self._lock:
            self._counts.refused += 1
            self._counts.by_code[code] = self._counts.by_code.get(code, 0) + 1

    def _plan(
        self, task: str, ic: Any, n_steps: int | None, planner: str | None, start: float
    ) -> PlanResult:
        served = self._served
        if served is None:
            raise PlanRefused("no_model", "no planner model is loaded yet")
        if planner is not None and planner != served.planner:
            raise PlanRefused(
                "wrong_planner",
                f"planner {planner!r} is not being served (serving {served.planner}; "
                "select it first)",
            )
        model = self._task_model(served, task)
        query = np.asarray(ic, dtype=np.float64)
        if query.ndim != 1 or query.shape[0] != model.n_features:
            raise PlanRefused(
                "bad_dimension",
                f"task {model.task!r}: initial condition of shape {query.shape}, expected "
                f"({model.n_features},) (left tip minus right tip, eq. 12)",
            )
        if not np.isfinite(query).all():
            raise PlanRefused("bad_dimension", f"initial condition {query.tolist()} is not finite")
        distance = float(np.min(np.linalg.norm(model.initial_conditions - query, axis=1)))
        radius = model.coverage_radius
        if radius is not None and distance > radius:
            raise PlanRefused(
                "outside_coverage",
                f"task {model.task!r}: initial condition {np.round(query, 4).tolist()} is "
                f"{distance:.4g} from the nearest demonstrated one, beyond the coverage radius "
                f"{radius:.4g} (units of the initial condition, m)",
                nearest_distance=distance,
                coverage_radius=radius,
            )
        try:
            trajectory = model.planner.plan(query)
            if n_steps is not None and n_steps != trajectory.times.shape[0]:
                trajectory = resample_trajectory(trajectory, n_steps)
        except PlanningError as exc:
            raise PlanRefused("planner_error", f"task {model.task!r}: {exc}") from None
        diag = trajectory.diagnostics
        weights = np.asarray(diag.get("weights", ()), dtype=np.float64).ravel()
        n_in = diag.get("n_in_kernel")
        return PlanResult(
            task=model.task,
            planner=served.planner,
            params=model.planner.get_params(),
            trajectory=trajectory,
            arms=model.arms,
            initial_condition=query,
            plan_ms=(time.perf_counter() - start) * 1e3,
            weights=weights,
            n_in_kernel=None if n_in is None else int(n_in),
            nearest_distance=distance,
            coverage_radius=radius,
            min_demo_duration_s=model.min_duration,
            n_demos=model.n_demos,
        )

    @staticmethod
    def _task_model(served: Served, task: str) -> TaskModel:
        if not task:
            if len(served.models) == 1:
                return next(iter(served.models.values()))
            raise PlanRefused(
                "unknown_task", f"the request names no task; this node serves {served.tasks}"
            )
        model = served.models.get(task)
        if model is None:
            raise PlanRefused(
                "unknown_task", f"unknown task {task!r}; this node serves {served.tasks}"
            )
        return model

    # -- status -------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """What is served (planner, parameters, tasks and their sources) and the counts."""
        served = self._served
        with self._lock:
            counts = {
                "plans_served": self._counts.served,
                "plans_refused": self._counts.refused,
                "refused_by_code": dict(self._counts.by_code),
                "swaps": self._counts.swaps,
                "failed_swaps": self._counts.failed_swaps,
            }
        return {
            "planner": served.planner if served else "",
            "params": dict(served.params) if served else {},
            "tasks": [served.models[t].describe() for t in served.tasks] if served else [],
            "selecting": self._selecting,
            "last_swap": self.last_swap,
            **counts,
        }
