"""Tests of matcher.pipeline: match on the synthetic creature pair (posed, independently remeshed, ground truth),
the plan, the selection and the trace.

Accuracy is the mean geodesic error on B between the matched vertex and the ground-truth vertex, divided by
sqrt(area of B), averaged over the vertices of A (the benchmark protocol).
"""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from matcher.benchmark.synthetic import make_creature_pair
from matcher.geometry.geodesics import geodesic_distances, surface_area
from matcher.geometry.mesh import mesh_from_arrays
from matcher.learning import learned
from matcher.pipeline import (
    FAST_FALLBACK_NOTE,
    FLIP_NOTE,
    TUNING,
    WKS_KEPT_NOTE,
    Correspondence,
    MatchCancelled,
    MatchOptions,
    Tuning,
    candidates,
    match,
    selection,
    trace,
)
from matcher.pipeline.context import RunContext
from matcher.pipeline.plan import plan_match
from matcher.spectral import map_quality
from tests.meshfiles import write_off

VARIANTS = [("cq", True), ("c", True), ("cq", False), ("c", False)]
# mean normalised geodesic error bounds (measured values in the comments of test_accuracy)
ERROR_BOUNDS = {("cq", True): 0.08, ("c", True): 0.05, ("cq", False): 0.12, ("c", False): 0.15}
FAST = dict(features="descriptors", refine=False)


@pytest.fixture(scope="module", autouse=True)
def private_cache(tmp_path_factory):
    """One operator cache for the module (operators of A and B computed once), never the user's."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("CORRVIEW_CACHE", str(tmp_path_factory.mktemp("operator-cache")))
        yield


@pytest.fixture(scope="module")
def pair():
    return make_creature_pair(1500, 1800, seed=1)


@pytest.fixture(scope="module")
def meshes(pair):
    return (mesh_from_arrays(pair.vertices_a, pair.faces_a, name="creature_a"),
            mesh_from_arrays(pair.vertices_b, pair.faces_b, name="creature_b"))


@pytest.fixture(scope="module")
def geodesic_error(pair):
    """Function p2p_AB (n_A,) -> (direct error (n_A,), error against the mirrored ground truth (n_A,))."""
    scale = np.sqrt(surface_area(pair.vertices_b, pair.faces_b))
    direct = geodesic_distances(pair.vertices_b, pair.faces_b, pair.gt_ab) / scale
    mirrored = geodesic_distances(pair.vertices_b, pair.faces_b, pair.gt_ab_mirror) / scale
    rows = np.arange(len(pair.gt_ab))
    return lambda p2p_AB: (direct[rows, p2p_AB], mirrored[rows, p2p_AB])


@pytest.fixture(scope="module")
def results(meshes) -> dict[tuple[str, bool], Correspondence]:
    source, target = meshes
    return {
        (recovery, refine): match(source, target, features="descriptors", recovery=recovery, refine=refine,
                                  compare_c_only=recovery == "cq")
        for recovery, refine in VARIANTS
    }


# ------------------------------------------------------------------------------------------------ accuracy


@pytest.mark.parametrize("recovery, refine", VARIANTS)
def test_accuracy_on_the_synthetic_pair(results, geodesic_error, recovery, refine):
    # measured (mean error / median / fraction nearer the mirrored truth), descriptors with mu = 1:
    #   cq+refine 0.050 / 0.020 / 16 %, c+refine 0.013 / 0 / 8 %, cq 0.074 / 0.045 / 22 %, c 0.099 / 0.057 / 38 %
    error, mirrored = geodesic_error(results[recovery, refine].source_to_target)
    print(f"{recovery} refine={refine}: mean {error.mean():.4f} median {np.median(error):.4f} "
          f"flipped {(mirrored < error).mean():.3f}")
    assert error.mean() < ERROR_BOUNDS[recovery, refine]


@pytest.mark.parametrize("refine", [False, True])
def test_orientation_aware_recovery_is_at_least_as_good_as_c_only(results, geodesic_error, refine):
    """The default recovery 'cq' exists to avoid the symmetric flips of 'c': it must not end up worse."""
    cq, _ = geodesic_error(results["cq", refine].source_to_target)
    c, _ = geodesic_error(results["c", refine].source_to_target)
    assert cq.mean() <= 1.2 * c.mean() + 0.005


def test_compare_c_only_gives_the_c_recovery(results):
    for refine in (True, False):
        with_comparison = results["cq", refine]
        assert with_comparison.c_only_source_to_target is not None
        assert with_comparison.c_only_source_to_target.shape == with_comparison.source_to_target.shape
        agreement = (with_comparison.c_only_source_to_target == results["c", refine].source_to_target).mean()
        assert agreement > 0.99
    assert results["c", True].c_only_source_to_target is None


def test_result_shapes_and_bookkeeping(results, meshes):
    source, target = meshes
    for (recovery, refine), result in results.items():
        assert result.source_to_target.shape == (1500,) and result.source_to_target.dtype == np.int64
        assert result.target_to_source.shape == (1800,) and result.target_to_source.dtype == np.int64
        assert 0 <= result.source_to_target.min() and result.source_to_target.max() < 1800
        assert 0 <= result.target_to_source.min() and result.target_to_source.max() < 1500
        options = result.options
        assert (options.recovery, options.refine, options.features) == (recovery, refine, "descriptors")
        k = options.refine_k if refine else options.k_init
        assert result.C.shape == (k, k) and not np.iscomplexobj(result.C)
        assert result.Q.shape == (options.k_conn, options.k_conn) and np.iscomplexobj(result.Q)
        assert result.feature_source == "descriptors"
        assert result.source is source and result.target is target
        # with refinement ZoomOut makes the point maps itself (on its samples), so there is no separate stage
        expected = {"load", "operators", "features", "functional maps", "total"} | ({"refinement"} if refine else {"point map"})
        assert set(result.timings) == expected
        assert all(value >= 0 for value in result.timings.values())


# ------------------------------------------------------------------------------------------------ numbering


def test_maps_use_the_user_numbering_of_repaired_meshes(pair, meshes, results):
    """An unreferenced vertex put first in A and last in B is dropped internally; the maps still have one
    entry per user vertex and index the user's vertices."""
    base = results["cq", False]
    source = mesh_from_arrays(np.vstack([[9.0, 9.0, 9.0], pair.vertices_a]), pair.faces_a + 1, name="a_plus_one")
    target = mesh_from_arrays(np.vstack([pair.vertices_b, [9.0, 9.0, 9.0]]), pair.faces_b, name="b_plus_one")
    assert source.n_input_vertices == 1501 and source.n_vertices == 1500 and source.warnings
    assert target.n_input_vertices == 1801 and target.n_vertices == 1800
    result = match(source, target, **FAST)
    assert result.source_to_target.shape == (1501,) and result.target_to_source.shape == (1801,)
    np.testing.assert_array_equal(result.source_to_target[1:], base.source_to_target)
    np.testing.assert_array_equal(result.target_to_source[:1800], base.target_to_source + 1)
    # the dropped vertices take the match of the vertex that stands for them, and are never matched to
    assert result.source_to_target[0] == result.source_to_target[1 + source.to_internal[0]]
    assert result.target_to_source[1800] == result.target_to_source[target.to_internal[1800]]
    assert 1800 not in result.source_to_target and 0 not in result.target_to_source
    assert any("a_plus_one" in note for note in result.warnings)


