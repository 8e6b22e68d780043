"""lfd planner: where the running system is found (endpoint.json or --connect), bad options."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import pytest

from runtime.cli.main import main
from runtime.cli.planner import endpoint_of


def _args(**kw: object) -> argparse.Namespace:
    return argparse.Namespace(**{"run": None, "connect": None, "prefix": None, **kw})


def test_the_endpoint_comes_from_the_running_launch_or_from_connect(tmp_path: Path) -> None:
    info = {"prefix": "lab/one", "connect": ["tcp/127.0.0.1:41000"], "pid": os.getpid()}
    (tmp_path / "endpoint.json").write_text(json.dumps(info))
    assert endpoint_of(_args(run=tmp_path)) == (["tcp/127.0.0.1:41000"], "lab/one")
    assert endpoint_of(_args(run=tmp_path, prefix="x"))[1] == "x"
    assert endpoint_of(_args(connect="tcp/127.0.0.1:7447")) == (["tcp/127.0.0.1:7447"], "lfd")


def test_a_missing_or_stale_endpoint_file_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(ValueError, match=r"endpoint\.json: not found; is a launch"):
        endpoint_of(_args(run=tmp_path))
    with pytest.raises(ValueError, match="give --run DIR"):
        endpoint_of(_args())
    dead = 2**22 + 12345  # above the default pid_max: no such process
    (tmp_path / "endpoint.json").write_text(json.dumps({"connect": ["tcp/a:1"], "pid": dead}))
    with pytest.raises(ValueError, match=rf"pid {dead}\) is no longer running"):
        endpoint_of(_args(run=tmp_path))
    assert main(["planner", "--run", str(tmp_path), "status"]) == 2
    assert "no longer running" in capsys.readouterr().err
    assert main(["planner", "--connect", "tcp/127.0.0.1:1", "plan", "--initial", "a,b"]) == 2
    assert "expected numbers separated by commas" in capsys.readouterr().err
