"""The teleoperation chain as real processes on loopback: master poses (this test's session, at
200 Hz) -> interpolator node -> slave node. The slave's measured tips follow the commanded
path with no refusal; killing the interpolator mid-motion trips the slave's watchdog (fault,
FAULT, both tips at rest); master poses driving the right tip into the left shaft are refused
by the slave (collision fault, the tip stops short of contact and holds)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import pytest
from node_procs import Bus, NodeProcess, wait_until
from teleop_procs import (
    MasterStreamer,
    after_stalls,
    wait_for,
)

from runtime.bus.keys import Keys
from runtime.bus.messages import ARMS, FaultEvent, OperatingState, Setpoint, SlaveState, Stats
from sim.instruments import PortKinematics, shaft_distance, shaft_length
from sim.scene import DEFAULT_SCENE, NOMINAL_LEFT_TIP, NOMINAL_RIGHT_TIP

pytestmark = pytest.mark.timeout(90)

RIGHT = np.asarray(NOMINAL_RIGHT_TIP, float)
LEFT = np.asarray(NOMINAL_LEFT_TIP, float)

# -- the commanded path of the tracking test ------------------------------------------------
RIGHT_RADIUS, RIGHT_PERIOD = 0.01, 1.0  # right tip: 1 cm circle (y-z plane), 6.3 cm/s
LEFT_RADIUS, LEFT_PERIOD = 0.005, 1.25  # left tip: 5 mm circle (x-y plane), 2.5 cm/s
RAMP_S = 0.3
"""The circles' speed ramps up from 0 over this time (s): the chain starts from rest."""
MOTION_S = 2.0
"""Duration of the commanded motion (s)."""
SETTLE_S = 0.3
"""Start of the comparison (s after the first setpoint the slave applied)."""

EXPECTED_DELAY_S = 0.004
"""Expected lag of the measured tip behind the master path (s): the delay that fits best is
4-5 ms on a quiet machine. The interpolator's setpoints trail the pose path by a few ms (its
input velocity is low-pass filtered, velocity_filter_s = 5 ms), then come the interpolator ->
slave hop and the wait for the slave's next step (about 1-2 ms, tools/bench_teleop.py)."""
TRACK_MEDIAN_TOLERANCE = 1e-3
"""Median |measured tip - master path at (stamp - delay)| (m), at the delay that fits best
(EXPECTED_DELAY_S or more: with a CPU hog on one core the chain lags 22 ms, which the lag's
own bound BEST_DELAY_MAX_S judges, not this path error): the interpolator's
horizon (80 ms) cuts the circle's curvature by ~0.5 mm (docs of runtime.control.interpolation,
tests/unit/test_interpolation.py), plus a few ms of delay at 6.3 cm/s (0.06 mm/ms)."""
TRACK_P95_TOLERANCE = 3e-3
"""95th percentile of that error (m): as above, plus the lag after a stall of the loaded
2-core machine (a 20 ms stall at 6.3 cm/s is 1.3 mm until it is caught up)."""
MIN_STEADY_STATES = 250
"""States per arm outside stall recovery that the tracking test needs: it streams for
MOTION_S, and longer (up to MOTION_MAX_S) while a loaded machine's stalls leave fewer (a CI
run had 67 % of 2 s recovering; another not 400 in 12 s)."""
MOTION_MAX_S = 25.0
STEADY_CHECK_S = 0.25
BEST_DELAY_MAX_S = 0.03
"""The delay that minimises the median error (searched over 0..50 ms) is at most this:
the chain adds no systematic lag beyond a few ticks: 4-5 ms idle, 22 ms seen with a CPU
hog on one of the two cores."""

