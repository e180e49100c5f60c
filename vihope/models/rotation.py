"""Differentiable rotation helpers in torch (wxyz quaternions, as vihope.geometry)."""

from __future__ import annotations

import torch

__all__ = ["quat_to_matrix_torch", "normalize_quat_torch", "canonical_quat_torch", "random_rotation_matrices",
           "rotation_6d_to_matrix", "matrix_to_quat_torch", "mean_quat_torch", "quat_multiply_torch",
           "quat_from_rotvec_torch", "quat_to_rotvec_torch"]


def normalize_quat_torch(q: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Unit quaternions ``(..., 4)`` (a zero vector maps to a tiny-norm-safe result)."""
    return q / torch.linalg.vector_norm(q, dim=-1, keepdim=True).clamp_min(eps)


def canonical_quat_torch(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternions ``(..., 4)`` with ``w >= 0``."""
    q = normalize_quat_torch(q)
    return torch.where(q[..., :1] < 0, -q, q)


def _quadratic_forms() -> torch.Tensor:
    """``(16, 9)`` float64: row-major rotation-matrix entries as quadratic forms of ``(w, x, y, z)``
    (``q q^T`` flattened), for a unit quaternion; divided by ``|q|^2`` they hold for any nonzero one."""
    c = torch.zeros(4, 4, 9, dtype=torch.float64)
    w, x, y, z = range(4)
    terms = {0: [(w, w, 1), (x, x, 1), (y, y, -1), (z, z, -1)], 1: [(x, y, 2), (w, z, -2)], 2: [(x, z, 2), (w, y, 2)],
             3: [(x, y, 2), (w, z, 2)], 4: [(w, w, 1), (x, x, -1), (y, y, 1), (z, z, -1)], 5: [(y, z, 2), (w, x, -2)],
             6: [(x, z, 2), (w, y, -2)], 7: [(y, z, 2), (w, x, 2)], 8: [(w, w, 1), (x, x, -1), (y, y, -1), (z, z, 1)]}
    for k, entries in terms.items():
        for a, b, v in entries:
            c[a, b, k] = v
    return c.reshape(16, 9)


_QUADRATIC_FORMS = _quadratic_forms()
_FORMS_BY_KIND: dict[tuple[torch.dtype, torch.device], torch.Tensor] = {}


def quat_to_matrix_torch(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` of wxyz quaternions ``(..., 4)`` (any nonzero norm; a zero
    quaternion gives a zero matrix).

    One product of ``q q^T`` with the entries' quadratic forms, over ``|q|^2``: a few operations
    instead of some thirty (about 15 against 75 us at batch 1 on a 2-core CPU; three calls a
    ViHOPE estimate)."""
    key = (q.dtype, q.device)
    forms = _FORMS_BY_KIND.get(key)
    if forms is None:
        forms = _FORMS_BY_KIND[key] = _QUADRATIC_FORMS.to(dtype=q.dtype, device=q.device)
    outer = (q[..., :, None] * q[..., None, :]).reshape(q.shape[:-1] + (16,))
    m = (outer @ forms) / (q * q).sum(dim=-1, keepdim=True).clamp_min(1e-16)     # a zero q: a zero matrix
    return m.reshape(q.shape[:-1] + (3, 3))


def quat_multiply_torch(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton products ``a * b`` of wxyz quaternions ``(..., 4)`` (as :func:`vihope.geometry.quat_multiply`)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], dim=-1)


def quat_from_rotvec_torch(r: torch.Tensor) -> torch.Tensor:
    """wxyz quaternions ``(..., 4)`` of rotation vectors ``(..., 3)`` (radians; as
    :func:`vihope.geometry.quat_from_rotvec`)."""
    angle = torch.linalg.vector_norm(r, dim=-1, keepdim=True)
    half = 0.5 * angle
    scale = torch.where(angle > 1e-12, torch.sin(half) / angle.clamp_min(1e-12), torch.full_like(angle, 0.5))
    return torch.cat([torch.cos(half), r * scale], dim=-1)


def quat_to_rotvec_torch(q: torch.Tensor) -> torch.Tensor:
    """Rotation vectors ``(..., 3)`` (angle in [0, pi]) of wxyz quaternions ``(..., 4)`` (as
    :func:`vihope.geometry.quat_to_rotvec`)."""
    q = canonical_quat_torch(q)
    v = q[..., 1:]
    s = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(s, q[..., :1])
    return v * torch.where(s > 1e-12, angle / s.clamp_min(1e-12), torch.full_like(s, 2.0))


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


def _quat_candidate_table() -> tuple[torch.Tensor, torch.Tensor]:
    """``(C (9, 16), c0 (16,))`` with ``c0 + m.flatten() @ C`` = the four candidate rows of
    :func:`matrix_to_quat_torch` for a rotation matrix ``m``: row ``r`` is ``4 q_r q`` (so row 0 is
    ``(4 w^2, 4 w x, 4 w y, 4 w z)``); every entry is ``1 +- m00 +- m11 +- m22`` on the diagonal or a
    sum or difference of two off-diagonal entries."""
    table, const = torch.zeros(9, 4, 4, dtype=torch.float64), torch.eye(4, dtype=torch.float64)
    signs = ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1))          # 4 w^2, 4 x^2, 4 y^2, 4 z^2
    for r, row in enumerate(signs):
        for d, s in enumerate(row):
            table[4 * d, r, r] = s                                      # m_dd is entry 4 d of the flat matrix
    off = {(0, 1): ((7, 1), (5, -1)), (0, 2): ((2, 1), (6, -1)), (0, 3): ((3, 1), (1, -1)),   # m21 - m12, ...
           (1, 2): ((3, 1), (1, 1)), (1, 3): ((2, 1), (6, 1)), (2, 3): ((5, 1), (7, 1))}      # m10 + m01, ...
    for (a, b), terms in off.items():
        for entry, s in terms:
            table[entry, a, b] = table[entry, b, a] = s
    return table.reshape(9, 16), const.reshape(16)


#: :func:`_quat_candidate_table` (float64), built once (the conversion runs on every estimate).
QUAT_CANDIDATE_TABLE = _quat_candidate_table()
_QUAT_TABLE, _QUAT_CONST = QUAT_CANDIDATE_TABLE


def matrix_to_quat_torch(m: torch.Tensor) -> torch.Tensor:
    """Unit wxyz quaternions ``(..., 4)`` of rotation matrices ``(..., 3, 3)``, differentiable.

    The four classic candidate rows ``4 q_r q`` (r = w, x, y, z) are formed, as one affine map of the
    matrix entries, and the best-conditioned one (largest ``q_r^2``, at least 1/4) is normalised, so
    gradients stay finite everywhere. The sign is that of the chosen component.
    """
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"matrix_to_quat_torch expects (..., 3, 3) matrices, got {tuple(m.shape)}")
    batch = m.shape[:-2]
    cands = torch.addmm(_QUAT_CONST.to(m), m.reshape(-1, 9), _QUAT_TABLE.to(m)).view(-1, 4, 4)
    best = cands.diagonal(dim1=1, dim2=2).argmax(dim=1)                      # largest 4 q_r^2
    q = cands.gather(1, best.view(-1, 1, 1).expand(-1, 1, 4))[:, 0]
    return normalize_quat_torch(q).view(*batch, 4)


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
    scatter = (q * w[..., None]).transpose(-1, -2) @ q                   # sum_k w_k q_k q_k^T
    vector = torch.linalg.eigh(scatter.double())[1][..., :, -1]        # eigenvalues ascending
    return canonical_quat_torch(vector).to(q.dtype)
