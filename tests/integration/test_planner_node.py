"""The planner node as a real process on loopback: a plan over Zenoh equals the in-process plan,
bad requests get error replies (the node goes on), and live swaps (``lfd planner select`` and
the select queryable) change the next plan while the slave and the interpolator keep running,
with no process restarted; a failed swap keeps the old planner."""

from __future__ import annotations

import uuid
from collections.abc import Callable

import numpy as np
import pytest
from node_procs import Bus, NodeProcess, run_lfd, wait_until

from runtime.bus.keys import Keys
from runtime.bus.messages import (
    Ack,
    FaultEvent,
    PlannerSelect,
    PlannerStatus,
    PlanReply,
    PlanRequest,
    SessionEvent,
    SlaveState,
    Stats,
)
from runtime.bus.query import QueryError, query
from runtime.planning import get_planner
from sim.scene import NOMINAL_LEFT_TIP, NOMINAL_RIGHT_TIP
from sim.tasks import generate_demonstrations

pytestmark = pytest.mark.timeout(150)

TASK = "touch_and_return"
N_DEMOS, SEED = 9, 0
TIMEOUT_S = 20.0
"""Reply timeout of one query (a swap refits on a loaded 2-core machine)."""


def _planner(start: Callable[..., NodeProcess]) -> NodeProcess:
    params = {"tasks": [TASK], "n_demos": N_DEMOS, "seed": SEED}
    return start("planner", "planner", params, heartbeat_hz=5.0)


def _plan(bus: Bus, **kw: object) -> PlanReply:
    request = PlanRequest(request_id=uuid.uuid4().hex[:8], **kw)  # type: ignore[arg-type]
    reply = query(bus.session, Keys(bus.prefix).planner_plan(), request, PlanReply, TIMEOUT_S)
    assert reply.request_id == request.request_id
    return reply


def _in_process(planner: str, ic: np.ndarray) -> np.ndarray:
    demos = generate_demonstrations(TASK, n_demos=N_DEMOS, seed=SEED)
    return get_planner(planner).fit(demos).plan(ic).states


