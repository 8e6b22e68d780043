"""The teleoperation chain benchmark runs with a tiny size, prints its tables and writes JSON;
its pure analysis finds onsets and applied setpoints; bad arguments are refused."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest

TOOLS = Path(__file__).resolve().parents[2] / "tools"
BENCH = TOOLS / "bench_teleop.py"
STAGES = ("pose_to_setpoint", "setpoint_to_applied", "pose_to_applied")
LATENCY_KEYS = {"n", "p50_us", "p90_us", "p99_us", "max_us", "mean_us"}
NODE_KEYS = {
    "rate_hz", "ticks", "overruns", "late_ticks", "lateness_p50_us", "lateness_p99_us",
    "lateness_max_us", "loop_work_us_per_tick", "process_cpu", "tick_p50_us", "tick_p99_us",
    "tick_max_us", "triggered", "publish_overwritten", "overrun_fraction",
}  # fmt: skip


def run_bench(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(BENCH), *args], capture_output=True, text=True, timeout=150
    )


@pytest.mark.timeout(180)
def test_bench_runs_and_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "sub" / "teleop.json"
    proc = run_bench("--seconds", "1.2", "--cycle-ms", "200", "--json", str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.splitlines()[0].split()[:3] == ["stage", "n", "p50_us"]
    report = json.loads(out.read_text())
    assert report["benchmark"] == "teleop"
    assert report["config"]["seconds"] == 1.2 and report["config"]["cycle_ms"] == 200.0
    assert report["counts"]["steps"] >= 5
    for stage in STAGES:
        row = report["latency_us"][stage]
        assert set(row) == LATENCY_KEYS, stage
        assert row["n"] >= 1, stage
        assert 0 < row["p50_us"] <= row["p99_us"] <= row["max_us"] < 1e6, stage
        assert stage in proc.stdout
    # Each step's slave onset comes after its interpolator onset (causality of the matching).
    assert report["counts"]["onsets_out_of_order"] == 0
    for node in ("interp", "slave"):
        row = report["nodes"][node]
        assert row["stats"] is True and set(row) >= NODE_KEYS, node
        assert row["rate_hz"] == 1000.0 and row["ticks"] > 0
        assert row["process_cpu"] is not None and 0 < row["process_cpu"] < 4
        assert 0 < row["tick_p50_us"] <= row["tick_p99_us"] <= row["tick_max_us"], node
    # The slave steps on the interpolator's setpoints (its clock only as the fallback).
    assert report["nodes"]["slave"]["triggered"] > 0
    assert report["nodes"]["interp"]["triggered"] == 0
    for stage in STAGES:
        assert len(report["samples_us"][stage]) == report["latency_us"][stage]["n"]
    assert report["bench_process_cpu"] is not None
    assert len(report["machine"]["loadavg_start"]) == 3


def test_bench_rejects_bad_arguments() -> None:
    proc = run_bench("--seconds", "0")
    assert proc.returncode == 2 and "--seconds must be in (0, 3600]" in proc.stderr
    proc = run_bench("--cycle-ms", "10")
    assert proc.returncode == 2 and "--cycle-ms must be in [50, 10000]" in proc.stderr
    proc = run_bench("--seconds", "0.1", "--cycle-ms", "200")
    assert proc.returncode == 2 and "shorter than one cycle" in proc.stderr
    proc = run_bench("--param", "master.x=1")
    assert proc.returncode == 2 and "expected NODE.KEY=VALUE" in proc.stderr
    proc = run_bench("--rt-priority", "100")
    assert proc.returncode == 2 and "--rt-priority must be in 1..99" in proc.stderr


def test_node_parameters_parse_as_json(bench: ModuleType) -> None:
    params = bench.parse_params(["slave.step_on_setpoint=false", "interp.phase_lead_us=200",
                                 "slave.collision_method=pybullet"])  # fmt: skip
    assert params == {
        "slave": {"step_on_setpoint": False, "collision_method": "pybullet"},
        "interp": {"phase_lead_us": 200},
    }


@pytest.fixture(scope="module")
def bench() -> Iterator[ModuleType]:
    """The benchmark module (tools/ is not a package)."""
    sys.path.insert(0, str(TOOLS))
    try:
        import bench_teleop

        yield bench_teleop
    finally:
        sys.path.remove(str(TOOLS))


def _stream(positions: list[float], dt_ns: int = 1_000_000) -> list[tuple]:
    """``(seq, stamp_ns, position)`` messages, one every ``dt_ns`` from 0, moving along x."""
    return [(i, i * dt_ns, (x, 0.0, 0.0)) for i, x in enumerate(positions)]


def test_onset_is_the_first_message_that_left_the_rest(bench: ModuleType) -> None:
    n = bench.REST_SAMPLES
    stream = _stream([0.0] * (n + 5) + [1e-9, 2e-9])
    step_ns = (n + 2) * 1_000_000 + 500_000  # between two rest samples
    assert bench.onset_after(stream, step_ns) == ((n + 5) * 1_000_000, "ok")
    moving = _stream([float(i) for i in range(n + 5)])
    assert bench.onset_after(moving, step_ns) == (None, "not_at_rest")
    gap = [s for s in stream if s[0] != n + 4]  # the sample before the onset was lost
    assert bench.onset_after(gap, step_ns) == (None, "gap")
    assert bench.onset_after(_stream([0.0] * (n + 5)), step_ns) == (None, "no_onset")


def test_applied_latency_matches_the_first_state_after_the_setpoint(bench: ModuleType) -> None:
    # Setpoint i at i ms; the motion 0 -> 1 -> 2 comes twice (positions repeat, as they do in
    # the benchmark's back-and-forth steps).
    setpoints = _stream([0.0, 1.0, 2.0, 0.0, 1.0, 2.0])
    states = [
        (0, 1_400_000, (1.0, 0.0, 0.0)),  # setpoint 1, 0.4 ms later
        # setpoints 2 and 3 never applied (superseded)
        (1, 4_700_000, (1.0, 0.0, 0.0)),  # setpoint 4, 0.7 ms later (not setpoint 1's)
        (2, 5_200_000, (2.0, 0.0, 0.0)),  # setpoint 5, 0.2 ms later
    ]
    latencies, superseded = bench.applied_latencies(setpoints, states, 0, 10**9, 2_000_000)
    assert latencies == [400_000, 700_000, 200_000] and superseded == 2
    # A window longer than the repetition matches setpoint 2 with setpoint 5's state.
    latencies, superseded = bench.applied_latencies(setpoints, states, 0, 10**9, 10**8)
    assert latencies == [400_000, 3_200_000, 700_000, 200_000] and superseded == 1
    # Only setpoints stamped in the window count.
    latencies, superseded = bench.applied_latencies(setpoints, states, 4_000_000, 10**9, 10**6)
    assert latencies == [700_000, 200_000] and superseded == 0


def test_process_cpu_reads_this_process(bench: ModuleType) -> None:
    before = bench.process_cpu_s(os.getpid())
    t_end = time.process_time() + 0.05
    while time.process_time() < t_end:
        pass
    after = bench.process_cpu_s(os.getpid())
    assert before is not None and after is not None and after >= before + 0.02
    assert bench.process_cpu_s(2**22 + 12345) is None  # no such process
