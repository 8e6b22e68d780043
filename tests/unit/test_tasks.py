"""Behaviour of the emulated surgeon and the task success checks (sim.tasks)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from runtime.planning import Demonstration
from sim.scene import DEFAULT_SCENE, NOMINAL_RIGHT_TIP
from sim.surgeon import LOOP_BEHIND, LOOP_RADIUS, RIGHT_SHARE, left_frame
from sim.tasks import (
    IC_HALF_RANGE,
    IC_NOMINAL,
    LOOP_TURNS,
    LOOP_TURNS_RANGE,
    NOMINAL_DURATION,
    RETURN_TOLERANCE,
    STATE_DIM,
    TASKS,
    TOUCH_TOLERANCE,
    Variability,
    affine_residual,
    demonstration_success,
    generate_demonstrations,
    loop_depth,
    make_script,
    return_tolerance,
    sample_initial_conditions,
    split_states,
    success_rate,
    task_success,
    winding_turns,
)
from sim.variability import recording_times

SCENE = DEFAULT_SCENE
CONTACT = 2 * SCENE.shaft_radius
LOOPING = ("looping_single_arm", "looping_two_arms")


@pytest.fixture(scope="module")
def demos() -> dict[str, list[Demonstration]]:
    """Five seeds x 9 demonstrations of each task, default variability."""
    return {
        task: [d for seed in range(5) for d in generate_demonstrations(task, 9, seed)]
        for task in TASKS
    }


def only(**knobs: float) -> Variability:
    """The clean script with just the given knobs turned on."""
    return dataclasses.replace(Variability.none(), **knobs)


# -- generated demonstrations ----------------------------------------------------------------
@pytest.mark.parametrize("task", TASKS)
def test_every_generated_demonstration_succeeds_with_margin(task, demos):
    for demo in demos[task]:
        result = demonstration_success(task, demo)
        name = demo.metadata["name"]
        assert result["success"], (name, result)
        if task == "touch_and_return":
            # The touch stops half a millimetre short: inside the 1 mm window, never in contact.
            assert 0.0002 <= result["touch_gap"] <= TOUCH_TOLERANCE - 0.0003, (name, result)
            assert result["min_distance"] >= CONTACT + 0.0002, (name, result)
            assert result["penetration"] == 0.0 and not result["collision"]
            assert result["return_distance"] <= RETURN_TOLERANCE, (name, result)
        else:
            assert abs(abs(result["turns"]) - LOOP_TURNS) < 0.15, (name, result)
            assert -result["insertion"] + 0.02 < result["loop_depth"] < -0.005, (name, result)
            assert result["min_distance"] >= CONTACT + 0.005, (name, result)
            assert not result["collision"]


@pytest.mark.parametrize("task", TASKS)
def test_demonstrations_have_the_documented_shape_and_metadata(task, demos):
    assert success_rate(task, demos[task]) == 1.0
    first = generate_demonstrations(task, n_demos=4, seed=11)
    assert len(first) == 4
    for index, demo in enumerate(first):
        assert demo.n_dims == STATE_DIM[task]
        assert demo.initial_condition.shape == (3,)
        meta = demo.metadata
        assert meta["task"] == task and meta["index"] == index and meta["seed"] == 11
        assert meta["name"] == f"{task}#{index}"
        assert all(isinstance(v, float) for v in meta["left_tip_start"] + meta["right_tip_start"])


@pytest.mark.parametrize("task", TASKS)
def test_initial_condition_is_left_minus_right_at_t0_exactly(task, demos):
    for demo in demos[task]:
        assert demo.t[0] == 0.0
        right0 = np.array(demo.metadata["right_tip_start"])
        left0 = np.array(demo.metadata["left_tip_start"])
        np.testing.assert_array_equal(demo.states[0, :3], right0)
        np.testing.assert_array_equal(demo.initial_condition, left0 - right0)
        if demo.n_dims == 6:
            np.testing.assert_array_equal(demo.states[0, 3:], left0)


@pytest.mark.parametrize("task", TASKS)
def test_tips_stay_in_the_workspace_and_insertion_limits(task, demos):
    low, high = np.array(SCENE.workspace_min), np.array(SCENE.workspace_max)
    for demo in demos[task]:
        right, left = split_states(task, demo.states, demo.initial_condition)
        left = np.broadcast_to(left, right.shape)
        for arm, tips in (("right", right), ("left", left)):
            assert (tips >= low).all() and (tips <= high).all(), (demo.metadata["name"], arm)
            depth = np.linalg.norm(tips - SCENE.port(arm), axis=1)
            assert depth.min() >= SCENE.min_insertion and depth.max() <= SCENE.max_insertion


def test_initial_conditions_cover_the_range_and_right_start_varies_a_few_mm(demos):
    ics = np.array([d.initial_condition for d in demos["touch_and_return"]])
    span = ics.max(axis=0) - ics.min(axis=0)
    assert (span > 1.5 * IC_HALF_RANGE).all()  # the demonstrations cover most of +-range
    starts = np.array([d.metadata["right_tip_start"] for d in demos["touch_and_return"]])
    # The right tip takes RIGHT_SHARE of the change of the initial condition, plus a spread.
    offset = np.abs(starts - (NOMINAL_RIGHT_TIP - RIGHT_SHARE * (ics - IC_NOMINAL)))
    assert offset.max() <= Variability().start_spread + 1e-12
    assert offset.max() > 0.5 * Variability().start_spread


def test_two_arm_task_moves_the_left_tip_a_couple_of_cm(demos):
    for demo in demos["looping_two_arms"]:
        left = demo.states[:, 3:]
        travel = np.linalg.norm(left - left[0], axis=1).max()
        assert 0.01 < travel < 0.03, demo.metadata["name"]


def test_touch_passes_the_same_area_in_opposite_directions():
    script = make_script("touch_and_return", IC_NOMINAL, 0, Variability.none())
    t = np.linspace(0.0, script.duration, 2001)
    right, _ = script.sample(t)
    out, back = right[200], right[-201]  # same phase distance from the start and the end
    np.testing.assert_allclose(out, back, atol=1e-9)
    velocity = np.gradient(right, t, axis=0)
    assert velocity[200] @ velocity[-201] < 0


def test_the_path_adapts_to_the_initial_condition():
    """The loops follow the left shaft: shifting the left tip shifts the loop with it."""
    shift = np.array([0.0, 0.02, 0.0])  # the left tip moves by (1 - RIGHT_SHARE) of it
    centres = []
    for ic in (IC_NOMINAL, IC_NOMINAL + shift):
        script = make_script("looping_single_arm", ic, 0, Variability.none())
        t = np.linspace(0.3, 0.7, 400) * script.duration  # more than one full turn
        right, left = script.sample(t)
        centres.append(0.5 * (right.min(axis=0) + right.max(axis=0)))
        axis = left_frame(left[0])[0]
        rel = right - left
        radial = np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1)
        assert (np.abs(radial - LOOP_RADIUS) < 0.01).all()  # around the shaft it sees
        assert ((rel @ axis) < 0).all()  # behind the left tip
    # The shaft pivots about its port, so the loop moves a bit less than the left tip.
    moved = centres[1] - centres[0]
    assert np.linalg.norm(moved - 0.9 * (1 - RIGHT_SHARE) * shift) < 0.002, moved


def test_determinism_by_seed():
    for task in TASKS:
        a = generate_demonstrations(task, 3, seed=5)
        b = generate_demonstrations(task, 3, seed=5)
        c = generate_demonstrations(task, 3, seed=6)
        for da, db in zip(a, b, strict=True):
            np.testing.assert_array_equal(da.t, db.t)
            np.testing.assert_array_equal(da.states, db.states)
            assert da.metadata == db.metadata
        assert not np.array_equal(a[0].initial_condition, c[0].initial_condition)


# -- success detection ---------------------------------------------------------------------
def circle_around_left_shaft(
    turns: float, radius: float = LOOP_RADIUS, n: int = 600, behind: float = LOOP_BEHIND
):
    """Right tip going ``turns`` times around the static nominal left shaft's axis, centred
    ``behind`` (m) behind its tip (negative: in front of it)."""
    left = NOMINAL_RIGHT_TIP + IC_NOMINAL
    axis, up, side = left_frame(left)
    phi = np.linspace(0.0, 2 * np.pi * turns, n)
    centre = left - behind * axis
    right = centre + radius * (np.cos(phi)[:, None] * up + np.sin(phi)[:, None] * side)
    return right, left


@pytest.mark.parametrize("task", LOOPING)
def test_loop_count_is_detected(task):
    low, high = LOOP_TURNS_RANGE
    for turns, success in ((1.0, False), (1.6, False), (1.8, True), (2.0, True), (2.2, True),
                           (2.4, False), (3.0, False)):  # fmt: skip
        right, left = circle_around_left_shaft(turns)
        result = task_success(task, right, left)
        assert result["turns"] == pytest.approx(turns, abs=1e-6)
        assert result["success"] is success, (turns, result)
        assert (low <= turns <= high) is success
    right, left = circle_around_left_shaft(2.0)
    assert task_success(task, right[::-1], left)["turns"] == pytest.approx(-2.0, abs=1e-6)
    assert task_success(task, right[::-1], left)["success"]


@pytest.mark.parametrize("task", LOOPING)
def test_a_loop_in_front_of_the_tip_fails(task):
    """Two turns around the left shaft's axis line, but in front of its tip: around nothing."""
    for behind, success in ((LOOP_BEHIND, True), (-0.03, False), (-0.05, False)):
        right, left = circle_around_left_shaft(2.0, behind=behind)
        result = task_success(task, right, left)
        assert result["turns"] == pytest.approx(2.0, abs=1e-6)
        assert result["loop_depth"] == pytest.approx(-behind, abs=1e-6)
        assert not result["collision"]
        assert result["success"] is success, (behind, result)


