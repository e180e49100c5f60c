"""Point-to-plane registration of a visuotactile cloud to an object model: the pieces the ICP tracker
(:mod:`vihope.icp`), the refiner (:mod:`vihope.refine`) and the appearance check
(:mod:`vihope.appearance`) share.

Correspondences go from each *scene* point (camera frame) to its nearest *model* point (object-frame
surface samples with normals, a kd-tree built once per object), trimmed to those within the
correspondence distance and, of those, the ``trim_fraction`` closest: the scene is partial and the
model complete, so this direction never asks an unseen model point for a partner. Each Gauss-Newton
step linearises the rotation (small-angle ``I + [d]x``) and minimises ``sum (n_i . (X_i' - m_i))^2``;
the update is applied exactly on SO(3). Scene-to-model residuals cannot see model surface that
should be visible but is not, so :func:`best_hypothesis` adds the :func:`free_space_violation` term.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.spatial import cKDTree

from vihope.frame import VisuoTactileFrame
from vihope.geometry import backproject_depth, camera_facing_pixels, matrix_to_quat, quat_to_matrix

__all__ = ["ICPResult", "icp_point_to_plane", "best_hypothesis", "free_space_violation", "orientation_hypotheses",
           "sample_surface", "subsample_cloud", "visuotactile_cloud"]


@dataclass(frozen=True)
class ICPResult:
    """One ICP fit: ``pose`` (7,) T_cam_obj, trimmed RMS point distance ``rms`` (m), inlier count."""

    pose: np.ndarray
    rms: float
    n_inliers: int
    iterations: int


def orientation_hypotheses(n: int) -> np.ndarray:
    """``(n, 4)`` near-uniform wxyz quaternions on SO(3) (super-Fibonacci spiral), identity first."""
    phi = math.sqrt(2.0)
    psi = 1.533751168755204288118041  # the real root of psi^4 = psi + 4
    s = np.arange(n - 1, dtype=np.float64) + 0.5
    r = np.sqrt(s / max(n - 1, 1))
    big_r = np.sqrt(1.0 - s / max(n - 1, 1))
    alpha, beta = 2 * np.pi * s / phi, 2 * np.pi * s / psi
    q = np.stack([r * np.sin(alpha), r * np.cos(alpha), big_r * np.sin(beta), big_r * np.cos(beta)], axis=1)
    q = np.where(q[:, :1] < 0, -q, q)
    return np.concatenate([[[1.0, 0.0, 0.0, 0.0]], q], axis=0)[:n]


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted surface samples ``(n, 3)`` and their outward face normals ``(n, 3)`` of a mesh."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ValueError(f"expected vertices (V, 3) and faces (F, 3) with F >= 1, got {v.shape} and {f.shape}")
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    if area.sum() <= 0:
        raise ValueError("mesh has zero surface area; expected a non-degenerate triangle mesh")
    pick = rng.choice(len(f), size=n, p=area / area.sum())
    u, w = rng.random(n), rng.random(n)
    flip = u + w > 1.0
    u[flip], w[flip] = 1.0 - u[flip], 1.0 - w[flip]
    t = tri[pick]
    points = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + w[:, None] * (t[:, 2] - t[:, 0])
    normals = cross[pick] / np.maximum(np.linalg.norm(cross[pick], axis=1, keepdims=True), 1e-30)
    return points, normals


def visuotactile_cloud(frame: VisuoTactileFrame, max_points: int | None = None) -> np.ndarray:
    """``(N, 3)`` camera-frame cloud (m): masked depth back-projected plus the contact taxels.

    With ``max_points`` the cloud is subsampled evenly (deterministic) to at most that many points.
    """
    depth_pts = backproject_depth(frame.depth, frame.K, frame.mask).astype(np.float64)
    cloud = np.concatenate([depth_pts, np.asarray(frame.tactile_points, np.float64).reshape(-1, 3)])
    return cloud if max_points is None else subsample_cloud(cloud, max_points)


def subsample_cloud(cloud: np.ndarray, max_points: int) -> np.ndarray:
    """At most ``max_points`` rows of ``cloud``, evenly spaced (deterministic)."""
    if len(cloud) <= max_points:
        return cloud
    return cloud[np.linspace(0, len(cloud) - 1, max_points).round().astype(np.int64)]


def _trimmed(dist: np.ndarray, max_dist: float, trim_fraction: float) -> np.ndarray:
    """Bool mask of the pairs kept: finite, within ``max_dist`` and among the closest ``trim_fraction``."""
    keep = dist <= max_dist                  # a miss of the k-d tree is inf (and NaN never occurs)
    if trim_fraction < 1.0:
        n_keep = int(np.count_nonzero(keep))
        if n_keep > 0:
            kth = max(0, int(math.ceil(trim_fraction * n_keep)) - 1)
            keep &= dist <= np.partition(dist[keep], kth)[kth]
    return keep


def _fit_rms(dist: np.ndarray, cap: float, trim_fraction: float) -> float:
    """RMS of the ``trim_fraction`` smallest distances, each capped at ``cap`` (misses count as ``cap``)."""
    d = np.minimum(dist, cap)                # inf (a miss) -> cap
    if trim_fraction < 1.0:
        k = max(1, int(math.ceil(trim_fraction * len(d))))
        d = np.partition(d, k - 1)[:k]
    return math.sqrt(float(np.dot(d, d)) / len(d))


def _rotvec_matrix(w: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a rotation vector (3,) (radians), by Rodrigues' formula."""
    x, y, z = float(w[0]), float(w[1]), float(w[2])
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < 1e-12:
        return np.array([[1.0, -z, y], [z, 1.0, -x], [-y, x, 1.0]])
    s, c1 = math.sin(theta) / theta, (1.0 - math.cos(theta)) / (theta * theta)
    return np.array([[1.0 - c1 * (y * y + z * z), c1 * x * y - s * z, c1 * x * z + s * y],
                     [c1 * x * y + s * z, 1.0 - c1 * (x * x + z * z), c1 * y * z - s * x],
                     [c1 * x * z - s * y, c1 * y * z + s * x, 1.0 - c1 * (x * x + y * y)]])


