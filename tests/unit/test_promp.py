"""ProMP conditioned on the initial condition, on generated and real (letters2d) data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from plugins.promp import ProMPPlanner, fit_weights, rbf_basis
from runtime.planning import (
    Demonstration,
    NotFittedError,
    PlanningError,
    get_planner,
    normalised_phase,
    resample_normalised,
)
from runtime.planning.conformance import reproduction_error
from runtime.planning.datasets import load_letters


def _spread(demos: list[Demonstration], n: int = 200) -> float:
    """RMS distance of the time-normalised demos from their mean trajectory."""
    x = np.stack([resample_normalised(d, n) for d in demos])
    return float(np.sqrt(np.mean(np.sum((x - x.mean(axis=0)) ** 2, axis=2))))


# -- basis and weights -----------------------------------------------------------------------
def test_rbf_basis_is_normalised() -> None:
    phi = rbf_basis(np.linspace(0.0, 1.0, 37), n_basis=8, width=0.7)
    assert phi.shape == (37, 8) and (phi >= 0).all()
    np.testing.assert_allclose(phi.sum(axis=1), 1.0)
    # Each basis peaks at its own centre.
    peaks = np.argmax(rbf_basis(np.linspace(0.0, 1.0, 8), 8, 0.7), axis=1)
    np.testing.assert_array_equal(peaks, np.arange(8))
    # Very narrow widths stay finite (no 0 / 0).
    assert np.isfinite(rbf_basis(np.array([0.5001]), 4, 1e-4)).all()


def test_fit_weights_approximates_smooth_curve() -> None:
    s = np.linspace(0.0, 1.0, 300)
    y = np.column_stack([np.sin(2 * np.pi * s), s**2])
    phi = rbf_basis(s, 20, 1.0)
    w = fit_weights(phi, y, ridge=1e-8)
    assert w.shape == (20, 2)
    assert np.abs(phi @ w - y).max() < 0.02


def test_fit_weights_fewer_samples_than_basis_functions() -> None:
    s = np.linspace(0.0, 1.0, 4)
    phi = rbf_basis(s, 10, 1.0)
    for ridge in (0.0, 1e-6):
        w = fit_weights(phi, s[:, None], ridge=ridge)
        assert np.isfinite(w).all()
        np.testing.assert_allclose(phi @ w, s[:, None], atol=1e-3)


# -- conditioning ----------------------------------------------------------------------------
def _rms_error(traj_states: np.ndarray, demo: Demonstration) -> float:
    truth = resample_normalised(demo, traj_states.shape[0])
    return float(np.sqrt(np.mean(np.sum((traj_states - truth) ** 2, axis=1))))


def test_reproduces_and_generalises_linear_data(linear_demos: list[Demonstration]) -> None:
    planner = ProMPPlanner().fit(linear_demos)
    assert reproduction_error(planner, linear_demos) < 0.02
    # Leave-one-out: the linear model is learned exactly, the nearest demo is not enough.
    held_out, train = linear_demos[-1], linear_demos[:-1]
    q = held_out.initial_condition
    promp_err = _rms_error(ProMPPlanner().fit(train).plan(q).states, held_out)
    nearest_err = _rms_error(get_planner("nearest").fit(train).plan(q).states, held_out)
    assert promp_err < 0.05 * nearest_err
    assert promp_err < 0.02 * _spread(linear_demos)


def test_plan_is_equivalent_weighted_sum_of_demos(linear_demos: list[Demonstration]) -> None:
    planner = ProMPPlanner(n_basis=12, n_steps=30).fit(linear_demos)
    traj = planner.plan(np.array([0.035, 0.004, -0.006]))
    alpha = traj.diagnostics["weights"]
    assert alpha.shape == (8,) and alpha.sum() == pytest.approx(1.0)
    per_demo = []
    for d in linear_demos:
        w = fit_weights(rbf_basis(normalised_phase(d.t), 12, 1.0), d.states, 1e-6)
        per_demo.append(planner.basis_ @ w)
    np.testing.assert_allclose(traj.states, np.tensordot(alpha, per_demo, axes=1), atol=1e-12)


def test_mean_query_gives_mean_of_fits(linear_demos: list[Demonstration]) -> None:
    planner = ProMPPlanner(n_steps=40).fit(linear_demos)
    q = np.mean([d.initial_condition for d in linear_demos], axis=0)
    traj = planner.plan(q)
    np.testing.assert_allclose(traj.diagnostics["weights"], 1.0 / 8)
    expected = planner.basis_ @ planner.mu_w_.reshape(20, 3)
    np.testing.assert_allclose(traj.states, expected, atol=1e-15)


def test_times_span_mean_duration(linear_demos: list[Demonstration]) -> None:
    traj = ProMPPlanner(n_steps=25).fit(linear_demos).plan(linear_demos[0].initial_condition)
    mean_duration = np.mean([d.duration for d in linear_demos])
    np.testing.assert_allclose(traj.times, np.linspace(0.0, mean_duration, 25))
    assert traj.states.shape == (25, 3)


def test_scale_free_in_initial_condition_units(linear_demos: list[Demonstration]) -> None:
    scaled = [
        Demonstration(d.t, d.states, d.initial_condition * 1e4, d.metadata) for d in linear_demos
    ]
    q = np.array([0.033, -0.002, 0.007])
    a = ProMPPlanner(reg=0.1).fit(linear_demos).plan(q).states
    b = ProMPPlanner(reg=0.1).fit(scaled).plan(q * 1e4).states
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


def test_few_demos_more_features_than_demos() -> None:
    # M = 2 demonstrations, K = 3: Sigma_ini has rank 1; each demo is still reproduced.
    t = np.linspace(0.0, 1.0, 50)
    demos = [
        Demonstration(t, np.column_stack([np.sin(3 * t) + j, t]), [j, 2.0 * j, 0.5]) for j in (0, 1)
    ]
    planner = ProMPPlanner().fit(demos)
    for d in demos:
        err = np.abs(planner.plan(d.initial_condition).states - resample_normalised(d, 200))
        assert err.max() < 0.02
    assert np.isfinite(planner.plan([5.0, -3.0, 1.0]).states).all()


def test_identical_initial_conditions_give_the_mean() -> None:
    t = np.linspace(0.0, 1.0, 30)
    demos = [Demonstration(t, np.column_stack([t * j, -t]), [1.0, 1.0]) for j in range(3)]
    planner = ProMPPlanner(n_steps=30).fit(demos)
    a, b = planner.plan([1.0, 1.0]).states, planner.plan([-4.0, 9.0]).states
    np.testing.assert_allclose(a, b)
    np.testing.assert_allclose(a[:, 0], t * 1.0, atol=1e-3)  # mean of 0, t, 2t


def test_conditional_std(linear_demos: list[Demonstration]) -> None:
    # Linear data: the initial condition explains everything, so the std vanishes (up to
    # the regularisation: std ~ sqrt(reg) * spread).
    std = (
        ProMPPlanner(reg=1e-8).fit(linear_demos).plan(np.array([0.03, 0.0, 0.0])).diagnostics["std"]
    )
    assert std.shape == (200, 3) and std.max() < 1e-3 * _spread(linear_demos)
    # Offsets independent of the initial condition: the std is their spread.
    t = np.linspace(0.0, 2.0, 40)
    rng = np.random.default_rng(1)
    demos = [
        Demonstration(t, np.column_stack([t + rng.normal(0, 0.5), t]), rng.normal(size=2))
        for _ in range(30)
    ]
    std = ProMPPlanner(reg=0.0).fit(demos).plan(np.zeros(2)).diagnostics["std"]
    offsets = np.array([d.states[0, 0] for d in demos])
    residual = (
        offsets
        - np.column_stack([np.ones(30), [d.initial_condition for d in demos]])
        @ (
            np.linalg.lstsq(
                np.column_stack([np.ones(30), [d.initial_condition for d in demos]]),
                offsets,
                rcond=None,
            )[0]
        )
    )
    np.testing.assert_allclose(std[:, 0], np.sqrt(np.mean(residual**2)), rtol=1e-3)
    np.testing.assert_allclose(std[:, 1], 0.0, atol=1e-6)


def test_plan_does_not_mutate_learned_state(linear_demos: list[Demonstration]) -> None:
    planner = ProMPPlanner().fit(linear_demos)
    before = {k: np.copy(v) for k, v in planner.learned_state().items()}
    traj = planner.plan(linear_demos[2].initial_condition)
    traj.diagnostics["std"][...] = -1.0
    planner.plan(np.array([0.0, 0.1, 0.2]))
    for key, value in planner.learned_state().items():
        np.testing.assert_array_equal(value, before[key], err_msg=key)


@pytest.mark.parametrize(
    ("params", "name"),
    [
        ({"n_basis": 1}, "n_basis"),
        ({"n_basis": 4.5}, "n_basis"),
        ({"width": 0.0}, "width"),
        ({"ridge": -1e-3}, "ridge"),
        ({"reg": float("inf")}, "reg"),
        ({"n_steps": 1}, "n_steps"),
        ({"reg": "big"}, "reg"),
    ],
)
def test_parameter_validation(params: dict[str, object], name: str) -> None:
    with pytest.raises(ValueError, match=f"parameter {name}"):
        ProMPPlanner(**params)  # type: ignore[arg-type]


def test_errors(linear_demos: list[Demonstration]) -> None:
    with pytest.raises(NotFittedError):
        ProMPPlanner().plan(np.zeros(3))
    with pytest.raises(PlanningError, match=r"need at least 2 demonstration\(s\), got 1"):
        ProMPPlanner().fit(linear_demos[:1])
    with pytest.raises(PlanningError, match="initial_condition: 1 NaN"):
        ProMPPlanner().fit(linear_demos).plan([0.0, np.nan, 0.0])


# -- real human data: letters2d, leave-one-out -----------------------------------------------
def _loo_errors(demos: list[Demonstration], n: int = 200) -> dict[str, np.ndarray]:
    """Per-step error ||plan - held-out demo|| (n,) averaged over the held-out demos."""
    errors: dict[str, list[np.ndarray]] = {"mean": [], "nearest": [], "promp": []}
    for i, held_out in enumerate(demos):
        train = demos[:i] + demos[i + 1 :]
        truth = resample_normalised(held_out, n)
        q = held_out.initial_condition
        plans = {
            "mean": np.mean([resample_normalised(d, n) for d in train], axis=0),
            "nearest": get_planner("nearest", n_steps=n).fit(train).plan(q).states,
            "promp": get_planner("promp", n_steps=n).fit(train).plan(q).states,
        }
        for key, plan in plans.items():
            errors[key].append(np.linalg.norm(plan - truth, axis=1))
    return {key: np.mean(value, axis=0) for key, value in errors.items()}


@pytest.mark.parametrize("letter", ["A", "S"])
def test_letters_leave_one_out(letters_dir: Path, letter: str) -> None:
    demos = load_letters(letters_dir, letter)
    extent = float(np.linalg.norm(np.ptp(np.concatenate([d.states for d in demos]), axis=0)))
    err = _loo_errors(demos)
    mean_err = {key: float(value.mean()) for key, value in err.items()}
    # Measured (full set): A mean 1.19, nearest 1.36, promp 1.35; S 1.28, 1.72, 1.39; extent ~20.
    for key in ("nearest", "promp"):
        assert np.isfinite(mean_err[key]) and mean_err[key] < 0.1 * extent, (key, mean_err)
    # Conditioning on the start point pays off at the start (first 5 % of the motion) ...
    start = slice(0, 10)
    assert err["promp"][start].mean() < 0.5 * err["mean"][start].mean(), mean_err
    assert err["promp"][start].mean() < err["nearest"][start].mean(), mean_err
    # ... but the start point predicts little of the rest of a letter: ProMP does not beat
    # the mean of the demos over the whole letter, it stays within 20 % of it.
    assert mean_err["promp"] < 1.2 * mean_err["mean"], mean_err
