"""Autonomous execution through real processes: slave (PyBullet), interpolator (Ruckig, trajectory
mode), planner node, executive, recorder; ``lfd run`` as a user runs it.

- an emergency stop in the middle of an execution brings both measured tips to rest (speed
  below 1 mm/s) within 100 ms and the execution is recorded as aborted;
- one execution per task succeeds end to end;
- ``lfd run`` (in simulated time) prints its table, writes run.json, run.png and the
  recording;
- slow: 10 random initial conditions per task, at least 9 of 10 succeed within 80 % of the
  shortest demonstration.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from node_procs import Bus, NodeProcess, run_lfd, wait_until
from teleop_procs import STALL_GAP_S

from runtime.bus.keys import Keys
from runtime.bus.messages import ARMS, EmergencyStop, SessionEvent, SlaveState, encode
from runtime.planning import get_planner
from runtime.recording import list_sessions
from sim.tasks import IC_NOMINAL, STATE_DIM, TASKS, generate_demonstrations

REST_SPEED = 0.001
"""Speed (m/s) below which a tip is at rest."""
REST_WITHIN_S = 0.1
"""Longest time from the emergency stop to both tips at rest."""
MEAN_DEVIATION_MAX_M = 0.003
"""Mean distance of the measured tips from the planned path (m)."""
SPEED_WINDOW_S = 0.02
"""Speeds are measured over this window (the slave's measured state is stamped per tick)."""


def save_model(task: str, folder: Path) -> Path:
    """dtw_lwr fitted on the task's 9 generated demonstrations, saved as lfd learn does."""
    demos = generate_demonstrations(task, 9, seed=0)
    arms = ["right"] if STATE_DIM[task] == 3 else ["right", "left"]
    planner = get_planner("dtw_lwr").fit(demos)
    return planner.save(folder / f"{task}.npz", metadata={"tasks": [task], "arms": arms})


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("models")
    return {task: save_model(task, folder) for task in TASKS}


def start_system(
    start: Callable[..., NodeProcess], models: dict[str, Path], tasks: list[str], tmp: Path
) -> None:
    """Recorder, slave, interpolator (trajectory mode) and the planner node serving ``tasks``."""
    start(
        "recorder",
        "recorder",
        {"keys": ["slave/**", "interpolator/**", "session/**", "safety/**"], "out_dir": str(tmp)},
    )
    start("slave", "slave", {"spin_us": 0, "watchdog_s": 0.5, "publish_every": 1})
    start("interpolator", "interpolator", {"mode": "trajectory", "spin_us": 0})
    start("planner", "planner", {"source": "models", "models": [str(models[t]) for t in tasks]})


def executive(task: str, ics: list, **extra: object) -> dict:
    return {
        "task": task,
        "initial_conditions": [list(map(float, ic)) for ic in ics],
        "results_file": f"{task}.json",
        "start_delay_s": 0.2,
        **extra,
    }


def speeds(states: list[SlaveState]) -> tuple[np.ndarray, np.ndarray]:
    """Stamps (s) and speeds (m/s) of one arm's tip over SPEED_WINDOW_S windows."""
    mine = sorted((s.stamp_ns, s.position) for s in states)
    t = np.array([s for s, _ in mine]) / 1e9
    x = np.array([p for _, p in mine])
    j = np.searchsorted(t, t + SPEED_WINDOW_S)
    ok = j < len(t)
    i, j = np.nonzero(ok)[0], j[ok]
    return t[i], np.linalg.norm(x[j] - x[i], axis=1) / (t[j] - t[i])


def stall_time(states: list[SlaveState], t0: float, t1: float) -> float:
    """Time (s) the slave's stream stood still in [t0, t1]: the part of each gap beyond
    3 periods (and STALL_GAP_S), a stall of the loaded machine rather than of the nodes."""
    t = np.sort(np.array([s.stamp_ns for s in states]) / 1e9)
    gaps = np.diff(t)
    excess = gaps - max(STALL_GAP_S, 3.0 * float(np.median(gaps)))
    inside = (t[1:] > t0) & (t[:-1] < t1) & (excess > 0)
    return float(excess[inside].sum())


def test_emergency_stop_mid_execution_brings_both_tips_to_rest(
    start: Callable[..., NodeProcess], bus: Bus, models: dict[str, Path], tmp_path: Path
) -> None:
    task = "looping_two_arms"  # both arms move
    start_system(start, models, [task], tmp_path)
    keys = Keys(bus.prefix)
    events = bus.collect(keys.session_event(), SessionEvent)
    measured = {arm: bus.collect(keys.slave_measured_cp(arm), SlaveState) for arm in ARMS}
    estop = bus.publisher(keys.estop())
    execu = start("executive", "executive", executive(task, [IC_NOMINAL]))
    wait_until(lambda: any(e.event == "execute_start" for e in events), 30.0, "execute_start")
    start_ns = next(e for e in events if e.event == "execute_start").stamp_ns
    right = measured["right"]
    wait_until(lambda: right and right[-1].stamp_ns > start_ns + 1.5e9, 10.0, "1.5 s in")
    stop = EmergencyStop(source="test", reason="mid execution").stamped(0)
    estop.put(encode(stop))
    assert execu.wait(20.0) == 0
    end = next(e for e in events if e.event == "execute_end")
    assert json.loads(end.detail)["outcome"] == "aborted"
    stop_s, end_s = stop.stamp_ns / 1e9, end.stamp_ns / 1e9
    for arm in ("right", "left"):
        t, v = speeds(list(measured[arm]))
        before = v[(t > stop_s - 0.2) & (t < stop_s)]
        assert before.max() > 3 * REST_SPEED, f"{arm} was not moving before the stop"
        moving = t[(t >= stop_s) & (t < end_s) & (v >= REST_SPEED)]
        rest_s = (moving.max() + SPEED_WINDOW_S if moving.size else stop_s) - stop_s
        stalled = stall_time(list(measured[arm]), stop_s, stop_s + REST_WITHIN_S + 0.5)
        print(
            f"{arm}: at rest {1e3 * rest_s:.0f} ms after the stop ({1e3 * stalled:.0f} ms stalled)"
        )
        assert rest_s <= REST_WITHIN_S + stalled, f"{arm}: moving {1e3 * rest_s:.0f} ms after"
        assert (t > stop_s + REST_WITHIN_S + stalled).sum() > 10
    session = next(s for s in list_sessions(tmp_path) if s.metadata.get("mode") == "execution")
    assert session.outcome == "aborted"
    results = json.loads((tmp_path / f"{task}.json").read_text())["executions"]
    assert [r["outcome"] for r in results] == ["aborted"]


@pytest.mark.slow  # a minute of three executions: the default run has lfd run's touch
def test_one_execution_per_task_succeeds(
    start: Callable[..., NodeProcess], bus: Bus, models: dict[str, Path], tmp_path: Path
) -> None:
    start_system(start, models, list(TASKS), tmp_path)
    for task in TASKS:
        proc = start(f"exec-{task.replace('_', '-')}", "executive", executive(task, [IC_NOMINAL]))
        assert proc.wait(60.0) == 0, proc.log()
        result = json.loads((tmp_path / f"{task}.json").read_text())["executions"][0]
        assert result["outcome"] == "completed", result.get("error")
        assert result["success"], (task, result["checks"])
        assert result["completion_ratio"] <= 0.8, (task, result["completion_ratio"])
        # the mean, not the max: a stall of the loaded machine (the slave or the interpolator
        # a tenth of a second late) cuts a corner of the loop by 20-25 mm (measured at load
        # 8, mean 0.4-2.1 mm); a wrongly placed or scaled plan is off by centimetres throughout
        assert result["deviation_mean_m"] < MEAN_DEVIATION_MAX_M, (task, result)
    recorded = [s for s in list_sessions(tmp_path) if s.metadata.get("mode") == "execution"]
    assert sorted(s.metadata["task"] for s in recorded) == sorted(TASKS)
    assert all(s.outcome == "completed" for s in recorded)


def test_lfd_run_prints_the_table_and_writes_the_report(
    models: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "run"
    ic = ",".join(f"{v:.4f}" for v in IC_NOMINAL + 0.005)
    proc = run_lfd(
        "run", "--task", "touch_and_return", "--model", str(models["touch_and_return"]),
        f"--initial={ic}", "--out", str(out), "--clock", "sim", timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert proc.stdout.startswith("lfd run: sim clock")
    assert "touch_and_return: 1/1 succeeded" in proc.stdout
    report = json.loads((out / "run.json").read_text())
    assert report["executions"][0]["success"] is True
    assert (out / "run.png").stat().st_size > 1000
    inspect = run_lfd("inspect", str(out / "sessions"), timeout=60)
    assert "execution_000.mcap" in inspect.stdout and "mode = execution" in inspect.stdout


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_ten_random_executions_per_task(task: str, models: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / task
    proc = run_lfd(
        "run", "--task", task, "--model", str(models[task]), "--random", "10", "--seed", "7",
        "--out", str(out), "--reset-after-fault", "--clock", "sim", timeout=600,
    )  # fmt: skip
    print(proc.stdout[-4000:])
    table = json.loads((out / "run.json").read_text())["executions"]
    assert len(table) == 10
    good = [r for r in table if r["success"] and r["within_time"]]
    assert len(good) >= 9, proc.stdout[-4000:]
