"""End-to-end latency of the teleoperation chain: master pose -> interpolator -> slave.

The benchmark opens the rendezvous session (loopback, multicast off), starts an interpolator
node (``mode = "teleop"``, 1 kHz, defaults) and a slave node (1 kHz, ``publish_every = 1``,
``watchdog_s`` 0.5 s so that a stall of a shared machine does not end the run) as
``python -m runtime.bus.node_main`` processes, exactly as the launcher does, and plays the
master itself: a :class:`~runtime.bus.messages.MasterPose` per arm at 200 Hz, each stamped at
publication (``stamp_ns`` = ``time.monotonic_ns()``, one clock for every process of the host).

The right master steps by ``--step-mm`` every ``--cycle-ms`` (back and forth along x; the
left one holds), so the chain is at rest before each step. The Setpoint does not carry the
target it came from and Ruckig smooths the step, so a step is followed by the *onset* of
motion: the first message whose position differs from the one at rest. The benchmark
subscribes to ``slave/right/servo_cp`` (the interpolator's Setpoints) and
``slave/right/measured_cp`` (the slave's SlaveStates) and measures, from the publishers'
stamps (the benchmark's own delivery delays do not count):

- ``pose_to_setpoint``: step pose's stamp -> stamp of the first Setpoint that moved. Includes
  the hop to the interpolator, the wait for its next tick (0-1 ms), the tick (Ruckig, encode)
  and the put.
- ``setpoint_to_applied``: for every Setpoint that moved, its stamp -> stamp of the first
  SlaveState whose ``setpoint_position`` equals its position exactly (the slave applied it in
  that step). Includes the hop, the wait for the slave's next step (0-1 ms), the step
  (command, physics, read back) and the put. Setpoints the slave never applied (a newer one
  arrived in the same step: ring of one; or dropped) are counted as ``superseded``.
- ``pose_to_applied``: step pose's stamp -> stamp of the first SlaveState whose
  ``setpoint_position`` moved: the whole chain, measured directly (not the sum).

A step counts only if the chain was at rest before it (the last 20 Setpoints and SlaveStates
before the step identical) and no sample is missing around the onset (consecutive ``seq``),
so a sample lost on the benchmark's own link cannot shift an onset.

Also reported, per node: the loop statistics of its last :class:`~runtime.bus.messages.Stats`
(lateness percentiles since the node started; ticks, overruns, late ticks during the run), its
loop thread's CPU per tick outside the busy-wait (``(cpu_fraction - spin_fraction) / rate``:
the nodes publish no step or tick time gauge, so this is the closest estimate of the slave's
step and the interpolator's tick, an upper bound: wake-ups included), and the CPU use of each
process (all threads, from ``/proc/<pid>/stat``) over the measurement, as well as the
benchmark's own.

Each node's tick duration (``tick_p50``/``tick_p99``/``tick_max`` of its Stats), the ticks
started by fresh input (``trig``) and the states its publisher thread replaced before sending
them (``pub_ovw``) are in the node table. The report keeps every latency sample
(``samples_us``) for ``tools/plot_bench.py --compare``.

Options for a loaded machine: ``--rt-priority N`` switches every thread of both nodes and of
the benchmark to ``SCHED_FIFO`` at N once they are up (refused without the privilege: the
report says so); ``--hog`` measures twice, idle and then with a CPU hog process pinned to one
core (a busy loop), and reports both (``hog`` in the JSON). ``--param NODE.KEY=VALUE`` (JSON
value; NODE ``slave`` or ``interp``) sets a node parameter, e.g. ``slave.step_on_setpoint=false``
to compare with the clock-only slave in the same run.

Usage::

    .venv/bin/python tools/bench_teleop.py --seconds 20 --json out/bench_teleop.json
    .venv/bin/python tools/bench_teleop.py --seconds 60 --hog --json out/bench_teleop.json
"""

from __future__ import annotations

import argparse
import bisect
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from bench_roundtrip import NodeProc, free_port, wait_alive
from benchlib import Column, Report, add_json_argument, machine_info, named_rows

