"""The node base: parameter validation, the kind registry, inboxes, publishers, counters,
logging, and the lifecycle of an in-process node on a real loopback session."""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import socket
import sys
import threading
import time
import types
from importlib.metadata import EntryPoint
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import msgpack
import msgspec
import pytest
import zenoh
from msgspec import Meta

import runtime.bus.node
import runtime.bus.node_main as node_main
from runtime.bus.messages import MasterPose, MessageError, Setpoint, Stats, decode, encode
from runtime.bus.node import (
    ENTRY_POINT_GROUP,
    Inbox,
    Node,
    NodeContext,
    Pub,
    available_node_kinds,
    broken_node_kinds,
    build_params,
    configure_logging,
    describe_params,
    get_node_kind,
    params_as_dict,
)
from runtime.bus.node_main import SpecError, build_node, load_spec
from runtime.bus.zenoh_config import ZenohSection
from runtime.nodes.echo import EchoNode, EchoParams, TickerNode

# ------------------------------------------------------------------------------ parameters


class P(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    rate_hz: Annotated[float, Meta(ge=1, le=5000, description="rate")] = 100.0
    count: Annotated[int, Meta(ge=0)] = 3
    enabled: bool = True
    label: Literal["a", "b"] = "a"
    arms: list[Literal["right", "left"]] = msgspec.field(default_factory=lambda: ["right"])
    gains: list[Annotated[float, Meta(ge=0)]] = msgspec.field(default_factory=lambda: [1.0, 2.0])
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scales: tuple[float, ...] = (1.0,)
    model: Path | None = None
    style: Literal["fast", "slow"] = "fast"
    extra: dict[str, Any] = msgspec.field(default_factory=dict)


def test_build_params_defaults_and_conversions() -> None:
    p = build_params(P, {"rate_hz": 500, "offset": [1, 2, 3], "scales": [2], "model": "m.npz"})
    assert p.rate_hz == 500.0 and isinstance(p.rate_hz, float)
    assert p.offset == (1.0, 2.0, 3.0) and all(isinstance(v, float) for v in p.offset)
    assert p.scales == (2.0,)
    assert p.model == Path("m.npz")
    assert p.count == 3 and p.arms == ["right"]
    assert build_params(P, None) == P()


def test_params_as_dict_round_trips() -> None:
    p = build_params(P, {"offset": [1, 2, 3], "model": "x/y.npz", "extra": {"k": [1, 2]}})
    d = params_as_dict(p)
    assert d["offset"] == [1.0, 2.0, 3.0] and d["model"] == "x/y.npz"
    assert build_params(P, d) == p


@pytest.mark.parametrize(
    ("mapping", "fragment"),
    [
        ({"rat_hz": 5}, "where: unknown parameter(s) rat_hz; allowed parameters: rate_hz"),
        ({"rate_hz": "fast"}, "where.rate_hz: expected a number, got 'fast'"),
        ({"rate_hz": True}, "where.rate_hz: expected a number, got true"),
        ({"rate_hz": math.nan}, "where.rate_hz: expected a finite number"),
        ({"rate_hz": 0.5}, "where.rate_hz: expected a value >= 1, got 0.5"),
        ({"rate_hz": 1e6}, "where.rate_hz: expected a value <= 5000"),
        ({"count": 1.5}, "where.count: expected an integer"),
        ({"count": -1}, "where.count: expected a value >= 0"),
        ({"enabled": "yes"}, "where.enabled: expected true or false"),
        ({"label": "c"}, "where.label: expected one of ['a', 'b'], got 'c'"),
        ({"arms": ["right", "middle"]}, "where.arms[1]: expected one of"),
        ({"arms": "right"}, "where.arms: expected an array"),
        ({"gains": [1.0, -2.0]}, "where.gains[1]: expected a value >= 0"),
        ({"offset": [1, 2]}, "where.offset: expected an array of 3 items, got 2"),
        ({"offset": [1, "x", 3]}, "where.offset[1]: expected a number"),
        ({"model": 3}, "where.model: expected a path string, got 3"),
        ({"style": "medium"}, "where.style: expected one of ['fast', 'slow']"),
        ({"extra": [1]}, "where.extra: expected a table"),
        ({"extra": {"x": math.inf}}, "where.extra.x: expected a finite number"),
    ],
)
def test_build_params_errors_name_the_field(mapping: dict, fragment: str) -> None:
    with pytest.raises(ValueError) as info:
        build_params(P, mapping, "where")
    assert fragment in str(info.value)


def test_build_params_not_a_table() -> None:
    with pytest.raises(ValueError, match=r"nodes\.x: expected a table"):
        build_params(P, [1, 2], "nodes.x")


def test_build_params_cross_field_check_is_prefixed() -> None:
    with pytest.raises(ValueError, match=r"^cfg: in_key and out_key must differ"):
        build_params(EchoParams, {"in_key": "a/b", "out_key": "a/b"}, "cfg")


def test_build_params_required_field() -> None:
    class Req(msgspec.Struct, frozen=True):
        needed: int

    with pytest.raises(ValueError, match=r"w\.needed: missing"):
        build_params(Req, {}, "w")
    assert build_params(Req, {"needed": 2}, "w").needed == 2


def test_describe_params_lists_metadata() -> None:
    rows = {r["name"]: r for r in describe_params(P)}
    assert rows["rate_hz"]["min"] == 1 and rows["rate_hz"]["help"] == "rate"
    assert rows["arms"]["default"] == ["right"]
    assert rows["offset"]["default"] == [0.0, 0.0, 0.0]
    assert next(r["name"] for r in describe_params(TickerNode)) == "rate_hz"


# ------------------------------------------------------------------------------ registry


def test_builtin_kinds_are_registered() -> None:
    kinds = available_node_kinds()
    assert kinds["echo"] is EchoNode and kinds["ticker"] is TickerNode
    assert get_node_kind("echo") is EchoNode
    assert get_node_kind("runtime.nodes.echo:TickerNode") is TickerNode


@pytest.mark.parametrize(
    ("name", "fragment"),
    [
        ("nope", "unknown node kind 'nope'; known kinds: "),
        ("no_such_module_xyz:Thing", "cannot load"),
        ("runtime.nodes.echo:Missing", "cannot load"),
        ("runtime.nodes.echo:EchoParams", "not a runtime.bus.node.Node subclass"),
        ("", "expected a name"),
    ],
)
def test_get_node_kind_errors(name: str, fragment: str) -> None:
    with pytest.raises(ValueError) as info:
        get_node_kind(name)
    assert fragment in str(info.value)


def test_broken_entry_point_is_skipped(monkeypatch: pytest.MonkeyPatch) -> None:
    real = runtime.bus.node.entry_points
    module = types.ModuleType("lfd_test_nodes_mod")
    module.NotANode = object  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "lfd_test_nodes_mod", module)
    extra = [
        EntryPoint("ghost", "lfd_no_such_package:Node", ENTRY_POINT_GROUP),
        EntryPoint("plain", "lfd_test_nodes_mod:NotANode", ENTRY_POINT_GROUP),
    ]

    def fake(**kwargs: str) -> list[EntryPoint]:
        found = list(real(**kwargs))
        return found + extra if kwargs.get("group") == ENTRY_POINT_GROUP else found

    monkeypatch.setattr(runtime.bus.node, "entry_points", fake)
    assert "echo" in available_node_kinds() and "ghost" not in available_node_kinds()
    assert {"ghost", "plain"} <= set(broken_node_kinds())
    with pytest.raises(ValueError, match="registered but failed to load"):
        get_node_kind("ghost")


