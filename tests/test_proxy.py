"""Tests of matcher.pipeline.proxy: closest points on a surface, proxies (simplified copies tied to the full mesh),
maps carried from proxies to full meshes, and matcher.match through proxies above Tuning.proxy_above."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from matcher.geometry.mesh import mesh_from_arrays
from matcher.pipeline import TUNING, match
from matcher.pipeline.proxy import (
    PROXY_NOTE,
    ProxyMaps,
    _closest_on_triangles,
    closest_points_on_surface,
    make_proxy,
    match_through_proxy,
)


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path / "cache"))


def bumpy_sphere(subdivisions: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """An icosphere (2562 vertices for 4) pushed out by a few bumps, so that no two regions look alike."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    vertices = np.asarray(sphere.vertices, dtype=np.float64)
    bumps = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [-0.6, -0.6, 0.5]])
    heights = np.array([0.5, 0.3, 0.2, 0.4])
    lift = (heights * np.exp(-((vertices[:, None, :] - bumps) ** 2).sum(axis=2) / 0.15)).sum(axis=1)
    return vertices * (1 + lift)[:, None] * [1.3, 1.0, 0.8], np.asarray(sphere.faces, dtype=np.int64)


def test_closest_point_on_triangles_matches_trimesh():
    rng = np.random.default_rng(0)
    triangles = rng.normal(size=(5000, 3, 3))
    points = 2 * rng.normal(size=(5000, 3))
    weights = _closest_on_triangles(points, triangles[:, 0], triangles[:, 1], triangles[:, 2])
    assert np.all(weights >= -1e-12) and np.allclose(weights.sum(axis=1), 1.0)
    closest = np.einsum("pk,pkd->pd", weights, triangles)
    np.testing.assert_allclose(closest, trimesh.triangles.closest_point(triangles, points), atol=1e-9)


def test_closest_points_on_surface_finds_the_closest_face():
    vertices, faces = bumpy_sphere(2)
    points = np.random.default_rng(1).normal(size=(400, 3))
    face, weights = closest_points_on_surface(vertices, faces, points)
    found = np.linalg.norm(np.einsum("pk,pkd->pd", weights, vertices[faces[face]]) - points, axis=1)
    every = _closest_on_triangles(points[:, None], *(vertices[faces][None, :, k] for k in range(3)))
    best = np.linalg.norm(np.einsum("pfk,fkd->pfd", every, vertices[faces]) - points[:, None], axis=2).min(axis=1)
    np.testing.assert_allclose(found, best, atol=1e-12)


def test_small_mesh_is_its_own_proxy():
    mesh = mesh_from_arrays(*bumpy_sphere(2), name="small")
    proxy = make_proxy(mesh, 1000)
    assert proxy.mesh is mesh and not proxy.simplified
    values = np.random.default_rng(2).normal(size=(mesh.n_vertices, 4))
    np.testing.assert_array_equal(proxy.interpolate(values), values)


def test_proxy_is_simplified_and_tied_to_the_full_surface():
    mesh = mesh_from_arrays(*bumpy_sphere(4), name="full")
    proxy = make_proxy(mesh, 500)
    assert proxy.simplified and 450 <= proxy.mesh.n_vertices <= 550
    assert proxy.mesh.name == "full (proxy)"
    assert proxy.corners.shape == (mesh.n_vertices, 3) and proxy.corners.max() < proxy.mesh.n_vertices
    assert np.all(proxy.weights >= 0) and np.allclose(proxy.weights.sum(axis=1), 1.0)
    tied = proxy.interpolate(proxy.positions_in_full())
    edge = np.linalg.norm(np.diff(proxy.mesh.vertices[proxy.mesh.faces[:, :2]], axis=1), axis=2).mean()
    edge /= proxy.mesh.scale  # in the full mesh's internal units
    assert np.linalg.norm(tied - mesh.vertices, axis=1).max() < 0.5 * edge


def _same_surface_pair():
    """A full mesh and a renumbered copy of it (the truth: vertex i of the source is vertex order_inverse[i])."""
    vertices, faces = bumpy_sphere(4)
    order = np.random.default_rng(3).permutation(len(vertices))
    new_id = np.empty_like(order)
    new_id[order] = np.arange(len(order))
    source = mesh_from_arrays(vertices, faces, name="source")
    target = mesh_from_arrays(vertices[order], new_id[faces], name="target")
    return source, target, new_id


def _true_proxy_maps(proxy_source, proxy_target) -> ProxyMaps:
    """The proxies' map of the same surface: nearest vertex in 3D (both in their meshes' common frame)."""
    from scipy.spatial import cKDTree

    a = proxy_source.input_vertices[proxy_source.input_ids]
    b = proxy_target.input_vertices[proxy_target.input_ids]
    return ProxyMaps(cKDTree(b).query(a)[1], cKDTree(a).query(b)[1])


def test_proxies_made_in_several_threads_at_once_are_those_of_one_thread():
    # fast-simplification keeps its mesh in global state: without the lock, threads corrupt each other's proxies
    from concurrent.futures import ThreadPoolExecutor

    meshes = [mesh_from_arrays(*bumpy_sphere(subdivisions), name=f"sphere{subdivisions}") for subdivisions in (5, 6)]
    alone = [make_proxy(mesh, 800) for mesh in meshes]
    with ThreadPoolExecutor(4) as pool:
        together = list(pool.map(lambda mesh: make_proxy(mesh, 800), meshes * 3))
    for index, proxy in enumerate(together):
        expected = alone[index % 2]
        np.testing.assert_array_equal(proxy.mesh.vertices, expected.mesh.vertices)
        np.testing.assert_array_equal(proxy.corners, expected.corners)


