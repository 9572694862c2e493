"""Procedural shapes with known ground truth: a four-legged creature in two poses.

Everything is generated here, no third-party meshes. The creature is an implicit surface (smooth union
of round cones along a skeleton, symmetric under the mirror x -> -x), triangulated by marching cubes
(table derived in this module), then remeshed isotropically onto the exact surface. Two meshes of the
rest shape are made independently (different grid spacing and offset, different vertex counts, so their
connectivity is unrelated); the second one is then posed by linear blend skinning. The ground truth
comes from the rest pose: the vertex of B nearest to each vertex of A.

Coordinates: x left(-)/right(+), y up (feet at y ~ 0), z forward (head at z ~ 1.4, tail at z ~ -1.7).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from matcher.geometry.operators import unique_edges
from matcher.geometry.triangles import face_areas

# Cube corner c has offset (c & 1, (c >> 1) & 1, (c >> 2) & 1) from the cube origin.
_CORNER_OFFSETS = np.array([[c & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)], dtype=np.int64)
# Cube edge e joins corners _EDGE_CORNERS[e] (first corner has the lower coordinate) along axis _EDGE_AXES[e].
_EDGE_CORNERS = np.array(
    [(c, c | (1 << axis)) for axis in range(3) for c in range(8) if not c & (1 << axis)], dtype=np.int64
)
_EDGE_AXES = np.repeat(np.arange(3), 4)


@lru_cache(maxsize=1)
def _marching_cubes_table() -> tuple[np.ndarray, np.ndarray]:
    """Triangle table for marching cubes, derived from first principles.

    For each of the 256 inside/outside patterns of a cube's corners, the crossing points on each face
    are joined into oriented segments (an ambiguous face always separates its two inside corners, a
    rule that depends on the face alone, so neighbouring cubes agree); the segments chain into closed
    loops on the cube's surface, and each loop is fan-triangulated.

    Returns (triangles (256, T, 3) int64 of local edge ids, padded with -1; counts (256,) int64),
    triangles wound counter-clockwise seen from outside (where the field is positive).
    """
    edge_of_pair = {}
    for e, (c0, c1) in enumerate(_EDGE_CORNERS):
        edge_of_pair[(c0, c1)] = edge_of_pair[(c1, c0)] = e
    midpoints = (_CORNER_OFFSETS[_EDGE_CORNERS[:, 0]] + _CORNER_OFFSETS[_EDGE_CORNERS[:, 1]]) / 2.0
    faces = []  # (cyclic corners, outward normal)
    for axis in range(3):
        b, c = [a for a in range(3) if a != axis]
        for side in (0, 1):
            cycle = []
            for bits_b, bits_c in ((0, 0), (1, 0), (1, 1), (0, 1)):
                cycle.append((side << axis) | (bits_b << b) | (bits_c << c))
            normal = np.zeros(3)
            normal[axis] = 2 * side - 1
            faces.append((cycle, normal))

    all_triangles = []
    for case in range(256):
        inside = [bool(case >> c & 1) for c in range(8)]
        next_edge = {}
        for cycle, normal in faces:
            face_edges = [edge_of_pair[(cycle[i], cycle[(i + 1) % 4])] for i in range(4)]
            crossing = [i for i in range(4) if inside[cycle[i]] != inside[cycle[(i + 1) % 4]]]
            segments = []  # (edge, edge, a corner on the inside side)
            if len(crossing) == 2:
                reference = next(q for q in cycle if inside[q])
                segments.append((face_edges[crossing[0]], face_edges[crossing[1]], reference))
            elif len(crossing) == 4:
                for i in range(4):
                    if inside[cycle[i]]:
                        segments.append((face_edges[(i - 1) % 4], face_edges[i], cycle[i]))
            for e0, e1, reference in segments:
                p, q = midpoints[e0], midpoints[e1]
                u, w = q - p, _CORNER_OFFSETS[reference] - p
                left = sum(normal[i] * (u[(i + 1) % 3] * w[(i + 2) % 3] - u[(i + 2) % 3] * w[(i + 1) % 3]) for i in range(3))
                if left < 0:
                    e0, e1 = e1, e0
                next_edge[e0] = e1
        triangles = []
        unvisited = set(next_edge)
        while unvisited:
            start = min(unvisited)
            loop = [start]
            unvisited.discard(start)
            while next_edge[loop[-1]] != start:
                loop.append(next_edge[loop[-1]])
                unvisited.discard(loop[-1])
            # The loop runs around the inside region, so its right-hand normal points inwards: reverse.
            for i in range(1, len(loop) - 1):
                triangles.append((loop[0], loop[i + 1], loop[i]))
        all_triangles.append(triangles)
    max_triangles = max(len(t) for t in all_triangles)
    table = np.full((256, max_triangles, 3), -1, dtype=np.int64)
    counts = np.zeros(256, dtype=np.int64)
    for case, triangles in enumerate(all_triangles):
        counts[case] = len(triangles)
        if triangles:
            table[case, : len(triangles)] = triangles
    return table, counts


def _marching_cubes(values: np.ndarray, origin: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero level set of a sampled field (negative inside) as a triangle mesh.

    values: (nx, ny, nz) samples at origin + spacing * (i, j, k). Returns vertices (n, 3) float64 and
    faces (m, 3) int64, outward-wound. The surface is closed wherever it does not reach the grid border.
    """
    values = np.where(values == 0.0, 1e-12, values)
    table, counts = _marching_cubes_table()
    shape = np.array(values.shape)
    inside = values < 0.0
    cube_shape = tuple(shape - 1)
    case = np.zeros(cube_shape, dtype=np.int64)
    for c, (dx, dy, dz) in enumerate(_CORNER_OFFSETS):
        case |= inside[dx : dx + cube_shape[0], dy : dy + cube_shape[1], dz : dz + cube_shape[2]].astype(np.int64) << c
    case = case.ravel()
    n_triangles = counts[case]
    active = np.flatnonzero(n_triangles)
    cube_ijk = np.stack(np.unravel_index(active, cube_shape), axis=1)
    cube_case = case[active]
    repeats = n_triangles[active]
    cube_of_triangle = np.repeat(np.arange(active.size), repeats)
    slot = np.arange(cube_of_triangle.size) - np.repeat(np.cumsum(repeats) - repeats, repeats)
    local_edges = table[cube_case[cube_of_triangle], slot]  # (m, 3)
    edge_origin = cube_ijk[cube_of_triangle][:, None, :] + _CORNER_OFFSETS[_EDGE_CORNERS[local_edges, 0]]
    edge_axis = _EDGE_AXES[local_edges]
    point_flat = np.ravel_multi_index(tuple(np.moveaxis(edge_origin, -1, 0)), values.shape)
    edge_ids = edge_axis * values.size + point_flat
    grid_edges, faces = np.unique(edge_ids.ravel(), return_inverse=True)
    faces = faces.reshape(-1, 3).astype(np.int64)
    axis = grid_edges // values.size
    start = np.stack(np.unravel_index(grid_edges % values.size, values.shape), axis=1)
    end = start.copy()
    end[np.arange(axis.size), axis] += 1
    v0 = values[tuple(start.T)]
    v1 = values[tuple(end.T)]
    t = v0 / (v0 - v1)
    positions = start + t[:, None] * (end - start)
    return origin + spacing * positions, faces


