"""The Gymnasium/SB3 contract of every registered id, determinism, pickling, bad input."""

import pickle

import gymnasium as gym
import numpy as np
import pytest

import vihope_env
from vihope_env.registration import DEFAULT_EPISODE_STEPS, ENV_IDS

FAST = dict(image_size=(64, 64))


@pytest.fixture(scope="module")
def env():
    e = gym.make("ViHOPE-InHand-v0", **FAST)
    yield e
    e.close()


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_gymnasium_check_env(env_id):
    from gymnasium.utils.env_checker import check_env

    e = gym.make(env_id, **FAST)
    check_env(e.unwrapped, skip_render_check=True)
    e.close()


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_sb3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env

    e = gym.make(env_id, **FAST)
    check_env(e.unwrapped, warn=False)
    check_env(e, warn=False)
    e.close()


def test_zero_action_follows_script_and_same_seed_is_identical():
    a = gym.make("ViHOPE-InHand-v0", **FAST)
    b = gym.make("ViHOPE-InHand-v0", **FAST)
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    zero = np.zeros(a.action_space.shape, np.float32)
    for _ in range(50):
        for k in oa:
            assert np.array_equal(oa[k], ob[k]), k
        oa, *_ = a.step(zero)
        ob, *_ = b.step(zero)
    a.close()
    b.close()


def test_different_seeds_differ(env):
    o1, i1 = env.reset(seed=1)
    o2, i2 = env.reset(seed=2)
    assert not np.allclose(i1["object_pose"], i2["object_pose"])


def test_observation_and_info_contents(env):
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert set(obs) == {"rgb", "depth", "mask", "tactile_pressure", "tactile_points", "tactile_mask",
                        "hand_qpos", "wrist_pose"}
    assert info["object_pose"].shape == (7,)
    assert info["object_pose"][3] >= 0 and np.isclose(np.linalg.norm(info["object_pose"][3:]), 1.0)
    assert info["object_pose"][2] > 0.1, "object must be in front of the camera"
    assert info["intrinsics"].shape == (3, 3)
    assert 0.0 <= info["occlusion"] <= 1.0
    assert info["n_tactile_contacts"] == int(obs["tactile_mask"].sum()) > 0
    assert info["object_name"] == "mustard_bottle"
    # Tactile points in contact lie near the object (within its bounding radius of its centre).
    pts = obs["tactile_points"][obs["tactile_mask"].astype(bool)]
    assert np.all(np.linalg.norm(pts - info["object_pose"][:3], axis=1) < 0.2)
    assert np.all(obs["tactile_points"][~obs["tactile_mask"].astype(bool)] == 0)


def test_max_episode_steps_matches_trajectory():
    from vihope_env.trajectory import TrajectoryConfig

    assert TrajectoryConfig().n_steps == DEFAULT_EPISODE_STEPS
    assert gym.spec("ViHOPE-InHand-v0").max_episode_steps == DEFAULT_EPISODE_STEPS


def test_modalities_subset_without_camera():
    e = gym.make("ViHOPE-InHand-v0", modalities=("tactile", "proprio"))
    obs, info = e.reset(seed=0)
    assert set(obs) == {"tactile_pressure", "tactile_points", "tactile_mask", "hand_qpos", "wrist_pose"}
    assert e.unwrapped._world.renderer is None, "no camera modality must create no renderer"
    assert np.isnan(info["occlusion"])
    e.close()


def test_async_vector_env():
    vec = gym.make_vec("ViHOPE-InHand-v0", num_envs=2, vectorization_mode="async",
                       modalities=("tactile", "proprio"))
    obs, _ = vec.reset(seed=0)
    assert obs["hand_qpos"].shape == (2, 16)
    obs, r, term, trunc, _ = vec.step(np.zeros(vec.action_space.shape, np.float32))
    assert r.shape == (2,)
    vec.close()


@pytest.mark.parametrize("noise", [{}, {"depth_noise": 0.002, "depth_dropout": 0.02, "mask_noise": 0.5}])
def test_pickle_round_trip_continues_identically(noise):
    e = gym.make("ViHOPE-InHand-v0", **FAST, **noise)   # with sensor noise the RNG stream must carry over too
    e.reset(seed=5)
    zero = np.zeros(e.action_space.shape, np.float32)
    for _ in range(3):
        e.step(zero)
    clone = pickle.loads(pickle.dumps(e.unwrapped))
    o1, *_ = e.unwrapped.step(zero)
    o2, *_ = clone.step(zero)
    for k in o1:
        assert np.array_equal(o1[k], o2[k]), k
    e.close()
    clone.close()


