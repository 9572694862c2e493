"""Benchmark protocol of the shape-matching literature (run by the ``evaluate`` command of :mod:`matcher.cli`).

For a pair (A, B) the matcher's map A->B (``Correspondence.source_to_target``, user vertex numbering)
is scored against the dataset's ground truth: template point k pairs vertex ``A.vts[k]`` of A with
vertex ``B.vts[k]`` of B, and its error is the geodesic distance on B between ``map[A.vts[k]]`` and
``B.vts[k]``, divided by sqrt(total surface area of B); a pair's error is the mean over k, a
dataset's error the mean over pairs (reported x100). Geodesics are heat-method distances on the
mesh as stored in the file (see `matcher.geometry.geodesics`). A pair is *flipped* when its error against the
symmetric ground truth (``A.sym.vts``, where the dataset has it) is below the direct one.

With ``landmarks=N`` every pair is matched with N ground-truth landmark pairs (``match(..., landmarks=...)``),
placed in one of two ways (``placement``):
- ``farthest`` (the default): :func:`matcher.spectral.landmarks.farthest_point_landmarks` of the pair's ground
  truth, spread over the source by farthest-point sampling from seed 0, so the same pair always gets the same
  landmarks;
- ``suggested``: one at a time, as a user following the viewer's "Suggest Next Landmark" would: match, take the
  source vertex with ground truth where the map is least trustworthy
  (:func:`matcher.spectral.landmarks.suggest_landmark`), add it with its ground-truth partner, match again, until
  there are N.
The error after fewer landmarks (``steps``) is recorded as well (``landmark_steps.csv``, ``by_landmark_count`` of
the summary): with ``suggested`` after every one (the matches are made anyway), with ``farthest`` at the counts
asked for, the first k farthest-point landmarks (which are the k farthest-point landmarks) matched again.
"""

from __future__ import annotations

import csv
import json
import os
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from matcher.benchmark.datasets import DATASETS, Dataset, get_dataset  # noqa: F401 (DATASETS re-exported)
from matcher.geometry.geodesics import GEODESIC_METHOD, SourceDistances, ground_truth_distances, surface_area
from matcher.geometry.mesh import Mesh, load_mesh
from matcher.io.correspondence_io import read_vts
from matcher.pipeline import match
from matcher.pipeline.trace import FAST_FALLBACK, ORIENTATION, WKS_CHECK
from matcher.spectral.landmarks import farthest_point_landmarks, suggest_landmark

LANDMARK_SEED = 0
"""Seed of the first ground-truth landmark of every pair (``evaluate(..., landmarks=N)``)."""

LANDMARK_PLACEMENTS = ("farthest", "suggested")
"""How ``evaluate(..., landmarks=N, placement=...)`` places the ground-truth landmarks (see the module docstring)."""

PCK_THRESHOLDS = np.linspace(0.0, 0.25, 101)
"""Error thresholds (fractions of sqrt(area of B)) of the PCK curve."""


