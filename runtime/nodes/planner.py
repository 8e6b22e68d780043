"""The planner node (kind ``planner``): :mod:`runtime.planning.service` on the bus.

At start the node gathers each task's demonstrations or model, as ``source`` says:

- ``"generated"``: the demonstrations of a provider of the entry-point group ``lfd.demos``
  (``provider = "sim"``: the built-in tasks), ``n_demos`` per task from ``seed``;
- ``"sessions"``: the completed demonstrations recorded in the ``sessions`` folders
  (:func:`runtime.recording.demonstrations.load_recorded_demonstrations`), grouped by task;
- ``"models"``: saved models (``lfd learn``'s ``.npz``, one task each); the recordings named
  in a model's metadata are read too when they exist, so that a swap can refit that task.

then fits (or loads) ``planner`` for every task (``tasks`` keeps only those named) and only
then declares its liveliness token: alive means serving. It serves three queryables:

- ``{prefix}/planner/plan``: :class:`~runtime.bus.messages.PlanRequest` ->
  :class:`~runtime.bus.messages.PlanReply` (:func:`answer_plan`). With ``from_measured`` the
  initial condition is the newest measured left tip minus the newest measured right tip
  (eq. 12; ``{prefix}/slave/{arm}/measured_cp``, rings of one), refused when either is older
  than ``measured_max_age_s``. Every reply, served or refused, is also published on
  ``{prefix}/planner/plans`` (for the recorder and the Rerun bridge).
- ``{prefix}/planner/select``: :class:`~runtime.bus.messages.PlannerSelect` ->
  :class:`~runtime.bus.messages.Ack`: a live swap, on a thread of its own (plans are served
  meanwhile by the old planner); on success a ``planner_select`` SessionEvent (``detail``:
  JSON of what is now served), on failure a ``planner_error`` FaultEvent (severity
  ``warning``) and the Ack says why.
- ``{prefix}/planner/status``: no payload -> :class:`~runtime.bus.messages.PlannerStatus`.

Counters (Stats): ``plans.served``, ``plans.refused``, ``plans.refused.<code>``, ``swaps``,
``swaps.failed``, and the base's ``received``/``rejected.*`` (undecodable queries are
answered with a Zenoh error reply and counted; the node never dies of a request).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import msgspec
import numpy as np
from msgspec import Meta

from runtime.bus.messages import (
    ARMS,
    Ack,
    FaultEvent,
    OperatingState,
    PlannerSelect,
    PlannerStatus,
    PlanReply,
    PlanRequest,
    SessionEvent,
    SlaveState,
    TrajectoryMsg,
)
from runtime.bus.node import Inbox, Node
from runtime.planning import Demonstration, Planner, PlanningError
from runtime.planning.providers import get_demo_provider
from runtime.planning.service import PlannerService, PlanRefused, PlanResult, SelectError
from runtime.recording import RecordingError
from runtime.recording.demonstrations import (
    demonstration_from_session,
    load_recorded_demonstrations,
)


class PlannerParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of :class:`PlannerNode`."""

    planner: Annotated[
        str, Meta(description="planner served at start", extra={"planner": True})
    ] = "dtw_lwr"
    params: Annotated[dict[str, Any], Meta(description="the planner's parameters (a table)")] = (
        msgspec.field(default_factory=dict)
    )
    source: Annotated[
        Literal["generated", "sessions", "models"], Meta(description="where the models come from")
    ] = "generated"
    tasks: Annotated[
        tuple[str, ...], Meta(description="tasks to serve (empty: every task of the source)")
    ] = ()
    provider: Annotated[str, Meta(description="lfd.demos provider of generated demonstrations")] = (
        "sim"
    )
    n_demos: Annotated[int, Meta(ge=1, description="generated demonstrations per task")] = 9
    seed: Annotated[int, Meta(description="seed of the generated demonstrations")] = 0
    sessions: Annotated[
        tuple[Annotated[str, Meta(extra={"path": "dir"})], ...],
        Meta(description="folders of recorded demonstrations"),
    ] = ()
    models: Annotated[
        tuple[Annotated[str, Meta(extra={"path": "file"})], ...],
        Meta(description="saved models (.npz), one per task"),
    ] = ()
    arms: Annotated[
        tuple[Literal[ARMS], ...],
        Meta(description="learned arms of recordings (empty: as recorded)"),
    ] = ()
    coverage_radius: Annotated[
        float,
        Meta(
            ge=0.0,
            description="largest distance to the nearest training initial condition (m); "
            "0: the largest nearest-neighbour spacing of each task's",
        ),
    ] = 0.0
    measured_max_age_s: Annotated[
        float, Meta(ge=0.001, description="oldest measured state used for from_measured (s)")
    ] = 0.5

    def __post_init__(self) -> None:
        if self.source == "sessions" and not self.sessions:
            raise ValueError("source = 'sessions' needs at least one folder in sessions")
        if self.source == "models" and not self.models:
            raise ValueError("source = 'models' needs at least one file in models")