def test_match_accepts_file_paths(tmp_path, pair):
    paths = []
    for name, vertices, faces in (("a", pair.vertices_a, pair.faces_a), ("b", pair.vertices_b, pair.faces_b)):
        paths.append(write_off(tmp_path / f"{name}.off", vertices, faces))
    result = match(*paths, **FAST)
    assert result.source.name == "a" and result.target.name == "b"
    assert result.source_to_target.shape == (1500,)


# ------------------------------------------------------------------------------------------------ callbacks


def test_progress_increases_to_one(meshes):
    reports = []
    match(*meshes, features="descriptors", refine_k=60, compare_c_only=True, progress=lambda stage, f: reports.append((stage, f)))
    fractions = [fraction for _, fraction in reports]
    assert fractions == sorted(fractions)
    assert fractions[0] == 0.0 and fractions[-1] == 1.0 and reports[-1][0] == "done"
    assert all(0.0 <= fraction <= 1.0 for fraction in fractions)
    stages = {stage for stage, _ in reports}
    assert {"spectral operators", "features", "functional maps", "refinement"} <= stages and "point map" not in stages
    assert sum(stage == "refinement" for stage, _ in reports) > 3  # ZoomOut reports inside its loop


def test_should_stop_cancels_before_any_work(meshes):
    with pytest.raises(MatchCancelled):
        match(*meshes, **FAST, should_stop=lambda: True)


def test_should_stop_cancels_inside_refinement(meshes):
    seen = []

    def should_stop():
        return seen.count("refinement") >= 3  # a few ZoomOut iterations in

    with pytest.raises(MatchCancelled, match="refinement"):
        match(*meshes, features="descriptors", refine_k=60, progress=lambda stage, f: seen.append(stage),
              should_stop=should_stop)


def test_should_stop_cancels_inside_the_eigensolves(meshes, monkeypatch):
    """Cancel reaches the operators' eigensolvers (not only the stage boundaries): a stop asked for after the stage
    began ends the match there, with no operators computed for later."""
    monkeypatch.setenv("CORRVIEW_CACHE", "off")
    source, target = (mesh_from_arrays(mesh.vertices * 1.01, mesh.faces, name=mesh.name) for mesh in meshes)
    seen, calls_in_stage = [], []

    def should_stop():
        if "spectral operators" in seen:
            calls_in_stage.append(1)
        return len(calls_in_stage) >= 2  # the stage's own check passes; the first check inside it stops

    with pytest.raises(MatchCancelled, match="spectral operators"):
        match(source, target, features="descriptors", progress=lambda stage, f: seen.append(stage),
              should_stop=should_stop)
    assert seen[-1] == "spectral operators" and "features" not in seen   # (both meshes poll: two threads)


# ------------------------------------------------------------------------------------------------ options


