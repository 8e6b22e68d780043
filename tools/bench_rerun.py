"""What the Rerun bridge costs: CPU per logged message, and the slave's 1 kHz loop lateness
with and without the bridge running.

Three measurements in one run:

- ``core``: the pure core and the file sink in this process (no bus): N measured states
  (1 kHz stamps) through :meth:`RerunCore.add`, :meth:`RerunCore.take` and ``send_columns``
  into an ``.rrd`` file; process CPU (all threads, Rerun's own included) per message, every
  message logged (``max_rate_hz = 0``) and decimated to 50 rows/s (the bridge's default).
- ``live``: a slave node (PyBullet, 1 kHz, measured state of both arms published every tick:
  2000 messages/s) runs ``--seconds`` alone, then a fresh slave runs as long beside a
  ``rerun`` bridge node (defaults: 50 rows/s per stream, flush every 0.25 s). For each phase
  the slave's loop lateness (p50, p99, max since it started, from its last Stats) and late
  ticks; for the bridge, its process CPU (``/proc``) over the phase and per row it sent.
- ``probe``: the machine's speed in the same run, encode + decode of one SlaveState (µs);
  the aims are ratios to it (``cpu_per_row / probe``); the machine block also has
  ``benchlib.speed_probe`` (the probe every benchmark prints).

Usage::

    .venv/bin/python tools/bench_rerun.py --seconds 10 --json out/bench_rerun.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from bench_roundtrip import NodeProc, free_port, wait_alive
from bench_teleop import node_row, process_cpu_s
from benchlib import format_probe, loadavg, machine_info, speed_probe

from runtime.bus.messages import SlaveState, Stats, decode, encode
from runtime.bus.zenoh_config import ZenohSection
from runtime.nodes.rerun_core import RerunCore
from runtime.nodes.rerun_sink import open_stream, send

WARMUP_S = 2.0


def _state(i: int) -> SlaveState:
    tip = (0.04 + 0.01 * np.sin(i / 100), 0.01 * np.cos(i / 70), 0.02)
    return SlaveState(
        arm="right",
        position=tip,
        joint_positions=(0.1, 0.2, 0.15),
        setpoint_position=tip,
        stamp_ns=10**12 + i * 1_000_000,
    )


def probe_us(n: int = 5000) -> float:
    """Encode + decode of one SlaveState (µs): the speed probe of this machine."""
    msg = _state(0)
    t = time.perf_counter()
    for _ in range(n):
        decode(encode(msg), SlaveState)
    return (time.perf_counter() - t) / n * 1e6


def bench_core(n: int, max_rate_hz: float, tmp: Path) -> dict[str, Any]:
    """CPU per message of core + file sink (process CPU, all threads)."""
    msgs = [_state(i) for i in range(n)]
    rec = open_stream("lfd-bench", path=tmp / f"core_{max_rate_hz:g}.rrd")
    core = RerunCore("lfd", max_rate_hz=max_rate_hz, ports={"right": (0.16, 0.0, 0.03)})
    cpu0, t0 = time.process_time(), time.perf_counter()
    rows = 0
    for i, msg in enumerate(msgs):
        core.add("lfd/slave/right/measured_cp", msg)
        if i % 250 == 249:  # a flush every 0.25 s of 1 kHz stamps, as the node does
            rows += send(rec, core.take())
    rows += send(rec, core.take())
    rec.flush()
    rec.disconnect()
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - t0
    return {
        "messages": n,
        "max_rate_hz": max_rate_hz,
        "rows": rows,
        "cpu_us_per_message": round(cpu / n * 1e6, 2),
        "cpu_us_per_row": round(cpu / max(rows, 1) * 1e6, 2),
        "wall_s": round(wall, 3),
    }


def _specs(prefix: str, endpoint: str, tmp: Path, bridge: bool) -> list[dict[str, Any]]:
    common = {
        "prefix": prefix,
        "zenoh": ZenohSection(connect=[endpoint]).to_dict(),
        "output_dir": str(tmp),
        "log_level": "WARNING",
        "heartbeat_hz": 2.0,
    }
    specs = [
        {"name": "slave", "kind": "slave",
         "params": {"rate_hz": 1000.0, "publish_every": 1, "spin_us": 0}, **common},
    ]  # fmt: skip
    if bridge:
        specs.append({"name": "viz", "kind": "rerun", "params": {}, **common})
    return specs


def bench_live(seconds: float, bridge: bool, tmp: Path) -> dict[str, Any]:
    """A fresh slave for ``seconds`` (after a warm-up), with or without the bridge."""
    prefix = f"bench_rerun_{os.getpid()}_{int(bridge)}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    stats: dict[str, list[Stats]] = {"slave": [], "viz": []}

    def on_stats(sample: zenoh.Sample) -> None:
        msg = decode(sample.payload.to_bytes(), Stats)
        stats.setdefault(msg.node, []).append(msg)

    with zenoh.open(ZenohSection(listen=[endpoint]).to_zenoh_config()) as session:
        sub = session.declare_subscriber(f"{prefix}/stats/*", on_stats)
        procs = [NodeProc(tmp, spec) for spec in _specs(prefix, endpoint, tmp, bridge)]
        try:
            wait_alive(session, prefix, [p.name for p in procs], procs, timeout=60.0)
            time.sleep(WARMUP_S)
            t_from = time.monotonic_ns()
            cpu0 = {p.name: process_cpu_s(p.proc.pid) for p in procs}
            time.sleep(seconds)
            cpu1 = {p.name: process_cpu_s(p.proc.pid) for p in procs}
            time.sleep(1.2)  # the Stats of the window arrive
            exits = {p.name: p.proc.poll() for p in procs}
        finally:
            sub.undeclare()
            for p in procs:
                p.stop()
    if any(code is not None for code in exits.values()):
        raise RuntimeError(f"a node exited during the run: {exits}")
    cpu = {n: (cpu1[n] - cpu0[n]) if cpu0[n] is not None and cpu1[n] is not None else None
           for n in cpu0}  # fmt: skip
    out: dict[str, Any] = {"bridge": bridge, "seconds": seconds}
    out["slave"] = node_row(stats["slave"], t_from, _fraction(cpu["slave"], seconds))
    if bridge:
        viz = stats["viz"]
        first = [s for s in viz if s.stamp_ns <= t_from] or viz[:1]
        c0 = first[-1].counters if first else {}
        c1 = viz[-1].counters if viz else {}
        rows = c1.get("rerun.rows", 0) - c0.get("rerun.rows", 0)
        decoded = c1.get("rerun.decoded", 0) - c0.get("rerun.decoded", 0)
        out["bridge_node"] = {
            "process_cpu": _fraction(cpu["viz"], seconds),
            "rows": rows,
            "decoded": decoded,
            "cpu_us_per_row": round(cpu["viz"] / rows * 1e6, 1) if rows and cpu["viz"] else None,
        }
    return out


def _fraction(cpu_s: float | None, wall_s: float) -> float | None:
    return None if cpu_s is None else round(cpu_s / wall_s, 3)


def run(seconds: float, n_core: int) -> dict[str, Any]:
    """The whole report."""
    with tempfile.TemporaryDirectory(prefix="bench_rerun_") as tmp_s:
        tmp = Path(tmp_s)
        probe = probe_us()
        core = [bench_core(n_core, 0.0, tmp), bench_core(n_core, 50.0, tmp)]
        live = [bench_live(seconds, False, tmp), bench_live(seconds, True, tmp)]
    with_bridge = live[1].get("bridge_node", {})
    per_row = with_bridge.get("cpu_us_per_row")
    return {
        "benchmark": "rerun",
        "probe_us": round(probe, 2),
        "core": core,
        "live": live,
        "ratios": {
            "core_logged_per_message_over_probe": round(core[0]["cpu_us_per_message"] / probe, 2),
            "bridge_cpu_per_row_over_probe": round(per_row / probe, 2) if per_row else None,
            "slave_p99_with_over_without": _ratio(live, "lateness_p99_us"),
        },
        "machine": machine_info(loadavg=loadavg(), speed_probe=speed_probe()),
    }


def _ratio(live: list[dict[str, Any]], key: str) -> float | None:
    a, b = live[0]["slave"].get(key), live[1]["slave"].get(key)
    return round(b / a, 2) if a and b is not None else None


def format_table(report: dict[str, Any]) -> str:
    """The report as text tables."""
    lines = [f"{'core (no bus)':<24} {'messages':>9} {'rows':>7} {'cpu_us/msg':>11} "
             f"{'cpu_us/row':>11}"]  # fmt: skip
    for c in report["core"]:
        label = "every message" if c["max_rate_hz"] == 0 else f"decimated {c['max_rate_hz']:g} Hz"
        lines.append(f"{label:<24} {c['messages']:>9} {c['rows']:>7} "
                     f"{c['cpu_us_per_message']:>11} {c['cpu_us_per_row']:>11}")  # fmt: skip
    lines.append("")
    lines.append(f"{'slave 1 kHz':<24} {'p50_us':>8} {'p99_us':>8} {'max_us':>8} {'late':>6} "
                 f"{'slave_cpu':>9} {'bridge_cpu':>10} {'rows':>6} {'cpu_us/row':>10}")  # fmt: skip
    for r in report["live"]:
        s, b = r["slave"], r.get("bridge_node", {})
        label = "with bridge" if r["bridge"] else "without bridge"
        lines.append(
            f"{label:<24} {s.get('lateness_p50_us', '-'):>8} {s.get('lateness_p99_us', '-'):>8} "
            f"{s.get('lateness_max_us', '-'):>8} {s.get('late_ticks', '-'):>6} "
            f"{s.get('process_cpu', '-')!s:>9} {b.get('process_cpu', '-')!s:>10} "
            f"{b.get('rows', '-')!s:>6} {b.get('cpu_us_per_row', '-')!s:>10}"
        )
    lines.append("")
    lines.append(f"probe (SlaveState encode+decode): {report['probe_us']} us; "
                 f"ratios {json.dumps(report['ratios'])}")  # fmt: skip
    lines.append(format_probe(report["machine"]["speed_probe"]))
    lines.append(f"load average {report['machine']['loadavg']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print the tables, write JSON with ``--json``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="each live phase (s)")
    parser.add_argument("--core-messages", type=int, default=20_000, help="core measurement")
    parser.add_argument("--json", type=Path, help="write the report here")
    args = parser.parse_args(argv)
    if args.seconds <= 0 or args.core_messages < 1:
        parser.error("--seconds must be > 0 and --core-messages >= 1")
    report = run(args.seconds, args.core_messages)
    print(format_table(report))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
