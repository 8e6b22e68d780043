"""The master-input emulator node (kind ``master``): the emulated surgeon on the bus.

It plays a session of ``n_demos`` demonstrations of ``task`` (:mod:`sim.tasks`) in real time
and publishes both hands as :class:`~runtime.bus.messages.MasterPose` on
``{prefix}/master/{arm}/measured_cp`` at ``rate_hz`` (200 Hz), for the interpolator to track.
The sequencing is the pure :class:`sim.emulator.Sequencer`; this module only runs it at a
fixed rate and does the I/O.

Per demonstration (see :mod:`sim.emulator` for the details):

1. both tips move smoothly (minimum jerk, collision-checked route) to the script's start;
2. the node holds the start until the slave's measured tips (``{prefix}/slave/{arm}/
   measured_cp``) are both within ``placement_tolerance``; after ``placement_timeout_s`` it
   publishes a ``placement_timeout`` FaultEvent and fails (exit code 1);
3. SessionEvent ``demo_start`` (``task``, ``demo_index``, ``initial_condition``, ``detail`` =
   JSON of the script facts: ``duration_s``, ``played_s``, ``speed``, ``seed``, ``arms``
   learned, ``right_start``, ``left_start``), published before the first pose of the demo;
4. the script in real time: pose at tick time t is ``script.sample(speed * t)``;
5. SessionEvent ``demo_end`` after the last pose, then ``pause_s`` of hold.

The session opens with ``session_start`` after ``start_delay_s`` (time for the recorder to
subscribe) and closes with ``session_end``; the node then stops itself and exits 0, which the
launcher treats as *finished*: it stops the other nodes and exits 0. If the slave reports
FAULT (its watchdog tripped on a stalled machine, a collision...), the running demonstration
is closed with ``demo_abort`` (the recorder keeps that file, marked aborted), a ``reset``
SessionEvent is sent and, once the slave is ENABLED again, the same demonstration is placed
and played again: ``fault_retries`` times per session. After that the session is closed
with ``session_end`` (detail ``aborted: ...``), a FaultEvent is published and the node
exits 1.
Stopped by a signal mid-session, it publishes ``demo_abort``/``session_end`` the same way.

Motion scaling: the surgeon's hand moves in console coordinates, ``h = to_console(target)``,
and the published pose is ``to_slave(h) = slave_origin + scale (h - console_origin)``, in the
slave frame (:class:`sim.emulator.ConsoleMapping`); subscribers never see the scale.

With ``wait_for_slave = false`` the node needs no slave: placement starts from the nominal
tips and does not wait for the measured state (to record master poses alone).
"""

from __future__ import annotations

import json
from typing import Annotated, Any, ClassVar, Literal

import msgspec
import numpy as np
from msgspec import Meta

from runtime.bus.messages import ARMS, FaultEvent, MasterPose, SessionEvent, SlaveState
from runtime.bus.node import Node
from runtime.control.loop import LoopParams
from sim.emulator import (
    ConsoleMapping,
    Event,
    Measured,
    Output,
    Sequencer,
    SequencerConfig,
    demo_schedule,
    make_variability,
)
from sim.tasks import TASKS, check_task

__all__ = ["MasterNode", "MasterParams", "SessionError"]

_OPENING_EVENTS = ("session_start", "demo_start")
"""Published before the poses of their tick (the demo's first pose belongs to the demo)."""


class SessionError(RuntimeError):
    """The session could not go on (placement timeout, slave fault, no slave)."""


