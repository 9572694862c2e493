"""Nearest neighbours and soft maps between the rows of two embeddings (the queries of point-map recovery and ZoomOut).

``knn`` is a brute-force float32 nearest-neighbour search (chunked torch products, near-ties re-ranked in float64),
``nearest_candidates`` the few nearest rows with their distances, and ``sinkhorn_soft_map`` a Sinkhorn-balanced soft
map on those candidates. ``join_features`` builds a query / database pair of spectral rows with per-vertex features
beside them.

Device: the searches and soft maps run where :func:`on_device` says (``'cpu'`` unless a match was asked to run on
``'cuda'``; :func:`resolve_device` turns ``auto`` / ``cpu`` / ``cuda`` into one of those). On the CPU the code below is
the one the reference maps were made with; on CUDA the same computations run as torch operations on the GPU (float32
scores, float64 re-ranking and Sinkhorn scaling), whose results can differ from the CPU's in the last bits and so, at
near-ties, in a few matched vertices.
"""
from __future__ import annotations

import contextlib
import contextvars
import threading

import numpy as np
import scipy.sparse
import torch

_RERANKED_CANDIDATES = 4
# knn works through the queries in chunks of about this many float32 scores (16 MB), written into one work buffer
# per thread that is kept between calls: a fresh score matrix of a few MB page-faults on every call (~1000 faults
# per 1000 x 1000 query), a kept one only on its first use
_CHUNK_SCORES = 2**22
# soft maps of ZoomOut's sampled stage (sinkhorn_soft_map): the kernel width relative to the mean squared distance
# to the nearest neighbour, the rounds of row and column scaling, and the candidates kept per row
SINKHORN_EPSILON = 0.1
SINKHORN_ITERATIONS = 5
SINKHORN_CANDIDATES = 32
_scratch = threading.local()
# on the GPU a chunk of scores can be larger: 2**26 float32 scores take 256 MB of device memory
_DEVICE_CHUNK_SCORES = 2**26
DEVICES = ("auto", "cpu", "cuda")
_device: contextvars.ContextVar[str] = contextvars.ContextVar("corrview_nearest_device", default="cpu")


class DeviceUnavailable(ValueError):
    """``cuda`` asked for where torch sees no CUDA GPU (one-line message)."""


def resolve_device(name: str) -> str:
    """'cpu' or 'cuda' for a device choice of :data:`DEVICES`: ``auto`` is 'cuda' when ``torch.cuda.is_available()``,
    else 'cpu'. ValueError for another name; :class:`DeviceUnavailable` for 'cuda' without a usable GPU."""
    if name not in DEVICES:
        raise ValueError(f"device must be one of {', '.join(DEVICES)}, not {name!r}")
    if name == "cpu":
        return "cpu"
    available = torch.cuda.is_available()
    if name == "cuda" and not available:
        build = "a CPU-only build" if torch.version.cuda is None else f"built for CUDA {torch.version.cuda}"
        raise DeviceUnavailable(f"device cuda: torch {torch.__version__} ({build}) finds no CUDA GPU "
                                "(torch.cuda.is_available() is False); use --device auto or --device cpu")
    return "cuda" if available else "cpu"


@contextlib.contextmanager
def on_device(device: str):
    """Run the searches and soft maps of this module inside the ``with`` block on ``device`` ('cpu' or 'cuda', as
    :func:`resolve_device` returns; this thread and context only)."""
    if device not in ("cpu", "cuda"):
        raise ValueError(f"on_device takes 'cpu' or 'cuda' (resolve_device), not {device!r}")
    token = _device.set(device)
    try:
        yield
    finally:
        _device.reset(token)


def current_device() -> str:
    """The device of this module's searches here: 'cpu' (the default) or 'cuda' (inside ``on_device('cuda')``)."""
    return _device.get()


def _score_matrix(rows: int, columns: int) -> torch.Tensor:
    """A float32 (rows, columns) view of this thread's kept work buffer (grown when too small), for the caller to
    overwrite."""
    entries = rows * columns
    buffer = getattr(_scratch, "scores", None)
    if buffer is None or buffer.numel() < entries:
        buffer = _scratch.scores = torch.empty(entries, dtype=torch.float32)
    return buffer[:entries].view(rows, columns)


