"""The CorrView window under Xvfb: loading, matching in the worker, real mouse picks, modes, exports, errors."""
from __future__ import annotations

import sys

import numpy as np
import pytest
from PIL import Image

from app.state import Side, ViewMode
from matcher.io.correspondence_io import read_correspondence

pytest.importorskip("pytestqt")
from PySide6 import QtCore, QtGui  # noqa: E402
from PySide6.QtTest import QTest  # noqa: E402

from tests.gui.clicking import click, facing_vertex  # noqa: E402


def test_open_files_and_match_in_worker(window, torus_files, torus_correspondence, qtbot):
    assert window.open_mesh(Side.SOURCE, torus_files["source"])
    assert window.open_mesh(Side.TARGET, torus_files["target"])
    assert window.state.ground_truth is not None, "the .vts files beside the meshes are picked up"
    assert window.views[Side.TARGET].title == "Target: bent_torus  (1536 vertices)"
    progress = []
    window.progress_bar.valueChanged.connect(progress.append)
    window.activateWindow()
    qtbot.waitActive(window)
    with qtbot.waitSignal(window.match_completed, timeout=240_000) as finished:
        # the shortcut map sees key events sent to the QWindow (a widget target bypasses it under Xvfb)
        QTest.keyClick(window.windowHandle(), QtCore.Qt.Key.Key_M, QtCore.Qt.KeyboardModifier.ControlModifier)
        assert window.is_matching and window.progress_bar.isVisible()
    correspondence = finished.args[0]
    assert correspondence.options.features == "descriptors" and not correspondence.options.refine
    assert window.state.correspondence is correspondence and not window.is_matching
    assert not window.progress_bar.isVisible()
    assert progress and max(progress) == 1000
    assert window.state.c_only_source_to_target is not None
    assert set(window.state.available_modes()) == set(ViewMode) - {ViewMode.MIRROR}
    assert "mean error" in window.metrics_label.text() and "flipped area" in window.metrics_label.text()
    assert window.last_message.startswith("Matched in ")
    assert (f"with descriptors features (round-trip inconsistency {correspondence.inconsistency:.3f}, orientation "
            f"agreement {correspondence.orientation:+.2f})") in window.last_message


def test_cancel_stops_the_worker(window, torus_correspondence, qtbot):
    window.state.set_mesh(Side.SOURCE, torus_correspondence.source)
    window.state.set_mesh(Side.TARGET, torus_correspondence.target)
    with qtbot.waitSignal(window.match_ended, timeout=120_000) as ended:
        window.start_match()
        window.cancel_match()
    assert ended.args == ["cancelled"]
    assert not window.state.has_map and window.match_action.isEnabled()
    assert "cancelled" in window.last_message


def test_mouse_click_picks_vertex_and_marks_its_match(matched_window, torus_correspondence, qtbot):
    window = matched_window
    source_view, target_view = window.views[Side.SOURCE], window.views[Side.TARGET]
    vertex = facing_vertex(source_view)
    click(source_view, vertex)
    qtbot.waitUntil(lambda: len(window.state.picks) == 1, timeout=3000)
    pick = window.state.picks[0]
    matched = int(torus_correspondence.source_to_target[vertex])
    assert (pick.side, pick.source_vertex, pick.target_vertex) == (Side.SOURCE, vertex, matched)
    np.testing.assert_allclose(source_view.marker_points()[0], source_view.display_points[vertex])
    np.testing.assert_allclose(target_view.marker_points()[0], target_view.display_points[matched])
    assert f"Source {vertex}:" in window.info_label.text()
    assert "Error vs ground truth" in window.info_label.text()

    target_vertex = facing_vertex(target_view)
    click(target_view, target_vertex)
    qtbot.waitUntil(lambda: len(window.state.picks) == 2, timeout=3000)
    pick = window.state.picks[1]
    partner = int(torus_correspondence.target_to_source[target_vertex])
    assert (pick.number, pick.side, pick.source_vertex, pick.target_vertex) == (2, Side.TARGET, partner, target_vertex)
    np.testing.assert_allclose(source_view.marker_points()[0], source_view.display_points[partner])
    assert len(source_view.marker_points("picks")) == 2 and window.pick_list.count() == 2

    position = source_view.screen_position(vertex)
    interactor = source_view.plotter.interactor
    QTest.mousePress(interactor, QtCore.Qt.MouseButton.LeftButton, QtCore.Qt.KeyboardModifier.NoModifier, position)
    QTest.mouseMove(interactor, position + QtCore.QPoint(40, 25))
    QTest.mouseRelease(interactor, QtCore.Qt.MouseButton.LeftButton, QtCore.Qt.KeyboardModifier.NoModifier,
                       position + QtCore.QPoint(40, 25))
    qtbot.wait(100)
    assert len(window.state.picks) == 2, "a drag rotates, it does not pick"

    window.undo_pick()
    assert len(window.state.picks) == 1 and window.pick_list.count() == 1
    window.clear_picks()
    assert source_view.marker_points().size == 0 and target_view.marker_points().size == 0


