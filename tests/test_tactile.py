"""Geometric tactile pads: pressure model, contact points, resolution/threshold behaviour, skipping."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vihope.geometry import pose_to_matrix, quat_from_axis_angle
from vihope_env import tactile, tactile_field
from vihope_env.objects import load_object, object_samples
from vihope_env.tactile import TactileConfig, TactileSensor

HALF = 0.01   # pad half size (m): a 2 cm square pad
OBJECT_POSE = np.concatenate([[0.1, -0.2, 0.5], quat_from_axis_angle(np.array([0.3, 1.0, -0.4]), 0.9)])
T_WO = pose_to_matrix(OBJECT_POSE)


def _pad_on(point_obj, inward_obj, spin: float = 0.0) -> np.ndarray:
    """World pose (4, 4) of a pad centred at ``point_obj`` (object frame) whose +z is ``inward_obj``."""
    z = np.asarray(inward_obj, float) / np.linalg.norm(inward_obj)
    x = np.cross(z, [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    x = np.cos(spin) * x + np.sin(spin) * np.cross(z, x)
    t = np.eye(4)
    t[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    t[:3, 3] = point_obj
    return T_WO @ t


def _to_object(points_world: np.ndarray) -> np.ndarray:
    return (points_world - T_WO[:3, 3]) @ T_WO[:3, :3]


@pytest.fixture(scope="module")
def box():
    spec = load_object("gelatin_box")    # x thickness 28 mm: the +x face is at x = 14 mm
    return spec, object_samples(spec)


def _press_box_face(box, depth: float, resolution: int = 8, threshold: float = 0.2, n_pads: int = 1):
    """Pads pressed ``depth`` (m, > 0 into the object) onto the box's +x face; returns the reading."""
    spec, samples = box
    pose = _pad_on([0.014 - depth, 0.0, 0.0], [-1.0, 0.0, 0.0])
    sensor = TactileSensor(TactileConfig(resolution=resolution, threshold=threshold), np.full((n_pads, 2), HALF))
    return sensor.measure(np.repeat(pose[None], n_pads, axis=0), OBJECT_POSE, samples, spec.radius)


def test_pressed_pad_contacts_lie_on_the_face(box):
    reading = _press_box_face(box, depth=0.0005)
    assert reading.pressure.shape == (1, 8, 8) and reading.pressure.dtype == np.float32
    assert reading.points_world.shape == (64, 3) and reading.points_world.dtype == np.float32
    assert reading.contact_mask.shape == (64,) and reading.n_contacts == 64
    # pressure model: (s - d) / (2 s) with d = -0.5 mm, s = 2 mm
    np.testing.assert_allclose(reading.pressure, (0.002 + 0.0005) / 0.004, atol=1e-3)
    pts = _to_object(reading.contact_points.astype(np.float64))
    np.testing.assert_allclose(pts[:, 0], 0.014, atol=1e-3)
    assert np.all(np.abs(pts[:, 1:]) <= HALF + 1e-3)   # under the pad


def test_lifted_pad_gives_nothing(box):
    reading = _press_box_face(box, depth=-0.005)
    assert reading.n_contacts == 0
    assert np.all(reading.pressure == 0.0)
    assert np.all(reading.points_world == 0.0)


def test_pressure_ramp_matches_model(box):
    for depth, expected in [(-0.002, 0.0), (-0.001, 0.25), (0.0, 0.5), (0.001, 0.75), (0.002, 1.0), (0.004, 1.0)]:
        reading = _press_box_face(box, depth=depth, threshold=0.0)
        np.testing.assert_allclose(reading.pressure, expected, atol=2e-3, err_msg=f"depth {depth}")


@pytest.mark.parametrize("resolution", [1, 2, 4, 8, 16, 32])
def test_contacts_scale_with_resolution(box, resolution):
    reading = _press_box_face(box, depth=0.0003, resolution=resolution, n_pads=3)
    assert reading.pressure.shape == (3, resolution, resolution)
    assert reading.n_contacts == 3 * resolution ** 2


def test_contacts_drop_as_threshold_rises(box):
    """A tilted pad: penetration varies across it, so a higher threshold keeps fewer taxels."""
    spec, samples = box
    tilt = 0.15   # rad about the pad's y axis
    pose = _pad_on([0.014, 0.0, 0.0], [-1.0, 0.0, 0.0])
    rot = np.eye(4)
    rot[:3, :3] = pose_to_matrix(np.r_[0, 0, 0, quat_from_axis_angle(np.array([0, 1.0, 0]), tilt)])[:3, :3]
    pose = pose @ rot
    counts = []
    for thr in (0.0, 0.2, 0.4, 0.6, 0.8, 0.95):
        sensor = TactileSensor(TactileConfig(resolution=16, threshold=thr), np.full((1, 2), HALF))
        reading = sensor.measure(pose[None], OBJECT_POSE, samples, spec.radius)
        counts.append(reading.n_contacts)
        assert np.all(reading.pressure.reshape(-1)[reading.contact_mask] > thr)
    assert all(a >= b for a, b in zip(counts, counts[1:])), counts
    assert counts[0] > counts[-1] + 50, counts
    # analytic check: penetration of each taxel below the face plane
    taxels = (pose @ np.c_[tactile.taxel_grid(np.full((1, 2), HALF), 16)[0], np.ones(256)].T).T[:, :3]
    d = _to_object(taxels)[:, 0] - 0.014
    expected = np.clip((0.002 - d) / 0.004, 0, 1)
    np.testing.assert_allclose(reading.pressure.reshape(-1), expected, atol=5e-3)


