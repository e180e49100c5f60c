"""Model-based point-to-plane ICP tracker: the classical baseline next to the learned estimator.

The visuotactile cloud (masked depth back-projected + contact taxels, camera frame) is aligned to
object-frame surface samples with normals by point-to-plane ICP (:mod:`vihope.registration`, whose
names this module re-exports: scene-to-model correspondences, trimmed; Gauss-Newton steps on SO(3)).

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
from typing import Any, Mapping

import numpy as np
from scipy.spatial import cKDTree

from vihope.frame import PoseEstimate, VisuoTactileFrame
from vihope.geometry import matrix_to_quat, pose_to_matrix, quat_to_matrix
from vihope.registration import (ICPResult, best_hypothesis, free_space_violation, icp_point_to_plane,
                                 orientation_hypotheses, sample_surface, subsample_cloud, visuotactile_cloud)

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
        best = best_hypothesis(subsample_cloud(cloud, c.hypothesis_points), model[2], pts, model[1], inits,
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
