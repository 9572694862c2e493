"""MatchOptions: every knob of :func:`matcher.match`, validated on construction."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from matcher.geometry.operators import DEFAULT_K

DEVICES = ("auto", "cpu", "cuda")
"""The choices of ``MatchOptions.device`` (those of :data:`matcher.spectral.nearest.DEVICES`)."""


@dataclass(frozen=True)
class MatchOptions:
    """Every knob of :func:`match`; pass them as keyword arguments to ``match``. None picks what suits the feature
    source and the preset (:mod:`matcher.pipeline.plan`); the values named ``tuning.x`` are fields of
    :class:`matcher.pipeline.tuning.Tuning` (their reasons and measurements are there).

    features: 'learned' (bundled DiffusionNet weights; falls back to 'descriptors' with a warning when they
        cannot be loaded) or 'descriptors' (WKS).
    recovery: 'cq' (orientation-aware, C and Q together) or 'c' (nearest neighbours of C only).
    refine: run ZoomOut up to ``refine_k`` eigenfunctions (None: DEFAULT_K (128) for learned features,
        tuning.descriptor_refine_k (60) for WKS).
    adapt_steps: test-time adaptation steps of the learned features on this pair (0 = off).
    k: Laplace-Beltrami eigenpairs computed per mesh. k_init: size of the initial C (None: tuning.learned_k_init (40)
        for learned features, tuning.descriptor_k_init (30) for WKS; never more than k). k_conn: size of Q.
    mu: weight of the commutativity (resolvent) regulariser of C and Q; None: the values the bundled network was
        trained with (its config's fmap_mu and complex_fmap_mu) for learned features, tuning.descriptor_mu for WKS.
    q_weight: weight of the Q (orientation) term in the point-map recovery and the refinement; None:
        tuning.learned_q_weight (0.3) for learned features, tuning.descriptor_q_weight (0.1) for WKS (whose C carries
        orientation operator terms of its own).
    feature_weight: weight of the per-vertex features beside the spectral embedding in ZoomOut's nearest-neighbour
        queries (0 = the spectral embedding alone). None: 2 for WKS (tuning.descriptor_feature_weights); for learned
        features ZoomOut runs once per weight of tuning.learned_feature_weights (0 and 2) and keeps the maps with the
        lower round-trip inconsistency (~0.5 s more per 5k pair); the result's options say which.
    compare_c_only: also compute the C-only map (``Correspondence.c_only_source_to_target``).
    wks_check: with learned features, also match with WKS descriptors and keep the map with the lower round-trip
        inconsistency (:mod:`matcher.spectral.map_quality`; a note says when the WKS map is kept,
        ``Correspondence.feature_source`` names the features of the map kept and ``Correspondence.trace`` the
        candidates). Learned features fail on some shapes unlike their training shapes (TOSCA_r's david10) where
        WKS does not. Costs a WKS match, so it is skipped, with a note, when a mesh has more than
        tuning.large_mesh_vertices (20k) vertices. Off: the learned map alone.
    fuse: with the WKS check and refinement, also fuse the kept maps vertex by vertex with the other candidates of
        the pair where their round trips are clearly shorter (:func:`matcher.spectral.map_quality.fuse_by_round_trip`,
        tuning.fusion_margin) before ZoomOut's all-vertex iterations, finish both the fused and the unfused maps, and
        keep the fused ones only when their final round-trip inconsistency is lower (``options.fuse`` of the result
        says which was kept). Costs a second set of all-vertex iterations (0.35-0.65 s per 5k pair).
    fast: the fast preset: one candidate (feature weight tuning.fast_feature_weight), no WKS check (and so no
        fusion), ZoomOut in steps of tuning.fast_zoomout_step and tuning.fast_all_vertex_iterations all-vertex
        iteration (``feature_weight``, ``all_vertex_iterations`` and ``zoomout_step`` named beside it win). ~3x
        faster; a learned map whose round-trip inconsistency is above tuning.fast_fallback_above is made again
        without the preset (a note says so), so pairs unlike the training shapes get the default's safeguards.
    all_vertex_iterations: how many of ZoomOut's all-vertex iterations finish the maps
        (:func:`matcher.refine.zoomout.refine_on_all_vertices`, ~0.1 s each per 5k pair); None:
        tuning.all_vertex_iterations (3), or 1 when a mesh has more than tuning.large_mesh_vertices vertices.
    zoomout_step: how many eigenfunctions ZoomOut adds per size; None: tuning.zoomout_step (10), or
        tuning.fast_zoomout_step (20) in the fast preset.
    soft_maps: ZoomOut's sampled stage fits C to soft maps (:func:`matcher.spectral.nearest.sinkhorn_soft_map`)
        instead of nearest neighbours, in the learned candidate whose queries carry the features
        (tuning.learned_soft_maps); off: hard maps everywhere. ~0.1 s more per 5k match.
    weights: path of a DiffusionNet weights file (``train ... --export --export-path P`` writes one, with its
        ``.json`` config and ``.sha256`` beside it) to use instead of the bundled weights. Unlike the bundled
        weights, an explicitly named file that cannot be loaded is an error (``WeightsUnavailable``), not a
        fallback to WKS.
    device: where DiffusionNet, the nearest-neighbour queries and the soft maps run: 'cpu', 'cuda' (a CUDA GPU seen
        by torch; :class:`matcher.spectral.nearest.DeviceUnavailable`, a ValueError, when there is none) or 'auto'
        (CUDA when ``torch.cuda.is_available()``, else the CPU). The CPU's maps are the reference ones; on CUDA the
        float arithmetic differs in the last bits, which can move a few vertices' matches at near-ties. The result's
        ``options.device`` names the device that ran ('cpu' or 'cuda').
    """

    features: str = "learned"
    recovery: str = "cq"
    refine: bool = True
    adapt_steps: int = 0
    k: int = DEFAULT_K
    k_init: int | None = None
    k_conn: int = 20
    refine_k: int | None = None
    mu: float | None = None
    q_weight: float | None = None
    feature_weight: float | None = None
    compare_c_only: bool = False
    wks_check: bool = True
    fuse: bool = True
    fast: bool = False
    all_vertex_iterations: int | None = None
    weights: str | None = None
    soft_maps: bool = True
    zoomout_step: int | None = None
    device: str = "auto"

    def __post_init__(self):
        if self.device not in DEVICES:
            raise ValueError(f"device must be one of {', '.join(DEVICES)}, not {self.device!r}")
        if self.features not in ("learned", "descriptors"):
            raise ValueError(f"features must be 'learned' or 'descriptors', not {self.features!r}")
        if self.recovery not in ("cq", "c"):
            raise ValueError(f"recovery must be 'cq' or 'c', not {self.recovery!r}")
        if self.adapt_steps < 0:
            raise ValueError(f"adapt_steps must be >= 0, not {self.adapt_steps}")
        if not (2 <= self.k and 2 <= self.k_conn and all(size is None or 2 <= size for size in (self.k_init, self.refine_k))):
            raise ValueError("need k, k_init, k_conn and refine_k >= 2")
        if self.zoomout_step is not None and self.zoomout_step < 1:
            raise ValueError(f"zoomout_step must be >= 1, not {self.zoomout_step}")
        if self.all_vertex_iterations is not None and self.all_vertex_iterations < 0:
            raise ValueError(f"all_vertex_iterations must be >= 0, not {self.all_vertex_iterations}")
        if self.feature_weight is not None and not self.feature_weight >= 0:
            raise ValueError(f"feature_weight must be >= 0, not {self.feature_weight}")
        if self.k_init is not None and self.k_init > self.k:
            raise ValueError(f"k_init ({self.k_init}) cannot exceed k ({self.k})")

    @classmethod
    def from_kwargs(cls, **options) -> "MatchOptions":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise TypeError(f"unknown match option(s): {', '.join(unknown)} (known: {', '.join(sorted(known))})")
        return cls(**options)
