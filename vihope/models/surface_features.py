"""Surface orientation of the visible depth cloud: weight-free rotation cues for the pose heads (not in the paper).

The paper's heads read the visible shape only through the 128-value latents of a voxel autoencoder
trained to reconstruct complete shapes, at 32³ over the cloud's normalised extent. Orientation is in
there, but coarsely: a box or a can, whose rotation the visible faces fix to a few degrees, stays at
14-22 deg (release 17, validation). The depth cloud's surface normals carry that orientation
directly: a box's visible faces put its normals in up to three tight clusters along its face
normals, a can's side wall puts them on a great circle about its axis.

:func:`surface_feature` gives, for each sample (camera frame; normals oriented toward the camera):

- a soft histogram of the normals over :data:`NORMAL_DIRECTIONS` directions (a Fibonacci sphere,
  von Mises-Fisher weights of concentration :data:`NORMAL_KAPPA`, summing to 1 per point),
  averaged over the points;
- the normals' second-moment tensor ``E[n n^T]`` (6 values, upper triangle);
- the normalised cloud's second and third moments (6 + 10 values);
- with ``cells = G > 0``, each cell's mean normal on the colour grid's ``G^3`` cells over the
  normalised frame (3 values a cell, zeros where a cell is empty).

Normals come from a plane fitted to each depth point's image neighbours (:func:`surface_normals`).
Tactile points are left out: they are the pads' contact points, not a
sampled surface.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from vihope.models.feature_kernels import kernel_array, normals_kernel, surface_feature_kernel
from vihope.models.inputs import PartialCloud

__all__ = ["NORMAL_DIRECTIONS", "NORMAL_KAPPA", "NORMAL_RADIUS", "NORMAL_DEPTH_JUMP", "surface_feature_dim",
           "fibonacci_directions", "surface_normals", "surface_feature"]

#: Bins of the normal histogram (directions on a Fibonacci sphere; neighbours about 36 deg apart).
NORMAL_DIRECTIONS = 32
#: Concentration of the histogram's soft assignment (a weight falls to 1/e at about 24 deg).
NORMAL_KAPPA = 12.0
#: Half side (pixels) of the image window whose points a normal's plane is fitted to (5 x 5).
NORMAL_RADIUS = 2
#: Neighbours more than this far in depth (m) from the point are across an edge and left out.
NORMAL_DEPTH_JUMP = 0.01
#: Moment values: the normals' second moments (6), the cloud's second (6) and third (10).
_MOMENTS = 6 + 6 + 10


def surface_feature_dim(cells: int) -> int:
    """Length of :func:`surface_feature` for ``cells`` per axis (0 = no per-cell normals; -1, the
    feature off: 0)."""
    return 0 if cells < 0 else NORMAL_DIRECTIONS + _MOMENTS + 3 * cells ** 3


def fibonacci_directions(n: int) -> torch.Tensor:
    """``(n, 3)`` unit vectors spread evenly over the sphere (golden-angle spiral)."""
    i = torch.arange(n, dtype=torch.float64) + 0.5
    z = 1.0 - 2.0 * i / n
    r = torch.sqrt(1.0 - z * z)
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], dim=1).float()


#: The histogram's directions, computed once (the feature runs on every frame).
_DIRECTIONS = np.ascontiguousarray(fibonacci_directions(NORMAL_DIRECTIONS).numpy())


def surface_normals(points: torch.Tensor, valid: torch.Tensor, K: torch.Tensor, crop_box: torch.Tensor,
                    radius: int = NORMAL_RADIUS, depth_jump: float = NORMAL_DEPTH_JUMP
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """Normals of back-projected depth points from their image neighbours.

    The depth points are pixels of the depth image (:func:`vihope.geometry.backproject_depth`), so a
    point's neighbours are the points whose pixels lie within ``radius`` pixels of its own, which the
    points' projection through ``K`` recovers without a nearest-neighbour search. A plane
    ``z = a x + b y + c`` is fitted (least squares) to the neighbours within ``depth_jump`` metres of
    the point's depth (so a neighbour across a depth edge is left out); the normal ``(a, b, -1)``,
    normalised, faces the camera. Computed on the CPU (:func:`~vihope.models.feature_kernels.normals_kernel`)
    and returned on the points' device; no gradient flows (the feature has no weights).

    Args:
        points: ``(B, N, 3)`` camera frame (m). valid: ``(B, N)`` bool.
        K: ``(B, 3, 3)``. crop_box: ``(B, 4)`` ``(u0, v0, u1, v1)`` pixels, holding every point's pixel.
    Returns:
        ``(normals (B, N, 3) unit, ok (B, N) bool)``: ``ok`` is False where the fit had fewer than 3
        neighbours not on one line (or the row is invalid); those normals are zeros.
    """
    normals, ok = normals_kernel(*_kernel_inputs(points, valid, K, crop_box), radius, depth_jump)
    return torch.from_numpy(normals).to(points.device), torch.from_numpy(ok).to(points.device)


def _kernel_inputs(points: torch.Tensor, valid: torch.Tensor, K: torch.Tensor, crop_box: torch.Tensor) -> tuple:
    """``(points, valid, K, crop_box, side)`` as the kernels take them: contiguous CPU float32 / bool /
    int64 arrays, and the widest crop's side in pixels (at least 1)."""
    if points.ndim != 3 or points.shape[-1] != 3 or tuple(valid.shape) != tuple(points.shape[:2]):
        raise ValueError(f"surface normals need points (B, N, 3) and valid (B, N), got {tuple(points.shape)} "
                         f"and {tuple(valid.shape)}")
    box = kernel_array(crop_box, torch.int64)
    side = max(int((box[:, 2] - box[:, 0]).max(initial=1)), 1)
    return (kernel_array(points, torch.float32), kernel_array(valid, torch.bool), kernel_array(K, torch.float32),
            box, side)


def surface_feature(batch: dict[str, torch.Tensor], cloud: PartialCloud, cells: int = 0) -> torch.Tensor:
    """``(B, surface_feature_dim(cells))`` surface orientation of a batch's depth points (module docstring).

    Reads ``K`` and ``crop_box`` from ``batch``; ``cloud`` is its :class:`PartialCloud`. Points whose
    normal could not be fitted count for the moments but not for the normal terms; a sample with no
    depth point gets zeros.
    """
    if cells < 0:
        raise ValueError(f"surface_feature needs cells >= 0, got {cells}")
    for key in ("K", "crop_box"):
        if key not in batch:
            raise ValueError(f"the surface feature needs batch key {key!r} (from vihope.preprocess.preprocess_frame); "
                             f"found keys {sorted(batch)}")
    points, visible, x = cloud.visible_depth()      # the depth rows only: tactile rows never count here
    points_np, visible_np, K, box, side = _kernel_inputs(points, visible, batch["K"], batch["crop_box"])
    feature = surface_feature_kernel(points_np, visible_np, kernel_array(x, torch.float32), K, box, side,
                                     NORMAL_RADIUS, NORMAL_DEPTH_JUMP, _DIRECTIONS, NORMAL_KAPPA, cells)
    return torch.from_numpy(feature).to(points.device)
