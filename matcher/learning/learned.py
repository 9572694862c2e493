"""Learned per-vertex features: the shipped DiffusionNet weights, feature extraction, test-time adaptation.

Public API (used by :mod:`matcher.pipeline`)::

    load_bundled_model(path=DEFAULT_WEIGHTS, device="cpu") -> FeatureExtractor
        Load ``<stem>.pt`` (torch state_dict), ``<stem>.json`` (the training config) and verify both
        against ``<stem>.sha256`` (``sha256sum -c`` format). Raises WeightsUnavailable (one-line
        message) when a file is missing, a checksum differs or the weights do not fit the config.
    FeatureExtractor.features(vertices (n, 3), ops: SpectralOperators) -> np.ndarray (n, d) float32
        ``vertices`` are the mesh's internal (centred, unit-area) coordinates; only XYZ-input models
        use them. Input descriptors (WKS by default, HKS or XYZ) follow the config. Features of weights
        loaded by load_bundled_model are disk-cached per mesh (matcher.io.cache, namespace "features", keyed by
        the operators' cache key and the weights' checksums).
    adapt(extractor, vertices_S, ops_S, vertices_T, ops_T, *, steps, lr=None, progress=None,
          should_stop=None) -> (features_S (n_S, d), features_T (n_T, d)) float32
        Test-time adaptation: ``steps`` Adam steps of the unsupervised training losses on this pair
        with a deep copy of the model; the extractor's own weights are left unchanged.
    save_weights(model, config, path) -> None
        Write the three files read by load_bundled_model (used by ``train --export``).
"""
from __future__ import annotations

import copy
import hashlib
import json
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from matcher.io import cache
from matcher.learning.network import DiffusionNet, OperatorTensors
from matcher.progress import ProgressCallback, StopCallback, check_cancelled
from matcher.spectral import descriptors
from matcher.spectral.fmap_torch import LossSettings, unsupervised_losses

if TYPE_CHECKING:
    from matcher.geometry.operators import SpectralOperators

DEFAULT_WEIGHTS = Path(__file__).resolve().parents[2] / "resources" / "weights" / "diffusionnet_default.pt"
INPUT_KINDS = ("wks", "hks", "xyz")
DEFAULT_ADAPT_LR = 1e-4
FEATURES_CACHE_VERSION = 2  # 2: WKS / HKS input from the first k_diffusion eigenpairs only (operators with more)


class WeightsUnavailable(ValueError):
    """The bundled weights are missing, corrupt (checksum mismatch) or do not fit their config."""


def companion_paths(path: Path) -> tuple[Path, Path]:
    """``(<stem>.json, <stem>.sha256)`` beside the weights file ``path``."""
    return path.with_suffix(".json"), path.with_suffix(".sha256")


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def build_model(config: dict) -> DiffusionNet:
    """The DiffusionNet described by a training config (see ``configs/default.json``)."""
    return DiffusionNet(in_channels=input_channels(config), out_channels=int(config["out_channels"]),
                        width=int(config["width"]), n_blocks=int(config["n_blocks"]),
                        dropout=float(config.get("dropout", 0.0)),
                        normalize_output=bool(config.get("normalize_features", False)))


def input_channels(config: dict) -> int:
    return 3 if config["input"] == "xyz" else int(config["input_dim"])


def input_features(config: dict, vertices: np.ndarray | None, ops: "SpectralOperators") -> np.ndarray:
    """Network input ``(n, C_in)`` float32 for a mesh: WKS / HKS of its spectrum or its coordinates.

    ``vertices`` ``(n, 3)`` internal coordinates (only read for ``input == 'xyz'``). WKS / HKS use the first
    ``config['k_diffusion']`` eigenpairs of ``ops`` only, the spectrum the network was trained on: their energy / time
    range follows the largest eigenvalue used, so operators with more eigenpairs (``match --k 200``) would otherwise
    shift every input channel.
    """
    kind = config["input"]
    k = min(int(config["k_diffusion"]), ops.evals.shape[0])
    if kind == "wks":
        values = descriptors.wks(ops.evals[:k], ops.evecs[:, :k], ops.mass, n_energies=int(config["input_dim"]))
    elif kind == "hks":
        values = descriptors.hks(ops.evals[:k], ops.evecs[:, :k], ops.mass, n_times=int(config["input_dim"]))
    elif kind == "xyz":
        if vertices is None or np.shape(vertices) != (ops.n_vertices, 3):
            raise ValueError(f"XYZ-input features need the ({ops.n_vertices}, 3) vertex array of the mesh")
        values = vertices
    else:
        raise ValueError(f"unknown network input {kind!r} (use one of {', '.join(INPUT_KINDS)})")
    return np.ascontiguousarray(values, dtype=np.float32)


