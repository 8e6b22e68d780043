"""Pure core of the master-input emulator: console mapping, schedule, placement, sequencing.

No messaging, no clock: :class:`Sequencer` is a state machine fed with the time and the
slave's measured tips; the node shell (:mod:`sim.master`) publishes what it returns.

Console mapping (motion scaling)
--------------------------------
As on a real console (the dVRK's MTM to PSM teleoperation), the surgeon's hand moves in the
*console frame* and the instrument tip follows a scaled copy of that motion in the *slave
frame* (the world frame of the patient, :mod:`sim.scene`). With the scale ``s`` (slave motion
per unit of hand motion; 1/3 means a 3 cm hand motion moves the tip by 1 cm) and a pair of
anchors, the console origin ``h0`` and the slave origin ``p0`` (the points that correspond),

    p = p0 + s (h - h0)        (:meth:`ConsoleMapping.to_slave`)
    h = h0 + (p - p0) / s      (:meth:`ConsoleMapping.to_console`)

The mapping is applied *in the master node*, before publication: ``MasterPose.position`` on
``{prefix}/master/{arm}/measured_cp`` is always the slave-frame target, so the interpolator and
the recorder never need to know the scale. A real console driver does the same: it reads its
handle ``h`` and publishes ``to_slave(h)``; on clutch release it re-anchors with
:meth:`ConsoleMapping.anchored` (``h0`` = the hand, ``p0`` = the slave tip at that moment) so
the tip does not jump. The emulated surgeon plans in the slave frame (:mod:`sim.tasks`), its
hand is ``to_console`` of that plan, and the node publishes ``to_slave`` of the hand.

Schedule
--------
:func:`demo_schedule` draws the same initial conditions and scripts as
:func:`sim.tasks.generate_demonstrations` for the same ``(task, n_demos, seed, variability)``:
the master plays in real time exactly the demonstrations the offline generator returns.

Placement
---------
Before each demonstration both tips move to the script's start along minimum-jerk segments
(:class:`MinJerk`, zero velocity and acceleration at both ends). :func:`plan_placement` tries,
in order, both arms at once, the right arm then the left, the left then the right, and a
detour through the nominal tips, and keeps the first route whose shafts (capsules, as the
slave checks them) stay at least ``clearance`` apart at every sample; if none does, the route
with the largest clearance.

Sequence (:class:`Sequencer`)
-----------------------------
``wait_slave`` (until the slave's measured tips are known) -> ``delay`` (hold, until
``start_delay_s``; then ``session_start``) -> per demonstration: ``place`` (move to the start)
-> ``settle`` (hold until both measured tips are within ``placement_tolerance`` of the start;
``placement_timeout_s`` -> fault) -> ``demo_start`` -> ``play`` (the script in real time, script
time = ``speed`` x elapsed time) -> ``demo_end`` -> ``pause`` -> next; after the last
``session_end`` and ``done``. A slave in FAULT ends the session with a fault (``demo_abort``
first when a demonstration was running).
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from runtime.control.easein import min_jerk
from sim.instruments import shaft_length
from sim.scene import (
    ARMS,
    DEFAULT_SCENE,
    NOMINAL_LEFT_TIP,
    NOMINAL_RIGHT_TIP,
    Scene,
    segment_distances,
)
from sim.surgeon import TabulatedScript
from sim.tasks import STATE_DIM, DemoScript, Variability, check_task, make_script
from sim.tasks import sample_initial_conditions as _sample_ics

__all__ = [
    "PHASES",
    "ConsoleMapping",
    "DemoPlan",
    "Event",
    "Fault",
    "Measured",
    "MinJerk",
    "Output",
    "PlacementPath",
    "Sequencer",
    "SequencerConfig",
    "demo_schedule",
    "make_variability",
    "path_clearance",
    "plan_placement",
]

PHASES = (
    "wait_slave", "delay", "place", "settle", "play", "pause", "recover", "done", "failed"
)  # fmt: skip
"""Phases of :class:`Sequencer`, in the order of a session (``failed`` ends it early)."""

MIN_JERK_PEAK_SPEED = 1.875
"""Peak speed of a minimum-jerk segment in units of distance / duration (15/8)."""

_SAMPLES_PER_SEGMENT = 101


def _vec3(value: Any, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"{name}: expected 3 numbers, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: NaN or infinite value in {arr.tolist()}")
    return arr


def _positive(value: float, name: str) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
    return value


# --------------------------------------------------------------------------------------------
# Console mapping
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ConsoleMapping:
    """Motion scaling between the console (hand) frame and the slave (patient) frame.

    Parameters
    ----------
    scale : float
        Slave motion per unit of hand motion, ``s`` > 0 (1/3: 3 cm of hand move the tip 1 cm).
    console_origin : array-like of shape (3,)
        Hand position ``h0`` that corresponds to ``slave_origin`` (m, console frame).
    slave_origin : array-like of shape (3,)
        Tip position ``p0`` that corresponds to ``console_origin`` (m, slave frame).
    """

    scale: float = 1.0
    console_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    slave_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "scale", _positive(self.scale, "ConsoleMapping.scale"))
        for name in ("console_origin", "slave_origin"):
            value = _vec3(getattr(self, name), f"ConsoleMapping.{name}")
            object.__setattr__(self, name, tuple(float(x) for x in value))

    @classmethod
    def anchored(cls, scale: float, hand: Any, slave_tip: Any) -> ConsoleMapping:
        """The mapping that puts ``hand`` (3,) on ``slave_tip`` (3,): a clutch release."""
        return cls(scale, tuple(_vec3(hand, "hand")), tuple(_vec3(slave_tip, "slave_tip")))

    def to_slave(self, hand: Any) -> np.ndarray:
        """Slave-frame tip ``p0 + s (h - h0)`` of hand position(s) of shape (3,) or (N, 3)."""
        h = np.asarray(hand, dtype=float)
        return np.asarray(self.slave_origin) + self.scale * (h - np.asarray(self.console_origin))

    def to_console(self, tip: Any) -> np.ndarray:
        """Hand position ``h0 + (p - p0) / s`` of slave-frame tip(s) (3,) or (N, 3)."""
        p = np.asarray(tip, dtype=float)
        return np.asarray(self.console_origin) + (p - np.asarray(self.slave_origin)) / self.scale


# --------------------------------------------------------------------------------------------
# Schedule of demonstrations
# --------------------------------------------------------------------------------------------


def make_variability(knobs: Mapping[str, Any] | None) -> Variability:
    """:class:`sim.tasks.Variability` with the given knobs changed (``{}`` = the defaults).

    Raises
    ------
    ValueError
        An unknown knob (listing the known ones) or a value Variability refuses.
    """
    knobs = dict(knobs or {})
    known = [f.name for f in fields(Variability)]
    unknown = sorted(k for k in knobs if k not in known)
    if unknown:
        raise ValueError(
            f"variability: unknown knob(s) {', '.join(unknown)}; known: {', '.join(known)}"
        )
    if "tremor_band" in knobs and isinstance(knobs["tremor_band"], list):
        knobs["tremor_band"] = tuple(knobs["tremor_band"])
    return Variability(**knobs)


@dataclass(frozen=True, eq=False)
class DemoPlan:
    """One scheduled demonstration.

    Attributes
    ----------
    index : int
        0-based position in the session.
    initial_condition : ndarray of shape (3,)
        Left tip minus right tip at the start (eq. 12), m.
    script : DemoScript
        The emulated surgeon (``duration``, ``sample(t)``, ``right_start``, ``left_start``).
    arms : tuple of str
        Arms whose tips are learned: ``("right",)`` (D = 3) or ``("right", "left")`` (D = 6).
    seed : int
        The session seed the plan was drawn from.
    """

    index: int
    initial_condition: np.ndarray
    script: DemoScript
    arms: tuple[str, ...]
    seed: int

    def facts(self, speed: float = 1.0) -> dict[str, Any]:
        """JSON-able facts of the script (the ``detail`` of ``demo_start``)."""
        s = self.script
        return {
            "duration_s": s.duration,
            "played_s": s.duration / speed,
            "speed": speed,
            "seed": self.seed,
            "arms": list(self.arms),
            "right_start": s.right_start.tolist(),
            "left_start": s.left_start.tolist(),
        }


def demo_schedule(
    task: str, n_demos: int, seed: int, variability: Variability | None = None
) -> list[DemoPlan]:
    """The demonstrations of a session: the ones :func:`sim.tasks.generate_demonstrations`
    generates for the same arguments (same seed streams, same initial conditions and scripts).

    Returns
    -------
    list of DemoPlan, length ``n_demos``
    """
    check_task(task)
    if isinstance(n_demos, bool) or not isinstance(n_demos, int | np.integer) or n_demos < 1:
        raise ValueError(f"n_demos: expected a positive integer, got {n_demos!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"seed: expected an integer, got {seed!r}")
    variability = Variability() if variability is None else variability
    ic_seq, *demo_seqs = np.random.SeedSequence(int(seed)).spawn(int(n_demos) + 1)
    ics = _sample_ics(task, int(n_demos), np.random.default_rng(ic_seq))
    arms = ARMS if STATE_DIM[task] == 6 else ARMS[:1]
    plans = []
    for index, (ic, seq) in enumerate(zip(ics, demo_seqs, strict=True)):
        script_seq, _record_seq = seq.spawn(2)
        script = make_script(task, ic, np.random.default_rng(script_seq), variability)
        plans.append(DemoPlan(index, script.initial_condition, script, tuple(arms), int(seed)))
    return plans


# --------------------------------------------------------------------------------------------
# Placement
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MinJerk:
    """Minimum-jerk segment ``x(t) = a + (b - a) m(t / T)``, ``m(u) = 10u³ - 15u⁴ + 6u⁵``.

    Zero velocity and acceleration at both ends; peak speed ``1.875 |b - a| / T`` at ``T/2``.

    Parameters
    ----------
    start, goal : ndarray of shape (3,)
    duration : float
        ``T`` > 0 (s).
    """

    start: np.ndarray
    goal: np.ndarray
    duration: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _vec3(self.start, "MinJerk.start"))
        object.__setattr__(self, "goal", _vec3(self.goal, "MinJerk.goal"))
        object.__setattr__(self, "duration", _positive(self.duration, "MinJerk.duration"))

    def sample(self, t: float | np.ndarray) -> np.ndarray:
        """Position(s) at time(s) ``t`` (clamped to [0, T]): shape (3,) or (N, 3)."""
        u = min_jerk(np.asarray(t, dtype=float) / self.duration)
        return self.start + np.multiply.outer(u, self.goal - self.start)


@dataclass(frozen=True, eq=False)
class PlacementPath:
    """Both tips moving to a demonstration's start: consecutive segments per arm.

    Attributes
    ----------
    legs : list of (MinJerk, MinJerk)
        Right and left segments of each leg, played one after the other.
    route : str
        ``"direct"``, ``"right_first"``, ``"left_first"`` or ``"via_nominal"``.
    min_clearance : float
        Smallest surface distance between the shafts over the samples (m).
    """

    legs: list[tuple[MinJerk, MinJerk]]
    route: str
    min_clearance: float

    @property
    def duration(self) -> float:
        """Total duration (s)."""
        return float(sum(right.duration for right, _ in self.legs))

    @property
    def goal(self) -> tuple[np.ndarray, np.ndarray]:
        """Right and left tips at the end, (3,) each."""
        right, left = self.legs[-1]
        return right.goal, left.goal

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Right and left tips (3,) at time ``t`` (s, clamped to [0, duration])."""
        for right, left in self.legs:
            if t <= right.duration:
                return right.sample(t), left.sample(t)
            t -= right.duration
        return self.goal


