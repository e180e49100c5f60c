"""The surface-orientation feature of ViHOPE's pose heads: normals from image neighbours, the feature, the switch."""

import numpy as np
import pytest
import torch

from vihope.checkpoint import load_model, model_payload, save_checkpoint
from vihope.data.synthetic import render_frame, synthetic_objects
from vihope.estimator import ViHOPE
from vihope.geometry import backproject_depth
from vihope.models import ModelConfig, build_model
from vihope.models.inputs import partial_cloud
from vihope.models.surface_features import (NORMAL_DEPTH_JUMP, NORMAL_DIRECTIONS, NORMAL_RADIUS, fibonacci_directions,
                                            surface_feature, surface_feature_dim, surface_normals)
from vihope.preprocess import PreprocessConfig, crop_box_from_mask

PC = PreprocessConfig(crop_size=32, max_depth_points=256, max_tactile_points=64)
K64 = np.array([[115.2, 0.0, 31.5], [0.0, 115.2, 31.5], [0.0, 0.0, 1.0]])


def _plane_depth(normal: np.ndarray, offset: float, mask: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Depth image (m) of the plane ``normal . p = offset`` where ``mask`` is set."""
    v, u = np.mgrid[0:mask.shape[0], 0:mask.shape[1]]
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(mask.shape)], axis=-1)
    return np.where(mask, offset / (rays @ normal), 0.0).astype(np.float32)


def _normals(points: np.ndarray, mask: np.ndarray, K: np.ndarray):
    P = torch.from_numpy(points)[None]
    box = torch.from_numpy(crop_box_from_mask(mask, 0.1))[None]
    n, ok = surface_normals(P, torch.ones(P.shape[:2], dtype=torch.bool), torch.from_numpy(K)[None], box)
    return n[0].double().numpy(), ok[0].numpy()


def test_normals_of_a_tilted_plane_face_the_camera():
    K = np.array([[150.0, 0.0, 63.5], [0.0, 150.0, 63.5], [0.0, 0.0, 1.0]])
    mask = np.zeros((128, 128), bool)
    mask[40:90, 30:100] = True
    normal = np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0])    # toward the camera
    pts = backproject_depth(_plane_depth(normal, -0.4, mask, K), K, mask)
    n, ok = _normals(pts, mask, K)
    assert ok.all()
    np.testing.assert_allclose(n, np.broadcast_to(normal, n.shape), atol=1e-3)
    # every second point (a subsampled cloud) still finds neighbours within the window
    n2, ok2 = _normals(pts[::2], mask, K)
    assert ok2.all()
    np.testing.assert_allclose(n2, np.broadcast_to(normal, n2.shape), atol=1e-3)


def test_normals_leave_out_neighbours_across_a_depth_edge():
    # a plane facing the camera, its right part 5 cm further away: near the edge the fit must not mix them
    K = np.array([[150.0, 0.0, 63.5], [0.0, 150.0, 63.5], [0.0, 0.0, 1.0]])
    mask = np.zeros((128, 128), bool)
    mask[40:90, 30:100] = True
    depth = np.where(mask, 0.4, 0.0).astype(np.float32)
    depth[:, 65:] = np.where(mask[:, 65:], 0.45, 0.0)
    n, ok = _normals(backproject_depth(depth, K, mask), mask, K)
    assert ok.all()
    np.testing.assert_allclose(n, np.broadcast_to([0.0, 0.0, -1.0], n.shape), atol=1e-3)
    # a lone point has no plane to fit
    lone = np.zeros((128, 128), bool)
    lone[60, 60] = True
    _, ok_lone = _normals(backproject_depth(np.where(lone, 0.4, 0.0).astype(np.float32), K, lone), lone, K)
    assert not ok_lone.any()


def test_normals_match_a_direct_plane_fit_on_rendered_frames():
    # a batch of two rendered frames (padded rows included) against a brute-force fit per point: the
    # neighbours are the visible points within NORMAL_RADIUS pixels and NORMAL_DEPTH_JUMP of its depth
    est = ViHOPE(build_model(ModelConfig(), seed=0).eval(), ModelConfig(), PC)
    batch = est._batch([_frame(0), _frame(2)])
    cloud = partial_cloud(batch)
    visible = cloud.valid & ~cloud.is_tactile
    normals, ok = surface_normals(cloud.points, visible, batch["K"], batch["crop_box"])
    for b in range(2):
        pts = cloud.points[b].double().numpy()
        vis = visible[b].numpy()
        K = batch["K"][b].double().numpy()
        u = np.round(K[0, 0] * pts[:, 0] / pts[:, 2] + K[0, 2])
        v = np.round(K[1, 1] * pts[:, 1] / pts[:, 2] + K[1, 2])
        fitted = 0
        for i in np.flatnonzero(vis):
            near = (vis & (np.abs(u - u[i]) <= NORMAL_RADIUS) & (np.abs(v - v[i]) <= NORMAL_RADIUS)
                    & (np.abs(pts[:, 2] - pts[i, 2]) < NORMAL_DEPTH_JUMP))
            local = pts[near] - pts[i]
            design = np.column_stack([local[:, 0], local[:, 1], np.ones(len(local))])
            if len(local) < 3 or np.linalg.matrix_rank(design, tol=1e-9) < 3:
                assert not ok[b, i]
                continue
            (a, c, _), *_ = np.linalg.lstsq(design, local[:, 2], rcond=None)
            expected = np.array([a, c, -1.0]) / np.linalg.norm([a, c, -1.0])
            assert ok[b, i]
            np.testing.assert_allclose(normals[b, i].double().numpy(), expected, atol=2e-3)
            fitted += 1
        assert fitted > 0.9 * vis.sum()
        assert not ok[b][~visible[b]].any()


def test_fibonacci_directions_are_unit_and_spread():
    d = fibonacci_directions(NORMAL_DIRECTIONS).double()
    np.testing.assert_allclose(d.norm(dim=1).numpy(), 1.0, atol=1e-6)
    cos = d @ d.T - 2 * torch.eye(len(d), dtype=d.dtype)
    assert float(cos.max()) < np.cos(np.radians(20))        # no two within 20 deg


def _frame(pose_seed: int = 0):
    rng = np.random.default_rng(pose_seed)
    q = rng.normal(size=4)
    pose = np.concatenate([[0.0, 0.01, 0.4], q / np.linalg.norm(q)])
    return render_frame(synthetic_objects()[2], pose, K64, 64, np.random.default_rng(0), 0.2)[0]


def test_feature_terms_on_a_rendered_object():
    est = ViHOPE(build_model(ModelConfig(), seed=0).eval(), ModelConfig(), PC)
    batch = est._batch([_frame(0), _frame(1)])
    cloud = partial_cloud(batch)
    feat = surface_feature(batch, cloud, cells=2)
    assert feat.shape == (2, surface_feature_dim(2)) and torch.isfinite(feat).all()
    assert surface_feature_dim(-1) == 0 and surface_feature_dim(0) == NORMAL_DIRECTIONS + 22
    hist, tensor = feat[:, :NORMAL_DIRECTIONS], feat[:, NORMAL_DIRECTIONS:NORMAL_DIRECTIONS + 6]
    torch.testing.assert_close(hist.sum(dim=1), torch.ones(2))           # a distribution over directions
    torch.testing.assert_close(tensor[:, [0, 3, 5]].sum(dim=1), torch.ones(2))   # trace E[n n^T] = 1
    # two poses of one object, two surface orientations
    assert (hist[0] - hist[1]).abs().sum() > 0.1
    # touch alone (no depth point): zeros, no NaN
    no_depth = {**batch, "depth_count": torch.zeros_like(batch["depth_count"])}
    empty = surface_feature(no_depth, partial_cloud(no_depth), cells=2)
    assert torch.equal(empty, torch.zeros_like(empty))
    with pytest.raises(ValueError, match="batch key 'crop_box'"):
        surface_feature({k: v for k, v in batch.items() if k != "crop_box"}, cloud)
    with pytest.raises(ValueError, match="cells >= 0"):
        surface_feature(batch, cloud, cells=-1)


def test_cloud_moments_match_a_direct_computation():
    # the feature's moment columns against numpy on the visible depth points of two rendered frames
    est = ViHOPE(build_model(ModelConfig(), seed=0).eval(), ModelConfig(), PC)
    batch = est._batch([_frame(0), _frame(3)])
    cloud = partial_cloud(batch)
    feat = surface_feature(batch, cloud, cells=0).double().numpy()
    visible = (cloud.valid & ~cloud.is_tactile).numpy()
    x_all = cloud.normalized().double().numpy()
    upper2 = [(i, j) for i in range(3) for j in range(i, 3)]
    upper3 = [(i, j, k) for i in range(3) for j in range(i, 3) for k in range(j, 3)]
    start = NORMAL_DIRECTIONS + 6
    for b in range(2):
        x = x_all[b][visible[b]]
        c = x - x.mean(axis=0)
        second = [np.mean(c[:, i] * c[:, j]) for i, j in upper2]
        third = [np.mean(c[:, i] * c[:, j] * c[:, k]) for i, j, k in upper3]
        np.testing.assert_allclose(feat[b, start:start + 6], second, atol=1e-6)
        np.testing.assert_allclose(feat[b, start + 6:start + 16], third, atol=1e-6)


def test_network_reads_the_surface_as_metric_columns_and_round_trips(tmp_path):
    plain = build_model(ModelConfig(), seed=0)
    config = ModelConfig(surface_grid=1, color_grid=2)
    model = build_model(config, seed=0).eval()
    extra = surface_feature_dim(1)
    assert model.heads.in_dim == plain.heads.in_dim + extra + 32
    lo, hi = model.head_geometry_columns
    assert (lo, hi) == (plain.head_geometry_columns[0], plain.head_geometry_columns[1] + extra)
    est = ViHOPE(model, config, PC)
    frames = [_frame(0), _frame(1)]
    batch = est._batch(frames)
    with torch.no_grad():
        enc = model.encode_inputs(batch)
        features = model.head_features(model.complete(enc["latent_partial"], enc["image_feature"]), enc)
    torch.testing.assert_close(features[:, lo + 4:hi], enc["surface"])
    torch.testing.assert_close(features[:, -32:], enc["color_grid"])
    save_checkpoint(tmp_path / "sf.pt", model_payload(model, config, PC, {"object_names": ["flat_box"], "symmetries": [{}]}))
    loaded, loaded_config, _, _ = load_model(tmp_path / "sf.pt")
    assert loaded_config.surface_grid == 1
    for a, b in zip(est.estimate_batch(frames), ViHOPE(loaded, loaded_config, PC).estimate_batch(frames)):
        np.testing.assert_allclose(a.quaternion, b.quaternion, atol=1e-6)
        np.testing.assert_allclose(a.position, b.position, atol=1e-7)


@pytest.mark.parametrize("kw, match", [({"surface_grid": -2}, "surface_grid must be an integer in"),
                                       ({"surface_grid": 9}, "surface_grid must be an integer in"),
                                       ({"surface_grid": True}, "surface_grid must be an integer in"),
                                       ({"surface_grid": 0, "kind": "vita"}, "needs kind 'vihope'"),
                                       ({"surface_grid": 0, "no_point_cloud": True}, "with depth points")])
def test_config_refuses_bad_surface_grids(kw, match):
    with pytest.raises(ValueError, match=match):
        ModelConfig(**kw)
