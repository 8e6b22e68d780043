"""The Rerun bridge node (kind ``rerun``): the bus into an ``.rrd`` file or a live viewer.

A thin shell around :class:`runtime.nodes.rerun_core.RerunCore` (what is shown, where, how it
is decimated) and :mod:`runtime.nodes.rerun_sink` (the recording stream and its blueprint).
Headless by default: it writes ``out`` (default ``<system output>/rerun/bus.rrd``); ``connect``
also streams to a viewer (``rerun+http://127.0.0.1:9876/proxy`` for ``rerun`` started
with its defaults); ``save = false`` with ``connect`` streams only.

It never slows a 1 kHz loop:

- The high-rate keys (master poses, setpoints, measured states: up to 1 kHz per arm) are
  subscribed with Zenoh's own ring channel of one sample, so no Python code runs per
  sample; the node's loop takes the newest sample of each key at ``max_rate_hz`` and only
  those are decoded (decimation before decoding).
- The rare keys (Stats, faults, session events, operating states, trajectories, plans) go
  through FIFO queues: none is lost.
- Rows are batched: every ``flush_interval_s`` one ``send_columns`` per entity.

Counters (in Stats): ``rerun.decoded`` samples decoded, ``rerun.rows`` rows sent,
``rerun.flushes``, ``rerun.decimated`` dropped by the core's decimation, ``rerun.ignored``
messages not shown (heartbeats), and the base ``rejected.*`` for payloads that do not decode.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any, ClassVar

import msgspec
import zenoh
from msgspec import Meta

from runtime.bus.messages import ARMS, MessageError
from runtime.bus.node import Node, RawInbox

RARE_KEYS = (
    "stats/*",
    "fault/*",
    "session/event",
    "*/operating_state",
    "interpolator/move_cp",
    "planner/plans",
)
"""Keys (under the prefix) queued in FIFO order, nothing dropped."""


def high_rate_keys(prefix: str) -> list[str]:
    """The concrete high-rate keys: master and slave streams of both arms."""
    keys = []
    for arm in ARMS:
        keys.append(f"{prefix}/master/{arm}/measured_cp")
        for tail in ("servo_cp", "setpoint_cp", "measured_cp"):
            keys.append(f"{prefix}/slave/{arm}/{tail}")
    return keys


class RerunParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of :class:`RerunBridgeNode`."""

    out: Annotated[
        Path | None, Meta(description="the .rrd file (default <system output>/rerun/bus.rrd)")
    ] = None
    save: Annotated[bool, Meta(description="write the .rrd file")] = True
    connect: Annotated[
        str | None,
        Meta(description="gRPC URL of a live viewer, e.g. rerun+http://127.0.0.1:9876/proxy"),
    ] = None
    max_rate_hz: Annotated[
        float, Meta(ge=1.0, le=1000.0, description="rows per second per high-rate stream")
    ] = 50.0
    flush_interval_s: Annotated[
        float, Meta(ge=0.01, le=5.0, description="send the batched rows this often")
    ] = 0.25
    right_port: Annotated[
        tuple[float, float, float] | None,
        Meta(description="right port (m) for the shaft; default estimated from the tips"),
    ] = None
    left_port: Annotated[
        tuple[float, float, float] | None,
        Meta(description="left port (m) for the shaft; default estimated from the tips"),
    ] = None

    def __post_init__(self) -> None:
        if not self.save and self.connect is None:
            raise ValueError("save = false needs connect (a viewer address), else nothing is shown")
        if self.connect is not None and not self.connect.startswith(
            ("rerun://", "rerun+http://", "rerun+https://")
        ):
            raise ValueError(
                f"connect: expected rerun+http://HOST:PORT/proxy, got {self.connect!r}"
            )


class RerunBridgeNode(Node):
    """Log the bus to Rerun (see the module docstring)."""

    kind: ClassVar[str] = "rerun"
    Params: ClassVar[type] = RerunParams
    params: RerunParams

    def setup(self) -> None:
        """Open the recording stream and declare the subscriptions."""
        from runtime.nodes.rerun_core import RerunCore
        from runtime.nodes.rerun_sink import open_stream

        p = self.params
        ports = {a: v for a, v in (("right", p.right_port), ("left", p.left_port)) if v}
        self.core = RerunCore(self.keys.prefix, max_rate_hz=p.max_rate_hz, ports=ports)
        self.path = self._resolve_out() if p.save else None
        self.rec = open_stream(
            "lfd-" + (self.context.system_name or self.keys.prefix).replace("/", "-"),
            path=self.path,
            connect=p.connect,
        )
        session = self._require_session()
        self.rings: list[tuple[str, Any]] = [
            (key, session.declare_subscriber(key, zenoh.handlers.RingChannel(1)))
            for key in high_rate_keys(self.keys.prefix)
        ]
        self.queues: list[RawInbox] = [self.subscribe_raw(self.key(k), "fifo") for k in RARE_KEYS]
        self._n = {"decoded": 0, "rows": 0, "flushes": 0}
        self.log.info(
            "logging %s to %s%s at up to %.0f rows/s per stream",
            self.keys.all(),
            self.path or "",
            f" and {p.connect}" if p.connect else "",
            p.max_rate_hz,
        )

    def _resolve_out(self) -> Path:
        out = self.params.out
        base = Path(self.context.output_dir)
        if out is None:
            return (base / "rerun" / "bus.rrd").resolve()
        return (out if out.is_absolute() else base / out).resolve()

    def run(self) -> None:
        """Poll at ``max_rate_hz``, flush every ``flush_interval_s``, until stopped."""
        period = 1.0 / self.params.max_rate_hz
        next_flush = time.monotonic() + self.params.flush_interval_s
        while not self.stopping.wait(period):
            self._poll()
            if time.monotonic() >= next_flush:
                self._flush()
                next_flush = time.monotonic() + self.params.flush_interval_s
        self._poll()
        self._flush()

    def teardown(self) -> None:
        """Undeclare the ring subscribers; flush and close the recording."""
        for _, sub in getattr(self, "rings", []):
            sub.undeclare()
        rec = getattr(self, "rec", None)
        if rec is not None:
            self._flush()
            rec.flush()
            rec.disconnect()
            self.log.info("wrote %d rows to %s", self._n["rows"], self.path or self.params.connect)

    def _poll(self) -> None:
        for key, sub in self.rings:
            sample = sub.try_recv()
            if sample is not None:
                self._add(key, sample.payload.to_bytes())
        for inbox in self.queues:
            for raw in inbox.drain():
                self._add(raw.key, raw.payload)

    def _add(self, key: str, payload: bytes) -> None:
        try:
            msg = self.keys.decode(key, payload)
        except MessageError as exc:
            self.rejects.record(key, exc)
            return
        self._n["decoded"] += 1
        self.core.add(key, msg)

    def _flush(self) -> None:
        from runtime.nodes.rerun_sink import send

        items = self.core.take()
        if items:
            self._n["rows"] += send(self.rec, items)
            self._n["flushes"] += 1

    def counters(self) -> dict[str, int]:
        """The base counters plus ``rerun.*`` (see the module docstring)."""
        out = super().counters()
        if hasattr(self, "_n"):
            for name, value in self._n.items():
                out[f"rerun.{name}"] = value
            out["rerun.decimated"] = self.core.counts["decimated"]
            out["rerun.ignored"] = self.core.counts["ignored"]
        return out