def test_screenshot_shows_the_colormap(matched_window, tmp_path):
    window = matched_window
    target_image = window.views[Side.TARGET].screenshot()
    assert len(np.unique(target_image.reshape(-1, 3), axis=0)) > 1000
    path = window.export_screenshot(tmp_path / "pair.png")
    image = np.asarray(Image.open(path))
    assert image.shape[1] > 2 * target_image.shape[1] - 10 and image.std() > 20


def test_every_mode_draws(matched_window):
    window = matched_window
    source_view = window.views[Side.SOURCE]
    for mode in window.state.available_modes():
        window.set_view_mode(mode)
        assert window.mode_box.currentData() == mode
        image = source_view.screenshot()
        assert image.reshape(-1, 3).std(axis=0).max() > 10, mode
        has_bar = mode in (ViewMode.ERROR, ViewMode.FLIPS, ViewMode.DISAGREEMENT, ViewMode.CONFIDENCE)
        assert len(source_view.plotter.scalar_bars) == int(has_bar), mode
    assert "flipped area" in window.metrics_label.text()
    window.state.set_ground_truth(window.state.source_vts, window.state.target_vts, window.state.source_vts)
    window.set_view_mode(ViewMode.MIRROR)
    assert window.mode_box.currentData() == ViewMode.MIRROR and "mirrored gt 0.0%" in window.metrics_label.text()


def test_exports(matched_window, torus_correspondence, tmp_path):
    import trimesh

    window = matched_window
    for fmt in ("txt", "npy", "mat", "map"):
        written = window.export_map(tmp_path / "exported", fmt)
        assert written.suffix == f".{fmt}"
        loaded = read_correspondence(written, source_vertices=1536, target_vertices=1536)
        assert np.array_equal(loaded.point_map, torus_correspondence.source_to_target)
    window.open_map(tmp_path / "exported.mat")
    assert np.array_equal(window.state.source_to_target, torus_correspondence.source_to_target)

    source_ply, target_ply = window.export_ply(tmp_path / "colored.ply")
    source_colors, target_colors = (trimesh.load(path, process=False).visual.vertex_colors
                                    for path in (source_ply, target_ply))
    assert len(target_colors) == 1536 and len(np.unique(target_colors, axis=0)) > 1000
    assert np.array_equal(source_colors, target_colors[torus_correspondence.source_to_target])
    written = window.export_obj(tmp_path / "textured.obj")
    assert {path.name for path in written} == {"textured_source.obj", "textured_target.obj", "textured.mtl",
                                               "textured_checker.png"}
    assert sum(line.startswith("vt ") for line in written[0].read_text().splitlines()) == 1536

    window.state.add_pick(Side.SOURCE, 3)
    window.state.export_landmarks(tmp_path / "landmarks.csv")
    assert (tmp_path / "landmarks.csv").read_text().splitlines()[1].startswith("1,source,3,")


def test_bad_files_show_a_message_and_the_window_survives(window, torus_files, tmp_path, qtbot):
    broken = tmp_path / "broken.off"
    broken.write_text("OFF\n3 1 0\n0 0 0\n1 0\n")
    assert window.open_mesh(Side.SOURCE, broken) is None
    assert window.message_box is not None and window.message_box.isVisible()
    assert "broken.off" in window.message_box.text() and "broken.off" in window.last_message
    assert window.state.source is None and window.isVisible()

    window.open_mesh(Side.SOURCE, torus_files["source"])
    window.open_mesh(Side.TARGET, torus_files["target"])
    bad_map = tmp_path / "short.txt"
    bad_map.write_text("0\n1\n2\n")
    assert window.open_map(bad_map) is None
    assert "short.txt" in window.message_box.text() and not window.state.has_map
    assert window.open_path(Side.SOURCE, tmp_path / "notes.xyz") is None
    assert "notes.xyz" in window.last_message
    window.message_box.close()

    hook = sys.excepthook
    try:
        from app.main_window import install_excepthook

        install_excepthook(window)
        sys.excepthook(RuntimeError, RuntimeError("boom in a slot"), None)
        assert "boom in a slot" in window.message_box.text()
    finally:
        sys.excepthook = hook
    assert window.isVisible() and window.state.has_pair


