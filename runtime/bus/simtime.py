"""A node's side of the sim clock: lock-step exchanges, tick-gated inboxes, a wall-clock guard.

In a launch with ``[clock] mode = "sim"`` (:mod:`runtime.control.simclock`) one node owns the
clock and every other participant answers it. Time is ``tick * step_ns``; no node reads the
wall clock for anything that changes what it publishes.

One exchange (``t0``, ``n`` ticks)
----------------------------------
1. The owner puts a :class:`~runtime.bus.messages.Clock` on ``{prefix}/clock/tick``: ``tick =
   t0``, ``n_ticks = n`` and the *manifest*: every ``(key, seq)`` the participants published
   in the previous exchange, participants by name, each in its own publication order.
2. Every participant (the owner too) waits until it holds each manifest message that its
   subscriptions match, then runs the ticks ``t0 .. t0 + n - 1``. Before tick ``t`` it
   *releases* into its inboxes the held messages published in tick ``t - n`` (in manifest
   order), so a message is seen exactly one exchange after it was published, whatever the
   processes' speed. Each message published during a tick carries ``tick`` and is stamped
   ``stamp_ns = tick * step_ns``.
3. Every participant answers with a :class:`~runtime.bus.messages.ClockAck` (``tick = t0``,
   ``published``: its ``(key, seq)`` of the exchange). The owner waits for every answer,
   paces to ``realtime_factor`` and starts the next exchange.

Before tick 0 the owner puts hellos (``n_ticks = 0``) until every participant has answered
one. Lost messages do not deadlock the run: while it waits, the owner puts the same Clock
again every :data:`RESEND_S`, and a participant answers a Clock it has already run with its
answer again. No wait is silent: after ``guard_s`` of wall-clock time the waiting node raises
:class:`SimClockError`, naming the node and the tick (or the key and ``seq``) that did not
come, and exits 1, which ends the launch.

Messages without a ``tick`` (a client outside the lock-step, an emergency stop from
``lfd estop``) are delivered when they arrive, as in real time.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from typing import Any

import msgspec
import zenoh

from runtime.bus.keys import Keys
from runtime.bus.messages import Clock, ClockAck, MessageError, RejectCounter, decode, encode
from runtime.control.loop import TickInfo
from runtime.control.simclock import HELLO_GUARD_S, ClockSpec

__all__ = ["RESEND_S", "SimClockError", "SimTime", "TickHead", "peek_tick"]

SWITCH_INTERVAL_S = 1e-4
"""GIL switch interval of a node on the sim clock (Python's default is 5 ms)."""
RESEND_S = 0.5
"""While waiting for answers, the owner puts its Clock again this often (wall clock, s)."""
_POLL_S = 0.05


class SimClockError(RuntimeError):
    """A sim-clock wait ran out of wall-clock time (the guard): who did not answer, and when."""


class TickHead(msgspec.Struct):
    """The two base fields of a payload that the gate needs, read without the rest."""

    seq: int = -1
    tick: int | None = None


_TICK_HEAD = msgspec.msgpack.Decoder(TickHead)


def peek_tick(payload: bytes) -> tuple[int, int | None]:
    """``(seq, tick)`` of an encoded message; ``(-1, None)`` when it does not decode."""
    try:
        head = _TICK_HEAD.decode(payload)
    except (msgspec.MsgspecError, ValueError, TypeError, RecursionError):
        return -1, None
    return head.seq, head.tick if isinstance(head.tick, int) else None


class SimTime:
    """The sim clock as one node sees it (owner or participant).

    Parameters
    ----------
    spec : ClockSpec
        The launch's clock.
    name : str
        This node's name.
    keys : Keys
        Key builder of the launch.
    session : zenoh.Session
        The node's session.
    stopping : threading.Event
        Set when the node stops (every wait returns then).
    log : logging.Logger
        The node's logger.
    rejects : RejectCounter
        Where undecodable clock payloads are counted.
    """

    def __init__(
        self,
        spec: ClockSpec,
        name: str,
        keys: Keys,
        session: zenoh.Session,
        stopping: threading.Event,
        log: logging.Logger,
        rejects: RejectCounter,
    ) -> None:
        self.spec = spec
        self.name = name
        self.keys = keys
        self.step_ns = spec.step_ns
        self.n = spec.exchange_ticks
        self.is_owner = bool(spec.owner) and spec.owner == name
        self.tick = 0
        self.exchanges = 0
        self.wait_ns = 0  # wall time spent waiting for others
        self.wall_start_ns: int | None = None  # wall clock at tick 0
        self._stopping = stopping
        self._log = log
        self._rejects = rejects
        self._thread = threading.get_ident()  # the node's main thread: setup, run, shutdown
        self._main_clock = time.pthread_getcpuclockid(self._thread)
        self._cpu0 = (0.0, 0.0)  # CPU time of the process and its main thread at tick 0
        self._active = False
        self._published: list[tuple[str, int]] = []
        self._order: dict[tuple[str, int], int] = {}
        self._gated: list[Any] = []  # inboxes (runtime.bus.node._Queue)
        self._matches: dict[str, list[Any]] = {}
        self.cond = threading.Condition(threading.Lock())  # the protocol's messages
        self._data = threading.Condition(threading.Lock())  # held messages (manifest waits)
        self._awaiting = False  # the clock's thread waits for a manifest
        self._clocks: list[Clock] = []
        self._acks: dict[str, ClockAck] = {}
        self._t0: int | None = None  # exchange being run
        self._next: int | None = None  # participant: the exchange it expects
        self._last: Clock | ClockAck | None = None  # the last sent, repeated when lost
        self._left: set[str] = set()
        self._owner_stopped = False
        self._outbox: list[tuple[Any, bytes]] = []  # puts of this exchange, sent at its end
        self._clock_pub = session.declare_publisher(
            keys.clock() if self.is_owner else keys.clock_ack(name),
            congestion_control=zenoh.CongestionControl.BLOCK,
            express=False,  # batched with the data put before it: cheaper, in order
        )
        self._seq = 0
        listen = keys.clock_ack_all() if self.is_owner else keys.clock()
        self._sub = session.declare_subscriber(listen, self._on_sample)

    # ------------------------------------------------------------------ time and stamping

    def now_ns(self) -> int:
        """Simulated time of the current tick (ns)."""
        return self.tick * self.step_ns

    def _in_tick(self) -> bool:
        """Whether the caller runs a tick on the clock's thread."""
        return self._active and threading.get_ident() == self._thread

    def note(self, key: str, seq: int) -> tuple[int | None, int | None]:
        """A publication: ``(tick, stamp_ns)``.

        In a tick on the clock's thread: the tick and its time (the message goes into this
        exchange's answer). Elsewhere on that thread (set-up, shutdown): no tick, stamped
        with the current simulated time. On another thread (heartbeat, Stats, queries):
        ``(None, None)``, a wall-time message."""
        if threading.get_ident() != self._thread:
            return None, None
        if self._active:
            self._published.append((key, seq))
            return self.tick, self.tick * self.step_ns
        return None, self.now_ns()

    def defer(self, publisher: Any, payload: bytes) -> bool:
        """Hold a put made during a tick until the end of the exchange (True), so that the
        exchange's messages leave together: Zenoh then batches them, and each receiver
        wakes once per exchange instead of once per message. Nobody may see them sooner
        anyway (they are delivered one exchange later). False outside a tick."""
        if self._in_tick():
            self._outbox.append((publisher, payload))
            return True
        return False

    def flush(self) -> None:
        """Send the exchange's held puts, in the order they were made."""
        outbox, self._outbox = self._outbox, []
        for publisher, payload in outbox:
            publisher.put(payload)

    def retick(self, key: str, payload: bytes) -> bytes:
        """A recorded payload put again during a tick: with this tick and its time as
        ``stamp_ns`` (and in the answer); its other fields as recorded. Outside a tick, or a
        payload that does not decode, it goes out unchanged."""
        if not self._in_tick():
            return payload
        try:
            msg = decode(payload)
        except MessageError:
            return payload
        tick, stamp = self.note(key, msg.seq)
        return encode(msgspec.structs.replace(msg, tick=tick, stamp_ns=stamp))

    # ------------------------------------------------------------------ gated inboxes

    def gate(self, inbox: Any) -> None:
        """Deliver ``inbox``'s tick-stamped messages by tick (see the module docstring)."""
        inbox._sim = self
        inbox._now_ns = self.now_ns
        self._gated.append(inbox)
        self._matches.clear()

    def arrived(self) -> None:
        """A held message arrived (called by an inbox): wake a waiting manifest check."""
        if self._awaiting:
            with self._data:
                self._data.notify_all()

    def _inboxes_of(self, key: str) -> list[Any]:
        found = self._matches.get(key)
        if found is None:
            target = zenoh.KeyExpr(key)
            found = [
                i for i in self._gated if any(zenoh.KeyExpr(e).intersects(target) for e in i.exprs)
            ]
            self._matches[key] = found
        return found

    def _wait_manifest(self, clock: Clock) -> None:
        need: Counter[tuple[int, str, int]] = Counter()
        boxes: dict[int, Any] = {}
        for key, seq in clock.manifest:
            for inbox in self._inboxes_of(key):
                need[(id(inbox), key, seq)] += 1
                boxes[id(inbox)] = inbox
        missing = list(need.items())
        deadline = time.monotonic() + self.spec.guard_s
        t_wait = time.perf_counter_ns()
        self._awaiting = True
        with self._data:
            while missing:
                missing = [
                    (k, n) for k, n in missing if boxes[k[0]]._arrived.get((k[1], k[2]), 0) < n
                ]
                if not missing or self._stopping.is_set():
                    break
                if time.monotonic() > deadline:
                    (_, key, seq), _n = missing[0]
                    raise SimClockError(
                        f"{self.name}: tick {clock.tick}: {key} seq {seq}, named by the clock's "
                        f"manifest, did not arrive within guard_s {self.spec.guard_s:g} s "
                        f"({len(missing)} message(s) missing)"
                    )
                self._data.wait(_POLL_S)
        self._awaiting = False
        self.wait_ns += time.perf_counter_ns() - t_wait

    def _start_counting(self) -> None:
        self.wall_start_ns = time.perf_counter_ns()
        self._cpu0 = (time.process_time(), time.clock_gettime(self._main_clock))

    def gauges(self) -> dict[str, float]:
        """``sim.time_s`` (simulated time now), ``sim.wall_s`` (wall time since tick 0),
        ``sim.realtime_factor`` (their ratio), ``sim.wait_s`` (wall time spent waiting for
        the others), ``sim.exchanges``, ``sim.ticks``, and the CPU time of the process
        (``sim.cpu_s``) and of its main thread (``sim.main_cpu_s``) since tick 0."""
        wall = 0.0
        if self.wall_start_ns is not None:
            wall = (time.perf_counter_ns() - self.wall_start_ns) / 1e9
        sim_s = self.now_ns() / 1e9
        return {
            "sim.time_s": sim_s,
            "sim.wall_s": wall,
            "sim.realtime_factor": sim_s / wall if wall > 0 else 0.0,
            "sim.wait_s": self.wait_ns / 1e9,
            "sim.exchanges": float(self.exchanges),
            "sim.ticks": float(self.tick),
            "sim.cpu_s": time.process_time() - self._cpu0[0],
            "sim.main_cpu_s": time.clock_gettime(self._main_clock) - self._cpu0[1],
        }

    def summary(self) -> str:
        """One line: ticks, simulated and wall time, the achieved realtime factor."""
        g = self.gauges()
        return (
            f"sim clock: {self.tick} ticks = {g['sim.time_s']:.2f} s simulated in "
            f"{g['sim.wall_s']:.2f} s wall since tick 0 (realtime factor "
            f"{g['sim.realtime_factor']:.2f}), {g['sim.wait_s']:.2f} s waiting for the others, "
            f"{self.exchanges} exchanges"
        )

    def release_all(self) -> None:
        """Deliver every held message now (a node that stops keeps nothing back)."""
        for inbox in self._gated:
            inbox._release(2**62, self.now_ns(), self._order)

    def _release(self, tick: int) -> None:
        now = tick * self.step_ns
        for inbox in self._gated:
            inbox._release(tick - self.n, now, self._order)

    # ------------------------------------------------------------------ the protocol's I/O

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            msg = self.keys.decode(key, sample.payload.to_bytes())
        except MessageError as exc:
            self._rejects.record(key, exc)
            return
        with self.cond:
            if isinstance(msg, ClockAck) and self.is_owner:
                if msg.leaving:
                    self._left.add(msg.node)
                self._acks[msg.node] = msg
            elif isinstance(msg, Clock) and not self.is_owner:
                self._clocks.append(msg)
            self.cond.notify_all()

    def _put(self, msg: Clock | ClockAck) -> None:
        """Stamp and send a message of the protocol; it is kept as the one to repeat."""
        self._last = msg.stamped(self._seq, self.now_ns())
        self._seq += 1
        self._clock_pub.put(encode(self._last))

    # ------------------------------------------------------------------ the ticks

    def ticks(self, divisor: int = 1) -> Iterator[TickInfo]:
        """Run the clock; yield every ``divisor``-th tick (the caller's body runs there).

        Returns when the node stops. Raises :class:`SimClockError` when the guard runs out.
        """
        # The GIL comes back from the subscription threads within 0.1 ms instead of 5 ms:
        # every put releases it, and the next tick waits for it (as a real-time loop does).
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        run = self._owner_exchanges if self.is_owner else self._participant_exchanges
        try:
            for clock in run():
                yield from self._run_exchange(clock, divisor)
                if self._stopping.is_set():
                    break
                if not self.is_owner:
                    self._answer(clock)
        finally:
            self._active = False
            self._farewell()

    def _run_exchange(self, clock: Clock, divisor: int) -> Iterator[TickInfo]:
        if self.step_ns == 0 or self.n == 0:  # a client: the clock's own step and exchange
            self.step_ns, self.n = clock.step_ns, clock.n_ticks
        self._order = {entry: i for i, entry in enumerate(clock.manifest)}
        self._wait_manifest(clock)
        self._published = []
        self._t0 = clock.tick
        if self.wall_start_ns is None:
            self._start_counting()
        for t in range(clock.tick, clock.tick + clock.n_ticks):
            self.tick = t
            self._release(t)
            self._active = True
            if t % divisor == 0:
                now = t * self.step_ns
                yield TickInfo(t // divisor, now, now, 0, divisor * self.step_ns, False, 0)
            self._active = False
            if self._stopping.is_set():
                self.flush()
                return
        self.flush()
        self.tick = clock.tick + clock.n_ticks
        self.exchanges += 1

    # -- participant

    def _participant_exchanges(self) -> Iterator[Clock]:
        while True:
            clock = self._next_clock()
            if clock is None:
                return
            yield clock
            self._next = clock.tick + clock.n_ticks

    def _next_clock(self) -> Clock | None:
        """The next exchange to run (hellos and repeats are answered on the way)."""
        guard = HELLO_GUARD_S if self._next is None else self.spec.guard_s
        deadline = time.monotonic() + guard
        t_wait = time.perf_counter_ns()
        try:
            while not self._stopping.is_set():
                with self.cond:
                    if not self._clocks:
                        self.cond.wait(_POLL_S)
                    clocks, self._clocks = self._clocks, []
                for i, clock in enumerate(clocks):
                    if self._sort_clock(clock):
                        with self.cond:
                            self._clocks = clocks[i + 1 :] + self._clocks
                        return clock
                if self._owner_stopped:
                    deadline = time.monotonic() + guard  # the launch is ending: wait for it
                elif time.monotonic() > deadline:
                    waited = "its first exchange" if self._next is None else f"tick {self._next}"
                    raise SimClockError(
                        f"{self.name}: the clock owner {self.spec.owner!r} did not send "
                        f"{waited} within {guard:g} s (wall clock)"
                    )
            return None
        finally:
            self.wait_ns += time.perf_counter_ns() - t_wait

    def _sort_clock(self, clock: Clock) -> bool:
        """Whether ``clock`` is the exchange to run now; answer a hello or a repeat."""
        tick = clock.tick if isinstance(clock.tick, int) else -1
        if clock.stopped:
            self._owner_stopped = True
            return False
        if clock.n_ticks == 0:  # a hello: say we are here
            if self._next is None:
                self._put(ClockAck(node=self.name, tick=tick, n_ticks=0))
            return False
        if self._next is None or tick == self._next:
            return True
        if tick < self._next and self._last is not None and self._last.tick == tick:
            self._clock_pub.put(encode(self._last))  # our answer was lost: again
            return False
        if tick < self._next:
            return False
        raise SimClockError(
            f"{self.name}: the clock jumped from tick {self._next} to tick {tick}: an exchange "
            "was missed"
        )

    def _answer(self, clock: Clock) -> None:
        self._put(
            ClockAck(
                node=self.name, tick=clock.tick, n_ticks=clock.n_ticks, published=self._published
            )
        )

    def _farewell(self) -> None:
        """The owner's last Clock (``stopped``), or a participant's leaving answer."""
        self.flush()
        if self.is_owner:
            last: Clock | ClockAck = Clock(
                tick=self.tick, n_ticks=0, step_ns=self.step_ns, stopped=True
            )
        else:
            last = ClockAck(
                node=self.name,
                tick=self._t0 if self._t0 is not None else 0,
                n_ticks=self.n,
                published=self._published if self._t0 is not None else [],
                leaving=True,
            )
        try:
            self._put(last)
        except Exception as exc:  # the session may be closing
            self._log.debug("clock: last message not sent: %s", exc)

    # -- owner

    def _owner_exchanges(self) -> Iterator[Clock]:
        waiting = set(self.spec.participants)
        self._hello(waiting)
        manifest: list[tuple[str, int]] = []
        t0 = 0
        wall0 = time.monotonic()
        self._start_counting()
        while not self._stopping.is_set():
            clock = Clock(tick=t0, n_ticks=self.n, step_ns=self.step_ns, manifest=manifest)
            with self.cond:
                self._acks = {k: a for k, a in self._acks.items() if a.leaving}
            self._put(clock)
            yield clock
            if self._stopping.is_set():
                return
            manifest = self._collect(clock, waiting)
            self._pace(wall0, t0 + self.n)
            t0 += self.n

    def _hello(self, waiting: set[str]) -> None:
        deadline = time.monotonic() + HELLO_GUARD_S
        next_put = 0.0
        while not self._stopping.is_set():
            with self.cond:
                joined = {n for n, a in self._acks.items() if a.n_ticks == 0 or a.leaving}
                missing = sorted(waiting - joined)
                if not missing:
                    return
                if time.monotonic() >= next_put:
                    self._put(Clock(tick=0, n_ticks=0, step_ns=self.step_ns))
                    next_put = time.monotonic() + 0.1
                if time.monotonic() > deadline:
                    raise SimClockError(
                        f"{self.name}: sim clock: {', '.join(missing)} did not join within "
                        f"{HELLO_GUARD_S:g} s (wall clock) of the start"
                    )
                self.cond.wait(_POLL_S)

    def _collect(self, clock: Clock, waiting: set[str]) -> list[tuple[str, int]]:
        """Every participant's answer to ``clock``: the next manifest."""
        deadline = time.monotonic() + self.spec.guard_s
        next_put = time.monotonic() + RESEND_S
        t_wait = time.perf_counter_ns()
        with self.cond:
            while True:
                answered = {
                    n for n, a in self._acks.items() if a.tick == clock.tick and a.n_ticks > 0
                }
                waiting -= self._left
                missing = sorted(waiting - answered)
                if not missing or self._stopping.is_set():
                    break
                now = time.monotonic()
                if now > deadline:
                    raise SimClockError(
                        f"{self.name}: sim clock: {', '.join(missing)} did not answer tick "
                        f"{clock.tick} within guard_s {self.spec.guard_s:g} s (wall clock)"
                    )
                if now >= next_put and self._last is not None:
                    self._clock_pub.put(encode(self._last))  # this exchange's Clock, again
                    next_put = now + RESEND_S
                self.cond.wait(_POLL_S)
            parts = {
                n: a.published
                for n, a in self._acks.items()
                if a.tick == clock.tick and a.n_ticks > 0 and n in self.spec.participants
            }
        self.wait_ns += time.perf_counter_ns() - t_wait
        parts[self.name] = self._published
        return [entry for name in sorted(parts) for entry in parts[name]]

    def _pace(self, wall0: float, tick: int) -> None:
        rtf = self.spec.realtime_factor
        if rtf <= 0:
            return
        target = wall0 + tick * self.step_ns / 1e9 / rtf
        delay = target - time.monotonic()
        if delay > 0:
            self._stopping.wait(delay)
