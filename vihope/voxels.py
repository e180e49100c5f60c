"""Point-cloud normalisation and occupancy voxels in the paper's normalised frame.

A cloud is centred on its centroid ``mu`` and scaled by its farthest-point distance ``sigma``;
the grid covers ``[-extent, extent]^3`` with ``resolution`` cells per axis, voxel ``[i, j, k]``
holding the points with ``floor((p + extent) / (2 * extent) * R) == (i, j, k)`` (x, y, z order);
points outside the grid are dropped.

Extent (see :class:`VoxelConfig`): DESIGN.md says [-1, 1]^3, but the complete shape is normalised
with the PARTIAL cloud's ``mu``/``sigma``, so under occlusion it exceeds ``[-1, 1]^3``; the default
extent 1.5 comes from a measurement of the share of complete-shape points that fall outside
(numbers at :data:`DEFAULT_EXTENT`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["VoxelConfig", "DEFAULT_EXTENT", "DEFAULT_OUTLIER_RADIUS", "MIN_SIGMA", "distances_from_median",
           "gate_outliers", "normalize_cloud", "voxelize", "voxel_centers", "voxels_to_points", "fraction_outside",
           "masked_cloud_stats", "voxelize_torch", "bin_grid_coordinates"]

#: Grid half-width in normalised units. The complete shape is normalised by the PARTIAL cloud's
#: sigma^p, so it can exceed [-1, 1]^3. Measured share of complete-shape samples outside the grid
#: (simulator data, mustard bottle + scissors, 151 frames, mean occlusion 0.3; train/val/test):
#: extent 1.0: 4.4/11.9/7.5 %; 1.25: 2.4/7.5/4.7 %; 1.5: 1.5/5.7/2.9 %; 2.0: 1.2/3.4/0.5 %
#: (synthetic boxes/cylinders: 2.3-3.2 % at 1.0, <= 0.35 % at 1.5). 1.5 removes most of the
#: clipping while keeping ~21 cells across a unit-radius shape (2.0 would leave 16); the rest is
#: a tail of frames whose partial cloud is a small patch (sigma^p << object size).
DEFAULT_EXTENT = 1.5

#: Depth points farther than this (m) from the depth cloud's coordinate-wise median are not part of
#: the partial cloud (:attr:`VoxelConfig.outlier_radius`). A segmentation mask that bleeds by a pixel
#: onto the background behind the object puts a few points 0.3-0.6 m behind it, and the
#: farthest-point ``sigma^p`` follows them: on the sensor-noise data (``vihope-data generate
#: --mask-noise 0.3``, validation split) sigma^p's 90th percentile is 0.457 m against 0.132 m on
#: exact masks. No point of an exact mask is that far: the largest distance from the median on
#: 78,470 frames of the default objects (validation, test, three train batches) is 0.200 m, so 0.25
#: changes no frame of exact data, and on the noisy validation split it brings sigma^p's 90th
#: percentile back to 0.129 m (``python scripts/depth_outliers.py``). Objects longer than about
#: 0.25 m need a larger radius (or 0, which keeps every point).
DEFAULT_OUTLIER_RADIUS = 0.25

#: Smallest ``sigma`` (m) used for normalisation, so that a one-point cloud does not divide by 0.
MIN_SIGMA = 1e-4


@dataclass(frozen=True)
class VoxelConfig:
    """Occupancy grid of the normalised frame.

    Attributes:
        resolution: cells per axis ``R``, in [8, 128].
        extent: the grid spans ``[-extent, extent]^3`` normalised units, in (0, 4].
        outlier_radius: depth points farther than this (m) from the depth cloud's coordinate-wise
            median are dropped before the normalisation (:data:`DEFAULT_OUTLIER_RADIUS`); 0 keeps
            every point. In [0, 10].
    """

    resolution: int = 32
    extent: float = DEFAULT_EXTENT
    outlier_radius: float = DEFAULT_OUTLIER_RADIUS

    def __post_init__(self) -> None:
        if isinstance(self.resolution, bool) or not isinstance(self.resolution, (int, np.integer)) \
                or not 8 <= int(self.resolution) <= 128:
            raise ValueError(f"VoxelConfig.resolution must be an integer in [8, 128], got {self.resolution!r}")
        if not isinstance(self.extent, (int, float)) or not 0.0 < float(self.extent) <= 4.0:
            raise ValueError(f"VoxelConfig.extent must be a number in (0, 4], got {self.extent!r}")
        if isinstance(self.outlier_radius, bool) or not isinstance(self.outlier_radius, (int, float)) \
                or not 0.0 <= float(self.outlier_radius) <= 10.0:
            raise ValueError(f"VoxelConfig.outlier_radius must be a number of metres in [0, 10] (0 keeps every "
                             f"point), got {self.outlier_radius!r}")

    def to_dict(self) -> dict:
        """JSON-friendly form."""
        return dataclasses.asdict(self)


def normalize_cloud(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre ``points (N, 3)`` on their centroid and scale by the farthest distance.

    Returns:
        ``(normalized (N, 3) float64, mu (3,) m, sigma m)``; ``sigma >= MIN_SIGMA``.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    if pts.shape[0] == 0:
        raise ValueError("cannot normalise an empty point cloud (N = 0); check the mask and tactile points")
    mu = pts.mean(axis=0)
    sigma = max(float(np.linalg.norm(pts - mu, axis=1).max()), MIN_SIGMA)
    return (pts - mu) / sigma, mu, sigma


def _check_grid(resolution: int, extent: float) -> None:
    VoxelConfig(resolution=int(resolution), extent=float(extent))


def voxelize(points_normalized: np.ndarray, resolution: int = 32, extent: float = DEFAULT_EXTENT) -> np.ndarray:
    """Occupancy ``(R, R, R) bool`` of normalised points ``(N, 3)``; points outside the grid dropped."""
    _check_grid(resolution, extent)
    pts = np.asarray(points_normalized, dtype=np.float64).reshape(-1, 3)
    idx = np.floor((pts + extent) / (2.0 * extent) * resolution).astype(np.int64)
    keep = np.all((idx >= 0) & (idx < resolution), axis=1)
    grid = np.zeros((resolution,) * 3, dtype=bool)
    i = idx[keep]
    grid[i[:, 0], i[:, 1], i[:, 2]] = True
    return grid


def voxel_centers(resolution: int = 32, extent: float = DEFAULT_EXTENT) -> np.ndarray:
    """Centres ``(R, R, R, 3)`` of the cells in normalised units, indexed like :func:`voxelize`."""
    _check_grid(resolution, extent)
    c = (np.arange(resolution) + 0.5) / resolution * 2.0 * extent - extent
    return np.stack(np.meshgrid(c, c, c, indexing="ij"), axis=-1)


def voxels_to_points(voxels: np.ndarray, mu: np.ndarray, sigma: float,
                     extent: float = DEFAULT_EXTENT) -> np.ndarray:
    """Camera-frame centres ``(M, 3)`` (m) of the occupied cells of ``voxels (R, R, R)``."""
    v = np.asarray(voxels).astype(bool)
    if v.ndim != 3 or len(set(v.shape)) != 1:
        raise ValueError(f"voxels must be a cubic (R, R, R) grid, got {v.shape}")
    centres = voxel_centers(v.shape[0], extent)[v]
    return centres * float(sigma) + np.asarray(mu, dtype=np.float64)


def fraction_outside(points_normalized: np.ndarray, extent: float = DEFAULT_EXTENT) -> float:
    """Share of normalised points ``(N, 3)`` outside ``[-extent, extent]^3``."""
    pts = np.asarray(points_normalized).reshape(-1, 3)
    if pts.shape[0] == 0:
        return 0.0
    return float(np.mean(np.any(np.abs(pts) >= extent, axis=1)))


def _check_cloud(points: torch.Tensor, valid: torch.Tensor) -> None:
    if points.ndim != 3 or points.shape[-1] != 3 or valid.shape != points.shape[:2]:
        raise ValueError(f"points must be (B, N, 3) and valid (B, N); got {tuple(points.shape)} and {tuple(valid.shape)}")


def masked_cloud_stats(points: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Centroid ``mu (B, 3)`` and farthest distance ``sigma (B,)`` of padded clouds.

    Args:
        points: ``(B, N, 3)`` clouds (m).
        valid: ``(B, N)`` bool, True on the real points. A cloud without valid points gets
            ``mu = 0`` and ``sigma = MIN_SIGMA`` (callers treat it as invalid).
    """
    _check_cloud(points, valid)
    w = valid.to(points.dtype)
    n = w.sum(dim=1).clamp_min(1.0)
    mu = (points * w[..., None]).sum(dim=1) / n[:, None]
    d = torch.linalg.vector_norm(points - mu[:, None, :], dim=-1) * w
    sigma = d.amax(dim=1).clamp_min(MIN_SIGMA)
    return mu, sigma


