"""How the window turns failures into messages: `guarded` handlers and one-line descriptions of exceptions."""
from __future__ import annotations

import functools


def one_line(error: BaseException) -> str:
    """The first line of an exception's message (its type name when it has none)."""
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__


def guarded(handler):
    """Decorate a method of an object with a ``report_error(message)`` method (the window, or a helper that
    reports through it): any exception the method raises becomes that one-line message, and the method returns
    None, instead of escaping to Qt."""

    @functools.wraps(handler)
    def wrapper(self, *args, **kwargs):
        try:
            return handler(self, *args, **kwargs)
        except Exception as error:  # every user-facing failure ends up here, as one line
            self.report_error(one_line(error))
            return None

    return wrapper