def test_a_loop_behind_the_port_fails():
    right, left = circle_around_left_shaft(2.0, behind=0.2)  # the shaft is about 0.13 m long
    result = task_success("looping_single_arm", right, left)
    assert result["loop_depth"] < -result["insertion"] and not result["success"]


def test_loop_depth_is_nan_without_winding():
    left = NOMINAL_RIGHT_TIP + IC_NOMINAL
    still = np.tile(left + np.array([0.0, 0.0, 0.02]), (5, 1))
    assert np.isnan(loop_depth(still, np.broadcast_to(left, still.shape)))
    assert not task_success("looping_single_arm", still, left)["success"]


def test_single_loop_demonstration_fails():
    """A real demonstration cut after its first turn is not a double loop."""
    demo = generate_demonstrations("looping_single_arm", 1, seed=3)[0]
    right, left = split_states("looping_single_arm", demo.states, demo.initial_condition)
    turns = np.array(
        [
            winding_turns(right[: k + 2], np.broadcast_to(left, right[: k + 2].shape))
            for k in range(0, len(right) - 1, 10)
        ]
    )
    cut = 10 * int(np.argmax(turns > 1.1)) + 2
    result = task_success("looping_single_arm", right[:cut], left)
    assert 1.0 < result["turns"] < 1.5 and not result["success"]


