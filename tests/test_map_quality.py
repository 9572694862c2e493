"""Tests of matcher.spectral.map_quality: the round-trip inconsistency of a pair of point maps and the orientation agreement
of a point map."""
from __future__ import annotations

import numpy as np
import pytest

from matcher.benchmark.synthetic import make_creature_pair
from matcher.geometry.mesh import mesh_from_arrays
from matcher.geometry.operators import compute_operators
from matcher.spectral import map_quality


@pytest.fixture(scope="module")
def mesh_and_ops():
    pair = make_creature_pair(1200, 1300, seed=3)
    mesh = mesh_from_arrays(pair.vertices_a, pair.faces_a, name="creature_a")
    return mesh, compute_operators(mesh.vertices, mesh.faces, k=60, k_conn=10, use_cache=False)


def score(mesh, ops, p2p_ST, p2p_TS):
    return map_quality.RoundTripScore(ops, ops, vertices_source=mesh.vertices, vertices_target=mesh.vertices)(p2p_ST, p2p_TS)


def test_a_bijection_scores_zero_whatever_the_permutation(mesh_and_ops):
    mesh, ops = mesh_and_ops
    permutation = np.random.default_rng(0).permutation(mesh.n_vertices)
    assert score(mesh, ops, np.arange(mesh.n_vertices), np.arange(mesh.n_vertices)) == 0.0
    assert score(mesh, ops, permutation, np.argsort(permutation)) == pytest.approx(0.0, abs=1e-12)


def test_random_maps_score_far_above_nearly_consistent_ones(mesh_and_ops):
    mesh, ops = mesh_and_ops
    n = mesh.n_vertices
    rng = np.random.default_rng(1)
    identity = np.arange(n)
    # a round trip that lands on a mesh neighbour instead of the start vertex
    neighbour = identity.copy()
    neighbour[mesh.faces[:, 0]] = mesh.faces[:, 1]
    assert (neighbour != identity).mean() > 0.9
    nearly = score(mesh, ops, identity, neighbour)
    random = score(mesh, ops, rng.integers(0, n, n), rng.integers(0, n, n))
    # measured: 0.13 for the one-ring round trips (0.064 each way), 2.2 for the random maps
    assert 0.0 < nearly < 0.2
    assert random > 1.0 and random > 10 * nearly


def test_the_score_does_not_depend_on_the_mesh_scale(mesh_and_ops):
    mesh, ops = mesh_and_ops
    rng = np.random.default_rng(2)
    p2p = rng.integers(0, mesh.n_vertices, mesh.n_vertices)
    big = compute_operators(3.0 * mesh.vertices, mesh.faces, k=60, k_conn=10, use_cache=False)
    assert map_quality.RoundTripScore(
        big, big, vertices_source=3.0 * mesh.vertices, vertices_target=3.0 * mesh.vertices
    )(p2p, p2p) == pytest.approx(score(mesh, ops, p2p, p2p), rel=1e-5)


def test_one_scorer_scores_many_map_pairs_as_fresh_scorers_do(mesh_and_ops):
    """The pipeline scores every candidate with one RoundTripScore: its cached samples must not leak between calls."""
    mesh, ops = mesh_and_ops
    rng = np.random.default_rng(4)
    maps = [(rng.integers(0, mesh.n_vertices, mesh.n_vertices), rng.integers(0, mesh.n_vertices, mesh.n_vertices))
            for _ in range(3)] + [(np.arange(mesh.n_vertices), np.arange(mesh.n_vertices))]
    shared = map_quality.RoundTripScore(ops, ops, vertices_source=mesh.vertices, vertices_target=mesh.vertices)
    assert [shared(*pair) for pair in maps] == [score(mesh, ops, *pair) for pair in maps]
    assert shared(*maps[-1]) == 0.0


# ------------------------------------------------------------------------------------------ orientation


def _mirrored(mesh):
    """The mesh reflected in the plane x = 0, faces reversed so that its normals still point outwards: vertex i of
    the copy is the mirror image of vertex i, so the identity index map between the two reverses orientation."""
    vertices = mesh.vertices * np.array([-1.0, 1.0, 1.0])
    return mesh_from_arrays(vertices, mesh.faces[:, ::-1], name="mirrored")


