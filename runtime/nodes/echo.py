"""Two small node kinds for tests and benchmarks: ``echo`` and ``ticker``.

- :class:`EchoNode` (kind ``echo``) returns every message it receives on ``{prefix}/{in_key}``
  on ``{prefix}/{out_key}`` unchanged (same ``seq`` and ``stamp_ns``), after decoding and
  validating it like any node does: the other end of a round-trip latency measurement
  (``tools/bench_roundtrip.py``).
- :class:`TickerNode` (kind ``ticker``) runs a :class:`~runtime.control.loop.FixedRateLoop` at
  ``rate_hz`` and publishes one small :class:`~runtime.bus.messages.Setpoint` per tick on
  ``{prefix}/{out_key}``, plus its loop statistics in Stats: background load for the loop
  benchmark, and a well-behaved (or, with ``fail_after_s``, failing) node for launcher tests.
"""

from __future__ import annotations

import time
from typing import Annotated, ClassVar, Literal

import msgspec
from msgspec import Meta

from runtime.bus.messages import Setpoint, message_types
from runtime.bus.node import Node
from runtime.control.loop import FixedRateLoop

_KINDS = tuple(sorted(message_types()))


class EchoParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of :class:`EchoNode`."""

    in_key: Annotated[str, Meta(description="key suffix (under the prefix) to listen on")] = (
        "bench/ping"
    )
    out_key: Annotated[str, Meta(description="key suffix (under the prefix) to answer on")] = (
        "bench/pong"
    )
    msg_kind: Annotated[
        Literal[_KINDS], Meta(description="message kind expected (others are rejected)")
    ] = "master_pose"
    mode: Annotated[Literal["fifo", "latest"], Meta(description="fifo echoes every message")] = (
        "fifo"
    )

    express: Annotated[bool, Meta(description="send each pong at once (no batching)")] = True
    congestion: Annotated[
        Literal["drop", "block"], Meta(description="Zenoh congestion control of the pongs")
    ] = "drop"
    direct_callback: Annotated[
        bool, Meta(description="decode on Zenoh's network thread (no thread hop)")
    ] = False

    def __post_init__(self) -> None:
        if self.in_key.strip("/") == self.out_key.strip("/"):
            raise ValueError(f"in_key and out_key must differ, both are {self.in_key!r}")


class EchoNode(Node):
    """Republish each valid message of ``in_key`` on ``out_key`` (seq and stamp kept)."""

    kind: ClassVar[str] = "echo"
    Params: ClassVar[type] = EchoParams
    params: EchoParams

    def setup(self) -> None:
        """Subscribe to the ping key and declare the pong publisher."""
        msg_type = message_types()[self.params.msg_kind]
        p = self.params
        self.inbox = self.subscribe(
            self.key(p.in_key), msg_type, p.mode, indirect=not p.direct_callback
        )
        self.out = self.publisher(
            self.key(p.out_key),
            msg_type,
            express=p.express,
            congestion=p.congestion,  # type: ignore[arg-type]
        )

    def run(self) -> None:
        """Return every message as it was received, until stopped."""
        while not self.stopping.is_set():
            msg = self.inbox.get(timeout=0.2)
            while msg is not None:
                self.out.put(msg, restamp=False)
                msg = self.inbox.take()


class TickerParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of :class:`TickerNode`."""

    rate_hz: Annotated[float, Meta(ge=1.0, le=100_000.0)] = 1000.0
    out_key: Annotated[str, Meta(description="key suffix (under the prefix) of the ticks")] = (
        "bench/tick"
    )
    publish: Annotated[bool, Meta(description="publish a message on every tick")] = True
    fail_after_s: Annotated[
        float, Meta(ge=0.0, description="raise (exit code 1) after this many seconds; 0 = never")
    ] = 0.0
    stop_after_s: Annotated[
        float, Meta(ge=0.0, description="return cleanly (exit code 0) after this long; 0 = never")
    ] = 0.0


class TickerNode(Node):
    """A fixed-rate loop publishing one small message per tick."""

    kind: ClassVar[str] = "ticker"
    clock_role: ClassVar[str] = "participant"  # on the sim clock: answers every exchange
    Params: ClassVar[type] = TickerParams
    params: TickerParams

    def setup(self) -> None:
        """Declare the tick publisher."""
        self.out = (
            self.publisher(self.key(self.params.out_key), Setpoint) if self.params.publish else None
        )

    def run(self) -> None:
        """Tick until stopped (or until ``fail_after_s`` / ``stop_after_s``)."""
        p = self.params
        loop = FixedRateLoop(p.rate_hz, name=self.name)
        start = time.monotonic()
        fail_at = start + p.fail_after_s if p.fail_after_s > 0 else None
        stop_at = start + p.stop_after_s if p.stop_after_s > 0 else None
        for tick in self.loop_ticks(loop):
            if self.out is not None:
                x = (tick.index % 1000) * 1e-4
                self.out.put(Setpoint(arm="right", position=(x, 0.0, 0.0), source="ticker"))
            now = time.monotonic()
            if fail_at is not None and now >= fail_at:
                raise RuntimeError(f"fail_after_s={p.fail_after_s} reached (deliberate failure)")
            if stop_at is not None and now >= stop_at:
                self.request_stop(f"stop_after_s={p.stop_after_s}")
