"""Decoded bus messages -> Rerun entities and columns: the pure core of the Rerun bridge.

:class:`RerunCore` takes messages one by one (:meth:`RerunCore.add`, with their key), keeps a
row buffer per entity, decimates the high-rate streams and hands out what to send
(:meth:`RerunCore.take`): :class:`Columns` (one ``send_columns`` call per entity and batch),
:class:`Row` (rare items of variable shape: trajectories, bar charts) and :class:`Static`
(styles and scene geometry, once). It opens no file and no session; the sender is
:func:`runtime.nodes.rerun_sink.send`. The bridge node, ``lfd view`` and ``lfd eval`` share it.

Entity paths follow the key expressions, without the prefix (docs/rerun.md has the table):
``{prefix}/slave/right/measured_cp`` -> ``/slave/right/measured_cp`` (the tip as a point),
``/slave/right/measured_cp/shaft`` (port to tip) and ``.../tracking_error_mm``; Stats of a node
on ``/stats/{node}/...``; events on ``/session/event``, ``/fault/{node}``,
``/{node}/operating_state``.

Time: one timeline, :data:`TIMELINE` (a duration in seconds): the message's ``stamp_ns``
(the publisher's ``CLOCK_MONOTONIC``) minus ``t0_ns``, the first stamp seen unless given.

Shafts need the ports (remote centres of motion). They come from the caller (the node's
parameters, ``lfd view --port``) or are estimated from the measured states: the insertion
``joint_positions[2]`` is the port-to-tip distance, so a few tips far enough apart fix the
port by trilateration (:class:`PortEstimator`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr

from runtime.bus.keys import Keys
from runtime.bus.messages import (
    ARMS,
    FaultEvent,
    MasterPose,
    Message,
    OperatingState,
    PlanReply,
    SessionEvent,
    Setpoint,
    SlaveState,
    Stats,
    TrajectoryMsg,
)

TIMELINE = "time"
"""The one timeline of every recording: seconds since ``t0_ns`` (a duration)."""

HIGH_RATE_KINDS = (MasterPose, Setpoint, SlaveState)
"""Message types whose streams are decimated to ``max_rate_hz``."""

STATS_FIELDS = {
    "lateness_p50_us": "lateness_p50_ns",
    "lateness_p99_us": "lateness_p99_ns",
    "lateness_max_us": "lateness_max_ns",
    "jitter_p99_us": "jitter_p99_ns",
}
"""Loop statistics logged per node (µs, from the ns fields of Stats)."""
STATS_COUNTS = ("overruns", "late_ticks", "skipped")

_LEVELS = {"info": "INFO", "warning": "WARN", "error": "ERROR", "fatal": "CRITICAL"}
_INDEXED = re.compile(r"^(?P<base>[A-Za-z_]+?)[\[._]?(?P<i>\d+)\]?$")

# Colours (RGB) and radii (m) of the tips by stream and arm.
_STYLE = {
    "master": ({"right": (255, 150, 0), "left": (0, 190, 255)}, 0.0025),
    "servo_cp": ({"right": (255, 220, 80), "left": (150, 230, 255)}, 0.0015),
    "setpoint_cp": ({"right": (255, 240, 160), "left": (200, 240, 255)}, 0.0012),
    "measured_cp": ({"right": (220, 30, 30), "left": (40, 70, 230)}, 0.003),
    "plan": ({"right": (40, 190, 70), "left": (170, 70, 210)}, 0.0008),
}
_SHAFT_RADIUS = 0.0025


@dataclass(frozen=True)
class Columns:
    """Rows of one entity for ``send_columns``: ``times`` (N,) s and N rows of components."""

    entity: str
    times: np.ndarray
    columns: Any  # rr.ComponentColumnList

    @property
    def n_rows(self) -> int:
        """Number of rows N."""
        return len(self.times)


@dataclass(frozen=True)
class Row:
    """One row of an archetype at ``time`` (s): rare items of variable shape."""

    entity: str
    time: float
    archetype: Any


@dataclass(frozen=True)
class Static:
    """Static data of an entity (style, scene geometry), sent once."""

    entity: str
    archetype: Any


Item = Columns | Row | Static


@dataclass
class _Buffer:
    kind: str  # points | scalars | text | strips
    times: list[float] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)
    levels: list[str] = field(default_factory=list)


def entity_path(keys: Keys, key: str) -> str:
    """The entity path of a concrete key: ``/`` + the key without the prefix, each chunk
    escaped for Rerun (a key outside the prefix keeps all its chunks)."""
    rel = keys.relative(key)
    parts = (rel if rel is not None else key).split("/")
    return "/" + "/".join(rr.escape_entity_path_part(p) for p in parts if p)


class PortEstimator:
    """The port of one instrument from measured tips and insertions (trilateration).

    Every tip lies at distance ``d`` (the insertion) from the port ``p``:
    ``|t_i - p|^2 = d_i^2``. Subtracting the first equation gives a linear system in ``p``,
    solved by least squares once the tips span three dimensions well enough.

    Parameters
    ----------
    min_spread : float
        Smallest distance (m) between a new sample and the last one kept.
    min_samples : int
        Samples needed before solving.
    max_rms : float
        Largest RMS of ``|t_i - p| - d_i`` (m) for the estimate to be accepted.
    """

    def __init__(self, min_spread: float = 0.002, min_samples: int = 12, max_rms: float = 1e-4):
        self.min_spread = min_spread
        self.min_samples = min_samples
        self.max_rms = max_rms
        self._tips: list[np.ndarray] = []
        self._d: list[float] = []
        self.port: np.ndarray | None = None

    def add(self, tip: Sequence[float], insertion: float) -> np.ndarray | None:
        """Add one sample; return the port (3,) once it is known (then it stays fixed)."""
        if self.port is not None:
            return self.port
        t = np.asarray(tip, dtype=float)
        if self._tips and float(np.linalg.norm(t - self._tips[-1])) < self.min_spread:
            return None
        self._tips.append(t)
        self._d.append(float(insertion))
        if len(self._tips) >= self.min_samples and len(self._tips) % 4 == 0:
            self.port = self._solve()
        return self.port

    def _solve(self) -> np.ndarray | None:
        tips, d = np.array(self._tips), np.array(self._d)
        a = 2.0 * (tips[1:] - tips[0])
        b = (tips[1:] ** 2).sum(1) - (tips[0] ** 2).sum() - (d[1:] ** 2 - d[0] ** 2)
        sv = np.linalg.svd(a, compute_uv=False)
        if sv[-1] < 1e-3 * sv[0]:
            return None  # the tips are (nearly) coplanar: not enough spread yet
        p = np.linalg.lstsq(a, b, rcond=None)[0]
        rms = float(np.sqrt(np.mean((np.linalg.norm(tips - p, axis=1) - d) ** 2)))
        return p if rms <= self.max_rms else None


class RerunCore:
    """Turn decoded messages into Rerun items (see the module docstring).

    Parameters
    ----------
    prefix : str
        Key prefix of the messages (stripped from the entity paths).
    max_rate_hz : float
        Highest rate kept per high-rate stream (master poses, setpoints, measured states),
        by message stamp; 0 keeps every message.
    ports : mapping arm -> (3,) or None
        Known ports (m); arms without one are estimated from the measured states.
    t0_ns : int or None
        Origin of :data:`TIMELINE` (monotonic ns); default the first stamp seen.
    """

    def __init__(
        self,
        prefix: str = "lfd",
        *,
        max_rate_hz: float = 50.0,
        ports: Mapping[str, Sequence[float]] | None = None,
        t0_ns: int | None = None,
    ) -> None:
        if not (max_rate_hz >= 0 and math.isfinite(max_rate_hz)):
            raise ValueError(f"max_rate_hz: expected a finite rate >= 0, got {max_rate_hz!r}")
        self.keys = Keys(prefix)
        self.min_period_ns = round(1e9 / max_rate_hz) if max_rate_hz > 0 else 0
        self.t0_ns = t0_ns
        self.ports: dict[str, np.ndarray] = {}
        self._estimators = {arm: PortEstimator() for arm in ARMS}
        self._buffers: dict[str, _Buffer] = {}
        self._rows: list[Row] = []
        self._statics: list[Static] = []
        self._styled: set[str] = set()
        self._last_kept: dict[str, int] = {}
        self._paths: dict[str, str] = {}
        self.counts = {"added": 0, "decimated": 0, "ignored": 0, "rows": 0}
        for arm, port in (ports or {}).items():
            self.set_port(arm, port)

    # ----------------------------------------------------------------- input

    def time_of(self, stamp_ns: int) -> float:
        """Seconds on :data:`TIMELINE` of a monotonic stamp (sets ``t0_ns`` on first use)."""
        if self.t0_ns is None:
            self.t0_ns = stamp_ns
        return (stamp_ns - self.t0_ns) / 1e9

    def set_port(self, arm: str, port: Sequence[float]) -> None:
        """Fix the port of ``arm`` (3 floats, m) and log it as scene geometry."""
        if arm not in ARMS:
            raise ValueError(f"port: unknown arm {arm!r}; expected one of {ARMS}")
        p = np.asarray(port, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ValueError(f"{arm} port: expected 3 finite numbers, got {list(port)!r}")
        self.ports[arm] = p
        colour = _STYLE["measured_cp"][0][arm]
        self._statics.append(
            Static(
                f"/scene/ports/{arm}",
                rr.Points3D([p], radii=[0.004], colors=[colour], labels=[f"{arm} port"]),
            )
        )

    def add(self, key: str, msg: Message, stamp_ns: int | None = None) -> bool:
        """Buffer what ``msg`` (received on ``key``) shows; False when decimated or ignored.

        ``stamp_ns`` overrides the message's own ``stamp_ns`` as its time.
        """
        ns = msg.stamp_ns if stamp_ns is None else stamp_ns
        if isinstance(msg, HIGH_RATE_KINDS):
            last = self._last_kept.get(key)
            if last is not None and 0 <= ns - last < self.min_period_ns:
                self.counts["decimated"] += 1
                return False
            self._last_kept[key] = ns
        t = self.time_of(ns)
        path = self._paths.get(key) or self._paths.setdefault(key, entity_path(self.keys, key))
        handler = _HANDLERS.get(type(msg))
        if handler is None:
            self.counts["ignored"] += 1
            return False
        handler(self, path, t, msg)
        self.counts["added"] += 1
        return True

    # ----------------------------------------------------------------- output

    def pending_rows(self) -> int:
        """Rows buffered and not yet taken."""
        return sum(len(b.times) for b in self._buffers.values()) + len(self._rows)

    def take(self) -> list[Item]:
        """Everything buffered since the last call: statics first, then rows and columns."""
        items: list[Item] = [*self._statics, *self._rows]
        self._statics, self._rows = [], []
        for path, buf in self._buffers.items():
            if buf.times:
                items.append(Columns(path, np.array(buf.times), _columns(buf)))
                buf.times, buf.values, buf.levels = [], [], []
        self.counts["rows"] += sum(i.n_rows if isinstance(i, Columns) else 1 for i in items)
        return items

    # ----------------------------------------------------------------- helpers

    def _buffer(self, path: str, kind: str) -> _Buffer:
        buf = self._buffers.get(path)
        if buf is None:
            buf = self._buffers[path] = _Buffer(kind)
        return buf

    def _style_once(self, path: str, archetype: Any) -> None:
        if path not in self._styled:
            self._styled.add(path)
            self._statics.append(Static(path, archetype))

    def point(self, path: str, t: float, stream: str, arm: str, position: Any) -> None:
        """Buffer one tip position of ``arm`` at ``path``, styled as ``stream``."""
        colours, radius = _STYLE[stream]
        self._style_once(path, rr.Points3D.from_fields(radii=[radius], colors=[colours[arm]]))
        buf = self._buffer(path, "points")
        buf.times.append(t)
        buf.values.append(position)

    def scalar(self, path: str, t: float, value: float) -> None:
        """Buffer one scalar row at ``path``."""
        buf = self._buffer(path, "scalars")
        buf.times.append(t)
        buf.values.append(float(value))

    def text(self, path: str, t: float, text: str, level: str = "INFO") -> None:
        """Buffer one text-log row at ``path``."""
        buf = self._buffer(path, "text")
        buf.times.append(t)
        buf.values.append(text)
        buf.levels.append(level)

    def strips(self, path: str, t: float, arms: Sequence[str], states: np.ndarray) -> None:
        """One row per arm: the path of each arm's tip, ``states`` (N, 3 len(arms)), as a strip."""
        for i, arm in enumerate(arms):
            colours, radius = _STYLE["plan"]
            strip = np.asarray(states[:, 3 * i : 3 * i + 3], dtype=np.float32)
            self._rows.append(
                Row(f"{path}/{arm}", t, rr.LineStrips3D([strip], radii=radius, colors=colours[arm]))
            )

    def diagnostics(self, path: str, t: float, values: Mapping[str, float]) -> None:
        """Scalars as time series; indexed names (``weights[3]``, ``weight_3``) as bar charts."""
        groups: dict[str, dict[int, float]] = {}
        for name, value in values.items():
            m = _INDEXED.match(name)
            if m:
                groups.setdefault(m["base"], {})[int(m["i"])] = float(value)
            else:
                self.scalar(f"{path}/{rr.escape_entity_path_part(name)}", t, value)
        for base, by_index in groups.items():
            bars = np.zeros(max(by_index) + 1)
            for i, v in by_index.items():
                bars[i] = v
            self.bars(f"{path}/{rr.escape_entity_path_part(base)}", t, bars)

    def bars(self, path: str, t: float, values: np.ndarray) -> None:
        """One bar-chart row (e.g. the kernel weight of each demonstration)."""
        self._rows.append(Row(path, t, rr.BarChart(np.asarray(values, dtype=float))))


