"""Intrinsic point descriptors computed from the Laplace-Beltrami spectrum.

Both return (n, d) float64 arrays, one column per energy / time scale, each column normalised to unit
M-weighted L2 norm so the columns weigh equally in the functional-map least squares.
"""
from __future__ import annotations

import numpy as np


def _normalise_columns(descriptors: np.ndarray, mass: np.ndarray) -> np.ndarray:
    norms = np.sqrt(np.sum(mass[:, None] * descriptors**2, axis=0))
    return descriptors / np.maximum(norms, 1e-30)[None, :]


def wks(evals: np.ndarray, evecs: np.ndarray, mass: np.ndarray, n_energies: int = 100, sigma_factor: float = 7.0) -> np.ndarray:
    """Wave Kernel Signature (Aubry et al. 2011), (n, n_energies).

    ``evals`` (k,), ``evecs`` (n, k), ``mass`` (n,). Energies are log-eigenvalues spaced evenly between
    log(lambda_1) and log(lambda_k) (the zero eigenvalue is skipped); the band width is
    ``sigma_factor * (e_max - e_min) / n_energies``.
    """
    positive = evals > 1e-8 * max(float(evals.max()), 1e-30)
    log_evals = np.log(evals[positive])
    basis_sq = evecs[:, positive] ** 2  # (n, k')
    e_min, e_max = log_evals.min(), log_evals.max()
    sigma = sigma_factor * (e_max - e_min) / n_energies
    energies = np.linspace(e_min + 2 * sigma, e_max - 2 * sigma, n_energies)
    if not np.all(np.isfinite(energies)) or energies[0] >= energies[-1]:
        energies = np.linspace(e_min, e_max, n_energies)
    weights = np.exp(-((energies[None, :] - log_evals[:, None]) ** 2) / (2 * sigma**2))  # (k', n_energies)
    descriptors = (basis_sq @ weights) / np.maximum(weights.sum(axis=0), 1e-30)[None, :]
    return _normalise_columns(descriptors, mass)


def hks(evals: np.ndarray, evecs: np.ndarray, mass: np.ndarray, n_times: int = 100) -> np.ndarray:
    """Heat Kernel Signature (Sun et al. 2009), (n, n_times), with times log-spaced between
    ``4 ln 10 / lambda_max`` and ``4 ln 10 / lambda_1`` (Sun et al.'s range)."""
    positive = evals > 1e-8 * max(float(evals.max()), 1e-30)
    lam_min, lam_max = evals[positive].min(), evals.max()
    times = np.geomspace(4 * np.log(10) / lam_max, 4 * np.log(10) / lam_min, n_times)
    descriptors = (evecs**2) @ np.exp(-np.outer(evals, times))  # (n, n_times)
    return _normalise_columns(descriptors, mass)
