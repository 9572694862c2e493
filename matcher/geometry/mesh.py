"""Triangle meshes: loading (readers in :mod:`matcher.io.mesh_formats`), validation, repair and normalisation.

Two numberings exist for every mesh:

- the **user's** numbering: the vertices exactly as stored in the file, in file order
  (``Mesh.input_vertices``, ``Mesh.input_faces``). Everything that leaves the library uses it.
- the **internal** numbering: the repaired mesh the operators are computed on (``Mesh.vertices``,
  ``Mesh.faces``). It keeps the user's vertices that lie on the kept surface, in the user's order, followed
  (only for a non-orientable surface, cut open along a seam to make it orientable) by internal copies of the
  seam's vertices.

``Mesh.input_ids`` (internal -> user) and ``Mesh.to_internal`` (user -> internal) convert between them.
A user vertex that was dropped (unreferenced, or on a dropped small component) stands for its nearest kept
vertex in 3D; a seam vertex stands for its first internal copy, and every copy maps back to it.

Every problem is either repaired (one warning line in ``Mesh.warnings``) or refused with a ``MeshError``
whose text is one line, ``'<file name>: <problem>'``. Warning lines carry no file name; prefix them with
``Mesh.name`` when showing them next to other meshes' warnings.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

from matcher.geometry.triangles import face_areas
from matcher.io import cache, mesh_formats
from matcher.io.mesh_formats import (
    SUPPORTED_SUFFIXES,
    Polygons,
    UnreadableMeshFile,
    equal_rows,
    polygons_from_arrays,
    read_polygons,
)

__all__ = ["MeshError", "Mesh", "MeshReport", "load_mesh", "mesh_from_arrays", "inspect_mesh", "SUPPORTED_SUFFIXES"]

DEFAULT_MIN_VERTICES = 100
# Small components are dropped automatically only while together they hold at most this share of the area.
MAX_DROPPED_AREA_FRACTION = 0.10
# A face is degenerate when twice its area is at most this times its longest edge squared (collinear corners).
DEGENERATE_RELATIVE_AREA = 1e-12
# How many component sizes a refusal lists.
_LISTED_COMPONENTS = 5


class MeshError(ValueError):
    """A mesh that cannot be used. ``str(err)`` is one line: ``'<file name>: <problem>'``."""


@dataclass(eq=False, repr=False)
class Mesh:
    """A validated, repaired and normalised triangle mesh.

    Internal arrays (what operators use): ``vertices`` (n, 3) float64, centred at the area-weighted centroid
    and scaled to unit total area; ``faces`` (m, 3) int64 into ``vertices``, consistently oriented.
    User arrays (what files and viewers use): ``input_vertices`` (n_input, 3) float64 exactly as in the file,
    ``input_faces`` (m_input, 3) int64, the file's triangles (polygons fan-triangulated), user numbering.
    Maps: ``input_ids`` (n,) int64, user vertex of internal vertex i (increasing, except that the copies of the
    seam vertices of a non-orientable surface, cut open internally, come last); ``to_internal`` (n_input,) int64,
    internal vertex standing for each user vertex (itself if kept, else the nearest kept vertex in 3D).
    ``vertices == (input_vertices[input_ids] - center) * scale``.
    ``warnings``: one line per repair made (no file name). ``non_manifold``: operators must use a robust
    (tufted) Laplacian.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str
    path: Path | None
    input_vertices: np.ndarray
    input_faces: np.ndarray
    input_ids: np.ndarray
    to_internal: np.ndarray
    center: np.ndarray
    scale: float
    warnings: list[str] = field(default_factory=list)
    non_manifold: bool = False

    @property
    def n_vertices(self) -> int:
        """Number of internal vertices."""
        return int(self.vertices.shape[0])

    @property
    def n_input_vertices(self) -> int:
        """Number of vertices in the user's file."""
        return int(self.input_vertices.shape[0])

    def to_display(self) -> np.ndarray:
        """User vertices (n_input, 3) mapped with the same centre and scale as the internal ones (for viewers)."""
        return (self.input_vertices - self.center) * self.scale

    def __repr__(self) -> str:
        return (
            f"Mesh({self.name!r}, {self.n_vertices} vertices, {len(self.faces)} faces, "
            f"{self.n_input_vertices} input vertices, {len(self.warnings)} warnings"
            f"{', non-manifold' if self.non_manifold else ''})"
        )


