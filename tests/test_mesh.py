"""Tests of matcher.geometry.mesh: readers, validation (refuse / repair), index mappings, normalisation, reports."""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from matcher.geometry import mesh as mesh_module
from matcher.geometry.mesh import MeshError, MeshReport, inspect_mesh, load_mesh, mesh_from_arrays
from tests.meshfiles import write_off

DATA = Path(os.environ.get("CORRVIEW_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch) -> Path:
    """Each test loads through its own empty cache folder (load_mesh caches the meshes it accepts)."""
    folder = tmp_path / "cache"
    monkeypatch.setenv("CORRVIEW_CACHE", str(folder))
    return folder


# ------------------------------------------------------------------------------------------------
# Mesh generators and writers (exact: 17 significant digits)
# ------------------------------------------------------------------------------------------------


def icosphere(subdivisions: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Unit sphere, outward-oriented: (162, 3) vertices and (320, 3) faces for subdivisions=2."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.array(sphere.vertices, dtype=np.float64), np.array(sphere.faces, dtype=np.int64)


def shuffled(vertices: np.ndarray, faces: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The same surface with its vertices renumbered at random."""
    order = np.random.default_rng(seed).permutation(len(vertices))
    new_id = np.empty_like(order)
    new_id[order] = np.arange(len(order))
    return vertices[order], new_id[faces]


def torus_quads(n_around: int = 12, n_tube: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Closed torus of quads, outward-oriented: (n_around * n_tube, 3) vertices, (n_around * n_tube, 4) quads."""
    u = np.arange(n_around) * 2 * np.pi / n_around
    v = np.arange(n_tube) * 2 * np.pi / n_tube
    uu, vv = np.meshgrid(u, v, indexing="ij")
    radius = 1.0 + 0.4 * np.cos(vv)
    vertices = np.stack([radius * np.cos(uu), radius * np.sin(uu), 0.4 * np.sin(vv)], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n_around), np.arange(n_tube), indexing="ij")
    quads = np.stack(
        [
            i * n_tube + j,
            ((i + 1) % n_around) * n_tube + j,
            ((i + 1) % n_around) * n_tube + (j + 1) % n_tube,
            i * n_tube + (j + 1) % n_tube,
        ],
        axis=-1,
    ).reshape(-1, 4)
    return vertices, quads


def quads_to_triangles(quads: np.ndarray) -> np.ndarray:
    """Fan triangulation of quads, in order: (2 q, 3)."""
    return np.stack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]], axis=1).reshape(-1, 3)


def grid(n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Open flat n x n grid in the z=0 plane, faces oriented +z: (n*n, 3), (2 (n-1)^2, 3)."""
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float), indexing="ij")
    vertices = np.stack([x, y, np.zeros_like(x)], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a, b, c, d = i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return vertices, faces


def moebius(n_around: int = 60, n_across: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Möbius strip (non-orientable): (n_around * n_across, 3) vertices."""
    u = np.arange(n_around) * 2 * np.pi / n_around
    w = np.linspace(-0.3, 0.3, n_across)
    uu, ww = np.meshgrid(u, w, indexing="ij")
    radius = 1 + ww * np.cos(uu / 2)
    vertices = np.stack([radius * np.cos(uu), radius * np.sin(uu), ww * np.sin(uu / 2)], -1).reshape(-1, 3)

    def vid(i, j):
        return i * n_across + j if i < n_around else (n_across - 1 - j)  # the seam reverses the strip

    faces = []
    for i in range(n_around):
        for j in range(n_across - 1):
            a, b, c, d = vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)
            faces += [(a, b, c), (a, c, d)]
    return vertices, np.array(faces)


