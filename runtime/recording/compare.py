"""Two recordings compared payload by payload: the determinism check of simulated time.

Two runs of the same sim-clock launch give byte-identical payloads of every message, in the
same order on each key, once the wall-time messages are set aside (docs/protocol.md,
"Simulated time": :data:`WALL_TIME_KINDS`). :func:`payload_differences` says where two
recordings (files, or folders of files matched by name) differ.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

from runtime.recording.format import peek_header
from runtime.recording.reader import read_session

__all__ = ["WALL_TIME_KINDS", "keyed_payloads", "payload_differences"]

WALL_TIME_KINDS = frozenset({"heartbeat", "stats", "plan_reply", "ack", "planner_status"})
"""Kinds that hold wall time in simulated time (published off the clock's thread)."""


def keyed_payloads(path: Path) -> dict[str, list[bytes]]:
    """The payloads of one recording per key, in order, wall-time kinds left out."""
    out: dict[str, list[bytes]] = defaultdict(list)
    for msg in read_session(path).messages():
        if peek_header(msg.payload)[0] in WALL_TIME_KINDS:
            continue
        out[msg.key].append(msg.payload)
    return dict(out)


def _files(path: Path) -> dict[str, Path]:
    if path.is_dir():
        return {p.name: p for p in sorted(path.glob("*.mcap"))}
    return {path.name: path}


def payload_differences(a: str | Path, b: str | Path, limit: int = 10) -> list[str]:
    """Where the recordings ``a`` and ``b`` differ (empty: payload for payload the same).

    Parameters
    ----------
    a, b : str or Path
        Two MCAP files, or two folders whose ``*.mcap`` files are matched by name.
    limit : int
        At most this many differences are listed.

    Returns
    -------
    list of str
        One line per difference: a file only on one side, a key only on one side, another
        number of messages on a key, or the first message of a key that differs.
    """
    fa, fb = _files(Path(a)), _files(Path(b))
    out = [f"{name}: only in {a}" for name in sorted(set(fa) - set(fb))]
    out += [f"{name}: only in {b}" for name in sorted(set(fb) - set(fa))]
    for name in sorted(set(fa) & set(fb)):
        pa, pb = keyed_payloads(fa[name]), keyed_payloads(fb[name])
        for key in sorted(set(pa) | set(pb)):
            la, lb = pa.get(key, []), pb.get(key, [])
            if len(la) != len(lb):
                out.append(f"{name}: {key}: {len(la)} against {len(lb)} message(s)")
                continue
            first = next((i for i, (x, y) in enumerate(zip(la, lb, strict=True)) if x != y), None)
            if first is not None:
                out.append(f"{name}: {key}: message {first} differs")
        if len(out) >= limit:
            break
    return out[:limit]
