"""Functional maps for the inference pipeline: the scalar map C (functions) and the complex map Q
(tangent vector fields), as NumPy in / NumPy out.

Directions: ``C_ST`` (k_T, k_S) sends spectral coefficients of a function on the source S to those of its
transfer on the target T, ``a_T ~ C_ST @ a_S``. ``Q_ST`` (kc_T, kc_S), complex, does the same for tangent vector
fields in the connection-Laplacian eigenbases, ``b_T ~ Q_ST @ b_S``. Being complex-linear, Q can only represent
orientation-preserving maps (a reflection acts as complex conjugation in the tangent planes).

Both solve ``min_X ||X D_S - D_T||^2 + mu * sum_ij mask_ij |X_ij|^2`` with the resolvent (or plain Laplacian)
commutativity mask. The formulas live once, in the differentiable layers of :mod:`matcher.spectral.fmap_torch`, which
training uses too; this module only converts arrays.

:func:`solve_functional_map_with_operators` (descriptor path only) adds terms that couple the rows of C: C
should commute with pairs of operators built from the descriptors (multiplication and orientation operators,
see ``SpectralOperators``), solved by conjugate gradients.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse.linalg as spla
import torch

from matcher.spectral import fmap_torch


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


def solve_functional_map_with_operators(
    coeffs_source: np.ndarray,
    coeffs_target: np.ndarray,
    evals_source: np.ndarray,
    evals_target: np.ndarray,
    operators_source: np.ndarray,
    operators_target: np.ndarray,
    weights: np.ndarray,
    *,
    mu: float = 1e-3,
    regulariser: str = "resolvent",
) -> np.ndarray:
    """C_ST (k_T, k_S) minimising ``||C A - B||^2 + mu sum_ij mask_ij C_ij^2 + sum_j w_j ||C O_S,j - O_T,j C||^2``.

    ``coeffs_source`` A (k_S, d), ``coeffs_target`` B (k_T, d) as in :func:`solve_functional_map`;
    ``operators_source`` (m, k_S, k_S) and ``operators_target`` (m, k_T, k_T) are corresponding operator pairs (e.g.
    ``SpectralOperators.multiplication_operators`` and ``orientation_operators`` of matching descriptors), each
    pair divided by the mean of its two Frobenius norms here so that ``weights`` (m,) are relative. The quadratic
    problem couples all entries of C, so it is solved by conjugate gradients on its normal equations (each step a
    few batched (m, k, k) products), started from the row-wise solution without the operator terms.
    """
    mask = _mask(evals_source, evals_target, regulariser).numpy()
    k_target, k_source = mask.shape
    if operators_source.shape[1:] != (k_source, k_source) or operators_target.shape[1:] != (k_target, k_target):
        raise ValueError(
            f"operators of shape {operators_source.shape[1:]} and {operators_target.shape[1:]} do not fit a "
            f"({k_target}, {k_source}) functional map"
        )
    scale = 0.5 * (np.linalg.norm(operators_source, axis=(1, 2)) + np.linalg.norm(operators_target, axis=(1, 2)))
    scale = np.maximum(scale, 1e-30)[:, None, None]
    op_source, op_target = operators_source / scale, operators_target / scale
    op_source_t, op_target_t = op_source.transpose(0, 2, 1), op_target.transpose(0, 2, 1)
    weights = np.asarray(weights, np.float64)[:, None, None]
    gram = coeffs_source @ coeffs_source.T  # (k_S, k_S)

    def normal_operator(flat: np.ndarray) -> np.ndarray:
        C = flat.reshape(k_target, k_source)
        residual = weights * (C[None] @ op_source - op_target @ C[None])  # (m, k_T, k_S)
        result = C @ gram + mu * mask * C + (residual @ op_source_t).sum(axis=0) - (op_target_t @ residual).sum(axis=0)
        return result.ravel()

    size = k_target * k_source
    system = spla.LinearOperator((size, size), matvec=normal_operator, dtype=np.float64)
    start = solve_functional_map(coeffs_source, coeffs_target, evals_source, evals_target, mu=mu, regulariser=regulariser)
    solution, _ = spla.cg(system, (coeffs_target @ coeffs_source.T).ravel(), x0=start.ravel(), rtol=1e-8, maxiter=10 * size)
    return solution.reshape(k_target, k_source)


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


def commutativity_filtered(
    C_ST: np.ndarray, evals_source: np.ndarray, evals_target: np.ndarray, weight: float, *, regulariser: str = "resolvent"
) -> np.ndarray:
    """The map X (k_T, k_S) nearest to a given C_ST (k_T, k_S) under the commutativity prior of
    :func:`solve_functional_map`: ``argmin ||X - C||^2 + weight * sum_ij mask_ij X_ij^2``, i.e.
    ``X_ij = C_ij / (1 + weight * mask_ij)`` with the eigenvalues (k_S,), (k_T,) of the two bases. Entries that
    link eigenfunctions of very different frequency (which an isometry does not) shrink most."""
    if weight <= 0:
        return C_ST
    k_target, k_source = C_ST.shape
    mask = _mask(evals_source[:k_source], evals_target[:k_target], regulariser).numpy()
    return C_ST / (1.0 + weight * mask)


def _as_tensor(array) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(array))


def _mask(evals_source, evals_target, regulariser) -> torch.Tensor:
    """The commutativity mask (k_T, k_S) of :mod:`matcher.spectral.fmap_torch` for NumPy eigenvalues (k_S,), (k_T,)."""
    return fmap_torch.commutativity_mask(
        _as_tensor(np.asarray(evals_source, np.float64)), _as_tensor(np.asarray(evals_target, np.float64)), regulariser
    )


def _solve(coeffs_source, coeffs_target, evals_source, evals_target, mu, regulariser, ridge) -> np.ndarray:
    mask = _mask(evals_source, evals_target, regulariser)
    with torch.no_grad():
        solution = fmap_torch.solve_regularised_map(_as_tensor(coeffs_source), _as_tensor(coeffs_target), mask, mu, ridge)
    return solution.numpy()
