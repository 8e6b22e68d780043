"""Input-triggered ticks, tick durations and the phase lock of runtime.control.loop, on a manual
clock; the node base's InputTrigger and PublishThread with in-process inboxes and publishers."""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time

import pytest

from runtime.bus.messages import Setpoint, Stats, decode
from runtime.bus.node import Inbox, InputTrigger, Pub, PublishThread
from runtime.control.loop import (
    FixedRateLoop,
    ManualClock,
    PhaseLock,
    set_cpu_affinity,
    set_process_realtime,
)

MS = 1_000_000
US = 1_000


class FakeTrigger:
    """Inputs arriving at given times of a ManualClock (ns); ``live`` makes it expecting."""

    def __init__(self, clock: ManualClock, arrivals: list[int], live: bool = True) -> None:
        self.clock = clock
        self.arrivals = sorted(arrivals)
        self.live = live
        self.unread = 0

    def _arrive(self) -> None:
        while self.arrivals and self.arrivals[0] <= self.clock.t_ns:
            self.arrivals.pop(0)
            self.unread = 1

    def ready(self) -> bool:
        self._arrive()
        return self.unread > 0

    def expecting(self) -> bool:
        return self.live

    def wait(self, timeout_ns: int) -> None:
        end = self.clock.t_ns + timeout_ns
        if self.arrivals and self.arrivals[0] < end:
            end = self.arrivals[0]
        self.clock.t_ns = max(self.clock.t_ns, end)

    def take(self) -> None:
        self.unread = 0


def make_loop(clock: ManualClock, **kw: object) -> FixedRateLoop:
    return FixedRateLoop(1000.0, spin_us=0, timer_slack_ns=None, clock=clock, **kw)


def test_fresh_input_starts_the_tick_at_once_and_the_grid_follows_it() -> None:
    clock = ManualClock(read_cost_ns=100)
    # Inputs 0.2 ms after each grid point of the first tick: the loop follows their phase.
    trigger = FakeTrigger(clock, [k * MS + 200 * US for k in range(1, 20)])
    loop = make_loop(clock)
    first = loop.wait(trigger)
    starts = []
    for _ in range(10):
        tick = loop.wait(trigger)
        trigger.take()
        starts.append((tick.now_ns, tick.triggered))
    assert first.index == 0
    # The first input arrives 1.2 ms in: within the grace (a quarter period) of the deadline.
    for k, (now, triggered) in enumerate(starts, start=1):
        assert triggered
        assert k * MS + 200 * US <= now < k * MS + 200 * US + 5 * US
    assert loop.stats().triggered == 10
    assert loop.stats().overruns == 0


def test_the_clock_is_the_fallback_without_input() -> None:
    clock = ManualClock(read_cost_ns=100)
    trigger = FakeTrigger(clock, [], live=False)
    loop = make_loop(clock)
    loop.wait(trigger)
    ticks = [loop.wait(trigger) for _ in range(5)]
    assert [t.index for t in ticks] == [1, 2, 3, 4, 5]
    assert not any(t.triggered for t in ticks)
    for t in ticks:
        assert t.deadline_ns <= t.now_ns < t.deadline_ns + 5 * US


def test_a_late_expected_input_is_waited_for_up_to_the_grace_only() -> None:
    clock = ManualClock(read_cost_ns=100)
    loop = make_loop(clock, grace_us=200)
    trigger = FakeTrigger(clock, [1 * MS + 150 * US, 2 * MS + 900 * US])
    loop.wait(trigger)
    within = loop.wait(trigger)
    trigger.take()
    assert within.triggered and within.now_ns >= 1 * MS + 150 * US
    # The next input is 750 us later than the re-anchored deadline: the tick does not wait.
    fallback = loop.wait(trigger)
    assert not fallback.triggered
    assert fallback.now_ns == pytest.approx(2 * MS + 150 * US + 200 * US, abs=5 * US)


def test_input_cannot_drive_the_loop_faster_than_the_early_window_allows() -> None:
    clock = ManualClock(read_cost_ns=100)
    loop = make_loop(clock, early_us=250)
    # A flood: input always ready.
    trigger = FakeTrigger(clock, list(range(0, 50 * MS, 50 * US)))
    loop.wait(trigger)
    previous = None
    gaps = []
    for _ in range(30):
        tick = loop.wait(trigger)
        trigger.take()
        if previous is not None:
            gaps.append(tick.now_ns - previous)
        previous = tick.now_ns
    assert min(gaps) >= 750 * US
    assert max(gaps) < 800 * US


def test_tick_duration_is_the_body_between_two_waits() -> None:
    clock = ManualClock(read_cost_ns=100)
    loop = make_loop(clock)
    loop.wait()
    for body_us in (100, 200, 300, 400, 800):
        clock.advance(body_us * US)
        loop.wait()
    clock.advance(50 * US)
    loop.wait()
    stats = loop.stats()
    assert stats.tick_max_ns == pytest.approx(800 * US, abs=2 * US)
    assert 190 * US <= stats.tick_p50_ns <= 310 * US
    message = Stats.from_loop("n", stats)
    assert message.tick_max_ns == stats.tick_max_ns
    assert message.counters["loop.triggered"] == 0


def test_tick_duration_does_not_count_a_restart_pause() -> None:
    clock = ManualClock(read_cost_ns=100)
    loop = make_loop(clock)
    loop.wait()
    clock.advance(100 * US)
    loop.wait()
    loop.restart()
    clock.advance(500 * MS)
    loop.wait()
    assert loop.stats().tick_max_ns < 200 * US


