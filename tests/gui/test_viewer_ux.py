"""``view`` opening what it is told (a map is never matched over, a batch summary row opens with its map), display
options that would be slow on a large mesh switched off, the window drawn before a mesh loads."""
from __future__ import annotations

import csv

import numpy as np
import pytest

from app import cli
from app.state import Side
from matcher.cli.batch import SUMMARY_COLUMNS

pytest.importorskip("pytestqt")
from PySide6 import QtCore  # noqa: E402

from tests.gui.clicking import drag  # noqa: E402


def view_arguments(*arguments):
    import argparse

    parser = argparse.ArgumentParser(prog="corrview")
    cli.register(parser.add_subparsers(dest="command", required=True))
    return cli.resolve_view_arguments(parser.parse_args(["view", *map(str, arguments)]))


@pytest.fixture
def identity_map(tmp_path):
    path = tmp_path / "identity.txt"
    path.write_text("\n".join(str(i) for i in range(1536)) + "\n")
    return path


def write_summary(folder, torus_files, rows):
    """summary.csv in ``folder`` with (map name, status, inconsistency) rows of the torus pair."""
    path = folder / "summary.csv"
    with path.open("w", newline="", encoding="utf-8") as stream:
        writer = csv.DictWriter(stream, SUMMARY_COLUMNS)
        writer.writeheader()
        for name, status, inconsistency in rows:
            writer.writerow(dict.fromkeys(SUMMARY_COLUMNS, "") | {
                "pair": f"torus.off -> bent_torus.off ({name})", "source": str(torus_files["source"]),
                "target": str(torus_files["target"]), "map": name, "status": status,
                "inconsistency": inconsistency, "error": "" if status == "ok" else "MeshError: broken"})
    return path


def test_view_with_a_map_never_matches_even_when_the_map_is_refused(window, torus_files, tmp_path):
    wrong = tmp_path / "short.txt"
    wrong.write_text("0\n1\n2\n")
    args = view_arguments(torus_files["source"], torus_files["target"], "--map", wrong)
    cli._open_from_args(window, args)
    assert window.state.has_pair and not window.state.has_map
    assert not window.is_matching, "a --map that could not be read is reported, not matched over"
    assert "short.txt" in window.last_message


def test_view_says_that_it_matches_and_no_match_opens_only(window, torus_files, qtbot, tmp_path, monkeypatch):
    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path))   # no map kept from other tests' matches
    cli._open_from_args(window, view_arguments(torus_files["source"], torus_files["target"], "--no-match"))
    assert window.state.has_pair and not window.is_matching
    with qtbot.waitSignal(window.match_ended, timeout=120_000):
        cli._open_from_args(window, view_arguments(torus_files["source"], torus_files["target"]))
        assert window.is_matching
        assert window.last_message.startswith("Matching torus.off -> bent_torus.off (no --map given; view "
                                              "--no-match opens a pair without matching)")
        window.cancel_match()


def test_view_refuses_contradicting_arguments(torus_files, identity_map, tmp_path):
    pair = (torus_files["source"], torus_files["target"])
    for arguments, message in [((*pair, "--map", identity_map, "--no-match"), "--no-match"),
                               ((*pair, "--row", 2), "--row chooses a row of --summary"),
                               ((torus_files["source"],), "name SOURCE and TARGET"),
                               ((*pair, "--summary", tmp_path / "summary.csv"), "leave out SOURCE")]:
        with pytest.raises(ValueError, match=message):
            view_arguments(*arguments)


