"""The pure core of the master emulator (sim.emulator): console mapping and motion scaling,
minimum-jerk segments, collision-checked placement, the schedule (same demonstrations as the
offline generator), and the session sequencer driven by a simulated clock and slave."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from sim.emulator import (
    MIN_JERK_PEAK_SPEED,
    ConsoleMapping,
    Measured,
    MinJerk,
    Output,
    Sequencer,
    SequencerConfig,
    _legs,
    demo_schedule,
    make_variability,
    path_clearance,
    plan_placement,
)
from sim.scene import DEFAULT_SCENE, NOMINAL_LEFT_TIP, NOMINAL_RIGHT_TIP
from sim.tasks import TASKS, Variability, generate_demonstrations

DT = 1.0 / 200.0
FAST = SequencerConfig(placement_s=0.2, pause_s=0.1, start_delay_s=0.1, speed=10.0)

# ------------------------------------------------------------------------- console mapping


def test_mapping_scales_hand_motion_into_slave_motion() -> None:
    m = ConsoleMapping(scale=0.25, console_origin=(0.1, 0.2, 0.3), slave_origin=(0.0, 0.01, -0.02))
    np.testing.assert_allclose(m.to_slave(m.console_origin), m.slave_origin, atol=1e-15)
    hand_step = np.array([0.04, -0.02, 0.008])
    slave_step = m.to_slave(np.add(m.console_origin, hand_step)) - np.asarray(m.slave_origin)
    np.testing.assert_allclose(slave_step, 0.25 * hand_step, atol=1e-15)
    tips = np.random.default_rng(0).uniform(-0.05, 0.05, (20, 3))
    hands = m.to_console(tips)
    assert hands.shape == (20, 3)
    np.testing.assert_allclose(m.to_slave(hands), tips, atol=1e-15)
    # The hand moves 1 / scale = 4 times as far as the tip.
    np.testing.assert_allclose(
        np.linalg.norm(np.diff(hands, axis=0), axis=1),
        4.0 * np.linalg.norm(np.diff(tips, axis=0), axis=1),
    )


def test_anchored_mapping_puts_the_hand_on_the_slave_tip() -> None:
    m = ConsoleMapping.anchored(0.5, hand=(0.3, -0.1, 0.2), slave_tip=NOMINAL_RIGHT_TIP)
    np.testing.assert_allclose(m.to_slave((0.3, -0.1, 0.2)), NOMINAL_RIGHT_TIP)
    np.testing.assert_allclose(m.to_slave((0.32, -0.1, 0.2)) - NOMINAL_RIGHT_TIP, [0.01, 0, 0])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"scale": 0.0}, "scale"),
        ({"scale": float("nan")}, "scale"),
        ({"console_origin": (0.0, 0.0)}, "console_origin"),
        ({"slave_origin": (0.0, float("inf"), 0.0)}, "slave_origin"),
    ],
)
def test_mapping_rejects_bad_values(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ConsoleMapping(**kwargs)


# ------------------------------------------------------------------------- minimum jerk


def test_min_jerk_endpoints_rest_and_peak_speed() -> None:
    a, b, duration = np.array([0.01, 0.02, -0.01]), np.array([-0.03, 0.0, 0.02]), 0.8
    seg = MinJerk(a, b, duration)
    np.testing.assert_array_equal(seg.sample(0.0), a)
    np.testing.assert_allclose(seg.sample(duration), b, atol=1e-15)
    np.testing.assert_allclose(seg.sample(duration + 1.0), b, atol=1e-15)  # clamped
    np.testing.assert_array_equal(seg.sample(-1.0), a)
    t = np.linspace(0.0, duration, 8001)
    x = seg.sample(t)
    v = np.gradient(x, t, axis=0)
    acc = np.gradient(v, t, axis=0)
    for end in (0, -1):
        assert np.linalg.norm(v[end]) < 1e-3 * np.linalg.norm(b - a) / duration
        assert np.linalg.norm(acc[end]) < 0.05 * np.linalg.norm(b - a) / duration**2
    speed = np.linalg.norm(v, axis=1)
    peak = MIN_JERK_PEAK_SPEED * np.linalg.norm(b - a) / duration
    assert speed.max() == pytest.approx(peak, rel=1e-3)
    assert t[np.argmax(speed)] == pytest.approx(duration / 2, abs=2 * duration / 8000)
    # On the straight segment, monotonically.
    u = (x - a) @ (b - a) / np.dot(b - a, b - a)
    np.testing.assert_allclose(a + np.outer(u, b - a), x, atol=1e-15)
    assert np.all(np.diff(u) >= 0)


def test_min_jerk_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="duration"):
        MinJerk(np.zeros(3), np.ones(3), 0.0)
    with pytest.raises(ValueError, match="goal"):
        MinJerk(np.zeros(3), np.ones(2), 1.0)


# ------------------------------------------------------------------------- placement

START = (NOMINAL_RIGHT_TIP, NOMINAL_LEFT_TIP)


def test_clear_placement_is_direct_and_respects_the_speed() -> None:
    goal = (NOMINAL_RIGHT_TIP + np.array([0.0, 0.03, 0.0]), NOMINAL_LEFT_TIP - [0.0, 0.0, 0.01])
    path = plan_placement(START, goal, min_duration=0.1, max_speed=0.05, clearance=0.002)
    assert path.route == "direct" and len(path.legs) == 1
    assert path.duration == pytest.approx(MIN_JERK_PEAK_SPEED * 0.03 / 0.05)
    for arm in range(2):
        np.testing.assert_array_equal(path.sample(0.0)[arm], START[arm])
        np.testing.assert_allclose(path.sample(path.duration)[arm], goal[arm], atol=1e-15)
    slow = plan_placement(START, goal, min_duration=3.0, max_speed=0.05)
    assert slow.duration == 3.0


def test_placement_through_the_other_shaft_takes_a_detour() -> None:
    # The right tip would cross the left shaft (which runs from (-0.16, 0, 0.03) to the left
    # tip) moving straight from y = +2 cm to y = -2 cm through the shaft's axis at x = -0.08.
    left = NOMINAL_LEFT_TIP
    port = DEFAULT_SCENE.port("left")
    on_axis = port + (-0.08 - port[0]) / (left[0] - port[0]) * (left - port)
    side = np.array([0.0, 0.02, 0.0])
    r0, r1 = on_axis + side, on_axis - side
    direct = path_clearance(_legs([(r0, left), (r1, left)], 1.0, 0.1))
    assert direct < 0.0
    path = plan_placement((r0, left), (r1, left), clearance=0.002)
    assert path.route != "direct"
    assert path.min_clearance >= 0.002
    assert path_clearance(path.legs) == pytest.approx(path.min_clearance)
    np.testing.assert_allclose(path.goal[0], r1)
    # Legs are continuous.
    for (ra, la), (rb, lb) in zip(path.legs[:-1], path.legs[1:], strict=True):
        np.testing.assert_array_equal(ra.goal, rb.start)
        np.testing.assert_array_equal(la.goal, lb.start)


def test_every_placement_of_a_real_session_is_clear() -> None:
    for task in TASKS:
        current = START
        for plan in demo_schedule(task, 9, seed=3):
            path = plan_placement(current, (plan.script.right_start, plan.script.left_start))
            assert path.min_clearance >= 0.002, (task, plan.index, path.route)
            current = plan.script.sample(plan.script.duration)


# ------------------------------------------------------------------------- schedule


@pytest.mark.parametrize("task", TASKS)
def test_schedule_plays_the_offline_generators_demonstrations(task: str) -> None:
    variability = Variability(tremor_amplitude=0.0)
    plans = demo_schedule(task, 4, seed=11, variability=variability)
    demos = generate_demonstrations(task, 4, seed=11, variability=variability)
    assert [p.index for p in plans] == [0, 1, 2, 3]
    for plan, demo in zip(plans, demos, strict=True):
        np.testing.assert_array_equal(plan.initial_condition, demo.initial_condition)
        np.testing.assert_array_equal(plan.script.right_start, demo.metadata["right_tip_start"])
        np.testing.assert_array_equal(plan.script.left_start, demo.metadata["left_tip_start"])
        assert plan.script.duration == demo.metadata["duration"]
        states = plan.script.states(demo.t)
        np.testing.assert_allclose(states, demo.states, atol=1e-12)
        assert plan.arms == (("right", "left") if demo.states.shape[1] == 6 else ("right",))
        facts = plan.facts(speed=2.0)
        assert facts["played_s"] == pytest.approx(plan.script.duration / 2)
        assert json.loads(json.dumps(facts)) == facts


def test_schedule_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="unknown task"):
        demo_schedule("suturing", 2, 0)
    with pytest.raises(ValueError, match="n_demos"):
        demo_schedule(TASKS[0], 0, 0)
    with pytest.raises(ValueError, match="seed"):
        demo_schedule(TASKS[0], 2, True)


def test_variability_knobs() -> None:
    assert make_variability({}) == Variability()
    v = make_variability({"tremor_amplitude": 0.0, "tremor_band": [9.0, 11.0]})
    assert v.tremor_amplitude == 0.0 and v.tremor_band == (9.0, 11.0)
    with pytest.raises(ValueError, match=r"unknown knob.*wobble"):
        make_variability({"wobble": 1.0})
    with pytest.raises(ValueError, match="tremor_amplitude"):
        make_variability({"tremor_amplitude": 1.0})


# ------------------------------------------------------------------------- sequencer

Slave = Callable[[float, tuple[np.ndarray, np.ndarray] | None], Measured | None]


def ideal_slave(t: float, last: tuple[np.ndarray, np.ndarray] | None) -> Measured | None:
    """Measures exactly the previous tick's targets (nominal tips before any)."""
    right, left = last if last is not None else START
    return Measured(np.array(right), np.array(left))


