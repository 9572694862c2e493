"""What each view mode paints on the two meshes, as plain data (no Qt, no VTK).

`pair_style(state)` turns the PairState's current mode into one `SurfaceStyle` per mesh plus a one-line
summary for the status bar (mean error, flipped fraction, ...). The GUI views and the off-screen
renderer both draw these styles (see app/surface.py); the exporters turn them into vertex colors.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from app import coloring
from app.state import PairState, ViewMode

NEUTRAL_RGB = (205, 205, 200)
NAN_RGB = (150, 150, 150)
UNIT = "x100 of sqrt(area)"   # every distance on screen: d / sqrt(target area) x 100, said once per legend
ERROR_CLIM = (0.0, 25.0)
ERROR_CMAP = "YlOrRd"
DISAGREEMENT_CMAP = "viridis"
CONFIDENCE_CMAP = "inferno_r"
CONFIDENCE_MIN_HIGH = 10.0   # x100: the colour scale of the local confidence reaches at least this
CONFIDENCE_TITLE = f"Round trip or seam distance, {UNIT}"
NO_GROUND_TRUTH = "no ground truth"   # the legend entry of the grey vertices of the error and mirrored views
HEAT_METHOD = "heat-method approximation"   # the geodesic error's distances (they underestimate short ones)
LEGEND_INTERVALS = 5   # a colorbar's ticks: its range cut into this many equal steps
CHECKER_SQUARES = 12


@dataclass(frozen=True)
class Category:
    value: float
    label: str
    rgb: tuple[int, int, int]


FLIP_CATEGORIES = (
    Category(coloring.FLIPPED, "flipped", (220, 40, 50)),
    Category(coloring.DEGENERATE, "collapsed", (240, 200, 80)),
    Category(coloring.PRESERVED, "preserved", (150, 190, 225)),
)
MIRROR_CATEGORIES = (
    Category(0.0, "direct", (120, 170, 225)),
    Category(1.0, "mirrored", (225, 60, 60)),
)


@dataclass
class SurfaceStyle:
    """How to paint one mesh (user vertex numbering, n vertices, m faces).

    ``nan_label``: the legend entry of the NaN (grey) values, shown when set.
    Exactly one of: ``rgb`` (n,3) uint8 vertex colors; ``scalars`` (n,) per vertex or (m,) per face
    (``per_face``) shown through ``cmap``/``clim`` or, when ``categories`` is set, one flat color per
    category value; ``uv`` (n,2) texture coordinates into ``texture`` (h,w,3) uint8. None of them:
    the flat ``NEUTRAL_RGB``.
    """

    rgb: np.ndarray | None = None
    scalars: np.ndarray | None = None
    per_face: bool = False
    cmap: str = ERROR_CMAP
    clim: tuple[float, float] = ERROR_CLIM
    title: str = ""
    nan_label: str = ""
    categories: tuple[Category, ...] = ()
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None

    def colors(self, n_vertices: int, faces: np.ndarray) -> tuple[str, np.ndarray]:
        """('vertex', (n,3) uint8) or ('face', (m,3) uint8): the colors this style shows, for export."""
        if self.rgb is not None:
            return "vertex", self.rgb
        if self.uv is not None and self.texture is not None:
            return "vertex", sample_texture(self.texture, self.uv)
        if self.scalars is not None:
            rgb = self.categorical_rgb() if self.categories else scalar_rgb(self.scalars, self.cmap, self.clim)
            return ("face" if self.per_face else "vertex"), rgb
        return "vertex", np.tile(np.array(NEUTRAL_RGB, np.uint8), (n_vertices, 1))

    def categorical_rgb(self) -> np.ndarray:
        """Colors (len(scalars),3) uint8 of the category of each value; NAN_RGB where undefined."""
        rgb = np.tile(np.array(NAN_RGB, np.uint8), (len(self.scalars), 1))
        for category in self.categories:
            rgb[self.scalars == category.value] = category.rgb
        return rgb


@dataclass
class PairStyle:
    source: SurfaceStyle
    target: SurfaceStyle
    summary: str = ""
    metrics: dict[str, float] = field(default_factory=dict)


def sample_texture(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest texel (n,3) uint8 of an (h,w,3) image at texture coordinates uv (n,2), repeating."""
    height, width = texture.shape[:2]
    columns = np.floor(uv[:, 0] * width).astype(np.int64) % width
    rows = np.floor((1.0 - uv[:, 1]) * height).astype(np.int64) % height
    return texture[rows, columns, :3]


