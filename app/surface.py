"""Drawing a styled mesh and pick markers into a pyvista plotter (no Qt: shared by the GUI views and the
off-screen ``render`` command).

Meshes are drawn in the user vertex numbering (``mesh.to_display()`` positions, ``mesh.input_faces``), so a
picked point id is a user vertex id.
"""
from __future__ import annotations

import itertools

import numpy as np
import pyvista as pv

from app.coloring import vertex_normals
from app.modes import LEGEND_INTERVALS, NAN_RGB, NEUTRAL_RGB, SurfaceStyle, tick_format
from app.state import user_faces

SURFACE_ACTOR = "surface"
BACKGROUND_TOP = (0.97, 0.97, 0.98)
BACKGROUND_BOTTOM = (0.78, 0.81, 0.86)
PICK_COLOR = "#ff1fa0"
EARLIER_PICK_COLOR = "#ffffff"
PICK_POINT_SIZE = 18
EARLIER_PICK_POINT_SIZE = 12


def mesh_polydata(mesh) -> pv.PolyData:
    """PolyData of a matcher Mesh in its user numbering: points (n_input,3) = ``mesh.to_display()``, cells =
    the oriented repaired triangles in user ids (`app.state.user_faces`, the faces per-face styles refer to), and
    its area-weighted unit point normals (n_input, 3) as the active normals, computed here once per mesh: drawn
    with them, the smooth shading skips VTK's normals filter, whose consistency pass took 4.4 s of each draw of a
    1M-vertex mesh (the faces are consistently oriented already)."""
    points, faces = np.asarray(mesh.to_display(), dtype=np.float64), user_faces(mesh)
    geometry = pv.PolyData.from_regular_faces(points, faces)
    geometry.point_data.active_normals = vertex_normals(points, faces)
    return geometry


def _rgb_float(rgb) -> tuple[float, float, float]:
    return tuple(channel / 255.0 for channel in rgb)


def _hex(rgb) -> str:
    return "#{:02x}{:02x}{:02x}".format(*rgb)


def prepare_plotter(plotter, anti_aliasing: str | None = None) -> None:
    """Background and optional anti-aliasing ('fxaa', or 'ssaa' which off-screen EGL needs). Interactive
    views go without: it doubles the cost of a frame under software OpenGL."""
    plotter.set_background(BACKGROUND_BOTTOM, top=BACKGROUND_TOP)
    if anti_aliasing:
        plotter.enable_anti_aliasing(anti_aliasing)


LEGEND_TITLE_ACTOR = "legend_title"
LEGEND_BAR = dict(position_x=0.15, position_y=0.075, width=0.7, height=0.085)
LEGEND_TITLE_Y = LEGEND_BAR["position_y"]   # the legend title in the slot VTK keeps for its own, under the ticks


def remove_scalar_bars(plotter) -> None:
    for title in list(plotter.scalar_bars.keys()):
        plotter.remove_scalar_bar(title, render=False)
    plotter.remove_actor(LEGEND_TITLE_ACTOR, render=False)