def test_maps_onto_a_mesh_that_is_its_own_proxy_land_in_its_frame():
    # a large mesh against a small one whose file coordinates are far from the internal frame (centred, unit area):
    # the images must be looked up among the small mesh's internal vertices
    from scipy.spatial import cKDTree

    from matcher.pipeline.proxy import _carry

    vertices, faces = bumpy_sphere(4)
    moved = 7.0 * vertices + [30.0, -12.0, 5.0]
    small = mesh_from_arrays(moved, faces, name="small")
    fine = trimesh.Trimesh(moved, faces, process=False).subdivide()
    large = mesh_from_arrays(np.asarray(fine.vertices), np.asarray(fine.faces), name="large")
    small_proxy, large_proxy = make_proxy(small, 5000), make_proxy(large, 800)
    assert not small_proxy.simplified and large_proxy.simplified
    np.testing.assert_array_equal(small_proxy.positions_in_full(), small.vertices)
    # the proxies' map: each large-proxy vertex to the nearest small vertex (both frames agree: the same surface)
    proxy_map = cKDTree(small.vertices).query(large_proxy.positions_in_full())[1]
    carried = _carry(large_proxy, small_proxy, proxy_map)
    edge = np.linalg.norm(small.vertices[faces[:, 0]] - small.vertices[faces[:, 1]], axis=1).mean()
    assert np.median(np.linalg.norm(small.vertices[carried] - large.vertices, axis=1)) < edge


def test_carried_map_is_finer_than_the_proxies():
    source, target, truth = _same_surface_pair()
    seen = []

    def match_proxies(proxy_source, proxy_target):
        seen.append((proxy_source.n_vertices, proxy_target.n_vertices))
        return _true_proxy_maps(proxy_source, proxy_target)

    carried = match_through_proxy(source, target, match_proxies, proxy_vertices=400)
    assert len(seen) == 1 and all(350 <= n <= 450 for n in seen[0])
    assert carried.p2p_ST.shape == (source.n_vertices,) and carried.p2p_TS.shape == (target.n_vertices,)
    assert set(carried.timings) == {"proxy", "proxy match", "carry"}
    error_ST = np.linalg.norm(target.vertices[carried.p2p_ST] - source.vertices, axis=1)
    error_TS = np.linalg.norm(source.vertices[carried.p2p_TS] - target.vertices, axis=1)
    # Sending each full vertex to the full vertex nearest the image of its heaviest proxy corner is off by ~1/3 of a
    # proxy edge and exact for ~15 % of the vertices; the barycentric transfer makes nearly all exact.
    proxy_edge = np.sqrt(4.0 / (np.sqrt(3) * 400))  # unit area, 400 vertices, ~800 equilateral faces
    full_edge = np.sqrt(4.0 / (np.sqrt(3) * source.n_vertices))
    for error in (error_ST, error_TS):
        assert error.mean() < 0.05 * proxy_edge
        assert np.mean(error < full_edge) > 0.95
    assert np.mean(carried.p2p_ST == truth) > 0.9
    assert np.mean(carried.p2p_TS == np.argsort(truth)) > 0.9


def test_match_proxies_returning_wrong_sizes_is_refused():
    source, target, _ = _same_surface_pair()
    with pytest.raises(ValueError, match="match_proxies returned maps of shapes"):
        match_through_proxy(source, target, lambda s, t: ProxyMaps(np.zeros(3, int), np.zeros(3, int)),
                            proxy_vertices=400)


def test_match_above_the_threshold_goes_through_proxies():
    """matcher.match on meshes above Tuning.proxy_above: maps of the full meshes' sizes, in their numbering, close to
    the truth; below it the proxy path is not taken."""
    source, target, truth = _same_surface_pair()
    tuning = dataclasses.replace(TUNING, proxy_above=2000, proxy_vertices=600)
    stages = []
    result = match(source, target, features="descriptors", refine=False, tuning=tuning,
                   progress=lambda stage, fraction: stages.append((stage, fraction)))
    assert result.source_to_target.shape == (source.n_input_vertices,)
    assert result.target_to_source.shape == (target.n_input_vertices,)
    assert any(note.startswith(PROXY_NOTE) for note in result.warnings)
    assert not any("(proxy)" in note for note in result.warnings)  # the proxies' own repairs are not the user's
    assert "carrying the maps to the full meshes" in [stage for stage, _ in stages]
    fractions = [fraction for _, fraction in stages]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert result.timings["total"] > 0 and "carry" in result.timings
    landed = target.vertices[target.to_internal[result.source_to_target]]
    error = np.linalg.norm(landed - target.vertices[target.to_internal[truth]], axis=1)
    assert error.mean() < 0.5 * np.sqrt(4.0 / (np.sqrt(3) * 600))  # half a proxy edge
    plain = match(source, target, features="descriptors", refine=False,
                  tuning=dataclasses.replace(tuning, proxy_above=10**6))
    assert not any(note.startswith(PROXY_NOTE) for note in plain.warnings)


def test_landmarks_of_large_meshes_steer_the_proxies():
    source, target, truth = _same_surface_pair()
    tuning = dataclasses.replace(TUNING, proxy_above=2000, proxy_vertices=600)
    pairs = [(0, int(truth[0])), (700, int(truth[700])), (1900, int(truth[1900]))]
    result = match(source, target, features="descriptors", refine=False, tuning=tuning, landmarks=pairs)
    assert result.landmarks.tolist() == [list(pair) for pair in pairs]
    proxy_edge = np.sqrt(4.0 / (np.sqrt(3) * 600))
    for i, j in pairs:
        landed = target.vertices[target.to_internal[result.source_to_target[i]]]
        assert np.linalg.norm(landed - target.vertices[target.to_internal[j]]) < 2 * proxy_edge
