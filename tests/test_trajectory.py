"""Scripted in-hand trajectories: determinism, start at the grasp, smoothness, orientation spread,
the kinds, regrasps one finger at a time, limits and config validation."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from vihope.geometry import angular_error, quat_from_axis_angle, quat_to_matrix
from vihope_env.hand.constants import GRASP_CENTER_IN_PALM, JOINT_RANGES
from vihope_env.hand.grasp import FLEXION_MASK
from vihope_env.trajectory import InHandTrajectory, TrajectoryConfig

HOME = np.concatenate([[0.05, -0.02, 0.28], quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), 0.4)])
GRASP = np.clip(np.where(FLEXION_MASK, 1.0, 0.0), JOINT_RANGES[:, 0], JOINT_RANGES[:, 1])
GRASP[12] = 1.3


def _sample(seed: int, **kwargs) -> InHandTrajectory:
    return InHandTrajectory.sample(np.random.default_rng(seed), TrajectoryConfig(**kwargs), HOME, GRASP, JOINT_RANGES)


def test_same_seed_same_trajectory_and_different_seeds_differ():
    a, b, c = _sample(3), _sample(3), _sample(4)
    assert np.array_equal(a.finger_targets, b.finger_targets) and np.array_equal(a.wrist_poses, b.wrist_poses)
    assert not np.allclose(a.wrist_poses, c.wrist_poses)
    restored = pickle.loads(pickle.dumps(a))
    assert np.array_equal(restored.wrist_poses, a.wrist_poses) and restored.n_steps == a.n_steps


def test_starts_exactly_at_the_grasp_and_home_pose():
    traj = _sample(0)
    fingers, wrist = traj.targets(0)
    assert np.allclose(fingers, GRASP) and np.allclose(wrist, HOME)
    assert traj.n_steps == 100 and fingers.shape == (16,) and wrist.shape == (7,)


@pytest.mark.parametrize("seed", range(5))
def test_step_to_step_changes_are_bounded(seed):
    traj = _sample(seed)
    q = traj.wrist_poses[:, 3:]
    dtheta = np.degrees(angular_error(q[1:], q[:-1]))
    assert dtheta.max() < 15.0  # 180 deg in 25 eased steps peaks at 1.5 x 7.2 deg
    # The pivot (grasp centre) moves only by the small translations.
    pivot = traj.wrist_poses[:, :3] + np.einsum("nij,j->ni", quat_to_matrix(q), GRASP_CENTER_IN_PALM)
    assert np.linalg.norm(np.diff(pivot, axis=0), axis=1).max() < 0.005
    assert np.linalg.norm(pivot - pivot[0], axis=1).max() < 0.07
    assert np.abs(np.diff(traj.finger_targets, axis=0)).max() < 0.12
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)


def test_pace_does_not_depend_on_the_length():
    short, long_ = _sample(2, n_steps=30), _sample(2, n_steps=200)
    for traj in (short, long_):
        q = traj.wrist_poses[:, 3:]
        assert np.degrees(angular_error(q[1:], q[:-1])).max() < 15.0
        assert np.abs(np.diff(traj.finger_targets, axis=0)).max() < 0.12


def test_wrist_orientations_spread_over_a_trajectory_set():
    quats = np.concatenate([_sample(s).wrist_poses[::5, 3:] for s in range(10)])
    dots = np.clip(np.abs(quats @ quats.T), 0.0, 1.0)  # sign-invariant, all pairs
    worst = float(np.max(np.arccos(np.clip(2.0 * dots**2 - 1.0, -1.0, 1.0))))
    assert np.degrees(worst) > 90.0
    # Palm away from the camera happens: some orientation is turned > 150 deg from home about z.
    assert np.degrees(angular_error(quats, np.tile(HOME[3:], (len(quats), 1)))).max() > 150.0


def test_kinds_move_only_what_they_say():
    rotate, regrasp, static = _sample(1, kind="rotate"), _sample(1, kind="regrasp"), _sample(1, kind="static")
    assert np.allclose(rotate.finger_targets, GRASP) and not np.allclose(rotate.wrist_poses, HOME)
    assert np.allclose(regrasp.wrist_poses, HOME) and not np.allclose(regrasp.finger_targets, GRASP)
    assert np.allclose(static.wrist_poses, HOME) and np.allclose(static.finger_targets, GRASP)
    assert regrasp.regrasp_fingers and not rotate.regrasp_fingers


def test_regrasps_open_one_finger_at_a_time_and_stay_in_range():
    cfg = TrajectoryConfig(n_regrasps=3, regrasp_steps=20, regrasp_amplitude=0.4, squeeze_amplitude=0.05)
    for seed in range(5):
        traj = InHandTrajectory.sample(np.random.default_rng(seed), cfg, HOME, GRASP, JOINT_RANGES)
        f = traj.finger_targets
        assert np.all(f >= JOINT_RANGES[:, 0] - 1e-12) and np.all(f <= JOINT_RANGES[:, 1] + 1e-12)
        per_finger_open = np.stack([(GRASP - f)[:, 4 * k + 1] for k in range(3)] + [(GRASP - f)[:, 14]], axis=1)
        open_now = per_finger_open > cfg.squeeze_amplitude + 0.1
        assert open_now.sum(axis=1).max() <= 1  # never two fingers open at once
        assert open_now.any()  # and the events do happen
        assert len(traj.regrasp_fingers) == 3


def test_targets_rejects_steps_out_of_range():
    traj = _sample(0, n_steps=10)
    with pytest.raises(ValueError, match=r"step must be an integer in \[0, 10\)"):
        traj.targets(10)
    with pytest.raises(ValueError, match="step must be an integer"):
        traj.targets(1.5)


def test_sample_rejects_bad_inputs():
    with pytest.raises(ValueError, match="numpy.random.Generator"):
        InHandTrajectory.sample(0, TrajectoryConfig(), HOME, GRASP, JOINT_RANGES)
    with pytest.raises(ValueError, match=r"home_wrist_pose \(7,\)"):
        InHandTrajectory.sample(np.random.default_rng(0), TrajectoryConfig(), HOME[:3], GRASP, JOINT_RANGES)


@pytest.mark.parametrize("kwargs, match", [
    ({"kind": "spin"}, r"TrajectoryConfig\.kind must be one of \('mixed', 'rotate', 'regrasp', 'static'\)"),
    ({"n_steps": 0}, r"TrajectoryConfig\.n_steps must be an integer in \[1, 100000\], got 0"),
    ({"max_yaw_deg": 270.0}, r"TrajectoryConfig\.max_yaw_deg"),
    ({"keyframe_steps": 1}, r"TrajectoryConfig\.keyframe_steps"),
    ({"regrasp_amplitude": -0.1}, r"TrajectoryConfig\.regrasp_amplitude"),
    ({"translation_amplitude": float("nan")}, r"TrajectoryConfig\.translation_amplitude"),
])
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TrajectoryConfig(**kwargs)
