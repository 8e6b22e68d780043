"""The playback clock of a replay: rate, loop, pause, resume, single step, segment gates.

Pure (no clock read, no bus): every method takes ``now_ns`` (``time.monotonic_ns()`` of the
caller). :class:`Player` walks a :class:`~runtime.recording.timeline.Timeline`; the shell
(:mod:`runtime.nodes.replay`) publishes what :meth:`Player.due` returns and sleeps for
:meth:`Player.wait_s`.

- Playback time runs at ``rate`` times the wall clock from an anchor (set at the start, on
  resume and when a gate opens): ``play = anchor_play + rate (now - anchor_wall)``; a message
  is due when its time is at or before the playback time. ``rate = 0`` makes every message
  due at once (as fast as the publisher can put them; it blocks instead of dropping).
- Paused, nothing is due; :meth:`step` releases exactly the next message and moves the
  playback time to it. :meth:`resume` continues from there.
- With ``gate_segments``, playback stops in front of the first message of every segment (each
  file, and the first again after a loop) until :meth:`open_gate`: the shell moves the arms to
  that segment's first recorded pose first (the ease-in), and the recorded timing starts when
  the gate opens.
- With ``loop``, the timeline starts again after its last message.
"""

from __future__ import annotations

from dataclasses import dataclass

from runtime.recording.timeline import ReplayMessage, Segment, Timeline

__all__ = ["MAX_BATCH", "Player", "Progress"]

MAX_BATCH = 256
"""At most this many messages per :meth:`Player.due` (a command is seen between batches)."""


@dataclass(frozen=True)
class Progress:
    """Where the playback is: playback time and length (s), messages sent, state."""

    position_s: float
    duration_s: float
    sent: int
    total: int
    loops: int
    state: str


