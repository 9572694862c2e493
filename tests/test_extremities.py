"""Extremities and their limb-length matching (matcher.geometry.extremities), and the extremity opinion of match()."""
from __future__ import annotations

import dataclasses
import itertools
import re
from pathlib import Path

import numpy as np
import pytest

from matcher.geometry.extremities import Extremities, find_extremities, match_extremities
from matcher.geometry.mesh import load_mesh
from matcher.io.correspondence_io import read_vts

SAMPLES = Path(__file__).resolve().parents[1] / "resources" / "samples"


@pytest.fixture(scope="module")
def creatures():
    source, target = load_mesh(SAMPLES / "creature_a.off"), load_mesh(SAMPLES / "creature_b.off")
    return source, target


def test_the_creatures_feet_tail_and_head_are_its_extremities(creatures):
    source, _ = creatures
    found = find_extremities(source.input_vertices, source.input_faces)
    points = source.input_vertices[found.vertices]
    assert len(points) == 6
    feet = points[points[:, 1] < 0.15]  # the sample creature stands on y = 0, tail towards -z, head towards +z
    assert len(feet) == 4
    assert sorted(zip(np.sign(feet[:, 0]), np.sign(feet[:, 2]))) == [(-1, -1), (-1, 1), (1, -1), (1, 1)]
    assert (points[:, 2] < -1.4).sum() == 1 and (points[:, 2] > 1.2).sum() == 1  # the tail tip and the head
    assert found.distances.shape == (6, 6) and np.allclose(found.distances, found.distances.T)
    assert np.all(np.diff(found.spread) <= 0)  # largest average distance first


def tree_extremities(limbs: np.ndarray, torso: np.ndarray, scale: float = 1.0) -> Extremities:
    """Extremities of a star-shaped body: limb l of length limbs[l] hangs from torso point l; torso (E, E) the
    distances between the attachment points."""
    distances = scale * (limbs[:, None] + limbs[None, :] + torso)
    np.fill_diagonal(distances, 0.0)
    return Extremities(np.arange(len(limbs)), distances, distances.mean(axis=1))


def test_the_limb_length_model_finds_the_limbs_whatever_their_lengths():
    # head, two arms near it, two legs far from it: a human's torso, attachment points on a line
    attachment = np.array([0.0, 0.15, 0.15, 0.6, 0.6])
    sideways = np.array([0.0, -0.1, 0.1, -0.08, 0.08])
    torso = np.hypot(attachment[:, None] - attachment[None, :], sideways[:, None] - sideways[None, :])
    human = tree_extremities(np.array([0.2, 0.5, 0.5, 0.8, 0.8]), torso)
    ape = tree_extremities(np.array([0.2, 0.8, 0.8, 0.55, 0.55]), torso, scale=1.1)  # arms now longer than legs
    ranked = match_extremities(human, ape, count=None)
    assert len(ranked) == len(list(itertools.permutations(range(5))))
    best = ranked[0]
    assert best.residual < 1e-9 and best.scale == pytest.approx(1.1)
    assert dict(best.pairs.tolist())[0] == 0  # head on head
    assert {dict(best.pairs.tolist())[arm] for arm in (1, 2)} == {1, 2}  # arms on arms, not on the longer legs
    # a map that puts the arms on the legs (the more isometric choice here) explains the distances far worse
    swapped = next(match for match in ranked if dict(match.pairs.tolist())[1] in (3, 4))
    assert swapped.residual > 0.05


def test_too_few_extremities_give_no_assignment():
    few = Extremities(np.arange(2), np.array([[0.0, 1.0], [1.0, 0.0]]), np.ones(2))
    assert match_extremities(few, few) == []


def test_the_sample_pairs_extremities_match_their_ground_truth_up_to_the_mirror(creatures):
    source, target = creatures
    vts_source, vts_target = read_vts(SAMPLES / "creature_a.vts"), read_vts(SAMPLES / "creature_b.vts")
    sym_target = read_vts(SAMPLES / "creature_b.sym.vts")
    ranked = match_extremities(find_extremities(source.input_vertices, source.input_faces),
                               find_extremities(target.input_vertices, target.input_faces))
    points = target.input_vertices

    def lands_on(pairs, truth):  # every matched target extremity near the truth's partner of its source extremity
        nearest = [int(np.argmin(np.linalg.norm(source.input_vertices[vts_source] - source.input_vertices[s], axis=1)))
                   for s in pairs[:, 0]]
        return bool(np.all(np.linalg.norm(points[pairs[:, 1]] - points[truth[nearest]], axis=1) < 0.3))

    first, second = ranked[0].pairs, ranked[1].pairs
    # the two best are the direct assignment and its left-right mirror (in either order)
    assert (lands_on(first, vts_target) and lands_on(second, sym_target)) or (
        lands_on(first, sym_target) and lands_on(second, vts_target))


