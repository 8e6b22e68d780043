"""The conformance check every registered planner must pass.

``check_planner(name)`` builds the planner through the registry and checks the contract of
:mod:`runtime.planning` on a generated data set: scikit-learn behaviour (``fit`` returns
``self``, ``plan`` before ``fit`` raises :class:`NotFittedError`, ``plan`` is deterministic
and pure), output shapes, input validation, the ``.npz`` save/load round trip, and that a
training demonstration is reproduced from its own initial condition.

It returns the list of failures (empty when the planner conforms) instead of stopping at the
first one, so a test can show every problem at once::

    assert check_planner("promp") == []

A planner that declares ``uses_initial_condition = False`` (a baseline such as the mean) is
checked instead to plan the same from every query, within the tolerance of the
time-normalised mean of the demonstrations.

The reproduction check uses :func:`make_linear_demos`: trajectories that depend linearly on
the initial condition, with the same shape in normalised time (varied durations and sample
rates, offsets orthogonal to the motion), so every sensible planner, including one that
aligns demonstrations with DTW, reproduces them.
"""

from __future__ import annotations

import copy
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from runtime.planning import (
    Demonstration,
    NotFittedError,
    Planner,
    PlanningError,
    Trajectory,
    get_planner,
)

#: Default tolerance of the reproduction check: RMS error / RMS spread of the demos.
REPRODUCTION_RTOL = 0.1
#: Tolerance of the save/load round trip (np.allclose).
ROUND_TRIP_RTOL = 1e-9


def make_linear_demos(
    n_demos: int = 8,
    n_dims: int = 3,
    n_features: int = 3,
    seed: int = 0,
    vary_timing: bool = True,
) -> list[Demonstration]:
    """Demonstrations whose states depend linearly on the initial condition.

    In normalised time s in [0, 1] every demonstration follows the same curve in the first
    two state dimensions (three quarters of a circle of radius 0.02 m around (0.05, 0));
    the other dimensions hold the constant offset ``0.01 + A (xi_ini - xi_0)`` with a fixed
    random matrix A, orthogonal to the motion, so a time alignment by DTW is the identity.

    Parameters
    ----------
    n_demos : int
        Number of demonstrations M.
    n_dims : int
        State dimension D (>= 3).
    n_features : int
        Length K of the initial condition (>= 1).
    seed : int
        Seed of the random initial conditions, A and the timing.
    vary_timing : bool
        When true, each demonstration has its own duration (2-3 s) and sample rate
        (50-80 Hz) with jittered sample times; otherwise all have 2.5 s at 60 Hz.

    Returns
    -------
    demos : list of Demonstration
        ``t`` of shape (T_j,), ``states`` of shape (T_j, D), ``initial_condition`` of shape
        (K,) in metres (xi_0 = (0.03, 0, ...) plus up to +-0.01 m), ``metadata`` with
        ``index``, ``name`` and ``seed``.
    """
    if n_dims < 3:
        raise ValueError(f"n_dims: need at least 3 (2 for the motion, 1 offset), got {n_dims}")
    if n_features < 1 or n_demos < 1:
        raise ValueError(f"n_features and n_demos must be >= 1, got {n_features}, {n_demos}")
    rng = np.random.default_rng(seed)
    xi_0 = np.zeros(n_features)
    xi_0[0] = 0.03
    gain = rng.uniform(-1.0, 1.0, (n_dims - 2, n_features))
    demos = []
    for j in range(n_demos):
        xi = xi_0 + rng.uniform(-0.01, 0.01, n_features)
        t = _sample_times(rng, vary_timing)
        s = (t - t[0]) / (t[-1] - t[0])
        angle = 1.5 * np.pi * s
        motion = np.column_stack([0.05 + 0.02 * np.cos(angle), 0.02 * np.sin(angle)])
        offset = 0.01 + gain @ (xi - xi_0)
        states = np.column_stack([motion, np.broadcast_to(offset, (t.shape[0], n_dims - 2))])
        meta = {"index": j, "name": f"linear[{j}]", "seed": seed}
        demos.append(Demonstration(t=t, states=states, initial_condition=xi, metadata=meta))
    return demos


def _sample_times(rng: np.random.Generator, vary_timing: bool) -> np.ndarray:
    """Strictly increasing sample times of one demonstration, starting at a random offset."""
    if not vary_timing:
        return np.arange(150) / 60.0
    duration, rate = rng.uniform(2.0, 3.0), rng.uniform(50.0, 80.0)
    n = round(duration * rate) + 1
    t = np.linspace(0.0, duration, n)
    t[1:-1] += rng.uniform(-0.2, 0.2, n - 2) / rate  # jitter < half a step keeps t increasing
    return t + rng.uniform(0.0, 5.0)


