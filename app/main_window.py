"""The CorrView main window: two linked 3D views and the wiring between the state, the docks and the jobs.

The window is a thin layer over `app.state.PairState`: user actions change the state, state changes redraw
the views. Its parts live in their own modules: the match options dock (`app.options_dock`), the picks panel
(`app.picks_panel`), the landmarks panel with Rematch and the map history (`app.landmarks_panel`, over the model
`app.landmarks`), the recent files (`app.recent_files`), the background match and geodesic jobs (`app.jobs`) and
the file and export dialogs (`app.dialogs`). Every handler is wrapped (`app.errors.guarded`) so
that a bad file or a failing action becomes a message (status bar + non-blocking dialog) instead of an
exception; `install_excepthook` catches whatever slips through.
"""
from __future__ import annotations

import functools
import sys
import time
import traceback
from pathlib import Path

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from app import export, help_menu, map_cache
from app.cameras import UP_AXES, folder_key, guess_up_axis
from app.dialogs import (
    MESH_FILTER,
    OPEN_LANDMARKS_FILTER,
    OPEN_MAP_FILTER,
    SAVE_LANDMARKS_FILTER,
    VTS_FILTER,
    Exports,
    FileDialogs,
)
from app.errors import guarded, one_line
from app.jobs import MatchJob, TaskJob, landmarks_supported
from app.landmarks_panel import LandmarksPanel
from app.modes import confidence_badge, pair_style
from app.options_dock import OptionsDock
from app.picks_panel import PicksPanel
from app.recent_files import RecentFiles
from app.result_panel import ResultPanel, result_lines
from app.state import PairState, Side, ViewMode, compute_target_geodesics, file_kind, find_ground_truth_files
from app.views import CameraLink, MeshView
from app.worker import MatchWorker

APPLICATION_NAME = "CorrView"
BADGE_STYLE = "QLabel { background: #c62828; color: white; font-weight: bold; padding: 2px 8px; border-radius: 3px; }"


GEODESIC_AUTO_LIMIT = 20_000
"""Above this many target vertices a geodesic error left on from before (the settings, an earlier pair) is switched
back to Euclidean when the mesh opens: its heat-method distances take minutes there. Ticking the box again computes
them."""
FIRST_DRAW_POLL_MS, FIRST_DRAW_PATIENCE_MS = 20, 3000
"""How often `MainWindow.when_drawn` looks whether the window is on screen, and how long it waits at most."""
CACHED_MAP_LABEL = "Map of an earlier match"
PROGRESS_TICK_MS = 500
"""How often the progress text's seconds are brought up to date while a match runs."""


