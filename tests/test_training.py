"""Differentiable map layers vs matcher.spectral.fmap, unsupervised losses, training runs, bundled weights."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from matcher.cli.train import run_train as train_command
from matcher.geometry.mesh import mesh_from_arrays
from matcher.learning.learned import WeightsUnavailable, adapt, build_model, load_bundled_model, save_weights
from matcher.learning.training import (
    Trainer,
    export_weights,
    load_config,
    run_training,
    shape_from_operators,
    training_files,
)
from matcher.spectral import fmap
from matcher.spectral.fmap_torch import (
    LossSettings,
    commutativity_mask,
    complex_functional_map,
    functional_map,
    solve_regularised_map,
    unsupervised_losses,
)
from tests.meshfiles import write_off

DATA = Path(os.environ.get("CORRVIEW_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
SMALL = ["width=16", "n_blocks=2", "out_channels=16", "input_dim=16", "k_diffusion=40", "k_fmap=12",
         "k_conn=8", "coupling_samples=100000", "lr=0.005", "checkpoint_every=2", "log_every=1"]


@pytest.fixture(autouse=True)
def no_disk_cache(monkeypatch):
    monkeypatch.setenv("CORRVIEW_CACHE", "off")


def sphere_pair():
    """An icosphere (642 vertices) and a smoothly deformed copy (same connectivity)."""
    trimesh = pytest.importorskip("trimesh")
    sphere = trimesh.creation.icosphere(subdivisions=3)
    vertices = np.asarray(sphere.vertices)
    deformed = vertices * np.array([1.4, 1.0, 0.8]) + 0.15 * np.sin(2.5 * vertices[:, [1, 2, 0]])
    return (mesh_from_arrays(vertices, sphere.faces, name="sphere"),
            mesh_from_arrays(deformed, sphere.faces, name="blob"))


@pytest.fixture(scope="module")
def small_config():
    return load_config(overrides=SMALL)


@pytest.fixture(scope="module")
def pair_operators():
    """``(meshes, operators)`` of :func:`sphere_pair`, computed once for the module."""
    from matcher.geometry.operators import compute_operators

    meshes = sphere_pair()
    return meshes, [compute_operators(mesh.vertices, mesh.faces, use_cache=False) for mesh in meshes]


@pytest.fixture(scope="module")
def pair_shapes(small_config, pair_operators):
    return [shape_from_operators(mesh, ops, small_config) for mesh, ops in zip(*pair_operators)]


# ------------------------------------------------------------------------------ map layers


def _row_by_row_reference(coeffs_s, coeffs_t, mask, mu):
    """Each row of X = argmin ||X D_S - D_T||^2 + mu sum mask |X|^2 as its own augmented least squares."""
    rows = []
    for i in range(coeffs_t.shape[0]):
        design = np.vstack([coeffs_s.T, np.diag(np.sqrt(mu * mask[i]))])
        target = np.concatenate([coeffs_t[i], np.zeros(coeffs_s.shape[0])])
        rows.append(np.linalg.lstsq(design, target, rcond=None)[0])
    return np.array(rows)


@pytest.mark.parametrize("regulariser", ["resolvent", "laplacian"])
def test_functional_map_matches_row_by_row_least_squares(regulariser):
    rng = np.random.default_rng(0)
    coeffs_s, coeffs_t = rng.standard_normal((10, 25)), rng.standard_normal((10, 25))
    evals_s, evals_t = np.sort(rng.uniform(0, 50, 10)), np.sort(rng.uniform(0, 60, 10))
    mask = commutativity_mask(torch.tensor(evals_s), torch.tensor(evals_t), regulariser)
    expected = _row_by_row_reference(coeffs_s, coeffs_t, mask.numpy(), 1e-2)
    got = solve_regularised_map(torch.tensor(coeffs_s), torch.tensor(coeffs_t), mask, 1e-2)
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-8, atol=1e-9)
    wrapped = fmap.solve_functional_map(coeffs_s, coeffs_t, evals_s, evals_t, mu=1e-2, regulariser=regulariser)
    np.testing.assert_allclose(wrapped, expected, rtol=1e-8, atol=1e-9)


def test_complex_map_matches_row_by_row_least_squares():
    rng = np.random.default_rng(1)
    coeffs_s = rng.standard_normal((8, 20)) + 1j * rng.standard_normal((8, 20))
    coeffs_t = rng.standard_normal((8, 20)) + 1j * rng.standard_normal((8, 20))
    evals_s, evals_t = np.sort(rng.uniform(0, 30, 8)), np.sort(rng.uniform(0, 30, 8))
    mask = commutativity_mask(torch.tensor(evals_s), torch.tensor(evals_t), "resolvent")
    expected = _row_by_row_reference(coeffs_s, coeffs_t, mask.numpy(), 1e-1)
    got = solve_regularised_map(torch.tensor(coeffs_s), torch.tensor(coeffs_t), mask, 1e-1)
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-8, atol=1e-9)
    wrapped = fmap.solve_complex_functional_map(coeffs_s, coeffs_t, evals_s, evals_t, mu=1e-1)
    np.testing.assert_allclose(wrapped, expected, rtol=1e-8, atol=1e-9)


def test_maps_on_meshes_match_numpy_pipeline(pair_shapes, pair_operators, small_config):
    """Same C and Q as the numpy layers fed by SpectralOperators' own coefficient helpers."""
    meshes, ops = pair_operators
    rng = np.random.default_rng(2)
    features = [rng.standard_normal((mesh.vertices.shape[0], 16)) for mesh in meshes]
    k, kc = small_config["k_fmap"], small_config["k_conn"]
    expected_c = fmap.solve_functional_map(ops[0].spectral_coefficients(features[0], k),
                                           ops[1].spectral_coefficients(features[1], k),
                                           ops[0].evals[:k], ops[1].evals[:k])
    expected_q = fmap.solve_complex_functional_map(ops[0].gradient_coefficients(features[0], kc),
                                                   ops[1].gradient_coefficients(features[1], kc),
                                                   ops[0].conn_evals[:kc], ops[1].conn_evals[:kc])
    tensors = [shape.tensors for shape in pair_shapes]
    torch_features = [torch.tensor(f, dtype=torch.float32) for f in features]
    got_c = functional_map(*tensors, *torch_features, k=k)
    got_q = complex_functional_map(*tensors, *torch_features, k_conn=kc)
    scale_c, scale_q = np.abs(expected_c).max(), np.abs(expected_q).max()
    np.testing.assert_allclose(got_c.numpy(), expected_c, atol=2e-3 * scale_c)
    np.testing.assert_allclose(got_q.numpy(), expected_q, atol=2e-3 * scale_q)


