"""Helpers for tests with real node processes on loopback: free ports, spec files, a
rendezvous/observer session, node processes that are always cleaned up, waits on conditions.

Import it from a test module in ``tests/integration`` (``from node_procs import ...``).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from runtime.bus.messages import Message, decode
from runtime.bus.zenoh_config import ZenohSection

REPO = Path(__file__).resolve().parents[2]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def wait_until(cond: Callable[[], Any], timeout: float, what: str = "condition") -> Any:
    """Poll ``cond`` every 10 ms until it returns a truthy value; AssertionError on timeout."""
    deadline = time.monotonic() + timeout
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.01)


def stop_process(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """SIGTERM ``proc`` and wait up to ``timeout`` s; then SIGKILL it (and wait 10 s more)."""
    proc.terminate()
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)


class Bus:
    """A test-side Zenoh session: the rendezvous the nodes connect to, and an observer.

    Parameters
    ----------
    prefix : str
        Key prefix of the test (use a fresh one per test).
    """

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.session = zenoh.open(ZenohSection(listen=[self.endpoint]).to_zenoh_config())
        self._lock = threading.Lock()
        self.tokens: dict[str, list[str]] = {}
        self._entities: list[Any] = [
            self.session.liveliness().declare_subscriber(
                f"{prefix}/alive/*", self._on_token, history=True
            )
        ]

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.tokens.setdefault(str(sample.key_expr), []).append(str(sample.kind))

    def token_events(self, node: str) -> list[str]:
        """``["SampleKind.PUT", "SampleKind.DELETE", ...]`` seen for ``node``'s token."""
        with self._lock:
            return list(self.tokens.get(f"{self.prefix}/alive/{node}", []))

    def is_alive(self, node: str) -> bool:
        """The token of ``node`` was declared and not yet undeclared."""
        events = self.token_events(node)
        return bool(events) and events[-1].endswith("PUT")

    def collect(self, key: str, msg_type: type[Message] | None = None) -> list[Any]:
        """Subscribe to ``key``; return the list that the decoded messages are appended to."""
        out: list[Any] = []

        def on_sample(sample: zenoh.Sample) -> None:
            payload = sample.payload.to_bytes()
            out.append(decode(payload, msg_type) if msg_type is not None else payload)

        self._entities.append(self.session.declare_subscriber(key, on_sample))
        return out

    def publisher(self, key: str, block: bool = False) -> zenoh.Publisher:
        """A raw publisher on ``key`` (bytes in, no checks); ``block``: congestion control
        BLOCK (nothing dropped when the link is congested), else Zenoh's default DROP."""
        congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        pub = self.session.declare_publisher(key, express=True, congestion_control=congestion)
        self._entities.append(pub)
        return pub

    def node_zenoh(self) -> dict[str, Any]:
        """The ``zenoh`` section of a node spec: loopback, connecting to this rendezvous."""
        return ZenohSection(connect=[self.endpoint]).to_dict()

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        for entity in self._entities:
            with contextlib.suppress(Exception):
                entity.undeclare()
        self._entities.clear()
        if not self.session.is_closed():
            self.session.close()


class NodeProcess:
    """One ``python -m runtime.bus.node_main`` process; its stderr goes to a file.

    Parameters
    ----------
    tmp : Path
        Folder for the spec and the log.
    name, kind : str
        Node name and kind.
    params : dict
        The kind's parameters.
    bus : Bus
        The rendezvous (prefix and connect endpoint).
    heartbeat_hz : float
        Heartbeat and stats rate (faster than 1 Hz keeps tests short).
    """

    def __init__(
        self,
        tmp: Path,
        name: str,
        kind: str,
        params: dict[str, Any] | None,
        bus: Bus,
        heartbeat_hz: float = 20.0,
        spec_extra: dict[str, Any] | None = None,
    ) -> None:
        self.name = name
        self.spec_path = tmp / f"{name}.spec.json"
        self.log_path = tmp / f"{name}.log"
        spec = {
            "name": name,
            "kind": kind,
            "params": params or {},
            "prefix": bus.prefix,
            "zenoh": bus.node_zenoh(),
            "output_dir": str(tmp),
            "log_level": "INFO",
            "heartbeat_hz": heartbeat_hz,
            **(spec_extra or {}),
        }
        self.spec_path.write_text(json.dumps(spec, indent=2), encoding="utf-8")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self._log_file = self.log_path.open("wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "runtime.bus.node_main", "--spec", str(self.spec_path)],
            cwd=REPO,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=self._log_file,
            stderr=subprocess.STDOUT,
        )

    def log(self) -> str:
        """The process's output so far."""
        return self.log_path.read_text(encoding="utf-8", errors="replace")

    def signal(self, signum: int) -> None:
        """Send ``signum`` to the process."""
        self.proc.send_signal(signum)

    def wait(self, timeout: float) -> int:
        """Wait for the exit code (AssertionError with the log on timeout)."""
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(
                f"{self.name} still running after {timeout} s; log:\n{self.log()}"
            ) from None

    def kill(self) -> None:
        """Stop the process whatever its state (SIGTERM, then SIGKILL); close the log."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._log_file.close()


def run_lfd(*args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    """Run ``lfd ARGS...`` in a fresh interpreter (as a user would); output captured."""
    return subprocess.run(
        [sys.executable, "-m", "runtime.cli.main", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
