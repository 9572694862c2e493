"""Progress reporting and cancellation shared by the pipeline stages.

``progress(stage, fraction)`` receives a stage name and a fraction in [0, 1] of the whole match;
``should_stop()`` is polled between stages and inside long loops, and :func:`check_cancelled` turns a True
answer into :class:`MatchCancelled`.
"""
from __future__ import annotations

from typing import Callable

ProgressCallback = Callable[[str, float], None]
StopCallback = Callable[[], bool]


class MatchCancelled(RuntimeError):
    """Raised when ``should_stop()`` asked the matcher to stop; nothing was written."""


def check_cancelled(should_stop: StopCallback | None, where: str) -> None:
    """Raise MatchCancelled (mentioning ``where``) if ``should_stop`` says so."""
    if should_stop is not None and should_stop():
        raise MatchCancelled(f"matching cancelled during {where}")
