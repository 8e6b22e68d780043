"""The planner of Osa et al.: DTW time normalisation and LWR over the initial conditions.

Modules, one concept each:

- :mod:`.dtw`: dynamic time warping with the step pattern of eq. 6 (eqs. 5-6);
- :mod:`.kalman`: the Kalman (RTS) smoother of the reference trajectory (eqs. 1-4);
- :mod:`.alignment`: Algorithm 1, steps 1-3 (time maps, reference, DTW, iteration);
- :mod:`.lwr`: the box kernel, weighted statistics and conditional expectation (eqs. 7-11);
- :mod:`.tuning`: leave-one-out choice of the kernel radius d and the regularisation;
- :mod:`.planner`: :class:`DTWLWRPlanner`, registered as the ``dtw_lwr`` planner, and
  :class:`LiteralDTWLWRPlanner` (``dtw_lwr_literal``: every deviation from the paper off).
"""

from .alignment import Alignment, align
from .dtw import dtw
from .kalman import SmootherResult, kalman_smoother, noise_from_bandwidth
from .lwr import box_kernel, conditional_expectation, lwr_statistics, lwr_weights
from .planner import DTWLWRPlanner, LiteralDTWLWRPlanner
from .tuning import CVResult, cross_validate, diameter_radius, radius_grid

__all__ = [
    "Alignment",
    "CVResult",
    "DTWLWRPlanner",
    "LiteralDTWLWRPlanner",
    "SmootherResult",
    "align",
    "box_kernel",
    "conditional_expectation",
    "cross_validate",
    "diameter_radius",
    "dtw",
    "kalman_smoother",
    "lwr_statistics",
    "lwr_weights",
    "noise_from_bandwidth",
    "radius_grid",
]
