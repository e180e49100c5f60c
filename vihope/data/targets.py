"""Complete-shape voxel targets ``V^c``, vectorised in torch (no per-sample mesh operations).

``V^c``: the object's surface + interior samples, moved by the true pose into the camera frame,
normalised with the PARTIAL cloud's ``mu^p``/``sigma^p``, and binned into the grid. Stage 1 (the
autoencoder) uses the same construction with the rotation replaced by a uniformly random one,
keeping each sample's normalised offset and scale, so its shapes are distributed like ``V^c``.
"""

from __future__ import annotations

import torch

from vihope.data.library import ObjectLibrary
from vihope.models.rotation import quat_to_matrix_torch, random_rotation_matrices
from vihope.voxels import VoxelConfig, bin_grid_coordinates

__all__ = ["complete_voxels", "random_rotation_voxels", "complete_points_normalized"]


def complete_points_normalized(library: ObjectLibrary, object_id: torch.Tensor, rotation: torch.Tensor,
                               position: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """``(B, Nt, 3)`` complete-shape samples in the partial cloud's normalised frame.

    Args:
        object_id: ``(B,)`` long. rotation: ``(B, 3, 3)``. position: ``(B, 3)`` m.
        mu: ``(B, 3)`` m. sigma: ``(B,)`` m.
    """
    pts = library.target_points[object_id.long()]                       # (B, Nt, 3)
    cam = pts @ rotation.transpose(1, 2).to(pts.dtype) + position[:, None, :].to(pts.dtype)
    return (cam - mu[:, None, :].to(pts.dtype)) / sigma[:, None, None].to(pts.dtype)


def _binned(library: ObjectLibrary, object_id: torch.Tensor, rotation: torch.Tensor, position: torch.Tensor,
            mu: torch.Tensor, sigma: torch.Tensor, voxel: VoxelConfig) -> torch.Tensor:
    # One affine map per sample from the object frame straight to grid units:
    # grid = ((R p + t - mu) / sigma + extent) * res / (2 extent) = p A^T + c.
    scale = voxel.resolution / (2.0 * voxel.extent)
    a = rotation.float() * (scale / sigma.float())[:, None, None]
    c = ((position.float() - mu.float()) / sigma.float()[:, None] + voxel.extent) * scale
    pts = library.target_points[object_id.long()]
    coords = torch.baddbmm(c[:, None, :], pts, a.transpose(1, 2))
    return bin_grid_coordinates(coords, voxel.resolution)


def complete_voxels(library: ObjectLibrary, object_id: torch.Tensor, pose: torch.Tensor, mu: torch.Tensor,
                    sigma: torch.Tensor, voxel: VoxelConfig) -> torch.Tensor:
    """``(B, R, R, R)`` float 0/1 complete-shape target ``V^c`` for true poses ``(B, 7)``."""
    rot = quat_to_matrix_torch(pose[:, 3:].double()).float()
    return _binned(library, object_id, rot, pose[:, :3], mu, sigma, voxel)


def random_rotation_voxels(library: ObjectLibrary, object_id: torch.Tensor, pose: torch.Tensor, mu: torch.Tensor,
                           sigma: torch.Tensor, voxel: VoxelConfig, generator: torch.Generator) -> torch.Tensor:
    """Stage-1 shapes: as :func:`complete_voxels` with a uniformly random rotation per sample."""
    rot = random_rotation_matrices(object_id.shape[0], generator)
    return _binned(library, object_id, rot, pose[:, :3], mu, sigma, voxel)
