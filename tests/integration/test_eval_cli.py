"""``lfd eval`` end to end in a fresh process: the paper's Section IV-A on the three tasks.

This is the claim of the learning core on the default evaluation (seed 0): ``dtw_lwr``
succeeds in every held-out looping trial and in at least 8 of 9 touches (a 1 mm target the
plan may not touch), at least as often as ``nearest`` on every task, beats
``nearest`` on mean error on every task, and plans no jerkier than the demonstrations; the
surgeon is measurably non-affine in the initial condition; the outputs (JSON, report,
figures) are written.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

TASKS = ("touch_and_return", "looping_single_arm", "looping_two_arms")
# The planners the claims compare and three of the hardest letters (the whole default, every
# registered planner and all 26 letters, takes 95 s here: the closing note's figures).
PLANNERS = ("--planners", "dtw_lwr", "nearest", "promp")
LETTERS = ("--letter-names", "A", "U", "Y")
KEYS = {"mean_error", "rms_error", "jerk_planned", "jerk_demonstrated", "plan_ms_p50", "success"}


@pytest.fixture(scope="module")
def evaluation(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, str]:
    out = tmp_path_factory.mktemp("eval")
    proc = subprocess.run(
        [sys.executable, "-m", "runtime.cli.main", "eval", "--out", str(out), *PLANNERS, *LETTERS],
        capture_output=True,
        text=True,
        timeout=480,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out, json.loads((out / "eval.json").read_text()), proc.stdout


def test_every_task_and_planner_has_the_metrics(evaluation) -> None:
    _, result, stdout = evaluation
    assert set(result["tasks"]) == set(TASKS)
    for task in TASKS:
        assert {"dtw_lwr", "nearest", "promp"} <= set(result["tasks"][task])
        for metrics in result["tasks"][task].values():
            assert set(metrics) >= KEYS
            assert len(metrics["trials"]) == 9
    assert "| touch_and_return | dtw_lwr |" in stdout


def test_dtw_lwr_meets_the_papers_claims(evaluation) -> None:
    _, result, _ = evaluation
    for task in TASKS:
        ours, baseline = result["tasks"][task]["dtw_lwr"], result["tasks"][task]["nearest"]
        least = 8 / 9 if task == "touch_and_return" else 1.0
        assert ours["success"] >= least, (task, [t["details"] for t in ours["trials"]])
        assert ours["success"] >= baseline["success"], task
        assert ours["mean_error"] < baseline["mean_error"], task
        assert ours["jerk_planned"] <= ours["jerk_demonstrated"], task
        assert ours["rms_error"] >= ours["mean_error"]  # the true RMS bounds the mean


def test_the_affine_residual_of_the_surgeon_is_reported(evaluation) -> None:
    out, result, stdout = evaluation
    for task in TASKS:
        residual = result["affine_residual"][task]
        assert residual["global_mean"] > 3 * residual["tremor"], task
        assert residual["local_mean"] < residual["global_mean"] / 10, task
    assert "global affine fit" in stdout and "global affine fit" in (out / "report.md").read_text()


def test_real_handwriting_is_evaluated_with_every_planner(evaluation) -> None:
    _, result, _ = evaluation
    assert result["letters"], "the letters2d leave-one-out did not run"
    for per_planner in result["letters"].values():
        assert {"dtw_lwr", "nearest", "promp"} <= set(per_planner)
        for metrics in per_planner.values():
            assert metrics["n_failed_to_plan"] == 0
            assert metrics["mean_error"] > 0.0


def test_report_and_figures_are_written(evaluation) -> None:
    out, _, _ = evaluation
    report = (out / "report.md").read_text()
    assert "| looping_two_arms | dtw_lwr |" in report
    for task in TASKS:
        for name in (f"fig4_{task}.png", f"fig5_{task}.png", f"fig6_{task}_dtw_lwr.png"):
            png = out / name
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
            assert name in report


def test_the_rerun_recording_holds_demonstrations_reference_and_plans(evaluation) -> None:
    from runtime.nodes.rerun_sink import rrd_rows

    out, result, _ = evaluation
    rows = rrd_rows(out / "eval.rrd")
    for task in TASKS:
        demos = [e for e in rows if e.startswith(f"/{task}/demonstrations/")]
        assert len([e for e in demos if e.endswith("/right")]) == 9, task
        assert rows[f"/{task}/model/reference/right"]["LineStrips3D:strips"] == 1
        plans = [
            e for e in rows if e.startswith(f"/{task}/plans/dtw_lwr/") and e.endswith("/right")
        ]
        assert len(plans) == len(result["tasks"][task]["dtw_lwr"]["trials"]) == 9
    assert "/looping_two_arms/model/reference/left" in rows
