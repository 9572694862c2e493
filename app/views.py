"""One 3D view of a mesh: a pyvistaqt QtInteractor with a title, picking, markers and file drops.

Every VTK call here runs on the GUI thread. Vertex ids are user ids (the view draws ``mesh.to_display()``
with the oriented user-numbered triangles, see `app.surface.mesh_polydata`).
"""
from __future__ import annotations

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets
from pyvistaqt import QtInteractor

from app import surface
from app.cameras import up_frame
from app.modes import SurfaceStyle
from app.state import Side, user_faces

# A left click picks when the mouse moved at most this many pixels between press and release (else it rotated).
CLICK_SLOP_PIXELS = 3
# A left press this close (pixels) to a drag handle (a landmark in landmark mode) grabs it instead of rotating.
HANDLE_RADIUS_PIXELS = 8
EMPTY_TITLE = "{side}: drop a mesh here or use File > Open"
FIRST_RUN_HINT = "Open two meshes or drag them here, then Match"


class _DropInteractor(QtInteractor):
    """QtInteractor whose file drops are reported through `files_dropped` instead of being read by pyvista."""

    files_dropped = QtCore.Signal(list)

    def dragEnterEvent(self, event: QtGui.QDragEnterEvent) -> None:  # noqa: N802 (Qt override)
        if any(url.isLocalFile() for url in event.mimeData().urls()):
            event.acceptProposedAction()
        else:
            event.ignore()

    def dragMoveEvent(self, event: QtGui.QDragMoveEvent) -> None:  # noqa: N802 (Qt override)
        event.acceptProposedAction()

    def dropEvent(self, event: QtGui.QDropEvent) -> None:  # noqa: N802 (Qt override)
        paths = [url.toLocalFile() for url in event.mimeData().urls() if url.isLocalFile()]
        if paths:
            event.acceptProposedAction()
            self.files_dropped.emit(paths)


