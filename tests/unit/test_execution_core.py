"""The pure core of autonomous execution (sim.execution) and the interpolator's stop/busy API."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.control.interpolation import Interpolator, Limits
from sim.execution import (
    coverage_radius,
    judge,
    path_deviation,
    placement_trajectory,
    random_initial_conditions,
    start_tips,
    time_scale,
)
from sim.tasks import IC_NOMINAL, generate_demonstrations, split_states, task_success

LIMITS = Limits(0.25, 2.5, 50.0)


def _arc(n: int = 200, duration: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0.0, duration, n)
    u = t / duration
    states = 0.03 * np.column_stack([np.sin(np.pi * u), 1 - np.cos(np.pi * u), u])
    return t, states


def test_time_scale_reaches_the_target_within_the_limits() -> None:
    t, x = _arc()
    plan = time_scale(t, x, 2.0, LIMITS, knot_spacing_s=0.0)
    assert plan.duration == pytest.approx(2.0)
    assert plan.limited_by is None
    assert plan.times[0] == 0.0 and plan.times[-1] == pytest.approx(2.0)
    np.testing.assert_allclose(plan.states[0], x[0], atol=1e-9)
    np.testing.assert_allclose(plan.states[-1], x[-1], atol=1e-9)
    v = np.abs(np.diff(plan.states, axis=0) / np.diff(plan.times)[:, None]).max()
    assert v <= 0.9 * LIMITS.max_velocity
    assert plan.peaks["velocity"] == pytest.approx(v, rel=0.05)


def test_time_scale_runs_as_fast_as_the_limits_allow() -> None:
    t, x = _arc()
    plan = time_scale(t, x, 0.05, LIMITS, limit_fraction=0.9)
    assert plan.limited_by in ("velocity", "acceleration", "jerk")
    assert plan.duration == pytest.approx(plan.limit_duration) and plan.duration > 0.05
    assert plan.peaks["velocity"] <= 0.9 * LIMITS.max_velocity * (1 + 1e-9)
    assert plan.peaks["acceleration"] <= 0.9 * LIMITS.max_acceleration * (1 + 1e-9)
    assert plan.peaks["jerk"] <= 0.9 * LIMITS.max_jerk * (1 + 1e-9)
    bound = {"velocity": 0.225, "acceleration": 2.25, "jerk": 45.0}[plan.limited_by]
    assert plan.peaks[plan.limited_by] == pytest.approx(bound)


def test_time_scale_smooths_noise_but_keeps_the_path() -> None:
    t, x = _arc()
    noisy = x + np.random.default_rng(0).normal(0, 2e-4, x.shape)
    exact = time_scale(t, noisy, 2.0, LIMITS, knot_spacing_s=0.0)
    smooth = time_scale(t, noisy, 2.0, LIMITS, knot_spacing_s=0.2)
    assert smooth.peaks["jerk"] < exact.peaks["jerk"] / 5
    assert exact.fit_error_m < 1e-12 and smooth.fit_error_m < 1e-3


@pytest.mark.parametrize(
    ("times", "states", "message"),
    [
        (np.array([0.0]), np.zeros((1, 3)), "N >= 2"),
        (np.array([0.0, 0.0, 1.0]), np.zeros((3, 3)), "strictly increase"),
        (np.array([0.0, 1.0]), np.array([[0, 0, np.nan], [0, 0, 0]]), "NaN"),
    ],
)
def test_time_scale_refuses_bad_plans(times: np.ndarray, states: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        time_scale(times, states, 1.0, LIMITS)


def test_start_tips_follow_the_initial_condition_and_refuse_outside_the_scene() -> None:
    right, left = start_tips("touch_and_return", IC_NOMINAL)
    np.testing.assert_allclose(left - right, IC_NOMINAL, atol=1e-12)
    with pytest.raises(ValueError, match="workspace"):
        start_tips("touch_and_return", [-0.5, 0.0, 0.0])


def test_placement_trajectory_is_clear_and_ends_at_the_start() -> None:
    here = (np.array([0.04, 0.0, 0.02]), np.array([-0.03, 0.0, -0.01]))
    goal = start_tips("looping_single_arm", IC_NOMINAL + 0.01)
    times, states, path = placement_trajectory(here, goal, clearance=0.002)
    assert states.shape == (len(times), 6)
    np.testing.assert_allclose(states[0], np.concatenate(here), atol=1e-12)
    np.testing.assert_allclose(states[-1], np.concatenate(goal), atol=1e-12)
    assert path.min_clearance >= 0.002 and times[-1] == pytest.approx(path.duration)


def test_random_initial_conditions_lie_in_the_coverage() -> None:
    ics = np.array([d.initial_condition for d in generate_demonstrations("touch_and_return")])
    radius = coverage_radius(ics)
    drawn = random_initial_conditions(ics, 20, seed=3)
    assert drawn.shape == (20, 3)
    nearest = np.linalg.norm(drawn[:, None] - ics[None], axis=2).min(axis=1)
    assert (nearest <= radius).all()
    assert ((drawn >= ics.min(axis=0)) & (drawn <= ics.max(axis=0))).all()
    np.testing.assert_array_equal(drawn, random_initial_conditions(ics, 20, seed=3))


def test_path_deviation_is_the_distance_to_the_polyline() -> None:
    line = np.column_stack([np.linspace(0, 0.1, 11), np.zeros(11), np.zeros(11)])
    points = np.array([[0.05, 0.001, 0.0], [0.02, 0.0, -0.002], [-0.003, 0.0, 0.0]])
    np.testing.assert_allclose(path_deviation(points, line), [0.001, 0.002, 0.003], atol=1e-12)


def test_judge_a_perfect_execution_of_a_demonstration() -> None:
    demo = generate_demonstrations("looping_two_arms", 1, seed=2)[0]
    plan = time_scale(demo.t, demo.states, 5.0, LIMITS, knot_spacing_s=0.0)
    right, left = split_states("looping_two_arms", plan.states, demo.initial_condition)
    result = judge("looping_two_arms", plan, ("right", "left"), right, left, 5.1, 6.0)
    expected = task_success("looping_two_arms", right, left)
    assert result["success"] == expected["success"]
    assert result["deviation_max_m"] < 1e-9
    assert result["completion_ratio"] == pytest.approx(5.1 / 6.0)
    assert result["within_time"] is False  # 85 % > 80 %
    assert result["min_distance_m"] == pytest.approx(expected["min_distance"])


def test_emergency_stop_brakes_every_arm_with_the_brake_limits() -> None:
    core = Interpolator(("right", "left"), LIMITS, 1000.0, horizon_s=0.08)
    t = np.linspace(0.0, 2.0, 201)
    x = np.column_stack([0.1 * t / 2 - 0.05, np.zeros_like(t), np.zeros_like(t)])
    core.set_trajectory(t, np.hstack([x, x + np.array([0, 0.03, 0])]), ("right", "left"), 0.0)
    now = 0.0
    for _ in range(800):
        now += 0.001
        core.tick(now)
    assert core.busy
    brake = Limits(0.25, 10.0, 1000.0)
    core.emergency_stop(brake)
    assert not core.busy
    ticks = 0
    while not core.at_rest:
        now += 0.001
        states = core.tick(now)
        ticks += 1
        assert ticks < 100, "did not come to rest within 100 ms"
    assert all(np.linalg.norm(s.velocity) == 0.0 for s in states.values() if s is not None)
    core.release(LIMITS)
    assert core["right"].limits == LIMITS


def test_keep_clearance_stops_a_touch_short_of_contact_and_leaves_the_rest() -> None:
    from sim.execution import keep_clearance
    from sim.scene import DEFAULT_SCENE, NOMINAL_LEFT_TIP, shaft_axis_distances

    left = NOMINAL_LEFT_TIP
    z = np.linspace(0.03, left[2] + 0.001, 60)  # down onto the left tip, 1 mm into contact
    right = np.c_[np.full(60, left[0]), np.zeros(60), z]
    held = np.tile(left, (60, 1))
    contact = 2.0 * DEFAULT_SCENE.shaft_radius
    assert shaft_axis_distances(right, held).min() < contact  # the plan would be refused
    out, n = keep_clearance(right, ("right",), left, 0.0004)
    after = shaft_axis_distances(out, held)
    assert n > 0
    assert after.min() >= contact + 0.0004 - 1e-7  # 0.4 mm short of contact, no closer
    assert after.min() <= contact + 0.0006  # and still a touch (within 1 mm of contact)
    far = shaft_axis_distances(right, held) >= contact + 0.0004
    np.testing.assert_array_equal(out[far], right[far])  # the rest of the plan unchanged
    # two arms: the left columns move with the plan and are never changed
    both = np.c_[right, held]
    out2, n2 = keep_clearance(both, ("right", "left"), left, 0.0004)
    assert n2 == n
    np.testing.assert_array_equal(out2[:, 3:], held)
    np.testing.assert_allclose(out2[:, :3], out)
