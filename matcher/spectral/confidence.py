"""How far a finished map can be trusted: unsupervised criteria of a pair of point maps and a calibrated verdict.

The matcher cannot see the ground truth, but a wrong map leaves traces:
- **round-trip inconsistency** (:class:`matcher.spectral.map_quality.RoundTripScore`): a map sent to the wrong
  limb, or a body half flipped, does not compose back to the identity;
- **orientation agreement** (:func:`matcher.spectral.map_quality.orientation_agreement`): about +1 for a map that
  keeps orientation, about -1 for a mirror image, near 0 for a map that is flipped or broken in places;
- **coverage** (:func:`coverage`): a correct dense map reaches (nearly) all of the other surface; a map onto a
  shape with a part missing, or one that piles a region onto a few vertices, leaves a large part of one of the
  two surfaces unreached in one direction;
- **tear length** (:func:`tear_length`): a correct map keeps neighbours together, however non-isometric the pair;
  a map that puts a hind leg on the tail and the tail on the hind leg (stretched quadrupeds), or an arm on a leg,
  can be self-consistent, keep orientation and cover both surfaces, but it tears the surface apart where the
  exchanged parts join the body.

:func:`assess` turns them into a :class:`MapConfidence`: ``reliable`` is False when any criterion is past its
limit (:data:`LIMITS`), which were chosen on calibration maps of the training shapes so that "unreliable" means
the mean error is likely above 10 (x100 of sqrt(area)): see docs/benchmarks.md#confidence.

Local confidence for the viewer: :func:`local_doubt`, per vertex, how far the round trip lands
(:func:`round_trip_distances`) or, beside a seam the map tears open, how far apart it sends neighbours
(:func:`seam_distances`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from matcher.geometry.operators import closed_neighbourhood, unique_edges, vertex_adjacency
from matcher.geometry.triangles import face_areas

__all__ = ["ConfidenceLimits", "LIMITS", "MapConfidence", "SEAM_RINGS", "TEAR_JUMP", "assess", "assess_maps",
           "coverage", "local_doubt", "round_trip_distances", "seam_distances", "tear_length", "vertex_areas"]

# an edge is torn when its two ends land farther apart than this (x sqrt(area) of the surface mapped onto): ten or
# so edge lengths of a 5k mesh, beyond what stretching a limb 2x does to an edge
TEAR_JUMP = 0.2
SEAM_RINGS = 2   # the viewer marks a seam this many edge rings wide on each side


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Lumped vertex areas (n,): a third of the area of every face around each vertex."""
    return np.bincount(faces.ravel(), weights=np.repeat(face_areas(vertices, faces) / 3.0, 3), minlength=len(vertices))


def coverage(p2p_AB: np.ndarray, faces_B: np.ndarray, areas_B: np.ndarray, *, rings: int = 1) -> float:
    """The fraction of B's area that a map A -> B reaches: ``p2p_AB`` (n_A,) gives a vertex of B for each vertex of
    A; a vertex of B counts as reached when an image vertex lies within ``rings`` edge rings of it (a correct map
    between meshes of similar density does not hit every vertex exactly). ``faces_B`` (m, 3), ``areas_B`` (n_B,)."""
    n_B = len(areas_B)
    reached = np.zeros(n_B, dtype=bool)
    reached[np.asarray(p2p_AB)] = True
    adjacency = vertex_adjacency(faces_B, n_B)
    for _ in range(rings):
        reached = reached | (adjacency @ reached.astype(np.float64) > 0)
    return float(areas_B[reached].sum() / areas_B.sum())


