"""Functional map layers: the scalar map C (functions) and the complex map Q (tangent vector fields).

Directions: ``C_ST`` (k_T, k_S) sends spectral coefficients of a function on the source S to those of its
transfer on the target T, ``a_T ~ C_ST @ a_S``. ``Q_ST`` (kc_T, kc_S), complex, does the same for tangent vector
fields in the connection-Laplacian eigenbases, ``b_T ~ Q_ST @ b_S``. Being complex-linear, Q can only represent
orientation-preserving maps (a reflection acts as complex conjugation in the tangent planes).

Both solve a regularised least squares, separable over the rows of the map, solved as one batched linear solve:
    min_X ||X D_S - D_T||^2 + mu * sum_ij mask_ij |X_ij|^2
with D_S (k_S, d), D_T (k_T, d) the descriptor coefficients and a mask that penalises entries far from the
diagonal of the spectra: the resolvent mask of Ren et al. 2019 (the Laplacian-commutativity penalty in its
robust form) or the plain commutativity mask (lambda_T,i - lambda_S,j)^2.
"""
from __future__ import annotations

import numpy as np


def resolvent_mask(evals_source: np.ndarray, evals_target: np.ndarray, gamma: float = 0.5) -> np.ndarray:
    """Resolvent commutativity mask (k_T, k_S) of Ren et al. 2019, eigenvalues scaled by their common maximum."""
    scale = max(float(np.max(evals_source)), float(np.max(evals_target)), 1e-30)
    source = (np.asarray(evals_source) / scale) ** gamma
    target = (np.asarray(evals_target) / scale) ** gamma
    real = target[:, None] / (target[:, None] ** 2 + 1) - source[None, :] / (source[None, :] ** 2 + 1)
    imag = 1 / (target[:, None] ** 2 + 1) - 1 / (source[None, :] ** 2 + 1)
    return real**2 + imag**2


def laplacian_mask(evals_source: np.ndarray, evals_target: np.ndarray) -> np.ndarray:
    """Plain Laplacian-commutativity mask (k_T, k_S): (lambda_T,i - lambda_S,j)^2, scaled to unit Frobenius norm."""
    mask = (np.asarray(evals_target)[:, None] - np.asarray(evals_source)[None, :]) ** 2
    return mask / max(float(np.linalg.norm(mask)), 1e-30)


def solve_regularised_map(coeffs_source: np.ndarray, coeffs_target: np.ndarray, mask: np.ndarray, mu: float) -> np.ndarray:
    """Solve ``min_X ||X D_S - D_T||^2 + mu sum mask_ij |X_ij|^2`` for X (k_T, k_S), real or complex.

    ``coeffs_source`` D_S (k_S, d), ``coeffs_target`` D_T (k_T, d), ``mask`` (k_T, k_S). Row i solves
    ``x_i (D_S D_S^H + mu diag(mask_i)) = d_T,i D_S^H``; all rows at once with a batched solve.
    """
    gram = coeffs_source @ coeffs_source.conj().T  # (k_S, k_S), Hermitian
    rhs = coeffs_target @ coeffs_source.conj().T  # (k_T, k_S)
    systems = gram[None, :, :] + mu * np.einsum("ij,jk->ijk", mask, np.eye(gram.shape[0]))  # (k_T, k_S, k_S)
    # x_i G_i = r_i  <=>  G_i^T x_i^T = r_i^T
    return np.linalg.solve(np.transpose(systems, (0, 2, 1)), rhs[:, :, None])[:, :, 0]


def solve_functional_map(
    coeffs_source: np.ndarray,
    coeffs_target: np.ndarray,
    evals_source: np.ndarray,
    evals_target: np.ndarray,
    *,
    mu: float = 1e-3,
    regulariser: str = "resolvent",
) -> np.ndarray:
    """C_ST (k_T, k_S) from descriptor coefficients ``coeffs_source`` (k_S, d) = Phi_S^T M_S F_S and
    ``coeffs_target`` (k_T, d), with the eigenvalues (k_S,), (k_T,) for the commutativity regulariser."""
    mask = _mask(evals_source, evals_target, regulariser)
    return solve_regularised_map(coeffs_source, coeffs_target, mask, mu).real


