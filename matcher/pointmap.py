"""Point-map recovery from functional maps, and ZoomOut refinement.

Directions (see docs/architecture.md): ``p2p_TS`` (n_T,) gives for every target vertex its source vertex;
``C_ST`` (k_T, k_S) maps source functions to target functions; the pullback relation is
``evecs_T @ C_ST ~ evecs_S[p2p_TS]``, so ``p2p_TS`` comes from a nearest-neighbour query of the rows of
``evecs_T @ C_ST`` among the rows of ``evecs_S``.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from matcher.operators import SpectralOperators
from matcher.progress import StopCallback, check_cancelled


def knn(query: np.ndarray, database: np.ndarray, *, chunk_size: int | None = None) -> np.ndarray:
    """Index (n_query,) of the nearest row of ``database`` (n_db, d) for each row of ``query`` (n_query, d).

    Real or complex inputs (complex rows are compared by their Hermitian distance). Exact search by chunked
    matrix products in float32 with torch, so memory stays below ~256 MB whatever the sizes.
    """
    if np.iscomplexobj(query) or np.iscomplexobj(database):
        query = np.concatenate([query.real, query.imag], axis=1)
        database = np.concatenate([database.real, database.imag], axis=1)
    query_t = torch.from_numpy(np.ascontiguousarray(query, dtype=np.float32))
    database_t = torch.from_numpy(np.ascontiguousarray(database, dtype=np.float32))
    db_sq = (database_t**2).sum(dim=1)
    if chunk_size is None:
        chunk_size = max(1, int(2**26 // max(database_t.shape[0], 1)))  # ~256 MB of float32 distances
    result = torch.empty(query_t.shape[0], dtype=torch.int64)
    with torch.no_grad():
        for start in range(0, query_t.shape[0], chunk_size):
            block = query_t[start : start + chunk_size]
            # ||q||^2 is constant per row and does not change the argmin
            scores = db_sq[None, :] - 2.0 * (block @ database_t.T)
            result[start : start + chunk_size] = scores.argmin(dim=1)
    return result.numpy()


def pointmap_from_fmap(C_ST: np.ndarray, ops_source: SpectralOperators, ops_target: SpectralOperators) -> np.ndarray:
    """p2p_TS (n_T,) from C_ST (k_T, k_S) by nearest neighbours of ``evecs_T[:, :k_T] @ C_ST`` in ``evecs_S[:, :k_S]``."""
    k_target, k_source = C_ST.shape
    return knn(ops_target.evecs[:, :k_target] @ C_ST, ops_source.evecs[:, :k_source])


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
    products = np.conj(fields)[:, :, None] * fields[:, None, :]  # (n, q, q)
    upper = np.triu_indices(fields.shape[1])
    strict = np.triu_indices(fields.shape[1], 1)
    return np.concatenate([products[:, upper[0], upper[1]].real, products[:, strict[0], strict[1]].imag], axis=1)


def orientation_aware_pointmap(
    C_ST: np.ndarray,
    Q_ST: np.ndarray,
    ops_source: SpectralOperators,
    ops_target: SpectralOperators,
    *,
    q_weight: float = 1.0,
    n_fields: int = 8,
) -> np.ndarray:
    """p2p_TS (n_T,) from C_ST (k_T, k_S) and Q_ST (kc_T, kc_S) together.

    For target vertex y and source vertex x the cost adds, to the usual spectral distance
    ``|(Phi_T C)(y) - Phi_S(x)|^2``, the distance between frame-invariant products of the transported complex
    basis fields ``(Psi_T Q)(y)`` and ``Psi_S(x)``: for an orientation-preserving map ``(Psi_T Q)(y)`` equals
    ``Psi_S(x)`` up to a rotation and scale of the tangent plane, which these products ignore, while a
    symmetry flip conjugates them. Only the first ``n_fields`` source basis fields enter the products
    (n_fields^2 features). Both blocks are scaled to unit mean row norm; ``q_weight`` weighs the second.
    """
    k_target, k_source = C_ST.shape
    kc_target = Q_ST.shape[0]
    n_fields = min(n_fields, Q_ST.shape[1])
    spectral_query = ops_target.evecs[:, :k_target] @ C_ST
    spectral_db = ops_source.evecs[:, :k_source]
    field_query = _frame_invariant_field_products(ops_target.conn_evecs[:, :kc_target] @ Q_ST[:, :n_fields])
    field_db = _frame_invariant_field_products(ops_source.conn_evecs[:, :n_fields])
    spectral_scale = np.linalg.norm(spectral_db, axis=1).mean()
    field_scale = np.linalg.norm(field_db, axis=1).mean()
    query = np.concatenate([spectral_query / spectral_scale, q_weight * field_query / field_scale], axis=1)
    database = np.concatenate([spectral_db / spectral_scale, q_weight * field_db / field_scale], axis=1)
    return knn(query, database)


def farthest_point_samples(vertices: np.ndarray, n_samples: int, seed_vertex: int = 0) -> np.ndarray:
    """Indices (min(n_samples, n),) of a farthest-point sampling of ``vertices`` (n, 3) (Euclidean), deterministic."""
    n = vertices.shape[0]
    if n_samples >= n:
        return np.arange(n)
    chosen = np.empty(n_samples, dtype=np.int64)
    chosen[0] = seed_vertex
    distance = np.linalg.norm(vertices - vertices[seed_vertex], axis=1)
    for index in range(1, n_samples):
        chosen[index] = int(distance.argmax())
        distance = np.minimum(distance, np.linalg.norm(vertices - vertices[chosen[index]], axis=1))
    return chosen


def zoomout(
    p2p_TS: np.ndarray,
    p2p_ST: np.ndarray,
    ops_source: SpectralOperators,
    ops_target: SpectralOperators,
    *,
    vertices_source: np.ndarray,
    vertices_target: np.ndarray,
    k_start: int = 20,
    k_end: int = 128,
    step: int = 10,
    n_samples: int = 2000,
    should_stop: StopCallback | None = None,
    progress: Callable[[float], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bidirectional ZoomOut (Melzi et al. 2019): alternately convert the point maps into functional maps of
    growing size k and back. Returns refined ``(p2p_TS (n_T,), p2p_ST (n_S,), C_ST (k_end, k_end))``.

    The iterations run on farthest-point samples of both meshes (``n_samples`` each, as in the sampled variant of
    Magnet & Ovsjanikov 2021), fitting C by least squares on the samples; the final maps are full nearest-neighbour
    queries. At each size C_ST is the average of the map induced by p2p_TS and the transpose of the one induced by
    p2p_ST (maps between unit-area shapes are close to orthogonal), keeping both directions consistent.
    ``vertices_*`` (n, 3) are only used to pick the samples.
    """
    k_end = int(min(k_end, ops_source.k, ops_target.k))
    sizes = list(range(min(k_start, k_end), k_end, step)) + [k_end]
    samples_source = farthest_point_samples(vertices_source, n_samples)
    samples_target = farthest_point_samples(vertices_target, n_samples)
    # sampled maps: positions into the sample arrays of the other mesh
    position_source = knn(vertices_source[p2p_TS[samples_target]], vertices_source[samples_source])
    position_target = knn(vertices_target[p2p_ST[samples_source]], vertices_target[samples_target])
    basis_source = ops_source.evecs[samples_source]
    basis_target = ops_target.evecs[samples_target]
    C_ST = None
    for index, k in enumerate(sizes):
        check_cancelled(should_stop, "refinement")
        # C_ST from the target->source samples:  Phi_T[sT] C = Phi_S[map(sT)]  (least squares)
        from_ts = np.linalg.lstsq(basis_target[:, :k], basis_source[position_source, :k], rcond=None)[0]
        from_st = np.linalg.lstsq(basis_source[:, :k], basis_target[position_target, :k], rcond=None)[0]
        C_ST = 0.5 * (from_ts + from_st.T)
        if index + 1 < len(sizes):
            position_source = knn(basis_target[:, :k] @ C_ST, basis_source[:, :k])
            position_target = knn(basis_source[:, :k] @ C_ST.T, basis_target[:, :k])
        if progress is not None:
            progress((index + 1) / len(sizes))
    return pointmap_from_fmap(C_ST, ops_source, ops_target), pointmap_from_fmap(C_ST.T, ops_target, ops_source), C_ST
