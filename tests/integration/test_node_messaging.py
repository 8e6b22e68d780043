"""Node processes on loopback: messages between two nodes over direct gossip links, malformed
payloads counted and survived, clean exit on SIGTERM/SIGINT with the token withdrawn,
non-zero exit on failure, and a bad spec refused."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import msgpack
import pytest
import zenoh
from node_procs import REPO, Bus, NodeProcess, wait_until

from runtime.bus.messages import Heartbeat, MasterPose, Setpoint, Stats, decode, encode
from runtime.bus.zenoh_config import ZenohSection

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def start(tmp_path: Path, bus: Bus) -> Iterator[Callable[..., NodeProcess]]:
    """``start(name, kind, params)`` -> NodeProcess; every process is killed at the end."""
    procs: list[NodeProcess] = []

    def _start(name: str, kind: str, params: dict | None = None, **kw: object) -> NodeProcess:
        proc = NodeProcess(tmp_path, name, kind, params, bus, **kw)  # type: ignore[arg-type]
        procs.append(proc)
        return proc

    try:
        yield _start
    finally:
        for proc in procs:
            proc.kill()


def _wait_alive(bus: Bus, proc: NodeProcess, timeout: float = 15.0) -> None:
    def alive() -> bool:
        if proc.proc.poll() is not None:
            raise AssertionError(f"{proc.name} exited early:\n{proc.log()}")
        return bus.is_alive(proc.name)

    wait_until(alive, timeout, f"{proc.name} to be alive")


def test_messages_flow_directly_between_two_node_processes(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    """ticker -> echo -> observer; the flow goes on after the rendezvous session is gone."""
    p = bus.prefix
    admin = {"zenoh": {**bus.node_zenoh(), "extra": {"adminspace/enabled": True}}}
    ticker = start("ticker1", "ticker", {"rate_hz": 200, "out_key": "t/tick"}, spec_extra=admin)
    echo = start(
        "echo1",
        "echo",
        {"in_key": "t/tick", "out_key": "t/tock", "msg_kind": "setpoint"},
        spec_extra=admin,
    )
    _wait_alive(bus, ticker)
    _wait_alive(bus, echo)
    # Both node processes listen on loopback only (their admin space tells their locators).
    locators = wait_until(lambda: _peer_locators(bus.session, 2), 10, "two nodes' admin space")
    assert len(locators) == 2, locators
    for locs in locators.values():
        assert locs and all(loc.startswith("tcp/127.0.0.1:") for loc in locs), locators
    # A second observer that also only knows the rendezvous: it must keep receiving after the
    # rendezvous closes, which needs direct links ticker -> echo -> observer from gossip.
    obs = zenoh.open(ZenohSection(connect=[bus.endpoint]).to_zenoh_config())
    try:
        tocks: list[Setpoint] = []
        sub = obs.declare_subscriber(
            f"{p}/t/tock", lambda s: tocks.append(decode(s.payload.to_bytes(), Setpoint))
        )
        wait_until(lambda: len(tocks) >= 20, 10, "echoed ticks at the observer")
        assert all(m.source == "ticker" for m in tocks)
        seqs = [m.seq for m in tocks]
        assert seqs == sorted(seqs), "echo must keep the ticker's sequence numbers, in order"

        bus.close()  # the rendezvous peer disappears
        seen = len(tocks)
        last_seq = tocks[-1].seq
        wait_until(lambda: len(tocks) >= seen + 50, 10, "ticks after the rendezvous closed")
        assert tocks[-1].seq > last_seq + 40
        sub.undeclare()
    finally:
        obs.close()
    assert ticker.proc.poll() is None and echo.proc.poll() is None


def _peer_locators(session: zenoh.Session, n: int) -> dict[str, list[str]] | None:
    """Locators of the other peers that expose their admin space (None until ``n`` answer)."""
    out = {}
    for reply in session.get("@/*/peer", timeout=2.0):
        if reply.ok is not None:
            info = json.loads(reply.ok.payload.to_bytes())
            out[info["zid"]] = info["locators"]
    return out if len(out) >= n else None


def _wire(**fields: object) -> dict:
    base = encode(MasterPose(arm="right", position=(0.1, 0.2, 0.3)))
    obj = msgpack.unpackb(base)
    obj.update(fields)
    return obj


def _malformed_payloads() -> dict[str, bytes]:
    """One payload per rejection reason the node must survive."""
    missing = _wire()
    del missing["position"]
    return {
        "not_msgpack": b"\xc1\x00 definitely not msgpack",
        "not_a_map": msgpack.packb([1, 2, 3]),
        "wrong_kind": encode(Setpoint(arm="right", position=(0.0, 0.0, 0.0))),
        "not_finite": msgpack.packb(_wire(position=[0.1, math.nan, 0.3])),
        "missing_field": msgpack.packb(missing),
        "wrong_type": msgpack.packb(_wire(position="here")),
        "bad_length": msgpack.packb(_wire(position=[0.1, 0.2])),
        "bad_version": msgpack.packb(_wire(v=99)),
        "unknown_kind": msgpack.packb(_wire(kind="teleport")),
    }


def test_malformed_payloads_are_counted_and_survived(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    p = bus.prefix
    echo = start("echo2", "echo", {"in_key": "e/ping", "out_key": "e/pong"})
    stats = bus.collect(f"{p}/stats/echo2", Stats)
    pongs = bus.collect(f"{p}/e/pong", MasterPose)
    _wait_alive(bus, echo)
    # BLOCK: each malformed payload is sent once and must be counted once, so none may be
    # dropped on a congested link (a CI run on a loaded VM lost some with DROP).
    ping = bus.publisher(f"{p}/e/ping", block=True)
    key = f"{p}/e/ping"
    # Gossip links take a moment: send valid pings until one comes back.
    wait_until(
        lambda: ping.put(encode(MasterPose(arm="left", position=(0.0, 0.0, 0.0)))) or pongs,
        10,
        "a first echo",
    )
    bad = _malformed_payloads()
    for payload in bad.values():
        ping.put(payload)
    valid = MasterPose(arm="right", position=(1.0, 2.0, 3.0), seq=12345)
    # Send the valid message until its echo comes back rather than rely on one sample.
    wait_until(
        lambda: ping.put(encode(valid)) or any(m.seq == 12345 for m in pongs),
        10,
        "the valid message after garbage",
    )
    assert next(m for m in pongs if m.seq == 12345).position == (1.0, 2.0, 3.0)

    def all_counted() -> bool:
        c = stats[-1].counters if stats else {}
        return all(c.get(f"rejected.{reason}[{key}]") == 1 for reason in bad)

    try:
        wait_until(all_counted, 10, "every rejection counted in Stats")
    except AssertionError as exc:
        raise AssertionError(f"{exc}; the last Stats: {stats[-1:]}") from None
    counters = stats[-1].counters
    assert counters["rejected"] == len(bad)
    assert echo.proc.poll() is None, echo.log()
    assert "rejected payload on" in echo.log()
    assert bus.is_alive("echo2")


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_gives_exit_0_and_withdraws_the_token(
    bus: Bus, start: Callable[..., NodeProcess], signum: int
) -> None:
    p = bus.prefix
    heartbeats = bus.collect(f"{p}/heartbeat/sig1", Heartbeat)
    stats = bus.collect(f"{p}/stats/sig1", Stats)
    node = start("sig1", "ticker", {"rate_hz": 100, "out_key": "s/tick"})
    _wait_alive(bus, node)
    wait_until(lambda: heartbeats, 10, "a heartbeat")
    assert heartbeats[0].state == "ENABLED"
    # The ticker's loop statistics reach its Stats messages.
    wait_until(lambda: stats and stats[-1].ticks > 10, 10, "loop stats in Stats")
    assert stats[-1].rate_hz == 100.0
    assert stats[-1].counters[f"sent[{p}/s/tick]"] > 0
    node.signal(signum)
    assert node.wait(15) == 0, node.log()
    wait_until(
        lambda: bus.token_events("sig1")[-1:] == ["SampleKind.DELETE"], 10, "token withdrawn"
    )
    log = node.log()
    assert f"exit 0 ({signal.Signals(signum).name})" in log
    assert "loop sig1:" in log and "Traceback" not in log
    wait_until(lambda: heartbeats[-1].state == "DISABLED", 5, "the last heartbeat")


def test_failing_node_exits_1_with_traceback(bus: Bus, start: Callable[..., NodeProcess]) -> None:
    node = start("fail1", "ticker", {"rate_hz": 100, "fail_after_s": 0.3, "publish": False})
    _wait_alive(bus, node)
    assert node.wait(15) == 1
    wait_until(lambda: bus.token_events("fail1")[-1:] == ["SampleKind.DELETE"], 10, "token gone")
    log = node.log()
    assert "Traceback" in log and "fail_after_s=0.3 reached" in log


def test_bad_spec_exits_2_naming_the_key(tmp_path: Path) -> None:
    spec = tmp_path / "bad.json"
    spec.write_text(
        json.dumps({"name": "x", "kind": "ticker", "params": {"rate_hz": -5}}), encoding="utf-8"
    )
    out = subprocess.run(
        [sys.executable, "-m", "runtime.bus.node_main", "--spec", str(spec)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2
    assert "params.rate_hz: expected a value >= 1.0, got -5" in out.stderr
