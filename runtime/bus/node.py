"""The node base: one OS process, one Zenoh session, typed publishers and subscribers.

A node kind is a subclass of :class:`Node` with a ``kind`` name and a frozen ``Params``
``msgspec.Struct`` (constraints in the types, see :mod:`runtime.bus.tables`), registered in the
entry-point group ``lfd.nodes``::

    class Params(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
        rate_hz: Annotated[float, Meta(ge=1, description="loop rate")] = 1000.0

    class MyNode(Node):
        kind = "my_node"
        Params = Params

        def setup(self) -> None:
            self.cmd = self.subscribe(self.keys.slave_servo_cp("right"), Setpoint)  # latest
            self.out = self.publisher(self.keys.slave_measured_cp("right"), SlaveState)

        def run(self) -> None:
            for tick in self.loop_ticks(FixedRateLoop(self.params.rate_hz)):
                sp = self.cmd.latest  # newest setpoint or None
                ...
                self.out.put(SlaveState(...))

Lifecycle (:meth:`Node.main`)
-----------------------------
1. SIGINT and SIGTERM handlers are installed; they only set :attr:`Node.stopping`.
2. The Zenoh session is opened from ``context.zenoh`` (see :mod:`runtime.bus.zenoh_config`).
3. The heartbeat and stats publishers are declared, then :meth:`Node.setup` declares the
   node's own publishers and subscribers.
4. The liveliness token ``keys.alive(name)`` is declared: *alive means set up* (every
   subscriber exists), so a launcher waiting on liveliness may start the next node.
5. A background thread publishes :class:`~runtime.bus.messages.Heartbeat` on
   ``keys.heartbeat(name)`` and :class:`~runtime.bus.messages.Stats` on ``keys.stats(name)`` at
   ``heartbeat_hz`` (1 Hz). ``Stats.counters`` holds the node's counters (see
   :meth:`Node.counters`), including rejected payloads per key and reason.
6. :meth:`Node.run` runs until :attr:`Node.stopping` is set (default: just waits).
7. Shutdown, whatever happened: stop the heartbeat thread, log a loop-stats line per loop,
   :meth:`Node.teardown`, publish a last Stats and a ``DISABLED`` heartbeat, undeclare every
   subscriber, publisher and the token, close the session. Exit code 0 when the node stopped
   on a signal or ``run`` returned, 1 when ``setup``, ``run`` or ``teardown`` raised (logged
   with its traceback).

Subscriptions
-------------
Zenoh calls the node's callback on its own thread; the callback decodes and validates the
payload (:meth:`runtime.bus.keys.Keys.decode`: the message, then its agreement with the key,
e.g. a MasterPose's ``arm`` with the arm of ``master/{arm}/measured_cp``) and only enqueues
the message. Decoding there means the control loop receives ready-made messages and that an
invalid payload is counted on arrival even if the node never reads that inbox. An invalid
payload (not msgpack, wrong kind, missing field, NaN, another arm than the key's, ...) is
counted by a :class:`~runtime.bus.messages.RejectCounter` under its key and reason, logged
with rate limiting, and dropped; the node never dies on it.

- ``mode="latest"``: a ring of one. :attr:`Inbox.latest` is the newest valid message (sticky),
  :meth:`Inbox.take` returns it once. Overwritten unread messages count as ``dropped``. For
  control inputs, which only ever need the newest sample.
- ``mode="fifo"``: an unbounded queue that never drops (the recorder); :meth:`Inbox.take`
  pops the oldest, :meth:`Inbox.drain` empties it.

Both have a blocking :meth:`Inbox.get` that returns ``None`` on timeout or when the node stops.
:meth:`Node.subscribe_raw` gives undecoded :class:`RawSample` objects (for the recorder).

An :class:`InputTrigger` over "latest" inboxes lets a fixed-rate loop start its tick when
fresh input has arrived on every live stream (``Node.loop_ticks(loop, trigger)``, see
:mod:`runtime.control.loop`): the slave steps when its setpoints arrive.

Publishing off the control thread
---------------------------------
:meth:`Node.publish_thread` gives the node's :class:`PublishThread`: the control thread hands
it a message factory per publisher (:meth:`PublishThread.offer`, stamped at the offer) and
goes on; one daemon thread builds, encodes and puts. Each publisher has a ring of one: an
offer that replaces one not yet sent is counted (``publish_overwritten[KEY]``), so a slow
``put`` delays no tick and the newest state always goes out.

Queryables
----------
:meth:`Node.serve` declares a queryable answered on a thread of its own: each query's payload
is decoded and validated like a sample, the answer function returns the reply message; a
payload that does not decode (counted as a rejection) and an answer that raises (counted as
``errors[KEY]``) get a Zenoh error reply with the reason as UTF-8 text. The client side is
:mod:`runtime.bus.query`.

Logging
-------
:func:`configure_logging` sends every record to stderr as
``%(asctime)s %(name)s %(levelname)s %(message)s``; the node logs under its own name, and
records of other loggers (``runtime.control.loop``, ...) are shown as ``<node>.<logger>``, so every
line names the node.
"""

from __future__ import annotations

import importlib
import logging
import os
import queue
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, ClassVar, Generic, Literal, TypeVar

import msgspec
import zenoh

from runtime.bus import tables
from runtime.bus.keys import Keys, check_node_name, check_prefix
from runtime.bus.messages import (
    OPERATING_STATES,
    Heartbeat,
    Message,
    MessageError,
    OperatingState,
    RejectCounter,
    Stats,
    decode,
    encode,
)
from runtime.bus.simtime import SimClockError, SimTime, peek_tick
from runtime.bus.zenoh_config import ZenohSection
from runtime.control.loop import (
    FixedRateLoop,
    LoopStatsSnapshot,
    TickInfo,
    set_process_realtime,
)
from runtime.control.simclock import ClockSpec, rate_divisor

__all__ = [
    "ENTRY_POINT_GROUP",
    "Inbox",
    "InputTrigger",
    "NoParams",
    "Node",
    "NodeContext",
    "Pub",
    "PublishThread",
    "RawInbox",
    "RawSample",
    "available_node_kinds",
    "broken_node_kinds",
    "build_params",
    "configure_logging",
    "describe_params",
    "get_node_kind",
    "params_as_dict",
]

