"""Time normalisation of the demonstrations: Algorithm 1, steps 1-3 (Osa et al., III-B).

1. initial time map tau_i^j = i T^j / (N - 1), i = 0..N-1 (eq. 3, with N samples that
   include both ends, so every time-normalised demonstration starts at its start and ends
   at its end);
2. reference z <- KalmanSmoother(y, tau) (eqs. 1, 2, 4; :mod:`.kalman`);
3. tau^j <- DTW(z, y^j) (eqs. 5, 6; :mod:`.dtw`);

steps 2 and 3 repeat until the time maps stop changing or ``max_iter`` rounds.

Demonstrations come with different lengths and sample rates, so before DTW each one is
resampled. Two modes (``time_mode``):

- ``"resample"`` (default): each demonstration is resampled to N samples over its own
  duration (the phase of eq. 3), so every DTW compares two sequences of N samples. The slope
  constraint of eq. 6 then bounds the *local* speed ratio (1/2..2 of the demonstration's own
  mean speed), not the ratio of total durations: demonstrations of any duration align.
- ``"common_step"``: each one is resampled onto one common time step,
  ``dt = median(T^j) / (N - 1)`` (the reference's own step): sequence lengths then reflect
  durations, and one DTW step (1, 1) means "same speed". The slope constraint can only
  align durations within 1/2..2 of the reference's; a demonstration outside is dropped with
  a warning naming it (``strict=True``: a :class:`PlanningError` instead).

Re-centring (``recentre``, default on): the reference is an average of the demonstrations
read at their time maps, so nothing ties its own time axis down, and iterating steps 2-3
lets it drift (a reference that slows down where the demonstrations do, round after round).
After every round the time maps are composed with the inverse of their mean phase map
(phase = tau^j / T^j), which keeps the mean time map at the identity: the reference then
runs at the demonstrations' average pace. The discrete DTW paths can still flip between
two near-equal alignments of one stretch from round to round (a limit cycle of 1-4 steps);
with re-centring on, a round that does not shrink the largest change of a time map by at
least 30 % is relaxed: the k-th such round moves the maps only 2**-k of the way to the new
alignment (the flip halves, then quarters...), so the rounds converge (``converged``,
``n_iter`` and the per-round ``shifts`` report it): over 5 seeds x 9 leave-one-out folds of
each of the three tasks, within 6 rounds on touch and 4 on the loops (``max_iter`` 10).

Conditioning (``condition``, off by default): the reference of demonstration j is the
smoothed reference plus what j's initial condition predicts at every aligned step
(:func:`conditioned_offsets`), so demonstrations whose paths are offset by their initial
conditions (the touch's contact moves with the left tip) are aligned by their shape.

A warping path is strictly increasing in both indices, but a (2, 1) step skips a reference
index and a (1, 2) step skips a demonstration sample. The time map tau_i^j is therefore the
linear interpolation of the path at every reference index i, optionally smoothed by a light
monotone Gaussian filter (``warp_smoothing``), and the demonstration is read at the
fractional time tau_i^j by linear interpolation of its samples: no staircase from repeated
or skipped samples reaches what LWR averages.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from runtime.planning import Demonstration, PlanningError, check_number, validate_demonstrations

from .dtw import dtw, dtw_batch
from .kalman import kalman_smoother, noise_from_bandwidth


@dataclass(frozen=True)
class Alignment:
    """Result of :func:`align` (every field is also learned state of the planner).

    Attributes
    ----------
    reference : ndarray of shape (N, 2 D)
        The reference trajectory z (positions, then velocities in units per second) that
        the final warping paths were computed against.
    paths : list of ndarray of shape (L_j, 2)
        Warping path of each demonstration: (reference index, sample index of the
        demonstration resampled at ``time_step``).
    tau : ndarray of shape (M, N)
        Time map tau_i^j: seconds from the start of demonstration j at reference step i.
    normalised : ndarray of shape (M, N, D)
        Demonstration j read at tau_i^j (the time-normalised demonstrations).
    costs : ndarray of shape (M,)
        DTW total cost (eq. 5) of each demonstration against the reference.
    time_step : float
        The common time step dt in seconds (reference duration / (N - 1)).
    n_iter : int
        Rounds of steps 2-3 performed.
    converged : bool
        True if the last round left every time map unchanged (within ``tol``).
    kept : ndarray of shape (M,), dtype int
        Indices (into the demonstrations given) of the demonstrations aligned; the other
        fields hold these only.
    dropped : list of str
        One line per demonstration left out (its name and why).
    shifts : list of float
        Largest change of a time map in each round, in reference steps.
    """

    reference: np.ndarray
    paths: list[np.ndarray]
    tau: np.ndarray
    normalised: np.ndarray
    costs: np.ndarray
    time_step: float
    n_iter: int
    converged: bool
    kept: np.ndarray
    dropped: list[str]
    shifts: list[float]


CONDITION_RIDGE = 0.01
"""Ridge of the per-step affine fit of :func:`conditioned_offsets`, relative to the trace of
the initial conditions' scatter over K."""

