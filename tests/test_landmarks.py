"""Tests of landmark pairs: the file format and its errors (matcher.io.landmarks) and the spectral tools
(matcher.spectral.landmarks: kernel-map descriptor columns, pinning, ZoomOut fit rows, agreement, farthest-point
ground-truth landmarks), the latter on the synthetic creature pair (A in the rest pose, left-right symmetric; B posed
and meshed independently; exact ground truth and its mirror image)."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from matcher.benchmark.synthetic import make_creature_pair
from matcher.geometry.mesh import mesh_from_arrays
from matcher.geometry.operators import compute_operators
from matcher.io.landmarks import (
    LANDMARK_HEADER,
    LandmarkError,
    LandmarkFileError,
    landmarks_to_internal,
    read_landmarks,
    validate_landmarks,
    write_landmarks,
)
from matcher.spectral import descriptors, fmap
from matcher.spectral import landmarks as lm
from matcher.spectral.confidence import vertex_areas

N_SOURCE, N_TARGET = 50, 40


def nearest(query: np.ndarray, database: np.ndarray) -> np.ndarray:
    """For each row of ``query`` the index of the nearest row of ``database``."""
    return cKDTree(database).query(query)[1].astype(np.int64)


# ----------------------------------------------------------------------------- files


def write(tmp_path, text: str, name: str = "landmarks.txt"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def read_error(path, n_source=N_SOURCE, n_target=N_TARGET) -> str:
    with pytest.raises(LandmarkFileError) as caught:
        read_landmarks(path, n_source, n_target)
    message = str(caught.value)
    assert "\n" not in message and message.startswith(f"{path}: ")
    return message


def test_reads_the_viewer_export(tmp_path):
    path = write(tmp_path, f"{LANDMARK_HEADER}\n12 30\n\n0 0\n49 39  # tail tip\n")
    pairs = read_landmarks(path, N_SOURCE, N_TARGET)
    assert pairs.dtype == np.int64 and pairs.tolist() == [[12, 30], [0, 0], [49, 39]]


def test_reads_the_viewer_csv_export(tmp_path):
    text = ("number,picked_on,source_vertex,target_vertex,source_x,source_y,source_z,target_x,target_y,target_z,error\n"
            "1,source,7,3,0.1,0.2,0.3,0.4,0.5,0.6,\n2,target,8,9,,,,,,,0.01\n")
    assert read_landmarks(write(tmp_path, text, "picks.csv"), N_SOURCE, N_TARGET).tolist() == [[7, 3], [8, 9]]


def test_round_trip(tmp_path):
    pairs = [(3, 5), (10, 0), (49, 39)]
    path = write_landmarks(tmp_path / "out.txt", pairs, N_SOURCE, N_TARGET, comment="source: a.off")
    text = path.read_text()
    assert text.splitlines()[0] == LANDMARK_HEADER
    assert read_landmarks(path, N_SOURCE, N_TARGET).tolist() == [list(p) for p in pairs]


def test_same_pair_twice_is_kept_once(tmp_path):
    path = write(tmp_path, "1 2\n3 4\n1 2\n")
    assert read_landmarks(path, N_SOURCE, N_TARGET).tolist() == [[1, 2], [3, 4]]


@pytest.mark.parametrize(
    "text, expected",
    [
        ("1 2\n3 x4\n", "line 2: 'x4' is not an integer vertex id"),
        ("1 2\n3.5 4\n", "line 2: '3.5' is not an integer vertex id"),
        ("# corrview landmarks\n1 2 3\n", "line 2: expected two vertex ids"),
        ("1\n", "line 1: expected two vertex ids 'source_vertex target_vertex', found 1 values"),
        ("1 2\n3 -1\n", "line 2: negative target vertex id -1 (a pick without a partner?)"),
        ("1 2\n7 40\n", "line 2: target vertex 40 is out of range for the target mesh with 40 vertices (valid 0..39)"),
        ("1 2\n1 3\n", "line 2: source vertex 1 is paired with target 3 here but with target 2 at line 1"),
        ("1 2\n4 2\n", "line 2: target vertex 2 is paired with source 4 here but with source 1 at line 1"),
        ("", "empty file"),
        ("  \n\n", "empty file"),
        (f"{LANDMARK_HEADER}\n# nothing else\n", "contains no landmark pairs"),
    ],
)
def test_bad_files_say_what_is_wrong(tmp_path, text, expected):
    assert expected in read_error(write(tmp_path, text))


def test_swapped_columns_are_detected(tmp_path):
    # source ids up to 39 and target ids up to 49 fit only with the columns the other way round
    message = read_error(write(tmp_path, "39 45\n2 3\n"))
    assert "line 1: target vertex 45 is out of range" in message
    assert "looks like target/source columns swapped" in message


def test_one_based_file_is_detected(tmp_path):
    message = read_error(write(tmp_path, "1 1\n50 40\n20 10\n"))
    assert "line 2: source vertex 50 is out of range" in message and "looks 1-based" in message


def test_out_of_range_without_a_diagnosis(tmp_path):
    message = read_error(write(tmp_path, "0 0\n1000 3\n"))
    assert "line 2: source vertex 1000 is out of range" in message
    assert "swapped" not in message and "1-based" not in message


def test_missing_file_and_folder(tmp_path):
    assert "no such file" in read_error(tmp_path / "missing.txt")
    assert "is a folder" in read_error(tmp_path)


def test_csv_without_the_columns(tmp_path):
    assert "source_vertex and target_vertex" in read_error(write(tmp_path, "a,b\n1,2\n", "bad.csv"))


def test_validate_landmarks_for_the_python_api():
    assert validate_landmarks([(1, 2), (3, 4), (1, 2)], N_SOURCE, N_TARGET).tolist() == [[1, 2], [3, 4]]
    assert validate_landmarks(np.array([[1.0, 2.0]]), N_SOURCE, N_TARGET).tolist() == [[1, 2]]
    assert validate_landmarks([], N_SOURCE, N_TARGET).shape == (0, 2)
    cases = [
        ([(1, 2, 3)], "pairs, got an array of shape (1, 3)"),
        ([(1, 2), (3,)], "pairs"),
        ([(1.5, 2)], "landmark 0: vertex ids must be integers"),
        ([("a", 2)], "must be integers"),
        ([(1, 2), (60, 3)], "landmark 1: source vertex 60 is out of range"),
        ([(2, 45)], "looks like target/source columns swapped"),
        ([(1, 2), (1, 5)], "landmark 1: source vertex 1 is paired with target 5 here but with target 2 at landmark 0"),
        ("landmarks.txt", "read a landmark file with read_landmarks"),
    ]
    for pairs, expected in cases:
        with pytest.raises(LandmarkError) as caught:
            validate_landmarks(pairs, N_SOURCE, N_TARGET)
        assert expected in str(caught.value), (pairs, str(caught.value))


def test_nothing_is_written_on_error(tmp_path):
    path = tmp_path / "out.txt"
    with pytest.raises(LandmarkError, match="out of range"):
        write_landmarks(path, [(1, 2), (99, 3)], N_SOURCE, N_TARGET)
    with pytest.raises(LandmarkError, match="no landmark pairs"):
        write_landmarks(path, [], N_SOURCE, N_TARGET)
    assert not path.exists() and list(tmp_path.iterdir()) == []
    path.write_text("old\n")
    with pytest.raises(LandmarkError):
        write_landmarks(path, [(1, 2), (1, 3)], N_SOURCE, N_TARGET)
    assert path.read_text() == "old\n"


# ----------------------------------------------------------------------------- spectral tools


@pytest.fixture(scope="module")
def creature():
    """The synthetic pair with its operators (k = 60), WKS descriptors and the ground truth in internal ids."""
    pair = make_creature_pair(1200, 1300, seed=3)
    mesh_a = mesh_from_arrays(pair.vertices_a, pair.faces_a, name="a")
    mesh_b = mesh_from_arrays(pair.vertices_b, pair.faces_b, name="b")
    ops_a = compute_operators(mesh_a.vertices, mesh_a.faces, k=60, k_conn=20, use_cache=False)
    ops_b = compute_operators(mesh_b.vertices, mesh_b.faces, k=60, k_conn=20, use_cache=False)
    gt = mesh_b.to_internal[pair.gt_ab[mesh_a.input_ids]]  # (n_A,) internal
    mirror = mesh_b.to_internal[pair.gt_ab_mirror[mesh_a.input_ids]]
    return dict(pair=pair, meshes=(mesh_a, mesh_b), ops=(ops_a, ops_b), gt=gt, mirror=mirror,
                wks=tuple(descriptors.wks(o.evals, o.evecs, o.mass) for o in (ops_a, ops_b)))


def test_descriptor_shapes_and_normalisation(creature):
    ops_a, ops_b = creature["ops"]
    landmarks = np.array([[0, creature["gt"][0]], [500, creature["gt"][500]]])
    scales = lm.kernel_scales(ops_a, ops_b, n_times=3, n_energies=2)
    for kind, m in (("heat", 3), ("wave", 2), ("both", 5)):
        columns = lm.landmark_descriptors(ops_a, landmarks[:, 0], scales, kind=kind)
        assert columns.shape == (ops_a.n_vertices, 2 * m)
        assert np.allclose(np.sum(ops_a.mass[:, None] * columns**2, axis=0), 1.0)
    heat = lm.landmark_descriptors(ops_a, landmarks[:, 0], scales, kind="heat")
    # the most local heat kernel map peaks at (or next to) its landmark
    vertices = creature["meshes"][0].vertices
    assert np.linalg.norm(vertices[heat[:, 0].argmax()] - vertices[landmarks[0, 0]]) < 0.05
    features_a, features_b = lm.with_landmark_columns(*creature["wks"], ops_a, ops_b, landmarks, weight=2.0)
    assert features_a.shape == (ops_a.n_vertices, 100 + 2 * 8) and features_b.shape == (ops_b.n_vertices, 116)
    # the block is scaled to twice the WKS column norm (1)
    assert np.allclose(np.sum(ops_a.mass[:, None] * features_a[:, 100:] ** 2, axis=0), 4.0)
    unchanged = lm.with_landmark_columns(*creature["wks"], ops_a, ops_b, np.zeros((0, 2), np.int64))
    assert unchanged[0] is creature["wks"][0]
    with pytest.raises(ValueError, match="kind"):
        lm.landmark_descriptors(ops_a, [0], scales, kind="sound")
    with pytest.raises(ValueError, match="must lie in"):
        lm.landmark_descriptor_pair(ops_a, ops_b, np.array([[ops_a.n_vertices, 0]]))


def errors_of(creature, p2p_AB):
    """(mean Euclidean error against the ground truth, against the mirrored one) in B's rest pose."""
    pair, mesh_b = creature["pair"], creature["meshes"][1]
    rest = pair.vertices_b_rest[mesh_b.input_ids]
    return (float(np.linalg.norm(rest[p2p_AB] - rest[creature["gt"]], axis=1).mean()),
            float(np.linalg.norm(rest[p2p_AB] - rest[creature["mirror"]], axis=1).mean()))


