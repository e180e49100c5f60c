"""Scripted in-hand trajectories: the wrist turning the held object in front of the camera, and the
fingers shifting and regrasping it.

A trajectory is sampled once per episode (``InHandTrajectory.sample``) and read per control step
(``targets(step)`` -> finger targets (16,) rad, wrist world pose (7,)). It starts exactly at the
grasp found at reset and the home wrist pose, and every motion is smooth (eased keyframes, smooth
bumps), so step-to-step changes are bounded.

- Wrist: keyframe orientations = home turned about the world vertical through the grasp centre
  (palm toward the camera, side-on, palm away) and tilted about the horizontal axes; eased slerp
  between keyframes; small smooth translations. The rotation pivots on the grasp centre, so the
  object stays in view.
- Fingers: slowly varying squeeze offsets per finger, and regrasp events in which one finger at a
  time opens (``regrasp_amplitude``), shifts sideways (abduction) and re-closes while the others hold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vihope.geometry import (quat_canonical, quat_conjugate, quat_from_axis_angle, quat_from_rotvec,
                             quat_multiply, quat_to_matrix, quat_to_rotvec)
from vihope_env.hand.constants import GRASP_CENTER_IN_PALM
from vihope_env.hand.grasp import FLEXION_MASK

__all__ = ["TrajectoryConfig", "InHandTrajectory", "TRAJECTORY_KINDS"]

TRAJECTORY_KINDS = ("mixed", "rotate", "regrasp", "static")


def _check(name: str, value, lo: float, hi: float, integer: bool = False) -> None:
    ok = isinstance(value, (int, np.integer)) if integer else isinstance(value, (int, float, np.number))
    if isinstance(value, bool) or not ok or not math.isfinite(value) or not lo <= value <= hi:
        kind = "an integer" if integer else "a number"
        raise ValueError(f"TrajectoryConfig.{name} must be {kind} in [{lo}, {hi}], got {value!r}")


@dataclass(frozen=True)
class TrajectoryConfig:
    """What a scripted trajectory does.

    Attributes:
        kind: "mixed" (wrist and fingers), "rotate" (wrist only), "regrasp" (fingers only), "static".
        n_steps: control steps.
        keyframe_steps: control steps between wrist orientation keyframes (the wrist's pace does
            not depend on ``n_steps``; the last segment may be shorter).
        max_yaw_deg: keyframe turn about the world vertical, uniform in +-this (180: palm away).
        max_tilt_deg: keyframe tilt about the two horizontal axes, uniform in +-this.
        translation_amplitude: wrist translation amplitude (m) per axis.
        n_regrasps: regrasp events (one finger at a time) per trajectory, spread over it (fewer when
            the trajectory is too short); regrasp_steps: duration of one event.
        regrasp_amplitude: how far a regrasping finger's flexion targets open (rad).
        abduction_shift: sideways shift (rad) a regrasping finger may keep after re-closing.
        squeeze_amplitude: amplitude (rad) of the slow squeeze variation on the flexion targets.
        ramp_steps: steps over which finger motions fade in from the grasp.
    """

    kind: str = "mixed"
    n_steps: int = 100
    keyframe_steps: int = 25
    max_yaw_deg: float = 180.0
    max_tilt_deg: float = 40.0
    translation_amplitude: float = 0.02
    n_regrasps: int = 2
    regrasp_steps: int = 20
    regrasp_amplitude: float = 0.4
    abduction_shift: float = 0.1
    squeeze_amplitude: float = 0.08
    ramp_steps: int = 10

    def __post_init__(self) -> None:
        if self.kind not in TRAJECTORY_KINDS:
            raise ValueError(f"TrajectoryConfig.kind must be one of {TRAJECTORY_KINDS}, got {self.kind!r}")
        _check("n_steps", self.n_steps, 1, 100_000, integer=True)
        _check("keyframe_steps", self.keyframe_steps, 2, 100_000, integer=True)
        _check("max_yaw_deg", self.max_yaw_deg, 0.0, 180.0)
        _check("max_tilt_deg", self.max_tilt_deg, 0.0, 90.0)
        _check("translation_amplitude", self.translation_amplitude, 0.0, 0.2)
        _check("n_regrasps", self.n_regrasps, 0, 100, integer=True)
        _check("regrasp_steps", self.regrasp_steps, 2, 10_000, integer=True)
        _check("regrasp_amplitude", self.regrasp_amplitude, 0.0, 1.5)
        _check("abduction_shift", self.abduction_shift, 0.0, 0.5)
        _check("squeeze_amplitude", self.squeeze_amplitude, 0.0, 0.5)
        _check("ramp_steps", self.ramp_steps, 0, 10_000, integer=True)

    @property
    def moves_wrist(self) -> bool:
        return self.kind in ("mixed", "rotate")

    @property
    def moves_fingers(self) -> bool:
        return self.kind in ("mixed", "regrasp")


def _ease(u: np.ndarray) -> np.ndarray:
    """Smoothstep on [0, 1]: zero slope at both ends."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Shortest-path slerp of wxyz quaternions for fractions ``u`` (n,) -> (n, 4)."""
    if np.dot(q0, q1) < 0:
        q1 = -q1
    delta = quat_to_rotvec(quat_multiply(q1, quat_conjugate(q0)))
    return quat_multiply(quat_from_rotvec(u[:, None] * delta[None, :]), q0)