def tear_length(p2p_AB: np.ndarray, vertices_A: np.ndarray, faces_A: np.ndarray, vertices_B: np.ndarray,
                area_A: float, area_B: float, *, jump: float = TEAR_JUMP) -> float:
    """How much a map A -> B tears A apart: the total length of A's edges whose two ends land farther apart on B
    (straight-line distance) than ``jump`` x sqrt(``area_B``), over sqrt(``area_A``). ``p2p_AB`` (n_A,) gives a
    vertex of B for each vertex of A; vertices_A (n_A, 3), faces_A (m, 3), vertices_B (n_B, 3). 0 for a continuous
    map; about the length of the seams along which a map cuts A into pieces that it sends to separate places (the
    sum of edge lengths across a seam is the seam's length, whatever the mesh density)."""
    edges, landed = _edge_landings(p2p_AB, faces_A, vertices_B)
    lengths = np.linalg.norm(vertices_A[edges[:, 0]] - vertices_A[edges[:, 1]], axis=1)
    return float(lengths[landed > jump * np.sqrt(area_B)].sum() / np.sqrt(area_A))


def seam_distances(p2p_AB: np.ndarray, faces_A: np.ndarray, vertices_B: np.ndarray, area_B: float, *,
                   jump: float = TEAR_JUMP, rings: int = SEAM_RINGS) -> np.ndarray:
    """Where a map A -> B tears A open, per vertex of A (n_A,): the largest distance apart (straight-line on B, over
    sqrt(``area_B``)) at which the map sets down the two ends of a torn edge (one whose ends land more than ``jump``
    x sqrt(area_B) apart, as in :func:`tear_length`) within ``rings`` edge rings of the vertex; 0 away from the
    seams. ``p2p_AB`` (n_A,), faces_A (m, 3), vertices_B (n_B, 3)."""
    n_A = len(p2p_AB)
    edges, landed = _edge_landings(p2p_AB, faces_A, vertices_B)
    landed = np.where(landed > jump * np.sqrt(area_B), landed / np.sqrt(area_B), 0.0)
    seam = np.zeros(n_A)
    np.maximum.at(seam, edges[:, 0], landed)
    np.maximum.at(seam, edges[:, 1], landed)
    neighbourhood = closed_neighbourhood(faces_A, n_A)
    for _ in range(int(rings)):
        seam = neighbourhood.multiply(seam[None, :]).max(axis=1).toarray().ravel()
    return seam


