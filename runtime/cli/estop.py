"""``lfd estop``: emergency stop of a running system (or, with ``--reset``, its release).

Publishes an :class:`~runtime.bus.messages.EmergencyStop` on ``{prefix}/safety/estop``: the
interpolator brakes both arms to rest at once (jerk-limited) and holds them, the executive
ends its execution as aborted; nothing moves until a reset. ``lfd estop --reset`` publishes
the ``reset`` SessionEvent that releases the interpolator and the slave.

Where to connect: ``--launch DIR`` reads ``DIR/endpoint.json``, which the launcher writes
while it runs (``lfd run`` prints its folder), or ``--connect ENDPOINT`` (e.g. a router's
``tcp/127.0.0.1:7447``). The session is a loopback peer with multicast scouting off
(:mod:`runtime.bus.zenoh_config`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

EXIT_USAGE = 2
SETTLE_S = 0.3
"""Time given to Zenoh to find the system's peers before publishing, and to deliver after."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lfd estop``."""
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--launch", type=Path, help="output folder of the running launch")
    where.add_argument("--connect", help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--prefix", default=None, help="key prefix (default: the launch's, lfd)")
    parser.add_argument("--reason", default="lfd estop", help="why (recorded)")
    parser.add_argument("--reset", action="store_true", help="release instead of stopping")


def endpoint(args: argparse.Namespace) -> tuple[str, str]:
    """(endpoint, prefix) from ``--connect`` or the launch's ``endpoint.json``.

    Raises
    ------
    ValueError
        The file is missing (the launch is not running) or names no endpoint.
    """
    if args.connect:
        return args.connect, args.prefix or "lfd"
    path = args.launch / "endpoint.json"
    try:
        data = json.loads(path.read_text())
    except OSError:
        raise ValueError(f"{path}: not found (is the launch running?)") from None
    except ValueError as exc:
        raise ValueError(f"{path}: not JSON: {exc}") from None
    connect = data.get("connect") or ([data["rendezvous"]] if data.get("rendezvous") else [])
    if not connect:
        raise ValueError(f"{path}: no endpoint to connect to (use --connect ENDPOINT)")
    return str(connect[0]), args.prefix or str(data.get("prefix") or "lfd")


def publish(session: object, prefix: str, *, reset: bool, reason: str, source: str) -> None:
    """Put the EmergencyStop (or the reset SessionEvent) with ``session`` (a zenoh.Session)."""
    import zenoh

    from runtime.bus.keys import Keys
    from runtime.bus.messages import EmergencyStop, Message, SessionEvent, encode

    keys = Keys(prefix)
    msg: Message
    if reset:
        key, msg = keys.session_event(), SessionEvent(event="reset", detail=f"{source}: {reason}")
    else:
        key, msg = keys.estop(), EmergencyStop(source=source, reason=reason)
    session.put(  # type: ignore[attr-defined]
        key,
        encode(msg.stamped(0)),
        congestion_control=zenoh.CongestionControl.BLOCK,
        priority=zenoh.Priority.REAL_TIME,
    )


def run(args: argparse.Namespace) -> int:
    """``lfd estop``: connect, publish, wait for delivery."""
    import zenoh

    from runtime.bus.zenoh_config import ZenohSection

    try:
        where, prefix = endpoint(args)
    except ValueError as exc:
        print(f"lfd estop: {exc}", file=sys.stderr)
        return EXIT_USAGE
    conf = ZenohSection(mode="peer", connect=[where]).to_zenoh_config()
    with zenoh.open(conf) as session:
        time.sleep(SETTLE_S)
        publish(session, prefix, reset=args.reset, reason=args.reason, source="lfd-estop")
        time.sleep(SETTLE_S)
    print(f"lfd estop: {'reset' if args.reset else 'emergency stop'} sent to {where} ({prefix})")
    return 0
