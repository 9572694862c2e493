"""How a match's maps were chosen: the candidates made and the decisions of the selection (``Correspondence.trace``).

Read it instead of parsing note strings: ``trace.candidates`` lists every candidate map made (features, feature
weight, soft maps, round-trip inconsistency, orientation agreement), ``trace.decisions`` each choice in order (the
feature-weight pick, the WKS orientation retry, the WKS check, the fusion with its safeguard, the fast preset's
fallback, the final orientation check), ``trace.kept`` the name of the candidate whose maps were returned.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Callable

FAST_FALLBACK_NOTE = "fast preset: matched again with the default settings"
WKS_KEPT_NOTE = "kept the WKS-descriptor map"  # how the note starts when the WKS check replaces the learned map
LANDMARKS_BROKEN_NOTE = "the map does not keep the landmarks"  # how the note starts when the returned maps break them
FLIP_NOTE = "the map may be broken or (partly) mirror-flipped"  # how the note starts when the orientation agreement is below 0
UNRELIABLE_NOTE = "this map is probably wrong in places"  # how the note starts when the confidence verdict says so

# Decision.step values
FEATURE_WEIGHT = "feature weight"  # the most consistent of one feature source's candidates (one per feature weight)
ORIENTATION_RETRY = "orientation retry"  # a WKS map that looked flipped, made again with stronger orientation terms
WKS_CHECK = "WKS check"  # the learned maps against the WKS maps
WKS_CHECK_SKIPPED = "WKS check skipped"  # large meshes keep the learned maps
FUSION = "fusion"  # the vertex-by-vertex fusion of the candidates, kept only when its finished maps are more consistent
FAST_FALLBACK = "fast fallback"  # the fast preset's map checked for self-consistency
ORIENTATION = "orientation"  # the returned maps' orientation agreement checked
CONFIDENCE = "confidence"  # the returned maps' confidence verdict (matcher.spectral.confidence)
SECOND_OPINION = "second opinion"  # an unreliable map against the learned maps with ZoomOut stopped early
EXTREMITIES = "extremities"  # an unreliable map against the maps made with the matched extremities as landmarks
DEFORMABLE = "deformable refinement"  # an unreliable map against itself refined with the shapes displaced onto each other
LANDMARKS = "landmarks"  # a choice between candidates by the landmark pairs, or the returned maps checked against them


@dataclass(frozen=True)
class CandidateRecord:
    """One candidate map pair as made: its name, features ('learned' or 'descriptors'), feature weight in ZoomOut's
    queries, whether ZoomOut fitted C to soft maps, its round-trip inconsistency (:mod:`matcher.spectral.map_quality`),
    and whether that was measured after ZoomOut's all-vertex iterations (``finished``) or before them (candidates
    are compared before; without refinement there are none). ``orientation``: the orientation agreement of its
    target -> source map, measured by ``measure`` when first read (it costs ~0.1 s on a 5k mesh, more than the
    selection needs; NaN without ``measure``)."""

    name: str
    features: str
    feature_weight: float
    soft_maps: bool
    inconsistency: float
    finished: bool = False
    measure: Callable[[], float] | None = field(default=None, repr=False, compare=False)

    @functools.cached_property
    def orientation(self) -> float:
        return float("nan") if self.measure is None else float(self.measure())


@dataclass(frozen=True)
class Decision:
    """One choice of the selection: its ``step`` (FEATURE_WEIGHT, ORIENTATION_RETRY, WKS_CHECK, WKS_CHECK_SKIPPED,
    FUSION, FAST_FALLBACK, SECOND_OPINION, EXTREMITIES, DEFORMABLE, ORIENTATION, CONFIDENCE or LANDMARKS), its
    ``outcome`` (the name of the candidate kept, or for FUSION 'kept', 'rejected' or 'unchanged', for FAST_FALLBACK
    'fell back' or 'kept', for ORIENTATION 'ok' or 'flipped?', for CONFIDENCE 'reliable' or 'unreliable', for
    LANDMARKS the candidate kept or, for the returned maps, 'kept' or 'broken'), why, and the note it added to
    ``Correspondence.warnings`` (None when it added none)."""

    step: str
    outcome: str
    reason: str
    note: str | None = None


@dataclass
class Trace:
    """The candidates made for a match and the decisions that picked its maps, in order (see the module docstring).
    ``kept``: the name of the candidate whose maps were returned (', fused' appended when the fusion was kept)."""

    candidates: list[CandidateRecord] = field(default_factory=list)
    decisions: list[Decision] = field(default_factory=list)
    kept: str = ""

    def decision(self, step: str) -> Decision | None:
        """The last decision of ``step``, or None when the match made none."""
        return next((decision for decision in reversed(self.decisions) if decision.step == step), None)

    def candidate(self, name: str) -> CandidateRecord | None:
        """The last candidate of that name, or None."""
        return next((record for record in reversed(self.candidates) if record.name == name), None)

    @property
    def wks_kept(self) -> bool:
        """Whether the WKS check replaced the learned maps by the WKS maps."""
        check = self.decision(WKS_CHECK)
        kept = None if check is None else self.candidate(check.outcome)
        return kept is not None and kept.features == "descriptors"

    @property
    def fused(self) -> bool:
        """Whether the fused maps were kept."""
        fusion = self.decision(FUSION)
        return fusion is not None and fusion.outcome == "kept"

    @property
    def fell_back(self) -> bool:
        """Whether the fast preset's map was made again with the default settings."""
        fallback = self.decision(FAST_FALLBACK)
        return fallback is not None and fallback.outcome == "fell back"

    @property
    def notes(self) -> list[str]:
        """The notes the decisions added to the warnings (the per-pair outcome notes: WKS map kept, fast fallback,
        possible flip, WKS check skipped)."""
        return [decision.note for decision in self.decisions if decision.note is not None]

    def lines(self) -> list[str]:
        """One line per candidate and per decision, for a tooltip or a log."""
        lines = [f"candidate {record.name}: round-trip inconsistency {record.inconsistency:.3f}, orientation "
                 f"agreement {record.orientation:+.2f}{' (finished)' if record.finished else ''}"
                 for record in self.candidates]
        lines += [f"{decision.step}: {decision.outcome} ({decision.reason})" for decision in self.decisions]
        if self.kept:
            lines.append(f"kept: {self.kept}")
        return lines