def run(
    seq: Sequencer, slave: Slave = ideal_slave, until: float = 60.0
) -> list[tuple[float, Output]]:
    """Tick ``seq`` at 200 Hz until done (or ``until`` s); every (t, output)."""
    outputs: list[tuple[float, Output]] = []
    last = None
    t = 0.0
    while t < until:
        out = seq.update(t, slave(t, last))
        outputs.append((t, out))
        last = out.targets
        if out.done:
            break
        t += DT
    return outputs


def events(outputs: list[tuple[float, Output]]) -> list[tuple[float, str, int | None]]:
    return [(t, e.event, e.demo_index) for t, out in outputs for e in out.events]


def test_sequencer_plays_a_whole_session() -> None:
    task = "touch_and_return"
    plans = demo_schedule(task, 2, seed=5)
    seq = Sequencer(task, plans, FAST, session_detail={"seed": 5})
    outputs = run(seq)
    evs = events(outputs)
    assert [(name, i) for _, name, i in evs] == [
        ("session_start", None),
        ("demo_start", 0),
        ("demo_end", 0),
        ("demo_start", 1),
        ("demo_end", 1),
        ("session_end", None),
    ]
    assert outputs[-1][1].done and outputs[-1][1].phase == "done" and outputs[-1][1].fault is None
    assert evs[0][0] >= FAST.start_delay_s
    all_events = [e for _, out in outputs for e in out.events]
    assert json.loads(all_events[0].detail) == {"n_demos": 2, "seed": 5}
    for k, plan in enumerate(plans):
        start_event = all_events[1 + 2 * k]
        assert start_event.task == task
        assert start_event.initial_condition == tuple(plan.initial_condition.tolist())
        facts = json.loads(start_event.detail)
        assert facts["arms"] == ["right"] and facts["duration_s"] == plan.script.duration
        # Played in real time at `speed`: demo_end comes duration / speed after demo_start.
        t_start, t_end = evs[1 + 2 * k][0], evs[2 + 2 * k][0]
        assert t_end - t_start == pytest.approx(plan.script.duration / FAST.speed, abs=2 * DT)
        # The first pose of the demo is the script's start, the last its end.
        first = next(out for t, out in outputs if t == t_start)
        last = next(out for t, out in outputs if t == t_end)
        np.testing.assert_allclose(first.targets[0], plan.script.right_start, atol=1e-12)
        np.testing.assert_allclose(last.targets[0], plan.script.sample(plan.script.duration)[0])
    # The stream of targets is continuous: no jump between ticks (placement included).
    targets = np.array([np.hstack(out.targets) for _, out in outputs])
    assert np.abs(np.diff(targets, axis=0)).max() < 0.01
    # After the end it stays done.
    again = seq.update(outputs[-1][0] + 1.0, None)
    assert again.done and not again.events


