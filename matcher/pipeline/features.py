"""The per-vertex features of a pair: learned DiffusionNet features (bundled or named weights), or WKS descriptors."""
from __future__ import annotations

import warnings

import numpy as np

from matcher.geometry.mesh import Mesh
from matcher.geometry.operators import SpectralOperators
from matcher.pipeline.candidates import wks_features
from matcher.pipeline.context import RunContext
from matcher.pipeline.options import MatchOptions
from matcher.spectral.nearest import resolve_device


def pair_features(source_mesh: Mesh, ops_source: SpectralOperators, target_mesh: Mesh, ops_target: SpectralOperators,
                  opts: MatchOptions, ctx: RunContext):
    """``(feature source, (F_S (n_S, d), F_T (n_T, d)), network config or None)``: learned features when
    ``opts.features`` is 'learned' and the weights load (else, for the bundled weights, WKS descriptors with a
    warning and a note; named weights that cannot be loaded raise), with the network's config (its fmap_mu,
    complex_fmap_mu and fmap_ridge); WKS descriptors otherwise. The network runs on ``opts.device``
    (:func:`matcher.spectral.nearest.resolve_device`)."""
    if opts.features == "learned":
        try:
            from matcher.learning import learned

            extractor = learned.load_bundled_model(opts.weights or learned.DEFAULT_WEIGHTS,
                                                   device=resolve_device(opts.device))
        except Exception as error:  # missing torch weights, checksum mismatch, ...: tell, never silently
            if opts.weights:
                raise
            message = f"learned features unavailable ({error}); using WKS descriptors instead"
            warnings.warn(message, RuntimeWarning, stacklevel=4)
            ctx.notes.append(message)
        else:
            if opts.adapt_steps > 0:
                features_source, features_target = learned.adapt(
                    extractor, source_mesh.vertices, ops_source, target_mesh.vertices, ops_target,
                    steps=opts.adapt_steps, should_stop=ctx.should_stop,
                )
            else:
                features_source = extractor.features(source_mesh.vertices, ops_source)
                features_target = extractor.features(target_mesh.vertices, ops_target)
            features = (np.asarray(features_source, np.float64), np.asarray(features_target, np.float64))
            return "learned", features, dict(extractor.config)
    elif opts.adapt_steps > 0:
        ctx.notes.append("adapt_steps ignored: test-time adaptation needs learned features")
    return "descriptors", wks_features(ops_source, ops_target), None
