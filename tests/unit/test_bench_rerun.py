"""The Rerun bridge benchmark runs with a tiny size, prints its tables and writes JSON with
the documented keys; bad arguments are refused."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "tools" / "bench_rerun.py"


def run_bench(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(BENCH), *args], capture_output=True, text=True, timeout=200
    )


@pytest.mark.timeout(240)
def test_bench_runs_and_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "sub" / "rerun.json"
    proc = run_bench("--seconds", "1", "--core-messages", "500", "--json", str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.splitlines()[0].split()[:3] == ["core", "(no", "bus)"]
    report = json.loads(out.read_text())
    assert report["benchmark"] == "rerun" and report["probe_us"] > 0
    every, decimated = report["core"]
    assert every["rows"] > every["messages"] > decimated["rows"] > 0  # 3 rows per logged state
    without, with_bridge = report["live"]
    assert not without["bridge"] and with_bridge["bridge"]
    assert with_bridge["slave"]["stats"] and with_bridge["bridge_node"]["rows"] > 0
    assert set(report["ratios"]) == {
        "core_logged_per_message_over_probe",
        "bridge_cpu_per_row_over_probe",
        "slave_p99_with_over_without",
    }


def test_bad_arguments_are_refused() -> None:
    proc = run_bench("--seconds", "0")
    assert proc.returncode == 2 and "--seconds" in proc.stderr
