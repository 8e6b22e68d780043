"""Convert recorded sessions to a Rerun recording (.rrd), or serve them to a browser.

``lfd view SESSION... -o OUT.rrd`` reads every MCAP file (a folder stands for its ``*.mcap``
files, sorted by name), demonstrations and autonomous executions alike, and writes one
``.rrd`` with the same core as the ``rerun`` bridge node (entity paths, one timeline,
decimation, default layout: docs/rerun.md). ``--model MODEL.npz`` adds the planner's
internals (reference trajectory, time-normalised demonstrations) when the model has them.

``lfd view --web SESSION...`` then serves the recording with Rerun's web viewer on
127.0.0.1 only (Rerun's own default listens on every interface) and prints the address;
Ctrl-C stops it. ``--connect URL`` streams to a running viewer instead of (or besides)
the file.

Exit codes: 0 done, 1 a file could not be read (the readable ones are converted), 2 bad
arguments or no input.
"""

from __future__ import annotations

import argparse
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

EXIT_OK = 0
EXIT_BAD_FILE = 1
EXIT_USAGE = 2
_BATCH = 20_000  # messages between two sends


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lfd view``."""
    parser.add_argument("sessions", nargs="+", type=Path, help="MCAP files or folders of them")
    parser.add_argument("-o", "--out", type=Path, help="the .rrd file to write")
    parser.add_argument("--web", action="store_true", help="serve the recording to a browser")
    parser.add_argument("--web-port", type=int, default=9090, help="web viewer port (9090)")
    parser.add_argument("--grpc-port", type=int, default=9876, help="its gRPC port (9876)")
    parser.add_argument("--connect", help="also stream to a viewer (rerun+http://HOST:PORT/proxy)")
    parser.add_argument(
        "--max-rate-hz",
        type=float,
        default=100.0,
        help="rows per second kept per high-rate stream (0 = all; default 100)",
    )
    parser.add_argument(
        "--port",
        action="append",
        default=[],
        metavar="ARM=X,Y,Z",
        help="port of an arm (m) for its shaft, e.g. right=0.16,0,0.03 (default: from the "
        "recorded launch config, else estimated from the measured tips)",
    )
    parser.add_argument("--model", type=Path, help="a saved planner (.npz) whose internals to show")


def parse_port(text: str) -> tuple[str, tuple[float, float, float]]:
    """``"right=0.16,0,0.03"`` -> ``("right", (0.16, 0.0, 0.03))``; ValueError names the problem."""
    arm, sep, rest = text.partition("=")
    try:
        values = tuple(float(v) for v in rest.split(","))
    except ValueError:
        values = ()
    if not sep or arm not in ("right", "left") or len(values) != 3:
        raise ValueError(f"--port {text!r}: expected right=X,Y,Z or left=X,Y,Z (metres)")
    return arm, values  # type: ignore[return-value]


def ports_in(meta: Any) -> dict[str, list[float]]:
    """``right_port`` / ``left_port`` found anywhere in recorded metadata (a launch config)."""
    found: dict[str, list[float]] = {}
    stack = [meta]
    while stack:
        item = stack.pop()
        if isinstance(item, dict):
            for arm in ("right", "left"):
                value = item.get(f"{arm}_port")
                if isinstance(value, list) and len(value) == 3:
                    found.setdefault(arm, [float(v) for v in value])
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
    return found


def convert(
    files: list[Path],
    rec: Any,
    *,
    max_rate_hz: float,
    ports: dict[str, Any],
    model: Path | None = None,
) -> tuple[int, list[str]]:
    """Log every file into ``rec``; return (rows sent, errors naming the files)."""
    from runtime.nodes.rerun_core import RerunCore, planner_items
    from runtime.nodes.rerun_sink import send
    from runtime.recording import RecordingError, read_session

    sessions, errors = [], []
    for path in files:
        try:
            sessions.append(read_session(path))
        except RecordingError as exc:
            errors.append(str(exc))
    prefix = next((s.metadata.get("prefix") for s in sessions if s.metadata.get("prefix")), "lfd")
    for s in sessions:
        for arm, port in ports_in(s.metadata).items():
            ports.setdefault(arm, port)
    starts = [s.start_ns for s in sessions if s.start_ns is not None]
    core = RerunCore(prefix, max_rate_hz=max_rate_hz, ports=ports, t0_ns=min(starts, default=0))
    rows = 0
    if model is not None:
        from runtime.planning import Planner

        rows += send(rec, planner_items(Planner.load(model)))
    for s in sessions:
        core.text("/session/file", core.time_of(s.start_ns or core.t0_ns or 0), _describe(s))
        try:
            for i, m in enumerate(s.decoded()):
                core.add(m.key, m.message)
                if i % _BATCH == _BATCH - 1:
                    rows += send(rec, core.take())
        except RecordingError as exc:
            errors.append(str(exc))
        rows += send(rec, core.take())
    return rows, errors


def _describe(session: Any) -> str:
    meta = session.metadata
    parts = [session.path.name, f"task {meta.get('task') or '-'}"]
    if meta.get("demo_index") is not None:
        parts.append(f"demo {meta['demo_index']}")
    parts.append(f"outcome {session.outcome or '-'}")
    if session.recovered:
        parts.append("recovered")
    return ", ".join(parts)


def run(args: argparse.Namespace) -> int:
    """Convert (and serve) the sessions named on the command line."""
    from runtime.cli.inspect import collect_files

    try:
        ports = dict(parse_port(p) for p in args.port)
    except ValueError as exc:
        print(f"lfd view: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.out is None and not args.web and args.connect is None:
        print("lfd view: give -o OUT.rrd, --web or --connect", file=sys.stderr)
        return EXIT_USAGE
    files, problems = collect_files(list(args.sessions))
    for problem in problems:
        print(f"lfd view: {problem}", file=sys.stderr)
    if problems or not files:
        return EXIT_USAGE
    with tempfile.TemporaryDirectory(prefix="lfd-view-") as tmp:
        out = args.out if args.out is not None else Path(tmp) / "view.rrd"
        code = _write(files, out, args, ports)
        if args.web and code != EXIT_USAGE:
            _serve(out, args.web_port, args.grpc_port)
    return code


def _write(files: list[Path], out: Path, args: argparse.Namespace, ports: dict) -> int:
    from runtime.nodes.rerun_sink import open_stream

    save = out if (args.out is not None or args.web) else None
    rec = open_stream("lfd-view", path=save, connect=args.connect)
    try:
        rows, errors = convert(
            files, rec, max_rate_hz=args.max_rate_hz, ports=ports, model=args.model
        )
    finally:
        rec.flush()
        rec.disconnect()
    for error in errors:
        print(f"lfd view: {error}", file=sys.stderr)
    where = ", ".join(str(x) for x in (save, args.connect) if x is not None)
    print(f"lfd view: {len(files) - len(errors)} session(s), {rows} rows -> {where}")
    return EXIT_BAD_FILE if errors else EXIT_OK


def _serve(rrd: Path, web_port: int, grpc_port: int) -> None:
    from runtime.nodes.rerun_sink import serve_web, web_url

    def stop(_signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)  # so that the viewer process is stopped too
    proc = serve_web(rrd, web_port=web_port, grpc_port=grpc_port, log=sys.stderr)
    print(f"lfd view: serving on {web_url(web_port, grpc_port)} (Ctrl-C stops)", flush=True)
    try:
        while proc.poll() is None:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except Exception:
                proc.kill()
                proc.wait(timeout=5)
