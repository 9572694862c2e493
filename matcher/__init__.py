"""CorrView matcher library: dense correspondence between two triangle meshes (no Qt in here).

Main entry points: :func:`match` (two meshes in, a :class:`Correspondence` out), :func:`load_mesh`,
and the correspondence file readers/writers in :mod:`matcher.correspondence_io`. See docs/architecture.md
for the module map, and the conventions on map directions and vertex numbering.
"""
__version__ = "0.1.0"

from matcher.mesh import Mesh, MeshError, load_mesh  # noqa: E402
from matcher.pipeline import Correspondence, MatchCancelled, MatchOptions, match  # noqa: E402

__all__ = ["__version__", "Mesh", "MeshError", "load_mesh", "match", "Correspondence", "MatchOptions", "MatchCancelled"]
