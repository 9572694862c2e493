"""Unsupervised quality of point maps: how far a round trip S -> T -> S lands from its start (RoundTripScore), and
whether a map keeps or reverses orientation (orientation_agreement, at the end).

A correct dense correspondence is (close to) a bijection, so ``p2p_TS[p2p_ST[i]]`` comes back to i or next to it;
maps that went wrong somewhere (a limb sent to the wrong limb, a body half flipped) do not compose back to the
identity there. Distances are measured in the biharmonic-like spectral embedding ``evecs[:, 1:k] / evals[1:k]``
(Lipman et al. 2010 use the squares of the eigenvalues; the first power keeps more detail), which needs no geodesic
solve and is invariant under isometries, and are divided by the mean pairwise distance of the samples so the
number does not depend on the mesh's size or resolution.

A map can be consistent and still wrong (both directions agreeing on the same mistake), so the score is meant for
choosing between candidate maps of one pair, as ``matcher.pipeline`` does (the learned and the WKS map, learned maps
with and without features in ZoomOut, a WKS map and its orientation retry), and, vertex by vertex, for fusing the
candidates (fuse_by_round_trip). Between the learned and the WKS map, on 24 FAUST_r and 24 SMAL_r training pairs the learned maps scored 0.02-0.05 and 0.04-0.23, the WKS maps
0.03-0.90 and 0.10-1.77, and on every pair the map with the lower score had the lower error.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.distance import pdist

from matcher.geometry.operators import SpectralOperators
from matcher.geometry.sampling import spread_samples

EMBEDDING_SIZE = 60
N_SAMPLES = 300


def spectral_embedding(ops: SpectralOperators, rows: np.ndarray, k: int = EMBEDDING_SIZE) -> np.ndarray:
    """(len(rows), k-1) embedding rows ``evecs[i, 1:k] / evals[1:k]`` of the vertices ``rows`` (the constant
    eigenfunction dropped)."""
    k = min(k, ops.k)
    return ops.evecs[rows, 1:k] / np.maximum(ops.evals[1:k], 1e-12)


class _SampledSide:
    """One mesh's part of the score: its samples, their embedding rows and mean pairwise distance, computed once."""

    def __init__(self, ops: SpectralOperators, vertices: np.ndarray, n_samples: int):
        self.ops = ops
        self.samples = spread_samples(vertices, n_samples)
        self.points = spectral_embedding(ops, self.samples)
        # mean over all n^2 ordered pairs (the zero diagonal included) of the samples' distances
        self.spread = float(2.0 * pdist(self.points).sum() / max(len(self.samples), 1) ** 2)

    def inconsistency(self, round_trip: np.ndarray) -> float:
        """Mean distance between each sample and where the round trip (n,) (a vertex of this mesh for each vertex)
        takes it, divided by the samples' mean pairwise distance."""
        moved = np.linalg.norm(self.points - spectral_embedding(self.ops, round_trip[self.samples]), axis=1).mean()
        return float(moved / max(self.spread, 1e-300))


class RoundTripScore:
    """Round-trip inconsistency of candidate map pairs between two meshes (internal numbering). The samples, their
    embedding and their spread are computed once here, so scoring another pair of maps costs two small gathers.

    ``score(p2p_ST (n_S,), p2p_TS (n_T,))``: the S -> T -> S score on ~``n_samples`` evenly spread vertices of S
    plus the T -> S -> T score on those of T (``vertices_*`` (n, 3) only pick the samples). 0 for a bijection;
    lower is better.
    """

    def __init__(
        self,
        ops_source: SpectralOperators,
        ops_target: SpectralOperators,
        *,
        vertices_source: np.ndarray,
        vertices_target: np.ndarray,
        n_samples: int = N_SAMPLES,
    ):
        self._source = _SampledSide(ops_source, vertices_source, n_samples)
        self._target = _SampledSide(ops_target, vertices_target, n_samples)

    def __call__(self, p2p_ST: np.ndarray, p2p_TS: np.ndarray) -> float:
        return self._source.inconsistency(p2p_TS[p2p_ST]) + self._target.inconsistency(p2p_ST[p2p_TS])



