"""What a recording is missing: sequence gaps per key and stalls of the recorder itself.

Every message carries ``seq``, its publisher's counter on that key (+1 per message, from 0;
docs/protocol.md). :class:`SeqTracker` follows the counters of every key the recorder
receives and reports the holes; :class:`Losses` accumulates the holes and the recorder's own
stalls of one file and says whether the file is still *complete*: in the streams that
learning uses (``complete_keys``) no hole longer than ``max_gap_s``, neither inside (a ``seq``
gap) nor at either end (the stream's first and last stamps in the file against the stamps of
the events that opened and closed it: after a stall, the end event of one publisher can
arrive before the backlog of another, whose tail then misses from the file), and, if
``stall_s`` > 0, no stall of the recorder longer than that. Pure (no bus, no file): the
recorder node feeds it.

A key may have more than one publisher (two nodes publishing session events) and a publisher
may restart (its counter starts again from 0): each key keeps up to :data:`MAX_STREAMS`
counters and a ``seq`` continues the one with the highest last value below it; a ``seq`` not
above any of them starts a new counter (a restart, not a loss).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from runtime.recording.reader import _key_matcher

MAX_STREAMS = 4
"""Counters followed per key (publishers sharing the key, restarts)."""

MAX_LISTED = 20
"""Gaps and stalls listed one by one per file (the totals count all of them)."""


@dataclass(frozen=True)
class Gap:
    """``lost`` messages between ``after_seq`` and ``next_seq`` on ``key``, noticed at ``rx_ns``;
    ``span_s``: the time between the stamps of the two messages either side (None unknown)."""

    key: str
    after_seq: int
    next_seq: int
    rx_ns: int
    span_s: float | None = None

    @property
    def lost(self) -> int:
        """Number of messages missing."""
        return self.next_seq - self.after_seq - 1


class SeqTracker:
    """Follow the ``seq`` counters of every key and report the gaps (see the module docstring)."""

    def __init__(self) -> None:
        self._last: dict[str, list[tuple[int, int | None]]] = {}

    def observe(
        self, key: str, seq: int | None, rx_ns: int, stamp_ns: int | None = None
    ) -> Gap | None:
        """Account one received message; return the gap it reveals, if any."""
        if seq is None:
            return None
        streams = self._last.get(key)
        if streams is None:
            self._last[key] = [(seq, stamp_ns)]
            return None
        below = [i for i, (last, _) in enumerate(streams) if last < seq]
        if not below:  # a restart or another publisher: a new counter
            streams.append((seq, stamp_ns))
            if len(streams) > MAX_STREAMS:
                streams.pop(0)
            return None
        i = max(below, key=lambda j: streams[j][0])
        last, last_stamp = streams[i]
        streams[i] = (seq, stamp_ns)
        if seq == last + 1:
            return None
        span = None if stamp_ns is None or last_stamp is None else (stamp_ns - last_stamp) / 1e9
        return Gap(key, last, seq, rx_ns, span)


@dataclass
class Losses:
    """The holes and stalls of one recording, and whether they make it incomplete.

    Parameters
    ----------
    complete_keys : iterable of str
        Absolute key expressions whose gaps make the recording incomplete.
    stall_s : float
        If > 0, a stall of the recorder longer than this makes the recording incomplete by
        itself (default 0: only what was actually lost does; the stalls are listed anyway).
    max_gap_s : float
        A gap on a ``complete_keys`` stream makes the recording incomplete when the stamps
        either side are further apart than this, or are unknown (shorter holes are listed in
        ``lost`` and ``gaps`` all the same).
    """

    complete_keys: Iterable[str] = ()
    stall_s: float = 0.0
    max_gap_s: float = 0.1
    span: dict[str, list[int]] = field(default_factory=dict)
    ends: list[str] = field(default_factory=list)
    holes: dict[str, int] = field(default_factory=dict)
    longest_hole_s: dict[str, float] = field(default_factory=dict)
    lost: dict[str, int] = field(default_factory=dict)
    gap_count: dict[str, int] = field(default_factory=dict)
    gaps: list[Gap] = field(default_factory=list)
    stalls: list[tuple[int, float]] = field(default_factory=list)
    stall_total: int = 0
    long_stalls: int = 0
    longest_stall_s: float = 0.0

    def __post_init__(self) -> None:
        self.complete_keys = list(self.complete_keys)
        self._required = _key_matcher(self.complete_keys)

    def add_gap(self, gap: Gap) -> None:
        """Account a sequence gap."""
        self.lost[gap.key] = self.lost.get(gap.key, 0) + gap.lost
        self.gap_count[gap.key] = self.gap_count.get(gap.key, 0) + 1
        if gap.span_s is None or gap.span_s > self.max_gap_s:
            self.holes[gap.key] = self.holes.get(gap.key, 0) + 1
            span = gap.span_s if gap.span_s is not None else float("inf")
            self.longest_hole_s[gap.key] = max(self.longest_hole_s.get(gap.key, 0.0), span)
        if len(self.gaps) < MAX_LISTED:
            self.gaps.append(gap)

    def add_stall(self, at_ns: int, duration_s: float) -> None:
        """Account a stall of the recorder of ``duration_s`` that ended at ``at_ns``."""
        self.stall_total += 1
        self.longest_stall_s = max(self.longest_stall_s, duration_s)
        self.long_stalls += 0 < self.stall_s < duration_s
        if len(self.stalls) < MAX_LISTED:
            self.stalls.append((at_ns, duration_s))

    def seen(self, key: str, stamp_ns: int | None) -> None:
        """Note the stamp of a message written to the file (first and last per learned key)."""
        if stamp_ns is None or not self._required(key):
            return
        span = self.span.get(key)
        if span is None:
            self.span[key] = [stamp_ns, stamp_ns]
        else:
            span[0] = min(span[0], stamp_ns)
            span[1] = max(span[1], stamp_ns)

    def check_ends(self, start_ns: int | None, end_ns: int | None) -> None:
        """Compare each learned stream's first and last stamps in the file with the stamps
        of the opening and closing events (same host clock); a hole longer than
        ``max_gap_s`` at either end is a reason of incompleteness."""
        self.ends = []
        for key, (first, last) in sorted(self.span.items()):
            if start_ns is not None and (first - start_ns) / 1e9 > self.max_gap_s:
                self.ends.append(
                    f"{key}: the first {(first - start_ns) / 1e9:.3f} s after the start missing"
                )
            if end_ns is not None and (end_ns - last) / 1e9 > self.max_gap_s:
                self.ends.append(
                    f"{key}: the last {(end_ns - last) / 1e9:.3f} s before the end missing"
                )

    def reasons(self) -> list[str]:
        """Why the recording is incomplete (empty: it is complete), one line each."""
        out = [
            f"{key}: {self.lost[key]} message(s) lost in {self.gap_count[key]} gap(s), "
            f"{n} longer than {self.max_gap_s:g} s (longest {self.longest_hole_s[key]:.3f} s)"
            for key, n in sorted(self.holes.items())
            if self._required(key)
        ]
        out += self.ends
        if self.long_stalls:
            out.append(
                f"recorder stalled {self.long_stalls} time(s) longer than {self.stall_s:g} s "
                f"(longest {self.longest_stall_s:.2f} s)"
            )
        return out

    @property
    def complete(self) -> bool:
        """No hole longer than ``max_gap_s`` in a ``complete_keys`` stream (and no stall longer
        than ``stall_s`` if set)."""
        return not self.reasons()

    def metadata(self) -> dict[str, Any]:
        """The ``lfd.session_end`` entries: ``lost``, ``gaps``, ``stalls``, ``missing``."""
        return {
            "lost": dict(sorted(self.lost.items())),
            "gaps": [
                {
                    "key": g.key,
                    "after_seq": g.after_seq,
                    "next_seq": g.next_seq,
                    "lost": g.lost,
                    "rx_ns": g.rx_ns,
                    "span_s": None if g.span_s is None else round(g.span_s, 6),
                }
                for g in self.gaps
            ],
            "gap_count": dict(sorted(self.gap_count.items())),
            "stalls": [{"end_ns": t, "duration_s": round(d, 4)} for t, d in self.stalls],
            "stall_count": self.stall_total,
            "complete_keys": list(self.complete_keys),
            "missing": self.reasons(),
        }
