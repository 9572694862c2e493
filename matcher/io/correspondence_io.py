"""Reading and writing point-to-point correspondences, with checks that explain bad files.

A point map ``p2p_ST`` (shape ``(n_S,)``, int64, 0-based in memory) gives for every vertex of the
source mesh S the matched vertex of the target mesh T, in the user's own vertex numbering.

File formats (chosen from the file extension unless ``fmt`` is given):

``.txt`` (default)
    Header lines starting with ``#`` (``# corrview-correspondence 1``, ``# direction: ...``,
    ``# index_base: 0``, ``# source_vertices: N``, ``# target_vertices: M``, ``# source: <file>``,
    ``# target: <file>``, ``# program: corrview <version>``, and ``# landmarks: L`` when the map was computed
    with L landmark pairs), then one line per row of the map
    holding the 0-based index of the matched vertex.  A header-less text file is read as 0-based.
``.npy``
    int64 array ``(n_S,)``, 0-based, source -> target.
``.mat``
    MATLAB file: ``p2p`` 1-based ``(n_rows, 1)``, ``C`` and ``Q`` when known, ``index_base`` = 1,
    ``direction``, vertex counts and mesh names.
``.map``
    BCICP convention: one 1-based target index per source vertex line, no header.

Dataset ground truth ``.vts`` files (one 1-based vertex index per template point) are read with
:func:`read_vts`.
"""

from __future__ import annotations

import importlib.metadata
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from matcher.io.text_files import read_text

__all__ = [
    "FORMATS",
    "DIRECTIONS",
    "CorrespondenceFileError",
    "LoadedCorrespondence",
    "format_from_path",
    "write_correspondence",
    "read_correspondence",
    "read_vts",
]

FORMATS = ("txt", "npy", "mat", "map")
DIRECTIONS = ("source_to_target", "target_to_source")

_MAGIC = "corrview-correspondence"
_FILE_VERSION = 1
_HEADER_KEYS = (
    "direction",
    "index_base",
    "source_vertices",
    "target_vertices",
    "source",
    "target",
    "program",
    "landmarks",
)


class CorrespondenceFileError(ValueError):
    """A correspondence file that cannot be used; the message is one line: '<file>: <problem>'."""

    def __init__(self, path: os.PathLike | str, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


@dataclass(frozen=True)
class LoadedCorrespondence:
    """A point map read from a file.

    ``point_map`` has one entry per row in ``direction``: shape ``(n_S,)`` with values in
    ``[0, n_T)`` for ``source_to_target``, shape ``(n_T,)`` with values in ``[0, n_S)`` for
    ``target_to_source``.  Always int64 and 0-based, whatever the file's convention.
    ``header`` holds the file's metadata as strings (empty for ``.npy``/``.map``).
    ``C`` (k_T, k_S) and ``Q`` (kc_T, kc_S) complex are present only when the file stores them.
    """

    path: Path
    fmt: str
    point_map: np.ndarray
    direction: str = "source_to_target"
    header: dict[str, str] = field(default_factory=dict)
    C: np.ndarray | None = None
    Q: np.ndarray | None = None

    @property
    def source_to_target(self) -> np.ndarray:
        """``p2p_ST`` (n_S,) int64, 0-based; raises if the file stores a target->source map."""
        if self.direction != "source_to_target":
            raise CorrespondenceFileError(self.path, "holds a target->source map, not source->target")
        return self.point_map

    @property
    def target_to_source(self) -> np.ndarray:
        """``p2p_TS`` (n_T,) int64, 0-based; raises if the file stores a source->target map."""
        if self.direction != "target_to_source":
            raise CorrespondenceFileError(self.path, "holds a source->target map, not target->source")
        return self.point_map


# ----------------------------------------------------------------------------- helpers


def format_from_path(path: os.PathLike | str) -> str:
    """The format name ('txt', 'npy', 'mat' or 'map') for a file name; ValueError if unknown."""
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in FORMATS:
        shown = f"'.{suffix}'" if suffix else "no extension"
        raise ValueError(
            f"{path}: cannot tell the correspondence format from {shown} "
            f"(expected one of {', '.join('.' + f for f in FORMATS)})"
        )
    return suffix


def _resolve_format(path: Path, fmt: str | None) -> str:
    if fmt is None:
        return format_from_path(path)
    fmt = fmt.lower().lstrip(".")
    if fmt not in FORMATS:
        raise ValueError(f"unknown correspondence format '{fmt}' (expected one of {', '.join(FORMATS)})")
    return fmt


def _program_version() -> str:
    import matcher

    version = getattr(matcher, "__version__", None)
    if version:
        return str(version)
    try:
        return importlib.metadata.version("corrview")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def _vertex_count(mesh) -> int | None:
    """Vertex count in user numbering of a Mesh-like object; None for a bare name/path."""
    vertices = getattr(mesh, "input_vertices", None)
    if vertices is None:
        vertices = getattr(mesh, "vertices", None)
    return None if vertices is None else int(len(vertices))


def _mesh_label(mesh) -> str | None:
    """File name of a Mesh (or of a path / name string) for the header."""
    if mesh is None:
        return None
    if isinstance(mesh, (str, os.PathLike)):
        label = Path(mesh).name
    else:
        mesh_path = getattr(mesh, "path", None)
        label = Path(mesh_path).name if mesh_path else getattr(mesh, "name", None)
    if not label:
        return None
    return " ".join(str(label).split())


def _atomic_write(path: Path, write: Callable) -> None:
    """Write through ``write(binary_file)`` into a temp file beside ``path``, then rename it."""
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp_name, 0o644)
        os.replace(tmp_name, path)
    except BaseException:
        try:
            os.unlink(tmp_name)
        except FileNotFoundError:
            pass
        raise