def test_unknown_option_is_a_type_error_naming_it(meshes):
    with pytest.raises(TypeError, match="refine_steps"):
        match(*meshes, refine_steps=3)


@pytest.mark.parametrize("bad", [dict(features="magic"), dict(recovery="q"), dict(adapt_steps=-1), dict(k_init=1),
                                 dict(feature_weight=-0.5), dict(feature_weight=float("nan")), dict(zoomout_step=0)])
def test_bad_option_values_are_value_errors(meshes, bad):
    with pytest.raises(ValueError):
        match(*meshes, **bad)


def test_options_defaults():
    options = MatchOptions()
    assert (options.features, options.recovery, options.refine, options.compare_c_only) == ("learned", "cq", True, False)
    assert options.wks_check and options.fuse


def test_learned_features_fall_back_to_descriptors_with_a_warning(meshes, monkeypatch):
    def unavailable(*args, **kwargs):
        raise learned.WeightsUnavailable("diffusionnet_default.pt: weights file missing")

    monkeypatch.setattr(learned, "load_bundled_model", unavailable)
    with pytest.warns(RuntimeWarning, match="learned features unavailable"):
        result = match(*meshes, features="learned", refine=False)
    assert result.feature_source == "descriptors"
    assert any("weights file missing" in note for note in result.warnings)
    np.testing.assert_array_equal(result.source_to_target, match(*meshes, **FAST).source_to_target)


class _NoiseExtractor:
    """Stands in for the bundled network: features of random noise, so the learned map is garbage."""

    config = {"fmap_mu": 1e-3, "complex_fmap_mu": 1e-3, "fmap_ridge": 1e-2}

    def features(self, vertices, ops):
        return np.random.default_rng(len(vertices)).standard_normal((len(vertices), 32))


def _noise(monkeypatch):
    monkeypatch.setattr(learned, "load_bundled_model", lambda *args, **kwargs: _NoiseExtractor())


def _finished_records(result):
    return [record for record in result.trace.candidates if record.finished]


def test_wks_check_replaces_an_inconsistent_learned_map(meshes, geodesic_error, monkeypatch):
    _noise(monkeypatch)
    unchecked = match(*meshes, wks_check=False)
    checked = match(*meshes, fuse=False)
    wks = match(*meshes, features="descriptors")
    assert unchecked.feature_source == "learned" and "WKS check" not in unchecked.timings
    assert unchecked.trace.decision(trace.WKS_CHECK) is None and not unchecked.trace.wks_kept
    assert checked.feature_source == "descriptors" and checked.timings["WKS check"] > 0
    assert checked.trace.wks_kept and checked.trace.kept == "WKS w=2"
    check = checked.trace.decision(trace.WKS_CHECK)
    assert check.outcome == "WKS w=2" and check.note in checked.warnings and check.note.startswith(WKS_KEPT_NOTE)
    # the candidates compared are the ones the trace lists, each made as in a match of its own
    records = {record.name: record for record in checked.trace.candidates}
    assert {"learned w=0", "learned w=2 soft", "WKS w=2"} <= set(records)
    assert records["WKS w=2"].inconsistency == wks.trace.candidate("WKS w=2").inconsistency
    assert records["WKS w=2"].inconsistency < min(records["learned w=0"].inconsistency,
                                                  records["learned w=2 soft"].inconsistency)
    np.testing.assert_array_equal(checked.source_to_target, wks.source_to_target)
    assert checked.inconsistency == pytest.approx(wks.inconsistency) and checked.inconsistency < unchecked.inconsistency
    # fusing (the default), the noise maps' rare consistent vertices may win a few vertices of the WKS map
    fused = match(*meshes)
    assert fused.feature_source == "descriptors" and np.mean(fused.source_to_target == wks.source_to_target) > 0.99
    assert fused.inconsistency <= wks.inconsistency  # the fused maps are kept only when more consistent
    assert fused.trace.decision(trace.FUSION).outcome in ("kept", "rejected", "unchanged")
    assert fused.trace.fused == fused.options.fuse
    # with a margin no rival overcomes, fusing returns the WKS map itself
    unbeatable = match(*meshes, fuse=True, tuning=dataclasses.replace(TUNING, fusion_margin=1e9))
    np.testing.assert_array_equal(unbeatable.source_to_target, wks.source_to_target)
    assert unbeatable.trace.decision(trace.FUSION).outcome == "unchanged" and not unbeatable.options.fuse
    assert checked.options.refine_k == wks.options.refine_k  # the WKS map was made with the WKS path's settings
    assert geodesic_error(checked.source_to_target)[0].mean() < 0.5 * geodesic_error(unchecked.source_to_target)[0].mean()

    unrefined = match(*meshes, refine=False)  # the check also works on the plain (unrefined) recovery
    assert unrefined.feature_source == "descriptors" and unrefined.timings["point map"] > 0
    assert unrefined.trace.kept == "WKS, no refinement" and not _finished_records(unrefined)
    np.testing.assert_array_equal(unrefined.source_to_target, match(*meshes, **FAST).source_to_target)


