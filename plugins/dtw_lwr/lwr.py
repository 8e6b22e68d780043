"""Locally weighted regression over the initial conditions (Osa et al., III-C, eqs. 7-11).

Box kernel (eq. 7)::

    h_j = 1 if ||xi_ini^j - xi_ini,plan|| <= d else 0,      n = sum_j h_j

weighted statistics (eqs. 8-10, all weighted by h_j / n)::

    mu_ini, mu_s(tau_i), Sigma_ini, Sigma_{ini, s(tau_i)}

and the conditional expectation of the Gaussian (eq. 11, corrected)::

    xi_s(tau_i) = mu_s(tau_i) + Sigma_{s(tau_i), ini} Sigma_ini^{-1} (xi_ini,plan - mu_ini)

Eq. 11 as printed has a minus sign before the covariance term; Gaussian conditioning has a
plus (with the minus the plan would move *away* from demonstrations whose initial
condition resembles the query). The plus is implemented here.

Sigma_ini is the same at every step i, so eq. 11 over the whole trajectory collapses to one
weighted sum of the time-normalised demonstrations (:func:`lwr_weights`)::

    w_j = h_j / n * (1 + (xi_ini^j - mu_ini)^T Sigma_ini^{-1} (xi_ini,plan - mu_ini))
    plan = sum_j w_j Y_j

Sigma_ini is singular when the kernel holds no more than K demonstrations or when the
initial conditions are degenerate; it is regularised scale-free as
``Sigma_ini + reg * trace(Sigma_ini) / K * I``. Directions in which the kernel
demonstrations do not vary then contribute nothing (the query's offset along them is
ignored, no blow-up); ``reg = 0`` uses the pseudo-inverse.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from runtime.planning import PlanningError, regularised_inverse


@dataclass(frozen=True)
class LWRStatistics:
    """Weighted statistics of eqs. 8-10 (for inspection; planning uses :func:`lwr_weights`).

    Attributes
    ----------
    mu_ini : ndarray of shape (K,)
    mu_s : ndarray of shape (N, D)
    sigma_ini : ndarray of shape (K, K)
    sigma_ini_s : ndarray of shape (N, K, D)
        Sigma_{xi_ini, xi_s(tau_i)} at every step i.
    n : float
        Number of demonstrations in the kernel.
    """

    mu_ini: np.ndarray
    mu_s: np.ndarray
    sigma_ini: np.ndarray
    sigma_ini_s: np.ndarray
    n: float


def box_kernel(initial_conditions: np.ndarray, query: np.ndarray, d: float) -> np.ndarray:
    """Eq. 7: h_j = 1 where ||xi_ini^j - query|| <= d, else 0.

    Parameters
    ----------
    initial_conditions : ndarray of shape (M, K)
    query : ndarray of shape (K,)
    d : float
        Kernel radius, in the units of the initial condition.

    Returns
    -------
    h : ndarray of shape (M,)
        0.0 or 1.0 per demonstration.

    Raises
    ------
    PlanningError
        When no demonstration lies within ``d`` of the query (naming the nearest).
    """
    distances = np.sqrt(np.sum((initial_conditions - query) ** 2, axis=1))
    h = (distances <= d).astype(np.float64)
    if not h.any():
        j = int(np.argmin(distances))
        raise PlanningError(
            f"initial_condition: no demonstration within d = {d:.6g} of the query; the "
            f"nearest, demos[{j}], is at distance {distances[j]:.6g} (raise d or plan from "
            "closer to the demonstrated initial conditions)"
        )
    return h


def kernel_precision(sigma: np.ndarray, reg: float) -> np.ndarray:
    """(Sigma_ini + reg * trace / K * I)^-1: a plain inverse of the small K x K matrix when
    ``reg > 0`` (positive definite), the pseudo-inverse when ``reg = 0``; zero for a zero
    ``sigma``. Same value as :func:`runtime.planning.regularised_inverse`, without its SVD.

    Parameters
    ----------
    sigma : ndarray of shape (K, K)
    reg : float

    Returns
    -------
    precision : ndarray of shape (K, K)
    """
    k = sigma.shape[0]
    scale = float(np.trace(sigma)) / k
    if scale <= 0.0:
        return np.zeros_like(sigma)
    if reg <= 0.0:
        return regularised_inverse(sigma, 0.0)
    a = sigma.copy()
    a.flat[:: k + 1] += reg * scale
    return np.linalg.inv(a)


def kernel_terms(
    initial_conditions: np.ndarray, h: np.ndarray, reg: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What eq. 11 needs of a kernel, independent of the query.

    Parameters
    ----------
    initial_conditions : ndarray of shape (M, K)
    h : ndarray of shape (M,)
        Kernel of eq. 7 (not all zero).
    reg : float
        Relative regularisation of Sigma_ini (>= 0).

    Returns
    -------
    weights : ndarray of shape (M,)
        h / n.
    mu : ndarray of shape (K,)
        mu_ini (eq. 8).
    centred : ndarray of shape (M, K)
        xi_ini^j - mu_ini.
    precision : ndarray of shape (K, K)
        The regularised inverse of Sigma_ini (eq. 9, :func:`kernel_precision`).
    """
    weights, mu, centred, sigma = kernel_statistics(initial_conditions, h)
    return weights, mu, centred, kernel_precision(sigma, reg)


