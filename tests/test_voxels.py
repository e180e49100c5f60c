"""Normalisation and voxelisation: numpy and torch paths agree, round trips, config validation."""

import numpy as np
import pytest
import torch

from vihope.models import ModelConfig
from vihope.models.inputs import partial_cloud
from vihope.voxels import (DEFAULT_EXTENT, DEFAULT_OUTLIER_RADIUS, VoxelConfig, fraction_outside, gate_outliers,
                           masked_cloud_stats, normalize_cloud, voxel_centers, voxelize, voxelize_torch,
                           voxels_to_points)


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
                                           ({"resolution": 32.0}, "resolution"),
                                           ({"outlier_radius": -0.1}, "outlier_radius"),
                                           ({"outlier_radius": True}, "outlier_radius"),
                                           ({"outlier_radius": "0.25"}, "outlier_radius")])
def test_voxel_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        VoxelConfig(**kwargs)


def _object_and_background(rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """``(points (2, 40, 3), valid (2, 40))``: 30 points on a 10 cm patch 0.4 m away, then (cloud 0)
    five background points 0.45 m behind it and five padding rows; cloud 1 has only the padding."""
    obj = rng.uniform(-0.05, 0.05, size=(30, 3)) + [0.0, 0.0, 0.4]
    background = rng.uniform(-0.05, 0.05, size=(5, 3)) + [0.0, 0.0, 0.85]
    points = np.zeros((2, 40, 3))
    points[0, :35] = np.concatenate([obj, background])
    points[1, :30] = obj
    valid = torch.zeros(2, 40, dtype=torch.bool)
    valid[0, :35] = True
    valid[1, :30] = True
    return torch.tensor(points, dtype=torch.float32), valid


def test_gate_outliers_drops_only_the_far_points():
    points, valid = _object_and_background(np.random.default_rng(0))
    kept = gate_outliers(points, valid, 0.25)
    assert kept[0, :30].all() and not kept[0, 30:].any()          # the background points go, nothing else
    assert torch.equal(kept[1], valid[1])                          # a clean cloud is untouched
    assert torch.equal(gate_outliers(points, valid, 0.0), valid)   # 0 keeps every point
    empty = torch.zeros_like(valid)
    assert not gate_outliers(points, empty, 0.25).any()            # no valid point: none kept, no NaN trouble
    with pytest.raises(ValueError, match="valid"):
        gate_outliers(points, valid[:, :5], 0.25)


def test_partial_cloud_normalises_without_the_background_but_keeps_tactile():
    points, valid = _object_and_background(np.random.default_rng(1))
    tactile = torch.tensor([[[0.0, 0.0, 0.45]], [[0.0, 0.0, 0.45]]])    # a contact on the patch's far side
    batch = {"depth_points": points, "depth_count": valid.sum(1), "tactile_points": tactile,
             "tactile_count": torch.tensor([1, 1])}
    gated, plain = partial_cloud(batch), partial_cloud(batch, outlier_radius=0.0)
    assert DEFAULT_OUTLIER_RADIUS == VoxelConfig().outlier_radius
    assert int(gated.count[0]) == 31 and int(plain.count[0]) == 36
    assert torch.allclose(gated.mu[0], gated.mu[1]) and torch.allclose(gated.sigma[0], gated.sigma[1])
    assert float(plain.sigma[0]) > 2 * float(gated.sigma[0])       # the background had set sigma^p
    far_contact = partial_cloud({**batch, "tactile_points": tactile + torch.tensor([0.0, 0.0, 0.5])})
    assert bool(far_contact.valid[0, -1]) and bool(far_contact.is_tactile[0, -1])   # contacts are never gated


def test_configs_written_before_the_gate_load_with_it():
    old = ModelConfig().to_dict()
    del old["voxel"]["outlier_radius"]
    assert ModelConfig.from_dict(old).voxel.outlier_radius == DEFAULT_OUTLIER_RADIUS


def test_object_diameters_of_a_box_and_a_flat_square():
    from vihope.data.library import ObjectLibrary
    from vihope.symmetry import Symmetry
    corners = np.array([[x, y, z] for x in (0.0, 0.1) for y in (0.0, 0.2) for z in (0.0, 0.05)])
    inner = np.random.default_rng(0).uniform([0, 0, 0], [0.1, 0.2, 0.05], size=(50, 3))
    square = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.1, 0.1, 0.0]])
    objs = [{"surface_points": corners, "interior_points": inner, "model_points": corners},
            {"surface_points": square, "interior_points": square, "model_points": square}]
    lib = ObjectLibrary.from_arrays(["box", "square"], (Symmetry(), Symmetry()), objs)
    np.testing.assert_allclose(lib.diameters(), [np.sqrt(0.1**2 + 0.2**2 + 0.05**2), np.sqrt(0.02)], rtol=1e-6)
