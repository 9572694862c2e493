"""The deformation-aware refinement (matcher.refine.deformable) and the deformable opinion of match()."""
from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from matcher.benchmark.proxies import stretched
from matcher.geometry.mesh import load_mesh, mesh_from_arrays
from matcher.pipeline.operators import operators_for
from matcher.pipeline.tuning import TUNING
from matcher.refine.deformable import refine_deformable
from matcher.spectral.nearest import knn

SAMPLES = Path(__file__).resolve().parents[1] / "resources" / "samples"
SHIPPED = dict(sizes=TUNING.deformable_sizes, coordinate_weight=TUNING.deformable_coordinate_weight,
               normal_weight=TUNING.deformable_normal_weight)  # the pipeline's settings


@pytest.fixture(scope="module")
def creature_and_stretched_copy():
    """The sample creature and a strongly non-isometric copy of it (limbs 1.5-2x as far out, axes rescaled), the
    same vertex numbering, so the true map is the identity; both with their operators."""
    source = load_mesh(SAMPLES / "creature_a.off")
    target = mesh_from_arrays(stretched(source.input_vertices, np.random.default_rng(0)), source.input_faces,
                              name="creature_a~stretched")
    return source, operators_for(source), target, operators_for(target)


def _error(p2p: np.ndarray, vertices: np.ndarray) -> float:
    """Mean distance of the images from the identity's, over the diagonal of the bounding box."""
    return float(np.linalg.norm(vertices[p2p] - vertices, axis=1).mean()
                 / np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))


def test_the_identity_between_a_shape_and_itself_is_left_as_it_is(creature_and_stretched_copy):
    source, ops_source, _, _ = creature_and_stretched_copy
    identity = np.arange(source.n_vertices)
    p2p_ST, p2p_TS = refine_deformable(identity, identity, source.vertices, source.faces, ops_source,
                                       source.vertices, source.faces, ops_source, **SHIPPED)
    assert np.array_equal(p2p_ST, identity) and np.array_equal(p2p_TS, identity)


def test_a_map_slid_along_a_stretched_copy_is_pulled_back(creature_and_stretched_copy):
    source, ops_source, target, ops_target = creature_and_stretched_copy
    points = target.vertices
    # every vertex sent 8 % of the bounding box along the body (z) from its true image, and back the other way
    offset = np.array([0.0, 0.0, 0.08]) * (points.max(axis=0) - points.min(axis=0))
    slid_ST, slid_TS = knn(points + offset, points), knn(points - offset, points)
    before = _error(slid_ST, points)
    p2p_ST, p2p_TS = refine_deformable(slid_ST, slid_TS, source.vertices, source.faces, ops_source,
                                       target.vertices, target.faces, ops_target, **SHIPPED)
    assert before > 0.05
    assert _error(p2p_ST, points) < 0.5 * before and _error(p2p_TS, points) < 0.5 * before
    assert p2p_ST.shape == (source.n_vertices,) and p2p_TS.shape == (target.n_vertices,)


def test_sizes_beyond_the_eigenfunctions_are_refused(creature_and_stretched_copy):
    source, ops_source, _, _ = creature_and_stretched_copy
    identity = np.arange(source.n_vertices)
    with pytest.raises(ValueError, match="eigenfunctions"):
        refine_deformable(identity, identity, source.vertices, source.faces, ops_source, source.vertices,
                          source.faces, ops_source, **dict(SHIPPED, sizes=(10, ops_source.k + 1)))


def test_only_unreliable_maps_get_the_deformable_opinion_and_it_keeps_the_better_verdict():
    from matcher import match
    from matcher.pipeline.trace import DEFORMABLE

    source, target = load_mesh(SAMPLES / "creature_a.off"), load_mesh(SAMPLES / "creature_b.off")
    assert match(source, target).trace.decision(DEFORMABLE) is None  # a reliable map: no deformable opinion
    forced = dataclasses.replace(TUNING, confidence_max_inconsistency=0.0)  # every map judged unreliable
    result = match(source, target, tuning=forced)
    decision = result.trace.decision(DEFORMABLE)
    assert decision is not None and "criteria failed: the map" in decision.reason and "refined" in decision.reason
    assert re.search(r"the refinement moved the images by [0-9]+\.[0-9]{3} on average", decision.reason)
    refined = result.trace.kept.endswith("(deformable refinement)")
    assert decision.outcome == result.trace.kept
    without = match(source, target, tuning=dataclasses.replace(forced, deformable_opinion=False))
    assert without.trace.decision(DEFORMABLE) is None
    assert refined == (not np.array_equal(result.source_to_target, without.source_to_target))
    # the kept maps' verdict is never worse than the one the refinement started from
    assert ((len(result.confidence.reasons), result.inconsistency)
            <= (len(without.confidence.reasons), without.inconsistency))


def test_the_mean_image_shift_is_the_mean_distance_between_the_images_over_sqrt_area():
    from matcher.spectral.map_quality import mean_image_shift

    vertices = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    mass = np.full(3, 4.0 / 3.0)  # total area 4: sqrt(area) = 2
    before = np.array([0, 0, 1, 2])
    assert mean_image_shift(before, before, vertices, mass) == 0.0
    after = np.array([1, 2, 1, 2])  # the first two images move by 3 and 4, the others stay
    assert mean_image_shift(before, after, vertices, mass) == pytest.approx((3.0 + 4.0) / 4 / 2.0)