def test_large_meshes_skip_the_wks_check_and_get_one_all_vertex_iteration(meshes, monkeypatch):
    _noise(monkeypatch)
    large = match(*meshes, tuning=dataclasses.replace(TUNING, large_mesh_vertices=1000))
    assert large.feature_source == "learned" and "WKS check" not in large.timings
    skipped = large.trace.decision(trace.WKS_CHECK_SKIPPED)
    assert skipped.note.startswith("WKS check skipped: meshes over 1000 vertices") and skipped.note in large.warnings
    assert not any(record.features == "descriptors" for record in large.trace.candidates)
    # the same maps as the learned candidates alone with one all-vertex iteration, not TUNING's three
    assert TUNING.all_vertex_iterations > 1
    one = match(*meshes, wks_check=False, all_vertex_iterations=1)
    np.testing.assert_array_equal(large.source_to_target, one.source_to_target)
    np.testing.assert_array_equal(large.target_to_source, one.target_to_source)
    assert not np.array_equal(match(*meshes, wks_check=False).source_to_target, one.source_to_target)


class _FakeMaker:
    """Stands in for CandidateMaker in the selection's unit tests: 'finishing' gives the maps the inconsistency
    that ``finished_score`` assigns them."""

    def __init__(self, finished_score):
        self.pair = SimpleNamespace(ops_source=None, ops_target=None, check=None)  # no landmarks
        self.finished_score = finished_score
        self.calls = []

    def finished(self, maps, iterations, ctx=None):
        self.calls.append((maps, iterations))
        return dataclasses.replace(maps, inconsistency=self.finished_score(maps))

    def record(self, ctx, result, name):
        ctx.trace.candidates.append(trace.CandidateRecord(name, result.spec.features, 0.0, False,
                                                          result.inconsistency, True))


def _result(name, inconsistency, value, n=5):
    spec = candidates.CandidateSpec(name, "learned", 0.0)
    maps = np.full(n, value, dtype=np.int64)
    return candidates.CandidateResult(spec, maps, maps.copy(), np.eye(2), np.eye(2, dtype=complex), None,
                                      MatchOptions(fuse=False), inconsistency, (None, None), 0.0)


def test_most_consistent_keeps_the_first_lowest_and_collects_the_rivals():
    first, second, third = _result("a", 0.3, 1), _result("b", 0.1, 2), _result("c", 0.1, 3)
    kept = selection.most_consistent([first, second, third])
    assert kept.spec.name == "b"  # the first of the two lowest
    assert [int(rival[0][0]) for rival in kept.rivals] == [1, 3]
    assert selection.most_consistent([first]) is first


@pytest.mark.parametrize("fused_score, outcome", [(0.05, "kept"), (0.5, "rejected")])
def test_fusion_is_kept_only_when_its_finished_maps_are_more_consistent(monkeypatch, fused_score, outcome):
    """The fused maps are finished beside the unfused ones and kept only with the lower final round-trip
    inconsistency (a fusion that pulls a region onto a wrong candidate ends less consistent and is rejected); a
    fusion that changes nothing costs no second finish."""
    kept, rival = _result("kept", 0.2, 1), _result("rival", 0.4, 2)
    maps = selection.more_consistent(kept, rival)
    fused_maps = (np.full(5, 7), np.full(5, 7))
    monkeypatch.setattr(map_quality, "fuse_by_round_trip", lambda candidates, *args, margin: fused_maps)
    maker = _FakeMaker(lambda m: fused_score if m.options.fuse else 0.1)
    ctx = RunContext()
    plan = SimpleNamespace(all_vertex_iterations=3)
    plain = maker.finished(maps, 3)
    chosen = selection.fused_if_more_consistent(maps, plain, plan, maker, ctx, margin=0.5)
    assert ctx.trace.decision(trace.FUSION).outcome == outcome
    assert chosen.options.fuse == (outcome == "kept") == ctx.trace.fused
    assert chosen.inconsistency == min(fused_score, 0.1)
    np.testing.assert_array_equal(chosen.p2p_ST, fused_maps[0] if outcome == "kept" else kept.p2p_ST)
    assert [iterations for _, iterations in maker.calls] == [3, 3]

    monkeypatch.setattr(map_quality, "fuse_by_round_trip", lambda candidates, *args, margin: candidates[0])
    maker.calls.clear()
    assert selection.fused_if_more_consistent(maps, plain, plan, maker, RunContext(), margin=0.5) is plain
    assert not maker.calls


def test_large_meshes_get_the_targets_operators_from_a_second_process(meshes, monkeypatch, tmp_path):
    """Above tuning.process_operators_above vertices the target's operators are computed in a spawned process (once:
    the second match finds them cached), with the same result as in-process; where no process can start, in-process."""
    from matcher.pipeline import operators

    in_process = match(*meshes, **FAST)
    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path / "empty-cache"))
    small = dataclasses.replace(TUNING, process_operators_above=100)
    pools = []
    real_pool = operators.ProcessPoolExecutor
    monkeypatch.setattr(operators, "ProcessPoolExecutor", lambda *args, **kwargs: pools.append(1) or real_pool(*args, **kwargs))
    first = match(*meshes, **FAST, tuning=small)
    assert len(pools) == 1
    np.testing.assert_array_equal(first.source_to_target, in_process.source_to_target)
    second = match(*meshes, **FAST, tuning=small)
    assert len(pools) == 1  # cached now: no process
    np.testing.assert_array_equal(second.source_to_target, in_process.source_to_target)
    match(*meshes, **FAST)
    assert len(pools) == 1  # the shipped threshold: no process for these meshes

    def no_processes(*args, **kwargs):
        raise OSError("no processes here")

    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path / "another-empty-cache"))
    monkeypatch.setattr(operators, "ProcessPoolExecutor", no_processes)
    np.testing.assert_array_equal(match(*meshes, **FAST, tuning=small).source_to_target, in_process.source_to_target)