from runtime.bus.keys import Keys
from runtime.bus.messages import (
    ARMS,
    FaultEvent,
    MasterPose,
    MessageError,
    Setpoint,
    SlaveState,
    Stats,
    decode,
    encode,
)
from runtime.bus.zenoh_config import ZenohSection
from runtime.control.loop import FixedRateLoop
from sim.scene import NOMINAL_LEFT_TIP, NOMINAL_RIGHT_TIP

MASTER_RATE_HZ = 200.0
REST_SAMPLES = 20
"""Identical Setpoints / SlaveStates before a step for the chain to count as at rest."""
WARMUP_S = 1.0
"""Master poses at rest before the first step (the interpolator starts from the slave)."""
STAGES = ("pose_to_setpoint", "setpoint_to_applied", "pose_to_applied")
NODES = ("interp", "slave")
LATENCY_KEYS = ("n", "p50_us", "p90_us", "p99_us", "max_us", "mean_us")


# --------------------------------------------------------------------------------------------
# What the benchmark's session records
# --------------------------------------------------------------------------------------------


@dataclass
class Recorder:
    """Callbacks of the benchmark's subscriptions: append, never block.

    ``setpoints``: ``(seq, stamp_ns, position)`` of the right arm's Setpoints; ``states``:
    ``(seq, stamp_ns, setpoint_position)`` of the right arm's SlaveStates; ``stats``: node ->
    every Stats received; ``faults``: every FaultEvent.
    """

    setpoints: list[tuple[int, int, tuple[float, ...]]] = field(default_factory=list)
    states: list[tuple[int, int, tuple[float, ...]]] = field(default_factory=list)
    stats: dict[str, list[Stats]] = field(default_factory=lambda: {n: [] for n in NODES})
    faults: list[FaultEvent] = field(default_factory=list)
    bad: int = 0

    def on_setpoint(self, sample: zenoh.Sample) -> None:
        msg = self._decode(sample, Setpoint)
        if msg is not None:
            self.setpoints.append((msg.seq, msg.stamp_ns, msg.position))

    def on_state(self, sample: zenoh.Sample) -> None:
        msg = self._decode(sample, SlaveState)
        if msg is not None:
            self.states.append((msg.seq, msg.stamp_ns, msg.setpoint_position))

    def on_stats(self, sample: zenoh.Sample) -> None:
        msg = self._decode(sample, Stats)
        if msg is not None and msg.node in self.stats:
            self.stats[msg.node].append(msg)

    def on_fault(self, sample: zenoh.Sample) -> None:
        msg = self._decode(sample, FaultEvent)
        if msg is not None:
            self.faults.append(msg)

    def _decode(self, sample: zenoh.Sample, kind: type) -> Any:
        try:
            return decode(sample.payload.to_bytes(), kind)
        except MessageError:
            self.bad += 1
            return None


# --------------------------------------------------------------------------------------------
# Analysis (pure)
# --------------------------------------------------------------------------------------------


def latency_summary(samples_ns: list[int] | np.ndarray) -> dict[str, Any]:
    """``n`` and p50/p90/p99/max/mean in microseconds (None when there is no sample)."""
    us = np.asarray(samples_ns, dtype=float) / 1e3
    if us.size == 0:
        return {"n": 0, **{k: None for k in LATENCY_KEYS[1:]}}
    q = np.percentile(us, [50, 90, 99])
    return {
        "n": int(us.size),
        "p50_us": round(float(q[0]), 1),
        "p90_us": round(float(q[1]), 1),
        "p99_us": round(float(q[2]), 1),
        "max_us": round(float(us.max()), 1),
        "mean_us": round(float(us.mean()), 1),
    }


def onset_after(
    stream: list[tuple[int, int, tuple[float, ...]]], step_ns: int
) -> tuple[int | None, str]:
    """Stamp (ns) of the first message after ``step_ns`` whose position left the rest.

    ``stream`` is ``(seq, stamp_ns, position)`` sorted by stamp. Returns ``(stamp, "ok")``, or
    ``(None, reason)``: ``"not_at_rest"`` (the last REST_SAMPLES before the step differ),
    ``"gap"`` (a seq missing just before the onset), ``"no_onset"``.
    """
    stamps = np.fromiter((s[1] for s in stream), dtype=np.int64, count=len(stream))
    i = int(np.searchsorted(stamps, step_ns, side="right"))
    if i < REST_SAMPLES:
        return None, "not_at_rest"
    rest = stream[i - 1][2]
    if any(stream[j][2] != rest for j in range(i - REST_SAMPLES, i)):
        return None, "not_at_rest"
    for j in range(i, len(stream)):
        if stream[j][2] != rest:
            if stream[j][0] != stream[j - 1][0] + 1:
                return None, "gap"
            return stream[j][1], "ok"
    return None, "no_onset"


