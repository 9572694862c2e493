"""Landmark pairs: reading and writing the viewer's landmark files, and checking pairs given in Python.

A landmark is a pair ``(i_S, j_T)``: vertex ``i_S`` of the source mesh S corresponds to vertex ``j_T`` of the
target mesh T, both in the user's own 0-based vertex numbering (the numbering of the mesh files). In memory a set of
landmarks is an ``(L, 2)`` int64 array, column 0 the source vertices, column 1 the target vertices.

File format (``.txt``, what the viewer's "Export landmarks" writes)::

    # corrview landmarks: source_vertex target_vertex (0-based user ids)
    12 3051
    877 40

Lines starting with ``#`` are comments (the header line is one; it may be missing), text after a ``#`` on a pair
line is a comment too, blank lines are skipped; the two ids may be separated by spaces, tabs or a comma. The
viewer's ``.csv`` export (a header row naming ``source_vertex`` and ``target_vertex`` among its columns) is read too.

Checks, each a one-line error '<file>: line N: ...' (:class:`LandmarkFileError`): a non-numeric id, a line without
exactly two ids, a negative id (a pick without a partner is written as -1), ids out of range for their mesh, with
the diagnoses "looks like target/source columns swapped" (every id fits the other mesh) and "looks 1-based" (ids
1..n, no 0), a source vertex paired with two different targets or a target vertex with two different sources, an
empty file. The same pair written twice is kept once. :func:`validate_landmarks` applies the same checks to pairs
given in Python (``match(..., landmarks=[(i_S, j_T), ...])``), raising :class:`LandmarkError` 'landmark k: ...'.
"""
from __future__ import annotations

import csv
import io
import os
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np

from matcher.io.text_files import read_text

__all__ = [
    "LANDMARK_HEADER",
    "LandmarkError",
    "LandmarkFileError",
    "read_landmarks",
    "write_landmarks",
    "validate_landmarks",
    "landmarks_to_internal",
]

LANDMARK_HEADER = "# corrview landmarks: source_vertex target_vertex (0-based user ids)"
_MAGIC = "corrview landmarks"


class LandmarkError(ValueError):
    """Landmark pairs that cannot be used; the message is one line."""


