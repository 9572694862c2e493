"""The "Picks" dock: the picked vertex pairs as a list, the last one described, Undo / Clear / Export, and the
selected pick turned into a landmark ("Accept as landmark") or the start of one ("Wrong: set partner")."""
from __future__ import annotations

from PySide6 import QtCore, QtGui, QtWidgets

from app.state import PairState

NO_PICK_TEXT = "Click a vertex on either mesh."


def pick_line(state: PairState, pick) -> str:
    """One line of the list: number, source and target vertices ('?' where unmatched), side, error x100."""
    target = pick.target_vertex if pick.target_vertex >= 0 else "?"
    source = pick.source_vertex if pick.source_vertex >= 0 else "?"
    error = state.pick_error(pick)
    error_text = f"  err {100 * error:.2f}" if error is not None else ""
    return f"{pick.number:>3}  S {source} -> T {target}  ({pick.side.value}){error_text}"


class PicksPanel(QtWidgets.QDockWidget):
    """Signals: ``undo_requested()``, ``clear_requested()``, ``export_requested()``, ``accept_requested(row)``,
    ``partner_requested(row)`` (its buttons; row: the selected pick, -1 for none); ``pick_selected(row)`` when the user
    selects a row of the list."""

    undo_requested = QtCore.Signal()
    clear_requested = QtCore.Signal()
    export_requested = QtCore.Signal()
    accept_requested = QtCore.Signal(int)
    partner_requested = QtCore.Signal(int)
    pick_selected = QtCore.Signal(int)

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__("Picks", parent)
        self.setObjectName("picks_dock")
        self.info_label = QtWidgets.QLabel(NO_PICK_TEXT)
        self.info_label.setObjectName("pick_info")
        self.info_label.setWordWrap(True)
        self.info_label.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
        self.info_label.setFont(QtGui.QFontDatabase.systemFont(QtGui.QFontDatabase.SystemFont.FixedFont))
        self.pick_list = QtWidgets.QListWidget()
        self.pick_list.setObjectName("pick_list")
        self._listing = False
        self.pick_list.currentRowChanged.connect(self._on_row_changed)
        self.buttons = QtWidgets.QHBoxLayout()
        for text, signal in (("Undo", self.undo_requested), ("Clear", self.clear_requested),
                             ("Export...", self.export_requested)):
            button = QtWidgets.QPushButton(text)
            button.clicked.connect(lambda _checked=False, signal=signal: signal.emit())
            self.buttons.addWidget(button)
        self.landmark_buttons = QtWidgets.QHBoxLayout()
        self.accept_button = QtWidgets.QPushButton("Accept as landmark")
        self.accept_button.setToolTip("The selected pick and its mapped partner become a landmark pair")
        self.accept_button.clicked.connect(lambda _checked=False: self.accept_requested.emit(self.pick_list.currentRow()))
        self.partner_button = QtWidgets.QPushButton("Wrong: set partner")
        self.partner_button.setToolTip("Keep the vertex clicked; the next click on the other mesh sets its partner")
        self.partner_button.clicked.connect(
            lambda _checked=False: self.partner_requested.emit(self.pick_list.currentRow()))
        self.landmark_buttons.addWidget(self.accept_button)
        self.landmark_buttons.addWidget(self.partner_button)
        layout = QtWidgets.QVBoxLayout()
        layout.addWidget(self.info_label)
        layout.addWidget(self.pick_list, stretch=1)
        layout.addLayout(self.buttons)
        layout.addLayout(self.landmark_buttons)
        holder = QtWidgets.QWidget()
        holder.setLayout(layout)
        self.setWidget(holder)

    def show_picks(self, state: PairState) -> None:
        """List the picks of `state`, the last one selected and described."""
        picks = state.picks
        self._listing = True
        try:
            self.pick_list.clear()
            for pick in picks:
                self.pick_list.addItem(pick_line(state, pick))
            if picks:
                self.pick_list.setCurrentRow(len(picks) - 1)
        finally:
            self._listing = False
        self.describe(state, len(picks) - 1)
        self.accept_button.setEnabled(bool(picks))
        self.partner_button.setEnabled(bool(picks))

    def describe(self, state: PairState, row: int) -> None:
        """Describe pick `row` of `state` in the label above the list."""
        picks = state.picks
        self.info_label.setText(state.pick_description(picks[row]) if 0 <= row < len(picks) else NO_PICK_TEXT)

    def _on_row_changed(self, row: int) -> None:
        if not self._listing and row >= 0:
            self.pick_selected.emit(row)
