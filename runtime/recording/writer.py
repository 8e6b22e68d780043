"""The crash-safe MCAP session writer (see :mod:`runtime.recording` for the file layout)."""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from functools import cache
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, IndexType, Writer

from runtime.bus.keys import Keys
from runtime.bus.messages import message_types as _message_types
from runtime.recording.format import (
    COMPRESSIONS,
    END_METADATA,
    FORMAT,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    SESSION_METADATA,
    RecordingError,
    encode_metadata,
    message_schema,
    peek_header,
    software_versions,
)


class SessionWriter:
    """Write one recorded session (MCAP) message by message, crash-safe.

    Parameters
    ----------
    path : str or Path
        The file to create (its folder is created). An existing file is never overwritten
        unless ``overwrite``.
    metadata : mapping or None
        The ``lfd.session`` metadata (see :func:`make_session_metadata`), JSON-able values.
    chunked : bool
        True: messages go into chunks closed at every flush (indexed, the usual MCAP layout).
        False: unchunked message records.
    compression : {"none", "lz4"}
        Chunk compression. ``"none"`` lets a truncated last chunk be recovered message by
        message; with lz4 the whole last chunk (at most one flush interval) may be lost.
    chunk_size : int
        A chunk is also closed when it grows beyond this many bytes.
    flush_interval_s : float
        :meth:`maybe_flush` hands everything written to the OS after at most this long.
    fsync_interval_s : float
        If > 0, :meth:`maybe_flush` also fsyncs at this interval (power-loss safety).
    keys : Keys or None
        When given, a key's schema is the message type the protocol declares for it
        (:meth:`Keys.message_type`); otherwise (or for keys it does not know) the kind peeked
        from the first payload.
    overwrite : bool
        Replace an existing file.

    Raises
    ------
    RecordingError
        If the file exists (and not ``overwrite``) or cannot be created.
    """

    def __init__(
        self,
        path: str | Path,
        metadata: Mapping[str, Any] | None = None,
        *,
        chunked: bool = True,
        compression: str = "none",
        chunk_size: int = 4 * 2**20,
        flush_interval_s: float = 0.05,
        fsync_interval_s: float = 0.0,
        keys: Keys | None = None,
        overwrite: bool = False,
    ) -> None:
        self.path = Path(path)
        if compression not in COMPRESSIONS:
            raise RecordingError(
                f"{self.path}: compression: expected one of {COMPRESSIONS}, got {compression!r}"
            )
        if not flush_interval_s > 0 or fsync_interval_s < 0 or chunk_size < 1:
            raise RecordingError(
                f"{self.path}: need flush_interval_s > 0, fsync_interval_s >= 0, chunk_size >= 1"
                f" (got {flush_interval_s}, {fsync_interval_s}, {chunk_size})"
            )
        encoded_meta = encode_metadata(metadata or {"format": FORMAT})
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: IO[bytes] = open(self.path, "wb" if overwrite else "xb")  # noqa: SIM115
        except FileExistsError:
            raise RecordingError(f"{self.path}: already exists (not overwritten)") from None
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot create: {exc.strerror or exc}") from None
        self._writer = Writer(
            self._file,
            chunk_size=chunk_size,
            compression=CompressionType.LZ4 if compression == "lz4" else CompressionType.NONE,
            index_types=IndexType.ALL if chunked else IndexType.METADATA | IndexType.ATTACHMENT,
            use_chunking=chunked,
        )
        self.chunked = chunked
        self.compression = compression
        self.flush_interval_ns = int(flush_interval_s * 1e9)
        self.fsync_interval_ns = int(fsync_interval_s * 1e9)
        self.keys = keys
        self.counts: dict[str, int] = {}
        self.message_count = 0
        self.closed = False
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._dirty = False
        self._writer.start(profile="", library=_library())
        self._writer.add_metadata(SESSION_METADATA, encoded_meta)
        now = time.monotonic_ns()
        self._last_flush_ns = self._last_fsync_ns = now
        self.flush(fsync=self.fsync_interval_ns > 0)

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, exc_type: object, *_: object) -> None:
        if not self.closed:
            self.close({"outcome": "error" if exc_type else "completed"})

    def write(
        self,
        key: str,
        payload: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        sequence: int | None = None,
    ) -> None:
        """Append one message.

        Parameters
        ----------
        key : str
            The concrete key it arrived on (the channel topic).
        payload : bytes
            The bytes as received.
        log_time_ns : int
            Reception time, ``time.monotonic_ns()``.
        publish_time_ns, sequence : int or None
            Default: the payload's own ``stamp_ns`` and ``seq`` (:func:`peek_header`), else
            ``log_time_ns`` and 0.
        """
        channel = self._channels.get(key)
        if publish_time_ns is None or sequence is None or channel is None:
            kind, seq, stamp = peek_header(payload)
            if channel is None:
                channel = self._new_channel(key, kind)
            if publish_time_ns is None:
                publish_time_ns = log_time_ns if stamp is None else stamp
            if sequence is None:
                sequence = 0 if seq is None else seq & 0xFFFFFFFF
        self._writer.add_message(channel, log_time_ns, payload, publish_time_ns, sequence)
        self.counts[key] = self.counts.get(key, 0) + 1
        self.message_count += 1
        self._dirty = True

    def _new_channel(self, key: str, peeked_kind: str | None) -> int:
        declared = self.keys.message_type(key) if self.keys is not None else None
        kind = declared.KIND if declared is not None else peeked_kind
        if kind not in _message_types():
            kind = None
        schema_id = 0
        if kind is not None:
            schema_id = self._schemas.get(kind, 0)
            if not schema_id:
                schema_id = self._writer.register_schema(
                    kind, SCHEMA_ENCODING, message_schema(kind)
                )
                self._schemas[kind] = schema_id
        channel = self._writer.register_channel(
            key, MESSAGE_ENCODING, schema_id, {"kind": kind or ""}
        )
        self._channels[key] = channel
        return channel

    @property
    def last_flush_ns(self) -> int:
        """``time.monotonic_ns()`` (or the ``now_ns`` given) of the last interval flush."""
        return self._last_flush_ns

    def maybe_flush(self, now_ns: int | None = None) -> bool:
        """Flush (and fsync) if the interval has elapsed since the last; True if it flushed."""
        now = time.monotonic_ns() if now_ns is None else now_ns
        if now - self._last_flush_ns < self.flush_interval_ns:
            return False
        fsync = self.fsync_interval_ns > 0 and now - self._last_fsync_ns >= self.fsync_interval_ns
        if self._dirty or fsync:
            self.flush(fsync=fsync)
        self._last_flush_ns = now
        return True

    def flush(self, fsync: bool = False) -> None:
        """Close the open chunk and hand everything to the OS (``fsync``: to the disk)."""
        self._writer.flush()
        self._dirty = False
        if fsync:
            os.fsync(self._file.fileno())
            self._last_fsync_ns = time.monotonic_ns()

    def close(self, end_metadata: Mapping[str, Any] | None = None) -> Path:
        """Write the ``lfd.session_end`` metadata, the summary and the footer; close the file.

        ``end_metadata`` should hold ``outcome`` (one of :data:`OUTCOMES`); the end times and
        the counts per key are added. Idempotent; returns the path.
        """
        if self.closed:
            return self.path
        end: dict[str, Any] = {
            "outcome": "completed",
            "end_wall_time_ns": time.time_ns(),
            "end_monotonic_ns": time.monotonic_ns(),
            "message_count": self.message_count,
            "counts": dict(self.counts),
        }
        end.update(end_metadata or {})
        try:
            self._writer.add_metadata(END_METADATA, encode_metadata(end))
            self._writer.finish()
            self._file.flush()
            if self.fsync_interval_ns > 0:
                os.fsync(self._file.fileno())
        finally:
            self._file.close()
            self.closed = True
        return self.path


@cache
def _library() -> str:
    v = software_versions()
    return f"lfd-recorder/{v['lfd']} mcap-python/{v['mcap']}"


# ============================================================================================
# Reading
# ============================================================================================
