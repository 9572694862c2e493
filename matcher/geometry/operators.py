"""Spectral operators of a triangle mesh: everything the matcher and DiffusionNet need, computed once per mesh.

All arrays use the mesh's *internal* vertex numbering (see ``matcher.geometry.mesh.Mesh``) and assume the mesh was
normalised to unit total area, so eigenvalues are comparable between meshes.

- ``stiffness`` L (n, n): cotangent Laplacian in weak form, symmetric positive semi-definite
  (robust "tufted" Laplacian of Sharp & Crane 2020 for non-manifold meshes).
- ``mass`` (n,): lumped (barycentric) vertex areas, summing to the surface area.
- ``evals`` (k,), ``evecs`` (n, k): the generalized eigenpairs ``L phi = lambda M phi``, ascending,
  M-orthonormal: ``evecs.T @ (mass[:, None] * evecs) = I``.
- ``frames`` (n, 3, 3): per-vertex tangent frames, rows = x-axis, y-axis, normal.
- ``grad_x``, ``grad_y`` (n, n): per-vertex gradient of a scalar field, least-squares fit over the one-ring in
  the vertex tangent plane, expressed in the frame's x and y axes.
- ``conn_evals`` (kc,), ``conn_evecs`` (n, kc) complex: eigenpairs of the connection Laplacian acting on tangent
  vector fields written as complex numbers ``x + i y`` in the vertex frames (discrete Levi-Civita transport along
  edges, cotangent weights), M-orthonormal in the Hermitian sense.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from matcher.geometry.triangles import vertex_normals
from matcher.io import cache
from matcher.progress import StopCallback, check_cancelled

OPERATORS_VERSION = 2
DEFAULT_K = 128
DEFAULT_K_CONN = 20  # the size of Q in matching and training (MatchOptions.k_conn, configs: k_conn)


def _weighted_gram(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """``out[j] = left.T @ right[:, j, :]`` for left (n, k) and right (n, d, k): (d, k, k), in one matrix product."""
    n, d, k = right.shape
    return (left.T @ right.reshape(n, d * k)).reshape(left.shape[1], d, k).transpose(1, 0, 2)


@dataclass(frozen=True)
class SpectralOperators:
    """Per-mesh operators (see the module docstring for the meaning and shape of each field)."""

    mass: np.ndarray  # (n,) float64
    stiffness: sp.csr_matrix  # (n, n) float64, PSD
    evals: np.ndarray  # (k,) float64
    evecs: np.ndarray  # (n, k) float64
    frames: np.ndarray  # (n, 3, 3) float64
    grad_x: sp.csr_matrix  # (n, n) float64
    grad_y: sp.csr_matrix  # (n, n) float64
    conn_evals: np.ndarray  # (kc,) float64
    conn_evecs: np.ndarray  # (n, kc) complex128
    robust: bool = False
    # the disk-cache key of these operators (a digest of the mesh and the parameters) when compute_operators made
    # them, else None; per-mesh results derived from them (learned features) are cached under keys built from it
    cache_key: str | None = None

    @property
    def n_vertices(self) -> int:
        return self.mass.shape[0]

    @property
    def k(self) -> int:
        return self.evals.shape[0]

    def spectral_coefficients(self, features: np.ndarray, k: int | None = None) -> np.ndarray:
        """Coefficients (k, d) of scalar features (n, d) in the first k eigenfunctions: ``evecs.T @ M F``."""
        basis = self.evecs[:, : (k or self.k)]
        return basis.T @ (self.mass[:, None] * features)

    def gradient_fields(self, features: np.ndarray) -> np.ndarray:
        """Gradients of scalar features (n, d) as complex tangent vectors (n, d): ``grad_x F + i grad_y F``."""
        return self.grad_x @ features + 1j * (self.grad_y @ features)

    def multiplication_operators(self, features: np.ndarray, k: int) -> np.ndarray:
        """Spectral multiplication operators (d, k, k) of scalar features (n, d): ``Phi^T M diag(f_j) Phi``, the
        operator ``h -> f_j h`` in the first k eigenfunctions (descriptor commutativity, Nogneng & Ovsjanikov 2017)."""
        basis = self.evecs[:, :k]
        return _weighted_gram(self.mass[:, None] * basis, features[:, :, None] * basis[:, None, :])

    def orientation_operators(self, features: np.ndarray, k: int) -> np.ndarray:
        """Spectral orientation operators (d, k, k) of scalar features (n, d) (Ren et al. 2018):
        ``h -> <n x grad f_j, grad h>``, the derivative of h along the gradient of f_j turned by +90 degrees about the
        normal, in the first k eigenfunctions. With complex tangent vectors this is ``Im(conj(grad f_j) grad h)``.
        An orientation-preserving map commutes with it (``C O_S = O_T C``); a reflection flips its sign."""
        basis = self.evecs[:, :k]
        basis_gradients = self.gradient_fields(basis)  # (n, k)
        feature_gradients = self.gradient_fields(features)  # (n, d)
        derivatives = (np.conj(feature_gradients)[:, :, None] * basis_gradients[:, None, :]).imag  # (n, d, k)
        return _weighted_gram(self.mass[:, None] * basis, derivatives)

    def gradient_coefficients(self, features: np.ndarray, k_conn: int | None = None) -> np.ndarray:
        """Complex spectral coefficients (kc, d) of the gradient fields of features (n, d) in the
        connection-Laplacian eigenbasis: ``conn_evecs^H M (grad_x F + i grad_y F)``. Input of Q.

        Evaluated as ``(grad_x^T W + i grad_y^T W)^T F`` with ``W = M conj(conn_evecs)`` (n, kc): the sparse
        products then run on kc columns instead of d."""
        weighted = self.mass[:, None] * self.conn_evecs[:, : (k_conn or self.conn_evecs.shape[1])].conj()  # (n, kc)
        projection = (self.grad_x.T @ weighted + 1j * (self.grad_y.T @ weighted)).T  # (kc, n)
        features = np.asarray(features)
        return projection.real @ features + 1j * (projection.imag @ features)


def compute_operators(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    k: int = DEFAULT_K,
    k_conn: int = DEFAULT_K_CONN,
    robust: bool = False,
    use_cache: bool = True,
    should_stop: StopCallback | None = None,
) -> SpectralOperators:
    """All operators of the mesh ``vertices`` (n, 3), ``faces`` (m, 3), from the disk cache when possible.

    ``k`` and ``k_conn`` are clipped to ``n - 2``. ``robust`` selects the tufted Laplacian (non-manifold meshes).
    With ``use_cache`` the result carries its cache key (``cache_key``), else None. ``should_stop()`` is polled
    between the steps and in every iteration of the eigensolvers (a True answer raises
    :class:`matcher.progress.MatchCancelled`; nothing is cached); it does not change the result.
    """
    vertices, faces, k, k_conn, key = _cache_entry(vertices, faces, k, k_conn, robust)
    if use_cache:
        stored = cache.load("operators", key)
        if stored is not None:
            try:
                return dataclasses.replace(_from_arrays(stored), cache_key=key)
            except (KeyError, ValueError):
                pass
    operators = _compute(vertices, faces, k, k_conn, robust, should_stop)
    if not use_cache:
        return operators
    cache.store("operators", key, _to_arrays(operators))
    return dataclasses.replace(operators, cache_key=key)


def operators_cached(vertices: np.ndarray, faces: np.ndarray, *, k: int = DEFAULT_K, k_conn: int = DEFAULT_K_CONN,
                     robust: bool = False) -> bool:
    """Whether :func:`compute_operators` with these arguments would find its result in the disk cache."""
    return cache.contains("operators", _cache_entry(vertices, faces, k, k_conn, robust)[-1])


def _cache_entry(vertices, faces, k, k_conn, robust):
    """The arrays as computed on (float64 (n, 3), int64 (m, 3)), k and k_conn clipped to n - 2, and the cache key."""
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    n = vertices.shape[0]
    k = int(min(k, n - 2))
    k_conn = int(min(k_conn, n - 2))
    key = cache.content_key(vertices, faces, k=k, k_conn=k_conn, robust=robust, version=OPERATORS_VERSION)
    return vertices, faces, k, k_conn, key


# ----------------------------------------------------------------------------------------------- computation


def _compute(vertices, faces, k, k_conn, robust, should_stop=None) -> SpectralOperators:
    stiffness, mass = laplacian_and_mass(vertices, faces, robust=robust)
    evals, evecs = generalized_eigenpairs(stiffness, mass, k, should_stop=should_stop)
    check_cancelled(should_stop, OPERATORS_STAGE)
    frames = vertex_frames(vertices, faces)
    edges = unique_edges(faces)
    grad_x, grad_y = vertex_gradient_operators(vertices, edges, frames)
    conn = connection_laplacian(vertices, edges, frames, stiffness)
    check_cancelled(should_stop, OPERATORS_STAGE)
    conn_evals, conn_evecs = generalized_eigenpairs(conn, mass, k_conn, should_stop=should_stop)
    return SpectralOperators(
        mass=mass,
        stiffness=stiffness,
        evals=evals,
        evecs=evecs,
        frames=frames,
        grad_x=grad_x,
        grad_y=grad_y,
        conn_evals=conn_evals,
        conn_evecs=conn_evecs,
        robust=robust,
    )


def laplacian_and_mass(vertices, faces, *, robust=False) -> tuple[sp.csr_matrix, np.ndarray]:
    """Cotangent stiffness L (n, n), PSD, and lumped mass (n,). ``robust`` uses the tufted Laplacian."""
    if robust:
        import robust_laplacian

        stiffness, mass_matrix = robust_laplacian.mesh_laplacian(vertices, faces)
        mass = np.asarray(mass_matrix.diagonal(), dtype=np.float64)
    else:
        import potpourri3d as pp3d

        stiffness = pp3d.cotan_laplacian(vertices, faces, denom_eps=1e-10)
        mass = np.asarray(pp3d.vertex_areas(vertices, faces), dtype=np.float64)
    stiffness = sp.csr_matrix(stiffness, dtype=np.float64)
    stiffness = 0.5 * (stiffness + stiffness.T)
    mass = np.maximum(mass, 1e-12 * mass.mean())
    return stiffness.tocsr(), mass


def generalized_eigenpairs(operator: sp.spmatrix, mass: np.ndarray, k: int, *,
                           should_stop: StopCallback | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Smallest k eigenpairs of ``operator x = lambda diag(mass) x`` (operator real symmetric or complex
    Hermitian, PSD) by shift-invert block Lanczos (:func:`_block_lanczos`) when at least LANCZOS_MIN_PAIRS pairs are
    wanted, else (or where it does not converge) by ARPACK's shift-invert Lanczos.
    Returns (k,) ascending eigenvalues and (n, k) M-orthonormal vectors. Real eigenvectors get a deterministic
    sign (largest-magnitude entry positive). ``should_stop()`` is polled before each solve with the factorisation
    (block Lanczos steps, ARPACK's operator applications): True raises :class:`matcher.progress.MatchCancelled`.

    A few more than k pairs are computed and the extra dropped: on a perfectly symmetric mesh (an icosphere,
    eigenvalues repeated exactly) a Krylov method asked for exactly k can miss a copy of a repeated eigenvalue."""
    mass_matrix = sp.diags(mass)
    shift = -1e-6 * float(abs(operator.diagonal()).mean() / mass.mean())
    # minimum-degree ordering on A^T + A with symmetric pivoting: far less fill than the default COLAMD on
    # these structurally symmetric matrices (about 40 % faster solves at 50k vertices)
    factor = spla.splu(
        (operator - shift * mass_matrix).tocsc(), permc_spec="MMD_AT_PLUS_A", options=dict(SymmetricMode=True)
    )
    wanted = min(k + 8, operator.shape[0] - 2)
    solve = factor.solve if should_stop is None else _polling(factor.solve, should_stop)
    evecs = _block_lanczos(solve, mass, wanted, operator.dtype) if wanted >= LANCZOS_MIN_PAIRS else None
    if evecs is None:
        shifted_inverse = spla.LinearOperator(operator.shape, matvec=solve, dtype=operator.dtype)
        start = np.random.default_rng(0).standard_normal(operator.shape[0]).astype(operator.dtype)
        evecs = spla.eigsh(operator, k=wanted, M=mass_matrix, sigma=shift, which="LM", OPinv=shifted_inverse,
                           v0=start, tol=1e-8)[1]
    # Rayleigh-Ritz in the found subspace: exact M-orthonormality also inside degenerate eigenspaces
    reduced_operator = evecs.conj().T @ (operator @ evecs)
    reduced_mass = evecs.conj().T @ (mass[:, None] * evecs)
    evals, rotation = scipy.linalg.eigh(
        0.5 * (reduced_operator + reduced_operator.conj().T), 0.5 * (reduced_mass + reduced_mass.conj().T)
    )
    evals = np.maximum(evals.real[:k], 0.0)
    evecs = evecs @ rotation[:, :k]
    if not np.iscomplexobj(evecs):
        peak = np.abs(evecs).argmax(axis=0)
        evecs = evecs * np.sign(evecs[peak, np.arange(k)])[None, :]
    return evals, evecs


