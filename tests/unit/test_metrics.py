"""The paper's metrics: mean error vs true RMS, jerk in normalised time, time normalisation."""

import numpy as np
import pytest

from runtime.planning.metrics import jerk_norm, mean_error, rms_error, time_normalise


def test_mean_error_is_the_papers_rms_and_rms_is_the_true_one() -> None:
    planned = np.zeros((4, 3))
    demo = np.array([[1.0, 0, 0], [0, 3.0, 0], [0, 0, 0], [0, 0, 4.0]])
    assert mean_error(planned, demo) == pytest.approx((1 + 3 + 0 + 4) / 4)
    assert rms_error(planned, demo) == pytest.approx(np.sqrt((1 + 9 + 0 + 16) / 4))
    assert rms_error(planned, demo) > mean_error(planned, demo)


def test_errors_reject_mismatched_shapes() -> None:
    with pytest.raises(ValueError, match="differ in shape"):
        mean_error(np.zeros((4, 3)), np.zeros((5, 3)))


def test_jerk_of_a_cubic_in_normalised_time_is_exact() -> None:
    s = np.linspace(0.0, 1.0, 50)
    states = np.column_stack([2.0 * s**3, -(s**3) + s, np.zeros_like(s)])
    # d^3/ds^3: (12, -6, 0) at every sample, norm sqrt(180)
    assert jerk_norm(states) == pytest.approx(np.sqrt(12**2 + 6**2), rel=1e-6)


def test_jerk_does_not_depend_on_the_sampling_of_a_smooth_path() -> None:
    dense = np.linspace(0.0, 1.0, 1000)[:, None] ** 3
    coarse = np.linspace(0.0, 1.0, 100)[:, None] ** 3
    assert jerk_norm(dense) == pytest.approx(jerk_norm(coarse), rel=1e-6)


def test_time_normalise_removes_the_duration_and_rate() -> None:
    slow_t = np.linspace(0.0, 8.0, 801)
    fast_t = np.linspace(2.0, 6.0, 97)
    path = lambda u: np.column_stack([np.sin(np.pi * u), u**2])  # noqa: E731
    a = time_normalise(slow_t, path((slow_t - 0.0) / 8.0), 50)
    b = time_normalise(fast_t, path((fast_t - 2.0) / 4.0), 50)
    assert a.shape == (50, 2)
    np.testing.assert_allclose(a, b, atol=2e-3)


def test_time_normalise_rejects_bad_shapes() -> None:
    with pytest.raises(ValueError, match="do not match"):
        time_normalise(np.arange(5.0), np.zeros((4, 2)), 10)