def applied_latencies(
    setpoints: list[tuple[int, int, tuple[float, ...]]],
    states: list[tuple[int, int, tuple[float, ...]]],
    t_from_ns: int,
    t_to_ns: int,
    max_ns: int,
) -> tuple[list[int], int]:
    """Setpoint stamp -> first SlaveState applying exactly its position, for moving Setpoints.

    Only Setpoints stamped in ``[t_from_ns, t_to_ns]`` whose position differs from the
    previous Setpoint's count. The same positions come back every other step (Ruckig is
    deterministic), so the match is the first state stamped after the Setpoint, within
    ``max_ns``. Returns the latencies (ns) and the number of Setpoints never applied.
    """
    applied_at: dict[tuple[float, ...], list[int]] = {}
    for _seq, stamp, position in states:  # sorted by stamp
        applied_at.setdefault(position, []).append(stamp)
    latencies, superseded = [], 0
    for prev, cur in pairwise(setpoints):
        _seq, stamp, position = cur
        if not t_from_ns <= stamp <= t_to_ns or position == prev[2]:
            continue
        stamps = applied_at.get(position, [])
        i = bisect.bisect_left(stamps, stamp)
        if i < len(stamps) and stamps[i] - stamp <= max_ns:
            latencies.append(stamps[i] - stamp)
        else:
            superseded += 1
    return latencies, superseded


def node_row(stats: list[Stats], t_from_ns: int, cpu: float | None) -> dict[str, Any]:
    """Loop statistics of one node from its Stats (last one; ticks etc. over the window)."""
    if not stats:
        return {"stats": False, "process_cpu": cpu}
    last = stats[-1]
    tick = {q: getattr(last, f"tick_{q}_ns", 0) for q in ("p50", "p99", "max")}  # older Stats
    before = [s for s in stats if s.stamp_ns <= t_from_ns]
    first = before[-1] if before else stats[0]
    g = last.gauges
    cpu_f, spin_f = g.get("cpu_fraction", 0.0), g.get("spin_fraction", 0.0)
    period_us = 1e6 / last.rate_hz if last.rate_hz else 0.0
    c0, c1 = first.counters, last.counters

    def delta(prefix: str) -> int:  # a counter (summed over keys) during the run
        return sum(n - c0.get(k, 0) for k, n in c1.items() if k.startswith(prefix))

    return {
        "stats": True,
        "rate_hz": last.rate_hz,
        "ticks": last.ticks - first.ticks,
        "overruns": last.overruns - first.overruns,
        "skipped": last.skipped - first.skipped,
        "late_ticks": last.late_ticks - first.late_ticks,
        "lateness_p50_us": round(last.lateness_p50_ns / 1e3, 1),
        "lateness_p99_us": round(last.lateness_p99_ns / 1e3, 1),
        "lateness_max_us": round(last.lateness_max_ns / 1e3, 1),
        "jitter_p99_us": round(last.jitter_p99_ns / 1e3, 1),
        "tick_p50_us": round(tick["p50"] / 1e3, 1),
        "tick_p99_us": round(tick["p99"] / 1e3, 1),
        "tick_max_us": round(tick["max"] / 1e3, 1),
        "triggered": delta("loop.triggered"),
        "inputs_dropped": delta("dropped["),
        "publish_overwritten": delta("publish_overwritten["),
        "overrun_fraction": round(
            (last.overruns - first.overruns) / max(1, last.ticks - first.ticks), 5
        ),
        "loop_cpu_fraction": round(cpu_f, 4),
        "loop_spin_fraction": round(spin_f, 4),
        "loop_work_us_per_tick": round(max(cpu_f - spin_f, 0.0) * period_us, 1),
        "process_cpu": cpu,
        "gauges": {k: v for k, v in g.items() if k not in ("cpu_fraction", "spin_fraction")},
    }


