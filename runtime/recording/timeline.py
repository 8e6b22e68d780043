"""What a replay publishes: recorded sessions read into one timeline, filtered and remapped.

Pure (no Zenoh session): :func:`load_timeline` reads one or more recorded sessions with
:func:`runtime.recording.read_session` and returns a :class:`Timeline` of
:class:`ReplayMessage` (the payload bytes exactly as recorded, the key to publish them on, the
time offset to publish them at). The messaging shell is :mod:`runtime.nodes.replay`.

Times
-----
Each file is one *segment*. A segment's messages keep their recorded spacing on one of two
clocks (``clock``):

- ``"log"`` (the default, as ``ros2 bag play``): the recorder's reception clock, in file order
  = reception order; a log time that goes back is held at the previous one, so the order is
  kept. Faithful to what the recorder saw, including its own delays: a recorder that fell
  behind on a loaded machine (its reception lagging the stamps by up to seconds has been
  measured on the two-core VM) replays that lag as jitter of the input.
- ``"publish"``: the publishers' own stamps (``stamp_ns``, the MCAP publish time), messages
  ordered by it. The timing the system really had, whatever the recorder's delays; meaningful
  when every publisher ran on one host (one monotonic clock), as in ``lfd record``. This is the
  clock of a deterministic re-run.

The segments follow each other without a gap, in the order the files are given.
``start_s``/``end_s`` cut the whole timeline (seconds from its beginning; the times of what is
kept still count from the cut).

Keys
----
A recorded key ``{recorded prefix}/{rest}`` is published on ``{prefix}/{rest'}``: ``rest'`` is
``rest`` after the first matching :class:`Remap`, ``prefix`` the output prefix (the recorded
one when None). ``keys`` patterns (Zenoh key expressions) select what is replayed; a pattern
matches a key when it intersects the full recorded key or its ``rest`` (``master/**`` and
``lfd/master/**`` both select the master poses of a recording made under ``lfd``).

Damaged input
-------------
A file that cannot be opened at all (missing, not MCAP, ...) raises
:class:`~runtime.recording.format.RecordingError` naming it. A truncated file (no valid
footer) gives its readable part with a warning naming the byte offset where it stops;
corrupt chunks are skipped with a warning; a payload whose schema version is not this
build's is left out and counted in a warning (no receiver of this build would accept it);
a file of an unknown format version or recorded under another prefix than the first file is
read with a warning.
"""

from __future__ import annotations

import bisect
import re
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, NamedTuple

import msgpack

from runtime.bus.keys import KeyExprError, check_prefix
from runtime.bus.messages import SCHEMA_VERSION
from runtime.recording.format import FORMAT, RecordingError
from runtime.recording.reader import RecordedSession, read_session

__all__ = [
    "Clock",
    "Remap",
    "ReplayMessage",
    "Segment",
    "Timeline",
    "load_timeline",
    "parse_remap",
    "session_files",
]

Clock = Literal["log", "publish"]
"""The recorded time a replay keeps (module docstring)."""
_CHUNK = re.compile(r"[A-Za-z0-9_*$-][A-Za-z0-9_*$-]*")
_VERSION_HEAD = b"\xa1v"


class ReplayMessage(NamedTuple):
    """One message to publish: time offset (ns from the timeline's start), keys, payload."""

    t_ns: int
    out_key: str
    key: str
    payload: bytes
    segment: int


@dataclass(frozen=True)
class Remap:
    """``FROM=TO``: keys whose part after the prefix starts with the chunks ``FROM`` get
    ``TO`` in their place (``master/right=master/left`` moves the right master's keys)."""

    source: str
    target: str

    def apply(self, rest: str) -> str | None:
        """``rest`` remapped, or None when the rule does not match it."""
        if rest == self.source:
            return self.target
        if rest.startswith(self.source + "/"):
            return self.target + rest[len(self.source) :]
        return None


def parse_remap(text: str) -> Remap:
    """A :class:`Remap` from ``"FROM=TO"`` (keys after the prefix, no wildcard).

    Raises
    ------
    ValueError
        Naming the rule: no ``=``, an empty side, a wildcard or an invalid chunk.
    """
    source, sep, target = str(text).partition("=")
    if not sep:
        raise ValueError(f"remap {text!r}: expected FROM=TO (e.g. master/right=master/left)")
    parts = []
    for side, value in (("FROM", source), ("TO", target)):
        value = value.strip().strip("/")
        chunks = value.split("/")
        if not value or any(not c or _CHUNK.fullmatch(c) is None for c in chunks):
            raise ValueError(f"remap {text!r}: {side} must be a key like master/right")
        if any("*" in c or "$" in c for c in chunks):
            raise ValueError(f"remap {text!r}: {side} may not hold a wildcard")
        parts.append(value)
    return Remap(parts[0], parts[1])


@dataclass(frozen=True)
class Segment:
    """One replayed file: where its messages are in the timeline and what it said."""

    path: Path
    first: int
    stop: int
    start_ns: int
    end_ns: int
    prefix: str
    metadata: dict


