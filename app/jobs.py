"""The window's background work: one match at a time, one geodesic-distance computation at a time.

A job owns its worker (`app.worker`) from start to end and re-emits the worker's outcome once, after it has
forgotten the worker, so that ``is_running`` is already False when a handler of its signals runs. The window
decides what a result means (adopt it, discard it, report it); the jobs only run and tell.
"""
from __future__ import annotations

import time

from PySide6 import QtCore

from app.match_process import MatchProcess
from app.worker import ImportWorker, MatchWorker, TaskWorker

MATCHER_MODULE = "matcher.pipeline"
"""Imported in the background when the window opens, so that the first match does not wait for torch."""


STARTING_STAGE = "starting the matcher"
"""The stage shown until the matcher reports its first one (the child process may still be importing it)."""
CHILD_START_SECONDS = 5.0
"""What a fresh child process takes to import the matcher (torch) on a 2-core machine."""


def estimated_seconds(n_source: int, n_target: int, fast: bool = False) -> float:
    """A rough duration of a cold match of meshes of ``n_source`` and ``n_target`` vertices on a 2-core machine
    (README, Speed): ~3.4 s for a 5k pair, growing as (vertices)^1.5 up to 20k vertices per mesh (27 s); larger
    meshes are matched through 5k proxies, plus ~0.2 ms per full vertex for the proxies and the carried maps (38 s
    for an 80k pair). The fast preset takes about 0.7 of it. Warm caches make it shorter."""
    proxied = [min(n, 5000) if n > 20_000 else n for n in (n_source, n_target)]
    seconds = 3.4 * (sum(proxied) / 9800.0) ** 1.5
    seconds += 2e-4 * sum(n for n in (n_source, n_target) if n > 20_000)
    return seconds * (0.7 if fast else 1.0)


class MatchJob(QtCore.QObject):
    """``matcher.match`` in the thread pool, the match itself in a child process (``process``, a
    :class:`MatchProcess`) that a cancel ends at once; with ``process`` set to None it matches in the pool thread
    instead (a cancel then waits for the matcher's next poll).

    Signals: ``progress(stage, fraction)``; ``finished(correspondence, seconds)``; ``failed(message)``;
    ``cancelled()``. Exactly one of the last three follows each :meth:`start`. While running, ``stage`` is the last
    stage reported and ``stage_started_at`` when it began (``time.perf_counter``).
    """

    progress = QtCore.Signal(str, float)
    finished = QtCore.Signal(object, float)
    failed = QtCore.Signal(str)
    cancelled = QtCore.Signal()

    def __init__(self, thread_pool: QtCore.QThreadPool, parent: QtCore.QObject | None = None) -> None:
        super().__init__(parent)
        self.thread_pool = thread_pool
        self.worker: MatchWorker | None = None
        self.process: MatchProcess | None = MatchProcess()
        self.started_at = 0.0
        self.stage = ""
        self.stage_started_at = 0.0
        self.expected_seconds = 0.0
        self.cancelled_at: float | None = None
        self.closed = False   # after `shutdown` no child process is started again
        self.options: dict = {}
        self.progress.connect(self._on_progress)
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
        worker = MatchWorker(source, target, options, self.process)
        worker.signals.progress.connect(self.progress)
        worker.signals.finished.connect(self._on_finished)
        worker.signals.failed.connect(self._on_failed)
        worker.signals.cancelled.connect(self._on_cancelled)
        self.worker = worker
        self.options = dict(options)
        self.started_at = self.stage_started_at = time.perf_counter()
        self.stage, self.cancelled_at = STARTING_STAGE, None
        self.expected_seconds = estimated_seconds(source.n_vertices, target.n_vertices, bool(options.get("fast")))
        if self.process is not None and not self.process.ready:
            self.expected_seconds += CHILD_START_SECONDS
        self.thread_pool.start(worker)
        return worker

    def progress_text(self) -> str:
        """What the progress bar says while running: the stage, its percent (``%p%``, Qt fills it in), the seconds
        in this stage and in all, and the expected total (:func:`estimated_seconds`); once Cancel was pressed, the
        seconds since."""
        now = time.perf_counter()
        if self.cancelled_at is not None:
            return f"cancelling ({now - self.cancelled_at:.1f} s) %p%"
        in_stage, in_all = now - self.stage_started_at, now - self.started_at
        expected = self.expected_seconds
        outlook = (f"about {expected:.0f} s expected" if in_all <= expected else
                   f"longer than the ~{expected:.0f} s expected")
        return f"{self.stage} %p% - {in_stage:.0f} s here, {in_all:.0f} s in all ({outlook})"

    def prepare(self) -> None:
        """Start the child process now (it imports the matcher while the user looks), so that the first match does
        not wait for it; a no-op in-process or after `shutdown`."""
        if self.process is not None and not self.closed:
            self.process.start()

    def shutdown(self) -> None:
        """Ask a running match to stop and end the child process for good (the window closes)."""
        self.closed = True
        self.cancel()
        if self.process is not None:
            self.process.stop()

    def _on_progress(self, stage: str, _fraction: float) -> None:
        if stage != self.stage:
            self.stage, self.stage_started_at = stage, time.perf_counter()

    def cancel(self) -> bool:
        """Ask the running match to stop; True when a request was sent now (False: none running, or already)."""
        if self.worker is None or self.worker.cancel_requested:
            return False
        self.worker.cancel()
        self.cancelled_at = time.perf_counter()
        return True

    def _on_finished(self, correspondence) -> None:
        self.worker = None
        self.finished.emit(correspondence, time.perf_counter() - self.started_at)

    def _on_failed(self, message: str) -> None:
        self.worker = None
        self.failed.emit(message)

    def _on_cancelled(self) -> None:
        self.worker = None
        self.prepare()  # a fresh child for the next match (spawned now, importing meanwhile)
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
