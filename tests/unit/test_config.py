"""The launch-file schema: every kind of error names the file, the key and what was expected."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Annotated, ClassVar

import msgspec
import pytest
from msgspec import Meta

import runtime.cli.launch
import runtime.launch.launcher
from runtime.bus.node import Node
from runtime.launch.config import ConfigError, LaunchConfig, load_config, parse_override
from runtime.planning import available_planners

REPO = Path(__file__).resolve().parents[2]


class PlanTestParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Parameters that need whole-config checks: a planner name, a file and a folder."""

    planner: Annotated[str, Meta(extra={"planner": True})] = ""
    model: Annotated[str, Meta(extra={"path": "file"})] = ""
    data_dir: Annotated[str, Meta(extra={"path": "dir"})] = ""
    models: tuple[Annotated[str, Meta(extra={"path": "file"})], ...] = ()
    gain: Annotated[float, Meta(ge=0.0, le=10.0)] = 1.0
    samples: int = 10


class PlanTestNode(Node):
    """A node kind used only through ``module:Class`` in these tests (never run)."""

    kind: ClassVar[str] = "plan_test"
    Params: ClassVar[type] = PlanTestParams


PLAN_KIND = f"{__name__}:PlanTestNode"


def write(tmp_path: Path, text: str, name: str = "launch.toml") -> Path:
    path = tmp_path / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def errors_of(path: Path, overrides: list[str] | None = None) -> list[str]:
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides or [])
    assert str(info.value) == "\n".join(info.value.errors)
    return info.value.errors


def only(errors: list[str], key: str) -> str:
    """The one error about ``key``."""
    found = [e for e in errors if f" {key}:" in e]
    assert len(found) == 1, (key, errors)
    return found[0]


TWO_TICKERS = """
[system]
name = "pair"
prefix = "test/pair"
output = "{out}"
log_level = "DEBUG"

[launch]
start_timeout_s = 4
on_failure = "restart"
max_restarts = 2

[nodes.fast]
kind = "ticker"
rate_hz = 1000

[nodes.slow]
kind = "ticker"
rate_hz = 10
publish = false
"""


# -- a valid file ---------------------------------------------------------------------------
def test_valid_file_gives_typed_sections_and_nodes_in_file_order(tmp_path: Path) -> None:
    path = write(tmp_path, TWO_TICKERS.format(out=tmp_path / "o"))
    config = load_config(path)
    assert isinstance(config, LaunchConfig)
    assert [n.name for n in config.nodes] == ["fast", "slow"]
    assert config.system.name == "pair"
    assert config.system.prefix == "test/pair"
    assert config.system.log_level == "DEBUG"
    assert config.system.output == (tmp_path / "o").resolve()
    assert config.launch.start_timeout_s == 4.0
    assert isinstance(config.launch.start_timeout_s, float)
    assert config.launch.on_failure == "restart"
    assert config.launch.max_restarts == 2
    assert config.launch.stop_timeout_s == 5.0  # default
    slow = config.node("slow")
    assert slow.kind == "ticker"
    assert slow.params.rate_hz == 10.0
    assert slow.params.publish is False
    assert slow.params_dict()["fail_after_s"] == 0.0  # defaults are spelled out for the spec
    assert config.zenoh.mode == "peer"
    assert config.zenoh.listen == ["tcp/127.0.0.1:0"]
    assert config.zenoh.multicast_scouting is False
    json.dumps(config.to_dict())  # JSON-able