def pair_error(
    map_AB: np.ndarray,
    A_vts: np.ndarray,
    B_vts: np.ndarray,
    geodesics_B: SourceDistances,
    area_B: float,
) -> tuple[float, np.ndarray]:
    """Protocol error of a point map A->B.

    map_AB (n_A,) int: vertex of B matched to each vertex of A (user numbering of both meshes).
    A_vts, B_vts (k,) int, 0-based: template point k is vertex ``A_vts[k]`` of A and ``B_vts[k]`` of B
    (pass A's ``.sym.vts`` as `A_vts` for the error against the symmetric ground truth).
    geodesics_B: distances on B from (at least) every vertex of `B_vts`, in file units.
    area_B: total surface area of B in the same units.
    Returns (mean error, per-point errors (k,) float64), both divided by sqrt(area_B).
    """
    map_AB = np.asarray(map_AB)
    A_vts = np.asarray(A_vts, dtype=np.int64)
    B_vts = np.asarray(B_vts, dtype=np.int64)
    if map_AB.ndim != 1 or not np.issubdtype(map_AB.dtype, np.integer):
        raise ValueError(f"pair_error: the map must be a 1-D integer array, got {map_AB.dtype} {map_AB.shape}")
    if A_vts.ndim != 1 or A_vts.shape != B_vts.shape or len(A_vts) == 0:
        raise ValueError(
            f"pair_error: ground truth of A and B must list the same template points, got {A_vts.shape} and "
            f"{B_vts.shape}"
        )
    if A_vts.min() < 0 or A_vts.max() >= len(map_AB):
        raise ValueError(
            f"pair_error: ground-truth vertex {A_vts.max()} of A is outside the map ({len(map_AB)} vertices)"
        )
    if not area_B > 0:
        raise ValueError(f"pair_error: the area of B must be positive, got {area_B}")
    per_point = geodesics_B.between(B_vts, map_AB[A_vts]) / np.sqrt(area_B)
    return float(per_point.mean()), per_point


def vertex_map_floor(A_vts: np.ndarray, B_vts: np.ndarray, geodesics_B: SourceDistances, area_B: float) -> float:
    """The protocol error of the best possible vertex-to-vertex map A->B: the lowest mean error any map can reach.

    Template points that share a vertex of A (``A_vts`` (k,), 0-based) must all go to the one vertex of B the map
    gives that vertex, so they cannot all reach their own targets ``B_vts`` (k,). The best choice for a vertex of A
    is the vertex of B with the smallest summed geodesic distance (``geodesics_B``: from every vertex of
    ``B_vts`` to all of B) to the targets of its template points. Divided by sqrt(area_B) like :func:`pair_error`.
    On FAUST_a (6890 template points on ~5.8k vertices) this is ~0.57 x100, on FAUST_r ~0.36 (README Accuracy).
    """
    A_vts = np.asarray(A_vts, dtype=np.int64)
    B_vts = np.asarray(B_vts, dtype=np.int64)
    if A_vts.ndim != 1 or A_vts.shape != B_vts.shape or len(A_vts) == 0:
        raise ValueError(f"vertex_map_floor: ground truth of A and B must list the same template points, got "
                         f"{A_vts.shape} and {B_vts.shape}")
    rows = geodesics_B.rows_of(B_vts)
    order = np.argsort(A_vts, kind="stable")
    boundaries = np.flatnonzero(np.diff(A_vts[order])) + 1
    total = 0.0
    for group in np.split(order, boundaries):   # the template points on one vertex of A
        if len(group) == 1:
            continue                            # a lone point can be sent exactly to its target
        total += float(np.asarray(geodesics_B.distances[rows[group]], dtype=np.float64).sum(axis=0).min())
    return total / len(A_vts) / np.sqrt(area_B)


def _reliable(correspondence) -> bool | None:
    """The confidence verdict of a result (``Correspondence.confidence.reliable``); None for results without one."""
    verdict = getattr(correspondence, "confidence", None)
    return None if verdict is None else bool(verdict.reliable)


def _verdict_measure(correspondence, name: str) -> float:
    """One criterion of a result's confidence verdict (``Correspondence.confidence.<name>``, e.g. coverage or tear);
    NaN for results without a verdict."""
    verdict = getattr(correspondence, "confidence", None)
    return float("nan") if verdict is None else float(getattr(verdict, name))


@dataclass(frozen=True)
class PairResult:
    """Scores of one pair; errors are protocol values (not x100)."""

    source: str
    target: str
    error: float
    symmetric_error: float | None
    flipped: bool | None
    seconds: float
    features: str = ""
    inconsistency: float = float("nan")
    orientation: float = float("nan")
    fused: bool = False
    floor: float = float("nan")   # vertex_map_floor of the pair: the lowest error a vertex map can have
    fell_back: bool = False   # the fast preset's map was made again with the default settings
    landmarks: int = 0   # ground-truth landmark pairs the pair was matched with
    reliable: bool | None = None   # the confidence verdict of the map (Correspondence.confidence), None if none
    coverage: float = float("nan")   # the verdict's coverage (smaller direction), NaN without a verdict
    tear: float = float("nan")   # the verdict's tear length (larger direction), NaN without a verdict


