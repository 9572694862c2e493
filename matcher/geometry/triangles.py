"""Per-triangle quantities of a surface given as vertices (n, 3) float and faces (m, 3) int (0-based).

One place for the edge cross product that the mesh checks, the operators, the geodesics, the confidence criteria,
the deformations and the viewer's colourings all need.
"""
from __future__ import annotations

import numpy as np

__all__ = ["face_areas", "face_normals"]


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unnormalised face normals (m, 3): (v1 - v0) x (v2 - v0) of each triangle (v0, v1, v2), so their length is
    twice the triangle's area and their direction follows the winding (right-hand rule)."""
    corners = vertices[faces]
    return np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangle areas (m,)."""
    return 0.5 * np.linalg.norm(face_normals(vertices, faces), axis=1)
