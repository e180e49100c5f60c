"""Roll augmentation: the whole scene turned about the camera's optical axis (not in the paper).

Turning the world by ``R_z(theta)`` about the camera's optical axis, through the camera centre, is
a sample the camera could have taken: the visible surface is exactly the same (visibility from a
centre of projection does not change when the scene turns about it), so the depth and tactile
points turn with the pose, ``t' = R_z t``, ``R' = R_z R``, and the image turns by ``theta`` about the
principal point (pixels are square: ``fx = fy``). The RGB crop, a square around the mask, turns
about its own centre; its box's centre turns about the principal point. Two approximations, both
at the crop's border: the corners of the turned crop come from outside the original one (filled
by reflection), and the box keeps its side, where the turned mask's box would be up to ``sqrt 2``
larger at 45 deg.

Each trajectory of the data generator sees its object in a few orientations only; the roll gives
every training frame new orientations about the viewing axis for free, where the network's voxel
grid and image encoder are not invariant to them.
"""

from __future__ import annotations

import math

import torch
from torch.nn import functional as F

__all__ = ["ROLLED_KEYS", "roll_matrices", "random_roll_angles", "roll_batch"]

#: The batch keys :func:`roll_batch` changes (the others, ``K`` included, stay as they are).
ROLLED_KEYS = ("depth_points", "tactile_points", "pose", "mu", "rgb_crop", "crop_box")


def roll_matrices(angles: torch.Tensor) -> torch.Tensor:
    """``(B,) rad -> (B, 3, 3)`` rotations about the camera's z axis (OpenCV frame)."""
    c, s = torch.cos(angles), torch.sin(angles)
    z, o = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack([c, -s, z, s, c, z, z, z, o], dim=-1).reshape(-1, 3, 3)


def random_roll_angles(n: int, max_deg: float, generator: torch.Generator) -> torch.Tensor:
    """``(n,)`` angles (rad, float64) uniform in ``[-max_deg, max_deg]`` degrees."""
    if not 0.0 <= float(max_deg) <= 180.0:
        raise ValueError(f"max_deg must be in [0, 180], got {max_deg!r}")
    return (torch.rand(n, generator=generator, dtype=torch.float64) * 2.0 - 1.0) * math.radians(float(max_deg))


def _quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of ``(B, 4)`` wxyz quaternions."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], dim=-1)


def _roll_image(rgb: torch.Tensor, angles: torch.Tensor) -> torch.Tensor:
    """``(B, S, S, 3)`` crops turned by ``angles (B,)`` about their centres (same dtype back)."""
    x = rgb.permute(0, 3, 1, 2).float()
    c, s = torch.cos(angles).float(), torch.sin(angles).float()
    z = torch.zeros_like(c)
    # Output pixel o samples the input at R(-theta) o (normalised coordinates: x = u, y = v).
    theta = torch.stack([c, s, z, -s, c, z], dim=-1).reshape(-1, 2, 3)
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    y = F.grid_sample(x, grid, mode="bilinear", padding_mode="reflection", align_corners=False)
    if not rgb.is_floating_point():
        y = y.round().clamp(0, 255).to(rgb.dtype)
    return y.permute(0, 2, 3, 1).contiguous()


def _roll_boxes(boxes: torch.Tensor, K: torch.Tensor, angles: torch.Tensor) -> torch.Tensor:
    """``(B, 4)`` ``(u0, v0, u1, v1)`` boxes whose centres turn about the principal point."""
    b = boxes.double()
    centre = torch.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2], dim=-1)
    pp = K.double()[:, :2, 2]
    r2 = roll_matrices(angles.double())[:, :2, :2]
    new_centre = pp + (r2 @ (centre - pp)[..., None])[..., 0]
    half = torch.stack([(b[:, 2] - b[:, 0]) / 2, (b[:, 3] - b[:, 1]) / 2], dim=-1)
    out = torch.cat([new_centre - half, new_centre + half], dim=-1)
    return out.round().to(boxes.dtype)


def roll_batch(batch: dict[str, torch.Tensor], angles: torch.Tensor) -> dict[str, torch.Tensor]:
    """The batch with its scene turned by ``angles (B,)`` rad about the optical axis.

    Changes :data:`ROLLED_KEYS` where present (``crop_box`` needs ``K``); padded point rows (zeros)
    stay zeros. Targets derived from the pose (``complete_voxels``) are dropped: recompute them from
    the turned pose (:func:`vihope.data.targets.complete_voxels`).
    """
    n = batch["pose"].shape[0]
    if angles.shape != (n,):
        raise ValueError(f"angles must be ({n},) for a batch of {n}, got {tuple(angles.shape)}")
    rz = roll_matrices(angles.double())
    out = {k: v for k, v in batch.items() if k != "complete_voxels"}
    for key in ("depth_points", "tactile_points"):
        if key in batch:
            pts = batch[key]
            out[key] = (pts.double() @ rz.transpose(1, 2)).to(pts.dtype)
    pose = batch["pose"].double()
    half = angles.double() / 2
    qz = torch.stack([torch.cos(half), torch.zeros_like(half), torch.zeros_like(half), torch.sin(half)], dim=-1)
    q = _quat_multiply(qz, pose[:, 3:])
    q = torch.where(q[:, :1] < 0, -q, q)
    out["pose"] = torch.cat([(rz @ pose[:, :3, None])[..., 0], q], dim=-1).to(batch["pose"].dtype)
    if "mu" in batch:
        out["mu"] = (rz @ batch["mu"].double()[..., None])[..., 0].to(batch["mu"].dtype)
    if "rgb_crop" in batch:
        out["rgb_crop"] = _roll_image(batch["rgb_crop"], angles)
    if "crop_box" in batch and "K" in batch:
        out["crop_box"] = _roll_boxes(batch["crop_box"], batch["K"], angles)
    return out
