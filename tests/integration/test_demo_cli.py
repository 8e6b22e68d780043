"""``lfd demo``, the README's first command, end to end in a fresh process on its shortest
variant: record two demonstrations of TOUCH AND RETURN through the master emulator, learn the
model from the recordings (``lfd learn``'s own options and defaults), execute once from a new
initial condition, print the table, write demo.json and demo.png. A demonstration recorded
incomplete is recorded again, as by ``lfd record``, so the model still learns from 2. It runs
in simulated time (``lfd demo``'s default), so a second run must give the same table to the
last digit. About a minute; the whole
default pipeline (``make demo``) is the closing note's figure, not a test."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from node_procs import run_lfd

from runtime.planning import Planner

pytestmark = pytest.mark.timeout(400)


def _demo(out: Path) -> str:
    proc = run_lfd(
        "demo", "--tasks", "touch_and_return", "--demos", "2", "--executions", "1",
        "--no-eval", "--out", str(out), timeout=360,
    )  # fmt: skip
    text = proc.stdout + proc.stderr
    assert proc.returncode == 0, text[-4000:]
    assert proc.stdout.startswith("lfd demo: sim clock"), proc.stdout[:200]
    return text


def _results(out: Path) -> list[dict]:
    """demo.json's executions without what holds wall time."""
    rows = json.loads((out / "demo.json").read_text())["executions"]
    return [{k: v for k, v in row.items() if k != "elapsed_s"} for row in rows]


def test_the_shortest_demo_runs_every_stage_and_again_the_same(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    text = _demo(out)
    for stage in ("record touch_and_return", "learn touch_and_return", "execute touch_and_return"):
        assert stage in text, (stage, text[-4000:])
    assert "learned dtw_lwr from 2 demonstration(s) of touch_and_return" in text
    report = json.loads((out / "demo.json").read_text())
    [row] = report["executions"]
    assert row["task"] == "touch_and_return" and row["outcome"] in ("completed", "aborted")
    assert report["summary"]["touch_and_return"]["executions"] == 1
    assert (out / "demo.png").stat().st_size > 1000
    model = Planner.load(out / "models" / "touch_and_return.npz")
    assert len(model.initial_conditions_) == 2
    assert sorted(p.name for p in (out / "sessions" / "touch_and_return").glob("demo_00?.mcap"))
    # simulated time: a second run gives the same outcomes and metrics, to the last digit
    _demo(tmp_path / "again")
    assert _results(tmp_path / "again") == _results(out)
