"""Property tests of the planner contract for every registered planner on random demos."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from runtime.planning import Demonstration, PlanningError, available_planners, get_planner

N_STEPS = 30


@st.composite
def demo_sets(draw: st.DrawFn, timing_spread: float = 1.8) -> list[Demonstration]:
    """M in [2, 6] demos with T_j in [5, 60] samples, D in [1, 6], K in [1, 4], any scale.

    Durations lie within ``timing_spread`` of each other (demonstrations of one task);
    sample times are irregular and start anywhere.
    """
    n_demos = draw(st.integers(2, 6))
    n_dims = draw(st.integers(1, 6))
    n_features = draw(st.integers(1, 4))
    scale = 10.0 ** draw(st.integers(-3, 3))
    base = 10.0 ** draw(st.integers(-1, 1))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    demos = []
    for j in range(n_demos):
        n = draw(st.integers(5, 60))
        steps = rng.uniform(0.2, 1.0, n - 1)
        duration = base * rng.uniform(1.0, timing_spread)
        t0 = draw(st.floats(-10.0, 10.0))
        t = t0 + np.concatenate([[0.0], np.cumsum(steps) * duration / steps.sum()])
        states = scale * np.cumsum(rng.normal(size=(n, n_dims)), axis=0)
        ic = scale * rng.uniform(-1.0, 1.0, n_features)
        demos.append(Demonstration(t, states, ic, {"index": j}))
    return demos


def _planner(name: str):  # type: ignore[no-untyped-def]
    params = (
        {"n_steps": N_STEPS} if "n_steps" in available_planners()[name].param_defaults() else {}
    )
    return get_planner(name, **params), params


def _check(traj, n_dims: int, params: dict[str, int]) -> None:  # type: ignore[no-untyped-def]
    n = traj.states.shape[0]
    assert traj.states.shape == (params.get("n_steps", n), n_dims)
    assert traj.times.shape == (n,)
    assert np.isfinite(traj.states).all() and np.isfinite(traj.times).all()
    assert (np.diff(traj.times) > 0).all() and traj.times[0] >= 0


@pytest.mark.parametrize("name", sorted(available_planners()))
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(demos=demo_sets(), data=st.data())
def test_plan_from_training_condition(
    name: str, demos: list[Demonstration], data: st.DataObject
) -> None:
    planner, params = _planner(name)
    planner.fit(demos)
    j = data.draw(st.integers(0, len(demos) - 1))
    _check(planner.plan(demos[j].initial_condition), demos[0].n_dims, params)


@pytest.mark.parametrize("name", sorted(available_planners()))
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(demos=demo_sets(), data=st.data())
def test_plan_from_any_condition_is_valid_or_planning_error(
    name: str, demos: list[Demonstration], data: st.DataObject
) -> None:
    planner, params = _planner(name)
    planner.fit(demos)
    ics = np.stack([d.initial_condition for d in demos])
    lo, hi = ics.min(axis=0), ics.max(axis=0)
    pad = np.maximum(hi - lo, np.abs(ics).max(axis=0) + 1e-9)
    u = np.array(data.draw(st.lists(st.floats(-1.0, 2.0), min_size=len(lo), max_size=len(lo))))
    query = lo + u * pad
    try:
        traj = planner.plan(query)
    except PlanningError:
        return  # e.g. no demonstration close enough: allowed, but must be a clear error
    _check(traj, demos[0].n_dims, params)


@pytest.mark.parametrize("name", sorted(available_planners()))
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(demos=demo_sets(timing_spread=10.0))
def test_fit_on_any_demos_succeeds_or_raises_planning_error(
    name: str, demos: list[Demonstration]
) -> None:
    planner, params = _planner(name)
    try:
        planner.fit(demos)
    except PlanningError as exc:
        assert str(exc)  # a method may reject a set it cannot handle, with a message
        return
    # A planner that drops demonstrations it cannot align (dtw_lwr's common_step) may have
    # dropped demos[0], whose condition can then lie outside its kernel: plan from one kept.
    first = demos[int(getattr(planner, "kept_", [0])[0])]
    _check(planner.plan(first.initial_condition), first.n_dims, params)
