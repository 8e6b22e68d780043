"""Demonstrations from recorded sessions (real MCAP files written and read back)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from runtime.bus.messages import SlaveState, encode
from runtime.recording import SessionWriter, make_session_metadata, read_session
from runtime.recording.demonstrations import (
    SessionDataError,
    demonstration_from_session,
    learned_arms,
    load_recorded_demonstrations,
)


def _write_demo(
    path: Path,
    arms: list[str],
    right0: np.ndarray,
    left0: np.ndarray,
    outcome: str = "completed",
    n: int = 50,
    since_i: int | None = None,
    end: dict | None = None,
) -> Path:
    meta = make_session_metadata(
        node="recorder",
        prefix="lfd",
        task="looping_two_arms" if len(arms) == 2 else "touch_and_return",
        demo_index=0,
        initial_condition=(left0 - right0).tolist(),
        detail=json.dumps({"arms": arms}),
        extra=None if since_i is None else {"event_stamp_ns": 10_000_000_000 + since_i * 4_000_000},
    )
    writer = SessionWriter(path, meta)
    t0 = 10_000_000_000
    for i in range(n):
        stamp = t0 + i * 4_000_000  # 250 Hz
        for arm, start in (("right", right0), ("left", left0)):
            tip = start + np.array([0.001 * i, 0.0, 0.0005 * i if arm == "left" else 0.0])
            msg = SlaveState(
                arm=arm,
                position=tuple(tip),
                joint_positions=(0.0, 0.0, 0.1),
                setpoint_position=tuple(tip),
                seq=i,
                stamp_ns=stamp,
            )
            writer.write(f"lfd/slave/{arm}/measured_cp", encode(msg), stamp + 1000)
    writer.close({"outcome": outcome, **(end or {})})
    return path


RIGHT0 = np.array([0.04, 0.0, 0.02])
LEFT0 = np.array([-0.03, 0.01, -0.01])


def test_one_arm_demonstration_from_the_measured_tips(tmp_path: Path) -> None:
    session = read_session(_write_demo(tmp_path / "demo_000.mcap", ["right"], RIGHT0, LEFT0))
    demo = demonstration_from_session(session)
    assert demo.states.shape == (50, 3)
    np.testing.assert_allclose(demo.initial_condition, LEFT0 - RIGHT0)  # eq. 12
    np.testing.assert_allclose(demo.states[0], RIGHT0)
    np.testing.assert_allclose(demo.t[-1], 49 * 0.004)
    assert demo.metadata["task"] == "touch_and_return"


def test_states_stamped_before_demo_start_are_left_out(tmp_path: Path) -> None:
    """On a loaded machine states from before the demo_start event arrive after it."""
    path = _write_demo(tmp_path / "demo_000.mcap", ["right"], RIGHT0, LEFT0, since_i=10)
    demo = demonstration_from_session(read_session(path))
    assert demo.states.shape == (40, 3)
    np.testing.assert_allclose(demo.states[0], RIGHT0 + np.array([0.010, 0.0, 0.0]))
    np.testing.assert_allclose(demo.initial_condition, LEFT0 - RIGHT0 + np.array([0.0, 0.0, 0.005]))


def test_two_arm_demonstration_stacks_right_then_left(tmp_path: Path) -> None:
    session = read_session(_write_demo(tmp_path / "d.mcap", ["right", "left"], RIGHT0, LEFT0))
    demo = demonstration_from_session(session)
    assert demo.states.shape == (50, 6)  # eq. 14
    np.testing.assert_allclose(demo.states[:, 3:][-1], LEFT0 + np.array([0.049, 0.0, 0.0245]))


def test_aborted_sessions_are_left_out_and_an_empty_folder_is_an_error(tmp_path: Path) -> None:
    _write_demo(tmp_path / "demo_000.mcap", ["right"], RIGHT0, LEFT0)
    _write_demo(tmp_path / "demo_001.mcap", ["right"], RIGHT0, LEFT0, outcome="aborted")
    demos = load_recorded_demonstrations(tmp_path)
    assert [d.metadata["name"] for d in demos] == ["demo_000.mcap"]
    with pytest.raises(SessionDataError, match="no completed demonstration"):
        load_recorded_demonstrations(tmp_path, task="looping_single_arm")


def test_a_session_without_measured_states_names_the_file_and_key(tmp_path: Path) -> None:
    writer = SessionWriter(tmp_path / "empty.mcap", make_session_metadata(prefix="lfd"))
    writer.close({"outcome": "completed"})
    with pytest.raises(SessionDataError, match=r"empty\.mcap.*lfd/slave/right/measured_cp"):
        demonstration_from_session(read_session(tmp_path / "empty.mcap"))


def test_learned_arms_from_the_detail_or_the_default() -> None:
    assert learned_arms({"detail": json.dumps({"arms": ["right", "left"]})}) == ["right", "left"]
    assert learned_arms({"detail": "free text"}) == ["right"]
    assert learned_arms({}, default=["left"]) == ["left"]


REPO = Path(__file__).resolve().parents[2]


def test_the_shipped_learn_config_is_valid() -> None:
    from runtime.cli.learn import read_learn_config
    from runtime.planning import get_planner

    conf = read_learn_config(REPO / "configs" / "learn.toml")
    planner = get_planner(conf.planner, **conf.params)  # parameters validated here
    assert planner.get_params()["n_steps"] == conf.params["n_steps"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[learn]\nplaner = "dtw_lwr"\n', r"learn\.planer: unknown key"),
        ('[learn]\narms = ["middle"]\n', r"learn\.arms: unknown arm"),
        ("[learn]\nparams = 3\n", r"learn\.params: expected a dict"),
        ("[other]\n", r"expected a \[learn\] table"),
        ("[learn\n", "not valid TOML"),
    ],
)
def test_learn_config_errors_name_the_file_and_key(tmp_path: Path, text: str, message: str) -> None:
    from runtime.cli.learn import read_learn_config

    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as info:
        read_learn_config(path)
    assert str(path) in str(info.value)


def test_incomplete_demonstrations_are_skipped_with_a_warning_unless_allowed(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 12: a demonstration the recorder marked incomplete is not learned from."""
    import argparse

    from runtime.cli import inspect as inspect_cli
    from runtime.cli import learn as learn_cli

    missing = ["lfd/slave/right/measured_cp: 750 message(s) lost in 1 gap(s)"]
    _write_demo(tmp_path / "demo_000.mcap", ["right"], RIGHT0, LEFT0)
    _write_demo(
        tmp_path / "demo_001.mcap", ["right"], RIGHT0 + 0.01, LEFT0, "incomplete",
        end={"missing": missing, "lost": {"lfd/slave/right/measured_cp": 750}},
    )  # fmt: skip
    with caplog.at_level("WARNING"):
        demos = load_recorded_demonstrations(tmp_path)
    assert [d.metadata["name"] for d in demos] == ["demo_000.mcap"]
    assert "skipping incomplete" in caplog.text and missing[0] in caplog.text
    assert "--allow-incomplete" in caplog.text
    both = load_recorded_demonstrations(tmp_path, allow_incomplete=True)
    assert [d.metadata["name"] for d in both] == ["demo_000.mcap", "demo_001.mcap"]

    def cli(module, *argv: str) -> int:
        parser = argparse.ArgumentParser()
        module.add_arguments(parser)
        return module.run(parser.parse_args(list(argv)))

    model = tmp_path / "m.npz"
    assert cli(learn_cli, str(tmp_path), "--planner", "mean", "--out", str(model)) == 0
    assert "from 1 demonstration(s)" in capsys.readouterr().out
    argv = (str(tmp_path), "--planner", "mean", "--out", str(model), "--allow-incomplete")
    assert cli(learn_cli, *argv) == 0
    assert "from 2 demonstration(s)" in capsys.readouterr().out
    assert cli(inspect_cli, str(tmp_path / "demo_001.mcap")) == 0
    out = capsys.readouterr().out
    assert "outcome incomplete" in out and f"MISSING    {missing[0]}" in out
    assert "lost       750 message(s) by seq" in out