def distances_from_median(points: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """``(B, N)`` distance (m) of every point of ``points (B, N, 3)`` from the coordinate-wise median of
    its cloud's valid points (``valid (B, N)``); NaN throughout a cloud with no valid point."""
    _check_cloud(points, valid)
    median = torch.where(valid[..., None], points, torch.nan).nanmedian(dim=1).values
    return torch.linalg.vector_norm(points - median[:, None, :], dim=-1)


def gate_outliers(points: torch.Tensor, valid: torch.Tensor, radius: float) -> torch.Tensor:
    """``valid (B, N)`` less the points farther than ``radius`` (m) from the coordinate-wise median
    of each cloud's valid points (``points (B, N, 3)``, m; :func:`distances_from_median`);
    ``radius <= 0`` returns ``valid``.

    A cloud with no valid point keeps none. See :data:`DEFAULT_OUTLIER_RADIUS` for why."""
    _check_cloud(points, valid)
    if radius <= 0 or points.shape[1] == 0:
        return valid
    return valid & ~(distances_from_median(points, valid) > radius)


def bin_grid_coordinates(coords: torch.Tensor, resolution: int, valid: torch.Tensor | None = None) -> torch.Tensor:
    """Occupancy ``(B, R, R, R)`` float 0/1 of points given in GRID units ``(B, N, 3)`` (cell i = [i, i+1)).

    Fast path: coordinates are floored and clamped into a grid padded by one border cell on every
    side (points outside land in the border, which is cropped away), so no per-point mask is
    built; invalid points are sent to the border. Consumes ``coords`` (modified in place).
    """
    b = coords.shape[0]
    r2 = resolution + 2
    x = coords.floor_().clamp_(-1.0, float(resolution)).add_(1.0)
    if valid is not None:
        x.masked_fill_(~valid.bool()[..., None], 0.0)
    weights = torch.tensor([float(r2 * r2), float(r2), 1.0], dtype=x.dtype, device=x.device)
    flat = (x @ weights).add_(torch.arange(b, dtype=x.dtype, device=x.device)[:, None] * float(r2 ** 3)).long()
    grid = torch.zeros(b * r2 ** 3, dtype=torch.uint8, device=coords.device)
    grid.index_fill_(0, flat.reshape(-1), 1)
    inner = grid.view(b, r2, r2, r2)[:, 1:-1, 1:-1, 1:-1]
    return inner.to(torch.float32)


def voxelize_torch(points_normalized: torch.Tensor, valid: torch.Tensor | None = None, resolution: int = 32,
                   extent: float = DEFAULT_EXTENT) -> torch.Tensor:
    """Batched :func:`voxelize`: ``(B, N, 3)`` normalised points (+ ``valid (B, N)``) -> ``(B, R, R, R)`` float 0/1."""
    _check_grid(resolution, extent)
    if points_normalized.ndim != 3 or points_normalized.shape[-1] != 3:
        raise ValueError(f"points must have shape (B, N, 3), got {tuple(points_normalized.shape)}")
    coords = (points_normalized.float() + extent) * (resolution / (2.0 * extent))
    return bin_grid_coordinates(coords, resolution, valid)
