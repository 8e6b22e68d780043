"""Round-trip latency between the benchmark's session and echo node processes over Zenoh.

The benchmark opens the rendezvous session (loopback, multicast off), starts node processes
with ``python -m runtime.bus.node_main`` exactly as the launcher does, and sends ``--count``
:class:`~runtime.bus.messages.MasterPose` pings at ``--rate`` Hz on a fixed-rate loop. Each ping
carries its send time in ``stamp_ns`` (``time.monotonic_ns()``, the same clock in every
process of the host); the echo node decodes, validates and returns it unchanged, and the
benchmark's callback records ``now - stamp_ns`` when the pong arrives, so a round trip
includes two encodes, two decodes with validation and two Zenoh hops on loopback.

Scenarios (``--scenarios``):

- ``raw``: baseline without the node base: a bare Zenoh process whose callback republishes
  the payload bytes at once (no decode, no inbox, no thread hop to a main loop);
- ``echo``: one echo node (defaults of the node base: express publishers, indirect callbacks);
- ``echo_block``: ``echo`` with congestion control ``block`` on both sides (never drops);
- ``echo_batched``: the same without ``express`` on both sides (Zenoh batches for up to 1 ms);
- ``echo_direct_cb``: the echo decodes on Zenoh's network thread (``indirect=False``);
- ``echo_load``: ``echo`` while a ticker node publishes at 1 kHz (a real-time node nearby);
- ``chain2``: ping -> echo A -> echo B -> pong: one more hop, between two node processes that
  found each other by gossip through the rendezvous (their link is direct).

Usage::

    .venv/bin/python tools/bench_roundtrip.py --count 10000 --rate 1000 --json out/rt.json
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from benchlib import Column, Report, add_json_argument

from runtime.bus.messages import MasterPose, MessageError, decode, encode
from runtime.bus.zenoh_config import ZenohSection
from runtime.control.loop import FixedRateLoop

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = ("raw", "echo", "echo_block", "echo_batched", "echo_direct_cb", "echo_load", "chain2")
RESULT_KEYS = (
    "scenario",
    "sent",
    "received",
    "lost",
    "rate_hz",
    "p50_us",
    "p90_us",
    "p99_us",
    "p999_us",
    "max_us",
    "mean_us",
    "send_late_p99_us",
    "loadavg_1min",
)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class NodeProc:
    """One node process started from a spec file, as the launcher starts it."""

    def __init__(self, tmp: Path, spec: dict[str, Any]) -> None:
        self.name = spec["name"]
        path = tmp / f"{self.name}.spec.json"
        path.write_text(json.dumps(spec), encoding="utf-8")
        self.log_path = tmp / f"{self.name}.log"
        self._log = self.log_path.open("wb")
        if spec["kind"] == "raw":
            cmd = [sys.executable, __file__, "--raw-echo", str(path)]
        else:
            cmd = [sys.executable, "-m", "runtime.bus.node_main", "--spec", str(path)]
        self.proc = subprocess.Popen(
            cmd,
            cwd=REPO,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )

    def stop(self) -> int | None:
        """SIGTERM, then SIGKILL after 5 s; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._log.close()
        return self.proc.returncode

    def log(self) -> str:
        """What the node printed."""
        return self.log_path.read_text(encoding="utf-8", errors="replace")


def scenario_nodes(scenario: str) -> list[tuple[str, str, dict[str, Any]]]:
    """``(name, kind, params)`` of the nodes of a scenario; pings go to ``bench/ping``."""
    echo = {"in_key": "bench/ping", "out_key": "bench/pong"}
    if scenario == "raw":
        return [("raw", "raw", {})]
    if scenario == "echo":
        return [("echo", "echo", echo)]
    if scenario == "echo_block":
        return [("echo", "echo", {**echo, "congestion": "block"})]
    if scenario == "echo_batched":
        return [("echo", "echo", {**echo, "express": False})]
    if scenario == "echo_direct_cb":
        return [("echo", "echo", {**echo, "direct_callback": True})]
    if scenario == "echo_load":
        return [
            ("echo", "echo", echo),
            ("load", "ticker", {"rate_hz": 1000.0, "out_key": "bench/load"}),
        ]
    if scenario == "chain2":
        return [
            ("echo_a", "echo", {"in_key": "bench/ping", "out_key": "bench/mid"}),
            ("echo_b", "echo", {"in_key": "bench/mid", "out_key": "bench/pong"}),
        ]
    raise ValueError(f"unknown scenario {scenario!r}; known: {', '.join(SCENARIOS)}")


