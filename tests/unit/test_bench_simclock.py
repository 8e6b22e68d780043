"""tools/bench_simclock.py runs real sim-clock launches, prints and writes its figures, and
tools/plot_bench.py draws them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

TOOLS = Path(__file__).resolve().parents[2] / "tools"
PNG = b"\x89PNG\r\n\x1a\n"


def test_bench_runs_and_its_json_becomes_a_png(tmp_path: Path) -> None:
    out = tmp_path / "simclock.json"
    proc = subprocess.run(
        [sys.executable, str(TOOLS / "bench_simclock.py"), "--seconds", "4", "--exchange", "20",
         "--only", "alone", "--participants", "1", "--json", str(out)],
        capture_output=True, text=True, timeout=180, cwd=TOOLS.parent,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    run = json.loads(out.read_text())["results"]["alone/20"]
    assert run["ticks"] > 1000 and run["realtime_factor"] > 0 and run["exit_code"] == 0
    assert set(run["nodes"]) == {"owner", "p0"}
    assert all(v["cpu_us_per_tick"] > 0 for v in run["nodes"].values())
    assert "speed probe" in proc.stdout and "realtime factor" in proc.stdout
    plot = subprocess.run(
        [sys.executable, str(TOOLS / "plot_bench.py"), str(out), "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120, cwd=TOOLS.parent,
    )  # fmt: skip
    assert plot.returncode == 0, plot.stderr
    assert (tmp_path / "simclock.png").read_bytes()[:8] == PNG
