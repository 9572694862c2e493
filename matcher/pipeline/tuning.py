"""Every numeric constant of the matcher pipeline, in one frozen object.

``TUNING`` is what :func:`matcher.match` uses; ``match(..., tuning=dataclasses.replace(TUNING, name=value))`` runs
the pipeline with other values (the tests do so instead of patching module constants). Each field carries a one-line
reason (``Tuning.reason(name)``) and the section of docs/benchmarks.md with the measurements behind its value
(``Tuning.see(name)``). Tuning-set numbers quoted here are mean errors x100 on FAUST_r_train / SMAL_r_train (40 pairs
each; the protocol is in docs/benchmarks.md#tuning-sets-how-settings-are-chosen).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from matcher.spectral.confidence import LIMITS as CONFIDENCE_LIMITS

_DOCS = "docs/benchmarks.md"
_TUNING_SETS = f"{_DOCS}#tuning-sets-how-settings-are-chosen"
_RESULTS = f"{_DOCS}#current-results"
_ABLATION = f"{_DOCS}#ablation"
_SPEED = f"{_DOCS}#speed"
_NOT_KEPT = f"{_DOCS}#tried-and-not-kept"
_CONFIDENCE = f"{_DOCS}#confidence"
_LANDMARKS = f"{_DOCS}#landmarks"
_OUT_OF_CLASS = f"{_DOCS}#out-of-class-proxies"


def _knob(default, reason: str, see: str):
    """A Tuning field: its default, why it has that value, and where the measurements are."""
    return dataclasses.field(default=default, metadata={"reason": reason, "see": see})


@dataclass(frozen=True)
class Tuning:
    """The pipeline's constants; see the module docstring, ``reason`` and ``see``."""

    # descriptor (WKS) path
    descriptor_mu: float = _knob(
        30.0, "commutativity weight mu of C and Q for unit-norm WKS columns; 24 FAUST_r training pairs", _RESULTS)
    descriptor_q_weight: float = _knob(
        0.1, "weight of Q in the WKS recovery and ZoomOut, small: C carries orientation terms of its own", _RESULTS)
    descriptor_refine_k: int = _knob(
        60, "ZoomOut's final size for WKS; larger sizes were worse on FAUST_r training pairs", _RESULTS)
    descriptor_operator_count: int = _knob(
        10, "WKS C commutes with the multiplication and orientation operators of this many spread WKS columns", _RESULTS)
    descriptor_multiplication_weight: float = _knob(
        1.0, "weight of those multiplication operator terms", _RESULTS)
    descriptor_orientation_weight: float = _knob(
        0.1, "weight of those orientation operator terms", _RESULTS)
    descriptor_retry_below: float = _knob(
        0.9, "a WKS map with a lower orientation agreement is made again with stronger orientation terms, the more "
        "consistent kept: 44 FAUST_r training pairs 11.16 vs 10.44", _TUNING_SETS)
    descriptor_retry_orientation_weight: float = _knob(
        1.0, "the orientation terms' weight of that retry (10x descriptor_orientation_weight)", _TUNING_SETS)
    descriptor_k_init: int = _knob(30, "size of the initial C of the WKS path", _RESULTS)
    descriptor_feature_weights: tuple[float, ...] = _knob(
        (2.0,), "WKS features' weight beside the spectral embedding in ZoomOut's queries: 24 FAUST_r / 24 SMAL_r "
        "training pairs 16.35 / 36.0 with 0, 12.27 / 33.78 with 2", _ABLATION)
    descriptor_commutativity: float = _knob(
        1000.0, "commutativity prior on C in the WKS all-vertex iterations: 10.43 / 28.81 without, 8.19 / 22.11 with "
        "1000, 7.80 / 23.24 with 3000", _TUNING_SETS)

    # learned (DiffusionNet) features; their mu and ridge come from the network's config
    learned_q_weight: float = _knob(
        0.3, "weight of Q in the learned recovery and ZoomOut: kept every FAUST_r and TOSCA_r pair unflipped", _ABLATION)
    learned_feature_weights: tuple[float, ...] = _knob(
        (0.0, 2.0), "one learned candidate per weight in ZoomOut's queries, the more consistent kept: weight 2 alone "
        "broke one direction of many SCAPE_a pairs", _ABLATION)
    learned_k_init: int = _knob(
        40, "size of the learned initial C; better than the 30 the network was trained with on SMAL_r pairs", _ABLATION)
    learned_zoomout_feature_dims: int = _knob(
        32, "leading principal directions of the 128 channels in ZoomOut's queries: 2.38 / 4.25 (all: 2.39 / 4.25) "
        "at ~60 % of the query cost", _TUNING_SETS)
    learned_commutativity: float = _knob(
        30.0, "commutativity prior on C in the learned all-vertex iterations: 2.075 / 3.719 without, 2.034 / 3.658 "
        "with 30", _TUNING_SETS)
    learned_soft_maps: bool = _knob(
        True, "the learned candidate with features in its queries fits C to Sinkhorn soft maps: 1.997 / 3.596 -> "
        "1.852 / 3.489 (soft maps in the other candidates: tried and not kept)", _NOT_KEPT)

    # ZoomOut, selection and fusion
    all_vertex_iterations: int = _knob(
        3, "ZoomOut's all-vertex iterations finishing the kept maps (~0.1 s each per 5k pair): 2.38 / 4.25 with 1, "
        "2.35 / 4.15 with 3", _TUNING_SETS)
    zoomout_step: int = _knob(10, "eigenfunctions ZoomOut adds per size", _TUNING_SETS)
    fusion_margin: float = _knob(
        0.5, "another candidate wins a vertex in the fusion where its round trip is shorter by this times the kept "
        "map's mean: 2.035 / 3.658 unfused, 2.003 / 3.635 fused with the safeguard", _TUNING_SETS)

    # large meshes
    large_mesh_vertices: int = _knob(
        20_000, "larger meshes get one all-vertex iteration and no WKS check (a WKS match costs ~2 s at 50k)", _SPEED)
    process_operators_above: int = _knob(
        20_000, "larger meshes get the target's operators computed in a second process (starting one costs ~0.7 s)",
        _SPEED)
    proxy_above: int = _knob(
        20_000, "larger meshes are matched through ~proxy_vertices-vertex proxies (matcher.pipeline.proxy): FAUST_r "
        "tr_reg_000 -> 001 subdivided to 20k: 27 s / 1.322 vs 52 s / 1.304 in full; to 80k: 38 s / 1.348 vs 633 s / "
        "1.327 (5k originals 1.305); the full pipeline then never runs on more than 20k vertices", _SPEED)
    proxy_vertices: int = _knob(
        5_000, "vertices of a proxy: the size the pipeline is tuned and benchmarked at", _SPEED)

    # the fast preset (MatchOptions.fast)
    fast_feature_weight: float = _knob(
        2.0, "the fast preset's single candidate's feature weight: 2.026 / 3.643 with 2, 2.215 / 4.658 with 0",
        _TUNING_SETS)
    fast_all_vertex_iterations: int = _knob(1, "the fast preset's all-vertex iterations (~3x faster overall)", _SPEED)
    fast_zoomout_step: int = _knob(
        20, "the fast preset's ZoomOut step, half the sizes and soft maps: 1.856 / 3.496 at 10, 1.872 / 3.519 at 20",
        _TUNING_SETS)
    fast_fallback_above: float = _knob(
        0.05, "a less consistent fast learned map is made again with the default settings: twice the largest of the "
        "80 FAUST_r tuning pairs, passes 33 of the 40 SMAL_r_train pairs", _TUNING_SETS)

    # the confidence verdict (matcher.spectral.confidence): a map past any of these limits is reported unreliable
    confidence_max_inconsistency: float = _knob(
        CONFIDENCE_LIMITS.inconsistency,
        "round-trip inconsistency above which a map is unreliable (good training-pair maps: 0.01-0.11)",
        _CONFIDENCE)
    confidence_min_orientation: float = _knob(
        CONFIDENCE_LIMITS.orientation,
        "orientation agreement below which a map is unreliable (good training-pair maps: 0.94-1.00, mirrored "
        "maps -0.77 to -1.00)", _CONFIDENCE)
    confidence_min_coverage: float = _knob(
        CONFIDENCE_LIMITS.coverage,
        "coverage (the smaller direction) below which a map is unreliable (good maps: 0.81-1.00; a target "
        "with 30 % cut away leaves 0.57-0.86 of the source reached)", _CONFIDENCE)
    confidence_max_tear: float = _knob(
        CONFIDENCE_LIMITS.tear,
        "tear length (the larger direction, x sqrt(area)) above which a map is unreliable (training-pair maps: 0-1.1; "
        "self-consistent stretched-quadruped maps with a hind leg and the tail exchanged 2.4-8.8)", _CONFIDENCE)

    # landmark pairs (match(..., landmarks=...); matcher.spectral.landmarks)
    landmark_column_weight: float = _knob(
        1.0, "each landmark's kernel-map columns in C and Q count like one feature column: on the sample pair one "
        "landmark turns the WKS map (C only) from flipped to unflipped; learned C and Q resist even weight 30",
        _LANDMARKS)
    landmark_row_weight: float = _knob(
        0.02, "weight of the landmark rows in ZoomOut's fits of C (relative to the sample rows): 4 SMAL_r training "
        "pairs, 5 landmarks, 4.01 without rows, 3.88 with 0.02, 3.91 with 0.1, 3.96 with 0.5", _LANDMARKS)
    landmark_keeps_below: float = _knob(
        0.05, "a candidate whose landmarks land farther than this from their partners on average (geodesic, over "
        "each landmark's one-ring, / sqrt(area)) breaks them and loses to one that keeps them: a mirror-flipped map "
        "scores ~0.3, one that follows the landmarks ~0.02", _LANDMARKS)

    second_opinion_refine_k: int = _knob(
        60, "an unreliable learned map gets a second opinion with ZoomOut stopped at this size (high frequencies "
        "assume near-isometry), kept when its verdict is better: stretched-training-pair proxies 18.1 -> see docs",
        _CONFIDENCE)

    extremity_opinion: bool = _knob(
        True, "an unreliable learned map whose images of the shapes' extremities contradict the extremities' own "
        "matching (limb-length model, matcher.geometry.extremities) is made again with those extremities as "
        "landmarks, both sides tried: FAUST_r_train_apelike 50.1 -> see docs", _OUT_OF_CLASS)
    extremity_min_gap: float = _knob(
        1.15, "the extremities are used only when their third-best assignment's residual is at least this many times "
        "the second's (the best two: one and its mirror): human -> ape-like human 1.20-4.68, the quadrupeds of "
        "SMAL_r_train 1.00-1.31 (hippos with others 1.00-1.12), whose front and hind legs the model confuses",
        _OUT_OF_CLASS)
    extremity_follows_below: float = _knob(
        0.3, "a map whose extremity images land nearer than this (geodesic over the one-rings / sqrt(area)) to the "
        "matched extremities of one side follows them and is kept: onto stretched humans, maps at 0.13 and 0.28 "
        "(errors 4.7, 7.0) got worse when held to them (6.9, 10.5)", _OUT_OF_CLASS)
    extremity_agrees_below: float = _knob(
        0.75, "a map whose extremity images land between extremity_follows_below and this from one side's matched "
        "extremities is matched again held to that side; farther from both sides it contradicts them, and both are "
        "tried: unreliable maps onto ape-like humans 0.86-1.23, onto stretched humans 0.32-0.62 (errors 18-41 -> "
        "8-15 held to the nearer side, rigid misfit lower in all 5)", _OUT_OF_CLASS)

    deformable_opinion: bool = _knob(
        True, "a map still unreliable after the second and the extremity opinions is refined with the shapes smoothly "
        "displaced onto each other (matcher.refine.deformable) and replaced when its verdict is better: "
        "FAUST_r_train_stretched 9.39 -> 6.09, FAUST_r_train 1.852 -> 1.874, SMAL_r_train 3.489 -> 3.401", _OUT_OF_CLASS)
    deformable_sizes: tuple[int, ...] = _knob(
        (10, 20, 30, 40), "the eigenfunction counts of that refinement's passes (its displacement fields and its "
        "functional maps); to 60 instead of 40: stretched FAUST_r / SMAL_r proxies 6.37 / 13.37 at 3-6x the time",
        _OUT_OF_CLASS)
    deformable_coordinate_weight: float = _knob(
        30.0, "weight of the displaced positions (unit-area shapes) beside the spectral embedding in that "
        "refinement: 10 / 30 gave 7.17 / 6.59 (FAUST_r_train_stretched), 14.58 / 13.38 (SMAL_r_train_stretched) with "
        "normal weight 10", _OUT_OF_CLASS)
    deformable_normal_weight: float = _knob(
        10.0, "weight of the unit normals in that refinement (keeps touching surfaces apart): with coordinate weight "
        "10, no normals 7.48, weight 1 6.97, weight 3 6.54 on FAUST_r_train_stretched", _OUT_OF_CLASS)

    @classmethod
    def reason(cls, name: str) -> str:
        """Why the field ``name`` has its value (one line)."""
        return cls.__dataclass_fields__[name].metadata["reason"]

    @classmethod
    def see(cls, name: str) -> str:
        """Where the measurements behind the field ``name`` are (a section of docs/benchmarks.md)."""
        return cls.__dataclass_fields__[name].metadata["see"]


TUNING = Tuning()
