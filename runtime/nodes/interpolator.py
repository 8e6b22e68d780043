"""The interpolator node (kind ``interpolator``): :mod:`runtime.control.interpolation` on the bus.

A :class:`~runtime.control.loop.FixedRateLoop` at ``rate_hz`` (1 kHz by default); every tick:

1. inputs, by ``mode``:

   - ``"teleop"``: the newest unread :class:`~runtime.bus.messages.MasterPose` of each arm (ring of
     one on ``{prefix}/master/{arm}/measured_cp``) becomes that arm's target, stamped with its
     ``stamp_ns`` mapped onto this node's clock
     (:class:`~runtime.control.interpolation.StampMapper`: the delivery jitter is
     removed, replayed poses with old stamps still work). A pose with ``clutch`` pressed is
     not followed: the arm brakes to rest (``mark_stale``).
   - ``"trajectory"``: the newest unread :class:`~runtime.bus.messages.TrajectoryMsg` on
     ``{prefix}/interpolator/move_cp`` (both arms in one message) starts at once: each of its
     arms follows its waypoints from the tick that received it (times are seconds from that
     tick). A new trajectory replaces the running one; arms it does not name keep doing what
     they did. Master poses are not subscribed to in this mode. A trajectory on ``move_cp``
     in ``teleop`` mode is not executed: it is counted (``move_cp_ignored``) and logged at
     most once every 5 s.

   In trajectory mode the node publishes OperatingState on ``{prefix}/{node}/operating_state``
   when a motion starts (``is_busy`` true) and when every arm it drove has reached its last
   waypoint at rest (``is_busy`` false, ``detail`` with the duration).

2. one Ruckig update per active arm (:class:`~runtime.control.interpolation.Interpolator`);
3. one :class:`~runtime.bus.messages.Setpoint` per active arm on ``{prefix}/slave/{arm}/servo_cp``
   (position, velocity, acceleration from Ruckig; ``source`` = ``teleop``, ``trajectory`` or
   ``hold``; identity orientation, the interpolator is position only);
4. faults (``invalid_input``, ``workspace``, ``stale_input``, ``ruckig_error``) as
   :class:`~runtime.bus.messages.FaultEvent` on ``{prefix}/fault/{node}``, rate-limited per arm and
   code (the first at once, then at most one per ``fault_repeat_s`` with the count).

An arm publishes nothing until its first valid input (the slave holds its own pose until
then). With ``start_from_measured`` (default) the node also subscribes to
``{prefix}/slave/{arm}/measured_cp`` and the first setpoint starts, at rest, from the slave's
measured tip (when one arrived in the last second), so the slave is driven smoothly to the
master's pose instead of being sent a jump; without it, the first setpoint is the first target.
After that every tick publishes, also while stopping and holding, so the slave's watchdog sees
a live stream. When the loop skipped ticks (a stall), Ruckig is advanced through them
(``steps`` of :meth:`~runtime.control.interpolation.ArmInterpolator.tick`, at most
``max_catch_up_ticks``, counted in ``catch_up_steps``), so the setpoints stay on the wall
clock instead of lagging behind the input by the stall. Input that stops for
``stale_after_s`` (0.25 s) brings the arm to rest within the limits (a ``stale_input`` fault; a
late input is predicted at its velocity for at most ``extrapolate_s``, 0.05 s, then the arm
brakes to that point, so a stall moves it by at most ``v * (extrapolate_s + horizon_s)``; the
defaults' trade-off is in :mod:`sim.slave`); it resumes from its current state when input
returns.

Phase lock (teleop, ``phase_lead_us`` > 0, default 150 us): a master publishes its poses on a
fixed grid of its own (200 Hz), so each pose used to wait 0-1 ms (0.5 ms on average) for the
interpolator's next tick. The node measures that wait for every fresh pose and shifts its
grid (:class:`~runtime.control.loop.PhaseLock`: a third of the error per pose, at most
``phase_max_shift_us`` = 50 us per pose, i.e. one tick 5 % shorter or longer) until poses arrive
``phase_lead_us`` before the tick that uses them; the lead absorbs the delivery jitter. The
rate stays ``rate_hz``; Ruckig still advances one period per tick. Counted in
``phase_shift_us`` (the total shift) and the gauge ``pose_wait_us`` (the last pose's wait).

Emergency stop: an :class:`~runtime.bus.messages.EmergencyStop` on ``{prefix}/safety/estop``
brakes every arm at once from its current state (Ruckig's velocity interface with the
``estop_acceleration`` and ``estop_jerk`` limits), the node goes to ``FAULT`` and drops every
input (``ignored_while_stopped``) until a ``reset`` SessionEvent on ``{prefix}/session/event``.

Slave in FAULT (teleop, ``start_from_measured``): every ``SLAVE_CHECK_S`` (10 ms) the node reads
the ``operating_state`` of the slave's newest measured state; while it is ``FAULT`` (watchdog,
after the interpolator itself was restarted, ...) every arm is made idle and the master poses
are dropped (``ignored_slave_fault``): the slave holds its arms where they are, so when it is
reset the next pose starts at rest from the measured tip rather than from a setpoint that went
on without the slave (which made the slave jump on its reset).

Statistics (in :class:`~runtime.bus.messages.Stats` on ``{prefix}/stats/{node}``, 1 Hz): the
loop's rate, overruns and lateness; counters ``faults.<code>`` (every occurrence, not rate
limited), ``ruckig.<Result>`` (Ruckig results over all arms, fallbacks included), ``clutch``,
``catch_up_steps``, ``trajectories``, ``trajectories_finished``, ``trajectory_arms_ignored``,
``move_cp_ignored``, ``estops``, ``resets``, ``ignored_while_stopped``,
``ignored_slave_fault``, plus the base's
``received``/``dropped``/``sent``/``rejected.*``; gauges ``tracking_error_m.<arm>``
(``|r(now) - setpoint|`` of the last tick, m), ``tracking_error_max_m.<arm>`` (largest since
the previous Stats) and ``state.<arm>`` (index in ``ARM_STATES``: 0 idle, 1 tracking,
2 stopping, 3 holding).

Malformed payloads are counted by the node base (``rejected.<reason>[<key>]``) and dropped;
NaN cannot arrive (the decoder refuses it), the core's ``invalid_input`` check covers other
callers and equal stamps.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

import numpy as np
from msgspec import Meta

from runtime.bus.messages import (
    ARMS,
    EmergencyStop,
    FaultEvent,
    MasterPose,
    MessageError,
    SessionEvent,
    Setpoint,
    SlaveState,
    TrajectoryMsg,
    decode,
)
from runtime.bus.node import Inbox, Node, RawInbox
from runtime.control.interpolation import (
    ARM_STATES,
    Interpolator,
    Limits,
    SetpointState,
    StampMapper,
    Workspace,
)
from runtime.control.loop import LoopParams, PhaseLock

MEASURED_MAX_AGE_S = 1.0
"""A measured slave tip older than this is not used as the start of the first setpoint."""
SLAVE_CHECK_S = 0.01
"""Teleop: the slave's operating state (in its measured state) is read this often (s)."""
IGNORED_LOG_S = 5.0
"""Inputs ignored (move_cp in teleop mode, anything while stopped) are logged this seldom."""