def solve_complex_functional_map(
    grad_coeffs_source: np.ndarray,
    grad_coeffs_target: np.ndarray,
    conn_evals_source: np.ndarray,
    conn_evals_target: np.ndarray,
    *,
    mu: float = 1e-3,
    regulariser: str = "resolvent",
) -> np.ndarray:
    """Q_ST (kc_T, kc_S), complex, ``Q = argmin ||Q B_S - B_T||^2 + mu reg`` from the complex coefficients of the
    features' gradient fields, ``grad_coeffs_source`` B_S (kc_S, d) and ``grad_coeffs_target`` B_T (kc_T, d)."""
    mask = _mask(conn_evals_source, conn_evals_target, regulariser)
    return solve_regularised_map(grad_coeffs_source, grad_coeffs_target, mask, mu)


def _mask(evals_source, evals_target, regulariser):
    if regulariser == "resolvent":
        return resolvent_mask(evals_source, evals_target)
    if regulariser == "laplacian":
        return laplacian_mask(evals_source, evals_target)
    raise ValueError(f"unknown functional-map regulariser {regulariser!r} (use 'resolvent' or 'laplacian')")


def descriptor_commutativity_operators(descriptors_: np.ndarray, evecs: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """Multiplication operators of descriptors in the spectral basis, (d, k, k): ``Phi^T M diag(f) Phi``."""
    weighted = mass[:, None] * evecs  # (n, k)
    return np.einsum("na,nd,nb->dab", weighted, descriptors_, evecs, optimize=True)


def orientation_operators(descriptor_gradients: np.ndarray, evecs: np.ndarray, evec_gradients: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """Orientation operators (d, k, k) of Ren et al. 2018, ``g -> <n x grad f, grad g>`` in the spectral basis.

    ``descriptor_gradients`` (n, d) and ``evec_gradients`` (n, k) are complex tangent vectors ``x + i y`` in the
    vertex frames; for such vectors ``<n x u, v> = Im(conj(u) v)``. An orientation-preserving map commutes with
    these operators, an orientation-reversing one anti-commutes, so they disambiguate symmetric descriptors.
    """
    weighted = mass[:, None] * evecs
    cross = np.imag(np.conj(descriptor_gradients)[:, :, None] * evec_gradients[:, None, :])  # (n, d, k)
    return np.einsum("na,ndb->dab", weighted, cross, optimize=True)


def solve_functional_map_with_operators(
    coeffs_source: np.ndarray,
    coeffs_target: np.ndarray,
    evals_source: np.ndarray,
    evals_target: np.ndarray,
    operator_pairs: list[tuple[np.ndarray, np.ndarray, float]],
    *,
    descriptor_weight: float = 1.0,
    laplacian_weight: float = 1e-2,
) -> np.ndarray:
    """C_ST (k, k) minimising the quadratic energy of the descriptor-based baseline (as in pyFM / Nogneng &
    Ovsjanikov 2017 / Ren et al. 2018):

        w_d ||C D_S - D_T||^2 + w_l ||C o mask||^2 + sum_pairs w ||C X_S - X_T C||^2

    ``coeffs_*`` (k, d) descriptor coefficients; ``operator_pairs`` holds ``(X_S (p, k, k), X_T (p, k, k), w)``
    stacks of operators C should commute with (descriptor multiplication, orientation). Solved exactly as one
    linear system in vec(C) of size k^2 (k <= ~50 keeps it small).
    """
    k = coeffs_source.shape[0]
    identity = np.eye(k)
    # vec(C) row-major: vec(C X) = (I kron X^T) vec(C), vec(Y C) = (Y kron I) vec(C)
    normal = descriptor_weight * np.kron(identity, coeffs_source @ coeffs_source.T)
    rhs = descriptor_weight * (coeffs_target @ coeffs_source.T).ravel()
    normal += laplacian_weight * np.diag(laplacian_mask(evals_source, evals_target).ravel())
    for X_S, X_T, weight in operator_pairs:
        # ||C X - Y C||^2 with R = I kron X^T - Y kron I:
        # R^T R = I kron (X X^T) - Y kron X - Y^T kron X^T + (Y^T Y) kron I, summed over the stack
        cross = np.einsum("pac,pbd->abcd", X_T, X_S).reshape(k * k, k * k)
        normal += weight * (
            np.kron(identity, np.einsum("pab,pcb->ac", X_S, X_S))
            - cross
            - cross.T
            + np.kron(np.einsum("pba,pbc->ac", X_T, X_T), identity)
        )
    return np.linalg.solve(normal, rhs).reshape(k, k)