class MainWindow(QtWidgets.QMainWindow):
    """Signals: ``match_completed(object)`` after a match result was adopted (Correspondence);
    ``match_ended(str)`` when a match run stops: 'finished', 'failed', 'cancelled' or 'discarded'."""

    match_completed = QtCore.Signal(object)
    match_ended = QtCore.Signal(str)

    def __init__(self, settings: QtCore.QSettings | None = None, state: PairState | None = None) -> None:
        super().__init__()
        self.settings = settings or QtCore.QSettings(APPLICATION_NAME, APPLICATION_NAME)
        self.state = state or PairState()
        self.thread_pool = QtCore.QThreadPool.globalInstance()
        self.last_message: str = ""
        self.message_box: QtWidgets.QMessageBox | None = None
        self.help_window = None
        self._match_seconds: dict[int, tuple[object, float]] = {}   # id -> (Correspondence, seconds its match took)
        self._updating_mode_box = False
        self._display_note = ""   # a display option switched off by the last mesh opened (for its open message)

        self.setWindowTitle(APPLICATION_NAME)
        self.views = {Side.SOURCE: MeshView(Side.SOURCE), Side.TARGET: MeshView(Side.TARGET)}
        self.splitter = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        for side, view in self.views.items():
            self.splitter.addWidget(view)
            view.picked.connect(functools.partial(self._on_view_pick, side))
            view.files_dropped.connect(functools.partial(self._on_files_dropped, side))
            view.handle_clicked.connect(functools.partial(self._on_landmark_clicked, side))
            view.handle_dragged.connect(functools.partial(self._on_landmark_dragged, side))
        self.splitter.setChildrenCollapsible(False)
        self.setCentralWidget(self.splitter)

        self.dialogs = FileDialogs(self, self.settings)
        self.exports = Exports(self.state, self.dialogs, self.screenshot, self.report, self.report_error,
                               lambda: tuple(self.views[Side.SOURCE].plotter.ren_win.GetSize()))
        self.match_job = MatchJob(self.thread_pool, self)
        self.match_job.progress.connect(self._on_match_progress)
        self.match_job.finished.connect(self._on_match_finished)
        self.match_job.failed.connect(self._on_match_failed)
        self.match_job.cancelled.connect(self._on_match_cancelled)
        self.geodesic_job = TaskJob(self.thread_pool, self)
        self.geodesic_job.finished.connect(self._on_geodesics_ready)
        self.geodesic_job.failed.connect(self._on_geodesics_failed)

        self._build_actions()
        self._build_menus_and_toolbar()
        self._build_docks()
        self._build_status_bar()
        self.recent = RecentFiles(self.settings, self.recent_menu, self.open_recent)
        self.camera_link = CameraLink(self.views[Side.SOURCE], self.views[Side.TARGET])
        self._restore_settings()
        self.set_cameras_linked(_as_bool(self.settings.value("view/linked", True)))
        self.state.subscribe(self._on_state_changed)
        self._refresh_everything()

    # ================================================================== construction

    def _action(self, text: str, slot, shortcut: str | QtGui.QKeySequence | None = None, tip: str = "",
                checkable: bool = False) -> QtGui.QAction:
        action = QtGui.QAction(text, self)
        if shortcut:
            action.setShortcut(QtGui.QKeySequence(shortcut))
        action.setStatusTip(tip or text.replace("&", "").rstrip("."))
        action.setCheckable(checkable)
        # explicit arguments: Qt would otherwise guess them from the signature of the guarded wrapper
        if checkable:
            action.triggered.connect(lambda checked=False: slot(checked))
        else:
            action.triggered.connect(lambda _checked=False: slot())
        return action

    def _build_actions(self) -> None:
        style = self.style()
        icon = QtWidgets.QStyle.StandardPixmap
        self.open_source_action = self._action("Open &Source...", lambda: self.open_mesh_dialog(Side.SOURCE),
                                               "Ctrl+O", "Open the source mesh")
        self.open_source_action.setIcon(style.standardIcon(icon.SP_DialogOpenButton))
        self.open_target_action = self._action("Open &Target...", lambda: self.open_mesh_dialog(Side.TARGET),
                                               "Ctrl+Shift+O", "Open the target mesh")
        self.open_target_action.setIcon(style.standardIcon(icon.SP_DirOpenIcon))
        self.open_map_action = self._action("Open &Correspondence...", self.open_map_dialog, "Ctrl+L",
                                            "Open a point map (.txt .npy .mat .map)")
        self.open_gt_action = self._action("Open &Ground Truth...", self.open_ground_truth_dialog, "Ctrl+G",
                                           "Open the .vts files of the source and of the target")
        self.open_sym_action = self._action("Open &Mirrored Ground Truth...", self.open_symmetric_dialog, None,
                                            "Open the source's .sym.vts")
        self.swap_action = self._action("S&wap Source and Target", self.swap_sides, "Ctrl+Shift+W",
                                        "Exchange the meshes, with the map, ground truth and landmarks turned around")
        self.export_map_action = self._action("Export &Correspondence...", self.exports.map_dialog, "Ctrl+E")
        self.export_landmarks_action = self._action("Export &Landmarks...", self.exports.landmarks_dialog)
        self.export_screenshot_action = self._action("Export Screens&hot...", self.exports.screenshot_dialog,
                                                     "Ctrl+Shift+S", "Save both views side by side as PNG")
        self.export_ply_action = self._action("Export Colored Meshes (&PLY)...", self.exports.ply_dialog)
        self.export_obj_action = self._action("Export Textured &OBJ Pair...", self.exports.obj_dialog)
        self.quit_action = self._action("&Quit", self.close, QtGui.QKeySequence.StandardKey.Quit)
        self.match_action = self._action("&Match", self.start_match, "Ctrl+M", "Compute the correspondence")
        self.match_action.setIcon(style.standardIcon(icon.SP_MediaPlay))
        self.cancel_action = self._action("&Cancel Match", self.cancel_match, "Esc", "Stop the running match")
        self.link_action = self._action("&Link Cameras", self.set_cameras_linked, "Ctrl+K",
                                        "Move both views together", checkable=True)
        self.reset_view_action = self._action("&Reset View", self.reset_view, "Ctrl+R", "Fit both meshes")
        self.spread_errors_action = self._action(
            "Spread Sparse Ground-Truth &Errors", self.set_spread_errors, None,
            "Error view: colour each vertex without ground truth by its nearest ground-truth point's error (else grey)",
            checkable=True)
        self.reset_view_action.setIcon(style.standardIcon(icon.SP_BrowserReload))
        self.undo_pick_action = self._action("&Undo Pick", self.undo_edit, QtGui.QKeySequence.StandardKey.Undo,
                                             "Undo the last pick (in landmark mode: the last landmark edit)")
        self.clear_picks_action = self._action("C&lear Picks", self.clear_picks)

        self.landmark_mode_action = self._action("&Landmark Mode", self.set_landmark_mode, "L",
                                                 "Clicks place landmark pairs: a vertex on one mesh, then its partner "
                                                 "on the other", checkable=True)
        self.rematch_action = self._action("&Rematch with Landmarks", self.rematch, "Ctrl+Shift+M",
                                           "Match again, held by the landmark pairs (the previous map stays in the "
                                           "history)")
        self.rematch_action.setIcon(style.standardIcon(icon.SP_BrowserReload))
        self.undo_map_action = self._action("Undo Re&match", self.undo_map, "Ctrl+Alt+Z",
                                            "Show the previous map of this pair again")
        self.redo_map_action = self._action("Redo Rematc&h", self.redo_map, "Ctrl+Alt+Shift+Z",
                                            "Show the next map of this pair again")
        self.move_landmark_action = self._action("&Move", self.move_landmark, None,
                                                 "The next click moves the selected landmark's end on that mesh")
        self.delete_landmark_action = self._action("&Delete", self.delete_landmark, "Del",
                                                   "Delete the selected landmark")
        self.undo_landmark_action = self._action("Undo", self.undo_landmark, None, "Undo the last landmark edit")
        self.redo_landmark_action = self._action("Redo", self.redo_landmark, None, "Redo the landmark edit undone")
        self.clear_landmarks_action = self._action("Clear Landmarks", self.clear_landmarks)
        self.load_landmarks_action = self._action("&Open Landmarks...", self.open_landmarks_dialog, None,
                                                  "Open a landmark file (.txt: source_vertex target_vertex per line)")
        self.save_landmarks_action = self._action("&Save Landmarks...", self.save_landmarks_dialog, None,
                                                  "Save the landmark pairs (.txt)")
        self.suggest_landmark_action = self._action(
            "Su&ggest Next Landmark", self.suggest_landmark, "Shift+L",
            "Start a landmark where the map is least trustworthy (the round trip lands farthest); click its partner")
        self.help_action = self._action("CorrView &Help", self.show_help, "F1",
                                        "What to do, the view modes and the mouse (F1)")
        self.shortcuts_action = self._action("&Keyboard Shortcuts", self.show_shortcuts, None,
                                             "Every key of the window's actions")
        self.about_action = self._action("&About CorrView", self.show_about, None,
                                         "Version, model weights checksum, license")
        self.fix_flip_action = self._action("&Fix Mirrored Map...", self.fix_mirrored_map, None,
                                            "A mirrored map is fixed by one landmark pair on a side-specific point "
                                            "and Rematch")

    def _build_menus_and_toolbar(self) -> None:
        menu_bar = self.menuBar()
        file_menu = menu_bar.addMenu("&File")
        for action in (self.open_source_action, self.open_target_action, self.open_map_action,
                       self.open_gt_action, self.open_sym_action):
            file_menu.addAction(action)
        file_menu.addAction(self.swap_action)
        self.recent_menu = file_menu.addMenu("Open &Recent")
        file_menu.addSeparator()
        for action in (self.export_map_action, self.export_landmarks_action, self.export_screenshot_action,
                       self.export_ply_action, self.export_obj_action):
            file_menu.addAction(action)
        file_menu.addSeparator()
        file_menu.addAction(self.quit_action)
        self.match_menu = menu_bar.addMenu("&Match")
        self.match_menu.addAction(self.match_action)
        self.match_menu.addAction(self.cancel_action)
        self.view_menu = menu_bar.addMenu("&View")
        self.view_menu.addAction(self.link_action)
        self.view_menu.addAction(self.reset_view_action)
        self.up_axis_menu = self.view_menu.addMenu("&Up Axis")
        self.up_axis_group = QtGui.QActionGroup(self)
        self.up_axis_actions: dict[str, QtGui.QAction] = {}
        for axis, text in (("auto", "&Automatic (guessed per mesh)"), *((axis, axis) for axis in UP_AXES)):
            action = self._action(text, functools.partial(self.set_up_axis, axis), None,
                                  "Which way is up in both views, remembered for the meshes' folders" if axis != "auto"
                                  else "Guess which way is up for each mesh (and forget the folders' choices)",
                                  checkable=True)
            self.up_axis_group.addAction(action)
            self.up_axis_menu.addAction(action)
            self.up_axis_actions[axis] = action
        self.up_axis_actions["auto"].setChecked(True)
        self.view_menu.addAction(self.spread_errors_action)
        self.view_menu.addSeparator()
        self.picks_menu = menu_bar.addMenu("&Picks")
        self.picks_menu.addAction(self.undo_pick_action)
        self.picks_menu.addAction(self.clear_picks_action)
        self.picks_menu.addAction(self.export_landmarks_action)
        self.landmarks_menu = menu_bar.addMenu("&Landmarks")
        for action in (self.landmark_mode_action, self.suggest_landmark_action, self.rematch_action,
                       self.fix_flip_action, None,
                       self.move_landmark_action, self.delete_landmark_action, self.undo_landmark_action,
                       self.redo_landmark_action, self.clear_landmarks_action, None, self.undo_map_action,
                       self.redo_map_action, None, self.load_landmarks_action, self.save_landmarks_action):
            if action is None:
                self.landmarks_menu.addSeparator()
            else:
                self.landmarks_menu.addAction(action)
        self.help_menu = menu_bar.addMenu("&Help")
        for action in (self.help_action, self.shortcuts_action, self.about_action):
            self.help_menu.addAction(action)
        self.addAction(self.help_action)   # F1 from anywhere in the window, the menu closed

        toolbar = self.addToolBar("Main")
        toolbar.setObjectName("main_toolbar")
        toolbar.setToolButtonStyle(QtCore.Qt.ToolButtonStyle.ToolButtonTextBesideIcon)
        for action in (self.open_source_action, self.open_target_action, self.open_map_action, self.open_gt_action):
            toolbar.addAction(action)
        toolbar.addSeparator()
        toolbar.addAction(self.match_action)
        toolbar.addAction(self.landmark_mode_action)
        toolbar.addAction(self.rematch_action)
        toolbar.addSeparator()
        toolbar.addWidget(QtWidgets.QLabel(" Show: "))
        self.mode_box = QtWidgets.QComboBox()
        self.mode_box.setObjectName("mode_box")
        for mode in ViewMode:
            self.mode_box.addItem(mode.label, mode)
        self.mode_box.currentIndexChanged.connect(self._on_mode_box_changed)
        toolbar.addWidget(self.mode_box)
        toolbar.addSeparator()
        for action in (self.link_action, self.reset_view_action, self.export_screenshot_action):
            toolbar.addAction(action)
        self.toolbar = toolbar

    def _build_docks(self) -> None:
        self.options_dock = OptionsDock(self)
        self.options_dock.match_requested.connect(self.start_match)
        self.options_dock.geodesic_error_toggled.connect(self.set_geodesic_error)
        self.picks_dock = PicksPanel(self)
        self.picks_dock.undo_requested.connect(self.undo_pick)
        self.picks_dock.clear_requested.connect(self.clear_picks)
        self.picks_dock.export_requested.connect(self.exports.landmarks_dialog)
        self.picks_dock.accept_requested.connect(self.accept_pick)
        self.picks_dock.partner_requested.connect(self.set_partner_of_pick)
        self.picks_dock.pick_selected.connect(self.show_pick)
        self.landmarks_dock = LandmarksPanel({
            "mode": self.landmark_mode_action, "suggest": self.suggest_landmark_action,
            "rematch": self.rematch_action, "move": self.move_landmark_action,
            "delete": self.delete_landmark_action, "undo": self.undo_landmark_action,
            "redo": self.redo_landmark_action, "load": self.load_landmarks_action,
            "save": self.save_landmarks_action, "undo_map": self.undo_map_action, "redo_map": self.redo_map_action,
        }, self)
        self.landmarks_dock.landmark_selected.connect(self.select_landmark)
        self.landmarks_dock.map_chosen.connect(self.restore_map)
        self.result_dock = ResultPanel(self)
        for dock in (self.options_dock, self.picks_dock, self.landmarks_dock, self.result_dock):
            area = "Bottom" if dock is self.result_dock else "Left"   # the result's lines are long: under the views
            self.addDockWidget(getattr(QtCore.Qt.DockWidgetArea, f"{area}DockWidgetArea"), dock)
            self.view_menu.addAction(dock.toggleViewAction())
        self.resizeDocks([self.result_dock], [130], QtCore.Qt.Orientation.Vertical)
        # the widgets the tests and scripts drive, under their long-standing names
        widgets = self.options_dock.widgets
        self.features_box, self.recovery_box, self.refine_box = (widgets[name] for name in
                                                                 ("features", "recovery", "refine"))
        self.adapt_box, self.compare_box = widgets["adapt_steps"], widgets["compare_c_only"]
        self.wks_check_box, self.fuse_box, self.fast_box = (widgets[name] for name in ("wks_check", "fuse", "fast"))
        self.match_button, self.geodesic_box = self.options_dock.match_button, self.options_dock.geodesic_box
        self.info_label, self.pick_list = self.picks_dock.info_label, self.picks_dock.pick_list

    def _build_status_bar(self) -> None:
        bar = self.statusBar()
        # the status stays until the state changes (no timeout); hover texts cover it only while hovering
        self.status_label = QtWidgets.QLabel("")
        self.status_label.setObjectName("status_label")
        self.status_label.setSizePolicy(QtWidgets.QSizePolicy.Policy.Ignored, QtWidgets.QSizePolicy.Policy.Preferred)
        bar.addWidget(self.status_label, 1)
        self.confidence_badge = QtWidgets.QLabel("")
        self.confidence_badge.setObjectName("confidence_badge")
        self.confidence_badge.setStyleSheet(BADGE_STYLE)
        self.confidence_badge.hide()
        bar.addPermanentWidget(self.confidence_badge)
        self.metrics_label = QtWidgets.QLabel("")
        self.metrics_label.setObjectName("metrics_label")
        self.progress_bar = QtWidgets.QProgressBar()
        self.progress_bar.setRange(0, 1000)
        self.progress_bar.setMaximumWidth(520)
        self.progress_bar.setMinimumWidth(360)
        self.progress_bar.setFormat("%p%")
        # the seconds in the stage and in all, against the estimate, tick on while a long stage runs
        self.progress_timer = QtCore.QTimer(self)
        self.progress_timer.setInterval(PROGRESS_TICK_MS)
        self.progress_timer.timeout.connect(self._tick_progress)
        self.cancel_button = QtWidgets.QPushButton("Cancel")
        self.cancel_button.clicked.connect(self.cancel_match)
        # status and metrics share the bar's width (each cut short where needed, whole in its tooltip; the metrics
        # are also in the Result panel) instead of the metrics pushing the status out of sight
        self.metrics_label.setSizePolicy(QtWidgets.QSizePolicy.Policy.Ignored, QtWidgets.QSizePolicy.Policy.Preferred)
        bar.addPermanentWidget(self.metrics_label, 1)
        bar.addPermanentWidget(self.progress_bar)
        bar.addPermanentWidget(self.cancel_button)
        self.progress_bar.hide()
        self.cancel_button.hide()

    # ================================================================== settings

    def _restore_settings(self) -> None:
        geometry = self.settings.value("window/geometry")
        if geometry is not None:
            self.restoreGeometry(geometry)
        else:
            self.resize(1280, 760)
        window_state = self.settings.value("window/state")
        if window_state is not None:
            self.restoreState(window_state)
        self.options_dock.restore(self.settings)

    def _save_settings(self) -> None:
        self.settings.setValue("window/geometry", self.saveGeometry())
        self.settings.setValue("window/state", self.saveState())
        self.settings.setValue("view/linked", self.cameras_linked)
        self.options_dock.save(self.settings)
        self.settings.sync()

    def recent_files(self) -> list[tuple[str, str]]:
        """(role, path) pairs, most recent first."""
        return self.recent.entries()

    @guarded
    def open_recent(self, role: str, path: str, _checked: bool = False) -> None:
        if not Path(path).exists():
            raise FileNotFoundError(f"{path}: no such file (removed from the recent list)")
        if role in ("source", "target"):
            self.open_mesh(Side(role), path)
        elif role == "map":
            self.open_map(path)
        elif role == "sym_gt":
            self.open_symmetric_ground_truth(path)
        elif role == "landmarks":
            self.open_landmarks(path)
        else:
            self.open_vts(Side.SOURCE if role == "source_gt" else Side.TARGET, path)

    def closeEvent(self, event: QtGui.QCloseEvent) -> None:  # noqa: N802 (Qt override)
        self.match_job.shutdown()
        if self.match_job.is_running or self.geodesic_job.is_running:
            self.thread_pool.waitForDone(10000)
        self._save_settings()
        for view in self.views.values():
            view.close_view()
        super().closeEvent(event)

    # ================================================================== messages

    def report_error(self, message: str) -> None:
        """Show a failure: status bar + a non-blocking warning dialog (the last one is `message_box`)."""
        self._show_status(message)
        if self.message_box is not None:
            self.message_box.close()
        box = QtWidgets.QMessageBox(QtWidgets.QMessageBox.Icon.Warning, APPLICATION_NAME, message,
                                    QtWidgets.QMessageBox.StandardButton.Ok, self)
        box.setObjectName("error_box")
        box.setAttribute(QtCore.Qt.WidgetAttribute.WA_DeleteOnClose)
        box.finished.connect(lambda _result: setattr(self, "message_box", None))
        self.message_box = box
        box.open()

    def report(self, message: str) -> None:
        """An informational status-bar message; it stays until the next one."""
        self._show_status(message)

    def _show_status(self, message: str) -> None:
        self.last_message = message
        self.statusBar().clearMessage()
        self.status_label.setText(message)
        self.status_label.setToolTip(message)

    # ================================================================== opening files

    @guarded
    def open_mesh_dialog(self, side: Side) -> None:
        path = self.dialogs.ask_open(f"Open {Side(side).value} mesh", MESH_FILTER)
        if path:
            self.open_mesh(side, path)

    @guarded
    def open_map_dialog(self, _checked: bool = False) -> None:
        path = self.dialogs.ask_open("Open correspondence", OPEN_MAP_FILTER)
        if path:
            self.open_map(path)

    @guarded
    def open_ground_truth_dialog(self, _checked: bool = False) -> None:
        for side in (Side.SOURCE, Side.TARGET):
            if self.state.mesh(side) is None:
                raise ValueError("open both meshes before their ground truth")
            title = f"Ground truth of the {side.value} ({self.state.mesh(side).name}.vts)"
            path = self.dialogs.ask_open(title, VTS_FILTER)
            if not path:
                return
            self.open_vts(side, path)

    @guarded
    def open_symmetric_dialog(self, _checked: bool = False) -> None:
        path = self.dialogs.ask_open("Mirrored ground truth of the source (.sym.vts)", VTS_FILTER)
        if path:
            self.open_symmetric_ground_truth(path)

    @guarded
    def open_mesh(self, side: Side, path) -> bool:
        """Load a mesh onto a side (plus its .vts / .sym.vts when found beside it). False on failure."""
        side = Side(side)
        started = time.perf_counter()
        self._display_note = ""
        self.report(f"Opening {side.value} {Path(path).name}...")
        self.status_label.repaint()   # said before the window waits for the file (seconds for a large mesh)
        mesh = self.state.load_mesh(side, path)
        self.recent.remember(side.value, path)
        found = self._load_ground_truth_beside(side, path)
        note = f"; {', '.join(found)} found beside it" if found else ""
        warnings = f" ({len(mesh.warnings)} repairs: {'; '.join(mesh.warnings)})" if mesh.warnings else ""
        display_note, self._display_note = self._display_note, ""
        display_note = f"; {display_note}" if display_note else ""
        self.report(f"Opened {side.value} {Path(path).name}: {len(mesh.input_vertices)} vertices in "
                    f"{time.perf_counter() - started:.2f} s{note}{display_note}{warnings}")
        return True

    def _load_ground_truth_beside(self, side: Side, mesh_path) -> list[str]:
        vts, sym_vts = find_ground_truth_files(mesh_path)
        found = []
        try:
            if vts is not None:
                self.state.load_vts(side, vts)
                found.append(vts.name)
            if side is Side.SOURCE and sym_vts is not None:
                self.state.load_symmetric_ground_truth(sym_vts)
                found.append(sym_vts.name)
        except ValueError as error:  # mismatched neighbour files are a note, not a failure of the mesh
            found.append(f"ground truth not used ({one_line(error)})")
        return found

    @guarded
    def open_map(self, path) -> bool:
        self.state.load_map(path)
        self.recent.remember("map", path)
        self.report(f"Opened correspondence {Path(path).name}")
        return True

    @guarded
    def open_vts(self, side: Side, path) -> bool:
        side = Side(side)
        self.recent.remember(f"{side.value}_gt", path)
        self.state.load_vts(side, path)
        self.report(f"Opened {side.value} ground truth {Path(path).name}")
        return True

    @guarded
    def open_symmetric_ground_truth(self, path) -> bool:
        self.recent.remember("sym_gt", path)
        self.state.load_symmetric_ground_truth(path)
        self.report(f"Opened mirrored ground truth {Path(path).name}")
        return True

    @guarded
    def open_path(self, side: Side, path) -> bool:
        """Open any supported file dropped on (or meant for) a side: mesh -> that side, map -> the pair,
        .vts -> that side's ground truth, .sym.vts -> the source's mirrored ground truth."""
        kind = file_kind(path)
        if kind == "map" and _is_landmark_file(path):
            return self.open_landmarks(path)
        if kind == "mesh":
            return self.open_mesh(side, path)
        if kind == "map":
            return self.open_map(path)
        if kind == "gt":
            return self.open_vts(side, path)
        if kind == "sym_gt":
            return self.open_symmetric_ground_truth(path)
        raise ValueError(f"{Path(path).name}: not a mesh, correspondence or .vts file")

    def _on_files_dropped(self, side: Side, paths: list) -> None:
        meshes_first = sorted(paths, key=lambda path: file_kind(path) != "mesh")
        for path in meshes_first:
            self.open_path(side, path)

    # ================================================================== matching

    def match_options(self) -> dict:
        """Keyword options for matcher.match from the options dock (`app.options_dock.OptionsDock.options`)."""
        return self.options_dock.options()

    @property
    def is_matching(self) -> bool:
        return self.match_job.is_running

    @property
    def match_worker(self) -> MatchWorker | None:
        """The running match's worker (None when no match runs)."""
        return self.match_job.worker

    @guarded
    def start_match(self, _checked: bool = False, extra_options: dict | None = None) -> MatchWorker | None:
        """Run matcher.match on the loaded pair in the thread pool, with the dock's options updated by
        `extra_options`; returns the worker (None if not started)."""
        if self.is_matching:
            self.report("A match is already running")
            return None
        if not self.state.has_pair:
            raise ValueError("open a source and a target mesh before matching")
        worker = self.match_job.start(self.state.source, self.state.target,
                                      {**self.match_options(), **(extra_options or {})})
        self.statusBar().setToolTip("")
        self.progress_bar.setValue(0)
        self.progress_bar.show()
        self.cancel_button.show()
        self.cancel_button.setEnabled(True)
        self._tick_progress()
        self.progress_timer.start()
        self._update_actions()
        self.report("Matching...")
        return worker

    @guarded
    def open_cached_map(self, _checked: bool = False) -> bool:
        """Show the map of an earlier match of the loaded pair with the dock's options (`app.map_cache`), if one was
        kept; True when one was opened."""
        if not self.state.has_pair:
            return False
        kept = map_cache.recall(self.state.source, self.state.target, self.match_options())
        if kept is None:
            return False
        self.state.set_point_map(source_to_target=kept[0], target_to_source=kept[1], label=CACHED_MAP_LABEL)
        self.report(f"Opened the map of an earlier match of {self.state.source.name} -> {self.state.target.name} "
                    "with these options (Match runs it again)")
        return True

    def cancel_match(self, _checked: bool = False) -> None:
        if self.match_job.cancel():
            self.cancel_button.setEnabled(False)
            self.report("Cancelling the match...")

    def _on_match_progress(self, stage: str, fraction: float) -> None:
        self.progress_bar.setValue(round(1000 * max(0.0, min(1.0, fraction))))
        self._tick_progress()
        if not self.match_job.cancel_requested:   # "Cancelling the match..." stays until the match ends
            self._show_status(f"Matching: {stage}")

    def _tick_progress(self) -> None:
        if self.match_job.is_running:
            text = self.match_job.progress_text()
            self.progress_bar.setFormat(text)
            self.progress_bar.setToolTip(text.replace("%p%", f"{self.progress_bar.value() / 10:.0f} %"))

    def _end_match(self, outcome: str) -> None:
        self.progress_timer.stop()
        self.progress_bar.hide()
        self.cancel_button.hide()
        self._update_actions()
        self.match_ended.emit(outcome)

    @guarded
    def _on_match_finished(self, correspondence, elapsed: float) -> None:
        if correspondence.source is not self.state.source or correspondence.target is not self.state.target:
            self._end_match("discarded")
            self.report("The meshes changed while matching: result discarded")
            return
        landmarks = self.match_job.options.get("landmarks")
        count = 0 if landmarks is None else len(landmarks)
        label = f"Rematch with {count} landmark{'s' * (count != 1)}" if count else None
        self._match_seconds[id(correspondence)] = (correspondence, elapsed)
        try:
            self.state.set_correspondence(correspondence, label=label, landmarks=landmarks)
        finally:
            self._end_match("finished")
        map_cache.remember(correspondence, self.match_job.options)
        warnings = correspondence.warnings
        notes = f"; {len(warnings)} warning{'s' * (len(warnings) > 1)} (Result panel)" if warnings else ""
        self.statusBar().setToolTip("\n".join(warnings))
        verb = f"Rematched with {count} landmark{'s' * (count != 1)}" if count else "Matched"
        self.report(f"{verb} in {elapsed:.1f} s with {correspondence.describe()}{notes}")
        self.match_completed.emit(correspondence)

    def _on_match_failed(self, message: str) -> None:
        self._end_match("failed")
        self.report_error(f"Match failed: {message}")

    def _on_match_cancelled(self) -> None:
        self._end_match("cancelled")
        self.report("Match cancelled")

    # ================================================================== geodesic error

    @property
    def geodesic_worker(self):
        """The running geodesic-distance computation's worker (None when none runs)."""
        return self.geodesic_job.worker

    @guarded
    def set_geodesic_error(self, use: bool) -> None:
        """Switch errors between Euclidean and geodesic (computed in the background when first needed)."""
        self.geodesic_box.setChecked(use)
        if use != self.state.use_geodesic_error:
            self.state.set_use_geodesic_error(use)

    def _switch_off_expensive_display(self) -> None:
        """Errors back to Euclidean when geodesic error was left on and the new target is large (said in the
        status, also by the open message)."""
        count = self.state.vertex_count(Side.TARGET) or 0
        if not self.state.use_geodesic_error or count <= GEODESIC_AUTO_LIMIT:
            return
        self.set_geodesic_error(False)
        self._display_note = (f"errors are Euclidean: geodesic error, left on, would take minutes on {count} "
                              "vertices (tick Geodesic error to compute it)")
        self.report(self._display_note[0].upper() + self._display_note[1:])

    def _start_geodesics_if_needed(self) -> None:
        if self.geodesic_job.is_running or not self.state.needs_geodesics():
            return
        self.geodesic_job.start(compute_target_geodesics, self.state.target, self.state.ground_truth.target_ids)
        self.report(f"Computing geodesic distances on {self.state.target.name}...")

    @guarded
    def _on_geodesics_ready(self, geodesics) -> None:
        self.state.set_geodesics(geodesics)
        if self.state.error_is_geodesic:
            self.report(f"Geodesic distances on {self.state.target.name} ready")
        self._start_geodesics_if_needed()   # the target or its ground truth changed meanwhile

    def _on_geodesics_failed(self, message: str) -> None:
        self.report_error(f"Geodesic distances failed (errors stay Euclidean): {message}")

    # ================================================================== state -> views

    @guarded
    def _on_state_changed(self, what: str) -> None:
        if what in ("source", "target"):
            mesh = self.state.mesh(what)
            self.views[Side(what)].set_mesh(mesh, self.up_axis_for(mesh))
            self.reset_view()
            self._refresh_styles()
            self._refresh_picks()
            self._refresh_landmarks()
        elif what in ("map", "ground_truth", "mode"):
            self._refresh_styles()
            if what != "mode":
                self._refresh_picks()
            if what == "map":
                self._refresh_landmarks()
        elif what == "picks":
            self._refresh_picks()
        elif what == "landmarks":
            self._refresh_landmarks()
        if what == "target":
            self._switch_off_expensive_display()
        if what in ("target", "ground_truth"):
            self._start_geodesics_if_needed()
        self._update_actions()
        self._render_views()

    def _refresh_everything(self) -> None:
        for side, view in self.views.items():
            if self.state.mesh(side) is not None:
                view.set_mesh(self.state.mesh(side), self.up_axis_for(self.state.mesh(side)))
        self._refresh_styles()
        self._refresh_picks()
        self._refresh_landmarks()
        self._update_actions()
        self._render_views()

    def _refresh_styles(self) -> None:
        self._refresh_mode_box()
        if not self.state.has_pair:
            self.metrics_label.setText("")
            self._refresh_badge()
            self._refresh_result({})
            self._update_title()
            return
        style = pair_style(self.state)
        self.views[Side.SOURCE].show_style(style.source)
        self.views[Side.TARGET].show_style(style.target)
        self.metrics_label.setText(style.summary)
        self.metrics_label.setToolTip(style.summary)
        self._refresh_badge()
        self._refresh_result(style.metrics)
        self._update_title()

    def _refresh_result(self, metrics: dict) -> None:
        entry = self.state.current_map_entry
        correspondence = entry.correspondence if entry is not None and self.state.has_map else None
        kept = {id(item.correspondence) for item in self.state.map_history}
        self._match_seconds = {key: value for key, value in self._match_seconds.items() if key in kept}
        made, elapsed = self._match_seconds.get(id(correspondence), (None, None))
        elapsed = elapsed if made is correspondence and correspondence is not None else None
        self.result_dock.show_lines(result_lines(self.state, elapsed, metrics))

    def _refresh_badge(self) -> None:
        badge = confidence_badge(self.state) if self.state.has_pair else None
        self.confidence_badge.setVisible(badge is not None)
        self.confidence_badge.setText(badge.text if badge else "")
        self.confidence_badge.setToolTip(badge.details if badge else "")
        self.fix_flip_action.setEnabled(badge is not None and badge.mirrored)

    def _refresh_landmarks(self) -> None:
        landmarks = self.state.landmarks
        for side, view in self.views.items():
            view.set_landmarks(*landmarks.markers(side))
            view.set_drag_handles([lm.vertex(side) for lm in landmarks] if landmarks.active else [])
        self.landmarks_dock.show_state(self.state)
        self.landmark_mode_action.setChecked(landmarks.active)

    def _update_title(self) -> None:
        names = [mesh.name for mesh in (self.state.source, self.state.target) if mesh is not None]
        self.setWindowTitle(f"{APPLICATION_NAME} - {' -> '.join(names)}" if names else APPLICATION_NAME)

    def _refresh_mode_box(self) -> None:
        available = self.state.available_modes() if self.state.has_pair else [ViewMode.COLOR]
        model = self.mode_box.model()
        self._updating_mode_box = True
        try:
            for row in range(self.mode_box.count()):
                item = model.item(row)
                item.setEnabled(self.mode_box.itemData(row) in available)
            self.mode_box.setCurrentIndex(self.mode_box.findData(self.state.effective_view_mode()))
        finally:
            self._updating_mode_box = False

    @guarded
    def _on_mode_box_changed(self, index: int) -> None:
        if self._updating_mode_box or index < 0:
            return
        self.set_view_mode(self.mode_box.itemData(index))

    @guarded
    def set_view_mode(self, mode: ViewMode) -> None:
        self.state.set_view_mode(mode)

    @guarded
    def set_spread_errors(self, spread: bool) -> None:
        """Error view: sparse ground-truth errors spread over the surface (nearest ground-truth point) or grey."""
        self.state.set_spread_errors(spread)
        self.spread_errors_action.setChecked(self.state.spread_errors)

    def _refresh_picks(self) -> None:
        self._show_pick_markers(len(self.state.picks) - 1)
        self.picks_dock.show_picks(self.state)

    def _show_pick_markers(self, current: int) -> None:
        picks = self.state.picks
        labels = [str(pick.number) for pick in picks]
        for side, view in self.views.items():
            vertices = [pick.source_vertex if side is Side.SOURCE else pick.target_vertex for pick in picks]
            view.set_markers(vertices, labels, vertices[current] if 0 <= current < len(picks) else None)

    @guarded
    def show_pick(self, row: int) -> None:
        """Highlight pick `row` of the list (the large marker on both meshes) and describe it."""
        if not 0 <= row < len(self.state.picks):
            raise ValueError(f"there is no pick {row + 1} ({len(self.state.picks)} picks)")
        self._show_pick_markers(row)
        self.picks_dock.describe(self.state, row)
        self._render_views()

    def _update_actions(self) -> None:
        pair, has_map = self.state.has_pair, self.state.has_map
        self.match_action.setEnabled(pair and not self.is_matching)
        self.match_button.setEnabled(pair and not self.is_matching)
        self.cancel_action.setEnabled(self.is_matching)
        for action in (self.export_map_action, self.export_obj_action):
            action.setEnabled(has_map)
        self.export_ply_action.setEnabled(pair)
        self.export_screenshot_action.setEnabled(pair)
        self.export_landmarks_action.setEnabled(bool(self.state.picks))
        self.open_map_action.setEnabled(pair)
        self.swap_action.setEnabled(pair and not self.is_matching)
        self.spread_errors_action.setEnabled(self.state.ground_truth is not None)
        landmarks = self.state.landmarks
        self.landmark_mode_action.setEnabled(pair)
        self.suggest_landmark_action.setEnabled(has_map)
        self.rematch_action.setEnabled(pair and len(landmarks) > 0 and not self.is_matching)
        self.undo_map_action.setEnabled(self.state.can_undo_map and not self.is_matching)
        self.redo_map_action.setEnabled(self.state.can_redo_map and not self.is_matching)
        self.move_landmark_action.setEnabled(landmarks.selected is not None)
        self.delete_landmark_action.setEnabled(landmarks.selected is not None)
        self.undo_landmark_action.setEnabled(landmarks.can_undo)
        self.redo_landmark_action.setEnabled(landmarks.can_redo)
        self.clear_landmarks_action.setEnabled(len(landmarks) > 0 or landmarks.pending is not None)
        self.load_landmarks_action.setEnabled(pair)
        self.save_landmarks_action.setEnabled(len(landmarks) > 0)
        self.undo_pick_action.setText("&Undo Landmark Edit" if landmarks.active else "&Undo Pick")

    # ================================================================== picking

    @guarded
    def _on_view_pick(self, side: Side, vertex: int) -> None:
        if self.state.landmarks.active:
            self.report(self.state.landmarks.click(side, vertex))
        else:
            self.state.add_pick(side, vertex)

    @guarded
    def undo_pick(self, _checked: bool = False) -> None:
        if self.state.undo_pick() is None:
            self.report("No pick to undo")

    @guarded
    def undo_edit(self, _checked: bool = False) -> None:
        """Ctrl+Z: the last landmark edit in landmark mode, else the last pick."""
        if self.state.landmarks.active:
            self.undo_landmark()
        else:
            self.undo_pick()

    def _selected_pick(self, row: int):
        picks = self.state.picks
        if not picks:
            raise ValueError("no pick: click a vertex first (landmark mode off)")
        return picks[row] if 0 <= row < len(picks) else picks[-1]

    @guarded
    def accept_pick(self, row: int = -1) -> None:
        """The pick of list row `row` (default: the last) and its mapped partner become a landmark."""
        landmark = self.state.landmarks.accept_pick(self._selected_pick(row))
        self.report(f"Landmark {landmark.number}: source {landmark.source_vertex} <-> target "
                    f"{landmark.target_vertex}")

    @guarded
    def set_partner_of_pick(self, row: int = -1) -> None:
        """The pick of list row `row` (default: the last) is wrong: its vertex waits for a partner clicked on the
        other mesh (landmark mode turns on)."""
        pending = self.state.landmarks.set_partner_of_pick(self._selected_pick(row))
        other = "target" if pending.side is Side.SOURCE else "source"
        self.report(f"Click the right partner of {pending.side.value} vertex {pending.vertex} on the {other}")

    # ================================================================== landmarks

    @guarded
    def set_landmark_mode(self, active: bool) -> None:
        """Landmark mode on (clicks place landmark pairs) or off (clicks pick)."""
        if active and not self.state.has_pair:
            self.landmark_mode_action.setChecked(False)
            raise ValueError("open both meshes before placing landmarks")
        self.state.landmarks.set_active(active)
        if active:
            self.landmarks_dock.show()
            self.landmarks_dock.raise_()
            self.report("Landmark mode: click a vertex on one mesh, then its partner on the other (L to leave)")
        else:
            self.report("Landmark mode off: clicks pick vertices")

    def _landmark_at(self, side: Side, vertex: int):
        return next((lm for lm in self.state.landmarks if lm.vertex(side) == vertex), None)

    @guarded
    def _on_landmark_clicked(self, side: Side, vertex: int) -> None:
        landmark = self._landmark_at(side, vertex)
        if landmark is not None:
            self.state.landmarks.select(landmark.number)
            self.report(f"Landmark {landmark.number} selected: drag it, or Move then click, or Del")

    @guarded
    def _on_landmark_dragged(self, side: Side, vertex: int, new_vertex: int) -> None:
        landmark = self._landmark_at(side, vertex)
        if landmark is not None:
            moved = self.state.landmarks.move(landmark.number, side, new_vertex)
            self.report(f"Landmark {moved.number} moved: {Side(side).value} vertex {new_vertex}")

    @guarded
    def select_landmark(self, number) -> None:
        self.state.landmarks.select(number)

    @guarded
    def move_landmark(self, _checked: bool = False) -> None:
        landmark = self.state.landmarks.start_move()
        if not self.state.landmarks.active:
            self.state.landmarks.set_active(True)
        self.report(f"Click the new position of landmark {landmark.number} on either mesh")

    @guarded
    def delete_landmark(self, _checked: bool = False) -> None:
        landmark = self.state.landmarks.delete()
        self.report(f"Landmark {landmark.number} deleted (Undo brings it back)")

    @guarded
    def undo_landmark(self, _checked: bool = False) -> None:
        if not self.state.landmarks.undo():
            self.report("No landmark edit to undo")

    @guarded
    def redo_landmark(self, _checked: bool = False) -> None:
        if not self.state.landmarks.redo():
            self.report("No landmark edit to redo")

    @guarded
    def clear_landmarks(self, _checked: bool = False) -> None:
        self.state.landmarks.clear()

    @guarded
    def open_landmarks_dialog(self, _checked: bool = False) -> None:
        path = self.dialogs.ask_open("Open landmarks", OPEN_LANDMARKS_FILTER)
        if path:
            self.open_landmarks(path)

    @guarded
    def open_landmarks(self, path) -> bool:
        """Replace the landmarks by a landmark file's (`matcher.io.landmarks.read_landmarks`)."""
        count = self.state.landmarks.load(path)
        self.recent.remember("landmarks", path)
        self.report(f"Opened {count} landmark{'s' * (count != 1)} from {Path(path).name}")
        return True

    @guarded
    def save_landmarks_dialog(self, _checked: bool = False) -> None:
        if not len(self.state.landmarks):
            raise ValueError("no landmarks to save: place some first (landmark mode, L)")
        path, _ = self.dialogs.ask_save("Save landmarks", f"{self.exports.default_stem()}_landmarks.txt",
                                        SAVE_LANDMARKS_FILTER)
        if path:
            self.save_landmarks(path if Path(path).suffix else path + ".txt")

    @guarded
    def save_landmarks(self, path) -> Path:
        written = self.state.landmarks.save(path)
        self.recent.remember("landmarks", written)
        self.report(f"{len(self.state.landmarks)} landmarks written to {written}")
        return written

    @guarded
    def rematch(self, _checked: bool = False) -> MatchWorker | None:
        """Match again in the worker with the landmark pairs (and the dock's options); the map it gives joins the
        pair's history, so Undo Rematch shows the previous one again."""
        pairs = self.state.landmarks.pairs()
        if not len(pairs):
            raise ValueError("place at least one landmark pair before Rematch (landmark mode: L)")
        if not landmarks_supported():
            raise ValueError("this version of the matcher takes no landmarks (matcher.match has no 'landmarks')")
        return self.start_match(extra_options={"landmarks": [tuple(pair) for pair in pairs.tolist()]})

    @guarded
    def undo_map(self, _checked: bool = False) -> None:
        entry = self.state.undo_map()
        self.report(f"Showing map {self.state.map_index + 1}: {entry.label}" if entry else "No earlier map")

    @guarded
    def redo_map(self, _checked: bool = False) -> None:
        entry = self.state.redo_map()
        self.report(f"Showing map {self.state.map_index + 1}: {entry.label}" if entry else "No later map")

    @guarded
    def restore_map(self, index: int) -> None:
        if index != self.state.map_index:
            entry = self.state.restore_map(index)
            self.report(f"Showing map {index + 1}: {entry.label}")

    @guarded
    def suggest_landmark(self, _checked: bool = False) -> int | None:
        """Start a landmark on the source where the map is least trustworthy (`PairState.suggest_landmark`); the
        user clicks its partner on the target. Returns the source vertex (None when nothing is suggested)."""
        if not self.state.has_map:
            raise ValueError("no map: run Match or open a map first")
        if self.state.landmarks.pending is not None:
            self.state.landmarks.undo()   # a new suggestion replaces the unanswered one
        vertex = self.state.suggest_landmark()
        if vertex is None:
            self.report("Every round trip comes back: no region to suggest")
            return None
        self.state.landmarks.start_at(Side.SOURCE, vertex)
        self.landmarks_dock.show()
        self.landmarks_dock.raise_()
        self.report(f"Suggested landmark {self.state.landmarks.next_number} at source vertex {vertex}, where the round "
                    "trip lands farthest: click its partner on the target")
        return vertex

    @guarded
    def fix_mirrored_map(self, _checked: bool = False) -> None:
        """The flip fix: landmark mode on, and the two clicks it takes said; Rematch then re-orients the map."""
        if not self.state.has_map:
            raise ValueError("no map to fix: run Match or open a map first")
        self.state.landmarks.set_active(True)
        self.landmarks_dock.show()
        self.landmarks_dock.raise_()
        self.report("Flip fix: click a point that only one side has (e.g. the left front foot) on the source, the "
                    "same point on the target, then Rematch (Ctrl+Shift+M)")

    @guarded
    def swap_sides(self, _checked: bool = False) -> None:
        """File > Swap Source and Target (`PairState.swap_sides`)."""
        if self.is_matching:
            raise ValueError("wait for the match to end (or cancel it) before swapping the meshes")
        self.state.swap_sides()
        self.report(f"Swapped: source {self.state.source.name}, target {self.state.target.name}")

    @guarded
    def clear_picks(self, _checked: bool = False) -> None:
        self.state.clear_picks()

    # ================================================================== cameras

    @guarded
    def set_cameras_linked(self, linked: bool) -> None:
        """Turn the two cameras together (each about its own mesh, `app.views.CameraLink`) or each on its own."""
        self.camera_link.set_linked(linked)
        self.link_action.setChecked(linked)
        self._render_views()

    @property
    def cameras_linked(self) -> bool:
        return self.camera_link.linked

    def _render_views(self) -> None:
        """Schedule one redraw of each view (merged by Qt into a single frame per view)."""
        for view in self.views.values():
            view.render()

    def up_axis_for(self, mesh) -> str:
        """The up axis of `mesh`: the one chosen for its folder (View > Up Axis), else the guess
        (`app.cameras.guess_up_axis`)."""
        if mesh is None:
            return "+Y"
        key = folder_key(getattr(mesh, "path", None))
        chosen = self.settings.value(key) if key else None
        if chosen in UP_AXES:
            return chosen
        return guess_up_axis(mesh.to_display(), mesh.input_faces)

    @guarded
    def set_up_axis(self, axis: str, _checked: bool = False) -> None:
        """Up axis of both views ('+Y', '-Y', '+Z', '-Z'), remembered for the folders of the meshes shown; 'auto'
        forgets those folders' choices and guesses for each mesh."""
        if axis != "auto" and axis not in UP_AXES:
            raise ValueError(f"unknown up axis {axis!r}: use auto or one of {', '.join(UP_AXES)}")
        for side, view in self.views.items():
            mesh = self.state.mesh(side)
            key = folder_key(getattr(mesh, "path", None)) if mesh is not None else None
            if key:
                if axis == "auto":
                    self.settings.remove(key)
                else:
                    self.settings.setValue(key, axis)
            view.up_axis = self.up_axis_for(mesh) if axis == "auto" else axis
        self.up_axis_actions[axis].setChecked(True)
        self.reset_view()
        self.report("Up axis: " + (", ".join(f"{side.value} {view.up_axis}" for side, view in self.views.items()
                                            if view.has_mesh) if axis == "auto" else axis))

    @guarded
    def reset_view(self, _checked: bool = False) -> None:
        """Fit each view to its mesh; with linked cameras the target is then turned like the source."""
        for view in self.views.values():
            if view.has_mesh:
                view.fit_camera()
        if self.cameras_linked:
            self.camera_link.follow(self.views[Side.SOURCE], self.views[Side.TARGET])
        self._render_views()

    def when_drawn(self, callback, *, patience_ms: int = FIRST_DRAW_PATIENCE_MS) -> None:
        """Call `callback()` once the shown window is on screen and both views have drawn a frame (the empty views
        with their hint), so that loading a large mesh in `callback` never leaves a black window; after
        `patience_ms` it is called anyway (a window that is never exposed)."""
        waited = [0]

        def attempt() -> None:
            handle = self.windowHandle()
            if (handle is None or not handle.isExposed()) and waited[0] < patience_ms:
                waited[0] += FIRST_DRAW_POLL_MS
                QtCore.QTimer.singleShot(FIRST_DRAW_POLL_MS, attempt)
                return
            for view in self.views.values():
                view.render_now()
            QtWidgets.QApplication.processEvents(QtCore.QEventLoop.ProcessEventsFlag.ExcludeUserInputEvents)
            callback()

        QtCore.QTimer.singleShot(0, attempt)

    # ================================================================== help (texts: app.help)

    @guarded
    def show_help(self, _checked: bool = False) -> help_menu.TextWindow:
        self.help_window = help_menu.show_window(help_menu.TextWindow("CorrView Help", "help_window", self)
                                            .with_text(help_menu.help_html()))
        return self.help_window

    @guarded
    def show_shortcuts(self, _checked: bool = False) -> help_menu.TextWindow:
        rows = help_menu.shortcut_rows(self)
        self.help_window = help_menu.show_window(help_menu.TextWindow("Keyboard Shortcuts", "shortcuts_window", self)
                                            .with_table(rows, ("Action", "Keys", "What it does")))
        return self.help_window

    @guarded
    def show_about(self, _checked: bool = False) -> help_menu.TextWindow:
        self.help_window = help_menu.show_window(help_menu.TextWindow("About CorrView", "about_window", self)
                                            .with_text(help_menu.about_html()))
        return self.help_window

    # ================================================================== exports (dialogs: app.dialogs.Exports)

    def screenshot(self, scale: int = 1) -> np.ndarray:
        """Both views side by side, `scale` times their size on screen, with a caption below naming the pair, the
        mode (with its legend where the views carry no colour bar) and the summary: (h, w, 3) uint8."""
        image = export.side_by_side([self.views[side].screenshot(scale=scale) for side in (Side.SOURCE, Side.TARGET)],
                                    gap=export.SCREENSHOT_GAP * scale)
        if not self.state.has_pair:
            return image
        mode = self.state.effective_view_mode()
        style = pair_style(self.state, mode)
        pair = f"Source: {self.state.source.name}    Target: {self.state.target.name}"
        return export.with_caption(image, export.legend_lines(mode.value, mode.label, style.summary, pair), scale)

    @guarded
    def export_map(self, path, fmt: str | None = None) -> Path:
        return self.exports.write_map(path, fmt)

    @guarded
    def export_screenshot(self, path, scale: int = 1) -> Path:
        return self.exports.write_screenshot(path, scale)

    @guarded
    def export_ply(self, path) -> tuple[Path, Path]:
        return self.exports.write_ply(path)

    @guarded
    def export_obj(self, path) -> tuple[Path, ...]:
        return self.exports.write_obj(path)


def _is_landmark_file(path) -> bool:
    """Whether a text file starts like a landmark file ('# corrview landmarks')."""
    try:
        with open(path, encoding="utf-8", errors="replace") as handle:
            return handle.readline().lstrip("\ufeff").startswith("# corrview landmarks")
    except OSError:
        return False


def _as_bool(value) -> bool:
    """QSettings returns 'true'/'false' strings from INI files."""
    return value in (True, "true", "1", 1)


def install_excepthook(window: MainWindow | None = None) -> None:
    """Route uncaught exceptions (e.g. in Qt slots) to a dialog and stderr instead of aborting the app."""

    def hook(kind, value, trace) -> None:
        text = "".join(traceback.format_exception(kind, value, trace))
        sys.stderr.write(text)
        if issubclass(kind, KeyboardInterrupt):
            QtWidgets.QApplication.quit()
            return
        if window is not None:
            window.report_error(f"Unexpected error: {one_line(value)}")
            if window.message_box is not None:
                window.message_box.setDetailedText(text)

    sys.excepthook = hook
