"""The training augmentation's non-isometric deformation (matcher.geometry.deform)."""
import numpy as np
import pytest

from matcher.geometry.deform import regional_scaling
from matcher.geometry.mesh import load_mesh
from tests.meshfiles import write_off


def _sphere(subdivisions: int = 3):
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(sphere.vertices), np.asarray(sphere.faces)


def _face_normals(vertices, faces):
    return np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])


def test_regional_scaling_is_smooth_non_isometric_and_keeps_the_mesh_valid():
    vertices, faces = _sphere()
    for seed in range(5):
        moved = regional_scaling(vertices, np.random.default_rng(seed), faces)
        assert moved.shape == vertices.shape and np.isfinite(moved).all()
        before, after = _face_normals(vertices, faces), _face_normals(moved, faces)
        assert (np.einsum("ij,ij->i", before, after) > 0).all()            # no triangle turned over
        ratio = np.linalg.norm(after, axis=1) / np.linalg.norm(before, axis=1)
        ratio /= np.median(ratio)
        low, high = np.percentile(ratio, [5, 95])
        assert high / low > 1.4                                             # areas change by place: not an isometry
        edges = np.linalg.norm(moved[faces[:, 0]] - moved[faces[:, 1]], axis=1)
        assert edges.max() < 3 * np.linalg.norm(vertices[faces[:, 0]] - vertices[faces[:, 1]], axis=1).max()
    # without the faces nothing is damped: on this small sphere some draws would turn triangles over
    undamped = [regional_scaling(vertices, np.random.default_rng(seed)) for seed in range(20)]
    assert any((np.einsum("ij,ij->i", _face_normals(vertices, faces), _face_normals(moved, faces)) <= 0).any()
               for moved in undamped)
    first = regional_scaling(vertices, np.random.default_rng(0))
    assert np.array_equal(first, regional_scaling(vertices, np.random.default_rng(0)))
    assert not np.allclose(first, regional_scaling(vertices, np.random.default_rng(1)))


def test_a_deformed_mesh_loads_as_a_valid_mesh(tmp_path):
    vertices, faces = _sphere(2)
    path = tmp_path / "deformed.off"
    write_off(path, regional_scaling(vertices, np.random.default_rng(3)), faces)
    mesh = load_mesh(path)
    assert mesh.n_vertices == len(vertices) and not mesh.warnings


def test_regional_scaling_refuses_bad_vertices():
    with pytest.raises(ValueError, match="vertices must be"):
        regional_scaling(np.zeros((10, 2)), np.random.default_rng(0))
