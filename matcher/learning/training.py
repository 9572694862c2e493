"""Unsupervised DUO-FMNet-style training of the DiffusionNet feature extractor (the ``train`` command).

Each step draws a random pair (S, T) of training shapes of one dataset, computes DiffusionNet features
on both, the functional maps C_ST, C_TS and complex maps Q_ST, Q_TS from them, and minimises the
losses of :mod:`matcher.spectral.fmap_torch` (no ground truth is used).

Training data (and nothing else, so the benchmarks stay unseen): ``SMAL_r/shapes_train/*.off`` and
``FAUST_r/tr_reg_000.off`` ... ``tr_reg_079.off`` under ``--data``. Operators come from
:func:`matcher.geometry.operators.compute_operators` (disk-cached) and stay in memory as torch tensors.
``augment_remesh`` N > 0 adds N remeshings of every training shape, each coarser in one random region
(:mod:`matcher.geometry.remesh`, like FAUST_a's meshing), to the pool pairs are drawn from; ``augment_deform``
N > 0 adds N copies of every training shape deformed non-isometrically (:func:`matcher.geometry.deform.regional_scaling`:
regions scaled differently and anisotropically), so the features see builds the training set lacks. ``init_weights``
(a weights file, as written by ``--export``) starts the run from that model instead of a random one.
``exclude_shapes`` (a list of name parts, case-insensitive) leaves every training mesh whose file name contains one
of them out of the run: ``["hippo"]`` trains without SMAL_r's hippos, so that pairs with them
(:mod:`matcher.benchmark.proxies`, ``SMAL_r_train_hippos_left_out``) test a class the model has never seen.

A run folder ``--out`` holds ``config.json``, ``checkpoint.pt`` (model, optimiser, scheduler, step;
written every ``checkpoint_every`` steps and at the end) and ``losses.jsonl`` (one line per
``log_every`` steps: step, learning rate, seconds per step, mean losses of the window). Every step is
seeded from ``(seed, step)``, so a resumed run draws the same pairs as an uninterrupted one.

    train --data ../shared/data --out runs/NAME [--config F] [--set key=value ...] [--resume]
          [--steps N] [--device cpu|cuda] [--threads N] [--workers N] [--export [--export-path P]]
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from matcher.geometry.remesh import REMESH_STYLES, density_varied_remesh
from matcher.learning.learned import (
    DEFAULT_WEIGHTS,
    build_model,
    input_features,
    load_bundled_model,
    save_weights,
)
from matcher.learning.network import OperatorTensors
from matcher.spectral.fmap_torch import LossSettings, unsupervised_losses

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "default.json"
MAX_EXPORT_BYTES = 20 * 1024 * 1024
FAUST_TRAIN_IDS = range(0, 80)


# ------------------------------------------------------------------------------------------ config


def load_config(path: Path | str | None = None, overrides: list[str] | tuple[str, ...] = ()) -> dict:
    """The default config, updated by the JSON file ``path`` and then by ``key=value`` overrides.

    Values of overrides are parsed as JSON when possible (``lr=5e-4``, ``loss_weights.coupling=0``,
    ``input="xyz"`` or ``input=xyz``); dotted keys reach into nested dicts. Unknown keys are errors.
    """
    config = json.loads(DEFAULT_CONFIG.read_text())
    if path is not None:
        path = Path(path)
        try:
            update = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise ValueError(f"{path}: cannot read config ({error})") from None
        if not isinstance(update, dict):
            raise ValueError(f"{path}: config must be a JSON object")
        for key, value in update.items():
            _set_key(config, key.split("."), value, source=str(path))
    for override in overrides:
        key, separator, raw = override.partition("=")
        if not separator or not key:
            raise ValueError(f"override {override!r} is not of the form key=value")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        _set_key(config, key.split("."), value, source=f"--set {override}")
    validate_config(config)
    return config


def _set_key(config: dict, keys: list[str], value, source: str) -> None:
    target = config
    for depth, key in enumerate(keys):
        if not isinstance(target, dict) or key not in target:
            if isinstance(target, dict) and depth == len(keys) - 1 and keys[0] in ("datasets", "loss_weights"):
                target[key] = value   # new dataset / loss names are checked by validate_config
                return
            raise ValueError(f"{source}: unknown config key {'.'.join(keys[: depth + 1])!r}")
        if depth == len(keys) - 1:
            if isinstance(target[key], dict) and isinstance(value, dict):
                for sub_key, sub_value in value.items():
                    _set_key(target[key], [sub_key], sub_value, source)
            else:
                target[key] = value
        else:
            target = target[key]


def validate_config(config: dict) -> None:
    """Raise ValueError (one line) for an inconsistent config."""
    if config["input"] not in ("wks", "hks", "xyz"):
        raise ValueError(f"config input must be 'wks', 'hks' or 'xyz', not {config['input']!r}")
    unknown = set(config["datasets"]) - set(DATASET_LISTERS)
    if unknown:
        raise ValueError(f"unknown training dataset(s) {sorted(unknown)}; known: {', '.join(DATASET_LISTERS)}")
    if not any(float(weight) > 0 for weight in config["datasets"].values()):
        raise ValueError("config datasets: at least one dataset needs a positive weight")
    if not 2 <= int(config["k_fmap"]) <= int(config["k_diffusion"]):
        raise ValueError("config needs 2 <= k_fmap <= k_diffusion")
    for name in ("steps", "checkpoint_every", "log_every", "lr_decay_every", "width", "n_blocks", "out_channels"):
        if int(config[name]) < 1:
            raise ValueError(f"config {name} must be >= 1")
    LossSettings.from_config(config)   # checks the loss names
    if int(config["augment_remesh"]) < 0:
        raise ValueError("config augment_remesh (remeshed copies per training shape) must be >= 0")
    if int(config["augment_deform"]) < 0:
        raise ValueError("config augment_deform (deformed copies per training shape) must be >= 0")
    excluded = config["exclude_shapes"]
    if not isinstance(excluded, list) or not all(isinstance(part, str) and part.strip() for part in excluded):
        raise ValueError("config exclude_shapes must be a list of non-empty name parts, e.g. [\"hippo\"]")
    if config["augment_remesh_style"] not in REMESH_STYLES:
        raise ValueError(f"config augment_remesh_style must be one of {', '.join(map(repr, REMESH_STYLES))}, "
                         f"not {config['augment_remesh_style']!r}")


# ------------------------------------------------------------------------------------------ data


def _smal_train(data_root: Path) -> list[Path]:
    return sorted((data_root / "SMAL_r" / "shapes_train").glob("*.off"))


def _faust_train(data_root: Path) -> list[Path]:
    return [data_root / "FAUST_r" / f"tr_reg_{index:03d}.off" for index in FAUST_TRAIN_IDS]


DATASET_LISTERS = {"SMAL_r": _smal_train, "FAUST_r": _faust_train}


def training_files(data_root: Path, datasets: dict[str, float], exclude: list[str] | tuple[str, ...] = ()
                   ) -> dict[str, list[Path]]:
    """``{dataset: [mesh paths]}`` of the training split of every dataset with a positive weight, without the meshes
    whose file name contains one of the ``exclude`` parts (case-insensitive)."""
    files = {}
    parts = [part.lower() for part in exclude]
    for name, weight in datasets.items():
        if float(weight) <= 0:
            continue
        paths = DATASET_LISTERS[name](Path(data_root))
        missing = [path for path in paths if not path.is_file()]
        if not paths or missing:
            shown = missing[0] if missing else Path(data_root) / name
            raise ValueError(f"{shown}: training data not found (expected the {name} training split under {data_root})")
        kept = [path for path in paths if not any(part in path.stem.lower() for part in parts)]
        if not kept:
            raise ValueError(f"exclude_shapes {list(exclude)} leaves no {name} training mesh; give {name} weight 0 "
                             "instead")
        files[name] = kept
    return files


@dataclass
class TrainingShape:
    """One training mesh held in memory: ``tensors`` (operators), ``inputs`` ``(n, C_in)`` float32 (WKS/HKS)
    or ``vertices`` ``(n, 3)`` float32 (internal coordinates, for XYZ input with augmentation)."""

    name: str
    tensors: OperatorTensors
    inputs: torch.Tensor | None
    vertices: torch.Tensor


def remeshed_copies(mesh, config: dict, shape_index: int) -> list[TrainingShape]:
    """``config['augment_remesh']`` remeshings of the :class:`matcher.geometry.mesh.Mesh` ``mesh``, each coarser in one
    random region (:func:`matcher.geometry.remesh.density_varied_remesh` with the settings
    ``matcher.geometry.remesh.REMESH_STYLES[config['augment_remesh_style']]``), named ``<name>~remesh<i>``. Deterministic
    in ``(seed, shape_index, i)``; their operators go through the disk cache like the originals'."""
    from matcher.geometry.mesh import mesh_from_arrays

    shapes = []
    for copy in range(int(config["augment_remesh"])):
        rng = np.random.default_rng([int(config["seed"]), shape_index, copy])
        vertices, faces = density_varied_remesh(mesh.vertices, mesh.faces, rng,
                                                **REMESH_STYLES[config["augment_remesh_style"]])
        shapes.append(shape_from_mesh(mesh_from_arrays(vertices, faces, name=f"{mesh.name}~remesh{copy}"), config))
    return shapes


