"""The Rerun recording of ``lfd eval`` (``eval.rrd`` in its output folder): per task, the
demonstrations, the planner internals (reference trajectory and time-normalised
demonstrations of ``dtw_lwr``, fitted on all of them) and every leave-one-out plan, as
static 3-D line strips, one tab per task. Entity paths (docs/rerun.md):
``/{task}/demonstrations/{m}/{arm}``, ``/{task}/model/reference/{arm}``,
``/{task}/model/demonstrations/{m}/{arm}``, ``/{task}/plans/{planner}/{m}/{arm}``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import rerun.blueprint as rrb

from runtime.bus.messages import ARMS
from runtime.nodes.rerun_core import Item, planner_items, static_strips
from runtime.nodes.rerun_sink import open_stream, send
from runtime.planning import get_planner

_DEMO_COLOURS = {"right": (150, 150, 150), "left": (110, 110, 170)}


def task_items(task: str, art: dict[str, Any], params: dict[str, Any]) -> list[Item]:
    """The static items of one task's artefacts (``{"demos": [...], "plans": {name: [...]}}``)."""
    demos = art["demos"]
    arms = ARMS[: demos[0].n_dims // 3]
    items: list[Item] = []
    for m, demo in enumerate(demos):
        items += static_strips(f"/{task}/demonstrations/{m}", demo.states, arms, 0.0004,
                               _DEMO_COLOURS)  # fmt: skip
    if "dtw_lwr" in art["plans"]:
        planner = get_planner("dtw_lwr", **params.get("dtw_lwr", {})).fit(demos)
        items += planner_items(planner, f"/{task}/model")
    for name, plans in art["plans"].items():
        for m, traj in enumerate(plans):
            if traj is not None:
                states = np.asarray(traj.states)
                items += static_strips(f"/{task}/plans/{name}/{m}", states, arms, 0.0006)
    return items


def write_rrd(out: Path, artefacts: dict[str, Any], params: dict[str, Any]) -> Path:
    """Write ``out/eval.rrd``; returns its path."""
    blueprint = rrb.Blueprint(
        rrb.Tabs(*[rrb.Spatial3DView(name=task, origin=f"/{task}") for task in artefacts]),
        collapse_panels=True,
    )
    path = out / "eval.rrd"
    rec = open_stream("lfd-eval", path=path, blueprint=blueprint)
    try:
        for task, art in artefacts.items():
            send(rec, task_items(task, art, params))
    finally:
        rec.flush()
        rec.disconnect()
    return path
