"""Record demonstrations by teleoperation: master emulator, interpolator, slave and recorder.

``lfd record --task TASK --demos 9 --out DIR`` launches the nodes of ``configs/record.toml``
(or ``--config FILE``) through the launcher and leaves one MCAP file per demonstration in
``DIR``, each from its own initial condition, with a progress line per demonstration. The
launch ends by itself when the master has played every demonstration.

A demonstration whose file did not end ``completed`` (the recorder marked it ``incomplete``:
messages lost on a learned stream, or the recorder stalled; or aborted after a slave fault
the master could not retry) is said with what it misses and recorded again in a new launch
that plays only those demonstrations (``master.only``), up to ``--retries`` rounds (default
2); the new file is ``demo_NNN-1.mcap`` beside the old one, which stays (``lfd learn`` skips
it). Exit code 1 if some demonstration is still missing at the end.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from runtime.cli.clock import add_clock_arguments, clock_line, clock_overrides

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "record.toml"
PROGRESS = re.compile(r"demo \d+/\d+ (started|done|aborted)|session: |placement|FAULT|ERROR")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lfd record``."""
    from sim.tasks import TASKS

    parser.add_argument("--task", required=True, choices=TASKS)
    parser.add_argument("--demos", type=int, default=9, help="number of demonstrations")
    parser.add_argument("--out", type=Path, required=True, help="folder of the recordings")
    parser.add_argument("--seed", type=int, default=0, help="seed of the emulated surgeon")
    parser.add_argument(
        "--speed", type=float, default=1.0, help="script time per wall time (tests: > 1)"
    )
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="launch file")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="further launch-file overrides, as for lfd launch",
    )  # fmt: skip
    parser.add_argument(
        "--retries", type=int, default=2,
        help="rounds recording again the demonstrations not recorded completely (default 2)",
    )  # fmt: skip
    parser.add_argument("--verbose", action="store_true", help="echo every node's output")
    add_clock_arguments(parser, "sim")


def overrides(args: argparse.Namespace, only: list[int] | None = None) -> list[str]:
    """The ``--set`` overrides that turn the launch file into this recording (values written
    as TOML, so that any folder name stays one string); ``only``: the demonstrations to play
    (``master.only``). The user's ``--set`` come last and win."""
    from runtime.launch.config import format_override

    out = args.out.resolve()
    return [
        format_override("master.task", args.task),
        format_override("master.n_demos", args.demos),
        format_override("master.seed", args.seed),
        format_override("master.speed", args.speed),
        format_override("recorder.out_dir", out),
        format_override("system.output", out / "launch"),
        *([] if only is None else [format_override("master.only", only)]),
        *clock_overrides(args),
        *args.overrides,
    ]


def missing_demos(sessions: list[Any], task: str, n_demos: int) -> list[int]:
    """Indexes in ``range(n_demos)`` without a ``completed`` recording of ``task``."""
    done = {
        s.metadata.get("demo_index")
        for s in sessions
        if s.outcome == "completed"
        and s.metadata.get("mode", "demo") == "demo"
        and s.metadata.get("task") == task
    }
    return [i for i in range(n_demos) if i not in done]


def _why(session: Any) -> str:
    missing = session.end_metadata.get("missing") or []
    detail = "; ".join(map(str, missing)) or str(session.end_metadata.get("detail") or "")
    return f"{session.outcome}" + (f" ({detail})" if detail else "")


class _Progress:
    """Echo only the lines that tell the recording's progress (and every problem)."""

    def __init__(self, verbose: bool) -> None:
        self.verbose = verbose

    def __call__(self, name: str, line: str) -> bool:
        return (
            self.verbose
            or (name == "master" and bool(PROGRESS.search(line)))
            or (" WARNING " in line or " ERROR " in line)
        )


def run(args: argparse.Namespace) -> int:
    """``lfd record``: validate, launch, show progress, record the incomplete demonstrations
    again (``--retries`` rounds), summarise the recordings."""
    from runtime.launch.launcher import EXIT_CONFIG

    if args.demos < 1 or args.retries < 0:
        print("lfd record: --demos must be at least 1 and --retries at least 0", file=sys.stderr)
        return EXIT_CONFIG
    print(clock_line("record", args), flush=True)
    problem = folder_problem(args.out, args.task)
    if problem:
        print(f"lfd record: {problem}; nothing started", file=sys.stderr)
        return EXIT_CONFIG
    code, todo = record_until_complete(args, lambda only: _launch(args, only))
    if code == EXIT_CONFIG:
        return code
    return _summary(args, code, todo)


