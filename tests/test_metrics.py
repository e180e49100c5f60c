"""Known-case tests of vihope.metrics."""

import math

import numpy as np
import pytest

from vihope.geometry import quat_from_axis_angle, quat_multiply, random_quaternion
from vihope.symmetry import Symmetry
from vihope.metrics import (
    add,
    add_s,
    angular_error_deg,
    angular_error_sym_deg,
    flip_rate,
    fscore,
    mean_ci95,
    position_error,
    voxel_chamfer,
    voxel_iou,
)


def _box_points(half: tuple[float, float, float], n_per_axis: int = 9) -> np.ndarray:
    """Surface grid of an axis-aligned box, symmetric under 180 deg turns about x, y and z."""
    g = np.linspace(-1.0, 1.0, n_per_axis)
    a, b = np.meshgrid(g, g, indexing="ij")
    a, b = a.ravel(), b.ravel()
    faces = []
    for axis in range(3):
        for side in (-1.0, 1.0):
            p = np.zeros((a.size, 3))
            others = [i for i in range(3) if i != axis]
            p[:, axis] = side
            p[:, others[0]] = a
            p[:, others[1]] = b
            faces.append(p)
    return np.unique(np.concatenate(faces), axis=0) * np.asarray(half)


def test_position_error_known_values():
    t = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 2.0]])
    np.testing.assert_allclose(position_error(t, np.zeros((2, 3))), [0.0, 3.0])


def test_angular_error_identity_and_sign_invariance():
    rng = np.random.default_rng(0)
    q = random_quaternion(rng, 20)
    np.testing.assert_allclose(angular_error_deg(q, q), 0.0, atol=1e-5)
    np.testing.assert_allclose(angular_error_deg(q, -q), 0.0, atol=1e-5)


def test_angular_error_known_angle():
    q0 = np.array([[1.0, 0.0, 0.0, 0.0]])
    q1 = quat_from_axis_angle(np.array([[0.0, 0.0, 1.0]]), np.array([np.radians(30.0)]))
    np.testing.assert_allclose(angular_error_deg(q0, q1), [30.0], atol=1e-9)
    flip = quat_from_axis_angle(np.array([[1.0, 0.0, 0.0]]), np.array([np.pi]))
    np.testing.assert_allclose(angular_error_deg(q0, flip), [180.0], atol=1e-6)


def test_angular_error_sym_folds_symmetries_but_not_near_symmetric_flips():
    rng = np.random.default_rng(3)
    q = random_quaternion(rng, 6)
    spin = quat_from_axis_angle(np.tile([0.0, 0.0, 1.0], (6, 1)), rng.uniform(0, 2 * np.pi, 6))
    small = quat_from_axis_angle(np.tile([1.0, 0.0, 0.0], (6, 1)), np.full(6, np.radians(10.0)))
    est = quat_multiply(quat_multiply(q, spin), small)          # any turn about the axis, then 10 deg off it
    can = Symmetry(axis=(0.0, 0.0, 1.0))
    np.testing.assert_allclose(angular_error_sym_deg(q, est, can), 10.0, atol=1e-6)
    assert np.all(angular_error_deg(q, est) >= 10.0 - 1e-6)
    flip = np.tile([0.0, 1.0, 0.0, 0.0], (6, 1))               # 180 deg about x
    box = Symmetry(discrete=((0.0, 1.0, 0.0, 0.0),))
    np.testing.assert_allclose(angular_error_sym_deg(q, -quat_multiply(q, flip), box), 0.0, atol=1e-6)
    near = Symmetry(discrete=((0.0, 1.0, 0.0, 0.0),), near_symmetric=True)  # appearance breaks it: a flip is wrong
    np.testing.assert_allclose(angular_error_sym_deg(q, quat_multiply(q, flip), near), 180.0, atol=1e-5)
    np.testing.assert_allclose(angular_error_sym_deg(q, est, None), angular_error_deg(q, est))
    with pytest.raises(ValueError, match="q_est"):
        angular_error_sym_deg(q, est[:, :3], can)


def test_add_identity_is_zero_and_translation_offset():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(200, 3)) * 0.05
    pose = np.concatenate([rng.normal(size=(4, 3)), random_quaternion(rng, 4)], axis=1)
    np.testing.assert_allclose(add(pts, pose, pose), 0.0, atol=1e-12)
    np.testing.assert_allclose(add_s(pts, pose, pose), 0.0, atol=1e-12)
    shifted = pose.copy()
    shifted[:, 0] += 0.01
    np.testing.assert_allclose(add(pts, pose, shifted), 0.01, atol=1e-12)


