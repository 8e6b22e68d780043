"""Planning: the planner contract and registry, conformance checks, metrics, evaluation, datasets.

Pure numpy/scipy: imports nothing else of ``runtime`` (the lowest layer, beside
:mod:`runtime.control`). Modules: :mod:`~runtime.planning.contract` (``Demonstration``,
``Trajectory``, ``Planner``, the entry-point registry), :mod:`~runtime.planning.conformance`,
:mod:`~runtime.planning.metrics`, :mod:`~runtime.planning.evaluation`,
:mod:`~runtime.planning.datasets`, :mod:`~runtime.planning.service` (the planner node's core:
a model per task, coverage, live swaps), :mod:`~runtime.planning.providers` (generated
demonstrations through ``lfd.demos``). The contract's public names are importable from here.
"""

from runtime.planning.contract import (
    ENTRY_POINT_GROUP,
    MAX_STEPS,
    MODEL_FORMAT,
    MODEL_FORMAT_VERSION,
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
    parse_param,
    parse_planner_params,
    regularised_inverse,
    resample_normalised,
    validate_demonstrations,
)

__all__ = [
    "ENTRY_POINT_GROUP",
    "MAX_STEPS",
    "MODEL_FORMAT",
    "MODEL_FORMAT_VERSION",
    "Demonstration",
    "NotFittedError",
    "Planner",
    "PlanningError",
    "Trajectory",
    "available_planners",
    "broken_planners",
    "check_number",
    "describe_planners",
    "get_planner",
    "normalised_phase",
    "parse_param",
    "parse_planner_params",
    "regularised_inverse",
    "resample_normalised",
    "validate_demonstrations",
]
