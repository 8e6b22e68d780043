"""The ``scene`` placement of a replay's ease-in: the master emulator's collision-checked routes.

Registered in the entry-point group ``lfd.placements`` (see :mod:`runtime.control.easein`):
the replay node (:mod:`runtime.nodes.replay`) finds it by name, so ``runtime`` never imports
``sim``. It plans with :func:`sim.emulator.plan_placement` (both arms at once, right first,
left first, via the nominal tips: the first route whose shafts keep ``clearance``), with leg
durations long enough for the ease-in limits (speed, acceleration and jerk of a
minimum-jerk leg, :func:`runtime.control.easein.min_jerk_duration`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from runtime.control.easein import min_jerk_duration
from runtime.control.interpolation import Limits
from sim.emulator import PlacementPath, plan_placement
from sim.scene import ARMS, NOMINAL_LEFT_TIP, NOMINAL_RIGHT_TIP

__all__ = ["ScenePath", "scene_placement"]

CLEARANCE_M = 0.002
"""Shaft clearance kept while easing in (m), as the master emulator's placement."""

_NOMINAL = {"right": NOMINAL_RIGHT_TIP, "left": NOMINAL_LEFT_TIP}


@dataclass(frozen=True, eq=False)
class ScenePath:
    """A :class:`sim.emulator.PlacementPath` sampled as ``{arm: tip}`` for the driven arms."""

    path: PlacementPath
    arms: tuple[str, ...]

    @property
    def duration(self) -> float:
        """Total duration (s)."""
        return self.path.duration

    @property
    def route(self) -> str:
        """The route taken and its clearance."""
        return f"{self.path.route} (clearance {self.path.min_clearance * 1e3:.1f} mm)"

    def sample(self, t: float) -> dict[str, np.ndarray]:
        """Tips of the driven arms at ``t`` (s)."""
        tips = dict(zip(ARMS, self.path.sample(t), strict=True))
        return {arm: tips[arm] for arm in self.arms}


def scene_placement(
    start: Mapping[str, np.ndarray], goal: Mapping[str, np.ndarray], limits: Limits
) -> ScenePath:
    """A collision-free ease-in of the ``goal`` arms from ``start`` (arm -> tip (3,)).

    An arm without a goal is taken to stay at its start (and is not sampled); an arm
    without a start starts at its goal (or, with neither, at the scene's nominal tip).
    """
    tips_from, tips_to = [], []
    for arm in ARMS:
        s = start.get(arm)
        g = goal.get(arm)
        s = np.asarray(s if s is not None else (g if g is not None else _NOMINAL[arm]), float)
        g = np.asarray(g if g is not None else s, float)
        tips_from.append(s)
        tips_to.append(g)
    longest = max(
        float(np.linalg.norm(p - q))
        for s, g, n in zip(tips_from, tips_to, (_NOMINAL[a] for a in ARMS), strict=True)
        for p, q in ((s, g), (s, n), (n, g))
    )
    path = plan_placement(
        tuple(tips_from),
        tuple(tips_to),
        min_duration=min_jerk_duration(longest, limits),
        max_speed=limits.max_velocity,
        clearance=CLEARANCE_M,
    )
    return ScenePath(path, tuple(a for a in ARMS if a in goal))