_CONTRACTION = 0.7  # a round whose shift is not below this share of the last one is damped

TIME_MODES = ("resample", "common_step")
"""Accepted values of ``time_mode`` (see the module docstring)."""


def demo_name(demo: Demonstration, j: int) -> str:
    """How errors name demonstration ``j``: ``demos[j]`` plus its metadata name if any."""
    name = demo.metadata.get("name")
    return f"demos[{j}] ({name})" if name else f"demos[{j}]"


def read_states(demo: Demonstration, times: np.ndarray) -> np.ndarray:
    """The demonstration's states at ``times`` (seconds from its start), linearly interpolated.

    Parameters
    ----------
    demo : Demonstration
        T samples of dimension D.
    times : ndarray of shape (N,)
        Query times, clipped to ``[0, duration]``.

    Returns
    -------
    states : ndarray of shape (N, D)
    """
    t = demo.t - demo.t[0]
    tq = np.clip(times, 0.0, t[-1])
    idx = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.shape[0] - 2)
    frac = ((tq - t[idx]) / (t[idx + 1] - t[idx]))[:, None]
    return demo.states[idx] * (1.0 - frac) + demo.states[idx + 1] * frac


def initial_time_map(duration: float, n_steps: int) -> np.ndarray:
    """Eq. 3: tau_i = i T / (N - 1) for i = 0..N-1, in seconds; shape (N,)."""
    return np.linspace(0.0, duration, n_steps)


def resampled_length(duration: float, time_step: float) -> int:
    """Number of samples of a demonstration of ``duration`` at the common ``time_step``."""
    return max(2, round(duration / time_step) + 1)


def time_map_from_path(path: np.ndarray, n_steps: int) -> np.ndarray:
    """Fractional sample index of the demonstration at every reference index.

    Parameters
    ----------
    path : ndarray of shape (L, 2)
        Warping path (reference index, demonstration index), strictly increasing in both.
    n_steps : int
        Number of reference steps N.

    Returns
    -------
    index : ndarray of shape (N,)
        Linear interpolation of the path at i = 0..N-1 (strictly increasing).
    """
    return np.interp(np.arange(n_steps, dtype=np.float64), path[:, 0], path[:, 1])


def smooth_time_map(index: np.ndarray, sigma: float) -> np.ndarray:
    """Light monotone smoothing of a time map by a Gaussian of ``sigma`` steps.

    The map is extended past each end by point reflection (2 tau_0 - tau_k), which keeps it
    increasing; a convolution with a non-negative kernel keeps an increasing sequence
    increasing, and the reflection makes both end values exact.

    Parameters
    ----------
    index : ndarray of shape (N,)
        Increasing time map.
    sigma : float
        Standard deviation in reference steps; 0 returns ``index`` unchanged.

    Returns
    -------
    smoothed : ndarray of shape (N,)
    """
    n = index.shape[0]
    radius = min(int(np.ceil(4.0 * sigma)), n - 1)
    if sigma <= 0 or radius < 1:
        return index.copy()
    k = np.arange(-radius, radius + 1, dtype=np.float64)
    kernel = np.exp(-0.5 * (k / sigma) ** 2)
    kernel /= kernel.sum()
    left = 2.0 * index[0] - index[radius:0:-1]
    right = 2.0 * index[-1] - index[-2 : -radius - 2 : -1]
    padded = np.concatenate((left, index, right))
    smoothed = np.convolve(padded, kernel, mode="valid")
    smoothed[0], smoothed[-1] = index[0], index[-1]  # exact already, up to rounding
    return smoothed


def duration_problem(demo: Demonstration, name: str, n_steps: int, time_step: float) -> str:
    """Why ``demo`` cannot be aligned on the common time step under eq. 6 ('' if it can)."""
    ref_duration = time_step * (n_steps - 1)
    steps = resampled_length(demo.duration, time_step) - 1
    if n_steps - 1 <= 2 * steps and steps <= 2 * (n_steps - 1):
        return ""
    return (
        f"{name}: lasts {demo.duration:.6g} s but the reference lasts "
        f"{ref_duration:.6g} s (the median duration); the ratio "
        f"{demo.duration / ref_duration:.3g} is outside 1/2..2, which the slope "
        "constraint of DTW (eq. 6) cannot align in time_mode 'common_step' "
        "(time_mode 'resample' aligns any duration)"
    )


