"""The appearance check: known surface colours tell a near-symmetric object's flips apart."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import vihope_env  # noqa: F401
from vihope.appearance import appearance_cost, unit_colors
from vihope.geometry import quat_multiply
from vihope.refine import flip_classes
from vihope_env.estimators import _object_models
from vihope_env.frames import frame_from_obs
from vihope_env.objects.samples import surface_colors
from vihope_env.objects.spec import load_object
from vihope_env.objects.symmetries import DEFAULT_SYMMETRIES


@pytest.fixture(scope="module", params=["scissors", "mustard_bottle"])
def scene(request):
    name = request.param
    env = gym.make("ViHOPE-InHand-v0", object_name=name, image_size=(128, 128))
    obs, info = env.reset(seed=3)
    zero = np.zeros(env.action_space.shape, np.float32)
    for _ in range(5):
        obs, _, _, _, info = env.step(zero)
    env.close()
    models, _ = _object_models([name], colors=True)
    return name, frame_from_obs(obs, info), info["object_pose"], models[name]


def test_the_true_pose_agrees_and_the_flip_does_not(scene):
    name, frame, truth, (pts, nrm, col) = scene
    flip = flip_classes(DEFAULT_SYMMETRIES[name])[0][1]        # the flip the geometry cannot see
    flipped = np.concatenate([truth[:3], quat_multiply(truth[3:], flip)])
    true_cost, seen = appearance_cost(truth, pts, nrm, col, frame)
    flip_cost, _ = appearance_cost(flipped, pts, nrm, col, frame)
    assert seen > 500
    assert true_cost < 0.1 and flip_cost > true_cost + 0.25
    dim = dataclasses.replace(frame, rgb=(frame.rgb * 0.6).astype(np.uint8))   # a dimmer light
    assert appearance_cost(truth, pts, nrm, col, dim)[0] == pytest.approx(true_cost, abs=0.02)


def test_no_evidence_gives_nan(scene):
    _, frame, truth, (pts, nrm, col) = scene
    empty = dataclasses.replace(frame, mask=np.zeros_like(frame.mask))
    cost, seen = appearance_cost(truth, pts, nrm, col, empty)
    assert np.isnan(cost) and seen == 0
    behind = truth.copy()
    behind[2] = -1.0                                             # behind the camera
    assert np.isnan(appearance_cost(behind, pts, nrm, col, frame)[0])


def test_surface_colours_follow_the_painted_parts():
    spec = load_object("mustard_bottle")
    label, _, back = (np.array(c[:3]) for _, c in spec.visual_parts)
    front_axis = np.array([1.0, 0.0, 0.0])                       # the label side faces +x
    pts = np.array([[0.03, 0.0, 0.05], [-0.03, 0.0, 0.05]])      # near the surface, front and back
    cols = surface_colors(spec, pts)
    np.testing.assert_allclose(cols[0], label)
    np.testing.assert_allclose(cols[1], back)
    assert pts[0] @ front_axis > 0 > pts[1] @ front_axis
    with pytest.raises(ValueError, match=r"points must be \(N, 3\)"):
        surface_colors(spec, np.zeros(3))
    np.testing.assert_allclose(np.linalg.norm(unit_colors(np.array([[2.0, 0, 0], [0, 0, 0]])), axis=1), [1, 0])
