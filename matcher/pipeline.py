"""The matcher pipeline: two meshes in, a dense correspondence out.

Stages: load/validate meshes -> spectral operators (disk-cached) -> per-vertex features (learned DiffusionNet,
or WKS descriptors) -> functional maps C and complex functional maps Q in both directions -> point maps
(orientation-aware C+Q recovery, or C only) -> optional ZoomOut refinement -> maps in the user's numbering.
With learned features several candidate maps are made (two feature weights in ZoomOut, the one with features
fitting C to soft maps (``soft_maps``), and the WKS check's WKS maps); the most consistent one is kept, and also
fused vertex by vertex with the others before ZoomOut's all-vertex iterations (``fuse``): the fused maps replace it
when they end more consistent. The fast preset
(``fast``) makes one candidate without the WKS check, and falls back to all of the above when its map is not
self-consistent.
"""
from __future__ import annotations

import dataclasses
import functools
import multiprocessing
import os
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from matcher.geometry.mesh import Mesh, load_mesh
from matcher.geometry.operators import DEFAULT_K, DEFAULT_K_CONN, SpectralOperators, compute_operators, operators_cached
from matcher.progress import MatchCancelled, ProgressCallback, StopCallback, check_cancelled
from matcher.refine import zoomout as zoomout_module
from matcher.spectral import descriptors, fmap, map_quality, recovery

__all__ = ["MatchOptions", "Correspondence", "MatchCancelled", "match", "operators_for", "WKS_KEPT_NOTE", "FLIP_NOTE",
           "FAST_FALLBACK_NOTE"]


# Settings of the descriptor (WKS) path, tuned on 24 FAUST_r training pairs (tr_reg_005/017/029/033/046/058/062/074;
# mean error 38.9 -> 16.4 with all of them, see README, Accuracy): commutativity weight mu of C and Q, weight of the Q
# block in the point-map recovery and ZoomOut, ZoomOut's final size, and the operator terms of C: C commutes with
# the multiplication and the orientation operators of DESCRIPTOR_OPERATOR_COUNT evenly spread WKS columns.
DESCRIPTOR_MU = 30.0
DESCRIPTOR_Q_WEIGHT = 0.1
DESCRIPTOR_REFINE_K = 60
DESCRIPTOR_OPERATOR_COUNT = 10
DESCRIPTOR_MULTIPLICATION_WEIGHT = 1.0
DESCRIPTOR_ORIENTATION_WEIGHT = 0.1
# orientation retry of the WKS path: a map whose orientation agreement (map_quality.orientation_agreement: +1 keeps
# orientation, -1 mirror-flipped) is below DESCRIPTOR_RETRY_BELOW is made again with C's orientation terms 10x
# stronger, and the two candidates' lower round-trip inconsistency wins. Chosen on FAUST_r and SMAL_r training pairs
# (README, WKS path): 44 pairs of 12 FAUST_r training shapes 11.16 -> 10.44, the 24 FAUST_r tuning pairs
# 12.27 -> 11.55, 24 SMAL_r training pairs 33.78 -> 33.84.
DESCRIPTOR_RETRY_BELOW = 0.9
DESCRIPTOR_RETRY_ORIENTATION_WEIGHT = 1.0
LEARNED_Q_WEIGHT = 0.3
# weight of the features beside the spectral embedding in ZoomOut's nearest-neighbour queries (zoomout_module.zoomout):
# 2 for WKS descriptors (chosen on 24 FAUST_r and 24 SMAL_r training pairs). Learned features get two candidates,
# 0 and 2, and the maps with the lower round-trip inconsistency are kept: weight 2 helped on the training shapes but
# broke one direction of many SCAPE_a pairs, unlike the training shapes, and raised their inconsistency (README)
DESCRIPTOR_FEATURE_WEIGHTS = (2.0,)
LEARNED_FEATURE_WEIGHTS = (0.0, 2.0)
LEARNED_K_INIT = 40
# ZoomOut's queries use the learned features' (128 channels) 32 leading principal directions: on 24 FAUST_r / 24
# SMAL_r training pairs 2.38 / 4.25 (all 128: 2.39 / 4.25; 16: 2.35 / 4.36) at ~60 % of the query cost. WKS keeps
# its 100 (32 of them: 11.86 vs 11.60 on the FAUST_r pairs)
LEARNED_ZOOMOUT_FEATURE_DIMS = 32
DESCRIPTOR_K_INIT = 30
# meshes above this size get their operators computed in two processes (see _operators_of_pair)
PROCESS_OPERATORS_ABOVE = 20_000
# ZoomOut's all-vertex iterations (zoomout_module.refine_on_all_vertices, ~0.1 s each per 5k pair, ~1.5 s at 50k): 24
# FAUST_r / 24 SMAL_r training pairs 2.38 / 4.25 with 1, 2.35 / 4.15 with 3 (learned features, WKS check)
ALL_VERTEX_ITERATIONS = 3
# with MatchOptions.fuse (default) the WKS check fuses all candidate maps of the pair vertex by vertex before those
# iterations (map_quality.fuse_by_round_trip): another candidate wins a vertex where its round trip is shorter than
# the kept map's by more than FUSION_MARGIN times the kept map's mean round trip; the fused maps are kept when they
# end more consistent than the unfused ones (tuning sets, 40 FAUST_r_train / 40 SMAL_r_train pairs: 2.035 / 3.658
# unfused, 1.965 / 3.632 always fused, 2.003 / 3.635 with that final comparison; README, Accuracy)
FUSION_MARGIN = 0.5
# weight of the commutativity prior on C in those iterations (zoomout_module.refine_on_all_vertices): C from the point
# maps is pulled towards commuting with the Laplacians (fmap.commutativity_filtered, resolvent mask) before its
# orthogonal projection. Chosen on the tuning sets (40 FAUST_r_train / 40 SMAL_r_train pairs; README, Accuracy):
# learned 2.075 / 3.719 without it, 2.060 / 3.645 with 10, 2.034 / 3.658 with 30, 2.033 / 3.670 with 50, 2.024 /
# 3.719 with 100; WKS (ZoomOut to k 60) 10.43 / 28.81 without, 9.56 / 24.95 with 30, 9.40 / 23.86 with 100, 8.68 /
# 22.23 with 300, 8.19 / 22.11 with 1000, 7.80 / 23.24 with 3000 (median 2.56 -> 2.68), 8.24 on FAUST_r with 10000
LEARNED_COMMUTATIVITY = 30.0
DESCRIPTOR_COMMUTATIVITY = 1000.0
# session 16: the learned candidate whose ZoomOut queries carry the features fits C, in the sampled stage, to a soft
# map (Sinkhorn-balanced, matcher.spectral.nearest.sinkhorn_soft_map) instead of nearest neighbours, which pile many samples
# onto a few and pull C towards them. Started from the ground truth's own C of size 20, hard ZoomOut ends at 1.80 on 6
# FAUST_r test pairs, no better than from the learned C (1.77): the refinement, not the features, held the error.
# Tuning sets (40 pairs each, default options): FAUST_r_train / SMAL_r_train 1.997 / 3.596 -> 1.852 / 3.489,
# FAUST_r_train_remeshed 2.821 -> 2.66, the full-style remeshed set 3.19 -> 3.08. Soft maps in the feature-free
# candidate too made it more self-consistent without making it better, so the selection picked it on SMAL_r pairs
# where it is worse (SMAL_r_train 3.90); the WKS path with soft maps gave one consistent flipped map on FAUST_r_train
# (error 51.7, kept by the WKS check). Both keep nearest neighbours.
LEARNED_SOFT_MAPS = True
# meshes above this size get one all-vertex iteration and no WKS check (a WKS match costs ~2 s at 50k vertices)
LARGE_MESH_VERTICES = 20_000
# the fast preset (MatchOptions.fast; CLI --fast, the viewer's "Fast match"): one ZoomOut candidate (learned features
# weighted FAST_FEATURE_WEIGHT in its queries), no WKS check (so no fusion) and FAST_ALL_VERTEX_ITERATIONS all-vertex
# iteration, ~3x faster than the default on a warm 5k pair (README, Speed). Tuning sets (40 pairs each,
# FAUST_r_train / SMAL_r_train / FAUST_r_train_remeshed): 2.026 / 3.643 / 2.828 (with the fallback below; 7 SMAL_r
# pairs fall back) against the default's 1.997 / 3.596 / 2.821; feature weight 0 instead of 2 gave 2.215 / 4.658 /
# 3.023 (README, Accuracy).
FAST_FEATURE_WEIGHT = 2.0
FAST_ALL_VERTEX_ITERATIONS = 1
# ZoomOut's size step (MatchOptions.zoomout_step): 10 by default; the fast preset steps by 20, half the sizes and so
# half the soft maps (session 16, which made them ~0.08 s of a warm 5k fast match): tuning sets FAUST_r_train /
# SMAL_r_train with --fast 1.856 / 3.496 at step 10 (with hard maps, session 13, steps of 15 / 20 cost 0.03-0.04)
ZOOMOUT_STEP = 10
FAST_ZOOMOUT_STEP = 20
# a fast learned map whose round-trip inconsistency is above this is made again with the default settings (a note
# starting with FAST_FALLBACK_NOTE says so): weight 2 breaks maps of shapes unlike the training shapes (98 of the 380
# SCAPE_a pairs, inconsistency 0.04-0.45, median 0.37). 0.05 is about twice the largest of the 80 FAUST_r tuning
# pairs (FAUST_r_train 0.023, FAUST_r_train_remeshed 0.028) and passes 33 of the 40 SMAL_r_train pairs (median 0.038)
FAST_FALLBACK_ABOVE = 0.05
FAST_FALLBACK_NOTE = "fast preset: matched again with the default settings"
WKS_KEPT_NOTE = "kept the WKS-descriptor map"  # how the note starts when the WKS check replaces the learned map
FLIP_NOTE = "the map may be broken or (partly) mirror-flipped"  # how the note starts when the orientation agreement is below 0


