"""The surgical scene shared by the task generator, the success checks and the PyBullet model.

World frame of the simulated patient, metres, z up. Two laparoscopic instruments enter the
body through fixed ports (remote centres of motion) on either side of the workspace and face
each other, as in the paper's TOUCH AND RETURN and LOOPING tasks ("the left and right arms
were positioned parallel to each other in opposite orientations"). Each shaft is the straight
segment from its port to its tip, so a tip position fixes the shaft.

The tips work in a box of surgical size around the origin (about 0.1 m across).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

ARMS = ("right", "left")


@dataclass(frozen=True)
class Scene:
    """Geometry of the two port-constrained instruments.

    Parameters
    ----------
    left_port, right_port : tuple of 3 floats
        Positions of the remote centres of motion (m).
    shaft_radius : float
        Radius of each instrument shaft (m); two shafts collide below twice this distance.
    workspace_min, workspace_max : tuple of 3 floats
        Axis-aligned box the tips must stay in (m).
    max_insertion : float
        Longest distance from port to tip (m).
    min_insertion : float
        Shortest distance from port to tip (m): the tip may not be pulled back into the port.
    """

    left_port: tuple[float, float, float] = (-0.16, 0.0, 0.03)
    right_port: tuple[float, float, float] = (0.16, 0.0, 0.03)
    shaft_radius: float = 0.0025
    workspace_min: tuple[float, float, float] = (-0.10, -0.07, -0.07)
    workspace_max: tuple[float, float, float] = (0.10, 0.07, 0.07)
    max_insertion: float = 0.26
    min_insertion: float = 0.03

    def port(self, arm: str) -> np.ndarray:
        """Port position of ``arm`` ('right' or 'left'), shape (3,)."""
        if arm not in ARMS:
            raise ValueError(f"unknown arm {arm!r}; expected one of {ARMS}")
        return np.asarray(self.right_port if arm == "right" else self.left_port, dtype=float)

    def in_workspace(self, tip: np.ndarray) -> bool:
        """True when ``tip`` of shape (3,) lies in the workspace box."""
        tip = np.asarray(tip, dtype=float)
        return bool(
            np.all(tip >= np.asarray(self.workspace_min))
            and np.all(tip <= np.asarray(self.workspace_max))
        )


DEFAULT_SCENE = Scene()

# Nominal tip positions at the start of a demonstration; the initial condition of eq. 12
# (left tip minus right tip) is varied around NOMINAL_IC = NOMINAL_LEFT_TIP - NOMINAL_RIGHT_TIP,
# each tip taking half of the change (see sim.surgeon.draw_right_start). The right tip starts
# well above the left shaft's axis (the left shaft descends from its port), so that it stays
# clearly off that axis (at least 15 mm) over the whole range of initial conditions: the
# loops of the LOOPING tasks are counted around that axis and the touch swings around it.
NOMINAL_LEFT_TIP = np.array([-0.03, 0.0, -0.02])
NOMINAL_RIGHT_TIP = np.array([0.04, 0.0, 0.03])
NOMINAL_IC = NOMINAL_LEFT_TIP - NOMINAL_RIGHT_TIP
"""Nominal initial condition (m), left tip minus right tip (eq. 12)."""


def shaft_backs(tips: np.ndarray, arm: str, scene: Scene = DEFAULT_SCENE) -> np.ndarray:
    """Back ends of the rigid shafts ending at ``tips`` (N, 3) or (3,) through ``arm``'s port.

    The shaft is the capsule the slave checks (:mod:`sim.instruments`): length
    ``scene.max_insertion``, ending at the tip and passing through the port.
    """
    tips = np.asarray(tips, dtype=float)
    axis = tips - scene.port(arm)
    norm = np.sqrt(np.sum(axis * axis, axis=-1, keepdims=True))
    return tips - axis * (scene.max_insertion / norm)


def shaft_axis_distances(
    right: np.ndarray, left: np.ndarray, scene: Scene = DEFAULT_SCENE
) -> np.ndarray:
    """Distance (m) between the two shafts' axes (capsule segments), sample by sample.

    Parameters
    ----------
    right, left : ndarray of shape (N, 3)
        Tip positions. The instruments collide where the distance is below
        ``2 * scene.shaft_radius`` (the slave refuses such a configuration).

    Returns
    -------
    ndarray of shape (N,)
    """
    return segment_distances(
        shaft_backs(right, "right", scene), right, shaft_backs(left, "left", scene), left
    )


def segment_distance(
    p0: Sequence[float], p1: Sequence[float], q0: Sequence[float], q1: Sequence[float]
) -> float:
    """Smallest distance between the segments p0-p1 and q0-q1 (each point of shape (3,)).

    Plain floats (the slave calls it three times per 1 kHz step; numpy on (3,) arrays costs
    microseconds per operation).
    """
    ax, ay, az = _xyz(p0)
    bx, by, bz = _xyz(p1)
    cx, cy, cz = _xyz(q0)
    dx, dy, dz = _xyz(q1)
    d1x, d1y, d1z = bx - ax, by - ay, bz - az
    d2x, d2y, d2z = dx - cx, dy - cy, dz - cz
    rx, ry, rz = ax - cx, ay - cy, az - cz
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    eps = 1e-15
    if a <= eps and e <= eps:
        return math.sqrt(rx * rx + ry * ry + rz * rz)
    if a <= eps:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if e <= eps:
            s, t = min(max(-c / a, 0.0), 1.0), 0.0
        else:
            b = d1x * d2x + d1y * d2y + d1z * d2z
            denom = a * e - b * b
            s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > eps else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                s, t = min(max(-c / a, 0.0), 1.0), 0.0
            elif t > 1.0:
                s, t = min(max((b - c) / a, 0.0), 1.0), 1.0
    ux = rx + d1x * s - d2x * t
    uy = ry + d1y * s - d2y * t
    uz = rz + d1z * s - d2z * t
    return math.sqrt(ux * ux + uy * uy + uz * uz)


def _xyz(point: Sequence[float]) -> tuple[float, float, float]:
    """A point (3,) as three floats (one ``tolist`` for an array)."""
    x, y, z = point.tolist() if isinstance(point, np.ndarray) else point
    return float(x), float(y), float(z)


def point_segment_distance(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from points ``x`` of shape (N, 3) to the segment a-b, shape (N,)."""
    x = np.atleast_2d(x)
    ab = b - a
    denom = float(ab @ ab)
    s = np.zeros(len(x)) if denom == 0.0 else np.clip((x - a) @ ab / denom, 0.0, 1.0)
    return np.linalg.norm(x - (a + s[:, None] * ab), axis=1)