def test_summary_row_opens_the_worst_pair_or_the_row_asked(window, torus_files, identity_map, tmp_path):
    identity_map.rename(tmp_path / "b.txt")
    (tmp_path / "a.txt").write_text((tmp_path / "b.txt").read_text())
    summary = write_summary(tmp_path, torus_files, [("a.txt", "ok", "0.01000"), ("b.txt", "ok", "0.31000"),
                                                    ("c.txt", "failed", "")])
    worst = cli.summary_row(summary)
    assert (worst.number, worst.map, worst.inconsistency) == (2, tmp_path / "b.txt", 0.31)
    assert cli.summary_row(summary, 1).map == tmp_path / "a.txt"
    with pytest.raises(ValueError, match="--row 3: that pair failed in the batch .MeshError: broken."):
        cli.summary_row(summary, 3)
    with pytest.raises(ValueError, match="--row 4: .* has rows 1 to 3"):
        cli.summary_row(summary, 4)
    other = tmp_path / "other.csv"
    other.write_text("name,value\nx,1\n")
    with pytest.raises(ValueError, match="not a batch summary"):
        cli.summary_row(other)
    args = view_arguments("--summary", summary)
    assert (args.source, args.map) == (torus_files["source"], tmp_path / "b.txt")
    cli._open_from_args(window, args)
    assert window.state.has_map and not window.is_matching
    assert window.last_message == ("Opened row 2 of the summary: torus.off -> bent_torus.off (b.txt), round-trip "
                                   "inconsistency 0.310")


def test_geodesic_error_left_on_is_switched_off_for_a_large_target(window, torus_files, monkeypatch):
    from app import main_window

    monkeypatch.setattr(main_window, "GEODESIC_AUTO_LIMIT", 1000)   # the torus (1536 vertices) counts as large
    window.set_geodesic_error(True)
    assert window.state.use_geodesic_error
    window.open_mesh(Side.SOURCE, torus_files["source"])
    window.open_mesh(Side.TARGET, torus_files["target"])
    assert not window.state.use_geodesic_error and not window.geodesic_box.isChecked()
    assert window.geodesic_worker is None, "no heat-method computation was started"
    assert window.last_message.startswith("Opened target bent_torus.off: 1536 vertices")
    assert "errors are Euclidean: geodesic error, left on, would take minutes on 1536 vertices" in window.last_message
    window.set_geodesic_error(True)   # asked for again with the large mesh loaded: honoured
    assert window.state.use_geodesic_error


def test_geodesic_error_stays_on_for_a_small_target(window, torus_files):
    window.set_geodesic_error(True)
    window.open_mesh(Side.TARGET, torus_files["target"])
    assert window.state.use_geodesic_error and window.geodesic_box.isChecked()
    assert "Euclidean" not in window.last_message


def _direction(camera) -> np.ndarray:
    direction = np.asarray(camera.position) - np.asarray(camera.focal_point)
    return direction / np.linalg.norm(direction)


def _drawn_inside(view) -> bool:
    width, height = view.plotter.interactor.width(), view.plotter.interactor.height()
    for vertex in range(0, len(view.display_points), 7):
        position = view.screen_position(vertex)
        if not (0 <= position.x() < width and 0 <= position.y() < height):
            return False
    return True


