"""Recorder throughput with nothing lost, where the time goes, and the loss window of a kill -9.

Scenarios (``--scenarios``, all by default):

- ``write_chunked``, ``write_unchunked``, ``write_lz4``: the pure writer without the bus:
  ``--count`` pre-encoded MasterPose payloads (158-byte msgpack maps, two keys) through
  :class:`runtime.recording.SessionWriter` with ``maybe_flush`` after every message (as the
  recorder does), then read back with :func:`runtime.recording.read_session` (through the
  mcap package's indexed reader) and by the recovery scanner; the row also gives those read
  rates and the file size.
- ``peek``: :func:`runtime.recording.peek_header` alone (the publish-time peek of each message).
- ``callback``: what the recorder's Zenoh callback does per sample, in-process, without Zenoh
  (build a :class:`runtime.bus.node.RawSample`, push it into a FIFO
  :class:`runtime.bus.node.RawInbox`).
- ``raw_sub``: the ceiling of the bus path: a bare subscriber process with exactly the
  recorder's callback and a loop that drains the queue but writes nothing.
- ``bus_batched``, ``bus_unchunked``, ``bus_express``: the real thing: a recorder node process
  (``python -m runtime.bus.node_main``, record-everything mode; ``bus_unchunked`` with
  ``chunked = false``) receives ``--count`` payloads published as fast as possible by the
  benchmark's own session (congestion control ``block``, so nothing is dropped at the
  sender; Zenoh batching on, or off for ``bus_express``), or at ``--rate`` Hz. The rate is messages
  written / (time the recorder's Stats first report them all - first send); the file is then
  read back and every sequence number checked.
- ``crash``: ``--crash-runs`` times: the recorder records a demonstration of MasterPose at
  ``--crash-rate`` Hz and is killed with SIGKILL after 1 s; the loss window is the time
  between the kill and the stamp of the last recovered message (with no gap before it).

Usage::

    .venv/bin/python tools/bench_recorder.py --count 200000 --json out/bench_recorder.json
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import zenoh
from benchlib import Column, Report, add_json_argument

from runtime.bus.keys import Keys
from runtime.bus.messages import MasterPose, SessionEvent, Stats, decode, encode
from runtime.bus.node import RawInbox, RawSample
from runtime.bus.zenoh_config import ZenohSection
from runtime.recording import SessionWriter, peek_header, read_session

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = (
    "write_chunked",
    "write_unchunked",
    "write_lz4",
    "peek",
    "callback",
    "raw_sub",
    "bus_batched",
    "bus_unchunked",
    "bus_express",
    "crash",
)
COLUMNS = [
    Column("scenario"),
    Column("count"),
    Column("recorded"),
    Column("lost"),
    Column("rate_msg_s", fmt="{:,.0f}"),
    Column("us_per_msg", fmt="{:.2f}"),
    Column("notes", align="<"),
]


def payloads(count: int) -> list[tuple[str, bytes]]:
    """``count`` encoded MasterPose payloads alternating over two keys ``bench/master/<arm>``
    (relative to a prefix), seq = index per key."""
    out = []
    stamp = time.monotonic_ns()
    for i in range(count):
        arm = ("right", "left")[i % 2]
        msg = MasterPose(arm=arm, position=(i * 1e-6, 0.01, -0.02), grip=0.2)
        out.append((f"bench/master/{arm}", encode(msg.stamped(i // 2, stamp + i))))
    return out


def loadavg() -> float:
    return os.getloadavg()[0]


# -- without the bus --------------------------------------------------------------------------


def run_writer(scenario: str, count: int, tmp: Path) -> dict[str, Any]:
    """The pure writer: write ``count`` messages, read them back indexed and by scanning."""
    data = payloads(count)
    kw = {
        "write_chunked": {"chunked": True},
        "write_unchunked": {"chunked": False},
        "write_lz4": {"chunked": True, "compression": "lz4"},
    }[scenario]
    path = tmp / f"{scenario}.mcap"
    w = SessionWriter(path, {"bench": scenario}, overwrite=True, **kw)
    rx = time.monotonic_ns()
    t0 = time.perf_counter()
    for i, (key, payload) in enumerate(data):
        w.write(key, payload, rx + i)
        w.maybe_flush()
    w.close()
    write_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    recorded = sum(1 for _ in read_session(path).messages())
    read_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    scanned = sum(1 for _ in read_session(path, scan=True).messages())
    scan_s = time.perf_counter() - t0
    size = path.stat().st_size
    return {
        "scenario": scenario,
        "count": count,
        "recorded": recorded,
        "lost": count - min(recorded, scanned),
        "rate_msg_s": count / write_s,
        "us_per_msg": 1e6 * write_s / count,
        "read_msg_s": recorded / read_s,
        "scan_msg_s": scanned / scan_s,
        "file_mb": size / 1e6,
        "bytes_per_msg": size / count,
        "notes": f"read {recorded / read_s:,.0f}/s, scan {scanned / scan_s:,.0f}/s, "
        f"{size / count:.0f} B/msg",
    }


def run_peek(count: int) -> dict[str, Any]:
    """``peek_header`` on ``count`` payloads."""
    data = [p for _, p in payloads(min(count, 50_000))]
    n = 0
    t0 = time.perf_counter()
    while n < count:
        for p in data:
            peek_header(p)
        n += len(data)
    dt = time.perf_counter() - t0
    return _component("peek", n, dt, "fast path (canonical field order)")


def run_callback(count: int) -> dict[str, Any]:
    """The recorder callback's work per sample without Zenoh: RawSample + FIFO push."""
    data = payloads(min(count, 50_000))
    inbox = RawInbox("bench/**", "fifo", threading.Event())
    n = 0
    t0 = time.perf_counter()
    while n < count:
        for key, p in data:
            inbox._push(RawSample(key, p, time.monotonic_ns()))
        n += len(data)
        inbox.drain()
    dt = time.perf_counter() - t0
    return _component("callback", n, dt, "RawSample + RawInbox._push, no Zenoh")


