"""The three tasks of Osa et al. (Sec. IV): demonstrations, initial conditions, success checks.

Pure functions, no I/O. Task ids (``TASKS``):

- ``touch_and_return``: the right tip touches the left tip and comes back, passing the same
  area in opposite directions; learned state the right tip, D = 3 (eq. 13);
- ``looping_single_arm``: the right tip makes a double loop around the (static) left shaft,
  behind its tip, without touching it, then moves away; D = 3 (eq. 13);
- ``looping_two_arms``: the same while the left tip adjusts (moves about 2 cm); learned
  state right then left tip, D = 6 (eq. 14).

The initial condition is the left tip minus the right tip at the start (eq. 12), shape (3,).
The emulated surgeon (:mod:`sim.surgeon`) builds each path in a frame attached to the left
shaft, so a demonstration depends smoothly (locally linearly) on its initial condition, with
human variability (:class:`~sim.variability.Variability`) on top.

Instrument geometry (:mod:`sim.scene`): each shaft is the capsule the slave checks, from its
tip back through its port, with radius ``r = scene.shaft_radius``; the instruments collide
when the two axes come closer than ``2 r``. In TOUCH AND RETURN the touch counts when the tip
surfaces come within ``TOUCH_TOLERANCE`` (1 mm) without any contact (the slave refuses a
configuration in contact; the surgeon's own touch stops half a millimetre short), and the
return is measured against the true start. The looping tasks need between 1.75 and 2.25
turns around the left shaft, behind its tip (:func:`loop_depth`), without collision.

The initial conditions span ``IC_NOMINAL +- IC_HALF_RANGE`` (4 cm per axis; each tip takes
half of the change). Over that range the emulated paths follow the instruments' geometry
(the loops turn with the left shaft; the touch winds around it from the side the right tip
starts on), so the map from initial condition to path is non-linear over the demonstrated
range but locally linear: :func:`affine_residual` measures both.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from runtime.planning import Demonstration
from runtime.planning.providers import DemoProvider
from sim.scene import (
    DEFAULT_SCENE,
    NOMINAL_IC,
    Scene,
    segment_distances,
    shaft_axis_distances,
)
from sim.surgeon import (
    LOOP_TURNS,
    LOOPING_SINGLE_ARM,
    LOOPING_TWO_ARMS,
    NOMINAL_DURATION,
    TASKS,
    TOUCH_AND_RETURN,
    DemoScript,
    build_script,
    draw_right_start,
    left_frame,
)
from sim.variability import Variability, recording_times

__all__ = [
    "DEMO_PROVIDER",
    "IC_HALF_RANGE",
    "IC_NOMINAL",
    "LOOPING_SINGLE_ARM",
    "LOOPING_TWO_ARMS",
    "LOOP_TURNS",
    "LOOP_TURNS_RANGE",
    "NOMINAL_DURATION",
    "RETURN_TOLERANCE",
    "STATE_DIM",
    "TASKS",
    "TOUCH_AND_RETURN",
    "TOUCH_TOLERANCE",
    "DemoScript",
    "Variability",
    "affine_residual",
    "check_task",
    "generate_demonstrations",
    "loop_depth",
    "make_script",
    "return_tolerance",
    "sample_initial_conditions",
    "split_states",
    "task_success",
    "winding_turns",
]

STATE_DIM = {TOUCH_AND_RETURN: 3, LOOPING_SINGLE_ARM: 3, LOOPING_TWO_ARMS: 6}
"""Dimension D of the learned state of each task (eq. 13, 14)."""

IC_NOMINAL = NOMINAL_IC
"""Nominal initial condition (m), left tip minus right tip (eq. 12)."""
IC_HALF_RANGE = np.array([0.04, 0.04, 0.04])
"""Half-range (m) per axis of the demonstrated initial conditions around ``IC_NOMINAL``."""

TOUCH_TOLERANCE = 0.001
"""Largest gap (m) between the tip surfaces at the closest approach for a touch to count."""
RETURN_TOLERANCE = 0.006
"""Default largest distance (m) between the right tip's end and its true start in TOUCH AND
RETURN: about the largest the emulated surgeon's own demonstrations show (their smooth
deviation does not vanish at the end); :func:`return_tolerance` measures it on a data set."""
LOOP_TURNS_RANGE = (1.75, 2.25)
"""Accepted number of turns (absolute) of a double loop."""


def check_task(task: Any) -> str:
    """Return ``task`` if it is a known task id, else raise ``ValueError`` naming the known ones."""
    if not isinstance(task, str) or task not in TASKS:
        raise ValueError(f"unknown task {task!r}; known tasks: {', '.join(TASKS)}")
    return task


def _vector3(value: Any, name: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected 3 numbers, got {value!r}") from None
    if arr.shape != (3,):
        raise ValueError(f"{name}: expected shape (3,), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: NaN or infinite value in {arr.tolist()}")
    return arr


def _check_tip(tip: np.ndarray, arm: str, scene: Scene, what: str) -> None:
    if not scene.in_workspace(tip):
        raise ValueError(
            f"{what}: {arm} tip {np.round(tip, 4).tolist()} is outside the workspace box "
            f"{scene.workspace_min}..{scene.workspace_max}"
        )
    insertion = float(np.linalg.norm(tip - scene.port(arm)))
    if not scene.min_insertion <= insertion <= scene.max_insertion:
        raise ValueError(
            f"{what}: {arm} tip is {insertion:.3f} m from its port, outside "
            f"[{scene.min_insertion}, {scene.max_insertion}] m"
        )


def _as_rng(rng: Any) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (isinstance(rng, int | np.integer) and not isinstance(rng, bool)):
        return np.random.default_rng(rng)
    raise ValueError(f"rng: expected a numpy Generator, an int seed or None, got {rng!r}")


def make_script(
    task: str,
    initial_condition: Any,
    rng: np.random.Generator | int | None = None,
    variability: Variability | None = None,
    *,
    right_start: Any = None,
    scene: Scene = DEFAULT_SCENE,
) -> DemoScript:
    """The emulated surgeon performing ``task`` from ``initial_condition``.

    Parameters
    ----------
    task : str
        One of ``TASKS``.
    initial_condition : array-like of shape (3,)
        Left tip minus right tip at the start (eq. 12), m.
    rng : numpy Generator, int seed or None
        Source of every random draw of this script.
    variability : Variability, optional
        Defaults to ``Variability()``; ``Variability.none()`` gives the clean script.
    right_start : array-like of shape (3,), optional
        The right tip's start (e.g. where the slave is now); by default the nominal one plus
        ``variability.start_spread``. The left tip starts at ``right_start + initial_condition``.

    Returns
    -------
    DemoScript
        ``duration`` (s), ``sample(t) -> (right, left)``, ``right_start``, ``left_start``,
        ``initial_condition``.

    Raises
    ------
    ValueError
        Unknown task, malformed initial condition, or a start outside the scene.
    """
    check_task(task)
    ic = _vector3(initial_condition, "initial_condition")
    variability = Variability() if variability is None else variability
    if not isinstance(variability, Variability):
        raise ValueError(f"variability: expected a Variability, got {type(variability).__name__}")
    rng = _as_rng(rng)
    start_rng, script_rng = (np.random.default_rng(s) for s in rng.integers(0, 2**63 - 1, 2))
    right = (
        draw_right_start(start_rng, variability, ic)
        if right_start is None
        else _vector3(right_start, "right_start")
    )
    left = right + ic
    _check_tip(right, "right", scene, "make_script")
    _check_tip(left, "left", scene, f"make_script (initial_condition {ic.tolist()})")
    return build_script(task, right, left, script_rng, variability, scene)


def sample_initial_conditions(
    task: str, n: int, rng: np.random.Generator | int | None
) -> np.ndarray:
    """``n`` initial conditions spread over ``IC_NOMINAL +- IC_HALF_RANGE`` (Latin hypercube).

    Each axis is cut into ``n`` equal strata, each stratum is used once (in a random order per
    axis) at a random point inside it, so the demonstrations cover the whole range.

    Returns
    -------
    ndarray of shape (n, 3)
    """
    check_task(task)
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"n: expected a positive integer, got {n!r}")
    rng = _as_rng(rng)
    strata = np.stack([rng.permutation(n) for _ in range(3)], axis=1)
    unit = (strata + rng.random((n, 3))) / n
    return IC_NOMINAL + (2.0 * unit - 1.0) * IC_HALF_RANGE


def demonstration_initial_conditions(task: str, n_demos: int, seed: int) -> np.ndarray:
    """The initial conditions (n_demos, 3) of :func:`generate_demonstrations` for ``seed``."""
    ic_seq = np.random.SeedSequence(int(seed)).spawn(int(n_demos) + 1)[0]
    return sample_initial_conditions(task, int(n_demos), np.random.default_rng(ic_seq))


def generate_demonstrations(
    task: str,
    n_demos: int = 9,
    seed: int = 0,
    variability: Variability | None = None,
) -> list[Demonstration]:
    """``n_demos`` recorded demonstrations of ``task``, each from its own initial condition.

    Reproducible from ``seed``. ``states`` is the right tip (D = 3) or the right then the
    left tip (D = 6); ``initial_condition`` is exactly ``left - right`` at ``t[0] = 0``.
    ``metadata``: ``task``, ``index``, ``seed``, ``name`` (``"task#index"``),
    ``left_tip_start``, ``right_tip_start`` (lists of floats), ``duration`` (s),
    ``n_samples``.
    """
    check_task(task)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"seed: expected an integer, got {seed!r}")
    if isinstance(n_demos, bool) or not isinstance(n_demos, int | np.integer) or n_demos < 1:
        raise ValueError(f"n_demos: expected a positive integer, got {n_demos!r}")
    variability = Variability() if variability is None else variability
    _, *demo_seqs = np.random.SeedSequence(int(seed)).spawn(n_demos + 1)
    ics = demonstration_initial_conditions(task, n_demos, seed)
    demos = []
    for index, (ic, seq) in enumerate(zip(ics, demo_seqs, strict=True)):
        script_seq, record_seq = seq.spawn(2)
        script = make_script(task, ic, np.random.default_rng(script_seq), variability)
        t = recording_times(script.duration, np.random.default_rng(record_seq), variability)
        demos.append(
            Demonstration(
                t=t,
                states=script.states(t),
                initial_condition=script.initial_condition,
                metadata={
                    "task": task,
                    "index": index,
                    "seed": int(seed),
                    "name": f"{task}#{index}",
                    "left_tip_start": script.left_start.tolist(),
                    "right_tip_start": script.right_start.tolist(),
                    "duration": script.duration,
                    "n_samples": int(t.shape[0]),
                },
            )
        )
    return demos


def clean_paths(
    task: str, initial_conditions: Any, n_samples: int = 200, scene: Scene = DEFAULT_SCENE
) -> np.ndarray:
    """The clean scripts (``Variability.none()``) of ``task`` from each initial condition.

    Returns
    -------
    ndarray of shape (M, n_samples, D)
        The learned state at ``n_samples`` uniform phases (a clean script has the nominal
        duration and a uniform speed, so phase and normalised time agree).
    """
    ics = np.atleast_2d(np.asarray(initial_conditions, dtype=float))
    clean = Variability.none()
    paths = []
    for ic in ics:
        script = make_script(task, ic, 0, clean, scene=scene)
        paths.append(script.states(np.linspace(0.0, script.duration, n_samples)))
    return np.array(paths)


def _affine_prediction(x: np.ndarray, y: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Least-squares affine map from ``x`` (M, 3) to ``y`` (M, K), evaluated at ``query`` (3,)."""
    design = np.hstack([x, np.ones((len(x), 1))])
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    return np.append(query, 1.0) @ coef


