"""Large meshes matched through proxies: simplified copies matched by the normal pipeline, the map carried back.

A mesh above a size threshold (``Tuning.proxy_above``) is simplified by quadric edge collapse
(`fast-simplification <https://github.com/pyvista/fast-simplification>`_, the decimator pyvista uses: a maintained
wheel with no other dependency than numpy, about 0.2 s for 100k vertices) to ~``PROXY_VERTICES`` vertices, and each
full-resolution vertex is tied to the closest point of the proxy's surface (a proxy face and barycentric weights).
The two proxies are matched (``match_proxies``, the normal pipeline), then the maps are carried to the full meshes:

each full source vertex is sent to the average of the images of its proxy face's corners under the proxies' map,
weighted by its barycentric weights (to the image of the heaviest corner where those images lie more than
``SEAM_EDGES`` proxy edges apart, across a seam of the map): a point near the full target's surface, whose nearest
full target vertex is its match (the same, the other way, for the target's vertices).

Tried and not kept (FAUST_r tr_reg_000 -> tr_reg_001 subdivided twice, ~80k vertices, the same proxy maps; mean
errors x100): that point's nearest full vertex 1.510; instead the best of its 4 / 8 nearest full vertices in a
spectral embedding (the proxy's first 40 eigenfunctions interpolated to the full mesh, against the same average of
the images' embeddings) 1.517 / 1.519, or the embedding ``Phi_T C`` with C re-estimated from the proxies' map and
the image of the heaviest corner as the centre of 32 candidates 1.899 (that corner's image alone: 1.711).

Decimation: ``agg=2`` (fast-simplification's aggressiveness, default 7): lower values keep the shape better at
some cost in time. On that pair (5k originals: 1.305, the full 80k pair matched at full resolution: 1.327), proxies
by agg 1 / 2 gave 1.370 / 1.348 (~5.9k / ~5.0k vertices: agg 1 stops short of the 5k asked; further passes follow
where a pass stops more than 20 % short, as on smooth surfaces); with the pipeline of a few days earlier agg 0 / 1 /
2 / 7 / 10 gave 1.287 / 1.336 / 1.348 / 1.510 / 1.494. Decimating a 320k-vertex mesh took 6.8 / 3.2 / 2.6 s with agg
0 / 1 / 7 (busy 2-core machine).

Every step is a k-d tree query or a fixed amount of work per vertex: linear-logarithmic in the full vertex counts,
nothing quadratic.
"""
from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from matcher.geometry.mesh import Mesh, MeshError, mesh_from_arrays

__all__ = ["PROXY_VERTICES", "SEAM_EDGES", "Proxy", "ProxyMaps", "CarriedMaps", "make_proxy",
           "match_through_proxy", "closest_points_on_surface"]

PROXY_VERTICES = 5000
"""Vertices of a proxy: the size the pipeline is tuned and benchmarked at (FAUST_r, SMAL_r: ~5k)."""
DECIMATION_AGGRESSIVENESS = 2
"""fast-simplification's ``agg`` (see the module docstring for the measurements)."""
SEAM_EDGES = 4.0
"""Corner images further from their average than this many mean proxy edges lie across a seam of the map (on the
measured pair: 0.03 % of the vertices at 4, 7 % at 2, where averaging still helped: 1.510 at 4, 1.534 at 2)."""
_COUNT_SLACK = 1.2  # a careful decimation pass may stop short of the target count by this factor
_CHUNK = 4096  # points per block of the closest-point search (~30 MB of temporaries; larger blocks were slower)


@dataclass(eq=False)
class Proxy:
    """A simplified copy of ``full`` and the tie of each full internal vertex to it.

    ``mesh``: the proxy (a :class:`Mesh` of its own, whose user coordinates are ``full``'s internal ones), or
    ``full`` itself when it was not simplified; ``corners`` (n_full, 3) int64 internal proxy vertices of the proxy
    face closest to each full internal vertex and ``weights`` (n_full, 3) their barycentric weights (summing to 1).
    """

    full: Mesh
    mesh: Mesh
    corners: np.ndarray
    weights: np.ndarray

    @property
    def simplified(self) -> bool:
        return self.mesh is not self.full

    def interpolate(self, values: np.ndarray) -> np.ndarray:
        """Per-proxy-vertex values (n_proxy, d) at the full vertices (n_full, d), barycentrically."""
        return np.einsum("ij,ijk->ik", self.weights, values[self.corners])

    def heaviest_corner(self) -> np.ndarray:
        """(n_full,) the proxy vertex of largest weight for each full vertex."""
        return self.corners[np.arange(len(self.corners)), np.argmax(self.weights, axis=1)]

    def positions_in_full(self) -> np.ndarray:
        """(n_proxy, 3) the proxy's internal vertices in the full mesh's internal coordinates (the full mesh's own
        internal vertices when it is its own proxy: its user coordinates are the user's, not internal ones)."""
        if not self.simplified:
            return self.full.vertices
        return self.mesh.input_vertices[self.mesh.input_ids]


