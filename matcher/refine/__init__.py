"""Refinement of point maps: ZoomOut on evenly spread samples, then on all vertices (:mod:`matcher.refine.zoomout`);
the deformation-aware refinement of maps still unreliable after it (:mod:`matcher.refine.deformable`)."""
