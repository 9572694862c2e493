"""Which candidate maps a match returns: the most consistent, the fusion with its safeguard, the WKS orientation retry.

Every rule compares round-trip inconsistencies (:class:`matcher.spectral.map_quality.RoundTripScore`; lower is
better): :func:`most_consistent` over a list of candidate results is the basic step; :func:`select` runs a
:class:`matcher.pipeline.plan.Plan` (each candidate set's pick, its orientation retry, the WKS check, ZoomOut's
all-vertex iterations on the maps kept and the fusion) and records each decision in the run's trace. The fast
preset's fallback is :func:`needs_fallback` (its second plan runs through :func:`select` again).

With landmarks (``Pair.check``) every comparison asks the landmarks first (as
:meth:`matcher.spectral.landmarks.LandmarkCheck.preferred` does): a candidate that breaks them loses against one that
keeps them, of two that break them the one nearer to them by more than the tolerance wins, and otherwise the
round-trip inconsistency decides. Each such comparison is a LANDMARKS decision in the trace.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from matcher.pipeline import plan as planning
from matcher.pipeline.candidates import CandidateMaker, CandidateResult, CandidateSet, Pair
from matcher.pipeline.context import RunContext
from matcher.pipeline.plan import Plan
from matcher.pipeline.trace import (
    FAST_FALLBACK,
    FAST_FALLBACK_NOTE,
    FEATURE_WEIGHT,
    FUSION,
    LANDMARKS,
    ORIENTATION_RETRY,
    WKS_CHECK,
    WKS_CHECK_SKIPPED,
    WKS_KEPT_NOTE,
    Decision,
)
from matcher.spectral import map_quality


def _beats(candidate: CandidateResult, kept: CandidateResult, pair: Pair | None) -> bool:
    """Whether ``candidate`` wins against ``kept``: by the landmarks first when ``pair`` has them (one that keeps
    them beats one that breaks them; of two that break them the one nearer wins when it is nearer by more than the
    tolerance), else (between two that keep them, or two that break them about equally) by the lower round-trip
    inconsistency. The margin matters at landmarks on extremities, where two good maps can both land a little
    farther than the tolerance (TOSCA_r cat0 -> cat1 with one landmark: 0.061 and 0.061)."""
    if pair is not None and pair.check is not None:
        score_candidate, score_kept = pair.landmark_score(candidate), pair.landmark_score(kept)
        tolerance = pair.check.tolerance
        keeps_candidate, keeps_kept = score_candidate < tolerance, score_kept < tolerance
        if keeps_candidate != keeps_kept:
            return keeps_candidate
        if not keeps_candidate and abs(score_candidate - score_kept) > tolerance:
            return score_candidate < score_kept
    return candidate.inconsistency < kept.inconsistency


def more_consistent(kept: CandidateResult | None, candidate: CandidateResult, pair: Pair | None = None) -> CandidateResult:
    """Of two candidate results of one pair, the one with the lower round-trip inconsistency (``kept`` on a tie; the
    candidate when ``kept`` is None), the other's maps and rivals added to its ``rivals``. With ``pair`` and its
    landmarks, the landmarks are asked first (module docstring)."""
    if kept is None:
        return candidate
    winner, loser = (candidate, kept) if _beats(candidate, kept, pair) else (kept, candidate)
    return dataclasses.replace(winner, rivals=winner.rivals + ((loser.p2p_ST, loser.p2p_TS),) + loser.rivals)


def most_consistent(results: list[CandidateResult], pair: Pair | None = None) -> CandidateResult:
    """The result with the lowest round-trip inconsistency (the first of equals), the others as its rivals; with
    ``pair`` and its landmarks, the landmarks are asked first (module docstring)."""
    kept = None
    for result in results:
        kept = more_consistent(kept, result, pair)
    return kept


def _landmark_decision(ctx: RunContext, pair: Pair, step: str, kept: CandidateResult,
                       named: list[tuple[str, CandidateResult]]) -> bool:
    """Record the landmark agreement of the compared candidates (``named``: (label, result)) as a LANDMARKS
    decision; returns whether the landmarks, not the round-trip inconsistency, chose ``kept``."""
    if pair.check is None:
        return False
    by_inconsistency = min(named, key=lambda item: item[1].inconsistency)[1]
    decided = by_inconsistency.inconsistency < kept.inconsistency
    scores = ", ".join(f"{label} {pair.landmark_score(result):.3f}" for label, result in named)
    ctx.trace.decisions.append(Decision(
        LANDMARKS, kept.spec.name, f"{step}: landmark agreement {scores} (keeps them below {pair.check.tolerance:g}); "
        + ("the landmarks decided" if decided else "the round-trip inconsistency decided")))
    return decided


def select(plan: Plan, maker: CandidateMaker, ctx: RunContext, *, fusion_margin: float) -> CandidateResult:
    """The maps of ``plan``: the primary set's pick; with the WKS check, the more consistent of it and the WKS
    check's pick, finished by ZoomOut's all-vertex iterations and, with ``plan.fuse``, replaced by its fusion with
    the rivals when that ends more consistent (:func:`fused_if_more_consistent`)."""
    if plan.wks_check_skipped is not None:
        ctx.notes.append(plan.wks_check_skipped)
        ctx.trace.decisions.append(Decision(WKS_CHECK_SKIPPED, plan.primary.candidates[0].features,
                                            "meshes too large for the WKS check", plan.wks_check_skipped))
    check = plan.wks_check is not None
    end = planning.WKS_CHECK_BEGINS if check else planning.MAPS_END
    primary = set_pick(plan.primary, plan, maker, ctx, span=(planning.MAPS_BEGIN, end), finish=not check)
    if not check:
        ctx.trace.kept = primary.spec.name
        return primary

    started = ctx.stage("WKS check", planning.WKS_CHECK_BEGINS)
    wks = set_pick(plan.wks_check, plan, maker, ctx.untimed(), span=(planning.WKS_CHECK_BEGINS, planning.FINISH_BEGINS),
                   finish=False)
    kept = more_consistent(primary, wks, maker.pair)
    by_landmarks = _landmark_decision(ctx, maker.pair, WKS_CHECK, kept, [(primary.spec.name, primary),
                                                                         (wks.spec.name, wks)])
    note = None
    if kept.spec.features == "descriptors" and by_landmarks:
        note = (f"{WKS_KEPT_NOTE}: it keeps the landmarks (agreement {maker.pair.landmark_score(wks):.3f}) better "
                f"than the learned map ({maker.pair.landmark_score(primary):.3f})")
        ctx.notes.append(note)
    elif kept.spec.features == "descriptors":
        note = (f"{WKS_KEPT_NOTE}: its round-trip inconsistency {wks.inconsistency:.3f} is below "
                f"the learned map's {primary.inconsistency:.3f} (before ZoomOut's final all-vertex iterations)")
        ctx.notes.append(note)
    ctx.trace.decisions.append(Decision(
        WKS_CHECK, kept.spec.name, f"{kept.spec.features} map more consistent: round-trip inconsistency learned "
        f"{primary.inconsistency:.3f}, WKS {wks.inconsistency:.3f}", note))
    ctx.set_time("WKS check", started)

    last_stage = "refinement" if plan.options.refine else "point map"
    started = ctx.stage(last_stage, planning.FINISH_BEGINS)
    plain = maker.finished(kept, plan.all_vertex_iterations, ctx)
    if plain is not kept:
        maker.record(ctx, plain, kept.spec.name + ", finished")
    if maker.pair.check is not None and not maker.pair.check.tolerance > maker.pair.landmark_score(plain):
        kept, plain = _other_if_it_keeps_the_landmarks(kept, plain, wks if kept.spec.features != "descriptors"
                                                       else primary, plan, maker, ctx)
    if plan.fuse:
        kept = fused_if_more_consistent(kept, plain, plan, maker, ctx, margin=fusion_margin)
    else:
        kept = plain
    ctx.add_time(last_stage, started)
    ctx.trace.kept = kept.spec.name + (", fused" if kept.options.fuse else "")
    return kept


def _other_if_it_keeps_the_landmarks(kept: CandidateResult, plain: CandidateResult, other: CandidateResult,
                                     plan: Plan, maker: CandidateMaker, ctx: RunContext):
    """When the finished maps ``plain`` of ``kept`` break the landmarks (ZoomOut's all-vertex iterations can undo
    what the landmarks did to the sampled stage's maps), the other set's pick ``other`` is finished too and kept
    instead when it keeps them better: (kept, plain) or (other, other finished)."""
    finished = maker.finished(other, plan.all_vertex_iterations, ctx)
    maker.record(ctx, finished, other.spec.name + ", finished")
    switch = _beats(finished, plain, maker.pair)
    scores = (f"landmark agreement {kept.spec.name} {maker.pair.landmark_score(plain):.3f}, {other.spec.name} "
              f"{maker.pair.landmark_score(finished):.3f}")
    note = None
    if switch and other.spec.features == "descriptors":
        note = f"{WKS_KEPT_NOTE}: its finished maps keep the landmarks better than the learned maps ({scores})"
        ctx.notes.append(note)
    ctx.trace.decisions.append(Decision(
        LANDMARKS, (other if switch else kept).spec.name,
        f"finished maps: {scores} (keeps them below {maker.pair.check.tolerance:g})", note))
    if not switch:
        return kept, plain
    other = dataclasses.replace(other, rivals=other.rivals + ((kept.p2p_ST, kept.p2p_TS),) + kept.rivals)
    return other, dataclasses.replace(finished, rivals=other.rivals)


def set_pick(cset: CandidateSet, plan: Plan, maker: CandidateMaker, ctx: RunContext, *, span: tuple[float, float],
             finish: bool) -> CandidateResult:
    """The most consistent candidate of ``cset`` (finished when ``finish``); with the set's orientation retry rule,
    a pick whose orientation agreement is below the rule's threshold is made again with the rule's settings and the
    more consistent of the two kept. Progress over ``span``."""
    if cset.retry is None:
        return _pick(cset, plan, maker, ctx, span, finish)
    lo, hi = span
    middle = lo + planning.RETRY_SPLIT * (hi - lo)
    maps = _pick(cset, plan, maker, ctx, (lo, middle), finish)
    orientation = maker.pair.orientation(maps.p2p_TS)
    if orientation < cset.retry.below:
        retry = _pick(cset.retried(), plan, maker, ctx, (middle, hi), finish)
        kept = more_consistent(maps, retry, maker.pair)
        _landmark_decision(ctx, maker.pair, ORIENTATION_RETRY, kept, [(maps.spec.name, maps), (retry.spec.name, retry)])
        ctx.trace.decisions.append(Decision(
            ORIENTATION_RETRY, kept.spec.name, f"orientation agreement {orientation:+.2f} below {cset.retry.below}; "
            f"round-trip inconsistency {maps.inconsistency:.3f}, retry {retry.inconsistency:.3f}"))
        maps = kept
    return maps


def _pick(cset, plan, maker, ctx, span, finish):
    """The most consistent of the set's candidates (its C-only map added when asked for; finished when ``finish``)."""
    results, refiner = maker.make_set(cset, ctx, span=span, zoomout_step=plan.zoomout_step,
                                      c_only_iterations=plan.all_vertex_iterations if finish else 0)
    kept = most_consistent(results, maker.pair)
    if len(results) > 1:
        _landmark_decision(ctx, maker.pair, FEATURE_WEIGHT, kept, [(result.spec.name, result) for result in results])
        ctx.trace.decisions.append(Decision(
            FEATURE_WEIGHT, kept.spec.name, "lowest round-trip inconsistency: " + ", ".join(
                f"{result.spec.name} {result.inconsistency:.3f}" for result in results)))
    if refiner is not None and cset.compare_c_only:
        kept = maker.c_only(refiner, kept, ctx)
    if finish and kept.options.refine:
        started = time.perf_counter()
        kept = maker.finished(kept, plan.all_vertex_iterations, ctx)
        ctx.add_time("refinement", started)
        maker.record(ctx, kept, kept.spec.name + ", finished")
    return kept


def fused_if_more_consistent(maps: CandidateResult, plain: CandidateResult, plan: Plan, maker: CandidateMaker,
                             ctx: RunContext, *, margin: float) -> CandidateResult:
    """The safeguarded fusion: ``maps`` (not yet finished) fused vertex by vertex with their rivals
    (:func:`matcher.spectral.map_quality.fuse_by_round_trip` with ``margin``) and finished; kept only when its final
    round-trip inconsistency is below that of ``plain`` (``maps`` finished unfused), else ``plain``. Fusion can pull a
    whole region onto a wrong candidate (seen on SCAPE_a pairs); the final comparison caught every such pair seen
    and keeps about half of fusion's gain on the tuning sets. Costs a second set of all-vertex iterations."""
    ops_source, ops_target = maker.pair.ops_source, maker.pair.ops_target
    fused_ST, fused_TS = map_quality.fuse_by_round_trip(
        [(maps.p2p_ST, maps.p2p_TS), *maps.rivals], ops_source, ops_target, margin=margin
    )
    if np.array_equal(fused_ST, maps.p2p_ST) and np.array_equal(fused_TS, maps.p2p_TS):
        ctx.trace.decisions.append(Decision(FUSION, "unchanged", "no rival clearly more consistent anywhere"))
        return plain
    fused = maker.finished(
        dataclasses.replace(maps, p2p_ST=fused_ST, p2p_TS=fused_TS, options=dataclasses.replace(maps.options, fuse=True)),
        plan.all_vertex_iterations, ctx,
    )
    maker.record(ctx, fused, maps.spec.name + ", fused")
    kept = more_consistent(plain, fused, maker.pair)
    _landmark_decision(ctx, maker.pair, FUSION, kept, [("unfused", plain), ("fused", fused)])
    outcome = "kept" if kept.options.fuse else "rejected"
    ctx.trace.decisions.append(Decision(
        FUSION, outcome, f"finished round-trip inconsistency fused {fused.inconsistency:.3f}, unfused "
        f"{plain.inconsistency:.3f}"))
    return kept


def needs_fallback(plan: Plan, maps: CandidateResult, ctx: RunContext) -> bool:
    """Whether the fast preset's ``maps`` are to be made again with the default settings (their round-trip
    inconsistency above ``plan.fast_fallback_above``); says so in the notes and the trace."""
    if plan.fast_fallback_above is None:
        return False
    if maps.inconsistency > plan.fast_fallback_above:
        note = (f"{FAST_FALLBACK_NOTE}: the fast map's round-trip inconsistency {maps.inconsistency:.3f} is "
                f"above {plan.fast_fallback_above}")
        ctx.notes.append(note)
        ctx.trace.decisions.append(Decision(FAST_FALLBACK, "fell back", "fast preset fell back: its map is not "
                                            f"self-consistent ({maps.inconsistency:.3f} > {plan.fast_fallback_above})",
                                            note))
        return True
    ctx.trace.decisions.append(Decision(FAST_FALLBACK, "kept", f"fast map self-consistent ({maps.inconsistency:.3f} <= "
                                        f"{plan.fast_fallback_above})"))
    return False
