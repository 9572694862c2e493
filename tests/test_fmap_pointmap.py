"""Tests of matcher.spectral.fmap (C and Q solvers) and matcher.spectral.nearest (knn, soft maps),
matcher.spectral.recovery (point-map recovery) and matcher.refine.zoomout (ZoomOut).

Shapes: the procedural creature (left-right symmetric, 1500 vertices) with a posed, renumbered copy whose
ground truth is known exactly, and an asymmetric "blob" (bumped ellipsoid, 642 vertices, distinct
eigenvalues) with a rigidly moved, renumbered copy (an exact isometry) and a mirror copy (x -> -x, faces
reversed so normals stay outward: an orientation-reversing isometry).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import scipy.linalg
import torch
import trimesh
from scipy.spatial.transform import Rotation

from matcher.benchmark.synthetic import make_creature_mesh, mirror_correspondence, pose_creature
from matcher.geometry.geodesics import geodesic_distances
from matcher.geometry.mesh import mesh_from_arrays
from matcher.geometry.operators import SpectralOperators, compute_operators
from matcher.progress import MatchCancelled
from matcher.refine import zoomout as zo
from matcher.spectral import descriptors, fmap, fmap_torch, nearest, recovery

MIRROR = np.array([-1.0, 1.0, 1.0])


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path / "cache"))


@dataclass
class Copy:
    """Mesh T made from mesh S: ``p2p_TS[j]`` is the vertex of S that vertex j of T came from."""

    vertices: np.ndarray
    faces: np.ndarray
    ops: SpectralOperators
    p2p_TS: np.ndarray


def operators_of(vertices, faces) -> tuple[np.ndarray, np.ndarray, SpectralOperators]:
    mesh = mesh_from_arrays(vertices, faces)  # centred, unit area
    return mesh.vertices, mesh.faces, compute_operators(mesh.vertices, mesh.faces, k=60, k_conn=20, use_cache=False)


def renumbered(vertices, faces, seed) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices[order], faces renumbered, order): vertex j of the result is vertex order[j] of the input."""
    order = np.random.default_rng(seed).permutation(len(vertices))
    new_id = np.argsort(order)
    return vertices[order], new_id[faces], order


def wks_of(ops: SpectralOperators) -> np.ndarray:
    return descriptors.wks(ops.evals, ops.evecs, ops.mass)


def squared_eigenfunctions(ops: SpectralOperators) -> np.ndarray:
    """40 intrinsic, sign-free scalar functions with well-spread gradients (a rich descriptor set)."""
    return ops.evecs[:, 1:41] ** 2


def relative_residual(Q, coeffs_source, coeffs_target) -> float:
    return float(np.linalg.norm(Q @ coeffs_source - coeffs_target) / np.linalg.norm(coeffs_target))


@pytest.fixture(scope="module")
def creature_rest_pose():
    return make_creature_mesh(1500, seed=0)  # in the creature's own coordinates, as pose_creature needs


@pytest.fixture(scope="module")
def creature(creature_rest_pose):
    return operators_of(*creature_rest_pose)


@pytest.fixture(scope="module")
def posed_creature(creature_rest_pose):
    """The creature in another pose (nearly isometric) with its vertices renumbered."""
    vertices, faces = creature_rest_pose
    moved, moved_faces, order = renumbered(pose_creature(vertices, seed=3), faces, seed=1)
    return Copy(*operators_of(moved, moved_faces), p2p_TS=order)


@pytest.fixture(scope="module")
def creature_geodesics(creature):
    vertices, faces, _ = creature
    return geodesic_distances(vertices, faces, np.arange(len(vertices)))  # (n, n), unit-area units