class Pinger:
    """The benchmark's side: ping publisher, pong subscriber, latency samples by seq."""

    def __init__(
        self, session: zenoh.Session, prefix: str, count: int, express: bool, block: bool
    ) -> None:
        self.rtt_ns = np.full(count, -1, dtype=np.int64)
        self.warmup_pongs = 0
        self.bad = 0
        congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        self._pub = session.declare_publisher(
            f"{prefix}/bench/ping", express=express, congestion_control=congestion
        )
        self._sub = session.declare_subscriber(
            f"{prefix}/bench/pong", zenoh.handlers.Callback(self._on_pong, indirect=True)
        )
        self._first = threading.Event()

    def _on_pong(self, sample: zenoh.Sample) -> None:
        now = time.monotonic_ns()
        try:
            msg = decode(sample.payload.to_bytes(), MasterPose)
        except MessageError:
            self.bad += 1
            return
        if msg.arm == "left":  # warm-up pings
            self.warmup_pongs += 1
            self._first.set()
        elif 0 <= msg.seq < len(self.rtt_ns):
            self.rtt_ns[msg.seq] = now - msg.stamp_ns

    def ping(self, seq: int, warmup: bool = False) -> None:
        """Send one ping stamped now."""
        msg = MasterPose(
            arm="left" if warmup else "right",
            position=(0.01 * (seq % 100), 0.02, 0.03),
            seq=seq,
            stamp_ns=time.monotonic_ns(),
        )
        self._pub.put(encode(msg))

    def wait_first_pong(self, timeout: float) -> bool:
        """Send warm-up pings every 20 ms until one comes back."""
        deadline = time.monotonic() + timeout
        seq = 0
        while time.monotonic() < deadline:
            self.ping(seq, warmup=True)
            seq += 1
            if self._first.wait(0.02):
                return True
        return False

    def close(self) -> None:
        """Undeclare the publisher and the subscriber."""
        self._sub.undeclare()
        self._pub.undeclare()


@contextmanager
def running_nodes(tmp: Path, scenario: str, prefix: str, endpoint: str) -> Iterator[list[NodeProc]]:
    """Start the scenario's nodes; stop them all at the end."""
    procs: list[NodeProc] = []
    zenoh_section = ZenohSection(connect=[endpoint]).to_dict()
    try:
        for name, kind, params in scenario_nodes(scenario):
            spec = {
                "name": name,
                "kind": kind,
                "params": params,
                "prefix": prefix,
                "zenoh": zenoh_section,
                "output_dir": str(tmp),
                "log_level": "WARNING",
            }
            procs.append(NodeProc(tmp, spec))
        yield procs
    finally:
        for proc in procs:
            code = proc.stop()
            if code not in (0, None):
                print(f"warning: node {proc.name} exited {code}:\n{proc.log()}", file=sys.stderr)


