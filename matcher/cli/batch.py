"""The runner of ``batch``: pair lists, one task per pair run here, in worker processes or on a Dask cluster, and the
``summary.csv`` written as pairs finish.

A :class:`PairTask` names two mesh files (and a landmark file) and the match options; :func:`run_pair` matches it
and returns a :class:`PairResult` (the maps, the numbers of the summary row, the warnings, or the error), which the
caller writes. The same function runs in this process (``--workers 1``), in spawned worker processes
(:func:`run_in_processes`, each with its BLAS, OpenMP and torch threads set to ``cores // workers``) and on the
workers of a Dask cluster (:func:`run_on_cluster`); results come back in the order the pairs finish and the client
writes every file, so the maps are the same wherever they were made.

The on-disk operator and feature cache (:mod:`matcher.io.cache`) is shared by all workers of one machine without
locks: its entries are keyed by content, written to a temporary file and moved in place with ``os.replace``. Two
workers that need the same uncached mesh at once both compute it (the same numbers, paid twice once) and the later
rename replaces the earlier file whole; a reader sees the old entry, the new one or none, never a partial file
(tests/test_batch.py runs two workers on the same cold meshes and checks the maps and the cache).

Importing this module is cheap (no numpy, torch or dask): the parser of ``batch`` imports it.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import os
import shlex
import sys
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "PairTask", "PairResult", "SUMMARY_NAME", "SUMMARY_COLUMNS", "available_cores", "mesh_files", "all_pairs",
    "pairs_to_template", "read_pairs_file", "run_pair", "run_here", "run_in_processes", "run_on_cluster",
    "Summary",
]

MESH_SUFFIXES = (".off", ".obj", ".ply", ".stl")  # those of matcher.io.mesh_formats (not imported: it loads numpy)
SUMMARY_NAME = "summary.csv"
SUMMARY_COLUMNS = ("pair", "source", "target", "map", "status", "source_vertices", "target_vertices", "seconds",
                   "inconsistency", "orientation", "reliable", "kept", "warnings", "error")
"""``summary.csv``: one row per pair matched (status ``ok``) or failed (``failed``, with the error); source and
target are absolute paths, map the file name in the output folder; warnings joined with ' | '."""


# ----------------------------------------------------------------------------- pair lists


@dataclass(frozen=True)
class PairSpec:
    """One pair to match: where it came from (``PAIRS line N`` or ``DIR``), its mesh files and landmark file."""

    origin: str
    source: Path
    target: Path
    landmarks: Path | None = None

    @property
    def label(self) -> str:
        return f"{self.source.name} -> {self.target.name}"


_UNCHECKED = 2**62  # vertex counts that let read_landmarks check a file's syntax before its meshes are loaded


def read_pairs_file(pairs_path: Path) -> list[PairSpec]:
    """The pairs of a PAIRS file: each non-empty line not starting with '#' names a source, a target and optionally
    a landmark file, relative to the file's folder (shell quoting). ValueError naming every bad line (also a
    landmark file that does not exist or whose lines cannot be read)."""
    from matcher.io.landmarks import LandmarkError, read_landmarks

    folder = pairs_path.parent
    pairs, problems = [], []
    for line_number, line in enumerate(pairs_path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            fields = shlex.split(line)
        except ValueError as error:  # unbalanced quotes
            problems.append(f"line {line_number}: {error}")
            continue
        if len(fields) not in (2, 3):
            problems.append(f"line {line_number}: expected two mesh paths, found {len(fields)} (a third column may "
                            "name the pair's landmark file)")
            continue
        source, target, *landmarks = (folder / Path(field).expanduser() for field in fields)
        landmark_file = landmarks[0] if landmarks else None
        if landmark_file is not None:
            try:  # the file's syntax now, its ids against the meshes when the pair is matched
                read_landmarks(landmark_file, _UNCHECKED, _UNCHECKED)
            except LandmarkError as error:
                problems.append(f"line {line_number}: {error}")
                continue
        pairs.append(PairSpec(f"{pairs_path.name} line {line_number}", source, target, landmark_file))
    if problems:
        raise ValueError(f"{pairs_path}: {'; '.join(problems)}")
    if not pairs:
        raise ValueError(f"{pairs_path}: lists no mesh pairs")
    return pairs


def mesh_files(folder: Path) -> list[Path]:
    """The mesh files (.off .obj .ply .stl, any case) directly in `folder`, sorted by name; ValueError when the
    folder does not exist."""
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder")
    return sorted(path for path in folder.iterdir() if path.is_file() and path.suffix.lower() in MESH_SUFFIXES)


def all_pairs(folder: Path) -> list[PairSpec]:
    """Every ordered pair of two different meshes of `folder` (n (n - 1) pairs)."""
    meshes = mesh_files(folder)
    if len(meshes) < 2:
        raise ValueError(f"{folder}: --all-pairs needs at least two mesh files (.off .obj .ply .stl), "
                         f"found {len(meshes)}")
    return [PairSpec(str(folder), source, target) for source in meshes for target in meshes if source != target]


def pairs_to_template(template: Path, folder: Path) -> list[PairSpec]:
    """Every mesh of `folder` (the template itself left out) matched to `template`."""
    if not template.is_file():
        raise ValueError(f"{template}: --to: no such file")
    meshes = [path for path in mesh_files(folder) if path.resolve() != template.resolve()]
    if not meshes:
        raise ValueError(f"{folder}: holds no mesh file (.off .obj .ply .stl) to match to {template.name}")
    return [PairSpec(str(folder), source, template) for source in meshes]


# ----------------------------------------------------------------------------- one pair


@dataclass(frozen=True)
class PairTask:
    """What a worker needs to match one pair: its position in the batch, the files and the match options."""

    index: int
    source: str
    target: str
    landmarks: str | None
    options: dict
    side_process: bool = True  # whether the pipeline may compute large meshes' operators in a process of their own


@dataclass(frozen=True)
class MeshFacts:
    """What a map file's header says about a mesh (its file name and vertex count), without the mesh."""

    path: str
    n_vertices: int

    @property
    def input_vertices(self) -> range:  # what matcher.io.correspondence_io counts
        return range(self.n_vertices)


