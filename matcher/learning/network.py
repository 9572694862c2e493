"""DiffusionNet (Sharp, Attaiki, Crane, Ovsjanikov: "DiffusionNet: Discretization Agnostic
Learning on Surfaces", ACM TOG 2022), written from the paper.

A DiffusionNet maps per-vertex input features ``(n, C_in)`` to per-vertex output features
``(n, C_out)``. Each block

1. diffuses every channel with its own learned time ``t_c >= 0`` (spectral heat diffusion),
2. builds rotation-invariant *spatial gradient features* from the gradients of the diffused
   channels (inner products of the gradients with a learned complex-linear map of them),
3. runs a per-vertex MLP on ``[x, x_diffused, gradient_features]`` and adds the result to ``x``.

All geometry enters through an :class:`OperatorTensors` bundle (mass, Laplace eigenpairs and the
gradient operators expressed in per-vertex tangent frames), so the network does not depend on the
mesh connectivity or resolution.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse
import torch
from torch import nn

if TYPE_CHECKING:  # imported only for type hints; operators.py imports no torch
    from matcher.geometry.operators import SpectralOperators


def sparse_to_torch(matrix: scipy.sparse.spmatrix, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Convert a scipy sparse matrix ``(a, b)`` to a coalesced torch sparse COO tensor ``(a, b)``."""
    coo = scipy.sparse.coo_matrix(matrix)
    indices = torch.from_numpy(np.vstack([coo.row, coo.col]).astype(np.int64))
    values = torch.from_numpy(coo.data).to(dtype)
    return torch.sparse_coo_tensor(indices, values, coo.shape, check_invariants=True).coalesce()


@dataclass
class OperatorTensors:
    """Torch copies of the :class:`matcher.geometry.operators.SpectralOperators` a network needs.

    Attributes (``n`` vertices, ``k`` Laplace eigenpairs, ``kc`` connection eigenpairs):
        mass: ``(n,)`` lumped vertex areas.
        evals: ``(k,)`` ascending Laplace-Beltrami eigenvalues.
        evecs: ``(n, k)`` mass-orthonormal eigenvectors.
        grad_x, grad_y: sparse ``(n, n)``; ``grad_x @ f`` is the x component (in each vertex's
            tangent frame) of the gradient of the scalar field ``f`` ``(n,)``.
        conn_evals: ``(kc,)`` connection-Laplacian eigenvalues, or ``None``.
        conn_evecs: ``(n, kc)`` complex mass-orthonormal tangent-field basis (x + iy in the vertex
            frame), or ``None``. Only the functional-map layers of training use these two.
    """

    mass: torch.Tensor
    evals: torch.Tensor
    evecs: torch.Tensor
    grad_x: torch.Tensor
    grad_y: torch.Tensor
    conn_evals: torch.Tensor | None = None
    conn_evecs: torch.Tensor | None = None

    @classmethod
    def from_operators(cls, ops: "SpectralOperators", k_diffusion: int = 128) -> "OperatorTensors":
        """Convert numpy/scipy operators to float32 (complex64) torch tensors on the CPU.

        Keeps the first ``min(k_diffusion, k)`` Laplace eigenpairs.
        """
        if k_diffusion < 1:
            raise ValueError(f"k_diffusion must be >= 1, got {k_diffusion}")
        k = min(k_diffusion, ops.evecs.shape[1])
        conn_evals = getattr(ops, "conn_evals", None)
        conn_evecs = getattr(ops, "conn_evecs", None)
        return cls(
            mass=torch.from_numpy(np.asarray(ops.mass, dtype=np.float32)),
            evals=torch.from_numpy(np.asarray(ops.evals[:k], dtype=np.float32)),
            evecs=torch.from_numpy(np.ascontiguousarray(ops.evecs[:, :k], dtype=np.float32)),
            grad_x=sparse_to_torch(ops.grad_x),
            grad_y=sparse_to_torch(ops.grad_y),
            conn_evals=None if conn_evals is None
            else torch.from_numpy(np.asarray(conn_evals, dtype=np.float32)),
            conn_evecs=None if conn_evecs is None
            else torch.from_numpy(np.ascontiguousarray(conn_evecs, dtype=np.complex64)),
        )

    @property
    def n_vertices(self) -> int:
        return int(self.mass.shape[0])

    def to(self, device: torch.device | str) -> "OperatorTensors":
        """Return a copy with every tensor moved to ``device``."""
        moved = {f.name: None if getattr(self, f.name) is None else getattr(self, f.name).to(device)
                 for f in fields(self)}
        return OperatorTensors(**moved)


