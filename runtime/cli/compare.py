"""``lfd replay SESSION --compare-planners A,B,...``: same input, different planners.

The measured start of each replayed session (its demonstration's initial condition: the
slave's measured left tip minus right tip, eq. 12, as ``lfd learn`` builds it) goes to the
planner node (:mod:`runtime.nodes.planner`, run in this process on a loopback port of its
own, ``source = "sessions"``) serving the *other* completed demonstrations of the session's
folder (the session itself is held out): for each planner a PlannerSelect on
``{prefix}/planner/select`` swaps it in, a PlanRequest on ``{prefix}/planner/plan`` asks
for the plan. The plans are drawn beside the recorded measured path (PNG: x, y, z against
normalised time and a 3-D view) and scored against it (mean and RMS error after time
normalisation; the plan time the node reports).

Writes ``OUT/compare_<session>.png`` and ``OUT/compare.json``; prints one table row per
session and planner.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["compare_planners", "draw_comparison"]

AXES = ("x", "y", "z")


def compare_planners(args: argparse.Namespace) -> int:
    """Run the comparison of ``lfd replay --compare-planners`` (exit code)."""
    from runtime.planning import PlanningError, available_planners, parse_planner_params
    from runtime.recording import RecordingError
    from runtime.recording.timeline import session_files

    names = [n.strip() for n in str(args.compare_planners).split(",") if n.strip()]
    unknown = [n for n in names if n not in available_planners()]
    try:
        if not names or unknown:
            known = ", ".join(sorted(available_planners()))
            raise ValueError(f"--compare-planners: unknown planner(s) {unknown}; known: {known}")
        params = parse_planner_params(list(args.param), names)
        files = session_files(args.sessions)
        rows = []
        for path in files:
            rows.append(_compare_one(path, names, params, args.out))
    except (RecordingError, PlanningError, ValueError) as exc:
        print(f"lfd replay: {exc}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    report = args.out / "compare.json"
    report.write_text(json.dumps(rows, indent=2), encoding="utf-8")
    print(f"{'session':<24} {'planner':<10} {'mean mm':>8} {'rms mm':>8} {'plan ms':>8}")
    for row in rows:
        for r in row["planners"]:
            mean = "failed" if r["error"] else f"{r['mean_error'] * 1e3:8.3f}"
            if r["error"]:
                print(f"  {r['planner']}: {r['error']}", file=sys.stderr)
            rms = "" if r["error"] else f"{r['rms_error'] * 1e3:8.3f}"
            ms = "" if r["error"] else f"{r['plan_ms']:8.3f}"
            print(f"{Path(row['session']).name:<24} {r['planner']:<10} {mean:>8} {rms:>8} {ms:>8}")
        print(f"  figure: {row['figure']}")
    print(f"  report: {report}")
    return 0


def _compare_one(
    path: Path, names: list[str], params: dict[str, dict[str, Any]], out: Path
) -> dict[str, Any]:
    """Hold ``path`` out of its folder's demonstrations, plan from its start with each planner."""
    import tempfile

    from runtime.planning import PlanningError
    from runtime.planning.metrics import mean_error, rms_error, time_normalise
    from runtime.recording.demonstrations import load_recorded_demonstrations

    demos = load_recorded_demonstrations(path.parent)
    source = str(path)
    held = [i for i, d in enumerate(demos) if d.metadata["source"] == source]
    if not held:
        raise PlanningError(f"{path}: not a completed demonstration recording")
    train = [d for i, d in enumerate(demos) if i != held[0]]
    if not train:
        raise PlanningError(
            f"{path}: the folder has no other completed demonstration to fit the planners on"
        )
    query = demos[held[0]]
    task = str(query.metadata.get("task") or "")
    with tempfile.TemporaryDirectory(prefix="lfd-compare-") as tmp:
        for d in train:  # the planner node reads a folder: the others, linked
            Path(tmp, Path(d.metadata["source"]).name).symlink_to(d.metadata["source"])
        replies = plan_through_node(Path(tmp), task, query.initial_condition, names, params)
    results, plans = [], {}
    for name in names:
        reply = replies[name]
        row: dict[str, Any] = {"planner": name, "error": reply if isinstance(reply, str) else ""}
        if not isinstance(reply, str):
            states = np.asarray(reply.trajectory.states)[:, : query.n_dims]
            demo = time_normalise(query.t, query.states, len(states))
            row.update(
                mean_error=mean_error(states, demo),
                rms_error=rms_error(states, demo),
                plan_ms=reply.plan_ms,
                n_demos=reply.n_demos,
            )
            plans[name] = states
        results.append(row)
    out.mkdir(parents=True, exist_ok=True)
    figure = draw_comparison(out / f"compare_{path.stem}.png", query, plans, path.name)
    return {
        "session": source,
        "task": task,
        "initial_condition": query.initial_condition.tolist(),
        "n_train": len(train),
        "planners": results,
        "figure": str(figure),
        "via": "planner node",
    }