def deformed_copies(mesh, config: dict, shape_index: int) -> list[TrainingShape]:
    """``config['augment_deform']`` non-isometric deformations of ``mesh`` (:func:`matcher.geometry.deform.regional_scaling`;
    same faces, vertex order kept), named ``<name>~deform<i>``. Deterministic in ``(seed, shape_index, i)``; their
    operators go through the disk cache like the originals'."""
    from matcher.geometry.deform import regional_scaling
    from matcher.geometry.mesh import mesh_from_arrays

    shapes = []
    for copy in range(int(config["augment_deform"])):
        rng = np.random.default_rng([int(config["seed"]), shape_index, copy, 1])   # (the 1: not a remeshing's stream)
        vertices = regional_scaling(mesh.vertices, rng, mesh.faces)
        shapes.append(shape_from_mesh(mesh_from_arrays(vertices, mesh.faces, name=f"{mesh.name}~deform{copy}"), config))
    return shapes


def shape_from_mesh(mesh, config: dict, *, use_cache: bool = True) -> TrainingShape:
    """Operators (computed or from the disk cache) and network input of a :class:`matcher.geometry.mesh.Mesh`."""
    from matcher.geometry.operators import DEFAULT_K, DEFAULT_K_CONN, compute_operators

    k_conn = int(config["k_conn"])
    ops = compute_operators(mesh.vertices, mesh.faces, k=max(DEFAULT_K, int(config["k_diffusion"])),
                            k_conn=max(DEFAULT_K_CONN, k_conn), robust=bool(mesh.non_manifold),
                            use_cache=use_cache)
    return shape_from_operators(mesh, ops, config)