def test_a_map_with_negative_orientation_agreement_gets_a_note(meshes, monkeypatch):
    plain = match(*meshes, **FAST)
    assert not any(note.startswith(FLIP_NOTE) for note in plain.warnings)
    assert plain.trace.decision(trace.ORIENTATION).outcome == "ok"
    kept = plain.trace.candidate(plain.trace.kept)  # without refinement the kept candidate's maps are returned
    # measured when read (outside match()'s one-thread BLAS limit, so equal up to the order of summation)
    assert not kept.finished and kept.orientation == pytest.approx(plain.orientation, rel=1e-9)
    monkeypatch.setattr(map_quality, "orientation_agreement", lambda *args, **kwargs: -0.6)
    result = match(*meshes, **FAST)
    assert result.orientation == -0.6
    expected = (f"{FLIP_NOTE}, left and right swapped: its orientation agreement is -0.60 (+1 keeps orientation, -1 "
                "is a mirror image)")
    assert [note for note in result.warnings if note.startswith(FLIP_NOTE)] == [expected]
    assert result.trace.decision(trace.ORIENTATION).outcome == "flipped?"
    assert result.trace.decision(trace.ORIENTATION).note == expected


def test_learned_maps_keep_the_more_consistent_feature_weight(meshes, monkeypatch):
    """Learned features: ZoomOut runs with each of tuning.learned_feature_weights and the maps with the lower
    round-trip inconsistency are returned, with the weight used in the options; a weight the user names is the only
    one."""
    _noise(monkeypatch)
    weights = TUNING.learned_feature_weights
    singles = {w: match(*meshes, wks_check=False, feature_weight=w) for w in weights}
    before = {w: single.trace.candidates[0].inconsistency for w, single in singles.items()}
    assert len(set(before.values())) == len(weights)  # they differ, so the pick matters
    chosen = match(*meshes, wks_check=False)
    assert [record.inconsistency for record in chosen.trace.candidates[:len(weights)]] == [before[w] for w in weights]
    best = min(before, key=before.get)
    assert chosen.options.feature_weight == best
    assert chosen.trace.decision(trace.FEATURE_WEIGHT).outcome == chosen.trace.kept
    np.testing.assert_array_equal(chosen.source_to_target, singles[best].source_to_target)
    named = match(*meshes, wks_check=False, feature_weight=1.5)
    assert named.options.feature_weight == 1.5 and named.trace.decision(trace.FEATURE_WEIGHT) is None
    # (the first selection's records; a second opinion may follow with the noise features)
    assert [record.name for record in named.trace.candidates[:2]] == ["learned w=1.5 soft", "learned w=1.5 soft, finished"]
    hard = match(*meshes, wks_check=False, soft_maps=False)
    assert not any(record.soft_maps for record in hard.trace.candidates)
    # other weights through the tuning: three candidates, the most consistent kept
    three = match(*meshes, wks_check=False, tuning=dataclasses.replace(TUNING, learned_feature_weights=(0.0, 1.0, 2.0)))
    made = three.trace.candidates[:3]
    assert [record.feature_weight for record in made] == [0.0, 1.0, 2.0]
    assert three.trace.kept == min(made, key=lambda record: record.inconsistency).name
    assert three.options.feature_weight == min(made, key=lambda record: record.inconsistency).feature_weight