@dataclass(eq=False)
class MeshReport:
    """What ``inspect_mesh`` found in a file (counts in the user's numbering, lengths in file units).

    ``n_faces``: face records in the file (polygons count once); ``n_triangles``: after fan triangulation.
    Boundary and non-manifold counts describe the part that would be kept (the largest component).
    ``bounding_box``: (2, 3) array, rows = min corner, max corner (None when there are no finite vertices).
    ``problems``: why the mesh would be refused (empty when it loads); ``repairs``: the warnings loading gives.
    """

    path: Path | None = None
    n_vertices: int = 0
    n_faces: int = 0
    n_triangles: int = 0
    n_components: int = 0
    n_boundary_edges: int = 0
    n_boundary_loops: int = 0
    non_manifold_edges: int = 0
    non_manifold_vertices: int = 0
    degenerate_faces: int = 0
    duplicate_faces: int = 0
    unreferenced_vertices: int = 0
    surface_area: float = 0.0
    bounding_box: np.ndarray | None = None
    problems: list[str] = field(default_factory=list)
    repairs: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when ``load_mesh`` would accept the file."""
        return not self.problems

    def format(self) -> str:
        """Multi-line human-readable report."""
        status = "REFUSED" if self.problems else ("loads with repairs" if self.repairs else "OK")
        lines = [
            f"{self.path.name}: {status}",
            f"  vertices: {self.n_vertices}   faces: {self.n_faces} ({self.n_triangles} triangles)",
            f"  connected components: {self.n_components}   "
            f"boundary: {self.n_boundary_edges} edges in {self.n_boundary_loops} loops",
            f"  non-manifold: {self.non_manifold_edges} edges, {self.non_manifold_vertices} vertices",
            f"  degenerate faces: {self.degenerate_faces}   duplicate faces: {self.duplicate_faces}   "
            f"unreferenced vertices: {self.unreferenced_vertices}",
            f"  surface area: {self.surface_area:.6g} (file units)",
        ]
        if self.bounding_box is not None:
            low, high = self.bounding_box
            size = high - low
            lines.append(
                "  bounding box: "
                f"[{low[0]:.4g}, {low[1]:.4g}, {low[2]:.4g}] to [{high[0]:.4g}, {high[1]:.4g}, {high[2]:.4g}]"
                f"  (size {size[0]:.4g} x {size[1]:.4g} x {size[2]:.4g})"
            )
        if self.repairs:
            lines.append("  repairs on loading:")
            lines.extend(f"    - {repair}" for repair in self.repairs)
        if self.problems:
            lines.append("  problems (the mesh is refused):")
            lines.extend(f"    - {problem}" for problem in self.problems)
        return "\n".join(lines)


# --------------------------------------------------------------------------------------------------
# Public entry points
# --------------------------------------------------------------------------------------------------


def load_mesh(path, *, min_vertices: int = DEFAULT_MIN_VERTICES) -> Mesh:
    """Read, validate, repair and normalise a mesh file (.off .obj .ply .stl, any case).

    Raises ``MeshError('<file name>: <problem>')`` for a mesh that cannot be used.

    A file that loaded before comes from the disk cache (namespace ``meshes``, see :mod:`matcher.io.cache`), keyed by
    the file's bytes, its format, ``min_vertices`` and the source code of this module and of the readers, so an
    edited file or changed loading code never hits a stale entry. That skips the parse and the checks (~20 ms for
    a 5k mesh). Refused files are not cached: they are checked again on every load.
    """
    path = Path(path)
    key = _cache_key(path, min_vertices)
    if key is not None:
        cached = _from_cache(key, path)
        if cached is not None:
            return cached
    try:
        polygons = read_polygons(path)
    except UnreadableMeshFile as err:
        raise MeshError(f"{path.name}: {err}") from None
    findings = _analyse(polygons, min_vertices)
    mesh = _mesh_or_error(findings, polygons, name=path.stem, label=path.name, path=path)
    if key is not None:
        _store_in_cache(key, mesh)
    return mesh


def mesh_from_arrays(vertices, faces, *, name: str = "mesh", min_vertices: int = DEFAULT_MIN_VERTICES) -> Mesh:
    """Validate, repair and normalise a mesh given as arrays.

    vertices: (n, 3) numbers in the user's numbering; faces: (m, k) integer vertex ids, k >= 3 (polygons with
    k > 3 are fan-triangulated). Raises ``MeshError('<name>: <problem>')``.
    """
    try:
        polygons = polygons_from_arrays(vertices, faces)
    except UnreadableMeshFile as err:
        raise MeshError(f"{name}: {err}") from None
    findings = _analyse(polygons, min_vertices)
    return _mesh_or_error(findings, polygons, name=name, label=name, path=None)


def inspect_mesh(path, *, min_vertices: int = DEFAULT_MIN_VERTICES) -> MeshReport:
    """Report on a mesh file without loading it for matching; never raises for a bad or missing file."""
    path = Path(path)
    try:
        polygons = read_polygons(path)
    except UnreadableMeshFile as err:
        return MeshReport(path=path, problems=[str(err)])
    findings = _analyse(polygons, min_vertices)
    counts = {name.name: getattr(findings, name.name) for name in fields(MeshReport) if name.name != "path"}
    return MeshReport(path=path, **counts)


def _loader_digest() -> str | None:
    """SHA-256 of this module's and the readers' source (part of every mesh cache key, so a change to the readers,
    checks or repairs makes new keys); None where the source cannot be read (then meshes are not cached)."""
    try:
        return hashlib.sha256(Path(__file__).read_bytes() + Path(mesh_formats.__file__).read_bytes()).hexdigest()
    except OSError:
        return None


_LOADER_DIGEST = _loader_digest()
_CACHED_FIELDS = ("vertices", "faces", "input_vertices", "input_faces", "input_ids", "to_internal", "center", "scale",
                  "warnings", "non_manifold")


def _cache_key(path: Path, min_vertices: int) -> str | None:
    """The mesh cache key of the file ``path``, or None when caching is off or the file cannot be read (the reader
    then says why)."""
    if _LOADER_DIGEST is None or cache.cache_root() is None:
        return None
    try:
        data = path.read_bytes()
    except OSError:
        return None
    return cache.content_key(np.frombuffer(data, dtype=np.uint8), suffix=path.suffix.lower(),
                             min_vertices=min_vertices, loader=_LOADER_DIGEST)


def _store_in_cache(key: str, mesh: Mesh) -> None:
    arrays = {name: getattr(mesh, name) for name in _CACHED_FIELDS}
    arrays["warnings"] = np.array(mesh.warnings, dtype=str)
    cache.store("meshes", key, arrays)


def _from_cache(key: str, path: Path) -> Mesh | None:
    """The mesh stored under ``key``, named after ``path``; None on a miss or an entry that is not a consistent
    mesh."""
    stored = cache.load("meshes", key)
    if stored is None or any(name not in stored for name in _CACHED_FIELDS):
        return None
    vertices, faces, input_faces = stored["vertices"], stored["faces"], stored["input_faces"]
    input_ids, to_internal = stored["input_ids"], stored["to_internal"]
    n, n_input = len(vertices), len(stored["input_vertices"])

    def indices_below(array, bound, shape_ok):
        return shape_ok and array.dtype == np.int64 and array.size > 0 and array.min() >= 0 and array.max() < bound

    consistent = (
        vertices.ndim == 2 and vertices.shape[1] == 3 and stored["input_vertices"].shape == (n_input, 3)
        and indices_below(faces, n, faces.ndim == 2 and faces.shape[1] == 3)
        and indices_below(input_faces, n_input, input_faces.ndim == 2 and input_faces.shape[1] == 3)
        and indices_below(input_ids, n_input, input_ids.shape == (n,))
        and indices_below(to_internal, n, to_internal.shape == (n_input,))
        and stored["center"].shape == (3,) and stored["scale"].shape == ()
    )
    if not consistent:
        return None
    return Mesh(
        vertices=vertices, faces=faces, name=path.stem, path=path, input_vertices=stored["input_vertices"],
        input_faces=input_faces, input_ids=input_ids, to_internal=to_internal, center=stored["center"],
        scale=float(stored["scale"]), warnings=[str(line) for line in stored["warnings"]],
        non_manifold=bool(stored["non_manifold"]),
    )


def _mesh_or_error(findings: _Findings, polygons: Polygons, *, name: str, label: str, path: Path | None) -> Mesh:
    if findings.problems:
        raise MeshError(f"{label}: " + "; ".join(findings.problems))
    return Mesh(
        vertices=findings.internal_vertices,
        faces=findings.internal_faces,
        name=name,
        path=path,
        input_vertices=polygons.vertices,
        input_faces=findings.input_faces,
        input_ids=findings.input_ids,
        to_internal=findings.to_internal,
        center=findings.center,
        scale=findings.scale,
        warnings=findings.repairs,
        non_manifold=findings.non_manifold_edges > 0 or findings.non_manifold_vertices > 0,
    )


# --------------------------------------------------------------------------------------------------
# Validation and repair: Polygons -> _Findings (statistics, problems, repairs, internal mesh)
# --------------------------------------------------------------------------------------------------


@dataclass(eq=False)
class _Findings(MeshReport):
    """Everything learnt about a mesh: the report's counts plus, only when there are no problems, the
    internal arrays."""

    input_faces: np.ndarray | None = None  # (m_input, 3) user triangles
    internal_vertices: np.ndarray | None = None  # (n, 3) normalised
    internal_faces: np.ndarray | None = None  # (m, 3)
    input_ids: np.ndarray | None = None  # (n,)
    to_internal: np.ndarray | None = None  # (n_input,)
    center: np.ndarray | None = None  # (3,)
    scale: float = 1.0


def _plural(count: int, word: str, plural: str | None = None) -> str:
    return f"{count} {word if count == 1 else (plural or word + 's')}"


def _analyse(polygons: Polygons, min_vertices: int) -> _Findings:
    vertices = polygons.vertices
    n_input = len(vertices)
    found = _Findings(
        n_vertices=n_input,
        n_faces=len(polygons.sizes),
        problems=list(polygons.problems),
        repairs=list(polygons.notes),
    )
    if n_input == 0:
        found.problems.insert(0, "no vertices (empty mesh)")
        return found
    finite = np.all(np.isfinite(vertices), axis=1)
    if finite.any():
        found.bounding_box = np.stack([vertices[finite].min(axis=0), vertices[finite].max(axis=0)])
    if not finite.all():
        bad = np.flatnonzero(~finite)
        found.problems.append(
            f"{_plural(len(bad), 'vertex', 'vertices')} with non-finite (NaN or infinite) coordinates "
            f"(first: vertex {bad[0] + polygons.index_base})"
        )
    if len(polygons.sizes) == 0:
        found.problems.append(f"no faces ({n_input} vertices only: a point cloud, not a surface)")
        return found

    triangles = _valid_triangles(polygons, finite, found)
    found.input_faces = triangles
    found.n_triangles = len(triangles)
    if len(triangles) == 0:
        return found

    kept_faces, face_area = _without_degenerate_and_duplicate_faces(vertices, triangles, found)
    if len(kept_faces) == 0:
        found.problems.append(
            f"all {_plural(len(triangles), 'face')} are degenerate (zero area or a repeated vertex)"
        )
        return found
    found.surface_area = float(face_area.sum())

    referenced = np.zeros(n_input, dtype=bool)
    referenced[kept_faces.ravel()] = True
    found.unreferenced_vertices = int(n_input - referenced.sum())
    if found.unreferenced_vertices:
        found.repairs.append(
            f"ignored {_plural(found.unreferenced_vertices, 'vertex', 'vertices')} used by no face "
            "(each stands for its nearest kept vertex)"
        )

    kept_faces = _largest_component(kept_faces, face_area, n_input, found)
    kept = np.zeros(n_input, dtype=bool)
    kept[kept_faces.ravel()] = True
    input_ids = np.flatnonzero(kept)
    to_internal = np.full(n_input, -1, dtype=np.int64)
    to_internal[input_ids] = np.arange(len(input_ids))
    internal_faces = to_internal[kept_faces]
    internal_faces, seam_copies = _inspect_topology(vertices[input_ids], internal_faces, found)

    if len(input_ids) < min_vertices:
        dropped = f" after repair (the file has {n_input})" if len(input_ids) < n_input else ""
        found.problems.append(f"only {len(input_ids)} vertices{dropped}; at least {min_vertices} are needed")
    if found.problems:
        return found

    dropped_ids = np.flatnonzero(~kept)
    if len(dropped_ids):
        _, nearest = cKDTree(vertices[input_ids]).query(vertices[dropped_ids])
        to_internal[dropped_ids] = nearest
    found.input_ids = np.r_[input_ids, input_ids[seam_copies]]  # seam copies stand for their user vertex
    found.to_internal = to_internal
    found.internal_faces = internal_faces
    found.center, found.scale, found.internal_vertices = _normalise(vertices[found.input_ids], internal_faces)
    return found


def _valid_triangles(polygons: Polygons, finite: np.ndarray, found: _Findings) -> np.ndarray:
    """Fan-triangulate the usable polygons (m_input, 3); record refusals for the others."""
    sizes, indices, base = polygons.sizes, polygons.indices, polygons.index_base
    n_input = len(polygons.vertices)
    n_polygons = len(sizes)
    polygon_of_corner = np.repeat(np.arange(n_polygons), sizes)
    out_of_range = (indices < 0) | (indices >= n_input)
    if out_of_range.any():
        bad_values = indices[out_of_range]
        n_bad = len(np.unique(polygon_of_corner[out_of_range]))
        if bad_values.max() >= n_input:
            bound = f"max {n_input - 1 + base}, got {bad_values.max() + base}"
        else:
            bound = f"min {base}, got {bad_values.min() + base}"
        found.problems.append(f"{_plural(n_bad, 'face')} with vertex indices out of range ({bound})")
    short = sizes < 3
    if short.any():
        found.problems.append(
            f"{_plural(int(short.sum()), 'face')} with fewer than 3 vertices "
            f"(first: face {np.flatnonzero(short)[0] + base}, {sizes[short][0]} vertices)"
        )
    unusable_corner = out_of_range.copy()
    unusable_corner[~out_of_range] = ~finite[indices[~out_of_range]]
    usable = ~short & (np.bincount(polygon_of_corner[unusable_corner], minlength=n_polygons) == 0)
    if usable.all() and np.all(sizes == 3):
        return indices.reshape(-1, 3).astype(np.int64)
    starts = np.cumsum(sizes) - sizes
    use_sizes, use_starts = sizes[usable], starts[usable]
    n_fan = use_sizes - 2
    polygon = np.repeat(np.arange(len(use_sizes)), n_fan)
    step = np.arange(n_fan.sum()) - np.repeat(np.cumsum(n_fan) - n_fan, n_fan) + 1
    first = use_starts[polygon]
    triangles = np.stack([indices[first], indices[first + step], indices[first + step + 1]], axis=1)
    n_polygons_split = int(np.sum(use_sizes > 3))
    if n_polygons_split:
        found.repairs.append(
            f"fan-triangulated {_plural(n_polygons_split, 'polygon')} with more than 3 vertices "
            f"into {_plural(int(n_fan[use_sizes > 3].sum()), 'triangle')}"
        )
    return triangles.astype(np.int64)


def _without_degenerate_and_duplicate_faces(
    vertices: np.ndarray, triangles: np.ndarray, found: _Findings
) -> tuple[np.ndarray, np.ndarray]:
    """Faces (k, 3) that are neither degenerate nor repeats of an earlier face, and their areas (k,)."""
    corners = vertices[triangles]
    edge_a = corners[:, 1] - corners[:, 0]
    edge_b = corners[:, 2] - corners[:, 0]
    edge_c = corners[:, 2] - corners[:, 1]
    double_area = np.linalg.norm(np.cross(edge_a, edge_b), axis=1)
    longest_squared = np.max(
        np.stack([np.einsum("ij,ij->i", edge, edge) for edge in (edge_a, edge_b, edge_c)]), axis=0
    )
    first, second, third = triangles.T
    repeated = (first == second) | (second == third) | (first == third)
    degenerate = repeated | (double_area <= DEGENERATE_RELATIVE_AREA * longest_squared)
    found.degenerate_faces = int(degenerate.sum())
    if found.degenerate_faces:
        found.repairs.append(
            f"removed {_plural(found.degenerate_faces, 'degenerate face')} (zero area or a repeated vertex)"
        )
    candidates = np.flatnonzero(~degenerate)
    _, first_copy = equal_rows(np.sort(triangles[candidates], axis=1))
    kept = np.zeros(len(candidates), dtype=bool)
    kept[first_copy] = True
    found.duplicate_faces = int(len(candidates) - len(first_copy))
    if found.duplicate_faces:
        found.repairs.append(f"removed {_plural(found.duplicate_faces, 'duplicate face')} (same three vertices)")
    kept_ids = candidates[kept]
    return triangles[kept_ids], 0.5 * double_area[kept_ids]


def _largest_component(faces: np.ndarray, face_area: np.ndarray, n_vertices: int, found: _Findings) -> np.ndarray:
    """Faces of the largest connected component (by area); record the repair or the refusal."""
    graph = sp.coo_matrix(
        (np.ones(2 * len(faces)), (faces[:, :2].ravel(), faces[:, 1:].ravel())), shape=(n_vertices, n_vertices)
    )
    _, vertex_label = connected_components(graph, directed=False)
    face_label = vertex_label[faces[:, 0]]
    labels, face_label = np.unique(face_label, return_inverse=True)
    found.n_components = len(labels)
    if len(labels) == 1:
        return faces
    area = np.bincount(face_label, weights=face_area)
    used = np.zeros(n_vertices, dtype=bool)
    used[faces.ravel()] = True
    vertex_count = np.bincount(np.searchsorted(labels, vertex_label[used]), minlength=len(labels))
    largest = int(np.argmax(area))
    dropped_fraction = 1.0 - area[largest] / area.sum()
    if dropped_fraction > MAX_DROPPED_AREA_FRACTION:
        by_area = np.argsort(-area)
        listed = ", ".join(
            f"{vertex_count[c]} vertices/{100 * area[c] / area.sum():.1f}%" for c in by_area[:_LISTED_COMPONENTS]
        )
        more = f", and {len(labels) - _LISTED_COMPONENTS} more" if len(labels) > _LISTED_COMPONENTS else ""
        found.problems.append(
            f"{len(labels)} connected components (sizes by area: {listed}{more}); the parts outside the largest "
            f"hold {100 * dropped_fraction:.1f}% of the area, more than the "
            f"{100 * MAX_DROPPED_AREA_FRACTION:.0f}% that may be dropped (split the file into one mesh per part)"
        )
    else:
        n_dropped = len(labels) - 1
        dropped_vertices = _plural(int(vertex_count.sum() - vertex_count[largest]), "vertex", "vertices")
        found.repairs.append(
            f"kept the largest of {len(labels)} connected components; dropped {n_dropped} smaller "
            f"{'one' if n_dropped == 1 else 'ones'} ({dropped_vertices}, {100 * dropped_fraction:.2f}% of the area), "
            "their vertices stand for the nearest kept vertex"
        )
    return faces[face_label == largest]


def _inspect_topology(vertices: np.ndarray, faces: np.ndarray, found: _Findings) -> tuple[np.ndarray, np.ndarray]:
    """Count boundary / non-manifold elements and orient the faces consistently (outward when closed).

    vertices (n, 3), faces (m, 3) in internal numbering. Returns the re-oriented faces (m, 3) and ``seam_copies``
    (d,): a non-orientable surface is cut open along a seam, and its faces then use d new vertices n..n+d-1, copies
    of the internal vertices ``seam_copies`` (empty for an orientable surface).
    Half-edge h = 3 f + k runs from corner k to corner (k + 1) % 3 of face f; corner ids equal half-edge ids.
    """
    n_vertices, n_faces = len(vertices), len(faces)
    start = faces.ravel()
    end = faces[:, [1, 2, 0]].ravel()
    edge_key = np.minimum(start, end) * n_vertices + np.maximum(start, end)
    order = np.argsort(edge_key, kind="stable")
    sorted_key = edge_key[order]
    opens_edge = np.r_[True, sorted_key[1:] != sorted_key[:-1]]
    edge_of_sorted = np.cumsum(opens_edge) - 1
    faces_per_edge = np.bincount(edge_of_sorted)
    found.n_boundary_edges = int(np.sum(faces_per_edge == 1))
    found.non_manifold_edges = int(np.sum(faces_per_edge > 2))
    faces_on_half_edge = np.empty(3 * n_faces, dtype=np.int64)
    faces_on_half_edge[order] = faces_per_edge[edge_of_sorted]

    boundary = faces_on_half_edge == 1
    if boundary.any():
        boundary_graph = sp.coo_matrix(
            (np.ones(int(boundary.sum())), (start[boundary], end[boundary])), shape=(n_vertices, n_vertices)
        )
        _, loop_label = connected_components(boundary_graph, directed=False)
        found.n_boundary_loops = len(np.unique(loop_label[start[boundary]]))

    # Consecutive half-edges on the same edge are glued: (first, second).
    glued = ~opens_edge[1:]
    first, second = order[:-1][glued], order[1:][glued]
    same_direction = start[first] == start[second]
    end_corner = 3 * (np.arange(3 * n_faces) // 3) + (np.arange(3 * n_faces) % 3 + 1) % 3

    # Non-manifold vertices: the corners around a vertex, glued across shared edges, form more than one fan.
    corner_a = np.where(same_direction, second, end_corner[second])
    corner_b = np.where(same_direction, end_corner[second], second)
    corner_graph = sp.coo_matrix(
        (np.ones(2 * len(first)), (np.r_[first, end_corner[first]], np.r_[corner_a, corner_b])),
        shape=(3 * n_faces, 3 * n_faces),
    )
    n_fans, fan = connected_components(corner_graph, directed=False)
    vertex_of_fan = np.empty(n_fans, dtype=np.int64)
    vertex_of_fan[fan] = start  # glued corners share their vertex, so each fan has one
    found.non_manifold_vertices = int(np.sum(np.bincount(vertex_of_fan, minlength=n_vertices) > 1))
    if found.non_manifold_edges or found.non_manifold_vertices:
        found.repairs.append(
            f"non-manifold: {_plural(found.non_manifold_edges, 'edge')} shared by more than 2 faces, "
            f"{_plural(found.non_manifold_vertices, 'vertex', 'vertices')} joining separate fans of faces; "
            "kept as is, operators use a robust (tufted) Laplacian"
        )

    flip, conflict, patch, cut_patch = _winding(faces, first, second, same_direction, faces_on_half_edge, found)
    seam_copies = np.zeros(0, dtype=np.int64)
    if conflict.any():
        glued_corners = (np.r_[first, end_corner[first]], np.r_[corner_a, corner_b])
        faces, seam_copies = _cut_seam(n_vertices, faces, glued_corners, np.r_[conflict, conflict], found)
    oriented = np.where(flip[:, None], faces[:, [0, 2, 1]], faces)
    return _face_outward(np.r_[vertices, vertices[seam_copies]], oriented, patch, cut_patch, faces_on_half_edge,
                         found), seam_copies


def _winding(
    faces: np.ndarray,
    first: np.ndarray,
    second: np.ndarray,
    same_direction: np.ndarray,
    faces_on_half_edge: np.ndarray,
    found: _Findings,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A consistent winding across manifold edges: (flip (m,) bool, conflict (g,) bool over the glued half-edge
    pairs (first, second), patch (m,) label of each face's edge-connected patch, cut (p,) bool: the patch is cut).

    Each face has two states (as given, flipped); two faces across a manifold edge must take states that make
    them traverse the edge in opposite directions. Components of the doubled state graph solve this at once.
    A patch where no such winding exists (non-orientable, like a Moebius strip) gets one grown along a spanning
    tree of its faces that crosses as few edges wound inconsistently in the file as it can (so the file's largest
    consistently wound patches keep their winding); the manifold edges where that winding still conflicts are
    marked in ``conflict``: the seam along which the surface is cut open.
    """
    n_faces = len(faces)
    manifold = faces_on_half_edge[first] == 2
    face_1, face_2 = first[manifold] // 3, second[manifold] // 3
    consistent = ~same_direction[manifold]
    states = sp.coo_matrix(
        (
            np.ones(2 * len(face_1)),
            (np.r_[face_1, face_1 + n_faces], np.r_[np.where(consistent, face_2, face_2 + n_faces),
                                                    np.where(consistent, face_2 + n_faces, face_2)]),
        ),
        shape=(2 * n_faces, 2 * n_faces),
    )
    _, state_label = connected_components(states, directed=False)
    face_graph = sp.coo_matrix((np.ones(len(face_1)), (face_1, face_2)), shape=(n_faces, n_faces))
    n_patches, patch = connected_components(face_graph, directed=False)
    _, reference = np.unique(patch, return_index=True)
    flip = state_label[n_faces:] == state_label[reference[patch]]
    cut = np.zeros(n_patches, dtype=bool)
    cut[patch[state_label[:n_faces] == state_label[n_faces:]]] = True
    conflict = np.zeros(len(first), dtype=bool)
    if cut.any():
        on_cut = cut[patch[face_1]]
        grown = _grown_winding(n_faces, face_1[on_cut], face_2[on_cut], consistent[on_cut])
        flip = np.where(cut[patch], grown, flip)
        conflict[np.flatnonzero(manifold)[on_cut]] = consistent[on_cut] != (grown[face_1[on_cut]] ==
                                                                           grown[face_2[on_cut]])
    patch_size = np.bincount(patch)
    flip ^= (np.bincount(patch, weights=flip) > patch_size / 2)[patch]  # keep the majority's winding
    n_inconsistent = int(flip.sum())
    if n_inconsistent:
        found.repairs.append(
            f"re-oriented {_plural(n_inconsistent, 'face')} of {n_faces} to give all faces a consistent winding"
        )
    return flip, conflict, patch, cut


