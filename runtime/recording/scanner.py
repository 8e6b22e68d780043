"""The MCAP record scanner: recovers every complete message of a file without a valid
footer (crash, truncation)."""

from __future__ import annotations

import dataclasses
import io
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, Header, Metadata

from runtime.recording.format import RecordingError

MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 4, 5, 6
_OP_METADATA, _OP_DATA_END = 0x0C, 0x0F
_FOOTER_SIZE = 1 + 8 + 20  # opcode, length, summary_start, summary_offset_start, crc


@dataclass
class Scan:
    """What one pass over the records found (payloads are not kept)."""

    header: Header | None = None
    metadata: dict[str, dict[str, str]] = dataclasses.field(default_factory=dict)
    channels: dict[int, Channel] = dataclasses.field(default_factory=dict)
    counts: dict[str, int] = dataclasses.field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    corrupt_chunks: int = 0
    truncated_at: int | None = None
    complete: bool = False


def check_file(path: Path) -> tuple[int, bool]:
    """(size, has a valid footer); RecordingError for a missing, empty or non-MCAP file."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
            complete = size >= 2 * len(MAGIC) + _FOOTER_SIZE and _valid_footer(f, size)
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise RecordingError(f"{path}: is a folder, not an MCAP file") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if size == 0:
        raise RecordingError(f"{path}: empty file (0 bytes), not an MCAP recording")
    if head != MAGIC:
        if MAGIC.startswith(head):
            raise RecordingError(f"{path}: truncated MCAP file ({size} bytes, not even a header)")
        raise RecordingError(
            f"{path}: not an MCAP file (starts with {head[:8].hex(' ')}, "
            f"expected the MCAP magic {MAGIC.hex(' ')})"
        )
    return size, complete


def _valid_footer(f: IO[bytes], size: int) -> bool:
    """The file ends with a footer and the magic, and the summary CRC (if any) matches."""
    f.seek(size - len(MAGIC) - _FOOTER_SIZE)
    tail = f.read(_FOOTER_SIZE + len(MAGIC))
    if tail[-len(MAGIC) :] != MAGIC or tail[0] != _OP_FOOTER:
        return False
    length, summary_start, summary_offset_start, crc = struct.unpack_from("<QQQI", tail, 1)
    footer_at = size - len(MAGIC) - _FOOTER_SIZE
    if length != 20 or summary_start > footer_at or summary_offset_start > footer_at:
        return False
    if summary_start and summary_start < len(MAGIC):
        return False
    if crc:
        f.seek(summary_start or footer_at)
        data = f.read(footer_at - (summary_start or footer_at))
        head = struct.pack("<BQQQ", _OP_FOOTER, 20, summary_start, summary_offset_start)
        if zlib.crc32(head, zlib.crc32(data)) != crc:
            return False
    return True


def iter_records(path: Path, scan: Scan) -> Iterator[tuple[int, int, int, bytes]]:
    """Scan the file's records from the start; yield (channel id, log, publish, payload).

    Fills ``scan`` with the header, metadata, channels, counts and times as it goes. Stops at
    the footer, at the first incomplete record (recording where: ``scan.truncated_at``) or
    at bytes that are not a record; a complete chunk whose CRC does not match is skipped
    (``scan.corrupt_chunks``); the complete messages of a truncated uncompressed (or lz4)
    chunk are recovered.
    """
    with open(path, "rb", buffering=1 << 20) as f:
        size = os.fstat(f.fileno()).st_size
        f.seek(len(MAGIC))
        pos = len(MAGIC)
        while pos < size:
            head = f.read(9)
            if len(head) < 9:
                scan.truncated_at = pos
                return
            opcode, length = struct.unpack("<BQ", head)
            if opcode == 0:
                scan.truncated_at = pos
                return
            if length > size - pos - 9:  # the record goes past the end: the file was cut
                scan.truncated_at = pos
                if opcode == _OP_CHUNK:
                    yield from _chunk_messages(memoryview(f.read()), scan, truncated=True)
                return
            body = memoryview(f.read(length))
            if opcode == _OP_MESSAGE:
                if length >= 22:
                    yield _message(body, scan)
            elif opcode == _OP_CHUNK:
                yield from _chunk_messages(body, scan, truncated=False)
            else:
                _other_record(opcode, body, scan)
                if opcode == _OP_FOOTER:
                    scan.complete = True
                    return
            pos += 9 + length
    scan.truncated_at = None if scan.complete else size


def _message(body: memoryview, scan: Scan) -> tuple[int, int, int, bytes]:
    cid, _seq, log_ns, pub_ns = struct.unpack_from("<HIQQ", body, 0)
    channel = scan.channels.get(cid)
    if channel is not None:
        topic = channel.topic
        scan.counts[topic] = scan.counts.get(topic, 0) + 1
        if scan.start_ns is None or log_ns < scan.start_ns:
            scan.start_ns = log_ns
        if scan.end_ns is None or log_ns > scan.end_ns:
            scan.end_ns = log_ns
    return cid, log_ns, pub_ns, bytes(body[22:])


def _other_record(opcode: int, body: memoryview, scan: Scan) -> None:
    if opcode not in (_OP_CHANNEL, _OP_HEADER, _OP_METADATA):
        return  # schemas, indexes, statistics, ...: nothing the reader needs from a scan
    stream = ReadDataStream(io.BytesIO(bytes(body)))
    try:
        if opcode == _OP_CHANNEL:
            channel = Channel.read(stream)
            scan.channels[channel.id] = channel
        elif opcode == _OP_HEADER:
            scan.header = Header.read(stream)
        elif opcode == _OP_METADATA:
            meta = Metadata.read(stream)
            scan.metadata.setdefault(meta.name, dict(meta.metadata))
    except (McapError, struct.error, UnicodeDecodeError):
        pass  # a damaged record of no interest for messages: skipped


def _chunk_messages(
    body: memoryview, scan: Scan, truncated: bool
) -> Iterator[tuple[int, int, int, bytes]]:
    try:
        _, _, _usize, crc, clen = struct.unpack_from("<QQQII", body, 0)
        at = 32
        compression = bytes(body[at : at + clen]).decode()
        at += clen
        (rlen,) = struct.unpack_from("<Q", body, at)
        at += 8
    except (struct.error, UnicodeDecodeError):
        return
    data = body[at : at + rlen]
    if compression == "lz4":
        data = _lz4_decompress(bytes(data), partial=truncated)
        if data is None:
            return
    elif compression:
        return  # zstd or unknown: not recoverable here
    if not truncated and crc and zlib.crc32(data) != crc:
        scan.corrupt_chunks += 1
        return
    data = memoryview(data)
    pos, size = 0, len(data)
    while pos + 9 <= size:
        opcode = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        end = pos + 9 + length
        if end > size or opcode == 0:
            return
        rec = data[pos + 9 : end]
        if opcode == _OP_MESSAGE and length >= 22:
            yield _message(rec, scan)
        elif opcode != _OP_MESSAGE:
            _other_record(opcode, rec, scan)
        pos = end


def _lz4_decompress(data: bytes, partial: bool) -> bytes | None:
    try:
        import lz4.frame
    except ImportError:
        return None
    try:
        if not partial:
            return lz4.frame.decompress(data)
        return lz4.frame.LZ4FrameDecompressor().decompress(data)
    except RuntimeError:
        return None
