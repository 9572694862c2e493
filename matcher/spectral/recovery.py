"""Point maps from functional maps and back.

Directions (see docs/architecture.md): ``p2p_TS`` (n_T,) gives for every target vertex its source vertex;
``C_ST`` (k_T, k_S) maps source functions to target functions; the pullback relation is
``evecs_T @ C_ST ~ evecs_S[p2p_TS]``, so ``p2p_TS`` comes from a nearest-neighbour query of the rows of
``evecs_T @ C_ST`` among the rows of ``evecs_S`` (:func:`pointmap_from_fmap`), and C_ST from a point map by the
pullback projection (:func:`fmap_from_pointmap`). :func:`orientation_aware_pointmap` adds the complex functional
map Q's orientation-aware field embeddings (:func:`field_embeddings`) to the query.
"""
from __future__ import annotations

import numpy as np

from matcher.geometry.operators import SpectralOperators
from matcher.spectral.nearest import join_features, knn, swapped_features, unit_mean_norm


def pointmap_from_fmap(
    C_ST: np.ndarray,
    ops_source: SpectralOperators,
    ops_target: SpectralOperators,
    *,
    features: tuple[np.ndarray, np.ndarray] | None = None,
    feature_weight: float = 0.0,
) -> np.ndarray:
    """p2p_TS (n_T,) from C_ST (k_T, k_S) by nearest neighbours of ``evecs_T[:, :k_T] @ C_ST`` in ``evecs_S[:, :k_S]``.

    ``features`` = (F_S (n_S, d), F_T (n_T, d)), per-vertex features of both meshes, with ``feature_weight`` > 0
    join the query (:func:`join_features`)."""
    return knn(*pullback_rows(C_ST, ops_target, ops_source, swapped_features(features), feature_weight))


def pullback_rows(C_AB, ops_from, ops_to, features, feature_weight):
    """The nearest-neighbour problem of the pullback relation of C_AB (k_from, k_to): query rows
    ``evecs_from @ C_AB`` (n_from, k_to) against database rows ``evecs_to`` (n_to, k_to), with ``features``
    (F_from, F_to) joined at ``feature_weight`` (:func:`join_features`)."""
    k_from, k_to = C_AB.shape
    query, database = ops_from.evecs[:, :k_from] @ C_AB, ops_to.evecs[:, :k_to]
    if features is not None and feature_weight > 0:
        query, database = join_features(query, database, unit_mean_norm(features[0]), unit_mean_norm(features[1]),
                                         feature_weight)
    return query, database


def fmap_from_pointmap(p2p_TS: np.ndarray, ops_source: SpectralOperators, ops_target: SpectralOperators, k_source: int, k_target: int) -> np.ndarray:
    """C_ST (k_target, k_source) induced by p2p_TS (n_T,): ``Phi_T^T M_T Phi_S[p2p_TS]`` (pullback projection)."""
    basis_target = ops_target.evecs[:, :k_target]
    return basis_target.T @ (ops_target.mass[:, None] * ops_source.evecs[p2p_TS, :k_source])


def _frame_invariant_field_products(fields: np.ndarray) -> np.ndarray:
    """Per-vertex Hermitian products of complex tangent-vector values (n, q) -> real features (n, q*q).

    ``conj(z_a) z_b`` does not depend on the choice of the tangent frame (a frame rotation multiplies every z by
    the same unit complex number) but does change under a reflection (it becomes its conjugate), so these
    features compare vector fields across meshes in an orientation-aware way. Each vertex's values are scaled to
    unit norm first, removing the local scale factor of the map.
    """
    fields = fields / np.maximum(np.linalg.norm(fields, axis=1, keepdims=True), 1e-12)
    first, second = np.triu_indices(fields.shape[1])  # the products a <= b; the others are their conjugates
    products = np.conj(fields[:, first]) * fields[:, second]  # (n, q (q + 1) / 2)
    return np.concatenate([products.real, products[:, first != second].imag], axis=1)


def field_embeddings(
    Q_ST: np.ndarray, ops_source: SpectralOperators, ops_target: SpectralOperators, *, n_fields: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """Orientation-aware per-vertex embeddings from Q_ST (kc_T, kc_S): ``(query_T (n_T, e), database_S (n_S, e))``.

    For an orientation-preserving map T->S taking y to x, the transported basis fields ``(Psi_T Q)(y)`` equal
    ``Psi_S(x)`` up to a rotation and scale of the tangent plane, which the frame-invariant products ignore, while
    a symmetry flip conjugates them. Only the first ``n_fields`` source basis fields are used (e = n_fields^2).
    Both arrays are divided by the database's mean row norm.
    """
    n_fields = min(n_fields, Q_ST.shape[1])
    query = _frame_invariant_field_products(ops_target.conn_evecs[:, : Q_ST.shape[0]] @ Q_ST[:, :n_fields])
    database = _frame_invariant_field_products(ops_source.conn_evecs[:, :n_fields])
    scale = np.linalg.norm(database, axis=1).mean()
    return query / scale, database / scale


def spectral_embeddings(C_ST: np.ndarray, basis_source: np.ndarray, basis_target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi_T C_ST, Phi_S)`` for bases (n, >=k), both divided by the mean row norm of ``Phi_S`` so that
    embeddings of different sizes k weigh alike against the field block."""
    k_target, k_source = C_ST.shape
    database = basis_source[:, :k_source]
    scale = np.linalg.norm(database, axis=1).mean()
    return basis_target[:, :k_target] @ C_ST / scale, database / scale


def orientation_aware_pointmap(
    C_ST: np.ndarray,
    Q_ST: np.ndarray,
    ops_source: SpectralOperators,
    ops_target: SpectralOperators,
    *,
    q_weight: float = 1.0,
) -> np.ndarray:
    """p2p_TS (n_T,) from C_ST (k_T, k_S) and Q_ST (kc_T, kc_S) together: nearest neighbours in the
    concatenation of the spectral embedding (``Phi_T C`` against ``Phi_S``) and ``q_weight`` times the
    orientation-aware :func:`field_embeddings` of Q, so that candidates of the wrong orientation (a left-right
    flip, which C alone cannot tell from the right map on a symmetric shape) are pushed away."""
    spectral_query, spectral_db = spectral_embeddings(C_ST, ops_source.evecs, ops_target.evecs)
    field_query, field_db = field_embeddings(Q_ST, ops_source, ops_target)
    return knn(
        np.concatenate([spectral_query, q_weight * field_query], axis=1),
        np.concatenate([spectral_db, q_weight * field_db], axis=1),
    )
