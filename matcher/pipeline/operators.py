"""The spectral operators of a pair (disk-cached), the two meshes computed side by side."""
from __future__ import annotations

import multiprocessing
from concurrent.futures import ThreadPoolExecutor

from threadpoolctl import threadpool_limits

from matcher.geometry.mesh import Mesh
from matcher.geometry.operators import DEFAULT_K, DEFAULT_K_CONN, SpectralOperators, compute_operators, operators_cached
from matcher.progress import StopCallback, check_cancelled

POLL_SECONDS = 0.1
"""How often the parent polls ``should_stop`` while the worker process computes the target's operators."""


def operators_for(mesh: Mesh, k: int = DEFAULT_K, k_conn: int = DEFAULT_K_CONN, *,
                  should_stop: StopCallback | None = None) -> SpectralOperators:
    """The (disk-cached) spectral operators of a loaded mesh, in its internal numbering. At least
    DEFAULT_K_CONN connection eigenpairs are computed so that every caller shares one cache entry. ``should_stop``:
    polled inside the eigensolvers (:func:`matcher.geometry.operators.compute_operators`)."""
    return compute_operators(**_operator_arguments(mesh, k, k_conn), should_stop=should_stop)


def _operator_arguments(mesh: Mesh, k: int, k_conn: int) -> dict:
    """The keyword arguments of :func:`compute_operators` (and :func:`operators_cached`) for a loaded mesh."""
    return dict(vertices=mesh.vertices, faces=mesh.faces, k=k, k_conn=max(k_conn, DEFAULT_K_CONN),
                robust=mesh.non_manifold)


def operators_of_pair(source_mesh: Mesh, target_mesh: Mesh, k: int, k_conn: int, *, process_above: int,
                      should_stop: StopCallback | None = None):
    """(ops_source, ops_target), both meshes at once. ARPACK's Lanczos loop holds the GIL, so two threads barely
    overlap the eigensolves; when a mesh has more than ``process_above`` vertices and the target's operators are not
    cached, the target's are computed in a spawned process meanwhile (starting one costs ~0.7 s, more than it saves
    on small meshes). Where no process can be started, both are computed here.

    ``should_stop()`` is polled in the eigensolvers here and every POLL_SECONDS while the worker process runs; a True
    answer ends the worker process and raises :class:`matcher.progress.MatchCancelled`."""
    large = max(source_mesh.n_vertices, target_mesh.n_vertices) > process_above
    target_arguments = _operator_arguments(target_mesh, k, k_conn)
    if large and not operators_cached(**target_arguments):
        worker = _OperatorProcess.started(target_arguments)
        if worker is not None:
            try:
                ops_source = operators_for(source_mesh, k, k_conn, should_stop=should_stop)
                ops_target = worker.result(should_stop)
            finally:
                worker.stop()
            if ops_target is None:  # the worker died (killed, out of memory): the target's here
                ops_target = operators_for(target_mesh, k, k_conn, should_stop=should_stop)
            return ops_source, ops_target
    with ThreadPoolExecutor(max_workers=2) as pool:
        pending = [pool.submit(operators_for, mesh, k, k_conn, should_stop=should_stop)
                   for mesh in (source_mesh, target_mesh)]
        return tuple(job.result() for job in pending)


class _OperatorProcess:
    """:func:`compute_operators` of one mesh in a spawned process, its answer (the operators, or the exception it
    raised) on a pipe."""

    def __init__(self, process, connection) -> None:
        self.process = process
        self.connection = connection

    @classmethod
    def started(cls, arguments: dict) -> _OperatorProcess | None:
        """The worker computing ``compute_operators(**arguments)``, or None where no process can be started."""
        context = multiprocessing.get_context("spawn")
        try:
            parent_end, child_end = context.Pipe(duplex=False)
            process = context.Process(target=_operators_in_worker, args=(arguments, child_end), daemon=True)
            process.start()
        except (OSError, AssertionError):  # no processes here (AssertionError: inside a daemonic process)
            return None
        child_end.close()
        return cls(process, parent_end)

    def result(self, should_stop: StopCallback | None) -> SpectralOperators | None:
        """Wait for the operators (re-raising the worker's exception), polling ``should_stop``; None when the worker
        ended without an answer."""
        while not self.connection.poll(POLL_SECONDS):
            check_cancelled(should_stop, "spectral operators")
            if not self.process.is_alive() and not self.connection.poll(0):
                return None
        try:
            failed, value = self.connection.recv()
        except EOFError:
            return None
        if failed:
            raise value
        return value

    def stop(self) -> None:
        """End the worker (at once when it is still computing)."""
        if self.process.is_alive():
            self.process.terminate()
        self.process.join()
        self.connection.close()


def _operators_in_worker(arguments: dict, connection) -> None:
    """:func:`compute_operators` in a worker process, its BLAS on one thread (the parent computes beside it); sends
    ``(False, operators)`` or ``(True, exception)``."""
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            answer = (False, compute_operators(**arguments))
    except Exception as error:  # raised again in the parent
        answer = (True, error)
    connection.send(answer)
    connection.close()