def test_identical_features_give_identity_map(pair_shapes, small_config):
    shape = pair_shapes[0]
    settings = LossSettings.from_config(small_config)
    features = shape.inputs.double()
    tensors = shape.tensors
    double = type(tensors)(**{name: None if value is None else (value.to(torch.complex128) if value.is_complex()
                                                                  else value.double())
                              for name, value in vars(tensors).items()})
    c = functional_map(double, double, features, features, k=settings.k_fmap, mu=1e-8)
    np.testing.assert_allclose(c.numpy(), np.eye(settings.k_fmap), atol=1e-4)


# ------------------------------------------------------------------------------ losses and training


def test_losses_are_finite_and_switchable(pair_shapes, small_config):
    source, target = pair_shapes
    config = dict(small_config, loss_weights={"ort": 1.0, "q_ort": 0.0, "bij": 0.5, "lap": 1.0, "coupling": 0.0})
    losses = unsupervised_losses(source.tensors, target.tensors, source.inputs, target.inputs,
                                 LossSettings.from_config(config))
    assert set(losses) == {"ort", "bij", "lap", "total"}
    assert all(torch.isfinite(value) for value in losses.values())
    torch.testing.assert_close(losses["total"], losses["ort"] + 0.5 * losses["bij"] + losses["lap"])
    with pytest.raises(ValueError, match="unknown loss"):
        LossSettings.from_config(dict(small_config, loss_weights={"nope": 1.0}))
    with pytest.raises(ValueError, match="all loss weights are zero"):
        unsupervised_losses(source.tensors, target.tensors, source.inputs, target.inputs,
                            LossSettings.from_config(dict(small_config, loss_weights={"ort": 0.0})))