def _score_chunks(query_t: torch.Tensor, database_t: torch.Tensor, db_sq: torch.Tensor, chunk_size: int | None = None):
    """Yield ``(start, stop, scores)`` over chunks of the float32 queries ``query_t`` (n_q, d): scores (stop - start,
    n_d) = ``||d||^2 - 2 q.d`` against ``database_t`` (n_d, d) (``db_sq`` (n_d,) its squared row norms; ``||q||^2``
    is constant per row and does not change a ranking). Chunks of about _CHUNK_SCORES scores unless ``chunk_size``
    is given; the scores live in this thread's kept work buffer and are overwritten by the next chunk."""
    if chunk_size is None:
        chunk_size = max(1, _CHUNK_SCORES // max(database_t.shape[0], 1))
    for start in range(0, query_t.shape[0], chunk_size):
        chunk = query_t[start:start + chunk_size]
        scores = torch.addmm(db_sq[None, :], chunk, database_t.T, alpha=-2.0,
                             out=_score_matrix(chunk.shape[0], database_t.shape[0]))
        yield start, start + chunk.shape[0], scores


def knn(query: np.ndarray, database: np.ndarray, *, chunk_size: int | None = None) -> np.ndarray:
    """Index (n_query,) of the nearest row of ``database`` (n_db, d) for each row of ``query`` (n_query, d).

    Real or complex inputs (complex rows are compared by their Hermitian distance). Brute force by chunked
    float32 matrix products with torch (the scores of a chunk take ~16 MB whatever the sizes). Queries whose best two
    float32 distances are closer than float32 rounding can tell apart have their best few candidates re-ranked
    with float64 distances, so near-ties are resolved exactly. On the GPU inside ``on_device('cuda')``
    (:func:`_knn_on`).
    """
    if np.iscomplexobj(query) or np.iscomplexobj(database):
        query = np.concatenate([query.real, query.imag], axis=1)
        database = np.concatenate([database.real, database.imag], axis=1)
    query = np.ascontiguousarray(query, dtype=np.float64)
    database = np.ascontiguousarray(database, dtype=np.float64)
    if current_device() != "cpu":
        return _knn_on(query, database, torch.device(current_device()), chunk_size=chunk_size)
    query_t = torch.from_numpy(query.astype(np.float32))
    database_t = torch.from_numpy(database.astype(np.float32))
    db_sq = (database_t**2).sum(dim=1)
    # float32 distances ||q||^2 + ||d||^2 - 2 q.d are off by far less than 1e-4 of (||q||^2 + max ||d||^2)
    tolerance = (1e-4 * ((query_t**2).sum(dim=1) + db_sq.max())).numpy()
    n_candidates = min(_RERANKED_CANDIDATES, database_t.shape[0])
    result = np.empty(query_t.shape[0], dtype=np.int64)
    with torch.no_grad():
        for start, stop, scores in _score_chunks(query_t, database_t, db_sq, chunk_size):
            scores_np = scores.numpy()
            # the best and second-best scores by two row minima (a third of torch.topk's time at these sizes): the
            # best entry of each row is set to +inf for the second pass and restored after it
            rows = np.arange(scores_np.shape[0])
            best = scores_np.argmin(axis=1)
            result[start:stop] = best
            if n_candidates < 2:
                continue
            best_value = scores_np[rows, best]
            scores_np[rows, best] = np.inf
            second_value = scores_np.min(axis=1)
            scores_np[rows, best] = best_value
            close = np.flatnonzero(second_value - best_value <= tolerance[start:stop])
            if len(close):
                candidates = scores[close].topk(n_candidates, dim=1, largest=False).indices.numpy()  # (c, n)
                close_rows = start + close
                exact = ((database[candidates] - query[close_rows, None, :]) ** 2).sum(axis=2)
                result[close_rows] = candidates[np.arange(len(close_rows)), exact.argmin(axis=1)]
    return result


def nearest_candidates(query: np.ndarray, database: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``count`` nearest rows of ``database`` (n_d, d) for each row of ``query`` (n_q, d) (real rows):
    indices (n_q, count) int64 and their squared Euclidean distances (n_q, count) float64, nearest first, by
    chunked float32 products like :func:`knn` (distances good to ~1e-6 of the rows' squared norms)."""
    count = min(count, database.shape[0])
    if current_device() != "cpu":
        indices, distances = _nearest_candidates_on(query, database, count, torch.device(current_device()))
        return indices.cpu().numpy(), distances.cpu().numpy()
    query_t = torch.from_numpy(np.ascontiguousarray(query, dtype=np.float32))
    database_t = torch.from_numpy(np.ascontiguousarray(database, dtype=np.float32))
    query_sq = (query_t**2).sum(dim=1)
    indices = np.empty((query_t.shape[0], count), dtype=np.int64)
    distances = np.empty((query_t.shape[0], count), dtype=np.float64)
    with torch.no_grad():
        for start, stop, scores in _score_chunks(query_t, database_t, (database_t**2).sum(dim=1)):
            best = scores.topk(count, dim=1, largest=False)
            indices[start:stop] = best.indices.numpy()
            distances[start:stop] = (best.values + query_sq[start:stop, None]).clamp_(min=0.0).numpy()
    return indices, distances


def sinkhorn_soft_map(
    query: np.ndarray,
    database: np.ndarray,
    *,
    epsilon: float = SINKHORN_EPSILON,
    iterations: int = SINKHORN_ITERATIONS,
    candidates: int = SINKHORN_CANDIDATES,
) -> scipy.sparse.csr_matrix:
    """A soft point map from the rows of ``query`` (n_q, d) to the rows of ``database`` (n_d, d): a sparse
    row-stochastic matrix P (n_q, n_d), P[i, j] the weight of database row j in the image of query row i.

    Entropic optimal transport with uniform marginals (the idea of Pai et al. 2021, "Fast Sinkhorn Filters"): the
    kernel ``exp(-|q_i - d_j|^2 / (epsilon * s))``, s the mean squared distance of a query row to its nearest
    database row, kept on each row's ``candidates`` nearest database rows, is scaled alternately to rows of mass
    1 / n_q and columns of mass 1 / n_d for ``iterations`` rounds (log domain), then each row is normalised to sum 1.
    Unlike a nearest-neighbour map, which piles many queries onto a few database rows, the column scaling spreads
    the images over the database, so functional maps fitted to them are not pulled towards those rows. Rows of a
    query that exactly hits the database (s = 0) get their nearest neighbour alone. On the GPU inside
    ``on_device('cuda')`` (:func:`_sinkhorn_on`)."""
    if current_device() != "cpu":
        return _sinkhorn_on(query, database, torch.device(current_device()), epsilon=epsilon, iterations=iterations,
                            candidates=candidates)
    indices, distances = nearest_candidates(query, database, candidates)
    n_query, n_database = query.shape[0], database.shape[0]
    scale = float(distances[:, 0].mean())
    if not scale > 0:
        return scipy.sparse.csr_matrix((np.ones(n_query), (np.arange(n_query), indices[:, 0])),
                                       shape=(n_query, n_database))
    log_kernel = -(distances - distances[:, :1]) / (epsilon * scale)  # (n_q, m); a row's shift is absorbed by f
    flat = indices.ravel()
    by_column = np.argsort(flat.astype(np.int16) if n_database <= 2**15 else flat, kind="stable")  # int16: radix sort
    columns_sorted = flat[by_column]
    starts = np.flatnonzero(np.r_[True, np.diff(columns_sorted) > 0])
    present = columns_sorted[starts]
    log_row_mass, log_column_mass = -np.log(n_query), -np.log(n_database)
    f = np.zeros(n_query)
    g = np.zeros(n_database)
    for _ in range(iterations):
        f = log_row_mass - _logsumexp_rows(log_kernel + g[indices])
        scores = (log_kernel + f[:, None]).ravel()[by_column]
        peak = np.maximum.reduceat(scores, starts)
        sums = np.add.reduceat(np.exp(scores - np.repeat(peak, np.diff(np.r_[starts, len(scores)]))), starts)
        g[present] = log_column_mass - (peak + np.log(sums))
    weights = log_kernel + g[indices]
    weights = np.exp(weights - weights.max(axis=1, keepdims=True))
    weights /= weights.sum(axis=1, keepdims=True)
    return scipy.sparse.csr_matrix((weights.ravel(), indices.ravel(), np.arange(0, weights.size + 1, weights.shape[1])),
                                   shape=(n_query, n_database))


def _device_chunks(n_query: int, n_database: int, chunk_size: int | None) -> tuple[range, int]:
    """(chunk starts, chunk size) over ``n_query`` queries for the device searches (about _DEVICE_CHUNK_SCORES scores
    a chunk unless ``chunk_size`` is given)."""
    size = chunk_size or max(1, _DEVICE_CHUNK_SCORES // max(n_database, 1))
    return range(0, n_query, size), size


def _knn_on(query: np.ndarray, database: np.ndarray, device: torch.device, *, chunk_size: int | None = None) -> np.ndarray:
    """:func:`knn` of real float64 rows query (n_q, d) against database (n_d, d) as torch operations on ``device``:
    float32 scores, the best few of a near-tie re-ranked by float64 distances; (n_q,) int64 indices."""
    with torch.no_grad():
        query64 = torch.from_numpy(query).to(device)
        database64 = torch.from_numpy(database).to(device)
        query32, database32 = query64.float(), database64.float()
        db_sq = (database32**2).sum(dim=1)
        tolerance = 1e-4 * ((query32**2).sum(dim=1) + db_sq.max())
        n_candidates = min(_RERANKED_CANDIDATES, database.shape[0])
        result = torch.empty(query.shape[0], dtype=torch.int64, device=device)
        starts, size = _device_chunks(query.shape[0], database.shape[0], chunk_size)
        for start in starts:
            stop = min(start + size, query.shape[0])
            scores = torch.addmm(db_sq[None, :], query32[start:stop], database32.T, alpha=-2.0)
            best = scores.topk(n_candidates, dim=1, largest=False)
            result[start:stop] = best.indices[:, 0]
            if n_candidates < 2:
                continue
            close = torch.nonzero(best.values[:, 1] - best.values[:, 0] <= tolerance[start:stop]).flatten()
            if len(close):
                candidates = best.indices[close]  # (c, n)
                exact = ((database64[candidates] - query64[start + close, None, :]) ** 2).sum(dim=2)
                result[start + close] = candidates.gather(1, exact.argmin(dim=1, keepdim=True)).flatten()
        return result.cpu().numpy()


def _nearest_candidates_on(query: np.ndarray, database: np.ndarray, count: int,
                           device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`nearest_candidates` as torch operations on ``device``: indices (n_q, count) int64 and squared
    distances (n_q, count) float64, tensors on ``device``."""
    with torch.no_grad():
        query_t = torch.from_numpy(np.ascontiguousarray(query, dtype=np.float32)).to(device)
        database_t = torch.from_numpy(np.ascontiguousarray(database, dtype=np.float32)).to(device)
        query_sq, db_sq = (query_t**2).sum(dim=1), (database_t**2).sum(dim=1)
        indices = torch.empty((query_t.shape[0], count), dtype=torch.int64, device=device)
        distances = torch.empty((query_t.shape[0], count), dtype=torch.float64, device=device)
        starts, size = _device_chunks(query_t.shape[0], database_t.shape[0], None)
        for start in starts:
            stop = min(start + size, query_t.shape[0])
            scores = torch.addmm(db_sq[None, :], query_t[start:stop], database_t.T, alpha=-2.0)
            best = scores.topk(count, dim=1, largest=False)
            indices[start:stop] = best.indices
            distances[start:stop] = (best.values + query_sq[start:stop, None]).clamp_(min=0.0).double()
        return indices, distances


def _sinkhorn_on(query: np.ndarray, database: np.ndarray, device: torch.device, *, epsilon: float, iterations: int,
                 candidates: int) -> scipy.sparse.csr_matrix:
    """:func:`sinkhorn_soft_map` as torch operations on ``device`` (the column sums by scatter operations instead
    of sorted runs); the same sparse (n_q, n_d) row-stochastic matrix, in scipy's CSR on the CPU."""
    n_query, n_database = query.shape[0], database.shape[0]
    with torch.no_grad():
        indices, distances = _nearest_candidates_on(query, database, min(candidates, n_database), device)
        scale = float(distances[:, 0].mean())
        if not scale > 0:
            nearest = indices[:, 0].cpu().numpy()
            return scipy.sparse.csr_matrix((np.ones(n_query), (np.arange(n_query), nearest)),
                                           shape=(n_query, n_database))
        log_kernel = -(distances - distances[:, :1]) / (epsilon * scale)  # (n_q, m)
        flat = indices.reshape(-1)
        log_row_mass, log_column_mass = -float(np.log(n_query)), -float(np.log(n_database))
        f = torch.zeros(n_query, dtype=torch.float64, device=device)
        g = torch.zeros(n_database, dtype=torch.float64, device=device)
        for _ in range(iterations):
            f = log_row_mass - torch.logsumexp(log_kernel + g[indices], dim=1)
            scores = (log_kernel + f[:, None]).reshape(-1)
            peak = torch.full((n_database,), -torch.inf, dtype=torch.float64, device=device)
            peak.scatter_reduce_(0, flat, scores, reduce="amax")
            sums = torch.zeros(n_database, dtype=torch.float64, device=device)
            sums.index_add_(0, flat, torch.exp(scores - peak[flat]))
            present = sums > 0
            g = torch.where(present, log_column_mass - (peak + torch.log(torch.where(present, sums, 1.0))), g)
        weights = log_kernel + g[indices]
        weights = torch.exp(weights - weights.max(dim=1, keepdim=True).values)
        weights /= weights.sum(dim=1, keepdim=True)
        weights, indices = weights.cpu().numpy(), indices.cpu().numpy()
    return scipy.sparse.csr_matrix((weights.ravel(), indices.ravel(), np.arange(0, weights.size + 1, weights.shape[1])),
                                   shape=(n_query, n_database))


def rows_normalised(matrix: scipy.sparse.csr_matrix) -> scipy.sparse.csr_matrix:
    """``matrix`` (n, m) with every non-empty row scaled to sum 1."""
    sums = np.asarray(matrix.sum(axis=1)).ravel()
    return scipy.sparse.diags(1.0 / np.where(sums > 0, sums, 1.0)) @ matrix


def _logsumexp_rows(values: np.ndarray) -> np.ndarray:
    """log(sum(exp(values), axis=1)) of (n, m) values, computed stably: (n,)."""
    peak = values.max(axis=1)
    return peak + np.log(np.exp(values - peak[:, None]).sum(axis=1))


def unit_mean_norm(rows: np.ndarray) -> np.ndarray:
    """``rows`` (n, d) divided by their mean Euclidean row norm."""
    return rows / max(float(np.linalg.norm(rows, axis=1).mean()), 1e-30)


def swapped_features(features: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray] | None:
    """(F_T, F_S) for (F_S, F_T): the features of the other direction (None stays None)."""
    return None if features is None else (features[1], features[0])


def join_features(query, database, features_query, features_database, weight):
    """A nearest-neighbour problem, query (n_q, k) against database (n_d, k) spectral rows, with per-vertex features
    (n_q, d) / (n_d, d) (scaled to unit mean norm) joined: ``[query / s, w F_q]`` against ``[database / s, w F_d]``,
    s the mean row norm of the database, so that w weighs the features against the spectral embedding."""
    scale = max(float(np.linalg.norm(database, axis=1).mean()), 1e-30)

    def joined(spectral, features):  # written in place: no temporaries of the scaled halves
        rows = np.empty((len(spectral), spectral.shape[1] + features.shape[1]))
        np.divide(spectral, scale, out=rows[:, : spectral.shape[1]])
        np.multiply(features, weight, out=rows[:, spectral.shape[1]:])
        return rows

    return joined(query, features_query), joined(database, features_database)
