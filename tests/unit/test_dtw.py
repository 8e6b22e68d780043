"""DTW with the step pattern of eq. 6 against a brute-force evaluation of the recursion."""

from __future__ import annotations

import numpy as np
import pytest

from plugins.dtw_lwr import dtw
from plugins.dtw_lwr.dtw import METRICS, band, dtw_batch, local_cost
from runtime.planning import PlanningError


def brute_force(x: np.ndarray, y: np.ndarray, metric: str) -> tuple[float, np.ndarray]:
    """Eq. 6 cell by cell over the full matrix, ties in the order (1,1), (2,1), (1,2)."""
    x = x[:, None] if x.ndim == 1 else x
    y = y[:, None] if y.ndim == 1 else y
    c = local_cost(metric)
    n, m = len(x), len(y)
    acc = np.full((n, m), np.inf)
    back: dict[tuple[int, int], tuple[int, int]] = {}
    acc[0, 0] = c(x[0], y[0])
    for i in range(n):
        for j in range(m):
            if (i, j) == (0, 0):
                continue
            best, arg = np.inf, None
            for di, dj in ((1, 1), (2, 1), (1, 2)):
                a, b = i - di, j - dj
                if a >= 0 and b >= 0 and acc[a, b] < best:
                    best, arg = acc[a, b], (a, b)
            if arg is not None:
                acc[i, j] = best + c(x[i], y[j])
                back[i, j] = arg
    path = [(n - 1, m - 1)]
    while path[-1] != (0, 0):
        path.append(back[path[-1]])
    return float(acc[n - 1, m - 1]), np.array(path[::-1])


