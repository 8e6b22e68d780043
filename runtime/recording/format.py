"""The session file format: constants, payload header peeking, JSON Schemas per message kind,
and the ``lfd.session`` metadata (see :mod:`runtime.recording` for the layout)."""

from __future__ import annotations

import datetime
import json
import logging
import os
import platform
import struct
import time
from collections.abc import Iterable, Mapping
from functools import cache
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from runtime.bus.messages import message_types as _message_types

SESSION_METADATA = "lfd.session"
END_METADATA = "lfd.session_end"
FORMAT = "lfd.session/1"
MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
OUTCOMES = ("completed", "incomplete", "aborted", "interrupted", "stopped", "error")
COMPRESSIONS = ("none", "lz4")

_STAMP_MAX = 2**63
_log = logging.getLogger(__name__)


class RecordingError(ValueError):
    """A recording cannot be written or read; the message names the file."""


# ============================================================================================
# Peeking at a payload: kind, seq and stamp_ns without a full decode
# ============================================================================================


def peek_header(payload: bytes) -> tuple[str | None, int | None, int | None]:
    """The ``kind``, ``seq`` and ``stamp_ns`` of a message payload, cheaply.

    The common keys are written first and in this order by every encoder of the protocol
    (docs/protocol.md), so the fast path reads them at fixed places; a payload laid out
    otherwise is unpacked in full. Nothing is validated beyond the types of these three.

    Parameters
    ----------
    payload : bytes
        Any bytes.

    Returns
    -------
    (kind, seq, stamp_ns)
        Each None when absent or of the wrong type; all None when the payload is not a
        msgpack map. ``seq`` and ``stamp_ns`` are in [0, 2**63).
    """
    try:
        b0 = payload[0]
        if 0x80 <= b0 <= 0x8F:
            i = 1
        elif b0 == 0xDE:
            i = 3
        else:
            return _peek_slow(payload)
        if payload[i : i + 8] != b"\xa1v\x01\xa4kind":
            return _peek_slow(payload)
        i += 8
        h = payload[i]
        if 0xA0 <= h <= 0xBF:
            n, i = h - 0xA0, i + 1
        elif h == 0xD9:
            n, i = payload[i + 1], i + 2
        else:
            return _peek_slow(payload)
        kind = payload[i : i + n].decode()
        i += n
        if payload[i : i + 4] != b"\xa3seq":
            return _peek_slow(payload)
        seq, i = _read_uint(payload, i + 4)
        if seq is None or payload[i : i + 9] != b"\xa8stamp_ns":
            return _peek_slow(payload)
        stamp, _ = _read_uint(payload, i + 9)
        if stamp is None:
            return _peek_slow(payload)
        return kind, seq, stamp
    except (IndexError, UnicodeDecodeError, struct.error, TypeError):
        return _peek_slow(payload)


def _read_uint(b: bytes, i: int) -> tuple[int | None, int]:
    """A non-negative msgpack integer below 2**63 at ``b[i]`` and the index after it."""
    h = b[i]
    if h < 0x80:
        return h, i + 1
    if h == 0xCC:
        return b[i + 1], i + 2
    if h == 0xCD:
        return struct.unpack_from(">H", b, i + 1)[0], i + 3
    if h == 0xCE:
        return struct.unpack_from(">I", b, i + 1)[0], i + 5
    if h == 0xCF:
        v = struct.unpack_from(">Q", b, i + 1)[0]
        return (v if v < _STAMP_MAX else None), i + 9
    if h == 0xD3:
        v = struct.unpack_from(">q", b, i + 1)[0]
        return (v if v >= 0 else None), i + 9
    return None, i


class _Header(msgspec.Struct):
    """The three keys :func:`peek_header` reads, of any type (the rest is skipped)."""

    kind: Any = None
    seq: Any = None
    stamp_ns: Any = None


_HEADER = msgspec.msgpack.Decoder(_Header)


def _peek_slow(payload: bytes) -> tuple[str | None, int | None, int | None]:
    try:
        head = _HEADER.decode(payload)
    except (msgspec.MsgspecError, TypeError, ValueError, RecursionError):  # not a msgpack map,
        return None, None, None  # str keys, valid UTF-8; or nested too deep
    kind = head.kind
    return (
        kind if type(kind) is str else None,
        _count_or_none(head.seq),
        _count_or_none(head.stamp_ns),
    )