def _segment_duration(distance: float, min_duration: float, max_speed: float) -> float:
    return max(min_duration, MIN_JERK_PEAK_SPEED * distance / max_speed)


def _legs(
    waypoints: Sequence[tuple[np.ndarray, np.ndarray]], min_duration: float, max_speed: float
) -> list[tuple[MinJerk, MinJerk]]:
    legs = []
    for (r0, l0), (r1, l1) in itertools.pairwise(waypoints):
        distance = max(float(np.linalg.norm(r1 - r0)), float(np.linalg.norm(l1 - l0)))
        duration = _segment_duration(distance, min_duration, max_speed)
        legs.append((MinJerk(r0, r1, duration), MinJerk(l0, l1, duration)))
    return legs


def path_clearance(legs: Sequence[tuple[MinJerk, MinJerk]], scene: Scene = DEFAULT_SCENE) -> float:
    """Smallest surface distance between the two shafts along ``legs`` (m), sampled.

    Each shaft is the capsule the slave checks (:func:`sim.instruments.shaft_distance`): radius
    ``scene.shaft_radius``, length ``scene.max_insertion``, ending at the tip and passing
    through the arm's port.
    """
    length, radius = shaft_length(scene), float(scene.shaft_radius)
    u = np.linspace(0.0, 1.0, _SAMPLES_PER_SEGMENT)
    best = math.inf
    for right, left in legs:
        tips = [right.sample(u * right.duration), left.sample(u * left.duration)]
        backs = []
        for arm, tip in zip(ARMS, tips, strict=True):
            axis = tip - scene.port(arm)
            backs.append(tip - axis * (length / np.linalg.norm(axis, axis=1))[:, None])
        gaps = segment_distances(backs[0], tips[0], backs[1], tips[1]) - 2.0 * radius
        best = min(best, float(gaps.min()))
    return best