def _grown_winding(n_faces: int, face_1: np.ndarray, face_2: np.ndarray, consistent: np.ndarray) -> np.ndarray:
    """flip (n_faces,) bool for the faces of non-orientable patches (glued across manifold edges (face_1, face_2),
    ``consistent``: wound consistently in the file), False elsewhere.

    The winding is carried along a minimum spanning tree of the faces in which edges wound inconsistently in the
    file cost more, from a face of the largest consistently wound patch: every face takes its tree parent's
    winding across their shared edge. Linear-logarithmic in the number of faces (pointer jumping along the tree).
    """
    weight = np.where(consistent, 1.0, 2.0)
    tree = minimum_spanning_tree(
        sp.coo_matrix((weight, (face_1, face_2)), shape=(n_faces, n_faces)).tocsr()
    )
    tree = tree + tree.T
    consistent_graph = sp.coo_matrix(
        (np.ones(int(consistent.sum())), (face_1[consistent], face_2[consistent])), shape=(n_faces, n_faces)
    )
    _, region = connected_components(consistent_graph, directed=False)
    in_tree = np.zeros(n_faces, dtype=bool)
    in_tree[face_1] = True
    in_tree[face_2] = True
    region_size = np.bincount(region[in_tree], minlength=region.max() + 1)
    parent = np.full(n_faces, -1, dtype=np.int64)
    unreached = in_tree.copy()
    while unreached.any():  # one tree per non-orientable patch, rooted in its largest consistent region
        candidates = np.flatnonzero(unreached)
        root = candidates[np.argmax(region_size[region[candidates]])]
        order, predecessors = breadth_first_order(tree, root, directed=False, return_predecessors=True)
        parent[order[1:]] = predecessors[order[1:]]
        unreached[order] = False
    # Relation to the parent: True when the face must be wound opposite to its parent's file winding.
    child = np.flatnonzero(parent >= 0)
    key_faces = np.sort(np.stack([face_1, face_2], axis=1), axis=1)
    keys = key_faces[:, 0] * n_faces + key_faces[:, 1]
    order = np.argsort(keys, kind="stable")
    wanted = np.minimum(child, parent[child]) * n_faces + np.maximum(child, parent[child])
    position = order[np.searchsorted(keys[order], wanted)]
    parity = np.zeros(n_faces, dtype=bool)
    parity[child] = ~consistent[position]
    ancestor = parent.copy()
    while (ancestor >= 0).any():  # parity[f]: XOR of the relations on the path from f up to ancestor[f]
        jump = np.flatnonzero(ancestor >= 0)
        parity[jump] ^= parity[ancestor[jump]]
        ancestor[jump] = ancestor[ancestor[jump]]
    return parity


