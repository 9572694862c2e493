"""Candidate maps, declared as data, and the generic code that makes them.

A :class:`CandidateSet` is what one feature source contributes: its solve settings (:class:`FeatureSettings`: C and
Q, recovery, ZoomOut), the options as applied to it, its candidates (:class:`CandidateSpec`: feature weight in
ZoomOut's queries, soft maps) and an optional :class:`OrientationRetry` rule. :mod:`matcher.pipeline.plan` declares
the sets of a match; :class:`CandidateMaker` makes a set's candidate maps (:class:`CandidateResult`), which
:mod:`matcher.pipeline.selection` chooses between. A new kind of candidate is a new spec (or set) in the plan; the
maker runs it.

Directions: ``p2p_TS`` (n_T,) gives for every target vertex its source vertex, ``p2p_ST`` (n_S,) for every source
vertex its target vertex (internal numbering); ``C_ST`` (k_T, k_S) maps source functions to target functions,
``Q_ST`` (kc_T, kc_S) source tangent fields to target tangent fields.

Landmarks (``Pair.landmarks``, (L, 2) internal ids; :mod:`matcher.spectral.landmarks`) steer a set whose
``landmark_weight`` is above 0: their kernel-map columns join the features of C and Q, ZoomOut's fits carry their
rows (``landmark_row_weight``) and every point map made sends each landmark to its partner.
"""
from __future__ import annotations

import dataclasses
import functools
import time
from dataclasses import dataclass

import numpy as np

from matcher.geometry.mesh import Mesh
from matcher.geometry.operators import SpectralOperators
from matcher.pipeline.context import RunContext
from matcher.pipeline.options import MatchOptions
from matcher.pipeline.trace import CandidateRecord
from matcher.refine import zoomout as refinement
from matcher.spectral import descriptors, fmap, map_quality, recovery
from matcher.spectral import landmarks as landmark_tools


@dataclass(frozen=True)
class FeatureSettings:
    """How the maps of one feature source are solved: the size of the initial C (``k_init``, before the options'
    override), mu of C and of Q, the ridge of both solves, the Q weight of the recovery and ZoomOut, ZoomOut's
    final size (``refine_k``), whether C gets the descriptor operator terms (``operator_count`` evenly spread
    feature columns, their multiplication and orientation parts weighted ``multiplication_weight`` and
    ``orientation_weight``), how many principal directions of the features ZoomOut's queries keep (None: all), and
    the weight of the commutativity prior on C in ZoomOut's all-vertex iterations."""

    k_init: int
    mu_c: float
    mu_q: float
    ridge: float
    q_weight: float
    refine_k: int
    operator_terms: bool
    operator_count: int = 0
    multiplication_weight: float = 0.0
    orientation_weight: float = 0.0
    zoomout_feature_dims: int | None = None
    commutativity_weight: float = 0.0


@dataclass(frozen=True)
class CandidateSpec:
    """One candidate map pair: its name (in the trace), its feature source, the weight of the features beside the
    spectral embedding in ZoomOut's nearest-neighbour queries, and whether ZoomOut's sampled stage fits C to soft
    maps (:func:`matcher.spectral.nearest.sinkhorn_soft_map`)."""

    name: str
    features: str
    feature_weight: float
    soft_maps: bool = False


@dataclass(frozen=True)
class OrientationRetry:
    """A set's maps whose orientation agreement is below ``below`` are made again with C's orientation terms
    weighted ``orientation_weight`` (the set's candidates renamed by ``suffix``), and the more consistent kept."""

    below: float
    orientation_weight: float
    suffix: str = " (orientation retry)"