OPERATORS_STAGE = "spectral operators"
"""The stage named in a MatchCancelled raised here."""


def _polling(solve, should_stop: StopCallback):
    """``solve`` that first raises MatchCancelled when ``should_stop()`` says so."""

    def polled(right_hand_side):
        check_cancelled(should_stop, OPERATORS_STAGE)
        return solve(right_hand_side)

    return polled


LANCZOS_BLOCK = 4
LANCZOS_MIN_PAIRS = 64
LANCZOS_TOLERANCE = 1e-6
LANCZOS_MAX_DIMENSION = (3, 64)
"""Block size of :func:`_block_lanczos`, its convergence threshold (Ritz residual relative to the Ritz value) and
the largest Krylov space it builds, (a, b): a * wanted + b vectors (then ARPACK takes over). On the 5k sample mesh
136 Laplace-Beltrami pairs converge with a 336-dimensional space, eigenvalues within 1e-11 of ARPACK's, in 60-90 %
of ARPACK's time (its products are matrix-matrix); 38 connection-Laplacian pairs need about 150, where ARPACK needs
77 and is faster: below LANCZOS_MIN_PAIRS wanted pairs ARPACK runs."""


def _block_lanczos(solve, mass: np.ndarray, wanted: int, dtype) -> np.ndarray | None:
    """Ritz vectors (n, wanted) of the ``wanted`` largest eigenvalues of the shift-inverted operator ``S x =
    solve(mass * x)`` (self-adjoint in the mass inner product), i.e. of the smallest eigenvalues of the pencil, by
    block Lanczos with full reorthogonalisation; None when LANCZOS_MAX_DIMENSION basis vectors do not reach
    LANCZOS_TOLERANCE.

    The basis V (n, m) is M-orthonormal; H = V^H M S V (m, m) is assembled from the orthogonalisation coefficients
    (block j's image S V_j = V h_j + V_next R_j), so a convergence check costs an (m, m) eigendecomposition and
    the residual of Ritz pair (theta, V y) is ``||R y_last||``, its coupling to the block not yet in the space."""
    n = mass.shape[0]
    limit = min(n, LANCZOS_MAX_DIMENSION[0] * wanted + LANCZOS_MAX_DIMENSION[1])
    basis = np.empty((n, limit + LANCZOS_BLOCK), dtype=dtype)
    projected = np.zeros((limit + LANCZOS_BLOCK, limit), dtype=dtype)
    start_block = np.random.default_rng(0).standard_normal((n, LANCZOS_BLOCK)).astype(dtype)
    block, _ = _mass_orthonormal(start_block, mass)
    basis[:, : block.shape[1]] = block
    done, size = 0, block.shape[1]  # basis[:, :done] has its image in `projected`; basis[:, :size] is built
    next_check = 2 * wanted
    while done < size and size <= limit:
        image = solve(mass[:, None] * basis[:, done:size])
        coefficients = np.zeros((size, size - done), dtype=dtype)
        for _ in range(2):  # twice is enough (Kahan's rule)
            step = basis[:, :size].conj().T @ (mass[:, None] * image)
            image -= basis[:, :size] @ step
            coefficients += step
        block, coupling = _mass_orthonormal(image, mass)
        projected[:size, done:size] = coefficients
        projected[size : size + block.shape[1], done:size] = coupling
        basis[:, size : size + block.shape[1]] = block
        done, size = size, size + block.shape[1]
        if done >= next_check:
            next_check = done + 6 * LANCZOS_BLOCK
            small = projected[:done, :done]
            theta, vectors = scipy.linalg.eigh(0.5 * (small + small.conj().T))
            largest = np.argsort(-theta)[:wanted]
            residual = np.linalg.norm(projected[done:size, :done] @ vectors[:, largest], axis=0)
            if len(largest) == wanted and np.all(residual <= LANCZOS_TOLERANCE * np.abs(theta[largest])):
                return basis[:, :done] @ vectors[:, largest]
    return None


