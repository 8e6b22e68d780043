"""Recorded sessions (runtime.recording): real MCAP files written and read back, in this
process and in a fresh one, truncated at random offsets, with metadata, and bad files."""

from __future__ import annotations

import hashlib
import json
import random
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import pytest
from mcap.reader import make_reader

from runtime.bus.keys import Keys
from runtime.bus.messages import (
    MasterPose,
    SessionEvent,
    Setpoint,
    SlaveState,
    encode,
    message_types,
)
from runtime.recording import (
    END_METADATA,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    SESSION_METADATA,
    RecordingError,
    SessionWriter,
    decode_metadata,
    encode_metadata,
    list_sessions,
    make_session_metadata,
    message_schema,
    peek_header,
    read_session,
)

REPO = Path(__file__).resolve().parents[2]
K = Keys("lfd")
RAW_KEY = "lfd/bench/raw"  # not a protocol key; carries bytes that are no message


def _payloads(n: int) -> list[tuple[str, bytes, int, int | None]]:
    """``n`` (key, payload, log_time_ns, stamp_ns or None) over four keys, one of them raw."""
    out = []
    for i in range(n):
        log_ns = 1_000_000 + 1000 * i
        stamp = 500_000 + 997 * i
        which = i % 4
        if which == 0:
            msg = MasterPose(arm="right", position=(i * 1e-5, 0.0, 0.01), grip=0.1)
            key = K.master_measured_cp("right")
        elif which == 1:
            msg = Setpoint(arm="left", position=(0.0, i * 1e-5, 0.02), source="teleop")
            key = K.slave_servo_cp("left")
        elif which == 2:
            msg = SlaveState(
                arm="right",
                position=(0.0, 0.0, i * 1e-5),
                joint_positions=(0.1, 0.2, 0.03),
                setpoint_position=(0.0, 0.0, 0.0),
            )
            key = K.slave_measured_cp("right")
        else:
            out.append((RAW_KEY, bytes([i % 251]) * (1 + i % 7) + b"\xc1", log_ns, None))
            continue
        out.append((key, encode(msg.stamped(i // 4, stamp)), log_ns, stamp))
    return out


def _write(path: Path, items: list, meta: dict | None = None, flush_every: int = 50, **kw) -> None:
    with SessionWriter(path, meta or {"task": "t"}, keys=K, **kw) as w:
        for j, (key, payload, log_ns, _) in enumerate(items):
            w.write(key, payload, log_ns)
            if j % flush_every == flush_every - 1:
                w.flush()


def _expected(items: list) -> list[tuple[str, int, int, bytes]]:
    return [(k, log, log if stamp is None else stamp, p) for k, p, log, stamp in items]


READER_SCRIPT = """
import hashlib, json, sys
from runtime.recording import read_session
s = read_session(sys.argv[1])
h = hashlib.sha256()
for key, log_ns, pub_ns, payload in s.messages():
    h.update(f"{key}|{log_ns}|{pub_ns}|".encode() + payload)
print(json.dumps({"digest": h.hexdigest(), "counts": s.counts, "metadata": s.metadata,
                  "recovered": s.recovered, "n_decoded": sum(1 for _ in s.decoded())}))
"""


def _digest(records: list[tuple[str, int, int, bytes]]) -> str:
    h = hashlib.sha256()
    for key, log_ns, pub_ns, payload in records:
        h.update(f"{key}|{log_ns}|{pub_ns}|".encode() + payload)
    return h.hexdigest()


@pytest.mark.parametrize("chunked", [True, False])
def test_round_trip_read_back_in_a_fresh_process(tmp_path: Path, chunked: bool) -> None:
    items = _payloads(4000)
    meta = make_session_metadata(
        node="rec", prefix="lfd", keys=["lfd/**"], task="looping_two_arms", demo_index=2,
        initial_condition=[0.01, -0.02, 0.03],
    )  # fmt: skip
    path = tmp_path / "demo_002.mcap"
    _write(path, items, meta, chunked=chunked)

    proc = subprocess.run(
        [sys.executable, "-c", READER_SCRIPT, str(path)],
        capture_output=True, text=True, timeout=60, cwd=REPO,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    assert got["digest"] == _digest(_expected(items))
    assert got["recovered"] is False
    assert got["counts"] == {RAW_KEY: 1000, **{k: 1000 for k, *_ in items[:3]}}
    assert got["n_decoded"] == 3000  # the raw key's payloads are no messages
    assert got["metadata"]["task"] == "looping_two_arms"
    assert got["metadata"]["demo_index"] == 2
    assert got["metadata"]["initial_condition"] == [0.01, -0.02, 0.03]

    # The same through `lfd inspect --json`, also in a fresh process.
    proc = subprocess.run(
        [sys.executable, "-m", "runtime.cli.main", "inspect", "--json", str(path)],
        capture_output=True, text=True, timeout=60, cwd=REPO,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    (session,) = json.loads(proc.stdout)["sessions"]
    assert session["recovered"] is False and session["outcome"] == "completed"
    assert session["message_count"] == 4000
    assert session["keys"][K.master_measured_cp("right")]["kind"] == "master_pose"
    assert session["keys"][RAW_KEY]["kind"] == ""
    # 1000 messages 4 us apart on each key: (1000 - 1) / 3.996 ms
    assert session["keys"][RAW_KEY]["rate_hz"] == pytest.approx(999 / 3.996e-3)
    assert session["duration_s"] == pytest.approx(3999 * 1e-6)


def test_the_file_is_standard_mcap_for_the_mcap_reader(tmp_path: Path) -> None:
    items = _payloads(400)
    path = tmp_path / "s.mcap"
    _write(path, items)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 400
        assert len(summary.chunk_indexes) >= 8  # a chunk per flush
        channels = {c.topic: c for c in summary.channels.values()}
        assert {c.message_encoding for c in channels.values()} == {MESSAGE_ENCODING}
        schema = summary.schemas[channels[K.slave_servo_cp("left")].schema_id]
        assert (schema.name, schema.encoding) == ("setpoint", SCHEMA_ENCODING)
        assert json.loads(schema.data)["title"] == "Setpoint"
        assert channels[RAW_KEY].schema_id == 0  # no message, no schema
        names = [m.name for m in reader.iter_metadata()]
        assert names == [SESSION_METADATA, END_METADATA]
        msgs = [(c.topic, m.log_time, m.publish_time, m.data) for _, c, m in reader.iter_messages()]
    assert msgs == _expected(items)


@pytest.mark.parametrize("chunked", [True, False])
def test_truncated_file_recovers_every_complete_message_before_the_cut(
    tmp_path: Path, chunked: bool
) -> None:
    items = _payloads(600)
    full = tmp_path / "full.mcap"
    _write(full, items, chunked=chunked, flush_every=37)
    data = full.read_bytes()
    # Where each message record ends in the file: its fixed fields + payload are unique.
    ends = []
    for _key, payload, log_ns, stamp in items:
        seq = 0 if stamp is None else msgpack.unpackb(payload)["seq"]
        tail = struct.pack("<IQQ", seq, log_ns, log_ns if stamp is None else stamp) + payload
        at = data.find(tail)
        assert at > 0 and data.find(tail, at + 1) < 0
        ends.append(at + len(tail))
    assert ends == sorted(ends)  # file order is write order

    rng = random.Random(1234)
    cuts = sorted({8, 9, 100, len(data) - 1, len(data) - 8, *ends[:3], ends[-1]})
    cuts += [rng.randrange(8, len(data)) for _ in range(40)]
    expected_all = _expected(items)
    cut_path = tmp_path / "cut.mcap"
    for cut in cuts:
        cut_path.write_bytes(data[:cut])
        session = read_session(cut_path)
        got = list(session.messages())
        n_complete = sum(1 for e in ends if e <= cut)
        assert session.recovered, cut
        assert got == expected_all[:n_complete], f"cut at {cut} of {len(data)}"
        assert session.message_count == n_complete
        if cut >= 200:  # the metadata record is written first
            assert session.metadata == {"task": "t"}
        if n_complete:
            assert session.start_ns == items[0][2]
            assert session.end_ns == items[n_complete - 1][2]


def test_lz4_chunks_round_trip_and_a_truncated_file_keeps_its_complete_chunks(
    tmp_path: Path,
) -> None:
    items = _payloads(500)
    path = tmp_path / "lz4.mcap"
    _write(path, items, compression="lz4", flush_every=100)
    assert list(read_session(path).messages()) == _expected(items)
    data = path.read_bytes()
    assert len(data) < sum(len(p) for _, p, *_ in items)  # compressed
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 5])
    got = list(read_session(cut).messages())
    # At most the chunk being cut (100 messages) is lost; what is read is a prefix.
    assert 200 <= len(got) <= 300
    assert got == _expected(items)[: len(got)]


def test_a_flushed_file_copied_mid_write_holds_everything_before_the_flush(tmp_path: Path) -> None:
    """What a kill -9 leaves: the bytes on disk at that moment, without footer."""
    items = _payloads(300)
    path = tmp_path / "live.mcap"
    w = SessionWriter(path, {"task": "live"}, keys=K, flush_interval_s=0.05)
    t0 = w.last_flush_ns
    for j, (key, payload, log_ns, _) in enumerate(items[:200]):
        w.write(key, payload, log_ns)
        assert not w.maybe_flush(t0 + 1000 * j)  # well within the interval: no flush
    assert w.maybe_flush(t0 + 50_000_000)  # the interval has elapsed
    assert w.last_flush_ns == t0 + 50_000_000
    for key, payload, log_ns, _ in items[200:]:
        w.write(key, payload, log_ns)  # not flushed: may be lost
    crashed = tmp_path / "crashed.mcap"
    shutil.copyfile(path, crashed)
    w.close()
    session = read_session(crashed)
    assert session.recovered and session.outcome == "incomplete"
    got = list(session.messages())
    assert got[:200] == _expected(items)[:200]
    assert got == _expected(items)[: len(got)]
    assert session.metadata == {"task": "live"}
    complete = read_session(path)
    assert not complete.recovered and complete.message_count == 300


def test_scan_and_index_paths_agree_on_a_complete_file(tmp_path: Path) -> None:
    items = _payloads(800)
    path = tmp_path / "s.mcap"
    _write(path, items)
    indexed, scanned = read_session(path), read_session(path, scan=True)
    assert not indexed.recovered and not scanned.recovered
    assert list(indexed.messages()) == list(scanned.messages())
    assert indexed.counts == scanned.counts
    assert (indexed.start_ns, indexed.end_ns) == (scanned.start_ns, scanned.end_ns)
    assert indexed.metadata == scanned.metadata
    assert indexed.end_metadata == scanned.end_metadata
    assert indexed.end_metadata["counts"] == indexed.counts


def test_metadata_round_trip(tmp_path: Path) -> None:
    config = '[system]\nname = "teleop"\n\n[nodes.rec]\nkind = "recorder"  # ünïcode\n'
    config_path = tmp_path / "teleop.toml"
    config_path.write_text(config, encoding="utf-8")
    meta = make_session_metadata(
        node="rec", prefix="lfd/run1", keys=["lfd/run1/**"], task="touch_and_return",
        demo_index=7, initial_condition=(0.5, -0.25, 1e-9), detail="second try",
        config_path=config_path, config_resolved={"nodes": {"rec": {"kind": "recorder"}}},
        params={"flush_interval_s": 0.05, "keys": ["**"]}, extra={"nested": {"a": [1, None]}},
    )  # fmt: skip
    path = tmp_path / "m.mcap"
    with SessionWriter(path, meta) as w:
        w.write("lfd/run1/session/event", encode(SessionEvent(event="demo_start")), 5)
    got = read_session(path).metadata
    assert got == json.loads(json.dumps(meta))  # tuples became lists, nothing else changed
    assert got["config_toml"] == config
    assert got["versions"]["mcap"] and got["versions"]["zenoh"] and got["versions"]["python"]
    assert got["start_wall_time"].endswith("Z")
    # Encoding: JSON text per value; a foreign non-JSON value stays a string.
    assert encode_metadata({"a": "x", "b": 1}) == {"a": '"x"', "b": "1"}
    assert decode_metadata({"a": '"x"', "b": "1", "c": "not json"}) == {
        "a": "x",
        "b": 1,
        "c": "not json",
    }
    with pytest.raises(RecordingError, match=r"metadata\['x'\]: not JSON-able"):
        encode_metadata({"x": float("nan")})


def test_decoded_uses_the_declared_type_and_counts_invalid_payloads(tmp_path: Path) -> None:
    path = tmp_path / "d.mcap"
    pose = MasterPose(arm="left", position=(0.1, 0.2, 0.3)).stamped(4, 123)
    wrong = Setpoint(arm="left", position=(0.0, 0.0, 0.0)).stamped(0, 124)
    meta = make_session_metadata(prefix="lfd")
    with SessionWriter(path, meta, keys=K) as w:
        w.write(K.master_measured_cp("left"), encode(pose), 1000)
        w.write(K.master_measured_cp("left"), encode(wrong), 1001)  # wrong kind on this key
        w.write(K.master_measured_cp("left"), b"\x93\x01", 1002)  # not msgpack (truncated)
    session = read_session(path)
    decoded = list(session.decoded())
    assert [d.message for d in decoded] == [pose]
    assert decoded[0].publish_time_ns == 123 and decoded[0].log_time_ns == 1000
    assert session.rejects.by_reason() == {"wrong_kind": 1, "not_msgpack": 1}
    with pytest.raises(RecordingError, match=r"d\.mcap: message at log time 1001 .*wrong_kind"):
        list(session.decoded(on_error="raise"))


def test_messages_filtered_by_key_expression(tmp_path: Path) -> None:
    items = _payloads(40)
    path = tmp_path / "f.mcap"
    _write(path, items)
    session = read_session(path)
    slave = list(session.messages("lfd/slave/**"))
    assert {m.key for m in slave} == {K.slave_servo_cp("left"), K.slave_measured_cp("right")}
    assert len(slave) == 20
    assert [m.key for m in session.messages(["lfd/bench/*"])] == [RAW_KEY] * 10
    with pytest.raises(ValueError, match="invalid key expression"):
        list(session.messages("lfd//x"))


def test_bad_files_give_errors_naming_the_file(tmp_path: Path) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError, match=r"empty\.mcap: empty file"):
        read_session(empty)
    text = tmp_path / "notes.mcap"
    text.write_text("hello, this is not a recording\n")
    with pytest.raises(RecordingError, match=r"notes\.mcap: not an MCAP file"):
        read_session(text)
    stub = tmp_path / "stub.mcap"
    stub.write_bytes(b"\x89MCA")
    with pytest.raises(RecordingError, match=r"stub\.mcap: truncated MCAP file"):
        read_session(stub)
    with pytest.raises(RecordingError, match=r"missing\.mcap: no such file"):
        read_session(tmp_path / "missing.mcap")
    with pytest.raises(RecordingError, match="is a folder"):
        read_session(tmp_path)

    good = tmp_path / "good.mcap"
    _write(good, _payloads(8))
    with pytest.raises(RecordingError, match=r"empty\.mcap"):
        list_sessions(tmp_path)
    assert [s.path.name for s in list_sessions(tmp_path, on_error="skip")] == ["good.mcap"]
    assert [s.path.name for s in list_sessions(good)] == ["good.mcap"]
    with pytest.raises(RecordingError, match="no such folder"):
        list_sessions(tmp_path / "nowhere")


def test_writer_never_overwrites_unless_asked(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "x.mcap"
    _write(path, _payloads(4))
    with pytest.raises(RecordingError, match=r"x\.mcap: already exists"):
        SessionWriter(path)
    _write(path, _payloads(8), overwrite=True)
    assert read_session(path).message_count == 8
    with pytest.raises(RecordingError, match="compression"):
        SessionWriter(tmp_path / "y.mcap", compression="zstd")


def test_peek_header_reads_kind_seq_and_stamp() -> None:
    pose = MasterPose(arm="right", position=(0.0, 0.0, 0.0))
    for seq, stamp in [(0, 0), (7, 1234567890), (2**32 + 5, 2**63 - 1), (200, 70000)]:
        assert peek_header(encode(pose.stamped(seq, stamp))) == ("master_pose", seq, stamp)
    # Another key order (allowed by the protocol): the slow path finds them.
    other = msgpack.packb({"stamp_ns": 9, "kind": "setpoint", "v": 1, "seq": 3, "arm": "left"})
    assert peek_header(other) == ("setpoint", 3, 9)
    assert peek_header(msgpack.packb({"v": 1, "kind": "x", "seq": -1, "stamp_ns": 5})) == (
        "x",
        None,
        5,
    )
    assert peek_header(msgpack.packb({"v": 1, "kind": "x", "seq": 1, "stamp_ns": True})) == (
        "x",
        1,
        None,
    )
    for junk in [b"", b"\x00", b"\xc1\xc1", b"\x81\xa1v", msgpack.packb([1, 2]), bytes(100)]:
        assert peek_header(junk) == (None, None, None)
    # Nested deeper than msgspec recurses (a RecursionError, which killed the recorder).
    deep = b"\x81\xa4kind" + b"\x91" * 100_000 + b"\x00"
    assert peek_header(deep) == (None, None, None)
    assert peek_header(b"\x91" * 100_000) == (None, None, None)
    rng = random.Random(0)
    for _ in range(2000):  # never raises, whatever the bytes
        blob = bytes(rng.randrange(256) for _ in range(rng.randrange(40)))
        peek_header(blob)
        peek_header(encode(pose)[: rng.randrange(1, 160)])


def test_publish_time_is_the_stamp_or_the_reception_time(tmp_path: Path) -> None:
    path = tmp_path / "p.mcap"
    with SessionWriter(path, keys=K) as w:
        pose = MasterPose(arm="right", position=(0.0, 0.0, 0.0)).stamped(3, 42)
        w.write(K.master_measured_cp("right"), encode(pose), 100)
        w.write(RAW_KEY, b"\xff", 200)
    (a, b) = list(read_session(path).messages())
    assert (a.log_time_ns, a.publish_time_ns) == (100, 42)
    assert (b.log_time_ns, b.publish_time_ns) == (200, 200)
    with open(path, "rb") as f:
        seqs = [m.sequence for _, _, m in make_reader(f).iter_messages()]
    assert seqs == [3, 0]


def test_every_message_kind_has_a_json_schema_covering_its_wire_map() -> None:
    pose = MasterPose(arm="right", position=(0.0, 0.0, 0.0))
    wire = msgpack.unpackb(encode(pose))
    schema = json.loads(message_schema("master_pose"))
    assert set(wire) | {"tick"} == set(schema["properties"])  # tick: simulated time only
    assert set(msgpack.unpackb(encode(pose.stamped(0, 0, 7)))) == set(schema["properties"])
    assert set(schema["required"]) == {"v", "kind", "seq", "stamp_ns", "arm", "position"}
    assert schema["properties"]["position"] == {"type": "array", "items": {"type": "number"}}
    for kind in message_types():
        s = json.loads(message_schema(kind))
        assert s["properties"]["kind"] == {"const": kind}
        assert s["type"] == "object"
    optional = json.loads(message_schema("session_event"))["properties"]["demo_index"]
    assert optional == {"anyOf": [{"type": "integer"}, {"type": "null"}]}


def test_a_corrupt_chunk_is_skipped_and_counted_when_scanning(tmp_path: Path) -> None:
    items = _payloads(300)
    path = tmp_path / "c.mcap"
    _write(path, items, flush_every=100)  # three chunks of 100 messages
    data = bytearray(path.read_bytes())
    at = data.find(items[150][1])  # a payload inside the second chunk
    data[at + 20] ^= 0xFF
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(bytes(data[:-10]))  # no footer: read by scanning
    session = read_session(cut)
    assert session.recovered and session.corrupt_chunks == 1
    assert list(session.messages()) == _expected(items[:100] + items[200:])


def test_lfd_inspect_text_and_json_over_a_folder(tmp_path: Path, capsys) -> None:
    import argparse

    from runtime.cli import inspect as inspect_cli

    folder = tmp_path / "sessions"
    meta = make_session_metadata(node="rec", prefix="lfd", task="touch_and_return", demo_index=0)
    _write(folder / "demo_000.mcap", _payloads(80), meta)
    data = (folder / "demo_000.mcap").read_bytes()
    (folder / "demo_001.mcap").write_bytes(data[: len(data) // 2])

    def run(*argv: str) -> tuple[int, str, str]:
        parser = argparse.ArgumentParser()
        inspect_cli.add_arguments(parser)
        code = inspect_cli.run(parser.parse_args(list(argv)))
        out, err = capsys.readouterr()
        return code, out, err

    code, out, err = run(str(folder))
    assert code == 0, err
    assert "demo_000.mcap" in out and "complete, outcome completed" in out
    assert "demo_001.mcap" in out and "RECOVERED" in out and "outcome incomplete" in out
    assert "task touch_and_return, demo 0" in out
    assert f"{K.master_measured_cp('right')}  master_pose" in out

    code, out, _ = run("--json", str(folder / "demo_001.mcap"))
    (s,) = json.loads(out)["sessions"]
    assert code == 0 and s["recovered"] is True and 0 < s["message_count"] < 80
    assert s["metadata"]["task"] == "touch_and_return"

    (folder / "junk.mcap").write_bytes(b"junk")
    code, out, err = run("--json", str(folder))
    assert code == 1
    assert len(json.loads(out)["sessions"]) == 2
    assert "junk.mcap: not an MCAP file" in err
    code, _, err = run(str(tmp_path / "nowhere"))
    assert code == 2 and "no such file or folder" in err


def _read_all(path: Path) -> tuple[int, str]:
    """Read ``path`` every way a user can; (messages read, "" or the RecordingError)."""
    try:
        session = read_session(path)
        n = sum(1 for _ in session.messages())
        sum(1 for _ in session.decoded())
        session.summary()
        return n, ""
    except RecordingError as exc:
        return -1, str(exc)


def _flip_bits(tmp_path: Path, n_flips: int, seed: int) -> None:
    items = _payloads(200)
    full = tmp_path / "full.mcap"
    _write(full, items, flush_every=60)
    data = full.read_bytes()
    rng = random.Random(seed)
    bad = tmp_path / "bad.mcap"
    errors = 0
    for i in range(n_flips):
        flipped = bytearray(data)
        at = rng.randrange(len(data))
        flipped[at] ^= 1 << rng.randrange(8)
        if i % 2:  # half of them also cut: read by scanning
            flipped = flipped[: rng.randrange(at + 1, len(data) + 1)]
        bad.write_bytes(bytes(flipped))
        t0 = time.monotonic()
        n, error = _read_all(bad)
        took = time.monotonic() - t0
        assert took < 10.0, f"flip at {at}: {took:.1f} s to read (a hang?)"
        if error:
            errors += 1
            assert "bad.mcap" in error, error  # the error names the file
        else:
            assert 0 <= n <= len(items)
    print(f"{n_flips} flipped files: {errors} clear errors, the others read")


def test_flipped_bits_anywhere_give_the_readable_part_or_a_clear_error(tmp_path: Path) -> None:
    """Issue 12: a damaged file is never a crash or a hang (one bit at random places)."""
    _flip_bits(tmp_path, 40, seed=12)


@pytest.mark.slow
def test_flipped_bits_many(tmp_path: Path) -> None:
    _flip_bits(tmp_path, 3000, seed=13)
