"""Tests of runtime.control.loop: the schedule, re-synchronisation and statistics on a manual clock,
plus a few loose real-time checks."""

from __future__ import annotations

import json
import math
import os
import sys
import threading
import time

import numpy as np
import pytest

from runtime.control.loop import (
    FixedRateLoop,
    LogHistogram,
    LoopStatsSnapshot,
    ManualClock,
    get_timer_slack_ns,
    set_realtime_priority,
    set_timer_slack_ns,
)

MS = 1_000_000
US = 1_000


def make_loop(rate_hz: float = 1000.0, clock: ManualClock | None = None, **kw) -> FixedRateLoop:
    kw.setdefault("spin_us", 20)
    kw.setdefault("timer_slack_ns", None)
    return FixedRateLoop(rate_hz, clock=clock or ManualClock(read_cost_ns=1_000), **kw)


# ------------------------------------------------------------------------------ the schedule


def test_first_wait_returns_at_once_and_starts_the_grid() -> None:
    clock = ManualClock(start_ns=5 * MS, read_cost_ns=1_000)
    loop = make_loop(clock=clock)
    tick = loop.wait()
    assert tick.index == 0
    assert tick.deadline_ns == 5 * MS
    assert tick.dt_ns == 0
    assert not tick.overrun
    assert clock.sleep_calls == 0
    second = loop.wait()
    assert second.index == 1
    assert second.deadline_ns == 6 * MS
    assert 0 <= second.lateness_ns <= clock.read_cost_ns


def test_no_drift_over_many_ticks_with_body_work_and_oversleep() -> None:
    clock = ManualClock(read_cost_ns=1_000, oversleep_ns=15 * US)
    loop = make_loop(clock=clock, spin_us=20)
    first = loop.wait()
    n = 5_000
    for k in range(1, n + 1):
        clock.advance(300 * US)  # the body
        tick = loop.wait()
        assert tick.index == k
        assert tick.deadline_ns == first.deadline_ns + k * MS
        assert 0 <= tick.lateness_ns <= clock.read_cost_ns
        assert not tick.overrun
    assert clock.t_ns - first.deadline_ns == pytest.approx(n * MS, abs=3 * clock.read_cost_ns)
    stats = loop.stats()
    assert stats.ticks == n + 1
    assert stats.overruns == stats.skipped == stats.late_over_1ms == 0


def test_non_integer_period_has_no_cumulative_rounding_drift() -> None:
    loop = make_loop(rate_hz=7_000.0)  # T = 142857.142... ns
    loop.wait()
    t0 = loop.deadline_ns(0)
    k = 7_000_000  # 1000 s of ticks
    assert loop.deadline_ns(k) - t0 == 1_000 * 1_000_000_000
    assert loop.deadline_ns(k + 1) - loop.deadline_ns(k) in (142_857, 142_858)


def test_resynchronises_after_a_5ms_stall_without_a_burst() -> None:
    clock = ManualClock(read_cost_ns=1_000)
    loop = make_loop(clock=clock)
    for _ in range(11):
        loop.wait()
    t_before = clock.t_ns
    clock.advance(5 * MS)  # the body (or the VM) stalls for 5 ms after tick 10
    late = loop.wait()
    assert late.index == 11
    assert late.overrun
    # Tick 11 was due ~1 ms after tick 10: it runs ~4 ms late and grid points 12..14 passed.
    assert late.lateness_ns == pytest.approx(4 * MS, abs=10 * US)
    assert late.skipped == 4
    assert late.now_ns > t_before
    nxt = loop.wait()
    assert nxt.index == 11 + late.skipped + 1
    assert nxt.deadline_ns > late.now_ns  # re-anchored on the next future grid point
    assert nxt.deadline_ns == loop.deadline_ns(0) + nxt.index * MS  # still the same grid
    assert not nxt.overrun
    assert nxt.lateness_ns <= clock.read_cost_ns
    for _ in range(20):
        tick = loop.wait()
        assert not tick.overrun and tick.skipped == 0
    stats = loop.stats()
    assert stats.overruns == 1
    assert stats.skipped == 4
    assert stats.late_over_1ms == 1
    assert stats.lateness_max_ns == late.lateness_ns