def _stretched(mesh):
    """A non-isometric copy (stretched 1.6x along x, squashed along z), same vertex order and orientation."""
    return mesh_from_arrays(mesh.vertices * np.array([1.6, 1.0, 0.7]), mesh.faces, name="stretched")


def test_orientation_agreement_of_the_identity_is_one(mesh_and_ops):
    mesh, ops = mesh_and_ops
    identity = np.arange(mesh.n_vertices)
    assert map_quality.orientation_agreement(identity, ops, ops) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("copy, sign", [(_mirrored, -1), (_stretched, +1)])
def test_orientation_agreement_tells_a_mirror_image_from_a_deformation(mesh_and_ops, copy, sign):
    """The index map onto a mirrored copy reverses orientation, onto a stretched (non-isometric) copy it keeps it;
    both stay clear with 5 % of the map replaced by random vertices (a realistically noisy map)."""
    mesh, ops = mesh_and_ops
    other = copy(mesh)
    ops_other = compute_operators(other.vertices, other.faces, k=60, k_conn=10, use_cache=False)
    p2p_TS = np.arange(mesh.n_vertices)  # vertex i of the copy comes from vertex i
    assert sign * map_quality.orientation_agreement(p2p_TS, ops, ops_other) > 0.95
    rng = np.random.default_rng(0)
    noisy = p2p_TS.copy()
    replaced = rng.choice(len(noisy), len(noisy) // 20, replace=False)
    noisy[replaced] = rng.integers(0, mesh.n_vertices, len(replaced))
    assert sign * map_quality.orientation_agreement(noisy, ops, ops_other) > 0.8


def test_orientation_agreement_of_a_random_map_is_near_zero(mesh_and_ops):
    mesh, ops = mesh_and_ops
    random_map = np.random.default_rng(1).integers(0, mesh.n_vertices, mesh.n_vertices)
    assert abs(map_quality.orientation_agreement(random_map, ops, ops)) < 0.5


def test_fusion_takes_each_region_from_the_candidate_that_is_consistent_there(mesh_and_ops):
    """Two candidate map pairs of a mesh with itself: the first (best overall) is scrambled on the vertices in the
    top 30 % of the x range (both directions: random, inconsistent images), the second on the bottom 30 %. The fused
    maps are the identity nearly everywhere (no vertex is scrambled in both); a rival that is only slightly less
    consistent never replaces the first."""
    mesh, ops = mesh_and_ops
    n = mesh.n_vertices
    rng = np.random.default_rng(4)
    identity = np.arange(n)
    x = mesh.vertices[:, 0]
    span = np.ptp(x)

    def scrambled(where):
        p2p = identity.copy()
        p2p[where] = rng.integers(0, n, int(where.sum()))
        return p2p

    right, left = x > x.min() + 0.7 * span, x < x.min() + 0.3 * span
    first = (scrambled(right), scrambled(right))
    second = (scrambled(left), scrambled(left))
    fused_ST, fused_TS = map_quality.fuse_by_round_trip([first, second], ops, ops, margin=0.5)
    assert np.mean(fused_ST == identity) > 0.97 and np.mean(fused_TS == identity) > 0.97
    assert np.mean(first[0] == identity) < 0.9  # the fusion repaired a real region
    # on the region where the first is right, the second's scrambled images never win
    assert np.all(fused_ST[left] == identity[left]) and np.all(fused_TS[left] == identity[left])
    # a rival with one-ring round trips, slightly worse than the identity, never wins against the identity
    neighbour = identity.copy()
    neighbour[mesh.faces[:, 0]] = mesh.faces[:, 1]
    fused_ST, fused_TS = map_quality.fuse_by_round_trip([(identity, identity), (neighbour, identity)], ops, ops)
    assert np.array_equal(fused_ST, identity) and np.array_equal(fused_TS, identity)
    alone = (neighbour, identity)
    assert map_quality.fuse_by_round_trip([alone], ops, ops) is alone