def plan_placement(
    from_tips: tuple[Any, Any],
    to_tips: tuple[Any, Any],
    *,
    min_duration: float = 1.0,
    max_speed: float = 0.1,
    clearance: float = 0.002,
    scene: Scene = DEFAULT_SCENE,
) -> PlacementPath:
    """A collision-free minimum-jerk motion of both tips from ``from_tips`` to ``to_tips``.

    Parameters
    ----------
    from_tips, to_tips : pair of array-like of shape (3,)
        Right and left tips (m, slave frame).
    min_duration : float
        Shortest duration of a leg (s).
    max_speed : float
        Peak tip speed of a leg (m/s): a leg lasts at least ``1.875 distance / max_speed``.
    clearance : float
        Smallest surface distance (m) between the shafts a route must keep.

    Returns
    -------
    PlacementPath
        The first clear route of: direct, right first, left first, via the nominal tips; or the
        route of largest clearance when none is clear (its ``min_clearance`` tells).
    """
    r0, l0 = (_vec3(v, f"from_tips[{i}]") for i, v in enumerate(from_tips))
    r1, l1 = (_vec3(v, f"to_tips[{i}]") for i, v in enumerate(to_tips))
    _positive(min_duration, "min_duration")
    _positive(max_speed, "max_speed")
    routes = {
        "direct": [(r0, l0), (r1, l1)],
        "right_first": [(r0, l0), (r1, l0), (r1, l1)],
        "left_first": [(r0, l0), (r0, l1), (r1, l1)],
        "via_nominal": [(r0, l0), (NOMINAL_RIGHT_TIP, NOMINAL_LEFT_TIP), (r1, l1)],
    }
    best: PlacementPath | None = None
    for route, waypoints in routes.items():
        legs = _legs(waypoints, min_duration, max_speed)
        path = PlacementPath(legs, route, path_clearance(legs, scene))
        if path.min_clearance >= clearance:
            return path
        if best is None or path.min_clearance > best.min_clearance:
            best = path
    assert best is not None
    return best


