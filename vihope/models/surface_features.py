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

import torch

from vihope.models.color_grid import binned_colors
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
_DIRECTIONS = fibonacci_directions(NORMAL_DIRECTIONS)


def surface_normals(points: torch.Tensor, valid: torch.Tensor, K: torch.Tensor, crop_box: torch.Tensor,
                    radius: int = NORMAL_RADIUS, depth_jump: float = NORMAL_DEPTH_JUMP
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """Normals of back-projected depth points from their image neighbours.

    The depth points are pixels of the depth image (:func:`vihope.geometry.backproject_depth`), so a
    point's neighbours are the points whose pixels lie within ``radius`` pixels of its own, which the
    points' projection through ``K`` recovers without a nearest-neighbour search. A plane
    ``z = a x + b y + c`` is fitted (least squares) to the neighbours within ``depth_jump`` metres of
    the point's depth (so a neighbour across a depth edge is left out); the normal ``(a, b, -1)``,
    normalised, faces the camera.

    Args:
        points: ``(B, N, 3)`` camera frame (m). valid: ``(B, N)`` bool.
        K: ``(B, 3, 3)``. crop_box: ``(B, 4)`` ``(u0, v0, u1, v1)`` pixels, holding every point's pixel.
    Returns:
        ``(normals (B, N, 3) unit, ok (B, N) bool)``: ``ok`` is False where the fit had fewer than 3
        neighbours not on one line (or the row is invalid); those normals are garbage.
    """
    b, n, _ = points.shape
    dtype, device = points.dtype, points.device
    z = points[..., 2].clamp_min(1e-6)
    K = K.to(dtype)
    u = torch.round(K[:, None, 0, 0] * points[..., 0] / z + K[:, None, 0, 2]).long() - crop_box[:, None, 0].long()
    v = torch.round(K[:, None, 1, 1] * points[..., 1] / z + K[:, None, 1, 2]).long() - crop_box[:, None, 1].long()
    side = int((crop_box[:, 2] - crop_box[:, 0]).max().clamp_min(1))
    inside = valid & (u >= 0) & (u < side) & (v >= 0) & (v < side)
    # each sample's pixel grid with a border of `radius` empty cells, so that the window of a point
    # inside the crop never leaves the grid; a cell holds the row of its point in the flattened batch,
    # an empty one the spare row b * n, a point far behind every other (no neighbour's depth is close)
    padded = side + 2 * radius
    cell = (v + radius) * padded + (u + radius)
    spare = b * n
    grid = torch.full((b, padded * padded), spare, dtype=torch.long, device=device)
    rows = torch.arange(spare, device=device).view(b, n)
    grid.scatter_(1, torch.where(inside, cell, 0), torch.where(inside, rows, spare))   # cell 0: a border corner
    r = torch.arange(-radius, radius + 1, device=device)
    offsets = (r[:, None] * padded + r[None, :]).reshape(-1)                  # (W,) window, row by row
    centre = torch.where(inside, cell, radius * padded + radius)              # outside points: any in-grid cell
    nrow = torch.gather(grid, 1, (centre[..., None] + offsets).reshape(b, -1))   # (B, N * W)
    # coordinates first, (3, ...): the products below pick whole coordinates, contiguous blocks
    far = points.new_tensor([[0.0], [0.0], [1e6]])
    flat = torch.cat([points.reshape(-1, 3).t(), far], dim=1)                 # (3, B * N + 1)
    nb = flat.index_select(1, nrow.reshape(-1)).view(3, b, n, -1) - points.permute(2, 0, 1)[..., None]
    w = (nb[2].abs() < depth_jump).to(dtype)                                   # (B, N, W); nb: local (m)
    count = w.sum(dim=2)
    pw = nb * w
    mean = pw.sum(dim=3) / count.clamp_min(1.0)                                # (3, B, N)
    # the five entries of the neighbours' scatter matrix the plane needs, as products summed over the
    # window, x and y with themselves and z at once (a batched 3 x 3 matrix product per point,
    # einsum's bmm, took 1.7 times as long on 1,280 points)
    sxx, syy = (pw[:2] * nb[:2]).sum(dim=3) - count * mean[:2] * mean[:2]
    sxz, syz = (pw[:2] * nb[2:]).sum(dim=3) - count * mean[:2] * mean[2:]
    sxy = (pw[0] * nb[1]).sum(dim=2) - count * mean[0] * mean[1]
    det = sxx * syy - sxy * sxy
    ok = inside & (count >= 3) & (det > 1e-6 * (sxx + syy).clamp_min(1e-30) ** 2)
    safe = torch.where(ok, det, torch.ones_like(det))
    a = (syy * sxz - sxy * syz) / safe
    bb = (sxx * syz - sxy * sxz) / safe
    normal = torch.stack([a, bb, -torch.ones_like(a)], dim=-1)
    return normal / normal.norm(dim=-1, keepdim=True), ok


#: Row and column indices of a 3 x 3 matrix's upper triangle, computed once (used on every frame).
_UPPER = torch.triu_indices(3, 3)


def _sym_upper(m: torch.Tensor) -> torch.Tensor:
    """``(B, 3, 3)`` -> ``(B, 6)`` upper triangle."""
    r, c = _UPPER.to(m.device)
    return m[:, r, c]


def _second_moments(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``(B, 6)`` mean ``x_i x_j`` (i <= j) of ``x (B, N, 3)`` under weights ``w (B, N)``: one matrix product."""
    return _sym_upper((w[..., None] * x).transpose(1, 2) @ x)


#: ``(i, j, k)``, i <= j <= k, as indices into the flattened ``(3, 3, 3)`` third-moment tensor.
_THIRD = torch.tensor([9 * i + 3 * j + k for i in range(3) for j in range(i, 3) for k in range(j, 3)])


def _third_moments(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``(B, 10)`` mean ``x_i x_j x_k`` (i <= j <= k) of ``x (B, N, 3)`` under weights ``w (B, N)`` summing to 1."""
    b, n, _ = x.shape
    pairs = ((w[..., None] * x)[..., :, None] * x[..., None, :]).reshape(b, n, 9)     # w x_i x_j
    return (pairs.transpose(1, 2) @ x).reshape(b, 27)[:, _THIRD.to(x.device)]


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
    normals, ok = surface_normals(points, visible, batch["K"], batch["crop_box"])
    wn = ok.to(normals.dtype)
    wn = wn / wn.sum(dim=1, keepdim=True).clamp_min(1.0)
    dirs = _DIRECTIONS.to(normals)
    soft = torch.softmax(NORMAL_KAPPA * normals @ dirs.T, dim=-1)        # (B, N, D)
    hist = (wn[..., None] * soft).sum(dim=1)
    normals = torch.where(ok[..., None], normals, torch.zeros_like(normals))
    tensor = _second_moments(normals, wn)
    w = visible.to(normals.dtype)
    w = w / w.sum(dim=1, keepdim=True).clamp_min(1.0)                    # (B, N), sums to 1 (or 0)
    x = torch.where(visible[..., None], x, torch.zeros_like(x))
    centred = x - (w[..., None] * x).sum(dim=1, keepdim=True)
    second = _second_moments(centred, w)
    parts = [hist, tensor, second, _third_moments(centred, w)]
    if cells:   # each cell's mean normal: the colour grid's binning, with normals for colours
        b = x.shape[0]
        parts.append(binned_colors(x, ok, normals, cells, extent=1.0).reshape(b, cells ** 3, 4)[..., :3].reshape(b, -1))
    return torch.cat(parts, dim=1)
