"""What every ``corrview`` sub-command shares: the program name, the exit codes and one-line messages.

Handlers return an exit code. Bad input is reported as one ``corrview: error: ...`` line on stderr (never a
traceback) with :data:`EXIT_BAD_INPUT`; :func:`reports_errors` does that for a handler. This module imports
nothing heavy: the parser of every command builds on it.
"""

from __future__ import annotations

import argparse
import functools
import sys

__all__ = [
    "PROG", "EXIT_OK", "EXIT_PAIRS_FAILED", "EXIT_BAD_INPUT", "EXIT_INTERRUPTED",
    "one_line", "describe", "error", "warning", "reports_errors", "integer_at_least", "non_negative_number",
]

PROG = "corrview"
EXIT_OK = 0
EXIT_PAIRS_FAILED = 1
"""Some pairs of a ``batch`` (or an ``evaluate`` run) failed; the others were written."""
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


def one_line(message) -> str:
    """`message` with every run of whitespace (newlines included) made one space."""
    return " ".join(str(message).split())


def describe(exception: BaseException) -> str:
    """One-line description of an exception, e.g. 'cat.off: No such file or directory'."""
    if isinstance(exception, OSError) and exception.strerror:
        text = f"{exception.filename}: {exception.strerror}" if exception.filename else exception.strerror
    else:
        text = str(exception) or type(exception).__name__
    return one_line(text)


def error(message) -> None:
    """Print ``corrview: error: MESSAGE`` (on one line) to stderr."""
    print(f"{PROG}: error: {one_line(message)}", file=sys.stderr)


def warning(message) -> None:
    """Print ``corrview: warning: MESSAGE`` (on one line) to stderr."""
    print(f"{PROG}: warning: {one_line(message)}", file=sys.stderr)


def reports_errors(handler):
    """Wrap a handler ``handler(args) -> exit code``: bad input (OSError, ValueError, which include MeshError and
    CorrespondenceFileError) becomes one stderr line and :data:`EXIT_BAD_INPUT`; Ctrl-C or a cancelled match
    becomes ``interrupted`` and :data:`EXIT_INTERRUPTED`."""

    @functools.wraps(handler)
    def run(args: argparse.Namespace) -> int:
        from matcher.progress import MatchCancelled

        try:
            return handler(args)
        except (OSError, ValueError) as exception:
            error(describe(exception))
            return EXIT_BAD_INPUT
        except (KeyboardInterrupt, MatchCancelled):
            error("interrupted")
            return EXIT_INTERRUPTED

    return run


def integer_at_least(minimum: int):
    """An argparse ``type`` accepting integers >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, not {value}")
        return value

    return parse


def non_negative_number(text: str) -> float:
    """An argparse ``type`` accepting finite numbers >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not (0.0 <= value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, not {text}")
    return value
