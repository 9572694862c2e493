"""Tests of matcher.spectral.confidence (the map-confidence criteria and verdict) and of the verdict in match()."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from matcher.benchmark.proxies import cut_away, mirrored, stretched
from matcher.benchmark.synthetic import make_creature_mesh
from matcher.geometry.operators import unique_edges
from matcher.spectral import confidence

SAMPLES = Path(__file__).resolve().parents[1] / "resources" / "samples"


@pytest.fixture(scope="module")
def creature():
    return make_creature_mesh(1500, seed=0)


def test_vertex_areas_sum_to_the_surface_area(creature):
    vertices, faces = creature
    corners = vertices[faces]
    total = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1).sum()
    assert confidence.vertex_areas(vertices, faces).sum() == pytest.approx(total)


def test_coverage_is_full_for_a_bijection_and_small_for_a_collapsed_map(creature):
    vertices, faces = creature
    areas = confidence.vertex_areas(vertices, faces)
    n = len(vertices)
    assert confidence.coverage(np.random.default_rng(0).permutation(n), faces, areas) == pytest.approx(1.0)
    assert confidence.coverage(np.zeros(n, dtype=np.int64), faces, areas) < 0.01
    # every other vertex hit: one ring of dilation reaches (nearly) everything
    assert confidence.coverage(np.arange(0, n, 2), faces, areas, rings=1) > 0.9
    assert confidence.coverage(np.arange(0, n, 2), faces, areas, rings=0) < 0.6


def test_tear_length_is_zero_for_continuous_maps_and_the_seam_length_for_a_map_cut_in_two(creature):
    vertices, faces = creature
    area = confidence.vertex_areas(vertices, faces).sum()
    identity = np.arange(len(vertices))
    assert confidence.tear_length(identity, vertices, faces, vertices, area, area) == 0.0
    moved = stretched(vertices, np.random.default_rng(0))  # limbs up to 2x as far out: stretched, not torn
    moved_area = confidence.vertex_areas(moved, faces).sum()
    assert confidence.tear_length(identity, vertices, faces, moved, area, moved_area) == 0.0
    # the half x > median sent through the centroid (v -> 2 c - v), the other half kept: cut along x = median
    median, centroid = np.median(vertices[:, 0]), vertices.mean(axis=0)
    through = np.argmin(np.linalg.norm((2 * centroid - vertices)[:, None] - vertices[None], axis=2), axis=1)
    swapped = np.where(vertices[:, 0] > median, through, identity)
    torn = confidence.tear_length(swapped, vertices, faces, vertices, area, area)
    crossing = np.linalg.norm(vertices[faces[:, 0]] - vertices[faces[:, 1]], axis=1).mean()
    assert torn > 10 * crossing / np.sqrt(area)  # a seam many edges long


def test_seam_distances_mark_both_sides_of_a_cut_and_local_doubt_takes_the_larger_measure(creature):
    vertices, faces = creature
    area = confidence.vertex_areas(vertices, faces).sum()
    identity = np.arange(len(vertices))
    assert np.all(confidence.seam_distances(identity, faces, vertices, area) == 0)
    moved = stretched(vertices, np.random.default_rng(0))   # stretched, not torn: no seam
    assert np.all(confidence.seam_distances(identity, faces, moved, confidence.vertex_areas(moved, faces).sum()) == 0)
    # the half x > median sent through the centroid, the other half kept (as above): torn along x = median
    median, centroid = np.median(vertices[:, 0]), vertices.mean(axis=0)
    through = np.argmin(np.linalg.norm((2 * centroid - vertices)[:, None] - vertices[None], axis=2), axis=1)
    swapped = np.where(vertices[:, 0] > median, through, identity)
    seam = confidence.seam_distances(swapped, faces, vertices, area, rings=0)
    edges = unique_edges(faces)
    landed = np.linalg.norm(vertices[swapped[edges[:, 0]]] - vertices[swapped[edges[:, 1]]], axis=1) / np.sqrt(area)
    torn = edges[landed > confidence.TEAR_JUMP]
    crossing = (vertices[torn[:, 0], 0] > median) != (vertices[torn[:, 1], 0] > median)
    assert np.count_nonzero(crossing) > 10 and np.all(seam[torn.ravel()] > confidence.TEAR_JUMP)
    marked = np.flatnonzero(seam > 0)
    assert set(marked) == set(torn.ravel()), "without rings only the ends of the torn edges are marked"
    wider = confidence.seam_distances(swapped, faces, vertices, area, rings=2)
    assert np.count_nonzero(wider) > len(marked) and np.all(wider >= seam)
    # round trips through an involution come back everywhere; the local doubt still sees the seam
    assert np.all(confidence.round_trip_distances(vertices, faces, identity, identity) == 0)
    doubt = confidence.local_doubt(vertices, faces, swapped, np.where(vertices[:, 0] > median, through, identity),
                                   vertices, faces)
    round_trip = confidence.round_trip_distances(vertices, faces, swapped, swapped)
    assert np.allclose(doubt, np.maximum(round_trip, wider))


def test_round_trip_distances_vanish_for_inverse_maps_and_grow_where_they_disagree(creature):
    vertices, faces = creature
    n = len(vertices)
    forward = np.random.default_rng(1).permutation(n)
    backward = np.argsort(forward)
    assert np.all(confidence.round_trip_distances(vertices, faces, forward, backward) == 0)
    broken = backward.copy()
    broken[forward[:10]] = 0  # ten vertices come back to vertex 0
    distances = confidence.round_trip_distances(vertices, faces, forward, broken)
    assert np.count_nonzero(distances) >= 9 and distances.max() > 0.1


def test_assess_names_each_criterion_past_its_limit():
    limits = confidence.ConfidenceLimits(inconsistency=0.1, orientation=0.9, coverage=0.8, tear=2.0)
    good = confidence.assess(0.02, 0.99, 0.97, 0.1, limits)
    assert good.reliable and good.reasons == () and good.summary().startswith("reliable")
    mirrored_map = confidence.assess(0.02, -0.95, 0.97, 0.1, limits)
    assert not mirrored_map.reliable and "mirror" in mirrored_map.reasons[0]
    torn = confidence.assess(0.02, 0.99, 0.97, 3.0, limits)
    assert not torn.reliable and "tears" in torn.reasons[0] and "tear length 3.00" in torn.criteria()
    everything = confidence.assess(0.5, 0.1, 0.5, 3.0, limits)
    assert len(everything.reasons) == 4 and everything.summary().startswith("probably wrong in places")
    assert not confidence.assess(float("nan"), 1.0, 1.0, 0.0, limits).reliable  # an unknown criterion is no evidence
    assert not confidence.assess(0.02, 1.0, 1.0, float("nan"), limits).reliable


def test_proxy_deformations_keep_the_vertex_order(creature):
    vertices, faces = creature
    moved = stretched(vertices, np.random.default_rng(0))
    assert moved.shape == vertices.shape
    edge = lambda v: np.linalg.norm(v[faces[:, 0]] - v[faces[:, 1]], axis=1)  # noqa: E731
    ratio = edge(moved) / edge(vertices)
    assert ratio.std() / ratio.mean() > 0.1  # strongly non-isometric: edge lengths change unevenly
    reflected, reversed_faces = mirrored(vertices, faces)
    assert np.allclose(reflected[:, 0], -vertices[:, 0]) and np.array_equal(reversed_faces[:, 0], faces[:, 2])
    kept_vertices, kept_faces, kept = cut_away(vertices, faces, 0.3, np.array([1.0, 0.0, 0.0]))
    assert 0.6 * len(vertices) <= len(kept_vertices) <= 0.71 * len(vertices)
    assert np.array_equal(kept_vertices, vertices[kept]) and kept_faces.max() < len(kept_vertices)


def test_match_reports_a_reliable_verdict_on_the_sample_pair_and_an_unreliable_one_past_the_limits(tmp_path,
                                                                                               monkeypatch):
    from matcher import match
    from matcher.pipeline.trace import CONFIDENCE, SECOND_OPINION, UNRELIABLE_NOTE
    from matcher.pipeline.tuning import TUNING

    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path / "cache"))
    source, target = SAMPLES / "creature_a.off", SAMPLES / "creature_b.off"
    result = match(source, target, fast=True)
    assert result.confidence.reliable
    assert result.trace.decision(CONFIDENCE).outcome == "reliable"
    assert not any(note.startswith(UNRELIABLE_NOTE) for note in result.warnings)
    strict = dataclasses.replace(TUNING, confidence_max_inconsistency=result.inconsistency / 2)
    flagged = match(source, target, fast=True, tuning=strict)
    assert not flagged.confidence.reliable
    assert flagged.trace.decision(CONFIDENCE).outcome == "unreliable"
    assert any(note.startswith(UNRELIABLE_NOTE) and "landmark" in note for note in flagged.warnings)
    # an unreliable verdict asks for a second opinion (ZoomOut stopped early); a reliable one does not
    assert result.trace.decision(SECOND_OPINION) is None
    second = flagged.trace.decision(SECOND_OPINION)
    assert second is not None and "ZoomOut to k 60" in second.reason
    if "ZoomOut to k" not in flagged.trace.kept:  # the first maps kept: unchanged by the verdict
        np.testing.assert_array_equal(flagged.source_to_target, result.source_to_target)


DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.mark.skipif(not (DATA / "FAUST_r").is_dir() or not (DATA / "SMAL_r").is_dir(),
                    reason="benchmark data (../shared/data) not present")
@pytest.mark.parametrize("set_name", ["FAUST_r_train_stretched", "FAUST_r_train_mirrored", "human_animal",
                                      "FAUST_r_train_partial", "SMAL_r_train_plain"])
def test_proxy_pairs_are_built_from_training_shapes_with_their_ground_truth(set_name):
    from matcher.benchmark.proxies import FAUST_TRAIN, proxy_pairs

    pair = next(iter(proxy_pairs(set_name, DATA, count=1)))
    test_shapes = {f"tr_reg_{index:03d}" for index in range(80, 100)}
    assert not {pair.source_name, pair.target_name.split("~")[0]} & test_shapes
    if set_name.startswith("FAUST"):
        assert pair.source_name in FAUST_TRAIN
    n_points = len(pair.points_source)
    assert n_points == len(pair.points_target) and n_points > 0
    assert pair.points_source.max() < pair.source.n_input_vertices
    assert pair.points_target.max() < pair.target.n_input_vertices
    if set_name == "human_animal":
        assert n_points == 5 and not np.array_equal(pair.points_target, pair.points_target_mirrored)
    if set_name == "FAUST_r_train_mirrored":
        # the orientation-preserving truth of a mirrored target is the mirrored ground truth
        assert pair.points_target_mirrored is not None and np.mean(pair.points_target != pair.points_target_mirrored) > 0.5


@pytest.mark.skipif(not (DATA / "FAUST_r").is_dir(), reason="benchmark data (../shared/data) not present")
def test_the_apelike_proxy_lengthens_the_arms_and_shortens_the_legs():
    from matcher.benchmark.proxies import ARMS, LEGS, _semantic_points, _shape, proxy_pairs
    from matcher.geometry.geodesics import geodesic_distances

    pair = next(iter(proxy_pairs("FAUST_r_train_apelike", DATA, count=1)))
    original, vts, _ = _shape(DATA, "FAUST_r", pair.target_name.split("~")[0])
    assert pair.target_name.endswith("~apelike")
    np.testing.assert_array_equal(pair.target.input_faces, original.input_faces)
    ids = {name: int(vts[index]) for name, index in _semantic_points()["FAUST_r"].items()}
    ends = [ids[name] for name in (*ARMS, *LEGS)]

    def to_head(mesh):  # geodesic distance from the head to each hand and foot (metres)
        return geodesic_distances(mesh.input_vertices, mesh.input_faces, np.array([ids["head"]]))[0, ends]

    before, after = to_head(original), to_head(pair.target)
    hands, feet = after[:2] / before[:2], after[2:] / before[2:]
    assert np.all(hands > 1.1) and np.all(feet < 0.97), (hands, feet)
    assert np.all(after[:2] > 0.8 * after[2:])  # the hands now about as far from the head as the feet or farther


@pytest.mark.skipif(not (DATA / "SMAL_r").is_dir(), reason="benchmark data (../shared/data) not present")
def test_the_left_out_proxy_pairs_a_training_hippo_with_another_animal_both_ways():
    from matcher.benchmark.proxies import LEFT_OUT_FAMILY, proxy_pairs

    pairs = list(proxy_pairs("SMAL_r_train_hippos_left_out", DATA, count=4))
    for index, pair in enumerate(pairs):
        names = (pair.source_name.lower(), pair.target_name.lower())
        assert (LEFT_OUT_FAMILY in names[index % 2]) and (LEFT_OUT_FAMILY not in names[1 - index % 2])
        assert (DATA / "SMAL_r" / "shapes_train" / f"{pair.source_name}.off").is_file()
        assert len(pair.points_source) == len(pair.points_target) > 0 and pair.points_target_mirrored is None


@pytest.mark.skipif(not (DATA / "FAUST_r").is_dir(), reason="benchmark data (../shared/data) not present")
def test_scored_proxy_maps_report_the_error_and_the_flip_of_the_matchers_map():
    from matcher.benchmark.proxies import scored_maps

    (row,) = scored_maps("FAUST_r_train_mirrored", DATA, count=1, fast=True)
    assert row["set"] == "FAUST_r_train_mirrored" and "~mirrored" in row["pair"]
    # a mirrored target is matched orientation-preservingly: the mirrored truth's error is the small one
    assert row["error"] < 10 < row["mirrored_error"] and row["flipped"] is False
    assert isinstance(row["reliable"], bool) and row["kept"] and row["seconds"] > 0


@pytest.mark.skipif(not (DATA / "FAUST_r").is_dir(), reason="benchmark data (../shared/data) not present")
def test_another_seed_draws_other_proxy_pairs_and_the_target_symmetry_mirrors_the_ground_truth():
    from matcher.benchmark.proxies import SEED, pair_errors, proxy_pairs, target_symmetry

    fitted = [pair.name for pair in proxy_pairs("FAUST_r_train_plain", DATA, count=3)]
    assert fitted == [pair.name for pair in proxy_pairs("FAUST_r_train_plain", DATA, count=3, seed=SEED)]
    held_out = list(proxy_pairs("FAUST_r_train_plain", DATA, count=3, seed=SEED + 1))
    assert [pair.name for pair in held_out] != fitted
    pair = held_out[0]
    symmetry = target_symmetry(pair, DATA)
    assert symmetry.shape == (pair.target.n_input_vertices,) and symmetry.min() >= 0
    # the true points' partners are the mirrored ground truth, or a vertex beside it (.vts is not one-to-one)
    vertices = pair.target.input_vertices
    gaps = np.linalg.norm(vertices[symmetry[pair.points_target]] - vertices[pair.points_target_mirrored], axis=1)
    diagonal = np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0))
    assert np.mean(gaps == 0) > 0.7 and np.percentile(gaps, 95) < 0.03 * diagonal
    # a map through the true points composed with the symmetry scores as the mirrored ground truth does
    truth_map = np.zeros(pair.source.n_input_vertices, dtype=np.int64)
    truth_map[pair.points_source] = pair.points_target
    error, mirrored_error = pair_errors(symmetry[truth_map], pair)
    assert mirrored_error < 0.01 and error > 0.1
    assert target_symmetry(next(iter(proxy_pairs("FAUST_r_train_stretched", DATA, count=1))), DATA) is None