def scalar_rgb(values: np.ndarray, cmap: str, clim: tuple[float, float]) -> np.ndarray:
    """Colors (n,3) uint8 of values through a matplotlib colormap over clim; NAN_RGB for NaN."""
    import matplotlib

    low, high = clim
    normalized = np.clip((np.asarray(values, float) - low) / ((high - low) or 1.0), 0.0, 1.0)
    rgba = matplotlib.colormaps[cmap](np.nan_to_num(normalized))
    rgb = np.round(rgba[:, :3] * 255).astype(np.uint8)
    rgb[np.isnan(values)] = NAN_RGB
    return rgb


def nice_upper(value: float) -> float:
    """The smallest of 1, 2, 2.5, 5 x 10^k at or above `value` (> 0): a colorbar end whose LEGEND_INTERVALS
    steps are round numbers."""
    if not np.isfinite(value) or value <= 0:
        return 1.0
    power = 10.0 ** np.floor(np.log10(value))
    for step in (1.0, 2.0, 2.5, 5.0, 10.0):
        if step * power >= value * (1 - 1e-9):
            return float(step * power)
    return float(10.0 * power)


def tick_format(clim: tuple[float, float]) -> str:
    """printf format of the colorbar ticks of `clim` (LEGEND_INTERVALS steps): as few decimals as the steps need."""
    step = (clim[1] - clim[0]) / LEGEND_INTERVALS
    for decimals in range(4):
        if abs(step * 10 ** decimals - round(step * 10 ** decimals)) < 1e-6:
            return f"%.{decimals}f"
    return "%.3g"


def _error_title(state: PairState) -> str:
    kind = f"geodesic, {HEAT_METHOD}" if state.error_is_geodesic else "Euclidean"
    spread = ", spread from the nearest ground-truth point" if state.spread_errors else ""
    return f"Error ({kind}{spread}), {UNIT}"


def pair_style(state: PairState, mode: ViewMode | None = None) -> PairStyle:
    """Styles of the source and the target for `mode` (default: the state's effective mode)."""
    mode = state.effective_view_mode() if mode is None else ViewMode(mode)
    if mode not in state.available_modes():
        raise ValueError(f"'{mode.label}' is not available for what is loaded")
    metrics = _metrics(state)
    neutral = SurfaceStyle()
    if mode is ViewMode.COLOR:
        target_rgb = coloring.coordinate_colors(state.target_points)
        source = SurfaceStyle(rgb=coloring.transfer_through_map(target_rgb, state.source_to_target)) \
            if state.has_map else neutral
        style = PairStyle(source, SurfaceStyle(rgb=target_rgb))
    elif mode is ViewMode.TEXTURE:
        texture = coloring.checkerboard_image(squares=CHECKER_SQUARES)
        target_uv = coloring.planar_uv(state.target_points)
        source = SurfaceStyle(uv=coloring.transfer_through_map(target_uv, state.source_to_target),
                              texture=texture) if state.has_map else neutral
        style = PairStyle(source, SurfaceStyle(uv=target_uv, texture=texture))
    elif mode is ViewMode.ERROR:
        per_vertex = state.spread_error_values() if state.spread_errors else state.errors().per_vertex
        nan_label = NO_GROUND_TRUTH if np.isnan(per_vertex).any() else ""
        style = PairStyle(SurfaceStyle(scalars=100.0 * per_vertex, clim=ERROR_CLIM, title=_error_title(state),
                                       nan_label=nan_label), neutral)
    elif mode is ViewMode.FLIPS:
        style = PairStyle(SurfaceStyle(scalars=state.flips().face_state.astype(np.float64), per_face=True,
                                       categories=FLIP_CATEGORIES, title="Orientation"), neutral)
    elif mode is ViewMode.MIRROR:
        per_vertex = state.mirror().per_vertex
        style = PairStyle(SurfaceStyle(scalars=per_vertex, categories=MIRROR_CATEGORIES, title="Closer to",
                                       nan_label=NO_GROUND_TRUTH if np.isnan(per_vertex).any() else ""), neutral)
    elif mode is ViewMode.CONFIDENCE:
        distance = 100.0 * state.local_doubt()
        high = max(CONFIDENCE_MIN_HIGH, float(np.percentile(distance, 98))) if distance.size else CONFIDENCE_MIN_HIGH
        high = nice_upper(high)
        style = PairStyle(SurfaceStyle(scalars=distance, cmap=CONFIDENCE_CMAP, clim=(0.0, high),
                                       title=CONFIDENCE_TITLE), neutral)
    else:
        distance = 100.0 * state.disagreement()
        high = nice_upper(max(5.0, float(np.percentile(distance, 98))) if distance.size else 5.0)
        style = PairStyle(SurfaceStyle(scalars=distance, cmap=DISAGREEMENT_CMAP, clim=(0.0, high),
                                       title=f"C-only vs C+Q distance, {UNIT}"), neutral)
    style.metrics = metrics
    style.summary = summary_text(metrics)
    return style


