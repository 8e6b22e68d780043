"""Talk to a running planner node: swap its planner, show what it serves, ask for a plan.

    lfd planner [--run DIR | --connect ENDPOINT] [--prefix P] select NAME [--model M]
                [--param KEY=VALUE ...]
    lfd planner [...] status [--json]
    lfd planner [...] plan --task TASK (--initial DX,DY,DZ | --measured) [--json]

The system is found through ``--run DIR``: the output folder of a running ``lfd launch``,
whose ``endpoint.json`` gives the endpoint and the prefix, or ``--connect ENDPOINT`` (a
router, or any session listening there) with ``--prefix`` (default ``lfd``). ``select``
swaps without restarting anything: every task is refitted from the node's stored
demonstrations, or the task of ``--model`` loads that model; a swap that fails leaves the
old planner serving and prints why (exit 1).

Exit codes: 0 done, 1 the node refused (or did not answer), 2 bad options.
"""

from __future__ import annotations

import argparse
import json
import sys
import uuid
from pathlib import Path
from typing import Any

from runtime.launch.launcher import ENDPOINT_FILE


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lfd planner``."""
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--run", type=Path, default=None, help="output folder of a running launch (endpoint.json)"
    )
    where.add_argument("--connect", default=None, metavar="ENDPOINT", help="Zenoh endpoint")
    parser.add_argument("--prefix", default=None, help="key prefix (default: the run's, or lfd)")
    parser.add_argument("--timeout", type=float, default=30.0, help="reply timeout (s)")
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    sel = sub.add_parser("select", help="swap the planner being served")
    sel.add_argument("name", help="registered planner name (lfd planners)")
    sel.add_argument("--model", type=Path, default=None, help="a saved model (.npz) to load")
    sel.add_argument(
        "--param", action="append", default=[], metavar="KEY=VALUE", help="planner parameter"
    )
    status = sub.add_parser("status", help="what the planner node serves")
    status.add_argument("--json", action="store_true", help="print JSON")
    plan = sub.add_parser("plan", help="ask for one plan")
    plan.add_argument("--task", default="", help="task (default: the only one served)")
    start = plan.add_mutually_exclusive_group(required=True)
    start.add_argument("--initial", default=None, metavar="DX,DY,DZ", help="initial condition")
    start.add_argument(
        "--measured", action="store_true", help="from the slave's measured tips (eq. 12)"
    )
    plan.add_argument("--json", action="store_true", help="print the reply as JSON")


def endpoint_of(args: argparse.Namespace) -> tuple[list[str], str]:
    """The endpoints to connect to and the prefix, from ``--connect`` or the run's file.

    Raises
    ------
    ValueError
        No ``endpoint.json`` in the run folder (the launch is not running), or a bad file.
    """
    if args.connect:
        return [args.connect], args.prefix or "lfd"
    if args.run is None:
        raise ValueError("give --run DIR (the output folder of a running launch) or --connect")
    run = args.run
    path = run / ENDPOINT_FILE
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(
            f"{path}: not found; is a launch with output {run} running? (or use --connect)"
        ) from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read: {exc}") from None
    connect = info.get("connect") if isinstance(info, dict) else None
    if not isinstance(connect, list) or not connect:
        raise ValueError(f"{path}: no 'connect' endpoints in it")
    pid = info.get("pid")
    if isinstance(pid, int) and not _running(pid):
        raise ValueError(f"{path}: the launch that wrote it (pid {pid}) is no longer running")
    return [str(e) for e in connect], args.prefix or str(info.get("prefix") or "lfd")


def _running(pid: int) -> bool:
    """A process with this pid exists (on this machine)."""
    import os

    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def run(args: argparse.Namespace) -> int:
    """``lfd planner``: one query to the planner node, printed."""
    import zenoh

    from runtime.bus.keys import Keys
    from runtime.bus.query import QueryError
    from runtime.bus.zenoh_config import ZenohSection

    try:
        connect, prefix = endpoint_of(args)
        keys = Keys(prefix)
        section = ZenohSection(connect=connect)
        request = _request(args)
    except ValueError as exc:
        print(f"lfd planner: {exc}", file=sys.stderr)
        return 2
    try:
        with zenoh.open(section.to_zenoh_config()) as session:
            return _ACTIONS[args.action](session, keys, args, request)
    except QueryError as exc:
        print(f"lfd planner: {exc}", file=sys.stderr)
        return 1


def _request(args: argparse.Namespace) -> Any:
    from runtime.bus.messages import MessageError, PlannerSelect, PlanRequest
    from runtime.planning import parse_param

    rid = f"cli-{uuid.uuid4().hex[:8]}"
    try:
        if args.action == "select":
            model = str(args.model.resolve()) if args.model else None
            params = dict(map(parse_param, args.param))
            return PlannerSelect(request_id=rid, planner=args.name, params=params, model_path=model)
        if args.action == "plan":
            ic = None if args.measured else _vector(args.initial)
            return PlanRequest(
                request_id=rid, task=args.task, initial_condition=ic, from_measured=args.measured
            )
    except MessageError as exc:
        raise ValueError(str(exc)) from None
    return None


def _vector(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"--initial {text!r}: expected numbers separated by commas") from None


def _select(session: Any, keys: Any, args: argparse.Namespace, request: Any) -> int:
    from runtime.bus.messages import Ack
    from runtime.bus.query import query

    ack = query(session, keys.planner_select(), request, Ack, args.timeout)
    if not ack.ok:
        print(f"lfd planner select: refused: {ack.error}", file=sys.stderr)
        return 1
    return _status(session, keys, argparse.Namespace(json=False, timeout=args.timeout), None)


def _status(session: Any, keys: Any, args: argparse.Namespace, _request: Any) -> int:
    from runtime.bus.messages import PlannerStatus
    from runtime.bus.query import query

    st = query(session, keys.planner_status(), None, PlannerStatus, args.timeout)
    if args.json:
        print(json.dumps(_fields(st), indent=2))
        return 0
    params = ", ".join(f"{k}={v!r}" for k, v in st.params.items())
    print(f"{st.node}: serving {st.planner} ({params})")
    for i, task in enumerate(st.tasks):
        radius = st.coverage_radius[i]
        print(
            f"  {task}: {st.n_demos[i]} demos, shortest {st.min_demo_duration_s[i]:.2f} s, "
            f"coverage {'unchecked' if radius == 0 else f'{radius:.4g} m'}, from {st.sources[i]}"
        )
    print(
        f"  plans served {st.plans_served}, refused {st.plans_refused}; swaps {st.swaps}"
        f"{' (a swap is under way)' if st.selecting else ''}; last: {st.detail}"
    )
    return 0


def _plan(session: Any, keys: Any, args: argparse.Namespace, request: Any) -> int:
    from runtime.bus.messages import PlanReply
    from runtime.bus.query import query

    reply = query(session, keys.planner_plan(), request, PlanReply, args.timeout)
    if args.json:
        print(json.dumps(_fields(reply), indent=2))
    elif reply.ok:
        traj = reply.trajectory
        print(
            f"{reply.planner} planned {reply.task}: {traj.n_steps} steps over "
            f"{traj.times[-1]:.2f} s for arms {list(traj.arms)} in {reply.plan_ms:.2f} ms; "
            f"nearest demonstration {reply.nearest_distance:.4g} m away, "
            f"shortest demonstration {reply.min_demo_duration_s:.2f} s"
        )
    if not reply.ok:
        print(f"lfd planner plan: refused ({reply.code}): {reply.error}", file=sys.stderr)
        return 1
    return 0


def _fields(msg: Any) -> dict[str, Any]:
    """A message as JSON-able data: its wire map, float arrays (``bin``) as lists."""
    import msgpack
    import numpy as np

    from runtime.bus.messages import encode

    def plain(value: Any) -> Any:
        if isinstance(value, bytes):
            return np.frombuffer(value, dtype="<f8").tolist()
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        if isinstance(value, list):
            return [plain(v) for v in value]
        return value

    return plain(msgpack.unpackb(encode(msg), raw=False))


_ACTIONS = {"select": _select, "status": _status, "plan": _plan}
