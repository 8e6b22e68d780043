"""Nearest-neighbour baseline: replay the demonstration with the closest initial condition.

The demonstration whose initial condition xi_ini^j is nearest (Euclidean) to the query
xi_ini,plan is returned, time-normalised: resampled uniformly in normalised time to
``n_steps`` samples (Algorithm 1, step 1, without DTW), and timed over that
demonstration's own duration T^j.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, ClassVar, Self

import numpy as np

from runtime.planning import (
    MAX_STEPS,
    Demonstration,
    Planner,
    Trajectory,
    check_number,
    resample_normalised,
    validate_demonstrations,
)


class NearestPlanner(Planner):
    """Replay the demonstration with the nearest initial condition, time-normalised.

    Parameters
    ----------
    n_steps : int, default 200
        Number of samples N of the planned trajectory (2 to MAX_STEPS = 100 000).

    Attributes
    ----------
    initial_conditions_ : ndarray of shape (M, K)
        The initial conditions xi_ini^j of the M training demonstrations.
    states_ : ndarray of shape (M, n_steps, D)
        Each demonstration resampled uniformly in normalised time.
    durations_ : ndarray of shape (M,)
        Each demonstration's duration T^j in seconds.
    n_features_ : int
        Length K of the initial condition.
    n_dims_ : int
        State dimension D.
    """

    name = "nearest"
    state_spec: ClassVar[dict[str, str]] = {
        "initial_conditions_": "float[M,K]",
        "states_": "float[M,n_steps,D]",
        "durations_": "float[M]",
        "n_features_": "int=K",
        "n_dims_": "int=D",
    }

    def __init__(self, n_steps: int = 200) -> None:
        self.n_steps = check_number("n_steps", n_steps, low=2, high=MAX_STEPS, integer=True)

    def fit(self, demos: Sequence[Demonstration]) -> Self:
        """Store the time-normalised demonstrations.

        Parameters
        ----------
        demos : list of Demonstration
            At least one demonstration; all of the same D and K.

        Returns
        -------
        self : NearestPlanner
        """
        validate_demonstrations(demos, min_demos=1)
        self.initial_conditions_ = np.stack([d.initial_condition for d in demos])
        self.states_ = np.stack([resample_normalised(d, self.n_steps) for d in demos])
        self.durations_ = np.array([d.duration for d in demos])
        self.n_features_ = int(self.initial_conditions_.shape[1])
        self.n_dims_ = int(self.states_.shape[2])
        return self

    def plan(self, initial_condition: Any) -> Trajectory:
        """Return the demonstration nearest to ``initial_condition``.

        Parameters
        ----------
        initial_condition : array-like of shape (K,)
            The query xi_ini,plan.

        Returns
        -------
        trajectory : Trajectory
            ``times`` of shape (n_steps,) from 0 to the chosen demonstration's duration,
            ``states`` of shape (n_steps, D). ``diagnostics``: ``plan_ms``, ``index`` (of
            the chosen demonstration; ties go to the lowest index), ``distance`` (Euclidean,
            in the initial condition's units), ``weights`` (one-hot, shape (M,)) and
            ``n_in_kernel`` (1).
        """
        start = time.perf_counter()
        self.check_fitted()
        query = self.check_query(initial_condition, self.n_features_)
        distances = np.linalg.norm(self.initial_conditions_ - query, axis=1)
        j = int(np.argmin(distances))
        weights = np.zeros(distances.shape[0])
        weights[j] = 1.0
        times = np.linspace(0.0, float(self.durations_[j]), self.states_.shape[1])
        states = self.states_[j].copy()
        diagnostics = {
            "index": j,
            "distance": float(distances[j]),
            "weights": weights,
            "n_in_kernel": 1,
            "plan_ms": (time.perf_counter() - start) * 1e3,
        }
        return Trajectory(times=times, states=states, diagnostics=diagnostics)