def test_stall_inside_the_sleep_skips_but_is_not_an_overrun() -> None:
    stall = {"next": False}

    def oversleep(_asked: int) -> int:
        if stall["next"]:
            stall["next"] = False
            return 3 * MS + 500 * US
        return 0

    clock = ManualClock(read_cost_ns=1_000, oversleep_ns=oversleep)
    loop = make_loop(clock=clock)
    loop.wait()
    stall["next"] = True
    tick = loop.wait()
    assert not tick.overrun
    assert tick.index == 1
    assert tick.skipped == 3
    assert loop.wait().index == 5
    assert loop.stats().overruns == 0
    assert loop.stats().skipped == 3


def test_overrun_shorter_than_a_period_catches_up_without_skipping() -> None:
    clock = ManualClock(read_cost_ns=1_000)
    loop = make_loop(clock=clock)
    loop.wait()
    clock.advance(1_300 * US)  # body longer than the period, once
    tick = loop.wait()
    assert tick.overrun
    assert tick.skipped == 0
    assert tick.lateness_ns == pytest.approx(300 * US, abs=5 * US)
    catch_up = loop.wait()  # tick 2 is due at 2 ms: waits ~0.7 ms, on time
    assert catch_up.index == 2
    assert not catch_up.overrun
    assert catch_up.lateness_ns <= clock.read_cost_ns


def test_overrun_counts_match_the_ticks_under_a_slow_body() -> None:
    clock = ManualClock(read_cost_ns=1_000)
    loop = make_loop(clock=clock)
    ticks = [loop.wait()]
    for _ in range(50):
        clock.advance(1_700 * US)
        ticks.append(loop.wait())
    stats = loop.stats()
    assert stats.overruns == sum(t.overrun for t in ticks)
    assert stats.skipped == sum(t.skipped for t in ticks)
    assert stats.overruns > 0 and stats.skipped > 0
    # Every grid point up to the next one is either run or skipped, exactly once.
    assert ticks[-1].index + ticks[-1].skipped + 1 == len(ticks) + stats.skipped
    indices = [t.index for t in ticks]
    assert indices == sorted(set(indices))


def test_restart_after_a_pause_is_not_an_overrun() -> None:
    clock = ManualClock(read_cost_ns=1_000)
    loop = make_loop(clock=clock)
    for _ in range(3):
        loop.wait()
    clock.advance(1_000 * MS)
    loop.restart()
    tick = loop.wait()
    assert not tick.overrun and tick.skipped == 0
    assert tick.index == 3
    assert tick.deadline_ns == tick.now_ns
    nxt = loop.wait()
    assert nxt.deadline_ns == tick.deadline_ns + MS


# --------------------------------------------------------------------------- sleep and spin


def test_pure_sleep_loop_never_spins_and_lateness_is_the_oversleep() -> None:
    clock = ManualClock(read_cost_ns=100, oversleep_ns=40 * US)
    loop = make_loop(clock=clock, spin_us=0)
    loop.wait()
    reads_before = clock.busy_ns
    for _ in range(100):
        tick = loop.wait()
        assert tick.lateness_ns == pytest.approx(40 * US, abs=300)
    assert clock.busy_ns - reads_before <= 100 * 3 * clock.read_cost_ns  # no spinning reads
    stats = loop.stats()
    assert stats.lateness_p50_ns == pytest.approx(40 * US, rel=0.03)
    assert stats.spin_fraction < 0.001