def cross_cap(n_around: int = 60, n_across: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Closed non-orientable surface (a projective plane): the Möbius strip's one boundary loop closed by a fan of
    triangles around an extra vertex at the origin, wound so that the file is consistent except across the strip's
    own seam (as a scan with a twisted fold is): (n_around * n_across + 1, 3) vertices."""
    vertices, faces = moebius(n_around, n_across)
    half_edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    _, edge, count = np.unique(np.sort(half_edges, axis=1), axis=0, return_inverse=True, return_counts=True)
    boundary = half_edges[count[edge.ravel()] == 1]
    cap = np.stack([np.full(len(boundary), len(vertices)), boundary[:, 1], boundary[:, 0]], axis=1)
    return np.concatenate([vertices, [[0.0, 0.0, 0.0]]]), np.concatenate([faces, cap])

def write_obj(path: Path, vertices, faces) -> Path:
    lines = ["# written by test_mesh"]
    lines += ["v " + " ".join(f"{x:.17g}" for x in vertex) for vertex in vertices]
    lines += ["f " + " ".join(str(int(k) + 1) for k in face) for face in faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_ply_ascii(path: Path, vertices, faces) -> Path:
    header = [
        "ply", "format ascii 1.0", "comment test", f"element vertex {len(vertices)}",
        "property double x", "property double y", "property double z", "property uchar red",
        f"element face {len(faces)}", "property list uchar int vertex_indices", "property uchar flags",
        "end_header",
    ]  # fmt: skip
    rows = [" ".join(f"{x:.17g}" for x in vertex) + " 200" for vertex in vertices]
    rows += [" ".join(str(int(k)) for k in [len(face), *face]) + " 1" for face in faces]
    path.write_text("\n".join(header + rows) + "\n")
    return path


def write_ply_binary(path: Path, vertices, faces, endian: str = "<") -> Path:
    """Binary PLY with double coordinates, a colour byte per vertex, faces of any sizes plus a flag byte."""
    name = "binary_little_endian" if endian == "<" else "binary_big_endian"
    header = (
        f"ply\nformat {name} 1.0\nelement vertex {len(vertices)}\nproperty double x\nproperty double y\n"
        f"property double z\nproperty uchar red\nelement face {len(faces)}\n"
        "property list uchar int vertex_indices\nproperty uchar flags\nend_header\n"
    ).encode()
    vertex_rows = np.zeros(len(vertices), dtype=[("xyz", endian + "f8", (3,)), ("red", "u1")])
    vertex_rows["xyz"] = vertices
    body = [vertex_rows.tobytes()]
    for face in faces:
        body.append(np.array([len(face)], "u1").tobytes() + np.array(face, endian + "i4").tobytes() + b"\x01")
    path.write_bytes(header + b"".join(body))
    return path


def write_stl(path: Path, vertices, faces, ascii_format: bool = False) -> Path:
    trimesh.Trimesh(vertices, faces, process=False).export(path, file_type="stl_ascii" if ascii_format else "stl")
    return path


def areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    corners = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)


def nearest(points: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Brute-force nearest candidate row for each point."""
    return np.argmin(np.linalg.norm(points[:, None] - candidates[None], axis=2), axis=1)


def assert_consistent_mapping(mesh) -> None:
    """input_ids / to_internal agree with each other and with the vertex arrays (seam copies, which only a cut
    non-orientable surface has, come last and stand for kept user vertices)."""
    assert mesh.input_ids.dtype == np.int64 and mesh.to_internal.dtype == np.int64
    assert mesh.faces.dtype == np.int64 and mesh.input_faces.dtype == np.int64
    n_kept = len(np.unique(mesh.input_ids))
    kept_ids, copies = mesh.input_ids[:n_kept], mesh.input_ids[n_kept:]
    assert np.all(np.diff(kept_ids) > 0) and np.all(np.isin(copies, kept_ids))
    np.testing.assert_array_equal(mesh.to_internal[kept_ids], np.arange(n_kept))
    np.testing.assert_allclose(mesh.vertices, (mesh.input_vertices[mesh.input_ids] - mesh.center) * mesh.scale)
    dropped = np.setdiff1d(np.arange(mesh.n_input_vertices), mesh.input_ids)
    if len(dropped):
        kept_positions = mesh.input_vertices[kept_ids]
        expected = nearest(mesh.input_vertices[dropped], kept_positions)
        np.testing.assert_array_equal(mesh.to_internal[dropped], expected)


@pytest.fixture
def sphere():
    return icosphere(2)


# ------------------------------------------------------------------------------------------------
# Round trips keep the user's vertex order exactly
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "writer, suffix",
    [
        (write_off, ".off"),
        (write_obj, ".obj"),
        (write_ply_ascii, ".ply"),
        (write_ply_binary, ".ply"),
        (lambda p, v, f: write_ply_binary(p, v, f, ">"), ".ply"),
        (write_off, ".OFF"),
    ],
    ids=["off", "obj", "ply-ascii", "ply-binary-le", "ply-binary-be", "off-uppercase"],
)
def test_round_trip_keeps_vertex_order(tmp_path, sphere, writer, suffix):
    vertices, faces = shuffled(*sphere)
    mesh = load_mesh(writer(tmp_path / f"shape{suffix}", vertices, faces))
    np.testing.assert_array_equal(mesh.input_vertices, vertices)
    np.testing.assert_array_equal(mesh.input_faces, faces)
    np.testing.assert_array_equal(mesh.faces, faces)
    np.testing.assert_array_equal(mesh.input_ids, np.arange(len(vertices)))
    np.testing.assert_array_equal(mesh.to_internal, np.arange(len(vertices)))
    assert mesh.warnings == [] and not mesh.non_manifold
    assert mesh.name == "shape" and mesh.path == tmp_path / f"shape{suffix}"
    assert mesh.input_vertices.dtype == np.float64


@pytest.mark.parametrize("ascii_format", [False, True], ids=["binary", "ascii"])
def test_stl_merges_corners_in_first_use_order(tmp_path, sphere, ascii_format):
    vertices, faces = shuffled(*sphere)
    mesh = load_mesh(write_stl(tmp_path / "shape.stl", vertices, faces, ascii_format))
    corners = vertices[faces]
    if not ascii_format:
        corners = corners.astype(np.float32).astype(np.float64)
    tolerance = 1e-7 if ascii_format else 0.0  # ASCII STL is written with fewer digits
    np.testing.assert_allclose(mesh.input_vertices[mesh.input_faces], corners, rtol=0, atol=tolerance)
    assert mesh.n_input_vertices == len(vertices)
    _, first_use = np.unique(mesh.input_faces.ravel(), return_index=True)
    assert np.all(np.diff(first_use) > 0)  # vertex ids numbered by first use
    assert len(mesh.warnings) == 1 and "merged 960 STL triangle corners into 162 vertices" in mesh.warnings[0]


def test_obj_with_texture_normals_comments_and_relative_indices(tmp_path, sphere):
    vertices, faces = shuffled(*sphere)
    lines = ["# comment", "o sphere", "mtllib none.mtl"]
    lines += [f"v {x:.17g} {y:.17g} {z:.17g} 0.5 0.5 0.5" for x, y, z in vertices]
    lines += ["vt 0 0", "vn 0 0 1", "g part", "usemtl none"]
    n = len(vertices)
    for k, (a, b, c) in enumerate(faces):
        if k % 2:
            lines.append(f"f {a - n}/1/1 {b - n}/1/1 {c - n}/1/1  # relative")
        else:
            lines.append(f"f {a + 1}//1 {b + 1}//1 {c + 1}//1")
    path = tmp_path / "shape.obj"
    path.write_text("\n".join(lines) + "\n")
    mesh = load_mesh(path)
    np.testing.assert_array_equal(mesh.input_vertices, vertices)
    np.testing.assert_array_equal(mesh.input_faces, faces)


