"""Evenly spread vertex samples of a mesh, shared by ZoomOut's sampled stage, the round-trip score and the
extremity search."""
from __future__ import annotations

import numpy as np


def spread_samples(vertices: np.ndarray, n_samples: int) -> np.ndarray:
    """About ``n_samples`` vertex indices spread evenly over the surface, deterministic and O(n log n):
    one vertex (the lowest index) per occupied cell of a cubic grid whose cell size is bisected until the
    number of occupied cells is within 10 % of ``n_samples``. All vertices when n <= n_samples."""
    n = vertices.shape[0]
    if n_samples >= n:
        return np.arange(n)
    low, high = 0.0, float(np.ptp(vertices, axis=0).max()) or 1.0
    offset = vertices - vertices.min(axis=0)
    chosen = np.arange(n)
    for _ in range(30):
        size = 0.5 * (low + high)
        cells = np.floor(offset / size).astype(np.int64)
        # one integer per cell (x-major, like a lexicographic sort of the rows), so np.unique runs on 1-D keys
        span = cells.max(axis=0) + 1
        keys = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
        _, first = np.unique(keys, return_index=True)
        if len(first) > n_samples:
            low = size
        else:
            high = size
        chosen = np.sort(first)
        if abs(len(first) - n_samples) <= 0.1 * n_samples:
            break
    return chosen
