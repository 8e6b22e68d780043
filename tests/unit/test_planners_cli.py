"""``lfd planners`` lists every registered planner with its parameters (fresh process)."""

import json
import subprocess
import sys


def test_planners_json_lists_the_builtins_with_their_parameters() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "runtime.cli.main", "planners", "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    listing = json.loads(proc.stdout)
    by_name = {row["name"]: row for row in listing["planners"]}
    assert {"dtw_lwr", "nearest", "promp"} <= set(by_name)
    assert by_name["dtw_lwr"]["params"]["n_steps"] == 200
    assert "d" in by_name["dtw_lwr"]["params"]
    assert by_name["promp"]["params"]["n_basis"] == 20
    assert listing["broken"] == {}


def test_planners_table_names_each_planner_and_parameter() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "runtime.cli.main", "planners"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert "dtw_lwr  (plugins.dtw_lwr.planner.DTWLWRPlanner)" in proc.stdout
    assert "    demo_bandwidth = 2.0" in proc.stdout
