"""The matcher pipeline: two meshes in, a dense correspondence out (:func:`match`).

It reads as the method: :mod:`~matcher.pipeline.options` (every knob, :class:`MatchOptions`),
:mod:`~matcher.pipeline.tuning` (every constant, :data:`TUNING`), :mod:`~matcher.pipeline.plan` (what will run, from
the options and the mesh sizes), :mod:`~matcher.pipeline.candidates` (candidate maps declared as data, and the code
that makes them), :mod:`~matcher.pipeline.selection` (which candidate is kept, fused or made again) and
:mod:`~matcher.pipeline.trace` (``Correspondence.trace``: how the maps were chosen). With learned features several
candidate maps are made (two feature weights in ZoomOut, the one with features fitting C to soft maps, and the WKS
check's WKS maps); the most consistent one is kept, and also fused vertex by vertex with the others before ZoomOut's
all-vertex iterations: the fused maps replace it when they end more consistent. The fast preset makes one candidate
without the WKS check, and falls back to all of the above when its map is not self-consistent.
"""
from matcher.pipeline.matching import match
from matcher.pipeline.operators import operators_for
from matcher.pipeline.options import MatchOptions
from matcher.pipeline.result import Correspondence, to_user_numbering
from matcher.pipeline.trace import FAST_FALLBACK_NOTE, FLIP_NOTE, WKS_KEPT_NOTE, CandidateRecord, Decision, Trace
from matcher.pipeline.tuning import TUNING, Tuning
from matcher.progress import MatchCancelled

__all__ = ["MatchOptions", "Correspondence", "MatchCancelled", "match", "operators_for", "to_user_numbering",
           "Tuning", "TUNING", "Trace", "CandidateRecord", "Decision", "WKS_KEPT_NOTE", "FLIP_NOTE",
           "FAST_FALLBACK_NOTE"]
