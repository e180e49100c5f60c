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

A ``near_symmetric`` object (its shape is symmetric, its appearance is not) is not folded in step 1:
its flips are gated as above, and so are an asymmetric object's. Gating takes a run of
``confirm_frames`` flipped frames for a real turn, and needs as many again to come back.

With ``face_window > 0`` (face consensus) the filter tracks through flips instead. The flip
hypotheses are the half-turns about the object's axes and a near-symmetric object's declared
symmetries (:func:`vihope.symmetry.flip_hypotheses`). Each measurement is replaced by its
hypothesis-equivalent nearest the prediction, so the rotation keeps following the motion, and it
votes for the face it showed. The track keeps its face while no other face has more votes among the
last ``face_window`` applied measurements; another face takes over once it has more votes than the
track's, and at least two (one frame never switches it). A flip shorter than about half the window
is then never output, whether it comes as isolated frames or as one run; a genuine half-turn (which
no hand makes in one frame) is followed once it has the majority. Rotations that are no half-turn
are gated and confirmed as above.

The position is updated from every valid measurement, gated rotation or not. An invalid input is a
predict-only step (covariances grow). After more than ``max_coast_frames`` consecutive frames
without an applied rotation measurement the track is declared lost: the output is invalid and the
next valid measurement re-initialises the filter.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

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
    quat_to_matrix,
    quat_to_rotvec,
)
from vihope.symmetry import Symmetry, flip_hypotheses, fold_to_reference

__all__ = ["PoseFilterConfig", "PoseFilter", "fold_to_reference", "score_filter", "score_candidates", "tune_filter",
           "load_filter_config"]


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
        face_window: 0 gates flips (half-turns) like any large residual; N > 0 tracks through them
            and keeps the face most of the last N applied measurements show (face consensus).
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
    face_window: int = 0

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
        _check_int("face_window", self.face_window, 0, 100_000)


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
        # face consensus: the flip hypotheses (identity first) and, for a face switch by S_k, the
        # new label of a vote for S_j (the member nearest S_j S_k^-1)
        self._faces: np.ndarray | None = None
        if config.face_window > 0:
            faces = flip_hypotheses(symmetry)
            prods = quat_multiply(faces[:, None], quat_conjugate(faces)[None, :])      # (K, K, 4)
            self._relabel = np.argmax(np.abs(prods @ faces.T), axis=-1)               # (K, K)
            self._faces = faces
        self.reset()

    # ----------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget the track: the next valid measurement initialises the filter."""
        self._pos_kf: KalmanFilter | None = None
        self._rot_kf: KalmanFilter | None = None
        self._q_nom: np.ndarray | None = None
        self._pending: list[np.ndarray] = []
        self._votes: deque[int] = deque(maxlen=max(self.config.face_window, 1))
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
        self._votes.clear()
        self._votes.append(0)       # the measurement the track starts from shows the track's face

    def _fold_error_into_nominal(self) -> None:
        dtheta = self._rot_kf.x[:3, 0].copy()
        self._q_nom = quat_normalize(quat_multiply(self._q_nom, quat_from_rotvec(dtheta)))
        self._rot_kf.x[:3, 0] = 0.0

    def _prepare_measurement(self, q_meas: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
        return fold_to_reference(q_meas, q_ref, self._fold_symmetry)

    def _nearest_face(self, q_meas: np.ndarray) -> tuple[int, np.ndarray]:
        """Face consensus: the k whose ``q_meas * S_k`` is nearest the prediction, and that quaternion."""
        cands = quat_multiply(q_meas[None], self._faces)
        dots = cands @ self._q_nom
        k = int(np.argmax(np.abs(dots)))
        return k, (cands[k] if dots[k] >= 0.0 else -cands[k])

    def _vote(self, face: int) -> bool:
        """Record an applied measurement's face; switch the track's face when another one leads.

        Returns True when the face switched: the nominal orientation became ``q_nom * S_k^-1`` (the
        measurements' face) and the error state and covariance were rotated with it.
        """
        self._votes.append(face)
        counts = np.bincount(np.fromiter(self._votes, int), minlength=len(self._faces))
        k = 1 + int(np.argmax(counts[1:]))
        if counts[k] <= counts[0] or counts[k] < 2:     # a majority, and never one frame alone
            return False
        s_k = self._faces[k]
        self._q_nom = quat_normalize(quat_multiply(self._q_nom, quat_conjugate(s_k)))
        # q' = q S^-1: body-frame error and angular velocity rotate by R(S) (q exp(d) S^-1 = q' exp(R d))
        r = np.kron(np.eye(2), quat_to_matrix(s_k))
        self._rot_kf.x = r @ self._rot_kf.x
        self._rot_kf.P = r @ self._rot_kf.P @ r.T
        self._votes = deque((int(self._relabel[j, k]) for j in self._votes), maxlen=self._votes.maxlen)
        return True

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
        face, q_used = self._nearest_face(q_meas) if self._faces is not None else (0, q_meas)
        residual = quat_to_rotvec(quat_multiply(quat_conjugate(self._q_nom), q_used))
        residual_deg = math.degrees(float(np.linalg.norm(residual)))
        if residual_deg <= self.config.gate_deg:
            self._status = "updated"
            if self._faces is not None and self._vote(face):
                residual = quat_to_rotvec(quat_multiply(quat_conjugate(self._q_nom), self._nearest_face(q_meas)[1]))
                self._status = f"updated: face switched (most of the last {len(self._votes)} measurements show it)"
            self._rot_kf.update(residual.reshape(3, 1))
            self._fold_error_into_nominal()
            self._pending = []
            self._coast_count, self._coasted = 0, False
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


# The tuning helpers live in their own module, which imports PoseFilter from this one; they are
# re-exported here, where users have imported them from, on first use (PEP 562), so that either
# module can be imported first (a spawned worker of score_candidates imports vihope.filter_tuning).
_TUNING_NAMES = ("load_filter_config", "score_candidates", "score_filter", "tune_filter")
if TYPE_CHECKING:   # what static tools see; at run time __getattr__ below serves these names
    from vihope.filter_tuning import load_filter_config, score_candidates, score_filter, tune_filter


def __getattr__(name: str):
    if name in _TUNING_NAMES:
        from vihope import filter_tuning

        return getattr(filter_tuning, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
