"""The emulated surgeon: continuous-time scripts of the three tasks of Osa et al., Sec. IV.

A script is a nominal path over a normalised phase ``u`` in [0, 1], built in a frame attached
to the left instrument so that it adapts to the initial condition (eq. 12) geometrically, plus
the human variability of :mod:`sim.variability`:

``right(t) = path_r(u) + d_r(u) + tremor_r(t)``, ``u = w(t / T)``,

with the time warp ``w``, the smooth deviation ``d`` (zero at u = 0) and the tremor (zero at
t = 0), so the tips at t = 0 are exactly the start positions.

Left-shaft frame (:func:`left_frame`): origin at the left tip, axis ``a`` from the left port
to the left tip, ``e_up`` the world z axis made perpendicular to ``a``, ``e_side = a x e_up``.
Cylindrical coordinates in that frame: ``h`` along ``a`` (negative behind the tip, towards
the port), radius ``rho`` and angle ``theta`` from ``e_up`` towards ``e_side``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.scene import DEFAULT_SCENE, NOMINAL_IC, NOMINAL_RIGHT_TIP, Scene
from sim.variability import (
    SmoothDeviation,
    TimeWarp,
    Tremor,
    Variability,
    min_jerk,
)

TOUCH_AND_RETURN = "touch_and_return"
LOOPING_SINGLE_ARM = "looping_single_arm"
LOOPING_TWO_ARMS = "looping_two_arms"
TASKS = (TOUCH_AND_RETURN, LOOPING_SINGLE_ARM, LOOPING_TWO_ARMS)

NOMINAL_DURATION = {TOUCH_AND_RETURN: 10.0, LOOPING_SINGLE_ARM: 8.0, LOOPING_TWO_ARMS: 8.0}
"""Duration (s) of the clean script of each task."""

# TOUCH AND RETURN geometry, in the left-shaft frame at the left tip.
TOUCH_STANDOFF = 0.0005
"""How far (m) short of contact the surgeon's touch stops (tip centres at 2 r + TOUCH_STANDOFF).

The tip surfaces come within half a millimetre, well inside the contact tolerance of
:data:`sim.tasks.TOUCH_TOLERANCE` (1 mm), and the instruments never touch: the slave refuses
any setpoint in contact."""
TOUCH_SIDE = 0.0
"""Angle (rad, from ``e_up`` towards ``e_side``) of the face of the left tip that is touched.

The surgeon always touches the top of the left jaw (the face towards the right port, so the
right shaft leaves the contact away from the left tip). Coming from wherever the right tip
starts, the approach winds around the left shaft to the top, from the side it starts on (by
up to 40 degrees either way over the range of initial conditions): the path bends one way or
the other, so it is a smooth but non-linear function of the initial condition."""
TOUCH_WIND_RADIUS = 0.02
"""Distance (m) from the left shaft's axis at which the right tip winds around it."""
TOUCH_BEHIND = 0.04
"""How far (m) behind the left tip, along its shaft, the right tip winds around the shaft."""
TOUCH_STAGES = ((0.0, 0.6), (0.05, 0.65), (0.5, 1.0), (0.5, 1.0))
"""Parts of the reach (its progress from 0 to 1) over which the right tip closes in to
``TOUCH_WIND_RADIUS`` from the left shaft ``TOUCH_BEHIND`` behind its tip, winds around the
shaft to ``TOUCH_SIDE``, comes down to the contact distance from the shaft's axis, and
slides forward along the shaft to the tip's level (minimum-jerk each). Coming down while
sliding, the tip meets the jaw at a shallow angle (about 20 degrees) and slowing down, so a
plan that runs a little early or late there neither misses nor presses much."""
TOUCH_PHASES = (0.45, 0.55)
"""Phases at which the touch starts and ends (the tip dwells at the contact in between)."""
TOUCH_STEADY = (0.35, 0.65)
"""Phases over which the hand is steady (no smooth deviation): the end of the reach, the
touch and the start of the return (the deviation ramps in and out around them)."""