# --------------------------------------------------------------------------------------------
# CPU use from /proc
# --------------------------------------------------------------------------------------------

_TICKS_PER_S = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def process_cpu_s(pid: int) -> float | None:
    """User + system CPU time (s) of process ``pid``, all threads; None if unreadable."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()  # after "pid (comm) "; fields from state on
    return (int(fields[11]) + int(fields[12])) / _TICKS_PER_S  # utime, stime (14th, 15th)


def cpu_fractions(
    before: dict[str, float | None], after: dict[str, float | None], wall_s: float
) -> dict[str, float | None]:
    """CPU time used over ``wall_s`` as a fraction of one core, per process name."""
    out: dict[str, float | None] = {}
    for name, t0 in before.items():
        t1 = after.get(name)
        out[name] = None if t0 is None or t1 is None else round((t1 - t0) / wall_s, 3)
    return out


# --------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Options:
    """How the chain runs: both loops' ``spin_us`` (None: the default), SCHED_FIFO priority
    of every thread (None: normal), node parameters (``{"slave": {...}, "interp": {...}}``)."""

    spin_us: float | None = None
    rt_priority: int | None = None
    params: dict[str, dict[str, Any]] = field(default_factory=dict)


def node_specs(
    prefix: str, endpoint: str, tmp: Path, options: Options | None = None
) -> list[dict[str, Any]]:
    """The spec files of the interpolator and the slave (as the launcher writes them)."""
    options = options or Options()
    spin_us = options.spin_us
    common = {
        "prefix": prefix,
        "zenoh": ZenohSection(connect=[endpoint]).to_dict(),
        "output_dir": str(tmp),
        "log_level": "WARNING",
        "heartbeat_hz": 2.0,
    }
    loop = {} if spin_us is None else {"spin_us": spin_us}
    extra = options.params
    return [
        {"name": "slave", "kind": "slave",
         "params": {"rate_hz": 1000.0, "publish_every": 1, "watchdog_s": 0.5, **loop,
                    **extra.get("slave", {})}, **common},
        {"name": "interp", "kind": "interpolator",
         "params": {"mode": "teleop", "rate_hz": 1000.0, **loop, **extra.get("interp", {})},
         **common},
    ]  # fmt: skip


class Master:
    """The benchmark's master: both arms at 200 Hz; the right one steps along x."""

    def __init__(self, session: zenoh.Session, keys: Keys, step_m: float, cycle_s: float):
        self._pubs = {
            arm: session.declare_publisher(keys.master_measured_cp(arm), express=True)
            for arm in ARMS
        }
        self.rest = {"right": np.asarray(NOMINAL_RIGHT_TIP), "left": np.asarray(NOMINAL_LEFT_TIP)}
        self.step = np.array([step_m, 0.0, 0.0])
        self.cycle_s = cycle_s
        self.steps_ns: list[int] = []
        self._seq = 0

    def run(self, warmup_s: float, seconds: float, on_start: Callable[[], None]) -> float:
        """Hold for ``warmup_s``, call ``on_start``, then step every ``cycle_s`` for
        ``seconds``; return the wall time of the stepping part (s)."""
        loop = FixedRateLoop(MASTER_RATE_HZ, spin_us=0, name="master")  # no spin: GIL free
        t0 = time.monotonic()
        last_phase = 0
        while True:
            loop.wait()
            t = time.monotonic() - t0
            if t > warmup_s + seconds:
                return t - warmup_s
            phase = 0 if t < warmup_s else 1 + int((t - warmup_s) / self.cycle_s)
            if phase == 1 and last_phase == 0:
                on_start()
            right = self.rest["right"] + (phase % 2) * self.step
            stamp = self._put("right", right)
            self._put("left", self.rest["left"])
            if phase != last_phase:
                self.steps_ns.append(stamp)
                last_phase = phase

    def hold(self, seconds: float) -> None:
        """Keep publishing the current rest poses (until the analysis window is over)."""
        loop = FixedRateLoop(MASTER_RATE_HZ, spin_us=0, name="master_hold")
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            loop.wait()
            for arm in ARMS:
                self._put(arm, self.rest[arm])

    def _put(self, arm: str, position: np.ndarray) -> int:
        msg = MasterPose(arm=arm, position=tuple(float(x) for x in position)).stamped(self._seq)
        self._seq += 1
        self._pubs[arm].put(encode(msg))
        return msg.stamp_ns

    def close(self) -> None:
        for pub in self._pubs.values():
            pub.undeclare()