def test_fast_preset_is_one_candidate_without_the_wks_check(meshes, monkeypatch):
    """``fast``: the learned maps of feature weight tuning.fast_feature_weight alone, without the WKS check, ZoomOut in
    steps of tuning.fast_zoomout_step, finished by tuning.fast_all_vertex_iterations all-vertex iteration: the same
    maps as those options given one by one; a feature weight or iteration count named beside it wins. (No fallback
    here: fast_fallback_above is infinite.)"""
    _noise(monkeypatch)
    no_fallback = dataclasses.replace(TUNING, fast_fallback_above=float("inf"))
    stages = []
    fast = match(*meshes, fast=True, progress=lambda stage, fraction: stages.append(stage), tuning=no_fallback)
    assert not any(stage.startswith("WKS check") for stage in stages) and "WKS check" not in fast.timings
    # (the first selection's records; a second opinion may follow with the noise features)
    assert [record.name for record in fast.trace.candidates[:2]] == ["learned w=2 soft", "learned w=2 soft, finished"]
    assert fast.trace.decision(trace.FAST_FALLBACK).outcome == "kept" and not fast.trace.fell_back
    assert (fast.options.fast, fast.options.wks_check, fast.options.fuse) == (True, False, False)
    assert fast.options.feature_weight == TUNING.fast_feature_weight
    assert fast.options.all_vertex_iterations == TUNING.fast_all_vertex_iterations
    assert fast.options.zoomout_step == TUNING.fast_zoomout_step != TUNING.zoomout_step
    spelled_out = match(*meshes, wks_check=False, feature_weight=TUNING.fast_feature_weight,
                        all_vertex_iterations=TUNING.fast_all_vertex_iterations,
                        zoomout_step=TUNING.fast_zoomout_step)
    np.testing.assert_array_equal(fast.source_to_target, spelled_out.source_to_target)
    np.testing.assert_array_equal(fast.target_to_source, spelled_out.target_to_source)
    # (the noise features' maps are unreliable: without the deformable refinement, which would remake them)
    named = match(*meshes, fast=True, feature_weight=0.0, all_vertex_iterations=0,
                  tuning=dataclasses.replace(no_fallback, deformable_opinion=False))
    assert (named.options.feature_weight, named.options.all_vertex_iterations) == (0.0, 0)
    unfinished = named.trace.candidates[0].inconsistency
    assert named.inconsistency == unfinished  # no all-vertex iteration ran


@pytest.mark.parametrize("fallback_above", [-1.0, float("inf")])
def test_fast_maps_above_the_fallback_inconsistency_are_made_again_with_the_default_settings(meshes, monkeypatch,
                                                                                               fallback_above):
    _noise(monkeypatch)
    tuned = dataclasses.replace(TUNING, fast_fallback_above=fallback_above)
    stages = []
    fast = match(*meshes, fast=True, progress=lambda stage, fraction: stages.append(stage), tuning=tuned)
    fell_back = [note for note in fast.warnings if note.startswith(FAST_FALLBACK_NOTE)]
    reference = match(*meshes) if fallback_above < 0 else match(*meshes, wks_check=False, feature_weight=2.0,
                                                                all_vertex_iterations=1,
                                                                zoomout_step=TUNING.fast_zoomout_step)
    np.testing.assert_array_equal(fast.source_to_target, reference.source_to_target)
    np.testing.assert_array_equal(fast.target_to_source, reference.target_to_source)
    assert fast.inconsistency == reference.inconsistency
    assert bool(fell_back) == (fallback_above < 0) == (FAST_FALLBACK_NOTE in stages) == fast.trace.fell_back
    assert fast.options.fast == (fallback_above > 0)
    assert (", fast preset (" in fast.describe()) == (fallback_above > 0)
    if fast.trace.fell_back:  # the trace holds the fast candidate, then the default's
        assert fast.trace.candidates[0].name == "learned w=2 soft"
        assert fast.trace.decision(trace.WKS_CHECK) is not None
    # descriptor maps never fall back (their inconsistency is no sign of a broken preset)
    descriptors = match(*meshes, features="descriptors", fast=True, tuning=tuned)
    assert not any(note.startswith(FAST_FALLBACK_NOTE) for note in descriptors.warnings)
    assert descriptors.trace.decision(trace.FAST_FALLBACK) is None


def test_all_vertex_iterations_option(meshes):
    none, three = (match(*meshes, features="descriptors", all_vertex_iterations=n) for n in (0, 3))
    assert not np.array_equal(none.source_to_target, three.source_to_target)
    assert three.inconsistency < none.inconsistency
    with pytest.raises(ValueError, match="all_vertex_iterations"):
        match(*meshes, features="descriptors", all_vertex_iterations=-1)


@pytest.mark.parametrize("retry_below", [2.0, -2.0])
def test_wks_orientation_retry_keeps_the_more_consistent_map(meshes, retry_below):
    """A WKS map whose orientation agreement is below tuning.descriptor_retry_below is made again with stronger
    orientation terms (stages 'orientation retry: ...') and the more consistent of the two kept; above it, no retry."""
    without = match(*meshes, features="descriptors")
    stages = []
    result = match(*meshes, features="descriptors", progress=lambda stage, fraction: stages.append(stage),
                   tuning=dataclasses.replace(TUNING, descriptor_retry_below=retry_below))
    retried = any(stage.startswith("orientation retry: ") for stage in stages)
    assert retried == (retry_below > 1) == (result.trace.decision(trace.ORIENTATION_RETRY) is not None)
    assert result.inconsistency <= without.inconsistency
    if retried:  # the retry's map on its own: the stronger orientation weight from the start, no retry
        strong = match(*meshes, features="descriptors", tuning=dataclasses.replace(
            TUNING, descriptor_orientation_weight=TUNING.descriptor_retry_orientation_weight, descriptor_retry_below=-2.0))
        assert strong.inconsistency != without.inconsistency
        assert result.inconsistency == pytest.approx(min(without.inconsistency, strong.inconsistency))
        decision = result.trace.decision(trace.ORIENTATION_RETRY)
        assert decision.outcome == result.trace.kept
        assert ("orientation retry" in decision.outcome) == (strong.inconsistency < without.inconsistency)
    assert -1 <= result.orientation <= 1 and result.orientation > 0.9  # the synthetic pair is matched unflipped


