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

Instrument geometry (:mod:`sim.scene`): each shaft is the segment from its port to its tip
with radius ``r = scene.shaft_radius``; the instruments collide when two segments come closer
than ``2 r``. In TOUCH AND RETURN the touch counts when the tip surfaces come within
``TOUCH_TOLERANCE`` (tip centres within ``2 r + TOUCH_TOLERANCE``) and a plan that overshoots
may press the tips into each other by at most ``PENETRATION_TOLERANCE`` (the surgeon's own
touch stops a millimetre short of contact, which the slave would refuse).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from runtime.planning import Demonstration
from runtime.planning.providers import DemoProvider
from sim.scene import DEFAULT_SCENE, NOMINAL_LEFT_TIP, NOMINAL_RIGHT_TIP, Scene, segment_distances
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
    "NOMINAL_DURATION",
    "PENETRATION_TOLERANCE",
    "RETURN_TOLERANCE",
    "STATE_DIM",
    "TASKS",
    "TOUCH_AND_RETURN",
    "TOUCH_TOLERANCE",
    "DemoScript",
    "Variability",
    "check_task",
    "generate_demonstrations",
    "make_script",
    "sample_initial_conditions",
    "split_states",
    "task_success",
    "winding_turns",
]

STATE_DIM = {TOUCH_AND_RETURN: 3, LOOPING_SINGLE_ARM: 3, LOOPING_TWO_ARMS: 6}
"""Dimension D of the learned state of each task (eq. 13, 14)."""

IC_NOMINAL = NOMINAL_LEFT_TIP - NOMINAL_RIGHT_TIP
"""Nominal initial condition (m), left tip minus right tip (eq. 12)."""
IC_HALF_RANGE = np.array([0.02, 0.02, 0.02])
"""Half-range (m) per axis of the demonstrated initial conditions around ``IC_NOMINAL``."""

TOUCH_TOLERANCE = 0.003
"""Largest gap (m) between the tip surfaces at the closest approach for a touch to count."""
PENETRATION_TOLERANCE = 0.0025
"""Deepest (m) the instruments may press into each other in TOUCH AND RETURN."""
RETURN_TOLERANCE = 0.02
"""Largest distance (m) between the right tip's end and its start in TOUCH AND RETURN."""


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
        draw_right_start(start_rng, variability)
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
    ic_seq, *demo_seqs = np.random.SeedSequence(int(seed)).spawn(n_demos + 1)
    ics = sample_initial_conditions(task, n_demos, np.random.default_rng(ic_seq))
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


def winding_turns(right: np.ndarray, left: np.ndarray, scene: Scene = DEFAULT_SCENE) -> float:
    """Signed number of turns of the right tip around the left shaft axis.

    The right tip is projected on the plane perpendicular to the left shaft axis (port to
    tip) at each sample; its angle around the axis is accumulated (increments wrapped to
    (-pi, pi]) and divided by 2 pi. Positive is counter-clockwise about the axis.

    Parameters
    ----------
    right, left : ndarray of shape (N, 3)
    """
    frames = left_frame(left, scene)
    rel = right - left
    x = np.einsum("ij,ij->i", rel, frames[:, 1])
    y = np.einsum("ij,ij->i", rel, frames[:, 2])
    steps = np.diff(np.arctan2(y, x))
    steps = (steps + np.pi) % (2 * np.pi) - np.pi
    return float(steps.sum() / (2 * np.pi))


def task_success(
    task: str, right: Any, left: Any, scene: Scene = DEFAULT_SCENE
) -> dict[str, float | bool]:
    """Did a trajectory achieve ``task``? Vectorised over the samples.

    Parameters
    ----------
    task : str
    right : array-like of shape (N, 3)
        Right tip positions.
    left : array-like of shape (N, 3) or (3,)
        Left tip positions, or the static left tip.
    scene : Scene

    Returns
    -------
    dict
        ``success`` (bool); ``min_distance`` (m, smallest distance between the two
        instruments: shaft segments port to tip, which includes tip-to-shaft);
        ``tip_clearance`` (m, smallest distance from the right tip to the left shaft);
        ``collision`` (bool, ``min_distance < 2 r``); for touch_and_return ``touch_distance``
        (m, closest approach of the tips), ``touch_gap`` (``touch_distance - 2 r``; negative
        when pressing), ``penetration`` (m, ``max(0, 2 r - min_distance)``),
        ``return_distance`` (m, right end to right start); for the looping tasks ``turns``
        (float, :func:`winding_turns`).

    Notes
    -----
    Success for touch_and_return: ``touch_gap <= TOUCH_TOLERANCE``,
    ``penetration <= PENETRATION_TOLERANCE`` and ``return_distance <= RETURN_TOLERANCE``
    (contact, hence ``collision``, is expected).
    For the looping tasks: ``round(|turns|) == LOOP_TURNS`` and no collision.
    """
    check_task(task)
    right, left = _check_tracks(right, left)
    contact = 2.0 * scene.shaft_radius
    shaft_gap = segment_distances(scene.port("right"), right, scene.port("left"), left)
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
        back = float(np.linalg.norm(right[-1] - right[0]))
        result |= {
            "touch_distance": touch,
            "touch_gap": touch - contact,
            "penetration": penetration,
            "return_distance": back,
        }
        result["success"] = bool(
            touch - contact <= TOUCH_TOLERANCE
            and penetration <= PENETRATION_TOLERANCE
            and back <= RETURN_TOLERANCE
        )
    else:
        turns = winding_turns(right, left, scene)
        result["turns"] = turns
        result["success"] = bool(round(abs(turns)) == LOOP_TURNS and not result["collision"])
    return dict(sorted(result.items()))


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
