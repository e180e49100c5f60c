"""Rotation, pose and camera geometry shared by the estimator and the simulator.

Conventions (see DESIGN.md):
- quaternions are scalar-first ``(w, x, y, z)``, unit norm; outputs are canonicalised to ``w >= 0``;
- a pose ``T_cam_obj`` maps object-frame points into the camera frame;
- the camera frame is OpenCV's: x right, y down, z forward; depth is float32 metres, 0 = no return.

All functions are pure NumPy and accept leading batch dimensions where documented.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "quat_normalize",
    "quat_canonical",
    "quat_multiply",
    "quat_conjugate",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_from_axis_angle",
    "quat_to_rotvec",
    "quat_from_rotvec",
    "angular_error",
    "random_quaternion",
    "pose_to_matrix",
    "matrix_to_pose",
    "transform_points",
    "project_points",
    "camera_facing_pixels",
    "backproject_depth",
]


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Normalise quaternions ``(..., 4)`` to unit norm; raises ``ValueError`` on a zero quaternion."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1] != 4:
        raise ValueError(f"quaternion must have last dimension 4 (w, x, y, z), got shape {q.shape}")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if n.size == 1:     # one quaternion: Python floats, without np.all's overhead
        ok = n.item() >= 1e-12 and math.isfinite(n.item())
    else:
        ok = bool(np.all(n >= 1e-12) and np.all(np.isfinite(n)))
    if not ok:
        raise ValueError("quaternion has zero or non-finite norm; expected a unit (w, x, y, z) quaternion")
    return q / n


def quat_canonical(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) ``(..., 4)`` with the sign chosen so that ``w >= 0``."""
    q = quat_normalize(q)
    sign = np.where(q[..., :1] < 0.0, -1.0, 1.0)
    return q * sign


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of ``(..., 4)`` wxyz quaternions (rotation b first, then a).

    Broadcasts over the leading dimensions. Two single quaternions take a scalar path (about 3 us
    instead of 20 us; the filter multiplies a few per frame) with the same arithmetic, bit for bit.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape[-1:] != (4,) or b.shape[-1:] != (4,):
        raise ValueError(f"quaternions must have last dimension 4 (w, x, y, z), got shapes {a.shape} and {b.shape}")
    if a.shape == (4,) and b.shape == (4,):
        aw, ax, ay, az = a.tolist()
        bw, bx, by, bz = b.tolist()
        return np.array([
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ])
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse for unit quaternions) of ``(..., 4)`` wxyz quaternions."""
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` from wxyz quaternions ``(..., 4)`` (normalised first)."""
    w, x, y, z = np.moveaxis(quat_normalize(q), -1, 0)
    m = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return m.reshape(m.shape[:-1] + (3, 3))


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Canonical (``w >= 0``) wxyz quaternions ``(..., 4)`` from rotation matrices ``(..., 3, 3)``."""
    m = np.asarray(m, dtype=np.float64)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrix must have trailing shape (3, 3), got {m.shape}")
    batch = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    # Shepperd's method: pick the largest of w, x, y, z for numerical stability.
    cand = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    idx = np.argmax(cand, axis=1)
    q = np.empty((m.shape[0], 4))
    for i in range(m.shape[0]):
        r = m[i]
        k = idx[i]
        if k == 0:
            s = np.sqrt(max(tr[i] + 1.0, 1e-12)) * 2
            q[i] = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
        elif k == 1:
            s = np.sqrt(max(1.0 + r[0, 0] - r[1, 1] - r[2, 2], 1e-12)) * 2
            q[i] = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
        elif k == 2:
            s = np.sqrt(max(1.0 + r[1, 1] - r[0, 0] - r[2, 2], 1e-12)) * 2
            q[i] = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
        else:
            s = np.sqrt(max(1.0 + r[2, 2] - r[0, 0] - r[1, 1], 1e-12)) * 2
            q[i] = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    return quat_canonical(q).reshape(batch + (4,))


def quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
    """wxyz quaternion(s) for a rotation of ``angle`` radians about ``axis`` ``(..., 3)``."""
    axis = np.asarray(axis, dtype=np.float64)
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise ValueError("rotation axis must be non-zero")
    half = 0.5 * np.asarray(angle, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis / n], axis=-1)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` (axis * angle, angle in [0, pi]) of wxyz quaternions ``(..., 4)``."""
    q = quat_canonical(q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-12), 2.0)
    return v * scale


