"""The executive node (kind ``executive``): autonomous execution of a learned task.

For each initial condition of ``initial_conditions``, one execution (the paper's Sec. IV-B):

1. **place**: both tips move to the start (right tip at ``right_start``, by default where
   the emulated surgeon starts it for that initial condition, ``sim.surgeon.draw_right_start``
   without spread; left tip at ``right_start + ic``, eq. 12) along the master emulator's
   collision-free minimum-jerk route (:func:`sim.execution.placement_trajectory`), sent as a
   TrajectoryMsg on ``{prefix}/interpolator/move_cp``; the executive waits for the
   interpolator's end of motion (its OperatingState ``is_busy`` back to false) and for the
   slave's measured tips within ``placement_tolerance`` of the start, then ``settle_s``
   more, so that the start is measured at rest;
2. **plan**: a PlanRequest on ``{prefix}/planner/plan`` with the *measured* initial condition
   (measured left tip minus measured right tip, eq. 12);
3. **execute**: the plan retimed by :func:`sim.execution.time_scale` so that it lasts at most
   ``completion_ratio`` (80 %) of the shortest demonstration, within the interpolator's limits;
   SessionEvent ``execute_start``, the TrajectoryMsg, then the wait for the end of motion;
   SessionEvent ``execute_end`` with the outcome (``detail`` JSON: ``outcome`` ``completed``
   or ``aborted``, the judged metrics);
4. **judge** on the slave's measured tips (:func:`sim.execution.judge`).

Safety: any FaultEvent of a node of ``fault_nodes`` (the slave, the interpolator) makes the
executive publish an EmergencyStop on ``{prefix}/safety/estop`` (the interpolator brakes both
arms to rest, jerk-limited, and holds them until a ``reset``); an EmergencyStop from anyone
(``lfd estop``, ``lfd run``'s key or Ctrl-C) ends the running execution as ``aborted`` and
the executive runs no further execution (with ``reset_after_fault``, used by ``lfd demo``,
a stop caused by a *fault* is followed by a ``reset`` SessionEvent and the next execution;
an operator's emergency stop never is). When every execution is done the results are written
to ``results_file`` (JSON, under the system's output folder) and the node stops itself
(exit 0), which ends the launch.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import msgspec
import numpy as np
from msgspec import Meta

from runtime.bus.messages import (
    ARMS,
    EmergencyStop,
    FaultEvent,
    OperatingState,
    PlanReply,
    PlanRequest,
    SessionEvent,
    SlaveState,
    TrajectoryMsg,
)
from runtime.bus.node import Node
from runtime.bus.query import QueryError, Requester
from runtime.control.interpolation import Limits
from sim.execution import (
    ScaledPlan,
    judge,
    keep_clearance,
    placement_trajectory,
    start_tips,
    time_scale,
)
from sim.tasks import TASKS, check_task

__all__ = ["ExecutiveNode", "ExecutiveParams", "shortest_demo_from_reply"]

POLL_S = 0.002
SHORTEST_KEYS = ("min_demo_duration_s", "shortest_demo_s")
"""Where a plan reply may carry the shortest demonstration's duration (field or diagnostic)."""


class ExecutiveParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of :class:`ExecutiveNode`."""

    task: Annotated[Literal[TASKS], Meta(description="task to execute")] = "touch_and_return"
    initial_conditions: Annotated[
        list[tuple[float, float, float]],
        Meta(description="initial conditions (left tip minus right tip, m), one execution each"),
    ] = msgspec.field(default_factory=list)
    right_start: Annotated[
        tuple[float, float, float] | None,
        Meta(description="right tip at the start (m); default: where the surgeon starts it"),
    ] = None
    planner: Annotated[
        str | None, Meta(description="planner that must answer (default: the one served)")
    ] = None
    shortest_demo_s: Annotated[
        float, Meta(ge=0.0, description="shortest demonstration (s); 0 = from the plan reply")
    ] = 0.0
    completion_ratio: Annotated[
        float, Meta(ge=0.05, le=10.0, description="completion time / shortest demonstration")
    ] = 0.8
    time_margin_s: Annotated[
        float, Meta(ge=0.0, description="kept below the completion target (s)")
    ] = 0.1
    max_velocity: Annotated[
        float, Meta(ge=1e-6, description="the interpolator's velocity limit (m/s)")
    ] = 0.25
    max_acceleration: Annotated[
        float, Meta(ge=1e-6, description="the interpolator's acceleration limit (m/s^2)")
    ] = 2.5
    max_jerk: Annotated[
        float, Meta(ge=1e-6, description="the interpolator's jerk limit (m/s^3)")
    ] = 50.0
    limit_fraction: Annotated[
        float, Meta(ge=0.01, le=1.0, description="share of each limit used")
    ] = 0.9
    sample_hz: Annotated[
        float, Meta(ge=1.0, description="waypoint rate of the trajectories (Hz)")
    ] = 100.0
    knot_spacing_s: Annotated[
        float, Meta(ge=0.0, description="planned time between spline knots (s); 0 interpolates")
    ] = 0.2
    placement_s: Annotated[
        float, Meta(ge=0.01, description="shortest duration of a placement leg (s)")
    ] = 0.5
    placement_speed: Annotated[
        float, Meta(ge=0.001, description="peak tip speed while placing (m/s)")
    ] = 0.12
    placement_clearance: Annotated[
        float, Meta(ge=0.0, description="shaft clearance kept while placing (m)")
    ] = 0.002
    contact_clearance: Annotated[
        float,
        Meta(ge=0.0, le=0.001, description="distance from contact the plan is kept at (m)"),
    ] = 0.0008
    placement_tolerance: Annotated[
        float, Meta(ge=1e-6, description="measured tips within this of the start (m)")
    ] = 0.002
    placement_timeout_s: Annotated[
        float, Meta(ge=0.1, description="wait for the tips at the start (s)")
    ] = 5.0
    plan_timeout_s: Annotated[
        float, Meta(ge=0.1, description="wait for the planner node and the plan reply (s)")
    ] = 30.0
    motion_timeout_s: Annotated[
        float, Meta(ge=0.1, description="wait beyond a motion's duration (s)")
    ] = 5.0
    settle_s: Annotated[
        float, Meta(ge=0.0, description="measured after the end of a motion or a placement (s)")
    ] = 0.2
    start_delay_s: Annotated[
        float, Meta(ge=0.0, description="wait before the first execution (s)")
    ] = 0.5
    pause_s: Annotated[float, Meta(ge=0.0, description="wait between executions (s)")] = 0.2
    reset_after_fault: Annotated[
        bool,
        Meta(
            description="after a fault of fault_nodes (never after an operator's "
            "emergency stop): reset and go on with the next execution"
        ),
    ] = False
    fault_nodes: Annotated[
        list[str], Meta(description="a FaultEvent of these nodes stops everything")
    ] = msgspec.field(default_factory=lambda: ["slave", "interpolator"])
    interpolator_node: Annotated[str, Meta(description="node name of the interpolator")] = (
        "interpolator"
    )
    results_file: Annotated[str, Meta(description="results (JSON) under the system output")] = (
        "executions.json"
    )

    def __post_init__(self) -> None:
        check_task(self.task)
        for i, ic in enumerate(self.initial_conditions):
            try:
                start_tips(self.task, ic, self.right_start)
            except ValueError as exc:
                raise ValueError(f"initial_conditions[{i}]: {exc}") from None

    def limits(self) -> Limits:
        """The interpolator's limits as the executive assumes them."""
        return Limits(self.max_velocity, self.max_acceleration, self.max_jerk)


def shortest_demo_from_reply(reply: PlanReply) -> float | None:
    """The shortest demonstration (s) a plan reply carries, as a field or a diagnostic."""
    for key in SHORTEST_KEYS:
        value = getattr(reply, key, None)
        if value is None and reply.trajectory is not None:
            value = reply.trajectory.diagnostics.get(key)
        if isinstance(value, int | float) and value > 0:
            return float(value)
    return None


class Halted(RuntimeError):
    """The execution was stopped (emergency stop or fault)."""


@dataclass
class _Motion:
    """The interpolator's report of one motion."""

    started_ns: int | None = None
    finished_ns: int | None = None


