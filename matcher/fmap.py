"""Functional maps for the inference pipeline: the scalar map C (functions) and the complex map Q
(tangent vector fields), as NumPy in / NumPy out.

Directions: ``C_ST`` (k_T, k_S) sends spectral coefficients of a function on the source S to those of its
transfer on the target T, ``a_T ~ C_ST @ a_S``. ``Q_ST`` (kc_T, kc_S), complex, does the same for tangent vector
fields in the connection-Laplacian eigenbases, ``b_T ~ Q_ST @ b_S``. Being complex-linear, Q can only represent
orientation-preserving maps (a reflection acts as complex conjugation in the tangent planes).

Both solve ``min_X ||X D_S - D_T||^2 + mu * sum_ij mask_ij |X_ij|^2`` with the resolvent (or plain Laplacian)
commutativity mask. The formulas live once, in the differentiable layers of :mod:`matcher.fmap_torch`, which
training uses too; this module only converts arrays.
"""
from __future__ import annotations

import numpy as np
import torch

from matcher import fmap_torch


def solve_functional_map(
    coeffs_source: np.ndarray,
    coeffs_target: np.ndarray,
    evals_source: np.ndarray,
    evals_target: np.ndarray,
    *,
    mu: float = 1e-3,
    regulariser: str = "resolvent",
    ridge: float = 0.0,
) -> np.ndarray:
    """C_ST (k_T, k_S) from descriptor coefficients ``coeffs_source`` (k_S, d) = Phi_S^T M_S F_S and
    ``coeffs_target`` (k_T, d), with the eigenvalues (k_S,), (k_T,) for the commutativity regulariser."""
    return _solve(coeffs_source, coeffs_target, evals_source, evals_target, mu, regulariser, ridge).real


def solve_complex_functional_map(
    grad_coeffs_source: np.ndarray,
    grad_coeffs_target: np.ndarray,
    conn_evals_source: np.ndarray,
    conn_evals_target: np.ndarray,
    *,
    mu: float = 1e-3,
    regulariser: str = "resolvent",
    ridge: float = 0.0,
) -> np.ndarray:
    """Q_ST (kc_T, kc_S), complex, ``Q = argmin ||Q B_S - B_T||^2 + mu reg`` from the complex coefficients of the
    features' gradient fields, ``grad_coeffs_source`` B_S (kc_S, d) and ``grad_coeffs_target`` B_T (kc_T, d)."""
    return _solve(grad_coeffs_source, grad_coeffs_target, conn_evals_source, conn_evals_target, mu, regulariser, ridge)


def _solve(coeffs_source, coeffs_target, evals_source, evals_target, mu, regulariser, ridge) -> np.ndarray:
    as_tensor = lambda array: torch.from_numpy(np.ascontiguousarray(array))  # noqa: E731
    mask = fmap_torch.commutativity_mask(as_tensor(np.asarray(evals_source, np.float64)), as_tensor(np.asarray(evals_target, np.float64)), regulariser)
    with torch.no_grad():
        solution = fmap_torch.solve_regularised_map(as_tensor(coeffs_source), as_tensor(coeffs_target), mask, mu, ridge)
    return solution.numpy()