def test_a_plan_over_zenoh_equals_the_in_process_plan_and_bad_requests_get_errors(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    keys = Keys(bus.prefix)
    published = bus.collect(keys.planner_plans(), PlanReply)
    stats = bus.collect(keys.stats("planner"), Stats)
    _planner(start)
    ic = np.array([-0.065, 0.004, -0.027])

    reply = _plan(bus, task=TASK, initial_condition=tuple(ic))
    assert reply.ok, reply.error
    np.testing.assert_array_equal(reply.trajectory.states, _in_process("dtw_lwr", ic))
    assert reply.trajectory.arms == ("right",) and reply.planner == "dtw_lwr"
    demos = generate_demonstrations(TASK, n_demos=N_DEMOS, seed=SEED)
    assert reply.min_demo_duration_s == pytest.approx(min(d.duration for d in demos))
    assert len(reply.weights) == N_DEMOS and reply.n_in_kernel == N_DEMOS

    # Not a PlanRequest at all: a Zenoh error reply naming the decode error.
    replies = list(bus.session.get(keys.planner_plan(), payload=b"\xc1junk", timeout=TIMEOUT_S))
    assert len(replies) == 1 and replies[0].err is not None
    assert "not_msgpack" in replies[0].err.payload.to_bytes().decode()
    with pytest.raises(QueryError, match="missing_field"):  # a query without a payload
        query(bus.session, keys.planner_plan(), None, PlanReply, TIMEOUT_S)
    # Valid requests that cannot be served: error replies with their code.
    wrong = _plan(bus, task=TASK, initial_condition=(0.1, 0.2))
    assert (wrong.ok, wrong.code) == (False, "bad_dimension") and "expected (3,)" in wrong.error
    far = _plan(bus, task=TASK, initial_condition=(ic[0] + 0.1, ic[1], ic[2]))
    assert far.code == "outside_coverage" and far.nearest_distance > far.coverage_radius
    unknown = _plan(bus, task="suturing", initial_condition=tuple(ic))
    assert unknown.code == "unknown_task" and "suturing" in unknown.error
    measured = _plan(bus, task=TASK, from_measured=True)  # no slave here
    assert measured.code == "no_measured_state"
    again = _plan(bus, task=TASK, initial_condition=tuple(ic))
    np.testing.assert_array_equal(again.trajectory.states, reply.trajectory.states)

    wait_until(lambda: len(published) >= 6, 20, "the six replies on planner/plans")
    assert [p.ok for p in published[:6]] == [True, False, False, False, False, True]

    def counted() -> dict[str, int] | None:
        last = stats[-1].counters if stats else {}
        return last if last.get("plans.refused", 0) >= 4 and last.get("rejected", 0) >= 2 else None

    counters = wait_until(counted, 20, "refusals and the rejected payload in Stats")
    assert counters["plans.served"] == 2 and counters["plans.refused.outside_coverage"] == 1


def test_live_swaps_change_the_next_plan_and_restart_nothing(
    bus: Bus, start: Callable[..., NodeProcess]
) -> None:
    keys = Keys(bus.prefix)
    events = bus.collect(keys.session_event(), SessionEvent)
    faults = bus.collect(keys.fault("planner"), FaultEvent)
    measured = bus.collect(keys.slave_measured_cp("right"), SlaveState)
    procs = [
        start("slave", "slave", {"spin_us": 0, "publish_every": 4}),
        start("interp", "interpolator", {"mode": "trajectory", "spin_us": 0}),
        _planner(start),
    ]
    pids = [p.proc.pid for p in procs]
    ic = np.asarray(NOMINAL_LEFT_TIP) - np.asarray(NOMINAL_RIGHT_TIP)
    wait_until(lambda: len(measured) > 10, 10, "the slave's measured state")

    def measured_plan() -> PlanReply | None:
        """The plan from the measured start, once the planner too receives the slave's states
        (this session's subscriber may be matched before the planner's, under load)."""
        reply = _plan(bus, task=TASK, from_measured=True)
        return None if not reply.ok and "no recent measured state" in reply.error else reply

    first = wait_until(measured_plan, 15, "a plan from the measured start")
    assert first.ok and first.planner == "dtw_lwr", first.error
    np.testing.assert_allclose(first.initial_condition, ic, atol=1e-6)
    measured_ic = np.asarray(first.initial_condition)

    cli = ("planner", "--connect", bus.endpoint, "--prefix", bus.prefix, "--timeout", "30")
    done = run_lfd(*cli, "select", "nearest", timeout=60)
    assert done.returncode == 0, done.stderr
    assert "serving nearest" in done.stdout
    near = _plan(bus, task=TASK, initial_condition=tuple(measured_ic))
    assert near.planner == "nearest"
    np.testing.assert_array_equal(near.trajectory.states, _in_process("nearest", measured_ic))
    assert not np.allclose(near.trajectory.states, first.trajectory.states)

    failed = run_lfd(*cli, "select", "nearest", "--param", "n_steps=1", timeout=60)
    assert failed.returncode == 1 and "n_steps" in failed.stderr, failed.stderr
    select = PlannerSelect(request_id="bogus", planner="no_such_planner")
    ack = query(bus.session, keys.planner_select(), select, Ack, TIMEOUT_S)
    assert not ack.ok and "unknown planner 'no_such_planner'" in ack.error
    kept = _plan(bus, task=TASK, initial_condition=tuple(measured_ic))
    np.testing.assert_array_equal(kept.trajectory.states, near.trajectory.states)

    back = PlannerSelect(request_id="back", planner="dtw_lwr")
    assert query(bus.session, keys.planner_select(), back, Ack, TIMEOUT_S).ok
    status = query(bus.session, keys.planner_status(), None, PlannerStatus, TIMEOUT_S)
    assert status.planner == "dtw_lwr" and status.tasks == (TASK,) and status.swaps == 3
    again = _plan(bus, task=TASK, initial_condition=tuple(measured_ic))
    np.testing.assert_array_equal(again.trajectory.states, first.trajectory.states)

    swaps = wait_until(
        lambda: [e for e in events if e.event == "planner_select"] or None, 10, "swap events"
    )
    wait_until(lambda: len([e for e in events if e.event == "planner_select"]) >= 2, 10, "two")
    assert [f.code for f in faults] == ["planner_error", "planner_error"]
    assert '"planner": "nearest"' in swaps[0].detail
    assert [p.proc.poll() for p in procs] == [None, None, None]
    assert [p.proc.pid for p in procs] == pids
    assert all(bus.token_events(p.name) == ["SampleKind.PUT"] for p in procs)
