"""Triangle meshes: reading (OFF, OBJ, PLY, STL), validation, repair and normalisation.

Two numberings exist for every mesh:

- the **user's** numbering: the vertices exactly as stored in the file, in file order
  (``Mesh.input_vertices``, ``Mesh.input_faces``). Everything that leaves the library uses it.
- the **internal** numbering: the repaired mesh the operators are computed on (``Mesh.vertices``,
  ``Mesh.faces``). It keeps the user's vertices that lie on the kept surface, in the user's order.

``Mesh.input_ids`` (internal -> user) and ``Mesh.to_internal`` (user -> internal) convert between them.
A user vertex that was dropped (unreferenced, or on a dropped small component) stands for its nearest kept
vertex in 3D.

Every problem is either repaired (one warning line in ``Mesh.warnings``) or refused with a ``MeshError``
whose text is one line, ``'<file name>: <problem>'``. Warning lines carry no file name; prefix them with
``Mesh.name`` when showing them next to other meshes' warnings.
"""
from __future__ import annotations

import re
import struct
import warnings as _warnings
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Callable

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

SUPPORTED_SUFFIXES = (".off", ".obj", ".ply", ".stl")
DEFAULT_MIN_VERTICES = 100
# Small components are dropped automatically only while together they hold at most this share of the area.
MAX_DROPPED_AREA_FRACTION = 0.10
# A face is degenerate when twice its area is at most this times its longest edge squared (collinear corners).
DEGENERATE_RELATIVE_AREA = 1e-12
# How many component sizes a refusal lists.
_LISTED_COMPONENTS = 5


class MeshError(ValueError):
    """A mesh that cannot be used. ``str(err)`` is one line: ``'<file name>: <problem>'``."""


class _Unreadable(Exception):
    """The file cannot be parsed at all; ``str`` is the problem (without the file name)."""


@dataclass(eq=False, repr=False)
class Mesh:
    """A validated, repaired and normalised triangle mesh.

    Internal arrays (what operators use): ``vertices`` (n, 3) float64, centred at the area-weighted centroid
    and scaled to unit total area; ``faces`` (m, 3) int64 into ``vertices``, consistently oriented.
    User arrays (what files and viewers use): ``input_vertices`` (n_input, 3) float64 exactly as in the file,
    ``input_faces`` (m_input, 3) int64, the file's triangles (polygons fan-triangulated), user numbering.
    Maps: ``input_ids`` (n,) int64, user vertex of internal vertex i; ``to_internal`` (n_input,) int64,
    internal vertex standing for each user vertex (itself if kept, else the nearest kept vertex in 3D).
    ``vertices == (input_vertices[input_ids] - center) * scale``.
    ``warnings``: one line per repair made (no file name). ``non_manifold``: operators must use a robust
    (tufted) Laplacian.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str
    path: Path | None
    input_vertices: np.ndarray
    input_faces: np.ndarray
    input_ids: np.ndarray
    to_internal: np.ndarray
    center: np.ndarray
    scale: float
    warnings: list[str] = field(default_factory=list)
    non_manifold: bool = False

    @property
    def n_vertices(self) -> int:
        """Number of internal vertices."""
        return int(self.vertices.shape[0])

    @property
    def n_input_vertices(self) -> int:
        """Number of vertices in the user's file."""
        return int(self.input_vertices.shape[0])

    def to_display(self) -> np.ndarray:
        """User vertices (n_input, 3) mapped with the same centre and scale as the internal ones (for viewers)."""
        return (self.input_vertices - self.center) * self.scale

    def __repr__(self) -> str:
        return (
            f"Mesh({self.name!r}, {self.n_vertices} vertices, {len(self.faces)} faces, "
            f"{self.n_input_vertices} input vertices, {len(self.warnings)} warnings"
            f"{', non-manifold' if self.non_manifold else ''})"
        )


