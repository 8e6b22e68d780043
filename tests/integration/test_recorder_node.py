"""The recorder node as a real process on loopback: one MCAP file per demonstration from the
session events, a kill -9 mid-demonstration loses at most the last 100 ms, malformed payloads
and events are survived, record-everything mode, clean exit on SIGTERM/SIGINT."""

from __future__ import annotations

import os
import random
import signal
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh
from node_procs import Bus, NodeProcess, wait_until

from runtime.bus.keys import Keys
from runtime.bus.messages import MasterPose, SessionEvent, Setpoint, SlaveState, Stats, encode
from runtime.recording import read_session

pytestmark = pytest.mark.timeout(90)


def _counter(stats: list[Stats], name: str) -> int:
    return stats[-1].counters.get(name, 0) if stats else 0


def _publisher(bus: Bus, key: str) -> zenoh.Publisher:
    """A publisher that blocks rather than drops when Zenoh's queue is full: on a loaded
    machine the default (drop after 1 ms) loses samples before they reach any subscriber."""
    return bus.session.declare_publisher(
        key, express=True, congestion_control=zenoh.CongestionControl.BLOCK
    )


def _event(event: str, seq: int, **kw: object) -> bytes:
    return encode(SessionEvent(event=event, **kw).stamped(seq))  # type: ignore[arg-type]