def wait_alive(session: zenoh.Session, prefix: str, names: list[str], procs: list[NodeProc],
               timeout: float) -> None:  # fmt: skip
    """Block until every node's liveliness token is seen (RuntimeError on timeout or exit)."""
    seen: set[str] = set()
    lock = threading.Lock()

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            with lock:
                seen.add(str(sample.key_expr).rsplit("/", 1)[-1])

    sub = session.liveliness().declare_subscriber(f"{prefix}/alive/*", on_token, history=True)
    try:
        deadline = time.monotonic() + timeout
        while True:
            with lock:
                if set(names) <= seen:
                    return
            for proc in procs:
                if proc.proc.poll() is not None:
                    raise RuntimeError(f"node {proc.name} exited early:\n{proc.log()}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"nodes not alive after {timeout} s: {set(names) - seen}")
            time.sleep(0.01)
    finally:
        sub.undeclare()


def run_scenario(scenario: str, count: int, rate_hz: float, tmp: Path) -> dict[str, Any]:
    """Measure ``count`` round trips of one scenario; return one result row."""
    prefix = f"bench_rt_{os.getpid()}_{scenario}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(ZenohSection(listen=[endpoint]).to_zenoh_config()) as session:
        names = [n for n, _, _ in scenario_nodes(scenario)]
        with running_nodes(tmp, scenario, prefix, endpoint) as procs:
            wait_alive(session, prefix, names, procs, timeout=30.0)
            pinger = Pinger(
                session,
                prefix,
                count,
                express=scenario != "echo_batched",
                block=scenario == "echo_block",
            )
            try:
                if not pinger.wait_first_pong(timeout=15.0):
                    raise RuntimeError(f"{scenario}: no pong within 15 s")
                # Pure sleep, no spin: a spinning sender holds the GIL and delays the pong callback.
                loop = FixedRateLoop(rate_hz, spin_us=0, name=f"ping_{scenario}")
                for _ in range(50):  # settle links and caches
                    loop.wait()
                    pinger.ping(0, warmup=True)
                loop.reset_stats()
                for seq in range(count):
                    loop.wait()
                    pinger.ping(seq)
                deadline = time.monotonic() + 2.0
                while (pinger.rtt_ns < 0).any() and time.monotonic() < deadline:
                    time.sleep(0.01)
                send_late_p99 = loop.stats().lateness_p99_ns
            finally:
                pinger.close()
    return summarise(scenario, pinger.rtt_ns, rate_hz, send_late_p99)


def summarise(scenario: str, rtt_ns: np.ndarray, rate_hz: float, send_late_ns: int) -> dict:
    """Percentiles in microseconds over the round trips that came back."""
    got = rtt_ns[rtt_ns >= 0] / 1e3
    row: dict[str, Any] = {
        "scenario": scenario,
        "sent": int(rtt_ns.size),
        "received": int(got.size),
        "lost": int(rtt_ns.size - got.size),
        "rate_hz": rate_hz,
        "send_late_p99_us": round(send_late_ns / 1e3, 1),
        "loadavg_1min": round(os.getloadavg()[0], 2),
    }
    if got.size:
        q = np.percentile(got, [50, 90, 99, 99.9])
        row.update(
            p50_us=round(float(q[0]), 1),
            p90_us=round(float(q[1]), 1),
            p99_us=round(float(q[2]), 1),
            p999_us=round(float(q[3]), 1),
            max_us=round(float(got.max()), 1),
            mean_us=round(float(got.mean()), 1),
        )
    else:
        row.update({k: None for k in ("p50_us", "p90_us", "p99_us", "p999_us", "max_us")})
        row["mean_us"] = None
    return row


COLUMNS = [
    Column(name)
    for name in (
        "scenario", "sent", "lost", "p50_us", "p90_us", "p99_us", "p999_us", "max_us",
        "send_late_p99_us",
    )
]  # fmt: skip


def raw_echo(spec_path: Path) -> int:
    """The ``raw`` baseline process: republish every ping's bytes from the callback."""
    spec = json.loads(spec_path.read_text(encoding="utf-8"))
    prefix = spec["prefix"]
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    conf = ZenohSection.from_dict(spec["zenoh"]).to_zenoh_config()
    with zenoh.open(conf) as session:
        pub = session.declare_publisher(f"{prefix}/bench/pong", express=True)
        sub = session.declare_subscriber(
            f"{prefix}/bench/ping", lambda sample: pub.put(sample.payload)
        )
        token = session.liveliness().declare_token(f"{prefix}/alive/{spec['name']}")
        while not stop.wait(0.2):
            pass
        token.undeclare()
        sub.undeclare()
        pub.undeclare()
    return 0


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=10_000, help="round trips per scenario")
    parser.add_argument("--rate", type=float, default=1000.0, help="pings per second")
    parser.add_argument(
        "--scenarios",
        default=",".join(SCENARIOS),
        help=f"comma-separated, from {', '.join(SCENARIOS)}",
    )
    add_json_argument(parser)
    parser.add_argument("--raw-echo", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.raw_echo is not None:
        return args
    if args.count < 1:
        parser.error(f"--count must be >= 1, got {args.count}")
    if not 0 < args.rate <= 20_000:
        parser.error(f"--rate must be in (0, 20000], got {args.rate}")
    args.scenarios = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    unknown = [s for s in args.scenarios if s not in SCENARIOS]
    if unknown or not args.scenarios:
        parser.error(f"unknown scenario(s) {unknown}; known: {', '.join(SCENARIOS)}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.raw_echo is not None:
        return raw_echo(args.raw_echo)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_rt_") as tmp:
        for scenario in args.scenarios:
            rows.append(run_scenario(scenario, args.count, args.rate, Path(tmp)))
            print(f"done {scenario}", file=sys.stderr)
    data = {"benchmark": "roundtrip", "count": args.count, "rate_hz": args.rate, "rows": rows}
    out = Report(data, zenoh=getattr(zenoh, "__version__", None))
    out.add_table(rows, COLUMNS)
    out.emit(args.json)
    return 0 if all(r["received"] > 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
