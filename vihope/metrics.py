"""Pose and shape metrics of the paper's evaluation (positions in metres, angles in degrees).

Pose metrics take batches: positions ``(N, 3)``, wxyz quaternions ``(N, 4)``, poses ``(N, 7)`` =
position + wxyz quaternion (``T_cam_obj``). Shape metrics take ``(N, R, R, R)`` bool voxel grids in
the paper's normalised frame (a grid over ``[-extent, extent]^3``).

Conventions, fixed here once:

- angular error is sign-invariant, ``arccos(clip(2<q, q_hat>^2 - 1))`` (q and -q are one rotation);
  the symmetric angular error ("Angular-S") first folds the estimate onto the symmetry-equivalent
  nearest the truth (geometric symmetries; near-symmetric objects keep the plain error);
- ADD is the mean distance between corresponding transformed model points; ADD-S the mean distance
  from each estimated model point to the closest true model point (symmetry-aware);
- voxel IoU of two empty grids is 1.0 (they agree perfectly);
- voxel Chamfer distance is ``mean_a min_b |a-b|^2 + mean_b min_a |a-b|^2`` over occupied voxel
  centres (squared distances, summed over the two directions, not halved); two empty grids give 0,
  exactly one empty grid gives ``inf``;
- F-score uses precision = share of ``a`` within ``threshold`` of ``b``, recall = share of ``b``
  within ``threshold`` of ``a``; two empty sets give 1.0, exactly one empty set gives 0.0.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import t as student_t

from vihope.geometry import angular_error, quat_to_matrix
from vihope.symmetry import Symmetry, fold_to_reference

__all__ = [
    "position_error",
    "angular_error_deg",
    "angular_error_sym_deg",
    "add",
    "add_s",
    "voxel_iou",
    "voxel_chamfer",
    "fscore",
    "mean_ci95",
    "clustered_mean_ci95",
    "paired_difference_ci95",
    "flip_rate",
]


def _as_batch(x: np.ndarray, width: int, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ValueError(f"{name} must have shape (N, {width}), got {arr.shape}; "
                         f"stack single entries with x[None] to make a batch of one")
    return arr


def _same_length(a: np.ndarray, b: np.ndarray, name_a: str, name_b: str) -> None:
    if a.shape[0] != b.shape[0]:
        raise ValueError(f"{name_a} and {name_b} must have the same batch size N, "
                         f"got {a.shape[0]} and {b.shape[0]}")


def position_error(t_true: np.ndarray, t_est: np.ndarray) -> np.ndarray:
    """Euclidean position errors ``(N,)`` in metres of positions ``(N, 3)``."""
    a = _as_batch(t_true, 3, "t_true")
    b = _as_batch(t_est, 3, "t_est")
    _same_length(a, b, "t_true", "t_est")
    return np.linalg.norm(a - b, axis=1)


def angular_error_deg(q_true: np.ndarray, q_est: np.ndarray) -> np.ndarray:
    """Sign-invariant rotation errors ``(N,)`` in degrees, in ``[0, 180]``, of wxyz quaternions ``(N, 4)``."""
    a = _as_batch(q_true, 4, "q_true")
    b = _as_batch(q_est, 4, "q_est")
    _same_length(a, b, "q_true", "q_est")
    return np.degrees(angular_error(a, b))


def angular_error_sym_deg(q_true: np.ndarray, q_est: np.ndarray, symmetry: Symmetry | None) -> np.ndarray:
    """Rotation errors ``(N,)`` in degrees after the object's geometric symmetry.

    Each estimate is replaced by its symmetry-equivalent nearest the truth
    (:func:`vihope.symmetry.fold_to_reference`) before :func:`angular_error_deg`; for an object
    without symmetry, or a ``near_symmetric`` one (whose appearance tells the symmetric poses apart,
    so a flip is a real error), this is the plain error. This is the rotation counterpart of ADD-S:
    a can turned about its axis is not wrong.
    """
    a = _as_batch(q_true, 4, "q_true")
    b = _as_batch(q_est, 4, "q_est")
    _same_length(a, b, "q_true", "q_est")
    if symmetry is None or not symmetry.is_symmetric or symmetry.near_symmetric:
        return angular_error_deg(a, b)
    folded = np.stack([fold_to_reference(e, t, symmetry) for e, t in zip(b, a)]) if len(a) else b
    return angular_error_deg(a, folded)


def _check_model_and_poses(model_points: np.ndarray, pose_true: np.ndarray,
                           pose_est: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pts = _as_batch(model_points, 3, "model_points")
    if pts.shape[0] == 0:
        raise ValueError("model_points is empty; expected (M, 3) object-frame surface samples with M >= 1")
    pt = _as_batch(pose_true, 7, "pose_true")
    pe = _as_batch(pose_est, 7, "pose_est")
    _same_length(pt, pe, "pose_true", "pose_est")
    return pts, pt, pe


def _est_points_in_true_frame(pts: np.ndarray, pt: np.ndarray, pe: np.ndarray) -> np.ndarray:
    """``(N, M, 3)``: model points moved by the estimated pose, expressed in the true object frame.

    Distances are rigid-invariant, so comparing these with the untransformed model points equals
    comparing both transformed clouds in the camera frame (and lets ADD-S use one kd-tree).
    """
    r_true = quat_to_matrix(pt[:, 3:])
    r_est = quat_to_matrix(pe[:, 3:])
    r_true_t = np.swapaxes(r_true, 1, 2)
    r_rel = r_true_t @ r_est                                           # R_true^T R_est
    t_rel = (r_true_t @ (pe[:, :3] - pt[:, :3])[:, :, None])[:, :, 0]  # R_true^T (t_est - t_true)
    return pts[None] @ np.swapaxes(r_rel, 1, 2) + t_rel[:, None, :]


def _chunked(pts: np.ndarray, pt: np.ndarray, pe: np.ndarray, reduce, max_values: int = 2_000_000) -> np.ndarray:
    """Apply ``reduce`` to :func:`_est_points_in_true_frame` in pose chunks that bound memory."""
    step = max(1, max_values // max(len(pts), 1))
    out = [reduce(_est_points_in_true_frame(pts, pt[i:i + step], pe[i:i + step]))
           for i in range(0, len(pt), step)]
    return np.concatenate(out) if out else np.zeros(0)


def add(model_points: np.ndarray, pose_true: np.ndarray, pose_est: np.ndarray) -> np.ndarray:
    """ADD ``(N,)`` in metres: mean distance between corresponding model points under the two poses.

    Args:
        model_points: ``(M, 3)`` object-frame points (m).
        pose_true, pose_est: ``(N, 7)`` poses (position + wxyz quaternion).
    """
    pts, pt, pe = _check_model_and_poses(model_points, pose_true, pose_est)
    return _chunked(pts, pt, pe, lambda moved: np.linalg.norm(moved - pts[None], axis=2).mean(axis=1))


def add_s(model_points: np.ndarray, pose_true: np.ndarray, pose_est: np.ndarray) -> np.ndarray:
    """ADD-S ``(N,)`` in metres: mean distance from each estimated model point to the closest true one.

    Args:
        model_points: ``(M, 3)`` object-frame points (m).
        pose_true, pose_est: ``(N, 7)`` poses (position + wxyz quaternion).
    """
    pts, pt, pe = _check_model_and_poses(model_points, pose_true, pose_est)
    tree = cKDTree(pts)

    def mean_closest(moved: np.ndarray) -> np.ndarray:
        dist, _ = tree.query(moved.reshape(-1, 3), k=1)
        return dist.reshape(moved.shape[0], moved.shape[1]).mean(axis=1)

    return _chunked(pts, pt, pe, mean_closest)


def _check_voxels(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    va = np.asarray(a)
    vb = np.asarray(b)
    if va.ndim != 4 or va.shape[1] != va.shape[2] or va.shape[2] != va.shape[3]:
        raise ValueError(f"voxel grids must have shape (N, R, R, R), got {va.shape}; "
                         f"add a batch axis with grid[None] for a single grid")
    if vb.shape != va.shape:
        raise ValueError(f"voxel grids must have the same shape, got {va.shape} and {vb.shape}")
    return va.astype(bool), vb.astype(bool)


def voxel_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection over union ``(N,)`` of occupancy grids ``(N, R, R, R)``; two empty grids give 1.0."""
    va, vb = _check_voxels(a, b)
    inter = np.logical_and(va, vb).reshape(va.shape[0], -1).sum(axis=1)
    union = np.logical_or(va, vb).reshape(va.shape[0], -1).sum(axis=1)
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