def reproduction_error(planner: Planner, demos: Sequence[Demonstration]) -> float:
    """Worst ratio over ``demos`` of RMS(plan - demo) to the RMS spread of the demos.

    Each plan (from the demonstration's own initial condition) is compared with the
    demonstration interpolated at the plan's normalised times ``times / times[-1]``; the
    spread is the RMS distance of the time-normalised demonstrations from their mean.
    """
    n = 200
    grid = np.linspace(0.0, 1.0, n)
    resampled = np.stack([_at_phase(d, grid) for d in demos])
    spread = float(np.sqrt(np.mean(np.sum((resampled - resampled.mean(axis=0)) ** 2, axis=2))))
    worst = 0.0
    for demo in demos:
        traj = planner.plan(demo.initial_condition)
        phase = (traj.times - traj.times[0]) / (traj.times[-1] - traj.times[0])
        err = np.sqrt(np.mean(np.sum((traj.states - _at_phase(demo, phase)) ** 2, axis=1)))
        worst = max(worst, float(err) / spread)
    return worst


def _at_phase(demo: Demonstration, phase: np.ndarray) -> np.ndarray:
    """The demonstration's states at normalised times ``phase`` (N,), shape (N, D)."""
    s = (demo.t - demo.t[0]) / demo.duration
    return np.column_stack([np.interp(phase, s, demo.states[:, d]) for d in range(demo.n_dims)])


# -- the check ------------------------------------------------------------------------------
def check_planner(
    name: str,
    demos: Sequence[Demonstration] | None = None,
    *,
    reproduction_rtol: float = REPRODUCTION_RTOL,
    **params: Any,
) -> list[str]:
    """Check that the registered planner ``name`` honours the planner contract.

    Parameters
    ----------
    name : str
        Registry name of the planner.
    demos : list of Demonstration, optional
        Training set for the generic checks (default: :func:`make_linear_demos`). The
        reproduction check always uses :func:`make_linear_demos`, where reproduction is
        well defined.
    reproduction_rtol : float
        Tolerance of the reproduction check (RMS error relative to the demos' spread).
    **params
        Parameters passed to :func:`runtime.planning.get_planner`.

    Returns
    -------
    failures : list of str
        One line per failed check, naming the check; empty when the planner conforms.
    """
    failures: list[str] = []
    try:
        factory = _factory(name, params)
        factory()
    except Exception as exc:
        return [f"construct: get_planner({name!r}, **{params!r}) raised {_describe(exc)}"]
    linear = make_linear_demos()
    train = list(demos) if demos is not None else linear
    checks: list[tuple[str, Callable[[], list[str]]]] = [
        ("params", lambda: _check_params(name, factory)),
        ("not fitted", lambda: _check_not_fitted(factory, train)),
        ("fit", lambda: _check_fit(factory, train)),
        ("output", lambda: _check_output(factory, train, params)),
        ("determinism", lambda: _check_determinism(factory, train)),
        ("purity", lambda: _check_purity(factory, train)),
        ("bad query", lambda: _check_bad_query(factory, train)),
        ("bad demos", lambda: _check_bad_demos(factory, train)),
        ("save/load", lambda: _check_round_trip(factory, train)),
        ("reproduction", lambda: _check_reproduction(factory, linear, reproduction_rtol)),
    ]
    for label, check in checks:
        try:
            failures.extend(f"{label}: {msg}" for msg in check())
        except Exception as exc:
            failures.append(f"{label}: raised {_describe(exc)}")
    return failures


def _factory(name: str, params: dict[str, Any]) -> Callable[[], Planner]:
    return lambda: get_planner(name, **params)


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _check_params(name: str, factory: Callable[[], Planner]) -> list[str]:
    planner = factory()
    out = []
    if planner.name != name:
        out.append(f"class attribute name is {planner.name!r}, registered as {name!r}")
    params = planner.get_params()
    if set(params) != set(type(planner).param_defaults()):
        out.append("get_params() keys differ from the constructor's parameters")
    clone = get_planner(name, **params)
    if clone.get_params() != params:
        out.append("get_planner(name, **get_params()) does not rebuild the same parameters")
    if planner.learned_state():
        out.append(f"__init__ sets learned attributes {sorted(planner.learned_state())}")
    return out


