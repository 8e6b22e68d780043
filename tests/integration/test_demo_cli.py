"""``lfd demo``, the README's first command, end to end in a fresh process on its shortest
variant: record two demonstrations of TOUCH AND RETURN through the master emulator, learn the
model from the recordings (``lfd learn``'s own options and defaults), execute once from a new
initial condition, print the table, write demo.json and demo.png. A demonstration recorded
incomplete (a loaded CI VM lost 0.1 s of slave states once) is recorded again, as by ``lfd
record``, so the model still learns from 2. About a minute; the whole
default pipeline (``make demo``) is the closing note's figure, not a test."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from node_procs import run_lfd

from runtime.planning import Planner

pytestmark = pytest.mark.timeout(400)


def test_the_shortest_demo_runs_every_stage(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = run_lfd(
        "demo", "--tasks", "touch_and_return", "--demos", "2", "--executions", "1",
        "--no-eval", "--out", str(out), timeout=360,
    )  # fmt: skip
    text = proc.stdout + proc.stderr
    assert proc.returncode == 0, text[-4000:]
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