def test_off_variants_comments_blank_lines_colours(tmp_path, sphere):
    vertices, faces = sphere
    lines = ["COFF # coloured", "", f"{len(vertices)} {len(faces)} 0", "# vertices follow"]
    lines += [" ".join(f"{x:.17g}" for x in vertex) + " 255 0 0 255" for vertex in vertices]
    lines += [""]
    lines += [f"3 {a} {b} {c} 0.1 0.2 0.3" for a, b, c in faces]
    path = tmp_path / "shape.off"
    path.write_text("\r\n".join(lines) + "\r\n")
    mesh = load_mesh(path)
    np.testing.assert_array_equal(mesh.input_vertices, vertices)
    np.testing.assert_array_equal(mesh.input_faces, faces)

    one_line_header = tmp_path / "header.off"
    one_line_header.write_text(
        f"OFF {len(vertices)} {len(faces)} 0\n"
        + "".join(" ".join(f"{x:.17g}" for x in v) + "\n" for v in vertices)
        + "".join(f"3 {a} {b} {c}\n" for a, b, c in faces)
    )
    np.testing.assert_array_equal(load_mesh(one_line_header).input_faces, faces)


def test_trimesh_exported_ply_is_read_exactly(tmp_path, sphere):
    vertices, faces = shuffled(*sphere)
    path = tmp_path / "shape.ply"
    trimesh.Trimesh(vertices, faces, process=False).export(path)
    mesh = load_mesh(path)
    np.testing.assert_array_equal(mesh.input_vertices, vertices.astype(np.float32).astype(np.float64))
    np.testing.assert_array_equal(mesh.input_faces, faces)


# ------------------------------------------------------------------------------------------------
# Normalisation
# ------------------------------------------------------------------------------------------------


