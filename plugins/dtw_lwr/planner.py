"""The planner of Osa et al.: DTW time normalisation, then LWR over the initial conditions."""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Sequence
from typing import Any, ClassVar, Self

import numpy as np

from runtime.planning import (
    MAX_STEPS,
    Demonstration,
    Planner,
    PlanningError,
    Trajectory,
    check_number,
    validate_demonstrations,
)

from .alignment import TIME_MODES, align
from .dtw import METRICS
from .kalman import kalman_smoother, noise_from_bandwidth
from .lwr import box_kernel, kernel_terms, lwr_weights_at
from .tuning import REG_GRID, cross_validate, diameter_radius, radius_grid

SIGNS = {"plus": 1.0, "minus": -1.0}
"""Sign of the covariance term of eq. 11: Gaussian conditioning, or as printed."""


def check_choice(name: str, value: Any, words: Sequence[str], low_open: bool) -> Any:
    """A parameter that is one of ``words`` or a number (> 0 or >= 0)."""
    if isinstance(value, str):
        if value not in words:
            raise ValueError(
                f"parameter {name}: expected a number or one of {', '.join(words)}, got {value!r}"
            )
        return value
    return check_number(name, value, low=0.0, low_open=low_open)


def smooth_demonstrations(normalised: np.ndarray, bandwidth: float) -> np.ndarray:
    """Smooth each time-normalised demonstration with the reference's own model.

    Parameters
    ----------
    normalised : ndarray of shape (M, N, D)
        Time-normalised demonstrations.
    bandwidth : float
        Smoother bandwidth in steps (:func:`.noise_from_bandwidth` with M = 1); 0 returns
        ``normalised`` unchanged.

    Returns
    -------
    smoothed : ndarray of shape (M, N, D)
    """
    if bandwidth == 0.0:
        return normalised
    m, n, d = normalised.shape
    # One smoother pass: the dimensions decouple, so the M demonstrations are M * D columns.
    columns = normalised.transpose(1, 0, 2).reshape(n, m * d)
    # Odd reflection about both ends: the smoother then passes through the end points, so a
    # plan still starts where its demonstrations started.
    pad = min(n - 1, int(np.ceil(8.0 * bandwidth)) + 2)
    head = 2.0 * columns[0] - columns[pad:0:-1]
    tail = 2.0 * columns[-1] - columns[-2 : -pad - 2 : -1]
    padded = np.concatenate([head, columns, tail])
    smoothed = kalman_smoother(padded, noise_from_bandwidth(bandwidth, 1)).means[:, : m * d]
    smoothed = smoothed[pad : pad + n]
    # Remove what is left of the end-point residuals (~1e-3 of the noise) with a ramp.
    ramp = np.linspace(0.0, 1.0, n)[:, None]
    smoothed += (1.0 - ramp) * (columns[0] - smoothed[0]) + ramp * (columns[-1] - smoothed[-1])
    return smoothed.reshape(n, m, d).transpose(1, 0, 2).copy()


FRAMES = ("cv", "absolute", "object")
"""Values of ``frame``: chosen by leave-one-out, the states as given, or the object frame."""


def object_origins(demos: Sequence[Demonstration]) -> np.ndarray:
    """Where eq. 12's initial condition points: ``xi^j(0)[:K] + xi_ini^j``, shape (M, K).

    With the initial condition the object's position relative to the instrument's start
    (eq. 12: the left tip minus the right tip), this is the object's position: the left tip.
    """
    return np.stack(
        [d.states[0, : d.initial_condition.shape[0]] + d.initial_condition for d in demos]
    )


def in_object_frame(demo: Demonstration, origin: np.ndarray) -> Demonstration:
    """``demo`` with its first K state columns measured from ``origin`` (K,)."""
    states = demo.states.copy()
    states[:, : origin.shape[0]] -= origin
    return Demonstration(demo.t, states, demo.initial_condition, demo.metadata)


