"""The maps of the viewer's matches, kept in the matcher's disk cache (namespace :data:`NAMESPACE`), so that
``view SOURCE TARGET`` reopening a pair shows the map it was given before instead of matching it again.

An entry is keyed by both meshes' content (user vertices and faces, so an edited file never finds a stale map) and
the match options; matches made with landmarks are not kept (their maps belong with the landmark file). The entry
holds the two point maps, user numbering: ``source_to_target`` (n_S,) and ``target_to_source`` (n_T,) int64.
"""
from __future__ import annotations

import numpy as np

from matcher.io import cache

NAMESPACE = "viewer_maps"
VERSION = 1


def map_key(source, target, options: dict) -> str:
    """The cache key of a match of the meshes ``source`` -> ``target`` (loaded ``Mesh`` objects) with ``options``
    (``matcher.match`` keywords)."""
    return cache.content_key(source.input_vertices, source.input_faces, target.input_vertices, target.input_faces,
                             options=dict(options), version=VERSION)


def keeps(options: dict) -> bool:
    """Whether a match with these options is kept (not with landmarks)."""
    landmarks = options.get("landmarks")
    return landmarks is None or len(landmarks) == 0


def remember(correspondence, options: dict) -> None:
    """Keep the maps of a finished match made with ``options`` (nothing for a match with landmarks)."""
    if not keeps(options):
        return
    cache.store(NAMESPACE, map_key(correspondence.source, correspondence.target, options), {
        "source_to_target": np.asarray(correspondence.source_to_target, dtype=np.int64),
        "target_to_source": np.asarray(correspondence.target_to_source, dtype=np.int64)})


def recall(source, target, options: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """(source_to_target (n_S,), target_to_source (n_T,)) of an earlier match of this pair with these options, or
    None (none kept, caching off, or an entry that does not fit the meshes)."""
    if not keeps(options):
        return None
    stored = cache.load(NAMESPACE, map_key(source, target, options))
    if stored is None:
        return None
    try:
        forward, backward = stored["source_to_target"], stored["target_to_source"]
    except KeyError:
        return None
    n_source, n_target = len(source.input_vertices), len(target.input_vertices)
    fits = (forward.shape == (n_source,) and backward.shape == (n_target,) and forward.size and backward.size
            and 0 <= forward.min() and forward.max() < n_target and 0 <= backward.min() and backward.max() < n_source)
    return (forward.astype(np.int64), backward.astype(np.int64)) if fits else None