class LearnedDiffusion(nn.Module):
    """Per-channel heat diffusion with learned times, evaluated in the Laplace eigenbasis.

    ``x_diffused = evecs @ (exp(-evals[:, None] * t[None, :]) * (evecs.T @ (mass[:, None] * x)))``

    The times ``t`` ``(C,)`` start at ``initial_time``. The effective times are the parameter clamped
    to ``>= 0``, with the gradient passed straight through the clamp (so a time pushed below zero acts
    as ``t = 0`` and can come back). ``t = 0`` is the identity on the span of ``evecs``; ``t -> inf``
    tends to the area-weighted mean of each channel.
    """

    def __init__(self, channels: int, initial_time: float = 0.0):
        super().__init__()
        self.channels = channels
        self.diffusion_time = nn.Parameter(torch.full((channels,), float(initial_time)))

    @property
    def times(self) -> torch.Tensor:
        """Effective diffusion times ``(C,)``, all ``>= 0``."""
        raw = self.diffusion_time
        return raw + (raw.clamp(min=0.0) - raw).detach()

    def forward(self, x: torch.Tensor, mass: torch.Tensor, evals: torch.Tensor,
                evecs: torch.Tensor) -> torch.Tensor:
        """x ``(n, C)``, mass ``(n,)``, evals ``(k,)``, evecs ``(n, k)`` -> ``(n, C)``."""
        if x.shape[-1] != self.channels:
            raise ValueError(f"LearnedDiffusion expects {self.channels} channels, got {x.shape[-1]}")
        coefficients = evecs.transpose(0, 1) @ (mass[:, None] * x)                 # (k, C)
        decay = torch.exp(-evals[:, None] * self.times[None, :])                   # (k, C)
        return evecs @ (decay * coefficients)                                      # (n, C)


class SpatialGradientFeatures(nn.Module):
    """Rotation-invariant features from per-vertex gradients ("with gradient rotations" variant).

    Each vertex carries one tangent vector per channel, ``w = gx + i gy`` ``(n, C)`` complex, in the
    vertex's tangent frame. A learned complex ``C x C`` matrix ``A = A_re + i A_im`` mixes the
    channels, and the features are ``tanh(Re(conj(w) * (w @ A^T)))`` ``(n, C)``. A change of tangent
    frame multiplies every ``w`` at a vertex by the same unit complex number, which cancels in
    ``conj(w) * (A w)``, so the features do not depend on the choice of frames. ``A_im`` (a
    90-degree rotation) makes them sensitive to the surface orientation.
    """

    def __init__(self, channels: int):
        super().__init__()
        self.channels = channels
        self.a_real = nn.Linear(channels, channels, bias=False)
        self.a_imag = nn.Linear(channels, channels, bias=False)

    def forward(self, grad_x_features: torch.Tensor, grad_y_features: torch.Tensor) -> torch.Tensor:
        """grad_x_features, grad_y_features ``(n, C)`` (gradient components) -> ``(n, C)``."""
        transformed_x = self.a_real(grad_x_features) - self.a_imag(grad_y_features)   # Re(A w)
        transformed_y = self.a_real(grad_y_features) + self.a_imag(grad_x_features)   # Im(A w)
        inner = grad_x_features * transformed_x + grad_y_features * transformed_y     # Re(conj(w) A w)
        return torch.tanh(inner)


