"""The ICP refiner: flip hypotheses per symmetry class, flips fixed from geometry, appearance left alone."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import vihope_env  # noqa: F401
from vihope.frame import PoseEstimate
from vihope.geometry import quat_from_axis_angle, quat_multiply
from vihope.metrics import angular_error_deg
from vihope.refine import FLIPS, ICPRefiner, RefineConfig, flip_classes, flip_hypotheses
from vihope_env.bench.scoring import make_method
from vihope_env.bench.suite import MethodSpec
from vihope_env.estimators import OracleConfig, OracleEstimator, make_icp_refiner
from vihope_env.frames import frame_from_obs
from vihope_env.objects.symmetries import DEFAULT_SYMMETRIES


def _frame(name: str, seed: int = 3, steps: int = 5):
    env = gym.make("ViHOPE-InHand-v0", object_name=name, image_size=(128, 128))
    obs, info = env.reset(seed=seed)
    zero = np.zeros(env.action_space.shape, np.float32)
    for _ in range(steps):
        obs, _, _, _, info = env.step(zero)
    env.close()
    return frame_from_obs(obs, info), info["object_pose"]


def test_flip_classes_follow_the_declared_symmetry():
    sizes = {name: [len(c) for c in flip_classes(DEFAULT_SYMMETRIES[name])] for name in
             ("banana", "scissors", "mustard_bottle", "tomato_soup_can", "gelatin_box")}
    assert sizes == {"banana": [1, 1, 1, 1], "scissors": [2, 2], "mustard_bottle": [2, 2],
                     "tomato_soup_can": [4], "gelatin_box": [4]}
    # scissors (turned over = X180, geometric): the in-plane turn Z180 keeps the face seen along z
    np.testing.assert_array_equal(flip_hypotheses(DEFAULT_SYMMETRIES["scissors"], np.array([0.0, 0.0, 1.0])),
                                  FLIPS[[0, 3]])
    np.testing.assert_array_equal(flip_hypotheses(None), FLIPS)


@pytest.fixture(scope="module")
def banana():
    return _frame("banana")


def test_a_flipped_estimate_of_an_asymmetric_object_is_fixed(banana):
    frame, truth = banana
    oracle = OracleEstimator(OracleConfig(position_noise=0.005, rotation_noise_deg=8.0, flip_rate=1.0,
                                          flip_axis=(0.0, 0.0, 1.0)), seed=1)
    refiner = make_icp_refiner(oracle, ["banana"])
    assert refiner.uses_ground_truth
    refiner.set_ground_truth(truth)
    base = oracle.estimate(frame)
    refiner.set_ground_truth(truth)
    out = refiner.estimate(frame)
    assert refiner.last_status == "refined"
    assert angular_error_deg(truth[None, 3:], base.pose[None, 3:])[0] > 150
    assert angular_error_deg(truth[None, 3:], out.pose[None, 3:])[0] < 5
    assert np.linalg.norm(out.position - truth[:3]) < 0.003 < np.linalg.norm(base.position - truth[:3]) + 0.003
    assert out.latency_ms > 0


def test_geometrically_identical_flips_are_left_to_the_appearance_check():
    frame, truth = _frame("scissors")
    turned_over = quat_multiply(truth[3:], quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), np.pi))
    est = PoseEstimate(truth[:3] + 0.002, turned_over)
    geometric = make_icp_refiner(OracleEstimator(), ["scissors"], RefineConfig(appearance=False))
    out = geometric.refine(frame, est)
    assert angular_error_deg(truth[None, 3:], out.pose[None, 3:])[0] > 170   # still turned over: its choice
    assert np.linalg.norm(out.position - truth[:3]) < 0.002
    colored = make_icp_refiner(OracleEstimator(), ["scissors"])               # colours: the image decides
    out = colored.refine(frame, est)
    assert colored.last_status == "refined; appearance chose another flip"
    assert angular_error_deg(truth[None, 3:], out.pose[None, 3:])[0] < 3
    right = colored.refine(frame, PoseEstimate(truth[:3] + 0.002, truth[3:]))
    assert colored.last_status == "refined; appearance kept the estimator's flip"
    assert angular_error_deg(truth[None, 3:], right.pose[None, 3:])[0] < 3


def test_refine_config_checks_the_appearance_fields():
    with pytest.raises(ValueError, match="appearance_margin must be a number in"):
        RefineConfig(appearance_margin=-0.1)
    with pytest.raises(ValueError, match="RefineConfig.appearance must be a bool"):
        RefineConfig(appearance=1)
    pts = np.random.default_rng(0).normal(size=(50, 3))
    with pytest.raises(ValueError, match="colors must be"):
        ICPRefiner(OracleEstimator(), {"x": (pts, pts, np.full((50, 3), 2.0))})
    with pytest.raises(ValueError, match="must be \\(points, normals\\) or"):
        ICPRefiner(OracleEstimator(), {"x": (pts,)})


def test_unusable_input_passes_through(banana):
    frame, truth = banana
    refiner = make_icp_refiner(OracleEstimator(), ["banana"], RefineConfig(min_points=10 ** 6))
    est = PoseEstimate(truth[:3], truth[3:])
    assert refiner.refine(frame, est) is est and refiner.last_status.startswith("not refined: ")
    bad = PoseEstimate.invalid("no points")
    assert refiner.refine(frame, bad) is bad
    far = PoseEstimate(truth[:3] + np.array([0.3, 0.0, 0.0]), truth[3:])
    tight = make_icp_refiner(OracleEstimator(), ["banana"], RefineConfig(max_rms=1e-6))
    out = tight.refine(frame, far)
    assert tight.last_status.startswith("rejected: ") and np.array_equal(out.position, far.position)
    with pytest.raises(ValueError, match="unknown object 'mug'"):
        refiner.refine(frame.__class__(**{**frame.__dict__, "object_name": "mug"}), est)


def test_config_and_construction_errors():
    with pytest.raises(ValueError, match="RefineConfig.max_rms must be a finite distance > 0 m"):
        RefineConfig(max_rms=0.0)
    with pytest.raises(ValueError, match="RefineConfig.iterations must be an integer"):
        RefineConfig(iterations=0)
    with pytest.raises(ValueError, match="base must have estimate"):
        ICPRefiner(object(), {"a": (np.zeros((10, 3)), np.ones((10, 3)))})
    with pytest.raises(ValueError, match="models is empty"):
        ICPRefiner(OracleEstimator(), {})


def test_suite_methods_take_a_refine_option():
    spec = MethodSpec("oracle+icp", "oracle", {"refine": True, "flip_rate": 0.5})
    est = make_method(spec, ["banana"])
    assert isinstance(est, ICPRefiner) and est.base.config.flip_rate == 0.5
    tuned = make_method(MethodSpec("o", "oracle", {"refine": {"iterations": 5}}), ["banana"])
    assert tuned.config.iterations == 5
    with pytest.raises(ValueError, match="'refine' applies to kinds"):
        make_method(MethodSpec("icp", "icp", {"refine": True}), ["banana"])
    with pytest.raises(ValueError, match="'refine' must be true/false"):
        make_method(MethodSpec("o", "oracle", {"refine": "yes"}), ["banana"])
