"""tools/benchlib.py: the tables, the speed probe and the JSON report every benchmark emits."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest

TOOLS = Path(__file__).resolve().parents[2] / "tools"


@pytest.fixture(scope="module")
def benchlib() -> Iterator[ModuleType]:
    """The module (tools/ is not a package)."""
    sys.path.insert(0, str(TOOLS))
    try:
        import benchlib

        yield benchlib
    finally:
        sys.path.remove(str(TOOLS))


def test_table_aligns_formats_and_shows_missing_values(benchlib: ModuleType) -> None:
    rows = [{"name": "a", "us": 1.234, "n": 10}, {"name": "long_name", "us": None, "n": 2}]
    cols = [benchlib.Column("name"), benchlib.Column("us", fmt="{:.1f}"), benchlib.Column("n")]
    lines = benchlib.table(rows, cols).splitlines()
    assert lines[0].split() == ["name", "us", "n"]
    assert set(lines[1]) == {"-"} and len(lines[1]) == len(lines[0])
    assert lines[2] == "a          1.2  10"
    assert lines[3] == "long_name    -   2"


def test_speed_probe_times_three_workloads(benchlib: ModuleType) -> None:
    probe = benchlib.speed_probe(0.03)
    assert set(probe) == {"python_loop_ns", "numpy_sort_us", "msgpack_decode_us", "seconds"}
    assert all(v > 0 for v in probe.values())
    assert "speed probe" in benchlib.format_probe(probe)


def test_report_writes_json_with_machine_and_probe_and_prints_in_order(
    benchlib: ModuleType, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = {"meta": {"seconds": 1.0}, "rows": [{"x": 1}]}
    report = benchlib.Report(data, machine_key="meta", loadavg=[1.0, 2.0, 3.0])
    report.add_table(data["rows"], [benchlib.Column("x")])
    report.add_text("summary line")
    report.probe = {"python_loop_ns": 1.0, "numpy_sort_us": 2.0, "msgpack_decode_us": 3.0}
    report.emit(tmp_path / "sub" / "r.json")
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "x" and out[3] == "summary line"
    assert out[4].startswith("speed probe") and out[5].startswith("wrote ")
    written = json.loads((tmp_path / "sub" / "r.json").read_text())
    assert set(written) == {"meta", "rows"}  # the benchmark's own keys, nothing added on top
    meta = written["meta"]
    assert meta["seconds"] == 1.0 and meta["loadavg"] == [1.0, 2.0, 3.0] and meta["cpus"] >= 1
    assert meta["speed_probe"]["msgpack_decode_us"] == 3.0
