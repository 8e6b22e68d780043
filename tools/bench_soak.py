"""Soak: teleoperation with recording for ``--seconds`` (default 600) at 1 kHz.

The benchmark runs the system of ``lfd record`` (``configs/record.toml``: recorder, slave at
1 kHz, interpolator at 1 kHz, master emulator at 200 Hz) through the real launcher, as a
``python -m runtime.cli.main launch`` process, with a unique prefix and every output (logs,
pid files, recordings) in a temporary folder; the master plays enough demonstrations to last
the run. Once every node has published its Stats, the benchmark joins the launcher's
rendezvous on loopback (``endpoint.json``), runs for ``--seconds`` printing progress lines,
then stops the launch with SIGINT (as Ctrl-C does) and reads everything back. It reports:

- per fixed-rate loop (slave, interpolator, master), from the node's last
  :class:`~runtime.bus.messages.Stats` (since the node started): ticks, deadline misses
  (``overruns``: ticks started after their deadline; ``skipped``: grid points dropped after a
  stall), the longest run of consecutive misses (``miss_run_max``), lateness p50/p99/p99.9/max
  and period jitter ``|dt - T|`` p50/p99/p99.9/max;
- messages lost between every pair of nodes, from ``seq``: per publisher and key, the gaps
  the recorder wrote into each file's ``lfd.session_end`` metadata (``lost``; the recorder
  writes only from a ``demo_start`` to its ``demo_end``), the gaps the benchmark's own
  subscriber saw over the whole run, and the inputs each node's ring channel replaced before
  its tick took them (``dropped[KEY]`` counters: by design, not lost on the wire);
- resident memory (``VmRSS`` of ``/proc/PID/status``) of every node process (pids from the
  launcher's ``NODE.pid`` files) when all are up and at the end, and the growth.

If the launch ends before ``--seconds`` (a node failed: e.g. the slave's watchdog on a loaded
machine, after which the master gives up), the soak stops there and reports what it measured,
with ``ended_early`` (why) and the ``faults`` seen on ``{prefix}/fault/**``; exit code 1 (also
when a figure is missing), else 0.

Usage::

    .venv/bin/python tools/bench_soak.py --json out/bench_soak.json          # 10 minutes
    .venv/bin/python tools/bench_soak.py --seconds 60 --json out/bench_soak_60s.json
    .venv/bin/python tools/bench_soak.py --set slave.watchdog_s=0.5 --set master.fault_retries=50

``--set`` changes the launch file as ``lfd launch --set`` does (a machine too slow for the
record system's 0.2 s watchdog soaks with a longer one; the report names the overrides).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import msgspec
import zenoh
from benchlib import Column, Report, add_json_argument, loadavg

from runtime.bus.keys import Keys
from runtime.bus.messages import ARMS, FaultEvent, MessageError, Stats, decode
from runtime.bus.zenoh_config import ZenohSection
from runtime.launch.config import format_override
from runtime.recording import list_sessions
from runtime.recording.losses import SeqTracker

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "record.toml"
NODES = ("recorder", "slave", "interpolator", "master")
LOOPS = ("slave", "interpolator", "master")
DEMO_S_MIN = 2.0
"""A lower bound of one demonstration's duration (touch_and_return with its pauses), to play
enough demonstrations to outlast the run."""
START_TIMEOUT_S = 90.0
STOP_TIMEOUT_S = 60.0
QUANTILES = ("p50", "p99", "p999", "max")


class _Seq(msgspec.Struct):
    """The only field the benchmark's subscriber decodes (every message carries it)."""

    seq: int | None = None


def publisher_of(relative_key: str) -> str:
    """The node that publishes ``relative_key`` (the key without its prefix)."""
    if relative_key.startswith("master/"):
        return "master"
    if relative_key.endswith("/servo_cp"):
        return "interpolator"
    if relative_key.startswith("slave/"):
        return "slave"
    return relative_key.split("/", 1)[0]


def watched_keys(keys: Keys) -> list[str]:
    """The teleoperation streams the benchmark's subscriber follows."""
    return [
        k
        for arm in ARMS
        for k in (
            keys.master_measured_cp(arm),
            keys.slave_servo_cp(arm),
            keys.slave_measured_cp(arm),
        )
    ]


