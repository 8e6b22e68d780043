"""Every registered planner passes the conformance check, and the check catches faults."""

from __future__ import annotations

from importlib.metadata import distribution
from typing import Any

import numpy as np
import pytest

from runtime.planning import (
    ENTRY_POINT_GROUP,
    Planner,
    Trajectory,
    available_planners,
    broken_planners,
    check_number,
    get_planner,
    resample_normalised,
    validate_demonstrations,
)
from runtime.planning.conformance import check_planner, make_linear_demos


@pytest.mark.parametrize("name", sorted(available_planners()))
def test_registered_planner_conforms(name: str) -> None:
    assert check_planner(name) == []


def test_every_planner_of_this_project_loads() -> None:
    declared = {
        ep.name for ep in distribution("lfd-surgical").entry_points if ep.group == ENTRY_POINT_GROUP
    }
    assert {"nearest", "promp"} <= declared
    assert declared <= set(available_planners()), f"failed to load: {broken_planners()}"


def test_linear_demos_are_linear_with_varied_timing(linear_demos: list[Any]) -> None:
    durations = {round(d.duration, 6) for d in linear_demos}
    lengths = {d.n_samples for d in linear_demos}
    assert len(durations) == len(lengths) == 8
    assert any(not np.allclose(np.diff(d.t), np.diff(d.t)[0]) for d in linear_demos)
    # At every normalised time, the states are an affine function of the initial condition.
    x = np.stack([resample_normalised(d, 50) for d in linear_demos]).reshape(8, -1)
    design = np.column_stack([np.ones(8), [d.initial_condition for d in linear_demos]])
    coef, *_ = np.linalg.lstsq(design, x, rcond=None)
    assert np.abs(design @ coef - x).max() < 1e-3 * np.ptp(x)
    assert np.ptp(x[:, 2::3]) > 1e-3  # the offsets do vary with the initial condition
    same = make_linear_demos(vary_timing=False)
    assert {d.n_samples for d in same} == {150}


class AffinePlanner(Planner):
    """A conforming third-party planner: least-squares affine map from xi_ini to the states."""

    name = "affine"

    def __init__(self, n_steps: int = 50) -> None:
        self.n_steps = check_number("n_steps", n_steps, low=2, integer=True)

    def fit(self, demos):  # type: ignore[no-untyped-def]
        validate_demonstrations(demos)
        x = np.stack([resample_normalised(d, self.n_steps).ravel() for d in demos])
        design = np.column_stack([np.ones(len(demos)), [d.initial_condition for d in demos]])
        self.coef_, *_ = np.linalg.lstsq(design, x, rcond=None)
        self.duration_ = float(np.mean([d.duration for d in demos]))
        self.n_features_ = int(design.shape[1] - 1)
        self.n_dims_ = int(demos[0].n_dims)
        return self

    def _states(self, query: np.ndarray) -> np.ndarray:
        return (np.concatenate([[1.0], query]) @ self.coef_).reshape(self.n_steps, self.n_dims_)

    def plan(self, initial_condition):  # type: ignore[no-untyped-def]
        self.check_fitted()
        query = self.check_query(initial_condition, self.n_features_)
        times = np.linspace(0.0, self.duration_, self.n_steps)
        return Trajectory(times, self._states(query), {"plan_ms": 0.0})


class ReturnsNone(AffinePlanner):
    def fit(self, demos):  # type: ignore[no-untyped-def]
        super().fit(demos)


class NoFitCheck(AffinePlanner):
    def plan(self, initial_condition):  # type: ignore[no-untyped-def]
        return Trajectory(np.arange(2.0), np.zeros((2, 3)), {"plan_ms": 0.0})


class Counts(AffinePlanner):
    def plan(self, initial_condition):  # type: ignore[no-untyped-def]
        self.calls_ = getattr(self, "calls_", 0) + 1
        return super().plan(initial_condition)