# ------------------------------------------------------------------------------ context


def test_node_context_validation() -> None:
    assert NodeContext().zenoh == ZenohSection()
    with pytest.raises(ValueError, match="log_level"):
        NodeContext(log_level="LOUD")
    with pytest.raises(ValueError, match="prefix"):
        NodeContext(prefix="a//b")
    with pytest.raises(ValueError, match="heartbeat_hz"):
        NodeContext(heartbeat_hz=0)


def test_node_name_and_params_checked() -> None:
    with pytest.raises(ValueError, match="node name"):
        EchoNode("bad name", None, NodeContext())
    with pytest.raises(TypeError, match="params must be EchoParams"):
        EchoNode("e", P(), NodeContext())
    node = EchoNode("e", {"out_key": "x/y"}, NodeContext())
    assert node.params.out_key == "x/y"
    assert node.key("x/y") == "lfd/x/y"
    with pytest.raises(RuntimeError, match="no Zenoh session"):
        node.publisher("lfd/x", MasterPose)


# ------------------------------------------------------------------------------ inboxes


def _pose(i: int) -> MasterPose:
    return MasterPose(arm="right", position=(0.0, 0.0, float(i)), seq=i)


def test_latest_inbox_keeps_only_the_newest() -> None:
    inbox: Inbox[MasterPose] = Inbox("k", MasterPose, "latest", threading.Event())
    assert inbox.latest is None and inbox.take() is None and inbox.age_s() is None
    for i in range(3):
        inbox._push(_pose(i))
    assert inbox.received == 3 and inbox.dropped == 2 and len(inbox) == 1
    assert inbox.take().seq == 2
    assert inbox.take() is None
    assert inbox.latest.seq == 2  # sticky
    assert inbox.age_s() is not None and inbox.age_s() >= 0