def _check_not_fitted(factory: Callable[[], Planner], train: Sequence[Demonstration]) -> list[str]:
    try:
        factory().plan(train[0].initial_condition)
    except NotFittedError:
        return []
    except Exception as exc:
        return [f"plan before fit raised {_describe(exc)}, expected NotFittedError"]
    return ["plan before fit returned instead of raising NotFittedError"]


def _check_fit(factory: Callable[[], Planner], train: Sequence[Demonstration]) -> list[str]:
    before = [(d.t.copy(), d.states.copy(), d.initial_condition.copy()) for d in train]
    planner = factory()
    out = []
    if planner.fit(train) is not planner:
        out.append("fit did not return self")
    if not planner.is_fitted:
        out.append("fit set no learned attribute (trailing underscore)")
    for j, (d, (t, x, ic)) in enumerate(zip(train, before, strict=True)):
        if not (np.array_equal(d.t, t) and np.array_equal(d.states, x)):
            out.append(f"fit modified demos[{j}]")
        elif not np.array_equal(d.initial_condition, ic):
            out.append(f"fit modified demos[{j}].initial_condition")
    return out


def _check_output(
    factory: Callable[[], Planner], train: Sequence[Demonstration], params: dict[str, Any]
) -> list[str]:
    planner = factory().fit(train)
    traj = planner.plan(np.mean([d.initial_condition for d in train], axis=0))
    out = []
    if not isinstance(traj, Trajectory):
        return [f"plan returned {type(traj).__name__}, expected Trajectory"]
    n, d = traj.states.shape
    if d != train[0].n_dims:
        out.append(f"states have {d} columns, the demos {train[0].n_dims}")
    n_steps = planner.get_params().get("n_steps")
    if n_steps is not None and n != n_steps:
        out.append(f"plan has {n} steps, n_steps = {n_steps}")
    if traj.times[0] < 0:
        out.append(f"times start at {traj.times[0]} < 0")
    if not isinstance(traj.diagnostics, dict) or "plan_ms" not in traj.diagnostics:
        out.append("diagnostics has no plan_ms")
    elif not (np.isfinite(traj.diagnostics["plan_ms"]) and traj.diagnostics["plan_ms"] >= 0):
        out.append(f"diagnostics plan_ms = {traj.diagnostics['plan_ms']!r}")
    return out


def _same_plan(a: Trajectory, b: Trajectory) -> bool:
    return np.array_equal(a.times, b.times) and np.array_equal(a.states, b.states)


def _check_determinism(factory: Callable[[], Planner], train: Sequence[Demonstration]) -> list[str]:
    query = train[-1].initial_condition
    first = factory().fit(train)
    plan_a, plan_b = first.plan(query), first.plan(query)
    out = []
    if not _same_plan(plan_a, plan_b):
        out.append("two plan() calls from the same query differ")
    if not _same_plan(plan_a, factory().fit(train).plan(query)):
        out.append("two planners fitted on the same demos plan differently")
    if not _same_plan(plan_a, first.fit(train).plan(query)):
        out.append("refitting the same planner changes its plan")
    return out


def _snapshot(state: dict[str, Any]) -> dict[str, Any]:
    return copy.deepcopy(state)


def _same_state(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    changed = []
    for key in sorted(set(a) | set(b)):
        if key not in a or key not in b or not _equal(a[key], b[key]):
            changed.append(key)
    return changed


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and isinstance(b, np.ndarray)
            and a.shape == b.shape
            and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
        )
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    return bool(a == b)


def _check_purity(factory: Callable[[], Planner], train: Sequence[Demonstration]) -> list[str]:
    planner = factory().fit(train)
    before = _snapshot(planner.learned_state())
    queries = [d.initial_condition for d in train[:3]]
    plans = [planner.plan(q) for q in queries]
    out = []
    changed = _same_state(before, planner.learned_state())
    if changed:
        out.append(f"plan changed learned state {changed}")
    reference = planner.plan(queries[0])
    expected = (reference.times.copy(), reference.states.copy())
    reference.states[...] = 0.0
    reference.times[...] = 0.0
    for value in reference.diagnostics.values():
        if isinstance(value, np.ndarray) and value.dtype.kind == "f":
            value[...] = 0.0
    again = planner.plan(queries[0])
    if not (np.array_equal(again.times, expected[0]) and np.array_equal(again.states, expected[1])):
        out.append("editing a returned trajectory in place changes later plans (shared arrays)")
    if not _same_plan(plans[0], again):
        out.append("the plan changed after other queries")
    return out