ENTRY_POINT_GROUP = "lfd.nodes"
LOG_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
FORCE_EXIT_AFTER_S = 1.0  # a repeated signal later than this after the first forces the exit
REALTIME_SWITCH_INTERVAL_S = 1e-4
"""GIL switch interval of a process running a fixed-rate loop: a thread waiting for the GIL
(a subscription callback, the publisher thread, the loop itself after its sleep) gets it
within about this time instead of Python's default 5 ms."""

M = TypeVar("M", bound=Message)
_log = logging.getLogger(__name__)


# ============================================================================================
# Parameters: a frozen msgspec.Struct validated from a plain mapping
# ============================================================================================


class NoParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of a node kind that takes none."""


def build_params(params_cls: type, mapping: Mapping[str, Any] | None, where: str = "params") -> Any:
    """Validate ``mapping`` (a TOML table or JSON object) into an instance of ``params_cls``.

    ``params_cls`` is a frozen ``msgspec.Struct`` whose field types carry the constraints
    (see :mod:`runtime.bus.tables`); absent keys take the field's default, and a
    ``__post_init__`` may raise ``ValueError`` for checks across fields (its message is
    prefixed with ``where``).

    Parameters
    ----------
    params_cls : type
        A ``msgspec.Struct`` type.
    mapping : mapping of str to value, or None
        The values.
    where : str
        Prefix of error messages, e.g. ``"launch.toml: nodes.slave"``.

    Returns
    -------
    params_cls instance

    Raises
    ------
    ValueError
        ``"{where}.{field}: expected ..., got ..."`` for the first bad value, or
        ``"{where}: unknown parameter(s) ..."`` listing the allowed ones.
    """
    if not tables.is_table(params_cls):
        raise TypeError(f"{where}: {params_cls!r} is not a msgspec.Struct type")
    if mapping is None:
        mapping = {}
    if not isinstance(mapping, Mapping):
        raise ValueError(
            f"{where}: expected a table of parameters, got {tables.show_value(mapping)}"
        )
    fields = tables.field_names(params_cls)
    unknown = sorted(str(k) for k in mapping if k not in fields)
    if unknown:
        allowed = ", ".join(fields) or "none"
        raise ValueError(
            f"{where}: unknown parameter(s) {', '.join(unknown)}; allowed parameters: {allowed}"
        )
    return tables.convert(dict(mapping), params_cls, where)


def params_as_dict(params: Any) -> dict[str, Any]:
    """The parameters as JSON-able data (tuples become lists, paths strings)."""
    return tables.to_builtins(params)


def describe_params(params_cls: type) -> list[dict[str, Any]]:
    """One row per parameter: ``name``, ``type``, ``default`` and ``min``, ``max``,
    ``choices``, ``help``, ``path``, ``planner`` where the type declares them.

    ``params_cls`` may also be a node kind (its ``Params`` is described).
    """
    if isinstance(params_cls, type) and issubclass(params_cls, Node):
        params_cls = params_cls.Params
    return tables.describe(params_cls)


# ============================================================================================
# Registry of node kinds
# ============================================================================================

_warned: set[tuple[str, str]] = set()


def _scan_kinds() -> tuple[dict[str, type[Node]], dict[str, str]]:
    """Load every entry point of ``lfd.nodes``: (kinds by name, load errors by name)."""
    found: dict[str, type[Node]] = {}
    broken: dict[str, str] = {}
    for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        if ep.name in found or ep.name in broken:
            continue
        try:
            cls = ep.load()
        except Exception as exc:  # a broken plugin package must not break the registry
            error = f"cannot import {ep.value!r}: {type(exc).__name__}: {exc}"
        else:
            problem = _kind_problem(cls)
            if problem is None:
                found[ep.name] = cls
                continue
            error = f"{ep.value!r}: {problem}"
        broken[ep.name] = error
        if (ep.name, error) not in _warned:
            _warned.add((ep.name, error))
            _log.warning("node kind %r skipped: %s", ep.name, error)
    return found, broken


def _kind_problem(cls: Any) -> str | None:
    if not (isinstance(cls, type) and issubclass(cls, Node)):
        return f"{cls!r} is not a runtime.bus.node.Node subclass"
    if not tables.is_table(cls.Params):
        return f"{cls.__name__}.Params is not a msgspec.Struct"
    return None


def available_node_kinds() -> dict[str, type[Node]]:
    """Every node kind of the entry-point group ``lfd.nodes``, by entry-point name."""
    return _scan_kinds()[0]


def broken_node_kinds() -> dict[str, str]:
    """Registered node kinds whose entry point failed to load: name -> error."""
    return _scan_kinds()[1]


def get_node_kind(name: str) -> type[Node]:
    """The node class registered as ``name``, or named ``"package.module:Class"``.

    Raises
    ------
    ValueError
        Unknown name (listing the known ones), a failed import, or not a Node subclass.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"node kind: expected a name, got {name!r}")
    if ":" in name:
        module_name, _, attr = name.partition(":")
        try:
            obj: Any = importlib.import_module(module_name)
            for part in attr.split("."):
                obj = getattr(obj, part)
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"node kind {name!r}: cannot load: {exc}") from None
        problem = _kind_problem(obj)
        if problem is not None:
            raise ValueError(f"node kind {name!r}: {problem}")
        return obj
    for ep in entry_points(group=ENTRY_POINT_GROUP, name=name):  # load only this one
        try:
            cls = ep.load()
        except Exception as exc:
            raise ValueError(
                f"node kind {name!r} is registered but failed to load: cannot import "
                f"{ep.value!r}: {type(exc).__name__}: {exc}"
            ) from None
        problem = _kind_problem(cls)
        if problem is not None:
            raise ValueError(f"node kind {name!r} is registered but unusable: {problem}")
        return cls
    kinds, broken = _scan_kinds()
    if name in kinds:
        return kinds[name]
    if name in broken:
        raise ValueError(f"node kind {name!r} is registered but failed to load: {broken[name]}")
    known = ", ".join(kinds) or "none"
    raise ValueError(f"unknown node kind {name!r}; known kinds: {known} (or 'module:Class')")


# ============================================================================================
# Context, logging
# ============================================================================================