def _mass_orthonormal(block: np.ndarray, mass: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Q, R) with ``block = Q R``, Q (n, r) M-orthonormal, r <= block width (directions that are numerically
    dependent are dropped), from the eigendecomposition of the block's mass Gram matrix."""
    gram = block.conj().T @ (mass[:, None] * block)
    values, vectors = np.linalg.eigh(0.5 * (gram + gram.conj().T))
    keep = values > 1e-12 * max(float(values.max()), 1e-300)
    roots = np.sqrt(values[keep])
    return block @ (vectors[:, keep] / roots), (vectors[:, keep] * roots).conj().T


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """Undirected edges (e, 2) int64 of triangles ``faces`` (m, 3), each once with ``edges[:, 0] < edges[:, 1]``,
    in lexicographic order (sorted as one integer key per edge, which is faster than a row-wise unique)."""
    faces = np.asarray(faces, dtype=np.int64)
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    base = int(faces.max()) + 1 if faces.size else 1
    keys = np.unique(edges[:, 0] * base + edges[:, 1])
    return np.stack([keys // base, keys % base], axis=1)


def vertex_adjacency(faces: np.ndarray, n_vertices: int) -> sp.csr_matrix:
    """Symmetric vertex adjacency (n, n) of triangles ``faces`` (m, 3): 1 where two vertices share an edge."""
    edges = unique_edges(faces)
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n_vertices, n_vertices))
    return (graph + graph.T).tocsr()


