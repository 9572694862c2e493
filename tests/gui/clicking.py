"""Real mouse clicks on the 3D views (QTest on the render widget at a vertex's drawn position) and the choice of
vertices that such a click can hit."""
from __future__ import annotations

import numpy as np
from PySide6 import QtCore
from PySide6.QtTest import QTest

from app import coloring


def facing_vertices(view, min_facing: float = 0.85) -> np.ndarray:
    """Vertices whose normal points at the camera (cosine above `min_facing`)."""
    points = view.display_points
    normals = coloring.vertex_normals(points, view.faces)
    to_camera = np.asarray(view.plotter.camera.position) - points
    to_camera /= np.linalg.norm(to_camera, axis=1, keepdims=True)
    return np.flatnonzero(np.einsum("ij,ij->i", normals, to_camera) > min_facing)


def facing_vertex(view, toward: tuple[float, float] = (0.5, 0.5)) -> int:
    """A vertex facing the camera, drawn as close as possible to the point `toward` (fractions of the view's width
    and height from its top-left corner)."""
    facing = facing_vertices(view)
    goal = np.array([view.plotter.interactor.width(), view.plotter.interactor.height()]) * np.asarray(toward)
    screen = np.array([[view.screen_position(v).x(), view.screen_position(v).y()] for v in facing])
    return int(facing[np.argmin(np.linalg.norm(screen - goal, axis=1))])


def hit_by_click(view, vertex: int) -> int:
    """The vertex a click at `vertex`'s drawn position would pick (another one when it is hidden), or -1."""
    position = view.screen_position(vertex)
    ratio = view.plotter.interactor.devicePixelRatioF()
    height = view.plotter.ren_win.GetSize()[1]
    return view.vertex_at(position.x() * ratio, height - 1 - position.y() * ratio)


def activate(window, qtbot) -> None:
    """Make `window` the active window (shortcuts only reach the active window; under Xvfb without a window
    manager one request is not always enough)."""
    for _ in range(30):
        window.raise_()
        window.activateWindow()
        qtbot.wait(50)
        if window.isActiveWindow():
            return
    raise AssertionError("the window did not become active")


def press(window, key, modifiers=QtCore.Qt.KeyboardModifier.NoModifier) -> None:
    """A key press on the window (the shortcut map sees key events sent to the QWindow)."""
    QTest.keyClick(window.windowHandle(), key, modifiers)


def click(view, vertex: int) -> None:
    QTest.mouseClick(view.plotter.interactor, QtCore.Qt.MouseButton.LeftButton, QtCore.Qt.KeyboardModifier.NoModifier,
                     view.screen_position(vertex))


def drag(view, start: QtCore.QPoint, end: QtCore.QPoint, steps: int = 8) -> None:
    """A left-button drag on the view's render widget from `start` to `end` (widget pixels), as a hand makes it:
    press, moves with the button held, release."""
    from PySide6 import QtGui, QtWidgets

    widget = view.plotter.interactor
    left, none = QtCore.Qt.MouseButton.LeftButton, QtCore.Qt.MouseButton.NoButton
    modifiers = QtCore.Qt.KeyboardModifier.NoModifier

    def send(kind, point, button, buttons):
        local = QtCore.QPointF(point)
        event = QtGui.QMouseEvent(kind, local, QtCore.QPointF(widget.mapToGlobal(point)), button, buttons, modifiers)
        QtWidgets.QApplication.sendEvent(widget, event)

    send(QtCore.QEvent.Type.MouseButtonPress, start, left, left)
    for step in range(1, steps + 1):
        point = start + (end - start) * (step / steps)
        send(QtCore.QEvent.Type.MouseMove, point, none, left)
    send(QtCore.QEvent.Type.MouseButtonRelease, end, left, none)
