"""LWR over the initial conditions: box kernel (eq. 7), statistics (8-10), eq. 11."""

from __future__ import annotations

import numpy as np
import pytest

from plugins.dtw_lwr import box_kernel, conditional_expectation, lwr_statistics, lwr_weights
from plugins.dtw_lwr.lwr import lwr_weights_at
from runtime.planning import PlanningError


def linear_data(
    rng: np.random.Generator, m: int, n: int, d: int, k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Trajectories Y_j = B + A xi_j, exactly linear in the initial condition."""
    ics = rng.normal(size=(m, k))
    gain = rng.normal(size=(n, d, k))
    offset = rng.normal(size=(n, d))
    states = offset + np.einsum("ndk,jk->jnd", gain, ics)
    return ics, states, gain, offset


def plan(ics: np.ndarray, states: np.ndarray, query: np.ndarray, d: float, reg: float):
    h = box_kernel(ics, query, d)
    w = lwr_weights(ics, h, query, reg)
    return np.einsum("j,jnd->nd", w, states), w, h


def test_recovers_a_trajectory_linear_in_the_initial_condition_exactly() -> None:
    rng = np.random.default_rng(0)
    ics, states, gain, offset = linear_data(rng, m=8, n=50, d=3, k=3)
    for _ in range(5):
        query = rng.normal(size=3)
        got, w, _ = plan(ics, states, query, d=np.inf, reg=0.0)
        np.testing.assert_allclose(got, offset + gain @ query, rtol=1e-9, atol=1e-9)
        assert w.sum() == pytest.approx(1.0)
    # The default-size regularisation biases it only slightly.
    query = ics.mean(axis=0) + 0.3
    got, _, _ = plan(ics, states, query, d=np.inf, reg=1e-3)
    np.testing.assert_allclose(got, offset + gain @ query, atol=1e-2 * np.abs(states).max())


def test_collapsed_weights_equal_eqs_8_to_11_step_by_step() -> None:
    rng = np.random.default_rng(1)
    ics = rng.normal(size=(9, 2))
    states = rng.normal(size=(9, 30, 4))
    query = np.array([0.2, -0.1])
    h = box_kernel(ics, query, d=1.0)
    assert 2 < h.sum() < 9  # a real local kernel
    for reg in (0.0, 1e-3, 0.5):
        expected = conditional_expectation(lwr_statistics(ics, states, h), query, reg)
        got = np.einsum("j,jnd->nd", lwr_weights(ics, h, query, reg), states)
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12)


def test_sign_of_eq_11_moves_the_plan_towards_similar_demonstrations() -> None:
    # Two demonstrations, K = 1: the corrected eq. 11 interpolates between them (with the
    # printed minus sign the plan at xi_ini^1 would be demonstration 0).
    ics = np.array([[0.0], [1.0]])
    states = np.stack([np.zeros((5, 2)), np.ones((5, 2))])
    for query, expected in [(0.0, 0.0), (1.0, 1.0), (0.25, 0.25)]:
        got, _, _ = plan(ics, states, np.array([query]), d=10.0, reg=0.0)
        np.testing.assert_allclose(got, expected, atol=1e-12)


def test_box_kernel_includes_the_radius_and_excludes_beyond() -> None:
    ics = np.array([[0.0, 0.0], [3.0, 4.0], [6.0, 8.0]])
    np.testing.assert_array_equal(box_kernel(ics, np.zeros(2), 5.0), [1.0, 1.0, 0.0])
    np.testing.assert_array_equal(box_kernel(ics, np.zeros(2), 4.999), [1.0, 0.0, 0.0])


def test_demonstrations_outside_the_kernel_get_zero_weight() -> None:
    rng = np.random.default_rng(2)
    ics, states, _, _ = linear_data(rng, m=10, n=20, d=2, k=2)
    query = ics[0]
    _, w, h = plan(ics, states, query, d=1.0, reg=1e-3)
    assert (w[h == 0] == 0).all()
    assert h[0] == 1.0


def test_no_demonstration_within_d_says_how_far_the_nearest_is() -> None:
    ics = np.array([[0.0, 0.0], [1.0, 0.0]])
    with pytest.raises(PlanningError, match=r"within d = 0\.5.*demos\[1\].*distance 2\b"):
        box_kernel(ics, np.array([3.0, 0.0]), 0.5)


def test_singular_sigma_ini_stays_finite_and_ignores_unexplored_directions() -> None:
    # Three demonstrations on a line in K = 3: Sigma_ini has rank 1.
    ics = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    states = np.stack([np.full((4, 1), v) for v in (0.0, 1.0, 2.0)])
    for reg in (0.0, 1e-3):
        got, w, _ = plan(ics, states, np.array([1.5, 7.0, -3.0]), d=100.0, reg=reg)
        assert np.isfinite(w).all()
        np.testing.assert_allclose(got, 1.5, rtol=2e-3)


def test_identical_initial_conditions_give_the_mean() -> None:
    ics = np.ones((4, 2))
    states = np.random.default_rng(3).normal(size=(4, 6, 3))
    got, w, _ = plan(ics, states, np.array([1.0, 1.2]), d=1.0, reg=1e-3)
    np.testing.assert_allclose(w, 0.25)
    np.testing.assert_allclose(got, states.mean(axis=0))


def test_one_demonstration_in_the_kernel_is_returned_as_is() -> None:
    ics = np.array([[0.0], [10.0], [20.0]])
    states = np.random.default_rng(4).normal(size=(3, 5, 2))
    got, w, _ = plan(ics, states, np.array([9.5]), d=1.0, reg=1e-3)
    np.testing.assert_array_equal(w, [0.0, 1.0, 0.0])
    np.testing.assert_allclose(got, states[1])


def test_statistics_need_a_non_empty_kernel() -> None:
    with pytest.raises(PlanningError, match="no demonstration"):
        lwr_statistics(np.zeros((2, 1)), np.zeros((2, 3, 1)), np.zeros(2))


def test_weights_at_several_regularisations_are_those_of_each() -> None:
    rng = np.random.default_rng(5)
    ics, query = rng.normal(size=(8, 3)), rng.normal(size=3)
    h = (rng.random(8) < 0.8).astype(float)
    h[0] = 1.0
    regs = (1e-3, 0.3, 1e-3, 0.0)
    for sign in (1.0, -1.0):
        got = lwr_weights_at(ics, h, query, regs, sign)
        assert got.shape == (len(regs), 8)
        for row, reg in zip(got, regs, strict=True):
            np.testing.assert_allclose(row, lwr_weights(ics, h, query, reg, sign), atol=1e-12)
            assert row.sum() == pytest.approx(1.0) and not row[h == 0].any()