def test_tip_through_the_shaft_is_a_collision():
    right, left = circle_around_left_shaft(2.0, radius=0.002)
    result = task_success("looping_single_arm", right, left)
    assert result["collision"] and not result["success"]
    assert result["min_distance"] <= 0.002 + 1e-9
    assert result["turns"] == pytest.approx(2.0, abs=1e-6)


def test_crossing_shafts_are_a_collision_even_with_the_tip_clear():
    left = NOMINAL_RIGHT_TIP + IC_NOMINAL
    port_r, port_l = SCENE.port("right"), SCENE.port("left")
    on_left_shaft = 0.5 * (port_l + left)
    tip = port_r + 1.1 * (on_left_shaft - port_r)  # the right shaft runs through the left one
    right = np.stack([NOMINAL_RIGHT_TIP, tip])
    result = task_success("looping_single_arm", right, left)
    assert result["min_distance"] < 1e-9 and result["collision"]
    assert result["tip_clearance"] > CONTACT


def touch_track(stop: float, back: float = 1.0, n: int = 400):
    """Right tip reaching towards the left tip up to tip distance ``stop``, then returning
    (``back``: the fraction of the way back it goes)."""
    right0 = NOMINAL_RIGHT_TIP
    left = right0 + IC_NOMINAL
    direction = (right0 - left) / np.linalg.norm(right0 - left)
    target = left + stop * direction
    s = np.sin(np.linspace(0, np.pi, n)) ** 2  # 0 -> 1 -> 0
    s[n // 2 :] = 1 - (1 - s[n // 2 :]) * back
    right = right0 + s[:, None] * (target - right0)
    return right, left


def test_touch_within_a_millimetre_without_contact_succeeds():
    for gap in (0.0001, 0.0005, TOUCH_TOLERANCE - 0.0001):
        result = task_success("touch_and_return", *touch_track(CONTACT + gap))
        assert result["success"] and not result["collision"], (gap, result)
        assert result["touch_gap"] == pytest.approx(gap, abs=1e-5)
        assert result["penetration"] == 0.0


def test_touch_missed_by_more_than_a_millimetre_fails():
    result = task_success("touch_and_return", *touch_track(CONTACT + TOUCH_TOLERANCE + 0.0005))
    assert not result["success"] and result["touch_gap"] > TOUCH_TOLERANCE


@pytest.mark.parametrize("depth", [0.0005, 0.00005])
def test_any_penetration_fails(depth):
    result = task_success("touch_and_return", *touch_track(CONTACT - depth))
    assert not result["success"] and result["collision"]
    assert result["penetration"] == pytest.approx(depth, abs=1e-5)


def test_return_is_measured_against_the_true_start():
    right, left = touch_track(CONTACT + 0.0005)
    assert task_success("touch_and_return", right, left)["success"]
    # A plan that comes back to its own start, which is 1 cm off the true start.
    true_start = right[0] + np.array([0.0, 0.01, 0.0])
    off = task_success("touch_and_return", right, left, right_start=true_start)
    assert not off["success"] and off["return_distance"] == pytest.approx(0.01, abs=1e-9)
    # Stopping 1 cm short of the start on the way back fails too.
    direction = (right[0] - left) / np.linalg.norm(right[0] - left)
    stop = CONTACT + 0.0005
    back = 1.0 - 0.01 / (np.linalg.norm(right[0] - left) - stop)
    short = task_success("touch_and_return", *touch_track(stop, back=back))
    assert short["return_distance"] == pytest.approx(0.01, abs=1e-6) and not short["success"]
    assert direction.shape == (3,)
    # The tolerance is a parameter: the demonstrations' own spread (return_tolerance).
    loose = task_success(
        "touch_and_return", right, left, right_start=true_start, return_tolerance=0.011
    )
    assert loose["success"]


def test_return_tolerance_is_the_demonstrations_largest_return(demos):
    touch = demos["touch_and_return"][:9]
    tol = return_tolerance(touch)
    returns = [np.linalg.norm(d.states[-1] - d.states[0]) for d in touch]
    assert tol == pytest.approx(max(returns))
    assert 0.0005 < tol <= RETURN_TOLERANCE  # a few millimetres, less than 1 cm
    with pytest.raises(ValueError, match="no demonstrations"):
        return_tolerance([])


# -- a surgeon that needs a local model ----------------------------------------------------
@pytest.mark.parametrize(
    ("task", "least_global"),
    [("touch_and_return", 0.0003), ("looping_single_arm", 0.002), ("looping_two_arms", 0.002)],
)
def test_a_global_affine_fit_leaves_a_residual_a_local_one_does_not(task, least_global):
    """Clean scripts (no variability): leave-one-out affine fit over the 9 demonstrated
    initial conditions against an affine fit over a 1 cm neighbourhood of each."""
    for seed in (0, 1):
        r = affine_residual(task, 9, seed, local_radius=0.01)
        assert r["global_mean"] > least_global, r
        assert r["global_mean"] > 3 * r["tremor"], r  # more than the tremor
        assert r["local_mean"] < r["global_mean"] / 10, r  # locally linear
        assert r["local_max"] < 0.001, r
        assert r["spread"] > 0.01, r  # the initial condition matters: cm-scale spread
        assert len(r["global_errors"]) == len(r["local_errors"]) == 9


def test_affine_residual_of_an_affine_map_is_zero():
    """A path that is exactly affine in the initial condition leaves no residual: the test
    above measures the surgeon, not the fit."""
    from sim import tasks

    ics = tasks.demonstration_initial_conditions("touch_and_return", 9, 0)
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(3, 30)), rng.normal(size=30)
    y = ics @ a + b
    for k in range(9):
        others = np.arange(9) != k
        predicted = tasks._affine_prediction(ics[others], y[others], ics[k])
        np.testing.assert_allclose(predicted, y[k], atol=1e-10)


