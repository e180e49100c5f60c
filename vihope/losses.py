"""Losses of the paper: soft Jaccard (Eqs. 1, 4), LSGAN (Eqs. 2, 3) and the point-cloud loss (Eq. 6),
plus this project's auxiliary symmetric rotation loss.

All return scalar tensors (batch means) unless noted.
"""

from __future__ import annotations

import torch

from vihope.models.rotation import quat_to_matrix_torch

__all__ = ["jaccard_loss", "lsgan_discriminator_loss", "lsgan_generator_loss", "point_cloud_distances",
           "point_cloud_loss", "symmetric_rotation_loss",
           "symmetric_rotation_errors"]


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
    # Distances do not change when both clouds move by -t_true; near the origin cdist's matrix-product
    # path keeps its precision (at 0.4 m from the camera it left ~20 um between identical clouds).
    origin = t_true[sym][:, None, :]
    d = torch.cdist(x_true[sym] - origin, x_est[sym] - origin)                # (S, M, M)
    add_s = d.amin(dim=2).mean(dim=1)
    out = add.clone()
    out[sym] = add_s
    return out


def point_cloud_loss(model_points: torch.Tensor, q_true: torch.Tensor, t_true: torch.Tensor, q_est: torch.Tensor,
                     t_est: torch.Tensor, symmetric: torch.Tensor | None = None) -> torch.Tensor:
    """Mean of :func:`point_cloud_distances` over the batch (Eq. 6; ADD-S on symmetric rows)."""
    return point_cloud_distances(model_points, q_true, t_true, q_est, t_est, symmetric).mean()


def symmetric_rotation_loss(r_est: torch.Tensor, r_true: torch.Tensor, sym_rotations: torch.Tensor,
                            sym_axis: torch.Tensor, has_axis: torch.Tensor) -> torch.Tensor:
    """Batch mean of :func:`symmetric_rotation_errors`."""
    return symmetric_rotation_errors(r_est, r_true, sym_rotations, sym_axis, has_axis).mean()


def symmetric_rotation_errors(r_est: torch.Tensor, r_true: torch.Tensor, sym_rotations: torch.Tensor,
                              sym_axis: torch.Tensor, has_axis: torch.Tensor) -> torch.Tensor:
    """``(B,)`` squared Frobenius rotation error, minimised over each object's symmetries.

    Per sample, the loss is ``min_k ||R_est - R_true S_k||_F^2`` over the discrete symmetries ``S_k``
    (identity included); for an object with a continuous axis ``a`` only the axis direction counts,
    ``min_k 3 ||R_est a - R_true S_k a||^2`` (scaled by 3 to match the full-matrix range [0, 12]).
    Unlike the point-cloud loss it does not shrink with the object's size and has no flat regions
    far from the optimum, which makes rotation learnable on a short CPU budget (see the model card).

    Args:
        r_est, r_true: ``(B, 3, 3)`` rotation matrices.
        sym_rotations: ``(B, K, 3, 3)`` symmetry rotations per sample (identity-padded).
        sym_axis: ``(B, 3)`` unit axes; has_axis: ``(B,)`` bool, True where the axis applies.
    """
    if r_est.shape != r_true.shape or r_est.shape[-2:] != (3, 3):
        raise ValueError(f"r_est and r_true must both be (B, 3, 3), got {tuple(r_est.shape)} and {tuple(r_true.shape)}")
    b = r_est.shape[0]
    if sym_rotations.ndim != 4 or sym_rotations.shape[0] != b or sym_rotations.shape[-2:] != (3, 3):
        raise ValueError(f"sym_rotations must be (B={b}, K, 3, 3), got {tuple(sym_rotations.shape)}")
    if sym_axis.shape != (b, 3) or has_axis.shape != (b,):
        raise ValueError(f"sym_axis must be (B={b}, 3) and has_axis (B,), got {tuple(sym_axis.shape)} and "
                         f"{tuple(has_axis.shape)}")
    cand = r_true[:, None] @ sym_rotations                                     # (B, K, 3, 3)
    full = ((r_est[:, None] - cand) ** 2).sum(dim=(-1, -2))                    # (B, K)
    est_axis = (r_est @ sym_axis[..., None])[..., 0]                           # (B, 3)
    true_axis = (cand @ sym_axis[:, None, :, None])[..., 0]                    # (B, K, 3)
    axis_only = 3.0 * ((est_axis[:, None] - true_axis) ** 2).sum(dim=-1)       # (B, K)
    per = torch.where(has_axis[:, None], axis_only, full)
    return per.min(dim=1).values
