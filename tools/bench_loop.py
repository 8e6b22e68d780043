"""Benchmark of runtime.control.loop.FixedRateLoop: lateness, jitter and CPU at 1 kHz.

Each configuration (pure sleep, sleep + fixed spin margins, adaptive margin; the kernel's
default 50 us timer slack or 1 us) runs for ``--seconds`` on an otherwise idle machine, then again
with a second 1 kHz loop running in another process (the *peer*: default loop settings, a busy
body of ``--peer-work-us``). ``cpu%`` is the loop thread's CPU time over wall time (100 = one
core); ``busy%`` the share of all cores busy during the run (everything on the machine). The
``*_fifo`` configuration asks for SCHED_FIFO (applied only with privilege; column ``rt``).
Printed as a table; ``--json PATH`` writes every number plus the load the machine was under
(load average, busy share of all cores from /proc/stat), since this
machine is shared and the numbers are noisy.

Usage::

    .venv/bin/python tools/bench_loop.py --seconds 10 --json out/bench_loop.json
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from benchlib import Column, Report, add_json_argument, loadavg, table

from runtime.control.loop import FixedRateLoop, get_timer_slack_ns

KERNEL_DEFAULT_SLACK_NS = 50_000
TARGET_P99_NS = 50_000

# name -> (spin_us, timer_slack_ns, rt_priority)
CONFIGS: dict[str, tuple[float | str, int, int | None]] = {
    "sleep_slack50us": (0, KERNEL_DEFAULT_SLACK_NS, None),
    "sleep_slack1us": (0, 1_000, None),
    "spin50_slack1us": (50, 1_000, None),
    "spin100_slack1us": (100, 1_000, None),
    "spin200_slack1us": (200, 1_000, None),
    "auto_slack50us": ("auto", KERNEL_DEFAULT_SLACK_NS, None),
    "auto_slack1us": ("auto", 1_000, None),  # the FixedRateLoop defaults
    "auto_slack1us_fifo": ("auto", 1_000, 10),  # opt-in SCHED_FIFO (needs privilege)
}
CONDITIONS = ("idle", "peer")

RESULT_KEYS = (
    "config",
    "condition",
    "spin_us",
    "timer_slack_ns",
    "rt_priority",
    "ticks",
    "lateness_p50_us",
    "lateness_p99_us",
    "lateness_max_us",
    "late_over_1ms_per_10k",
    "jitter_p50_us",
    "jitter_p99_us",
    "jitter_max_us",
    "overruns",
    "skipped",
    "spin_margin_us",
    "cpu_percent",
    "machine_busy_percent",
    "loadavg_1min",
)


def busy_work(duration_ns: int) -> None:
    """Spin for ``duration_ns`` (a stand-in for a node's per-tick work)."""
    end = time.perf_counter_ns() + duration_ns
    while time.perf_counter_ns() < end:
        pass


def cpu_times() -> tuple[int, int] | None:
    """(busy, total) jiffies over all cores from /proc/stat, None where unavailable."""
    try:
        with open("/proc/stat") as fh:
            fields = [int(x) for x in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    return sum(fields) - idle, sum(fields)


def busy_percent(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """Share of all cores busy between two :func:`cpu_times` readings, in percent."""
    if before is None or after is None or after[1] == before[1]:
        return None
    return 100.0 * (after[0] - before[0]) / (after[1] - before[1])


def run_config(
    name: str, seconds: float, warmup: float, rate_hz: float, work_us: float
) -> dict[str, Any]:
    """Run one configuration in a fresh thread and return its row (without the condition).

    Timer slack and scheduling policy are per thread, so a fresh thread starts from the
    process defaults and takes its settings with it when it ends.
    """
    result: dict[str, Any] = {}
    errors: list[BaseException] = []

    def target() -> None:
        try:
            result.update(_measure(name, seconds, warmup, rate_hz, work_us))
        except BaseException as exc:
            errors.append(exc)

    thread = threading.Thread(target=target, name=f"bench-{name}")
    thread.start()
    thread.join(timeout=seconds + warmup + 60.0)
    if thread.is_alive():
        raise RuntimeError(f"bench_loop: config {name} did not finish")
    if errors:
        raise errors[0]
    return result


def _measure(
    name: str, seconds: float, warmup: float, rate_hz: float, work_us: float
) -> dict[str, Any]:
    """The measurement itself, in the calling thread."""
    spin_us, slack_ns, rt_priority = CONFIGS[name]
    loop = FixedRateLoop(
        rate_hz, spin_us=spin_us, timer_slack_ns=slack_ns, rt_priority=rt_priority, name=name
    )
    work_ns = int(work_us * 1_000)
    warm_end = time.perf_counter_ns() + int(warmup * 1e9)
    for tick in loop.ticks():
        if tick.now_ns >= warm_end:
            break
    loop.reset_stats()
    load0, cpu0 = cpu_times(), time.thread_time_ns()
    wall0 = time.perf_counter_ns()
    end = wall0 + int(seconds * 1e9)
    for tick in loop.ticks():
        if work_ns:
            busy_work(work_ns)
        if tick.now_ns >= end:
            break
    wall = time.perf_counter_ns() - wall0
    cpu, load1 = time.thread_time_ns() - cpu0, cpu_times()
    s = loop.stats()
    return {
        "config": name,
        "spin_us": spin_us,
        "timer_slack_ns": get_timer_slack_ns(),
        "rt_priority": s.rt_priority,
        "ticks": s.ticks,
        "lateness_p50_us": s.lateness_p50_ns / 1e3,
        "lateness_p99_us": s.lateness_p99_ns / 1e3,
        "lateness_max_us": s.lateness_max_ns / 1e3,
        "late_over_1ms_per_10k": s.late_over_1ms_per_10k,
        "jitter_p50_us": s.jitter_p50_ns / 1e3,
        "jitter_p99_us": s.jitter_p99_ns / 1e3,
        "jitter_max_us": s.jitter_max_ns / 1e3,
        "overruns": s.overruns,
        "skipped": s.skipped,
        "spin_margin_us": s.spin_margin_ns / 1e3,
        "cpu_percent": 100.0 * cpu / wall,
        "machine_busy_percent": busy_percent(load0, load1),
        "loadavg_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }


# ------------------------------------------------------------------------------ the peer


def run_peer(rate_hz: float, work_us: float, max_seconds: float) -> int:
    """Peer mode: a default 1 kHz loop with a busy body until SIGTERM (or ``max_seconds``)."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    loop = FixedRateLoop(rate_hz, name="peer")
    work_ns = int(work_us * 1_000)
    end = time.perf_counter_ns() + int(max_seconds * 1e9)
    print("ready", flush=True)
    for tick in loop.ticks(stop):
        if work_ns:
            busy_work(work_ns)
        if tick.now_ns >= end:
            break
    print(json.dumps(loop.stats().as_dict()), flush=True)
    return 0


class Peer:
    """The second loop process: started on enter, always stopped and reaped on exit."""

    def __init__(self, rate_hz: float, work_us: float, max_seconds: float) -> None:
        self.cmd = [
            sys.executable,
            str(Path(__file__).resolve()),
            "--peer",
            "--rate",
            str(rate_hz),
            "--peer-work-us",
            str(work_us),
            "--peer-max-seconds",
            str(max_seconds),
        ]
        self.proc: subprocess.Popen[str] | None = None
        self.stats: dict[str, Any] | None = None

    def __enter__(self) -> Peer:
        self.proc = subprocess.Popen(
            self.cmd, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True
        )
        assert self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], 30.0)
        line = self.proc.stdout.readline() if ready else ""
        if line.strip() != "ready":
            self._kill()
            raise RuntimeError(f"bench_loop: the peer loop did not start (got {line!r})")
        return self

    def __exit__(self, *exc: object) -> None:
        assert self.proc is not None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            out, _ = self.proc.communicate(timeout=10)
            last = out.strip().splitlines()[-1] if out.strip() else ""
            self.stats = json.loads(last) if last.startswith("{") else None
        except subprocess.TimeoutExpired:
            self._kill()

    def _kill(self) -> None:
        assert self.proc is not None
        self.proc.kill()
        self.proc.wait(timeout=10)


# ------------------------------------------------------------------------------ reporting


COLUMNS = [
    Column("config"),
    Column("cond", "condition"),
    Column("p50us", "lateness_p50_us", "{:.1f}"),
    Column("p99us", "lateness_p99_us", "{:.1f}"),
    Column("max_us", "lateness_max_us", "{:.0f}"),
    Column(">1ms/10k", "late_over_1ms_per_10k", "{:.1f}"),
    Column("jit99us", "jitter_p99_us", "{:.1f}"),
    Column("skip", "skipped"),
    Column("margin", "spin_margin_us", "{:.0f}"),
    Column("cpu%", "cpu_percent", "{:.1f}"),
    Column("rt", "rt_priority"),
    Column("busy%", "machine_busy_percent", "{:.0f}"),
]


def recommend(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The cheapest configuration whose p99 lateness meets the target with the peer running.

    Chosen among the configurations that need no privilege; the SCHED_FIFO one is reported
    apart (``with_rt_priority``) when it was measured and applied.
    """
    peer = [r for r in rows if r["condition"] == "peer"]
    plain = [r for r in peer if CONFIGS[r["config"]][2] is None]
    rt = [r for r in peer if r["rt_priority"] is not None]
    target_us = TARGET_P99_NS / 1e3
    ok = [r for r in plain if r["lateness_p99_us"] < target_us]
    if ok:
        best = min(ok, key=lambda r: r["cpu_percent"])
        reason = f"lowest CPU among configs with p99 < {target_us:.0f} us with the peer"
    elif plain:
        best = min(plain, key=lambda r: r["lateness_p99_us"])
        reason = f"no config met p99 < {target_us:.0f} us with the peer; lowest p99"
    else:
        return {"config": None, "reason": "no peer runs without rt priority"}
    return {
        "config": best["config"],
        "reason": reason,
        "with_rt_priority": [
            {"config": r["config"], "lateness_p99_us": r["lateness_p99_us"]} for r in rt
        ],
    }


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="measured time per run")
    parser.add_argument("--warmup", type=float, default=0.3, help="unmeasured start, s")
    parser.add_argument("--rate", type=float, default=1000.0, help="loop rate, Hz")
    parser.add_argument(
        "--configs", default=",".join(CONFIGS), help=f"comma list from {', '.join(CONFIGS)}"
    )
    parser.add_argument(
        "--conditions", default=",".join(CONDITIONS), help="comma list from idle, peer"
    )
    parser.add_argument("--work-us", type=float, default=0.0, help="busy body per tick")
    parser.add_argument("--peer-work-us", type=float, default=100.0, help="peer's busy body")
    add_json_argument(parser)
    parser.add_argument("--peer", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--peer-max-seconds", type=float, default=60.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    for attr in ("seconds", "rate"):
        if getattr(args, attr) <= 0:
            parser.error(f"--{attr} must be > 0, got {getattr(args, attr)}")
    args.configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    unknown = [c for c in args.configs if c not in CONFIGS]
    if unknown or not args.configs:
        parser.error(f"--configs: unknown {unknown}; choose from {', '.join(CONFIGS)}")
    args.conditions = [c.strip() for c in args.conditions.split(",") if c.strip()]
    if not args.conditions or any(c not in CONDITIONS for c in args.conditions):
        parser.error(f"--conditions: choose from {', '.join(CONDITIONS)}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.peer:
        return run_peer(args.rate, args.peer_work_us, args.peer_max_seconds)
    rows: list[dict[str, Any]] = []
    peers: list[dict[str, Any] | None] = []
    per_run = args.seconds + args.warmup + 30.0
    for name in args.configs:  # idle and peer runs of one config back to back: same noise
        for condition in args.conditions:
            if condition == "idle":
                row = run_config(name, args.seconds, args.warmup, args.rate, args.work_us)
            else:
                with Peer(args.rate, args.peer_work_us, per_run) as peer:
                    row = run_config(name, args.seconds, args.warmup, args.rate, args.work_us)
                peers.append(peer.stats)
            row["condition"] = condition
            rows.append({k: row[k] for k in RESULT_KEYS})
            print(table(rows[-1:], COLUMNS).splitlines()[-1], file=sys.stderr, flush=True)
    rec = recommend(rows)
    meta = {
        "rate_hz": args.rate,
        "seconds": args.seconds,
        "warmup": args.warmup,
        "work_us": args.work_us,
        "peer_work_us": args.peer_work_us,
    }
    data = {"meta": meta, "results": rows, "peer_stats": peers, "recommendation": rec}
    out = Report(data, machine_key="meta", loadavg=loadavg())
    out.add_table(rows, COLUMNS)
    out.add_text(f"recommended: {rec['config']} ({rec['reason']})")
    for r in rec.get("with_rt_priority", []):
        out.add_text(f"with SCHED_FIFO: {r['config']} p99 {r['lateness_p99_us']:.1f} us (peer)")
    out.emit(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
