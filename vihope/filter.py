"""Temporal pose filter: constant-velocity Kalman filters (filterpy) with symmetry-aware flip suppression.

Translation: a 6-state ``[p, v]`` constant-velocity ``filterpy.kalman.KalmanFilter``.

Rotation: an error-state filter on SO(3). The orientation is a nominal unit quaternion ``q``; a
6-state filterpy filter holds ``[dtheta, omega]`` where ``dtheta`` is a body-frame rotation-vector
error (``q_true = q * exp(dtheta)``) and ``omega`` the body-frame angular velocity (rad/s). After every
predict/update the error is folded into the nominal quaternion and reset to zero.

Each measured quaternion is, before the update:

1. for an object with declared symmetries that is not ``near_symmetric``: replaced by the
   symmetry-equivalent ``q_meas * R_axis(theta) * S`` nearest the prediction (exact optimum over the
   continuous angle, all discrete ``S``);
2. sign-aligned to the prediction (``q`` and ``-q`` give identical outputs);
3. gated: a rotation residual above ``gate_deg`` is not applied (the rotation coasts). Such a change
   is accepted only once ``confirm_frames`` consecutive gated measurements agree with each other
   (within ``confirm_agree_deg``); the rotation is then re-initialised on the newest one.

The position is updated from every valid measurement, gated rotation or not. An invalid input is a
predict-only step (covariances grow). After more than ``max_coast_frames`` consecutive frames
without an applied rotation measurement the track is declared lost: the output is invalid and the
next valid measurement re-initialises the filter.
"""

from __future__ import annotations

import itertools
import json
import math
import os
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from vihope.frame import PoseEstimate
from vihope.geometry import (
    angular_error,
    quat_canonical,
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_to_rotvec,
)
from vihope.symmetry import Symmetry, fold_to_reference

__all__ = ["PoseFilterConfig", "PoseFilter", "fold_to_reference", "score_filter", "tune_filter", "load_filter_config"]


def _check_range(name: str, value: float, lo: float, hi: float, lo_open: bool = True) -> None:
    ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        bracket = "(" if lo_open else "["
        raise ValueError(f"PoseFilterConfig.{name} must be in {bracket}{lo}, {hi}], got {value!r}")


