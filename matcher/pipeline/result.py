"""Correspondence, the result of :func:`matcher.match`, and the conversion of internal maps to the user's numbering."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from matcher.geometry.mesh import Mesh
from matcher.pipeline.options import MatchOptions
from matcher.pipeline.trace import Trace
from matcher.spectral.confidence import MapConfidence


@dataclass
class Correspondence:
    """Result of :func:`match`. Point maps use the USER's vertex numbering of both meshes (0-based).

    source_to_target: (n_S_input,) int64, target vertex matched to each source vertex.
    target_to_source: (n_T_input,) int64, source vertex matched to each target vertex.
    c_only_source_to_target: (n_S_input,) int64 C-only map, when ``compare_c_only`` was set, else None.
    C: (k_T, k_S) functional map C_ST (source functions -> target functions), internal eigenbases.
    Q: (kc_T, kc_S) complex functional map Q_ST (source tangent fields -> target tangent fields).
    timings: seconds per stage. options: the MatchOptions used, with k_init, q_weight, refine_k and feature_weight
    resolved to the values that were applied, and fuse True only where the fused maps were kept. warnings:
    everything worth telling the user. feature_source: 'learned' or 'descriptors', the features of the maps
    returned. inconsistency: their round-trip inconsistency (:class:`matcher.spectral.map_quality.RoundTripScore`;
    0 for a bijection, good maps score below ~0.1). orientation: the orientation agreement of the returned target
    -> source map (:func:`matcher.spectral.map_quality.orientation_agreement`: ~+1 orientation kept, ~-1
    mirror-flipped; a note says when it is below 0). trace: the candidates made and the decisions that picked the
    maps (:class:`matcher.pipeline.trace.Trace`). confidence: whether the maps can be trusted
    (:class:`matcher.spectral.confidence.MapConfidence`: ``reliable`` False means the map is probably wrong in places,
    with the reasons; a note in ``warnings`` says so), None for results not made by :func:`match`. landmarks: the
    landmark pairs (L, 2) the maps were made with (user ids, checked; (0, 2) without).
    """

    source: Mesh
    target: Mesh
    source_to_target: np.ndarray
    target_to_source: np.ndarray
    C: np.ndarray
    Q: np.ndarray
    options: MatchOptions
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    c_only_source_to_target: np.ndarray | None = None
    feature_source: str = "descriptors"
    inconsistency: float = float("nan")
    orientation: float = float("nan")
    trace: Trace = field(default_factory=Trace)
    confidence: MapConfidence | None = None
    landmarks: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))

    def describe(self) -> str:
        """How the maps were made, for summary lines: e.g. 'learned features, fused with the other candidate maps
        (round-trip inconsistency 0.014, orientation agreement +0.97)' ('..., fast preset (...)' for maps of the fast
        preset; maps it made again with the default settings do not say it; ', 3 landmark pairs' with landmarks)."""
        fused = ", fused with the other candidate maps" if self.options.fuse else ""
        preset = ", fast preset" if self.options.fast else ""
        count = len(self.landmarks)
        preset += f", {count} landmark pair{'s' if count != 1 else ''}" if count else ""
        return (f"{self.feature_source} features{fused}{preset} (round-trip inconsistency {self.inconsistency:.3f}, "
                f"orientation agreement {self.orientation:+.2f})")


def to_user_numbering(p2p_internal: np.ndarray, from_mesh: Mesh, to_mesh: Mesh) -> np.ndarray:
    """Convert an internal map (from_mesh.n_vertices,) of internal ids of ``to_mesh`` into a map
    (from_mesh.n_input_vertices,) of the user's ids of ``to_mesh``; dropped (repaired-away) user vertices take the
    match of the internal vertex that stands for them."""
    return to_mesh.input_ids[p2p_internal[from_mesh.to_internal]].astype(np.int64)