@dataclass(frozen=True)
class CandidateSet:
    """The candidates of one feature source that share one C and Q solve (see the module docstring). ``options``:
    the match options as applied to these maps (k_init, q_weight and refine_k resolved, feature_weight the first
    candidate's, fuse False), what the result reports. ``stage_prefix`` goes before the stage names reported.
    ``compare_c_only``: also make the C-only map of the set's pick. ``landmark_weight``: the weight of the landmark
    columns in C and Q (:func:`matcher.spectral.landmarks.with_landmark_columns`; 0: no landmarks),
    ``landmark_row_weight`` that of the landmark rows in ZoomOut's fits."""

    features: str
    settings: FeatureSettings
    options: MatchOptions
    candidates: tuple[CandidateSpec, ...]
    retry: OrientationRetry | None = None
    stage_prefix: str = ""
    compare_c_only: bool = False
    landmark_weight: float = 0.0
    landmark_row_weight: float = 0.0

    def retried(self) -> "CandidateSet":
        """This set with its retry rule applied: stronger orientation terms, renamed candidates, no further retry."""
        rule = self.retry
        return dataclasses.replace(
            self, settings=dataclasses.replace(self.settings, orientation_weight=rule.orientation_weight),
            candidates=tuple(dataclasses.replace(spec, name=spec.name + rule.suffix) for spec in self.candidates),
            retry=None, stage_prefix=self.stage_prefix + "orientation retry: ",
        )


@dataclass(frozen=True)
class CandidateResult:
    """The maps one candidate gave: ``spec`` (which candidate), the point maps p2p_TS (n_T,) and p2p_ST (n_S,)
    (internal numbering), the final C_ST (k_T, k_S), Q_ST, the C-only p2p_ST when asked for, the options as applied,
    the maps' round-trip inconsistency (:class:`matcher.spectral.map_quality.RoundTripScore`), the features ZoomOut
    used (F_S (n_S, d'), F_T (n_T, d'); reduced to ``zoomout_feature_dims`` principal directions where the feature
    source says so) and the set's commutativity weight, for the all-vertex iterations. ``rivals``: the
    ``(p2p_ST, p2p_TS)`` of the other candidates of the pair not kept, which the fusion uses.
    ``landmark_row_weight``: None when the landmarks did not steer these maps, else the weight of their rows in
    ZoomOut's all-vertex iterations (which then keep the landmarks pinned)."""

    spec: CandidateSpec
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
    landmark_row_weight: float | None = None


@dataclass
class Pair:
    """What every stage needs of the pair, made once per match: the operators, the round-trip scorer of candidate
    maps (its samples and their embedding computed once) and the meshes' :class:`matcher.refine.zoomout.SampleCells`
    (ZoomOut's samples and the regions of its local searches). ``landmarks``: the landmark pairs (L, 2), internal
    ids ((0, 2) without), and ``check`` the :class:`matcher.spectral.landmarks.LandmarkCheck` that scores candidate
    maps by them (None without landmarks)."""

    ops_source: SpectralOperators
    ops_target: SpectralOperators
    score: map_quality.RoundTripScore
    cells_source: refinement.SampleCells
    cells_target: refinement.SampleCells
    landmarks: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    check: landmark_tools.LandmarkCheck | None = None

    @classmethod
    def of(cls, source_mesh: Mesh, ops_source: SpectralOperators, target_mesh: Mesh, ops_target: SpectralOperators,
           landmarks: np.ndarray | None = None, landmark_tolerance: float = landmark_tools.KEEPS_LANDMARKS_BELOW):
        score = map_quality.RoundTripScore(
            ops_source, ops_target, vertices_source=source_mesh.vertices, vertices_target=target_mesh.vertices
        )
        pair = cls(ops_source, ops_target, score,
                   refinement.SampleCells(source_mesh.vertices, refinement.ZOOMOUT_SAMPLES),
                   refinement.SampleCells(target_mesh.vertices, refinement.ZOOMOUT_SAMPLES))
        if landmarks is not None and len(landmarks):
            pair.landmarks = np.asarray(landmarks, dtype=np.int64).reshape(-1, 2)
            pair.check = landmark_tools.LandmarkCheck(pair.landmarks, source_mesh.vertices, source_mesh.faces,
                                                      target_mesh.vertices, target_mesh.faces,
                                                      tolerance=landmark_tolerance)
        return pair

    def landmark_score(self, result: "CandidateResult") -> float:
        """How far ``result``'s maps land from the landmarks' partners (:class:`LandmarkCheck`; 0 without)."""
        return 0.0 if self.check is None else self.check(result.p2p_ST, result.p2p_TS)

    def orientation(self, p2p_TS: np.ndarray) -> float:
        """The orientation agreement of a target -> source map (:func:`map_quality.orientation_agreement`)."""
        return map_quality.orientation_agreement(p2p_TS, self.ops_source, self.ops_target)