# --------------------------------------------------------------------------------------------
# The sequencer
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Measured:
    """The slave as the master last saw it.

    Attributes
    ----------
    right, left : ndarray of shape (3,)
        Measured tips (m).
    fault : bool
        True when either arm reports the operating state FAULT.
    """

    right: np.ndarray
    left: np.ndarray
    fault: bool = False


@dataclass(frozen=True)
class Event:
    """A session event to publish (a :class:`runtime.bus.messages.SessionEvent` without stamps)."""

    event: str
    task: str
    demo_index: int | None = None
    initial_condition: tuple[float, ...] | None = None
    detail: str = ""


@dataclass(frozen=True)
class Fault:
    """Why the session failed: a fault code and what happened."""

    code: str
    detail: str


@dataclass
class Output:
    """What :meth:`Sequencer.update` asks the node to do at this tick.

    Attributes
    ----------
    targets : pair of ndarray of shape (3,), or None
        Right and left tip targets (slave frame) to publish; None before any is known.
    events : list of Event
        Session events to publish, in order.
    phase : str
        Phase after this update (one of :data:`PHASES`).
    done : bool
        The session is over (successfully or not): stop the node.
    fault : Fault or None
        Set once, when the session failed.
    """

    targets: tuple[np.ndarray, np.ndarray] | None
    events: list[Event] = field(default_factory=list)
    phase: str = "wait_slave"
    done: bool = False
    fault: Fault | None = None


