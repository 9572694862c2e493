"""Landmark pairs in the spectral matcher: descriptor columns for C and Q, pointwise constraints on point maps and
on ZoomOut's fit of C, how well a candidate map keeps the landmarks, and ground-truth landmarks for benchmarks.

Everything here uses the meshes' INTERNAL vertex numbering (that of ``SpectralOperators``; convert user ids with
:func:`matcher.io.landmarks.landmarks_to_internal`). ``landmarks`` is an (L, 2) int array, column 0 the source
vertex ``i_S``, column 1 its partner on the target ``j_T``. Map directions as in :mod:`matcher.spectral.fmap`:
``C_ST`` (k_T, k_S) carries source coefficients to target coefficients (``a_T ~ C_ST a_S``), with the pullback
relation ``Phi_T C_ST ~ Phi_S[p2p_TS]``; ``p2p_TS`` (n_T,) gives the source vertex of every target vertex,
``p2p_ST`` (n_S,) the target vertex of every source vertex.

Descriptor columns (:func:`landmark_descriptors`, :func:`landmark_descriptor_pair`, :func:`with_landmark_columns`):
the heat kernel maps ``h_t(x, l) = sum_i exp(-lambda_i t) phi_i(x) phi_i(l)`` and wave kernel maps ``w_e(x, l) =
sum_i g_e(lambda_i) phi_i(x) phi_i(l)`` (the WKS band filters g_e) of each landmark l, a few scales each (the
kernel maps of Ovsjanikov et al. 2010; used as functional-map constraints by Melzi et al., Ren et al. and pyFM).
An isometry taking l_S to l_T carries the kernel map of l_S to that of l_T, so the pair is one more corresponding
descriptor; unlike the intrinsic WKS or learned features, it tells left from right on a symmetric shape when the
landmark is off the symmetry plane. Both meshes use the same scales (:class:`KernelScales`, from both spectra),
each column has unit M-weighted norm like the WKS columns, and :func:`with_landmark_columns` scales the block to the
mean column norm of the features they join (times a weight), so C and Q (from the gradients of all the columns)
see them as ordinary descriptors.

Measured (2026-12-22; sample pair creature_a -> creature_b, one landmark on the vertex farthest to the side, errors
x100 against the direct / mirrored ground truth; 4 SMAL_r training pairs with farthest-point ground-truth landmarks):
- WKS descriptors with C alone and no orientation terms (blind to left and right) end flipped after ZoomOut (22.1 /
  2.0); one landmark with its true partner gives 1.01 / 22.9, with its mirrored partner 22.9 / 1.2: one landmark
  decides the orientation. With the pipeline's WKS settings (orientation terms, Q) the mirrored landmark still
  wins (22.1 / 2.0).
- Learned features with Q resist a single landmark: its mirrored partner leaves the map unflipped at column weight 3
  (0.86), and weights of 30-100 break the map before they flip it (2.98, 18.6). A flip of a learned map is
  therefore undone by choosing between candidates (:class:`LandmarkCheck`: the WKS candidate with the landmark
  columns follows the landmark), not by the columns alone.
- SMAL_r (learned, ZoomOut candidate with feature weight 2 and soft maps): mean error 4.10 without landmarks; 5
  landmarks as C/Q columns (weight 1) and pinned 4.01, with ZoomOut fit rows (DEFAULT_ROW_WEIGHT) 3.88. Most of the
  error of these pairs is spread over the shape (median point error close to the mean), which a few landmarks do
  not move.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from matcher.geometry.geodesics import geodesic_distances, surface_area
from matcher.geometry.operators import SpectralOperators, closed_neighbourhood
from matcher.spectral.confidence import round_trip_distances, vertex_areas

__all__ = [
    "KernelScales",
    "kernel_scales",
    "landmark_descriptors",
    "landmark_descriptor_pair",
    "with_landmark_columns",
    "geodesic_coordinates",
    "with_landmark_coordinates",
    "pin",
    "pin_source_to_target",
    "landmark_fit_rows",
    "fit_with_landmark_rows",
    "landmark_row_scale",
    "fmap_from_pointmap_with_landmarks",
    "landmark_distances",
    "landmark_agreement",
    "LandmarkCheck",
    "farthest_point_landmarks",
    "suggest_landmark",
    "suggestion_scores",
    "DEFAULT_WEIGHT",
    "DEFAULT_ROW_WEIGHT",
    "KEEPS_LANDMARKS_BELOW",
]

KINDS = ("heat", "wave", "both")
DEFAULT_HEAT_TIMES = 4  # heat kernel maps per landmark
DEFAULT_WAVE_ENERGIES = 4  # wave kernel maps per landmark
# the landmark block's column norm relative to the mean column norm of the features it joins
DEFAULT_WEIGHT = 1.0
# a candidate map keeps the landmarks when their mean distance (divided by sqrt(area)) is below this (x100: 5)
KEEPS_LANDMARKS_BELOW = 0.05
# heat times of the fit rows (0 = the landmark's own eigenfunction row), in units of 1 / lambda_k of the fit
FIT_ROW_TIMES = (0.0, 1.0, 4.0)
# relative weight of the fit rows in ZoomOut (fit_with_landmark_rows, fmap_from_pointmap_with_landmarks): on 4
# SMAL_r training pairs (learned features, the soft-map candidate with feature weight 2, landmark columns of weight
# 1 in C and Q, all fits and all-vertex iterations with the rows, maps pinned) the mean error with 5 farthest-point
# ground-truth landmarks was 4.01 without rows, 3.88 with 0.02, 3.91 with 0.1, 3.96 with 0.5 (no landmarks: 4.10)
DEFAULT_ROW_WEIGHT = 0.02
# where to place the next landmark (suggest_landmark): the round trips averaged over this many edge rings, at least
# SUGGESTION_KEEP_AWAY (x sqrt(source area)) from the landmarks placed, nothing when no neighbourhood's mean round
# trip is SUGGESTION_MIN_DISTANCE or more (the viewer's "Suggest Next Landmark")
SUGGESTION_RINGS = 3
SUGGESTION_KEEP_AWAY = 0.1
SUGGESTION_MIN_DISTANCE = 0.01


def _checked_landmarks(landmarks, n_source: int | None = None, n_target: int | None = None) -> np.ndarray:
    """``landmarks`` as (L, 2) int64, checked against the vertex counts given (internal numbering)."""
    array = np.asarray(landmarks)
    if array.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if array.ndim != 2 or array.shape[1] != 2 or array.dtype.kind not in "iu":
        raise ValueError(f"landmarks must be an (L, 2) integer array of (source, target) vertex pairs, got "
                         f"{array.dtype} {array.shape}")
    array = array.astype(np.int64)
    for column, count, side in ((0, n_source, "source"), (1, n_target, "target")):
        if count is not None and (array[:, column].min() < 0 or array[:, column].max() >= count):
            raise ValueError(f"landmark {side} vertices must lie in [0, {count}), got "
                             f"{array[:, column].min()}..{array[:, column].max()}")
    return array


def _checked_vertices(vertex_ids, n: int) -> np.ndarray:
    ids = np.asarray(vertex_ids)
    if ids.ndim != 1 or (ids.size and ids.dtype.kind not in "iu"):
        raise ValueError(f"landmark vertices must be a 1-D integer array, got {ids.dtype} {ids.shape}")
    ids = ids.astype(np.int64)
    if ids.size and (ids.min() < 0 or ids.max() >= n):
        raise ValueError(f"landmark vertices must lie in [0, {n}), got {ids.min()}..{ids.max()}")
    return ids


# ----------------------------------------------------------------------------- descriptor columns


@dataclass(frozen=True)
class KernelScales:
    """The scales of the kernel maps, shared by both meshes of a pair so that their columns correspond.

    ``times`` (n_t,): heat times; ``energies`` (n_e,) log-eigenvalue centres of the wave kernel's band filters and
    ``sigma`` their width (as in :func:`matcher.spectral.descriptors.wks`); ``k``: eigenpairs the kernels are built
    from (at most each mesh's ``ops.k``)."""

    times: np.ndarray
    energies: np.ndarray
    sigma: float
    k: int


def kernel_scales(ops_source: SpectralOperators, ops_target: SpectralOperators, *, k: int | None = None,
                  n_times: int = DEFAULT_HEAT_TIMES, n_energies: int = DEFAULT_WAVE_ENERGIES) -> KernelScales:
    """Scales from both spectra (unit-area meshes, so their eigenvalues compare), using the first ``k`` eigenpairs
    (None: all both meshes have): heat times log-spaced from ``4 ln 10 / lambda_k`` (the most local kernel the
    basis still resolves: its last coefficient is damped to 1e-4) to 16 times that; wave energies evenly spaced in
    the log spectrum ``[log lambda_1, log lambda_k]``, each band ``(e_max - e_min) / n_energies`` wide (sigma; the
    WKS's ``7 / n_energies`` would make a few bands overlap into one). ``lambda_1`` and ``lambda_k`` are the means of the two meshes'."""
    k = int(min(k or max(ops_source.k, ops_target.k), ops_source.k, ops_target.k))
    if k < 3:
        raise ValueError(f"kernel maps need at least 3 eigenpairs, got {k}")
    if n_times < 0 or n_energies < 0 or n_times + n_energies == 0:
        raise ValueError(f"need n_times, n_energies >= 0 and not both 0, got {n_times}, {n_energies}")
    first = 0.5 * (ops_source.evals[1] + ops_target.evals[1])
    last = 0.5 * (ops_source.evals[k - 1] + ops_target.evals[k - 1])
    if not (0 < first < last):
        raise ValueError(f"kernel maps need increasing positive eigenvalues, got lambda_1 {first:g}, "
                         f"lambda_{k - 1} {last:g}")
    shortest = 4 * np.log(10) / last
    times = np.geomspace(shortest, 16 * shortest, n_times) if n_times else np.zeros(0)
    e_min, e_max = np.log(first), np.log(last)
    sigma = (e_max - e_min) / n_energies if n_energies else 1.0
    energies = np.linspace(e_min, e_max, n_energies) if n_energies > 1 else np.full(n_energies, 0.5 * (e_min + e_max))
    return KernelScales(times=times, energies=energies, sigma=float(sigma), k=k)


def _filters(evals: np.ndarray, scales: KernelScales, kind: str) -> np.ndarray:
    """Spectral filters (k, m) of the kernel maps: heat ``exp(-lambda t)`` and/or wave band filters (each wave filter
    divided by its sum over the spectrum, as in the WKS; the zero eigenvalue gets no wave weight)."""
    evals = np.asarray(evals[: scales.k], np.float64)
    parts = []
    if kind in ("heat", "both"):
        parts.append(np.exp(-np.outer(evals, scales.times)))
    if kind in ("wave", "both") and len(scales.energies):
        positive = evals > 1e-8 * max(float(evals.max()), 1e-30)
        log_evals = np.log(np.where(positive, evals, 1.0))
        wave = np.exp(-((scales.energies[None, :] - log_evals[:, None]) ** 2) / (2 * scales.sigma**2))
        wave[~positive] = 0.0
        parts.append(wave / np.maximum(wave.sum(axis=0, keepdims=True), 1e-30))
    filters = np.concatenate(parts, axis=1) if parts else np.zeros((len(evals), 0))
    if filters.shape[1] == 0:
        raise ValueError(f"no kernel scales for kind {kind!r}")
    return filters


def landmark_descriptors(ops: SpectralOperators, vertex_ids, scales: KernelScales, *, kind: str = "both") -> np.ndarray:
    """Kernel maps of the landmark vertices ``vertex_ids`` (L,) (internal ids) of one mesh: (n, L*m) float64, m the
    number of scales of ``kind`` ('heat': len(times), 'wave': len(energies), 'both': their sum), landmark-major
    (column ``l*m + s`` is scale s of landmark l; heat scales before wave scales). Column (l, s) is
    ``sum_i f_s(lambda_i) phi_i(x) phi_i(l)`` over the first ``scales.k`` eigenpairs, divided by its M-weighted
    norm (unit norm, as the WKS columns). Its spectral coefficients in the first k' <= scales.k eigenfunctions are
    ``f_s(lambda_i) phi_i(l)`` (times the normalisation), so C and Q compare the landmarks' eigenfunction values
    band by band."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, not {kind!r}")
    ids = _checked_vertices(vertex_ids, ops.n_vertices)
    if scales.k > ops.k:
        raise ValueError(f"the scales use {scales.k} eigenpairs but the operators have {ops.k}")
    filters = _filters(ops.evals, scales, kind)  # (k, m)
    basis = ops.evecs[:, : scales.k]
    m = filters.shape[1]
    if len(ids) == 0:
        return np.zeros((ops.n_vertices, 0))
    coefficients = (basis[ids][:, :, None] * filters[None, :, :]).transpose(1, 0, 2).reshape(scales.k, len(ids) * m)
    # basis is M-orthonormal, so the M-norm of a column is the norm of its coefficients
    norms = np.linalg.norm(coefficients, axis=0)
    return basis @ (coefficients / np.maximum(norms, 1e-30)[None, :])


def landmark_descriptor_pair(ops_source: SpectralOperators, ops_target: SpectralOperators, landmarks, *,
                             kind: str = "both", scales: KernelScales | None = None,
                             k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Corresponding kernel-map columns of both meshes: (F_S (n_S, L*m), F_T (n_T, L*m)), column c of F_S the
    partner of column c of F_T (:func:`landmark_descriptors` of ``landmarks[:, 0]`` on the source and
    ``landmarks[:, 1]`` on the target, with the shared ``scales``, default :func:`kernel_scales` of the pair with
    ``k`` eigenpairs)."""
    landmarks = _checked_landmarks(landmarks, ops_source.n_vertices, ops_target.n_vertices)
    scales = scales or kernel_scales(ops_source, ops_target, k=k)
    return (landmark_descriptors(ops_source, landmarks[:, 0], scales, kind=kind),
            landmark_descriptors(ops_target, landmarks[:, 1], scales, kind=kind))


def _mean_column_norm(features: np.ndarray, mass: np.ndarray) -> float:
    """The root mean square of the M-weighted norms of the columns of ``features`` (n, d)."""
    return float(np.sqrt(np.mean(np.sum(mass[:, None] * features**2, axis=0))))


def with_landmark_columns(features_source: np.ndarray, features_target: np.ndarray, ops_source: SpectralOperators,
                          ops_target: SpectralOperators, landmarks, *, weight: float = DEFAULT_WEIGHT,
                          kind: str = "both", scales: KernelScales | None = None,
                          k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The features (n_S, d), (n_T, d) with the landmarks' kernel-map columns appended: (n_S, d + L*m),
    (n_T, d + L*m), the input for C (:func:`matcher.spectral.fmap.solve_functional_map` on their spectral
    coefficients) and Q (on their gradient coefficients) in place of the features alone.

    Every landmark column is scaled to ``weight`` times the mean column norm of the features (the root mean square
    of the M-weighted column norms over both meshes; 1 for WKS), so weight 1 makes a landmark column count like one
    feature column in C's least squares. No landmarks: the features unchanged."""
    landmarks = _checked_landmarks(landmarks, ops_source.n_vertices, ops_target.n_vertices)
    if not weight >= 0:
        raise ValueError(f"the landmark weight must be >= 0, not {weight}")
    if len(landmarks) == 0 or weight == 0:
        return features_source, features_target
    columns_source, columns_target = landmark_descriptor_pair(ops_source, ops_target, landmarks, kind=kind,
                                                              scales=scales, k=k)
    scale = weight * 0.5 * (_mean_column_norm(features_source, ops_source.mass)
                            + _mean_column_norm(features_target, ops_target.mass))
    return (np.concatenate([features_source, scale * columns_source], axis=1),
            np.concatenate([features_target, scale * columns_target], axis=1))


def geodesic_coordinates(vertices: np.ndarray, faces: np.ndarray, vertex_ids) -> np.ndarray:
    """Heat-method geodesic distance from every vertex of a mesh (vertices (n, 3), faces (m, 3)) to each landmark
    vertex ``vertex_ids`` (L,), divided by the square root of the mesh's area: (n, L) float64. An isometry keeps
    them, so the pair's columns correspond like the kernel maps, but they reach over the whole shape (a kernel map
    fades to 0 away from its landmark): per-vertex coordinates for the point-map queries (ZoomOut's features)."""
    ids = _checked_vertices(vertex_ids, len(vertices))
    if len(ids) == 0:
        return np.zeros((len(vertices), 0))
    return geodesic_distances(vertices, faces, ids).T / _area_scale(vertices, faces)


def with_landmark_coordinates(features_source: np.ndarray, features_target: np.ndarray, vertices_source: np.ndarray,
                              faces_source: np.ndarray, vertices_target: np.ndarray, faces_target: np.ndarray,
                              landmarks, *, weight: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Point-map query features (ZoomOut's ``features``) with the landmarks' :func:`geodesic_coordinates` joined:
    (n_S, d + L), (n_T, d + L). Both blocks are scaled to unit mean row norm first (as ZoomOut does with its
    features), then the coordinates by ``weight``. On 4 SMAL_r training pairs (learned features, ZoomOut feature
    weight 2 with soft maps, landmark columns in C and Q, 5 farthest-point ground-truth landmarks) weight 1 gave a
    mean error of 3.93 against 4.02 without the coordinates, weight 3 4.26. No landmarks: the features unchanged."""
    landmarks = _checked_landmarks(landmarks, len(vertices_source), len(vertices_target))
    if len(landmarks) == 0 or weight == 0:
        return features_source, features_target
    blocks = []
    for features, vertices, faces, ids in ((features_source, vertices_source, faces_source, landmarks[:, 0]),
                                           (features_target, vertices_target, faces_target, landmarks[:, 1])):
        blocks.append((features, geodesic_coordinates(vertices, faces, ids)))
    coordinate_scale = max(float(np.mean([np.linalg.norm(c, axis=1).mean() for _, c in blocks])), 1e-30)
    joined = []
    for features, coordinates in blocks:
        unit = features / max(float(np.linalg.norm(features, axis=1).mean()), 1e-30)
        joined.append(np.concatenate([unit, weight * coordinates / coordinate_scale], axis=1))
    return joined[0], joined[1]


# ----------------------------------------------------------------------------- pointwise constraints


def pin(p2p_TS: np.ndarray, landmarks) -> np.ndarray:
    """A copy of the target -> source map ``p2p_TS`` (n_T,) with every landmark's target vertex sent to its source
    partner: ``p2p_TS[j_T] = i_S`` (n_T,) int64."""
    landmarks = _checked_landmarks(landmarks, None, len(p2p_TS))
    pinned = np.array(p2p_TS, dtype=np.int64)
    pinned[landmarks[:, 1]] = landmarks[:, 0]
    return pinned


def pin_source_to_target(p2p_ST: np.ndarray, landmarks) -> np.ndarray:
    """A copy of the source -> target map ``p2p_ST`` (n_S,) with every landmark's source vertex sent to its target
    partner: ``p2p_ST[i_S] = j_T`` (n_S,) int64."""
    landmarks = _checked_landmarks(landmarks, len(p2p_ST), None)
    pinned = np.array(p2p_ST, dtype=np.int64)
    pinned[landmarks[:, 0]] = landmarks[:, 1]
    return pinned


def landmark_fit_rows(ops_source: SpectralOperators, ops_target: SpectralOperators, landmarks, k_source: int,
                      k_target: int, *, times=FIT_ROW_TIMES) -> tuple[np.ndarray, np.ndarray]:
    """Rows that make ZoomOut's fit of C_ST (k_target, k_source) keep the landmarks: (rows_T (L*r, k_target),
    rows_S (L*r, k_source)) with ``rows_T @ C_ST ~ rows_S``, r = len(times), to stack under the fit's own rows
    ``Phi_T[samples] C_ST ~ Phi_S[p2p_TS[samples]]`` (:func:`fit_with_landmark_rows`).

    Time 0 is the pullback relation at the landmark itself, ``Phi_T[j_T] C = Phi_S[i_S]``; a time t > 0 (in units of
    ``1 / lambda_k_target``) asks the same of the landmark's neighbourhood, weighted by the heat kernel around it:
    ``(exp(-lambda_T t) * Phi_T[j_T]) C = exp(-lambda_S t) * Phi_S[i_S]`` (the heat kernel maps' coefficients, which
    an area-preserving isometry carries onto each other). Each row is divided by the norm of its target side."""
    landmarks = _checked_landmarks(landmarks, ops_source.n_vertices, ops_target.n_vertices)
    times = np.asarray(times, np.float64).ravel()
    if len(times) == 0 or times.min() < 0:
        raise ValueError(f"fit-row times must be >= 0 and at least one, got {times.tolist()}")
    if k_source > ops_source.k or k_target > ops_target.k:
        raise ValueError(f"a ({k_target}, {k_source}) map needs that many eigenpairs, the operators have "
                         f"{ops_target.k}, {ops_source.k}")
    unit = 1.0 / max(float(ops_target.evals[k_target - 1]), 1e-12)
    filter_source = np.exp(-np.outer(times * unit, ops_source.evals[:k_source]))  # (r, k_S)
    filter_target = np.exp(-np.outer(times * unit, ops_target.evals[:k_target]))  # (r, k_T)
    rows_source = (ops_source.evecs[landmarks[:, 0], :k_source][:, None, :] * filter_source[None]).reshape(-1, k_source)
    rows_target = (ops_target.evecs[landmarks[:, 1], :k_target][:, None, :] * filter_target[None]).reshape(-1, k_target)
    norms = np.maximum(np.linalg.norm(rows_target, axis=1, keepdims=True), 1e-30)
    return rows_target / norms, rows_source / norms


def fit_with_landmark_rows(basis_rows: np.ndarray, images: np.ndarray, rows_target: np.ndarray,
                           rows_source: np.ndarray, weight: float) -> np.ndarray:
    """C_ST (k_T, k_S) = ``argmin ||basis_rows C - images||^2 + w ||rows_target C - rows_source||^2``: ZoomOut's
    least-squares fit on samples (``basis_rows`` = Phi_T[samples] (m, k_T), ``images`` = Phi_S[p2p_TS[samples]]
    (m, k_S), or a soft map's mean rows) with the landmark rows of :func:`landmark_fit_rows` (R, k_T), (R, k_S).
    ``weight`` is relative: the landmark rows together weigh ``weight`` times the sample rows together (sums of
    squared row norms), so it does not depend on the number of samples or landmarks."""
    if basis_rows.shape[1] != rows_target.shape[1] or images.shape[1] != rows_source.shape[1]:
        raise ValueError(f"landmark rows of widths {rows_target.shape[1]}, {rows_source.shape[1]} do not fit a fit of "
                         f"widths {basis_rows.shape[1]}, {images.shape[1]}")
    scale = landmark_row_scale(float(np.sum(basis_rows**2)), rows_target, weight)
    stacked_rows = np.concatenate([basis_rows, scale * rows_target])
    stacked_images = np.concatenate([images, scale * rows_source])
    return np.linalg.lstsq(stacked_rows, stacked_images, rcond=None)[0]


def landmark_row_scale(basis_squared_norm: float, rows_target: np.ndarray, weight: float) -> float:
    """The factor of the landmark rows (R, k_T) in :func:`fit_with_landmark_rows`: their squared norms sum to
    ``weight`` times ``basis_squared_norm`` (the sum of the squared norms of the sample rows); 0 without rows."""
    if not weight >= 0:
        raise ValueError(f"the landmark weight must be >= 0, not {weight}")
    if len(rows_target) == 0:
        return 0.0
    return float(np.sqrt(weight * basis_squared_norm / max(float(np.sum(rows_target**2)), 1e-30)))


def fmap_from_pointmap_with_landmarks(p2p_TS: np.ndarray, ops_source: SpectralOperators,
                                      ops_target: SpectralOperators, k_source: int, k_target: int, landmarks, *,
                                      weight: float, times=FIT_ROW_TIMES) -> np.ndarray:
    """C_ST (k_target, k_source) from a full point map p2p_TS (n_T,) as in ZoomOut's all-vertex iterations (the
    pullback projection ``Phi_T^T M_T Phi_S[p2p_TS]``, the M-weighted least-squares fit of the pullback relation on
    all vertices), with the landmark rows of :func:`landmark_fit_rows` added at relative ``weight`` (their squared
    norms sum to ``weight`` times ``k_target``, the M-weighted squared norm of all vertex rows):
    ``(I + R_T^T R_T)^-1 (Phi_T^T M_T Phi_S[p2p_TS] + R_T^T R_S)``. Weight 0: the plain projection."""
    basis_target = ops_target.evecs[:, :k_target]
    projection = basis_target.T @ (ops_target.mass[:, None] * ops_source.evecs[p2p_TS, :k_source])
    landmarks = _checked_landmarks(landmarks, ops_source.n_vertices, ops_target.n_vertices)
    if len(landmarks) == 0 or weight == 0:
        return projection
    if not weight > 0:
        raise ValueError(f"the landmark weight must be >= 0, not {weight}")
    rows_target, rows_source = landmark_fit_rows(ops_source, ops_target, landmarks, k_source, k_target, times=times)
    scale = np.sqrt(weight * k_target / float(np.sum(rows_target**2)))
    rows_target, rows_source = scale * rows_target, scale * rows_source
    gram = np.eye(k_target) + rows_target.T @ rows_target
    return np.linalg.solve(gram, projection + rows_target.T @ rows_source)


# ----------------------------------------------------------------------------- agreement of a candidate map


def _area_scale(vertices: np.ndarray, faces: np.ndarray) -> float:
    return float(np.sqrt(surface_area(vertices, faces)))


def _one_rings(faces: np.ndarray, vertex_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each vertex of ``vertex_ids`` (L,) with its one-ring neighbours in the triangles ``faces`` (m, 3):
    (members (M,), owner (M,)), owner[r] the position in ``vertex_ids`` whose ring holds members[r]."""
    members, owner = [], []
    for position, vertex in enumerate(vertex_ids):
        ring = np.unique(np.concatenate([[vertex], faces[np.any(faces == vertex, axis=1)].ravel()]))
        members.append(ring)
        owner.append(np.full(len(ring), position))
    return np.concatenate(members).astype(np.int64), np.concatenate(owner).astype(np.int64)


def _ring_means(values: np.ndarray, owner: np.ndarray, count: int) -> np.ndarray:
    return np.bincount(owner, weights=values, minlength=count) / np.maximum(np.bincount(owner, minlength=count), 1)


def landmark_distances(p2p_ST: np.ndarray, landmarks, vertices_target: np.ndarray, faces_target: np.ndarray, *,
                       faces_source: np.ndarray | None = None, geodesic: bool = True) -> np.ndarray:
    """For each landmark (i_S, j_T), how far the source -> target map ``p2p_ST`` (n_S,) lands from the partner:
    the distance on the target (vertices (n_T, 3), faces (m, 3)) between ``p2p_ST[i_S]`` and ``j_T``, divided by
    the square root of the target's area (the benchmark's normalisation): (L,) float64. With ``faces_source`` the
    mean over i_S and its one-ring neighbours on the source instead, so that a map whose landmark vertices were
    pinned (:func:`pin`) still shows whether it keeps them (a pinned vertex alone always agrees). ``geodesic``:
    heat-method geodesic distances (one solve per landmark), else Euclidean (a tail laid on a leg can be near in
    space)."""
    landmarks = _checked_landmarks(landmarks, len(p2p_ST), len(vertices_target))
    if len(landmarks) == 0:
        return np.zeros(0)
    p2p_ST = np.asarray(p2p_ST, dtype=np.int64)
    if faces_source is not None:
        members, owner = _one_rings(np.asarray(faces_source), landmarks[:, 0])
    else:
        members, owner = landmarks[:, 0], np.arange(len(landmarks))
    reached = p2p_ST[members]
    if geodesic:
        rows = geodesic_distances(vertices_target, faces_target, landmarks[:, 1])  # (L, n_T)
        distances = rows[owner, reached]
    else:
        distances = np.linalg.norm(vertices_target[reached] - vertices_target[landmarks[owner, 1]], axis=1)
    return _ring_means(distances, owner, len(landmarks)) / _area_scale(vertices_target, faces_target)


def landmark_agreement(p2p_ST: np.ndarray, landmarks, vertices_target: np.ndarray, faces_target: np.ndarray, *,
                       faces_source: np.ndarray | None = None, geodesic: bool = True) -> float:
    """How well a candidate source -> target map ``p2p_ST`` (n_S,) keeps the landmarks: the mean of
    :func:`landmark_distances` (0: every landmark on its partner; a map that keeps them stays below
    KEEPS_LANDMARKS_BELOW, a mirror-flipped one lands about a body width away). Pass ``faces_source`` for maps whose
    landmarks are pinned. No landmarks: 0. For the other direction pass ``p2p_TS``, ``landmarks[:, ::-1]`` and the
    meshes the other way round."""
    distances = landmark_distances(p2p_ST, landmarks, vertices_target, faces_target, faces_source=faces_source,
                                   geodesic=geodesic)
    return float(distances.mean()) if len(distances) else 0.0


class LandmarkCheck:
    """Scores candidate map pairs of one mesh pair by their landmarks, the geodesic distances from the landmarks
    computed once: ``check(p2p_ST, p2p_TS)`` is the mean of :func:`landmark_agreement` (with the one-rings, so
    pinned maps are judged too) in both directions (the source -> target map at the source landmarks' rings,
    measured on the target, and the target -> source map at the target landmarks' rings, measured on the source).
    :meth:`keeps` says whether that is below ``tolerance`` (KEEPS_LANDMARKS_BELOW), and :meth:`preferred` chooses
    between candidates: a candidate that breaks the landmarks loses against one that keeps them.

    vertices_* (n, 3), faces_* (m, 3) of both meshes (internal numbering), ``landmarks`` (L, 2). On the sample pair
    with one landmark on the mirrored partner, the learned map (which ignores it) scored 0.34 and the WKS map (which
    follows it) 0.017."""

    def __init__(self, landmarks, vertices_source: np.ndarray, faces_source: np.ndarray, vertices_target: np.ndarray,
                 faces_target: np.ndarray, *, tolerance: float = KEEPS_LANDMARKS_BELOW):
        self.landmarks = _checked_landmarks(landmarks, len(vertices_source), len(vertices_target))
        self.tolerance = float(tolerance)
        if len(self.landmarks):
            self._on_target = geodesic_distances(vertices_target, faces_target, self.landmarks[:, 1]) / _area_scale(
                vertices_target, faces_target)
            self._on_source = geodesic_distances(vertices_source, faces_source, self.landmarks[:, 0]) / _area_scale(
                vertices_source, faces_source)
            self._rings_source = _one_rings(np.asarray(faces_source), self.landmarks[:, 0])
            self._rings_target = _one_rings(np.asarray(faces_target), self.landmarks[:, 1])

    def __call__(self, p2p_ST: np.ndarray, p2p_TS: np.ndarray) -> float:
        if len(self.landmarks) == 0:
            return 0.0
        count = len(self.landmarks)
        members, owner = self._rings_source
        forward = _ring_means(self._on_target[owner, np.asarray(p2p_ST)[members]], owner, count)
        members, owner = self._rings_target
        backward = _ring_means(self._on_source[owner, np.asarray(p2p_TS)[members]], owner, count)
        return float(0.5 * (forward.mean() + backward.mean()))

    def keeps(self, p2p_ST: np.ndarray, p2p_TS: np.ndarray) -> bool:
        return self(p2p_ST, p2p_TS) < self.tolerance

    def preferred(self, candidates) -> int:
        """Index of the candidate to keep among ``candidates``, a sequence of (p2p_ST, p2p_TS, inconsistency): the
        lowest inconsistency among those that keep the landmarks, or, when none does, the one that breaks them
        least (lowest score)."""
        candidates = list(candidates)
        if not candidates:
            raise ValueError("no candidate maps to choose from")
        scores = [self(p2p_ST, p2p_TS) for p2p_ST, p2p_TS, _ in candidates]
        keeping = [index for index, score in enumerate(scores) if score < self.tolerance]
        if keeping:
            return min(keeping, key=lambda index: candidates[index][2])
        return int(np.argmin(scores))


# ----------------------------------------------------------------------------- benchmark landmarks


def farthest_point_landmarks(vertices_source: np.ndarray, gt_pairs, n: int, seed: int = 0) -> np.ndarray:
    """N ground-truth landmark pairs spread over the source by farthest-point sampling, for ``evaluate --landmarks
    N``: (n, 2) int64 rows of ``gt_pairs``.

    ``gt_pairs`` (P, 2): candidate (source vertex, target vertex) pairs, e.g. ``(A_vts[k], B_vts[k])`` of a
    benchmark pair (the source ids index ``vertices_source`` (n_S, 3)). A source vertex listed with several targets
    counts once, with its first target. The first pair is drawn with ``np.random.default_rng(seed)``; each next one
    is the pair whose source vertex is farthest (Euclidean, in the source's coordinates) from those chosen so far;
    the same arguments give the same pairs. ValueError when ``n`` exceeds the number of distinct source vertices."""
    pairs = np.asarray(gt_pairs)
    if pairs.ndim != 2 or pairs.shape[1] != 2 or (pairs.size and pairs.dtype.kind not in "iu"):
        raise ValueError(f"gt_pairs must be an (P, 2) integer array of (source, target) vertex pairs, got "
                         f"{pairs.dtype} {pairs.shape}")
    vertices_source = np.asarray(vertices_source, np.float64)
    n = int(n)
    if n < 0:
        raise ValueError(f"the number of landmarks must be >= 0, not {n}")
    if n == 0:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = pairs.astype(np.int64)
    if pairs[:, 0].min() < 0 or pairs[:, 0].max() >= len(vertices_source):
        raise ValueError(f"gt_pairs source vertices must lie in [0, {len(vertices_source)})")
    _, first = np.unique(pairs[:, 0], return_index=True)
    distinct = pairs[np.sort(first)]
    if n > len(distinct):
        raise ValueError(f"asked for {n} landmarks but the ground truth has {len(distinct)} distinct source vertices")
    points = vertices_source[distinct[:, 0]]
    chosen = [int(np.random.default_rng(seed).integers(len(distinct)))]
    nearest = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(n - 1):
        chosen.append(int(nearest.argmax()))
        nearest = np.minimum(nearest, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return distinct[chosen]


# ----------------------------------------------------------------------------- where to place the next landmark


def suggestion_scores(vertices_source: np.ndarray, faces_source: np.ndarray, p2p_ST: np.ndarray, p2p_TS: np.ndarray,
                      *, rings: int = SUGGESTION_RINGS) -> np.ndarray:
    """How little the maps can be trusted around each source vertex: (n_S,) float64, the round-trip distance
    (:func:`matcher.spectral.confidence.round_trip_distances` of ``p2p_TS[p2p_ST]``, divided by sqrt(source
    area)) averaged over the vertex and its ``rings`` edge rings (vertices (n_S, 3), faces (m, 3) of the source;
    ``p2p_ST`` (n_S,), ``p2p_TS`` (n_T,), all in one numbering). -inf on vertices outside every triangle."""
    vertices_source = np.asarray(vertices_source, dtype=np.float64)
    faces_source = np.asarray(faces_source, dtype=np.int64)
    distances = round_trip_distances(vertices_source, faces_source, p2p_ST, p2p_TS)
    n = len(distances)
    neighbourhood = closed_neighbourhood(faces_source, n)
    smoothed, weights = distances.copy(), np.ones(n)
    for _ in range(int(rings)):
        smoothed, weights = neighbourhood @ smoothed, neighbourhood @ weights
    smoothed = smoothed / weights
    in_surface = np.zeros(n, dtype=bool)
    in_surface[faces_source.ravel()] = True
    smoothed[~in_surface] = -np.inf
    return smoothed


def suggest_landmark(vertices_source: np.ndarray, faces_source: np.ndarray, p2p_ST: np.ndarray, p2p_TS: np.ndarray,
                     *, placed=(), allowed=None, rings: int = SUGGESTION_RINGS, keep_away: float = SUGGESTION_KEEP_AWAY,
                     min_distance: float = SUGGESTION_MIN_DISTANCE) -> int | None:
    """Where the next landmark would help most: the source vertex with the largest :func:`suggestion_scores` (the
    round trip source -> target -> source averaged over ``rings`` edge rings), at least ``keep_away`` (Euclidean, x
    sqrt(source area)) from every vertex of ``placed`` (source vertices of the landmarks placed), among ``allowed``
    (source vertex ids, e.g. those with ground truth; None: all). None when no vertex is left, or when the largest
    score is below ``min_distance`` (every round trip comes back). Arrays as in :func:`suggestion_scores`; the
    viewer's "Suggest Next Landmark" and ``evaluate --landmark-placement suggested``."""
    scores = suggestion_scores(vertices_source, faces_source, p2p_ST, p2p_TS, rings=rings)
    vertices_source = np.asarray(vertices_source, dtype=np.float64)
    placed = _checked_vertices(np.asarray(placed, dtype=np.int64).ravel(), len(scores))
    if allowed is not None:
        allowed = _checked_vertices(np.asarray(allowed).ravel(), len(scores))
        mask = np.full(len(scores), -np.inf)
        mask[allowed] = 0.0
        scores = scores + mask
    if len(placed):
        scale = np.sqrt(vertex_areas(vertices_source, faces_source).sum())
        points = vertices_source / scale
        candidates = np.flatnonzero(np.isfinite(scores))
        near = np.full(len(scores), np.inf)
        for vertex in placed:   # one landmark at a time: (n,) memory instead of (n, L)
            near[candidates] = np.minimum(near[candidates],
                                          np.linalg.norm(points[candidates] - points[vertex], axis=1))
        scores[near < keep_away] = -np.inf
    best = int(np.argmax(scores))
    return best if np.isfinite(scores[best]) and scores[best] >= min_distance else None
