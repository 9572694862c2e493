"""Pure numpy colorings and map-quality measures for a pair of meshes (no Qt, no VTK).

Every array uses the **user vertex numbering** of the meshes (the order of the file). A point map
``p2p_ST`` has shape ``(n_S,)``: ``p2p_ST[i]`` is the target vertex matched to source vertex ``i``.
Ground truth is a list of template points: pairs ``(gt_source[k], gt_target[k])`` (both ``(K,)``,
0-based), as in the ``.vts`` convention of the shape-matching benchmarks. A mirrored ground truth pairs
``(sym_source[k], gt_target[k])``.

Distances are measured on the target scaled to unit total surface area (Euclidean here; the caller can
pass geodesic distances instead), the benchmark normalisation ``d / sqrt(area)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from matcher.geometry.triangles import face_areas, face_normals

FLIPPED = -1
DEGENERATE = 0
PRESERVED = 1


# ---------------------------------------------------------------------------------------------- geometry


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (n,3) following the winding of `faces`; zero for isolated vertices."""
    weighted = face_normals(vertices, faces)
    corners = np.asarray(faces).ravel()   # face-major, as np.repeat(weighted[:, axis], 3)
    normals = np.stack([np.bincount(corners, weights=np.repeat(weighted[:, axis], 3), minlength=len(vertices))
                        for axis in range(3)], axis=1)
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, lengths, out=np.zeros_like(normals), where=lengths > 0)