@dataclass
class PairResult:
    """A finished pair: the maps and numbers of its summary row (``error`` set, maps None, when it failed)."""

    index: int
    seconds: float
    source_to_target: object = None  # (n_S,) int64
    C: object = None
    Q: object = None
    source: MeshFacts | None = None
    target: MeshFacts | None = None
    landmarks: int = 0
    inconsistency: float = float("nan")
    orientation: float = float("nan")
    reliable: bool | None = None
    kept: str = ""
    messages: list[str] = field(default_factory=list)
    error: str | None = None


_MESHES: OrderedDict = OrderedDict()  # this process's recent meshes: (path, mtime, size) -> Mesh or its error
_MESHES_KEPT = 4


def _mesh(path: str):
    """The loaded mesh of `path`, from this process's few recent ones while the file is unchanged (a template of
    ``--to`` is loaded once per worker)."""
    from matcher import load_mesh

    try:
        status = os.stat(path)
    except OSError:
        return load_mesh(Path(path))  # raises the loader's one-line error
    key = (path, status.st_mtime_ns, status.st_size)
    if key not in _MESHES:
        try:
            _MESHES[key] = load_mesh(Path(path))
        except Exception as error:  # remembered: the next pair with this file fails the same way without reading it
            _MESHES[key] = error
        while len(_MESHES) > _MESHES_KEPT:
            _MESHES.popitem(last=False)
    _MESHES.move_to_end(key)
    if isinstance(_MESHES[key], Exception):
        raise _MESHES[key]
    return _MESHES[key]


def run_pair(task: PairTask) -> PairResult:
    """Match one pair (never raises for a bad pair: the error is in the result; Ctrl-C does raise)."""
    from matcher.cli import commands
    from matcher.cli.common import describe

    started = time.perf_counter()
    try:
        source, target, landmarks = _mesh(task.source), _mesh(task.target), None
        if task.landmarks is not None:
            source, target, landmarks = commands._with_landmarks(source, target, Path(task.landmarks))
        extra = {}
        if not task.side_process:
            from matcher.pipeline.tuning import TUNING

            extra["tuning"] = dataclasses.replace(TUNING, process_operators_above=sys.maxsize)
        correspondence, messages = commands.match_collecting_warnings(
            source, target, landmarks=landmarks, **extra, **task.options)
    except KeyboardInterrupt:
        raise
    except Exception as error:
        kind = "" if isinstance(error, (OSError, ValueError)) else f"{type(error).__name__}: "
        return PairResult(task.index, time.perf_counter() - started, error=f"{kind}{describe(error)}")
    confidence = correspondence.confidence
    return PairResult(
        index=task.index,
        seconds=time.perf_counter() - started,
        source_to_target=correspondence.source_to_target,
        C=correspondence.C,
        Q=correspondence.Q,
        source=MeshFacts(str(task.source), correspondence.source.n_input_vertices),
        target=MeshFacts(str(task.target), correspondence.target.n_input_vertices),
        landmarks=len(correspondence.landmarks),
        inconsistency=float(correspondence.inconsistency),
        orientation=float(correspondence.orientation),
        reliable=None if confidence is None else bool(confidence.reliable),
        kept=correspondence.trace.kept,
        messages=list(messages),
    )


# ----------------------------------------------------------------------------- where the pairs run


