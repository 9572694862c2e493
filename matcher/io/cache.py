"""On-disk cache of per-mesh arrays (loaded meshes, spectral operators, learned features, geodesic rows).

Entries live in ``<user cache dir>/corrview/v<CACHE_VERSION>/<namespace>/<key>.npz``; the root can be moved
with the environment variable ``CORRVIEW_CACHE`` (``CORRVIEW_CACHE=off`` disables caching). Keys are SHA-256
digests of the mesh content and of the parameters, so an edited mesh never hits a stale entry. Writes go to a
temporary file in the same folder followed by ``os.replace``, which is atomic: two processes computing the same
entry at once both succeed and a reader never sees a half-written file. A corrupt entry is treated as a miss.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

CACHE_VERSION = 1


def cache_root() -> Path | None:
    """The versioned cache folder, or None when caching is disabled (``CORRVIEW_CACHE=off``)."""
    configured = os.environ.get("CORRVIEW_CACHE")
    if configured and configured.lower() in ("off", "0", "none", "false"):
        return None
    if configured:
        base = Path(configured)
    else:
        import platformdirs

        base = Path(platformdirs.user_cache_dir("corrview"))
    return base / f"v{CACHE_VERSION}"


def content_key(*arrays: np.ndarray, **params) -> str:
    """SHA-256 hex digest of the arrays' dtype, shape and bytes plus the JSON of ``params``."""
    digest = hashlib.sha256()
    for array in arrays:
        array = np.ascontiguousarray(array)
        digest.update(str(array.dtype).encode())
        digest.update(str(array.shape).encode())
        digest.update(array.tobytes())
    digest.update(json.dumps(params, sort_keys=True, default=str).encode())
    return digest.hexdigest()


def load(namespace: str, key: str) -> dict[str, np.ndarray] | None:
    """The arrays stored under ``namespace/key``, or None on a miss (or when the entry cannot be read)."""
    root = cache_root()
    if root is None:
        return None
    path = root / namespace / f"{key}.npz"
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):
        return None


def contains(namespace: str, key: str) -> bool:
    """Whether an entry exists under ``namespace/key`` (without reading it; False when caching is disabled)."""
    root = cache_root()
    return root is not None and (root / namespace / f"{key}.npz").is_file()


def store(namespace: str, key: str, arrays: dict[str, np.ndarray]) -> None:
    """Store ``arrays`` under ``namespace/key`` atomically. Failing to write (read-only disk, full disk) is not
    an error for the caller: the cache is only an accelerator."""
    root = cache_root()
    if root is None:
        return
    folder = root / namespace
    try:
        folder.mkdir(parents=True, exist_ok=True)
        handle, temp_name = tempfile.mkstemp(dir=folder, suffix=".tmp")
        try:
            with os.fdopen(handle, "wb") as stream:
                np.savez(stream, **arrays)
            os.replace(temp_name, folder / f"{key}.npz")
        except BaseException:
            Path(temp_name).unlink(missing_ok=True)
            raise
    except OSError:
        pass
