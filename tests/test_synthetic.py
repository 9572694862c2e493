"""Tests of the procedural creature (matcher.benchmark.synthetic) and of the shipped samples made from it."""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from matcher.benchmark.synthetic import (
    SyntheticPair,
    creature_field,
    make_creature_mesh,
    make_creature_pair,
    mirror_correspondence,
)

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "resources" / "samples"
MIRROR = np.array([-1.0, 1.0, 1.0])


@pytest.fixture(scope="module")
def timed_small_pair() -> tuple[SyntheticPair, float]:
    start = time.process_time()
    pair = make_creature_pair(n_vertices_a=1500, n_vertices_b=1800, seed=1)
    return pair, time.process_time() - start


@pytest.fixture(scope="module")
def small_pair(timed_small_pair) -> SyntheticPair:
    return timed_small_pair[0]


def mean_edge_length(vertices: np.ndarray, faces: np.ndarray) -> float:
    return float(trimesh.Trimesh(vertices, faces, process=False).edges_unique_length.mean())


def vertex_links_are_single_cycles(n_vertices: int, faces: np.ndarray) -> bool:
    """Whether around every vertex the opposite edges of its faces form one closed cycle."""
    following: list[dict[int, int]] = [{} for _ in range(n_vertices)]
    for a, b, c in faces.tolist():
        for v, p, q in ((a, b, c), (b, c, a), (c, a, b)):
            if p in following[v]:
                return False
            following[v][p] = q
    for link in following:
        if not link:
            return False
        start = next(iter(link))
        current, steps = link[start], 1
        while current != start and steps <= len(link):
            current = link.get(current, start)
            steps += 1
        if steps != len(link):
            return False
    return True


def test_small_pair_has_the_requested_sizes(timed_small_pair):
    pair, cpu_seconds = timed_small_pair
    print(f"small pair generated in {cpu_seconds:.2f} s of CPU time")  # speed is for benchmarks, not asserted
    assert pair.vertices_a.shape == (1500, 3) and pair.vertices_b.shape == (1800, 3)
    assert pair.vertices_b_rest.shape == (1800, 3)
    assert pair.faces_a.dtype == np.int64 and pair.faces_b.dtype == np.int64
    assert pair.gt_ab.shape == (1500,) and pair.gt_ab.dtype == np.int64
    assert pair.gt_ab_mirror.shape == (1500,) and pair.gt_ab_mirror.dtype == np.int64
    assert pair.gt_ab.min() >= 0 and pair.gt_ab.max() < 1800
    assert pair.gt_ab_mirror.min() >= 0 and pair.gt_ab_mirror.max() < 1800


@pytest.mark.parametrize("which", ["a", "b_rest", "b"])
def test_meshes_are_clean(small_pair, which):
    vertices = {"a": small_pair.vertices_a, "b_rest": small_pair.vertices_b_rest, "b": small_pair.vertices_b}[which]
    faces = small_pair.faces_a if which == "a" else small_pair.faces_b
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert mesh.volume > 0  # outward normals
    assert mesh.euler_number == 2
    assert len(mesh.split(only_watertight=False)) == 1
    assert len(np.unique(faces)) == len(vertices)
    assert vertex_links_are_single_cycles(len(vertices), faces)
    assert np.degrees(mesh.face_angles.min()) > 10.0
    assert mesh.area_faces.min() > 0.05 * mesh.area_faces.mean()


def test_rest_vertices_lie_on_the_symmetric_surface(small_pair):
    edge = mean_edge_length(small_pair.vertices_a, small_pair.faces_a)
    assert np.abs(creature_field(small_pair.vertices_a)).max() < 1e-3 * edge
    assert np.abs(creature_field(small_pair.vertices_b_rest)).max() < 1e-3 * edge
    points = np.random.default_rng(0).uniform([-0.6, 0.0, -1.8], [0.6, 2.0, 1.5], size=(2000, 3))
    np.testing.assert_array_equal(creature_field(points), creature_field(points * MIRROR))


def test_ground_truth_pairs_are_close_in_the_rest_pose(small_pair):
    edge = mean_edge_length(small_pair.vertices_b_rest, small_pair.faces_b)
    distance = np.linalg.norm(small_pair.vertices_a - small_pair.vertices_b_rest[small_pair.gt_ab], axis=1)
    assert distance.mean() < 0.5 * edge
    assert distance.max() < 1.5 * edge
    # The map covers B: almost every vertex of B is the partner of some vertex of A or next to one.
    assert len(np.unique(small_pair.gt_ab)) > 0.6 * len(small_pair.vertices_a)


def test_mirror_ground_truth_is_the_reflected_map(small_pair):
    edge = mean_edge_length(small_pair.vertices_b_rest, small_pair.faces_b)
    mirrored = small_pair.vertices_a * MIRROR
    distance = np.linalg.norm(mirrored - small_pair.vertices_b_rest[small_pair.gt_ab_mirror], axis=1)
    assert distance.mean() < 0.5 * edge
    assert np.mean(small_pair.gt_ab_mirror != small_pair.gt_ab) > 0.8
    # Left and right swap: vertices well off the mid-plane land on the other side of B.
    off_middle = np.abs(small_pair.vertices_a[:, 0]) > 0.1
    sides = np.sign(small_pair.vertices_b_rest[small_pair.gt_ab_mirror[off_middle], 0])
    assert np.all(sides == -np.sign(small_pair.vertices_a[off_middle, 0]))