def record_until_complete(
    args: argparse.Namespace,
    launch_once: Callable[[list[int] | None], int],
    say: Callable[[str], None] = print,
) -> tuple[int, list[int]]:
    """Launch (``launch_once(only)``, ``only=None`` the first time) until every one of
    ``args.demos`` demonstrations of ``args.task`` has a completed recording in ``args.out``,
    or ``args.retries`` more rounds were played, or a launch failed.

    Returns
    -------
    code : int
        Exit code of the last launch.
    todo : list of int
        The demonstrations (0-based) still without a completed recording.
    """
    todo: list[int] = list(range(args.demos))
    code = 0
    for round_ in range(args.retries + 1):
        code = launch_once(None if round_ == 0 else todo)
        todo = missing_demos(_sessions(args.out), args.task, args.demos)
        if code != 0 or not todo or round_ == args.retries:
            break
        latest = {s.metadata.get("demo_index"): s for s in _sessions(args.out)}
        for i in todo:
            why = _why(latest[i]) if i in latest else "no recording"
            say(f"demo {i + 1}/{args.demos} not recorded completely: {why}")
        say(f"recording {len(todo)} demonstration(s) again: {[i + 1 for i in todo]}")
    return code, todo


def folder_problem(folder: Path, task: str) -> str:
    """Why ``folder`` cannot take recordings of ``task`` ("" if it can): it belongs to another
    task (its ``lfd-recordings.json``, or the sessions already in it), or another recorder
    holds it."""
    from runtime.bus.folder_lock import RECORDER_LOCK, FolderBusy, FolderLock
    from runtime.recording import RecordingError, folder_task

    if folder.exists() and not folder.is_dir():
        return f"--out {folder}: not a folder"
    try:
        owner = folder_task(folder)
    except RecordingError as exc:
        return str(exc)
    if owner is None:  # recorded before folders named their task
        tasks = sorted({str(s.metadata.get("task")) for s in _sessions(folder)} - {"", "None"})
        owner = ", ".join(t for t in tasks if t != task) or None
    if owner is not None and owner != task:
        return f"{folder} holds recordings of task(s) {owner}; record {task} in another folder"
    if not folder.is_dir():
        return ""
    try:
        FolderLock(folder, RECORDER_LOCK, "lfd record check").release()
    except FolderBusy as exc:
        return f"--out refused: {exc}"
    except OSError as exc:
        return f"--out {folder}: cannot write: {exc.strerror or exc}"
    return ""


def _sessions(folder: Path) -> list[Any]:
    from runtime.recording import list_sessions

    return list_sessions(folder, on_error="skip") if folder.is_dir() else []


def _launch(args: argparse.Namespace, only: list[int] | None) -> int:
    """One launch of the recording system (only the demonstrations ``only`` if given)."""
    from runtime.launch.config import ConfigError, load_config
    from runtime.launch.launcher import EXIT_CONFIG, Launcher

    try:
        config = load_config(args.config, overrides(args, only))
    except ConfigError as exc:
        print(f"lfd record: {len(exc.errors)} error(s), nothing started:", file=sys.stderr)
        for error in exc.errors:
            print(f"  {error}", file=sys.stderr)
        return EXIT_CONFIG
    launcher = Launcher(config, echo=True)
    launcher.output.line_filter = _Progress(args.verbose)
    return launcher.run()


def _summary(args: argparse.Namespace, code: int, todo: list[int]) -> int:
    sessions = _sessions(args.out)
    n_done = args.demos - len(todo)
    print(f"{n_done}/{args.demos} demonstration(s) of {args.task} recorded in {args.out}")
    for s in sessions:
        ic = s.metadata.get("initial_condition") or []
        print(
            f"  {Path(s.path).name}: {s.duration_s:6.2f} s, {s.message_count} messages, "
            f"ic {[round(v, 4) for v in ic]}, {_why(s)}"
        )
    if code == 0 and todo:
        return 1
    return code