def test_drop_a_mesh_onto_a_view(window, torus_files, qtbot):
    target_view = window.views[Side.TARGET]
    mime = QtCore.QMimeData()
    mime.setUrls([QtCore.QUrl.fromLocalFile(str(torus_files["target"]))])
    position, action = QtCore.QPointF(20, 20), QtCore.Qt.DropAction.CopyAction
    buttons, modifiers = QtCore.Qt.MouseButton.LeftButton, QtCore.Qt.KeyboardModifier.NoModifier
    # QApplication only routes drop events during a platform drag, so hand them to the widget directly
    enter = QtGui.QDragEnterEvent(position, action, mime, buttons, modifiers)
    target_view.plotter.interactor.event(enter)
    assert enter.isAccepted()
    drop = QtGui.QDropEvent(position, action, mime, buttons, modifiers)
    target_view.plotter.interactor.event(drop)
    assert window.state.target is not None and window.state.target.name == "bent_torus"
    assert window.state.source is None and window.state.target_vts is not None


def test_cameras_link_and_settings_persist(matched_window, settings, torus_files, qtbot):
    window = matched_window
    source, target = (window.views[side].plotter for side in (Side.SOURCE, Side.TARGET))
    def direction(camera):
        vector = np.asarray(camera.position) - np.asarray(camera.focal_point)
        return vector / np.linalg.norm(vector)

    source.camera.Azimuth(40)
    window.camera_link.follow(window.views[Side.SOURCE], window.views[Side.TARGET])
    np.testing.assert_allclose(direction(target.camera), direction(source.camera), atol=1e-9)
    window.set_cameras_linked(False)
    source.camera.Azimuth(40)
    assert not np.allclose(direction(target.camera), direction(source.camera))
    window.set_cameras_linked(True)   # turned like the source on linking
    np.testing.assert_allclose(direction(target.camera), direction(source.camera), atol=1e-9)
    assert window.fuse_box.isEnabled() and window.match_options()["fuse"] is True
    window.fuse_box.setChecked(False)
    window.wks_check_box.setChecked(False)
    assert window.match_options()["wks_check"] is False and window.match_options()["fuse"] is False
    assert not window.fuse_box.isEnabled()  # fusion happens inside the WKS check
    window.wks_check_box.setChecked(True)
    window.fast_box.setChecked(True)  # the fast preset has neither (MatchOptions.fast)
    assert window.match_options()["fast"] is True
    assert not window.wks_check_box.isEnabled() and not window.fuse_box.isEnabled()
    window.fast_box.setChecked(False)
    assert window.wks_check_box.isEnabled() and window.fuse_box.isEnabled()
    window.wks_check_box.setChecked(False)
    window.fast_box.setChecked(True)

    window.open_mesh(Side.SOURCE, torus_files["source"])
    assert window.recent_files()[0] == ("source", str(torus_files["source"].resolve()))
    assert window.recent_menu.actions()[0].text() == "Source: torus.off"
    window.close()
    assert settings.value("window/geometry") is not None
    from app.main_window import MainWindow

    reopened = MainWindow(settings=settings)
    qtbot.addWidget(reopened)
    assert reopened.recent_files()[0][0] == "source" and reopened.features_box.currentData() == "descriptors"
    assert not reopened.wks_check_box.isChecked() and not reopened.fuse_box.isChecked()
    assert reopened.fast_box.isChecked() and not reopened.wks_check_box.isEnabled()
    reopened.open_recent("source", str(torus_files["source"]))
    assert reopened.state.source is not None
    reopened.close()


def test_view_keys_do_not_close_the_view(matched_window, qtbot):
    window = matched_window
    interactor = window.views[Side.SOURCE].plotter.interactor
    for key in (QtCore.Qt.Key.Key_Q, QtCore.Qt.Key.Key_E, QtCore.Qt.Key.Key_C, QtCore.Qt.Key.Key_P):
        QTest.keyClick(interactor, key)
    qtbot.wait(50)
    assert window.isVisible() and not getattr(window.views[Side.SOURCE].plotter, "_closed", False)
    assert window.views[Side.SOURCE].screenshot().std() > 10


def test_start_on_the_bundled_samples(window, qtbot):
    from app.cli import SAMPLE_PAIR, SAMPLES, open_samples

    if not all((SAMPLES / name).is_file() for name in SAMPLE_PAIR):
        pytest.skip(f"bundled samples missing from {SAMPLES}")
    with qtbot.waitSignal(window.match_completed, timeout=400_000):
        open_samples(window)
    state = window.state
    assert state.source.name == "creature_a" and state.target.name == "creature_b"
    assert ViewMode.MIRROR in state.available_modes(), "the samples' .vts and .sym.vts are loaded"
    assert "mean error" in window.metrics_label.text()


def test_geodesic_error_is_computed_in_the_background(matched_window, qtbot, tmp_path, monkeypatch):
    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path))
    window = matched_window
    assert "Euclidean / sqrt(area)" in window.metrics_label.text()
    window.geodesic_box.setChecked(True)
    qtbot.waitUntil(lambda: window.state.error_is_geodesic, timeout=120_000)
    assert window.geodesic_worker is None
    assert "geodesic / sqrt(area)" in window.metrics_label.text()
    window.geodesic_box.setChecked(False)
    assert "Euclidean / sqrt(area)" in window.metrics_label.text()