def make_realtime(pids: list[int], priority: int | None) -> dict[str, Any]:
    """SCHED_FIFO for every thread of ``pids``: ``{"priority", "applied": {pid: threads}}``
    (threads None where refused)."""
    if priority is None:
        return {"priority": None}
    from runtime.control.loop import set_process_realtime  # not in older checkouts

    return {"priority": priority, "applied": {p: set_process_realtime(priority, p) for p in pids}}


class Hog:
    """A CPU hog: a busy-looping Python process pinned to the last core (``with`` block)."""

    def __enter__(self) -> Hog:
        code = "while True: pass"
        self.proc = subprocess.Popen([sys.executable, "-c", code])
        if hasattr(os, "sched_setscheduler"):  # not the benchmark's SCHED_FIFO (inherited)
            os.sched_setscheduler(self.proc.pid, os.SCHED_OTHER, os.sched_param(0))
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        self.cpu = cpus[-1] if cpus else None
        if self.cpu is not None:
            os.sched_setaffinity(self.proc.pid, {self.cpu})
        return self

    def __exit__(self, *exc: object) -> None:
        self.proc.kill()
        self.proc.wait(timeout=10)


def run(
    seconds: float, step_m: float, cycle_s: float, tmp: Path, options: Options | None = None
) -> dict[str, Any]:
    """Start the chain, play the steps, return the report."""
    options = options or Options()
    prefix = f"bench_teleop_{os.getpid()}"
    keys = Keys(prefix)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rec = Recorder()
    load_start = os.getloadavg()
    with zenoh.open(ZenohSection(listen=[endpoint]).to_zenoh_config()) as session:
        subs = [
            session.declare_subscriber(keys.slave_servo_cp("right"), rec.on_setpoint),
            session.declare_subscriber(keys.slave_measured_cp("right"), rec.on_state),
            session.declare_subscriber(keys.stats_all(), rec.on_stats),
            session.declare_subscriber(keys.fault_all(), rec.on_fault),
        ]
        procs = [NodeProc(tmp, spec) for spec in node_specs(prefix, endpoint, tmp, options)]
        master = Master(session, keys, step_m, cycle_s)
        try:
            wait_alive(session, prefix, list(NODES), procs, timeout=60.0)
            pids = {"interp": procs[1].proc.pid, "slave": procs[0].proc.pid, "bench": os.getpid()}
            realtime = make_realtime(list(pids.values()), options.rt_priority)
            cpu0: dict[str, float | None] = {}
            wall = master.run(
                WARMUP_S,
                seconds,
                lambda: cpu0.update({n: process_cpu_s(p) for n, p in pids.items()}),
            )
            cpu1 = {n: process_cpu_s(p) for n, p in pids.items()}
            master.hold(0.3)  # the last onsets and Stats arrive
            exits = [p.proc.poll() for p in procs]
        finally:
            master.close()
            for sub in subs:
                sub.undeclare()
            codes = [p.stop() for p in procs]
    for proc, code in zip(procs, codes, strict=True):
        if code not in (0, None):
            print(f"warning: node {proc.name} exited {code}:\n{proc.log()}", file=sys.stderr)
    if any(code is not None for code in exits):
        raise RuntimeError(f"a node exited during the run: {dict(zip(NODES, exits, strict=True))}")
    report = analyse(rec, master, seconds, step_m, cycle_s, cpu_fractions(cpu0, cpu1, wall),
                     load_start)  # fmt: skip
    specs = {spec["kind"]: spec["params"] for spec in node_specs(prefix, endpoint, tmp, options)}
    report["config"].update(specs)
    report["config"]["rt_priority"] = realtime
    return report


