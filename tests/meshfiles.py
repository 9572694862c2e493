"""Mesh files for tests: the one OFF writer the test modules share."""
from __future__ import annotations

from pathlib import Path


def write_off(path: Path, vertices, faces, header: str = "OFF") -> Path:
    """Write ``vertices`` (n, 3) and polygon ``faces`` (rows of vertex ids) as an OFF file, coordinates at full
    double precision (``%.17g``) so that the file reads back exactly; returns ``path``."""
    lines = [header, f"{len(vertices)} {len(faces)} 0"]
    lines += [" ".join(f"{x:.17g}" for x in vertex) for vertex in vertices]
    lines += [" ".join(str(int(k)) for k in [len(face), *face]) for face in faces]
    path.write_text("\n".join(lines) + "\n")
    return path
