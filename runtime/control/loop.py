"""Fixed-rate loop for the real-time nodes: absolute deadlines, sleep-then-spin, statistics.

A :class:`FixedRateLoop` ticks at ``rate_hz`` on an absolute grid: tick ``k`` is due at
``t_k = t_0 + k * T`` with ``T = 1 / rate_hz``, so the rate never drifts whatever the body or
the sleeps cost. Waiting for a deadline is done in two stages:

1. sleep (``time.sleep``, i.e. ``clock_nanosleep`` on Linux) until ``t_k - m``, where ``m`` is
   the *spin margin*;
2. busy-wait on the monotonic clock for the last ``m``.

The spin margin is adaptive by default: it follows a high quantile of the recently observed
sleep overshoot (how much later than asked ``time.sleep`` returned), clamped to
``[spin_min_us, spin_max_us]``, so the loop only spins as long as the kernel's wake-up latency
requires. ``spin_us=0`` gives a pure sleep loop, a number gives a fixed margin.

The kernel's timer slack (Linux ``prctl(PR_SET_TIMERSLACK)``, 50 us by default, per thread) is
the extra delay the kernel may add to a sleep to batch wake-ups; the loop sets it for the thread
that calls :meth:`FixedRateLoop.wait` (no-op on other systems).

Optionally (``rt_priority``, off by default) the waiting thread is switched to ``SCHED_FIFO``:
on a loaded machine preemption by other processes, not the wake-up latency, dominates the
lateness tail, and only a real-time policy fixes that. It needs root, ``CAP_SYS_NICE`` or an
``RLIMIT_RTPRIO``; when refused the loop carries on under the normal policy and
:attr:`LoopStatsSnapshot.rt_priority` reports None. The kernel's RT throttling (95 % by default)
bounds what a runaway loop can take.

The busy-wait holds the GIL: other Python threads (e.g. message callbacks) do not run during
it, so it adds up to the spin margin to their latency; they run while the loop sleeps. At rates
above a few kHz the adaptive margin covers most of the period and the loop mostly spins.

Defaults (measured with ``tools/bench_loop.py`` on the project's 2-core VM, whose sleeps wake
~45 us late at the median and ~150-230 us at p99 even with nothing else running): a 1 us timer
slack halves the median wake-up delay of the 50 us kernel default; the adaptive margin
(p99 of the overshoot + 10 us, 20-300 us) gives a median lateness of ~0.1 us and, on a quiet
machine, p99 under 50 us with a second 1 kHz loop running, for 12-25 % of a core. Under heavy
load from other processes only ``rt_priority`` keeps the p99 near that.

Missed deadlines: when :meth:`~FixedRateLoop.wait` is called after the tick's deadline has
already passed, the tick is returned at once and counted as an *overrun*. When a tick runs later
than one period past its deadline (a body that took too long, or a VM stall), the grid points
that have also passed are *skipped* (never run) and the loop re-anchors on the next future grid
point, so it does not fire a burst of catch-up ticks. The grid itself is kept: deadlines stay
``t_0 + k * T``.

Input-triggered ticks: ``ticks(stop, trigger=...)`` (or ``wait(trigger)``) with a
:class:`Trigger` (fresh input on the node's control inboxes) starts a tick as soon as the
trigger is ready instead of at the deadline, so a stage does not sit on fresh data until its
next grid point. The clock stays the fallback and the bound: a triggered tick starts no sooner
than ``T - early`` after the previous one (``early_us``, default a quarter of the period: at
most 1.33x the nominal rate for a moment, never more), and a tick whose input is expected
(:meth:`Trigger.expecting`: a stream is live) waits up to ``grace_us`` (default a quarter of the
period) past its deadline for it before running without it. A triggered tick re-anchors the
grid on itself (the next deadline is one period later), so the loop follows the phase of its
input; its lateness is 0 and it is counted in ``triggered``.

Phase shift: :meth:`FixedRateLoop.shift_phase` moves the grid by a few microseconds (the
caller bounds it), and :class:`PhaseLock` computes the shift that keeps a periodic input
arriving ``lead`` before the tick that uses it (the interpolator locks onto the master's poses).

Statistics (since construction or :meth:`~FixedRateLoop.reset_stats`) live in fixed-size
log-spaced histograms, so memory stays bounded for long runs: lateness of each tick relative to
its deadline, period jitter ``|dt - T|`` between consecutive ticks, the tick's duration (from
the tick's start to the next call of ``wait``: the body), overruns, skipped ticks, ticks more
than 1 ms late, triggered ticks, time spent spinning and thread CPU time.

The clock is injectable (:class:`Clock`); :class:`ManualClock` is a deterministic clock for tests
that never really sleeps.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from typing import Annotated, Any, Protocol

import msgspec
from msgspec import Meta

__all__ = [
    "Clock",
    "FixedRateLoop",
    "LogHistogram",
    "LoopStatsSnapshot",
    "ManualClock",
    "PhaseLock",
    "StopFlag",
    "SystemClock",
    "TickInfo",
    "Trigger",
    "get_timer_slack_ns",
    "set_cpu_affinity",
    "set_process_realtime",
    "set_realtime_priority",
    "set_timer_slack_ns",
]

NS_PER_S = 1_000_000_000
LATE_THRESHOLD_NS = 1_000_000  # "ticks more than 1 ms late"

DEFAULT_TIMER_SLACK_NS = 1_000
DEFAULT_SPIN_US = 100.0  # initial adaptive margin
DEFAULT_SPIN_MIN_US = 20.0
DEFAULT_SPIN_MAX_US = 300.0
DEFAULT_SPIN_QUANTILE = 0.99
DEFAULT_SPIN_GUARD_US = 10.0
_OVERSHOOT_WINDOW = 512  # sleep overshoot samples kept for the adaptive margin
_ADAPT_EVERY = 64  # ticks between two updates of the adaptive margin
_STOP_POLL_NS = 20_000_000  # longest single sleep when a stop flag is polled

# --------------------------------------------------------------------------------------------
# Clocks
# --------------------------------------------------------------------------------------------


class Clock(Protocol):
    """What the loop needs from a clock: a monotonic time, a sleep and the thread CPU time."""

    def now_ns(self) -> int:
        """Monotonic time in nanoseconds."""
        ...

    def sleep_ns(self, duration_ns: int) -> None:
        """Sleep for at least ``duration_ns`` nanoseconds (may return later)."""
        ...

    def cpu_ns(self) -> int:
        """CPU time used by the calling thread, in nanoseconds."""
        ...


class SystemClock:
    """The real clock: ``time.perf_counter_ns`` (CLOCK_MONOTONIC on Linux) and ``time.sleep``."""

    def now_ns(self) -> int:
        """Monotonic time in nanoseconds."""
        return time.perf_counter_ns()

    def sleep_ns(self, duration_ns: int) -> None:
        """Sleep with ``time.sleep`` (``clock_nanosleep`` on Linux, releases the GIL)."""
        if duration_ns > 0:
            time.sleep(duration_ns / NS_PER_S)

    def cpu_ns(self) -> int:
        """CPU time of the calling thread (``CLOCK_THREAD_CPUTIME_ID``)."""
        return time.thread_time_ns()


class ManualClock:
    """A deterministic clock for tests: time only moves when the loop reads or sleeps.

    Parameters
    ----------
    start_ns : int
        Initial time.
    read_cost_ns : int
        Time that passes on each :meth:`now_ns` call (a busy-wait must make progress).
    oversleep_ns : int or callable
        Extra time a sleep takes beyond what was asked (the kernel's wake-up latency); a
        callable is called with the requested duration and returns the extra nanoseconds.
    """

    def __init__(
        self,
        start_ns: int = 0,
        *,
        read_cost_ns: int = 100,
        oversleep_ns: int | Callable[[int], int] = 0,
    ) -> None:
        if read_cost_ns <= 0:
            raise ValueError(f"ManualClock: read_cost_ns must be > 0, got {read_cost_ns}")
        self.t_ns = int(start_ns)
        self.read_cost_ns = int(read_cost_ns)
        self.oversleep_ns = oversleep_ns
        self.slept_ns = 0
        self.sleep_calls = 0
        self.busy_ns = 0

    def now_ns(self) -> int:
        """Return the current time, then advance it by ``read_cost_ns``."""
        t = self.t_ns
        self.t_ns += self.read_cost_ns
        self.busy_ns += self.read_cost_ns
        return t

    def sleep_ns(self, duration_ns: int) -> None:
        """Advance by ``duration_ns`` plus the configured oversleep."""
        if duration_ns <= 0:
            return
        extra = self.oversleep_ns(duration_ns) if callable(self.oversleep_ns) else self.oversleep_ns
        self.t_ns += int(duration_ns) + int(extra)
        self.slept_ns += int(duration_ns) + int(extra)
        self.sleep_calls += 1

    def cpu_ns(self) -> int:
        """Time spent in clock reads (the busy part), a stand-in for CPU time."""
        return self.busy_ns

    def advance(self, duration_ns: int) -> None:
        """Let ``duration_ns`` pass, e.g. to simulate the loop body's work or a stall."""
        if duration_ns < 0:
            raise ValueError(f"ManualClock.advance: negative duration {duration_ns}")
        self.t_ns += int(duration_ns)


# --------------------------------------------------------------------------------------------
# Timer slack (Linux prctl)
# --------------------------------------------------------------------------------------------

_PR_SET_TIMERSLACK = 29
_PR_GET_TIMERSLACK = 30
_libc: Any = None
_libc_loaded = False


def _get_libc() -> Any:
    """``libc`` through ctypes on Linux, else None (loaded once)."""
    global _libc, _libc_loaded
    if not _libc_loaded:
        _libc_loaded = True
        if sys.platform.startswith("linux"):
            try:
                lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
                lib.prctl.restype = ctypes.c_int
                lib.prctl.argtypes = [ctypes.c_int] + [ctypes.c_ulong] * 4
                _libc = lib
            except (OSError, AttributeError):
                _libc = None
    return _libc


def set_timer_slack_ns(slack_ns: int) -> bool:
    """Set the calling thread's timer slack.

    Parameters
    ----------
    slack_ns : int
        Slack in nanoseconds, >= 1 (0 would mean "reset to the default" for the kernel).

    Returns
    -------
    bool
        True if it was set, False on systems without ``PR_SET_TIMERSLACK`` or on failure.
    """
    if int(slack_ns) < 1:
        raise ValueError(f"set_timer_slack_ns: slack must be >= 1 ns, got {slack_ns}")
    libc = _get_libc()
    if libc is None:
        return False
    return libc.prctl(_PR_SET_TIMERSLACK, int(slack_ns), 0, 0, 0) == 0


def set_realtime_priority(priority: int) -> bool:
    """Switch the calling thread to ``SCHED_FIFO`` at ``priority`` (1..99).

    Returns
    -------
    bool
        True if applied; False when the system refuses (no privilege) or has no SCHED_FIFO.
    """
    if isinstance(priority, bool) or not isinstance(priority, int) or not 1 <= priority <= 99:
        raise ValueError(
            f"set_realtime_priority: priority must be an int in 1..99, got {priority!r}"
        )
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))  # 0: calling thread
    except OSError:
        return False
    return True