def test_training_steps_reduce_the_loss(pair_shapes, small_config):
    trainer = Trainer(small_config, {"SMAL_r": list(pair_shapes)})
    totals = [trainer.train_step()[0]["total"] for _ in range(15)]
    assert trainer.step == 15
    assert np.mean(totals[-5:]) < 0.7 * np.mean(totals[:5])


def test_xyz_input_with_augmentation(pair_operators):
    config = load_config(overrides=SMALL + ['input="xyz"'])
    shapes = [shape_from_operators(mesh, ops, config) for mesh, ops in zip(*pair_operators)]
    assert shapes[0].inputs is None
    losses, names = Trainer(config, {"FAUST_r": shapes}).train_step()
    assert np.isfinite(losses["total"]) and set(names) == {"sphere", "blob"}


def test_config_overrides_and_errors(tmp_path):
    config = load_config(overrides=["lr=5e-4", "loss_weights.coupling=0", "input=hks"])
    assert config["lr"] == 5e-4 and config["loss_weights"]["coupling"] == 0 and config["input"] == "hks"
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"steps": 7, "loss_weights": {"lap": 2.0}}))
    config = load_config(path)
    assert config["steps"] == 7 and config["loss_weights"]["lap"] == 2.0 and config["loss_weights"]["ort"] == 1.0
    with pytest.raises(ValueError, match="unknown config key"):
        load_config(overrides=["learning_rate=1"])
    with pytest.raises(ValueError, match="key=value"):
        load_config(overrides=["lr"])
    with pytest.raises(ValueError, match="input"):
        load_config(overrides=["input=normals"])


@pytest.fixture
def tiny_data(tmp_path):
    """A data folder with a SMAL_r-like training split of three synthetic meshes."""
    folder = tmp_path / "data" / "SMAL_r" / "shapes_train"
    folder.mkdir(parents=True)
    meshes = sphere_pair()
    for mesh in meshes:
        write_off(folder / f"{mesh.name}.off", mesh.input_vertices, mesh.input_faces)
    trimesh = pytest.importorskip("trimesh")
    capsule = mesh_from_arrays(*_arrays(trimesh.creation.capsule(count=[12, 12])), name="capsule")
    write_off(folder / "capsule.off", capsule.input_vertices, capsule.input_faces)
    return tmp_path / "data"


def test_operators_computed_by_worker_processes_make_the_same_run(tiny_data, tmp_path, monkeypatch):
    from matcher.learning.training import _fill_operator_cache

    config = load_config(overrides=SMALL + ["datasets.FAUST_r=0", "augment_deform=1"])
    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path / "serial_cache"))
    run_training(dict(config), tmp_path / "serial", tiny_data, steps=2, show_progress=False)
    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path / "parallel_cache"))
    paths = sorted((tiny_data / "SMAL_r" / "shapes_train").glob("*.off"))
    _fill_operator_cache(paths, config, 2, show_progress=False)

    def cached(folder):
        return sorted(str(path.relative_to(folder)) for path in folder.rglob("*") if path.is_file())

    # the workers alone cached the operators of every mesh and of its deformed copy, as one process does
    assert cached(tmp_path / "parallel_cache") == cached(tmp_path / "serial_cache") != []
    run_training(dict(config), tmp_path / "parallel", tiny_data, steps=2, show_progress=False, workers=2)
    serial = torch.load(tmp_path / "serial" / "checkpoint.pt", weights_only=False)["model"]
    parallel = torch.load(tmp_path / "parallel" / "checkpoint.pt", weights_only=False)["model"]
    for name in serial:
        torch.testing.assert_close(parallel[name], serial[name], atol=0, rtol=0)


