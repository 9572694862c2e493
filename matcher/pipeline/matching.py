"""match(): two meshes in, a dense correspondence out.

Stages: load/validate meshes -> spectral operators (disk-cached) -> per-vertex features (learned DiffusionNet, or
WKS descriptors) -> the plan (:mod:`matcher.pipeline.plan`) -> candidate maps (:mod:`matcher.pipeline.candidates`:
functional maps C and complex functional maps Q in both directions, point maps by ZoomOut or by plain recovery)
-> the selection (:mod:`matcher.pipeline.selection`) -> the confidence verdict; a map judged unreliable faces, in
turn, a second opinion (ZoomOut stopped early), the shapes' extremities and the deformable refinement
(:mod:`matcher.refine.deformable`) -> maps in the user's numbering, with the trace of how they were chosen.
"""
from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from matcher.geometry import extremities
from matcher.geometry.mesh import Mesh, load_mesh
from matcher.io.landmarks import landmarks_to_internal, validate_landmarks
from matcher.pipeline import plan as planning
from matcher.pipeline import selection
from matcher.pipeline.candidates import CandidateMaker, CandidateResult, Pair
from matcher.pipeline.context import RunContext
from matcher.pipeline.features import pair_features
from matcher.pipeline.operators import operators_of_pair
from matcher.pipeline.options import MatchOptions
from matcher.pipeline.plan import MAPS_BEGIN, plan_match
from matcher.pipeline.proxy import correspondence_through_proxy
from matcher.pipeline.result import Correspondence, to_user_numbering
from matcher.pipeline.trace import (
    CONFIDENCE,
    DEFORMABLE,
    EXTREMITIES,
    FAST_FALLBACK_NOTE,
    FLIP_NOTE,
    LANDMARKS,
    LANDMARKS_BROKEN_NOTE,
    ORIENTATION,
    SECOND_OPINION,
    UNRELIABLE_NOTE,
    Decision,
)
from matcher.pipeline.tuning import TUNING, Tuning
from matcher.progress import ProgressCallback, StopCallback
from matcher.refine.deformable import refine_deformable
from matcher.spectral import confidence, map_quality
from matcher.spectral.landmarks import LandmarkCheck
from matcher.spectral.nearest import on_device, resolve_device
from matcher.spectral.recovery import fmap_from_pointmap


def match(
    source: Mesh | str | os.PathLike,
    target: Mesh | str | os.PathLike,
    *,
    progress: ProgressCallback | None = None,
    should_stop: StopCallback | None = None,
    tuning: Tuning = TUNING,
    landmarks=None,
    **options,
) -> Correspondence:
    """Densely match ``source`` to ``target`` (Mesh objects or mesh file paths).

    ``progress(stage, fraction)`` is called along the way (fraction of the whole job in [0, 1]);
    ``should_stop()`` is checked between stages and inside long loops, and a True answer raises
    :class:`MatchCancelled`. Options: see :class:`MatchOptions`. ``tuning``: the pipeline's constants
    (:class:`matcher.pipeline.tuning.Tuning`; the shipped ``TUNING`` by default). Bad meshes raise ``MeshError``.

    ``landmarks``: pairs ``[(i_S, j_T), ...]`` (or an (L, 2) integer array) of source and target vertices known to
    correspond, in the meshes' own 0-based vertex numbering (:func:`matcher.io.landmarks.read_landmarks` reads the
    viewer's landmark files). They are checked right after the meshes are loaded (``LandmarkError``, a
    ``ValueError`` with a one-line message, before any other work) and then steer every stage: their kernel-map
    columns join C and Q, ZoomOut's fits carry their rows, every point map sends each landmark to its partner, and a
    candidate map that breaks them loses to one that keeps them (with learned features the WKS candidate always
    runs, also in the fast preset: it follows a landmark the learned map resists). ``Correspondence.landmarks`` and
    the trace say what they did (docs/benchmarks.md#landmarks). None or empty: no landmarks, the maps as without.

    BLAS runs on one thread meanwhile (restored afterwards): the dense products here are small (ZoomOut works on
    ~1000 samples) and OpenBLAS threads spinning beside torch's thread pool made a warm 5k match 2-3x slower on a
    2-core machine; the two meshes' operators are computed in two threads instead (two processes above
    ``tuning.process_operators_above`` vertices).

    ``device`` (an option, :class:`MatchOptions`): DiffusionNet, the nearest-neighbour queries and the soft maps
    run on it (:func:`matcher.spectral.nearest.on_device`); 'cuda' without a GPU raises
    :class:`matcher.spectral.nearest.DeviceUnavailable` before anything is loaded.
    """
    if not isinstance(tuning, Tuning):
        raise TypeError(f"tuning must be a matcher.pipeline.tuning.Tuning, not {type(tuning).__name__}")
    # the device first: 'cuda' without a GPU fails before any work; the result's options name the device that ran
    device = resolve_device(MatchOptions.from_kwargs(**options).device)
    with threadpool_limits(limits=1, user_api="blas"), on_device(device):
        return _match(source, target, RunContext(progress, should_stop), tuning, dict(options, device=device),
                      landmarks)


