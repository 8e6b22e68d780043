"""Deterministic re-run and ease-in: a recorded teleoperation session's master poses, replayed by
the ``replay`` node, drive the Ruckig interpolator and the PyBullet slave again (real
processes on loopback, as ``configs/replay.toml`` launches them).

One demonstration of ``looping_single_arm`` (its script twice as fast as written) is
recorded first with ``lfd record`` (master emulator, interpolator, slave, recorder). The
re-run's slave starts away from the recorded start (its right tip 3 cm off), so the replay
must ease in before the recorded timing.

Re-run tolerance. The replay keeps the publishers' stamps (``clock = "publish"``): the
recorder's reception times, the default clock, lagged the stamps by 0.5-2.3 s with jitter on
the loaded VM, which replays as input jitter. Both runs' measured right tips are taken at
their own stamps (the slave's clock, free of delivery delays to the test or the recorder),
aligned by the replayed poses (the same bytes arrive in both runs; the offset is the 5th
percentile of their reception by the test minus their recorded stamps, as a reception is
never early). Asserted:

- the path: each recorded tip against the re-run's within +-PATH_WINDOW_S (150 ms) of the
  same instant, median at most PATH_P50_TOLERANCE (2 mm) on a path 50-80 mm across;
- the timing: the tip at the same instant, median at most SAME_INSTANT_P50_TOLERANCE (8 mm;
  holding still is 73 mm off, a replay 100 ms late about 10 mm), and the time shift that fits
  best within BEST_LAG_MAX_S (50 ms): the re-run neither leads nor trails the recording.

Medians, because a stall of the machine (below) spoils the states after it, in either run;
the 90th percentiles are printed, not asserted. Measured with three other agents' test
suites on the two cores (load 6-7, the slave's state stamps showing gaps of 10-60 ms many
times a second in both runs): path median 0.7-1.3 mm, same-instant median 2.3-3.4 mm, best
lag -30..0 ms.

Not zero because the chain is deterministic only up to timing: the poses reach the
interpolator at other instants relative to its 1 kHz ticks than in the recording (delivery
jitter, loops that wake 50 us to a few ms late), so Ruckig re-plans from slightly different
states and the slave's steps sample the setpoints at other phases (at the task's 5-15 cm/s
each millisecond of shift is 0.05-0.15 mm); the start differs (the recording began within
the master's 1 mm placement tolerance of the start, the re-run within the ease-in's 0.5 mm);
and above all a stall of the machine in either run (of the original's interpolator or slave,
which a replay of the input cannot reproduce, or of the re-run's processes) puts the slave
behind by the stall times the speed until the interpolator has caught up: on a loaded VM
stalls of 20-150 ms happen several times a second. On an idle machine the errors are
expected to be several times smaller; these bounds are for the shared one.
"""

from __future__ import annotations

import os
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from node_procs import Bus, NodeProcess, run_lfd, wait_until

from runtime.bus.messages import ARMS, FaultEvent, MasterPose, Setpoint, SlaveState, decode
from runtime.nodes.interpolator import InterpolatorParams
from runtime.nodes.replay import ReplayParams
from runtime.recording import read_session

pytestmark = pytest.mark.timeout(240)