def test_learn_refuses_a_folder_mixing_tasks_unless_one_is_chosen(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 12: a mixed folder was learned as one task."""
    import argparse

    from runtime.cli import learn as learn_cli

    _write_demo(tmp_path / "demo_000.mcap", ["right"], RIGHT0, LEFT0)
    _write_demo(tmp_path / "demo_001.mcap", ["right"], RIGHT0 + 0.01, LEFT0)
    _write_demo(tmp_path / "demo_002.mcap", ["right", "left"], RIGHT0, LEFT0)
    parser = argparse.ArgumentParser()
    learn_cli.add_arguments(parser)
    model = tmp_path / "m.npz"
    args = parser.parse_args([str(tmp_path), "--planner", "mean", "--out", str(model)])
    assert learn_cli.run(args) == 2
    assert "2 tasks (looping_two_arms, touch_and_return); choose one with --task" in (
        capsys.readouterr().err
    )
    assert not model.exists()
    args = parser.parse_args([*map(str, [tmp_path, "--planner", "mean", "--out", model]),
                              "--task", "touch_and_return"])  # fmt: skip
    assert learn_cli.run(args) == 0


def test_eval_sessions_keep_each_demonstration_with_its_own_task(tmp_path: Path) -> None:
    """A folder recorded before folders kept one task can mix tasks: ``lfd eval --sessions``
    judges each demonstration under its own task, never the mix as the first one's."""
    import argparse

    from sim.evaluation import load_datasets

    _write_demo(tmp_path / "demo_000.mcap", ["right", "left"], RIGHT0, LEFT0)
    _write_demo(tmp_path / "demo_001.mcap", ["right"], RIGHT0, LEFT0)
    _write_demo(tmp_path / "demo_002.mcap", ["right"], RIGHT0 + 0.001, LEFT0)
    tasks = ["touch_and_return", "looping_two_arms"]
    args = argparse.Namespace(sessions=[tmp_path], tasks=tasks)
    datasets, _ = load_datasets(args)
    assert {task: len(demos) for task, demos in datasets.items()} == {
        "looping_two_arms": 1,
        "touch_and_return": 2,
    }
    assert all(d.metadata["task"] == t for t, demos in datasets.items() for d in demos)
    only = load_datasets(argparse.Namespace(sessions=[tmp_path], tasks=["touch_and_return"]))[0]
    assert list(only) == ["touch_and_return"]
