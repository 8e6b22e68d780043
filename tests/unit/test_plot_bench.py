"""tools/plot_bench.py turns benchmark JSON into PNG figures (a real tiny loop benchmark)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

TOOLS = Path(__file__).resolve().parents[2] / "tools"
PNG = b"\x89PNG\r\n\x1a\n"


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, timeout=120, cwd=TOOLS.parent
    )


def test_loop_benchmark_json_becomes_a_png(tmp_path: Path) -> None:
    report = tmp_path / "loop.json"
    bench = _run(
        str(TOOLS / "bench_loop.py"), "--seconds", "0.2", "--warmup", "0.05",
        "--configs", "sleep_slack1us,auto_slack1us", "--conditions", "idle",
        "--json", str(report),
    )  # fmt: skip
    assert bench.returncode == 0, bench.stderr
    plot = _run(str(TOOLS / "plot_bench.py"), str(report), "--out", str(tmp_path / "png"))
    assert plot.returncode == 0, plot.stderr
    assert (tmp_path / "png" / "loop.png").read_bytes()[:8] == PNG


def test_teleop_report_becomes_a_png_and_other_json_is_refused(tmp_path: Path) -> None:
    stage = {"n": 10, "p50_us": 900.0, "p90_us": 1500.0, "p99_us": 2500.0, "max_us": 3000.0}
    teleop = tmp_path / "teleop.json"
    teleop.write_text(json.dumps({"benchmark": "teleop", "latency_us": {"pose_to_applied": stage}}))
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"rows": []}))
    plot = _run(str(TOOLS / "plot_bench.py"), str(teleop), str(other), "--out", str(tmp_path))
    assert plot.returncode == 2
    assert "other.json: not a loop, teleop or soak benchmark report" in plot.stderr
    assert (tmp_path / "teleop.png").read_bytes()[:8] == PNG


def test_before_and_after_runs_become_one_distribution_figure(tmp_path: Path) -> None:
    def report(samples: list[float], with_samples: bool) -> dict:
        ordered = sorted(samples)
        row = {"n": len(ordered), "p50_us": ordered[len(ordered) // 2],
               "p90_us": ordered[int(0.9 * len(ordered))], "p99_us": ordered[-1],
               "max_us": ordered[-1]}  # fmt: skip
        data = {"benchmark": "teleop", "latency_us": {"pose_to_applied": row},
                "machine": {"speed_probe": {"python_loop_ns": 40.0}}}  # fmt: skip
        if with_samples:
            data["samples_us"] = {"pose_to_applied": samples}
        return data

    before, after = tmp_path / "before.json", tmp_path / "after.json"
    before.write_text(json.dumps(report([2500.0, 3000.0, 4400.0, 2600.0], False)))
    after.write_text(json.dumps(report([900.0, 1200.0, 1500.0, 1100.0, 1000.0], True)))
    out = tmp_path / "fig" / "cmp.png"
    plot = _run(str(TOOLS / "plot_bench.py"), "--compare", str(before), str(after),
                "--labels", "main,branch", "--out", str(out))  # fmt: skip
    assert plot.returncode == 0, plot.stderr
    assert out.read_bytes()[:8] == PNG
    bad = _run(str(TOOLS / "plot_bench.py"), "--compare", str(before), "--labels", "a,b",
               "--out", str(out))  # fmt: skip
    assert bad.returncode == 2 and "2 labels for 1 reports" in bad.stderr
