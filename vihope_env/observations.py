"""Observation space of the in-hand env and the human-facing overlay of tactile contacts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from vihope.geometry import project_points
from vihope_env.camera import CameraConfig
from vihope_env.config import EnvConfig

__all__ = ["build_observation_space", "overlay_tactile"]

N_FINGER_JOINTS = 16


def build_observation_space(env_config: EnvConfig, camera: CameraConfig, resolution: int,
                            n_pads: int) -> gym.spaces.Dict:
    """The ``Dict`` space for the selected modalities (fixed shapes, SB3-compatible dtypes)."""
    h, w = camera.height, camera.width
    n_taxels = n_pads * resolution * resolution
    spaces: dict[str, gym.Space] = {}
    mods = env_config.modalities
    if "rgb" in mods:
        spaces["rgb"] = gym.spaces.Box(0, 255, (h, w, 3), np.uint8)
    if "depth" in mods:
        spaces["depth"] = gym.spaces.Box(0.0, np.float32(camera.depth_far), (h, w), np.float32)
    if "mask" in mods:
        spaces["mask"] = gym.spaces.Box(0, 1, (h, w), np.uint8)
    if "tactile" in mods:
        spaces["tactile_pressure"] = gym.spaces.Box(0.0, 1.0, (n_pads, resolution, resolution), np.float32)
        spaces["tactile_points"] = gym.spaces.Box(-10.0, 10.0, (n_taxels, 3), np.float32)
        spaces["tactile_mask"] = gym.spaces.Box(0, 1, (n_taxels,), np.uint8)
    if "proprio" in mods:
        spaces["hand_qpos"] = gym.spaces.Box(-np.pi, np.pi, (N_FINGER_JOINTS,), np.float32)
        spaces["wrist_pose"] = gym.spaces.Box(-10.0, 10.0, (7,), np.float32)
    return gym.spaces.Dict(spaces)


def overlay_tactile(rgb: np.ndarray, points_cam: np.ndarray | None, contact_mask: np.ndarray | None,
                    K: np.ndarray, scale: int = 3) -> np.ndarray:
    """Camera image upscaled by ``scale`` with the tactile contacts drawn as green dots.

    Args:
        rgb: (H, W, 3) uint8. points_cam: (N, 3) camera-frame contact points; contact_mask: (N,).
    Returns:
        (H·scale, W·scale, 3) uint8.
    """
    img = np.repeat(np.repeat(rgb, scale, axis=0), scale, axis=1).copy()
    if points_cam is None or contact_mask is None:
        return img
    pts = np.asarray(points_cam)[np.asarray(contact_mask).astype(bool)]
    pts = pts[pts[:, 2] > 1e-3]
    if len(pts) == 0:
        return img
    uv = np.round((project_points(pts, K) + 0.5) * scale - 0.5).astype(int)
    h, w = img.shape[:2]
    for du in (-1, 0, 1):
        for dv in (-1, 0, 1):
            u, v = uv[:, 0] + du, uv[:, 1] + dv
            ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            img[v[ok], u[ok]] = (40, 230, 60)
    return img