def select_alignable(
    demos: Sequence[Demonstration], n_steps: int, strict: bool
) -> tuple[list[int], list[str], float]:
    """The demonstrations the common time step can align (``time_mode="common_step"``).

    The median duration is recomputed after every drop, until every remaining one fits.

    Returns
    -------
    kept : list of int
        Indices of the alignable demonstrations.
    dropped : list of str
        One message per demonstration left out, naming it.
    time_step : float
        The common time step of the kept ones.

    Raises
    ------
    PlanningError
        With ``strict``, at the first demonstration that cannot be aligned; otherwise when
        fewer than two remain.
    """
    kept, dropped = list(range(len(demos))), []
    while True:
        time_step = float(np.median([demos[j].duration for j in kept])) / (n_steps - 1)
        problems = {
            j: duration_problem(demos[j], demo_name(demos[j], j), n_steps, time_step) for j in kept
        }
        bad = [j for j in kept if problems[j]]
        if not bad:
            return kept, dropped, time_step
        if strict:
            raise PlanningError(problems[bad[0]])
        worst = max(bad, key=lambda j: abs(np.log(demos[j].duration / time_step / (n_steps - 1))))
        kept.remove(worst)
        dropped.append(problems[worst] + "; dropped")
        if len(kept) < 2:
            raise PlanningError(
                "fewer than two demonstrations can be aligned: " + "; ".join(dropped)
            )


def recentre(phases: np.ndarray) -> np.ndarray:
    """Compose every phase map with the inverse of their mean, so their mean is the identity.

    Parameters
    ----------
    phases : ndarray of shape (M, N)
        Increasing phase maps tau_i^j / T^j from 0 to 1.

    Returns
    -------
    recentred : ndarray of shape (M, N)
        ``phi_j(mean^-1(s_i))`` at the uniform phases s_i = i / (N - 1); still increasing,
        from 0 to 1, with mean s_i (up to the linear interpolation of the inverse).
    """
    mean = phases.mean(axis=0)
    grid = np.linspace(0.0, 1.0, phases.shape[1])
    return np.stack([np.interp(grid, mean, phi) for phi in phases])


def conditioned_offsets(normalised: np.ndarray, ics: np.ndarray) -> np.ndarray:
    """What the initial condition predicts of each demonstration, step by step.

    The least-squares affine fit, at every aligned step, of the time-normalised
    demonstrations on their initial conditions (ridge-regularised by ``CONDITION_RIDGE``
    of the trace of their covariance), evaluated at each one's own initial condition,
    minus the mean: the reference of demonstration j is then ``z + offsets[j]``.

    Parameters
    ----------
    normalised : ndarray of shape (M, N, D)
    ics : ndarray of shape (M, K)

    Returns
    -------
    offsets : ndarray of shape (M, N, D)
    """
    m, n, d = normalised.shape
    x = ics - ics.mean(axis=0)
    y = (normalised - normalised.mean(axis=0)).reshape(m, n * d)
    gram = x.T @ x
    gram[np.diag_indices_from(gram)] += CONDITION_RIDGE * np.trace(gram) / x.shape[1] + 1e-300
    hat = x @ np.linalg.solve(gram, x.T)  # (M, M)
    return (hat @ y).reshape(m, n, d)


