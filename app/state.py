"""Model of the viewer, without any Qt widget: the loaded pair, its maps, ground truth and picks.

All vertex ids are in the **user numbering** of each mesh (the file's order). Maps:
``source_to_target`` (n_S,) int64 and ``target_to_source`` (n_T,) int64. Ground truth is the list of
template points of the ``.vts`` convention: source vertex ``gt.source_ids[k]`` matches target vertex
``gt.target_ids[k]``; the mirrored ground truth pairs ``gt.sym_source_ids[k]`` with ``gt.target_ids[k]``.

Listeners registered with `PairState.subscribe` are called with the name of what changed:
``"source"``, ``"target"``, ``"map"``, ``"ground_truth"``, ``"picks"``, ``"landmarks"`` or ``"mode"``.

Every map the pair gets (a match, a rematch with landmarks, a map file) is kept in the pair's **map history**
(`PairState.map_history`, at most MAX_MAP_HISTORY entries): `undo_map` / `redo_map` / `restore_map` bring an
earlier map back, so a bad correction costs nothing. The landmarks (`PairState.landmarks`, an
`app.landmarks.LandmarkSet`) stay as they are when the map changes; new meshes clear both.
"""
from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Callable

import numpy as np

from app import coloring

MESH_SUFFIXES = (".off", ".obj", ".ply", ".stl")
MAP_SUFFIXES = (".txt", ".npy", ".mat", ".map")
GT_SUFFIX = ".vts"
SYM_GT_SUFFIX = ".sym.vts"
LANDMARK_SUFFIXES = (".csv", ".txt")


class Side(str, Enum):
    SOURCE = "source"
    TARGET = "target"


class ViewMode(str, Enum):
    """What the two views show."""

    COLOR = "color"                # coordinate colormap on the target, pulled back to the source
    TEXTURE = "texture"            # checkerboard in planar UV of the target, UV pulled back to the source
    ERROR = "error"                # per-source-vertex error against ground truth
    FLIPS = "flips"                # source triangles whose image is orientation-reversed
    MIRROR = "mirror"              # source vertices closer to the mirrored ground truth
    DISAGREEMENT = "disagreement"  # distance between the C-only and the C+Q maps
    CONFIDENCE = "confidence"      # per source vertex, how far the round trip lands, or how far apart a seam sends neighbours

    @property
    def label(self) -> str:
        return _MODE_LABELS[self]


_MODE_LABELS = {
    ViewMode.COLOR: "Color transfer",
    ViewMode.TEXTURE: "Texture transfer",
    ViewMode.ERROR: "Error vs ground truth",
    ViewMode.FLIPS: "Orientation flips",
    ViewMode.MIRROR: "Mirrored ground truth",
    ViewMode.DISAGREEMENT: "C vs C+Q disagreement",
    ViewMode.CONFIDENCE: "Local confidence (round trip, seams)",
}

MAX_MAP_HISTORY = 20
SUGGESTION_RINGS = 3                # `PairState.suggest_landmark` averages the round trips over this many rings
SUGGESTION_KEEP_AWAY = 0.1          # ... away from the landmarks placed (x sqrt(source area))
SUGGESTION_MIN_DISTANCE = 0.01      # ... and suggests nothing when no neighbourhood comes back farther than this


@dataclass(frozen=True)
class GroundTruth:
    """Template-point ground truth: (source_ids[k], target_ids[k]) and optionally the mirrored
    (sym_source_ids[k], target_ids[k]); all (K,) int64, user numbering."""

    source_ids: np.ndarray
    target_ids: np.ndarray
    sym_source_ids: np.ndarray | None = None


@dataclass(frozen=True)
class MapEntry:
    """One map of the pair's history: how it was made (`label`), the maps (user numbering), the Correspondence
    when it was matched here (None for a map file) and the landmark pairs (L, 2) it was computed with."""

    label: str
    source_to_target: np.ndarray
    target_to_source: np.ndarray
    c_only_source_to_target: np.ndarray | None
    correspondence: object
    landmarks: np.ndarray


@dataclass(frozen=True)
class Pick:
    """A picked vertex and its match. ``side`` is where the user clicked; the other vertex comes from
    the map of that direction (source pick -> source_to_target, target pick -> target_to_source)."""

    number: int
    side: Side
    source_vertex: int
    target_vertex: int