def test_static_left_tip_may_be_given_as_one_point():
    demo = generate_demonstrations("touch_and_return", 1, seed=2)[0]
    right, left = split_states("touch_and_return", demo.states, demo.initial_condition)
    assert left.shape == (3,)
    tiled = np.tile(left, (len(right), 1))
    assert task_success("touch_and_return", right, left) == task_success(
        "touch_and_return", right, tiled
    )


@pytest.mark.parametrize(
    ("right", "left", "match"),
    [
        (np.zeros((5, 2)), np.zeros(3), "right must have shape"),
        (np.zeros((1, 3)), np.zeros(3), "N >= 2"),
        (np.zeros((5, 3)), np.zeros((4, 3)), "left must have shape"),
        (np.full((5, 3), np.nan), np.zeros(3), "NaN"),
    ],
)
def test_task_success_rejects_bad_arrays(right, left, match):
    with pytest.raises(ValueError, match=match):
        task_success("looping_single_arm", right, left)


# -- split_states ----------------------------------------------------------------------------
def test_split_states_uses_the_planned_start_or_the_given_one():
    states = np.array([[0.04, 0.0, 0.02], [0.03, 0.0, 0.02]])
    ic = np.array([-0.07, 0.01, -0.03])
    right, left = split_states("looping_single_arm", states, ic)
    np.testing.assert_array_equal(right, states)
    np.testing.assert_allclose(left, states[0] + ic)
    start = np.array([0.041, 0.0, 0.02])
    _, left2 = split_states("looping_single_arm", states, ic, right_start=start)
    np.testing.assert_allclose(left2, start + ic)
    both = np.hstack([states, states - 0.05])
    right6, left6 = split_states("looping_two_arms", both, ic)
    np.testing.assert_array_equal(right6, states)
    np.testing.assert_array_equal(left6, states - 0.05)
    with pytest.raises(ValueError, match=r"\(N, 6\)"):
        split_states("looping_two_arms", states, ic)
    with pytest.raises(ValueError, match="initial_condition"):
        split_states("touch_and_return", states, [1.0, 2.0])