def closed_neighbourhood(faces: np.ndarray, n_vertices: int) -> sp.csr_matrix:
    """:func:`vertex_adjacency` plus the identity (n, n): 1 between a vertex and itself or an edge neighbour; one
    product with it spreads per-vertex values one edge ring."""
    return (vertex_adjacency(faces, n_vertices) + sp.identity(n_vertices, format="csr")).tocsr()


def vertex_frames(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Tangent frames (n, 3, 3): area-weighted vertex normal as row 2, and an orthonormal tangent basis
    (rows 0 and 1, x-axis from the edge to the lowest-numbered neighbour projected on the tangent plane; right-handed)."""
    normals = vertex_normals(vertices, faces)
    # x-axis: the edge to the lowest-numbered neighbour, projected on the tangent plane
    edges = unique_edges(faces)
    tails = np.concatenate([edges[:, 0], edges[:, 1]])
    heads = np.concatenate([edges[:, 1], edges[:, 0]])
    order = np.lexsort((heads, tails))
    neighbour = np.arange(vertices.shape[0])
    first_tail, first_index = np.unique(tails[order], return_index=True)
    neighbour[first_tail] = heads[order][first_index]
    x_axis = vertices[neighbour] - vertices
    x_axis -= np.sum(x_axis * normals, axis=1, keepdims=True) * normals
    norm = np.linalg.norm(x_axis, axis=1, keepdims=True)
    fallback = np.cross(normals, np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    x_axis = np.where(norm > 1e-12, x_axis / np.maximum(norm, 1e-30), fallback)
    x_axis /= np.linalg.norm(x_axis, axis=1, keepdims=True)
    y_axis = np.cross(normals, x_axis)
    return np.stack([x_axis, y_axis, normals], axis=1)


def _edge_angles(vertices, edges, frames):
    """Angle of each directed edge in the tangent frame of its tail: returns (theta_ij, theta_ji), each (e,),
    with theta_ij the angle of (v_j - v_i) in frame i and theta_ji that of (v_i - v_j) in frame j."""
    i, j = edges[:, 0], edges[:, 1]
    vector = vertices[j] - vertices[i]
    theta_ij = np.arctan2(np.einsum("ed,ed->e", vector, frames[i, 1]), np.einsum("ed,ed->e", vector, frames[i, 0]))
    theta_ji = np.arctan2(-np.einsum("ed,ed->e", vector, frames[j, 1]), -np.einsum("ed,ed->e", vector, frames[j, 0]))
    return theta_ij, theta_ji


def vertex_gradient_operators(vertices, edges, frames) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Sparse (n, n) operators giving the x and y components (in the vertex frames) of the gradient of a
    scalar field at each vertex: least-squares fit ``<e_ij, g_i> ~ f_j - f_i`` over the one-ring, with the edge
    vectors e_ij projected into the tangent plane of i (as in DiffusionNet)."""
    n = vertices.shape[0]
    tails = np.concatenate([edges[:, 0], edges[:, 1]])
    heads = np.concatenate([edges[:, 1], edges[:, 0]])
    vector = vertices[heads] - vertices[tails]
    local = np.stack(
        [np.einsum("ed,ed->e", vector, frames[tails, 0]), np.einsum("ed,ed->e", vector, frames[tails, 1])], axis=1
    )  # (2e, 2) edge vectors in the tail's tangent coordinates
    normal_matrix = np.zeros((n, 2, 2))
    np.add.at(normal_matrix, tails, local[:, :, None] * local[:, None, :])
    scale = np.trace(normal_matrix, axis1=1, axis2=2)[:, None, None]
    normal_matrix += 1e-8 * scale * np.eye(2)[None] + 1e-30 * np.eye(2)[None]
    weights = np.einsum("eab,eb->ea", np.linalg.inv(normal_matrix)[tails], local)  # (2e, 2): coefficient of f_j
    operators = []
    for axis in range(2):
        off_diagonal = sp.csr_matrix((weights[:, axis], (tails, heads)), shape=(n, n))
        diagonal = -np.asarray(off_diagonal.sum(axis=1)).ravel()
        operators.append((off_diagonal + sp.diags(diagonal)).tocsr())
    return operators[0], operators[1]


def connection_laplacian(vertices, edges, frames, stiffness) -> sp.csr_matrix:
    """Complex Hermitian PSD connection Laplacian (n, n) on vertex tangent spaces: for a field z (complex
    coordinates in the vertex frames), ``(L z)_i = sum_j w_ij (z_i - r_ij z_j)`` where ``r_ij`` transports
    frame j into frame i along the edge and ``w_ij`` are the (clamped positive) cotangent weights of ``stiffness``."""
    n = vertices.shape[0]
    i, j = edges[:, 0], edges[:, 1]
    weights = np.maximum(-np.asarray(stiffness[i, j]).ravel(), 1e-8 * float(stiffness.diagonal().mean()))
    theta_ij, theta_ji = _edge_angles(vertices, edges, frames)
    transport = np.exp(1j * (theta_ij + np.pi - theta_ji))  # r_ij: frame j -> frame i
    off = sp.csr_matrix(
        (np.concatenate([-weights * transport, -weights * transport.conj()]), (np.concatenate([i, j]), np.concatenate([j, i]))),
        shape=(n, n),
    )
    degree = np.bincount(i, weights, n) + np.bincount(j, weights, n)
    return (off + sp.diags(degree.astype(np.complex128))).tocsr()


# ----------------------------------------------------------------------------------------------- (de)serialise

_SPARSE = ("stiffness", "grad_x", "grad_y")


_NOT_STORED = ("cache_key",)


def _to_arrays(operators: SpectralOperators) -> dict[str, np.ndarray]:
    arrays = {}
    for field in _stored_fields():
        value = getattr(operators, field.name)
        if field.name in _SPARSE:
            arrays[f"{field.name}.data"] = value.data
            arrays[f"{field.name}.indices"] = value.indices
            arrays[f"{field.name}.indptr"] = value.indptr
        else:
            arrays[field.name] = np.asarray(value)
    return arrays


def _from_arrays(arrays: dict[str, np.ndarray]) -> SpectralOperators:
    n = arrays["mass"].shape[0]
    values = {}
    for field in _stored_fields():
        if field.name in _SPARSE:
            values[field.name] = sp.csr_matrix(
                (arrays[f"{field.name}.data"], arrays[f"{field.name}.indices"], arrays[f"{field.name}.indptr"]),
                shape=(n, n),
            )
        elif field.name == "robust":
            values[field.name] = bool(arrays[field.name])
        else:
            values[field.name] = arrays[field.name]
    return SpectralOperators(**values)


def _stored_fields():
    """The fields of SpectralOperators that a cache entry holds (all but ``cache_key``, which names the entry)."""
    return [field for field in fields(SpectralOperators) if field.name not in _NOT_STORED]
