"""Hostile model files: Planner.load is bounded and checks the learned state it is given."""

from __future__ import annotations

import json
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from runtime.planning import Demonstration, Planner, PlanningError, contract, get_planner
from runtime.planning.statespec import StateSpecError, check_state, parse_spec


def _demos(d: int = 3, k: int = 2) -> list[Demonstration]:
    rng = np.random.default_rng(0)
    out = []
    for j in range(3):
        t = np.linspace(0.0, 1.0 + 0.1 * j, 20)
        states = np.cumsum(rng.normal(size=(20, d)), axis=0)
        out.append(Demonstration(t, states, rng.normal(size=k)))
    return out


def _rewrite(path: Path, header_edit: Any = None, **arrays: np.ndarray) -> Path:
    """Rewrite a saved model with an edited header and replaced or added arrays."""
    with np.load(path, allow_pickle=False) as data:
        files = {k: data[k] for k in data.files}
    header = json.loads(str(files.pop("__header__")))
    if header_edit is not None:
        header_edit(header)
    files.update(arrays)
    out = path.with_name("edited.npz")
    np.savez(out, __header__=np.array(json.dumps(header)), **files)
    return out


@pytest.fixture(params=["mean", "nearest", "promp", "dtw_lwr"])
def saved(request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    params = {"n_steps": 10} if request.param != "dtw_lwr" else {"n_steps": 10, "d": 5.0}
    return get_planner(request.param, **params).fit(_demos()).save(tmp_path / "m.npz")


def test_every_builtin_planner_round_trips_through_its_declared_state(saved: Path) -> None:
    planner = Planner.load(saved)
    assert planner.state_spec is not None
    assert set(planner.learned_state()) == set(planner.state_spec)
    assert planner.plan(np.zeros(2)).states.shape == (10, 3)


def test_a_model_with_5_wide_states_but_d_3_is_refused(tmp_path: Path) -> None:
    path = get_planner("nearest", n_steps=10).fit(_demos(d=3)).save(tmp_path / "m.npz")
    with np.load(path) as data:
        wide = np.concatenate([data["states_"], data["states_"][:, :, :2]], axis=2)
    with pytest.raises(PlanningError, match=r"n_dims_: D = 3, but the model's D is 5"):
        Planner.load(_rewrite(path, states_=wide))


def test_every_planner_refuses_a_misshapen_array(saved: Path) -> None:
    planner = Planner.load(saved)
    name = next(k for k, v in planner.learned_state().items() if isinstance(v, np.ndarray))
    value = planner.learned_state()[name]
    with pytest.raises(PlanningError, match=name):
        Planner.load(_rewrite(saved, **{name: np.concatenate([value.ravel(), [1.0]])}))


def test_a_wrong_dtype_is_refused(tmp_path: Path) -> None:
    path = get_planner("nearest", n_steps=10).fit(_demos()).save(tmp_path / "m.npz")
    with np.load(path) as data:
        states = data["states_"].astype(np.float32)
    with pytest.raises(PlanningError, match=r"states_: dtype float32, expected float"):
        Planner.load(_rewrite(path, states_=states))


def test_a_header_key_plan_cannot_replace_the_method(tmp_path: Path) -> None:
    path = get_planner("nearest", n_steps=10).fit(_demos()).save(tmp_path / "m.npz")
    edited = _rewrite(path, lambda h: h["state"].update(plan="not a method"))
    with pytest.raises(PlanningError, match="'plan' is not a learned attribute"):
        Planner.load(edited)
    edited = _rewrite(path, lambda h: h["state"].update(extra_=1))
    with pytest.raises(PlanningError, match="undeclared learned state extra_"):
        Planner.load(edited)
    edited = _rewrite(path, lambda h: h.update(plan=1))
    with pytest.raises(PlanningError, match="unknown header key"):
        Planner.load(edited)


def test_a_header_declaring_a_billion_arrays_fails_fast_without_memory(tmp_path: Path) -> None:
    path = get_planner("dtw_lwr", n_steps=10, d=5.0).fit(_demos()).save(tmp_path / "m.npz")
    edited = _rewrite(path, lambda h: h["state"].update(paths_={"__array_list__": 10**9}))
    tracemalloc.start()
    try:
        with pytest.raises(PlanningError, match="a list of 1000000000 arrays"):
            Planner.load(edited)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20 * 2**20, f"peak {peak / 2**20:.0f} MiB while refusing the file"


def test_size_limits_are_checked_before_reading(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = get_planner("nearest", n_steps=10).fit(_demos()).save(tmp_path / "m.npz")
    monkeypatch.setattr(contract, "MAX_MODEL_BYTES", path.stat().st_size - 1)
    with pytest.raises(PlanningError, match="larger than a model may be"):
        Planner.load(path)
    monkeypatch.setattr(contract, "MAX_MODEL_BYTES", 2**30)
    monkeypatch.setattr(contract, "MAX_MODEL_ARRAYS", 2)
    with pytest.raises(PlanningError, match="arrays, more than 2"):
        Planner.load(path)


def test_a_device_is_not_read() -> None:
    with pytest.raises(PlanningError, match="not a regular file"):
        Planner.load("/dev/zero")


@pytest.mark.parametrize("name", ["mean", "nearest", "promp", "dtw_lwr"])
def test_n_steps_has_an_upper_bound(name: str) -> None:
    with pytest.raises(ValueError, match=r"n_steps: must be <= 100000"):
        get_planner(name, n_steps=100_000_000)


def test_spec_grammar_and_products() -> None:
    assert parse_spec("arrays[int[*,2]]").kind == "arrays"
    assert parse_spec("int=K").binds == "K"
    with pytest.raises(StateSpecError, match="not one of"):
        parse_spec("float64")
    spec = {"a_": "float[N,D]", "b_": "float[N*D]", "c_": "list[str]"}
    ok = {"a_": np.zeros((2, 3)), "b_": np.zeros(6), "c_": ["x"]}
    check_state("m", spec, ok, {})
    with pytest.raises(StateSpecError, match=r"b_: length 5, expected N\*D \(N=2, D=3\)"):
        check_state("m", spec, {**ok, "b_": np.zeros(5)}, {})
    summed = {"a_": "float[N,D]", "s_": "float[1+N,N*D+2]"}  # sums of products
    check_state("m", summed, {"a_": np.zeros((2, 3)), "s_": np.zeros((3, 8))}, {})
    with pytest.raises(StateSpecError, match=r"s_: length 7, expected N\*D\+2 \(N=2, D=3\)"):
        check_state("m", summed, {"a_": np.zeros((2, 3)), "s_": np.zeros((3, 7))}, {})
    with pytest.raises(StateSpecError, match="c_: expected a list of str"):
        check_state("m", spec, {**ok, "c_": [1]}, {})
    with pytest.raises(StateSpecError, match="a_: N = 2, but the parameter N is 4"):
        check_state("m", spec, ok, {"N": 4})