def _voxel_centres(grid: np.ndarray, extent: float) -> np.ndarray:
    """``(K, 3)`` centres of the occupied cells of an ``(R, R, R)`` grid over ``[-extent, extent]^3``."""
    res = grid.shape[0]
    idx = np.argwhere(grid)
    return -extent + (idx + 0.5) * (2.0 * extent / res)


def _chamfer_points(pa: np.ndarray, pb: np.ndarray) -> float:
    if len(pa) == 0 and len(pb) == 0:
        return 0.0
    if len(pa) == 0 or len(pb) == 0:
        return math.inf
    d_ab, _ = cKDTree(pb).query(pa, k=1)
    d_ba, _ = cKDTree(pa).query(pb, k=1)
    return float(np.mean(d_ab ** 2) + np.mean(d_ba ** 2))


def voxel_chamfer(a: np.ndarray, b: np.ndarray, extent: float = 1.0) -> np.ndarray:
    """Chamfer distance ``(N,)`` between occupied voxel-centre sets of grids ``(N, R, R, R)``.

    The grid spans ``[-extent, extent]^3`` (the paper's normalised frame, ``extent = 1``); the value is
    ``mean_a min_b |a-b|^2 + mean_b min_a |a-b|^2`` in squared normalised units. Both grids empty give
    0.0; exactly one empty gives ``inf``.
    """
    if not (math.isfinite(extent) and extent > 0):
        raise ValueError(f"extent must be a finite positive half-width, got {extent}")
    va, vb = _check_voxels(a, b)
    return np.array([_chamfer_points(_voxel_centres(ga, extent), _voxel_centres(gb, extent))
                     for ga, gb in zip(va, vb)], dtype=np.float64)


