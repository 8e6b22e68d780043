"""The dtw_lwr planner: Algorithm 1 end to end, learned state, diagnostics and bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from plugins.dtw_lwr import DTWLWRPlanner, align
from runtime.planning import (
    Demonstration,
    NotFittedError,
    Planner,
    PlanningError,
    get_planner,
)


def warp(s: np.ndarray, a: float) -> np.ndarray:
    """A monotone time warp of [0, 1] onto itself (a in (-1, 1))."""
    return s + a * np.sin(2.0 * np.pi * s) / (2.0 * np.pi)


def motion(u: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """Touch and return: the tip goes to xi and back, with a small loop on the way (metres)."""
    bump = np.sin(np.pi * u) ** 2
    loop = 0.005 * np.column_stack([np.sin(4 * np.pi * u), 1 - np.cos(4 * np.pi * u), 0 * u])
    return bump[:, None] * xi + loop


def touch_demos(
    n_demos: int = 8, seed: int = 0, same_ic: bool = False, warp_size: float = 0.5
) -> list[Demonstration]:
    """Demonstrations with their own duration (2-3 s), sample rate (40-120 Hz) and warp."""
    rng = np.random.default_rng(seed)
    demos = []
    for j in range(n_demos):
        xi = np.array([0.03, 0.01, 0.0])
        if not same_ic:
            xi = xi + rng.uniform(-0.01, 0.01, 3)
        duration, rate = rng.uniform(2.0, 3.0), rng.uniform(40.0, 120.0)
        t = np.linspace(0.0, duration, round(duration * rate) + 1) + rng.uniform(0.0, 9.0)
        u = warp((t - t[0]) / duration, rng.uniform(-warp_size, warp_size))
        demos.append(Demonstration(t, motion(u, xi), xi, {"name": f"touch[{j}]"}))
    return demos


def curve_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Time-free distance of two curves: mean nearest-point distance, both ways."""
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    return 0.5 * float(d.min(axis=1).mean() + d.min(axis=0).mean())


def jerk(states: np.ndarray) -> float:
    """Mean norm of the third difference (per sample)."""
    return float(np.mean(np.linalg.norm(np.diff(states, 3, axis=0), axis=1)))


@pytest.fixture(scope="module")
def demos() -> list[Demonstration]:
    return touch_demos()


#: Eq. 11 at every step over every demonstration (no tuning, no per-step shrinkage).
EQ11 = {"d": "diameter", "reg": 1e-3, "blend": False}


@pytest.fixture(scope="module")
def fitted(demos: list[Demonstration]) -> DTWLWRPlanner:
    return DTWLWRPlanner(n_steps=120, **EQ11).fit(demos)


