"""The mean baseline: the time-normalised mean, whatever the query; the conformance check
holds a planner that says it ignores the initial condition to that."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from plugins.mean import MeanPlanner
from runtime.planning import (
    Demonstration,
    PlanningError,
    Trajectory,
    get_planner,
    resample_normalised,
)
from runtime.planning.conformance import check_planner


def test_the_plan_is_the_time_normalised_mean(linear_demos: list[Demonstration]) -> None:
    planner = get_planner("mean", n_steps=40).fit(linear_demos)
    assert isinstance(planner, MeanPlanner)
    expected = np.mean([resample_normalised(d, 40) for d in linear_demos], axis=0)
    for query in (linear_demos[0].initial_condition, np.array([5.0, -3.0, 1.0])):
        traj = planner.plan(query)
        np.testing.assert_allclose(traj.states, expected)
        assert traj.times[-1] == pytest.approx(np.mean([d.duration for d in linear_demos]))
    with pytest.raises(PlanningError, match="length 2"):
        planner.plan(np.zeros(2))


class VaryingMean(MeanPlanner):
    """Says it ignores the initial condition, but does not."""

    name = "varying_mean"

    def plan(self, initial_condition: Any) -> Trajectory:
        traj = super().plan(initial_condition)
        shifted = traj.states + float(np.sum(initial_condition))
        return Trajectory(traj.times, shifted, traj.diagnostics)


def test_conformance_catches_a_planner_that_does_not_ignore_the_query(register_planner) -> None:
    register_planner("varying_mean", VaryingMean)
    failures = check_planner("varying_mean")
    assert any("plans differ between queries" in f for f in failures), failures
