"""Synthetic tumbling trajectories and noisy, flipping estimates of them, for the pose-filter tests."""

import numpy as np

from vihope.frame import PoseEstimate
from vihope.geometry import quat_canonical, quat_from_axis_angle, quat_from_rotvec, quat_multiply, quat_normalize, \
    random_quaternion

__all__ = ["smooth_trajectory", "flip_frames", "noisy_estimates"]


def smooth_trajectory(rng: np.random.Generator, n: int = 300, dt: float = 0.04):
    """True positions (n, 3) and canonical quaternions (n, 4) of a smoothly tumbling object."""
    q = random_quaternion(rng)
    pos, quat = [], []
    for k in range(n):
        t = k * dt
        omega = np.array([0.8 * np.sin(0.7 * t), 0.5, 0.6 * np.cos(0.4 * t)])  # body rad/s
        q = quat_normalize(quat_multiply(q, quat_from_rotvec(omega * dt)))
        quat.append(quat_canonical(q))
        pos.append([0.05 * np.sin(t), 0.02 * np.cos(t), 0.4 + 0.01 * t])
    return np.array(pos), np.array(quat)


def flip_frames(rng: np.random.Generator, n: int, max_run: int = 2, gap: int = 6) -> np.ndarray:
    """Bool (n,) with runs of 1..max_run flipped frames separated by >= gap clean frames."""
    flags = np.zeros(n, bool)
    k = 5
    while k < n:
        run = int(rng.integers(1, max_run + 1))
        flags[k:k + run] = True
        k += run + gap + int(rng.integers(0, 6))
    return flags


def noisy_estimates(rng, pos, quat, flips=None, flip_axis=(1.0, 0.0, 0.0), noise_deg=3.0, noise_m=0.003):
    """Raw estimates with rotation/position noise, 180 deg flips where ``flips`` and random signs."""
    flip_q = quat_from_axis_angle(np.asarray(flip_axis, float), np.pi)
    out = []
    for k, (p, q) in enumerate(zip(pos, quat)):
        qm = quat_multiply(q, quat_from_rotvec(rng.normal(size=3) * np.radians(noise_deg)))
        if flips is not None and flips[k]:
            qm = quat_multiply(qm, flip_q)
        if rng.random() < 0.5:
            qm = -qm
        out.append(PoseEstimate(p + rng.normal(size=3) * noise_m, qm))
    return out