def set_process_realtime(priority: int, pid: int = 0) -> int | None:
    """Switch every thread of process ``pid`` (0: this one) to ``SCHED_FIFO`` at ``priority``.

    A real-time loop thread alone is not enough in Python: the threads that receive its input
    (Zenoh's, the subscription callbacks) and publish its output share the GIL with it, and a
    preempted one holds the chain up. Threads created later inherit the policy of their
    creator.

    Returns
    -------
    int or None
        The number of threads switched; None when the system refuses (no privilege), has no
        ``SCHED_FIFO`` or no ``/proc/PID/task`` (nothing is changed then, or only some).
    """
    if isinstance(priority, bool) or not isinstance(priority, int) or not 1 <= priority <= 99:
        raise ValueError(
            f"set_process_realtime: priority must be an int in 1..99, got {priority!r}"
        )
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        return None
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid or os.getpid()}/task")]
    except OSError:
        return None
    done = 0
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except ProcessLookupError:  # the thread ended meanwhile
            continue
        except OSError:
            return None
        done += 1
    return done


def set_cpu_affinity(cpus: list[int] | tuple[int, ...], pid: int = 0) -> bool:
    """Pin every thread of process ``pid`` (0: this one) to ``cpus``; False where refused."""
    if not hasattr(os, "sched_setaffinity"):
        return False
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid or os.getpid()}/task")]
    except OSError:
        tids = [pid]
    try:
        for tid in tids:
            with contextlib.suppress(ProcessLookupError):
                os.sched_setaffinity(tid, set(cpus))
    except OSError:
        return False
    return True