# --------------------------------------------------------------------------------------------
# Sources (I/O, no bus)
# --------------------------------------------------------------------------------------------


def load_sources(service: PlannerService, params: PlannerParams, log: Any) -> list[Path]:
    """Store each task's demonstrations in ``service``; return the model files to load.

    Raises
    ------
    PlanningError, RecordingError
        A provider, folder or recording that cannot give demonstrations (naming it).
    """
    wanted = set(params.tasks)
    if params.source == "generated":
        provider = get_demo_provider(params.provider)
        for task in params.tasks or provider.tasks:
            demos = provider.demonstrations(task, params.n_demos, params.seed)
            source = f"generated:{params.provider} ({params.n_demos} demos, seed {params.seed})"
            service.add_demonstrations(task, demos, source)
        return []
    if params.source == "sessions":
        by_task: dict[str, list[Demonstration]] = {}
        for folder in params.sessions:
            for demo in load_recorded_demonstrations(folder, list(params.arms) or None):
                by_task.setdefault(str(demo.metadata.get("task") or ""), []).append(demo)
        names = ", ".join(str(f) for f in params.sessions)
        for task, demos in sorted(by_task.items()):
            if not task:
                raise PlanningError(f"sessions {names}: {len(demos)} recording(s) name no task")
            if not wanted or task in wanted:
                service.add_demonstrations(task, demos, f"sessions:{names}")
        missing = wanted - set(by_task)
        if missing:
            raise PlanningError(f"sessions {names}: no recording of task(s) {sorted(missing)}")
        return []
    for path in params.models:
        _refit_demonstrations(service, Path(path), log)
    return [Path(p) for p in params.models]


def _refit_demonstrations(service: PlannerService, path: Path, log: Any) -> None:
    """The recordings a model was learned from, if still readable (for later swaps)."""
    try:
        meta = Planner.load(path).model_metadata
    except (OSError, PlanningError, ValueError):
        return  # the service's own load reports the problem
    tasks, sessions = meta.get("tasks") or [], meta.get("sessions") or []
    if len(tasks) != 1 or not sessions:
        return
    from runtime.recording import read_session

    try:
        demos = [demonstration_from_session(read_session(s), meta.get("arms")) for s in sessions]
    except (OSError, RecordingError, PlanningError) as exc:
        log.warning(
            "task %s: the recordings of %s cannot be read (%s): a swap to another planner "
            "will fail for it",
            tasks[0],
            path,
            exc,
        )
        return
    service.add_demonstrations(tasks[0], demos, f"sessions of model:{path}")


# --------------------------------------------------------------------------------------------
# Requests -> replies (no bus)
# --------------------------------------------------------------------------------------------


def plan_reply(request_id: str, result: PlanResult) -> PlanReply:
    """The ``ok`` reply carrying ``result``."""
    traj = TrajectoryMsg.from_trajectory(result.trajectory, result.arms, planner=result.planner)
    return PlanReply(
        request_id=request_id,
        ok=True,
        trajectory=traj,
        task=result.task,
        initial_condition=tuple(result.initial_condition.tolist()),
        planner=result.planner,
        params=_scalars(result.params),
        plan_ms=result.plan_ms,
        weights=tuple(result.weights.tolist()),
        n_in_kernel=result.n_in_kernel,
        nearest_distance=result.nearest_distance,
        coverage_radius=result.coverage_radius,
        min_demo_duration_s=result.min_demo_duration_s,
        n_demos=result.n_demos,
    )