def _arrays(mesh):
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def test_resume_reproduces_an_uninterrupted_run_and_export_roundtrip(tiny_data, tmp_path, monkeypatch):
    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path / "cache"))   # operators computed once for 3 runs
    config = load_config(overrides=SMALL + ["datasets.FAUST_r=0"])
    assert run_training(dict(config), tmp_path / "full", tiny_data, steps=4, show_progress=False) == 4
    assert run_training(dict(config), tmp_path / "split", tiny_data, steps=2, show_progress=False) == 2
    with pytest.raises(ValueError, match="already has a checkpoint"):
        run_training(dict(config), tmp_path / "split", tiny_data, steps=2, show_progress=False)
    assert run_training(None, tmp_path / "split", tiny_data, resume=True, steps=4, show_progress=False) == 4
    full = torch.load(tmp_path / "full" / "checkpoint.pt", weights_only=False)["model"]
    split = torch.load(tmp_path / "split" / "checkpoint.pt", weights_only=False)["model"]
    for name in full:
        torch.testing.assert_close(split[name], full[name], atol=1e-5, rtol=1e-5)
    log = [json.loads(line) for line in (tmp_path / "split" / "losses.jsonl").read_text().splitlines()]
    assert [record["step"] for record in log] == [1, 2, 3, 4]

    weights = export_weights(tmp_path / "full", tmp_path / "weights" / "model.pt")
    extractor = load_bundled_model(weights)
    assert extractor.config["trained_steps"] == 4
    from matcher.geometry.operators import compute_operators

    mesh = sphere_pair()[1]
    features = extractor.features(mesh.vertices, compute_operators(mesh.vertices, mesh.faces))
    assert features.shape == (mesh.vertices.shape[0], 16) and features.dtype == np.float32


def test_remeshed_copies_join_the_training_shapes(tiny_data, tmp_path):
    pytest.importorskip("gpytoolbox")
    from matcher.learning.training import remeshed_copies

    config = load_config(overrides=SMALL + ["augment_remesh=2"])
    from matcher.geometry.mesh import load_mesh

    mesh = load_mesh(tiny_data / "SMAL_r" / "shapes_train" / "capsule.off")
    copies = remeshed_copies(mesh, config, shape_index=0)
    assert [shape.name for shape in copies] == ["capsule~remesh0", "capsule~remesh1"]
    assert len(copies[0].vertices) != len(copies[1].vertices)          # two different meshings
    assert all(shape.inputs.shape == (len(shape.vertices), 16) for shape in copies)
    again = remeshed_copies(mesh, config, shape_index=0)
    torch.testing.assert_close(again[0].vertices, copies[0].vertices)  # deterministic in (seed, shape, copy)
    assert remeshed_copies(mesh, load_config(overrides=SMALL), shape_index=0) == []
    with pytest.raises(ValueError, match="augment_remesh"):
        load_config(overrides=["augment_remesh=-1"])
    full = remeshed_copies(mesh, load_config(overrides=SMALL + ["augment_remesh=1", "augment_remesh_style=full"]),
                           shape_index=0)
    assert len(full) == 1 and len(full[0].vertices) != len(copies[0].vertices)   # the whole surface remeshed first
    with pytest.raises(ValueError, match="augment_remesh_style must be one of 'partial', 'full'"):
        load_config(overrides=["augment_remesh_style=even"])


def test_deformed_copies_join_the_training_shapes(tiny_data):
    from matcher.geometry.mesh import load_mesh
    from matcher.learning.training import deformed_copies

    mesh = load_mesh(tiny_data / "SMAL_r" / "shapes_train" / "capsule.off")
    copies = deformed_copies(mesh, load_config(overrides=SMALL + ["augment_deform=2"]), shape_index=0)
    assert [shape.name for shape in copies] == ["capsule~deform0", "capsule~deform1"]
    assert all(len(shape.vertices) == mesh.n_vertices for shape in copies)          # same vertices, moved
    assert not torch.allclose(copies[0].vertices, copies[1].vertices)
    assert not torch.allclose(copies[0].inputs, copies[1].inputs)                   # their own operators
    again = deformed_copies(mesh, load_config(overrides=SMALL + ["augment_deform=2"]), shape_index=0)
    torch.testing.assert_close(again[1].vertices, copies[1].vertices)                # deterministic
    assert deformed_copies(mesh, load_config(overrides=SMALL), shape_index=0) == []
    with pytest.raises(ValueError, match="augment_deform"):
        load_config(overrides=["augment_deform=-1"])