class ExecutiveNode(Node):
    """Performs autonomous executions: place, plan, retime, execute, judge."""

    kind: ClassVar[str] = "executive"
    clock_role: ClassVar[str] = "participant"
    Params: ClassVar[type] = ExecutiveParams
    params: ExecutiveParams

    def setup(self) -> None:
        """Declare the publishers (trajectories, events, estop) and the subscriptions."""
        k, p = self.keys, self.params
        self.move_pub = self.publisher(k.interpolator_move_cp(), TrajectoryMsg, congestion="block")
        self.event_pub = self.publisher(k.session_event(), SessionEvent, congestion="block")
        self.estop_pub = self.publisher(k.estop(), EmergencyStop, congestion="block")
        self.measured = {
            arm: self.subscribe(k.slave_measured_cp(arm), SlaveState, "fifo") for arm in ARMS
        }
        self.interp_state = self.subscribe(
            k.operating_state(p.interpolator_node), OperatingState, "fifo"
        )
        self.estops = self.subscribe(k.estop(), EmergencyStop, "fifo")
        self.faults = self.subscribe(k.fault_all(), FaultEvent, "fifo")
        self.planner = Requester(
            self._require_session(), k.planner_plan(), PlanReply, p.plan_timeout_s
        )
        self.latest: dict[str, np.ndarray] = {}
        self.track: dict[str, list[tuple[int, tuple[float, ...]]]] | None = None
        self.motion: _Motion | None = None
        self.halted: str | None = None
        self.halted_by_fault = False
        self.results: list[dict[str, Any]] = []
        self._requests = 0
        self.log.info(
            "executive: %d execution(s) of %s, completion %.0f %% of the shortest demonstration",
            len(p.initial_conditions), p.task, 100 * p.completion_ratio,
        )  # fmt: skip

    # ------------------------------------------------------------------ main sequence

    def run(self) -> None:
        """Every execution in turn; then write the results and stop the node."""
        p = self.params
        if self.sim is not None:  # before the first tick: how long it takes is no sim time
            deadline = time.monotonic() + p.plan_timeout_s
            while not (self.planner.matched() or self.stopping.is_set()):
                if time.monotonic() > deadline:
                    break  # said by the wait below
                time.sleep(POLL_S)
        self._sleep(p.start_delay_s)
        with contextlib.suppress(Halted):  # stopped before the first: every one is not run
            self._wait(lambda: len(self.latest) == 2, 5.0, "no measured state from the slave")
            self._wait(self.planner.matched, p.plan_timeout_s, "no planner node")
        n = len(p.initial_conditions)
        for index, ic in enumerate(p.initial_conditions):
            if self.stopping.is_set():
                break
            if self.halted is not None and self.halted_by_fault and p.reset_after_fault:
                self._reset_after_fault()  # a fault reported again after the last reset
            if self.halted is not None:
                self.results.append(_not_run(index, p.task, ic, self.halted))
                continue
            self.log.info("execution %d/%d: ic %s m", index + 1, n, np.round(ic, 4).tolist())
            result = self._execute(index, np.asarray(ic, dtype=float))
            self.results.append(result)
            self.log.info(
                "execution %d/%d %s: success %s, completion %s, deviation mean %.2f mm",
                index + 1, n, result["outcome"], result.get("success"),
                _ratio_text(result.get("completion_ratio")),
                1e3 * (result.get("deviation_mean_m") or 0.0),
            )  # fmt: skip
            self._write_results()
            if self.halted is not None and self.halted_by_fault and p.reset_after_fault:
                self._reset_after_fault()
            self._sleep(p.pause_s)
        self._write_results()
        self.request_stop("executions complete")
        self.leave_clock()

    def _reset_after_fault(self) -> None:
        """Rest, then the ``reset`` SessionEvent that releases the interpolator and the slave."""
        self._sleep(0.5)
        self.log.warning("reset after the fault (reset_after_fault): %s", self.halted)
        self.event_pub.put(
            SessionEvent(event="reset", task=self.params.task, detail=f"{self.name}: after fault")
        )
        self.count("resets_after_fault")
        self._sleep(0.3)
        self.halted, self.halted_by_fault = None, False

    def _execute(self, index: int, ic: np.ndarray) -> dict[str, Any]:
        p = self.params
        base: dict[str, Any] = {"index": index, "task": p.task, "requested_ic": ic.tolist()}
        try:
            self._place(start_tips(p.task, ic, p.right_start))
            measured_ic = self.latest["left"] - self.latest["right"]
            reply = self._plan(measured_ic)
        except Halted as exc:
            return {**base, "outcome": "not_run", "error": str(exc)}
        except RuntimeError as exc:
            self.log.error("execution %d: %s", index, exc)
            return {**base, "outcome": "failed", "error": str(exc)}
        assert reply.trajectory is not None
        return {**base, **self._perform(index, measured_ic, reply)}

    # ------------------------------------------------------------------ steps

    def _place(self, goal: tuple[np.ndarray, np.ndarray]) -> None:
        p = self.params
        here = (self.latest["right"], self.latest["left"])
        times, states, path = placement_trajectory(
            here,
            goal,
            min_duration=p.placement_s,
            max_speed=p.placement_speed,
            clearance=p.placement_clearance,
            sample_hz=p.sample_hz,
        )
        self.log.info(
            "placing: route %s, %.2f s, shaft clearance %.1f mm",
            path.route, path.duration, 1e3 * path.min_clearance,
        )  # fmt: skip
        self._run_motion(TrajectoryMsg(times=times, states=states, arms=ARMS, planner="placement"))

        def arrived() -> bool:
            error = max(np.linalg.norm(self.latest[a] - g) for a, g in zip(ARMS, goal, strict=True))
            return bool(error <= p.placement_tolerance)

        self._wait(arrived, p.placement_timeout_s, "the tips did not reach the start")
        # The start is measured at rest: the measured state lags the commanded motion (by the
        # exchange of the sim clock, or a stall), so "within tolerance" can come while the
        # arms still close the last millimetre.
        self._sleep(p.settle_s)
        self._wait(arrived, p.placement_timeout_s, "the tips did not stay at the start")

    def _plan(self, ic: np.ndarray) -> PlanReply:
        p = self.params
        self._requests += 1
        tag = uuid.uuid4().hex[:8] if self.sim is None else str(self._requests)  # deterministic
        request = PlanRequest(
            request_id=f"{self.name}-{tag}",
            initial_condition=tuple(float(x) for x in ic),
            task=p.task,
            planner=p.planner,
        )
        try:
            answer = self.planner.ask(request)
        except QueryError as exc:
            raise RuntimeError(f"no plan: {exc}") from None
        if not answer.ok:
            raise RuntimeError(f"no plan from {self.planner.key}: {answer.code}: {answer.error}")
        return answer

    def _perform(self, index: int, ic: np.ndarray, reply: PlanReply) -> dict[str, Any]:
        p = self.params
        traj = reply.trajectory
        assert traj is not None
        shortest = p.shortest_demo_s or shortest_demo_from_reply(reply)
        if not shortest:
            raise RuntimeError(
                "the shortest demonstration is unknown: set shortest_demo_s or serve a planner "
                "whose replies carry it"
            )
        target = p.completion_ratio * shortest - p.time_margin_s
        plan = time_scale(
            traj.times,
            traj.states,
            max(target, 0.05),
            p.limits(),
            limit_fraction=p.limit_fraction,
            sample_hz=p.sample_hz,
            knot_spacing_s=p.knot_spacing_s,
        )
        states, adjusted = keep_clearance(
            plan.states, tuple(traj.arms), self.latest["left"], p.contact_clearance
        )
        plan = dataclasses.replace(plan, states=states, clearance_adjusted=adjusted)
        if plan.limited_by:
            self.log.warning(
                "the %s limit allows no less than %.2f s (target %.2f s): running as fast as "
                "the limits allow", plan.limited_by, plan.duration, plan.target_duration,
            )  # fmt: skip
        facts = {
            "planner": traj.planner,
            "plan": plan.facts(),
            "shortest_demo_s": shortest,
            "completion_ratio_target": p.completion_ratio,
            "arms": list(traj.arms),
            "diagnostics": dict(traj.diagnostics),
        }
        self._event("execute_start", index, ic, facts)
        self.track = {arm: [] for arm in ARMS}
        outcome, error = "completed", ""
        try:
            msg = TrajectoryMsg(
                times=plan.times,
                states=plan.states,
                arms=traj.arms,
                planner=traj.planner,
                diagnostics=dict(traj.diagnostics),
            )
            motion = self._run_motion(msg)
            self._sleep(p.settle_s)
        except Halted as exc:
            outcome, error, motion = "aborted", str(exc), None  # no completion time
            self._sleep(max(p.settle_s, 0.3))  # the braking is recorded
        track, self.track = self.track, None
        result = self._judge(plan, traj.arms, track, motion, shortest)
        result.update(outcome=outcome, error=error, planner=traj.planner, plan=plan.facts())
        result["measured_ic"] = ic.tolist()
        end = {"outcome": outcome, "error": error, **_scalars(result)}
        self._event("execute_end", index, ic, end)
        result["plan_times"] = plan.times.tolist()
        result["plan_states"] = plan.states.tolist()
        result["arms"] = list(traj.arms)
        result["measured"] = {arm: [pos for _, pos in track[arm]] for arm in ARMS}
        return result

    def _judge(
        self,
        plan: ScaledPlan,
        arms: tuple[str, ...],
        track: dict[str, list[tuple[int, tuple[float, ...]]]],
        motion: _Motion | None,
        shortest: float,
    ) -> dict[str, Any]:
        completion = None
        if motion and motion.started_ns is not None and motion.finished_ns is not None:
            completion = (motion.finished_ns - motion.started_ns) / 1e9
        right, left = _aligned(track)
        if len(right) < 2:
            return {"success": False, "error": "no measured state during the execution"}
        return judge(
            self.params.task, plan, arms, right, left, completion, shortest,
            self.params.completion_ratio,
        )  # fmt: skip

    # ------------------------------------------------------------------ motion and waits

    def _run_motion(self, msg: TrajectoryMsg) -> _Motion:
        """Send a trajectory and wait for the interpolator's start and end of motion."""
        self.motion = motion = _Motion()
        self.move_pub.put(msg)
        duration = float(msg.times[-1])
        self._wait(lambda: motion.started_ns is not None, 2.0, "the interpolator did not start")
        self._wait(
            lambda: motion.finished_ns is not None,
            duration + self.params.motion_timeout_s,
            "the interpolator did not finish the motion",
        )
        return motion

    def _wait(self, done: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = self.now_ns() + int(timeout_s * 1e9)
        while True:
            self._pump()
            if self.halted is not None:
                raise Halted(self.halted)
            if done():
                return
            if self.stopping.is_set():
                raise Halted(f"executive stopped ({self.stop_reason})")
            if self.now_ns() > deadline:
                raise RuntimeError(f"{what} within {timeout_s:.1f} s")
            self.sleep(POLL_S)  # simulated time: the clock waits while the executive waits

    def _sleep(self, seconds: float) -> None:
        end = self.now_ns() + int(seconds * 1e9)
        while self.now_ns() < end and not self.stopping.is_set():
            self._pump()
            self.sleep(POLL_S)

    def _pump(self) -> None:
        """Take every message that arrived: measured tips, motion reports, estops, faults."""
        for arm, inbox in self.measured.items():
            for state in inbox.drain():
                self.latest[arm] = np.asarray(state.position)
                if self.track is not None:
                    self.track[arm].append((state.stamp_ns, state.position))
        for report in self.interp_state.drain():
            motion = self.motion
            if motion is None:
                continue
            if report.is_busy and motion.started_ns is None:
                motion.started_ns = report.stamp_ns
            elif not report.is_busy and motion.started_ns is not None:
                motion.finished_ns = motion.finished_ns or report.stamp_ns
        for estop in self.estops.drain():
            if estop.source == self.name:
                continue  # our own, sent for a fault (already halted by it)
            if self.halted is None:
                self.halted = f"emergency stop from {estop.source}: {estop.reason}"
                self.log.warning("%s", self.halted)
        for fault in self.faults.drain():
            if fault.node in self.params.fault_nodes and self.halted is None:
                reason = f"fault {fault.code} of {fault.node}: {fault.detail}"
                self.halted, self.halted_by_fault = reason, True
                self.log.error("%s: emergency stop", reason)
                self.estop_pub.put(EmergencyStop(source=self.name, reason=reason))

    # ------------------------------------------------------------------ output

    def _event(self, event: str, index: int, ic: np.ndarray, detail: dict[str, Any]) -> None:
        self.event_pub.put(
            SessionEvent(
                event=event,
                task=self.params.task,
                demo_index=index,
                initial_condition=tuple(float(x) for x in ic),
                detail=json.dumps(detail),
            )
        )

    def _write_results(self) -> None:
        path = Path(self.context.output_dir) / self.params.results_file
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps({"task": self.params.task, "executions": self.results}))
        tmp.replace(path)


