"""Losses of the paper: soft Jaccard (Eqs. 1, 4), LSGAN (Eqs. 2, 3) and the point-cloud loss (Eq. 6).

All return scalar tensors (batch means) unless noted.
"""

from __future__ import annotations

import torch

from vihope.models.rotation import quat_to_matrix_torch

__all__ = ["jaccard_loss", "lsgan_discriminator_loss", "lsgan_generator_loss", "point_cloud_distances",
           "point_cloud_loss"]


def jaccard_loss(pred: torch.Tensor, target: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Soft Jaccard loss ``1 - |V ∩ V̂| / |V ∪ V̂|`` with ``∩ = Σ p t`` and ``∪ = Σ (p + t - p t)``.

    Args:
        pred: ``(B, ...)`` occupancy probabilities in [0, 1] (apply a sigmoid to logits first).
        target: ``(B, ...)`` 0/1 occupancy (bool or float).
    Returns:
        mean over the batch of the per-sample loss; two empty grids give 0.
    """
    if pred.shape != target.shape:
        raise ValueError(f"pred and target must have the same shape, got {tuple(pred.shape)} and {tuple(target.shape)}")
    p = pred.flatten(1)
    t = target.flatten(1).to(p.dtype)
    inter = (p * t).sum(dim=1)
    union = (p + t - p * t).sum(dim=1)
    return (1.0 - (inter + eps) / (union + eps)).mean()


def lsgan_discriminator_loss(score_real: torch.Tensor, score_fake: torch.Tensor) -> torch.Tensor:
    """``E[(F(real) - 1)^2] + E[F(fake)^2]`` (Eq. 2)."""
    return ((score_real - 1.0) ** 2).mean() + (score_fake ** 2).mean()


def lsgan_generator_loss(score_fake: torch.Tensor) -> torch.Tensor:
    """``E[(F(G(.)) - 1)^2]`` (Eq. 3)."""
    return ((score_fake - 1.0) ** 2).mean()


def point_cloud_distances(model_points: torch.Tensor, q_true: torch.Tensor, t_true: torch.Tensor,
                          q_est: torch.Tensor, t_est: torch.Tensor, symmetric: torch.Tensor | None = None) -> torch.Tensor:
    """Per-sample ADD / ADD-S ``(B,)`` in the units of the points.

    Args:
        model_points: ``(B, M, 3)`` object-frame points ``K``.
        q_true, q_est: ``(B, 4)`` wxyz quaternions; t_true, t_est: ``(B, 3)`` translations (the
            paper's residuals ``t - mu^p`` give the same distances as absolute translations).
        symmetric: ``(B,)`` bool; True rows use ADD-S (mean distance from each true point to the
            nearest estimated point), the others ADD (mean distance between corresponding points).
    """
    if model_points.ndim != 3 or model_points.shape[-1] != 3:
        raise ValueError(f"model_points must be (B, M, 3), got {tuple(model_points.shape)}")
    r_true, r_est = quat_to_matrix_torch(q_true), quat_to_matrix_torch(q_est)
    x_true = model_points @ r_true.transpose(1, 2) + t_true[:, None, :]
    x_est = model_points @ r_est.transpose(1, 2) + t_est[:, None, :]
    add = torch.linalg.vector_norm(x_true - x_est, dim=-1).mean(dim=1)
    if symmetric is None or not bool(symmetric.any()):
        return add
    sym = symmetric.bool()
    d = torch.cdist(x_true[sym], x_est[sym])                                  # (S, M, M)
    add_s = d.amin(dim=2).mean(dim=1)
    out = add.clone()
    out[sym] = add_s
    return out


def point_cloud_loss(model_points: torch.Tensor, q_true: torch.Tensor, t_true: torch.Tensor, q_est: torch.Tensor,
                     t_est: torch.Tensor, symmetric: torch.Tensor | None = None) -> torch.Tensor:
    """Mean of :func:`point_cloud_distances` over the batch (Eq. 6; ADD-S on symmetric rows)."""
    return point_cloud_distances(model_points, q_true, t_true, q_est, t_est, symmetric).mean()
