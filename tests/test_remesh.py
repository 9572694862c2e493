"""Remeshing with a coarser region (matcher.geometry.remesh), the training augmentation's meshes."""
from __future__ import annotations

import numpy as np
import pytest

from matcher.geometry.remesh import density_varied_remesh

trimesh = pytest.importorskip("trimesh")
pytest.importorskip("gpytoolbox")


def _edge_use_counts(faces: np.ndarray) -> np.ndarray:
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.unique(edges, axis=0, return_counts=True)[1]


def test_one_region_is_remeshed_coarser_and_the_rest_kept():
    sphere = trimesh.creation.icosphere(subdivisions=4)          # 2562 vertices, radius 1, even sampling
    vertices, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    new_vertices, new_faces = density_varied_remesh(vertices, faces, np.random.default_rng(3),
                                                    coarse_fraction=(0.4, 0.4), coarse_edge_factor=(2.0, 2.0))
    result = trimesh.Trimesh(new_vertices, new_faces, process=False)
    assert (_edge_use_counts(new_faces) == 2).all() and result.is_winding_consistent and result.volume > 0
    assert result.euler_number == 2
    np.testing.assert_allclose(np.linalg.norm(new_vertices, axis=1), 1.0, atol=0.01)   # on the input surface
    # 60 % of the vertices are kept where they were; the other 40 % of the surface gets ~1/4 as many
    kept = (np.linalg.norm(new_vertices[:, None, :] - vertices[None, :, :], axis=2) < 1e-9).any(axis=1)
    assert 0.55 * len(vertices) < kept.sum() <= 0.62 * len(vertices)
    assert 0.6 * len(vertices) < len(new_vertices) < 0.8 * len(vertices)
    areas = result.area_faces
    assert 2.5 < np.percentile(areas, 90) / np.percentile(areas, 10) < 8     # two sampling densities
    again, _ = density_varied_remesh(vertices, faces, np.random.default_rng(3),
                                     coarse_fraction=(0.4, 0.4), coarse_edge_factor=(2.0, 2.0))
    np.testing.assert_array_equal(again, new_vertices)                         # deterministic in the generator
    other, _ = density_varied_remesh(vertices, faces, np.random.default_rng(4))
    assert len(other) != len(new_vertices)                                     # another region, another factor


def test_full_style_samples_the_fine_part_evenly_too():
    sphere = trimesh.creation.uv_sphere(radius=1.0, count=[48, 48])  # triangles ~5x smaller at the poles
    vertices, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    input_areas = sphere.area_faces / np.median(sphere.area_faces)
    assert np.percentile(input_areas, 5) < 0.2
    new_vertices, new_faces = density_varied_remesh(vertices, faces, np.random.default_rng(3),
                                                    coarse_fraction=(0.4, 0.4), coarse_edge_factor=(2.0, 2.0),
                                                    fine_edge_factor=(0.8, 0.8))
    result = trimesh.Trimesh(new_vertices, new_faces, process=False)
    assert (_edge_use_counts(new_faces) == 2).all() and result.is_winding_consistent and result.volume > 0
    assert result.euler_number == 2
    np.testing.assert_allclose(np.linalg.norm(new_vertices, axis=1), 1.0, atol=0.01)   # on the input surface
    areas = result.area_faces / np.median(result.area_faces)
    assert np.percentile(areas, 5) > 0.6                  # the fine part is even: no pole triangles left
    assert 4.0 < np.percentile(areas, 95) < 10.0           # the coarse part: edges ~2.5x, areas ~6x the fine ones
    partial, _ = density_varied_remesh(vertices, faces, np.random.default_rng(3),
                                       coarse_fraction=(0.4, 0.4), coarse_edge_factor=(2.0, 2.0))
    assert len(partial) != len(new_vertices)
