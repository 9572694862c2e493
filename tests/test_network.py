"""DiffusionNet layers: shapes, diffusion limits, invariance of gradient features to tangent frames."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import torch

from matcher.learning.network import (
    DiffusionNet,
    DiffusionNetBlock,
    LearnedDiffusion,
    MiniMLP,
    OperatorTensors,
    SpatialGradientFeatures,
    sparse_to_torch,
)


def random_operators(n: int = 40, k: int | None = None, seed: int = 0) -> OperatorTensors:
    """Synthetic operators: a random mass, an M-orthonormal basis whose first vector is constant
    (eigenvalue 0), random sparse gradient operators. ``k=None`` keeps the full basis (k = n)."""
    rng = np.random.default_rng(seed)
    mass = rng.uniform(0.5, 1.5, n)
    mass /= mass.sum()
    raw = rng.standard_normal((n, n))
    raw[:, 0] = 1.0
    orthonormal, _ = np.linalg.qr(np.sqrt(mass)[:, None] * raw)   # orthonormal in the Euclidean sense
    evecs = orthonormal / np.sqrt(mass)[:, None]                    # M-orthonormal, column 0 constant
    evals = np.concatenate([[0.0], np.sort(rng.uniform(1.0, 50.0, n - 1))])
    k = n if k is None else k
    grad_x = sp.random(n, n, density=0.15, random_state=seed + 1, format="csr")
    grad_y = sp.random(n, n, density=0.15, random_state=seed + 2, format="csr")
    return OperatorTensors(
        mass=torch.tensor(mass, dtype=torch.float32),
        evals=torch.tensor(evals[:k], dtype=torch.float32),
        evecs=torch.tensor(evecs[:, :k], dtype=torch.float32),
        grad_x=sparse_to_torch(grad_x),
        grad_y=sparse_to_torch(grad_y),
    )


def rotate_frames(ops: OperatorTensors, angles: np.ndarray) -> OperatorTensors:
    """Operators of the same mesh with vertex i's tangent frame rotated by ``angles[i]``: the gradient
    components in the new frame are (c gx + s gy, -s gx + c gy)."""
    grad_x = sp.csr_matrix(ops.grad_x.to_dense().double().numpy())
    grad_y = sp.csr_matrix(ops.grad_y.to_dense().double().numpy())
    cos, sin = sp.diags(np.cos(angles)), sp.diags(np.sin(angles))
    return OperatorTensors(mass=ops.mass, evals=ops.evals, evecs=ops.evecs,
                           grad_x=sparse_to_torch(cos @ grad_x + sin @ grad_y),
                           grad_y=sparse_to_torch(-sin @ grad_x + cos @ grad_y))


def test_learned_diffusion_shape_and_time_zero_is_identity():
    ops = random_operators()
    diffusion = LearnedDiffusion(5, initial_time=0.0)
    x = torch.randn(ops.n_vertices, 5)
    out = diffusion(x, ops.mass, ops.evals, ops.evecs)
    assert out.shape == (ops.n_vertices, 5)
    torch.testing.assert_close(out, x, atol=1e-4, rtol=1e-4)


def test_learned_diffusion_large_time_tends_to_mean():
    ops = random_operators()
    diffusion = LearnedDiffusion(3, initial_time=1e3)
    x = torch.randn(ops.n_vertices, 3)
    out = diffusion(x, ops.mass, ops.evals, ops.evecs)
    mean = (ops.mass[:, None] * x).sum(0) / ops.mass.sum()
    torch.testing.assert_close(out, mean.expand_as(x), atol=1e-4, rtol=1e-4)


def test_learned_diffusion_negative_time_acts_as_zero_and_gets_gradient():
    ops = random_operators()
    diffusion = LearnedDiffusion(4, initial_time=-1.0)
    assert torch.all(diffusion.times == 0)
    x = torch.randn(ops.n_vertices, 4)
    out = diffusion(x, ops.mass, ops.evals, ops.evecs)
    torch.testing.assert_close(out, x, atol=1e-4, rtol=1e-4)
    out.square().sum().backward()
    assert torch.all(diffusion.diffusion_time.grad != 0)


def test_spatial_gradient_features_shape_and_frame_invariance():
    torch.manual_seed(0)
    features = SpatialGradientFeatures(6)
    gx, gy = torch.randn(30, 6), torch.randn(30, 6)
    out = features(gx, gy)
    assert out.shape == (30, 6)
    angles = torch.rand(30, 1) * 2 * torch.pi
    rotated = features(torch.cos(angles) * gx + torch.sin(angles) * gy,
                       -torch.sin(angles) * gx + torch.cos(angles) * gy)
    torch.testing.assert_close(rotated, out, atol=1e-5, rtol=1e-5)


def test_spatial_gradient_features_see_orientation():
    """Mirroring the frames (y -> -y) changes the features once A has an imaginary part."""
    torch.manual_seed(1)
    features = SpatialGradientFeatures(4)
    gx, gy = torch.randn(20, 4), torch.randn(20, 4)
    assert not torch.allclose(features(gx, gy), features(gx, -gy), atol=1e-3)


def test_mini_mlp_shape():
    mlp = MiniMLP([7, 16, 16, 3], dropout=0.5)
    assert mlp(torch.randn(11, 7)).shape == (11, 3)
    with pytest.raises(ValueError):
        MiniMLP([4])


def test_block_shape():
    ops = random_operators(k=12)
    block = DiffusionNetBlock(8)
    assert block(torch.randn(ops.n_vertices, 8), ops).shape == (ops.n_vertices, 8)


def test_diffusionnet_shape_and_input_checks():
    ops = random_operators(k=16)
    net = DiffusionNet(5, 3, width=8, n_blocks=2, dropout=0.1)
    assert net(ops, torch.randn(ops.n_vertices, 5)).shape == (ops.n_vertices, 3)
    with pytest.raises(ValueError, match="features of shape"):
        net(ops, torch.randn(ops.n_vertices, 4))
    with pytest.raises(ValueError, match="vertices"):
        net(ops, torch.randn(ops.n_vertices + 1, 5))


def test_diffusionnet_output_does_not_depend_on_tangent_frames():
    torch.manual_seed(2)
    ops = random_operators(k=16)
    net = DiffusionNet(4, 3, width=8, n_blocks=2)
    for block in net.blocks:   # non-zero times, so the gradients are taken of smoothed features
        block.diffusion.diffusion_time.data.uniform_(0.0, 0.05)
    x = torch.randn(ops.n_vertices, 4)
    angles = np.random.default_rng(3).uniform(0, 2 * np.pi, ops.n_vertices)
    with torch.no_grad():
        torch.testing.assert_close(net(rotate_frames(ops, angles), x), net(ops, x), atol=1e-4, rtol=1e-4)


def test_operator_tensors_from_mesh_operators():
    trimesh = pytest.importorskip("trimesh")
    from matcher.geometry.operators import compute_operators

    sphere = trimesh.creation.icosphere(subdivisions=2)
    ops = compute_operators(sphere.vertices, sphere.faces, k=20, k_conn=10, use_cache=False)
    tensors = OperatorTensors.from_operators(ops, k_diffusion=12)
    n = len(sphere.vertices)
    assert tensors.evecs.shape == (n, 12) and tensors.evals.shape == (12,)
    assert tensors.mass.shape == (n,) and tensors.grad_x.shape == (n, n)
    assert tensors.conn_evecs.shape == (n, 10) and tensors.conn_evecs.dtype == torch.complex64
    f = np.random.default_rng(0).standard_normal(n)
    expected = ops.grad_x @ f
    got = torch.sparse.mm(tensors.grad_x, torch.tensor(f, dtype=torch.float32)[:, None])[:, 0]
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-4, atol=1e-4 * np.abs(expected).max())
    net = DiffusionNet(3, 2, width=8, n_blocks=1)
    assert net(tensors, torch.tensor(sphere.vertices, dtype=torch.float32)).shape == (n, 2)
    with pytest.raises(ValueError):
        OperatorTensors.from_operators(ops, k_diffusion=0)


def test_network_input_uses_the_eigenpairs_it_was_trained_with():
    """Operators with more eigenpairs than k_diffusion (match --k 160) give the same WKS input as the default 128."""
    import trimesh

    from matcher.geometry.operators import compute_operators
    from matcher.learning.learned import input_features

    sphere = trimesh.creation.icosphere(subdivisions=3)
    vertices, faces = np.asarray(sphere.vertices) * [1.0, 0.8, 0.6], np.asarray(sphere.faces)   # an ellipsoid
    config = {"input": "wks", "input_dim": 32, "k_diffusion": 60}
    default = compute_operators(vertices, faces, k=60, use_cache=False)
    more = compute_operators(vertices, faces, k=100, use_cache=False)
    assert more.evals.shape[0] == 100
    np.testing.assert_allclose(input_features(config, None, more), input_features(config, None, default), atol=1e-5)
    from matcher.spectral import descriptors
    all_pairs = descriptors.wks(more.evals, more.evecs, more.mass, n_energies=32)   # what the input was before
    assert np.abs(all_pairs - input_features(config, None, default)).max() > 1e-2
