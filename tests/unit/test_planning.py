"""The planner contract: data validation, registry, parameters and the model file format."""

from __future__ import annotations

import json
import logging
import zipfile
from pathlib import Path

import numpy as np
import pytest

from runtime.planning import (
    MODEL_FORMAT,
    Demonstration,
    NotFittedError,
    Planner,
    PlanningError,
    Trajectory,
    available_planners,
    broken_planners,
    check_number,
    describe_planners,
    get_planner,
    normalised_phase,
    resample_normalised,
    validate_demonstrations,
)


def _demo(n: int = 5, d: int = 2, k: int = 2, **meta: object) -> Demonstration:
    t = np.linspace(0.0, 1.0, n)
    return Demonstration(t, np.outer(t, np.arange(1, d + 1)), np.ones(k), dict(meta))


# -- Demonstration / Trajectory -------------------------------------------------------------
def test_demonstration_stores_float_arrays() -> None:
    demo = Demonstration([0, 1, 3], [[0, 0], [1, 1], [2, 2]], [1, 2], {"task": "x"})
    assert demo.t.dtype == np.float64 and demo.states.shape == (3, 2)
    assert (demo.n_samples, demo.n_dims, demo.duration) == (3, 2, 3.0)


def test_demonstration_nan_names_array_and_index() -> None:
    states = np.zeros((4, 3))
    states[2, 1] = np.nan
    with pytest.raises(PlanningError, match=r"demo7\.states: 1 NaN .*index \(2, 1\)"):
        Demonstration(np.arange(4.0), states, np.zeros(2), {"name": "demo7"})


def test_demonstration_non_increasing_t_names_sample() -> None:
    with pytest.raises(PlanningError, match=r"strictly increase \(t\[2\] = 1\.0 after t\[1\]"):
        Demonstration([0.0, 1.0, 1.0, 2.0], np.zeros((4, 1)), [0.0])


def test_demonstration_mismatched_lengths() -> None:
    with pytest.raises(PlanningError, match="t has 4 samples but states has 3 rows"):
        Demonstration(np.arange(4.0), np.zeros((3, 2)), [0.0])


@pytest.mark.parametrize(
    ("t", "states", "ic", "match"),
    [
        (np.arange(3.0), np.zeros(3), [0.0], r"states: expected 2 dimension"),
        (np.arange(3.0), np.zeros((3, 1)), [[0.0]], r"initial_condition: expected 1"),
        ([0.0], np.zeros((1, 1)), [0.0], r"at least 2 samples"),
        (np.arange(3.0), [["a"], ["b"], ["c"]], [0.0], r"states: not a numeric array"),
        (np.arange(3.0), np.zeros((3, 1)), [np.inf], r"initial_condition: 1 NaN or infinite"),
    ],
)
def test_demonstration_bad_arrays(t: object, states: object, ic: object, match: str) -> None:
    with pytest.raises(PlanningError, match=match):
        Demonstration(t, states, ic)


def test_demonstration_metadata_must_be_dict() -> None:
    with pytest.raises(PlanningError, match="metadata: expected a dict"):
        Demonstration(np.arange(2.0), np.zeros((2, 1)), [0.0], metadata=["task"])  # type: ignore[arg-type]


def test_trajectory_validation() -> None:
    with pytest.raises(PlanningError, match=r"do not match"):
        Trajectory(np.arange(3.0), np.zeros((4, 2)))
    with pytest.raises(PlanningError, match="NaN or infinite"):
        Trajectory(np.arange(2.0), np.array([[0.0], [np.nan]]))
    with pytest.raises(PlanningError, match=r"times must strictly increase \(times\[2\]"):
        Trajectory(np.array([0.0, 1.0, 1.0]), np.zeros((3, 1)))


def test_validate_demonstrations_names_the_offender() -> None:
    with pytest.raises(PlanningError, match=r"need at least 2 demonstration\(s\), got 1"):
        validate_demonstrations([_demo()])
    with pytest.raises(PlanningError, match=r"demos\[1\]: expected a Demonstration"):
        validate_demonstrations([_demo(), np.zeros((5, 2))])
    with pytest.raises(PlanningError, match=r"demos\[2\]: state dimension 3 differs"):
        validate_demonstrations([_demo(), _demo(), _demo(d=3)])
    with pytest.raises(PlanningError, match=r"demos\[1\]: initial condition of length 3"):
        validate_demonstrations([_demo(), _demo(k=3)])
    with pytest.raises(PlanningError, match="expected a list of Demonstration"):
        validate_demonstrations("demos")  # type: ignore[arg-type]