# -- parameters -----------------------------------------------------------------------------
def test_registered_with_its_defaults() -> None:
    planner = get_planner("dtw_lwr")
    assert isinstance(planner, DTWLWRPlanner)
    assert planner.get_params() == {
        "n_steps": 200,
        "d": "cv",
        "max_iter": 10,
        "tol": 1.0,
        "smoother_bandwidth": 2.0,
        "warp_smoothing": 3.0,
        "reg": "cv",
        "metric": "euclidean",
        "demo_bandwidth": 2.0,
        "time_mode": "resample",
        "recentre": True,
        "strict": False,
        "sign": "plus",
        "blend": True,
        "condition": False,
        "anchor": "cv",
        "frame": "cv",
    }


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"n_steps": 2}, "n_steps"),
        ({"n_steps": 10.5}, "n_steps"),
        ({"d": 0.0}, "parameter d"),
        ({"d": -1.0}, "parameter d"),
        ({"d": float("nan")}, "parameter d"),
        ({"d": "auto"}, "parameter d"),
        ({"reg": "diameter"}, "parameter reg"),
        ({"time_mode": "uniform"}, "time_mode"),
        ({"sign": "-"}, "sign"),
        ({"recentre": 1}, "recentre"),
        ({"blend": "yes"}, "blend"),
        ({"max_iter": 0}, "max_iter"),
        ({"tol": -1.0}, "tol"),
        ({"smoother_bandwidth": 0.0}, "smoother_bandwidth"),
        ({"warp_smoothing": -0.5}, "warp_smoothing"),
        ({"reg": -1e-3}, "reg"),
        ({"reg": True}, "reg"),
        ({"metric": "cosine"}, "metric"),
    ],
)
def test_bad_parameters_are_rejected_in_init(params: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        DTWLWRPlanner(**params)


# -- learning -------------------------------------------------------------------------------
def test_fit_returns_self_and_sets_the_learned_state(demos: list[Demonstration]) -> None:
    planner = DTWLWRPlanner(n_steps=120)
    assert planner.fit(demos) is planner
    m, n, d = len(demos), 120, 3
    np.testing.assert_array_equal(planner.kept_, np.arange(m))
    assert planner.dropped_ == []
    assert planner.reference_.shape == (n, 2 * d)
    assert len(planner.paths_) == m
    for path in planner.paths_:
        assert tuple(path[0]) == (0, 0) and path[-1, 0] == n - 1
        assert {tuple(s) for s in np.diff(path, axis=0).tolist()} <= {(1, 1), (2, 1), (1, 2)}
        assert path[-1, 1] == n - 1  # resampled to N samples over its own duration
    assert planner.tau_.shape == (m, n)
    np.testing.assert_allclose(planner.tau_[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(planner.tau_[:, -1], [x.duration for x in demos], rtol=1e-12)
    assert (np.diff(planner.tau_, axis=1) > 0).all()
    assert planner.normalised_.shape == (m, n, d)
    np.testing.assert_allclose(planner.normalised_[:, 0], [x.states[0] for x in demos])
    np.testing.assert_allclose(planner.normalised_[:, -1], [x.states[-1] for x in demos])
    np.testing.assert_array_equal(planner.initial_conditions_, [x.initial_condition for x in demos])
    np.testing.assert_allclose(planner.durations_, [x.duration for x in demos])
    assert planner.dtw_costs_.shape == (m,)
    assert planner.time_step_ == pytest.approx(np.median(planner.durations_) / (n - 1))
    assert 1 <= planner.n_iter_ <= planner.max_iter
    assert isinstance(planner.converged_, bool)
    assert planner.d_ in planner.cv_d_grid_ and planner.reg_ in planner.cv_reg_grid_
    assert planner.cv_errors_.shape == (len(planner.cv_d_grid_), len(planner.cv_reg_grid_))
    assert planner.blend_.shape == (n,)
    assert (planner.blend_ >= 0).all() and (planner.blend_ <= 1).all()
    ics = planner.initial_conditions_
    diameter = max(np.linalg.norm(a - b) for a in ics for b in ics)
    fixed = DTWLWRPlanner(n_steps=120, d="diameter").fit(demos)
    assert fixed.d_ == pytest.approx(diameter)
    assert list(fixed.cv_d_grid_) == [fixed.d_]  # only reg (and the shrinkage) tuned


def test_alignment_undoes_the_time_warps() -> None:
    demos = touch_demos(n_demos=6, seed=3, same_ic=True, warp_size=0.6)
    result = align(demos, n_steps=150)
    uniform = np.stack(
        [
            np.column_stack(
                [
                    np.interp(np.linspace(0, 1, 150), (d.t - d.t[0]) / d.duration, s)
                    for s in d.states.T
                ]
            )
            for d in demos
        ]
    )

    def spread(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum((x - x.mean(axis=0)) ** 2, axis=2))))

    assert spread(result.normalised) < 0.15 * spread(uniform)
    # The reference follows the common curve, with its velocity in units per second.
    velocity = np.gradient(result.reference[:, :3], result.time_step, axis=0)
    np.testing.assert_allclose(
        result.reference[:, 3:], velocity, atol=0.05 * np.abs(velocity).max()
    )


def uniform_phase(demo: Demonstration, n: int) -> np.ndarray:
    """The demonstration read at n uniform phases (eq. 3 without DTW), shape (n, D)."""
    s = (demo.t - demo.t[0]) / demo.duration
    grid = np.linspace(0.0, 1.0, n)
    return np.column_stack([np.interp(grid, s, x) for x in demo.states.T])


def test_time_normalised_demonstrations_have_no_staircase() -> None:
    # Eq. 6 adds a cost per reached cell, so its paths zigzag with (2,1) and (1,2) steps.
    # Reading each demonstration at its interpolated time map leaves no repeated samples,
    # and the monotone smoothing of the time map (default 3 steps) removes the wobble.
    demos = touch_demos(n_demos=6, seed=4, warp_size=0.5)
    raw = DTWLWRPlanner(n_steps=150, warp_smoothing=0.0).fit(demos)
    smooth = DTWLWRPlanner(n_steps=150).fit(demos)
    steps = np.vstack([np.diff(p, axis=0) for p in raw.paths_])
    assert (steps != 1).any(axis=1).mean() > 0.3  # many skipping steps
    for planner in (raw, smooth):
        for x in planner.normalised_:
            assert (np.linalg.norm(np.diff(x, axis=0), axis=1) > 0).all()  # no repeated sample
    for x_raw, x_smooth in zip(raw.normalised_, smooth.normalised_, strict=True):
        assert jerk(x_smooth) < 0.1 * jerk(x_raw)
    traj = smooth.plan(demos[0].initial_condition)
    assert jerk(traj.states) < 3.0 * jerk(uniform_phase(demos[0], 150))


def test_leave_one_out_generalises_to_a_new_initial_condition() -> None:
    demos = touch_demos(n_demos=9, seed=5)
    errors, baseline = [], []
    for k in range(len(demos)):
        planner = DTWLWRPlanner(n_steps=150, **EQ11).fit(demos[:k] + demos[k + 1 :])
        traj = planner.plan(demos[k].initial_condition)
        errors.append(curve_distance(traj.states, demos[k].states))
        baseline.append(curve_distance(planner.normalised_.mean(axis=0), demos[k].states))
        # The plan touches the new point (the motion passes through xi at mid-course).
        miss = np.linalg.norm(traj.states - demos[k].initial_condition, axis=1).min()
        mean = planner.normalised_.mean(axis=0)
        assert miss < 2e-3
        assert miss < 0.25 * np.linalg.norm(mean - demos[k].initial_condition, axis=1).min()
    assert np.mean(errors) < 0.25 * np.mean(baseline)
    assert np.mean(errors) < 1e-3  # metres


def test_data_in_other_units_gives_the_same_plan_in_those_units(
    demos: list[Demonstration],
) -> None:
    scaled = [Demonstration(d.t, 1000.0 * d.states, 1000.0 * d.initial_condition) for d in demos]
    query = np.mean([d.initial_condition for d in demos], axis=0) + 0.002
    plan_m = DTWLWRPlanner(n_steps=120).fit(demos).plan(query)  # tuned: scale-free too
    plan_mm = DTWLWRPlanner(n_steps=120).fit(scaled).plan(1000.0 * query)
    np.testing.assert_allclose(plan_mm.states, 1000.0 * plan_m.states, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(plan_mm.times, plan_m.times)


def test_identical_initial_conditions_plan_the_mean_and_save(tmp_path: Path) -> None:
    demos = touch_demos(n_demos=4, seed=6, same_ic=True)
    planner = DTWLWRPlanner(n_steps=50, frame="absolute").fit(demos)
    assert planner.d_ == np.finfo(np.float64).max
    traj = planner.plan(demos[0].initial_condition + 0.05)  # anywhere: unbounded radius
    np.testing.assert_allclose(traj.diagnostics["weights"], 0.25)
    np.testing.assert_allclose(traj.states, planner.lwr_states_.mean(axis=0))
    loaded = Planner.load(planner.save(tmp_path / "same.npz"))
    np.testing.assert_array_equal(loaded.plan(demos[0].initial_condition).states, traj.states)


# -- planning -------------------------------------------------------------------------------
def test_plan_times_diagnostics_and_weights(fitted: DTWLWRPlanner) -> None:
    query = fitted.initial_conditions_[2] + 0.001
    traj = fitted.plan(query)
    diag = traj.diagnostics
    assert set(diag) >= {"plan_ms", "weights", "kernel", "n_in_kernel", "d", "duration"}
    h, w = diag["kernel"], diag["weights"]
    assert diag["n_in_kernel"] == int(h.sum()) == len(fitted.durations_)  # d_ = diameter
    assert w.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(traj.states, np.einsum("j,jnd->nd", w, fitted.lwr_states_))
    mean_duration = float(h @ fitted.durations_ / h.sum())
    assert traj.times[0] == 0.0 and traj.times[-1] == pytest.approx(mean_duration)
    assert traj.times.shape == (fitted.n_steps,)
    assert diag["plan_ms"] > 0.0
    np.testing.assert_allclose(traj.states[0], 0.0, atol=1e-9)  # the motion starts at 0


def test_plan_from_a_training_condition_reproduces_that_demonstration(
    fitted: DTWLWRPlanner, demos: list[Demonstration]
) -> None:
    for j in (0, 5):
        traj = fitted.plan(demos[j].initial_condition)
        assert curve_distance(traj.states, demos[j].states) < 5e-4


def test_local_kernel_uses_only_the_near_demonstrations(demos: list[Demonstration]) -> None:
    planner = DTWLWRPlanner(n_steps=120, d=0.008, reg=1e-3, blend=False).fit(demos)
    query = demos[0].initial_condition
    traj = planner.plan(query)
    near = np.linalg.norm(planner.initial_conditions_ - query, axis=1) <= 0.008
    np.testing.assert_array_equal(traj.diagnostics["kernel"], near.astype(float))
    assert (traj.diagnostics["weights"][~near] == 0).all()
    assert traj.times[-1] == pytest.approx(planner.durations_[near].mean())


def test_plan_has_no_side_effects_and_is_deterministic(fitted: DTWLWRPlanner) -> None:
    before = {k: np.array(v, copy=True) for k, v in fitted.learned_state().items() if k != "paths_"}
    query = fitted.initial_conditions_.mean(axis=0)
    given = query.copy()
    first = fitted.plan(query)
    kept = first.states.copy()
    for arr in (
        first.states,
        first.times,
        first.diagnostics["weights"],
        first.diagnostics["kernel"],
    ):
        arr *= 2.0  # the caller owns what plan returns: nothing here is the model's
    second = fitted.plan(query)
    np.testing.assert_array_equal(kept, second.states)
    np.testing.assert_array_equal(query, given)
    for key, value in before.items():
        np.testing.assert_array_equal(np.asarray(getattr(fitted, key)), value)


def test_save_load_round_trip_gives_the_same_plan(fitted: DTWLWRPlanner, tmp_path: Path) -> None:
    path = fitted.save(tmp_path / "model.npz")
    loaded = Planner.load(path)
    assert isinstance(loaded, DTWLWRPlanner)
    assert loaded.get_params() == fitted.get_params()
    assert len(loaded.paths_) == len(fitted.paths_)
    for a, b in zip(loaded.paths_, fitted.paths_, strict=True):
        np.testing.assert_array_equal(a, b)
    assert loaded.n_iter_ == fitted.n_iter_ and loaded.converged_ == fitted.converged_
    query = fitted.initial_conditions_[1] + 0.002
    a, b = fitted.plan(query), loaded.plan(query)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.times, b.times)
    np.testing.assert_array_equal(a.diagnostics["weights"], b.diagnostics["weights"])


# -- bad input ------------------------------------------------------------------------------
def test_plan_before_fit_is_not_fitted_error() -> None:
    with pytest.raises(NotFittedError, match="fit"):
        DTWLWRPlanner().plan(np.zeros(3))


def test_fewer_than_two_demonstrations(demos: list[Demonstration]) -> None:
    with pytest.raises(PlanningError, match="at least 2"):
        DTWLWRPlanner().fit(demos[:1])
    with pytest.raises(PlanningError, match="at least 2"):
        DTWLWRPlanner().fit([])


def test_mismatched_dimensions(demos: list[Demonstration]) -> None:
    d = demos[1]
    with pytest.raises(PlanningError, match=r"demos\[1\]: state dimension 2"):
        DTWLWRPlanner().fit([demos[0], Demonstration(d.t, d.states[:, :2], d.initial_condition)])
    with pytest.raises(PlanningError, match=r"demos\[1\]: initial condition of length 2"):
        DTWLWRPlanner().fit([demos[0], Demonstration(d.t, d.states, d.initial_condition[:2])])


def test_nan_and_infinite_values_are_rejected(fitted: DTWLWRPlanner) -> None:
    t, states = np.linspace(0, 1, 10), np.zeros((10, 3))
    states[4, 1] = np.nan
    with pytest.raises(PlanningError, match="NaN or infinite"):
        Demonstration(t, states, np.zeros(3))
    with pytest.raises(PlanningError, match="NaN or infinite"):
        Demonstration(t, np.zeros((10, 3)), np.array([0.0, np.inf, 0.0]))
    with pytest.raises(PlanningError, match="NaN or infinite"):
        fitted.plan(np.array([0.03, np.nan, 0.0]))
    with pytest.raises(PlanningError, match="length 2"):
        fitted.plan(np.zeros(2))


def test_durations_the_slope_constraint_cannot_align(demos: list[Demonstration]) -> None:
    slow = demos[3]
    stretched = Demonstration(
        slow.t[0] + 3.0 * (slow.t - slow.t[0]),
        slow.states,
        slow.initial_condition,
        {"name": "slow"},
    )
    bad = [*demos[:3], stretched, *demos[4:]]
    # The default resampling aligns any duration.
    assert list(DTWLWRPlanner(n_steps=60).fit(bad).kept_) == list(range(len(bad)))
    # On the common time step it cannot: strict raises, naming it ...
    common = {"n_steps": 60, "time_mode": "common_step"}
    with pytest.raises(PlanningError, match=r"demos\[3\] \(slow\): lasts .* s but the reference"):
        DTWLWRPlanner(strict=True, **common).fit(bad)
    with pytest.raises(PlanningError, match=r"outside 1/2\.\.2"):
        DTWLWRPlanner(strict=True, **common).fit(bad)
    # ... and otherwise it is dropped with a warning naming it, and the rest is learned.
    with pytest.warns(UserWarning, match=r"demos\[3\] \(slow\).*dropped"):
        planner = DTWLWRPlanner(**common).fit(bad)
    assert list(planner.kept_) == [0, 1, 2, 4, 5, 6, 7]
    assert len(planner.dropped_) == 1 and "slow" in planner.dropped_[0]
    assert planner.initial_conditions_.shape[0] == 7
    planner.plan(demos[0].initial_condition)


def test_no_demonstration_within_d_of_the_query(demos: list[Demonstration]) -> None:
    planner = DTWLWRPlanner(n_steps=60, d=0.005, reg=1e-3).fit(demos)
    query = np.array([0.5, 0.5, 0.5])
    nearest = np.linalg.norm(planner.initial_conditions_ - query, axis=1).min()
    with pytest.raises(PlanningError, match=rf"within d = 0\.005 .* distance {nearest:.4f}"):
        planner.plan(query)


# -- real human data in other units -------------------------------------------------------
@pytest.mark.parametrize("letter", ["A", "C"])
def test_letters_leave_one_out(letters_dir: Path, letter: str) -> None:
    with np.load(letters_dir / f"{letter}.npz") as data:
        pos, t = data["pos"], data["t"]
    demos = [Demonstration(t, p, p[0]) for p in pos]
    span = float(np.ptp(pos.reshape(-1, 2), axis=0).max())  # tablet units, about 15
    errors, baseline, jerk_ratio = [], [], []
    for k in range(len(demos)):
        planner = DTWLWRPlanner().fit(demos[:k] + demos[k + 1 :])
        traj = planner.plan(pos[k, 0])
        assert traj.diagnostics["n_in_kernel"] >= 1
        assert np.linalg.norm(traj.states[0] - pos[k, 0]) < 5e-3 * span
        errors.append(curve_distance(traj.states, pos[k]))
        baseline.append(curve_distance(planner.normalised_.mean(axis=0), pos[k]))
        jerk_ratio.append(jerk(traj.states) / jerk(pos[k]))
    assert np.mean(errors) < 0.05 * span
    assert np.mean(errors) < 1.5 * np.mean(baseline)
    assert np.mean(jerk_ratio) < 2.0


def test_demo_smoothing_lowers_the_plan_jerk_and_keeps_the_end_points() -> None:
    from runtime.planning.metrics import jerk_norm
    from sim.tasks import generate_demonstrations

    demos = generate_demonstrations("touch_and_return", n_demos=9, seed=0)
    train, held = demos[:-1], demos[-1]
    raw = DTWLWRPlanner(demo_bandwidth=0.0, **EQ11).fit(train)  # the same kernel, no tuning
    smooth = DTWLWRPlanner(**EQ11).fit(train)
    np.testing.assert_array_equal(raw.lwr_states_, raw.normalised_)
    np.testing.assert_allclose(smooth.lwr_states_[:, [0, -1]], smooth.normalised_[:, [0, -1]])
    raw_plan, smooth_plan = raw.plan(held.initial_condition), smooth.plan(held.initial_condition)
    assert jerk_norm(smooth_plan.states) < 0.5 * jerk_norm(raw_plan.states)
    # smoothing removes tremor, not the motion: the two plans stay within two millimetres
    # (the touch spans ~10 cm; the wider surgeon's tremor, amplified by eq. 11's weights)
    assert np.abs(smooth_plan.states - raw_plan.states).max() < 2e-3