def _round_cone_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray, ra: float, rb: float) -> np.ndarray:
    """Signed distance (N,) from points (N, 3) to the convex hull of the spheres (a, ra) and (b, rb)."""
    axis = b - a
    length = float(np.sqrt(axis @ axis))
    relative = points - a
    along = relative @ (axis / length)
    radial = np.sqrt(np.maximum(np.einsum("ij,ij->i", relative, relative) - along**2, 0.0))
    sin_slope = (ra - rb) / length
    cos_slope = np.sqrt(1.0 - sin_slope**2)
    # Coordinate of the point along the tangent line of the cone's side, measured from sphere a's tangent point.
    tangential = along * cos_slope - radial * sin_slope
    to_side = along * sin_slope + radial * cos_slope - ra
    to_a = np.sqrt(along**2 + radial**2) - ra
    to_b = np.sqrt((along - length) ** 2 + radial**2) - rb
    return np.where(tangential < 0.0, to_a, np.where(tangential > length * cos_slope, to_b, to_side))


def _smooth_min(a: np.ndarray, b: np.ndarray, blend: float) -> np.ndarray:
    """Polynomial smooth minimum: equals min(a, b) where |a - b| >= blend, C1 everywhere."""
    weight = np.clip(0.5 + 0.5 * (b - a) / blend, 0.0, 1.0)
    return b + (a - b) * weight - blend * weight * (1.0 - weight)


@dataclass(frozen=True)
class _Bone:
    """One rigid part of the creature: its primitives (round cones) and the joint it turns about.

    primitives: tuples (a, radius_a, b, radius_b), a and b (3,) in the rest pose; blend: smooth-union
    radius with the parts before it; parent: index of the parent bone (-1 for the root).
    """

    name: str
    parent: int
    pivot: np.ndarray
    primitives: tuple
    blend: float