def _component(name: str, n: int, dt: float, notes: str) -> dict[str, Any]:
    return {
        "scenario": name,
        "count": n,
        "recorded": None,
        "lost": None,
        "rate_msg_s": n / dt,
        "us_per_msg": 1e6 * dt / n,
        "notes": notes,
    }


# -- processes on the bus ---------------------------------------------------------------------


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class Proc:
    """A process whose output goes to a log file; stopped with SIGTERM then SIGKILL."""

    def __init__(self, cmd: list[str], log_path: Path) -> None:
        self.log_path = log_path
        self._log = log_path.open("wb")
        self.proc = subprocess.Popen(
            cmd, cwd=REPO, stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT
        )

    def stop(self, timeout: float = 20.0) -> int:
        """SIGTERM, wait, then SIGKILL; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._log.close()
        return self.proc.returncode

    def log(self) -> str:
        return self.log_path.read_text(encoding="utf-8", errors="replace")


class Bench:
    """The benchmark's session (the rendezvous), its Stats watch and the recorder process."""

    def __init__(self, tmp: Path, name: str) -> None:
        self.tmp = tmp
        self.prefix = f"bench_rec_{os.getpid()}_{name}"
        self.keys = Keys(self.prefix)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.session = zenoh.open(ZenohSection(listen=[self.endpoint]).to_zenoh_config())
        self.alive: set[str] = set()
        self.stats: list[tuple[int, Stats]] = []
        self._lock = threading.Lock()
        self._entities: list[Any] = [
            self.session.liveliness().declare_subscriber(
                f"{self.prefix}/alive/*", self._on_token, history=True
            ),
            self.session.declare_subscriber(self.keys.stats_all(), self._on_stats),
        ]

    def _on_token(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(name)
            else:
                self.alive.discard(name)

    def _on_stats(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.stats.append((time.monotonic_ns(), decode(sample.payload.to_bytes(), Stats)))

    def counter(self, name: str) -> tuple[int, int]:
        """(arrival time, value) of ``name`` in the last Stats (0, 0 before any)."""
        with self._lock:
            if not self.stats:
                return 0, 0
            t, s = self.stats[-1]
            return t, s.counters.get(name, 0)

    def start_recorder(self, params: dict[str, Any]) -> Proc:
        spec = {
            "name": "rec",
            "kind": "recorder",
            "params": params,
            "prefix": self.prefix,
            "zenoh": ZenohSection(connect=[self.endpoint]).to_dict(),
            "output_dir": str(self.tmp),
            "log_level": "WARNING",
            "heartbeat_hz": 20.0,
        }
        path = self.tmp / f"{self.prefix}.spec.json"
        path.write_text(json.dumps(spec), encoding="utf-8")
        cmd = [sys.executable, "-m", "runtime.bus.node_main", "--spec", str(path)]
        proc = Proc(cmd, self.tmp / f"{self.prefix}.rec.log")
        self.wait_alive("rec", proc)
        return proc

    def wait_alive(self, name: str, proc: Proc, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while name not in self.alive:
            if proc.proc.poll() is not None:
                raise RuntimeError(f"{name} exited early:\n{proc.log()}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"{name} not alive after {timeout} s:\n{proc.log()}")
            time.sleep(0.01)

    def publisher(self, key: str, express: bool) -> zenoh.Publisher:
        pub = self.session.declare_publisher(
            key, express=express, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._entities.append(pub)
        return pub

    def close(self) -> None:
        for entity in self._entities:
            with contextlib.suppress(Exception):
                entity.undeclare()
        self.session.close()


def publish(pubs: dict[str, zenoh.Publisher], data: list[tuple[str, bytes]], rate: float) -> int:
    """Put every payload (paced at ``rate`` Hz if > 0); return the first send time (ns)."""
    t0 = time.monotonic_ns()
    if rate <= 0:
        for key, payload in data:
            pubs[key].put(payload)
        return t0
    period = int(1e9 / rate)
    for i, (key, payload) in enumerate(data):
        target = t0 + i * period
        while (now := time.monotonic_ns()) < target:
            if target - now > 200_000:
                time.sleep((target - now) / 2e9)
        pubs[key].put(payload)
    return t0


def run_bus(scenario: str, count: int, rate: float, tmp: Path) -> dict[str, Any]:
    """A recorder node process records ``count`` messages published by this process."""
    bench = Bench(tmp, scenario)
    out_dir = tmp / scenario
    try:
        params = {"split_on_events": False, "keys": ["bench/**"], "out_dir": str(out_dir)}
        if scenario == "bus_unchunked":
            params["chunked"] = False
        rec = bench.start_recorder(params)
        try:
            express = scenario == "bus_express"
            data = [(f"{bench.prefix}/{k}", p) for k, p in payloads(count)]
            pubs = {k: bench.publisher(k, express) for k in {k for k, _ in data}}
            t0 = publish(pubs, data, rate)
            t_sent = time.monotonic_ns()
            done_ns = wait_written(bench, count)
            code = rec.stop()
        finally:
            if rec.proc.poll() is None:
                rec.stop()
        if code != 0:
            raise RuntimeError(f"recorder exited {code}:\n{rec.log()}")
        session = read_session(out_dir / "session.mcap")
        seqs: dict[str, set[int]] = {}
        for m in session.decoded(f"{bench.prefix}/bench/**"):
            seqs.setdefault(m.key, set()).add(m.message.seq)
        recorded = sum(len(s) for s in seqs.values())
        lost = count - recorded
        elapsed = (done_ns - t0) / 1e9 if done_ns else float("nan")
        stats = session.key_stats()
        first = min(s.first_ns for s in stats.values())
        last = max(s.last_ns for s in stats.values())
        return {
            "scenario": scenario,
            "count": count,
            "recorded": recorded,
            "lost": lost,
            "rate_msg_s": count / elapsed if done_ns else 0.0,
            "us_per_msg": 1e6 * elapsed / count if done_ns else None,
            "publish_msg_s": count / ((t_sent - t0) / 1e9),
            "receive_msg_s": (recorded - 1) / ((last - first) / 1e9) if last > first else None,
            "target_rate_hz": rate,
            "file_mb": session.size_bytes / 1e6,
            "loadavg_1min": loadavg(),
            "notes": f"publish {count / ((t_sent - t0) / 1e9):,.0f}/s, "
            f"received {(recorded - 1) / max((last - first) / 1e9, 1e-9):,.0f}/s"
            + ("" if rate <= 0 else f", paced at {rate:,.0f} Hz"),
        }
    finally:
        bench.close()


def wait_written(bench: Bench, count: int, stall_s: float = 5.0) -> int | None:
    """Arrival time of the first Stats with ``recorder.written >= count`` (None if it stalls)."""
    last_value, last_change = -1, time.monotonic()
    while True:
        t, value = bench.counter("recorder.written")
        if value >= count:
            return t
        if value != last_value:
            last_value, last_change = value, time.monotonic()
        elif time.monotonic() - last_change > stall_s:
            return None
        time.sleep(0.005)


def run_raw_sub(count: int, tmp: Path) -> dict[str, Any]:
    """The ceiling: a bare subscriber process with the recorder's callback, writing nothing."""
    bench = Bench(tmp, "raw_sub")
    try:
        out = tmp / "raw_sub.json"
        cmd = [
            sys.executable, __file__, "--raw-sub", bench.endpoint, bench.prefix,
            str(count), str(out),
        ]  # fmt: skip
        proc = Proc(cmd, tmp / "raw_sub.log")
        try:
            bench.wait_alive("raw", proc)
            data = [(f"{bench.prefix}/{k}", p) for k, p in payloads(count)]
            pubs = {k: bench.publisher(k, express=False) for k in {k for k, _ in data}}
            t0 = publish(pubs, data, 0.0)
            t_sent = time.monotonic_ns()
            proc.proc.wait(timeout=120)
        finally:
            proc.stop()
        result = json.loads(out.read_text())
        elapsed = (result["done_ns"] - t0) / 1e9
        return {
            "scenario": "raw_sub",
            "count": count,
            "recorded": result["got"],
            "lost": count - result["got"],
            "rate_msg_s": result["got"] / elapsed,
            "us_per_msg": 1e6 * elapsed / max(result["got"], 1),
            "publish_msg_s": count / ((t_sent - t0) / 1e9),
            "loadavg_1min": loadavg(),
            "notes": f"publish {count / ((t_sent - t0) / 1e9):,.0f}/s, callback + drain only",
        }
    finally:
        bench.close()


def raw_sub(endpoint: str, prefix: str, count: int, out: Path) -> int:
    """The ``raw_sub`` process: Node.subscribe_raw's callback, a draining loop, no writing."""
    stopping = threading.Event()
    conf = ZenohSection(connect=[endpoint]).to_zenoh_config()
    with zenoh.open(conf) as session:
        inbox = RawInbox(f"{prefix}/bench/**", "fifo", stopping)

        def on_sample(sample: zenoh.Sample) -> None:
            inbox._push(
                RawSample(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic_ns())
            )

        sub = session.declare_subscriber(inbox.key, on_sample)
        token = session.liveliness().declare_token(f"{prefix}/alive/raw")
        got, idle_since = 0, time.monotonic()
        while got < count and time.monotonic() - idle_since < 10.0:
            first = inbox.get(0.02)
            batch = inbox.drain()
            n = len(batch) + (first is not None)
            if n:
                got += n
                idle_since = time.monotonic()
        done = time.monotonic_ns()
        out.write_text(json.dumps({"got": got, "done_ns": done}))
        token.undeclare()
        sub.undeclare()
    return 0


def run_crash(runs: int, rate: float, tmp: Path) -> dict[str, Any]:
    """kill -9 the recorder 1 s into a demonstration streamed at ``rate`` Hz; the loss window."""
    losses: list[float] = []
    rx_lags: list[float] = []
    unflushed: list[float] = []
    gaps = recovered = 0
    for run in range(runs):
        bench = Bench(tmp, f"crash{run}")
        out_dir = tmp / f"crash{run}"
        try:
            rec = bench.start_recorder({"out_dir": str(out_dir)})
            try:
                key = bench.keys.master_measured_cp("right")
                ev = bench.publisher(bench.keys.session_event(), express=True)
                pose = bench.publisher(key, express=True)
                ev.put(encode(SessionEvent(event="demo_start", demo_index=run)))
                kill_ns = stream_and_kill(pose, rec, rate)
                rec.proc.wait(timeout=10)
                rec.stop()
            finally:
                if rec.proc.poll() is None:
                    rec.stop()
            session = read_session(next(out_dir.glob("*.mcap")))
            decoded = list(session.decoded(key))
            seqs = [m.message.seq for m in decoded]
            gaps += int(seqs != list(range(len(seqs))))
            recovered += len(decoded)
            if not decoded:
                losses.append(float("inf"))
                continue
            last = decoded[-1]
            losses.append((kill_ns - last.message.stamp_ns) / 1e6)
            # Of that window: the time the last message took to reach the recorder, and the
            # time since it arrived (not yet flushed when the kill came).
            rx_lags.append((last.log_time_ns - last.message.stamp_ns) / 1e6)
            unflushed.append((kill_ns - last.log_time_ns) / 1e6)
        finally:
            bench.close()
    return {
        "scenario": "crash",
        "count": runs,
        "recorded": recovered,
        "lost": gaps,
        "rate_msg_s": rate,
        "us_per_msg": None,
        "loss_ms_max": max(losses),
        "loss_ms_mean": sum(losses) / len(losses),
        "loss_ms": losses,
        "last_rx_lag_ms": rx_lags,
        "unflushed_ms": unflushed,
        "loadavg_1min": loadavg(),
        "notes": f"{runs} kill -9 at {rate:.0f} Hz: loss window max {max(losses):.1f} ms, "
        f"mean {sum(losses) / len(losses):.1f} ms (of which since reception: max "
        f"{max(unflushed, default=0):.1f} ms); lost = runs with a gap",
    }


def stream_and_kill(pose: zenoh.Publisher, rec: Proc, rate: float) -> int:
    """Publish MasterPose at ``rate`` Hz for 1.3 s, SIGKILL ``rec`` at 1 s; the kill time."""
    period = int(1e9 / rate)
    n_kill, n_total = int(rate), int(1.3 * rate)
    t0 = time.monotonic_ns()
    kill_ns = 0
    for i in range(n_total):
        target = t0 + i * period
        while (now := time.monotonic_ns()) < target:
            time.sleep(min(0.0005, (target - now) / 1e9))
        if i == n_kill:
            kill_ns = time.monotonic_ns()
            os.kill(rec.proc.pid, signal.SIGKILL)
        pose.put(encode(MasterPose(arm="right", position=(i * 1e-6, 0.0, 0.0)).stamped(i)))
    return kill_ns


# -- report -----------------------------------------------------------------------------------


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=200_000, help="messages per scenario")
    parser.add_argument(
        "--rate", type=float, default=0.0, help="bus publish rate in Hz (0 = as fast as possible)"
    )
    parser.add_argument("--crash-runs", type=int, default=3, help="kill -9 repetitions")
    parser.add_argument("--crash-rate", type=float, default=1000.0, help="Hz during the crash")
    parser.add_argument(
        "--scenarios", default=",".join(SCENARIOS), help=f"comma-separated, from {SCENARIOS}"
    )
    add_json_argument(parser)
    parser.add_argument("--raw-sub", nargs=4, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.raw_sub is not None:
        return args
    if args.count < 10:
        parser.error(f"--count must be >= 10, got {args.count}")
    if args.rate < 0 or args.crash_rate <= 0 or args.crash_runs < 1:
        parser.error("--rate must be >= 0, --crash-rate > 0 and --crash-runs >= 1")
    args.scenarios = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    unknown = [s for s in args.scenarios if s not in SCENARIOS]
    if unknown or not args.scenarios:
        parser.error(f"unknown scenario(s) {unknown}; known: {', '.join(SCENARIOS)}")
    return args


def run_scenario(scenario: str, args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    if scenario.startswith("write_"):
        return run_writer(scenario, args.count, tmp)
    if scenario == "peek":
        return run_peek(args.count)
    if scenario == "callback":
        return run_callback(args.count)
    if scenario == "raw_sub":
        return run_raw_sub(args.count, tmp)
    if scenario.startswith("bus_"):
        return run_bus(scenario, args.count, args.rate, tmp)
    return run_crash(args.crash_runs, args.crash_rate, tmp)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.raw_sub is not None:
        endpoint, prefix, count, out = args.raw_sub
        return raw_sub(endpoint, prefix, int(count), Path(out))
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_rec_") as tmp:
        for scenario in args.scenarios:
            rows.append(run_scenario(scenario, args, Path(tmp)))
            print(f"done {scenario}", file=sys.stderr)
    data = {"benchmark": "recorder", "count": args.count, "rate_hz": args.rate, "rows": rows}
    out = Report(data)
    out.add_table(rows, COLUMNS)
    out.emit(args.json)
    return 0 if all(r.get("lost") in (0, None) for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