# -- watchdog ------------------------------------------------------------------------------
WATCHDOG_S = 0.2
"""The slave's watchdog in these tests (configs/record.toml has 0.5 s for the whole record
system): 50 ms trips on the stalls of a loaded 2-core VM before the kill
(tests/integration/test_slave_node.py)."""
WATCHDOG_MARGIN_S = 0.3
"""Allowed lateness of the watchdog fault beyond WATCHDOG_S (loaded machine)."""
REST_TOLERANCE = 1e-5
"""A tip at rest stays within this distance (m) of where it stopped."""
REST_WINDOW_S = 0.1
"""Length of the window (s) over which a tip at rest is checked."""
MIN_REST_STATES = 20
"""Fewest states in the rest window to judge rest: a slave stepping at 200 Hz or more. It
steps at 1 kHz when the machine keeps up; on a slow day (the slave's tick p50 870 us against
1 ms, 2026-12-16) 230-300 Hz was measured here. Its rate is a benchmark's figure
(tools/bench_teleop.py), not this test's."""
REST_SETTLE_S = 0.02
"""Time (s) after the watchdog fault before the tips must be at rest (the core holds the
measured joints from the next step on; tests/integration/test_slave_node.py sees 5 ms)."""
REST_VELOCITY = 1e-4
"""Largest |joint velocity| (rad/s, m/s) of a tip at rest."""

# -- collision -----------------------------------------------------------------------------
APPROACH_S = 1.2
"""Duration (s) of the minimum-jerk approach of the right tip into the left shaft."""
STOP_SHORT_MAX = 2e-3
"""The refused right tip stops within this surface distance (m) of the left shaft: at the
path's peak speed (~13 cm/s) consecutive 1 kHz setpoints are 0.13 mm apart, so the last
accepted one is that close to contact."""


def circles_array(t: np.ndarray) -> dict[str, np.ndarray]:
    """Both master tips on circles starting at rest at the nominal tips: (N,) -> {arm: (N, 3)}."""
    t = np.asarray(t, dtype=float)
    u = np.where(t < RAMP_S, t * t / (2 * RAMP_S), t - RAMP_S / 2)  # speed ramp over RAMP_S
    a = 2 * np.pi * u / RIGHT_PERIOD
    b = 2 * np.pi * u / LEFT_PERIOD
    zero = np.zeros_like(t)
    right = np.stack([zero, np.sin(a), np.cos(a) - 1.0], axis=-1)
    left = np.stack([np.cos(b) - 1.0, np.sin(b), zero], axis=-1)
    return {"right": RIGHT + RIGHT_RADIUS * right, "left": LEFT + LEFT_RADIUS * left}


def circles(t: float) -> dict[str, np.ndarray]:
    """:func:`circles_array` at one time: {arm: (3,)}."""
    return {arm: p[0] for arm, p in circles_array(np.array([t])).items()}


def into_left_shaft() -> np.ndarray:
    """A point on the left shaft's axis 1 cm behind its tip, (3,)."""
    axis = DEFAULT_SCENE.port("left") - LEFT
    return LEFT + 0.01 * axis / np.linalg.norm(axis)


def approach(t: float) -> dict[str, np.ndarray]:
    """Right tip: minimum jerk from its nominal tip into the left shaft; left tip held."""
    s = min(max(t / APPROACH_S, 0.0), 1.0)
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5
    return {"right": RIGHT + shape * (into_left_shaft() - RIGHT), "left": LEFT}


_KIN = {arm: PortKinematics.for_arm(DEFAULT_SCENE, arm) for arm in ARMS}
_LENGTH = shaft_length(DEFAULT_SCENE)


def instrument_distance(right: np.ndarray, left: np.ndarray) -> float:
    """Surface distance between the two shafts (m) for these tips (3,), negative inside."""
    return shaft_distance(
        right,
        _KIN["right"].shaft_back(right, _LENGTH),
        left,
        _KIN["left"].shaft_back(left, _LENGTH),
        DEFAULT_SCENE.shaft_radius,
    )


# -- the chain -----------------------------------------------------------------------------


class Observed:
    """Everything this test's session sees of the chain (lists growing in callbacks)."""

    def __init__(self, bus: Bus, setpoints: bool = False) -> None:
        k = Keys(bus.prefix)
        self.states = {arm: bus.collect(k.slave_measured_cp(arm), SlaveState) for arm in ARMS}
        self.setpoints: dict[str, list[Setpoint]] = (
            {arm: bus.collect(k.slave_servo_cp(arm), Setpoint) for arm in ARMS} if setpoints else {}
        )
        self.slave_faults: list[FaultEvent] = bus.collect(k.fault("slave"), FaultEvent)
        self.interp_faults: list[FaultEvent] = bus.collect(k.fault("interp"), FaultEvent)
        self.slave_stats: list[Stats] = bus.collect(k.stats("slave"), Stats)
        self.slave_op: list[OperatingState] = bus.collect(
            k.operating_state("slave"), OperatingState
        )