def side_landmark(creature, mirrored: bool) -> np.ndarray:
    """One landmark on a side-specific point of A (the vertex farthest to the side), with its true or mirrored
    partner on B."""
    mesh_a = creature["meshes"][0]
    side = int(np.argmax(np.abs(mesh_a.vertices[:, 0])))
    return np.array([[side, (creature["mirror"] if mirrored else creature["gt"])[side]]])


def c_only_map(creature, landmarks, weight=3.0):
    ops_a, ops_b = creature["ops"]
    features_a, features_b = lm.with_landmark_columns(*creature["wks"], ops_a, ops_b, landmarks, weight=weight)
    k = 30
    coefficients = [o.spectral_coefficients(f, k) for o, f in ((ops_a, features_a), (ops_b, features_b))]
    C_TS = fmap.solve_functional_map(coefficients[1], coefficients[0], ops_b.evals[:k], ops_a.evals[:k], mu=30.0)
    C_ST = fmap.solve_functional_map(coefficients[0], coefficients[1], ops_a.evals[:k], ops_b.evals[:k], mu=30.0)
    return C_ST, nearest(ops_a.evecs[:, :k] @ C_TS, ops_b.evecs[:, :k])  # (C_ST, p2p_AB)


def test_landmark_columns_make_C_map_a_kernel_to_its_partners(creature):
    ops_a, ops_b = creature["ops"]
    landmarks = side_landmark(creature, mirrored=False)
    scales = lm.kernel_scales(ops_a, ops_b)
    kernel_a, kernel_b = (lm.landmark_descriptors(o, ids, scales) for o, ids in
                          ((ops_a, landmarks[:, 0]), (ops_b, landmarks[:, 1])))
    k = 30
    a, b = ops_a.spectral_coefficients(kernel_a, k), ops_b.spectral_coefficients(kernel_b, k)

    def residual(C_ST):
        return float(np.linalg.norm(C_ST @ a - b) / np.linalg.norm(b))

    without = residual(c_only_map(creature, np.zeros((0, 2), np.int64))[0])
    with_landmark = residual(c_only_map(creature, landmarks)[0])
    assert with_landmark < 0.5 * without, (without, with_landmark)


