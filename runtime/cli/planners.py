"""``lfd planners``: list the registered planners with their parameters."""

from __future__ import annotations

import argparse
import json

from runtime.planning import broken_planners, describe_planners


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lfd planners``."""
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")


def run(args: argparse.Namespace) -> int:
    """Print every planner of the entry-point group ``lfd.planners``."""
    rows = describe_planners()
    broken = broken_planners()
    if args.json:
        print(json.dumps({"planners": rows, "broken": broken}, indent=2, default=repr))
        return 0
    for row in rows:
        print(f"{row['name']}  ({row['class']})")
        if row["summary"]:
            print(f"    {row['summary']}")
        for key, default in row["params"].items():
            print(f"    {key} = {default!r}")
    for name, error in broken.items():
        print(f"{name}  (failed to load: {error})")
    return 0
