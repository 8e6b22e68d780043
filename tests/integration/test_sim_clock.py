"""Simulated time through real processes: the same payloads run to run, and no silent hang.

``lfd record --clock sim`` (its default) runs the master emulator, the interpolator, the
PyBullet slave and the recorder in lock-step with the slave's clock; two runs from two fresh
folders must give byte-identical payloads (wall-time kinds set aside, docs/protocol.md). A
participant that stops answering must end the launch with exit 1, naming it and the tick.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from node_procs import Bus, run_lfd, stop_process, wait_until

from runtime.bus.messages import Clock, decode
from runtime.recording import read_session
from runtime.recording.compare import WALL_TIME_KINDS, payload_differences
from runtime.recording.format import peek_header

REPO = Path(__file__).resolve().parents[2]
ALONE = """[system]
name = "guard"
prefix = "test/guard"
output = "{out}"
[zenoh]
connect = ["{endpoint}"]
[launch]
start_timeout_s = 30
[clock]
mode = "sim"
owner = "owner"
guard_s = 1.0
[nodes.owner]
kind = "ticker"
publish = false
[nodes.p0]
kind = "ticker"
"""


def _record(out: Path) -> subprocess.CompletedProcess[str]:
    return run_lfd(
        "record", "--task", "looping_two_arms", "--demos", "1", "--speed", "2",
        "--out", str(out), "--retries", "0", "--set", "master.pause_s=0.1", timeout=180,
    )  # fmt: skip


def test_two_sim_recordings_are_byte_identical(tmp_path: Path) -> None:
    first, second = _record(tmp_path / "a"), _record(tmp_path / "b")
    for proc in (first, second):
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        assert proc.stdout.splitlines()[0].startswith("lfd record: sim clock")
    assert payload_differences(tmp_path / "a", tmp_path / "b") == []
    session = read_session(tmp_path / "a" / "demo_000.mcap")
    assert session.outcome == "completed"
    messages = [m for m in session.messages() if peek_header(m.payload)[0] not in WALL_TIME_KINDS]
    # every message carries its tick, but a node's last state, sent as it shuts down
    untimed = [m.key for m in messages if not isinstance(decode(m.payload).tick, int)]
    assert len(messages) > 1000 and set(untimed) <= {"lfd/master/operating_state"}, untimed
    states = [m for m in messages if m.key.endswith("right/measured_cp")]
    assert all(m.log_time_ns >= m.publish_time_ns for m in states)  # seen after it was sent
    # the stamps are simulated time: tick * 1 ms
    assert all(decode(m.payload).stamp_ns == decode(m.payload).tick * 1_000_000 for m in states)
    _replay_in_sim_time(tmp_path / "a", tmp_path / "replayed")


def _replay_in_sim_time(sessions: Path, out: Path) -> None:
    """configs/replay.toml in simulated time: the recorded master poses drive the chain
    again (a participant of the clock), and the re-run is recorded complete, with ticks."""
    proc = run_lfd(
        "launch", str(REPO / "configs" / "replay.toml"), "--set", "clock.mode=sim",
        "--set", f"replay.sessions={json.dumps([str(sessions)])}",
        "--set", f"system.output={json.dumps(str(out))}", timeout=180,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "replay INFO sim clock:" in proc.stdout, proc.stdout[-3000:]
    (path,) = sorted((out / "sessions").glob("demo_*.mcap"))
    replayed = read_session(path)
    assert replayed.outcome == "completed", replayed.end_metadata
    poses = [m for m in replayed.messages() if m.key == "lfd/master/right/measured_cp"]
    assert len(poses) > 500 and all(isinstance(decode(m.payload).tick, int) for m in poses)


def test_a_participant_that_stops_answering_ends_the_launch(tmp_path: Path) -> None:
    config = tmp_path / "guard.toml"
    out = tmp_path / "out"
    bus = Bus("test/guard")
    clocks = bus.collect("test/guard/clock/tick", Clock)
    config.write_text(ALONE.format(out=out, endpoint=bus.endpoint))
    proc = subprocess.Popen(
        [sys.executable, "-m", "runtime.cli.main", "launch", str(config)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    pid_file = out / "p0.pid"
    try:
        wait_until(lambda: (out / "owner.log").exists() and pid_file.exists(), 30, "the launch")
        wait_until(lambda: any(c.tick > 1000 for c in clocks), 60, "1000 ticks of the clock")
        pid = int(pid_file.read_text())
        os.kill(pid, signal.SIGSTOP)  # p0 stops answering; the guard is 1 s
        try:
            text, _ = proc.communicate(timeout=60)
        finally:
            with contextlib.suppress(ProcessLookupError):  # the launcher may have killed it
                os.kill(pid, signal.SIGCONT)
    finally:
        stop_process(proc)
        bus.close()
    assert proc.returncode == 1, text[-3000:]
    assert "p0 did not answer tick" in text and "within guard_s 1 s" in text, text[-3000:]


@pytest.mark.parametrize("bad", ["clock.mode=wall", "clock.step_s=-1"])
def test_lfd_record_refuses_a_bad_clock_before_anything_starts(tmp_path: Path, bad: str) -> None:
    proc = run_lfd(
        "record", "--task", "touch_and_return", "--demos", "1", "--out", str(tmp_path / "r"),
        "--set", bad, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2 and bad.split("=")[0] in proc.stderr, proc.stderr
    assert not list((tmp_path / "r").glob("*.mcap"))