def start_chain(
    start: Callable[..., NodeProcess], **slave_params: object
) -> tuple[NodeProcess, NodeProcess]:
    """Start the slave, then the interpolator (teleop, both arms, defaults)."""
    # Sleep-only loops (spin_us 0), as in configs/record.toml: the two 1 kHz nodes and this
    # test's own streamer and subscribers share two cores, and spinning starves them.
    slave = start("slave", "slave", {"publish_every": 1, "spin_us": 0, **slave_params})
    interp = start("interp", "interpolator", {"mode": "teleop", "spin_us": 0})
    return slave, interp


def positions(states: list[SlaveState]) -> np.ndarray:
    """Measured tips, (N, 3)."""
    return np.array([s.position for s in states])


def stamps_s(msgs: list) -> np.ndarray:
    """Stamps (s, monotonic), (N,)."""
    return np.array([m.stamp_ns for m in msgs]) / 1e9


def rest_window(states: list[SlaveState], t_from: float) -> list[SlaveState]:
    """The states stamped in [t_from, t_from + REST_WINDOW_S] (s), extended to the first
    MIN_REST_STATES from t_from when the slave published fewer in that time (a loaded VM: 15
    states in 0.1 s in one CI run)."""
    since = [s for s in states if s.stamp_ns / 1e9 >= t_from]
    within = sum(1 for s in since if s.stamp_ns / 1e9 <= t_from + REST_WINDOW_S)
    return since[: max(within, MIN_REST_STATES)]


def rest_window_complete(states: list[SlaveState], t_from: float) -> bool:
    """Whether :func:`rest_window` of ``states`` from ``t_from`` is over: states after the
    window's time and at least MIN_REST_STATES in it."""
    window = rest_window(states, t_from)
    return (
        len(window) >= MIN_REST_STATES
        and bool(states)
        and states[-1].stamp_ns / 1e9 > t_from + REST_WINDOW_S
    )


def assert_at_rest(window: list[SlaveState], what: str) -> None:
    """Every state of ``window`` within REST_TOLERANCE of the first, joints still."""
    assert len(window) >= MIN_REST_STATES, f"{what}: only {len(window)} states in {REST_WINDOW_S} s"
    p = positions(window)
    spread = float(np.linalg.norm(p - p[0], axis=1).max())
    speed = float(np.abs(np.array([s.joint_velocities for s in window])).max())
    assert spread <= REST_TOLERANCE, f"{what}: tip moved {spread:.3g} m while at rest"
    assert speed <= REST_VELOCITY, f"{what}: joint velocity {speed:.3g} while at rest"


def moving_states(states: list[SlaveState], t_end: float) -> list[SlaveState]:
    """The states from SETTLE_S after the slave first applied a new setpoint, to ``t_end``."""
    start = np.asarray(states[0].setpoint_position)
    first = next(s for s in states if not np.allclose(s.setpoint_position, start, atol=1e-9))
    t_from = first.stamp_ns / 1e9 + SETTLE_S
    return [s for s in states if t_from <= s.stamp_ns / 1e9 <= t_end]


def tracking_error(
    states: list[SlaveState], arm: str, t0: float
) -> tuple[np.ndarray, float, float]:
    """|measured tip - master path at (stamp - d)| (m), (N,), at the delay d in 0..50 ms that
    minimises its median (at least EXPECTED_DELAY_S); that delay (s) and that median (m)."""
    measured, t = positions(states), stamps_s(states) - t0
    delays = np.arange(0.0, 0.0505, 0.0005)
    errors = [np.linalg.norm(measured - circles_array(t - d)[arm], axis=1) for d in delays]
    medians = [float(np.median(e)) for e in errors]
    best = int(np.argmin(medians))
    judged = max(best, int(np.argmin(np.abs(delays - EXPECTED_DELAY_S))))
    return errors[judged], float(delays[best]), medians[best]


def master_stamps(master: MasterStreamer, arm: str) -> np.ndarray:
    """Stamps (s) of the poses the test published for ``arm``."""
    return np.array([p.stamp_ns / 1e9 for p in master.sent if p.arm == arm])


