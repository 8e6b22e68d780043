"""The slave node (kind ``slave``): the PyBullet instruments of :mod:`sim.instruments` on the bus.

Every tick of a :class:`~runtime.control.loop.FixedRateLoop` at ``rate_hz`` (1 kHz by default;
with ``step_on_setpoint``, the default, a tick starts as soon as a fresh setpoint is there for
every arm whose setpoints stream, instead of waiting for the next grid point: the clock is the
fallback when no setpoint comes, and the bound on the step rate, see "Stepping on setpoints"):

1. session events (``{prefix}/session/event``, FIFO) are handled: ``reset`` clears a FAULT;
2. the newest unread :class:`~runtime.bus.messages.Setpoint` of each arm (ring of one on
   ``{prefix}/slave/{arm}/servo_cp``) is validated and applied by :meth:`SlaveSim.command`
   (workspace box, joint limits, collision of the commanded configuration with the other
   arm); a refused setpoint leaves the arm holding its last valid target;
3. the watchdog is checked (below);
4. :meth:`SlaveSim.step` steps the physics once, reads back the measured joints and tips, and
   checks the distance between the instruments (a measured collision holds both arms);
5. faults of this tick are published as :class:`~runtime.bus.messages.FaultEvent` on
   ``{prefix}/fault/{node}`` (codes ``collision``, ``workspace``, ``joint_limit``), rate-limited
   by :class:`FaultLimiter`: the first occurrence at once, then at most one event per
   ``fault_interval_s`` (1 s) while the fault persists, carrying the number of occurrences;
6. every ``publish_every`` ticks (default 1: every tick, i.e. 1 kHz), one
   :class:`~runtime.bus.messages.SlaveState` per arm on ``{prefix}/slave/{arm}/measured_cp``:
   measured tip (read from the tip link), joints and joint velocities, the tip setpoint applied
   in this step (the last accepted target, or the hold), and the operating state; with
   ``publish_setpoint_cp`` also the applied setpoint on ``{prefix}/slave/{arm}/setpoint_cp``.
   The states are stamped at the end of the step and sent by the control thread; with
   ``publish_thread`` (off by default) they are built and sent by the node's publisher thread
   instead (a ring of one per key, so a slow ``put`` never delays a step; a state replaced
   before it was sent counts in ``publish_overwritten[KEY]``). Off by default because it
   loses states: at a load average of 1.5 the thread sent about 1 in 3 of a 1 kHz arm's
   states (it runs only when the control thread gives up the GIL), and the recorder and the
   judges of an execution want every one.

Time-outs
---------
The default ``watchdog_s`` (0.25 s) and the interpolator's ``stale_after_s`` (0.25 s) come from
the stall distribution of the project's 2-core VM (``tools/bench_stalls.py``, and the nodes'
``lateness_max`` in ``tools/bench_teleop.py``): idle, a sleeping loop wakes within a few ms at
p99.99 but a process still stalls for 20-60 ms a few times a minute; under load (load average
5-16, other test runs) stalls of 50-280 ms appear in every 20 s run, which made the old 50 ms
time-outs trip several times per run (4-12 ``stale_input`` stops per 5 s, watchdog faults that
ended recordings). A stall shorter than 0.25 s is now ridden out without a fault. The trade-
off: for up to ``watchdog_s`` after the interpolator died the slave holds its last setpoint (it
never extrapolates, so the arm stands still on a stale command rather than moving), and for up
to ``stale_after_s`` after the master went silent the interpolator keeps the arm where its
input was predicted ``extrapolate_s`` (0.05 s) past the last pose, at rest: a stalled input
moves the arm by at most ``v * (0.05 s + horizon_s)`` (6.5 mm at 0.05 m/s), however long the
time-outs are (as with the old 50 ms stale time). A deployment that must stop sooner sets them
lower in its launch file.

Stepping on setpoints
---------------------
An interpolator publishes both arms' setpoints once per tick; waiting for the slave's own next
grid point after they arrive added 0-1 ms to every command. With ``step_on_setpoint`` the step
starts when every live setpoint stream (one that delivered within two periods) holds a fresh
setpoint, but no sooner than three quarters of a period after the previous step (so at most
1.33x ``rate_hz`` for a moment; over time the rate of the setpoints, 1 kHz); when a live
stream's setpoint is late the step waits a quarter of a period past the deadline for it, then
steps without it; with no setpoint at all it steps on its 1 kHz clock. Each step advances the
physics by ``1 / rate_hz``.

Watchdog and reset
------------------
The watchdog (:class:`Watchdog`) watches every arm that has received a setpoint since the start
or the last reset. When one of them gets no setpoint for longer than ``watchdog_s`` (250 ms by
default, see "Time-outs"; 0 turns it off), the slave brings both arms to rest within their
limits (:meth:`SlaveSim.rest`: hold the measured joints), publishes a ``watchdog`` FaultEvent,
and goes to the CRTK operating state ``FAULT`` (in every SlaveState, in the heartbeat and on
``{prefix}/{node}/operating_state``, where the node also publishes ``ENABLED`` when it is set
up and ``DISABLED`` when it stops). In FAULT, setpoints are received and counted
(``setpoints_ignored``) but not applied.

It resumes only on an explicit reset: a :class:`~runtime.bus.messages.SessionEvent` with
``event = "reset"`` on ``{prefix}/session/event`` (any publisher; the launcher's operator, an
executive, a test). The reset drops setpoints received before it, disarms the watchdog until
the next setpoint, and returns to ``ENABLED``; the arms keep holding until a new setpoint comes.

``SlaveState.orientation`` is the measured orientation of the tool (the tip link's frame in
the world, from the joint angles): its x axis points along the shaft from the port to the
tip, its z axis is the port frame's z (about up) after the yaw and the pitch; the roll about
the shaft is not modelled (always 0).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass
from functools import partial
from typing import Annotated, ClassVar, Literal

import numpy as np
from msgspec import Meta

from runtime.bus.messages import (
    ARMS,
    FaultEvent,
    Message,
    SessionEvent,
    Setpoint,
    SlaveState,
)
from runtime.bus.node import InputTrigger, Node, Pub
from runtime.control.loop import LoopParams
from sim.instruments import COLLISION_METHODS, PortKinematics, SlaveSim, shaft_distance
from sim.instruments import SlaveState as SimState
from sim.scene import DEFAULT_SCENE, NOMINAL_LEFT_TIP, NOMINAL_RIGHT_TIP

__all__ = ["FaultLimiter", "SlaveNode", "SlaveParams", "Watchdog"]

FAULT_CLEAR_S = 0.1
"""A fault not seen for this long (s) has ended: its next occurrence is reported at once."""

_NOMINAL_RIGHT = tuple(float(x) for x in NOMINAL_RIGHT_TIP)
_NOMINAL_LEFT = tuple(float(x) for x in NOMINAL_LEFT_TIP)


class SlaveParams(LoopParams, frozen=True):
    """Parameters of :class:`SlaveNode` (validated before anything starts); loop settings
    (``rate_hz``, ``spin_us``, ``rt_priority``) from :class:`~runtime.control.loop.LoopParams`."""

    rate_hz: Annotated[float, Meta(ge=1.0, le=10_000.0, description="physics step rate (Hz)")] = (
        1000.0
    )
    watchdog_s: Annotated[
        float, Meta(ge=0.0, description="setpoint silence (s) that faults the slave; 0 = off")
    ] = 0.25
    publish_every: Annotated[
        int, Meta(ge=1, description="publish the measured state every N ticks")
    ] = 1
    initial_right_tip: Annotated[
        tuple[float, float, float], Meta(description="right tip at start (m)")
    ] = _NOMINAL_RIGHT
    initial_left_tip: Annotated[
        tuple[float, float, float], Meta(description="left tip at start (m)")
    ] = _NOMINAL_LEFT
    clearance: Annotated[
        float, Meta(ge=0.0, description="smallest surface distance between the shafts (m)")
    ] = 0.0
    gui: Annotated[bool, Meta(description="open the PyBullet GUI")] = False
    collision_method: Annotated[
        Literal[COLLISION_METHODS], Meta(description="measured distance computation")
    ] = "analytic"
    publish_setpoint_cp: Annotated[
        bool, Meta(description="also publish the applied setpoint on setpoint_cp")
    ] = False
    fault_interval_s: Annotated[
        float, Meta(ge=0.01, description="at most one FaultEvent per fault and interval (s)")
    ] = 1.0
    step_on_setpoint: Annotated[
        bool, Meta(description="step when fresh setpoints arrive (the clock as fallback)")
    ] = True
    publish_thread: Annotated[
        bool, Meta(description="build and send the states on a publisher thread (drops some)")
    ] = False

    def __post_init__(self) -> None:
        tips = {
            "initial_right_tip": self.initial_right_tip,
            "initial_left_tip": self.initial_left_tip,
        }
        scene = DEFAULT_SCENE
        backs = []
        for (name, tip), arm in zip(tips.items(), ARMS, strict=True):
            tip_arr = np.asarray(tip, dtype=float)
            if not scene.in_workspace(tip_arr):
                raise ValueError(
                    f"{name}: {list(tip)} is outside the workspace box "
                    f"{scene.workspace_min}..{scene.workspace_max}"
                )
            kin = PortKinematics.for_arm(scene, arm)
            problem = kin.limit_violation(kin.ik(tip_arr, check=False))
            if problem is not None:
                raise ValueError(f"{name}: {list(tip)}: {problem}")
            backs.append(kin.shaft_back(tip_arr, scene.max_insertion))
        right, left = (np.asarray(t, dtype=float) for t in tips.values())
        distance = shaft_distance(right, backs[0], left, backs[1], scene.shaft_radius)
        if distance < self.clearance:
            raise ValueError(
                f"initial_right_tip, initial_left_tip: the instruments collide (surface distance "
                f"{distance:.4g} m < clearance {self.clearance:g} m)"
            )


# --------------------------------------------------------------------------------------------
# Pure helpers: fault rate limiting and the watchdog
# --------------------------------------------------------------------------------------------


@dataclass
class _Episode:
    last_seen: float
    last_report: float
    unreported: int = 0


class FaultLimiter:
    """Rate limit for repeated faults: on change, then at most once per interval.

    A fault (any hashable key, e.g. ``(code, arm)``) is reported at its first occurrence; while
    it keeps occurring (gaps shorter than ``clear_s``) it is reported again at most once every
    ``interval_s``, with the number of occurrences since the previous report. After a gap of
    ``clear_s`` or more it is new again.

    Parameters
    ----------
    interval_s : float
        Shortest time between two reports of the same fault (s).
    clear_s : float
        Gap (s) after which a fault has ended.
    """

    def __init__(self, interval_s: float = 1.0, clear_s: float = FAULT_CLEAR_S) -> None:
        if not interval_s > 0 or not clear_s > 0:
            raise ValueError(
                f"FaultLimiter: interval_s and clear_s must be > 0, got {interval_s}, {clear_s}"
            )
        self.interval_s = float(interval_s)
        self.clear_s = float(clear_s)
        self._episodes: dict[Hashable, _Episode] = {}

    def offer(self, key: Hashable, now_s: float) -> int | None:
        """Record one occurrence at ``now_s``; the count to report, or None to stay quiet."""
        ep = self._episodes.get(key)
        if ep is None or now_s - ep.last_seen >= self.clear_s:
            self._episodes[key] = _Episode(last_seen=now_s, last_report=now_s)
            return 1
        ep.last_seen = now_s
        ep.unreported += 1
        if now_s - ep.last_report >= self.interval_s:
            count, ep.unreported, ep.last_report = ep.unreported, 0, now_s
            return count
        return None

    def reset(self) -> None:
        """Forget every fault (each is new at its next occurrence)."""
        self._episodes.clear()


class Watchdog:
    """Setpoint silence detector: per arm, armed by its first setpoint.

    Parameters
    ----------
    timeout_s : float
        Longest silence (s) of an armed arm; 0 disables the watchdog.
    """

    def __init__(self, timeout_s: float) -> None:
        if not timeout_s >= 0:
            raise ValueError(f"Watchdog: timeout_s must be >= 0, got {timeout_s}")
        self.timeout_s = float(timeout_s)
        self._last: dict[str, float] = {}

    @property
    def armed(self) -> tuple[str, ...]:
        """Arms being watched."""
        return tuple(self._last)

    def feed(self, arm: str, t_s: float) -> None:
        """A setpoint of ``arm`` arrived at ``t_s`` (s, monotonic)."""
        if self.timeout_s > 0:
            self._last[arm] = max(t_s, self._last.get(arm, t_s))

    def expired(self, now_s: float) -> tuple[str, float] | None:
        """The first armed arm silent for longer than the timeout, with its silence (s)."""
        for arm, last in self._last.items():
            silence = now_s - last
            if silence > self.timeout_s:
                return arm, silence
        return None

    def disarm(self) -> None:
        """Stop watching every arm (until its next setpoint)."""
        self._last.clear()


# --------------------------------------------------------------------------------------------
# The node
# --------------------------------------------------------------------------------------------


class SlaveNode(Node):
    """The simulated slave robot: setpoints in, measured state and faults out."""

    kind: ClassVar[str] = "slave"
    clock_role: ClassVar[str] = "owner"
    Params: ClassVar[type] = SlaveParams
    params: SlaveParams

    def setup(self) -> None:
        """Open the physics, subscribe to setpoints and session events, declare publishers."""
        p, k = self.params, self.keys
        self.core = SlaveSim(
            DEFAULT_SCENE,
            p.rate_hz,
            p.gui,
            clearance=p.clearance,
            collision_method=p.collision_method,
            initial_tips=(np.array(p.initial_right_tip), np.array(p.initial_left_tip)),
        )
        self.servo = {arm: self.subscribe(k.slave_servo_cp(arm), Setpoint) for arm in ARMS}
        self.events = self.subscribe(k.session_event(), SessionEvent, mode="fifo")
        self.measured_pub = {
            arm: self.publisher(k.slave_measured_cp(arm), SlaveState) for arm in ARMS
        }
        self.setpoint_pub = (
            {arm: self.publisher(k.slave_setpoint_cp(arm), Setpoint) for arm in ARMS}
            if p.publish_setpoint_cp
            else {}
        )
        self.fault_pub = self.publisher(k.fault(self.name), FaultEvent, congestion="block")
        self.watchdog = Watchdog(p.watchdog_s)
        self.limiter = FaultLimiter(p.fault_interval_s)
        self._sources = dict.fromkeys(ARMS, "hold")
        # no publisher thread in simulated time: every state belongs to its tick
        self._publisher = self.publish_thread() if p.publish_thread and self.sim is None else None
        self.trigger = (
            InputTrigger(list(self.servo.values()), live_s=2.0 / p.rate_hz)
            if p.step_on_setpoint
            else None
        )
        self._set_state("ENABLED", "ready")
        self.log.info(
            "slave at %.0f Hz%s, watchdog %s, publishing every %d tick(s)%s, tips right %s left %s",
            p.rate_hz,
            " (steps on fresh setpoints)" if p.step_on_setpoint else "",
            f"{p.watchdog_s * 1e3:.0f} ms" if p.watchdog_s > 0 else "off",
            p.publish_every,
            " from a publisher thread" if p.publish_thread else "",
            list(p.initial_right_tip),
            list(p.initial_left_tip),
        )

    def run(self) -> None:
        """Step the physics at ``rate_hz`` (or on fresh setpoints) until stopped."""
        p = self.params
        loop = p.make_loop(self.name)
        for n, _tick in enumerate(self.loop_ticks(loop, self.trigger)):
            self._handle_events()
            self._apply_setpoints()
            self._check_watchdog(self.now_ns() / 1e9)
            state = self.core.step()
            self._report_faults(state, self.now_ns() / 1e9)
            if n % p.publish_every == 0:
                self._publish(state)

    def teardown(self) -> None:
        """Close the physics client."""
        core = getattr(self, "core", None)
        if core is not None:
            core.close()

    # ------------------------------------------------------------------ tick parts

    def _handle_events(self) -> None:
        for event in self.events.drain():
            if event.event == "reset":
                self._reset(event)

    def _reset(self, event: SessionEvent) -> None:
        self.count("resets")
        for inbox in self.servo.values():
            inbox.take()  # drop what arrived before the reset
        self.watchdog.disarm()
        self.limiter.reset()
        was = self.operating_state
        if was == "FAULT":
            self.log.info("reset: FAULT -> ENABLED (%s)", event.detail or "no detail")
            self._set_state("ENABLED", f"reset: {event.detail}" if event.detail else "reset")
        else:
            self.log.info("reset received in %s: nothing to clear", was)

    def _apply_setpoints(self) -> None:
        for arm, inbox in self.servo.items():
            sp = inbox.take()
            if sp is None:
                continue
            if self.operating_state == "FAULT":
                self.count("setpoints_ignored")
                continue
            rx_ns = inbox.last_rx_ns
            self.watchdog.feed(arm, (rx_ns if rx_ns is not None else self.now_ns()) / 1e9)
            self._sources[arm] = sp.source
            if self.core.command(arm, np.asarray(sp.position)) is not None:
                self.count("setpoints_refused")

    def _check_watchdog(self, now_s: float) -> None:
        expired = self.watchdog.expired(now_s)
        if expired is None or self.operating_state == "FAULT":
            return
        arm, silence = expired
        self.core.rest()
        self.watchdog.disarm()
        detail = (
            f"no setpoint on {arm} for {silence * 1e3:.0f} ms (> watchdog_s "
            f"{self.params.watchdog_s * 1e3:.0f} ms): both arms at rest, FAULT until a reset"
        )
        self.log.warning("watchdog: %s", detail)
        self.count("faults.watchdog")
        self.fault_pub.put(FaultEvent(node=self.name, code="watchdog", arm=arm, detail=detail))
        self._sources = dict.fromkeys(ARMS, "hold")
        self._set_state("FAULT", f"watchdog: {arm} silent {silence * 1e3:.0f} ms")

    def _report_faults(self, state: SimState, now_s: float) -> None:
        for fault in state.faults:
            self.count(f"faults.{fault.code}")
            n = self.limiter.offer((fault.code, fault.arm), now_s)
            if n is None:
                continue
            arm = fault.arm if fault.arm in ARMS else None
            detail = (
                fault.detail
                if n == 1
                else f"{fault.detail} ({n} occurrences since the last report)"
            )
            self.log.warning("fault %s (%s): %s", fault.code, fault.arm, detail)
            self.fault_pub.put(FaultEvent(node=self.name, code=fault.code, arm=arm, detail=detail))

    def _publish(self, state: SimState) -> None:
        """Both arms' states (and setpoints), stamped now; sent by the publisher thread."""
        op = self.operating_state
        stamp = self.now_ns()
        for i, arm in enumerate(ARMS):
            self._send(self.measured_pub[arm], partial(_slave_state, state, i, op), stamp)
            if self.setpoint_pub:
                make = partial(_applied_setpoint, state, i, self._sources[arm])
                self._send(self.setpoint_pub[arm], make, stamp)

    def _send(self, pub: Pub, make: Callable[[], Message], stamp_ns: int) -> None:
        if self._publisher is not None:
            self._publisher.offer(pub, make, stamp_ns)
        else:
            pub.put(make(), stamp_ns=stamp_ns)

    def _set_state(self, state: str, detail: str) -> None:
        self.set_operating_state(state, detail)


def _slave_state(state: SimState, i: int, op: str) -> SlaveState:
    """The SlaveState of arm ``ARMS[i]`` in ``state`` (``op``: the operating state)."""
    return SlaveState(
        arm=ARMS[i],
        position=tuple(state.tips[i].tolist()),
        orientation=tuple(state.orientations[i].tolist()),
        joint_positions=tuple(state.joints[i].tolist()),
        joint_velocities=tuple(state.joint_velocities[i].tolist()),
        setpoint_position=tuple(state.target_tips[i].tolist()),
        operating_state=op,
    )


def _applied_setpoint(state: SimState, i: int, source: str) -> Setpoint:
    """The setpoint applied to arm ``ARMS[i]`` in ``state``."""
    return Setpoint(arm=ARMS[i], position=tuple(state.target_tips[i].tolist()), source=source)
