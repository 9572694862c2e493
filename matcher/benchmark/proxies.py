"""Out-of-class tuning proxies, made from the training splits only: pairs the matcher was not trained for.

The test sets are close to the training data (the same SMAL template family, the same FAUST people). These
proxies stand in for what users bring, without looking at any test set:

- ``FAUST_r_train_stretched`` / ``SMAL_r_train_stretched``: a training shape against another training shape
  deformed strongly and non-isometrically (:func:`stretched`: extremities pushed out, so limbs become 1.5-2x
  longer relative to the torso, then an anisotropic scaling of the principal axes). The deformation keeps the
  vertex ids, so the ground truth is the dataset's own (``.vts``).
- ``FAUST_r_train_apelike``: a training human against another whose arms are lengthened (1.3-1.6x) and legs
  shortened (0.75-0.9x) by :func:`ape_like`: arm to leg length ratios of about 1.0-1.4 instead of a human's ~0.7, the
  range of the great apes, so that the arms become the longer limbs as from a human to a primate; the ground truth is
  the dataset's own.
- ``FAUST_r_train_mirrored``: a training shape against the mirror image of another (:func:`mirrored`). The
  orientation-preserving ground truth is the mirrored one (``A.vts`` against ``B.sym.vts``); a map that follows
  the plain ``.vts`` is a symmetry flip.
- ``human_animal``: FAUST_r training humans against SMAL_r training animals, both directions, scored on the
  semantic landmarks of ``resources/annotations/semantic_landmarks.json`` (head, hands / front paws, feet / hind
  paws); a map that swaps left and right is a flip.
- ``FAUST_r_train_partial``: a training shape against another with 30 % of its surface cut away on one side
  (:func:`cut_away`), scored on the template points that survive; for the calibration of the confidence flag.
- ``FAUST_r_train_plain`` / ``SMAL_r_train_plain``: plain pairs of training shapes (the maps the matcher gets
  right, the other half of the confidence calibration).
- ``SMAL_r_train_hippos_left_out``: one of SMAL_r's training hippos against another training animal, both
  directions. The leave-one-class-out proxy: scored with weights trained without the hippos (training config
  ``exclude_shapes: ["hippo"]``) it measures a class the network has never seen; with the shipped weights, the
  same pairs seen in training.

Errors follow the protocol of the benchmark data (geodesic distance on the target / sqrt(target area)), on at
most ``MAX_POINTS`` ground-truth points per pair (a fixed subsample, for speed). Meshes and maps made here derive
from the benchmark data: they are built in memory and never written into the repository.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from matcher.geometry.geodesics import geodesic_distances, surface_area
from matcher.geometry.mesh import Mesh, load_mesh, mesh_from_arrays
from matcher.geometry.operators import vertex_adjacency
from matcher.io.correspondence_io import read_vts

ANNOTATIONS = Path(__file__).resolve().parents[2] / "resources" / "annotations" / "semantic_landmarks.json"
SHARED_LANDMARKS = ("head", "right_front", "left_front", "right_hind", "left_hind")
MIRROR_NAMES = {"right_front": "left_front", "left_front": "right_front", "right_hind": "left_hind",
                "left_hind": "right_hind", "head": "head", "tail": "tail"}
MAX_POINTS = 400
SEED = 20261222
PROXY_SETS = ("FAUST_r_train_stretched", "SMAL_r_train_stretched", "FAUST_r_train_mirrored", "human_animal",
              "FAUST_r_train_partial", "FAUST_r_train_plain", "SMAL_r_train_plain", "SMAL_r_train_hippos_left_out",
              "FAUST_r_train_apelike")
ARMS, LEGS = ("right_front", "left_front"), ("right_hind", "left_hind")
ARM_SCALES, LEG_SCALES = (1.3, 1.6), (0.75, 0.9)
# a limb's root (shoulder / hip) lies this fraction of the geodesic distance from its extremity to the head away
LIMB_FRACTIONS = {"right_front": 0.55, "left_front": 0.55, "right_hind": 0.6, "left_hind": 0.6}
LEFT_OUT_FAMILY = "hippo"
FAUST_TRAIN = tuple(f"tr_reg_{index:03d}" for index in range(80))


@dataclass
class ProxyPair:
    """One proxy pair. ``points_source`` (P,) and ``points_target`` (P,) are corresponding vertex ids in the
    user numbering of ``source`` and ``target`` (the ground truth); ``points_target_mirrored`` (P,) the target
    vertices of the mirrored (orientation-reversing) ground truth, or None where it is unknown."""

    set_name: str
    source_name: str
    target_name: str
    source: Mesh
    target: Mesh
    points_source: np.ndarray
    points_target: np.ndarray
    points_target_mirrored: np.ndarray | None

    @property
    def name(self) -> str:
        return f"{self.source_name}->{self.target_name}"


def stretched(vertices: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A strong non-isometric deformation of ``vertices`` (n, 3), same vertex order: every point moves away from
    the centroid by a factor ``1 + a (r / R)^2`` (r its distance to the centroid, R the largest; a in [0.5, 1.0]),
    so extremities go 1.5-2x as far out as before while the core barely moves (limbs stretched, torso kept), then
    the principal axes are scaled by factors in [0.75, 1.35]."""
    centred = vertices - vertices.mean(axis=0)
    radius = np.linalg.norm(centred, axis=1)
    amount = rng.uniform(0.5, 1.0)
    moved = centred * (1.0 + amount * (radius / radius.max()) ** 2)[:, None]
    axes = np.linalg.svd(moved - moved.mean(axis=0), full_matrices=False)[2]  # (3, 3) rows: principal axes
    scales = rng.uniform(0.75, 1.35, size=3)
    return (moved @ axes.T) * scales @ axes


