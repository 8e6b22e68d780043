"""Reading recorded sessions: the indexed MCAP reader, or the record scanner for files
without a footer."""

from __future__ import annotations

import logging
import struct
import typing
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NamedTuple

from mcap.exceptions import McapError
from mcap.reader import SeekingReader

from runtime.bus.keys import KeyExprError, Keys
from runtime.bus.messages import Message, MessageError, RejectCounter, decode
from runtime.recording.format import END_METADATA, SESSION_METADATA, RecordingError, decode_metadata
from runtime.recording.scanner import Scan, check_file, iter_records

_log = logging.getLogger(__name__)


class RecordedMessage(NamedTuple):
    """One recorded message: key, reception and publication times (ns), payload bytes."""

    key: str
    log_time_ns: int
    publish_time_ns: int
    payload: bytes


class DecodedMessage(NamedTuple):
    """One recorded message decoded and validated (:func:`runtime.bus.messages.decode`)."""

    key: str
    log_time_ns: int
    publish_time_ns: int
    message: Message


@dataclass(frozen=True)
class KeyStats:
    """Statistics of one key of a recording (times are log times, ns)."""

    key: str
    kind: str
    count: int
    first_ns: int
    last_ns: int
    bytes: int

    @property
    def rate_hz(self) -> float:
        """Messages per second between the first and the last message (0 for fewer than 2)."""
        span = self.last_ns - self.first_ns
        return (self.count - 1) / (span / 1e9) if self.count > 1 and span > 0 else 0.0


MALFORMED = (
    McapError, KeyError, IndexError, ValueError, TypeError, struct.error, EOFError,
    OverflowError, MemoryError, UnicodeDecodeError,
)  # fmt: skip
"""What the mcap library raises on a damaged file (a flipped bit in an index can give any of
these); the reader turns each into a :class:`RecordingError` naming the file."""


def _what(exc: BaseException) -> str:
    text = str(exc)
    return f"{type(exc).__name__}: {text}" if not isinstance(exc, McapError) else text