def get_timer_slack_ns() -> int | None:
    """The calling thread's timer slack in nanoseconds, or None where it cannot be read."""
    libc = _get_libc()
    if libc is None:
        return None
    value = libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)
    return None if value < 0 else int(value)


# --------------------------------------------------------------------------------------------
# Bounded statistics
# --------------------------------------------------------------------------------------------


class LogHistogram:
    """Histogram of non-negative nanosecond values with log-spaced bins (bounded memory).

    Bin 0 holds ``[0, min_ns)``; bin ``i >= 1`` holds
    ``[min_ns * 2**((i-1)/b), min_ns * 2**(i/b))`` with ``b = bins_per_octave``; the last bin
    also takes everything above ``max_ns``. A percentile is the geometric centre of its bin,
    clamped to the exact minimum and maximum seen, so its relative error is below
    ``2**(1/(2b)) - 1`` (2.2 % for b = 16) inside the range.

    Parameters
    ----------
    min_ns, max_ns : int
        Range with log resolution.
    bins_per_octave : int
        Resolution.
    """

    def __init__(
        self, min_ns: int = 100, max_ns: int = 10 * NS_PER_S, bins_per_octave: int = 16
    ) -> None:
        if not 0 < min_ns < max_ns:
            raise ValueError(f"LogHistogram: need 0 < min_ns < max_ns, got {min_ns}, {max_ns}")
        if bins_per_octave < 1:
            raise ValueError(f"LogHistogram: bins_per_octave must be >= 1, got {bins_per_octave}")
        self.min_ns = int(min_ns)
        self.max_ns = int(max_ns)
        self.bins_per_octave = int(bins_per_octave)
        self._n_log_bins = math.ceil(math.log2(max_ns / min_ns) * bins_per_octave)
        self.counts = [0] * (self._n_log_bins + 1)
        self.reset()

    def reset(self) -> None:
        """Forget every value."""
        for i in range(len(self.counts)):
            self.counts[i] = 0
        self.count = 0
        self.total = 0
        self.min_value: int | None = None
        self.max_value: int | None = None

    def add(self, value_ns: int) -> None:
        """Record one value (negative values are recorded as 0)."""
        v = value_ns if value_ns > 0 else 0
        if v < self.min_ns:
            idx = 0
        else:
            idx = 1 + int(math.log2(v / self.min_ns) * self.bins_per_octave)
            if idx > self._n_log_bins:
                idx = self._n_log_bins
        self.counts[idx] += 1
        self.count += 1
        self.total += v
        if self.max_value is None or v > self.max_value:
            self.max_value = v
        if self.min_value is None or v < self.min_value:
            self.min_value = v

    def percentile(self, q: float) -> int:
        """The ``q``-quantile (0 <= q <= 1, nearest rank) in ns; 0 when empty."""
        if not 0.0 <= q <= 1.0:
            raise ValueError(f"LogHistogram.percentile: q must be in [0, 1], got {q}")
        if self.count == 0 or self.min_value is None or self.max_value is None:
            return 0
        if q == 1.0:
            return self.max_value
        rank = max(1, math.ceil(round(q * self.count, 6)))  # round: 0.999 * 10000 > 9990
        seen = 0
        for idx, c in enumerate(self.counts):
            seen += c
            if seen >= rank:
                return self._representative(idx)
        return self.max_value

    def _representative(self, idx: int) -> int:
        assert self.min_value is not None and self.max_value is not None
        if idx == 0:
            centre = self.min_ns / 2
        elif idx == self._n_log_bins:  # the overflow bin has no meaningful centre
            return self.max_value
        else:
            centre = self.min_ns * 2 ** ((idx - 0.5) / self.bins_per_octave)
        return round(min(max(centre, self.min_value), self.max_value))

    def mean(self) -> float:
        """Mean of the recorded values in ns (0 when empty)."""
        return self.total / self.count if self.count else 0.0