def _check_bad_query(factory: Callable[[], Planner], train: Sequence[Demonstration]) -> list[str]:
    planner = factory().fit(train)
    k = train[0].initial_condition.shape[0]
    bad = {
        f"length {k + 1}": np.zeros(k + 1),
        "NaN": np.full(k, np.nan),
        "2-D": np.zeros((1, k)),
    }
    if k > 1:
        bad[f"length {k - 1}"] = np.zeros(k - 1)
    out = []
    for label, query in bad.items():
        try:
            planner.plan(query)
        except PlanningError:
            continue
        except Exception as exc:
            out.append(f"{label} query raised {_describe(exc)}, expected PlanningError")
        else:
            out.append(f"{label} query was accepted, expected PlanningError")
    return out


def _check_bad_demos(factory: Callable[[], Planner], train: Sequence[Demonstration]) -> list[str]:
    d0 = train[0]
    other = Demonstration(d0.t, np.hstack([d0.states, d0.states[:, :1]]), d0.initial_condition)
    bad: dict[str, Any] = {
        "an empty list": [],
        "a list of arrays": [d.states for d in train],
        "demos of different dimensions": [d0, other],
    }
    out = []
    for label, demos in bad.items():
        try:
            factory().fit(demos)
        except PlanningError:
            continue
        except Exception as exc:
            out.append(f"fit on {label} raised {_describe(exc)}, expected PlanningError")
        else:
            out.append(f"fit on {label} was accepted, expected PlanningError")
    return out


def _check_round_trip(factory: Callable[[], Planner], train: Sequence[Demonstration]) -> list[str]:
    planner = factory().fit(train)
    query = train[0].initial_condition
    expected = planner.plan(query)
    out = []
    with tempfile.TemporaryDirectory(prefix="lfd-conformance-") as tmp:
        try:
            factory().save(Path(tmp) / "unfitted")
        except NotFittedError:
            pass
        except Exception as exc:
            out.append(f"save before fit raised {_describe(exc)}, expected NotFittedError")
        else:
            out.append("save before fit was accepted, expected NotFittedError")
        path = planner.save(Path(tmp) / "model")
        loaded = Planner.load(path)
    if type(loaded) is not type(planner):
        return [*out, f"load built {type(loaded).__name__}, saved {type(planner).__name__}"]
    if loaded.get_params() != planner.get_params():
        out.append("load changed the parameters")
    got = loaded.plan(query)
    same = got.states.shape == expected.states.shape and got.times.shape == expected.times.shape
    atol = ROUND_TRIP_RTOL * float(np.max(np.abs(expected.states)))
    if not (
        same
        and np.allclose(got.states, expected.states, rtol=ROUND_TRIP_RTOL, atol=atol)
        and np.allclose(got.times, expected.times, rtol=ROUND_TRIP_RTOL, atol=0.0)
    ):
        out.append("the loaded planner plans differently from the saved one")
    return out


def _check_reproduction(
    factory: Callable[[], Planner], linear: Sequence[Demonstration], rtol: float
) -> list[str]:
    planner = factory().fit(linear)
    if not type(planner).uses_initial_condition:
        return _check_central(planner, linear, rtol)
    ratio = reproduction_error(planner, linear)
    if ratio > rtol:
        return [
            f"a training demonstration planned from its own initial condition is off by "
            f"{ratio:.3g} of the demos' RMS spread (tolerance {rtol:g})"
        ]
    return []


def _check_central(planner: Planner, demos: Sequence[Demonstration], rtol: float) -> list[str]:
    """A planner ignoring the query: the same plan from every query, near the demos' mean."""
    plans = [planner.plan(d.initial_condition) for d in demos[:3]]
    if not all(_same_plan(plans[0], p) for p in plans[1:]):
        return ["declares uses_initial_condition = False but plans differ between queries"]
    traj = plans[0]
    phase = (traj.times - traj.times[0]) / (traj.times[-1] - traj.times[0])
    at = np.stack([_at_phase(d, phase) for d in demos])
    mean = at.mean(axis=0)
    spread = float(np.sqrt(np.mean(np.sum((at - mean) ** 2, axis=2))))
    ratio = float(np.sqrt(np.mean(np.sum((traj.states - mean) ** 2, axis=1)))) / spread
    if ratio > rtol:
        return [
            f"declares uses_initial_condition = False, but its plan is off the demos' mean by "
            f"{ratio:.3g} of their RMS spread (tolerance {rtol:g})"
        ]
    return []
