"""The device option (``--device auto|cpu|cuda``): its plumbing, the resolution of 'auto', the error without a GPU,
and the device code paths of the nearest-neighbour searches and soft maps (run on the CPU here)."""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest
import torch

from matcher import MatchOptions, cli, match
from matcher.cli.options import MATCH_OPTIONS, add_matcher_options, check_against, matcher_options
from matcher.learning import learned
from matcher.pipeline import options as pipeline_options
from matcher.spectral import nearest

REPO = Path(__file__).resolve().parents[1]
SOURCE, TARGET = REPO / "resources" / "samples" / "creature_a.off", REPO / "resources" / "samples" / "creature_b.off"


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path / "cache"))


@pytest.fixture
def no_gpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


def test_the_option_is_declared_once_with_the_same_choices():
    assert MatchOptions().device == "auto"
    assert pipeline_options.DEVICES == nearest.DEVICES
    declared = {option.field: option for option in MATCH_OPTIONS}["device"]
    assert declared.flag == "--device" and declared.choices == nearest.DEVICES
    check_against(MatchOptions)
    with pytest.raises(ValueError, match="device must be one of auto, cpu, cuda, not 'gpu'"):
        MatchOptions(device="gpu")
    parser = argparse.ArgumentParser()
    add_matcher_options(parser)
    assert matcher_options(parser.parse_args(["--device", "cuda"])) == {"device": "cuda"}
    assert "device" not in matcher_options(parser.parse_args([]))
    with pytest.raises(SystemExit):
        parser.parse_args(["--device", "gpu"])


def test_the_viewer_dock_offers_the_same_choices():
    pytest.importorskip("PySide6")
    from app.options_dock import DOCK_OPTIONS, check_dock_options

    check_dock_options(MatchOptions)
    dock_option = {option.field: option for option in DOCK_OPTIONS}["device"]
    assert tuple(value for value, _ in dock_option.choices) == nearest.DEVICES


def test_auto_resolves_to_the_cpu_without_a_gpu_and_to_cuda_with_one(monkeypatch, no_gpu):
    assert nearest.resolve_device("auto") == "cpu"
    assert nearest.resolve_device("cpu") == "cpu"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert nearest.resolve_device("auto") == "cuda"
    assert nearest.resolve_device("cuda") == "cuda"
    assert nearest.resolve_device("cpu") == "cpu"


def test_cuda_without_a_gpu_is_a_clear_one_line_error(no_gpu, tmp_path, capsys):
    with pytest.raises(nearest.DeviceUnavailable) as raised:
        nearest.resolve_device("cuda")
    message = str(raised.value)
    assert "\n" not in message and "cuda" in message and "--device auto or --device cpu" in message
    # before anything is loaded: the missing mesh files are never read
    with pytest.raises(nearest.DeviceUnavailable):
        match(tmp_path / "absent_a.off", tmp_path / "absent_b.off", device="cuda")
    assert cli.main(["match", str(SOURCE), str(TARGET), "-o", str(tmp_path / "map.txt"), "--device", "cuda",
                     "--quiet"]) == 2
    error_lines = capsys.readouterr().err.strip().splitlines()
    assert len(error_lines) == 1 and "finds no CUDA GPU" in error_lines[0]
    assert not (tmp_path / "map.txt").exists()


def test_the_cpu_result_names_its_device(no_gpu):
    result = match(SOURCE, TARGET, features="descriptors", fast=True, k=40)
    assert result.options.device == "cpu"
    assert nearest.current_device() == "cpu", "the device is set for the match only"


def test_a_cuda_match_sends_the_network_searches_and_soft_maps_to_the_device(monkeypatch):
    """'auto' with a GPU: the network is loaded for 'cuda' and the device code paths run. The GPU is mocked: the
    device functions run here on the CPU device, which is what their torch operations do on the GPU."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    calls = {"knn": 0, "candidates": 0, "sinkhorn": 0}
    devices = []

    def counted(name, function):
        def run(*args, **kwargs):
            calls[name] += 1
            args = tuple(torch.device("cpu") if isinstance(arg, torch.device) else arg for arg in args)
            return function(*args, **kwargs)
        return run

    monkeypatch.setattr(nearest, "_knn_on", counted("knn", nearest._knn_on))
    monkeypatch.setattr(nearest, "_nearest_candidates_on", counted("candidates", nearest._nearest_candidates_on))
    monkeypatch.setattr(nearest, "_sinkhorn_on", counted("sinkhorn", nearest._sinkhorn_on))
    loader = learned.load_bundled_model

    def load_on_cpu(path=learned.DEFAULT_WEIGHTS, device="cpu"):
        devices.append(str(device))
        return loader(path, device="cpu")

    monkeypatch.setattr(learned, "load_bundled_model", load_on_cpu)
    # the device functions see a torch.device('cuda'); the wrappers above swap it for the CPU
    result = match(SOURCE, TARGET, fast=True)
    assert result.options.device == "cuda"
    assert devices == ["cuda"]
    assert calls["knn"] > 0 and calls["sinkhorn"] > 0 and calls["candidates"] >= calls["sinkhorn"]
    assert result.inconsistency < 0.05
    assert nearest.current_device() == "cpu"


def test_the_device_searches_agree_with_the_cpu_ones():
    rng = np.random.default_rng(3)
    query, database = rng.normal(size=(600, 24)), rng.normal(size=(800, 24))
    database = np.concatenate([database, database[:40]])  # exact ties: both keep the lower index
    cpu = torch.device("cpu")
    np.testing.assert_array_equal(nearest._knn_on(query, database, cpu, chunk_size=128), nearest.knn(query, database))
    indices, distances = nearest._nearest_candidates_on(query, database, 16, cpu)
    expected_indices, expected_distances = nearest.nearest_candidates(query, database, 16)
    np.testing.assert_allclose(distances.numpy(), expected_distances, rtol=1e-5, atol=1e-6)
    assert (indices.numpy() == expected_indices).mean() > 0.99
    soft = nearest._sinkhorn_on(query, database, cpu, epsilon=0.1, iterations=5, candidates=32)
    expected = nearest.sinkhorn_soft_map(query, database)
    assert soft.shape == expected.shape and abs(soft - expected).max() < 1e-9
    np.testing.assert_allclose(np.asarray(soft.sum(axis=1)).ravel(), 1.0)
    with nearest.on_device("cpu"):
        np.testing.assert_array_equal(nearest.knn(query, database), nearest._knn_on(query, database, cpu))
    with pytest.raises(ValueError, match="resolve_device"):
        with nearest.on_device("auto"):
            pass