def planner_items(planner: Any, path: str = "/model") -> list[Item]:
    """Static items of a fitted planner's internals, when it has them (duck-typed):

    - ``reference_`` (N, >= D): the reference trajectory, one strip per arm at
      ``{path}/reference/{arm}`` (its first D columns are tip positions);
    - ``normalised_`` (M, N, D): the time-normalised demonstrations, at
      ``{path}/demonstrations/{m}/{arm}``.

    D = 3 per arm, right then left (eq. 14). A planner without them gives nothing.
    """
    items: list[Item] = []
    normalised = getattr(planner, "normalised_", None)
    reference = getattr(planner, "reference_", None)
    dims = None
    if normalised is not None and np.ndim(normalised) == 3:
        dims = int(np.shape(normalised)[2])
    elif reference is not None and np.ndim(reference) == 2:
        dims = int(np.shape(reference)[1])
    if dims is None or dims % 3 or dims // 3 > len(ARMS):
        return items
    arms = ARMS[: dims // 3]
    if reference is not None and np.ndim(reference) == 2 and np.shape(reference)[1] >= dims:
        items += static_strips(f"{path}/reference", np.asarray(reference)[:, :dims], arms, 0.0012)
    if normalised is not None:
        for m, demo in enumerate(np.asarray(normalised)):
            items += static_strips(f"{path}/demonstrations/{m}", demo, arms, 0.0004)
    return items


def static_strips(
    path: str,
    states: np.ndarray,
    arms: Sequence[str],
    radius: float,
    colours: Mapping[str, tuple[int, int, int]] | None = None,
) -> list[Item]:
    """Static line strips, one per arm at ``{path}/{arm}``, of ``states`` (N, 3 len(arms))."""
    colours = colours or _STYLE["plan"][0]
    return [
        Static(
            f"{path}/{arm}",
            rr.LineStrips3D(
                [np.asarray(states[:, 3 * i : 3 * i + 3], dtype=np.float32)],
                radii=radius,
                colors=colours[arm],
            ),
        )
        for i, arm in enumerate(arms)
    ]


def _columns(buf: _Buffer) -> Any:
    if buf.kind == "points":
        return rr.Points3D.columns(positions=np.asarray(buf.values, dtype=np.float32))
    if buf.kind == "scalars":
        return rr.Scalars.columns(scalars=np.asarray(buf.values, dtype=np.float64))
    if buf.kind == "strips":
        return rr.LineStrips3D.columns(strips=np.asarray(buf.values, dtype=np.float32))
    return rr.TextLog.columns(text=buf.values, level=buf.levels)


# --------------------------------------------------------------------------------------------
# One handler per message type: (core, entity path, time, message)
# --------------------------------------------------------------------------------------------


def _on_master(core: RerunCore, path: str, t: float, msg: MasterPose) -> None:
    core.point(path, t, "master", msg.arm, msg.position)


def _on_setpoint(core: RerunCore, path: str, t: float, msg: Setpoint) -> None:
    stream = "setpoint_cp" if path.endswith("/setpoint_cp") else "servo_cp"
    core.point(path, t, stream, msg.arm, msg.position)


def _on_slave(core: RerunCore, path: str, t: float, msg: SlaveState) -> None:
    core.point(path, t, "measured_cp", msg.arm, msg.position)
    error = math.dist(msg.position, msg.setpoint_position)
    core.scalar(f"{path}/tracking_error_mm", t, 1e3 * error)
    port = core.ports.get(msg.arm)
    if port is None:
        port = core._estimators[msg.arm].add(msg.position, msg.joint_positions[2])
        if port is None:
            return
        core.set_port(msg.arm, port)
    colour = _STYLE["measured_cp"][0][msg.arm]
    shaft = f"{path}/shaft"
    core._style_once(shaft, rr.LineStrips3D.from_fields(radii=[_SHAFT_RADIUS], colors=[colour]))
    buf = core._buffer(shaft, "strips")
    buf.times.append(t)
    buf.values.append((tuple(port), msg.position))


def _on_trajectory(core: RerunCore, path: str, t: float, msg: TrajectoryMsg) -> None:
    core.strips(path, t, msg.arms, msg.states)
    core.diagnostics(f"{path}/diagnostics", t, msg.diagnostics)


_PLAN_SCALARS = ("plan_ms", "n_in_kernel", "nearest_distance", "coverage_radius")


def _on_plan(core: RerunCore, path: str, t: float, msg: PlanReply) -> None:
    traj = msg.trajectory
    if not msg.ok or traj is None:
        code = f" ({msg.code})" if getattr(msg, "code", "") else ""
        core.text(f"{path}/log", t, f"plan {msg.request_id} failed{code}: {msg.error}", "ERROR")
        return
    planner = getattr(msg, "planner", "") or traj.planner or "?"
    task = getattr(msg, "task", "")
    core.text(
        f"{path}/log",
        t,
        f"plan {msg.request_id} by {planner}{' for ' + task if task else ''}: {traj.n_steps} "
        f"steps, {traj.times[-1]:.2f} s, arms {', '.join(traj.arms)}",
    )
    core.strips(path, t, traj.arms, traj.states)
    core.diagnostics(f"{path}/diagnostics", t, traj.diagnostics)
    for name in _PLAN_SCALARS:  # the reply's own fields (planner node, issue 9), when set
        value = getattr(msg, name, None)
        if value is not None and not (name == "plan_ms" and value == 0.0):
            core.scalar(f"{path}/{name}", t, value)
    weights = getattr(msg, "weights", ())
    if len(weights):
        core.bars(f"{path}/weights", t, np.asarray(weights, dtype=float))


def _on_stats(core: RerunCore, path: str, t: float, msg: Stats) -> None:
    if msg.rate_hz > 0:
        for name, source in STATS_FIELDS.items():
            core.scalar(f"{path}/{name}", t, getattr(msg, source) / 1e3)
        for name in STATS_COUNTS:
            core.scalar(f"{path}/{name}", t, getattr(msg, name))
    for name, value in msg.gauges.items():
        core.scalar(f"{path}/gauges/{rr.escape_entity_path_part(name)}", t, value)
    for name, value in msg.counters.items():
        core.scalar(f"{path}/counters/{rr.escape_entity_path_part(name)}", t, value)


def _on_fault(core: RerunCore, path: str, t: float, msg: FaultEvent) -> None:
    arm = f" ({msg.arm})" if msg.arm else ""
    text = f"{msg.code}{arm} from {msg.node}: {msg.detail}".rstrip(": ")
    core.text(path, t, text, _LEVELS.get(msg.severity, "ERROR"))


def _on_event(core: RerunCore, path: str, t: float, msg: SessionEvent) -> None:
    parts = [msg.event]
    if msg.task:
        parts.append(f"task={msg.task}")
    if msg.demo_index is not None:
        parts.append(f"demo={msg.demo_index}")
    if msg.initial_condition is not None:
        parts.append("ic=[" + ", ".join(f"{x:.4f}" for x in msg.initial_condition) + "]")
    if msg.detail:
        parts.append(msg.detail)
    core.text(path, t, " ".join(parts))


def _on_state(core: RerunCore, path: str, t: float, msg: OperatingState) -> None:
    busy = " busy" if msg.is_busy else ""
    level = "WARN" if msg.state == "FAULT" else "INFO"
    core.text(path, t, f"{msg.node}: {msg.state}{busy} {msg.detail}".strip(), level)


_HANDLERS: dict[type, Any] = {
    MasterPose: _on_master,
    Setpoint: _on_setpoint,
    SlaveState: _on_slave,
    TrajectoryMsg: _on_trajectory,
    PlanReply: _on_plan,
    Stats: _on_stats,
    FaultEvent: _on_fault,
    SessionEvent: _on_event,
    OperatingState: _on_state,
}
"""Heartbeats (and any other type) are not shown: Stats carries the same and more."""