def _side_names(direction: str) -> tuple[str, str]:
    """(row mesh, value mesh) for a direction: whose vertices index the lines, whose the values."""
    return ("source", "target") if direction == "source_to_target" else ("target", "source")


# ----------------------------------------------------------------------------- writing


def write_correspondence(
    path: os.PathLike | str,
    corr_or_map,
    *,
    fmt: str | None = None,
    source=None,
    target=None,
    C: np.ndarray | None = None,
    Q: np.ndarray | None = None,
    direction: str = "source_to_target",
    landmarks: int | None = None,
) -> Path:
    """Write a point map to ``path`` atomically (temp file + rename) and return the path.

    ``corr_or_map`` is a ``Correspondence`` (its ``source_to_target`` or ``target_to_source`` map
    according to ``direction``, its meshes, ``C`` and ``Q`` are used) or a raw int array: ``(n_S,)``
    of target indices for ``source_to_target``, ``(n_T,)`` of source indices for
    ``target_to_source``, 0-based.  ``source``/``target`` (a Mesh, or a file name used only as a
    label) and ``C``/``Q`` override what the Correspondence holds.  ``fmt`` defaults to the
    extension.  An existing file is replaced: callers decide whether that is allowed.
    ``.npy`` and ``.map`` carry no header, so they only store source->target maps.  ``landmarks``: the
    number of landmark pairs the map was computed with, written as the header entry ``landmarks`` (``.txt``,
    ``.mat``) when it is given and not 0.
    """
    path = Path(path)
    if landmarks is not None and (isinstance(landmarks, bool) or not isinstance(landmarks, (int, np.integer))
                                  or landmarks < 0):
        raise ValueError(f"landmarks must be a count of landmark pairs (an integer >= 0), not {landmarks!r}")
    fmt = _resolve_format(path, fmt)
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {', '.join(DIRECTIONS)}, not '{direction}'")
    if fmt in ("npy", "map") and direction != "source_to_target":
        raise ValueError(
            f"{path}: .{fmt} files carry no header and always hold a source->target map; "
            "write a target->source map as .txt or .mat"
        )

    if hasattr(corr_or_map, "source_to_target"):
        point_map = getattr(corr_or_map, direction)
        source = source if source is not None else corr_or_map.source
        target = target if target is not None else corr_or_map.target
        C = C if C is not None else getattr(corr_or_map, "C", None)
        Q = Q if Q is not None else getattr(corr_or_map, "Q", None)
    else:
        point_map = corr_or_map

    point_map = np.asarray(point_map)
    if point_map.ndim != 1 or point_map.size == 0:
        raise ValueError(f"a point map must be a non-empty 1-D array, got shape {point_map.shape}")
    if point_map.dtype.kind not in "iu":
        raise ValueError(f"a point map must hold integers, got dtype {point_map.dtype}")
    point_map = point_map.astype(np.int64)
    if point_map.min() < 0:
        raise ValueError("a point map cannot hold negative vertex indices")

    counts = {"source": _vertex_count(source), "target": _vertex_count(target)}
    rows_side, values_side = _side_names(direction)
    if counts[rows_side] is None:
        counts[rows_side] = len(point_map)
    elif counts[rows_side] != len(point_map):
        raise ValueError(
            f"the {direction} map has {len(point_map)} entries but the {rows_side} mesh has "
            f"{counts[rows_side]} vertices"
        )
    if counts[values_side] is not None and point_map.max() >= counts[values_side]:
        raise ValueError(
            f"the {direction} map holds vertex {point_map.max()} but the {values_side} mesh has "
            f"{counts[values_side]} vertices"
        )

    header = {
        "direction": direction,
        "source_vertices": counts["source"],
        "target_vertices": counts["target"],
        "source": _mesh_label(source),
        "target": _mesh_label(target),
        "program": f"corrview {_program_version()}",
        "landmarks": int(landmarks) if landmarks else None,
    }
    header = {key: value for key, value in header.items() if value is not None}

    if fmt == "txt":
        _atomic_write(path, lambda f: f.write(_format_text(point_map, header).encode("utf-8")))
    elif fmt == "npy":
        _atomic_write(path, lambda f: np.save(f, point_map, allow_pickle=False))
    elif fmt == "map":
        _atomic_write(path, lambda f: f.write(_format_index_lines(point_map + 1).encode("ascii")))
    else:
        _atomic_write(path, lambda f: _save_mat(f, point_map, header, C, Q))
    return path