class Noisy(AffinePlanner):
    def plan(self, initial_condition):  # type: ignore[no-untyped-def]
        traj = super().plan(initial_condition)
        noise = np.random.default_rng().normal(0.0, 1e-9, traj.states.shape)
        return Trajectory(traj.times, traj.states + noise, traj.diagnostics)


class SharesArrays(AffinePlanner):
    def fit(self, demos):  # type: ignore[no-untyped-def]
        super().fit(demos)
        self.cached_ = np.zeros((self.n_steps, self.n_dims_))
        return self

    def plan(self, initial_condition):  # type: ignore[no-untyped-def]
        self.check_fitted()
        query = self.check_query(initial_condition, self.n_features_)
        self.cached_ += self._states(query) - self.cached_  # in place: returns its own array
        times = np.linspace(0.0, self.duration_, self.n_steps)
        return Trajectory(times, self.cached_, {"plan_ms": 0.0})


class NoQueryCheck(AffinePlanner):
    def plan(self, initial_condition):  # type: ignore[no-untyped-def]
        self.check_fitted()
        query = np.resize(np.nan_to_num(np.ravel(initial_condition)), self.n_features_)
        times = np.linspace(0.0, self.duration_, self.n_steps)
        return Trajectory(times, self._states(query), {"plan_ms": 0.0})


class IgnoresInitialCondition(AffinePlanner):
    def _states(self, query: np.ndarray) -> np.ndarray:
        return super()._states(np.zeros_like(query))


class WrongLength(AffinePlanner):
    def plan(self, initial_condition):  # type: ignore[no-untyped-def]
        traj = super().plan(initial_condition)
        return Trajectory(traj.times[:-1], traj.states[:-1], traj.diagnostics)


class Unsaveable(AffinePlanner):
    def fit(self, demos):  # type: ignore[no-untyped-def]
        super().fit(demos)
        self.demos_ = list(demos)
        return self


class NoPlanTime(AffinePlanner):
    def plan(self, initial_condition):  # type: ignore[no-untyped-def]
        traj = super().plan(initial_condition)
        return Trajectory(traj.times, traj.states)


def test_conforming_third_party_planner_is_found_and_passes(register_planner: Any) -> None:
    register_planner("affine", AffinePlanner)
    assert available_planners()["affine"] is AffinePlanner
    assert isinstance(get_planner("affine", n_steps=20), AffinePlanner)
    assert check_planner("affine") == []
    assert check_planner("affine", make_linear_demos(n_demos=5, n_dims=4, n_features=2)) == []


@pytest.mark.parametrize(
    ("cls", "label", "phrase"),
    [
        (ReturnsNone, "fit", "did not return self"),
        (NoFitCheck, "not fitted", "returned instead of raising NotFittedError"),
        (Counts, "purity", "plan changed learned state ['calls_']"),
        (Noisy, "determinism", "two plan() calls"),
        (SharesArrays, "purity", "shared arrays"),
        (NoQueryCheck, "bad query", "length 4 query was accepted"),
        (IgnoresInitialCondition, "reproduction", "of the demos' RMS spread"),
        (WrongLength, "output", "plan has 49 steps, n_steps = 50"),
        (Unsaveable, "save/load", "cannot be saved"),
        (NoPlanTime, "output", "no plan_ms"),
    ],
)
def test_check_catches_faults(
    register_planner: Any, cls: type[Planner], label: str, phrase: str
) -> None:
    register_planner(cls.name, cls)
    failures = check_planner(cls.name)
    hits = [f for f in failures if f.startswith(f"{label}:") and phrase in f]
    assert hits, failures


def test_check_reports_construction_failure() -> None:
    (failure,) = check_planner("no_such_planner")
    assert failure.startswith("construct:") and "unknown planner" in failure
    (failure,) = check_planner("nearest", n_steps=0)
    assert "parameter n_steps" in failure


def test_check_passes_parameters_through() -> None:
    assert check_planner("promp", n_basis=8, n_steps=30) == []
    assert check_planner("nearest", reproduction_rtol=1e-12) == []
