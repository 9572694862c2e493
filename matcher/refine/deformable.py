"""Deformation-aware refinement of a point map pair: ZoomOut with each shape smoothly displaced onto the other.

ZoomOut (:mod:`matcher.refine.zoomout`) matches spectral embeddings only, which assumes the shapes' eigenfunctions
correspond: far from a near-isometry (a limb 1.5x longer, a torso scaled) the high frequencies do not, and ZoomOut
locks a slid map in. Here, as in Smooth Shells (Eisenberger et al. 2020), the shapes' own positions join the
embedding: at each size k of a schedule the source is displaced toward the images of its vertices by the smoothest
field that can do so, the least-squares fit in its first k eigenfunctions (orthonormal in the mass matrix M),

    Y_S = X_S + Phi_S[:, :k] Phi_S[:, :k]^T M_S (X_T[p2p_ST] - X_S)                       (n_S, 3),

and the target toward the preimages of its vertices likewise (Y_T). A smooth field follows a stretched limb, a
bent pose and a scaled torso, so the displaced source lies on the target where the map is right and off it where
the map slid. The maps are then made again by nearest neighbours, both directions, in an embedding that asks for
properness and bijectivity at once (Ren et al. 2021, Discrete optimisation for shape matching): for i -> j

    |Y_S(i) - X_T(j)|^2 + |X_S(i) - Y_T(j)|^2                    positions, weighted by ``coordinate_weight``^2
  + |Phi_S(i) C_TS - Phi_T(j)|^2 + |Phi_S(i) - Phi_T(j) C_ST|^2  spectral, C_TS = Phi_S^T M_S Phi_T[p2p_ST] (k, k)
  + |N(Y_S)(i) - N_T(j)|^2 + |N_S(i) - N(Y_T)(j)|^2               unit normals, weighted by ``normal_weight``^2

(rows of Phi are the vertices' embeddings; C_TS takes target functions to source ones, C_ST = Phi_T^T M_T
Phi_S[p2p_TS]). The normals keep surfaces that touch (an arm against the torso) apart. Positions are divided and
eigenfunctions multiplied by sqrt(area), so both shapes count as unit-area ones whatever their scale. The result is
a candidate only: :mod:`matcher.pipeline.matching` keeps it when its confidence verdict is better.
"""
from __future__ import annotations

import numpy as np

from matcher.geometry.operators import SpectralOperators
from matcher.geometry.triangles import vertex_normals
from matcher.progress import StopCallback, check_cancelled
from matcher.spectral.nearest import knn


def refine_deformable(
    p2p_ST: np.ndarray,
    p2p_TS: np.ndarray,
    vertices_source: np.ndarray,
    faces_source: np.ndarray,
    ops_source: SpectralOperators,
    vertices_target: np.ndarray,
    faces_target: np.ndarray,
    ops_target: SpectralOperators,
    *,
    sizes: tuple[int, ...],
    coordinate_weight: float,
    normal_weight: float,
    should_stop: StopCallback | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The maps p2p_ST (n_S,) source -> target and p2p_TS (n_T,) target -> source (one numbering with the vertices
    (n, 3), faces (m, 3) and operators) refined as the module docstring says, one pass per size in ``sizes`` (each
    at most the operators' k; the pipeline's values are ``Tuning.deformable_*``). Returns the refined ``(p2p_ST, p2p_TS)``. ``should_stop`` is polled between sizes."""
    if max(sizes) > min(ops_source.k, ops_target.k):
        raise ValueError(f"refinement sizes up to {max(sizes)} need that many eigenfunctions "
                         f"(the operators have {ops_source.k} and {ops_target.k})")
    source = _UnitShape(vertices_source, faces_source, ops_source)
    target = _UnitShape(vertices_target, faces_target, ops_target)
    p2p_ST, p2p_TS = np.asarray(p2p_ST), np.asarray(p2p_TS)
    for k in sizes:
        check_cancelled(should_stop, "deformable refinement")
        displaced_source = source.displaced_toward(target.positions[p2p_ST], k)  # (n_S, 3)
        displaced_target = target.displaced_toward(source.positions[p2p_TS], k)  # (n_T, 3)
        C_TS = source.project(target.basis[p2p_ST, :k], k)  # (k, k) target functions -> source functions
        C_ST = target.project(source.basis[p2p_TS, :k], k)  # (k, k) source functions -> target functions
        normals_source, normals_target = source.normals(displaced_source), target.normals(displaced_target)
        source_rows = [coordinate_weight * displaced_source, coordinate_weight * source.positions,
                       source.basis[:, :k] @ C_TS, source.basis[:, :k],
                       normal_weight * normals_source, normal_weight * source.own_normals]
        target_rows = [coordinate_weight * target.positions, coordinate_weight * displaced_target,
                       target.basis[:, :k], target.basis[:, :k] @ C_ST,
                       normal_weight * target.own_normals, normal_weight * normals_target]
        # i -> j and j -> i compare the same terms, so the target's query is the source's database with halves swapped
        new_ST = knn(np.hstack(source_rows), np.hstack(target_rows))
        new_TS = knn(np.hstack(_halves_swapped(target_rows)), np.hstack(_halves_swapped(source_rows)))
        p2p_ST, p2p_TS = new_ST, new_TS
    return p2p_ST, p2p_TS


def _halves_swapped(rows: list[np.ndarray]) -> list[np.ndarray]:
    """[a, b, c, d, e, f] -> [b, a, d, c, f, e]: each term's two sides exchanged."""
    return [rows[index ^ 1] for index in range(len(rows))]


class _UnitShape:
    """One shape scaled to unit area: ``positions`` (n, 3) / sqrt(area), ``basis`` (n, k) eigenfunctions x sqrt(area)
    (orthonormal in ``weights`` = mass / area), its faces and its own unit vertex normals."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, ops: SpectralOperators):
        area = float(ops.mass.sum())
        self.positions = np.asarray(vertices, dtype=np.float64) / np.sqrt(area)
        self.basis = ops.evecs * np.sqrt(area)
        self.weights = ops.mass / area
        self.faces = faces
        self.own_normals = vertex_normals(self.positions, faces)

    def project(self, functions: np.ndarray, k: int) -> np.ndarray:
        """Coefficients (k, d) of ``functions`` (n, d) in the first k basis functions."""
        return self.basis[:, :k].T @ (self.weights[:, None] * functions)

    def displaced_toward(self, goals: np.ndarray, k: int) -> np.ndarray:
        """The positions moved toward ``goals`` (n, 3) by the least-squares displacement in the first k basis
        functions (n, 3)."""
        return self.positions + self.basis[:, :k] @ self.project(goals - self.positions, k)

    def normals(self, positions: np.ndarray) -> np.ndarray:
        """Unit vertex normals (n, 3) of the shape's faces at other ``positions`` (n, 3)."""
        return vertex_normals(positions, self.faces)