def _warp_round(
    demos: Sequence[Demonstration],
    resampled: list[np.ndarray],
    references: np.ndarray,
    warp_smoothing: float,
    metric: str,
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """Step 3 for every demonstration (against ``references[j]``, shape (M, N, D)): paths,
    time maps (seconds) and DTW costs."""
    n_steps = references.shape[1]
    taus = np.empty((len(demos), n_steps))
    if len({samples.shape[0] for samples in resampled}) == 1:  # one batch (resample mode)
        costs, paths = dtw_batch(references, np.stack(resampled), metric=metric)
    else:
        pairs = [dtw(r, y, metric=metric) for r, y in zip(references, resampled, strict=True)]
        costs = np.array([cost for cost, _ in pairs])
        paths = [path for _, path in pairs]
    for j, (demo, samples, path) in enumerate(zip(demos, resampled, paths, strict=True)):
        index = smooth_time_map(time_map_from_path(path, n_steps), warp_smoothing)
        taus[j] = index * (demo.duration / (samples.shape[0] - 1))
    return paths, taus, costs


def _resample_all(
    demos: Sequence[Demonstration], n_steps: int, time_mode: str, time_step: float
) -> list[np.ndarray]:
    """Each demonstration resampled for DTW: N samples, or at the common ``time_step``."""
    out = []
    for d in demos:
        n = n_steps if time_mode == "resample" else resampled_length(d.duration, time_step)
        out.append(read_states(d, np.linspace(0.0, d.duration, n)))
    return out


def _read_all(demos: Sequence[Demonstration], tau: np.ndarray) -> np.ndarray:
    """Demonstration j read at its time map tau^j; shape (M, N, D)."""
    return np.stack([read_states(d, tau_j) for d, tau_j in zip(demos, tau, strict=True)])


def align(
    demos: Sequence[Demonstration],
    n_steps: int = 200,
    smoother_bandwidth: float = 2.0,
    warp_smoothing: float = 3.0,
    max_iter: int = 10,
    tol: float = 1.0,
    metric: str = "euclidean",
    time_mode: str = "resample",
    recentre_maps: bool = True,
    strict: bool = False,
    condition: bool = False,
) -> Alignment:
    """Time-normalise demonstrations (Algorithm 1, steps 1-3).

    Parameters
    ----------
    demos : list of Demonstration
        M >= 2 demonstrations of the same dimension D.
    n_steps : int
        Number N of reference steps.
    smoother_bandwidth : float
        Kalman smoother bandwidth in reference steps (:func:`.noise_from_bandwidth`).
    warp_smoothing : float
        Standard deviation, in reference steps, of the monotone smoothing of each time map
        (:func:`smooth_time_map`); 0 keeps the piecewise-linear map of the path.
    max_iter : int
        Maximum number of rounds of steps 2-3.
    tol : float
        Convergence: stop when no time map moved by more than ``tol`` reference steps
        (``tol * T^j / (N - 1)`` seconds for demonstration j) since the previous round (0:
        when the alignment no longer changes at all).
    metric : str
        Local cost of DTW (:data:`.dtw.METRICS`).
    time_mode : {"resample", "common_step"}
        How demonstrations are resampled before DTW (see the module docstring).
    recentre_maps : bool
        Keep the mean time map at the identity after every round (:func:`recentre`), and
        damp a round that does not contract (see the module docstring).
    strict : bool
        In ``"common_step"`` mode, raise for a demonstration that cannot be aligned instead
        of dropping it with a warning.

    Returns
    -------
    Alignment

    Raises
    ------
    PlanningError
        For fewer than two demonstrations, mismatched dimensions, fewer than two alignable
        ones, or (``strict``) one that cannot be aligned.
    ValueError
        For a bad parameter value.
    """
    validate_demonstrations(demos, min_demos=2)
    n_steps = check_number("n_steps", n_steps, low=3, integer=True)
    max_iter = check_number("max_iter", max_iter, low=1, integer=True)
    tol = check_number("tol", tol, low=0.0)
    warp_smoothing = check_number("warp_smoothing", warp_smoothing, low=0.0)
    if time_mode not in TIME_MODES:
        raise ValueError(f"time_mode: expected one of {', '.join(TIME_MODES)}, got {time_mode!r}")
    if time_mode == "common_step":
        kept, dropped, time_step = select_alignable(demos, n_steps, strict)
    else:
        kept, dropped = list(range(len(demos))), []
        time_step = float(np.median([d.duration for d in demos])) / (n_steps - 1)
    for line in dropped:
        warnings.warn(line, stacklevel=2)
    demos = [demos[j] for j in kept]
    durations = np.array([d.duration for d in demos])
    ics = np.stack([d.initial_condition for d in demos])
    resampled = _resample_all(demos, n_steps, time_mode, time_step)
    noise = noise_from_bandwidth(smoother_bandwidth, len(demos))
    tau = np.stack([initial_time_map(d.duration, n_steps) for d in demos])  # eq. 3
    normalised = _read_all(demos, tau)
    n_dims, converged, n_iter, shifts = normalised.shape[2], False, 0, []
    damped = 0  # rounds damped so far: the k-th damped round moves 2**-k of the way
    step_j = durations[:, None] / (n_steps - 1)  # one reference step of each demo, seconds
    for n_iter in range(1, max_iter + 1):  # noqa: B007 - n_iter is reported
        reference = kalman_smoother(normalised, noise).means
        references = np.broadcast_to(reference[:, :n_dims], normalised.shape)
        if condition:
            references = references + conditioned_offsets(normalised, ics)
        paths, new_tau, costs = _warp_round(demos, resampled, references, warp_smoothing, metric)
        if recentre_maps:
            new_tau = recentre(new_tau / durations[:, None]) * durations[:, None]
            shift = float(np.max(np.abs(new_tau - tau) / step_j))
            if shifts and shift >= _CONTRACTION * shifts[-1]:  # a limit cycle: damp it
                damped += 1
                new_tau = tau + (new_tau - tau) / 2.0**damped
        shifts.append(float(np.max(np.abs(new_tau - tau) / step_j)))
        converged = shifts[-1] <= tol
        tau = new_tau
        normalised = _read_all(demos, tau)
        if converged:
            break
    reference[:, n_dims:] /= time_step  # velocity per step -> per second
    return Alignment(
        reference=reference,
        paths=paths,
        tau=tau,
        normalised=normalised,
        costs=costs,
        time_step=time_step,
        n_iter=n_iter,
        converged=converged,
        kept=np.array(kept, dtype=np.int64),
        dropped=dropped,
        shifts=shifts,
    )
