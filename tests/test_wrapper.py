"""ViHOPEObservation: spaces, filter reset, plug-in estimators, vector envs, SB3."""

import gymnasium as gym
import numpy as np
import pytest

import vihope_env  # noqa: F401
from vihope.geometry import angular_error
from vihope_env.estimators import OracleConfig, OracleEstimator
from vihope_env.wrappers import ViHOPEObservation

FAST = dict(object_name="scissors", image_size=(64, 64))


def _oracle(**kw):
    return OracleEstimator(OracleConfig(**kw), seed=0)


def test_adds_pose_keys_and_updates_space():
    env = ViHOPEObservation(gym.make("ViHOPE-InHand-v0", **FAST), estimator=_oracle(),
                            outputs=("pose", "completed_voxels"))
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs["pose_estimate"].shape == (7,) and obs["pose_valid"][0] == 1
    assert obs["completed_voxels"].shape == (32, 32, 32)
    np.testing.assert_allclose(obs["pose_estimate"], info["object_pose"], atol=1e-5)
    assert info["estimate_latency_ms"] >= 0 and info["filter_status"] != "off"
    env.close()


def test_filter_suppresses_oracle_flips_in_closed_loop():
    env = ViHOPEObservation(gym.make("ViHOPE-InHand-v0", **FAST),
                            estimator=_oracle(flip_rate=0.3, rotation_noise_deg=1.0))
    obs, info = env.reset(seed=0)
    raw_flips = filt_flips = 0
    zero = np.zeros(env.action_space.shape, np.float32)
    for t in range(50):
        obs, _, term, trunc, info = env.step(zero)
        if t < 5:  # a flipped first frame is undone after confirm_frames (4) frames
            continue
        true_q = info["object_pose"][3:]
        raw_flips += angular_error(true_q, info["pose_estimate_raw"][3:]) > np.pi / 2
        filt_flips += angular_error(true_q, obs["pose_estimate"][3:].astype(float)) > np.pi / 2
        if term or trunc:
            break
    assert raw_flips >= 5
    assert filt_flips <= 0.1 * raw_flips
    env.close()


def test_reset_clears_the_filter():
    env = ViHOPEObservation(gym.make("ViHOPE-InHand-v0", **FAST), estimator=_oracle())
    env.reset(seed=0)
    first = env._filter
    env.reset(seed=1)
    assert env._filter is not first and env._filter.initialized


def test_rejects_env_without_camera_and_bad_estimator():
    with pytest.raises(ValueError, match="rgb"):
        ViHOPEObservation(gym.make("ViHOPE-InHand-v0", modalities=("tactile",)), estimator=_oracle())
    with pytest.raises(TypeError, match="estimate"):
        ViHOPEObservation(gym.make("ViHOPE-InHand-v0", **FAST), estimator=object())
    with pytest.raises(ValueError, match="outputs"):
        ViHOPEObservation(gym.make("ViHOPE-InHand-v0", **FAST), estimator=_oracle(), outputs=("pose", "mesh"))


def test_shipped_vihope_gets_its_tuned_filter_and_other_estimators_the_defaults():
    from vihope.filter import PoseFilterConfig, load_filter_config
    from vihope.resources import resource_path
    from vihope_env.wrappers import SHIPPED_VIHOPE_FILTER

    shipped = ViHOPEObservation(gym.make("ViHOPE-InHand-v0", **FAST))
    dt = shipped._filter_config.dt
    tuned = load_filter_config(resource_path("assets", SHIPPED_VIHOPE_FILTER), dt=dt)
    assert shipped._filter_config == tuned != PoseFilterConfig(dt=dt)
    other = ViHOPEObservation(gym.make("ViHOPE-InHand-v0", **FAST), estimator=_oracle())
    assert other._filter_config == PoseFilterConfig(dt=dt)
    shipped.reset(seed=0)
    _, _, _, _, info = shipped.step(np.zeros(shipped.action_space.shape, np.float32))
    assert info["filter_status"] != "off"


def test_default_estimator_decodes_voxels_only_when_asked():
    """The shipped ViHOPE skips its shape decoder unless completed_voxels is an output; the pose is
    the same either way; a non-decoding estimator cannot serve completed_voxels (no silent zeros)."""
    from vihope.estimator import ViHOPE

    lean = ViHOPEObservation(gym.make("ViHOPE-InHand-v0", **FAST), filter=False)
    full = ViHOPEObservation(gym.make("ViHOPE-InHand-v0", **FAST), filter=False,
                             outputs=("pose", "completed_voxels"))
    assert lean.estimator.decode_voxels is False and full.estimator.decode_voxels is True
    obs_lean, _ = lean.reset(seed=0)
    obs_full, _ = full.reset(seed=0)
    np.testing.assert_array_equal(obs_lean["pose_estimate"], obs_full["pose_estimate"])
    assert obs_full["completed_voxels"].any()
    with pytest.raises(ValueError, match="decode_voxels"):
        ViHOPEObservation(gym.make("ViHOPE-InHand-v0", **FAST), outputs=("pose", "completed_voxels"),
                          estimator=ViHOPE.from_checkpoint(decode_voxels=False))
    lean.close()
    full.close()


def test_icp_tracker_plugs_in():
    from vihope_env.estimators import make_icp_tracker

    env = ViHOPEObservation(gym.make("ViHOPE-InHand-v0", object_name="gelatin_box", image_size=(96, 96)),
                            estimator=make_icp_tracker(["gelatin_box"]), filter=False)
    obs, info = env.reset(seed=0)
    assert obs["pose_estimate"].shape == (7,)
    if obs["pose_valid"][0]:
        assert np.linalg.norm(obs["pose_estimate"][:3] - info["object_pose"][:3]) < 0.05
    env.close()


def test_vector_env_and_sb3_ppo_smoke(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure

    def make():
        return ViHOPEObservation(gym.make("ViHOPE-InHand-v0", object_name="gelatin_box", image_size=(32, 32),
                                          modalities=("rgb", "depth", "mask", "tactile")),
                                 estimator=_oracle(rotation_noise_deg=2.0), outputs=("pose",))

    vec = gym.vector.SyncVectorEnv([make, make])
    obs, _ = vec.reset(seed=0)
    assert obs["pose_estimate"].shape == (2, 7)
    vec.close()
    from gymnasium.wrappers import FilterObservation
    env = FilterObservation(make(), ["pose_estimate", "pose_valid", "tactile_pressure"])
    model = PPO("MultiInputPolicy", env, n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.set_logger(configure(str(tmp_path / "sb3"), []))     # SB3's default makes a folder in /tmp per run
    model.learn(total_timesteps=32)
    action, _ = model.predict(env.observation_space.sample(), deterministic=True)
    assert env.action_space.contains(action)
    env.close()
