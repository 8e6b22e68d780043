"""Record two short demonstrations through real processes, read them back and learn from them.

``lfd record`` runs the master emulator, the Ruckig interpolator, the PyBullet slave and the
MCAP recorder through the launcher; a fresh process inspects the files; ``lfd learn`` fits a
planner on them; the model plans from a new initial condition.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from node_procs import Bus, NodeProcess, run_lfd

from runtime.bus.keys import Keys
from runtime.bus.messages import Ack, PlannerSelect, PlannerStatus, PlanReply, PlanRequest
from runtime.bus.query import query
from runtime.planning import Planner
from sim.scene import NOMINAL_IC, NOMINAL_RIGHT_TIP
from sim.surgeon import RIGHT_SHARE


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sessions")
    # speed 3: the surgeon's scripts play three times faster than written (short test)
    proc = run_lfd(
        "record", "--task", "touch_and_return", "--demos", "2", "--speed", "3",
        "--out", str(out), "--set", "master.pause_s=0.3", timeout=150,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "2/2 demonstration(s) of touch_and_return recorded" in proc.stdout
    assert "demo 1/2 started" in proc.stdout  # the progress display
    return out


def test_two_files_each_from_its_own_initial_condition(recorded: Path) -> None:
    names = sorted(f.name for f in recorded.glob("*.mcap"))
    # demo_00N-1.mcap: recorded again after an incomplete first attempt (a loaded machine)
    assert "demo_000.mcap" in names and "demo_001.mcap" in names, names
    assert all(re.fullmatch(r"demo_00[01](-\d)?\.mcap", n) for n in names), names
    proc = run_lfd("inspect", "--json", str(recorded), timeout=60)  # a fresh process reads them
    assert proc.returncode == 0, proc.stderr
    listing = json.loads(proc.stdout)
    sessions = listing if isinstance(listing, list) else listing["sessions"]
    sessions = [s for s in sessions if s["outcome"] == "completed"]
    assert sorted(s["metadata"]["demo_index"] for s in sessions) == [0, 1]
    ics = [s["metadata"]["initial_condition"] for s in sessions]
    assert ics[0] != ics[1]
    for s in sessions:
        assert s["outcome"] == "completed" and not s["recovered"]
        assert s["counts"]["lfd/slave/right/measured_cp"] > 100
        assert s["counts"]["lfd/master/right/measured_cp"] > 50
        assert s["metadata"]["task"] == "touch_and_return"


def test_learn_from_the_recordings_and_plan(recorded: Path, tmp_path: Path) -> None:
    model = tmp_path / "touch.npz"
    proc = run_lfd("learn", str(recorded), "--planner", "dtw_lwr", "--out", str(model), timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "learned dtw_lwr from 2 demonstration(s) of touch_and_return" in proc.stdout
    planner = Planner.load(model)
    meta = planner.model_metadata
    assert meta["tasks"] == ["touch_and_return"]
    # what the planner node needs: the coverage and the shortest demonstration
    np.testing.assert_allclose(meta["initial_conditions"], planner.initial_conditions_)
    assert meta["min_demo_duration_s"] == pytest.approx(min(planner.durations_))
    ics = np.asarray(planner.initial_conditions_)
    traj = planner.plan(ics.mean(axis=0))  # between the two recorded conditions
    assert traj.states.shape == (200, 3) and np.isfinite(traj.states).all()
    # the slave's measured right tip started where the surgeon places it for that condition
    expected = NOMINAL_RIGHT_TIP - RIGHT_SHARE * (ics.mean(axis=0) - NOMINAL_IC)
    np.testing.assert_allclose(traj.states[0], expected, atol=0.005)


def test_learn_on_a_folder_without_recordings_is_a_clear_error(tmp_path: Path) -> None:
    proc = run_lfd("learn", str(tmp_path), "--out", str(tmp_path / "m.npz"), timeout=60)
    assert proc.returncode == 2
    assert "no completed demonstration recordings" in proc.stderr
    assert not (tmp_path / "m.npz").exists()


def test_the_planner_node_serves_a_learned_model_and_refits_from_its_recordings(
    recorded: Path, tmp_path: Path, bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    model = tmp_path / "touch.npz"
    assert run_lfd("learn", str(recorded), "--out", str(model), timeout=60).returncode == 0
    start("planner", "planner", {"source": "models", "models": [str(model)]})
    keys = Keys(bus.prefix)
    status = query(bus.session, keys.planner_status(), None, PlannerStatus, 20)
    assert status.tasks == ("touch_and_return",) and status.sources == (f"model:{model}",)
    loaded = Planner.load(model)
    ic = np.asarray(loaded.initial_conditions_).mean(axis=0)
    request = PlanRequest(request_id="m", task="touch_and_return", initial_condition=tuple(ic))
    reply = query(bus.session, keys.planner_plan(), request, PlanReply, 20)
    assert reply.ok, reply.error
    np.testing.assert_array_equal(reply.trajectory.states, loaded.plan(ic).states)
    # nearest is refitted on the recordings the model names in its metadata
    select = PlannerSelect(request_id="s", planner="nearest")
    assert query(bus.session, keys.planner_select(), select, Ack, 20).ok
    assert query(bus.session, keys.planner_plan(), request, PlanReply, 20).planner == "nearest"
