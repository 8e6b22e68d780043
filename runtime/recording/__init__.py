"""Recorded sessions as MCAP files: the writer the recorder node uses, the reader for the rest.

Modules: :mod:`~runtime.recording.format` (layout constants, header peeking, JSON Schemas,
metadata), :mod:`~runtime.recording.writer` (:class:`SessionWriter`),
:mod:`~runtime.recording.reader` (:func:`read_session`, :func:`list_sessions`),
:mod:`~runtime.recording.scanner` (footer-less recovery),
:mod:`~runtime.recording.demonstrations` (recordings -> planner demonstrations).
May import :mod:`runtime.bus` (messages, keys) and :mod:`runtime.planning`; never a node,
the launcher or the CLI.

One file per demonstration (or one for a whole run), written with the ``mcap`` package and
readable by any MCAP tool. Pure core: no Zenoh session here (the recorder node is the shell,
:mod:`runtime.nodes.recorder`).

File layout
-----------
- Header: profile ``""`` (none), library ``lfd-recorder/<lfd version> mcap-python/<version>``.
- Metadata record ``lfd.session`` (:data:`SESSION_METADATA`), written and flushed when the
  file is opened: task, demonstration index, initial condition, the launch config (TOML text
  and the resolved JSON), versions of lfd/zenoh/mcap/msgspec/python, the node name, the key
  prefix and the recorded key expressions, the start wall-clock time (ns since the epoch and
  ISO 8601 UTC) and the matching ``time.monotonic_ns()``. MCAP metadata maps strings to
  strings: **every value is JSON text** (a string is stored quoted), decoded back by
  :func:`read_session`.
- One Schema per message kind: name = the kind (``master_pose``, ...), encoding
  ``jsonschema``, data = a JSON Schema of the msgpack map generated from the message class's
  types by ``msgspec.json.schema`` (:func:`message_schema`). ``jsonschema`` is a well-known
  schema encoding of the MCAP registry; msgpack is self-describing, so the schema documents
  rather than drives decoding. A key whose payloads are not messages gets no schema (schema
  id 0).
- One Channel per concrete key (topic = the full key, e.g. ``lfd/master/right/measured_cp``),
  message encoding ``msgpack``, channel metadata ``{"kind": KIND}``.
- Messages: the payload bytes exactly as received; ``log_time`` = reception time
  (``time.monotonic_ns()`` in the recorder's callback); ``publish_time`` = the message's own
  ``stamp_ns`` when its header peeks as a message (:func:`peek_header`), else ``log_time``;
  ``sequence`` = the message's ``seq`` modulo 2**32 (0 when it has none).
- Metadata record ``lfd.session_end`` (:data:`END_METADATA`) when the file is closed cleanly:
  ``outcome`` (``completed``, ``aborted``, ``interrupted``, ``stopped``, ``error``), end
  times, message counts per key, free ``detail``.
- Then the usual MCAP summary (schemas, channels, statistics, chunk and metadata indexes) and
  footer.

Times
-----
``log_time`` and ``publish_time`` are ``CLOCK_MONOTONIC`` nanoseconds of the host (the
protocol's ``stamp_ns`` clock), not Unix time: MCAP viewers show them as dates in 1970. The
``lfd.session`` metadata has ``start_wall_time_ns`` and ``start_monotonic_ns`` taken together,
so ``wall = t - start_monotonic_ns + start_wall_time_ns``.

Crash safety
------------
Messages go into chunks (uncompressed by default) that :meth:`SessionWriter.maybe_flush`
closes and hands to the OS at least every ``flush_interval_s`` (50 ms): a ``kill -9`` of the
writer loses at most what arrived since the last flush. ``fsync_interval_s > 0`` also fsyncs
at that interval (power-loss safety; the OS flush alone survives a killed process).
The reader needs no footer: when the file has no valid footer/summary (crash, truncation) it
scans the records from the start and recovers every complete message, including the complete
message records inside a truncated uncompressed chunk (:attr:`RecordedSession.recovered`
tells; a complete chunk whose CRC does not match is skipped and counted). With lz4 a cut
chunk is recovered as far as its complete lz4 blocks go.

Chunked or not (``tools/bench_recorder.py --count 200000``, 2 shared cores): both recover
every complete message before a cut (tested at random offsets). Unchunked records write
~15 % faster (4.2 vs 5.0 us per MasterPose, 195 vs 211 bytes per message; a recorder node
on the bus 92 000 vs 79 000 messages/s) and read linearly; chunked files carry the chunk and
message indexes that MCAP tools use to seek and filter by topic, and are the only layout
that can be compressed (lz4: 48 bytes per message). The default is chunked, uncompressed:
the system's real rates (a few kHz) are far below either limit; ``chunked=False`` is there
for raw throughput.

Reading
-------
``read_session(path)`` -> :class:`RecordedSession` (``metadata``, ``messages()``,
``decoded()``, ``counts``, ``duration_s``, ``recovered``, ``key_stats()``);
``list_sessions(folder)`` for a folder of demonstrations. A complete file is read through the
``mcap`` package's own :class:`~mcap.reader.SeekingReader`; a recovered one by this module's
record scanner.
"""

from runtime.recording.format import (
    END_METADATA,
    FOLDER_FILE,
    FORMAT,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    SESSION_METADATA,
    RecordingError,
    claim_folder,
    decode_metadata,
    encode_metadata,
    folder_task,
    make_session_metadata,
    message_schema,
    peek_header,
    software_versions,
)
from runtime.recording.reader import (
    DecodedMessage,
    KeyStats,
    RecordedMessage,
    RecordedSession,
    list_sessions,
    read_session,
)
from runtime.recording.writer import SessionWriter

__all__ = [
    "END_METADATA",
    "FOLDER_FILE",
    "FORMAT",
    "MESSAGE_ENCODING",
    "SCHEMA_ENCODING",
    "SESSION_METADATA",
    "DecodedMessage",
    "KeyStats",
    "RecordedMessage",
    "RecordedSession",
    "RecordingError",
    "SessionWriter",
    "claim_folder",
    "decode_metadata",
    "encode_metadata",
    "folder_task",
    "list_sessions",
    "make_session_metadata",
    "message_schema",
    "peek_header",
    "read_session",
    "software_versions",
]
