"""The ``lfd`` command: subcommands are found through the entry-point group ``lfd.commands``.

Each entry point names a module that provides
``add_arguments(parser: argparse.ArgumentParser) -> None`` and
``run(args: argparse.Namespace) -> int`` (the exit code); its docstring's first line is the
help text. Modules are imported when the parser is built, so they keep heavy imports inside
``run``. This keeps ``runtime`` free of imports from ``sim`` and ``plugins``.
"""

from __future__ import annotations

import argparse
import os
import sys
from importlib.metadata import entry_points

COMMAND_GROUP = "lfd.commands"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``lfd`` with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="lfd", description="Learning surgical tasks from demonstration (DTW + LWR)."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for ep in sorted(entry_points(group=COMMAND_GROUP), key=lambda e: e.name):
        try:
            module = ep.load()
        except Exception as exc:  # a broken plugin must not take the whole CLI down
            print(f"lfd: skipping command {ep.name!r} ({ep.value}): {exc}", file=sys.stderr)
            continue
        help_text = (module.__doc__ or "").strip().splitlines()[0] if module.__doc__ else ""
        sp = sub.add_parser(
            ep.name,
            help=help_text,
            description=module.__doc__,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        try:
            module.add_arguments(sp)
        except Exception as exc:  # same: one broken command leaves the others usable
            print(f"lfd: command {ep.name!r} has broken options: {exc}", file=sys.stderr)
        sp.set_defaults(_run=module.run)
    return parser


def module_main(module: object, prog: str, argv: list[str] | None = None) -> int:
    """Run one subcommand module on its own (``python -m runtime.cli.launch`` and the like)."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description=module.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    module.add_arguments(parser)  # type: ignore[attr-defined]
    return int(module.run(parser.parse_args(argv)) or 0)  # type: ignore[attr-defined]


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``lfd`` console script."""
    args = build_parser().parse_args(argv)
    try:
        code = int(args._run(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler
        return code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # ``lfd eval | head``: the reader has gone, end quietly
        return _quiet_broken_pipe()


def _quiet_broken_pipe() -> int:
    """Point stdout at /dev/null (the interpreter's final flush would raise again) and return
    the exit code of a process killed by SIGPIPE, as other command-line tools do."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
    return 128 + 13


if __name__ == "__main__":
    sys.exit(main())