class FeatureExtractor:
    """A trained DiffusionNet with its config: per-vertex features for any mesh.

    Attributes: ``model`` (DiffusionNet, eval mode), ``config`` (dict), ``device`` (torch.device),
    ``weights_digest``: the SHA-256 checksums of the weights and config files it was loaded from
    (:func:`load_bundled_model`), or None for a model built in memory; only then are its features disk-cached.
    """

    def __init__(self, model: DiffusionNet, config: dict, device: torch.device | str = "cpu", *,
                 weights_digest: str | None = None):
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.config = config
        self.weights_digest = weights_digest

    @property
    def k_diffusion(self) -> int:
        return int(self.config["k_diffusion"])

    def prepare(self, vertices: np.ndarray | None, ops: "SpectralOperators") -> tuple[OperatorTensors, torch.Tensor]:
        """Operator tensors and network input ``(n, C_in)`` of one mesh, on the extractor's device.

        Warns (RuntimeWarning) when the mesh has fewer eigenpairs than the network was trained with.
        """
        self._check_eigenpairs(ops)
        tensors = OperatorTensors.from_operators(ops, k_diffusion=self.k_diffusion).to(self.device)
        inputs = torch.from_numpy(input_features(self.config, vertices, ops)).to(self.device)
        return tensors, inputs

    def features(self, vertices: np.ndarray | None, ops: "SpectralOperators") -> np.ndarray:
        """Learned features ``(n, d)`` float32 of the mesh with internal ``vertices`` ``(n, 3)`` and ``ops``.

        From the disk cache when this extractor's weights came from files and ``ops`` from the operator cache
        (``ops.cache_key``): the entry is keyed by both, so other weights or another mesh never hit it. The cached
        array is the one computed, bit for bit."""
        key = self._features_key(vertices, ops)
        if key is not None:
            stored = cache.load("features", key)
            if stored is not None and _fits(stored.get("features"), ops.n_vertices, int(self.config["out_channels"])):
                self._check_eigenpairs(ops)
                return stored["features"]
        tensors, inputs = self.prepare(vertices, ops)
        result = _evaluate(self.model, tensors, inputs)
        if key is not None:
            cache.store("features", key, {"features": result})
        return result

    def _features_key(self, vertices: np.ndarray | None, ops: "SpectralOperators") -> str | None:
        """The feature cache key of a mesh, or None when the weights or the operators have no key of their own."""
        if self.weights_digest is None or ops.cache_key is None:
            return None
        # XYZ input reads the vertices themselves (the operators' key covers the mesh they were computed on)
        arrays = (np.asarray(vertices, dtype=np.float64),) if self.config["input"] == "xyz" else ()
        return cache.content_key(*arrays, operators=ops.cache_key, weights=self.weights_digest,
                                 device=self.device.type, version=FEATURES_CACHE_VERSION)

    def _check_eigenpairs(self, ops: "SpectralOperators") -> None:
        if ops.evecs.shape[1] < self.k_diffusion:
            warnings.warn(f"learned features use {ops.evecs.shape[1]} eigenpairs but the network was trained "
                          f"with {self.k_diffusion}; features may be degraded", RuntimeWarning, stacklevel=4)


def _fits(features: np.ndarray | None, n_vertices: int, channels: int) -> bool:
    """Whether a cached feature array is float32 (n_vertices, channels)."""
    return features is not None and features.dtype == np.float32 and features.shape == (n_vertices, channels)


def _evaluate(model: DiffusionNet, tensors: OperatorTensors, inputs: torch.Tensor) -> np.ndarray:
    model.eval()
    with torch.no_grad():
        return model(tensors, inputs).cpu().numpy().astype(np.float32)


