"""Fixed-rate, jerk-limited interpolation of tip targets with Ruckig: the pure core (no I/O).

An :class:`ArmInterpolator` turns a sparse, jittery stream of tip targets (master poses at
200 Hz in teleoperation, or the waypoints of a planned trajectory) into one setpoint per
control tick (1 kHz) whose velocity, acceleration and jerk stay within :class:`Limits`.
:class:`Interpolator` holds one per arm and rate-limits their faults. Nothing here reads a
clock or touches the bus: every method takes the time as an argument, so the core is tested
without either (:mod:`runtime.nodes.interpolator` is the messaging shell around it).

Per tick and arm, one Ruckig online update (3 DoF: tip x, y, z, time-synchronised) goes from
the current setpoint state (position, velocity, acceleration of the previous tick, Ruckig's
``pass_to_input``) to a target state ``(p*, v*)`` that the input will reach ``horizon_s`` (H)
from now, in a motion that lasts at least H (Ruckig's ``minimum_duration``): the setpoint
*intercepts* the moving target. The output of the update is the setpoint of time ``now``
(Ruckig advances one period ``dt`` from the previous tick), so the plan ends at
``now - dt + H``:

- teleoperation, newest accepted pose ``p_k`` stamped ``t_k``::

      v_raw = (p_k - p_{k-1}) / (t_k - t_{k-1})            finite difference of the stream
      v_k   = v_{k-1} + alpha * (v_raw - v_{k-1})          first-order low-pass,
      alpha = 1 - exp(-(t_k - t_{k-1}) / velocity_filter_s)
      r(t)  = p_k + v_k * (t - t_k)                          the input predicted to time t
      p*    = clip_box(r(now - dt + H)),   v* = clamp(v_k)

  ``clamp`` limits each axis to ``max_velocity`` and, towards a workspace wall at distance
  ``d``, to ``sqrt(2 max_acceleration d)`` (the speed that can still brake before the wall).
  The velocity target makes tracking of a smooth input free of lag: Ruckig arrives at the
  target *moving with it* instead of stopping at every sample; for a constant-velocity input
  the setpoint coincides with ``r(now)``. ``feedforward=False`` uses ``v* = 0`` and
  ``p* = p_k`` (the slave then stops at each sample; for comparison only).
- trajectory (autonomous execution): ``r(t)`` and its velocity are the waypoints linearly
  interpolated at ``t - start_s`` (velocities from central differences of the waypoints),
  the last waypoint with velocity 0 after the end; ``p* = r(now - dt + H)``.

Why a horizon: re-planned every tick, Ruckig's *time-optimal* motion reacts to every small
change of the target (each new sample moves the prediction a little) with full jerk, and a
tracker made of it chatters between the acceleration limits, millimetres around a smooth
input. Asking for at least H spreads each correction over H, which damps that limit cycle;
aiming at the input's position H ahead keeps it free of lag. On a 2 cm, 0.1 m/s path with a
70 um tremor at 9-11 Hz sampled at 200 Hz (tools/bench_interpolator.py, the tests):
H = 0 gives errors up to 12 mm at 2.5 m/s^2 (the limit); the default H = 0.08 s gives
0.45 mm (mean 0.26 mm) at 0.74 m/s^2, and stays below 0.6 mm with 10 um of sensor noise,
where H = 0.04 s chatters again. The costs of H: the constant-velocity prediction cuts
corners (0.3 mm on a 1 cm circle at 1 Hz), and a correction too small to need H (a step
below about 2 mm) is spread over several H instead of being time-optimal (a 1 mm step settles
to 10 um in 0.3 s; a 1 cm step, which takes longer than H anyway, is time-optimal: 0.18 s).
An input faster than ``max_velocity`` between two samples is taken as a jump (a step, a
re-centred master), not as a motion to anticipate: no velocity is fed forward across it.

The tracking error reported per tick is ``|r(now) - setpoint|``.

States of an arm (:data:`ARM_STATES`):

- ``idle``: no valid input yet; :meth:`ArmInterpolator.tick` returns None (nothing to send).
  The first accepted input starts Ruckig at rest at the start position given by
  :meth:`ArmInterpolator.set_start_position` (e.g. the slave's measured tip) or, without one,
  at the first target itself.
- ``tracking``: following the teleoperation target or the trajectory.
- ``stopping``: the input went stale (no pose for ``stale_after_s``), or
  :meth:`ArmInterpolator.mark_stale` was called (clutch): Ruckig's velocity interface brings
  the velocity to zero within the acceleration and jerk limits, from the current state, so
  there is no jump. A new valid target resumes tracking from the current state.
- ``holding``: at rest (after stopping, after the end of a trajectory, or after a Ruckig
  failure that no fallback could handle): the same position, zero velocity, every tick.

Faults (codes of :data:`runtime.bus.messages.FAULT_CODES`): a target with NaN/inf
(``invalid_input``) or outside the workspace box (``workspace``) is refused and the arm keeps
following its last valid target (at rest, the setpoint does not move); a Ruckig failure
(``ruckig_error``) is handled per tick by falling back, in order, to the last target Ruckig
accepted, to a velocity-interface stop, and at last to holding the last setpoint; input that
goes stale while tracking is ``stale_input``. Every Ruckig result code is handled
(:data:`RUCKIG_RESULTS`, including ``ErrorTrajectoryDuration``, which ruckig 0.19's Python
enum lacks and reports as a ``ValueError``, and the ``RuckigError`` exception the Python
binding raises instead of returning ``ErrorInvalidInput`` and the calculation errors).

Limits are per axis (Ruckig limits each DoF): the tip speed may reach ``sqrt(3)`` times
``max_velocity`` along a diagonal. Ruckig advances by exactly one period ``1 / rate_hz`` per
step; a caller whose loop skipped ticks passes ``steps`` to :meth:`~ArmInterpolator.tick`
so that the setpoint stays on the wall clock (the published sequence then jumps over the
skipped setpoints, each of which respected the limits).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import ruckig
from ruckig import ControlInterface, InputParameter, OutputParameter, Ruckig

__all__ = [
    "ARM_STATES",
    "DEFAULT_WORKSPACE",
    "RUCKIG_ERRORS",
    "RUCKIG_RESULTS",
    "ArmInterpolator",
    "ArmState",
    "Fault",
    "FaultLimiter",
    "Interpolator",
    "Limits",
    "SetpointState",
    "StampMapper",
    "TargetStatus",
    "Workspace",
    "ruckig_result_name",
]

ArmState = Literal["idle", "tracking", "stopping", "holding"]
ARM_STATES: tuple[str, ...] = ("idle", "tracking", "stopping", "holding")
TargetStatus = Literal["ok", "invalid_input", "workspace"]

RUCKIG_RESULTS: dict[int, str] = {
    0: "Working",
    1: "Finished",
    -1: "Error",
    -100: "ErrorInvalidInput",
    -101: "ErrorTrajectoryDuration",
    -102: "ErrorPositionalLimits",
    -110: "ErrorExecutionTimeCalculation",
    -111: "ErrorSynchronizationCalculation",
}
"""Every result code of Ruckig's ``update`` (ruckig/result.hpp) by value."""
RUCKIG_ERRORS: tuple[str, ...] = tuple(n for c, n in RUCKIG_RESULTS.items() if c < 0)
_RESULT_NAMES: dict[object, str] = {m: n for n, m in ruckig.Result.__members__.items()}

