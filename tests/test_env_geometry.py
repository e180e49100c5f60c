"""The env's images agree with its true pose: depth on the surface, occlusion measure behaviour."""

import gymnasium as gym
import numpy as np
import pytest
import trimesh

import vihope_env  # noqa: F401
from vihope.geometry import backproject_depth, pose_to_matrix


@pytest.mark.parametrize("name", ["mustard_bottle", "gelatin_box", "banana"])
def test_masked_depth_lies_on_the_object_surface(name):
    env = gym.make("ViHOPE-InHand-v0", object_name=name)
    obs, info = env.reset(seed=0)
    pts = backproject_depth(obs["depth"], info["intrinsics"], obs["mask"])
    assert len(pts) > 20, "object must be visible at reset"
    t_obj_cam = np.linalg.inv(pose_to_matrix(info["object_pose"]))
    p_obj = pts @ t_obj_cam[:3, :3].T + t_obj_cam[:3, 3]
    # Interior pixels only (1 px away from the mask border): border pixels mix surfaces.
    from scipy import ndimage
    inner = ndimage.binary_erosion(obs["mask"].astype(bool))
    keep = inner[np.nonzero((obs["depth"] > 0) & (obs["mask"] != 0))]
    mesh = env.unwrapped.object_spec.mesh
    _, dist, _ = trimesh.proximity.closest_point(mesh, p_obj[keep][:300])
    assert np.median(dist) < 0.001
    assert np.quantile(dist, 0.95) < 0.002
    env.close()


def test_occlusion_zero_without_hand_and_spans_a_range_over_trajectories():
    env = gym.make("ViHOPE-InHand-v0", object_name="mustard_bottle", image_size=(96, 96))
    obs, info = env.reset(seed=0)
    world = env.unwrapped._world
    # With the hand hidden from both renders the object's silhouette is unoccluded.
    hand = world.sim.hand_geom_ids
    rend = world.renderer
    saved = rend._opt_all.geomgroup.copy()
    rend._opt_all.geomgroup[5] = 0
    assert rend.render(world.sim.data, rgb=False, depth=False, mask=True)["occlusion"] == pytest.approx(0.0)
    rend._opt_all.geomgroup[:] = saved
    assert len(hand) > 0
    values = []
    zero = np.zeros(env.action_space.shape, np.float32)
    for seed in range(3):
        _, info = env.reset(seed=seed)
        for t in range(100):
            _, _, term, trunc, info = env.step(zero)
            if t % 5 == 0 and np.isfinite(info["occlusion"]):
                values.append(info["occlusion"])
            if term or trunc:
                break
    values = np.asarray(values)
    assert values.min() < 0.3, f"trajectories should include light occlusion, min {values.min():.2f}"
    assert values.max() > 0.7, f"trajectories should include heavy occlusion, max {values.max():.2f}"
    env.close()