@dataclass
class ProxyMaps:
    """What ``match_proxies`` returns: internal point maps of the two proxies (``p2p_ST`` (n_S,) target vertex of
    each source vertex, ``p2p_TS`` (n_T,)), and ``result``, anything the caller wants back (the pipeline's
    :class:`~matcher.pipeline.result.Correspondence` of the proxies)."""

    p2p_ST: np.ndarray
    p2p_TS: np.ndarray
    result: object = None


@dataclass
class CarriedMaps:
    """The maps of the full meshes, internal numbering: ``p2p_ST`` (n_S_full,), ``p2p_TS`` (n_T_full,); the proxies;
    what ``match_proxies`` returned; ``timings`` (seconds: 'proxy' simplification and ties, 'proxy match', 'carry')."""

    p2p_ST: np.ndarray
    p2p_TS: np.ndarray
    source_proxy: Proxy
    target_proxy: Proxy
    proxy_maps: ProxyMaps
    timings: dict[str, float] = field(default_factory=dict)


# fast-simplification keeps the mesh it simplifies in global C++ state between the calls of one simplify() (load,
# simplify, return), so two threads simplifying at once (two matches in one process: a Dask worker running pairs in
# several threads, the viewer) corrupt each other's proxies; seen with two 200k meshes in two threads
_SIMPLIFY_LOCK = threading.Lock()


def make_proxy(mesh: Mesh, vertices: int = PROXY_VERTICES) -> Proxy:
    """The proxy of ``mesh``: ``mesh`` itself when it has at most ``vertices`` vertices, else its quadric
    simplification to about that many vertices. Raises ``MeshError`` when the simplified copy is not a usable mesh."""
    n = mesh.n_vertices
    if n <= vertices:
        identity = np.arange(n, dtype=np.int64)
        return Proxy(mesh, mesh, np.stack([identity] * 3, axis=1), np.tile([1.0, 0.0, 0.0], (n, 1)))
    import fast_simplification

    points, faces = mesh.vertices, mesh.faces
    # a careful pass first; where it stops well short of the target (smooth parts), more passes, the last one a
    # default (aggressive) one. Single-precision coordinates: with double ones fast-simplification 0.2.0 left 400
    # degenerate faces and 76 non-manifold vertices in the proxy of a FAUST_r shape subdivided twice (none in single).
    for aggressiveness in (DECIMATION_AGGRESSIVENESS, DECIMATION_AGGRESSIVENESS, 7.0):
        if len(points) <= _COUNT_SLACK * vertices:
            break
        with _SIMPLIFY_LOCK:
            points, faces = fast_simplification.simplify(
                np.ascontiguousarray(points, dtype=np.float32), np.ascontiguousarray(faces, dtype=np.int32),
                target_count=min(2 * vertices, len(faces) - 1), agg=aggressiveness)
    try:
        proxy = mesh_from_arrays(np.asarray(points, dtype=np.float64), np.asarray(faces, dtype=np.int64),
                                 name=f"{mesh.name} (proxy)")
    except MeshError as err:
        raise MeshError(f"{mesh.name}: its simplified copy for matching cannot be used ({err})") from None
    proxy_points = proxy.input_vertices[proxy.input_ids]
    face, weights = closest_points_on_surface(proxy_points, proxy.faces, mesh.vertices)
    return Proxy(mesh, proxy, proxy.faces[face], weights)


