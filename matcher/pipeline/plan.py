"""The plan of a match: what will run, decided in one place from the options, the feature source and the mesh sizes.

:func:`plan_match` is pure (no mesh, no array): it applies the fast preset, the per-feature-source defaults (learned
features or WKS descriptors, with the options' overrides) and the large-mesh rules, and declares the candidate sets
(:class:`matcher.pipeline.candidates.CandidateSet`): the feature source's own candidates, then, with learned features
and ``wks_check``, the WKS check's. With landmarks every set is steered by them (``CandidateSet.landmark_weight``),
and with learned features the WKS check always runs (also in the fast preset and on large meshes): its WKS candidate
with the landmark columns is the one that follows a landmark when the learned map resists (docs/benchmarks.md#landmarks).
:mod:`matcher.pipeline.selection` runs a plan.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from matcher.geometry.operators import DEFAULT_K
from matcher.pipeline.candidates import CandidateSet, CandidateSpec, FeatureSettings, OrientationRetry
from matcher.pipeline.options import MatchOptions
from matcher.pipeline.tuning import TUNING, Tuning

# progress (fractions of the whole job) where the candidate maps begin, where the WKS check begins, where the
# selection finishes the maps after it, and where the maps end without it
MAPS_BEGIN = 0.6
WKS_CHECK_BEGINS = 0.85
FINISH_BEGINS = 0.95
MAPS_END = 0.98
# the share of a set's progress span its first maps take when an orientation retry may follow
RETRY_SPLIT = 0.6


@dataclass(frozen=True)
class Plan:
    """What a match runs. ``options``: the options asked for with the fast preset applied. ``primary``: the
    candidates of ``feature_source`` ('learned' or 'descriptors'); ``wks_check``: the WKS check's candidates (None
    when it does not run; ``wks_check_skipped`` is then the note saying why, when it was asked for and the meshes are
    large). ``fuse``: the WKS check fuses the candidates (with its safeguard). ``all_vertex_iterations``: ZoomOut's
    all-vertex iterations on the kept maps; ``zoomout_step``: ZoomOut's size step. ``fast_fallback_above``: with the
    fast preset and learned features, the round-trip inconsistency above which the maps are made again with the
    default settings (None: no fallback). ``landmarks``: how many landmark pairs steer the sets (0: none).
    ``second_opinion_refine_k``: when the maps' confidence verdict is unreliable, the match is made again with
    ZoomOut stopped at this size and the better verdict kept (``matcher.pipeline.matching``; None where it does not
    apply: other features, no refinement, a ``refine_k`` of the user's, landmarks)."""

    options: MatchOptions
    feature_source: str
    primary: CandidateSet
    wks_check: CandidateSet | None
    fuse: bool
    all_vertex_iterations: int
    zoomout_step: int
    fast_fallback_above: float | None
    wks_check_skipped: str | None = None
    second_opinion_refine_k: int | None = None
    landmarks: int = 0

    @property
    def candidate_sets(self) -> tuple[CandidateSet, ...]:
        """The sets in the order they run."""
        return (self.primary,) if self.wks_check is None else (self.primary, self.wks_check)


def with_preset(options: MatchOptions, tuning: Tuning = TUNING) -> MatchOptions:
    """``options`` with the fast preset's settings applied when ``options.fast`` (see MatchOptions.fast): no WKS
    check, and the preset's feature weight, all-vertex iterations and ZoomOut step where the options leave them None."""
    if not options.fast:
        return options
    return dataclasses.replace(
        options, wks_check=False,
        feature_weight=tuning.fast_feature_weight if options.feature_weight is None else options.feature_weight,
        all_vertex_iterations=(tuning.fast_all_vertex_iterations if options.all_vertex_iterations is None
                               else options.all_vertex_iterations),
        zoomout_step=tuning.fast_zoomout_step if options.zoomout_step is None else options.zoomout_step,
    )


def learned_settings(network_config: dict, tuning: Tuning = TUNING) -> FeatureSettings:
    """The solve settings of learned features: the mu and ridge the network was trained with (its config's
    ``fmap_mu``, ``complex_fmap_mu`` and ``fmap_ridge``), the rest from ``tuning``."""
    return FeatureSettings(
        k_init=tuning.learned_k_init,
        mu_c=float(network_config["fmap_mu"]),
        mu_q=float(network_config["complex_fmap_mu"]),
        ridge=float(network_config.get("fmap_ridge", 0.0)),
        q_weight=tuning.learned_q_weight,
        refine_k=DEFAULT_K,
        operator_terms=False,
        zoomout_feature_dims=tuning.learned_zoomout_feature_dims,
        commutativity_weight=tuning.learned_commutativity,
    )


def descriptor_settings(tuning: Tuning = TUNING) -> FeatureSettings:
    """The solve settings of WKS descriptors (C with the descriptors' operator terms)."""
    return FeatureSettings(
        k_init=tuning.descriptor_k_init, mu_c=tuning.descriptor_mu, mu_q=tuning.descriptor_mu, ridge=0.0,
        q_weight=tuning.descriptor_q_weight, refine_k=tuning.descriptor_refine_k, operator_terms=True,
        operator_count=tuning.descriptor_operator_count,
        multiplication_weight=tuning.descriptor_multiplication_weight,
        orientation_weight=tuning.descriptor_orientation_weight,
        commutativity_weight=tuning.descriptor_commutativity,
    )


def plan_match(
    options: MatchOptions,
    *,
    feature_source: str,
    n_source: int,
    n_target: int,
    k_source: int | None = None,
    k_target: int | None = None,
    network_config: dict | None = None,
    tuning: Tuning = TUNING,
    landmarks: int = 0,
) -> Plan:
    """The plan of a match with ``options`` between meshes of ``n_source`` and ``n_target`` (internal) vertices with
    ``k_source`` / ``k_target`` eigenpairs computed (None: ``options.k``), on ``feature_source`` features
    ('learned': ``network_config`` is the network's config, see :func:`learned_settings`), steered by ``landmarks``
    landmark pairs (0: none)."""
    if feature_source not in ("learned", "descriptors"):
        raise ValueError(f"feature_source must be 'learned' or 'descriptors', not {feature_source!r}")
    if feature_source == "learned" and network_config is None:
        raise ValueError("learned features need the network's config (network_config)")
    if landmarks < 0:
        raise ValueError(f"landmarks must be a count >= 0, not {landmarks}")
    opts = with_preset(options, tuning)
    k_available = min(opts.k if k_source is None else k_source, opts.k if k_target is None else k_target)
    large = max(n_source, n_target) > tuning.large_mesh_vertices
    check = feature_source == "learned" and opts.wks_check
    skipped = None
    if landmarks and feature_source == "learned":
        check = True  # the WKS candidate with the landmark columns follows a landmark the learned map resists
    elif check and large:
        skipped = (f"WKS check skipped: meshes over {tuning.large_mesh_vertices} vertices keep the learned map "
                   "(round-trip inconsistency in the result)")
        check = False

    descriptor_retry = OrientationRetry(tuning.descriptor_retry_below, tuning.descriptor_retry_orientation_weight)
    if feature_source == "learned":
        primary = _candidate_set(opts, "learned", learned_settings(network_config, tuning),
                                 tuning.learned_feature_weights, tuning.learned_soft_maps, None, k_available,
                                 apply_user_overrides=True)
    else:
        primary = _candidate_set(opts, "descriptors", descriptor_settings(tuning), tuning.descriptor_feature_weights,
                                 False, descriptor_retry, k_available, apply_user_overrides=True)
    wks_check = None
    if check:  # the WKS check keeps the descriptor path's own settings
        wks_check = _candidate_set(opts, "descriptors", descriptor_settings(tuning), tuning.descriptor_feature_weights,
                                   False, descriptor_retry, k_available, apply_user_overrides=False,
                                   stage_prefix="WKS check: ")
    if landmarks:
        steering = dict(landmark_weight=tuning.landmark_column_weight, landmark_row_weight=tuning.landmark_row_weight)
        primary = dataclasses.replace(primary, **steering)
        wks_check = None if wks_check is None else dataclasses.replace(wks_check, **steering)
    second_opinion = None
    if feature_source == "learned" and opts.refine and opts.refine_k is None and not landmarks:
        second_opinion = tuning.second_opinion_refine_k
    if opts.all_vertex_iterations is not None:
        iterations = opts.all_vertex_iterations
    else:
        iterations = 1 if large else tuning.all_vertex_iterations
    return Plan(
        options=opts, feature_source=feature_source, primary=primary, wks_check=wks_check,
        fuse=check and opts.refine and opts.fuse and not opts.fast, all_vertex_iterations=iterations,
        zoomout_step=opts.zoomout_step or tuning.zoomout_step,
        fast_fallback_above=tuning.fast_fallback_above if opts.fast and feature_source == "learned" else None,
        wks_check_skipped=skipped, landmarks=int(landmarks), second_opinion_refine_k=second_opinion,
    )


def _candidate_set(opts, features, settings, feature_weights, soft_maps, retry, k_available, *,
                   apply_user_overrides, stage_prefix=""):
    """One feature source's :class:`CandidateSet`: one candidate per feature weight (ZoomOut runs once for each and
    the most consistent is kept; one candidate without refinement), soft maps for those with features in their
    queries where the source allows them and the options do. ``apply_user_overrides``: the options' mu / q_weight /
    refine_k / k_init / feature_weight replace the source's settings (off for the WKS check)."""
    if apply_user_overrides and opts.mu is not None:
        settings = dataclasses.replace(settings, mu_c=opts.mu, mu_q=opts.mu)
    if apply_user_overrides and opts.feature_weight is not None:
        feature_weights = (opts.feature_weight,)

    def resolved(name):  # the options as used (also what the result reports): None picks the source's setting
        value = getattr(opts, name)
        return getattr(settings, name) if value is None or not apply_user_overrides else value

    applied = dataclasses.replace(
        opts, q_weight=resolved("q_weight"), refine_k=resolved("refine_k"), feature_weight=feature_weights[0],
        # fuse: not applied to these maps; the WKS check sets it on the fused maps it keeps
        k_init=min(resolved("k_init"), opts.k, k_available), fuse=False,
    )
    label = "learned" if features == "learned" else "WKS"
    if opts.refine:
        specs = []
        for weight in feature_weights:
            soft = opts.soft_maps and soft_maps and weight > 0
            specs.append(CandidateSpec(f"{label} w={weight:g}{' soft' if soft else ''}", features, weight, soft))
        specs = tuple(specs)
    else:
        specs = (CandidateSpec(f"{label}, no refinement", features, feature_weights[0]),)
    return CandidateSet(features, settings, applied, specs, retry, stage_prefix,
                        compare_c_only=opts.compare_c_only and opts.recovery != "c")