@dataclass(frozen=True)
class LandmarkStep:
    """The score of one pair after its first ``landmarks`` ground-truth landmarks (errors are protocol values, not
    x100); ``source_vertex`` / ``target_vertex``: the landmark added last (user ids; -1 for none), ``placed``: how it
    was chosen ('farthest', 'suggested', or 'fallback' when no vertex with ground truth was left to suggest and the
    farthest from those placed was taken)."""

    source: str
    target: str
    landmarks: int
    error: float
    symmetric_error: float | None
    flipped: bool | None
    source_vertex: int = -1
    target_vertex: int = -1
    placed: str = ""


@dataclass
class EvaluationResult:
    """Outcome of `evaluate`: per-pair scores and the pooled PCK curve (fraction of all template points
    of all pairs whose error is at most each threshold of `pck_thresholds`)."""

    dataset: str
    pairs: list[PairResult]
    pck_thresholds: np.ndarray
    pck: np.ndarray
    match_options: dict = field(default_factory=dict)
    features_used: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    geodesic_method: str = GEODESIC_METHOD
    landmarks: int = 0
    placement: str = "farthest"
    steps: list[LandmarkStep] = field(default_factory=list)

    @property
    def mean_error(self) -> float:
        return float(np.mean([pair.error for pair in self.pairs]))

    @property
    def median_error(self) -> float:
        return float(np.median([pair.error for pair in self.pairs]))

    @property
    def mean_floor(self) -> float:
        """Mean over pairs of :func:`vertex_map_floor`: the mean error of the best possible vertex maps."""
        return float(np.mean([pair.floor for pair in self.pairs]))

    @property
    def flipped_pairs(self) -> int | None:
        """Number of flipped pairs, None when the dataset has no symmetric ground truth."""
        if any(pair.flipped is None for pair in self.pairs):
            return None
        return sum(bool(pair.flipped) for pair in self.pairs)

    @property
    def pairs_by_features(self) -> dict[str, int]:
        """How many pairs' maps came from each feature source ('learned' / 'descriptors': the WKS check)."""
        return dict(Counter(pair.features for pair in self.pairs))

    @property
    def seconds_per_pair(self) -> float:
        return float(np.mean([pair.seconds for pair in self.pairs]))

    @property
    def pck_auc(self) -> float:
        """Area under the PCK curve divided by the threshold range, in [0, 1]."""
        span = self.pck_thresholds[-1] - self.pck_thresholds[0]
        return float(np.trapezoid(self.pck, self.pck_thresholds) / span)

    def by_landmark_count(self) -> list[dict]:
        """Per landmark count of ``steps`` (ascending): ``{"landmarks", "pairs", "mean_error_x100",
        "flipped_pairs"}`` (flipped_pairs None without a symmetric ground truth)."""
        rows = []
        for count in sorted({step.landmarks for step in self.steps}):
            steps = [step for step in self.steps if step.landmarks == count]
            flipped = None if any(step.flipped is None for step in steps) else sum(bool(step.flipped) for step in steps)
            rows.append({"landmarks": count, "pairs": len(steps),
                         "mean_error_x100": 100 * float(np.mean([step.error for step in steps])),
                         "flipped_pairs": flipped})
        return rows

    def summary_text(self) -> str:
        flipped = "n/a (no symmetric ground truth)" if self.flipped_pairs is None else f"{self.flipped_pairs}"
        tuning = " (training shapes: a tuning set, not a benchmark result)" if get_dataset(self.dataset).tuning else ""
        landmarks = (f" | {self.landmarks} ground-truth landmark pairs per pair ({self.placement})"
                     if self.landmarks else "")
        by_count = "".join(
            f" | with {row['landmarks']}: x100 {row['mean_error_x100']:.2f}"
            + ("" if row["flipped_pairs"] is None else f", {row['flipped_pairs']} flipped")
            for row in self.by_landmark_count() if row["landmarks"] != self.landmarks)
        return (
            f"{self.dataset}{tuning}: {len(self.pairs)} pairs{landmarks} | mean error x100 {100 * self.mean_error:.2f} | "
            f"median x100 {100 * self.median_error:.2f} | vertex-map floor x100 {100 * self.mean_floor:.2f} | "
            f"flipped pairs {flipped} | "
            f"{self.seconds_per_pair:.2f} s per pair (matching only) | maps from "
            + ", ".join(f"{name} features {count}" for name, count in self.pairs_by_features.items())
            + by_count
        )

    def summary_dict(self) -> dict:
        return {
            "dataset": self.dataset,
            "pairs": len(self.pairs),
            "landmarks": self.landmarks,
            "landmark_placement": self.placement if self.landmarks else None,
            "by_landmark_count": self.by_landmark_count(),
            "mean_error_x100": 100 * self.mean_error,
            "median_error_x100": 100 * self.median_error,
            "vertex_map_floor_x100": 100 * self.mean_floor,
            "flipped_pairs": self.flipped_pairs,
            "fell_back_pairs": sum(pair.fell_back for pair in self.pairs),
            "unreliable_pairs": sum(pair.reliable is False for pair in self.pairs),
            "unreliable_pairs_with_error_above_10": sum(pair.reliable is False and pair.error > 0.1 for pair in self.pairs),
            "pairs_with_error_above_10": sum(pair.error > 0.1 for pair in self.pairs),
            "seconds_per_pair": self.seconds_per_pair,
            "geodesics": self.geodesic_method,
            "normalisation": "geodesic distance / sqrt(total surface area of the target mesh)",
            "match_options": self.match_options,
            "features_used": self.features_used,
            "pairs_by_features": self.pairs_by_features,
            "warnings": self.warnings,
            "pck_auc": self.pck_auc,
            "pck": {"thresholds": self.pck_thresholds.tolist(), "fraction": self.pck.tolist()},
        }

    def write(self, out_dir: os.PathLike | str) -> None:
        """Write ``per_pair.csv``, ``summary.json`` and ``pck.png`` into `out_dir` (created if needed)."""
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        with open(out_dir / "per_pair.csv", "w", newline="") as stream:
            writer = csv.writer(stream)
            writer.writerow(
                ["source", "target", "error_x100", "sym_error_x100", "flipped", "seconds", "features", "inconsistency",
                 "orientation", "fused", "floor_x100", "fell_back", "landmarks", "reliable", "coverage", "tear"]
            )
            for pair in self.pairs:
                writer.writerow(
                    [
                        pair.source,
                        pair.target,
                        f"{100 * pair.error:.4f}",
                        "" if pair.symmetric_error is None else f"{100 * pair.symmetric_error:.4f}",
                        "" if pair.flipped is None else int(pair.flipped),
                        f"{pair.seconds:.3f}",
                        pair.features,
                        f"{pair.inconsistency:.4f}",
                        f"{pair.orientation:.4f}",
                        int(pair.fused),
                        f"{100 * pair.floor:.4f}",
                        int(pair.fell_back),
                        pair.landmarks,
                        "" if pair.reliable is None else int(pair.reliable),
                        "" if np.isnan(pair.coverage) else f"{pair.coverage:.4f}",
                        "" if np.isnan(pair.tear) else f"{pair.tear:.4f}",
                    ]
                )
        if self.steps:
            with open(out_dir / "landmark_steps.csv", "w", newline="") as stream:
                writer = csv.writer(stream)
                writer.writerow(["source", "target", "landmarks", "error_x100", "sym_error_x100", "flipped",
                                 "source_vertex", "target_vertex", "placed"])
                for step in self.steps:
                    writer.writerow([step.source, step.target, step.landmarks, f"{100 * step.error:.4f}",
                                     "" if step.symmetric_error is None else f"{100 * step.symmetric_error:.4f}",
                                     "" if step.flipped is None else int(step.flipped), step.source_vertex,
                                     step.target_vertex, step.placed])
        (out_dir / "summary.json").write_text(json.dumps(self.summary_dict(), indent=2) + "\n")
        self._plot_pck(out_dir / "pck.png")

    def _plot_pck(self, path: Path) -> None:
        figure = Figure(figsize=(5, 4), dpi=120)
        FigureCanvasAgg(figure)
        axes = figure.add_subplot()
        axes.plot(self.pck_thresholds, self.pck, linewidth=2)
        axes.set_xlim(self.pck_thresholds[0], self.pck_thresholds[-1])
        axes.set_ylim(0, 1)
        axes.set_xlabel("geodesic error / sqrt(area)")
        axes.set_ylabel("fraction of correspondences")
        axes.set_title(
            f"{self.dataset}: {len(self.pairs)} pairs, mean error x100 {100 * self.mean_error:.2f}", fontsize=10
        )
        axes.grid(alpha=0.3)
        figure.tight_layout()
        figure.savefig(path)


