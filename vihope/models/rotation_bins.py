"""Rotation as scores over a grid of SO(3) (``ModelConfig.rotation_representation = "bins"``; not in the paper).

The paper's ``T^r`` regresses one rotation. Where the features leave several rotations plausible (a
box seen on one face, a can's cap hidden by a finger) a regression lands between them, wrong for
every one; with the 6-D regression, release 18's validation errors had a median of 14 deg but a mean
of 29 deg, a quarter of the frames over 30 deg. Here ``T^r`` scores ``N`` rotations of a
super-Fibonacci grid (Alexa, CVPR 2022: near-uniform on SO(3); about 9 deg between neighbours at
``N = 4096``) and is trained by cross-entropy against a soft target (:func:`soft_bin_targets`).
The estimate (:func:`bins_to_quat`) starts at the top-scoring rotation and takes a few mean shifts
over the grid, which stays on one mode of a two-mode score and interpolates between its rotations
(median error 2.3-2.7 deg on exact targets at ``N = 4096``), then fits the target's own form to the
probabilities near that mode (:mod:`vihope.models.rotation_fit`, since session 33: well under a
tenth of a degree on exact targets; release 21's validation median 3.63 -> 2.84 deg).

Shapes: grid ``(N, 4)`` float64 wxyz with ``w >= 0``; logits ``(B, N)``; quaternions ``(B, 4)``.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Sequence

import numpy as np
import torch

from vihope.geometry import quat_multiply, quat_to_matrix
from vihope.models.config import MAX_BINS, MIN_BINS
from vihope.models.rotation_fit import fit_rotation
from vihope.symmetry import Symmetry, discrete_set, unit_axis

__all__ = ["rotation_grid", "grid_spacing", "bins_for_width", "bin_distances", "soft_bin_targets",
           "bins_to_quat", "probabilities_to_quat"]

#: The real root of ``psi^4 = psi + 4`` (Alexa 2022).
_PSI = 1.533751168755204288118041


@lru_cache(maxsize=8)
def _grid(n: int) -> torch.Tensor:
    s = np.arange(2 * n) + 0.5
    r, big_r = np.sqrt(s / (2 * n)), np.sqrt(1.0 - s / (2 * n))
    alpha, beta = 2.0 * np.pi * s / math.sqrt(2.0), 2.0 * np.pi * s / _PSI
    q = np.stack([r * np.sin(alpha), r * np.cos(alpha), big_r * np.sin(beta), big_r * np.cos(beta)], axis=1)
    return torch.from_numpy(q[q[:, 0] >= 0.0].copy())


def rotation_grid(n: int) -> torch.Tensor:
    """``(N, 4)`` float64 unit wxyz quaternions, ``w >= 0``, near-uniform on SO(3), ``N`` within a few of ``n``.

    ``2 n`` super-Fibonacci points on the 3-sphere, the half with ``w >= 0`` kept (one per rotation).
    The same ``n`` gives the same grid on every machine. Cached; do not modify the result."""
    if isinstance(n, bool) or not isinstance(n, int) or not MIN_BINS <= n <= MAX_BINS:
        raise ValueError(f"rotation grid size must be an integer in [{MIN_BINS}, {MAX_BINS}], got {n!r}")
    return _grid(n)


@lru_cache(maxsize=8)
def grid_spacing(n: int) -> float:
    """Median angle (rad) from a rotation of :func:`rotation_grid` ``(n)`` to its nearest neighbour."""
    g = rotation_grid(n)
    first = g[:2048]
    cos = (first @ g.T).abs()
    cos[torch.arange(len(first)), torch.arange(len(first))] = 0.0
    return float(2.0 * torch.arccos(cos.max(dim=1).values.clamp(max=1.0)).median())


@lru_cache(maxsize=8)
def bins_for_width(width: int) -> int:
    """The grid size ``n`` whose :func:`rotation_grid` has ``width`` rotations (the smallest such ``n``; cached)."""
    for n in range(max(MIN_BINS, width - 64), min(MAX_BINS, width + 64) + 1):
        if len(_grid(n)) == width:
            return n
    raise ValueError(f"no rotation grid has {width} rotations (grid sizes {MIN_BINS}-{MAX_BINS})")


@lru_cache(maxsize=64)
def _symmetry_terms(symmetry: Symmetry | None, n: int) -> tuple[str, torch.Tensor, torch.Tensor | None]:
    """How the angle to a truth is measured for one object, as Angular-S measures it (cached):
    ``("plain" | "discrete", S (K, 4) with the identity first, None)`` or, with a continuous axis ``a``,
    ``("axis", S^-1 a (K, 3) for each discrete S, G a (N, 3) for each grid rotation G)``."""
    if symmetry is None or not symmetry.is_symmetric or symmetry.near_symmetric:
        return "plain", torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=torch.float64), None
    base = discrete_set(symmetry)
    axis = unit_axis(symmetry)
    if axis is None:
        return "discrete", torch.from_numpy(base), None
    inverse_images = np.einsum("kji,j->ki", quat_to_matrix(base), axis)         # S^T a = S^-1 a
    grid_axes = quat_to_matrix(rotation_grid(n).numpy()) @ axis                  # (N, 3)
    return "axis", torch.from_numpy(inverse_images), torch.from_numpy(grid_axes)


def bin_distances(q_true: torch.Tensor, object_id: torch.Tensor, symmetries: Sequence[Symmetry | None], n: int
                  ) -> torch.Tensor:
    """``(B, N)`` angles (rad) from each grid rotation to the nearest symmetry-equivalent of each truth.

    ``q_true (B, 4)`` wxyz, ``object_id (B,)`` indexing ``symmetries``. The equivalents are Angular-S's
    (:func:`vihope.symmetry.fold_to_reference`): the declared discrete ``S`` (identity included) and,
    with a continuous axis ``a``, any turn about it, whose nearest is closed-form: the angle between the
    axes ``R S^-1 a`` and ``G a``. A near-symmetric object keeps the plain angle."""
    if q_true.ndim != 2 or q_true.shape[1] != 4 or object_id.shape != q_true.shape[:1]:
        raise ValueError(f"bin_distances expects (B, 4) quaternions and (B,) object ids, got "
                         f"{tuple(q_true.shape)} and {tuple(object_id.shape)}")
    grid = rotation_grid(n)
    q = q_true.detach().cpu().double()
    oid = object_id.detach().cpu().long()
    out = torch.empty(q.shape[0], grid.shape[0], dtype=torch.float64)
    for o in torch.unique(oid).tolist():
        if not 0 <= o < len(symmetries):
            raise ValueError(f"object id {o} has no symmetry entry ({len(symmetries)} objects)")
        rows = oid == o
        kind, terms, grid_axes = _symmetry_terms(symmetries[o], n)
        qo = q[rows]
        if kind == "axis":
            true_axes = torch.from_numpy(quat_to_matrix(qo.numpy())) @ terms.T        # (b, 3, K): R S^-1 a
            cos = torch.einsum("bik,ni->bkn", true_axes, grid_axes).amax(dim=1)
            out[rows] = torch.arccos(cos.clamp(-1.0, 1.0))
        else:
            k = terms.shape[0]
            e = torch.from_numpy(quat_multiply(np.repeat(qo.numpy(), k, axis=0), np.tile(terms.numpy(), (len(qo), 1))))
            cos = (e.reshape(len(qo), k, 4) @ grid.T).abs().amax(dim=1)
            out[rows] = 2.0 * torch.arccos(cos.clamp(max=1.0))
    return out.to(q_true.device)


def soft_bin_targets(q_true: torch.Tensor, object_id: torch.Tensor, symmetries: Sequence[Symmetry | None], n: int
                     ) -> torch.Tensor:
    """``(B, N)`` float32 target distribution over :func:`rotation_grid` ``(n)``: each grid rotation
    weighted by ``exp(-d^2 / 2 s^2)``, ``d`` its :func:`bin_distances` angle and ``s`` the grid's
    spacing, normalised to sum to 1."""
    d = bin_distances(q_true, object_id, symmetries, n)
    return torch.softmax(-0.5 * (d / grid_spacing(n)) ** 2, dim=1).float()


def probabilities_to_quat(p: torch.Tensor, n: int, window: float = 4.0, steps: int = 5, fit: bool = True
                          ) -> torch.Tensor:
    """``(B, 4)`` unit quaternions (``w >= 0``) of ``(B, N)`` grid probabilities: from the most probable
    rotation, ``steps`` mean shifts, each the probability-weighted mean of the grid rotations within
    ``window`` spacings of the current estimate (sign-aligned to it); then, with ``fit`` (the default
    since session 33), the maximum-likelihood rotation near it (:func:`vihope.models.rotation_fit.fit_rotation`:
    the mean shift picks the mode, the fit removes the grid's bias). ``fit=False`` is the decoder of
    releases 19-21 as first shipped. Not differentiable."""
    grid = rotation_grid(n).to(device=p.device)
    if p.ndim != 2 or p.shape[1] != grid.shape[0]:
        raise ValueError(f"expected (B, {grid.shape[0]}) grid probabilities, got {tuple(p.shape)}")
    p = p.detach().double()
    est = grid[p.argmax(dim=1)]
    reach = math.cos(0.5 * window * grid_spacing(n))
    for _ in range(steps):
        dots = est @ grid.T                                                     # (B, N)
        weight = p * (dots.abs() >= reach) * torch.sign(dots)
        mean = weight @ grid
        est = mean / mean.norm(dim=1, keepdim=True).clamp_min(1e-12)
    if fit:
        fitted = fit_rotation(p.cpu().numpy(), grid.cpu().numpy(), grid_spacing(n), est.cpu().numpy())
        return torch.from_numpy(fitted).to(device=p.device)
    return torch.where(est[:, :1] < 0, -est, est)


def bins_to_quat(logits: torch.Tensor, n: int) -> torch.Tensor:
    """``(..., N)`` logits -> ``(..., 4)`` unit quaternions (:func:`probabilities_to_quat` of their softmax)."""
    flat = logits.reshape(-1, logits.shape[-1])
    return probabilities_to_quat(torch.softmax(flat.double(), dim=1), n).to(logits.dtype).reshape(
        *logits.shape[:-1], 4)