@dataclass
class Timeline:
    """Messages to publish in order, their segments and the warnings found while reading.

    Attributes
    ----------
    messages : list of ReplayMessage
        Sorted by ``t_ns`` (file order within a file).
    segments : list of Segment
        One per file that kept at least one message.
    warnings : list of str
        One line per problem, each naming the file.
    out_prefix : str or None
        The output prefix given to :func:`load_timeline`.
    """

    messages: list[ReplayMessage] = field(default_factory=list)
    segments: list[Segment] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    out_prefix: str | None = None

    @property
    def duration_s(self) -> float:
        """Time of the last message (s; 0 when empty)."""
        return self.messages[-1].t_ns / 1e9 if self.messages else 0.0

    def index_at(self, t_s: float) -> int:
        """Index of the first message at or after ``t_s`` (len(messages) past the end)."""
        times = [m.t_ns for m in self.messages]
        return bisect.bisect_left(times, round(t_s * 1e9))

    def segment_of(self, index: int) -> Segment | None:
        """The segment holding message ``index``."""
        for seg in self.segments:
            if seg.first <= index < seg.stop:
                return seg
        return None


def session_files(paths: Iterable[str | Path]) -> list[Path]:
    """The MCAP files named by ``paths`` (a folder gives its ``*.mcap`` sorted by name).

    Raises
    ------
    RecordingError
        Naming a path that does not exist or a folder without a ``.mcap`` file.
    """
    out: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if path.is_dir():
            found = sorted(p for p in path.glob("*.mcap") if p.is_file())
            if not found:
                raise RecordingError(f"{path}: no .mcap file in this folder")
            out.extend(found)
        elif path.exists():
            out.append(path)
        else:
            raise RecordingError(f"{path}: no such file or folder")
    if not out:
        raise RecordingError("no session to replay")
    return out


def load_timeline(
    paths: Sequence[str | Path],
    *,
    keys: Sequence[str] | None = None,
    start_s: float | None = None,
    end_s: float | None = None,
    remaps: Sequence[Remap] = (),
    prefix: str | None = None,
    clock: Clock = "log",
) -> Timeline:
    """Read recorded sessions into one :class:`Timeline` (see the module docstring).

    Parameters
    ----------
    paths : sequence of path
        MCAP files or folders of them, replayed one after the other.
    keys : sequence of str or None
        Key expressions to replay; None or empty = every key.
    start_s, end_s : float or None
        Keep the messages whose time (s from the start of the whole timeline) is in
        ``[start_s, end_s]``.
    remaps : sequence of Remap
        Key remapping rules, the first that matches wins.
    prefix : str or None
        Output prefix; None keeps each recorded prefix.
    clock : {"log", "publish"}
        The recorded time the replay keeps: the recorder's reception or the publishers'
        stamps (module docstring).

    Raises
    ------
    RecordingError
        A file that cannot be read at all (named), or an invalid key expression or prefix.
    """
    if prefix is not None:
        try:
            check_prefix(prefix)
        except KeyExprError as exc:
            raise RecordingError(f"prefix: {exc}") from None
    if clock not in ("log", "publish"):
        raise RecordingError(f"clock: expected 'log' or 'publish', got {clock!r}")
    if start_s is not None and end_s is not None and end_s < start_s:
        raise RecordingError(f"end ({end_s} s) is before start ({start_s} s)")
    match = _pattern_matcher(keys)
    timeline = Timeline(out_prefix=prefix)
    offset_ns = 0
    first_prefix: str | None = None
    for path in session_files(paths):
        session = read_session(path)
        rec_prefix = _recorded_prefix(session)
        _check_file(session, rec_prefix, first_prefix, timeline.warnings)
        first_prefix = first_prefix if first_prefix is not None else rec_prefix
        offset_ns = _add_segment(
            timeline, session, rec_prefix, offset_ns, match, remaps, (start_s, end_s), clock
        )
    return timeline


