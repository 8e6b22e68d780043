"""The replay's pure parts without a bus: timeline (files, filter, remap, damaged input),
player (rate, pause, step, gates, loop) and the ease-in paths."""

from __future__ import annotations

from pathlib import Path

import msgpack
import numpy as np
import pytest

from runtime.bus.keys import Keys
from runtime.bus.messages import MasterPose, SessionEvent, SlaveState, decode, encode
from runtime.control.easein import (
    PEAK_ACCELERATION,
    get_placement,
    min_jerk_duration,
    straight_placement,
)
from runtime.control.interpolation import Limits
from runtime.nodes.replay import ReplayParams, drive_targets
from runtime.recording import RecordingError, SessionWriter, make_session_metadata
from runtime.recording.player import MAX_BATCH, Player
from runtime.recording.timeline import load_timeline, parse_remap

MS = 1_000_000
T0 = 5_000 * MS  # an arbitrary monotonic time of the recording


def write_session(
    path: Path, n: int = 20, period_ms: int = 5, prefix: str = "lfd", x0: float = 0.01
) -> list[tuple[str, int, bytes]]:
    """A recording of ``n`` master poses (right) and slave states (right) interleaved, plus a
    demo_start event first; returns (key, log time, payload) in file order."""
    k = Keys(prefix)
    written = []
    meta = make_session_metadata(node="rec", prefix=prefix, keys=["**"], task="t")
    with SessionWriter(path, meta, keys=k) as w:
        event = encode(SessionEvent(seq=0, stamp_ns=T0, event="demo_start"))
        w.write(k.session_event(), event, T0)
        written.append((k.session_event(), T0, event))
        for i in range(n):
            t = T0 + i * period_ms * MS
            pose = encode(
                MasterPose(seq=i, stamp_ns=t, arm="right", position=(x0 + 0.001 * i, 0.0, 0.02))
            )
            w.write(k.master_measured_cp("right"), pose, t + 100)
            written.append((k.master_measured_cp("right"), t + 100, pose))
            state = encode(
                SlaveState(
                    seq=i,
                    stamp_ns=t,
                    arm="right",
                    position=(x0, 0.0, 0.02),
                    joint_positions=(0.0, 0.0, 0.1),
                    setpoint_position=(x0, 0.0, 0.02),
                )
            )
            w.write(k.slave_measured_cp("right"), state, t + 200)
            written.append((k.slave_measured_cp("right"), t + 200, state))
    return written


@pytest.fixture
def session(tmp_path: Path) -> tuple[Path, list[tuple[str, int, bytes]]]:
    path = tmp_path / "demo_000.mcap"
    return path, write_session(path)


def test_timeline_keeps_bytes_order_and_spacing(session: tuple[Path, list]) -> None:
    path, written = session
    tl = load_timeline([path])
    assert [m.payload for m in tl.messages] == [p for _, _, p in written]
    assert [m.out_key for m in tl.messages] == [k for k, _, _ in written]
    assert [m.t_ns for m in tl.messages] == [t - written[0][1] for _, t, _ in written]
    assert not tl.warnings and len(tl.segments) == 1
    assert tl.duration_s == pytest.approx((written[-1][1] - written[0][1]) / 1e9)


def test_publish_clock_keeps_the_stamps_not_the_recorders_delays(tmp_path: Path) -> None:
    """A recorder that fell behind logs late and bunched; the publish clock replays the
    publishers' own spacing (their stamps) and orders by it."""
    k, path = Keys("lfd"), tmp_path / "late.mcap"
    meta = make_session_metadata(node="rec", prefix="lfd", keys=["**"], task="t")
    stamps = [T0 + i * 5 * MS for i in range(6)]
    logs = [T0 + 300 * MS + i * MS for i in range(6)]  # 300 ms behind, then 1 ms apart
    logs[3], logs[4] = logs[4], logs[3]  # and received out of stamp order
    with SessionWriter(path, meta, keys=k) as w:
        for i, (stamp, log) in enumerate(zip(stamps, logs, strict=True)):
            pose = MasterPose(seq=i, stamp_ns=stamp, arm="right", position=(0.01, 0.0, 0.02))
            w.write(k.master_measured_cp("right"), encode(pose), log)
    by_log = load_timeline([path])
    by_stamp = load_timeline([path], clock="publish")
    assert [m.t_ns for m in by_stamp.messages] == [s - T0 for s in stamps]
    assert [decode(m.payload, MasterPose).seq for m in by_stamp.messages] == list(range(6))
    # file order, a log time that goes back held at the one before
    assert [m.t_ns for m in by_log.messages] == [0, MS, 2 * MS, 4 * MS, 4 * MS, 5 * MS]
    with pytest.raises(RecordingError, match="clock"):
        load_timeline([path], clock="wall")  # type: ignore[arg-type]