def quat_from_rotvec(r: np.ndarray) -> np.ndarray:
    """wxyz quaternions ``(..., 4)`` from rotation vectors ``(..., 3)`` (radians)."""
    r = np.asarray(r, dtype=np.float64)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * angle
    scale = np.where(angle > 1e-12, np.sin(half) / np.maximum(angle, 1e-12), 0.5)
    return np.concatenate([np.cos(half), r * scale], axis=-1)


def angular_error(q_true: np.ndarray, q_est: np.ndarray) -> np.ndarray:
    """Sign-invariant angle (radians) between rotations: ``arccos(clip(2<q, q_hat>^2 - 1))``.

    Args:
        q_true, q_est: ``(..., 4)`` wxyz quaternions (normalised here).
    Returns:
        ``(...)`` angles in ``[0, pi]``; ``q`` and ``-q`` give 0.
    """
    a = quat_normalize(q_true)
    b = quat_normalize(q_est)
    d = np.sum(a * b, axis=-1)
    return np.arccos(np.clip(2.0 * d * d - 1.0, -1.0, 1.0))


def random_quaternion(rng: np.random.Generator, size: int | None = None) -> np.ndarray:
    """Uniformly random rotations on SO(3) as canonical wxyz quaternions ``(4,)`` or ``(size, 4)``."""
    shape = (4,) if size is None else (size, 4)
    return quat_canonical(rng.standard_normal(shape))


def pose_to_matrix(pose: np.ndarray) -> np.ndarray:
    """4x4 homogeneous matrices ``(..., 4, 4)`` from poses ``(..., 7)`` = position (m) + wxyz quaternion."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape[-1] != 7:
        raise ValueError(f"pose must have last dimension 7 (x, y, z, qw, qx, qy, qz), got {pose.shape}")
    t = np.zeros(pose.shape[:-1] + (4, 4))
    t[..., :3, :3] = quat_to_matrix(pose[..., 3:])
    t[..., :3, 3] = pose[..., :3]
    t[..., 3, 3] = 1.0
    return t


def matrix_to_pose(t: np.ndarray) -> np.ndarray:
    """Poses ``(..., 7)`` (position + canonical wxyz quaternion) from 4x4 matrices ``(..., 4, 4)``."""
    t = np.asarray(t, dtype=np.float64)
    return np.concatenate([t[..., :3, 3], matrix_to_quat(t[..., :3, :3])], axis=-1)


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a pose ``(7,)`` to points ``(N, 3)``: ``R @ p + t``."""
    pose = np.asarray(pose, dtype=np.float64)
    r = quat_to_matrix(pose[3:])
    return np.asarray(points, dtype=np.float64) @ r.T + pose[:3]


def project_points(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel coordinates ``(N, 2)`` (u right, v down) of camera-frame points ``(N, 3)`` through ``K``."""
    points = np.asarray(points, dtype=np.float64)
    uvw = points @ np.asarray(K, dtype=np.float64).T
    return uvw[:, :2] / uvw[:, 2:3]


def camera_facing_pixels(pose: np.ndarray, points: np.ndarray, normals: np.ndarray, K: np.ndarray,
                         image_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The object-frame surface samples that face the camera at ``pose`` (7,) and project inside an
    image of ``image_shape`` (H, W), with their pixels (rounded) and depths.

    Args:
        points, normals: ``(M, 3)`` object-frame samples (m) and their outward normals.
    Returns:
        ``(index (N,) int64 into points, u (N,) int64, v (N,) int64, z (N,) float64 m)``.
    """
    t = pose_to_matrix(np.asarray(pose, np.float64))
    pts = points @ t[:3, :3].T + t[:3, 3]
    nrm = normals @ t[:3, :3].T
    index = np.flatnonzero((np.einsum("ij,ij->i", nrm, pts) < 0.0) & (pts[:, 2] > 1e-6))
    uv = np.rint(project_points(pts[index], K)).astype(np.int64)
    h, w = image_shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    return index[inside], uv[inside, 0], uv[inside, 1], pts[index[inside], 2]


def backproject_depth(depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Camera-frame points ``(N, 3)`` (float32, m) of the pixels with depth > 0 (and mask != 0).

    Pixel ``(v, u)`` has its centre at ``(u, v)`` in the convention ``K`` uses (OpenCV: the centre of the
    top-left pixel is ``(0, 0)``).
    """
    depth = np.asarray(depth)
    valid = depth > 0
    if mask is not None:
        valid &= np.asarray(mask) != 0
    v, u = np.nonzero(valid)
    z = depth[v, u].astype(np.float64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x = (u - cx) * z / fx
    y = (v - cy) * z / fy
    return np.stack([x, y, z], axis=1).astype(np.float32)
