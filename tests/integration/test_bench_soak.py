"""The soak benchmark launches the recording system for real, prints its tables and writes a
JSON report with every figure for every node; its pure helpers name the publisher of a key
and read a process's resident memory."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

TOOLS = Path(__file__).resolve().parents[2] / "tools"
BENCH = TOOLS / "bench_soak.py"
LOOPS = ("slave", "interpolator", "master")
NODES = ("recorder", *LOOPS)
LOOP_KEYS = {
    "ticks", "overruns", "skipped", "miss_run_max", "ticks_soak", "overruns_soak",
    "skipped_soak", *(f"{m}_{q}_us" for m in ("lateness", "jitter")
                      for q in ("p50", "p99", "p999", "max")),
}  # fmt: skip
STREAMS = {
    ("master", "master/right/measured_cp"), ("master", "master/left/measured_cp"),
    ("interpolator", "slave/right/servo_cp"), ("interpolator", "slave/left/servo_cp"),
    ("slave", "slave/right/measured_cp"), ("slave", "slave/left/measured_cp"),
}  # fmt: skip


def bench_module() -> ModuleType:
    sys.path.insert(0, str(TOOLS))
    try:
        import bench_soak
    finally:
        sys.path.remove(str(TOOLS))
    return bench_soak


def run_soak(tmp_path: Path, seconds: float, timeout: float) -> tuple[dict, str]:
    out = tmp_path / "soak.json"
    proc = subprocess.run(
        [sys.executable, str(BENCH), "--seconds", str(seconds), "--progress-s", "1",
         "--json", str(out)],
        capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip
    assert out.exists(), proc.stdout + proc.stderr
    report = json.loads(out.read_text())
    assert proc.returncode == (0 if report["ended_early"] is None else 1), proc.stderr
    return report, proc.stdout


def check_report(report: dict, soaked: bool = True) -> None:
    """Every figure of every node; with ``soaked`` (a run of a minute, not the 2 s smoke run,
    whose window may hold only a node's first Stats, sent before its loop ticked) also that
    each loop ticked and the window's counts fit in the window."""
    assert report["benchmark"] == "soak"
    seconds = report["soaked_s"]
    for name in LOOPS:
        row = report["loops"][name]
        assert row["stats"] and row.keys() >= LOOP_KEYS, (name, row)
        assert all(isinstance(row[k], int | float) for k in LOOP_KEYS)
        rate = 200 if name == "master" else 1000
        # the soak window's counts, not the node's since its start; no floor on the rate (a
        # benchmark figure: the slave managed 565 of 1000 Hz with ticks of 1.67 ms one day)
        covered = row["ticks_soak"] + row["skipped_soak"]
        assert 0 <= covered <= 1.5 * rate * seconds + 50, (name, row)
        assert row["ticks"] > 0 or not soaked, (name, row)
        assert row["lateness_max_us"] >= row["lateness_p999_us"] >= row["lateness_p50_us"]
    for name in NODES:
        mem = report["memory"][name]
        assert mem["rss_start_mb"] > 10 and mem["rss_end_mb"] > 10, (name, mem)
        assert mem["rss_growth_mb"] == pytest.approx(
            mem["rss_end_mb"] - mem["rss_start_mb"], abs=0.11
        )
    pairs = report["losses"]["pairs"]
    for subscriber in ("recorder", "bench"):
        seen = {(p["from"], p["key"]) for p in pairs if p["to"] == subscriber}
        assert seen >= STREAMS, (subscriber, seen)
    bench_rows = [p for p in pairs if p["to"] == "bench"]
    assert all(p["received"] > 0 and p["lost"] >= 0 for p in bench_rows), bench_rows
    assert report["losses"]["recordings"] >= 1  # the recorder wrote files, read back here
    assert report["machine"]["speed_probe"]["python_loop_ns"] > 0


@pytest.mark.timeout(60)
def test_short_soak_reports_every_figure_for_every_node(tmp_path: Path) -> None:
    report, stdout = run_soak(tmp_path, 2.0, timeout=50)
    check_report(report, soaked=False)
    # a slave fault ending the launch early (a loaded machine) says so:
    assert report["ended_early"] is None or report["faults"], report["ended_early"]
    assert "soak:" in stdout and "/ 2 s" in stdout  # progress lines
    heads = [line.split()[:3] for line in stdout.splitlines()]
    assert ["loop", "ticks", "overruns"] in heads and ["from", "to", "key"] in heads
    assert "speed probe" in stdout
    # and the figure of it (tools/plot_bench.py knows the soak's JSON)
    plot = subprocess.run(
        [sys.executable, str(BENCH.parent / "plot_bench.py"), str(tmp_path / "soak.json"),
         "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert plot.returncode == 0, plot.stderr
    assert (tmp_path / "soak.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_one_minute_soak(tmp_path: Path) -> None:
    report, _stdout = run_soak(tmp_path, 60.0, timeout=240)
    check_report(report)
    assert report["ended_early"] is None and report["config"]["launch_exit_code"] == 0
    assert report["losses"]["recordings"] >= 3


def test_publisher_of_each_stream() -> None:
    bench = bench_module()
    assert {(bench.publisher_of(k), k) for _, k in STREAMS} == STREAMS
    assert bench.publisher_of("session/event") == "session"


def test_rss_of_this_process_and_of_a_gone_one() -> None:
    bench = bench_module()
    assert bench.rss_kb(os.getpid()) > 1_000
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait(timeout=30)
    assert bench.rss_kb(child.pid) is None
