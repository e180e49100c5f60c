"""Colour layout of the visible surface: the image's colours binned on a coarse grid of the normalised frame (not in the paper).

A near-symmetric object (a mustard bottle's label side and back, scissors turned over, a wrench's two
faces) fits the visuotactile cloud equally well in two poses; only its colours tell them apart. The
paper's ImageNet-pretrained image encoder brings that to the pose heads through ``f_i``; the small
encoder trained from scratch here barely does (release 14: mustard bottle 101 deg, wrench 120 deg on
the test split, and nearly as bad on the training frames). This feature gives the heads the colours
directly, DenseFusion-style, but without any weights to train: each depth point of ``P^D`` takes the
colour of the RGB crop where it projects, and the points are binned by their position in the
normalised frame (centroid ``mu^p``, scale ``sigma^p``) into ``G^3`` cells over ``[-1, 1]^3``, which
holds every point (``sigma^p`` is the farthest point's distance). A cell
holds the mean colour of its points (ImageNet-normalised RGB, as the image encoder reads it) and the
fraction of the points that fall in it; an empty cell holds zeros. Tactile points are left out: what
the camera shows at a contact is the finger, not the object.

``ModelConfig.color_grid = G`` (0 = off, the paper's heads) appends the ``4 G^3`` values to the
pose heads' input. With no trainable part, a refit stage on a trained network can add it.
"""

from __future__ import annotations

import torch

from vihope.models.feature_kernels import binned_colors_kernel, kernel_array, point_colors_kernel
from vihope.models.inputs import PartialCloud, image_tensor

__all__ = ["COLOR_GRID_CHANNELS", "color_grid_dim", "point_colors", "binned_colors", "visible_colors",
           "cloud_colors", "color_grid_feature"]

#: Values per cell: mean R, G, B (ImageNet-normalised) and the fraction of the points in the cell.
COLOR_GRID_CHANNELS = 4


def color_grid_dim(cells: int) -> int:
    """Length of the feature for ``cells`` per axis (0 when off)."""
    return COLOR_GRID_CHANNELS * cells ** 3


def point_colors(points: torch.Tensor, image: torch.Tensor, K: torch.Tensor, crop_box: torch.Tensor) -> torch.Tensor:
    """``(B, N, 3)`` colours of ``image`` (B, 3, S, S) where camera points ``(B, N, 3)`` (m) project.

    ``K`` (B, 3, 3) intrinsics, ``crop_box`` (B, 4) ``(u0, v0, u1, v1)`` pixels of the crop in the
    full image. Bilinear; a point outside the crop takes the nearest border pixel (as
    ``grid_sample(..., align_corners=False, padding_mode="border")`` at
    :func:`~vihope.models.point_fusion.project_to_crop`'s coordinates; computed on the CPU,
    :func:`~vihope.models.feature_kernels.point_colors_kernel`, returned on the points' device).
    """
    colors = point_colors_kernel(kernel_array(points, torch.float32), kernel_array(image, torch.float32),
                                 kernel_array(K, torch.float32), kernel_array(crop_box, torch.int64))
    return torch.from_numpy(colors).to(points.device)


def binned_colors(normalized: torch.Tensor, valid: torch.Tensor, colors: torch.Tensor, cells: int,
                  extent: float) -> torch.Tensor:
    """``(B, 4 G^3)``: per cell of a ``G^3`` grid over ``[-extent, extent]^3``, mean colour and point fraction.

    Args:
        normalized: ``(B, N, 3)`` points in the normalised frame. valid: ``(B, N)`` bool.
        colors: ``(B, N, 3)``. cells: ``G`` >= 1. extent: half side of the grid (> 0).
    Points outside the grid go to the nearest border cell. Layout: ``(cell, channel)`` flattened,
    cell index ``(i * G + j) * G + k`` for x, y, z bins ``i, j, k``
    (:func:`~vihope.models.feature_kernels.binned_colors_kernel`; on the CPU, returned on the points' device).
    """
    if cells < 1 or extent <= 0:
        raise ValueError(f"binned_colors needs cells >= 1 and extent > 0, got cells={cells}, extent={extent}")
    out = binned_colors_kernel(kernel_array(normalized, torch.float32), kernel_array(valid, torch.bool),
                               kernel_array(colors, torch.float32), int(cells), float(extent))
    return torch.from_numpy(out).to(normalized.device)


def visible_colors(batch: dict[str, torch.Tensor], cloud: PartialCloud, image: torch.Tensor | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The depth points of ``cloud`` the camera sees, with their colours: ``(points (B, Nd, 3) m,
    visible (B, Nd) bool, normalized (B, Nd, 3), colors (B, Nd, 3))`` (:meth:`PartialCloud.visible_depth`
    and :func:`point_colors`). Reads ``rgb_crop``, ``K`` and ``crop_box`` from ``batch``; ``image``:
    ``image_tensor(batch["rgb_crop"])`` when the caller has computed it already. The colour grid and
    the mode chooser (:mod:`vihope.models.mode_chooser`) read the same."""
    points, visible, normalized = cloud.visible_depth()
    return points, visible, normalized, _batch_point_colors(batch, points, image)


def cloud_colors(batch: dict[str, torch.Tensor], cloud: PartialCloud, image: torch.Tensor | None = None
                 ) -> torch.Tensor:
    """``(B, N, 3)`` colours of every row of ``cloud``, tactile rows included (the pose refiner's input,
    :mod:`vihope.models.pose_refiner`); the depth rows' are :func:`visible_colors`' own. ``batch`` and
    ``image`` as there."""
    return _batch_point_colors(batch, cloud.points, image)


def _batch_point_colors(batch: dict[str, torch.Tensor], points: torch.Tensor, image: torch.Tensor | None
                        ) -> torch.Tensor:
    """:func:`point_colors` of ``points`` in ``batch``'s crop (``image``: its ``image_tensor``, or None)."""
    for key in ("rgb_crop", "K", "crop_box"):
        if key not in batch:
            raise ValueError(f"the colour grid needs batch key {key!r} (from vihope.preprocess.preprocess_frame); "
                             f"found keys {sorted(batch)}")
    image = image_tensor(batch["rgb_crop"]) if image is None else image
    return point_colors(points, image, batch["K"], batch["crop_box"])


def color_grid_feature(batch: dict[str, torch.Tensor], cloud: PartialCloud, cells: int,
                       image: torch.Tensor | None = None,
                       seen: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """``(B, 4 G^3)`` colour layout of a batch's depth points (see the module docstring).

    Reads ``rgb_crop``, ``K`` and ``crop_box`` from ``batch``; ``cloud`` is its :class:`PartialCloud`.
    ``image``: ``image_tensor(batch["rgb_crop"])`` when the caller has computed it already; ``seen``:
    :func:`visible_colors` of the batch, likewise.
    """
    _, visible, normalized, colors = visible_colors(batch, cloud, image) if seen is None else seen
    return binned_colors(normalized, visible, colors, cells, extent=1.0)
