"""One owner per folder (issue 12): the folder lock, a recordings folder's task, and the
``lfd record`` overrides that used to paste ``--out`` into TOML unescaped."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from runtime.bus.folder_lock import LAUNCH_LOCK, FolderBusy, FolderLock
from runtime.launch.config import load_config
from runtime.recording import (
    FOLDER_FILE,
    RecordingError,
    SessionWriter,
    claim_folder,
    folder_task,
    make_session_metadata,
)
from sim import record

HOLD = (
    "import sys, time; from runtime.bus.folder_lock import FolderLock; "
    "lock = FolderLock(sys.argv[1], what='test holder'); print('held', flush=True); time.sleep(30)"
)


def test_a_held_folder_is_refused_naming_the_holder_and_freed_when_it_dies(
    tmp_path: Path,
) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
        with pytest.raises(FolderBusy) as info:
            FolderLock(tmp_path)
        text = str(info.value)
        assert f"{tmp_path} is in use by test holder: pid {proc.pid} on host" in text
        assert "python" in text and "since 20" in text
        with FolderLock(tmp_path, "other.lock"):  # another lock name is another owner
            pass
    finally:
        proc.kill()
        proc.wait(10)
    with FolderLock(tmp_path, LAUNCH_LOCK) as lock:  # the kernel freed it with the holder
        assert lock.path.read_text().startswith("{")


def test_a_recordings_folder_belongs_to_one_task(tmp_path: Path) -> None:
    assert folder_task(tmp_path) is None
    claim_folder(tmp_path, "touch_and_return")
    claim_folder(tmp_path, "touch_and_return")  # the same task again: fine
    assert folder_task(tmp_path) == "touch_and_return"
    with pytest.raises(RecordingError, match="holds recordings of task 'touch_and_return'"):
        claim_folder(tmp_path, "looping_single_arm")
    (tmp_path / FOLDER_FILE).write_text("[1]")
    with pytest.raises(RecordingError, match=FOLDER_FILE):
        folder_task(tmp_path)


def _args(out: Path, task: str = "touch_and_return") -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    record.add_arguments(parser)
    return parser.parse_args(["--task", task, "--out", str(out)])


@pytest.mark.parametrize("name", ['x"y', "a\\b", "sp ace=1", "tab\tx"])
def test_record_out_is_passed_as_one_toml_string(tmp_path: Path, name: str) -> None:
    out = tmp_path / "rec" / name
    config = load_config(record.DEFAULT_CONFIG, record.overrides(_args(out), only=[0]))
    nodes = {n.name: n for n in config.nodes}
    assert nodes["recorder"].params.out_dir == out.resolve()
    assert config.system.output == out.resolve() / "launch"
    assert nodes["master"].params.only == [0]


def test_lfd_record_refuses_a_folder_of_another_task_before_starting(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    claim_folder(tmp_path / "a", "touch_and_return")
    assert record.run(_args(tmp_path / "a", "looping_single_arm")) == 2
    err = capsys.readouterr().err
    assert "holds recordings of task(s) touch_and_return;" in err and "nothing started" in err
    assert not (tmp_path / "a" / "launch").exists()
    legacy = tmp_path / "b"  # recorded before folders named their task
    meta = make_session_metadata(task="looping_two_arms", demo_index=0)
    SessionWriter(legacy / "demo_000.mcap", meta).close()
    assert record.folder_problem(legacy, "touch_and_return").endswith(
        "holds recordings of task(s) looping_two_arms; record touch_and_return in another folder"
    )
    assert record.folder_problem(legacy, "looping_two_arms") == ""
    assert record.folder_problem(tmp_path / "new", "touch_and_return") == ""


def test_missing_demos_counts_only_completed_recordings_of_the_task(tmp_path: Path) -> None:
    from runtime.recording import list_sessions

    for name, index, outcome in [
        ("demo_000.mcap", 0, "completed"), ("demo_001.mcap", 1, "incomplete"),
        ("demo_001-1.mcap", 1, "completed"), ("demo_002.mcap", 2, "aborted"),
    ]:  # fmt: skip
        meta = make_session_metadata(task="touch_and_return", demo_index=index)
        SessionWriter(tmp_path / name, meta).close({"outcome": outcome})
    sessions = list_sessions(tmp_path)
    assert record.missing_demos(sessions, "touch_and_return", 4) == [2, 3]
    assert record.missing_demos(sessions, "looping_single_arm", 2) == [0, 1]
    assert np.isfinite(sum(s.duration_s for s in sessions))