class RecordedSession:
    """A recorded session file, opened by :func:`read_session`.

    Attributes
    ----------
    path : Path
    metadata : dict
        The ``lfd.session`` metadata, decoded (``{}`` if the file has none).
    end_metadata : dict
        The ``lfd.session_end`` metadata (``{}`` when the writer never closed the file).
    recovered : bool
        True when the file had no valid footer/summary and was read by scanning its records.
    library : str
        The writer named in the MCAP header.
    size_bytes : int
    """

    def __init__(self, path: Path, *, scan: bool = False) -> None:
        self.path = path
        self.size_bytes, complete = check_file(path)
        self.recovered = not complete
        self._scanned = scan or not complete
        self.rejects = RejectCounter(logger=_log)
        self._key_stats: dict[str, KeyStats] | None = None
        self._keys: Keys | None = None
        try:
            if self._scanned:
                self._init_from_scan()
            else:
                self._init_from_summary()
        except RecordingError:
            raise
        except MALFORMED as exc:
            raise RecordingError(f"{path}: malformed MCAP file: {_what(exc)}") from None
        self.metadata = decode_metadata(self._all_metadata.get(SESSION_METADATA, {}))
        self.end_metadata = decode_metadata(self._all_metadata.get(END_METADATA, {}))
        prefix = self.metadata.get("prefix")
        try:
            self._keys = Keys(prefix) if isinstance(prefix, str) and prefix else None
        except KeyExprError:
            self._keys = None

    # -- opening ------------------------------------------------------------------------

    def _init_from_summary(self) -> None:
        with open(self.path, "rb") as f:
            reader = SeekingReader(f)
            header = reader.get_header()
            summary = reader.get_summary()
            self._all_metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        self.library = header.library
        channels = dict(summary.channels) if summary is not None else {}
        self._channels = channels
        stats = summary.statistics if summary is not None else None
        if stats is None:  # a valid file without statistics: count by scanning
            self._init_from_scan()
            return
        self._counts = {
            channels[cid].topic: n for cid, n in stats.channel_message_counts.items() if n
        }
        self._start_ns = stats.message_start_time if stats.message_count else None
        self._end_ns = stats.message_end_time if stats.message_count else None
        self.corrupt_chunks = 0
        self.truncated_at = None

    def _init_from_scan(self) -> None:
        scan = Scan()
        for _ in iter_records(self.path, scan):
            pass
        self.library = scan.header.library if scan.header else ""
        self._all_metadata = scan.metadata
        self._channels = scan.channels
        self._counts = scan.counts
        self._start_ns, self._end_ns = scan.start_ns, scan.end_ns
        self.corrupt_chunks = scan.corrupt_chunks
        self.truncated_at = scan.truncated_at

    # -- summary values -----------------------------------------------------------------

    @property
    def counts(self) -> dict[str, int]:
        """Number of messages per key."""
        return dict(self._counts)

    @property
    def message_count(self) -> int:
        """Number of messages in the file (recovered ones when ``recovered``)."""
        return sum(self._counts.values())

    @property
    def keys(self) -> list[str]:
        """Every key with at least one message, sorted."""
        return sorted(self._counts)

    @property
    def kinds(self) -> dict[str, str]:
        """Message kind of each channel's key (``""`` when not a known message)."""
        return {c.topic: c.metadata.get("kind", "") for c in self._channels.values()}

    @property
    def start_ns(self) -> int | None:
        """Log time of the first message (``time.monotonic_ns()`` of the recorder)."""
        return self._start_ns

    @property
    def end_ns(self) -> int | None:
        """Log time of the last message."""
        return self._end_ns

    @property
    def duration_s(self) -> float:
        """Seconds between the first and the last message (0 without messages)."""
        if self._start_ns is None or self._end_ns is None:
            return 0.0
        return (self._end_ns - self._start_ns) / 1e9

    @property
    def outcome(self) -> str | None:
        """How the recording ended: the ``lfd.session_end`` outcome, ``"incomplete"`` for a
        recovered file without one, None for a complete file without one."""
        outcome = self.end_metadata.get("outcome")
        if isinstance(outcome, str):
            return outcome
        return "incomplete" if self.recovered else None

    def key_stats(self) -> dict[str, KeyStats]:
        """Per-key count, first and last log time, payload bytes (one pass, cached)."""
        if self._key_stats is None:
            acc: dict[str, list[int]] = {}
            for key, log_ns, _, payload in self.messages():
                a = acc.get(key)
                if a is None:
                    acc[key] = [1, log_ns, log_ns, len(payload)]
                else:
                    a[0] += 1
                    a[1] = min(a[1], log_ns)
                    a[2] = max(a[2], log_ns)
                    a[3] += len(payload)
            kinds = self.kinds
            self._key_stats = {
                k: KeyStats(k, kinds.get(k, ""), a[0], a[1], a[2], a[3])
                for k, a in sorted(acc.items())
            }
        return dict(self._key_stats)

    # -- messages -----------------------------------------------------------------------

    def messages(self, keys: str | Iterable[str] | None = None) -> Iterator[RecordedMessage]:
        """Every message in file order (= reception order), optionally only some keys.

        Parameters
        ----------
        keys : str, iterable of str, or None
            Zenoh key expressions (``lfd/master/*/measured_cp``, ``lfd/**``); None = all.
        """
        match = _key_matcher(keys)
        try:
            if self._scanned:
                yield from self._scan_messages(match)
            else:
                yield from self._indexed_messages(match)
        except RecordingError:
            raise
        except MALFORMED as exc:
            raise RecordingError(f"{self.path}: malformed MCAP file: {_what(exc)}") from None

    def _indexed_messages(self, match: _Matcher) -> Iterator[RecordedMessage]:
        with open(self.path, "rb") as f:
            reader = SeekingReader(f)
            for _, channel, msg in reader.iter_messages(log_time_order=False):
                if match(channel.topic):
                    yield RecordedMessage(channel.topic, msg.log_time, msg.publish_time, msg.data)

    def _scan_messages(self, match: _Matcher) -> Iterator[RecordedMessage]:
        scan = Scan()
        for cid, log_ns, pub_ns, payload in iter_records(self.path, scan):
            channel = scan.channels.get(cid)
            if channel is not None and match(channel.topic):
                yield RecordedMessage(channel.topic, log_ns, pub_ns, payload)

    def decoded(
        self,
        keys: str | Iterable[str] | None = None,
        *,
        on_error: Literal["skip", "raise"] = "skip",
    ) -> Iterator[DecodedMessage]:
        """The messages decoded and validated with :func:`runtime.bus.messages.decode`.

        The expected type of each key is the one the protocol declares
        (:meth:`Keys.message_type` under the recorded prefix), else the payload's own kind.
        An invalid payload is counted in :attr:`rejects` and skipped (``on_error="skip"``) or
        raises :class:`RecordingError` naming the file, key and reason (``"raise"``).
        """
        keys_builder = self._keys
        types: dict[str, Any] = {}
        for rec in self.messages(keys):
            key = rec.key
            if key not in types:
                types[key] = keys_builder.message_type(key) if keys_builder else None
            try:
                if keys_builder is None:
                    msg = decode(rec.payload, types[key])
                else:
                    msg = keys_builder.decode(key, rec.payload, types[key])
            except MessageError as exc:
                if on_error == "raise":
                    raise RecordingError(
                        f"{self.path}: message at log time {rec.log_time_ns} on {key}: {exc}"
                    ) from None
                self.rejects.record(key, exc)
                continue
            yield DecodedMessage(key, rec.log_time_ns, rec.publish_time_ns, msg)

    def summary(self, with_key_stats: bool = True) -> dict[str, Any]:
        """A JSON-able description (what ``lfd inspect --json`` prints)."""
        out: dict[str, Any] = {
            "path": str(self.path),
            "size_bytes": self.size_bytes,
            "recovered": self.recovered,
            "outcome": self.outcome,
            "library": self.library,
            "message_count": self.message_count,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": self.duration_s,
            "counts": self.counts,
            "metadata": self.metadata,
            "end_metadata": self.end_metadata,
        }
        if self.recovered:
            out["truncated_at"] = self.truncated_at
            out["corrupt_chunks"] = self.corrupt_chunks
        if with_key_stats:
            out["keys"] = {
                k: {
                    "kind": s.kind,
                    "count": s.count,
                    "rate_hz": s.rate_hz,
                    "first_ns": s.first_ns,
                    "last_ns": s.last_ns,
                    "bytes": s.bytes,
                }
                for k, s in self.key_stats().items()
            }
        return out

    def __repr__(self) -> str:
        return (
            f"RecordedSession({str(self.path)!r}, {self.message_count} messages, "
            f"{self.duration_s:.3f} s, recovered={self.recovered})"
        )


