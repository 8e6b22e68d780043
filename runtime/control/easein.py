"""Ease-in: a smooth motion of the arms' tips to a replay's first recorded pose (pure, no I/O).

Before a replay drives a live slave, its tips move from where they are to the first recorded
pose along a path whose speed, acceleration and jerk stay within :class:`Limits` (by
default half the interpolator's, so the interpolator tracks it without reaching its own);
only then does the recorded timing start (:mod:`runtime.nodes.replay`).

A *placement* plans that path: ``placement(start, goal, limits) -> EasePath`` with
``start``, ``goal`` mappings arm -> tip (3,). :func:`straight_placement` moves every arm
along a straight minimum-jerk segment, all arms together; it knows nothing of the scene and
so cannot avoid collisions between instruments. Placements that know the scene are
registered in the entry-point group ``lfd.placements`` (``sim`` registers ``scene``, the
master emulator's collision-checked routes, :mod:`sim.replay`) and found with
:func:`get_placement`, so that ``runtime`` imports no simulator.

A minimum-jerk segment ``x(t) = a + (b - a) m(t/T)``, ``m(u) = 10u³ - 15u⁴ + 6u⁵`` over a
distance ``d`` peaks at speed ``15/8 d/T``, acceleration ``10/sqrt(3) d/T²`` and jerk
``60 d/T³``; :func:`min_jerk_duration` is the shortest ``T`` that keeps all three within the
limits (the norms, so every axis is within them too).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Protocol

import numpy as np

from runtime.control.interpolation import Limits

__all__ = [
    "PLACEMENT_GROUP",
    "EasePath",
    "StraightPath",
    "available_placements",
    "get_placement",
    "min_jerk",
    "min_jerk_duration",
    "straight_placement",
]

PLACEMENT_GROUP = "lfd.placements"
PEAK_SPEED = 15.0 / 8.0
PEAK_ACCELERATION = 10.0 / math.sqrt(3.0)
PEAK_JERK = 60.0
MIN_DURATION_S = 0.2
"""Shortest ease-in (s), however small the distance."""


class EasePath(Protocol):
    """A planned ease-in: ``duration`` (s), ``sample(t) -> {arm: tip (3,)}``, ``route``."""

    duration: float
    route: str

    def sample(self, t: float) -> dict[str, np.ndarray]:
        """Tips at time ``t`` (s, clamped to [0, duration])."""
        ...


Placement = Callable[[Mapping[str, np.ndarray], Mapping[str, np.ndarray], Limits], EasePath]


def min_jerk(u: float | np.ndarray) -> float | np.ndarray:
    """``10u³ - 15u⁴ + 6u⁵`` of ``u`` clamped to [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 + u * (-15.0 + 6.0 * u))


def min_jerk_duration(
    distance: float, limits: Limits, min_duration: float = MIN_DURATION_S
) -> float:
    """Shortest duration (s) of a minimum-jerk segment over ``distance`` (m) within ``limits``."""
    d = max(0.0, float(distance))
    return max(
        float(min_duration),
        PEAK_SPEED * d / limits.max_velocity,
        math.sqrt(PEAK_ACCELERATION * d / limits.max_acceleration),
        (PEAK_JERK * d / limits.max_jerk) ** (1.0 / 3.0),
    )


@dataclass(frozen=True, eq=False)
class StraightPath:
    """Every arm on a straight minimum-jerk segment, all arms over the same duration."""

    start: dict[str, np.ndarray]
    goal: dict[str, np.ndarray]
    duration: float
    route: str = "straight"

    def sample(self, t: float) -> dict[str, np.ndarray]:
        """Tips at ``t`` (s, clamped to [0, duration])."""
        u = float(min_jerk(t / self.duration))
        return {arm: self.start[arm] + u * (self.goal[arm] - self.start[arm]) for arm in self.goal}


def straight_placement(
    start: Mapping[str, np.ndarray], goal: Mapping[str, np.ndarray], limits: Limits
) -> StraightPath:
    """Straight minimum-jerk segments from ``start`` to ``goal`` (arms of ``goal``).

    An arm of ``goal`` missing from ``start`` starts at its goal (it does not move).
    """
    goals = {arm: np.asarray(p, dtype=float).reshape(3) for arm, p in goal.items()}
    starts = {arm: np.asarray(start.get(arm, goals[arm]), dtype=float).reshape(3) for arm in goals}
    distance = max((float(np.linalg.norm(goals[a] - starts[a])) for a in goals), default=0.0)
    return StraightPath(starts, goals, min_jerk_duration(distance, limits))


def available_placements() -> list[str]:
    """Names of the placements: ``straight`` and the entry points of ``lfd.placements``."""
    return sorted({"straight", *(ep.name for ep in entry_points(group=PLACEMENT_GROUP))})


def get_placement(name: str) -> Placement:
    """The placement called ``name``.

    Raises
    ------
    ValueError
        Naming the available placements when ``name`` is not one, or the import error.
    """
    if name == "straight":
        return straight_placement
    for ep in entry_points(group=PLACEMENT_GROUP):
        if ep.name == name:
            try:
                return ep.load()
            except Exception as exc:
                raise ValueError(f"placement {name!r} ({ep.value}): cannot load: {exc}") from None
    known = ", ".join(available_placements())
    raise ValueError(f"placement {name!r}: unknown; available: {known}")
