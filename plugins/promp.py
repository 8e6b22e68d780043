"""Probabilistic movement primitives conditioned on the initial condition (Paraschos et al.).

Each demonstration j is time-normalised to its own phase s = (t - t_0) / T^j in [0, 1] and
fitted with normalised Gaussian radial basis functions,

    xi_s^j(s) ~ Phi(s) w^j,    Phi_b(s) = b_b(s) / sum_c b_c(s),
    b_b(s) = exp(-(s - c_b)^2 / (2 h^2)),  c_b = b / (B - 1),  h = width / (B - 1),

by ridge-regularised least squares (w^j of shape (B, D)). The weights and the initial
conditions of the M demonstrations form a joint Gaussian over [w; xi_ini] (sample mean and
covariance, 1/M normalisation as eqs. 8-10 of Osa et al.), and the plan is the Gaussian
conditional mean given the query q = xi_ini,plan (the analogue of eq. 11):

    mu_w|q = mu_w + Sigma_w,ini (Sigma_ini + reg * tr(Sigma_ini) / K * I)^-1 (q - mu_ini),

with the conditional covariance Sigma_w - Sigma_w,ini (...)^-1 Sigma_ini,w, which does not
depend on q. The relative regularisation keeps the inverse well posed for few or
degenerate demonstrations (M <= K, or identical initial conditions) at any scale.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, ClassVar, Self

import numpy as np

from runtime.planning import (
    MAX_STEPS,
    Demonstration,
    Planner,
    Trajectory,
    check_number,
    normalised_phase,
    regularised_inverse,
    validate_demonstrations,
)


def rbf_basis(phase: np.ndarray, n_basis: int, width: float) -> np.ndarray:
    """Normalised Gaussian RBF features Phi(s).

    Parameters
    ----------
    phase : ndarray of shape (T,)
        Phases s in [0, 1].
    n_basis : int
        Number of basis functions B (>= 2), centred uniformly on [0, 1].
    width : float
        Standard deviation of each Gaussian as a multiple of the spacing 1 / (B - 1).

    Returns
    -------
    phi : ndarray of shape (T, n_basis)
        Non-negative features, each row summing to 1.
    """
    centres = np.linspace(0.0, 1.0, n_basis)
    h = width / (n_basis - 1)
    z = (np.asarray(phase, dtype=np.float64)[:, None] - centres[None, :]) / h
    # Subtracting each row's smallest exponent keeps far-from-every-centre rows finite.
    log_b = -0.5 * z**2
    b = np.exp(log_b - log_b.max(axis=1, keepdims=True))
    return b / b.sum(axis=1, keepdims=True)


def fit_weights(phi: np.ndarray, states: np.ndarray, ridge: float) -> np.ndarray:
    """Ridge least squares: argmin_W ||Phi W - Y||^2 / T + ridge ||W||^2.

    Parameters
    ----------
    phi : ndarray of shape (T, B)
        Basis features at the demonstration's phases.
    states : ndarray of shape (T, D)
        The demonstration's states Y.
    ridge : float
        Regularisation (>= 0, relative to the per-sample squared error); with 0, the
        minimum-norm least-squares solution.

    Returns
    -------
    w : ndarray of shape (B, D)
    """
    n_samples, n_basis = phi.shape
    scale = 1.0 / np.sqrt(n_samples)
    a = np.vstack([phi * scale, np.sqrt(ridge) * np.eye(n_basis)])
    y = np.vstack([states * scale, np.zeros((n_basis, states.shape[1]))])
    w, *_ = np.linalg.lstsq(a, y, rcond=None)
    return w


MAX_BASIS = 10_000
"""Upper bound of ``n_basis`` (the basis matrix is n_steps x n_basis)."""


class ProMPPlanner(Planner):
    """ProMP conditioned on the initial condition: Gaussian over RBF weights and xi_ini.

    Parameters
    ----------
    n_basis : int, default 20
        Number of normalised Gaussian basis functions B (2 to MAX_BASIS = 10 000).
    width : float, default 1.0
        Standard deviation of each basis function, as a multiple of the spacing between
        centres 1 / (B - 1) (> 0).
    ridge : float, default 1e-6
        Ridge regularisation of the per-demonstration weight fit (>= 0).
    reg : float, default 1e-3
        Regularisation of Sigma_ini relative to its mean eigenvalue tr(Sigma_ini) / K
        (>= 0); larger values shrink the plan towards the mean trajectory.
    n_steps : int, default 200
        Number of samples N of the planned trajectory (2 to MAX_STEPS = 100 000).

    Attributes
    ----------
    mu_w_ : ndarray of shape (B * D,)
        Mean of the flattened weights (index b * D + d).
    mu_ini_ : ndarray of shape (K,)
        Mean initial condition.
    gain_ : ndarray of shape (B * D, K)
        Sigma_w,ini (Sigma_ini + reg tr(Sigma_ini) / K I)^-1.
    ic_weights_ : ndarray of shape (M, K)
        (xi_ini^j - mu_ini)^T (...)^-1 / M, so that the plan's equivalent weight of
        demonstration j is 1 / M + ic_weights_[j] (q - mu_ini) (they sum to 1).
    basis_ : ndarray of shape (n_steps, B)
        Phi at the N output phases linspace(0, 1, N).
    std_ : ndarray of shape (n_steps, D)
        Per-step standard deviation of the conditional distribution of the states.
    duration_ : float
        Mean duration of the demonstrations in seconds (the plan's duration).
    n_features_ : int
        Length K of the initial condition.
    n_dims_ : int
        State dimension D.
    """

    name = "promp"
    state_spec: ClassVar[dict[str, str]] = {
        "basis_": "float[n_steps,n_basis]",
        "std_": "float[n_steps,D]",
        "mu_w_": "float[n_basis*D]",
        "mu_ini_": "float[K]",
        "gain_": "float[n_basis*D,K]",
        "ic_weights_": "float[M,K]",
        "duration_": "float",
        "n_features_": "int=K",
        "n_dims_": "int=D",
    }

    def __init__(
        self,
        n_basis: int = 20,
        width: float = 1.0,
        ridge: float = 1e-6,
        reg: float = 1e-3,
        n_steps: int = 200,
    ) -> None:
        self.n_basis = check_number("n_basis", n_basis, low=2, high=MAX_BASIS, integer=True)
        self.width = check_number("width", width, low=0.0, low_open=True)
        self.ridge = check_number("ridge", ridge, low=0.0)
        self.reg = check_number("reg", reg, low=0.0)
        self.n_steps = check_number("n_steps", n_steps, low=2, high=MAX_STEPS, integer=True)

    def fit(self, demos: Sequence[Demonstration]) -> Self:
        """Fit the joint Gaussian over [w; xi_ini].

        Parameters
        ----------
        demos : list of Demonstration
            At least two demonstrations; all of the same D and K.

        Returns
        -------
        self : ProMPPlanner
        """
        validate_demonstrations(demos, min_demos=2)
        weights = np.stack([self._demo_weights(d).reshape(-1) for d in demos])  # (M, B*D)
        ics = np.stack([d.initial_condition for d in demos])  # (M, K)
        n_demos, n_features = ics.shape
        mu_w, mu_ini = weights.mean(axis=0), ics.mean(axis=0)
        wc, xc = weights - mu_w, ics - mu_ini
        sigma_ini = xc.T @ xc / n_demos  # eq. 9
        sigma_w_ini = wc.T @ xc / n_demos  # eq. 10
        sigma_w = wc.T @ wc / n_demos
        precision = regularised_inverse(sigma_ini, self.reg)
        gain = sigma_w_ini @ precision
        cond_cov = sigma_w - gain @ sigma_w_ini.T
        self.basis_ = rbf_basis(np.linspace(0.0, 1.0, self.n_steps), self.n_basis, self.width)
        self.std_ = self._state_std(0.5 * (cond_cov + cond_cov.T), demos[0].n_dims)
        self.mu_w_, self.mu_ini_, self.gain_ = mu_w, mu_ini, gain
        self.ic_weights_ = xc @ precision / n_demos
        self.duration_ = float(np.mean([d.duration for d in demos]))
        self.n_features_ = int(n_features)
        self.n_dims_ = int(demos[0].n_dims)
        return self

    def _demo_weights(self, demo: Demonstration) -> np.ndarray:
        """w^j of shape (B, D) for one demonstration, over its own normalised time."""
        phi = rbf_basis(normalised_phase(demo.t), self.n_basis, self.width)
        return fit_weights(phi, demo.states, self.ridge)

    def _state_std(self, cov_w: np.ndarray, n_dims: int) -> np.ndarray:
        """Per-step std of the states, shape (N, D), from a weight covariance (B*D, B*D)."""
        std = np.empty((self.basis_.shape[0], n_dims))
        for d in range(n_dims):
            idx = np.arange(self.n_basis) * n_dims + d
            block = cov_w[np.ix_(idx, idx)]
            var = np.einsum("nb,bc,nc->n", self.basis_, block, self.basis_)
            std[:, d] = np.sqrt(np.clip(var, 0.0, None))
        return std

    def plan(self, initial_condition: Any) -> Trajectory:
        """Plan the conditional mean trajectory for ``initial_condition``.

        Parameters
        ----------
        initial_condition : array-like of shape (K,)
            The query xi_ini,plan.

        Returns
        -------
        trajectory : Trajectory
            ``times`` of shape (n_steps,) from 0 to the mean duration, ``states`` of shape
            (n_steps, D). ``diagnostics``: ``plan_ms``, ``std`` (n_steps, D) (conditional
            standard deviation per step), ``weights`` (M,) (equivalent weight of each
            demonstration's basis weights in the plan; they sum to 1 and may be negative).
        """
        start = time.perf_counter()
        self.check_fitted()
        query = self.check_query(initial_condition, self.n_features_)
        delta = query - self.mu_ini_
        w = self.mu_w_ + self.gain_ @ delta
        states = self.basis_ @ w.reshape(self.n_basis, self.n_dims_)
        times = np.linspace(0.0, float(self.duration_), self.basis_.shape[0])
        weights = 1.0 / self.ic_weights_.shape[0] + self.ic_weights_ @ delta
        diagnostics = {
            "std": self.std_.copy(),
            "weights": weights,
            "plan_ms": (time.perf_counter() - start) * 1e3,
        }
        return Trajectory(times=times, states=states, diagnostics=diagnostics)