def wks_features(ops_source: SpectralOperators, ops_target: SpectralOperators) -> tuple[np.ndarray, np.ndarray]:
    """WKS descriptors of both meshes: (n_S, 100), (n_T, 100)."""
    return (descriptors.wks(ops_source.evals, ops_source.evecs, ops_source.mass),
            descriptors.wks(ops_target.evals, ops_target.evecs, ops_target.mass))


class CandidateMaker:
    """Makes the candidate maps of one pair: ``features`` maps a feature source ('learned', 'descriptors') to its
    per-vertex features (F_S (n_S, d), F_T (n_T, d)); WKS descriptors are computed here when first asked for.
    ``all_vertex_iterations`` and ``zoomout_step`` come from the plan."""

    def __init__(self, pair: Pair, features: dict[str, tuple[np.ndarray, np.ndarray]]):
        self.pair = pair
        self.features = dict(features)

    def features_of(self, source: str) -> tuple[np.ndarray, np.ndarray]:
        if source not in self.features:
            self.features[source] = wks_features(self.pair.ops_source, self.pair.ops_target)
        return self.features[source]

    def make_set(self, cset: CandidateSet, ctx: RunContext, *, span: tuple[float, float], zoomout_step: int,
                 c_only_iterations: int) -> tuple[list[CandidateResult], "_Refiner | None"]:
        """The maps of every candidate of ``cset`` (C and Q solved once for the set), before ZoomOut's all-vertex
        iterations; progress over ``span`` (from, to) of the whole job. Also returns what makes the C-only map of the
        set's pick (:meth:`c_only`; None without refinement, where the maps already carry it)."""
        lo, hi = span
        pair, opts, settings = self.pair, cset.options, cset.settings
        ops_source, ops_target = pair.ops_source, pair.ops_target
        features_source, features_target = self.features_of(cset.features)
        started = ctx.stage(cset.stage_prefix + "functional maps", lo)
        landmarks = pair.landmarks if cset.landmark_weight > 0 and len(pair.landmarks) else None
        solved_source, solved_target = features_source, features_target
        if landmarks is not None:
            solved_source, solved_target = landmark_tools.with_landmark_columns(
                features_source, features_target, ops_source, ops_target, landmarks, weight=cset.landmark_weight)
        C_ST, C_TS = _functional_maps(solved_source, solved_target, ops_source, ops_target, opts.k_init, settings,
                                      operator_columns=features_source.shape[1])
        Q_ST, Q_TS = _complex_functional_maps(solved_source, solved_target, ops_source, ops_target, opts.k_conn,
                                              settings)
        ctx.add_time("functional maps", started)
        features = reduced(features_source, features_target, settings.zoomout_feature_dims)

        if not opts.refine:
            started = ctx.stage(cset.stage_prefix + "point map", lo + 0.05 * (hi - lo))
            p2p_TS, p2p_ST = refinement.pin_maps(
                *_recover(opts.recovery, C_ST, C_TS, Q_ST, Q_TS, ops_source, ops_target, opts.q_weight), landmarks)
            c_only = (refinement.pin_maps(*_recover("c", C_ST, C_TS, Q_ST, Q_TS, ops_source, ops_target,
                                                    opts.q_weight), landmarks)[1]
                      if cset.compare_c_only else None)
            ctx.add_time("point map", started)
            spec = cset.candidates[0]
            result = CandidateResult(spec, p2p_TS, p2p_ST, C_ST, Q_ST, c_only, opts, pair.score(p2p_ST, p2p_TS),
                                     features, settings.commutativity_weight)
            self._record(ctx, result)
            return [result], None

        # ZoomOut makes its own first point maps from C (and Q) on its samples
        start_refine = lo + 0.05 * (hi - lo)
        started = ctx.stage(cset.stage_prefix + "refinement", start_refine)
        orientation = {}
        if opts.recovery == "cq":
            orientation = dict(
                fields_TS=recovery.field_embeddings(Q_ST, ops_source, ops_target),
                fields_ST=recovery.field_embeddings(Q_TS, ops_target, ops_source),
                q_weight=opts.q_weight,
            )
        refiner = _Refiner(pair, C_ST, C_TS, features, settings.commutativity_weight, opts.refine_k, zoomout_step,
                           cset.stage_prefix, ctx, landmarks, cset.landmark_row_weight)
        # candidates are compared before ZoomOut's all-vertex iterations, which then run once, for the one kept
        runs = len(cset.candidates) + cset.compare_c_only
        refiner.bounds = np.linspace(start_refine, hi, runs + 1)
        refiner.c_only_iterations = c_only_iterations
        results = []
        for run, spec in enumerate(cset.candidates):
            p2p_TS, p2p_ST, C_final = refiner(refiner.bounds[run], refiner.bounds[run + 1], orientation,
                                              spec.feature_weight, spec.soft_maps, full_iterations=0)
            result = CandidateResult(spec, p2p_TS, p2p_ST, C_final, Q_ST, None,
                                     dataclasses.replace(opts, feature_weight=spec.feature_weight),
                                     pair.score(p2p_ST, p2p_TS), features, settings.commutativity_weight,
                                     landmark_row_weight=cset.landmark_row_weight if landmarks is not None else None)
            self._record(ctx, result)
            results.append(result)
        ctx.add_time("refinement", started)
        return results, refiner

    def c_only(self, refiner: "_Refiner", kept: CandidateResult, ctx: RunContext) -> CandidateResult:
        """``kept`` with the C-only map of its set (ZoomOut without Q's fields, at the kept feature weight)."""
        started = time.perf_counter()
        c_only = refiner(refiner.bounds[-2], refiner.bounds[-1], {}, kept.options.feature_weight,
                         kept.spec.soft_maps, full_iterations=refiner.c_only_iterations)[1]
        ctx.add_time("refinement", started)
        return dataclasses.replace(kept, c_only_ST=c_only)

    def finished(self, maps: CandidateResult, iterations: int, ctx: RunContext | None = None) -> CandidateResult:
        """``maps`` after ``iterations`` of ZoomOut's all-vertex iterations (unchanged without refinement)."""
        if not maps.options.refine:
            return maps
        pair = self.pair
        steering = {}
        if maps.landmark_row_weight is not None:
            steering = dict(landmarks=pair.landmarks, landmark_weight=maps.landmark_row_weight)
        p2p_TS, p2p_ST, C_ST = refinement.refine_on_all_vertices(
            maps.p2p_TS, maps.p2p_ST, maps.C, pair.ops_source, pair.ops_target, cells_source=pair.cells_source,
            cells_target=pair.cells_target, iterations=iterations, features=maps.features,
            feature_weight=maps.options.feature_weight, commutativity_weight=maps.commutativity_weight,
            should_stop=None if ctx is None else ctx.should_stop, **steering,
        )
        return dataclasses.replace(maps, p2p_TS=p2p_TS, p2p_ST=p2p_ST, C=C_ST, inconsistency=pair.score(p2p_ST, p2p_TS))

    def _record(self, ctx: RunContext, result: CandidateResult, *, finished: bool = False, name: str | None = None):
        spec, p2p_TS = result.spec, result.p2p_TS
        ops_source, ops_target = self.pair.ops_source, self.pair.ops_target
        ctx.trace.candidates.append(CandidateRecord(
            name or spec.name, spec.features, result.options.feature_weight, spec.soft_maps and result.options.refine,
            result.inconsistency, finished,
            measure=lambda: map_quality.orientation_agreement(p2p_TS, ops_source, ops_target),
        ))

    def record(self, ctx: RunContext, result: CandidateResult, name: str) -> None:
        """Add finished maps (a set's finished pick, the fused maps) to the trace under ``name``."""
        self._record(ctx, result, finished=result.options.refine, name=name)


