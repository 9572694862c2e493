"""Tests of matcher.geometry.operators: Laplacian, mass, eigenpairs, frames, gradients, connection Laplacian, disk cache."""
from __future__ import annotations

import multiprocessing
import zipfile

import numpy as np
import pytest
import scipy.linalg
import trimesh
from scipy.spatial import Delaunay

from matcher.geometry import operators
from matcher.geometry.operators import SpectralOperators, compute_operators, connection_laplacian, unique_edges
from matcher.io import cache

SPHERE_RADIUS = np.sqrt(1.0 / (4.0 * np.pi))  # the sphere of unit area


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    """Every test gets its own empty operator cache, never the user's."""
    folder = tmp_path / "cache"
    monkeypatch.setenv("CORRVIEW_CACHE", str(folder))
    return folder


def unit_area_sphere(subdivisions: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Icosphere scaled to unit total area: (2562, 3) vertices and (5120, 3) faces for subdivisions=4."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    vertices = np.array(sphere.vertices, dtype=np.float64) / np.sqrt(sphere.area)
    return vertices, np.array(sphere.faces, dtype=np.int64)


def jittered_blob(subdivisions: int = 2, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A small irregular closed surface (icosphere with random radial and tangential jitter, obtuse triangles
    included, so some cotangent weights are negative): (162, 3) vertices for subdivisions=2."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    rng = np.random.default_rng(seed)
    vertices = np.array(sphere.vertices) * rng.uniform(0.8, 1.2, size=(len(sphere.vertices), 1))
    vertices += 0.08 * rng.standard_normal(vertices.shape)
    return vertices, np.array(sphere.faces, dtype=np.int64)


def cache_entries(folder) -> list:
    return sorted((folder / f"v{cache.CACHE_VERSION}" / "operators").glob("*.npz"))


def assert_same_operators(first: SpectralOperators, second: SpectralOperators) -> None:
    for name in ("mass", "evals", "evecs", "frames", "conn_evals", "conn_evecs"):
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name), err_msg=name)
    for name in ("stiffness", "grad_x", "grad_y"):
        assert getattr(first, name).shape == getattr(second, name).shape, name
        assert (getattr(first, name) != getattr(second, name)).nnz == 0, name
    assert first.robust == second.robust


@pytest.fixture(scope="module")
def sphere():
    vertices, faces = unit_area_sphere(4)
    return vertices, faces, compute_operators(vertices, faces, k=30, k_conn=30, use_cache=False)


# ------------------------------------------------------------------------------------------------ spectra


def test_eigenvectors_are_mass_orthonormal_and_solve_the_eigenproblem(sphere):
    vertices, faces, ops = sphere
    gram = ops.evecs.T @ (ops.mass[:, None] * ops.evecs)
    np.testing.assert_allclose(gram, np.eye(ops.k), atol=1e-8)
    residual = ops.stiffness @ ops.evecs - ops.mass[:, None] * ops.evecs * ops.evals[None, :]
    assert np.abs(residual).max() < 1e-6 * max(1.0, ops.evals.max())
    assert np.all(np.diff(ops.evals) >= -1e-10)
    np.testing.assert_allclose(ops.mass.sum(), 1.0, rtol=1e-10)  # lumped areas sum to the (unit) area


def test_connection_eigenvectors_are_hermitian_mass_orthonormal(sphere):
    vertices, faces, ops = sphere
    assert np.iscomplexobj(ops.conn_evecs) and ops.conn_evecs.shape == (len(vertices), 30)
    gram = ops.conn_evecs.conj().T @ (ops.mass[:, None] * ops.conn_evecs)
    np.testing.assert_allclose(gram, np.eye(30), atol=1e-8)
    laplacian = connection_laplacian(vertices, unique_edges(faces), ops.frames, ops.stiffness)
    assert abs(laplacian - laplacian.conj().T).max() < 1e-12
    residual = laplacian @ ops.conn_evecs - ops.mass[:, None] * ops.conn_evecs * ops.conn_evals[None, :]
    assert np.abs(residual).max() < 1e-6 * ops.conn_evals.max()