def test_normalisation_unit_area_and_centred(tmp_path, sphere):
    vertices, faces = sphere
    vertices = vertices * np.array([3.0, 1.0, 0.5]) + np.array([5.0, -2.0, 1.0])
    mesh = load_mesh(write_off(tmp_path / "ellipsoid.off", vertices, faces))
    face_area = areas(mesh.vertices, mesh.faces)
    assert face_area.sum() == pytest.approx(1.0, abs=1e-12)
    centroid = (face_area[:, None] * mesh.vertices[mesh.faces].mean(axis=1)).sum(0) / face_area.sum()
    np.testing.assert_allclose(centroid, 0.0, atol=1e-12)
    assert mesh.scale == pytest.approx(1 / np.sqrt(areas(vertices, faces).sum()))
    np.testing.assert_allclose(mesh.center, [5.0, -2.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(mesh.to_display()[mesh.input_ids], mesh.vertices)
    assert mesh.to_display().shape == (mesh.n_input_vertices, 3)
    assert_consistent_mapping(mesh)


def test_mesh_from_arrays_matches_file_loading(tmp_path, sphere):
    vertices, faces = sphere
    from_arrays = mesh_from_arrays(vertices.tolist(), faces.astype(np.int32), name="ball")
    from_file = load_mesh(write_off(tmp_path / "ball.off", vertices, faces))
    assert from_arrays.name == "ball" and from_arrays.path is None
    np.testing.assert_array_equal(from_arrays.vertices, from_file.vertices)
    np.testing.assert_array_equal(from_arrays.faces, from_file.faces)


# ------------------------------------------------------------------------------------------------
# Refusals: one-line MeshError naming the file and the problem
# ------------------------------------------------------------------------------------------------


def refusal(path, **kwargs) -> str:
    with pytest.raises(MeshError) as caught:
        load_mesh(path, **kwargs)
    message = str(caught.value)
    assert "\n" not in message
    assert message.startswith(f"{Path(path).name}: ")
    assert isinstance(caught.value, ValueError)
    return message


def test_refuses_missing_file(tmp_path):
    assert "file not found" in refusal(tmp_path / "absent.off")


def test_refuses_directory(tmp_path):
    (tmp_path / "folder.off").mkdir()
    assert "is a directory" in refusal(tmp_path / "folder.off")


def test_refuses_unknown_format(tmp_path):
    path = tmp_path / "shape.xyz"
    path.write_text("1 2 3\n")
    assert "unsupported format '.xyz'" in refusal(path)


@pytest.mark.parametrize("suffix", [".off", ".obj", ".ply", ".stl"])
def test_refuses_empty_file(tmp_path, suffix):
    path = tmp_path / f"empty{suffix}"
    path.write_text("\n  \n")
    assert "empty file" in refusal(path)


def test_refuses_mesh_without_vertices(tmp_path):
    path = tmp_path / "nothing.off"
    path.write_text("OFF\n0 0 0\n")
    assert "no vertices" in refusal(path)


@pytest.mark.parametrize("suffix", [".off", ".obj", ".ply"])
def test_refuses_point_cloud(tmp_path, sphere, suffix):
    vertices, _ = sphere
    writer = {".off": write_off, ".obj": write_obj, ".ply": write_ply_ascii}[suffix]
    message = refusal(writer(tmp_path / f"cloud{suffix}", vertices, np.empty((0, 3), int)))
    assert "no faces (162 vertices only: a point cloud" in message


def test_refuses_non_finite_coordinates(tmp_path, sphere):
    vertices, faces = sphere
    vertices = vertices.copy()
    vertices[7, 1] = np.nan
    vertices[9, 0] = np.inf
    message = refusal(write_off(tmp_path / "nan.off", vertices, faces))
    assert "2 vertices with non-finite (NaN or infinite) coordinates (first: vertex 7)" in message


def test_refuses_index_out_of_range(tmp_path, sphere):
    vertices, faces = sphere
    faces = faces.copy()
    faces[3, 1] = 170
    faces[4, 0] = 165
    message = refusal(write_off(tmp_path / "cat.off", vertices, faces))
    assert "2 faces with vertex indices out of range (max 161, got 170)" in message


def test_refuses_negative_index(tmp_path, sphere):
    vertices, faces = sphere
    faces = faces.copy()
    faces[0, 2] = -1
    assert "1 face with vertex indices out of range (min 0, got -1)" in refusal(
        write_off(tmp_path / "neg.off", vertices, faces)
    )


def test_refuses_obj_index_out_of_range_in_file_numbering(tmp_path, sphere):
    vertices, faces = sphere
    faces = faces.copy()
    faces[0, 0] = 998  # written as 999
    assert "(max 162, got 999)" in refusal(write_obj(tmp_path / "big.obj", vertices, faces))
    faces[0, 0] = -1  # written as 0, which OBJ does not allow
    assert "(min 1, got 0)" in refusal(write_obj(tmp_path / "zero.obj", vertices, faces))


def test_refuses_faces_with_fewer_than_three_vertices(tmp_path, sphere):
    vertices, faces = sphere
    path = write_off(tmp_path / "short.off", vertices, [*faces.tolist(), [0, 1]])
    assert "1 face with fewer than 3 vertices (first: face 320, 2 vertices)" in refusal(path)


def test_refuses_obj_line_elements(tmp_path, sphere):
    vertices, faces = sphere
    path = write_obj(tmp_path / "lines.obj", vertices, faces)
    path.write_text(path.read_text() + "l 1 2\nl 2 3\n")
    assert "2 line elements ('l')" in refusal(path)


def test_refuses_too_few_vertices(tmp_path):
    vertices, faces = icosphere(0)
    path = write_off(tmp_path / "small.off", vertices, faces)
    assert "only 12 vertices; at least 100 are needed" in refusal(path)
    assert load_mesh(path, min_vertices=4).n_vertices == 12


def test_refuses_two_large_components(tmp_path, sphere):
    vertices, faces = sphere
    both = np.concatenate([vertices, vertices + [3.0, 0, 0]]), np.concatenate([faces, faces + len(vertices)])
    message = refusal(write_off(tmp_path / "pair.off", *both))
    assert "2 connected components (sizes by area: 162 vertices/50.0%, 162 vertices/50.0%)" in message
    assert "hold 50.0% of the area" in message


def test_refuses_all_degenerate_faces(tmp_path):
    vertices = np.stack([np.arange(120.0), np.zeros(120), np.zeros(120)], axis=1)  # all on a line
    faces = np.stack([np.arange(118), np.arange(1, 119), np.arange(2, 120)], axis=1)
    assert "all 118 faces are degenerate" in refusal(write_off(tmp_path / "line.off", vertices, faces))


@pytest.mark.parametrize(
    "name, content, expected",
    [
        ("words.off", "hello world\n", "not an OFF file"),
        ("counts.off", "OFF\nfive faces\n", "counts line"),
        ("truncated.off", "OFF\n4 1 0\n0 0 0\n1 0 0\n", "file ends after 2 of 4 vertices"),
        ("nofaces.off", "OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", "file ends after 1 of 2 faces"),
        ("badvertex.off", "OFF\n3 1 0\n0 0 0\n1 zero 0\n0 1 0\n3 0 1 2\n", "line 4: expected 3 vertex"),
        ("badface.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 x 2\n", "line 6: cannot read face"),
        ("shortface.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n4 0 1 2\n", "face declares 4 vertices but lists 3"),
        ("binary.off", "OFF BINARY\n", "binary OFF is not supported"),
        ("badvertex.obj", "v 0 0 0\nv 1 0\n", "vertex 2 ('v' statement): expected 3 vertex coordinates"),
        ("badface.obj", "v 0 0 0\nf 1 a 2\n", "face 1 ('f' statement): cannot read"),
        ("notply.ply", "solid\n", "not a PLY file"),
        ("format.ply", "ply\nformat weird 1.0\nend_header\n", "unknown PLY format 'weird'"),
        ("header.ply", "ply\nformat ascii 1.0\nelement vertex\nend_header\n", "bad PLY header line"),
        ("novertex.ply", "ply\nformat ascii 1.0\nend_header\n", "no 'vertex' element"),
        ("ascii.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
         "property float z\nend_header\n0 0 0\n", "file ends after 1 of 3 'vertex' rows"),
        ("notstl.stl", "this is not a mesh", "not an STL file"),
        ("facets.stl", "solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nendloop\nendfacet\n",
         "1 facets but 2 vertices"),
    ],
)
def test_refuses_malformed_files(tmp_path, name, content, expected):
    path = tmp_path / name
    path.write_text(content)
    assert expected in refusal(path)


def test_refuses_truncated_binary_ply(tmp_path, sphere):
    path = write_ply_binary(tmp_path / "cut.ply", *sphere)
    path.write_bytes(path.read_bytes()[:-100])
    assert "truncated in the PLY 'face' element" in refusal(path)


@pytest.mark.parametrize(
    "vertices, faces, expected",
    [
        (np.zeros((5, 2)), np.zeros((1, 3), int), "vertices must have shape (n, 3), got (5, 2)"),
        ([[0, 0, "a"]], np.zeros((1, 3), int), "vertices must be an (n, 3) array of numbers"),
        (np.zeros((5, 3)), np.zeros(3, int), "faces must be an (m, k) integer array"),
        (np.zeros((5, 3)), np.full((1, 3), 0.5), "non-integer values"),
    ],
)
def test_mesh_from_arrays_refuses_bad_arrays(vertices, faces, expected):
    with pytest.raises(MeshError, match="^mine: ") as caught:
        mesh_from_arrays(vertices, faces, name="mine")
    assert expected in str(caught.value)


# ------------------------------------------------------------------------------------------------
# Repairs: warning + correct mappings
# ------------------------------------------------------------------------------------------------


def test_repairs_degenerate_faces_and_orphaned_vertex(tmp_path, sphere):
    vertices, faces = sphere
    a, b = faces[0, 0], faces[0, 1]
    on_edge = vertices[a] + 0.25 * (vertices[b] - vertices[a])  # collinear with a and b, nearest to a
    vertices = np.concatenate([vertices, [on_edge]])
    extra = len(vertices) - 1
    faces = np.concatenate([faces, [[a, extra, b], [a, a, b]]])
    mesh = load_mesh(write_off(tmp_path / "degenerate.off", vertices, faces))
    assert "removed 2 degenerate faces (zero area or a repeated vertex)" in mesh.warnings
    assert any("ignored 1 vertex used by no face" in w for w in mesh.warnings)
    assert len(mesh.faces) == 320 and len(mesh.input_faces) == 322
    assert extra not in mesh.input_ids
    assert mesh.to_internal[extra] == mesh.to_internal[a]
    assert_consistent_mapping(mesh)


def test_repairs_duplicate_faces(tmp_path, sphere):
    vertices, faces = sphere
    faces = np.concatenate([faces, faces[[0]], faces[[5]][:, ::-1]])
    mesh = load_mesh(write_off(tmp_path / "dup.off", vertices, faces))
    assert mesh.warnings == ["removed 2 duplicate faces (same three vertices)"]
    assert len(mesh.faces) == 320 and not mesh.non_manifold
    assert_consistent_mapping(mesh)


def test_repairs_unreferenced_vertices(tmp_path, sphere):
    vertices, faces = sphere
    rng = np.random.default_rng(1)
    strays = rng.normal(size=(3, 3)) * 2
    insert_at = np.array([0, 50, 162])  # before vertex 0, in the middle, at the end
    all_vertices = np.insert(vertices, insert_at, strays, axis=0)
    old_to_new = np.delete(np.arange(len(all_vertices)), insert_at + np.arange(3))
    mesh = load_mesh(write_off(tmp_path / "strays.off", all_vertices, old_to_new[faces]))
    assert any("ignored 3 vertices used by no face" in w for w in mesh.warnings)
    np.testing.assert_array_equal(mesh.input_vertices, all_vertices)
    np.testing.assert_array_equal(mesh.input_ids, old_to_new)
    stray_ids = insert_at + np.arange(3)
    np.testing.assert_array_equal(mesh.to_internal[stray_ids], nearest(strays, vertices))
    assert_consistent_mapping(mesh)


def test_repairs_small_component(tmp_path, sphere):
    vertices, faces = sphere
    small_vertices, small_faces = icosphere(0)
    vertices = np.concatenate([small_vertices * 0.1 + [3.0, 0, 0], vertices])
    faces = np.concatenate([small_faces, faces + 12])
    mesh = load_mesh(write_off(tmp_path / "speck.off", vertices, faces))
    assert len(mesh.warnings) == 1
    assert mesh.warnings[0].startswith("kept the largest of 2 connected components; dropped 1 smaller one (12 ")
    np.testing.assert_array_equal(mesh.input_ids, np.arange(12, 174))
    assert mesh.n_vertices == 162
    np.testing.assert_array_equal(mesh.to_internal[:12], nearest(vertices[:12], vertices[12:]))
    assert_consistent_mapping(mesh)


def test_keeps_non_manifold_edge(tmp_path, sphere):
    vertices, faces = sphere
    a, b = faces[0, 0], faces[0, 1]
    fin_tip = 1.5 * (vertices[a] + vertices[b]) / 2
    vertices = np.concatenate([vertices, [fin_tip]])
    faces = np.concatenate([faces, [[a, b, len(vertices) - 1]]])
    mesh = load_mesh(write_off(tmp_path / "fin.off", vertices, faces))
    assert mesh.non_manifold
    assert any(w.startswith("non-manifold: 1 edge shared by more than 2 faces, 0 vertices") for w in mesh.warnings)
    assert mesh.n_vertices == 163 and len(mesh.faces) == 321
    assert_consistent_mapping(mesh)


def test_keeps_non_manifold_vertex_and_orients_both_parts_outward(tmp_path, sphere):
    vertices, faces = sphere
    # Second sphere: point reflection of the first through vertex 0 (touches it there, comes out inward).
    reflected = 2 * vertices[0] - vertices
    vertices = np.concatenate([vertices, reflected[1:]])
    second_id = np.r_[0, np.arange(162, 162 + 161)]
    faces = np.concatenate([faces, second_id[faces]])
    mesh = load_mesh(write_off(tmp_path / "bowtie.off", vertices, faces))
    assert mesh.non_manifold
    assert any("0 edges shared by more than 2 faces, 1 vertex joining separate fans" in w for w in mesh.warnings)
    assert any("reversed the winding of 320 faces" in w for w in mesh.warnings)
    np.testing.assert_array_equal(mesh.faces[:320], faces[:320])
    np.testing.assert_array_equal(mesh.faces[320:], faces[320:][:, [0, 2, 1]])


def test_repairs_inconsistent_winding(tmp_path, sphere):
    vertices, faces = sphere
    flipped = np.random.default_rng(2).choice(len(faces), 10, replace=False)
    bad = faces.copy()
    bad[flipped] = bad[flipped][:, [0, 2, 1]]
    mesh = load_mesh(write_off(tmp_path / "winding.off", vertices, bad))
    assert mesh.warnings == ["re-oriented 10 faces of 320 to give all faces a consistent winding"]
    np.testing.assert_array_equal(mesh.faces, faces)
    np.testing.assert_array_equal(mesh.input_faces, bad)


def test_orients_closed_inward_surface_outward(tmp_path, sphere):
    vertices, faces = sphere
    mesh = load_mesh(write_off(tmp_path / "inward.off", vertices, faces[:, [0, 2, 1]]))
    assert mesh.warnings == [
        "reversed the winding of all faces so that the normals of the closed surface point outward"
    ]
    np.testing.assert_array_equal(mesh.faces, faces)


@pytest.mark.parametrize("upward", [True, False])
def test_open_surface_keeps_majority_winding(tmp_path, upward):
    vertices, faces = grid()
    if not upward:
        faces = faces[:, [0, 2, 1]]
    bad = faces.copy()
    bad[:5] = bad[:5, [0, 2, 1]]
    mesh = load_mesh(write_off(tmp_path / "grid.off", vertices, bad))
    assert mesh.warnings == [f"re-oriented 5 faces of {len(faces)} to give all faces a consistent winding"]
    np.testing.assert_array_equal(mesh.faces, faces)


def assert_orientable_cut(mesh) -> None:
    """The internal mesh of a cut non-orientable surface: consistently wound, each copy at its user vertex."""
    assert trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).is_winding_consistent
    assert mesh_from_arrays(mesh.vertices, mesh.faces).warnings == []  # nothing left to repair
    n_copies = mesh.n_vertices - len(np.unique(mesh.input_ids))
    assert n_copies > 0
    copies = np.arange(mesh.n_vertices - n_copies, mesh.n_vertices)
    np.testing.assert_array_equal(mesh.vertices[copies], mesh.vertices[mesh.to_internal[mesh.input_ids[copies]]])
    # Every file triangle survives, as a triangle of the same user vertices.
    np.testing.assert_array_equal(np.sort(mesh.input_ids[mesh.faces], axis=1), np.sort(mesh.input_faces, axis=1))
    assert_consistent_mapping(mesh)


def test_cuts_non_orientable_strip_open(tmp_path, private_cache):
    vertices, faces = moebius()
    path = write_off(tmp_path / "moebius.off", vertices, faces)
    mesh = load_mesh(path)
    assert mesh.warnings == [
        "non-orientable surface (like a Moebius strip): cut open along a seam of 2 edges where no consistent "
        "winding exists, its 3 vertices duplicated internally (results use the file's vertices)"
    ]
    assert (mesh.n_input_vertices, mesh.n_vertices, len(mesh.faces)) == (180, 183, 240)
    np.testing.assert_array_equal(mesh.input_ids[:180], np.arange(180))
    assert_orientable_cut(mesh)
    # Cut open, the strip is a disk: one boundary loop, Euler characteristic 1.
    cut = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    assert cut.euler_number == 1
    report = inspect_mesh(path)
    assert report.ok and report.repairs == mesh.warnings and report.n_boundary_loops == 1
    assert "non-orientable surface" in report.format() and "loads with repairs" in report.format()
    _assert_same_mesh(mesh, load_mesh(path))  # the cached copy keeps the seam copies


def test_cuts_closed_non_orientable_surface_along_a_short_seam(tmp_path):
    vertices, faces = cross_cap()
    mesh = load_mesh(write_off(tmp_path / "cross_cap.off", *shuffled(vertices, faces)))
    assert len(mesh.warnings) == 1
    # The shortest cut that makes a projective plane orientable crosses the strip (3 edges) and the cap (2).
    assert "cut open along a seam of 5 edges" in mesh.warnings[0]
    assert "its 5 vertices duplicated internally" in mesh.warnings[0]
    assert mesh.n_vertices == mesh.n_input_vertices + 5
    assert_orientable_cut(mesh)


def test_closed_mesh_with_a_flipped_patch_is_re_oriented_without_a_cut(tmp_path):
    vertices, faces = icosphere(3)
    centroids = vertices[faces].mean(axis=1)
    patch = np.linalg.norm(centroids - vertices[0], axis=1) < 0.6  # one connected cap of faces
    bad = faces.copy()
    bad[patch] = bad[patch][:, [0, 2, 1]]
    mesh = load_mesh(write_off(tmp_path / "patch.off", vertices, bad))
    assert mesh.warnings == [f"re-oriented {patch.sum()} faces of {len(faces)} to give all faces a consistent winding"]
    np.testing.assert_array_equal(mesh.faces, faces)
    assert mesh.n_vertices == mesh.n_input_vertices


def test_non_orientable_meshes_are_matched_in_the_users_numbering(tmp_path):
    """matcher.match on cut surfaces, as source and as target: maps of the files' sizes into the files' ids, every
    seam copy answering for its user vertex."""
    from matcher import match

    cap_vertices, cap_faces = cross_cap(80, 5)
    strip = load_mesh(write_off(tmp_path / "cross_cap.off", cap_vertices, cap_faces))
    sphere_vertices, sphere_faces = icosphere(3)
    bad = sphere_faces.copy()
    bad[:40] = bad[:40, [0, 2, 1]]
    flipped = load_mesh(write_off(tmp_path / "flipped.off", sphere_vertices, bad))
    normal = load_mesh(write_off(tmp_path / "torus.off", *torus_triangles(30, 16)))
    assert strip.n_vertices > strip.n_input_vertices and flipped.warnings
    for source, target in [(strip, normal), (normal, strip), (flipped, normal), (strip, flipped)]:
        result = match(source, target, features="descriptors", refine=False)
        for forward, (start, end) in [(result.source_to_target, (source, target)),
                                      (result.target_to_source, (target, source))]:
            assert forward.shape == (start.n_input_vertices,) and forward.dtype == np.int64
            assert forward.min() >= 0 and forward.max() < end.n_input_vertices


@pytest.mark.parametrize("writer", [write_off, write_obj, write_ply_binary, write_ply_ascii])
def test_fan_triangulates_polygons(tmp_path, writer):
    vertices, quads = torus_quads()
    suffix = {write_off: ".off", write_obj: ".obj", write_ply_binary: ".ply", write_ply_ascii: ".ply"}[writer]
    mesh = load_mesh(writer(tmp_path / f"quads{suffix}", vertices, quads))
    assert mesh.warnings == ["fan-triangulated 120 polygons with more than 3 vertices into 240 triangles"]
    np.testing.assert_array_equal(mesh.input_faces, quads_to_triangles(quads))
    np.testing.assert_array_equal(mesh.faces, quads_to_triangles(quads))


def test_mixed_polygon_sizes_in_binary_ply(tmp_path):
    vertices, quads = torus_quads()
    triangles = quads_to_triangles(quads[:2])
    faces = [*triangles.tolist(), *quads[2:].tolist(), [0, 1, 2, 3, 4]]  # last: a pentagon of 3 triangles
    mesh = load_mesh(write_ply_binary(tmp_path / "mixed.ply", vertices, faces))
    expected = np.concatenate([triangles, quads_to_triangles(quads[2:]), [[0, 1, 2], [0, 2, 3], [0, 3, 4]]])
    np.testing.assert_array_equal(mesh.input_faces, expected)
    assert mesh.warnings[0] == "fan-triangulated 119 polygons with more than 3 vertices into 239 triangles"


def test_mesh_from_arrays_polygons_and_repair(sphere):
    vertices, quads = torus_quads()
    mesh = mesh_from_arrays(vertices, quads, name="torus")
    assert mesh.warnings == ["fan-triangulated 120 polygons with more than 3 vertices into 240 triangles"]
    np.testing.assert_array_equal(mesh.faces, quads_to_triangles(quads))


# ------------------------------------------------------------------------------------------------
# inspect_mesh
# ------------------------------------------------------------------------------------------------


def test_inspect_good_mesh(tmp_path, sphere):
    vertices, faces = sphere
    report = inspect_mesh(write_off(tmp_path / "ball.off", vertices * 2.0, faces))
    assert isinstance(report, MeshReport) and report.ok
    assert (report.n_vertices, report.n_faces, report.n_triangles, report.n_components) == (162, 320, 320, 1)
    assert report.n_boundary_edges == 0 and report.n_boundary_loops == 0
    assert report.surface_area == pytest.approx(areas(vertices * 2.0, faces).sum())
    np.testing.assert_allclose(report.bounding_box, [vertices.min(0) * 2, vertices.max(0) * 2])
    text = report.format()
    assert text.splitlines()[0] == "ball.off: OK" and "vertices: 162" in text


def test_inspect_reports_bad_mesh_without_raising(tmp_path, sphere):
    vertices, faces = sphere
    vertices = np.concatenate([vertices, vertices + [3.0, 0, 0]])
    faces = np.concatenate([faces, faces + 162, faces[:2], [[0, 1, 400]]])
    vertices[5] = np.nan
    report = inspect_mesh(write_off(tmp_path / "bad.off", vertices, faces))
    assert not report.ok
    assert any("non-finite" in p for p in report.problems)
    assert any("out of range (max 323, got 400)" in p for p in report.problems)
    assert any("2 connected components" in p for p in report.problems)
    assert report.duplicate_faces == 2 and report.n_components == 2
    text = report.format()
    assert text.splitlines()[0] == "bad.off: REFUSED"
    assert "problems (the mesh is refused):" in text and "removed 2 duplicate faces" in text


def test_inspect_missing_and_unreadable_files(tmp_path):
    missing = inspect_mesh(tmp_path / "none.obj")
    assert not missing.ok and "file not found" in missing.problems[0]
    assert "none.obj: REFUSED" in missing.format()
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"\x00\x01\x02")
    assert "not a PLY file" in inspect_mesh(garbage).problems[0]


