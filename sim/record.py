"""Record demonstrations by teleoperation: master emulator, interpolator, slave and recorder.

``lfd record --task TASK --demos 9 --out DIR`` launches the nodes of ``configs/record.toml``
(or ``--config FILE``) through the launcher and leaves one MCAP file per demonstration in
``DIR``, each from its own initial condition, with a progress line per demonstration. The
launch ends by itself when the master has played every demonstration.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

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
    parser.add_argument("--verbose", action="store_true", help="echo every node's output")


def overrides(args: argparse.Namespace) -> list[str]:
    """The ``--set`` overrides that turn the launch file into this recording."""
    out = args.out.resolve()
    return [
        f"master.task={args.task}",
        f"master.n_demos={args.demos}",
        f"master.seed={args.seed}",
        f"master.speed={args.speed}",
        f'recorder.out_dir="{out}"',
        f'system.output="{out / "launch"}"',
        *args.overrides,
    ]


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
    """``lfd record``: validate, launch, show progress, summarise the recordings."""
    from runtime.launch.config import ConfigError, load_config
    from runtime.launch.launcher import EXIT_CONFIG, Launcher
    from runtime.recording import list_sessions

    if args.demos < 1:
        print("lfd record: --demos must be at least 1", file=sys.stderr)
        return EXIT_CONFIG
    try:
        config = load_config(args.config, overrides(args))
    except ConfigError as exc:
        print(f"lfd record: {len(exc.errors)} error(s), nothing started:", file=sys.stderr)
        for error in exc.errors:
            print(f"  {error}", file=sys.stderr)
        return EXIT_CONFIG
    launcher = Launcher(config, echo=True)
    launcher.output.line_filter = _Progress(args.verbose)
    code = launcher.run()
    sessions = list_sessions(args.out, on_error="skip") if args.out.is_dir() else []
    done = [s for s in sessions if s.outcome == "completed"]
    print(f"{len(done)}/{args.demos} demonstration(s) of {args.task} recorded in {args.out}")
    for s in sessions:
        ic = s.metadata.get("initial_condition") or []
        print(
            f"  {Path(s.path).name}: {s.duration_s:6.2f} s, {s.message_count} messages, "
            f"ic {[round(v, 4) for v in ic]}, {s.outcome}"
        )
    if code == 0 and len(done) != args.demos:
        return 1
    return code