@pytest.mark.parametrize("mirrored", [False, True])
def test_one_landmark_decides_the_orientation(creature, mirrored):
    """WKS descriptors cannot tell left from right; one side-specific landmark makes C pick its side: the map
    follows the landmark's partner, the true one or the mirrored one."""
    _, p2p_AB = c_only_map(creature, side_landmark(creature, mirrored))
    direct, mirror = errors_of(creature, p2p_AB)
    chosen, other = (mirror, direct) if mirrored else (direct, mirror)
    assert chosen < 0.6 * other, (direct, mirror)


def test_pin_sets_landmarks_on_their_partners():
    p2p_TS = np.array([0, 0, 1, 1, 2])
    landmarks = np.array([[2, 0], [1, 4]])
    pinned = lm.pin(p2p_TS, landmarks)
    assert pinned.tolist() == [2, 0, 1, 1, 1] and p2p_TS.tolist() == [0, 0, 1, 1, 2]
    p2p_ST = np.array([4, 4, 4])
    assert lm.pin_source_to_target(p2p_ST, landmarks).tolist() == [4, 4, 0]
    with pytest.raises(ValueError, match="must lie in"):
        lm.pin(p2p_TS, np.array([[0, 5]]))
    with pytest.raises(ValueError, match="integer array"):
        lm.pin(p2p_TS, np.array([[0.0, 1.0]]))


