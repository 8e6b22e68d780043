"""Pure core of autonomous execution (the paper's Sec. IV-B): timing, placement, judging.

No messaging, no clock: :mod:`sim.executive` (the ``executive`` node) calls these.

Time scaling (:func:`time_scale`)
---------------------------------
The paper interpolated the planned trajectory with a cubic spline whose density set the
execution speed, chosen so that the autonomous completion time does not surpass 80 % of the
shortest manual completion time. Here the planned positions ``x_i`` at the planner's times
``t_i`` are fitted with a cubic spline ``S(u)`` over the normalised time
``u_i = (t_i - t_0) / (t_N - t_0)``: a least-squares cubic B-spline with a knot every
``knot_spacing_s`` of planned time (0.2 s: the motion of the task, up to a few Hz, is kept,
the measurement noise and tremor that a plan learned from recordings carries are not; the
largest distance between the spline and the plan is reported as ``fit_error_m``), or with
``knot_spacing_s = 0`` the interpolating cubic spline with natural end conditions. The motion
is played as ``x(t) = S(t / T)`` for ``0 <= t <= T``. Uniform time
scaling divides the velocity by ``T``, the acceleration by ``T^2`` and the jerk by ``T^3``,
so the shortest duration the limits allow is

    T_lim = max(max|S'| / v_max, sqrt(max|S''| / a_max), cbrt(max|S'''| / j_max))

(peaks per axis over a dense sampling, limits scaled by ``limit_fraction`` to leave Ruckig a
margin). With the target ``T* = ratio * shortest_demo - margin`` (``ratio`` 0.8), the
duration is ``T = max(T*, T_lim)``; when ``T_lim`` wins, the plan runs as fast as the limits
allow and :attr:`ScaledPlan.limited_by` names the binding limit. ``x(t)`` is sampled at
``sample_hz`` and sent to the interpolator, which follows it with one Ruckig update per tick
within the same limits.

Placement (:func:`placement_trajectory`)
----------------------------------------
The master emulator's collision-free minimum-jerk placement (:func:`sim.emulator.plan_placement`)
sampled as a two-arm trajectory.

Initial conditions (:func:`start_tips`, :func:`random_initial_conditions`)
--------------------------------------------------------------------------
An execution starts with the right tip at ``right_start`` (the nominal right tip by default)
and the left tip at ``right_start + ic`` (eq. 12), both checked as the demonstrations' starts
are (:func:`sim.tasks.make_script`). Random initial conditions are drawn *inside the
demonstrations' coverage*: uniformly in the bounding box of the training initial conditions,
kept when the nearest training initial condition is within the coverage radius (by default
the largest nearest-neighbour distance among the training initial conditions).

Judging (:func:`judge`)
-----------------------
On the slave's measured tips during the execution: :func:`sim.tasks.task_success` (the same
function as ``lfd eval``), the deviation of the measured path from the plan (distance of each
measured tip to the nearest point of its arm's planned path; mean and maximum), the
completion time against the shortest demonstration, the smallest distance between the
instruments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline, make_lsq_spline

from runtime.control.interpolation import Limits
from sim.emulator import PlacementPath, plan_placement
from sim.scene import DEFAULT_SCENE, Scene, shaft_axis_distances
from sim.tasks import Variability, make_script, task_success

__all__ = [
    "ScaledPlan",
    "coverage_radius",
    "judge",
    "keep_clearance",
    "path_deviation",
    "placement_trajectory",
    "random_initial_conditions",
    "start_tips",
    "time_scale",
]

_DENSE = 2000
"""Samples of the spline over [0, 1] to find its peaks."""


@dataclass(frozen=True, eq=False)
class ScaledPlan:
    """A planned trajectory retimed for execution.

    Attributes
    ----------
    times : ndarray of shape (M,)
        Seconds from the start, ``times[-1] == duration``.
    states : ndarray of shape (M, D)
        Tip positions (m).
    duration : float
        ``T`` (s).
    target_duration : float
        ``T*`` asked for (s).
    planned_duration : float
        The planner's own duration (s).
    limit_duration : float
        ``T_lim``, the shortest duration the limits allow (s).
    limited_by : str or None
        ``"velocity"``, ``"acceleration"`` or ``"jerk"`` when ``T_lim > T*``.
    peaks : dict of str to float
        Peak per-axis velocity, acceleration and jerk of the retimed plan.
    """

    times: np.ndarray
    states: np.ndarray
    duration: float
    target_duration: float
    planned_duration: float
    limit_duration: float
    limited_by: str | None
    peaks: dict[str, float] = field(default_factory=dict)
    fit_error_m: float = 0.0
    clearance_adjusted: int = 0

    def facts(self) -> dict[str, Any]:
        """JSON-able summary (no arrays)."""
        return {
            "duration_s": self.duration,
            "target_duration_s": self.target_duration,
            "planned_duration_s": self.planned_duration,
            "limit_duration_s": self.limit_duration,
            "limited_by": self.limited_by,
            "peaks": dict(self.peaks),
            "fit_error_m": self.fit_error_m,
            "n_samples": int(self.times.shape[0]),
            "clearance_adjusted": self.clearance_adjusted,
        }


def _check_plan(times: Any, states: Any) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(times, dtype=float)
    x = np.asarray(states, dtype=float)
    if t.ndim != 1 or t.size < 2 or x.ndim != 2 or x.shape[0] != t.size:
        raise ValueError(
            f"time_scale: expected times (N,) and states (N, D) with N >= 2, "
            f"got {t.shape} and {x.shape}"
        )
    if not (np.isfinite(t).all() and np.isfinite(x).all()):
        raise ValueError("time_scale: NaN or infinite value in the plan")
    if (np.diff(t) <= 0).any():
        raise ValueError("time_scale: times must strictly increase")
    return t, x


def time_scale(
    times: Any,
    states: Any,
    target_duration: float,
    limits: Limits,
    *,
    limit_fraction: float = 0.9,
    sample_hz: float = 100.0,
    knot_spacing_s: float = 0.2,
) -> ScaledPlan:
    """Retime a plan to last ``target_duration`` if the limits allow it (module docstring).

    Parameters
    ----------
    times : array-like of shape (N,)
        The planner's times (s), strictly increasing.
    states : array-like of shape (N, D)
        The planned positions (m).
    target_duration : float
        ``T*`` (s, > 0).
    limits : Limits
        The interpolator's per-axis velocity, acceleration and jerk limits.
    limit_fraction : float
        Fraction of each limit the retimed plan may use, in (0, 1].
    sample_hz : float
        Rate of the returned samples.
    knot_spacing_s : float
        Planned time between two knots of the least-squares spline (s); 0 interpolates.

    Returns
    -------
    ScaledPlan
    """
    t, x = _check_plan(times, states)
    if not (math.isfinite(target_duration) and target_duration > 0):
        raise ValueError(f"time_scale: target_duration must be > 0, got {target_duration!r}")
    if not 0 < limit_fraction <= 1:
        raise ValueError(f"time_scale: limit_fraction must be in (0, 1], got {limit_fraction!r}")
    u = (t - t[0]) / (t[-1] - t[0])
    spline = _spline(u, x, (t[-1] - t[0]) / knot_spacing_s if knot_spacing_s > 0 else 0.0)
    fit_error = float(np.linalg.norm(spline(u) - x, axis=1).max())
    dense = np.linspace(0.0, 1.0, _DENSE)
    peak_u = [float(np.abs(spline(dense, k)).max()) for k in (1, 2, 3)]
    lim = (
        limits.max_velocity * limit_fraction,
        limits.max_acceleration * limit_fraction,
        limits.max_jerk * limit_fraction,
    )
    needed = {
        "velocity": peak_u[0] / lim[0],
        "acceleration": math.sqrt(peak_u[1] / lim[1]),
        "jerk": math.cbrt(peak_u[2] / lim[2]),
    }
    binding = max(needed, key=needed.__getitem__)
    limit_duration = needed[binding]
    duration = max(float(target_duration), limit_duration)
    n = max(2, math.ceil(duration * sample_hz) + 1)
    out_t = np.linspace(0.0, duration, n)
    peaks = {
        name: peak_u[k] / duration ** (k + 1)
        for k, name in enumerate(("velocity", "acceleration", "jerk"))
    }
    return ScaledPlan(
        times=out_t,
        states=spline(out_t / duration),
        duration=duration,
        target_duration=float(target_duration),
        planned_duration=float(t[-1] - t[0]),
        limit_duration=limit_duration,
        limited_by=binding if limit_duration > target_duration else None,
        peaks=peaks,
        fit_error_m=fit_error,
    )


def _spline(u: np.ndarray, x: np.ndarray, n_pieces: float) -> Any:
    """Least-squares cubic B-spline with ``n_pieces`` equal pieces over [0, 1] (at most one
    per 4 samples); the interpolating natural cubic spline when that leaves fewer than 2."""
    pieces = min(round(n_pieces), (len(u) - 1) // 4)
    if pieces < 2:
        return CubicSpline(u, x, bc_type="natural")
    inner = np.linspace(0.0, 1.0, pieces + 1)[1:-1]
    knots = np.r_[[0.0] * 4, inner, [1.0] * 4]
    return make_lsq_spline(u, x, knots, k=3)


def keep_clearance(
    states: np.ndarray,
    arms: tuple[str, ...],
    held_left: np.ndarray,
    clearance: float,
    scene: Scene = DEFAULT_SCENE,
) -> tuple[np.ndarray, int]:
    """Move the right tip of every sample that comes closer than ``clearance`` to contact.

    The slave refuses any setpoint that makes the shafts touch (a ``collision`` fault), but a
    touch is a contact task: a plan that reaches contact, even by micrometres, would stop the
    execution. This keeps the right tip ``clearance`` short of contact (as the surgeon's own
    touch stops short), pushing it along the gradient of the shafts' distance (its shaft
    pivots about its port); samples farther than that are unchanged.

    Parameters
    ----------
    states : ndarray of shape (M, 3 * len(arms))
        The retimed plan, 3 columns per arm of ``arms`` (right first when present).
    arms : tuple of str
    held_left : ndarray of shape (3,)
        The left tip when the plan does not move the left arm.
    clearance : float
        Distance (m) kept from contact (the shafts' axes stay ``2 r + clearance`` apart).

    Returns
    -------
    states : ndarray of shape (M, 3 * len(arms))
        A copy, adjusted.
    n_adjusted : int
        Samples whose right tip was moved.
    """
    out = np.array(states, dtype=float, copy=True)
    if "right" not in arms:
        return out, 0
    r0 = 3 * arms.index("right")
    right = out[:, r0 : r0 + 3]
    left = (
        out[:, 3 * arms.index("left") :][:, :3]
        if "left" in arms
        else np.tile(held_left, (len(out), 1))
    )
    limit = 2.0 * scene.shaft_radius + clearance
    near = np.nonzero(shaft_axis_distances(right, left, scene) < limit)[0]
    steps = 1e-5 * np.vstack([np.eye(3), -np.eye(3)])
    for i in near:
        for _ in range(20):
            d = float(shaft_axis_distances(right[i][None], left[i][None], scene)[0])
            if d >= limit:
                break
            probe = shaft_axis_distances(right[i] + steps, np.tile(left[i], (6, 1)), scene)
            grad = (probe[:3] - probe[3:]) / 2e-5
            right[i] += grad * (limit - d + 1e-6) / max(float(grad @ grad), 1e-12)
    return out, len(near)


def start_tips(
    task: str, initial_condition: Any, right_start: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """Right and left tips (3,) at the start of an execution from ``initial_condition``.

    Raises
    ------
    ValueError
        A start outside the scene (as :func:`sim.tasks.make_script` checks it).
    """
    script = make_script(task, initial_condition, 0, Variability.none(), right_start=right_start)
    return script.right_start, script.left_start


def placement_trajectory(
    from_tips: tuple[Any, Any],
    to_tips: tuple[Any, Any],
    *,
    min_duration: float = 0.5,
    max_speed: float = 0.1,
    clearance: float = 0.002,
    sample_hz: float = 100.0,
) -> tuple[np.ndarray, np.ndarray, PlacementPath]:
    """The collision-free placement of both tips as a trajectory.

    Returns
    -------
    times : ndarray of shape (M,)
    states : ndarray of shape (M, 6)
        Right then left tip.
    path : PlacementPath
        Its route and clearance.
    """
    path = plan_placement(
        from_tips, to_tips, min_duration=min_duration, max_speed=max_speed, clearance=clearance
    )
    n = max(2, math.ceil(path.duration * sample_hz) + 1)
    times = np.linspace(0.0, path.duration, n)
    states = np.array([np.concatenate(path.sample(float(t))) for t in times])
    return times, states, path


def coverage_radius(initial_conditions: Any) -> float:
    """The largest nearest-neighbour distance among training initial conditions (M, K)."""
    ics = np.asarray(initial_conditions, dtype=float)
    if ics.ndim != 2 or ics.shape[0] < 2:
        raise ValueError(f"coverage_radius: expected (M, K) with M >= 2, got {ics.shape}")
    d = np.linalg.norm(ics[:, None, :] - ics[None, :, :], axis=2)
    np.fill_diagonal(d, np.inf)
    return float(d.min(axis=1).max())


def random_initial_conditions(
    initial_conditions: Any, n: int, seed: int, *, radius: float | None = None
) -> np.ndarray:
    """``n`` initial conditions inside the coverage of the training ones (module docstring).

    Parameters
    ----------
    initial_conditions : array-like of shape (M, K)
        The training initial conditions.
    n : int
        How many to draw.
    seed : int
        Seed of the draw.
    radius : float, optional
        Coverage radius (m); default :func:`coverage_radius`.

    Returns
    -------
    ndarray of shape (n, K)
    """
    ics = np.asarray(initial_conditions, dtype=float)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"random_initial_conditions: n must be a positive integer, got {n!r}")
    r = coverage_radius(ics) if radius is None else float(radius)
    lo, hi = ics.min(axis=0), ics.max(axis=0)
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    for _ in range(1000 * n):
        q = rng.uniform(lo, hi)
        if np.linalg.norm(ics - q, axis=1).min() <= r:
            out.append(q)
            if len(out) == n:
                return np.array(out)
    raise ValueError(f"random_initial_conditions: found {len(out)} of {n} within {r:.4g} m")


def path_deviation(measured: np.ndarray, planned: np.ndarray) -> np.ndarray:
    """Distance (K,) of each measured point (K, 3) to the planned polyline (M, 3)."""
    a, b = planned[:-1], planned[1:]
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    out = np.empty(len(measured))
    for start in range(0, len(measured), 256):
        p = measured[start : start + 256]
        s = np.clip(np.einsum("kij,ij->ki", p[:, None, :] - a[None], ab) / denom, 0.0, 1.0)
        closest = a[None] + s[..., None] * ab[None]
        out[start : start + 256] = np.linalg.norm(p[:, None, :] - closest, axis=2).min(axis=1)
    return out


def _plain(value: Any) -> bool | float:
    return bool(value) if isinstance(value, bool | np.bool_) else float(value)


def judge(
    task: str,
    plan: ScaledPlan,
    arms: tuple[str, ...],
    right: Any,
    left: Any,
    completion_s: float | None,
    shortest_demo_s: float,
    ratio: float = 0.8,
) -> dict[str, Any]:
    """The outcome of one execution, on the slave's measured tips.

    Parameters
    ----------
    task : str
    plan : ScaledPlan
        What was sent (columns: 3 per arm of ``arms``).
    arms : tuple of str
        Arms of the plan's blocks of 3 columns.
    right, left : array-like of shape (K, 3)
        Measured tips during the execution.
    completion_s : float or None
        From the start of the motion to the interpolator's end of motion (None: not finished).
    shortest_demo_s : float
        The shortest demonstration of the task (s).
    ratio : float
        The completion-time target as a fraction of ``shortest_demo_s``.

    Returns
    -------
    dict
        ``success`` (bool), ``checks`` (the dict of :func:`sim.tasks.task_success`),
        ``deviation_mean_m``, ``deviation_max_m``, ``completion_s``, ``completion_ratio``,
        ``within_time`` (bool), ``min_distance_m``, ``n_measured``.
    """
    right = np.asarray(right, dtype=float)
    left = np.asarray(left, dtype=float)
    checks = task_success(task, right, left)
    measured = {"right": right, "left": left}
    deviations = [
        path_deviation(measured[arm], plan.states[:, 3 * j : 3 * j + 3])
        for j, arm in enumerate(arms)
    ]
    dev = np.concatenate(deviations)
    completion_ratio = None if completion_s is None else completion_s / shortest_demo_s
    return {
        "success": bool(checks["success"]),
        "checks": {
            k: (bool(v) if isinstance(v, bool | np.bool_) else float(v)) for k, v in checks.items()
        },
        "deviation_mean_m": float(dev.mean()),
        "deviation_max_m": float(dev.max()),
        "completion_s": completion_s,
        "shortest_demo_s": float(shortest_demo_s),
        "completion_ratio": completion_ratio,
        "within_time": completion_ratio is not None and completion_ratio <= ratio + 1e-9,
        "min_distance_m": float(checks["min_distance"]),
        "n_measured": len(right),
    }
