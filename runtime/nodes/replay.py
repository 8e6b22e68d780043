"""The replay node (kind ``replay``): recorded sessions published again, with their timing.

The pure parts are :mod:`runtime.recording.timeline` (what to publish where: files, key
filter, remapping, damaged input) and :mod:`runtime.recording.player` (when: rate, loop,
pause, single step, segment gates); :mod:`runtime.control.easein` plans the ease-in. This
module is the messaging shell, also run in-process by ``lfd replay`` (:mod:`runtime.cli.replay`).

Publishing
----------
Every recorded payload goes out as recorded (the same bytes, its own ``seq`` and
``stamp_ns``) on its key under this node's prefix (``{prefix}/{rest}``, see the timeline's
remapping), reliably and with Zenoh's congestion control *block*: a replay never drops a
recorded message (a congested link delays it instead; the live master drops a late pose,
the replay has nothing fresher to send). ``rate = 0`` publishes as fast as the receivers
take them, batched; at any other rate each message is sent at once (``express``) at its
recorded time divided by the rate.

Before the first message the node waits (``wait_subscribers_s``, 2 s) until some replayed
key has a subscriber (Zenoh's matching status), so that nothing is sent into the void while
the receivers are still connecting.

Ease-in (safe into a live system)
---------------------------------
When the replayed keys drive a slave (``master/{arm}/measured_cp`` poses or
``slave/{arm}/servo_cp`` setpoints), each segment (file) starts with an ease-in: the node
reads the slave's measured tips (``{prefix}/slave/{arm}/measured_cp``), plans a motion to the
segment's first recorded pose with the ``placement`` (``scene``: collision-free routes of the
master emulator; ``straight``: straight lines) within the ease limits (below the
interpolator's), publishes it at ``ease_rate_hz`` on the driving keys (fresh messages of the
recorded kind), holds the goal until every measured tip is within ``settle_tolerance`` of it
(``settle_timeout_s``: a warning, and the replay goes on), and only then starts the recorded
timing. Without a measured state within ``measured_timeout_s`` the ease-in is skipped with a
warning (no slave listening). ``--paused``/pausing does not stop an ease-in: the arms are
placed, then the playback waits.

Control
-------
:class:`~runtime.bus.messages.ReplayControl` on ``{prefix}/replay/{node}`` (FIFO, every
command counts): ``pause``, ``resume``, ``toggle``, ``step`` (``count`` messages, then
paused), ``stop``. :meth:`ReplayNode.command` does the same from the process itself (the
keyboard of ``lfd replay``). While paused the node's operating state is ``PAUSED``; no pose is
sent then, so an interpolator following the replay stops the arms within its limits
(``stale_input``) and resumes from there.

Stats: counters ``replay.sent``, ``replay.loops``, ``replay.ease_ins``, ``replay.commands``;
gauges ``replay.position_s``, ``replay.duration_s``, ``replay.paused``. The node stops by
itself after the last message (exit 0, which the launcher takes as *finished*) unless
``loop``.
"""

from __future__ import annotations

import queue
import time
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar

import msgspec
import numpy as np
from msgspec import Meta

from runtime.bus.messages import (
    ARMS,
    MasterPose,
    Message,
    MessageError,
    ReplayControl,
    Setpoint,
    SlaveState,
)
from runtime.bus.node import Inbox, Node, Pub
from runtime.control.easein import available_placements, get_placement
from runtime.control.interpolation import Limits
from runtime.recording.player import Player
from runtime.recording.timeline import Clock, Segment, Timeline, load_timeline, parse_remap

__all__ = ["DriveTarget", "ReplayNode", "ReplayParams", "drive_targets"]

LINGER_S = 0.3
"""After the last message the session stays open this long, so that the tail is delivered."""


def _f(description: str, **bounds: float) -> Meta:
    return Meta(description=description, **bounds)


class ReplayParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of :class:`ReplayNode` (validated before anything starts)."""

    sessions: Annotated[list[str], _f("MCAP files or folders of them, played in order")] = (
        msgspec.field(default_factory=list)
    )
    rate: Annotated[float, _f("speed; 0 = as fast as taken", ge=0.0, le=1000.0)] = 1.0
    loop: Annotated[bool, _f("start again after the last message")] = False
    clock: Annotated[Clock, _f("recorded time kept: 'log' (recorder) or 'publish' (stamps)")] = (
        "log"
    )
    start_s: Annotated[float, _f("skip what comes before (s into the replay)", ge=0.0)] | None = (
        None
    )
    end_s: Annotated[float, _f("stop after this time (s into the replay)", ge=0.0)] | None = None
    keys: Annotated[list[str], _f("key expressions to replay (empty: all)")] = msgspec.field(
        default_factory=list
    )
    remap: Annotated[list[str], _f("FROM=TO key remapping (after the prefix)")] = msgspec.field(
        default_factory=list
    )
    paused: Annotated[bool, _f("start paused (after the ease-in)")] = False
    ease_in: Annotated[bool, _f("move the slave to the first pose before the timing")] = True
    placement: Annotated[str, _f("ease-in path planner (lfd.placements)")] = "scene"
    ease_max_velocity: Annotated[float, _f("ease-in tip speed limit (m/s)", ge=1e-6)] = 0.1
    ease_max_acceleration: Annotated[
        float, _f("ease-in tip acceleration limit (m/s^2)", ge=1e-6)
    ] = 1.0
    ease_max_jerk: Annotated[float, _f("ease-in tip jerk limit (m/s^3)", ge=1e-6)] = 20.0
    ease_rate_hz: Annotated[float, _f("ease-in pose rate (Hz)", ge=10.0, le=2000.0)] = 200.0
    settle_tolerance: Annotated[float, _f("measured tips this close to the start (m)", ge=1e-6)] = (
        0.0005
    )
    settle_timeout_s: Annotated[float, _f("longest wait for the tips to settle (s)", ge=0.0)] = 5.0
    measured_timeout_s: Annotated[float, _f("wait this long for a measured state (s)", ge=0.0)] = (
        2.0
    )
    wait_subscribers_s: Annotated[
        float, _f("wait this long for a subscriber before the first message", ge=0.0)
    ] = 2.0

    def __post_init__(self) -> None:
        if not self.sessions:
            raise ValueError("sessions: expected at least one MCAP file or folder")
        for rule in self.remap:
            parse_remap(rule)
        if self.start_s is not None and self.end_s is not None and self.end_s < self.start_s:
            raise ValueError(f"end_s ({self.end_s}) is before start_s ({self.start_s})")
        if self.placement not in available_placements():
            raise ValueError(
                f"placement: {self.placement!r} is not one of {available_placements()}"
            )

    def ease_limits(self) -> Limits:
        """The ease-in limits."""
        return Limits(self.ease_max_velocity, self.ease_max_acceleration, self.ease_max_jerk)


@dataclass(frozen=True)
class DriveTarget:
    """The first recorded pose on a key that drives a slave arm in one segment."""

    key: str
    arm: str
    msg_type: type[Message]
    position: np.ndarray


def drive_targets(timeline: Timeline, segment: Segment, keys: Any) -> list[DriveTarget]:
    """The first recorded pose of each driving key (master poses, servo setpoints) of a
    segment, under the output keys' prefix (``keys`` is a :class:`runtime.bus.keys.Keys`)."""
    found: dict[str, DriveTarget] = {}
    for msg in timeline.messages[segment.first : segment.stop]:
        if msg.out_key in found:
            continue
        kind = _driving_type(msg.out_key, keys)
        if kind is None:
            continue
        try:
            decoded = keys.decode(msg.out_key, msg.payload, kind)
        except MessageError:
            continue
        found[msg.out_key] = DriveTarget(
            msg.out_key, decoded.arm, kind, np.asarray(decoded.position, dtype=float)
        )
    return list(found.values())


def _driving_type(key: str, keys: Any) -> type[Message] | None:
    kind = keys.message_type(key)
    if kind is MasterPose:
        return MasterPose
    if kind is Setpoint and key.endswith("/servo_cp"):
        return Setpoint
    return None


