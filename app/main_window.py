"""The CorrView main window: two linked 3D views, file handling, matching in a worker, modes, picks, exports.

The window is a thin layer over `app.state.PairState`: user actions change the state, state changes redraw
the views. Every handler is wrapped so that a bad file or a failing action becomes a message (status bar +
non-blocking dialog) instead of an exception; `install_excepthook` catches whatever slips through.
"""
from __future__ import annotations

import functools
import sys
import time
import traceback
from pathlib import Path

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from app import export
from app.modes import pair_style
from app.state import PairState, Side, ViewMode, compute_target_geodesics, file_kind, find_ground_truth_files
from app.views import MeshView
from app.worker import ImportWorker, MatchWorker, TaskWorker

APPLICATION_NAME = "CorrView"
MAX_RECENT_FILES = 10
STATUS_MESSAGE_MS = 8000
MESH_FILTER = "Meshes (*.off *.obj *.ply *.stl *.OFF *.OBJ *.PLY *.STL);;All files (*)"
MAP_FILTERS = {
    "txt": "CorrView text map (*.txt)",
    "npy": "NumPy array (*.npy)",
    "mat": "MATLAB file (*.mat)",
    "map": "BCICP map, 1-based (*.map)",
}
OPEN_MAP_FILTER = "Correspondences (*.txt *.npy *.mat *.map);;All files (*)"
VTS_FILTER = "Ground truth (*.vts);;All files (*)"
RECENT_ROLES = {
    "source": "Source",
    "target": "Target",
    "map": "Map",
    "source_gt": "Source ground truth",
    "target_gt": "Target ground truth",
    "sym_gt": "Mirrored ground truth",
}


def guarded(handler):
    """Run a window method, turning any exception into a message instead of letting it escape to Qt."""

    @functools.wraps(handler)
    def wrapper(self, *args, **kwargs):
        try:
            return handler(self, *args, **kwargs)
        except Exception as error:  # every user-facing failure ends up here, as one line
            self.report_error(_one_line(error))
            return None

    return wrapper


