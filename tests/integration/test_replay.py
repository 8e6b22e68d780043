"""``lfd replay`` in its own process into a real Zenoh session of the test (loopback).

Every recording here is a real MCAP file written with the recorder's writer
(:func:`write_session`); the replay is a fresh ``lfd replay`` process that connects to the
test's session; the test's subscriber sees what reaches the bus.

Timing tolerance: at ``--rate 1`` (and 2) each message arrives at its recorded time
(divided by the rate, after the constant delivery delay) within LOOSE_P90_S = 20 ms at the
90th percentile in the default run, and the whole replay lasts the recorded time within 5 %.
The recording has 100 ms pauses, which a replay that ignored its timing would lose. The
tolerance is loose because the replay sleeps to each deadline (it does not spin: two cores
are shared by every node), and on a loaded VM a 1 ms sleep wakes 2-8 ms late and the test's
subscriber receives in bursts (CI runs: spacing p50 2.0 ms, p99 14 ms for 2 ms spacings;
schedule error p95 11.5 ms).
The slow variant asks for each spacing within STRICT_P99_S = 1 ms at the 99th percentile at
200 Hz over 10 s, for an idle machine.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
import zenoh
from node_procs import Bus, wait_until

from runtime.bus.keys import Keys
from runtime.bus.messages import (
    ReplayControl,
    SessionEvent,
    SlaveState,
    Stats,
    encode,
)
from runtime.recording import SessionWriter, make_session_metadata, read_session

MS = 1_000_000
T0 = 7_000 * MS
LOOSE_P90_S = 0.020
STRICT_P99_S = 0.001


def write_session(
    path: Path, n: int, period_ms: float, prefix: str = "lfd", pause_ms: float = 0.0
) -> None:
    """``n`` slave states and, every 10th, a stats message and a session event; log times
    ``period_ms`` apart, and ``pause_ms`` more after every 50th message (a recording made
    under ``prefix``)."""
    k = Keys(prefix)
    meta = make_session_metadata(node="rec", prefix=prefix, keys=["**"], task="t")
    with SessionWriter(path, meta, keys=k) as w:
        for i in range(n):
            t = T0 + round((i * period_ms + (i // 50) * pause_ms) * MS)
            if i % 10 == 5:
                w.write(k.stats("x"), encode(Stats(seq=i, stamp_ns=t, node="x")), t)
            elif i % 10 == 9:
                ev = SessionEvent(seq=i, stamp_ns=t, event="reset", detail=str(i))
                w.write(k.session_event(), encode(ev), t)
            else:
                state = SlaveState(
                    seq=i,
                    stamp_ns=t,
                    arm="right" if i % 2 else "left",
                    position=(0.001 * i, 0.0, 0.0),
                    joint_positions=(0.0, 0.0, 0.1),
                    setpoint_position=(0.0, 0.0, 0.0),
                )
                w.write(k.slave_measured_cp(state.arm), encode(state), t)


class Observer:
    """Raw samples (key, payload, monotonic receive time) on ``{prefix}/**``, without the
    replay node's own heartbeats and stats and the test's own control commands."""

    def __init__(self, bus: Bus) -> None:
        self.samples: list[tuple[str, bytes, float]] = []
        self._lock = threading.Lock()
        own = (f"{bus.prefix}/heartbeat/", f"{bus.prefix}/stats/replay", f"{bus.prefix}/replay/")

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            if key.startswith(own):
                return
            with self._lock:
                self.samples.append((key, sample.payload.to_bytes(), time.monotonic()))

        bus._entities.append(bus.session.declare_subscriber(f"{bus.prefix}/**", on_sample))

    def payloads(self) -> list[bytes]:
        with self._lock:
            return [p for _, p, _ in self.samples]

    def keyed(self) -> list[tuple[str, bytes]]:
        with self._lock:
            return [(k, p) for k, p, _ in self.samples]

    def times(self) -> np.ndarray:
        with self._lock:
            return np.array([t for _, _, t in self.samples])


def replay(bus: Bus, *args: str | Path, timeout: float = 60) -> subprocess.Popen[str]:
    """Start ``lfd replay ARGS --prefix {bus prefix} --connect {bus}``."""
    cmd = [sys.executable, "-m", "runtime.cli.main", "replay", *map(str, args)]
    cmd += ["--prefix", bus.prefix, "--connect", bus.endpoint, "--no-progress"]
    return subprocess.Popen(
        cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def finish(proc: subprocess.Popen[str], timeout: float = 60) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate(timeout=5)
        raise AssertionError(f"lfd replay did not finish in {timeout} s:\n{err[-3000:]}") from None
    return proc.returncode, out, err


def recorded(path: Path, prefix: str, **kw: object) -> list[tuple[str, bytes]]:
    """(key under ``prefix``, payload) of a recording, in file order."""
    out = []
    for key, _log, _pub, payload in read_session(path).messages(**kw):  # type: ignore[arg-type]
        out.append((prefix + key[key.index("/") :], payload))
    return out


@pytest.fixture
def session(tmp_path: Path) -> Path:
    path = tmp_path / "demo_000.mcap"
    write_session(path, n=300, period_ms=2.0)
    return path


@pytest.fixture
def paused_session(tmp_path: Path) -> Path:
    """300 messages 2 ms apart with a 100 ms pause after every 50th: 1.098 s."""
    path = tmp_path / "paused.mcap"
    write_session(path, n=300, period_ms=2.0, pause_ms=100.0)
    return path


def test_rate_0_delivers_every_message_in_order_exactly_once(bus: Bus, tmp_path: Path) -> None:
    path = tmp_path / "big.mcap"
    write_session(path, n=5000, period_ms=1.0)  # 5 s of recording
    seen = Observer(bus)
    t0 = time.monotonic()
    code, out, err = finish(replay(bus, path, "--rate", "0"))
    took = time.monotonic() - t0
    assert code == 0, err[-3000:]
    assert "replayed 5000/5000 message(s) of 1 file(s)" in out
    expected = recorded(path, bus.prefix)
    wait_until(lambda: len(seen.payloads()) >= len(expected), 10, "every message")
    assert seen.keyed() == expected  # in order, each exactly once, the bytes as recorded
    assert took < 5.0, f"rate 0 took {took:.1f} s for a 5 s recording"


def _log_times(path: Path) -> np.ndarray:
    return np.array([m[1] for m in read_session(path).messages()], dtype=np.int64) / 1e9


def _spacing_errors(path: Path, seen: Observer, rate: float) -> np.ndarray:
    log, rx = _log_times(path), seen.times()
    assert len(rx) == len(log)
    return np.abs(np.diff(rx) - np.diff(log) / rate)


def _schedule_errors(path: Path, seen: Observer, rate: float) -> np.ndarray:
    """How far each message arrived from the recorded schedule (divided by the rate), after
    removing the constant delivery delay (the median): bursts and lost pauses show here."""
    log, rx = _log_times(path), seen.times()
    assert len(rx) == len(log)
    offset = (rx - rx[0]) - (log - log[0]) / rate
    return np.abs(offset - np.median(offset))


@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_rate_keeps_the_recorded_spacing(bus: Bus, paused_session: Path, rate: float) -> None:
    seen = Observer(bus)
    code, _, err = finish(replay(bus, paused_session, "--rate", str(rate)))
    assert code == 0, err[-3000:]
    wait_until(lambda: len(seen.payloads()) >= 300, 10, "every message")
    errors = _schedule_errors(paused_session, seen, rate)
    print(f"rate {rate}: schedule error p50/p90/max ms", np.percentile(errors, [50, 90, 100]) * 1e3)
    span = seen.times()[-1] - seen.times()[0]
    assert span == pytest.approx(1.098 / rate, rel=0.05, abs=0.02)
    # Each 100 ms pause is kept: a replay that dropped them would be off by 50-250 ms here.
    assert np.percentile(errors, 90) < LOOSE_P90_S, np.percentile(errors, [50, 90, 100])


@pytest.mark.slow
def test_rate_1_spacing_p99_under_a_millisecond(bus: Bus, tmp_path: Path) -> None:
    path = tmp_path / "long.mcap"
    write_session(path, n=2000, period_ms=5.0)  # 10 s at 200 Hz
    seen = Observer(bus)
    code, _, err = finish(replay(bus, path), timeout=60)
    assert code == 0, err[-3000:]
    wait_until(lambda: len(seen.payloads()) >= 2000, 10, "every message")
    errors = _spacing_errors(path, seen, 1.0)
    print("rate 1, 10 s: spacing error p50/p99/max ms", np.percentile(errors, [50, 99, 100]) * 1e3)
    assert np.percentile(errors, 99) < STRICT_P99_S, np.percentile(errors, [50, 99, 100])


def test_start_end_keys_and_remap(bus: Bus, session: Path) -> None:
    seen = Observer(bus)
    args = ["--rate", "0", "--start", "0.2", "--end", "0.4", "--keys", "slave/right/**"]
    code, _, err = finish(replay(bus, session, *args, "--remap", "slave/right=moved/arm"))
    assert code == 0, err[-3000:]
    log0 = T0
    expected = [
        (f"{bus.prefix}/moved/arm/measured_cp", payload)
        for key, log, _, payload in read_session(session).messages()
        if key == "lfd/slave/right/measured_cp" and 0.2 <= (log - log0) / 1e9 <= 0.4
    ]
    assert 25 <= len(expected) <= 35  # right-arm states in 0.2 s at 2 ms
    wait_until(lambda: len(seen.payloads()) >= len(expected), 10, "the selected messages")
    time.sleep(0.2)  # nothing else follows
    assert seen.keyed() == expected


def test_pause_step_and_resume_from_the_control_key(bus: Bus, session: Path) -> None:
    seen = Observer(bus)
    control = bus.publisher(Keys(bus.prefix).replay_control("replay"))
    proc = replay(bus, session, "--paused")
    try:
        wait_until(lambda: bus.is_alive("replay"), 30, "the replay node")
        time.sleep(0.5)
        assert seen.payloads() == []  # paused: nothing
        control.put(encode(ReplayControl(command="step", count=3)))
        wait_until(lambda: len(seen.payloads()) >= 3, 5, "three stepped messages")
        time.sleep(0.3)
        expected = recorded(session, bus.prefix)
        assert seen.keyed() == expected[:3]  # exactly three, the first three
        control.put(encode(ReplayControl(command="step")))
        wait_until(lambda: len(seen.payloads()) >= 4, 5, "one more")
        t_resume = time.monotonic()
        control.put(encode(ReplayControl(command="resume")))
        code, _, err = finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=5)
    assert code == 0, err[-3000:]
    assert seen.keyed() == expected
    # after the resume the rest plays with the recorded timing (0.59 s), not at once
    assert seen.times()[-1] - t_resume > 0.5
    assert "command step 3" in err and "command resume" in err


def test_a_truncated_file_replays_its_readable_part_with_a_warning(
    bus: Bus, session: Path, tmp_path: Path
) -> None:
    data = session.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    readable = read_session(cut).message_count
    assert 0 < readable < 300
    seen = Observer(bus)
    code, out, err = finish(replay(bus, cut, "--rate", "0"))
    assert code == 0, err[-3000:]
    assert f"{cut}: no valid footer" in err and "before byte" in err
    assert f"replayed {readable}/{readable} message(s)" in out
    wait_until(lambda: len(seen.payloads()) >= readable, 10, "the readable part")
    assert seen.keyed() == recorded(cut, bus.prefix)


def test_unreadable_input_is_a_clear_error(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 3)
    bus = Bus(prefix=f"it_{uuid.uuid4().hex[:8]}")
    try:
        code, _, err = finish(replay(bus, junk), timeout=30)
        assert code == 2
        assert "junk.mcap" in err and "Traceback" not in err
        code, _, err = finish(replay(bus, tmp_path / "nope.mcap"), timeout=30)
        assert code == 2 and "nope.mcap: no such file or folder" in err
    finally:
        bus.close()


def test_keyboard_steps_and_stops_with_a_progress_line(bus: Bus, session: Path) -> None:
    """stdin and stderr on a terminal (a pty): ``s`` steps one message, ``q`` stops."""
    import os
    import pty

    seen = Observer(bus)
    master_fd, slave_fd = pty.openpty()
    cmd = [sys.executable, "-m", "runtime.cli.main", "replay", str(session), "--paused"]
    cmd += ["--prefix", bus.prefix, "--connect", bus.endpoint]
    proc = subprocess.Popen(cmd, stdin=slave_fd, stdout=subprocess.PIPE, stderr=slave_fd, text=True)
    os.close(slave_fd)
    screen: list[bytes] = []

    def read_screen() -> None:
        while True:
            try:
                data = os.read(master_fd, 4096)
            except OSError:
                return
            if not data:
                return
            screen.append(data)

    reader = threading.Thread(target=read_screen, daemon=True)
    reader.start()
    try:
        wait_until(lambda: b"paused" in b"".join(screen), 30, "the progress line, paused")
        expected = recorded(session, bus.prefix)
        for n in (1, 2):
            os.write(master_fd, b"s")
            wait_until(lambda n=n: len(seen.payloads()) >= n, 5, f"step {n}")
        wait_until(lambda: b"2/300 msgs" in b"".join(screen), 5, "the progress after 2 steps")
        os.write(master_fd, b"q")
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=5)
        os.close(master_fd)
    assert proc.returncode == 0
    assert seen.keyed() == expected[:2]
    assert "replayed 2/300 message(s)" in out
    text = b"".join(screen).decode(errors="replace")
    assert "space pause/resume" in text and "\x1b[K" in text  # log lines clear the bar