@dataclass(frozen=True)
class _FeatureSettings:
    """What suits one feature source: mu of C and of Q, the ridge of both solves, the Q weight, the size of the
    initial C, ZoomOut's final size, whether C gets the descriptor operator terms (and the weight of their
    orientation part), the candidate weights of the features in ZoomOut's nearest-neighbour queries (each refines
    the maps; the lowest round-trip inconsistency wins), how many principal directions of the features ZoomOut's
    queries keep (None: all), whether a map that looks flipped is made again with stronger orientation terms, and
    the weight of the commutativity prior on C in ZoomOut's all-vertex iterations, and whether the candidates with
    features in their queries fit C to soft maps in ZoomOut's sampled stage (see the DESCRIPTOR_* and LEARNED_*
    constants)."""

    k_init: int
    mu_c: float
    mu_q: float
    ridge: float
    q_weight: float
    refine_k: int
    operator_terms: bool
    feature_weights: tuple[float, ...]
    orientation_weight: float = 0.0
    orientation_retry: bool = False
    zoomout_feature_dims: int | None = None
    commutativity_weight: float = 0.0
    soft_maps: bool = False


@dataclass(frozen=True)
class MatchOptions:
    """Every knob of :func:`match`; pass them as keyword arguments to ``match``.

    features: 'learned' (bundled DiffusionNet weights; falls back to 'descriptors' with a warning when they
        cannot be loaded) or 'descriptors' (WKS).
    recovery: 'cq' (orientation-aware, C and Q together) or 'c' (nearest neighbours of C only).
    refine: run ZoomOut up to ``refine_k`` eigenfunctions (None: DEFAULT_K (128) for learned features,
        DESCRIPTOR_REFINE_K (60) for WKS, where larger sizes were worse on FAUST_r training pairs).
    adapt_steps: test-time adaptation steps of the learned features on this pair (0 = off).
    k: Laplace-Beltrami eigenpairs computed per mesh. k_init: size of the initial C (None: LEARNED_K_INIT (40) for
        learned features, better than the 30 they were trained with on 24 SMAL_r training pairs, DESCRIPTOR_K_INIT
        (30) for WKS; never more than k). k_conn: size of Q.
    mu: weight of the commutativity (resolvent) regulariser of C and Q; None picks the value that suits
        the feature source: the values the bundled network was trained with (its config's fmap_mu and
        complex_fmap_mu) for learned features, DESCRIPTOR_MU for the unit-norm WKS columns (tuned on
        FAUST_r training pairs). q_weight: weight of the Q (orientation) term in the point-map
        recovery and the refinement; None picks LEARNED_Q_WEIGHT (0.3) for learned features and
        DESCRIPTOR_Q_WEIGHT (0.1) for WKS (whose C carries orientation operator terms of its own). With the
        session-2 learned features, 0.3 kept every FAUST_r and TOSCA_r pair unflipped and lowered the error on
        TOSCA_r and SCAPE_a (README, Accuracy).
    feature_weight: weight of the per-vertex features beside the spectral embedding in ZoomOut's nearest-neighbour
        queries (0 = the spectral embedding alone, as in session 4). None: 2 for WKS (DESCRIPTOR_FEATURE_WEIGHTS);
        for learned features ZoomOut runs with 0 and with 2 (LEARNED_FEATURE_WEIGHTS) and keeps the maps with the
        lower round-trip inconsistency (~0.5 s more per 5k pair), and the result's options say which.
    compare_c_only: also compute the C-only map (``Correspondence.c_only_source_to_target``).
    wks_check: with learned features, also match with WKS descriptors and keep the map with the lower
        round-trip inconsistency (:mod:`matcher.spectral.map_quality`; a note says when the WKS map is kept and
        ``Correspondence.feature_source`` names the features of the map kept). Learned features fail on
        some shapes unlike their training shapes (TOSCA_r's david10) where WKS does not; on 48 FAUST_r and
        SMAL_r training pairs the lower score picked the map with the lower error every time. Costs a WKS
        match (README, Speed), so it is skipped, with a note, when a mesh has more than
        LARGE_MESH_VERTICES (20k) vertices. Off: the learned map alone.
    fuse: with the WKS check and refinement, also fuse the kept maps vertex by vertex with the other candidates of
        the pair (other feature weight, the other feature source, the orientation retry) where their round trips are
        clearly shorter (:func:`matcher.spectral.map_quality.fuse_by_round_trip`, ``FUSION_MARGIN``) before ZoomOut's
        all-vertex iterations, finish both the fused and the unfused maps, and keep the fused ones only when their
        final round-trip inconsistency is lower (``options.fuse`` of the result says which was kept). Costs a second
        set of all-vertex iterations (0.35-0.65 s per 5k pair). Without the final comparison (session 9) fusion broke
        a few SCAPE_a pairs (errors ~3 -> ~15); with it, test sets FAUST_r 1.84 -> 1.76, SCAPE_a 2.47 -> 2.40,
        TOSCA_r 3.07 -> 2.97, FAUST_a 2.29 -> 2.25, SMAL_r 3.61 -> 3.61 (README, Accuracy).
    fast: the fast preset (see FAST_FEATURE_WEIGHT): no WKS check (and so no fusion); ``feature_weight`` and
        ``all_vertex_iterations`` left at None become FAST_FEATURE_WEIGHT (2) and FAST_ALL_VERTEX_ITERATIONS (1).
        ~3x faster; a learned map whose round-trip inconsistency is above FAST_FALLBACK_ABOVE is made again
        without the preset (a note says so), so pairs unlike the training shapes get the default's safeguards.
    all_vertex_iterations: how many of ZoomOut's all-vertex iterations finish the maps
        (:func:`matcher.spectral.zoomout_module.refine_on_all_vertices`, ~0.1 s each per 5k pair); None: ALL_VERTEX_ITERATIONS (3),
        or 1 when a mesh has more than LARGE_MESH_VERTICES vertices.
    zoomout_step: how many eigenfunctions ZoomOut adds per size; None: ZOOMOUT_STEP (10), or FAST_ZOOMOUT_STEP (20)
        in the fast preset.
    soft_maps: ZoomOut's sampled stage fits C to soft maps (:func:`matcher.spectral.nearest.sinkhorn_soft_map`) instead of
        nearest neighbours, in the learned candidate whose queries carry the features (LEARNED_SOFT_MAPS); off: the
        hard maps of session 15 and before. Tuning sets (40 FAUST_r_train / 40 SMAL_r_train pairs) 1.997 / 3.596 ->
        1.852 / 3.489 (README, Accuracy); ~0.1 s more per 5k match.
    weights: path of a DiffusionNet weights file (``train ... --export --export-path P`` writes one, with its
        ``.json`` config and ``.sha256`` beside it) to use instead of the bundled weights. Unlike the bundled
        weights, an explicitly named file that cannot be loaded is an error (``WeightsUnavailable``), not a
        fallback to WKS.
    """

    features: str = "learned"
    recovery: str = "cq"
    refine: bool = True
    adapt_steps: int = 0
    k: int = DEFAULT_K
    k_init: int | None = None
    k_conn: int = 20
    refine_k: int | None = None
    mu: float | None = None
    q_weight: float | None = None
    feature_weight: float | None = None
    compare_c_only: bool = False
    wks_check: bool = True
    fuse: bool = True
    fast: bool = False
    all_vertex_iterations: int | None = None
    weights: str | None = None
    soft_maps: bool = True
    zoomout_step: int | None = None

    def __post_init__(self):
        if self.features not in ("learned", "descriptors"):
            raise ValueError(f"features must be 'learned' or 'descriptors', not {self.features!r}")
        if self.recovery not in ("cq", "c"):
            raise ValueError(f"recovery must be 'cq' or 'c', not {self.recovery!r}")
        if self.adapt_steps < 0:
            raise ValueError(f"adapt_steps must be >= 0, not {self.adapt_steps}")
        if not (2 <= self.k and 2 <= self.k_conn and all(size is None or 2 <= size for size in (self.k_init, self.refine_k))):
            raise ValueError("need k, k_init, k_conn and refine_k >= 2")
        if self.zoomout_step is not None and self.zoomout_step < 1:
            raise ValueError(f"zoomout_step must be >= 1, not {self.zoomout_step}")
        if self.all_vertex_iterations is not None and self.all_vertex_iterations < 0:
            raise ValueError(f"all_vertex_iterations must be >= 0, not {self.all_vertex_iterations}")
        if self.feature_weight is not None and not self.feature_weight >= 0:
            raise ValueError(f"feature_weight must be >= 0, not {self.feature_weight}")
        if self.k_init is not None and self.k_init > self.k:
            raise ValueError(f"k_init ({self.k_init}) cannot exceed k ({self.k})")

    @classmethod
    def from_kwargs(cls, **options) -> "MatchOptions":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise TypeError(f"unknown match option(s): {', '.join(unknown)} (known: {', '.join(sorted(known))})")
        return cls(**options)


