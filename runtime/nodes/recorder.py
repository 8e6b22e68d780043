"""The recorder node (kind ``recorder``): every configured key into MCAP files, crash-safe.

The subscription is raw and FIFO (:meth:`runtime.bus.node.Node.subscribe_raw`, mode ``"fifo"``):
Zenoh's callback only stamps the reception time and enqueues the bytes, so nothing is ever
dropped and no payload is decoded on the way in. The node's loop drains the queue in
batches, writes each message with :class:`runtime.recording.SessionWriter` and flushes to the
OS at least every ``flush_interval_s`` (default 50 ms): a ``kill -9`` loses at most the last
interval.

There is always exactly **one** subscription, so that the session events and the data are
handled in the order they arrived (two subscriptions have two callback threads, and a pose
published just after ``demo_start`` could then be handled before it): the one key expression
of ``keys`` when it is alone and covers the events (or events are not needed), else
``{prefix}/**`` with the samples of keys outside ``keys`` left out in the loop (counted as
``recorder.ignored``). In simulated time the sim clock delivers the samples in the order of
its manifest whatever subscriber they came by, so the recorder subscribes to each key
expression of ``keys`` (and never receives the clock's own traffic).

Files
-----
- ``split_on_events = true`` (default): one file per demonstration. A SessionEvent
  ``demo_start`` on ``{prefix}/session/event`` opens ``out_dir/file_pattern`` (default
  ``demo_{index:03d}.mcap``, ``index`` = the event's ``demo_index``, else the number of
  demonstrations so far; ``{task}`` is also available) with the event's task, index and
  initial condition in the ``lfd.session`` metadata, and the event itself as the first
  message; ``demo_end`` is written last and closes the file (outcome ``completed``);
  ``demo_abort`` closes it with outcome ``aborted`` (the file is kept); a ``demo_start``
  while a demonstration is open closes that one as ``interrupted``. An autonomous execution
  is recorded the same way beside them: ``execute_start`` opens ``execution_pattern``
  (default ``execution_{index:03d}.mcap``, metadata ``mode`` = ``execution``, which ``lfd
  learn`` does not learn from), ``execute_end`` closes it with the outcome its ``detail``
  JSON names (``completed`` or ``aborted``; ``completed`` when it names none). Messages between two
  demonstrations are not written (counted as ``recorder.skipped``): run a second recorder
  with ``split_on_events = false`` to keep everything too.
- ``split_on_events = false``: one file ``out_dir/session_file`` for the whole run.
- An existing file is never overwritten: ``demo_003.mcap`` becomes ``demo_003-1.mcap``, ...
- ``out_dir`` defaults to ``<output folder of the system>/sessions``; a relative ``out_dir``
  is taken under the system's output folder.

Losses
------
Nothing lost goes unsaid. Every received sample's ``seq`` is followed per key
(:class:`runtime.recording.losses.SeqTracker`); a jump is a gap (messages dropped on the way,
e.g. by a ``drop`` publisher while the recorder was stalled). The recorder also times its
own loop: an iteration longer than 0.1 s is a stall. Both go into the open file's
``lfd.session_end`` metadata (``lost`` per key, ``gaps``, ``gap_count``, ``stalls``,
``stall_count``, ``missing``: one line per reason, shown by ``lfd inspect``). A demonstration
that would end ``completed`` ends ``incomplete`` instead when a stream of ``complete_keys``
(default: the slave's ``measured_cp`` and the session events, what ``lfd learn`` uses) has a
hole longer than ``max_gap_s`` (0.1 s): a ``seq`` gap whose neighbours' stamps are further
apart (shorter holes, a few samples that learning interpolates over, are listed all the
same), or a stream whose first or last message in the file is further than that from the
opening or closing event's stamp (after a stall, one publisher's end event can arrive before
another's backlog, whose tail then misses from the file), or, if ``stall_s`` > 0, a stall of
the recorder longer than that while it was open; ``lfd learn``
skips it with a warning (``--allow-incomplete`` to use it) and ``lfd record`` records that
demonstration again. The publishers keep their congestion policy: the control streams still
drop rather than wait for a slow recorder.

A session event that does not decode is counted (``rejected.*`` in Stats, as every node
does), logged with rate limiting, still recorded as raw bytes (when the event key is one of
the recorded keys), and otherwise ignored.

Counters (in Stats, besides the base ones)
------------------------------------------
``recorder.received`` samples of the recorded keys taken from the queue,
``recorder.written`` messages written, ``recorder.skipped`` received outside a
demonstration, ``recorder.dropped`` lost to a write error (the node then fails),
``recorder.ignored`` samples of other keys (``{prefix}/**`` subscription only),
``recorder.files`` files closed, ``recorder.open`` 1 while a file is open,
``recorder.backlog`` samples waiting in the queue, ``recorder.lost`` messages missing by
``seq`` (all keys, in or out of a file), ``recorder.gaps`` gaps, ``recorder.stalls`` stalls
noted, ``recorder.incomplete`` files closed ``incomplete``, ``recorder.refused``
demonstrations not recorded because the folder belongs to another task.

One owner per folder
--------------------
The recorder holds ``.lfd-recorder.lock`` in ``out_dir`` (``flock``, holder named in the
file) while it runs: a second recorder into the same folder fails at setup naming the first.
The folder belongs to one task: the first ``demo_start`` with a task writes
``lfd-recordings.json`` (``{"format", "task"}``) at its root; a ``demo_start`` of another
task is not recorded (logged as an error, counted in ``recorder.refused``); ``lfd record``
refuses such a folder before starting anything. Always ``received = written + skipped +
dropped``.

Shutdown
--------
On SIGINT/SIGTERM the loop ends, the queues are drained once more and written, and the open
file is closed properly (``lfd.session_end`` with outcome ``stopped``, summary, footer);
exit code 0.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import msgspec
import zenoh
from msgspec import Meta

from runtime.bus.folder_lock import RECORDER_LOCK, FolderBusy, FolderLock
from runtime.bus.messages import MessageError, SessionEvent
from runtime.bus.node import Node, RawInbox, RawSample, params_as_dict
from runtime.bus.simtime import SimTime
from runtime.recording import RecordingError, SessionWriter, claim_folder, make_session_metadata
from runtime.recording.demonstrations import LEARNED_KEYS
from runtime.recording.format import COMPRESSIONS, peek_header
from runtime.recording.losses import Losses, SeqTracker

_PATTERN_FIELDS = {"index": 0, "task": "task"}
STALL_NOTED_NS = 100_000_000
"""A loop iteration longer than this (0.1 s) is noted as a stall in the open file."""


class RecorderParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters of :class:`RecorderNode`."""

    keys: Annotated[
        list[str],
        Meta(description="key expressions to record, relative to the prefix ('**' = all)"),
    ] = msgspec.field(default_factory=lambda: ["**"])
    out_dir: Annotated[
        Path | None,
        Meta(
            description="folder of the files (default: <system output>/sessions)",
            extra={"path": "output"},
        ),
    ] = None
    file_pattern: Annotated[
        str, Meta(description="file name of a demonstration; fields {index} and {task}")
    ] = "demo_{index:03d}.mcap"
    execution_pattern: Annotated[
        str, Meta(description="file name of an autonomous execution; fields {index} and {task}")
    ] = "execution_{index:03d}.mcap"
    session_file: Annotated[str, Meta(description="file name when split_on_events is false")] = (
        "session.mcap"
    )
    split_on_events: Annotated[
        bool, Meta(description="one file per demonstration (demo_start .. demo_end events)")
    ] = True
    flush_interval_s: Annotated[
        float, Meta(ge=0.001, le=1.0, description="hand the data to the OS at least this often")
    ] = 0.05
    fsync_interval_s: Annotated[
        float, Meta(ge=0.0, description="also fsync this often (0 = never)")
    ] = 0.0
    chunked: Annotated[
        bool, Meta(description="MCAP chunks (indexed); false: unchunked records")
    ] = True
    compression: Annotated[Literal[COMPRESSIONS], Meta(description="chunk compression")] = "none"
    chunk_size: Annotated[
        int, Meta(ge=1024, description="close a chunk beyond this many bytes")
    ] = 4 * 2**20
    complete_keys: Annotated[
        list[str],
        Meta(description="keys (relative) whose sequence gaps make a demonstration incomplete"),
    ] = msgspec.field(default_factory=lambda: list(LEARNED_KEYS))
    stall_s: Annotated[
        float,
        Meta(ge=0.0, le=60.0, description="if > 0, a stall of the recorder longer than this "
             "makes the open demonstration incomplete by itself (s; 0: only losses do)"),
    ] = 0.0  # fmt: skip
    max_gap_s: Annotated[
        float,
        Meta(ge=0.0, le=60.0, description="a gap on a complete_keys stream longer than this "
             "(by the stamps either side) makes the demonstration incomplete (s)"),
    ] = 0.1  # fmt: skip

    def __post_init__(self) -> None:
        if not self.keys:
            raise ValueError("keys: expected at least one key expression")
        _check_key_exprs("keys", self.keys)
        _check_key_exprs("complete_keys", self.complete_keys)
        for name in ("file_pattern", "execution_pattern", "session_file"):
            value = getattr(self, name)
            try:
                formatted = value.format(**_PATTERN_FIELDS)
            except (KeyError, IndexError, ValueError) as exc:
                raise ValueError(
                    f"{name}: {value!r} is not a valid pattern (fields: index, task): {exc}"
                ) from None
            if not formatted or "/" in formatted or formatted in (".", ".."):
                raise ValueError(f"{name}: expected a plain file name, got {value!r}")