def _path_error(predicted: np.ndarray, actual: np.ndarray) -> float:
    """Mean over the samples of the error norm (the paper's "RMS error")."""
    return float(np.linalg.norm(predicted - actual, axis=-1).mean())


def affine_residual(
    task: str,
    n_demos: int = 9,
    seed: int = 0,
    *,
    local_radius: float = 0.01,
    n_samples: int = 200,
    scene: Scene = DEFAULT_SCENE,
) -> dict[str, Any]:
    """How far from affine the map from initial condition to path is (clean scripts).

    Global: for the ``n_demos`` initial conditions :func:`generate_demonstrations` draws for
    ``seed``, each clean script is predicted by an affine fit (least squares, on the
    initial condition) to the clean scripts of the others (leave-one-out, as the planners
    are evaluated). Local: each of those clean scripts is predicted by an affine fit to the
    six clean scripts at its initial condition plus and minus ``local_radius`` along each
    axis (the second-order remainder at that scale, the error of the paper's locally
    linear model with a kernel of that size). Errors are means over the samples of the
    error norm (m), like the evaluation's "mean error"; without the surgeon's variability,
    so they measure the geometry alone.

    Returns
    -------
    dict
        ``global_mean``, ``global_max`` (over the held-out scripts), ``local_mean``,
        ``local_max``, ``spread`` (mean distance of the scripts from their mean, what an
        initial-condition-blind planner faces), ``tremor`` (RMS norm of the default tremor,
        m), ``local_radius``, ``n_demos``, ``seed``, ``global_errors`` and ``local_errors``
        (lists, one per script).
    """
    check_task(task)
    ics = demonstration_initial_conditions(task, n_demos, seed)
    paths = clean_paths(task, ics, n_samples, scene)
    flat = paths.reshape(len(ics), -1)
    global_errors = []
    for k in range(len(ics)):
        others = np.arange(len(ics)) != k
        predicted = _affine_prediction(ics[others], flat[others], ics[k])
        global_errors.append(_path_error(predicted.reshape(paths.shape[1:]), paths[k]))
    stencil = np.vstack([np.eye(3), -np.eye(3)]) * local_radius
    local_errors = []
    for ic, path in zip(ics, paths, strict=True):
        around = ic + stencil
        near = clean_paths(task, around, n_samples, scene).reshape(len(around), -1)
        predicted = _affine_prediction(around, near, ic)
        local_errors.append(_path_error(predicted.reshape(path.shape), path))
    spread = float(np.linalg.norm(paths - paths.mean(axis=0), axis=-1).mean())
    return {
        "task": task,
        "n_demos": int(n_demos),
        "seed": int(seed),
        "local_radius": float(local_radius),
        "global_mean": float(np.mean(global_errors)),
        "global_max": float(np.max(global_errors)),
        "local_mean": float(np.mean(local_errors)),
        "local_max": float(np.max(local_errors)),
        "spread": spread,
        "tremor": float(Variability().tremor_amplitude * np.sqrt(3.0)),
        "global_errors": [float(e) for e in global_errors],
        "local_errors": [float(e) for e in local_errors],
    }


