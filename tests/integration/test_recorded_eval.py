"""The claim of the teleoperation issue: learning from recorded sessions works as well as from
the generated demonstrations.

``lfd record`` of 9 demonstrations per task (real time, real processes), then ``lfd eval
--sessions`` on the recordings: ``dtw_lwr`` succeeds as it does on the generated
demonstrations (every looping trial, at least 6 of 9 touches). About six minutes: behind
the ``slow`` marker (``.venv/bin/pytest -m slow tests/integration/test_recorded_eval.py``);
the default run
records two short demonstrations instead (``test_record_learn.py``).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from node_procs import run_lfd

TASKS = ("touch_and_return", "looping_single_arm", "looping_two_arms")


@pytest.mark.slow
def test_recorded_sessions_give_dtw_lwr_the_same_success(tmp_path: Path) -> None:
    folders = []
    for task in TASKS:
        out = tmp_path / task
        proc = run_lfd("record", "--task", task, "--demos", "9", "--out", str(out), timeout=400)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        folders.append(str(out))
    proc = run_lfd(
        "eval", "--sessions", *folders, "--letters", "none", "--no-figures",
        "--out", str(tmp_path / "eval"), timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    recorded = json.loads((tmp_path / "eval" / "eval.json").read_text())
    assert recorded["n_demos"] == dict.fromkeys(TASKS, 9)
    for task in TASKS:
        ours = recorded["tasks"][task]["dtw_lwr"]
        least = 6 / 9 if task == "touch_and_return" else 1.0  # as test_eval_cli claims
        assert ours["success"] >= least, (task, [t["details"] for t in ours["trials"]])
        assert ours["mean_error"] < recorded["tasks"][task]["nearest"]["mean_error"]