def _format_index_lines(values: np.ndarray) -> str:
    return "\n".join(map(str, values.tolist())) + "\n"


def _format_text(point_map: np.ndarray, header: dict) -> str:
    lines = [f"# {_MAGIC} {_FILE_VERSION}", f"# direction: {header['direction']}", "# index_base: 0"]
    for key in ("source_vertices", "target_vertices", "source", "target", "program", "landmarks"):
        if key in header:
            lines.append(f"# {key}: {header[key]}")
    return "\n".join(lines) + "\n" + _format_index_lines(point_map)


def _save_mat(handle, point_map: np.ndarray, header: dict, C, Q) -> None:
    import scipy.io

    contents = {
        "p2p": (point_map + 1).astype(np.float64).reshape(-1, 1),
        "index_base": 1,
        "direction": header["direction"],
        "program": header["program"],
    }
    for key in ("source_vertices", "target_vertices", "source", "target", "landmarks"):
        if key in header:
            contents[key] = header[key]
    if C is not None:
        contents["C"] = np.asarray(C)
    if Q is not None:
        contents["Q"] = np.asarray(Q)
    scipy.io.savemat(handle, contents)


# ----------------------------------------------------------------------------- reading


def read_correspondence(
    path: os.PathLike | str,
    *,
    source_vertices: int | None = None,
    target_vertices: int | None = None,
    fmt: str | None = None,
) -> LoadedCorrespondence:
    """Read and check a correspondence file.

    ``source_vertices``/``target_vertices`` are the vertex counts (user numbering) of the meshes
    the map is meant for; when given (or stated by the file's header) the line count and index
    range are checked against them, and a map that fits the other direction, or 1-based indices
    in a 0-based file, are reported as such.  Raises CorrespondenceFileError with a one-line
    message naming the file and the problem.
    """
    path = Path(path)
    try:
        fmt = _resolve_format(path, fmt)
    except ValueError as error:
        raise CorrespondenceFileError(path, str(error).removeprefix(f"{path}: ")) from None
    if not path.exists():
        raise CorrespondenceFileError(path, "no such file")
    if path.is_dir():
        raise CorrespondenceFileError(path, "is a folder, not a correspondence file")

    C = Q = None
    if fmt in ("txt", "map"):
        values, locate, header = _parse_text(path, allow_header=True)
        default_base = 0 if fmt == "txt" else 1
    elif fmt == "npy":
        values, locate, header = _load_npy(path), _entry_locator, {}
        default_base = 0
    else:
        values, header, C, Q = _load_mat(path)
        locate = _entry_locator
        default_base = 1

    index_base = _header_int(path, header, "index_base", default_base)
    if index_base not in (0, 1):
        raise CorrespondenceFileError(path, f"index_base must be 0 or 1, not {index_base}")
    direction = header.get("direction", "source_to_target")
    if direction not in DIRECTIONS:
        raise CorrespondenceFileError(
            path, f"unknown direction '{direction}' (expected {' or '.join(DIRECTIONS)})"
        )

    counts = _reconcile_counts(path, header, len(values), direction, source_vertices, target_vertices)
    rows_side, values_side = _side_names(direction)
    point_map = _check_indices(
        path,
        values,
        locate=locate,
        index_base=index_base,
        n_rows=counts[rows_side],
        n_values=counts[values_side],
        rows_side=rows_side,
        values_side=values_side,
        fmt=fmt,
        has_header=bool(header),
    )
    return LoadedCorrespondence(
        path=path, fmt=fmt, point_map=point_map, direction=direction, header=header, C=C, Q=Q
    )


