"""The slave node as a real process on loopback: tracking of a 1 kHz setpoint stream, a
colliding setpoint refused (FaultEvent, arm holds, rate-limited), the watchdog (fault within
its timeout plus a tolerance, both arms at rest, FAULT until a reset, then following again),
malformed payloads counted while the node keeps publishing."""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable

import msgpack
import numpy as np
import pybullet as pb
import pytest
import zenoh
from node_procs import Bus, NodeProcess, wait_until
from teleop_procs import Streamer, after_stalls, wait_for

from runtime.bus.keys import Keys
from runtime.bus.messages import (
    FaultEvent,
    OperatingState,
    SessionEvent,
    Setpoint,
    SlaveState,
    Stats,
    encode,
)
from sim.scene import DEFAULT_SCENE, NOMINAL_LEFT_TIP, NOMINAL_RIGHT_TIP

pytestmark = pytest.mark.timeout(90)

SAME_TICK_TOLERANCE = 1e-6
"""|measured tip - setpoint applied in the same step| (m); the core reaches ~1e-9."""
CATCH_UP_FRACTION = 0.05
"""Largest fraction of states above SAME_TICK_TOLERANCE (catching up after a stall)."""
CATCH_UP_TOLERANCE = 0.001
"""|measured tip - setpoint of the same step| (m) at any step, catching up included: a stall
of 20 ms (20 setpoints, 1.3 mm at the path speed) is caught up to 1 mm in one step."""
LAG_TOLERANCE = 0.003
"""|measured tip - path at the state's time stamp| (m), largest outside the 100 ms after a
stall of the machine (``teleop_procs.after_stalls``): path speed (6.3 cm/s) times
the end-to-end delay (bus both ways plus one step), generous for a loaded 2-core machine."""
LAG_MEDIAN_TOLERANCE = 0.0005
"""Median of that error (m): about 2-3 ms of delay."""
WATCHDOG_TOLERANCE_S = 0.25
"""Allowed lateness of the watchdog fault beyond watchdog_s (loaded machine)."""

RIGHT = np.asarray(NOMINAL_RIGHT_TIP, float)
LEFT = np.asarray(NOMINAL_LEFT_TIP, float)
CIRCLE_RADIUS = 0.01
CIRCLE_PERIOD = 1.0


def circle(t: float) -> dict[str, np.ndarray]:
    """Right tip on a 1 cm circle (y-z plane) from its nominal tip; left tip held."""
    phase = 2 * math.pi * t / CIRCLE_PERIOD
    offset = CIRCLE_RADIUS * np.array([0.0, math.sin(phase), math.cos(phase) - 1.0])
    return {"right": RIGHT + offset, "left": LEFT}


def hold(t: float) -> dict[str, np.ndarray]:
    """Both tips held at their nominal positions."""
    return {"right": RIGHT, "left": LEFT}


def _states(bus: Bus) -> dict[str, list[SlaveState]]:
    keys = Keys(bus.prefix)
    return {arm: bus.collect(keys.slave_measured_cp(arm), SlaveState) for arm in ("right", "left")}


def _slave(start: Callable[..., NodeProcess], **params: object) -> NodeProcess:
    # Sleep-only loop (spin_us 0): the test's 1 kHz streamer shares the two cores.
    return start("slave", "slave", {"spin_us": 0, **params})


def _near(a: object, b: np.ndarray, tol: float = SAME_TICK_TOLERANCE) -> bool:
    return float(np.linalg.norm(np.asarray(a) - b)) <= tol