# LOOPING geometry, in the left-shaft frame. The loop is a circle around the left shaft
# behind its tip; its plane is tilted from the one perpendicular to the shaft towards the one
# perpendicular to the line from the right port (LOOP_TILT), and its centre is shifted off
# the shaft axis away from the right port side (LOOP_OFFSET), so that the right shaft, which
# sweeps a cone from its port over the loop, keeps clear of the left shaft and tip.
LOOP_TURNS = 2
LOOP_RADIUS = 0.025
"""Radius (m) of the loops."""
LOOP_BEHIND = 0.013
"""Axial distance (m) of the loop centre behind the left tip."""
LOOP_PITCH = 0.003
"""Axial advance (m) of the loop centre towards the port over the two turns."""
LOOP_TILT = 0.5
"""Blend of the loop plane's normal from the left shaft axis (0) to the right port line (1)."""
LOOP_OFFSET = 0.008
"""Shift (m) of the loop centre from the left shaft axis, away from e_up (downwards)."""
LOOP_PHASES = (0.2, 0.8)
"""End of the approach and start of the exit (phase)."""
LOOP_SPIN_RAMP = 0.25
"""Phase over which the angular speed ramps up from and down to zero."""
LOOP_RETREAT = np.array([0.01, 0.0, 0.01])
"""Where the right tip ends, relative to its start (m, world): it moves away."""
MIN_START_OFFSET = 0.008
"""Closest (m) the right start may be to the left shaft axis in the looping tasks."""

# LOOPING WITH TWO ARMS: the left adjusts the tension (in the left frame at the start).
LEFT_ADJUST = (0.010, 0.010, -0.008)
"""Displacement (m) of the left tip along (a, e_up, e_side) of the initial left frame."""
LEFT_ADJUST_PHASES = (0.15, 0.75)
LEFT_DEVIATION_SCALE = 0.7
"""The left hand's smooth deviation relative to the right's."""