def test_fit_rows_hold_a_landmark(creature):
    """The pullback projection of a mirrored map, with heavy landmark rows of the true landmark, sends the
    landmark's eigenfunction row where the landmark says; without them it follows the mirrored map."""
    ops_a, ops_b = creature["ops"]
    landmarks = side_landmark(creature, mirrored=False)
    mirrored_TS = nearest(creature["pair"].vertices_b_rest[creature["meshes"][1].input_ids],
                               creature["pair"].vertices_a[creature["meshes"][0].input_ids] * [-1, 1, 1])
    k = 20
    target_row = ops_b.evecs[landmarks[0, 1], :k]
    wanted = ops_a.evecs[landmarks[0, 0], :k]
    results = []
    for weight in (0.0, 10.0):
        C = lm.fmap_from_pointmap_with_landmarks(mirrored_TS, ops_a, ops_b, k, k, landmarks, weight=weight)
        results.append(np.linalg.norm(target_row @ C - wanted) / np.linalg.norm(wanted))
    assert results[1] < 0.5 * results[0], results
    rows_t, rows_s = lm.landmark_fit_rows(ops_a, ops_b, landmarks, k, k)
    assert rows_t.shape == (len(lm.FIT_ROW_TIMES), k) and rows_s.shape == (len(lm.FIT_ROW_TIMES), k)
    basis = ops_b.evecs[:200, :k]
    images = ops_a.evecs[mirrored_TS[:200], :k]
    C_rows = lm.fit_with_landmark_rows(basis, images, rows_t, rows_s, weight=1.0)
    assert C_rows.shape == (k, k)
    assert np.allclose(lm.fit_with_landmark_rows(basis, images, rows_t, rows_s, weight=0.0),
                       np.linalg.lstsq(basis, images, rcond=None)[0])


def test_zoomout_fit_with_rows_on_the_cached_qr_is_the_full_least_squares(creature):
    """ZoomOut's fits with landmark rows reuse the QR of the sampled basis (a (k + R, k) problem per size): the same
    C as the (m + R, k) least squares of fit_with_landmark_rows, up to rounding, at every leading size k."""
    from matcher.refine.zoomout import _LeadingColumnsLeastSquares

    ops_a, ops_b = creature["ops"]
    landmarks = np.concatenate([side_landmark(creature, mirrored=False),
                                np.stack([np.arange(0, 1000, 250), creature["gt"][np.arange(0, 1000, 250)]], 1)])
    rng = np.random.default_rng(0)
    samples = rng.choice(ops_b.n_vertices, 300, replace=False)
    basis = ops_b.evecs[samples, :60]
    images = ops_a.evecs[rng.integers(0, ops_a.n_vertices, 300), :60]
    fit = _LeadingColumnsLeastSquares(basis)
    for k in (10, 35, 60):
        rows_t, rows_s = lm.landmark_fit_rows(ops_a, ops_b, landmarks, k, k)
        full = lm.fit_with_landmark_rows(basis[:, :k], images[:, :k], rows_t, rows_s, lm.DEFAULT_ROW_WEIGHT)
        reduced = fit.solve_with_rows(k, images[:, :k], rows_t, rows_s, lm.DEFAULT_ROW_WEIGHT)
        assert np.allclose(reduced, full, rtol=0, atol=1e-10 * np.abs(full).max())
        assert np.allclose(fit.solve_with_rows(k, images[:, :k], rows_t, rows_s, 0.0), fit.solve(k, images[:, :k]))
    fit.full_rank_up_to = 20   # a rank-deficient basis: the full least squares
    rows_t, rows_s = lm.landmark_fit_rows(ops_a, ops_b, landmarks, 35, 35)
    assert np.array_equal(fit.solve_with_rows(35, images[:, :35], rows_t, rows_s, 0.5),
                          lm.fit_with_landmark_rows(basis[:, :35], images[:, :35], rows_t, rows_s, 0.5))