# -- the script ------------------------------------------------------------------------------
@pytest.mark.parametrize("task", TASKS)
def test_script_sampling_shapes_and_clamping(task):
    script = make_script(task, IC_NOMINAL, np.random.default_rng(1))
    right, left = script.sample(0.0)
    assert right.shape == (3,) and left.shape == (3,)
    np.testing.assert_array_equal(right, script.right_start)
    np.testing.assert_array_equal(left, script.left_start)
    np.testing.assert_array_equal(script.initial_condition, script.left_start - script.right_start)
    t = np.array([-1.0, 0.0, 1.0, script.duration, script.duration + 5.0])
    right, left = script.sample(t)
    assert right.shape == (5, 3) and left.shape == (5, 3)
    np.testing.assert_array_equal(right[0], right[1])
    np.testing.assert_array_equal(right[3], right[4])
    np.testing.assert_array_equal(script.sample(1.0)[0], right[2])


def test_script_accepts_a_given_right_start_and_rejects_bad_starts():
    start = NOMINAL_RIGHT_TIP + np.array([0.001, -0.002, 0.0])
    script = make_script("touch_and_return", IC_NOMINAL, 0, right_start=start)
    np.testing.assert_array_equal(script.right_start, start)
    np.testing.assert_allclose(script.left_start, start + IC_NOMINAL)
    with pytest.raises(ValueError, match=r"left tip .* outside the workspace"):
        make_script("touch_and_return", [-0.3, 0.0, 0.0], 0, right_start=NOMINAL_RIGHT_TIP)
    with pytest.raises(ValueError, match=r"right tip .* outside the workspace"):
        make_script("touch_and_return", [-0.3, 0.0, 0.0], 0)  # the right tip takes half
    with pytest.raises(ValueError, match=r"initial_condition: expected shape \(3,\)"):
        make_script("touch_and_return", [0.1, 0.2], 0)
    with pytest.raises(ValueError, match="NaN"):
        make_script("touch_and_return", [np.nan, 0.0, 0.0], 0)
    with pytest.raises(ValueError, match="left shaft axis"):
        # right tip started on the left shaft's axis: the loops cannot be anchored
        left = np.array([-0.03, 0.0, -0.01])
        on_axis = left + 0.07 * left_frame(left)[0]
        make_script("looping_single_arm", left - on_axis, 0, right_start=on_axis)


