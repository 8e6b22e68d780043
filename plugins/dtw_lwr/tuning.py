"""Choice of the kernel radius d (eq. 7) and of the regularisation of Sigma_ini by
leave-one-out cross-validation over the training demonstrations.

Once the demonstrations are time-normalised, a plan is one weighted sum of them
(:func:`.lwr.lwr_weights`), so leave-one-out is cheap: for every training demonstration j,
every radius and every regularisation, the plan of the other M - 1 from xi_ini^j is compared
with demonstration j in the aligned time (mean error norm over the N steps, the paper's
"RMS error"), and the pair is chosen as described below.

The grid holds the two special cases the method spans, so the tuned planner does not lose
to either in this cross-validation (to the mean, not at all; to the smallest radius, by at
most one standard error):

- a very large regularisation (:data:`REG_MEAN`): the weights of eq. 11 become h_j / n, the
  kernel-weighted mean of the time-normalised demonstrations;
- the smallest radius (:func:`radius_grid`): the largest distance from a training condition
  to its nearest other one, so that every fold still has a demonstration in its kernel;
  most folds then hold one or two, close to nearest-neighbour.

Per-step shrinkage (``blend``): eq. 11 uses one regression gain at every step, but how much
the initial condition says about the state changes along the motion (at the start of a
handwritten letter the start point *is* the state; half-way it says little). With blending,
the plan is the kernel-weighted mean plus ``c_i`` times the covariance term of eq. 11, with
``c_i`` in [0, 1] at every aligned step i the least-squares shrinkage over the folds (closed
form, smoothed over a few steps): the Gaussian conditional expectation with the gain shrunk
per step towards zero, where the folds show that it only adds noise.

The radius follows the one-standard-error rule (Hastie, Tibshirani and Friedman, 7.10): the
largest radius (the most demonstrations in the kernel) whose best error is within one
standard error (over the folds) of the lowest, then the regularisation with the lowest
error at that radius (ties to the larger). With 8-16 demonstrations the curve is noisy;
picking the bare minimum over the radii chooses the noise (on letters2d, kernels of two or
three demonstrations that lose to the mean on the held-out ones).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .lwr import kernel_statistics, regularised_terms

REG_MEAN = 1.0e12
"""A regularisation so large that eq. 11 is the kernel-weighted mean (to 1e-12)."""

REG_GRID = (REG_MEAN, 10.0, 1.0, 0.3, 0.1, 0.03, 0.01, 1.0e-3)
"""Regularisations tried, relative to trace(Sigma_ini) / K, largest first."""

N_RADII = 6
"""Number of radii tried, geometrically spaced from the smallest to the diameter."""

ONE_SE = True
"""Apply the one-standard-error rule to the radius (False: the bare minimum)."""

BLEND_SMOOTHING = 0.02
"""Smoothing of the per-step shrinkage, as a fraction of the N - 1 steps."""

_D_MARGIN = 1.0e-9  # relative margin on radii, against rounding at the far end


@dataclass(frozen=True)
class CVResult:
    """Outcome of :func:`cross_validate`.

    Attributes
    ----------
    d_grid : ndarray of shape (A,)
        Radii tried, largest first.
    reg_grid : ndarray of shape (B,)
        Regularisations tried, largest first.
    errors : ndarray of shape (A, B)
        Mean leave-one-out error of every pair (inf where a fold had an empty kernel).
    d : float
        Chosen radius.
    reg : float
        Chosen regularisation.
    blend : ndarray of shape (N,)
        Per-step shrinkage c_i of the covariance term for the chosen pair (ones without
        blending).
    anchor : bool
        Whether the shrinkage is anchored at eq. 11's start (:func:`anchored_base`).
    start_reg : float
        With ``anchor``, the regularisation of that start: the one of the grid whose eq. 11
        predicts the held-out starts best at the chosen radius (:func:`start_regs`); else
        ``reg``.
    origin_reg : float
        With ``origins`` (the object frame), the regularisation of the origin's eq. 11,
        chosen the same way; else ``reg``.
    """

    d_grid: np.ndarray
    reg_grid: np.ndarray
    errors: np.ndarray
    d: float
    reg: float
    blend: np.ndarray
    anchor: bool = False
    start_reg: float = 0.0
    origin_reg: float = 0.0

    @property
    def score(self) -> float:
        """Mean leave-one-out error of the chosen pair."""
        return float(self.errors[_index(self)])


def pairwise_distances(initial_conditions: np.ndarray) -> np.ndarray:
    """Euclidean distances between the rows of ``initial_conditions`` (M, K); shape (M, M)."""
    diff = initial_conditions[:, None, :] - initial_conditions[None, :, :]
    return np.sqrt(np.sum(diff * diff, axis=2))


def diameter_radius(initial_conditions: np.ndarray) -> float:
    """The largest distance between two training conditions (slightly enlarged against
    rounding): every query inside their convex hull then has all of them in its kernel.
    The largest float when all conditions coincide (every plan is then the mean)."""
    diameter = float(pairwise_distances(initial_conditions).max())
    return diameter * (1.0 + _D_MARGIN) if diameter > 0 else float(np.finfo(np.float64).max)


def radius_grid(initial_conditions: np.ndarray, n_radii: int = N_RADII) -> np.ndarray:
    """Radii from the diameter down to the largest nearest-other distance, largest first.

    Parameters
    ----------
    initial_conditions : ndarray of shape (M, K)
    n_radii : int

    Returns
    -------
    d_grid : ndarray of shape (<= n_radii,)
        Geometrically spaced, distinct; one value when all conditions coincide.
    """
    dist = pairwise_distances(initial_conditions)
    top = diameter_radius(initial_conditions)
    if not dist.max() > 0:
        return np.array([top])
    np.fill_diagonal(dist, np.inf)
    low = float(dist.min(axis=1).max()) * (1.0 + _D_MARGIN)
    grid = np.geomspace(top, min(low, top), n_radii)
    return np.unique(grid)[::-1]


def fold_plans(
    initial_conditions: np.ndarray,
    states: np.ndarray,
    held: int,
    d_grid: np.ndarray,
    reg_grid: np.ndarray,
    sign: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Plans of all but ``held`` from its condition: the mean and eq. 11 for every (d, reg).

    Parameters
    ----------
    initial_conditions : ndarray of shape (M, K)
    states : ndarray of shape (M, N, D)
        Time-normalised demonstrations (what eq. 11 averages).
    held : int
        The demonstration left out.
    d_grid, reg_grid : ndarray of shape (A,) and (B,)
    sign : float
        Sign of the covariance term of eq. 11.

    Returns
    -------
    means : ndarray of shape (A, N, D)
        Kernel-weighted mean for every radius (NaN where the kernel is empty).
    plans : ndarray of shape (A, B, N, D)
        Eq. 11 for every pair (NaN where the kernel is empty).
    """
    train = np.arange(initial_conditions.shape[0]) != held
    ics, query = initial_conditions[train], initial_conditions[held]
    flat = states[train].reshape(ics.shape[0], -1)
    n_a, n_b = d_grid.shape[0], reg_grid.shape[0]
    means = np.full((n_a, *states.shape[1:]), np.nan)
    plans = np.full((n_a, n_b, *states.shape[1:]), np.nan)
    distances = np.sqrt(np.sum((ics - query) ** 2, axis=1))
    for a, d in enumerate(d_grid):
        h = (distances <= d).astype(np.float64)
        if not h.any():
            continue
        weights = np.empty((n_b + 1, ics.shape[0]))
        base, mu, centred, sigma = kernel_statistics(ics, h)
        terms = regularised_terms(centred, sigma, query - mu, reg_grid)
        weights[:n_b] = base * (1.0 + sign * terms)
        weights[n_b] = base
        out = (weights @ flat).reshape(n_b + 1, *states.shape[1:])
        plans[a], means[a] = out[:n_b], out[n_b]
    return means, plans