def test_sequencer_waits_until_the_slave_is_at_the_start() -> None:
    plans = demo_schedule("looping_single_arm", 1, seed=0)
    start_right = plans[0].script.right_start
    tol = FAST.placement_tolerance
    t_arrive = 1.5  # the slave stays 2 tolerances off the start until then

    def late_slave(t: float, last: tuple[np.ndarray, np.ndarray] | None) -> Measured:
        right, left = last if last is not None else START
        off = 0.0 if t >= t_arrive else 2 * tol
        return Measured(np.array(right) + np.array([off, 0.0, 0.0]), np.array(left))

    outputs = run(Sequencer("looping_single_arm", plans, FAST), late_slave)
    evs = events(outputs)
    t_demo = next(t for t, name, _ in evs if name == "demo_start")
    assert t_arrive <= t_demo < t_arrive + 2 * DT
    t_settle = next(t for t, out in outputs if out.phase == "settle")
    assert t_settle < t_arrive - 0.5
    held = [out for t, out in outputs if t_settle <= t < t_arrive]
    assert all(out.phase == "settle" for out in held)
    assert all(np.array_equal(out.targets[0], start_right) for out in held)
    assert evs[-1][1] == "session_end" and outputs[-1][1].fault is None


def test_sequencer_placement_timeout_is_a_fault() -> None:
    cfg = SequencerConfig(placement_s=0.2, placement_timeout_s=0.5, start_delay_s=0.1)
    plans = demo_schedule("touch_and_return", 2, seed=0)

    def stuck(t: float, last: object) -> Measured:
        return Measured(NOMINAL_RIGHT_TIP.copy(), NOMINAL_LEFT_TIP.copy())

    outputs = run(Sequencer("touch_and_return", plans, cfg), stuck)
    t_fail, out = outputs[-1]
    assert out.done and out.phase == "failed"
    assert out.fault is not None and out.fault.code == "placement_timeout"
    assert "demo 0" in out.fault.detail
    place_end = next(t for t, o in outputs if o.phase == "settle")
    assert t_fail - place_end == pytest.approx(cfg.placement_timeout_s, abs=2 * DT)
    assert [name for _, name, _ in events(outputs)] == ["session_start", "session_end"]
    assert out.events[-1].detail.startswith("aborted: placement_timeout")