def test_inspect_open_mesh_and_repairs_match_load(tmp_path):
    vertices, faces = grid()
    faces = np.concatenate([faces, faces[:1]])
    path = write_off(tmp_path / "grid.off", vertices, faces)
    report = inspect_mesh(path)
    assert report.ok and report.n_boundary_edges == 4 * 11 and report.n_boundary_loops == 1
    assert report.repairs == load_mesh(path).warnings
    assert "loads with repairs" in report.format()


# ------------------------------------------------------------------------------------------------
# Speed and real data
# ------------------------------------------------------------------------------------------------


def torus_triangles(n_around: int, n_tube: int) -> tuple[np.ndarray, np.ndarray]:
    vertices, quads = torus_quads(n_around, n_tube)
    return vertices, quads_to_triangles(quads)


def test_loads_a_50k_vertex_mesh_cleanly(tmp_path):
    """A clean 50k-vertex OFF loads without warnings (its speed is measured by benchmarks/bench_match.py's load
    stage, not asserted here: timed tests fail on a busy machine)."""
    vertices, faces = torus_triangles(250, 200)
    path = tmp_path / "big.off"
    with open(path, "w") as handle:
        handle.write(f"OFF\n{len(vertices)} {len(faces)} 0\n")
        np.savetxt(handle, vertices, fmt="%.17g")
        np.savetxt(handle, np.c_[np.full(len(faces), 3), faces], fmt="%d")
    mesh = load_mesh(path)
    assert mesh.n_vertices == 50_000 and mesh.warnings == []
    np.testing.assert_allclose(mesh.input_vertices, vertices)


