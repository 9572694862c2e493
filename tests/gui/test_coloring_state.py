"""app/coloring.py and app/state.py without any window: colorings, errors, flips, mirror, picks, files."""
from __future__ import annotations

import csv

import numpy as np
import pytest
import trimesh

from app import coloring
from app.modes import pair_style
from app.state import Side, ViewMode, file_kind, nearest_inverse_map
from matcher.geometry.mesh import mesh_from_arrays
from matcher.io.correspondence_io import CorrespondenceFileError


def ellipsoid(subdivisions: int = 3):
    """An icosphere stretched to an ellipsoid: mirror-symmetric in x, no other symmetry of the axes."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    return mesh_from_arrays(sphere.vertices * [1.0, 0.7, 0.45], sphere.faces, name="ellipsoid")


def mirror_map(mesh) -> np.ndarray:
    """Vertex map (n,) of the x -> -x reflection of a mirror-symmetric mesh."""
    from scipy.spatial import cKDTree

    points = mesh.input_vertices
    _, nearest = cKDTree(points).query(points * [-1.0, 1.0, 1.0])
    return nearest.astype(np.int64)


@pytest.fixture(scope="module")
def mesh():
    return ellipsoid()


def test_coordinate_colors_are_smooth_and_varied(mesh):
    colors = coloring.coordinate_colors(mesh.input_vertices)
    assert colors.shape == (len(mesh.input_vertices), 3) and colors.dtype == np.uint8
    assert len(np.unique(colors, axis=0)) > 0.9 * len(colors)
    edges = mesh.input_faces[:, :2]
    jumps = np.abs(colors[edges[:, 0]].astype(int) - colors[edges[:, 1]].astype(int)).max(axis=1)
    assert np.median(jumps) < 30


def test_transfer_and_uv(mesh):
    colors = coloring.coordinate_colors(mesh.input_vertices)
    reverse = np.arange(len(colors))[::-1]
    assert np.array_equal(coloring.transfer_through_map(colors, reverse), colors[::-1])
    uv = coloring.planar_uv(mesh.input_vertices)
    assert uv.shape == (len(colors), 2) and uv.min() >= 0 and np.isclose(uv.max(), 1.0)
    image = coloring.checkerboard_image(size=64, squares=4)
    assert image.shape == (64, 64, 3) and len(np.unique(image.reshape(-1, 3), axis=0)) == 2


def test_flips_identity_vs_mirror(mesh):
    faces = mesh.input_ids[mesh.faces]
    identity = np.arange(len(mesh.input_vertices))
    same = coloring.orientation_flips(mesh.input_vertices, faces, mesh.input_vertices, faces, identity)
    assert same.flipped_fraction < 0.01
    assert np.all(same.face_state == coloring.PRESERVED)
    mirrored = coloring.orientation_flips(mesh.input_vertices, faces, mesh.input_vertices, faces, mirror_map(mesh))
    assert mirrored.flipped_fraction > 0.99
    assert np.nanmean(mirrored.vertex_flipped) > 0.99


def test_flips_report_collapsed_triangles(mesh):
    faces = mesh.input_ids[mesh.faces]
    constant = np.zeros(len(mesh.input_vertices), dtype=np.int64)
    result = coloring.orientation_flips(mesh.input_vertices, faces, mesh.input_vertices, faces, constant)
    assert np.all(result.face_state == coloring.DEGENERATE) and result.flipped_fraction == 0


def test_errors_and_mirror_comparison(mesh):
    n = len(mesh.input_vertices)
    points = coloring.unit_area_vertices(mesh.input_vertices, mesh.input_ids[mesh.faces])
    assert np.isclose(coloring.face_areas(points, mesh.input_ids[mesh.faces]).sum(), 1.0)
    template = np.arange(n)
    mirror = mirror_map(mesh)
    perfect = coloring.map_errors(template, template, template, points)
    assert perfect.mean == 0 and np.all(perfect.per_vertex == 0)
    wrong = coloring.map_errors(mirror, template, template, points)
    assert wrong.mean > 0.1
    partial = coloring.map_errors(mirror, template[:10], template[:10], points)
    assert np.isnan(partial.per_vertex[10:]).all() and np.isfinite(partial.per_vertex[:10]).all()
    comparison = coloring.mirror_comparison(mirror, template, template, mirror, points)
    assert comparison.mirrored_fraction > 0.9 and comparison.pair_flipped
    assert comparison.mean_mirrored == 0
    direct = coloring.mirror_comparison(template, template, template, mirror, points)
    assert direct.mirrored_fraction == 0 and not direct.pair_flipped


def test_state_modes_metrics_and_picks(state, mesh, tmp_path):
    n = len(mesh.input_vertices)
    assert state.available_modes() == [ViewMode.COLOR, ViewMode.TEXTURE]
    mirror = mirror_map(mesh)
    state.set_point_map(source_to_target=mirror)
    assert np.array_equal(state.target_to_source[mirror], np.arange(n))   # an involution inverts to itself
    assert ViewMode.FLIPS in state.available_modes() and ViewMode.ERROR not in state.available_modes()
    with pytest.raises(ValueError, match="ground truth"):
        state.set_view_mode(ViewMode.ERROR)
    state.set_ground_truth(np.arange(n), np.arange(n), mirror)
    assert set(state.available_modes()) >= {ViewMode.ERROR, ViewMode.FLIPS, ViewMode.MIRROR}
    for mode in state.available_modes():
        style = pair_style(state, mode)
        assert "flipped area 100.0%" in style.summary
        kind, colors = style.source.colors(n, state.faces(Side.SOURCE))
        assert colors.shape == ((n if kind == "vertex" else len(state.faces(Side.SOURCE))), 3)

    first = state.add_pick(Side.SOURCE, 5)
    assert (first.number, first.source_vertex, first.target_vertex) == (1, 5, mirror[5])
    second = state.add_pick(Side.TARGET, 7)
    assert (second.number, second.source_vertex, second.target_vertex) == (2, mirror[7], 7)
    assert "Error vs ground truth" in state.pick_description(first)
    path = state.export_landmarks(tmp_path / "landmarks.csv")
    rows = list(csv.DictReader(path.open()))
    assert [int(row["source_vertex"]) for row in rows] == [5, mirror[7]]
    assert state.export_landmarks(tmp_path / "landmarks.txt").read_text().splitlines()[1] == f"5 {mirror[5]}"
    assert state.undo_pick() is second and len(state.picks) == 1
    state.clear_picks()
    assert state.picks == []
    with pytest.raises(ValueError):
        state.add_pick(Side.SOURCE, n)


def test_state_map_files_roundtrip_and_errors(state, mesh, tmp_path):
    n = len(mesh.input_vertices)
    mirror = mirror_map(mesh)
    state.set_point_map(source_to_target=mirror)
    for fmt in ("txt", "npy", "mat", "map"):
        path = state.export_map(tmp_path / f"map.{fmt}")
        state.set_point_map(source_to_target=np.arange(n))
        state.load_map(path)
        assert np.array_equal(state.source_to_target, mirror), fmt
    bad = tmp_path / "bad.txt"
    bad.write_text("1\n2\nthree\n")
    with pytest.raises(CorrespondenceFileError, match="three"):
        state.load_map(bad)
    short = tmp_path / "short.npy"
    np.save(short, np.arange(10))
    with pytest.raises(CorrespondenceFileError):
        state.load_map(short)
    vts_a, vts_b = tmp_path / "a.vts", tmp_path / "b.vts"
    vts_a.write_text("\n".join(str(i + 1) for i in range(20)))
    vts_b.write_text("\n".join(str(i + 1) for i in range(21)))
    with pytest.raises(ValueError, match="template points"):
        state.load_ground_truth(vts_a, vts_b)
    assert state.ground_truth is None
    state.load_vts(Side.TARGET, vts_a)
    assert state.ground_truth is not None and len(state.ground_truth.source_ids) == 20


def test_nearest_inverse_and_file_kinds(mesh):
    points = mesh.input_vertices
    identity = np.arange(len(points))
    assert np.array_equal(nearest_inverse_map(identity, points), identity)
    assert [file_kind(name) for name in ("a.OFF", "m.map", "x.npy", "a.vts", "a.sym.vts", "z.xyz")] == \
        ["mesh", "map", "map", "gt", "sym_gt", "unknown"]


def test_geodesic_errors(state, mesh, tmp_path, monkeypatch):
    from app.state import compute_target_geodesics

    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path))
    n = len(mesh.input_vertices)
    mirror = mirror_map(mesh)
    state.set_point_map(source_to_target=mirror)
    state.set_ground_truth(np.arange(n), np.arange(n))
    euclidean = state.errors().mean
    state.set_use_geodesic_error(True)
    assert state.needs_geodesics() and not state.error_is_geodesic
    state.set_geodesics(compute_target_geodesics(state.target, state.ground_truth.target_ids))
    assert state.error_is_geodesic and not state.needs_geodesics()
    geodesic = state.errors().mean
    assert euclidean < geodesic < 2 * euclidean
    assert "geodesic / sqrt(area)" in pair_style(state, ViewMode.ERROR).summary
    pick = state.add_pick(Side.SOURCE, 0)
    assert np.isclose(state.pick_error(pick), state.errors().per_vertex[0])
    state.set_use_geodesic_error(False)
    assert state.errors().mean == euclidean