def test_sequencer_without_any_slave_state_times_out() -> None:
    cfg = SequencerConfig(placement_timeout_s=0.3, start_delay_s=0.2)
    outputs = run(Sequencer("touch_and_return", demo_schedule("touch_and_return", 1, 0), cfg),
                  lambda t, last: None)  # fmt: skip
    t_fail, out = outputs[-1]
    assert out.fault is not None and out.fault.code == "stale_input"
    assert t_fail == pytest.approx(0.5, abs=2 * DT)
    assert out.targets is None  # nothing was ever published
    assert not events(outputs)  # the session never started


def test_sequencer_can_run_without_a_slave() -> None:
    cfg = SequencerConfig(placement_s=0.2, pause_s=0.0, start_delay_s=0.0, speed=20.0,
                          wait_for_slave=False)  # fmt: skip
    outputs = run(Sequencer("looping_two_arms", demo_schedule("looping_two_arms", 2, 1), cfg),
                  lambda t, last: None)  # fmt: skip
    assert [name for _, name, _ in events(outputs)][-1] == "session_end"
    np.testing.assert_allclose(outputs[0][1].targets[0], NOMINAL_RIGHT_TIP)
    facts = json.loads(
        next(e for _, o in outputs for e in o.events if e.event == "demo_start").detail
    )
    assert facts["arms"] == ["right", "left"]


