"""Smoke test of tools/eval_seeds.py: it runs, prints its tables and writes its JSON."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

TOOL = Path(__file__).resolve().parents[2] / "tools" / "eval_seeds.py"


def test_eval_seeds_runs_and_the_blind_mean_cannot_touch(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("eval_seeds", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "seeds.json"
    args = ["--seeds", "0", "--tasks", "touch_and_return", "--planners", "nearest"]
    assert module.main([*args, "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| touch_and_return | nearest |" in printed and "| touch_and_return | mean |" in printed
    result = json.loads(out.read_text())["results"]["touch_and_return"]
    assert set(result) == {"nearest", "mean", "affine_residual"}
    # The mean of the others ignores the initial condition: over +-4 cm it never reaches the
    # left tip within a millimetre, and its error is the spread of the demonstrations.
    assert result["mean"]["successes"] == [0] and result["mean"]["executed_successes"] == [0]
    assert result["mean"]["mean_error"][0] > 0.01
    assert result["affine_residual"][0]["global_mean"] > result["affine_residual"][0]["tremor"]