def _edge_landings(p2p_AB: np.ndarray, faces_A: np.ndarray, vertices_B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A's unique edges (E, 2) and how far apart on B (straight-line) the map A -> B sets down their two ends (E,)."""
    edges = unique_edges(faces_A)
    images = np.asarray(vertices_B)[np.asarray(p2p_AB)]
    return edges, np.linalg.norm(images[edges[:, 0]] - images[edges[:, 1]], axis=1)


def local_doubt(vertices_A: np.ndarray, faces_A: np.ndarray, p2p_AB: np.ndarray, p2p_BA: np.ndarray,
                vertices_B: np.ndarray, faces_B: np.ndarray) -> np.ndarray:
    """The viewer's local confidence, per vertex of A (n_A,), in units of sqrt(area): the larger of the round-trip
    distance (:func:`round_trip_distances`, over sqrt(area of A)) and the seam distance (:func:`seam_distances`,
    over sqrt(area of B)). 0 where the maps are mutually inverse and continuous. A map that exchanges two parts
    can come back from every round trip; the seams where it tears the surface still show. vertices (n, 3) and
    faces (m, 3) of each shape; p2p_AB (n_A,), p2p_BA (n_B,)."""
    area_B = float(vertex_areas(vertices_B, faces_B).sum())
    return np.maximum(round_trip_distances(vertices_A, faces_A, p2p_AB, p2p_BA),
                      seam_distances(p2p_AB, faces_A, vertices_B, area_B))


def round_trip_distances(vertices_A: np.ndarray, faces_A: np.ndarray, p2p_AB: np.ndarray,
                         p2p_BA: np.ndarray) -> np.ndarray:
    """Per vertex of A (n_A,): the distance in space from the vertex to where the round trip A -> B -> A
    (``p2p_BA[p2p_AB]``) brings it, divided by sqrt(area of A). 0 where the maps are mutually inverse; large where
    they disagree (a region sent to the wrong place in one direction). The viewer's local-confidence colouring."""
    scale = np.sqrt(vertex_areas(vertices_A, faces_A).sum())
    returned = np.asarray(p2p_BA)[np.asarray(p2p_AB)]
    return np.linalg.norm(vertices_A - vertices_A[returned], axis=1) / scale


@dataclass(frozen=True)
class ConfidenceLimits:
    """The calibrated verdict (see docs/benchmarks.md#confidence). A map is unreliable when any criterion is past its
    limit: round-trip inconsistency above ``inconsistency``, orientation agreement below ``orientation``,
    coverage (the smaller of the two directions) below ``coverage``, or tear length (the larger direction) above
    ``tear``."""

    inconsistency: float = 0.12
    orientation: float = 0.9
    coverage: float = 0.75
    tear: float = 2.0


LIMITS = ConfidenceLimits()


@dataclass(frozen=True)
class MapConfidence:
    """The verdict on a map pair and the criteria behind it.

    reliable: no criterion past its limit (:class:`ConfidenceLimits`). reasons: one short phrase per criterion past
    its limit (empty when reliable). inconsistency: round-trip inconsistency (0 for a bijection). orientation:
    orientation agreement (+1 keeps orientation, -1 mirror image). coverage: the smaller of the fractions of the
    target's area reached by the source -> target map and of the source's area reached by the target -> source
    map. tear: the larger of the two maps' tear lengths (:func:`tear_length`; 0 for continuous maps)."""

    reliable: bool
    reasons: tuple[str, ...]
    inconsistency: float
    orientation: float
    coverage: float
    tear: float

    def criteria(self) -> str:
        """The four criteria in one line."""
        return (f"round-trip inconsistency {self.inconsistency:.3f}, orientation {self.orientation:+.2f}, "
                f"coverage {self.coverage:.0%}, tear length {self.tear:.2f}")

    def summary(self) -> str:
        """One line: 'reliable (<criteria>)' or 'probably wrong in places: <reasons> (<criteria>)'."""
        if self.reliable:
            return f"reliable ({self.criteria()})"
        return f"probably wrong in places: {'; '.join(self.reasons)} ({self.criteria()})"


def assess(inconsistency: float, orientation: float, coverage_fraction: float, tear: float,
           limits: ConfidenceLimits = LIMITS) -> MapConfidence:
    """The :class:`MapConfidence` of a map pair from its four criteria (see the module docstring)."""
    reasons = []
    if not inconsistency <= limits.inconsistency:
        reasons.append("the two directions disagree (round trips land far from their start)")
    if not orientation >= limits.orientation:
        reasons.append("it may be mirror-flipped (left and right swapped) in places")
    if not coverage_fraction >= limits.coverage:
        reasons.append("part of one surface is not reached (a part missing, or regions piled up)")
    if not tear <= limits.tear:
        reasons.append("it tears the surface apart (neighbours sent far apart: a limb or the tail put on another)")
    return MapConfidence(not reasons, tuple(reasons), float(inconsistency), float(orientation),
                         float(coverage_fraction), float(tear))


def assess_maps(p2p_ST: np.ndarray, p2p_TS: np.ndarray, *, vertices_source: np.ndarray, faces_source: np.ndarray,
                vertices_target: np.ndarray, faces_target: np.ndarray, areas_source: np.ndarray,
                areas_target: np.ndarray, inconsistency: float, orientation: float,
                limits: ConfidenceLimits = LIMITS) -> MapConfidence:
    """:func:`assess` of a map pair p2p_ST (n_S,), p2p_TS (n_T,) (one numbering for both: internal or the user's)
    whose round-trip inconsistency and orientation agreement are known; the coverage and the tear length are
    measured here (vertices (n, 3), faces (m, 3), vertex areas (n,) of each shape)."""
    reached = min(coverage(p2p_ST, faces_target, areas_target), coverage(p2p_TS, faces_source, areas_source))
    area_source, area_target = float(np.sum(areas_source)), float(np.sum(areas_target))
    torn = max(tear_length(p2p_ST, vertices_source, faces_source, vertices_target, area_source, area_target),
               tear_length(p2p_TS, vertices_target, faces_target, vertices_source, area_target, area_source))
    return assess(inconsistency, orientation, reached, torn, limits)
