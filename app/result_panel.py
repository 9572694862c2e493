"""The "Result" dock: what the current map is and how far it can be trusted, permanently and copyable.

`result_lines(state, elapsed)` is the text (no Qt): how the map was made and in how long, the candidate kept and every
candidate and decision of the selection (``Correspondence.trace``), the round-trip inconsistency, the orientation
agreement, the confidence verdict (``Correspondence.confidence``), the metrics against ground truth and the
warnings. The dock shows it in a read-only text box with a Copy button; it changes only when the map changes.
"""
from __future__ import annotations

import math

from PySide6 import QtGui, QtWidgets

from app.modes import summary_text
from app.state import PairState

NO_RESULT_TEXT = "No map yet: open two meshes, then Match (Ctrl+M), or open a correspondence file."


def result_lines(state: PairState, elapsed: float | None = None, metrics: dict | None = None) -> list[str]:
    """The result panel's lines for the state's current map ([NO_RESULT_TEXT] without one). `elapsed`: seconds
    the match took (None: not matched here, or unknown); `metrics`: `app.modes.PairStyle.metrics`."""
    entry = state.current_map_entry
    if not state.has_map or entry is None:
        return [NO_RESULT_TEXT]
    count = len(state.map_history)
    lines = [f"Map {state.map_index + 1} of {count}: {entry.label}"]
    correspondence = entry.correspondence
    if elapsed is not None:
        lines.append(f"Time: {elapsed:.1f} s")
    if correspondence is None:
        lines.append("Made outside this window (a map file): no trace, inconsistency or confidence")
    else:
        describe = getattr(correspondence, "describe", None)
        if describe is not None:
            lines.append(f"Made with {describe()}")
        trace = getattr(correspondence, "trace", None)
        if trace is not None and getattr(trace, "kept", ""):
            lines.append(f"Candidate kept: {trace.kept}")
        inconsistency = getattr(correspondence, "inconsistency", float("nan"))
        orientation = getattr(correspondence, "orientation", float("nan"))
        if math.isfinite(inconsistency):
            lines.append(f"Round-trip inconsistency: {inconsistency:.3f} (0 for a bijection; good maps < ~0.1)")
        if math.isfinite(orientation):
            lines.append(f"Orientation agreement: {orientation:+.2f} (~+1 orientation kept, ~-1 mirrored)")
        confidence = getattr(correspondence, "confidence", None)
        if confidence is not None:
            verdict = "RELIABLE" if confidence.reliable else "NOT RELIABLE"
            lines.append(f"Confidence: {verdict}: {confidence.summary()}")
    if metrics:
        lines.append(f"Against ground truth: {summary_text(metrics, '; ')}")
    warnings = list(getattr(correspondence, "warnings", []) or [])
    lines.append(f"Warnings ({len(warnings)}):" if warnings else "Warnings: none")
    lines += [f"- {warning}" for warning in warnings]
    trace_lines = getattr(getattr(correspondence, "trace", None), "lines", None)
    if trace_lines is not None:
        steps = trace_lines()
        if steps:
            lines.append("Candidates and decisions:")
            lines += [f"  {line}" for line in steps]
    return lines


class ResultPanel(QtWidgets.QDockWidget):
    """The result text (`result_lines`) in a read-only box, selectable, with a Copy button (the whole text to the
    clipboard)."""

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__("Result", parent)
        self.setObjectName("result_dock")
        self.text_box = QtWidgets.QPlainTextEdit()
        self.text_box.setObjectName("result_text")
        self.text_box.setReadOnly(True)
        self.text_box.setLineWrapMode(QtWidgets.QPlainTextEdit.LineWrapMode.WidgetWidth)
        self.text_box.setMinimumHeight(90)
        self.copy_button = QtWidgets.QPushButton("Copy")
        self.copy_button.setObjectName("result_copy")
        self.copy_button.setToolTip("Copy the whole result to the clipboard")
        self.copy_button.clicked.connect(lambda _checked=False: self.copy())
        layout = QtWidgets.QVBoxLayout()
        layout.addWidget(self.text_box, stretch=1)
        row = QtWidgets.QHBoxLayout()
        row.addStretch(1)
        row.addWidget(self.copy_button)
        layout.addLayout(row)
        holder = QtWidgets.QWidget()
        holder.setLayout(layout)
        self.setWidget(holder)
        self.show_lines([NO_RESULT_TEXT])

    def show_lines(self, lines: list[str]) -> None:
        self.text_box.setPlainText("\n".join(lines))
        self.copy_button.setEnabled(lines != [NO_RESULT_TEXT])

    @property
    def text(self) -> str:
        return self.text_box.toPlainText()

    def copy(self) -> None:
        QtGui.QGuiApplication.clipboard().setText(self.text)