def test_flip_of_symmetric_box_add_s_zero_add_positive():
    pts = _box_points((0.04, 0.03, 0.02))
    rng = np.random.default_rng(2)
    q_true = random_quaternion(rng, 3)
    flip_z = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi)
    q_flip = quat_multiply(q_true, flip_z)  # a turn about the object's own z axis
    t = np.array([[0.0, 0.0, 0.5]] * 3)
    pose_true = np.concatenate([t, q_true], axis=1)
    pose_flip = np.concatenate([t, q_flip], axis=1)
    np.testing.assert_allclose(add_s(pts, pose_true, pose_flip), 0.0, atol=1e-9)
    assert np.all(add(pts, pose_true, pose_flip) > 0.02)
    np.testing.assert_allclose(angular_error_deg(q_true, q_flip), 180.0, atol=1e-5)


def test_add_rejects_bad_shapes():
    pts = np.zeros((10, 3))
    with pytest.raises(ValueError, match=r"pose_true must have shape \(N, 7\)"):
        add(pts, np.zeros(7), np.zeros((1, 7)))
    with pytest.raises(ValueError, match="same batch size"):
        add_s(pts, np.zeros((2, 7)) + [0, 0, 0, 1, 0, 0, 0], np.zeros((3, 7)) + [0, 0, 0, 1, 0, 0, 0])
    with pytest.raises(ValueError, match="model_points is empty"):
        add(np.zeros((0, 3)), np.zeros((1, 7)), np.zeros((1, 7)))
    with pytest.raises(ValueError, match=r"q_est must have shape \(N, 4\)"):
        angular_error_deg(np.zeros((2, 4)), np.zeros((2, 3)))


def test_voxel_iou_hand_computed():
    a = np.zeros((3, 4, 4, 4), bool)
    b = np.zeros((3, 4, 4, 4), bool)
    a[0, 0, 0, :2] = True          # 2 cells
    b[0, 0, 0, 1:3] = True         # 2 cells, 1 shared -> 1/3
    a[1, 1, 1, 1] = True           # disjoint -> 0
    b[1, 2, 2, 2] = True
    # grid 2 both empty -> 1.0 by convention
    np.testing.assert_allclose(voxel_iou(a, b), [1.0 / 3.0, 0.0, 1.0])


def test_voxel_chamfer_hand_computed():
    res, extent = 4, 1.0
    a = np.zeros((3, res, res, res), bool)
    b = np.zeros((3, res, res, res), bool)
    a[0, 0, 0, 0] = True
    b[0, 0, 0, 0] = True          # identical -> 0
    a[1, 0, 0, 0] = True
    b[1, 1, 0, 0] = True          # one cell apart: cell size 0.5 -> 0.25 + 0.25
    a[2, 0, 0, 0] = True          # b empty -> inf
    cd = voxel_chamfer(a, b, extent=extent)
    assert cd[0] == 0.0
    assert cd[1] == pytest.approx(0.5)
    assert math.isinf(cd[2])
    both_empty = voxel_chamfer(np.zeros((1, 2, 2, 2), bool), np.zeros((1, 2, 2, 2), bool))
    assert both_empty[0] == 0.0


def test_voxel_chamfer_asymmetric_sets():
    a = np.zeros((1, 4, 4, 4), bool)
    b = np.zeros((1, 4, 4, 4), bool)
    a[0, 0, 0, 0] = a[0, 2, 0, 0] = True   # centres at x = -0.75, 0.25
    b[0, 0, 0, 0] = True                    # centre at x = -0.75
    # a->b: mean(0, 1.0^2) = 0.5; b->a: 0 -> total 0.5
    assert voxel_chamfer(a, b)[0] == pytest.approx(0.5)


def test_voxel_shape_errors():
    with pytest.raises(ValueError, match=r"\(N, R, R, R\)"):
        voxel_iou(np.zeros((4, 4, 4), bool), np.zeros((4, 4, 4), bool))
    with pytest.raises(ValueError, match="same shape"):
        voxel_chamfer(np.zeros((1, 4, 4, 4), bool), np.zeros((1, 2, 2, 2), bool))
    with pytest.raises(ValueError, match="extent"):
        voxel_chamfer(np.zeros((1, 2, 2, 2), bool), np.zeros((1, 2, 2, 2), bool), extent=0.0)