def test_pose_differs_and_is_nearly_isometric(small_pair):
    displacement = np.linalg.norm(small_pair.vertices_b - small_pair.vertices_b_rest, axis=1)
    assert displacement.max() > 0.2
    edges = trimesh.Trimesh(small_pair.vertices_b_rest, small_pair.faces_b, process=False).edges_unique
    rest = np.linalg.norm(np.diff(small_pair.vertices_b_rest[edges], axis=1)[:, 0], axis=1)
    posed = np.linalg.norm(np.diff(small_pair.vertices_b[edges], axis=1)[:, 0], axis=1)
    ratio = posed / rest
    assert 0.5 < ratio.min() and ratio.max() < 2.0
    assert np.mean((ratio > 0.75) & (ratio < 1.33)) > 0.98
    # The posed B is not left-right symmetric any more.
    _, mirror_distance = cKDTree(small_pair.vertices_b).query(small_pair.vertices_b * MIRROR)
    assert mirror_distance.max() > 0.2


def test_meshings_are_independent(small_pair):
    _, distance = cKDTree(small_pair.vertices_b_rest).query(small_pair.vertices_a)
    assert np.mean(distance < 1e-6) < 0.05


def test_mirror_correspondence_is_nearly_an_involution(small_pair):
    mirror = mirror_correspondence(small_pair.vertices_a)
    assert mirror.shape == (1500,) and mirror.dtype == np.int64
    assert np.mean(mirror[mirror] == np.arange(1500)) > 0.7
    edge = mean_edge_length(small_pair.vertices_a, small_pair.faces_a)
    assert np.linalg.norm(small_pair.vertices_a[mirror] - small_pair.vertices_a * MIRROR, axis=1).mean() < 0.5 * edge


def test_meshing_is_deterministic_and_seeded():
    vertices, faces = make_creature_mesh(600, seed=3)
    again_vertices, again_faces = make_creature_mesh(600, seed=3)
    np.testing.assert_array_equal(vertices, again_vertices)
    np.testing.assert_array_equal(faces, again_faces)
    other_vertices, _ = make_creature_mesh(600, seed=4)
    assert other_vertices.shape == (600, 3)
    assert not np.allclose(vertices, other_vertices)


def test_too_few_vertices_is_a_clear_error():
    with pytest.raises(ValueError, match="at least 500"):
        make_creature_mesh(100)


def load_sample_script():
    spec = importlib.util.spec_from_file_location("make_samples", ROOT / "scripts" / "make_samples.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sample_script_is_deterministic(tmp_path):
    script = load_sample_script()
    first = script.write_samples(tmp_path / "first", n_vertices_a=600, n_vertices_b=700, seed=2)
    second = script.write_samples(tmp_path / "second", n_vertices_a=600, n_vertices_b=700, seed=2)
    assert [p.name for p in first] == [p.name for p in second]
    for a, b in zip(first, second):
        assert a.read_bytes() == b.read_bytes(), a.name
    mesh = trimesh.load(first[0], process=False)
    assert len(mesh.vertices) == 600
    vts = np.loadtxt(tmp_path / "first" / "creature_b.vts", dtype=np.int64)
    assert vts.shape == (600,) and vts.min() >= 1 and vts.max() <= 700


def test_shipped_samples_follow_the_dataset_convention():
    if not (SAMPLES / "creature_a.off").exists():
        pytest.skip("resources/samples not generated")
    mesh_a = trimesh.load(SAMPLES / "creature_a.off", process=False)
    mesh_b = trimesh.load(SAMPLES / "creature_b.off", process=False)
    for mesh in (mesh_a, mesh_b):
        assert 4500 <= len(mesh.vertices) <= 5500
        assert mesh.is_watertight and mesh.is_winding_consistent
    n_a, n_b = len(mesh_a.vertices), len(mesh_b.vertices)
    vts = {name: np.loadtxt(SAMPLES / name, dtype=np.int64) for name in
           ("creature_a.vts", "creature_b.vts", "creature_a.sym.vts", "creature_b.sym.vts")}
    np.testing.assert_array_equal(vts["creature_a.vts"], np.arange(1, n_a + 1))
    for name, n in (("creature_b.vts", n_b), ("creature_a.sym.vts", n_a), ("creature_b.sym.vts", n_b)):
        assert vts[name].shape == (n_a,) and vts[name].min() >= 1 and vts[name].max() <= n, name
    # Mesh A is the rest pose: on the surface (to the files' 6 decimals) and mirrored by its .sym.vts.
    edge = float(mesh_a.edges_unique_length.mean())
    assert np.abs(creature_field(mesh_a.vertices)).max() < 1e-4
    mirror = vts["creature_a.sym.vts"] - 1
    assert np.linalg.norm(mesh_a.vertices[mirror] - mesh_a.vertices * MIRROR, axis=1).mean() < 0.5 * edge
    assert (SAMPLES / "README.md").exists()
