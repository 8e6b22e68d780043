"""Mean baseline: the time-normalised mean of the demonstrations, whatever the query.

Every demonstration is resampled uniformly in normalised time to ``n_steps`` samples
(Algorithm 1, step 1, without DTW) and the plan is their mean, timed over the mean duration.
It ignores the initial condition (``uses_initial_condition = False``): what an evaluation
compares a conditioned planner against to see what the conditioning brings.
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


class MeanPlanner(Planner):
    """The mean of the demonstrations in normalised time (baseline; ignores the query).

    Parameters
    ----------
    n_steps : int, default 200
        Number of samples N of the planned trajectory (2 to MAX_STEPS = 100 000).

    Attributes
    ----------
    states_ : ndarray of shape (n_steps, D)
        Mean of the demonstrations resampled uniformly in normalised time.
    duration_ : float
        Mean duration of the demonstrations, seconds.
    n_features_ : int
        Length K of the initial condition.
    """

    name = "mean"
    state_spec: ClassVar[dict[str, str]] = {
        "states_": "float[n_steps,D]",
        "duration_": "float",
        "n_features_": "int=K",
    }
    uses_initial_condition: ClassVar[bool] = False

    def __init__(self, n_steps: int = 200) -> None:
        self.n_steps = check_number("n_steps", n_steps, low=2, high=MAX_STEPS, integer=True)

    def fit(self, demos: Sequence[Demonstration]) -> Self:
        """Average the time-normalised demonstrations.

        Parameters
        ----------
        demos : list of Demonstration
            At least one; all of the same D and K.

        Returns
        -------
        self : MeanPlanner
        """
        validate_demonstrations(demos, min_demos=1)
        self.states_ = np.mean([resample_normalised(d, self.n_steps) for d in demos], axis=0)
        self.duration_ = float(np.mean([d.duration for d in demos]))
        self.n_features_ = int(demos[0].initial_condition.shape[0])
        return self

    def plan(self, initial_condition: Any) -> Trajectory:
        """Return the mean (the query is validated, then ignored).

        Parameters
        ----------
        initial_condition : array-like of shape (K,)

        Returns
        -------
        trajectory : Trajectory
            ``times`` of shape (n_steps,) from 0 to the mean duration, ``states`` of shape
            (n_steps, D); ``diagnostics``: ``plan_ms``.
        """
        start = time.perf_counter()
        self.check_fitted()
        self.check_query(initial_condition, self.n_features_)
        times = np.linspace(0.0, self.duration_, self.states_.shape[0])
        states = self.states_.copy()
        diagnostics = {"plan_ms": (time.perf_counter() - start) * 1e3}
        return Trajectory(times=times, states=states, diagnostics=diagnostics)
