"""The letters benchmark: leave-one-out on real handwriting, table and JSON, and the claim
that holds on every letter (tools/bench_letters.py runs all 26; here two, for speed)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "tools" / "bench_letters.py"


def test_dtw_lwr_beats_the_baselines_on_two_letters(tmp_path: Path, letters_dir: Path) -> None:
    out = tmp_path / "letters.json"
    args = ["--dir", str(letters_dir), "--letters", "R", "U", "--json", str(out)]
    proc = subprocess.run(
        [sys.executable, str(BENCH), *args],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "median" in proc.stdout and "speed probe" in proc.stdout
    report = json.loads(out.read_text())
    assert set(report["letters"]) == {"R", "U"}
    assert report["machine"]["speed_probe"]["numpy_sort_us"] > 0
    for letter, r in report["letters"].items():
        assert set(r) == {"dtw_lwr", "mean", "promp", "nearest"}
        ours = r["dtw_lwr"]["aligned"]
        # The claim of the full table, letter by letter: better than nearest, and never more
        # than 5 % worse than the mean (on these two, better than every baseline).
        assert ours < r["nearest"]["aligned"], letter
        assert ours < r["mean"]["aligned"] and ours < r["promp"]["aligned"], (letter, r)
        assert r["dtw_lwr"]["uniform"] >= ours  # timing errors only add in uniform time
    summary = report["summary"]
    assert summary["wins"]["aligned"] == {"mean": 2, "promp": 2, "nearest": 2}
    assert summary["worst_vs_mean"]["ratio"] < 1.05


def test_bench_rejects_a_missing_letter(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(BENCH), "--dir", str(tmp_path), "--letters", "A"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "--letters: no file for A" in proc.stderr
