"""Model-based point-to-plane ICP tracker: the classical baseline next to the learned estimator.

The visuotactile cloud (masked depth back-projected + contact taxels, camera frame) is aligned to
object-frame surface samples with normals. Correspondences go from each *scene* point to its nearest
*model* point (a kd-tree built once per object, queried in the object frame), trimmed to those within
the correspondence distance and, of those, the ``trim_fraction`` closest: the scene is partial and
the model complete, so this direction never asks an unseen model point for a partner. Each
Gauss-Newton step linearises the rotation (small-angle ``I + [d]x``) and minimises
``sum (n_i . (X_i' - m_i))^2``; the update is applied exactly on SO(3).

Tracking starts from the previous estimate extrapolated at constant velocity (or a caller's
``init_pose``). The first frame, the first after :meth:`ICPTracker.reset` and the first after a lost
track start from the cloud centroid with ``n_hypotheses`` orientations (a deterministic
super-Fibonacci set), keeping the best fit. Scene-to-model residuals cannot see model surface that
should be visible but is not (a box seen face-on fits inside a larger face), so hypotheses are
ranked by RMS plus ``free_space_weight`` times the share of camera-facing model points that project
where the image shows neither the object nor anything in front of them.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.spatial import cKDTree

from vihope.frame import PoseEstimate, VisuoTactileFrame
from vihope.geometry import backproject_depth, camera_facing_pixels, matrix_to_quat, pose_to_matrix, quat_to_matrix

__all__ = ["ICPConfig", "ICPTracker", "ICPResult", "icp_point_to_plane", "best_hypothesis", "free_space_violation",
           "orientation_hypotheses", "sample_surface", "visuotactile_cloud"]


def _check(name: str, ok: bool, value: object, allowed: str) -> None:
    if not ok:
        raise ValueError(f"ICPConfig.{name} must be {allowed}, got {value!r}")


def _is_int(v: object) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _pos(v: float) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v) and v > 0


@dataclass(frozen=True)
class ICPConfig:
    """Settings of :class:`ICPTracker` (distances in metres).

    Attributes:
        max_iterations: Gauss-Newton iterations per tracking fit (and for refining the best hypothesis).
        max_correspondence_distance: scene-model pairs farther apart are dropped while tracking (m).
        n_hypotheses: orientation hypotheses tried when (re-)acquiring the object.
        min_points: fewer cloud points than this gives an invalid estimate.
        trim_fraction: share of the closest pairs (within the distance) kept each iteration, (0, 1].
        max_points: the cloud is subsampled (evenly, deterministically) to at most this many points.
        hypothesis_iterations: iterations per hypothesis during acquisition.
        hypothesis_points: the cloud is subsampled to at most this many points for the hypotheses.
        init_correspondence_distance: correspondence distance during acquisition (m).
        lost_rms: a fit whose trimmed RMS point distance exceeds this is reported lost (m).
        free_space_weight: metres of RMS that a 100 % free-space violation costs a hypothesis.
        rotation_tol, translation_tol: stop when a step is below both (rad, m).
        predict_motion: start tracking from the constant-velocity extrapolation of the last two poses.
    """

    max_iterations: int = 20
    max_correspondence_distance: float = 0.01
    n_hypotheses: int = 24
    min_points: int = 30
    trim_fraction: float = 1.0
    max_points: int = 1000
    hypothesis_iterations: int = 6
    hypothesis_points: int = 100
    init_correspondence_distance: float = 0.05
    lost_rms: float = 0.005
    free_space_weight: float = 0.02
    rotation_tol: float = 1e-3
    translation_tol: float = 1e-4
    predict_motion: bool = True

    def __post_init__(self) -> None:
        _check("max_iterations", _is_int(self.max_iterations) and 1 <= self.max_iterations <= 1000,
               self.max_iterations, "an integer in [1, 1000]")
        _check("max_correspondence_distance", _pos(self.max_correspondence_distance),
               self.max_correspondence_distance, "a finite distance > 0 m")
        _check("n_hypotheses", _is_int(self.n_hypotheses) and 1 <= self.n_hypotheses <= 10_000,
               self.n_hypotheses, "an integer in [1, 10000]")
        _check("min_points", _is_int(self.min_points) and 6 <= self.min_points <= 1_000_000,
               self.min_points, "an integer in [6, 1000000] (6 unknowns need >= 6 points)")
        _check("trim_fraction", isinstance(self.trim_fraction, (int, float)) and 0 < self.trim_fraction <= 1,
               self.trim_fraction, "in (0, 1]")
        _check("max_points", _is_int(self.max_points) and self.max_points >= self.min_points,
               self.max_points, f"an integer >= min_points ({self.min_points})")
        _check("hypothesis_iterations", _is_int(self.hypothesis_iterations)
               and 1 <= self.hypothesis_iterations <= 1000, self.hypothesis_iterations, "an integer in [1, 1000]")
        _check("hypothesis_points", _is_int(self.hypothesis_points) and self.hypothesis_points >= 6,
               self.hypothesis_points, "an integer >= 6")
        _check("init_correspondence_distance", _pos(self.init_correspondence_distance),
               self.init_correspondence_distance, "a finite distance > 0 m")
        _check("lost_rms", _pos(self.lost_rms), self.lost_rms, "a finite distance > 0 m")
        _check("free_space_weight", isinstance(self.free_space_weight, (int, float))
               and math.isfinite(self.free_space_weight) and self.free_space_weight >= 0,
               self.free_space_weight, "a finite weight >= 0 m")
        _check("rotation_tol", _pos(self.rotation_tol), self.rotation_tol, "a finite angle > 0 rad")
        _check("translation_tol", _pos(self.translation_tol), self.translation_tol, "a finite distance > 0 m")
        _check("predict_motion", isinstance(self.predict_motion, bool), self.predict_motion, "a bool")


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
    return cloud if max_points is None else _subsample(cloud, max_points)


def _subsample(cloud: np.ndarray, max_points: int) -> np.ndarray:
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


class ICPTracker:
    """Frame-to-model point-to-plane ICP tracker over a set of known objects.

    Args:
        models: object name -> ``(points (M, 3), normals (M, 3))`` object-frame surface samples (m).
        config: :class:`ICPConfig`.
        appearance: optional :class:`vihope.appearance.AppearanceCheck`: after each accepted fit of a
            near-symmetric object, the geometrically equivalent flip whose colours agree better with
            the image replaces it (geometry alone cannot tell a mustard bottle's front from its back,
            and the track would keep whichever face it acquired).

    Example:
        >>> tracker = ICPTracker({"box": sample_surface(v, f, 2000, rng)})  # doctest: +SKIP
        >>> est = tracker.estimate(frame)                                   # doctest: +SKIP
    """

    def __init__(self, models: Mapping[str, tuple[np.ndarray, np.ndarray]],
                 config: ICPConfig = ICPConfig(), appearance: Any = None) -> None:
        if not isinstance(config, ICPConfig):
            raise ValueError(f"config must be an ICPConfig, got {type(config).__name__}")
        if appearance is not None and not callable(getattr(appearance, "choose", None)):
            raise ValueError(f"appearance must be a vihope.appearance.AppearanceCheck (or have its choose()), "
                             f"got {type(appearance).__name__}")
        self._appearance = appearance
        if not models:
            raise ValueError("models is empty: give {object_name: (points (M, 3), normals (M, 3))}")
        self.config = config
        self._models: dict[str, tuple[np.ndarray, np.ndarray, cKDTree]] = {}
        for name, model in models.items():
            pts = np.asarray(model[0], dtype=np.float64)
            nrm = np.asarray(model[1], dtype=np.float64)
            if pts.ndim != 2 or pts.shape[1] != 3 or nrm.shape != pts.shape or len(pts) < 6:
                raise ValueError(f"model {name!r} must be (points (M, 3), normals (M, 3)) with M >= 6, "
                                 f"got {pts.shape} and {nrm.shape}")
            norm = np.linalg.norm(nrm, axis=1, keepdims=True)
            if np.any(norm < 1e-9) or not np.all(np.isfinite(pts)):
                raise ValueError(f"model {name!r} has zero normals or non-finite points")
            self._models[name] = (pts, nrm / norm, cKDTree(pts))
        self._hypotheses = orientation_hypotheses(config.n_hypotheses)
        self.reset()

    @property
    def object_names(self) -> list[str]:
        """Names of the known objects."""
        return sorted(self._models)

    @property
    def last_result(self) -> ICPResult | None:
        """The ICP fit of the last :meth:`estimate` call (None before the first fit)."""
        return self._last_result

    def reset(self) -> None:
        """Forget the track: the next frame is acquired from orientation hypotheses."""
        self._track_name: str | None = None
        self._history: list[np.ndarray] = []   # the last (up to two) consecutive tracked poses
        self._last_result: ICPResult | None = None

    def _model_for(self, object_name: str | None) -> tuple[str, tuple[np.ndarray, np.ndarray, cKDTree]]:
        if object_name is None and len(self._models) == 1:
            name = next(iter(self._models))
            return name, self._models[name]
        if object_name not in self._models:
            raise ValueError(f"unknown object {object_name!r}: the ICP tracker has models for "
                             f"{self.object_names}; set frame.object_name to one of them")
        return object_name, self._models[object_name]

    def _fit(self, cloud: np.ndarray, model: tuple, init: np.ndarray, iterations: int, dist: float) -> ICPResult:
        c = self.config
        return icp_point_to_plane(cloud, model[2], model[0], model[1], init, iterations, dist,
                                  c.trim_fraction, c.rotation_tol, c.translation_tol)

    def _acquire(self, cloud: np.ndarray, model: tuple, frame: VisuoTactileFrame) -> ICPResult:
        c = self.config
        pts = model[0]
        centroid = cloud.mean(axis=0)
        model_centre = pts.mean(axis=0)
        # the visible surface lies in front of the object's centre: start half a radius behind it
        radius = float(np.mean(np.linalg.norm(pts - model_centre, axis=1)))
        centre = centroid + 0.5 * radius * centroid / max(float(np.linalg.norm(centroid)), 1e-9)
        inits = [np.concatenate([centre - quat_to_matrix(q) @ model_centre, q]) for q in self._hypotheses]
        best = best_hypothesis(_subsample(cloud, c.hypothesis_points), model[2], pts, model[1], inits,
                               c.hypothesis_iterations, c.init_correspondence_distance, frame, c.free_space_weight,
                               c.trim_fraction, c.rotation_tol, c.translation_tol)
        return self._fit(cloud, model, best.pose, c.max_iterations, c.max_correspondence_distance)

    def _predicted_pose(self) -> np.ndarray:
        """The last pose, extrapolated by the last inter-frame motion when enabled and known."""
        last = self._history[-1]
        if not self.config.predict_motion or len(self._history) < 2:
            return last
        t_prev, t_last = pose_to_matrix(self._history[0]), pose_to_matrix(last)
        delta = t_last @ np.linalg.inv(t_prev)               # camera-frame motion of the last frame
        rot = delta[:3, :3] @ t_last[:3, :3]
        return np.concatenate([2.0 * last[:3] - self._history[0][:3], matrix_to_quat(rot)])

    def estimate(self, frame: VisuoTactileFrame, init_pose: np.ndarray | None = None) -> PoseEstimate:
        """Fit the model of ``frame.object_name`` to the frame's visuotactile cloud.

        Args:
            frame: the observation; ``object_name`` selects the model (may be None with one model).
            init_pose: optional ``(7,)`` T_cam_obj to start from instead of the tracked prediction.
        Returns:
            The fitted pose (``centroid`` = centroid of the fitted, subsampled cloud); invalid when
            the cloud has fewer than ``min_points`` points (the track is kept, its velocity dropped)
            or the fit's RMS exceeds ``lost_rms`` (the track is reset).
        """
        start = time.perf_counter()
        if not isinstance(frame, VisuoTactileFrame):
            raise ValueError(f"estimate expects a VisuoTactileFrame, got {type(frame).__name__}")
        name, model = self._model_for(frame.object_name)
        c = self.config
        if init_pose is not None:
            init_pose = np.asarray(init_pose, dtype=np.float64).reshape(-1)
            if init_pose.shape != (7,) or not np.all(np.isfinite(init_pose)):
                raise ValueError(f"init_pose must be a finite (7,) position + wxyz quaternion, got {init_pose.shape}")
        if name != self._track_name:
            self._history = []
        cloud = visuotactile_cloud(frame, c.max_points)
        if len(cloud) < c.min_points:
            self._history = self._history[-1:]
            return PoseEstimate.invalid(f"too few points: {len(cloud)} < min_points={c.min_points} "
                                        f"(empty mask and no contact?)", _ms(start))
        if init_pose is not None:
            result = self._fit(cloud, model, init_pose, c.max_iterations, c.max_correspondence_distance)
        elif self._history:
            result = self._fit(cloud, model, self._predicted_pose(), c.max_iterations,
                               c.max_correspondence_distance)
        else:
            result = self._acquire(cloud, model, frame)
        self._last_result = result
        if result.rms > c.lost_rms:
            self.reset()
            self._last_result = result
            return PoseEstimate.invalid(f"ICP lost the track: trimmed RMS {result.rms * 1000:.1f} mm > "
                                        f"lost_rms {c.lost_rms * 1000:.1f} mm; re-acquiring next frame",
                                        _ms(start))
        if self._appearance is not None:     # a near-symmetric object's flip, settled by its colours
            result, _ = self._appearance.choose(name, frame, cloud, result, model)
            self._last_result = result
        self._track_name = name
        self._history = (self._history + [result.pose])[-2:]
        return PoseEstimate(result.pose[:3].copy(), result.pose[3:].copy(), valid=True,
                            latency_ms=_ms(start), centroid=cloud.mean(axis=0))


def _ms(start: float) -> float:
    return (time.perf_counter() - start) * 1000.0
