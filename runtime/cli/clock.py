"""``--clock real|sim`` for the commands that launch a system (record, demo, run, replay).

The choice becomes the launch's ``[clock]`` table (``clock.mode``, and
``clock.realtime_factor`` with ``--realtime-factor``); the command says in its first line of
output which clock runs (:func:`clock_line`).
"""

from __future__ import annotations

import argparse
import math

from runtime.control.simclock import CLOCK_MODES

__all__ = ["add_clock_arguments", "clock_line", "clock_overrides"]


def _factor(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(
            f"expected a number >= 0 (0 = as fast as possible), got {text}"
        )
    return value


def add_clock_arguments(parser: argparse.ArgumentParser, default: str) -> None:
    """``--clock`` (default ``default``) and ``--realtime-factor``."""
    parser.add_argument(
        "--clock", choices=CLOCK_MODES, default=default,
        help=f"real: every node on the wall clock; sim: simulated time in lock-step with the "
        f"slave, deterministic (default {default})",
    )  # fmt: skip
    parser.add_argument(
        "--realtime-factor", type=_factor, default=None, metavar="R",
        help="sim clock: 0 = as fast as possible (default), 1 = real time, R = R times",
    )  # fmt: skip


def clock_overrides(args: argparse.Namespace) -> list[str]:
    """The launch-file overrides of ``--clock`` and ``--realtime-factor``."""
    out = [f'clock.mode="{args.clock}"']
    if args.realtime_factor is not None:
        out.append(f"clock.realtime_factor={args.realtime_factor!r}")
    return out


def clock_line(command: str, args: argparse.Namespace) -> str:
    """The first line of a command's output: which clock runs."""
    if args.clock == "real":
        return f"lfd {command}: real clock (every node on the wall clock)"
    factor = args.realtime_factor or 0.0
    pace = "as fast as possible" if factor == 0 else f"at most {factor:g}x real time"
    return f"lfd {command}: sim clock (simulated time in lock-step with the slave, {pace})"