@dataclass
class NodeContext:
    """What a node gets from the launcher besides its own parameters.

    Attributes
    ----------
    prefix : str
        Key-expression prefix (:class:`runtime.bus.keys.Keys`).
    zenoh : ZenohSection
        Zenoh settings (the launcher adds its rendezvous endpoint to ``connect``).
    output_dir : Path
        The system's output folder (the node may write under it).
    system_name : str
        Name of the launched system (``[system].name``).
    config_path : Path or None
        The launch file, when there is one.
    log_level : str
        ``DEBUG``, ``INFO``, ``WARNING``, ``ERROR`` or ``CRITICAL``.
    heartbeat_hz : float
        Rate of the heartbeat and stats messages.
    clock : ClockSpec or None
        The sim clock of the launch (:mod:`runtime.control.simclock`); None: the wall clock.
    """

    prefix: str = "lfd"
    zenoh: ZenohSection = field(default_factory=ZenohSection)
    output_dir: Path = field(default_factory=lambda: Path("."))
    system_name: str = ""
    config_path: Path | None = None
    log_level: str = "INFO"
    heartbeat_hz: float = 1.0
    clock: ClockSpec | None = None

    def __post_init__(self) -> None:
        check_prefix(self.prefix)
        if self.log_level not in LOG_LEVELS:
            raise ValueError(f"log_level: expected one of {LOG_LEVELS}, got {self.log_level!r}")
        if not (isinstance(self.heartbeat_hz, int | float) and 0 < self.heartbeat_hz <= 100):
            raise ValueError(f"heartbeat_hz: expected a rate in (0, 100], got {self.heartbeat_hz}")
        self.output_dir = Path(self.output_dir)


class _NodeNameFilter(logging.Filter):
    """Show records of other loggers as ``<node>.<logger>`` so every line names the node."""

    def __init__(self, node: str) -> None:
        super().__init__()
        self.node = node

    def filter(self, record: logging.LogRecord) -> bool:
        if record.name != self.node and not record.name.startswith(self.node + "."):
            record.name = f"{self.node}.{record.name}"
        return True


def configure_logging(node: str, level: str = "INFO") -> logging.Logger:
    """Send every log record to stderr with the node's name; return the node's logger."""
    root = logging.getLogger()
    for handler in list(root.handlers):
        if getattr(handler, "_lfd_node_handler", False):
            root.removeHandler(handler)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(LOG_FORMAT))
    handler.addFilter(_NodeNameFilter(node))
    handler._lfd_node_handler = True  # type: ignore[attr-defined]
    root.addHandler(handler)
    root.setLevel(level)
    return logging.getLogger(node)


# ============================================================================================
# Publishers and inboxes
# ============================================================================================

_CONGESTION = {"drop": zenoh.CongestionControl.DROP, "block": zenoh.CongestionControl.BLOCK}
_PRIORITIES = {
    "real_time": zenoh.Priority.REAL_TIME,
    "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "interactive_low": zenoh.Priority.INTERACTIVE_LOW,
    "data_high": zenoh.Priority.DATA_HIGH,
    "data": zenoh.Priority.DATA,
    "data_low": zenoh.Priority.DATA_LOW,
    "background": zenoh.Priority.BACKGROUND,
}


class Pub(Generic[M]):
    """A typed publisher: :meth:`put` stamps ``seq`` and ``stamp_ns``, encodes and sends.

    Made by :meth:`Node.publisher`; thread-safe.
    """

    def __init__(
        self,
        publisher: zenoh.Publisher,
        key: str,
        msg_type: type[M] | None,
        sim: SimTime | None = None,
    ) -> None:
        self._pub = publisher
        self.key = key
        self.msg_type = msg_type
        self._sim = sim
        self._lock = threading.Lock()
        self._seq = 0
        self.sent = 0

    def put(self, msg: M, *, restamp: bool = True, stamp_ns: int | None = None) -> M:
        """Publish ``msg``; return the message as sent.

        Parameters
        ----------
        msg : Message
            An instance of the publisher's message type.
        restamp : bool
            True (default): replace ``seq`` by this publisher's next sequence number and
            ``stamp_ns`` by ``time.monotonic_ns()``. False: send the message as it is (e.g. an
            echo that must return the sender's stamp).
        stamp_ns : int or None
            With ``restamp``: this stamp instead of now (the time the state was measured,
            when it is sent later by a :class:`PublishThread`).

        In simulated time a message put during a tick of the clock's thread carries the
        tick and is stamped with its simulated time (:mod:`runtime.bus.simtime`).
        """
        if self.msg_type is not None and type(msg) is not self.msg_type:
            raise TypeError(
                f"publisher {self.key}: expected {self.msg_type.__name__}, got {type(msg).__name__}"
            )
        with self._lock:
            if restamp:
                tick = None
                if self._sim is not None:
                    tick, sim_ns = self._sim.note(self.key, self._seq)
                    stamp_ns = stamp_ns if sim_ns is None else sim_ns
                msg = msg.stamped(self._seq, stamp_ns, tick)
                self._seq += 1
            payload = encode(msg)
            if self._sim is None or not self._sim.defer(self._pub, payload):
                self._pub.put(payload)
            self.sent += 1
        return msg

    def put_bytes(self, payload: bytes) -> None:
        """Publish an already encoded payload (replay of recorded bytes), unchecked.

        In a tick of simulated time the payload's ``tick`` and ``stamp_ns`` are set to the
        current tick's (its other fields are kept), so that the clock delivers it like any
        message."""
        with self._lock:
            if self._sim is not None:
                payload = self._sim.retick(self.key, payload)
            if self._sim is None or not self._sim.defer(self._pub, payload):
                self._pub.put(payload)
            self.sent += 1

    def matched(self) -> bool:
        """Whether a subscriber matching this key exists somewhere on the network."""
        return bool(self._pub.matching_status)

    def undeclare(self) -> None:
        """Undeclare the Zenoh publisher."""
        self._pub.undeclare()


