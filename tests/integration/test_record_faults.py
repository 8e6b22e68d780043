"""Fault tests with the whole recording system (real processes; behind the slow marker):
``lfd record`` with the recorder stopped (SIGSTOP) mid-demonstration: the stall is said in
the file it hit, every file that ends ``completed`` is complete (checked again from its
messages), an incomplete one is recorded again and ``lfd learn`` learns only from the
completed ones; the interpolator SIGSTOPped or SIGKILLed: the slave at rest first, then the
launcher reports it (issue 12)."""

from __future__ import annotations

import datetime
import itertools
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from node_procs import REPO, run_lfd

from runtime.recording import read_session

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]  # two or more launches: ~50 s


def _run_acting_on(cmd: list[str], act: Callable[[str], None]) -> tuple[int, str]:
    """Run ``cmd`` (the lfd CLI) to its end (at most 200 s), calling ``act(line)`` on each line
    of its output as it comes; (exit code, the whole output)."""
    proc = subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    lines: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            act(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        code = proc.wait(timeout=200)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(10)
    return code, "".join(lines)


def _record_stopping_the_recorder(out: Path, clock: str) -> tuple[int, str, bool]:
    """``lfd record`` of one demonstration whose recorder is stopped (SIGSTOP) for 2.5 s."""
    cmd = [
        sys.executable, "-m", "runtime.cli.main", "record", "--task", "touch_and_return",
        "--demos", "1", "--speed", "2", "--out", str(out), "--set", "master.pause_s=0.2",
        "--clock", clock,
    ]  # fmt: skip
    stopped = threading.Event()

    def act(line: str) -> None:
        if "demo 1/1 started" in line and not stopped.is_set():
            stopped.set()
            time.sleep(0.3)
            pid = int((out / "launch" / "recorder.pid").read_text())
            os.kill(pid, signal.SIGSTOP)  # the case
            time.sleep(2.5)
            os.kill(pid, signal.SIGCONT)

    code, text = _run_acting_on(cmd, act)
    return code, text, stopped.is_set()


def test_a_stopped_recorder_gives_an_incomplete_file_recorded_again(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    code, text, stopped = _record_stopping_the_recorder(out, "real")
    assert code == 0, text[-4000:]
    assert stopped, text[-4000:]
    assert "1/1 demonstration(s) of touch_and_return recorded" in text, text[-4000:]
    sessions = [read_session(p) for p in sorted(out.glob("*.mcap"))]
    stalls = [x["duration_s"] for s in sessions for x in s.end_metadata.get("stalls", [])]
    assert max(stalls) >= 2.0, stalls  # the stop is said in the file it hit
    completed = [s for s in sessions if s.outcome == "completed"]
    assert completed
    for s in completed:  # checked again from the file alone: a completed file that took the
        _check_complete(s)  # stop lost nothing (the backlog waited in the socket buffers)
    if "not recorded completely: incomplete" in text:
        assert "recording 1 demonstration(s) again: [1]" in text

    model = tmp_path / "m.npz"
    learn = run_lfd("learn", str(out), "--planner", "mean", "--out", str(model), timeout=60)
    assert learn.returncode == 0, learn.stderr
    assert f"from {len(completed)} demonstration(s)" in learn.stdout


def test_in_simulated_time_a_stopped_recorder_loses_nothing(tmp_path: Path) -> None:
    """The clock waits for the stopped recorder (2.5 s, within the 5 s guard): the one file
    is complete, with every measured state of the slave, and nothing is recorded again."""
    out = tmp_path / "rec"
    code, text, stopped = _record_stopping_the_recorder(out, "sim")
    assert code == 0 and stopped, text[-4000:]
    assert "not recorded completely" not in text, text[-4000:]
    (path,) = sorted(out.glob("*.mcap"))
    session = read_session(path)
    assert session.outcome == "completed" and not session.end_metadata.get("gaps")
    for arm in ("right", "left"):
        seqs = [m.message.seq for m in session.decoded(f"lfd/slave/{arm}/measured_cp")]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), arm  # not one missing
    _check_complete(session, max_gap_s=0.005)


def _check_complete(session: Any, max_gap_s: float = 0.1) -> None:
    """The slave's measured states of a completed file, recomputed from its messages: no
    ``seq`` gap whose neighbours are more than ``max_gap_s`` apart, and the stream reaches
    within ``max_gap_s`` of the demo_start and demo_end stamps (what the recorder promises;
    a slave that itself published late is not a loss)."""
    events = [m.message for m in session.decoded("lfd/session/event")]
    start, end = events[0].stamp_ns, events[-1].stamp_ns
    assert [events[0].event, events[-1].event] == ["demo_start", "demo_end"]
    for arm in ("right", "left"):
        states = sorted(
            (m.message.seq, m.message.stamp_ns)
            for m in session.decoded(f"lfd/slave/{arm}/measured_cp")
        )
        for (s0, t0), (s1, t1) in itertools.pairwise(states):
            assert s1 == s0 + 1 or (t1 - t0) / 1e9 <= max_gap_s, f"{session.path} {arm}: lost"
        stamps = [t for _, t in states]
        assert (min(stamps) - start) / 1e9 <= max_gap_s and (end - max(stamps)) / 1e9 <= max_gap_s


@pytest.mark.parametrize("sig", [signal.SIGSTOP, signal.SIGKILL], ids=["SIGSTOP", "SIGKILL"])
def test_the_interpolator_stopped_or_killed_puts_the_slave_at_rest_and_fails_the_launch(
    tmp_path: Path, sig: signal.Signals
) -> None:
    """Issue 12: the slave goes to rest by its own watchdog first; then the launcher reports
    the interpolator (hung after SIGSTOP, dead after SIGKILL), kills it and exits 1."""
    out = tmp_path / "launch"
    cmd = [
        sys.executable, "-m", "runtime.cli.main", "launch", str(REPO / "configs" / "record.toml"),
        "--set", f"system.output={json.dumps(str(out))}",
        "--set", f"recorder.out_dir={json.dumps(str(tmp_path / 'rec'))}",
        "--set", "master.n_demos=1", "--set", "launch.hang_timeout_s=2.0",
    ]  # fmt: skip
    signalled: list[float] = []

    def act(line: str) -> None:
        if "demo 1/1 started" in line and not signalled:
            time.sleep(0.5)
            signalled.append(time.time())
            os.kill(int((out / "interpolator.pid").read_text()), sig)

    code, text = _run_acting_on(cmd, act)
    assert code == 1 and signalled, text[-4000:]
    if sig == signal.SIGSTOP:
        hang = re.search(r"interpolator is hung: no heartbeat for [\d.]+ s", text)
        assert hang, text[-4000:]
        assert "node 'interpolator' (interpolator) failed: hung" in text
    else:
        hang = re.search(r"node 'interpolator' \(interpolator\) failed: it exited with signal "
                         "SIGKILL", text)  # fmt: skip
        assert hang, text[-4000:]
    rest = re.search(r"\[slave\] (\S+ \S+) slave WARNING watchdog: no setpoint on \w+ for", text)
    if sig == signal.SIGSTOP:
        assert rest, text[-4000:]
        assert rest.start() < hang.start()  # at rest before the launcher acted
    else:  # a dead process is seen at once: the launcher may stop the slave before its
        # watchdog trips (the master stops in less than watchdog_s); either ends the motion
        rest = rest or re.search(r"\[slave\] (\S+ \S+) slave INFO exit 0 \(SIGINT\)", text)
        assert rest, text[-4000:]
    at = datetime.datetime.strptime(rest.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
    assert at - signalled[0] < 0.2 + 0.5, at - signalled[0]  # watchdog_s + a loaded machine