@pytest.mark.parametrize("relative", ["FAUST_r/tr_reg_000.off", "SMAL_r/shapes_test/cow2.off"])
def test_real_benchmark_meshes_load_unchanged(relative):
    path = DATA / relative
    if not path.exists():
        pytest.skip(f"benchmark data not found: {path}")
    start = time.perf_counter()
    mesh = load_mesh(path)
    elapsed = time.perf_counter() - start
    print(f"{relative}: {mesh.n_vertices} vertices, {len(mesh.faces)} faces, {elapsed:.3f} s")
    declared = path.read_text().split("\n", 2)[1].split()
    assert mesh.n_vertices == mesh.n_input_vertices == int(declared[0])
    assert len(mesh.faces) == int(declared[1])
    assert mesh.warnings == [] and not mesh.non_manifold
    np.testing.assert_array_equal(mesh.input_ids, np.arange(mesh.n_vertices))
    assert areas(mesh.vertices, mesh.faces).sum() == pytest.approx(1.0)


# ------------------------------------------------------------------------------------------------
# The mesh cache
# ------------------------------------------------------------------------------------------------


def _count_analyses(monkeypatch) -> list[int]:
    """Make every full analysis (parse + checks) of a file append to the returned list."""
    calls: list[int] = []
    real = mesh_module._analyse

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(mesh_module, "_analyse", counted)
    return calls