def rss_kb(pid: int) -> int | None:
    """``VmRSS`` of process ``pid`` in kB (None if it is gone or unreadable)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


class Watcher:
    """The benchmark's subscriptions: last Stats per node, seq gaps per key (callbacks only
    append or count: never block)."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.stats: dict[str, Stats] = {}
        self.tracker = SeqTracker()
        self.received: dict[str, int] = {}
        self.lost: dict[str, int] = {}
        self.faults: list[str] = []
        self.bad = 0
        self._decoder = msgspec.msgpack.Decoder(_Seq)
        self._lock = threading.Lock()

    def on_stats(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), Stats)
        except MessageError:
            self.bad += 1
            return
        self.stats[msg.node] = msg

    def on_fault(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), FaultEvent)
        except MessageError:
            self.bad += 1
            return
        self.faults.append(f"{msg.node}:{msg.code}:{msg.arm or '-'}")

    def on_data(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)[len(self.prefix) + 1 :]
        try:
            seq = self._decoder.decode(sample.payload.to_bytes()).seq
        except msgspec.DecodeError:
            self.bad += 1
            return
        with self._lock:
            self.received[key] = self.received.get(key, 0) + 1
            gap = self.tracker.observe(key, seq, time.monotonic_ns())
            if gap is not None:
                self.lost[key] = self.lost.get(key, 0) + gap.lost


def launch_command(
    tmp: Path, prefix: str, seconds: float, overrides: list[str] | tuple[str, ...] = ()
) -> list[str]:
    """``lfd launch configs/record.toml`` with this run's prefix, folders and length, then the
    user's ``--set`` overrides."""
    n_demos = max(2, math.ceil((seconds + START_TIMEOUT_S) / DEMO_S_MIN))
    sets = [
        format_override("system.prefix", prefix),
        format_override("system.output", tmp / "launch"),
        format_override("recorder.out_dir", tmp / "recordings"),
        format_override("master.n_demos", n_demos),
        *overrides,
    ]
    cmd = [sys.executable, "-m", "runtime.cli.main", "launch", str(CONFIG)]
    for s in sets:
        cmd += ["--set", s]
    return cmd


def wait_for(condition: Any, timeout_s: float, what: str, proc: subprocess.Popen) -> Any:
    """Poll ``condition()`` until it is truthy; RuntimeError on timeout or if ``proc`` ends."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        if proc.poll() is not None:
            raise RuntimeError(f"the launch ended (exit {proc.returncode}) before {what}")
        time.sleep(0.1)
    raise RuntimeError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def read_endpoint(folder: Path) -> list[str] | None:
    try:
        return json.loads((folder / "endpoint.json").read_text())["connect"]
    except (OSError, ValueError, KeyError):
        return None


def read_pids(folder: Path) -> dict[str, int]:
    pids = {}
    for name in NODES:
        with contextlib.suppress(OSError, ValueError):
            pids[name] = int((folder / f"{name}.pid").read_text().strip())
    return pids


def run(
    seconds: float, tmp: Path, progress_s: float, overrides: list[str] | tuple[str, ...] = ()
) -> dict[str, Any]:
    """Launch (with the ``--set`` ``overrides``), soak for ``seconds``, stop, return the report."""
    prefix = f"bench_soak_{os.getpid()}_{time.monotonic_ns() % 10**6}"
    keys = Keys(prefix)
    launch_dir = tmp / "launch"
    log = (tmp / "launch.log").open("w", encoding="utf-8")
    cmd = launch_command(tmp, prefix, seconds, overrides)
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    watcher = Watcher(prefix)
    try:
        connect = wait_for(lambda: read_endpoint(launch_dir), 30.0, "endpoint.json", proc)
        with zenoh.open(ZenohSection(connect=connect).to_zenoh_config()) as session:
            subs = [session.declare_subscriber(keys.stats_all(), watcher.on_stats)]
            subs += [session.declare_subscriber(k, watcher.on_data) for k in watched_keys(keys)]
            subs.append(session.declare_subscriber(keys.fault_all(), watcher.on_fault))
            everyone = set(NODES)
            wait_for(lambda: everyone <= set(watcher.stats), START_TIMEOUT_S, "Stats", proc)
            wait_for(lambda: read_pids(launch_dir).keys() >= everyone, 10.0, "pid files", proc)
            pids = read_pids(launch_dir)
            rss_start = {n: rss_kb(p) for n, p in pids.items()}
            load_start = loadavg()
            at_start = dict(watcher.stats)
            outcome = soak(seconds, progress_s, proc, pids)
            if outcome["ended_early"] is None:
                time.sleep(1.2)  # one more Stats (1 Hz) after the last measured second
            final = dict(watcher.stats)
            for sub in subs:
                sub.undeclare()
    except RuntimeError as exc:
        raise RuntimeError(f"{exc}; the launch's last lines:\n{log_tail(tmp)}") from None
    finally:
        code = stop(proc)
        log.close()
    if code not in (0, None):
        print(f"warning: the launch exited {code}:\n{log_tail(tmp)}", file=sys.stderr)
    return {
        "benchmark": "soak",
        "config": {
            "seconds": seconds,
            "launch_file": str(CONFIG.relative_to(ROOT)),
            "overrides": list(overrides),
            "launch_exit_code": code,
        },
        "soaked_s": outcome["soaked_s"],
        "ended_early": outcome["ended_early"],
        "faults": watcher.faults,
        "loops": {n: loop_row(final.get(n), at_start.get(n)) for n in LOOPS},
        "losses": losses(watcher, final, tmp / "recordings", prefix),
        "memory": memory(pids, rss_start, outcome["rss_end"]),
        "bad_payloads": watcher.bad,
        "machine": {"loadavg_start": load_start, "loadavg_end": loadavg()},
    }


def log_tail(tmp: Path, n: int = 30) -> str:
    """The last ``n`` lines the launcher printed."""
    return "\n".join((tmp / "launch.log").read_text(errors="replace").splitlines()[-n:])


def soak(
    seconds: float, progress_s: float, proc: subprocess.Popen, pids: dict[str, int]
) -> dict[str, Any]:
    """Wait ``seconds``, printing ``elapsed / total`` every ``progress_s`` and reading every
    node's RSS every second; stop early if the launch ends (a node failed or finished).

    Returns ``soaked_s``, ``ended_early`` (None, or why) and ``rss_end`` (kB per node: the
    last reading while it was running)."""
    t0 = time.monotonic()
    next_line, next_rss = progress_s, 0.0
    rss_end: dict[str, int | None] = dict.fromkeys(pids)
    ended_early = None
    while (elapsed := time.monotonic() - t0) < seconds:
        if proc.poll() is not None:
            ended_early = f"the launch ended (exit {proc.returncode}) after {elapsed:.1f} s"
            print(f"soak: {ended_early}", flush=True)
            break
        if elapsed >= next_rss:
            for name, pid in pids.items():
                rss_end[name] = rss_kb(pid) or rss_end[name]
            next_rss += 1.0
        if elapsed >= next_line:
            print(f"soak: {elapsed:5.0f} s / {seconds:.0f} s", flush=True)
            next_line += progress_s
        time.sleep(min(0.2, seconds - elapsed))
    else:
        rss_end = {name: rss_kb(pid) or rss_end[name] for name, pid in pids.items()}
        print(f"soak: {seconds:5.0f} s / {seconds:.0f} s, stopping", flush=True)
    return {"soaked_s": round(elapsed, 1), "ended_early": ended_early, "rss_end": rss_end}


def stop(proc: subprocess.Popen) -> int | None:
    """SIGINT the launcher (it stops the nodes in order), SIGKILL it after a timeout."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)
        return None