@dataclass
class Correspondence:
    """Result of :func:`match`. Point maps use the USER's vertex numbering of both meshes (0-based).

    source_to_target: (n_S_input,) int64, target vertex matched to each source vertex.
    target_to_source: (n_T_input,) int64, source vertex matched to each target vertex.
    c_only_source_to_target: (n_S_input,) int64 C-only map, when ``compare_c_only`` was set, else None.
    C: (k_T, k_S) functional map C_ST (source functions -> target functions), internal eigenbases.
    Q: (kc_T, kc_S) complex functional map Q_ST (source tangent fields -> target tangent fields).
    timings: seconds per stage. options: the MatchOptions used, with k_init, q_weight, refine_k and feature_weight resolved to the
    values that were applied, and fuse True only where the fused maps were kept. warnings: everything worth telling
    the user. feature_source: 'learned' or 'descriptors', the features of the maps returned. inconsistency: their
    round-trip inconsistency (:class:`matcher.spectral.map_quality.RoundTripScore`; 0 for a bijection, good maps score below ~0.1). orientation:
    the orientation agreement of the returned target -> source map (:func:`matcher.spectral.map_quality.orientation_agreement`:
    ~+1 orientation kept, ~-1 mirror-flipped; a note says when it is below 0).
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

    def describe(self) -> str:
        """How the maps were made, for summary lines: e.g. 'learned features, fused with the other candidate maps
        (round-trip inconsistency 0.014, orientation agreement +0.97)' ('..., fast preset (...)' for maps of the fast
        preset; maps it made again with the default settings do not say it)."""
        fused = ", fused with the other candidate maps" if self.options.fuse else ""
        preset = ", fast preset" if self.options.fast else ""
        return (f"{self.feature_source} features{fused}{preset} (round-trip inconsistency {self.inconsistency:.3f}, "
                f"orientation agreement {self.orientation:+.2f})")


def operators_for(mesh: Mesh, k: int = DEFAULT_K, k_conn: int = DEFAULT_K_CONN) -> SpectralOperators:
    """The (disk-cached) spectral operators of a loaded mesh, in its internal numbering. At least
    DEFAULT_K_CONN connection eigenpairs are computed so that every caller shares one cache entry."""
    return compute_operators(**_operator_arguments(mesh, k, k_conn))


def _operator_arguments(mesh: Mesh, k: int, k_conn: int) -> dict:
    """The keyword arguments of :func:`compute_operators` (and :func:`operators_cached`) for a loaded mesh."""
    return dict(vertices=mesh.vertices, faces=mesh.faces, k=k, k_conn=max(k_conn, DEFAULT_K_CONN),
                robust=mesh.non_manifold)


def _operators_of_pair(source_mesh: Mesh, target_mesh: Mesh, k: int, k_conn: int):
    """(ops_source, ops_target), both meshes at once. ARPACK's Lanczos loop holds the GIL, so two threads barely
    overlap the eigensolves; when a mesh has more than PROCESS_OPERATORS_ABOVE vertices and the target's operators
    are not cached, the target's are computed in a spawned process meanwhile (starting one costs ~0.7 s, more than
    it saves on small meshes). Where no process can be started, both are computed here."""
    large = max(source_mesh.n_vertices, target_mesh.n_vertices) > PROCESS_OPERATORS_ABOVE
    target_arguments = _operator_arguments(target_mesh, k, k_conn)
    if large and not operators_cached(**target_arguments):
        try:
            with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
                pending = pool.submit(_operators_in_worker, target_arguments)
                ops_source = operators_for(source_mesh, k, k_conn)
                return ops_source, pending.result()
        except (OSError, BrokenProcessPool):
            pass
    with ThreadPoolExecutor(max_workers=2) as pool:
        pending = [pool.submit(operators_for, mesh, k, k_conn) for mesh in (source_mesh, target_mesh)]
        return tuple(job.result() for job in pending)


def _operators_in_worker(arguments: dict) -> SpectralOperators:
    """:func:`compute_operators` in a worker process, its BLAS on one thread (the parent computes beside it)."""
    with threadpool_limits(limits=1, user_api="blas"):
        return compute_operators(**arguments)


def match(
    source: Mesh | str | os.PathLike,
    target: Mesh | str | os.PathLike,
    *,
    progress: ProgressCallback | None = None,
    should_stop: StopCallback | None = None,
    **options,
) -> Correspondence:
    """Densely match ``source`` to ``target`` (Mesh objects or mesh file paths).

    ``progress(stage, fraction)`` is called along the way (fraction of the whole job in [0, 1]);
    ``should_stop()`` is checked between stages and inside long loops, and a True answer raises
    :class:`MatchCancelled`. Options: see :class:`MatchOptions`. Bad meshes raise ``MeshError``.

    BLAS runs on one thread meanwhile (restored afterwards): the dense products here are small (ZoomOut works on
    ~1000 samples) and OpenBLAS threads spinning beside torch's thread pool made a warm 5k match 2-3x slower on a
    2-core machine; the two meshes' operators are computed in two threads instead (two processes above
    PROCESS_OPERATORS_ABOVE vertices).
    """
    with threadpool_limits(limits=1, user_api="blas"):
        return _match(source, target, progress, should_stop, options)


def _match(source, target, progress, should_stop, options) -> Correspondence:
    opts = MatchOptions.from_kwargs(**options)
    report = progress or (lambda stage, fraction: None)
    timings: dict[str, float] = {}
    notes: list[str] = []

    def stage(name: str, fraction: float) -> float:
        check_cancelled(should_stop, name)
        report(name, fraction)
        return time.perf_counter()

    started = stage("loading meshes", 0.0)
    source_mesh = source if isinstance(source, Mesh) else load_mesh(Path(source))
    target_mesh = target if isinstance(target, Mesh) else load_mesh(Path(target))
    for mesh in (source_mesh, target_mesh):
        notes.extend(f"{mesh.name}: {w}" for w in mesh.warnings)
    timings["load"] = time.perf_counter() - started

    started = stage("spectral operators", 0.05)
    ops_source, ops_target = _operators_of_pair(source_mesh, target_mesh, opts.k, opts.k_conn)
    timings["operators"] = time.perf_counter() - started

    started = stage("features", 0.45)
    features_source, features_target, feature_source, settings = _features(
        source_mesh, ops_source, target_mesh, ops_target, opts, notes, should_stop
    )
    timings["features"] = time.perf_counter() - started

    pair = _Pair.of(source_mesh, ops_source, target_mesh, ops_target)

    def maps_with(chosen_opts):
        return _maps_of_pair(features_source, features_target, feature_source, settings, chosen_opts, pair, stage,
                             report, timings, notes, should_stop)

    maps, feature_source = maps_with(_with_preset(opts))
    if opts.fast and feature_source == "learned" and maps.inconsistency > FAST_FALLBACK_ABOVE:
        # (progress goes back to where the maps began, under a stage name that says why)
        stage(FAST_FALLBACK_NOTE, 0.6)
        notes.append(f"{FAST_FALLBACK_NOTE}: the fast map's round-trip inconsistency {maps.inconsistency:.3f} is "
                     f"above {FAST_FALLBACK_ABOVE}")
        maps, feature_source = maps_with(dataclasses.replace(opts, fast=False))

    orientation = map_quality.orientation_agreement(maps.p2p_TS, ops_source, ops_target)
    if orientation < 0:
        notes.append(
            f"{FLIP_NOTE}, left and right swapped: its orientation agreement is "
            f"{orientation:+.2f} (+1 keeps orientation, -1 is a mirror image)"
        )
    report("done", 1.0)
    timings["total"] = sum(timings.values())
    return Correspondence(
        source=source_mesh,
        target=target_mesh,
        source_to_target=to_user_numbering(maps.p2p_ST, source_mesh, target_mesh),
        target_to_source=to_user_numbering(maps.p2p_TS, target_mesh, source_mesh),
        c_only_source_to_target=None if maps.c_only_ST is None else to_user_numbering(maps.c_only_ST, source_mesh, target_mesh),
        C=maps.C,
        Q=maps.Q,
        options=maps.options,
        inconsistency=maps.inconsistency,
        orientation=orientation,
        timings=timings,
        warnings=notes,
        feature_source=feature_source,
    )


def _maps_of_pair(features_source, features_target, feature_source, settings, opts, pair, stage, report, timings,
                  notes, should_stop):
    """The maps of the pair from its features (n_S, d), (n_T, d) with the options ``opts`` (presets applied): the
    candidates of ``settings``, then the WKS check when it applies (a note when it is skipped). Returns
    ``(maps, the feature source of the maps kept)``."""
    check = feature_source == "learned" and opts.wks_check
    if check and max(pair.ops_source.n_vertices, pair.ops_target.n_vertices) > LARGE_MESH_VERTICES:
        notes.append(
            f"WKS check skipped: meshes over {LARGE_MESH_VERTICES} vertices keep the learned map "
            "(round-trip inconsistency in the result)"
        )
        check = False
    maps = _maps_from_features(
        features_source, features_target, settings, opts, pair, stage, report, timings, should_stop,
        span=(0.6, 0.85 if check else 0.98), finish=not check,
    )
    if check:
        maps, feature_source = _wks_check(maps, opts, pair, stage, report, timings, notes, should_stop)
    return maps, feature_source


def _with_preset(opts: MatchOptions) -> MatchOptions:
    """``opts`` with the fast preset's settings applied when ``opts.fast`` (see MatchOptions.fast)."""
    if not opts.fast:
        return opts
    return dataclasses.replace(
        opts, wks_check=False,
        feature_weight=FAST_FEATURE_WEIGHT if opts.feature_weight is None else opts.feature_weight,
        all_vertex_iterations=(FAST_ALL_VERTEX_ITERATIONS if opts.all_vertex_iterations is None
                               else opts.all_vertex_iterations),
        zoomout_step=FAST_ZOOMOUT_STEP if opts.zoomout_step is None else opts.zoomout_step,
    )