@pytest.fixture(scope="module")
def sample_cache(tmp_path_factory):
    import os

    os.environ["CORRVIEW_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    yield
    os.environ.pop("CORRVIEW_CACHE", None)


def test_an_unreliable_map_that_contradicts_the_extremities_is_made_again_with_them(creatures, sample_cache):
    from matcher import match
    from matcher.pipeline.trace import EXTREMITIES, UNRELIABLE_NOTE
    from matcher.pipeline.tuning import TUNING

    source, target = creatures
    vts_source, vts_target = read_vts(SAMPLES / "creature_a.vts"), read_vts(SAMPLES / "creature_b.vts")
    # every map judged unreliable, and every map said to contradict the extremities: the opinion must run
    # (the deformable refinement, which would judge these maps next, is off: the extremity opinion's maps are tested)
    forced = dataclasses.replace(TUNING, confidence_max_inconsistency=0.0, extremity_agrees_below=0.0,
                                 extremity_follows_below=0.0, extremity_min_gap=1.0, deformable_opinion=False)
    result = match(source, target, tuning=forced)
    decision = result.trace.decision(EXTREMITIES)
    assert decision is not None and result.trace.kept.endswith("(extremity landmarks)")
    assert "contradicted" in decision.reason and "limb-length residuals" in decision.reason
    assert "side 1: keeps them" in decision.reason and "side 2: keeps them" in decision.reason  # both sides tried
    assert any("extremity pairs as landmarks" in note for note in result.warnings)
    assert any(note.startswith(UNRELIABLE_NOTE) for note in result.warnings)  # the verdict still speaks
    points = target.input_vertices
    error = np.linalg.norm(points[result.source_to_target[vts_source]] - points[vts_target], axis=1).mean()
    assert error < 0.1  # the sample creature is ~3 long: the extremity landmarks keep the map right

    # when the maps made with either side's extremities break them (no landmark counts as kept at tolerance 0),
    # the extremities were no help and the map stays as it was
    breaking = match(source, target, tuning=dataclasses.replace(forced, landmark_keeps_below=0.0))
    decision = breaking.trace.decision(EXTREMITIES)
    assert "break them" in decision.reason and not breaking.trace.kept.endswith("(extremity landmarks)")
    first = match(source, target, tuning=dataclasses.replace(forced, extremity_opinion=False))
    assert np.array_equal(breaking.source_to_target, first.source_to_target)

    # a map said to have drifted from the side it follows is held to that side only, and the map held to it is
    # kept only when it is nearer a rigid motion than the drifted one (both are compared in the reason)
    drifted = match(source, target, tuning=dataclasses.replace(forced, extremity_agrees_below=100.0))
    decision = drifted.trace.decision(EXTREMITIES)
    assert "drifted" in decision.reason and decision.reason.count("keeps them") == 1
    held, own = (float(re.search(pattern, decision.reason).group(1))
                 for pattern in (r"keeps them \w+, rigid misfit ([0-9.]+)", r"the map's rigid misfit ([0-9.]+)"))
    if held != own:  # (printed to 3 digits: on this clean pair the two maps can tie)
        assert drifted.trace.kept.endswith("(extremity landmarks)") == (held < own)
    error = np.linalg.norm(points[drifted.source_to_target[vts_source]] - points[vts_target], axis=1).mean()
    assert error < 0.1

    # the same unreliable verdict, with the usual limits: the map follows the extremities and is kept
    unreliable = dataclasses.replace(TUNING, confidence_max_inconsistency=0.0, extremity_min_gap=1.0)
    agreeing = match(source, target, tuning=unreliable)
    decision = agreeing.trace.decision(EXTREMITIES)
    assert decision is not None and "follows the matched extremities" in decision.reason
    assert not agreeing.trace.kept.endswith("(extremity landmarks)")
    without = match(source, target, tuning=dataclasses.replace(unreliable, extremity_opinion=False))
    assert without.trace.decision(EXTREMITIES) is None
    assert np.array_equal(agreeing.source_to_target, without.source_to_target)
    assert match(source, target).trace.decision(EXTREMITIES) is None  # a reliable map: no extremity opinion
    # the quadruped's front and hind legs are alike: with the shipped gap its extremities are not used
    ambiguous = match(source, target, tuning=dataclasses.replace(TUNING, confidence_max_inconsistency=0.0))
    assert "ambiguous" in ambiguous.trace.decision(EXTREMITIES).reason


def test_rigid_misfit_fits_a_rotated_copy_and_not_its_mirror_image(creatures):
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation

    from matcher.spectral.map_quality import rigid_misfit

    source, _ = creatures
    vertices = source.input_vertices
    moved = 1.7 * vertices @ Rotation.from_euler("xyz", [30, -50, 110], degrees=True).as_matrix().T + [3.0, -1.0, 2.0]
    weights = np.ones(len(vertices))
    identity = np.arange(len(vertices))
    # the creature is left-right symmetric (x -> -x): its mirror map sends each vertex to the one at its reflection
    mirror = cKDTree(vertices).query(vertices * [-1.0, 1.0, 1.0])[1]
    assert np.mean(np.linalg.norm(vertices[mirror] - vertices * [-1.0, 1.0, 1.0], axis=1)) < 0.05
    assert rigid_misfit(identity, vertices, moved, weights) < 1e-9
    assert rigid_misfit(mirror, vertices, moved, weights) > 0.1
    assert rigid_misfit(identity, vertices, moved, weights) == pytest.approx(
        rigid_misfit(identity, vertices, moved, 5.0 * weights))  # the weights' scale does not matter
