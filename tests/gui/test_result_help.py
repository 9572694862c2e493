"""The viewer as a new user meets it: the result panel, the status line, Help (F1, shortcuts, About), the first-run
hint, the legends of grey vertices and units, sparse ground truth spread over the surface."""
from __future__ import annotations

import pytest

from app.state import Side

pytest.importorskip("pytestqt")
from PySide6 import QtCore, QtGui  # noqa: E402


def test_result_panel_says_how_the_map_was_made_and_copies(matched_window, torus_correspondence, qtbot):
    window = matched_window
    window._on_match_finished(torus_correspondence, 12.34)   # as the worker reports it
    text = window.result_dock.text
    correspondence = torus_correspondence
    assert "Time: 12.3 s" in text
    assert f"Candidate kept: {correspondence.trace.kept}" in text
    assert f"Round-trip inconsistency: {correspondence.inconsistency:.3f}" in text
    assert f"Orientation agreement: {correspondence.orientation:+.2f}" in text
    verdict = "RELIABLE" if correspondence.confidence.reliable else "NOT RELIABLE"
    assert f"Confidence: {verdict}: {correspondence.confidence.summary()}" in text
    for line in correspondence.trace.lines():
        assert line in text
    assert "Against ground truth: mean error" in text
    assert ("Warnings: none" in text) == (not correspondence.warnings)
    window.result_dock.copy_button.click()
    assert QtGui.QGuiApplication.clipboard().text() == text

    window.state.set_point_map(source_to_target=correspondence.source_to_target, label="Opened map.txt")
    text = window.result_dock.text
    assert "Opened map.txt" in text and "Time:" not in text and "Candidate kept" not in text
    window.state.undo_map()
    assert "Time: 12.3 s" in window.result_dock.text, "the time belongs to the map it was measured for"


def test_status_stays_and_does_not_overlap_the_metrics(matched_window, qtbot):
    window = matched_window
    window.report("Matched in 3.0 s with learned features")
    qtbot.wait(20)
    bar = window.statusBar()
    assert bar.currentMessage() == "", "no temporary message (it would vanish after a timeout)"
    assert window.status_label.text() == "Matched in 3.0 s with learned features"
    assert window.status_label.isVisible() and window.metrics_label.isVisible()
    label, metrics = window.status_label.geometry(), window.metrics_label.geometry()
    assert not label.intersects(metrics)
    window.state.clear_picks()
    assert window.status_label.text() == "Matched in 3.0 s with learned features"


def test_help_shortcuts_and_about(window, qtbot):
    from PySide6.QtTest import QTest

    import matcher
    from app.help_menu import weights_checksum
    from app.views import FIRST_RUN_HINT

    assert all(view.hint_visible for view in window.views.values()), "empty views say what to do"
    assert FIRST_RUN_HINT == "Open two meshes or drag them here, then Match"
    window.activateWindow()
    qtbot.waitActive(window)
    window.views[Side.SOURCE].plotter.setFocus()   # as after a click into the window (Xvfb gives no focus widget)
    qtbot.waitUntil(lambda: QtGui.QGuiApplication.focusObject() is not None, timeout=3000)
    QTest.keyPress(window.windowHandle(), QtCore.Qt.Key.Key_F1)
    QTest.keyRelease(window.windowHandle(), QtCore.Qt.Key.Key_F1)
    qtbot.waitUntil(lambda: window.help_window is not None and window.help_window.isVisible(), timeout=3000)
    text = window.help_window.browser.toPlainText()
    assert "Match (Ctrl+M)" in text and "Local confidence (round trip)" in text and "no ground truth" in text
    assert [action.text() for action in window.help_menu.actions()] == ["CorrView &Help", "&Keyboard Shortcuts",
                                                                       "&About CorrView"]

    window.reset_view_action.setShortcut(QtGui.QKeySequence("Ctrl+Alt+F9"))   # the list follows the actions
    table = window.show_shortcuts().table
    rows = {table.item(row, 0).text(): table.item(row, 1).text() for row in range(table.rowCount())}
    assert rows["Match"] == QtGui.QKeySequence("Ctrl+M").toString(QtGui.QKeySequence.SequenceFormat.NativeText)
    assert rows["Reset View"] == QtGui.QKeySequence("Ctrl+Alt+F9").toString(
        QtGui.QKeySequence.SequenceFormat.NativeText)
    assert "Landmark Mode" in rows and "CorrView Help" in rows and "Quit" in rows

    about = window.show_about().browser.toPlainText()
    checksum = weights_checksum()
    assert len(checksum) == 64 and checksum in about
    assert f"CorrView {matcher.__version__}" in about and "MIT" in about


def test_weights_checksum_says_why_it_is_unknown(tmp_path):
    from app.help_menu import weights_checksum

    assert weights_checksum(tmp_path / "missing.sha256").startswith("unknown (missing.sha256")
    other = tmp_path / "other.sha256"
    other.write_text("abc  something_else.pt\n")
    assert weights_checksum(other) == "unknown (other.sha256 names no diffusionnet_default.pt)"


def test_first_run_hint_goes_with_a_mesh(window, torus_correspondence):
    window.state.set_mesh(Side.SOURCE, torus_correspondence.source)
    assert not window.views[Side.SOURCE].hint_visible and window.views[Side.TARGET].hint_visible