def test_agreement_tells_a_kept_landmark_from_a_broken_one(creature):
    mesh_a, mesh_b = creature["meshes"]
    landmarks = side_landmark(creature, mirrored=False)
    gt = creature["gt"]
    kept = lm.landmark_agreement(gt, landmarks, mesh_b.vertices, mesh_b.faces)
    broken = lm.landmark_agreement(creature["mirror"], landmarks, mesh_b.vertices, mesh_b.faces)
    assert kept < 0.02 < lm.KEEPS_LANDMARKS_BELOW < broken
    euclidean = lm.landmark_distances(creature["mirror"], landmarks, mesh_b.vertices, mesh_b.faces, geodesic=False)
    assert 0 < euclidean[0] <= broken + 1e-9
    check = lm.LandmarkCheck(landmarks, mesh_a.vertices, mesh_a.faces, mesh_b.vertices, mesh_b.faces)
    inverse = nearest(mesh_b.vertices, mesh_b.vertices[gt])  # p2p_TS: the A vertex whose match is nearest
    assert check(gt, inverse) < lm.KEEPS_LANDMARKS_BELOW
    assert check.keeps(gt, inverse) and not check.keeps(creature["mirror"], inverse)
    # pinning the landmark hides nothing: the one-ring of a pinned broken map still lands on the wrong side
    pinned_broken = lm.pin_source_to_target(creature["mirror"], landmarks)
    assert lm.landmark_agreement(pinned_broken, landmarks, mesh_b.vertices, mesh_b.faces) == 0.0
    assert lm.landmark_agreement(pinned_broken, landmarks, mesh_b.vertices, mesh_b.faces,
                                 faces_source=mesh_a.faces) > lm.KEEPS_LANDMARKS_BELOW
    assert not check.keeps(pinned_broken, lm.pin(inverse, landmarks))
    # the consistent-looking but broken candidate loses against the worse-scored one that keeps the landmarks
    assert check.preferred([(creature["mirror"], inverse, 0.01), (gt, inverse, 0.5)]) == 1
    assert lm.LandmarkCheck(np.zeros((0, 2), np.int64), mesh_a.vertices, mesh_a.faces, mesh_b.vertices,
                            mesh_b.faces)(gt, inverse) == 0.0


def test_farthest_point_landmarks_are_deterministic_and_spread(creature):
    mesh_a = creature["meshes"][0]
    gt_pairs = np.stack([np.arange(mesh_a.n_vertices), creature["gt"]], axis=1)
    first = lm.farthest_point_landmarks(mesh_a.vertices, gt_pairs, 10, seed=0)
    assert first.shape == (10, 2) and first.dtype == np.int64
    assert np.array_equal(first, lm.farthest_point_landmarks(mesh_a.vertices, gt_pairs, 10, seed=0))
    assert not np.array_equal(first, lm.farthest_point_landmarks(mesh_a.vertices, gt_pairs, 10, seed=1))
    assert np.array_equal(first[:5], lm.farthest_point_landmarks(mesh_a.vertices, gt_pairs, 5, seed=0))
    # every chosen row is a ground-truth pair
    assert all(creature["gt"][i] == j for i, j in first)
    # spread: the closest two landmarks are farther apart than those of random picks of the same size, on average
    points = mesh_a.vertices[first[:, 0]]
    spread = min(np.linalg.norm(points[a] - points[b]) for a in range(10) for b in range(a))
    rng = np.random.default_rng(0)
    random_spreads = []
    for _ in range(20):
        pick = mesh_a.vertices[rng.choice(mesh_a.n_vertices, 10, replace=False)]
        random_spreads.append(min(np.linalg.norm(pick[a] - pick[b]) for a in range(10) for b in range(a)))
    assert spread > 2 * np.mean(random_spreads)
    # a source vertex listed twice counts once, with its first target
    doubled = np.concatenate([gt_pairs, np.stack([np.arange(5), np.full(5, -7)], 1)])
    everything = lm.farthest_point_landmarks(mesh_a.vertices, doubled, mesh_a.n_vertices)
    assert sorted(everything[:, 0]) == list(range(mesh_a.n_vertices))
    assert np.array_equal(everything[:, 1], creature["gt"][everything[:, 0]])
    assert lm.farthest_point_landmarks(mesh_a.vertices, gt_pairs, 0).shape == (0, 2)
    with pytest.raises(ValueError, match="distinct source vertices"):
        lm.farthest_point_landmarks(mesh_a.vertices, gt_pairs[:3], 4)


