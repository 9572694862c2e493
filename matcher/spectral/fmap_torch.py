"""Differentiable functional-map layers and the unsupervised losses of DUO-FMNet-style training.

The one implementation of the map layers: training uses them on torch tensors (gradients flow back into the
DiffusionNet features) and :mod:`matcher.spectral.fmap` wraps them for NumPy callers (the inference pipeline):

- ``C_ST`` (k_T, k_S): ``a_T ~ C_ST @ a_S`` for spectral coefficients of functions,
- ``Q_ST`` (kc_T, kc_S), complex: ``b_T ~ Q_ST @ b_S`` for coefficients of tangent vector fields,

both from ``min_X ||X D_S - D_T||^2 + mu sum_ij mask_ij |X_ij|^2``, one batched solve over the rows.

Losses (Donati, Corman, Ovsjanikov, "Deep orientation-aware functional maps", CVPR 2022, plus the
coupling term of Cao, Roetzer, Bernard, "Unsupervised learning of robust spectral shape matching",
SIGGRAPH 2023), all squared Frobenius norms summed over both directions:

- ``ort``: ``||C^T C - I||^2``;  ``q_ort``: ``||Q^H Q - I||^2``;  ``bij``: ``||C_ST C_TS - I||^2``;
- ``lap``: ``||C_ST L_S - L_T C_ST||^2`` with eigenvalues divided by their common maximum;
- ``coupling``: ``||C_ST - Phi_T^T M_T Pi_TS Phi_S||^2`` with ``Pi_TS`` ``(n_T, n_S)`` the row-wise
  softmax of the cosine similarities of the features divided by a temperature.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from matcher.learning.network import OperatorTensors

LOSS_NAMES = ("ort", "q_ort", "bij", "lap", "coupling")


# ------------------------------------------------------------------------------------------ layers


def resolvent_mask(evals_source: torch.Tensor, evals_target: torch.Tensor, gamma: float = 0.5) -> torch.Tensor:
    """Resolvent commutativity mask ``(k_T, k_S)`` of Ren et al. 2019 (eigenvalues scaled by their
    common maximum)."""
    scale = torch.clamp(torch.maximum(evals_source.max(), evals_target.max()), min=1e-30)
    source = (evals_source / scale) ** gamma
    target = (evals_target / scale) ** gamma
    real = target[:, None] / (target[:, None] ** 2 + 1) - source[None, :] / (source[None, :] ** 2 + 1)
    imag = 1 / (target[:, None] ** 2 + 1) - 1 / (source[None, :] ** 2 + 1)
    return real ** 2 + imag ** 2


def laplacian_mask(evals_source: torch.Tensor, evals_target: torch.Tensor) -> torch.Tensor:
    """``(lambda_T,i - lambda_S,j)^2`` ``(k_T, k_S)`` scaled to unit Frobenius norm."""
    mask = (evals_target[:, None] - evals_source[None, :]) ** 2
    return mask / torch.clamp(torch.linalg.norm(mask), min=1e-30)


def commutativity_mask(evals_source: torch.Tensor, evals_target: torch.Tensor, regulariser: str) -> torch.Tensor:
    """The mask ``(k_T, k_S)`` named by ``regulariser`` ('resolvent' or 'laplacian')."""
    if regulariser == "resolvent":
        return resolvent_mask(evals_source, evals_target)
    if regulariser == "laplacian":
        return laplacian_mask(evals_source, evals_target)
    raise ValueError(f"unknown functional-map regulariser {regulariser!r} (use 'resolvent' or 'laplacian')")


def solve_regularised_map(coeffs_source: torch.Tensor, coeffs_target: torch.Tensor, mask: torch.Tensor,
                          mu: float, ridge: float = 0.0) -> torch.Tensor:
    """``X = argmin ||X D_S - D_T||^2 + mu sum_ij mask_ij |X_ij|^2``, real or complex.

    ``coeffs_source`` D_S ``(k_S, d)``, ``coeffs_target`` D_T ``(k_T, d)``, ``mask`` ``(k_T, k_S)``
    -> X ``(k_T, k_S)``. Row i solves ``(G + mu diag(mask_i) + r I) x_i^H = D_S d_T,i^H`` with the Hermitian
    Gram matrix ``G = D_S D_S^H``; all rows in one batched ``torch.linalg.solve``. ``ridge`` sets
    ``r = ridge * mean(diag G)`` (a Tikhonov term relative to the feature scale, 0 = none): without it G is
    near-singular when features barely project on some basis function, and training blows up.
    """
    gram = coeffs_source @ coeffs_source.conj().transpose(0, 1)                  # (k_S, k_S)
    rhs = coeffs_source @ coeffs_target.conj().transpose(0, 1)                   # (k_S, k_T) = D_S D_T^H
    penalty = mu * mask.to(gram.dtype)
    if ridge > 0:
        penalty = penalty + ridge * torch.diagonal(gram).real.mean().detach()
    systems = gram[None, :, :] + torch.diag_embed(penalty)                       # (k_T, k_S, k_S)
    rows_conj = torch.linalg.solve(systems, rhs.transpose(0, 1)[:, :, None])    # (k_T, k_S, 1) = x_i^H
    return rows_conj[:, :, 0].conj().resolve_conj()


def spectral_coefficients(ops: OperatorTensors, features: torch.Tensor, k: int) -> torch.Tensor:
    """``evecs[:, :k]^T M F`` ``(k, d)`` of features ``(n, d)``."""
    if k > ops.evecs.shape[1]:
        raise ValueError(f"k_fmap={k} exceeds the {ops.evecs.shape[1]} eigenvectors available")
    return ops.evecs[:, :k].transpose(0, 1) @ (ops.mass[:, None] * features)


def gradient_coefficients(ops: OperatorTensors, features: torch.Tensor, k_conn: int) -> torch.Tensor:
    """Complex coefficients ``(k_conn, d)`` of the gradient fields ``grad_x F + i grad_y F`` of features
    ``(n, d)`` in the connection-Laplacian eigenbasis: ``conn_evecs^H M (grad F)``."""
    if ops.conn_evecs is None or k_conn > ops.conn_evecs.shape[1]:
        available = 0 if ops.conn_evecs is None else ops.conn_evecs.shape[1]
        raise ValueError(f"k_conn={k_conn} exceeds the {available} connection eigenvectors available")
    fields = torch.complex(torch.sparse.mm(ops.grad_x, features), torch.sparse.mm(ops.grad_y, features))
    basis = ops.conn_evecs[:, :k_conn]
    return basis.conj().transpose(0, 1) @ (ops.mass[:, None].to(fields.dtype) * fields)


def functional_map(ops_source: OperatorTensors, ops_target: OperatorTensors, features_source: torch.Tensor,
                   features_target: torch.Tensor, *, k: int, mu: float = 1e-3,
                   regulariser: str = "resolvent", ridge: float = 0.0) -> torch.Tensor:
    """``C_ST`` ``(k, k)`` from features ``(n_S, d)``, ``(n_T, d)``, as :func:`matcher.spectral.fmap.solve_functional_map`."""
    mask = commutativity_mask(ops_source.evals[:k], ops_target.evals[:k], regulariser)
    return solve_regularised_map(spectral_coefficients(ops_source, features_source, k),
                                 spectral_coefficients(ops_target, features_target, k), mask, mu, ridge)


def complex_functional_map(ops_source: OperatorTensors, ops_target: OperatorTensors,
                           features_source: torch.Tensor, features_target: torch.Tensor, *, k_conn: int,
                           mu: float = 1e-3, regulariser: str = "resolvent", ridge: float = 0.0) -> torch.Tensor:
    """``Q_ST`` ``(k_conn, k_conn)`` complex from the gradient fields of the features, as
    :func:`matcher.spectral.fmap.solve_complex_functional_map`."""
    mask = commutativity_mask(ops_source.conn_evals[:k_conn], ops_target.conn_evals[:k_conn], regulariser)
    return solve_regularised_map(gradient_coefficients(ops_source, features_source, k_conn),
                                 gradient_coefficients(ops_target, features_target, k_conn), mask, mu, ridge)


# ------------------------------------------------------------------------------------------ losses


@dataclass
class LossSettings:
    """Weights of the unsupervised losses (0 switches a loss off) and the map-layer parameters."""

    weights: dict[str, float]
    k_fmap: int = 30
    k_conn: int = 20
    mu: float = 1e-3
    mu_complex: float = 1e-3
    ridge: float = 0.0
    regulariser: str = "resolvent"
    coupling_temperature: float = 0.07
    coupling_samples: int = 500

    @classmethod
    def from_config(cls, config: dict) -> "LossSettings":
        weights = {name: float(config.get("loss_weights", {}).get(name, 0.0)) for name in LOSS_NAMES}
        unknown = set(config.get("loss_weights", {})) - set(LOSS_NAMES)
        if unknown:
            raise ValueError(f"unknown loss name(s) {sorted(unknown)}; known: {', '.join(LOSS_NAMES)}")
        return cls(weights=weights, k_fmap=int(config["k_fmap"]), k_conn=int(config["k_conn"]),
                   mu=float(config["fmap_mu"]), mu_complex=float(config["complex_fmap_mu"]),
                   ridge=float(config.get("fmap_ridge", 0.0)),
                   regulariser=str(config["fmap_regulariser"]),
                   coupling_temperature=float(config["coupling_temperature"]),
                   coupling_samples=int(config["coupling_samples"]))


def _squared_norm(matrix: torch.Tensor) -> torch.Tensor:
    return (matrix.abs() ** 2).sum() if matrix.is_complex() else (matrix ** 2).sum()


def _identity_defect(matrix: torch.Tensor) -> torch.Tensor:
    """``||X^H X - I||^2`` for X ``(a, b)``."""
    gram = matrix.conj().transpose(0, 1) @ matrix
    return _squared_norm(gram - torch.eye(gram.shape[0], dtype=gram.dtype, device=gram.device))


def soft_pullback_map(ops_source: OperatorTensors, ops_target: OperatorTensors, features_source: torch.Tensor,
                      features_target: torch.Tensor, *, k: int, temperature: float, samples: int,
                      generator: torch.Generator | None = None) -> torch.Tensor:
    """``Phi_T^T M_T Pi_TS Phi_S`` ``(k, k)``: the functional map of the soft point map ``Pi_TS``
    ``(n_T, n_S)`` (row t = softmax over source vertices of ``cos(f_T[t], f_S[s]) / temperature``).

    The sum over target vertices is estimated from ``samples`` target vertices drawn with probability
    proportional to their area (all of them, exactly, when ``samples >= n_T``).
    """
    source = torch.nn.functional.normalize(features_source, dim=1)
    target = torch.nn.functional.normalize(features_target, dim=1)
    n_target = target.shape[0]
    if samples >= n_target:
        rows = torch.arange(n_target, device=target.device)
        weights = ops_target.mass
    else:
        rows = torch.multinomial(ops_target.mass, samples, replacement=True, generator=generator)
        weights = torch.full((samples,), float(ops_target.mass.sum()) / samples, device=target.device)
    soft_map = torch.softmax(target[rows] @ source.transpose(0, 1) / temperature, dim=1)    # (m, n_S)
    pulled = soft_map @ ops_source.evecs[:, :k]                                              # (m, k)
    return ops_target.evecs[rows, :k].transpose(0, 1) @ (weights[:, None] * pulled)          # (k, k)


def unsupervised_losses(ops_source: OperatorTensors, ops_target: OperatorTensors, features_source: torch.Tensor,
                        features_target: torch.Tensor, settings: LossSettings,
                        generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    """The enabled losses of the pair (S, T) with learned features ``(n_S, d)``, ``(n_T, d)``.

    Returns ``{name: scalar tensor}`` for every loss with a positive weight, plus ``"total"`` (the
    weighted sum).
    """
    enabled = {name for name, weight in settings.weights.items() if weight > 0}
    if not enabled:
        raise ValueError("all loss weights are zero: nothing to train")
    k = settings.k_fmap
    common = dict(k=k, mu=settings.mu, regulariser=settings.regulariser, ridge=settings.ridge)
    c_st = functional_map(ops_source, ops_target, features_source, features_target, **common)
    c_ts = functional_map(ops_target, ops_source, features_target, features_source, **common)
    losses: dict[str, torch.Tensor] = {}
    if "ort" in enabled:
        losses["ort"] = _identity_defect(c_st) + _identity_defect(c_ts)
    if "bij" in enabled:
        eye = torch.eye(k, dtype=c_st.dtype, device=c_st.device)
        losses["bij"] = _squared_norm(c_st @ c_ts - eye) + _squared_norm(c_ts @ c_st - eye)
    if "lap" in enabled:
        scale = torch.maximum(ops_source.evals[k - 1], ops_target.evals[k - 1]).clamp(min=1e-30)
        evals_s, evals_t = ops_source.evals[:k] / scale, ops_target.evals[:k] / scale
        losses["lap"] = (_squared_norm(c_st * evals_s[None, :] - evals_t[:, None] * c_st)
                         + _squared_norm(c_ts * evals_t[None, :] - evals_s[:, None] * c_ts))
    if "q_ort" in enabled:
        complex_common = dict(k_conn=settings.k_conn, mu=settings.mu_complex, regulariser=settings.regulariser,
                              ridge=settings.ridge)
        q_st = complex_functional_map(ops_source, ops_target, features_source, features_target, **complex_common)
        q_ts = complex_functional_map(ops_target, ops_source, features_target, features_source, **complex_common)
        losses["q_ort"] = _identity_defect(q_st) + _identity_defect(q_ts)
    if "coupling" in enabled:
        soft = dict(k=k, temperature=settings.coupling_temperature, samples=settings.coupling_samples,
                    generator=generator)
        losses["coupling"] = (
            _squared_norm(c_st - soft_pullback_map(ops_source, ops_target, features_source, features_target, **soft))
            + _squared_norm(c_ts - soft_pullback_map(ops_target, ops_source, features_target, features_source, **soft)))
    losses["total"] = sum(settings.weights[name] * value for name, value in losses.items())
    return losses
