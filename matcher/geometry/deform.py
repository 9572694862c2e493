"""Smooth non-isometric deformations of a mesh's vertices (same vertex order, same faces), for training augmentation.

:func:`regional_scaling` scales a few regions of the surface differently and anisotropically (a torso made wider, a
limb longer, a head smaller), blending the regions' scalings smoothly, so that geodesic distances change by
different factors in different places: what separates two animals of different build, or a human from an ape, and
what a near-isometric training set never shows. It is deliberately not the radial stretch of the non-isometric
tuning proxies (:func:`matcher.benchmark.proxies.stretched`), so that those proxies stay a check of generalisation
rather than of the augmentation itself.
"""
from __future__ import annotations

import numpy as np

from matcher.geometry.triangles import face_normals

REGIONS = (4, 8)           # how many regions get their own scaling (drawn in this range, inclusive)
SCALE_RANGE = (0.5, 2.0)   # per-region scale factors along each of three random orthogonal axes
REGION_WIDTH = 0.12        # Gaussian width of a region, as a fraction of the bounding-box diagonal


def regional_scaling(vertices: np.ndarray, rng: np.random.Generator, faces: np.ndarray | None = None) -> np.ndarray:
    """``vertices`` (n, 3) deformed: R region centres are drawn among the vertices (R in REGIONS), each with its
    own linear map ``A_r`` (a random rotation's three axes scaled by factors in SCALE_RANGE); every vertex ``x`` is
    moved by the blend ``x' = c + sum_r w_r(x) A_r (x - c)`` (c the centroid, ``w_r`` normalised Gaussian weights of
    the distance to centre r, width REGION_WIDTH x the bounding-box diagonal). With ``faces`` (m, 3), a deformation
    that would turn a triangle over (possible where strongly different regions meet on a small shape) is damped
    towards the identity, halving the displacement until no triangle turns over. Returns (n, 3) float64."""
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 4:
        raise ValueError(f"vertices must be (n >= 4, 3), not {vertices.shape}")
    centroid = vertices.mean(axis=0)
    centred = vertices - centroid
    diagonal = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    count = int(rng.integers(REGIONS[0], REGIONS[1] + 1))
    centres = centred[rng.choice(len(vertices), size=count, replace=False)]           # (R, 3)
    squared = ((centred[:, None, :] - centres[None]) ** 2).sum(axis=2)                # (n, R)
    logits = -squared / (2.0 * (REGION_WIDTH * diagonal) ** 2)
    weights = np.exp(logits - logits.max(axis=1, keepdims=True))
    weights /= weights.sum(axis=1, keepdims=True)
    maps = np.empty((count, 3, 3))
    for region in range(count):
        rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        maps[region] = rotation @ np.diag(rng.uniform(*SCALE_RANGE, size=3)) @ rotation.T
    displacement = np.einsum("nr,rij,nj->ni", weights, maps, centred) - centred
    if faces is not None:
        faces = np.asarray(faces, dtype=np.int64)
        before = face_normals(centred, faces)
        for _ in range(8):
            if (np.einsum("ij,ij->i", before, face_normals(centred + displacement, faces)) > 0).all():
                break
            displacement = 0.5 * displacement
        else:
            displacement = np.zeros_like(displacement)
    return centroid + centred + displacement