def _aligned(
    track: dict[str, list[tuple[int, tuple[float, ...]]]],
) -> tuple[np.ndarray, np.ndarray]:
    """Right and left measured tips on the right arm's stamps, (K, 3) each."""
    right, left = track["right"], track["left"]
    if len(right) < 2 or len(left) < 2:
        return np.zeros((0, 3)), np.zeros((0, 3))
    t_r = np.array([s for s, _ in right], dtype=float)
    t_l = np.array([s for s, _ in left], dtype=float)
    x_r = np.array([p for _, p in right])
    x_l = np.array([p for _, p in left])
    on_r = np.column_stack([np.interp(t_r, t_l, x_l[:, k]) for k in range(3)])
    return x_r, on_r


def _scalars(result: dict[str, Any]) -> dict[str, Any]:
    keep = (
        "success", "deviation_mean_m", "deviation_max_m", "completion_s", "completion_ratio",
        "within_time", "min_distance_m", "shortest_demo_s",
    )  # fmt: skip
    return {k: result.get(k) for k in keep}


def _not_run(index: int, task: str, ic: Any, reason: str) -> dict[str, Any]:
    return {
        "index": index, "task": task, "requested_ic": list(ic), "outcome": "not_run",
        "error": reason,
    }  # fmt: skip


def _ratio_text(ratio: float | None) -> str:
    return "-" if ratio is None else f"{100 * ratio:.0f} % of the shortest demonstration"