def _one_line(error: BaseException) -> str:
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__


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
        self.match_worker: MatchWorker | None = None
        self.geodesic_worker: TaskWorker | None = None
        self.last_message: str = ""
        self.message_box: QtWidgets.QMessageBox | None = None
        self._match_started_at = 0.0
        self._updating_mode_box = False

        self.setWindowTitle(APPLICATION_NAME)
        self.views = {Side.SOURCE: MeshView(Side.SOURCE), Side.TARGET: MeshView(Side.TARGET)}
        self.splitter = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        for side, view in self.views.items():
            self.splitter.addWidget(view)
            view.picked.connect(functools.partial(self._on_view_pick, side))
            view.files_dropped.connect(functools.partial(self._on_files_dropped, side))
        self.splitter.setChildrenCollapsible(False)
        self.setCentralWidget(self.splitter)

        self._build_actions()
        self._build_menus_and_toolbar()
        self._build_options_dock()
        self._build_picks_dock()
        self._build_status_bar()
        self.cameras_linked = False
        self._camera_observers: list[tuple[object, int]] = []
        self._drawn_camera_pose: tuple | None = None
        self._restore_settings()
        self.set_cameras_linked(_as_bool(self.settings.value("view/linked", True)))
        self.state.subscribe(self._on_state_changed)
        self._refresh_everything()
        self.matcher_import = ImportWorker("matcher.pipeline")
        self.thread_pool.start(self.matcher_import)

    # ================================================================== construction

    def _action(self, text: str, slot, shortcut: str | QtGui.QKeySequence | None = None, tip: str = "",
                checkable: bool = False) -> QtGui.QAction:
        action = QtGui.QAction(text, self)
        if shortcut:
            action.setShortcut(QtGui.QKeySequence(shortcut))
        action.setStatusTip(tip or text.replace("&", "").rstrip("."))
        action.setCheckable(checkable)
        action.triggered.connect(slot)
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
        self.export_map_action = self._action("Export &Correspondence...", self.export_map_dialog, "Ctrl+E")
        self.export_landmarks_action = self._action("Export &Landmarks...", self.export_landmarks_dialog)
        self.export_screenshot_action = self._action("Export Screens&hot...", self.export_screenshot_dialog,
                                                     "Ctrl+Shift+S", "Save both views side by side as PNG")
        self.export_ply_action = self._action("Export Colored Meshes (&PLY)...", self.export_ply_dialog)
        self.export_obj_action = self._action("Export Textured &OBJ Pair...", self.export_obj_dialog)
        self.quit_action = self._action("&Quit", self.close, QtGui.QKeySequence.StandardKey.Quit)
        self.match_action = self._action("&Match", self.start_match, "Ctrl+M", "Compute the correspondence")
        self.match_action.setIcon(style.standardIcon(icon.SP_MediaPlay))
        self.cancel_action = self._action("&Cancel Match", self.cancel_match, "Esc", "Stop the running match")
        self.link_action = self._action("&Link Cameras", self.set_cameras_linked, "Ctrl+K",
                                        "Move both views together", checkable=True)
        self.reset_view_action = self._action("&Reset View", self.reset_view, "Ctrl+R", "Fit both meshes")
        self.reset_view_action.setIcon(style.standardIcon(icon.SP_BrowserReload))
        self.undo_pick_action = self._action("&Undo Pick", self.undo_pick, QtGui.QKeySequence.StandardKey.Undo)
        self.clear_picks_action = self._action("C&lear Picks", self.clear_picks)

    def _build_menus_and_toolbar(self) -> None:
        menu_bar = self.menuBar()
        file_menu = menu_bar.addMenu("&File")
        for action in (self.open_source_action, self.open_target_action, self.open_map_action,
                       self.open_gt_action, self.open_sym_action):
            file_menu.addAction(action)
        self.recent_menu = file_menu.addMenu("Open &Recent")
        file_menu.addSeparator()
        for action in (self.export_map_action, self.export_landmarks_action, self.export_screenshot_action,
                       self.export_ply_action, self.export_obj_action):
            file_menu.addAction(action)
        file_menu.addSeparator()
        file_menu.addAction(self.quit_action)
        match_menu = menu_bar.addMenu("&Match")
        match_menu.addAction(self.match_action)
        match_menu.addAction(self.cancel_action)
        view_menu = menu_bar.addMenu("&View")
        view_menu.addAction(self.link_action)
        view_menu.addAction(self.reset_view_action)
        self.view_menu = view_menu
        picks_menu = menu_bar.addMenu("&Picks")
        picks_menu.addAction(self.undo_pick_action)
        picks_menu.addAction(self.clear_picks_action)
        picks_menu.addAction(self.export_landmarks_action)

        toolbar = self.addToolBar("Main")
        toolbar.setObjectName("main_toolbar")
        toolbar.setToolButtonStyle(QtCore.Qt.ToolButtonStyle.ToolButtonTextBesideIcon)
        for action in (self.open_source_action, self.open_target_action):
            toolbar.addAction(action)
        toolbar.addAction(self.open_map_action)
        toolbar.addAction(self.open_gt_action)
        toolbar.addSeparator()
        toolbar.addAction(self.match_action)
        toolbar.addSeparator()
        toolbar.addWidget(QtWidgets.QLabel(" Show: "))
        self.mode_box = QtWidgets.QComboBox()
        self.mode_box.setObjectName("mode_box")
        for mode in ViewMode:
            self.mode_box.addItem(mode.label, mode)
        self.mode_box.currentIndexChanged.connect(self._on_mode_box_changed)
        toolbar.addWidget(self.mode_box)
        toolbar.addSeparator()
        toolbar.addAction(self.link_action)
        toolbar.addAction(self.reset_view_action)
        toolbar.addAction(self.export_screenshot_action)
        self.toolbar = toolbar

    def _build_options_dock(self) -> None:
        dock = QtWidgets.QDockWidget("Match options", self)
        dock.setObjectName("options_dock")
        form = QtWidgets.QFormLayout()
        self.features_box = QtWidgets.QComboBox()
        self.features_box.addItem("Learned (DiffusionNet)", "learned")
        self.features_box.addItem("Descriptors (WKS)", "descriptors")
        self.recovery_box = QtWidgets.QComboBox()
        self.recovery_box.addItem("C + Q (orientation-aware)", "cq")
        self.recovery_box.addItem("C only", "c")
        self.refine_box = QtWidgets.QCheckBox("ZoomOut refinement")
        self.refine_box.setChecked(True)
        self.adapt_box = QtWidgets.QSpinBox()
        self.adapt_box.setRange(0, 500)
        self.adapt_box.setToolTip("Test-time adaptation steps of the learned features on this pair (0 = off)")
        self.compare_box = QtWidgets.QCheckBox("Also compute the C-only map")
        self.compare_box.setChecked(True)
        self.compare_box.setToolTip("Needed for the 'C vs C+Q disagreement' view")
        self.wks_check_box = QtWidgets.QCheckBox("Cross-check learned maps with WKS")
        self.wks_check_box.setChecked(True)
        self.wks_check_box.setToolTip("Also match with WKS descriptors and keep the map with the lower round-trip "
                                      "inconsistency (catches shapes the network handles badly; about 0.4 s more)")
        self.fuse_box = QtWidgets.QCheckBox("Fuse the candidate maps")
        self.fuse_box.setChecked(True)
        self.fuse_box.setToolTip("With the WKS cross-check: also fuse the kept map vertex by vertex with the other "
                                 "candidates and keep the fused map when it ends more consistent (about 0.5 s more)")
        self.fast_box = QtWidgets.QCheckBox("Fast match")
        self.fast_box.setToolTip("About 3x faster: one refinement candidate, no WKS cross-check or fusion, one "
                                 "all-vertex iteration. A map that is not self-consistent (often on shapes unlike "
                                 "the network's training shapes) is made again with the full settings")
        self.wks_check_box.toggled.connect(self._update_option_boxes)
        self.fast_box.toggled.connect(self._update_option_boxes)
        form.addRow("Features", self.features_box)
        form.addRow("Recovery", self.recovery_box)
        form.addRow("", self.refine_box)
        form.addRow("Adaptation steps", self.adapt_box)
        form.addRow("", self.compare_box)
        form.addRow("", self.fast_box)
        form.addRow("", self.wks_check_box)
        form.addRow("", self.fuse_box)
        match_button = QtWidgets.QPushButton("Match (Ctrl+M)")
        match_button.clicked.connect(self.start_match)
        form.addRow(match_button)
        self.match_button = match_button
        self.geodesic_box = QtWidgets.QCheckBox("Geodesic error (heat method)")
        self.geodesic_box.setToolTip("Measure errors along the target surface, as the benchmarks do. The distances "
                                     "are computed in the background once per target and cached on disk.")
        self.geodesic_box.toggled.connect(self.set_geodesic_error)
        form.addRow(QtWidgets.QLabel("<b>Display</b>"))
        form.addRow("", self.geodesic_box)
        holder = QtWidgets.QWidget()
        holder.setLayout(form)
        dock.setWidget(holder)
        self.addDockWidget(QtCore.Qt.DockWidgetArea.LeftDockWidgetArea, dock)
        self.view_menu.addAction(dock.toggleViewAction())
        self.options_dock = dock

    def _build_picks_dock(self) -> None:
        dock = QtWidgets.QDockWidget("Picks", self)
        dock.setObjectName("picks_dock")
        self.info_label = QtWidgets.QLabel("Click a vertex on either mesh.")
        self.info_label.setObjectName("pick_info")
        self.info_label.setWordWrap(True)
        self.info_label.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
        self.info_label.setFont(QtGui.QFontDatabase.systemFont(QtGui.QFontDatabase.SystemFont.FixedFont))
        self.pick_list = QtWidgets.QListWidget()
        self.pick_list.setObjectName("pick_list")
        buttons = QtWidgets.QHBoxLayout()
        for text, slot in (("Undo", self.undo_pick), ("Clear", self.clear_picks),
                           ("Export...", self.export_landmarks_dialog)):
            button = QtWidgets.QPushButton(text)
            button.clicked.connect(slot)
            buttons.addWidget(button)
        layout = QtWidgets.QVBoxLayout()
        layout.addWidget(self.info_label)
        layout.addWidget(self.pick_list, stretch=1)
        layout.addLayout(buttons)
        holder = QtWidgets.QWidget()
        holder.setLayout(layout)
        dock.setWidget(holder)
        self.addDockWidget(QtCore.Qt.DockWidgetArea.LeftDockWidgetArea, dock)
        self.view_menu.addAction(dock.toggleViewAction())
        self.picks_dock = dock

    def _build_status_bar(self) -> None:
        bar = self.statusBar()
        self.metrics_label = QtWidgets.QLabel("")
        self.metrics_label.setObjectName("metrics_label")
        self.progress_bar = QtWidgets.QProgressBar()
        self.progress_bar.setRange(0, 1000)
        self.progress_bar.setMaximumWidth(220)
        self.progress_bar.setFormat("%p%")
        self.cancel_button = QtWidgets.QPushButton("Cancel")
        self.cancel_button.clicked.connect(self.cancel_match)
        bar.addPermanentWidget(self.metrics_label)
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
        for box, key in ((self.features_box, "features"), (self.recovery_box, "recovery")):
            index = box.findData(self.settings.value(f"match/{key}"))
            if index >= 0:
                box.setCurrentIndex(index)
        self.refine_box.setChecked(_as_bool(self.settings.value("match/refine", True)))
        self.compare_box.setChecked(_as_bool(self.settings.value("match/compare_c_only", True)))
        self.wks_check_box.setChecked(_as_bool(self.settings.value("match/wks_check", True)))
        self.fuse_box.setChecked(_as_bool(self.settings.value("match/fuse", True)))
        self.fast_box.setChecked(_as_bool(self.settings.value("match/fast", False)))
        self.adapt_box.setValue(int(self.settings.value("match/adapt_steps", 0)))
        self.geodesic_box.setChecked(_as_bool(self.settings.value("view/geodesic_error", False)))
        self._rebuild_recent_menu()

    def _save_settings(self) -> None:
        self.settings.setValue("window/geometry", self.saveGeometry())
        self.settings.setValue("window/state", self.saveState())
        self.settings.setValue("view/linked", self.cameras_linked)
        self.settings.setValue("view/geodesic_error", self.geodesic_box.isChecked())
        options = self.match_options()
        for key in ("features", "recovery", "refine", "adapt_steps", "compare_c_only", "wks_check", "fuse", "fast"):
            self.settings.setValue(f"match/{key}", options[key])
        self.settings.sync()

    def recent_files(self) -> list[tuple[str, str]]:
        """(role, path) pairs, most recent first."""
        entries = self.settings.value("recent_files", []) or []
        if isinstance(entries, str):
            entries = [entries]
        pairs = [tuple(entry.split("\t", 1)) for entry in entries if "\t" in entry]
        return [(role, path) for role, path in pairs if role in RECENT_ROLES]

    def _remember(self, role: str, path) -> None:
        entry = (role, str(Path(path).resolve()))
        entries = [entry] + [item for item in self.recent_files() if item != entry]
        self.settings.setValue("recent_files", ["\t".join(item) for item in entries[:MAX_RECENT_FILES]])
        self._rebuild_recent_menu()

    def _rebuild_recent_menu(self) -> None:
        self.recent_menu.clear()
        entries = self.recent_files()
        for role, path in entries:
            action = self.recent_menu.addAction(f"{RECENT_ROLES[role]}: {Path(path).name}")
            action.setStatusTip(path)
            action.triggered.connect(functools.partial(self.open_recent, role, path))
        if entries:
            self.recent_menu.addSeparator()
            self.recent_menu.addAction("Clear List", self._clear_recent)
        self.recent_menu.setEnabled(bool(entries))

    def _clear_recent(self) -> None:
        self.settings.setValue("recent_files", [])
        self._rebuild_recent_menu()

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
        else:
            self.open_vts(Side.SOURCE if role == "source_gt" else Side.TARGET, path)

    def closeEvent(self, event: QtGui.QCloseEvent) -> None:  # noqa: N802 (Qt override)
        self.cancel_match()
        if self.match_worker is not None or self.geodesic_worker is not None:
            self.thread_pool.waitForDone(10000)
        self._save_settings()
        for view in self.views.values():
            view.close_view()
        super().closeEvent(event)

    # ================================================================== messages

    def report_error(self, message: str) -> None:
        """Show a failure: status bar + a non-blocking warning dialog (the last one is `message_box`)."""
        self.last_message = message
        self.statusBar().showMessage(message, STATUS_MESSAGE_MS)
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
        """An informational status-bar message."""
        self.last_message = message
        self.statusBar().showMessage(message, STATUS_MESSAGE_MS)

    # ================================================================== opening files

    def _ask_open(self, title: str, file_filter: str) -> str | None:
        start = self.settings.value("last_dir", str(Path.home()))
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, title, start, file_filter)
        if path:
            self.settings.setValue("last_dir", str(Path(path).parent))
        return path or None

    def _ask_save(self, title: str, default_name: str, file_filter: str) -> tuple[str | None, str]:
        start = Path(self.settings.value("last_dir", str(Path.home()))) / default_name
        path, chosen_filter = QtWidgets.QFileDialog.getSaveFileName(self, title, str(start), file_filter)
        if path:
            self.settings.setValue("last_dir", str(Path(path).parent))
        return (path or None), chosen_filter

    @guarded
    def open_mesh_dialog(self, side: Side) -> None:
        path = self._ask_open(f"Open {Side(side).value} mesh", MESH_FILTER)
        if path:
            self.open_mesh(side, path)

    @guarded
    def open_map_dialog(self, _checked: bool = False) -> None:
        path = self._ask_open("Open correspondence", OPEN_MAP_FILTER)
        if path:
            self.open_map(path)

    @guarded
    def open_ground_truth_dialog(self, _checked: bool = False) -> None:
        for side in (Side.SOURCE, Side.TARGET):
            if self.state.mesh(side) is None:
                raise ValueError("open both meshes before their ground truth")
            path = self._ask_open(f"Ground truth of the {side.value} ({self.state.mesh(side).name}.vts)", VTS_FILTER)
            if not path:
                return
            self.open_vts(side, path)

    @guarded
    def open_symmetric_dialog(self, _checked: bool = False) -> None:
        path = self._ask_open("Mirrored ground truth of the source (.sym.vts)", VTS_FILTER)
        if path:
            self.open_symmetric_ground_truth(path)

    @guarded
    def open_mesh(self, side: Side, path) -> bool:
        """Load a mesh onto a side (plus its .vts / .sym.vts when found beside it). False on failure."""
        side = Side(side)
        started = time.perf_counter()
        mesh = self.state.load_mesh(side, path)
        self._remember(side.value, path)
        found = self._load_ground_truth_beside(side, path)
        note = f"; {', '.join(found)} found beside it" if found else ""
        warnings = f" ({len(mesh.warnings)} repairs: {'; '.join(mesh.warnings)})" if mesh.warnings else ""
        self.report(f"Opened {side.value} {Path(path).name}: {len(mesh.input_vertices)} vertices in "
                    f"{time.perf_counter() - started:.2f} s{note}{warnings}")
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
            found.append(f"ground truth not used ({_one_line(error)})")
        return found

    @guarded
    def open_map(self, path) -> bool:
        self.state.load_map(path)
        self._remember("map", path)
        self.report(f"Opened correspondence {Path(path).name}")
        return True

    @guarded
    def open_vts(self, side: Side, path) -> bool:
        side = Side(side)
        self._remember(f"{side.value}_gt", path)
        self.state.load_vts(side, path)
        self.report(f"Opened {side.value} ground truth {Path(path).name}")
        return True

    @guarded
    def open_symmetric_ground_truth(self, path) -> bool:
        self._remember("sym_gt", path)
        self.state.load_symmetric_ground_truth(path)
        self.report(f"Opened mirrored ground truth {Path(path).name}")
        return True

    @guarded
    def open_path(self, side: Side, path) -> bool:
        """Open any supported file dropped on (or meant for) a side: mesh -> that side, map -> the pair,
        .vts -> that side's ground truth, .sym.vts -> the source's mirrored ground truth."""
        kind = file_kind(path)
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
        """Keyword options for matcher.match from the options dock (with "Fast match" the matcher ignores the
        cross-check and fusion boxes: ``MatchOptions.fast``)."""
        return {
            "features": self.features_box.currentData(),
            "recovery": self.recovery_box.currentData(),
            "refine": self.refine_box.isChecked(),
            "adapt_steps": self.adapt_box.value(),
            "compare_c_only": self.compare_box.isChecked() and self.recovery_box.currentData() == "cq",
            "wks_check": self.wks_check_box.isChecked(),
            "fuse": self.fuse_box.isChecked(),
            "fast": self.fast_box.isChecked(),
        }

    def _update_option_boxes(self, _checked: bool = False) -> None:
        """The cross-check box is live unless the fast preset is on; the fusion box only with the cross-check."""
        fast = self.fast_box.isChecked()
        self.wks_check_box.setEnabled(not fast)
        self.fuse_box.setEnabled(not fast and self.wks_check_box.isChecked())

    @property
    def is_matching(self) -> bool:
        return self.match_worker is not None

    @guarded
    def start_match(self, _checked: bool = False) -> MatchWorker | None:
        """Run matcher.match on the loaded pair in the thread pool; returns the worker (None if not started)."""
        if self.is_matching:
            self.report("A match is already running")
            return None
        if not self.state.has_pair:
            raise ValueError("open a source and a target mesh before matching")
        worker = MatchWorker(self.state.source, self.state.target, self.match_options())
        worker.signals.progress.connect(self._on_match_progress)
        worker.signals.finished.connect(self._on_match_finished)
        worker.signals.failed.connect(self._on_match_failed)
        worker.signals.cancelled.connect(self._on_match_cancelled)
        self.match_worker = worker
        self.statusBar().setToolTip("")
        self._match_started_at = time.perf_counter()
        self.progress_bar.setValue(0)
        self.progress_bar.show()
        self.cancel_button.show()
        self.cancel_button.setEnabled(True)
        self._update_actions()
        self.report("Matching...")
        self.thread_pool.start(worker)
        return worker

    def cancel_match(self, _checked: bool = False) -> None:
        if self.match_worker is not None and not self.match_worker.cancel_requested:
            self.match_worker.cancel()
            self.cancel_button.setEnabled(False)
            self.report("Cancelling the match...")

    def _on_match_progress(self, stage: str, fraction: float) -> None:
        self.progress_bar.setValue(round(1000 * max(0.0, min(1.0, fraction))))
        self.progress_bar.setFormat(f"{stage} %p%")
        if not (self.match_worker and self.match_worker.cancel_requested):
            self.statusBar().showMessage(f"Matching: {stage}")

    def _end_match(self, outcome: str) -> None:
        self.match_worker = None
        self.progress_bar.hide()
        self.cancel_button.hide()
        self._update_actions()
        self.match_ended.emit(outcome)

    @guarded
    def _on_match_finished(self, correspondence) -> None:
        elapsed = time.perf_counter() - self._match_started_at
        if correspondence.source is not self.state.source or correspondence.target is not self.state.target:
            self._end_match("discarded")
            self.report("The meshes changed while matching: result discarded")
            return
        try:
            self.state.set_correspondence(correspondence)
        finally:
            self._end_match("finished")
        warnings = correspondence.warnings
        notes = f"; {len(warnings)} warning{'s' * (len(warnings) > 1)} (hover here)" if warnings else ""
        self.statusBar().setToolTip("\n".join(warnings))
        self.report(
            f"Matched in {elapsed:.1f} s with {correspondence.describe()}{notes}"
        )
        self.match_completed.emit(correspondence)

    def _on_match_failed(self, message: str) -> None:
        self._end_match("failed")
        self.report_error(f"Match failed: {message}")

    def _on_match_cancelled(self) -> None:
        self._end_match("cancelled")
        self.report("Match cancelled")

    # ================================================================== geodesic error

    @guarded
    def set_geodesic_error(self, use: bool) -> None:
        """Switch errors between Euclidean and geodesic (computed in the background when first needed)."""
        self.geodesic_box.setChecked(use)
        if use != self.state.use_geodesic_error:
            self.state.set_use_geodesic_error(use)

    def _start_geodesics_if_needed(self) -> None:
        if self.geodesic_worker is not None or not self.state.needs_geodesics():
            return
        worker = TaskWorker(compute_target_geodesics, self.state.target, self.state.ground_truth.target_ids)
        worker.signals.finished.connect(self._on_geodesics_ready)
        worker.signals.failed.connect(self._on_geodesics_failed)
        self.geodesic_worker = worker
        self.report(f"Computing geodesic distances on {self.state.target.name}...")
        self.thread_pool.start(worker)

    @guarded
    def _on_geodesics_ready(self, geodesics) -> None:
        self.geodesic_worker = None
        self.state.set_geodesics(geodesics)
        if self.state.error_is_geodesic:
            self.report(f"Geodesic distances on {self.state.target.name} ready")
        self._start_geodesics_if_needed()   # the target or its ground truth changed meanwhile

    def _on_geodesics_failed(self, message: str) -> None:
        self.geodesic_worker = None
        self.report_error(f"Geodesic distances failed (errors stay Euclidean): {message}")

    # ================================================================== state -> views

    @guarded
    def _on_state_changed(self, what: str) -> None:
        if what in ("source", "target"):
            self.views[Side(what)].set_mesh(self.state.mesh(what))
            self._refresh_styles()
            self._refresh_picks()
        elif what in ("map", "ground_truth", "mode"):
            self._refresh_styles()
            if what != "mode":
                self._refresh_picks()
        elif what == "picks":
            self._refresh_picks()
        if what in ("target", "ground_truth"):
            self._start_geodesics_if_needed()
        self._update_actions()
        self._render_views()

    def _refresh_everything(self) -> None:
        for side, view in self.views.items():
            if self.state.mesh(side) is not None:
                view.set_mesh(self.state.mesh(side))
        self._refresh_styles()
        self._refresh_picks()
        self._update_actions()
        self._render_views()

    def _refresh_styles(self) -> None:
        self._refresh_mode_box()
        if not self.state.has_pair:
            self.metrics_label.setText("")
            self._update_title()
            return
        style = pair_style(self.state)
        self.views[Side.SOURCE].show_style(style.source)
        self.views[Side.TARGET].show_style(style.target)
        self.metrics_label.setText(style.summary)
        self._update_title()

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

    def _refresh_picks(self) -> None:
        picks = self.state.picks
        labels = [str(pick.number) for pick in picks]
        last = picks[-1] if picks else None
        for side, view in self.views.items():
            vertices = [pick.source_vertex if side is Side.SOURCE else pick.target_vertex for pick in picks]
            current = None if last is None else vertices[-1]
            view.set_markers(vertices, labels, current)
        self.pick_list.clear()
        for pick in picks:
            target = pick.target_vertex if pick.target_vertex >= 0 else "?"
            source = pick.source_vertex if pick.source_vertex >= 0 else "?"
            error = self.state.pick_error(pick)
            error_text = f"  err {100 * error:.2f}" if error is not None else ""
            self.pick_list.addItem(f"{pick.number:>3}  S {source} -> T {target}  ({pick.side.value}){error_text}")
        if picks:
            self.pick_list.setCurrentRow(len(picks) - 1)
        self.info_label.setText(self.state.pick_description(last) if last else "Click a vertex on either mesh.")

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

    # ================================================================== picking

    @guarded
    def _on_view_pick(self, side: Side, vertex: int) -> None:
        self.state.add_pick(side, vertex)

    @guarded
    def undo_pick(self, _checked: bool = False) -> None:
        if self.state.undo_pick() is None:
            self.report("No pick to undo")

    @guarded
    def clear_picks(self, _checked: bool = False) -> None:
        self.state.clear_picks()

    # ================================================================== cameras

    @guarded
    def set_cameras_linked(self, linked: bool) -> None:
        """Share one camera between the views (moving one moves the other) or give each its own."""
        source, target = (self.views[side].plotter for side in (Side.SOURCE, Side.TARGET))
        for style, tag in self._camera_observers:
            style.RemoveObserver(tag)
        self._camera_observers = []
        if linked:
            target.renderer.camera = source.renderer.camera
            for this, other in ((source, target), (target, source)):
                style = this.iren.interactor.GetInteractorStyle()
                for event in ("InteractionEvent", "EndInteractionEvent"):
                    tag = style.AddObserver(event, functools.partial(self._follow_camera, other))
                    self._camera_observers.append((style, tag))
        else:
            target.renderer.camera = source.renderer.camera.copy()
        self.cameras_linked = linked
        self.link_action.setChecked(linked)
        self._render_views()

    def _follow_camera(self, other, _caller, _event) -> None:
        """Redraw the partner view after an interaction moved the shared camera (a plain click does not)."""
        camera = other.renderer.camera
        pose = (camera.position, camera.focal_point, camera.up, camera.parallel_scale)
        if pose != self._drawn_camera_pose:
            self._drawn_camera_pose = pose
            other.interactor.update()

    def _render_views(self) -> None:
        """Schedule one redraw of each view (merged by Qt into a single frame per view)."""
        for view in self.views.values():
            view.render()

    @guarded
    def reset_view(self, _checked: bool = False) -> None:
        from app.surface import three_quarter_view

        for view in self.views.values():
            if view.has_mesh:
                three_quarter_view(view.plotter)
                if self.cameras_linked:
                    break
        self._render_views()

    # ================================================================== exports

    def _require_pair(self) -> None:
        if not self.state.has_pair:
            raise ValueError("open both meshes first")

    def _default_stem(self) -> str:
        names = [mesh.name for mesh in (self.state.source, self.state.target) if mesh is not None]
        return "_to_".join(names) or "corrview"

    @guarded
    def export_map_dialog(self, _checked: bool = False) -> None:
        if not self.state.has_map:
            raise ValueError("no correspondence to export: run Match or open a map first")
        path, chosen = self._ask_save("Export correspondence", f"{self._default_stem()}.txt",
                                      ";;".join(MAP_FILTERS.values()))
        if path:
            self.export_map(path, next((fmt for fmt, text in MAP_FILTERS.items() if text == chosen), None))

    @guarded
    def export_map(self, path, fmt: str | None = None) -> Path:
        path = Path(path)
        if fmt and path.suffix.lower() != f".{fmt}":
            path = path.with_name(path.name + f".{fmt}")
        written = self.state.export_map(path, fmt=fmt)
        self.report(f"Correspondence written to {written}")
        return written

    @guarded
    def export_landmarks_dialog(self, _checked: bool = False) -> None:
        if not self.state.picks:
            raise ValueError("no picks to export: click vertices first")
        path, _ = self._ask_save("Export landmarks", f"{self._default_stem()}_landmarks.csv",
                                 "CSV (*.csv);;Text, source_vertex target_vertex (*.txt)")
        if path:
            written = self.state.export_landmarks(path)
            self.report(f"{len(self.state.picks)} landmarks written to {written}")

    def screenshot(self) -> np.ndarray:
        """Both views side by side, (h, w, 3) uint8."""
        return export.side_by_side([self.views[Side.SOURCE].screenshot(), self.views[Side.TARGET].screenshot()])

    @guarded
    def export_screenshot(self, path) -> Path:
        self._require_pair()
        written = export.write_png(path, self.screenshot())
        self.report(f"Screenshot written to {written}")
        return written

    @guarded
    def export_screenshot_dialog(self, _checked: bool = False) -> None:
        path, _ = self._ask_save("Export screenshot", f"{self._default_stem()}.png", "PNG image (*.png)")
        if path:
            self.export_screenshot(path if path.lower().endswith(".png") else path + ".png")

    @guarded
    def export_ply(self, path) -> tuple[Path, Path]:
        self._require_pair()
        written = export.export_colored_ply(self.state, pair_style(self.state), path)
        self.report(f"Colored meshes written to {written[0].name} and {written[1].name}")
        return written

    @guarded
    def export_ply_dialog(self, _checked: bool = False) -> None:
        path, _ = self._ask_save("Export colored meshes (writes <name>_source.ply and <name>_target.ply)",
                                 f"{self._default_stem()}.ply", "PLY mesh (*.ply)")
        if path:
            self.export_ply(path)

    @guarded
    def export_obj(self, path) -> tuple[Path, ...]:
        written = export.export_textured_obj_pair(self.state, path)
        self.report(f"Textured OBJ pair written: {', '.join(item.name for item in written)}")
        return written

    @guarded
    def export_obj_dialog(self, _checked: bool = False) -> None:
        path, _ = self._ask_save("Export textured OBJ pair (OBJ + MTL + checker PNG)",
                                 f"{self._default_stem()}.obj", "OBJ mesh (*.obj)")
        if path:
            self.export_obj(path)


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
            window.report_error(f"Unexpected error: {_one_line(value)}")
            if window.message_box is not None:
                window.message_box.setDetailedText(text)

    sys.excepthook = hook
