"""Point-cloud baselines: ViTa-style and DenseFusion-style pose regression (no shape completion).

Both embed every point of the normalised partial cloud with a shared PointNet-like MLP (input:
xyz + a tactile flag), fuse with image features and regress the pose directly (translation
residual in units of sigma^p, quaternion), trained with the same point-cloud loss as ViHOPE.

- ViTa-style (``kind="vita"``): per-point geometry features concatenated with the GLOBAL image
  feature and the max-pooled global geometry feature, then a second per-point MLP and max pool.
- DenseFusion-style (``kind="densefusion"``, RGB + depth only): per-point geometry features fused
  with the PER-PIXEL colour feature sampled (bilinear) at each point's projection into the crop,
  then the same second stage. Simplified: one global regression instead of per-point votes with
  confidences, and no iterative refinement.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from vihope.models.config import ModelConfig
from vihope.models.image_encoder import build_image_encoder
from vihope.models.inputs import image_tensor, model_cloud
from vihope.models.head_ensemble import build_pose_heads
from vihope.models.pose_heads import head_outputs

__all__ = ["PointFusionNet", "project_to_crop", "even_point_subset"]


def even_point_subset(valid: torch.Tensor, n: int, centred: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices ``(B, n)`` of ``n`` evenly spaced valid points per row (repeats when fewer), and their validity.

    The ``j``-th pick is valid point ``floor(j c / n)`` of a row's ``c``, or with ``centred`` the middle
    of its stride, ``floor((j + 1/2) c / n)`` (the pose refiner's rows). A row without valid points gives
    index 0, marked invalid."""
    if valid.ndim != 2 or isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"even_point_subset expects (B, N) valid and n >= 1, got {tuple(valid.shape)} and {n!r}")
    order = torch.argsort((~valid).to(torch.int8), dim=1, stable=True)        # valid rows first, in order
    count = valid.sum(dim=1, keepdim=True)
    j = torch.arange(n, device=valid.device)[None, :]
    pick = ((2 * j + 1) * count) // (2 * n) if centred else (j * count) // n    # (B, n) in [0, count)
    idx = order.gather(1, pick)
    return idx, valid.gather(1, idx)


def project_to_crop(points: torch.Tensor, K: torch.Tensor, crop_box: torch.Tensor) -> torch.Tensor:
    """Crop coordinates in ``[-1, 1]`` (grid_sample convention, x = u) of camera points ``(B, N, 3)``."""
    z = points[..., 2].clamp_min(1e-6)
    u = K[:, None, 0, 0] * points[..., 0] / z + K[:, None, 0, 2]
    v = K[:, None, 1, 1] * points[..., 1] / z + K[:, None, 1, 2]
    box = crop_box.float()
    gu = (u + 0.5 - box[:, None, 0]) / (box[:, None, 2] - box[:, None, 0]) * 2 - 1
    gv = (v + 0.5 - box[:, None, 1]) / (box[:, None, 3] - box[:, None, 1]) * 2 - 1
    return torch.stack([gu, gv], dim=-1)


def _pointwise(dims: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(dims[:-1], dims[1:]):
        layers += [nn.Conv1d(a, b, 1), nn.BatchNorm1d(b), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def _masked_max(x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """``(B, C, N)`` features, ``(B, N)`` mask -> ``(B, C)`` max over the valid points (0 when none)."""
    x = x.masked_fill(~valid[:, None, :], float("-inf")).amax(dim=2)
    return torch.where(torch.isfinite(x), x, torch.zeros_like(x))


class PointFusionNet(nn.Module):
    """ViTa-style / DenseFusion-style pose regressor. Output keys as :class:`ViHOPENet` minus shape."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if config.kind not in ("vita", "densefusion"):
            raise ValueError(f"PointFusionNet needs kind 'vita' or 'densefusion', got {config.kind!r}")
        self.config = config
        self.dense = config.kind == "densefusion"
        pf = config.point_feature_dim
        self.image_encoder = build_image_encoder(config.image_channels, config.image_feature_dim,
                                                 config.image_dropout, config.resnet34_weights)
        self.point_mlp1 = _pointwise([4, 64, pf])
        fused_in = pf + (self.image_encoder.map_channels if self.dense else 0)
        self.point_mlp2 = _pointwise([fused_in + pf + config.image_feature_dim, 128, 128])
        self.heads = build_pose_heads(128 + config.image_feature_dim + 4, config)

    @property
    def head_geometry_columns(self) -> tuple[int, int]:
        """``[start, stop)`` of ``mu^p, sigma^p`` (metres) in the heads' input."""
        start = 128 + self.config.image_feature_dim
        return start, start + 4

    def forward(self, batch: dict[str, torch.Tensor], decode: bool = False) -> dict[str, torch.Tensor]:
        cfg = self.config
        cloud = model_cloud(batch, cfg)
        idx, valid = even_point_subset(cloud.valid, cfg.point_samples)
        pts = cloud.points.gather(1, idx[..., None].expand(-1, -1, 3))
        flag = cloud.is_tactile.gather(1, idx)
        norm = (pts - cloud.mu[:, None, :]) / cloud.sigma[:, None, None]
        x = torch.cat([norm, flag[..., None].float()], dim=-1)
        x = x.masked_fill(~valid[..., None], 0.0).transpose(1, 2)             # (B, 4, n)
        geo = self.point_mlp1(x)                                              # (B, pf, n)
        f_i, fmap = self.image_encoder.feature_map(image_tensor(batch["rgb_crop"]))
        per_point = [geo]
        if self.dense:
            grid = project_to_crop(pts, batch["K"].float(), batch["crop_box"])[:, :, None, :]
            per_point.append(F.grid_sample(fmap, grid, align_corners=False)[..., 0])  # (B, C, n)
        n = geo.shape[2]
        glob = _masked_max(geo, valid)
        per_point += [glob[..., None].expand(-1, -1, n), f_i[..., None].expand(-1, -1, n)]
        fused = _masked_max(self.point_mlp2(torch.cat(per_point, dim=1)), valid)
        feats = torch.cat([fused, f_i, cloud.mu, cloud.sigma[:, None]], dim=1)
        return {**head_outputs(self.heads, feats, cloud.mu, cloud.sigma), "image_feature": f_i,
                "mu": cloud.mu, "sigma": cloud.sigma, "usable": cloud.usable}