def test_resample_normalised_uses_time_not_index() -> None:
    # Non-uniform sampling of x = t: the resampled states are the uniform phases.
    t = np.array([10.0, 10.1, 10.5, 12.0])
    demo = Demonstration(t, (t - 10.0)[:, None] * [1.0, -2.0], [0.0])
    out = resample_normalised(demo, 5)
    np.testing.assert_allclose(out[:, 0], np.linspace(0.0, 2.0, 5))
    np.testing.assert_allclose(out[:, 1], np.linspace(0.0, -4.0, 5))
    np.testing.assert_allclose(normalised_phase(t), [0.0, 0.05, 0.25, 1.0])
    with pytest.raises(PlanningError, match="n_steps"):
        resample_normalised(demo, 1)


# -- parameters ------------------------------------------------------------------------------
def test_check_number() -> None:
    assert check_number("n", 3.0, integer=True) == 3
    assert check_number("x", None, allow_none=True) is None
    with pytest.raises(ValueError, match="parameter n: expected an integer"):
        check_number("n", 2.5, integer=True)
    with pytest.raises(ValueError, match="parameter x: expected a number, got True"):
        check_number("x", True)
    with pytest.raises(ValueError, match=r"parameter x: must be > 0"):
        check_number("x", 0.0, low=0.0, low_open=True)
    with pytest.raises(ValueError, match=r"parameter x: must be <= 1"):
        check_number("x", 2, high=1)
    with pytest.raises(ValueError, match="parameter x: must be finite"):
        check_number("x", float("nan"))


# -- registry --------------------------------------------------------------------------------
def test_builtin_planners_registered() -> None:
    planners = available_planners()
    assert {"nearest", "promp"} <= set(planners)
    assert all(issubclass(cls, Planner) for cls in planners.values())
    rows = {row["name"]: row for row in describe_planners()}
    assert rows["promp"]["params"]["n_basis"] == 20
    assert rows["nearest"]["class"] == "plugins.nearest.NearestPlanner"


def test_get_planner_unknown_name_lists_available() -> None:
    with pytest.raises(PlanningError, match=r"unknown planner 'nope'.*nearest.*promp"):
        get_planner("nope")


def test_get_planner_unknown_parameter_names_it_and_the_known_ones() -> None:
    with pytest.raises(PlanningError, match=r"unknown parameter\(s\) bogus; it takes n_steps"):
        get_planner("nearest", bogus=1)


def test_get_planner_bad_value_is_value_error() -> None:
    with pytest.raises(ValueError, match="parameter n_steps"):
        get_planner("nearest", n_steps=1)


class _Dummy(Planner):
    """A minimal third-party planner: the mean initial condition, repeated."""

    name = "dummy"

    def __init__(self, n_steps: int = 4) -> None:
        self.n_steps = check_number("n_steps", n_steps, low=2, integer=True)

    def fit(self, demos):  # type: ignore[no-untyped-def]
        validate_demonstrations(demos)
        self.mean_ = np.mean([d.states[0] for d in demos], axis=0)
        self.n_features_ = int(demos[0].initial_condition.shape[0])
        return self

    def plan(self, initial_condition):  # type: ignore[no-untyped-def]
        self.check_fitted()
        self.check_query(initial_condition, self.n_features_)
        return Trajectory(np.arange(float(self.n_steps)), np.tile(self.mean_, (self.n_steps, 1)))


def test_third_party_planner_found_at_runtime(register_planner) -> None:  # type: ignore[no-untyped-def]
    register_planner("dummy", _Dummy)
    assert available_planners()["dummy"] is _Dummy
    planner = get_planner("dummy", n_steps=6)
    assert isinstance(planner, _Dummy) and planner.n_steps == 6
    assert "dummy" in {row["name"] for row in describe_planners()}