def test_two_files_play_one_after_the_other(tmp_path: Path) -> None:
    a = write_session(tmp_path / "a.mcap", n=4)
    b = write_session(tmp_path / "b.mcap", n=3)
    tl = load_timeline([tmp_path])  # a folder: name order
    assert len(tl.messages) == len(a) + len(b)
    assert [s.path.name for s in tl.segments] == ["a.mcap", "b.mcap"]
    second = tl.segments[1]
    assert second.first == len(a) and second.start_ns == a[-1][1] - a[0][1]
    assert np.all(np.diff([m.t_ns for m in tl.messages]) >= 0)


def test_start_end_keys_remap_prefix(session: tuple[Path, list]) -> None:
    path, written = session
    tl = load_timeline([path], start_s=0.020, end_s=0.040)
    kept = [t - T0 for _, t, _ in written if 20 * MS <= t - T0 <= 40 * MS]
    assert [m.t_ns for m in tl.messages] == [t - 20 * MS for t in kept]
    only = load_timeline([path], keys=["master/**"])  # relative to the recorded prefix
    full = load_timeline([path], keys=["lfd/master/*/measured_cp"])
    assert {m.key for m in only.messages} == {"lfd/master/right/measured_cp"}
    assert [m.payload for m in only.messages] == [m.payload for m in full.messages]
    moved = load_timeline(
        [path], keys=["master/**"], remaps=[parse_remap("master/right=test/pose")], prefix="x/y"
    )
    assert {m.out_key for m in moved.messages} == {"x/y/test/pose/measured_cp"}
    assert [m.payload for m in moved.messages] == [m.payload for m in only.messages]


@pytest.mark.parametrize("bad", ["nothing", "=a", "a=", "a/*=b", "a//b=c"])
def test_bad_remap_is_a_clear_error(bad: str) -> None:
    with pytest.raises(ValueError, match="remap"):
        parse_remap(bad)


def test_truncated_file_replays_its_readable_part_with_a_warning(
    session: tuple[Path, list], tmp_path: Path
) -> None:
    path, written = session
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    tl = load_timeline([cut])
    assert 0 < len(tl.messages) < len(written)
    assert [m.payload for m in tl.messages] == [p for _, _, p in written[: len(tl.messages)]]
    assert len(tl.warnings) == 1 and str(cut) in tl.warnings[0] and "byte" in tl.warnings[0]


def test_unreadable_files_are_clear_errors(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingError, match=r"junk\.mcap: not an MCAP file"):
        load_timeline([junk])
    with pytest.raises(RecordingError, match=r"missing\.mcap: no such file"):
        load_timeline([tmp_path / "missing.mcap"])
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(RecordingError, match=r"no \.mcap file"):
        load_timeline([empty])


def test_other_schema_version_and_prefix_are_warned_about(tmp_path: Path) -> None:
    write_session(tmp_path / "a.mcap", n=3)
    write_session(tmp_path / "b.mcap", n=3, prefix="other")
    path = tmp_path / "c.mcap"
    future = msgpack.packb({"v": 2, "kind": "master_pose", "seq": 0, "stamp_ns": 1})
    meta = make_session_metadata(prefix="lfd", extra={"format": "lfd.session/2"})
    with SessionWriter(path, meta) as w:
        w.write("lfd/master/right/measured_cp", future, T0)
        w.write("lfd/master/right/measured_cp", b"\xc1 not msgpack", T0 + MS)
    tl = load_timeline([tmp_path], prefix="lfd")
    text = "\n".join(tl.warnings)
    assert "b.mcap: recorded under prefix 'other'" in text
    assert "c.mcap: 1 payload(s) on lfd/master/right/measured_cp with another schema" in text
    assert "c.mcap: format 'lfd.session/2', this build reads 'lfd.session/1'" in text
    assert tl.messages[-1].payload == b"\xc1 not msgpack"  # published as recorded
    assert all(m.out_key.startswith("lfd/") for m in tl.messages)  # --prefix moves b.mcap


# -- player -----------------------------------------------------------------------------------


def test_player_rate_one_two_and_zero(session: tuple[Path, list]) -> None:
    path, _ = session
    tl = load_timeline([path])
    times = [m.t_ns for m in tl.messages]
    for rate in (1.0, 2.0):
        player = Player(tl, rate=rate)
        released = {}
        now = 0
        while not player.done:
            for _msg in player.due(now):
                released[len(released)] = now
            wait = player.wait_s(now)
            now += max(1, round((wait or 0) * 1e9))
        assert list(released.values()) == pytest.approx([t / rate for t in times], abs=2)
    fast = Player(tl, rate=0.0)
    assert len(fast.due(0)) == min(MAX_BATCH, len(times)) and fast.done