def _point_set(x: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (K, 3), got {arr.shape}")
    return arr


def fscore(a_points: np.ndarray, b_points: np.ndarray, threshold: float) -> float:
    """F-score of two point sets ``(A, 3)``, ``(B, 3)`` at a distance ``threshold`` (same units).

    Precision: share of ``a`` within ``threshold`` of ``b``; recall: share of ``b`` within ``threshold``
    of ``a``; F = 2PR / (P + R) (0 when P + R = 0). Two empty sets give 1.0, one empty set 0.0.
    """
    if not (math.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold must be a finite positive distance, got {threshold}")
    pa = _point_set(a_points, "a_points")
    pb = _point_set(b_points, "b_points")
    if len(pa) == 0 and len(pb) == 0:
        return 1.0
    if len(pa) == 0 or len(pb) == 0:
        return 0.0
    d_ab, _ = cKDTree(pb).query(pa, k=1)
    d_ba, _ = cKDTree(pa).query(pb, k=1)
    precision = float(np.mean(d_ab <= threshold))
    recall = float(np.mean(d_ba <= threshold))
    if precision + recall == 0.0:
        return 0.0
    return 2.0 * precision * recall / (precision + recall)


def mean_ci95(x: np.ndarray) -> tuple[float, float]:
    """Mean and 95 % confidence half-width of the values ``x`` (any shape, flattened).

    The half-width is ``q * std(ddof=1) / sqrt(n)`` with ``q`` the Student-t 0.975 quantile for
    ``n < 30`` and 1.96 otherwise. ``n = 0`` gives ``(nan, nan)``; ``n = 1`` gives ``(x, nan)``.
    Non-finite values are kept (a NaN in gives a NaN out): filter them first if that is intended.
    """
    v = np.asarray(x, dtype=np.float64).ravel()
    n = v.size
    if n == 0:
        return math.nan, math.nan
    mean = float(np.mean(v))
    if n == 1:
        return mean, math.nan
    q = float(student_t.ppf(0.975, df=n - 1)) if n < 30 else 1.96
    return mean, q * float(np.std(v, ddof=1)) / math.sqrt(n)


def clustered_mean_ci95(x: np.ndarray, groups: np.ndarray) -> tuple[float, float, int]:
    """Mean of all values ``x`` with a 95 % CI that treats each group (trajectory) as one sample.

    Frames of one trajectory are strongly correlated, so the per-frame interval of :func:`mean_ci95`
    is too narrow. The mean is the plain mean of every value; its standard error is the
    cluster-robust one, ``sqrt(G / (G - 1) * sum_g (sum_{i in g} (x_i - mean))^2) / N`` over ``G``
    groups, and the quantile is Student-t's with ``G - 1`` degrees of freedom (1.96 from 30 groups),
    as in :func:`mean_ci95`. One value per group gives exactly :func:`mean_ci95`; groups of equal
    size and constant value give :func:`mean_ci95` of the group values.

    Args:
        x: ``(N,)`` values (non-finite values give a NaN result: filter them first).
        groups: ``(N,)`` label of each value's group.
    Returns:
        ``(mean, 95 % half-width, number of groups)``; no values: ``(nan, nan, 0)``; one group: the
        half-width is nan.
    """
    v = np.asarray(x, dtype=np.float64).ravel()
    g = np.asarray(groups).ravel()
    if v.shape != g.shape:
        raise ValueError(f"x and groups must have the same length, got {v.shape} and {g.shape}")
    if v.size == 0:
        return math.nan, math.nan, 0
    mean = float(np.mean(v))
    _, inverse = np.unique(g, return_inverse=True)
    n_groups = int(inverse.max()) + 1
    if n_groups == 1:
        return mean, math.nan, 1
    sums = np.bincount(inverse, weights=v - mean, minlength=n_groups)
    se = math.sqrt(n_groups / (n_groups - 1) * float(np.sum(sums ** 2))) / v.size
    q = float(student_t.ppf(0.975, df=n_groups - 1)) if n_groups < 30 else 1.96
    return mean, q * se, n_groups


def paired_difference_ci95(a: np.ndarray, b: np.ndarray, groups: np.ndarray) -> tuple[float, float, int]:
    """Mean of ``b - a`` on paired frames, with a 95 % CI that treats each group as one sample.

    Frames of one trajectory are not independent, so the difference is averaged per group
    (trajectory) first, and the half-width is :func:`mean_ci95` over those group means.

    Args:
        a, b: ``(N,)`` per-frame values of two methods on the same N frames.
        groups: ``(N,)`` integer label of each frame's group (e.g. its trajectory).
    Returns:
        ``(mean difference over groups, 95 % half-width, number of groups)``; pairs with a
        non-finite value in ``a`` or ``b`` are left out (no pairs: ``(nan, nan, 0)``).
    """
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    g = np.asarray(groups).ravel()
    if not (a.shape == b.shape == g.shape):
        raise ValueError(f"a, b and groups must have the same length, got {a.shape}, {b.shape} and {g.shape}")
    ok = np.isfinite(a) & np.isfinite(b)
    if not ok.any():
        return math.nan, math.nan, 0
    labels, inverse = np.unique(g[ok], return_inverse=True)
    per_group = np.bincount(inverse, weights=(b - a)[ok]) / np.bincount(inverse)
    mean, half = mean_ci95(per_group)
    return mean, half, int(labels.size)


def flip_rate(ang_err_deg: np.ndarray, threshold_deg: float = 90.0) -> float:
    """Share of frames whose angular error (degrees) exceeds ``threshold_deg``; ``nan`` for no frames."""
    if not (0.0 <= threshold_deg <= 180.0):
        raise ValueError(f"threshold_deg must be in [0, 180] degrees, got {threshold_deg}")
    v = np.asarray(ang_err_deg, dtype=np.float64).ravel()
    if v.size == 0:
        return math.nan
    return float(np.mean(v > threshold_deg))
