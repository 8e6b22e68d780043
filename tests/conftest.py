"""Shared fixtures: generated and real demonstrations, and runtime planner registration."""

from __future__ import annotations

import os
import sys
import types
from collections.abc import Callable
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest
from hypothesis import settings

import runtime.planning.contract
from runtime.planning import ENTRY_POINT_GROUP, Demonstration, Planner
from runtime.planning.conformance import make_linear_demos

REPO = Path(__file__).resolve().parents[1]

# The default run is reproducible: Hypothesis draws the same examples every time, so CI fails
# only on a change of the code. HYPOTHESIS_PROFILE=explore searches with fresh random seeds
# (and more examples) to find new failing cases.
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", max_examples=300, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture
def linear_demos() -> list[Demonstration]:
    """Eight demos (D = 3, K = 3) depending linearly on the initial condition.

    Each has its own duration (2-3 s), sample rate (50-80 Hz) and jittered sample times;
    see :func:`runtime.planning.conformance.make_linear_demos`.
    """
    return make_linear_demos(n_demos=8, n_dims=3, n_features=3, seed=0, vary_timing=True)


@pytest.fixture(scope="session")
def letters_dir() -> Path:
    """The letters2d directory: ``<repo>/../shared/data/letters2d``, else the test copy."""
    for candidate in (
        REPO.parent / "shared" / "data" / "letters2d",
        REPO / "tests" / "data" / "letters2d",
    ):
        if candidate.is_dir() and any(candidate.glob("*.npz")):
            return candidate
    pytest.skip("letters2d data not found (neither ../shared/data/letters2d nor tests/data)")


RegisterPlanner = Callable[[str, "type[Planner] | str"], None]


@pytest.fixture
def register_planner(monkeypatch: pytest.MonkeyPatch) -> RegisterPlanner:
    """Register extra ``lfd.planners`` entry points for one test, as an installed package would.

    ``register_planner("fake", FakePlanner)`` puts the class into a throw-away module and
    declares ``fake = <module>:FakePlanner``; ``register_planner("bad", "no_such:Thing")``
    declares a raw entry-point value (e.g. one that fails to import).
    """
    extra: list[EntryPoint] = []
    real = runtime.planning.contract.entry_points

    def fake_entry_points(**kwargs: str) -> list[EntryPoint]:
        found = list(real(**kwargs))
        if kwargs.get("group") == ENTRY_POINT_GROUP:
            found.extend(extra)
        return found

    def register(name: str, target: type[Planner] | str) -> None:
        if isinstance(target, str):
            value = target
        else:
            module_name = f"lfd_test_plugin_{name}"
            module = types.ModuleType(module_name)
            setattr(module, target.__name__, target)
            monkeypatch.setitem(sys.modules, module_name, module)
            value = f"{module_name}:{target.__name__}"
        extra.append(EntryPoint(name=name, value=value, group=ENTRY_POINT_GROUP))

    monkeypatch.setattr(runtime.planning.contract, "entry_points", fake_entry_points)
    return register
