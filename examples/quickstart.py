"""Make the env, follow the scripted in-hand trajectory, and look at what the sensors give.

    python examples/quickstart.py
"""

import gymnasium as gym
import numpy as np

import vihope_env

env = gym.make("ViHOPE-InHand-v0", object_name="mustard_bottle", render_mode="rgb_array")
obs, info = env.reset(seed=0)
zero = np.zeros(env.action_space.shape, np.float32)   # zero action = follow the script exactly
for step in range(50):
    obs, reward, terminated, truncated, info = env.step(zero)
    if step % 10 == 0:
        print(f"step {step:3d}: object at {np.round(info['object_pose'][:3], 3)} m (camera frame), "
              f"occlusion {info['occlusion']:.2f}, {info['n_tactile_contacts']} taxels in contact")
    if terminated or truncated:
        break
frame = vihope_env.frame_from_obs(obs, info)   # the estimator's input
print("frame:", frame.rgb.shape, "depth points:", int((frame.mask > 0).sum()),
      "tactile points:", len(frame.tactile_points))
env.close()
