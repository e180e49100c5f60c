"""Normalisation and voxelisation: numpy and torch paths agree, round trips, config validation."""

import numpy as np
import pytest
import torch

from vihope.voxels import (DEFAULT_EXTENT, VoxelConfig, fraction_outside, masked_cloud_stats, normalize_cloud,
                           voxel_centers, voxelize, voxelize_torch, voxels_to_points)


def test_normalize_cloud_centres_and_scales():
    pts = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, -3.0, 0.0]]) + [0.1, 0.2, 0.3]
    n, mu, sigma = normalize_cloud(pts)
    np.testing.assert_allclose(mu, [0.1, 0.2, 0.3])
    assert sigma == pytest.approx(3.0)
    assert np.linalg.norm(n, axis=1).max() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="empty"):
        normalize_cloud(np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        normalize_cloud(np.zeros((4, 2)))


def test_voxelize_cells_and_dropping():
    grid = voxelize(np.array([[0.0, 0.0, 0.0], [-0.99, 0.99, 0.0], [1.2, 0.0, 0.0]]), resolution=8, extent=1.0)
    assert grid.shape == (8, 8, 8) and grid.dtype == bool
    assert grid[4, 4, 4] and grid[0, 7, 4]
    assert grid.sum() == 2                          # the point at x = 1.2 lies outside the grid


def test_voxel_round_trip_through_centres():
    rng = np.random.default_rng(0)
    grid = rng.random((16, 16, 16)) < 0.1
    mu, sigma = np.array([0.1, -0.2, 0.5]), 0.07
    pts = voxels_to_points(grid, mu, sigma, extent=1.5)
    assert pts.shape == (grid.sum(), 3)
    back = voxelize((pts - mu) / sigma, resolution=16, extent=1.5)
    np.testing.assert_array_equal(back, grid)
    c = voxel_centers(16, 1.5)
    assert c.shape == (16, 16, 16, 3)
    np.testing.assert_allclose(c[0, 0, 0], [-1.5 + 1.5 / 16] * 3)


def test_torch_voxelize_matches_numpy_with_mask():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-2, 2, size=(3, 500, 3)).astype(np.float32)
    valid = rng.random((3, 500)) < 0.7
    out = voxelize_torch(torch.from_numpy(pts), torch.from_numpy(valid), 32, DEFAULT_EXTENT).bool().numpy()
    for i in range(3):
        np.testing.assert_array_equal(out[i], voxelize(pts[i][valid[i]], 32, DEFAULT_EXTENT))


def test_masked_cloud_stats_matches_numpy():
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(2, 50, 3)).astype(np.float32)
    valid = np.zeros((2, 50), bool)
    valid[0, :30] = True
    valid[1, 10:] = True
    mu, sigma = masked_cloud_stats(torch.from_numpy(pts), torch.from_numpy(valid))
    for i in range(2):
        _, m, s = normalize_cloud(pts[i][valid[i]])
        np.testing.assert_allclose(mu[i].numpy(), m, atol=1e-5)
        assert float(sigma[i]) == pytest.approx(s, rel=1e-5)


def test_fraction_outside():
    assert fraction_outside(np.array([[0.0, 0, 0], [1.6, 0, 0], [0, -2.0, 0], [0.5, 0.5, 0.5]]), 1.5) == 0.5
    assert fraction_outside(np.zeros((0, 3))) == 0.0


@pytest.mark.parametrize("kwargs, match", [({"resolution": 4}, "resolution"), ({"extent": 0.0}, "extent"),
                                           ({"resolution": 32.0}, "resolution")])
def test_voxel_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        VoxelConfig(**kwargs)