class _Queue(Generic[M]):
    """A thread-safe queue of one ("latest") or without bound ("fifo")."""

    def __init__(self, mode: str, stopping: threading.Event) -> None:
        if mode not in ("latest", "fifo"):
            raise ValueError(f"subscription mode: expected 'latest' or 'fifo', got {mode!r}")
        self.mode = mode
        self._stopping = stopping
        self._items: deque[M] = deque(maxlen=1 if mode == "latest" else None)
        self._cond = threading.Condition(threading.Lock())
        self._latest: M | None = None
        self.received = 0
        self.dropped = 0
        self.last_rx_ns: int | None = None
        self._wakeups: list[threading.Event] = []  # set on every push (InputTrigger)
        self._now_ns: Callable[[], int] = time.monotonic_ns
        self._sim: SimTime | None = None  # simulated time: tick-stamped items are held
        self._held: list[tuple[int, str, int, int, M]] = []  # tick, key, seq, arrival, item
        self._held_sorted = True  # _held is in tick order
        self._arrived: dict[tuple[str, int], int] = {}
        self._arrivals = 0

    def _push(self, item: M, rx_ns: int | None = None) -> None:
        with self._cond:
            if self._items.maxlen == 1 and self._items:
                self.dropped += 1
            self._items.append(item)
            self._latest = item
            self.received += 1
            self.last_rx_ns = self._now_ns() if rx_ns is None else rx_ns
            self._cond.notify()
        for event in self._wakeups:
            event.set()

    def _offer(self, key: str, seq: int, tick: int | None, item: M) -> None:
        """An arrived item: pushed now, or held until its tick is due (simulated time)."""
        sim = self._sim
        if sim is None or tick is None:
            self._push(item)
            return
        with self._cond:
            self._arrivals += 1
            if self._held and tick < self._held[-1][0]:
                self._held_sorted = False
            self._held.append((tick, key, seq, self._arrivals, item))
            self._arrived[(key, seq)] = self._arrived.get((key, seq), 0) + 1
        sim.arrived()

    def _release(self, upto_tick: int, now_ns: int, order: Mapping[tuple[str, int], int]) -> None:
        """Push the held items published up to ``upto_tick``, in ``order`` (the manifest)."""
        held = self._held
        if not held or (self._held_sorted and held[0][0] > upto_tick):
            return
        with self._cond:
            if not self._held_sorted:  # by tick, arrival order kept within a tick
                held.sort(key=lambda h: h[0])
                self._held_sorted = True
            n = 0
            while n < len(held) and held[n][0] <= upto_tick:
                n += 1
            if not n:
                return
            due = held[:n]
            del held[:n]
            for h in due:
                left = self._arrived[(h[1], h[2])] - 1
                if left:
                    self._arrived[(h[1], h[2])] = left
                else:
                    del self._arrived[(h[1], h[2])]
        if len(due) > 1:
            last = len(order)
            due.sort(key=lambda h: (h[0], order.get((h[1], h[2]), last), h[3]))
        for h in due:
            self._push(self._delivered(h[4], now_ns), now_ns)

    def _delivered(self, item: M, now_ns: int) -> M:
        """The item as delivered at ``now_ns`` (a raw sample takes it as reception time)."""
        return item

    @property
    def latest(self) -> M | None:
        """The newest item received, read or not (None before the first)."""
        return self._latest

    def take(self) -> M | None:
        """The next unread item without blocking: the newest (latest) or the oldest (fifo)."""
        with self._cond:
            if not self._items:
                return None
            return self._items.popleft()

    def get(self, timeout: float | None = None) -> M | None:
        """Block until an unread item arrives; None on timeout or when the node stops."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not self._items:
                if self._stopping.is_set():
                    return None
                wait = 0.05 if deadline is None else min(0.05, deadline - time.monotonic())
                if wait <= 0:
                    return None
                self._cond.wait(wait)
            return self._items.popleft()

    def drain(self) -> list[M]:
        """Every unread item, oldest first."""
        with self._cond:
            items = list(self._items)
            self._items.clear()
            return items

    def __len__(self) -> int:
        return len(self._items)

    def age_s(self) -> float | None:
        """Seconds since the last item arrived (None before the first)."""
        last = self.last_rx_ns
        return None if last is None else (self._now_ns() - last) / 1e9


class Inbox(_Queue[M]):
    """Decoded, validated messages of one subscription (see the module docstring)."""

    def __init__(self, key: str, msg_type: type[M], mode: str, stopping: threading.Event) -> None:
        super().__init__(mode, stopping)
        self.key = key
        self.exprs = (key,)
        self.msg_type = msg_type


class InputTrigger:
    """Fresh input on a set of inboxes, for input-triggered ticks (:class:`FixedRateLoop`).

    A stream is *live* when its inbox received something within ``live_s``; the trigger is
    :meth:`ready` when at least one stream is live and every live one holds an unread item
    (both arms' setpoints of one interpolator tick, not just the first to arrive), and
    :meth:`expecting` while a stream is live.

    Parameters
    ----------
    inboxes : sequence of Inbox
        The control inputs (usually "latest" inboxes).
    live_s : float
        How recent the last item of a live stream is (s), e.g. 1.5 periods of the sender.
    """

    def __init__(self, inboxes: list[_Queue[Any]], live_s: float) -> None:
        if not inboxes or not live_s > 0:
            raise ValueError(f"InputTrigger: need inboxes and live_s > 0, got {live_s}")
        self._inboxes = list(inboxes)
        self._live_ns = int(live_s * 1e9)
        self._event = threading.Event()
        for inbox in self._inboxes:
            inbox._wakeups.append(self._event)

    def _live(self, now_ns: int) -> list[_Queue[Any]]:
        live_ns = self._live_ns
        return [
            inbox
            for inbox in self._inboxes
            if inbox.last_rx_ns is not None and now_ns - inbox.last_rx_ns <= live_ns
        ]

    def ready(self) -> bool:
        """Every live stream has an unread item (and one stream at least is live)."""
        live = self._live(time.monotonic_ns())
        return bool(live) and all(len(inbox) for inbox in live)

    def expecting(self) -> bool:
        """A stream is live."""
        return bool(self._live(time.monotonic_ns()))

    def wait(self, timeout_ns: int) -> None:
        """Block until an inbox receives something, or ``timeout_ns`` passed."""
        self._event.wait(max(timeout_ns, 0) / 1e9)
        self._event.clear()


class PublishThread:
    """Puts messages on behalf of a control thread: a ring of one per publisher.

    :meth:`offer` records ``(factory, stamp)`` for a publisher, replacing (and counting in
    :attr:`overwritten`) one not yet sent, and returns at once; the thread calls the factory,
    stamps the message with the offer's time and puts it. Made by :meth:`Node.publish_thread`.
    """

    def __init__(self, name: str, log: logging.Logger) -> None:
        self.log = log
        self.overwritten: dict[str, int] = {}
        self._pending: dict[int, tuple[Pub[Any], Callable[[], Any], int]] = {}
        self._lock = threading.Lock()
        self._event = threading.Event()
        self._closing = False
        self._thread = threading.Thread(target=self._run, name=f"{name}-publish", daemon=True)
        self._thread.start()

    def offer(self, pub: Pub[M], make: Callable[[], M], stamp_ns: int | None = None) -> None:
        """Have ``make()`` published on ``pub``, stamped ``stamp_ns`` (default: now)."""
        stamp = time.monotonic_ns() if stamp_ns is None else stamp_ns
        with self._lock:
            if id(pub) in self._pending:
                self.overwritten[pub.key] = self.overwritten.get(pub.key, 0) + 1
            self._pending[id(pub)] = (pub, make, stamp)
        self._event.set()

    def _run(self) -> None:
        while True:
            self._event.wait(0.05)
            self._event.clear()
            with self._lock:
                items = list(self._pending.values())
                self._pending.clear()
                closing = self._closing
            for pub, make, stamp in items:
                try:
                    pub.put(make(), stamp_ns=stamp)
                except Exception:  # a failing put must not kill the thread
                    self.log.exception("publishing on %s failed", pub.key)
            if closing and not items:
                return

    def close(self, timeout_s: float = 2.0) -> None:
        """Send what is pending, then end the thread."""
        with self._lock:
            self._closing = True
        self._event.set()
        self._thread.join(timeout_s)


@dataclass(frozen=True)
class RawSample:
    """An undecoded sample: the key it arrived on, its payload and the reception time."""

    key: str
    payload: bytes
    rx_ns: int


class RawInbox(_Queue[RawSample]):
    """Undecoded samples of one subscription (possibly a wildcard key expression)."""

    def __init__(
        self, key: str, mode: str, stopping: threading.Event, more: tuple[str, ...] = ()
    ) -> None:
        super().__init__(mode, stopping)
        self.key = key
        self.exprs = (key, *more)

    def _delivered(self, item: RawSample, now_ns: int) -> RawSample:
        return RawSample(item.key, item.payload, now_ns)


# ============================================================================================
# The node
# ============================================================================================


class Node:
    """Base of every node kind: one process, one Zenoh session.

    Parameters
    ----------
    name : str
        Node name, one key chunk (``[A-Za-z0-9][A-Za-z0-9_-]*``); also the logger name.
    params : Params instance or mapping
        The kind's parameters (a mapping is validated with :func:`build_params`).
    context : NodeContext
        Prefix, Zenoh section, output folder, log level.

    Attributes
    ----------
    stopping : threading.Event
        Set on SIGINT/SIGTERM or :meth:`request_stop`; :meth:`run` must return soon after.
    keys : Keys
        Key builder under ``context.prefix``.
    log : logging.Logger
        The node's logger (named after the node).
    session : zenoh.Session or None
        Open between setup and shutdown.
    operating_state : str
        CRTK state carried by the heartbeat (``ENABLED`` by default).
    """

    kind: ClassVar[str] = ""
    Params: ClassVar[type] = NoParams
    clock_role: ClassVar[Literal["owner", "participant", "none"]] = "none"
    """Its part in a sim-clock launch (:mod:`runtime.bus.simtime`): the kind that owns the
    clock (the slave), one that answers every exchange, or none (it runs on the wall clock
    and takes messages as they come)."""

    def __init__(self, name: str, params: Any = None, context: NodeContext | None = None) -> None:
        self.name = check_node_name(name)
        if params is None or isinstance(params, Mapping):
            params = build_params(self.Params, params or {}, f"{name}.params")
        elif not isinstance(params, self.Params):
            raise TypeError(
                f"node {name!r}: params must be {self.Params.__name__}, got {type(params).__name__}"
            )
        self.params = params
        self.context = context or NodeContext()
        self.keys = Keys(self.context.prefix)
        self.log = logging.getLogger(name)
        self.stopping = threading.Event()
        self.rejects = RejectCounter(logger=self.log)
        self.session: zenoh.Session | None = None
        self.operating_state = "ENABLED"
        self._is_busy = False
        self._state_sent = False
        self.stop_reason = ""
        self._counters: dict[str, int] = {}
        self._counter_lock = threading.Lock()
        self._pubs: list[Pub[Any]] = []
        self._inboxes: list[_Queue[Any]] = []
        self._zsubs: list[Any] = []
        self._loops: list[FixedRateLoop] = []
        self._loop_snapshots: dict[int, LoopStatsSnapshot] = {}
        self._token: zenoh.LivelinessToken | None = None
        self._heartbeat_thread: threading.Thread | None = None
        self._servers: list[threading.Thread] = []
        self._publish_thread: PublishThread | None = None
        self._rt: tuple[int, int] | None = None  # (requested, applied or 0) SCHED_FIFO
        self._started_ns = time.monotonic_ns()
        self.sim: SimTime | None = None
        self._sim_ticks: Iterator[TickInfo] | None = None  # Node.sleep's ticks

    # ----------------------------------------------------------------- to override

    def setup(self) -> None:
        """Declare publishers and subscribers (override)."""

    def run(self) -> None:
        """The node's work, until :attr:`stopping` is set (override; default: wait)."""
        while not self.stopping.wait(0.2):
            pass

    def teardown(self) -> None:
        """Release what :meth:`setup` acquired besides Zenoh entities (override)."""

    # ----------------------------------------------------------------- helpers for kinds

    def key(self, suffix: str) -> str:
        """``{prefix}/{suffix}`` for keys that :class:`runtime.bus.keys.Keys` does not name."""
        suffix = suffix.strip("/")
        if not suffix:
            raise ValueError(f"node {self.name}: empty key suffix")
        return f"{self.keys.prefix}/{suffix}"

    def publisher(
        self,
        key: str,
        msg_type: type[M] | None,
        *,
        express: bool = True,
        congestion: Literal["drop", "block"] = "drop",
        priority: str = "data",
    ) -> Pub[M]:
        """Declare a typed publisher on ``key`` (``msg_type=None`` for raw bytes).

        ``express`` (default True) sends each message at once instead of batching it (lower
        latency); ``congestion="block"`` never drops when the link is congested (use it for
        data that must arrive, e.g. trajectories); ``priority`` is a Zenoh priority name
        (``real_time``, ``interactive_high``, ..., ``data``, ``background``).

        In simulated time every publisher blocks (nothing may be dropped: the clock waits
        for every message its manifest names) and batches (``express`` off: a put then
        costs a fifth of an express one, and the lock-step, not the latency, sets the pace).
        """
        session = self._require_session()
        if self.sim is not None:
            congestion, express = "block", False
        if priority not in _PRIORITIES:
            raise ValueError(f"priority: expected one of {list(_PRIORITIES)}, got {priority!r}")
        if congestion not in _CONGESTION:
            raise ValueError(f"congestion: expected 'drop' or 'block', got {congestion!r}")
        zpub = session.declare_publisher(
            key,
            congestion_control=_CONGESTION[congestion],
            priority=_PRIORITIES[priority],
            express=express,
        )
        pub: Pub[M] = Pub(zpub, key, msg_type, self.sim)
        self._pubs.append(pub)
        return pub

    def subscribe(
        self, key: str, msg_type: type[M], mode: str = "latest", *, indirect: bool = True
    ) -> Inbox[M]:
        """Subscribe to ``key`` and return the inbox of decoded ``msg_type`` messages.

        Invalid payloads are counted per key and reason (:attr:`rejects`), logged with rate
        limiting and dropped. ``indirect=True`` (Zenoh's default) runs the callback on a
        Python thread fed by Zenoh; ``False`` runs it on Zenoh's network thread itself (one
        thread hop less, but a callback waiting for the GIL then delays every sample of the
        session).
        """
        session = self._require_session()
        inbox: Inbox[M] = Inbox(key, msg_type, mode, self.stopping)
        if self.sim is not None:
            self.sim.gate(inbox)
        rejects, keys = self.rejects, self.keys

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                msg = keys.decode(str(sample.key_expr), sample.payload.to_bytes(), msg_type)
            except MessageError as exc:
                rejects.record(str(sample.key_expr), exc)
                return
            except Exception as exc:  # never let a payload kill Zenoh's thread or the node
                rejects.record(str(sample.key_expr), exc)
                return
            tick = msg.tick
            inbox._offer(str(sample.key_expr), msg.seq, tick if type(tick) is int else None, msg)

        handler = zenoh.handlers.Callback(on_sample, indirect=indirect)
        self._zsubs.append(session.declare_subscriber(key, handler))
        self._inboxes.append(inbox)
        return inbox

    def publish_thread(self) -> PublishThread:
        """The node's :class:`PublishThread` (started on first use, closed at shutdown)."""
        if self._publish_thread is None:
            self._publish_thread = PublishThread(self.name, self.log)
        return self._publish_thread

    def subscribe_raw(
        self, key_expr: str, mode: str = "fifo", *, more: Sequence[str] = ()
    ) -> RawInbox:
        """Subscribe to ``key_expr`` (wildcards allowed) without decoding; ``more``: further
        key expressions into the same inbox (one Zenoh subscriber each: their samples are
        not in one order, unless the sim clock orders them)."""
        session = self._require_session()
        inbox = RawInbox(key_expr, mode, self.stopping, more=tuple(more))
        if self.sim is not None:
            self.sim.gate(inbox)

        def on_sample(sample: zenoh.Sample) -> None:
            payload = sample.payload.to_bytes()
            key = str(sample.key_expr)
            item = RawSample(key, payload, inbox._now_ns())
            if inbox._sim is None:
                inbox._push(item)
                return
            seq, tick = peek_tick(payload)
            inbox._offer(key, seq, tick, item)

        for expr in inbox.exprs:
            self._zsubs.append(session.declare_subscriber(expr, on_sample))
        self._inboxes.append(inbox)
        return inbox

    def serve(
        self,
        key: str,
        request_type: type[Message] | None,
        answer: Callable[[Any], Message],
    ) -> None:
        """Declare a queryable on ``key``, answered by ``answer`` on a thread of its own.

        Each query's payload is decoded as ``request_type`` (``None``: the payload is ignored
        and ``answer`` gets ``None``); ``answer(request)`` returns the reply message, sent as
        the one reply on ``key``. Queries on one key are answered in arrival order; a slow
        answer on one key does not delay the others. A payload that does not decode is
        counted (``rejected.REASON[KEY]``) and answered with a Zenoh error reply carrying the
        decode error's text; an exception in ``answer`` is logged, counted
        (``errors[KEY]``) and answered the same way: the node goes on.
        """
        session = self._require_session()
        pending: queue.SimpleQueue[zenoh.Query] = queue.SimpleQueue()
        self._zsubs.append(session.declare_queryable(key, pending.put))
        worker = threading.Thread(
            target=self._serve_loop,
            args=(key, request_type, answer, pending),
            name=f"{self.name}-serve-{key.rsplit('/', 1)[-1]}",
            daemon=True,
        )
        self._servers.append(worker)
        worker.start()

    def _serve_loop(
        self,
        key: str,
        request_type: type[Message] | None,
        answer: Callable[[Any], Message],
        pending: queue.SimpleQueue[zenoh.Query],
    ) -> None:
        while not self.stopping.is_set():
            try:
                query = pending.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                self._answer_query(key, request_type, answer, query)
            finally:
                query.drop()

    def _answer_query(
        self,
        key: str,
        request_type: type[Message] | None,
        answer: Callable[[Any], Message],
        query: zenoh.Query,
    ) -> None:
        request = None
        if request_type is not None:
            payload = query.payload
            try:
                if payload is None:
                    raise MessageError("missing_field", f"{key}: query without a payload")
                request = decode(payload.to_bytes(), request_type)
            except MessageError as exc:
                self.rejects.record(key, exc)
                query.reply_err(str(exc).encode())
                return
        try:
            reply = answer(request)
            query.reply(key, encode(reply))
        except Exception as exc:  # never let one query kill the serving thread
            self.count(f"errors[{key}]")
            self.log.exception("answering a query on %s failed", key)
            query.reply_err(f"internal error: {type(exc).__name__}: {exc}".encode())

    def count(self, name: str, n: int = 1) -> None:
        """Add ``n`` to the node's own counter ``name`` (published in Stats.counters)."""
        with self._counter_lock:
            self._counters[name] = self._counters.get(name, 0) + n

    def counters(self) -> dict[str, int]:
        """Every counter of the node, as published in ``Stats.counters``.

        - the node's own counters (:meth:`count`);
        - ``received[KEY]`` and ``dropped[KEY]`` (overwritten unread in a "latest" inbox)
          per subscription, ``sent[KEY]`` per publisher;
        - ``rejected`` (total), ``rejected.REASON`` (over all keys) and
          ``rejected.REASON[KEY]`` per key and reason.
        """
        with self._counter_lock:
            out = dict(self._counters)
        for inbox in self._inboxes:
            out[f"received[{inbox.key}]"] = inbox.received
            out[f"dropped[{inbox.key}]"] = inbox.dropped
        for pub in self._pubs:
            out[f"sent[{pub.key}]"] = pub.sent
        if self._publish_thread is not None:
            for key, n in self._publish_thread.overwritten.items():
                out[f"publish_overwritten[{key}]"] = n
        total = 0
        for (key, reason), n in self.rejects.counts().items():
            out[f"rejected.{reason}[{key}]"] = n
            out[f"rejected.{reason}"] = out.get(f"rejected.{reason}", 0) + n
            total += n
        out["rejected"] = total
        return out

    def sleep(self, seconds: float) -> None:
        """Let ``seconds`` of the node's time pass (for nodes without a loop of their own).

        Real time: a wait that :attr:`stopping` ends early. Simulated time: the sim clock's
        ticks, one at a time (the node answers every exchange meanwhile, and what it
        publishes belongs to the tick it is in); at least one tick passes. When the clock
        stops, the node is asked to stop."""
        sim = self.sim
        if sim is None:
            self.stopping.wait(max(seconds, 0.0))
            return
        if self._sim_ticks is None:
            self._sim_ticks = sim.ticks(1)
        end = self.now_ns() + max(int(seconds * 1e9), 1)
        while not self.stopping.is_set():
            if next(self._sim_ticks, None) is None:
                self.request_stop("the sim clock stopped")
                return
            if self.now_ns() >= end:
                return

    def leave_clock(self) -> None:
        """End this node's part in the sim clock (its last answer says it leaves)."""
        if self._sim_ticks is not None:
            self._sim_ticks.close()
            self._sim_ticks = None

    def now_ns(self) -> int:
        """The node's time (ns): the sim clock's in simulated time, else ``time.monotonic_ns()``.

        Every decision of a node that may run in simulated time reads this, never the wall
        clock."""
        sim = self.sim
        return time.monotonic_ns() if sim is None else sim.now_ns()

    def loop_ticks(
        self, loop: FixedRateLoop, trigger: InputTrigger | None = None
    ) -> Iterator[TickInfo]:
        """The ticks of ``loop`` until :attr:`stopping`; its statistics go into Stats.

        With ``trigger`` a tick starts as soon as fresh input is ready (the loop's clock is
        the fallback and the bound on the rate, see :mod:`runtime.control.loop`).

        A snapshot of the loop statistics is taken in the loop's own thread (so its CPU
        fraction is the loop thread's) once per heartbeat period, after the tick's body, and
        published by the heartbeat thread; a summary line is logged at shutdown.

        In simulated time the sim clock gives the ticks instead (every ``1 / rate_hz`` of
        simulated time, :meth:`runtime.bus.simtime.SimTime.ticks`); ``trigger`` is unused.
        """
        if self.sim is not None:
            divisor = rate_divisor(loop.rate_hz, self.sim.step_ns)
            if divisor is None:
                raise ValueError(
                    f"rate_hz {loop.rate_hz:g}: not a whole number of sim-clock steps of "
                    f"{self.sim.step_ns / 1e6:g} ms"
                )
            yield from self.sim.ticks(divisor)
            return
        self.attach_loop(loop)
        self._make_realtime(loop)
        period_ns = int(1e9 / self.context.heartbeat_hz)
        next_snapshot = time.monotonic_ns() + period_ns
        for tick in loop.ticks(self.stopping, trigger=trigger):
            yield tick
            if time.monotonic_ns() >= next_snapshot:
                self.update_loop_stats(loop)
                next_snapshot = time.monotonic_ns() + period_ns
        self.update_loop_stats(loop)

    def _make_realtime(self, loop: FixedRateLoop) -> None:
        """A loop node: short GIL switch interval; with ``rt_priority`` every thread of the
        process to SCHED_FIFO (the loop's inputs and outputs run on other threads). A refusal
        is logged and reported in Stats (gauge ``rt_priority`` 0, ``rt_priority_requested``)."""
        sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)
        if loop.rt_priority is None:
            return
        threads = set_process_realtime(loop.rt_priority)
        self._rt = (loop.rt_priority, loop.rt_priority if threads is not None else 0)
        if threads is None:
            self.log.warning(
                "rt_priority %d refused (SCHED_FIFO needs root, CAP_SYS_NICE or an "
                "RLIMIT_RTPRIO): running under the normal policy",
                loop.rt_priority,
            )
        else:
            self.log.info("SCHED_FIFO %d for %d threads", loop.rt_priority, threads)

    def attach_loop(self, loop: FixedRateLoop) -> None:
        """Report ``loop``'s statistics in Stats and at shutdown (done by :meth:`loop_ticks`).

        A node that drives ``loop.wait()`` itself calls :meth:`update_loop_stats` from the
        loop's thread about once per second so that Stats carries fresh numbers.
        """
        if all(existing is not loop for existing in self._loops):
            self._loops.append(loop)

    def update_loop_stats(self, loop: FixedRateLoop) -> None:
        """Snapshot ``loop``'s statistics for the next Stats (call from the loop's thread)."""
        self.attach_loop(loop)
        self._loop_snapshots[id(loop)] = loop.stats()

    def request_stop(self, reason: str = "requested") -> None:
        """Ask the node to stop (thread-safe, idempotent)."""
        if not self.stopping.is_set():
            self.stop_reason = reason
        self.stopping.set()

    def set_operating_state(self, state: str, detail: str = "", *, is_busy: bool = False) -> None:
        """Set the CRTK operating state; publish it on ``{prefix}/{node}/operating_state``
        when it (or ``is_busy``) changed. Thread-safe.

        The base publishes ``ENABLED`` once the node is set up and ``DISABLED`` when it stops.
        """
        if state not in OPERATING_STATES:
            raise ValueError(f"operating state: expected one of {OPERATING_STATES}, got {state!r}")
        with self._counter_lock:
            changed = (state, is_busy) != (self.operating_state, self._is_busy)
            self.operating_state, self._is_busy = state, is_busy
        pub = getattr(self, "_state_pub", None)
        if pub is not None and (changed or not self._state_sent):
            self._state_sent = True
            pub.put(OperatingState(node=self.name, state=state, is_busy=is_busy, detail=detail))

    # ----------------------------------------------------------------- lifecycle

    def main(self) -> int:
        """Run the node: open the session, setup, run, shut down. Return the exit code."""
        restore = self._install_signal_handlers()
        code = 0
        try:
            with zenoh.open(self.context.zenoh.to_zenoh_config()) as session:
                self.session = session
                try:
                    self._start()
                    if not self.stopping.is_set():
                        self.run()
                except SimClockError as exc:
                    self.log.error("%s", exc)
                    code = 1
                except Exception:
                    self.log.exception("node failed")
                    code = 1
                finally:
                    self.stopping.set()
                    code = max(code, self._shutdown())
                    self.session = None
        except Exception:
            self.log.exception("node failed outside its session")
            code = 1
        finally:
            restore()
        self.log.info("exit %d (%s)", code, self.stop_reason or ("error" if code else "done"))
        return code

    def _start(self) -> None:
        session = self._require_session()
        clock = self.context.clock
        if clock is not None and (self.name == clock.owner or self.name in clock.participants):
            self.sim = SimTime(
                clock, self.name, self.keys, session, self.stopping, self.log, self.rejects
            )
        self._hb_pub = self.publisher(self.keys.heartbeat(self.name), Heartbeat)
        self._stats_pub = self.publisher(self.keys.stats(self.name), Stats)
        self._state_pub = self.publisher(
            self.keys.operating_state(self.name), OperatingState, congestion="block"
        )
        self.log.info(
            "starting %s (zid %s, prefix %s)",
            self.kind or type(self).__name__,
            session.info.zid(),
            self.keys.prefix,
        )
        self.setup()
        if not self._state_sent:
            self.set_operating_state(self.operating_state, "set up")
        self._token = session.liveliness().declare_token(self.keys.alive(self.name))
        self._heartbeat_thread = threading.Thread(
            target=self._heartbeat_loop, name=f"{self.name}-heartbeat", daemon=True
        )
        self._heartbeat_thread.start()
        self.log.info("alive on %s", self.keys.alive(self.name))

    def _shutdown(self) -> int:
        """Everything after run(); returns 1 if teardown raised, else 0."""
        code = 0
        if self._heartbeat_thread is not None:
            self._heartbeat_thread.join(timeout=5.0)
        for worker in self._servers:
            worker.join(timeout=5.0)
        if self._publish_thread is not None:
            self._publish_thread.close()
        for loop in self._loops:
            self._log_loop_stats(loop)
        self.leave_clock()
        if self.sim is not None:
            self.log.info("%s", self.sim.summary())
        try:
            self.teardown()
        except Exception:
            self.log.exception("teardown failed")
            code = 1
        if hasattr(self, "_stats_pub"):
            self.set_operating_state("DISABLED", f"stopped ({self.stop_reason or 'done'})")
            self._publish_status()
        self._undeclare_all()
        return code

    def _undeclare_all(self) -> None:
        for entity in [*self._zsubs, *self._pubs, self._token]:
            if entity is None:
                continue
            try:
                entity.undeclare()
            except Exception as exc:  # keep closing the rest
                self.log.warning("undeclare failed: %s", exc)
        self._zsubs.clear()
        self._token = None

    def _heartbeat_loop(self) -> None:
        period = 1.0 / self.context.heartbeat_hz
        next_t = time.monotonic()
        while not self.stopping.is_set():
            try:
                self._publish_status()
            except Exception:  # a failing heartbeat must not go unnoticed, nor kill the node
                self.log.exception("heartbeat failed")
            next_t += period
            self.stopping.wait(max(0.0, next_t - time.monotonic()))

    def _publish_status(self) -> None:
        uptime = (time.monotonic_ns() - self._started_ns) / 1e9
        state = self.operating_state if self.operating_state in OPERATING_STATES else "FAULT"
        self._hb_pub.put(Heartbeat(node=self.name, uptime_s=uptime, state=state))
        self._stats_pub.put(self._stats_message())

    def gauges(self) -> dict[str, float]:
        """Node-specific measurements published in ``Stats.gauges`` (override; default none)."""
        return {}

    def _stats_message(self) -> Stats:
        counters = self.counters()
        gauges = self.gauges()
        if self.sim is not None:
            gauges.update(self.sim.gauges())
        if self._rt is not None:
            gauges["rt_priority_requested"], gauges["rt_priority"] = map(float, self._rt)
        snap = self._loop_snapshots.get(id(self._loops[0])) if self._loops else None
        if snap is None:
            return Stats(node=self.name, counters=counters, gauges=gauges)
        for extra in self._loops[1:]:
            other = self._loop_snapshots.get(id(extra))
            if other is not None:
                counters[f"loop.{other.name}.ticks"] = other.ticks
                counters[f"loop.{other.name}.overruns"] = other.overruns
        return Stats.from_loop(self.name, snap, counters=counters, gauges=gauges)

    def _log_loop_stats(self, loop: FixedRateLoop) -> None:
        snap = self._loop_snapshots.get(id(loop)) or loop.stats()
        self._loop_snapshots[id(loop)] = snap
        self.log.info(
            "loop %s: %d ticks at %.0f Hz in %.1f s, overruns %d, skipped %d, late>1ms %d, "
            "lateness p50 %.1f us p99 %.1f us max %.1f us, jitter p99 %.1f us, "
            "tick p50 %.1f us p99 %.1f us max %.1f us, triggered %d, cpu %.0f%%",
            snap.name, snap.ticks, snap.rate_hz, snap.wall_s, snap.overruns, snap.skipped,
            snap.late_over_1ms, snap.lateness_p50_ns / 1e3, snap.lateness_p99_ns / 1e3,
            snap.lateness_max_ns / 1e3, snap.jitter_p99_ns / 1e3, snap.tick_p50_ns / 1e3,
            snap.tick_p99_ns / 1e3, snap.tick_max_ns / 1e3, snap.triggered,
            100 * snap.cpu_fraction,
        )  # fmt: skip

    def _require_session(self) -> zenoh.Session:
        if self.session is None:
            raise RuntimeError(
                f"node {self.name}: no Zenoh session (declare in setup(), not __init__)"
            )
        return self.session

    def _install_signal_handlers(self) -> Callable[[], None]:
        """SIGINT/SIGTERM set :attr:`stopping`.

        A signal that arrives more than :data:`FORCE_EXIT_AFTER_S` after the first one (the
        clean stop is stuck) exits at once with ``128 + signum``; duplicates closer together
        (Ctrl-C reaching the whole process group *and* the launcher forwarding it) are ignored.
        """
        if threading.current_thread() is not threading.main_thread():
            return lambda: None
        previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        first_at: list[float] = []

        def handler(signum: int, _frame: Any) -> None:
            now = time.monotonic()
            if first_at and now - first_at[0] > FORCE_EXIT_AFTER_S:
                sys.stderr.write(f"{self.name}: signal {signum} again, exiting without cleanup\n")
                sys.stderr.flush()
                os._exit(128 + signum)
            if not first_at:
                first_at.append(now)
                self.request_stop(signal.Signals(signum).name)

        for s in previous:
            signal.signal(s, handler)

        def restore() -> None:
            for s, h in previous.items():
                signal.signal(s, h)

        return restore