_Matcher = typing.Callable[[str], bool]


def _key_matcher(keys: str | Iterable[str] | None) -> _Matcher:
    if keys is None:
        return lambda _key: True
    exprs = [keys] if isinstance(keys, str) else list(keys)
    import zenoh  # only when filtering

    try:
        kes = [zenoh.KeyExpr(e) for e in exprs]
    except zenoh.ZError as exc:
        raise ValueError(f"keys: invalid key expression in {exprs!r}: {exc}") from None
    cache: dict[str, bool] = {}

    def match(key: str) -> bool:
        hit = cache.get(key)
        if hit is None:
            try:
                ke = zenoh.KeyExpr(key)
                hit = any(k.intersects(ke) for k in kes)
            except zenoh.ZError:
                hit = False
            cache[key] = hit
        return hit

    return match


def read_session(path: str | Path, *, scan: bool = False) -> RecordedSession:
    """Open a recorded session.

    Parameters
    ----------
    path : str or Path
        An MCAP file written by :class:`SessionWriter` (or any MCAP file).
    scan : bool
        Read by scanning the records even when the footer is valid (the path a crashed file
        takes; for tests and cross-checks).

    Raises
    ------
    RecordingError
        Naming the file: missing, empty, not an MCAP file, malformed.
    """
    return RecordedSession(Path(path), scan=scan)


def list_sessions(
    folder: str | Path,
    pattern: str = "*.mcap",
    *,
    on_error: Literal["raise", "skip"] = "raise",
) -> list[RecordedSession]:
    """Every recording of ``folder`` matching ``pattern``, sorted by file name.

    A file ``folder`` gives a list of that one session. ``on_error="skip"`` leaves out files
    that cannot be read instead of raising.

    Raises
    ------
    RecordingError
        If ``folder`` does not exist, or (``on_error="raise"``) a file cannot be read.
    """
    folder = Path(folder)
    if folder.is_file():
        return [read_session(folder)]
    if not folder.is_dir():
        raise RecordingError(f"{folder}: no such folder")
    out = []
    for path in sorted(folder.glob(pattern)):
        try:
            out.append(read_session(path))
        except RecordingError:
            if on_error == "raise":
                raise
    return out


# -- file checks and the record scanner ------------------------------------------------------
