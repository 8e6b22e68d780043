"""The Rerun bridge's pure core (no bus) and ``lfd view``: entity paths, decimation, ports by
trilateration, planner internals, and .rrd files read back with Rerun's own ``rerun rrd
print``; the SDK side starts no Rerun analytics (a fresh HOME stays empty)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from runtime.bus.keys import Keys
from runtime.bus.messages import (
    FaultEvent,
    Heartbeat,
    MasterPose,
    OperatingState,
    SessionEvent,
    SlaveState,
    Stats,
    encode,
)
from runtime.cli.view import parse_port, ports_in
from runtime.nodes.rerun_core import Columns, PortEstimator, RerunCore, entity_path, planner_items
from runtime.nodes.rerun_sink import open_stream, rrd_rows, send
from runtime.recording import SessionWriter, make_session_metadata

REPO = Path(__file__).resolve().parents[2]
PORT = np.array([0.16, 0.0, 0.03])
T0 = 5_000_000_000


def _slave(i: int, arm: str = "right", port: np.ndarray = PORT, lag: float = 0.0) -> SlaveState:
    """A measured state of a tip circling in 3-D, 1 kHz stamps; tracking error ``lag`` (m)."""
    tip = np.array([0.03 * np.cos(i / 90), 0.02 * np.sin(i / 70), 0.01 * np.sin(i / 40)])
    d = float(np.linalg.norm(tip - port))
    return SlaveState(
        arm=arm,
        position=tuple(tip),
        joint_positions=(0.0, 0.0, d),
        setpoint_position=tuple(tip + np.array([lag, 0.0, 0.0])),
        stamp_ns=T0 + i * 1_000_000,
    )


def _rows(items: list, entity: str) -> int:
    return sum(i.n_rows for i in items if isinstance(i, Columns) and i.entity == entity)


def test_entity_paths_follow_the_keys_without_the_prefix() -> None:
    keys = Keys("test/run1")
    assert entity_path(keys, keys.slave_measured_cp("left")) == "/slave/left/measured_cp"
    assert entity_path(keys, keys.stats("slave")) == "/stats/slave"
    assert entity_path(keys, keys.operating_state("rec")) == "/rec/operating_state"
    assert entity_path(keys, "other/thing") == "/other/thing"


def test_high_rate_streams_are_decimated_by_stamp_and_rare_ones_never() -> None:
    core = RerunCore("lfd", max_rate_hz=50, ports={"right": PORT})
    for i in range(1000):  # one second at 1 kHz
        core.add("lfd/slave/right/measured_cp", _slave(i))
    for i in range(30):
        core.add("lfd/session/event", SessionEvent(event="reset", stamp_ns=T0 + i))
    core.add("lfd/heartbeat/x", Heartbeat(node="x", uptime_s=1.0, stamp_ns=T0))
    items = core.take()
    assert _rows(items, "/slave/right/measured_cp") == 50
    assert _rows(items, "/slave/right/measured_cp/shaft") == 50
    assert _rows(items, "/session/event") == 30
    assert core.counts["decimated"] == 950 and core.counts["ignored"] == 1
    assert core.take() == []  # taken once

    every = RerunCore("lfd", max_rate_hz=0)
    for i in range(200):
        every.add("lfd/slave/right/measured_cp", _slave(i))
    assert _rows(every.take(), "/slave/right/measured_cp") == 200


def test_tracking_error_is_the_distance_to_the_applied_setpoint_in_mm() -> None:
    core = RerunCore("lfd", max_rate_hz=0, ports={"right": PORT})
    core.add("lfd/slave/right/measured_cp", _slave(0, lag=0.002))
    items = core.take()
    (col,) = [i for i in items if getattr(i, "entity", "").endswith("tracking_error_mm")]
    values = next(iter(col.columns)).as_arrow_array().flatten().to_numpy()
    assert np.allclose(values, [2.0])


def test_the_port_is_found_from_the_measured_tips_and_insertions() -> None:
    port = np.array([-0.16, 0.01, 0.03])
    est = PortEstimator()
    found = None
    for i in range(0, 2000, 10):
        msg = _slave(i, "left", port)
        found = est.add(msg.position, msg.joint_positions[2])
        if found is not None:
            break
    assert found is not None and np.allclose(found, port, atol=1e-6)

    flat = PortEstimator()  # tips on a line: never a port
    for i in range(300):
        tip = np.array([0.001 * i, 0.0, 0.0])
        assert flat.add(tip, float(np.linalg.norm(tip - port))) is None


def test_the_shaft_appears_once_the_port_is_known() -> None:
    core = RerunCore("lfd", max_rate_hz=0)
    for i in range(0, 3000, 10):
        core.add("lfd/slave/left/measured_cp", _slave(i, "left", -PORT))
    items = core.take()
    assert np.allclose(core.ports["left"], -PORT, atol=1e-6)
    shafts = _rows(items, "/slave/left/measured_cp/shaft")
    assert 0 < shafts < _rows(items, "/slave/left/measured_cp") == 300


def test_bad_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="max_rate_hz"):
        RerunCore(max_rate_hz=-1)
    with pytest.raises(ValueError, match="left port"):
        RerunCore(ports={"left": (0.0, 1.0)})
    with pytest.raises(ValueError, match="right=X,Y,Z"):
        parse_port("middle=1,2,3")
    assert parse_port("left=-0.16,0,0.03") == ("left", (-0.16, 0.0, 0.03))
    assert ports_in({"config": {"nodes": {"viz": {"right_port": [1, 2, 3]}}}}) == {
        "right": [1.0, 2.0, 3.0]
    }


def test_a_written_rrd_holds_the_documented_entities_with_their_row_counts(tmp_path: Path) -> None:
    core = RerunCore("lfd", max_rate_hz=100, ports={"right": PORT})
    for i in range(500):
        core.add("lfd/slave/right/measured_cp", _slave(i))
        if i % 5 == 0:
            core.add(
                "lfd/master/right/measured_cp",
                MasterPose(arm="right", position=(0.0, 0.0, 0.0), stamp_ns=T0 + i * 1_000_000),
            )
    core.add(
        "lfd/stats/slave",
        Stats(node="slave", rate_hz=1000.0, lateness_p99_ns=40_000, stamp_ns=T0,
              gauges={"tracking_error_m.right": 1e-4}, counters={"received[lfd/x]": 3}),
    )  # fmt: skip
    core.add("lfd/fault/slave", FaultEvent(node="slave", code="watchdog", stamp_ns=T0))
    core.add("lfd/slave/operating_state", OperatingState(node="slave", state="FAULT", stamp_ns=T0))
    rec = open_stream("lfd-test", path=tmp_path / "t.rrd")
    send(rec, core.take())
    rec.flush()
    rec.disconnect()

    rows = rrd_rows(tmp_path / "t.rrd")
    assert rows["/slave/right/measured_cp"]["Points3D:positions"] == 50
    assert rows["/slave/right/measured_cp/tracking_error_mm"]["Scalars:scalars"] == 50
    assert rows["/slave/right/measured_cp/shaft"]["LineStrips3D:strips"] == 50
    assert rows["/master/right/measured_cp"]["Points3D:positions"] == 50
    assert rows["/stats/slave/lateness_p99_us"]["Scalars:scalars"] == 1
    assert rows["/stats/slave/gauges/tracking_error_m.right"]["Scalars:scalars"] == 1
    assert rows["/fault/slave"]["TextLog:level"] == 1
    assert rows["/slave/operating_state"]["TextLog:text"] == 1


def test_planner_internals_are_shown_when_the_planner_has_them() -> None:
    from runtime.planning import get_planner
    from sim.tasks import generate_demonstrations

    demos = generate_demonstrations("looping_two_arms", n_demos=3, seed=0)
    planner = get_planner("dtw_lwr").fit(demos)
    entities = {i.entity for i in planner_items(planner)}
    assert {"/model/reference/right", "/model/reference/left"} <= entities
    assert {f"/model/demonstrations/{m}/{arm}" for m in range(3) for arm in ("right", "left")} <= (
        entities
    )
    assert planner_items(object()) == []


def _session(path: Path, n: int = 400, first: int = 0) -> None:
    """A recorded demonstration: ``n`` measured states from the ``first``-th millisecond."""
    meta = make_session_metadata(prefix="lfd", task="touch_and_return", demo_index=0)
    with SessionWriter(path, meta) as w:
        start = SessionEvent(event="demo_start", stamp_ns=T0 + first * 1_000_000)
        w.write("lfd/session/event", encode(start), start.stamp_ns)
        for i in range(first, first + n):
            msg = _slave(i)
            w.write("lfd/slave/right/measured_cp", encode(msg), msg.stamp_ns)
        end = SessionEvent(event="demo_end", stamp_ns=T0 + (first + n) * 1_000_000)
        w.write("lfd/session/event", encode(end), end.stamp_ns)


def test_lfd_view_converts_sessions_and_names_a_bad_file(tmp_path: Path) -> None:
    _session(tmp_path / "demo_000.mcap")
    _session(tmp_path / "demo_001.mcap", n=200, first=5000)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "broken.mcap").write_bytes(b"not an mcap file at all")
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("XDG_")}
    env["HOME"] = str(home)
    from runtime.planning import get_planner
    from sim.tasks import generate_demonstrations

    demos = generate_demonstrations("touch_and_return", n_demos=3, seed=0)
    get_planner("dtw_lwr").fit(demos).save(tmp_path / "model.npz")
    cmd = [sys.executable, "-m", "runtime.cli.main", "view", str(tmp_path / "demo_000.mcap"),
           str(tmp_path / "demo_001.mcap"), "-o", str(tmp_path / "v.rrd"), "--port",
           "right=0.16,0,0.03", "--model", str(tmp_path / "model.npz")]  # fmt: skip
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    rows = rrd_rows(tmp_path / "v.rrd")
    assert rows["/slave/right/measured_cp"]["Points3D:positions"] == 40 + 20  # 100 rows/s
    assert rows["/session/event"]["TextLog:text"] == 4
    assert rows["/session/file"]["TextLog:text"] == 2
    assert rows["/model/reference/right"]["LineStrips3D:strips"] == 1
    assert {f"/model/demonstrations/{m}/right" for m in range(3)} <= set(rows)
    assert not list(home.rglob("*")), "the Rerun SDK wrote into HOME (analytics?)"

    bad = subprocess.run(
        [*cmd[:4], str(tmp_path / "bad"), "-o", str(tmp_path / "b.rrd")],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert bad.returncode == 1 and "broken.mcap" in bad.stderr
