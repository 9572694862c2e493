"""Remeshing of training shapes with a sampling density that changes over the surface.

FAUST_a and SCAPE_a (the benchmarks' "anisotropic" remeshings) are sampled unevenly: on a FAUST_a mesh
the triangles of one part of the body are about 3.6 times larger (median area) than the rest, while
FAUST_r and SMAL_r meshes are sampled about evenly. :func:`density_varied_remesh` makes such meshes out
of a training shape, so that the feature extractor can be trained (``augment_remesh`` in the training
config) and settings tuned (``benchmarks/make_density_tuning_set.py``) on meshings like those without
touching the test sets.

The construction: the input's vertices on one side of a plane of random direction stay as they are (the
"fine" part, the input's own sampling) and the rest of the surface is remeshed isotropically at an edge
length 1.6-2.4 times the input's median edge (Botsch-Kobbelt remeshing from gpytoolbox, with the fine
part's vertices held as fixed features and new vertices projected onto the input surface), so its
triangles are 2.5-6 times larger. Remeshing the whole shape uniformly instead changed its low
Laplace-Beltrami spectrum (FAUST_r tr_reg_004 at 6.5k vertices: third eigenvalue 8.35 -> 9.81) and gave
the unsupervised loss of the base model (the one the shipped weights were fine-tuned from) between a shape
and its remeshing 24-68, against 1.8 between a FAUST_r test shape and its FAUST_a version; the partial
remeshing gives 0.8-3.5.

With ``fine_edge_factor`` (:data:`FAUST_A_LIKE`, the training config's ``augment_remesh_style="full"``) the
whole surface is first remeshed evenly, as FAUST_a's fine part is. Fine-tuning with it (docs/benchmarks.md,
tried and not kept) made the tuning sets worse and did not help its own style of meshing; it stays an option.

gpytoolbox is an optional dependency (the ``train`` extra): importing this module works without it,
calling :func:`density_varied_remesh` raises :class:`RemeshUnavailable`.
"""
from __future__ import annotations

import numpy as np

from matcher.geometry.operators import unique_edges

FAUST_A_LIKE = {"coarse_fraction": (0.35, 0.6), "coarse_edge_factor": (1.9, 2.4), "fine_edge_factor": (0.7, 0.85)}
"""Settings of :func:`density_varied_remesh` whose meshings resemble FAUST_a's: measured on FAUST_a's test meshes
(normalised to unit area), the triangles of 45-54 % of the area have an edge of ~0.027-0.031 and the rest a
nearly even ~0.0104 (FAUST_r: a median edge of ~0.0135, unevenly sampled, triangle areas spread ~25x between
their 5th and 95th percentiles). These give ~0.011 and ~0.029 on ~48 % of the area from FAUST_r shapes."""

REMESH_STYLES = {"partial": {}, "full": FAUST_A_LIKE}
"""Named settings of :func:`density_varied_remesh` (the training config's ``augment_remesh_style``, the tuning-set
script's ``--style``): "partial" keeps the shape's own vertices outside the coarse region (the shipped model's), "full"
remeshes the whole surface evenly first, like FAUST_a's meshes."""


class RemeshUnavailable(RuntimeError):
    """gpytoolbox, which the remeshing needs, is not installed."""


def density_varied_remesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    rng: np.random.Generator,
    *,
    coarse_fraction: tuple[float, float] = (0.15, 0.5),
    coarse_edge_factor: tuple[float, float] = (1.6, 2.4),
    fine_edge_factor: tuple[float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """A new meshing of the surface (vertices ``(n, 3)`` float, faces ``(m, 3)`` int), coarser in one region.

    coarse_fraction: range of the share of the vertices in the coarse region (those highest along a
    direction drawn from `rng`); coarse_edge_factor: range of the coarse region's edge length as a multiple
    of the input's median edge length (both drawn from `rng`). fine_edge_factor: None keeps the input's own
    vertices outside the coarse region; a range remeshes the whole surface isotropically first, at an edge
    length drawn from it (times the input's median edge), so that the fine part is evenly sampled too
    (:data:`FAUST_A_LIKE`). Returns ``(vertices (n', 3) float64, faces (m', 3) int64)`` in a numbering of
    its own; every vertex lies on the input surface and faces keep the input's orientation.
    """
    try:
        import gpytoolbox
    except ImportError:
        raise RemeshUnavailable("remeshing needs gpytoolbox (pip install -e '.[train]')") from None
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int32)
    share = float(rng.uniform(*coarse_fraction))
    factor = float(rng.uniform(*coarse_edge_factor))
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    edges = unique_edges(faces)
    median_edge = float(np.median(np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)))
    if fine_edge_factor is not None:
        fine = float(rng.uniform(*fine_edge_factor))
        vertices, faces = gpytoolbox.remesh_botsch(vertices, faces, 10, fine * median_edge, True)
        vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        faces = np.ascontiguousarray(faces, dtype=np.int32)
    height = vertices @ direction
    fixed = np.flatnonzero(height < np.quantile(height, 1.0 - share)).astype(np.int32)
    new_vertices, new_faces = gpytoolbox.remesh_botsch(vertices, faces, 10, factor * median_edge, True,
                                                       feature=fixed)
    return np.asarray(new_vertices, dtype=np.float64), np.asarray(new_faces, dtype=np.int64)
