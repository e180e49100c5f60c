"""Pose MLPs ``T^t`` [512, 256, 32, 3] and ``T^r`` [512, 256, 32, 4] (paper Sec. III-B).

Input: ``concat(l̂^c, f_i, mu^p, sigma^p, l^p)`` (``f_i`` left out for No-Vis-MLP). ``T^t`` gives the
translation residual ``t - mu^p`` in units of ``sigma^p`` (so ``t̂ = mu^p + sigma^p * T^t(.)``,
which keeps the regression scale-free); ``T^r`` gives a quaternion, normalised.
"""

from __future__ import annotations

import torch
from torch import nn

from vihope.models.rotation import normalize_quat_torch

__all__ = ["mlp", "PoseHeads"]


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int) -> nn.Sequential:
    """``Linear -> ReLU`` per hidden width, then a linear output layer."""
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(in_dim, h), nn.ReLU(inplace=True)]
        in_dim = h
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


class PoseHeads(nn.Module):
    """``(features (B, D), mu (B, 3), sigma (B,)) -> (position (B, 3) m, quaternion (B, 4) unit)``."""

    def __init__(self, in_dim: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.in_dim = in_dim
        self.translation = mlp(in_dim, hidden, 3)
        self.rotation = mlp(in_dim, hidden, 4)
        with torch.no_grad():  # start at the identity rotation and zero residual
            self.rotation[-1].bias.copy_(torch.tensor([1.0, 0.0, 0.0, 0.0]))
            self.translation[-1].weight.mul_(0.1)
            self.translation[-1].bias.zero_()

    def forward(self, features: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if features.ndim != 2 or features.shape[1] != self.in_dim:
            raise ValueError(f"PoseHeads expects (B, {self.in_dim}) features, got {tuple(features.shape)}")
        position = mu + sigma[:, None] * self.translation(features)
        return position, normalize_quat_torch(self.rotation(features))
