"""Watkins-Valls-style voxel-to-voxel shape completion (the paper's Table I baseline).

A 3D CNN maps the partial occupancy (two channels: depth voxels and tactile voxels, as in
Watkins-Valls et al. 2019) straight to the complete occupancy through a dense bottleneck, at the
same 32^3 resolution as ViHOPE (the paper's minor modification of the original 40^3). No pose.
"""

from __future__ import annotations

import torch
from torch import nn

from vihope.models.autoencoder import VoxelDecoder, VoxelEncoder
from vihope.models.config import ModelConfig
from vihope.models.inputs import model_cloud
from vihope.voxels import voxelize_torch

__all__ = ["VoxelCompletionCNN"]

_BOTTLENECK = 512


class VoxelCompletionCNN(nn.Module):
    """``batch -> voxel_logits (B, R, R, R)`` of the complete shape (plus the normalisation)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if config.kind != "voxel_cnn":
            raise ValueError(f"VoxelCompletionCNN needs kind 'voxel_cnn', got {config.kind!r}")
        self.config = config
        r = config.voxel.resolution
        self.encoder = VoxelEncoder(r, config.ae_channels, _BOTTLENECK, in_channels=2)
        self.decoder = VoxelDecoder(r, config.ae_channels, _BOTTLENECK)

    def forward(self, batch: dict[str, torch.Tensor], decode: bool = True) -> dict[str, torch.Tensor]:
        cfg = self.config
        cloud = model_cloud(batch, cfg)
        pts = cloud.normalized()
        r, e = cfg.voxel.resolution, cfg.voxel.extent
        vd = voxelize_torch(pts, cloud.valid & ~cloud.is_tactile, r, e)
        vt = voxelize_torch(pts, cloud.valid & cloud.is_tactile, r, e)
        latent = self.encoder(torch.stack([vd, vt], dim=1))
        return {"voxel_logits": self.decoder(latent), "latent": latent, "mu": cloud.mu,
                "sigma": cloud.sigma, "usable": cloud.usable}
