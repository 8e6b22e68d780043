"""Hostile inputs for the fuzz tests: payloads for a key, and mutated launch files.

Deterministic for a seed (``random.Random``). Every category of the issue: random bytes,
truncated msgpack, deep nesting, huge declared lengths, wrong types, NaN and infinity, arrays
of the wrong length, the wrong arm, the wrong kind. Import it from tests (the ``tests``
folder is on ``sys.path`` through ``tests/conftest.py``'s rootdir).
"""

from __future__ import annotations

import random
import struct
from collections.abc import Callable, Iterator
from typing import Any

import msgpack
import numpy as np

from runtime.bus.messages import (
    EmergencyStop,
    MasterPose,
    Message,
    PlannerSelect,
    PlanRequest,
    ReplayControl,
    SessionEvent,
    Setpoint,
    SlaveState,
    TrajectoryMsg,
    encode,
)

HUGE_HEADERS = (
    b"\xdd\xff\xff\xff\xff",  # array32 of 2**32 - 1 items
    b"\xdf\xff\xff\xff\xff",  # map32
    b"\xdb\xff\xff\xff\xff",  # str32
    b"\xc6\xff\xff\xff\xff",  # bin32
    b"\xc9\xff\xff\xff\xff\x01",  # ext32
)
WEIRD_VALUES: tuple[Any, ...] = (
    None, True, -1, 2**64 - 1, -(2**63), 1e308, "", "x" * 300, b"\x00\xff", [], {}, [1, "a"],
    {"a": {"b": {"c": 1}}}, float("nan"), float("inf"), float("-inf"),
)  # fmt: skip


def valid_example(msg_type: type[Message], arm: str = "right") -> Message:
    """A valid message of ``msg_type`` (the kinds nodes subscribe to)."""
    vec = (0.01, -0.02, 0.03)
    if msg_type is MasterPose:
        return MasterPose(arm=arm, position=vec)
    if msg_type is Setpoint:
        return Setpoint(arm=arm, position=vec)
    if msg_type is SlaveState:
        return SlaveState(
            arm=arm, position=vec, joint_positions=vec, joint_velocities=vec,
            setpoint_position=vec, operating_state="ENABLED",
        )  # fmt: skip
    if msg_type is TrajectoryMsg:
        states = np.linspace([0.0, 0.0, 0.0], [0.01, 0.0, 0.0], 5)
        return TrajectoryMsg(times=np.linspace(0.0, 1.0, 5), states=states, arms=("right",))
    if msg_type is EmergencyStop:
        return EmergencyStop(source="fuzz", reason="test")
    if msg_type is SessionEvent:
        return SessionEvent(event="demo_start", task="touch_and_return")
    if msg_type is ReplayControl:
        return ReplayControl(command="pause")
    if msg_type is PlanRequest:  # a task nobody serves: a valid request, refused at once
        return PlanRequest(request_id="fuzz", task="no_such_task", initial_condition=vec)
    if msg_type is PlannerSelect:  # likewise: no swap (no refit) for the valid ones
        return PlannerSelect(request_id="fuzz", planner="no_such_planner")
    raise ValueError(f"no example of {msg_type.__name__}")


def _as_map(msg: Message) -> dict[str, Any]:
    return msgpack.unpackb(encode(msg), raw=False)


def _pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _random_bytes(rng: random.Random, msg: Message) -> bytes:
    return rng.randbytes(rng.randrange(0, 96))


def _truncated(rng: random.Random, msg: Message) -> bytes:
    payload = encode(msg)
    return payload[: rng.randrange(0, len(payload))]


def _deep(rng: random.Random, msg: Message) -> bytes:
    depth = rng.choice((100, 1_000, 10_000, 100_000))
    opener = b"\x91" if rng.random() < 0.5 else b"\x81\xa1k"  # [[[...]]] or {"k": {...}}
    inner = _pack({**_as_map(msg), "position": None}) if rng.random() < 0.5 else b"\xc0"
    return opener * depth + inner


def _huge(rng: random.Random, msg: Message) -> bytes:
    header = rng.choice(HUGE_HEADERS)
    if rng.random() < 0.5:
        return header + rng.randbytes(rng.randrange(0, 16))
    obj = _as_map(msg)
    field = rng.choice(sorted(obj))
    body = _pack(obj)  # the chosen field's value becomes a huge declared container
    key = _pack(field)
    start = body.index(key) + len(key)
    value_len = len(_pack(obj[field]))
    return body[:start] + header + body[start + value_len :]