def _check_clusters(evals: np.ndarray, expected: list[tuple[float, int]], rtol: float) -> None:
    """``evals`` ascending must come in groups: for each (value, multiplicity), that many values within rtol."""
    start = 0
    for value, multiplicity in expected:
        group = evals[start : start + multiplicity]
        np.testing.assert_allclose(group, value, rtol=rtol, err_msg=f"eigenvalue {value} x{multiplicity}")
        start += multiplicity


def test_sphere_laplacian_spectrum_matches_spherical_harmonics(sphere):
    """On a sphere of radius R the Laplace-Beltrami eigenvalues are l(l+1)/R^2 with multiplicity 2l+1."""
    ops = sphere[2]
    assert abs(ops.evals[0]) < 1e-8
    expected = [(n * (n + 1) / SPHERE_RADIUS**2, 2 * n + 1) for n in range(1, 5)]
    _check_clusters(ops.evals[1:], expected, rtol=0.02)


def test_sphere_connection_laplacian_spectrum(sphere):
    """The connection (Bochner) Laplacian on tangent fields of the round sphere has eigenvalues
    (l(l+1) - 1)/R^2, l >= 1; in complex notation (i = rotation by 90 degrees) the multiplicity is 2l+1."""
    ops = sphere[2]
    expected = [((n * (n + 1) - 1) / SPHERE_RADIUS**2, 2 * n + 1) for n in range(1, 4)]  # 3 + 5 + 7 = 15
    _check_clusters(ops.conn_evals, expected, rtol=0.02)


@pytest.mark.parametrize("max_dimension", [None, (0, 8)])
def test_block_lanczos_and_its_arpack_fallback_find_the_dense_spectrum(monkeypatch, max_dimension):
    """100 pairs (more than LANCZOS_MIN_PAIRS) go through the block Lanczos solver, which must find the exact
    smallest eigenpairs, repeated ones included; with too small a Krylov space (0 * wanted + 8 vectors) it gives
    up and ARPACK must find the same."""
    vertices, faces = unit_area_sphere(3)
    stiffness, mass = operators.laplacian_and_mass(vertices, faces)
    calls = []
    solver = operators._block_lanczos
    monkeypatch.setattr(operators, "_block_lanczos", lambda *args: calls.append(solver(*args)) or calls[-1])
    if max_dimension is not None:
        monkeypatch.setattr(operators, "LANCZOS_MAX_DIMENSION", max_dimension)
    evals, evecs = operators.generalized_eigenpairs(stiffness, mass, 100)
    assert len(calls) == 1 and (calls[0] is None) == (max_dimension is not None)
    dense = scipy.linalg.eigh(stiffness.toarray(), np.diag(mass), eigvals_only=True, subset_by_index=[0, 99])
    np.testing.assert_allclose(evals, dense, atol=1e-8 * dense[-1])
    np.testing.assert_allclose(evecs.T @ (mass[:, None] * evecs), np.eye(100), atol=1e-8)
    residual = stiffness @ evecs - mass[:, None] * evecs * evals[None, :]
    assert np.abs(residual).max() < 1e-6 * evals.max()


@pytest.mark.parametrize("which, k", [("laplacian", 30), ("connection", 20)])
def test_eigenpairs_agree_with_a_dense_solver(which, k):
    """The sparse solver returns exactly the k smallest eigenpairs of the dense problem, also on an icosphere
    whose icosahedral symmetry repeats eigenvalues exactly (up to 5 copies)."""
    vertices, faces = unit_area_sphere(2)
    ops = compute_operators(vertices, faces, k=k, k_conn=k, use_cache=False)
    if which == "laplacian":
        matrix, found = ops.stiffness, ops.evals
    else:
        matrix, found = connection_laplacian(vertices, unique_edges(faces), ops.frames, ops.stiffness), ops.conn_evals
    dense = scipy.linalg.eigh(matrix.toarray(), np.diag(ops.mass), eigvals_only=True, subset_by_index=[0, k - 1])
    np.testing.assert_allclose(found, dense, atol=1e-8 * dense[-1])


