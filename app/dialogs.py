"""File dialogs of the window: open/save questions that remember the last folder, and the File > Export actions.

`Exports` writes what the window shows (the map, the picks as landmarks, a screenshot, colored PLY meshes, a
textured OBJ pair) to a given path and reports it; its ``*_dialog`` methods ask for the path first. Failures
become messages through ``report_error`` (`app.errors.guarded`).
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from PySide6 import QtCore, QtWidgets

from app import export
from app.errors import guarded
from app.modes import pair_style
from app.state import PairState

MESH_FILTER = "Meshes (*.off *.obj *.ply *.stl *.OFF *.OBJ *.PLY *.STL);;All files (*)"
MAP_FILTERS = {
    "txt": "CorrView text map (*.txt)",
    "npy": "NumPy array (*.npy)",
    "mat": "MATLAB file (*.mat)",
    "map": "BCICP map, 1-based (*.map)",
}
OPEN_MAP_FILTER = "Correspondences (*.txt *.npy *.mat *.map);;All files (*)"
VTS_FILTER = "Ground truth (*.vts);;All files (*)"
LANDMARKS_FILTER = "CSV (*.csv);;Text, source_vertex target_vertex (*.txt)"
OPEN_LANDMARKS_FILTER = "Landmark pairs (*.txt *.csv);;All files (*)"
SAVE_LANDMARKS_FILTER = "Landmark pairs, source_vertex target_vertex (*.txt)"


class FileDialogs:
    """Open and save dialogs over `parent` starting in the last folder used (QSettings ``last_dir``)."""

    def __init__(self, parent: QtWidgets.QWidget, settings: QtCore.QSettings) -> None:
        self.parent = parent
        self.settings = settings

    def _start(self) -> Path:
        return Path(self.settings.value("last_dir", str(Path.home())))

    def _remember_folder(self, path: str) -> None:
        if path:
            self.settings.setValue("last_dir", str(Path(path).parent))

    def ask_open(self, title: str, file_filter: str) -> str | None:
        """The chosen file, or None when the dialog was cancelled."""
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self.parent, title, str(self._start()), file_filter)
        self._remember_folder(path)
        return path or None

    def ask_save(self, title: str, default_name: str, file_filter: str) -> tuple[str | None, str]:
        """(chosen path or None, chosen filter)."""
        path, chosen_filter = QtWidgets.QFileDialog.getSaveFileName(self.parent, title,
                                                                    str(self._start() / default_name), file_filter)
        self._remember_folder(path)
        return (path or None), chosen_filter

    def ask_choice(self, title: str, label: str, items: list[str]) -> str | None:
        """One of `items` (the first preselected), or None when the dialog was cancelled."""
        item, accepted = QtWidgets.QInputDialog.getItem(self.parent, title, label, items, 0, False)
        return item if accepted else None


PLY_DIALOG_TITLE = "Export colored meshes: a name stem (writes <stem>_source.ply and <stem>_target.ply)"


class Exports:
    """The export actions over `state`; `screenshot(scale)` gives the image of both views `scale` times their size
    on screen with its caption, `view_size()` one view's (width, height) on screen, `report(message)` and
    `report_error(message)` tell the user."""

    def __init__(self, state: PairState, dialogs: FileDialogs, screenshot: Callable[[int], np.ndarray],
                 report: Callable[[str], None], report_error: Callable[[str], None],
                 view_size: Callable[[], tuple[int, int]] = lambda: (0, 0)) -> None:
        self.state = state
        self.dialogs = dialogs
        self.screenshot = screenshot
        self.report = report
        self.report_error = report_error
        self.view_size = view_size

    def default_stem(self) -> str:
        names = [mesh.name for mesh in (self.state.source, self.state.target) if mesh is not None]
        return "_to_".join(names) or "corrview"

    def _require_pair(self) -> None:
        if not self.state.has_pair:
            raise ValueError("open both meshes first")

    # ------------------------------------------------------------------ writing

    def write_map(self, path, fmt: str | None = None) -> Path:
        """The correspondence in `fmt` (default: from the extension; the extension is added when it differs)."""
        path = Path(path)
        if fmt and path.suffix.lower() != f".{fmt}":
            path = path.with_name(path.name + f".{fmt}")
        written = self.state.export_map(path, fmt=fmt)
        self.report(f"Correspondence written to {written}")
        return written

    def write_landmarks(self, path) -> Path:
        written = self.state.export_landmarks(path)
        self.report(f"{len(self.state.picks)} landmarks written to {written}")
        return written

    def write_screenshot(self, path, scale: int = 1) -> Path:
        """Both views `scale` times their size on screen, with the legend caption, as PNG."""
        self._require_pair()
        image = self.screenshot(scale)
        written = export.write_png(path, image)
        self.report(f"Screenshot written to {written} ({image.shape[1]} x {image.shape[0]} pixels)")
        return written

    def write_ply(self, path) -> tuple[Path, Path]:
        self._require_pair()
        written = export.export_colored_ply(self.state, pair_style(self.state), path)
        self.report(f"Colored meshes written to {written[0].name} and {written[1].name}")
        return written

    def write_obj(self, path) -> tuple[Path, ...]:
        written = export.export_textured_obj_pair(self.state, path)
        self.report(f"Textured OBJ pair written: {', '.join(item.name for item in written)}")
        return written

    # ------------------------------------------------------------------ dialogs

    @guarded
    def map_dialog(self, _checked: bool = False) -> None:
        if not self.state.has_map:
            raise ValueError("no correspondence to export: run Match or open a map first")
        path, chosen = self.dialogs.ask_save("Export correspondence", f"{self.default_stem()}.txt",
                                             ";;".join(MAP_FILTERS.values()))
        if path:
            self.write_map(path, next((fmt for fmt, text in MAP_FILTERS.items() if text == chosen), None))

    @guarded
    def landmarks_dialog(self, _checked: bool = False) -> None:
        if not self.state.picks:
            raise ValueError("no picks to export: click vertices first")
        path, _ = self.dialogs.ask_save("Export landmarks", f"{self.default_stem()}_landmarks.csv", LANDMARKS_FILTER)
        if path:
            self.write_landmarks(path)

    @guarded
    def screenshot_dialog(self, _checked: bool = False) -> None:
        path, _ = self.dialogs.ask_save("Export screenshot", f"{self.default_stem()}.png", "PNG image (*.png)")
        if not path:
            return
        width, height = self.view_size()
        choices = {f"{scale}x: {scale * width} x {scale * height} pixels per view": scale
                   for scale in export.SCREENSHOT_SCALES}
        chosen = self.dialogs.ask_choice("Export screenshot", "Size of the image:", list(choices))
        if chosen is not None:
            self.write_screenshot(path if path.lower().endswith(".png") else path + ".png", choices[chosen])

    @guarded
    def ply_dialog(self, _checked: bool = False) -> None:
        path, _ = self.dialogs.ask_save(PLY_DIALOG_TITLE, f"{self.default_stem()}_colored", "PLY mesh pair (*.ply)")
        if path:
            self.write_ply(path)

    @guarded
    def obj_dialog(self, _checked: bool = False) -> None:
        path, _ = self.dialogs.ask_save("Export textured OBJ pair (OBJ + MTL + checker PNG)",
                                        f"{self.default_stem()}.obj", "OBJ mesh (*.obj)")
        if path:
            self.write_obj(path)