def _count_or_none(value: Any) -> int | None:
    return value if type(value) is int and 0 <= value < _STAMP_MAX else None


# ============================================================================================
# Schemas and metadata
# ============================================================================================


@cache
def message_schema(kind: str) -> bytes:
    """The JSON Schema (UTF-8 JSON) of the msgpack map of message ``kind``.

    Generated from the message class's types by :func:`msgspec.json.schema`, then reduced to
    what a viewer needs: JSON types, closed sets (``const``, ``enum``), patterns and required
    keys. Ranges, finiteness and fixed lengths are left to the decoder and docs/protocol.md.
    ``bin f64le`` fields (the trajectory arrays) have no JSON type and are described in words.

    Raises
    ------
    KeyError
        If ``kind`` is not a message kind.
    """
    cls = _message_types()[kind]
    defs = msgspec.json.schema(cls, schema_hook=_schema_hook).get("$defs", {})
    for name, d in defs.items():
        doc = (d.get("description") or name).strip().splitlines()[0]
        d["description"] = f"{doc} msgpack map, see docs/protocol.md."
    defs = _simplify(defs, in_properties=True)
    schema = {"$schema": "https://json-schema.org/draft/2020-12/schema", **defs.pop(cls.__name__)}
    if defs:  # nested messages (a PlanReply's trajectory), referenced as #/$defs/<class>
        schema["$defs"] = defs
    return json.dumps(schema, indent=None, separators=(",", ":")).encode()


_SCHEMA_DROPPED = frozenset({"default", "minimum", "maximum", "minItems", "maxItems"})


def _schema_hook(tp: Any) -> dict[str, Any]:
    if tp is np.ndarray:
        return {"description": "msgpack bin of little-endian float64 (or an array of numbers)"}
    raise NotImplementedError(f"no JSON Schema for {tp!r}")


def _simplify(node: Any, in_properties: bool = False) -> Any:
    """``node`` of a JSON Schema without bounds and defaults; a one-value ``enum`` becomes a
    ``const`` and a fixed-length tuple of one item type an array of that type."""
    if isinstance(node, list):
        return [_simplify(x) for x in node]
    if not isinstance(node, dict):
        return node
    if in_properties:  # keys are names here, not schema keywords
        return {k: _simplify(v) for k, v in node.items()}
    out = {
        k: _simplify(v, in_properties=k in ("properties", "$defs"))
        for k, v in node.items()
        if k not in _SCHEMA_DROPPED
    }
    enum = out.get("enum")
    if isinstance(enum, list) and len(enum) == 1:
        out["const"] = out.pop("enum")[0]
    items = out.get("prefixItems")
    if items and all(i == items[0] for i in items):
        del out["prefixItems"]
        out["items"] = items[0]
    return out


def encode_metadata(values: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata (str -> str) from JSON-able values: each value becomes JSON text.

    Raises
    ------
    RecordingError
        If a value is not JSON-able (NaN included) or a key is not a non-empty string.
    """
    out = {}
    for key, value in values.items():
        if not isinstance(key, str) or not key:
            raise RecordingError(f"metadata: keys must be non-empty strings, got {key!r}")
        try:
            out[key] = json.dumps(_jsonable(value), allow_nan=False, ensure_ascii=False)
        except (TypeError, ValueError) as exc:
            raise RecordingError(f"metadata[{key!r}]: not JSON-able: {exc}") from None
    return out


def decode_metadata(values: Mapping[str, str]) -> dict[str, Any]:
    """Inverse of :func:`encode_metadata`; a value that is not JSON stays the raw string."""
    out: dict[str, Any] = {}
    for key, text in values.items():
        try:
            out[key] = json.loads(text)
        except (TypeError, ValueError):
            out[key] = text
    return out


def _jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        return value.item()
    return value


@cache
def software_versions() -> dict[str, str]:
    """Versions of lfd (the ``lfd-surgical`` package), zenoh, mcap, msgspec and python."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name, dist in (
        ("lfd", "lfd-surgical"),
        ("zenoh", "eclipse-zenoh"),
        ("mcap", "mcap"),
        ("msgspec", "msgspec"),
    ):
        try:
            out[name] = version(dist)
        except PackageNotFoundError:
            out[name] = "unknown"
    out["python"] = platform.python_version()
    return out