def file_kind(path: os.PathLike | str) -> str:
    """'mesh', 'map', 'sym_gt', 'gt' or 'unknown' from a file name."""
    name = Path(path).name.lower()
    if name.endswith(SYM_GT_SUFFIX):
        return "sym_gt"
    if name.endswith(GT_SUFFIX):
        return "gt"
    suffix = Path(name).suffix
    if suffix in MESH_SUFFIXES:
        return "mesh"
    if suffix in MAP_SUFFIXES:
        return "map"
    return "unknown"


def find_ground_truth_files(mesh_path: os.PathLike | str) -> tuple[Path | None, Path | None]:
    """(``<stem>.vts``, ``<stem>.sym.vts``) next to a mesh file or in the dataset layout ``../corres/``;
    None for each one that does not exist."""
    mesh_path = Path(mesh_path)
    stem = mesh_path.stem
    found: list[Path | None] = []
    for suffix in (GT_SUFFIX, SYM_GT_SUFFIX):
        candidates = [mesh_path.with_name(stem + suffix), mesh_path.parent.parent / "corres" / (stem + suffix)]
        found.append(next((candidate for candidate in candidates if candidate.is_file()), None))
    return found[0], found[1]


def user_faces(mesh) -> np.ndarray:
    """Triangles (m,3) int64 of the repaired, consistently oriented surface of a matcher Mesh, written with
    user vertex ids (``mesh.input_ids[mesh.faces]``). User vertices dropped by the repair belong to none."""
    return np.asarray(mesh.input_ids, dtype=np.int64)[np.asarray(mesh.faces, dtype=np.int64)]


def nearest_inverse_map(p2p_ST: np.ndarray, target_points: np.ndarray) -> np.ndarray:
    """A target->source map (n_T,) from a source->target map (n_S,): each target vertex takes the source
    vertex whose image is nearest to it (exact preimages win); target_points (n_T,3)."""
    from scipy.spatial import cKDTree

    _, nearest = cKDTree(target_points[np.asarray(p2p_ST, dtype=np.int64)]).query(target_points, k=1)
    return np.asarray(nearest, dtype=np.int64)


@dataclass(frozen=True)
class TargetGeodesics:
    """Geodesic distances on `target` (user numbering, file units) from the ground-truth vertices
    `target_ids` (K,), and the target's surface area, for the benchmark error d / sqrt(area)."""

    target: object
    target_ids: np.ndarray
    distances: object          # matcher.geometry.geodesics.SourceDistances
    area: float


def compute_target_geodesics(target, target_ids: np.ndarray) -> TargetGeodesics:
    """Heat-method distances on the target mesh from its ground-truth vertices (disk-cached by the matcher;
    the first computation on a 5k-vertex mesh takes seconds to a minute)."""
    from matcher.geometry.geodesics import ground_truth_distances, surface_area

    vertices, faces = target.input_vertices, target.input_faces
    return TargetGeodesics(target, target_ids, ground_truth_distances(vertices, faces, target_ids),
                           surface_area(vertices, faces))