class _Refiner:
    """ZoomOut from one set's C_ST (k, k) and C_TS (k, k) (:func:`matcher.refine.zoomout.zoomout`), for each of its
    candidates; progress reported under the set's 'refinement' stage."""

    def __init__(self, pair, C_ST, C_TS, features, commutativity_weight, refine_k, step, stage_prefix, ctx,
                 landmarks=None, landmark_row_weight=0.0):
        self.pair, self.C_ST, self.C_TS, self.features = pair, C_ST, C_TS, features
        self.commutativity_weight, self.refine_k, self.step = commutativity_weight, refine_k, step
        self.stage_prefix, self.ctx = stage_prefix, ctx
        # only a steered set passes landmarks on, so that ZoomOut without them runs its plain code
        self.steering = {} if landmarks is None else dict(landmarks=landmarks, landmark_weight=landmark_row_weight)
        self.bounds = None
        self.c_only_iterations = 0

    def __call__(self, a, b, fields, feature_weight, soft_maps, full_iterations):
        pair, ctx = self.pair, self.ctx
        return refinement.zoomout(
            self.C_ST, self.C_TS, pair.ops_source, pair.ops_target, cells_source=pair.cells_source,
            cells_target=pair.cells_target, k_end=self.refine_k, step=self.step, should_stop=ctx.should_stop,
            progress=lambda f: ctx.report(self.stage_prefix + "refinement", a + (b - a) * f),
            full_iterations=full_iterations, features=self.features, feature_weight=feature_weight,
            commutativity_weight=self.commutativity_weight, soft_maps=soft_maps, **fields, **self.steering,
        )