class ReplayNode(Node):
    """Publish recorded sessions again with their timing (see the module docstring)."""

    kind: ClassVar[str] = "replay"
    clock_role: ClassVar[str] = "participant"
    Params: ClassVar[type] = ReplayParams
    params: ReplayParams
    preloaded: Timeline | None = None
    """A timeline already read by the caller (``lfd replay``); None: read it in setup."""

    def load(self) -> Timeline:
        """Read the sessions into a timeline under this node's prefix (RecordingError)."""
        p = self.params
        return load_timeline(
            p.sessions,
            keys=p.keys or None,
            start_s=p.start_s,
            end_s=p.end_s,
            remaps=[parse_remap(r) for r in p.remap],
            prefix=self.keys.prefix,
            clock=p.clock,
        )

    def setup(self) -> None:
        """Read the sessions, declare a publisher per replayed key and the subscriptions."""
        p = self.params
        self.timeline = self.preloaded if self.preloaded is not None else self.load()
        for warning in self.timeline.warnings:
            self.log.warning("%s", warning)
        self.targets = {
            i: drive_targets(self.timeline, seg, self.keys)
            for i, seg in enumerate(self.timeline.segments)
        }
        gate = p.ease_in and any(self.targets.values())
        self.player = Player(
            self.timeline, rate=p.rate, loop=p.loop, paused=p.paused, gate_segments=gate
        )
        fast = p.rate == 0.0
        self.raw_pubs: dict[str, Pub[Any]] = {}
        for key in dict.fromkeys(m.out_key for m in self.timeline.messages):
            self.raw_pubs[key] = self.publisher(key, None, express=not fast, congestion="block")
        self.ease_pubs: dict[str, Pub[Any]] = {}
        for target in (t for ts in self.targets.values() for t in ts):
            if target.key not in self.ease_pubs:
                self.ease_pubs[target.key] = self.publisher(target.key, target.msg_type)
        self.measured: dict[str, Inbox[SlaveState]] = {}
        if gate:
            self.measured = {
                arm: self.subscribe(self.keys.slave_measured_cp(arm), SlaveState) for arm in ARMS
            }
        self.control = self.subscribe(self.keys.replay_control(self.name), ReplayControl, "fifo")
        self._local: queue.SimpleQueue[ReplayControl] = queue.SimpleQueue()
        self._placement = get_placement(p.placement)
        self.ease_ins = 0
        self.operating_state = "PAUSED" if p.paused else "ENABLED"
        self.log.info(
            "replaying %d message(s) of %d file(s), %.2f s at rate %g%s%s",
            len(self.timeline.messages), len(self.timeline.segments), self.timeline.duration_s,
            p.rate, ", loop" if p.loop else "", ", ease-in " + p.placement if gate else "",
        )  # fmt: skip

    # ------------------------------------------------------------------ commands

    def command(self, command: str, count: int = 1) -> None:
        """Queue a command from this process (thread-safe): the keyboard of ``lfd replay``."""
        self._local.put(ReplayControl(command=command, count=count))

    def _commands(self) -> list[ReplayControl]:
        out = self.control.drain()
        while True:
            try:
                out.append(self._local.get_nowait())
            except queue.Empty:
                return out

    def _apply(self, cmd: ReplayControl, now_ns: int) -> None:
        self.count("replay.commands")
        self.log.info("command %s%s", cmd.command, f" {cmd.count}" if cmd.command == "step" else "")
        if cmd.command == "pause":
            self.player.pause(now_ns)
        elif cmd.command == "resume":
            self.player.resume(now_ns)
        elif cmd.command == "toggle":
            self.player.toggle(now_ns)
        elif cmd.command == "step":
            for _ in range(cmd.count):
                msg = self.player.step(now_ns)
                if msg is None:
                    break
                self.raw_pubs[msg.out_key].put_bytes(msg.payload)
        elif cmd.command == "stop":
            self.request_stop("stop command")
        self.operating_state = "PAUSED" if self.player.paused else "ENABLED"

    # ------------------------------------------------------------------ run

    def run(self) -> None:
        """Publish until the end of the timeline (or forever with ``loop``), then linger."""
        player = self.player
        self._wait_subscribers(self.params.wait_subscribers_s)
        while not self.stopping.is_set():
            now = self.now_ns()
            for cmd in self._commands():
                self._apply(cmd, now)
            if self.stopping.is_set():
                break
            gate = player.gate
            if gate is not None:
                self._ease_in(gate)
                player.open_gate(self.now_ns())
                continue
            for msg in player.due(now):
                self.raw_pubs[msg.out_key].put_bytes(msg.payload)
            if player.done:
                self.log.info("replay done: %d message(s) sent", player.sent)
                self.sleep(LINGER_S)
                self.request_stop("replay done")
                break
            self._sleep(player.wait_s(self.now_ns()))

    def _wait_subscribers(self, timeout_s: float) -> None:
        """Wait until some replayed key has a subscriber (Zenoh's matching status), so that
        the first messages are not sent before the receivers are connected."""
        deadline = time.monotonic() + timeout_s
        pubs = list(self.raw_pubs.values())
        while not self.stopping.is_set() and time.monotonic() < deadline:
            if any(pub.matched() for pub in pubs):
                return
            self.stopping.wait(0.01)
        if pubs and timeout_s > 0 and not self.stopping.is_set():
            self.log.warning("no subscriber of the replayed keys after %.1f s", timeout_s)

    def _sleep(self, wait_s: float | None) -> None:
        if self.sim is not None:  # simulated time: to the next message, tick by tick
            self.sleep(0.01 if wait_s is None else wait_s)
            return
        if wait_s is None:  # paused or at a gate: poll for commands
            self.stopping.wait(0.01)
            return
        if wait_s > 0.002:
            time.sleep(min(wait_s - 0.001, 0.02))
        elif wait_s > 0:
            time.sleep(wait_s)

    # ------------------------------------------------------------------ ease-in

    def _ease_in(self, segment: Segment) -> None:
        """Move the driven arms to the segment's first recorded pose, then let it play."""
        p = self.params
        targets = self.targets[self.timeline.segments.index(segment)]
        if not targets:
            return
        goal = {t.arm: t.position for t in targets}
        start = self._wait_measured(set(goal), p.measured_timeout_s)
        missing = sorted(set(goal) - set(start))
        if missing:
            self.log.warning(
                "no measured state of the %s arm on %s within %.1f s: no ease-in for it",
                ", ".join(missing), self.keys.slave_measured_cp(missing[0]), p.measured_timeout_s,
            )  # fmt: skip
            targets = [t for t in targets if t.arm not in missing]
            goal = {arm: g for arm, g in goal.items() if arm not in missing}
            if not goal:
                return
        path = self._placement(start, goal, p.ease_limits())
        self.log.info(
            "ease-in of %s to the first recorded pose of %s: %.2f s, route %s",
            ", ".join(goal), segment.path.name, path.duration, path.route,
        )  # fmt: skip
        period = 1.0 / p.ease_rate_hz
        t0 = self.now_ns()
        while not self.stopping.is_set():
            t = (self.now_ns() - t0) / 1e9
            tips = path.sample(min(t, path.duration))
            self._put_ease(targets, tips)
            if t >= path.duration:
                break
            self.sleep(period - ((self.now_ns() - t0) / 1e9 - t) % period)
        self._settle(targets, goal, period)
        self.ease_ins += 1

    def _settle(
        self, targets: list[DriveTarget], goal: dict[str, np.ndarray], period: float
    ) -> None:
        p = self.params
        t0_ns = self.now_ns()
        while not self.stopping.is_set():
            self._put_ease(targets, goal)
            errors = {}
            for arm, g in goal.items():
                inbox = self.measured[arm]
                m = inbox.latest
                fresh = m is not None and (inbox.last_rx_ns or 0) > t0_ns
                errors[arm] = float(np.linalg.norm(np.asarray(m.position) - g)) if fresh else np.inf
            worst = max(errors.values())
            if worst <= p.settle_tolerance:
                return
            if (self.now_ns() - t0_ns) / 1e9 > p.settle_timeout_s:
                self.log.warning(
                    "the measured tips are not within %.2g m of the first pose after %.1f s "
                    "(largest error %.3g m): replaying anyway",
                    p.settle_tolerance, p.settle_timeout_s, worst,
                )  # fmt: skip
                return
            self.sleep(period)

    def _put_ease(self, targets: list[DriveTarget], tips: dict[str, np.ndarray]) -> None:
        for target in targets:
            position = tuple(float(x) for x in tips[target.arm])
            self.ease_pubs[target.key].put(target.msg_type(arm=target.arm, position=position))

    def _wait_measured(self, arms: set[str], timeout_s: float) -> dict[str, np.ndarray]:
        """The measured tips of every arm known after waiting for ``arms`` (at most timeout)."""
        deadline = self.now_ns() + int(timeout_s * 1e9)
        while not self.stopping.is_set():
            known = {a: m.latest for a, m in self.measured.items() if m.latest is not None}
            if arms <= set(known) or self.now_ns() >= deadline:
                return {a: np.asarray(m.position, dtype=float) for a, m in known.items()}
            self.sleep(0.01)
        return {}

    # ------------------------------------------------------------------ stats

    def counters(self) -> dict[str, int]:
        """The base's counters plus the replay's."""
        out = super().counters()
        if hasattr(self, "player"):
            out["replay.sent"] = self.player.sent
            out["replay.loops"] = self.player.loops
            out["replay.ease_ins"] = self.ease_ins
        return out

    def gauges(self) -> dict[str, float]:
        """Playback time, length and pause state."""
        if not hasattr(self, "player"):
            return {}
        prog = self.player.progress(self.now_ns())
        return {
            "replay.position_s": prog.position_s,
            "replay.duration_s": prog.duration_s,
            "replay.paused": float(self.player.paused),
        }
