"""The voxel autoencoder ``E_AE`` / ``D_AE`` (paper Sec. III-A.1): 3D conv/deconv, BatchNorm + ReLU.

Each encoder layer is ``Conv3d(k=4, s=2, p=1) -> BatchNorm3d -> ReLU`` (halving the grid), then a
linear map to the latent ``l_v`` (no BN/ReLU on the latent itself, so it can take any sign). The
decoder mirrors it with ``ConvTranspose3d -> BatchNorm3d -> ReLU`` layers up to half the output
resolution and ends with a "voxel shuffle": a 1x1x1 convolution to 8 channels whose values fill the
2x2x2 sub-cells of each cell (the 3D analogue of pixel shuffle). That last layer replaces a final
transposed convolution, which alone took ~2.3 ms of the ~4.4 ms decoder time at batch 1 on this CPU.
The output is occupancy logits (no BN/ReLU; apply a sigmoid for probabilities).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["VoxelEncoder", "VoxelDecoder"]


class VoxelEncoder(nn.Module):
    """``(B, C_in, R, R, R)`` occupancy -> ``(B, latent_dim)`` latent."""

    def __init__(self, resolution: int, channels: tuple[int, ...], latent_dim: int, in_channels: int = 1) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = in_channels
        for c in channels:
            layers += [nn.Conv3d(c_in, c, 4, 2, 1, bias=False), nn.BatchNorm3d(c), nn.ReLU(inplace=True)]
            c_in = c
        self.features = nn.Sequential(*layers)
        self.resolution = resolution
        self.in_channels = in_channels
        side = resolution // 2 ** len(channels)
        self.fc = nn.Linear(c_in * side ** 3, latent_dim)

    def forward(self, voxels: torch.Tensor) -> torch.Tensor:
        if voxels.ndim == 4:
            voxels = voxels[:, None]
        r = self.resolution
        if voxels.shape[1:] != (self.in_channels, r, r, r):
            raise ValueError(f"VoxelEncoder expects (B, {self.in_channels}, {r}, {r}, {r}) voxels, got {tuple(voxels.shape)}")
        return self.fc(self.features(voxels).flatten(1))


class VoxelDecoder(nn.Module):
    """``(B, latent_dim)`` latent -> ``(B, R, R, R)`` occupancy logits."""

    def __init__(self, resolution: int, channels: tuple[int, ...], latent_dim: int) -> None:
        super().__init__()
        rev = list(reversed(channels))
        self.side = resolution // 2 ** len(channels)
        self.c0 = rev[0]
        self.fc = nn.Linear(latent_dim, rev[0] * self.side ** 3)
        self.bn0 = nn.BatchNorm3d(rev[0])
        layers: list[nn.Module] = []
        for c_in, c_out in zip(rev[:-1], rev[1:]):
            layers += [nn.ConvTranspose3d(c_in, c_out, 4, 2, 1, bias=False), nn.BatchNorm3d(c_out),
                       nn.ReLU(inplace=True)]
        self.deconv = nn.Sequential(*layers)
        self.shuffle = nn.Conv3d(rev[-1], 8, 1)
        with torch.no_grad():  # occupancy is sparse (~5-15 % of cells): start near p = 0.12
            self.shuffle.bias.fill_(-2.0)
        self.latent_dim = latent_dim
        self.resolution = resolution

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        if latent.ndim != 2 or latent.shape[1] != self.latent_dim:
            raise ValueError(f"VoxelDecoder expects (B, {self.latent_dim}) latents, got {tuple(latent.shape)}")
        s = self.side
        x = torch.relu(self.bn0(self.fc(latent).view(-1, self.c0, s, s, s)))
        y = self.shuffle(self.deconv(x))                       # (B, 8, R/2, R/2, R/2)
        b, h = y.shape[0], self.resolution // 2
        y = y.view(b, 2, 2, 2, h, h, h).permute(0, 4, 1, 5, 2, 6, 3)  # (B, h, 2, h, 2, h, 2)
        return y.reshape(b, self.resolution, self.resolution, self.resolution)