def to_user_numbering(p2p_internal: np.ndarray, from_mesh: Mesh, to_mesh: Mesh) -> np.ndarray:
    """Convert an internal map (from_mesh.n_vertices,) of internal ids of ``to_mesh`` into a map
    (from_mesh.n_input_vertices,) of the user's ids of ``to_mesh``; dropped (repaired-away) user vertices take the
    match of the internal vertex that stands for them."""
    return to_mesh.input_ids[p2p_internal[from_mesh.to_internal]].astype(np.int64)


# --------------------------------------------------------------------------------------------- stages


@dataclass
class _Pair:
    """What every stage needs of the pair, made once per match: the operators, the round-trip scorer of candidate
    maps (its samples and their embedding computed once) and the meshes' :class:`matcher.spectral.zoomout_module.SampleCells`
    (ZoomOut's samples and the regions of its local searches)."""

    ops_source: SpectralOperators
    ops_target: SpectralOperators
    score: map_quality.RoundTripScore
    cells_source: zoomout_module.SampleCells
    cells_target: zoomout_module.SampleCells

    @classmethod
    def of(cls, source_mesh: Mesh, ops_source: SpectralOperators, target_mesh: Mesh, ops_target: SpectralOperators):
        score = map_quality.RoundTripScore(
            ops_source, ops_target, vertices_source=source_mesh.vertices, vertices_target=target_mesh.vertices
        )
        return cls(ops_source, ops_target, score, zoomout_module.SampleCells(source_mesh.vertices, zoomout_module.ZOOMOUT_SAMPLES),
                   zoomout_module.SampleCells(target_mesh.vertices, zoomout_module.ZOOMOUT_SAMPLES))


