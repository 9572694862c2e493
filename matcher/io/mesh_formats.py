"""Mesh file readers (OFF, OBJ, PLY, STL): file -> :class:`Polygons` (vertices and polygon faces in the user's
numbering, exactly as stored, nothing repaired yet). Validation and repair live in :mod:`matcher.geometry.mesh`.

Written here rather than taken from trimesh so that vertex order is always kept and polygons, bad indices and
truncated files are reported instead of silently fixed.
"""
from __future__ import annotations

import re
import struct
import warnings as _warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

SUPPORTED_SUFFIXES = (".off", ".obj", ".ply", ".stl")


class UnreadableMeshFile(Exception):
    """The file cannot be parsed at all; ``str`` is the problem (without the file name)."""


@dataclass
class Polygons:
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


def read_polygons(path: Path) -> Polygons:
    if not path.exists():
        raise UnreadableMeshFile(f"file not found ({path})")
    if path.is_dir():
        raise UnreadableMeshFile(f"is a directory, not a mesh file ({path})")
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise UnreadableMeshFile(
            f"unsupported format '{path.suffix or '(no extension)'}' (supported: {', '.join(SUPPORTED_SUFFIXES)})"
        )
    try:
        data = path.read_bytes()
    except OSError as err:
        raise UnreadableMeshFile(f"cannot read the file ({err.strerror or err})") from None
    if not data.strip():
        raise UnreadableMeshFile("empty file")
    if suffix == ".off":
        return _read_off(data.decode("utf-8-sig", errors="replace"))
    if suffix == ".obj":
        return _read_obj(data.decode("utf-8-sig", errors="replace"))
    if suffix == ".ply":
        return _read_ply(data)
    return _read_stl(data)