def test_fifo_inbox_never_drops() -> None:
    inbox: Inbox[MasterPose] = Inbox("k", MasterPose, "fifo", threading.Event())
    for i in range(1000):
        inbox._push(_pose(i))
    assert inbox.dropped == 0 and len(inbox) == 1000
    assert inbox.take().seq == 0
    assert [m.seq for m in inbox.drain()] == list(range(1, 1000))
    assert len(inbox) == 0


def test_inbox_get_times_out_wakes_on_data_and_on_stop() -> None:
    stopping = threading.Event()
    inbox: Inbox[MasterPose] = Inbox("k", MasterPose, "fifo", stopping)
    t0 = time.monotonic()
    assert inbox.get(timeout=0.05) is None
    assert time.monotonic() - t0 >= 0.04
    timer = threading.Timer(0.05, inbox._push, args=(_pose(7),))
    timer.start()
    assert inbox.get(timeout=5.0).seq == 7
    stop = threading.Timer(0.05, stopping.set)
    stop.start()
    t0 = time.monotonic()
    assert inbox.get() is None  # no timeout: returns because the node stops
    assert time.monotonic() - t0 < 2.0


def test_bad_inbox_mode() -> None:
    with pytest.raises(ValueError, match="'latest' or 'fifo'"):
        Inbox("k", MasterPose, "ring", threading.Event())


# ------------------------------------------------------------------------------ publisher


class _FakeZenohPublisher:
    def __init__(self) -> None:
        self.payloads: list[bytes] = []

    def put(self, payload: bytes) -> None:
        self.payloads.append(payload)


def test_pub_stamps_seq_and_time_and_checks_type() -> None:
    fake = _FakeZenohPublisher()
    pub: Pub[MasterPose] = Pub(fake, "k", MasterPose)  # type: ignore[arg-type]
    before = time.monotonic_ns()
    sent = [pub.put(_pose(100)) for _ in range(3)]
    assert [m.seq for m in sent] == [0, 1, 2]
    decoded = [decode(p, MasterPose) for p in fake.payloads]
    assert [m.seq for m in decoded] == [0, 1, 2]
    assert all(m.stamp_ns >= before for m in decoded)
    original = MasterPose(arm="left", position=(1.0, 2.0, 3.0), seq=42, stamp_ns=5)
    pub.put(original, restamp=False)
    assert decode(fake.payloads[-1], MasterPose) == original
    with pytest.raises(TypeError, match="expected MasterPose, got Setpoint"):
        pub.put(Setpoint(arm="right", position=(0.0, 0.0, 0.0)))
    assert pub.sent == 4