def closest_points_on_surface(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, *, faces_tried: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """The closest point of the surface (``vertices`` (n, 3), ``faces`` (m, 3)) to each of ``points`` (p, 3),
    among the ``faces_tried`` faces whose centroids are nearest: face (p,) int64 and barycentric weights (p, 3)."""
    tried = min(faces_tried, len(faces))
    _, candidates = cKDTree(vertices[faces].mean(axis=1)).query(points, k=tried, workers=-1)  # all cores
    candidates = candidates.reshape(len(points), tried)
    best_face = np.empty(len(points), dtype=np.int64)
    best_weights = np.empty((len(points), 3))
    for start in range(0, len(points), _CHUNK):
        rows = slice(start, start + _CHUNK)
        corners = vertices[faces[candidates[rows]]]  # (c, tried, 3 corners, 3)
        weights = _closest_on_triangles(points[rows, None, :], corners[..., 0, :], corners[..., 1, :],
                                        corners[..., 2, :])
        closest = np.einsum("ctk,ctkd->ctd", weights, corners)
        nearest = np.argmin(((closest - points[rows, None, :]) ** 2).sum(axis=2), axis=1)
        picked = np.arange(len(nearest))
        best_face[rows] = candidates[rows][picked, nearest]
        best_weights[rows] = weights[picked, nearest]
    return best_face, best_weights


def _closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Barycentric weights (..., 3) of the closest point of triangle (a, b, c) to p (arrays broadcast to (..., 3)),
    by the Voronoi regions of its corners and edges (Ericson, Real-Time Collision Detection, 5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a
    bp, cp = p - b, p - c

    def dot(u, v):
        return np.einsum("...i,...i->...", u, v)

    d1, d2 = dot(ab, ap), dot(ac, ap)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        total = va + vb + vc
        inside = np.stack([va, vb, vc], axis=-1) / total[..., None]
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    zeros = np.zeros_like(d1)
    weights = inside
    regions = [  # later entries win: corners, then edges, over the interior
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), np.stack([1 - t_ab, t_ab, zeros], axis=-1)),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), np.stack([1 - t_ac, zeros, t_ac], axis=-1)),
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), np.stack([zeros, 1 - t_bc, t_bc], axis=-1)),
        ((d1 <= 0) & (d2 <= 0), np.stack([zeros + 1, zeros, zeros], axis=-1)),
        ((d3 >= 0) & (d4 <= d3), np.stack([zeros, zeros + 1, zeros], axis=-1)),
        ((d6 >= 0) & (d5 <= d6), np.stack([zeros, zeros, zeros + 1], axis=-1)),
    ]
    for where, value in regions:
        weights = np.where(where[..., None], value, weights)
    # a degenerate (zero-area) triangle whose point fell in no region: its first corner
    return np.where(np.isfinite(weights).all(axis=-1, keepdims=True), weights, np.array([1.0, 0.0, 0.0]))


def match_through_proxy(
    source_mesh: Mesh,
    target_mesh: Mesh,
    match_proxies: Callable[[Mesh, Mesh], ProxyMaps],
    *,
    proxy_vertices: int = PROXY_VERTICES,
    proxies: tuple[Proxy, Proxy] | None = None,
) -> CarriedMaps:
    """Match two meshes through their proxies (see the module docstring).

    ``match_proxies(proxy_source, proxy_target)`` matches the proxies (:class:`Mesh` objects, the meshes themselves
    where they have at most ``proxy_vertices`` vertices) and returns a :class:`ProxyMaps` in their internal
    numbering. ``proxies``: the two proxies when already made (by :func:`make_proxy`).
    """
    started = time.perf_counter()
    if proxies is None:
        proxies = make_proxy(source_mesh, proxy_vertices), make_proxy(target_mesh, proxy_vertices)
    source_proxy, target_proxy = proxies
    timings = {"proxy": time.perf_counter() - started}

    started = time.perf_counter()
    maps = match_proxies(source_proxy.mesh, target_proxy.mesh)
    p2p_ST, p2p_TS = (np.asarray(m, dtype=np.int64) for m in (maps.p2p_ST, maps.p2p_TS))
    if p2p_ST.shape != (source_proxy.mesh.n_vertices,) or p2p_TS.shape != (target_proxy.mesh.n_vertices,):
        raise ValueError(f"match_proxies returned maps of shapes {p2p_ST.shape} and {p2p_TS.shape} for proxies of "
                         f"{source_proxy.mesh.n_vertices} and {target_proxy.mesh.n_vertices} vertices")
    timings["proxy match"] = time.perf_counter() - started

    started = time.perf_counter()
    full_ST = _carry(source_proxy, target_proxy, p2p_ST)
    full_TS = _carry(target_proxy, source_proxy, p2p_TS)
    timings["carry"] = time.perf_counter() - started
    return CarriedMaps(full_ST, full_TS, source_proxy, target_proxy, maps, timings)


def _carry(from_proxy: Proxy, to_proxy: Proxy, proxy_map: np.ndarray) -> np.ndarray:
    """(n_from_full,) full ``to`` vertex for each full ``from`` vertex: the images of its proxy corners under the
    proxies' map, averaged with its barycentric weights (the image of the heaviest corner where the three lie apart,
    across a seam of the map), then the nearest full ``to`` vertex to that point."""
    images = proxy_map[from_proxy.corners]  # (n_from, 3) ``to`` proxy vertices
    positions = to_proxy.positions_in_full()[images]  # (n_from, 3 corners, 3) in the ``to`` mesh's frame
    landing = np.einsum("ij,ijk->ik", from_proxy.weights, positions)
    spread = np.linalg.norm(positions - landing[:, None, :], axis=2).max(axis=1)
    apart = np.flatnonzero(spread > SEAM_EDGES * _mean_edge(to_proxy.positions_in_full(), to_proxy.mesh.faces))
    landing[apart] = positions[apart, np.argmax(from_proxy.weights[apart], axis=1)]
    return cKDTree(to_proxy.full.vertices).query(landing, workers=-1)[1].astype(np.int64)


