"""Start the nodes of a launch file, watch them and stop them (``lfd launch CONFIG.toml``).

Validates the launch file, starts its nodes, watches them and stops them: see
:mod:`runtime.launch.launcher` for the steps and :mod:`runtime.launch.config` for the
file.

Exit codes: 0 clean stop (duration, signal, or a node finished), 1 a node failed while running
or did not stop cleanly, 2 invalid launch file, 3 a node did not come up.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from runtime.bus.zenoh_config import open_bus_warnings
from runtime.launch.launcher import EXIT_CONFIG, EXIT_OK, Launcher


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lfd launch``."""
    parser.add_argument("config", type=Path, help="launch file (TOML)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a value: NODE.PARAM=VALUE, system.prefix=x, zenoh.listen=[...], "
        "launch.on_failure=restart (VALUE is a TOML value, else a string); repeatable",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop cleanly S seconds after every node is alive (default: until Ctrl-C)",
    )
    parser.add_argument(
        "--quiet", action="store_true", help="do not echo the nodes' output (still logged)"
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="only validate the launch file and print the resolved configuration",
    )


def run(args: argparse.Namespace) -> int:
    """Validate, launch, watch and stop; returns the exit code (see the module docstring)."""
    from runtime.launch.config import ConfigError, load_config

    if args.duration is not None and not args.duration > 0:
        print(f"lfd launch: --duration must be > 0, got {args.duration}", file=sys.stderr)
        return EXIT_CONFIG
    try:
        config = load_config(args.config, args.overrides)
    except ConfigError as exc:
        n = len(exc.errors)
        print(f"lfd launch: {n} error(s) in the launch file, nothing started:", file=sys.stderr)
        for error in exc.errors:
            print(f"  {error}", file=sys.stderr)
        return EXIT_CONFIG
    if args.check:  # the launcher says the same when it starts
        for line in open_bus_warnings(config.zenoh):
            print(f"lfd launch: WARNING: {line}", file=sys.stderr)
        print(json.dumps(config.to_dict(), indent=2))
        return EXIT_OK
    launcher = Launcher(config, echo=not args.quiet)
    return launcher.run(duration_s=args.duration)


def main(argv: list[str] | None = None) -> int:
    """``python -m runtime.cli.launch``: the same as ``lfd launch``."""
    from runtime.cli.main import module_main

    return module_main(sys.modules[__name__], "lfd launch", argv)


if __name__ == "__main__":
    sys.exit(main())
