"""Run a Zenoh router until Ctrl-C (``lfd router``), for nodes spread over several machines.

The router is a Zenoh session opened in ``router`` mode by the ``eclipse-zenoh`` Python
package itself (no ``zenohd`` to install). Nodes reach it with ``mode = "client"`` (or
``"peer"``) and ``connect = ["tcp/<router-host>:7447"]`` in their launch file's ``[zenoh]``
section; see docs/networking.md.

By default it listens on ``tcp/127.0.0.1:7447`` only, with multicast scouting off: to serve
other machines, name the interface explicitly and allow it (``--listen tls/192.168.1.10:7447
--allow-remote``, or ``allow_remote = true`` in the ``[zenoh]`` section of ``--config``);
without TLS it warns that the bus is open (see docs/security.md).

``--config FILE`` takes either a launch file (``.toml``: its ``[zenoh]`` section supplies
``connect``, scouting and ``[zenoh.extra]``, e.g. TLS certificates or user/password
authentication; its ``listen`` is used when given and no ``--listen`` is) or a Zenoh
configuration file (``.json5``/``.json``, used as is apart from ``mode`` and ``--listen``).

It prints one line when it is ready (``lfd router: <zid> listening on ...``) and one line
when a session connects or disconnects. Exit codes: 0 after Ctrl-C/SIGTERM or ``--duration``,
2 for a bad option or configuration, 1 if the router could not be opened.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
import tomllib
from pathlib import Path
from typing import Any

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lfd router``."""
    parser.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"endpoint to listen on, repeatable (default: {DEFAULT_LISTEN})",
    )
    parser.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="another router to connect to, repeatable",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="a launch file (.toml, its [zenoh] section) or a Zenoh config file (.json5)",
    )
    parser.add_argument(
        "--duration", type=float, default=None, metavar="S", help="stop after S seconds"
    )
    parser.add_argument(
        "--quiet", action="store_true", help="do not print sessions connecting or leaving"
    )
    parser.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow listening beyond loopback, like [zenoh] allow_remote = true (use TLS: "
        "docs/security.md)",
    )


def router_config(
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    config_file: Path | None = None,
    allow_remote: bool = False,
) -> tuple[Any, list[str]]:
    """The :class:`zenoh.Config` of the router and the endpoints it listens on.

    Raises
    ------
    ValueError
        For a bad endpoint, an unreadable or invalid configuration file.
    """
    import zenoh

    from runtime.bus.zenoh_config import ZenohSection, check_endpoint

    for i, endpoint in enumerate(listen or []):
        check_endpoint(endpoint, f"--listen[{i}]")
    for i, endpoint in enumerate(connect or []):
        check_endpoint(endpoint, f"--connect[{i}]")
    if config_file is not None and config_file.suffix in (".json5", ".json"):
        try:
            conf = zenoh.Config.from_file(str(config_file))
        except (zenoh.ZError, OSError) as exc:
            raise ValueError(f"{config_file}: not a usable Zenoh configuration: {exc}") from None
        endpoints = list(listen or json.loads(conf.get_json("listen/endpoints") or "[]"))
        if not endpoints:
            endpoints = [DEFAULT_LISTEN]
        conf.insert_json5("mode", json.dumps("router"))
        conf.insert_json5("listen/endpoints", json.dumps(endpoints))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
        return conf, endpoints
    table: dict[str, Any] = {}
    if config_file is not None:
        try:
            table = tomllib.loads(config_file.read_text(encoding="utf-8")).get("zenoh", {})
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"{config_file}: {exc}") from None
    section = ZenohSection.from_dict(table, f"{config_file}: zenoh" if config_file else "zenoh")
    endpoints = list(listen or (section.listen if "listen" in table else [DEFAULT_LISTEN]))
    section = ZenohSection(
        mode="router",
        listen=endpoints,
        connect=list(connect or section.connect),
        multicast_scouting=section.multicast_scouting,
        gossip_scouting=section.gossip_scouting,
        extra=section.extra,
        allow_remote=allow_remote or section.allow_remote,
    )
    return section.to_zenoh_config(), endpoints


def run(args: argparse.Namespace) -> int:
    """Open the router, report sessions coming and going, close it on a signal."""
    import zenoh

    try:
        conf, endpoints = router_config(
            args.listen, args.connect, args.config, getattr(args, "allow_remote", False)
        )
    except ValueError as exc:
        print(f"lfd router: {exc}", file=sys.stderr)
        return 2
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        print(
            f"lfd router: cannot open the router on {', '.join(endpoints)}: {exc}", file=sys.stderr
        )
        return 1
    stop = threading.Event()
    previous = {
        sig: signal.signal(sig, lambda *_: stop.set())
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    }
    for line in _open_warnings(endpoints, conf):
        print(f"lfd router: WARNING: {line}", file=sys.stderr, flush=True)
    print(f"lfd router: {session.info.zid()} listening on {', '.join(endpoints)}", flush=True)
    end = None if args.duration is None else time.monotonic() + args.duration
    known: dict[str, str] = {}
    try:
        while not stop.wait(0.2):
            if not args.quiet:
                known = _report_transports(session, known)
            if end is not None and time.monotonic() >= end:
                break
    finally:
        session.close()
        for sig, old in previous.items():
            signal.signal(sig, old)
    print("lfd router: closed", flush=True)
    return 0


def _open_warnings(endpoints: list[str], conf: Any) -> list[str]:
    """What the router opens to the network (see :func:`open_bus_warnings`)."""
    from runtime.bus.zenoh_config import ZenohSection, open_bus_warnings

    multicast = json.loads(conf.get_json("scouting/multicast/enabled") or "false")
    section = ZenohSection(listen=endpoints, multicast_scouting=bool(multicast), allow_remote=True)
    return open_bus_warnings(section)


def _report_transports(session: Any, known: dict[str, str]) -> dict[str, str]:
    """Print the sessions that connected or left since the last call."""
    try:
        now = {
            str(t.zid): str(t.whatami).rsplit(".", 1)[-1].lower() for t in session.info.transports()
        }
    except Exception:  # the session is closing
        return known
    for zid in now.keys() - known.keys():
        print(f"lfd router: {now[zid]} {zid} connected", flush=True)
    for zid in known.keys() - now.keys():
        print(f"lfd router: {known[zid]} {zid} left", flush=True)
    return now


def main(argv: list[str] | None = None) -> int:
    """``python -m runtime.cli.router``: the same as ``lfd router``."""
    from runtime.cli.main import module_main

    return module_main(sys.modules[__name__], "lfd router", argv)


if __name__ == "__main__":
    sys.exit(main())