def test_fixed_margin_sleeps_until_deadline_minus_margin() -> None:
    asked: list[int] = []

    def oversleep(duration: int) -> int:
        asked.append(duration)
        return 0

    clock = ManualClock(read_cost_ns=1_000, oversleep_ns=oversleep)
    loop = make_loop(clock=clock, spin_us=200)
    loop.wait()
    for _ in range(10):
        clock.advance(100 * US)
        tick = loop.wait()
        assert tick.lateness_ns <= clock.read_cost_ns
    # Each sleep ends 200 us before the deadline (1 ms period - 100 us body - 200 us margin).
    assert all(a == pytest.approx(700 * US, abs=3 * US) for a in asked)
    assert loop.spin_margin_ns == 200 * US
    assert loop.stats().spin_fraction == pytest.approx(0.2, abs=0.01)


def test_adaptive_margin_follows_the_high_quantile_of_the_oversleep() -> None:
    count = {"n": 0}

    def oversleep(_asked: int) -> int:
        count["n"] += 1
        return 150 * US if count["n"] % 20 == 0 else 40 * US  # 5 % slow wake-ups

    clock = ManualClock(read_cost_ns=2_000, oversleep_ns=oversleep)
    loop = make_loop(clock=clock, spin_us="auto", spin_guard_us=10, spin_max_us=400)
    for _ in range(1_200):
        tick = loop.wait()
    # q99 of the overshoot is the 150 us wake-up (+ one clock read); plus the 10 us guard.
    assert loop.spin_margin_ns == pytest.approx(160 * US, abs=clock.read_cost_ns)
    assert tick.lateness_ns <= clock.read_cost_ns
    loop.reset_stats()
    for _ in range(200):
        loop.wait()
    stats = loop.stats()
    assert stats.lateness_max_ns <= clock.read_cost_ns
    # Spinning covers margin - overshoot: (160-40) us most ticks, of a 1 ms period.
    assert 0.08 < stats.spin_fraction < 0.16


def test_adaptive_margin_is_clamped() -> None:
    clock = ManualClock(read_cost_ns=5_000, oversleep_ns=2 * MS)  # a hopeless sleep
    loop = make_loop(rate_hz=100.0, clock=clock, spin_us="auto", spin_max_us=300)
    for _ in range(200):
        loop.wait()
    assert loop.spin_margin_ns == 300 * US
    clock.oversleep_ns = 0
    for _ in range(600):
        loop.wait()
    assert loop.spin_margin_ns == loop.spin_min_ns


def test_ticks_stops_on_the_flag_and_polls_it_during_long_sleeps() -> None:
    clock = ManualClock(read_cost_ns=1_000)

    class StopAt:
        def is_set(self) -> bool:
            return clock.t_ns >= 2_500 * MS

    asked: list[int] = []
    clock.oversleep_ns = lambda d: asked.append(d) or 0
    loop = make_loop(rate_hz=1.0, clock=clock)
    ticks = list(loop.ticks(StopAt()))
    assert [t.index for t in ticks] == [0, 1, 2]
    assert max(asked) <= 20 * MS  # stop is looked at every 20 ms at most
    assert clock.t_ns < 2_500 * MS + 21 * MS


def test_ticks_max_ticks() -> None:
    loop = make_loop()
    assert [t.index for t in loop.ticks(max_ticks=5)] == [0, 1, 2, 3, 4]
    event = threading.Event()
    event.set()
    assert list(loop.ticks(event)) == []


# ------------------------------------------------------------------------------ statistics


def test_histogram_percentiles_match_numpy_within_the_bin_resolution() -> None:
    rng = np.random.default_rng(1)
    values = np.concatenate(
        [rng.lognormal(np.log(20_000), 0.6, 9_900), rng.uniform(1e6, 3e6, 100)]
    ).astype(np.int64)
    hist = LogHistogram()
    for v in values:
        hist.add(int(v))
    ordered = np.sort(values)
    for q in (0.01, 0.25, 0.5, 0.9, 0.99, 0.999):
        exact = ordered[round(q * values.size) - 1]  # nearest rank (q * size is whole here)
        assert hist.percentile(q) == pytest.approx(exact, rel=0.025), q
    assert hist.percentile(1.0) == values.max() == hist.max_value
    assert hist.percentile(0.0) == pytest.approx(values.min(), rel=0.025)
    assert hist.count == values.size
    assert hist.mean() == pytest.approx(values.mean())