def test_train_command_reports_missing_gpytoolbox_in_one_line(tiny_data, tmp_path, capsys, monkeypatch):
    import argparse
    import sys

    from matcher.cli.train import register as register_cli

    monkeypatch.setitem(sys.modules, "gpytoolbox", None)               # import gpytoolbox now fails
    parser = argparse.ArgumentParser()
    register_cli(parser.add_subparsers())
    args = parser.parse_args(["train", "--data", str(tiny_data), "--out", str(tmp_path / "run"), "--steps", "1",
                              "--no-progress", "--set", "datasets.FAUST_r=0", "--set", "augment_remesh=1"]
                             + [item for override in SMALL for item in ("--set", override)])
    assert train_command(args) == 2
    assert "remeshing needs gpytoolbox" in capsys.readouterr().err


def test_a_run_can_start_from_saved_weights(tiny_data, tmp_path, small_config):
    torch.manual_seed(7)                                               # not the run's own initialisation (seed 0)
    saved_model = tmp_path / "start" / "net.pt"
    save_weights(build_model(small_config), small_config, saved_model)
    config = load_config(overrides=SMALL + ["datasets.FAUST_r=0", "lr=0", f"init_weights={saved_model}"])
    run_training(dict(config), tmp_path / "run", tiny_data, steps=1, show_progress=False)
    trained = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)["model"]
    start = torch.load(saved_model, weights_only=True)
    for name in start:                                                 # lr 0: the step left the loaded weights
        torch.testing.assert_close(trained[name], start[name])
    wider = load_config(overrides=SMALL + ["datasets.FAUST_r=0", "width=24", f"init_weights={saved_model}"])
    with pytest.raises(ValueError, match="does not fit"):
        run_training(wider, tmp_path / "wider", tiny_data, steps=1, show_progress=False)


def test_train_command_reports_errors(tmp_path, capsys):
    import argparse

    from matcher.cli.train import register as register_cli

    parser = argparse.ArgumentParser()
    register_cli(parser.add_subparsers())
    args = parser.parse_args(["train", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "run"),
                              "--steps", "1", "--no-progress"])
    assert train_command(args) == 2
    assert "training data not found" in capsys.readouterr().err
    args = parser.parse_args(["train", "--out", str(tmp_path / "run"), "--resume", "--set", "lr=1"])
    assert train_command(args) == 2


def test_training_files_use_only_training_splits():
    if not (DATA / "SMAL_r").is_dir() or not (DATA / "FAUST_r").is_dir():
        pytest.skip("benchmark data not available")
    files = training_files(DATA, {"SMAL_r": 1.0, "FAUST_r": 1.0})
    assert len(files["SMAL_r"]) == 32 and all(path.parent.name == "shapes_train" for path in files["SMAL_r"])
    assert [path.stem for path in files["FAUST_r"]] == [f"tr_reg_{i:03d}" for i in range(80)]


def test_excluded_shapes_leave_the_training_split():
    if not (DATA / "SMAL_r").is_dir() or not (DATA / "FAUST_r").is_dir():
        pytest.skip("benchmark data not available")
    files = training_files(DATA, {"SMAL_r": 1.0, "FAUST_r": 1.0}, ["HIPPO"])
    kept = [path.stem for path in files["SMAL_r"]]
    assert len(kept) == 28 and not any("hippo" in name.lower() for name in kept) and "cougar" in kept
    assert len(files["FAUST_r"]) == 80
    with pytest.raises(ValueError, match="leaves no FAUST_r training mesh"):
        training_files(DATA, {"FAUST_r": 1.0}, ["tr_reg"])


@pytest.mark.parametrize("bad", ['exclude_shapes="hippo"', "exclude_shapes=[1]", 'exclude_shapes=[" "]'])
def test_exclude_shapes_must_be_a_list_of_name_parts(bad):
    with pytest.raises(ValueError, match="exclude_shapes must be a list"):
        load_config(None, [bad])


# ------------------------------------------------------------------------------ bundled weights, adaptation