class MeshView(QtWidgets.QFrame):
    """3D view of one side of the pair, titled in the view (so screenshots carry the title).

    Signals: ``picked(int)`` user vertex id clicked (left click without drag, right click or 'p');
    ``files_dropped(list[str])`` local files dropped on the view; ``handle_clicked(int)`` a drag handle's vertex
    clicked; ``handle_dragged(int, int)`` a handle dragged from its vertex to the vertex under the release
    (`set_drag_handles`).
    """

    picked = QtCore.Signal(int)
    files_dropped = QtCore.Signal(list)
    handle_clicked = QtCore.Signal(int)
    handle_dragged = QtCore.Signal(int, int)

    def __init__(self, side: Side, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        self.side = Side(side)
        self.setFrameShape(QtWidgets.QFrame.Shape.StyledPanel)
        self.plotter = _DropInteractor(self, auto_update=False)   # redraw on demand, not 5 times a second
        self.plotter.files_dropped.connect(self.files_dropped)
        self.plotter.setAcceptDrops(True)
        layout = QtWidgets.QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.setSpacing(0)
        layout.addWidget(self.plotter.interactor, stretch=1)
        surface.prepare_plotter(self.plotter)
        self.fitted_distance = 1.0   # the camera's distance after the last fit
        self.markers = surface.PickMarkers(self.plotter)
        self.landmark_markers = surface.LandmarkMarkers(self.plotter)
        self.title = ""
        self.up_axis = "+Y"
        self._set_title(EMPTY_TITLE.format(side=self.side.value.capitalize()))
        self._hint = self.plotter.add_text(FIRST_RUN_HINT, position=(0.5, 0.5), viewport=True, font_size=12,
                                           color="#505050", name="first_run_hint", render=False)
        self._hint.GetTextProperty().SetJustificationToCentered()
        self._hint.GetTextProperty().SetVerticalJustificationToCentered()
        self._geometry = None
        self._faces: np.ndarray | None = None
        self._press_position: tuple[int, int] | None = None
        for key in ("q", "C"):   # pyvista's close and cell-picking keys would break the view
            self.plotter.clear_events_for_key(key)
        self.plotter.enable_point_picking(callback=self._on_vtk_pick, use_picker=True, picker="cell",
                                          show_message=False, show_point=False, left_clicking=False,
                                          tolerance=0.005)
        # While a button is down the style holds the interactor's event focus, so the release is observed on the
        # style, around pyvista's own handler (priority 0): the click is picked before the style ends its
        # rotation with a synchronous render of this view, and that render is not repeated (see `render`).
        self._drag_handles: list[int] = []
        self._own_picker = None
        self._dragging: int | None = None
        self._press_tag = self.plotter.iren.interactor.AddObserver("LeftButtonPressEvent", self._on_left_press, 1.0)
        style = self.plotter.iren.interactor.GetInteractorStyle()
        style.AddObserver("LeftButtonReleaseEvent", self._on_left_release, 1.0)
        style.AddObserver("LeftButtonReleaseEvent", self._after_left_release, -1.0)
        self._style_renders_next = False

    # ------------------------------------------------------------------ content

    def _set_title(self, text: str) -> None:
        self.title = text
        self.plotter.add_text(text, position="upper_left", font_size=9, color="#303030", name="title",
                              render=False)

    def set_mesh(self, mesh, up_axis: str = "+Y") -> None:
        """Show a new mesh (neutral color) and fit the camera with `up_axis` up ('+Y', '-Y', '+Z', '-Z'); None
        empties the view. Call `render()` after."""
        self.up_axis = up_axis
        self.plotter.remove_actor(surface.SURFACE_ACTOR, render=False)
        self.markers.remove()
        self.landmark_markers.remove()
        surface.remove_scalar_bars(self.plotter)
        side = self.side.value.capitalize()
        self._hint.SetVisibility(mesh is None)
        if mesh is None:
            self._geometry = self._faces = None
            self._set_title(EMPTY_TITLE.format(side=side))
            return
        self._geometry = surface.mesh_polydata(mesh)
        self._faces = user_faces(mesh)
        self._set_title(f"{side}: {mesh.name}  ({len(mesh.input_vertices)} vertices)")
        self.show_style(SurfaceStyle())
        self.fit_camera()

    @property
    def mesh_bounds(self) -> tuple[float, ...] | None:
        """(x0, x1, y0, y1, z0, z1) of the mesh shown (None when empty): what a camera fit frames."""
        return None if self._geometry is None else tuple(self._geometry.bounds)

    def fit_camera(self, bounds=None) -> None:
        """Three-quarter view with this view's up axis, framing `bounds` (default: the mesh) fully; remembers the
        fitted distance (`CameraLink` zooms the views alike relative to it). Draws nothing."""
        surface.three_quarter_view(self.plotter, self.up_axis, bounds if bounds is not None else self.mesh_bounds)
        self.fitted_distance = self.plotter.camera.distance

    @property
    def frame(self) -> np.ndarray:
        """(3, 3) world -> up-axis frame of this view (`app.cameras.up_frame`)."""
        return up_frame(self.up_axis)

    def aim_like(self, other: "MeshView") -> None:
        """Turn this view's camera as `other`'s is turned, relative to each view's up axis (the same view direction
        and up when the axes agree; turned with the axis where they differ), about this mesh's own centre, zoomed
        like `other` relative to each one's fit (a small and a large mesh both stay framed). Draws nothing."""
        if self._geometry is None:
            return
        camera, theirs = self.plotter.camera, other.plotter.camera
        turn = self.frame.T @ other.frame   # other's world coordinates -> this view's world coordinates
        direction = np.asarray(theirs.position) - np.asarray(theirs.focal_point)
        direction /= np.linalg.norm(direction)
        up = turn @ np.asarray(theirs.up)
        direction = turn @ direction
        zoom = theirs.distance / other.fitted_distance
        focal = np.asarray(camera.focal_point)
        camera.position = tuple(focal + direction * self.fitted_distance * zoom)
        camera.up = tuple(up)
        self.plotter.renderer.reset_camera_clipping_range()

    @property
    def hint_visible(self) -> bool:
        """Whether the first-run hint (`FIRST_RUN_HINT`, centred in an empty view) is shown."""
        return bool(self._hint.GetVisibility())

    @property
    def has_mesh(self) -> bool:
        return self._geometry is not None

    def show_style(self, style: SurfaceStyle) -> None:
        """Repaint the mesh (call `render()` after)."""
        if self._geometry is not None:
            surface.draw_surface(self.plotter, self._geometry, style)

    def render(self) -> None:
        """Schedule one redraw: Qt merges requests, so several changes in one event cost a single frame.
        Nothing to schedule while a click is being handled: the style's closing render draws the change."""
        if not self._style_renders_next:
            self.plotter.interactor.update()

    def render_now(self) -> None:
        """Draw the view synchronously (GUI thread)."""
        self.plotter.ren_win.Render()

    @property
    def display_points(self) -> np.ndarray:
        """Drawn positions (n_input,3) of the user vertices."""
        return np.asarray(self._geometry.points, dtype=np.float64)

    @property
    def faces(self) -> np.ndarray:
        """Drawn triangles (m,3) in user vertex ids."""
        return self._faces

    def vertex_position(self, vertex: int) -> np.ndarray:
        """Display position (3,) of a user vertex."""
        return np.asarray(self._geometry.points[vertex], dtype=np.float64)

    def set_markers(self, vertices: list[int], labels: list[str], current: int | None) -> None:
        """Mark user vertices (negative ids are skipped) with their labels; `current` gets the pick color.
        Call `render()` after."""
        if self._geometry is None:
            return
        keep = [i for i, vertex in enumerate(vertices) if vertex >= 0]
        points = self._geometry.points[[vertices[i] for i in keep]] if keep else np.zeros((0, 3))
        current_point = None if current is None or current < 0 else self.vertex_position(current)
        self.markers.update(points, [labels[i] for i in keep], current_point, self.label_merge_radius)

    def set_landmarks(self, vertices: list[int], labels: list[str], colors: list[tuple[int, int, int]]) -> None:
        """Mark landmark vertices (user ids) with their labels and colours. Call `render()` after."""
        if self._geometry is None:
            return
        points = self._geometry.points[list(vertices)] if vertices else np.zeros((0, 3))
        self.landmark_markers.update(points, labels, colors, self.label_merge_radius)

    @property
    def label_merge_radius(self) -> float:
        """Markers closer than this (display units) share a label: `surface.LABEL_MERGE_FRACTION` of the diagonal."""
        if self._geometry is None:
            return 0.0
        box = np.asarray(self._geometry.bounds).reshape(3, 2)
        return surface.LABEL_MERGE_FRACTION * float(np.linalg.norm(box[:, 1] - box[:, 0]))

    def shown_labels(self, kind: str = "picks") -> list[str]:
        """The label texts drawn for the 'picks' or the 'landmarks' (one per group of near markers)."""
        return (self.markers if kind == "picks" else self.landmark_markers).label_texts()

    def landmark_points(self) -> np.ndarray:
        """Points (k,3) of the landmark markers shown (empty when none)."""
        return self.landmark_markers.points()

    def marker_points(self, name: str = "current_pick") -> np.ndarray:
        """Points (k,3) shown by a marker ('current_pick' or 'picks'); empty when none is shown."""
        return self.markers.points(name)

    def screen_position(self, vertex: int) -> QtCore.QPoint:
        """Widget pixel position (Qt coordinates, top-left origin) at which `vertex` is drawn."""
        renderer = self.plotter.renderer
        renderer.SetWorldPoint(*self.vertex_position(vertex), 1.0)
        renderer.WorldToDisplay()
        x, y, _ = renderer.GetDisplayPoint()
        ratio = self.plotter.interactor.devicePixelRatioF()
        height = self.plotter.ren_win.GetSize()[1]
        return QtCore.QPoint(round(x / ratio), round((height - 1 - y) / ratio))

    def screenshot(self, anti_aliased: bool = True, scale: int = 1) -> np.ndarray:
        """Current rendering (h,w,3) uint8, `scale` times the view's size (drawn again that large, colour bars and
        labels included), smoothed with FXAA unless `anti_aliased` is False."""
        if anti_aliased:
            self.plotter.enable_anti_aliasing("fxaa")
        try:
            self.render_now()
            return np.asarray(self.plotter.screenshot(None, return_img=True, scale=int(scale) if scale > 1 else None))
        finally:
            if anti_aliased:
                self.plotter.disable_anti_aliasing()
                self.render()

    def close_view(self) -> None:
        self.plotter.close()

    # ------------------------------------------------------------------ picking

    def set_drag_handles(self, vertices: list[int]) -> None:
        """User vertices that a left press grabs (within HANDLE_RADIUS_PIXELS) instead of rotating the view: a
        release elsewhere reports ``handle_dragged(vertex, new_vertex)``, one in place ``handle_clicked(vertex)``."""
        self._drag_handles = [int(vertex) for vertex in vertices if vertex >= 0]

    def _handle_at(self, x: int, y: int) -> int | None:
        """The drag handle drawn nearest to the VTK display position (x, y), if within HANDLE_RADIUS_PIXELS."""
        if not self._drag_handles or self._geometry is None:
            return None
        ratio = self.plotter.interactor.devicePixelRatioF()
        height = self.plotter.ren_win.GetSize()[1]
        best, best_distance = None, HANDLE_RADIUS_PIXELS * ratio
        for vertex in self._drag_handles:
            position = self.screen_position(vertex)
            distance = np.hypot(position.x() * ratio - x, (height - 1 - position.y() * ratio) - y)
            if distance <= best_distance:
                best, best_distance = vertex, distance
        return best

    def _on_left_press(self, caller, _event) -> None:
        self._press_position = tuple(self.plotter.iren.interactor.GetEventPosition())
        self._dragging = self._handle_at(*self._press_position)
        if self._dragging is not None:   # the style does not see this press: no rotation starts
            caller.GetCommand(self._press_tag).SetAbortFlag(1)

    def _on_left_release(self, _caller, _event) -> None:
        start, self._press_position = self._press_position, None
        x, y = self.plotter.iren.interactor.GetEventPosition()
        handle, self._dragging = self._dragging, None
        if handle is not None and start is not None:
            if max(abs(x - start[0]), abs(y - start[1])) <= CLICK_SLOP_PIXELS:
                self.handle_clicked.emit(handle)
                return
            vertex = self.vertex_at(x, y)
            if vertex >= 0 and vertex != handle:
                self.handle_dragged.emit(handle, vertex)
            return
        if start is None or max(abs(x - start[0]), abs(y - start[1])) > CLICK_SLOP_PIXELS:
            return
        # a style still rotating/panning renders this view synchronously once the release reaches it
        self._style_renders_next = self.plotter.iren.interactor.GetInteractorStyle().GetState() != 0
        self.plotter.iren.picker.Pick(x, y, 0, self.plotter.renderer)

    def _after_left_release(self, _caller, _event) -> None:
        self._style_renders_next = False

    def _on_vtk_pick(self, _point, picker) -> None:
        vertex = self._vertex_from_picker(picker)
        if vertex >= 0:
            self.picked.emit(vertex)

    def vertex_at(self, x: float, y: float) -> int:
        """The user vertex drawn at VTK display position (x, y) (origin bottom-left, device pixels), -1 for none;
        a picker of its own, so nothing is reported through ``picked``."""
        from vtkmodules.vtkRenderingCore import vtkCellPicker

        if self._own_picker is None:
            self._own_picker = vtkCellPicker()
            self._own_picker.SetTolerance(0.005)
        self._own_picker.Pick(x, y, 0, self.plotter.renderer)
        return self._vertex_from_picker(self._own_picker)

    def _vertex_from_picker(self, picker) -> int:
        """The corner of the picked triangle nearest to the pick position, or -1 when nothing was hit."""
        if self._geometry is None or picker.GetCellId() < 0 or picker.GetActor() is None:
            return -1
        if picker.GetActor() is not self.plotter.actors.get(surface.SURFACE_ACTOR):
            return -1
        corners = self._faces[picker.GetCellId()]
        hit = np.asarray(picker.GetPickPosition())
        distances = np.linalg.norm(self._geometry.points[corners] - hit, axis=1)
        return int(corners[int(np.argmin(distances))])


class CameraLink:
    """Two views whose cameras turn together when linked: rotating one turns the other the same way relative to its
    own mesh (view direction and up, in each view's frame, `MeshView.aim_like`) and zooms it by the same factor of
    its own fit; each keeps its own centre and distance, so meshes of different sizes and places both stay framed.
    Panning stays per view."""

    def __init__(self, first: MeshView, second: MeshView) -> None:
        self.first, self.second = first, second
        self.linked = False
        self._observers: list[tuple[object, int]] = []

    def set_linked(self, linked: bool) -> None:
        """Link (the second view turned like the first at once) or unlink the cameras."""
        for style, tag in self._observers:
            style.RemoveObserver(tag)
        self._observers = []
        if linked:
            for this, other in ((self.first, self.second), (self.second, self.first)):
                style = this.plotter.iren.interactor.GetInteractorStyle()
                for event in ("InteractionEvent", "EndInteractionEvent"):
                    tag = style.AddObserver(event, lambda _caller, _event, this=this, other=other:
                                            self.follow(this, other))
                    self._observers.append((style, tag))
            self.follow(self.first, self.second)
        self.linked = linked

    def follow(self, leader: MeshView, follower: MeshView) -> None:
        """Turn `follower` like `leader` and schedule its redraw."""
        if follower.has_mesh and leader.has_mesh:
            follower.aim_like(leader)
            follower.render()