def _add_segment(
    timeline: Timeline,
    session: RecordedSession,
    rec_prefix: str,
    offset_ns: int,
    match: _PatternMatch,
    remaps: Sequence[Remap],
    window: tuple[float | None, float | None],
    clock: Clock,
) -> int:
    """Append one file's messages; return the timeline offset after it."""
    lo = None if window[0] is None else round(window[0] * 1e9)
    hi = None if window[1] is None else round(window[1] * 1e9)
    cut = lo or 0
    out_prefix = timeline.out_prefix or rec_prefix
    first = len(timeline.messages)
    foreign: dict[str, int] = {}
    t0: int | None = None
    last = 0
    try:
        for key, log_ns, payload in _timed(session, clock):
            t0 = log_ns if t0 is None else t0
            last = max(last, log_ns - t0)
            t = offset_ns + last
            if (lo is not None and t < lo) or (hi is not None and t > hi):
                continue
            rest = _relative(key, rec_prefix)
            if not match(key, rest):
                continue
            if not _own_version(payload):
                foreign[key] = foreign.get(key, 0) + 1
                continue
            out_key = _out_key(key, rest, out_prefix, remaps)
            timeline.messages.append(ReplayMessage(t - cut, out_key, key, payload, 0))
    except RecordingError as exc:  # damage the first pass did not see: keep what was read
        timeline.warnings.append(f"{exc}; replaying the {len(timeline.messages) - first} before")
    for key, n in sorted(foreign.items()):
        timeline.warnings.append(
            f"{session.path}: {n} payload(s) on {key} with another schema version than "
            f"{SCHEMA_VERSION}: left out"
        )
    stop = len(timeline.messages)
    if stop > first:
        index = len(timeline.segments)
        for i in range(first, stop):
            timeline.messages[i] = timeline.messages[i]._replace(segment=index)
        timeline.segments.append(
            Segment(
                session.path,
                first,
                stop,
                timeline.messages[first].t_ns,
                timeline.messages[stop - 1].t_ns,
                out_prefix,
                dict(session.metadata),
            )
        )
    return offset_ns + last


def _timed(session: RecordedSession, clock: Clock) -> Iterator[tuple[str, int, bytes]]:
    """(key, time on ``clock``, payload) of every message, in the order of that clock."""
    if clock == "log":
        for key, log_ns, _pub, payload in session.messages():
            yield key, log_ns, payload
        return
    timed = [
        (pub, i, key, payload) for i, (key, _log, pub, payload) in enumerate(session.messages())
    ]
    timed.sort()
    for pub, _i, key, payload in timed:
        yield key, pub, payload


def _check_file(
    session: RecordedSession, rec_prefix: str, first_prefix: str | None, warnings: list[str]
) -> None:
    path = session.path
    if session.recovered:
        where = session.truncated_at
        warnings.append(
            f"{path}: no valid footer (truncated or still being written); replaying the "
            f"{session.message_count} complete message(s) before byte {where}"
        )
    if getattr(session, "corrupt_chunks", 0):
        warnings.append(f"{path}: {session.corrupt_chunks} corrupt chunk(s) skipped (bad CRC)")
    fmt = session.metadata.get("format")
    if fmt is not None and fmt != FORMAT:
        warnings.append(f"{path}: format {fmt!r}, this build reads {FORMAT!r}; trying anyway")
    if first_prefix is not None and rec_prefix != first_prefix:
        warnings.append(
            f"{path}: recorded under prefix {rec_prefix!r}, the first file under {first_prefix!r}"
        )


def _recorded_prefix(session: RecordedSession) -> str:
    """The prefix in the file's metadata, else the first chunk of its first key."""
    prefix = session.metadata.get("prefix")
    if isinstance(prefix, str) and prefix:
        return prefix
    keys = session.keys
    return keys[0].split("/", 1)[0] if keys else ""


def _relative(key: str, prefix: str) -> str:
    return key[len(prefix) + 1 :] if prefix and key.startswith(prefix + "/") else key


def _out_key(key: str, rest: str, out_prefix: str, remaps: Sequence[Remap]) -> str:
    under_prefix = rest != key
    for rule in remaps:
        mapped = rule.apply(rest)
        if mapped is not None:
            rest = mapped
            break
    if not under_prefix:  # not under the recorded prefix: published as recorded (remapped)
        return rest
    return f"{out_prefix}/{rest}" if out_prefix else rest


def _own_version(payload: bytes) -> bool:
    """False only for a msgpack map whose ``v`` is another schema version than ours."""
    if payload[1:3] == _VERSION_HEAD or payload[3:5] == _VERSION_HEAD:
        at = 3 if payload[1:3] == _VERSION_HEAD else 5
        if payload[at : at + 1] == bytes([SCHEMA_VERSION]):
            return True
    try:
        obj = msgpack.unpackb(payload, raw=False)
    except Exception:  # not msgpack: published as recorded, the receiver counts it
        return True
    return not (type(obj) is dict and "v" in obj and obj["v"] != SCHEMA_VERSION)


_PatternMatch = Callable[[str, str], bool]


def _pattern_matcher(patterns: Sequence[str] | None) -> _PatternMatch:
    if not patterns:
        return lambda _key, _rest: True
    import zenoh

    try:
        exprs = [zenoh.KeyExpr(p) for p in patterns]
    except zenoh.ZError as exc:
        raise RecordingError(f"keys: invalid key expression in {list(patterns)}: {exc}") from None
    cache: dict[str, bool] = {}

    def match(key: str, rest: str) -> bool:
        hit = cache.get(key)
        if hit is None:
            hit = False
            for candidate in {key, rest}:
                try:
                    ke = zenoh.KeyExpr(candidate)
                except zenoh.ZError:
                    continue
                hit = hit or any(e.intersects(ke) for e in exprs)
            cache[key] = hit
        return hit

    return match
