"""The [clock] table of a launch file: validated before anything starts, one for the launch."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from runtime.launch.config import ConfigError, load_config

REPO = Path(__file__).resolve().parents[2]
RECORD = REPO / "configs" / "record.toml"


def errors(overrides: list[str], path: Path = RECORD) -> list[str]:
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides)
    return info.value.errors


def test_real_is_the_default_and_sim_is_one_set_away(tmp_path: Path) -> None:
    out = f'system.output="{tmp_path}"'
    real = load_config(RECORD, [out])
    assert real.clock.mode == "real" and real.clock_spec() is None
    sim = load_config(RECORD, [out, "clock.mode=sim", "clock.realtime_factor=2"])
    spec = sim.clock_spec()
    assert spec is not None
    assert (spec.owner, spec.participants) == ("slave", ("interpolator", "master", "recorder"))
    assert (spec.step_ns, spec.exchange_ticks, spec.realtime_factor) == (1_000_000, 50, 2.0)
    assert sim.to_dict()["clock"]["mode"] == "sim"


@pytest.mark.parametrize(
    ("override", "key", "words"),
    [
        ('clock.mode="wall"', "clock.mode", "real"),
        ("clock.step_s=0", "clock.step_s", "> 0"),
        ("clock.step_s=-0.001", "clock.step_s", "> 0"),
        ("clock.realtime_factor=-1", "clock.realtime_factor", ">= 0"),
        ("clock.exchange_ticks=0", "clock.exchange_ticks", ">= 1"),
        ("clock.guard_s=0", "clock.guard_s", "> 0"),
        ("clock.tempo=3", "clock.tempo", "unknown"),
    ],
)
def test_bad_clock_values_name_the_key(override: str, key: str, words: str) -> None:
    found = [e for e in errors([override]) if key in e]
    assert len(found) == 1 and words in found[0], errors([override])


def test_a_node_cannot_have_a_clock_of_its_own() -> None:
    (error,) = errors(['slave.clock="sim"'])
    assert "nodes.slave.clock" in error and "one table for the whole launch" in error


def test_sim_needs_an_owner_and_rates_on_the_step(tmp_path: Path) -> None:
    no_slave = tmp_path / "no_slave.toml"
    no_slave.write_text('[clock]\nmode = "sim"\n[nodes.a]\nkind = "ticker"\n')
    (error,) = errors([], no_slave)
    assert "clock.owner" in error and "no node of the launch owns clocks" in error
    (error,) = errors(["clock.mode=sim", 'clock.owner="nobody"'])
    assert "no node is called 'nobody'" in error
    (error,) = errors(["clock.mode=sim", "master.rate_hz=300"])
    assert "nodes.master.rate_hz" in error and "300 Hz is not a whole number" in error
    (error,) = errors(["clock.mode=sim", 'launch.on_failure="restart"'])
    assert "launch.on_failure" in error


def test_the_launch_refuses_a_bad_clock_with_exit_2(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "runtime.cli.main", "launch", str(RECORD), "--set",
         "clock.step_s=0", "--set", f'system.output="{tmp_path / "out"}"'],
        capture_output=True, text=True, timeout=60, cwd=REPO,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "clock.step_s" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()