@dataclass
class _Shape:
    """A benchmark shape: its mesh, ground truth (0-based, user numbering) and, once it has been a
    target, its geodesic rows at the ground-truth vertices and its area (file units)."""

    mesh: Mesh
    vts: np.ndarray
    sym_vts: np.ndarray | None
    geodesics: SourceDistances | None = None
    area: float = 0.0


def evenly_spaced_subset(items: list, count: int) -> list:
    """``count`` items spread evenly over ``items`` (all of them when count >= len(items)), order kept."""
    if count >= len(items):
        return list(items)
    return [items[int(i)] for i in np.floor(np.arange(count) * len(items) / count)]


def evaluate(
    dataset: str,
    data_root: os.PathLike | str,
    *,
    pairs: int | None = None,
    out_dir: os.PathLike | str | None = None,
    match_options: dict | None = None,
    progress: bool = True,
    landmarks: int = 0,
    placement: str = "farthest",
    steps=(),
    only=None,
) -> EvaluationResult:
    """Run `matcher.pipeline.match` on the protocol pairs of `dataset` and score every map A->B.

    pairs: evaluate only `pairs` protocol pairs, spread evenly over the protocol's list (a deterministic,
    representative subset: the list is ordered by source shape). match_options: keyword
    options of `match` (features, recovery, refine, adapt_steps, ...). Each mesh is loaded once and
    reused for all its pairs. progress: print a line per pair to stderr and the summary to stdout.
    out_dir: where to write ``per_pair.csv``, ``summary.json`` and ``pck.png`` (nothing written if None).
    landmarks: match each pair with this many ground-truth landmark pairs (0: none), placed by ``placement``
    (one of LANDMARK_PLACEMENTS: 'farthest', :func:`pair_landmarks`; 'suggested', :func:`suggested_landmarks`).
    steps: smaller landmark counts (0 <= k < landmarks) to score as well (``EvaluationResult.steps``); with
    'suggested' every count 0..landmarks is scored anyway. only: (source, target) names; evaluate only these
    protocol pairs, in the protocol's order (a name pair that is not a protocol pair raises ValueError).
    """
    if isinstance(landmarks, bool) or not isinstance(landmarks, (int, np.integer)) or landmarks < 0:
        raise ValueError(f"the number of landmarks must be an integer >= 0, got {landmarks!r}")
    if placement not in LANDMARK_PLACEMENTS:
        raise ValueError(f"the landmark placement must be one of {', '.join(LANDMARK_PLACEMENTS)}, not {placement!r}")
    steps = sorted({int(count) for count in steps})
    if any(count < 0 or count >= landmarks for count in steps):
        raise ValueError(f"landmark steps must lie in [0, {landmarks}) (below the number of landmarks), got {steps}")
    spec = get_dataset(dataset)
    pair_names = spec.test_pairs(data_root)
    if pairs is not None:
        if pairs < 1:
            raise ValueError(f"the number of pairs must be at least 1, got {pairs}")
        pair_names = evenly_spaced_subset(pair_names, pairs)
    if only is not None:
        wanted = {(str(source), str(target)) for source, target in only}
        unknown = sorted(wanted - set(pair_names))
        if unknown:
            raise ValueError(f"{len(unknown)} of the pairs asked for are not {dataset} protocol pairs (first: "
                             f"{unknown[0][0]} -> {unknown[0][1]})")
        pair_names = [names for names in pair_names if names in wanted]
    match_options = dict(match_options or {})
    shapes: dict[str, _Shape] = {}
    results: list[PairResult] = []
    scored_steps: list[LandmarkStep] = []
    features_used: list[str] = []
    match_warnings: list[str] = []
    points_within = np.zeros(len(PCK_THRESHOLDS), dtype=np.int64)
    n_points = 0
    for index, (source_name, target_name) in enumerate(pair_names, start=1):
        source = _shape(spec, data_root, source_name, shapes)
        target = _shape(spec, data_root, target_name, shapes)
        _prepare_target(target, target_name, progress)
        if len(source.vts) != len(target.vts):
            raise ValueError(
                f"{source_name} -> {target_name}: ground truth lists {len(source.vts)} and {len(target.vts)} "
                "template points"
            )
        step = partial(_record_step, scored_steps, source_name, target_name, source, target)
        if landmarks and placement == "suggested":
            _, correspondence, seconds = suggested_landmarks(source.mesh, target.mesh, source.vts, target.vts,
                                                             landmarks, match_options, on_step=step)
        else:
            pair_options = dict(match_options)
            if landmarks:
                chosen = pair_landmarks(source.mesh, source.vts, target.vts, landmarks)
                pair_options["landmarks"] = chosen
                for count in steps:
                    step(count, match(source.mesh, target.mesh, **match_options,
                                      **({"landmarks": chosen[:count]} if count else {})),
                         chosen[count - 1] if count else None, "farthest" if count else "")
            started = time.perf_counter()
            correspondence = match(source.mesh, target.mesh, **pair_options)
            seconds = time.perf_counter() - started
            if landmarks and steps:
                step(landmarks, correspondence, chosen[-1], "farthest")
        _append_new(features_used, [correspondence.feature_source])
        # which map the WKS check kept, the fast preset's fallback and the orientation agreement are in the per-pair
        # results (the trace's decisions); other notes are listed once each
        trace = correspondence.trace
        per_pair = {decision.note for decision in trace.decisions if decision.step in (WKS_CHECK, FAST_FALLBACK, ORIENTATION)}
        _append_new(match_warnings, [note for note in correspondence.warnings if note not in per_pair])
        error, symmetric_error, flipped, per_point = _score(correspondence, source, target)
        points_within += np.searchsorted(np.sort(per_point), PCK_THRESHOLDS, side="right")
        n_points += len(per_point)
        results.append(
            PairResult(source_name, target_name, error, symmetric_error, flipped, seconds,
                       correspondence.feature_source, correspondence.inconsistency, correspondence.orientation,
                       trace.fused, vertex_map_floor(source.vts, target.vts, target.geodesics, target.area),
                       trace.fell_back, int(landmarks),
                       _reliable(correspondence), _verdict_measure(correspondence, "coverage"),
                       _verdict_measure(correspondence, "tear"))
        )
        if progress:
            symmetric = ""
            if symmetric_error is not None:
                symmetric = f" (symmetric {100 * symmetric_error:.2f}{', FLIPPED' if flipped else ''})"
            by_count = "".join(f", with {item.landmarks} landmarks {100 * item.error:.2f}" for item in scored_steps
                               if (item.source, item.target) == (source_name, target_name)
                               and item.landmarks != landmarks)
            print(
                f"[{index}/{len(pair_names)}] {source_name} -> {target_name}: error x100 {100 * error:.2f}"
                f"{symmetric}, {seconds:.1f} s{by_count}",
                file=sys.stderr,
                flush=True,
            )
    result = EvaluationResult(
        dataset=spec.name,
        pairs=results,
        pck_thresholds=PCK_THRESHOLDS.copy(),
        pck=points_within / n_points,
        match_options=match_options,
        features_used=features_used,
        warnings=match_warnings,
        landmarks=int(landmarks),
        placement=placement,
        steps=scored_steps,
    )
    if out_dir is not None:
        result.write(out_dir)
    if progress:
        for warning in match_warnings:
            print(f"warning: {warning}", file=sys.stderr)
        print(result.summary_text(), flush=True)
        if out_dir is not None:
            print(f"results written to {out_dir}", flush=True)
    return result


