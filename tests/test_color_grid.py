"""The colour layout feature of ViHOPE's pose heads: binning, colour lookup, the network switch, checkpoints."""

import numpy as np
import pytest
import torch

from vihope.checkpoint import load_model, model_payload, save_checkpoint
from vihope.data.synthetic import render_frame, synthetic_objects
from vihope.estimator import ViHOPE
from vihope.models import ModelConfig, build_model
from vihope.models.color_grid import binned_colors, color_grid_dim, color_grid_feature, point_colors
from vihope.models.inputs import image_tensor, partial_cloud
from vihope.preprocess import PreprocessConfig

PC = PreprocessConfig(crop_size=32, max_depth_points=256, max_tactile_points=64)
K = np.array([[115.2, 0.0, 31.5], [0.0, 115.2, 31.5], [0.0, 0.0, 1.0]])


def test_binned_colors_means_and_fractions_by_hand():
    # G = 2 over [-1, 1]^3: cell index (i * 2 + j) * 2 + k, bins split at 0
    pts = torch.tensor([[[-0.5, -0.5, -0.5], [-0.2, -0.9, -0.1], [0.5, 0.5, 0.5], [0.9, -0.5, 0.5], [0.3, 0.3, 0.3]]])
    cols = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [2.0, 2.0, 2.0], [9.0, 9.0, 9.0]]])
    valid = torch.tensor([[True, True, True, True, False]])      # the last point is padding
    out = binned_colors(pts, valid, cols, cells=2, extent=1.0).reshape(8, 4)
    np.testing.assert_allclose(out[0].numpy(), [0.5, 0.5, 0.0, 0.5])   # two points in cell (0, 0, 0)
    np.testing.assert_allclose(out[7].numpy(), [0.0, 0.0, 1.0, 0.25])  # (1, 1, 1)
    np.testing.assert_allclose(out[5].numpy(), [2.0, 2.0, 2.0, 0.25])  # (1, 0, 1)
    assert out[[1, 2, 3, 4, 6]].abs().sum() == 0                       # empty cells are zeros
    # a point outside the grid goes to the border cell
    far = binned_colors(torch.tensor([[[5.0, 5.0, 5.0]]]), torch.tensor([[True]]), cols[:, :1], 2, 1.0)
    assert far.reshape(8, 4)[7, 3] == 1.0
    assert color_grid_dim(4) == 256 and color_grid_dim(0) == 0
    # no visible point (a frame seen by touch alone): all zeros, no NaN
    none = binned_colors(pts, torch.zeros_like(valid), cols, cells=2, extent=1.0)
    assert torch.equal(none, torch.zeros_like(none))
    with pytest.raises(ValueError, match="cells >= 1"):
        binned_colors(pts, valid, cols, cells=0, extent=1.0)


