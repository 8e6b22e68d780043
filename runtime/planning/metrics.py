"""Trajectory metrics of the paper's Section IV, with honest names.

The paper's "RMS error" is ``1/T sum_t ||xi_s(t) - xi_hat_s(t)||``, which is a mean error
norm: :func:`mean_error` computes that and :func:`rms_error` the true root mean square
``sqrt(1/T sum_t ||.||^2)``. The "norm of the jerk" is ``1/T sum_t ||d^3 xi / ds^3||`` in
normalised time ``s`` in [0, 1] (:func:`jerk_norm`), so its unit is that of the state.

Planned and demonstrated trajectories are compared in normalised time: both are read at the
same N uniformly spaced phases ``s_i = i / (N - 1)`` (:func:`time_normalise`).
"""

from __future__ import annotations

import numpy as np


def time_normalise(t: np.ndarray, states: np.ndarray, n_steps: int) -> np.ndarray:
    """Resample a trajectory uniformly in normalised time.

    Parameters
    ----------
    t : ndarray of shape (T,)
        Increasing timestamps.
    states : ndarray of shape (T, D)
        States at ``t``.
    n_steps : int
        Number of samples N of the result.

    Returns
    -------
    resampled : ndarray of shape (N, D)
        ``states`` linearly interpolated at ``s_i = i / (N - 1)`` of the duration.
    """
    t = np.asarray(t, dtype=float)
    states = np.asarray(states, dtype=float)
    if t.ndim != 1 or states.ndim != 2 or states.shape[0] != t.shape[0]:
        raise ValueError(f"time_normalise: t {t.shape} and states {states.shape} do not match")
    if n_steps < 2:
        raise ValueError(f"time_normalise: n_steps must be >= 2, got {n_steps}")
    s = (t - t[0]) / (t[-1] - t[0])
    grid = np.linspace(0.0, 1.0, n_steps)
    return np.column_stack([np.interp(grid, s, states[:, k]) for k in range(states.shape[1])])


def _error_norms(planned: np.ndarray, demonstrated: np.ndarray) -> np.ndarray:
    planned = np.asarray(planned, dtype=float)
    demonstrated = np.asarray(demonstrated, dtype=float)
    if planned.shape != demonstrated.shape:
        raise ValueError(
            f"planned {planned.shape} and demonstrated {demonstrated.shape} differ in shape"
        )
    return np.linalg.norm(planned - demonstrated, axis=1)


def mean_error(planned: np.ndarray, demonstrated: np.ndarray) -> float:
    """Mean error norm ``1/N sum_i ||planned_i - demonstrated_i||`` (the paper's "RMS error").

    Parameters
    ----------
    planned, demonstrated : ndarray of shape (N, D)
        Two trajectories at the same normalised times.
    """
    return float(np.mean(_error_norms(planned, demonstrated)))


def rms_error(planned: np.ndarray, demonstrated: np.ndarray) -> float:
    """True root-mean-square error ``sqrt(1/N sum_i ||planned_i - demonstrated_i||^2)``.

    Parameters
    ----------
    planned, demonstrated : ndarray of shape (N, D)
        Two trajectories at the same normalised times.
    """
    return float(np.sqrt(np.mean(_error_norms(planned, demonstrated) ** 2)))


def jerk_norm(states: np.ndarray) -> float:
    """Mean norm of the jerk in normalised time, ``1/N sum_i ||d^3 xi / ds^3||``.

    Parameters
    ----------
    states : ndarray of shape (N, D)
        A trajectory sampled uniformly in normalised time ``s`` in [0, 1] (N >= 4).
    """
    states = np.asarray(states, dtype=float)
    if states.ndim != 2 or states.shape[0] < 4:
        raise ValueError(f"jerk_norm: need shape (N >= 4, D), got {states.shape}")
    ds = 1.0 / (states.shape[0] - 1)
    jerk = np.diff(states, n=3, axis=0) / ds**3
    return float(np.mean(np.linalg.norm(jerk, axis=1)))