def pair_landmarks(source: Mesh, source_vts: np.ndarray, target_vts: np.ndarray, n: int) -> np.ndarray:
    """``n`` ground-truth landmark pairs (n, 2) of a benchmark pair (user ids): the template points' (source
    vertex, target vertex) pairs ``(source_vts[k], target_vts[k])`` thinned by farthest-point sampling on the
    source (:func:`matcher.spectral.landmarks.farthest_point_landmarks`, seed LANDMARK_SEED), deterministic."""
    return farthest_point_landmarks(source.input_vertices, np.stack([source_vts, target_vts], axis=1), n,
                                    seed=LANDMARK_SEED)


def _score(correspondence, source: _Shape, target: _Shape) -> tuple[float, float | None, bool | None, np.ndarray]:
    """(error, symmetric error, flipped, per-point errors (k,)) of a match result of the pair source -> target."""
    error, per_point = pair_error(correspondence.source_to_target, source.vts, target.vts, target.geodesics,
                                  target.area)
    if source.sym_vts is None:
        return error, None, None, per_point
    symmetric, _ = pair_error(correspondence.source_to_target, source.sym_vts, target.vts, target.geodesics,
                              target.area)
    return error, symmetric, symmetric < error, per_point


def _record_step(steps: list, source_name: str, target_name: str, source: _Shape, target: _Shape, count: int,
                 correspondence, added=None, placed: str = "") -> None:
    """Append the :class:`LandmarkStep` of a match with ``count`` landmarks (the last one ``added``) to ``steps``."""
    error, symmetric, flipped, _ = _score(correspondence, source, target)
    vertex_pair = (-1, -1) if added is None else (int(added[0]), int(added[1]))
    steps.append(LandmarkStep(source_name, target_name, count, error, symmetric, flipped, *vertex_pair, placed))