# -- tests ---------------------------------------------------------------------------------


def test_measured_tips_follow_the_master_path(bus: Bus, start: Callable[..., NodeProcess]) -> None:
    seen = Observed(bus)
    start_chain(start, watchdog_s=WATCHDOG_S)
    master = MasterStreamer(bus, circles).start()

    def steady_count(arm: str) -> int:
        states = moving_states(list(seen.states[arm]), master.sent[-1].stamp_ns / 1e9)
        if not states:
            return 0
        return int((~after_stalls(stamps_s(states), master_stamps(master, arm))).sum())

    next_check = master.t0 + MOTION_S

    def enough() -> bool:
        # Counting goes over every state so far: do it every STEADY_CHECK_S, not at each
        # 10 ms poll (the test's own CPU is taken from the nodes it measures).
        nonlocal next_check
        if time.monotonic() < next_check:
            return False
        next_check = time.monotonic() + STEADY_CHECK_S
        return all(steady_count(arm) >= MIN_STEADY_STATES for arm in ARMS)

    try:
        wait_until(enough, MOTION_MAX_S, f"{MIN_STEADY_STATES} steady states per arm")
    except AssertionError as exc:
        raise AssertionError(f"{exc}: {[(arm, steady_count(arm)) for arm in ARMS]}") from None
    finally:
        master.stop()
    t_end = master.sent[-1].stamp_ns / 1e9
    report = []
    for arm in ARMS:
        states = moving_states(list(seen.states[arm]), t_end)
        assert len(states) > 500, f"{arm}: only {len(states)} measured states in the motion"
        assert all(s.operating_state == "ENABLED" for s in states)
        error, best, best_median = tracking_error(states, arm, master.t0)
        recovering = after_stalls(stamps_s(states), master_stamps(master, arm))
        steady = error[~recovering]
        report.append(
            f"{arm}: {len(states)} states, error at the best delay (at least "
            f"{EXPECTED_DELAY_S * 1e3:.0f} ms) "
            f"p50 {np.median(error) * 1e3:.3f} mm, p95 {np.percentile(error, 95) * 1e3:.3f} mm "
            f"(outside stall recovery, {recovering.mean():.0%} of states: "
            f"{np.percentile(steady, 95) * 1e3 if steady.size else float('nan'):.3f} mm), "
            f"max {error.max() * 1e3:.3f} mm; best delay {best * 1e3:.1f} ms "
            f"(p50 {best_median * 1e3:.3f} mm)"
        )
        assert steady.size >= MIN_STEADY_STATES, report[-1]
        assert np.median(error) < TRACK_MEDIAN_TOLERANCE, report[-1]
        assert np.percentile(steady, 95) < TRACK_P95_TOLERANCE, report[-1]
        assert best <= BEST_DELAY_MAX_S, report[-1]
    print("\n".join(report))
    # No arm refused: no fault from either node, nothing counted as refused.
    assert not seen.slave_faults, [f"{f.code} {f.arm}: {f.detail}" for f in seen.slave_faults]
    assert not seen.interp_faults or all(f.code == "stale_input" for f in seen.interp_faults)
    wait_until(lambda: seen.slave_stats, 10, "the slave's Stats")
    counters = seen.slave_stats[-1].counters
    assert counters.get("setpoints_refused", 0) == 0, counters
    assert not any(name.startswith("faults.") for name in counters), counters