def answer_plan(
    service: PlannerService,
    request: PlanRequest,
    measured_ic: Callable[[], np.ndarray],
) -> PlanReply:
    """Serve one PlanRequest: a plan, or an error reply with its ``code`` (never raises
    PlanRefused).

    Parameters
    ----------
    service : PlannerService
    request : PlanRequest
    measured_ic : callable
        ``() -> ndarray (K,)``: the measured initial condition, or PlanRefused
        ``no_measured_state``; called only for ``from_measured``.
    """
    served = service.served
    base: dict[str, Any] = {"request_id": request.request_id, "task": request.task}
    if served is not None:
        base |= {"planner": served.planner, "params": _scalars(served.params)}
        only = next(iter(served.models.values())) if len(served.models) == 1 else None
        model = served.models.get(request.task) if request.task else only
        if model is not None:
            base |= {
                "coverage_radius": model.coverage_radius,
                "min_demo_duration_s": model.min_duration,
                "n_demos": model.n_demos,
            }
    try:
        ic = _request_ic(request, measured_ic)
        base["initial_condition"] = tuple(float(x) for x in ic)
        result = service.plan(request.task, ic, request.n_steps, request.planner)
        return plan_reply(request.request_id, result)
    except PlanRefused as exc:
        if exc.code in ("bad_request", "no_measured_state"):
            service.count_refused(exc.code)
        keep = ("nearest_distance", "coverage_radius")
        facts = {k: v for k, v in exc.facts.items() if k in keep}
        return PlanReply(ok=False, error=str(exc), code=exc.code, **(base | facts))


def _request_ic(request: PlanRequest, measured_ic: Callable[[], np.ndarray]) -> np.ndarray:
    if request.from_measured and request.initial_condition is not None:
        raise PlanRefused(
            "bad_request", "give either initial_condition or from_measured = true, not both"
        )
    if request.from_measured:
        return np.asarray(measured_ic(), dtype=np.float64)
    if request.initial_condition is None:
        raise PlanRefused(
            "bad_request", "no initial condition: give initial_condition or from_measured = true"
        )
    return np.asarray(request.initial_condition, dtype=np.float64)


def select_event_detail(served: Any, request: PlannerSelect, took_s: float) -> str:
    """``detail`` of the ``planner_select`` SessionEvent: JSON of what is now served."""
    return json.dumps(
        {
            "planner": served.planner,
            "params": served.params,
            "model_path": request.model_path,
            "request_id": request.request_id,
            "took_s": round(took_s, 6),
            "tasks": [served.models[t].describe() for t in served.tasks],
        }
    )


def status_message(node: str, service: PlannerService) -> PlannerStatus:
    """The PlannerStatus of ``service``."""
    st = service.status()
    tasks = st["tasks"]
    return PlannerStatus(
        node=node,
        planner=st["planner"],
        params=_scalars(st["params"]),
        tasks=tuple(t["task"] for t in tasks),
        sources=tuple(t["source"] for t in tasks),
        n_demos=tuple(t["n_demos"] for t in tasks),
        min_demo_duration_s=tuple(t["min_demo_duration_s"] for t in tasks),
        coverage_radius=tuple(t["coverage_radius"] or 0.0 for t in tasks),
        swaps=st["swaps"],
        plans_served=st["plans_served"],
        plans_refused=st["plans_refused"],
        selecting=st["selecting"],
        detail=st["last_swap"],
    )


def _scalars(params: dict[str, Any]) -> dict[str, Any]:
    """Parameters as the wire's scalars (None kept; other values as their repr)."""
    return {
        k: v if v is None or isinstance(v, bool | int | float | str) else repr(v)
        for k, v in params.items()
    }


# --------------------------------------------------------------------------------------------
# The node
# --------------------------------------------------------------------------------------------


