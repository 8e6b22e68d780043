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
    states = time_normalise(demo.t, demo.states, n) + np.tile(shift, 2)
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