SEVERITY: dict[str, str] = {
    "invalid_input": "warning",
    "workspace": "warning",
    "stale_input": "warning",
    "ruckig_error": "error",
}
"""Severity of the FaultEvent of each fault code this module reports."""

_ZERO3 = (0.0, 0.0, 0.0)
_INT_IN_MESSAGE = "is not a valid Result"


def ruckig_result_name(result: object) -> str:
    """Name of a Ruckig result: a :class:`ruckig.Result`, an int code, or what ``update`` raised.

    Parameters
    ----------
    result : ruckig.Result, int or BaseException
        The value ``Ruckig.update`` returned, or the exception it raised: a
        ``ruckig.RuckigError`` (invalid input, failed step 1 or step 2 calculation) or the
        ``ValueError("-101 is not a valid Result.")`` that ruckig 0.19's Python enum raises for
        codes it does not define.

    Returns
    -------
    str
        One of :data:`RUCKIG_RESULTS`'s names, or ``"Error(<code>)"`` for an unknown code.
    """
    if isinstance(result, BaseException):
        text = str(result)
        if isinstance(result, ValueError) and _INT_IN_MESSAGE in text:
            head = text.split(_INT_IN_MESSAGE)[0].strip()
            try:
                code = int(head)
            except ValueError:
                return "Error"
            return RUCKIG_RESULTS.get(code, f"Error({code})")
        if "step 1" in text:
            return "ErrorExecutionTimeCalculation"
        if "step 2" in text or "synchronization" in text:
            return "ErrorSynchronizationCalculation"
        return "ErrorInvalidInput" if isinstance(result, ruckig.RuckigError) else "Error"
    name = _RESULT_NAMES.get(result)  # type: ignore[arg-type]
    if name is not None:
        return name
    code = int(result)  # type: ignore[call-overload]
    return RUCKIG_RESULTS.get(code, f"Error({code})")


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------


def _positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out) or out <= 0.0:
        raise ValueError(f"{name}: expected a finite number > 0, got {value!r}")
    return out


def _non_negative(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out) or out < 0.0:
        raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")
    return out


def _vector3(name: str, value: Sequence[float]) -> tuple[float, float, float]:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected 3 numbers, got {value!r}") from None
    if len(out) != 3:
        raise ValueError(f"{name}: expected 3 numbers, got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name}: expected finite numbers, got {out}")
    return out  # type: ignore[return-value]