def test_suggested_landmark_sits_where_the_round_trip_fails(creature):
    """suggest_landmark (the viewer's Suggest Next Landmark and evaluate --landmark-placement suggested): the source
    vertex whose neighbourhood's round trip lands farthest, away from those placed, among the allowed ones."""
    mesh_a = creature["meshes"][0]
    vertices, faces = mesh_a.vertices, mesh_a.faces
    n = mesh_a.n_vertices
    identity = np.arange(n)
    assert lm.suggest_landmark(vertices, faces, identity, identity) is None   # every round trip comes back
    assert lm.suggest_landmark(vertices, faces, identity, identity, min_distance=-np.inf) is not None
    # the front (largest x) sent to the back (smallest x) and returned as is: the round trip fails there
    broken = vertices[:, 0] > np.quantile(vertices[:, 0], 0.9)
    far_end = int(np.argmin(vertices[:, 0]))
    p2p = identity.copy()
    p2p[broken] = far_end
    scores = lm.suggestion_scores(vertices, faces, p2p, identity)
    assert scores.shape == (n,) and scores[broken].mean() > 10 * max(scores[~broken].mean(), 1e-6)
    suggested = lm.suggest_landmark(vertices, faces, p2p, identity)
    assert broken[suggested] and suggested == int(np.argmax(scores))
    # the next one keeps its distance from the first (x sqrt(area))
    following = lm.suggest_landmark(vertices, faces, p2p, identity, placed=[suggested], keep_away=0.05)
    scale = np.sqrt(vertex_areas(vertices, faces).sum())
    assert np.linalg.norm(vertices[following] - vertices[suggested]) / scale >= 0.05
    # only the allowed vertices (those with ground truth in a benchmark) are suggested
    allowed = np.flatnonzero(~broken)[::7]
    assert lm.suggest_landmark(vertices, faces, p2p, identity, allowed=allowed, min_distance=-np.inf) in set(allowed)
    assert lm.suggest_landmark(vertices, faces, p2p, identity, allowed=[], min_distance=-np.inf) is None
    with pytest.raises(ValueError, match="must lie in"):
        lm.suggest_landmark(vertices, faces, p2p, identity, placed=[n])


def test_landmarks_to_internal_on_a_repaired_mesh(creature):
    mesh_a, mesh_b = creature["meshes"]
    pairs = np.array([[0, 1], [5, 7]])
    internal = landmarks_to_internal(pairs, mesh_a, mesh_b)
    assert internal.tolist() == [[mesh_a.to_internal[0], mesh_b.to_internal[1]],
                                 [mesh_a.to_internal[5], mesh_b.to_internal[7]]]


def test_geodesic_coordinates(creature):
    mesh_a, mesh_b = creature["meshes"]
    landmarks = side_landmark(creature, mirrored=False)
    coordinates = lm.geodesic_coordinates(mesh_a.vertices, mesh_a.faces, landmarks[:, 0])
    assert coordinates.shape == (mesh_a.n_vertices, 1) and coordinates[landmarks[0, 0], 0] < 1e-6
    # the posed copy keeps them (nearly an isometry): the coordinate of each vertex of A and of its match on B agree
    on_b = lm.geodesic_coordinates(mesh_b.vertices, mesh_b.faces, landmarks[:, 1])[creature["gt"], 0]
    assert np.mean(np.abs(on_b - coordinates[:, 0])) < 0.1 * coordinates.mean()
    features = np.ones((mesh_a.n_vertices, 3)), np.ones((mesh_b.n_vertices, 3))
    joined_a, joined_b = lm.with_landmark_coordinates(*features, mesh_a.vertices, mesh_a.faces, mesh_b.vertices,
                                                      mesh_b.faces, landmarks, weight=2.0)
    assert joined_a.shape == (mesh_a.n_vertices, 4) and joined_b.shape == (mesh_b.n_vertices, 4)
    assert np.allclose(np.linalg.norm(joined_a[:, :3], axis=1), 1.0)


# ----------------------------------------------------------------------------- match(landmarks=...), the CLI

SAMPLES = Path(__file__).resolve().parents[1] / "resources" / "samples"


@pytest.fixture(scope="module")
def sample_pair(tmp_path_factory):
    """The bundled sample pair (creature_a -> creature_b), its ground truth and mirrored ground truth, and the
    landmark on the source vertex farthest to the side with its true and its mirrored partner (user ids)."""
    import os

    from matcher import load_mesh
    from matcher.io.correspondence_io import read_vts

    os.environ["CORRVIEW_CACHE"] = str(tmp_path_factory.mktemp("operator-cache"))
    source, target = load_mesh(SAMPLES / "creature_a.off"), load_mesh(SAMPLES / "creature_b.off")
    vts_source, vts_target = read_vts(SAMPLES / "creature_a.vts"), read_vts(SAMPLES / "creature_b.vts")
    sym_source = read_vts(SAMPLES / "creature_a.sym.vts")
    side = int(np.argmax(np.abs(source.input_vertices[:, 0])))
    true_partner = int(vts_target[np.flatnonzero(vts_source == side)[0]])
    mirrored_partner = int(vts_target[np.flatnonzero(sym_source == side)[0]])
    yield SimpleNamespace(source=source, target=target, vts_source=vts_source, vts_target=vts_target,
                          sym_source=sym_source, true=[(side, true_partner)], mirrored=[(side, mirrored_partner)])
    os.environ.pop("CORRVIEW_CACHE", None)


