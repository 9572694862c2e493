"""The "Landmarks" dock: landmark mode, the landmark pairs, Rematch, and the pair's map history.

The buttons show the window's actions (landmark mode, suggest, move, delete, undo, redo, load, save, rematch, undo
rematch, redo rematch), so their shortcuts and enabled states are the window's. Choosing a row of a list is reported through
``landmark_selected(number or None)`` and ``map_chosen(index)``.
"""
from __future__ import annotations

from PySide6 import QtCore, QtGui, QtWidgets

from app.landmarks import landmark_color
from app.state import PairState

HINT_OFF = "Landmark mode is off: clicks pick vertices. Press L to place landmark pairs."
HINT_PLACE = "Click a vertex on one mesh, then its partner on the other."
HINT_MOVE = "Click the new position of landmark {number} on either mesh."


class LandmarksPanel(QtWidgets.QDockWidget):
    landmark_selected = QtCore.Signal(object)
    map_chosen = QtCore.Signal(int)

    def __init__(self, actions: dict[str, QtGui.QAction], parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__("Landmarks", parent)
        self.setObjectName("landmarks_dock")
        self._showing = False
        self.hint_label = QtWidgets.QLabel(HINT_OFF)
        self.hint_label.setObjectName("landmark_hint")
        self.hint_label.setWordWrap(True)
        self.landmark_list = QtWidgets.QListWidget()
        self.landmark_list.setObjectName("landmark_list")
        self.landmark_list.currentRowChanged.connect(self._on_row_changed)
        self.history_list = QtWidgets.QListWidget()
        self.history_list.setObjectName("map_history")
        self.history_list.itemActivated.connect(lambda item: self.map_chosen.emit(self.history_list.row(item)))
        self.history_list.itemClicked.connect(lambda item: self.map_chosen.emit(self.history_list.row(item)))
        self.buttons: dict[str, QtWidgets.QToolButton] = {}

        layout = QtWidgets.QVBoxLayout()
        layout.addLayout(self._button_row(actions, ("mode", "suggest", "rematch")))
        layout.addWidget(self.hint_label)
        layout.addWidget(self.landmark_list, stretch=2)
        layout.addLayout(self._button_row(actions, ("move", "delete", "undo", "redo")))
        layout.addLayout(self._button_row(actions, ("load", "save")))
        layout.addWidget(QtWidgets.QLabel("Maps of this pair (click one to show it again):"))
        layout.addWidget(self.history_list, stretch=1)
        layout.addLayout(self._button_row(actions, ("undo_map", "redo_map")))
        holder = QtWidgets.QWidget()
        holder.setLayout(layout)
        self.setWidget(holder)

    def _button_row(self, actions: dict[str, QtGui.QAction], names: tuple[str, ...]) -> QtWidgets.QHBoxLayout:
        row = QtWidgets.QHBoxLayout()
        for name in names:
            button = QtWidgets.QToolButton()
            button.setDefaultAction(actions[name])
            button.setToolButtonStyle(QtCore.Qt.ToolButtonStyle.ToolButtonTextOnly)
            button.setSizePolicy(QtWidgets.QSizePolicy.Policy.Expanding, QtWidgets.QSizePolicy.Policy.Fixed)
            row.addWidget(button)
            self.buttons[name] = button
        return row

    def show_state(self, state: PairState) -> None:
        """List the landmarks (selected row = selected landmark) and the map history (current map selected)."""
        landmarks = state.landmarks
        self._showing = True
        try:
            self.landmark_list.clear()
            for landmark in landmarks:
                item = QtWidgets.QListWidgetItem(landmarks.describe(landmark))
                item.setData(QtCore.Qt.ItemDataRole.UserRole, landmark.number)
                item.setForeground(QtGui.QColor(*landmark_color(landmark.number)).darker(130))
                self.landmark_list.addItem(item)
            numbers = [landmark.number for landmark in landmarks]
            self.landmark_list.setCurrentRow(numbers.index(landmarks.selected) if landmarks.selected in numbers
                                             else -1)
            self.history_list.clear()
            for index, entry in enumerate(state.map_history):
                marker = "> " if index == state.map_index else "   "
                self.history_list.addItem(f"{marker}{index + 1}. {entry.label}")
            self.history_list.setCurrentRow(state.map_index)
        finally:
            self._showing = False
        if not landmarks.active:
            self.hint_label.setText(HINT_OFF)
        elif landmarks.moving and landmarks.selected is not None:
            self.hint_label.setText(HINT_MOVE.format(number=landmarks.selected))
        elif landmarks.pending is not None:
            other = "target" if landmarks.pending.side.value == "source" else "source"
            self.hint_label.setText(f"Landmark {landmarks.next_number}: {landmarks.pending.side.value} vertex "
                                    f"{landmarks.pending.vertex}. Now click its partner on the {other}.")
        else:
            self.hint_label.setText(HINT_PLACE)

    def _on_row_changed(self, row: int) -> None:
        if self._showing:
            return
        item = self.landmark_list.item(row) if row >= 0 else None
        self.landmark_selected.emit(None if item is None else item.data(QtCore.Qt.ItemDataRole.UserRole))