# ------------------------------------------------------------------------------ counters, logs


def test_counters_include_rejects_per_key_and_reason() -> None:
    node = EchoNode("e", None, NodeContext())
    node.count("custom", 2)
    node.count("custom")
    node.rejects.record("lfd/a", MessageError("not_msgpack", "x"))
    node.rejects.record("lfd/a", MessageError("not_msgpack", "x"))
    node.rejects.record("lfd/b", MessageError("not_finite", "y"))
    c = node.counters()
    assert c["custom"] == 3
    assert c["rejected.not_msgpack[lfd/a]"] == 2
    assert c["rejected.not_finite[lfd/b]"] == 1
    assert c["rejected.not_msgpack"] == 2 and c["rejected"] == 3
    Stats(node="e", counters=c)  # the counters fit the Stats message


def test_log_lines_carry_the_node_name(capsys: pytest.CaptureFixture[str]) -> None:
    root = logging.getLogger()
    saved = (list(root.handlers), root.level)
    try:
        log = configure_logging("slave7", "INFO")
        log.info("hello")
        logging.getLogger("runtime.control.loop").warning("from a library")
        logging.getLogger("slave7").debug("hidden")
    finally:
        for h in list(root.handlers):
            if h not in saved[0]:
                root.removeHandler(h)
        root.setLevel(saved[1])
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2
    assert lines[0].split()[2:] == ["slave7", "INFO", "hello"]
    assert lines[1].split()[2] == "slave7.runtime.control.loop"


# ------------------------------------------------------------------------------ lifecycle


class _Probe(Node):
    """A node that records its lifecycle; fails where told to."""

    kind: ClassVar[str] = "probe"
    fail_in: ClassVar[str] = ""

    def setup(self) -> None:
        self.events = ["setup"]
        if self.fail_in == "setup":
            raise RuntimeError("setup failed on purpose")
        self.inbox = self.subscribe(self.key("probe/in"), MasterPose, "fifo")

    def run(self) -> None:
        self.events.append("run")
        if self.fail_in == "run":
            raise RuntimeError("run failed on purpose")
        while not self.stopping.is_set():
            msg = self.inbox.get(timeout=0.1)
            if msg is not None and msg.seq == 99:
                self.request_stop("got 99")

    def teardown(self) -> None:
        self.events.append("teardown")


def _run_in_thread(node: Node) -> tuple[threading.Thread, list[int]]:
    result: list[int] = []
    thread = threading.Thread(target=lambda: result.append(node.main()), daemon=True)
    thread.start()
    return thread, result