# --------------------------------------------------------------------------------------------
# The loop
# --------------------------------------------------------------------------------------------


class StopFlag(Protocol):
    """Anything with ``is_set()``: ``threading.Event``, ``multiprocessing.Event``..."""

    def is_set(self) -> bool: ...


class Trigger(Protocol):
    """What an input-triggered loop asks of its inputs (``runtime.bus.node.InputTrigger``)."""

    def ready(self) -> bool:
        """True when fresh input is there for every live input stream."""
        ...

    def expecting(self) -> bool:
        """True while an input stream is live (a tick then waits up to the grace for it)."""
        ...

    def wait(self, timeout_ns: int) -> None:
        """Block until new input may have arrived, or ``timeout_ns`` passed."""
        ...


class PhaseLock:
    """Keeps a periodic input arriving ``lead_ns`` before the tick that consumes it.

    Each call of :meth:`update` takes the wait of one input (the consuming tick's start minus
    the input's arrival, in ``[0, T)``) and returns the grid shift to apply
    (:meth:`FixedRateLoop.shift_phase`): ``gain`` times the error to ``lead_ns``, wrapped to
    half a period either way and clamped to ``max_shift_ns``, so a tick is never shortened or
    lengthened by more than that (a rate error of ``max_shift_ns / T`` for that tick).

    Parameters
    ----------
    period_ns : float
        The loop's period.
    lead_ns : int
        Wanted wait between an input's arrival and its tick (absorbs the arrival jitter).
    gain : float
        Fraction of the error corrected per input, in (0, 1].
    max_shift_ns : int
        Largest shift per input.
    """

    def __init__(
        self, period_ns: float, lead_ns: int, gain: float = 0.3, max_shift_ns: int = 50_000
    ) -> None:
        if not period_ns > 0 or not 0 <= lead_ns < period_ns:
            raise ValueError(
                f"PhaseLock: need 0 <= lead_ns < period_ns, got {lead_ns}, {period_ns}"
            )
        if not 0.0 < gain <= 1.0 or max_shift_ns < 0:
            raise ValueError(f"PhaseLock: gain in (0, 1], max_shift_ns >= 0; got {gain}, "
                             f"{max_shift_ns}")  # fmt: skip
        self.period_ns = float(period_ns)
        self.lead_ns = int(lead_ns)
        self.gain = float(gain)
        self.max_shift_ns = int(max_shift_ns)

    def update(self, wait_ns: int) -> int:
        """The grid shift (ns; negative: ticks earlier) for one input that waited ``wait_ns``."""
        error = (wait_ns - self.lead_ns) % self.period_ns  # in [0, T)
        if error > self.period_ns / 2:
            error -= self.period_ns  # the tick came too soon after the input: later
        shift = -self.gain * error  # waited too long: ticks earlier
        return int(max(-self.max_shift_ns, min(self.max_shift_ns, shift)))


@dataclass(frozen=True)
class TickInfo:
    """One tick of a :class:`FixedRateLoop`.

    Attributes
    ----------
    index : int
        Grid index ``k``: the tick was due at ``deadline_ns = t_0 + k * T``.
    deadline_ns : int
        When the tick was due (clock time, ns).
    now_ns : int
        When :meth:`FixedRateLoop.wait` returned it.
    lateness_ns : int
        ``now_ns - deadline_ns`` (>= 0 except with a clock that runs backwards).
    dt_ns : int
        ``now_ns`` minus the previous tick's ``now_ns`` (0 for the first tick).
    overrun : bool
        The deadline had already passed when ``wait`` was called (the previous body, or a
        stall, took longer than the time left in the period).
    skipped : int
        Grid points after this tick that were dropped because this tick ran more than a
        period late; the next tick is ``index + skipped + 1``.
    triggered : bool
        The tick was started by its :class:`Trigger` (fresh input), not by the deadline.
    """

    index: int
    deadline_ns: int
    now_ns: int
    lateness_ns: int
    dt_ns: int
    overrun: bool
    skipped: int
    triggered: bool = False