def draw_surface(plotter, geometry: pv.PolyData, style: SurfaceStyle):
    """(Re)draw `geometry` painted with `style` as the plotter's surface actor; returns the actor.

    Replaces the previous surface actor and scalar bar without moving the camera or rendering.
    """
    remove_scalar_bars(plotter)
    surface = pv.PolyData(geometry.points, geometry.faces)
    if geometry.point_data.active_normals is not None:
        surface.point_data.active_normals = geometry.point_data.active_normals
    options = dict(name=SURFACE_ACTOR, smooth_shading=True, specular=0.15, specular_power=20, ambient=0.12,
                   reset_camera=False, render=False, pickable=True, show_scalar_bar=False,
                   nan_color=_rgb_float(NAN_RGB))
    if style.rgb is not None:
        surface.point_data["colors"] = np.asarray(style.rgb, dtype=np.uint8)
        options.update(scalars="colors", rgb=True)
    elif style.uv is not None and style.texture is not None:
        surface.active_texture_coordinates = np.asarray(style.uv, dtype=np.float32)
        texture = pv.Texture(np.ascontiguousarray(style.texture))
        texture.repeat = True
        texture.interpolate = True
        options.update(texture=texture)
    elif style.scalars is not None:
        data = surface.cell_data if style.per_face else surface.point_data
        data["values"] = np.asarray(style.scalars, dtype=np.float64)
        bar = dict(title=style.title or " ", vertical=False, **LEGEND_BAR, color="black", title_font_size=13, label_font_size=11,
                   fmt=tick_format(style.clim), shadow=False, n_labels=LEGEND_INTERVALS + 1,
                   nan_annotation=bool(style.nan_label))
        options.update(scalars="values", preference="cell" if style.per_face else "point",
                       show_scalar_bar=True, scalar_bar_args=bar)
        if style.categories:
            values = [category.value for category in style.categories]
            options.update(cmap=[_hex(category.rgb) for category in style.categories], n_colors=len(values),
                           clim=(min(values), max(values)),
                           annotations={category.value: category.label for category in style.categories})
            bar.update(n_labels=0)
        else:
            options.update(cmap=style.cmap, clim=style.clim)
    else:
        options.update(color=_rgb_float(NEUTRAL_RGB))
    actor = plotter.add_mesh(surface, **options)
    for bar in plotter.scalar_bars.values():
        # VTK draws a horizontal bar's title on the side of its tick labels, where they collide: the ticks go
        # under the bar, the title is a text of its own under them
        bar.SetTextPositionToPrecedeScalarBar()
        bar.SetTitle(" ")
        if style.nan_label:
            bar.SetNanAnnotation(style.nan_label)
        title = plotter.add_text(style.title, position=(0.5, LEGEND_TITLE_Y), viewport=True, font_size=7, color="black", name=LEGEND_TITLE_ACTOR, render=False)
        title.GetTextProperty().SetJustificationToCentered()
        title.GetTextProperty().SetVerticalJustificationToBottom()
    return actor


LABEL_MERGE_FRACTION = 0.04
"""Markers closer than this fraction of the mesh's bounding-box diagonal share one label ('1, 4'): VTK's label
placement drops a label that overlaps another, so two near picks would otherwise show one number."""