def alignable_lengths(rng: np.random.Generator, max_n: int = 20) -> tuple[int, int]:
    n = int(rng.integers(2, max_n))
    m = 1 + int(rng.integers(n // 2, 2 * (n - 1) + 1))  # (m-1)/(n-1) within 1/2..2
    return n, m


@pytest.mark.parametrize("metric", METRICS)
def test_matches_brute_force_on_random_inputs(metric: str) -> None:
    rng = np.random.default_rng(42)
    for _ in range(150):
        n, m = alignable_lengths(rng)
        d = int(rng.integers(1, 4))
        x, y = rng.normal(size=(n, d)), rng.normal(size=(m, d))
        cost, path = dtw(x, y, metric=metric)
        ref_cost, ref_path = brute_force(x, y, metric)
        assert cost == pytest.approx(ref_cost, rel=1e-12)
        np.testing.assert_array_equal(path, ref_path)


def test_matches_brute_force_at_the_extreme_length_ratios() -> None:
    rng = np.random.default_rng(7)
    for n, m in [(11, 21), (21, 11), (2, 3), (3, 2), (5, 5), (9, 5), (5, 9)]:
        x, y = rng.normal(size=n), rng.normal(size=m)
        cost, path = dtw(x, y)
        ref_cost, ref_path = brute_force(x, y, "euclidean")
        assert cost == pytest.approx(ref_cost, rel=1e-12)
        np.testing.assert_array_equal(path, ref_path)


def test_one_dimensional_input_equals_column_input() -> None:
    rng = np.random.default_rng(3)
    x, y = rng.normal(size=30), rng.normal(size=40)
    cost_1d, path_1d = dtw(x, y)
    cost_2d, path_2d = dtw(x[:, None], y[:, None])
    assert cost_1d == pytest.approx(cost_2d)
    np.testing.assert_array_equal(path_1d, path_2d)


def test_identical_sequences_align_on_the_diagonal_at_zero_cost() -> None:
    x = np.cumsum(np.random.default_rng(0).normal(size=(50, 3)), axis=0)
    cost, path = dtw(x, x)
    assert cost == 0.0
    np.testing.assert_array_equal(path, np.column_stack([np.arange(50), np.arange(50)]))


def test_a_twice_slower_copy_is_matched_by_1_2_steps() -> None:
    s = np.linspace(0.0, 1.0, 41)
    x = np.sin(2 * np.pi * s)
    y = np.sin(2 * np.pi * np.linspace(0.0, 1.0, 81))  # same curve, twice the samples
    cost, path = dtw(x, y)
    assert cost == pytest.approx(0.0, abs=1e-12)
    steps = np.diff(path, axis=0)
    assert (steps == [1, 2]).all()


def test_path_stays_in_the_band() -> None:
    rng = np.random.default_rng(5)
    x, y = rng.normal(size=(60, 2)), rng.normal(size=(90, 2))
    _, path = dtw(x, y)
    lo, hi = band(60, 90)
    assert ((path[:, 1] >= lo[path[:, 0]]) & (path[:, 1] <= hi[path[:, 0]])).all()


def test_single_samples_align() -> None:
    cost, path = dtw([1.0], [4.0])
    assert cost == 3.0
    np.testing.assert_array_equal(path, [[0, 0]])


@pytest.mark.parametrize(("n", "m"), [(10, 30), (30, 10), (1, 2), (2, 5)])
def test_infeasible_length_ratio_is_a_clear_error(n: int, m: int) -> None:
    with pytest.raises(PlanningError, match=r"cannot be aligned.*1/2\.\.2"):
        dtw(np.zeros(n), np.zeros(m))


def test_bad_input_is_a_clear_error() -> None:
    with pytest.raises(PlanningError, match="dimension 2 but y has dimension 3"):
        dtw(np.zeros((5, 2)), np.zeros((5, 3)))
    with pytest.raises(PlanningError, match="NaN or infinite"):
        dtw([0.0, np.nan, 1.0], [0.0, 1.0, 2.0])
    with pytest.raises(PlanningError, match="NaN or infinite"):
        dtw([0.0, 1.0], [0.0, np.inf])
    with pytest.raises(PlanningError, match="unknown metric"):
        dtw([0.0, 1.0], [0.0, 1.0], metric="cosine")
    with pytest.raises(PlanningError, match=r"shape \(n,\) or \(n, d\)"):
        dtw(np.zeros((2, 2, 2)), np.zeros((2, 2, 2)))
    with pytest.raises(PlanningError, match=r"shape \(n,\) or \(n, d\)"):
        dtw([], [])
    with pytest.raises(PlanningError, match="not a numeric array"):
        dtw(["a", "b"], [0.0, 1.0])


@pytest.mark.parametrize("metric", METRICS)
def test_a_batch_gives_each_pair_its_own_cost_and_path(metric: str) -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        n, m = alignable_lengths(rng, max_n=70)  # crosses the 32-row cost blocks
        b, d = int(rng.integers(1, 5)), int(rng.integers(1, 4))
        xs, ys = rng.normal(size=(b, n, d)), rng.normal(size=(b, m, d))
        costs, paths = dtw_batch(xs, ys, metric)
        assert costs.shape == (b,) and len(paths) == b
        for k in range(b):
            cost, path = dtw(xs[k], ys[k], metric)
            assert costs[k] == cost  # the same operations: bit for bit
            np.testing.assert_array_equal(paths[k], path)
        if n <= 20 and m <= 20:
            expected, _ = brute_force(xs[0], ys[0], metric)
            assert costs[0] == pytest.approx(expected, rel=1e-12)


def test_a_bad_batch_is_a_clear_error() -> None:
    with pytest.raises(PlanningError, match=r"expected xs \(B, n, d\) and ys \(B, m, d\)"):
        dtw_batch(np.zeros((2, 5, 3)), np.zeros((3, 5, 3)))
    with pytest.raises(PlanningError, match="NaN or infinite"):
        dtw_batch(np.full((1, 5, 1), np.nan), np.zeros((1, 5, 1)))
    with pytest.raises(PlanningError, match="cannot be aligned"):
        dtw_batch(np.zeros((1, 3, 1)), np.zeros((1, 9, 1)))
    with pytest.raises(PlanningError, match="unknown metric"):
        dtw_batch(np.zeros((1, 3, 1)), np.zeros((1, 3, 1)), "cosine")