def test_histogram_edges_and_errors() -> None:
    hist = LogHistogram(min_ns=100, max_ns=10_000)
    assert hist.percentile(0.5) == 0
    for v in (-5, 0, 50, 20_000_000):
        hist.add(v)
    assert hist.min_value == 0
    assert hist.max_value == 20_000_000
    assert hist.percentile(1.0) == 20_000_000
    assert hist.percentile(0.5) <= 100
    assert len(hist.counts) == math.ceil(math.log2(100) * 16) + 1  # bounded whatever the input
    with pytest.raises(ValueError, match="q must be in"):
        hist.percentile(1.5)
    with pytest.raises(ValueError, match="min_ns < max_ns"):
        LogHistogram(min_ns=10, max_ns=5)


def test_stats_percentiles_and_late_count_from_known_lateness() -> None:
    pattern = [10 * US] * 98 + [200 * US, 1_500 * US]  # lateness of 100 ticks, cyclic
    count = {"n": 0}

    def oversleep(_asked: int) -> int:
        v = pattern[count["n"] % len(pattern)]
        count["n"] += 1
        return v

    clock = ManualClock(read_cost_ns=100, oversleep_ns=oversleep)
    loop = make_loop(rate_hz=500.0, clock=clock, spin_us=0)
    loop.wait()
    loop.reset_stats()
    for _ in range(1_000):
        loop.wait()
    stats = loop.stats()
    assert stats.ticks == 1_000
    assert stats.late_over_1ms == 10
    assert stats.late_over_1ms_per_10k == pytest.approx(100.0)
    assert stats.lateness_p50_ns == pytest.approx(10 * US, rel=0.03)
    assert stats.lateness_p99_ns == pytest.approx(200 * US, rel=0.03)
    assert stats.lateness_max_ns == pytest.approx(1_500 * US, abs=1 * US)
    assert stats.skipped == 0  # 1.5 ms late is less than the 2 ms period
    # A 1.5 ms late tick followed by an on-time one: |dt - T| is 1.49 ms either side.
    assert stats.jitter_max_ns == pytest.approx(1_490 * US, abs=2 * US)
    assert stats.jitter_p50_ns < 1 * US


