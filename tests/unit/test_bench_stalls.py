"""tools/bench_stalls.py runs (smoke) and its summary counts the stalls it is given."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

TOOLS = Path(__file__).resolve().parents[2] / "tools"


def test_bench_runs_and_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "stalls.json"
    proc = subprocess.run(
        [sys.executable, str(TOOLS / "bench_stalls.py"), "--seconds", "0.5", "--json", str(out)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    row = json.loads(out.read_text())["results"]["idle"]
    assert row["ticks"] == 100 and 0 <= row["p99_ms"] <= row["max_ms"]
    assert "speed probe" in proc.stdout


def test_summary_counts_stalls_above_each_threshold() -> None:
    sys.path.insert(0, str(TOOLS))
    try:
        import bench_stalls
    finally:
        sys.path.remove(str(TOOLS))
    late = np.array([0.05] * 995 + [15.0, 25.0, 60.0, 150.0, 600.0])
    row = bench_stalls.summarise(late, 200.0, None)
    assert row["max_ms"] == 600.0 and row["ticks"] == 1000
    assert [row[f"over_{t}ms"] for t in (10, 20, 50, 100, 200, 500)] == [5, 4, 3, 2, 1, 1]