@pytest.mark.parametrize(
    "call",
    [
        lambda: generate_demonstrations("knot_tying"),
        lambda: make_script("knot_tying", IC_NOMINAL, 0),
        lambda: sample_initial_conditions("knot_tying", 3, 0),
        lambda: task_success("knot_tying", np.zeros((3, 3)), np.zeros(3)),
        lambda: split_states("knot_tying", np.zeros((3, 3)), np.zeros(3)),
    ],
)
def test_unknown_task_error_names_the_known_tasks(call):
    with pytest.raises(ValueError, match="unknown task 'knot_tying'") as info:
        call()
    for task in TASKS:
        assert task in str(info.value)


def test_bad_arguments_give_clear_errors():
    with pytest.raises(ValueError, match="n_demos"):
        generate_demonstrations("touch_and_return", n_demos=0)
    with pytest.raises(ValueError, match="seed"):
        generate_demonstrations("touch_and_return", seed=1.5)
    with pytest.raises(ValueError, match="rng"):
        make_script("touch_and_return", IC_NOMINAL, "seed")
    with pytest.raises(ValueError, match=r"Variability\.tremor_amplitude"):
        Variability(tremor_amplitude=-1.0)
    with pytest.raises(ValueError, match=r"Variability\.speed_variation"):
        Variability(speed_variation=1.0)
    with pytest.raises(ValueError, match=r"Variability\.tremor_band"):
        Variability(tremor_band=(12.0, 8.0))


def test_latin_hypercube_uses_every_stratum_once():
    n = 9
    ics = sample_initial_conditions("touch_and_return", n, np.random.default_rng(4))
    unit = (ics - IC_NOMINAL + IC_HALF_RANGE) / (2 * IC_HALF_RANGE)
    for axis in range(3):
        assert sorted(np.floor(unit[:, axis] * n).astype(int)) == list(range(n))
    again = sample_initial_conditions("touch_and_return", n, np.random.default_rng(4))
    np.testing.assert_array_equal(ics, again)