def fuse_by_round_trip(
    candidates: list[tuple[np.ndarray, np.ndarray]],
    ops_source: SpectralOperators,
    ops_target: SpectralOperators,
    *,
    margin: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """One map pair from several candidate map pairs of the same two meshes, chosen vertex by vertex.

    ``candidates``: ``(p2p_ST (n_S,), p2p_TS (n_T,))`` pairs (internal numbering), the best one overall first.
    Each target vertex y takes ``p2p_TS[y]`` from the candidate whose round trip ``p2p_ST[p2p_TS[y]]`` lands
    closest to y (distance in :func:`spectral_embedding`), and each source vertex likewise; a candidate other than
    the first wins a vertex only where its round trip is shorter than the first's by more than ``margin`` times
    the first's mean round-trip distance on that mesh, so the best map is kept wherever the others are not
    clearly more consistent. Returns the fused ``(p2p_ST, p2p_TS)``; the first candidate's when it is alone.
    Candidates usually agree nearly everywhere and each goes wrong or imprecise in its own places (the learned
    map on one body part, the WKS map on another), which a round trip exposes there and not elsewhere.
    """
    if len(candidates) < 2:
        return candidates[0]
    fused = []
    for ops, forward, backward in ((ops_source, 0, 1), (ops_target, 1, 0)):
        embedding = spectral_embedding(ops, np.arange(ops.n_vertices))
        distances = np.stack([
            np.linalg.norm(embedding - embedding[candidate[backward][candidate[forward]]], axis=1)
            for candidate in candidates
        ])  # (n_candidates, n)
        distances[1:] += margin * distances[0].mean()
        choice = distances.argmin(axis=0)
        fused.append(np.stack([candidate[forward] for candidate in candidates])[choice, np.arange(ops.n_vertices)])
    return fused[0], fused[1]


# ------------------------------------------------------------------------------------------ orientation

ORIENTATION_FUNCTIONS = 8  # eigenfunctions 1..7 of the source (the constant one carries no orientation)
ORIENTATION_SMOOTHING_K = 40


def _triple_products(ops: SpectralOperators, functions: np.ndarray) -> np.ndarray:
    """Triple products ``T[h, a, b] = sum_v mass_v f_h(v) <n x grad f_a, grad f_b>(v)`` (d, d, d) of functions (n, d):
    the integral of the 2-form ``f_h df_a ^ df_b`` over the surface."""
    gradients = ops.gradient_fields(functions)  # (n, d) complex tangent vectors
    wedge = (np.conj(gradients)[:, :, None] * gradients[:, None, :]).imag  # (n, d, d): n . (grad f_a x grad f_b)
    d = functions.shape[1]
    return ((ops.mass[:, None] * functions).T @ wedge.reshape(len(functions), d * d)).reshape(d, d, d)


def orientation_agreement(
    p2p_TS: np.ndarray,
    ops_source: SpectralOperators,
    ops_target: SpectralOperators,
    *,
    n_functions: int = ORIENTATION_FUNCTIONS,
    k_smooth: int = ORIENTATION_SMOOTHING_K,
) -> float:
    """Whether a point map keeps or reverses orientation: about +1 for an orientation-preserving map, about -1 for
    a mirror-flipped one (the left side sent to the right), near 0 for a map that is partly flipped or broken.

    p2p_TS: (n_T,) the source vertex of each target vertex (internal numbering), i.e. the map that carries
    source functions to the target (``f_T = f_S[p2p_TS]``).

    The integral of a 2-form ``h da ^ db`` is carried over unchanged by any orientation-preserving diffeomorphism
    (isometric or not) and changes sign under an orientation-reversing one. The source's first eigenfunctions
    1..n_functions-1 are carried to the target through the map, smoothed on the target's first ``k_smooth``
    eigenfunctions (a vertex-to-vertex map is noisy at the scale of one edge), and the vector of their triple
    products on the target is compared with the one on the source by its cosine. Both meshes' faces must be
    oriented the same way (outward normals), as for Q. On 30 FAUST_r training pairs, the 11 WKS maps with errors
    below 3.1 x100 scored 0.92 to 1.00 and their mirrored versions -0.94 to -1.00.
    """
    functions_source = ops_source.evecs[:, :n_functions]
    carried = functions_source[p2p_TS]
    basis = ops_target.evecs[:, :k_smooth]
    carried = basis @ (basis.T @ (ops_target.mass[:, None] * carried))
    products_source = _triple_products(ops_source, functions_source)
    products_target = _triple_products(ops_target, carried)
    # one entry per triple of distinct non-constant functions, h apart from the antisymmetric pair a < b
    d = n_functions
    h, a, b = np.meshgrid(np.arange(1, d), np.arange(1, d), np.arange(1, d), indexing="ij")
    chosen = (a < b) & (h != a) & (h != b)
    source, target = products_source[h[chosen], a[chosen], b[chosen]], products_target[h[chosen], a[chosen], b[chosen]]
    norms = np.linalg.norm(source) * np.linalg.norm(target)
    return float(source @ target / norms) if norms > 0 else 0.0


def rigid_misfit(p2p_ST: np.ndarray, vertices_source: np.ndarray, vertices_target: np.ndarray,
                 weights: np.ndarray) -> float:
    """How far a source -> target map ``p2p_ST`` (n_S,) is from a rigid motion with scaling and without reflection:
    the source vertices (n_S, 3) aligned to their images ``vertices_target[p2p_ST]`` by the best proper rotation
    (det +1; Kabsch), translation and scale, ``weights`` (n_S,) per vertex (e.g. the source's vertex areas); returns
    the weighted RMS misfit over the weighted RMS spread of the images (0: a rigid match, ~1: nothing rigid left).

    A map and its mirror image differ here: a left-right flip can be undone only by a reflection, which the proper
    rotation cannot take, so between two maps that differ by the shape's symmetry the orientation-preserving one
    fits better, however non-isometric (arms stretched, legs shortened) the pair. On the 10 FAUST_r_train_apelike
    pairs it chose the true side of the extremity landmarks every time (docs/benchmarks.md#extremities-arms-told-from-legs)."""
    weights = np.asarray(weights, np.float64) / np.sum(weights)
    source = np.asarray(vertices_source, np.float64)
    images = np.asarray(vertices_target, np.float64)[np.asarray(p2p_ST)]
    source = source - weights @ source
    images = images - weights @ images
    covariance = (weights[:, None] * source).T @ images  # (3, 3)
    left, singular, right_t = np.linalg.svd(covariance)
    reflection = np.sign(np.linalg.det(right_t.T @ left.T)) or 1.0
    signs = np.array([1.0, 1.0, reflection])
    rotation = right_t.T @ np.diag(signs) @ left.T
    spread = weights @ (source**2).sum(axis=1)
    scale = float((singular * signs).sum() / spread) if spread > 0 else 0.0
    misfit = weights @ ((scale * source @ rotation.T - images) ** 2).sum(axis=1)
    extent = weights @ (images**2).sum(axis=1)
    return float(np.sqrt(misfit / extent)) if extent > 0 else 0.0


def mean_image_shift(p2p_before: np.ndarray, p2p_after: np.ndarray, vertices_target: np.ndarray,
                     mass_target: np.ndarray) -> float:
    """How far a map moved: the mean Euclidean distance (n_S,) between the images of each source vertex under two
    source -> target maps ``p2p_before`` and ``p2p_after`` (n_S,), over sqrt(target area) (``mass_target`` (n_T,))."""
    shift = np.linalg.norm(vertices_target[p2p_after] - vertices_target[p2p_before], axis=1)
    return float(shift.mean() / np.sqrt(mass_target.sum()))
