"""``lfd record`` with the recorder stopped (SIGSTOP) mid-demonstration, real processes: the
file is marked incomplete with what it misses, the demonstration is recorded again, and
``lfd learn`` learns only from the complete one (issue 12)."""

from __future__ import annotations

import datetime
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from node_procs import REPO, run_lfd

from runtime.recording import read_session

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]  # two or more launches: ~50 s


def test_a_stopped_recorder_gives_an_incomplete_file_recorded_again(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    cmd = [
        sys.executable, "-m", "runtime.cli.main", "record", "--task", "touch_and_return",
        "--demos", "1", "--speed", "2", "--out", str(out), "--set", "master.pause_s=0.2",
    ]  # fmt: skip
    proc = subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    lines: list[str] = []
    stopped = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if "demo 1/1 started" in line and not stopped.is_set():
                stopped.set()
                time.sleep(0.3)
                pid = int((out / "launch" / "recorder.pid").read_text())
                os.kill(pid, signal.SIGSTOP)  # the case
                time.sleep(2.5)
                os.kill(pid, signal.SIGCONT)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        code = proc.wait(timeout=200)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(10)
    text = "".join(lines)
    assert code == 0, text[-4000:]
    assert stopped.is_set(), text[-4000:]
    assert "demo 1/1 not recorded completely: incomplete (" in text, text[-4000:]
    assert "recording 1 demonstration(s) again: [1]" in text
    assert "1/1 demonstration(s) of touch_and_return recorded" in text
    first, again = (read_session(out / n) for n in ("demo_000.mcap", "demo_000-1.mcap"))
    assert first.outcome == "incomplete" and first.end_metadata["missing"]
    assert again.outcome == "completed" and again.end_metadata["missing"] == []

    model = tmp_path / "m.npz"
    learn = run_lfd("learn", str(out), "--planner", "mean", "--out", str(model), timeout=60)
    assert learn.returncode == 0, learn.stderr
    assert "from 1 demonstration(s)" in learn.stdout
    assert "skipping incomplete" in learn.stderr and "demo_000.mcap" in learn.stderr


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
    proc = subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    lines: list[str] = []
    signalled: list[float] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if "demo 1/1 started" in line and not signalled:
                time.sleep(0.5)
                signalled.append(time.time())
                os.kill(int((out / "interpolator.pid").read_text()), sig)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        code = proc.wait(timeout=200)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(10)
    text = "".join(lines)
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
    assert rest, text[-4000:]
    assert rest.start() < hang.start()  # at rest before the launcher acted
    at = datetime.datetime.strptime(rest.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
    assert at - signalled[0] < 0.2 + 0.5, at - signalled[0]  # watchdog_s + a loaded machine