@dataclass(frozen=True)
class Limits:
    """Kinematic limits of the tip setpoint, the same on each axis x, y, z.

    The defaults suit a laparoscopic instrument tip in teleoperation: 0.25 m/s is above a
    surgeon's fast hand motion scaled to the tip (about 0.1 m/s), 2.5 m/s^2 reaches that
    speed in 0.1 s, 50 m/s^3 builds that acceleration in 0.05 s; a 1 cm step then takes
    about 0.13 s.

    Parameters
    ----------
    max_velocity : float
        m/s per axis, > 0.
    max_acceleration : float
        m/s^2 per axis, > 0.
    max_jerk : float
        m/s^3 per axis, > 0.
    """

    max_velocity: float = 0.25
    max_acceleration: float = 2.5
    max_jerk: float = 50.0

    def __post_init__(self) -> None:
        for name in ("max_velocity", "max_acceleration", "max_jerk"):
            object.__setattr__(self, name, _positive(f"Limits.{name}", getattr(self, name)))


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned box the targets must lie in (m).

    Parameters
    ----------
    minimum, maximum : tuple of 3 floats
        Corners of the box, ``minimum[i] < maximum[i]`` on each axis.
    """

    minimum: tuple[float, float, float]
    maximum: tuple[float, float, float]

    def __post_init__(self) -> None:
        lo = _vector3("Workspace.minimum", self.minimum)
        hi = _vector3("Workspace.maximum", self.maximum)
        for i in range(3):
            if not lo[i] < hi[i]:
                raise ValueError(
                    f"Workspace: minimum[{i}] = {lo[i]} must be < maximum[{i}] = {hi[i]}"
                )
        object.__setattr__(self, "minimum", lo)
        object.__setattr__(self, "maximum", hi)

    def contains(self, p: Sequence[float]) -> bool:
        """True when ``p`` of length 3 lies in the box (bounds included)."""
        lo, hi = self.minimum, self.maximum
        return all(lo[i] <= p[i] <= hi[i] for i in range(3))

    def clip(self, p: Sequence[float]) -> list[float]:
        """``p`` clipped into the box, as a list of 3 floats."""
        lo, hi = self.minimum, self.maximum
        out = list(p)
        for i in range(3):
            c = out[i]
            if c < lo[i]:
                out[i] = lo[i]
            elif c > hi[i]:
                out[i] = hi[i]
        return out


DEFAULT_WORKSPACE = Workspace((-0.10, -0.07, -0.07), (0.10, 0.07, 0.07))
"""The box of ``sim.scene.Scene`` (written here as numbers: runtime does not import sim)."""


# --------------------------------------------------------------------------------------------
# Outputs
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SetpointState:
    """The setpoint of one arm at one tick.

    Attributes
    ----------
    position, velocity, acceleration : tuple of 3 floats
        Ruckig's ``new_position`` (m), ``new_velocity`` (m/s), ``new_acceleration`` (m/s^2).
    state : {"idle", "tracking", "stopping", "holding"}
        The arm's state after this tick.
    result : str
        Name of the Ruckig result of this tick's first update (:data:`RUCKIG_RESULTS`);
        ``"Finished"`` while holding (no update needed).
    source : str
        ``"teleop"``, ``"trajectory"`` or ``"hold"`` (stopping or holding), the Setpoint
        message's ``source``.
    target : tuple of 3 floats or None
        The reference ``r(now)``: where the input is at this tick (the newest pose predicted
        to now, or the trajectory at now); None when stopping or holding.
    tracking_error : float
        ``|r(now) - position|`` in m (0 when not tracking).
    fault : str or None
        ``"ruckig_error"`` when this tick's update failed and a fallback was used.
    """

    position: tuple[float, ...]
    velocity: tuple[float, ...]
    acceleration: tuple[float, ...]
    state: str
    result: str
    source: str
    target: tuple[float, ...] | None = None
    tracking_error: float = 0.0
    fault: str | None = None


@dataclass(frozen=True)
class Fault:
    """A fault to report (a FaultEvent).

    Attributes
    ----------
    arm : str or None
        Arm concerned.
    code : str
        ``invalid_input``, ``workspace``, ``stale_input`` or ``ruckig_error``.
    severity : str
        From :data:`SEVERITY`.
    detail : str
        The latest occurrence's description, with the number of occurrences it stands for.
    count : int
        Occurrences since the previous event for this arm and code (>= 1).
    """

    arm: str | None
    code: str
    severity: str
    detail: str
    count: int


class FaultLimiter:
    """At most one event per (arm, code) every ``repeat_s``; the first one at once.

    A new code for an arm, or a code that has been quiet for ``repeat_s``, is reported at
    once; while the same fault repeats, one event per ``repeat_s`` carries the number of
    occurrences it stands for, so a stream of bad input cannot flood the fault key.

    Parameters
    ----------
    repeat_s : float
        Shortest time between two events of one (arm, code), >= 0.
    """

    def __init__(self, repeat_s: float = 1.0) -> None:
        self.repeat_s = _non_negative("FaultLimiter.repeat_s", repeat_s)
        self._last_emit: dict[tuple[str | None, str], float] = {}
        self._pending: dict[tuple[str | None, str], tuple[int, str]] = {}

    def record(self, arm: str | None, code: str, detail: str) -> None:
        """Count one occurrence (its detail replaces the pending one)."""
        key = (arm, code)
        count = self._pending.get(key, (0, ""))[0]
        self._pending[key] = (count + 1, detail)

    def due(self, now_s: float) -> list[Fault]:
        """The events to send now; occurrences of suppressed keys stay pending."""
        out = []
        for key, (count, detail) in list(self._pending.items()):
            last = self._last_emit.get(key)
            if last is not None and now_s - last < self.repeat_s:
                continue
            arm, code = key
            text = detail if count == 1 else f"{detail} ({count} occurrences)"
            out.append(Fault(arm, code, SEVERITY.get(code, "error"), text, count))
            self._last_emit[key] = now_s
            del self._pending[key]
        return out


class StampMapper:
    """Map a sender's sample stamps onto the receiver's clock, without the delivery jitter.

    ``local = stamp + offset`` with ``offset`` the smallest ``rx - stamp`` seen: on one host
    (same monotonic clock) the offset is the shortest delivery delay; for replayed samples
    with old stamps it absorbs the replay's shift. It is re-anchored when the stream jumps:
    a stamp that goes backwards, or a delay more than ``jump_s`` above the minimum (a pause
    of a replay, another clock).

    Parameters
    ----------
    jump_s : float
        Delay above the minimum taken as a discontinuity, > 0.
    """

    def __init__(self, jump_s: float = 0.02) -> None:
        self.jump_s = _positive("StampMapper.jump_s", jump_s)
        self.offset: float | None = None
        self._last_stamp: float | None = None

    def map(self, stamp_s: float, rx_s: float) -> float:
        """The sample time on the receiver's clock (s)."""
        delay = rx_s - stamp_s
        backwards = self._last_stamp is not None and stamp_s < self._last_stamp
        jumped = self.offset is None or backwards or delay > self.offset + self.jump_s
        if jumped or delay < self.offset:  # type: ignore[operator]
            self.offset = delay
        self._last_stamp = stamp_s
        return stamp_s + self.offset

    def reset(self) -> None:
        """Forget the offset (the next sample re-anchors it)."""
        self.offset = None
        self._last_stamp = None


