"""Turning a preprocessed batch into network inputs: the partial cloud, its normalisation, voxels, image.

A batch is a dict of tensors stacked from :func:`vihope.preprocess.preprocess_frame` outputs
(``rgb_crop (B,S,S,3) uint8``, ``depth_points (B,Pd,3)``, ``depth_count (B,)``,
``tactile_points (B,Pt,3)``, ``tactile_count (B,)``; ``crop_box (B,4)`` and ``K (B,3,3)`` where a
model projects points). The SAME functions serve training targets (the dataset) and inference.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from vihope.voxels import DEFAULT_OUTLIER_RADIUS, gate_outliers, masked_cloud_stats, voxelize_torch

if TYPE_CHECKING:
    from vihope.models.config import ModelConfig

__all__ = ["PartialCloud", "partial_cloud", "model_cloud", "image_tensor", "MIN_POINTS", "IMAGE_MEAN", "IMAGE_STD"]

#: Fewest partial-cloud points for a usable frame (fewer -> PoseEstimate.invalid / dropped sample).
MIN_POINTS = 5

IMAGE_MEAN = (0.485, 0.456, 0.406)
IMAGE_STD = (0.229, 0.224, 0.225)


class PartialCloud:
    """The partial visuotactile cloud ``P^p = P^D ∪ P^T`` of a batch and its normalisation.

    Attributes:
        points: ``(B, N, 3)`` camera frame (m), ``N = Pd + Pt``.
        valid: ``(B, N)`` bool.
        is_tactile: ``(B, N)`` bool, True on tactile rows.
        mu: ``(B, 3)`` centroid ``mu^p`` (m). sigma: ``(B,)`` farthest distance ``sigma^p`` (m).
        count: ``(B,)`` valid points per sample.
        depth_rows: the leading rows that can hold depth points (tactile rows only after them; default
            all ``N``), so that the features of the depth points alone skip the tactile rows.
    """

    def __init__(self, points: torch.Tensor, valid: torch.Tensor, is_tactile: torch.Tensor,
                 depth_rows: int | None = None) -> None:
        self.points, self.valid, self.is_tactile = points, valid, is_tactile
        self.depth_rows = points.shape[1] if depth_rows is None else int(depth_rows)
        self.mu, self.sigma = masked_cloud_stats(points, valid)
        self.count = valid.sum(dim=1)
        self._normalized: torch.Tensor | None = None

    def normalized(self) -> torch.Tensor:
        """``(B, N, 3)`` points in the normalised frame (invalid rows are garbage; use ``valid``).

        Computed once (the voxels, the colour grid and the surface feature all read it); a cloud's
        tensors are not meant to change after construction."""
        if self._normalized is None:
            self._normalized = (self.points - self.mu[:, None, :]) / self.sigma[:, None, None]
        return self._normalized

    def visible_depth(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The first :attr:`depth_rows` rows, which hold every depth point: ``(points (B, Nd, 3) m,
        visible (B, Nd) bool (valid and not tactile), normalized (B, Nd, 3))``, views."""
        n = self.depth_rows
        return self.points[:, :n], (self.valid & ~self.is_tactile)[:, :n], self.normalized()[:, :n]

    def voxels(self, resolution: int, extent: float) -> torch.Tensor:
        """``(B, R, R, R)`` float 0/1 occupancy ``V^p``."""
        return voxelize_torch(self.normalized(), self.valid, resolution, extent)

    @property
    def usable(self) -> torch.Tensor:
        """``(B,)`` bool: at least :data:`MIN_POINTS` points."""
        return self.count >= MIN_POINTS


def _rows_valid(count: torch.Tensor, n: int) -> torch.Tensor:
    return torch.arange(n, device=count.device)[None, :] < count.reshape(-1, 1)


def partial_cloud(batch: dict[str, torch.Tensor], use_depth: bool = True, use_tactile: bool = True,
                  outlier_radius: float = DEFAULT_OUTLIER_RADIUS) -> PartialCloud:
    """Assemble ``P^p`` from a batch, keeping only the enabled modalities (ablations drop one).

    Depth points farther than ``outlier_radius`` (m; ``VoxelConfig.outlier_radius``) from the depth
    points' median are left out (:func:`vihope.voxels.gate_outliers`: a mask bleeding onto the
    background); tactile points are contacts and are all kept."""
    d, t = batch["depth_points"].float(), batch["tactile_points"].float()
    dv = gate_outliers(d, _rows_valid(batch["depth_count"], d.shape[1]) & use_depth, outlier_radius)
    tv = _rows_valid(batch["tactile_count"], t.shape[1]) & use_tactile
    points = torch.cat([d, t], dim=1)
    valid = torch.cat([dv, tv], dim=1)
    is_tactile = torch.cat([torch.zeros_like(dv), torch.ones_like(tv)], dim=1)
    return PartialCloud(points, valid, is_tactile, depth_rows=d.shape[1])


def model_cloud(batch: dict[str, torch.Tensor], config: "ModelConfig") -> PartialCloud:
    """:func:`partial_cloud` with ``config``'s modalities and outlier radius: the cloud every model, and
    every fit on a model's outputs, reads."""
    return partial_cloud(batch, config.use_depth, config.use_tactile, config.voxel.outlier_radius)


def image_tensor(rgb_crop: torch.Tensor) -> torch.Tensor:
    """``(B, S, S, 3)`` uint8 (or float in [0, 1]) -> ``(B, 3, S, S)`` float, ImageNet-normalised."""
    x = rgb_crop.permute(0, 3, 1, 2)
    x = x.float() / 255.0 if not x.is_floating_point() else x
    mean = torch.tensor(IMAGE_MEAN, device=x.device, dtype=x.dtype).view(1, 3, 1, 1)
    std = torch.tensor(IMAGE_STD, device=x.device, dtype=x.dtype).view(1, 3, 1, 1)
    return (x - mean) / std
