"""Benchmark protocol (matcher.benchmark.evaluation) and heat-method geodesics (matcher.geometry.geodesics)."""

import argparse
import csv
import json
import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from matcher.benchmark import evaluation
from matcher.benchmark.evaluation import DATASETS, evaluate, get_dataset, pair_error, vertex_map_floor
from matcher.cli import evaluate as evaluate_cli
from matcher.geometry import geodesics
from matcher.geometry.geodesics import SourceDistances, geodesic_distances, ground_truth_distances, surface_area
from matcher.pipeline import FLIP_NOTE, WKS_KEPT_NOTE, Decision, Trace
from matcher.pipeline.trace import FAST_FALLBACK, FUSION, ORIENTATION, WKS_CHECK
from matcher.spectral.confidence import assess
from tests.meshfiles import write_off

DATA_ROOT = Path(os.environ.get("CORRVIEW_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path / "cache"))


def line_distances(n):
    """Exact geodesics of n vertices at x = 0, 1, ..., n-1 (a polyline), from every vertex."""
    x = np.arange(n, dtype=np.float32)
    return SourceDistances(np.arange(n), np.abs(x[:, None] - x[None, :]))


def test_pair_error_identity_map_is_zero():
    vts = np.arange(5)
    mean, per_point = pair_error(np.arange(5), vts, vts, line_distances(5), area_B=4.0)
    assert mean == 0.0
    assert per_point.shape == (5,)


def test_pair_error_of_map_shifted_to_a_neighbour():
    # Every vertex goes to its right neighbour (the last stays): distances 1,1,1,1,0, area 4 -> / 2.
    shifted = np.minimum(np.arange(5) + 1, 4)
    vts = np.arange(5)
    mean, per_point = pair_error(shifted, vts, vts, line_distances(5), area_B=4.0)
    np.testing.assert_allclose(per_point, [0.5, 0.5, 0.5, 0.5, 0.0])
    assert mean == pytest.approx(0.4)


def test_pair_error_uses_ground_truth_order_and_detects_flip():
    # A's template point k is vertex A_vts[k]; a reversing map is wrong directly, exact against the mirror.
    B_vts = np.array([0, 1, 2, 3, 4])
    A_vts = np.array([1, 2, 3, 4, 5])  # A has 6 vertices, template on 1..5
    A_sym_vts = np.array([5, 4, 3, 2, 1])
    reversing = np.array([0, 4, 3, 2, 1, 0])  # vertex i of A (i >= 1) -> 5 - i of B
    direct, _ = pair_error(reversing, A_vts, B_vts, line_distances(5), area_B=1.0)
    symmetric, _ = pair_error(reversing, A_sym_vts, B_vts, line_distances(5), area_B=1.0)
    assert direct == pytest.approx((4 + 2 + 0 + 2 + 4) / 5)
    assert symmetric == 0.0


def test_pair_error_rejects_inconsistent_input():
    distances = line_distances(5)
    with pytest.raises(ValueError, match="same template points"):
        pair_error(np.arange(5), np.arange(4), np.arange(5), distances, 1.0)
    with pytest.raises(ValueError, match="outside the map"):
        pair_error(np.arange(3), np.arange(5), np.arange(5), distances, 1.0)
    with pytest.raises(ValueError, match="target vertex ids"):
        pair_error(np.full(5, 7), np.arange(5), np.arange(5), distances, 1.0)
    with pytest.raises(ValueError, match="no precomputed"):
        pair_error(np.arange(5), np.arange(5), np.arange(5), SourceDistances(np.array([0]), np.zeros((1, 5))), 1.0)
    with pytest.raises(ValueError, match="integer"):
        pair_error(np.zeros(5), np.arange(5), np.arange(5), distances, 1.0)


def test_vertex_map_floor_is_the_best_any_vertex_map_can_do():
    # template points 0 and 1 share vertex 0 of A but go to vertices 0 and 2 of B: one of them is off by at least
    # the distance to the other's target (2 in all, wherever vertex 0 goes); point 2 is alone and can be exact
    A_vts, B_vts = np.array([0, 0, 1]), np.array([0, 2, 4])
    floor = vertex_map_floor(A_vts, B_vts, line_distances(5), area_B=4.0)
    assert floor == pytest.approx(2 / 3 / 2)
    rng = np.random.default_rng(0)
    maps = [rng.integers(0, 5, size=2) for _ in range(200)] + [np.array([1, 4]), np.array([0, 4])]
    errors = [pair_error(m, A_vts, B_vts, line_distances(5), area_B=4.0)[0] for m in maps]
    assert min(errors) == pytest.approx(floor) and all(error >= floor - 1e-12 for error in errors)
    assert vertex_map_floor(np.arange(5), np.arange(5)[::-1], line_distances(5), 1.0) == 0.0  # distinct vertices
    with pytest.raises(ValueError, match="no precomputed"):
        vertex_map_floor(A_vts, B_vts, SourceDistances(np.array([0]), np.zeros((1, 5))), 1.0)
    with pytest.raises(ValueError, match="same template points"):
        vertex_map_floor(A_vts, B_vts[:2], line_distances(5), 1.0)


def test_vertex_map_floor_of_faust_a_is_higher_than_faust_r():
    """FAUST_a's 6890 template points share its ~5.8k vertices more than FAUST_r's 5000 share its 5000 (README)."""
    floors = {}
    for name in ("FAUST_a", "FAUST_r"):
        spec = DATASETS[name]
        if not spec.folder(DATA_ROOT).is_dir():
            pytest.skip(f"{spec.folder(DATA_ROOT)} not present")
        shapes = {}
        source = evaluation._shape(spec, DATA_ROOT, "tr_reg_080", shapes)
        target = evaluation._shape(spec, DATA_ROOT, "tr_reg_081", shapes)
        evaluation._prepare_target(target, "tr_reg_081", progress=False)
        floors[name] = 100 * vertex_map_floor(source.vts, target.vts, target.geodesics, target.area)
    assert 0.40 < floors["FAUST_a"] < 0.55 and 0.25 < floors["FAUST_r"] < 0.40    # measured 0.464 and 0.327


def unit_sphere(subdivisions=4):
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    return np.asarray(sphere.vertices, dtype=np.float64), np.asarray(sphere.faces, dtype=np.int64)


def test_heat_geodesics_on_unit_sphere_match_great_circle_distances():
    vertices, faces = unit_sphere()
    sources = np.array([0, 17, 500])
    distances = geodesic_distances(vertices, faces, sources)
    exact = np.arccos(np.clip(vertices[sources] @ vertices.T, -1.0, 1.0))
    assert distances.shape == (3, len(vertices))
    np.testing.assert_allclose(distances[np.arange(3), sources], 0.0, atol=1e-6)
    away = exact > 0.3
    relative = np.abs(distances - exact)[away] / exact[away]
    assert relative.mean() < 0.02
    assert relative.max() < 0.05
    assert np.abs(distances - exact).max() < 0.05 * np.pi
    assert surface_area(vertices, faces) == pytest.approx(4 * np.pi, rel=0.01)


def test_geodesics_scale_with_file_units():
    vertices, faces = unit_sphere(subdivisions=2)
    unit = geodesic_distances(vertices, faces, np.array([3]))
    scaled = geodesic_distances(10.0 * vertices, faces, np.array([3]))
    np.testing.assert_allclose(scaled, 10.0 * unit, rtol=1e-6, atol=1e-6)


def test_ground_truth_distances_are_cached_on_disk(tmp_path, monkeypatch):
    vertices, faces = unit_sphere(subdivisions=2)
    sources = np.array([5, 1, 5, 9])  # duplicates, as in .vts files
    first = ground_truth_distances(vertices, faces, sources)
    np.testing.assert_array_equal(first.sources, [1, 5, 9])
    assert first.distances.dtype == np.float32 and first.distances.shape == (3, len(vertices))
    cached_files = list((tmp_path / "cache").rglob("*.npy"))
    assert len(cached_files) == 1

    def no_recomputation(*args):
        raise AssertionError("geodesics recomputed despite the cache")

    monkeypatch.setattr(geodesics, "_distance_rows", no_recomputation)
    second = ground_truth_distances(vertices, faces, sources)
    np.testing.assert_array_equal(second.distances, first.distances)
    np.testing.assert_allclose(second.between(np.array([9]), np.array([9])), [0.0], atol=1e-6)
    with pytest.raises(AssertionError):  # other content -> other key -> a miss
        ground_truth_distances(vertices * 2.0, faces, sources)
    assert not list((tmp_path / "cache").rglob("*.tmp"))


def test_cache_can_be_disabled(tmp_path, monkeypatch):
    monkeypatch.setenv("CORRVIEW_CACHE", "off")
    vertices, faces = unit_sphere(subdivisions=1)
    ground_truth_distances(vertices, faces, np.array([0]))
    assert geodesics.geodesic_cache_dir() is None


def test_corrupt_cache_entry_is_recomputed(tmp_path):
    vertices, faces = unit_sphere(subdivisions=1)
    first = ground_truth_distances(vertices, faces, np.array([0, 2]))
    (cached,) = (tmp_path / "cache").rglob("*.npy")
    cached.write_bytes(b"not an array")
    again = ground_truth_distances(vertices, faces, np.array([0, 2]))
    np.testing.assert_array_equal(again.distances, first.distances)


EXPECTED_PAIRS = {"SMAL_r": 272, "FAUST_r": 380, "FAUST_a": 380, "SCAPE_a": 380, "SMAL_r_train": 32 * 31, "FAUST_r_train": 80 * 79}


@pytest.mark.parametrize("name", sorted(DATASETS))
def test_protocol_pairs_of_each_dataset(name):
    spec = DATASETS[name]
    if not spec.folder(DATA_ROOT).is_dir():
        pytest.skip(f"{spec.folder(DATA_ROOT)} not present")
    pairs = spec.test_pairs(DATA_ROOT)
    if name == "TOSCA_r":
        # Every non-empty line of test_pairs.txt (the stored file has 284 pairs and a trailing blank line).
        lines = [line for line in (spec.folder(DATA_ROOT) / "test_pairs.txt").read_text().splitlines() if line.strip()]
        assert len(pairs) == len(lines) == 284
    else:
        assert len(pairs) == EXPECTED_PAIRS[name]
        assert len(set(pairs)) == len(pairs)
    assert all(source != target for source, target in pairs)
    if name == "FAUST_r":
        assert {shape for pair in pairs for shape in pair} == {f"tr_reg_{i:03d}" for i in range(80, 100)}
    # a tuning set holds training shapes only, a benchmark none (TOSCA_r's dog2 is not SMAL_r's: compare files)
    training_files = {DATA_ROOT / "FAUST_r" / f"tr_reg_{i:03d}.off" for i in range(80)} | set(
        (DATA_ROOT / "SMAL_r" / "shapes_train").glob("*.off")
    )
    files = {spec.shape_path(DATA_ROOT, shape) for pair in pairs for shape in pair}
    assert files <= training_files if spec.tuning else not (files & training_files)
    for shape in {shape for pair in pairs for shape in pair}:
        assert spec.shape_path(DATA_ROOT, shape).is_file()
        assert spec.vts_path(DATA_ROOT, shape).is_file()
        assert spec.vts_path(DATA_ROOT, shape, symmetric=True).is_file() == spec.has_symmetry


def test_get_dataset_is_case_insensitive_and_rejects_unknown_names():
    assert get_dataset("faust_r").name == "FAUST_r"
    with pytest.raises(ValueError, match="unknown dataset 'NOPE'"):
        get_dataset("NOPE")


def write_vts(path, vertex_ids):
    path.write_text("".join(f"{i + 1}\n" for i in vertex_ids))


@pytest.fixture
def tiny_tosca(tmp_path):
    """A TOSCA_r-shaped data folder with two copies of a sphere (one scaled) and a mirrored ground truth.

    Returns (data_root, mirror): mirror[i] = vertex at the x-reflection of vertex i."""
    vertices, faces = unit_sphere(subdivisions=2)
    reflected = vertices * np.array([-1.0, 1.0, 1.0])
    mirror = np.argmin(((reflected[:, None, :] - vertices[None, :, :]) ** 2).sum(-1), axis=1)
    assert np.allclose(vertices[mirror], reflected, atol=1e-6)
    folder = tmp_path / "data" / "TOSCA_r"
    (folder / "corres").mkdir(parents=True)
    for name, scale in (("ball0", 1.0), ("ball1", 3.0)):
        write_off(folder / f"{name}.off", scale * vertices, faces)
        write_vts(folder / "corres" / f"{name}.vts", np.arange(len(vertices)))
        write_vts(folder / "corres" / f"{name}.sym.vts", mirror)
    (folder / "test_pairs.txt").write_text("ball0\tball1\nball1\tball0\n\n")
    return tmp_path / "data", mirror


def fake_match(mirror):
    """Identity map for ball0 -> ball1 (as if the WKS check had kept the WKS map), the mirror map (learned) for
    ball1 -> ball0."""

    def matcher(source, target, **options):
        flip = Path(source.path).stem == "ball1"
        n = len(source.input_vertices)
        source_to_target = mirror.copy() if flip else np.arange(n)
        trace = Trace()
        if flip:  # a fast map that fell back, then a possible flip
            trace.decisions.append(Decision(FAST_FALLBACK, "fell back", "...", "fast preset: matched again ..."))
            trace.decisions.append(Decision(ORIENTATION, "flipped?", "...", f"{FLIP_NOTE}, left and right swapped: ..."))
        else:  # the WKS map kept and fused
            trace.decisions.append(Decision(WKS_CHECK, "WKS w=2", "...", f"{WKS_KEPT_NOTE}: its round-trip ..."))
            trace.decisions.append(Decision(FUSION, "kept", "..."))
        notes = ["fake matcher", *trace.notes]
        return SimpleNamespace(
            source_to_target=source_to_target, feature_source="learned" if flip else "descriptors", warnings=notes,
            inconsistency=0.25 if flip else 0.0, orientation=-0.9 if flip else 1.0, trace=trace,
            confidence=assess(0.25, -0.9, 1.0, 0.0) if flip else assess(0.0, 1.0, 1.0, 0.0),
        )

    return matcher


def test_evaluate_scores_pairs_and_writes_outputs(tiny_tosca, tmp_path, monkeypatch, capsys):
    data_root, mirror = tiny_tosca
    monkeypatch.setattr(evaluation, "match", fake_match(mirror))
    out = tmp_path / "out"
    result = evaluate("TOSCA_r", data_root, out_dir=out, match_options={"features": "descriptors"})
    assert [(pair.source, pair.target) for pair in result.pairs] == [("ball0", "ball1"), ("ball1", "ball0")]
    identity, mirrored = result.pairs
    assert identity.error == pytest.approx(0.0, abs=1e-6) and identity.flipped is False
    assert mirrored.symmetric_error == pytest.approx(0.0, abs=1e-6) and mirrored.flipped is True
    assert mirrored.error > 0.1
    assert result.flipped_pairs == 1
    assert result.pck[-1] >= 0.5 and result.pck[0] >= 0.5  # the identity pair is exact
    assert result.features_used == ["descriptors", "learned"] and result.warnings == ["fake matcher"]
    assert result.pairs_by_features == {"descriptors": 1, "learned": 1}

    rows = list(csv.DictReader((out / "per_pair.csv").open()))
    assert [row["flipped"] for row in rows] == ["0", "1"]
    assert set(rows[0]) == {"source", "target", "error_x100", "sym_error_x100", "flipped", "seconds", "features",
                            "inconsistency", "orientation", "fused", "floor_x100", "fell_back", "landmarks",
                            "reliable", "coverage", "tear"}
    assert [row["floor_x100"] for row in rows] == ["0.0000", "0.0000"]   # one template point per vertex
    assert [(row["features"], row["inconsistency"], row["orientation"], row["fused"]) for row in rows] == [
        ("descriptors", "0.0000", "1.0000", "1"), ("learned", "0.2500", "-0.9000", "0")]
    assert [row["fell_back"] for row in rows] == ["0", "1"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["pairs"] == 2 and summary["flipped_pairs"] == 1 and summary["fell_back_pairs"] == 1
    assert summary["landmarks"] == 0 and [row["landmarks"] for row in rows] == ["0", "0"]
    assert [row["reliable"] for row in rows] == ["1", "0"]  # the flipped map's verdict says so
    assert [(row["coverage"], row["tear"]) for row in rows] == [("1.0000", "0.0000"), ("1.0000", "0.0000")]
    assert summary["unreliable_pairs"] == 1 and summary["unreliable_pairs_with_error_above_10"] == 1
    assert summary["pairs_with_error_above_10"] == 1
    assert summary["mean_error_x100"] == pytest.approx(100 * result.mean_error)
    assert summary["vertex_map_floor_x100"] == 0.0
    assert summary["match_options"] == {"features": "descriptors"}
    assert (out / "pck.png").stat().st_size > 1000
    printed = capsys.readouterr()
    assert "TOSCA_r: 2 pairs" in printed.out and "flipped pairs 1" in printed.out
    assert "maps from descriptors features 1, learned features 1" in printed.out

    only_first = evaluate("TOSCA_r", data_root, pairs=1, progress=False)
    assert len(only_first.pairs) == 1


def test_errors_are_normalised_by_the_target_area(tiny_tosca, monkeypatch):
    # ball0 -> ball1 with a map shifted to one neighbour: heat geodesics on ball1 (radius 3, file units)
    # from each vertex to its neighbour, divided by sqrt(area(ball1)) = sqrt(36 pi).
    data_root, mirror = tiny_tosca
    vertices, faces = unit_sphere(subdivisions=2)
    neighbour = np.array(
        [sorted(set(faces[np.any(faces == i, axis=1)].ravel()) - {i})[0] for i in range(len(vertices))]
    )

    def shifted_match(source, target, **options):
        return SimpleNamespace(source_to_target=neighbour, feature_source="descriptors", warnings=[], inconsistency=0.0,
                               orientation=1.0, trace=Trace())

    monkeypatch.setattr(evaluation, "match", shifted_match)
    result = evaluate("TOSCA_r", data_root, pairs=1, progress=False)
    on_ball1 = geodesic_distances(3.0 * vertices, faces, np.arange(len(vertices)))
    expected = on_ball1[np.arange(len(vertices)), neighbour].mean() / np.sqrt(surface_area(3.0 * vertices, faces))
    assert result.pairs[0].error == pytest.approx(expected, rel=1e-5)
    assert surface_area(3.0 * vertices, faces) == pytest.approx(36 * np.pi, rel=0.02)


def cli_parser():
    parser = argparse.ArgumentParser()
    evaluate_cli.register(parser.add_subparsers())
    return parser


def test_cli_rejects_unknown_dataset_and_missing_data(tmp_path, capsys):
    args = cli_parser().parse_args(["evaluate", "--dataset", "NOPE", "--data", str(tmp_path)])
    assert args.func(args) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0
    args = cli_parser().parse_args(["evaluate", "--dataset", "FAUST_r", "--data", str(tmp_path / "missing")])
    assert args.func(args) == 2
    error = capsys.readouterr().err.strip()
    assert "dataset folder not found" in error and "\n" not in error


def test_cli_passes_match_options(tiny_tosca, tmp_path, monkeypatch):
    data_root, mirror = tiny_tosca
    seen = []

    def recording_match(source, target, **options):
        seen.append(options)
        return fake_match(mirror)(source, target)

    monkeypatch.setattr(evaluation, "match", recording_match)
    out = tmp_path / "cli_out"
    argv = ["evaluate", "--dataset", "tosca_r", "--data", str(data_root), "--pairs", "1", "--out", str(out),
            "--features", "descriptors", "--no-refine", "--recovery", "c", "--adapt", "3"]
    args = cli_parser().parse_args(argv)
    assert args.func(args) == 0
    assert seen == [{"features": "descriptors", "refine": False, "recovery": "c", "adapt_steps": 3}]
    assert (out / "per_pair.csv").is_file()


def test_cli_landmarks_give_each_pair_the_same_ground_truth_landmarks(tiny_tosca, tmp_path, monkeypatch, capsys):
    data_root, mirror = tiny_tosca
    seen = []

    def recording_match(source, target, **options):
        seen.append(options.pop("landmarks"))
        return fake_match(mirror)(source, target)

    monkeypatch.setattr(evaluation, "match", recording_match)
    for run in ("first", "second"):
        out = tmp_path / run
        args = cli_parser().parse_args(["evaluate", "--dataset", "TOSCA_r", "--data", str(data_root), "--out", str(out),
                                        "--landmarks", "4"])
        assert args.func(args) == 0
        assert json.loads((out / "summary.json").read_text())["landmarks"] == 4
        assert [row["landmarks"] for row in csv.DictReader((out / "per_pair.csv").open())] == ["4", "4"]
    assert "4 ground-truth landmark pairs per pair" in capsys.readouterr().out
    assert len(seen) == 4 and all(landmarks.shape == (4, 2) for landmarks in seen)
    # the ground truth of the balls is the identity: every landmark pairs a vertex with itself, spread apart
    assert all(np.array_equal(landmarks[:, 0], landmarks[:, 1]) and len(set(landmarks[:, 0])) == 4 for landmarks in seen)
    assert np.array_equal(seen[0], seen[2]) and np.array_equal(seen[1], seen[3])  # the same in every run
    args = cli_parser().parse_args(["evaluate", "--dataset", "TOSCA_r", "--data", str(data_root), "--landmarks", "-1"])
    assert args.func(args) == 2
    assert "--landmarks must be at least 0" in capsys.readouterr().err


def test_density_tuning_set_is_written_from_training_shapes(tmp_path):
    """benchmarks/make_density_tuning_set.py: 20 remeshed FAUST_r training shapes whose ground truth points
    lie where the original shapes' do."""
    pytest.importorskip("gpytoolbox")
    if not (DATA_ROOT / "FAUST_r").is_dir():
        pytest.skip("benchmark data not available")
    import importlib.util

    from matcher.geometry.mesh import load_mesh
    from matcher.io.correspondence_io import read_vts

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "make_density_tuning_set.py"
    module_spec = importlib.util.spec_from_file_location("make_density_tuning_set", script)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    assert module.main(["--data", str(DATA_ROOT), "--out", str(tmp_path)]) == 0
    spec = get_dataset("FAUST_r_train_remeshed")
    pairs = spec.test_pairs(tmp_path)
    assert len(pairs) == 20 * 19 and {shape for pair in pairs for shape in pair} == set(module.SHAPES)
    for name in ("tr_reg_000", "tr_reg_076"):
        original = load_mesh(DATA_ROOT / "FAUST_r" / f"{name}.off")
        remeshed = load_mesh(spec.shape_path(tmp_path, name))
        assert remeshed.n_input_vertices < original.n_input_vertices          # coarser in one region
        vts = read_vts(spec.vts_path(tmp_path, name), n_vertices=remeshed.n_input_vertices)
        original_vts = read_vts(DATA_ROOT / "FAUST_r" / "corres" / f"{name}.vts")
        offsets = np.linalg.norm(remeshed.input_vertices[vts] - original.input_vertices[original_vts], axis=1)
        edge = np.sqrt(surface_area(original.input_vertices, original.input_faces) / original.n_input_vertices)
        # exact where the input's vertices were kept; within about a coarse edge elsewhere (thin parts such as
        # fingers lose some detail in the coarse region)
        assert np.median(offsets) < 0.01 * edge and np.percentile(offsets, 95) < 2 * edge and offsets.max() < 6 * edge


def repairing_match(mirror, seen):
    """A matcher whose map sends the cap x > 0.5 of the ball to its mirror image (a broken region the round trip
    shows: the target -> source map is the identity) unless a landmark lies in the cap; records the landmarks."""

    def matcher(source, target, **options):
        landmarks = options.get("landmarks")
        seen.append(None if landmarks is None else np.asarray(landmarks).copy())
        vertices = np.asarray(source.input_vertices, dtype=np.float64)
        vertices = vertices / np.abs(vertices).max()
        n = len(vertices)
        cap = vertices[:, 0] > 0.5
        source_to_target = np.arange(n)
        if landmarks is None or not cap[np.asarray(landmarks)[:, 0]].any():
            source_to_target[cap] = mirror[cap]
        return SimpleNamespace(source_to_target=source_to_target, target_to_source=np.arange(n),
                               feature_source="learned", warnings=[], inconsistency=0.0, orientation=1.0,
                               trace=Trace())

    return matcher


def test_suggested_landmarks_go_where_the_map_fails_and_are_scored_after_each(tiny_tosca, tmp_path, monkeypatch):
    data_root, mirror = tiny_tosca
    seen = []
    monkeypatch.setattr(evaluation, "match", repairing_match(mirror, seen))
    out = tmp_path / "suggested"
    args = cli_parser().parse_args(["evaluate", "--dataset", "TOSCA_r", "--data", str(data_root), "--out", str(out),
                                    "--landmarks", "3", "--landmark-placement", "suggested"])
    assert args.func(args) == 0
    # per pair: a match without landmarks, then with 1, 2 and 3, each adding one ground-truth pair
    assert [None if landmarks is None else len(landmarks) for landmarks in seen] == [None, 1, 2, 3] * 2
    vertices, _ = unit_sphere(subdivisions=2)
    first = seen[1][0]
    assert first[0] == first[1] and vertices[first[0], 0] > 0.5   # in the broken cap, with its true partner
    assert np.array_equal(seen[3][:2], seen[2]) and len(set(seen[3][:, 0])) == 3
    rows = list(csv.DictReader((out / "landmark_steps.csv").open()))
    assert [(row["source"], row["landmarks"]) for row in rows] == [
        (name, str(count)) for name in ("ball0", "ball1") for count in range(4)]
    assert [row["placed"] for row in rows[:4]] == ["", "suggested", "suggested", "suggested"]
    assert float(rows[0]["error_x100"]) > 1 and float(rows[1]["error_x100"]) == pytest.approx(0, abs=1e-4)
    assert int(rows[1]["source_vertex"]) == first[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["landmarks"] == 3 and summary["landmark_placement"] == "suggested"
    counts = summary["by_landmark_count"]
    assert [row["landmarks"] for row in counts] == [0, 1, 2, 3] and all(row["pairs"] == 2 for row in counts)
    assert counts[0]["mean_error_x100"] > 1 and counts[3]["mean_error_x100"] == pytest.approx(0, abs=1e-4)
    assert summary["mean_error_x100"] == pytest.approx(counts[3]["mean_error_x100"])


def test_farthest_landmark_steps_rematch_with_the_first_k(tiny_tosca, tmp_path, monkeypatch, capsys):
    data_root, mirror = tiny_tosca
    seen = []
    monkeypatch.setattr(evaluation, "match", repairing_match(mirror, seen))
    result = evaluate("TOSCA_r", data_root, pairs=1, landmarks=4, steps=(0, 2), out_dir=tmp_path / "farthest",
                      progress=False)
    assert [None if landmarks is None else len(landmarks) for landmarks in seen] == [None, 2, 4]
    assert np.array_equal(seen[2][:2], seen[1])   # the first k farthest-point landmarks
    assert np.array_equal(seen[2], evaluation.pair_landmarks(
        evaluation.load_mesh(data_root / "TOSCA_r" / "ball0.off"), np.arange(len(mirror)), np.arange(len(mirror)), 4))
    assert [step.landmarks for step in result.steps] == [0, 2, 4] and result.placement == "farthest"
    assert [row["landmarks"] for row in result.by_landmark_count()] == [0, 2, 4]
    # without steps nothing more is matched and no steps file is written
    seen.clear()
    plain = evaluate("TOSCA_r", data_root, pairs=1, landmarks=4, out_dir=tmp_path / "plain", progress=False)
    assert len(seen) == 1 and plain.steps == [] and not (tmp_path / "plain" / "landmark_steps.csv").exists()
    assert json.loads((tmp_path / "plain" / "summary.json").read_text())["by_landmark_count"] == []
    with pytest.raises(ValueError, match="placement"):
        evaluate("TOSCA_r", data_root, pairs=1, landmarks=2, placement="random", progress=False)
    with pytest.raises(ValueError, match="steps"):
        evaluate("TOSCA_r", data_root, pairs=1, landmarks=2, steps=(2,), progress=False)
    for bad in ("4", "x"):
        args = cli_parser().parse_args(["evaluate", "--dataset", "TOSCA_r", "--data", str(data_root),
                                        "--landmarks", "4", "--landmark-steps", bad])
        assert args.func(args) == 2
    assert "--landmark-steps" in capsys.readouterr().err


def test_cli_only_reruns_the_named_or_the_unreliable_pairs_and_merge_rerun_merges(tiny_tosca, tmp_path, monkeypatch,
                                                                                 capsys):
    import importlib.util

    data_root, mirror = tiny_tosca
    seen = []

    def recording_match(source, target, **options):
        seen.append((Path(source.path).stem, Path(target.path).stem))
        return fake_match(mirror)(source, target)

    monkeypatch.setattr(evaluation, "match", recording_match)
    full = tmp_path / "full"
    args = cli_parser().parse_args(["evaluate", "--dataset", "TOSCA_r", "--data", str(data_root), "--out", str(full)])
    assert args.func(args) == 0
    seen.clear()
    # ball1 -> ball0 is the fake matcher's unreliable (mirrored) map: only it runs again
    rerun = tmp_path / "rerun"
    args = cli_parser().parse_args(["evaluate", "--dataset", "TOSCA_r", "--data", str(data_root), "--out", str(rerun),
                                    "--only", str(full / "per_pair.csv"), "--only-unreliable"])
    assert args.func(args) == 0 and seen == [("ball1", "ball0")]
    named = tmp_path / "pairs.txt"
    named.write_text("# one pair\nball0 ball1\n")
    seen.clear()
    args = cli_parser().parse_args(["evaluate", "--dataset", "TOSCA_r", "--data", str(data_root), "--out",
                                    str(tmp_path / "named"), "--only", str(named)])
    assert args.func(args) == 0 and seen == [("ball0", "ball1")]
    for text, message in (("ball0 ball7\n", "not TOSCA_r protocol pairs"), ("ball0\n", "expected 'source target'"),
                          ("# nothing\n", "no pairs named")):
        named.write_text(text)
        capsys.readouterr()
        args = cli_parser().parse_args(["evaluate", "--dataset", "TOSCA_r", "--data", str(data_root), "--out",
                                        str(tmp_path / "bad"), "--only", str(named)])
        assert args.func(args) != 0
        assert message in capsys.readouterr().err
    args = cli_parser().parse_args(["evaluate", "--dataset", "TOSCA_r", "--data", str(data_root), "--only", str(named),
                                    "--only-unreliable"])
    assert args.func(args) == 2

    spec = importlib.util.spec_from_file_location(
        "merge_rerun", Path(__file__).resolve().parents[1] / "benchmarks" / "merge_rerun.py")
    merge_rerun = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(merge_rerun)
    capsys.readouterr()
    merged = tmp_path / "merged.csv"
    assert merge_rerun.main([str(full / "per_pair.csv"), str(rerun / "per_pair.csv"), "--out", str(merged)]) == 0
    printed = capsys.readouterr().out
    assert "2 pairs, 1 replaced" in printed
    rows = list(csv.DictReader(merged.open()))
    assert [(row["source"], row["target"]) for row in rows] == [("ball0", "ball1"), ("ball1", "ball0")]
    assert [row["tear"] for row in rows] == ["0.0000", "0.0000"]

    # an earlier run written before the coverage and tear columns existed: the merged file has both runs' columns
    older = tmp_path / "older.csv"
    earlier_rows = list(csv.DictReader((full / "per_pair.csv").open()))
    with older.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=[name for name in earlier_rows[0] if name not in ("coverage", "tear")],
                                extrasaction="ignore")
        writer.writeheader()
        writer.writerows(earlier_rows)
    assert merge_rerun.main([str(older), str(rerun / "per_pair.csv"), "--out", str(merged)]) == 0
    rows = list(csv.DictReader(merged.open()))
    assert [row["tear"] for row in rows] == ["", "0.0000"]   # ball0 -> ball1 from the older run, ball1 -> ball0 re-run