def smooth_steps(values: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along the last axis (edges held), sigma in steps."""
    radius = int(np.ceil(3.0 * sigma))
    if sigma <= 0 or radius < 1:
        return values
    k = np.arange(-radius, radius + 1, dtype=np.float64)
    kernel = np.exp(-0.5 * (k / sigma) ** 2)
    kernel /= kernel.sum()
    pad = [(0, 0)] * (values.ndim - 1) + [(radius, radius)]
    padded = np.pad(values, pad, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, kernel.shape[0], axis=-1)
    return windows @ kernel


def blend_curves(
    means: np.ndarray, plans: np.ndarray, targets: np.ndarray, sigma: float
) -> np.ndarray:
    """Least-squares per-step shrinkage of the covariance term over the folds.

    Parameters
    ----------
    means : ndarray of shape (M, A, N, D) or (M, A, B, N, D)
        What the covariance term is shrunk towards in every fold and radius (the
        kernel-weighted mean), or fold and pair.
    plans : ndarray of shape (M, A, B, N, D)
        Eq. 11 of every fold and pair.
    targets : ndarray of shape (M, N, D)
        The held-out demonstrations.
    sigma : float
        Smoothing of the curves along the steps, in steps.

    Returns
    -------
    c : ndarray of shape (A, B, N)
        argmin_c sum_j ||m_j + c (r_j - m_j) - y_j||^2 at every step, clipped to [0, 1] and
        smoothed (folds with an empty kernel left out).
    """
    base = means if means.ndim == plans.ndim else means[:, :, None]
    diff = np.nan_to_num(plans - base)
    res = np.nan_to_num(targets[:, None, None] - base)
    num = np.einsum("jabnd,jabnd->abn", diff, res)
    den = np.einsum("jabnd,jabnd->abn", diff, diff)
    c = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
    return smooth_steps(np.clip(c, 0.0, 1.0), sigma)


def anchored_base(means: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """The kernel-weighted mean re-anchored at eq. 11's start: ``mean_i - mean_0 + start``.

    Eq. 11 is linear in the states, so with ``start`` eq. 11 at step 0 this is the
    kernel-weighted mean of the displacements ``xi^j_i - xi^j_0`` added to eq. 11 of the
    starts: shrinking the covariance term towards it keeps the start eq. 11 predicts (where
    the initial condition says most) while later steps fall back to the mean *motion* from
    there, e.g. the return of a touch to where it started rather than to the mean of the
    demonstrations' ends.

    Parameters
    ----------
    means : ndarray of shape (..., N, D)
    starts : ndarray of shape (..., 1, D)
        Eq. 11 at step 0, broadcastable against ``means``.

    Returns
    -------
    base : ndarray of the broadcast shape
    """
    return means - means[..., :1, :] + starts


def start_regs(plans: np.ndarray, states: np.ndarray) -> np.ndarray:
    """For every radius, the regularisation whose eq. 11 predicts the held-out starts best.

    The start is where the initial condition says most (on letters2d it *is* the start
    point), and the regularisation chosen for the whole motion can be large enough to pull
    it towards the mean start (0.3 on letter C moves it 1 % of the letter's size); the
    anchored start therefore has its own.

    Parameters
    ----------
    plans : ndarray of shape (M, A, B, N, D)
        Eq. 11 of every fold and pair (NaN where the kernel is empty).
    states : ndarray of shape (M, N, D)

    Returns
    -------
    b0 : ndarray of shape (A,)
        Index into the regularisation grid for every radius (ties to the larger).
    """
    errors = np.linalg.norm(plans[..., 0, :] - states[:, None, None, 0, :], axis=-1)
    return np.argmin(np.where(np.isnan(errors), np.inf, errors).mean(axis=0), axis=1)


def cross_validate(
    initial_conditions: np.ndarray,
    states: np.ndarray,
    d_grid: np.ndarray,
    reg_grid: np.ndarray,
    sign: float = 1.0,
    blend: bool = True,
    anchor: bool | str = False,
    origins: np.ndarray | None = None,
) -> CVResult:
    """Leave-one-out over the training demonstrations for every (d, reg) of the grids.

    Parameters
    ----------
    initial_conditions : ndarray of shape (M, K)
    states : ndarray of shape (M, N, D)
    d_grid : ndarray of shape (A,)
        Radii, largest first (one value to tune only the regularisation).
    reg_grid : ndarray of shape (B,)
        Regularisations, largest first (one value to tune only the radius).
    sign : float
    blend : bool
        Fit the per-step shrinkage of the covariance term (else ``c = 1``: eq. 11).
    anchor : bool or "cv"
        Shrink towards the kernel-weighted mean *displacement from the start*, added to eq.
        11's start (:func:`anchored_base`), instead of towards the kernel-weighted mean;
        ``"cv"``: both, and the one with the lower leave-one-out error at its chosen pair.
    origins : ndarray of shape (M, K), optional
        In the object frame, where each demonstration's first K state columns were measured
        from (:func:`~plugins.dtw_lwr.planner.object_origins`): a plan adds eq. 11 of the
        origins back, so every fold's error includes the error of that prediction
        (:func:`origin_offsets`).

    Returns
    -------
    CVResult
    """
    d_grid = np.asarray(d_grid, dtype=np.float64)
    reg_grid = np.asarray(reg_grid, dtype=np.float64)
    folds = [
        fold_plans(initial_conditions, states, j, d_grid, reg_grid, sign)
        for j in range(initial_conditions.shape[0])
    ]
    means = np.stack([f[0] for f in folds])  # (M, A, N, D)
    plans = np.stack([f[1] for f in folds])  # (M, A, B, N, D)
    if not blend:
        anchor = False
    offsets, b_origin = origin_offsets(origins, d_grid, reg_grid, sign, states.shape[2])
    choices = [False, True] if anchor == "cv" else [bool(anchor)]
    results = [_choose(means, plans, states, d_grid, reg_grid, blend, a, offsets) for a in choices]
    best = min(results, key=lambda r: r.score)
    a = _index(best)[0]
    origin_reg = best.reg if b_origin is None else float(reg_grid[b_origin[a]])
    return replace(best, origin_reg=origin_reg)


def origin_offsets(
    origins: np.ndarray | None,
    d_grid: np.ndarray,
    reg_grid: np.ndarray,
    sign: float,
    n_dims: int,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Leave-one-out error of eq. 11 of the origins, to add to every fold's plan.

    Parameters
    ----------
    origins : ndarray of shape (M, K) or None
    d_grid, reg_grid : ndarray of shape (A,) and (B,)
    sign : float
    n_dims : int
        D, the state dimension (>= K): the offsets are zero beyond the first K columns.

    Returns
    -------
    offsets : ndarray of shape (M, A, D) or None
        Predicted minus true origin of every fold, at every radius with its own best
        regularisation (:func:`start_regs`); NaN where the kernel is empty.
    b_origin : ndarray of shape (A,) or None
        That regularisation's index per radius.
    """
    if origins is None:
        return None, None
    targets = origins[:, None, :]  # (M, 1, K): a one-step "trajectory"
    folds = [
        fold_plans(origins, targets, j, d_grid, reg_grid, sign)[1] for j in range(origins.shape[0])
    ]
    plans = np.stack(folds)  # (M, A, B, 1, K)
    b_origin = start_regs(plans, targets)
    predicted = plans[:, np.arange(d_grid.shape[0]), b_origin, 0, :]  # (M, A, K)
    offsets = np.zeros((origins.shape[0], d_grid.shape[0], n_dims))
    offsets[..., : origins.shape[1]] = predicted - origins[:, None, :]
    return offsets, b_origin


def _index(result: CVResult) -> tuple[int, int]:
    """Indices of the chosen pair of ``result`` in its grids."""
    a = int(np.flatnonzero(result.d_grid == result.d)[0])
    return a, int(np.flatnonzero(result.reg_grid == result.reg)[0])


def _choose(
    means: np.ndarray,
    plans: np.ndarray,
    states: np.ndarray,
    d_grid: np.ndarray,
    reg_grid: np.ndarray,
    blend: bool,
    anchor: bool,
    offsets: np.ndarray | None = None,
) -> CVResult:
    """Blend the fold plans (anchored or not), score them and pick the pair (with
    ``offsets`` (M, A, D), the origin's error of every fold added at every step)."""
    n_steps = states.shape[1]
    b0 = start_regs(plans, states) if anchor else None
    if blend:
        base = means[:, :, None]
        if b0 is not None:
            starts = plans[:, np.arange(d_grid.shape[0]), b0, :1, :]  # (M, A, 1, D)
            base = anchored_base(base, starts[:, :, None])
        curves = blend_curves(base, plans, states, BLEND_SMOOTHING * (n_steps - 1))
        plans = base + curves[None, ..., None] * (plans - base)
    else:
        curves = np.ones((d_grid.shape[0], reg_grid.shape[0], n_steps))
    residual = plans - states[:, None, None]
    if offsets is not None:
        residual = residual + offsets[:, :, None, None, :]
    per_fold = np.linalg.norm(residual, axis=-1).mean(axis=-1)
    per_fold = np.where(np.isnan(per_fold), np.inf, per_fold)  # (M, A, B)
    a, b = one_standard_error(per_fold)
    errors = per_fold.mean(axis=0)
    start_reg = float(reg_grid[b if b0 is None else b0[a]])
    return CVResult(
        d_grid,
        reg_grid,
        errors,
        float(d_grid[a]),
        float(reg_grid[b]),
        curves[a, b],
        anchor,
        start_reg,
    )


def one_standard_error(per_fold: np.ndarray) -> tuple[int, int]:
    """The largest radius within one standard error of the best, and its best regularisation.

    Parameters
    ----------
    per_fold : ndarray of shape (M, A, B)
        Error of every fold for every (d, reg); inf for an empty kernel. Radii largest
        first.

    Returns
    -------
    a, b : int
        Indices into the radius and regularisation grids.
    """
    errors = per_fold.mean(axis=0)
    if not np.isfinite(errors).any():
        return 0, 0
    a, b = np.unravel_index(int(np.argmin(errors)), errors.shape)
    if ONE_SE:
        best = per_fold[:, a, b]
        threshold = errors[a, b] + float(np.std(best, ddof=1)) / np.sqrt(best.shape[0])
        a = int(np.argmax(errors.min(axis=1) <= threshold))
        b = int(np.argmin(errors[a]))
    return int(a), int(b)
