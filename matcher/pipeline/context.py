"""The run context of one match: progress reporting, cancellation, stage timings, notes for the user and the trace."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

from matcher.pipeline.trace import Trace
from matcher.progress import ProgressCallback, StopCallback, check_cancelled


@dataclass
class RunContext:
    """What every stage of a match reports to: ``progress(stage, fraction)`` (fraction of the whole job in [0, 1]),
    ``should_stop()`` (a True answer raises :class:`matcher.progress.MatchCancelled` at the next stage or inside
    long loops), ``timings`` (seconds per stage name), ``notes`` (``Correspondence.warnings``) and ``trace``
    (``Correspondence.trace``)."""

    progress: ProgressCallback | None = None
    should_stop: StopCallback | None = None
    timings: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    trace: Trace = field(default_factory=Trace)

    def report(self, name: str, fraction: float) -> None:
        """Tell the progress callback (if any) that stage ``name`` is at ``fraction`` of the whole job."""
        if self.progress is not None:
            self.progress(name, fraction)

    def stage(self, name: str, fraction: float) -> float:
        """Begin stage ``name`` at ``fraction``: cancellation checked, progress reported; returns the start time for
        :meth:`add_time` / :meth:`set_time`."""
        check_cancelled(self.should_stop, name)
        self.report(name, fraction)
        return time.perf_counter()

    def add_time(self, name: str, started: float) -> None:
        """Add the seconds since ``started`` to ``timings[name]`` (a stage can run more than once)."""
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - started

    def set_time(self, name: str, started: float) -> None:
        """``timings[name]`` = the seconds since ``started``."""
        self.timings[name] = time.perf_counter() - started

    def untimed(self) -> "RunContext":
        """A context that shares progress, cancellation, notes and trace but whose timings are thrown away (the WKS
        check's inner stages, which are timed as one 'WKS check' stage)."""
        return RunContext(self.progress, self.should_stop, {}, self.notes, self.trace)
