"""The planning benchmark runs with a tiny size, prints its table and writes the JSON report."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "tools" / "bench_planning.py"


def test_bench_runs_tiny_and_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "sub" / "bench.json"
    args = ["--calls", "5", "--steps", "20", "--dims", "3", "--demos", "3", "--fit-demos", "3"]
    args += ["--fit-samples", "40", "--fit-steps", "20", "--dtw-samples", "40", "--repeat", "1"]
    proc = subprocess.run(
        [sys.executable, str(BENCH), *args, "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "median ms" in proc.stdout and "fit:" in proc.stdout and "ratio" in proc.stdout
    report = json.loads(out.read_text())
    (plan,) = report["plan"]
    assert (plan["n_steps"], plan["n_dims"], plan["n_demos"], plan["calls"]) == (20, 3, 3, 5)
    assert 0 < plan["median_ms"] <= plan["p99_ms"] <= plan["max_ms"]
    assert plan["weighted_sum_median_ms"] > 0
    ratio = plan["median_ms"] / plan["weighted_sum_median_ms"]
    assert abs(plan["ratio_to_weighted_sum"] - ratio) < 1e-9
    assert report["machine_info"]["cpus"] >= 1
    fit = report["fit"]
    assert (fit["n_demos"], fit["n_samples"], fit["n_steps"]) == (3, 40, 20)
    assert fit["median_s"] > 0 and fit["n_iter"] >= 1
    assert [row["n_dims"] for row in report["dtw"]] == [3, 1]
    for row in report["dtw"]:
        assert row["ours_ms"] > 0
        if "dtaidistance_matrix_path_ms" in row:
            ratio = row["ours_ms"] / row["dtaidistance_matrix_path_ms"]
            assert abs(row["ratio_matrix_path"] - ratio) < 1e-9


def test_bench_rejects_bad_sizes() -> None:
    proc = subprocess.run(
        [sys.executable, str(BENCH), "--steps", "2"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert "--steps" in proc.stderr
