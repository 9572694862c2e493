"""The window's background work: one match at a time, one geodesic-distance computation at a time.

A job owns its worker (`app.worker`) from start to end and re-emits the worker's outcome once, after it has
forgotten the worker, so that ``is_running`` is already False when a handler of its signals runs. The window
decides what a result means (adopt it, discard it, report it); the jobs only run and tell.
"""
from __future__ import annotations

import time

from PySide6 import QtCore

from app.worker import ImportWorker, MatchWorker, TaskWorker

MATCHER_MODULE = "matcher.pipeline"
"""Imported in the background when the window opens, so that the first match does not wait for torch."""


class MatchJob(QtCore.QObject):
    """``matcher.match`` in the thread pool.

    Signals: ``progress(stage, fraction)``; ``finished(correspondence, seconds)``; ``failed(message)``;
    ``cancelled()``. Exactly one of the last three follows each :meth:`start`.
    """

    progress = QtCore.Signal(str, float)
    finished = QtCore.Signal(object, float)
    failed = QtCore.Signal(str)
    cancelled = QtCore.Signal()

    def __init__(self, thread_pool: QtCore.QThreadPool, parent: QtCore.QObject | None = None) -> None:
        super().__init__(parent)
        self.thread_pool = thread_pool
        self.worker: MatchWorker | None = None
        self.started_at = 0.0
        self.options: dict = {}
        self.matcher_import = ImportWorker(MATCHER_MODULE)
        self.thread_pool.start(self.matcher_import)

    @property
    def is_running(self) -> bool:
        return self.worker is not None

    @property
    def cancel_requested(self) -> bool:
        return self.worker is not None and self.worker.cancel_requested

    def start(self, source, target, options: dict) -> MatchWorker:
        """Match `source` to `target` with `options` (``matcher.match`` keywords); RuntimeError while running."""
        if self.worker is not None:
            raise RuntimeError("a match is already running")
        worker = MatchWorker(source, target, options)
        worker.signals.progress.connect(self.progress)
        worker.signals.finished.connect(self._on_finished)
        worker.signals.failed.connect(self._on_failed)
        worker.signals.cancelled.connect(self._on_cancelled)
        self.worker = worker
        self.options = dict(options)
        self.started_at = time.perf_counter()
        self.thread_pool.start(worker)
        return worker

    def cancel(self) -> bool:
        """Ask the running match to stop; True when a request was sent now (False: none running, or already)."""
        if self.worker is None or self.worker.cancel_requested:
            return False
        self.worker.cancel()
        return True

    def _on_finished(self, correspondence) -> None:
        self.worker = None
        self.finished.emit(correspondence, time.perf_counter() - self.started_at)

    def _on_failed(self, message: str) -> None:
        self.worker = None
        self.failed.emit(message)

    def _on_cancelled(self) -> None:
        self.worker = None
        self.cancelled.emit()


class TaskJob(QtCore.QObject):
    """A pure computation (no VTK, no widgets) in the thread pool, one at a time.

    Signals: ``finished(result)``, ``failed(message)``.
    """

    finished = QtCore.Signal(object)
    failed = QtCore.Signal(str)

    def __init__(self, thread_pool: QtCore.QThreadPool, parent: QtCore.QObject | None = None) -> None:
        super().__init__(parent)
        self.thread_pool = thread_pool
        self.worker: TaskWorker | None = None

    @property
    def is_running(self) -> bool:
        return self.worker is not None

    def start(self, function, *arguments) -> TaskWorker:
        """Run ``function(*arguments)``; RuntimeError while another one runs."""
        if self.worker is not None:
            raise RuntimeError("a background computation is already running")
        worker = TaskWorker(function, *arguments)
        worker.signals.finished.connect(self._on_finished)
        worker.signals.failed.connect(self._on_failed)
        self.worker = worker
        self.thread_pool.start(worker)
        return worker

    def _on_finished(self, result) -> None:
        self.worker = None
        self.finished.emit(result)

    def _on_failed(self, message: str) -> None:
        self.worker = None
        self.failed.emit(message)


def landmarks_supported() -> bool:
    """Whether the installed matcher takes ``match(..., landmarks=[(i_S, j_T), ...])`` (imports the matcher)."""
    import dataclasses
    import inspect

    from matcher.pipeline import MatchOptions, match

    if "landmarks" in inspect.signature(match).parameters:
        return True
    return "landmarks" in {field.name for field in dataclasses.fields(MatchOptions)}