@pytest.mark.parametrize("robust", [False, True])
def test_laplacian_is_symmetric_positive_semidefinite(robust):
    vertices, faces = jittered_blob()
    ops = compute_operators(vertices, faces, k=10, k_conn=5, robust=robust, use_cache=False)
    dense = ops.stiffness.toarray()
    assert np.abs(dense - dense.T).max() < 1e-12
    assert np.linalg.eigvalsh(dense).min() >= -1e-9
    np.testing.assert_allclose(dense @ np.ones(len(vertices)), 0.0, atol=1e-10)  # constants in the kernel
    assert np.all(ops.mass > 0)
    corners = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1).sum()
    if not robust:  # the tufted Laplacian's mass is that of its intrinsic cover, equal in total but not per vertex
        np.testing.assert_allclose(ops.mass.sum(), area, rtol=1e-10)


def test_k_is_clipped_to_the_mesh_size():
    vertices, faces = jittered_blob(subdivisions=1)  # 42 vertices
    ops = compute_operators(vertices, faces, k=128, k_conn=128, use_cache=False)
    assert ops.k == 40 and ops.conn_evecs.shape == (42, 40)


# ------------------------------------------------------------------------------------------------ frames, gradients


def test_frames_are_orthonormal_right_handed_with_outward_normals(sphere):
    vertices, faces, ops = sphere
    products = np.einsum("nij,nkj->nik", ops.frames, ops.frames)
    np.testing.assert_allclose(products, np.broadcast_to(np.eye(3), products.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(ops.frames), 1.0, atol=1e-12)
    radial = vertices / np.linalg.norm(vertices, axis=1, keepdims=True)
    assert np.einsum("nd,nd->n", ops.frames[:, 2], radial).min() > 0.999


def _tangential_in_frames(frames: np.ndarray, vector: np.ndarray) -> np.ndarray:
    """Tangential part of a constant ambient vector (3,) at each vertex as complex x + iy in the frames (n,)."""
    return frames[:, 0] @ vector + 1j * (frames[:, 1] @ vector)


def test_gradient_is_exact_for_linear_functions_on_a_plane():
    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(np.linspace(0, 1, 14), np.linspace(0, 1, 14)), axis=-1).reshape(-1, 2)
    grid[:, :] += rng.uniform(-0.02, 0.02, grid.shape)
    faces = Delaunay(grid).simplices.astype(np.int64)
    vertices = np.column_stack([grid, np.zeros(len(grid))])
    ops = compute_operators(vertices, faces, k=6, k_conn=4, use_cache=False)
    gradient = np.array([2.0, -3.0, 0.0])
    field = ops.gradient_fields((vertices @ gradient)[:, None])[:, 0]
    np.testing.assert_allclose(field, _tangential_in_frames(ops.frames, gradient), atol=1e-5)  # |grad| = 3.6


def test_gradient_of_a_coordinate_on_the_sphere_is_its_tangential_projection(sphere):
    vertices, faces, ops = sphere
    field = ops.gradient_fields(vertices[:, 2:3])[:, 0]
    expected = _tangential_in_frames(ops.frames, np.array([0.0, 0.0, 1.0]))  # grad z = e_z - (e_z . n) n
    error = np.abs(field - expected)
    assert error.mean() < 0.005 and error.max() < 0.03  # |e_z tangential| is ~0.8 on average


def test_coefficients_of_the_basis_itself_are_the_identity(sphere):
    ops = sphere[2]
    np.testing.assert_allclose(ops.spectral_coefficients(ops.evecs[:, :12], 12), np.eye(12), atol=1e-8)
    coefficients = ops.gradient_coefficients(ops.evecs[:, :5], k_conn=7)
    assert coefficients.shape == (7, 5) and np.iscomplexobj(coefficients)


# ------------------------------------------------------------------------------------------------ cache


def test_second_call_loads_from_cache(private_cache, monkeypatch):
    vertices, faces = jittered_blob()
    first = compute_operators(vertices, faces, k=12, k_conn=6)
    assert len(cache_entries(private_cache)) == 1

    def must_not_compute(*args, **kwargs):
        raise AssertionError("operators recomputed although they are cached")

    monkeypatch.setattr(operators, "_compute", must_not_compute)
    second = compute_operators(vertices.copy(), faces.copy(), k=12, k_conn=6)
    assert_same_operators(first, second)


def test_operators_carry_their_cache_key(private_cache):
    vertices, faces = jittered_blob()
    computed = compute_operators(vertices, faces, k=12, k_conn=6)
    loaded = compute_operators(vertices, faces, k=12, k_conn=6)
    assert computed.cache_key is not None and loaded.cache_key == computed.cache_key
    assert compute_operators(vertices, faces, k=14, k_conn=6).cache_key != computed.cache_key
    assert compute_operators(vertices, faces, k=12, k_conn=6, use_cache=False).cache_key is None