def ape_like(vertices: np.ndarray, faces: np.ndarray, extremities: dict[str, int], rng: np.random.Generator):
    """A human's ``vertices`` (n, 3) with its arms lengthened and its legs shortened, same vertex order.
    ``extremities``: the vertex ids of 'head' and of the four limb ends (:data:`ARMS`, :data:`LEGS`). Along each
    limb, a vertex at geodesic distance g from the limb's end is moved away from (or towards) the limb's root r
    (the mean of the vertices at distance ~L, L = LIMB_FRACTIONS x the end's geodesic distance to the head) by
    the factor ``1 + (s - 1) smoothstep(1 - g / L)``: the whole limb scaled by s (in ARM_SCALES / LEG_SCALES,
    one draw per limb pair so left and right stay alike), blended to 1 at the root. Returns (n, 3) float64."""
    vertices = np.asarray(vertices, dtype=np.float64)
    ends = [*ARMS, *LEGS]
    distances = geodesic_distances(vertices, faces, np.array([extremities[name] for name in ends]))  # (4, n)
    to_head = distances[:, extremities["head"]]
    arm_scale, leg_scale = rng.uniform(*ARM_SCALES), rng.uniform(*LEG_SCALES)
    moved = vertices.copy()
    for row, name in enumerate(ends):
        length = LIMB_FRACTIONS[name] * to_head[row]
        along = distances[row] / length                                   # 0 at the end, 1 at the root
        ring = np.abs(along - 1.0) < 0.05
        root = vertices[ring].mean(axis=0)
        t = np.clip(1.0 - along, 0.0, 1.0)
        blend = t * t * (3.0 - 2.0 * t)
        scale = arm_scale if name in ARMS else leg_scale
        factor = 1.0 + (scale - 1.0) * blend
        limb = along < 1.0
        moved[limb] = root + (vertices[limb] - root) * factor[limb, None]
    return moved