def polygons_from_arrays(vertices, faces) -> Polygons:
    try:
        vertex_array = np.array(vertices, dtype=np.float64)
    except (TypeError, ValueError):
        raise UnreadableMeshFile("vertices must be an (n, 3) array of numbers") from None
    if vertex_array.ndim != 2 or vertex_array.shape[1] != 3:
        raise UnreadableMeshFile(f"vertices must have shape (n, 3), got {vertex_array.shape}")
    try:
        face_array = np.asarray(faces)
    except ValueError:
        raise UnreadableMeshFile("faces must be an (m, k) integer array, k >= 3 (ragged input given)") from None
    if face_array.size == 0:
        face_array = face_array.reshape(0, 3)
    if face_array.ndim != 2 or face_array.dtype.kind not in "iuf":
        raise UnreadableMeshFile(f"faces must be an (m, k) integer array, k >= 3, got shape {face_array.shape}")
    if face_array.dtype.kind == "f":
        if not np.all(np.isfinite(face_array)) or np.any(face_array != np.round(face_array)):
            raise UnreadableMeshFile("faces must hold integer vertex ids (got non-integer values)")
    face_array = face_array.astype(np.int64)
    sizes = np.full(face_array.shape[0], face_array.shape[1], dtype=np.int64)
    return Polygons(vertices=vertex_array, sizes=sizes, indices=face_array.ravel())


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
            raise UnreadableMeshFile(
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
            raise UnreadableMeshFile(f"{locate(row_index)}: cannot read face '{row.strip()[:60]}'") from None
        if size < 0 or len(ids) < size:
            raise UnreadableMeshFile(f"{locate(row_index)}: face declares {size} vertices but lists {len(ids)}")
        sizes.append(size)
        indices.extend(ids)
    return np.array(sizes, dtype=np.int64), np.array(indices, dtype=np.int64)


_OFF_HEADER = re.compile(r"(ST)?C?N?OFF", re.IGNORECASE)


def _is_integer(token: str) -> bool:
    return token.lstrip("+-").isdigit()


def _content_lines(text: str) -> tuple[list[str], list[int] | range]:
    """Non-blank lines with '#' comments removed, and their 1-based line numbers in the file."""
    lines = text.splitlines()
    if "#" not in text and "" not in lines and not any(map(str.isspace, lines)):
        return lines, range(1, len(lines) + 1)
    if "#" in text:
        lines = [line.split("#", 1)[0] for line in lines]
    numbered = [(number, stripped) for number, line in enumerate(lines, 1) if (stripped := line.strip())]
    return [line for _, line in numbered], [number for number, _ in numbered]


def _read_off(text: str) -> Polygons:
    lines, line_numbers = _content_lines(text)
    if not lines:
        raise UnreadableMeshFile("empty file")
    first = lines[0].split()
    position = 1
    if _is_integer(first[0]):
        counts = first
    else:
        if not _OFF_HEADER.fullmatch(first[0]):
            raise UnreadableMeshFile(f"not an OFF file (first line '{lines[0][:40]}')")
        if any(token.upper() == "BINARY" for token in first[1:]):
            raise UnreadableMeshFile("binary OFF is not supported (save the mesh as ASCII OFF)")
        counts = first[1:]
        if not counts and len(lines) > 1:
            counts = lines[1].split()
            position = 2
    try:
        n_vertices, n_faces = int(counts[0]), int(counts[1])
    except (ValueError, IndexError):
        raise UnreadableMeshFile("missing or bad 'vertices faces edges' counts line after the OFF header") from None
    if n_vertices < 0 or n_faces < 0:
        raise UnreadableMeshFile(f"negative vertex or face count ({n_vertices} {n_faces})")
    vertex_end = position + n_vertices
    if vertex_end > len(lines):
        raise UnreadableMeshFile(f"file ends after {len(lines) - position} of {n_vertices} vertices")
    face_end = vertex_end + n_faces
    if face_end > len(lines):
        raise UnreadableMeshFile(f"file ends after {len(lines) - vertex_end} of {n_faces} faces")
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
    return Polygons(vertices=vertices, sizes=sizes, indices=indices)


_OBJ_STATEMENT = re.compile(r"^[ \t]*([vfl])[ \t]+([^\n]*)", re.MULTILINE)


def _read_obj(text: str) -> Polygons:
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
        return Polygons(vertices, np.empty(0, np.int64), np.empty(0, np.int64), 1, problems=problems)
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
                raise UnreadableMeshFile(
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
    return Polygons(vertices, sizes, indices, index_base=1, problems=problems)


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


def _read_ply(data: bytes) -> Polygons:
    marker = re.search(rb"end_header[ \t]*\r?\n", data)
    if not data.startswith(b"ply") or marker is None:
        raise UnreadableMeshFile("not a PLY file (missing 'ply' or 'end_header')")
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
            raise UnreadableMeshFile(f"bad PLY header line '{line[:60]}'") from None
    if file_format == "ascii":
        tables = _ply_ascii_tables(body, elements)
    elif file_format in ("binary_little_endian", "binary_big_endian"):
        tables = _ply_binary_tables(body, elements, "<" if file_format == "binary_little_endian" else ">")
    else:
        raise UnreadableMeshFile(f"unknown PLY format '{file_format}'")
    if "vertex" not in tables:
        raise UnreadableMeshFile("PLY file has no 'vertex' element")
    vertex_table = tables["vertex"]
    if not all(axis in vertex_table for axis in "xyz"):
        raise UnreadableMeshFile("PLY 'vertex' element has no x, y, z properties")
    vertices = np.stack([np.asarray(vertex_table[axis], dtype=np.float64) for axis in "xyz"], axis=1)
    face_table = tables.get("face", {})
    face_list = next((face_table[name] for name in _PLY_FACE_LISTS if name in face_table), None)
    if face_list is None:
        if face_table:
            raise UnreadableMeshFile("PLY 'face' element has no 'vertex_indices' list")
        return Polygons(vertices, np.empty(0, np.int64), np.empty(0, np.int64))
    sizes, indices = face_list
    return Polygons(vertices, sizes, indices)


def _ply_ascii_tables(body: bytes, elements: list[_PlyElement]) -> dict[str, dict]:
    """element name -> {property name: (count,) array for scalars, (sizes, flat values) for lists}."""
    lines = [line for line in body.decode("ascii", errors="replace").splitlines() if line.strip()]
    tables: dict[str, dict] = {}
    position = 0
    for element in elements:
        rows = lines[position : position + element.count]
        if len(rows) < element.count:
            raise UnreadableMeshFile(f"file ends after {len(rows)} of {element.count} '{element.name}' rows")
        position += element.count
        if element.name not in ("vertex", "face"):
            continue
        list_positions = [k for k, prop in enumerate(element.properties) if prop.count_type is not None]
        if not list_positions:
            table = _loadtxt(rows, np.float64) if rows else np.empty((0, len(element.properties)))
            if table is None or table.shape[1] < len(element.properties):
                raise UnreadableMeshFile(f"cannot read the PLY '{element.name}' rows as numbers")
            tables[element.name] = {prop.name: table[:, k] for k, prop in enumerate(element.properties)}
            continue
        first_list = list_positions[0]
        prop = element.properties[first_list]
        if element.name != "face" or prop.name not in _PLY_FACE_LISTS or any(
            p.count_type is not None for p in element.properties[:first_list]
        ):
            raise UnreadableMeshFile(f"unsupported list property '{prop.name}' in PLY '{element.name}' element")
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
            raise UnreadableMeshFile(f"file is truncated in the PLY '{element.name}' element") from None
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


def _read_stl(data: bytes) -> Polygons:
    if len(data) >= 84:
        n_triangles = int.from_bytes(data[80:84], "little")
        if 84 + _STL_RECORD.itemsize * n_triangles == len(data):
            records = np.frombuffer(data, _STL_RECORD, n_triangles, 84)
            return _merge_stl_corners(records["corners"].reshape(-1, 3).astype(np.float64))
    text = data.decode("ascii", errors="replace")
    if not text.lstrip().lower().startswith("solid"):
        raise UnreadableMeshFile("not an STL file (neither binary STL nor ASCII 'solid ...')")
    found = re.findall(r"\bvertex\s+(\S+)\s+(\S+)\s+(\S+)", text)
    n_facets = len(re.findall(r"\bfacet\b", text))
    try:
        corners = np.array(found, dtype=np.float64).reshape(-1, 3)
    except ValueError:
        raise UnreadableMeshFile("cannot read the ASCII STL vertex coordinates") from None
    if len(corners) != 3 * n_facets:
        raise UnreadableMeshFile(f"ASCII STL has {n_facets} facets but {len(corners)} vertices (need 3 per facet)")
    return _merge_stl_corners(corners)


def _merge_stl_corners(corners: np.ndarray) -> Polygons:
    """STL stores each triangle's corners (3m, 3) separately: merge identical positions, numbered by first use."""
    if len(corners) == 0:
        return Polygons(corners, np.empty(0, np.int64), np.empty(0, np.int64))
    corner_vertex, first_use = equal_rows(corners)
    by_first_use = np.argsort(first_use)
    rank = np.empty_like(by_first_use)
    rank[by_first_use] = np.arange(len(by_first_use))
    note = (
        f"merged {len(corners)} STL triangle corners into {len(first_use)} vertices at identical positions "
        "(STL stores no shared vertices; vertices are numbered by first use)"
    )
    return Polygons(
        vertices=corners[first_use[by_first_use]],
        sizes=np.full(len(corners) // 3, 3, dtype=np.int64),
        indices=rank[corner_vertex],
        notes=[note],
    )


def equal_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
