"""Geodesic distances on triangle meshes (heat method) and a disk cache for benchmark ground truth.

Distances are computed with the heat method (Crane, Weischedel, Wardetzky 2013) as implemented by
potpourri3d (``MeshHeatMethodDistanceSolver``, default time step, intrinsic-Delaunay "robust"
Laplacian). They are in the units of the vertex coordinates given, i.e. the mesh file's own units
when called with ``Mesh.input_vertices``; the benchmark protocol divides them by sqrt(surface area).
"""

from __future__ import annotations

import os
import tempfile
import warnings
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import potpourri3d

from matcher.geometry.triangles import face_areas
from matcher.io import cache

GEODESIC_METHOD = "heat method (potpourri3d MeshHeatMethodDistanceSolver, t_coef=1, robust intrinsic Laplacian)"

# Part of every cache key: change it when the way distances are computed changes.
_CACHE_FORMAT = "heat-t1-robust-float32"
_SOLVER_CACHE_SIZE = 4
_solvers: OrderedDict[str, potpourri3d.MeshHeatMethodDistanceSolver] = OrderedDict()


def geodesic_cache_dir() -> Path | None:
    """Folder of cached ground-truth distances, ``<cache root>/geodesics`` (see `matcher.io.cache.cache_root`),
    or None when caching is disabled (``CORRVIEW_CACHE=off``)."""
    root = cache.cache_root()
    return None if root is None else root / "geodesics"