def shape_from_operators(mesh, ops, config: dict) -> TrainingShape:
    """The in-memory training shape of a :class:`matcher.geometry.mesh.Mesh` with its ``SpectralOperators``."""
    k_conn = int(config["k_conn"])
    tensors = OperatorTensors.from_operators(ops, k_diffusion=int(config["k_diffusion"]))
    tensors.conn_evals = tensors.conn_evals[:k_conn]
    tensors.conn_evecs = tensors.conn_evecs[:, :k_conn].contiguous()
    inputs = None if config["input"] == "xyz" else torch.from_numpy(input_features(config, None, ops))
    return TrainingShape(name=mesh.name, tensors=tensors, inputs=inputs,
                         vertices=torch.from_numpy(np.asarray(mesh.vertices, dtype=np.float32)))


def augmented_xyz(vertices: torch.Tensor, config: dict, rng: np.random.Generator) -> torch.Tensor:
    """Vertices ``(n, 3)`` rotated by a random angle about the axis ``augment_up_axis`` and scaled by a
    random factor in ``augment_scale``."""
    angle = rng.uniform(0, 2 * math.pi)
    axis = int(config["augment_up_axis"])
    others = [index for index in range(3) if index != axis]
    rotation = np.eye(3)
    rotation[np.ix_(others, others)] = [[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]]
    low, high = config["augment_scale"]
    scale = rng.uniform(float(low), float(high))
    return vertices @ torch.tensor(scale * rotation.T, dtype=vertices.dtype, device=vertices.device)