def save_weights(model: DiffusionNet, config: dict, path: Path) -> None:
    """Write ``path`` (state_dict), ``<stem>.json`` (config) and ``<stem>.sha256`` (checksums of both)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    config_path, checksum_path = companion_paths(path)
    state = {name: tensor.detach().cpu().contiguous() for name, tensor in model.state_dict().items()}
    torch.save(state, path)
    config_path.write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")
    checksum_path.write_text("".join(f"{file_sha256(item)}  {item.name}\n" for item in (path, config_path)))


def load_bundled_model(path: Path | str = DEFAULT_WEIGHTS, device: torch.device | str = "cpu") -> FeatureExtractor:
    """The FeatureExtractor stored at ``path`` (+ ``.json`` config + ``.sha256``), checksums verified.

    Raises WeightsUnavailable with a one-line message when anything is missing or does not match.
    """
    path = Path(path)
    config_path, checksum_path = companion_paths(path)
    for needed in (path, config_path, checksum_path):
        if not needed.is_file():
            raise WeightsUnavailable(f"{needed}: weights file missing (train and export a model with "
                                     f"'train ... --export', or use descriptor features)")
    expected = _read_checksums(checksum_path)
    for item in (path, config_path):
        if item.name not in expected:
            raise WeightsUnavailable(f"{checksum_path}: no checksum listed for {item.name}")
        if file_sha256(item) != expected[item.name]:
            raise WeightsUnavailable(f"{item}: SHA-256 checksum mismatch (file corrupt or modified)")
    try:
        config = json.loads(config_path.read_text())
        model = build_model(config)
        model.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
    except (ValueError, KeyError, TypeError, RuntimeError, OSError) as error:
        first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise WeightsUnavailable(f"{path}: weights do not fit their config ({first_line})") from None
    return FeatureExtractor(model, config, device,
                            weights_digest=f"{expected[path.name]}:{expected[config_path.name]}")


def _read_checksums(checksum_path: Path) -> dict[str, str]:
    """``{file name: hex digest}`` from a ``sha256sum``-style file."""
    checksums = {}
    for line in checksum_path.read_text().splitlines():
        parts = line.split()
        if len(parts) == 2 and len(parts[0]) == 64:
            checksums[parts[1].lstrip("*")] = parts[0].lower()
    return checksums


def adapt(extractor: FeatureExtractor, vertices_source: np.ndarray | None, ops_source: "SpectralOperators",
          vertices_target: np.ndarray | None, ops_target: "SpectralOperators", *, steps: int,
          lr: float | None = None, progress: ProgressCallback | None = None,
          should_stop: StopCallback | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Features ``(n_S, d)``, ``(n_T, d)`` float32 after ``steps`` unsupervised Adam steps on this pair.

    Works on a deep copy of ``extractor.model`` (dropout off, learning rate ``lr`` or the config's
    ``adapt_lr``), so the extractor is unchanged. ``progress("adapt", fraction)`` is reported after
    every step; ``should_stop()`` is polled before every step (raises MatchCancelled).
    """
    if steps < 0:
        raise ValueError(f"adapt steps must be >= 0, got {steps}")
    tensors_source, inputs_source = extractor.prepare(vertices_source, ops_source)
    tensors_target, inputs_target = extractor.prepare(vertices_target, ops_target)
    model = copy.deepcopy(extractor.model).eval()
    settings = LossSettings.from_config(extractor.config)
    optimizer = torch.optim.Adam(model.parameters(), lr=float(lr if lr is not None else extractor.config.get("adapt_lr", DEFAULT_ADAPT_LR)))
    generator = torch.Generator(device=extractor.device).manual_seed(int(extractor.config.get("seed", 0)))
    for step in range(steps):
        check_cancelled(should_stop, "test-time adaptation")
        optimizer.zero_grad()
        losses = unsupervised_losses(tensors_source, tensors_target, model(tensors_source, inputs_source),
                                     model(tensors_target, inputs_target), settings, generator=generator)
        losses["total"].backward()
        optimizer.step()
        if progress is not None:
            progress("adapt", (step + 1) / steps)
    return _evaluate(model, tensors_source, inputs_source), _evaluate(model, tensors_target, inputs_target)
