"""The compiled per-step helpers agree with the numpy expressions they replaced."""

from __future__ import annotations

import numpy as np
import pytest

from vihope.geometry import matrix_to_quat, pose_to_matrix, quat_canonical
from vihope_env.hand.constants import GRASP_CENTER_IN_PALM
from vihope_env.objects import load_object, object_samples
from vihope_env.step_kernels import object_dropped, pose_in_camera, substep_wrist_poses
from vihope_env.tactile import TactileConfig, TactileSensor


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    return np.r_[rng.normal(size=3) * 0.3, quat_canonical(rng.normal(size=4))]


def test_pose_in_camera_matches_the_matrix_route():
    rng = np.random.default_rng(0)
    for _ in range(500):
        t_cw = pose_to_matrix(_random_pose(rng))
        pose = _random_pose(rng)
        q_cw = matrix_to_quat(t_cw[:3, :3])
        out = pose_in_camera(np.ascontiguousarray(t_cw[:3, :3]), t_cw[:3, 3].copy(), q_cw, pose[:3].copy(),
                             pose[3:] * rng.uniform(0.5, 2.0))      # any norm: the output is a unit quaternion
        ref = t_cw @ pose_to_matrix(pose)
        np.testing.assert_allclose(out[:3], ref[:3, 3], atol=1e-14)
        np.testing.assert_allclose(out[3:], quat_canonical(matrix_to_quat(ref[:3, :3])), atol=1e-12)
        assert out[3] >= 0.0 and abs(np.linalg.norm(out[3:]) - 1.0) < 1e-15


def test_substep_wrist_poses_is_the_nlerp():
    rng = np.random.default_rng(1)
    fractions = np.arange(1, 7) / 6
    for _ in range(200):
        start, target = _random_pose(rng), _random_pose(rng)
        out = substep_wrist_poses(start[:3].copy(), start[3:].copy(), target, fractions)
        ref = start + fractions[:, None] * (target - start)
        ref[:, 3:] /= np.linalg.norm(ref[:, 3:], axis=1, keepdims=True)
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-15)
        np.testing.assert_allclose(out[-1, 3:], target[3:] / np.linalg.norm(target[3:]), atol=1e-15)


def _dropped_reference(obj_pos, palm_pos, palm_rot, held, drop, geom_z, radius) -> bool:
    """The numpy drop test that the kernel replaced."""
    r = palm_rot.reshape(3, 3)
    moved = r.T @ (obj_pos - (palm_pos + r @ GRASP_CENTER_IN_PALM)) - held
    return bool(np.linalg.norm(moved) > drop or obj_pos[2] < geom_z.min() - radius)


def test_object_dropped_matches_the_numpy_test():
    rng = np.random.default_rng(2)
    outcomes = set()
    for _ in range(2000):
        palm = _random_pose(rng)
        rot = pose_to_matrix(palm)[:3, :3].reshape(9).copy()
        obj = rng.normal(size=3) * 0.05
        held = rng.normal(size=3) * 0.02
        geom_xpos = rng.normal(size=(20, 3)) * 0.05
        hand = rng.choice(20, 8, replace=False).astype(np.int64)
        args = (obj, palm[:3].copy(), rot, GRASP_CENTER_IN_PALM, held, 0.08, geom_xpos, hand, 0.03)
        ref = _dropped_reference(obj, palm[:3], rot, held, 0.08, geom_xpos[hand, 2], 0.03)
        assert object_dropped(*args) == ref
        outcomes.add(ref)
    assert outcomes == {True, False}


def test_measure_sites_reads_like_measure_and_gives_camera_points():
    spec = load_object("tomato_soup_can")
    samples = object_samples(spec)
    sensor = TactileSensor(TactileConfig(resolution=8), np.full((3, 2), 0.01))
    pose = np.array([0.0, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0])
    pads = np.tile(np.eye(4), (3, 1, 1))
    for k, (x, sign) in enumerate([(0.033, -1.0), (-0.033, 1.0), (0.5, -1.0)]):
        z = np.array([sign, 0.0, 0.0])                      # facing the can's side, the last one far away
        pads[k, :3, :3] = np.column_stack([[0.0, 1.0, 0.0], np.cross(z, [0.0, 1.0, 0.0]), z])
        pads[k, :3, 3] = [x, 0.0, 0.3]
    site_xpos = np.vstack([np.zeros((2, 3)), pads[:, :3, 3]])          # two unrelated sites first
    site_xmat = np.vstack([np.zeros((2, 9)), pads[:, :3, :3].reshape(3, 9)])
    cam = pose_to_matrix(np.r_[0.1, -0.2, 0.5, quat_canonical(np.array([0.3, 0.9, -0.2, 0.1]))])
    a = sensor.measure(pads, pose, samples, spec.radius, camera_from_world=cam)
    b = sensor.measure_sites(site_xpos, site_xmat, np.array([2, 3, 4]), pose, samples, spec.radius, cam)
    assert a.n_contacts > 0 and not a.pressure[2].any()
    for x, y in ((a.pressure, b.pressure), (a.points_world, b.points_world), (a.contact_mask, b.contact_mask),
                 (a.points_camera, b.points_camera)):
        np.testing.assert_array_equal(x, y)
    world = a.points_world[a.contact_mask].astype(np.float64)
    np.testing.assert_allclose(a.points_camera[a.contact_mask], world @ cam[:3, :3].T + cam[:3, 3], atol=1e-6)
    assert not a.points_camera[~a.contact_mask].any()
    assert sensor.measure(pads, pose, samples, spec.radius).points_camera is None
    with pytest.raises(ValueError, match="pad rows in \\[0, S\\)"):
        sensor.measure_sites(site_xpos, site_xmat, np.array([2, 3, 5]), pose, samples, spec.radius)
    with pytest.raises(ValueError, match="camera_from_world must be a finite \\(4, 4\\)"):
        sensor.measure(pads, pose, samples, spec.radius, camera_from_world=np.full((4, 4), np.nan))
    bad = site_xpos.copy()
    bad[3, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        sensor.measure_sites(bad, site_xmat, np.array([2, 3, 4]), pose, samples, spec.radius)