def test_different_mesh_or_parameters_give_different_entries(private_cache):
    vertices, faces = jittered_blob()
    compute_operators(vertices, faces, k=12, k_conn=6)
    compute_operators(vertices, faces, k=14, k_conn=6)
    compute_operators(vertices, faces, k=12, k_conn=7)
    moved = vertices.copy()
    moved[5, 0] += 1e-9
    compute_operators(moved, faces, k=12, k_conn=6)
    compute_operators(vertices, faces, k=12, k_conn=6, robust=True)
    assert len(cache_entries(private_cache)) == 5
    compute_operators(vertices, faces, k=12, k_conn=6)
    assert len(cache_entries(private_cache)) == 5


def test_cache_off_disables_reading_and_writing(private_cache, monkeypatch):
    monkeypatch.setenv("CORRVIEW_CACHE", "off")
    assert cache.cache_root() is None
    calls = []
    real_compute = operators._compute
    monkeypatch.setattr(operators, "_compute", lambda *args: calls.append(1) or real_compute(*args))
    vertices, faces = jittered_blob()
    compute_operators(vertices, faces, k=12, k_conn=6)
    compute_operators(vertices, faces, k=12, k_conn=6)
    assert len(calls) == 2
    assert not private_cache.exists()


@pytest.mark.parametrize("damage", ["garbage", "empty", "truncated", "bad_crc"])
def test_corrupt_cache_entry_is_a_miss(private_cache, damage):
    vertices, faces = jittered_blob()
    reference = compute_operators(vertices, faces, k=12, k_conn=6)
    (entry,) = cache_entries(private_cache)
    content = entry.read_bytes()
    damaged = {
        "garbage": b"not an npz file at all" * 10,
        "empty": b"",
        "truncated": content[: len(content) // 2],
        "bad_crc": content[:1500] + bytes(200) + content[1700:],
    }[damage]
    entry.write_bytes(damaged)
    reloaded = compute_operators(vertices, faces, k=12, k_conn=6)
    assert_same_operators(reference, reloaded)
    with zipfile.ZipFile(entry) as archive:  # the entry was rewritten and is readable again
        assert archive.testzip() is None


def test_cache_entry_with_missing_arrays_is_a_miss(private_cache):
    vertices, faces = jittered_blob()
    reference = compute_operators(vertices, faces, k=12, k_conn=6)
    (entry,) = cache_entries(private_cache)
    with np.load(entry) as data:
        partial = {name: data[name] for name in data.files if name != "evecs"}
    with entry.open("wb") as stream:
        np.savez(stream, **partial)
    assert_same_operators(reference, compute_operators(vertices, faces, k=12, k_conn=6))


def _compute_in_worker(cache_folder: str, barrier, results) -> None:
    """Worker process: wait for the other one, then compute (and store) the same operators."""
    import os

    os.environ["CORRVIEW_CACHE"] = cache_folder
    vertices, faces = jittered_blob(subdivisions=3)
    barrier.wait(timeout=60)
    ops = compute_operators(vertices, faces, k=20, k_conn=10)
    results.put(ops.evals.tolist())


def test_two_processes_writing_the_same_entry(private_cache, monkeypatch):
    context = multiprocessing.get_context("spawn")
    barrier = context.Barrier(2)
    results = context.Queue()
    workers = [context.Process(target=_compute_in_worker, args=(str(private_cache), barrier, results)) for _ in range(2)]
    for worker in workers:
        worker.start()
    evals = [results.get(timeout=120) for _ in workers]
    for worker in workers:
        worker.join(timeout=60)
        assert worker.exitcode == 0
    np.testing.assert_array_equal(evals[0], evals[1])
    assert len(cache_entries(private_cache)) == 1
    assert not list(private_cache.rglob("*.tmp"))  # no temporary file left behind

    monkeypatch.setattr(operators, "_compute", lambda *args: pytest.fail("the shared entry was not readable"))
    vertices, faces = jittered_blob(subdivisions=3)
    loaded = compute_operators(vertices, faces, k=20, k_conn=10)
    np.testing.assert_array_equal(loaded.evals, evals[0])