def _check_int(name: str, value: int, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        raise ValueError(f"PoseFilterConfig.{name} must be an integer in [{lo}, {hi}], got {value!r}")


@dataclass(frozen=True)
class PoseFilterConfig:
    """Settings of :class:`PoseFilter` (SI units).

    Attributes:
        dt: time between frames (s).
        position_process_noise: std of the white acceleration driving the position (m/s^2).
        rotation_process_noise: std of the white angular acceleration (rad/s^2).
        position_measurement_noise: std of a measured position, per axis (m).
        rotation_measurement_noise: std of a measured rotation, per axis (rad).
        initial_velocity_std: prior std of the linear velocity at (re-)initialisation (m/s).
        initial_angular_velocity_std: prior std of the angular velocity at (re-)initialisation (rad/s).
        gate_deg: rotation residuals (prediction vs measurement) above this are gated (deg).
        confirm_frames: consecutive agreeing gated measurements that confirm a persistent change.
        confirm_agree_deg: two consecutive gated measurements agree when within this angle (deg).
        max_coast_frames: consecutive frames without an applied rotation measurement before the
            track is declared lost.
    """

    dt: float = 0.04
    position_process_noise: float = 1.0
    rotation_process_noise: float = 10.0
    position_measurement_noise: float = 0.005
    rotation_measurement_noise: float = 0.08
    initial_velocity_std: float = 0.2
    initial_angular_velocity_std: float = 2.0
    gate_deg: float = 50.0
    confirm_frames: int = 4
    confirm_agree_deg: float = 25.0
    max_coast_frames: int = 25

    def __post_init__(self) -> None:
        _check_range("dt", self.dt, 0.0, 10.0)
        _check_range("position_process_noise", self.position_process_noise, 0.0, 1e3)
        _check_range("rotation_process_noise", self.rotation_process_noise, 0.0, 1e4)
        _check_range("position_measurement_noise", self.position_measurement_noise, 0.0, 10.0)
        _check_range("rotation_measurement_noise", self.rotation_measurement_noise, 0.0, math.pi)
        _check_range("initial_velocity_std", self.initial_velocity_std, 0.0, 1e3)
        _check_range("initial_angular_velocity_std", self.initial_angular_velocity_std, 0.0, 1e3)
        _check_range("gate_deg", self.gate_deg, 0.0, 180.0)
        _check_int("confirm_frames", self.confirm_frames, 1, 10_000)
        _check_range("confirm_agree_deg", self.confirm_agree_deg, 0.0, 180.0)
        _check_int("max_coast_frames", self.max_coast_frames, 0, 1_000_000)


def load_filter_config(path: str | os.PathLike, dt: float | None = None) -> PoseFilterConfig:
    """A PoseFilterConfig from a JSON of its fields, as ``vihope-bench tune-filter`` writes them.

    Keys starting with ``_`` are notes and ignored; ``dt`` (s), when given, replaces the file's.
    Raises FileNotFoundError, or ValueError for a file that is not such a JSON.
    """
    try:
        raw = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not a JSON file ({e})") from e
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: expected a JSON object of PoseFilterConfig fields, got {type(raw).__name__}")
    d = {k: v for k, v in raw.items() if not k.startswith("_")}
    if dt is not None:
        d["dt"] = dt
    unknown = sorted(set(d) - {f.name for f in fields(PoseFilterConfig)})
    if unknown:
        raise ValueError(f"{path}: not a PoseFilterConfig JSON: unknown fields {unknown}")
    return PoseFilterConfig(**d)


def _constant_velocity_kf(dt: float, accel_std: float, meas_std: float) -> KalmanFilter:
    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.F = np.block([[np.eye(3), dt * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
    kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
    kf.R = np.eye(3) * meas_std ** 2
    kf.Q = Q_discrete_white_noise(dim=2, dt=dt, var=accel_std ** 2, block_size=3, order_by_dim=False)
    return kf


class PoseFilter:
    """Symmetry-aware temporal filter of :class:`PoseEstimate` streams (one object, fixed ``dt``).

    Example:
        >>> flt = PoseFilter(symmetry=Symmetry(axis=(0.0, 0.0, 1.0)))
        >>> smoothed = [flt.update(est) for est in estimates]  # doctest: +SKIP
    """

    def __init__(self, symmetry: Symmetry | None = None,
                 config: PoseFilterConfig = PoseFilterConfig()) -> None:
        if not isinstance(config, PoseFilterConfig):
            raise ValueError(f"config must be a PoseFilterConfig, got {type(config).__name__}")
        if symmetry is not None and not isinstance(symmetry, Symmetry):
            raise ValueError(f"symmetry must be a vihope.symmetry.Symmetry or None, got {type(symmetry).__name__}")
        self.config = config
        self.symmetry = symmetry
        self._fold_symmetry = symmetry if (symmetry is not None and symmetry.is_symmetric
                                           and not symmetry.near_symmetric) else None
        self.reset()

    # ----------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget the track: the next valid measurement initialises the filter."""
        self._pos_kf: KalmanFilter | None = None
        self._rot_kf: KalmanFilter | None = None
        self._q_nom: np.ndarray | None = None
        self._pending: list[np.ndarray] = []
        self._coast_count = 0
        self._coasted = False
        self._status = "uninitialised"

    @property
    def initialized(self) -> bool:
        """True once a valid measurement has started the track."""
        return self._q_nom is not None

    @property
    def coasted(self) -> bool:
        """True when the last update applied no rotation measurement (invalid input or gated)."""
        return self._coasted

    @property
    def coast_count(self) -> int:
        """Consecutive frames without an applied rotation measurement."""
        return self._coast_count

    @property
    def status(self) -> str:
        """What the last update did, in words (e.g. 'updated', 'coasting: ...')."""
        return self._status

    @property
    def covariance(self) -> np.ndarray | None:
        """``(12, 12)`` block-diagonal covariance of ``[p (m), v (m/s), dtheta (rad), omega (rad/s)]``."""
        if self._pos_kf is None or self._rot_kf is None:
            return None
        cov = np.zeros((12, 12))
        cov[:6, :6] = self._pos_kf.P
        cov[6:, 6:] = self._rot_kf.P
        return cov

    # ------------------------------------------------------------- internals
    def _init_position(self, position: np.ndarray) -> None:
        c = self.config
        kf = _constant_velocity_kf(c.dt, c.position_process_noise, c.position_measurement_noise)
        kf.x = np.concatenate([position, np.zeros(3)]).reshape(6, 1)
        kf.P = np.diag([c.position_measurement_noise ** 2] * 3 + [c.initial_velocity_std ** 2] * 3)
        self._pos_kf = kf

    def _init_rotation(self, quaternion: np.ndarray) -> None:
        c = self.config
        kf = _constant_velocity_kf(c.dt, c.rotation_process_noise, c.rotation_measurement_noise)
        kf.x = np.zeros((6, 1))
        kf.P = np.diag([c.rotation_measurement_noise ** 2] * 3 + [c.initial_angular_velocity_std ** 2] * 3)
        self._rot_kf = kf
        self._q_nom = quat_canonical(quaternion)
        self._pending = []

    def _fold_error_into_nominal(self) -> None:
        dtheta = self._rot_kf.x[:3, 0].copy()
        self._q_nom = quat_normalize(quat_multiply(self._q_nom, quat_from_rotvec(dtheta)))
        self._rot_kf.x[:3, 0] = 0.0

    def _prepare_measurement(self, q_meas: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
        return fold_to_reference(q_meas, q_ref, self._fold_symmetry)

    def _note_gated(self, q_meas: np.ndarray) -> bool:
        """Add a gated measurement to the confirmation window; True when the change is confirmed."""
        if self._pending:
            prev = self._pending[-1]
            aligned = self._prepare_measurement(q_meas, prev)
            if math.degrees(float(angular_error(prev, aligned))) > self.config.confirm_agree_deg:
                self._pending = []
            else:
                q_meas = aligned
        self._pending.append(q_meas)
        return len(self._pending) >= self.config.confirm_frames

    def _output(self, est: PoseEstimate) -> PoseEstimate:
        return PoseEstimate(
            position=self._pos_kf.x[:3, 0].copy(),
            quaternion=quat_canonical(self._q_nom),
            valid=True,
            reason="",
            latency_ms=est.latency_ms,
            voxels=est.voxels,
            latent=est.latent,
            centroid=est.centroid,
            scale=est.scale,
        )

    @staticmethod
    def _invalid_output(reason: str, est: PoseEstimate) -> PoseEstimate:
        return PoseEstimate(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), valid=False, reason=reason,
                            latency_ms=est.latency_ms, voxels=est.voxels, latent=est.latent,
                            centroid=est.centroid, scale=est.scale)

    # ---------------------------------------------------------------- public
    def update(self, est: PoseEstimate) -> PoseEstimate:
        """Advance one frame with the estimator's output; returns the filtered estimate.

        Args:
            est: the raw estimate of this frame; ``valid=False`` makes this a predict-only step.
        Returns:
            The filtered pose (canonical quaternion) carrying ``est``'s voxels, latent, centroid,
            scale and latency. Invalid before the first valid measurement and once the track is lost.
        """
        if not isinstance(est, PoseEstimate):
            raise ValueError(f"update expects a vihope.frame.PoseEstimate, got {type(est).__name__}")
        position = quaternion = None
        if est.valid:
            position = np.asarray(est.position, dtype=np.float64).reshape(-1)
            quaternion = np.asarray(est.quaternion, dtype=np.float64).reshape(-1)
            if position.shape != (3,) or quaternion.shape != (4,):
                raise ValueError(f"estimate must have position (3,) and quaternion (4,), "
                                 f"got {position.shape} and {quaternion.shape}")
            if not (np.all(np.isfinite(position)) and np.all(np.isfinite(quaternion))):
                raise ValueError("valid estimate has NaN/inf position or quaternion; "
                                 "return PoseEstimate.invalid(reason) for frames without evidence")
            quaternion = quat_normalize(quaternion)

        if not self.initialized:
            if position is None:
                self._status = "uninitialised"
                return self._invalid_output(
                    f"filter not initialised: no valid measurement yet (input: {est.reason or 'invalid'})", est)
            self._init_position(position)
            self._init_rotation(quaternion)
            self._coast_count, self._coasted, self._status = 0, False, "initialised"
            return self._output(est)

        self._pos_kf.predict()
        self._rot_kf.predict()
        self._fold_error_into_nominal()

        if position is None:
            self._coast_count += 1
            self._coasted = True
            self._status = f"coasting: invalid measurement ({est.reason or 'no reason given'})"
        else:
            self._pos_kf.update(position.reshape(3, 1))
            self._apply_rotation(quaternion)

        if self._coast_count > self.config.max_coast_frames:
            reason = (f"track lost: {self._coast_count} frames without an accepted rotation "
                      f"(max_coast_frames={self.config.max_coast_frames}); last: {self._status}")
            self.reset()
            self._status = reason
            return self._invalid_output(reason, est)
        return self._output(est)

    def _apply_rotation(self, quaternion: np.ndarray) -> None:
        q_meas = self._prepare_measurement(quaternion, self._q_nom)
        residual = quat_to_rotvec(quat_multiply(quat_conjugate(self._q_nom), q_meas))
        residual_deg = math.degrees(float(np.linalg.norm(residual)))
        if residual_deg <= self.config.gate_deg:
            self._rot_kf.update(residual.reshape(3, 1))
            self._fold_error_into_nominal()
            self._pending = []
            self._coast_count, self._coasted, self._status = 0, False, "updated"
            return
        if self._note_gated(q_meas):
            self._init_rotation(self._pending[-1])
            self._coast_count, self._coasted = 0, False
            self._status = (f"re-initialised rotation: change of {residual_deg:.0f} deg persisted "
                            f"{self.config.confirm_frames} frames")
            return
        self._coast_count += 1
        self._coasted = True
        self._status = (f"coasting: rotation residual {residual_deg:.0f} deg > gate "
                        f"{self.config.gate_deg:.0f} deg ({len(self._pending)}/{self.config.confirm_frames} to confirm)")


# ------------------------------------------------------------------- tuning
# A validation trajectory: (true_poses (T, 7), estimates Sequence[PoseEstimate][, Symmetry | None]).
Trajectory = Sequence


def _unpack(traj: Sequence, index: int) -> tuple[np.ndarray, Sequence[PoseEstimate], Symmetry | None]:
    if len(traj) not in (2, 3):
        raise ValueError(f"trajectory {index} must be (true_poses, estimates) or "
                         f"(true_poses, estimates, symmetry), got {len(traj)} items")
    poses = np.asarray(traj[0], dtype=np.float64)
    estimates = traj[1]
    symmetry = traj[2] if len(traj) == 3 else None
    if poses.ndim != 2 or poses.shape[1] != 7 or len(estimates) != poses.shape[0]:
        raise ValueError(f"trajectory {index}: true poses must be (T, 7) with one estimate per frame, "
                         f"got poses {poses.shape} and {len(estimates)} estimates")
    return poses, estimates, symmetry


def score_filter(config: PoseFilterConfig | None, trajectories: Sequence[Trajectory],
                 cm_per_deg: float = 1.0, invalid_penalty_deg: float = 180.0) -> float:
    """Tuning objective (lower is better) of ``config`` on validation trajectories.

    Per frame: rotation error in degrees (symmetry-folded unless the object is ``near_symmetric``)
    plus ``1 / cm_per_deg`` times the position error in cm; an invalid output costs
    ``invalid_penalty_deg``. Returns the mean over all frames of all trajectories. ``config=None``
    scores the unfiltered estimates (what a filter has to beat).
    """
    total, count = 0.0, 0
    for i, traj in enumerate(trajectories):
        poses, estimates, symmetry = _unpack(traj, i)
        flt = None if config is None else PoseFilter(symmetry=symmetry, config=config)
        fold_sym = symmetry if (symmetry is not None and not symmetry.near_symmetric) else None
        for pose, est in zip(poses, estimates):
            out = est if flt is None else flt.update(est)
            count += 1
            if not out.valid:
                total += invalid_penalty_deg
                continue
            q = fold_to_reference(out.quaternion, pose[3:], fold_sym)
            ang = math.degrees(float(angular_error(pose[3:], q)))
            pos_cm = 100.0 * float(np.linalg.norm(out.position - pose[:3]))
            total += ang + pos_cm / cm_per_deg
    if count == 0:
        raise ValueError("no frames to score: pass at least one non-empty trajectory")
    return total / count


def _expand_candidates(candidates: Sequence[PoseFilterConfig] | Mapping[str, Sequence],
                       base: PoseFilterConfig) -> list[PoseFilterConfig]:
    if isinstance(candidates, Mapping):
        names = {f.name for f in fields(PoseFilterConfig)}
        unknown = sorted(set(candidates) - names)
        if unknown:
            raise ValueError(f"unknown PoseFilterConfig fields in candidates: {unknown}; "
                             f"valid fields: {sorted(names)}")
        keys = list(candidates)
        return [replace(base, **dict(zip(keys, values)))
                for values in itertools.product(*(candidates[k] for k in keys))]
    out = list(candidates)
    for c in out:
        if not isinstance(c, PoseFilterConfig):
            raise ValueError(f"candidates must be PoseFilterConfig instances or a field -> values grid, "
                             f"got an item of type {type(c).__name__}")
    return out


def tune_filter(trajectories: Sequence[Trajectory],
                candidates: Sequence[PoseFilterConfig] | Mapping[str, Sequence],
                base: PoseFilterConfig = PoseFilterConfig()) -> PoseFilterConfig:
    """Grid search: the candidate config with the lowest :func:`score_filter` on ``trajectories``.

    Args:
        trajectories: validation trajectories ``(true_poses (T, 7), estimates[, symmetry])``; use the
            validation split only.
        candidates: a list of configs, or a grid ``{field: [values, ...]}`` expanded over ``base``.
        base: the config the grid varies (ignored for a list of configs).
    Returns:
        The best config (the first one among ties).
    """
    configs = _expand_candidates(candidates, base)
    if not configs:
        raise ValueError("candidates is empty: give at least one PoseFilterConfig or one value per field")
    if not trajectories:
        raise ValueError("trajectories is empty: give validation (true_poses, estimates) pairs")
    scores = [score_filter(c, trajectories) for c in configs]
    return configs[int(np.argmin(scores))]