def read_vts(path: os.PathLike | str, *, n_vertices: int | None = None) -> np.ndarray:
    """Read a dataset ``.vts`` ground-truth file (one 1-based vertex index per template point).

    Returns the 0-based vertex indices, shape ``(n_template,)`` int64; when ``n_vertices`` is
    given every index is checked to lie on a mesh with that many vertices.
    """
    path = Path(path)
    if not path.exists():
        raise CorrespondenceFileError(path, "no such file")
    values, locate, _ = _parse_text(path, allow_header=False)
    return _check_indices(
        path,
        values,
        locate=locate,
        index_base=1,
        n_rows=None,
        n_values=n_vertices,
        rows_side="template",
        values_side="mesh",
        fmt="vts",
        has_header=False,
    )


def _entry_locator(i: int) -> str:
    return f"entry {i}"


def _read_text_content(path: Path) -> str:
    return read_text(path, CorrespondenceFileError, contents="vertex indices")


def _parse_text(path: Path, *, allow_header: bool):
    """Integer lines of a text map: (values (n,) int64, locator of entry i, header dict)."""
    text = _read_text_content(path)
    header: dict[str, str] = {}
    values: list[int] = []
    line_numbers: list[int] = []
    for line_number, raw_line in enumerate(text.splitlines(), start=1):
        line = raw_line.strip()
        if not line:
            continue
        if line.startswith("#"):
            if not allow_header:
                raise CorrespondenceFileError(path, f"line {line_number}: unexpected '#' line")
            _parse_header_line(path, line, line_number, header)
            continue
        fields = line.split()
        if len(fields) != 1:
            raise CorrespondenceFileError(
                path, f"line {line_number}: expected one vertex index, found {len(fields)} values"
            )
        try:
            values.append(int(fields[0]))
        except ValueError:
            shown = fields[0] if len(fields[0]) <= 20 else fields[0][:20] + "..."
            raise CorrespondenceFileError(
                path, f"line {line_number}: '{shown}' is not an integer vertex index"
            ) from None
        line_numbers.append(line_number)
    if not values:
        raise CorrespondenceFileError(path, "contains no vertex indices")
    return np.asarray(values, dtype=np.int64), (lambda i: f"line {line_numbers[i]}"), header