def analyse(
    rec: Recorder,
    master: Master,
    seconds: float,
    step_m: float,
    cycle_s: float,
    cpu: dict[str, float | None],
    load_start: tuple[float, float, float],
) -> dict[str, Any]:
    """The report: latencies of the three stages, step counts, node rows, machine."""
    setpoints = sorted(rec.setpoints, key=lambda s: s[1])
    states = sorted(rec.states, key=lambda s: s[1])
    samples: dict[str, list[int]] = {s: [] for s in STAGES}
    reasons: dict[str, int] = {}
    out_of_order = 0
    for step in master.steps_ns:
        onsets = {}
        for stage, stream in (("pose_to_setpoint", setpoints), ("pose_to_applied", states)):
            onset, why = onset_after(stream, step)
            reasons[f"{stage}.{why}"] = reasons.get(f"{stage}.{why}", 0) + 1
            if onset is not None:
                samples[stage].append(onset - step)
                onsets[stage] = onset
        if len(onsets) == 2 and onsets["pose_to_applied"] <= onsets["pose_to_setpoint"]:
            out_of_order += 1  # the slave moved before the interpolator did: a wrong match
    t_from = master.steps_ns[0] if master.steps_ns else 0
    t_to = master.steps_ns[-1] + int(cycle_s * 1e9) if master.steps_ns else 0
    samples["setpoint_to_applied"], superseded = applied_latencies(
        setpoints, states, t_from, t_to, int(cycle_s * 1e9 / 2)
    )
    latency = {stage: latency_summary(samples[stage]) for stage in STAGES}
    samples_us = {stage: [round(v / 1e3, 1) for v in samples[stage]] for stage in STAGES}
    nodes = {n: node_row(rec.stats[n], t_from, cpu.get(n)) for n in NODES}
    load_end = os.getloadavg()
    return {
        "benchmark": "teleop",
        "config": {
            "seconds": seconds,
            "step_m": step_m,
            "cycle_ms": round(cycle_s * 1e3, 3),
            "master_rate_hz": MASTER_RATE_HZ,
        },
        "latency_us": latency,
        "samples_us": samples_us,
        "counts": {
            "steps": len(master.steps_ns),
            **dict(sorted(reasons.items())),
            "onsets_out_of_order": out_of_order,
            "setpoints_received": len(setpoints),
            "states_received": len(states),
            "moving_setpoints_applied": latency["setpoint_to_applied"]["n"],
            "moving_setpoints_superseded": superseded,
            "faults": [f"{f.node}:{f.code}:{f.arm}" for f in rec.faults if f.stamp_ns <= t_to],
            "faults_after_the_run": [
                f"{f.node}:{f.code}:{f.arm}" for f in rec.faults if f.stamp_ns > t_to
            ],
            "bad_payloads": rec.bad,
        },
        "nodes": nodes,
        "bench_process_cpu": cpu.get("bench"),
        "machine": machine_info(
            loadavg_start=[round(x, 2) for x in load_start],
            loadavg_end=[round(x, 2) for x in load_end],
            uptime=uptime(),
        ),
    }


