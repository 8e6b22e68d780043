"""The outcome of autonomous executions: a table, JSON rows and a figure of plan vs measured.

Reads what the executive wrote (``executions.json``, :mod:`sim.executive`); used by
``lfd run`` and ``lfd demo``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

ROW_KEYS = (
    "task", "index", "outcome", "success", "requested_ic", "measured_ic", "completion_s",
    "shortest_demo_s", "completion_ratio", "within_time", "deviation_mean_m", "deviation_max_m",
    "min_distance_m", "planner", "error",
)  # fmt: skip
"""Keys of a row (one execution) in the JSON report."""


def load_executions(path: Path) -> list[dict[str, Any]]:
    """The executions of an ``executions.json`` (empty when the file is missing)."""
    if not path.is_file():
        return []
    return list(json.loads(path.read_text()).get("executions", []))


def rows(executions: Sequence[dict[str, Any]], task: str = "") -> list[dict[str, Any]]:
    """One JSON-able row per execution, with the plan's facts (without the arrays)."""
    out = []
    for e in executions:
        row = {k: e.get(k) for k in ROW_KEYS}
        row["task"] = e.get("task") or task
        plan = e.get("plan") or {}
        row["duration_s"] = plan.get("duration_s")
        row["limited_by"] = plan.get("limited_by")
        out.append(row)
    return out


def _mm(value: float | None) -> str:
    return "-" if value is None else f"{1e3 * value:.2f}"


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.0f}%"


def format_table(table: Sequence[dict[str, Any]]) -> str:
    """The rows as a text table (mm, %, s)."""
    head = (
        f"{'task':<20} {'#':>2} {'outcome':<9} {'success':<7} {'ic (mm)':<22} "
        f"{'time s':>6} {'ratio':>5} {'dev mean':>8} {'dev max':>7} {'min dist':>8}  limited"
    )
    lines = [head, "-" * len(head)]
    for r in table:
        ic = r.get("measured_ic") or r.get("requested_ic") or []
        ic_text = ",".join(f"{1e3 * v:.1f}" for v in ic)
        t = r.get("completion_s")
        lines.append(
            f"{r['task']:<20} {r['index']:>2} {r['outcome']:<9} "
            f"{'-' if r.get('success') is None else str(bool(r['success'])):<7} "
            f"{ic_text:<22} {'-' if t is None else f'{t:.2f}':>6} "
            f"{_pct(r.get('completion_ratio')):>5} {_mm(r.get('deviation_mean_m')):>8} "
            f"{_mm(r.get('deviation_max_m')):>7} {_mm(r.get('min_distance_m')):>8}  "
            f"{r.get('limited_by') or '-'}"
        )
    return "\n".join(lines)


def summary(table: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per task: executions, successes, within time, worst ratio, mean/max deviation."""
    out: dict[str, Any] = {}
    for task in dict.fromkeys(r["task"] for r in table):
        mine = [r for r in table if r["task"] == task]
        done = [r for r in mine if r.get("completion_ratio") is not None]
        out[task] = {
            "executions": len(mine),
            "succeeded": sum(bool(r.get("success")) for r in mine),
            "within_time": sum(bool(r.get("within_time")) for r in mine),
            "max_completion_ratio": max((r["completion_ratio"] for r in done), default=None),
            "deviation_mean_m": _mean(r.get("deviation_mean_m") for r in mine),
            "deviation_max_m": max(
                (r["deviation_max_m"] for r in mine if r.get("deviation_max_m") is not None),
                default=None,
            ),
        }
    return out


def _mean(values: Any) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def format_summary(per_task: dict[str, Any]) -> str:
    """One line per task of :func:`summary`."""
    lines = []
    for task, s in per_task.items():
        lines.append(
            f"{task}: {s['succeeded']}/{s['executions']} succeeded, {s['within_time']} within "
            f"the time target (largest ratio {_pct(s['max_completion_ratio'])}), deviation "
            f"mean {_mm(s['deviation_mean_m'])} mm, max {_mm(s['deviation_max_m'])} mm"
        )
    return "\n".join(lines)


def figure(executions: Sequence[dict[str, Any]], path: Path, title: str = "") -> Path | None:
    """PNG of planned (dashed) against measured (solid) tip paths, one panel per execution."""
    shown = [e for e in executions if e.get("plan_states") and e.get("measured")]
    if not shown:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(5, len(shown))
    nrows = -(-len(shown) // cols)
    fig = plt.figure(figsize=(3.2 * cols, 3.2 * nrows))
    for i, e in enumerate(shown):
        ax = fig.add_subplot(nrows, cols, i + 1, projection="3d")
        plan = np.asarray(e["plan_states"])
        for j, arm in enumerate(e.get("arms") or ["right"]):
            color = "tab:blue" if arm == "right" else "tab:orange"
            p = 1e3 * plan[:, 3 * j : 3 * j + 3]
            ax.plot(p[:, 0], p[:, 1], p[:, 2], "--", color=color, lw=1, label=f"{arm} plan")
            m = 1e3 * np.asarray(e["measured"].get(arm) or np.zeros((0, 3)))
            if len(m):
                ax.plot(m[:, 0], m[:, 1], m[:, 2], "-", color=color, lw=0.8, alpha=0.7)
        ok = "ok" if e.get("success") else e.get("outcome", "?")
        ax.set_title(f"{e.get('task', '')} #{e.get('index')} ({ok})", fontsize=8)
        ax.tick_params(labelsize=6)
    fig.suptitle(title or "planned (dashed) vs measured (solid) tips, mm", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
