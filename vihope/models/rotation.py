"""Differentiable rotation helpers in torch (wxyz quaternions, as vihope.geometry)."""

from __future__ import annotations

import torch

__all__ = ["quat_to_matrix_torch", "normalize_quat_torch", "canonical_quat_torch", "random_rotation_matrices",
           "rotation_6d_to_matrix", "matrix_to_quat_torch", "mean_quat_torch"]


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


def rotation_6d_to_matrix(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` from the continuous 6-D representation ``(..., 6)``
    (Zhou et al., CVPR 2019): Gram-Schmidt on two 3-vectors gives the first two columns, their
    cross product the third."""
    a1, a2 = x[..., :3], x[..., 3:]
    b1 = a1 / torch.linalg.vector_norm(a1, dim=-1, keepdim=True).clamp_min(eps)
    a2 = a2 - (b1 * a2).sum(dim=-1, keepdim=True) * b1
    b2 = a2 / torch.linalg.vector_norm(a2, dim=-1, keepdim=True).clamp_min(eps)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_quat_torch(m: torch.Tensor) -> torch.Tensor:
    """Unit wxyz quaternions ``(..., 4)`` of rotation matrices ``(..., 3, 3)``, differentiable.

    All four classic candidate formulas are formed and the best-conditioned one (largest of
    |w|, |x|, |y|, |z|) is selected per matrix, so gradients stay finite everywhere.
    """
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    four_sq = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                           1 - m00 + m11 - m22, 1 - m00 - m11 + m22], dim=-1)      # 4 w^2, 4 x^2, ...
    two_abs = torch.sqrt(four_sq.clamp_min(1e-12))
    cands = torch.stack([
        torch.stack([four_sq[..., 0], m21 - m12, m02 - m20, m10 - m01], dim=-1),
        torch.stack([m21 - m12, four_sq[..., 1], m10 + m01, m02 + m20], dim=-1),
        torch.stack([m02 - m20, m10 + m01, four_sq[..., 2], m12 + m21], dim=-1),
        torch.stack([m10 - m01, m20 + m02, m21 + m12, four_sq[..., 3]], dim=-1),
    ], dim=-2) / (2.0 * two_abs.clamp_min(0.1))[..., None]                           # (..., 4, 4)
    best = torch.nn.functional.one_hot(four_sq.argmax(dim=-1), 4).to(m.dtype)       # (..., 4)
    q = (cands * best[..., None]).sum(dim=-2)
    return normalize_quat_torch(q)


def mean_quat_torch(q: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Average rotation ``(..., 4)`` of ``(..., K, 4)`` wxyz quaternions, canonicalised to ``w >= 0``.

    The eigenvector of the largest eigenvalue of ``sum_k w_k q_k q_k^T`` (Markley et al., J. Guidance
    2007): the rotation that minimises the summed squared chordal distances. ``q`` and ``-q`` count as
    one rotation, so the signs of the inputs do not matter. ``weights`` ``(..., K)``, None = equal.
    """
    if q.ndim < 2 or q.shape[-1] != 4:
        raise ValueError(f"mean_quat_torch expects (..., K, 4) quaternions, got {tuple(q.shape)}")
    q = normalize_quat_torch(q)
    w = torch.ones(q.shape[:-1], dtype=q.dtype, device=q.device) if weights is None else weights.to(q.dtype)
    if w.shape != q.shape[:-1]:
        raise ValueError(f"weights must be {tuple(q.shape[:-1])}, got {tuple(w.shape)}")
    scatter = torch.einsum("...k,...ki,...kj->...ij", w, q, q)
    _, vectors = torch.linalg.eigh(scatter.double())          # eigenvalues ascending
    return canonical_quat_torch(vectors[..., :, -1].to(q.dtype))