def uptime() -> str:
    """The ``uptime`` line (empty if the command is missing)."""
    try:
        out = subprocess.run(["uptime"], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip()


# --------------------------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------------------------


NODE_COLUMNS = [
    Column("node", "name"),
    *(
        Column(header, key)
        for key, header in (
            ("ticks", "ticks"), ("overruns", "overruns"), ("late_ticks", "late>1ms"),
            ("lateness_p50_us", "late_p50"), ("lateness_p99_us", "late_p99"),
            ("lateness_max_us", "late_max"), ("tick_p50_us", "tick_p50"),
            ("tick_p99_us", "tick_p99"), ("tick_max_us", "tick_max"), ("triggered", "trig"),
            ("publish_overwritten", "pub_ovw"), ("process_cpu", "proc_cpu"),
        )
    ),
]  # fmt: skip


def report_of(data: dict[str, Any]) -> Report:
    """Latency table, then a table of the nodes, then the counts and the load."""
    out = Report(data)
    add_tables(out, data)
    return out


def add_tables(out: Report, data: dict[str, Any]) -> None:
    """The latency and node tables and the counts of one run."""
    latency = [Column("stage", "name"), *(Column(k) for k in LATENCY_KEYS)]
    out.add_table(named_rows(data["latency_us"]), latency)
    out.add_text("")
    out.add_table(named_rows(data["nodes"]), NODE_COLUMNS)
    c = data["counts"]
    rt = data.get("config", {}).get("rt_priority", {})
    if rt.get("priority") is not None:
        refused = [p for p, n in rt["applied"].items() if n is None]
        out.add_text(
            f"SCHED_FIFO {rt['priority']}: "
            + (f"refused for pids {refused}" if refused else "applied to every thread")
        )
    out.add_text(
        "",
        f"steps {c['steps']}, moving setpoints applied {c['moving_setpoints_applied']}, "
        f"superseded {c['moving_setpoints_superseded']}, faults {c['faults'] or 'none'}; "
        f"benchmark process CPU {data['bench_process_cpu']}",
        f"load: {data['machine']['uptime']}",
    )


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="measurement duration (s)")
    parser.add_argument("--cycle-ms", type=float, default=200.0, help="time between steps (ms)")
    parser.add_argument("--step-mm", type=float, default=2.0, help="size of each step (mm)")
    parser.add_argument(
        "--spin-us",
        type=float,
        default=None,
        help="busy-wait margin of both nodes' loops (us); default: adaptive; 0: sleep only",
    )
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=None,
        help="SCHED_FIFO priority (1-99) for every thread of the nodes and the benchmark",
    )
    parser.add_argument(
        "--hog",
        action="store_true",
        help="measure idle, then again with a CPU hog pinned to one core; report both",
    )
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NODE.KEY=VALUE",
        help="a node parameter (NODE slave or interp; VALUE as JSON), repeatable",
    )
    add_json_argument(parser)
    args = parser.parse_args(argv)
    if args.rt_priority is not None and not 1 <= args.rt_priority <= 99:
        parser.error(f"--rt-priority must be in 1..99, got {args.rt_priority}")
    try:
        args.node_params = parse_params(args.param)
    except ValueError as exc:
        parser.error(str(exc))
    if not 0 < args.seconds <= 3600:
        parser.error(f"--seconds must be in (0, 3600], got {args.seconds}")
    if not 50 <= args.cycle_ms <= 10_000:
        parser.error(f"--cycle-ms must be in [50, 10000] (the chain settles between steps), "
                     f"got {args.cycle_ms}")  # fmt: skip
    if not 0 < args.step_mm <= 10:
        parser.error(f"--step-mm must be in (0, 10], got {args.step_mm}")
    if args.seconds * 1e3 < args.cycle_ms:
        parser.error(f"--seconds {args.seconds} is shorter than one cycle ({args.cycle_ms} ms)")
    return args


def parse_params(items: list[str]) -> dict[str, dict[str, Any]]:
    """``["slave.step_on_setpoint=false", ...]`` as ``{"slave": {"step_on_setpoint": False}}``."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        name, sep, value = item.partition("=")
        node, dot, key = name.partition(".")
        if not sep or not dot or node not in NODES or not key:
            raise ValueError(f"--param {item!r}: expected NODE.KEY=VALUE with NODE in {NODES}")
        try:
            out.setdefault(node, {})[key] = json.loads(value)
        except json.JSONDecodeError:
            out[node][key] = value  # a bare string
    return out


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    options = Options(args.spin_us, args.rt_priority, args.node_params)
    measure = (args.seconds, args.step_mm * 1e-3, args.cycle_ms * 1e-3)
    with tempfile.TemporaryDirectory(prefix="bench_teleop_") as tmp:
        report = run(*measure, Path(tmp), options)
        if args.hog:
            with Hog() as hog:
                loaded = run(*measure, Path(tmp), options)
            loaded["hog_cpu"] = hog.cpu
            report["hog"] = {
                k: loaded[k]
                for k in (
                    "latency_us",
                    "samples_us",
                    "counts",
                    "nodes",
                    "hog_cpu",
                    "machine",
                    "bench_process_cpu",
                )
            }
    out = report_of(report)
    if args.hog:
        out.add_text("", f"== the same with a CPU hog on core {report['hog']['hog_cpu']} ==", "")
        add_tables(out, report["hog"])
    out.emit(args.json)
    runs = [report, *([report["hog"]] if args.hog else [])]
    ok = all(r["latency_us"][s]["n"] > 0 for r in runs for s in STAGES)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