class Player:
    """Playback state over a timeline (see the module docstring).

    Parameters
    ----------
    timeline : Timeline
    rate : float
        Playback time per wall time, >= 0 (0: as fast as possible).
    loop : bool
        Start again after the last message.
    paused : bool
        Start paused (gates still open when the shell opens them).
    gate_segments : bool
        Hold in front of each segment's first message until :meth:`open_gate`.
    """

    def __init__(
        self,
        timeline: Timeline,
        *,
        rate: float = 1.0,
        loop: bool = False,
        paused: bool = False,
        gate_segments: bool = False,
    ) -> None:
        if not rate >= 0.0 or rate == float("inf"):
            raise ValueError(f"rate: expected a finite number >= 0, got {rate!r}")
        self.timeline = timeline
        self.rate = float(rate)
        self.loop = bool(loop)
        self.paused = bool(paused)
        self.gate_segments = bool(gate_segments)
        self.index = 0
        self.sent = 0
        self.loops = 0
        self._open_segment: int | None = None
        self._anchor_play = self._first_t()
        self._anchor_wall: int | None = None

    # ------------------------------------------------------------------ state

    @property
    def done(self) -> bool:
        """Every message was released (and no loop)."""
        return self.index >= len(self.timeline.messages) and not (self.loop and self._any())

    @property
    def gate(self) -> Segment | None:
        """The segment whose gate holds the playback, None when not held by a gate."""
        if not self.gate_segments or self.index >= len(self.timeline.messages):
            return None
        msg = self.timeline.messages[self.index]
        seg = self.timeline.segments[msg.segment]
        if self.index == seg.first and self._open_segment != msg.segment:
            return seg
        return None

    @property
    def state(self) -> str:
        """``done``, ``gated`` (waiting for the ease-in), ``paused`` or ``playing``."""
        if self.done:
            return "done"
        if self.gate is not None:
            return "gated"
        return "paused" if self.paused else "playing"

    def position_ns(self, now_ns: int) -> int:
        """The playback time (ns, timeline time)."""
        if self.paused or self.gate is not None or self._anchor_wall is None or self.done:
            return self._anchor_play
        if self.rate == 0.0:
            return self._last_t()
        return self._anchor_play + round(self.rate * (now_ns - self._anchor_wall))

    def progress(self, now_ns: int) -> Progress:
        """A :class:`Progress` for a display."""
        total = len(self.timeline.messages)
        position = min(self.position_ns(now_ns), self.timeline.messages[-1].t_ns) if total else 0
        return Progress(
            position / 1e9, self.timeline.duration_s, self.sent, total, self.loops, self.state
        )

    # ------------------------------------------------------------------ playing

    def due(self, now_ns: int) -> list[ReplayMessage]:
        """The messages to publish now, in order (at most :data:`MAX_BATCH`)."""
        if self._anchor_wall is None:
            self._anchor_wall = now_ns
        if self.paused:
            return []
        out: list[ReplayMessage] = []
        messages = self.timeline.messages
        limit = None if self.rate == 0.0 else self.position_ns(now_ns)
        while len(out) < MAX_BATCH:
            if self.index >= len(messages):
                if not (self.loop and self._any()):
                    break
                self._wrap(now_ns)
                limit = None if self.rate == 0.0 else self.position_ns(now_ns)
            if self.gate is not None:
                break
            msg = messages[self.index]
            if limit is not None and msg.t_ns > limit:
                break
            out.append(self._release())
        if self.rate == 0.0 and out:
            self._anchor_play = out[-1].t_ns
        return out

    def wait_s(self, now_ns: int) -> float | None:
        """Seconds until the next message is due; None when only a command (resume, step,
        open_gate) or nothing at all can release one."""
        if self.paused or self.done or self.gate is not None:
            return None
        if self.index >= len(self.timeline.messages) or self.rate == 0.0:
            return 0.0
        if self._anchor_wall is None:
            return 0.0
        ahead = self.timeline.messages[self.index].t_ns - self.position_ns(now_ns)
        return max(0.0, ahead / self.rate / 1e9)

    # ------------------------------------------------------------------ commands

    def pause(self, now_ns: int) -> None:
        """Stop releasing messages (idempotent); the playback time freezes."""
        if not self.paused:
            self._anchor_play = self._clamp(self.position_ns(now_ns))
            self.paused = True

    def resume(self, now_ns: int) -> None:
        """Continue from the frozen playback time (idempotent)."""
        if self.paused:
            self.paused = False
            self._anchor_wall = now_ns

    def toggle(self, now_ns: int) -> None:
        """Pause when playing, resume when paused."""
        if self.paused:
            self.resume(now_ns)
        else:
            self.pause(now_ns)

    def step(self, now_ns: int) -> ReplayMessage | None:
        """Paused (it pauses first): release exactly the next message; None when a gate or
        the end holds the playback."""
        self.pause(now_ns)
        if self.index >= len(self.timeline.messages) and self.loop and self._any():
            self._wrap(now_ns)
        if self.index >= len(self.timeline.messages) or self.gate is not None:
            return None
        msg = self._release()
        self._anchor_play = msg.t_ns
        return msg

    def open_gate(self, now_ns: int) -> None:
        """The ease-in is done: the recorded timing of the gated segment starts now."""
        seg = self.gate
        if seg is None:
            return
        self._open_segment = self.timeline.messages[self.index].segment
        self._anchor_play = seg.start_ns
        self._anchor_wall = now_ns

    # ------------------------------------------------------------------ internals

    def _release(self) -> ReplayMessage:
        msg = self.timeline.messages[self.index]
        self.index += 1
        self.sent += 1
        return msg

    def _wrap(self, now_ns: int) -> None:
        self.index = 0
        self.loops += 1
        self._open_segment = None
        self._anchor_play = self._first_t()
        self._anchor_wall = now_ns

    def _clamp(self, t_ns: int) -> int:
        messages = self.timeline.messages
        if self.index < len(messages):
            return min(t_ns, messages[self.index].t_ns)
        return min(t_ns, self._last_t())

    def _any(self) -> bool:
        return bool(self.timeline.messages)

    def _first_t(self) -> int:
        return self.timeline.messages[0].t_ns if self.timeline.messages else 0

    def _last_t(self) -> int:
        if self.index == 0:
            return self._first_t()
        return self.timeline.messages[self.index - 1].t_ns