class InterpolatorParams(LoopParams, frozen=True):
    """Parameters of :class:`InterpolatorNode` (see :mod:`runtime.control.interpolation`)."""

    rate_hz: Annotated[float, Meta(ge=10.0, le=10_000.0, description="control rate (Hz)")] = 1000.0
    mode: Annotated[
        Literal["teleop", "trajectory"],
        Meta(description="follow master poses, or trajectories on interpolator/move_cp"),
    ] = "teleop"
    arms: Annotated[tuple[Literal[ARMS], ...], Meta(description="arms to drive")] = (
        "right",
        "left",
    )
    max_velocity: Annotated[
        float, Meta(ge=1e-6, description="tip velocity limit per axis (m/s)")
    ] = 0.25
    max_acceleration: Annotated[
        float, Meta(ge=1e-6, description="tip acceleration limit per axis (m/s^2)")
    ] = 2.5
    max_jerk: Annotated[float, Meta(ge=1e-6, description="tip jerk limit per axis (m/s^3)")] = 50.0
    workspace_min: Annotated[
        tuple[float, float, float],
        Meta(description="lower corner of the target box (m); sim.scene's by default"),
    ] = (-0.10, -0.07, -0.07)
    workspace_max: Annotated[
        tuple[float, float, float],
        Meta(description="upper corner of the target box (m); sim.scene's by default"),
    ] = (0.10, 0.07, 0.07)
    check_workspace: Annotated[
        bool, Meta(description="refuse targets outside the workspace box")
    ] = True
    stale_after_s: Annotated[
        float,
        Meta(ge=0.001, le=10.0, description="input older than this stops the arm (s, a fault)"),
    ] = 0.25
    extrapolate_s: Annotated[
        float,
        Meta(
            ge=0.0,
            le=10.0,
            description="predict a late input at most this far (s), then "
            "brake to rest at that prediction",
        ),
    ] = 0.05
    horizon_s: Annotated[
        float,
        Meta(
            ge=0.0,
            le=1.0,
            description="prediction horizon and shortest re-planned motion (s); 0 chatters",
        ),
    ] = 0.08
    velocity_filter_s: Annotated[
        float, Meta(ge=0.0, le=1.0, description="low-pass time constant of the velocity (s)")
    ] = 0.005
    feedforward: Annotated[
        bool, Meta(description="use the estimated input velocity (lag-free tracking)")
    ] = True
    start_from_measured: Annotated[
        bool, Meta(description="start the first setpoint from the slave's measured tip")
    ] = True
    fault_repeat_s: Annotated[
        float, Meta(ge=0.0, description="shortest time between two FaultEvents of one arm and code")
    ] = 1.0
    estop_acceleration: Annotated[
        float, Meta(ge=1e-6, description="acceleration limit of an emergency stop (m/s^2)")
    ] = 10.0
    estop_jerk: Annotated[
        float, Meta(ge=1e-6, description="jerk limit of an emergency stop (m/s^3)")
    ] = 1000.0
    phase_lead_us: Annotated[
        float,
        Meta(
            ge=0.0,
            le=900.0,
            description="teleop: lock the ticks this long after the poses arrive (us); 0 = off",
        ),
    ] = 150.0
    phase_max_shift_us: Annotated[
        float, Meta(ge=0.0, le=200.0, description="largest grid shift per pose (us)")
    ] = 50.0
    max_catch_up_ticks: Annotated[
        int,
        Meta(
            ge=1,
            description="after a stall, advance Ruckig through at most this many skipped ticks",
        ),
    ] = 100

    def __post_init__(self) -> None:
        if not self.arms or len(set(self.arms)) != len(self.arms):
            raise ValueError(f"arms: expected distinct arms from {ARMS}, got {list(self.arms)}")
        self.limits()
        self.workspace()

    def limits(self) -> Limits:
        """The Ruckig limits."""
        return Limits(self.max_velocity, self.max_acceleration, self.max_jerk)

    def brake_limits(self) -> Limits:
        """The limits of an emergency stop (the speed limit, the estop acceleration and jerk)."""
        return Limits(self.max_velocity, self.estop_acceleration, self.estop_jerk)

    def workspace(self) -> Workspace:
        """The workspace box (raises ValueError naming the axis when min >= max)."""
        return Workspace(self.workspace_min, self.workspace_max)


