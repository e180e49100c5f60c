"""Train a PPO policy (stable-baselines3) that sees the *estimated* pose, not the true one.

A toy task for the wiring: the residual action should keep the object in the hand while the
scripted trajectory runs. Short by default; raise --steps for a real run.

    python examples/ppo_on_estimates.py --steps 2000
"""

import argparse

import gymnasium as gym
from gymnasium.wrappers import FilterObservation
from stable_baselines3 import PPO

import vihope_env  # noqa: F401
from vihope_env.estimators import OracleConfig, OracleEstimator
from vihope_env.wrappers import ViHOPEObservation

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=256)
parser.add_argument("--estimator", choices=["vihope", "oracle"], default="oracle",
                    help="vihope = the shipped checkpoint; oracle = truth + 1 cm / 3 deg noise")
args = parser.parse_args()

estimator = None if args.estimator == "vihope" else OracleEstimator(OracleConfig(0.01, 3.0), seed=0)
env = ViHOPEObservation(gym.make("ViHOPE-InHand-v0", object_name="gelatin_box", image_size=(64, 64)),
                        estimator=estimator, outputs=("pose",))
env = FilterObservation(env, ["pose_estimate", "pose_valid", "tactile_pressure", "hand_qpos"])
model = PPO("MultiInputPolicy", env, n_steps=128, batch_size=64, seed=0, device="cpu", verbose=1)
model.learn(total_timesteps=args.steps)
model.save("runs/ppo_on_estimates")
print("saved runs/ppo_on_estimates.zip")