def test_shipped_weights_match_the_bundled_sample_pair_better_than_wks():
    """End to end with the weights in resources/weights (checksums verified on load): the learned match of the
    sample pair is accurate, not a left-right flip, and beats the descriptor path (measured with the shipped
    4000-step C+Q-orthogonality weights, Q weight 0.3: 0.78 learned vs 1.29 WKS, error x100; the mirrored ground
    truth scores ~23)."""
    from pathlib import Path

    from matcher.benchmark.evaluation import pair_error
    from matcher.geometry.geodesics import ground_truth_distances
    from matcher.geometry.mesh import load_mesh
    from matcher.io.correspondence_io import read_vts

    samples = Path(__file__).resolve().parents[1] / "resources" / "samples"
    source, target = load_mesh(samples / "creature_a.off"), load_mesh(samples / "creature_b.off")
    source_vts = read_vts(samples / "creature_a.vts", n_vertices=len(source.input_vertices))
    mirrored_vts = read_vts(samples / "creature_a.sym.vts", n_vertices=len(source.input_vertices))
    target_vts = read_vts(samples / "creature_b.vts", n_vertices=len(target.input_vertices))
    distances = ground_truth_distances(target.input_vertices, target.input_faces, target_vts, use_cache=False)
    area = surface_area(target.input_vertices, target.input_faces)

    learned_result = match(source, target, wks_check=False)
    assert learned_result.feature_source == "learned" and not learned_result.warnings
    error = pair_error(learned_result.source_to_target, source_vts, target_vts, distances, area)[0]
    mirrored = pair_error(learned_result.source_to_target, mirrored_vts, target_vts, distances, area)[0]
    wks_result = match(source, target, features="descriptors")
    wks_error = pair_error(wks_result.source_to_target, source_vts, target_vts, distances, area)[0]
    assert error < 0.02 and mirrored > 5 * error
    assert error < wks_error
    # the default keeps the more consistent of its learned pick and the WKS map (before the all-vertex iterations):
    # the same candidates as the two matches above made, and the one the WKS check names
    default = match(source, target)
    records = {record.name: record for record in default.trace.candidates}
    learned_pick = default.trace.decision(trace.FEATURE_WEIGHT).outcome
    assert learned_pick == learned_result.trace.kept
    assert records[learned_pick].inconsistency == learned_result.trace.candidate(learned_pick).inconsistency
    assert records["WKS w=2"].inconsistency == wks_result.trace.candidate("WKS w=2").inconsistency
    more_consistent = min((learned_pick, "WKS w=2"), key=lambda name: records[name].inconsistency)
    assert default.trace.decision(trace.WKS_CHECK).outcome == more_consistent
    assert default.feature_source == records[more_consistent].features
    assert default.trace.kept.startswith(more_consistent) and default.trace.fused == default.options.fuse
    assert pair_error(default.source_to_target, source_vts, target_vts, distances, area)[0] < 0.02


def test_zoomout_features_are_reduced_to_their_leading_directions():
    """candidates.reduced: features of rank r embedded in d > dims >= r channels keep every pairwise distance
    (one shared basis for both meshes), fewer directions keep the most energetic ones, and d <= dims is left alone."""
    rng = np.random.default_rng(0)
    mixing = rng.standard_normal((6, 128))
    source, target = rng.standard_normal((300, 6)) @ mixing, rng.standard_normal((200, 6)) @ mixing
    reduced_source, reduced_target = candidates.reduced(source, target, 32)
    assert reduced_source.shape == (300, 32) and reduced_target.shape == (200, 32)
    distances = np.linalg.norm(source[:, None] - target[None], axis=2)
    np.testing.assert_allclose(np.linalg.norm(reduced_source[:, None] - reduced_target[None], axis=2), distances,
                               rtol=1e-8, atol=1e-8 * distances.max())
    fewer = candidates.reduced(source, target, 3)  # the leading 3 of 6 directions carry at least half of the energy
    assert sum((part**2).sum() for part in fewer) >= 0.5 * ((source**2).sum() + (target**2).sum())
    small = rng.standard_normal((10, 16))
    assert candidates.reduced(small, small, 32)[0] is small and candidates.reduced(source, target, None)[0] is source


# ------------------------------------------------------------------------------------------------ plan and tuning


NETWORK = {"fmap_mu": 1e-3, "complex_fmap_mu": 1e-2, "fmap_ridge": 1e-4}


def _plan(feature_source="learned", n=5000, network=NETWORK, tuning=TUNING, **options):
    return plan_match(MatchOptions(**options), feature_source=feature_source, n_source=n, n_target=n,
                      network_config=network if feature_source == "learned" else None, tuning=tuning)