@pytest.fixture
def saved_model(tmp_path, small_config):
    torch.manual_seed(0)
    model = build_model(small_config)
    path = tmp_path / "weights" / "net.pt"
    save_weights(model, small_config, path)
    return path


def test_weights_roundtrip_and_checksum_mismatch(saved_model):
    extractor = load_bundled_model(saved_model)
    assert extractor.config["width"] == 16
    data = bytearray(saved_model.read_bytes())
    data[-10] ^= 0xFF
    saved_model.write_bytes(bytes(data))
    with pytest.raises(WeightsUnavailable, match="checksum mismatch"):
        load_bundled_model(saved_model)


def test_features_of_saved_weights_are_disk_cached_per_mesh_and_weights(saved_model, small_config, tmp_path,
                                                                       monkeypatch):
    from matcher.geometry.operators import compute_operators
    from matcher.io import cache
    from matcher.learning import learned

    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path / "cache"))
    def entries():
        return sorted((tmp_path / "cache" / f"v{cache.CACHE_VERSION}" / "features").glob("*.npz"))

    mesh = sphere_pair()[0]
    ops = compute_operators(mesh.vertices, mesh.faces)
    assert ops.cache_key is not None
    extractor = load_bundled_model(saved_model)
    computed = extractor.features(mesh.vertices, ops)
    assert len(entries()) == 1

    real_evaluate = learned._evaluate
    monkeypatch.setattr(learned, "_evaluate", lambda *args: pytest.fail("cached features recomputed"))
    np.testing.assert_array_equal(load_bundled_model(saved_model).features(mesh.vertices, ops), computed)
    monkeypatch.setattr(learned, "_evaluate", real_evaluate)

    # other weights: their own entry and their own features
    torch.manual_seed(1)
    other_path = tmp_path / "other" / "net.pt"
    save_weights(build_model(small_config), small_config, other_path)
    other = load_bundled_model(other_path).features(mesh.vertices, ops)
    assert len(entries()) == 2 and not np.allclose(other, computed)
    # a model built in memory, or operators computed without the cache, have no key: nothing is stored
    learned.FeatureExtractor(build_model(small_config), small_config).features(mesh.vertices, ops)
    uncached_ops = compute_operators(mesh.vertices, mesh.faces, use_cache=False)
    assert uncached_ops.cache_key is None
    extractor.features(mesh.vertices, uncached_ops)
    assert len(entries()) == 2
    # an entry of the wrong shape is a miss, recomputed and replaced
    cache.store("features", extractor._features_key(mesh.vertices, ops), {"features": computed[:10]})
    np.testing.assert_array_equal(extractor.features(mesh.vertices, ops), computed)
    assert load_bundled_model(saved_model).features(mesh.vertices, ops).shape == computed.shape


def test_config_edit_and_missing_files_are_reported(saved_model):
    config_path = saved_model.with_suffix(".json")
    config_path.write_text(config_path.read_text().replace('"width": 16', '"width": 32'))
    with pytest.raises(WeightsUnavailable, match="checksum mismatch"):
        load_bundled_model(saved_model)
    saved_model.with_suffix(".sha256").unlink()
    with pytest.raises(WeightsUnavailable, match="missing"):
        load_bundled_model(saved_model)
    with pytest.raises(WeightsUnavailable, match="missing"):
        load_bundled_model(saved_model.parent / "absent.pt")


def test_adapt_improves_pair_loss_and_keeps_weights(saved_model, pair_operators):
    extractor = load_bundled_model(saved_model)
    meshes, ops = pair_operators
    before = {name: value.clone() for name, value in extractor.model.state_dict().items()}
    fractions = []
    features_s, features_t = adapt(extractor, meshes[0].vertices, ops[0], meshes[1].vertices, ops[1], steps=5,
                                   lr=5e-3, progress=lambda stage, fraction: fractions.append(fraction))
    assert features_s.shape == (len(meshes[0].vertices), 16) and features_t.dtype == np.float32
    assert fractions[-1] == 1.0
    for name, value in extractor.model.state_dict().items():
        torch.testing.assert_close(value, before[name])
    settings = LossSettings.from_config(extractor.config)
    tensors = [extractor.prepare(mesh.vertices, op)[0] for mesh, op in zip(meshes, ops)]
    adapted = unsupervised_losses(*tensors, torch.from_numpy(features_s), torch.from_numpy(features_t), settings)
    plain = unsupervised_losses(*tensors, torch.from_numpy(extractor.features(meshes[0].vertices, ops[0])),
                                torch.from_numpy(extractor.features(meshes[1].vertices, ops[1])), settings)
    assert float(adapted["total"]) < float(plain["total"])