def available_cores() -> int:
    """The CPU cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def limit_threads(threads: int) -> None:
    """Run BLAS, OpenMP and torch on `threads` threads in this process (a worker's share of the cores)."""
    for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[variable] = str(threads)  # for libraries loaded later
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(threads)
    threadpool_limits(limits=threads)  # those loaded already


def _start_worker(threads: int) -> None:
    limit_threads(threads)
    import matcher  # noqa: F401  (the import, ~2 s, is paid once per worker, not in its first pair's time)


def run_here(tasks):
    """Each task's result, one after the other, in this process."""
    try:
        for task in tasks:
            yield run_pair(task)
    finally:
        _MESHES.clear()  # this process goes on: the meshes are not kept beyond the batch


def run_in_processes(tasks, workers: int):
    """Each task's result as it finishes, from `workers` spawned processes with ``cores // workers`` threads each."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    threads = max(1, available_cores() // workers)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_start_worker, initargs=(threads,))
    try:
        pending = {pool.submit(run_pair, task): task for task in tasks}
        for future in as_completed(pending):
            try:
                yield future.result()
            except Exception as error:  # the worker died (killed for memory: BrokenProcessPool)
                from matcher.cli.common import describe

                yield PairResult(pending[future].index, float("nan"), error=f"{type(error).__name__}: "
                                 f"{describe(error)}")
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def run_pair_on_worker(task: PairTask, files: dict, threads_by_host: dict, batch_id: str = "shared") -> PairResult:
    """:func:`run_pair` on a Dask worker: the task's mesh and landmark files come as bytes (`files`: path -> bytes,
    so the workers need no shared file system) and are kept under the worker's temporary folder by content, in the
    folder of this batch (`batch_id`; :func:`remove_batch_copies` removes it when the batch ends); BLAS,
    OpenMP and torch run (set once per process) on this machine's cores shared by the worker threads that run
    pairs on it (`threads_by_host`: host -> those threads, as the client saw the cluster)."""
    global _CLUSTER_THREADS
    if _CLUSTER_THREADS is None:
        from urllib.parse import urlsplit

        from distributed import get_worker

        worker = get_worker()
        slots = threads_by_host.get(urlsplit(worker.address).hostname, worker.state.nthreads)
        _CLUSTER_THREADS = max(1, available_cores() // max(1, slots))
        limit_threads(_CLUSTER_THREADS)
    local = {path: _local_copy(path, data, batch_id) for path, data in files.items()}
    task = dataclasses.replace(task, source=local[task.source], target=local[task.target],
                               landmarks=None if task.landmarks is None else local[task.landmarks])
    return run_pair(task)


_CLUSTER_THREADS: int | None = None


COPIES_FOLDER = "corrview-batch"
"""The folder under a worker's temporary folder that holds the batches' copies of the mesh and landmark files."""


def _copies_root() -> Path:
    import tempfile

    return Path(tempfile.gettempdir()) / COPIES_FOLDER


def _local_copy(path: str, data: bytes | None, batch_id: str = "shared") -> str:
    """A file of this machine holding `data` under `path`'s name (``<temp>/corrview-batch/<batch id>/<sha256>/<name>``),
    or `path` itself when the client could not read it (the worker then reports the same error)."""
    import hashlib
    import tempfile

    if data is None:
        return path
    folder = _copies_root() / batch_id / hashlib.sha256(data).hexdigest()
    copy = folder / Path(path).name
    if not copy.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=folder, suffix=".tmp")
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
        os.replace(temporary, copy)  # atomic: two workers of one machine may write it at once
    return str(copy)


def remove_batch_copies(batch_id: str) -> int:
    """Remove this machine's copies of the files of batch `batch_id` (and ``<temp>/corrview-batch`` itself when no
    other batch's copies are left) and forget the meshes loaded from them; run on every worker when a batch ends.
    Returns how many files were removed."""
    import shutil

    folder = _copies_root() / batch_id
    removed = sum(1 for item in folder.rglob("*") if item.is_file()) if folder.is_dir() else 0
    shutil.rmtree(folder, ignore_errors=True)
    with contextlib.suppress(OSError):  # another batch's copies are still there, or another worker removed it
        folder.parent.rmdir()
    for key in [key for key in _MESHES if Path(key[0]).is_relative_to(folder)]:
        del _MESHES[key]
    return removed


def connect(address: str, local_workers: int):
    """(Client, LocalCluster or None) for ``--scheduler ADDRESS``; 'local' starts a cluster of `local_workers`
    processes on 127.0.0.1. ValueError with one line when dask is missing or the scheduler cannot be reached."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ValueError("--scheduler needs dask.distributed: pip install 'dask[distributed]'") from None
    if address == "local":
        cluster = LocalCluster(n_workers=local_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None)
        return Client(cluster), cluster
    try:
        return Client(address, timeout="20s"), None
    except Exception as error:  # OSError, TimeoutError, ValueError for a malformed address
        from matcher.cli.common import describe

        raise ValueError(f"--scheduler {address}: cannot reach the Dask scheduler ({describe(error)})") from None