@dataclass(frozen=True)
class SequencerConfig:
    """Timing and tolerances of a session (see :class:`sim.master.MasterParams`)."""

    placement_s: float = 1.0
    placement_speed: float = 0.1
    placement_tolerance: float = 0.001
    placement_timeout_s: float = 5.0
    placement_clearance: float = 0.002
    pause_s: float = 1.0
    start_delay_s: float = 0.5
    speed: float = 1.0
    wait_for_slave: bool = True
    fault_retries: int = 2

    def __post_init__(self) -> None:
        for name in ("placement_s", "placement_speed", "placement_tolerance", "speed"):
            _positive(getattr(self, name), f"SequencerConfig.{name}")
        for name in ("placement_timeout_s", "placement_clearance", "pause_s", "start_delay_s"):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"SequencerConfig.{name}: expected >= 0, got {value!r}")
        if isinstance(self.fault_retries, bool) or not isinstance(self.fault_retries, int):
            raise ValueError(
                f"SequencerConfig.fault_retries: expected an int, got {self.fault_retries!r}"
            )
        if self.fault_retries < 0:
            raise ValueError(
                f"SequencerConfig.fault_retries: expected >= 0, got {self.fault_retries}"
            )


class Sequencer:
    """The session state machine: call :meth:`update` at every tick of the master's loop.

    Parameters
    ----------
    task : str
        Task name (carried by every event).
    plans : list of DemoPlan
        The demonstrations, in order (:func:`demo_schedule`).
    config : SequencerConfig
    session_detail : dict, optional
        Extra JSON-able facts for the ``session_start`` detail.
    """

    def __init__(
        self,
        task: str,
        plans: Sequence[DemoPlan],
        config: SequencerConfig | None = None,
        session_detail: Mapping[str, Any] | None = None,
    ) -> None:
        if not plans:
            raise ValueError("Sequencer: no demonstration to play")
        self.task = check_task(task)
        self.plans = list(plans)
        self.config = config or SequencerConfig()
        self.session_detail = dict(session_detail or {})
        self.phase = "wait_slave"
        self.demo = 0
        self.placement: PlacementPath | None = None
        self._targets: tuple[np.ndarray, np.ndarray] | None = None
        self._table: TabulatedScript | None = None  # the playing script, on its 1 ms grid
        self._t_phase = 0.0
        self._session_started = False
        self.retries = 0

    # -------------------------------------------------------------------- public

    @property
    def current(self) -> DemoPlan:
        """The demonstration being placed, played or last played."""
        return self.plans[self.demo]

    def update(self, t: float, measured: Measured | None) -> Output:
        """Advance to time ``t`` (s since the start, non-decreasing) given the slave's state.

        Parameters
        ----------
        t : float
            Seconds since the session started (monotonic clock).
        measured : Measured or None
            The slave's latest measured tips, None when unknown (no slave or stale).
        """
        out = Output(targets=None)
        if self.phase in ("done", "failed"):
            out.targets, out.phase, out.done = self._targets, self.phase, True
            return out
        cfg = self.config
        faulted = cfg.wait_for_slave and measured is not None and measured.fault
        if faulted and self.phase != "recover":
            self._on_slave_fault(t, out)
        else:
            getattr(self, f"_{self.phase}")(t, measured, out)
        out.targets, out.phase = self._targets, self.phase
        out.done = self.phase in ("done", "failed")
        return out

    def abort(self, reason: str) -> list[Event]:
        """Events that close an interrupted session (``demo_abort`` if playing, then
        ``session_end``); the sequencer is ``failed`` afterwards."""
        out = Output(targets=None)
        if self.phase not in ("done", "failed"):
            self._close(out, reason)
            self.phase = "failed"
        return out.events

    # -------------------------------------------------------------------- phases

    def _wait_slave(self, t: float, measured: Measured | None, out: Output) -> None:
        cfg = self.config
        if not cfg.wait_for_slave:
            self._targets = (NOMINAL_RIGHT_TIP.copy(), NOMINAL_LEFT_TIP.copy())
        elif measured is not None:
            self._targets = (np.array(measured.right, float), np.array(measured.left, float))
        elif t > cfg.start_delay_s + cfg.placement_timeout_s:
            self._fail(
                out,
                "stale_input",
                f"no measured state from the slave after {t:.2f} s "
                f"(start_delay_s + placement_timeout_s = "
                f"{cfg.start_delay_s + cfg.placement_timeout_s:.2f} s)",
            )
            return
        if self._targets is not None:
            self._enter("delay", t)
            self._delay(t, measured, out)

    def _delay(self, t: float, measured: Measured | None, out: Output) -> None:
        if t < self.config.start_delay_s:
            return
        detail = {"n_demos": len(self.plans), **self.session_detail}
        out.events.append(Event("session_start", self.task, detail=json.dumps(detail)))
        self._session_started = True
        self._begin_placement(t)

    def _place(self, t: float, measured: Measured | None, out: Output) -> None:
        assert self.placement is not None
        elapsed = t - self._t_phase
        self._targets = self.placement.sample(elapsed)
        if elapsed >= self.placement.duration:
            self._enter("settle", t)
            self._settle(t, measured, out)

    def _settle(self, t: float, measured: Measured | None, out: Output) -> None:
        cfg, plan = self.config, self.current
        start = (plan.script.right_start, plan.script.left_start)
        self._targets = (start[0].copy(), start[1].copy())
        if not cfg.wait_for_slave or (
            measured is not None
            and self._placement_error(measured, start) <= cfg.placement_tolerance
        ):
            facts = plan.facts(cfg.speed)
            out.events.append(
                Event(
                    "demo_start",
                    self.task,
                    plan.index,
                    tuple(float(x) for x in plan.initial_condition),
                    json.dumps(facts),
                )
            )
            self._enter("play", t)
            return
        waited = t - self._t_phase
        if waited > cfg.placement_timeout_s:
            error = (
                "unknown" if measured is None else f"{self._placement_error(measured, start):.4g} m"
            )
            self._fail(
                out,
                "placement_timeout",
                f"demo {plan.index}: the slave's tips are not within "
                f"{cfg.placement_tolerance:g} m of the start after {waited:.2f} s "
                f"(largest error {error})",
            )

    def _play(self, t: float, measured: Measured | None, out: Output) -> None:
        cfg, plan = self.config, self.current
        script_t = (t - self._t_phase) * cfg.speed
        duration = plan.script.duration
        if self._table is None or self._table.script is not plan.script:
            self._table = plan.script.tabulated()  # the playing script's only (memory)
        right, left = self._table.sample(min(script_t, duration))
        self._targets = (right, left)
        if script_t < duration:
            return
        self._table = None
        out.events.append(
            Event(
                "demo_end",
                self.task,
                plan.index,
                tuple(float(x) for x in plan.initial_condition),
                json.dumps({"played_s": t - self._t_phase}),
            )
        )
        if self.demo + 1 >= len(self.plans):
            out.events.append(
                Event("session_end", self.task, detail=json.dumps({"n_demos": len(self.plans)}))
            )
            self.phase = "done"
        else:
            self._enter("pause", t)

    def _pause(self, t: float, measured: Measured | None, out: Output) -> None:
        if t - self._t_phase >= self.config.pause_s:
            self.demo += 1
            self._begin_placement(t)

    def _recover(self, t: float, measured: Measured | None, out: Output) -> None:
        """After a reset: wait for the slave to leave FAULT, then place the same demo again."""
        if measured is not None and not measured.fault:
            self._targets = (np.array(measured.right, float), np.array(measured.left, float))
            if self._session_started:
                self._begin_placement(t)
            else:
                self._enter("wait_slave", t)
        elif t - self._t_phase > self.config.placement_timeout_s:
            self._fail(
                out,
                "slave_fault",
                f"the slave is still in FAULT {t - self._t_phase:.2f} s after a reset",
            )

    # -------------------------------------------------------------------- helpers

    def _on_slave_fault(self, t: float, out: Output) -> None:
        """The slave went to FAULT (watchdog, collision...): abort the demonstration being
        played, reset the slave and play that demonstration again, ``fault_retries`` times
        in a session; then fail."""
        reason = "slave_fault: the slave reports the operating state FAULT"
        if self.retries >= self.config.fault_retries:
            retries = f" (after {self.retries} retr{'y' if self.retries == 1 else 'ies'})"
            self._fail(out, "slave_fault", "the slave reports the operating state FAULT" + retries)
            return
        self.retries += 1
        if self.phase == "play":
            plan = self.current
            ic = tuple(float(x) for x in plan.initial_condition)
            out.events.append(Event("demo_abort", self.task, plan.index, ic, f"{reason}; retrying"))
        out.events.append(Event("reset", self.task, detail=f"master: retry {self.retries}"))
        self._enter("recover", t)

    def _enter(self, phase: str, t: float) -> None:
        self.phase = phase
        self._t_phase = t

    def _begin_placement(self, t: float) -> None:
        assert self._targets is not None
        cfg, plan = self.config, self.current
        self.placement = plan_placement(
            self._targets,
            (plan.script.right_start, plan.script.left_start),
            min_duration=cfg.placement_s,
            max_speed=cfg.placement_speed,
            clearance=cfg.placement_clearance,
        )
        self._enter("place", t)

    @staticmethod
    def _placement_error(measured: Measured, start: tuple[np.ndarray, np.ndarray]) -> float:
        return max(
            float(np.linalg.norm(np.asarray(measured.right) - start[0])),
            float(np.linalg.norm(np.asarray(measured.left) - start[1])),
        )

    def _fail(self, out: Output, code: str, detail: str) -> None:
        self._close(out, f"{code}: {detail}")
        out.fault = Fault(code, detail)
        self.phase = "failed"

    def _close(self, out: Output, reason: str) -> None:
        if self.phase == "play":
            plan = self.current
            ic = tuple(float(x) for x in plan.initial_condition)
            out.events.append(Event("demo_abort", self.task, plan.index, ic, reason))
        if self._session_started:
            out.events.append(Event("session_end", self.task, detail=f"aborted: {reason}"))
