"""``lfd run``: autonomous executions of a learned task, every box its own process.

``lfd run --task TASK --model MODEL [--initial DX,DY,DZ ... | --random N --seed S]`` launches
``configs/run.toml`` (recorder, slave, interpolator in trajectory mode, planner node serving
MODEL, executive) and performs one execution per initial condition (:mod:`sim.executive`).
Random initial conditions are drawn inside the coverage of the model's training initial
conditions (:func:`sim.execution.random_initial_conditions`). At the end it prints a table
(success, completion time and its ratio to the shortest demonstration, mean and maximum
deviation of the measured path from the plan, smallest distance between the instruments),
writes it as JSON (``OUT/run.json``) and a PNG of planned against measured paths
(``OUT/run.png``); each execution is recorded in ``SESSIONS/execution_NNN.mcap``.

Emergency stop, in the terminal of ``lfd run``: ``e`` or the space bar stops both arms at once
(jerk-limited) and ends the execution as aborted; ``r`` resets (the arms may move again);
Ctrl-C stops the arms first, then the nodes. From another terminal: ``lfd estop --launch
OUT/launch``. Any FaultEvent of the slave or the interpolator stops them too.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from runtime.cli.clock import add_clock_arguments, clock_line, clock_overrides
from runtime.cli.terminal import single_keys

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "run.toml"
PROGRESS = ("execution ", "placing", "limit allows", "emergency", "EMERGENCY", "fault ")
STOP_KEYS = ("e", " ")
RESET_KEYS = ("r",)
BRAKE_WAIT_S = 0.5
"""After Ctrl-C: time given to the interpolator to brake before the nodes are stopped."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lfd run``."""
    from sim.tasks import TASKS

    parser.add_argument("--task", required=True, choices=TASKS)
    parser.add_argument("--model", type=Path, required=True, help="saved model (lfd learn)")
    which = parser.add_mutually_exclusive_group()
    which.add_argument(
        "--initial", action="append", default=[], metavar="DX,DY,DZ",
        help="initial condition (left tip minus right tip, m), written --initial=DX,DY,DZ "
        "(a leading minus sign needs the '='); repeat for several",
    )  # fmt: skip
    which.add_argument("--random", type=int, default=None, metavar="N", help="N random ones")
    parser.add_argument("--seed", type=int, default=0, help="seed of --random")
    parser.add_argument("--out", type=Path, default=None, help="output folder (out/run/TASK)")
    parser.add_argument("--sessions", type=Path, default=None, help="folder of the recordings")
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="launch file")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="further launch-file overrides, as for lfd launch",
    )  # fmt: skip
    parser.add_argument(
        "--reset-after-fault", action="store_true",
        help="after a fault of the slave or the interpolator (not after an emergency stop "
        "from an operator): reset and go on with the next execution",
    )  # fmt: skip
    parser.add_argument("--verbose", action="store_true", help="echo every node's output")
    add_clock_arguments(parser, "real")


def model_facts(path: Path) -> tuple[np.ndarray | None, float | None]:
    """Training initial conditions (M, K) and the shortest demonstration (s) of a model."""
    from runtime.planning import Planner

    planner = Planner.load(path)
    ics = getattr(planner, "initial_conditions_", None)
    durations = getattr(planner, "durations_", None)
    shortest = float(np.min(durations)) if durations is not None and len(durations) else None
    return (None if ics is None else np.asarray(ics, dtype=float)), shortest


def parse_initial(texts: list[str]) -> list[list[float]]:
    """``DX,DY,DZ`` strings as lists of 3 floats (ValueError naming the bad one)."""
    out = []
    for text in texts:
        try:
            values = [float(v) for v in text.split(",")]
        except ValueError:
            raise ValueError(f"--initial {text!r}: expected three numbers DX,DY,DZ") from None
        if len(values) != 3 or not all(np.isfinite(values)):
            raise ValueError(f"--initial {text!r}: expected three finite numbers DX,DY,DZ")
        out.append(values)
    return out


def initial_conditions(args: argparse.Namespace, ics: np.ndarray | None) -> list[list[float]]:
    """The requested initial conditions: ``--initial``, ``--random`` or the nominal one."""
    from sim.execution import random_initial_conditions
    from sim.tasks import IC_NOMINAL

    if args.initial:
        return parse_initial(args.initial)
    if args.random is not None:
        if ics is None:
            raise ValueError(f"{args.model}: the model keeps no initial conditions for --random")
        return random_initial_conditions(ics, args.random, args.seed).tolist()
    return [IC_NOMINAL.tolist()]


