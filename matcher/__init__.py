"""CorrView matcher library: dense correspondence between two triangle meshes (no Qt in here).

Main entry points: :func:`match` (two meshes in, a :class:`Correspondence` out), :func:`load_mesh`,
and the correspondence file readers/writers in :mod:`matcher.io.correspondence_io`. See docs/architecture.md
for the module map, and the conventions on map directions and vertex numbering.

The names below are imported on first use, so ``import matcher`` (and loading a mesh) does not pay for
importing torch.
"""
import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "Mesh": "matcher.geometry.mesh",
    "MeshError": "matcher.geometry.mesh",
    "load_mesh": "matcher.geometry.mesh",
    "match": "matcher.pipeline",
    "Correspondence": "matcher.pipeline",
    "MatchOptions": "matcher.pipeline",
    "MatchCancelled": "matcher.progress",
}
__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'matcher' has no attribute {name!r}")