def _wait(cond: Any, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return False


@pytest.mark.timeout(30)
def test_in_process_lifecycle_counts_rejects_and_stops_cleanly() -> None:
    """Setup, alive token, rejected payload counted, valid message handled, clean exit 0."""
    rendezvous = f"tcp/127.0.0.1:{_free_port()}"
    observer = zenoh.open(ZenohSection(listen=[rendezvous]).to_zenoh_config())
    try:
        ctx = NodeContext(
            prefix="unit_lc", zenoh=ZenohSection(connect=[rendezvous]), heartbeat_hz=20
        )
        node = _Probe("probe1", None, ctx)
        tokens: list[str] = []
        observer.liveliness().declare_subscriber(
            "unit_lc/alive/*", lambda s: tokens.append(f"{s.kind}:{s.key_expr}"), history=True
        )
        stats: list[Stats] = []
        observer.declare_subscriber(
            "unit_lc/stats/probe1", lambda s: stats.append(decode(s.payload.to_bytes(), Stats))
        )
        thread, result = _run_in_thread(node)
        assert _wait(lambda: "SampleKind.PUT:unit_lc/alive/probe1" in tokens), tokens
        pub = observer.declare_publisher("unit_lc/probe/in")
        pub.put(msgpack.packb([1, 2]))
        assert _wait(lambda: stats and stats[-1].counters.get("rejected.not_a_map", 0) == 1)
        pub.put(encode(_pose(99)))
        thread.join(timeout=10)
        assert result == [0]
        assert node.events == ["setup", "run", "teardown"]
        assert node.stop_reason == "got 99"
        assert _wait(lambda: "SampleKind.DELETE:unit_lc/alive/probe1" in tokens), tokens
    finally:
        observer.close()


@pytest.mark.timeout(30)
@pytest.mark.parametrize("where", ["setup", "run"])
def test_failure_gives_exit_code_1_and_still_tears_down(
    where: str, caplog: pytest.LogCaptureFixture
) -> None:
    class Failing(_Probe):
        fail_in = where

    node = Failing("failing", None, NodeContext(prefix="unit_fail"))
    with caplog.at_level(logging.ERROR):
        assert node.main() == 1
    assert node.events[-1] == "teardown"
    assert ("run" in node.events) == (where == "run")
    assert f"{where} failed on purpose" in caplog.text
    assert node.session is None


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.mark.timeout(30)
def test_node_main_keeps_a_signal_received_while_building(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A SIGTERM before the node exists still gives a clean stop (exit 0), not a kill."""
    spec = tmp_path / "n.json"
    spec.write_text(json.dumps({"name": "early", "kind": "echo", "prefix": "unit_early"}))
    real_build = node_main.build_node
    built: list[Node] = []

    def build_then_signal(*args: Any) -> Node:
        os.kill(os.getpid(), signal.SIGTERM)  # delivered to the provisional handler
        built.append(real_build(*args))
        return built[-1]

    monkeypatch.setattr(node_main, "build_node", build_then_signal)
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    root = logging.getLogger()
    handlers = list(root.handlers)
    try:
        assert node_main.main(["--spec", str(spec)]) == 0
    finally:
        for s, h in saved.items():
            signal.signal(s, h)
        for h in list(root.handlers):
            if h not in handlers:
                root.removeHandler(h)
    assert built[0].stop_reason == "SIGTERM"


def test_node_main_bad_spec_files(tmp_path: Path) -> None:
    path = tmp_path / "s.json"
    cases = [
        ("not json", "not JSON"),
        ("[1]", "expected a JSON object"),
        (json.dumps({"kind": "echo"}), "missing key(s) name"),
        (json.dumps({"name": "a", "kind": "echo", "colour": 1}), "unknown key(s) colour"),
        (json.dumps({"name": "a", "kind": "echo", "log_level": "LOUD"}), "log_level"),
        (json.dumps({"name": "a", "kind": "echo", "params": [1]}), "params: expected an object"),
    ]
    for text, fragment in cases:
        path.write_text(text)
        with pytest.raises(SpecError) as info:
            load_spec(path)
        assert fragment in str(info.value) and str(path) in str(info.value)
    with pytest.raises(SpecError, match=r"^S: unknown node kind 'teleport'"):
        build_node({"name": "a", "kind": "teleport"}, "S")
    with pytest.raises(SpecError, match=r"^S: zenoh\.mode"):
        build_node({"name": "a", "kind": "echo", "zenoh": {"mode": "x"}}, "S")
    with pytest.raises(SpecError, match=r"^S: params\.msg_kind: expected one of"):
        build_node({"name": "a", "kind": "echo", "params": {"msg_kind": "x"}}, "S")
    with pytest.raises(SpecError, match=r"^S: node name 'a b'"):
        build_node({"name": "a b", "kind": "echo"}, "S")