class PlannerNode(Node):
    """Serves plans from one planner plugin (a model per task); swaps planners live."""

    kind: ClassVar[str] = "planner"
    Params: ClassVar[type] = PlannerParams
    params: PlannerParams

    def setup(self) -> None:
        """Load the sources, fit or load every task's model, declare the queryables."""
        p, k = self.params, self.keys
        self.service = PlannerService(p.coverage_radius or None)
        models = load_sources(self.service, p, self.log)
        start = time.perf_counter()
        try:
            served = self.service.select(p.planner, p.params, models)
        except SelectError as exc:
            raise RuntimeError(f"cannot serve {p.planner}: {exc}") from None
        for task in served.tasks:
            m = served.models[task]
            self.log.info(
                "task %s: %s from %s (%d demos, K = %d, shortest %.2f s, coverage %s)",
                task, p.planner, m.source, m.n_demos, m.n_features, m.min_duration,
                "unchecked" if m.coverage_radius is None else f"{m.coverage_radius:.4g}",
            )  # fmt: skip
        self.log.info("ready in %.2f s", time.perf_counter() - start)
        self.measured: dict[str, Inbox[SlaveState]] = {
            arm: self.subscribe(k.slave_measured_cp(arm), SlaveState) for arm in ARMS
        }
        self.plans_pub = self.publisher(k.planner_plans(), PlanReply, congestion="block")
        self.event_pub = self.publisher(k.session_event(), SessionEvent, congestion="block")
        self.fault_pub = self.publisher(k.fault(self.name), FaultEvent, congestion="block")
        self.state_pub = self.publisher(
            k.operating_state(self.name), OperatingState, congestion="block"
        )
        self.serve(k.planner_plan(), PlanRequest, self._on_plan)
        self.serve(k.planner_select(), PlannerSelect, self._on_select)
        self.serve(k.planner_status(), None, self._on_status)
        self.state_pub.put(OperatingState(node=self.name, state="ENABLED", detail="serving"))

    def teardown(self) -> None:
        """Say that the node no longer serves."""
        if hasattr(self, "state_pub"):
            self.state_pub.put(OperatingState(node=self.name, state="DISABLED", detail="stopped"))

    # ------------------------------------------------------------------ queryables

    def _on_plan(self, request: PlanRequest) -> PlanReply:
        reply = answer_plan(self.service, request, self._measured_ic)
        if reply.ok:
            self.count("plans.served")
        else:
            self.count("plans.refused")
            self.count(f"plans.refused.{reply.code}")
            self.log.info("plan %s refused (%s): %s", request.request_id, reply.code, reply.error)
        return self.plans_pub.put(reply)  # the reply as published: same seq and stamp

    def _on_select(self, request: PlannerSelect) -> Ack:
        start = time.perf_counter()
        paths = [request.model_path] if request.model_path else []
        try:
            served = self.service.select(request.planner, request.params, paths)
        except SelectError as exc:
            self.count("swaps.failed")
            self.log.warning("swap to %s refused: %s", request.planner, exc)
            self.fault_pub.put(
                FaultEvent(
                    node=self.name, code="planner_error", severity="warning", detail=str(exc)
                )
            )
            return Ack(request_id=request.request_id, ok=False, error=str(exc))
        took = time.perf_counter() - start
        self.count("swaps")
        self.log.info("swapped to %s %s in %.3f s", served.planner, served.params, took)
        self.event_pub.put(
            SessionEvent(
                event="planner_select",
                detail=select_event_detail(served, request, took),
            )
        )
        return Ack(request_id=request.request_id, ok=True)

    def _on_status(self, _request: None) -> PlannerStatus:
        return status_message(self.name, self.service)

    def _measured_ic(self) -> np.ndarray:
        """Newest measured left tip minus right tip (eq. 12), or PlanRefused."""
        max_age = self.params.measured_max_age_s
        tips = {}
        for arm, inbox in self.measured.items():
            msg, age = inbox.latest, inbox.age_s()
            if msg is None or age is None or age > max_age:
                when = "none received" if age is None else f"the last one {age:.2f} s ago"
                raise PlanRefused(
                    "no_measured_state",
                    f"no recent measured state of the {arm} arm on {inbox.key} "
                    f"(within {max_age:g} s; {when})",
                )
            tips[arm] = np.asarray(msg.position)
        return tips["left"] - tips["right"]
