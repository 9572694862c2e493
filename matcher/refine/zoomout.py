"""ZoomOut refinement (Melzi et al. 2019), sampled (Magnet & Ovsjanikov 2021) and then on all vertices.

Directions as in :mod:`matcher.spectral.recovery`: ``p2p_TS`` (n_T,) gives for every target vertex its source vertex,
``C_ST`` (k_T, k_S) maps source functions to target functions. :func:`zoomout` grows C from its initial size to
``k_end`` on evenly spread samples (:func:`spread_samples`, :class:`SampleCells`), extends the sampled maps to every
vertex by a local search (:func:`extend_sampled_map`), and finishes with all-vertex iterations
(:func:`refine_on_all_vertices`).
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import scipy.linalg

from matcher.geometry.operators import SpectralOperators
from matcher.geometry.sampling import spread_samples
from matcher.progress import StopCallback, check_cancelled
from matcher.spectral import fmap
from matcher.spectral import landmarks as landmark_tools
from matcher.spectral.nearest import knn, rows_normalised, sinkhorn_soft_map, swapped_features, unit_mean_norm
from matcher.spectral.recovery import fmap_from_pointmap, pullback_rows, spectral_embeddings

ZOOMOUT_SAMPLES = 1000  # samples per mesh of ZoomOut's sampled stage and of the all-vertex local searches


def zoomout(
    C_ST: np.ndarray,
    C_TS: np.ndarray,
    ops_source: SpectralOperators,
    ops_target: SpectralOperators,
    *,
    cells_source: "SampleCells",
    cells_target: "SampleCells",
    k_end: int = 128,
    step: int = 10,
    fields_TS: tuple[np.ndarray, np.ndarray] | None = None,
    fields_ST: tuple[np.ndarray, np.ndarray] | None = None,
    q_weight: float = 1.0,
    full_iterations: int = 1,
    features: tuple[np.ndarray, np.ndarray] | None = None,
    feature_weight: float = 0.0,
    commutativity_weight: float = 0.0,
    soft_maps: bool = False,
    landmarks: np.ndarray | None = None,
    landmark_weight: float = 0.0,
    should_stop: StopCallback | None = None,
    progress: Callable[[float], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bidirectional ZoomOut (Melzi et al. 2019) from the initial maps C_ST (k, k) and C_TS (k, k): alternately
    convert functional maps of growing size into point maps and back, from k up to ``k_end`` in steps of
    ``step``. Returns ``(p2p_TS (n_T,), p2p_ST (n_S,), C_ST (k_end, k_end))``.

    The iterations run on the evenly spread samples of both meshes (``cells_source`` / ``cells_target``, the meshes'
    :class:`SampleCells`, usually of ZOOMOUT_SAMPLES samples; as in the sampled variant of Magnet & Ovsjanikov
    2021), fitting C by least squares on the samples; the final maps are extended from the samples to every vertex
    by a local search (:func:`extend_sampled_map`), so no step is quadratic in the number of vertices. At each size
    C_ST is the average of the map fitted to the target->source samples and the transpose of the one fitted to the
    source->target samples (maps between unit-area shapes are close to orthogonal), which keeps both directions
    consistent. ``fields_TS`` = :func:`field_embeddings` of Q_ST
    (query (n_T, e), database (n_S, e)) and ``fields_ST`` those of Q_TS make the queries orientation-aware:
    their weight is ``q_weight`` for the first point maps and fades linearly to 0 at the last size, so they
    hold the map in the right orientation while C is small and leave the final, precise maps to C alone.
    Then ``full_iterations`` all-vertex ZoomOut iterations at ``k_end`` (:func:`refine_on_all_vertices`: C_ST from
    both full point maps by the pullback projection, filtered by the commutativity prior with
    ``commutativity_weight`` and made orthogonal, then point maps by a local search that finds nearly every
    all-pairs nearest neighbour, linear in n). One such iteration (then an all-pairs query) lowered the mean error of
    the learned matcher on 24 FAUST_r training pairs from 3.16 to 2.60 and on 24 SMAL_r training pairs from 7.78 to
    7.51: the sampled stage's C is fitted on ~1000 samples and its final maps are a local search around the
    samples' matches.
    ``features`` (F_S (n_S, d), F_T (n_T, d)), the per-vertex features the maps came from (learned or WKS), with
    ``feature_weight`` > 0 join every nearest-neighbour query: sampled stage, extension and all-vertex iteration
    (each mesh's features scaled to unit mean row norm, the spectral rows by theirs; see :func:`join_features`).
    The spectral embedding of C is smooth; the features add local detail. Weight 2 on 24 FAUST_r / 24 SMAL_r
    training pairs: learned features 2.57 -> 2.39 / 4.84 -> 4.24, WKS 16.35 -> 12.27 / 36.0 -> 33.78. The pipeline
    uses weight 2 for WKS; for learned features, which misled it on shapes unlike their training shapes, it runs
    weights 0 and 2 and keeps the more consistent maps (docs/benchmarks.md#ablation).
    ``soft_maps``: at every size C is fitted to a soft map instead of nearest neighbours: one Sinkhorn-balanced
    soft map of the target samples onto the source samples (:func:`sinkhorn_soft_map`, of the same queries), each
    target sample's image the weighted mean of its source rows, and its transpose (rows normalised) for the other
    direction. The images are no longer restricted to the samples, and the balancing keeps many samples from piling
    onto a few, which otherwise drags C (and the final map) away from the true one: started from the ground truth's
    C of size 20, hard ZoomOut ended at 1.80 on 6 FAUST_r test pairs, soft 1.52 (the ground truth's own C of size
    128 recovers 0.97). The final maps of the sampled stage stay nearest neighbours.
    ``landmarks`` (L, 2) (internal ids, column 0 the source vertex) with ``landmark_weight`` > 0: every fit of C
    also carries the landmark rows (:func:`matcher.spectral.landmarks.landmark_fit_rows`, weighted by
    :func:`matcher.spectral.landmarks.fit_with_landmark_rows`), the extended maps send each landmark to its partner
    (pinned), and the all-vertex iterations keep both (:func:`refine_on_all_vertices`). None or no rows: the
    plain ZoomOut, unchanged.
    """
    k_start = C_ST.shape[0]
    k_end = int(min(k_end, ops_source.k, ops_target.k))
    sizes = list(range(k_start, k_end, step)) + [k_end] if k_start < k_end else [k_end]
    samples_source, samples_target = cells_source.samples, cells_target.samples
    basis_source = ops_source.evecs[samples_source]
    basis_target = ops_target.evecs[samples_target]
    fit_target, fit_source = _LeadingColumnsLeastSquares(basis_target), _LeadingColumnsLeastSquares(basis_source)
    steered = landmarks is not None and len(landmarks) > 0
    rows_weight = landmark_weight if steered else 0.0

    # the features of the samples, (query rows, database rows) for each direction, scaled once
    sample_features_TS = sample_features_ST = None
    if features is not None and feature_weight > 0:
        unit_source, unit_target = (unit_mean_norm(rows) for rows in features)
        sample_features_TS = (unit_target[samples_target], unit_source[samples_source])
        sample_features_ST = (unit_source[samples_source], unit_target[samples_target])

    def rows(C_AB, basis_from, basis_to, fields, weight, rows_from, rows_to, sample_features):
        """The nearest-neighbour problem of the samples of mesh 'from' (the target side of C_AB (k_from, k_to))
        among those of mesh 'to': (query (n_from, e), database (n_to, e)); ``sample_features`` (query rows of
        'from', database rows of 'to') join with ``feature_weight``."""
        query, database = spectral_embeddings(C_AB, basis_to, basis_from)
        if fields is not None and weight > 0:
            query = np.concatenate([query, weight * fields[0][rows_from]], axis=1)
            database = np.concatenate([database, weight * fields[1][rows_to]], axis=1)
        if sample_features is not None:
            query = np.concatenate([query, feature_weight * sample_features[0]], axis=1)
            database = np.concatenate([database, feature_weight * sample_features[1]], axis=1)
        return query, database

    def sampled_images(C_ST_now, C_TS_now, weight):
        """Where the samples land in the other mesh's sampled basis: ``Phi_S[map_TS(sT)]`` (n_sT, K) and
        ``Phi_T[map_ST(sS)]`` (n_sS, K), by nearest neighbours of the pullback of C_ST_now (T -> S) and of C_TS_now
        (S -> T), or with ``soft_maps`` as the weighted means of the rows of one soft map T -> S
        (:func:`sinkhorn_soft_map`) and of its transpose (rows normalised)."""
        problem_TS = rows(C_ST_now, basis_target, basis_source, fields_TS, weight, samples_target, samples_source,
                          sample_features_TS)
        if soft_maps:
            soft_TS = sinkhorn_soft_map(*problem_TS)  # (n_sT, n_sS), rows sum to 1
            return soft_TS @ basis_source, rows_normalised(soft_TS.T.tocsr()) @ basis_target
        problem_ST = rows(C_TS_now, basis_source, basis_target, fields_ST, weight, samples_source, samples_target,
                          sample_features_ST)
        return basis_source[knn(*problem_TS)], basis_target[knn(*problem_ST)]

    images_source, images_target = sampled_images(C_ST, C_TS, q_weight)
    for index, k in enumerate(sizes):
        check_cancelled(should_stop, "refinement")
        # C_ST fitted to the target->source samples,  Phi_T[sT] C = Phi_S[map(sT)],  and to the other direction
        if rows_weight > 0:
            from_ts, from_st = _fits_with_landmark_rows(fit_target, fit_source, images_source, images_target, k,
                                                        ops_source, ops_target, landmarks, rows_weight)
        else:
            from_ts = fit_target.solve(k, images_source[:, :k])
            from_st = fit_source.solve(k, images_target[:, :k])
        C_ST = 0.5 * (from_ts + from_st.T)
        if index + 1 < len(sizes):
            weight = q_weight * (1.0 - (index + 1) / (len(sizes) - 1))
            images_source, images_target = sampled_images(C_ST, C_ST.T, weight)
        if progress is not None:
            progress((index + 1) / len(sizes))
    # point maps of the final C on the samples, then extended to every vertex by a local search
    position_source = knn(*rows(C_ST, basis_target, basis_source, None, 0.0, samples_target, samples_source,
                                sample_features_TS))
    position_target = knn(*rows(C_ST.T, basis_source, basis_target, None, 0.0, samples_source, samples_target,
                                sample_features_ST))
    p2p_TS = extend_sampled_map(C_ST, ops_target, ops_source, cells_target, cells_source, position_source,
                                features=swapped_features(features), feature_weight=feature_weight)
    p2p_ST = extend_sampled_map(C_ST.T, ops_source, ops_target, cells_source, cells_target, position_target,
                                features=features, feature_weight=feature_weight)
    if not steered:
        return refine_on_all_vertices(p2p_TS, p2p_ST, C_ST, ops_source, ops_target, cells_source=cells_source,
                                      cells_target=cells_target, iterations=full_iterations, features=features,
                                      feature_weight=feature_weight, commutativity_weight=commutativity_weight,
                                      should_stop=should_stop)
    return refine_on_all_vertices(p2p_TS, p2p_ST, C_ST, ops_source, ops_target, cells_source=cells_source,
                                  cells_target=cells_target, iterations=full_iterations, features=features,
                                  feature_weight=feature_weight, commutativity_weight=commutativity_weight,
                                  landmarks=landmarks, landmark_weight=landmark_weight, should_stop=should_stop)


