"""Running `matcher.match` off the GUI thread: a QRunnable for QThreadPool whose signals carry progress.

The worker never touches VTK or widgets; the window connects to its signals, which Qt delivers on the GUI
thread (queued connections, since the signal object lives there).
"""
from __future__ import annotations

import importlib
import threading

from PySide6 import QtCore


class MatchSignals(QtCore.QObject):
    """progress(stage, fraction in [0,1]); finished(Correspondence); failed(one-line message); cancelled()."""

    progress = QtCore.Signal(str, float)
    finished = QtCore.Signal(object)
    failed = QtCore.Signal(str)
    cancelled = QtCore.Signal()


class MatchWorker(QtCore.QRunnable):
    """``match(source, target, **options)`` from a pool thread; `cancel()` makes ``should_stop`` answer True.

    With a :class:`app.match_process.MatchProcess` the match runs in that child process and a cancel ends it
    within a poll (every stage); without one (or where no process can be started) it runs in this thread and stops
    where the matcher polls."""

    def __init__(self, source, target, options: dict, process=None) -> None:
        super().__init__()
        self.setAutoDelete(False)
        self.source = source
        self.target = target
        self.options = dict(options)
        self.process = process
        self.signals = MatchSignals()
        self._stop = threading.Event()

    def cancel(self) -> None:
        self._stop.set()

    @property
    def cancel_requested(self) -> bool:
        return self._stop.is_set()

    def run(self) -> None:
        from app.match_process import MatchFailed, MatchProcessError, typed_line
        from matcher import MatchCancelled, match

        if self.process is not None:
            try:
                self.process.start()
            except MatchProcessError:   # no processes here: the match runs in this thread
                self.process = None
        try:
            if self.process is not None:
                correspondence = self.process.match(self.source, self.target, self.options,
                                                    progress=self.signals.progress.emit, should_stop=self._stop.is_set)
            else:
                correspondence = match(self.source, self.target, progress=self.signals.progress.emit,
                                       should_stop=self._stop.is_set, **self.options)
        except MatchCancelled:
            self.signals.cancelled.emit()
        except MatchFailed as error:  # already one line, with the type of the child's error
            self.signals.failed.emit(str(error))
        except Exception as error:  # reported to the user as one line; the window stays usable
            self.signals.failed.emit(typed_line(error))
        else:
            self.signals.finished.emit(correspondence)


class ImportWorker(QtCore.QRunnable):
    """Import a module in a pool thread so that its first use on the GUI thread does not stall the window
    (the matcher pulls in torch: seconds). A failure is left for that first use to report."""

    def __init__(self, module_name: str) -> None:
        super().__init__()
        self.setAutoDelete(False)
        self.module_name = module_name

    def run(self) -> None:
        try:
            importlib.import_module(self.module_name)
        except Exception:  # reported where the module is really used
            pass


class TaskSignals(QtCore.QObject):
    """finished(result); failed(one-line message)."""

    finished = QtCore.Signal(object)
    failed = QtCore.Signal(str)


class TaskWorker(QtCore.QRunnable):
    """``function(*arguments)`` in a pool thread (pure computation: no VTK, no widgets); the result or the
    error comes back through `signals`."""

    def __init__(self, function, *arguments) -> None:
        super().__init__()
        self.setAutoDelete(False)
        self.function = function
        self.arguments = arguments
        self.signals = TaskSignals()

    def run(self) -> None:
        try:
            result = self.function(*self.arguments)
        except Exception as error:  # reported to the user as one line
            message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
            self.signals.failed.emit(message)
        else:
            self.signals.finished.emit(result)