class DTWLWRPlanner(Planner):
    """Osa et al.: Kalman/DTW time normalisation, then LWR conditioned on the initial condition.

    Learning (Algorithm 1, steps 1-4): each demonstration is resampled (``time_mode``),
    aligned to a Kalman-smoothed reference by DTW with the step pattern of eq. 6 (iterated,
    the mean time map kept at the identity), read at the warped times, smoothed, and stored
    with its initial condition; the kernel radius ``d`` and the regularisation ``reg`` are
    chosen by leave-one-out cross-validation over the training demonstrations
    (:mod:`.tuning`) unless fixed. Planning (step 5): the box kernel of eq. 7 selects the
    demonstrations within ``d`` of the query, and the conditional expectation of eq. 11
    (Gaussian conditioning, with the sign of the printed equation corrected) gives every
    step; it collapses to one weighted sum of the time-normalised demonstrations, and what
    does not depend on the query (the inverse of Sigma_ini for the all-in kernel) is
    computed once at ``fit``.

    Parameters
    ----------
    n_steps : int, default 200
        Number N of reference steps, and of steps of every plan (3 to MAX_STEPS = 100 000).
    d : float, "cv" or "diameter", default "cv"
        Kernel radius of eq. 7 in the units of the initial condition (> 0). ``"cv"``: chosen
        by leave-one-out among :func:`.tuning.radius_grid` (from close to nearest-neighbour
        up to the diameter); ``"diameter"``: the largest distance between two training
        initial conditions (every query inside their hull uses every demonstration).
        Stored as ``d_``.
    max_iter : int, default 10
        Maximum rounds of reference smoothing and DTW (Algorithm 1, steps 2-3; >= 1).
    tol : float, default 1.0
        The rounds stop when no time map moved by more than ``tol`` reference steps since
        the previous round (0: only when the alignment no longer changes at all).
    smoother_bandwidth : float, default 2.0
        Bandwidth of the Kalman smoother of the reference, in reference steps (> 0): with
        R = I, Q = (1 / M) / bandwidth**4 and P = Q / 3 (see ``kalman.noise_from_bandwidth``).
    warp_smoothing : float, default 3.0
        Standard deviation, in reference steps, of the monotone Gaussian smoothing of each
        time map tau^j (>= 0; 0 keeps the piecewise-linear map of the warping path). Eq. 6
        adds one local cost per reached cell, so its optimal paths favour the long steps
        and zigzag between (2, 1) and (1, 2); read raw, that wobble multiplies the jerk of
        the time-normalised demonstrations tens of times.
    reg : float or "cv", default "cv"
        Regularisation of Sigma_ini relative to its trace (>= 0): Sigma_ini + reg * trace /
        K * I; 0 uses the pseudo-inverse. ``"cv"``: chosen by leave-one-out among
        :data:`.tuning.REG_GRID`, whose largest value makes eq. 11 the kernel-weighted mean.
        Stored as ``reg_``.
    metric : str, default "euclidean"
        Local cost of DTW: "euclidean", "sqeuclidean" or "cityblock".
    demo_bandwidth : float, default 2.0
        Bandwidth, in reference steps, of the Kalman smoother (the model of eqs. 2 and 4
        with M = 1) applied to each time-normalised demonstration before LWR (>= 0; 0 uses
        them as read, the literal Algorithm 1). The weights of eq. 11 can be negative, which
        amplifies the demonstrations' tremor; smoothing here costs nothing at plan time.
    time_mode : {"resample", "common_step"}, default "resample"
        ``"resample"``: every demonstration resampled to N samples over its own duration
        before DTW (any duration ratio aligns; eq. 6 bounds the local speed ratio).
        ``"common_step"``: resampled at one common time step (durations within 1/2..2 of
        the median only; the others are dropped with a warning, or raise with ``strict``).
    recentre : bool, default True
        Keep the mean time map at the identity after every round of steps 2-3 (no drift
        of the reference's time axis; the rounds converge). False: the printed Algorithm 1.
    strict : bool, default False
        Raise :class:`PlanningError` for a demonstration that cannot be aligned instead of
        dropping it with a warning naming it.
    sign : {"plus", "minus"}, default "plus"
        Sign of the covariance term of eq. 11: "plus" is Gaussian conditioning, "minus" the
        printed equation (which moves the plan away from the demonstrations that resemble
        the query).
    blend : bool, default True
        Shrink the covariance term of eq. 11 per aligned step by ``c_i`` in [0, 1], fitted
        by leave-one-out over the training demonstrations (:mod:`.tuning`): the plan is
        ``mean_i + c_i (eq11_i - mean_i)``, so the initial condition weighs where it predicts
        the motion (the start) and not where it only adds noise. False: eq. 11 at every step.
    anchor : bool or "cv", default "cv"
        With ``blend``, shrink the covariance term towards the kernel-weighted mean of the
        demonstrations' displacements from their starts, added to eq. 11's start
        (:func:`.tuning.anchored_base`), instead of towards the kernel-weighted mean: the
        start stays where the initial condition puts it and the rest of the motion falls
        back to the mean motion from there (the touch comes back to where it started).
        That start has its own regularisation ``start_reg_`` (:func:`.tuning.start_regs`),
        so a strong shrinkage of the motion does not pull the start off the given start
        point. ``"cv"``: whichever of the two has the lower leave-one-out error. Stored as
        ``anchor_``. On the emulated touch (5 seeds x 9 folds) it turns 31 successes as
        planned into 38 (45 as executed, after the executive's contact clearance, against
        37): every return comes back within tolerance. On letters2d it keeps the
        benchmark's figures (median 0.448, worst letter F 3.6 % above the mean).
    condition : bool, default False
        In step 3, align each demonstration with the reference plus what its initial
        condition predicts (the per-step affine fit of the current round,
        :func:`.alignment.conditioned_offsets`), so that paths offset by their initial
        condition are aligned by their shape, not by their offset. False: one reference for
        all, the printed Algorithm 1 (on the emulated touch it turns 31 of 45 leave-one-out
        successes over 5 seeds into 33, but anchored it gives 37 against 38: it stays off).
    frame : {"cv", "absolute", "object"}, default "cv"
        The frame the first K state columns are learned in. ``"absolute"``: as given (the
        paper, eq. 13). ``"object"``: measured from where eq. 12's initial condition points,
        ``xi^j(0)[:K] + xi_ini^j`` (:func:`object_origins`; the left tip, when the initial
        condition is the left tip minus the right tip): every step of alignment and LWR runs
        on the demonstrations in that frame, and a plan adds back eq. 11 of the origins
        (regularisation ``origin_reg_``, chosen like ``start_reg_``). In the object's frame
        the touch's contact is the same point for every demonstration, so the plan cannot
        cut the corner a weighted sum of absolute paths cuts when they wind around the
        shaft from different sides (emulated touch, 5 seeds x 9 folds: 38 leave-one-out
        successes as planned in the absolute frame, 43 in the object frame, 42 with
        ``"cv"``). Needs K <= D. ``"cv"``: both, and the one with
        the lower leave-one-out error (the error of the origin's prediction included);
        ``"absolute"`` when nothing is tuned. Stored as ``frame_``.

    Attributes
    ----------
    reference_ : ndarray of shape (N, 2 D)
        Reference trajectory z: positions, then velocities (units per second).
    paths_ : list of ndarray of shape (L_j, 2)
        DTW warping path of each demonstration against the reference (last round, before
        the time map is smoothed and re-centred).
    tau_ : ndarray of shape (M, N)
        Time maps tau_i^j, seconds from the start of demonstration j.
    normalised_ : ndarray of shape (M, N, D)
        Time-normalised demonstrations xi_s^j(tau_i^j).
    lwr_states_ : ndarray of shape (M, N, D)
        ``normalised_`` after the ``demo_bandwidth`` smoother: what eqs. 8-11 average.
    initial_conditions_ : ndarray of shape (M, K)
        xi_ini^j.
    durations_ : ndarray of shape (M,)
        T^j in seconds.
    dtw_costs_ : ndarray of shape (M,)
        DTW total cost (eq. 5) of each demonstration against the reference.
    time_step_ : float
        Reference duration (median T^j) / (N - 1), seconds.
    d_ : float
        Kernel radius in use.
    reg_ : float
        Regularisation in use.
    cv_d_grid_, cv_reg_grid_ : ndarray of shape (A,) and (B,)
        The grids of the cross-validation (one value for a fixed parameter; both empty
        when neither is tuned).
    cv_errors_ : ndarray of shape (A, B)
        Mean leave-one-out error (aligned time, units of the states) of every pair.
    blend_ : ndarray of shape (N,)
        Per-step shrinkage c_i of the covariance term (ones without ``blend``).
    anchor_ : bool
        Whether the shrinkage is anchored at eq. 11's start.
    start_reg_ : float
        Regularisation of that start (:func:`.tuning.start_regs`; ``reg_`` without
        ``anchor_``).
    frame_ : str
        ``"absolute"`` or ``"object"``: the frame of ``normalised_``, ``lwr_states_`` and
        ``reference_``.
    origins_ : ndarray of shape (M, K)
        :func:`object_origins` of the demonstrations learned from (zeros when K > D).
    origin_reg_ : float
        Regularisation of eq. 11 of the origins (object frame).
    cv_score_ : float
        Mean leave-one-out error of the chosen configuration (-1 without cross-validation).
    n_iter_ : int
        Rounds of steps 2-3 performed.
    converged_ : bool
        Whether the alignment stopped changing within ``max_iter`` rounds.
    shifts_ : list of float
        Largest change of a time map in each round, in reference steps.
    kept_ : ndarray of shape (M,)
        Indices, in the demonstrations given to ``fit``, of those learned from.
    dropped_ : list of str
        One line per demonstration left out (name and reason).
    mu_ini_, centred_, precision_ : ndarray of shape (K,), (M, K), (K, K)
        Eqs. 8-9 for the kernel holding every demonstration (computed once at ``fit``).
    gain_ : ndarray of shape (M, K)
        ``sign / M * centred_ @ precision_``: eq. 11's weights minus 1 / M are
        ``gain_ @ (query - mu_ini_)`` for that kernel.
    ic_radius_ : float
        Largest distance of a training initial condition from ``mu_ini_``.
    mean_flat_, slope_ : ndarray of shape (N * D,) and (K, N * D)
        For that kernel the plan is affine in the query: ``mean_flat_ + (query - mu_ini_)
        @ slope_`` (the shrunk eq. 11, flattened), computed once at ``fit``.
    affine_ : ndarray of shape (1 + K, N * D + M)
        ``[[mean_flat_, 1 / M], [slope_, gain_.T]]``: for that kernel ``[1, query - mu_ini_]
        @ affine_`` is the flattened plan followed by its weights (one matrix product).
    duration_all_ : float
        Mean duration of the demonstrations (the plan's duration for that kernel).
    ones_ : ndarray of shape (M,)
        Ones: a copy is the kernel h of that kernel.
    phase_ : ndarray of shape (N,)
        linspace(0, 1, N): the plan's times are ``phase_ * duration``.
    blend_flat_ : ndarray of shape (N * D,)
        ``blend_`` repeated over the D columns of each step (the plan's flat layout).
    """

    name = "dtw_lwr"
    state_spec: ClassVar[dict[str, str]] = {
        "reference_": "float[n_steps,2*D]",
        "paths_": "arrays[int[*,2]]",
        "tau_": "float[M,n_steps]",
        "normalised_": "float[M,n_steps,D]",
        "lwr_states_": "float[M,n_steps,D]",
        "initial_conditions_": "float[M,K]",
        "durations_": "float[M]",
        "dtw_costs_": "float[M]",
        "time_step_": "float",
        "n_iter_": "int",
        "converged_": "bool",
        "shifts_": "list[float]",
        "kept_": "int[M]",
        "dropped_": "list[str]",
        "phase_": "float[n_steps]",
        "d_": "float",
        "reg_": "float",
        "blend_": "float[n_steps]",
        "cv_d_grid_": "float[A]",
        "cv_reg_grid_": "float[B]",
        "cv_errors_": "float[A,B]",
        "blend_flat_": "float[n_steps*D]",
        "mu_ini_": "float[K]",
        "centred_": "float[M,K]",
        "precision_": "float[K,K]",
        "gain_": "float[M,K]",
        "ic_radius_": "float",
        "mean_flat_": "float[n_steps*D]",
        "slope_": "float[K,n_steps*D]",
        "duration_all_": "float",
        "affine_": "float[1+K,n_steps*D+M]",
        "ones_": "float[M]",
        "anchor_": "bool",
        "start_reg_": "float",
        "frame_": "str",
        "origins_": "float[M,K]",
        "origin_reg_": "float",
        "cv_score_": "float",
    }

    def __init__(
        self,
        n_steps: int = 200,
        d: float | str = "cv",
        max_iter: int = 10,
        tol: float = 1.0,
        smoother_bandwidth: float = 2.0,
        warp_smoothing: float = 3.0,
        reg: float | str = "cv",
        metric: str = "euclidean",
        demo_bandwidth: float = 2.0,
        time_mode: str = "resample",
        recentre: bool = True,
        strict: bool = False,
        sign: str = "plus",
        blend: bool = True,
        condition: bool = False,
        anchor: bool | str = "cv",
        frame: str = "cv",
    ) -> None:
        self.n_steps = check_number("n_steps", n_steps, low=3, high=MAX_STEPS, integer=True)
        self.d = check_choice("d", d, ("cv", "diameter"), low_open=True)
        self.max_iter = check_number("max_iter", max_iter, low=1, integer=True)
        self.tol = check_number("tol", tol, low=0.0)
        self.smoother_bandwidth = check_number(
            "smoother_bandwidth", smoother_bandwidth, low=0.0, low_open=True
        )
        self.warp_smoothing = check_number("warp_smoothing", warp_smoothing, low=0.0)
        self.reg = check_choice("reg", reg, ("cv",), low_open=False)
        for pname, value, allowed in (
            ("metric", metric, METRICS),
            ("time_mode", time_mode, TIME_MODES),
            ("sign", sign, tuple(SIGNS)),
        ):
            if value not in allowed:
                raise ValueError(
                    f"parameter {pname}: expected one of {', '.join(allowed)}, got {value!r}"
                )
        self.metric, self.time_mode, self.sign = metric, time_mode, sign
        self.demo_bandwidth = check_number("demo_bandwidth", demo_bandwidth, low=0.0)
        for pname, value in (
            ("recentre", recentre),
            ("strict", strict),
            ("blend", blend),
            ("condition", condition),
        ):
            if not isinstance(value, bool):
                raise ValueError(f"parameter {pname}: expected true or false, got {value!r}")
        self.recentre, self.strict, self.blend = recentre, strict, blend
        if not (isinstance(anchor, bool) or anchor == "cv"):
            raise ValueError(f"parameter anchor: expected true, false or 'cv', got {anchor!r}")
        self.condition, self.anchor = condition, anchor
        if frame not in FRAMES:
            raise ValueError(f"parameter frame: expected one of {', '.join(FRAMES)}, got {frame!r}")
        self.frame = frame

    def fit(self, demos: Sequence[Demonstration]) -> Self:
        """Time-normalise the demonstrations, tune the kernel, store what planning needs.

        Parameters
        ----------
        demos : list of Demonstration
            At least two, all of the same state dimension D and initial-condition length K.

        Returns
        -------
        self : DTWLWRPlanner

        Raises
        ------
        PlanningError
            For fewer than two demonstrations, mismatched dimensions, fewer than two that
            can be aligned, (``strict``) one that cannot be aligned (naming it), or
            ``frame="object"`` with an initial condition longer than the state.
        """
        validate_demonstrations(demos, min_demos=2)
        frames = self._frames(demos)
        if len(frames) == 1:
            return self._fit_in(demos, frames[0])
        fits = [copy.copy(self)._fit_in(demos, frame) for frame in frames]
        best = min(fits, key=lambda fit: fit.cv_score_)
        for key, value in vars(best).items():
            if key.endswith("_") and not key.startswith("_"):
                setattr(self, key, value)
        return self

    def _frames(self, demos: Sequence[Demonstration]) -> list[str]:
        """The frames to fit in: ``frame``, or both for ``"cv"`` when the object frame
        exists (K <= D) and the cross-validation runs (something is tuned)."""
        k, d = demos[0].initial_condition.shape[0], demos[0].states.shape[1]
        if self.frame == "object" and k > d:
            raise PlanningError(
                f"frame='object': the initial condition has {k} values and the state {d}; "
                "the object frame needs K <= D"
            )
        if self.frame != "cv":
            return [self.frame]
        return (
            ["absolute", "object"] if k <= d and self._cross_validates(len(demos)) else ["absolute"]
        )

    def _fit_in(self, demos: Sequence[Demonstration], frame: str) -> Self:
        """:meth:`fit` in one frame."""
        self.frame_ = frame
        k, d = demos[0].initial_condition.shape[0], demos[0].states.shape[1]
        self.origins_ = object_origins(demos) if k <= d else np.zeros((len(demos), k))
        if frame == "object":
            demos = [in_object_frame(x, o) for x, o in zip(demos, self.origins_, strict=True)]
        result = align(
            demos,
            n_steps=self.n_steps,
            smoother_bandwidth=self.smoother_bandwidth,
            warp_smoothing=self.warp_smoothing,
            max_iter=self.max_iter,
            tol=self.tol,
            metric=self.metric,
            time_mode=self.time_mode,
            recentre_maps=self.recentre,
            strict=self.strict,
            condition=self.condition,
        )
        kept = [demos[j] for j in result.kept]
        ics = np.stack([demo.initial_condition for demo in kept])
        self.origins_ = self.origins_[result.kept]
        self.reference_ = result.reference
        self.paths_ = result.paths
        self.tau_ = result.tau
        self.normalised_ = result.normalised
        self.lwr_states_ = smooth_demonstrations(result.normalised, self.demo_bandwidth)
        self.initial_conditions_ = ics
        self.durations_ = np.array([demo.duration for demo in kept])
        self.dtw_costs_ = result.costs
        self.time_step_ = result.time_step
        self.n_iter_ = result.n_iter
        self.converged_ = result.converged
        self.shifts_ = result.shifts
        self.kept_ = result.kept
        self.dropped_ = result.dropped
        self.phase_ = np.linspace(0.0, 1.0, self.n_steps)
        self._tune(ics)
        self.blend_flat_ = np.repeat(self.blend_, self.lwr_states_.shape[2])
        _, self.mu_ini_, self.centred_, self.precision_ = kernel_terms(
            ics, np.ones(ics.shape[0]), self.reg_
        )
        self.gain_ = SIGNS[self.sign] / ics.shape[0] * (self.centred_ @ self.precision_)
        self.ic_radius_ = float(np.sqrt((self.centred_**2).sum(axis=1)).max())
        flat = self.lwr_states_.reshape(ics.shape[0], -1)
        self.mean_flat_ = flat.mean(axis=0)
        slope = self.gain_.T @ flat  # eq. 11 minus the mean, per unit of query offset
        self.slope_ = slope * self.blend_flat_
        if self.anchor_:  # shrink towards the mean displacement from eq. 11's start
            n_dims = self.lwr_states_.shape[2]
            gain0 = self._all_in_gain(ics, self.start_reg_)
            start = np.tile(gain0.T @ flat[:, :n_dims], self.n_steps)
            self.slope_ += (1.0 - self.blend_flat_) * start
        if self.frame_ == "object":  # add eq. 11 of the origins back to the first K columns
            self._add_origin(ics, flat.shape[1] // self.n_steps)
        m = ics.shape[0]
        self.affine_ = np.block(
            [[self.mean_flat_, np.full(m, 1.0 / m)], [self.slope_, self.gain_.T]]
        )
        self.duration_all_ = float(self.durations_.mean())
        self.ones_ = np.ones(m)
        return self

    def _tune(self, ics: np.ndarray) -> None:
        """Set ``d_``, ``reg_``, ``blend_`` and the cross-validation curve (fixed values are
        kept; with ``blend`` the shrinkage is fitted even for fixed d and reg)."""
        if self.d == "cv":
            d_grid = radius_grid(ics)
        elif self.d == "diameter":
            d_grid = np.array([diameter_radius(ics)])
        else:
            d_grid = np.array([float(self.d)])
        reg_grid = np.array(REG_GRID if self.reg == "cv" else [float(self.reg)])
        if not self._cross_validates(ics.shape[0]):
            self.d_, self.reg_ = float(d_grid[0]), float(reg_grid[0])
            self.cv_d_grid_, self.cv_reg_grid_ = np.zeros(0), np.zeros(0)
            self.cv_errors_ = np.zeros((0, 0))
            self.blend_ = np.ones(self.lwr_states_.shape[1])
            self.anchor_, self.start_reg_, self.origin_reg_ = False, self.reg_, self.reg_
            self.cv_score_ = -1.0  # no cross-validation
            return
        sign = SIGNS[self.sign]
        origins = self.origins_ if self.frame_ == "object" else None
        cv = cross_validate(
            ics, self.lwr_states_, d_grid, reg_grid, sign, self.blend, self.anchor, origins
        )
        self.d_, self.reg_, self.blend_, self.anchor_ = cv.d, cv.reg, cv.blend, cv.anchor
        self.start_reg_, self.origin_reg_, self.cv_score_ = cv.start_reg, cv.origin_reg, cv.score
        self.cv_d_grid_, self.cv_reg_grid_, self.cv_errors_ = cv.d_grid, cv.reg_grid, cv.errors

    def _add_origin(self, ics: np.ndarray, n_dims: int) -> None:
        """Fold eq. 11 of the origins (all-in kernel, ``origin_reg_``) into ``mean_flat_``
        and ``slope_``: the plan stays one affine map of the query."""
        k = ics.shape[1]
        gain = self._all_in_gain(ics, self.origin_reg_)
        pad = np.zeros((1 + k, n_dims))
        pad[0, :k] = self.origins_.mean(axis=0)
        pad[1:, :k] = gain.T @ self.origins_
        self.mean_flat_ = self.mean_flat_ + np.tile(pad[0], self.n_steps)
        self.slope_ = self.slope_ + np.tile(pad[1:], self.n_steps)

    def _all_in_gain(self, ics: np.ndarray, reg: float) -> np.ndarray:
        """Eq. 11's weights minus 1 / M per unit of query offset, shape (M, K), for the kernel
        holding every demonstration and the regularisation ``reg`` (``gain_`` at ``reg_``)."""
        _, _, _, precision = kernel_terms(ics, np.ones(ics.shape[0]), reg)
        return SIGNS[self.sign] / ics.shape[0] * (self.centred_ @ precision)

    def _cross_validates(self, n_demos: int) -> bool:
        """Whether ``fit`` runs the leave-one-out (something is tuned, three demonstrations
        or more)."""
        return (self.d == "cv" or self.reg == "cv" or self.blend) and n_demos >= 3

    @staticmethod
    def _all_in_kernel(ics: np.ndarray, query: np.ndarray, d: float) -> bool:
        """Whether every demonstration lies within ``d`` of the query (``plan`` first tries
        the cheap sufficient test ||q - mu_ini|| + max_j ||xi_ini^j - mu_ini|| <= d, by the
        triangle inequality)."""
        diff = ics - query
        return bool(((diff * diff).sum(axis=1) <= d * d).all())

    def fit_report(self) -> dict[str, Any]:
        """The chosen d and reg, the cross-validation curve (-1 where a fold had an empty
        kernel), the shrinkage at the first and last step, the alignment's rounds and what
        was dropped (JSON-ready)."""
        self.check_fitted()
        return {
            "d": float(self.d_),
            "reg": float(self.reg_),
            "cv_d_grid": self.cv_d_grid_.tolist(),
            "cv_reg_grid": self.cv_reg_grid_.tolist(),
            "cv_errors": np.where(np.isfinite(self.cv_errors_), self.cv_errors_, -1.0).tolist(),
            "blend_start_end": [float(self.blend_[0]), float(self.blend_[-1])],
            "anchor": bool(self.anchor_),
            "start_reg": float(self.start_reg_),
            "frame": self.frame_,
            "origin_reg": float(self.origin_reg_),
            "n_iter": int(self.n_iter_),
            "converged": bool(self.converged_),
            "dropped": list(self.dropped_),
        }

    def plan(self, initial_condition: Any) -> Trajectory:
        """Plan from ``initial_condition`` by eq. 11 at every step (no side effects).

        Parameters
        ----------
        initial_condition : array-like of shape (K,)
            The query xi_ini,plan.

        Returns
        -------
        trajectory : Trajectory
            ``times`` of shape (N,) in seconds, from 0 to the mean duration of the
            demonstrations in the kernel; ``states`` of shape (N, D). ``diagnostics``:
            ``plan_ms``, ``weights`` (M,) (w_j, plan = sum_j w_j xi_s^j), ``kernel`` (M,)
            (h_j of eq. 7), ``n_in_kernel``, ``d``, ``reg`` and ``duration``. With the
            per-step shrinkage c = ``blend_``, step i of the plan is
            ``sum_j (h_j / n + c_i (w_j - h_j / n)) xi_s^j(tau_i^j)``, plus with ``anchor``
            ``(1 - c_i) sum_j (w_j - h_j / n) xi_s^j(tau_0^j)`` (the shrinkage towards the
            mean displacement from eq. 11's start).

        Raises
        ------
        NotFittedError
            Before :meth:`fit`.
        PlanningError
            For a query of the wrong length or with NaN/inf, or when no demonstration lies
            within ``d`` of it (the message gives the nearest distance and ``d``).
        """
        start = time.perf_counter()
        try:
            ics = self.initial_conditions_
        except AttributeError:
            self.check_fitted()  # raises NotFittedError
            raise
        m, k = ics.shape
        query = initial_condition
        if not (type(query) is np.ndarray and query.dtype == np.float64 and query.shape == (k,)):
            query = self.check_query(query, k)
        d = self.d_
        n_steps, n_dims = self.lwr_states_.shape[1], self.lwr_states_.shape[2]
        row = np.empty(k + 1)
        row[0] = 1.0
        offset = np.subtract(query, self.mu_ini_, out=row[1:])  # plan never writes to query
        square = float(offset @ offset)
        if not math.isfinite(square):  # NaN/inf in the query (check_query names it)
            query = self.check_query(query, k)
        if math.sqrt(square) + self.ic_radius_ <= d or self._all_in_kernel(ics, query, d):
            # the kernel fixed at fit: the plan is affine in the query
            h, n_in = self.ones_.copy(), m
            out = row @ self.affine_
            flat, weights = out[: n_steps * n_dims], out[n_steps * n_dims :]
            duration = self.duration_all_
        else:
            h = box_kernel(ics, query, d)
            n_in = int(h.sum())
            # eq. 11's weights at reg_, at the anchored start's and at the origins' (one set
            # of kernel statistics)
            w, w0, w_o = lwr_weights_at(
                ics, h, query, (self.reg_, self.start_reg_, self.origin_reg_), SIGNS[self.sign]
            )
            pair = np.empty((2, m))  # the kernel-weighted mean, and eq. 11 minus it
            pair[0] = h / n_in
            pair[1] = w - pair[0]
            rows = pair @ self.lwr_states_.reshape(m, n_steps * n_dims)
            flat = rows[1] * self.blend_flat_  # c_i repeated over the D columns of step i
            if self.anchor_:  # (1 - c_i) times eq. 11's start minus the mean's start
                start = (w0 - pair[0]) @ self.lwr_states_[:, 0, :]
                flat.reshape(n_steps, n_dims)[:] += np.outer(1.0 - self.blend_, start)
            flat += rows[0]
            if self.frame_ == "object":  # back from the object frame: eq. 11 of the origins
                flat.reshape(n_steps, n_dims)[:, :k] += w_o @ self.origins_
            weights = pair[0] + pair[1]
            duration = float(h @ self.durations_) / n_in
        times = self.phase_ * duration
        diagnostics = {
            "weights": weights,
            "kernel": h,
            "n_in_kernel": n_in,
            "d": d,
            "reg": self.reg_,
            "duration": duration,
        }
        states = flat.reshape(n_steps, n_dims)
        diagnostics["plan_ms"] = (time.perf_counter() - start) * 1e3
        # Valid by construction: float64, N rows each, times increasing (duration > 0) and
        # the states an affine map of finite arrays at a finite query.
        return Trajectory.trusted(times, states, diagnostics)


class LiteralDTWLWRPlanner(DTWLWRPlanner):
    """The printed Algorithm 1 and eqs. 7-11, every deviation of ``dtw_lwr`` switched off
    but the sign of eq. 11 (``sign="minus"`` gives the printed one).

    Registered as ``dtw_lwr_literal`` so that ``lfd eval`` reports it beside the default:
    common time step (``time_mode="common_step"``), no re-centring, no smoothing of the
    time maps or of the demonstrations, one reference for all (``condition=False``), the
    fixed radius ``d="diameter"``, no regularisation (``reg=0``: the pseudo-inverse) and no
    per-step shrinkage (``blend=False``, ``anchor=False``), the states as given
    (``frame="absolute"``). The parameters are those of :class:`DTWLWRPlanner`, with these
    defaults.
    """

    name = "dtw_lwr_literal"

    def __init__(
        self,
        n_steps: int = 200,
        d: float | str = "diameter",
        max_iter: int = 10,
        tol: float = 1.0,
        smoother_bandwidth: float = 2.0,
        warp_smoothing: float = 0.0,
        reg: float | str = 0.0,
        metric: str = "euclidean",
        demo_bandwidth: float = 0.0,
        time_mode: str = "common_step",
        recentre: bool = False,
        strict: bool = False,
        sign: str = "plus",
        blend: bool = False,
        condition: bool = False,
        anchor: bool | str = False,
        frame: str = "absolute",
    ) -> None:
        super().__init__(
            n_steps=n_steps,
            d=d,
            max_iter=max_iter,
            tol=tol,
            smoother_bandwidth=smoother_bandwidth,
            warp_smoothing=warp_smoothing,
            reg=reg,
            metric=metric,
            demo_bandwidth=demo_bandwidth,
            time_mode=time_mode,
            recentre=recentre,
            strict=strict,
            sign=sign,
            blend=blend,
            condition=condition,
            anchor=anchor,
            frame=frame,
        )