def unit_area_vertices(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Vertices (n,3) centred at their mean and scaled so the surface has unit total area."""
    area = float(face_areas(vertices, faces).sum())
    if not np.isfinite(area) or area <= 0:
        raise ValueError("mesh has zero surface area")
    return (vertices - vertices.mean(axis=0)) / np.sqrt(area)


def euclidean_distances(points: np.ndarray, ids_a: np.ndarray, ids_b: np.ndarray) -> np.ndarray:
    """Distances (p,) between ``points[ids_a[i]]`` and ``points[ids_b[i]]``; points (n,3)."""
    return np.linalg.norm(points[ids_a] - points[ids_b], axis=1)


def vertex_values_from_faces(faces: np.ndarray, face_values: np.ndarray, weights: np.ndarray, n_vertices: int
                             ) -> np.ndarray:
    """Weighted mean (n,) over the incident faces of each vertex of per-face values (m,); NaN if isolated."""
    totals = np.zeros(n_vertices)
    weight_sums = np.zeros(n_vertices)
    for corner in range(3):
        np.add.at(totals, faces[:, corner], weights * face_values)
        np.add.at(weight_sums, faces[:, corner], weights)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(weight_sums > 0, totals / weight_sums, np.nan)


# ---------------------------------------------------------------------------------------------- colors


def coordinate_colors(vertices: np.ndarray) -> np.ndarray:
    """Smooth colormap (n,3) uint8 of a surface: normalised x, y, z -> R, G, B.

    Coordinates are min-max normalised per axis, then lifted with a gamma of 0.8 and kept inside
    [0.12, 0.95] so no part goes black or white and neighbouring regions stay distinguishable.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    span = np.where(high - low > 0, high - low, 1.0)
    normalized = (vertices - low) / span
    rgb = 0.12 + 0.83 * normalized ** 0.8
    return np.clip(np.round(rgb * 255), 0, 255).astype(np.uint8)


def transfer_through_map(target_values: np.ndarray, p2p_ST: np.ndarray) -> np.ndarray:
    """Values on the source (n_S, ...) pulled back from the target (n_T, ...): ``target_values[p2p_ST]``."""
    return np.asarray(target_values)[np.asarray(p2p_ST, dtype=np.int64)]


def planar_uv(vertices: np.ndarray, repeats: float = 1.0) -> np.ndarray:
    """Texture coordinates (n,2) by projecting onto the two principal axes of the vertices (n,3).

    One uniform scale (the larger extent maps to [0, repeats]) keeps checker squares square.
    """
    centred = np.asarray(vertices, dtype=np.float64) - np.mean(vertices, axis=0)
    _, _, axes = np.linalg.svd(centred, full_matrices=False)
    projected = centred @ axes[:2].T
    projected -= projected.min(axis=0)
    extent = float(projected.max()) or 1.0
    return projected / extent * repeats


def checkerboard_image(size: int = 512, squares: int = 12,
                       dark: tuple[int, int, int] = (38, 70, 140),
                       light: tuple[int, int, int] = (240, 226, 190)) -> np.ndarray:
    """RGB checkerboard (size, size, 3) uint8 with `squares` squares per side."""
    cells = (np.arange(size) * squares) // size
    pattern = (cells[:, None] + cells[None, :]) % 2
    return np.where(pattern[..., None] == 0, np.array(dark, np.uint8), np.array(light, np.uint8))


# ---------------------------------------------------------------------------------------------- errors


@dataclass(frozen=True)
class MapErrors:
    """Error of a point map against ground truth.

    per_point (K,): error of each ground-truth pair (normalised target distance);
    per_vertex (n_S,): error at each source vertex that appears in the ground truth (mean over its
    pairs), NaN elsewhere; mean: mean of per_point (the benchmark number, before the x100).
    """

    per_point: np.ndarray
    per_vertex: np.ndarray
    mean: float


def map_errors(p2p_ST: np.ndarray, gt_source: np.ndarray, gt_target: np.ndarray,
               target_points: np.ndarray, distances: np.ndarray | None = None) -> MapErrors:
    """Errors of `p2p_ST` (n_S,) on the ground-truth pairs ``(gt_source[k], gt_target[k])``.

    target_points (n_T,3): the target scaled to unit area (see `unit_area_vertices`). `distances` (K,)
    may replace the Euclidean distance between ``p2p_ST[gt_source]`` and ``gt_target`` (e.g. geodesic).
    """
    p2p_ST = np.asarray(p2p_ST, dtype=np.int64)
    predicted = p2p_ST[gt_source]
    per_point = euclidean_distances(target_points, predicted, gt_target) if distances is None else distances
    per_vertex = _scatter_mean(gt_source, per_point, p2p_ST.shape[0])
    mean = float(per_point.mean()) if per_point.size else float("nan")
    return MapErrors(per_point=per_point, per_vertex=per_vertex, mean=mean)


def spread_to_nearest(values: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Values (n,) with NaN where unknown, each NaN replaced by the value of the nearest known vertex (Euclidean,
    points (n,3)); unchanged when none or all are known."""
    values = np.asarray(values, dtype=np.float64)
    known = np.flatnonzero(np.isfinite(values))
    if known.size == 0 or known.size == values.size:
        return values.copy()
    from scipy.spatial import cKDTree

    unknown = np.flatnonzero(~np.isfinite(values))
    _, nearest = cKDTree(np.asarray(points, dtype=np.float64)[known]).query(points[unknown])
    spread = values.copy()
    spread[unknown] = values[known[nearest]]
    return spread


def _scatter_mean(indices: np.ndarray, values: np.ndarray, size: int) -> np.ndarray:
    totals = np.bincount(indices, weights=values, minlength=size)
    counts = np.bincount(indices, minlength=size)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, totals / np.maximum(counts, 1), np.nan)


def dense_ground_truth(gt_source: np.ndarray, gt_target: np.ndarray, n_source: int) -> np.ndarray:
    """Source->target ground truth as a dense array (n_S,) int64, -1 where a source vertex has none."""
    dense = np.full(n_source, -1, dtype=np.int64)
    dense[gt_source] = gt_target
    return dense


# ---------------------------------------------------------------------------------------------- flips


@dataclass(frozen=True)
class FlipResult:
    """Local orientation of a point map.

    face_state (m_S,) int8: PRESERVED (1), FLIPPED (-1) or DEGENERATE (0, image triangle has zero area);
    vertex_flipped (n_S,): area fraction of the faces around each source vertex that are flipped;
    flipped_fraction: flipped source area / total source area.
    """

    face_state: np.ndarray
    vertex_flipped: np.ndarray
    flipped_fraction: float


def orientation_flips(source_vertices: np.ndarray, source_faces: np.ndarray,
                      target_vertices: np.ndarray, target_faces: np.ndarray, p2p_ST: np.ndarray) -> FlipResult:
    """Detect triangles of the source whose image through `p2p_ST` (n_S,) is flipped on the target.

    Each source triangle (a, b, c) maps to the target vertices (p[a], p[b], p[c]). Its orientation is
    ``sign(dot(n_T, (x_pb - x_pa) x (x_pc - x_pa)))`` with n_T the mean target vertex normal at the three
    image vertices: negative = flipped (an orientation-reversing map such as a left-right mirror),
    zero = collapsed image. Both meshes are assumed consistently oriented (outward winding).
    """
    p2p_ST = np.asarray(p2p_ST, dtype=np.int64)
    image = p2p_ST[source_faces]
    image_cross = face_normals(target_vertices, image)
    normals_T = vertex_normals(target_vertices, target_faces)[image].sum(axis=1)
    alignment = np.einsum("ij,ij->i", normals_T, image_cross)
    scale = np.linalg.norm(image_cross, axis=1) * np.linalg.norm(normals_T, axis=1)
    state = np.full(len(source_faces), DEGENERATE, dtype=np.int8)
    meaningful = scale > 0
    state[meaningful & (alignment > 1e-12 * scale)] = PRESERVED
    state[meaningful & (alignment < -1e-12 * scale)] = FLIPPED
    areas = face_areas(source_vertices, source_faces)
    flipped = (state == FLIPPED).astype(np.float64)
    total_area = float(areas.sum())
    fraction = float(areas[state == FLIPPED].sum() / total_area) if total_area > 0 else float("nan")
    vertex_flipped = vertex_values_from_faces(source_faces, flipped, areas, len(source_vertices))
    return FlipResult(face_state=state, vertex_flipped=vertex_flipped, flipped_fraction=fraction)


# ---------------------------------------------------------------------------------------------- symmetry


@dataclass(frozen=True)
class MirrorComparison:
    """Where a map follows the mirrored (orientation-reversing) ground truth rather than the direct one.

    per_vertex (n_S,): 1.0 where the image is closer to the mirrored gt target than to the direct one,
    0.0 where it is closer to the direct one (ties count as direct), NaN where either is unknown;
    mirrored_fraction: share of the compared vertices at 1.0;
    mean_direct / mean_mirrored: mean errors against each ground truth over the template points;
    pair_flipped: the benchmark's pair-level flip verdict (mean_mirrored < mean_direct).
    """

    per_vertex: np.ndarray
    mirrored_fraction: float
    mean_direct: float
    mean_mirrored: float
    pair_flipped: bool


def mirror_comparison(p2p_ST: np.ndarray, gt_source: np.ndarray, gt_target: np.ndarray, sym_source: np.ndarray,
                      target_points: np.ndarray) -> MirrorComparison:
    """Compare `p2p_ST` (n_S,) with the direct pairs (gt_source[k], gt_target[k]) and the mirrored pairs
    (sym_source[k], gt_target[k]); target_points (n_T,3) the unit-area target."""
    p2p_ST = np.asarray(p2p_ST, dtype=np.int64)
    n_source = p2p_ST.shape[0]
    direct = dense_ground_truth(gt_source, gt_target, n_source)
    mirrored = dense_ground_truth(sym_source, gt_target, n_source)
    known = np.flatnonzero((direct >= 0) & (mirrored >= 0))
    image = target_points[p2p_ST[known]]
    to_direct = np.linalg.norm(image - target_points[direct[known]], axis=1)
    to_mirrored = np.linalg.norm(image - target_points[mirrored[known]], axis=1)
    per_vertex = np.full(n_source, np.nan)
    per_vertex[known] = (to_mirrored < to_direct).astype(np.float64)
    fraction = float(per_vertex[known].mean()) if known.size else float("nan")
    mean_direct = float(euclidean_distances(target_points, p2p_ST[gt_source], gt_target).mean())
    mean_mirrored = float(euclidean_distances(target_points, p2p_ST[sym_source], gt_target).mean())
    return MirrorComparison(per_vertex=per_vertex, mirrored_fraction=fraction, mean_direct=mean_direct,
                            mean_mirrored=mean_mirrored, pair_flipped=mean_mirrored < mean_direct)


def map_disagreement(p2p_a: np.ndarray, p2p_b: np.ndarray, target_points: np.ndarray) -> np.ndarray:
    """Distance (n_S,) on the unit-area target between the images of each source vertex under two maps."""
    return euclidean_distances(target_points, np.asarray(p2p_a, np.int64), np.asarray(p2p_b, np.int64))