def _file_bytes(path: str) -> bytes | None:
    try:
        return Path(path).read_bytes()
    except OSError:
        return None


def run_on_cluster(tasks, client):
    """Each task's result as it finishes, one Dask task per pair on the cluster of `client`. Each mesh and
    landmark file is read here and sent to the cluster once (``client.scatter``); the workers' copies of them are
    removed when the batch ends (:func:`remove_batch_copies` on every worker), finished, failed or interrupted."""
    from collections import Counter
    from urllib.parse import urlsplit

    from distributed import as_completed

    from matcher.cli.common import describe

    tasks = list(tasks)
    threads_by_host = Counter()
    for address, worker in client.scheduler_info().get("workers", {}).items():
        threads_by_host[worker.get("host") or urlsplit(address).hostname] += int(worker.get("nthreads", 1))
    paths = {path for task in tasks for path in (task.source, task.target, task.landmarks) if path is not None}
    contents = {path: _file_bytes(path) for path in sorted(paths)}
    scattered = dict(zip(contents, client.scatter(list(contents.values()), hash=False))) if contents else {}
    batch_id = f"{os.getpid()}-{time.time_ns()}"
    futures = {}
    for task in tasks:
        files = {path: scattered[path] for path in (task.source, task.target, task.landmarks) if path is not None}
        future = client.submit(run_pair_on_worker, task, files, dict(threads_by_host), batch_id, pure=False,
                               key=f"corrview-pair-{task.index}-{batch_id}")
        futures[future] = task
    try:
        for future in as_completed(futures):
            task = futures[future]
            try:
                yield future.result()
            except Exception as error:  # the worker died (KilledWorker) or the task could not be run there
                yield PairResult(task.index, float("nan"), error=f"{type(error).__name__}: {describe(error)}")
    finally:
        client.cancel(list(futures) + list(scattered.values()))
        with contextlib.suppress(Exception):  # a worker that died or left keeps its copies; the others are cleaned
            client.run(remove_batch_copies, batch_id)


# ----------------------------------------------------------------------------- summary.csv


class Summary:
    """``OUT_DIR/summary.csv``, a row appended (and flushed) as each pair finishes.

    Rows of an earlier run are kept, except those of the maps this run makes again (a rerun after a failure, or
    ``--force``), which it rewrites once at the start; a file with other columns is an error (ValueError)."""

    def __init__(self, folder: Path, remade: set[str]):
        self.path = folder / SUMMARY_NAME
        rows = []
        if self.path.exists():
            with self.path.open(newline="", encoding="utf-8") as stream:
                reader = csv.DictReader(stream)
                if tuple(reader.fieldnames or ()) != SUMMARY_COLUMNS:
                    raise ValueError(f"{self.path}: not a batch summary (its columns are not "
                                     f"{','.join(SUMMARY_COLUMNS)}); move it away or choose another output folder")
                rows = list(reader)
        kept = [row for row in rows if row["map"] not in remade]
        if not self.path.exists() or len(kept) != len(rows):
            temporary = self.path.with_name(self.path.name + ".tmp")
            with temporary.open("w", newline="", encoding="utf-8") as stream:
                writer = csv.DictWriter(stream, SUMMARY_COLUMNS)
                writer.writeheader()
                writer.writerows(kept)
            os.replace(temporary, self.path)
        self.stream = self.path.open("a", newline="", encoding="utf-8")
        self.writer = csv.DictWriter(self.stream, SUMMARY_COLUMNS)

    def add(self, spec: PairSpec, output: Path, result: PairResult) -> None:
        ok = result.error is None
        row = {
            "pair": spec.label,
            "source": str(spec.source.resolve()),
            "target": str(spec.target.resolve()),
            "map": output.name,
            "status": "ok" if ok else "failed",
            "source_vertices": result.source.n_vertices if ok else "",
            "target_vertices": result.target.n_vertices if ok else "",
            "seconds": f"{result.seconds:.2f}",
            "inconsistency": f"{result.inconsistency:.5f}" if ok else "",
            "orientation": f"{result.orientation:+.4f}" if ok else "",
            "reliable": "" if result.reliable is None else ("yes" if result.reliable else "no"),
            "kept": result.kept,
            "warnings": " | ".join(" ".join(message.split()) for message in result.messages),
            "error": result.error or "",
        }
        self.writer.writerow(row)
        self.stream.flush()

    def close(self) -> None:
        self.stream.close()