def mean_distance(pair, source_to_target, vts_source) -> float:
    """Mean Euclidean distance on the target between where the map sends the ground-truth points and where they
    belong (``vts_source``: the direct or the mirrored ground truth)."""
    points = pair.target.input_vertices
    return float(np.linalg.norm(points[source_to_target[vts_source]] - points[pair.vts_target], axis=1).mean())


# the WKS path made blind to left and right: C alone (no Q), no orientation operator terms, no orientation retry
BLIND_WKS = dict(features="descriptors", recovery="c")


def blind_tuning():
    import dataclasses

    from matcher.pipeline.tuning import TUNING

    return dataclasses.replace(TUNING, descriptor_orientation_weight=0.0, descriptor_retry_below=-2.0)


def test_one_landmark_turns_a_flipped_match_into_an_unflipped_one(sample_pair):
    from matcher import match
    from matcher.pipeline.trace import LANDMARKS

    plain = match(sample_pair.source, sample_pair.target, tuning=blind_tuning(), **BLIND_WKS)
    assert plain.orientation < 0  # flipped: nearer the mirrored ground truth than the direct one
    assert mean_distance(sample_pair, plain.source_to_target, sample_pair.sym_source) < 0.5 * mean_distance(
        sample_pair, plain.source_to_target, sample_pair.vts_source)
    assert len(plain.landmarks) == 0 and not any(d.step == LANDMARKS for d in plain.trace.decisions)

    steered = match(sample_pair.source, sample_pair.target, tuning=blind_tuning(), landmarks=sample_pair.true,
                    **BLIND_WKS)
    assert steered.orientation > 0.9
    direct = mean_distance(sample_pair, steered.source_to_target, sample_pair.vts_source)
    assert direct < 0.2 * mean_distance(sample_pair, steered.source_to_target, sample_pair.sym_source)
    assert direct < 0.2 * mean_distance(sample_pair, plain.source_to_target, sample_pair.vts_source)
    (source_vertex, target_vertex), = sample_pair.true
    assert steered.source_to_target[source_vertex] == target_vertex  # pinned
    assert steered.target_to_source[target_vertex] == source_vertex
    assert steered.landmarks.tolist() == [[source_vertex, target_vertex]]
    verdict = [d for d in steered.trace.decisions if d.step == LANDMARKS][-1]
    assert verdict.outcome == "kept" and "landmark agreement" in verdict.reason


def test_without_landmarks_the_plan_is_unchanged_and_with_them_the_wks_candidate_always_runs():
    from matcher import MatchOptions
    from matcher.pipeline.plan import plan_match
    from matcher.pipeline.tuning import TUNING

    config = {"fmap_mu": 1.0, "complex_fmap_mu": 1.0}

    def planned(landmarks, **options):
        return plan_match(MatchOptions(**options), feature_source="learned", n_source=5000, n_target=5000,
                          network_config=config, landmarks=landmarks)

    assert planned(0) == plan_match(MatchOptions(), feature_source="learned", n_source=5000, n_target=5000,
                                    network_config=config)
    assert planned(0).primary.landmark_weight == 0 and planned(0, fast=True).wks_check is None
    for options in ({}, {"fast": True}, {"wks_check": False}):
        plan = planned(3, **options)
        assert plan.landmarks == 3 and plan.wks_check is not None
        for cset in plan.candidate_sets:
            assert cset.landmark_weight == TUNING.landmark_column_weight
            assert cset.landmark_row_weight == TUNING.landmark_row_weight
    assert not planned(3, fast=True).fuse and planned(3).fuse
    with pytest.raises(ValueError, match="landmarks"):
        planned(-1)


@pytest.mark.parametrize("landmarks, message", [
    ([(0, 10**6)], "landmark 0: target vertex 1000000 is out of range"),
    ([(0, 1), (0, 2)], "source vertex 0 is paired with target 2 here but with target 1"),
    ([(0.5, 1)], "landmark 0: vertex ids must be integers"),
    ("landmarks.txt", "read a landmark file with read_landmarks"),
    ([(-1, 3)], "negative source vertex id -1"),
])
def test_bad_landmarks_are_refused_before_any_work(sample_pair, landmarks, message):
    from matcher import match

    stages = []
    with pytest.raises(LandmarkError, match=message) as raised:
        match(sample_pair.source, sample_pair.target, landmarks=landmarks, features="descriptors",
              progress=lambda stage, fraction: stages.append(stage))
    assert isinstance(raised.value, ValueError) and "\n" not in str(raised.value)
    assert stages == ["loading meshes"]