def mirrored(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mirror image (x -> -x) of a mesh, with the faces' winding reversed so that normals still point out."""
    return vertices * np.array([-1.0, 1.0, 1.0]), np.ascontiguousarray(faces[:, ::-1])


def cut_away(vertices: np.ndarray, faces: np.ndarray, fraction: float, direction: np.ndarray):
    """The mesh without the ``fraction`` of its vertices that lie furthest along ``direction`` (3,), reduced to its
    largest connected piece. Returns (vertices (n', 3), faces (m', 3), kept (n',): old id of each new vertex)."""
    heights = vertices @ (np.asarray(direction, float) / np.linalg.norm(direction))
    keep = heights <= np.quantile(heights, 1.0 - fraction)
    faces = faces[keep[faces].all(axis=1)]
    n = len(vertices)
    _, labels = connected_components(vertex_adjacency(faces, n), directed=False)
    used = np.unique(faces)
    largest = np.bincount(labels[used]).argmax()
    kept = used[labels[used] == largest]
    faces = faces[(labels[faces] == largest).all(axis=1)]
    new_id = np.full(n, -1, dtype=np.int64)
    new_id[kept] = np.arange(len(kept))
    return vertices[kept], new_id[faces], kept


def _semantic_points() -> dict[str, dict[str, int]]:
    return {key: value for key, value in json.loads(ANNOTATIONS.read_text()).items() if key != "description"}


def _shape(data: Path, dataset: str, name: str):
    folder = data / dataset
    path = folder / ("shapes_train" if dataset == "SMAL_r" else "") / f"{name}.off"
    mesh = load_mesh(path)
    vts = read_vts(folder / "corres" / f"{name}.vts", n_vertices=mesh.n_input_vertices)
    sym_path = folder / "corres" / f"{name}.sym.vts"
    sym = read_vts(sym_path, n_vertices=mesh.n_input_vertices) if sym_path.exists() else None
    return mesh, vts, sym


def _smal_train(data: Path) -> list[str]:
    return sorted(path.stem for path in (data / "SMAL_r" / "shapes_train").glob("*.off"))


def _subsample(count: int, rng: np.random.Generator) -> np.ndarray:
    return np.sort(rng.choice(count, size=min(count, MAX_POINTS), replace=False))


def proxy_pairs(set_name: str, data: os.PathLike | str, count: int = 20, *, seed: int = SEED):
    """Yield ``count`` :class:`ProxyPair` of the proxy set ``set_name`` (one of PROXY_SETS), built from the
    training shapes under ``data`` (the benchmark data root), in a fixed order (seeded). ``seed``: SEED gives the
    pairs the confidence limits were fitted on; another seed draws other pairs (and other deformations, cuts and
    subsamples) for a held-out check."""
    data = Path(data)
    if set_name not in PROXY_SETS:
        raise ValueError(f"unknown proxy set {set_name!r} (known: {', '.join(PROXY_SETS)})")
    rng = np.random.default_rng([seed, PROXY_SETS.index(set_name)])
    if set_name == "human_animal":
        yield from _human_animal_pairs(data, count, rng)
        return
    dataset = "SMAL_r" if set_name.startswith("SMAL_r") else "FAUST_r"
    names = _smal_train(data) if dataset == "SMAL_r" else list(FAUST_TRAIN)
    for index in range(count):
        if set_name.endswith("left_out"):
            family = [name for name in names if LEFT_OUT_FAMILY in name.lower()]
            others = [name for name in names if LEFT_OUT_FAMILY not in name.lower()]
            chosen = (str(rng.choice(family)), str(rng.choice(others)))
            source_name, target_name = chosen if index % 2 == 0 else chosen[::-1]
        else:
            source_name, target_name = (str(name) for name in rng.choice(names, size=2, replace=False))
        source, vts_s, _ = _shape(data, dataset, source_name)
        target, vts_t, sym_t = _shape(data, dataset, target_name)
        points = _subsample(len(vts_s), rng)
        vertices, faces = target.input_vertices, target.input_faces
        truth, mirror_truth = vts_t[points], None if sym_t is None else sym_t[points]
        label = target_name
        if set_name.endswith("stretched"):
            vertices = stretched(vertices, rng)
            label = f"{target_name}~stretched"
        elif set_name.endswith("apelike"):
            template_ids = _semantic_points()["FAUST_r"]
            ends = {name: int(vts_t[template_ids[name]]) for name in ("head", *ARMS, *LEGS)}
            vertices = ape_like(vertices, faces, ends, rng)
            label = f"{target_name}~apelike"
        elif set_name.endswith("mirrored"):
            vertices, faces = mirrored(vertices, faces)
            truth, mirror_truth = mirror_truth, truth
            label = f"{target_name}~mirrored"
        elif set_name.endswith("partial"):
            direction = rng.normal(size=3)
            vertices, faces, kept = cut_away(vertices, faces, 0.3, direction)
            new_id = np.full(target.n_input_vertices, -1, dtype=np.int64)
            new_id[kept] = np.arange(len(kept))
            alive = new_id[truth] >= 0
            points, truth = points[alive], new_id[truth[alive]]
            mirror_truth = None
            label = f"{target_name}~partial"
        target_mesh = mesh_from_arrays(vertices, faces, name=label)
        yield ProxyPair(set_name, source_name, label, source, target_mesh, vts_s[points], truth, mirror_truth)


def _human_animal_pairs(data: Path, count: int, rng: np.random.Generator):
    semantic = _semantic_points()
    humans, animals = list(FAUST_TRAIN), _smal_train(data)
    names = list(SHARED_LANDMARKS)
    mirror_names = [MIRROR_NAMES[name] for name in names]
    for index in range(count):
        human, animal = str(rng.choice(humans)), str(rng.choice(animals))
        shapes = {"FAUST_r": (human, *_shape(data, "FAUST_r", human)), "SMAL_r": (animal, *_shape(data, "SMAL_r", animal))}
        source_set, target_set = ("FAUST_r", "SMAL_r") if index % 2 == 0 else ("SMAL_r", "FAUST_r")
        source_name, source, vts_s, _ = shapes[source_set]
        target_name, target, vts_t, _ = shapes[target_set]
        points_s = vts_s[[semantic[source_set][name] for name in names]]
        points_t = vts_t[[semantic[target_set][name] for name in names]]
        mirrored_t = vts_t[[semantic[target_set][name] for name in mirror_names]]
        yield ProxyPair("human_animal", source_name, target_name, source, target, points_s, points_t, mirrored_t)


def target_symmetry(pair: ProxyPair, data: os.PathLike | str) -> np.ndarray | None:
    """The left-right symmetry of a plain FAUST_r pair's target as a vertex map (n_T_input,) (vertex -> its mirror
    partner, user ids), from the dataset's ``.vts`` / ``.sym.vts`` (template points) and, for the vertices the
    template does not name, their nearest template vertex; None when the target has no symmetric ground truth."""
    if pair.set_name != "FAUST_r_train_plain":
        return None
    _, vts, sym = _shape(Path(data), "FAUST_r", pair.target_name)
    if sym is None:
        return None
    vertices = pair.target.input_vertices
    partner = np.full(len(vertices), -1, dtype=np.int64)
    partner[vts] = sym
    named = np.flatnonzero(partner >= 0)
    _, nearest = cKDTree(vertices[named]).query(vertices[partner < 0])
    partner[partner < 0] = partner[named[nearest]]
    return partner


def pair_errors(map_ST: np.ndarray, pair: ProxyPair) -> tuple[float, float | None]:
    """(error, mirrored error) of a source -> target map (n_S_input,) of user ids on ``pair``: the mean over its
    ground-truth points of the geodesic distance on the target between the mapped and the true point, divided by
    sqrt(target area); the mirrored error uses ``points_target_mirrored`` (None where the pair has none)."""
    target = pair.target
    mapped = np.asarray(map_ST)[pair.points_source]
    distances = geodesic_distances(target.input_vertices, target.input_faces, mapped)  # (P, n_T)
    scale = np.sqrt(surface_area(target.input_vertices, target.input_faces))
    rows = np.arange(len(mapped))
    error = float(distances[rows, pair.points_target].mean() / scale)
    if pair.points_target_mirrored is None:
        return error, None
    return error, float(distances[rows, pair.points_target_mirrored].mean() / scale)


def scored_maps(set_name: str, data: os.PathLike | str, count: int = 10, *, seed: int = SEED, **match_options):
    """Match every pair of ``proxy_pairs(set_name, data, count, seed=seed)`` with ``matcher.match(source, target,
    **match_options)`` and yield one dict per pair: set, pair, error and mirrored error (x100; mirrored None where
    unknown), flipped (None where unknown), inconsistency, orientation, coverage, reliable, kept (the kept
    candidate), seconds."""
    import time
    import warnings

    from matcher import match

    for pair in proxy_pairs(set_name, data, count, seed=seed):
        started = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = match(pair.source, pair.target, **match_options)
        seconds = time.perf_counter() - started
        error, mirrored_error = pair_errors(result.source_to_target, pair)
        yield dict(set=set_name, pair=pair.name, error=100 * error,
                   mirrored_error=None if mirrored_error is None else 100 * mirrored_error,
                   flipped=None if mirrored_error is None else mirrored_error < error,
                   inconsistency=result.inconsistency, orientation=result.orientation,
                   coverage=result.confidence.coverage, reliable=result.confidence.reliable,
                   kept=result.trace.kept, seconds=seconds)