def split_states(
    task: str, states: Any, initial_condition: Any, *, right_start: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """Right and left tips from a learned-state trajectory (recorded or planned).

    Parameters
    ----------
    task : str
    states : array-like of shape (N, D)
        D = 3 (right tip) or D = 6 (right then left tip), as ``STATE_DIM[task]``.
    initial_condition : array-like of shape (3,)
        The initial condition the trajectory was planned for (left minus right, eq. 12).
    right_start : array-like of shape (3,), optional
        The true right start, when known. For D = 3 the left tip is static at
        ``right_start + initial_condition``; by default ``right_start = states[0]``, which for
        a planned trajectory is only the planner's estimate of the start (its error moves the
        left tip by the same amount).

    Returns
    -------
    right : ndarray of shape (N, 3)
    left : ndarray of shape (3,) for D = 3 (static), (N, 3) for D = 6
    """
    check_task(task)
    states = np.asarray(states, dtype=float)
    dim = STATE_DIM[task]
    if states.ndim != 2 or states.shape[1] != dim or states.shape[0] < 1:
        raise ValueError(
            f"split_states({task!r}): expected states of shape (N, {dim}), got {states.shape}"
        )
    ic = _vector3(initial_condition, "initial_condition")
    if dim == 6:
        return states[:, :3], states[:, 3:]
    start = states[0] if right_start is None else _vector3(right_start, "right_start")
    return states, start + ic


def _check_tracks(right: Any, left: Any) -> tuple[np.ndarray, np.ndarray]:
    right = np.asarray(right, dtype=float)
    left = np.asarray(left, dtype=float)
    if right.ndim != 2 or right.shape[1] != 3 or right.shape[0] < 2:
        raise ValueError(
            f"task_success: right must have shape (N, 3) with N >= 2, got {right.shape}"
        )
    if left.shape == (3,):
        left = np.broadcast_to(left, right.shape)
    elif left.shape != right.shape:
        raise ValueError(
            f"task_success: left must have shape (3,) or {right.shape}, got {left.shape}"
        )
    for name, arr in (("right", right), ("left", left)):
        if not np.isfinite(arr).all():
            raise ValueError(f"task_success: NaN or infinite value in {name}")
    return right, left


def _winding(
    right: np.ndarray, left: np.ndarray, scene: Scene
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Angle increments (N - 1,) of the right tip around the left shaft axis, its axial
    position (N,) relative to the left tip (negative behind the tip) and its distance (N,)
    from the axis."""
    frames = left_frame(left, scene)
    rel = right - left
    h = np.einsum("ij,ij->i", rel, frames[:, 0])
    x = np.einsum("ij,ij->i", rel, frames[:, 1])
    y = np.einsum("ij,ij->i", rel, frames[:, 2])
    steps = np.diff(np.arctan2(y, x))
    return (steps + np.pi) % (2 * np.pi) - np.pi, h, np.hypot(x, y)


def winding_turns(right: np.ndarray, left: np.ndarray, scene: Scene = DEFAULT_SCENE) -> float:
    """Signed number of turns of the right tip around the left shaft axis.

    The right tip is projected on the plane perpendicular to the left shaft axis (port to
    tip) at each sample; its angle around the axis is accumulated (increments wrapped to
    (-pi, pi]) and divided by 2 pi. Positive is counter-clockwise about the axis.

    Parameters
    ----------
    right, left : ndarray of shape (N, 3)
    """
    steps, _, _ = _winding(right, left, scene)
    return float(steps.sum() / (2 * np.pi))


def loop_depth(right: np.ndarray, left: np.ndarray, scene: Scene = DEFAULT_SCENE) -> float:
    """Axial position (m) of the centre of the loops relative to the left tip.

    The median of the right tip's position along the left shaft axis (from the left tip,
    positive in front of it, negative towards the port), weighted by the length of the arc
    it winds around the axis at each sample (distance from the axis times the angle): where
    the loops are (the centre of a loop, even a tilted one off the axis). A loop around the
    shaft has it between ``-insertion`` (the port) and 0 (the tip); a loop in front of the
    tip, around nothing, has it positive. NaN when the tip does not wind at all.

    Parameters
    ----------
    right, left : ndarray of shape (N, 3)
    """
    steps, h, rho = _winding(right, left, scene)
    weight = np.abs(steps) * 0.5 * (rho[1:] + rho[:-1])
    total = float(weight.sum())
    if total == 0.0:
        return float("nan")
    # A weighted median: the approach and the exit, which wind a little far from the
    # loops, do not move it.
    mid = 0.5 * (h[1:] + h[:-1])
    order = np.argsort(mid)
    cumulative = np.cumsum(weight[order])
    return float(mid[order][np.searchsorted(cumulative, 0.5 * total)])


def task_success(
    task: str,
    right: Any,
    left: Any,
    scene: Scene = DEFAULT_SCENE,
    *,
    right_start: Any = None,
    return_tolerance: float = RETURN_TOLERANCE,
) -> dict[str, float | bool]:
    """Did a trajectory achieve ``task``? Vectorised over the samples.

    The same function judges a plan (``lfd eval``) and an execution on the slave's measured
    tips.

    Parameters
    ----------
    task : str
    right : array-like of shape (N, 3)
        Right tip positions (planned or measured).
    left : array-like of shape (N, 3) or (3,)
        Left tip positions, or the static left tip.
    scene : Scene
    right_start : array-like of shape (3,), optional
        The true start of the right tip (where it was when the task began); by default
        ``right[0]``. A plan's first sample is only the planner's estimate of it.
    return_tolerance : float
        Largest accepted ``return_distance`` (m), e.g. :func:`return_tolerance` of the
        demonstrations.

    Returns
    -------
    dict
        ``success`` (bool); ``min_distance`` (m, smallest distance between the axes of the two
        shafts, the capsules the slave checks: tip to back through the port);
        ``tip_clearance`` (m, smallest distance from the right tip to the left shaft);
        ``collision`` (bool, ``min_distance < 2 r``); for touch_and_return ``touch_distance``
        (m, closest approach of the tip centres), ``touch_gap`` (``touch_distance - 2 r``),
        ``penetration`` (m, ``max(0, 2 r - min_distance)``), ``return_distance`` (m, right
        end to the true right start); for the looping tasks ``turns`` (float,
        :func:`winding_turns`), ``loop_depth`` (m, :func:`loop_depth`) and ``insertion`` (m,
        the left shaft's mean length from port to tip).

    Notes
    -----
    Success for touch_and_return: ``touch_gap <= TOUCH_TOLERANCE`` (contact reached within
    1 mm), ``penetration == 0`` (no contact at all: the slave refuses it) and
    ``return_distance <= return_tolerance``.
    For the looping tasks: ``|turns|`` within ``LOOP_TURNS_RANGE``, the loops around the
    shaft behind its tip (``-insertion < loop_depth < 0``) and no collision.
    """
    check_task(task)
    right, left = _check_tracks(right, left)
    start = right[0] if right_start is None else _vector3(right_start, "right_start")
    contact = 2.0 * scene.shaft_radius
    shaft_gap = shaft_axis_distances(right, left, scene)
    tip_gap = segment_distances(right, right, scene.port("left"), left)
    min_distance = float(shaft_gap.min())
    result: dict[str, float | bool] = {
        "min_distance": min_distance,
        "tip_clearance": float(tip_gap.min()),
        "collision": bool(min_distance < contact),
    }
    if task == TOUCH_AND_RETURN:
        touch = float(np.linalg.norm(right - left, axis=1).min())
        penetration = max(0.0, contact - min_distance)
        back = float(np.linalg.norm(right[-1] - start))
        result |= {
            "touch_distance": touch,
            "touch_gap": touch - contact,
            "penetration": penetration,
            "return_distance": back,
        }
        result["success"] = bool(
            touch - contact <= TOUCH_TOLERANCE and penetration == 0.0 and back <= return_tolerance
        )
    else:
        turns = winding_turns(right, left, scene)
        depth = loop_depth(right, left, scene)
        insertion = float(np.linalg.norm(left - scene.port("left"), axis=1).mean())
        low, high = LOOP_TURNS_RANGE
        result |= {"turns": turns, "loop_depth": depth, "insertion": insertion}
        result["success"] = bool(
            low <= abs(turns) <= high and -insertion < depth < 0.0 and not result["collision"]
        )
    return dict(sorted(result.items()))


def return_tolerance(demos: Sequence[Demonstration]) -> float:
    """The demonstrations' own spread of the return: the largest distance (m) between the
    right tip's end and its start over ``demos`` (each ``states[:, :3]`` the right tip)."""
    if not demos:
        raise ValueError("return_tolerance: no demonstrations")
    return max(float(np.linalg.norm(d.states[-1, :3] - d.states[0, :3])) for d in demos)


def demonstration_success(task: str, demo: Demonstration, scene: Scene = DEFAULT_SCENE) -> dict:
    """:func:`task_success` of a recorded :class:`Demonstration` (uses its initial condition)."""
    right, left = split_states(task, demo.states, demo.initial_condition)
    return task_success(task, right, left, scene)


def success_rate(task: str, demos: Sequence[Demonstration], scene: Scene = DEFAULT_SCENE) -> float:
    """Fraction of ``demos`` that achieve ``task``."""
    if not demos:
        raise ValueError("success_rate: no demonstrations")
    return sum(demonstration_success(task, d, scene)["success"] for d in demos) / len(demos)


DEMO_PROVIDER = DemoProvider(tasks=TASKS, generate=generate_demonstrations)
"""The built-in tasks' generated demonstrations for the planner node (entry point
``lfd.demos``, name ``sim``): ``generate(task, n_demos, seed)``."""
