"""Differentiable rotation helpers in torch (wxyz quaternions, as vihope.geometry)."""

from __future__ import annotations

import torch

__all__ = ["quat_to_matrix_torch", "normalize_quat_torch", "canonical_quat_torch", "random_rotation_matrices"]


def normalize_quat_torch(q: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Unit quaternions ``(..., 4)`` (a zero vector maps to a tiny-norm-safe result)."""
    return q / torch.linalg.vector_norm(q, dim=-1, keepdim=True).clamp_min(eps)


def canonical_quat_torch(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternions ``(..., 4)`` with ``w >= 0``."""
    q = normalize_quat_torch(q)
    return torch.where(q[..., :1] < 0, -q, q)


def quat_to_matrix_torch(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` of wxyz quaternions ``(..., 4)`` (normalised first)."""
    w, x, y, z = normalize_quat_torch(q).unbind(-1)
    m = torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1)
    return m.reshape(q.shape[:-1] + (3, 3))


def random_rotation_matrices(n: int, generator: torch.Generator, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``(n, 3, 3)`` uniformly random rotations (normalised Gaussian quaternions) from ``generator``."""
    q = torch.randn(n, 4, generator=generator, dtype=dtype)
    return quat_to_matrix_torch(q)
