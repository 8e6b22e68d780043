"""``lfd eval``'s Rerun recording on a small evaluation: the demonstrations, the dtw_lwr
reference and time-normalised demonstrations, and every leave-one-out plan, read back with
``rerun rrd print``."""

from __future__ import annotations

from pathlib import Path

from runtime.nodes.rerun_sink import rrd_rows
from sim.eval_rerun import write_rrd
from sim.evaluation import evaluate_tasks
from sim.tasks import generate_demonstrations


def test_eval_rrd_holds_demonstrations_reference_and_plans(tmp_path: Path) -> None:
    datasets = {"looping_two_arms": generate_demonstrations("looping_two_arms", n_demos=4, seed=1)}
    _, artefacts = evaluate_tasks(datasets, ["dtw_lwr", "nearest"], {}, lambda line: None)
    rows = rrd_rows(write_rrd(tmp_path, artefacts, {}))
    assert any(p is not None for p in artefacts["looping_two_arms"]["plans"]["dtw_lwr"])
    task = "/looping_two_arms"
    for arm in ("right", "left"):
        assert rows[f"{task}/model/reference/{arm}"]["LineStrips3D:strips"] == 1
        for m in range(4):
            assert rows[f"{task}/demonstrations/{m}/{arm}"]["LineStrips3D:strips"] == 1
            assert rows[f"{task}/model/demonstrations/{m}/{arm}"]["LineStrips3D:strips"] == 1
            for planner, plans in artefacts["looping_two_arms"]["plans"].items():
                # a plan that failed (None) has no strip; every other one has exactly one
                entity = rows.get(f"{task}/plans/{planner}/{m}/{arm}", {})
                assert entity.get("LineStrips3D:strips", 0) == (plans[m] is not None)