def us(ns: int) -> float:
    return round(ns / 1e3, 1)


def loop_row(s: Stats | None, first: Stats | None) -> dict[str, Any]:
    """Deadline misses, lateness and jitter of one loop from its last Stats (since the node
    started), and its ticks and misses during the soak (``*_soak``: from ``first``, its Stats
    when the soak began)."""
    if s is None:
        return {"stats": False}
    first = first or s
    return {
        "ticks_soak": s.ticks - first.ticks,
        "overruns_soak": s.overruns - first.overruns,
        "skipped_soak": s.skipped - first.skipped,
        "stats": True,
        "rate_hz": s.rate_hz,
        "ticks": s.ticks,
        "overruns": s.overruns,
        "skipped": s.skipped,
        "late_over_1ms": s.late_ticks,
        "miss_fraction": round(s.overruns / max(1, s.ticks), 6),
        "miss_run_max": s.miss_run_max,
        **{f"lateness_{q}_us": us(getattr(s, f"lateness_{q}_ns")) for q in QUANTILES},
        **{f"jitter_{q}_us": us(getattr(s, f"jitter_{q}_ns")) for q in QUANTILES},
    }


def losses(watcher: Watcher, final: dict[str, Stats], folder: Path, prefix: str) -> dict[str, Any]:
    """Lost messages per (publisher, subscriber, key); ``recordings`` counts the files."""
    rows: dict[str, dict[str, Any]] = {}

    def add(pub: str, sub: str, key: str, lost: int, received: int | None = None) -> None:
        row = rows.setdefault(
            f"{pub}->{sub} {key}", {"from": pub, "to": sub, "key": key, "lost": 0, "received": None}
        )
        row["lost"] += lost
        if received is not None:
            row["received"] = (row["received"] or 0) + received

    sessions = list_sessions(folder, on_error="skip") if folder.is_dir() else []
    for session in sessions:
        for key, n in (session.end_metadata.get("lost") or {}).items():
            rel = key[len(prefix) + 1 :] if key.startswith(prefix + "/") else key
            add(publisher_of(rel), "recorder", rel, int(n))
    for key in watched_keys(Keys(prefix)):
        rel = key[len(prefix) + 1 :]
        add(publisher_of(rel), "recorder", rel, 0)  # every stream, even without a loss
        seen = watcher.received.get(rel, 0)
        add(publisher_of(rel), "bench", rel, watcher.lost.get(rel, 0), seen)
    for node, s in final.items():
        for name, n in s.counters.items():
            if name.startswith("dropped[") and name.endswith("]") and n > 0:
                key = name[len("dropped[") : -1]
                rel = key[len(prefix) + 1 :] if key.startswith(prefix + "/") else key
                add(publisher_of(rel), f"{node} (ring replaced)", rel, int(n))
    return {
        "pairs": sorted(rows.values(), key=lambda r: (r["to"], r["from"], r["key"])),
        "recordings": len(sessions),
        "recordings_complete": sum(s.outcome == "completed" for s in sessions),
    }


