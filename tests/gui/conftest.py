"""Fixtures of the viewer tests: a Qt window under Xvfb (xcb platform), isolated settings, small mesh pairs.

The window tests need an X display: pytest-xvfb starts Xvfb when it is installed, or run the suite with
``xvfb-run -a -s "-screen 0 1280x1024x24" .venv/bin/pytest tests/gui``. Without one they are skipped (the
tests of app/coloring.py and app/state.py still run). A QtInteractor renders black under
QT_QPA_PLATFORM=offscreen, so the xcb platform is forced.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import trimesh

from tests.meshfiles import write_off

TORUS_SECTIONS = (48, 32)   # 1536 vertices


def display_available() -> bool:
    return bool(os.environ.get("DISPLAY"))


if display_available():
    os.environ["QT_QPA_PLATFORM"] = "xcb"


def pytest_runtest_setup(item):
    """Skip window tests before pytest-qt creates a QApplication, which aborts the process without a display."""
    if "qtbot" in getattr(item, "fixturenames", ()) and not display_available():
        pytest.skip("no X display: install Xvfb (pytest-xvfb starts it) or run under xvfb-run")


def torus_arrays() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (1536,3), faces, bent vertices): a torus and a stretched, bent copy with the same numbering."""
    torus = trimesh.creation.torus(1.0, 0.35, major_sections=TORUS_SECTIONS[0], minor_sections=TORUS_SECTIONS[1])
    bent = torus.vertices.copy()
    bent[:, 2] += 0.3 * np.sin(2.0 * bent[:, 0])
    bent[:, 0] *= 1.3
    return torus.vertices, torus.faces, bent


@pytest.fixture(scope="session")
def torus_files(tmp_path_factory) -> dict[str, Path]:
    """OFF files of the torus pair plus identity ground truth .vts files (1-based)."""
    folder = tmp_path_factory.mktemp("torus_pair")
    vertices, faces, bent = torus_arrays()
    ids = "\n".join(str(i + 1) for i in range(len(vertices))) + "\n"
    (folder / "torus.vts").write_text(ids)
    (folder / "bent_torus.vts").write_text(ids)
    return {"source": write_off(folder / "torus.off", vertices, faces),
            "target": write_off(folder / "bent_torus.off", bent, faces),
            "source_vts": folder / "torus.vts", "target_vts": folder / "bent_torus.vts"}


@pytest.fixture(scope="session")
def torus_correspondence(torus_files):
    """matcher.match of the torus pair (WKS descriptors, no refinement, with the C-only map), computed once."""
    from matcher.pipeline import match

    return match(torus_files["source"], torus_files["target"], features="descriptors", refine=False,
                 compare_c_only=True)


@pytest.fixture
def state(mesh):
    """A PairState with the test module's ``mesh`` fixture as both source and target."""
    from app.state import PairState, Side

    state = PairState()
    state.set_mesh(Side.SOURCE, mesh)
    state.set_mesh(Side.TARGET, mesh)
    return state


@pytest.fixture
def settings(tmp_path):
    from PySide6 import QtCore

    return QtCore.QSettings(str(tmp_path / "corrview.ini"), QtCore.QSettings.Format.IniFormat)


@pytest.fixture
def window(qtbot, settings):
    """A shown MainWindow with its own settings file; closed (matches cancelled) after the test."""
    from app.main_window import MainWindow

    main_window = MainWindow(settings=settings)
    main_window.resize(1200, 700)
    main_window.features_box.setCurrentIndex(main_window.features_box.findData("descriptors"))
    main_window.refine_box.setChecked(False)
    qtbot.addWidget(main_window)
    main_window.show()
    qtbot.waitExposed(main_window)
    yield main_window
    main_window.close()


@pytest.fixture
def matched_window(window, torus_correspondence, qtbot):
    """The window showing the torus pair with its precomputed correspondence and identity ground truth."""
    from app.state import Side

    state = window.state
    state.set_mesh(Side.SOURCE, torus_correspondence.source)
    state.set_mesh(Side.TARGET, torus_correspondence.target)
    state.set_correspondence(torus_correspondence)
    n = len(torus_correspondence.source.input_vertices)
    state.set_ground_truth(np.arange(n), np.arange(n))
    qtbot.wait(50)
    return window
