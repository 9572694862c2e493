"""The spectral operators of a pair (disk-cached), the two meshes computed side by side."""
from __future__ import annotations

import concurrent.futures
import multiprocessing
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from threadpoolctl import threadpool_limits

from matcher.geometry.mesh import Mesh
from matcher.geometry.operators import DEFAULT_K, DEFAULT_K_CONN, SpectralOperators, compute_operators, operators_cached
from matcher.progress import MatchCancelled, StopCallback, check_cancelled

POLL_SECONDS = 0.1
"""How often ``should_stop`` is polled while the worker process computes the target's operators."""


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
        try:
            with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
                pending = pool.submit(_operators_in_worker, target_arguments)
                try:
                    ops_source = operators_for(source_mesh, k, k_conn, should_stop=should_stop)
                    return ops_source, _polled_result(pending, should_stop)
                except MatchCancelled:
                    _end_workers(pool)
                    raise
        except (OSError, BrokenProcessPool):
            pass
    with ThreadPoolExecutor(max_workers=2) as pool:
        pending = [pool.submit(operators_for, mesh, k, k_conn, should_stop=should_stop)
                   for mesh in (source_mesh, target_mesh)]
        return tuple(job.result() for job in pending)


def _polled_result(pending, should_stop: StopCallback | None):
    """``pending.result()``, polling ``should_stop`` every POLL_SECONDS meanwhile (MatchCancelled when it says so)."""
    while True:
        try:
            return pending.result(timeout=POLL_SECONDS)
        except concurrent.futures.TimeoutError:
            check_cancelled(should_stop, "spectral operators")


def _end_workers(pool: ProcessPoolExecutor) -> None:
    """Terminate the pool's worker processes now (a cancelled match does not wait for the target's operators)."""
    terminate = getattr(pool, "terminate_workers", None)   # Python 3.14
    if terminate is not None:
        terminate()
        return
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        process.terminate()


def _operators_in_worker(arguments: dict) -> SpectralOperators:
    """:func:`compute_operators` in a worker process, its BLAS on one thread (the parent computes beside it)."""
    with threadpool_limits(limits=1, user_api="blas"):
        return compute_operators(**arguments)
