"""The interpolator node as a real process on loopback: setpoints follow a 200 Hz master pose
stream within the limits (the idle arm publishes nothing), come to rest when the poses stop
(stale_input fault, hold), resume; malformed payloads are counted and the node keeps working;
trajectory mode follows a TrajectoryMsg to its end."""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable

import msgpack
import numpy as np
import pytest
from node_procs import Bus, NodeProcess, wait_until
from teleop_procs import MasterStreamer, after_stalls

from runtime.bus.keys import Keys
from runtime.bus.messages import (
    FaultEvent,
    MasterPose,
    OperatingState,
    Setpoint,
    Stats,
    TrajectoryMsg,
    encode,
)

pytestmark = pytest.mark.timeout(90)

MAX_VELOCITY = 0.25
"""The node's default per-axis velocity limit (m/s)."""
CENTRE = np.array([0.03, 0.0, 0.01])
RADIUS = 0.01
PERIOD = 1.0
MEDIAN_TOLERANCE = 0.5e-3
"""Median |setpoint - pose path at (the setpoint's stamp - the best delay)| (m): the core
tracks this path to about 0.1 mm; the rest is for a loaded 2-core machine."""
P95_TOLERANCE = 3e-3
"""95th percentile of that error (m): ticks delayed by a stall advance Ruckig by one period
each, so the setpoint lags for a while after one (path speed 6.3 cm/s)."""
MAX_DELAY_S = 0.02
"""The delay of the setpoints behind the pose path that fits best, searched over 0..30 ms,
is at most this: the pose's trip to the node, the wait for its next tick and the 5 ms
velocity filter (a loaded CI VM: 6 ms, 0.4 mm at this speed, which the old comparison at
zero delay counted as error)."""


def circle(t: float) -> np.ndarray:
    """The right master's tip on a 1 cm circle in the x-y plane, (3,)."""
    phase = 2 * math.pi * t / PERIOD
    return CENTRE + RADIUS * np.array([math.cos(phase) - 1.0, math.sin(phase), 0.0])


def _interpolator(start: Callable[..., NodeProcess], **params: object) -> NodeProcess:
    return start("interp", "interpolator", dict(params))


def _path_error(setpoints: list[Setpoint], t0: float, delay: float = 0.0) -> np.ndarray:
    """|setpoint - circle(stamp - t0 - delay)| for each setpoint."""
    return np.array(
        [
            np.linalg.norm(np.asarray(s.position) - circle(s.stamp_ns / 1e9 - t0 - delay))
            for s in setpoints
        ]
    )


def _best_delay(setpoints: list[Setpoint], t0: float) -> tuple[float, np.ndarray]:
    """The delay in 0..30 ms (1 ms steps) with the lowest median path error, and that error."""
    errors = {d: _path_error(setpoints, t0, d) for d in np.arange(0.0, 0.0305, 0.001)}
    best = min(errors, key=lambda d: float(np.median(errors[d])))
    return float(best), errors[best]