def surface_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Total area of the triangles `faces` (m,3) over `vertices` (n,3), in squared coordinate units."""
    vertices, faces = _checked_mesh(vertices, faces)
    return float(face_areas(vertices, faces).sum())


def geodesic_distances(mesh_vertices: np.ndarray, faces: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """Heat-method geodesic distances from each source vertex to every vertex.

    mesh_vertices (n,3) float, faces (m,3) int (0-based), sources (s,) int vertex ids.
    Returns (s, n) float64: row r holds the distances from vertex ``sources[r]`` to all n vertices,
    in the units of `mesh_vertices`. The solver (one sparse factorisation) is built once per mesh
    content and reused across calls for the few most recently used meshes.
    """
    vertices, faces = _checked_mesh(mesh_vertices, faces)
    return _distance_rows(vertices, faces, _checked_sources(sources, len(vertices)), np.float64)


@dataclass(frozen=True)
class SourceDistances:
    """Geodesic distances from a set of source vertices of one mesh to all its vertices.

    sources (s,) int64, sorted and unique vertex ids; distances (s, n) float32 (may be a read-only
    memory map of the cache file), row r = distances from ``sources[r]``, in mesh file units.
    """

    sources: np.ndarray
    distances: np.ndarray

    def rows_of(self, vertices: np.ndarray) -> np.ndarray:
        """Row indices (p,) into ``distances`` of ``vertices`` (p,); ValueError when one is not among `sources`."""
        vertices = np.asarray(vertices, dtype=np.int64)
        rows = np.minimum(np.searchsorted(self.sources, vertices), max(len(self.sources) - 1, 0))
        if vertices.size and (len(self.sources) == 0 or np.any(self.sources[rows] != vertices)):
            raise ValueError("a source vertex has no precomputed geodesic distances")
        return rows

    def between(self, from_vertices: np.ndarray, to_vertices: np.ndarray) -> np.ndarray:
        """Distances (p,) float64 from ``from_vertices[i]`` (must be among `sources`) to ``to_vertices[i]``."""
        from_vertices = np.asarray(from_vertices, dtype=np.int64)
        to_vertices = np.asarray(to_vertices, dtype=np.int64)
        if from_vertices.shape != to_vertices.shape:
            raise ValueError(f"between(): {from_vertices.shape} source ids but {to_vertices.shape} target ids")
        rows = self.rows_of(from_vertices)
        n_vertices = self.distances.shape[1]
        if to_vertices.size and (to_vertices.min() < 0 or to_vertices.max() >= n_vertices):
            raise ValueError(f"between(): target vertex ids must lie in [0, {n_vertices})")
        return np.asarray(self.distances[rows, to_vertices], dtype=np.float64)


def ground_truth_distances(
    mesh_vertices: np.ndarray, faces: np.ndarray, sources: np.ndarray, *, use_cache: bool = True
) -> SourceDistances:
    """Distances from the distinct vertices of `sources` (e.g. a shape's ground-truth ``.vts`` ids,
    0-based) to all vertices, cached on disk as a float32 ``.npy`` under `geodesic_cache_dir()` and
    returned as a read-only memory map of that file (so many shapes' rows do not have to fit in memory).

    The cache key is a hash of the mesh content (vertices, faces) and of the source set, so a cached
    file is reused whatever the mesh's path. Writes are atomic (temporary file + ``os.replace``); an
    unreadable or mismatching cache file is recomputed, an unwritable cache folder only warns.
    """
    vertices, faces = _checked_mesh(mesh_vertices, faces)
    unique_sources = np.unique(_checked_sources(sources, len(vertices)))
    folder = geodesic_cache_dir() if use_cache else None
    path = None
    if folder is not None:
        path = folder / f"{cache.content_key(vertices, faces, unique_sources, method=_CACHE_FORMAT)}.npy"
        cached = _load_cached(path, (len(unique_sources), len(vertices)))
        if cached is not None:
            return SourceDistances(unique_sources, cached)
    distances = _distance_rows(vertices, faces, unique_sources, np.float32)
    if path is not None:
        _store(path, distances)
    return SourceDistances(unique_sources, distances)


def _distance_rows(vertices: np.ndarray, faces: np.ndarray, sources: np.ndarray, dtype: type) -> np.ndarray:
    solver = _solver_for(vertices, faces)
    distances = np.empty((len(sources), len(vertices)), dtype=dtype)
    for row, source in enumerate(sources):
        distances[row] = solver.compute_distance(int(source))
    _check_finite(distances)
    return distances


def _solver_for(vertices: np.ndarray, faces: np.ndarray) -> potpourri3d.MeshHeatMethodDistanceSolver:
    key = cache.content_key(vertices, faces)
    solver = _solvers.get(key)
    if solver is None:
        try:
            solver = potpourri3d.MeshHeatMethodDistanceSolver(vertices, faces, t_coef=1.0, use_robust=True)
        except (RuntimeError, ValueError) as exc:
            raise ValueError(f"heat-method geodesics: cannot build the solver for this mesh ({exc})") from exc
        _solvers[key] = solver
        while len(_solvers) > _SOLVER_CACHE_SIZE:
            _solvers.popitem(last=False)
    else:
        _solvers.move_to_end(key)
    return solver


def _load_cached(path: Path, expected_shape: tuple[int, int]) -> np.ndarray | None:
    if not path.is_file():
        return None
    try:
        distances = np.load(path, mmap_mode="r")
    except (OSError, ValueError):
        return None
    if distances.shape != expected_shape or distances.dtype != np.float32:
        return None
    return distances


def _store(path: Path, distances: np.ndarray) -> None:
    temporary = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, prefix=path.stem, suffix=".tmp", delete=False) as handle:
            temporary = Path(handle.name)
            np.save(handle, distances)
        os.replace(temporary, path)
    except OSError as exc:
        warnings.warn(f"{path.parent}: cannot write the geodesic cache ({exc})", stacklevel=3)
        if temporary is not None:
            temporary.unlink(missing_ok=True)


def _checked_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces_array = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise ValueError(f"geodesics: vertices must have shape (n,3), got {vertices.shape}")
    if not np.isfinite(vertices).all():
        raise ValueError("geodesics: vertex coordinates must be finite")
    if faces_array.ndim != 2 or faces_array.shape[1] != 3 or len(faces_array) == 0:
        raise ValueError(f"geodesics: faces must have shape (m,3), got {faces_array.shape}")
    if not np.issubdtype(faces_array.dtype, np.integer):
        raise ValueError(f"geodesics: faces must be integer vertex ids, got {faces_array.dtype}")
    faces_array = np.ascontiguousarray(faces_array, dtype=np.int64)
    if faces_array.min() < 0 or faces_array.max() >= len(vertices):
        raise ValueError(f"geodesics: face vertex ids must lie in [0, {len(vertices)})")
    return vertices, faces_array


def _checked_sources(sources: np.ndarray, n_vertices: int) -> np.ndarray:
    sources_array = np.asarray(sources)
    if sources_array.ndim != 1:
        raise ValueError(f"geodesics: sources must be a 1-D array of vertex ids, got shape {sources_array.shape}")
    if sources_array.size and not np.issubdtype(sources_array.dtype, np.integer):
        raise ValueError(f"geodesics: sources must be integer vertex ids, got {sources_array.dtype}")
    sources_array = sources_array.astype(np.int64)
    if sources_array.size and (sources_array.min() < 0 or sources_array.max() >= n_vertices):
        raise ValueError(f"geodesics: source vertex ids must lie in [0, {n_vertices})")
    return sources_array


def _check_finite(distances: np.ndarray) -> None:
    if not np.isfinite(distances).all():
        raise ValueError(
            "heat-method geodesics are not finite on this mesh (isolated vertices or disconnected parts?)"
        )