def bumped_ellipsoid(subdivisions: int = 3, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    directions = np.array(sphere.vertices) / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    rng = np.random.default_rng(seed)
    centres = rng.standard_normal((4, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    radius = 1.0 + sum(0.35 * rng.uniform(0.5, 1.0) * np.exp(-np.sum((directions - c) ** 2, axis=1) / 0.3) for c in centres)
    return directions * radius[:, None] * np.array([1.0, 1.3, 1.8]), np.array(sphere.faces, dtype=np.int64)


@pytest.fixture(scope="module")
def blob():
    return operators_of(*bumped_ellipsoid())


@pytest.fixture(scope="module")
def moved_blob(blob):
    vertices, faces, _ = blob
    rotation = Rotation.from_rotvec([0.3, 1.0, -0.4]).as_matrix()
    moved, moved_faces, order = renumbered(vertices @ rotation.T + [0.5, -0.2, 0.1], faces, seed=2)
    return Copy(*operators_of(moved, moved_faces), p2p_TS=order)


@pytest.fixture(scope="module")
def mirrored_blob(blob):
    vertices, faces, _ = blob
    return Copy(*operators_of(vertices * MIRROR, faces[:, ::-1]), p2p_TS=np.arange(len(vertices)))


# ------------------------------------------------------------------------------------------------ C


def test_C_of_a_shape_with_itself_is_the_identity(creature):
    ops = creature[2]
    coeffs = ops.spectral_coefficients(wks_of(ops), 30)
    for regulariser in ("resolvent", "laplacian"):
        C = fmap.solve_functional_map(coeffs, coeffs, ops.evals[:30], ops.evals[:30], regulariser=regulariser)
        assert C.shape == (30, 30)
        np.testing.assert_allclose(C, np.eye(30), atol=1e-6)


def test_C_between_isometric_copies_is_a_signed_identity(blob, moved_blob):
    """Descriptors computed on each mesh separately: C recovers the eigenbasis correspondence, diag +-1."""
    ops_source, ops_target, k = blob[2], moved_blob.ops, 20
    C = fmap.solve_functional_map(
        ops_source.spectral_coefficients(wks_of(ops_source), k), ops_target.spectral_coefficients(wks_of(ops_target), k),
        ops_source.evals[:k], ops_target.evals[:k],
    )
    np.testing.assert_allclose(np.abs(np.diag(C)), 1.0, atol=1e-3)
    assert np.abs(C - np.diag(np.diag(C))).max() < 1e-3
    # and it is the map the ground-truth point map induces (pullback convention, same signs)
    induced = recovery.fmap_from_pointmap(moved_blob.p2p_TS, ops_source, ops_target, k, k)
    np.testing.assert_allclose(C, induced, atol=1e-3)


def test_pullback_relation_of_the_induced_map(blob, moved_blob):
    """evecs_T @ C_ST = evecs_S[p2p_TS] for an isometry (docs/architecture.md)."""
    ops_source, ops_target = blob[2], moved_blob.ops
    C = recovery.fmap_from_pointmap(moved_blob.p2p_TS, ops_source, ops_target, k_source=20, k_target=25)
    assert C.shape == (25, 20)
    np.testing.assert_allclose(ops_target.evecs[:, :25] @ C, ops_source.evecs[moved_blob.p2p_TS, :20], atol=1e-6)


def test_features_join_the_nearest_neighbour_query(blob, moved_blob):
    """A perturbed 10 x 10 C gets most vertices wrong; shared per-vertex features (squared eigenfunctions 1-40 of an
    exact isometric copy) put them right, and a zero feature weight leaves the spectral query unchanged."""
    ops_source, ops_target = blob[2], moved_blob.ops
    C = recovery.fmap_from_pointmap(moved_blob.p2p_TS, ops_source, ops_target, k_source=10, k_target=10)
    C = C + 0.2 * np.random.default_rng(0).standard_normal(C.shape)
    features = (squared_eigenfunctions(ops_source), squared_eigenfunctions(ops_target))
    plain = recovery.pointmap_from_fmap(C, ops_source, ops_target)
    np.testing.assert_array_equal(recovery.pointmap_from_fmap(C, ops_source, ops_target, features=features), plain)
    with_features = recovery.pointmap_from_fmap(C, ops_source, ops_target, features=features, feature_weight=2.0)
    assert np.mean(plain == moved_blob.p2p_TS) < 0.3
    assert np.mean(with_features == moved_blob.p2p_TS) > 0.9


def test_all_vertex_iteration_with_features_recovers_an_isometry(blob, moved_blob):
    """refine_on_all_vertices passes the features the right way round in both directions (swapped, they would
    dominate the query with the other mesh's values): from a blurred start (30 % of the vertices matched to a
    neighbour of their true match) both maps become exact."""
    ops_source, ops_target = blob[2], moved_blob.ops
    rng = np.random.default_rng(0)
    faces_source = blob[1]
    neighbour = np.arange(ops_source.n_vertices)
    neighbour[faces_source[:, 0]] = faces_source[:, 1]  # some one-ring neighbour of each vertex
    truth_TS = moved_blob.p2p_TS
    truth_ST = np.argsort(truth_TS)
    noisy_TS = np.where(rng.random(len(truth_TS)) < 0.3, neighbour[truth_TS], truth_TS)
    noisy_ST = np.where(rng.random(len(truth_ST)) < 0.3, truth_ST[neighbour], truth_ST)
    C = recovery.fmap_from_pointmap(noisy_TS, ops_source, ops_target, 30, 30)
    features = (squared_eigenfunctions(ops_source), squared_eigenfunctions(ops_target))
    cells = dict(cells_source=zo.SampleCells(blob[0], 200), cells_target=zo.SampleCells(moved_blob.vertices, 200))
    p2p_TS, p2p_ST, _ = zo.refine_on_all_vertices(noisy_TS, noisy_ST, C, ops_source, ops_target, **cells,
                                                       features=features, feature_weight=2.0)
    assert np.mean(p2p_TS == truth_TS) > 0.95 and np.mean(p2p_ST == truth_ST) > 0.95
    # an isometry's C commutes with the Laplacians, so the commutativity prior keeps the maps exact
    p2p_TS, p2p_ST, _ = zo.refine_on_all_vertices(noisy_TS, noisy_ST, C, ops_source, ops_target, **cells,
                                                       features=features, feature_weight=2.0, commutativity_weight=30.0)
    assert np.mean(p2p_TS == truth_TS) > 0.95 and np.mean(p2p_ST == truth_ST) > 0.95


def _per_row_reference(coeffs_source, coeffs_target, mask, mu):
    """Row i of X minimises ||x D_S - d_i||^2 + mu sum_j mask_ij |x_j|^2: an augmented least-squares problem."""
    rows = []
    for target_row, mask_row in zip(coeffs_target, mask):
        system = np.vstack([coeffs_source.T, np.diag(np.sqrt(mu * mask_row))])
        rhs = np.concatenate([target_row, np.zeros(len(mask_row))])
        rows.append(np.linalg.lstsq(system, rhs, rcond=None)[0])
    return np.array(rows)


@pytest.mark.parametrize("dtype", [np.float64, np.complex128])
def test_regularised_solver_equals_a_per_row_reference(dtype):
    rng = np.random.default_rng(7)

    def draw(*shape):
        values = rng.standard_normal(shape)
        return values + 1j * rng.standard_normal(shape) if dtype is np.complex128 else values

    coeffs_source, coeffs_target = draw(12, 25), draw(9, 25)
    mask = rng.uniform(0.0, 2.0, size=(9, 12))
    for mu in (1e-3, 0.5):
        solved = fmap_torch.solve_regularised_map(
            torch.from_numpy(coeffs_source), torch.from_numpy(coeffs_target), torch.from_numpy(mask), mu
        ).numpy()
        assert solved.shape == (9, 12) and solved.dtype == dtype
        np.testing.assert_allclose(solved, _per_row_reference(coeffs_source, coeffs_target, mask, mu), atol=1e-10)


def test_numpy_solvers_use_the_regularised_solution():
    """solve_functional_map / solve_complex_functional_map = the reference with the resolvent mask."""
    rng = np.random.default_rng(8)
    evals_source, evals_target = np.sort(rng.uniform(0, 50, 10)), np.sort(rng.uniform(0, 50, 8))
    coeffs_source, coeffs_target = rng.standard_normal((10, 30)), rng.standard_normal((8, 30))
    mask = fmap_torch.resolvent_mask(torch.from_numpy(evals_source), torch.from_numpy(evals_target)).numpy()
    C = fmap.solve_functional_map(coeffs_source, coeffs_target, evals_source, evals_target, mu=0.1)
    np.testing.assert_allclose(C, _per_row_reference(coeffs_source, coeffs_target, mask, 0.1), atol=1e-10)
    complex_source = coeffs_source + 1j * rng.standard_normal(coeffs_source.shape)
    complex_target = coeffs_target + 1j * rng.standard_normal(coeffs_target.shape)
    Q = fmap.solve_complex_functional_map(complex_source, complex_target, evals_source, evals_target, mu=0.1)
    np.testing.assert_allclose(Q, _per_row_reference(complex_source, complex_target, mask, 0.1), atol=1e-10)


def test_commutativity_filter_is_the_minimiser_of_its_objective():
    """commutativity_filtered(C) minimises ||X - C||^2 + w sum mask_ij X_ij^2 (zero gradient), keeps C with weight 0,
    and shrinks the entries linking different frequencies, not those on the diagonal of equal spectra."""
    rng = np.random.default_rng(9)
    evals_source, evals_target = np.sort(rng.uniform(0, 50, 10)), np.sort(rng.uniform(0, 50, 8))
    C = rng.standard_normal((8, 10))
    mask = fmap._mask(evals_source, evals_target, "resolvent").numpy()
    filtered = fmap.commutativity_filtered(C, evals_source, evals_target, 5.0)
    np.testing.assert_allclose(2 * (filtered - C) + 2 * 5.0 * mask * filtered, 0.0, atol=1e-12)
    assert fmap.commutativity_filtered(C, evals_source, evals_target, 0.0) is C
    evals = np.array([0.0, 3.0, 7.0, 20.0])
    shrunk = fmap.commutativity_filtered(np.ones((4, 4)), evals, evals, 10.0)
    np.testing.assert_allclose(np.diag(shrunk), 1.0)
    assert np.all(shrunk[~np.eye(4, dtype=bool)] < 1.0)


def test_masks_vanish_on_equal_eigenvalues():
    evals = torch.tensor([0.0, 3.0, 7.0, 20.0], dtype=torch.float64)
    for mask in (fmap_torch.resolvent_mask(evals, evals), fmap_torch.laplacian_mask(evals, evals)):
        assert mask.shape == (4, 4)
        np.testing.assert_allclose(torch.diagonal(mask).numpy(), 0.0, atol=1e-15)
        assert bool(torch.all(mask[~torch.eye(4, dtype=torch.bool)] > 0))
    assert fmap_torch.resolvent_mask(evals[:3], evals).shape == (4, 3)  # (k_T, k_S)


def test_unknown_regulariser_is_a_value_error():
    with pytest.raises(ValueError, match="regulariser"):
        fmap.solve_functional_map(np.eye(3), np.eye(3), np.arange(3.0), np.arange(3.0), regulariser="nope")


# ------------------------------------------------------------------------------------------------ Q


def test_Q_of_a_shape_with_itself_is_the_identity(creature):
    ops = creature[2]
    gradients = ops.gradient_coefficients(wks_of(ops), 20)
    Q = fmap.solve_complex_functional_map(gradients, gradients, ops.conn_evals[:20], ops.conn_evals[:20])
    assert Q.shape == (20, 20) and np.iscomplexobj(Q)
    np.testing.assert_allclose(Q, np.eye(20), atol=1e-6)


def test_Q_between_isometric_copies_transfers_gradient_fields(blob, moved_blob):
    """Different frames and eigenvector phases on the moved copy: Q is a diagonal of unit phases and also
    transfers the gradients of functions it was not fitted on."""
    ops_source, ops_target, kc = blob[2], moved_blob.ops, 20
    fitted_source = ops_source.gradient_coefficients(wks_of(ops_source), kc)
    fitted_target = ops_target.gradient_coefficients(wks_of(ops_target), kc)
    Q = fmap.solve_complex_functional_map(fitted_source, fitted_target, ops_source.conn_evals[:kc], ops_target.conn_evals[:kc])
    np.testing.assert_allclose(np.abs(np.diag(Q)), 1.0, atol=1e-4)
    assert np.abs(Q - np.diag(np.diag(Q))).max() < 1e-4
    held_out_source = ops_source.gradient_coefficients(squared_eigenfunctions(ops_source), kc)
    held_out_target = ops_target.gradient_coefficients(squared_eigenfunctions(ops_target), kc)
    assert relative_residual(Q, held_out_source, held_out_target) < 1e-4


def test_Q_cannot_fit_a_mirror_image(blob, moved_blob, mirrored_blob):
    """Q is complex-linear, so it represents orientation-preserving maps only: the mirror copy (an isometry
    that reverses orientation, acting as complex conjugation on tangent vectors) fits far worse than the
    moved copy, and fits again once the conjugation is undone."""
    ops_source, kc = blob[2], 10
    source = ops_source.gradient_coefficients(squared_eigenfunctions(ops_source), kc)

    def residual(copy, conjugate=False):
        target = copy.ops.gradient_coefficients(squared_eigenfunctions(copy.ops), kc)
        target = target.conj() if conjugate else target
        Q = fmap.solve_complex_functional_map(source, target, ops_source.conn_evals[:kc], copy.ops.conn_evals[:kc])
        return relative_residual(Q, source, target)

    direct, mirrored = residual(moved_blob), residual(mirrored_blob)
    assert direct < 1e-6
    assert mirrored > 0.03  # measured 0.084
    assert residual(mirrored_blob, conjugate=True) < 1e-6


# ------------------------------------------------------------------------------------------------ operator terms


def test_multiplication_operator_of_the_constant_is_the_identity(blob):
    ops = blob[2]
    constant = np.ones((ops.n_vertices, 1))
    assert np.allclose(ops.multiplication_operators(constant, 20)[0], np.eye(20), atol=1e-8)


def test_orientation_operators_agree_on_a_moved_copy_and_change_sign_on_a_mirror_copy(blob, moved_blob, mirrored_blob):
    """The orientation operator ``h -> <n x grad f, grad h>`` is intrinsic up to orientation: the rigidly moved,
    renumbered copy has the same operator in its own eigenbasis, up to the eigenfunctions' signs (f = squared
    eigenfunctions, sign-free); the mirror copy, whose Laplacian and eigenbasis are exactly the blob's, has minus it."""
    ops, k = blob[2], 12
    features = squared_eigenfunctions(ops)[:, :5]
    operators = ops.orientation_operators(features, k)
    assert np.linalg.norm(operators) > 1.0
    mirrored = mirrored_blob.ops.orientation_operators(squared_eigenfunctions(mirrored_blob.ops)[:, :5], k)
    assert np.allclose(mirrored, -operators, atol=1e-6 * np.abs(operators).max())
    moved_ops = moved_blob.ops
    moved = moved_ops.orientation_operators(squared_eigenfunctions(moved_ops)[:, :5], k)
    signs = np.sign(np.sum(moved_ops.evecs[:, :k] * ops.evecs[moved_blob.p2p_TS, :k] * moved_ops.mass[:, None], axis=0))
    aligned = signs[None, :, None] * moved * signs[None, None, :]
    assert np.linalg.norm(aligned - operators) < 0.05 * np.linalg.norm(operators)


def test_operator_terms_vanish_with_zero_weights(creature, posed_creature):
    ops_source, ops_target = creature[2], posed_creature.ops
    features_source, features_target = wks_of(ops_source), wks_of(ops_target)
    coeffs = ops_source.spectral_coefficients(features_source, 20), ops_target.spectral_coefficients(features_target, 20)
    evals = ops_source.evals[:20], ops_target.evals[:20]
    operators = ops_source.orientation_operators(features_source[:, :3], 20), ops_target.orientation_operators(features_target[:, :3], 20)
    plain = fmap.solve_functional_map(*coeffs, *evals, mu=1.0)
    with_zero_weights = fmap.solve_functional_map_with_operators(*coeffs, *evals, *operators, np.zeros(3), mu=1.0)
    assert np.allclose(with_zero_weights, plain, atol=1e-6 * np.abs(plain).max())
    with pytest.raises(ValueError, match="do not fit"):
        fmap.solve_functional_map_with_operators(*coeffs, *evals, operators[0][:, :10, :10], operators[1], np.ones(3))


def test_orientation_operator_terms_turn_a_flipped_C_the_right_way(creature_rest_pose, creature, posed_creature, creature_geodesics):
    """On the left-right symmetric creature WKS cannot tell the map from its mirror image; with the descriptors'
    orientation (and multiplication) operators in the solve, C's point map is flipped far less often."""
    ops_source, ops_target = creature[2], posed_creature.ops
    features_source, features_target = wks_of(ops_source), wks_of(ops_target)
    k = 30
    coeffs = ops_source.spectral_coefficients(features_source, k), ops_target.spectral_coefficients(features_target, k)
    evals = ops_source.evals[:k], ops_target.evals[:k]
    columns = np.linspace(0, features_source.shape[1] - 1, 10).round().astype(int)
    operators = [
        np.concatenate([ops.multiplication_operators(f[:, columns], k), ops.orientation_operators(f[:, columns], k)])
        for ops, f in ((ops_source, features_source), (ops_target, features_target))
    ]
    weights = np.repeat([1.0, 0.1], len(columns))
    symmetry = mirror_correspondence(creature_rest_pose[0])
    plain = fmap.solve_functional_map(*coeffs, *evals, mu=30.0)
    oriented = fmap.solve_functional_map_with_operators(*coeffs, *evals, *operators, weights, mu=30.0)
    plain_flips, plain_error = flip_rate_and_error(recovery.pointmap_from_fmap(plain, ops_source, ops_target), posed_creature, creature_geodesics, symmetry)
    flips, error = flip_rate_and_error(recovery.pointmap_from_fmap(oriented, ops_source, ops_target), posed_creature, creature_geodesics, symmetry)
    print(f"plain: {plain_flips:.2f} flipped, error {plain_error:.3f}; with operators: {flips:.2f}, {error:.3f}")
    assert flips < 0.5 * plain_flips
    assert error < plain_error


# ------------------------------------------------------------------------------------------------ knn


def _brute_force(query, database):
    distances = np.abs(query[:, None, :] - database[None, :, :]) ** 2  # Hermitian distance for complex rows
    return distances.sum(axis=2)


@pytest.mark.parametrize("complex_data", [False, True])
@pytest.mark.parametrize("chunk_size", [None, 7])
def test_knn_equals_brute_force(complex_data, chunk_size):
    rng = np.random.default_rng(11)
    query, database = rng.standard_normal((203, 6)), rng.standard_normal((301, 6))
    if complex_data:
        query = query + 1j * rng.standard_normal(query.shape)
        database = database + 1j * rng.standard_normal(database.shape)
    found = nearest.knn(query, database, chunk_size=chunk_size)
    assert found.shape == (203,) and found.dtype == np.int64
    distances = _brute_force(query, database)
    reference = distances.argmin(axis=1)
    ordered = np.sort(distances, axis=1)
    clear = ordered[:, 1] - ordered[:, 0] > 1e-4  # rows without a near tie must match exactly
    np.testing.assert_array_equal(found[clear], reference[clear])
    np.testing.assert_allclose(distances[np.arange(203), found], ordered[:, 0], rtol=1e-5)


def test_knn_in_threads_and_after_larger_queries():
    """knn's kept work buffer (one per thread, grown when needed) never mixes scores: queries of different sizes
    in turn and in two threads at once all find the brute-force neighbours."""
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(5)
    problems = [(rng.standard_normal((rows, 4)), rng.standard_normal((columns, 4)))
                for rows, columns in [(400, 300), (50, 20), (900, 700), (30, 10)] * 3]

    def solve(problem):
        return nearest.knn(*problem)

    for found, (query, database) in zip(list(map(solve, problems)) + list(ThreadPoolExecutor(2).map(solve, problems)),
                                        problems * 2):
        distances = _brute_force(query, database)
        np.testing.assert_allclose(distances[np.arange(len(query)), found], distances.min(axis=1), rtol=1e-5)


def test_knn_finds_exact_duplicates_among_close_rows():
    """Rows like spectral embeddings (norm ~8) with close pairs (distance 1e-3, as two vertices at the tip
    of a thin part have): querying the database itself must return every row's own index."""
    rng = np.random.default_rng(5)
    base = 1.5 * rng.standard_normal((300, 30))
    database = np.concatenate([base, base + 1e-3 * rng.standard_normal(base.shape) / np.sqrt(30)])
    np.testing.assert_array_equal(nearest.knn(database, database), np.arange(600))


# ------------------------------------------------------------------------------------------------ point maps


@pytest.mark.parametrize("k", [30, 60])
def test_identity_fmap_gives_the_identity_map(creature, k):
    ops = creature[2]
    np.testing.assert_array_equal(recovery.pointmap_from_fmap(np.eye(k), ops, ops), np.arange(ops.n_vertices))


def test_identity_fmaps_give_the_identity_orientation_aware_map(creature):
    ops = creature[2]
    found = recovery.orientation_aware_pointmap(np.eye(30), np.eye(20, dtype=complex), ops, ops)
    np.testing.assert_array_equal(found, np.arange(ops.n_vertices))


def test_induced_fmap_of_the_identity_map_is_the_identity(creature):
    ops = creature[2]
    C = recovery.fmap_from_pointmap(np.arange(ops.n_vertices), ops, ops, 40, 40)
    np.testing.assert_allclose(C, np.eye(40), atol=1e-10)


def descriptor_maps(ops_source, ops_target) -> tuple[np.ndarray, np.ndarray]:
    """C_ST (30, 30) and Q_ST (20, 20) from WKS descriptors."""
    features_source, features_target = wks_of(ops_source), wks_of(ops_target)
    C = fmap.solve_functional_map(
        ops_source.spectral_coefficients(features_source, 30), ops_target.spectral_coefficients(features_target, 30),
        ops_source.evals[:30], ops_target.evals[:30],
    )
    Q = fmap.solve_complex_functional_map(
        ops_source.gradient_coefficients(features_source, 20), ops_target.gradient_coefficients(features_target, 20),
        ops_source.conn_evals[:20], ops_target.conn_evals[:20],
    )
    return C, Q


def test_orientation_aware_recovery_on_isometric_copies_is_exact(blob, moved_blob):
    """Frame rotations and eigenvector phases differ between the copies; the frame-invariant field products
    ignore them, so C and Q fitted from descriptors give back the exact correspondence."""
    ops_source, ops_target = blob[2], moved_blob.ops
    C, Q = descriptor_maps(ops_source, ops_target)
    found = recovery.orientation_aware_pointmap(C, Q, ops_source, ops_target)
    assert (found == moved_blob.p2p_TS).mean() > 0.99


def flip_rate_and_error(p2p_TS, copy, geodesics, symmetry) -> tuple[float, float]:
    """Fraction of target vertices matched nearer to the mirror image of their truth than to their truth,
    and the mean geodesic error (unit-area units)."""
    error = geodesics[p2p_TS, copy.p2p_TS]
    mirrored_error = geodesics[p2p_TS, symmetry[copy.p2p_TS]]
    return float((mirrored_error < error).mean()), float(error.mean())


def test_orientation_aware_recovery_resolves_the_symmetry_better_than_C_alone(creature_rest_pose, creature, posed_creature, creature_geodesics):
    """WKS descriptors are blind to the creature's left-right symmetry, so C alone confuses left and right;
    the Q term (orientation-aware) removes part of those flips."""
    ops_source, ops_target = creature[2], posed_creature.ops
    C, Q = descriptor_maps(ops_source, ops_target)
    symmetry = mirror_correspondence(creature_rest_pose[0])
    c_flips, c_error = flip_rate_and_error(recovery.pointmap_from_fmap(C, ops_source, ops_target), posed_creature, creature_geodesics, symmetry)
    cq_flips, cq_error = flip_rate_and_error(
        recovery.orientation_aware_pointmap(C, Q, ops_source, ops_target), posed_creature, creature_geodesics, symmetry
    )
    # measured: C only 50 % flipped, mean error 0.22; C+Q 44 % flipped, mean error 0.16
    assert cq_flips < c_flips - 0.03
    assert cq_error < 0.9 * c_error


# ------------------------------------------------------------------------------------------------ ZoomOut


def cells_of(vertices):
    """ZoomOut's sample cells of a mesh (vertices (n, 3)), as the pipeline makes them."""
    return zo.SampleCells(vertices, zo.ZOOMOUT_SAMPLES)


def initial_maps(p2p_TS, p2p_ST, ops_source, ops_target, k):
    """(C_ST, C_TS) (k, k) induced by point maps, the starting point of ZoomOut."""
    return (recovery.fmap_from_pointmap(p2p_TS, ops_source, ops_target, k, k),
            recovery.fmap_from_pointmap(p2p_ST, ops_target, ops_source, k, k))


def test_zoomout_keeps_the_identity(creature):
    vertices, _, ops = creature
    identity = np.arange(ops.n_vertices)
    start = initial_maps(identity, identity, ops, ops, 20)
    p2p_TS, p2p_ST, C = zo.zoomout(*start, ops, ops, cells_source=cells_of(vertices),
                                         cells_target=cells_of(vertices), k_end=60)
    np.testing.assert_array_equal(p2p_TS, identity)
    np.testing.assert_array_equal(p2p_ST, identity)
    assert C.shape == (60, 60)
    np.testing.assert_allclose(C, np.eye(60), atol=1e-4)


def test_zoomout_repairs_a_noisy_map(creature, posed_creature, creature_geodesics):
    vertices, _, ops_source = creature
    n = ops_source.n_vertices
    rng = np.random.default_rng(4)
    truth_TS, truth_ST = posed_creature.p2p_TS, np.argsort(posed_creature.p2p_TS)
    noisy_TS, noisy_ST = truth_TS.copy(), truth_ST.copy()
    for noisy in (noisy_TS, noisy_ST):
        replaced = rng.random(n) < 0.3
        noisy[replaced] = rng.integers(0, n, replaced.sum())  # 30 % of the matches anywhere on the shape
    fractions = []
    start = initial_maps(noisy_TS, noisy_ST, ops_source, posed_creature.ops, 20)
    p2p_TS, p2p_ST, _ = zo.zoomout(
        *start, ops_source, posed_creature.ops, cells_source=cells_of(vertices),
        cells_target=cells_of(posed_creature.vertices), k_end=60, progress=fractions.append,
    )
    before = creature_geodesics[noisy_TS, truth_TS].mean()
    after_TS = creature_geodesics[p2p_TS, truth_TS].mean()
    after_ST = creature_geodesics[truth_TS[p2p_ST], np.arange(n)].mean()  # target vertex -> its source vertex
    print(f"before {before:.3f} after T->S {after_TS:.3f} S->T {after_ST:.3f}")
    assert after_TS < 0.25 * before and after_ST < 0.25 * before and after_TS < 0.03
    assert fractions == sorted(fractions) and fractions[-1] == 1.0


def test_final_all_vertex_iteration_helps(creature, posed_creature, creature_geodesics):
    vertices, _, ops_source = creature
    truth_TS = posed_creature.p2p_TS
    start = initial_maps(truth_TS, np.argsort(truth_TS), ops_source, posed_creature.ops, 10)

    def error(**options):
        p2p_TS, _, _ = zo.zoomout(*start, ops_source, posed_creature.ops, cells_source=cells_of(vertices),
                                        cells_target=cells_of(posed_creature.vertices), k_end=50, **options)
        return creature_geodesics[p2p_TS, truth_TS].mean(), p2p_TS

    sampled_only, sampled_map = error(full_iterations=0)
    with_full, full_map = error(full_iterations=1)
    print(f"sampled stage only {sampled_only:.4f}, with one all-vertex iteration {with_full:.4f}")
    assert with_full <= sampled_only and not np.array_equal(full_map, sampled_map)


def _all_pairs_iteration(p2p_TS, p2p_ST, C_ST, ops_source, ops_target, features, feature_weight):
    """Reference for refine_on_all_vertices: the same iteration with all-pairs nearest-neighbour queries."""
    k = C_ST.shape[0]
    C_ST = zo.nearest_orthogonal(0.5 * (recovery.fmap_from_pointmap(p2p_TS, ops_source, ops_target, k, k)
                                              + recovery.fmap_from_pointmap(p2p_ST, ops_target, ops_source, k, k).T))
    return (recovery.pointmap_from_fmap(C_ST, ops_source, ops_target, features=features, feature_weight=feature_weight),
            recovery.pointmap_from_fmap(C_ST.T, ops_target, ops_source, features=features[::-1],
                                        feature_weight=feature_weight))


def test_nearest_orthogonal_matrix():
    """U V^T of the SVD: orthogonal, unchanged for an orthogonal input, and nearer to C than other orthogonal
    matrices (here: random ones and small rotations of it)."""
    rng = np.random.default_rng(1)
    C = rng.standard_normal((12, 12))
    projected = zo.nearest_orthogonal(C)
    np.testing.assert_allclose(projected.T @ projected, np.eye(12), atol=1e-12)
    np.testing.assert_allclose(zo.nearest_orthogonal(projected), projected, atol=1e-12)
    distance = np.linalg.norm(C - projected)
    for _ in range(20):
        other = np.linalg.qr(rng.standard_normal((12, 12)))[0]
        nudged = projected @ scipy.linalg.expm(0.05 * (lambda a: a - a.T)(rng.standard_normal((12, 12))))
        assert distance < np.linalg.norm(C - other) and distance < np.linalg.norm(C - nudged)


def test_all_vertex_local_search_finds_the_all_pairs_nearest_neighbours(creature, posed_creature):
    """The all-vertex iteration searches near the current match and near the nearest sample, not among all pairs:
    from a map with whole regions wrong (the current match's cells alone cannot reach the right place) it finds
    the all-pairs answer for nearly every vertex, in both directions."""
    vertices, _, ops_source = creature
    ops_target = posed_creature.ops
    truth_TS = posed_creature.p2p_TS
    truth_ST = np.argsort(truth_TS)
    rng = np.random.default_rng(0)
    wrong_T = posed_creature.vertices[:, 0] > np.median(posed_creature.vertices[:, 0])  # half the target
    p2p_TS = np.where(wrong_T, rng.integers(0, ops_source.n_vertices, len(truth_TS)), truth_TS)
    p2p_ST = truth_ST.copy()
    features = (squared_eigenfunctions(ops_source), squared_eigenfunctions(ops_target))
    C = recovery.fmap_from_pointmap(truth_TS, ops_source, ops_target, 40, 40)
    cells = dict(cells_source=zo.SampleCells(vertices, 300), cells_target=zo.SampleCells(posed_creature.vertices, 300))
    local_TS, local_ST, _ = zo.refine_on_all_vertices(p2p_TS, p2p_ST, C, ops_source, ops_target, **cells,
                                                            features=features, feature_weight=1.0)
    exact_TS, exact_ST = _all_pairs_iteration(p2p_TS, p2p_ST, C, ops_source, ops_target, features, 1.0)
    agree_TS, agree_ST = np.mean(local_TS == exact_TS), np.mean(local_ST == exact_ST)
    print(f"local search = all pairs on {agree_TS:.3f} (T->S) / {agree_ST:.3f} (S->T) of the vertices")
    assert agree_TS > 0.95 and agree_ST > 0.95
    assert np.mean(exact_TS[wrong_T] == p2p_TS[wrong_T]) < 0.05  # the wrong half did move far


def test_sample_cells_cover_every_vertex_and_start_with_their_own_cell(creature):
    vertices = creature[0]
    cells = zo.SampleCells(vertices, 200)
    assert len(cells.candidates) == len(cells.samples) and cells.cell_of_vertex.shape == (len(vertices),)
    for position, candidates in enumerate(cells.candidates):
        own = np.flatnonzero(cells.cell_of_vertex == position)
        np.testing.assert_array_equal(np.sort(candidates[: len(own)]), own)
        assert cells.samples[position] in own and len(np.unique(candidates)) == len(candidates)


def test_zoomout_follows_the_features_in_every_stage(creature, posed_creature, creature_geodesics):
    """From a random start, ZoomOut alone is lost; smooth per-vertex features that transfer exactly (the source's
    coordinates, carried along the true map) lead every stage, so both maps come out right, also when the final
    maps are the sampled stage's extension (``full_iterations=0``, the large-mesh path: a wrong sampled stage
    could not be repaired there)."""
    vertices, _, ops_source = creature
    n = ops_source.n_vertices
    truth_TS = posed_creature.p2p_TS
    rng = np.random.default_rng(5)
    features = (vertices, vertices[truth_TS])
    start = initial_maps(rng.integers(0, n, n), rng.integers(0, n, n), ops_source, posed_creature.ops, 10)
    common = dict(cells_source=cells_of(vertices), cells_target=cells_of(posed_creature.vertices), k_end=40)
    def errors(maps):  # mean geodesic errors (on the source) of both maps
        p2p_TS, p2p_ST, _ = maps
        return creature_geodesics[p2p_TS, truth_TS].mean(), creature_geodesics[truth_TS[p2p_ST], np.arange(n)].mean()

    plain = errors(zo.zoomout(*start, ops_source, posed_creature.ops, **common))
    for full_iterations in (0, 1):
        guided = errors(zo.zoomout(*start, ops_source, posed_creature.ops, **common, features=features,
                                         feature_weight=2.0, full_iterations=full_iterations))
        print(f"full_iterations {full_iterations}: plain {plain}, with features {guided}")
        assert min(plain) > 0.3 and max(guided) < 0.02, full_iterations  # unit-area creature


def test_nearest_candidates_equal_brute_force():
    rng = np.random.default_rng(7)
    query, database = rng.standard_normal((300, 9)), rng.standard_normal((500, 9))
    indices, distances = nearest.nearest_candidates(query, database, 6)
    exact = ((query[:, None, :] - database[None, :, :]) ** 2).sum(axis=2)
    np.testing.assert_array_equal(indices, np.argsort(exact, axis=1)[:, :6])
    np.testing.assert_allclose(distances, np.sort(exact, axis=1)[:, :6], rtol=1e-5, atol=1e-5)
    assert nearest.nearest_candidates(query, database[:4], 6)[0].shape == (300, 4)  # never more than the database


def test_sinkhorn_soft_map_is_row_stochastic_and_spreads_over_the_database():
    rng = np.random.default_rng(8)
    database = rng.standard_normal((200, 5))
    # 300 queries near only 40 of the database rows: nearest neighbours pile onto those 40
    query = database[rng.integers(0, 40, 300)] + 0.3 * rng.standard_normal((300, 5))
    column_mass = {}
    for iterations in (0, 30):
        soft = nearest.sinkhorn_soft_map(query, database, iterations=iterations, epsilon=0.5)
        assert soft.shape == (300, 200) and soft.nnz == 300 * nearest.SINKHORN_CANDIDATES
        assert soft.min() >= 0
        np.testing.assert_allclose(np.asarray(soft.sum(axis=1)).ravel(), 1.0, atol=1e-12)
        column_mass[iterations] = np.asarray(soft.sum(axis=0)).ravel()
    # balanced columns (each near the uniform 300 / 200): nearly every database row takes half of that or more,
    # against a minority under the plain softmax, whose heaviest rows take several times as much
    uniform = 300 / 200
    print({iterations: ((mass > 0.5 * uniform).mean(), mass.max() / uniform) for iterations, mass in column_mass.items()})
    assert (column_mass[30] > 0.5 * uniform).mean() > 0.95 > 0.6 > (column_mass[0] > 0.5 * uniform).mean()
    assert column_mass[30].max() < 1.5 * uniform < 3 * uniform < column_mass[0].max()


def test_sinkhorn_soft_map_of_exact_hits_is_the_nearest_neighbour_map():
    database = np.random.default_rng(9).standard_normal((50, 4))
    order = np.random.default_rng(10).permutation(50)
    soft = nearest.sinkhorn_soft_map(database[order], database)
    np.testing.assert_array_equal(soft.toarray(), np.eye(50)[order])


def test_soft_zoomout_keeps_the_identity(creature):
    vertices, _, ops = creature
    identity = np.arange(ops.n_vertices)
    start = initial_maps(identity, identity, ops, ops, 20)
    p2p_TS, p2p_ST, C = zo.zoomout(*start, ops, ops, cells_source=cells_of(vertices),
                                         cells_target=cells_of(vertices), k_end=60, soft_maps=True)
    np.testing.assert_array_equal(p2p_TS, identity)
    np.testing.assert_array_equal(p2p_ST, identity)
    np.testing.assert_allclose(C, np.eye(60), atol=1e-4)


@pytest.mark.parametrize("k_start, noise", [(10, 0.0), (20, 0.3)])
def test_soft_maps_make_the_sampled_stage_more_precise(creature, posed_creature, creature_geodesics, k_start, noise):
    """From the true map's small C (or a map with 30 % of its matches anywhere), ZoomOut's sampled stage ends nearer
    the truth when C is fitted to soft maps than to nearest neighbours (the pile-up of hard maps drags C)."""
    vertices, _, ops_source = creature
    n = ops_source.n_vertices
    rng = np.random.default_rng(4)
    truth_TS = posed_creature.p2p_TS
    noisy_TS, noisy_ST = truth_TS.copy(), np.argsort(truth_TS)
    for noisy in (noisy_TS, noisy_ST):
        replaced = rng.random(n) < noise
        noisy[replaced] = rng.integers(0, n, replaced.sum())
    start = initial_maps(noisy_TS, noisy_ST, ops_source, posed_creature.ops, k_start)
    errors = {}
    for soft in (False, True):
        p2p_TS, _, _ = zo.zoomout(*start, ops_source, posed_creature.ops, cells_source=cells_of(vertices),
                                        cells_target=cells_of(posed_creature.vertices), k_end=60, full_iterations=0,
                                        soft_maps=soft)
        errors[soft] = creature_geodesics[p2p_TS, truth_TS].mean()
    print(f"sampled stage from C of size {k_start}: hard {errors[False]:.4f}, soft {errors[True]:.4f}")
    assert errors[True] < 0.9 * errors[False]


def test_orientation_aware_zoomout_keeps_the_identity(creature):
    vertices, _, ops = creature
    identity = np.arange(ops.n_vertices)
    fields = recovery.field_embeddings(np.eye(20, dtype=complex), ops, ops)
    start = initial_maps(identity, identity, ops, ops, 20)
    p2p_TS, p2p_ST, _ = zo.zoomout(*start, ops, ops, cells_source=cells_of(vertices),
                                         cells_target=cells_of(vertices),
                                         k_end=60, fields_TS=fields, fields_ST=fields)
    assert (p2p_TS == identity).mean() > 0.99 and (p2p_ST == identity).mean() > 0.99


def test_orientation_aware_zoomout_is_not_worse_than_plain_zoomout(creature_rest_pose, creature, posed_creature, creature_geodesics):
    """ZoomOut from the descriptor maps of the posed creature: with the Q field embeddings in its queries it
    must not end with more left-right flips or a larger error than plain ZoomOut from the same C."""
    vertices, _, ops_source = creature
    ops_target = posed_creature.ops
    C_ST, Q_ST = descriptor_maps(ops_source, ops_target)
    C_TS, Q_TS = descriptor_maps(ops_target, ops_source)
    common = dict(cells_source=cells_of(vertices), cells_target=cells_of(posed_creature.vertices), k_end=60)
    plain = zo.zoomout(C_ST, C_TS, ops_source, ops_target, **common)[0]
    aware = zo.zoomout(
        C_ST, C_TS, ops_source, ops_target, **common, fields_TS=recovery.field_embeddings(Q_ST, ops_source, ops_target),
        fields_ST=recovery.field_embeddings(Q_TS, ops_target, ops_source),
    )[0]
    symmetry = mirror_correspondence(creature_rest_pose[0])
    plain_flips, plain_error = flip_rate_and_error(plain, posed_creature, creature_geodesics, symmetry)
    aware_flips, aware_error = flip_rate_and_error(aware, posed_creature, creature_geodesics, symmetry)
    print(f"plain {plain_flips:.3f} flipped / {plain_error:.4f}; aware {aware_flips:.3f} / {aware_error:.4f}")
    assert aware_flips <= plain_flips + 0.02
    assert aware_error <= 1.2 * plain_error


def test_zoomout_can_be_cancelled(creature):
    vertices, _, ops = creature
    identity = np.arange(ops.n_vertices)
    with pytest.raises(MatchCancelled):
        zo.zoomout(*initial_maps(identity, identity, ops, ops, 20), ops, ops, cells_source=cells_of(vertices),
                         cells_target=cells_of(vertices), should_stop=lambda: True)


def test_leading_column_least_squares_match_lstsq_for_every_size():
    from matcher.refine.zoomout import _LeadingColumnsLeastSquares

    rng = np.random.default_rng(3)
    matrix = rng.normal(size=(200, 40))
    rhs = rng.normal(size=(200, 7))
    solver = _LeadingColumnsLeastSquares(matrix)
    for k in (1, 5, 17, 40):
        np.testing.assert_allclose(solver.solve(k, rhs), np.linalg.lstsq(matrix[:, :k], rhs, rcond=None)[0], atol=1e-10)
    # a repeated column makes the larger blocks rank-deficient: those fall back to lstsq (minimum-norm answer)
    matrix[:, 30] = matrix[:, 2]
    solver = _LeadingColumnsLeastSquares(matrix)
    assert solver.full_rank_up_to == 30
    np.testing.assert_allclose(solver.solve(35, rhs), np.linalg.lstsq(matrix[:, :35], rhs, rcond=None)[0], atol=1e-10)
    np.testing.assert_allclose(solver.solve(30, rhs), np.linalg.lstsq(matrix[:, :30], rhs, rcond=None)[0], atol=1e-10)