def test_broken_plugin_is_skipped_and_reported(register_planner, caplog) -> None:  # type: ignore[no-untyped-def]
    register_planner("ghost", "lfd_no_such_module_xyz:Ghost")
    register_planner("notaplanner", "json:dumps")
    with caplog.at_level(logging.WARNING, logger="runtime.planning.contract"):
        planners = available_planners()
    assert "ghost" not in planners and "nearest" in planners
    broken = broken_planners()
    assert "No module named 'lfd_no_such_module_xyz'" in broken["ghost"]
    assert "not a Planner subclass" in broken["notaplanner"]
    assert any("ghost" in rec.getMessage() for rec in caplog.records)
    with pytest.raises(PlanningError, match=r"'ghost' is registered but failed to load.*No module"):
        get_planner("ghost")
    with pytest.raises(PlanningError, match=r"unknown planner 'zzz'.*failed to load: .*ghost"):
        get_planner("zzz")


# -- save / load -----------------------------------------------------------------------------
def _fitted() -> Planner:
    return get_planner("nearest", n_steps=7).fit([_demo(), _demo(n=9)])


def test_save_writes_npz_with_json_header(tmp_path: Path) -> None:
    path = _fitted().save(tmp_path / "model")
    assert path.name == "model.npz"
    with np.load(path, allow_pickle=False) as data:
        header = json.loads(str(data["__header__"]))
        assert header["format"] == MODEL_FORMAT and header["planner"] == "nearest"
        assert header["params"] == {"n_steps": 7}
        assert header["state"]["n_features_"] == 2
        assert data["states_"].shape == (2, 7, 2)


def test_save_load_round_trip(tmp_path: Path) -> None:
    planner = _fitted()
    loaded = Planner.load(planner.save(tmp_path / "m.npz"))
    assert type(loaded) is type(planner) and loaded.get_params() == planner.get_params()
    a, b = planner.plan([1.0, 1.0]), loaded.plan([1.0, 1.0])
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.times, b.times)


def test_save_keeps_training_metadata_in_the_header(tmp_path: Path) -> None:
    path = _fitted().save(tmp_path / "m.npz", metadata={"tasks": ["touch_and_return"]})
    loaded = Planner.load(path)
    assert loaded.model_metadata == {"tasks": ["touch_and_return"]}
    assert "model_metadata" not in loaded.learned_state()  # not learned state, not re-saved


def test_save_unfitted_raises(tmp_path: Path) -> None:
    with pytest.raises(NotFittedError, match="not fitted"):
        get_planner("nearest").save(tmp_path / "m")


def test_load_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no such model file"):
        Planner.load(tmp_path / "absent.npz")


@pytest.mark.parametrize("kind", ["text", "npy", "npz_no_header", "bad_json", "wrong_format"])
def test_load_non_model_file_is_clear_error(tmp_path: Path, kind: str) -> None:
    path = tmp_path / f"{kind}.npz"
    if kind == "text":
        path.write_text("hello, not a model\n")
    elif kind == "npy":
        with path.open("wb") as fh:
            np.save(fh, np.zeros(3))
    elif kind == "npz_no_header":
        np.savez(path, x=np.zeros(3))
    elif kind == "bad_json":
        np.savez(path, __header__=np.array("{not json"))
    else:
        np.savez(path, __header__=np.array(json.dumps({"format": "something-else"})))
    with pytest.raises(PlanningError, match=rf"{path.name}: (not a planner model|format)"):
        Planner.load(path)


def test_load_corrupt_zip_is_clear_error(tmp_path: Path) -> None:
    path = _fitted().save(tmp_path / "m")
    path.write_bytes(path.read_bytes()[:50])
    assert not zipfile.is_zipfile(path)
    with pytest.raises(PlanningError, match="not a planner model"):
        Planner.load(path)


def test_load_wrong_version(tmp_path: Path) -> None:
    path = tmp_path / "v.npz"
    header = {"format": MODEL_FORMAT, "format_version": 99, "planner": "nearest"}
    np.savez(path, __header__=np.array(json.dumps(header)))
    with pytest.raises(PlanningError, match="model format version 99"):
        Planner.load(path)


def test_plan_before_fit() -> None:
    with pytest.raises(NotFittedError, match=r"NearestPlanner is not fitted: call fit"):
        get_planner("nearest").plan([0.0, 0.0])


def test_parse_param_reads_json_values_else_strings() -> None:
    from runtime.planning import parse_param

    assert parse_param("d=0.05") == ("d", 0.05)
    assert parse_param("d=null") == ("d", None)
    assert parse_param("metric=cityblock") == ("metric", "cityblock")
    assert parse_param("dtw_lwr.n_steps=300") == ("dtw_lwr.n_steps", 300)
    with pytest.raises(ValueError, match="expected KEY=VALUE"):
        parse_param("no_equals_sign")