def _mean_edge(vertices: np.ndarray, faces: np.ndarray) -> float:
    corners = vertices[faces]
    return float(np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).mean())


def proxy_maps_of(result, source: Mesh, target: Mesh) -> ProxyMaps:
    """The :class:`ProxyMaps` of a :class:`~matcher.pipeline.result.Correspondence` between the proxies ``source``
    and ``target`` (its maps, in the proxies' user numbering, brought to their internal one)."""
    return ProxyMaps(p2p_ST=target.to_internal[result.source_to_target[source.input_ids]],
                     p2p_TS=source.to_internal[result.target_to_source[target.input_ids]], result=result)


PROXY_NOTE = "matched through simplified copies (proxies)"


def correspondence_through_proxy(source_mesh: Mesh, target_mesh: Mesh, match_pipeline, ctx, *,
                                 proxy_vertices: int = PROXY_VERTICES, landmarks: np.ndarray | None = None):
    """:func:`matcher.match` for meshes above ``Tuning.proxy_above``: the :class:`Correspondence` of the full meshes,
    maps carried from the proxies'. ``match_pipeline(proxy_source, proxy_target, inner_ctx, proxy_landmarks)`` runs
    the pipeline on the proxies, with a :class:`~matcher.pipeline.context.RunContext` whose progress is scaled into
    this one's and the landmark pairs (checked, user ids (L, 2), or None) moved to the proxies' vertices nearest them.
    ``C``, ``Q``, ``inconsistency``, ``orientation``, ``trace`` and ``confidence`` are the proxies' (a note says so)."""
    from matcher.pipeline.context import RunContext
    from matcher.pipeline.result import to_user_numbering

    inner = RunContext(lambda stage, fraction: ctx.report(stage, 0.05 + 0.85 * fraction), ctx.should_stop,
                       ctx.timings, ctx.notes, ctx.trace)
    ctx.stage("simplifying the meshes (proxies)", 0.01)

    def match_proxies(proxy_source: Mesh, proxy_target: Mesh) -> ProxyMaps:
        moved = None
        if landmarks is not None and len(landmarks):
            moved = np.stack([_on_proxy(source_proxy, landmarks[:, 0]), _on_proxy(target_proxy, landmarks[:, 1])],
                             axis=1)
        result = match_pipeline(proxy_source, proxy_target, inner, moved)
        return proxy_maps_of(result, proxy_source, proxy_target)

    started = time.perf_counter()
    source_proxy = make_proxy(source_mesh, proxy_vertices)
    target_proxy = make_proxy(target_mesh, proxy_vertices)
    simplifying = time.perf_counter() - started
    loading = ctx.timings.get("load", 0.0)  # the inner match times its own (near zero) loading stage
    carried = match_through_proxy(source_mesh, target_mesh, match_proxies, proxy_vertices=proxy_vertices,
                                  proxies=(source_proxy, target_proxy))
    ctx.timings["load"] = loading + ctx.timings.get("load", 0.0)
    ctx.stage("carrying the maps to the full meshes", 0.95)
    proxy_result = carried.proxy_maps.result
    proxies = [proxy.mesh for proxy in (carried.source_proxy, carried.target_proxy) if proxy.simplified]
    repairs = {f"{proxy.name}: {warning}" for proxy in proxies for warning in proxy.warnings}
    notes = [note for note in ctx.notes if note not in repairs]
    notes.append(
        f"{PROXY_NOTE} of {carried.source_proxy.mesh.n_vertices} and {carried.target_proxy.mesh.n_vertices} vertices "
        f"(meshes of {source_mesh.n_vertices} and {target_mesh.n_vertices}); C, Q, the round-trip inconsistency, the "
        "orientation agreement and the confidence verdict are the proxies'"
    )
    ctx.notes[:] = notes
    timings = ctx.timings
    timings.update(carried.timings, proxy=simplifying)
    timings["total"] = sum(value for name, value in timings.items() if name not in ("total", "proxy match"))
    ctx.report("done", 1.0)
    return dataclasses.replace(
        proxy_result, source=source_mesh, target=target_mesh,
        source_to_target=to_user_numbering(carried.p2p_ST, source_mesh, target_mesh),
        target_to_source=to_user_numbering(carried.p2p_TS, target_mesh, source_mesh),
        c_only_source_to_target=None, timings=timings, warnings=ctx.notes,
        landmarks=np.zeros((0, 2), dtype=np.int64) if landmarks is None else np.asarray(landmarks, dtype=np.int64),
    )


def _on_proxy(proxy: Proxy, user_vertices: np.ndarray) -> np.ndarray:
    """The proxy's user vertex standing for each of the full mesh's user vertices (its heaviest corner)."""
    return proxy.mesh.input_ids[proxy.heaviest_corner()[proxy.full.to_internal[user_vertices]]]