def test_defaults_name_from_file_and_output_relative_to_cwd(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = write(tmp_path, '[nodes.e]\nkind = "echo"\n', name="cfg/my_sys.toml")
    monkeypatch.chdir(tmp_path)
    config = load_config(path)
    assert config.system.name == "my_sys"
    assert config.system.output == (tmp_path / "out" / "my_sys").resolve()
    assert config.system.prefix == "lfd"
    assert not config.system.output.exists()  # validation creates nothing


# -- every kind of error --------------------------------------------------------------------
def test_unknown_keys_at_every_level_with_suggestions(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        """
[sytem]
name = "x"
[system]
prefx = "lfd"
[launch]
on_failur = "stop"
[zenoh]
mod = "peer"
[nodes.a]
kind = "ticker"
rate_hs = 10
""",
    )
    errors = errors_of(path)
    assert len(errors) == 5, errors
    assert all(e.startswith(f"{path}: ") for e in errors)
    assert "did you mean 'system'" in only(errors, "sytem")
    assert "did you mean 'prefix'" in only(errors, "system.prefx")
    assert "did you mean 'on_failure'" in only(errors, "launch.on_failur")
    assert "did you mean 'mode'" in only(errors, "zenoh.mod")
    message = only(errors, "nodes.a.rate_hs")
    assert "unknown key" in message and "did you mean 'rate_hz'" in message


def test_wrong_types(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        """
[system]
prefix = 3
[launch]
max_restarts = "3"
sequential_start = "yes"
[zenoh]
listen = "tcp/127.0.0.1:0"
[nodes.a]
kind = "ticker"
rate_hz = "fast"
publish = 1
""",
    )
    errors = errors_of(path)
    assert len(errors) == 6, errors
    assert "expected a key prefix" in only(errors, "system.prefix")
    assert 'expected an integer >= 0, got "3"' in only(errors, "launch.max_restarts")
    assert "expected true or false" in only(errors, "launch.sequential_start")
    assert "expected a list of endpoints" in only(errors, "zenoh.listen")
    rate = only(errors, "nodes.a.rate_hz")
    assert rate.startswith(f"{path}: nodes.a.rate_hz: expected a number") and "fast" in rate
    assert "expected true or false" in only(errors, "nodes.a.publish")


def test_out_of_range_values(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        f"""
[launch]
start_timeout_s = 0
restart_delay_s = -1
on_failure = "retry"
[nodes.a]
kind = "ticker"
rate_hz = 0.5
[nodes.b]
kind = "{PLAN_KIND}"
gain = 11
""",
    )
    errors = errors_of(path)
    assert len(errors) == 5, errors
    assert "expected a number > 0" in only(errors, "launch.start_timeout_s")
    assert "expected a number >= 0" in only(errors, "launch.restart_delay_s")
    assert "expected one of stop, restart" in only(errors, "launch.on_failure")
    assert ">= 1.0, got 0.5" in only(errors, "nodes.a.rate_hz")
    assert "<= 10.0, got 11" in only(errors, "nodes.b.gain")


def test_unknown_node_kind_lists_the_known_ones(tmp_path: Path) -> None:
    path = write(tmp_path, '[nodes.a]\nkind = "tiker"\n[nodes.b]\nrate_hz = 5\n')
    errors = errors_of(path)
    kind = only(errors, "nodes.a.kind")
    assert "unknown node kind 'tiker'" in kind
    assert "did you mean 'ticker'" in kind
    assert "echo" in kind and "ticker" in kind  # the known kinds
    assert "missing" in only(errors, "nodes.b.kind")


def test_unloadable_module_class_kind(tmp_path: Path) -> None:
    path = write(tmp_path, '[nodes.a]\nkind = "no_such_module_xyz:Node"\n')
    assert "cannot load" in only(errors_of(path), "nodes.a.kind")


def test_unknown_planner(tmp_path: Path) -> None:
    known = sorted(available_planners())
    assert known, "the built-in planners are registered"
    path = write(
        tmp_path,
        f'[nodes.p]\nkind = "{PLAN_KIND}"\nplanner = "dtw_lrw"\n'
        f'[nodes.q]\nkind = "{PLAN_KIND}"\nplanner = "{known[0]}"\n',
    )
    errors = errors_of(path)
    assert len(errors) == 1, errors
    message = only(errors, "nodes.p.planner")
    assert "unknown planner 'dtw_lrw'" in message
    assert all(name in message for name in known)


def test_missing_file_and_folder_resolved_against_the_config_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    conf_dir = tmp_path / "configs"
    (conf_dir / "models").mkdir(parents=True)
    (conf_dir / "models" / "m.npz").write_bytes(b"x")
    path = write(
        conf_dir,
        f'[nodes.ok]\nkind = "{PLAN_KIND}"\nmodel = "models/m.npz"\ndata_dir = "models"\n'
        f'[nodes.bad]\nkind = "{PLAN_KIND}"\nmodel = "models/missing.npz"\n'
        'data_dir = "models/m.npz"\n',
    )
    monkeypatch.chdir(tmp_path)  # relative paths must not depend on the current folder
    errors = errors_of(path)
    assert len(errors) == 2, errors
    model = only(errors, "nodes.bad.model")
    assert str(conf_dir / "models" / "missing.npz") in model and "not found" in model
    assert "is not a folder" in only(errors, "nodes.bad.data_dir")

    path.write_text(
        f'[nodes.ok]\nkind = "{PLAN_KIND}"\nmodel = "models/m.npz"\ndata_dir = "models"\n'
    )
    ok = load_config(path).node("ok").params
    assert ok.model == str((conf_dir / "models" / "m.npz").resolve())  # absolute for the node
    assert ok.data_dir == str((conf_dir / "models").resolve())

    # each item of a list of paths is checked and resolved
    path.write_text(f'[nodes.ok]\nkind = "{PLAN_KIND}"\nmodels = ["models/m.npz", "nope.npz"]\n')
    assert "not found" in only(errors_of(path), "nodes.ok.models[1]")
    path.write_text(f'[nodes.ok]\nkind = "{PLAN_KIND}"\nmodels = ["models/m.npz"]\n')
    assert load_config(path).node("ok").params.models == (str(conf_dir / "models" / "m.npz"),)


def test_toml_syntax_error_has_line_and_column(tmp_path: Path) -> None:
    path = write(tmp_path, '[nodes.a]\nkind = "ticker"\nrate_hz = = 3\n')
    errors = errors_of(path)
    assert len(errors) == 1
    assert errors[0].startswith(f"{path}:3:11: TOML syntax error: Invalid value")
    assert "rate_hz = = 3" in errors[0]  # the offending line is shown


def test_duplicated_node_names(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        '[nodes.a]\nkind = "ticker"\n\n[nodes.b]\nkind = "echo"\n\n[nodes.a]\nkind = "echo"\n',
    )
    errors = errors_of(path)
    assert errors == [
        f"{path}:7: nodes.a: duplicated node name (already defined at line 1); every node "
        "needs its own name"
    ]


def test_bad_node_name_and_node_that_is_not_a_table(tmp_path: Path) -> None:
    path = write(tmp_path, '[nodes."bad name"]\nkind = "echo"\n[nodes]\nc = 3\n')
    errors = errors_of(path)
    assert "bad node name" in only(errors, "nodes.bad name")
    assert "expected a table, got 3" in only(errors, "nodes.c")


def test_no_nodes(tmp_path: Path) -> None:
    path = write(tmp_path, '[system]\nname = "empty"\n')
    assert "nothing to launch" in only(errors_of(path), "nodes")


def test_client_mode_needs_a_router(tmp_path: Path) -> None:
    path = write(tmp_path, '[zenoh]\nmode = "client"\n[nodes.a]\nkind = "echo"\n')
    assert "needs the endpoint of at least one router" in only(errors_of(path), "zenoh.connect")


def test_cross_field_check_of_the_node_kind(tmp_path: Path) -> None:
    path = write(tmp_path, '[nodes.e]\nkind = "echo"\nin_key = "k"\nout_key = "k"\n')
    errors = errors_of(path)
    assert len(errors) == 1
    assert errors[0].startswith(f"{path}: nodes.e: ") and "must differ" in errors[0]


def test_all_errors_are_collected_in_one_report(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        f"""
[system]
log_level = "LOUD"
[launch]
max_restarts = -1
[nodes.a]
kind = "ticker"
rate_hz = "fast"
fail_after_s = -2
[nodes.b]
kind = "nope"
[nodes.c]
kind = "{PLAN_KIND}"
planner = "unknown_planner"
model = "missing.npz"
samples = 2.5
""",
    )
    errors = errors_of(path)
    keys = [
        "system.log_level",
        "launch.max_restarts",
        "nodes.a.rate_hz",
        "nodes.a.fail_after_s",
        "nodes.b.kind",
        "nodes.c.planner",
        "nodes.c.model",
        "nodes.c.samples",
    ]
    assert len(errors) == len(keys), errors
    for key in keys:
        assert only(errors, key).startswith(f"{path}: {key}: ")


def test_unreadable_file(tmp_path: Path) -> None:
    errors = errors_of(tmp_path / "absent.toml")
    assert errors[0].startswith(f"{tmp_path / 'absent.toml'}: cannot read")


# -- overrides ------------------------------------------------------------------------------
def test_parse_override_values() -> None:
    assert parse_override("a.rate_hz=200") == (["a", "rate_hz"], 200)
    assert parse_override("zenoh.listen=['tcp/127.0.0.1:7000']") == (
        ["zenoh", "listen"],
        ["tcp/127.0.0.1:7000"],
    )
    assert parse_override("p.planner = nearest") == (["p", "planner"], "nearest")  # string
    assert parse_override("a.flag=true") == (["a", "flag"], True)
    assert parse_override('zenoh.extra."transport/auth/usrpwd/user"=alice') == (
        ["zenoh", "extra", "transport/auth/usrpwd/user"],
        "alice",
    )
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_override("a.rate_hz")


def test_overrides_apply_before_validation(tmp_path: Path) -> None:
    path = write(tmp_path, TWO_TICKERS.format(out=tmp_path / "o"))
    config = load_config(
        path,
        [
            "fast.rate_hz=250",
            "nodes.slow.publish=true",
            "system.prefix=other",
            "zenoh.listen=['tcp/127.0.0.1:0', 'tcp/127.0.0.1:0']",
            "launch.on_failure=stop",
        ],
    )
    assert config.node("fast").params.rate_hz == 250.0
    assert config.node("slow").params.publish is True
    assert config.system.prefix == "other"
    assert config.zenoh.listen == ["tcp/127.0.0.1:0", "tcp/127.0.0.1:0"]
    assert config.launch.on_failure == "stop"
    assert len(config.overrides) == 5


def test_bad_overrides_are_reported_with_the_file(tmp_path: Path) -> None:
    path = write(tmp_path, TWO_TICKERS.format(out=tmp_path / "o"))
    errors = errors_of(path, ["fats.rate_hz=5", "fast.rate_hz=fast", "fast=3", "slow.rate_hz"])
    assert len(errors) == 4, errors
    assert "no node 'fats'" in errors[0] and "did you mean 'fast'" in errors[0]
    assert "expected NODE.PARAM=VALUE" in errors[1]
    assert "expected KEY=VALUE" in errors[2]
    rate = only(errors, "nodes.fast.rate_hz")
    assert "expected a number" in rate and "(from --set fast.rate_hz=fast)" in rate
    assert all(e.startswith(f"{path}: ") for e in errors)


# -- lfd launch on a bad file ---------------------------------------------------------------
BAD = """
[system]
output = "{out}"
[nodes.a]
kind = "ticker"
rate_hz = "fast"
[nodes.b]
kind = "tiker"
"""


def test_launch_of_a_bad_file_exits_2_and_creates_nothing(tmp_path: Path) -> None:
    out = tmp_path / "out"
    path = write(tmp_path, BAD.format(out=out))
    proc = subprocess.run(
        [sys.executable, "-m", "runtime.cli.launch", str(path), "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert proc.returncode == 2, proc.stderr
    assert "2 error(s) in the launch file, nothing started" in proc.stderr
    assert "nodes.a.rate_hz" in proc.stderr and "nodes.b.kind" in proc.stderr
    assert not out.exists()  # no output folder, no spec file
    assert not list(tmp_path.rglob("*.spec.json"))


def test_launch_of_a_bad_file_never_spawns_a_process(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    spawned: list[object] = []

    def no_popen(*args: object, **kwargs: object) -> None:
        spawned.append(args)
        raise AssertionError("a process was started")

    monkeypatch.setattr(runtime.launch.launcher.subprocess, "Popen", no_popen)
    path = write(tmp_path, BAD.format(out=tmp_path / "out"))
    args = argparse.Namespace(
        config=path, overrides=["a.rate_hz=5"], duration=None, quiet=True, check=False
    )
    assert runtime.cli.launch.run(args) == runtime.launch.launcher.EXIT_CONFIG
    assert spawned == []
    err = capsys.readouterr().err
    assert "1 error(s)" in err and "nodes.b.kind" in err  # the override fixed nodes.a


def test_launch_check_prints_the_resolved_config(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write(tmp_path, TWO_TICKERS.format(out=tmp_path / "o"))
    args = argparse.Namespace(
        config=path, overrides=["slow.rate_hz=20"], duration=None, quiet=True, check=True
    )
    assert runtime.cli.launch.run(args) == 0
    resolved = json.loads(capsys.readouterr().out)
    assert resolved["nodes"]["slow"]["rate_hz"] == 20.0
    assert resolved["nodes"]["fast"]["kind"] == "ticker"
    assert not (tmp_path / "o").exists()


def _launch_files() -> list[str]:
    """The shipped launch files: every configs/*.toml with nodes (learn.toml is a [learn]
    table for ``lfd learn``, tested in test_learn.py)."""
    import tomllib

    return sorted(
        p.name for p in (REPO / "configs").glob("*.toml") if "nodes" in tomllib.loads(p.read_text())
    )


@pytest.mark.parametrize("name", _launch_files())
def test_shipped_configs_are_valid(name: str) -> None:
    load_config(REPO / "configs" / name)


def test_the_shipped_launch_files_include_the_recording_pipeline() -> None:
    assert {"echo.toml", "ticker.toml", "record.toml"} <= set(_launch_files())