@dataclass(eq=False)
class MeshReport:
    """What ``inspect_mesh`` found in a file (counts in the user's numbering, lengths in file units).

    ``n_faces``: face records in the file (polygons count once); ``n_triangles``: after fan triangulation.
    Boundary and non-manifold counts describe the part that would be kept (the largest component).
    ``bounding_box``: (2, 3) array, rows = min corner, max corner (None when there are no finite vertices).
    ``problems``: why the mesh would be refused (empty when it loads); ``repairs``: the warnings loading gives.
    """

    path: Path
    n_vertices: int = 0
    n_faces: int = 0
    n_triangles: int = 0
    n_components: int = 0
    n_boundary_edges: int = 0
    n_boundary_loops: int = 0
    non_manifold_edges: int = 0
    non_manifold_vertices: int = 0
    degenerate_faces: int = 0
    duplicate_faces: int = 0
    unreferenced_vertices: int = 0
    surface_area: float = 0.0
    bounding_box: np.ndarray | None = None
    problems: list[str] = field(default_factory=list)
    repairs: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when ``load_mesh`` would accept the file."""
        return not self.problems

    def format(self) -> str:
        """Multi-line human-readable report."""
        status = "REFUSED" if self.problems else ("loads with repairs" if self.repairs else "OK")
        lines = [
            f"{self.path.name}: {status}",
            f"  vertices: {self.n_vertices}   faces: {self.n_faces} ({self.n_triangles} triangles)",
            f"  connected components: {self.n_components}   "
            f"boundary: {self.n_boundary_edges} edges in {self.n_boundary_loops} loops",
            f"  non-manifold: {self.non_manifold_edges} edges, {self.non_manifold_vertices} vertices",
            f"  degenerate faces: {self.degenerate_faces}   duplicate faces: {self.duplicate_faces}   "
            f"unreferenced vertices: {self.unreferenced_vertices}",
            f"  surface area: {self.surface_area:.6g} (file units)",
        ]
        if self.bounding_box is not None:
            low, high = self.bounding_box
            size = high - low
            lines.append(
                "  bounding box: "
                f"[{low[0]:.4g}, {low[1]:.4g}, {low[2]:.4g}] to [{high[0]:.4g}, {high[1]:.4g}, {high[2]:.4g}]"
                f"  (size {size[0]:.4g} x {size[1]:.4g} x {size[2]:.4g})"
            )
        if self.repairs:
            lines.append("  repairs on loading:")
            lines.extend(f"    - {repair}" for repair in self.repairs)
        if self.problems:
            lines.append("  problems (the mesh is refused):")
            lines.extend(f"    - {problem}" for problem in self.problems)
        return "\n".join(lines)


# --------------------------------------------------------------------------------------------------
# Public entry points
# --------------------------------------------------------------------------------------------------


def load_mesh(path, *, min_vertices: int = DEFAULT_MIN_VERTICES) -> Mesh:
    """Read, validate, repair and normalise a mesh file (.off .obj .ply .stl, any case).

    Raises ``MeshError('<file name>: <problem>')`` for a mesh that cannot be used.
    """
    path = Path(path)
    try:
        polygons = _read(path)
    except _Unreadable as err:
        raise MeshError(f"{path.name}: {err}") from None
    findings = _analyse(polygons, min_vertices)
    return _mesh_or_error(findings, polygons, name=path.stem, label=path.name, path=path)


def mesh_from_arrays(vertices, faces, *, name: str = "mesh", min_vertices: int = DEFAULT_MIN_VERTICES) -> Mesh:
    """Validate, repair and normalise a mesh given as arrays.

    vertices: (n, 3) numbers in the user's numbering; faces: (m, k) integer vertex ids, k >= 3 (polygons with
    k > 3 are fan-triangulated). Raises ``MeshError('<name>: <problem>')``.
    """
    try:
        polygons = _polygons_from_arrays(vertices, faces)
    except _Unreadable as err:
        raise MeshError(f"{name}: {err}") from None
    findings = _analyse(polygons, min_vertices)
    return _mesh_or_error(findings, polygons, name=name, label=name, path=None)


def inspect_mesh(path, *, min_vertices: int = DEFAULT_MIN_VERTICES) -> MeshReport:
    """Report on a mesh file without loading it for matching; never raises for a bad or missing file."""
    path = Path(path)
    report = MeshReport(path=path)
    try:
        polygons = _read(path)
    except _Unreadable as err:
        report.problems.append(str(err))
        return report
    findings = _analyse(polygons, min_vertices)
    for report_field in fields(MeshReport):
        if report_field.name != "path":
            setattr(report, report_field.name, getattr(findings, report_field.name))
    return report


def _mesh_or_error(findings: _Findings, polygons: _Polygons, *, name: str, label: str, path: Path | None) -> Mesh:
    if findings.problems:
        raise MeshError(f"{label}: " + "; ".join(findings.problems))
    return Mesh(
        vertices=findings.internal_vertices,
        faces=findings.internal_faces,
        name=name,
        path=path,
        input_vertices=polygons.vertices,
        input_faces=findings.input_faces,
        input_ids=findings.input_ids,
        to_internal=findings.to_internal,
        center=findings.center,
        scale=findings.scale,
        warnings=findings.repairs,
        non_manifold=findings.non_manifold_edges > 0 or findings.non_manifold_vertices > 0,
    )


# --------------------------------------------------------------------------------------------------
# Readers: file -> _Polygons (vertices and polygon faces, user numbering, nothing repaired yet)
# --------------------------------------------------------------------------------------------------


@dataclass
class _Polygons:
    """Raw content of a mesh file.

    vertices (n, 3) float64 in file order; sizes (p,) int64 corner count of each face; indices (sizes.sum(),)
    int64 0-based vertex ids of all faces concatenated. index_base: how the file counts vertices (1 for OBJ),
    used only to quote indices in messages. notes: repairs the reader made; problems: refusals it found.
    """

    vertices: np.ndarray
    sizes: np.ndarray
    indices: np.ndarray
    index_base: int = 0
    notes: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)


def _read(path: Path) -> _Polygons:
    if not path.exists():
        raise _Unreadable(f"file not found ({path})")
    if path.is_dir():
        raise _Unreadable(f"is a directory, not a mesh file ({path})")
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise _Unreadable(
            f"unsupported format '{path.suffix or '(no extension)'}' (supported: {', '.join(SUPPORTED_SUFFIXES)})"
        )
    try:
        data = path.read_bytes()
    except OSError as err:
        raise _Unreadable(f"cannot read the file ({err.strerror or err})") from None
    if not data.strip():
        raise _Unreadable("empty file")
    if suffix == ".off":
        return _read_off(data.decode("utf-8-sig", errors="replace"))
    if suffix == ".obj":
        return _read_obj(data.decode("utf-8-sig", errors="replace"))
    if suffix == ".ply":
        return _read_ply(data)
    return _read_stl(data)


def _polygons_from_arrays(vertices, faces) -> _Polygons:
    try:
        vertex_array = np.array(vertices, dtype=np.float64)
    except (TypeError, ValueError):
        raise _Unreadable("vertices must be an (n, 3) array of numbers") from None
    if vertex_array.ndim != 2 or vertex_array.shape[1] != 3:
        raise _Unreadable(f"vertices must have shape (n, 3), got {vertex_array.shape}")
    try:
        face_array = np.asarray(faces)
    except ValueError:
        raise _Unreadable("faces must be an (m, k) integer array, k >= 3 (ragged input given)") from None
    if face_array.size == 0:
        face_array = face_array.reshape(0, 3)
    if face_array.ndim != 2 or face_array.dtype.kind not in "iuf":
        raise _Unreadable(f"faces must be an (m, k) integer array, k >= 3, got shape {face_array.shape}")
    if face_array.dtype.kind == "f":
        if not np.all(np.isfinite(face_array)) or np.any(face_array != np.round(face_array)):
            raise _Unreadable("faces must hold integer vertex ids (got non-integer values)")
    face_array = face_array.astype(np.int64)
    sizes = np.full(face_array.shape[0], face_array.shape[1], dtype=np.int64)
    return _Polygons(vertices=vertex_array, sizes=sizes, indices=face_array.ravel())


def _loadtxt(lines: list[str], dtype) -> np.ndarray | None:
    """Rows of whitespace-separated numbers as a 2-D array, or None when rows are ragged or not numbers."""
    if not lines:
        return None
    try:
        with _warnings.catch_warnings():
            _warnings.simplefilter("ignore")
            return np.loadtxt(lines, dtype=dtype, ndmin=2, comments=None)
    except ValueError:
        return None


def _parse_vertex_rows(rows: list[str], locate: Callable[[int], str]) -> np.ndarray:
    """(len(rows), 3) float64 from rows whose first three numbers are x y z (extra columns ignored).

    ``locate(row_index)`` names a row's place in the file for error messages (e.g. 'line 12').
    """
    table = _loadtxt(rows, np.float64)
    if table is not None and table.shape[1] >= 3:
        return np.ascontiguousarray(table[:, :3])
    vertices = np.empty((len(rows), 3))
    for row_index, row in enumerate(rows):
        try:
            vertices[row_index] = [float(token) for token in row.split()[:3]]
        except ValueError:
            raise _Unreadable(
                f"{locate(row_index)}: expected 3 vertex coordinates, got '{row.strip()[:60]}'"
            ) from None
    return vertices


def _parse_counted_faces(rows: list[str], locate: Callable[[int], str]) -> tuple[np.ndarray, np.ndarray]:
    """Rows 'k i_1 ... i_k [anything]' -> (sizes (p,), indices (sum k,)) as stored (no base shift).

    ``locate(row_index)`` names a row's place in the file for error messages.
    """
    table = _loadtxt(rows, np.int64)
    if table is not None:
        size = table[0, 0]
        if size >= 0 and table.shape[1] >= size + 1 and np.all(table[:, 0] == size):
            return np.full(len(rows), size, dtype=np.int64), table[:, 1 : size + 1].ravel()
    sizes: list[int] = []
    indices: list[int] = []
    for row_index, row in enumerate(rows):
        tokens = row.split()
        try:
            size = int(tokens[0])
            ids = [int(token) for token in tokens[1 : size + 1]]
        except ValueError:
            raise _Unreadable(f"{locate(row_index)}: cannot read face '{row.strip()[:60]}'") from None
        if size < 0 or len(ids) < size:
            raise _Unreadable(f"{locate(row_index)}: face declares {size} vertices but lists {len(ids)}")
        sizes.append(size)
        indices.extend(ids)
    return np.array(sizes, dtype=np.int64), np.array(indices, dtype=np.int64)


_OFF_HEADER = re.compile(r"(ST)?C?N?OFF", re.IGNORECASE)


def _is_integer(token: str) -> bool:
    return token.lstrip("+-").isdigit()


def _content_lines(text: str) -> tuple[list[str], list[int] | range]:
    """Non-blank lines with '#' comments removed, and their 1-based line numbers in the file."""
    lines = text.splitlines()
    if "#" not in text and not any(not line or line.isspace() for line in lines):
        return lines, range(1, len(lines) + 1)
    if "#" in text:
        lines = [line.split("#", 1)[0] for line in lines]
    numbered = [(number, stripped) for number, line in enumerate(lines, 1) if (stripped := line.strip())]
    return [line for _, line in numbered], [number for number, _ in numbered]


def _read_off(text: str) -> _Polygons:
    lines, line_numbers = _content_lines(text)
    if not lines:
        raise _Unreadable("empty file")
    first = lines[0].split()
    position = 1
    if _is_integer(first[0]):
        counts = first
    else:
        if not _OFF_HEADER.fullmatch(first[0]):
            raise _Unreadable(f"not an OFF file (first line '{lines[0][:40]}')")
        if any(token.upper() == "BINARY" for token in first[1:]):
            raise _Unreadable("binary OFF is not supported (save the mesh as ASCII OFF)")
        counts = first[1:]
        if not counts and len(lines) > 1:
            counts = lines[1].split()
            position = 2
    try:
        n_vertices, n_faces = int(counts[0]), int(counts[1])
    except (ValueError, IndexError):
        raise _Unreadable("missing or bad 'vertices faces edges' counts line after the OFF header") from None
    if n_vertices < 0 or n_faces < 0:
        raise _Unreadable(f"negative vertex or face count ({n_vertices} {n_faces})")
    vertex_end = position + n_vertices
    if vertex_end > len(lines):
        raise _Unreadable(f"file ends after {len(lines) - position} of {n_vertices} vertices")
    face_end = vertex_end + n_faces
    if face_end > len(lines):
        raise _Unreadable(f"file ends after {len(lines) - vertex_end} of {n_faces} faces")
    vertices = (
        _parse_vertex_rows(lines[position:vertex_end], lambda row: f"line {line_numbers[position + row]}")
        if n_vertices
        else np.empty((0, 3))
    )
    if n_faces:
        sizes, indices = _parse_counted_faces(
            lines[vertex_end:face_end], lambda row: f"line {line_numbers[vertex_end + row]}"
        )
    else:
        sizes, indices = np.empty(0, np.int64), np.empty(0, np.int64)
    return _Polygons(vertices=vertices, sizes=sizes, indices=indices)


_OBJ_STATEMENT = re.compile(r"^[ \t]*([vfl])[ \t]+([^\n]*)", re.MULTILINE)


def _read_obj(text: str) -> _Polygons:
    statements = _OBJ_STATEMENT.findall(text)  # (keyword, rest of line) for 'v', 'f' and 'l', in file order
    if "#" in text:
        statements = [(keyword, rest.split("#", 1)[0]) for keyword, rest in statements]
    vertex_rows = [rest for keyword, rest in statements if keyword == "v"]
    face_rows = [rest for keyword, rest in statements if keyword == "f"]
    n_line_elements = len(statements) - len(vertex_rows) - len(face_rows)
    problems = []
    if n_line_elements:
        problems.append(
            f"{n_line_elements} line elements ('l'); only surfaces made of faces ('f') are supported"
        )
    vertices = (
        _parse_vertex_rows(vertex_rows, lambda row: f"vertex {row + 1} ('v' statement)")
        if vertex_rows
        else np.empty((0, 3))
    )
    if not face_rows:
        return _Polygons(vertices, np.empty(0, np.int64), np.empty(0, np.int64), 1, problems=problems)
    # Keep only the vertex index of each 'v/vt/vn' corner.
    joined = "\n".join(face_rows)
    if "/" in joined:
        joined = re.sub(r"/\S*", "", joined)
    corner_rows = joined.split("\n")
    table = _loadtxt(corner_rows, np.int64)
    if table is not None:
        sizes = np.full(len(corner_rows), table.shape[1], dtype=np.int64)
        stored = table.ravel()
    else:
        size_list, stored_list = [], []
        for row_index, row in enumerate(corner_rows):
            try:
                ids = [int(token) for token in row.split()]
            except ValueError:
                raise _Unreadable(
                    f"face {row_index + 1} ('f' statement): cannot read '{face_rows[row_index].strip()[:60]}'"
                ) from None
            size_list.append(len(ids))
            stored_list.extend(ids)
        sizes, stored = np.array(size_list, dtype=np.int64), np.array(stored_list, dtype=np.int64)
    # OBJ counts from 1; 0 is invalid (becomes -1, quoted as 0 in messages); negative ids count back from the
    # last vertex defined before the face.
    indices = np.where(stored > 0, stored - 1, -1)
    relative = stored < 0
    if relative.any():
        keywords = np.array([keyword for keyword, _ in statements])
        defined_before_face = np.cumsum(keywords == "v")[keywords == "f"]
        indices[relative] = np.repeat(defined_before_face, sizes)[relative] + stored[relative]
    return _Polygons(vertices, sizes, indices, index_base=1, problems=problems)


_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_PLY_FACE_LISTS = ("vertex_indices", "vertex_index")


@dataclass
class _PlyProperty:
    name: str
    value_type: str  # numpy type code, e.g. 'f4'
    count_type: str | None = None  # list properties only


@dataclass
class _PlyElement:
    name: str
    count: int
    properties: list[_PlyProperty] = field(default_factory=list)


def _read_ply(data: bytes) -> _Polygons:
    marker = re.search(rb"end_header[ \t]*\r?\n", data)
    if not data.startswith(b"ply") or marker is None:
        raise _Unreadable("not a PLY file (missing 'ply' or 'end_header')")
    header = data[: marker.start()].decode("ascii", errors="replace").splitlines()
    body = data[marker.end() :]
    file_format = None
    elements: list[_PlyElement] = []
    for line in header[1:]:
        tokens = line.split()
        if not tokens or tokens[0] in ("comment", "obj_info"):
            continue
        try:
            if tokens[0] == "format":
                file_format = tokens[1]
            elif tokens[0] == "element":
                elements.append(_PlyElement(tokens[1], int(tokens[2])))
            elif tokens[0] == "property" and tokens[1] == "list":
                list_property = _PlyProperty(tokens[4], _PLY_TYPES[tokens[3]], _PLY_TYPES[tokens[2]])
                elements[-1].properties.append(list_property)
            elif tokens[0] == "property":
                elements[-1].properties.append(_PlyProperty(tokens[2], _PLY_TYPES[tokens[1]]))
            else:
                raise ValueError
        except (ValueError, IndexError, KeyError):
            raise _Unreadable(f"bad PLY header line '{line[:60]}'") from None
    if file_format == "ascii":
        tables = _ply_ascii_tables(body, elements)
    elif file_format in ("binary_little_endian", "binary_big_endian"):
        tables = _ply_binary_tables(body, elements, "<" if file_format == "binary_little_endian" else ">")
    else:
        raise _Unreadable(f"unknown PLY format '{file_format}'")
    if "vertex" not in tables:
        raise _Unreadable("PLY file has no 'vertex' element")
    vertex_table = tables["vertex"]
    if not all(axis in vertex_table for axis in "xyz"):
        raise _Unreadable("PLY 'vertex' element has no x, y, z properties")
    vertices = np.stack([np.asarray(vertex_table[axis], dtype=np.float64) for axis in "xyz"], axis=1)
    face_table = tables.get("face", {})
    face_list = next((face_table[name] for name in _PLY_FACE_LISTS if name in face_table), None)
    if face_list is None:
        if face_table:
            raise _Unreadable("PLY 'face' element has no 'vertex_indices' list")
        return _Polygons(vertices, np.empty(0, np.int64), np.empty(0, np.int64))
    sizes, indices = face_list
    return _Polygons(vertices, sizes, indices)


def _ply_ascii_tables(body: bytes, elements: list[_PlyElement]) -> dict[str, dict]:
    """element name -> {property name: (count,) array for scalars, (sizes, flat values) for lists}."""
    lines = [line for line in body.decode("ascii", errors="replace").splitlines() if line.strip()]
    tables: dict[str, dict] = {}
    position = 0
    for element in elements:
        rows = lines[position : position + element.count]
        if len(rows) < element.count:
            raise _Unreadable(f"file ends after {len(rows)} of {element.count} '{element.name}' rows")
        position += element.count
        if element.name not in ("vertex", "face"):
            continue
        list_positions = [k for k, prop in enumerate(element.properties) if prop.count_type is not None]
        if not list_positions:
            table = _loadtxt(rows, np.float64) if rows else np.empty((0, len(element.properties)))
            if table is None or table.shape[1] < len(element.properties):
                raise _Unreadable(f"cannot read the PLY '{element.name}' rows as numbers")
            tables[element.name] = {prop.name: table[:, k] for k, prop in enumerate(element.properties)}
            continue
        first_list = list_positions[0]
        prop = element.properties[first_list]
        if element.name != "face" or prop.name not in _PLY_FACE_LISTS or any(
            p.count_type is not None for p in element.properties[:first_list]
        ):
            raise _Unreadable(f"unsupported list property '{prop.name}' in PLY '{element.name}' element")
        if first_list:
            rows = [" ".join(row.split()[first_list:]) for row in rows]
        faces = (
            _parse_counted_faces(rows, lambda row: f"face {row + 1}")
            if rows
            else (np.empty(0, np.int64), np.empty(0, np.int64))
        )
        tables["face"] = {prop.name: faces}
    return tables


def _ply_binary_tables(body: bytes, elements: list[_PlyElement], endian: str) -> dict[str, dict]:
    """element name -> {property name: (count,) array for scalars, (sizes, flat values) for lists}."""
    tables: dict[str, dict] = {}
    offset = 0
    for element in elements:
        try:
            table, offset = _ply_binary_element(body, offset, element, endian)
        except (ValueError, struct.error):
            raise _Unreadable(f"file is truncated in the PLY '{element.name}' element") from None
        tables[element.name] = table
    return tables


def _ply_binary_element(body: bytes, offset: int, element: _PlyElement, endian: str) -> tuple[dict, int]:
    """Parse one binary element starting at ``offset``; returns its table and the offset after it."""
    properties = element.properties
    if element.count == 0:
        empty = {p.name: (np.empty(0, np.int64), np.empty(0, np.int64)) if p.count_type else np.empty(0)
                 for p in properties}
        return empty, offset
    # Fast path: every list has the same length as in the first row -> one fixed-size record per row.
    fields_, cursor = [], offset
    for k, prop in enumerate(properties):
        if prop.count_type is None:
            fields_.append((f"p{k}", endian + prop.value_type))
            cursor += np.dtype(prop.value_type).itemsize
        else:
            length = int(np.frombuffer(body, endian + prop.count_type, 1, cursor)[0])
            fields_.append((f"n{k}", endian + prop.count_type))
            fields_.append((f"p{k}", endian + prop.value_type, (length,)))
            cursor += np.dtype(prop.count_type).itemsize + length * np.dtype(prop.value_type).itemsize
    record = np.dtype(fields_)
    if offset + record.itemsize * element.count <= len(body):
        rows = np.frombuffer(body, record, element.count, offset)
        uniform = all(
            np.all(rows[f"n{k}"] == rows[f"p{k}"].shape[1])
            for k, prop in enumerate(properties)
            if prop.count_type is not None
        )
        if uniform:
            table = {}
            for k, prop in enumerate(properties):
                values = rows[f"p{k}"]
                if prop.count_type is None:
                    table[prop.name] = values
                else:
                    table[prop.name] = (
                        np.full(element.count, values.shape[1], dtype=np.int64),
                        values.astype(np.int64).ravel(),
                    )
            return table, offset + record.itemsize * element.count
    # Slow path: lists of varying length, read row by row.
    columns: dict[str, list] = {prop.name: [] for prop in properties}
    sizes: dict[str, list] = {prop.name: [] for prop in properties if prop.count_type}
    formats = {
        prop.name: (
            struct.Struct(endian + np.dtype(prop.value_type).char),
            struct.Struct(endian + np.dtype(prop.count_type).char) if prop.count_type else None,
        )
        for prop in properties
    }
    for _ in range(element.count):
        for prop in properties:
            value_format, count_format = formats[prop.name]
            if count_format is None:
                columns[prop.name].append(value_format.unpack_from(body, offset)[0])
                offset += value_format.size
            else:
                length = count_format.unpack_from(body, offset)[0]
                offset += count_format.size
                values = struct.unpack_from(f"{endian}{length}{value_format.format[-1]}", body, offset)
                offset += length * value_format.size
                sizes[prop.name].append(length)
                columns[prop.name].extend(values)
    table = {}
    for prop in properties:
        if prop.count_type is None:
            table[prop.name] = np.array(columns[prop.name])
        else:
            table[prop.name] = (np.array(sizes[prop.name], dtype=np.int64), np.array(columns[prop.name], np.int64))
    return table, offset


_STL_RECORD = np.dtype([("normal", "<f4", (3,)), ("corners", "<f4", (3, 3)), ("attribute", "<u2")])


def _read_stl(data: bytes) -> _Polygons:
    if len(data) >= 84:
        n_triangles = int.from_bytes(data[80:84], "little")
        if 84 + _STL_RECORD.itemsize * n_triangles == len(data):
            records = np.frombuffer(data, _STL_RECORD, n_triangles, 84)
            return _merge_stl_corners(records["corners"].reshape(-1, 3).astype(np.float64))
    text = data.decode("ascii", errors="replace")
    if not text.lstrip().lower().startswith("solid"):
        raise _Unreadable("not an STL file (neither binary STL nor ASCII 'solid ...')")
    found = re.findall(r"\bvertex\s+(\S+)\s+(\S+)\s+(\S+)", text)
    n_facets = len(re.findall(r"\bfacet\b", text))
    try:
        corners = np.array(found, dtype=np.float64).reshape(-1, 3)
    except ValueError:
        raise _Unreadable("cannot read the ASCII STL vertex coordinates") from None
    if len(corners) != 3 * n_facets:
        raise _Unreadable(f"ASCII STL has {n_facets} facets but {len(corners)} vertices (need 3 per facet)")
    return _merge_stl_corners(corners)


def _merge_stl_corners(corners: np.ndarray) -> _Polygons:
    """STL stores each triangle's corners (3m, 3) separately: merge identical positions, numbered by first use."""
    if len(corners) == 0:
        return _Polygons(corners, np.empty(0, np.int64), np.empty(0, np.int64))
    corner_vertex, first_use = _equal_rows(corners)
    by_first_use = np.argsort(first_use)
    rank = np.empty_like(by_first_use)
    rank[by_first_use] = np.arange(len(by_first_use))
    note = (
        f"merged {len(corners)} STL triangle corners into {len(first_use)} vertices at identical positions "
        "(STL stores no shared vertices; vertices are numbered by first use)"
    )
    return _Polygons(
        vertices=corners[first_use[by_first_use]],
        sizes=np.full(len(corners) // 3, 3, dtype=np.int64),
        indices=rank[corner_vertex],
        notes=[note],
    )


# --------------------------------------------------------------------------------------------------
# Validation and repair: _Polygons -> _Findings (statistics, problems, repairs, internal mesh)
# --------------------------------------------------------------------------------------------------


@dataclass
class _Findings:
    """Everything learnt about a mesh; the internal arrays are set only when there are no problems."""

    n_vertices: int = 0
    n_faces: int = 0
    n_triangles: int = 0
    n_components: int = 0
    n_boundary_edges: int = 0
    n_boundary_loops: int = 0
    non_manifold_edges: int = 0
    non_manifold_vertices: int = 0
    degenerate_faces: int = 0
    duplicate_faces: int = 0
    unreferenced_vertices: int = 0
    surface_area: float = 0.0
    bounding_box: np.ndarray | None = None
    problems: list[str] = field(default_factory=list)
    repairs: list[str] = field(default_factory=list)
    input_faces: np.ndarray | None = None  # (m_input, 3) user triangles
    internal_vertices: np.ndarray | None = None  # (n, 3) normalised
    internal_faces: np.ndarray | None = None  # (m, 3)
    input_ids: np.ndarray | None = None  # (n,)
    to_internal: np.ndarray | None = None  # (n_input,)
    center: np.ndarray | None = None  # (3,)
    scale: float = 1.0


def _equal_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Groups of equal rows of ``rows`` (r, c): (group of each row (r,), first row of each group (g,)).

    Groups are numbered in lexicographic order of their rows; NaN never equals anything.
    """
    if len(rows) == 0:
        return np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64)
    order = np.lexsort(rows.T[::-1])
    sorted_rows = rows[order]
    opens_group = np.r_[True, np.any(sorted_rows[1:] != sorted_rows[:-1], axis=1)]
    group = np.empty(len(rows), dtype=np.int64)
    group[order] = np.cumsum(opens_group) - 1
    first_row = np.minimum.reduceat(order, np.flatnonzero(opens_group))
    return group, first_row


def _plural(count: int, word: str, plural: str | None = None) -> str:
    return f"{count} {word if count == 1 else (plural or word + 's')}"


def _analyse(polygons: _Polygons, min_vertices: int) -> _Findings:
    vertices = polygons.vertices
    n_input = len(vertices)
    found = _Findings(
        n_vertices=n_input,
        n_faces=len(polygons.sizes),
        problems=list(polygons.problems),
        repairs=list(polygons.notes),
    )
    if n_input == 0:
        found.problems.insert(0, "no vertices (empty mesh)")
        return found
    finite = np.all(np.isfinite(vertices), axis=1)
    if finite.any():
        found.bounding_box = np.stack([vertices[finite].min(axis=0), vertices[finite].max(axis=0)])
    if not finite.all():
        bad = np.flatnonzero(~finite)
        found.problems.append(
            f"{_plural(len(bad), 'vertex', 'vertices')} with non-finite (NaN or infinite) coordinates "
            f"(first: vertex {bad[0] + polygons.index_base})"
        )
    if len(polygons.sizes) == 0:
        found.problems.append(f"no faces ({n_input} vertices only: a point cloud, not a surface)")
        return found

    triangles = _valid_triangles(polygons, finite, found)
    found.input_faces = triangles
    found.n_triangles = len(triangles)
    if len(triangles) == 0:
        return found

    kept_faces, face_area = _without_degenerate_and_duplicate_faces(vertices, triangles, found)
    if len(kept_faces) == 0:
        found.problems.append(
            f"all {_plural(len(triangles), 'face')} are degenerate (zero area or a repeated vertex)"
        )
        return found
    found.surface_area = float(face_area.sum())

    referenced = np.zeros(n_input, dtype=bool)
    referenced[kept_faces.ravel()] = True
    found.unreferenced_vertices = int(n_input - referenced.sum())
    if found.unreferenced_vertices:
        found.repairs.append(
            f"ignored {_plural(found.unreferenced_vertices, 'vertex', 'vertices')} used by no face "
            "(each stands for its nearest kept vertex)"
        )

    kept_faces = _largest_component(kept_faces, face_area, n_input, found)
    kept = np.zeros(n_input, dtype=bool)
    kept[kept_faces.ravel()] = True
    input_ids = np.flatnonzero(kept)
    to_internal = np.full(n_input, -1, dtype=np.int64)
    to_internal[input_ids] = np.arange(len(input_ids))
    internal_faces = to_internal[kept_faces]
    internal_faces = _inspect_topology(vertices[input_ids], internal_faces, found)

    if len(input_ids) < min_vertices:
        dropped = f" after repair (the file has {n_input})" if len(input_ids) < n_input else ""
        found.problems.append(f"only {len(input_ids)} vertices{dropped}; at least {min_vertices} are needed")
    if found.problems:
        return found

    dropped_ids = np.flatnonzero(~kept)
    if len(dropped_ids):
        _, nearest = cKDTree(vertices[input_ids]).query(vertices[dropped_ids])
        to_internal[dropped_ids] = nearest
    found.input_ids = input_ids
    found.to_internal = to_internal
    found.internal_faces = internal_faces
    found.center, found.scale, found.internal_vertices = _normalise(vertices[input_ids], internal_faces)
    return found


def _valid_triangles(polygons: _Polygons, finite: np.ndarray, found: _Findings) -> np.ndarray:
    """Fan-triangulate the usable polygons (m_input, 3); record refusals for the others."""
    sizes, indices, base = polygons.sizes, polygons.indices, polygons.index_base
    n_input = len(polygons.vertices)
    n_polygons = len(sizes)
    polygon_of_corner = np.repeat(np.arange(n_polygons), sizes)
    out_of_range = (indices < 0) | (indices >= n_input)
    if out_of_range.any():
        bad_values = indices[out_of_range]
        n_bad = len(np.unique(polygon_of_corner[out_of_range]))
        if bad_values.max() >= n_input:
            bound = f"max {n_input - 1 + base}, got {bad_values.max() + base}"
        else:
            bound = f"min {base}, got {bad_values.min() + base}"
        found.problems.append(f"{_plural(n_bad, 'face')} with vertex indices out of range ({bound})")
    short = sizes < 3
    if short.any():
        found.problems.append(
            f"{_plural(int(short.sum()), 'face')} with fewer than 3 vertices "
            f"(first: face {np.flatnonzero(short)[0] + base}, {sizes[short][0]} vertices)"
        )
    unusable_corner = out_of_range.copy()
    unusable_corner[~out_of_range] = ~finite[indices[~out_of_range]]
    usable = ~short & (np.bincount(polygon_of_corner[unusable_corner], minlength=n_polygons) == 0)
    if usable.all() and np.all(sizes == 3):
        return indices.reshape(-1, 3).astype(np.int64)
    starts = np.cumsum(sizes) - sizes
    use_sizes, use_starts = sizes[usable], starts[usable]
    n_fan = use_sizes - 2
    polygon = np.repeat(np.arange(len(use_sizes)), n_fan)
    step = np.arange(n_fan.sum()) - np.repeat(np.cumsum(n_fan) - n_fan, n_fan) + 1
    first = use_starts[polygon]
    triangles = np.stack([indices[first], indices[first + step], indices[first + step + 1]], axis=1)
    n_polygons_split = int(np.sum(use_sizes > 3))
    if n_polygons_split:
        found.repairs.append(
            f"fan-triangulated {_plural(n_polygons_split, 'polygon')} with more than 3 vertices "
            f"into {_plural(int(n_fan[use_sizes > 3].sum()), 'triangle')}"
        )
    return triangles.astype(np.int64)


def _without_degenerate_and_duplicate_faces(
    vertices: np.ndarray, triangles: np.ndarray, found: _Findings
) -> tuple[np.ndarray, np.ndarray]:
    """Faces (k, 3) that are neither degenerate nor repeats of an earlier face, and their areas (k,)."""
    corners = vertices[triangles]
    edge_a = corners[:, 1] - corners[:, 0]
    edge_b = corners[:, 2] - corners[:, 0]
    edge_c = corners[:, 2] - corners[:, 1]
    double_area = np.linalg.norm(np.cross(edge_a, edge_b), axis=1)
    longest_squared = np.max(
        np.stack([np.einsum("ij,ij->i", edge, edge) for edge in (edge_a, edge_b, edge_c)]), axis=0
    )
    first, second, third = triangles.T
    repeated = (first == second) | (second == third) | (first == third)
    degenerate = repeated | (double_area <= DEGENERATE_RELATIVE_AREA * longest_squared)
    found.degenerate_faces = int(degenerate.sum())
    if found.degenerate_faces:
        found.repairs.append(
            f"removed {_plural(found.degenerate_faces, 'degenerate face')} (zero area or a repeated vertex)"
        )
    candidates = np.flatnonzero(~degenerate)
    _, first_copy = _equal_rows(np.sort(triangles[candidates], axis=1))
    kept = np.zeros(len(candidates), dtype=bool)
    kept[first_copy] = True
    found.duplicate_faces = int(len(candidates) - len(first_copy))
    if found.duplicate_faces:
        found.repairs.append(f"removed {_plural(found.duplicate_faces, 'duplicate face')} (same three vertices)")
    kept_ids = candidates[kept]
    return triangles[kept_ids], 0.5 * double_area[kept_ids]


def _largest_component(faces: np.ndarray, face_area: np.ndarray, n_vertices: int, found: _Findings) -> np.ndarray:
    """Faces of the largest connected component (by area); record the repair or the refusal."""
    graph = sp.coo_matrix(
        (np.ones(2 * len(faces)), (faces[:, :2].ravel(), faces[:, 1:].ravel())), shape=(n_vertices, n_vertices)
    )
    _, vertex_label = connected_components(graph, directed=False)
    face_label = vertex_label[faces[:, 0]]
    labels, face_label = np.unique(face_label, return_inverse=True)
    found.n_components = len(labels)
    if len(labels) == 1:
        return faces
    area = np.bincount(face_label, weights=face_area)
    used = np.zeros(n_vertices, dtype=bool)
    used[faces.ravel()] = True
    vertex_count = np.bincount(np.searchsorted(labels, vertex_label[used]), minlength=len(labels))
    largest = int(np.argmax(area))
    dropped_fraction = 1.0 - area[largest] / area.sum()
    if dropped_fraction > MAX_DROPPED_AREA_FRACTION:
        by_area = np.argsort(-area)
        listed = ", ".join(
            f"{vertex_count[c]} vertices/{100 * area[c] / area.sum():.1f}%" for c in by_area[:_LISTED_COMPONENTS]
        )
        more = f", and {len(labels) - _LISTED_COMPONENTS} more" if len(labels) > _LISTED_COMPONENTS else ""
        found.problems.append(
            f"{len(labels)} connected components (sizes by area: {listed}{more}); the parts outside the largest "
            f"hold {100 * dropped_fraction:.1f}% of the area, more than the "
            f"{100 * MAX_DROPPED_AREA_FRACTION:.0f}% that may be dropped (split the file into one mesh per part)"
        )
    else:
        n_dropped = len(labels) - 1
        dropped_vertices = _plural(int(vertex_count.sum() - vertex_count[largest]), "vertex", "vertices")
        found.repairs.append(
            f"kept the largest of {len(labels)} connected components; dropped {n_dropped} smaller "
            f"{'one' if n_dropped == 1 else 'ones'} ({dropped_vertices}, {100 * dropped_fraction:.2f}% of the area), "
            "their vertices stand for the nearest kept vertex"
        )
    return faces[face_label == largest]


def _inspect_topology(vertices: np.ndarray, faces: np.ndarray, found: _Findings) -> np.ndarray:
    """Count boundary / non-manifold elements and orient the faces consistently (outward when closed).

    vertices (n, 3), faces (m, 3) in internal numbering. Returns the re-oriented faces (m, 3).
    Half-edge h = 3 f + k runs from corner k to corner (k + 1) % 3 of face f; corner ids equal half-edge ids.
    """
    n_vertices, n_faces = len(vertices), len(faces)
    start = faces.ravel()
    end = faces[:, [1, 2, 0]].ravel()
    edge_key = np.minimum(start, end) * n_vertices + np.maximum(start, end)
    order = np.argsort(edge_key, kind="stable")
    sorted_key = edge_key[order]
    opens_edge = np.r_[True, sorted_key[1:] != sorted_key[:-1]]
    edge_of_sorted = np.cumsum(opens_edge) - 1
    faces_per_edge = np.bincount(edge_of_sorted)
    found.n_boundary_edges = int(np.sum(faces_per_edge == 1))
    found.non_manifold_edges = int(np.sum(faces_per_edge > 2))
    faces_on_half_edge = np.empty(3 * n_faces, dtype=np.int64)
    faces_on_half_edge[order] = faces_per_edge[edge_of_sorted]

    boundary = faces_on_half_edge == 1
    if boundary.any():
        boundary_graph = sp.coo_matrix(
            (np.ones(int(boundary.sum())), (start[boundary], end[boundary])), shape=(n_vertices, n_vertices)
        )
        _, loop_label = connected_components(boundary_graph, directed=False)
        found.n_boundary_loops = len(np.unique(loop_label[start[boundary]]))

    # Consecutive half-edges on the same edge are glued: (first, second).
    glued = ~opens_edge[1:]
    first, second = order[:-1][glued], order[1:][glued]
    same_direction = start[first] == start[second]
    end_corner = 3 * (np.arange(3 * n_faces) // 3) + (np.arange(3 * n_faces) % 3 + 1) % 3

    # Non-manifold vertices: the corners around a vertex, glued across shared edges, form more than one fan.
    corner_a = np.where(same_direction, second, end_corner[second])
    corner_b = np.where(same_direction, end_corner[second], second)
    corner_graph = sp.coo_matrix(
        (np.ones(2 * len(first)), (np.r_[first, end_corner[first]], np.r_[corner_a, corner_b])),
        shape=(3 * n_faces, 3 * n_faces),
    )
    n_fans, fan = connected_components(corner_graph, directed=False)
    vertex_of_fan = np.empty(n_fans, dtype=np.int64)
    vertex_of_fan[fan] = start  # glued corners share their vertex, so each fan has one
    found.non_manifold_vertices = int(np.sum(np.bincount(vertex_of_fan, minlength=n_vertices) > 1))
    if found.non_manifold_edges or found.non_manifold_vertices:
        found.repairs.append(
            f"non-manifold: {_plural(found.non_manifold_edges, 'edge')} shared by more than 2 faces, "
            f"{_plural(found.non_manifold_vertices, 'vertex', 'vertices')} joining separate fans of faces; "
            "kept as is, operators use a robust (tufted) Laplacian"
        )

    return _orient(vertices, faces, first, second, same_direction, faces_on_half_edge, found)


def _orient(
    vertices: np.ndarray,
    faces: np.ndarray,
    first: np.ndarray,
    second: np.ndarray,
    same_direction: np.ndarray,
    faces_on_half_edge: np.ndarray,
    found: _Findings,
) -> np.ndarray:
    """Faces (m, 3) with a consistent winding across manifold edges, closed parts facing outward.

    Each face has two states (as given, flipped); two faces across a manifold edge must take states that make
    them traverse the edge in opposite directions. Components of the doubled state graph solve this at once.
    """
    n_faces = len(faces)
    manifold = faces_on_half_edge[first] == 2
    face_1, face_2 = first[manifold] // 3, second[manifold] // 3
    consistent = ~same_direction[manifold]
    states = sp.coo_matrix(
        (
            np.ones(2 * len(face_1)),
            (np.r_[face_1, face_1 + n_faces], np.r_[np.where(consistent, face_2, face_2 + n_faces),
                                                    np.where(consistent, face_2 + n_faces, face_2)]),
        ),
        shape=(2 * n_faces, 2 * n_faces),
    )
    _, state_label = connected_components(states, directed=False)
    conflicting = state_label[:n_faces] == state_label[n_faces:]
    if conflicting.any():
        found.problems.append(
            "non-orientable surface (like a Moebius strip): no consistent winding exists for "
            f"{_plural(int(conflicting.sum()), 'face')}"
        )
        return faces
    face_graph = sp.coo_matrix((np.ones(len(face_1)), (face_1, face_2)), shape=(n_faces, n_faces))
    _, patch = connected_components(face_graph, directed=False)
    _, reference = np.unique(patch, return_index=True)
    flip = state_label[n_faces:] == state_label[reference[patch]]
    patch_size = np.bincount(patch)
    flip ^= (np.bincount(patch, weights=flip) > patch_size / 2)[patch]  # keep the majority's winding
    n_inconsistent = int(flip.sum())
    if n_inconsistent:
        found.repairs.append(
            f"re-oriented {_plural(n_inconsistent, 'face')} of {n_faces} to give all faces a consistent winding"
        )
    oriented = np.where(flip[:, None], faces[:, [0, 2, 1]], faces)

    corners = vertices[oriented]
    signed_volume = np.bincount(
        patch, weights=np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2])) / 6.0
    )
    open_patch = np.bincount(patch, weights=(faces_on_half_edge != 2).reshape(-1, 3).any(axis=1)) > 0
    inward = ~open_patch & (signed_volume < 0)
    if inward.any():
        found.repairs.append(
            "reversed the winding of "
            + ("all faces" if inward.all() else f"{_plural(int(inward[patch].sum()), 'face')}")
            + " so that the normals of the closed surface point outward"
        )
        oriented = np.where(inward[patch][:, None], oriented[:, [0, 2, 1]], oriented)
    return oriented


def _normalise(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """(center (3,), scale, normalised vertices (n, 3)): area-weighted centroid at 0, unit total area."""
    corners = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    total = area.sum()
    center = (area[:, None] * corners.mean(axis=1)).sum(axis=0) / total
    scale = float(1.0 / np.sqrt(total))
    return center, scale, (vertices - center) * scale