def _run_with_fault(config: SequencerConfig, clears_on_reset: bool) -> tuple[Sequencer, list]:
    """Play 2 demos against an ideal slave that goes to FAULT 0.1 s into the first demo
    (once), and leaves it on a ``reset`` event when ``clears_on_reset`` (as the real one)."""
    plans = demo_schedule("touch_and_return", 2, seed=0)
    state: dict[str, Any] = {"t_demo": None, "fault": False, "faulted_once": False}
    seq = Sequencer("touch_and_return", plans, config)
    outputs: list[tuple[float, Output]] = []
    last, t = None, 0.0
    while t < 60:
        if state["t_demo"] is not None and t > state["t_demo"] + 0.1 and not state["faulted_once"]:
            state["fault"] = state["faulted_once"] = True
        m = ideal_slave(t, last)
        out = seq.update(t, Measured(m.right, m.left, fault=state["fault"]))
        outputs.append((t, out))
        for e in out.events:
            if e.event == "demo_start" and state["t_demo"] is None:
                state["t_demo"] = t
            if e.event == "reset" and clears_on_reset:
                state["fault"] = False
        last = out.targets
        if out.done:
            break
        t += DT
    return seq, outputs


def test_slave_fault_without_retries_aborts_the_session() -> None:
    _, outputs = _run_with_fault(dataclasses.replace(FAST, fault_retries=0), True)
    out = outputs[-1][1]
    assert out.fault is not None and out.fault.code == "slave_fault"
    names = [name for _, name, _ in events(outputs)]
    assert names == ["session_start", "demo_start", "demo_abort", "session_end"]
    abort = out.events[0]
    plans = demo_schedule("touch_and_return", 2, seed=0)
    assert abort.demo_index == 0 and abort.initial_condition == tuple(plans[0].initial_condition)


def test_transient_slave_fault_resets_and_replays_the_demonstration() -> None:
    seq, outputs = _run_with_fault(FAST, clears_on_reset=True)
    out = outputs[-1][1]
    assert out.fault is None and seq.phase == "done" and seq.retries == 1
    assert [(name, i) for _, name, i in events(outputs)] == [
        ("session_start", None),
        ("demo_start", 0),
        ("demo_abort", 0),
        ("reset", None),
        ("demo_start", 0),  # the same demonstration, placed and played again
        ("demo_end", 0),
        ("demo_start", 1),
        ("demo_end", 1),
        ("session_end", None),
    ]


def test_slave_fault_that_a_reset_does_not_clear_fails_after_the_timeout() -> None:
    _, outputs = _run_with_fault(FAST, clears_on_reset=False)
    out = outputs[-1][1]
    assert out.fault is not None and out.fault.code == "slave_fault"
    assert "still in FAULT" in out.fault.detail
    names = [name for _, name, _ in events(outputs)]
    assert names == ["session_start", "demo_start", "demo_abort", "reset", "session_end"]


def test_abort_closes_a_running_demo_and_session() -> None:
    seq = Sequencer("touch_and_return", demo_schedule("touch_and_return", 1, 0), FAST)
    t = 0.0
    while seq.phase != "play":
        seq.update(t, Measured(*(seq._targets or START)))  # an ideal slave
        t += DT
    closing = seq.abort("SIGINT")
    assert [e.event for e in closing] == ["demo_abort", "session_end"]
    assert "SIGINT" in closing[0].detail and seq.phase == "failed"
    assert seq.abort("again") == []
    assert Sequencer("touch_and_return", demo_schedule("touch_and_return", 1, 0)).abort("x") == []


def test_sequencer_config_is_validated() -> None:
    with pytest.raises(ValueError, match="speed"):
        SequencerConfig(speed=0.0)
    with pytest.raises(ValueError, match="pause_s"):
        SequencerConfig(pause_s=-1.0)
    with pytest.raises(ValueError, match="no demonstration"):
        Sequencer("touch_and_return", [])
