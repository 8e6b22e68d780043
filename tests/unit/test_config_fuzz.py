"""Config fuzzing: random and mutated launch files give a ConfigError (exit 2 from
``lfd launch``) and start nothing; never a traceback, whatever the text."""

from __future__ import annotations

import random
import subprocess
import sys
from pathlib import Path

import pytest
from hostile import mutated_launch_files

from runtime.launch.config import ConfigError, LaunchConfig, load_config

REPO = Path(__file__).resolve().parents[2]
BASE = (REPO / "configs" / "echo.toml").read_text()


def _check_all(tmp_path: Path, n: int, seed: int) -> list[Path]:
    """Check ``n`` mutations in-process; return a few files the checker refused."""
    refused: list[Path] = []
    path = tmp_path / "fuzzed.toml"
    for i, text in enumerate(mutated_launch_files(BASE, n, seed)):
        path.write_bytes(text.encode("utf-8", errors="surrogatepass"))
        try:
            assert isinstance(load_config(path), LaunchConfig)
        except ConfigError as exc:
            assert exc.errors and all(isinstance(e, str) and e for e in exc.errors), text
            if len(refused) < 2 and i % 7 == 0:
                keep = tmp_path / f"refused_{i}.toml"
                keep.write_bytes(path.read_bytes())
                refused.append(keep)
    return refused


def test_mutated_launch_files_are_refused_by_the_checker_and_the_cli(tmp_path: Path) -> None:
    refused = _check_all(tmp_path, 300, seed=12)
    rng = random.Random(12)
    noise = tmp_path / "noise.toml"
    noise.write_bytes(rng.randbytes(4096))
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    for path in [*refused, noise]:
        result = subprocess.run(
            [sys.executable, "-m", "runtime.cli.launch", str(path), "--duration", "1"],
            cwd=cwd, capture_output=True, text=True, timeout=60, check=False,
        )  # fmt: skip
        assert result.returncode == 2, (path.read_text(errors="replace"), result.stderr)
        assert "nothing started" in result.stderr or "cannot read" in result.stderr
        assert "Traceback" not in result.stderr
    assert not list(cwd.iterdir()), "a refused launch file created output"


@pytest.mark.slow
def test_many_mutated_launch_files(tmp_path: Path) -> None:
    _check_all(tmp_path, 20_000, seed=13)
