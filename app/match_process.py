"""``matcher.match`` in a spawned child process that the viewer stops at once when the user cancels.

Inside one process a match can only stop where the matcher polls ``should_stop`` (between stages and in its loops);
a sparse factorisation, a mesh simplification or a k-d tree query in progress runs to its end. The viewer therefore
matches in a child process of its own, kept between matches (the child's in-memory caches, the network weights and
the imported modules stay warm), and ends a cancelled match by terminating the child: whatever the stage, the
cancel takes effect within one poll (:data:`POLL_SECONDS`). The next match starts a fresh child. The maps are the
same as in-process: the child runs the same ``matcher.match``.

Messages child -> parent over a pipe: ``("ready",)`` once the matcher is imported, then per request
``("progress", stage, fraction)`` any number of times and one of ``("finished", correspondence)``, ``("failed",
one-line message)``, ``("cancelled",)``. Requests parent -> child: ``(source, target, options)`` (meshes and
``matcher.match`` keywords), or None to exit.
"""
from __future__ import annotations

import atexit
import dataclasses
import functools
import multiprocessing
import threading
import weakref

POLL_SECONDS = 0.05
"""How often the parent looks for messages from the child and for a cancel request (seconds)."""


class MatchProcessError(RuntimeError):
    """The child process could not be started or ended without an answer (killed, out of memory)."""


class MatchFailed(RuntimeError):
    """The match in the child raised; the message is its one line (``Type: message``)."""


def typed_line(error: BaseException) -> str:
    """``Type: first line of the message`` (the type alone for an empty message)."""
    text = str(error).strip()
    return f"{type(error).__name__}: {text.splitlines()[0]}" if text else type(error).__name__


def _serve(connection) -> None:
    """The child's loop: import the matcher, say ready, then answer requests until None or the pipe closes."""
    try:
        from matcher import MatchCancelled, match
    except Exception as error:  # reported by the parent when it asks for a match
        connection.send(("failed", typed_line(error)))
        return
    connection.send(("ready",))
    while True:
        try:
            request = connection.recv()
        except (EOFError, OSError):  # the viewer is gone
            return
        if request is None:
            return
        source, target, options = request
        try:
            result = match(source, target, progress=lambda stage, fraction: connection.send(
                ("progress", stage, float(fraction))), **options)
        except MatchCancelled:
            connection.send(("cancelled",))
        except Exception as error:  # one line for the user; the child keeps serving
            connection.send(("failed", typed_line(error)))
        else:
            connection.send(("finished", _picklable(result)))


def _picklable(correspondence):
    """The Correspondence with each trace candidate's lazily measured orientation agreement measured now (its
    ``measure`` closure cannot cross to the viewer; the value can)."""
    trace = correspondence.trace
    if trace is None:
        return correspondence
    records = [dataclasses.replace(record, measure=functools.partial(float, record.orientation))
               for record in trace.candidates]
    return dataclasses.replace(correspondence, trace=dataclasses.replace(trace, candidates=records))


_LIVE: weakref.WeakSet = weakref.WeakSet()


@atexit.register
def _stop_all() -> None:
    for server in list(_LIVE):
        server.stop()


class MatchProcess:
    """One child process serving matches, started on first use (:meth:`start` starts it ahead of time).

    :meth:`match` runs in one thread at a time (the viewer's match worker); :meth:`stop` may be called from any
    thread and ends the child at once (a running :meth:`match` then raises MatchCancelled if a cancel was asked,
    else MatchProcessError).
    """

    def __init__(self, serve=None) -> None:
        """``serve(connection)``: the child's loop (a module-level function speaking the protocol of this module;
        the matcher's by default)."""
        self._serve = serve or _serve
        self._lock = threading.Lock()
        self._process = None
        self._connection = None
        self._ready = False
        _LIVE.add(self)

    @property
    def running(self) -> bool:
        """Whether a child process is alive."""
        return self._process is not None and self._process.is_alive()

    @property
    def ready(self) -> bool:
        """Whether the child has imported the matcher (known once a match has talked to it)."""
        return self.running and self._ready

    def start(self) -> None:
        """Start the child unless one is alive (spawned: a fresh interpreter, no state shared with the viewer)."""
        with self._lock:
            if self._process is not None and self._process.is_alive():
                return
            context = multiprocessing.get_context("spawn")
            parent_end, child_end = context.Pipe()
            process = context.Process(target=self._serve, args=(child_end,), name="corrview-matcher", daemon=False)
            try:
                process.start()
            except OSError as error:
                raise MatchProcessError(f"cannot start the matching process ({typed_line(error)})") from None
            child_end.close()
            self._process, self._connection, self._ready = process, parent_end, False

    def stop(self) -> None:
        """End the child now (terminate; no-op when none runs)."""
        with self._lock:
            process, connection = self._process, self._connection
            self._process, self._connection, self._ready = None, None, False
        if process is None:
            return
        if process.is_alive():
            process.terminate()
        process.join(2.0)
        if process.is_alive():
            process.kill()
            process.join(1.0)
        if connection is not None:
            connection.close()

    def match(self, source, target, options: dict, *, progress=None, should_stop=None):
        """``matcher.match(source, target, **options)`` in the child: returns the Correspondence, its ``source`` and
        ``target`` replaced by the very objects passed in. ``progress(stage, fraction)`` is called here for each
        report of the child; ``should_stop()`` is polled every POLL_SECONDS and a True answer terminates the child
        and raises ``matcher.MatchCancelled``. A failure in the match raises MatchFailed with its one-line message."""
        from matcher import MatchCancelled

        self.start()
        connection, process = self._connection, self._process
        sent = False
        while True:
            if self._ready and not sent:   # (a child kept from an earlier match is ready at once)
                connection.send((source, target, dict(options)))
                sent = True
            if should_stop is not None and should_stop():
                self.stop()
                raise MatchCancelled("matching cancelled")
            try:
                if not connection.poll(POLL_SECONDS):
                    if not process.is_alive():
                        raise EOFError
                    continue
                message = connection.recv()
            except (EOFError, OSError):
                if should_stop is not None and should_stop():
                    self.stop()
                    raise MatchCancelled("matching cancelled") from None
                code = process.exitcode
                self.stop()
                raise MatchProcessError(f"the matching process ended unexpectedly (exit code {code})") from None
            kind = message[0]
            if kind == "ready":
                self._ready = True
            elif kind == "progress":
                if progress is not None:
                    progress(message[1], message[2])
            elif kind == "finished":
                return dataclasses.replace(message[1], source=source, target=target)
            elif kind == "cancelled":
                raise MatchCancelled("matching cancelled")
            elif kind == "failed":
                if not self._ready:  # the child could not import the matcher and has exited
                    self.stop()
                raise MatchFailed(message[1])