def _check_key_exprs(name: str, exprs: list[str]) -> None:
    for i, key in enumerate(exprs):
        rel = key.strip("/")
        if not rel:
            raise ValueError(f"{name}[{i}]: empty key expression")
        try:
            zenoh.KeyExpr(f"p/{rel}")
        except zenoh.ZError:
            raise ValueError(f"{name}[{i}]: {key!r} is not a valid key expression") from None


def _outcome(event: SessionEvent) -> str:
    """Outcome of the file an end event closes (``execute_end`` names it in its detail)."""
    if event.event == "demo_end":
        return "completed"
    if event.event == "demo_abort":
        return "aborted"
    try:
        named = json.loads(event.detail).get("outcome") if event.detail.startswith("{") else None
    except (ValueError, AttributeError):
        named = None
    return "aborted" if named == "aborted" else "completed"


class RecorderNode(Node):
    """Record raw payloads of the configured keys into MCAP files (see the module docstring)."""

    kind: ClassVar[str] = "recorder"
    clock_role: ClassVar[str] = "participant"
    Params: ClassVar[type] = RecorderParams
    params: RecorderParams

    def setup(self) -> None:
        """Resolve the output folder and declare the one raw FIFO subscription."""
        p = self.params
        self.out_dir = self._resolve_out_dir()
        try:  # one recorder per folder (the launcher checks its own output folder likewise)
            self.folder_lock = FolderLock(self.out_dir, RECORDER_LOCK, f"recorder {self.name}")
        except FolderBusy as exc:
            raise RecordingError(f"out_dir refused: {exc}") from None
        self.event_key = self.keys.session_event()
        self.exprs = [self.key(k) for k in p.keys]
        wanted = [zenoh.KeyExpr(e) for e in self.exprs]
        event_ke = zenoh.KeyExpr(self.event_key)
        self.record_events = any(ke.includes(event_ke) for ke in wanted)
        if len(wanted) == 1 and (self.record_events or not p.split_on_events):
            self._wanted: dict[str, bool] | None = None  # everything received is recorded
            self.inbox: RawInbox = self.subscribe_raw(self.exprs[0], "fifo")
        elif self.sim is not None and (self.record_events or not p.split_on_events):
            # the sim clock orders the samples of several subscribers (its manifest)
            self._wanted = None
            self.inbox = self.subscribe_raw(self.exprs[0], "fifo", more=self.exprs[1:])
        else:
            self._wanted = {}
            self._wanted_exprs = wanted
            self.inbox = self.subscribe_raw(self.keys.all(), "fifo")
        self.writer: SessionWriter | None = None
        self.tracker = SeqTracker()
        self.losses: Losses | None = None
        self._stall: tuple[int, int, float, int] | None = None  # begin, end, s, iterations
        self._start_ns: int | None = None  # stamp of the event that opened the file
        self.complete_exprs = [self.key(k) for k in p.complete_keys]
        self.demos_started = 0
        self.files: list[Path] = []
        self._n = {"received": 0, "written": 0, "skipped": 0, "dropped": 0, "ignored": 0}
        self._n.update(lost=0, gaps=0, stalls=0, incomplete=0, refused=0)
        self.log.info(
            "recording %s (subscribed to %s) into %s (%s)",
            ", ".join(self.exprs),
            self.inbox.key,
            self.out_dir,
            "one file per demonstration" if p.split_on_events else p.session_file,
        )

    def _resolve_out_dir(self) -> Path:
        out = self.params.out_dir
        base = Path(self.context.output_dir)
        if out is None:
            return (base / "sessions").resolve()
        return (out if out.is_absolute() else base / out).resolve()

    # ----------------------------------------------------------------- loop

    def run(self) -> None:
        """Drain the queues and write until stopped; then drain once more and close."""
        p = self.params
        if not p.split_on_events:
            self._open(p.session_file.format(**_PATTERN_FIELDS), mode="session")
        if self.sim is not None:
            self._run_sim(self.sim)
        else:
            self._run_wall()
        self._handle(self._collect(0.0))
        self._close("stopped", f"recorder stopped ({self.stop_reason or 'requested'})")

    def _run_wall(self) -> None:
        """Real time: batches as they come, the recorder's own stalls noted."""
        wake_s = min(0.02, self.params.flush_interval_s / 2)
        last_ns = time.monotonic_ns()
        while not self.stopping.is_set():
            batch = self._collect(wake_s)
            now_ns = time.monotonic_ns()  # a stall is noted before its batch is handled
            if now_ns - last_ns > STALL_NOTED_NS:
                self._on_stall(now_ns, (now_ns - last_ns) / 1e9)
            last_ns = now_ns
            if batch:
                self._handle(batch)
            self._expire_stall()
            if self.writer is not None:
                self.writer.maybe_flush()

    def _run_sim(self, sim: SimTime) -> None:
        """Simulated time: write what each exchange delivered (log time = its tick's time);
        at the end, release what is still held. No stall can hide a message: the clock
        waits."""
        for _tick in sim.ticks(sim.n):
            batch = self.inbox.drain()
            if batch:
                self._handle(batch)
            if self.writer is not None:
                self.writer.maybe_flush()
        sim.release_all()

    def teardown(self) -> None:
        """Close a file left open by a failure in :meth:`run`; give the folder up."""
        if getattr(self, "writer", None) is not None:
            self._close("error", "recorder failed")
        if getattr(self, "folder_lock", None) is not None:
            self.folder_lock.release()

    def _collect(self, timeout_s: float) -> list[RawSample]:
        """Everything queued (waiting up to ``timeout_s`` for the first), in reception order."""
        first = self.inbox.get(timeout_s) if timeout_s > 0 else None
        rest = self.inbox.drain()
        if first is None:
            return rest
        rest.insert(0, first)
        return rest

    def _on_stall(self, now_ns: int, duration_s: float) -> None:
        """Note a stall of the loop (SIGSTOP, a machine that starved it, a slow disk).

        The stall belongs to the file that the first sample received after its start goes
        to (what was queued before it was not delayed by it), looked for during the next
        two iterations (the backlog that the stall held back)."""
        self._n["stalls"] += 1
        begin_ns = now_ns - int(duration_s * 1e9)
        if self._stall is not None:  # two close together: one, from the first's start
            begin_ns = min(begin_ns, self._stall[0])
            duration_s = max(duration_s, self._stall[2])
        self._stall = (begin_ns, now_ns, duration_s, 2)
        if duration_s > 0.5:
            self.log.warning("recorder stalled %.2f s", duration_s)

    def _stall_hit(self, sample: RawSample) -> None:
        """Give the pending stall to the open file if ``sample`` arrived after it began."""
        stall = self._stall
        if stall is None or sample.rx_ns <= stall[0] or self.losses is None:
            return
        self._stall = None
        self.losses.add_stall(stall[1], stall[2])
        if 0 < self.params.stall_s < stall[2] and self.writer is not None:
            self.log.warning(
                "%s: %.2f s stall of the recorder: it will be marked incomplete",
                self.writer.path.name,
                stall[2],
            )

    def _expire_stall(self) -> None:
        stall = self._stall
        if stall is not None:
            self._stall = None if stall[3] <= 1 else (*stall[:3], stall[3] - 1)

    def _track(self, sample: RawSample, written: bool = False) -> None:
        """Follow the sample's ``seq``; a gap goes into the open file's losses, and so do the
        stamps of what is written."""
        _, seq, stamp_ns = peek_header(sample.payload)
        if written and self.losses is not None:
            self.losses.seen(sample.key, stamp_ns)
        gap = self.tracker.observe(sample.key, seq, sample.rx_ns, stamp_ns)
        if gap is None:
            return
        self._n["lost"] += gap.lost
        self._n["gaps"] += 1
        if self.losses is not None:
            self.losses.add_gap(gap)

    def _is_wanted(self, key: str) -> bool:
        """Whether ``key`` is under one of ``keys`` (only with the ``{prefix}/**`` subscription)."""
        wanted = self._wanted
        assert wanted is not None
        hit = wanted.get(key)
        if hit is None:
            try:
                ke = zenoh.KeyExpr(key)
                hit = any(w.includes(ke) for w in self._wanted_exprs)
            except zenoh.ZError:
                hit = False
            wanted[key] = hit
        return hit

    def _handle(self, batch: list[RawSample]) -> None:
        """Write a batch; session events open and close the files on the way."""
        n = self._n
        event_key = self.event_key
        filtered = self._wanted is not None
        received = written = done = 0
        try:
            for sample in batch:
                done += 1
                key = sample.key
                if self._stall is not None:
                    self._stall_hit(sample)  # an end event: to the file it closes
                if key == event_key:
                    received += self.record_events
                    written += self._on_event(sample)
                    self._track(sample)
                    if self._stall is not None:
                        self._stall_hit(sample)  # a start event: to the file it opens
                elif filtered and not self._is_wanted(key):
                    n["ignored"] += 1
                elif self.writer is None:
                    received += 1
                    n["skipped"] += 1
                    self._track(sample)
                else:
                    received += 1
                    self._track(sample, written=True)
                    self.writer.write(key, sample.payload, sample.rx_ns)
                    written += 1
        except (OSError, RecordingError):
            received += len(batch) - done  # the rest of the batch, lost with the failing one
            n["dropped"] += len(batch) - done + 1
            self.log.exception("cannot write; %d messages lost", len(batch) - done + 1)
            raise
        finally:
            n["written"] += written
            n["received"] += received

    def _on_event(self, sample: RawSample) -> int:
        """Act on a session event; return the number of messages written (0 or 1)."""
        if not self.params.split_on_events:
            return self._write_event(sample)
        try:
            event = self.keys.decode(sample.key, sample.payload, SessionEvent)
        except MessageError as exc:
            self.rejects.record(sample.key, exc)
            return self._write_event(sample)
        if event.event == "demo_start":
            if self.writer is not None:
                self._close("interrupted", "a new demo_start arrived before demo_end")
            self._open_demo(event)
            return self._write_event(sample)
        if event.event == "execute_start":
            if self.writer is not None:
                self._close("interrupted", "a new execute_start arrived before the end")
            self._open_demo(event, self.params.execution_pattern, "execution")
            return self._write_event(sample)
        if event.event in ("demo_end", "demo_abort", "execute_end"):
            if self.writer is None:
                self.log.warning("%s without an open demonstration: ignored", event.event)
                return 0
            written = self._write_event(sample)
            self._close(_outcome(event), event.detail, end_ns=event.stamp_ns)
            return written
        return self._write_event(sample)

    def _write_event(self, sample: RawSample) -> int:
        if self.writer is None or not self.record_events:
            if self.record_events:
                self._n["skipped"] += 1
            return 0
        self.writer.write(sample.key, sample.payload, sample.rx_ns)
        if self.losses is not None:
            self.losses.seen(sample.key, peek_header(sample.payload)[2])
        return 1

    # ----------------------------------------------------------------- files

    def _open_demo(
        self, event: SessionEvent, pattern: str | None = None, mode: str = "demo"
    ) -> None:
        if event.task and mode == "demo":
            try:
                claim_folder(self.out_dir, event.task)
            except RecordingError as exc:
                self._n["refused"] += 1
                self.log.error("demonstration %s not recorded: %s", event.demo_index, exc)
                return
        self._start_ns = event.stamp_ns
        index = event.demo_index if event.demo_index is not None else self.demos_started
        self.demos_started += 1
        name = (pattern or self.params.file_pattern).format(index=index, task=event.task or "task")
        self._open(
            name,
            mode=mode,
            task=event.task,
            demo_index=event.demo_index if event.demo_index is not None else index,
            initial_condition=event.initial_condition,
            detail=event.detail,
            extra={"event_stamp_ns": event.stamp_ns, "event_seq": event.seq},
        )

    def _open(
        self, name: str, *, mode: str, extra: dict[str, Any] | None = None, **kw: Any
    ) -> None:
        ctx = self.context
        resolved = Path(ctx.output_dir) / "config.resolved.json"
        meta = make_session_metadata(
            node=self.name,
            prefix=self.keys.prefix,
            keys=self.exprs,
            mode=mode,
            config_path=ctx.config_path,
            config_resolved=resolved if resolved.is_file() else None,
            params=params_as_dict(self.params),
            extra={"system": ctx.system_name, **(extra or {})},
            **kw,
        )
        p = self.params
        path = self._free_path(self.out_dir / name)
        self.writer = SessionWriter(
            path,
            meta,
            chunked=p.chunked,
            compression=p.compression,
            chunk_size=p.chunk_size,
            flush_interval_s=p.flush_interval_s,
            fsync_interval_s=p.fsync_interval_s,
            keys=self.keys,
        )
        self.losses = Losses(self.complete_exprs, p.stall_s, p.max_gap_s)
        self.log.info("recording into %s", path)

    def _close(self, outcome: str, detail: str = "", end_ns: int | None = None) -> None:
        writer, self.writer = self.writer, None
        losses, self.losses = self.losses, None
        if writer is None:
            return
        end: dict[str, Any] = {"outcome": outcome, "detail": detail}
        if losses is not None:
            if outcome == "completed":
                losses.check_ends(self._start_ns, end_ns)
            end.update(losses.metadata())
            if outcome == "completed" and not losses.complete:
                end["outcome"] = outcome = "incomplete"
                self._n["incomplete"] += 1
                self.log.warning(
                    "%s is incomplete: %s", writer.path.name, "; ".join(losses.reasons())
                )
        writer.close(end)
        self.files.append(writer.path)
        self.log.info(
            "closed %s: %d messages on %d keys (%s)",
            writer.path,
            writer.message_count,
            len(writer.counts),
            outcome,
        )

    @staticmethod
    def _free_path(path: Path) -> Path:
        if not path.exists():
            return path
        stem, suffix = path.stem, path.suffix
        i = 1
        while (candidate := path.with_name(f"{stem}-{i}{suffix}")).exists():
            i += 1
        return candidate

    # ----------------------------------------------------------------- statistics

    def counters(self) -> dict[str, int]:
        """The base counters plus ``recorder.*`` (see the module docstring)."""
        out = super().counters()
        if not hasattr(self, "_n"):  # setup did not get that far
            return out
        for name, value in self._n.items():
            out[f"recorder.{name}"] = value
        out["recorder.files"] = len(self.files)
        out["recorder.open"] = int(self.writer is not None)
        out["recorder.backlog"] = len(self.inbox)
        return out