def _wrong_type(rng: random.Random, msg: Message) -> bytes:
    obj = _as_map(msg)
    field = rng.choice(sorted(obj))
    obj[field] = rng.choice(WEIRD_VALUES)
    return _pack(obj)


def _not_finite(rng: random.Random, msg: Message) -> bytes:
    obj = _as_map(msg)
    bad = rng.choice((float("nan"), float("inf"), float("-inf")))
    floats = [k for k, v in obj.items() if isinstance(v, list) and v and isinstance(v[0], float)]
    if floats:
        field = rng.choice(floats)
        vec = list(obj[field])
        vec[rng.randrange(len(vec))] = bad
        obj[field] = vec
    elif isinstance(obj.get("times"), bytes):  # trajectory: a NaN inside a bin array
        raw = bytearray(obj["times"])
        raw[:8] = struct.pack("<d", bad)
        obj["times"] = bytes(raw)
    else:
        obj["stamp_ns"] = bad
    return _pack(obj)


def _wrong_length(rng: random.Random, msg: Message) -> bytes:
    obj = _as_map(msg)
    arrays = [k for k, v in obj.items() if isinstance(v, list | bytes) and v]
    if not arrays:
        return _wrong_type(rng, msg)
    field = rng.choice(arrays)
    value = obj[field]
    n = rng.choice((0, 1, 2, 4, 5, 7, 10_000))
    obj[field] = b"\x00" * n if isinstance(value, bytes) else [0.5] * n
    return _pack(obj)


def _wrong_arm(rng: random.Random, msg: Message) -> bytes:
    obj = _as_map(msg)
    if "arm" in obj:
        obj["arm"] = rng.choice(("left" if obj["arm"] == "right" else "right", "middle", "", 1))
    else:
        obj["arms"] = rng.choice((["middle"], ["right", "right"], [], "right"))
    return _pack(obj)


def _wrong_kind(rng: random.Random, msg: Message) -> bytes:
    obj = _as_map(msg)
    obj["kind"] = rng.choice(("master_pose", "setpoint", "stats", "nope", "", 3))
    if obj["kind"] == msg.KIND:
        obj["kind"] = "heartbeat"
    obj["v"] = rng.choice((1, 1, 1, 2, 0, "1"))
    return _pack(obj)


CATEGORIES: dict[str, Callable[[random.Random, Message], bytes]] = {
    "random_bytes": _random_bytes,
    "truncated": _truncated,
    "deep_nesting": _deep,
    "huge_length": _huge,
    "wrong_type": _wrong_type,
    "not_finite": _not_finite,
    "wrong_length": _wrong_length,
    "wrong_arm": _wrong_arm,
    "wrong_kind": _wrong_kind,
}


def hostile_payloads(msg: Message, n: int, seed: int = 0) -> Iterator[tuple[str, bytes]]:
    """``n`` (category, payload) pairs built from the valid ``msg``, cycling the categories."""
    rng = random.Random(seed)
    names = list(CATEGORIES)
    for i in range(n):
        name = names[i % len(names)]
        yield name, CATEGORIES[name](rng, msg)


# -- launch files -----------------------------------------------------------------------------
_TOML_PIECES = (
    "[", "]", "[[", "]]", "=", '"', "'", '"""', "\n", "#", ".", ",", "{", "}", "nodes", "kind",
    "system", "zenoh", "launch", "listen", "tcp/0.0.0.0:0", "-1", "1e999", "nan", "inf",
    "true", "\x00", "\\u0000", "é", "\ud7ff", "🙂", "[nodes.a.b.c]", "a" * 200,
)  # fmt: skip


def mutated_launch_files(base: str, n: int, seed: int = 0) -> Iterator[str]:
    """``n`` mutations of the launch file ``base``: deleted, duplicated, inserted and replaced
    pieces of text, plus random text; many are invalid, some may stay valid."""
    rng = random.Random(seed)
    for _ in range(n):
        text = base
        for _ in range(rng.randrange(1, 6)):
            op = rng.randrange(5)
            at = rng.randrange(len(text) + 1)
            if op == 0:
                text = text[:at] + text[at + rng.randrange(1, 30) :]
            elif op == 1:
                text = text[:at] + rng.choice(_TOML_PIECES) + text[at:]
            elif op == 2:
                lines = text.splitlines(keepends=True)
                if lines:
                    i = rng.randrange(len(lines))
                    lines.insert(i, lines[i])
                text = "".join(lines)
            elif op == 3:
                text = "".join(rng.choice(_TOML_PIECES) for _ in range(rng.randrange(1, 40)))
            else:
                text = text[:at] + chr(rng.randrange(1, 0x2FFF)) + text[at:]
        yield text