class MiniMLP(nn.Sequential):
    """Per-vertex MLP ``(n, sizes[0]) -> (n, sizes[-1])``: Linear layers with ReLU in between and
    dropout before every hidden Linear layer; no activation after the last layer."""

    def __init__(self, sizes: list[int], dropout: float = 0.0):
        if len(sizes) < 2:
            raise ValueError("MiniMLP needs at least an input and an output size")
        layers: list[nn.Module] = []
        for index, (size_in, size_out) in enumerate(zip(sizes[:-1], sizes[1:])):
            if index > 0:
                layers.append(nn.ReLU())
                if dropout > 0:
                    layers.append(nn.Dropout(dropout))
            layers.append(nn.Linear(size_in, size_out))
        super().__init__(*layers)


class DiffusionNetBlock(nn.Module):
    """One residual block: diffusion -> spatial gradient features -> MLP on
    ``[x, x_diffused, gradient_features]`` ``(n, 3C)`` -> ``x + mlp(...)`` ``(n, C)``."""

    def __init__(self, width: int, mlp_hidden: list[int] | None = None, dropout: float = 0.0,
                 use_gradient_features: bool = True):
        super().__init__()
        self.width = width
        self.use_gradient_features = use_gradient_features
        self.diffusion = LearnedDiffusion(width)
        self.gradient_features = SpatialGradientFeatures(width) if use_gradient_features else None
        hidden = [width, width] if mlp_hidden is None else list(mlp_hidden)
        n_inputs = 3 if use_gradient_features else 2
        self.mlp = MiniMLP([n_inputs * width, *hidden, width], dropout=dropout)

    def forward(self, x: torch.Tensor, ops: OperatorTensors) -> torch.Tensor:
        """x ``(n, width)`` -> ``(n, width)``."""
        diffused = self.diffusion(x, ops.mass, ops.evals, ops.evecs)
        parts = [x, diffused]
        if self.gradient_features is not None:
            grad_x_features = torch.sparse.mm(ops.grad_x, diffused)
            grad_y_features = torch.sparse.mm(ops.grad_y, diffused)
            parts.append(self.gradient_features(grad_x_features, grad_y_features))
        return x + self.mlp(torch.cat(parts, dim=-1))


class DiffusionNet(nn.Module):
    """DiffusionNet: ``Linear(C_in -> width)`` -> ``n_blocks`` x :class:`DiffusionNetBlock` ->
    ``Linear(width -> C_out)``.

    ``forward(ops, features)``: ops an :class:`OperatorTensors` for one mesh with ``n`` vertices,
    features ``(n, C_in)`` -> ``(n, C_out)``. With ``normalize_output`` every output row is scaled to unit
    L2 norm, which keeps the functional-map solves well conditioned whatever the feature scale.
    """

    def __init__(self, in_channels: int, out_channels: int, width: int = 128, n_blocks: int = 4,
                 dropout: float = 0.0, mlp_hidden: list[int] | None = None,
                 use_gradient_features: bool = True, normalize_output: bool = False):
        super().__init__()
        if min(in_channels, out_channels, width, n_blocks) < 1:
            raise ValueError("DiffusionNet sizes must all be >= 1")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.first = nn.Linear(in_channels, width)
        self.blocks = nn.ModuleList(
            DiffusionNetBlock(width, mlp_hidden=mlp_hidden, dropout=dropout,
                              use_gradient_features=use_gradient_features)
            for _ in range(n_blocks))
        self.last = nn.Linear(width, out_channels)
        self.normalize_output = normalize_output

    def forward(self, ops: OperatorTensors, features: torch.Tensor) -> torch.Tensor:
        """features ``(n, C_in)`` on the mesh of ``ops`` -> ``(n, C_out)``."""
        if features.ndim != 2 or features.shape[1] != self.in_channels:
            raise ValueError(f"DiffusionNet expects features of shape (n, {self.in_channels}), "
                             f"got {tuple(features.shape)}")
        if features.shape[0] != ops.n_vertices:
            raise ValueError(f"features have {features.shape[0]} rows but the mesh has "
                             f"{ops.n_vertices} vertices")
        x = self.first(features)
        for block in self.blocks:
            x = block(x, ops)
        x = self.last(x)
        return nn.functional.normalize(x, dim=1) if self.normalize_output else x
