"""Learn a planner from recorded sessions: demonstrations from MCAP files, fit, save.

``lfd learn DIR --planner NAME --out MODEL`` fits and saves the planner (``MODEL.npz``, with
the training sessions in its header); the demonstrations are built as
:mod:`runtime.recording.demonstrations` says (the slave's measured tips, eq. 12).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import msgspec

from runtime.bus import tables
from runtime.bus.tables import Wording
from runtime.planning import PlanningError
from runtime.recording.demonstrations import ARMS, load_recorded_demonstrations


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lfd learn``."""
    parser.add_argument("sessions", type=Path, help="folder of recorded demonstrations (MCAP)")
    parser.add_argument(
        "--config", type=Path, default=None, help="TOML file with a [learn] table (see configs/)"
    )
    parser.add_argument(
        "--planner", default=None, help="registered planner name (default: dtw_lwr)"
    )
    parser.add_argument("--out", type=Path, required=True, help="model file (.npz)")
    parser.add_argument(
        "--param", action="append", default=[], metavar="KEY=VALUE", help="planner parameter"
    )
    parser.add_argument("--arms", nargs="+", choices=ARMS, default=None, help="learned arms")
    parser.add_argument("--task", default=None, help="only sessions of this task")
    parser.add_argument(
        "--allow-incomplete",
        action="store_true",
        help="also learn from demonstrations marked incomplete (messages lost; a warning each)",
    )


class LearnConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The ``[learn]`` table: defaults of ``lfd learn``'s options (the command line wins)."""

    planner: str | None = None
    arms: list[str] | None = None
    task: str | None = None
    params: dict[str, Any] = msgspec.field(default_factory=dict)


_WORDING = Wording(show=repr, phrases={dict: "a dict", list: "a list", str: "a str"})


def read_learn_config(path: Path) -> LearnConfig:
    """The ``[learn]`` table of a TOML file, checked: planner, arms, task, params.

    Raises
    ------
    ValueError
        Naming the file and the key: bad TOML, no ``[learn]`` table, an unknown key, a wrong
        type, an unknown arm.
    """
    import tomllib

    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    table = data.get("learn")
    if not isinstance(table, dict):
        raise ValueError(f"{path}: expected a [learn] table")
    keys = tables.field_names(LearnConfig)
    for key in table:
        if key not in keys:
            raise ValueError(f"{path}: learn.{key}: unknown key; expected one of {sorted(keys)}")
    conf = tables.convert(table, LearnConfig, f"{path}: learn", _WORDING)
    bad = [a for a in conf.arms or [] if a not in ARMS]
    if bad:
        raise ValueError(f"{path}: learn.arms: unknown arm(s) {bad}; expected {list(ARMS)}")
    return conf


def model_metadata(demos: list[Any], tasks: list[str]) -> dict[str, Any]:
    """What a saved model keeps of its training data, for the planner node.

    ``tasks``, ``arms``, ``sessions`` (the recordings), ``initial_conditions`` (M, K) and
    ``durations`` (M,) of the demonstrations (the node's coverage check and the 80 % timing
    rule) and ``min_demo_duration_s``.
    """
    durations = [d.duration for d in demos]
    return {
        "tasks": tasks,
        "arms": demos[0].metadata["arms"],
        "sessions": [d.metadata["source"] for d in demos],
        "initial_conditions": [d.initial_condition.tolist() for d in demos],
        "durations": durations,
        "min_demo_duration_s": min(durations),
    }


def run(args: argparse.Namespace) -> int:
    """``lfd learn``: build demonstrations, fit the planner, save the model."""
    from runtime.launch.paths import output_file_problem
    from runtime.planning import get_planner, parse_param
    from runtime.recording import RecordingError

    out = args.out if args.out.suffix == ".npz" else args.out.with_name(args.out.name + ".npz")
    problem = output_file_problem(out)
    if problem is not None:  # before the computation, not after it
        print(f"lfd learn: --out: {problem}", file=sys.stderr)
        return 2
    try:
        conf = read_learn_config(args.config) if args.config else LearnConfig()
        args.planner = args.planner or conf.planner or "dtw_lwr"
        params = {**conf.params, **dict(map(parse_param, args.param))}
        arms = args.arms or conf.arms or None
        task = args.task or conf.task
        planner = get_planner(args.planner, **params)  # bad parameters: before reading data
        demos = load_recorded_demonstrations(
            args.sessions, arms, task, allow_incomplete=args.allow_incomplete
        )
        tasks = sorted({str(d.metadata.get("task")) for d in demos})
        if len(tasks) > 1:
            raise ValueError(
                f"{args.sessions} holds demonstrations of {len(tasks)} tasks "
                f"({', '.join(tasks)}); choose one with --task"
            )
        planner.fit(demos)
    except (RecordingError, PlanningError, ValueError) as exc:
        print(f"lfd learn: {exc}", file=sys.stderr)
        return 2
    path = planner.save(args.out, metadata=model_metadata(demos, tasks))
    durations = [d.duration for d in demos]
    print(
        f"learned {args.planner} from {len(demos)} demonstration(s) of {', '.join(tasks)} "
        f"(D = {demos[0].n_dims}, {min(durations):.2f}-{max(durations):.2f} s) -> {path}"
    )
    return 0
