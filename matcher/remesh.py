"""Remeshing of training shapes with a sampling density that changes over the surface.

FAUST_a and SCAPE_a (the benchmarks' "anisotropic" remeshings) are sampled unevenly: on a FAUST_a mesh
the triangles of one part of the body are about 3.6 times larger (median area) than the rest, while
FAUST_r and SMAL_r meshes are sampled about evenly. :func:`density_varied_remesh` makes such meshes out
of a training shape, so that the feature extractor can be trained (``augment_remesh`` in the training
config) and settings tuned (``benchmarks/make_density_tuning_set.py``) on meshings like those without
touching the test sets.

The construction: an isotropic remeshing of the whole surface at a coarse edge length (Botsch-Kobbelt
remeshing, gpytoolbox), then one midpoint subdivision (1 -> 4) of the triangles outside a random
"coarse" region (the vertices on one side of a plane of random direction), closed by red-green splits
on the border, with the new vertices projected back onto the original surface. The fine part's
triangles are a quarter of the coarse part's, the ratio seen on FAUST_a.

gpytoolbox is an optional dependency (the ``train`` extra): importing this module works without it,
calling :func:`density_varied_remesh` raises :class:`RemeshUnavailable`.
"""
from __future__ import annotations

import numpy as np


class RemeshUnavailable(RuntimeError):
    """gpytoolbox, which the remeshing needs, is not installed."""


def density_varied_remesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    rng: np.random.Generator,
    *,
    target_vertices: int,
    coarse_fraction: tuple[float, float] = (0.15, 0.5),
) -> tuple[np.ndarray, np.ndarray]:
    """A new meshing of the surface (vertices ``(n, 3)`` float, faces ``(m, 3)`` int), unevenly sampled.

    target_vertices: about how many vertices the result has. coarse_fraction: range of the share of
    the vertices of the uniform remeshing left unrefined (the coarse region, on one side of a plane
    whose normal is drawn at random from `rng`). Returns ``(vertices (n', 3) float64, faces (m', 3)
    int64)``; every vertex lies on the input surface, faces keep the input's orientation.
    """
    try:
        import gpytoolbox
    except ImportError:
        raise RemeshUnavailable("remeshing needs gpytoolbox (pip install -e '.[train]')") from None
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int32)
    share = float(rng.uniform(*coarse_fraction))
    # a coarse share s of the uniform remesh's n0 vertices stays, the rest is subdivided (about 4x the vertices):
    # n0 * (s + 4 (1 - s)) ~ target
    uniform_vertices = target_vertices / (share + 4.0 * (1.0 - share))
    area = 0.5 * np.linalg.norm(np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]],
                                         vertices[faces[:, 2]] - vertices[faces[:, 0]]), axis=1).sum()
    # an equilateral mesh has about 2 triangles per vertex, each of area sqrt(3)/4 h^2
    edge = float(np.sqrt(area / (2.0 * uniform_vertices) * 4.0 / np.sqrt(3.0)))
    coarse_v, coarse_f = gpytoolbox.remesh_botsch(vertices, faces, 10, edge, True)
    coarse_f = np.asarray(coarse_f, dtype=np.int64)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    height = coarse_v @ direction
    in_coarse = height >= np.quantile(height, 1.0 - share)
    refined = ~in_coarse[coarse_f].all(axis=1)
    new_v, new_f = _subdivide_faces(coarse_v, coarse_f, refined)
    first_new = len(coarse_v)
    if len(new_v) > first_new:
        _, face_index, barycentric = gpytoolbox.squared_distance(new_v[first_new:], vertices, faces, use_cpp=True)
        corners = vertices[faces[np.asarray(face_index, dtype=np.int64)]]          # (p, 3, 3)
        new_v[first_new:] = np.einsum("pk,pkd->pd", np.asarray(barycentric), corners)
    return new_v, new_f


def _subdivide_faces(vertices: np.ndarray, faces: np.ndarray, refine: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint subdivision (1 -> 4) of the faces where ``refine`` ``(m,)`` is True, with red-green closure.

    Every edge of a refined face gets its midpoint; a face with one or two split edges (on the border of
    the refined part) is split into two or three triangles, so the result has no T-junctions. The
    midpoints are appended after the input vertices. Returns (vertices (n + e, 3), faces (m', 3) int64).
    """
    m = len(faces)
    edges = np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1)   # (m, 3, 2): edge j = (v_j, v_j+1)
    keys = np.sort(edges, axis=2).reshape(-1, 2)
    unique, edge_of = np.unique(keys, axis=0, return_inverse=True)
    edge_of = edge_of.reshape(m, 3)
    split = np.zeros(len(unique), dtype=bool)
    split[edge_of[refine].ravel()] = True
    midpoint_index = np.full(len(unique), -1, dtype=np.int64)
    midpoint_index[split] = len(vertices) + np.arange(split.sum())
    midpoints = 0.5 * (vertices[unique[split, 0]] + vertices[unique[split, 1]])
    mid = midpoint_index[edge_of]                                                       # (m, 3), -1 where unsplit
    is_split = mid >= 0
    count = is_split.sum(axis=1)
    out = [faces[count == 0]]
    # rotate every face so that its split pattern is canonical: one split edge -> edge 0; two -> edges 0 and 1
    shift = np.zeros(m, dtype=np.int64)
    one = count == 1
    shift[one] = np.argmax(is_split[one], axis=1)
    two = count == 2
    shift[two] = (np.argmin(is_split[two], axis=1) + 1) % 3       # the unsplit edge becomes edge 2
    order = (np.arange(3)[None, :] + shift[:, None]) % 3
    v = np.take_along_axis(faces, order, axis=1)                 # v0, v1, v2 after rotation
    e = np.take_along_axis(mid, order, axis=1)                   # midpoints of edges (v0v1), (v1v2), (v2v0)
    f1, f2, f3 = v[one], v[two], v[count == 3]
    m1, m2, m3 = e[one], e[two], e[count == 3]
    out += [np.stack([f1[:, 0], m1[:, 0], f1[:, 2]], 1), np.stack([m1[:, 0], f1[:, 1], f1[:, 2]], 1)]
    out += [np.stack([m2[:, 0], f2[:, 1], m2[:, 1]], 1), np.stack([f2[:, 0], m2[:, 0], m2[:, 1]], 1),
            np.stack([f2[:, 0], m2[:, 1], f2[:, 2]], 1)]
    out += [np.stack([f3[:, 0], m3[:, 0], m3[:, 2]], 1), np.stack([m3[:, 0], f3[:, 1], m3[:, 1]], 1),
            np.stack([m3[:, 2], m3[:, 1], f3[:, 2]], 1), np.stack([m3[:, 0], m3[:, 1], m3[:, 2]], 1)]
    return np.concatenate([vertices, midpoints]), np.concatenate(out).astype(np.int64)