def test_cli_match_with_landmarks(sample_pair, tmp_path, capsys):
    from matcher import cli
    from matcher.io.correspondence_io import read_correspondence

    source, target = SAMPLES / "creature_a.off", SAMPLES / "creature_b.off"
    quick = ["--features", "descriptors", "--no-refine", "--quiet"]
    bad = write(tmp_path, "# corrview landmarks\n3 999999\n", "bad.txt")
    output = tmp_path / "map.txt"
    assert cli.main(["match", str(source), str(target), "-o", str(output), "--landmarks", str(bad), *quick]) == 2
    error = capsys.readouterr().err.strip()
    assert "bad.txt: line 2: target vertex 999999 is out of range" in error and "\n" not in error
    assert not output.exists()
    assert cli.main(["match", str(source), str(target), "-o", str(output), "--landmarks",
                     str(tmp_path / "missing.txt"), *quick]) == 2
    assert "missing.txt: no such file" in capsys.readouterr().err and not output.exists()

    good = tmp_path / "good.txt"
    write_landmarks(good, sample_pair.true + [(10, 20)])
    assert cli.main(["match", str(source), str(target), "-o", str(output), "--landmarks", str(good), *quick]) == 0
    written = read_correspondence(output)
    assert written.header["landmarks"] == "2"
    (source_vertex, target_vertex), = sample_pair.true
    assert written.point_map[source_vertex] == target_vertex and written.point_map[10] == 20
    plain = tmp_path / "plain.txt"
    assert cli.main(["match", str(source), str(target), "-o", str(plain), *quick]) == 0
    assert "landmarks" not in read_correspondence(plain).header


def test_cli_batch_takes_a_landmark_file_per_pair(sample_pair, tmp_path, capsys):
    from matcher import cli
    from matcher.io.correspondence_io import read_correspondence

    quick = ["--features", "descriptors", "--no-refine", "--quiet"]
    for name in ("creature_a.off", "creature_b.off"):
        (tmp_path / name).write_bytes((SAMPLES / name).read_bytes())
    write_landmarks(tmp_path / "lm.txt", sample_pair.true)
    write(tmp_path, "oops 1\n", "broken.txt")
    pairs = write(tmp_path, "creature_a.off creature_b.off lm.txt\ncreature_b.off creature_a.off broken.txt\n",
                  "pairs.txt")
    out = tmp_path / "out"
    assert cli.main(["batch", str(pairs), "-o", str(out), *quick]) == 2
    error = capsys.readouterr().err.strip()
    assert "line 2:" in error and "broken.txt: line 1: 'oops' is not an integer vertex id" in error
    assert "\n" not in error and not out.exists()

    write(tmp_path, "creature_a.off creature_b.off lm.txt\ncreature_b.off creature_a.off\n", "pairs.txt")
    assert cli.main(["batch", str(pairs), "-o", str(out), *quick]) == 0
    steered = read_correspondence(out / "creature_a__creature_b.txt")
    (source_vertex, target_vertex), = sample_pair.true
    assert steered.header["landmarks"] == "1" and steered.point_map[source_vertex] == target_vertex
    assert "landmarks" not in read_correspondence(out / "creature_b__creature_a.txt").header


def test_the_landmarks_decide_between_candidates_before_the_round_trip():
    from matcher import MatchOptions
    from matcher.pipeline.candidates import CandidateResult, CandidateSpec
    from matcher.pipeline.selection import more_consistent, most_consistent

    maps = np.zeros(3, dtype=np.int64)

    def result(name, inconsistency):
        return CandidateResult(CandidateSpec(name, "learned", 0.0), maps, maps, np.eye(2), np.eye(2), None,
                               MatchOptions(), inconsistency, (np.zeros((3, 1)), np.zeros((3, 1))), 0.0)

    # name: (round-trip inconsistency, landmark agreement); below 0.05 keeps the landmarks
    table = {"breaks": (0.01, 0.30), "keeps": (0.05, 0.01), "keeps, consistent": (0.02, 0.02),
             "breaks less": (0.50, 0.20), "breaks about as much": (0.50, 0.33)}
    results = {name: result(name, inconsistency) for name, (inconsistency, _) in table.items()}
    pair = SimpleNamespace(check=SimpleNamespace(tolerance=0.05),
                           landmark_score=lambda candidate: table[candidate.spec.name][1])
    assert more_consistent(results["breaks"], results["keeps"]).spec.name == "breaks"  # no landmarks
    assert more_consistent(results["breaks"], results["keeps"], pair).spec.name == "keeps"
    assert most_consistent(list(results.values()), pair).spec.name == "keeps, consistent"
    assert more_consistent(results["breaks"], results["breaks less"], pair).spec.name == "breaks less"
    # two that break them about equally (within the tolerance): the round trip decides
    assert more_consistent(results["breaks about as much"], results["breaks"], pair).spec.name == "breaks"
    kept = most_consistent([results["breaks"], results["keeps"]], pair)
    assert len(kept.rivals) == 1  # the loser's maps stay available to the fusion