@lru_cache(maxsize=1)
def _creature_bones() -> tuple[_Bone, ...]:
    """The rest-pose skeleton, parents before children."""
    bones: list[_Bone] = []

    def add(name, parent, pivot, primitives, blend):
        bones.append(
            _Bone(
                name,
                -1 if parent is None else next(i for i, b in enumerate(bones) if b.name == parent),
                np.asarray(pivot, dtype=float),
                tuple((np.asarray(a, float), ra, np.asarray(b, float), rb) for a, ra, b, rb in primitives),
                blend,
            )
        )

    add("spine", None, (0, 1.0, 0), [
        ((0, 1.00, -0.55), 0.30, (0, 0.97, -0.05), 0.31),
        ((0, 0.97, -0.05), 0.31, (0, 1.02, 0.42), 0.36),
    ], 0.10)
    add("neck", "spine", (0, 1.10, 0.55), [((0, 1.08, 0.55), 0.20, (0, 1.50, 0.92), 0.13)], 0.12)
    add("head", "neck", (0, 1.52, 0.93), [
        ((0, 1.62, 0.98), 0.19, (0, 1.50, 1.33), 0.09),
        ((0.09, 1.72, 0.93), 0.075, (0.14, 1.92, 0.87), 0.05),
        ((-0.09, 1.72, 0.93), 0.075, (-0.14, 1.92, 0.87), 0.05),
    ], 0.06)
    add("tail_base", "spine", (0, 1.08, -0.80), [((0, 1.08, -0.80), 0.09, (0, 1.20, -1.08), 0.075)], 0.06)
    add("tail_middle", "tail_base", (0, 1.20, -1.08), [((0, 1.20, -1.08), 0.075, (0, 1.25, -1.36), 0.065)], 0.03)
    add("tail_tip", "tail_middle", (0, 1.25, -1.36), [((0, 1.25, -1.36), 0.065, (0, 1.22, -1.62), 0.055)], 0.03)
    for side, sign in (("right", 1.0), ("left", -1.0)):
        def mirrored(*points, sign=sign):
            return [(sign * p[0], p[1], p[2]) for p in points]

        shoulder, elbow, wrist, toe = mirrored((0.22, 0.92, 0.45), (0.23, 0.52, 0.50), (0.23, 0.09, 0.47), (0.23, 0.07, 0.60))
        add(f"front_upper_{side}", "spine", shoulder, [(shoulder, 0.15, elbow, 0.095)], 0.10)
        add(f"front_lower_{side}", f"front_upper_{side}", elbow, [(elbow, 0.09, wrist, 0.07), (wrist, 0.075, toe, 0.07)], 0.04)
        hip, knee, hock, heel, toe = mirrored((0.20, 0.98, -0.50), (0.23, 0.58, -0.38), (0.23, 0.30, -0.66), (0.23, 0.09, -0.60), (0.23, 0.07, -0.48))
        add(f"hind_upper_{side}", "spine", hip, [(hip, 0.20, knee, 0.11)], 0.10)
        add(f"hind_lower_{side}", f"hind_upper_{side}", knee, [(knee, 0.10, hock, 0.075), (hock, 0.075, heel, 0.07), (heel, 0.075, toe, 0.07)], 0.04)
    return tuple(bones)


_MIRROR = np.array([-1.0, 1.0, 1.0])
_FAR = 10.0  # field value where no part is near; larger than any distance that matters


@lru_cache(maxsize=1)
def _creature_primitives() -> tuple[tuple[np.ndarray, float, np.ndarray, float, float, np.ndarray, np.ndarray], ...]:
    """All round cones (a, radius_a, b, radius_b, blend, box_low, box_high), in smooth-union order,
    each right-side cone (x > 0) directly followed by its mirror image on the left.

    Outside its box (the cone's bounding box widened by its blend radius and a margin) a cone cannot
    change the field where the field is below the margin, i.e. anywhere near the surface."""
    margin = 0.15
    cones = [(a, ra, b, rb, bone.blend) for bone in _creature_bones() for a, ra, b, rb in bone.primitives]
    ordered = []
    for a, ra, b, rb, blend in cones:
        if a[0] < 0 or b[0] < 0:
            continue  # added right after its right-side twin
        ordered.append((a, ra, b, rb, blend))
        if a[0] > 0 or b[0] > 0:
            twin = next(c for c in cones if np.array_equal(c[0], a * _MIRROR) and np.array_equal(c[2], b * _MIRROR))
            ordered.append(twin)
    return tuple(
        (a, ra, b, rb, blend, np.minimum(a - ra, b - rb) - blend - margin, np.maximum(a + ra, b + rb) + blend + margin)
        for a, ra, b, rb, blend in ordered
    )


def creature_field(points: np.ndarray) -> np.ndarray:
    """Implicit function (N,) of the rest-pose creature at points (N, 3).

    Negative inside, zero on the surface and close to a signed distance near it; exactly symmetric
    under the mirror x -> -x. Coordinates: x left-right, y up (feet at y ~ 0), z forward (head at
    z ~ 1.4, tail tip at z ~ -1.7)."""
    return _field_stencil(_as_points(points), np.zeros((1, 3)))[0]


def _as_points(points: np.ndarray) -> np.ndarray:
    """points as a float64 (N, 3) array; ValueError for anything else."""
    array = np.asarray(points, dtype=float)
    if array.ndim != 2 or array.shape[1] != 3 or len(array) == 0:
        raise ValueError(f"expected a non-empty (N, 3) array of points, got shape {array.shape}")
    return array