def overrides(
    args: argparse.Namespace, ics: list[list[float]], shortest: float | None
) -> list[str]:
    """The ``--set`` overrides that turn the launch file into this run."""
    out = args.out.resolve()
    sessions = (args.sessions or out / "sessions").resolve()
    sets = [
        'planner.source="models"',
        f"planner.models={json.dumps([str(args.model.resolve())])}",
        f"planner.tasks={json.dumps([args.task])}",
        f"executive.task={args.task}",
        f"executive.initial_conditions={json.dumps(ics)}",
        f'recorder.out_dir="{sessions}"',
        f'system.output="{out / "launch"}"',
    ]
    if shortest:
        sets.append(f"executive.shortest_demo_s={shortest}")
    if getattr(args, "reset_after_fault", False):
        sets.append("executive.reset_after_fault=true")
    if getattr(args, "clock", None) is not None:
        sets += clock_overrides(args)
    return [*sets, *args.overrides]


class _Progress:
    """Echo the executive's progress lines (and every problem)."""

    def __init__(self, verbose: bool) -> None:
        self.verbose = verbose

    def __call__(self, name: str, line: str) -> bool:
        return (
            self.verbose
            or (name == "executive" and any(p in line for p in PROGRESS))
            or " WARNING " in line
            or " ERROR " in line
        )


def _send(launcher: Any, *, reset: bool, reason: str) -> None:
    from runtime.cli.estop import publish

    if launcher.session is not None:
        publish(
            launcher.session, launcher.keys.prefix, reset=reset, reason=reason, source="lfd-run"
        )
        launcher.output.info(f"{'reset' if reset else 'EMERGENCY STOP'} sent ({reason})")


def _before_stop(launcher: Any) -> None:
    """Ctrl-C (or another signal): bring the arms to rest before stopping the nodes."""
    if launcher.signals:
        _send(launcher, reset=False, reason="Ctrl-C of lfd run")
        time.sleep(BRAKE_WAIT_S)


def _keys(launcher: Any) -> contextlib.AbstractContextManager[None]:
    """Read single keys from the terminal while the launch runs: e/space stop, r resets."""

    def on_key(key: str) -> None:
        key = key.lower()
        if key in STOP_KEYS:
            _send(launcher, reset=False, reason=f"key {key!r} in lfd run")
        elif key in RESET_KEYS:
            _send(launcher, reset=True, reason="key 'r' in lfd run")

    return single_keys(on_key, "lfd-run-keys")


def launch(config: Any, line_filter: Any, quiet: bool = False) -> int:
    """Run the launch with the emergency-stop keys and Ctrl-C handling; its exit code.

    ``line_filter(node, line) -> bool`` chooses the node lines echoed; ``quiet`` keeps only
    the launcher's messages about problems (and no summary table).
    """
    from runtime.launch.launcher import Launcher

    launcher = Launcher(config, echo=True)
    launcher.output.line_filter = line_filter
    launcher.before_stop = _before_stop
    if quiet:
        launcher.output.out = lambda message: None  # type: ignore[method-assign]
        info = launcher.output.info
        launcher.output.info = lambda m: info(m) if _is_problem(m) else None  # type: ignore[method-assign]
    print(
        "emergency stop: press e or space here (r resets), Ctrl-C, or "
        f"lfd estop --launch {config.system.output}",
        flush=True,
    )
    with _keys(launcher):
        return launcher.run()


def _is_problem(message: str) -> bool:
    return any(w in message for w in ("fail", "did not", "EMERGENCY", "cannot", "error"))


def report(out: Path, executions: list[dict[str, Any]], task: str) -> list[dict[str, Any]]:
    """Print the table, write ``run.json`` and ``run.png`` into ``out``; the rows."""
    from sim.execution_report import figure, format_summary, format_table, rows, summary

    table = rows(executions, task)
    print(format_table(table))
    per_task = summary(table)
    print(format_summary(per_task))
    out.mkdir(parents=True, exist_ok=True)
    (out / "run.json").write_text(json.dumps({"executions": table, "summary": per_task}, indent=1))
    png = figure(executions, out / "run.png")
    print(f"wrote {out / 'run.json'}" + (f" and {png}" if png else ""))
    return table


def run(args: argparse.Namespace) -> int:
    """``lfd run``: validate, launch, show progress, report."""
    from runtime.launch.config import ConfigError, load_config
    from runtime.launch.launcher import EXIT_CONFIG
    from sim.execution_report import load_executions

    args.out = args.out or Path("out") / "run" / args.task
    print(clock_line("run", args), flush=True)
    try:
        ics, shortest = model_facts(args.model)
        wanted = initial_conditions(args, ics)
    except (OSError, ValueError) as exc:
        print(f"lfd run: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    try:
        config = load_config(args.config, overrides(args, wanted, shortest))
    except ConfigError as exc:
        print(f"lfd run: {len(exc.errors)} error(s), nothing started:", file=sys.stderr)
        for error in exc.errors:
            print(f"  {error}", file=sys.stderr)
        return EXIT_CONFIG
    results = config.system.output / "executions.json"
    results.unlink(missing_ok=True)
    code = launch(config, _Progress(args.verbose))
    table = report(args.out, load_executions(results), args.task)
    if code == 0 and (len(table) != len(wanted) or any(r["outcome"] != "completed" for r in table)):
        return 1
    return code