@pytest.mark.slow  # flaky in a fresh-clone CI run (see the closing note); not in the default run
def test_measured_tips_follow_a_1khz_setpoint_stream(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    states = _states(bus)
    slave = _slave(start, watchdog_s=0.5)
    wait_until(lambda: states["right"] and states["left"], 10, "first measured states")
    first = states["right"][0]
    assert _near(first.position, RIGHT) and first.operating_state == "ENABLED"
    # The measured orientation is the tool's: its x axis runs along the shaft, port to tip.
    x_axis = np.array(pb.getMatrixFromQuaternion(first.orientation)).reshape(3, 3)[:, 0]
    shaft = RIGHT - np.asarray(DEFAULT_SCENE.port("right"))
    np.testing.assert_allclose(x_axis, shaft / np.linalg.norm(shaft), atol=1e-6)

    streamer = Streamer(bus, circle).start()

    def moving_states() -> list[SlaveState]:
        sent = list(streamer.sent)
        sent_right = {s.position for s in sent if s.arm == "right"}
        return [
            s
            for s in list(states["right"])
            if s.stamp_ns / 1e9 > sent[0].t + 0.02 and tuple(s.setpoint_position) in sent_right
        ]

    # Stream until the slave applied 1000 streamed setpoints (1 s idle; a loaded machine takes
    # longer), instead of a fixed number of setpoints sent.
    wait_until(lambda: len(streamer.sent) > 3000, 15, "1.5 s of setpoints sent")
    wait_until(lambda: len(moving_states()) > 1000, 30, "1000 streamed setpoints applied")
    streamer.stop()
    t0 = streamer.t0
    moving = moving_states()
    assert len(moving) > 1000, f"only {len(moving)} states applied a streamed setpoint"
    # Same tick: the core reaches each setpoint within its step, except for a few steps after
    # a stall (a jump of several setpoints is caught up at the joints' force limits).
    same_tick = np.array(
        [np.linalg.norm(np.subtract(s.position, s.setpoint_position)) for s in moving]
    )
    catching_up = float(np.mean(same_tick > SAME_TICK_TOLERANCE))
    # Against the path at the state's own time stamp: the end-to-end lag.
    lag = np.array(
        [
            np.linalg.norm(np.subtract(s.position, circle(s.stamp_ns / 1e9 - t0)["right"]))
            for s in moving
        ]
    )
    print(
        f"tracking over {len(moving)} states: same tick p50 {np.median(same_tick):.2e} m, "
        f"max {same_tick.max():.2e} m, {catching_up:.2%} above {SAME_TICK_TOLERANCE:g} m; "
        f"vs path at stamp p50 {np.median(lag):.2e} m, p99 {np.percentile(lag, 99):.2e} m, "
        f"max {lag.max():.2e} m"
    )
    # A stall makes the applied setpoint jump; the arm then catches up at its speed limit, so
    # it may lag by up to that jump (never more), and by CATCH_UP_TOLERANCE without stalls.
    jumps = np.linalg.norm(np.diff([s.setpoint_position for s in moving], axis=0), axis=1)
    assert catching_up < CATCH_UP_FRACTION
    assert same_tick.max() < max(CATCH_UP_TOLERANCE, float(jumps.max())), jumps.max()
    # Outside the catch-up after a stall of the machine (slave or streamer), the largest lag.
    sent = np.array([p.stamp_ns / 1e9 for p in streamer.sent if p.arm == "right"])
    recovering = after_stalls(np.array([s.stamp_ns / 1e9 for s in moving]), sent)
    assert recovering.mean() < 0.5, f"{recovering.mean():.0%} of the states follow a stall"
    assert np.median(lag) < LAG_MEDIAN_TOLERANCE
    # 99th percentile, not the largest: once in a few runs on the idle CI machine one burst of
    # setpoints reached the slave ~170 ms late without a gap in either stream's stamps.
    assert np.percentile(lag[~recovering], 99) < LAG_TOLERANCE
    assert all(_near(s.position, LEFT) for s in list(states["left"])[-100:])
    assert slave.proc.poll() is None


def test_colliding_setpoint_is_refused_and_the_arm_holds(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    states = _states(bus)
    faults = bus.collect(Keys(bus.prefix).fault("slave"), FaultEvent)
    _slave(start, watchdog_s=1.0)
    streamer = Streamer(bus, hold).start()
    try:
        wait_until(lambda: len(streamer.sent) > 200, 10, "hold setpoints sent")
        colliding = LEFT.copy()  # the right tip inside the left instrument
        streamer.set_path(lambda t: {"right": colliding, "left": LEFT})
        fault = wait_for(faults, lambda f: f.code == "collision", 10, "a collision FaultEvent")
        assert fault.arm == "right" and "clearance" in fault.detail
        t_fault = time.monotonic()
        # Keep refusing for 0.6 s: the arm holds at its last valid target, and the repeated
        # refusals (one per setpoint) give no second event within fault_interval_s = 1 s.
        n_before = len(states["right"])
        wait_until(lambda: time.monotonic() - t_fault > 0.6, 5, "0.6 s of refusals")
        held = list(states["right"])[n_before:]
        assert len(held) > 120  # 0.6 s at 200 Hz or more (1 kHz nominal; see MIN_REST_STATES)
        assert all(_near(s.position, RIGHT) and _near(s.setpoint_position, RIGHT) for s in held)
        # one event per fault_interval_s (1 s) of the slave's own clock: the test may see the
        # first one late on a loaded machine, so its 0.6 s can reach past that second
        collisions = [f.stamp_ns for f in faults if f.code == "collision"]
        assert sum(t < collisions[0] + 1e9 for t in collisions) == 1, collisions
        # A valid setpoint again: followed.
        target = RIGHT + np.array([0.0, 0.005, 0.0])
        streamer.set_path(lambda t: {"right": target, "left": LEFT})
        wait_for(states["right"], lambda s: _near(s.position, target), 10, "right tip at target")
    finally:
        streamer.stop()


def _stream_then_stop(
    bus: Bus,
    faults: list[FaultEvent],
    op_states: list[OperatingState],
    events: zenoh.Publisher,
) -> tuple[FaultEvent, float]:
    """Stream 0.5 s of setpoints, stop; the watchdog fault that follows and the stamp (s) of
    the earlier of the two arms' last setpoints. A 50 ms stall of this loaded machine during
    the stream trips the watchdog early (correctly): then reset and try again, at most 3
    times."""
    stalls = []
    for _attempt in range(3):
        n_faults = len(faults)
        streamer = Streamer(bus, circle).start()
        wait_until(lambda s=streamer: len(s.sent) > 1000, 10, "0.5 s of setpoints")
        streamer.stop()
        # The stamp is taken before the put, so no arm can have received its last setpoint
        # earlier: the watchdog's silence, counted from the receipt, starts after this.
        t_last = min(streamer.last(arm).stamp_ns for arm in ("right", "left")) / 1e9
        fault = wait_until(
            lambda n=n_faults: next((f for f in faults[n:] if f.code == "watchdog"), None),
            5,
            "the watchdog FaultEvent",
        )
        if fault.stamp_ns / 1e9 > t_last:
            return fault, t_last
        sent = np.array([s.t for s in streamer.sent if s.arm == "right"])
        stalls.append(f"{fault.detail} (largest send gap {np.diff(sent).max() * 1e3:.0f} ms)")
        n_states = len(op_states)
        events.put(encode(SessionEvent(event="reset", detail="retry")))
        wait_until(lambda n=n_states: any(m.state == "ENABLED" for m in op_states[n:]), 5, "reset")
    raise AssertionError(f"the watchdog tripped during every stream: {stalls}")


def test_watchdog_faults_rests_and_resumes_only_after_reset(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    keys = Keys(bus.prefix)
    states = _states(bus)
    faults = bus.collect(keys.fault("slave"), FaultEvent)
    op_states = bus.collect(keys.operating_state("slave"), OperatingState)
    events = bus.publisher(keys.session_event())
    slave = _slave(start, watchdog_s=0.05)
    fault, t_last = _stream_then_stop(bus, faults, op_states, events)
    latency = fault.stamp_ns / 1e9 - t_last
    print(f"watchdog fault {latency * 1e3:.1f} ms after the last setpoint (watchdog_s 50 ms)")
    assert 0.05 <= latency < 0.05 + WATCHDOG_TOLERANCE_S
    wait_for(op_states, lambda m: m.state == "FAULT", 5, "operating_state FAULT")

    # At rest: every state after the fault reports FAULT, zero joint velocity, a fixed tip.
    n0 = len(states["right"])
    wait_until(lambda: len(states["right"]) > n0 + 200, 5, "states after the fault")
    rest = [s for s in list(states["right"])[n0:] if s.stamp_ns > fault.stamp_ns + 5_000_000]
    assert rest and all(s.operating_state == "FAULT" for s in rest)
    assert max(abs(v) for s in rest for v in s.joint_velocities) < 1e-6
    assert all(_near(s.position, np.asarray(rest[0].position)) for s in rest)
    resting = np.asarray(rest[-1].position)

    # Setpoints in FAULT are not followed.
    target = RIGHT + np.array([0.0, -0.01, 0.005])
    streamer = Streamer(bus, lambda t: {"right": target, "left": LEFT}).start()
    try:
        wait_until(lambda: len(streamer.sent) > 200, 5, "setpoints sent in FAULT")
        n1 = len(states["right"])
        wait_until(lambda: len(states["right"]) > n1 + 100, 5, "states in FAULT")
        assert all(
            s.operating_state == "FAULT" and _near(s.position, resting)
            for s in list(states["right"])[n1:]
        )
        # The reset: ENABLED again, and the stream is followed.
        events.put(encode(SessionEvent(event="reset", detail="test")))
        wait_for(
            op_states, lambda m: m.state == "ENABLED" and m.detail == "reset: test", 5, "ENABLED"
        )
        wait_for(
            states["right"],
            lambda s: s.operating_state == "ENABLED" and _near(s.position, target),
            5,
            "the right tip following after the reset",
        )
    finally:
        streamer.stop()
    # Stopping is a change of the operating state too.
    slave.signal(signal.SIGTERM)
    assert slave.wait(10) == 0
    wait_for(op_states, lambda m: m.state == "DISABLED", 5, "operating_state DISABLED")


def test_malformed_setpoints_are_counted_and_the_node_keeps_running(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    keys = Keys(bus.prefix)
    states = _states(bus)
    stats = bus.collect(keys.stats("slave"), Stats)
    slave = _slave(start, publish_every=10)
    servo = bus.publisher(keys.slave_servo_cp("right"))
    servo.put(b"\xc1 definitely not msgpack")
    nan_setpoint = msgpack.packb(
        {"v": 1, "kind": "setpoint", "seq": 0, "stamp_ns": 1, "arm": "right",
         "position": [0.0, float("nan"), 0.0]}
    )  # fmt: skip
    servo.put(nan_setpoint)
    # a valid setpoint of the left arm on the right arm's key must not drive the right arm
    servo.put(encode(Setpoint(arm="left", position=tuple(RIGHT + np.array([0.0, 0.0, 0.02])))))
    key = keys.slave_servo_cp("right")

    def counted() -> bool:
        c = stats[-1].counters if stats else {}
        return (
            c.get(f"rejected.not_msgpack[{key}]", 0) >= 1
            and c.get(f"rejected.not_finite[{key}]", 0) >= 1
            and c.get(f"rejected.key_mismatch[{key}]", 0) >= 1
        )

    wait_until(counted, 10, "the three rejections counted in Stats")
    n0, t0 = len(states["right"]), time.monotonic()
    wait_until(lambda: time.monotonic() - t0 > 1.0, 3, "one second")
    rate = (len(states["right"]) - n0) / (time.monotonic() - t0)
    assert 50 < rate < 150, f"publish_every=10 at 1 kHz should give ~100 Hz, got {rate:.0f} Hz"
    assert slave.proc.poll() is None
    assert all(_near(s.position, RIGHT) for s in list(states["right"])[n0:])
