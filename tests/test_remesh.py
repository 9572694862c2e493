"""Unevenly sampled remeshing (matcher.remesh) and its use as a training augmentation."""
from __future__ import annotations

import numpy as np
import pytest

from matcher.remesh import _subdivide_faces, density_varied_remesh

trimesh = pytest.importorskip("trimesh")


def _edge_use_counts(faces: np.ndarray) -> np.ndarray:
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.unique(edges, axis=0, return_counts=True)[1]


def test_partial_subdivision_has_no_t_junctions_and_keeps_area_and_orientation():
    sphere = trimesh.creation.icosphere(subdivisions=1)
    vertices, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    refine = vertices[faces].mean(axis=1)[:, 0] > 0.2          # about a third of the faces
    new_vertices, new_faces = _subdivide_faces(vertices, faces, refine)
    result = trimesh.Trimesh(new_vertices, new_faces, process=False)
    assert (_edge_use_counts(new_faces) == 2).all()              # closed, every edge shared by exactly two faces
    assert result.is_winding_consistent and result.volume > 0
    assert np.isclose(result.area, sphere.area)                   # midpoints lie on the flat triangles
    assert np.allclose(new_vertices[: len(vertices)], vertices)   # old vertices first, unchanged
    # a refined face becomes 4 triangles; its unrefined neighbours 2 or 3; the others stay
    assert len(new_faces) > len(faces) + 3 * refine.sum()


def test_one_refined_triangle_becomes_four_similar_triangles():
    vertices = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    new_vertices, new_faces = _subdivide_faces(vertices, np.array([[0, 1, 2]]), np.array([True]))
    assert new_vertices.shape == (6, 3) and new_faces.shape == (4, 3)
    normals = np.cross(new_vertices[new_faces[:, 1]] - new_vertices[new_faces[:, 0]],
                       new_vertices[new_faces[:, 2]] - new_vertices[new_faces[:, 0]])
    np.testing.assert_allclose(normals, [[0, 0, 0.25]] * 4)       # same orientation, a quarter of the area each


def test_density_varied_remesh_samples_one_region_coarser():
    pytest.importorskip("gpytoolbox")
    sphere = trimesh.creation.icosphere(subdivisions=4)          # 2562 vertices, radius 1
    vertices, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    new_vertices, new_faces = density_varied_remesh(vertices, faces, np.random.default_rng(3), target_vertices=2000,
                                                    coarse_fraction=(0.3, 0.3))
    result = trimesh.Trimesh(new_vertices, new_faces, process=False)
    assert 1500 < len(new_vertices) < 2500
    assert (_edge_use_counts(new_faces) == 2).all() and result.is_winding_consistent and result.volume > 0
    np.testing.assert_allclose(np.linalg.norm(new_vertices, axis=1), 1.0, atol=0.01)   # on the input surface
    areas = result.area_faces
    assert np.percentile(areas, 95) / np.percentile(areas, 5) > 3.0   # two densities, about 4x apart
    again, _ = density_varied_remesh(vertices, faces, np.random.default_rng(3), target_vertices=2000,
                                     coarse_fraction=(0.3, 0.3))
    np.testing.assert_array_equal(again, new_vertices)                 # deterministic in the generator