def _match(source, target, ctx: RunContext, tuning: Tuning, options: dict, landmarks=None) -> Correspondence:
    opts = MatchOptions.from_kwargs(**options)

    started = ctx.stage("loading meshes", 0.0)
    source_mesh = source if isinstance(source, Mesh) else load_mesh(Path(source))
    target_mesh = target if isinstance(target, Mesh) else load_mesh(Path(target))
    for mesh in (source_mesh, target_mesh):
        ctx.notes.extend(f"{mesh.name}: {w}" for w in mesh.warnings)
    ctx.set_time("load", started)
    user_landmarks, internal_landmarks = _checked_landmarks(landmarks, source_mesh, target_mesh)
    if max(source_mesh.n_vertices, target_mesh.n_vertices) > tuning.proxy_above:  # matched through ~5k proxies
        inner_tuning = dataclasses.replace(tuning, proxy_above=sys.maxsize)
        return correspondence_through_proxy(
            source_mesh, target_mesh, lambda s, t, inner, marks: _match(s, t, inner, inner_tuning, options, marks), ctx,
            proxy_vertices=tuning.proxy_vertices, landmarks=user_landmarks if len(user_landmarks) else None)

    started = ctx.stage("spectral operators", 0.05)
    ops_source, ops_target = operators_of_pair(source_mesh, target_mesh, opts.k, opts.k_conn,
                                               process_above=tuning.process_operators_above,
                                               should_stop=ctx.should_stop)
    ctx.set_time("operators", started)

    started = ctx.stage("features", 0.45)
    feature_source, features, network_config = pair_features(source_mesh, ops_source, target_mesh, ops_target, opts,
                                                             ctx)
    ctx.set_time("features", started)

    pair = Pair.of(source_mesh, ops_source, target_mesh, ops_target, internal_landmarks,
                   landmark_tolerance=tuning.landmark_keeps_below)
    maker = CandidateMaker(pair, {feature_source: features})

    def planned(chosen, landmark_count=len(internal_landmarks)):
        return plan_match(chosen, feature_source=feature_source, n_source=ops_source.n_vertices,
                          n_target=ops_target.n_vertices, k_source=ops_source.k, k_target=ops_target.k,
                          network_config=network_config, tuning=tuning, landmarks=landmark_count)

    plan = planned(opts)
    selection_notes = len(ctx.notes)  # the notes from here on are about the maps chosen
    maps = selection.select(plan, maker, ctx, fusion_margin=tuning.fusion_margin)
    if selection.needs_fallback(plan, maps, ctx):
        # (progress goes back to where the maps began, under a stage name that says why)
        ctx.stage(FAST_FALLBACK_NOTE, MAPS_BEGIN)
        plan = planned(dataclasses.replace(opts, fast=False))
        maps = selection.select(plan, maker, ctx, fusion_margin=tuning.fusion_margin)

    orientation = pair.orientation(maps.p2p_TS)
    verdict = _verdict(maps, orientation, source_mesh, target_mesh, pair, tuning)
    if not verdict.reliable and plan.second_opinion_refine_k is not None:
        second = planned(dataclasses.replace(plan.options, refine_k=plan.second_opinion_refine_k))
        maps, orientation, verdict = _second_opinion(maps, orientation, verdict, second, maker, ctx, selection_notes,
                                                     source_mesh, target_mesh, tuning)
        if not verdict.reliable and tuning.extremity_opinion:
            maps, orientation, verdict = _extremity_opinion(maps, orientation, verdict, plan.options, planned, maker,
                                                            ctx, selection_notes, source_mesh, target_mesh, tuning)
        if not verdict.reliable and tuning.deformable_opinion:
            maps, orientation, verdict = _deformable_opinion(maps, orientation, verdict, maker.pair, ctx, source_mesh,
                                                             target_mesh, tuning)
    if orientation < 0:
        note = (f"{FLIP_NOTE}, left and right swapped: its orientation agreement is "
                f"{orientation:+.2f} (+1 keeps orientation, -1 is a mirror image)")
        ctx.notes.append(note)
        ctx.trace.decisions.append(Decision(ORIENTATION, "flipped?", f"orientation agreement {orientation:+.2f}", note))
    else:
        ctx.trace.decisions.append(Decision(ORIENTATION, "ok", f"orientation agreement {orientation:+.2f}"))
    if pair.check is not None:
        _landmark_verdict(pair, maps, ctx)
    _record_confidence(verdict, ctx)
    ctx.report("done", 1.0)
    ctx.timings["total"] = sum(ctx.timings.values())
    return Correspondence(
        source=source_mesh,
        target=target_mesh,
        source_to_target=to_user_numbering(maps.p2p_ST, source_mesh, target_mesh),
        target_to_source=to_user_numbering(maps.p2p_TS, target_mesh, source_mesh),
        c_only_source_to_target=(None if maps.c_only_ST is None
                                 else to_user_numbering(maps.c_only_ST, source_mesh, target_mesh)),
        C=maps.C,
        Q=maps.Q,
        options=maps.options,
        inconsistency=maps.inconsistency,
        orientation=orientation,
        timings=ctx.timings,
        warnings=ctx.notes,
        feature_source=maps.spec.features,
        trace=ctx.trace,
        confidence=verdict,
        landmarks=user_landmarks,
    )