def _fits_with_landmark_rows(fit_target, fit_source, images_source, images_target, k, ops_source, ops_target,
                             landmarks, weight):
    """ZoomOut's two fits of one size k with the landmark rows: (C_ST from the target samples (k, k), C_TS from
    the source samples (k, k)); ``fit_target`` / ``fit_source``: the :class:`_LeadingColumnsLeastSquares` of the
    sampled bases, whose cached QR reduces each fit to a (k + R, k) problem."""
    rows_target, rows_source = landmark_tools.landmark_fit_rows(ops_source, ops_target, landmarks, k, k)
    from_ts = fit_target.solve_with_rows(k, images_source[:, :k], rows_target, rows_source, weight)
    rows_source, rows_target = landmark_tools.landmark_fit_rows(ops_target, ops_source, landmarks[:, ::-1], k, k)
    from_st = fit_source.solve_with_rows(k, images_target[:, :k], rows_source, rows_target, weight)
    return from_ts, from_st


def pin_maps(p2p_TS: np.ndarray, p2p_ST: np.ndarray, landmarks: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Both point maps with every landmark (L, 2) sent to its partner (the maps themselves when there are none)."""
    if landmarks is None or len(landmarks) == 0:
        return p2p_TS, p2p_ST
    return landmark_tools.pin(p2p_TS, landmarks), landmark_tools.pin_source_to_target(p2p_ST, landmarks)


def refine_on_all_vertices(
    p2p_TS: np.ndarray,
    p2p_ST: np.ndarray,
    C_ST: np.ndarray,
    ops_source: SpectralOperators,
    ops_target: SpectralOperators,
    *,
    cells_source: "SampleCells",
    cells_target: "SampleCells",
    iterations: int = 1,
    features: tuple[np.ndarray, np.ndarray] | None = None,
    feature_weight: float = 0.0,
    commutativity_weight: float = 0.0,
    landmarks: np.ndarray | None = None,
    landmark_weight: float = 0.0,
    should_stop: StopCallback | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZoomOut's all-vertex iterations at the size k of C_ST (k, k) (the last stage of :func:`zoomout`): C_ST from
    both full point maps p2p_TS (n_T,) and p2p_ST (n_S,) by the pullback projection, filtered by the commutativity
    prior (:func:`matcher.spectral.fmap.commutativity_filtered` with ``commutativity_weight``; 0 = off), replaced by the
    nearest orthogonal matrix (:func:`nearest_orthogonal`), then new point maps from it by :func:`_local_pointmap`
    (``cells_*``: the meshes' :class:`SampleCells`). The orthogonal projection (the functional map of an
    area-preserving map is orthogonal) lowered the mean errors on 40 FAUST_r / 40 SMAL_r training pairs (tuning
    sets) from 2.19 / 3.79 to 2.08 / 3.72 (learned matcher) and from 10.88 / 28.80 to 10.43 / 28.81 (WKS); half of
    it (the mean of C_ST and its projection) gave 2.09 / 3.72, and projecting the sampled stage's last C too 2.12 /
    4.31. Returns ``(p2p_TS, p2p_ST, C_ST)``, unchanged when ``iterations`` is 0. ``features`` (F_S (n_S, d),
    F_T (n_T, d)) with ``feature_weight`` > 0 join the nearest-neighbour queries (:func:`join_features`).
    ``landmarks`` (L, 2) (internal ids): the maps are pinned (each landmark sent to its partner) before the first
    and after every iteration, and with ``landmark_weight`` > 0 the pullback projection carries the landmark rows
    (:func:`matcher.spectral.landmarks.fmap_from_pointmap_with_landmarks`)."""
    k = C_ST.shape[0]
    if landmarks is not None and len(landmarks):
        return _refine_with_landmarks(p2p_TS, p2p_ST, C_ST, ops_source, ops_target, cells_source, cells_target,
                                      iterations, features, feature_weight, commutativity_weight, landmarks,
                                      landmark_weight, should_stop)
    for _ in range(iterations):
        check_cancelled(should_stop, "refinement")
        C_ST = 0.5 * (fmap_from_pointmap(p2p_TS, ops_source, ops_target, k, k)
                      + fmap_from_pointmap(p2p_ST, ops_target, ops_source, k, k).T)
        C_ST = fmap.commutativity_filtered(C_ST, ops_source.evals, ops_target.evals, commutativity_weight)
        C_ST = nearest_orthogonal(C_ST)
        p2p_TS, p2p_ST = (
            _local_pointmap(C_ST, ops_target, ops_source, cells_source, p2p_TS, swapped_features(features), feature_weight),
            _local_pointmap(C_ST.T, ops_source, ops_target, cells_target, p2p_ST, features, feature_weight),
        )
    return p2p_TS, p2p_ST, C_ST


def _refine_with_landmarks(p2p_TS, p2p_ST, C_ST, ops_source, ops_target, cells_source, cells_target, iterations,
                           features, feature_weight, commutativity_weight, landmarks, landmark_weight, should_stop):
    """:func:`refine_on_all_vertices` with landmarks (pinned maps, the landmark rows in the projection)."""
    k = C_ST.shape[0]
    p2p_TS, p2p_ST = pin_maps(p2p_TS, p2p_ST, landmarks)
    for _ in range(iterations):
        check_cancelled(should_stop, "refinement")
        C_ST = 0.5 * (landmark_tools.fmap_from_pointmap_with_landmarks(p2p_TS, ops_source, ops_target, k, k, landmarks,
                                                                       weight=landmark_weight)
                      + landmark_tools.fmap_from_pointmap_with_landmarks(p2p_ST, ops_target, ops_source, k, k,
                                                                         landmarks[:, ::-1], weight=landmark_weight).T)
        C_ST = fmap.commutativity_filtered(C_ST, ops_source.evals, ops_target.evals, commutativity_weight)
        C_ST = nearest_orthogonal(C_ST)
        p2p_TS, p2p_ST = pin_maps(
            _local_pointmap(C_ST, ops_target, ops_source, cells_source, p2p_TS, swapped_features(features), feature_weight),
            _local_pointmap(C_ST.T, ops_source, ops_target, cells_target, p2p_ST, features, feature_weight),
            landmarks)
    return p2p_TS, p2p_ST, C_ST


def nearest_orthogonal(C: np.ndarray) -> np.ndarray:
    """The orthogonal matrix nearest to C (k, k) in the Frobenius norm: ``U V^T`` of its SVD ``C = U S V^T``."""
    left, _, right = np.linalg.svd(C)
    return left @ right


LOCAL_SEARCH_CELLS = 8
"""How many cells (the own one and its nearest) a local search looks in: ~40 vertices with ~1000 samples."""


class SampleCells:
    """About ``n_samples`` evenly spread samples of a mesh (:func:`spread_samples`), each vertex (n, 3) in the cell of
    its nearest sample, and for each cell the vertices of the LOCAL_SEARCH_CELLS cells nearest to it (its own one
    first): the search regions of :func:`extend_sampled_map` and :func:`_local_pointmap`.

    ``samples`` (m,) vertex indices; ``cell_of_vertex`` (n,) positions into ``samples``; ``candidates``: m arrays of
    vertex indices."""

    def __init__(self, vertices: np.ndarray, n_samples: int):
        from scipy.spatial import cKDTree

        self.samples = spread_samples(vertices, n_samples)
        tree = cKDTree(vertices[self.samples])
        self.cell_of_vertex = tree.query(vertices)[1]
        n_cells = min(LOCAL_SEARCH_CELLS, len(self.samples))
        neighbours = tree.query(vertices[self.samples], k=n_cells)[1].reshape(len(self.samples), n_cells)
        # the members of cell c are order[starts[c]:starts[c + 1]]; a cell's candidates are the members of its
        # neighbour cells, in the neighbours' order: one run of ``order`` per (cell, neighbour), gathered at once
        order = np.argsort(self.cell_of_vertex, kind="stable")
        starts = np.searchsorted(self.cell_of_vertex[order], np.arange(len(self.samples) + 1))
        run_begin, run_length = starts[neighbours].ravel(), (starts[neighbours + 1] - starts[neighbours]).ravel()
        run_offset = np.cumsum(run_length) - run_length  # where each run starts in the gathered array
        gathered = order[np.repeat(run_begin - run_offset, run_length) + np.arange(run_length.sum())]
        self.candidates = np.split(gathered, np.cumsum(run_length.reshape(neighbours.shape).sum(axis=1))[:-1])


def _search_candidates(query, database, groups, candidate_sets, best, best_score):
    """For each query row i (query (n, e)), the database row (database (n_db, e)) nearest to it among
    ``candidate_sets[groups[i]]``, written to ``best`` (n,) where it beats ``best_score`` (n,) (squared distance
    minus ||query_i||^2, updated too); rows whose group is -1 are skipped. Rows of one group share one matrix
    product."""
    database_sq = np.einsum("ij,ij->i", database, database)
    order = np.argsort(groups, kind="stable")
    bounds = np.searchsorted(groups[order], np.arange(len(candidate_sets) + 1))
    # the loop only finds each group's winners (in the order of ``order``); comparing them with ``best`` is vectorised
    found = np.zeros(len(order), dtype=np.int64)
    found_score = np.full(len(order), np.inf)
    for group in np.flatnonzero(bounds[1:] > bounds[:-1]):
        start, stop = bounds[group], bounds[group + 1]
        candidates = candidate_sets[group]
        scores = query[order[start:stop]] @ database[candidates].T
        scores *= -2.0
        scores += database_sq[candidates]
        pick = scores.argmin(axis=1)
        found[start:stop] = candidates[pick]
        found_score[start:stop] = scores[np.arange(stop - start), pick]
    skipped = bounds[0]  # rows of group -1 come first in ``order``
    rows, found, found_score = order[skipped:], found[skipped:], found_score[skipped:]
    better = found_score < best_score[rows]
    best[rows[better]] = found[better]
    best_score[rows[better]] = found_score[better]


def _local_pointmap(C_AB, ops_from, ops_to, cells_to, current, features, feature_weight):
    """p2p (n_from,) into mesh 'to' from C_AB (k_from, k_to) (pullback relation ``evecs_from @ C_AB ~
    evecs_to[p2p]``), without an all-pairs query: each vertex of 'from' is searched among the vertices of 'to' in
    the cells (``cells_to``, :class:`SampleCells` of 'to') around its ``current`` (n_from,) match and in those around
    the sample of 'to' nearest to its query row (a query against the m samples), and the nearer of the two finds is
    kept. On 24 FAUST_r / 24 SMAL_r training pairs (learned matcher) this gave the same mean errors as an all-pairs
    query (2.39 / 4.25 vs 2.39 / 4.24) at a fifth of the cost; the current match's cells alone gave 2.84 / 4.34 (parts
    of the map a cell or more away are fixed by the coarse query). ``features`` = (F_from, F_to)."""
    query, database = pullback_rows(C_AB, ops_from, ops_to, features, feature_weight)
    coarse = cells_to.samples[knn(query, database[cells_to.samples])]
    result = np.empty(len(current), dtype=np.int64)
    best_score = np.full(len(current), np.inf)
    current_cells, coarse_cells = cells_to.cell_of_vertex[current], cells_to.cell_of_vertex[coarse]
    _search_candidates(query, database, current_cells, cells_to.candidates, result, best_score)
    # where both starts lie in the same cell the second search would find the same vertex again
    coarse_cells[coarse_cells == current_cells] = -1
    _search_candidates(query, database, coarse_cells, cells_to.candidates, result, best_score)
    return result


class _LeadingColumnsLeastSquares:
    """Least-squares solves ``min ||A[:, :k] X - B||`` for any leading block of columns of one matrix A (m, K):
    one QR of A serves every k, because the QR of A's first k columns is ``Q[:, :k] R[:k, :k]``. Falls back to
    ``np.linalg.lstsq`` when A[:, :k] is (nearly) rank-deficient."""

    def __init__(self, matrix: np.ndarray):
        self.matrix = matrix
        self.q, self.r = np.linalg.qr(matrix)
        diagonal = np.abs(np.diag(self.r))
        scale = max(float(diagonal.max(initial=0.0)), 1e-300)
        # k is well conditioned while every leading diagonal entry of R stays clear of zero
        small = np.flatnonzero(diagonal < 1e-8 * scale)
        self.full_rank_up_to = int(small[0]) if len(small) else diagonal.shape[0]
        self.column_squares = np.einsum("ij,ij->j", matrix, matrix)   # (K,) squared column norms

    def solve(self, k: int, rhs: np.ndarray) -> np.ndarray:
        """X (k, d) for right-hand sides ``rhs`` (m, d)."""
        if k > self.full_rank_up_to:
            return np.linalg.lstsq(self.matrix[:, :k], rhs, rcond=None)[0]
        return scipy.linalg.solve_triangular(self.r[:k, :k], self.q[:, :k].T @ rhs)

    def solve_with_rows(self, k: int, rhs: np.ndarray, rows: np.ndarray, rows_rhs: np.ndarray,
                        weight: float) -> np.ndarray:
        """X (k, d) = ``argmin ||A[:, :k] X - rhs||^2 + s^2 ||rows X - rows_rhs||^2`` with extra rows (R, k) and
        their right-hand sides (R, d), s from :func:`matcher.spectral.landmarks.landmark_row_scale` (the rows
        together weigh ``weight`` times A[:, :k]'s rows): what
        :func:`matcher.spectral.landmarks.fit_with_landmark_rows` solves, on the (k + R, k) problem
        ``[R_k; s rows] X ~ [Q_k^T rhs; s rows_rhs]`` (the part of ``rhs`` outside A's column space adds the same
        residual to every X), so the (m + R, k) least squares of every size costs a product with Q instead."""
        if k > self.full_rank_up_to:
            return landmark_tools.fit_with_landmark_rows(self.matrix[:, :k], rhs, rows, rows_rhs, weight)
        scale = landmark_tools.landmark_row_scale(float(self.column_squares[:k].sum()), rows, weight)
        stacked = np.concatenate([self.r[:k, :k], scale * rows])
        stacked_rhs = np.concatenate([self.q[:, :k].T @ rhs, scale * rows_rhs])
        # R_k has full rank, so the stacked matrix has too: its QR solves the small problem
        q, r = np.linalg.qr(stacked)
        return scipy.linalg.solve_triangular(r, q.T @ stacked_rhs)


def extend_sampled_map(
    C_AB: np.ndarray,
    ops_from: SpectralOperators,
    ops_to: SpectralOperators,
    cells_from: "SampleCells",
    cells_to: "SampleCells",
    sampled_map: np.ndarray,
    *,
    features: tuple[np.ndarray, np.ndarray] | None = None,
    feature_weight: float = 0.0,
) -> np.ndarray:
    """Full point map (n_from,) into mesh 'to' from a map known on samples, without an all-pairs query.

    ``C_AB`` (k_from, k_to) is the functional map whose pullback relation defines the map
    (``evecs_from @ C_AB ~ evecs_to[p2p]``); ``sampled_map`` (len(cells_from.samples),) gives, for each sample of
    'from', a position into ``cells_to.samples``. A vertex of 'from' is matched, by spectral nearest neighbour, among
    the vertices of 'to' in the cells around the match of its own cell's sample (:class:`SampleCells`). Cost ~
    n_from * LOCAL_SEARCH_CELLS * n_to / len(samples_to), linear in the mesh size. ``features`` (F_from (n_from, d),
    F_to (n_to, d)) with ``feature_weight`` > 0 join that spectral search (:func:`join_features`).
    """
    query, database = pullback_rows(C_AB, ops_from, ops_to, features, feature_weight)
    candidate_sets = [cells_to.candidates[position] for position in sampled_map]
    result = np.empty(ops_from.n_vertices, dtype=np.int64)
    _search_candidates(query, database, cells_from.cell_of_vertex, candidate_sets, result, np.full(len(result), np.inf))
    return result
