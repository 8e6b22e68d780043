"""``lfd replay SESSION --compare-planners ...``: same start, different planners, one figure.

The recordings are real MCAP files written with the recorder's writer from the emulated
surgeon's demonstrations (the slave's measured tips, as the recorder stores them); a fresh
``lfd`` process reads them back, has the planner node (in that process, on a loopback port)
fit each planner on the other demonstrations and plan from the replayed session's measured
start.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from node_procs import run_lfd

from runtime.bus.keys import Keys
from runtime.bus.messages import SlaveState, encode
from runtime.planning import Demonstration
from runtime.recording import SessionWriter, make_session_metadata
from sim.tasks import generate_demonstrations


def write_demo(path: Path, demo: Demonstration, index: int) -> None:
    """A recording of one demonstration: both arms' measured tips at the demo's samples."""
    k = Keys("lfd")
    meta = make_session_metadata(
        prefix="lfd", keys=["slave/**"], task="touch_and_return", demo_index=index,
        initial_condition=demo.initial_condition, detail=json.dumps({"arms": ["right"]}),
    )  # fmt: skip
    left = np.asarray(demo.metadata["left_tip_start"])
    t0 = 10**12
    with SessionWriter(path, meta, keys=k) as w:
        for i, (t, right) in enumerate(zip(demo.t, demo.states, strict=True)):
            stamp = t0 + round(t * 1e9)
            for arm, tip in (("right", right), ("left", left)):
                msg = SlaveState(
                    seq=i, stamp_ns=stamp, arm=arm, position=tuple(tip),
                    joint_positions=(0.0, 0.0, 0.1), setpoint_position=tuple(tip),
                )  # fmt: skip
                w.write(k.slave_measured_cp(arm), encode(msg), stamp)


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demos")
    for i, demo in enumerate(generate_demonstrations("touch_and_return", n_demos=6, seed=3)):
        write_demo(out / f"demo_{i:03d}.mcap", demo, i)
    return out


def test_same_start_different_planners_side_by_side(folder: Path, tmp_path: Path) -> None:
    session = folder / "demo_005.mcap"
    proc = run_lfd(
        "replay", str(session), "--compare-planners", "dtw_lwr,nearest,promp",
        "--param", "nearest.n_steps=150", "--out", str(tmp_path), timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    figure = tmp_path / "compare_demo_005.png"
    assert figure.stat().st_size > 20_000 and figure.read_bytes()[:4] == b"\x89PNG"
    (report,) = json.loads((tmp_path / "compare.json").read_text())
    assert report["n_train"] == 5 and report["session"] == str(session)
    assert report["via"] == "planner node"
    rows = {r["planner"]: r for r in report["planners"]}
    assert list(rows) == ["dtw_lwr", "nearest", "promp"]
    errors = [rows[n]["mean_error"] for n in rows]
    assert all(np.isfinite(errors)) and all(0 < e < 0.05 for e in errors), errors
    assert len({round(e, 9) for e in errors}) == 3  # three planners, three different plans
    for name in rows:
        assert f"demo_005.mcap            {name}" in proc.stdout


def test_compare_needs_known_planners_and_other_demonstrations(
    folder: Path, tmp_path: Path
) -> None:
    proc = run_lfd(
        "replay", str(folder / "demo_000.mcap"), "--compare-planners", "dtw_lwr,oracle",
        timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2 and "unknown planner(s) ['oracle']" in proc.stderr
    alone = tmp_path / "alone"
    alone.mkdir()
    (alone / "demo_000.mcap").write_bytes((folder / "demo_000.mcap").read_bytes())
    proc = run_lfd(
        "replay", str(alone / "demo_000.mcap"), "--compare-planners", "nearest", timeout=60
    )
    assert proc.returncode == 2 and "no other completed demonstration" in proc.stderr