def test_watchdog_stops_the_slave_when_the_interpolator_is_killed(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    seen = Observed(bus, setpoints=True)
    _slave, interp = start_chain(start, watchdog_s=WATCHDOG_S)
    master = MasterStreamer(bus, circles).start()
    try:
        wait_until(lambda: time.monotonic() - master.t0 > 0.6, 10, "0.6 s of motion")
        moving = list(seen.states["right"])[-20:]
        assert np.linalg.norm(np.ptp(positions(moving), axis=0)) > 1e-4, "not moving at the kill"
        interp.proc.kill()  # SIGKILL: no goodbye, the setpoints just stop
        t_kill = time.monotonic()
        interp.proc.wait(timeout=5)
        fault = wait_for(
            seen.slave_faults, lambda f: f.code == "watchdog", WATCHDOG_S + 5, "watchdog fault"
        )
        last_sp = max(s.stamp_ns for arm in ARMS for s in list(seen.setpoints[arm])) / 1e9
        latency = fault.stamp_ns / 1e9 - last_sp
        print(
            f"watchdog fault {latency * 1e3:.0f} ms after the last setpoint "
            f"({(fault.stamp_ns / 1e9 - t_kill) * 1e3:.0f} ms after the kill), "
            f"watchdog_s {WATCHDOG_S * 1e3:.0f} ms: {fault.detail}"
        )
        assert fault.stamp_ns / 1e9 > t_kill - 0.05, f"tripped before the kill: {fault.detail}"
        # The slave times the silence from the last setpoint it received; the last one this
        # session saw may be a millisecond later (a control sample the slave's link dropped).
        assert WATCHDOG_S - 0.01 <= latency < WATCHDOG_S + WATCHDOG_MARGIN_S
        assert fault.severity == "error" and fault.arm in ARMS
        wait_for(seen.slave_op, lambda m: m.state == "FAULT", 5, "operating_state FAULT")

        t_rest = fault.stamp_ns / 1e9 + REST_SETTLE_S
        for arm in ARMS:
            wait_until(
                lambda a=arm: rest_window_complete(list(seen.states[a]), t_rest),
                5,
                f"{arm} states over the rest window",
            )
            after = [s for s in list(seen.states[arm]) if s.stamp_ns > fault.stamp_ns]
            assert after and all(s.operating_state == "FAULT" for s in after)
            assert_at_rest(rest_window(after, t_rest), f"{arm} after the watchdog")
    finally:
        master.stop()


def test_a_colliding_master_pose_is_refused_end_to_end(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    seen = Observed(bus)
    start_chain(start, watchdog_s=WATCHDOG_S)
    master = MasterStreamer(bus, approach).start()
    try:
        fault = wait_for(
            seen.slave_faults, lambda f: f.code == "collision", APPROACH_S + 10, "collision fault"
        )
        assert fault.arm == "right", fault.detail
        # The master keeps pushing into the shaft until the approach ends; the arm holds.
        wait_until(
            lambda: time.monotonic() - master.t0 > APPROACH_S + 0.3, 10, "the approach's end"
        )
        t_hold = time.monotonic() - REST_WINDOW_S - 0.05
        wait_until(
            lambda: rest_window_complete(list(seen.states["right"]), t_hold),
            5,
            "states over the hold window",
        )
    finally:
        master.stop()
    states = {arm: list(seen.states[arm]) for arm in ARMS}
    # The two arms of one step are published one after the other: pair each right state with
    # the left state nearest in time.
    t_left = stamps_s(states["left"])
    nearest = np.clip(np.searchsorted(t_left, stamps_s(states["right"])), 0, len(t_left) - 1)
    distances = np.array(
        [
            instrument_distance(np.asarray(r.position), np.asarray(states["left"][j].position))
            for r, j in zip(states["right"], nearest, strict=True)
        ]
    )
    print(
        f"collision refused: {fault.detail}; smallest measured surface distance "
        f"{distances.min() * 1e3:.3f} mm over {len(distances)} steps"
    )
    assert distances.min() >= 0.0, "the instruments touched"
    held = rest_window(states["right"], t_hold)
    assert_at_rest(held, "refused right tip")
    hold_distance = instrument_distance(np.asarray(held[-1].position), LEFT)
    assert 0.0 <= hold_distance < STOP_SHORT_MAX, hold_distance
    # The setpoint the slave applies is its last accepted one, not the master's pose.
    target = np.asarray(held[-1].setpoint_position)
    assert instrument_distance(target, LEFT) >= 0.0
    assert np.linalg.norm(target - into_left_shaft()) > 1e-3
    # A refusal, not a fault of the slave: it stays ENABLED, the left arm is untouched.
    assert all(s.operating_state == "ENABLED" for arm in ARMS for s in states[arm])
    assert all(np.linalg.norm(np.subtract(s.position, LEFT)) < 1e-6 for s in states["left"])
    assert all(f.code == "collision" and f.arm == "right" for f in seen.slave_faults)
