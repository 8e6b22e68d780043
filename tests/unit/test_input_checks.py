"""Bounded inputs and checks at config time (issue 12): every user error is found before any
process starts, with one line naming what and where; never a traceback."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from runtime.bus.zenoh_config import ZenohSection, open_bus_warnings
from runtime.cli.main import main
from runtime.launch import config as launch_config
from runtime.launch.config import ConfigError, load_config
from runtime.launch.paths import output_dir_problem, output_file_problem

REPO = Path(__file__).resolve().parents[2]
LFD = [sys.executable, "-c", "import sys; from runtime.cli.main import main; sys.exit(main())"]


def _errors(tmp_path: Path, text: str, overrides: tuple[str, ...] = ()) -> list[str]:
    path = tmp_path / "launch.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides)
    return info.value.errors


def _lfd(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*LFD, *args], capture_output=True, text=True, timeout=timeout, cwd=REPO, check=False
    )


ECHO = '[system]\noutput = "{out}"\n[nodes.echo]\nkind = "echo"\n'


def test_a_device_or_huge_launch_file_is_refused_without_reading_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    started = time.monotonic()
    with pytest.raises(ConfigError, match="not a regular file"):
        load_config("/dev/zero")
    assert time.monotonic() - started < 1.0
    big = tmp_path / "big.toml"
    big.write_text(ECHO.format(out=tmp_path) + "# padding\n" * 200)
    monkeypatch.setattr(launch_config, "MAX_LAUNCH_BYTES", 1000)
    with pytest.raises(ConfigError, match=r"larger than a launch file may be \(1000 bytes\)"):
        load_config(big)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00 not text")
    with pytest.raises(ConfigError, match="cannot read the launch file"):
        load_config(binary)


def test_lfd_launch_dev_zero_exits_2_quickly() -> None:
    started = time.monotonic()
    result = _lfd("launch", "/dev/zero", timeout=30)
    assert result.returncode == 2, result.stderr
    assert "/dev/zero" in result.stderr and "Traceback" not in result.stderr
    assert time.monotonic() - started < 30


def test_a_recorder_out_dir_that_is_a_file_is_found_at_check_time(tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("x")
    text = ECHO.format(out=tmp_path) + '[nodes.rec]\nkind = "recorder"\nout_dir = "afile"\n'
    errors = _errors(tmp_path, text)
    assert len(errors) == 1 and "nodes.rec.out_dir" in errors[0]
    assert "is a file, not a folder" in errors[0]


def test_an_output_folder_that_cannot_be_created_is_found_at_check_time(tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("x")
    errors = _errors(tmp_path, ECHO.format(out=tmp_path / "afile" / "out"))
    assert len(errors) == 1 and "system.output" in errors[0] and "which is a file" in errors[0]
    assert output_dir_problem(tmp_path / "new" / "deeper") is None
    assert "is a folder" in str(output_file_problem(tmp_path))


def test_a_negative_master_seed_is_found_at_check_time(tmp_path: Path) -> None:
    text = ECHO.format(out=tmp_path) + '[nodes.master]\nkind = "master"\nseed = -1\n'
    errors = _errors(tmp_path, text)
    assert len(errors) == 1 and "nodes.master.seed" in errors[0] and ">= 0" in errors[0]


def test_an_unknown_locator_scheme_is_found_at_check_time(tmp_path: Path) -> None:
    text = ECHO.format(out=tmp_path) + '[zenoh]\nlisten = ["tcpx/127.0.0.1:0"]\n'
    errors = _errors(tmp_path, text)
    assert len(errors) == 1 and "zenoh.listen[0]" in errors[0]
    assert "unknown locator scheme 'tcpx'" in errors[0]


def test_a_fixed_port_already_in_use_is_found_at_check_time(tmp_path: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        text = ECHO.format(out=tmp_path) + f'[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n'
        errors = _errors(tmp_path, text)
    assert len(errors) == 1 and "zenoh.listen[0]" in errors[0] and "cannot listen" in errors[0]


def test_a_5000_character_node_name_is_one_short_line(tmp_path: Path) -> None:
    name = "n" * 5000
    errors = _errors(tmp_path, ECHO.format(out=tmp_path) + f'[nodes.{name}]\nkind = "echo"\n')
    assert len(errors) == 1 and "5000 characters" in errors[0] and "at most 64" in errors[0]
    assert len(errors[0]) < 400 and "\n" not in errors[0]


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"listen": ["tcp/0.0.0.0:0"]}, "listens beyond this machine"),
        ({"listen": ["tcp/[::]:0"]}, "listens beyond this machine"),
        ({"listen": ["tcp/192.168.1.10:7447"]}, "listens beyond this machine"),
        ({"multicast_scouting": True}, "multicast announces the bus"),
    ],
)
def test_the_network_opens_only_with_allow_remote(table: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message) as info:
        ZenohSection.from_dict(table)
    assert "allow_remote = true" in str(info.value)
    opened = ZenohSection.from_dict({**table, "allow_remote": True})
    warnings = open_bus_warnings(opened)
    assert len(warnings) == 1 and ("OPEN" in warnings[0] or "multicast" in warnings[0])


def test_tls_listening_beyond_loopback_is_not_called_open() -> None:
    section = ZenohSection.from_dict({"listen": ["tls/0.0.0.0:7447"], "allow_remote": True})
    assert open_bus_warnings(section) == []
    assert open_bus_warnings(ZenohSection()) == []


def test_the_launcher_warns_loudly_that_the_bus_is_open(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "open.toml"
    path.write_text(
        ECHO.format(out=tmp_path / "out")
        + '[zenoh]\nlisten = ["tcp/127.0.0.1:0", "tcp/0.0.0.0:0"]\nallow_remote = true\n'
    )
    assert main(["launch", str(path), "--check"]) == 0  # checks, starts nothing
    err = capsys.readouterr().err
    assert "WARNING: THE BUS IS OPEN: listening on tcp/0.0.0.0:0 without TLS" in err
    refused = tmp_path / "closed.toml"
    refused.write_text(ECHO.format(out=tmp_path / "out") + '[zenoh]\nlisten = ["tcp/0.0.0.0:0"]\n')
    assert main(["launch", str(refused)]) == 2
    assert "allow_remote = true" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["eval", "--planners", "dtw_lwr", "--param", "dtw_lwr.d=-1"], "parameter d"),
        (["eval", "--planners", "mean", "--out", "{tmp}/afile"], "afile is a file"),
        (["learn", "{tmp}", "--param", "n_steps=100000000", "--out", "{tmp}/m"], "n_steps"),
        (["learn", "{tmp}", "--out", "{tmp}/afile/m.npz"], "afile is a file"),
    ],
)
def test_cli_user_errors_are_exit_2_and_one_line_before_any_work(
    args: list[str], named: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "afile").write_text("x")
    started = time.monotonic()
    code = main([a.format(tmp=tmp_path) for a in args])  # an exception would fail the test
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and named in lines[0], lines
    assert time.monotonic() - started < 10, "found before the computation"


def test_a_closed_stdout_ends_quietly() -> None:
    proc = subprocess.Popen(
        [*LFD, "planners"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO
    )
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the reader has gone before the first line, like `| head -0`
    try:
        err = proc.stderr.read().decode()
        code = proc.wait(timeout=60)
    finally:
        proc.kill()
    assert "Traceback" not in err and "BrokenPipe" not in err, err
    assert code == 128 + 13