def plan_through_node(
    folder: Path,
    task: str,
    initial_condition: np.ndarray,
    names: list[str],
    params: dict[str, dict[str, Any]],
    timeout_s: float = 120.0,
) -> dict[str, Any]:
    """Plans of each planner of ``names`` from the planner node serving ``folder``.

    Returns ``name -> PlanReply`` (ok) or ``name -> str`` (why there is no plan).
    """
    import socket
    import threading
    import uuid

    import zenoh

    from runtime.bus.keys import Keys
    from runtime.bus.messages import Ack, PlannerSelect, PlanReply, PlanRequest
    from runtime.bus.node import NodeContext
    from runtime.bus.query import QueryError, query
    from runtime.bus.zenoh_config import ZenohSection
    from runtime.nodes.planner import PlannerNode

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    keys = Keys(f"compare_{uuid.uuid4().hex[:8]}")
    node_params = {
        "planner": names[0], "params": params[names[0]], "source": "sessions",
        "sessions": [str(folder)], "tasks": [task] if task else [],
        "coverage_radius": 1.0,  # a comparison plans from any start: no coverage refusal
    }  # fmt: skip
    node = PlannerNode(
        "planner",
        node_params,
        NodeContext(prefix=keys.prefix, zenoh=ZenohSection(listen=[endpoint])),
    )
    thread = threading.Thread(target=node.main, name="compare-planner-node", daemon=True)
    thread.start()
    out: dict[str, Any] = {}
    try:
        with zenoh.open(ZenohSection(connect=[endpoint]).to_zenoh_config()) as session:
            _wait_alive(session, keys.alive("planner"), thread, timeout_s)
            for i, name in enumerate(names):
                try:
                    if i:
                        select = PlannerSelect(request_id=name, planner=name, params=params[name])
                        ack = query(session, keys.planner_select(), select, Ack, timeout_s)
                        if not ack.ok:
                            out[name] = f"select refused: {ack.error}"
                            continue
                    request = PlanRequest(
                        request_id=name,
                        initial_condition=tuple(float(x) for x in initial_condition),
                        task=task,
                        planner=name,
                    )
                    reply = query(session, keys.planner_plan(), request, PlanReply, timeout_s)
                    out[name] = reply if reply.ok else f"refused ({reply.code}): {reply.error}"
                except QueryError as exc:
                    out[name] = str(exc)
    finally:
        node.request_stop("comparison done")
        thread.join(timeout=10.0)
    return out


def _wait_alive(session: Any, token: str, thread: Any, timeout_s: float) -> None:
    """Until the planner node's liveliness token exists (it is then fitted and serving)."""
    import time

    from runtime.planning import PlanningError

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not thread.is_alive():
            raise PlanningError("the planner node stopped before serving (see its log above)")
        if list(session.liveliness().get(token, timeout=0.5)):
            return
        time.sleep(0.05)
    raise PlanningError(f"the planner node was not serving after {timeout_s:.0f} s")


def draw_comparison(path: Path, recorded: Any, plans: dict[str, np.ndarray], title: str) -> Path:
    """PNG of ``plans`` (name -> states (N, D)) beside the recorded demonstration.

    Columns: x, y, z of the right tip (mm) against normalised time, then a 3-D view.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from runtime.planning.metrics import time_normalise

    n = max((p.shape[0] for p in plans.values()), default=200)
    demo = time_normalise(recorded.t, recorded.states, n) * 1e3
    u = np.linspace(0.0, 1.0, n)
    fig = plt.figure(figsize=(16, 4.2))
    for k, axis in enumerate(AXES):
        ax = fig.add_subplot(1, 4, k + 1)
        ax.plot(u, demo[:, k], color="black", lw=2.2, label="recorded (measured)")
        for name, states in plans.items():
            s = time_normalise(np.linspace(0, 1, len(states)), states, n) * 1e3
            ax.plot(u, s[:, k], lw=1.3, label=name)
        ax.set_xlabel("normalised time")
        ax.set_ylabel(f"right tip {axis} (mm)")
        ax.grid(alpha=0.3)
        if k == 0:
            ax.legend(fontsize=8)
    ax3 = fig.add_subplot(1, 4, 4, projection="3d")
    ax3.plot(demo[:, 0], demo[:, 1], demo[:, 2], color="black", lw=2.2)
    for states in plans.values():
        s = states * 1e3
        ax3.plot(s[:, 0], s[:, 1], s[:, 2], lw=1.3)
    ax3.set_xlabel("x (mm)")
    ax3.set_ylabel("y (mm)")
    ax3.set_zlabel("z (mm)")
    ic = ", ".join(f"{v * 1e3:.1f}" for v in recorded.initial_condition)
    fig.suptitle(f"{title}: same start (initial condition [{ic}] mm), different planners")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