def test_point_colors_reads_the_pixel_each_point_projects_to():
    # a 32 x 32 crop at (10, 10)-(42, 42) of the image: left half red, right half blue
    crop = torch.zeros(1, 3, 32, 32)
    crop[0, 0, :, :16] = 1.0
    crop[0, 2, :, 16:] = 1.0
    k = torch.tensor([[[100.0, 0.0, 26.0], [0.0, 100.0, 26.0], [0.0, 0.0, 1.0]]])
    box = torch.tensor([[10, 10, 42, 42]])
    # pixel u = 100 x / z + 26: x = -0.04 at z = 0.5 -> u = 18 (crop column 8, red); x = +0.04 -> u = 34 (column 24, blue)
    pts = torch.tensor([[[-0.04, 0.0, 0.5], [0.04, 0.01, 0.5], [1.0, 0.0, 0.5]]])
    out = point_colors(pts, crop, k, box)[0]
    np.testing.assert_allclose(out[0].numpy(), [1.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(out[1].numpy(), [0.0, 0.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(out[2].numpy(), [0.0, 0.0, 1.0], atol=1e-6)   # outside: the border pixel


def test_point_colors_match_grid_sample_at_the_crop_coordinates():
    # the compiled lookup against the tensor formulation it replaced (ViTa-style still samples this way):
    # grid_sample, bilinear, border padding, at project_to_crop's coordinates; points inside and outside
    from torch.nn import functional as F

    from vihope.models.point_fusion import project_to_crop

    g = torch.Generator().manual_seed(4)
    image = torch.rand(2, 3, 32, 32, generator=g)
    k = torch.tensor([[100.0, 0.0, 26.0], [0.0, 100.0, 26.0], [0.0, 0.0, 1.0]]).expand(2, 3, 3)
    box = torch.tensor([[10, 10, 42, 42], [5, 8, 45, 48]])
    pts = torch.cat([torch.rand(2, 200, 2, generator=g) * 0.16 - 0.08, torch.rand(2, 200, 1, generator=g) * 0.2 + 0.4],
                    dim=2)
    reference = F.grid_sample(image, project_to_crop(pts, k, box)[:, :, None, :], mode="bilinear",
                              padding_mode="border", align_corners=False)[..., 0].transpose(1, 2)
    torch.testing.assert_close(point_colors(pts, image, k, box), reference, atol=1e-5, rtol=0)


def _frame(pose_seed: int = 0):
    rng = np.random.default_rng(pose_seed)
    q = rng.normal(size=4)
    pose = np.concatenate([[0.0, 0.01, 0.4], q / np.linalg.norm(q)])
    return render_frame(synthetic_objects()[2], pose, K, 64, np.random.default_rng(0), 0.2)[0]


def test_feature_leaves_out_tactile_points_and_sees_the_colours():
    model = build_model(ModelConfig(color_grid=3), seed=0).eval()
    est = ViHOPE(model, model.config, PC)
    frame = _frame()
    batch = est._batch([frame])
    cloud = partial_cloud(batch)
    feat = color_grid_feature(batch, cloud, 3).reshape(27, 4)
    # the fractions count the depth points alone, binned in the normalised frame of the whole cloud
    nd, nt = int(batch["depth_count"][0]), int(batch["tactile_count"][0])
    assert nd > 50 and nt > 0
    depth = ((batch["depth_points"][0, :nd] - cloud.mu[0]) / cloud.sigma[0]).numpy()
    ijk = np.clip(np.floor((depth + 1.0) * 1.5).astype(int), 0, 2)
    counts = np.bincount((ijk[:, 0] * 3 + ijk[:, 1]) * 3 + ijk[:, 2], minlength=27)
    np.testing.assert_allclose(feat[:, 3].numpy(), counts / nd, atol=1e-6)
    # a recoloured crop changes the cell colours, not the fractions
    red = {**batch, "rgb_crop": torch.zeros_like(batch["rgb_crop"]) + torch.tensor([255, 0, 0], dtype=torch.uint8)}
    feat_red = color_grid_feature(red, partial_cloud(red), 3).reshape(27, 4)
    torch.testing.assert_close(feat_red[:, 3], feat[:, 3])
    filled = feat_red[:, 3] > 0
    expected = image_tensor(red["rgb_crop"][:, :1, :1])[0, :, 0, 0]
    torch.testing.assert_close(feat_red[filled, :3], expected.expand(int(filled.sum()), 3))
    with pytest.raises(ValueError, match="batch key 'K'"):
        color_grid_feature({k: v for k, v in batch.items() if k != "K"}, cloud, 3)


def test_network_appends_the_grid_to_the_head_input_and_round_trips(tmp_path):
    plain = build_model(ModelConfig(), seed=0)
    config = ModelConfig(color_grid=2)
    model = build_model(config, seed=0).eval()
    assert model.heads.in_dim == plain.heads.in_dim + 32
    assert model.head_geometry_columns == plain.head_geometry_columns
    est = ViHOPE(model, config, PC)
    frames = [_frame(0), _frame(1)]
    batch = est._batch(frames)
    with torch.no_grad():
        enc = model.encode_inputs(batch)
        latent = model.complete(enc["latent_partial"], enc["image_feature"])
        features = model.head_features(latent, enc)
    torch.testing.assert_close(features[:, -32:], enc["color_grid"])
    # the heads read the colours: another crop colour moves the pose
    red = {**batch, "rgb_crop": torch.zeros_like(batch["rgb_crop"]) + torch.tensor([255, 0, 0], dtype=torch.uint8)}
    with torch.no_grad():
        enc_red = model.encode_inputs(red)
        moved = model.head_features(latent, {**enc, "color_grid": enc_red["color_grid"]})
        assert not torch.allclose(model.pose(latent, {**enc, "color_grid": enc_red["color_grid"]})[1],
                                  model.pose(latent, enc)[1])
    assert not torch.allclose(moved, features)
    save_checkpoint(tmp_path / "cg.pt", model_payload(model, config, PC, {"object_names": ["flat_box"], "symmetries": [{}]}))
    loaded, loaded_config, _, _ = load_model(tmp_path / "cg.pt")
    assert loaded_config.color_grid == 2
    again = ViHOPE(loaded, loaded_config, PC).estimate_batch(frames)
    for a, b in zip(est.estimate_batch(frames), again):
        np.testing.assert_allclose(a.quaternion, b.quaternion, atol=1e-6)
        np.testing.assert_allclose(a.position, b.position, atol=1e-7)


@pytest.mark.parametrize("kw, match", [({"color_grid": -1}, "color_grid must be an integer in"),
                                       ({"color_grid": 9}, "color_grid must be an integer in"),
                                       ({"color_grid": True}, "color_grid must be an integer in"),
                                       ({"color_grid": 4, "kind": "vita"}, "needs kind 'vihope'"),
                                       ({"color_grid": 4, "no_point_cloud": True}, "with depth points")])
def test_config_refuses_bad_grids(kw, match):
    with pytest.raises(ValueError, match=match):
        ModelConfig(**kw)