# ------------------------------------------------------------------------------------------ training


class Trainer:
    """Holds the model, optimiser, scheduler and the in-memory shapes of one run.

    ``shapes`` is ``{dataset: [TrainingShape]}``; pairs are drawn within one dataset, the dataset with
    probability proportional to its weight in ``config['datasets']``.
    """

    def __init__(self, config: dict, shapes: dict[str, list[TrainingShape]], device: torch.device | str = "cpu"):
        self.config = config
        self.device = torch.device(device)
        self.shapes = {name: [self._to_device(shape) for shape in group] for name, group in shapes.items()}
        if any(len(group) < 2 for group in self.shapes.values()):
            raise ValueError("every training dataset needs at least two shapes")
        self.dataset_names = sorted(self.shapes)
        weights = np.array([float(config["datasets"][name]) for name in self.dataset_names])
        self.dataset_probabilities = weights / weights.sum()
        torch.manual_seed(int(config["seed"]))
        self.model = build_model(config).to(self.device)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=float(config["lr"]))
        self.scheduler = torch.optim.lr_scheduler.StepLR(self.optimizer, step_size=int(config["lr_decay_every"]),
                                                         gamma=float(config["lr_decay"]))
        self.settings = LossSettings.from_config(config)
        self.step = 0

    def _to_device(self, shape: TrainingShape) -> TrainingShape:
        return TrainingShape(name=shape.name, tensors=shape.tensors.to(self.device),
                             inputs=None if shape.inputs is None else shape.inputs.to(self.device),
                             vertices=shape.vertices.to(self.device))

    def _inputs(self, shape: TrainingShape, rng: np.random.Generator) -> torch.Tensor:
        if shape.inputs is not None:
            return shape.inputs
        return augmented_xyz(shape.vertices, self.config, rng)

    def draw_pair(self, rng: np.random.Generator) -> tuple[TrainingShape, TrainingShape]:
        """Two distinct shapes of one dataset."""
        dataset = self.dataset_names[rng.choice(len(self.dataset_names), p=self.dataset_probabilities)]
        first, second = rng.choice(len(self.shapes[dataset]), size=2, replace=False)
        return self.shapes[dataset][first], self.shapes[dataset][second]

    def train_step(self) -> tuple[dict[str, float], tuple[str, str]]:
        """One optimisation step on a random pair; returns the loss values and the pair's names."""
        seed = int(self.config["seed"])
        rng = np.random.default_rng([seed, self.step])
        torch.manual_seed(seed * 1_000_003 + self.step)   # dropout
        generator = torch.Generator(device=self.device).manual_seed(seed * 1_000_003 + self.step)
        source, target = self.draw_pair(rng)
        self.model.train()
        self.optimizer.zero_grad()
        features_source = self.model(source.tensors, self._inputs(source, rng))
        features_target = self.model(target.tensors, self._inputs(target, rng))
        losses = unsupervised_losses(source.tensors, target.tensors, features_source, features_target,
                                     self.settings, generator=generator)
        if not torch.isfinite(losses["total"]):
            raise FloatingPointError(f"non-finite loss at step {self.step} on pair {source.name} / {target.name}")
        losses["total"].backward()
        clip = float(self.config.get("grad_clip", 0.0))
        if clip > 0:  # the map solves can produce rare huge gradients; clipping keeps one bad pair from derailing
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), clip)
        self.optimizer.step()
        self.scheduler.step()
        self.step += 1
        return {name: float(value.detach()) for name, value in losses.items()}, (source.name, target.name)

    def state(self) -> dict:
        return {"step": self.step, "config": self.config, "model": self.model.state_dict(),
                "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict()}

    def load_state(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.step = int(state["step"])


def save_checkpoint(trainer: Trainer, out_dir: Path) -> None:
    """Write ``checkpoint.pt`` atomically."""
    temporary = out_dir / "checkpoint.pt.tmp"
    torch.save(trainer.state(), temporary)
    os.replace(temporary, out_dir / "checkpoint.pt")


def load_checkpoint(out_dir: Path) -> dict:
    path = Path(out_dir) / "checkpoint.pt"
    if not path.is_file():
        raise ValueError(f"{path}: no checkpoint to resume from")
    return torch.load(path, map_location="cpu", weights_only=True)


def _truncate_log(log_path: Path, last_step: int) -> None:
    """Drop log lines written after the checkpoint being resumed (steps > ``last_step``)."""
    if not log_path.is_file():
        return
    kept = [line for line in log_path.read_text().splitlines()
            if line.strip() and json.loads(line)["step"] <= last_step]
    log_path.write_text("".join(line + "\n" for line in kept))


def training_shapes_of(mesh, config: dict, shape_index: int) -> list[TrainingShape]:
    """The training shapes made of one training mesh (the ``shape_index``-th of the run): the mesh itself, then its
    remeshed and its deformed copies (:func:`remeshed_copies`, :func:`deformed_copies`)."""
    return [shape_from_mesh(mesh, config), *remeshed_copies(mesh, config, shape_index),
            *deformed_copies(mesh, config, shape_index)]


def _cache_training_operators(path: Path, config: dict, shape_index: int) -> None:
    """Worker process: compute the operators of one training mesh and its copies into the disk cache."""
    from threadpoolctl import threadpool_limits

    from matcher.geometry.mesh import load_mesh

    torch.set_num_threads(1)
    with threadpool_limits(1):
        training_shapes_of(load_mesh(path), config, shape_index)


def _fill_operator_cache(paths: list[Path], config: dict, workers: int, show_progress: bool) -> None:
    """Compute the operators of the training meshes ``paths`` (and of their remeshed and deformed copies) in
    ``workers`` processes, one thread each, into the disk cache, where the run then reads them. Nothing to do
    when caching is off."""
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from multiprocessing import get_context

    from tqdm import tqdm

    from matcher.io import cache

    if cache.cache_root() is None:
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        jobs = [pool.submit(_cache_training_operators, path, config, index) for index, path in enumerate(paths)]
        for job in tqdm(as_completed(jobs), total=len(jobs), desc=f"operators ({workers} processes)", unit="mesh",
                        disable=not show_progress):
            job.result()


def run_training(config: dict | None, out_dir: Path, data_root: Path, *, resume: bool = False,
                 steps: int | None = None, device: str = "cpu", show_progress: bool = True, workers: int = 1) -> int:
    """Train the run in ``out_dir`` up to ``steps`` (default ``config['steps']``) steps; returns the step
    reached. ``resume`` continues from the run's checkpoint with its stored config (``config`` unused).
    ``workers`` > 1 computes the training meshes' operators in that many processes first (into the disk cache; a
    GPU machine's many cores make this minutes shorter). Operators are computed with BLAS on one thread in the
    workers and here alike, so a run does not depend on the number of workers or cores."""
    from threadpoolctl import threadpool_limits
    from tqdm import tqdm

    from matcher.geometry.mesh import load_mesh

    out_dir = Path(out_dir)
    state = None
    if resume:
        state = load_checkpoint(out_dir)
        config = {**load_config(), **state["config"]}   # keys added after the run was made: their defaults
    elif (out_dir / "checkpoint.pt").exists():
        raise ValueError(f"{out_dir}: run folder already has a checkpoint (use --resume or another --out)")
    if steps is not None:
        if steps < 1:
            raise ValueError("steps must be >= 1")
        config["steps"] = int(steps)
    if state is not None and int(state["step"]) >= int(config["steps"]):
        return int(state["step"])
    files = training_files(data_root, config["datasets"], config["exclude_shapes"])
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.json").write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")
    shapes: dict[str, list[TrainingShape]] = {}
    all_paths = [(name, path) for name, paths in files.items() for path in paths]
    if workers > 1:
        _fill_operator_cache([path for _, path in all_paths], config, workers, show_progress)
    with threadpool_limits(1):   # as in the workers: the same operators whatever the number of processes and cores
        for index, (name, path) in enumerate(tqdm(all_paths, desc="operators", unit="mesh",
                                                  disable=not show_progress)):
            shapes.setdefault(name, []).extend(training_shapes_of(load_mesh(path), config, index))

    trainer = Trainer(config, shapes, device)
    log_path = out_dir / "losses.jsonl"
    if state is not None:
        trainer.load_state(state)
        _truncate_log(log_path, trainer.step)
    elif config["init_weights"]:
        try:
            trainer.model.load_state_dict(load_bundled_model(config["init_weights"]).model.state_dict())
        except RuntimeError as error:
            raise ValueError(f"init_weights {config['init_weights']}: the model does not fit this run's config "
                             f"({str(error).strip().splitlines()[0]})") from None
    total_steps = int(config["steps"])
    window: dict[str, list[float]] = {}
    window_start = time.perf_counter()
    bar = tqdm(total=total_steps, initial=trainer.step, desc="train", unit="step", disable=not show_progress)
    with open(log_path, "a") as log:
        while trainer.step < total_steps:
            losses, pair = trainer.train_step()
            for name, value in losses.items():
                window.setdefault(name, []).append(value)
            bar.update(1)
            bar.set_postfix(loss=f"{losses['total']:.4g}")
            if trainer.step % int(config["log_every"]) == 0 or trainer.step == total_steps:
                elapsed = time.perf_counter() - window_start
                record = {"step": trainer.step, "lr": trainer.optimizer.param_groups[0]["lr"],
                          "s_per_step": elapsed / len(window["total"]), "last_pair": list(pair)}
                record.update({name: float(np.mean(values)) for name, values in window.items()})
                log.write(json.dumps(record) + "\n")
                log.flush()
                window, window_start = {}, time.perf_counter()
            if trainer.step % int(config["checkpoint_every"]) == 0 or trainer.step == total_steps:
                save_checkpoint(trainer, out_dir)
    bar.close()
    return trainer.step


def export_weights(out_dir: Path, weights_path: Path = DEFAULT_WEIGHTS) -> Path:
    """Write the model of the run's checkpoint as bundled weights (``.pt`` + ``.json`` + ``.sha256``)."""
    state = load_checkpoint(out_dir)
    model = build_model(state["config"])
    model.load_state_dict(state["model"])
    config = dict(state["config"])
    config["trained_steps"] = int(state["step"])
    save_weights(model, config, Path(weights_path))
    size = Path(weights_path).stat().st_size
    if size > MAX_EXPORT_BYTES:
        raise ValueError(f"{weights_path}: exported weights are {size / 2**20:.1f} MiB, over the 20 MiB limit")
    return Path(weights_path)