def test_plan_of_the_default_learned_match():
    plan = _plan()
    assert plan.feature_source == "learned" and plan.fuse and plan.fast_fallback_above is None
    assert [spec.name for spec in plan.primary.candidates] == ["learned w=0", "learned w=2 soft"]
    assert [spec.name for spec in plan.wks_check.candidates] == ["WKS w=2"]
    assert plan.primary.retry is None and plan.wks_check.retry.below == TUNING.descriptor_retry_below
    assert plan.primary.settings.mu_c == 1e-3 and plan.primary.settings.mu_q == 1e-2 and plan.primary.settings.ridge == 1e-4
    assert (plan.primary.options.k_init, plan.primary.options.q_weight, plan.primary.options.refine_k) == (40, 0.3, 128)
    assert (plan.wks_check.options.k_init, plan.wks_check.options.q_weight, plan.wks_check.options.refine_k) == (30, 0.1, 60)
    assert plan.all_vertex_iterations == 3 and plan.zoomout_step == 10 and plan.wks_check_skipped is None
    assert plan.wks_check.stage_prefix == "WKS check: " and plan.candidate_sets == (plan.primary, plan.wks_check)


def test_plan_applies_the_options_overrides_to_the_feature_source_only():
    plan = _plan(mu=5.0, q_weight=0.7, refine_k=80, k_init=20, feature_weight=1.0)
    assert plan.primary.settings.mu_c == plan.primary.settings.mu_q == 5.0
    assert (plan.primary.options.k_init, plan.primary.options.q_weight, plan.primary.options.refine_k) == (20, 0.7, 80)
    assert [spec.feature_weight for spec in plan.primary.candidates] == [1.0]
    # the WKS check keeps the descriptor path's own settings
    assert plan.wks_check.settings.mu_c == TUNING.descriptor_mu
    assert (plan.wks_check.options.q_weight, plan.wks_check.options.refine_k) == (0.1, 60)
    assert [spec.feature_weight for spec in plan.wks_check.candidates] == [2.0]
    # never more than the eigenpairs computed
    assert plan_match(MatchOptions(), feature_source="descriptors", n_source=100, n_target=100, k_source=25,
                      k_target=128).primary.options.k_init == 25


def test_plan_of_the_fast_preset_and_of_large_meshes():
    fast = _plan(fast=True)
    assert fast.wks_check is None and not fast.fuse and fast.fast_fallback_above == TUNING.fast_fallback_above
    assert [spec.name for spec in fast.primary.candidates] == ["learned w=2 soft"]
    assert (fast.all_vertex_iterations, fast.zoomout_step) == (1, 20)
    named = _plan(fast=True, feature_weight=0.0, all_vertex_iterations=2, zoomout_step=5)
    assert [spec.name for spec in named.primary.candidates] == ["learned w=0"]
    assert (named.all_vertex_iterations, named.zoomout_step) == (2, 5)
    assert _plan("descriptors", fast=True).fast_fallback_above is None
    large = _plan(n=30_000)
    assert large.wks_check is None and not large.fuse and large.all_vertex_iterations == 1
    assert large.wks_check_skipped.startswith("WKS check skipped: meshes over 20000 vertices")
    assert _plan(n=30_000, wks_check=False).wks_check_skipped is None  # not asked for: nothing skipped
    assert _plan(n=30_000, all_vertex_iterations=4).all_vertex_iterations == 4
    lower = _plan(n=5000, tuning=dataclasses.replace(TUNING, large_mesh_vertices=4000))
    assert lower.wks_check is None and lower.all_vertex_iterations == 1


def test_plan_of_the_descriptor_path_and_without_refinement():
    wks = _plan("descriptors")
    assert wks.wks_check is None and not wks.fuse and wks.primary.retry is not None
    assert [spec.name for spec in wks.primary.candidates] == ["WKS w=2"] and wks.primary.settings.operator_terms
    assert wks.primary.retried().settings.orientation_weight == TUNING.descriptor_retry_orientation_weight
    assert wks.primary.retried().candidates[0].name == "WKS w=2 (orientation retry)"
    assert wks.primary.retried().retry is None
    unrefined = _plan(refine=False)
    assert [spec.name for spec in unrefined.primary.candidates] == ["learned, no refinement"]
    assert unrefined.primary.options.feature_weight == 0.0
    assert not any(spec.soft_maps for spec in _plan(soft_maps=False).primary.candidates)
    assert _plan(compare_c_only=True).primary.compare_c_only and not _plan(compare_c_only=True, recovery="c").primary.compare_c_only
    with pytest.raises(ValueError, match="network_config"):
        _plan(network=None)
    with pytest.raises(ValueError, match="feature_source"):
        plan_match(MatchOptions(), feature_source="magic", n_source=10, n_target=10)


def test_every_tuning_field_has_a_reason_and_a_section_of_the_benchmarks_page():
    import re
    from pathlib import Path

    page = (Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md").read_text(encoding="utf-8")
    anchors = {re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
               for heading in re.findall(r"^#+ (.+)$", page, flags=re.M)}
    for field in dataclasses.fields(Tuning):
        assert len(Tuning.reason(field.name)) > 10, field.name
        document, _, anchor = Tuning.see(field.name).partition("#")
        assert document == "docs/benchmarks.md" and anchor in anchors, (field.name, anchor)
    with pytest.raises(dataclasses.FrozenInstanceError):
        TUNING.fusion_margin = 1.0
    with pytest.raises(TypeError, match="tuning"):
        match("a.off", "b.off", tuning={"fusion_margin": 1.0})