# --------------------------------------------------------------------------------------------
# One arm
# --------------------------------------------------------------------------------------------


class ArmInterpolator:
    """Ruckig online interpolation of one arm's tip (see the module docstring).

    Parameters
    ----------
    limits : Limits
        Velocity, acceleration and jerk limits per axis.
    rate_hz : float
        Control rate: one :meth:`tick` per period ``1 / rate_hz``.
    workspace : Workspace or None
        Box the targets must lie in; None accepts any finite target.
    stale_after_s : float
        Teleoperation input older than this (now minus the newest sample's stamp) is stale:
        the arm stops (a ``stale_input`` fault).
    extrapolate_s : float or None
        How far past the newest sample the input is predicted at its velocity (s); after that
        the target stays at the last prediction, at rest (Ruckig brakes to it within the
        limits), so a stall of the input moves the arm by at most ``v * (extrapolate_s +
        horizon_s)`` however long ``stale_after_s`` is. None: ``stale_after_s`` (no cap
        before the stop).
    horizon_s : float
        H of the module docstring: the prediction horizon and the shortest duration of each
        re-planned motion (s, >= 0; 0: time-optimal re-planning, which chatters).
    velocity_filter_s : float
        Time constant of the low-pass filter on the finite-difference velocity (0: none).
    feedforward : bool
        Use the estimated velocity (target velocity and prediction); False tracks positions
        only.
    arm : str
        Label used in fault details.
    """

    def __init__(
        self,
        limits: Limits | None = None,
        rate_hz: float = 1000.0,
        workspace: Workspace | None = DEFAULT_WORKSPACE,
        *,
        stale_after_s: float = 0.05,
        horizon_s: float = 0.08,
        velocity_filter_s: float = 0.005,
        feedforward: bool = True,
        arm: str = "",
        extrapolate_s: float | None = None,
    ) -> None:
        self.limits = limits if limits is not None else Limits()
        if not isinstance(self.limits, Limits):
            raise TypeError(f"limits: expected a Limits, got {type(self.limits).__name__}")
        self.rate_hz = _positive("rate_hz", rate_hz)
        self.period_s = 1.0 / self.rate_hz
        if workspace is not None and not isinstance(workspace, Workspace):
            raise TypeError(f"workspace: expected a Workspace or None, got {workspace!r}")
        self.workspace = workspace
        self.stale_after_s = _positive("stale_after_s", stale_after_s)
        self.extrapolate_s = (
            self.stale_after_s
            if extrapolate_s is None
            else _non_negative("extrapolate_s", extrapolate_s)
        )
        self.horizon_s = _non_negative("horizon_s", horizon_s)
        self.velocity_filter_s = _non_negative("velocity_filter_s", velocity_filter_s)
        self.feedforward = bool(feedforward)
        self.arm = str(arm)
        self._otg = Ruckig(3, self.period_s)
        self._inp = InputParameter(3)
        self._out = OutputParameter(3)
        self._apply_limits()
        self.state: str = "idle"
        self.source = "teleop"
        self._start: tuple[float, float, float] | None = None
        # teleoperation target
        self._p: list[float] = [0.0, 0.0, 0.0]
        self._v: list[float] = [0.0, 0.0, 0.0]
        self._stamp: float = -math.inf
        self._has_sample = False
        # trajectory target
        self._traj: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = None
        # last target Ruckig accepted, and the last setpoint
        self._good: tuple[list[float], list[float]] | None = None
        self.last: SetpointState | None = None
        self._faults: list[tuple[str, str]] = []
        self.results: dict[str, int] = {}

    # ----------------------------------------------------------------------------- inputs

    def set_limits(self, limits: Limits) -> None:
        """Change the limits (they apply from the next tick)."""
        if not isinstance(limits, Limits):
            raise TypeError(f"limits: expected a Limits, got {type(limits).__name__}")
        self.limits = limits
        self._apply_limits()

    def set_start_position(self, position: Sequence[float]) -> None:
        """Where the first setpoint starts from (at rest), e.g. the slave's measured tip.

        Only used while the arm is ``idle``; without it the first target is the start.
        """
        p = _vector3("start position", position)
        if self.state == "idle":
            self._start = p

    def set_target(
        self, position: Sequence[float], stamp_s: float, velocity: Sequence[float] | None = None
    ) -> TargetStatus:
        """Offer a teleoperation target (a master pose) stamped ``stamp_s``.

        Parameters
        ----------
        position : sequence of 3 floats
            Tip position (m).
        stamp_s : float
            Time of the sample on the clock of :meth:`tick` (s), increasing.
        velocity : sequence of 3 floats, optional
            Tip velocity (m/s) if the source knows it; else estimated from the stream.

        Returns
        -------
        {"ok", "invalid_input", "workspace"}
            ``"ok"`` when accepted; otherwise the fault code: the target is refused and the
            arm keeps its last valid target.

        Raises
        ------
        ValueError
            ``position`` or ``velocity`` does not hold exactly 3 numbers.
        """
        p = _floats3("position", position)
        v_in = None if velocity is None else _floats3("velocity", velocity)
        problem = self._check_sample(p, v_in, stamp_s)
        if problem is not None:
            code, detail = problem
            self._faults.append((code, detail))
            return code  # type: ignore[return-value]
        self._update_estimate(p, v_in, float(stamp_s))
        self._traj = None
        self.source = "teleop"
        self._activate(p)
        return "ok"

    def set_trajectory(
        self, times: np.ndarray, positions: np.ndarray, start_s: float
    ) -> TargetStatus:
        """Follow a time-stamped sequence of waypoints from ``start_s`` on.

        Parameters
        ----------
        times : ndarray of shape (N,)
            Seconds from the start of the motion, strictly increasing, N >= 1.
        positions : ndarray of shape (N, 3)
            Tip positions (m).
        start_s : float
            Clock time (of :meth:`tick`) of ``times == 0``.

        Returns
        -------
        {"ok", "invalid_input", "workspace"}
            As for :meth:`set_target`; a refused trajectory leaves the arm as it was.
        """
        t = np.asarray(times, dtype=float)
        x = np.asarray(positions, dtype=float)
        problem = _check_trajectory(t, x, start_s, self.workspace)
        if problem is not None:
            code, detail = problem
            self._faults.append((code, f"{self.arm}: trajectory: {detail}"))
            return code  # type: ignore[return-value]
        vel = np.gradient(x, t, axis=0) if t.size > 1 else np.zeros_like(x)
        self._traj = (t, x, vel, float(start_s))
        self.source = "trajectory"
        self._has_sample = False
        self._activate([float(c) for c in x[0]])
        return "ok"

    @property
    def on_trajectory(self) -> bool:
        """True while the arm follows a trajectory it has not finished (set_trajectory)."""
        return self._traj is not None

    def mark_stale(self) -> None:
        """Stop following the input (stale stream, clutch pressed, trajectory aborted).

        A tracking arm brakes to rest within the limits (``stopping``, then ``holding``);
        the velocity estimate is reset so that the next sample starts a fresh one.
        """
        self._has_sample = False
        self._traj = None
        if self.state == "tracking":
            self.state = "stopping"

    def make_idle(self) -> None:
        """Forget the motion: back to ``idle`` (no setpoint) until the next input, which
        starts at rest from :meth:`set_start_position` (e.g. when the slave has faulted and
        holds its arms elsewhere than the last setpoint)."""
        self.state = "idle"
        self._start = None
        self._has_sample = False
        self._traj = None
        self._good = None
        self._stamp = -math.inf

    # ------------------------------------------------------------------------------- tick

    def tick(self, now_s: float, steps: int = 1) -> SetpointState | None:
        """Advance ``steps`` periods and return the setpoint of ``now_s`` (None while ``idle``).

        Parameters
        ----------
        now_s : float
            Current time on the clock of the stamps (s).
        steps : int
            Periods since the previous tick, >= 1: a control loop that skipped ticks (a stall)
            passes how many grid points went by, and Ruckig is advanced through each of them
            (at ``now_s - (steps - 1 - i) dt``) so that the setpoint stays on the wall clock
            and its motion stays within the limits on the grid. Only the last is returned.
        """
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ValueError(f"steps: expected an int >= 1, got {steps!r}")
        sp = None
        for i in range(steps - 1, -1, -1):
            sp = self._tick_once(now_s - i * self.period_s)
        return sp

    def _tick_once(self, now_s: float) -> SetpointState | None:
        state = self.state
        if state == "idle":
            return None
        if state == "tracking" and self._traj is None and now_s - self._stamp > self.stale_after_s:
            age = now_s - self._stamp
            self._faults.append(("stale_input", f"{self.arm}: no input for {age:.3f} s, stopping"))
            self.mark_stale()
            state = self.state
        if state == "tracking":
            sp = self._track(now_s)
        elif state == "stopping":
            sp = self._brake(result=None, fault=None)
        else:
            sp = self._hold("Finished", None)
        self.last = sp
        return sp

    def take_faults(self) -> list[tuple[str, str]]:
        """The (code, detail) of every fault since the last call."""
        faults, self._faults = self._faults, []
        return faults

    # ------------------------------------------------------------------------------ internals

    def _apply_limits(self) -> None:
        lim = self.limits
        self._inp.max_velocity = [lim.max_velocity] * 3
        self._inp.max_acceleration = [lim.max_acceleration] * 3
        self._inp.max_jerk = [lim.max_jerk] * 3

    def _check_sample(
        self, p: list[float], v: list[float] | None, stamp_s: float
    ) -> tuple[str, str] | None:
        if not all(math.isfinite(c) for c in p):
            return "invalid_input", f"{self.arm}: position {p} is not finite"
        if v is not None and not all(math.isfinite(c) for c in v):
            return "invalid_input", f"{self.arm}: velocity {v} is not finite"
        if isinstance(stamp_s, bool) or not isinstance(stamp_s, int | float):
            return "invalid_input", f"{self.arm}: stamp {stamp_s!r} is not a number"
        if not math.isfinite(stamp_s):
            return "invalid_input", f"{self.arm}: stamp {stamp_s!r} is not finite"
        if self._has_sample and stamp_s <= self._stamp:
            return "invalid_input", (
                f"{self.arm}: stamp {stamp_s:.6f} s not after the previous {self._stamp:.6f} s"
            )
        if self.workspace is not None and not self.workspace.contains(p):
            lo, hi = self.workspace.minimum, self.workspace.maximum
            return "workspace", f"{self.arm}: position {_fmt(p)} outside the box {lo}..{hi}"
        return None

    def _update_estimate(self, p: list[float], v_in: list[float] | None, stamp: float) -> None:
        """Finite difference of the last two samples, low-pass filtered (module docstring)."""
        vmax = self.limits.max_velocity
        if v_in is not None:
            self._v = [min(max(c, -vmax), vmax) for c in v_in]
        elif self._has_sample and 0.0 < stamp - self._stamp <= self.stale_after_s:
            dt = stamp - self._stamp
            prev_p, v = self._p, self._v
            raw = [(p[i] - prev_p[i]) / dt for i in range(3)]
            if max(abs(c) for c in raw) > vmax:
                # Faster than the slave may move: a jump of the input (a step, a re-centred
                # master), not a motion to anticipate. No feed-forward across it.
                self._v = [0.0, 0.0, 0.0]
            else:
                tau = self.velocity_filter_s
                alpha = 1.0 if tau == 0.0 else 1.0 - math.exp(-dt / tau)
                self._v = [v[i] + alpha * (raw[i] - v[i]) for i in range(3)]
        else:
            self._v = [0.0, 0.0, 0.0]
        self._p = p
        self._stamp = stamp
        self._has_sample = True

    def _activate(self, first_target: list[float]) -> None:
        if self.state == "idle":
            start = list(self._start) if self._start is not None else list(first_target)
            self._set_current(start, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
            self._good = None
        self.state = "tracking"

    def _set_current(self, p: list[float], v: list[float], a: list[float]) -> None:
        inp = self._inp
        inp.current_position = p
        inp.current_velocity = v
        inp.current_acceleration = a

    def _teleop_target(self, now_s: float) -> tuple[list[float], list[float], list[float]]:
        """(reference r(now), target position p*, target velocity v*)."""
        p, v = self._p, self._v
        if not self.feedforward:
            return list(p), list(p), [0.0, 0.0, 0.0]
        age = now_s - self._stamp  # < 0 while catching up through ticks before the sample
        capped = age > self.extrapolate_s  # the input is late: its prediction stops, at rest
        if capped:
            age = self.extrapolate_s
        ahead = max(age + self.horizon_s - self.period_s, 0.0)
        ref = [p[i] + v[i] * age for i in range(3)]
        target = [p[i] + v[i] * ahead for i in range(3)]
        if self.workspace is not None:
            target = self.workspace.clip(target)
        if capped:
            return ref, target, [0.0, 0.0, 0.0]
        return ref, target, self._clamp_velocity(target, v)

    def _trajectory_target(
        self, now_s: float
    ) -> tuple[list[float], list[float], list[float], bool]:
        """(reference r(now), p*, v*, whether p* is the final waypoint)."""
        assert self._traj is not None
        start = self._traj[3]
        ref, _, _ = self._waypoint(now_s - start)
        target, velocity, done = self._waypoint(now_s - start + self.horizon_s - self.period_s)
        return ref, target, self._clamp_velocity(target, velocity), done

    def _waypoint(self, tau: float) -> tuple[list[float], list[float], bool]:
        """Position, velocity of the trajectory at ``tau`` s from its start; past its end?"""
        assert self._traj is not None
        t, x, vel, _ = self._traj
        if tau >= t[-1]:
            return [float(c) for c in x[-1]], [0.0, 0.0, 0.0], True
        if tau <= t[0]:
            return [float(c) for c in x[0]], [0.0, 0.0, 0.0], False
        k = int(np.searchsorted(t, tau, side="right")) - 1
        w = (tau - t[k]) / (t[k + 1] - t[k])
        p = [float(x[k, i] + w * (x[k + 1, i] - x[k, i])) for i in range(3)]
        v = [float(vel[k, i] + w * (vel[k + 1, i] - vel[k, i])) for i in range(3)]
        return p, v, False

    def _clamp_velocity(self, target: list[float], v: list[float]) -> list[float]:
        """``v`` limited to +-max_velocity and to sqrt(2 a d) towards a wall at distance d."""
        vmax = self.limits.max_velocity
        two_a = 2.0 * self.limits.max_acceleration
        ws = self.workspace
        out = list(v)
        for i in range(3):
            c = out[i]
            if c > vmax:
                c = vmax
            elif c < -vmax:
                c = -vmax
            if ws is not None and c != 0.0:
                d = ws.maximum[i] - target[i] if c > 0.0 else target[i] - ws.minimum[i]
                if c * c > two_a * d:  # cannot brake before the wall: slow down
                    c = math.copysign(math.sqrt(two_a * max(d, 0.0)), c)
            out[i] = c
        return out

    def _update(self) -> tuple[str, BaseException | None]:
        """One Ruckig update; (result name, exception raised or None)."""
        try:
            result = self._otg.update(self._inp, self._out)
        except (ruckig.RuckigError, ValueError, RuntimeError) as exc:
            name = ruckig_result_name(exc)
            self.results[name] = self.results.get(name, 0) + 1
            return name, exc
        name = ruckig_result_name(result)
        self.results[name] = self.results.get(name, 0) + 1
        return name, None

    def _position_update(self, target: list[float], velocity: list[float]) -> str:
        inp = self._inp
        inp.control_interface = ControlInterface.Position
        inp.target_position = target
        inp.target_velocity = velocity
        inp.target_acceleration = _ZERO3
        inp.minimum_duration = self.horizon_s if self.horizon_s > 0.0 else None
        return self._update()[0]

    def _track(self, now_s: float) -> SetpointState:
        done = False
        if self._traj is not None:
            ref, target, velocity, done = self._trajectory_target(now_s)
        else:
            ref, target, velocity = self._teleop_target(now_s)
        name = self._position_update(target, velocity)
        if name in ("Working", "Finished"):
            self._good = (target, velocity)
            if done and name == "Finished":
                self._traj = None
                self.state = "holding"
            return self._accept(name, None, ref)
        self._faults.append(("ruckig_error", self._error_detail(name, target, velocity)))
        if self._good is not None and self._position_update(*self._good) in (
            "Working",
            "Finished",
        ):
            return self._accept(name, "ruckig_error", ref)
        self.state = "stopping"
        return self._brake(result=name, fault="ruckig_error")

    def _brake(self, result: str | None, fault: str | None) -> SetpointState:
        """Velocity interface to zero velocity; hold when Ruckig cannot do even that."""
        inp = self._inp
        inp.control_interface = ControlInterface.Velocity
        inp.target_velocity = _ZERO3
        inp.target_acceleration = _ZERO3
        inp.minimum_duration = None
        name, _ = self._update()
        if name not in ("Working", "Finished"):
            self._faults.append(("ruckig_error", f"{self.arm}: braking failed: {name}"))
            return self._hold(result or name, "ruckig_error")
        if name == "Finished":
            self.state = "holding"
        return self._accept(result or name, fault, None)

    def _accept(self, name: str, fault: str | None, target: list[float] | None) -> SetpointState:
        out = self._out
        p = tuple(out.new_position)
        out.pass_to_input(self._inp)
        err = 0.0
        if target is not None:
            err = math.sqrt(sum((target[i] - p[i]) ** 2 for i in range(3)))
        return SetpointState(
            position=p,
            velocity=tuple(out.new_velocity),
            acceleration=tuple(out.new_acceleration),
            state=self.state,
            result=name,
            source=self.source if self.state == "tracking" else "hold",
            target=None if target is None else tuple(target),
            tracking_error=err,
            fault=fault,
        )

    def _hold(self, name: str, fault: str | None) -> SetpointState:
        """The last setpoint's position at rest (also resets Ruckig's current state to it)."""
        last = self.last
        p = list(last.position) if last is not None else list(self._inp.current_position)
        if fault is not None or self.state != "holding":
            self._set_current(p, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        self.state = "holding"
        return SetpointState(
            position=tuple(p),
            velocity=_ZERO3,
            acceleration=_ZERO3,
            state="holding",
            result=name,
            source="hold",
            fault=fault,
        )

    def _error_detail(self, name: str, target: list[float], velocity: list[float]) -> str:
        return (
            f"{self.arm}: Ruckig {name} for target {_fmt(target)} m, {_fmt(velocity)} m/s "
            f"from {_fmt(self._inp.current_position)} m; "
            f"limits v {self.limits.max_velocity}, a {self.limits.max_acceleration}, "
            f"j {self.limits.max_jerk}"
        )


def _floats3(name: str, value: Sequence[float]) -> list[float]:
    try:
        out = [float(c) for c in value]
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected 3 numbers, got {value!r}") from None
    if len(out) != 3:
        raise ValueError(f"{name}: expected 3 numbers, got {len(out)}")
    return out


def _fmt(v: Sequence[float]) -> str:
    return "(" + ", ".join(f"{c:.4f}" for c in v) + ")"


def _check_trajectory(
    t: np.ndarray, x: np.ndarray, start_s: float, workspace: Workspace | None
) -> tuple[str, str] | None:
    if t.ndim != 1 or t.size < 1 or x.shape != (t.size, 3):
        return (
            "invalid_input",
            f"times (N,) and positions (N, 3) expected, got {t.shape}, {x.shape}",
        )
    if not (np.isfinite(t).all() and np.isfinite(x).all() and math.isfinite(start_s)):
        return "invalid_input", "NaN or infinite values"
    if t.size > 1 and (np.diff(t) <= 0).any():
        return "invalid_input", "times must strictly increase"
    if workspace is not None:
        lo, hi = np.asarray(workspace.minimum), np.asarray(workspace.maximum)
        outside = ~((x >= lo) & (x <= hi)).all(axis=1)
        if outside.any():
            i = int(np.argmax(outside))
            return "workspace", f"waypoint {i} {_fmt(x[i])} outside the box {lo}..{hi}"
    return None


# --------------------------------------------------------------------------------------------
# Both arms
# --------------------------------------------------------------------------------------------


class Interpolator:
    """One :class:`ArmInterpolator` per arm, with a common :class:`FaultLimiter`.

    Parameters
    ----------
    arms : sequence of str
        Arm names (e.g. ``("right", "left")``), distinct.
    limits, rate_hz, workspace, stale_after_s, horizon_s, velocity_filter_s, feedforward
    extrapolate_s
        As for :class:`ArmInterpolator`.
    fault_repeat_s : float
        :class:`FaultLimiter` period.
    """

    def __init__(
        self,
        arms: Sequence[str] = ("right", "left"),
        limits: Limits | None = None,
        rate_hz: float = 1000.0,
        workspace: Workspace | None = DEFAULT_WORKSPACE,
        *,
        stale_after_s: float = 0.05,
        horizon_s: float = 0.08,
        velocity_filter_s: float = 0.005,
        feedforward: bool = True,
        fault_repeat_s: float = 1.0,
        extrapolate_s: float | None = None,
    ) -> None:
        arms = tuple(arms)
        if not arms or len(set(arms)) != len(arms):
            raise ValueError(f"arms: expected distinct arm names, got {arms}")
        self.arms: dict[str, ArmInterpolator] = {
            arm: ArmInterpolator(
                limits,
                rate_hz,
                workspace,
                stale_after_s=stale_after_s,
                horizon_s=horizon_s,
                velocity_filter_s=velocity_filter_s,
                feedforward=feedforward,
                arm=arm,
                extrapolate_s=extrapolate_s,
            )
            for arm in arms
        }
        self.limiter = FaultLimiter(fault_repeat_s)
        self.fault_counts: dict[str, int] = {}

    def __getitem__(self, arm: str) -> ArmInterpolator:
        try:
            return self.arms[arm]
        except KeyError:
            raise KeyError(f"arm {arm!r}: expected one of {tuple(self.arms)}") from None

    def set_target(
        self,
        arm: str,
        position: Sequence[float],
        stamp_s: float,
        velocity: Sequence[float] | None = None,
    ) -> TargetStatus:
        """:meth:`ArmInterpolator.set_target` of ``arm``."""
        return self[arm].set_target(position, stamp_s, velocity)

    def set_trajectory(
        self, times: np.ndarray, states: np.ndarray, arms: Sequence[str], start_s: float
    ) -> dict[str, TargetStatus]:
        """Give each arm of ``arms`` its block of 3 columns of ``states`` (N, 3 * len(arms)).

        Arms not in ``arms`` are left as they are. Returns the status per arm.
        """
        states = np.asarray(states, dtype=float)
        arms = tuple(arms)
        if states.ndim != 2 or states.shape[1] != 3 * len(arms):
            raise ValueError(
                f"states: expected shape (N, {3 * len(arms)}) for arms {arms}, got {states.shape}"
            )
        return {
            arm: self[arm].set_trajectory(times, states[:, 3 * j : 3 * j + 3], start_s)
            for j, arm in enumerate(arms)
        }

    def mark_stale(self, arm: str | None = None) -> None:
        """:meth:`ArmInterpolator.mark_stale` of ``arm`` (every arm when None)."""
        for interp in self.arms.values() if arm is None else (self[arm],):
            interp.mark_stale()

    @property
    def busy(self) -> bool:
        """True while any arm follows a trajectory it has not finished."""
        return any(interp.on_trajectory for interp in self.arms.values())

    @property
    def at_rest(self) -> bool:
        """True when no arm is tracking or stopping (each is idle or holding)."""
        return all(interp.state in ("idle", "holding") for interp in self.arms.values())

    def emergency_stop(self, brake: Limits) -> None:
        """Brake every arm to rest now with the (larger) limits ``brake``, jerk-limited.

        Each tracking arm goes to ``stopping`` (Ruckig's velocity interface from its current
        state, so the setpoint does not jump) and then ``holding``. The brake limits stay in
        force until :meth:`release`.
        """
        for interp in self.arms.values():
            interp.set_limits(brake)
            interp.mark_stale()

    def release(self, limits: Limits) -> None:
        """After an emergency stop: the normal ``limits`` again (the arms keep holding)."""
        for interp in self.arms.values():
            interp.set_limits(limits)

    def tick(self, now_s: float, steps: int = 1) -> dict[str, SetpointState | None]:
        """One tick of every arm (see :meth:`ArmInterpolator.tick`): ``{arm: setpoint|None}``."""
        return {arm: interp.tick(now_s, steps) for arm, interp in self.arms.items()}

    def faults(self, now_s: float) -> list[Fault]:
        """Collect the arms' faults; return those due now (rate-limited)."""
        for arm, interp in self.arms.items():
            for code, detail in interp.take_faults():
                self.fault_counts[code] = self.fault_counts.get(code, 0) + 1
                self.limiter.record(arm, code, detail)
        return self.limiter.due(now_s)
