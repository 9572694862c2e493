"""Tests of matcher.pipeline.match on the synthetic creature pair (posed, independently remeshed, ground truth).

Accuracy is the mean geodesic error on B between the matched vertex and the ground-truth vertex, divided by
sqrt(area of B), averaged over the vertices of A (the benchmark protocol).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from matcher.benchmark.synthetic import make_creature_pair
from matcher.geometry.geodesics import geodesic_distances, surface_area
from matcher.geometry.mesh import mesh_from_arrays
from matcher.learning import learned
from matcher.pipeline import Correspondence, MatchCancelled, MatchOptions, match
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


def test_wks_check_replaces_an_inconsistent_learned_map(meshes, geodesic_error, monkeypatch):
    monkeypatch.setattr(learned, "load_bundled_model", lambda *args, **kwargs: _NoiseExtractor())
    from matcher import pipeline
    from matcher.spectral import pointmap

    unchecked = match(*meshes, wks_check=False)
    checked = match(*meshes, fuse=False)
    wks = match(*meshes, features="descriptors")
    assert unchecked.feature_source == "learned" and "WKS check" not in unchecked.timings
    assert checked.feature_source == "descriptors" and checked.timings["WKS check"] > 0
    assert any("kept the WKS-descriptor map" in note for note in checked.warnings)
    np.testing.assert_array_equal(checked.source_to_target, wks.source_to_target)
    assert checked.inconsistency == pytest.approx(wks.inconsistency) and checked.inconsistency < unchecked.inconsistency
    # fusing (the default), the noise maps' rare consistent vertices may win a few vertices of the WKS map
    fused = match(*meshes)
    assert fused.feature_source == "descriptors" and np.mean(fused.source_to_target == wks.source_to_target) > 0.99
    assert fused.inconsistency <= wks.inconsistency  # the fused maps are kept only when more consistent
    with monkeypatch.context() as patch:  # with a margin no rival overcomes, fusing returns the WKS map itself
        patch.setattr(pipeline, "FUSION_MARGIN", 1e9)
        np.testing.assert_array_equal(match(*meshes, fuse=True).source_to_target, wks.source_to_target)
    assert checked.options.refine_k == wks.options.refine_k  # the WKS map was made with the WKS path's settings
    assert geodesic_error(checked.source_to_target)[0].mean() < 0.5 * geodesic_error(unchecked.source_to_target)[0].mean()

    unrefined = match(*meshes, refine=False)  # the check also works on the plain (unrefined) recovery
    assert unrefined.feature_source == "descriptors" and unrefined.timings["point map"] > 0
    np.testing.assert_array_equal(unrefined.source_to_target, match(*meshes, **FAST).source_to_target)

    # large meshes skip the check, with a note, and get one all-vertex iteration instead of three
    iterations = []
    real_refine = pointmap.refine_on_all_vertices
    monkeypatch.setattr(pointmap, "refine_on_all_vertices",
                        lambda *args, **kwargs: iterations.append(kwargs["iterations"]) or real_refine(*args, **kwargs))
    match(*meshes, fuse=False)  # zoomout's own call does none: the candidates are compared first
    assert [n for n in iterations if n] == [pipeline.ALL_VERTEX_ITERATIONS] and pipeline.ALL_VERTEX_ITERATIONS > 1
    iterations.clear()
    monkeypatch.setattr(pipeline, "LARGE_MESH_VERTICES", 1000)
    large = match(*meshes)
    assert large.feature_source == "learned" and "WKS check" not in large.timings
    assert any(note.startswith("WKS check skipped: meshes over 1000 vertices") for note in large.warnings)
    assert [n for n in iterations if n] == [1]


def test_fusion_is_kept_only_when_its_finished_maps_are_more_consistent(meshes, monkeypatch):
    """The WKS check's fusion is finished beside the unfused maps and kept only with the lower final round-trip
    inconsistency: a fusion that scrambles the maps (stand-in for one that pulls a region onto a wrong candidate)
    gives exactly the unfused result; one that changes nothing costs no second finish."""
    from matcher import pipeline
    from matcher.spectral import map_quality

    plain = match(*meshes, fuse=False)
    rng = np.random.default_rng(0)

    def scrambling(candidates, ops_source, ops_target, margin):
        p2p_ST, p2p_TS = candidates[0]
        return rng.integers(0, ops_target.n_vertices, p2p_ST.shape), rng.integers(0, ops_source.n_vertices, p2p_TS.shape)

    monkeypatch.setattr(map_quality, "fuse_by_round_trip", scrambling)
    finished = []
    real_finished = pipeline._finished
    monkeypatch.setattr(pipeline, "_finished", lambda maps, *args: finished.append(maps) or real_finished(maps, *args))
    guarded = match(*meshes, fuse=True)
    np.testing.assert_array_equal(guarded.source_to_target, plain.source_to_target)
    np.testing.assert_array_equal(guarded.target_to_source, plain.target_to_source)
    assert len(finished) == 2 and guarded.inconsistency == pytest.approx(plain.inconsistency)
    assert guarded.options.fuse is False  # the options as applied
    assert "fused" not in guarded.describe() and guarded.describe().endswith(f"{guarded.orientation:+.2f})")

    # a fused map that the final comparison prefers is kept: scoring that favours the fused (scrambled) maps
    finished.clear()
    monkeypatch.setattr(pipeline, "_finished", lambda maps, *args: finished.append(maps) or dataclasses.replace(
        real_finished(maps, *args), inconsistency=-float(len(finished))))
    preferred = match(*meshes, fuse=True)
    assert len(finished) == 2 and preferred.inconsistency == -2.0 and preferred.options.fuse is True
    assert ", fused with the other candidate maps (round-trip inconsistency -2.000" in preferred.describe()
    assert not np.array_equal(preferred.source_to_target, plain.source_to_target)

    finished.clear()
    monkeypatch.setattr(map_quality, "fuse_by_round_trip", lambda candidates, *args, **kwargs: candidates[0])
    unchanged = match(*meshes, fuse=True)
    assert len(finished) == 1
    assert unchanged.inconsistency == -1.0


def test_large_meshes_get_the_targets_operators_from_a_second_process(meshes, monkeypatch, tmp_path):
    """Above PROCESS_OPERATORS_ABOVE vertices the target's operators are computed in a spawned process (once: the
    second match finds them cached), with the same result as in-process; where no process can start, in-process."""
    from matcher import pipeline

    in_process = match(*meshes, **FAST)
    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path / "empty-cache"))
    monkeypatch.setattr(pipeline, "PROCESS_OPERATORS_ABOVE", 100)
    pools = []
    real_pool = pipeline.ProcessPoolExecutor
    monkeypatch.setattr(pipeline, "ProcessPoolExecutor", lambda *args, **kwargs: pools.append(1) or real_pool(*args, **kwargs))
    first = match(*meshes, **FAST)
    assert len(pools) == 1
    np.testing.assert_array_equal(first.source_to_target, in_process.source_to_target)
    second = match(*meshes, **FAST)
    assert len(pools) == 1  # cached now: no process
    np.testing.assert_array_equal(second.source_to_target, in_process.source_to_target)

    def no_processes(*args, **kwargs):
        raise OSError("no processes here")

    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path / "another-empty-cache"))
    monkeypatch.setattr(pipeline, "ProcessPoolExecutor", no_processes)
    np.testing.assert_array_equal(match(*meshes, **FAST).source_to_target, in_process.source_to_target)


def test_a_map_with_negative_orientation_agreement_gets_a_note(meshes, monkeypatch):
    from matcher.pipeline import FLIP_NOTE
    from matcher.spectral import map_quality

    assert not any(note.startswith(FLIP_NOTE) for note in match(*meshes, **FAST).warnings)
    monkeypatch.setattr(map_quality, "orientation_agreement", lambda *args, **kwargs: -0.6)
    result = match(*meshes, **FAST)
    assert result.orientation == -0.6
    assert [note for note in result.warnings if note.startswith(FLIP_NOTE)] == [
        f"{FLIP_NOTE}, left and right swapped: its orientation agreement is -0.60 (+1 keeps orientation, -1 is a "
        "mirror image)"]


def test_learned_maps_keep_the_more_consistent_feature_weight(meshes, monkeypatch):
    """Learned features: ZoomOut runs with each of LEARNED_FEATURE_WEIGHTS and the maps with the lower round-trip
    inconsistency are returned, with the weight used in the options; a weight the user names is the only one."""
    from matcher import pipeline

    monkeypatch.setattr(learned, "load_bundled_model", lambda *args, **kwargs: _NoiseExtractor())
    candidates = {w: match(*meshes, wks_check=False, feature_weight=w) for w in pipeline.LEARNED_FEATURE_WEIGHTS}
    assert len({c.inconsistency for c in candidates.values()}) == len(candidates)  # they differ, so the pick matters
    chosen = match(*meshes, wks_check=False)
    best = min(candidates, key=lambda w: candidates[w].inconsistency)
    assert chosen.options.feature_weight == best
    np.testing.assert_array_equal(chosen.source_to_target, candidates[best].source_to_target)
    assert match(*meshes, wks_check=False, feature_weight=1.5).options.feature_weight == 1.5


def test_fast_preset_is_one_candidate_without_the_wks_check(meshes, monkeypatch):
    """``fast``: the learned maps of feature weight FAST_FEATURE_WEIGHT alone, without the WKS check, ZoomOut in
    steps of FAST_ZOOMOUT_STEP, finished by FAST_ALL_VERTEX_ITERATIONS all-vertex iteration: the same maps as those
    options given one by one; a feature weight or iteration count named beside it wins. (No fallback here: FAST_FALLBACK_ABOVE is infinite.)"""
    from matcher import pipeline
    from matcher.spectral import pointmap

    monkeypatch.setattr(learned, "load_bundled_model", lambda *args, **kwargs: _NoiseExtractor())
    monkeypatch.setattr(pipeline, "FAST_FALLBACK_ABOVE", float("inf"))
    stages, iterations = [], []
    real_refine = pointmap.refine_on_all_vertices
    monkeypatch.setattr(pointmap, "refine_on_all_vertices",
                        lambda *args, **kwargs: iterations.append(kwargs["iterations"]) or real_refine(*args, **kwargs))
    fast = match(*meshes, fast=True, progress=lambda stage, fraction: stages.append(stage))
    assert not any(stage.startswith("WKS check") for stage in stages) and "WKS check" not in fast.timings
    # (ZoomOut's sampled stage calls it with 0 iterations: the all-vertex ones run once, for the candidate kept)
    assert [n for n in iterations if n] == [pipeline.FAST_ALL_VERTEX_ITERATIONS]
    assert (fast.options.fast, fast.options.wks_check, fast.options.fuse) == (True, False, False)
    assert fast.options.feature_weight == pipeline.FAST_FEATURE_WEIGHT
    assert fast.options.all_vertex_iterations == pipeline.FAST_ALL_VERTEX_ITERATIONS
    assert fast.options.zoomout_step == pipeline.FAST_ZOOMOUT_STEP != pipeline.ZOOMOUT_STEP
    spelled_out = match(*meshes, wks_check=False, feature_weight=pipeline.FAST_FEATURE_WEIGHT,
                        all_vertex_iterations=pipeline.FAST_ALL_VERTEX_ITERATIONS,
                        zoomout_step=pipeline.FAST_ZOOMOUT_STEP)
    np.testing.assert_array_equal(fast.source_to_target, spelled_out.source_to_target)
    np.testing.assert_array_equal(fast.target_to_source, spelled_out.target_to_source)
    iterations.clear()
    named = match(*meshes, fast=True, feature_weight=0.0, all_vertex_iterations=0)
    assert (named.options.feature_weight, named.options.all_vertex_iterations) == (0.0, 0)
    assert not any(iterations)


@pytest.mark.parametrize("fallback_above", [-1.0, float("inf")])
def test_fast_maps_above_the_fallback_inconsistency_are_made_again_with_the_default_settings(meshes, monkeypatch,
                                                                                               fallback_above):
    from matcher import pipeline

    monkeypatch.setattr(learned, "load_bundled_model", lambda *args, **kwargs: _NoiseExtractor())
    monkeypatch.setattr(pipeline, "FAST_FALLBACK_ABOVE", fallback_above)
    stages = []
    fast = match(*meshes, fast=True, progress=lambda stage, fraction: stages.append(stage))
    fell_back = [note for note in fast.warnings if note.startswith(pipeline.FAST_FALLBACK_NOTE)]
    reference = match(*meshes) if fallback_above < 0 else match(*meshes, wks_check=False, feature_weight=2.0,
                                                                all_vertex_iterations=1,
                                                                zoomout_step=pipeline.FAST_ZOOMOUT_STEP)
    np.testing.assert_array_equal(fast.source_to_target, reference.source_to_target)
    np.testing.assert_array_equal(fast.target_to_source, reference.target_to_source)
    assert fast.inconsistency == reference.inconsistency
    assert bool(fell_back) == (fallback_above < 0) == (pipeline.FAST_FALLBACK_NOTE in stages)
    assert fast.options.fast == (fallback_above > 0)
    assert (", fast preset (" in fast.describe()) == (fallback_above > 0)
    # descriptor maps never fall back (their inconsistency is no sign of a broken preset)
    descriptors = match(*meshes, features="descriptors", fast=True)
    assert not any(note.startswith(pipeline.FAST_FALLBACK_NOTE) for note in descriptors.warnings)


def test_all_vertex_iterations_option(meshes):
    none, three = (match(*meshes, features="descriptors", all_vertex_iterations=n) for n in (0, 3))
    assert not np.array_equal(none.source_to_target, three.source_to_target)
    assert three.inconsistency < none.inconsistency
    with pytest.raises(ValueError, match="all_vertex_iterations"):
        match(*meshes, features="descriptors", all_vertex_iterations=-1)


@pytest.mark.parametrize("retry_below", [2.0, -2.0])
def test_wks_orientation_retry_keeps_the_more_consistent_map(meshes, monkeypatch, retry_below):
    """A WKS map whose orientation agreement is below DESCRIPTOR_RETRY_BELOW is made again with stronger orientation
    terms (stages 'orientation retry: ...') and the more consistent of the two kept; above it, no retry."""
    from matcher import pipeline

    without = match(*meshes, features="descriptors")
    monkeypatch.setattr(pipeline, "DESCRIPTOR_RETRY_BELOW", retry_below)
    stages = []
    result = match(*meshes, features="descriptors", progress=lambda stage, fraction: stages.append(stage))
    retried = any(stage.startswith("orientation retry: ") for stage in stages)
    assert retried == (retry_below > 1)
    assert result.inconsistency <= without.inconsistency
    if retried:  # the retry's map on its own: the stronger orientation weight from the start, no retry
        monkeypatch.setattr(pipeline, "DESCRIPTOR_ORIENTATION_WEIGHT", pipeline.DESCRIPTOR_RETRY_ORIENTATION_WEIGHT)
        monkeypatch.setattr(pipeline, "DESCRIPTOR_RETRY_BELOW", -2.0)
        strong = match(*meshes, features="descriptors")
        assert strong.inconsistency != without.inconsistency
        assert result.inconsistency == pytest.approx(min(without.inconsistency, strong.inconsistency))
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
    # the default (with the WKS check) keeps one of the two, both good here (WKS 1.03, learned 0.88 x100)
    default = match(source, target)
    assert default.feature_source in ("learned", "descriptors")
    assert pair_error(default.source_to_target, source_vts, target_vts, distances, area)[0] < 0.02


def test_zoomout_features_are_reduced_to_their_leading_directions():
    """pipeline._reduced: features of rank r embedded in d > dims >= r channels keep every pairwise distance
    (one shared basis for both meshes), fewer directions keep the most energetic ones, and d <= dims is left alone."""
    from matcher.pipeline import _reduced

    rng = np.random.default_rng(0)
    mixing = rng.standard_normal((6, 128))
    source, target = rng.standard_normal((300, 6)) @ mixing, rng.standard_normal((200, 6)) @ mixing
    reduced_source, reduced_target = _reduced(source, target, 32)
    assert reduced_source.shape == (300, 32) and reduced_target.shape == (200, 32)
    distances = np.linalg.norm(source[:, None] - target[None], axis=2)
    np.testing.assert_allclose(np.linalg.norm(reduced_source[:, None] - reduced_target[None], axis=2), distances,
                               rtol=1e-8, atol=1e-8 * distances.max())
    fewer = _reduced(source, target, 3)  # the leading 3 of 6 directions carry at least half of the energy
    assert sum((part**2).sum() for part in fewer) >= 0.5 * ((source**2).sum() + (target**2).sum())
    small = rng.standard_normal((10, 16))
    assert _reduced(small, small, 32)[0] is small and _reduced(source, target, None)[0] is source
