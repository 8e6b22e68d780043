"""Publish recorded sessions again on the bus with their recorded timing.

``lfd replay SESSION... [--rate R] [--loop] [--start T] [--end T] [--keys PATTERN ...]
[--remap FROM=TO ...] [--prefix P] [--paused] [--clock log|publish]``: each SESSION is an MCAP
file or a folder of them (played in name order, one after the other). The payloads go out
exactly as recorded on their keys (or remapped ones, under ``--prefix``) at the recorded
times divided by ``--rate`` (2: twice as fast; 0: as fast as the receivers take them,
nothing dropped).
``--start``/``--end`` cut the replay (seconds from its beginning); ``--keys`` selects keys
(Zenoh key expressions, with or without the prefix: ``master/**``); ``--remap`` moves keys
(after the prefix: ``master/right=master/left``). ``--clock publish`` keeps the publishers'
stamps instead of the recorder's reception times (the timing the system really had, even
where the recorder fell behind; see :mod:`runtime.recording.timeline`).

When the replayed keys drive a slave (master poses or servo setpoints) and a slave answers
on ``{prefix}/slave/{arm}/measured_cp``, the arms first move, collision-free and within
limits below the interpolator's, to the first recorded pose; the recorded timing starts
after that (``--no-ease-in`` to leave it out).

Keyboard (when stdin is a terminal): space pause/resume, ``s`` or ``.`` one step, ``q``
stop. From the bus: a ReplayControl on ``{prefix}/replay/{name}`` (docs/protocol.md). A
progress line on stderr (a terminal) shows the playback time and the messages sent.

``--compare-planners dtw_lwr,nearest,promp``: instead of publishing, the session's measured
start goes to the planner node (run in this process) serving the other demonstrations of
the session's folder, once per planner (a live swap each), and a figure of their plans
beside the recorded path is written to ``--out``.

Exit codes: 0 done, 1 the replay failed, 2 bad input (a file that cannot be read, an
invalid option), 130 interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from runtime.cli.terminal import single_keys

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
KEYS_HELP = "space pause/resume, s or . step, q stop"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lfd replay``."""
    parser.add_argument("sessions", nargs="+", type=Path, help="MCAP files or folders of them")
    parser.add_argument("--rate", type=float, default=1.0, help="speed (0: as fast as taken)")
    parser.add_argument("--loop", action="store_true", help="start again after the end")
    parser.add_argument(
        "--timeline",
        choices=("log", "publish"),
        default=None,
        help="recorded time to keep: the recorder's reception (log, default) or the stamps",
    )
    parser.add_argument(
        "--clock",
        choices=("real", "sim", "log", "publish"),
        default="real",
        help="real: on the wall clock (default); sim: take part in the sim clock of a running "
        "system, as the client --name its [clock] clients list; log/publish: as --timeline "
        "(the old spelling)",
    )
    parser.add_argument("--start", type=float, default=None, metavar="T", help="skip to T s")
    parser.add_argument("--end", type=float, default=None, metavar="T", help="stop at T s")
    parser.add_argument(
        "--keys", nargs="+", default=[], metavar="PATTERN", help="key expressions to replay"
    )
    parser.add_argument("--remap", action="append", default=[], metavar="FROM=TO", help="move keys")
    parser.add_argument("--prefix", default=None, help="output prefix (default: the recorded)")
    parser.add_argument("--paused", action="store_true", help="start paused")
    parser.add_argument("--no-ease-in", action="store_true", help="no move to the first pose")
    parser.add_argument("--placement", default="scene", help="ease-in planner (lfd.placements)")
    parser.add_argument("--name", default="replay", help="node name (control key)")
    parser.add_argument(
        "--connect", action="append", default=[], metavar="ENDPOINT", help="Zenoh endpoint"
    )
    parser.add_argument(
        "--listen", action="append", default=[], metavar="ENDPOINT", help="Zenoh listen endpoint"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress line")
    parser.add_argument(
        "--compare-planners", default=None, metavar="A,B,...", help="plan from the session's start"
    )
    parser.add_argument("--param", action="append", default=[], metavar="PLANNER.KEY=VALUE")
    parser.add_argument("--out", type=Path, default=Path("out/replay"), help="figure folder")


def run(args: argparse.Namespace) -> int:
    """``lfd replay``: check the input, then publish (or compare planners)."""
    if args.compare_planners:
        from runtime.cli.compare import compare_planners

        return compare_planners(args)
    from runtime.bus.node import NodeContext, build_params, configure_logging
    from runtime.bus.zenoh_config import ZenohSection
    from runtime.nodes.replay import ReplayNode, ReplayParams
    from runtime.recording import RecordingError

    if args.clock == "sim":
        print(
            f"lfd replay: sim clock (taking part, as client {args.name!r}, in the lock-step of "
            "the running system)",
            flush=True,
        )
    else:
        print("lfd replay: real clock (the recorded timing on the wall clock)", flush=True)
    try:
        params = build_params(ReplayParams, _params(args), "lfd replay")
        prefix = args.prefix or _recorded_prefix(params.sessions)
        zenoh = ZenohSection(listen=args.listen or ["tcp/127.0.0.1:0"], connect=list(args.connect))
        context = NodeContext(prefix=prefix, zenoh=zenoh, clock=_clock_spec(args))
        node = ReplayNode(args.name, params, context)
        node.preloaded = node.load()
    except (RecordingError, ValueError) as exc:
        print(f"lfd replay: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not node.preloaded.messages:
        for warning in node.preloaded.warnings:
            print(f"lfd replay: {warning}", file=sys.stderr)
        print("lfd replay: nothing to replay (no message selected)", file=sys.stderr)
        return EXIT_BAD_INPUT
    configure_logging(args.name, "INFO")
    show = not args.no_progress and sys.stderr.isatty()
    with _keyboard(node), _progress(node, show):
        code = node.main()
    player = node.player if hasattr(node, "player") else None
    if player is not None:
        print(
            f"replayed {player.sent}/{len(node.preloaded.messages)} message(s) of "
            f"{len(node.preloaded.segments)} file(s) under {prefix}/ "
            f"({player.loops} loop(s), {node.ease_ins} ease-in(s))"
        )
    if node.stop_reason in ("SIGINT",):
        return 130
    return EXIT_FAILED if code else EXIT_OK


def _params(args: argparse.Namespace) -> dict[str, Any]:
    return {
        "sessions": [str(p) for p in args.sessions],
        "rate": args.rate,
        "loop": args.loop,
        "clock": _timeline(args),
        "start_s": args.start,
        "end_s": args.end,
        "keys": list(args.keys),
        "remap": list(args.remap),
        "paused": args.paused,
        "ease_in": not args.no_ease_in,
        "placement": args.placement,
    }


def _timeline(args: argparse.Namespace) -> str:
    """Which recorded time is replayed: ``--timeline``, or the old ``--clock log|publish``."""
    if args.timeline is not None:
        return args.timeline
    return args.clock if args.clock in ("log", "publish") else "log"


def _clock_spec(args: argparse.Namespace) -> Any:
    """The sim clock the replay joins (``--clock sim``): step and exchange from its Clocks."""
    from runtime.control.simclock import ClockSpec

    if args.clock != "sim":
        return None
    return ClockSpec(step_ns=0, exchange_ticks=0, realtime_factor=0.0, guard_s=5.0,
                     owner="", participants=(args.name,))  # fmt: skip


def _recorded_prefix(sessions: list[str]) -> str:
    """The prefix the first session was recorded under (``lfd`` when it does not say)."""
    from runtime.recording import read_session
    from runtime.recording.timeline import session_files

    meta = read_session(session_files(sessions)[0]).metadata
    prefix = meta.get("prefix")
    return prefix if isinstance(prefix, str) and prefix else "lfd"


@contextlib.contextmanager
def _progress(node: Any, show: bool) -> Iterator[None]:
    """A progress line on stderr, ten times a second, while the node runs."""
    if not show:
        yield
        return
    import logging

    done = threading.Event()
    clear = _ClearLine()
    handlers = [h for h in logging.getLogger().handlers if getattr(h, "_lfd_node_handler", 0)]
    for handler in handlers:
        handler.addFilter(clear)

    def draw() -> None:
        while not done.wait(0.1):
            player = getattr(node, "player", None)
            if player is not None:
                sys.stderr.write("\r" + progress_line(player.progress(time.monotonic_ns())))
                sys.stderr.flush()

    thread = threading.Thread(target=draw, name="replay-progress", daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join(timeout=1.0)
        for handler in handlers:
            handler.removeFilter(clear)
        sys.stderr.write("\n")


class _ClearLine:
    """A logging filter that clears the progress line before a record is written under it."""

    def filter(self, record: object) -> bool:
        sys.stderr.write("\r\x1b[K")
        return True


def progress_line(prog: Any, width: int = 30) -> str:
    """``[#####.....]  12.3/45.6 s  1234/5678 msgs  playing`` of a :class:`Progress`."""
    frac = prog.position_s / prog.duration_s if prog.duration_s > 0 else 1.0
    frac = min(max(frac, 0.0), 1.0)
    bar = "#" * round(frac * width)
    loops = f"  loop {prog.loops}" if prog.loops else ""
    return (
        f"[{bar:<{width}}] {prog.position_s:7.2f}/{prog.duration_s:.2f} s  "
        f"{prog.sent}/{prog.total} msgs  {prog.state:<7}{loops}  ({KEYS_HELP})"
    )


def _keyboard(node: Any) -> contextlib.AbstractContextManager[None]:
    """Single keys from a terminal on stdin become node commands (nothing without a TTY)."""

    def on_key(key: str) -> None:
        command = KEY_COMMANDS.get(key)
        if command is not None:
            node.command(command)

    return single_keys(on_key, "replay-keys")


KEY_COMMANDS = {" ": "toggle", "p": "toggle", "s": "step", ".": "step", "q": "stop"}
"""Keyboard of ``lfd replay``: key -> :class:`runtime.bus.messages.ReplayControl` command."""