def test_longest_run_of_missed_deadlines_and_p999() -> None:
    clock = ManualClock(read_cost_ns=1_000)
    loop = make_loop(clock=clock, spin_us=0)
    loop.wait()
    for _ in range(3):  # three slow bodies in a row: three overrun ticks, none skipped
        clock.advance(1_300 * US)
        loop.wait()
    for _ in range(20):  # back on time (the catch-up waits)
        loop.wait()
    assert loop.stats().miss_run_max == 3
    clock.advance(5_500 * MS // 1_000)  # a 5.5 ms stall: one overrun tick that skips 4
    tick = loop.wait()
    assert tick.overrun and tick.skipped == 4
    loop.wait()
    stats = loop.stats()
    assert stats.miss_run_max == 5
    assert stats.lateness_max_ns >= stats.lateness_p999_ns >= stats.lateness_p99_ns
    assert stats.jitter_max_ns >= stats.jitter_p999_ns >= stats.jitter_p99_ns
    loop.reset_stats()
    assert loop.stats().miss_run_max == 0


def test_p999_sees_one_tick_in_a_thousand() -> None:
    count = {"n": 0}

    def oversleep(_asked: int) -> int:  # every 500th tick 400 us late, the others 10 us
        count["n"] += 1
        return 400 * US if count["n"] % 500 == 0 else 10 * US

    clock = ManualClock(read_cost_ns=100, oversleep_ns=oversleep)
    loop = make_loop(rate_hz=500.0, clock=clock, spin_us=0)
    for _ in range(5_000):
        loop.wait()
    stats = loop.stats()
    assert stats.lateness_p99_ns == pytest.approx(10 * US, rel=0.03)
    assert stats.lateness_p999_ns == pytest.approx(400 * US, rel=0.03)
    assert stats.miss_run_max == 0


def test_reset_stats_keeps_the_schedule() -> None:
    clock = ManualClock(read_cost_ns=1_000)
    loop = make_loop(clock=clock)
    for _ in range(5):
        loop.wait()
    clock.advance(5 * MS)
    loop.wait()
    assert loop.stats().overruns == 1
    loop.reset_stats()
    stats = loop.stats()
    assert stats.ticks == stats.overruns == stats.skipped == stats.late_over_1ms == 0
    assert stats.lateness_max_ns == 0
    tick = loop.wait()
    assert tick.deadline_ns == loop.deadline_ns(0) + tick.index * MS
    assert loop.stats().ticks == 1


def test_stats_as_dict_is_json_and_complete() -> None:
    loop = make_loop(name="slave")
    for _ in range(10):
        loop.wait()
    snap = loop.stats()
    assert isinstance(snap, LoopStatsSnapshot)
    d = snap.as_dict()
    json.dumps(d)
    for key in (
        "name",
        "rate_hz",
        "ticks",
        "overruns",
        "skipped",
        "late_over_1ms",
        "late_over_1ms_per_10k",
        "lateness_p50_ns",
        "lateness_p99_ns",
        "lateness_max_ns",
        "jitter_p50_ns",
        "jitter_p99_ns",
        "jitter_max_ns",
        "spin_margin_ns",
        "spin_fraction",
        "cpu_fraction",
        "wall_s",
        "timer_slack_ns",
        "rt_priority",
    ):
        assert key in d, key
    assert d["name"] == "slave" and d["ticks"] == 10
    assert d["wall_s"] == pytest.approx(9e-3, rel=0.05)


def test_stats_before_start_are_empty() -> None:
    snap = make_loop().stats()
    assert snap.ticks == 0 and snap.wall_s == 0 and snap.lateness_p99_ns == 0


# ------------------------------------------------------------------------------ validation


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"rate_hz": 0}, ValueError, "rate_hz must be > 0"),
        ({"rate_hz": -5.0}, ValueError, "rate_hz must be > 0"),
        ({"rate_hz": float("nan")}, ValueError, "rate_hz must be finite"),
        ({"rate_hz": "fast"}, TypeError, "rate_hz must be a number"),
        ({"rate_hz": 5e6}, ValueError, "above 1 MHz"),
        ({"spin_us": "spin"}, ValueError, "spin_us must be 'auto' or a number"),
        ({"spin_us": -1}, ValueError, "spin_us must be >= 0"),
        ({"timer_slack_ns": 0}, ValueError, "timer_slack_ns must be >= 1"),
        ({"spin_min_us": 50, "spin_max_us": 10}, ValueError, "spin_min_us=50.0 > spin_max_us"),
        ({"spin_quantile": 0.0}, ValueError, "spin_quantile"),
    ],
)
def test_bad_parameters_raise_clear_errors(kwargs, error, match) -> None:
    kwargs = {"rate_hz": 1000.0, **kwargs}
    rate = kwargs.pop("rate_hz")
    with pytest.raises(error, match=match):
        FixedRateLoop(rate, **kwargs)


def test_deadline_before_start_raises() -> None:
    with pytest.raises(RuntimeError, match="not started"):
        make_loop().deadline_ns(3)


def test_manual_clock_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="read_cost_ns"):
        ManualClock(read_cost_ns=0)
    with pytest.raises(ValueError, match="negative"):
        ManualClock().advance(-1)


# ------------------------------------------------------------------------------ timer slack

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl is Linux")


