"""Which way is up for a mesh (no Qt, no VTK): the choices, an automatic guess, and the per-folder memory key.

The guess keeps to the Y axis, the convention of the scan datasets (FAUST, SCAPE, SMAL), and only picks its
sign: a body carries its surface area above thin legs, so up is the direction of Y in which the area-weighted
centroid of the surface lies beyond the centre of the bounding box (SMAL_r's animals, stored legs up, come out
-Y; FAUST's humans +Y). Without clear evidence (the centroid within 1% of the extent from the centre) it says +Y.
Z-up collections (TOSCA) are set once by hand: the choice is remembered for the mesh's folder.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from matcher.geometry.triangles import face_areas

UP_AXES = {"+Y": (0.0, 1.0, 0.0), "-Y": (0.0, -1.0, 0.0), "+Z": (0.0, 0.0, 1.0), "-Z": (0.0, 0.0, -1.0)}
DEFAULT_UP = "+Y"
EVIDENCE = 0.01   # the centroid's offset from the box centre, as a fraction of the extent, that decides the sign
GUESS_FACES = 200_000   # faces a guess looks at, at most (an even subsample of larger meshes)


def up_vector(axis: str) -> np.ndarray:
    """The unit vector (3,) of an up-axis name ('+Y', '-Y', '+Z', '-Z'); ValueError for another name."""
    if axis not in UP_AXES:
        raise ValueError(f"unknown up axis {axis!r}: use one of {', '.join(UP_AXES)}")
    return np.array(UP_AXES[axis])


_UP_FRAMES = {"+Y": ((1, 0, 0), (0, 1, 0), (0, 0, 1)), "-Y": ((1, 0, 0), (0, -1, 0), (0, 0, -1)),
              "+Z": ((1, 0, 0), (0, 0, 1), (0, -1, 0)), "-Z": ((1, 0, 0), (0, 0, -1), (0, 1, 0))}


def up_frame(axis: str) -> np.ndarray:
    """The rotation (3, 3) taking world coordinates to those of a frame whose second axis is the up axis `axis`
    ('+Y', '-Y', '+Z', '-Z'): two meshes with different up axes are seen alike when a camera direction has the same
    coordinates in their frames (``frame_B.T @ frame_A`` turns A's directions into B's)."""
    up_vector(axis)
    return np.array(_UP_FRAMES[axis], dtype=np.float64)


def guess_up_axis(vertices: np.ndarray, faces: np.ndarray) -> str:
    """'+Y' or '-Y' for a surface (n,3) vertices, (m,3) triangles: see the module docstring."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0 or len(vertices) == 0:
        return DEFAULT_UP
    if len(faces) > GUESS_FACES:   # an even subsample is as good a witness and 10x cheaper on a 1M mesh
        faces = faces[:: -(-len(faces) // GUESS_FACES)]
    areas = face_areas(vertices, faces)
    total = float(areas.sum())
    low, high = float(vertices[:, 1].min()), float(vertices[:, 1].max())
    if not np.isfinite(total) or total <= 0 or high <= low:
        return DEFAULT_UP
    centroid = float((areas * vertices[faces][:, :, 1].mean(axis=1)).sum() / total)
    offset = (centroid - 0.5 * (low + high)) / (high - low)
    return "-Y" if offset < -EVIDENCE else "+Y"


def folder_key(mesh_path) -> str | None:
    """The QSettings key under which the up axis chosen for the meshes of `mesh_path`'s folder is kept (None
    without a path)."""
    if mesh_path is None:
        return None
    folder = Path(mesh_path).resolve().parent.as_posix().strip("/").replace("/", "|")
    return f"view/up_axis/{folder}"
