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


SCREENSHOT_SCALES = (1, 2, 3, 4)
"""The screenshot sizes offered: multiples of the views' size on screen."""
CAPTION_FONT_PIXELS = 15   # at scale 1
MODE_LEGENDS = {
    "color": "each source vertex has the colour of the target vertex it is matched to (target colours: position "
             "on the target)",
    "texture": "the target's checkerboard carried to the source through the map",
}
"""The legend of the modes whose views carry no colour bar (the others' bars are in the image)."""


def caption(lines: list[str], width: int, scale: int = 1) -> np.ndarray:
    """A white strip (h, width, 3) uint8 with `lines` of dark text (wrapped at word boundaries to fit), sized for an
    image drawn at `scale`."""
    from PIL import Image, ImageDraw, ImageFont

    font = ImageFont.load_default(size=CAPTION_FONT_PIXELS * scale)
    line_height = round(1.4 * CAPTION_FONT_PIXELS * scale)
    margin = 8 * scale
    measure = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    lines = [part for line in lines for part in _wrapped(line, lambda text: measure.textlength(text, font=font),
                                                         width - 2 * margin)]
    image = Image.new("RGB", (width, 2 * margin + line_height * len(lines)), "white")
    draw = ImageDraw.Draw(image)
    for row, line in enumerate(lines):
        draw.text((margin, margin + row * line_height), line, fill=(40, 40, 40), font=font)
    return np.asarray(image)


def _wrapped(line: str, length, room: float) -> list[str]:
    """`line` cut at spaces into pieces whose `length(piece)` fits `room` (a single long word stays whole)."""
    pieces, current = [], ""
    for word in line.split(" "):
        trial = f"{current} {word}" if current else word
        if current and length(trial) > room:
            pieces.append(current)
            current = word
        else:
            current = trial
    return pieces + [current]


def with_caption(image: np.ndarray, lines: list[str], scale: int = 1) -> np.ndarray:
    """`image` (h, w, 3) uint8 with `caption(lines)` below it (unchanged when there are no lines)."""
    if not lines:
        return image
    return np.concatenate([image[..., :3], caption(lines, image.shape[1], scale)], axis=0)


def legend_lines(mode_value: str, mode_label: str, summary: str, pair: str) -> list[str]:
    """The caption of a screenshot: the pair, the mode with its legend where the views have no colour bar, and the
    summary (mean error, flipped area...)."""
    legend = MODE_LEGENDS.get(mode_value)
    lines = [pair, f"{mode_label}: {legend}" if legend else mode_label]
    return lines + ([summary] if summary else [])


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
