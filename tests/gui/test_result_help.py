"""The viewer as a new user meets it: the result panel, the status line, Help (F1, shortcuts, About), the first-run
hint, the legends of grey vertices and units, sparse ground truth spread over the surface."""
from __future__ import annotations

import pytest

pytest.importorskip("pytestqt")
from PySide6 import QtGui  # noqa: E402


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
