"""The planner node's core without a bus: runtime.planning.service (plans, refusals, swaps)
and the request -> reply translation of runtime.nodes.planner."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from runtime.bus.messages import PlanReply, PlanRequest, decode, encode
from runtime.nodes.planner import (
    PlannerParams,
    answer_plan,
    load_sources,
    status_message,
)
from runtime.planning import get_planner
from runtime.planning.providers import get_demo_provider
from runtime.planning.service import (
    PlannerService,
    PlanRefused,
    SelectError,
    auto_coverage_radius,
    resample_trajectory,
)
from sim.tasks import IC_NOMINAL, generate_demonstrations

TOUCH, LOOP2 = "touch_and_return", "looping_two_arms"
DEMOS = {task: generate_demonstrations(task, n_demos=7, seed=3) for task in (TOUCH, LOOP2)}


def _service(planner: str = "nearest", **kw: object) -> PlannerService:
    """A service of both tasks (``nearest`` by default: the fastest to fit)."""
    service = PlannerService(**kw)  # type: ignore[arg-type]
    for task, demos in DEMOS.items():
        service.add_demonstrations(task, demos, "generated:test")
    service.select(planner)
    return service


def _no_measured() -> np.ndarray:
    raise AssertionError("measured state asked for")


def test_a_plan_is_the_planners_own_plan_with_the_facts_of_the_reply() -> None:
    service = _service("dtw_lwr")
    ic = DEMOS[LOOP2][0].initial_condition + 0.002
    result = service.plan(LOOP2, ic)
    expected = get_planner("dtw_lwr").fit(DEMOS[LOOP2]).plan(ic)
    np.testing.assert_array_equal(result.trajectory.states, expected.states)
    np.testing.assert_array_equal(result.trajectory.times, expected.times)
    assert result.arms == ("right", "left")
    assert result.planner == "dtw_lwr" and result.params["n_steps"] == 200
    np.testing.assert_allclose(result.weights, expected.diagnostics["weights"])
    assert result.n_in_kernel == expected.diagnostics["n_in_kernel"]
    ics = np.stack([d.initial_condition for d in DEMOS[LOOP2]])
    assert result.nearest_distance == pytest.approx(np.min(np.linalg.norm(ics - ic, axis=1)))
    assert result.min_demo_duration_s == pytest.approx(min(d.duration for d in DEMOS[LOOP2]))
    assert result.n_demos == 7 and result.plan_ms > 0

    reply = answer_plan(
        service, PlanRequest(request_id="r", task=LOOP2, initial_condition=tuple(ic)), _no_measured
    )
    back = decode(encode(reply), PlanReply)
    assert back.ok and back.code == "" and back.task == LOOP2
    np.testing.assert_array_equal(back.trajectory.states, expected.states)
    assert back.trajectory.arms == ("right", "left") and back.trajectory.planner == "dtw_lwr"
    assert back.params["d"] is None and back.min_demo_duration_s == result.min_demo_duration_s


@pytest.mark.parametrize(
    ("request_kw", "code", "words"),
    [
        ({"task": "suturing", "initial_condition": (0.0, 0.0, 0.0)}, "unknown_task", "suturing"),
        ({"initial_condition": (0.0, 0.0, 0.0)}, "unknown_task", "names no task"),
        ({"task": TOUCH, "initial_condition": (0.1, 0.2)}, "bad_dimension", "expected (3,)"),
        ({"task": TOUCH}, "bad_request", "no initial condition"),
        ({"task": TOUCH, "initial_condition": (0.0,) * 3, "from_measured": True},
         "bad_request", "not both"),
        ({"task": TOUCH, "initial_condition": tuple(IC_NOMINAL), "planner": "promp"},
         "wrong_planner", "serving nearest"),
    ],
)  # fmt: skip
def test_every_bad_request_gets_an_error_reply_naming_the_problem(
    request_kw: dict, code: str, words: str
) -> None:
    service = _service()
    reply = answer_plan(service, PlanRequest(request_id="bad", **request_kw), _no_measured)
    assert (reply.ok, reply.code, reply.trajectory) == (False, code, None)
    assert words in reply.error, reply.error
    assert service.status()["refused_by_code"] == {code: 1}
    good = PlanRequest(request_id="good", task=TOUCH, initial_condition=tuple(IC_NOMINAL))
    assert answer_plan(service, good, _no_measured).ok  # the next good one is served


def test_outside_the_coverage_the_reply_gives_the_distance_and_the_radius() -> None:
    service = _service()
    ics = np.stack([d.initial_condition for d in DEMOS[TOUCH]])
    radius = auto_coverage_radius(ics)
    far = ics.mean(axis=0) + np.array([0.1, 0.0, 0.0])
    distance = float(np.min(np.linalg.norm(ics - far, axis=1)))
    reply = answer_plan(
        service,
        PlanRequest(request_id="far", task=TOUCH, initial_condition=tuple(far)),
        _no_measured,
    )
    assert reply.code == "outside_coverage"
    assert reply.nearest_distance == pytest.approx(distance)
    assert reply.coverage_radius == pytest.approx(radius)
    assert f"{distance:.4g}" in reply.error and f"{radius:.4g}" in reply.error
    # A fixed radius from the launch file wins over the automatic one.
    wide = _service(coverage_radius=1.0)
    assert wide.plan(TOUCH, far).coverage_radius == 1.0


def test_auto_coverage_radius_is_the_largest_nearest_neighbour_distance() -> None:
    ics = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 3.0]])
    assert auto_coverage_radius(ics) == pytest.approx(3.0)
    assert auto_coverage_radius(ics[:1]) is None


def test_from_measured_uses_left_minus_right_and_refuses_without_a_state() -> None:
    service = _service()
    ic = DEMOS[TOUCH][2].initial_condition
    request = PlanRequest(request_id="m", task=TOUCH, from_measured=True)
    reply = answer_plan(service, request, lambda: ic)
    assert reply.ok and reply.initial_condition == pytest.approx(tuple(ic))

    def stale() -> np.ndarray:
        raise PlanRefused("no_measured_state", "no recent measured state of the right arm")

    refused = answer_plan(service, request, stale)
    assert (refused.ok, refused.code) == (False, "no_measured_state")
    assert service.status()["plans_refused"] == 1


def test_n_steps_resamples_the_plan_evenly_in_time() -> None:
    service = _service()
    full = service.plan(TOUCH, IC_NOMINAL)
    short = service.plan(TOUCH, IC_NOMINAL, n_steps=25)
    assert short.trajectory.states.shape == (25, 3)
    np.testing.assert_allclose(short.trajectory.times[[0, -1]], full.trajectory.times[[0, -1]])
    np.testing.assert_allclose(short.trajectory.states[[0, -1]], full.trajectory.states[[0, -1]])
    again = resample_trajectory(full.trajectory, 200)
    np.testing.assert_allclose(again.states, full.trajectory.states, atol=1e-12)


def test_a_swap_changes_the_next_plan_and_a_failed_swap_keeps_the_old_planner(
    tmp_path: Path,
) -> None:
    service = _service("dtw_lwr")
    ic = DEMOS[TOUCH][1].initial_condition + 0.003
    lwr = service.plan(TOUCH, ic)
    service.select("nearest")
    near = service.plan(TOUCH, ic)
    assert near.planner == "nearest" and not np.allclose(
        near.trajectory.states, lwr.trajectory.states
    )
    np.testing.assert_array_equal(
        near.trajectory.states, get_planner("nearest").fit(DEMOS[TOUCH]).plan(ic).states
    )
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip")
    for args, words in [
        (("nope",), "unknown planner 'nope'"),
        (("dtw_lwr", {"n_steps": 1}), "n_steps"),
        (("dtw_lwr", {"color": "red"}), "unknown parameter"),
        (("dtw_lwr", {}, [garbage]), "cannot be read"),
        (("dtw_lwr", {}, [tmp_path / "missing.npz"]), "no such model file"),
    ]:
        with pytest.raises(SelectError, match=words):
            service.select(*args)
        assert service.served.planner == "nearest"
        np.testing.assert_array_equal(
            service.plan(TOUCH, ic).trajectory.states, near.trajectory.states
        )
    assert service.status()["failed_swaps"] == 5 and "failed" in service.status()["last_swap"]
    service.select("dtw_lwr")
    np.testing.assert_array_equal(service.plan(TOUCH, ic).trajectory.states, lwr.trajectory.states)


def test_a_plan_being_computed_finishes_with_the_planner_it_started_with() -> None:
    service = _service("dtw_lwr")
    model = service.served.models[TOUCH]
    entered, release = threading.Event(), threading.Event()
    original = model.planner.plan

    def slow_plan(ic: np.ndarray):  # type: ignore[no-untyped-def]
        entered.set()
        assert release.wait(10)
        return original(ic)

    model.planner.plan = slow_plan  # type: ignore[method-assign]
    results = []
    worker = threading.Thread(target=lambda: results.append(service.plan(TOUCH, IC_NOMINAL)))
    worker.start()
    assert entered.wait(10)
    service.select("nearest")  # not held up by the plan in flight
    assert service.plan(TOUCH, IC_NOMINAL).planner == "nearest"
    release.set()
    worker.join(10)
    assert [r.planner for r in results] == ["dtw_lwr"]


def test_models_are_loaded_per_task_and_other_tasks_refit(tmp_path: Path) -> None:
    service = _service("dtw_lwr")
    demos = DEMOS[TOUCH][:5]
    ics = [d.initial_condition.tolist() for d in demos]
    path = (
        get_planner("nearest")
        .fit(demos)
        .save(
            tmp_path / "touch.npz",
            metadata={
                "tasks": [TOUCH],
                "initial_conditions": ics,
                "durations": [d.duration for d in demos],
            },
        )
    )
    served = service.select("nearest", {}, [path])
    assert served.models[TOUCH].source == f"model:{path}"
    assert served.models[TOUCH].n_demos == 5 and served.models[LOOP2].n_demos == 7
    with pytest.raises(SelectError, match="a nearest model, not dtw_lwr"):
        service.select("dtw_lwr", {}, [path])
    with pytest.raises(SelectError, match="differ"):
        service.select("nearest", {"n_steps": 50}, [path])
    untagged = get_planner("nearest").fit(demos).save(tmp_path / "untagged.npz")
    with pytest.raises(SelectError, match="exactly one task"):
        service.select("nearest", {}, [untagged])


def test_a_model_only_task_cannot_be_refitted_and_says_so(tmp_path: Path) -> None:
    demos = DEMOS[TOUCH]
    path = get_planner("dtw_lwr").fit(demos).save(tmp_path / "m.npz", metadata={"tasks": [TOUCH]})
    service = PlannerService()
    served = service.select("dtw_lwr", {}, [path])  # ICs and durations from the model's state
    assert served.models[TOUCH].n_demos == len(demos)
    with pytest.raises(SelectError, match="no demonstrations to fit nearest on"):
        service.select("nearest")
    assert service.served.planner == "dtw_lwr"
    promp = get_planner("promp").fit(demos).save(tmp_path / "p.npz", metadata={"tasks": [TOUCH]})
    with pytest.raises(SelectError, match="no training initial conditions"):
        PlannerService().select("promp", {}, [promp])


def test_no_model_yet_is_an_error_reply() -> None:
    reply = answer_plan(
        PlannerService(), PlanRequest(request_id="x", initial_condition=(0.0,)), _no_measured
    )
    assert (reply.ok, reply.code) == (False, "no_model")


def test_sources_generated_and_the_status_message() -> None:
    service = PlannerService()
    params = PlannerParams(tasks=(TOUCH,), n_demos=4, seed=1)
    assert load_sources(service, params, None) == []
    service.select("nearest")
    status = decode(encode(status_message("planner", service)))
    assert status.tasks == (TOUCH,) and status.n_demos == (4,) and status.planner == "nearest"
    assert status.sources[0].startswith("generated:sim")
    with pytest.raises(ValueError, match="needs at least one folder"):
        PlannerParams(source="sessions")
    with pytest.raises(Exception, match="unknown demonstration provider 'nope'"):
        get_demo_provider("nope")