def _checked_landmarks(landmarks, source_mesh: Mesh, target_mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """The landmark pairs given to :func:`match`, checked: (user ids (L, 2), internal ids (L', 2)) int64; (0, 2)
    each when there are none. Raises LandmarkError."""
    if landmarks is None:
        empty = np.zeros((0, 2), dtype=np.int64)
        return empty, empty
    user = validate_landmarks(landmarks, source_mesh.n_input_vertices, target_mesh.n_input_vertices)
    return user, (landmarks_to_internal(user, source_mesh, target_mesh) if len(user) else user)


def _landmark_verdict(pair: Pair, maps, ctx: RunContext) -> None:
    """Whether the returned maps keep the landmarks, in the trace; a note when they break them."""
    score = pair.landmark_score(maps)
    count = len(pair.landmarks)
    reason = (f"landmark agreement {score:.3f} of the returned maps ({count} landmark pair{'s' if count != 1 else ''}; "
              f"kept below {pair.check.tolerance:g})")
    if score < pair.check.tolerance:
        ctx.trace.decisions.append(Decision(LANDMARKS, "kept", reason))
        return
    note = (f"{LANDMARKS_BROKEN_NOTE}: around the landmarks the map lands {score:.3f} (x sqrt(area)) from their "
            "partners; check that each pair marks the same point on both shapes")
    ctx.notes.append(note)
    ctx.trace.decisions.append(Decision(LANDMARKS, "broken", reason, note))


def _verdict(maps, orientation: float, source_mesh: Mesh, target_mesh: Mesh, pair: Pair,
             tuning: Tuning) -> confidence.MapConfidence:
    """The confidence verdict of ``maps`` (:mod:`matcher.spectral.confidence`, limits from ``tuning``)."""
    limits = confidence.ConfidenceLimits(inconsistency=tuning.confidence_max_inconsistency,
                                         orientation=tuning.confidence_min_orientation,
                                         coverage=tuning.confidence_min_coverage, tear=tuning.confidence_max_tear)
    return confidence.assess_maps(
        maps.p2p_ST, maps.p2p_TS, vertices_source=source_mesh.vertices, faces_source=source_mesh.faces,
        vertices_target=target_mesh.vertices, faces_target=target_mesh.faces, areas_source=pair.ops_source.mass,
        areas_target=pair.ops_target.mass, inconsistency=maps.inconsistency, orientation=orientation, limits=limits)


def _second_opinion(maps, orientation, verdict, plan, maker: CandidateMaker, ctx: RunContext, selection_notes: int,
                    source_mesh: Mesh, target_mesh: Mesh, tuning: Tuning):
    """An unreliable learned map against a second opinion: the selection of ``plan`` (the same match with ZoomOut
    stopped early: the high frequencies of a large ZoomOut assume a near-isometry, which pairs unlike the training
    shapes are not). The maps whose verdict fails fewer criteria are kept, the lower round-trip inconsistency breaking
    ties (with landmarks, maps that keep them win first); their selection's notes replace the first one's
    (``ctx.notes[selection_notes:]``). Returns ``(maps, orientation, verdict)`` of the maps kept."""
    started = ctx.stage("second opinion", planning.FINISH_BEGINS)
    kept_name = ctx.trace.kept
    inner = RunContext(ctx.progress, ctx.should_stop, {}, [], ctx.trace)
    other = selection.select(plan, maker, inner, fusion_margin=tuning.fusion_margin)
    other_name = f"{ctx.trace.kept} (ZoomOut to k {plan.options.refine_k})"
    other_orientation = maker.pair.orientation(other.p2p_TS)
    other_verdict = _verdict(other, other_orientation, source_mesh, target_mesh, maker.pair, tuning)

    better = _rank(other, other_verdict, maker.pair) < _rank(maps, verdict, maker.pair)
    ctx.trace.kept = other_name if better else kept_name
    ctx.trace.decisions.append(Decision(
        SECOND_OPINION, ctx.trace.kept,
        f"criteria failed: first maps {len(verdict.reasons)} ({verdict.criteria()}), second opinion (ZoomOut to k "
        f"{plan.options.refine_k}) {len(other_verdict.reasons)} ({other_verdict.criteria()})"))
    ctx.set_time("second opinion", started)
    if better:
        ctx.notes[selection_notes:] = inner.notes
        return other, other_orientation, other_verdict
    return maps, orientation, verdict


def _rank(maps, verdict: confidence.MapConfidence, pair: Pair) -> tuple[bool, int, float]:
    """How the unreliable path orders two candidate maps of one pair (lower is better): maps that break the
    landmarks after maps that keep them, then by the number of criteria their verdict fails, then by round-trip
    inconsistency."""
    breaks = pair.check is not None and not pair.landmark_score(maps) < pair.check.tolerance
    return breaks, len(verdict.reasons), maps.inconsistency


def _extremity_opinion(maps, orientation, verdict, options, planned, maker: CandidateMaker, ctx: RunContext,
                       selection_notes: int, source_mesh: Mesh, target_mesh: Mesh, tuning: Tuning):
    """An unreliable map against the shapes' extremities (:mod:`matcher.geometry.extremities`): the two best
    assignments of the limb-length model (usually one and its left-right mirror) are the candidates' sides, used only
    when the third-best explains the distances clearly worse (``tuning.extremity_min_gap``; quadrupeds' front and
    hind legs are often confused, a human's arms and legs not).

    - The map sends the source extremities within ``tuning.extremity_follows_below`` of their partners on one side: it
      follows them closely enough and is kept.
    - It lands nearer than ``tuning.extremity_agrees_below`` to one side's partners (a stretched limb pulled the map
      off, its side right): the pair is matched again with that side's extremity pairs as landmarks.
    - It contradicts both sides (an arm on a leg, a head on a tail): the pair is matched again with each side's
      extremity pairs as landmarks, and the side whose maps are nearer a proper rigid motion
      (:func:`matcher.spectral.map_quality.rigid_misfit`: a mirror image needs a reflection) is taken.

    Maps held to the nearer side replace the map only when they keep those landmarks and are nearer a rigid motion
    than it (a quadruped's front and hind legs can fool the limb-length model; the map it makes then bends more); of
    both sides, the one whose maps keep them wins, and when neither side's maps keep theirs the map stays (the
    extremities were no help: a stretched quadruped's tail taken for a leg). ``planned(options, count)`` is the plan
    with that many landmarks. Returns ``(maps, orientation, verdict)`` of the maps kept."""
    started = ctx.stage("extremities", planning.FINISH_BEGINS)
    ranked = extremities.match_extremities(extremities.find_extremities(source_mesh.vertices, source_mesh.faces),
                                           extremities.find_extremities(target_mesh.vertices, target_mesh.faces))
    kept_because, to_try = None, []  # why the map stays, when it does; the sides to match with
    if len(ranked) < 3:
        kept_because = "fewer than 3 extremities on a shape"
    elif ranked[2].residual / max(ranked[1].residual, 1e-12) < tuning.extremity_min_gap:
        kept_because = (f"the extremities' matching is ambiguous (limb-length residuals {ranked[0].residual:.4f} / "
                        f"{ranked[1].residual:.4f} / {ranked[2].residual:.4f}: the third is within "
                        f"{tuning.extremity_min_gap:g}x the second)")
    else:
        sides = [dataclasses.replace(maker.pair, landmarks=side.pairs, check=LandmarkCheck(
            side.pairs, source_mesh.vertices, source_mesh.faces, target_mesh.vertices, target_mesh.faces,
            tolerance=tuning.landmark_keeps_below)) for side in ranked[:2]]
        agreement = [side.check(maps.p2p_ST, maps.p2p_TS) for side in sides]
        nearer = int(np.argmin(agreement))
        residuals = f"limb-length residuals {ranked[0].residual:.4f} / {ranked[1].residual:.4f}"
        lands = f"agreement {agreement[0]:.3f} / {agreement[1]:.3f}, {residuals}"
        if agreement[nearer] < tuning.extremity_follows_below:
            kept_because = f"the map follows the matched extremities (landmark {lands})"
        elif agreement[nearer] < tuning.extremity_agrees_below:
            to_try, why = [nearer], f"the map's extremities drifted from those of the side it follows (landmark {lands})"
        else:
            to_try, why = [0, 1], f"the map's extremities contradicted the shapes' own (landmark {lands})"
    first_name, features, tried = ctx.trace.kept, maker.features, []
    for index in to_try:
        inner = RunContext(ctx.progress, ctx.should_stop, {}, [], ctx.trace)
        side_maker = CandidateMaker(sides[index], features)
        side_maps = selection.select(planned(options, len(sides[index].landmarks)), side_maker, inner,
                                     fusion_margin=tuning.fusion_margin)
        features = side_maker.features  # the WKS descriptors, once computed, serve the other side too
        misfit = map_quality.rigid_misfit(side_maps.p2p_ST, source_mesh.vertices, target_mesh.vertices,
                                          maker.pair.ops_source.mass)
        tried.append(_SideMatch(index, side_maps, sides[index].check.keeps(side_maps.p2p_ST, side_maps.p2p_TS),
                                misfit, maker.pair.orientation(side_maps.p2p_TS), inner.notes, ctx.trace.kept))
    own_misfit = ""  # the drifted map's, which the map held to its side must beat
    if len(tried) == 1:
        misfit = map_quality.rigid_misfit(maps.p2p_ST, source_mesh.vertices, target_mesh.vertices,
                                          maker.pair.ops_source.mass)
        own_misfit = f"; the map's rigid misfit {misfit:.3f}"
        if not tried[0].keeps or tried[0].misfit >= misfit:
            kept_because = (f"{why}; the map made with them keeps them {tried[0].keeps}, rigid misfit "
                            f"{tried[0].misfit:.3f}{own_misfit}")
    elif len(tried) == 2 and not any(side.keeps for side in tried):
        kept_because = (f"{why}; the maps made with either side's extremities break them (rigid misfit "
                        f"{tried[0].misfit:.3f} / {tried[1].misfit:.3f})")
    if kept_because is not None:
        ctx.trace.kept = first_name
        ctx.trace.decisions.append(Decision(EXTREMITIES, first_name, kept_because))
        ctx.set_time("extremities", started)
        return maps, orientation, verdict
    best = max(tried, key=lambda side: (side.keeps, -side.misfit))
    side_verdict = _verdict(best.maps, best.orientation, source_mesh, target_mesh, maker.pair, tuning)
    note = f"{why}: matched again with {len(sides[0].landmarks)} extremity pairs as landmarks"
    ctx.trace.kept = f"{best.name} (extremity landmarks)"
    outcomes = "; ".join(side.outcome() for side in tried)
    ctx.trace.decisions.append(Decision(EXTREMITIES, ctx.trace.kept, f"{first_name}: {why}; {outcomes}{own_misfit}",
                                        note))
    ctx.notes[selection_notes:] = [*best.notes, note]
    ctx.set_time("extremities", started)
    return best.maps, best.orientation, side_verdict


@dataclasses.dataclass(frozen=True)
class _SideMatch:
    """The pair matched again with one side's extremity pairs as landmarks (:func:`_extremity_opinion`): ``side``
    (0 or 1), its ``maps``, whether they ``keeps`` those landmarks, their rigid misfit and orientation agreement, the
    notes of its selection and the name of the candidate it kept."""

    side: int
    maps: CandidateResult
    keeps: bool
    misfit: float
    orientation: float
    notes: list[str]
    name: str

    def outcome(self) -> str:
        return (f"side {self.side + 1}: keeps them {self.keeps}, rigid misfit {self.misfit:.3f}, orientation "
                f"agreement {self.orientation:+.2f}")


def _deformable_opinion(maps, orientation, verdict, pair: Pair, ctx: RunContext, source_mesh: Mesh,
                        target_mesh: Mesh, tuning: Tuning):
    """An unreliable map against itself refined with the shapes smoothly displaced onto each other
    (:func:`matcher.refine.deformable.refine_deformable`; ZoomOut's spectral embedding alone assumes a near-isometry).
    The refined maps are kept when they rank better (:func:`_rank`, as in the second opinion); their C_ST is the
    refined T -> S map's projection on the eigenfunctions (the size of the first C), Q the first one's. Returns
    ``(maps, orientation, verdict)`` of the maps kept."""
    started = ctx.stage("deformable refinement", planning.FINISH_BEGINS)
    p2p_ST, p2p_TS = refine_deformable(
        maps.p2p_ST, maps.p2p_TS, source_mesh.vertices, source_mesh.faces, pair.ops_source, target_mesh.vertices,
        target_mesh.faces, pair.ops_target, sizes=tuning.deformable_sizes,
        coordinate_weight=tuning.deformable_coordinate_weight, normal_weight=tuning.deformable_normal_weight,
        should_stop=ctx.should_stop)
    k_target, k_source = maps.C.shape
    C_ST = fmap_from_pointmap(p2p_TS, pair.ops_source, pair.ops_target, k_source, k_target)
    refined = dataclasses.replace(maps, p2p_ST=p2p_ST, p2p_TS=p2p_TS, C=C_ST, inconsistency=pair.score(p2p_ST, p2p_TS),
                                  rivals=())
    refined_orientation = pair.orientation(p2p_TS)
    refined_verdict = _verdict(refined, refined_orientation, source_mesh, target_mesh, pair, tuning)
    better = _rank(refined, refined_verdict, pair) < _rank(maps, verdict, pair)
    moved = map_quality.mean_image_shift(maps.p2p_ST, p2p_ST, target_mesh.vertices, pair.ops_target.mass)
    first_name = ctx.trace.kept
    if better:
        ctx.trace.kept = f"{first_name} (deformable refinement)"
    ctx.trace.decisions.append(Decision(
        DEFORMABLE, ctx.trace.kept,
        f"criteria failed: the map {len(verdict.reasons)} ({verdict.criteria()}), round-trip inconsistency "
        f"{maps.inconsistency:.3f}; refined {len(refined_verdict.reasons)} ({refined_verdict.criteria()}), "
        f"{refined.inconsistency:.3f}; the refinement moved the images by {moved:.3f} on average (x sqrt(area))"))
    ctx.set_time("deformable refinement", started)
    if better:
        return refined, refined_orientation, refined_verdict
    return maps, orientation, verdict


def _record_confidence(verdict: confidence.MapConfidence, ctx: RunContext) -> None:
    """The verdict in the trace, and a note in the warnings when the maps are unreliable."""
    note = None
    if not verdict.reliable:
        note = (f"{UNRELIABLE_NOTE}: {'; '.join(verdict.reasons)}. Place a few landmark pairs on matching points "
                "and rematch (viewer: landmark mode; CLI: --landmarks FILE)")
        ctx.notes.append(note)
    ctx.trace.decisions.append(Decision(CONFIDENCE, "reliable" if verdict.reliable else "unreliable",
                                        verdict.criteria(), note))
