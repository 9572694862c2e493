"""The viewer as a new user meets it: the result panel, the status line, Help (F1, shortcuts, About), the first-run
hint, the legends of grey vertices and units, sparse ground truth spread over the surface."""
from __future__ import annotations

import numpy as np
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
    assert "Match (Ctrl+M)" in text and "Local confidence (round trip, seams)" in text and "no ground truth" in text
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


def test_grey_vertices_have_a_legend_and_sparse_errors_spread(matched_window, torus_correspondence):
    from scipy.spatial import cKDTree

    from app.modes import NO_GROUND_TRUTH, pair_style
    from app.state import ViewMode

    window, state = matched_window, matched_window.state
    n = len(torus_correspondence.source.input_vertices)
    sparse = np.arange(0, n, 25)
    wrong = np.roll(sparse, 3)   # errors that differ from one ground-truth point to the next
    state.set_ground_truth(sparse, wrong)
    window.set_view_mode(ViewMode.ERROR)
    style = pair_style(state).source
    assert style.nan_label == NO_GROUND_TRUTH and np.isnan(style.scalars).sum() == n - len(sparse)
    bar = next(iter(window.views[Side.SOURCE].plotter.scalar_bars.values()))
    assert bar.GetDrawNanAnnotation() and bar.GetNanAnnotation() == NO_GROUND_TRUTH

    assert window.spread_errors_action.isEnabled()
    window.spread_errors_action.trigger()
    assert state.spread_errors and window.spread_errors_action.isChecked()
    spread = pair_style(state).source
    assert spread.nan_label == "" and np.isfinite(spread.scalars).all()
    assert "spread from the nearest ground-truth point" in spread.title
    nearest = cKDTree(state.source_points[sparse]).query(state.source_points)[1]
    per_point = state.errors().per_vertex[sparse]
    np.testing.assert_allclose(spread.scalars, 100.0 * per_point[nearest])
    bar = next(iter(window.views[Side.SOURCE].plotter.scalar_bars.values()))
    assert not bar.GetDrawNanAnnotation()

    state.set_ground_truth(window.state.source_vts, window.state.target_vts, sym_source_ids=wrong)
    window.set_view_mode(ViewMode.MIRROR)
    assert pair_style(state).source.nan_label == NO_GROUND_TRUTH


def test_one_unit_in_every_legend(matched_window):
    from types import SimpleNamespace

    from app.modes import ERROR_CLIM, UNIT, _error_title, nice_upper, pair_style, tick_format
    from app.state import ViewMode

    window, state = matched_window, matched_window.state
    for mode in (ViewMode.ERROR, ViewMode.DISAGREEMENT, ViewMode.CONFIDENCE):
        window.set_view_mode(mode)
        style = pair_style(state).source
        assert style.title.count(UNIT) == 1 and style.title.count("x100") == 1, style.title
        assert style.clim[1] == nice_upper(style.clim[1]), "round ends"
        bar = window.views[Side.SOURCE].plotter.scalar_bars[style.title]
        assert bar.GetNumberOfLabels() == 6 and bar.GetLabelFormat() == tick_format(style.clim)
        assert bar.GetTextPosition() == bar.PrecedeScalarBar, "ticks under the bar, the title above"
    window.set_view_mode(ViewMode.ERROR)
    style = pair_style(state).source
    assert style.clim == ERROR_CLIM == (0.0, 25.0)
    np.testing.assert_allclose(style.scalars, 100.0 * state.errors().per_vertex)
    assert "x100" in window.metrics_label.text()
    geodesic = SimpleNamespace(error_is_geodesic=True, spread_errors=False)
    assert _error_title(geodesic) == f"Error (geodesic, heat-method approximation), {UNIT}"
    assert [nice_upper(value) for value in (0.3, 7.0, 10.0, 12.0, 23.0, 31.0)] == [0.5, 10.0, 10.0, 20.0, 25.0, 50.0]
    assert [tick_format(clim) for clim in ((0, 25), (0, 2.5), (0, 0.5), (0, 10))] == ["%.0f", "%.1f", "%.1f", "%.0f"]