@dataclass
class _Maps:
    """What one feature source gave: the point maps p2p_TS (n_T,) and p2p_ST (n_S,) (internal numbering), the
    final C_ST, Q_ST, the C-only p2p_ST when asked for, the options as applied, the maps' round-trip
    inconsistency (:class:`matcher.spectral.map_quality.RoundTripScore`), and the features ZoomOut used (F_S (n_S, d'),
    F_T (n_T, d'); reduced to ``zoomout_feature_dims`` principal directions where the feature source says so) and
    the commutativity weight of the feature source, for its all-vertex iterations. ``rivals``: the
    ``(p2p_ST, p2p_TS)`` of the other candidates made for the pair and not kept (other feature weights, the
    orientation retry, the other feature source), which the WKS check fuses with the kept maps."""

    p2p_TS: np.ndarray
    p2p_ST: np.ndarray
    C: np.ndarray
    Q: np.ndarray
    c_only_ST: np.ndarray | None
    options: MatchOptions
    inconsistency: float
    features: tuple[np.ndarray, np.ndarray]
    commutativity_weight: float
    rivals: tuple[tuple[np.ndarray, np.ndarray], ...] = ()


def _maps_from_features(
    features_source, features_target, settings, opts, pair, stage, report, timings, should_stop, *, span,
    apply_user_overrides=True, stage_prefix="", finish=True,
) -> _Maps:
    """The maps of :func:`_maps_for_settings`; with ``settings.orientation_retry`` (the WKS path), maps whose
    orientation agreement is below DESCRIPTOR_RETRY_BELOW are made again with C's orientation terms weighted
    DESCRIPTOR_RETRY_ORIENTATION_WEIGHT, and the candidate with the lower round-trip inconsistency is returned.
    Arguments as for :func:`_maps_for_settings`."""
    def maps_for(chosen_settings, chosen_span, prefix):
        return _maps_for_settings(
            features_source, features_target, chosen_settings, opts, pair, stage, report, timings, should_stop,
            span=chosen_span, apply_user_overrides=apply_user_overrides, stage_prefix=prefix, finish=finish,
        )

    if not (settings.orientation_retry and settings.operator_terms):
        return maps_for(settings, span, stage_prefix)
    lo, hi = span
    middle = lo + 0.6 * (hi - lo)
    maps = maps_for(settings, (lo, middle), stage_prefix)
    if map_quality.orientation_agreement(maps.p2p_TS, pair.ops_source, pair.ops_target) < DESCRIPTOR_RETRY_BELOW:
        stronger = dataclasses.replace(settings, orientation_weight=DESCRIPTOR_RETRY_ORIENTATION_WEIGHT)
        retry = maps_for(stronger, (middle, hi), stage_prefix + "orientation retry: ")
        maps = _more_consistent(maps, retry)
    return maps


