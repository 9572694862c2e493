"""Writing what the viewer shows: side-by-side screenshots, colored PLY meshes, textured OBJ pairs (no Qt).

Meshes are written in the user's coordinates and vertex numbering (``input_vertices``) with the oriented
user-numbered triangles the views draw (`app.state.user_faces`).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from app import coloring
from app.modes import CHECKER_SQUARES, PairStyle
from app.state import PairState, Side

SCREENSHOT_GAP = 4


def side_by_side(images: list[np.ndarray], gap: int = SCREENSHOT_GAP) -> np.ndarray:
    """Images (h_i,w_i,3|4) uint8 next to each other, top-aligned on a white canvas, `gap` pixels apart."""
    images = [np.asarray(image)[..., :3] for image in images]
    height = max(image.shape[0] for image in images)
    width = sum(image.shape[1] for image in images) + gap * (len(images) - 1)
    canvas = np.full((height, width, 3), 255, dtype=np.uint8)
    x = 0
    for image in images:
        canvas[: image.shape[0], x: x + image.shape[1]] = image
        x += image.shape[1] + gap
    return canvas


def write_png(path: os.PathLike | str, image: np.ndarray) -> Path:
    """Save an (h,w,3) uint8 image as PNG."""
    from PIL import Image

    path = Path(path)
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(path, format="PNG")
    return path


def pair_paths(path: os.PathLike | str, suffix: str) -> tuple[Path, Path]:
    """``<stem>_source<suffix>`` and ``<stem>_target<suffix>`` next to `path`."""
    path = Path(path)
    stem = path.stem.removesuffix("_source").removesuffix("_target")
    return path.with_name(f"{stem}_source{suffix}"), path.with_name(f"{stem}_target{suffix}")


def export_colored_ply(state: PairState, style: PairStyle, path: os.PathLike | str) -> tuple[Path, Path]:
    """Write both meshes painted as in `style` to ``<stem>_source.ply`` and ``<stem>_target.ply`` (binary PLY,
    vertex colors; per-face styles such as flips as face colors)."""
    import trimesh

    written = []
    for side, surface_style, out in zip((Side.SOURCE, Side.TARGET), (style.source, style.target),
                                        pair_paths(path, ".ply")):
        mesh, faces = state.mesh(side), state.faces(side)
        kind, rgb = surface_style.colors(len(mesh.input_vertices), faces)
        colors = {"vertex_colors" if kind == "vertex" else "face_colors": rgb}
        trimesh.Trimesh(mesh.input_vertices, faces, process=False, **colors).export(out, file_type="ply")
        written.append(out)
    return written[0], written[1]


def export_textured_obj_pair(state: PairState, path: os.PathLike | str) -> tuple[Path, ...]:
    """Texture transfer as files: ``<stem>_source.obj``, ``<stem>_target.obj`` (with vt = planar UV of the
    target, pulled back to the source through the map), ``<stem>.mtl`` and ``<stem>_checker.png``."""
    if not state.has_map:
        raise ValueError("no correspondence: the source texture coordinates come from the map")
    source_obj, target_obj = pair_paths(path, ".obj")
    stem = source_obj.stem.removesuffix("_source")
    material, texture = source_obj.with_name(f"{stem}.mtl"), source_obj.with_name(f"{stem}_checker.png")
    write_png(texture, coloring.checkerboard_image(squares=CHECKER_SQUARES))
    material.write_text(f"newmtl checker\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nmap_Kd {texture.name}\n", encoding="utf-8")
    target_uv = coloring.planar_uv(state.target_points)
    for side, uv, out in ((Side.SOURCE, target_uv[state.source_to_target], source_obj),
                          (Side.TARGET, target_uv, target_obj)):
        _write_obj(out, state.mesh(side).input_vertices, state.faces(side), uv, material.name)
    return source_obj, target_obj, material, texture


def _write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, material: str) -> None:
    """OBJ with one texture coordinate per vertex (same index for v and vt), 1-based faces."""
    lines = [f"mtllib {material}", "usemtl checker"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
    lines += [f"vt {u:.6f} {v:.6f}" for u, v in uv]
    lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in faces + 1]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
