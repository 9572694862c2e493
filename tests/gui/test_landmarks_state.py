"""app/landmarks.py and the map history of app/state.py without a window: placing, moving, deleting, undo, files,
map history, the landmark count in exported maps, the local-confidence colouring."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from app.landmarks import LandmarkSet, landmark_color
from app.modes import CONFIDENCE_TITLE, pair_style
from app.state import MAX_MAP_HISTORY, Pick, Side, ViewMode
from matcher.geometry.mesh import mesh_from_arrays
from matcher.io.correspondence_io import read_correspondence
from matcher.io.landmarks import LandmarkFileError, read_landmarks
from matcher.spectral import confidence


@pytest.fixture(scope="module")
def mesh():
    sphere = trimesh.creation.icosphere(subdivisions=2)   # 162 vertices
    return mesh_from_arrays(sphere.vertices * [1.0, 0.7, 0.45], sphere.faces, name="ellipsoid")


def test_two_clicks_place_a_landmark_and_moves_deletes_undo(state):
    events = []
    state.subscribe(events.append)
    landmarks = state.landmarks
    message = landmarks.click(Side.TARGET, 7)
    assert landmarks.pending is not None and len(landmarks) == 0 and "click its partner on the source" in message
    assert landmarks.markers(Side.TARGET)[1] == ["L1?"] and landmarks.markers(Side.SOURCE)[0] == []
    landmarks.click(Side.TARGET, 8)   # a second click on the same mesh moves the pending half
    assert landmarks.pending.vertex == 8
    landmarks.click(Side.SOURCE, 3)
    assert [(lm.number, lm.source_vertex, lm.target_vertex) for lm in landmarks] == [(1, 3, 8)]
    assert landmarks.pending is None and landmarks.selected == 1 and "landmarks" in events
    landmarks.click(Side.SOURCE, 10)
    landmarks.click(Side.TARGET, 20)
    assert landmarks.pairs().tolist() == [[3, 8], [10, 20]]
    assert landmarks.markers(Side.SOURCE) == ([3, 10], ["L1", "L2"], [landmark_color(1), landmark_color(2)])
    assert landmark_color(1) != landmark_color(2)

    with pytest.raises(ValueError, match="source vertex 3 already belongs to landmark 1"):
        landmarks.click(Side.SOURCE, 3)
    with pytest.raises(ValueError, match="not on the target mesh"):
        landmarks.click(Side.TARGET, 10_000)

    landmarks.select(1)
    landmarks.start_move()
    landmarks.click(Side.TARGET, 30)
    assert landmarks.pairs().tolist() == [[3, 30], [10, 20]] and not landmarks.moving
    landmarks.delete(2)
    assert landmarks.pairs().tolist() == [[3, 30]]
    landmarks.click(Side.SOURCE, 11)
    landmarks.click(Side.TARGET, 21)
    assert [lm.number for lm in landmarks] == [1, 3], "numbers are not reused"

    assert landmarks.undo() and landmarks.pairs().tolist() == [[3, 30]]
    assert landmarks.undo() and landmarks.pairs().tolist() == [[3, 30], [10, 20]]
    assert landmarks.undo() and landmarks.pairs().tolist() == [[3, 8], [10, 20]]
    assert landmarks.redo() and landmarks.pairs().tolist() == [[3, 30], [10, 20]]
    landmarks.click(Side.SOURCE, 40)
    assert landmarks.undo() and landmarks.pending is None and len(landmarks) == 2, "undo drops the pending half"
    landmarks.clear()
    assert len(landmarks) == 0 and landmarks.undo() and len(landmarks) == 2

    state.set_mesh(Side.TARGET, state.target)
    assert len(state.landmarks) == 0 and not state.landmarks.can_undo


def test_picks_become_landmarks(state, mesh):
    n = len(mesh.input_vertices)
    state.set_point_map(source_to_target=np.arange(n)[::-1].copy())
    pick = state.add_pick(Side.SOURCE, 5)
    landmark = state.landmarks.accept_pick(pick)
    assert (landmark.source_vertex, landmark.target_vertex) == (5, n - 1 - 5)
    wrong = state.add_pick(Side.TARGET, 9)
    state.landmarks.set_partner_of_pick(wrong)
    assert state.landmarks.active and state.landmarks.pending.side is Side.TARGET
    state.landmarks.click(Side.SOURCE, 9)
    assert state.landmarks.pairs().tolist() == [[5, n - 6], [9, 9]]
    with pytest.raises(ValueError, match="no partner yet"):
        state.landmarks.accept_pick(Pick(7, Side.SOURCE, 3, -1))


def test_landmark_files_round_trip_and_bad_files(state, tmp_path):
    landmarks = state.landmarks
    with pytest.raises(ValueError, match="no landmarks to save"):
        landmarks.save(tmp_path / "none.txt")
    landmarks.add(1, 2)
    landmarks.add(40, 41)
    written = landmarks.save(tmp_path / "pair.txt")
    assert written.read_text().splitlines()[0].startswith("# corrview landmarks")
    assert read_landmarks(written, 162, 162).tolist() == [[1, 2], [40, 41]]
    with pytest.raises(ValueError, match=r"saved as text \(\.txt"):
        landmarks.save(tmp_path / "pair.csv")
    landmarks.clear()
    assert landmarks.load(written) == 2 and landmarks.pairs().tolist() == [[1, 2], [40, 41]]
    bad = tmp_path / "bad.txt"
    bad.write_text("# corrview landmarks\n1 2\n3 500\n")
    with pytest.raises(LandmarkFileError, match="line 3: target vertex 500 is out of range"):
        landmarks.load(bad)
    assert landmarks.pairs().tolist() == [[1, 2], [40, 41]], "a bad file changes nothing"

    # the picks' export writes the same format (every pick with its partner)
    n = 162
    state.set_point_map(source_to_target=np.arange(n))
    state.add_pick(Side.SOURCE, 4)
    state.add_pick(Side.TARGET, 6)
    assert read_landmarks(state.export_landmarks(tmp_path / "picks.txt"), n, n).tolist() == [[4, 4], [6, 6]]
    assert read_landmarks(state.export_landmarks(tmp_path / "picks.csv"), n, n).tolist() == [[4, 4], [6, 6]]


def test_map_history_undo_redo_and_landmark_header(state, mesh, tmp_path):
    n = len(mesh.input_vertices)
    identity, reverse = np.arange(n), np.arange(n)[::-1].copy()
    state.set_point_map(source_to_target=reverse, label="Opened reverse.txt")
    assert not state.can_undo_map and state.current_map_entry.label == "Opened reverse.txt"

    class Result:   # what matcher.match returns, as far as the state reads it
        source, target = state.source, state.target
        source_to_target = target_to_source = identity
        feature_source = "descriptors"
        C = Q = None

    state.set_correspondence(Result(), label="Rematch with 2 landmarks", landmarks=[(1, 1), (5, 5)])
    assert state.can_undo_map and state.map_landmarks.tolist() == [[1, 1], [5, 5]]
    written = state.export_map(tmp_path / "map.txt")
    assert "# landmarks: 2" in written.read_text().splitlines()
    loaded = read_correspondence(written, source_vertices=n, target_vertices=n)
    assert loaded.header["landmarks"] == "2" and np.array_equal(loaded.point_map, identity)
    assert read_correspondence(state.export_map(tmp_path / "map.mat"), source_vertices=n, target_vertices=n).header["landmarks"] == "2"

    assert state.undo_map().label == "Opened reverse.txt"
    assert np.array_equal(state.source_to_target, reverse) and state.correspondence is None
    assert "# landmarks" not in state.export_map(tmp_path / "first.txt").read_text()
    assert state.redo_map().label == "Rematch with 2 landmarks" and state.correspondence is not None
    state.undo_map()
    state.set_point_map(source_to_target=identity, label="third")
    assert [entry.label for entry in state.map_history] == ["Opened reverse.txt", "third"], "a new map drops redo"
    for k in range(MAX_MAP_HISTORY + 3):
        state.set_point_map(source_to_target=identity, label=f"map {k}")
    assert len(state.map_history) == MAX_MAP_HISTORY and state.map_index == MAX_MAP_HISTORY - 1
    with pytest.raises(ValueError, match="no map 99"):
        state.restore_map(98)
    state.set_mesh(Side.SOURCE, mesh)
    assert state.map_history == [] and not state.has_map


def test_local_confidence_colouring(state, mesh):
    n = len(mesh.input_vertices)
    identity = np.arange(n)
    assert ViewMode.CONFIDENCE not in state.available_modes()
    state.set_point_map(source_to_target=identity, target_to_source=identity)
    assert np.allclose(state.local_doubt(), 0.0), "mutually inverse continuous maps: no doubt anywhere"
    broken = identity.copy()
    broken[:10] = 0        # ten source vertices come back to vertex 0
    state.set_point_map(source_to_target=identity, target_to_source=broken)
    distances = state.local_doubt()
    assert (distances[1:10] > 0).all() and np.allclose(distances[10:], 0.0)
    state.set_view_mode(ViewMode.CONFIDENCE)
    style = pair_style(state)
    assert style.source.title == CONFIDENCE_TITLE and np.allclose(style.source.scalars, 100 * distances)
    assert style.source.clim[1] >= 10.0

    # the two ends of the ellipsoid exchanged (|x| > 0.5): every round trip comes back, the seams still show
    vertices = mesh.input_vertices
    mirror = np.array([np.argmin(np.linalg.norm(vertices - vertex * [-1.0, 1.0, 1.0], axis=1)) for vertex in vertices])
    exchange = np.where(np.abs(vertices[:, 0]) > 0.5, mirror, identity)
    state.set_point_map(source_to_target=exchange, target_to_source=exchange)
    doubt = state.local_doubt()
    assert np.allclose(confidence.round_trip_distances(vertices, mesh.input_faces, exchange, exchange), 0.0)
    assert (doubt[np.abs(np.abs(vertices[:, 0]) - 0.5) < 0.1] > confidence.TEAR_JUMP).all(), "the seams are marked"
    assert np.allclose(doubt, confidence.local_doubt(vertices, mesh.input_faces, exchange, exchange, vertices,
                                                     mesh.input_faces))


def test_landmark_set_without_meshes():
    landmarks = LandmarkSet()
    with pytest.raises(ValueError, match="open both meshes"):
        landmarks.click(Side.SOURCE, 0)


def test_suggested_landmark_lies_where_the_round_trip_fails(state, mesh):
    n = len(mesh.input_vertices)
    identity = np.arange(n)
    assert state.suggest_landmark() is None
    state.set_point_map(source_to_target=identity, target_to_source=identity)
    assert state.suggest_landmark() is None, "every round trip comes back"
    points = state.source_points
    region = np.flatnonzero(points[:, 0] > 0.8 * points[:, 0].max())   # one tip of the ellipsoid
    far_away = int(np.argmin(points[:, 0]))
    broken = identity.copy()
    broken[region] = far_away          # the target -> source map sends the tip to the other end
    state.set_point_map(source_to_target=identity, target_to_source=broken)
    suggested = state.suggest_landmark()
    assert suggested in set(region.tolist())
    state.landmarks.add(suggested, suggested)
    second = state.suggest_landmark()
    assert second is None or np.linalg.norm(points[second] - points[suggested]) >= 0.1, "away from the landmarks"