def _maps_for_settings(
    features_source, features_target, settings, opts, pair, stage, report, timings, should_stop, *, span,
    apply_user_overrides=True, stage_prefix="", finish=True,
) -> _Maps:
    """Functional maps C and Q of per-vertex features (n_S, d) / (n_T, d), then the point maps (ZoomOut or plain
    recovery), scored by ``pair.score`` (:class:`_Pair`); progress runs over
    ``span`` (from, to) of the whole job. ZoomOut runs once per candidate feature weight (``settings.feature_weights``,
    or the options' ``feature_weight``) and the maps with the lowest inconsistency are kept.
    ``apply_user_overrides``: the options' mu / q_weight / refine_k / feature_weight replace the feature source's
    ``settings`` (off for the WKS check, which keeps the descriptor path's own settings). ``stage_prefix`` goes
    before the stage names reported. ``finish=False`` stops ZoomOut before its all-vertex iterations
    (:func:`_finished` runs them), so that candidate maps can be compared before the costliest step is spent on the
    one kept."""
    lo, hi = span
    ops_source, ops_target, score = pair.ops_source, pair.ops_target, pair.score
    started = stage(stage_prefix + "functional maps", lo)
    if apply_user_overrides and opts.mu is not None:
        settings = dataclasses.replace(settings, mu_c=opts.mu, mu_q=opts.mu)
    if apply_user_overrides and opts.feature_weight is not None:
        settings = dataclasses.replace(settings, feature_weights=(opts.feature_weight,))
    # the options as used (also what the result reports): None picks the feature source's setting
    def resolved(name):
        value = getattr(opts, name)
        return getattr(settings, name) if value is None or not apply_user_overrides else value

    opts = dataclasses.replace(
        opts, q_weight=resolved("q_weight"), refine_k=resolved("refine_k"), feature_weight=settings.feature_weights[0],
        # fuse: not applied to these maps; the WKS check sets it on the fused maps it keeps
        k_init=min(resolved("k_init"), opts.k, ops_source.k, ops_target.k), fuse=False,
    )
    C_ST, C_TS = _functional_maps(features_source, features_target, ops_source, ops_target, opts.k_init, settings)
    Q_ST, Q_TS = _complex_functional_maps(features_source, features_target, ops_source, ops_target, opts.k_conn, settings)
    _add_time(timings, "functional maps", started)
    features = _reduced(features_source, features_target, settings.zoomout_feature_dims)

    compare = opts.compare_c_only and opts.recovery != "c"
    if not opts.refine:
        started = stage(stage_prefix + "point map", lo + 0.05 * (hi - lo))
        p2p_TS, p2p_ST = _recover(opts.recovery, C_ST, C_TS, Q_ST, Q_TS, ops_source, ops_target, opts.q_weight)
        c_only = _recover("c", C_ST, C_TS, Q_ST, Q_TS, ops_source, ops_target, opts.q_weight)[1] if compare else None
        _add_time(timings, "point map", started)
        return _Maps(p2p_TS, p2p_ST, C_ST, Q_ST, c_only, opts, score(p2p_ST, p2p_TS), features,
                     settings.commutativity_weight)

    # ZoomOut makes its own first point maps from C (and Q) on its samples
    start_refine = lo + 0.05 * (hi - lo)
    started = stage(stage_prefix + "refinement", start_refine)
    orientation = {}
    if opts.recovery == "cq":
        orientation = dict(
            fields_TS=recovery.field_embeddings(Q_ST, ops_source, ops_target),
            fields_ST=recovery.field_embeddings(Q_TS, ops_target, ops_source),
            q_weight=opts.q_weight,
        )

    def refine(a, b, fields, feature_weight, full_iterations):
        return zoomout_module.zoomout(
            C_ST, C_TS, ops_source, ops_target, cells_source=pair.cells_source, cells_target=pair.cells_target,
            k_end=opts.refine_k, step=opts.zoomout_step or ZOOMOUT_STEP, should_stop=should_stop,
            progress=lambda f: report(stage_prefix + "refinement", a + (b - a) * f),
            full_iterations=full_iterations, features=features, feature_weight=feature_weight,
            commutativity_weight=settings.commutativity_weight,
            soft_maps=opts.soft_maps and settings.soft_maps and feature_weight > 0, **fields,
        )

    # candidates are compared before ZoomOut's all-vertex iterations, which then run once, for the one kept
    runs = len(settings.feature_weights) + compare
    bounds = np.linspace(start_refine, hi, runs + 1)
    best = None
    for run, weight in enumerate(settings.feature_weights):
        p2p_TS, p2p_ST, C_final = refine(bounds[run], bounds[run + 1], orientation, weight, full_iterations=0)
        candidate = _Maps(p2p_TS, p2p_ST, C_final, Q_ST, None, dataclasses.replace(opts, feature_weight=weight),
                          score(p2p_ST, p2p_TS), features, settings.commutativity_weight)
        best = _more_consistent(best, candidate)
    if compare:
        best.c_only_ST = refine(bounds[-2], bounds[-1], {}, best.options.feature_weight,
                                full_iterations=_all_vertex_iterations(pair, opts) if finish else 0)[1]
    if finish:
        best = _finished(best, pair, should_stop)
    _add_time(timings, "refinement", started)
    return best