def reduced(features_source, features_target, dims):
    """The features (n_S, d), (n_T, d) projected on the ``dims`` leading right singular vectors of both stacked
    (uncentred, so that row norms and distances are nearly kept): (n_S, dims), (n_T, dims); unchanged when d <= dims."""
    if dims is None or features_source.shape[1] <= dims:
        return features_source, features_target
    stacked = np.concatenate([features_source, features_target])
    basis = np.linalg.svd(stacked.T @ stacked, hermitian=True)[0][:, :dims]  # (d, dims)
    return features_source @ basis, features_target @ basis


def _functional_maps(features_source, features_target, ops_source, ops_target, k, settings, operator_columns=None):
    """C_ST (k, k) and C_TS (k, k) from the features' spectral coefficients (plus, when
    ``settings.operator_terms``, commutativity with the descriptors' multiplication and orientation operators, made
    from the first ``operator_columns`` columns: the descriptors without the landmark columns; None: all)."""
    coeffs_source = ops_source.spectral_coefficients(features_source, k)
    coeffs_target = ops_target.spectral_coefficients(features_target, k)
    evals_source, evals_target = ops_source.evals[:k], ops_target.evals[:k]
    if not settings.operator_terms:
        solve = functools.partial(fmap.solve_functional_map, mu=settings.mu_c, ridge=settings.ridge)
        return (solve(coeffs_source, coeffs_target, evals_source, evals_target),
                solve(coeffs_target, coeffs_source, evals_target, evals_source))
    width = features_source.shape[1] if operator_columns is None else operator_columns
    columns = np.unique(np.linspace(0, width - 1, settings.operator_count).round().astype(int))
    operators = []
    for ops, features in ((ops_source, features_source), (ops_target, features_target)):
        chosen = features[:, columns]
        operators.append(np.concatenate([ops.multiplication_operators(chosen, k), ops.orientation_operators(chosen, k)]))
    weights = np.repeat([settings.multiplication_weight, settings.orientation_weight], len(columns))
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
    return (solve(grads_source, grads_target, evals_source, evals_target),
            solve(grads_target, grads_source, evals_target, evals_source))


def _recover(recovery_kind, C_ST, C_TS, Q_ST, Q_TS, ops_source, ops_target, q_weight):
    """Initial point maps (p2p_TS (n_T,), p2p_ST (n_S,)): orientation-aware from C and Q ('cq') or from C alone."""
    if recovery_kind == "cq":
        p2p_TS = recovery.orientation_aware_pointmap(C_ST, Q_ST, ops_source, ops_target, q_weight=q_weight)
        p2p_ST = recovery.orientation_aware_pointmap(C_TS, Q_TS, ops_target, ops_source, q_weight=q_weight)
    else:
        p2p_TS = recovery.pointmap_from_fmap(C_ST, ops_source, ops_target)
        p2p_ST = recovery.pointmap_from_fmap(C_TS, ops_target, ops_source)
    return p2p_TS, p2p_ST
