"""The Ruckig interpolation core without a bus: tracking within the limits, steps, refused
input, stale input, resume, Ruckig failures (real and injected, every result code),
trajectories, fault rate limiting and stamp mapping."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import pytest
import ruckig

from runtime.control.interpolation import (
    DEFAULT_WORKSPACE,
    RUCKIG_ERRORS,
    RUCKIG_RESULTS,
    ArmInterpolator,
    FaultLimiter,
    Interpolator,
    Limits,
    SetpointState,
    StampMapper,
    Workspace,
    ruckig_result_name,
)

DT = 1e-3  # 1 kHz control rate
INPUT_EVERY = 5  # 200 Hz master poses
LIMITS = Limits()
P0 = np.array([0.01, -0.02, 0.005])

_W = 2 * np.pi * np.array([0.5, 0.8, 0.3])
_A = np.array([0.02, 0.015, 0.01])
_WT = 2 * np.pi * np.array([9.0, 10.5, 11.3])


def smooth_path(t: float) -> np.ndarray:
    """A surgical-size path (2 cm, about 0.1 m/s) plus a 70 um tremor at 9-11 Hz, (3,)."""
    return _A * np.sin(_W * t + np.array([0.0, 0.0, np.pi / 2])) + 70e-6 * np.sin(_WT * t)


def run(
    interp: ArmInterpolator,
    source: Callable[[float], Sequence[float] | None],
    n_ticks: int,
    t0: float = 0.0,
) -> tuple[np.ndarray, list[SetpointState]]:
    """Tick ``n_ticks`` times from ``t0``; every 5th tick offer ``source(now)`` (None: nothing)."""
    times, states = [], []
    for k in range(n_ticks):
        now = t0 + k * DT
        if k % INPUT_EVERY == 0:
            sample = source(now)
            if sample is not None:
                assert interp.set_target(sample, now) == "ok"
        sp = interp.tick(now)
        assert sp is not None
        times.append(now)
        states.append(sp)
    return np.array(times), states


def arrays(states: Sequence[SetpointState]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions, velocities, accelerations, each of shape (n, 3)."""
    return (
        np.array([s.position for s in states]),
        np.array([s.velocity for s in states]),
        np.array([s.acceleration for s in states]),
    )


def assert_within_limits(states: Sequence[SetpointState], limits: Limits = LIMITS) -> None:
    """v, a and jerk (finite difference of a) within the limits, and no position jump.

    Consecutive positions must agree with the trapezoidal integral of the velocities up to the
    jerk term ``j_max dt^3 / 12`` (exact for a piecewise-constant jerk): a setpoint that jumped
    would break that by far more.
    """
    p, v, a = arrays(states)
    tol = 1e-9
    assert np.abs(v).max() <= limits.max_velocity * (1 + tol), np.abs(v).max()
    assert np.abs(a).max() <= limits.max_acceleration * (1 + tol), np.abs(a).max()
    jerk = np.abs(np.diff(a, axis=0)) / DT
    assert jerk.max() <= limits.max_jerk * (1 + 1e-6), jerk.max()
    step = np.diff(p, axis=0) - DT * (v[1:] + v[:-1]) / 2
    assert np.abs(step).max() <= limits.max_jerk * DT**3 / 12 + 1e-12, np.abs(step).max()


# ============================================================================================
# Parameters and result names
# ============================================================================================


