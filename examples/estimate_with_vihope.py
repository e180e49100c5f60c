"""Estimate the object's pose with the shipped ViHOPE checkpoint, raw and through the filter.

    python examples/estimate_with_vihope.py
"""

import gymnasium as gym
import numpy as np

import vihope_env  # noqa: F401
from vihope.geometry import angular_error
from vihope_env.wrappers import ViHOPEObservation

env = ViHOPEObservation(gym.make("ViHOPE-InHand-v0", object_name="scissors"), filter=True,
                        outputs=("pose", "completed_voxels"))
obs, info = env.reset(seed=2_000_000)       # a held-out (test-split) trajectory seed
zero = np.zeros(env.action_space.shape, np.float32)
for step in range(30):
    obs, _, terminated, truncated, info = env.step(zero)
    true = info["object_pose"]
    raw = info["pose_estimate_raw"]
    est = obs["pose_estimate"].astype(float)
    print(f"{step:3d} position error {100 * np.linalg.norm(est[:3] - true[:3]):5.2f} cm, "
          f"angle raw {np.degrees(angular_error(true[3:], raw[3:])):6.1f} deg, "
          f"filtered {np.degrees(angular_error(true[3:], est[3:])):6.1f} deg, "
          f"{int(obs['completed_voxels'].sum())} completed voxels, {info['estimate_latency_ms']:.1f} ms")
    if terminated or truncated:
        break
