"""The compiled (numba) tactile path reads what the numpy path reads, and its switches."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vihope.geometry import pose_to_matrix, quat_from_axis_angle
from vihope_env import tactile_kernel
from vihope_env.objects import load_object, object_samples
from vihope_env.tactile import TactileConfig, TactileSensor

pytestmark = pytest.mark.skipif(not tactile_kernel.AVAILABLE, reason="numba not importable")


def _pads_near_surface(samples, n_pads: int, rng: np.random.Generator, t_wo: np.ndarray) -> np.ndarray:
    """World poses (n_pads, 4, 4) of pads facing into the object at random surface points, from 3 mm
    inside to 3 mm outside, spun at random (edges and corners included)."""
    pads = np.tile(np.eye(4), (n_pads, 1, 1))
    for k, i in enumerate(rng.choice(len(samples.surface_points), n_pads)):
        z = -samples.surface_normals[i]
        x = np.cross(z, [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0])
        x /= np.linalg.norm(x)
        a = rng.uniform(0, 2 * np.pi)
        x = np.cos(a) * x + np.sin(a) * np.cross(z, x)
        pads[k, :3, :3] = np.column_stack([x, np.cross(z, x), z])
        pads[k, :3, 3] = samples.surface_points[i] + rng.uniform(-0.003, 0.003) * z
    return t_wo @ pads


@pytest.mark.parametrize("name", ["gelatin_box", "tomato_soup_can", "adjustable_wrench"])
@pytest.mark.parametrize("resolution", [4, 8, 32])
def test_compiled_path_reads_like_numpy(name, resolution):
    spec = load_object(name)
    samples = object_samples(spec)
    rng = np.random.default_rng(resolution)
    pose = np.concatenate([[0.05, -0.1, 0.4], quat_from_axis_angle(np.array([0.2, -1.0, 0.5]), 1.3)])
    t_wo = pose_to_matrix(pose)
    cfg = TactileConfig(resolution=resolution)
    fast = TactileSensor(cfg, np.full((12, 2), 0.01), compiled=True)
    ref = TactileSensor(cfg, np.full((12, 2), 0.01), compiled=False)
    contacts = 0
    for _ in range(4):
        pads = _pads_near_surface(samples, 12, rng, t_wo)
        pads[0, :3, 3] += 1.0          # one pad far away: skipped, zeros
        a = fast.measure(pads, pose, samples, spec.radius)
        b = ref.measure(pads, pose, samples, spec.radius)
        np.testing.assert_array_equal(a.contact_mask, b.contact_mask)
        np.testing.assert_allclose(a.pressure, b.pressure, atol=1e-6)
        np.testing.assert_allclose(a.points_world, b.points_world, atol=1e-7)
        assert not a.pressure[0].any()
        contacts += a.n_contacts
    assert contacts > 0


def test_compiled_path_does_not_depend_on_query_history():
    spec = load_object("mustard_bottle")
    rng = np.random.default_rng(5)
    pose = np.array([0.0, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0])
    sensor = TactileSensor(TactileConfig(resolution=8), np.full((12, 2), 0.01), compiled=True)
    pads = [_pads_near_surface(object_samples(spec), 12, rng, np.eye(4)) for _ in range(3)]
    fresh = dataclasses.replace(object_samples(spec))          # a new grid, filled in another order
    first = [sensor.measure(p, pose, object_samples(spec), spec.radius) for p in pads]
    again = [sensor.measure(p, pose, fresh, spec.radius) for p in reversed(pads)][::-1]
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a.pressure, b.pressure)
        np.testing.assert_array_equal(a.points_world, b.points_world)


def test_switches(monkeypatch):
    monkeypatch.setenv("VIHOPE_ENV_NUMBA", "0")
    assert not tactile_kernel.enabled_by_default()
    assert not TactileSensor(TactileConfig(), np.full((2, 2), 0.01)).compiled
    monkeypatch.setenv("VIHOPE_ENV_NUMBA", "1")
    assert TactileSensor(TactileConfig(), np.full((2, 2), 0.01)).compiled
    monkeypatch.setattr(tactile_kernel, "AVAILABLE", False)
    with pytest.raises(ValueError, match="compiled=True needs numba"):
        TactileSensor(TactileConfig(), np.full((2, 2), 0.01), compiled=True)