def kernel_statistics(
    initial_conditions: np.ndarray, h: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """h / n, mu_ini (eq. 8), xi_ini^j - mu_ini and Sigma_ini (eq. 9) of a kernel h (M,).

    Returns
    -------
    weights : ndarray of shape (M,)
    mu : ndarray of shape (K,)
    centred : ndarray of shape (M, K)
    sigma : ndarray of shape (K, K)
    """
    weights = h / h.sum()
    mu = weights @ initial_conditions  # eq. 8
    centred = initial_conditions - mu
    return weights, mu, centred, (centred * weights[:, None]).T @ centred  # eq. 9


def regularised_terms(
    centred: np.ndarray, sigma: np.ndarray, offset: np.ndarray, reg_grid: np.ndarray
) -> np.ndarray:
    """``centred @ (Sigma + reg tr / K I)^-1 offset`` for every reg, from one eigh of Sigma.

    The same values as :func:`.lwr.kernel_precision` (the pseudo-inverse's cutoff for
    ``reg = 0``; zero for a zero Sigma), one decomposition for the whole grid.

    Parameters
    ----------
    centred : ndarray of shape (M, K)
    sigma : ndarray of shape (K, K)
    offset : ndarray of shape (K,)
    reg_grid : ndarray of shape (B,)

    Returns
    -------
    terms : ndarray of shape (B, M)
    """
    k = sigma.shape[0]
    scale = float(np.trace(sigma)) / k
    if scale <= 0.0:
        return np.zeros((reg_grid.shape[0], centred.shape[0]))
    lam, vecs = np.linalg.eigh(sigma)
    shifted = lam[None, :] + reg_grid[:, None] * scale  # (B, K)
    cutoff = k * np.finfo(np.float64).eps * np.abs(lam).max()
    inv = np.divide(1.0, shifted, out=np.zeros_like(shifted), where=np.abs(shifted) > cutoff)
    return (inv * (vecs.T @ offset)[None, :]) @ (centred @ vecs).T


def lwr_weights(
    initial_conditions: np.ndarray,
    h: np.ndarray,
    query: np.ndarray,
    reg: float,
    sign: float = 1.0,
) -> np.ndarray:
    """Weights w_j with ``plan = sum_j w_j Y_j`` equal to eq. 11 at every step.

    Parameters
    ----------
    initial_conditions : ndarray of shape (M, K)
    h : ndarray of shape (M,)
        Kernel of eq. 7.
    query : ndarray of shape (K,)
    reg : float
        Relative regularisation of Sigma_ini (>= 0).
    sign : float
        +1 for Gaussian conditioning (default), -1 for eq. 11 as printed.

    Returns
    -------
    w : ndarray of shape (M,)
        Sums to 1; zero outside the kernel.
    """
    weights, mu, centred, precision = kernel_terms(initial_conditions, h, reg)
    return weights * (1.0 + sign * (centred @ (precision @ (query - mu))))


def lwr_weights_at(
    initial_conditions: np.ndarray,
    h: np.ndarray,
    query: np.ndarray,
    regs: Sequence[float],
    sign: float = 1.0,
) -> np.ndarray:
    """:func:`lwr_weights` for several regularisations of one kernel (its statistics once).

    Returns
    -------
    w : ndarray of shape (len(regs), M)
        Row r: the weights at ``regs[r]`` (:func:`regularised_terms`: one eigendecomposition
        of Sigma_ini for every regularisation).
    """
    weights, mu, centred, sigma = kernel_statistics(initial_conditions, h)
    terms = regularised_terms(centred, sigma, query - mu, np.asarray(regs, dtype=np.float64))
    return weights * (1.0 + sign * terms)


def lwr_statistics(
    initial_conditions: np.ndarray, states: np.ndarray, h: np.ndarray
) -> LWRStatistics:
    """Eqs. 8-10 written out.

    Parameters
    ----------
    initial_conditions : ndarray of shape (M, K)
    states : ndarray of shape (M, N, D)
        Time-normalised demonstrations xi_s^j(tau_i^j).
    h : ndarray of shape (M,)

    Returns
    -------
    LWRStatistics
    """
    n = float(h.sum())
    if n <= 0:
        raise PlanningError("lwr: the kernel holds no demonstration (n = 0)")
    mu_ini = h @ initial_conditions / n
    mu_s = np.einsum("j,jnd->nd", h, states) / n
    c_ini = initial_conditions - mu_ini
    sigma_ini = np.einsum("j,jk,jl->kl", h, c_ini, c_ini) / n
    sigma_ini_s = np.einsum("j,jk,jnd->nkd", h, c_ini, states - mu_s) / n
    return LWRStatistics(mu_ini, mu_s, sigma_ini, sigma_ini_s, n)


def conditional_expectation(stats: LWRStatistics, query: np.ndarray, reg: float) -> np.ndarray:
    """Eq. 11 (with the corrected sign) at every step; shape (N, D).

    mu_s(tau_i) + Sigma_{s, ini} Sigma_ini^{-1} (query - mu_ini), the plus of Gaussian
    conditioning where the paper prints a minus.
    """
    gain = regularised_inverse(stats.sigma_ini, reg) @ (query - stats.mu_ini)  # (K,)
    return stats.mu_s + np.einsum("nkd,k->nd", stats.sigma_ini_s, gain)