def ground_truth_pairs(source_vts: np.ndarray, target_vts: np.ndarray) -> np.ndarray:
    """The template points' (source vertex, target vertex) pairs (P, 2) with each source vertex once, with its first
    target (the candidates of both landmark placements)."""
    pairs = np.stack([np.asarray(source_vts, dtype=np.int64), np.asarray(target_vts, dtype=np.int64)], axis=1)
    _, first = np.unique(pairs[:, 0], return_index=True)
    return pairs[np.sort(first)]


def next_suggested_landmark(source: Mesh, correspondence, candidates: np.ndarray,
                            placed: np.ndarray) -> tuple[np.ndarray, str]:
    """The ground-truth pair (2,) to add to the landmarks ``placed`` (L, 2) of a pair matched into
    ``correspondence`` (its ``source_to_target`` and ``target_to_source``, user ids), and how it was chosen: the
    candidate pair of ``candidates`` (P, 2) whose source vertex :func:`matcher.spectral.landmarks.suggest_landmark`
    names (the viewer's criterion, without its lower limit: a benchmark always places the next one), 'suggested';
    when every candidate lies within the suggestion's keep-away distance of those placed, the candidate farthest
    from them, 'fallback'."""
    vertices = np.asarray(source.input_vertices, dtype=np.float64)
    # the repaired surface in user ids, as the viewer draws it
    faces = np.asarray(source.input_ids, dtype=np.int64)[np.asarray(source.faces, dtype=np.int64)]
    open_candidates = candidates[~np.isin(candidates[:, 0], placed[:, 0])]
    if len(open_candidates) == 0:
        raise ValueError(f"no ground-truth vertex is left for landmark {len(placed) + 1}")
    vertex = suggest_landmark(vertices, faces, correspondence.source_to_target,
                              correspondence.target_to_source, placed=placed[:, 0], allowed=open_candidates[:, 0],
                              min_distance=-np.inf)
    if vertex is not None:
        return open_candidates[np.flatnonzero(open_candidates[:, 0] == vertex)[0]], "suggested"
    points = vertices[open_candidates[:, 0]]
    nearest = np.min(np.linalg.norm(points[:, None, :] - vertices[placed[:, 0]][None], axis=2), axis=1)
    return open_candidates[int(np.argmax(nearest))], "fallback"


