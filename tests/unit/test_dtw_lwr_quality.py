"""dtw_lwr on real-world data: any duration, no alignment drift, self-tuned kernel, fast plan."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from plugins.dtw_lwr import DTWLWRPlanner, LiteralDTWLWRPlanner, align
from plugins.dtw_lwr.alignment import recentre
from plugins.dtw_lwr.lwr import box_kernel, kernel_precision, lwr_weights
from plugins.dtw_lwr.tuning import REG_MEAN, pairwise_distances
from runtime.planning import (
    Demonstration,
    Planner,
    PlanningError,
    get_planner,
    regularised_inverse,
)
from runtime.planning.conformance import make_linear_demos
from runtime.planning.datasets import load_letters


def retimed(demos: list[Demonstration], low: float, high: float) -> list[Demonstration]:
    """The demonstrations re-timed: durations spread over ``low``..``high`` seconds, each with
    its own smooth speed profile (a monotone warp of its phase)."""
    out = []
    durations = np.geomspace(low, high, len(demos))
    for j, (demo, duration) in enumerate(zip(demos, durations, strict=True)):
        s = np.linspace(0.0, 1.0, demo.n_samples)
        warped = s + (0.3 * (j % 3 - 1)) * np.sin(np.pi * s) ** 2 * (1 - s) / 1.5
        phase = np.interp(s, warped, s)  # the demonstration reads its samples at this pace
        states = np.column_stack([np.interp(phase, s, x) for x in demo.states.T])
        meta = {"name": f"{demo.metadata['name']}@{duration:.2f}s"}
        out.append(Demonstration(duration * s, states, demo.initial_condition, meta))
    return out


@pytest.fixture(scope="module")
def letter_c(letters_dir: Path) -> list[Demonstration]:
    return load_letters(letters_dir, "C")


# -- any duration ---------------------------------------------------------------------------
def test_durations_over_four_times_fit_and_plan(letter_c: list[Demonstration]) -> None:
    demos = retimed(letter_c, 1.0, 4.0)
    assert max(d.duration for d in demos) / min(d.duration for d in demos) == pytest.approx(4.0)
    planner = DTWLWRPlanner(n_steps=100).fit(demos[:-1])
    assert list(planner.kept_) == list(range(len(demos) - 1)) and planner.dropped_ == []
    traj = planner.plan(demos[-1].initial_condition)
    assert traj.states.shape == (100, 2)
    in_kernel = traj.diagnostics["kernel"] > 0
    assert traj.times[-1] == pytest.approx(planner.durations_[in_kernel].mean())
    # The alignment undid the re-timing: the time-normalised demonstrations lie closer to
    # each other than the same demonstrations read at uniform phases.
    uniform = np.stack(
        [np.interp(np.linspace(0, 1, 100), d.t / d.duration, d.states[:, 0]) for d in demos[:-1]]
    )
    aligned = planner.normalised_[:, :, 0]
    assert aligned.std(axis=0).mean() < uniform.std(axis=0).mean()


def test_common_step_drops_what_it_cannot_align_with_a_warning(
    letter_c: list[Demonstration],
) -> None:
    demos = retimed(letter_c, 1.0, 4.0)
    with pytest.warns(UserWarning, match=r"demos\[\d+\] \(C\.npz\[\d+\]@.*s\).*dropped"):
        planner = DTWLWRPlanner(n_steps=60, time_mode="common_step").fit(demos)
    kept = planner.durations_
    assert 0 < len(planner.dropped_) < len(demos) and len(kept) == len(planner.kept_)
    assert kept.max() <= 2.0 * np.median(kept) and kept.min() >= 0.5 * np.median(kept)


# -- no drift -------------------------------------------------------------------------------
def test_recentre_puts_the_mean_time_map_at_the_identity() -> None:
    grid = np.linspace(0.0, 1.0, 81)
    rng = np.random.default_rng(0)
    phases = np.stack([grid ** (1.2 + 0.1 * j) for j in range(6)])  # all slower at first
    phases[:, 1:-1] += rng.uniform(-1e-3, 1e-3, (6, 79)) * np.diff(grid)[0]
    out = recentre(phases)
    assert np.abs(phases.mean(axis=0) - grid).max() > 0.02  # they did drift
    np.testing.assert_allclose(out.mean(axis=0), grid, atol=1e-12)
    assert (np.diff(out, axis=1) > 0).all()
    np.testing.assert_allclose(out[:, [0, -1]], [[0.0, 1.0]] * 6)


@pytest.mark.parametrize("task", ["touch_and_return", "looping_single_arm", "looping_two_arms"])
def test_the_alignment_converges_on_the_three_tasks_without_drift(task: str) -> None:
    from sim.tasks import generate_demonstrations

    demos = generate_demonstrations(task, n_demos=9, seed=0)
    result = align(demos, max_iter=10)
    assert result.converged and result.n_iter <= 6, result.shifts
    assert len(result.shifts) == result.n_iter and result.shifts[-1] <= 1.0
    phase = result.tau / np.array([d.duration for d in demos])[:, None]
    np.testing.assert_allclose(phase.mean(axis=0), np.linspace(0, 1, 200), atol=1e-9)
    planner = DTWLWRPlanner(frame="absolute").fit(demos)
    assert planner.converged_ and planner.n_iter_ == result.n_iter
    default = DTWLWRPlanner().fit(demos)  # in whichever frame it chose
    assert default.converged_ and default.n_iter_ <= 6, default.shifts_


# -- self-tuned -----------------------------------------------------------------------------
def test_the_grid_spans_the_mean_and_nearest_and_the_choice_loses_to_neither(
    letter_c: list[Demonstration],
) -> None:
    planner = DTWLWRPlanner(anchor=False).fit(letter_c)
    ics, states = planner.initial_conditions_, planner.lwr_states_
    m = ics.shape[0]
    assert planner.cv_reg_grid_[0] == REG_MEAN
    dist = pairwise_distances(ics)
    np.fill_diagonal(dist, np.inf)
    assert planner.cv_d_grid_[-1] == pytest.approx(dist.min(axis=1).max())
    assert planner.cv_d_grid_[0] >= pairwise_distances(ics).max()
    # Cell (0, 0) is the leave-one-out error of the plain mean of the aligned demonstrations.
    loo_mean = [
        np.linalg.norm((states.sum(axis=0) - states[j]) / (m - 1) - states[j], axis=1).mean()
        for j in range(m)
    ]
    assert planner.cv_errors_[0, 0] == pytest.approx(np.mean(loo_mean))
    a = int(np.flatnonzero(planner.cv_d_grid_ == planner.d_)[0])
    b = int(np.flatnonzero(planner.cv_reg_grid_ == planner.reg_)[0])
    chosen = planner.cv_errors_[a, b]
    assert chosen <= planner.cv_errors_[0, 0]
    assert chosen <= 1.2 * planner.cv_errors_[-1].min()
    assert planner.cv_errors_[-1].min() > planner.cv_errors_.min()  # small d is not best
    # The default also tries the shrinkage anchored at eq. 11's start, and keeps whichever
    # of the two has the lower error: it does not lose to the mean either.
    default = DTWLWRPlanner().fit(letter_c)
    a = int(np.flatnonzero(default.cv_d_grid_ == default.d_)[0])
    b = int(np.flatnonzero(default.cv_reg_grid_ == default.reg_)[0])
    assert default.cv_errors_[a, b] <= chosen <= np.mean(loo_mean)


def test_tuned_values_and_the_curve_are_saved_and_loaded(
    letter_c: list[Demonstration], tmp_path: Path
) -> None:
    planner = DTWLWRPlanner(n_steps=80).fit(letter_c[:-1])
    loaded = Planner.load(planner.save(tmp_path / "tuned.npz"))
    assert (loaded.d_, loaded.reg_) == (planner.d_, planner.reg_)
    for key in ("cv_d_grid_", "cv_reg_grid_", "cv_errors_", "blend_", "kept_"):
        np.testing.assert_array_equal(getattr(loaded, key), getattr(planner, key))
    query = letter_c[-1].initial_condition
    np.testing.assert_array_equal(loaded.plan(query).states, planner.plan(query).states)


def test_fixed_values_are_kept(letter_c: list[Demonstration]) -> None:
    planner = DTWLWRPlanner(n_steps=60, d=3.0, reg=0.1, blend=False).fit(letter_c)
    assert (planner.d_, planner.reg_) == (3.0, 0.1)
    assert planner.cv_errors_.size == 0
    np.testing.assert_array_equal(planner.blend_, 1.0)
    only_d = DTWLWRPlanner(n_steps=60, reg=0.1, blend=False).fit(letter_c)
    assert only_d.reg_ == 0.1 and only_d.cv_errors_.shape == (len(only_d.cv_d_grid_), 1)


def test_the_plan_starts_at_the_start_point_it_is_given(letter_c: list[Demonstration]) -> None:
    planner = DTWLWRPlanner().fit(letter_c[1:])
    start = letter_c[0].initial_condition
    traj = planner.plan(start)
    assert np.linalg.norm(traj.states[0] - start) < 0.05  # tablet units; letters span ~15
    mean_start = planner.lwr_states_[:, 0].mean(axis=0)
    assert np.linalg.norm(traj.states[0] - start) < 0.2 * np.linalg.norm(mean_start - start)


def test_the_anchored_start_has_its_own_regularisation(letter_c: list[Demonstration]) -> None:
    # Letter C's motion is best shrunk strongly (reg 0.3), which would pull the anchored start
    # 1 % of the letter's size towards the mean start; the start keeps the best of its own.
    planner = DTWLWRPlanner(anchor=True).fit(letter_c[:12] + letter_c[13:])
    assert planner.anchor_ and planner.start_reg_ < planner.reg_
    start = letter_c[12].initial_condition
    span = float(np.ptp(np.concatenate([d.states for d in letter_c]), axis=0).max())
    shrunk = DTWLWRPlanner(anchor=True, reg=planner.reg_).fit(letter_c[:12] + letter_c[13:])
    own = np.linalg.norm(planner.plan(start).states[0] - start) / span
    assert own < 0.005 < np.linalg.norm(shrunk.plan(start).states[0] - start) / span
    assert planner.fit_report()["start_reg"] == planner.start_reg_


# -- fast plan, same result -----------------------------------------------------------------
def test_kernel_precision_is_the_regularised_inverse() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(8, 3))
    sigma = x.T @ x / 8
    for reg in (0.0, 1e-3, 1.0):
        np.testing.assert_allclose(kernel_precision(sigma, reg), regularised_inverse(sigma, reg))
    np.testing.assert_array_equal(kernel_precision(np.zeros((2, 2)), 0.1), 0.0)


@pytest.mark.parametrize("reg", [1e-3, "cv"])
@pytest.mark.parametrize("anchor", [True, False])
@pytest.mark.parametrize("d", ["diameter", 0.015])
def test_the_plan_is_eq_11_shrunk_per_step(d: float | str, anchor: bool, reg: float | str) -> None:
    demos = make_linear_demos(n_demos=8, seed=2)
    planner = DTWLWRPlanner(n_steps=90, d=d, reg=reg, anchor=anchor, frame="absolute").fit(demos)
    for query in (demos[0].initial_condition + 0.002, planner.initial_conditions_.mean(axis=0)):
        traj = planner.plan(query)
        h = box_kernel(planner.initial_conditions_, query, planner.d_)
        w = lwr_weights(planner.initial_conditions_, h, query, planner.reg_)
        mean = np.einsum("j,jnd->nd", h / h.sum(), planner.lwr_states_)
        eq11 = np.einsum("j,jnd->nd", w, planner.lwr_states_)
        if anchor:  # towards the mean displacement from eq. 11's start (its own reg)
            w0 = lwr_weights(planner.initial_conditions_, h, query, planner.start_reg_)
            mean = mean - mean[0] + w0 @ planner.lwr_states_[:, 0]
        expected = mean + planner.blend_[:, None] * (eq11 - mean)
        np.testing.assert_allclose(traj.states, expected, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(traj.diagnostics["weights"], w, rtol=1e-10, atol=1e-12)
        np.testing.assert_array_equal(traj.diagnostics["kernel"], h)


@pytest.mark.parametrize("d", ["diameter", 0.015])
def test_in_the_object_frame_the_plan_adds_eq_11_of_the_origins_back(d: float | str) -> None:
    demos = make_linear_demos(n_demos=8, seed=2)
    planner = DTWLWRPlanner(n_steps=90, d=d, frame="object").fit(demos)
    ics, origins = planner.initial_conditions_, planner.origins_
    np.testing.assert_allclose(origins, [x.states[0] + x.initial_condition for x in demos])
    for query in (demos[0].initial_condition + 0.002, ics.mean(axis=0)):
        traj = planner.plan(query)
        h = box_kernel(ics, query, planner.d_)
        mean = np.einsum("j,jnd->nd", h / h.sum(), planner.lwr_states_)
        eq11 = np.einsum("j,jnd->nd", traj.diagnostics["weights"], planner.lwr_states_)
        if planner.anchor_:
            w0 = lwr_weights(ics, h, query, planner.start_reg_)
            mean = mean - mean[0] + w0 @ planner.lwr_states_[:, 0]
        relative = mean + planner.blend_[:, None] * (eq11 - mean)
        origin = lwr_weights(ics, h, query, planner.origin_reg_) @ origins
        np.testing.assert_allclose(traj.states, relative + origin, rtol=1e-9, atol=1e-12)
        # in that frame every demonstration starts at minus its initial condition
        np.testing.assert_allclose(planner.normalised_[:, 0], -ics, atol=1e-12)


def test_the_frame_is_chosen_by_leave_one_out_and_reported() -> None:
    from sim.tasks import generate_demonstrations

    touch = generate_demonstrations("touch_and_return", n_demos=9, seed=0)
    chosen = DTWLWRPlanner().fit(touch)
    fixed = {f: DTWLWRPlanner(frame=f).fit(touch) for f in ("absolute", "object")}
    assert chosen.frame_ == min(fixed, key=lambda f: fixed[f].cv_score_)
    assert chosen.cv_score_ == min(p.cv_score_ for p in fixed.values())
    assert chosen.frame_ == "object"  # the touch's contact moves with the left tip
    assert chosen.fit_report()["frame"] == "object"
    np.testing.assert_array_equal(
        chosen.plan(touch[0].initial_condition).states,
        fixed["object"].plan(touch[0].initial_condition).states,
    )


def test_the_object_frame_needs_an_initial_condition_no_longer_than_the_state() -> None:
    demos = [
        Demonstration(x.t, x.states[:, :2], x.initial_condition)
        for x in make_linear_demos(n_demos=5, seed=1)
    ]
    with pytest.raises(PlanningError, match=r"frame='object'.*3 values and the state 2"):
        DTWLWRPlanner(n_steps=40, frame="object").fit(demos)
    assert DTWLWRPlanner(n_steps=40).fit(demos).frame_ == "absolute"
    with pytest.raises(ValueError, match="parameter frame: expected one of cv, absolute"):
        DTWLWRPlanner(frame="left")


def test_printed_sign_moves_the_plan_the_other_way() -> None:
    demos = make_linear_demos(n_demos=8, seed=2)
    fixed = {"n_steps": 60, "d": "diameter", "reg": 1e-3, "blend": False}
    plus = DTWLWRPlanner(**fixed).fit(demos)
    minus = DTWLWRPlanner(sign="minus", **fixed).fit(demos)
    query = demos[0].initial_condition
    mean = plus.lwr_states_.mean(axis=0)
    np.testing.assert_allclose(
        minus.plan(query).states - mean, -(plus.plan(query).states - mean), atol=1e-12
    )


# -- the literal configuration --------------------------------------------------------------
def test_the_literal_alias_switches_every_deviation_off() -> None:
    literal = get_planner("dtw_lwr_literal")
    assert isinstance(literal, LiteralDTWLWRPlanner)
    params = literal.get_params()
    assert params["d"] == "diameter" and params["reg"] == 0.0
    assert params["warp_smoothing"] == 0.0 and params["demo_bandwidth"] == 0.0
    assert params["time_mode"] == "common_step" and params["recentre"] is False
    assert params["blend"] is False and params["sign"] == "plus"
    assert set(params) == set(DTWLWRPlanner.param_defaults())


def test_one_decomposition_gives_every_regularisation_of_the_grid() -> None:
    from plugins.dtw_lwr.lwr import kernel_statistics, kernel_terms, regularised_terms

    rng = np.random.default_rng(3)
    regs = np.array([REG_MEAN, 1.0, 0.01, 1e-3, 0.0])
    for k, m in ((3, 8), (2, 10), (3, 2), (6, 4)):  # full rank and rank-deficient Sigma_ini
        ics, query = rng.normal(size=(m, k)), rng.normal(size=k)
        h = np.ones(m)
        h[1:][rng.random(m - 1) < 0.2] = 0.0
        _, mu, centred, sigma = kernel_statistics(ics, h)
        got = regularised_terms(centred, sigma, query - mu, regs)
        assert got.shape == (len(regs), m)
        for row, reg in zip(got, regs, strict=True):
            precision = kernel_terms(ics, h, float(reg))[3]
            np.testing.assert_allclose(row, centred @ (precision @ (query - mu)), atol=1e-9)
