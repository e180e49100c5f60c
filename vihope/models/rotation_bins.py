"""Rotation as scores over a grid of SO(3) (``ModelConfig.rotation_representation = "bins"``; not in the paper).

The paper's ``T^r`` regresses one rotation. Where the features leave several rotations plausible (a
box seen on one face, a can's cap hidden by a finger) a regression lands between them, wrong for
every one; with the 6-D regression, release 18's validation errors had a median of 14 deg but a mean
of 29 deg, a quarter of the frames over 30 deg. Here ``T^r`` scores ``N`` rotations of a
super-Fibonacci grid (Alexa, CVPR 2022: near-uniform on SO(3); about 9 deg between neighbours at
``N = 4096``) and is trained by cross-entropy against a soft target (:func:`soft_bin_targets`).
The estimate (:func:`bins_to_quat`) starts at the top-scoring rotation and takes a few mean shifts
over the grid, which interpolates between its rotations (median error 2.6 deg on exact targets at
``N = 4096``) and stays on one mode of a two-mode score.

Shapes: grid ``(N, 4)`` float64 wxyz with ``w >= 0``; logits ``(B, N)``; quaternions ``(B, 4)``.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Sequence

import numpy as np
import torch

from vihope.geometry import quat_multiply
from vihope.models.config import MAX_BINS, MIN_BINS
from vihope.symmetry import Symmetry

__all__ = ["rotation_grid", "grid_spacing", "bins_for_width", "symmetry_equivalents", "soft_bin_targets",
           "bins_to_quat", "probabilities_to_quat"]

#: The real root of ``psi^4 = psi + 4`` (Alexa 2022).
_PSI = 1.533751168755204288118041
#: Angles (per full turn) at which a continuous symmetry axis is sampled for the targets (every 10 deg).
CONTINUOUS_SAMPLES = 36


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


def bins_for_width(width: int) -> int:
    """The grid size ``n`` whose :func:`rotation_grid` has ``width`` rotations (the smallest such ``n``)."""
    for n in range(max(MIN_BINS, width - 64), min(MAX_BINS, width + 64) + 1):
        if len(_grid(n)) == width:
            return n
    raise ValueError(f"no rotation grid has {width} rotations (grid sizes {MIN_BINS}-{MAX_BINS})")


def symmetry_equivalents(symmetries: Sequence[Symmetry | None]) -> torch.Tensor:
    """``(O, K, 4)`` float64: each object's rotations ``S`` with ``R S`` equivalent to ``R``, as Angular-S
    counts them (the identity first; none for a near-symmetric object, whose appearance tells the poses
    apart; a continuous axis sampled every 10 deg), padded with the identity to a common ``K``. Cached
    per tuple of symmetries; do not modify the result."""
    return _equivalents(tuple(symmetries))


@lru_cache(maxsize=8)
def _equivalents(symmetries: tuple[Symmetry | None, ...]) -> torch.Tensor:
    sets = []
    for sym in symmetries:
        used = sym is not None and sym.is_symmetric and not sym.near_symmetric
        sets.append(sym.rotations(CONTINUOUS_SAMPLES) if used else np.array([[1.0, 0.0, 0.0, 0.0]]))
    k = max(len(s) for s in sets)
    return torch.from_numpy(np.stack([np.concatenate([s, np.repeat(s[:1], k - len(s), axis=0)]) for s in sets]))


def soft_bin_targets(q_true: torch.Tensor, equivalents: torch.Tensor, n: int) -> torch.Tensor:
    """``(B, N)`` target distribution over :func:`rotation_grid` ``(n)`` for ``(B, 4)`` true rotations.

    Each grid rotation is weighted by ``exp(-d^2 / 2 s^2)``, ``d`` its angle to the nearest of the
    truth's equivalents ``R S`` (``equivalents (B, K, 4)``, e.g. :func:`symmetry_equivalents` indexed
    by object id) and ``s`` the grid's spacing, normalised to sum to 1."""
    if q_true.ndim != 2 or q_true.shape[1] != 4 or equivalents.ndim != 3 or equivalents.shape[0] != q_true.shape[0]:
        raise ValueError(f"soft_bin_targets expects (B, 4) quaternions and (B, K, 4) equivalents, got "
                         f"{tuple(q_true.shape)} and {tuple(equivalents.shape)}")
    b, k = equivalents.shape[:2]
    grid = rotation_grid(n).to(q_true.device)
    e = quat_multiply(np.repeat(q_true.detach().cpu().double().numpy(), k, axis=0),
                      equivalents.detach().cpu().double().reshape(-1, 4).numpy())
    e = torch.from_numpy(e).to(q_true.device).reshape(b, k, 4).float()
    cos = (e @ grid.float().T).abs().amax(dim=1).clamp(max=1.0)                 # (B, N)
    d = 2.0 * torch.arccos(cos)
    return torch.softmax(-0.5 * (d / grid_spacing(n)) ** 2, dim=1)


def probabilities_to_quat(p: torch.Tensor, n: int, window: float = 4.0, steps: int = 5) -> torch.Tensor:
    """``(B, 4)`` unit quaternions (``w >= 0``) of ``(B, N)`` grid probabilities: from the most probable
    rotation, ``steps`` mean shifts, each the probability-weighted mean of the grid rotations within
    ``window`` spacings of the current estimate (sign-aligned to it). Not differentiable."""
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
    return torch.where(est[:, :1] < 0, -est, est)


def bins_to_quat(logits: torch.Tensor, n: int) -> torch.Tensor:
    """``(..., N)`` logits -> ``(..., 4)`` unit quaternions (:func:`probabilities_to_quat` of their softmax)."""
    flat = logits.reshape(-1, logits.shape[-1])
    return probabilities_to_quat(torch.softmax(flat.double(), dim=1), n).to(logits.dtype).reshape(
        *logits.shape[:-1], 4)
