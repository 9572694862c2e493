"""Landmarks in the window under Xvfb: placing, moving and deleting them with real mouse clicks, picks turned into
landmarks, files and recent files, Rematch through the worker, the map history, the flip fix on the bundled sample
pair, the confidence badge and the local-confidence colouring."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from app.landmarks import landmark_color
from app.modes import CONFIDENCE_TITLE, MIRRORED_TEXT, UNRELIABLE_TEXT
from app.state import Side, ViewMode
from matcher.io.correspondence_io import read_vts, write_correspondence
from matcher.io.landmarks import read_landmarks

pytest.importorskip("pytestqt")
from PySide6 import QtCore  # noqa: E402
from PySide6.QtTest import QTest  # noqa: E402

from tests.gui.clicking import activate, click, facing_vertex, facing_vertices, hit_by_click, press  # noqa: E402


def landmarks_supported() -> bool:
    from app.jobs import landmarks_supported as supported

    return supported()


NO_LANDMARKS = "matcher.match takes no landmarks yet (match(landmarks=...) is being added to the pipeline)"


def test_place_move_delete_landmarks_with_mouse_clicks(matched_window, qtbot, tmp_path):
    window = matched_window
    source_view, target_view = window.views[Side.SOURCE], window.views[Side.TARGET]
    activate(window, qtbot)
    press(window, QtCore.Qt.Key.Key_L)   # landmark mode by its key
    assert window.state.landmarks.active and window.landmark_mode_action.isChecked()

    first_source, first_target = facing_vertex(source_view, (0.45, 0.5)), facing_vertex(target_view, (0.5, 0.45))
    click(source_view, first_source)
    qtbot.waitUntil(lambda: window.state.landmarks.pending is not None, timeout=3000)
    assert len(source_view.landmark_points()) == 1 and len(target_view.landmark_points()) == 0
    assert "click its partner on the target" in window.last_message
    click(target_view, first_target)
    qtbot.waitUntil(lambda: len(window.state.landmarks) == 1, timeout=3000)
    assert window.state.landmarks.pairs().tolist() == [[first_source, first_target]]
    assert window.state.picks == [], "clicks in landmark mode do not pick"

    second_source, second_target = facing_vertex(source_view, (0.6, 0.55)), facing_vertex(target_view, (0.6, 0.6))
    click(target_view, second_target)   # either mesh first
    click(source_view, second_source)
    qtbot.waitUntil(lambda: len(window.state.landmarks) == 2, timeout=3000)
    assert window.state.landmarks.pairs().tolist() == [[first_source, first_target], [second_source, second_target]]
    np.testing.assert_allclose(source_view.landmark_points(), source_view.display_points[[first_source,
                                                                                         second_source]])
    np.testing.assert_allclose(target_view.landmark_points(), target_view.display_points[[first_target,
                                                                                         second_target]])
    colors = [list(landmark_color(1)), list(landmark_color(2))]
    assert source_view.landmark_markers.colors().tolist() == target_view.landmark_markers.colors().tolist() == colors
    for view, vertex in ((source_view, first_source), (target_view, first_target)):   # drawn in its colour
        image = view.screenshot(anti_aliased=False)
        position = view.screen_position(vertex)
        ratio = view.plotter.interactor.devicePixelRatioF()
        row, column = round(position.y() * ratio), round(position.x() * ratio)
        patch = image[row - 2: row + 3, column - 2: column + 3].reshape(-1, 3).astype(int)
        assert np.abs(patch - np.array(landmark_color(1))).sum(axis=1).min() < 40, patch
    assert window.landmarks_dock.landmark_list.count() == 2 and window.rematch_action.isEnabled()

    # move landmark 1's target end: select it in the list, Move, click the new vertex
    window.landmarks_dock.landmark_list.setCurrentRow(0)
    assert window.state.landmarks.selected == 1
    window.landmarks_dock.buttons["move"].click()
    moved_to = facing_vertex(target_view, (0.4, 0.6))
    click(target_view, moved_to)
    qtbot.waitUntil(lambda: window.state.landmarks.get(1).target_vertex == moved_to, timeout=3000)
    np.testing.assert_allclose(target_view.landmark_points()[0], target_view.display_points[moved_to])

    # delete landmark 2 with the Delete key, undo brings it back (Ctrl+Z in landmark mode undoes landmark edits)
    window.landmarks_dock.landmark_list.setCurrentRow(1)
    press(window, QtCore.Qt.Key.Key_Delete)
    assert [lm.number for lm in window.state.landmarks] == [1]
    assert len(source_view.landmark_points()) == 1
    press(window, QtCore.Qt.Key.Key_Z, QtCore.Qt.KeyboardModifier.ControlModifier)
    assert [lm.number for lm in window.state.landmarks] == [1, 2] and len(source_view.landmark_points()) == 2

    # save and open again, through the recent files
    path = window.save_landmarks(tmp_path / "torus_landmarks.txt")
    assert read_landmarks(path, 1536, 1536).tolist() == window.state.landmarks.pairs().tolist()
    window.clear_landmarks()
    assert len(window.state.landmarks) == 0 and len(source_view.landmark_points()) == 0
    assert window.recent_files()[0] == ("landmarks", str(path.resolve()))
    window.open_recent("landmarks", str(path))
    assert window.state.landmarks.pairs().tolist() == read_landmarks(path, 1536, 1536).tolist()
    assert window.open_path(Side.SOURCE, path), "a dropped landmark file is read as landmarks, not as a map"

    # leaving landmark mode: clicks pick again
    press(window, QtCore.Qt.Key.Key_L)
    assert not window.state.landmarks.active
    click(source_view, first_source)
    qtbot.waitUntil(lambda: len(window.state.picks) == 1, timeout=3000)


def test_picks_become_landmarks(matched_window, torus_correspondence, qtbot):
    window = matched_window
    source_view, target_view = window.views[Side.SOURCE], window.views[Side.TARGET]
    vertex = facing_vertex(source_view)
    click(source_view, vertex)
    qtbot.waitUntil(lambda: len(window.state.picks) == 1, timeout=3000)
    window.picks_dock.accept_button.click()
    assert window.state.landmarks.pairs().tolist() == [[vertex, int(torus_correspondence.source_to_target[vertex])]]

    wrong = facing_vertex(target_view, (0.35, 0.5))
    click(target_view, wrong)
    qtbot.waitUntil(lambda: len(window.state.picks) == 2, timeout=3000)
    window.picks_dock.partner_button.click()
    assert window.state.landmarks.active and window.state.landmarks.pending.vertex == wrong
    partner = facing_vertex(source_view, (0.35, 0.5))
    click(source_view, partner)
    qtbot.waitUntil(lambda: len(window.state.landmarks) == 2, timeout=3000)
    assert window.state.landmarks.pairs().tolist()[1] == [partner, wrong]


def test_map_history_undo_of_a_match(window, torus_correspondence, qtbot):
    state = window.state
    state.set_mesh(Side.SOURCE, torus_correspondence.source)
    state.set_mesh(Side.TARGET, torus_correspondence.target)
    first = np.roll(torus_correspondence.source_to_target, 7)
    state.set_point_map(source_to_target=first, label="Opened first.txt")
    assert not window.undo_map_action.isEnabled()
    with qtbot.waitSignal(window.match_completed, timeout=240_000) as finished:
        window.start_match()
    assert window.undo_map_action.isEnabled() and window.landmarks_dock.history_list.count() == 2
    window.undo_map_action.trigger()
    assert np.array_equal(state.source_to_target, first) and state.correspondence is None
    assert window.redo_map_action.isEnabled() and window.landmarks_dock.history_list.currentRow() == 0
    window.redo_map_action.trigger()
    assert state.correspondence is finished.args[0]
    window.landmarks_dock.map_chosen.emit(0)
    assert np.array_equal(state.source_to_target, first)


def test_rematch_without_landmarks_or_landmark_support_is_a_message(matched_window):
    window = matched_window
    assert not window.rematch_action.isEnabled()
    assert window.rematch() is None and "place at least one landmark pair" in window.last_message


@pytest.mark.skipif("not landmarks_supported()", reason=NO_LANDMARKS)
def test_rematch_with_landmarks_in_the_worker_and_undo(matched_window, torus_correspondence, qtbot, tmp_path):
    window = matched_window
    state = window.state
    state.landmarks.add(10, 10)
    state.landmarks.add(700, 700)
    progress = []
    window.progress_bar.valueChanged.connect(progress.append)
    with qtbot.waitSignal(window.match_completed, timeout=240_000) as finished:
        activate(window, qtbot)
        press(window, QtCore.Qt.Key.Key_M,
              QtCore.Qt.KeyboardModifier.ControlModifier | QtCore.Qt.KeyboardModifier.ShiftModifier)
        assert window.is_matching and window.cancel_button.isVisible()
    rematched = finished.args[0]
    assert state.correspondence is rematched and progress and max(progress) == 1000
    assert state.current_map_entry.label == "Rematch with 2 landmarks"
    assert state.map_landmarks.tolist() == [[10, 10], [700, 700]]
    assert window.last_message.startswith("Rematched with 2 landmarks in ")
    assert "# landmarks: 2" in window.export_map(tmp_path / "rematched.txt").read_text()
    window.undo_map()
    assert state.correspondence is torus_correspondence
    assert window.landmarks_dock.history_list.count() == 2 and len(state.landmarks) == 2, "landmarks stay"


@pytest.mark.skipif("not landmarks_supported()", reason=NO_LANDMARKS)
def test_rematch_can_be_cancelled(matched_window, torus_correspondence, qtbot):
    window = matched_window
    window.state.landmarks.add(10, 10)
    with qtbot.waitSignal(window.match_ended, timeout=120_000) as ended:
        window.rematch()
        window.cancel_match()
    assert ended.args == ["cancelled"] and window.state.correspondence is torus_correspondence


def test_unreliable_map_shows_the_badge_and_local_confidence(matched_window, torus_correspondence):
    from matcher.spectral.confidence import assess

    window = matched_window
    identity = np.arange(1536)
    trusted = copy.copy(torus_correspondence)   # the true map of the torus pair, judged reliable
    trusted.source_to_target = trusted.target_to_source = identity
    trusted.confidence = assess(0.01, 0.95, 0.95, 0.0)
    window.state.set_correspondence(trusted)
    assert window.confidence_badge.isHidden()
    doubtful = copy.copy(trusted)
    doubtful.confidence = assess(0.45, 0.9, 0.95, 0.0)
    window.state.set_correspondence(doubtful)
    assert window.confidence_badge.isVisible() and window.confidence_badge.text() == UNRELIABLE_TEXT
    tip = window.confidence_badge.toolTip()
    assert doubtful.confidence.summary() in tip and doubtful.confidence.reasons[0] in tip
    assert not window.fix_flip_action.isEnabled()
    window.set_view_mode(ViewMode.CONFIDENCE)
    view = window.views[Side.SOURCE]
    assert list(view.plotter.scalar_bars.keys()) == [CONFIDENCE_TITLE]
    assert view.screenshot().reshape(-1, 3).std(axis=0).max() > 10
    window.undo_map()
    assert window.confidence_badge.isHidden()


SAMPLES_REASON = "bundled samples missing"


def sample_files():
    from app.cli import SAMPLES

    names = ("creature_a.off", "creature_b.off", "creature_b.vts", "creature_b.sym.vts")
    return {name: SAMPLES / name for name in names} if all((SAMPLES / name).is_file() for name in names) else None


@pytest.mark.skipif("not landmarks_supported()", reason=NO_LANDMARKS)
@pytest.mark.skipif("sample_files() is None", reason=SAMPLES_REASON)
def test_flip_fix_on_the_sample_pair_two_clicks_and_rematch(window, qtbot, tmp_path):
    files = sample_files()
    assert window.open_mesh(Side.SOURCE, files["creature_a.off"]) and window.open_mesh(Side.TARGET,
                                                                                        files["creature_b.off"])
    state = window.state
    assert state.ground_truth is not None and state.ground_truth.sym_source_ids is not None
    # the mirrored map: vertex k of A (its own template point) goes where the mirror image of k lands on B
    mirrored = read_vts(files["creature_b.sym.vts"], n_vertices=4800)
    direct = read_vts(files["creature_b.vts"], n_vertices=4800)
    write_correspondence(tmp_path / "mirrored.txt", mirrored, source=state.source, target=state.target)
    assert window.open_map(tmp_path / "mirrored.txt")
    assert state.mirror().pair_flipped
    assert window.confidence_badge.isVisible() and window.confidence_badge.text() == MIRRORED_TEXT
    assert window.fix_flip_action.isEnabled()
    window.fix_flip_action.trigger()
    assert state.landmarks.active

    # one landmark pair on a side-specific point: a vertex far off the symmetry plane (x = 0), seen by both views
    source_view, target_view = window.views[Side.SOURCE], window.views[Side.TARGET]
    x = source_view.display_points[:, 0]
    candidates = [v for v in facing_vertices(source_view, 0.6) if abs(x[v]) > 0.5 * np.abs(x).max()]
    chosen = next(v for v in sorted(candidates, key=lambda v: -abs(x[v]))
                  if hit_by_click(source_view, v) == v and hit_by_click(target_view, int(direct[v])) == direct[v])
    click(source_view, chosen)                                  # click 1
    click(target_view, int(direct[chosen]))                     # click 2
    qtbot.waitUntil(lambda: len(state.landmarks) == 1, timeout=3000)
    assert state.landmarks.pairs().tolist() == [[chosen, int(direct[chosen])]]
    with qtbot.waitSignal(window.match_completed, timeout=400_000):
        window.rematch_action.trigger()                         # Rematch
    mirror = state.mirror()
    assert not mirror.pair_flipped and mirror.mean_direct < mirror.mean_mirrored
    assert state.current_map_entry.label == "Rematch with 1 landmark"
    assert window.confidence_badge.text() != MIRRORED_TEXT
    window.undo_map()
    assert state.mirror().pair_flipped, "Undo Rematch brings the mirrored map back"


def test_suggested_landmark_then_its_partner_clicked(matched_window, qtbot):
    window = matched_window
    source_view, target_view = window.views[Side.SOURCE], window.views[Side.TARGET]
    vertex = window.suggest_landmark()
    assert vertex is not None and window.state.landmarks.active
    assert window.state.landmarks.pending.vertex == vertex and len(source_view.landmark_points()) == 1
    assert "click its partner on the target" in window.last_message
    partner = facing_vertex(target_view)
    click(target_view, partner)
    qtbot.waitUntil(lambda: len(window.state.landmarks) == 1, timeout=3000)
    assert window.state.landmarks.pairs().tolist() == [[vertex, partner]]


def test_drag_a_landmark_to_move_it(matched_window, qtbot):
    window = matched_window
    target_view = window.views[Side.TARGET]
    start, goal = facing_vertex(target_view, (0.45, 0.5)), facing_vertex(target_view, (0.6, 0.6))
    window.set_landmark_mode(True)
    window.state.landmarks.add(5, start)
    window.state.landmarks.select(None)
    camera = tuple(target_view.plotter.camera.position)
    interactor = target_view.plotter.interactor
    buttons, none = QtCore.Qt.MouseButton.LeftButton, QtCore.Qt.KeyboardModifier.NoModifier
    QTest.mouseClick(interactor, buttons, none, target_view.screen_position(start))   # a click on it selects it
    qtbot.waitUntil(lambda: window.state.landmarks.selected == 1, timeout=3000)
    assert window.state.landmarks.pending is None
    QTest.mousePress(interactor, buttons, none, target_view.screen_position(start))
    QTest.mouseMove(interactor, (target_view.screen_position(start) + target_view.screen_position(goal)) / 2)
    QTest.mouseRelease(interactor, buttons, none, target_view.screen_position(goal))
    qtbot.waitUntil(lambda: window.state.landmarks.get(1).target_vertex == goal, timeout=3000)
    assert tuple(target_view.plotter.camera.position) == camera, "dragging a landmark does not rotate the view"
    np.testing.assert_allclose(target_view.landmark_points()[0], target_view.display_points[goal])
    window.undo_landmark()
    assert window.state.landmarks.get(1).target_vertex == start