class MasterParams(LoopParams, frozen=True):
    """Parameters of :class:`MasterNode` (validated before anything starts)."""

    task: Annotated[Literal[TASKS], Meta(description="task to demonstrate")] = "touch_and_return"
    n_demos: Annotated[int, Meta(ge=1, description="demonstrations in the session")] = 9
    only: Annotated[
        list[int] | None,
        Meta(description="play only these demonstrations of the schedule (0-based; lfd record "
             "records the incomplete ones again this way); default all"),
    ] = None  # fmt: skip
    seed: Annotated[int, Meta(ge=0, description="seed of the initial conditions and scripts")] = 0
    rate_hz: Annotated[float, Meta(ge=1.0, le=2000.0, description="pose publication rate (Hz)")] = (
        200.0
    )
    scale: Annotated[
        float, Meta(ge=0.001, le=1000.0, description="slave motion per unit of hand motion")
    ] = 1.0
    console_origin: Annotated[
        tuple[float, float, float], Meta(description="hand position mapped to slave_origin (m)")
    ] = (0.0, 0.0, 0.0)
    slave_origin: Annotated[
        tuple[float, float, float], Meta(description="slave tip mapped to console_origin (m)")
    ] = (0.0, 0.0, 0.0)
    speed: Annotated[
        float, Meta(ge=0.1, le=20.0, description="script time per second (shortens tests)")
    ] = 1.0
    placement_s: Annotated[
        float, Meta(ge=0.01, description="shortest duration of a placement leg (s)")
    ] = 1.0
    placement_speed: Annotated[
        float, Meta(ge=0.001, description="peak tip speed while placing (m/s)")
    ] = 0.1
    placement_tolerance: Annotated[
        float, Meta(ge=1e-6, description="measured tips within this of the start (m)")
    ] = 0.001
    placement_timeout_s: Annotated[
        float, Meta(ge=0.0, description="wait for the slave at the start (s)")
    ] = 5.0
    fault_retries: Annotated[
        int,
        Meta(
            ge=0,
            description="slave FAULTs survived per session: abort the demo, reset, play it again",
        ),
    ] = 2
    placement_clearance: Annotated[
        float, Meta(ge=0.0, description="shaft clearance kept while placing (m)")
    ] = 0.002
    pause_s: Annotated[float, Meta(ge=0.0, description="hold between demos (s)")] = 1.0
    start_delay_s: Annotated[float, Meta(ge=0.0, description="hold before session_start (s)")] = 0.5
    wait_for_slave: Annotated[
        bool, Meta(description="start from and wait for the slave's measured tips")
    ] = True
    slave_stale_s: Annotated[
        float, Meta(ge=0.001, description="older measured states are ignored (s)")
    ] = 0.5
    variability: Annotated[
        dict[str, Any],
        Meta(description="sim.tasks.Variability knobs to change, e.g. {tremor_amplitude = 0}"),
    ] = msgspec.field(default_factory=dict)

    def __post_init__(self) -> None:
        check_task(self.task)
        make_variability(self.variability)
        if self.only is not None:
            bad = [i for i in self.only if not 0 <= i < self.n_demos]
            if not self.only or bad:
                raise ValueError(
                    f"only: expected demonstration indexes in [0, {self.n_demos}), got {self.only}"
                )


