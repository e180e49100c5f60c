"""The latent cGAN (paper Sec. III-A.2): generator ``G(l^p, f_i) -> l̂^c`` and discriminator ``F(l, f_i)``.

Both are MLPs; with ``condition_dim = 0`` (the No-Vis-GAN ablation) they ignore the image. The
discriminator outputs an unbounded score (LSGAN: least-squares targets 1 real / 0 fake).
The generator predicts a residual on the partial latent: ``l̂^c = l^p + MLP(l^p, f_i)``.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["LatentGenerator", "LatentDiscriminator"]


def _cat(latent: torch.Tensor, condition: torch.Tensor | None, condition_dim: int) -> torch.Tensor:
    if condition_dim == 0:
        return latent
    if condition is None or condition.shape[-1] != condition_dim:
        raise ValueError(f"expected an image condition of size {condition_dim}, got "
                         f"{None if condition is None else tuple(condition.shape)}")
    return torch.cat([latent, condition], dim=-1)


class LatentGenerator(nn.Module):
    """``(l^p (B, L), f_i (B, F) or None) -> l̂^c (B, L)``."""

    def __init__(self, latent_dim: int, condition_dim: int, hidden: int) -> None:
        super().__init__()
        self.condition_dim = condition_dim
        self.net = nn.Sequential(
            nn.Linear(latent_dim + condition_dim, hidden), nn.LayerNorm(hidden), nn.ReLU(inplace=True),
            nn.Linear(hidden, hidden), nn.LayerNorm(hidden), nn.ReLU(inplace=True),
            nn.Linear(hidden, latent_dim))

    def forward(self, latent_partial: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        return latent_partial + self.net(_cat(latent_partial, condition, self.condition_dim))


class LatentDiscriminator(nn.Module):
    """``(l (B, L), f_i (B, F) or None) -> score (B,)`` (real ≈ 1, fake ≈ 0 under LSGAN)."""

    def __init__(self, latent_dim: int, condition_dim: int, hidden: int) -> None:
        super().__init__()
        self.condition_dim = condition_dim
        self.net = nn.Sequential(
            nn.Linear(latent_dim + condition_dim, hidden), nn.LeakyReLU(0.2, inplace=True),
            nn.Linear(hidden, hidden // 2), nn.LeakyReLU(0.2, inplace=True),
            nn.Linear(hidden // 2, 1))

    def forward(self, latent: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        return self.net(_cat(latent, condition, self.condition_dim))[:, 0]