def segment_distances(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Smallest distance between the segments p0-p1 and q0-q1, many pairs at once.

    The vectorised form of :func:`segment_distance` (same closest-point algorithm).

    Parameters
    ----------
    p0, p1, q0, q1 : ndarray of shape (N, 3) or (3,)
        Segment end points; a (3,) point is shared by every pair (e.g. a fixed port).

    Returns
    -------
    ndarray of shape (N,)
    """
    p0, p1, q0, q1 = (np.atleast_2d(np.asarray(v, dtype=float)) for v in (p0, p1, q0, q1))
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    d1, d2, r = np.broadcast_arrays(d1, d2, r)
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    eps = 1e-15
    a_ok, e_ok = a > eps, e > eps
    safe_a = np.where(a_ok, a, 1.0)
    safe_e = np.where(e_ok, e, 1.0)
    denom = a * e - b * b
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.where(denom > eps, denom, 1.0), 0, 1), 0)
    t = (b * s + f) / safe_e
    below, above = t < 0.0, t > 1.0
    s = np.where(
        below, np.clip(-c / safe_a, 0, 1), np.where(above, np.clip((b - c) / safe_a, 0, 1), s)
    )
    t = np.clip(t, 0.0, 1.0)
    # Degenerate segments (a point): the general formulas above do not apply.
    s = np.where(~a_ok, 0.0, np.where(~e_ok, np.clip(-c / safe_a, 0, 1), s))
    t = np.where(~e_ok, 0.0, np.where(~a_ok, np.clip(f / safe_e, 0, 1), t))
    gap = (p0 + d1 * s[:, None]) - (q0 + d2 * t[:, None])
    return np.linalg.norm(gap, axis=1)