def merged_labels(points: np.ndarray, labels: list[str], radius: float) -> tuple[np.ndarray, list[str]]:
    """Labels of points (k, 3) within `radius` of an earlier group's first point joined into that group's label
    (in order, ', '-separated): (group points (g, 3), group labels (g,)), every label kept."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    anchors: list[np.ndarray] = []
    groups: list[list[str]] = []
    for point, label in zip(points, labels):
        near = [index for index, anchor in enumerate(anchors) if np.linalg.norm(point - anchor) <= radius]
        if near:
            groups[near[0]].append(label)
        else:
            anchors.append(point)
            groups.append([label])
    return (np.array(anchors) if anchors else np.zeros((0, 3))), [", ".join(group) for group in groups]


class PickMarkers:
    """The pick markers of one plotter: earlier picks as white dots with their numbers, the current pick as
    a larger colored dot; not pickable. The actors are made once and their data replaced in place
    (adding actors through pyvista costs milliseconds each). Nothing here renders."""

    LABEL_ACTOR = "pick_labels"

    def __init__(self, plotter) -> None:
        self.plotter = plotter
        self.earlier = pv.PolyData(np.zeros((1, 3)))   # placeholder point until the first pick
        self.labels = pv.PolyData(np.zeros((1, 3)))    # one label per group of near picks (`merged_labels`)
        self.labels.point_data["label"] = np.array([" "])
        self.current = pv.PolyData(np.zeros((1, 3)))
        self._actors: dict[str, object] = {}

    def _create_actors(self) -> None:
        options = dict(render_points_as_spheres=True, pickable=False, reset_camera=False, render=False,
                       lighting=False)
        self._actors["picks"] = self.plotter.add_mesh(self.earlier, name="picks", color=EARLIER_PICK_COLOR,
                                                      point_size=EARLIER_PICK_POINT_SIZE, **options)
        self._actors["pick_labels"] = self.plotter.add_point_labels(
            self.labels, "label", name="pick_labels", font_size=13, point_size=1, show_points=False,
            shape_opacity=0.6, always_visible=True, justification_horizontal="left",
            justification_vertical="bottom", pickable=False, reset_camera=False, render=False,
            text_color="black", shape_color="white")
        self._actors["current_pick"] = self.plotter.add_mesh(self.current, name="current_pick", color=PICK_COLOR,
                                                             point_size=PICK_POINT_SIZE, **options)

    def update(self, points: np.ndarray, labels: list[str], current: np.ndarray | None,
               merge_radius: float = 0.0) -> None:
        """Earlier picks at points (k,3) labelled `labels` (k,), the current one at (3,) or None; labels of picks
        within `merge_radius` of each other are shown as one (`merged_labels`)."""
        if not self._actors:
            self._create_actors()
        if len(points):
            self.earlier.copy_from(pv.PolyData(np.asarray(points, dtype=np.float64)))
            anchors, texts = merged_labels(points, list(labels), merge_radius)
            replacement = pv.PolyData(anchors)
            replacement.point_data["label"] = np.array([f" {text}" for text in texts])
            self.labels.copy_from(replacement)
        if current is not None:
            self.current.copy_from(pv.PolyData(np.asarray(current, dtype=np.float64).reshape(1, 3)))
        for name in ("picks", "pick_labels"):
            self._actors[name].SetVisibility(bool(len(points)))
        self._actors["current_pick"].SetVisibility(current is not None)

    def label_texts(self) -> list[str]:
        """The label texts shown (one per group of near markers; empty when hidden)."""
        actor = self._actors.get(self.LABEL_ACTOR)
        if actor is None or not actor.GetVisibility():
            return []
        return [str(text).strip() for text in self.labels.point_data["label"]]

    def points(self, name: str) -> np.ndarray:
        """Shown points (k,3) of 'current_pick' or 'picks' (empty when hidden)."""
        actor = self._actors.get(name)
        if actor is None or not actor.GetVisibility():
            return np.zeros((0, 3))
        data = self.current if name == "current_pick" else self.earlier
        return np.asarray(data.points, dtype=np.float64)

    def remove(self) -> None:
        for name in self._actors:
            self.plotter.remove_actor(name, render=False)
        self._actors.clear()


LANDMARK_POINT_SIZE = 16


class LandmarkMarkers:
    """The landmark markers of one plotter: a dot in each landmark's colour with its label ('L3'), not pickable.
    As for `PickMarkers`, the actors are made once and their data replaced in place; nothing here renders."""

    LABEL_ACTOR = "landmark_labels"

    def __init__(self, plotter) -> None:
        self.plotter = plotter
        self.data = pv.PolyData(np.zeros((1, 3)))
        self.data.point_data["rgb"] = np.zeros((1, 3), dtype=np.uint8)
        self.labels = pv.PolyData(np.zeros((1, 3)))   # one label per group of near landmarks (`merged_labels`)
        self.labels.point_data["label"] = np.array([" "])
        self._actors: dict[str, object] = {}

    def _create_actors(self) -> None:
        self._actors["landmarks"] = self.plotter.add_mesh(
            self.data, name="landmarks", scalars="rgb", rgb=True, point_size=LANDMARK_POINT_SIZE,
            render_points_as_spheres=True, pickable=False, reset_camera=False, render=False, lighting=False,
            show_scalar_bar=False)
        self._actors["landmark_labels"] = self.plotter.add_point_labels(
            self.labels, "label", name="landmark_labels", font_size=13, point_size=1, show_points=False,
            shape_opacity=0.75, always_visible=True, justification_horizontal="right",
            justification_vertical="top", pickable=False, reset_camera=False, render=False, text_color="black",
            shape_color="white")

    def update(self, points: np.ndarray, labels: list[str], colors: list[tuple[int, int, int]],
               merge_radius: float = 0.0) -> None:
        """Landmarks at points (k,3) with labels (k,) and RGB colours (k,) 0-255; labels of landmarks within
        `merge_radius` of each other are shown as one (`merged_labels`)."""
        if not self._actors:
            self._create_actors()
        if len(points):
            replacement = pv.PolyData(np.asarray(points, dtype=np.float64))
            replacement.point_data["rgb"] = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
            replacement.point_data["label"] = np.array([f"{label} " for label in labels])
            self.data.copy_from(replacement)
            self.data.set_active_scalars("rgb")
            anchors, texts = merged_labels(points, list(labels), merge_radius)
            label_data = pv.PolyData(anchors)
            label_data.point_data["label"] = np.array([f"{text} " for text in texts])
            self.labels.copy_from(label_data)
        for actor in self._actors.values():
            actor.SetVisibility(bool(len(points)))

    def label_texts(self) -> list[str]:
        """The label texts shown (one per group of near markers; empty when hidden)."""
        actor = self._actors.get(self.LABEL_ACTOR)
        if actor is None or not actor.GetVisibility():
            return []
        return [str(text).strip() for text in self.labels.point_data["label"]]

    def points(self) -> np.ndarray:
        """Shown landmark points (k,3) (empty when hidden)."""
        actor = self._actors.get("landmarks")
        if actor is None or not actor.GetVisibility():
            return np.zeros((0, 3))
        return np.asarray(self.data.points, dtype=np.float64)

    def colors(self) -> np.ndarray:
        """RGB colours (k,3) uint8 of the shown landmarks."""
        return np.asarray(self.data.point_data["rgb"], dtype=np.uint8) if len(self.points()) else \
            np.zeros((0, 3), np.uint8)

    def remove(self) -> None:
        for name in self._actors:
            self.plotter.remove_actor(name, render=False)
        self._actors.clear()


VIEW_AZIMUTH_DEGREES = 35.0
VIEW_ELEVATION = 0.35
VIEW_ZOOM = 1.15   # closer than VTK's bounding-sphere fit, as far as the mesh's bounding box still fits


def three_quarter_view(plotter, up: str = "+Y", bounds=None) -> None:
    """Fit the camera to the scene (or to `bounds`, (x0, x1, y0, y1, z0, z1)) with `up` ('+Y', '-Y', '+Z', '-Z',
    `app.cameras`) pointing up, looking from a three-quarter angle at the broader horizontal side (the side of a
    quadruped, the front of a standing human). Draws nothing."""
    from app.cameras import up_vector

    up_direction = up_vector(up)
    up_index = int(np.argmax(np.abs(up_direction)))
    box = np.asarray(plotter.bounds if bounds is None else bounds, dtype=np.float64).reshape(3, 2)
    extents = box[:, 1] - box[:, 0]
    first, second = [index for index in range(3) if index != up_index]
    if extents[first] <= extents[second]:
        facing_index, across_index = first, second
    else:
        facing_index, across_index = second, first
    facing, across = np.eye(3)[facing_index], np.eye(3)[across_index]
    angle = np.radians(VIEW_AZIMUTH_DEGREES)
    direction = np.cos(angle) * facing + np.sin(angle) * across + VIEW_ELEVATION * up_direction
    aim(plotter, direction, up_direction, box)


def aim(plotter, direction: np.ndarray, up: np.ndarray, bounds) -> None:
    """Look along -`direction` (3,) (from the `direction` side) with `up` (3,) up, framing `bounds` (3, 2) as
    fully as `fit_zoom` allows. Draws nothing."""
    box = np.asarray(bounds, dtype=np.float64).reshape(3, 2)
    renderer = plotter.renderer   # (the plotter's own reset_camera always draws a frame: seconds on a big mesh)
    renderer.view_vector(tuple(np.asarray(direction, dtype=np.float64)), viewup=tuple(np.asarray(up, np.float64)),
                         render=False)
    renderer.reset_camera(render=False, bounds=tuple(box.ravel()))
    plotter.camera.zoom(fit_zoom(plotter.renderer, box))


def fit_zoom(renderer, box: np.ndarray, largest: float = VIEW_ZOOM, margin: float = 0.95) -> float:
    """The zoom (at most `largest`) after which the 8 corners of `box` (3,2) project inside `margin` of the view:
    VTK's fit frames the bounding sphere, whose margin a zoom may take back only where the box leaves it."""
    reach = 0.0
    for corner in itertools.product(*box):
        renderer.SetWorldPoint(*corner, 1.0)
        renderer.WorldToView()
        x, y, _ = renderer.GetViewPoint()
        reach = max(reach, abs(x), abs(y))
    return float(min(largest, margin / reach)) if reach > 0 else largest
