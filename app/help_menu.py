"""The Help menu's texts and windows: a short help (F1), the shortcut list built from the window's actions (so it
cannot go stale) and About (version, the bundled weights' checksum, license)."""
from __future__ import annotations

import html
from pathlib import Path

from PySide6 import QtCore, QtGui, QtWidgets

from app.state import ViewMode

WEIGHTS_CHECKSUM_FILE = Path(__file__).resolve().parents[1] / "resources" / "weights" / "diffusionnet_default.sha256"
WEIGHTS_FILE_NAME = "diffusionnet_default.pt"
LICENSE_NAME = "MIT"
FIRST_RUN_HINT = "Open two meshes or drag them here, then Match"

MODE_HELP = {
    ViewMode.COLOR: "a colour map of the target, pulled back to the source through the map",
    ViewMode.TEXTURE: "a checkerboard on the target, pulled back to the source (stretching and tearing show)",
    ViewMode.ERROR: "the distance, on the target, between each source vertex's match and its ground-truth "
                    "partner, x100 of sqrt(target area); grey: no ground truth there",
    ViewMode.FLIPS: "source triangles whose image is orientation-reversed (a mirrored map is mostly red)",
    ViewMode.MIRROR: "source vertices whose match is closer to the mirrored ground truth than to the direct one",
    ViewMode.DISAGREEMENT: "how far the C-only map and the C+Q map put each source vertex (x100)",
    ViewMode.CONFIDENCE: "how far the round trip source -> target -> source lands from each source vertex, or, "
                         "along a seam where the map tears the surface, how far apart it sends neighbours (x100); "
                         "bright: the map is unsure there",
}


def help_html() -> str:
    """The F1 help: what to do, the view modes, the mouse."""
    modes = "".join(f"<li><b>{html.escape(mode.label)}</b>: {html.escape(MODE_HELP[mode])}</li>" for mode in ViewMode)
    return (
        "<h3>CorrView: dense correspondence between two meshes</h3>"
        "<ol><li>Open a source and a target mesh (File, or drag the files onto a view; .vts ground truth beside a "
        "mesh is picked up).</li>"
        "<li>Match (Ctrl+M). The Result panel says how the map was made and whether it can be trusted.</li>"
        "<li>Look at it with <i>Show</i>; click a vertex on either mesh to see its match (Picks panel).</li>"
        "<li>Wrong in places? Landmark mode (L): click a vertex on one mesh, its partner on the other, then "
        "Rematch (Ctrl+Shift+M). Shift+L suggests where a landmark helps most.</li>"
        "<li>Export the map, the landmarks, a screenshot or coloured meshes (File).</li></ol>"
        f"<p><b>Show</b> (view modes; some need ground truth or a C-only map):</p><ul>{modes}</ul>"
        "<p><b>Mouse</b>: left drag rotates, right or middle drag pans, the wheel zooms, a left click picks; "
        "Reset View (Ctrl+R) fits both meshes. Help &gt; Keyboard Shortcuts lists every key.</p>")


def _plain(text: str) -> str:
    return text.replace("&&", "\0").replace("&", "").replace("\0", "&").rstrip(".")


def shortcut_rows(window: QtWidgets.QWidget) -> list[tuple[str, str, str]]:
    """(action, key sequence, what it does) of every action of `window` that has a shortcut, sorted by action."""
    rows = {}
    for action in window.findChildren(QtGui.QAction):
        keys = [sequence.toString(QtGui.QKeySequence.SequenceFormat.NativeText) for sequence in action.shortcuts()]
        keys = [key for key in keys if key]
        if keys and action.text():
            rows[_plain(action.text())] = (", ".join(keys), action.statusTip())
    return sorted((name, keys, tip) for name, (keys, tip) in rows.items())


def weights_checksum(path: Path = WEIGHTS_CHECKSUM_FILE) -> str:
    """The SHA-256 of the bundled weights as recorded beside them, or a one-line reason it is unknown."""
    try:
        for line in path.read_text(encoding="utf-8").splitlines():
            parts = line.split()
            if len(parts) == 2 and parts[1].lstrip("*") == WEIGHTS_FILE_NAME:
                return parts[0]
    except OSError as error:
        return f"unknown ({path.name}: {error.strerror or error})"
    return f"unknown ({path.name} names no {WEIGHTS_FILE_NAME})"


def about_html() -> str:
    import matcher

    return (f"<h3>CorrView {html.escape(matcher.__version__)}</h3>"
            "<p>Dense 3D shape correspondence: DiffusionNet features, functional maps, ZoomOut refinement.</p>"
            f"<p>Bundled model weights ({WEIGHTS_FILE_NAME}), SHA-256:<br><tt>{html.escape(weights_checksum())}</tt></p>"
            f"<p>License: {LICENSE_NAME}. Qt for Python (PySide6, LGPL), VTK and pyvista (BSD).</p>")


class TextWindow(QtWidgets.QDialog):
    """A non-modal window with a read-only rich text (the help and About) or a table (the shortcuts)."""

    def __init__(self, title: str, object_name: str, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle(title)
        self.setObjectName(object_name)
        self.setModal(False)
        self.layout_ = QtWidgets.QVBoxLayout(self)
        buttons = QtWidgets.QDialogButtonBox(QtWidgets.QDialogButtonBox.StandardButton.Close)
        buttons.rejected.connect(self.close)
        self.buttons = buttons

    def with_text(self, text_html: str) -> TextWindow:
        self.browser = QtWidgets.QTextBrowser()
        self.browser.setHtml(text_html)
        self.browser.setOpenExternalLinks(False)
        self.layout_.addWidget(self.browser)
        self.layout_.addWidget(self.buttons)
        self.resize(560, 520)
        return self

    def with_table(self, rows: list[tuple[str, ...]], headers: tuple[str, ...]) -> TextWindow:
        self.table = QtWidgets.QTableWidget(len(rows), len(headers))
        self.table.setHorizontalHeaderLabels(list(headers))
        self.table.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.verticalHeader().hide()
        for row, values in enumerate(rows):
            for column, value in enumerate(values):
                self.table.setItem(row, column, QtWidgets.QTableWidgetItem(value))
        self.table.resizeColumnsToContents()
        self.table.horizontalHeader().setStretchLastSection(True)
        self.layout_.addWidget(self.table)
        self.layout_.addWidget(self.buttons)
        self.resize(720, 520)
        return self


def show_window(window: TextWindow) -> TextWindow:
    """Show `window` non-modally (deleted when closed) and return it."""
    window.setAttribute(QtCore.Qt.WidgetAttribute.WA_DeleteOnClose)
    window.show()
    window.raise_()
    return window
