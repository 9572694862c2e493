"""Extremities of a shape (head, hands, feet, paws, tail tips) and their matching between two shapes whose limbs differ
in length: what a map between a human and an ape, or between animals of different build, must respect.

:func:`find_extremities` takes the local maxima of the average geodesic distance over evenly spread samples.
:func:`match_extremities` pairs the extremities of two shapes under the *limb-length model*: the geodesic path between
two extremities runs down one limb, across the torso and up the other limb, so a change of each limb's length adds
the same offset to every distance from that limb's extremity, and a change of overall size scales them all:

    d_T(pi(a), pi(b)) ~ s * d_S(a, b) + delta_a + delta_b      for every pair of matched extremities a != b.

Every injective assignment ``pi`` of the extremities gets the least-squares residual of that model (free s and one
delta per extremity); the true assignment leaves a small one even when the arms of the target are the longer limbs.
A shape's left-right symmetry gives its mirrored assignment nearly the same residual, so the ranking tells limbs
apart (arm from leg, head from tail) but not their sides: :mod:`matcher.pipeline.matching` tries both as landmarks
and lets the orientation-aware maps decide. Distances are divided by sqrt(area), so both shapes are on one scale.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from matcher.geometry.geodesics import geodesic_distances, surface_area
from matcher.geometry.sampling import spread_samples

SAMPLES = 300          # evenly spread samples whose average geodesic distance is compared
RADIUS = 0.3           # an extremity has the largest average distance within this geodesic radius (x sqrt(area))
MOST = 7               # at most this many extremities per shape, those of largest average distance first
MATCHED = 6           # assignments pair this many extremities (fewer when a shape has fewer): head, tail, four limbs


@dataclass(frozen=True)
class Extremities:
    """The extremities of one mesh: ``vertices`` (E,) vertex ids, ``distances`` (E, E) their geodesic distances and
    ``spread`` (E,) their average geodesic distance to the whole surface, all divided by sqrt(area)."""

    vertices: np.ndarray
    distances: np.ndarray
    spread: np.ndarray


@dataclass(frozen=True)
class ExtremityMatch:
    """One assignment of extremities: ``pairs`` (p, 2) (source vertex, target vertex), the limb-length model's
    relative residual (RMS misfit over the mean target distance; lower is better), its ``scale`` s and ``offsets``
    (p,) delta per matched extremity (target limb minus scaled source limb, x sqrt(area))."""

    pairs: np.ndarray
    residual: float
    scale: float
    offsets: np.ndarray


def find_extremities(vertices: np.ndarray, faces: np.ndarray, *, samples: int = SAMPLES, radius: float = RADIUS,
                     most: int = MOST) -> Extremities:
    """The extremities of the mesh (vertices (n, 3), faces (m, 3)): among ~``samples`` evenly spread vertices, those
    whose average geodesic distance to the others is the largest within ``radius`` x sqrt(area) of them, at most
    ``most`` (largest average distance first). Heat-method geodesics from every sample (one factorisation)."""
    scale = np.sqrt(surface_area(vertices, faces))
    spread_ids = spread_samples(np.asarray(vertices, np.float64), min(samples, len(vertices)))
    distances = geodesic_distances(vertices, faces, spread_ids)[:, spread_ids] / scale   # (s, s)
    distances = 0.5 * (distances + distances.T)
    average = distances.mean(axis=1)
    is_peak = np.array([average[i] >= average[distances[i] < radius].max() for i in range(len(spread_ids))])
    peaks = np.flatnonzero(is_peak)
    peaks = peaks[np.argsort(-average[peaks], kind="stable")][:most]
    return Extremities(spread_ids[peaks], distances[np.ix_(peaks, peaks)], average[peaks])


def match_extremities(source: Extremities, target: Extremities, *, matched: int = MATCHED,
                      count: int | None = 8) -> list[ExtremityMatch]:
    """The ``count`` best (None: all) injective assignments of ``p = min(matched, E_S, E_T)`` source extremities to
    target extremities, ranked by the limb-length model's residual (module docstring), best first. Fewer than 3
    extremities on either side: an empty list (the model has no degrees of freedom left)."""
    p = min(matched, len(source.vertices), len(target.vertices))
    if p < 3:
        return []
    rows, columns = np.triu_indices(p, 1)
    target_orders = np.array(list(itertools.permutations(range(len(target.vertices)), p)))     # (P, p)
    target_distances = target.distances[target_orders[:, rows], target_orders[:, columns]]     # (P, pairs)
    found = []  # (residual, source subset, target order, scale and offsets)
    for chosen in itertools.combinations(range(len(source.vertices)), p):
        chosen = np.array(chosen)
        design = np.zeros((len(rows), p + 1))
        design[:, 0] = source.distances[chosen[rows], chosen[columns]]
        design[np.arange(len(rows)), 1 + rows] = 1.0
        design[np.arange(len(rows)), 1 + columns] = 1.0
        solution = np.linalg.pinv(design) @ target_distances.T                                 # (p + 1, P)
        misfit = design @ solution - target_distances.T
        residuals = np.sqrt((misfit**2).mean(axis=0)) / target_distances.mean(axis=1)
        best = np.argsort(residuals, kind="stable")[:count]
        found.extend((float(residuals[order]), chosen, target_orders[order], solution[:, order]) for order in best)
    found.sort(key=lambda item: item[0])
    return [ExtremityMatch(np.stack([source.vertices[chosen], target.vertices[order]], axis=1), residual,
                           float(fit[0]), fit[1:].copy()) for residual, chosen, order, fit in found[:count]]
