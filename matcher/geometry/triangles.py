"""Per-triangle quantities of a surface given as vertices (n, 3) float and faces (m, 3) int (0-based).

One place for the edge cross product that the mesh checks, the operators, the geodesics, the confidence criteria,
the deformations and the viewer's colourings all need.
"""
from __future__ import annotations

import numpy as np

__all__ = ["face_areas", "face_normals", "vertex_normals"]


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unnormalised face normals (m, 3): (v1 - v0) x (v2 - v0) of each triangle (v0, v1, v2), so their length is
    twice the triangle's area and their direction follows the winding (right-hand rule)."""
    corners = vertices[faces]
    return np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangle areas (m,)."""
    return 0.5 * np.linalg.norm(face_normals(vertices, faces), axis=1)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit vertex normals (n, 3): the sum of the adjacent faces' normals weighted by their areas, normalised (a
    vertex in no face gets a zero normal)."""
    normals = np.zeros_like(np.asarray(vertices, dtype=np.float64))
    normals_of_faces = face_normals(vertices, faces)  # length = 2 area
    for corner in range(3):
        np.add.at(normals, faces[:, corner], normals_of_faces)
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