def icp_point_to_plane(scene: np.ndarray, tree: cKDTree, model_points: np.ndarray, model_normals: np.ndarray,
                       pose_init: np.ndarray, max_iterations: int, max_dist: float,
                       trim_fraction: float = 1.0, rotation_tol: float = 1e-3,
                       translation_tol: float = 1e-4) -> ICPResult:
    """Point-to-plane ICP of a camera-frame ``scene`` ``(N, 3)`` against an object-frame model.

    Args:
        scene: ``(N, 3)`` camera-frame points (m).
        tree: kd-tree over ``model_points`` ``(M, 3)`` (object frame); ``model_normals`` ``(M, 3)`` unit.
        pose_init: ``(7,)`` initial T_cam_obj.
        max_iterations, max_dist, trim_fraction, rotation_tol, translation_tol: as in :class:`ICPConfig`.
    Returns:
        The fitted pose, with the trimmed, capped RMS point distance (m) and the inlier count of the
        last linearisation (one step before the returned pose: no extra kd-tree query).
    """
    r0 = quat_to_matrix(pose_init[3:])
    r_inv = r0.T.copy()                      # object <- camera
    t_inv = -r0.T @ np.asarray(pose_init[:3], np.float64)
    iterations, rms, n_inliers = 0, max_dist, 0
    rot_tol2, trans_tol2 = rotation_tol * rotation_tol, translation_tol * translation_tol
    for iterations in range(1, max_iterations + 1):
        x = scene @ r_inv.T
        x += t_inv
        dist, idx = tree.query(x, k=1, distance_upper_bound=max_dist)
        keep = _trimmed(dist, max_dist, trim_fraction)
        rms = _fit_rms(dist, max_dist, trim_fraction)
        ik = idx[keep]
        n_inliers = len(ik)
        if n_inliers < 6:
            break
        xk, nk = x[keep], model_normals[ik]
        residual = np.einsum("ij,ij->i", nk, xk - model_points[ik])
        jac = np.empty((n_inliers, 6))       # d residual / d (rotation, translation): [x cross n, n]
        jac[:, 0] = xk[:, 1] * nk[:, 2] - xk[:, 2] * nk[:, 1]
        jac[:, 1] = xk[:, 2] * nk[:, 0] - xk[:, 0] * nk[:, 2]
        jac[:, 2] = xk[:, 0] * nk[:, 1] - xk[:, 1] * nk[:, 0]
        jac[:, 3:] = nk
        jtj = jac.T @ jac
        jtj.flat[::7] += 1e-12 + 1e-4 * float(np.trace(jtj)) / 6.0   # keeps unobservable directions (a can's spin) still
        step = np.linalg.solve(jtj, -(jac.T @ residual))
        d_rot = _rotvec_matrix(step[:3])
        r_inv = d_rot @ r_inv
        t_inv = d_rot @ t_inv + step[3:]
        if float(step[:3] @ step[:3]) < rot_tol2 and float(step[3:] @ step[3:]) < trans_tol2:
            break
    rot = r_inv.T
    pose = np.concatenate([-rot @ t_inv, matrix_to_quat(rot)])
    return ICPResult(pose=pose, rms=rms, n_inliers=n_inliers, iterations=iterations)


def free_space_violation(pose: np.ndarray, model_points: np.ndarray, model_normals: np.ndarray,
                         frame: VisuoTactileFrame, margin: float = 0.005) -> float:
    """Share of camera-facing model points that the image contradicts, in ``[0, 1]``.

    A model point at ``pose`` (7,) that faces the camera and projects inside the image contradicts it
    when its pixel is off the object mask and shows no return or something behind the point (by more
    than ``margin`` m); occluders in front of it (a finger) do not count. 0.0 when no point projects.
    """
    _, u, v, z = camera_facing_pixels(pose, model_points, model_normals, frame.K, frame.depth.shape)
    if not len(u):
        return 0.0
    d = frame.depth[v, u]
    violated = (frame.mask[v, u] == 0) & ((d <= 0) | (d > z + margin))
    return float(violated.mean())


def best_hypothesis(scene: np.ndarray, tree: cKDTree, model_points: np.ndarray, model_normals: np.ndarray,
                    inits: Sequence[np.ndarray], iterations: int, max_dist: float, frame: VisuoTactileFrame,
                    free_space_weight: float, trim_fraction: float = 1.0, rotation_tol: float = 1e-3,
                    translation_tol: float = 1e-4) -> ICPResult:
    """The best of short ICP fits from each initial pose ``(7,)`` of ``inits``: lowest trimmed RMS
    plus ``free_space_weight`` times :func:`free_space_violation` (on ~500 model points; skipped
    when the weight is 0 or the frame's mask is empty). Arguments as :func:`icp_point_to_plane`."""
    check = slice(None, None, max(1, len(model_points) // 500))
    use_free_space = free_space_weight > 0 and bool(np.any(frame.mask))
    best, best_score = None, math.inf
    for init in inits:
        res = icp_point_to_plane(scene, tree, model_points, model_normals, init, iterations, max_dist,
                                 trim_fraction, rotation_tol, translation_tol)
        score = res.rms
        if use_free_space:
            score += free_space_weight * free_space_violation(res.pose, model_points[check], model_normals[check],
                                                              frame)
        if score < best_score:
            best, best_score = res, score
    return best