def _field_stencil(points: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """creature_field at points + offset for each of the small offsets (K, 3): values (K, N).

    A left-right pair of cones is first merged on its own, with its two distances in sorted order, so
    that the result does not depend on which side comes first and the field is bitwise symmetric."""
    field = np.full((len(offsets), len(points)), _FAR)
    pending = None  # distances (K, N) of a right-side cone, waiting for its left twin
    for a, ra, b, rb, blend, low, high in _creature_primitives():
        near = np.flatnonzero(np.all((points > low) & (points < high), axis=1))
        shifted = (points[near][None, :, :] + offsets[:, None, :]).reshape(-1, 3)
        distance = np.full_like(field, _FAR)
        distance[:, near] = _round_cone_distance(shifted, a, b, ra, rb).reshape(len(offsets), -1)
        if a[0] > 0 or b[0] > 0:
            pending = distance
            continue
        if pending is not None:
            distance = _smooth_min(np.minimum(pending, distance), np.maximum(pending, distance), blend)
            pending = None
        field = _smooth_min(field, distance, blend)
    return field


def _field_and_gradient(points: np.ndarray, step: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """creature_field (N,) at points (N, 3) and its central-difference gradient (N, 3)."""
    values = _field_stencil(points, np.vstack([np.zeros(3), step * np.eye(3), -step * np.eye(3)]))
    return values[0], (values[1:4] - values[4:7]).T / (2 * step)


_EDGES_PER_RADIUS = 0.7  # target edge length at most this times the local radius (about 9 edges around)


def _local_radius(points: np.ndarray) -> np.ndarray:
    """Thickness (N,) of the creature near points (N, 3) on its surface: the radius, at the nearest
    point of its axis, of the round cone nearest to each point."""
    best_distance = np.full(len(points), np.inf)
    radius = np.zeros(len(points))
    for a, ra, b, rb, *_ in _creature_primitives():
        axis = b - a
        along = np.clip((points - a) @ axis / (axis @ axis), 0.0, 1.0)
        distance = _round_cone_distance(points, a, b, ra, rb)
        nearer = distance < best_distance
        best_distance[nearer] = distance[nearer]
        radius[nearer] = ra + (rb - ra) * along[nearer]
    return radius


def _unit(vectors: np.ndarray) -> np.ndarray:
    return vectors / np.maximum(np.linalg.norm(vectors, axis=1, keepdims=True), 1e-12)


def _project_to_surface(points: np.ndarray, iterations: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Newton steps along the gradient that bring points (N, 3) onto the zero level set.

    Returns the projected points (N, 3) and the outward unit normals (N, 3) there."""
    for _ in range(iterations):
        value, gradient = _field_and_gradient(points)
        points = points - (value / np.maximum(np.sum(gradient**2, axis=1), 1e-12))[:, None] * gradient
    return points, _unit(gradient)


class _Remesher:
    """Adaptive isotropic remeshing of a closed manifold triangle mesh onto the creature's surface.

    Edge splits, collapses and valence-improving flips (each keeps the mesh a closed, consistently wound
    2-manifold of the same topology), then tangential smoothing and projection back onto the surface,
    after Botsch & Kobbelt, "A remeshing approach to multiresolution modeling" (SGP 2004). The target
    edge length is `edge`, shortened (down to half) on thin parts so that each has enough edges around it.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, edge: float):
        self.edge = edge
        # Twice the smallest area a new face may have, squared: 1% of the smallest target edge squared.
        self.min_double_area2 = (0.01 * (0.5 * edge) ** 2) ** 2
        vertices, normals = _project_to_surface(vertices)
        self._load(vertices, faces, normals)

    def set_edge(self, edge: float) -> None:
        self.edge = edge
        self._load(*self.arrays())

    def _load(self, vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, sizes: np.ndarray | None = None) -> None:
        """Set the mesh; sizes (n,) are the target edge lengths at the vertices (computed if None)."""
        self.positions = vertices.tolist()
        self.normals = normals.tolist()
        self.sizes = (self._sizes_at(vertices) if sizes is None else sizes).tolist()
        self.faces = faces.tolist()
        self.vertex_faces = [set() for _ in range(len(vertices))]
        for face_id, face in enumerate(self.faces):
            for v in face:
                self.vertex_faces[v].add(face_id)

    def _sizes_at(self, vertices: np.ndarray) -> np.ndarray:
        """Target edge lengths (n,) at vertices (n, 3)."""
        return self.edge * np.clip(_EDGES_PER_RADIUS * _local_radius(vertices) / self.edge, 0.5, 1.0)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Current mesh without removed elements: vertices (n, 3) float64, faces (m, 3) int64 and the
        (approximate) surface normals (n, 3) at the vertices."""
        faces = np.array([f for f in self.faces if f is not None], dtype=np.int64).reshape(-1, 3)
        used = self._used()
        new_index = np.cumsum(used) - 1
        return (
            np.array(self.positions, dtype=float)[used],
            new_index[faces],
            np.array(self.normals, dtype=float)[used],
        )

    def _used(self) -> np.ndarray:
        return np.array([bool(s) for s in self.vertex_faces])

    @property
    def vertex_count(self) -> int:
        return sum(1 for faces in self.vertex_faces if faces)

    def _neighbours(self, v: int) -> set:
        faces = self.faces
        ring = set()
        for face_id in self.vertex_faces[v]:
            ring.update(faces[face_id])
        ring.discard(v)
        return ring

    def _face_ok(self, a: int, b: int, c: int, pa, pb, pc) -> bool:
        """Whether triangle (a, b, c) placed at pa, pb, pc is non-degenerate and faces outwards."""
        ux, uy, uz = pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]
        vx, vy, vz = pc[0] - pa[0], pc[1] - pa[1], pc[2] - pa[2]
        nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        na, nb, nc = self.normals[a], self.normals[b], self.normals[c]
        rx, ry, rz = na[0] + nb[0] + nc[0], na[1] + nb[1] + nc[1], na[2] + nb[2] + nc[2]
        area2 = nx * nx + ny * ny + nz * nz
        if area2 <= self.min_double_area2:
            return False
        dot = nx * rx + ny * ry + nz * rz
        return dot > 0.0 and dot * dot > 0.04 * area2 * (rx * rx + ry * ry + rz * rz)

    def _edge_faces(self, a: int, b: int):
        """The faces (a, b, c) and (b, a, d) on edge ab as (face_id_ab, c, face_id_ba, d), or None."""
        shared = self.vertex_faces[a] & self.vertex_faces[b]
        if len(shared) != 2:
            return None
        result = [None, None, None, None]
        for face_id in shared:
            face = self.faces[face_id]
            i = face.index(a)
            if face[(i + 1) % 3] == b:
                result[0], result[1] = face_id, face[(i + 2) % 3]
            else:
                result[2], result[3] = face_id, face[(i + 1) % 3]
        return None if None in result else result

    def _relative_length2(self, a: int, b: int) -> float:
        """Squared length of edge ab over the square of its target length."""
        pa, pb = self.positions[a], self.positions[b]
        size = (self.sizes[a] + self.sizes[b]) / 2
        return ((pa[0] - pb[0]) ** 2 + (pa[1] - pb[1]) ** 2 + (pa[2] - pb[2]) ** 2) / (size * size)

    def _edges_by_relative_length(self, descending: bool) -> tuple[np.ndarray, np.ndarray]:
        """All edges (E, 2) sorted by length over target length, and those ratios (E,)."""
        vertices = np.array(self.positions, dtype=float)
        sizes = np.array(self.sizes)
        edges = unique_edges(np.array([f for f in self.faces if f is not None], dtype=np.int64))
        ratios = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1) / sizes[edges].mean(axis=1)
        order = np.argsort(-ratios if descending else ratios, kind="stable")
        return edges[order], ratios[order]

    def split_long_edges(self, max_ratio: float, limit: int | None = None) -> int:
        """Split edges longer than max_ratio times their target length at their midpoints, relatively
        longest first; at most limit splits. Returns the number of splits."""
        edges, ratios = self._edges_by_relative_length(descending=True)
        candidates = int(np.count_nonzero(ratios > max_ratio))
        done = 0
        for a, b in edges[:candidates].tolist():
            if limit is not None and done >= limit:
                break
            found = self._edge_faces(a, b)
            if found is None:
                continue
            face_ab, c, face_ba, d = found
            m = len(self.positions)
            pa, pb = self.positions[a], self.positions[b]
            self.positions.append([(pa[i] + pb[i]) / 2 for i in range(3)])
            na, nb = self.normals[a], self.normals[b]
            self.normals.append([(na[i] + nb[i]) / 2 for i in range(3)])
            self.sizes.append((self.sizes[a] + self.sizes[b]) / 2)
            new_c, new_d = len(self.faces), len(self.faces) + 1
            self.faces[face_ab] = [a, m, c]
            self.faces[face_ba] = [b, m, d]
            self.faces.append([m, b, c])
            self.faces.append([m, a, d])
            self.vertex_faces.append({face_ab, face_ba, new_c, new_d})
            self.vertex_faces[a].discard(face_ba)
            self.vertex_faces[a].add(new_d)
            self.vertex_faces[b].discard(face_ab)
            self.vertex_faces[b].add(new_c)
            self.vertex_faces[c].add(new_c)
            self.vertex_faces[d].add(new_d)
            done += 1
        return done

    def collapse_short_edges(self, min_ratio: float, max_ratio: float, limit: int | None = None) -> int:
        """Collapse edges shorter than min_ratio times their target length to their midpoints, relatively
        shortest first, unless that would change the topology, leave a vertex of valence < 3, create an
        edge longer than max_ratio times its target or a flipped or degenerate face; at most limit
        collapses. Returns the number of collapses."""
        edges, ratios = self._edges_by_relative_length(descending=False)
        candidates = int(np.count_nonzero(ratios < min_ratio))
        max_ratio2 = max_ratio**2
        min_ratio2 = min_ratio**2
        positions, sizes = self.positions, self.sizes
        done = 0
        for u, v in edges[:candidates].tolist():
            if limit is not None and done >= limit:
                break
            if not self.vertex_faces[u] or not self.vertex_faces[v] or self._relative_length2(u, v) >= min_ratio2:
                continue
            found = self._edge_faces(u, v)
            if found is None:
                continue
            face_uv, c, face_vu, d = found
            ring_u, ring_v = self._neighbours(u), self._neighbours(v)
            if ring_u & ring_v != {c, d} or len(self.vertex_faces[c]) <= 3 or len(self.vertex_faces[d]) <= 3:
                continue
            if len(ring_u) + len(ring_v) - 4 < 3:
                continue
            pu, pv = positions[u], positions[v]
            midpoint = [(pu[i] + pv[i]) / 2 for i in range(3)]
            size = (sizes[u] + sizes[v]) / 2
            if any(
                ((midpoint[0] - p[0]) ** 2 + (midpoint[1] - p[1]) ** 2 + (midpoint[2] - p[2]) ** 2)
                > max_ratio2 * ((size + sizes[w]) / 2) ** 2
                for w, p in ((w, positions[w]) for w in (ring_u | ring_v) - {u, v})
            ):
                continue
            changed = (self.vertex_faces[u] | self.vertex_faces[v]) - {face_uv, face_vu}
            ok = True
            for face_id in changed:
                face = [v if w == u else w for w in self.faces[face_id]]
                points = [midpoint if w == v else positions[w] for w in face]
                if not self._face_ok(face[0], face[1], face[2], *points):
                    ok = False
                    break
            if not ok:
                continue
            for face_id in (face_uv, face_vu):
                for w in self.faces[face_id]:
                    self.vertex_faces[w].discard(face_id)
                self.faces[face_id] = None
            for face_id in self.vertex_faces[u]:
                self.faces[face_id] = [v if w == u else w for w in self.faces[face_id]]
                self.vertex_faces[v].add(face_id)
            self.vertex_faces[u] = set()
            positions[v] = midpoint
            sizes[v] = size
            nu, nv = self.normals[u], self.normals[v]
            self.normals[v] = [(nu[i] + nv[i]) / 2 for i in range(3)]
            done += 1
        return done

    def flip_edges(self) -> int:
        """Flip edges where that brings the four vertices' valences closer to 6. Returns the count."""
        faces = np.array([f for f in self.faces if f is not None], dtype=np.int64)
        done = 0
        for a, b in self._flip_candidates(faces, len(self.positions)).tolist():
            found = self._edge_faces(a, b)
            if found is None:
                continue
            face_ab, c, face_ba, d = found
            valence = [len(self.vertex_faces[w]) for w in (a, b, c, d)]
            if valence[0] <= 3 or valence[1] <= 3 or c == d or d in self._neighbours(c):
                continue
            before = sum((n - 6) ** 2 for n in valence)
            after = sum((n - 6 + s) ** 2 for n, s in zip(valence, (-1, -1, 1, 1)))
            if after >= before:
                continue
            pa, pb, pc, pd = (self.positions[w] for w in (a, b, c, d))
            if not (self._face_ok(b, c, d, pb, pc, pd) and self._face_ok(c, a, d, pc, pa, pd)):
                continue
            self.faces[face_ab] = [b, c, d]
            self.faces[face_ba] = [c, a, d]
            self.vertex_faces[a].discard(face_ab)
            self.vertex_faces[b].discard(face_ba)
            self.vertex_faces[c].add(face_ba)
            self.vertex_faces[d].add(face_ab)
            done += 1
        return done

    @staticmethod
    def _flip_candidates(faces: np.ndarray, n: int) -> np.ndarray:
        """Edges (E, 2) whose flip improves the valences in the mesh faces (m, 3) over n vertices as
        it is, as (a, b) with a -> b in one face."""
        valence = np.bincount(faces.ravel(), minlength=n)
        a, b, opposite = faces.T, np.roll(faces, -1, axis=1).T, np.roll(faces, -2, axis=1).T
        a, b, opposite = a.ravel(), b.ravel(), opposite.ravel()
        order = np.argsort(np.minimum(a, b) * n + np.maximum(a, b), kind="stable")
        # In a closed manifold every edge has two half-edges; after sorting they are adjacent.
        first, second = order[0::2], order[1::2]
        c, d = opposite[first], opposite[second]
        a, b = a[first], b[first]
        before = (valence[a] - 6) ** 2 + (valence[b] - 6) ** 2 + (valence[c] - 6) ** 2 + (valence[d] - 6) ** 2
        after = (valence[a] - 7) ** 2 + (valence[b] - 7) ** 2 + (valence[c] - 5) ** 2 + (valence[d] - 5) ** 2
        better = after < before
        return np.stack([a[better], b[better]], axis=1)

    def smooth(self, iterations: int, step: float = 0.6) -> None:
        """Move vertices towards their neighbours' centroid within the tangent plane, then back onto
        the surface."""
        used = np.flatnonzero(self._used())
        vertices, faces, normals = self.arrays()
        edges = unique_edges(faces)
        n = len(vertices)
        adjacency = sp.coo_matrix(
            (np.ones(2 * len(edges)), (edges.ravel(), edges[:, ::-1].ravel())), shape=(n, n)
        ).tocsr()
        degree = np.asarray(adjacency.sum(axis=1)).ravel()
        for _ in range(iterations):
            move = adjacency @ vertices / degree[:, None] - vertices
            move -= np.sum(move * normals, axis=1, keepdims=True) * normals
            vertices, normals = _project_to_surface(vertices + step * move, iterations=1)
        positions = np.array(self.positions)
        all_normals = np.array(self.normals)
        sizes = np.array(self.sizes)
        positions[used], all_normals[used] = vertices, normals
        sizes[used] = self._sizes_at(vertices)
        self.positions, self.normals, self.sizes = positions.tolist(), all_normals.tolist(), sizes.tolist()



def _remesh(vertices: np.ndarray, faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Isotropic remesh of a closed manifold mesh of the creature with exactly n_vertices vertices.

    vertices (n, 3), faces (m, 3) -> vertices (n_vertices, 3) on the implicit surface, faces (f, 3)."""
    area = face_areas(vertices, faces).sum()
    # A closed mesh of equilateral triangles with edge L has about 2 n faces of area sqrt(3)/4 L^2.
    edge = np.sqrt(2.0 * area / (np.sqrt(3.0) * n_vertices))
    remesher = _Remesher(vertices, faces, edge)
    for iteration in range(4):
        if iteration == 2:  # correct the edge length for the count the thresholds actually give
            remesher.set_edge(remesher.edge * np.sqrt(remesher.vertex_count / n_vertices))
        remesher.split_long_edges(4.0 / 3.0)
        remesher.collapse_short_edges(0.8, 4.0 / 3.0)
        remesher.flip_edges()
        remesher.smooth(2)
    for _ in range(20):
        excess = remesher.vertex_count - n_vertices
        if excess > 0:
            remesher.collapse_short_edges(np.inf, 1.5, limit=excess)
        elif excess < 0:
            remesher.split_long_edges(0.0, limit=-excess)
        else:
            break
    else:
        raise RuntimeError(f"remeshing did not reach {n_vertices} vertices")
    remesher.flip_edges()
    remesher.smooth(3)
    vertices, faces, _ = remesher.arrays()
    return vertices, faces


def _is_closed_genus_zero(n_vertices: int, faces: np.ndarray) -> bool:
    """Whether faces (m, 3) over n_vertices vertices form one closed, consistently wound sphere-like
    surface: every directed edge once with its reverse present, one component, Euler characteristic 2."""
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    keys = directed[:, 0] * n_vertices + directed[:, 1]
    reverse = directed[:, 1] * n_vertices + directed[:, 0]
    if len(np.unique(keys)) != len(keys) or not np.all(np.isin(reverse, keys)):
        return False
    n_components, _ = connected_components(
        sp.coo_matrix((np.ones(len(directed)), (directed[:, 0], directed[:, 1])), shape=(n_vertices, n_vertices))
    )
    n_edges = len(keys) // 2
    return n_components == 1 and len(np.unique(faces)) == n_vertices and n_vertices - n_edges + len(faces) == 2


def _largest_component(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The connected component with the most faces: vertices (k, 3), faces (l, 3) renumbered."""
    n = len(vertices)
    _, labels = connected_components(
        sp.coo_matrix((np.ones(2 * len(faces)), (faces[:, [0, 1]].ravel(), faces[:, [1, 2]].ravel())), shape=(n, n))
    )
    face_labels = labels[faces[:, 0]]
    keep = faces[face_labels == np.bincount(face_labels).argmax()]
    used = np.unique(keep)
    new_index = np.full(n, -1, dtype=np.int64)
    new_index[used] = np.arange(len(used))
    return vertices[used], new_index[keep]


_APPROXIMATE_AREA = 6.7  # surface area of the rest-pose creature, to choose the grid spacing


def make_creature_mesh(n_vertices: int = 5000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The creature in its rest pose (left-right symmetric shape), meshed with exactly n_vertices vertices.

    The marching-cubes grid's spacing and offset depend on n_vertices and seed, so two calls with
    different arguments give meshes of the same surface with unrelated connectivity. Triangles are
    near-equilateral from about 1000 vertices on; at 500 the thin parts are coarse.
    Returns vertices (n_vertices, 3) float64 on the surface and faces (m, 3) int64 (outward-wound,
    closed, one genus-0 component)."""
    if n_vertices < 500:
        raise ValueError(f"n_vertices must be at least 500, got {n_vertices}")
    rng = np.random.default_rng(seed)
    edge = np.sqrt(2.0 * _APPROXIMATE_AREA / (np.sqrt(3.0) * n_vertices))
    primitives = _creature_primitives()
    low = np.min([np.minimum(a - ra, b - rb) for a, ra, b, rb, *_ in primitives], axis=0)
    high = np.max([np.maximum(a + ra, b + rb) for a, ra, b, rb, *_ in primitives], axis=0)
    for _ in range(5):  # a grid too coarse for a thin part can change the topology: try another grid
        spacing = edge * rng.uniform(0.8, 0.9)
        origin = low - 2 * spacing - rng.uniform(0.0, spacing, size=3)
        shape = np.ceil((high + 2 * spacing - origin) / spacing).astype(int) + 1
        axes = [origin[i] + spacing * np.arange(shape[i]) for i in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        vertices, faces = _marching_cubes(creature_field(grid).reshape(shape), origin, spacing)
        vertices, faces = _largest_component(vertices, faces)
        if _is_closed_genus_zero(len(vertices), faces):
            break
    else:
        raise RuntimeError("marching cubes did not give a closed genus-0 surface")
    vertices, faces = _remesh(vertices, faces, n_vertices)
    if not _is_closed_genus_zero(len(vertices), faces):
        raise RuntimeError("remeshing broke the surface")
    return vertices, faces


# Pose of mesh B: rotation vectors in degrees (about each bone's pivot, in the parent's frame), each
# scaled by a seeded factor in [0.8, 1.2]. The pose is deliberately left-right asymmetric.
_POSE_B = {
    "neck": (-20.0, 0.0, 0.0),
    "head": (15.0, 30.0, 0.0),
    "tail_base": (-15.0, 25.0, 0.0),
    "tail_middle": (0.0, 25.0, 0.0),
    "tail_tip": (0.0, 25.0, 0.0),
    "front_upper_right": (-25.0, 0.0, 0.0),
    "front_lower_right": (45.0, 0.0, 0.0),
    "front_upper_left": (12.0, 0.0, 0.0),
    "hind_upper_right": (15.0, 0.0, 0.0),
    "hind_lower_right": (-15.0, 0.0, 0.0),
    "hind_upper_left": (-15.0, 0.0, 0.0),
    "hind_lower_left": (10.0, 0.0, 0.0),
}
_SKINNING_SOFTNESS = 0.15  # distance scale over which a vertex's weight passes from one bone to the next


def _bone_transforms(pose: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (n_bones, 3, 3) and translations (n_bones, 3) of the posed skeleton, mapping
    rest-pose points x to R x + t; pose maps bone names to rotation vectors in radians."""
    bones = _creature_bones()
    rotations = np.empty((len(bones), 3, 3))
    translations = np.empty((len(bones), 3))
    for i, bone in enumerate(bones):
        local = Rotation.from_rotvec(pose.get(bone.name, np.zeros(3))).as_matrix()
        local_shift = bone.pivot - local @ bone.pivot
        if bone.parent < 0:
            rotations[i], translations[i] = local, local_shift
        else:
            rotations[i] = rotations[bone.parent] @ local
            translations[i] = rotations[bone.parent] @ local_shift + translations[bone.parent]
    return rotations, translations


def _skinning_weights(points: np.ndarray) -> np.ndarray:
    """Smooth bone weights (N, n_bones) of rest-pose points (N, 3).

    A bone's weight falls off as a Gaussian of how much farther the point is from the bone's own shape
    than from the nearest bone's, so each point follows the part it lies on, blends across joints over
    about _SKINNING_SOFTNESS, and ignores bones that are clearly farther away."""
    bones = _creature_bones()
    distance = np.empty((len(points), len(bones)))
    for i, bone in enumerate(bones):
        distance[:, i] = np.min([_round_cone_distance(points, a, b, ra, rb) for a, ra, b, rb in bone.primitives], axis=0)
    weights = np.exp(-(((distance - distance.min(axis=1, keepdims=True)) / _SKINNING_SOFTNESS) ** 2))
    return weights / weights.sum(axis=1, keepdims=True)


def pose_creature(vertices_rest: np.ndarray, seed: int = 0) -> np.ndarray:
    """Vertices (N, 3) of the rest-pose creature moved into pose B (a smooth, nearly isometric warp by
    linear blend skinning); the angles vary a little with seed."""
    vertices_rest = _as_points(vertices_rest)
    rng = np.random.default_rng(seed)
    pose = {name: np.radians(angles) * rng.uniform(0.8, 1.2) for name, angles in _POSE_B.items()}
    rotations, translations = _bone_transforms(pose)
    weights = _skinning_weights(vertices_rest)
    per_bone = np.einsum("bij,nj->nbi", rotations, vertices_rest) + translations[None]
    return np.einsum("nb,nbi->ni", weights, per_bone)


def mirror_correspondence(vertices_rest: np.ndarray) -> np.ndarray:
    """For each vertex of a rest-pose creature mesh (N, 3), the vertex nearest to its mirror image
    under x -> -x: (N,) int64, the left-right symmetry map of the mesh onto itself."""
    vertices_rest = _as_points(vertices_rest)
    _, nearest = cKDTree(vertices_rest).query(vertices_rest * _MIRROR)
    return nearest.astype(np.int64)


@dataclass(frozen=True)
class SyntheticPair:
    """Two meshes A and B of the creature with ground truth.

    A is in the rest pose (left-right symmetric), B in another pose; they were meshed independently.
    vertices_a (nA, 3), faces_a (fA, 3) int64, vertices_b (nB, 3), faces_b (fB, 3) int64.
    gt_ab (nA,) int64: vertex of B matching each vertex of A (the p2p_AB of the ground truth).
    gt_ab_mirror (nA,) int64: vertex of B matching the mirror image (x -> -x) of each vertex of A,
    the orientation-reversing "symmetric" ground truth.
    vertices_b_rest (nB, 3): B before posing (same faces), where both ground truths were computed.
    """

    vertices_a: np.ndarray
    faces_a: np.ndarray
    vertices_b: np.ndarray
    faces_b: np.ndarray
    gt_ab: np.ndarray
    gt_ab_mirror: np.ndarray
    vertices_b_rest: np.ndarray


def make_creature_pair(n_vertices_a: int = 5000, n_vertices_b: int = 5000, seed: int = 0) -> SyntheticPair:
    """A (rest pose) and B (posed) meshes of the creature with exactly n_vertices_a / n_vertices_b
    vertices and their ground-truth maps (nearest vertex in the rest pose). Deterministic in seed."""
    seed_a, seed_b, seed_pose = (int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(3))
    vertices_a, faces_a = make_creature_mesh(n_vertices_a, seed_a)
    vertices_b_rest, faces_b = make_creature_mesh(n_vertices_b, seed_b)
    tree = cKDTree(vertices_b_rest)
    _, gt_ab = tree.query(vertices_a)
    _, gt_ab_mirror = tree.query(vertices_a * _MIRROR)
    return SyntheticPair(
        vertices_a=vertices_a,
        faces_a=faces_a,
        vertices_b=pose_creature(vertices_b_rest, seed_pose),
        faces_b=faces_b,
        gt_ab=gt_ab.astype(np.int64),
        gt_ab_mirror=gt_ab_mirror.astype(np.int64),
        vertices_b_rest=vertices_b_rest,
    )