class PairState:
    """The loaded source/target meshes, the point maps between them, ground truth, picks and view mode."""

    def __init__(self) -> None:
        self.source = None                      # matcher.geometry.mesh.Mesh
        self.target = None
        self.correspondence = None              # matcher.pipeline.Correspondence, when matched here
        self.source_to_target: np.ndarray | None = None
        self.target_to_source: np.ndarray | None = None
        self.c_only_source_to_target: np.ndarray | None = None
        self.source_vts: np.ndarray | None = None
        self.target_vts: np.ndarray | None = None
        self.source_sym_vts: np.ndarray | None = None
        self.picks: list[Pick] = []
        from app.landmarks import LandmarkSet

        self.landmarks = LandmarkSet(lambda: self._changed("landmarks"))
        self.map_history: list[MapEntry] = []
        self.map_index = -1
        self.view_mode = ViewMode.COLOR
        self.use_geodesic_error = False
        self.spread_errors = False              # error view: each vertex without ground truth takes its nearest's
        self._geodesics: TargetGeodesics | None = None
        self._listeners: list[Callable[[str], None]] = []
        self._cache: dict[str, object] = {}

    # ------------------------------------------------------------------ notifications

    def subscribe(self, listener: Callable[[str], None]) -> None:
        """Call ``listener(what_changed)`` after every change (see the module docstring)."""
        self._listeners.append(listener)

    def _changed(self, what: str) -> None:
        for listener in list(self._listeners):
            listener(what)

    # ------------------------------------------------------------------ meshes

    def set_mesh(self, side: Side, mesh) -> None:
        """Replace one mesh; drops the maps, that side's ground truth and all picks."""
        side = Side(side)
        if side is Side.SOURCE:
            self.source = mesh
            self.source_vts = None
            self.source_sym_vts = None
        else:
            self.target = mesh
            self.target_vts = None
            self._geodesics = None
        self._cache.clear()
        self._drop_maps()
        self.map_history, self.map_index = [], -1
        self.picks.clear()
        listeners, self._listeners = self._listeners, []   # one notification for the new mesh, not two
        try:
            self.landmarks.reset(self.vertex_count(Side.SOURCE), self.vertex_count(Side.TARGET))
        finally:
            self._listeners = listeners
        self._changed(side.value)

    def swap_sides(self) -> None:
        """Exchange source and target: the meshes, the current map (its two directions exchanged, as a point map of
        the history), the ground truth (the mirrored one, the source's, is dropped) and the landmark pairs; the
        picks go."""
        if not self.has_pair:
            raise ValueError("open both meshes before swapping them")
        source, target = self.source, self.target
        maps = (self.target_to_source, self.source_to_target) if self.has_map else None
        ground_truth = (self.target_vts, self.source_vts)
        pairs = self.landmarks.pairs()[:, ::-1].copy()
        listeners, self._listeners = self._listeners, []   # one notification at the end
        try:
            self.set_mesh(Side.SOURCE, target)
            self.set_mesh(Side.TARGET, source)
            if ground_truth[0] is not None and ground_truth[1] is not None:
                self.set_ground_truth(*ground_truth)
            if maps is not None:
                self.set_point_map(source_to_target=maps[0], target_to_source=maps[1], label="Swapped map")
            if len(pairs):
                self.landmarks.set_pairs(pairs)
        finally:
            self._listeners = listeners
        self._changed("source")
        self._changed("target")

    def load_mesh(self, side: Side, path: os.PathLike | str):
        """Load a mesh file onto one side (raises matcher.geometry.mesh.MeshError on a bad file); returns it."""
        from matcher.geometry.mesh import load_mesh

        mesh = load_mesh(path)
        self.set_mesh(side, mesh)
        return mesh

    def mesh(self, side: Side):
        return self.source if Side(side) is Side.SOURCE else self.target

    def faces(self, side: Side) -> np.ndarray:
        """Oriented triangles (m,3) of one side in user ids (see `user_faces`): what is drawn and measured."""
        side = Side(side)
        return self._cached(f"faces:{side.value}", lambda: user_faces(self.mesh(side)))

    def vertex_count(self, side: Side) -> int | None:
        mesh = self.mesh(side)
        return None if mesh is None else int(len(mesh.input_vertices))

    @property
    def has_pair(self) -> bool:
        return self.source is not None and self.target is not None

    # ------------------------------------------------------------------ maps

    @property
    def has_map(self) -> bool:
        return self.source_to_target is not None

    def _drop_maps(self) -> None:
        self.correspondence = None
        self.source_to_target = None
        self.target_to_source = None
        self.c_only_source_to_target = None

    def set_correspondence(self, correspondence, label: str | None = None, landmarks=None) -> None:
        """Adopt a matcher Correspondence (its meshes must be the loaded ones) as the newest map of the history;
        `label` says how it was made (default 'Match (<features> features)'), `landmarks` (L, 2) what it was
        computed with."""
        if correspondence.source is not self.source or correspondence.target is not self.target:
            raise ValueError("the correspondence was computed for other meshes than the loaded pair")
        self._set_maps(correspondence.source_to_target, correspondence.target_to_source,
                       getattr(correspondence, "c_only_source_to_target", None))
        self.correspondence = correspondence
        features = getattr(correspondence, "feature_source", None)
        self._push_map(label or (f"Match ({features} features)" if features else "Match"), landmarks)
        self._changed("map")

    def set_point_map(self, source_to_target: np.ndarray | None = None,
                      target_to_source: np.ndarray | None = None, label: str = "Point map") -> None:
        """Set the maps directly (newest map of the history, named `label`); a missing direction is derived by
        nearest preimage."""
        self._require_pair()
        if source_to_target is None and target_to_source is None:
            raise ValueError("give at least one direction of the point map")
        if source_to_target is None:
            source_to_target = nearest_inverse_map(target_to_source, self.source_points)
        if target_to_source is None:
            target_to_source = nearest_inverse_map(source_to_target, self.target_points)
        self._set_maps(source_to_target, target_to_source, None)
        self._push_map(label, None)
        self._changed("map")

    def _set_maps(self, p2p_ST, p2p_TS, c_only) -> None:
        n_S, n_T = self.vertex_count(Side.SOURCE), self.vertex_count(Side.TARGET)
        p2p_ST = _checked_map(p2p_ST, n_S, n_T, "source->target")
        p2p_TS = _checked_map(p2p_TS, n_T, n_S, "target->source")
        c_only = None if c_only is None else _checked_map(c_only, n_S, n_T, "C-only source->target")
        self._drop_maps()
        self.source_to_target, self.target_to_source, self.c_only_source_to_target = p2p_ST, p2p_TS, c_only
        self._drop_derived()
        self.picks = [self._rematched(pick) for pick in self.picks]

    def load_map(self, path: os.PathLike | str) -> None:
        """Read a correspondence file (.txt/.npy/.mat/.map) for the loaded pair; raises
        CorrespondenceFileError on a bad file or one that does not fit the meshes."""
        from matcher.io.correspondence_io import read_correspondence

        self._require_pair()
        loaded = read_correspondence(path, source_vertices=self.vertex_count(Side.SOURCE),
                                     target_vertices=self.vertex_count(Side.TARGET))
        label = f"Opened {Path(path).name}"
        if loaded.direction == "source_to_target":
            self.set_point_map(source_to_target=loaded.point_map, label=label)
        else:
            self.set_point_map(target_to_source=loaded.point_map, label=label)

    def export_map(self, path: os.PathLike | str, fmt: str | None = None,
                   direction: str = "source_to_target") -> Path:
        """Write the current map with matcher.io.correspondence_io (format from the suffix unless `fmt`)."""
        from matcher.io.correspondence_io import write_correspondence

        if not self.has_map:
            raise ValueError("no correspondence to export: run Match or open a map first")
        point_map = self.source_to_target if direction == "source_to_target" else self.target_to_source
        correspondence = self.correspondence
        return write_correspondence(path, point_map, fmt=fmt, source=self.source, target=self.target,
                                    C=getattr(correspondence, "C", None), Q=getattr(correspondence, "Q", None),
                                    direction=direction, landmarks=len(self.map_landmarks))

    # ------------------------------------------------------------------ map history

    def _push_map(self, label: str, landmarks) -> None:
        landmarks = np.zeros((0, 2), np.int64) if landmarks is None else \
            np.asarray(landmarks, dtype=np.int64).reshape(-1, 2)
        entry = MapEntry(label, self.source_to_target, self.target_to_source, self.c_only_source_to_target,
                         self.correspondence, landmarks)
        self.map_history = self.map_history[: self.map_index + 1] + [entry]
        del self.map_history[:-MAX_MAP_HISTORY]
        self.map_index = len(self.map_history) - 1

    @property
    def current_map_entry(self) -> MapEntry | None:
        return self.map_history[self.map_index] if 0 <= self.map_index < len(self.map_history) else None

    @property
    def map_landmarks(self) -> np.ndarray:
        """The landmark pairs (L, 2) the current map was computed with ((0, 2) without)."""
        entry = self.current_map_entry
        return entry.landmarks if entry is not None else np.zeros((0, 2), np.int64)

    @property
    def can_undo_map(self) -> bool:
        return self.map_index > 0

    @property
    def can_redo_map(self) -> bool:
        return self.map_index < len(self.map_history) - 1

    def restore_map(self, index: int) -> MapEntry:
        """Show map `index` of the history again (the history itself is kept, so later maps stay reachable)."""
        if not 0 <= index < len(self.map_history):
            raise ValueError(f"there is no map {index + 1} in this pair's history ({len(self.map_history)} maps)")
        entry = self.map_history[index]
        self._set_maps(entry.source_to_target, entry.target_to_source, entry.c_only_source_to_target)
        self.correspondence = entry.correspondence
        self.map_index = index
        self._changed("map")
        return entry

    def undo_map(self) -> MapEntry | None:
        """Back to the previous map of the history (None when this is the first)."""
        return self.restore_map(self.map_index - 1) if self.can_undo_map else None

    def redo_map(self) -> MapEntry | None:
        """Forward to the next map of the history (None when this is the newest)."""
        return self.restore_map(self.map_index + 1) if self.can_redo_map else None

    @property
    def confidence(self):
        """The matcher's verdict on the current map (`matcher.spectral.confidence.MapConfidence`), or None (a map
        file, or a matcher without confidence)."""
        return getattr(self.correspondence, "confidence", None)

    # ------------------------------------------------------------------ ground truth

    def load_vts(self, side: Side, path: os.PathLike | str) -> None:
        """Read one side's ``.vts`` (raises CorrespondenceFileError when it does not fit that mesh)."""
        from matcher.io.correspondence_io import read_vts

        side = Side(side)
        if self.mesh(side) is None:
            raise ValueError(f"open the {side.value} mesh before its ground truth")
        ids = read_vts(path, n_vertices=self.vertex_count(side))
        if side is Side.SOURCE:
            self.source_vts = ids
        else:
            self.target_vts = ids
        self._after_ground_truth_change()

    def load_ground_truth(self, source_vts: os.PathLike | str, target_vts: os.PathLike | str) -> None:
        """Read the ``.vts`` pair; the pair must list the same number of template points."""
        self.load_vts(Side.SOURCE, source_vts)
        self.load_vts(Side.TARGET, target_vts)

    def load_symmetric_ground_truth(self, path: os.PathLike | str) -> None:
        """Read the source's ``.sym.vts`` (mirrored template) for the mirror comparison."""
        from matcher.io.correspondence_io import read_vts

        if self.source is None:
            raise ValueError("open the source mesh before its mirrored ground truth")
        self.source_sym_vts = read_vts(path, n_vertices=self.vertex_count(Side.SOURCE))
        self._after_ground_truth_change()

    def set_ground_truth(self, source_ids, target_ids, sym_source_ids=None) -> None:
        """Set ground truth arrays (K,) directly (user ids, 0-based)."""
        self.source_vts = np.asarray(source_ids, dtype=np.int64)
        self.target_vts = np.asarray(target_ids, dtype=np.int64)
        self.source_sym_vts = None if sym_source_ids is None else np.asarray(sym_source_ids, dtype=np.int64)
        self._after_ground_truth_change()

    def _after_ground_truth_change(self) -> None:
        """Notify, then raise ValueError when the files loaded so far do not fit together."""
        self._drop_derived()
        self._changed("ground_truth")
        problem = self.ground_truth_problem()
        if problem:
            raise ValueError(problem)

    def ground_truth_problem(self) -> str | None:
        """Why the loaded ``.vts`` files do not form a usable ground truth, or None."""
        if self.source_vts is None or self.target_vts is None:
            return None
        if len(self.source_vts) != len(self.target_vts):
            return (f"the source .vts lists {len(self.source_vts)} template points but the target .vts "
                    f"{len(self.target_vts)}: not the same template")
        if self.source_sym_vts is not None and len(self.source_sym_vts) != len(self.target_vts):
            return (f"the source .sym.vts lists {len(self.source_sym_vts)} template points but the target "
                    f".vts {len(self.target_vts)}")
        return None

    @property
    def ground_truth(self) -> GroundTruth | None:
        if self.source_vts is None or self.target_vts is None or self.ground_truth_problem():
            return None
        return GroundTruth(self.source_vts, self.target_vts, self.source_sym_vts)

    # ------------------------------------------------------------------ derived geometry and measures

    def _drop_derived(self) -> None:
        for key in [key for key in self._cache if key.startswith("measure:")]:
            del self._cache[key]

    def _cached(self, key: str, compute):
        if key not in self._cache:
            self._cache[key] = compute()
        return self._cache[key]

    @property
    def source_points(self) -> np.ndarray:
        """Source vertices (n_S,3) centred and scaled to unit area (user numbering)."""
        return self._cached("source_points", lambda: coloring.unit_area_vertices(
            self.source.input_vertices, self.faces(Side.SOURCE)))

    @property
    def target_points(self) -> np.ndarray:
        """Target vertices (n_T,3) centred and scaled to unit area: distances here are d / sqrt(area)."""
        return self._cached("target_points", lambda: coloring.unit_area_vertices(
            self.target.input_vertices, self.faces(Side.TARGET)))

    # ------------------------------------------------------------------ geodesic error

    def needs_geodesics(self) -> bool:
        """True when geodesic errors are wanted and the distances for this target and ground truth are missing."""
        return self.use_geodesic_error and self.ground_truth is not None and not self.has_geodesics

    @property
    def has_geodesics(self) -> bool:
        geodesics, gt = self._geodesics, self.ground_truth
        return geodesics is not None and gt is not None and geodesics.target is self.target and \
            np.array_equal(geodesics.target_ids, gt.target_ids)

    def set_use_geodesic_error(self, use: bool) -> None:
        """Measure errors geodesically (once `set_geodesics` delivered the distances) or in Euclidean space."""
        self.use_geodesic_error = bool(use)
        self._drop_derived()
        self._changed("ground_truth")

    def set_spread_errors(self, spread: bool) -> None:
        """In the error view, colour each source vertex without ground truth by the error of its nearest
        ground-truth vertex (sparse ground truth spread over the surface), or leave it grey."""
        if bool(spread) != self.spread_errors:
            self.spread_errors = bool(spread)
            self._changed("mode")

    def spread_error_values(self) -> np.ndarray | None:
        """Per source vertex errors (n_S,) with every vertex without ground truth given the error of its nearest
        ground-truth vertex (`coloring.spread_to_nearest`), or None without errors."""
        errors = self.errors()
        if errors is None:
            return None
        return self._cached("measure:spread_errors",
                            lambda: coloring.spread_to_nearest(errors.per_vertex, self.source_points))

    def set_geodesics(self, geodesics: TargetGeodesics) -> None:
        """Adopt distances from `compute_target_geodesics` (ignored when the target or its ground truth changed)."""
        gt = self.ground_truth
        if geodesics.target is not self.target or gt is None or not np.array_equal(geodesics.target_ids,
                                                                                   gt.target_ids):
            return
        self._geodesics = geodesics
        self._drop_derived()
        self._changed("ground_truth")

    @property
    def error_is_geodesic(self) -> bool:
        """Whether `errors()` currently measures geodesic distances."""
        return self.use_geodesic_error and self.has_geodesics

    def errors(self) -> coloring.MapErrors | None:
        """Error of source_to_target against the ground truth (geodesic when `error_is_geodesic`, else
        Euclidean, both / sqrt(target area)), or None without map or ground truth."""
        gt = self.ground_truth
        if not self.has_map or gt is None:
            return None

        def compute() -> coloring.MapErrors:
            distances = None
            if self.error_is_geodesic:
                geodesics = self._geodesics
                distances = geodesics.distances.between(gt.target_ids, self.source_to_target[gt.source_ids]) \
                    / np.sqrt(geodesics.area)
            return coloring.map_errors(self.source_to_target, gt.source_ids, gt.target_ids, self.target_points,
                                       distances)

        return self._cached("measure:errors", compute)

    def flips(self) -> coloring.FlipResult | None:
        if not self.has_map:
            return None
        return self._cached("measure:flips", lambda: coloring.orientation_flips(
            self.source.input_vertices, self.faces(Side.SOURCE), self.target.input_vertices,
            self.faces(Side.TARGET), self.source_to_target))

    def mirror(self) -> coloring.MirrorComparison | None:
        gt = self.ground_truth
        if not self.has_map or gt is None or gt.sym_source_ids is None:
            return None
        return self._cached("measure:mirror", lambda: coloring.mirror_comparison(
            self.source_to_target, gt.source_ids, gt.target_ids, gt.sym_source_ids, self.target_points))

    def local_doubt(self) -> np.ndarray | None:
        """Local confidence (n_S,), x sqrt(area): how far the round trip source -> target -> source lands from each
        source vertex, or, beside a seam the map tears open, how far apart it sends neighbours, whichever is larger
        (`matcher.spectral.confidence.local_doubt`; 0 = consistent and continuous)."""
        if not self.has_map:
            return None

        def compute() -> np.ndarray:
            from matcher.spectral.confidence import local_doubt

            return local_doubt(np.asarray(self.source.input_vertices, dtype=np.float64), self.faces(Side.SOURCE),
                               self.source_to_target, self.target_to_source,
                               np.asarray(self.target.input_vertices, dtype=np.float64), self.faces(Side.TARGET))

        return self._cached("measure:local_doubt", compute)

    def suggest_landmark(self, rings: int = SUGGESTION_RINGS, keep_away: float = SUGGESTION_KEEP_AWAY) -> int | None:
        """Where a landmark would help most (`matcher.spectral.landmarks.suggest_landmark`): the source vertex whose
        neighbourhood (`rings` edge rings) has the largest mean round-trip distance, at least `keep_away` (x
        sqrt(area)) from the landmarks placed; None without a map, or when every round trip comes back (the largest
        mean below SUGGESTION_MIN_DISTANCE)."""
        if not self.has_map:
            return None
        from matcher.spectral.landmarks import suggest_landmark

        used = [landmark.source_vertex for landmark in self.landmarks]
        if self.landmarks.pending is not None and self.landmarks.pending.side is Side.SOURCE:
            used.append(self.landmarks.pending.vertex)
        return suggest_landmark(np.asarray(self.source.input_vertices, dtype=np.float64), self.faces(Side.SOURCE),
                                self.source_to_target, self.target_to_source, placed=used, rings=rings,
                                keep_away=keep_away, min_distance=SUGGESTION_MIN_DISTANCE)

    def disagreement(self) -> np.ndarray | None:
        """Distance (n_S,) on the unit-area target between the C-only and the final (C+Q) images."""
        if not self.has_map or self.c_only_source_to_target is None:
            return None
        return self._cached("measure:disagreement", lambda: coloring.map_disagreement(
            self.c_only_source_to_target, self.source_to_target, self.target_points))

    # ------------------------------------------------------------------ view mode

    def available_modes(self) -> list[ViewMode]:
        """Modes that can be shown with what is loaded now."""
        modes = [ViewMode.COLOR, ViewMode.TEXTURE]
        if self.has_map:
            if self.ground_truth is not None:
                modes.append(ViewMode.ERROR)
            modes.append(ViewMode.FLIPS)
            if self.ground_truth is not None and self.ground_truth.sym_source_ids is not None:
                modes.append(ViewMode.MIRROR)
            if self.c_only_source_to_target is not None:
                modes.append(ViewMode.DISAGREEMENT)
            modes.append(ViewMode.CONFIDENCE)
        return modes

    def set_view_mode(self, mode: ViewMode) -> None:
        mode = ViewMode(mode)
        if mode not in self.available_modes():
            raise ValueError(f"'{mode.label}' needs {_mode_requirement(mode)}")
        self.view_mode = mode
        self._changed("mode")

    def effective_view_mode(self) -> ViewMode:
        """The chosen mode, or color transfer when what it needs is no longer loaded."""
        return self.view_mode if self.view_mode in self.available_modes() else ViewMode.COLOR

    # ------------------------------------------------------------------ picks

    def add_pick(self, side: Side, vertex: int) -> Pick:
        """Record a pick of `vertex` (user id) on `side`; its partner comes from the map of that direction
        (-1 while there is no map)."""
        side = Side(side)
        n = self.vertex_count(side)
        if n is None:
            raise ValueError(f"no {side.value} mesh loaded")
        vertex = int(vertex)
        if not 0 <= vertex < n:
            raise ValueError(f"vertex {vertex} is not on the {side.value} mesh ({n} vertices)")
        number = self.picks[-1].number + 1 if self.picks else 1
        pick = self._rematched(Pick(number, side, vertex if side is Side.SOURCE else -1,
                                    vertex if side is Side.TARGET else -1))
        self.picks.append(pick)
        self._changed("picks")
        return pick

    def _rematched(self, pick: Pick) -> Pick:
        if pick.side is Side.SOURCE:
            partner = -1 if self.source_to_target is None else int(self.source_to_target[pick.source_vertex])
            return Pick(pick.number, pick.side, pick.source_vertex, partner)
        partner = -1 if self.target_to_source is None else int(self.target_to_source[pick.target_vertex])
        return Pick(pick.number, pick.side, partner, pick.target_vertex)

    def undo_pick(self) -> Pick | None:
        """Remove and return the last pick (None if there is none)."""
        if not self.picks:
            return None
        pick = self.picks.pop()
        self._changed("picks")
        return pick

    def clear_picks(self) -> None:
        self.picks.clear()
        self._changed("picks")

    def pick_error(self, pick: Pick) -> float | None:
        """Distance / sqrt(target area) between the pick's target vertex and the ground-truth match of its
        source vertex (geodesic when `error_is_geodesic`); None when either is unknown."""
        gt = self.ground_truth
        if gt is None or pick.source_vertex < 0 or pick.target_vertex < 0:
            return None
        hits = np.flatnonzero(gt.source_ids == pick.source_vertex)
        if hits.size == 0:
            return None
        truth = gt.target_ids[hits]
        if self.error_is_geodesic:
            geodesics = self._geodesics
            reached = np.full(len(truth), pick.target_vertex, dtype=np.int64)
            return float(geodesics.distances.between(truth, reached).min() / np.sqrt(geodesics.area))
        return float(np.linalg.norm(self.target_points[truth] - self.target_points[pick.target_vertex], axis=1).min())

    def pick_description(self, pick: Pick) -> str:
        """Multi-line text for the info panel: both ids, user coordinates, error against ground truth."""
        lines = [f"Pick {pick.number} (clicked on the {pick.side.value})"]
        for side, vertex in ((Side.SOURCE, pick.source_vertex), (Side.TARGET, pick.target_vertex)):
            if vertex < 0:
                lines.append(f"{side.value.capitalize()}: no match yet")
                continue
            x, y, z = self.mesh(side).input_vertices[vertex]
            lines.append(f"{side.value.capitalize()} {vertex}: ({x:.3g}, {y:.3g}, {z:.3g})")
        error = self.pick_error(pick)
        if error is not None:
            lines.append(f"Error vs ground truth: {error:.4f} (x100: {100 * error:.2f})")
        elif self.ground_truth is not None:
            lines.append("Error vs ground truth: source vertex not in the ground truth")
        return "\n".join(lines)

    def export_landmarks(self, path: os.PathLike | str) -> Path:
        """Write the picks as CSV (``.csv``, with a header row and coordinates) or as a landmark file (``.txt``,
        `matcher.io.landmarks.write_landmarks`: ``source_vertex target_vertex`` per line, 0-based, ``#`` header;
        every pick needs its partner). Both are read back by `matcher.io.landmarks.read_landmarks`."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in LANDMARK_SUFFIXES:
            raise ValueError(f"{path}: landmarks are written as .csv or .txt, not '{suffix or 'no extension'}'")
        if not self.picks:
            raise ValueError("no picks to export")
        if suffix == ".txt":
            from matcher.io.landmarks import write_landmarks

            unmatched = [pick.number for pick in self.picks if pick.source_vertex < 0 or pick.target_vertex < 0]
            if unmatched:
                raise ValueError(f"pick {unmatched[0]} has no partner yet: match first, or export as .csv")
            return write_landmarks(path, [(pick.source_vertex, pick.target_vertex) for pick in self.picks],
                                   self.vertex_count(Side.SOURCE), self.vertex_count(Side.TARGET))
        with path.open("w", newline="", encoding="utf-8") as handle:
            writer = csv.writer(handle)
            writer.writerow(["number", "picked_on", "source_vertex", "target_vertex", "source_x", "source_y",
                             "source_z", "target_x", "target_y", "target_z", "error"])
            for pick in self.picks:
                row = [pick.number, pick.side.value, pick.source_vertex, pick.target_vertex]
                for side, vertex in ((Side.SOURCE, pick.source_vertex), (Side.TARGET, pick.target_vertex)):
                    row += [""] * 3 if vertex < 0 else [f"{c:.6g}" for c in self.mesh(side).input_vertices[vertex]]
                error = self.pick_error(pick)
                row.append("" if error is None else f"{error:.6g}")
                writer.writerow(row)
        return path

    # ------------------------------------------------------------------ helpers

    def _require_pair(self) -> None:
        if not self.has_pair:
            raise ValueError("open both the source and the target mesh first")


def _mode_requirement(mode: ViewMode) -> str:
    return {
        ViewMode.ERROR: "a correspondence and a ground truth (.vts pair)",
        ViewMode.FLIPS: "a correspondence",
        ViewMode.MIRROR: "a correspondence and a mirrored ground truth (.sym.vts)",
        ViewMode.DISAGREEMENT: "a match computed with the C-only comparison",
        ViewMode.CONFIDENCE: "a correspondence",
    }.get(mode, "a loaded pair")


def _checked_map(point_map, n_rows: int, n_values: int, what: str) -> np.ndarray:
    point_map = np.asarray(point_map)
    if point_map.shape != (n_rows,):
        raise ValueError(f"the {what} map has shape {point_map.shape}, expected ({n_rows},)")
    if point_map.dtype.kind not in "iu":
        raise ValueError(f"the {what} map must hold integer vertex ids, not {point_map.dtype}")
    if point_map.size and (point_map.min() < 0 or point_map.max() >= n_values):
        raise ValueError(f"the {what} map points outside the {n_values}-vertex mesh")
    return point_map.astype(np.int64)
