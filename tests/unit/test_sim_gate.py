"""The tick gate of an inbox in simulated time: held until its tick is due, in manifest order."""

from __future__ import annotations

import threading

from runtime.bus.messages import SessionEvent, Setpoint, encode
from runtime.bus.node import Inbox, RawInbox, RawSample
from runtime.bus.simtime import peek_tick


class FakeSim:
    """What an inbox asks of the sim clock: a wake-up when a held message arrives."""

    def __init__(self) -> None:
        self.arrivals = 0

    def arrived(self) -> None:
        self.arrivals += 1


def gated(inbox):  # type: ignore[no-untyped-def]
    sim = FakeSim()
    inbox._sim = sim
    return inbox, sim


def sp(seq: int, tick: int, x: float = 0.0) -> Setpoint:
    return Setpoint(arm="right", position=(x, 0.0, 0.0)).stamped(seq, tick * 1000, tick)


def test_a_message_is_seen_exactly_one_exchange_after_its_tick() -> None:
    inbox, sim = gated(Inbox("k", Setpoint, "fifo", threading.Event()))
    for seq, tick in enumerate((3, 4, 5)):
        inbox._offer("k", seq, tick, sp(seq, tick))
    assert sim.arrivals == 3 and inbox.take() is None and inbox._arrived == {
        ("k", 0): 1, ("k", 1): 1, ("k", 2): 1,
    }  # fmt: skip
    inbox._release(2, 7_000, {})  # tick 7 with n = 5: what was published up to tick 2
    assert inbox.take() is None
    inbox._release(4, 9_000, {})
    assert [m.tick for m in inbox.drain()] == [3, 4]
    assert inbox.last_rx_ns == 9_000 and inbox._arrived == {("k", 2): 1}


def test_released_messages_follow_the_manifest_not_the_arrival() -> None:
    inbox, _ = gated(Inbox("lfd/**", SessionEvent, "fifo", threading.Event()))
    late = SessionEvent(event="demo_start").stamped(0, 0, 1)
    early = SessionEvent(event="session_start").stamped(0, 0, 1)
    inbox._offer("lfd/b", 0, 1, late)  # arrived first, published second
    inbox._offer("lfd/a", 0, 1, early)
    inbox._release(1, 6_000, {("lfd/a", 0): 0, ("lfd/b", 0): 1})
    assert [m.event for m in inbox.drain()] == ["session_start", "demo_start"]


def test_latest_keeps_the_last_of_the_manifest_and_counts_the_rest() -> None:
    inbox, _ = gated(Inbox("k", Setpoint, "latest", threading.Event()))
    inbox._offer("k", 1, 2, sp(1, 2, 0.2))
    inbox._offer("k", 0, 2, sp(0, 2, 0.1))
    inbox._release(2, 7_000, {("k", 0): 0, ("k", 1): 1})
    got = inbox.take()
    assert got is not None and got.seq == 1 and inbox.dropped == 1


def test_messages_without_a_tick_are_taken_as_they_come() -> None:
    inbox, sim = gated(Inbox("k", Setpoint, "fifo", threading.Event()))
    inbox._offer("k", 0, None, Setpoint(arm="right", position=(0.0, 0.0, 0.0)))
    assert len(inbox) == 1 and sim.arrivals == 0


def test_raw_samples_take_the_release_time_as_reception_time() -> None:
    inbox, _ = gated(RawInbox("k", "fifo", threading.Event()))
    data = encode(sp(4, 10))
    assert peek_tick(data) == (4, 10)
    assert peek_tick(b"\xc1 not msgpack") == (-1, None)
    inbox._offer("k", 4, 10, RawSample("k", data, 123))
    inbox._release(10, 15_000_000, {})
    (sample,) = inbox.drain()
    assert sample.rx_ns == 15_000_000 and sample.payload == data
