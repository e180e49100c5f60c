"""A learned correction of the pose from the cloud in its object frame (``ModelConfig.pose_refiner``; not in the paper).

The pose heads read the visuotactile cloud in the normalised camera frame, through 32^3 voxels and a
rotation grid; their rotations land within a few degrees (release 24, validation: median 2.7 deg)
and their positions within about 4 mm. This module looks at the same cloud from the estimate:
every point ``p`` goes to ``x = R^T (p - t)`` (the estimate's object frame, divided by
:data:`REFINER_SCALE`), with its colour and a tactile flag. Were the estimate exact, ``x`` would lie
on the object's own surface, as in every other frame of it; an error ``(dR, dt)`` (``R_true = R dR``,
``t_true = t + R dt``) moves all of ``x`` rigidly. A PointNet (shared point MLP, max and mean
pooled, then an MLP) reads the points and regresses ``dR`` as a rotation vector and ``dt``, in the
object frame, so that it learns each object's shape in its own frame, as the mode chooser learns
its colours (:mod:`vihope.models.mode_chooser`). The object's identity and model are never given.

The correction is applied ``iterations`` times, the points re-expressed at each new pose. It is
trained after the heads and the chooser (:mod:`vihope.train.refiner_fit`, ``vihope-refiner fit``) on
frames the heads never saw, on the frames whose estimate is within a bound of the truth (a flipped
face is the chooser's to fix, not a small correction's). Inference only (``ViHOPENet.forward`` in
eval mode); frames with fewer than :data:`~vihope.models.inputs.MIN_POINTS` points keep their pose.

Sampling: the ``points`` rows come from the cloud's valid rows (depth first, then tactile) at even
strides (:func:`~vihope.models.point_fusion.even_point_subset`, ``centred``), so the same frame always gives
the same rows.

Shapes: ``points (B, N, 3)`` camera frame m, ``valid (B, N)`` bool, ``is_tactile (B, N)`` bool,
``colors (B, N, 3)`` (the crop's colours in :func:`~vihope.models.inputs.image_tensor` units),
``quaternion (B, 4)`` wxyz cam <- obj, ``position (B, 3)`` m; refiner input ``(B, S, 7)``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from vihope.models.inputs import MIN_POINTS
from vihope.models.point_fusion import even_point_subset
from vihope.models.rotation import (canonical_quat_torch, quat_from_rotvec_torch, quat_multiply_torch,
                                    quat_to_matrix_torch)

__all__ = ["REFINER_SCALE", "ROTATION_UNIT", "TRANSLATION_UNIT", "POINT_CHANNELS", "refiner_points", "PoseRefiner"]

#: Metres per unit of the object-frame coordinates the refiner reads.
REFINER_SCALE = 0.1
#: The units of the refiner's outputs: 5 deg of rotation (rad), 5 mm of translation (m).
ROTATION_UNIT, TRANSLATION_UNIT = math.radians(5.0), 0.005
#: Channels per point: object-frame x, y, z, colour r, g, b, tactile flag.
POINT_CHANNELS = 7


def refiner_points(points: torch.Tensor, valid: torch.Tensor, is_tactile: torch.Tensor, colors: torch.Tensor,
                   quaternion: torch.Tensor, position: torch.Tensor, count: int) -> torch.Tensor:
    """``(B, count, 7)`` float32 refiner input: ``count`` rows (even strides over the valid ones) in the object frame
    of the pose ``(quaternion, position)``, divided by :data:`REFINER_SCALE`, with colour and tactile flag."""
    b, n = valid.shape
    if points.shape != (b, n, 3) or is_tactile.shape != (b, n) or colors.shape != (b, n, 3) \
            or quaternion.shape != (b, 4) or position.shape != (b, 3):
        raise ValueError(f"refiner_points: expected points (B, N, 3), valid and is_tactile (B, N), colors (B, N, 3), "
                         f"quaternion (B, 4), position (B, 3); got {tuple(points.shape)}, {tuple(valid.shape)}, "
                         f"{tuple(is_tactile.shape)}, {tuple(colors.shape)}, {tuple(quaternion.shape)}, "
                         f"{tuple(position.shape)}")
    rows = even_point_subset(valid, count, centred=True)[0]
    pick = lambda x: torch.gather(x, 1, rows[..., None].expand(-1, -1, x.shape[-1]))   # noqa: E731
    rot = quat_to_matrix_torch(quaternion.float())
    local = torch.einsum("bji,bnj->bni", rot, pick(points.float()) - position.float()[:, None, :]) / REFINER_SCALE
    return torch.cat([local, pick(colors.float()), pick(is_tactile[..., None].float())], dim=2)


class PoseRefiner(nn.Module):
    """PointNet regression of a pose's residual from :func:`refiner_points` (module docstring).

    Args:
        width: channels of the point MLP's last layer (its pooled feature is ``2 * width``).
        points: rows :func:`refiner_points` samples per frame.
        iterations: corrections applied in :meth:`refine` (>= 1).
    """

    def __init__(self, width: int = 256, points: int = 128, iterations: int = 1) -> None:
        super().__init__()
        for name, value, low in (("width", width, 8), ("points", points, 8), ("iterations", iterations, 1)):
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"PoseRefiner {name} must be an integer >= {low}, got {value!r}")
        self.width, self.points, self.iterations = width, points, iterations
        self.point = nn.Sequential(nn.Linear(POINT_CHANNELS, 64), nn.ReLU(), nn.Linear(64, 128), nn.ReLU(),
                                   nn.Linear(128, width), nn.ReLU())
        self.head = nn.Sequential(nn.Linear(2 * width, 256), nn.ReLU(), nn.Linear(256, 128), nn.ReLU(),
                                  nn.Linear(128, 6))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """``(B, 6)`` residual in output units (rotation vector / :data:`ROTATION_UNIT`, translation /
        :data:`TRANSLATION_UNIT`, object frame) of ``(B, S, 7)`` :func:`refiner_points` rows."""
        if features.ndim != 3 or features.shape[2] != POINT_CHANNELS:
            raise ValueError(f"PoseRefiner expects (B, S, {POINT_CHANNELS}) point features, "
                             f"got {tuple(features.shape)}")
        h = self.point(features)
        return self.head(torch.cat([h.max(dim=1).values, h.mean(dim=1)], dim=1))

    @torch.no_grad()
    def refine(self, quaternion: torch.Tensor, position: torch.Tensor, points: torch.Tensor, valid: torch.Tensor,
               is_tactile: torch.Tensor, colors: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(quaternion (B, 4) wxyz w >= 0, position (B, 3) m)`` after :attr:`iterations` corrections, in
        the input's dtype; frames with fewer than ``MIN_POINTS`` valid points unchanged."""
        q, t = quaternion.float(), position.float()
        for _ in range(self.iterations):
            out = self(refiner_points(points, valid, is_tactile, colors, q, t, self.points))
            t = t + torch.einsum("bij,bj->bi", quat_to_matrix_torch(q), out[:, 3:] * TRANSLATION_UNIT)
            q = canonical_quat_torch(quat_multiply_torch(q, quat_from_rotvec_torch(out[:, :3] * ROTATION_UNIT)))
        usable = (valid.sum(dim=1) >= MIN_POINTS)[:, None]
        return (torch.where(usable, q.to(quaternion.dtype), quaternion),
                torch.where(usable, t.to(position.dtype), position))
