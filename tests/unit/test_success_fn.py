"""sim.evaluation.task_success_fn: a plan is judged around the held-out trial's true tips."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.planning import Trajectory
from runtime.planning.metrics import time_normalise
from sim.evaluation import task_success_fn
from sim.tasks import generate_demonstrations, task_success


@pytest.fixture(scope="module")
def held_out():
    return generate_demonstrations("looping_two_arms", n_demos=3, seed=0)[1]


def as_plan(demo, n: int = 200, shift=(0.0, 0.0, 0.0)) -> Trajectory:
    """The demonstration itself as a plan, both arms moved by ``shift`` (m)."""
    states = time_normalise(demo.t, demo.states, n)
    states = states + np.tile(shift, states.shape[1] // 3)
    return Trajectory(np.linspace(0.0, demo.duration, n), states)


def test_the_held_out_trial_itself_passes(held_out):
    result = task_success_fn("looping_two_arms")(as_plan(held_out), held_out)
    assert result["success"] and 1.75 <= abs(result["turns"]) <= 2.25


def test_a_loop_around_the_plans_own_left_arm_but_not_the_true_one_fails(held_out):
    # Both planned arms 3 cm off: around its own left arm the loop is perfect ...
    plan = as_plan(held_out, shift=(0.0, 0.03, 0.0))
    own = task_success("looping_two_arms", plan.states[:, :3], plan.states[:, 3:])
    assert own["success"]
    # ... but the true left shaft (the recorded one) is 3 cm away from it: no double loop.
    result = task_success_fn("looping_two_arms")(plan, held_out)
    assert not result["success"] and abs(result["turns"]) < 1.75


@pytest.fixture(scope="module")
def touch():
    return generate_demonstrations("touch_and_return", n_demos=3, seed=0)[0]


def pushed(demo, by: float) -> Trajectory:
    """The touch as a plan, its samples near the contact moved ``by`` (m) away from the
    left tip (negative: into the left instrument)."""
    plan = as_plan(demo)
    left = demo.states[0] + demo.initial_condition
    rel = plan.states - left
    dist = np.linalg.norm(rel, axis=1, keepdims=True)
    near = dist[:, 0] < dist.min() + 0.003
    states = plan.states.copy()
    states[near] += by * rel[near] / dist[near]
    return Trajectory(plan.times, states)


def test_a_penetrating_touch_fails_as_planned_and_passes_once_kept_clear(touch):
    planned, executed = (
        task_success_fn("touch_and_return", 0.006, clearance) for clearance in (None, 0.0004)
    )
    assert planned(as_plan(touch), touch)["success"]
    deep = pushed(touch, -0.001)  # 0.5 mm into the left instrument
    result = planned(deep, touch)
    assert not result["success"] and result["penetration"] > 4e-4
    kept = executed(deep, touch)  # as the executive sends it: kept 0.4 mm from contact
    assert kept["success"] and kept["penetration"] == 0.0 and kept["touch_gap"] <= 1e-3


def test_a_missed_touch_fails_as_planned_and_as_executed(touch):
    missed = pushed(touch, 0.002)  # 2.5 mm short of contact
    for clearance in (None, 0.0004):
        result = task_success_fn("touch_and_return", 0.006, clearance)(missed, touch)
        assert not result["success"] and result["touch_gap"] > 1e-3