def animal(legs_up: bool = False, length: float = 2.0):
    """(vertices, faces) of a surface whose area sits high, as a body above thin legs: a sphere narrowed towards its
    bottom (+Y up), `length` long along X; upside down with `legs_up`."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3)
    vertices = sphere.vertices.copy()
    radius = 0.1 + 0.9 * ((vertices[:, 1] + 1) / 2) ** 2
    vertices[:, 0] *= radius * length / 2
    vertices[:, 2] *= radius * 0.5
    if legs_up:
        vertices[:, 1] *= -1
        return vertices, sphere.faces[:, ::-1]
    return vertices, sphere.faces


def test_up_axis_guess():
    from app.cameras import guess_up_axis, up_vector

    assert guess_up_axis(*animal()) == "+Y"
    assert guess_up_axis(*animal(legs_up=True)) == "-Y"
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=2)
    assert guess_up_axis(sphere.vertices, sphere.faces) == "+Y", "no evidence: the convention"
    np.testing.assert_array_equal(up_vector("-Z"), (0, 0, -1))
    with pytest.raises(ValueError, match="unknown up axis 'x'"):
        up_vector("x")


def _inside_view(view, vertices) -> bool:
    renderer = view.plotter.renderer
    width, height = renderer.GetSize()
    for point in vertices:
        renderer.SetWorldPoint(*point, 1.0)
        renderer.WorldToDisplay()
        x, y, _ = renderer.GetDisplayPoint()
        if not (0 <= x <= width and 0 <= y <= height):
            return False
    return True


def test_up_axis_remembered_per_folder_and_reset_frames_each_mesh(window, settings, tmp_path, qtbot):
    from app.cameras import folder_key
    from tests.meshfiles import write_off

    folder = tmp_path / "animals"
    folder.mkdir()
    upside = write_off(folder / "upside_down.off", *animal(legs_up=True))
    long_one = write_off(folder / "long.off", *animal(length=6.0))
    assert window.open_mesh(Side.SOURCE, upside) and window.open_mesh(Side.TARGET, long_one)
    source, target = window.views[Side.SOURCE], window.views[Side.TARGET]
    assert (source.up_axis, target.up_axis) == ("-Y", "+Y")
    np.testing.assert_allclose(source.plotter.camera.up, (0, -1, 0), atol=1e-6)

    for linked in (True, False):
        window.set_cameras_linked(linked)
        window.reset_view()
        qtbot.wait(50)
        for view in (source, target):
            assert _inside_view(view, view.display_points), (linked, view.side)
        for view in (source, target):   # linked or not, each camera aims at its own mesh's box
            middle = np.asarray(view.mesh_bounds).reshape(3, 2).mean(axis=1)
            np.testing.assert_allclose(view.plotter.camera.focal_point, middle, atol=1e-6)

    window.set_up_axis("+Z")
    assert settings.value(folder_key(upside)) == "+Z" and window.up_axis_actions["+Z"].isChecked()
    np.testing.assert_allclose(target.plotter.camera.up, (0, 0, 1), atol=1e-6)
    assert window.open_mesh(Side.SOURCE, long_one)
    assert source.up_axis == "+Z", "remembered for the folder"
    window.set_up_axis("auto")
    assert settings.value(folder_key(upside)) is None and source.up_axis == "+Y"


def test_swap_source_and_target(matched_window, torus_correspondence):
    window, state = matched_window, matched_window.state
    source, target = state.source, state.target
    s2t, t2s = state.source_to_target.copy(), state.target_to_source.copy()
    n = len(source.input_vertices)
    state.set_ground_truth(np.arange(n), np.roll(np.arange(n), 1))
    gt_source, gt_target = state.source_vts.copy(), state.target_vts.copy()
    state.landmarks.set_pairs([(3, 7), (10, 20)])
    state.add_pick(Side.SOURCE, 5)
    assert window.swap_action.isEnabled()
    window.swap_action.trigger()
    assert state.source is target and state.target is source
    np.testing.assert_array_equal(state.source_to_target, t2s)
    np.testing.assert_array_equal(state.target_to_source, s2t)
    np.testing.assert_array_equal(state.source_vts, gt_target)
    np.testing.assert_array_equal(state.target_vts, gt_source)
    np.testing.assert_array_equal(state.landmarks.pairs(), [(7, 3), (20, 10)])
    assert not state.picks and state.current_map_entry.label == "Swapped map"
    assert window.views[Side.SOURCE].title.startswith(f"Source: {target.name}")
    assert window.last_message == f"Swapped: source {target.name}, target {source.name}"


def test_selecting_a_pick_row_highlights_it(matched_window):
    window, state = matched_window, matched_window.state
    source_view, target_view = window.views[Side.SOURCE], window.views[Side.TARGET]
    for vertex in (10, 200, 900):
        state.add_pick(Side.SOURCE, vertex)
    first = state.picks[0]
    np.testing.assert_allclose(source_view.marker_points()[0], source_view.display_points[900])
    window.pick_list.setCurrentRow(0)   # as a click on the row does
    np.testing.assert_allclose(source_view.marker_points()[0], source_view.display_points[first.source_vertex])
    np.testing.assert_allclose(target_view.marker_points()[0], target_view.display_points[first.target_vertex])
    assert f"Source {first.source_vertex}:" in window.info_label.text()
    assert len(source_view.marker_points("picks")) == 3, "every pick keeps its numbered marker"
    state.add_pick(Side.SOURCE, 30)
    np.testing.assert_allclose(source_view.marker_points()[0], source_view.display_points[30])


def test_ply_export_asks_for_a_stem(matched_window, tmp_path, monkeypatch):
    from app.dialogs import PLY_DIALOG_TITLE

    window, asked = matched_window, []

    def ask_save(title, default_name, file_filter):
        asked.append((title, default_name))
        return str(tmp_path / "pair"), file_filter

    monkeypatch.setattr(window.dialogs, "ask_save", ask_save)
    window.export_ply_action.trigger()
    assert len(asked) == 1 and asked[0][0] == PLY_DIALOG_TITLE and "<stem>_source.ply and <stem>_target.ply" in asked[0][0]
    assert asked[0][1] == f"{window.exports.default_stem()}_colored", "a stem, no extension"
    assert (tmp_path / "pair_source.ply").exists() and (tmp_path / "pair_target.ply").exists()
    assert window.last_message == "Colored meshes written to pair_source.ply and pair_target.ply"