def test_adapt_can_be_cancelled(saved_model, pair_operators):
    from matcher.progress import MatchCancelled

    extractor = load_bundled_model(saved_model)
    mesh, ops = pair_operators[0][0], pair_operators[1][0]
    with pytest.raises(MatchCancelled):
        adapt(extractor, mesh.vertices, ops, mesh.vertices, ops, steps=3, should_stop=lambda: True)


def test_features_warn_about_missing_eigenpairs(saved_model, pair_operators):
    import dataclasses

    extractor = load_bundled_model(saved_model)
    mesh, ops = pair_operators[0][0], pair_operators[1][0]
    truncated = dataclasses.replace(ops, evals=ops.evals[:20], evecs=ops.evecs[:, :20])
    with pytest.warns(RuntimeWarning, match="eigenpairs"):
        assert extractor.features(mesh.vertices, truncated).shape[0] == len(mesh.vertices)


def test_ridge_adds_a_relative_tikhonov_term():
    """ridge r: every row solves (G + mu diag(mask_i) + r mean(diag G) I) x = ...; checked row by row."""
    rng = np.random.default_rng(5)
    coeffs_s, coeffs_t = rng.standard_normal((10, 25)), rng.standard_normal((10, 25))
    evals_s, evals_t = np.sort(rng.uniform(0, 50, 10)), np.sort(rng.uniform(0, 60, 10))
    mask = commutativity_mask(torch.tensor(evals_s), torch.tensor(evals_t), "resolvent").numpy()
    ridge, mu = 0.05, 1e-3
    scale = np.mean(np.diag(coeffs_s @ coeffs_s.T))
    expected = _row_by_row_reference(coeffs_s, coeffs_t, mask + ridge * scale / mu, mu)
    got = solve_regularised_map(torch.tensor(coeffs_s), torch.tensor(coeffs_t), torch.tensor(mask), mu, ridge)
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-8, atol=1e-9)
    plain = solve_regularised_map(torch.tensor(coeffs_s), torch.tensor(coeffs_t), torch.tensor(mask), mu)
    assert np.linalg.norm(got.numpy()) < np.linalg.norm(plain.numpy())  # the ridge shrinks the map


def test_match_uses_an_explicit_weights_file_and_refuses_a_bad_one(saved_model, pair_operators, tmp_path):
    from matcher.pipeline import match

    source, target = pair_operators[0]
    # (an untrained network: without wks_check=False its map may lose the WKS check to the WKS map)
    result = match(source, target, weights=str(saved_model), refine=False, k=40, k_init=12, k_conn=8, wks_check=False)
    assert result.feature_source == "learned" and not any("unavailable" in note for note in result.warnings)
    assert result.source_to_target.shape == (len(source.input_vertices),)
    # a named file is what the user asked for: no silent fallback to WKS
    with pytest.raises(WeightsUnavailable, match="missing"):
        match(source, target, weights=str(tmp_path / "absent.pt"), refine=False, k=40, k_init=12)


def test_cli_reports_an_unusable_weights_file_in_one_line(pair_operators, tmp_path, capsys):
    from matcher.cli import main

    paths = [write_off(tmp_path / f"mesh{index}.off", mesh.input_vertices, mesh.input_faces)
             for index, mesh in enumerate(pair_operators[0])]
    code = main(["match", str(paths[0]), str(paths[1]), "-o", str(tmp_path / "map.txt"),
                 "--weights", str(tmp_path / "absent.pt"), "--quiet"])
    assert code == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "absent.pt" in error[0] and "missing" in error[0]
    assert not (tmp_path / "map.txt").exists()