class MasterNode(Node):
    """Publishes the emulated surgeon's hands and the session events."""

    kind: ClassVar[str] = "master"
    clock_role: ClassVar[str] = "participant"
    Params: ClassVar[type] = MasterParams
    params: MasterParams

    def setup(self) -> None:
        """Build the session schedule; declare the pose/event/fault publishers and inboxes."""
        p, k = self.params, self.keys
        plans = demo_schedule(p.task, p.n_demos, p.seed, make_variability(p.variability))
        self.plans = plans if p.only is None else [plans[i] for i in sorted(set(p.only))]
        self.mapping = ConsoleMapping(p.scale, p.console_origin, p.slave_origin)
        config = SequencerConfig(
            placement_s=p.placement_s,
            placement_speed=p.placement_speed,
            placement_tolerance=p.placement_tolerance,
            placement_timeout_s=p.placement_timeout_s,
            placement_clearance=p.placement_clearance,
            pause_s=p.pause_s,
            start_delay_s=p.start_delay_s,
            speed=p.speed,
            wait_for_slave=p.wait_for_slave,
            fault_retries=p.fault_retries,
        )
        detail = {
            "seed": p.seed,
            "speed": p.speed,
            "scale": p.scale,
            "rate_hz": p.rate_hz,
            "variability": p.variability,
        }
        self.sequencer = Sequencer(p.task, self.plans, config, detail)
        self.pose_pub = {arm: self.publisher(k.master_measured_cp(arm), MasterPose) for arm in ARMS}
        self.event_pub = self.publisher(k.session_event(), SessionEvent, congestion="block")
        self.fault_pub = self.publisher(k.fault(self.name), FaultEvent, congestion="block")
        self.slave_in = {arm: self.subscribe(k.slave_measured_cp(arm), SlaveState) for arm in ARMS}
        self._phase = self.sequencer.phase
        self._demo_t0 = 0.0
        total = sum(plan.script.duration for plan in self.plans) / p.speed
        self.log.info(
            "session: %d demo(s) of %s, seed %d, %.1f s of scripts at speed %g, %g Hz, scale %g",
            len(self.plans), p.task, p.seed, total, p.speed, p.rate_hz, p.scale,
        )  # fmt: skip

    def run(self) -> None:
        """Run the sequencer at ``rate_hz`` until the session ends (then stop the node)."""
        loop = self.params.make_loop(self.name)
        t0 = self.now_ns()
        for _tick in self.loop_ticks(loop):
            out = self.sequencer.update((self.now_ns() - t0) / 1e9, self._measured())
            self._step(out)
            if out.fault is not None:
                raise SessionError(f"{out.fault.code}: {out.fault.detail}")
            if out.done:
                self.request_stop("session complete")

    def teardown(self) -> None:
        """Close an interrupted session (``demo_abort``, ``session_end``) for the recorder."""
        sequencer = getattr(self, "sequencer", None)
        if sequencer is None:
            return
        events = sequencer.abort(f"master stopped ({self.stop_reason or 'error'})")
        for event in events:
            self._publish_event(event)

    # ------------------------------------------------------------------ helpers

    def _measured(self) -> Measured | None:
        right, left = self.slave_in["right"], self.slave_in["left"]
        states = (right.latest, left.latest)
        if states[0] is None or states[1] is None:
            return None
        stale = self.params.slave_stale_s
        if any((inbox.age_s() or 0.0) > stale for inbox in (right, left)):
            return None
        return Measured(
            np.asarray(states[0].position),
            np.asarray(states[1].position),
            fault=any(s.operating_state == "FAULT" for s in states),
        )

    def _step(self, out: Output) -> None:
        for event in out.events:
            if event.event in _OPENING_EVENTS:
                self._publish_event(event)
        if out.targets is not None:
            for arm, target in zip(ARMS, out.targets, strict=True):
                hand = self.mapping.to_console(target)  # the surgeon's hand on the console
                position = self.mapping.to_slave(hand)  # what the console driver publishes
                self.pose_pub[arm].put(
                    MasterPose(arm=arm, position=tuple(float(x) for x in position))
                )
        for event in out.events:
            if event.event not in _OPENING_EVENTS:
                self._publish_event(event)
        if out.fault is not None:
            self.log.error("session failed: %s: %s", out.fault.code, out.fault.detail)
            self.fault_pub.put(
                FaultEvent(
                    node=self.name, code=out.fault.code, severity="fatal", detail=out.fault.detail
                )
            )
        if out.phase != self._phase:
            self._log_phase(out.phase)
            self._phase = out.phase

    def _publish_event(self, event: Event) -> None:
        self.event_pub.put(
            SessionEvent(
                event=event.event,
                task=event.task,
                demo_index=event.demo_index,
                initial_condition=event.initial_condition,
                detail=event.detail,
            )
        )
        n = self.params.n_demos
        if event.event == "demo_start":
            facts = json.loads(event.detail)
            self._demo_t0 = self.now_ns() / 1e9
            self.log.info(
                "demo %d/%d started: ic %s m, duration %.2f s (played %.2f s at speed %g)",
                event.demo_index + 1, n, np.round(event.initial_condition, 4).tolist(),
                facts["duration_s"], facts["played_s"], facts["speed"],
            )  # fmt: skip
        elif event.event == "demo_end":
            self.log.info(
                "demo %d/%d done in %.2f s",
                event.demo_index + 1,
                n,
                self.now_ns() / 1e9 - self._demo_t0,
            )
        elif event.event == "demo_abort":
            self.log.warning("demo %d/%d aborted: %s", event.demo_index + 1, n, event.detail)
        else:
            self.log.info("%s %s", event.event, event.detail)

    def _log_phase(self, phase: str) -> None:
        placement = self.sequencer.placement
        if phase == "place" and placement is not None:
            self.log.info(
                "demo %d/%d: placing (route %s, %.2f s, shaft clearance %.1f mm)",
                self.sequencer.demo + 1, len(self.plans), placement.route, placement.duration,
                1e3 * placement.min_clearance,
            )  # fmt: skip
        elif phase == "settle":
            self.log.debug("waiting for the slave at the start")