def _parse_header_line(path: Path, line: str, line_number: int, header: dict[str, str]) -> None:
    body = line[1:].strip()
    if body.startswith(_MAGIC):
        version = body[len(_MAGIC):].strip()
        if version != str(_FILE_VERSION):
            raise CorrespondenceFileError(
                path, f"line {line_number}: unsupported {_MAGIC} version '{version}' (this program reads {_FILE_VERSION})"
            )
        header["format_version"] = version
        return
    key, sep, value = body.partition(":")
    key = key.strip()
    if sep and key in _HEADER_KEYS:
        header[key] = value.strip()
    # any other '#' line is a free comment


def _header_int(path: Path, header: dict[str, str], key: str, default: int | None) -> int | None:
    if key not in header:
        return default
    try:
        return int(header[key])
    except ValueError:
        raise CorrespondenceFileError(path, f"header '{key}: {header[key]}' is not an integer") from None


def _load_npy(path: Path) -> np.ndarray:
    try:
        loaded = np.load(path, allow_pickle=False)
    except ValueError:
        raise CorrespondenceFileError(path, "not a NumPy .npy array file (or holds Python objects)") from None
    except (OSError, EOFError) as error:
        raise CorrespondenceFileError(path, f"cannot read as a .npy file ({error})") from None
    if not isinstance(loaded, np.ndarray):
        loaded.close()
        raise CorrespondenceFileError(path, "is an .npz archive, expected a single .npy array")
    return _as_index_array(path, loaded, "the array")


def _as_index_array(path: Path, array: np.ndarray, what: str) -> np.ndarray:
    """A 1-D int64 view of an array of vertex indices, with errors for anything that is not one."""
    array = np.asarray(array)
    if array.ndim == 2 and 1 in array.shape:
        array = array.reshape(-1)
    if array.ndim != 1:
        raise CorrespondenceFileError(path, f"{what} has shape {array.shape}, expected a 1-D list of vertex indices")
    if array.size == 0:
        raise CorrespondenceFileError(path, f"{what} is empty")
    kind = array.dtype.kind
    if kind in "iu":
        return array.astype(np.int64)
    if kind != "f":
        raise CorrespondenceFileError(path, f"{what} holds {array.dtype} values, expected integer vertex indices")
    bad = np.flatnonzero(np.isnan(array))
    if bad.size:
        raise CorrespondenceFileError(path, f"{what} contains NaN (entry {bad[0]})")
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise CorrespondenceFileError(path, f"{what} contains infinite values (entry {bad[0]})")
    bad = np.flatnonzero(array != np.round(array))
    if bad.size:
        raise CorrespondenceFileError(
            path, f"{what} holds non-integer values (entry {bad[0]} is {array[bad[0]]:g})"
        )
    return array.astype(np.int64)


def _mat_string(value) -> str:
    squeezed = np.squeeze(np.asarray(value))
    return str(squeezed.item()) if squeezed.size == 1 else ""


def _load_mat(path: Path):
    import scipy.io

    try:
        contents = scipy.io.loadmat(path)
    except NotImplementedError:
        raise CorrespondenceFileError(
            path, "MATLAB v7.3 (HDF5) files are not supported; save with -v7"
        ) from None
    except Exception as error:  # scipy raises ValueError, MatReadError, TypeError... on garbage
        raise CorrespondenceFileError(path, f"not a readable MATLAB .mat file ({error})") from None
    if "p2p" not in contents:
        names = sorted(key for key in contents if not key.startswith("__"))
        found = ", ".join(names) if names else "none"
        raise CorrespondenceFileError(path, f"no 'p2p' variable (variables found: {found})")
    values = _as_index_array(path, contents["p2p"], "p2p")
    header: dict[str, str] = {}
    for key in _HEADER_KEYS:
        if key in contents:
            text = _mat_string(contents[key])
            if text:
                header[key] = text
    C = np.asarray(contents["C"]) if "C" in contents else None
    Q = np.asarray(contents["Q"]) if "Q" in contents else None
    return values, header, C, Q