def left_frame(left_tip: np.ndarray, scene: Scene = DEFAULT_SCENE) -> np.ndarray:
    """Orthonormal frame(s) attached to the left shaft.

    Parameters
    ----------
    left_tip : ndarray of shape (3,) or (N, 3)

    Returns
    -------
    ndarray of shape (3, 3) or (N, 3, 3)
        Rows ``a`` (port to tip), ``e_up``, ``e_side``.
    """
    left_tip = np.asarray(left_tip, dtype=float)
    axis = _unit(left_tip - scene.port("left"))
    # e_up from world z; from world y where the shaft is nearly vertical.
    ref = np.zeros_like(axis)
    vertical = np.abs(axis[..., 2]) > 0.9
    ref[..., 2] = np.where(vertical, 0.0, 1.0)
    ref[..., 1] = np.where(vertical, 1.0, 0.0)
    up = _unit(ref - np.sum(ref * axis, axis=-1, keepdims=True) * axis)
    return np.stack([axis, up, _cross(axis, up)], axis=-2)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.sqrt(np.sum(v * v, axis=-1, keepdims=True))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product along the last axis (cheaper than np.cross for small arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def to_cylindrical(point: np.ndarray, left_tip: np.ndarray, scene: Scene = DEFAULT_SCENE):
    """``(h, rho, theta)`` of ``point`` (3,) in the left frame at ``left_tip`` (3,)."""
    frame = left_frame(left_tip, scene)
    h, x, y = frame @ (np.asarray(point, dtype=float) - left_tip)
    return float(h), float(math.hypot(x, y)), float(math.atan2(y, x))


def _from_cylindrical(h, rho, theta, origins: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Points (N, 3) from cylindrical coordinates (N,) in ``frames`` (N, 3, 3) at ``origins``."""
    return (
        origins
        + h[:, None] * frames[:, 0]
        + (rho * np.cos(theta))[:, None] * frames[:, 1]
        + (rho * np.sin(theta))[:, None] * frames[:, 2]
    )


def _cylindrical(points: np.ndarray, origins: np.ndarray, frames: np.ndarray):
    """``(h, rho, theta)``, each (N,), of ``points`` (N, 3) in ``frames`` at ``origins``."""
    rel = (points - origins)[:, None, :]
    h, x, y = np.sum(rel * frames, axis=-1).T
    return h, np.hypot(x, y), np.arctan2(y, x)


def spin_profile(u: np.ndarray, ramp: float = LOOP_SPIN_RAMP) -> np.ndarray:
    """Angular progress in [0, 1] over the phase: speed ramps up, plateaus, ramps down.

    The speed is ``min_jerk(u / ramp) * min_jerk((1 - u) / ramp)`` (normalised), so the
    progress is C3 with zero speed and acceleration at both ends.
    """
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    total = 1.0 - ramp

    def ramp_integral(x: np.ndarray) -> np.ndarray:
        x = np.clip(x, 0.0, 1.0)
        return ramp * x**4 * (2.5 + x * (-3.0 + x))

    head = ramp_integral(u / ramp)
    middle = 0.5 * ramp + (u - ramp)
    tail = total - ramp_integral((1.0 - u) / ramp)
    raw = np.where(u < ramp, head, np.where(u > 1.0 - ramp, tail, middle))
    return raw / total


@dataclass(frozen=True)
class TouchPath:
    """Nominal TOUCH AND RETURN: wind around the left shaft to the jaw's face, dwell, come back.

    In the left-shaft frame at the (static) left tip the right tip's cylindrical coordinates
    go from those of its start ``(h0, rho0, theta0)`` to those of the contact ``(0, 2 r +
    TOUCH_STANDOFF, TOUCH_SIDE)`` in overlapping stages (``TOUCH_STAGES``): close in to
    ``TOUCH_WIND_RADIUS`` from the shaft ``TOUCH_BEHIND`` behind its tip, wind around it to
    the touched side, come down to the contact distance and slide along the shaft onto the
    jaw. The progress is
    ``min_jerk(u / 0.45) - min_jerk((u - 0.55) / 0.45)``: the return retraces the reach. The
    angle swept, ``TOUCH_SIDE - theta0``, depends on where the right tip starts around the
    left shaft, so the path is a non-linear (but smooth) function of the initial condition.
    """

    right_start: np.ndarray
    left_start: np.ndarray
    start: tuple[float, float, float]
    contact_rho: float
    sweep: float
    scene: Scene
    anchor: np.ndarray

    @classmethod
    def build(cls, right_start: np.ndarray, left_start: np.ndarray, scene: Scene) -> TouchPath:
        start = to_cylindrical(right_start, left_start, scene)
        sweep = (TOUCH_SIDE - start[2] + np.pi) % (2 * np.pi) - np.pi
        contact_rho = 2.0 * scene.shaft_radius + TOUCH_STANDOFF
        h0, rho0, theta0 = (np.array([v]) for v in start)
        left0 = left_start[None]
        anchor = _from_cylindrical(h0, rho0, theta0, left0, left_frame(left0, scene))
        return cls(right_start, left_start, start, contact_rho, float(sweep), scene, anchor)

    @property
    def contact(self) -> np.ndarray:
        """Where the right tip dwells during the touch, shape (3,)."""
        return self.right(np.array([0.5 * sum(TOUCH_PHASES)]), self.left(np.zeros(1)))[0]

    def left(self, u: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self.left_start, (*np.shape(u), 3)).copy()

    def right(self, u: np.ndarray, left: np.ndarray) -> np.ndarray:
        reach_end, back_start = TOUCH_PHASES
        progress = min_jerk(u / reach_end) - min_jerk((u - back_start) / (1.0 - back_start))
        close, wind, descend, slide = (min_jerk((progress - a) / (b - a)) for a, b in TOUCH_STAGES)
        h0, rho0, theta0 = self.start
        h = (h0 + (-TOUCH_BEHIND - h0) * close) * (1.0 - slide)
        rho = (rho0 + (TOUCH_WIND_RADIUS - rho0) * close) * (1.0 - descend)
        rho = rho + self.contact_rho * descend
        theta = theta0 + self.sweep * wind
        left0 = np.broadcast_to(self.left_start, (len(progress), 3))
        frames = np.broadcast_to(left_frame(self.left_start, self.scene), (len(progress), 3, 3))
        points = _from_cylindrical(h, rho, theta, left0, frames)
        # Re-anchor on the exact start (removes the round-off of the coordinate change).
        return points - self.anchor + self.right_start


@dataclass(frozen=True)
class LoopPath:
    """Nominal LOOPING: a double loop around the (possibly moving) left shaft, behind its tip.

    The loop (:meth:`loop_point`) is a circle of radius ``LOOP_RADIUS`` around the current
    left shaft, centred ``LOOP_BEHIND`` behind the left tip (drifting ``LOOP_PITCH`` towards
    the port over the turns) and ``LOOP_OFFSET`` off the axis, in a plane tilted by
    ``LOOP_TILT`` towards the right port. Its angle ``phi`` runs from the start's angle
    ``theta0`` through ``LOOP_TURNS`` turns to the end's angle, following
    :func:`spin_profile`. The right tip's cylindrical coordinates blend (minimum-jerk) from
    those of its start (``start``) onto the loop over ``[0, LOOP_PHASES[0]]`` and from the
    loop onto those of its end (``end``: the start plus ``LOOP_RETREAT``, in the final left
    frame) over ``[LOOP_PHASES[1], 1]``. The path is smooth (C2), its winding around the
    left axis is ``LOOP_TURNS`` plus the small angle between start and end, and it depends
    smoothly on the initial condition (everything is expressed in the left frame).
    """

    right_start: np.ndarray
    left_start: np.ndarray
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    spin: float
    left_adjust: np.ndarray
    scene: Scene
    anchor: np.ndarray

    @classmethod
    def build(
        cls, right_start: np.ndarray, left_start: np.ndarray, two_arms: bool, scene: Scene
    ) -> LoopPath:
        frame0 = left_frame(left_start, scene)
        adjust = np.asarray(LEFT_ADJUST) @ frame0 if two_arms else np.zeros(3)
        start = to_cylindrical(right_start, left_start, scene)
        if start[1] < MIN_START_OFFSET:
            raise ValueError(
                f"right tip start {right_start.tolist()} is {start[1] * 1e3:.1f} mm from the left "
                f"shaft axis (needs >= {MIN_START_OFFSET * 1e3:.0f} mm to anchor the loops)"
            )
        end = to_cylindrical(right_start + LOOP_RETREAT, left_start + adjust, scene)
        wrap = (end[2] - start[2] + np.pi) % (2 * np.pi) - np.pi
        spin = 2 * np.pi * LOOP_TURNS + wrap
        # The start as rebuilt from its coordinates, with the same operations as in right():
        # right() subtracts it and adds the exact start, so the path starts exactly there.
        h0, rho0, theta0 = (np.array([v]) for v in start)
        left0 = left_start[None]
        anchor = _from_cylindrical(h0, rho0, theta0, left0, left_frame(left0, scene))
        return cls(right_start, left_start, start, end, float(spin), adjust, scene, anchor)

    def left(self, u: np.ndarray) -> np.ndarray:
        low, high = LEFT_ADJUST_PHASES
        blend = min_jerk((np.asarray(u, dtype=float) - low) / (high - low))
        return self.left_start + blend[..., None] * self.left_adjust

    def loop_point(
        self, phi: np.ndarray, spin: np.ndarray, left: np.ndarray, frames: np.ndarray
    ) -> np.ndarray:
        """Points (N, 3) of the loop at angles ``phi`` (N,) around ``left`` (N, 3), ``frames``."""
        axis, up = frames[:, 0], frames[:, 1]
        centre = left - (LOOP_BEHIND + LOOP_PITCH * spin)[:, None] * axis
        to_port = self.scene.port("right") - centre
        normal = _unit((1.0 - LOOP_TILT) * axis + LOOP_TILT * _unit(to_port))
        u1 = _unit(up - np.sum(up * normal, axis=1, keepdims=True) * normal)
        u2 = _cross(normal, u1)
        centre = centre - LOOP_OFFSET * u1
        return centre + LOOP_RADIUS * (np.cos(phi)[:, None] * u1 + np.sin(phi)[:, None] * u2)

    def right(self, u: np.ndarray, left: np.ndarray) -> np.ndarray:
        approach_end, exit_start = LOOP_PHASES
        s_in = min_jerk(u / approach_end)
        s_out = min_jerk((u - exit_start) / (1.0 - exit_start))
        on_loop = s_in - s_out  # the approach ends before the exit starts
        spin = spin_profile(u)
        h0, rho0, theta0 = self.start
        h1, rho1, _ = self.end
        phi = theta0 + self.spin * spin
        frames = left_frame(left, self.scene)
        h_l, rho_l, theta_l = _cylindrical(self.loop_point(phi, spin, left, frames), left, frames)
        theta_l = phi + (theta_l - phi + np.pi) % (2 * np.pi) - np.pi
        # Off the loop the tip blends towards its start (before) and its end (after).
        h = h0 * (1.0 - s_in) + h_l * on_loop + h1 * s_out
        rho = rho0 * (1.0 - s_in) + rho_l * on_loop + rho1 * s_out
        theta = phi + (theta_l - phi) * on_loop
        points = _from_cylindrical(h, rho, theta, left, frames)
        # Re-anchor on the exact start (removes the round-off of the coordinate change).
        return points - self.anchor + self.right_start


TABLE_DT = 1e-3
"""Grid of :class:`TabulatedScript` (s): linear interpolation on it is within 0.1 um of the
script on the three tasks (the tremor's highest frequency is far below 1 kHz)."""
TABLE_BLOCK = 250
"""Grid points :class:`TabulatedScript` computes at once (one vectorised :meth:`sample`)."""


class DemoScript:
    """The continuous-time surgeon of one demonstration.

    Attributes
    ----------
    task : str
    duration : float
        Seconds.
    right_start, left_start : ndarray of shape (3,)
        Tip positions at t = 0.
    initial_condition : ndarray of shape (3,)
        ``left_start - right_start`` (eq. 12).
    """

    def __init__(
        self,
        task: str,
        duration: float,
        path: TouchPath | LoopPath,
        warp: TimeWarp,
        deviation_right: SmoothDeviation,
        tremor_right: Tremor,
        deviation_left: SmoothDeviation | None = None,
        tremor_left: Tremor | None = None,
    ) -> None:
        self.task = task
        self.duration = float(duration)
        self.right_start = np.array(path.right_start, dtype=float)
        self.left_start = np.array(path.left_start, dtype=float)
        self.initial_condition = self.left_start - self.right_start
        self._path = path
        self._warp = warp
        self._dev_r, self._trem_r = deviation_right, tremor_right
        self._dev_l, self._trem_l = deviation_left, tremor_left

    @property
    def moves_left(self) -> bool:
        """True when the left tip moves (LOOPING WITH TWO ARMS)."""
        return self._dev_l is not None

    def phase(self, t: np.ndarray | float) -> np.ndarray:
        """Script phase ``u = w(t / T)`` in [0, 1], shape like ``t`` (clamped outside [0, T])."""
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        return self._warp(t / self.duration)

    def sample(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Tip positions at time(s) ``t`` (s), clamped to [0, duration].

        Parameters
        ----------
        t : float or ndarray of shape (n,)

        Returns
        -------
        right, left : ndarray of shape (3,) for a scalar ``t``, else (n, 3) each
        """
        scalar = np.ndim(t) == 0
        times = np.atleast_1d(np.asarray(t, dtype=float))
        if times.ndim != 1 or not np.isfinite(times).all():
            raise ValueError(
                f"DemoScript.sample: t must be a finite scalar or 1-D array, got {t!r}"
            )
        times = np.clip(times, 0.0, self.duration)
        u = self._warp(times / self.duration)
        left_intent = self._path.left(u)
        if self._dev_l is not None:
            left_intent = left_intent + self._dev_l(u)
        # The right hand follows the left instrument it sees (without its tremor).
        right = self._path.right(u, left_intent) + self._dev_r(u) + self._trem_r(times)
        left = left_intent if self._trem_l is None else left_intent + self._trem_l(times)
        if scalar:
            return right[0], left[0]
        return right, left

    def states(self, t: np.ndarray) -> np.ndarray:
        """The learned state at times ``t`` (n,): right tip (n, 3) or right and left (n, 6)."""
        right, left = self.sample(np.atleast_1d(t))
        return np.hstack([right, left]) if self.moves_left else right

    def tabulated(self, dt: float = TABLE_DT) -> TabulatedScript:
        """This script on a grid of ``dt`` (s), for sampling one time at a time: a new table
        (about 0.6 MB once every block is computed; keep it only while the script plays)."""
        return TabulatedScript(self, dt)


class TabulatedScript:
    """A :class:`DemoScript` sampled on a grid of ``dt``, linearly interpolated in between.

    What the master emulator plays at its tick rate: one vectorised :meth:`DemoScript.sample`
    per block of TABLE_BLOCK grid points, computed when the time first reaches it (about 1 ms
    per block, no stall), against about 0.7 ms for every scalar sample on a slow machine.

    Parameters
    ----------
    script : DemoScript
    dt : float
        Grid step (s).
    """

    def __init__(self, script: DemoScript, dt: float = TABLE_DT) -> None:
        if not dt > 0.0:
            raise ValueError(f"TabulatedScript: dt must be positive, got {dt!r}")
        self.script, self.dt = script, float(dt)
        self._n = max(1, math.ceil(script.duration / self.dt))  # last grid index
        self._blocks: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _block(self, b: int) -> tuple[np.ndarray, np.ndarray]:
        """Grid points ``b * TABLE_BLOCK`` to ``(b + 1) * TABLE_BLOCK`` (inclusive), (n, 3) each."""
        block = self._blocks.get(b)
        if block is None:
            k = np.arange(b * TABLE_BLOCK, min((b + 1) * TABLE_BLOCK, self._n) + 1)
            block = self._blocks[b] = self.script.sample(k * self.dt)
        return block

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Tip positions at time ``t`` (s), clamped to [0, duration]: right, left (3,) each."""
        duration = self.script.duration
        t = min(max(float(t), 0.0), duration)
        i = min(int(t / self.dt), self._n - 1)
        b, j = divmod(i, TABLE_BLOCK)
        right, left = self._block(b)
        t_i = i * self.dt  # the last grid point is the script's end: a shorter last interval
        f = min((t - t_i) / (min(t_i + self.dt, duration) - t_i), 1.0)
        if f <= 0.0:
            return right[j].copy(), left[j].copy()
        return right[j] + f * (right[j + 1] - right[j]), left[j] + f * (left[j + 1] - left[j])


def build_script(
    task: str,
    right_start: np.ndarray,
    left_start: np.ndarray,
    rng: np.random.Generator,
    variability: Variability,
    scene: Scene = DEFAULT_SCENE,
) -> DemoScript:
    """Assemble the script of ``task`` from given start tips (validated by the caller)."""
    streams = [np.random.default_rng(s) for s in rng.integers(0, 2**63 - 1, size=6)]
    spread = variability.duration_spread
    duration = NOMINAL_DURATION[task] * (1.0 + streams[0].uniform(-spread, spread))
    warp = TimeWarp.draw(streams[1], variability.speed_variation)
    two_arms = task == LOOPING_TWO_ARMS
    if task == TOUCH_AND_RETURN:
        path: TouchPath | LoopPath = TouchPath.build(right_start, left_start, scene)
        hold: tuple[float, float] | None = TOUCH_STEADY
    else:
        path = LoopPath.build(right_start, left_start, two_arms, scene)
        hold = None
    sigma = variability.spatial_deviation
    dev_r = SmoothDeviation.draw(streams[2], sigma, hold=hold)
    trem_r = Tremor.draw(streams[3], variability.tremor_amplitude, variability.tremor_band)
    dev_l = SmoothDeviation.draw(streams[4], LEFT_DEVIATION_SCALE * sigma)
    trem_l = Tremor.draw(streams[5], variability.tremor_amplitude, variability.tremor_band)
    if not two_arms:
        dev_l, trem_l = None, None
    return DemoScript(task, duration, path, warp, dev_r, trem_r, dev_l, trem_l)


RIGHT_SHARE = 0.5
"""Share of a change of the initial condition taken by the right tip's start (the left tip
takes the rest): both instruments are placed, as in the paper's experiments."""


def draw_right_start(
    rng: np.random.Generator, variability: Variability, initial_condition: np.ndarray
) -> np.ndarray:
    """The right tip's start for ``initial_condition`` (3,): ``NOMINAL_RIGHT_TIP - RIGHT_SHARE
    (initial_condition - NOMINAL_IC)`` plus ``U(-start_spread, start_spread)`` per axis."""
    spread = variability.start_spread
    offset = RIGHT_SHARE * (np.asarray(initial_condition, dtype=float) - NOMINAL_IC)
    return NOMINAL_RIGHT_TIP - offset + rng.uniform(-spread, spread, size=3)