@dataclass(frozen=True)
class LoopStatsSnapshot:
    """Statistics of a :class:`FixedRateLoop` since construction or the last reset.

    Times are in nanoseconds unless the name says otherwise. Percentiles come from log-spaced
    histograms (about 2 % resolution); maxima are exact. ``tick_*_ns`` is the duration of the
    tick's body (from :meth:`FixedRateLoop.wait` returning to its next call); ``triggered``
    counts the ticks started by fresh input (:class:`Trigger`).
    """

    name: str
    rate_hz: float
    ticks: int
    overruns: int
    skipped: int
    late_over_1ms: int
    late_over_1ms_per_10k: float
    lateness_p50_ns: int
    lateness_p99_ns: int
    lateness_max_ns: int
    lateness_mean_ns: float
    jitter_p50_ns: int
    jitter_p99_ns: int
    jitter_max_ns: int
    tick_p50_ns: int
    tick_p99_ns: int
    tick_max_ns: int
    triggered: int
    spin_margin_ns: int
    spin_fraction: float
    cpu_fraction: float
    wall_s: float
    timer_slack_ns: int | None
    rt_priority: int | None
    lateness_p999_ns: int = 0
    jitter_p999_ns: int = 0
    miss_run_max: int = 0
    """Longest run of consecutive missed deadlines: overrun ticks, each with the ticks it
    skipped (a stall of 50 periods followed by an overrun tick is a run of 51)."""

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (for a stats key or a log line)."""
        return asdict(self)


class FixedRateLoop:
    """Fixed-rate loop on absolute deadlines with a sleep-then-spin wait.

    Parameters
    ----------
    rate_hz : float
        Tick rate, > 0. The period is ``T = 1e9 / rate_hz`` ns; deadline ``k`` is
        ``t_0 + round(k * T)`` so there is no cumulative rounding drift.
    spin_us : float or "auto"
        Busy-wait margin before each deadline, in microseconds. ``"auto"`` (default) adapts it to
        the observed sleep overshoot, starting from ``DEFAULT_SPIN_US``; ``0`` is a pure sleep
        loop; a positive number is a fixed margin.
    timer_slack_ns : int or None
        Timer slack to set (Linux ``PR_SET_TIMERSLACK``) on each thread that calls
        :meth:`wait`; None leaves the thread's slack alone. Ignored where unsupported.
    name : str
        Label carried by the statistics.
    rt_priority : int or None
        ``SCHED_FIFO`` priority (1..99) for each thread that calls :meth:`wait`; None (default)
        keeps the normal policy. Falls back to the normal policy when not permitted.
    spin_min_us, spin_max_us : float
        Bounds of the adaptive margin.
    spin_quantile : float
        Quantile of the recent sleep overshoot the adaptive margin follows (0 < q <= 1).
    spin_guard_us : float
        Added to that quantile.
    early_us, grace_us : float or None
        Input-triggered ticks (a :class:`Trigger` given to :meth:`wait` or :meth:`ticks`):
        how long before its deadline fresh input may start a tick, and how long past it a tick
        waits for input that is expected; None: a quarter of the period each.
    clock : Clock, optional
        Time source and sleep; :class:`SystemClock` by default, :class:`ManualClock` in tests.
    """

    def __init__(
        self,
        rate_hz: float,
        *,
        spin_us: float | str = "auto",
        timer_slack_ns: int | None = DEFAULT_TIMER_SLACK_NS,
        name: str = "loop",
        rt_priority: int | None = None,
        spin_min_us: float = DEFAULT_SPIN_MIN_US,
        spin_max_us: float = DEFAULT_SPIN_MAX_US,
        spin_quantile: float = DEFAULT_SPIN_QUANTILE,
        spin_guard_us: float = DEFAULT_SPIN_GUARD_US,
        early_us: float | None = None,
        grace_us: float | None = None,
        clock: Clock | None = None,
    ) -> None:
        self.rate_hz = _check_positive("rate_hz", rate_hz)
        self.period_ns = NS_PER_S / self.rate_hz
        if self.period_ns < 1_000:
            raise ValueError(f"FixedRateLoop: rate_hz={rate_hz} is above 1 MHz")
        self.name = str(name)
        self.adaptive = _parse_spin(spin_us)
        lo = _check_non_negative("spin_min_us", spin_min_us)
        hi = _check_non_negative("spin_max_us", spin_max_us)
        if lo > hi:
            raise ValueError(f"FixedRateLoop: spin_min_us={lo} > spin_max_us={hi}")
        if not 0.0 < float(spin_quantile) <= 1.0:
            raise ValueError(f"FixedRateLoop: spin_quantile must be in (0, 1], got {spin_quantile}")
        self.spin_min_ns = int(lo * 1_000)
        self.spin_max_ns = int(hi * 1_000)
        self.spin_quantile = float(spin_quantile)
        self.spin_guard_ns = int(_check_non_negative("spin_guard_us", spin_guard_us) * 1_000)
        quarter_us = self.period_ns / 4_000
        early = quarter_us if early_us is None else _check_non_negative("early_us", early_us)
        grace = quarter_us if grace_us is None else _check_non_negative("grace_us", grace_us)
        if early * 1_000 >= self.period_ns:
            raise ValueError(f"FixedRateLoop: early_us={early} must be below the period")
        self.early_ns = int(early * 1_000)
        self.grace_ns = int(grace * 1_000)
        initial = DEFAULT_SPIN_US if self.adaptive else float(spin_us)  # type: ignore[arg-type]
        if self.adaptive:
            initial = min(max(initial * 1_000, self.spin_min_ns), self.spin_max_ns) / 1_000
        self.spin_margin_ns = int(initial * 1_000)
        if timer_slack_ns is not None and int(timer_slack_ns) < 1:
            raise ValueError(
                f"FixedRateLoop: timer_slack_ns must be >= 1 or None, got {timer_slack_ns}"
            )
        self.timer_slack_ns = None if timer_slack_ns is None else int(timer_slack_ns)
        if rt_priority is not None and (
            isinstance(rt_priority, bool)
            or not isinstance(rt_priority, int)
            or not 1 <= rt_priority <= 99
        ):
            raise ValueError(
                f"FixedRateLoop: rt_priority must be None or an int in 1..99, got {rt_priority!r}"
            )
        self.rt_priority = rt_priority
        self._rt_applied: bool | None = None  # unknown until a thread waits
        self.clock: Clock = clock if clock is not None else SystemClock()

        self._configured_threads: set[int] = set()
        self._anchor_ns: int | None = None
        self._anchor_index = 0
        self._next_index = 0
        self._last_now_ns: int | None = None
        self._overshoots: list[int] = []
        self._overshoot_pos = 0
        self._ticks_since_adapt = 0
        self._lateness = LogHistogram()
        self._jitter = LogHistogram()
        self._duration = LogHistogram()
        self._in_tick = False  # a tick was returned and its body has not ended yet
        self.reset_stats()

    # ----------------------------------------------------------------------------- schedule

    def deadline_ns(self, index: int) -> int:
        """Deadline of grid index ``index`` (the loop must have started)."""
        if self._anchor_ns is None:
            raise RuntimeError(f"FixedRateLoop {self.name!r}: not started (call wait() first)")
        return self._anchor_ns + round((index - self._anchor_index) * self.period_ns)

    def restart(self) -> None:
        """Re-anchor the grid: the next :meth:`wait` returns at once and starts a new grid.

        Use after a deliberate pause so the pause is not counted as an overrun.
        """
        if self._anchor_ns is not None:
            self._anchor_index = self._next_index
        self._anchor_ns = None
        self._last_now_ns = None
        self._in_tick = False

    def shift_phase(self, delta_ns: int) -> None:
        """Move every later deadline by ``delta_ns`` (negative: sooner); the rate is kept.

        The caller bounds the shift (:class:`PhaseLock`): the tick after it is that much
        shorter or longer. No-op before the loop started.
        """
        if self._anchor_ns is not None:
            self._anchor_ns += int(delta_ns)

    # ------------------------------------------------------------------------------ waiting

    def wait(self, trigger: Trigger | None = None) -> TickInfo:
        """Block until the next deadline (or, with ``trigger``, fresh input) and return the tick.

        The first call starts the grid (``t_0`` = now) and returns tick 0 at once.
        """
        tick = self._wait(None, trigger)
        assert tick is not None
        return tick

    def ticks(
        self,
        stop: StopFlag | None = None,
        max_ticks: int | None = None,
        trigger: Trigger | None = None,
    ) -> Iterator[TickInfo]:
        """Iterate over ticks until ``stop.is_set()`` or ``max_ticks`` ticks were produced.

        Long sleeps (slow rates) are cut into 20 ms slices so a stop request is seen quickly.
        With ``trigger`` a tick starts when fresh input is ready (module docstring).
        """
        produced = 0
        while max_ticks is None or produced < max_ticks:
            if stop is not None and stop.is_set():
                return
            tick = self._wait(stop, trigger)
            if tick is None:
                return
            produced += 1
            yield tick

    def _wait(self, stop: StopFlag | None, trigger: Trigger | None = None) -> TickInfo | None:
        clock = self.clock
        self._configure_thread()
        now = clock.now_ns()
        if self._in_tick and self._last_now_ns is not None:
            self._duration.add(now - self._last_now_ns)
        self._in_tick = False
        if self._anchor_ns is None:
            self._anchor_ns = now
            self._anchor_index = self._next_index
            if self._stats_start_ns is None:
                self._stats_start_ns = now
                self._stats_cpu_start_ns = clock.cpu_ns()
        index = self._next_index
        deadline = self.deadline_ns(index)
        overrun = now > deadline
        if trigger is not None and self._last_now_ns is not None:
            return self._wait_triggered(index, deadline, now, overrun, stop, trigger)
        if not overrun:
            now = self._sleep_until(deadline, now, stop)
            if now is None:
                return None
        return self._finish_tick(index, deadline, now, overrun)

    def _wait_triggered(
        self,
        index: int,
        deadline: int,
        now: int,
        overrun: bool,
        stop: StopFlag | None,
        trigger: Trigger,
    ) -> TickInfo | None:
        """Wait for fresh input between ``T - early`` after the last tick and the deadline
        (plus the grace while input is expected); sleep only, no spin (the input's callback
        needs the GIL)."""
        clock = self.clock
        assert self._last_now_ns is not None
        earliest = self._last_now_ns + round(self.period_ns) - self.early_ns
        limit = deadline + (self.grace_ns if trigger.expecting() else 0)
        while True:
            if now >= earliest and trigger.ready():
                return self._finish_triggered(index, deadline, now, overrun)
            if now >= limit:
                return self._finish_tick(index, deadline, now, overrun)
            if stop is not None and stop.is_set():
                return None
            if now < earliest:
                clock.sleep_ns(min(earliest - now, _STOP_POLL_NS))
            else:
                trigger.wait(min(limit - now, _STOP_POLL_NS))
            now = clock.now_ns()

    def _finish_triggered(self, index: int, deadline: int, now: int, overrun: bool) -> TickInfo:
        """A tick started by input: the grid re-anchors on it (next deadline one period on)."""
        self._anchor_ns = now
        self._anchor_index = index
        self._next_index = index + 1
        assert self._last_now_ns is not None
        dt = now - self._last_now_ns
        self._last_now_ns = now
        self._in_tick = True
        self._triggered += 1
        lateness = max(0, now - deadline)
        self._record_tick(lateness, dt, overrun, 0)
        return TickInfo(index, deadline, now, lateness, dt, overrun, 0, triggered=True)

    def _sleep_until(self, deadline: int, now: int, stop: StopFlag | None) -> int | None:
        """Sleep to ``deadline - margin``, spin to ``deadline``; return the wake time."""
        clock = self.clock
        margin = self.spin_margin_ns
        wake_target = deadline - margin
        while now < wake_target:
            remaining = wake_target - now
            if stop is not None:
                if stop.is_set():
                    return None
                remaining = min(remaining, _STOP_POLL_NS)
            asked_end = now + remaining
            clock.sleep_ns(remaining)
            now = clock.now_ns()
            if asked_end == wake_target:
                self._record_overshoot(now - wake_target)
        spin_start = now
        while now < deadline:
            now = clock.now_ns()
        self._spin_ns += now - spin_start
        return now

    def _finish_tick(self, index: int, deadline: int, now: int, overrun: bool) -> TickInfo:
        lateness = now - deadline
        skipped = 0
        if lateness >= self.period_ns:
            # Drop every grid point that has already passed; re-anchor on the next future one.
            assert self._anchor_ns is not None
            newest_past = self._anchor_index + math.floor((now - self._anchor_ns) / self.period_ns)
            while self.deadline_ns(newest_past + 1) <= now:  # guard against float rounding
                newest_past += 1
            skipped = max(0, newest_past - index)
        self._next_index = index + skipped + 1
        dt = 0 if self._last_now_ns is None else now - self._last_now_ns
        self._last_now_ns = now
        self._in_tick = True
        self._record_tick(lateness, dt, overrun, skipped)
        return TickInfo(index, deadline, now, lateness, dt, overrun, skipped)

    # ----------------------------------------------------------------- thread settings

    def _configure_thread(self) -> None:
        """Timer slack and scheduling policy, once per thread that waits."""
        ident = threading.get_ident()
        if ident in self._configured_threads:
            return
        self._configured_threads.add(ident)
        if self.timer_slack_ns is not None:
            set_timer_slack_ns(self.timer_slack_ns)
        if self.rt_priority is not None:
            self._rt_applied = set_realtime_priority(self.rt_priority)

    # ------------------------------------------------------------------------ adaptive spin

    def _record_overshoot(self, overshoot_ns: int) -> None:
        if not self.adaptive:
            return
        if len(self._overshoots) < _OVERSHOOT_WINDOW:
            self._overshoots.append(overshoot_ns)
        else:
            self._overshoots[self._overshoot_pos] = overshoot_ns
            self._overshoot_pos = (self._overshoot_pos + 1) % _OVERSHOOT_WINDOW
        self._ticks_since_adapt += 1
        if self._ticks_since_adapt >= _ADAPT_EVERY:
            self._ticks_since_adapt = 0
            self._adapt_margin()

    def _adapt_margin(self) -> None:
        ordered = sorted(self._overshoots)
        rank = max(1, math.ceil(round(self.spin_quantile * len(ordered), 6)))
        target = ordered[rank - 1] + self.spin_guard_ns
        self.spin_margin_ns = int(min(max(target, self.spin_min_ns), self.spin_max_ns))

    # ------------------------------------------------------------------------------- stats

    def _record_tick(self, lateness: int, dt: int, overrun: bool, skipped: int) -> None:
        self._ticks += 1
        self._miss_run = self._miss_run + 1 + skipped if overrun else 0
        self._miss_run_max = max(self._miss_run_max, self._miss_run)
        self._lateness.add(lateness)
        if dt > 0:
            self._jitter.add(abs(dt - round(self.period_ns)))
        if overrun:
            self._overruns += 1
        self._skipped += skipped
        if lateness > LATE_THRESHOLD_NS:
            self._late_over_1ms += 1

    def reset_stats(self) -> None:
        """Start the statistics afresh (the schedule and the adaptive margin are kept)."""
        self._ticks = 0
        self._overruns = 0
        self._skipped = 0
        self._late_over_1ms = 0
        self._miss_run = self._miss_run_max = 0
        self._spin_ns = 0
        self._triggered = 0
        self._lateness.reset()
        self._jitter.reset()
        self._duration.reset()
        started = self._anchor_ns is not None
        self._stats_start_ns: int | None = self.clock.now_ns() if started else None
        self._stats_cpu_start_ns = self.clock.cpu_ns() if started else 0

    def stats(self) -> LoopStatsSnapshot:
        """Snapshot of the statistics (cheap; CPU time is the calling thread's)."""
        if self._stats_start_ns is None:
            wall_ns = 0
            cpu_ns = 0
        else:
            wall_ns = self.clock.now_ns() - self._stats_start_ns
            cpu_ns = self.clock.cpu_ns() - self._stats_cpu_start_ns
        lat, jit, dur = self._lateness, self._jitter, self._duration
        return LoopStatsSnapshot(
            name=self.name,
            rate_hz=self.rate_hz,
            ticks=self._ticks,
            overruns=self._overruns,
            skipped=self._skipped,
            late_over_1ms=self._late_over_1ms,
            late_over_1ms_per_10k=10_000 * self._late_over_1ms / self._ticks
            if self._ticks
            else 0.0,
            lateness_p50_ns=lat.percentile(0.50),
            lateness_p99_ns=lat.percentile(0.99),
            lateness_max_ns=lat.max_value or 0,
            lateness_mean_ns=lat.mean(),
            jitter_p50_ns=jit.percentile(0.50),
            jitter_p99_ns=jit.percentile(0.99),
            jitter_max_ns=jit.max_value or 0,
            tick_p50_ns=dur.percentile(0.50),
            tick_p99_ns=dur.percentile(0.99),
            tick_max_ns=dur.max_value or 0,
            triggered=self._triggered,
            lateness_p999_ns=lat.percentile(0.999),
            jitter_p999_ns=jit.percentile(0.999),
            miss_run_max=self._miss_run_max,
            spin_margin_ns=self.spin_margin_ns,
            spin_fraction=self._spin_ns / wall_ns if wall_ns > 0 else 0.0,
            cpu_fraction=cpu_ns / wall_ns if wall_ns > 0 else 0.0,
            wall_s=wall_ns / NS_PER_S,
            timer_slack_ns=self.timer_slack_ns,
            rt_priority=self.rt_priority if self._rt_applied else None,
        )


def _check_positive(name: str, value: float) -> float:
    v = _check_number(name, value)
    if v <= 0:
        raise ValueError(f"FixedRateLoop: {name} must be > 0, got {value!r}")
    return v


def _check_non_negative(name: str, value: float) -> float:
    v = _check_number(name, value)
    if v < 0:
        raise ValueError(f"FixedRateLoop: {name} must be >= 0, got {value!r}")
    return v


def _check_number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"FixedRateLoop: {name} must be a number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"FixedRateLoop: {name} must be finite, got {value!r}")
    return v


def _parse_spin(spin_us: float | str) -> bool:
    """True for the adaptive margin, False for a fixed one (validated)."""
    if isinstance(spin_us, str):
        if spin_us != "auto":
            raise ValueError(f"FixedRateLoop: spin_us must be 'auto' or a number, got {spin_us!r}")
        return True
    _check_non_negative("spin_us", spin_us)
    return False


class LoopParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Fixed-rate loop settings shared by the real-time node kinds (a base of their Params).

    ``spin_us``: busy-wait margin before each deadline, microseconds; ``None`` = adaptive
    (precise, 12-26 % of a core at 1 kHz), 0 = sleep only (about 50 us late at the median on
    this VM, nearly no CPU: right when several 1 kHz nodes share two cores).
    ``rt_priority``: SCHED_FIFO priority of the loop thread (needs root or CAP_SYS_NICE).
    """

    rate_hz: Annotated[float, Meta(ge=1.0, le=10_000.0, description="loop rate (Hz)")] = 1000.0
    spin_us: (
        Annotated[
            float,
            Meta(ge=0.0, description="busy-wait margin (us) before each tick; null = adaptive"),
        ]
        | None
    ) = None
    rt_priority: (
        Annotated[
            int, Meta(ge=1, le=99, description="SCHED_FIFO priority of the loop (null: normal)")
        ]
        | None
    ) = None

    def make_loop(self, name: str) -> FixedRateLoop:
        """The :class:`FixedRateLoop` these settings describe."""
        spin = "auto" if self.spin_us is None else self.spin_us
        return FixedRateLoop(self.rate_hz, name=name, spin_us=spin, rt_priority=self.rt_priority)