def _reconcile_counts(path, header, n_entries, direction, source_vertices, target_vertices):
    """Vertex counts to check against: the caller's, checked against the header's."""
    stated = {
        "source": _header_int(path, header, "source_vertices", None),
        "target": _header_int(path, header, "target_vertices", None),
    }
    given = {"source": source_vertices, "target": target_vertices}
    if (
        given["source"] is not None
        and given["target"] is not None
        and given["source"] != given["target"]
        and (stated["source"], stated["target"]) == (given["target"], given["source"])
    ):
        raise CorrespondenceFileError(
            path,
            f"written for a source with {stated['source']} and a target with {stated['target']} "
            "vertices: source and target swapped?",
        )
    for side in ("source", "target"):
        if given[side] is not None and stated[side] is not None and given[side] != stated[side]:
            raise CorrespondenceFileError(
                path,
                f"written for a {side} mesh with {stated[side]} vertices, "
                f"but the {side} mesh has {given[side]}",
            )
    rows_side, _ = _side_names(direction)
    if stated[rows_side] is not None and stated[rows_side] != n_entries:
        raise CorrespondenceFileError(
            path,
            f"has {n_entries} vertex indices but its header says {rows_side}_vertices: "
            f"{stated[rows_side]} (truncated file?)",
        )
    return {side: given[side] if given[side] is not None else stated[side] for side in given}


def _check_indices(
    path: Path,
    values: np.ndarray,
    *,
    locate: Callable[[int], str],
    index_base: int,
    n_rows: int | None,
    n_values: int | None,
    rows_side: str,
    values_side: str,
    fmt: str,
    has_header: bool,
) -> np.ndarray:
    """Check file indices ``values`` (in the file's base) and return them 0-based (int64)."""
    if index_base == 1:
        zeros = np.flatnonzero(values == 0)
        if zeros.size:
            raise CorrespondenceFileError(
                path, f"contains 0 ({locate(zeros[0])}) but is 1-based: 0-based file?"
            )
    negative = np.flatnonzero(values < 0)
    if negative.size:
        raise CorrespondenceFileError(
            path, f"negative vertex index {values[negative[0]]} ({locate(negative[0])})"
        )
    zero_based = values - index_base

    if n_rows is not None and len(zero_based) != n_rows:
        if n_values is not None and len(zero_based) == n_values and zero_based.max() < n_rows:
            raise CorrespondenceFileError(
                path,
                f"has {len(zero_based)} entries (the {values_side} vertex count) with values that fit "
                f"the {rows_side} mesh: looks like a {values_side}->{rows_side} map (direction swapped?)",
            )
        raise CorrespondenceFileError(
            path, f"has {len(zero_based)} vertex indices but the {rows_side} mesh has {n_rows} vertices"
        )

    if n_values is not None:
        top = int(zero_based.argmax())
        if zero_based[top] >= n_values:
            first, last = index_base, n_values - 1 + index_base
            problem = (
                f"vertex index {values[top]} ({locate(top)}) is out of range for a {values_side} mesh "
                f"with {n_values} vertices (valid {first}..{last})"
            )
            if index_base == 0 and values.min() >= 1 and values.max() == n_values:
                if fmt == "npy":
                    hint = ".npy maps are 0-based"
                elif has_header:
                    hint = "the file states index_base 0"
                else:
                    hint = "a header-less .txt is read as 0-based; add '# index_base: 1' or use a .map file"
                problem = f"looks 1-based (values 1..{n_values}, no 0; {hint})"
            raise CorrespondenceFileError(path, problem)
    return zero_based