TASK, SPEED = "looping_single_arm", 2.0
"""The recorded demonstration: 5 s of looping (no contact, whose refusal would add a
discontinuity), its script played twice as fast as written (poses up to ~0.15 m/s)."""
PATH_P50_TOLERANCE = 2e-3
SAME_INSTANT_P50_TOLERANCE = 8e-3
BEST_LAG_MAX_S = 0.05
OFFSET_PERCENTILE = 5
"""The re-run's time offset: this percentile of (reception by the test - recorded stamp) of
the replayed poses (a reception is never early; the test process may receive late)."""
PATH_WINDOW_S = 0.15
PATH_WINDOW_LAGS = np.arange(-PATH_WINDOW_S, PATH_WINDOW_S + 1e-9, 0.002)
"""See the module docstring (m, s)."""
DEBUG_DUMP = os.environ.get("LFD_RERUN_DUMP", "")
"""A path to save both runs' right-tip paths to (.npz), for looking at a failure."""
RIGHT_OFF = (0.02, 0.02, 0.035)
"""The re-run slave's right tip at start (m): 3 cm from the nominal start (0.04, 0, 0.02)."""
SETTLE_TOLERANCE = ReplayParams(sessions=["x"]).settle_tolerance
MIN_RECORDED_RATE_HZ = 100.0
RECORD_ATTEMPTS = 2
"""A reference recording whose slave published fewer measured states per second (250
expected) stalled so much that it is recorded again (once)."""
WATCHDOG_S = 1.0
"""The slave's watchdog in both runs: the stalls of a loaded two-core VM (hundreds of ms
while other test suites run) must not fault it; what is tested here is the path."""
STAMP_SLACK_S = 0.01
"""A setpoint's stamp is taken at its put, which a loaded machine may delay after the tick
that computed it (s)."""
LIMIT_MARGIN = 1.02
"""Ruckig keeps its limits up to rounding; 2 % for the finite differences of the checks."""


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    for attempt in range(RECORD_ATTEMPTS):
        out = tmp_path_factory.mktemp("sessions")
        proc = run_lfd(
            "record", "--task", TASK, "--demos", "1", "--speed", str(SPEED),
            "--out", str(out), "--set", f"slave.watchdog_s={WATCHDOG_S}",
            # the re-run below is on the wall clock: so is the recording it reproduces (in
            # simulated time the chain master -> slave lags by two exchanges, 100 ms)
            "--clock", "real", timeout=150,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        path = out / "demo_000.mcap"
        session = read_session(path)
        rate = session.counts["lfd/slave/right/measured_cp"] / session.duration_s
        if rate >= MIN_RECORDED_RATE_HZ:
            return path
        print(f"recording {attempt + 1}: {rate:.0f} measured states/s, the machine stalled")
    raise AssertionError(
        f"{RECORD_ATTEMPTS} recordings with fewer than {MIN_RECORDED_RATE_HZ} measured states "
        "per second (250 expected): the machine is too loaded to record a reference"
    )


class Seen:
    """What the test's session receives: (rx time, payload or message) per key kind."""

    def __init__(self, bus: Bus) -> None:
        self.lock = threading.Lock()
        self.poses: list[tuple[float, str, bytes]] = []
        self.setpoints: list[tuple[float, Setpoint]] = []
        self.states: list[tuple[float, SlaveState]] = []
        self.faults: list[FaultEvent] = []
        p = bus.prefix
        self._sub(bus, f"{p}/master/*/measured_cp", self._pose)
        self._sub(bus, f"{p}/slave/*/servo_cp", self._setpoint)
        self._sub(bus, f"{p}/slave/*/measured_cp", self._state)
        self._sub(bus, f"{p}/fault/*", self._fault)

    @staticmethod
    def _sub(bus: Bus, key: str, fn: Any) -> None:
        bus._entities.append(bus.session.declare_subscriber(key, fn))

    def _pose(self, s: zenoh.Sample) -> None:
        with self.lock:
            self.poses.append((time.monotonic(), str(s.key_expr), s.payload.to_bytes()))

    def _setpoint(self, s: zenoh.Sample) -> None:
        msg = decode(s.payload.to_bytes(), Setpoint)
        with self.lock:
            self.setpoints.append((time.monotonic(), msg))

    def _state(self, s: zenoh.Sample) -> None:
        msg = decode(s.payload.to_bytes(), SlaveState)
        with self.lock:
            self.states.append((time.monotonic(), msg))

    def _fault(self, s: zenoh.Sample) -> None:
        with self.lock:
            self.faults.append(decode(s.payload.to_bytes(), FaultEvent))


@pytest.fixture(scope="module")
def rerun(
    recorded: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[Seen, str, str]]:
    """Slave (displaced), interpolator and replay of the recording's master poses."""
    tmp = tmp_path_factory.mktemp("rerun")
    bus = Bus(prefix=f"it_{uuid.uuid4().hex[:8]}")
    seen = Seen(bus)
    procs: list[NodeProcess] = []
    try:
        for name, kind, params in (
            ("slave", "slave", {"spin_us": 0, "watchdog_s": WATCHDOG_S, "publish_every": 4,
                                "initial_right_tip": list(RIGHT_OFF)}),
            ("interpolator", "interpolator", {"spin_us": 0}),
        ):  # fmt: skip
            procs.append(NodeProcess(tmp, name, kind, params, bus))
            wait_until(lambda n=name: bus.is_alive(n), 30, f"{name} alive")
        replay = NodeProcess(
            tmp,
            "replay",
            "replay",
            {"sessions": [str(recorded)], "keys": ["master/**"], "clock": "publish"},
            bus,
        )
        procs.append(replay)
        code = replay.wait(90)
        log = replay.log()
        assert code == 0, log[-3000:]
        time.sleep(0.2)
        yield seen, log, bus.prefix
    finally:
        for proc in procs:
            proc.kill()
        bus.close()


def _recorded_poses(path: Path) -> tuple[dict[bytes, int], dict[str, np.ndarray]]:
    """Payload -> publish time (ns, the master's stamp) of the recorded master poses; first
    pose per arm."""
    times, first = {}, {}
    for _key, _, pub_ns, payload in read_session(path).messages("lfd/master/*/measured_cp"):
        times[payload] = pub_ns
        msg = decode(payload, MasterPose)
        first.setdefault(msg.arm, np.asarray(msg.position))
    return times, first


def test_ease_in_reaches_the_first_pose_within_the_limits(
    recorded: Path, rerun: tuple[Seen, str, str]
) -> None:
    seen, log, _ = rerun
    times, first = _recorded_poses(recorded)
    replayed_at = [t for t, _, p in seen.poses if p in times]
    assert replayed_at, "no recorded pose was replayed"
    t_first = replayed_at[0]
    ease = [(t, decode(p, MasterPose)) for t, _, p in seen.poses if t < t_first]
    assert len(ease) > 50 and "ease-in of right, left" in log
    # the slave was away from the start and reached it before the recorded timing started
    before = [(t, s) for t, s in seen.states if t < t_first]
    for arm in ARMS:
        tips = np.array([s.position for _, s in before if s.arm == arm])
        assert tips.size, f"no measured state of the {arm} arm before the replay"
        if arm == "right":
            # it had somewhere to go (about 19 mm with the nominal tips of sim.scene)
            assert np.linalg.norm(tips[0] - first[arm]) > 0.01
        assert np.linalg.norm(tips[-1] - first[arm]) <= SETTLE_TOLERANCE + 1e-4, arm
    # the interpolator's setpoints never exceeded its limits: no jump
    limits = InterpolatorParams().limits()
    sps = [s for t, s in seen.setpoints if t < t_first]
    vel = np.abs([s.velocity for s in sps])
    acc = np.abs([s.acceleration for s in sps if s.acceleration is not None])
    assert vel.max() <= limits.max_velocity * LIMIT_MARGIN
    assert acc.max() <= limits.max_acceleration * LIMIT_MARGIN
    for arm in ARMS:  # no jump: displacement over 20 setpoints within the speed limit
        t = np.array([s.stamp_ns for s in sps if s.arm == arm]) / 1e9
        p = np.array([s.position for s in sps if s.arm == arm])
        w = 20
        moved = np.linalg.norm(p[w:] - p[:-w], axis=1)
        bound = np.sqrt(3) * limits.max_velocity * (t[w:] - t[:-w] + STAMP_SLACK_S)
        assert (moved <= bound * LIMIT_MARGIN).all(), (arm, (moved / bound).max())
    # the ease-in poses themselves kept the ease limits (speed)
    for arm in ARMS:
        t = np.array([m.stamp_ns for _, m in ease if m.arm == arm]) / 1e9
        p = np.array([m.position for _, m in ease if m.arm == arm])
        w = 10  # over 50 ms: the stamps are the put times, a few ms of jitter each
        speed = np.linalg.norm(p[w:] - p[:-w], axis=1) / (t[w:] - t[:-w])
        assert speed.max() <= ReplayParams(sessions=["x"]).ease_max_velocity * 1.05, arm
    refused = [f for f in seen.faults if f.node == "slave" and f.stamp_ns / 1e9 < t_first]
    assert not refused, refused  # no collision, workspace or joint-limit refusal on the way


def test_rerun_reproduces_the_recorded_slave_path(
    recorded: Path, rerun: tuple[Seen, str, str]
) -> None:
    seen, _, _ = rerun
    times, _ = _recorded_poses(recorded)
    matched = [(t, times[p]) for t, _, p in seen.poses if p in times]
    assert len(matched) == len(times), "every recorded pose is replayed once"
    offset = float(np.percentile([t - pub_ns / 1e9 for t, pub_ns in matched], OFFSET_PERCENTILE))
    start, end = matched[0][0], matched[-1][0]
    session = read_session(recorded)
    rec = [(m.message.stamp_ns / 1e9 + offset, m.message.position)
           for m in session.decoded("lfd/slave/right/measured_cp")]  # fmt: skip
    t_rec, p_rec = np.array([t for t, _ in rec]), np.array([p for _, p in rec])
    run = [(s.stamp_ns / 1e9, s.position) for _, s in seen.states if s.arm == "right"]
    t_run, p_run = np.array([t for t, _ in run]), np.array([p for _, p in run])
    inside = (t_rec >= start) & (t_rec <= end)
    assert inside.sum() > 200

    def error_at(lag: float) -> np.ndarray:
        run_then = [np.interp(t_rec[inside] + lag, t_run, p_run[:, k]) for k in range(3)]
        return np.linalg.norm(np.column_stack(run_then) - p_rec[inside], axis=1)

    error = error_at(0.0)
    path_error = np.min([error_at(lag) for lag in PATH_WINDOW_LAGS], axis=0)
    if DEBUG_DUMP:
        np.savez(DEBUG_DUMP, t_rec=t_rec, p_rec=p_rec, t_run=t_run, p_run=p_run,
                 matched=np.array(matched))  # fmt: skip
    p50, p90 = float(np.median(error)), float(np.percentile(error, 90))
    lags = np.arange(-0.2, 0.2001, 0.005)
    best = float(lags[np.argmin([np.median(error_at(lag)) for lag in lags])])
    print(
        f"re-run error of the right tip at the same instant: median {p50 * 1e3:.3f} mm, "
        f"p90 {p90 * 1e3:.3f} mm, max {error.max() * 1e3:.3f} mm over {error.size} states; "
        f"best lag {best * 1e3:+.0f} ms; path error (within +-{PATH_WINDOW_S * 1e3:.0f} ms): "
        f"median {np.median(path_error) * 1e3:.3f} mm, "
        f"p90 {np.percentile(path_error, 90) * 1e3:.3f} mm, max {path_error.max() * 1e3:.3f} mm"
    )
    assert float(np.median(path_error)) <= PATH_P50_TOLERANCE, np.median(path_error)
    assert p50 <= SAME_INSTANT_P50_TOLERANCE, (p50, p90)
    assert abs(best) <= BEST_LAG_MAX_S, best