@pytest.mark.parametrize(
    ("wait_us", "expected_sign"), [(900, 1), (600, -1), (100, 0), (20, 1), (300, -1)]
)
def test_phase_lock_moves_the_grid_towards_the_lead(wait_us: int, expected_sign: int) -> None:
    lock = PhaseLock(1 * MS, lead_ns=100 * US, gain=0.5, max_shift_ns=50 * US)
    shift = lock.update(wait_us * US)
    assert abs(shift) <= 50 * US
    assert (shift > 0) - (shift < 0) == expected_sign


def test_phase_lock_converges_on_a_periodic_input() -> None:
    clock = ManualClock(read_cost_ns=100)
    loop = make_loop(clock)
    lock = PhaseLock(loop.period_ns, lead_ns=150 * US, gain=0.3, max_shift_ns=50 * US)
    loop.wait()
    arrival = 400 * US  # an input every 5 ms, 0.4 ms after the grid's ticks at first
    waits = []
    for _ in range(400):
        tick = loop.wait()
        if tick.now_ns >= arrival:
            wait = tick.now_ns - arrival
            waits.append(wait)
            loop.shift_phase(lock.update(wait))
            arrival += 5 * MS
    assert waits[0] > 500 * US
    assert all(100 * US <= w <= 200 * US for w in waits[-20:]), waits[-20:]


def test_phase_lock_validates() -> None:
    with pytest.raises(ValueError, match="lead_ns"):
        PhaseLock(1 * MS, lead_ns=2 * MS)
    with pytest.raises(ValueError, match="gain"):
        PhaseLock(1 * MS, lead_ns=0, gain=0.0)


# ------------------------------------------------------------------ node base helpers


def test_input_trigger_waits_for_every_live_stream() -> None:
    stopping = threading.Event()
    right, left = (Inbox(k, Setpoint, "latest", stopping) for k in ("r", "l"))
    trigger = InputTrigger([right, left], live_s=0.5)
    assert not trigger.ready() and not trigger.expecting()
    right._push(Setpoint(arm="right", position=(0.0, 0.0, 0.0)))
    assert trigger.ready()  # only the right stream is live
    left._push(Setpoint(arm="left", position=(0.0, 0.0, 0.0)))
    right.take()
    assert not trigger.ready() and trigger.expecting()  # both live, the right one read
    t0 = time.monotonic()
    trigger.wait(200 * MS)
    assert time.monotonic() - t0 < 0.1  # the left push had set the event already

    def push_later() -> None:
        time.sleep(0.02)
        right._push(Setpoint(arm="right", position=(0.0, 0.0, 0.0)))

    trigger.wait(0)  # clears
    thread = threading.Thread(target=push_later)
    t0 = time.monotonic()
    thread.start()
    trigger.wait(2_000 * MS)
    thread.join()
    assert 0.015 < time.monotonic() - t0 < 1.0
    assert trigger.ready()


class FakeZenohPublisher:
    def __init__(self, delay_s: float = 0.0) -> None:
        self.payloads: list[bytes] = []
        self.delay_s = delay_s

    def put(self, payload: bytes) -> None:
        time.sleep(self.delay_s)
        self.payloads.append(payload)


def test_publish_thread_sends_the_newest_with_the_offer_stamp_and_counts_overwrites() -> None:
    slow = FakeZenohPublisher(delay_s=0.05)
    pub = Pub(slow, "k/slow", Setpoint)
    thread = PublishThread("t", logging.getLogger("t"))
    try:
        t0 = time.monotonic()
        for i in range(20):  # much faster than the 50 ms put
            thread.offer(pub, lambda i=i: Setpoint(arm="right", position=(i, 0.0, 0.0)), 1000 + i)
        assert time.monotonic() - t0 < 0.04  # offers never wait for the put
    finally:
        thread.close()
    sent = [decode(p, Setpoint) for p in slow.payloads]
    assert sent[-1].position[0] == 19 and sent[-1].stamp_ns == 1019
    assert [s.seq for s in sent] == list(range(len(sent)))
    assert len(sent) + thread.overwritten["k/slow"] == 20
    assert thread.overwritten["k/slow"] > 0


def test_publish_thread_survives_a_failing_factory() -> None:
    fake = FakeZenohPublisher()
    pub = Pub(fake, "k", Setpoint)
    thread = PublishThread("t", logging.getLogger("t"))

    def broken() -> Setpoint:
        raise RuntimeError("boom")

    try:
        thread.offer(pub, broken)
        time.sleep(0.05)
        thread.offer(pub, lambda: Setpoint(arm="left", position=(0.0, 0.0, 0.0)))
    finally:
        thread.close()
    assert [decode(p, Setpoint).arm for p in fake.payloads] == ["left"]


def test_process_realtime_and_affinity_apply_or_report_refusal() -> None:
    applied = set_process_realtime(1, os.getpid())
    try:
        if applied is not None:
            assert applied >= 1
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
    finally:
        if hasattr(os, "sched_setscheduler"):
            for tid in os.listdir("/proc/self/task"):
                with contextlib.suppress(OSError):
                    os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))
    cpus = sorted(os.sched_getaffinity(0))
    assert set_cpu_affinity(cpus) is True
    assert sorted(os.sched_getaffinity(0)) == cpus
    with pytest.raises(ValueError, match="priority"):
        set_process_realtime(0)
