"""Fuzz every key the interpolator, the slave, the recorder and the replay node subscribe
to, through real processes.

Hostile payloads (``tests/hostile.py``: random bytes, truncated msgpack, deep nesting, huge
declared lengths, wrong types, NaN and infinity, wrong lengths, wrong arm, wrong kind) are
published on each key; the expected verdict of each payload comes from the protocol's own
decoder (:meth:`runtime.bus.keys.Keys.decode`). Then: no node died, every rejection is
counted (per key: rejected = the invalid payloads sent, and every valid one received),
resident memory stayed bounded and both 1 kHz loops kept ticking: at least half the rate of
a control pass, in which this process makes, checks and paces the same payloads but puts them
on a key nobody subscribes to (on 2 cores the sender's own work takes CPU from the loops; the
speed itself is a benchmark's business), with a console streaming valid poses through both
passes so that the chain teleoperates in each. The
recorder (raw subscription: it decodes nothing on the way in) records every payload of the
fuzzed keys as received, writes what it receives and drops nothing; after its SIGINT a fresh
reader reads its file back with at least every payload sent on every key. The replay node
(paused, on a small recording) counts every rejection on its control key. The planner's
``plan`` and ``select`` queryables get hostile queries: one reply to each (an error reply, or
a refusal of a valid request), every rejection counted, and a real plan served afterwards.
Default run: 300 payloads per key; ``-m slow``: 100 000 per key.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh
from hostile import hostile_payloads, valid_example
from node_procs import Bus, NodeProcess, wait_until
from teleop_procs import MasterStreamer

from runtime.bus.keys import Keys
from runtime.bus.messages import (
    ARMS,
    EmergencyStop,
    MasterPose,
    Message,
    MessageError,
    PlannerSelect,
    PlanReply,
    PlanRequest,
    ReplayControl,
    SessionEvent,
    Setpoint,
    Stats,
    TrajectoryMsg,
    decode,
    encode,
)
from runtime.recording import SessionWriter, make_session_metadata, read_session
from sim.instruments import NOMINAL_LEFT_TIP as LEFT
from sim.instruments import NOMINAL_RIGHT_TIP as RIGHT

pytestmark = pytest.mark.timeout(600)
MAX_RSS_GROWTH_MB = 64
PUBLISH_HZ = 2000.0  # hostile payloads per second over all keys (a flood at twice the loop rate)
MIN_RATE_FRACTION = 0.5  # of the rate in the control pass (the machine is shared: no absolute aim)


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for {pid}")


LOOPS = ("interp", "slave")
"""The fixed-rate loops (their rate is checked)."""
REC_KEYS = ["master/**", "interpolator/**", "safety/**", "session/**", "slave/*/servo_cp"]
"""What the recorder records: every fuzzed key (the replay's control key aside)."""


def _targets(keys: Keys) -> dict[str, tuple[type[Message], tuple[str, ...]]]:
    """key -> (message type, the nodes that decode it: they count its rejections)."""
    return {
        keys.master_measured_cp("right"): (MasterPose, ("interp",)),
        keys.master_measured_cp("left"): (MasterPose, ("interp",)),
        keys.interpolator_move_cp(): (TrajectoryMsg, ("interp",)),
        keys.estop(): (EmergencyStop, ("interp",)),
        keys.session_event(): (SessionEvent, ("interp", "slave")),
        keys.slave_servo_cp("right"): (Setpoint, ("slave",)),
        keys.slave_servo_cp("left"): (Setpoint, ("slave",)),
        keys.replay_control("replay"): (ReplayControl, ("replay",)),
    }


def _small_recording(path: Path) -> Path:
    """A recording of a few Stats messages (all the paused replay node needs), at ``path``."""
    k = Keys("lfd")
    meta = make_session_metadata(node="rec", prefix="lfd", keys=["**"], task="t")
    with SessionWriter(path, meta, keys=k) as w:
        for i in range(10):
            t = (1 + i) * 10_000_000
            w.write(k.stats("x"), encode(Stats(seq=i, stamp_ns=t, node="x")), t)
    return path


def _start_nodes(
    start: Callable[..., NodeProcess], tmp_path: Path, names: tuple[str, ...]
) -> dict[str, NodeProcess]:
    """Start the nodes ``names`` (of interp, slave, rec, replay)."""
    replay = {
        "sessions": [str(_small_recording(tmp_path / "small.mcap"))],
        "paused": True,
        "ease_in": False,
        "wait_subscribers_s": 0.0,
    }
    recorder = {"keys": REC_KEYS, "split_on_events": False, "out_dir": "fuzzed"}
    kinds = {
        "interp": ("interpolator", {}),
        "slave": ("slave", {"spin_us": 0}),
        "rec": ("recorder", recorder),
        "replay": ("replay", replay),
    }
    return {n: start(n, kinds[n][0], kinds[n][1], heartbeat_hz=5.0) for n in names}


def _counted(stats: list[Stats], key: str) -> tuple[int, int]:
    """(rejected, received) on ``key`` in the newest Stats."""
    if not stats:
        return 0, 0
    c = stats[-1].counters
    rejected = sum(n for k, n in c.items() if k.startswith("rejected.") and k.endswith(f"[{key}]"))
    return rejected, c.get(f"received[{key}]", 0)


def _fuzz(
    bus: Bus,
    start: Callable[..., NodeProcess],
    tmp_path: Path,
    per_key: int,
    names: tuple[str, ...] = LOOPS,
) -> None:
    """Fuzz the keys of the nodes ``names``: the recorder ("rec") records every key."""
    keys = Keys(bus.prefix)
    procs = _start_nodes(start, tmp_path, names)
    loops = [n for n in LOOPS if n in procs]
    targets = {
        key: (msg_type, tuple(n for n in nodes if n in procs))
        for key, (msg_type, nodes) in _targets(keys).items()
        if "rec" in procs or set(nodes) & set(procs)
    }
    stats = {n: bus.collect(keys.stats(n), Stats) for n in procs}
    wait_until(lambda: all(len(s) >= 2 for s in stats.values()), 20, "Stats of every node")
    rss0 = {n: _rss_mb(p.proc.pid) for n, p in procs.items()}
    # Both passes run while a console streams valid poses (both arms held at the nominal
    # tips, 200 Hz), so that the chain teleoperates in each. The control pass: the same
    # payloads, made, checked and paced by this process just as in the fuzz, but put on a
    # key nobody subscribes to. On a 2-core machine the sender's own work takes CPU from the
    # loops; the loops' rate in the control pass is the baseline.
    console = MasterStreamer(bus, lambda _t: dict(zip(ARMS, (RIGHT, LEFT), strict=True)))
    if "interp" in procs:
        console.start()
    try:
        control = f"{bus.prefix}/fuzz_control"
        baseline: dict[str, float] = {}  # no loop (recorder, replay): no control pass
        if loops:
            baseline = _loop_rates(
                stats, loops, lambda: _publish(bus, keys, targets, per_key, control)
            )
        expected: dict[str, int] = {}
        rates = _loop_rates(
            stats, loops, lambda: expected.update(_publish(bus, keys, targets, per_key))
        )
    finally:
        console.stop()

    def all_counted() -> bool:  # received >=: the interpolator publishes servo_cp too
        return all(
            _counted(stats[node], key)[0] == expected[key]
            and _counted(stats[node], key)[1] >= per_key - expected[key]
            for key, (_, nodes) in targets.items()
            for node in nodes
        )

    def recorded() -> bool:
        if "rec" not in procs:
            return True
        c = stats["rec"][-1].counters
        return c.get("recorder.written", 0) >= per_key * (len(targets) - 1)

    try:
        wait_until(all_counted, 60 + per_key / 200, "every payload counted by every node")

    except AssertionError:
        seen = {
            (node, key): (_counted(stats[node], key), expected[key])
            for key, (_, nodes) in targets.items()
            for node in nodes
        }
        raise AssertionError(f"(rejected, received) vs expected rejections: {seen}") from None
    try:
        wait_until(recorded, 30 + per_key / 200, "every payload written by the recorder")
    except AssertionError:
        raise AssertionError(f"recorder: {stats['rec'][-1].counters}") from None
    for name, proc in procs.items():
        assert proc.proc.poll() is None and bus.is_alive(name), f"{name} died:\n{proc.log()}"
        growth = _rss_mb(proc.proc.pid) - rss0[name]
        assert growth < MAX_RSS_GROWTH_MB, f"{name}: resident memory grew by {growth:.0f} MB"
    for name in loops:
        assert rates[name] > MIN_RATE_FRACTION * baseline[name], (
            f"{name}: {rates[name]:.0f} Hz while fuzzed, {baseline[name]:.0f} Hz in the "
            "control pass"
        )
    assert sum(expected.values()) > 0.9 * per_key * len(expected)  # nearly all are invalid
    if "rec" in procs:
        _check_recording(bus, procs["rec"], stats["rec"], tmp_path, per_key)


def _publish(
    bus: Bus,
    keys: Keys,
    targets: dict[str, tuple[type[Message], tuple[str, ...]]],
    per_key: int,
    on_key: str | None = None,
) -> dict[str, int]:
    """Put ``per_key`` hostile payloads for each target key at ``PUBLISH_HZ``, on that key
    (or all on ``on_key``); return the number the protocol's decoder rejects, per key."""
    expected: dict[str, int] = {}
    for seed, (key, (msg_type, _)) in enumerate(targets.items()):
        arm = "left" if "/left/" in key else "right"
        pub = bus.session.declare_publisher(
            on_key or key, congestion_control=zenoh.CongestionControl.BLOCK, express=False
        )
        rejected = 0
        next_t = time.monotonic()
        for _, payload in hostile_payloads(valid_example(msg_type, arm), per_key, seed):
            try:
                keys.decode(key, payload, msg_type)
            except MessageError:
                rejected += 1
            next_t += 1.0 / PUBLISH_HZ
            time.sleep(max(0.0, next_t - time.monotonic()))
            pub.put(payload)
        expected[key] = rejected
        pub.undeclare()
    return expected


def _loop_rates(
    stats: dict[str, list[Stats]], loops: list[str], run: Callable[[], object]
) -> dict[str, float]:
    """Each loop's tick rate (Hz) while ``run()`` runs, from the Stats it publishes."""
    first = {n: _next_stats(stats[n]) for n in loops}
    run()
    last = {n: _next_stats(stats[n]) for n in loops}
    return {
        n: (last[n].ticks - first[n].ticks) / ((last[n].stamp_ns - first[n].stamp_ns) / 1e9)
        for n in loops
    }


def _next_stats(stats: list[Stats]) -> Stats:
    """The next Stats a node publishes (its ticks and stamp are taken together)."""
    n = len(stats)
    wait_until(lambda: len(stats) > n, 10, "the next Stats")
    return stats[n]


def _check_recording(
    bus: Bus, rec: NodeProcess, stats: list[Stats], tmp_path: Path, per_key: int
) -> None:
    """The recorder wrote all it received, dropped nothing; its file holds every payload."""
    counters = stats[-1].counters
    assert counters.get("recorder.dropped", 0) == 0, counters
    rec.signal(signal.SIGINT)
    assert rec.wait(30) == 0, rec.log()
    session = read_session(tmp_path / "fuzzed" / "session.mcap")
    assert not session.recovered and session.outcome == "stopped"
    fuzzed = [k for k in _targets(Keys(bus.prefix)) if "/replay/" not in k]
    short = {k: session.counts.get(k, 0) for k in fuzzed if session.counts.get(k, 0) < per_key}
    assert not short, f"recorded fewer than the {per_key} payloads sent: {short}"
    assert sum(1 for _ in session.messages()) == session.message_count


def test_fuzzed_inputs_are_counted_and_no_node_dies(
    bus: Bus, start: Callable[..., NodeProcess], tmp_path: Path
) -> None:
    _fuzz(bus, start, tmp_path, per_key=300)


def test_fuzzed_recorder_records_everything_and_replay_counts_its_rejections(
    bus: Bus, start: Callable[..., NodeProcess], tmp_path: Path
) -> None:
    _fuzz(bus, start, tmp_path, per_key=300, names=("rec", "replay"))


@pytest.mark.slow
@pytest.mark.timeout(1800)  # two passes of 8 keys x 100 000 payloads at 2 kHz: 14 minutes
def test_fuzzed_inputs_100k_per_key(
    bus: Bus, start: Callable[..., NodeProcess], tmp_path: Path
) -> None:
    _fuzz(bus, start, tmp_path, per_key=100_000)


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_fuzzed_recorder_and_replay_100k_per_key(
    bus: Bus, start: Callable[..., NodeProcess], tmp_path: Path
) -> None:
    _fuzz(bus, start, tmp_path, per_key=100_000, names=("rec", "replay"))


def _fuzz_planner(bus: Bus, start: Callable[..., NodeProcess], per_key: int) -> None:
    """Hostile queries on the planner's plan and select queryables: each gets one reply (an
    error reply when it does not decode, a refusal when valid), every rejection is counted,
    the node stays alive and serves a real plan afterwards."""
    keys = Keys(bus.prefix)
    stats = bus.collect(keys.stats("planner"), Stats)
    params = {"tasks": ["touch_and_return"], "n_demos": 9, "seed": 0}
    planner = start("planner", "planner", params, heartbeat_hz=5.0)
    targets = {keys.planner_plan(): PlanRequest, keys.planner_select(): PlannerSelect}
    expected: dict[str, int] = {}
    for seed, (key, msg_type) in enumerate(targets.items()):
        rejected = 0
        for _, payload in hostile_payloads(valid_example(msg_type), per_key, seed):
            try:
                keys.decode(key, payload, msg_type)
            except MessageError:
                rejected += 1
            replies = list(bus.session.get(key, payload=payload, timeout=10.0))
            assert len(replies) == 1, f"{key}: {len(replies)} replies to {payload[:40]!r}"
        expected[key] = rejected

    def counted() -> bool:
        return bool(stats) and all(_counted(stats, k)[0] == n for k, n in expected.items())

    try:
        wait_until(counted, 20, "every rejected query counted")
    except AssertionError:
        got = {k: _counted(stats, k) for k in expected}
        raise AssertionError(f"(rejected, received) {got} vs expected {expected}") from None
    assert planner.proc.poll() is None and bus.is_alive("planner"), planner.log()
    ok = PlanRequest(
        request_id="after", task="touch_and_return", initial_condition=(-0.065, 0.004, -0.027)
    )
    replies = list(bus.session.get(keys.planner_plan(), payload=encode(ok), timeout=20.0))
    assert len(replies) == 1 and replies[0].ok is not None
    assert decode(replies[0].ok.payload.to_bytes(), PlanReply).ok
    # most are invalid (a request has many optional fields: more mutations stay valid)
    assert sum(expected.values()) > 0.75 * per_key * len(expected)


def test_fuzzed_planner_queries_get_replies_and_are_counted(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    _fuzz_planner(bus, start, per_key=300)


@pytest.mark.slow
def test_fuzzed_planner_queries_100k_per_key(bus: Bus, start: Callable[..., NodeProcess]) -> None:
    _fuzz_planner(bus, start, per_key=100_000)
