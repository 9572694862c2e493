"""Refinement of point maps: ZoomOut on evenly spread samples, then on all vertices (:mod:`matcher.refine.zoomout`)."""