def test_linked_cameras_turn_together_and_frame_each_mesh(window, qtbot, tmp_path):
    from tests.gui.conftest import torus_arrays
    from tests.meshfiles import write_off

    vertices, faces, _ = torus_arrays()
    small = write_off(tmp_path / "small.off", vertices, faces)
    large = write_off(tmp_path / "large.off", vertices * [5.0, 1.0, 1.0] + [40.0, 0.0, 0.0], faces)   # long
    assert window.open_mesh(Side.SOURCE, small) and window.open_mesh(Side.TARGET, large)
    window.set_cameras_linked(True)
    window.reset_view()
    source, target = window.views[Side.SOURCE], window.views[Side.TARGET]
    fitted = _direction(source.plotter.camera)
    centre = np.asarray(target.mesh_bounds).reshape(3, 2).mean(axis=1)
    width, height = source.plotter.interactor.width(), source.plotter.interactor.height()
    drag(source, QtCore.QPoint(width // 2, height // 2), QtCore.QPoint(width // 2 + 120, height // 2 - 60))
    qtbot.wait(50)
    turned = _direction(source.plotter.camera)
    assert np.degrees(np.arccos(np.clip(fitted @ turned, -1, 1))) > 20, "the drag turned the source view"
    np.testing.assert_allclose(_direction(target.plotter.camera), turned, atol=1e-6)
    np.testing.assert_allclose(target.plotter.camera.up, source.plotter.camera.up, atol=1e-6)
    np.testing.assert_allclose(target.plotter.camera.focal_point, centre, atol=1e-6)   # about its own centre
    assert _drawn_inside(source) and _drawn_inside(target), "each mesh stays framed at its own size"
    assert target.plotter.camera.distance == pytest.approx(target.fitted_distance), "its own fit's distance"
    ratio = target.plotter.camera.distance / source.plotter.camera.distance
    assert ratio > 1.5, "the long mesh is seen from further away than the short one"
    source.plotter.camera.Dolly(1.5)   # zooming one view zooms the other by the same factor of its fit
    window.camera_link.follow(source, target)
    assert target.plotter.camera.distance == pytest.approx(ratio * source.plotter.camera.distance)
    window.set_cameras_linked(False)
    drag(source, QtCore.QPoint(width // 2, height // 2), QtCore.QPoint(width // 2 - 150, height // 2))
    assert not np.allclose(_direction(target.plotter.camera), _direction(source.plotter.camera), atol=1e-3)


def test_the_window_draws_before_it_loads(qtbot, settings, torus_files, monkeypatch):
    from app.main_window import MainWindow

    window = MainWindow(settings=settings)
    qtbot.addWidget(window)
    frames = {side: [0] for side in Side}
    for side, view in window.views.items():
        view.plotter.ren_win.AddObserver("EndEvent", lambda *_, count=frames[side]: count.__setitem__(0, count[0] + 1))
    seen = []
    window.show()
    window.when_drawn(lambda: seen.append((window.windowHandle().isExposed(), frames[Side.SOURCE][0],
                                           frames[Side.TARGET][0])))
    assert not seen, "loading waits for the event loop"
    qtbot.waitUntil(lambda: bool(seen), timeout=5000)
    exposed, source_frames, target_frames = seen[0]
    assert exposed and source_frames > 0 and target_frames > 0, "both views drew a frame before the files load"

    said = []
    load = window.state.load_mesh
    monkeypatch.setattr(window.state, "load_mesh", lambda side, path: (said.append(window.status_label.text()),
                                                                       load(side, path))[1])
    assert window.open_mesh(Side.SOURCE, torus_files["source"])
    assert said == ["Opening source torus.off..."], "the status says what the window waits for"
    window.close()


def test_screenshot_dialog_offers_sizes_and_writes_the_legend(matched_window, tmp_path, monkeypatch):
    from PIL import Image

    from app import export
    from app.state import ViewMode

    window = matched_window
    window.set_view_mode(ViewMode.COLOR)
    offered = []
    monkeypatch.setattr(window.dialogs, "ask_save", lambda *_: (str(tmp_path / "pair"), ""))
    monkeypatch.setattr(window.dialogs, "ask_choice", lambda _title, _label, items: (offered.extend(items),
                                                                                      items[1])[1])
    window.exports.screenshot_dialog()
    width, height = window.views[Side.SOURCE].plotter.ren_win.GetSize()
    assert offered[0] == f"1x: {width} x {height} pixels per view" and len(offered) == len(export.SCREENSHOT_SCALES)
    image = np.asarray(Image.open(tmp_path / "pair.png"))[..., :3]
    widths = [window.views[side].plotter.ren_win.GetSize()[0] for side in Side]
    assert image.shape[1] == 2 * sum(widths) + 2 * export.SCREENSHOT_GAP, "2x: twice the views' width"
    assert image.shape[0] > 2 * height, "twice the height, and the caption below"
    strip = image[2 * height:]
    assert (strip.min(axis=2) < 100).mean() > 0.002, "the caption has text"
    assert np.all(strip[:, -20:] == 255), "on white, wrapped inside the image"
    lines = export.legend_lines("color", ViewMode.COLOR.label, "mean error 1.00", "Source: a    Target: b")
    assert lines == ["Source: a    Target: b", f"Color transfer: {export.MODE_LEGENDS['color']}", "mean error 1.00"]
    assert export.legend_lines("error", "Error vs ground truth", "", "p") == ["p", "Error vs ground truth"]
    assert window.last_message.endswith(f"pair.png ({image.shape[1]} x {image.shape[0]} pixels)")


def test_screenshot_size_choice_cancelled_writes_nothing(matched_window, tmp_path, monkeypatch):
    window = matched_window
    monkeypatch.setattr(window.dialogs, "ask_save", lambda *_: (str(tmp_path / "pair.png"), ""))
    monkeypatch.setattr(window.dialogs, "ask_choice", lambda *_: None)
    window.exports.screenshot_dialog()
    assert not (tmp_path / "pair.png").exists()


def test_near_picks_share_a_label_instead_of_hiding_one(matched_window, qtbot):
    from app.surface import merged_labels

    window = matched_window
    state, view = window.state, window.views[Side.SOURCE]
    points = view.display_points
    first = 0
    near = int(np.argsort(np.linalg.norm(points - points[first], axis=1))[1])   # a neighbour of vertex 0
    far = int(np.argmax(np.linalg.norm(points - points[first], axis=1)))
    for vertex in (first, near, far):
        state.add_pick(Side.SOURCE, vertex)
    qtbot.wait(20)
    assert view.shown_labels() == ["1, 2", "3"], "both numbers of the two near picks stay readable"
    assert len(view.marker_points("picks")) == 3, "every pick keeps its dot"
    anchors, texts = merged_labels(np.array([[0, 0, 0], [0.5, 0, 0], [3, 0, 0], [0.2, 0, 0]]), list("abcd"), 1.0)
    assert texts == ["a, b, d", "c"] and anchors.tolist() == [[0, 0, 0], [3, 0, 0]]
    assert merged_labels(np.zeros((2, 3)), ["a", "b"], 0.0)[1] == ["a, b"], "the same vertex twice"


def test_up_frames_are_rotations_that_put_the_up_axis_second():
    from app.cameras import UP_AXES, up_frame, up_vector

    for axis in UP_AXES:
        frame = up_frame(axis)
        np.testing.assert_allclose(frame @ frame.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(frame) == pytest.approx(1.0), "a turn, never a mirror image"
        np.testing.assert_allclose(frame @ up_vector(axis), (0, 1, 0))
    with pytest.raises(ValueError, match="unknown up axis"):
        up_frame("+X")


def test_view_opens_the_map_of_an_earlier_match_instead_of_matching(window, torus_files, torus_correspondence,
                                                                    qtbot, tmp_path, monkeypatch):
    from types import SimpleNamespace

    from app import map_cache
    from app.main_window import CACHED_MAP_LABEL

    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path))
    pair = (torus_files["source"], torus_files["target"])
    cli._open_from_args(window, view_arguments(*pair, "--no-match"))
    state = window.state
    assert map_cache.recall(state.source, state.target, window.match_options()) is None
    shifted = np.roll(torus_correspondence.source_to_target, 3)
    map_cache.remember(SimpleNamespace(source=state.source, target=state.target, source_to_target=shifted,
                                       target_to_source=torus_correspondence.target_to_source),
                       window.match_options())
    cli._open_from_args(window, view_arguments(*pair))   # the files read again: new meshes, the same content
    assert not window.is_matching and np.array_equal(state.source_to_target, shifted)
    assert state.current_map_entry.label == CACHED_MAP_LABEL
    assert window.last_message == ("Opened the map of an earlier match of torus -> bent_torus with these options "
                                   "(Match runs it again)")
    window.fast_box.setChecked(True)   # other options: not that map
    with qtbot.waitSignal(window.match_ended, timeout=120_000):
        cli._open_from_args(window, view_arguments(*pair))
        assert window.is_matching
        window.cancel_match()
    assert map_cache.recall(state.source, state.target, {**window.match_options(), "landmarks": [(0, 0)]}) is None


def test_a_kept_map_that_does_not_fit_the_meshes_is_ignored(torus_correspondence, tmp_path, monkeypatch):
    from types import SimpleNamespace

    from app import map_cache

    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path))
    source, target = torus_correspondence.source, torus_correspondence.target
    wrong = SimpleNamespace(source=source, target=target, source_to_target=np.arange(10),
                            target_to_source=np.arange(1536))
    map_cache.remember(wrong, {})
    assert map_cache.recall(source, target, {}) is None
    map_cache.remember(torus_correspondence, {"landmarks": np.array([[1, 2]])})
    assert map_cache.recall(source, target, {"landmarks": np.array([[1, 2]])}) is None, "landmark maps not kept"