def _assert_same_mesh(first, second):
    for name in ("vertices", "faces", "input_vertices", "input_faces", "input_ids", "to_internal", "center"):
        a, b = getattr(first, name), getattr(second, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert first.scale == second.scale and first.warnings == second.warnings
    assert first.non_manifold == second.non_manifold


def test_second_load_comes_from_the_cache_and_equals_the_first(tmp_path, monkeypatch, sphere):
    vertices, faces = sphere
    faces = np.vstack([faces, faces[:3]])  # duplicate faces: a load with repair warnings
    path = write_off(tmp_path / "ball.off", vertices, faces)
    calls = _count_analyses(monkeypatch)
    first = load_mesh(path)
    assert first.warnings and len(calls) == 1
    copy = tmp_path / "copy.off"
    copy.write_bytes(path.read_bytes())
    second = load_mesh(copy)
    assert len(calls) == 1  # same bytes under another name: no second analysis
    _assert_same_mesh(first, second)
    assert second.name == "copy" and second.path == copy


def test_edited_file_is_analysed_again(tmp_path, monkeypatch, sphere):
    vertices, faces = sphere
    path = write_off(tmp_path / "ball.off", vertices, faces)
    calls = _count_analyses(monkeypatch)
    before = load_mesh(path)
    write_off(path, vertices * 2.0, faces)
    after = load_mesh(path)
    assert len(calls) == 2
    np.testing.assert_allclose(after.input_vertices, 2.0 * before.input_vertices)


def test_refused_file_is_checked_on_every_load(tmp_path, monkeypatch, private_cache, sphere):
    vertices, faces = sphere
    both = np.concatenate([vertices, vertices + [3.0, 0, 0]]), np.concatenate([faces, faces + len(vertices)])
    path = write_off(tmp_path / "pair.off", *both)
    calls = _count_analyses(monkeypatch)
    for _ in range(2):
        with pytest.raises(MeshError, match="2 connected components"):
            load_mesh(path)
    assert len(calls) == 2
    assert not list(private_cache.glob("**/meshes/*.npz"))


def test_corrupt_or_inconsistent_cache_entry_is_a_miss(tmp_path, monkeypatch, private_cache, sphere):
    path = write_off(tmp_path / "ball.off", *sphere)
    reference = load_mesh(path)
    (entry,) = private_cache.glob("**/meshes/*.npz")
    calls = _count_analyses(monkeypatch)
    entry.write_bytes(b"not a zip file")
    _assert_same_mesh(reference, load_mesh(path))
    stored = dict(np.load(entry))
    stored["faces"] = stored["faces"] + len(reference.vertices)  # faces pointing past the vertices
    with open(entry, "wb") as stream:
        np.savez(stream, **stored)
    _assert_same_mesh(reference, load_mesh(path))
    assert len(calls) == 2


def test_no_mesh_cache_when_caching_is_off(tmp_path, monkeypatch, sphere):
    monkeypatch.setenv("CORRVIEW_CACHE", "off")
    path = write_off(tmp_path / "ball.off", *sphere)
    calls = _count_analyses(monkeypatch)
    load_mesh(path)
    load_mesh(path)
    assert len(calls) == 2