def make_session_metadata(
    *,
    node: str = "",
    prefix: str = "",
    keys: Iterable[str] = (),
    mode: str = "demo",
    task: str = "",
    demo_index: int | None = None,
    initial_condition: Iterable[float] | None = None,
    detail: str = "",
    config_path: str | Path | None = None,
    config_resolved: Path | Mapping[str, Any] | None = None,
    params: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``lfd.session`` metadata of a new recording (values still Python objects).

    Parameters
    ----------
    node, prefix : str
        The recorder's node name and the key prefix.
    keys : iterable of str
        The recorded key expressions.
    mode : {"demo", "session"}
        One demonstration per file, or everything of a run.
    task, demo_index, initial_condition, detail
        From the ``demo_start`` SessionEvent; ``initial_condition`` has shape (K,).
    config_path : path or None
        The launch file; its text is stored under ``config_toml`` when readable.
    config_resolved : path, mapping or None
        The resolved launch config (``config.resolved.json`` of the launcher), stored under
        ``config`` as JSON.
    params : mapping or None
        The recorder's own parameters.
    extra : mapping or None
        Further JSON-able entries (win over the ones above).
    """
    wall_ns = time.time_ns()
    meta: dict[str, Any] = {
        "format": FORMAT,
        "mode": mode,
        "task": task,
        "demo_index": demo_index,
        "initial_condition": None if initial_condition is None else list(initial_condition),
        "detail": detail,
        "node": node,
        "prefix": prefix,
        "keys": list(keys),
        "host": platform.node(),
        "start_wall_time_ns": wall_ns,
        "start_wall_time": datetime.datetime.fromtimestamp(wall_ns / 1e9, datetime.UTC)
        .isoformat(timespec="milliseconds")
        .replace("+00:00", "Z"),
        "start_monotonic_ns": time.monotonic_ns(),
        "versions": software_versions(),
        "config_path": str(config_path) if config_path else "",
        "config_toml": _read_text(config_path),
        "config": _read_json(config_resolved),
        "params": dict(params or {}),
    }
    meta.update(extra or {})
    return meta


def _read_text(path: str | Path | None) -> str:
    if not path:
        return ""
    try:
        return Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return ""


def _read_json(source: Path | Mapping[str, Any] | None) -> Any:
    if source is None or isinstance(source, Mapping):
        return dict(source) if source is not None else None
    try:
        return json.loads(Path(source).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


# ============================================================================================
# Writing
# ============================================================================================


# ============================================================================================
# The folder's owner task
# ============================================================================================

FOLDER_FILE = "lfd-recordings.json"
"""At the root of a recordings folder: ``{"format", "task"}``, the one task it holds."""


def folder_task(folder: str | Path) -> str | None:
    """The task a recordings folder belongs to (its :data:`FOLDER_FILE`), None if unclaimed.

    Raises
    ------
    RecordingError
        If the file exists but is not a JSON object with a string ``task``.
    """
    path = Path(folder) / FOLDER_FILE
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise RecordingError(f"{path}: unreadable folder metadata: {exc}") from None
    task = data.get("task") if isinstance(data, dict) else None
    if not isinstance(task, str) or not task:
        raise RecordingError(f"{path}: expected a JSON object with a non-empty 'task'")
    return task


def claim_folder(folder: str | Path, task: str) -> None:
    """Make ``folder`` the recordings folder of ``task``, or check that it already is.

    Raises
    ------
    RecordingError
        If the folder belongs to another task (recording it there would mix the two), naming
        both; or the metadata cannot be read or written.
    """
    owner = folder_task(folder)
    if owner == task:
        return
    path = Path(folder) / FOLDER_FILE
    if owner is not None:
        raise RecordingError(
            f"{folder} holds recordings of task {owner!r} ({path}); record {task!r} in "
            "another folder"
        )
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{FOLDER_FILE}.{os.getpid()}")
        tmp.write_text(json.dumps({"format": FORMAT, "task": task}) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        raise RecordingError(f"{path}: cannot write: {exc.strerror or exc}") from None