def test_fscore_cases():
    a = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert fscore(a, a, 0.01) == pytest.approx(1.0)
    b = np.array([[0.0, 0.0, 0.0]])
    # precision 1/2, recall 1 -> F = 2/3
    assert fscore(a, b, 0.1) == pytest.approx(2.0 / 3.0)
    assert fscore(a, b + 10.0, 0.1) == 0.0
    assert fscore(np.zeros((0, 3)), np.zeros((0, 3)), 0.1) == 1.0
    assert fscore(a, np.zeros((0, 3)), 0.1) == 0.0
    with pytest.raises(ValueError, match="threshold"):
        fscore(a, b, -1.0)
    with pytest.raises(ValueError, match=r"b_points must have shape \(K, 3\)"):
        fscore(a, np.zeros((2, 2)), 0.1)


def test_mean_ci95():
    assert all(math.isnan(v) for v in mean_ci95([]))
    m, h = mean_ci95([2.0])
    assert m == 2.0 and math.isnan(h)
    m, h = mean_ci95([1.0, 2.0, 3.0])
    assert m == pytest.approx(2.0)
    assert h == pytest.approx(4.302652729911275 * 1.0 / math.sqrt(3.0))  # t(0.975, df=2)
    x = np.arange(100, dtype=float)
    m, h = mean_ci95(x)
    assert h == pytest.approx(1.96 * np.std(x, ddof=1) / 10.0)


def test_flip_rate():
    assert flip_rate(np.array([10.0, 100.0, 170.0, 90.0])) == pytest.approx(0.5)
    assert flip_rate(np.array([10.0, 50.0]), threshold_deg=45.0) == pytest.approx(0.5)
    assert math.isnan(flip_rate(np.array([])))
    with pytest.raises(ValueError, match="threshold_deg"):
        flip_rate(np.array([1.0]), threshold_deg=200.0)


def test_paired_difference_counts_each_group_once():
    from vihope.metrics import paired_difference_ci95
    a = np.array([1.0, 1.0, 1.0, 1.0, 1.0])
    b = np.array([2.0, 4.0, 1.0, 1.0, np.inf])          # group 0: +1, +3 -> +2; group 1: 0 (the inf pair is left out)
    mean, half, n = paired_difference_ci95(a, b, np.array([0, 0, 1, 1, 1]))
    assert n == 2 and mean == pytest.approx(1.0)
    assert half == pytest.approx(12.7062 * np.std([2.0, 0.0], ddof=1) / np.sqrt(2), rel=1e-4)
    m, h, n = paired_difference_ci95(a, a, np.zeros(5))   # one group: no spread to estimate
    assert m == 0.0 and math.isnan(h) and n == 1
    assert np.isnan(paired_difference_ci95(np.array([np.nan]), np.array([1.0]), np.array([0]))[0])
    with pytest.raises(ValueError, match="same length"):
        paired_difference_ci95(a, b[:3], np.zeros(5))


def test_clustered_mean_ci95_counts_trajectories_not_frames():
    from vihope.metrics import clustered_mean_ci95
    x = np.array([1.0, 4.0, 2.0, 7.0, 3.0])
    m, h, n = clustered_mean_ci95(x, np.arange(5))          # one value per group: the per-frame interval
    assert n == 5 and (m, h) == pytest.approx(mean_ci95(x))
    values = np.array([1.0, 2.0, 6.0])                      # 3 trajectories of 20 identical frames each
    m, h, n = clustered_mean_ci95(np.repeat(values, 20), np.repeat([7, 3, 5], 20))
    assert n == 3 and (m, h) == pytest.approx(mean_ci95(values))
    assert h > mean_ci95(np.repeat(values, 20))[1] * 3      # the per-frame interval would be far narrower
    # hand-computed: groups {0: [0, 2], 1: [4]}, mean 2, residual sums -2, 2 -> se = sqrt(2 * 8) / 3
    m, h, n = clustered_mean_ci95(np.array([0.0, 2.0, 4.0]), np.array([0, 0, 1]))
    assert (m, n) == (pytest.approx(2.0), 2) and h == pytest.approx(12.7062 * 4.0 / 3.0, rel=1e-4)
    m, h, n = clustered_mean_ci95(np.array([1.0, 3.0]), np.array([0, 0]))
    assert m == 2.0 and math.isnan(h) and n == 1
    assert all(math.isnan(v) for v in clustered_mean_ci95(np.array([]), np.array([]))[:2])
    with pytest.raises(ValueError, match="same length"):
        clustered_mean_ci95(x, np.zeros(3))