def _cut_seam(
    n_vertices: int, faces: np.ndarray, glued_corners: tuple[np.ndarray, np.ndarray], cut: np.ndarray,
    found: _Findings,
) -> tuple[np.ndarray, np.ndarray]:
    """Cut the surface open along the seam: (faces (m, 3) using new vertices n.., seam_copies (d,)).

    ``glued_corners``: pairs of corner ids (3 f + k) joined across a shared edge, ``cut``: the pairs joined across
    a seam edge. Around a vertex on the seam, the corners still joined form fans; the fan holding the vertex's
    first corner keeps the vertex, each other fan gets a new copy of it.
    """
    n_corners = faces.size
    corner_vertex = faces.ravel()
    seam = np.zeros(n_vertices, dtype=bool)
    seam[corner_vertex[glued_corners[0][cut]]] = True
    keep = ~cut
    graph = sp.coo_matrix(
        (np.ones(int(keep.sum())), (glued_corners[0][keep], glued_corners[1][keep])), shape=(n_corners, n_corners)
    )
    n_fans, fan = connected_components(graph, directed=False)
    fan_vertex = np.empty(n_fans, dtype=np.int64)
    fan_vertex[fan] = corner_vertex
    fan_first = np.full(n_fans, n_corners, dtype=np.int64)
    np.minimum.at(fan_first, fan, np.arange(n_corners))
    by_vertex = np.lexsort((fan_first, fan_vertex))
    opens_vertex = np.r_[True, fan_vertex[by_vertex][1:] != fan_vertex[by_vertex][:-1]]
    copied = np.zeros(n_fans, dtype=bool)
    copied[by_vertex[~opens_vertex]] = True
    copied &= seam[fan_vertex]
    new_vertex = fan_vertex.copy()
    new_vertex[copied] = n_vertices + np.arange(int(copied.sum()))
    seam_copies = fan_vertex[copied]
    n_edges = int(cut.sum()) // 2
    found.repairs.append(
        "non-orientable surface (like a Moebius strip): cut open along a seam of "
        f"{_plural(n_edges, 'edge')} where no consistent winding exists, its "
        f"{_plural(len(np.unique(seam_copies)), 'vertex', 'vertices')} duplicated internally "
        "(results use the file's vertices)"
    )
    return new_vertex[fan].reshape(-1, 3), seam_copies