@linux_only
def test_timer_slack_is_set_on_the_thread_that_waits() -> None:
    main_slack = get_timer_slack_ns()
    seen: dict[str, int | None] = {}

    def body() -> None:
        loop = FixedRateLoop(1000.0, timer_slack_ns=2_345, clock=ManualClock(read_cost_ns=1_000))
        seen["before"] = get_timer_slack_ns()
        loop.wait()
        seen["after"] = get_timer_slack_ns()

    thread = threading.Thread(target=body)
    thread.start()
    thread.join(timeout=10)
    assert not thread.is_alive()
    assert seen["after"] == 2_345
    assert seen["before"] != 2_345
    assert get_timer_slack_ns() == main_slack  # per thread: the main thread is untouched


@linux_only
def test_set_timer_slack_round_trip_and_validation() -> None:
    result: dict[str, object] = {}

    def body() -> None:
        result["ok"] = set_timer_slack_ns(7_000)
        result["value"] = get_timer_slack_ns()

    thread = threading.Thread(target=body)
    thread.start()
    thread.join(timeout=10)
    assert result == {"ok": True, "value": 7_000}
    with pytest.raises(ValueError, match=">= 1 ns"):
        set_timer_slack_ns(0)


def test_rt_priority_applies_to_the_waiting_thread_or_falls_back() -> None:
    seen: dict[str, object] = {}

    def body() -> None:
        loop = FixedRateLoop(1000.0, rt_priority=3, clock=ManualClock(read_cost_ns=1_000))
        loop.wait()
        seen["stats"] = loop.stats().rt_priority
        if hasattr(os, "sched_getscheduler"):
            seen["fifo"] = os.sched_getscheduler(0) == os.SCHED_FIFO

    main_policy = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None
    thread = threading.Thread(target=body)
    thread.start()
    thread.join(timeout=10)
    assert not thread.is_alive()
    # Applied (privileged) or refused (not): the stats say which, and agree with the kernel.
    assert seen["stats"] in (3, None)
    if "fifo" in seen:
        assert seen["fifo"] == (seen["stats"] == 3)
        assert os.sched_getscheduler(0) == main_policy  # other threads keep their policy


def test_rt_priority_off_by_default_and_validated() -> None:
    loop = make_loop()
    loop.wait()
    assert loop.stats().rt_priority is None
    for bad in (0, 100, 2.5, True):
        with pytest.raises(ValueError, match="rt_priority"):
            FixedRateLoop(1000.0, rt_priority=bad)
    with pytest.raises(ValueError, match=r"1\.\.99"):
        set_realtime_priority(0)


# ------------------------------------------------------------------ real clock (loose checks)


def test_real_clock_200_ticks_at_1khz_take_200ms_without_drift() -> None:
    loop = FixedRateLoop(1000.0, name="rt")
    start = time.perf_counter_ns()
    ticks = list(loop.ticks(max_ticks=201))
    elapsed = time.perf_counter_ns() - start
    assert all(t.now_ns >= t.deadline_ns for t in ticks)
    # Deadlines sit on the grid: the last one is exactly 200 periods after the first.
    first, last = ticks[0], ticks[-1]
    assert last.deadline_ns - first.deadline_ns == last.index * MS
    assert last.index >= 200
    # Skips (VM stalls) can only make it end on time, never later: no drift.
    assert 0.199e9 <= elapsed <= 0.2e9 + 0.3e9
    assert last.index - 200 == loop.stats().skipped


def test_real_clock_overruns_are_counted_when_the_body_sleeps_3ms() -> None:
    loop = FixedRateLoop(1000.0, name="slow")
    loop.wait()
    n = 15
    for _ in range(n):
        time.sleep(0.003)
        tick = loop.wait()
        assert tick.overrun
        assert tick.skipped >= 2
    stats = loop.stats()
    assert stats.overruns == n
    assert stats.skipped >= 2 * n
    assert stats.late_over_1ms >= n