# -- variability knobs ---------------------------------------------------------------------
TREMOR_SEEDS = range(6)


def test_clean_script_is_the_nominal_one():
    for task in TASKS:
        a = make_script(task, IC_NOMINAL, 1, Variability.none())
        b = make_script(task, IC_NOMINAL, 2, Variability.none())
        assert a.duration == b.duration == NOMINAL_DURATION[task]
        t = np.linspace(0, a.duration, 300)
        np.testing.assert_allclose(a.sample(t)[0], b.sample(t)[0], atol=1e-12)
        np.testing.assert_allclose(a.phase(t), t / a.duration, atol=1e-12)


def test_duration_spread():
    durations = np.array(
        [
            make_script("looping_single_arm", IC_NOMINAL, s, only(duration_spread=0.3)).duration
            for s in range(60)
        ]
    )
    ratio = durations / NOMINAL_DURATION["looping_single_arm"]
    assert ratio.min() >= 0.7 and ratio.max() <= 1.3
    assert ratio.max() - ratio.min() > 0.4  # it does spread over most of +-30 %


def test_time_warp_is_monotone_and_bounded():
    for seed in range(20):
        script = make_script("touch_and_return", IC_NOMINAL, seed, only(speed_variation=0.3))
        t = np.linspace(0, script.duration, 4001)
        u = script.phase(t)
        assert u[0] == 0.0 and u[-1] == pytest.approx(1.0, abs=1e-12)
        rate = np.diff(u) / np.diff(t / script.duration)
        assert rate.min() > 0.69 and rate.max() < 1.31
        assert np.abs(u - t / script.duration).max() > 1e-3  # the speed is not uniform
        clean = make_script("touch_and_return", IC_NOMINAL, seed, only(speed_variation=0.0))
        np.testing.assert_allclose(clean.phase(t), t / clean.duration, atol=1e-12)


def test_spatial_deviation_is_smooth_a_few_mm_and_zero_at_start():
    for task in TASKS:
        for seed in range(5):
            knob = make_script(task, IC_NOMINAL, seed, only(spatial_deviation=0.0015))
            clean = make_script(task, IC_NOMINAL, seed, Variability.none())
            t = np.linspace(0, clean.duration, 1001)
            diff = knob.states(t) - clean.states(t)
            size = np.linalg.norm(diff[:, :3], axis=1)
            assert size[0] == 0.0
            assert 0.0005 < size.max() < 0.008, (task, seed, size.max())
            # Smooth: nearly all of its power is below 3 Hz (the tremor lives at 8-12 Hz).
            window = np.hanning(len(t))[:, None]
            spectrum = np.abs(np.fft.rfft(diff * window, axis=0)) ** 2
            freq = np.fft.rfftfreq(len(t), d=t[1] - t[0])
            assert spectrum[freq < 3.0].sum() > 0.999 * spectrum.sum()


def tremor_of(seed: int, amplitude: float = 0.0001, rate: float = 500.0):
    knob = make_script("looping_single_arm", IC_NOMINAL, seed, only(tremor_amplitude=amplitude))
    clean = make_script("looping_single_arm", IC_NOMINAL, seed, Variability.none())
    t = np.arange(0.0, clean.duration, 1.0 / rate)
    return t, knob.sample(t)[0] - clean.sample(t)[0]