def _face_outward(
    vertices: np.ndarray,
    faces: np.ndarray,
    patch: np.ndarray,
    cut_patch: np.ndarray,
    faces_on_half_edge: np.ndarray,
    found: _Findings,
) -> np.ndarray:
    """Consistently wound faces (m, 3) with the winding of each closed patch reversed where it faces inward."""
    corners = vertices[faces]
    signed_volume = np.bincount(
        patch, weights=np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2])) / 6.0
    )
    open_patch = np.bincount(patch, weights=(faces_on_half_edge != 2).reshape(-1, 3).any(axis=1)) > 0
    inward = ~open_patch & ~cut_patch & (signed_volume < 0)
    if inward.any():
        found.repairs.append(
            "reversed the winding of "
            + ("all faces" if inward.all() else f"{_plural(int(inward[patch].sum()), 'face')}")
            + " so that the normals of the closed surface point outward"
        )
        faces = np.where(inward[patch][:, None], faces[:, [0, 2, 1]], faces)
    return faces


def _normalise(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """(center (3,), scale, normalised vertices (n, 3)): area-weighted centroid at 0, unit total area."""
    area = face_areas(vertices, faces)
    total = area.sum()
    center = (area[:, None] * vertices[faces].mean(axis=1)).sum(axis=0) / total
    scale = float(1.0 / np.sqrt(total))
    return center, scale, (vertices - center) * scale