def _reduced(features_source, features_target, dims):
    """The features (n_S, d), (n_T, d) projected on the ``dims`` leading right singular vectors of both stacked
    (uncentred, so that row norms and distances are nearly kept): (n_S, dims), (n_T, dims); unchanged when d <= dims."""
    if dims is None or features_source.shape[1] <= dims:
        return features_source, features_target
    stacked = np.concatenate([features_source, features_target])
    basis = np.linalg.svd(stacked.T @ stacked, hermitian=True)[0][:, :dims]  # (d, dims)
    return features_source @ basis, features_target @ basis


def _add_time(timings: dict[str, float], name: str, started: float) -> None:
    """Add the seconds since ``started`` to ``timings[name]`` (a stage can run more than once)."""
    timings[name] = timings.get(name, 0.0) + time.perf_counter() - started


def _wks_check(maps, opts, pair, stage, report, timings, notes, should_stop):
    """The WKS check of learned ``maps`` (made with ``finish=False``): the WKS path's maps up to the same point, the
    one with the lower round-trip inconsistency kept (a note when it is WKS), then finished. Returns
    ``(maps, feature source of the maps)``."""
    started = stage("WKS check", 0.85)
    features_source, features_target, _, wks_settings = _descriptor_features(pair.ops_source, pair.ops_target)
    wks_maps = _maps_from_features(
        features_source, features_target, wks_settings, opts, pair, stage, report, {}, should_stop, span=(0.85, 0.95),
        apply_user_overrides=False, stage_prefix="WKS check: ", finish=False,
    )
    learned_inconsistency = maps.inconsistency
    maps = _more_consistent(maps, wks_maps)
    # the kept maps carry the features they were made with (same object)
    feature_source = "descriptors" if maps.features is wks_maps.features else "learned"
    if feature_source == "descriptors":
        notes.append(
            f"{WKS_KEPT_NOTE}: its round-trip inconsistency {wks_maps.inconsistency:.3f} is below "
            f"the learned map's {learned_inconsistency:.3f} (before ZoomOut's final all-vertex iterations)"
        )
    timings["WKS check"] = time.perf_counter() - started
    last_stage = "refinement" if opts.refine else "point map"
    started = stage(last_stage, 0.95)
    plain = _finished(maps, pair, should_stop)
    maps = _fused_if_more_consistent(maps, plain, pair, should_stop) if opts.refine and opts.fuse else plain
    timings[last_stage] += time.perf_counter() - started
    return maps, feature_source


def _fused_if_more_consistent(maps, plain, pair, should_stop) -> _Maps:
    """The safeguarded fusion of the WKS check: ``maps`` (not yet finished) fused vertex by vertex with their
    ``rivals`` (:func:`matcher.spectral.map_quality.fuse_by_round_trip`, ``FUSION_MARGIN``) and finished; kept only when
    its final round-trip inconsistency is below that of ``plain`` (``maps`` finished unfused), else ``plain``
    (:func:`_more_consistent`).
    Fusion can pull a whole region onto a wrong candidate (SCAPE_a pairs, session 9); the final comparison caught
    all five such pairs seen (fused / plain inconsistency 1.02 to 1.10) and keeps about half of fusion's gain on the
    tuning sets (README, Accuracy). Costs a second set of all-vertex iterations (0.35-0.65 s per 5k pair)."""
    fused_ST, fused_TS = map_quality.fuse_by_round_trip(
        [(maps.p2p_ST, maps.p2p_TS), *maps.rivals], pair.ops_source, pair.ops_target, margin=FUSION_MARGIN
    )
    if np.array_equal(fused_ST, maps.p2p_ST) and np.array_equal(fused_TS, maps.p2p_TS):
        return plain
    fused = _finished(
        dataclasses.replace(maps, p2p_ST=fused_ST, p2p_TS=fused_TS, options=dataclasses.replace(maps.options, fuse=True)),
        pair, should_stop,
    )
    return _more_consistent(plain, fused)


def _more_consistent(kept: _Maps | None, candidate: _Maps) -> _Maps:
    """Of two candidate maps of one pair, the one with the lower round-trip inconsistency (``kept`` on a tie; the
    candidate when ``kept`` is None), the other's maps and rivals added to its ``rivals``."""
    if kept is None:
        return candidate
    winner, loser = (candidate, kept) if candidate.inconsistency < kept.inconsistency else (kept, candidate)
    return dataclasses.replace(winner, rivals=winner.rivals + ((loser.p2p_ST, loser.p2p_TS),) + loser.rivals)


def _all_vertex_iterations(pair, opts: MatchOptions) -> int:
    """``opts.all_vertex_iterations``; when None, ALL_VERTEX_ITERATIONS, or 1 when a mesh has more than
    LARGE_MESH_VERTICES vertices."""
    if opts.all_vertex_iterations is not None:
        return opts.all_vertex_iterations
    large = max(pair.ops_source.n_vertices, pair.ops_target.n_vertices) > LARGE_MESH_VERTICES
    return 1 if large else ALL_VERTEX_ITERATIONS


def _finished(maps, pair, should_stop) -> _Maps:
    """``maps`` after ZoomOut's all-vertex iterations (:func:`_all_vertex_iterations`; made with ``finish=False``;
    unchanged without refinement)."""
    if not maps.options.refine:
        return maps
    p2p_TS, p2p_ST, C_ST = zoomout_module.refine_on_all_vertices(
        maps.p2p_TS, maps.p2p_ST, maps.C, pair.ops_source, pair.ops_target, cells_source=pair.cells_source,
        cells_target=pair.cells_target, iterations=_all_vertex_iterations(pair, maps.options), features=maps.features,
        feature_weight=maps.options.feature_weight, commutativity_weight=maps.commutativity_weight,
        should_stop=should_stop,
    )
    return dataclasses.replace(maps, p2p_TS=p2p_TS, p2p_ST=p2p_ST, C=C_ST, inconsistency=pair.score(p2p_ST, p2p_TS))