def memory(
    pids: dict[str, int], start: dict[str, int | None], end: dict[str, int | None]
) -> dict[str, Any]:
    """RSS (MB) per node at start and end, and its growth."""
    out = {}
    for name, pid in pids.items():
        a, b = start.get(name), end.get(name)
        out[name] = {
            "pid": pid,
            "rss_start_mb": None if a is None else round(a / 1024, 1),
            "rss_end_mb": None if b is None else round(b / 1024, 1),
            "rss_growth_mb": None if a is None or b is None else round((b - a) / 1024, 1),
        }
    return out


LOOP_COLUMNS = [
    Column("loop", "name"),
    Column("ticks"),
    Column("overruns"),
    Column("skipped"),
    Column("miss_run", "miss_run_max"),
    Column("soak_ticks", "ticks_soak"),
    Column("soak_overruns", "overruns_soak"),
    Column("soak_skipped", "skipped_soak"),
    *(Column(f"late_{q}", f"lateness_{q}_us", "{:.1f}") for q in QUANTILES),
    *(Column(f"jit_{q}", f"jitter_{q}_us", "{:.1f}") for q in QUANTILES),
]
LOSS_COLUMNS = [Column("from"), Column("to"), Column("key"), Column("lost"), Column("received")]
MEMORY_COLUMNS = [
    Column("node", "name"),
    Column("pid"),
    Column("rss start MB", "rss_start_mb"),
    Column("rss end MB", "rss_end_mb"),
    Column("growth MB", "rss_growth_mb"),
]


def report_of(data: dict[str, Any]) -> Report:
    out = Report(data)
    out.add_text(
        f"soak of {data['config']['seconds']:g} s ({data['config']['launch_file']}"
        + "".join(f" --set {o}" for o in data["config"].get("overrides", []))
        + "); "
        "loop figures in us, since each node started"
    )
    out.add_table([{"name": n, **r} for n, r in data["loops"].items()], LOOP_COLUMNS)
    out.add_text("")
    out.add_table(data["losses"]["pairs"], LOSS_COLUMNS)
    out.add_text(
        f"recordings: {data['losses']['recordings']} "
        f"({data['losses']['recordings_complete']} complete)",
        "",
    )
    out.add_table([{"name": n, **r} for n, r in data["memory"].items()], MEMORY_COLUMNS)
    m = data["machine"]
    out.add_text(
        f"soaked {data['soaked_s']:g} s; "
        + (data["ended_early"] or "ran to the end")
        + f"; faults: {', '.join(data['faults']) or 'none'}"
    )
    out.add_text(
        f"load average: start {m['loadavg_start']}, end {m['loadavg_end']}; "
        f"launch exit code {data['config']['launch_exit_code']}"
    )
    return out


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=600.0, help="soak duration (s)")
    parser.add_argument(
        "--progress-s", type=float, default=10.0, help="seconds between progress lines"
    )
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="launch-file override, as for lfd launch (repeatable; e.g. slave.watchdog_s=0.5)",
    )  # fmt: skip
    add_json_argument(parser)
    args = parser.parse_args(argv)
    if not 0 < args.seconds <= 24 * 3600:
        parser.error(f"--seconds must be in (0, 86400], got {args.seconds}")
    if not args.progress_s > 0:
        parser.error(f"--progress-s must be > 0, got {args.progress_s}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_soak_") as tmp:
        data = run(args.seconds, Path(tmp), args.progress_s, args.overrides)
    report_of(data).emit(args.json)
    ok = all(r["stats"] for r in data["loops"].values()) and None not in (
        v for m in data["memory"].values() for v in m.values()
    )
    return 0 if ok and data["ended_early"] is None else 1


if __name__ == "__main__":
    sys.exit(main())