def test_render_rgb_array_overlays_contacts():
    e = gym.make("ViHOPE-InHand-v0", render_mode="rgb_array", **FAST)
    e.reset(seed=0)
    frame = e.render()
    assert frame.dtype == np.uint8 and frame.shape[2] == 3 and frame.shape[0] > 64
    e.close()


def test_human_render_without_display_is_clear(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(RuntimeError, match="display"):
        gym.make("ViHOPE-InHand-v0", render_mode="human")


def test_bad_inputs_have_clear_errors(env):
    with pytest.raises(ValueError, match="available"):
        gym.make("ViHOPE-InHand-v0", object_name="not_an_object")
    with pytest.raises(ValueError, match="resolution"):
        gym.make("ViHOPE-InHand-v0", tactile_resolution=0)
    with pytest.raises(ValueError, match="threshold"):
        gym.make("ViHOPE-InHand-v0", tactile_threshold=-0.1)
    with pytest.raises(FileNotFoundError, match="missing.obj"):
        gym.make("ViHOPE-InHand-v0", object_mesh="/nonexistent/missing.obj")
    with pytest.raises(ValueError, match="modalities"):
        gym.make("ViHOPE-InHand-v0", modalities=("rgb", "sound"))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(5))
    bad = np.zeros(env.action_space.shape)
    bad[0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        env.step(bad)


def test_physics_blow_up_ends_episode_with_warning():
    e = gym.make("ViHOPE-InHand-v0", modalities=("tactile", "proprio"))
    e.reset(seed=0)
    e.unwrapped.sim.data.qvel[:] = np.nan
    with pytest.warns(RuntimeWarning, match="unstable") as record:
        _, _, terminated, _, info = e.step(np.zeros(e.action_space.shape, np.float32))
    assert terminated and info["unstable"]
    assert not [w for w in record if "share an object" in str(w.message)]  # a fresh info, not the last one's arrays
    e.close()


def test_frame_from_obs_builds_estimator_input(env):
    obs, info = env.reset(seed=0)
    frame = vihope_env.frame_from_obs(obs, info)
    assert frame.tactile_points.shape == (info["n_tactile_contacts"], 3)
    assert frame.rgb.shape == obs["rgb"].shape
    with pytest.raises(KeyError, match="rgb"):
        vihope_env.frame_from_obs({"depth": obs["depth"]}, info)


def test_depth_noise_is_seeded_and_leaves_mask_and_truth_exact():
    """A noisy-sensor env: same seed, same noisy depth; the depth differs from the exact env's by
    about depth_noise * z**2 where both have a return; the mask, the occlusion and the true pose
    are the exact env's (they are computed on the exact depth)."""
    def rollout(**kw):
        e = gym.make("ViHOPE-InHand-v0", **FAST, **kw)
        obs, info = e.reset(seed=4)
        obs, _, _, _, info = e.step(np.zeros(e.action_space.shape, np.float32))
        e.close()
        return obs, info

    exact, info_exact = rollout()
    noisy, info_noisy = rollout(depth_noise=0.002, depth_dropout=0.05)
    again, _ = rollout(depth_noise=0.002, depth_dropout=0.05)
    np.testing.assert_array_equal(noisy["depth"], again["depth"])
    np.testing.assert_array_equal(noisy["mask"], exact["mask"])
    np.testing.assert_array_equal(info_noisy["object_pose"], info_exact["object_pose"])
    assert info_noisy["occlusion"] == info_exact["occlusion"]
    both = (exact["depth"] > 0) & (noisy["depth"] > 0)
    rel = (noisy["depth"][both] - exact["depth"][both]) / exact["depth"][both] ** 2
    assert 0.0015 < float(np.std(rel)) < 0.0025
    lost = np.count_nonzero((exact["depth"] > 0) & (noisy["depth"] == 0)) / np.count_nonzero(exact["depth"] > 0)
    assert 0.03 < lost < 0.07
    with pytest.raises(ValueError, match="depth_noise"):
        gym.make("ViHOPE-InHand-v0", depth_noise=-1.0)