def test_two_demonstrations_give_two_files_with_counts_and_metadata(
    tmp_path: Path, bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    keys = Keys(bus.prefix)
    rec = start(
        "rec", "recorder"
    )  # defaults: everything under the prefix, one file per demonstration
    stats = bus.collect(keys.stats("rec"), Stats)
    ev = _publisher(bus, keys.session_event())
    pose = _publisher(bus, keys.master_measured_cp("right"))
    servo = _publisher(bus, keys.slave_servo_cp("left"))

    seq = 0
    plan = [(0, 50, 30, (0.01, 0.02, -0.03)), (1, 40, 0, (0.04, 0.0, 0.0))]
    for index, n_pose, n_servo, ic in plan:
        ev.put(_event("demo_start", 2 * index, task="touch_and_return", demo_index=index,
                      initial_condition=ic))  # fmt: skip
        for i in range(max(n_pose, n_servo)):
            if i < n_pose:
                pose.put(encode(MasterPose(arm="right", position=(i * 1e-3, 0, 0)).stamped(seq)))
                seq += 1
            if i < n_servo:
                servo.put(encode(Setpoint(arm="left", position=(0, i * 1e-3, 0)).stamped(i)))
        ev.put(_event("demo_end", 2 * index + 1, task="touch_and_return", demo_index=index))
        for _ in range(7):  # between demonstrations: not written
            pose.put(encode(MasterPose(arm="right", position=(0, 0, 0)).stamped(seq)))
            seq += 1

    wait_until(lambda: _counter(stats, "recorder.files") == 2, 20, "two files closed")
    wait_until(lambda: _counter(stats, "recorder.skipped") >= 14, 10, "the skipped messages")
    rec.signal(signal.SIGTERM)
    assert rec.wait(20) == 0, rec.log()

    files = sorted((tmp_path / "sessions").glob("*.mcap"))
    assert [f.name for f in files] == ["demo_000.mcap", "demo_001.mcap"]
    for path, (index, n_pose, n_servo, ic) in zip(files, plan, strict=True):
        s = read_session(path)
        assert not s.recovered and s.outcome == "completed"
        assert s.metadata["task"] == "touch_and_return"
        assert s.metadata["demo_index"] == index
        assert s.metadata["initial_condition"] == list(ic)
        assert s.metadata["node"] == "rec" and s.metadata["prefix"] == bus.prefix
        assert s.metadata["versions"]["zenoh"].startswith("1.")
        assert s.counts[keys.master_measured_cp("right")] == n_pose
        assert s.counts.get(keys.slave_servo_cp("left"), 0) == n_servo
        assert s.counts[keys.session_event()] == 2
        msgs = list(s.decoded())
        events = [m.message for m in msgs if m.key == keys.session_event()]
        assert [e.event for e in events] == ["demo_start", "demo_end"]
        assert msgs[0].message == events[0] and msgs[-1].message == events[1]
        poses = [m.message.seq for m in msgs if m.key == keys.master_measured_cp("right")]
        assert poses == sorted(poses) and len(set(poses)) == n_pose
    final = stats[-1]
    assert final.counters["recorder.dropped"] == 0
    assert final.counters["recorder.open"] == 0


def _kill_9_once(
    tmp_path: Path, bus: Bus, start: Callable[..., NodeProcess], run: int, n_before_kill: int
) -> None:
    """Stream poses at 1 kHz into a demonstration, SIGKILL the recorder after
    ``n_before_kill`` of them, check what the file recovers."""
    keys = Keys(bus.prefix)
    out = f"kill_{run}"
    rec = start(f"rec{run}", "recorder", {"keys": ["master/**", "session/**"], "out_dir": out})
    ev = _publisher(bus, keys.session_event())
    pose = _publisher(bus, keys.master_measured_cp("left"))
    ev.put(_event("demo_start", 0, task="looping_single_arm", demo_index=5))

    rate_hz, n_after = 1000.0, 100
    period_ns = int(1e9 / rate_hz)
    t0 = time.monotonic_ns()
    kill_ns = None
    stamps = []  # publication stamp of every pose
    for i in range(n_before_kill + n_after):
        target = t0 + i * period_ns
        while (now := time.monotonic_ns()) < target:
            time.sleep(min(0.0005, (target - now) / 1e9))
        if i == n_before_kill:
            kill_ns = time.monotonic_ns()
            os.kill(rec.proc.pid, signal.SIGKILL)
        msg = MasterPose(arm="left", position=(i * 1e-5, 0.0, 0.0)).stamped(i)
        stamps.append(msg.stamp_ns)
        pose.put(encode(msg))
    assert rec.wait(10) == -signal.SIGKILL
    assert kill_ns is not None
    ev.undeclare()
    pose.undeclare()

    (path,) = (tmp_path / out).glob("*.mcap")
    assert path.name == "demo_005.mcap"
    s = read_session(path)
    assert s.recovered and s.outcome == "incomplete"
    assert s.metadata["demo_index"] == 5 and s.metadata["task"] == "looping_single_arm"
    got = [m.message for m in s.decoded(keys.master_measured_cp("left"))]
    seqs = [m.seq for m in got]
    assert seqs == list(range(len(seqs))), "recovered messages must have no gap"
    # Every pose the recorder had received more than 100 ms before the kill is in the file:
    # the last one recovered arrived less than 100 ms before the kill, and none is missing
    # before it. End to end (publication stamps) that is 100 ms plus the time the last pose
    # took to arrive (< 1 ms on an idle machine; more when the machine is overloaded).
    last = list(s.decoded(keys.master_measured_cp("left")))[-1]
    since_rx_ms = (kill_ns - last.log_time_ns) / 1e6
    rx_lag_ms = (last.log_time_ns - last.message.stamp_ns) / 1e6
    loss_ms = (kill_ns - last.message.stamp_ns) / 1e6
    print(
        f"kill -9 after {n_before_kill} poses: {len(seqs)} recovered, the last published "
        f"{loss_ms:.1f} ms and received {since_rx_ms:.1f} ms before the kill"
    )
    assert since_rx_ms <= 100.0, f"lost what arrived in the last {since_rx_ms:.1f} ms"
    assert loss_ms <= 100.0 + rx_lag_ms
    # every pose published more than 100 ms (+ the arrival lag) before the kill is there
    due = sum(1 for t in stamps if t <= kill_ns - (100.0 + rx_lag_ms) * 1e6)
    assert len(seqs) >= due, (len(seqs), due)


def _kill_9_at_random_moments(
    tmp_path: Path, bus: Bus, start: Callable[..., NodeProcess], n_kills: int
) -> None:
    seed = random.SystemRandom().randrange(2**32)
    rng = random.Random(seed)
    print(f"kill -9 moments from seed {seed}")
    for run in range(n_kills):
        _kill_9_once(tmp_path, bus, start, run, n_before_kill=rng.randrange(150, 700))


def test_kill_9_at_random_moments_loses_at_most_the_last_100_ms(
    tmp_path: Path, bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    _kill_9_at_random_moments(tmp_path, bus, start, n_kills=3)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_kill_9_twenty_times_at_random_moments(
    tmp_path: Path, bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    _kill_9_at_random_moments(tmp_path, bus, start, n_kills=20)


def test_malformed_payloads_and_events_do_not_crash_the_recorder(
    tmp_path: Path, bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    keys = Keys(bus.prefix)
    rec = start("rec", "recorder")
    stats = bus.collect(keys.stats("rec"), Stats)
    ev = _publisher(bus, keys.session_event())
    pose = _publisher(bus, keys.master_measured_cp("right"))
    bad_events = [
        b"\xc1 not msgpack",
        encode(MasterPose(arm="right", position=(0, 0, 0))),  # wrong kind on the event key
        b"\x81\xa1v\x01",  # a map without kind
        b"",
    ]
    ev.put(_event("demo_start", 0, task="t", demo_index=0))
    for bad in bad_events:
        ev.put(bad)
    pose.put(b"\x00\x01garbage")  # recorded as bytes anyway
    pose.put(encode(MasterPose(arm="right", position=(0.1, 0, 0)).stamped(1)))
    ev.put(_event("demo_end", 1, demo_index=0))

    wait_until(lambda: _counter(stats, "recorder.files") == 1, 20, "the file to be closed")
    assert rec.proc.poll() is None, rec.log()
    counters = stats[-1].counters
    event_key = keys.session_event()
    assert counters[f"rejected.not_msgpack[{event_key}]"] >= 1
    assert counters[f"rejected.wrong_kind[{event_key}]"] == 1
    assert counters[f"rejected.missing_field[{event_key}]"] == 1
    rec.signal(signal.SIGINT)
    assert rec.wait(20) == 0, rec.log()

    s = read_session(tmp_path / "sessions" / "demo_000.mcap")
    assert not s.recovered and s.outcome == "completed"
    raw_events = [m.payload for m in s.messages(event_key)]
    assert raw_events[1:-1] == bad_events  # stored as received, in order
    raw_poses = [m.payload for m in s.messages(keys.master_measured_cp("right"))]
    assert raw_poses[0] == b"\x00\x01garbage"
    assert len(list(s.decoded(keys.master_measured_cp("right")))) == 1


def test_record_everything_mode_one_file_closed_cleanly_on_sigint(
    tmp_path: Path, bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    keys = Keys(bus.prefix)
    rec = start(
        "all", "recorder", {"split_on_events": False, "keys": ["master/**"], "out_dir": "rec_all"}
    )
    stats = bus.collect(keys.stats("all"), Stats)
    pose = _publisher(bus, keys.master_measured_cp("left"))
    ev = _publisher(bus, keys.session_event())
    ev.put(_event("demo_start", 0, demo_index=0))  # not under master/**: not recorded
    for i in range(300):
        pose.put(encode(MasterPose(arm="left", position=(0, 0, i * 1e-4)).stamped(i)))
    wait_until(lambda: _counter(stats, "recorder.written") >= 300, 20, "300 poses written")
    final = stats[-1].counters
    assert final[f"received[{bus.prefix}/master/**]"] == 300
    assert final["recorder.written"] == final["recorder.received"] == 300
    assert final["recorder.dropped"] == 0 and final["recorder.skipped"] == 0
    rec.signal(signal.SIGINT)
    assert rec.wait(20) == 0, rec.log()

    s = read_session(tmp_path / "rec_all" / "session.mcap")
    assert not s.recovered and s.outcome == "stopped"
    assert s.metadata["mode"] == "session"
    assert s.counts == {keys.master_measured_cp("left"): 300}
    assert [m.message.seq for m in s.decoded()] == list(range(300))


def _state(arm: str, seq: int) -> bytes:
    state = SlaveState(
        arm=arm,
        position=(0.0, 0.0, seq * 1e-5),
        joint_positions=(0.0, 0.0, 0.1),
        setpoint_position=(0.0, 0.0, 0.0),
    )
    return encode(state.stamped(seq))


def test_lost_messages_and_a_stall_are_said_and_make_a_demonstration_incomplete(
    tmp_path: Path, bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    """Issue 12: a SIGSTOPped recorder (or messages lost on a learned stream) must no longer
    yield a *completed* file; the end metadata says what is missing, a gap elsewhere is
    listed without making the demonstration incomplete."""
    keys = Keys(bus.prefix)
    rec = start("rec", "recorder", {"max_gap_s": 0.05})
    stats = bus.collect(keys.stats("rec"), Stats)
    ev = _publisher(bus, keys.session_event())
    state = _publisher(bus, keys.slave_measured_cp("right"))
    pose = _publisher(bus, keys.master_measured_cp("right"))
    seq = 0

    def demo(index: int, skip_state: set[int], skip_pose: set[int], stop_s: float = 0.0) -> None:
        nonlocal seq
        ev.put(_event("demo_start", 2 * index, task="t", demo_index=index))
        for i in range(40):
            if i in skip_state or i in skip_pose:
                time.sleep(0.04)  # the lost messages span more than max_gap_s
            if i == 20 and stop_s:
                time.sleep(0.2)  # the recorder has taken the first 20 from its queue
                os.kill(rec.proc.pid, signal.SIGSTOP)
                time.sleep(stop_s)
                os.kill(rec.proc.pid, signal.SIGCONT)
            if i not in skip_state:
                state.put(_state("right", seq))
            if i not in skip_pose:
                pose.put(encode(MasterPose(arm="right", position=(0, 0, 0)).stamped(seq)))
            seq += 1
        ev.put(_event("demo_end", 2 * index + 1, task="t", demo_index=index))

    demo(0, set(), set())
    demo(1, set(), {5, 6, 7})  # master poses lost: said, but not a learned stream
    demo(2, {10, 11}, set())  # two measured states lost
    demo(3, set(), set(), stop_s=1.6)  # the recorder stopped 1.6 s mid-demonstration
    demo(4, set(range(30, 40)), set())  # the states' tail never came: end check
    wait_until(lambda: _counter(stats, "recorder.files") == 5, 30, "five files closed")
    rec.signal(signal.SIGTERM)
    assert rec.wait(20) == 0, rec.log()

    files = sorted((tmp_path / "sessions").glob("*.mcap"))
    s0, s1, s2, s3, s4 = (read_session(f) for f in files)
    assert s0.outcome == "completed" and s0.end_metadata["missing"] == [], s0.end_metadata
    assert s0.end_metadata["lost"] == {}
    pose_key, state_key = keys.master_measured_cp("right"), keys.slave_measured_cp("right")
    assert s1.outcome == "completed", s1.end_metadata["missing"]
    assert s1.end_metadata["lost"] == {pose_key: 3}
    assert s1.end_metadata["gaps"][0]["after_seq"] == 40 + 4
    assert s2.outcome == "incomplete", s2.end_metadata
    (reason,) = s2.end_metadata["missing"]
    assert reason.startswith(f"{state_key}: 2 message(s) lost in 1 gap(s), 1 longer than")
    # A stall that lost nothing (these publishers block) is said, the file stays complete.
    assert s3.outcome == "completed", s3.end_metadata["missing"]
    stalls = [x["duration_s"] for s in (s2, s3) for x in s.end_metadata["stalls"]]
    assert max(stalls) >= 1.5  # in the file whose messages it held back (s3, or s2 if late)
    assert s4.outcome == "incomplete", s4.end_metadata
    (reason,) = s4.end_metadata["missing"]
    assert reason.startswith(f"{state_key}: the last 0.") and "s before the end missing" in reason
    assert stats[-1].counters["recorder.incomplete"] == 2
    assert stats[-1].counters["recorder.lost"] == 5  # a tail is not seen by seq


def test_one_recorder_per_folder_and_one_task_per_folder(
    tmp_path: Path, bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    """Issue 12: two recorders into one folder, or a second task into a task's folder."""
    keys = Keys(bus.prefix)
    rec = start("rec", "recorder", {"keys": ["session/**"]})
    stats = bus.collect(keys.stats("rec"), Stats)
    with pytest.raises(AssertionError, match="is in use by recorder rec: pid"):
        start("rec2", "recorder", {"keys": ["session/**"]})  # same folder: sessions/
    ev = _publisher(bus, keys.session_event())
    for i, task in enumerate(["touch_and_return", "looping_single_arm", "touch_and_return"]):
        ev.put(_event("demo_start", 2 * i, task=task, demo_index=i))
        ev.put(_event("demo_end", 2 * i + 1, task=task, demo_index=i))
    wait_until(lambda: _counter(stats, "recorder.refused") == 1, 20, "the other task refused")
    wait_until(lambda: _counter(stats, "recorder.files") == 2, 20, "two files closed")
    rec.signal(signal.SIGTERM)
    assert rec.wait(20) == 0, rec.log()
    names = sorted(p.name for p in (tmp_path / "sessions").glob("*.mcap"))
    assert names == ["demo_000.mcap", "demo_002.mcap"]
    assert "demonstration 1 not recorded" in rec.log() and "'touch_and_return'" in rec.log()