def suggested_landmarks(source: Mesh, target: Mesh, source_vts: np.ndarray, target_vts: np.ndarray, n: int,
                        match_options: dict | None = None, on_step=None):
    """``n`` ground-truth landmark pairs placed one at a time where the map is least trustworthy (as a user
    following the viewer's suggestion): match without landmarks, add :func:`next_suggested_landmark`, match again
    with the landmarks so far, until there are ``n``. Returns (landmarks (n, 2) user ids, the last match's
    Correspondence, its seconds). ``on_step(count, correspondence, added pair or None, placed)`` is called after
    every match (count 0..n)."""
    candidates = ground_truth_pairs(source_vts, target_vts)
    options = dict(match_options or {})
    placed = np.zeros((0, 2), dtype=np.int64)
    added, how = None, ""
    while True:
        started = time.perf_counter()
        correspondence = match(source, target, **options, **({"landmarks": placed} if len(placed) else {}))
        seconds = time.perf_counter() - started
        if on_step is not None:
            on_step(len(placed), correspondence, added, how)
        if len(placed) == n:
            return placed, correspondence, seconds
        added, how = next_suggested_landmark(source, correspondence, candidates, placed)
        placed = np.concatenate([placed, added[None]])


def _append_new(collected: list[str], items: list[str]) -> None:
    for item in items:
        if item not in collected:
            collected.append(item)


def _shape(spec: Dataset, data_root: os.PathLike | str, name: str, shapes: dict[str, _Shape]) -> _Shape:
    if name not in shapes:
        mesh = load_mesh(spec.shape_path(data_root, name))
        n_vertices = len(mesh.input_vertices)
        vts = read_vts(spec.vts_path(data_root, name), n_vertices=n_vertices)
        sym_vts = None
        if spec.has_symmetry:
            sym_vts = read_vts(spec.vts_path(data_root, name, symmetric=True), n_vertices=n_vertices)
        shapes[name] = _Shape(mesh, vts, sym_vts)
    return shapes[name]


def _prepare_target(shape: _Shape, name: str, progress: bool) -> None:
    if shape.geodesics is not None:
        return
    started = time.perf_counter()
    vertices, faces = shape.mesh.input_vertices, shape.mesh.input_faces
    shape.geodesics = ground_truth_distances(vertices, faces, shape.vts)
    shape.area = surface_area(vertices, faces)
    if progress:
        print(
            f"geodesics on {name} from {len(shape.geodesics.sources)} ground-truth vertices ready "
            f"({time.perf_counter() - started:.1f} s)",
            file=sys.stderr,
            flush=True,
        )