class LandmarkFileError(LandmarkError):
    """A landmark file that cannot be used; the message is one line: '<file>: <problem>' (the problem usually
    starts with 'line N: ')."""

    def __init__(self, path: os.PathLike | str, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


# ----------------------------------------------------------------------------- checks shared by files and Python


def _check_pairs(
    pairs: np.ndarray, n_source: int, n_target: int, locate: Callable[[int], str], fail: Callable[[str], Exception]
) -> np.ndarray:
    """The checked, deduplicated pairs (L', 2) int64 of ``pairs`` (L, 2) int64 (first occurrences, in order).
    ``locate(r)`` names row r ('line 7', 'landmark 3'); ``fail(problem)`` makes the exception raised."""
    n_source, n_target = int(n_source), int(n_target)
    if n_source < 1 or n_target < 1:
        raise ValueError(f"vertex counts must be positive, got {n_source} and {n_target}")
    if len(pairs) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    negative = np.flatnonzero((pairs < 0).any(axis=1))
    if negative.size:
        row = int(negative[0])
        side = "source" if pairs[row, 0] < 0 else "target"
        raise fail(f"{locate(row)}: negative {side} vertex id {pairs[row, 0 if side == 'source' else 1]} "
                   "(a pick without a partner?)")
    source, target = pairs[:, 0], pairs[:, 1]
    bad_source, bad_target = source >= n_source, target >= n_target
    if bad_source.any() or bad_target.any():
        row = int(np.flatnonzero(bad_source | bad_target)[0])
        side, count = ("source", n_source) if bad_source[row] else ("target", n_target)
        value = pairs[row, 0 if side == "source" else 1]
        problem = (f"{locate(row)}: {side} vertex {value} is out of range for the {side} mesh with {count} vertices "
                   f"(valid 0..{count - 1})")
        if source.max() < n_target and target.max() < n_source:
            problem += (f"; every id fits the other mesh: looks like target/source columns swapped (the first column "
                        f"is the source mesh, {n_source} vertices)")
        elif source.min() >= 1 and target.min() >= 1 and source.max() <= n_source and target.max() <= n_target:
            problem += "; ids 1..n and no 0: looks 1-based (landmark ids are 0-based: subtract 1)"
        raise fail(problem)
    kept: list[int] = []
    partner_of_source: dict[int, tuple[int, int]] = {}
    partner_of_target: dict[int, tuple[int, int]] = {}
    for row, (i, j) in enumerate(pairs.tolist()):
        if i in partner_of_source:
            other, first = partner_of_source[i]
            if other == j:
                continue  # the same pair again
            raise fail(f"{locate(row)}: source vertex {i} is paired with target {j} here but with target {other} "
                       f"at {locate(first)} (a vertex can have one partner)")
        if j in partner_of_target:
            other, first = partner_of_target[j]
            raise fail(f"{locate(row)}: target vertex {j} is paired with source {i} here but with source {other} "
                       f"at {locate(first)} (a vertex can have one partner)")
        partner_of_source[i] = (j, row)
        partner_of_target[j] = (i, row)
        kept.append(row)
    return np.ascontiguousarray(pairs[kept], dtype=np.int64)


def validate_landmarks(pairs, n_source: int, n_target: int) -> np.ndarray:
    """Landmark pairs given in Python, checked: ``pairs`` is a sequence of ``(i_S, j_T)`` pairs or an (L, 2) array
    of integer vertex ids (user numbering, 0-based) of a source mesh with ``n_source`` and a target mesh with
    ``n_target`` vertices. Returns them as (L', 2) int64, the same pair given twice kept once; an empty sequence
    gives (0, 2). Raises :class:`LandmarkError` ('landmark k: ...', k counted from 0) for the problems listed in the
    module docstring, and for pairs that are not integer pairs."""
    if isinstance(pairs, (str, bytes, os.PathLike)):
        raise LandmarkError("landmarks must be (source_vertex, target_vertex) pairs; read a landmark file with "
                            "read_landmarks")
    try:
        array = np.asarray(pairs if isinstance(pairs, np.ndarray) else list(pairs))
    except (TypeError, ValueError):
        raise LandmarkError("landmarks must be (source_vertex, target_vertex) pairs of equal length") from None
    if array.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if array.ndim != 2 or array.shape[1] != 2:
        raise LandmarkError(f"landmarks must be (source_vertex, target_vertex) pairs, got an array of shape "
                            f"{array.shape}")
    if array.dtype == bool or array.dtype.kind not in "iuf":
        raise LandmarkError(f"landmark vertex ids must be integers, not {array.dtype}")
    if array.dtype.kind == "f":
        whole = np.isfinite(array) & (array == np.round(array))
        if not whole.all():
            row = int(np.flatnonzero(~whole.all(axis=1))[0])
            raise LandmarkError(f"landmark {row}: vertex ids must be integers, got {array[row].tolist()}")
    return _check_pairs(array.astype(np.int64), n_source, n_target, lambda r: f"landmark {r}", LandmarkError)


# ----------------------------------------------------------------------------- files


def _read_text(path: Path) -> str:
    if not path.exists():
        raise LandmarkFileError(path, "no such file")
    if path.is_dir():
        raise LandmarkFileError(path, "is a folder, not a landmark file")
    return read_text(path, LandmarkFileError, contents="landmark pairs", encoding="utf-8-sig")


def _vertex_id(path: Path, text: str, line_number: int) -> int:
    try:
        return int(text)
    except ValueError:
        shown = text if len(text) <= 20 else text[:20] + "..."
        raise LandmarkFileError(path, f"line {line_number}: '{shown}' is not an integer vertex id") from None


def _parse_text(path: Path, text: str) -> tuple[list[tuple[int, int]], list[int]]:
    pairs: list[tuple[int, int]] = []
    lines: list[int] = []
    for line_number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        fields = line.replace(",", " ").split()
        if len(fields) != 2:
            raise LandmarkFileError(path, f"line {line_number}: expected two vertex ids 'source_vertex "
                                          f"target_vertex', found {len(fields)} values")
        pairs.append((_vertex_id(path, fields[0], line_number), _vertex_id(path, fields[1], line_number)))
        lines.append(line_number)
    return pairs, lines


def _parse_csv(path: Path, text: str) -> tuple[list[tuple[int, int]], list[int]]:
    rows = list(csv.reader(io.StringIO(text)))
    header_index = next((r for r, row in enumerate(rows) if any(cell.strip() for cell in row)), None)
    if header_index is None:
        raise LandmarkFileError(path, "empty file (no landmark pairs)")
    names = [cell.strip().lower() for cell in rows[header_index]]
    if "source_vertex" not in names or "target_vertex" not in names:
        raise LandmarkFileError(path, f"line {header_index + 1}: a landmark .csv needs a header row with the columns "
                                      "source_vertex and target_vertex")
    columns = names.index("source_vertex"), names.index("target_vertex")
    pairs: list[tuple[int, int]] = []
    lines: list[int] = []
    for index in range(header_index + 1, len(rows)):
        row, line_number = rows[index], index + 1
        if not any(cell.strip() for cell in row):
            continue
        if len(row) <= max(columns):
            raise LandmarkFileError(path, f"line {line_number}: expected {len(names)} columns, found {len(row)}")
        pairs.append(tuple(_vertex_id(path, row[c].strip(), line_number) for c in columns))
        lines.append(line_number)
    return pairs, lines


def read_landmarks(path: os.PathLike | str, n_source: int, n_target: int) -> np.ndarray:
    """The landmark pairs of a file (format: module docstring), checked against a source mesh with ``n_source`` and
    a target mesh with ``n_target`` vertices (the user's vertex counts, ``Mesh.n_input_vertices``).

    Returns (L, 2) int64, column 0 source vertex ids, column 1 target vertex ids, 0-based user numbering, in file
    order, the same pair written twice kept once. Raises :class:`LandmarkFileError` with a one-line message
    '<file>: line N: ...' for every problem listed in the module docstring."""
    path = Path(path)
    text = _read_text(path)
    parse = _parse_csv if path.suffix.lower() == ".csv" else _parse_text
    pairs, lines = parse(path, text)
    if not pairs:
        raise LandmarkFileError(path, "contains no landmark pairs (only comments)")
    return _check_pairs(np.asarray(pairs, dtype=np.int64), n_source, n_target, lambda r: f"line {lines[r]}",
                        lambda problem: LandmarkFileError(path, problem))


def write_landmarks(path: os.PathLike | str, pairs, n_source: int | None = None, n_target: int | None = None,
                    *, comment: str | None = None) -> Path:
    """Write landmark pairs (sequence of ``(i_S, j_T)`` or (L, 2) array, user numbering, 0-based) in the text format
    the viewer exports (``.txt``; header line, then ``source_vertex target_vertex`` per line). With ``n_source`` and
    ``n_target`` the pairs are checked first (:func:`validate_landmarks`); either way nothing is written when a
    check fails (the file is written to a temporary file and renamed). ``comment`` (one line) goes under the header.
    Returns the path."""
    path = Path(path)
    if n_source is not None and n_target is not None:
        array = validate_landmarks(pairs, n_source, n_target)
    else:
        array = validate_landmarks(pairs, np.iinfo(np.int64).max, np.iinfo(np.int64).max)
    if len(array) == 0:
        raise LandmarkError("no landmark pairs to write")
    if comment is not None and ("\n" in comment or "\r" in comment):
        raise LandmarkError("the comment of a landmark file must be one line")
    lines = [LANDMARK_HEADER] + ([f"# {comment}"] if comment else []) + [f"{i} {j}" for i, j in array.tolist()]
    fd, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as handle:
            handle.write("\n".join(lines) + "\n")
        os.chmod(temporary, 0o644)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def landmarks_to_internal(pairs: np.ndarray, source_mesh, target_mesh) -> np.ndarray:
    """Checked user-numbered landmark pairs (L, 2) (from :func:`read_landmarks` / :func:`validate_landmarks`) in the
    meshes' internal numbering (``Mesh.to_internal``, what the spectral operators use): (L', 2) int64. Vertices
    that mesh repair dropped stand for their nearest kept vertex; when two landmarks become the same pair they are
    kept once, and when they become conflicting pairs (one vertex, two partners) a :class:`LandmarkError` says
    which."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    internal = np.stack([source_mesh.to_internal[pairs[:, 0]], target_mesh.to_internal[pairs[:, 1]]], axis=1)

    def locate(row: int) -> str:
        return f"landmark {row} ({pairs[row, 0]}, {pairs[row, 1]}; internal {internal[row, 0]}, {internal[row, 1]})"

    def fail(problem: str) -> LandmarkError:
        return LandmarkError(problem + " after mesh repair merged or dropped vertices")

    return _check_pairs(internal, source_mesh.n_vertices, target_mesh.n_vertices, locate, fail)