def test_setpoints_follow_the_poses_and_come_to_rest_when_they_stop(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    keys = Keys(bus.prefix)
    right = bus.collect(keys.slave_servo_cp("right"), Setpoint)
    left = bus.collect(keys.slave_servo_cp("left"), Setpoint)
    faults = bus.collect(keys.fault("interp"), FaultEvent)
    stats = bus.collect(keys.stats("interp"), Stats)
    proc = _interpolator(start)
    streamer = MasterStreamer(bus, lambda t: {"right": circle(t)}).start()
    try:
        wait_until(lambda: len(right) >= 2000, 20, "2 s of setpoints for the right arm")
    finally:
        streamer.stop()
    stopped_at = time.monotonic()

    tracked = [s for s in list(right) if s.source == "teleop"]
    settled = [s for s in tracked if s.stamp_ns / 1e9 - streamer.t0 > 0.5]
    assert len(settled) > 1000
    delay, error = _best_delay(settled, streamer.t0)
    report = f"best delay {delay * 1e3:.0f} ms: median {np.median(error) * 1e3:.3f} mm"
    assert delay <= MAX_DELAY_S, report
    assert np.median(error) < MEDIAN_TOLERANCE, report
    # The 95th percentile outside the catch-up after a stall of this machine (a fresh-clone
    # CI run: 4.4 mm over every setpoint), as in test_teleop_chain.py.
    stamps = np.array([s.stamp_ns / 1e9 for s in settled])
    poses = np.array([p.stamp_ns / 1e9 for p in streamer.sent if p.arm == "right"])
    steady = error[~after_stalls(stamps, poses)]
    assert steady.size > 300, f"only {steady.size} setpoints outside stall recovery"
    assert np.percentile(steady, 95) < P95_TOLERANCE, np.percentile(steady, 95)
    velocity = np.array([s.velocity for s in list(right)])
    assert np.abs(velocity).max() <= MAX_VELOCITY * (1 + 1e-9)
    # The path's speed is 2 pi R / T = 6.3 cm/s; the setpoints move with it.
    speed = np.linalg.norm(np.array([s.velocity for s in settled]), axis=1)
    assert abs(np.median(speed) - 2 * math.pi * RADIUS / PERIOD) < 0.01
    assert not left, "the left arm received no input and must publish nothing"

    def at_rest() -> bool:
        tail = list(right)[-50:]
        return (
            len(tail) == 50
            and all(s.source == "hold" and s.velocity == (0.0, 0.0, 0.0) for s in tail)
            and len({s.position for s in tail}) == 1
        )

    wait_until(at_rest, 10, "the setpoint at rest after the poses stopped")
    assert time.monotonic() - stopped_at < 5.0
    seq = np.array([s.seq for s in list(right)])
    assert np.all(np.diff(seq) >= 1), "setpoints in order"
    # Control streams use congestion control "drop": a stall of this test's own process (its
    # Python subscriber) loses a burst; 96.8 % arrived in one run on the idle CI machine.
    assert len(seq) >= 0.95 * (seq[-1] - seq[0] + 1), "one setpoint per tick"
    wait_until(
        lambda: any(f.code == "stale_input" and f.arm == "right" for f in list(faults)),
        5,
        "a stale_input fault",
    )

    def gauges_say_holding() -> bool:
        g = stats[-1].gauges if stats else {}
        return g.get("state.right") == 3.0 and g.get("state.left") == 0.0

    wait_until(gauges_say_holding, 5, "Stats gauges: right holding, left idle")
    last = stats[-1]
    assert last.rate_hz == 1000.0 and last.ticks > 2000
    assert "tracking_error_max_m.right" in last.gauges
    assert last.counters[f"sent[{keys.slave_servo_cp('right')}]"] >= 2000
    assert last.counters["faults.stale_input"] >= 1
    assert last.counters.get("ruckig.Working", 0) > 1000

    # Poses come back elsewhere: tracking resumes from the resting setpoint, no jump.
    n_before = len(right)
    resumed = MasterStreamer(
        bus, lambda t: {"right": circle(t) + np.array([0.0, 0.0, 0.003])}
    ).start()
    try:
        wait_until(lambda: len(right) >= n_before + 500, 10, "setpoints after resuming")
    finally:
        resumed.stop()
    received = list(right)
    first = next(i for i in range(n_before, len(received)) if received[i].source == "teleop")
    after = received[first - 1 : first + 400]
    assert after[0].source == "hold" and len(after) > 100
    # No jump: between two setpoints the tip moves at most v_max (per axis) times the time
    # between them (stamps; a stall is caught up, a dropped sample skipped), +2 ms of jitter.
    steps = np.linalg.norm(np.diff(np.array([s.position for s in after]), axis=0), axis=1)
    dt = np.diff(np.array([s.stamp_ns for s in after])) / 1e9
    assert np.all(steps <= math.sqrt(3) * MAX_VELOCITY * (dt + 0.002))
    proc.signal(signal.SIGTERM)
    assert proc.wait(10) == 0


def test_malformed_payloads_are_counted_and_the_node_keeps_working(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    keys = Keys(bus.prefix)
    right = bus.collect(keys.slave_servo_cp("right"), Setpoint)
    stats = bus.collect(keys.stats("interp"), Stats)
    proc = _interpolator(start, arms=["right"])
    key = keys.master_measured_cp("right")
    # Each payload is sent once and must be counted once: wait until the node's subscription
    # is known here, and block rather than drop on a congested link (a CI run lost them).
    pub = bus.publisher(key, block=True)
    wait_until(lambda: pub.matching_status.matching, 10, "the interpolator's subscription")
    pub.put(b"\xc1 not msgpack")
    fields = {"v": 1, "kind": "master_pose", "seq": 0, "stamp_ns": 1, "arm": "right"}
    pub.put(msgpack.packb({**fields, "position": [0.0, float("nan"), 0.0]}))
    pub.put(encode(Setpoint(arm="right", position=(0.0, 0.0, 0.0))))  # wrong kind
    pub.put(encode(MasterPose(arm="left", position=(0.0, 0.0, 0.0))))  # the key's arm is right

    def counted() -> bool:
        c = stats[-1].counters if stats else {}
        return (
            c.get(f"rejected.not_msgpack[{key}]", 0) == 1
            and c.get(f"rejected.not_finite[{key}]", 0) == 1
            and c.get(f"rejected.wrong_kind[{key}]", 0) == 1
            and c.get(f"rejected.key_mismatch[{key}]", 0) == 1
        )

    wait_until(counted, 10, "the four rejections counted in Stats")
    assert not right, "no setpoint from rejected input"
    assert proc.proc.poll() is None and bus.is_alive("interp")
    streamer = MasterStreamer(bus, lambda t: {"right": circle(t)}).start()
    try:
        wait_until(lambda: len(right) >= 300, 10, "setpoints from valid poses afterwards")
    finally:
        streamer.stop()
    assert proc.proc.poll() is None
    proc.signal(signal.SIGTERM)
    assert proc.wait(10) == 0


def test_trajectory_mode_follows_a_trajectory_to_its_end(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    keys = Keys(bus.prefix)
    right = bus.collect(keys.slave_servo_cp("right"), Setpoint)
    left = bus.collect(keys.slave_servo_cp("left"), Setpoint)
    states_seen = bus.collect(keys.operating_state("interp"), OperatingState)
    _interpolator(start, mode="trajectory")
    times = np.linspace(0.0, 0.8, 41)
    s = times / times[-1]
    shape = (10 * s**3 - 15 * s**4 + 6 * s**5)[:, None]
    a, b = np.array([0.02, 0.0, 0.0]), np.array([0.05, 0.02, -0.01])
    states = a + shape * (b - a)
    msg = TrajectoryMsg(times=times, states=states, arms=("right",), planner="test")
    bus.publisher(keys.interpolator_move_cp()).put(encode(msg))

    def finished() -> bool:
        tail = list(right)[-20:]
        return len(tail) == 20 and all(
            sp.source == "hold" and np.allclose(sp.position, b, atol=1e-9) for sp in tail
        )

    wait_until(finished, 15, "the right arm holding at the trajectory's end")
    moving = [sp for sp in list(right) if sp.source == "trajectory"]
    first_hold = next(sp for sp in list(right) if sp.source == "hold")
    # The waypoints are followed in wall-clock time: 0.8 s, plus Ruckig's settling.
    assert 0.75 < (first_hold.stamp_ns - moving[0].stamp_ns) / 1e9 < 1.5
    assert len(moving) >= 300  # 1 kHz, less the ticks a loaded machine skips
    assert np.allclose(moving[0].position, a, atol=1e-3)
    assert np.abs(np.array([sp.velocity for sp in right])).max() <= MAX_VELOCITY * (1 + 1e-9)
    assert not left
    # The start and the end of the motion are reported (is_busy), the end at rest.
    wait_until(lambda: [m.is_busy for m in states_seen][-2:] == [True, False], 5, "busy, idle")
    busy, done = list(states_seen)[-2:]
    assert 0.75 < (done.stamp_ns - busy.stamp_ns) / 1e9 < 1.5
    assert done.state == "ENABLED" and "finished" in done.detail
    assert done.stamp_ns >= first_hold.stamp_ns - 2_000_000


def test_teleop_mode_counts_the_trajectories_it_ignores(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    keys = Keys(bus.prefix)
    right = bus.collect(keys.slave_servo_cp("right"), Setpoint)
    stats = bus.collect(keys.stats("interp"), Stats)
    _interpolator(start, mode="teleop")
    msg = TrajectoryMsg(times=np.array([0.0, 0.5]), states=np.zeros((2, 3)), arms=("right",))
    pub = bus.publisher(keys.interpolator_move_cp())

    def counted() -> bool:
        pub.put(encode(msg))
        return bool(stats) and stats[-1].counters.get("move_cp_ignored", 0) >= 1

    wait_until(counted, 10, "move_cp_ignored in the Stats")
    assert not right, "a trajectory in teleop mode moves nothing"