def _features(source_mesh, ops_source, target_mesh, ops_target, opts, notes, should_stop):
    """Per-vertex features (n_S, d), (n_T, d), the name of the source actually used, and the
    :class:`_FeatureSettings` that suit them (for learned features: the mu and ridge they were trained with)."""
    if opts.features == "learned":
        try:
            from matcher.learning import learned

            extractor = learned.load_bundled_model(opts.weights or learned.DEFAULT_WEIGHTS)
        except Exception as error:  # missing torch weights, checksum mismatch, ...: tell, never silently
            if opts.weights:
                raise
            message = f"learned features unavailable ({error}); using WKS descriptors instead"
            warnings.warn(message, RuntimeWarning, stacklevel=3)
            notes.append(message)
        else:
            if opts.adapt_steps > 0:
                features_source, features_target = learned.adapt(
                    extractor, source_mesh.vertices, ops_source, target_mesh.vertices, ops_target,
                    steps=opts.adapt_steps, should_stop=should_stop,
                )
            else:
                features_source = extractor.features(source_mesh.vertices, ops_source)
                features_target = extractor.features(target_mesh.vertices, ops_target)
            settings = _FeatureSettings(
                k_init=LEARNED_K_INIT,
                mu_c=float(extractor.config["fmap_mu"]),
                mu_q=float(extractor.config["complex_fmap_mu"]),
                ridge=float(extractor.config.get("fmap_ridge", 0.0)),
                q_weight=LEARNED_Q_WEIGHT,
                refine_k=DEFAULT_K,
                operator_terms=False,
                feature_weights=LEARNED_FEATURE_WEIGHTS,
                zoomout_feature_dims=LEARNED_ZOOMOUT_FEATURE_DIMS,
                commutativity_weight=LEARNED_COMMUTATIVITY,
                soft_maps=LEARNED_SOFT_MAPS,
            )
            return np.asarray(features_source, np.float64), np.asarray(features_target, np.float64), "learned", settings
    elif opts.adapt_steps > 0:
        notes.append("adapt_steps ignored: test-time adaptation needs learned features")
    return _descriptor_features(ops_source, ops_target)


def _descriptor_features(ops_source, ops_target):
    """WKS descriptors (n_S, 100), (n_T, 100), 'descriptors' and the descriptor path's :class:`_FeatureSettings`."""
    return (
        descriptors.wks(ops_source.evals, ops_source.evecs, ops_source.mass),
        descriptors.wks(ops_target.evals, ops_target.evecs, ops_target.mass),
        "descriptors",
        _FeatureSettings(
            k_init=DESCRIPTOR_K_INIT, mu_c=DESCRIPTOR_MU, mu_q=DESCRIPTOR_MU, ridge=0.0, q_weight=DESCRIPTOR_Q_WEIGHT,
            refine_k=DESCRIPTOR_REFINE_K, operator_terms=True, feature_weights=DESCRIPTOR_FEATURE_WEIGHTS,
            orientation_weight=DESCRIPTOR_ORIENTATION_WEIGHT, orientation_retry=True,
            commutativity_weight=DESCRIPTOR_COMMUTATIVITY,
        ),
    )


def _functional_maps(features_source, features_target, ops_source, ops_target, k, settings):
    """C_ST (k, k) and C_TS (k, k) from the features' spectral coefficients (plus, when
    ``settings.operator_terms``, commutativity with the descriptors' multiplication and orientation operators)."""
    coeffs_source = ops_source.spectral_coefficients(features_source, k)
    coeffs_target = ops_target.spectral_coefficients(features_target, k)
    evals_source, evals_target = ops_source.evals[:k], ops_target.evals[:k]
    if not settings.operator_terms:
        solve = functools.partial(fmap.solve_functional_map, mu=settings.mu_c, ridge=settings.ridge)
        return solve(coeffs_source, coeffs_target, evals_source, evals_target), solve(coeffs_target, coeffs_source, evals_target, evals_source)
    columns = np.unique(np.linspace(0, features_source.shape[1] - 1, DESCRIPTOR_OPERATOR_COUNT).round().astype(int))
    operators = []
    for ops, features in ((ops_source, features_source), (ops_target, features_target)):
        chosen = features[:, columns]
        operators.append(np.concatenate([ops.multiplication_operators(chosen, k), ops.orientation_operators(chosen, k)]))
    weights = np.repeat([DESCRIPTOR_MULTIPLICATION_WEIGHT, settings.orientation_weight], len(columns))
    C_ST = fmap.solve_functional_map_with_operators(
        coeffs_source, coeffs_target, evals_source, evals_target, operators[0], operators[1], weights, mu=settings.mu_c
    )
    C_TS = fmap.solve_functional_map_with_operators(
        coeffs_target, coeffs_source, evals_target, evals_source, operators[1], operators[0], weights, mu=settings.mu_c
    )
    return C_ST, C_TS


def _complex_functional_maps(features_source, features_target, ops_source, ops_target, k_conn, settings):
    """Q_ST (kc, kc) and Q_TS from the complex spectral coefficients of the features' gradient fields."""
    grads_source = ops_source.gradient_coefficients(features_source, k_conn)
    grads_target = ops_target.gradient_coefficients(features_target, k_conn)
    evals_source, evals_target = ops_source.conn_evals[:k_conn], ops_target.conn_evals[:k_conn]
    solve = functools.partial(fmap.solve_complex_functional_map, mu=settings.mu_q, ridge=settings.ridge)
    return solve(grads_source, grads_target, evals_source, evals_target), solve(grads_target, grads_source, evals_target, evals_source)


def _recover(recovery, C_ST, C_TS, Q_ST, Q_TS, ops_source, ops_target, q_weight):
    """Initial point maps (p2p_TS (n_T,), p2p_ST (n_S,))."""
    if recovery == "cq":
        p2p_TS = recovery.orientation_aware_pointmap(C_ST, Q_ST, ops_source, ops_target, q_weight=q_weight)
        p2p_ST = recovery.orientation_aware_pointmap(C_TS, Q_TS, ops_target, ops_source, q_weight=q_weight)
    else:
        p2p_TS = recovery.pointmap_from_fmap(C_ST, ops_source, ops_target)
        p2p_ST = recovery.pointmap_from_fmap(C_TS, ops_target, ops_source)
    return p2p_TS, p2p_ST