def test_limits_workspace_and_rate_are_validated() -> None:
    with pytest.raises(ValueError, match=r"Limits\.max_velocity"):
        Limits(max_velocity=0.0)
    with pytest.raises(ValueError, match=r"Limits\.max_jerk"):
        Limits(max_jerk=math.nan)
    with pytest.raises(ValueError, match=r"minimum\[1\]"):
        Workspace((-0.1, 0.1, -0.1), (0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="rate_hz"):
        ArmInterpolator(rate_hz=0.0)
    with pytest.raises(ValueError, match="horizon_s"):
        ArmInterpolator(horizon_s=-1.0)
    with pytest.raises(ValueError, match="position: expected 3 numbers"):
        ArmInterpolator().set_target([0.0, 0.0], 0.0)
    assert DEFAULT_WORKSPACE.minimum == (-0.10, -0.07, -0.07)
    assert DEFAULT_WORKSPACE.maximum == (0.10, 0.07, 0.07)


def test_every_ruckig_result_has_a_name() -> None:
    for name, member in ruckig.Result.__members__.items():
        assert ruckig_result_name(member) == name
        assert RUCKIG_RESULTS[int(member)] == name
    assert set(RUCKIG_ERRORS) == {n for c, n in RUCKIG_RESULTS.items() if c < 0}
    # ruckig 0.19's enum lacks -101: the binding raises this ValueError instead.
    assert ruckig_result_name(ValueError("-101 is not a valid Result.")) == (
        "ErrorTrajectoryDuration"
    )
    assert ruckig_result_name(ValueError("-7 is not a valid Result.")) == "Error(-7)"
    assert ruckig_result_name(42) == "Error(42)"


def _real_ruckig_exception(limits: Limits, target: float) -> BaseException:
    otg = ruckig.Ruckig(3, DT)
    inp, out = ruckig.InputParameter(3), ruckig.OutputParameter(3)
    inp.max_velocity = [limits.max_velocity] * 3
    inp.max_acceleration = [limits.max_acceleration] * 3
    inp.max_jerk = [limits.max_jerk] * 3
    inp.target_position = [target, 0.0, 0.0]
    try:
        otg.update(inp, out)
    except Exception as exc:
        return exc
    raise AssertionError("Ruckig accepted the input")


def test_ruckig_exceptions_are_named_by_what_failed() -> None:
    invalid = _real_ruckig_exception(LIMITS, math.nan)
    assert isinstance(invalid, ruckig.RuckigError)
    assert ruckig_result_name(invalid) == "ErrorInvalidInput"
    step1 = _real_ruckig_exception(Limits(max_jerk=1e300), 0.05)
    assert ruckig_result_name(step1) == "ErrorExecutionTimeCalculation"
    duration = _real_ruckig_exception(Limits(max_velocity=1e-12), 0.05)
    assert ruckig_result_name(duration) == "ErrorTrajectoryDuration"


# ============================================================================================
# Tracking
# ============================================================================================


def test_smooth_path_is_tracked_with_bounded_error_within_the_limits() -> None:
    interp = ArmInterpolator(LIMITS, 1000.0)
    times, states = run(interp, smooth_path, 4000)
    p, _, _ = arrays(states)
    truth = np.array([smooth_path(t) for t in times])
    error = np.linalg.norm(p - truth, axis=1)
    settled = times >= 1.0
    assert error[settled].max() < 1.0e-3  # measured 0.45 mm (path 2 cm, 0.1 m/s, tremor)
    assert error[settled].mean() < 0.5e-3
    assert_within_limits(states)
    assert {s.state for s in states} == {"tracking"}
    assert {s.source for s in states} == {"teleop"}
    # The reported tracking error is |r(now) - setpoint| with r the prediction of the input.
    gauge = np.array([s.tracking_error for s in states])
    assert np.abs(gauge[settled] - error[settled]).max() < 0.1e-3


def test_without_horizon_the_time_optimal_tracker_chatters() -> None:
    """Why ``horizon_s`` exists: re-planned time-optimally, Ruckig chatters around the path."""
    errors, peak_acc = {}, {}
    for horizon in (0.0, 0.08):
        interp = ArmInterpolator(LIMITS, 1000.0, horizon_s=horizon)
        times, states = run(interp, smooth_path, 3000)
        p, _, a = arrays(states)
        truth = np.array([smooth_path(t) for t in times])
        settled = times >= 1.0
        errors[horizon] = np.linalg.norm(p - truth, axis=1)[settled].max()
        peak_acc[horizon] = np.abs(a[settled]).max()
        assert_within_limits(states)
    assert errors[0.0] > 5 * errors[0.08]
    assert peak_acc[0.0] > 2.0 > 1.0 > peak_acc[0.08]  # the path itself needs < 0.8 m/s^2


def test_constant_velocity_is_tracked_without_lag() -> None:
    velocity = np.array([0.1, -0.05, 0.02])

    def ramp(t: float) -> np.ndarray:
        return P0 + velocity * t

    lagging = None
    for feedforward in (True, False):
        interp = ArmInterpolator(LIMITS, 1000.0, feedforward=feedforward)
        times, states = run(interp, ramp, 800)
        p, v, _ = arrays(states)
        error = np.linalg.norm(p - np.array([ramp(t) for t in times]), axis=1)
        if feedforward:
            assert error[times >= 0.6].max() < 10e-6
            assert np.abs(v[-1] - velocity).max() < 1e-4
            assert_within_limits(states)
        else:
            lagging = error[times >= 0.6].min()
    # Without the velocity target the slave stops at each sample and trails the input.
    assert lagging is not None and lagging > 1e-3


def test_step_is_a_jerk_limited_motion_that_reaches_the_target() -> None:
    interp = ArmInterpolator(LIMITS, 1000.0)
    assert interp.set_target(P0, 0.0) == "ok"
    goal = P0 + np.array([0.01, 0.0, 0.0])
    times, states = run(interp, lambda t: goal, 400, t0=DT)
    p, v, a = arrays(states)
    assert_within_limits(states)
    reached = np.flatnonzero(np.linalg.norm(p - goal, axis=1) < 1e-6)
    assert reached.size and times[reached[0]] < 0.25  # time-optimal: 0.18 s
    assert np.allclose(p[-1], goal, atol=1e-9) and np.abs(v[-1]).max() < 1e-9
    assert np.all(np.diff(p[:, 0]) >= -1e-12)  # no overshoot, no reversal
    assert p[:, 0].max() <= goal[0] + 1e-9
    jerk = np.abs(np.diff(a[:, 0])) / DT
    assert jerk.max() > 0.99 * LIMITS.max_jerk  # the jerk limit is what shapes the step
    assert np.abs(p[:, 1:] - P0[1:]).max() < 1e-12


def test_idle_publishes_nothing_and_the_first_setpoint_starts_at_the_start_position() -> None:
    interp = ArmInterpolator(LIMITS, 1000.0)
    assert interp.tick(0.0) is None
    assert interp.state == "idle"
    start = P0 + np.array([0.0, 0.01, 0.0])
    interp.set_start_position(start)
    _, states = run(interp, lambda t: P0, 400, t0=DT)
    p, _, _ = arrays(states)
    assert np.linalg.norm(p[0] - start) < LIMITS.max_velocity * DT * 2
    assert np.allclose(p[-1], P0, atol=1e-7)
    assert_within_limits(states)


def test_make_idle_forgets_the_motion_and_restarts_at_rest_from_the_new_start() -> None:
    interp = ArmInterpolator(LIMITS, 1000.0)
    _, states = run(interp, lambda t: P0 + np.array([0.0, 0.0, 0.2 * t]), 300)
    assert interp.state == "tracking" and np.linalg.norm(states[-1].velocity) > 0.1
    interp.make_idle()  # e.g. the slave faulted and holds its arm elsewhere
    assert interp.state == "idle" and interp.tick(0.3) is None
    elsewhere = P0 + np.array([0.02, 0.0, 0.0])
    interp.set_start_position(elsewhere)
    _, states = run(interp, lambda t: P0, 400, t0=0.3 + DT)
    p, v, _ = arrays(states)
    assert np.linalg.norm(p[0] - elsewhere) < LIMITS.max_velocity * DT * 2  # no jump
    assert np.linalg.norm(v[0]) < LIMITS.max_acceleration * DT * 2  # from rest
    assert np.allclose(p[-1], P0, atol=1e-7)
    assert_within_limits(states)


# ============================================================================================
# Refused input
# ============================================================================================


def _at_rest(position: np.ndarray = P0) -> tuple[Interpolator, float]:
    """A one-arm Interpolator converged at rest on ``position``; returns it and the time."""
    interp = Interpolator(arms=("right",))
    now = 0.0
    for k in range(400):
        now = k * DT
        if k % INPUT_EVERY == 0:
            assert interp.set_target("right", position, now) == "ok"
        interp.tick(now)
    sp = interp["right"].last
    assert sp is not None and np.allclose(sp.position, position, atol=1e-9)
    assert interp.faults(now) == []
    return interp, now


@pytest.mark.parametrize(
    ("bad", "code"),
    [
        ([math.nan, 0.0, 0.0], "invalid_input"),
        ([0.0, math.inf, 0.0], "invalid_input"),
        ([0.0, 0.0, 0.2], "workspace"),
        ([-0.1001, 0.0, 0.0], "workspace"),
    ],
)
def test_invalid_input_keeps_the_last_valid_setpoint_and_reports_the_code(
    bad: list[float], code: str
) -> None:
    interp, now = _at_rest()
    before = interp["right"].last
    assert before is not None
    for k in range(1, 101):
        t = now + k * DT
        if k % INPUT_EVERY == 0:
            assert interp.set_target("right", bad, t) == code
        sp = interp.tick(t)["right"]
        assert sp is not None and sp.position == pytest.approx(before.position, abs=1e-12)
        assert sp.velocity == (0.0, 0.0, 0.0)
    faults = {f.code: f for f in interp.faults(now + 0.1)}
    # 100 ms without a valid sample is also stale input (the arm was at rest: nothing moves).
    assert set(faults) == {code, "stale_input"}
    assert faults[code].arm == "right" and faults[code].count == 20
    assert interp.fault_counts == {code: 20, "stale_input": 1}


def test_refused_input_while_moving_does_not_disturb_the_motion() -> None:
    interp = ArmInterpolator(LIMITS, 1000.0)

    def source(t: float) -> np.ndarray | None:
        return None if 1.0 <= t < 1.02 else smooth_path(t)

    states = []
    for k in range(2000):
        now = k * DT
        if k % INPUT_EVERY == 0:
            if 1.0 <= now < 1.02:
                assert interp.set_target([math.nan] * 3, now) == "invalid_input"
            else:
                assert interp.set_target(source(now), now) == "ok"
        states.append(interp.tick(now))
    assert_within_limits(states)
    assert {s.state for s in states} == {"tracking"}  # 20 ms of bad input: not stale yet


def test_equal_stamps_are_refused() -> None:
    interp = ArmInterpolator()
    assert interp.set_target(P0, 1.0) == "ok"
    assert interp.set_target(P0, 1.0) == "invalid_input"
    assert interp.set_target(P0, 0.5) == "invalid_input"
    assert [code for code, _ in interp.take_faults()] == ["invalid_input", "invalid_input"]


def test_fault_limiter_reports_a_burst_once_then_once_per_period() -> None:
    limiter = FaultLimiter(repeat_s=1.0)
    events = []
    for k in range(2500):  # a bad sample every ms for 2.5 s
        now = k * DT
        limiter.record("right", "workspace", f"sample {k}")
        events.extend((now, f) for f in limiter.due(now))
    assert [round(t, 3) for t, _ in events] == [0.0, 1.0, 2.0]
    assert [f.count for _, f in events] == [1, 1000, 1000]
    assert "1000 occurrences" in events[1][1].detail and "sample 1000" in events[1][1].detail
    # Another code (or arm) is its own fault: reported at once.
    limiter.record("right", "ruckig_error", "x")
    limiter.record("left", "workspace", "y")
    assert {(f.arm, f.code) for f in limiter.due(2.0005)} == {
        ("right", "ruckig_error"),
        ("left", "workspace"),
    }


# ============================================================================================
# Stale input, clutch, resume
# ============================================================================================


def _moving(velocity: np.ndarray, duration: float) -> tuple[ArmInterpolator, list[SetpointState]]:
    interp = ArmInterpolator(LIMITS, 1000.0, stale_after_s=0.05)
    _, states = run(interp, lambda t: P0 + velocity * t, round(duration / DT))
    assert np.abs(states[-1].velocity - velocity).max() < 1e-3
    return interp, states


def test_stale_input_brings_the_setpoint_to_rest_within_the_limits_without_a_jump() -> None:
    velocity = np.array([0.1, 0.08, -0.06])
    interp, moving = _moving(velocity, 0.6)
    last_input = 0.595
    _, stopping = run(interp, lambda t: None, 400, t0=0.6)
    states = moving + stopping
    assert_within_limits(states)
    kinds = [s.state for s in stopping]
    first_stop = kinds.index("stopping")
    assert 0.6 + first_stop * DT - last_input == pytest.approx(0.05, abs=1.5 * DT)
    assert kinds[-1] == "holding" and "tracking" not in kinds[first_stop:]
    p, v, a = arrays(stopping)
    assert np.all(v[-100:] == 0.0) and np.all(a[-100:] == 0.0)
    assert np.all(p[-100:] == p[-1])
    travelled = np.linalg.norm(p[-1] - p[first_stop])
    assert 0.0 < travelled < 0.01  # braking from 0.14 m/s at 2.5 m/s^2, 50 m/s^3
    assert stopping[-1].source == "hold"
    assert [code for code, _ in interp.take_faults()] == ["stale_input"]


def test_tracking_resumes_after_stale_input_without_a_jump() -> None:
    velocity = np.array([0.05, 0.0, 0.0])
    interp, moving = _moving(velocity, 0.4)
    _, stopped = run(interp, lambda t: None, 300, t0=0.4)
    assert stopped[-1].state == "holding"
    rest = np.array(stopped[-1].position)
    offset = np.array([0.0, 0.004, 0.0])  # the master moved meanwhile

    def new_path(t: float) -> np.ndarray:
        return rest + offset + np.array([0.0, 0.0, -0.04]) * (t - 0.7)

    times, resumed = run(interp, new_path, 800, t0=0.7)
    assert resumed[0].state == "tracking"
    assert_within_limits(moving + stopped + resumed)
    p, _, _ = arrays(resumed)
    error = np.linalg.norm(p - np.array([new_path(t) for t in times]), axis=1)
    assert error[times >= 1.2].max() < 20e-6


def test_mark_stale_stops_at_once_and_resets_the_velocity_estimate() -> None:
    velocity = np.array([0.0, 0.1, 0.0])
    interp, moving = _moving(velocity, 0.4)
    interp.mark_stale()  # e.g. the clutch pedal
    assert interp.state == "stopping"
    _, stopped = run(interp, lambda t: None, 200, t0=0.4)
    assert stopped[-1].state == "holding"
    assert_within_limits(moving + stopped)
    # The master was re-centred while clutched: 3 cm away. The first sample after the clutch
    # has no predecessor, so no velocity is estimated across the jump.
    far = np.array(stopped[-1].position) + np.array([0.03, 0.0, 0.0])
    assert interp.set_target(far, 0.6) == "ok"
    sp = interp.tick(0.6)
    assert sp is not None and sp.state == "tracking"
    _, approach = run(interp, lambda t: far, 400, t0=0.6 + DT)
    assert_within_limits([*stopped, sp, *approach])
    p, _, _ = arrays(approach)
    assert p[:, 0].max() <= far[0] + 1e-9  # no overshoot from a spurious feed-forward


# ============================================================================================
# Ruckig failures
# ============================================================================================


@pytest.mark.parametrize(
    ("limits", "result"),
    [
        (Limits(max_velocity=1e-12), "ErrorTrajectoryDuration"),
        (Limits(max_jerk=1e300), "ErrorExecutionTimeCalculation"),
    ],
)
def test_a_real_ruckig_error_keeps_the_last_setpoint_and_reports_it(
    limits: Limits, result: str
) -> None:
    interp, now = _at_rest()
    arm = interp["right"]
    arm.set_limits(limits)
    goal = P0 + np.array([0.05, 0.0, 0.0])  # far enough for both limits to fail
    for k in range(1, 51):
        t = now + k * DT
        if k % INPUT_EVERY == 1:
            assert interp.set_target("right", goal, t) == "ok"
        sp = interp.tick(t)["right"]
        assert sp is not None
        assert sp.result == result and sp.fault == "ruckig_error"
        assert np.allclose(sp.position, P0, atol=1e-9)
    faults = interp.faults(now + 0.05)
    assert [(f.code, f.severity) for f in faults] == [("ruckig_error", "error")]
    assert result in faults[0].detail and faults[0].count == 50
    assert arm.results[result] == 50


class FailingOtg:
    """Fault injection: a real Ruckig whose ``update`` fails for the chosen control interfaces.

    ``error`` is what a failure returns (a ruckig.Result) or raises (an exception instance).
    """

    def __init__(self, real: ruckig.Ruckig, error: object, fail: set[object]) -> None:
        self.real = real
        self.error = error
        self.fail = fail

    def update(self, inp: ruckig.InputParameter, out: ruckig.OutputParameter) -> object:
        if inp.control_interface in self.fail:
            if isinstance(self.error, BaseException):
                raise self.error
            return self.error
        return self.real.update(inp, out)


_INJECTED = [
    *(getattr(ruckig.Result, n) for n in ruckig.Result.__members__ if n.startswith("Error")),
    ValueError("-101 is not a valid Result."),
    ruckig.RuckigError("[ruckig] target velocity 1 of DoF 0 exceeds its maximum"),
    ruckig.RuckigError("[ruckig] error in step 1, dof: 0 input: ..."),
]
_POSITION = ruckig.ControlInterface.Position
_VELOCITY = ruckig.ControlInterface.Velocity


@pytest.mark.parametrize("error", _INJECTED, ids=lambda e: ruckig_result_name(e))
def test_every_ruckig_error_code_is_handled(error: object, monkeypatch: pytest.MonkeyPatch) -> None:
    name = ruckig_result_name(error)
    assert name in RUCKIG_ERRORS

    # 1. Position control fails from now on: the arm brakes with velocity control, no jump.
    interp, moving = _moving(np.array([0.08, 0.0, 0.04]), 0.4)
    monkeypatch.setattr(interp, "_otg", FailingOtg(interp._otg, error, {_POSITION}))
    _, after = run(interp, lambda t: P0 + np.array([0.08, 0.0, 0.04]) * t, 300, t0=0.4)
    assert after[0].result == name and after[0].fault == "ruckig_error"
    assert after[0].state == "stopping"
    assert after[-1].state == "holding" and after[-1].velocity == (0.0, 0.0, 0.0)
    assert_within_limits(moving + after)
    codes = {code for code, _ in interp.take_faults()}
    assert codes == {"ruckig_error"}
    assert interp.results[name] >= 1

    # 2. Everything fails: hold the last setpoint at once.
    interp, moving = _moving(np.array([0.08, 0.0, 0.04]), 0.4)
    last = moving[-1].position
    monkeypatch.setattr(interp, "_otg", FailingOtg(interp._otg, error, {_POSITION, _VELOCITY}))
    _, held = run(interp, lambda t: P0 + np.array([0.08, 0.0, 0.04]) * t, 50, t0=0.4)
    for k, sp in enumerate(held):
        assert sp.state == "holding" and sp.position == last and sp.velocity == (0.0, 0.0, 0.0)
        if k % INPUT_EVERY == 0:  # each new sample retries Ruckig, which fails again
            assert sp.fault == "ruckig_error" and sp.result == name
        else:
            assert sp.fault is None and sp.result == "Finished"


def test_a_single_failed_update_falls_back_to_the_last_accepted_target(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    interp, moving = _moving(np.array([0.05, 0.05, 0.0]), 0.4)
    real = interp._otg
    calls = {"n": 0}

    class FailOnce:
        def update(self, inp: ruckig.InputParameter, out: ruckig.OutputParameter) -> object:
            calls["n"] += 1
            return (
                ruckig.Result.ErrorSynchronizationCalculation
                if calls["n"] == 1
                else (real.update(inp, out))
            )

    monkeypatch.setattr(interp, "_otg", FailOnce())
    _, after = run(interp, lambda t: P0 + np.array([0.05, 0.05, 0.0]) * t, 100, t0=0.4)
    assert after[0].result == "ErrorSynchronizationCalculation"
    assert after[0].fault == "ruckig_error" and after[0].state == "tracking"
    assert all(s.fault is None and s.state == "tracking" for s in after[1:])
    assert_within_limits(moving + after)


# ============================================================================================
# Trajectories
# ============================================================================================


def _min_jerk_line(a: np.ndarray, b: np.ndarray, duration: float, n: int) -> tuple:
    t = np.linspace(0.0, duration, n)
    s = t / duration
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5
    return t, a + np.outer(shape, b - a)


def test_trajectory_is_followed_within_the_limits_and_ends_holding() -> None:
    interp = Interpolator(arms=("right", "left"))
    right_end, left_end = P0 + np.array([0.03, 0.0, 0.01]), np.array([-0.03, 0.01, -0.02])
    t, right = _min_jerk_line(P0, right_end, 1.0, 60)
    _, left = _min_jerk_line(np.array([-0.04, 0.0, -0.01]), left_end, 1.0, 60)
    start = 0.25
    statuses = interp.set_trajectory(t, np.hstack([right, left]), ("right", "left"), start)
    assert statuses == {"right": "ok", "left": "ok"}
    seen: dict[str, list[SetpointState]] = {"right": [], "left": []}
    for k in range(1600):
        now = start + k * DT
        for arm, sp in interp.tick(now).items():
            assert sp is not None
            seen[arm].append(sp)
    for arm, end, states in (("right", right_end, seen["right"]), ("left", left_end, seen["left"])):
        assert_within_limits(states)
        assert max(s.tracking_error for s in states) < 1e-3, arm
        assert states[0].source == "trajectory" and states[-1].source == "hold"
        assert states[-1].state == "holding"
        assert np.allclose(states[-1].position, end, atol=1e-9)
        done = next(i for i, s in enumerate(states) if s.state == "holding")
        assert 1.0 <= done * DT < 1.2


def test_trajectory_with_bad_waypoints_is_refused_and_changes_nothing() -> None:
    interp, now = _at_rest()
    t, x = _min_jerk_line(P0, np.array([0.0, 0.0, 0.3]), 1.0, 20)
    assert interp.set_trajectory(t, x, ("right",), now) == {"right": "workspace"}
    assert interp["right"].set_trajectory(t[::-1], x, now) == "invalid_input"
    with pytest.raises(ValueError, match=r"shape \(N, 6\)"):
        interp.set_trajectory(t, x, ("right", "left"), now)
    sp = interp.tick(now + DT)["right"]
    assert sp is not None and np.allclose(sp.position, P0, atol=1e-12)
    assert {f.code for f in interp.faults(now)} == {"workspace", "invalid_input"}


def test_arms_are_independent() -> None:
    interp = Interpolator(arms=("right", "left"))
    assert interp.set_target("right", P0, 0.0) == "ok"
    out = interp.tick(DT)
    assert out["left"] is None and out["right"] is not None
    assert interp["left"].state == "idle" and interp["right"].state == "tracking"
    with pytest.raises(KeyError, match="expected one of"):
        interp["middle"]


# ============================================================================================
# Stamp mapping
# ============================================================================================


def test_stamp_mapper_removes_delivery_jitter_and_follows_jumps() -> None:
    rng = np.random.default_rng(0)
    mapper = StampMapper(jump_s=0.02)
    offset = 123.0  # replayed samples: their stamps are from another run
    mapped = []
    for k in range(200):
        stamp = k * 0.005
        delay = 0.0002 + rng.uniform(0.0, 0.002)  # delivery 0.2-2.2 ms
        mapped.append(mapper.map(stamp, stamp + offset + delay) - stamp)
    # Once the shortest delay was seen, every sample maps to stamp + offset + 0.2 ms.
    assert np.ptp(mapped[50:]) < 1e-4 and mapped[-1] == pytest.approx(offset + 0.0002, abs=1e-4)
    # A pause of the replay (delay jumps by 1 s) re-anchors at once instead of looking stale.
    assert mapper.map(1.0, 1.0 + offset + 1.0) == pytest.approx(1.0 + offset + 1.0)
    # Stamps going backwards (a replay that loops) re-anchor too.
    assert mapper.map(0.0, 500.0) == pytest.approx(500.0)


def test_a_stalled_loop_catches_up_through_the_skipped_ticks() -> None:
    velocity = np.array([0.06, 0.0, 0.0])

    def ramp(t: float) -> np.ndarray:
        return P0 + velocity * t

    errors = {}
    for catch_up in (True, False):
        interp, _ = _moving(velocity, 0.5)
        stall = 40  # the loop wakes up 40 periods late
        now = 0.5 + (stall - 1) * DT
        assert interp.set_target(ramp(now), now) == "ok"
        sp = interp.tick(now, steps=stall if catch_up else 1)
        assert sp is not None
        errors[catch_up] = float(np.linalg.norm(np.asarray(sp.position) - ramp(now)))
    assert errors[True] < 10e-6  # on the wall clock, as if no tick had been missed
    assert errors[False] > 0.5 * velocity[0] * 0.039  # one period behind per skipped tick
    with pytest.raises(ValueError, match="steps"):
        ArmInterpolator().tick(0.0, steps=0)


def test_a_master_leaving_the_workspace_stops_the_setpoint_at_the_wall() -> None:
    """Targets are clipped to the box and braked towards a wall: no overshoot past it."""
    interp = ArmInterpolator(LIMITS, 1000.0)
    statuses, states = set(), []
    for k in range(1500):  # 0.2 m/s along x, out of the box at t = 0.5 s
        now = k * DT
        if k % INPUT_EVERY == 0:
            statuses.add(interp.set_target([0.2 * now, 0.0, 0.0], now))
        states.append(interp.tick(now))
    p, _, _ = arrays(states)
    assert statuses == {"ok", "workspace"}
    assert p[:, 0].max() <= DEFAULT_WORKSPACE.maximum[0] + 1e-9
    assert p[-1, 0] > DEFAULT_WORKSPACE.maximum[0] - 1e-3
    assert states[-1].state == "holding"
    assert_within_limits(states)


def test_node_params_defaults_and_errors() -> None:
    from runtime.bus.node import build_params
    from runtime.nodes.interpolator import InterpolatorNode, InterpolatorParams

    assert InterpolatorNode.kind == "interpolator" and InterpolatorNode.Params is InterpolatorParams
    p = build_params(InterpolatorParams, {}, "interp")
    assert (p.rate_hz, p.mode, p.arms) == (1000.0, "teleop", ("right", "left"))
    assert p.limits() == Limits(0.25, 2.5, 50.0)
    assert p.workspace() == DEFAULT_WORKSPACE  # sim.scene's box, as numbers
    bad = {
        "workspace_min": ({"workspace_min": [0.2, 0.0, 0.0]}, r"minimum\[0\]"),
        "arms": ({"arms": ["right", "right"]}, "distinct"),
        "mode": ({"mode": "auto"}, r"interp\.mode"),
        "max_jerk": ({"max_jerk": 0}, r"interp\.max_jerk"),
    }
    for mapping, match in bad.values():
        with pytest.raises(ValueError, match=match):
            build_params(InterpolatorParams, mapping, "interp")