def test_curved_surface_contacts_on_the_can():
    spec = load_object("tomato_soup_can")   # radius 33 mm about z
    samples = object_samples(spec)
    pose = _pad_on([0.033 - 0.0005, 0.0, 0.0], [-1.0, 0.0, 0.0])
    sensor = TactileSensor(TactileConfig(resolution=16, threshold=0.4), np.full((1, 2), HALF))
    reading = sensor.measure(pose[None], OBJECT_POSE, samples, spec.radius)
    assert 0 < reading.n_contacts < 256       # a flat pad touches a cylinder along a band
    pts = _to_object(reading.contact_points.astype(np.float64))
    np.testing.assert_allclose(np.linalg.norm(pts[:, :2], axis=1), 0.033, atol=1e-3)
    # analytic: signed distance of each taxel to the cylinder (|z| is far from the lids)
    taxels = _to_object((pose @ np.c_[sensor.taxels_local[0], np.ones(256)].T).T[:, :3])
    d = np.linalg.norm(taxels[:, :2], axis=1) - 0.033
    np.testing.assert_allclose(reading.pressure.reshape(-1), np.clip((0.002 - d) / 0.004, 0, 1), atol=0.03)


def test_pad_over_an_edge_touches_only_the_covered_half(box):
    spec, samples = box
    pose = _pad_on([0.014 - 0.0005, 0.0425, 0.0], [-1.0, 0.0, 0.0])   # centred on the y = 42.5 mm edge
    sensor = TactileSensor(TactileConfig(resolution=20), np.full((1, 2), HALF))
    reading = sensor.measure(pose[None], OBJECT_POSE, samples, spec.radius)
    taxels = (pose @ np.c_[sensor.taxels_local[0], np.ones(400)].T).T[:, :3]
    y = _to_object(taxels)[:, 1]
    assert np.all(reading.contact_mask[y < 0.0415])
    assert not np.any(reading.contact_mask[y > 0.0425 + 0.004])
    assert np.all(np.abs(_to_object(reading.contact_points.astype(np.float64))[:, 0] - 0.014) < 1e-3)


def test_far_pads_are_skipped_and_zero(box):
    spec, _ = box
    fresh = dataclasses.replace(object_samples(spec))     # a samples object no sensor has seen
    far = _pad_on([0.5, 0.0, 0.0], [-1.0, 0.0, 0.0])
    near = _pad_on([0.014 - 0.0005, 0.0, 0.0], [-1.0, 0.0, 0.0])
    sensor = TactileSensor(TactileConfig(), np.full((4, 2), HALF))
    reading = sensor.measure(np.stack([far] * 4), OBJECT_POSE, fresh, spec.radius)
    assert reading.n_contacts == 0 and not reading.pressure.any()
    assert fresh not in tactile_field._FIELDS      # nothing was looked up: far pads cost no query
    mixed = sensor.measure(np.stack([far, near, far, near]), OBJECT_POSE, fresh, spec.radius)
    assert not mixed.pressure[[0, 2]].any() and np.all(mixed.pressure[[1, 3]] > 0.5)
    assert mixed.n_contacts == 2 * 64


def test_results_do_not_depend_on_query_history(box):
    """The lazily filled lookup grid gives the same answer whatever was queried before."""
    spec, samples = box
    poses = np.stack([_pad_on([0.014 - 0.0003, 0.01, 0.005], [-1.0, 0.0, 0.0], spin=0.4),
                      _pad_on([0.0, 0.0425 - 0.0004, 0.01], [0.0, -1.0, 0.0])])
    sensor = TactileSensor(TactileConfig(resolution=12), np.full((2, 2), HALF))
    warm = sensor.measure(poses, OBJECT_POSE, samples, spec.radius)
    cold = sensor.measure(poses, OBJECT_POSE, dataclasses.replace(samples), spec.radius)
    np.testing.assert_array_equal(warm.pressure, cold.pressure)
    np.testing.assert_array_equal(warm.points_world, cold.points_world)
    assert warm.n_contacts == 2 * 144


@pytest.mark.parametrize("kwargs, match", [
    ({"resolution": 0}, "resolution must be an integer in \\[1, 32\\], got 0"),
    ({"resolution": 33}, "resolution must be an integer in \\[1, 32\\], got 33"),
    ({"resolution": 2.5}, "resolution"),
    ({"resolution": True}, "resolution"),
    ({"threshold": -0.1}, "threshold must be a pressure in \\[0, 1\\), got -0.1"),
    ({"threshold": 1.0}, "threshold"),
    ({"sensing_distance": 0.0}, "sensing_distance must be a positive distance"),
    ({"sensing_distance": float("nan")}, "sensing_distance"),
])
def test_invalid_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TactileConfig(**kwargs)


def test_invalid_inputs(box):
    spec, samples = box
    with pytest.raises(ValueError, match="pad_half_sizes must have shape \\(P, 2\\)"):
        TactileSensor(TactileConfig(), np.zeros(3))
    with pytest.raises(ValueError, match="positive finite"):
        TactileSensor(TactileConfig(), np.array([[0.01, 0.0]]))
    sensor = TactileSensor(TactileConfig(), np.full((2, 2), HALF))
    with pytest.raises(ValueError, match="pad_poses_world must be finite with shape \\(2, 4, 4\\)"):
        sensor.measure(np.tile(np.eye(4), (3, 1, 1)), OBJECT_POSE, samples, spec.radius)
    with pytest.raises(ValueError, match="object_pose_world must be a finite \\(7,\\) pose"):
        sensor.measure(np.tile(np.eye(4), (2, 1, 1)), np.zeros(6), samples, spec.radius)