def _smooth_noise(rng: np.random.Generator, n: int, dims: int, n_waves: int = 3) -> np.ndarray:
    """(n, dims) sums of sinusoids with random phases, 1-2 periods per trajectory, in [-1, 1]."""
    t = np.arange(n)[:, None] / max(n, 1)
    freqs = rng.uniform(0.5, 2.0, size=(n_waves, dims))
    phases = rng.uniform(0.0, 2.0 * math.pi, size=(n_waves, dims))
    out = sum(np.sin(2.0 * math.pi * freqs[k] * t + phases[k]) for k in range(n_waves)) / n_waves
    return out - out[:1]  # zero at the start


@dataclass(frozen=True, eq=False)
class InHandTrajectory:
    """Precomputed per-step targets.

    Attributes:
        finger_targets: (n_steps, 16) rad. wrist_poses: (n_steps, 7) world poses of the palm frame.
        regrasp_fingers: indices (0..3) of the finger of each regrasp event, in order.
    """

    finger_targets: np.ndarray
    wrist_poses: np.ndarray
    regrasp_fingers: tuple[int, ...]
    config: TrajectoryConfig

    @property
    def n_steps(self) -> int:
        return int(self.finger_targets.shape[0])

    def targets(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """(finger targets (16,) rad, wrist world pose (7,)) of control step ``step`` in [0, n_steps)."""
        if not isinstance(step, (int, np.integer)) or not 0 <= step < self.n_steps:
            raise ValueError(f"step must be an integer in [0, {self.n_steps}), got {step!r}")
        return self.finger_targets[step].copy(), self.wrist_poses[step].copy()

    @staticmethod
    def sample(rng: np.random.Generator, config: TrajectoryConfig, home_wrist_pose: np.ndarray,
               grasp_targets: np.ndarray, finger_ctrl_range: np.ndarray,
               pivot_in_palm: np.ndarray = GRASP_CENTER_IN_PALM) -> "InHandTrajectory":
        """Draw a trajectory (deterministic given ``rng``; the number of draws depends only on ``config``).

        Args:
            home_wrist_pose: (7,) palm world pose at the start.
            grasp_targets: (16,) finger targets of the grasp at the start.
            finger_ctrl_range: (16, 2) finger target limits; targets are clipped into it.
            pivot_in_palm: (3,) palm-frame point the wrist rotates about (the grasp centre).
        """
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        home = np.asarray(home_wrist_pose, dtype=np.float64)
        grasp = np.asarray(grasp_targets, dtype=np.float64)
        limits = np.asarray(finger_ctrl_range, dtype=np.float64)
        if home.shape != (7,) or grasp.shape != (16,) or limits.shape != (16, 2):
            raise ValueError("expected home_wrist_pose (7,), grasp_targets (16,), finger_ctrl_range (16, 2); got "
                             f"{home.shape}, {grasp.shape}, {limits.shape}")
        wrist = _wrist_poses(rng, config, home, np.asarray(pivot_in_palm, dtype=np.float64))
        fingers, order = _finger_targets(rng, config, grasp, limits)
        if not config.moves_wrist:
            wrist = np.tile(home, (config.n_steps, 1))
        if not config.moves_fingers:
            fingers, order = np.tile(grasp, (config.n_steps, 1)), ()
        return InHandTrajectory(fingers, wrist, order, config)


def _wrist_poses(rng: np.random.Generator, c: TrajectoryConfig, home: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """(n_steps, 7): eased slerp through random keyframes, pivoting on the grasp centre."""
    n = c.n_steps
    n_keys = max(1, math.ceil((n - 1) / c.keyframe_steps))
    yaw = np.radians(rng.uniform(-c.max_yaw_deg, c.max_yaw_deg, size=n_keys))
    tilt = np.radians(rng.uniform(-c.max_tilt_deg, c.max_tilt_deg, size=(n_keys, 2)))
    shift = _smooth_noise(rng, n, 3) * c.translation_amplitude
    q_home = quat_canonical(home[3:])
    keys = [q_home]
    for k in range(n_keys):
        rel = quat_multiply(quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw[k]),
                            quat_from_rotvec(np.array([tilt[k, 0], tilt[k, 1], 0.0])))
        keys.append(quat_multiply(rel, q_home))
    steps = np.arange(n)
    quats = np.empty((n, 4))
    for k in range(n_keys):  # keyframe k is reached at step k * keyframe_steps
        start = k * c.keyframe_steps
        sel = (steps >= start) & (steps < start + c.keyframe_steps)
        u = _ease((steps[sel] - start) / c.keyframe_steps)
        quats[sel] = _slerp(keys[k], keys[k + 1], u)
    quats = quat_canonical(quats)
    pivot_world = home[:3] + quat_to_matrix(q_home) @ pivot
    centre = pivot_world + shift
    pos = centre - np.einsum("nij,j->ni", quat_to_matrix(quats), pivot)
    return np.concatenate([pos, quats], axis=1)


def _finger_targets(rng: np.random.Generator, c: TrajectoryConfig, grasp: np.ndarray,
                    limits: np.ndarray) -> tuple[np.ndarray, tuple[int, ...]]:
    """(n_steps, 16) finger targets with squeeze variation and one-finger-at-a-time regrasps."""
    n = c.n_steps
    steps = np.arange(n)
    ramp = _ease(steps / max(c.ramp_steps, 1)) if c.ramp_steps else np.ones(n)
    squeeze = _smooth_noise(rng, n, 4) * c.squeeze_amplitude * ramp[:, None]  # per finger
    out = np.tile(grasp, (n, 1))
    for f in range(4):
        out[:, 4 * f:4 * f + 4] += squeeze[:, f:f + 1] * FLEXION_MASK[4 * f:4 * f + 4]
    fingers = rng.integers(0, 4, size=c.n_regrasps)  # thumb included: the others hold meanwhile
    shifts = rng.uniform(-1.0, 1.0, size=c.n_regrasps) * c.abduction_shift
    jitter = rng.uniform(0.0, 1.0, size=c.n_regrasps)
    order: list[int] = []
    n_events = min(c.n_regrasps, max(0, n - c.ramp_steps) // c.regrasp_steps)  # each keeps its pace
    if n_events:
        window = (n - c.ramp_steps) / n_events
        dur = c.regrasp_steps
        for e in range(n_events):
            start = int(c.ramp_steps + e * window + jitter[e] * (window - dur))
            u = np.clip((steps - start) / dur, 0.0, 1.0)
            bump = np.sin(math.pi * u) ** 2  # 0 -> 1 -> 0 over the event
            f = int(fingers[e])
            cols = slice(4 * f, 4 * f + 4)
            out[:, cols] -= bump[:, None] * c.regrasp_amplitude * FLEXION_MASK[cols]
            if f < 3:  # the finger lands a little to the side (its abduction joint)
                out[:, 4 * f] += _ease(u * 2.0) * shifts[e]  # moves while open, stays after
            order.append(f)
    return np.clip(out, limits[:, 0], limits[:, 1]), tuple(order)