def test_pause_step_resume(session: tuple[Path, list]) -> None:
    path, _ = session
    tl = load_timeline([path])
    player = Player(tl, rate=1.0, paused=True)
    assert player.due(10**12) == [] and player.wait_s(0) is None
    assert player.state == "paused"
    first = player.step(0)
    second = player.step(0)
    assert (first, second) == (tl.messages[0], tl.messages[1]) and player.sent == 2
    player.resume(1_000)
    gap = tl.messages[2].t_ns - tl.messages[1].t_ns
    assert player.due(1_000 + gap - 1) == []
    assert player.due(1_000 + gap) == [tl.messages[2]]
    player.pause(2 * 10**9)
    assert player.due(10**12) == [] and player.progress(0).state == "paused"


def test_gates_hold_each_segment_until_opened_and_loop(tmp_path: Path) -> None:
    write_session(tmp_path / "a.mcap", n=2)
    write_session(tmp_path / "b.mcap", n=2)
    tl = load_timeline([tmp_path])
    player = Player(tl, rate=0.0, gate_segments=True, loop=True)
    assert player.gate is tl.segments[0] and player.due(0) == []
    player.open_gate(0)
    assert len(player.due(0)) == tl.segments[0].stop and player.gate is tl.segments[1]
    player.open_gate(0)
    assert len(player.due(0)) == tl.segments[1].stop - tl.segments[1].first
    assert player.due(0) == [] and player.gate is tl.segments[0] and player.loops == 1


def test_drive_targets_are_the_first_recorded_poses(session: tuple[Path, list]) -> None:
    path, _ = session
    tl = load_timeline([path], start_s=0.012)
    (target,) = drive_targets(tl, tl.segments[0], Keys("lfd"))
    first = next(m for m in tl.messages if m.out_key.endswith("master/right/measured_cp"))
    assert target.arm == "right" and target.msg_type is MasterPose
    assert tuple(target.position) == decode(first.payload, MasterPose).position


def test_params_are_checked() -> None:
    with pytest.raises(ValueError, match="sessions"):
        ReplayParams()
    with pytest.raises(ValueError, match="remap"):
        ReplayParams(sessions=["x"], remap=["bad"])
    with pytest.raises(ValueError, match="placement"):
        ReplayParams(sessions=["x"], placement="teleport")


# -- ease-in ----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["straight", "scene"])
def test_ease_in_paths_stay_within_the_limits(name: str) -> None:
    limits = Limits(0.1, 1.0, 20.0)
    start = {"right": np.array([0.04, 0.0, 0.02]), "left": np.array([-0.03, 0.0, -0.01])}
    goal = {"right": np.array([0.0, 0.03, 0.0]), "left": np.array([-0.04, -0.02, 0.01])}
    path = get_placement(name)(start, goal, limits)
    dt = 1e-3
    t = np.arange(0.0, path.duration + dt, dt)
    for arm in goal:
        x = np.array([path.sample(s)[arm] for s in t])
        np.testing.assert_allclose(x[0], start[arm], atol=1e-12)
        np.testing.assert_allclose(x[-1], goal[arm], atol=1e-12)
        v = np.diff(x, axis=0) / dt
        a = np.diff(v, axis=0) / dt
        j = np.diff(a, axis=0) / dt
        assert np.linalg.norm(v, axis=1).max() <= limits.max_velocity * 1.01
        assert np.linalg.norm(a, axis=1).max() <= limits.max_acceleration * 1.01
        assert np.linalg.norm(j, axis=1).max() <= limits.max_jerk * 1.02


def test_scene_placement_keeps_the_shafts_apart() -> None:
    from sim.emulator import path_clearance
    from sim.replay import CLEARANCE_M

    # the straight way would cross the shafts: right and left swap sides
    start = {"right": np.array([0.02, 0.0, 0.0]), "left": np.array([-0.02, 0.0, 0.0])}
    goal = {"right": np.array([-0.01, 0.01, 0.0]), "left": np.array([0.01, -0.01, 0.0])}
    path = get_placement("scene")(start, goal, Limits(0.1, 1.0, 20.0))
    assert path_clearance(path.path.legs) >= CLEARANCE_M or "clearance" in path.route


def test_min_jerk_duration_is_set_by_the_tightest_limit() -> None:
    limits = Limits(0.1, 1.0, 20.0)
    d = 0.05
    assert min_jerk_duration(d, limits) == pytest.approx(
        max(1.875 * d / 0.1, (PEAK_ACCELERATION * d / 1.0) ** 0.5, (60 * d / 20) ** (1 / 3))
    )
    assert min_jerk_duration(0.0, limits) == pytest.approx(0.2)
    path = straight_placement({}, {"right": np.zeros(3)}, limits)  # no start: no motion
    np.testing.assert_allclose(path.sample(0.1)["right"], 0.0)
