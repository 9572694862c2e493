"""Off-screen figure of a matched pair (no Qt): the ``render`` command and scripted screenshots.

Uses ``pv.Plotter(off_screen=True, shape=(1, 2))``; without an X display VTK's EGL window is selected, so
no display server is needed.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

from app.modes import pair_style, summary_text
from app.state import PairState, Side, ViewMode

DEFAULT_SIZE = (1600, 800)


def _select_headless_window() -> None:
    """Pick VTK's EGL render window up front when there is no display (avoids a failed X connection)."""
    if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def render_pair(state: PairState, path: os.PathLike | str, mode: ViewMode | str | None = None,
                size: tuple[int, int] = DEFAULT_SIZE) -> Path:
    """Draw source (left) and target (right) painted for `mode` with linked cameras; write a PNG of `size`
    (width, height) pixels to `path` and return it. The metrics (mean error, flipped area...) are written
    in the left view."""
    _select_headless_window()
    import pyvista as pv

    from app import surface

    if not state.has_pair:
        raise ValueError("render needs a source and a target mesh")
    style = pair_style(state, None if mode is None else ViewMode(mode))
    plotter = pv.Plotter(off_screen=True, shape=(1, 2), window_size=list(size), border=False)
    try:
        surface.prepare_plotter(plotter, anti_aliasing="ssaa")
        for column, side, side_style in ((0, Side.SOURCE, style.source), (1, Side.TARGET, style.target)):
            plotter.subplot(0, column)
            mesh = state.mesh(side)
            surface.draw_surface(plotter, surface.mesh_polydata(mesh), side_style)
            plotter.add_text(f"{side.value.capitalize()}: {mesh.name}", position="upper_left", font_size=10,
                             color="#303030")
        plotter.subplot(0, 0)
        if style.metrics:
            plotter.add_text(summary_text(style.metrics, separator="\n"), position=(10, 10), font_size=10,
                             color="#303030")
        plotter.link_views()
        surface.three_quarter_view(plotter)
        path = Path(path)
        plotter.screenshot(str(path))
    finally:
        plotter.close()
    return path