def _metrics(state: PairState) -> dict[str, float]:
    metrics: dict[str, float] = {}
    if not state.has_map:
        return metrics
    errors = state.errors()
    if errors is not None:
        metrics["mean_error"] = errors.mean
        metrics["error_is_geodesic"] = float(state.error_is_geodesic)
    metrics["flipped_fraction"] = state.flips().flipped_fraction
    mirror = state.mirror()
    if mirror is not None:
        metrics["mirrored_fraction"] = mirror.mirrored_fraction
        metrics["mean_error_mirrored"] = mirror.mean_mirrored
    disagreement = state.disagreement()
    if disagreement is not None:
        metrics["mean_disagreement"] = float(disagreement.mean())
    return metrics


def summary_text(metrics: dict[str, float], separator: str = " | ") -> str:
    """The metrics as text, e.g. 'mean error 3.12 (x100, ...) | flipped area 0.8%' (one line by default)."""
    parts = []
    if "mean_error" in metrics:
        kind = f"geodesic / sqrt(area), {HEAT_METHOD}" if metrics.get("error_is_geodesic") else "Euclidean / sqrt(area)"
        parts.append(f"mean error {100 * metrics['mean_error']:.2f} (x100, {kind})")
    if "flipped_fraction" in metrics:
        parts.append(f"flipped area {100 * metrics['flipped_fraction']:.1f}%")
    if "mirrored_fraction" in metrics:
        parts.append(f"closer to mirrored gt {100 * metrics['mirrored_fraction']:.1f}% of vertices")
    if "mean_disagreement" in metrics:
        parts.append(f"C vs C+Q mean distance {100 * metrics['mean_disagreement']:.2f} (x100)")
    return separator.join(parts)


MIRRORED_FLIPPED_FRACTION = 0.5
"""A map whose orientation-reversed share of the source area is above this looks mirrored (the flip view)."""
UNRELIABLE_TEXT = "⚠ This map is probably wrong in places: place a few landmarks and Rematch"
MIRRORED_TEXT = ("⚠ This map looks mirrored (left and right swapped): place one landmark pair on a side-specific "
                 "point and Rematch")


@dataclass(frozen=True)
class Badge:
    """The warning shown beside a map: `text` (one line), `details` (tooltip), `mirrored` (a flip fix applies)."""

    text: str
    details: str
    mirrored: bool


def looks_mirrored(state: PairState) -> bool:
    """Whether the current map looks mirror-flipped: the matcher's orientation agreement is negative, or more than
    MIRRORED_FLIPPED_FRACTION of the source area is orientation-reversed (the flip view)."""
    if not state.has_map:
        return False
    orientation = getattr(state.confidence, "orientation", getattr(state.correspondence, "orientation", None))
    if orientation is not None and np.isfinite(orientation) and orientation < 0:
        return True
    return state.flips().flipped_fraction > MIRRORED_FLIPPED_FRACTION


def confidence_badge(state: PairState) -> Badge | None:
    """The warning for the current map, or None when nothing speaks against it: mirrored (`looks_mirrored`), or
    flagged unreliable by the matcher (``correspondence.confidence.reliable`` False; details: its reasons and
    summary)."""
    if not state.has_map:
        return None
    confidence = state.confidence
    lines = []
    if confidence is not None:
        lines.append(confidence.summary())
        lines += [f"- {reason}" for reason in confidence.reasons]
    if looks_mirrored(state):
        flipped = state.flips().flipped_fraction
        lines.append(f"orientation-reversed area {100 * flipped:.0f}% of the source (Show: Orientation flips)")
        lines.append("Fix: landmark mode (L), click a point that only one side has (the left front foot) on the "
                     "source, then the same point on the target, then Rematch (Ctrl+Shift+M).")
        return Badge(MIRRORED_TEXT, "\n".join(lines), True)
    if confidence is not None and not confidence.reliable:
        lines.append("Place landmark pairs where the map is wrong (Show: Local confidence marks where the round "
                     "trip lands far and where the map tears the surface), then Rematch (Ctrl+Shift+M).")
        return Badge(UNRELIABLE_TEXT, "\n".join(lines), False)
    return None