_COUNTER = {"stopped": "ignored_while_stopped", "move_cp": "move_cp_ignored"}


class InterpolatorNode(Node):
    """Fixed-rate Ruckig interpolation from master poses or trajectories to slave setpoints."""

    kind: ClassVar[str] = "interpolator"
    clock_role: ClassVar[str] = "participant"
    Params: ClassVar[type] = InterpolatorParams
    params: InterpolatorParams

    def setup(self) -> None:
        """Build the core, declare the setpoint and fault publishers and the subscriptions."""
        p = self.params
        self.core = Interpolator(
            arms=p.arms,
            limits=p.limits(),
            rate_hz=p.rate_hz,
            workspace=p.workspace() if p.check_workspace else None,
            stale_after_s=p.stale_after_s,
            extrapolate_s=min(p.extrapolate_s, p.stale_after_s),
            horizon_s=p.horizon_s,
            velocity_filter_s=p.velocity_filter_s,
            feedforward=p.feedforward,
            fault_repeat_s=p.fault_repeat_s,
        )
        k = self.keys
        self.setpoint_pubs = {
            arm: self.publisher(k.slave_servo_cp(arm), Setpoint, priority="real_time")
            for arm in p.arms
        }
        self.fault_pub = self.publisher(k.fault(self.name), FaultEvent, congestion="block")
        self.poses: dict[str, Inbox[MasterPose]] = {}
        self.trajectories: Inbox[TrajectoryMsg] | None = None
        self.ignored_moves: Inbox[TrajectoryMsg] | None = None
        if p.mode == "teleop":
            self.poses = {
                arm: self.subscribe(k.master_measured_cp(arm), MasterPose) for arm in p.arms
            }
            self.ignored_moves = self.subscribe(k.interpolator_move_cp(), TrajectoryMsg, "fifo")
        else:
            self.trajectories = self.subscribe(k.interpolator_move_cp(), TrajectoryMsg)
        self.estops = self.subscribe(k.estop(), EmergencyStop, "fifo")
        self.events = self.subscribe(k.session_event(), SessionEvent, "fifo")
        self.estopped = False
        self._busy = False
        self._motion: tuple[float, str] | None = None  # start time, description
        self._next_log: dict[str, float] = {}
        # Undecoded: the slave publishes 1 kHz per arm and only the start of a motion reads it;
        # decoding every state in the callback took CPU and the GIL from the loop and the poses.
        self.measured: dict[str, RawInbox] = {}
        if p.start_from_measured:
            self.measured = {
                arm: self.subscribe_raw(k.slave_measured_cp(arm), mode="latest") for arm in p.arms
            }
        self.mappers = {arm: StampMapper() for arm in p.arms}
        self._slave_fault = False  # the slave's newest measured state said FAULT
        self._slave_check_s = -1.0  # next time (monotonic s) to read it
        self._error_now = dict.fromkeys(p.arms, 0.0)
        self._error_max = dict.fromkeys(p.arms, 0.0)
        self._reset_error_max = False
        self._fresh_rx_ns: int | None = None  # arrival of the newest pose read this tick
        self._pose_wait_us = 0.0
        self._phase_shift_ns = 0
        self.log.info(
            "interpolator %s at %.0f Hz for %s: v %.3g m/s, a %.3g m/s^2, j %.3g m/s^3, "
            "horizon %.0f ms, stale after %.0f ms, workspace %s",
            p.mode, p.rate_hz, ", ".join(p.arms), p.max_velocity, p.max_acceleration,
            p.max_jerk, p.horizon_s * 1e3, p.stale_after_s * 1e3,
            f"{p.workspace_min}..{p.workspace_max}" if p.check_workspace else "unchecked",
        )  # fmt: skip

    def run(self) -> None:
        """Tick until stopped: read inputs, update Ruckig, publish setpoints and faults."""
        p = self.params
        loop = p.make_loop(self.name)
        lock = None
        if p.mode == "teleop" and p.phase_lead_us > 0 and self.sim is None:
            lock = PhaseLock(
                loop.period_ns,
                int(p.phase_lead_us * 1e3),
                max_shift_ns=int(p.phase_max_shift_us * 1e3),
            )
        last_index = None
        for tick in self.loop_ticks(loop):
            steps = 1 if last_index is None else tick.index - last_index
            last_index = tick.index
            if steps > 1:
                self.count("catch_up_steps", steps - 1)
            self._fresh_rx_ns = None
            self.step(self.now_ns() / 1e9, min(max(steps, 1), p.max_catch_up_ticks))
            if lock is not None and self._fresh_rx_ns is not None:
                wait_ns = tick.now_ns - self._fresh_rx_ns
                self._pose_wait_us = wait_ns / 1e3
                if 0 <= wait_ns < loop.period_ns:  # a pose of this period, not a stale one
                    shift = lock.update(wait_ns)
                    loop.shift_phase(shift)
                    self._phase_shift_ns += shift

    def step(self, now_s: float, steps: int = 1) -> dict[str, SetpointState | None]:
        """One tick at ``now_s`` (monotonic clock, s), ``steps`` periods after the previous one.

        Reads the inputs, advances the core (:meth:`Interpolator.tick`), publishes the
        setpoints and the faults due.
        """
        self._read_safety(now_s)
        if self.estopped:
            self._drop_inputs(now_s)
        elif self.poses:
            if self._slave_faulted(now_s):
                self._rest_with_slave(now_s)
            else:
                self._read_poses()
            self._drop_moves(now_s)
        elif self.trajectories is not None:
            self._read_trajectory(now_s)
        states = self.core.tick(now_s, steps)
        self._report_motion(now_s)
        for arm, sp in states.items():
            if sp is None:
                continue
            self.setpoint_pubs[arm].put(
                Setpoint(
                    arm=arm,
                    position=sp.position,
                    velocity=sp.velocity,
                    acceleration=sp.acceleration,
                    source=sp.source,
                )
            )
            self._record_error(arm, sp.tracking_error)
        for fault in self.core.faults(now_s):
            self.log.warning("fault %s on %s: %s", fault.code, fault.arm, fault.detail)
            self.fault_pub.put(
                FaultEvent(
                    node=self.name,
                    code=fault.code,
                    severity=fault.severity,
                    arm=fault.arm,
                    detail=fault.detail,
                )
            )
        return states

    # ------------------------------------------------------------------------------ safety

    def _read_safety(self, now_s: float) -> None:
        """Emergency stops brake every arm; a ``reset`` SessionEvent lets them move again."""
        for estop in self.estops.drain():
            self.count("estops")
            if self.estopped:
                continue
            self.estopped = True
            self.core.emergency_stop(self.params.brake_limits())
            self.log.warning("EMERGENCY STOP from %s: %s", estop.source, estop.reason or "-")
            self._motion = None
            self._busy = False
            self.set_operating_state(
                "FAULT", f"emergency stop from {estop.source}: {estop.reason}", is_busy=False
            )
        for event in self.events.drain():
            if event.event != "reset" or not self.estopped:
                continue
            self.estopped = False
            self.core.release(self.params.limits())
            self.count("resets")
            self.log.info("reset: the arms may move again (%s)", event.detail or "no detail")
            self.set_operating_state("ENABLED", f"reset: {event.detail}".rstrip(": "))

    def _drop_inputs(self, now_s: float) -> None:
        """While stopped: every pose and trajectory is dropped (counted, logged seldom)."""
        inboxes: list[Inbox] = [*self.poses.values()]
        for inbox in (self.trajectories, self.ignored_moves):
            if inbox is not None:
                inboxes.append(inbox)
        n = sum(1 for inbox in inboxes if inbox.take() is not None)
        if n:
            self.count("ignored_while_stopped", n)
            self._log_seldom("stopped", now_s, "emergency stop: input ignored until a reset")

    def _slave_faulted(self, now_s: float) -> bool:
        """Whether the slave's newest measured state (read every SLAVE_CHECK_S) says FAULT."""
        if now_s < self._slave_check_s:
            return self._slave_fault
        self._slave_check_s = now_s + SLAVE_CHECK_S
        fault = False
        for inbox in self.measured.values():
            raw, age = inbox.latest, inbox.age_s()
            if raw is None or age is None or age > MEASURED_MAX_AGE_S:
                continue
            try:
                fault |= decode(raw.payload, SlaveState).operating_state == "FAULT"
            except MessageError as exc:
                self.rejects.record(raw.key, exc)
        if fault != self._slave_fault:
            self.log.warning(
                "slave in FAULT: arms idle, master poses ignored until it is ENABLED again"
                if fault
                else "slave ENABLED again: the next pose starts from its measured tip"
            )
        self._slave_fault = fault
        return fault

    def _rest_with_slave(self, now_s: float) -> None:
        """The slave faulted: forget every motion (it holds its arms where they are, not at
        the last setpoint) and drop the poses, so that after its reset the arms start at rest
        from the measured tips instead of jumping to where the master went meanwhile."""
        for arm in self.core.arms:
            if self.core[arm].state != "idle":
                self.core[arm].make_idle()
                self.mappers[arm].reset()
        n = sum(1 for inbox in self.poses.values() if inbox.take() is not None)
        if n:
            self.count("ignored_slave_fault", n)

    def _drop_moves(self, now_s: float) -> None:
        """Teleop mode: a trajectory on move_cp is not executed (counted, logged seldom)."""
        assert self.ignored_moves is not None
        n = len(self.ignored_moves.drain())
        if n:
            self.count("move_cp_ignored", n)
            self._log_seldom(
                "move_cp",
                now_s,
                "trajectory on move_cp ignored: mode is 'teleop' (set mode = 'trajectory')",
            )

    def _log_seldom(self, what: str, now_s: float, text: str) -> None:
        if now_s >= self._next_log.get(what, -1.0):
            self._next_log[what] = now_s + IGNORED_LOG_S
            self.log.warning("%s (%s so far)", text, self.counters().get(_COUNTER[what], 0))

    def _report_motion(self, now_s: float) -> None:
        """OperatingState with ``is_busy`` when a trajectory starts and when it has finished."""
        busy = self.core.busy
        if busy == self._busy:
            return
        self._busy = busy
        if busy:
            what = self._motion[1] if self._motion else "trajectory"
            self.set_operating_state("ENABLED", f"{what} started", is_busy=True)
            return
        took = now_s - self._motion[0] if self._motion else 0.0
        self.count("trajectories_finished")
        self.log.info("trajectory finished after %.3f s", took)
        self.set_operating_state("ENABLED", f"trajectory finished after {took:.3f} s")

    # ------------------------------------------------------------------------------ inputs

    def _read_poses(self) -> None:
        for arm, inbox in self.poses.items():
            msg = inbox.take()
            if msg is None:
                continue
            rx_ns = inbox.last_rx_ns
            if rx_ns is not None and (self._fresh_rx_ns is None or rx_ns > self._fresh_rx_ns):
                self._fresh_rx_ns = rx_ns
            if msg.clutch:
                self.count("clutch")
                self.core.mark_stale(arm)
                self.mappers[arm].reset()
                continue
            self._start_from_measured(arm)
            rx_s = (rx_ns if rx_ns is not None else self.now_ns()) / 1e9
            stamp_s = self.mappers[arm].map(msg.stamp_ns / 1e9, rx_s)
            self.core.set_target(arm, msg.position, stamp_s)

    def _read_trajectory(self, now_s: float) -> None:
        assert self.trajectories is not None
        msg = self.trajectories.take()
        if msg is None:
            return
        self.count("trajectories")
        mine = [(j, arm) for j, arm in enumerate(msg.arms) if arm in self.core.arms]
        ignored = len(msg.arms) - len(mine)
        if ignored:
            self.count("trajectory_arms_ignored", ignored)
        if not mine:
            return
        columns = [3 * j + c for j, _ in mine for c in range(3)]
        for _, arm in mine:
            self._start_from_measured(arm)
        states = np.asarray(msg.states)[:, columns]
        statuses = self.core.set_trajectory(msg.times, states, [arm for _, arm in mine], now_s)
        if self.core.busy:
            what = f"trajectory of {msg.n_steps} waypoints over {float(msg.times[-1]):.3f} s"
            self._motion = (now_s, what)
            if self._busy:  # a new trajectory replaces the running one: say so
                self.set_operating_state("ENABLED", f"{what} started (replaces)", is_busy=True)
        self.log.info(
            "trajectory of %d waypoints over %.2f s from %s: %s",
            msg.n_steps, float(msg.times[-1]), msg.planner or "?", statuses,
        )  # fmt: skip

    def _start_from_measured(self, arm: str) -> None:
        interp = self.core[arm]
        inbox = self.measured.get(arm)
        if interp.state != "idle" or inbox is None:
            return
        raw, age = inbox.latest, inbox.age_s()
        if raw is None or age is None or age > MEASURED_MAX_AGE_S:
            return
        try:
            measured = decode(raw.payload, SlaveState)
        except MessageError as exc:  # counted like a rejected sample; start from the target
            self.rejects.record(raw.key, exc)
            return
        interp.set_start_position(measured.position)

    # ------------------------------------------------------------------------------ stats

    def _record_error(self, arm: str, error: float) -> None:
        if self._reset_error_max:
            self._reset_error_max = False
            self._error_max = dict.fromkeys(self._error_max, 0.0)
        self._error_now[arm] = error
        if error > self._error_max[arm]:
            self._error_max[arm] = error

    def gauges(self) -> dict[str, float]:
        """The node's gauges (module docstring); the period maximum restarts after a read."""
        out: dict[str, float] = {}
        if not hasattr(self, "core"):
            return out
        for arm in self.core.arms:
            out[f"tracking_error_m.{arm}"] = self._error_now[arm]
            out[f"tracking_error_max_m.{arm}"] = self._error_max[arm]
            out[f"state.{arm}"] = float(ARM_STATES.index(self.core[arm].state))
        out["pose_wait_us"] = float(self._pose_wait_us)
        self._reset_error_max = True
        return out

    def counters(self) -> dict[str, int]:
        """The base's counters plus ``faults.<code>`` and ``ruckig.<Result>``."""
        out = super().counters()
        if not hasattr(self, "core"):  # setup failed before building it
            return out
        for code, n in dict(self.core.fault_counts).items():
            out[f"faults.{code}"] = n
        out["phase_shift_us"] = int(self._phase_shift_ns / 1e3)
        for interp in self.core.arms.values():
            for name, n in dict(interp.results).items():
                out[f"ruckig.{name}"] = out.get(f"ruckig.{name}", 0) + n
        return out