def test_tremor_is_in_the_8_to_12_hz_band_and_sub_millimetre():
    for seed in TREMOR_SEEDS:
        t, tremor = tremor_of(seed)
        assert np.abs(tremor[0]).max() == 0.0
        steady = tremor[t > 0.5]
        rms = np.sqrt((steady**2).mean(axis=0))
        assert ((rms > 0.00005) & (rms < 0.0002)).all(), rms
        assert np.abs(tremor).max() < 0.001
        spectrum = np.abs(np.fft.rfft(steady * np.hanning(len(steady))[:, None], axis=0)) ** 2
        freq = np.fft.rfftfreq(len(steady), d=t[1] - t[0])
        band = (freq >= 8.0) & (freq <= 12.0)
        share = spectrum[band].sum(axis=0) / spectrum.sum(axis=0)
        assert (share > 0.95).all(), share


def test_tremor_knob_off_removes_it():
    _, tremor = tremor_of(0, amplitude=0.0)
    assert np.abs(tremor).max() == 0.0


def test_start_spread():
    starts = np.array(
        [
            make_script("touch_and_return", IC_NOMINAL, s, only(start_spread=0.003)).right_start
            for s in range(30)
        ]
    )
    offset = starts - NOMINAL_RIGHT_TIP
    assert np.abs(offset).max() <= 0.003 and np.abs(offset).max() > 0.002
    clean = make_script("touch_and_return", IC_NOMINAL, 0, only(start_spread=0.0))
    np.testing.assert_array_equal(clean.right_start, NOMINAL_RIGHT_TIP)


def test_sample_rate_and_timestamp_jitter():
    rng = np.random.default_rng(0)
    rates = []
    for _ in range(30):
        t = recording_times(4.0, rng, only(sample_rate_spread=0.1))
        steps = np.diff(t)
        np.testing.assert_allclose(steps, steps[0], rtol=1e-9)  # no jitter: uniform
        rates.append(1.0 / steps[0])
        assert t[0] == 0.0 and t[-1] == 4.0
    assert min(rates) > 89.0 and max(rates) < 111.0 and max(rates) - min(rates) > 10.0
    t = recording_times(4.0, rng, only(timestamp_jitter=0.1))
    steps = np.diff(t)
    assert (steps > 0).all() and steps.std() > 0.05 * 0.01
    assert len(t) == 401  # 100 Hz exactly without the rate spread
    demo = generate_demonstrations("touch_and_return", 1, 0, only(sample_rate=250.0))[0]
    assert 1.0 / np.diff(demo.t).mean() == pytest.approx(250.0, rel=0.01)


def test_knobs_are_independent_streams():
    """Changing one knob leaves the effects of the others unchanged for the same seed."""
    base = Variability()
    a = make_script("looping_two_arms", IC_NOMINAL, 9, base)
    b = make_script(
        "looping_two_arms", IC_NOMINAL, 9, dataclasses.replace(base, tremor_amplitude=0.0)
    )
    assert a.duration == b.duration
    np.testing.assert_array_equal(a.right_start, b.right_start)
    t = np.linspace(0, a.duration, 500)
    np.testing.assert_array_equal(a.phase(t), b.phase(t))
    gap = np.abs(a.states(t) - b.states(t)).max()
    assert 0.0 < gap < 0.001  # only the tremor differs


@pytest.mark.parametrize("task", TASKS)
def test_tabulated_script_is_the_script_within_a_tenth_of_a_micrometre(task: str) -> None:
    """What the master plays one tick at a time: the script on a 1 ms grid, interpolated."""
    script = make_script(task, IC_NOMINAL, 3, Variability())
    table = script.tabulated()
    times = np.random.default_rng(1).uniform(0.0, script.duration, 400)
    for t in [0.0, script.duration, 0.25, 0.2505, *times]:
        for got, exact in zip(table.sample(t), script.sample(t), strict=True):
            assert np.abs(got - exact).max() < 1e-7, (task, t)
    # Clamped outside [0, duration], as the script is; exact at both ends.
    for t, end in ((-1.0, 0.0), (script.duration + 5.0, script.duration)):
        for got, exact in zip(table.sample(t), script.sample(end), strict=True):
            np.testing.assert_array_equal(got, exact)
    with pytest.raises(ValueError, match="dt must be positive"):
        script.tabulated(0.0)
