"""The plan-request benchmark runs with a tiny count, prints its table and writes its JSON."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "tools" / "bench_plan_request.py"


def run_bench(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(BENCH), *args], capture_output=True, text=True, timeout=150
    )


@pytest.mark.timeout(180)
def test_bench_runs_and_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "sub" / "plan.json"
    proc = run_bench(
        "--count", "8", "--swaps", "1", "--task", "touch_and_return",
        "--planners", "nearest,dtw_lwr", "--json", str(out),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("planner  inproc p50 ms  node plan p50 ms  rtt p50 ms")
    assert any(line.startswith("speed probe (this process)") for line in lines)
    report = json.loads(out.read_text())
    assert report["count"] == 8 and report["machine"]["speed_probe"]["numpy_sort_us"] > 0
    rows = {r["planner"]: r for r in report["rows"]}
    assert set(rows) == {"nearest", "dtw_lwr"}
    for row in rows.values():
        assert row["inproc_p50_ms"] > 0 and 0 < row["rtt_p50_ms"] <= row["rtt_p99_ms"]
        # a round trip includes the plan inside the node, and a swap includes a fit
        assert row["rtt_p50_ms"] > row["node_plan_p50_ms"] > 0
        assert row["swap_p50_ms"] > 0 and row["fit_ms"] > 0


def test_bench_rejects_bad_arguments() -> None:
    proc = run_bench("--planners", "nearest,teleport")
    assert proc.returncode == 2 and "unknown planner(s) ['teleport']" in proc.stderr
    proc = run_bench("--count", "0")
    assert proc.returncode == 2 and "--count must be >= 1" in proc.stderr
