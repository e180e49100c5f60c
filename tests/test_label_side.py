"""The mode chooser's label-side CNN: crops, targets, columns, the cross-fit, the CLI and the estimator path."""

import shutil
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from vihope.checkpoint import load_model
from vihope.data.dataset import VisuoTactileDataset
from vihope.data.manifest import OBJECTS_NAME, read_objects, write_objects
from vihope.data.synthetic import render_frame, synthetic_objects
from vihope.models import ModelConfig
from vihope.models.label_side import (LABEL_SIDE_COLUMNS, LabelSideNet, fused_crop_cnns, label_cosines,
                                      label_side_columns, label_side_crops)
from vihope.models.fusion import fuse_batchnorm
from vihope.models.mode_chooser import chooser_feature_dim
from vihope.train.chooser_fit import chooser_inputs, chooser_scores
from vihope.train.label_side_fit import cross_fit_label_side, label_side_data, label_side_inputs

K = torch.tensor([[[100.0, 0.0, 32.0], [0.0, 100.0, 32.0], [0.0, 0.0, 1.0]]])


def test_crops_mark_the_pixels_the_depth_points_project_to():
    points = torch.zeros(1, 4, 3)
    points[0, 0] = torch.tensor([0.0, 0.0, 0.5])          # the principal point: pixel (32, 32)
    points[0, 1] = torch.tensor([0.05, -0.05, 0.5])       # u = 42, v = 22
    points[0, 2] = torch.tensor([0.1, 0.1, 0.5])          # beyond depth_count: not marked
    batch = {"rgb_crop": torch.full((1, 64, 64, 3), 7, dtype=torch.uint8), "depth_points": points,
             "depth_count": torch.tensor([2]), "K": K, "crop_box": torch.tensor([[0, 0, 64, 64]])}
    crops = label_side_crops(batch)
    assert crops.shape == (1, 4, 64, 64) and crops.dtype == torch.uint8
    assert torch.all(crops[0, :3] == 7)
    assert set(map(tuple, torch.nonzero(crops[0, 3]).tolist())) == {(32, 32), (22, 42)}
    with pytest.raises(ValueError, match="rgb_crop"):
        label_side_crops({**batch, "rgb_crop": torch.zeros(1, 64, 64, 4, dtype=torch.uint8)})
    with pytest.raises(ValueError, match="uint8"):
        LabelSideNet()(crops.float())


def test_label_cosine_is_plus_one_facing_the_camera_and_minus_one_turned_over():
    t = torch.tensor([[0.0, 0.0, 0.5], [0.0, 0.0, 0.5], [0.3, 0.0, 0.0]])
    q = torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])   # identity, 180 deg about x
    axes = torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    assert torch.allclose(label_cosines(q, t, axes), torch.tensor([1.0, -1.0, 0.0]), atol=1e-6)


def test_columns_append_the_cosine_and_the_cosine_times_each_view_direction():
    cells = 1
    f = torch.randn(5, 3, chooser_feature_dim(cells))
    c = torch.linspace(-1, 1, 5)
    out = label_side_columns(f, c, cells)
    assert out.shape == (5, 3, chooser_feature_dim(cells) + LABEL_SIDE_COLUMNS)
    assert torch.equal(out[..., :f.shape[2]], f)
    assert torch.equal(out[..., -4], c[:, None].expand(5, 3))
    assert torch.allclose(out[..., -3:], f[..., 4:7] * c[:, None, None])      # view: after the 4 G^3 grid values
    with pytest.raises(ValueError, match="one cosine per frame"):
        label_side_columns(f, c[:4], cells)


def _net_with_statistics(seed: int) -> LabelSideNet:
    """A LabelSideNet with random weights and batch-norm statistics away from (0, 1), in eval mode."""
    torch.manual_seed(seed)
    net = LabelSideNet(folds=3, width=8)
    for bn in (m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)):
        bn.running_mean.uniform_(-0.2, 0.2)
        bn.running_var.uniform_(0.5, 2.0)
        bn.weight.data.uniform_(0.5, 1.5)
        bn.bias.data.uniform_(-0.1, 0.1)
    return net.eval()


def test_fused_cnns_give_each_cnns_output_and_follow_weight_changes():
    net = _net_with_statistics(0)
    crops = torch.randint(0, 256, (3, 4, 32, 32), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))
    x = net.as_input(crops)
    with torch.no_grad():
        separate = torch.stack([cnn(x)[:, 0] for cnn in net.cnns], dim=1)
        assert torch.allclose(fused_crop_cnns(net.cnns)(x), separate, atol=1e-5)
        fused = net(crops)                                     # eval, no gradients: the fused network
        net.fused_inference = False
        plain = net(crops)
        net.fused_inference = True
        assert torch.allclose(fused, plain, atol=1e-6) and torch.allclose(plain, torch.tanh(separate).mean(1))
        assert torch.allclose(fuse_batchnorm(net)(crops), plain, atol=1e-6)   # the estimator's copy, BN folded
        net.cnns[1][1].running_mean.add_(0.5)                  # in place, as a checkpoint load copies
        net.fused_inference = False
        changed = net(crops)
        net.fused_inference = True
        assert not torch.allclose(changed, plain) and torch.allclose(net(crops), changed, atol=1e-6)
    net.train()                                                 # training: the separate CNNs, with gradients
    net(crops).sum().backward()
    assert net.cnns[0][0].weight.grad is not None
    with pytest.raises(ValueError, match="expects crop_cnn networks"):
        fused_crop_cnns([torch.nn.Sequential(torch.nn.Conv2d(4, 2, 3))])


def test_objects_npz_keeps_label_axes_and_older_folders_read_as_none(tmp_path):
    pts = np.random.default_rng(0).normal(size=(600, 3))
    obj = dict(surface_points=pts, interior_points=pts[:10], model_points=pts[:500])
    write_objects(tmp_path / "a.npz", ["a", "b"],
                  [SimpleNamespace(**obj, label_axis=(0, 0, 2)), SimpleNamespace(**obj)])
    _, objs = read_objects(tmp_path / "a.npz")
    assert np.allclose(objs[0]["label_axis"], [0, 0, 1]) and objs[1]["label_axis"] is None
    with pytest.raises(ValueError, match="label_axis must be a finite non-zero"):
        write_objects(tmp_path / "b.npz", ["a"], [SimpleNamespace(**obj, label_axis=(0, 0, 0))])


def test_the_default_objects_carry_their_label_side():
    from vihope_env.objects import load_object
    from vihope_env.objects.procedural import build_procedural
    from vihope_env.objects.samples import object_samples

    spec = load_object("adjustable_wrench")
    assert spec.label_axis == tuple(build_procedural("adjustable_wrench").front_axis)
    assert object_samples(spec).label_axis == spec.label_axis


def test_config_refuses_a_label_side_without_a_chooser():
    with pytest.raises(ValueError, match="needs mode_chooser > 0"):
        ModelConfig(rotation_representation="bins", mode_chooser_label_side=True)
    with pytest.raises(ValueError, match="True or False"):
        ModelConfig(rotation_representation="bins", mode_chooser=2, mode_chooser_label_side=1)


def test_cross_fit_learns_the_side_out_of_fold_and_is_seeded(synthetic_root):
    ds = VisuoTactileDataset(synthetic_root, "train", compute_targets=False)
    crops, cos, known, traj = label_side_data(ds)
    size = ds.data["rgb_crop"].shape[1]
    assert crops.shape == (len(ds), 4, size, size) and bool(known.all())     # the synthetic objects' red side: +x
    assert float(cos.abs().max()) <= 1.0 and float(cos.std()) > 0.1
    net, oof, history = cross_fit_label_side(crops, cos, known, traj, epochs=8, seed=0, batch_size=8)
    again = cross_fit_label_side(crops, cos, known, traj, epochs=8, seed=0, batch_size=8)[1]
    assert torch.equal(oof, again)
    assert [h["fold"] for h in history] == [0, 1] and sum(h["frames"] for h in history) == len(ds)
    for h in history:                                  # each CNN fits its own fold
        assert h["loss"][-1] < h["loss"][0]
    fold = traj % 2
    with torch.no_grad():                              # out of fold: each frame's c comes from the other CNN
        assert torch.allclose(oof[fold == 0], net.fold(1, crops[fold == 0]), atol=1e-6)
        assert torch.allclose(oof[fold == 1], net.fold(0, crops[fold == 1]), atol=1e-6)
    with pytest.raises(ValueError, match="one row per frame"):
        cross_fit_label_side(crops, cos[:-1], known, traj)


def test_a_folder_without_label_axes_is_refused_with_the_fix(synthetic_root, tmp_path):
    root = tmp_path / "old"
    shutil.copytree(synthetic_root, root)
    names, objs = read_objects(root / OBJECTS_NAME)
    write_objects(root / OBJECTS_NAME, names, [SimpleNamespace(**{**o, "label_axis": None}) for o in objs])
    ds = VisuoTactileDataset(root, "train", compute_targets=False)
    assert float(ds.library.label_axes.abs().sum()) == 0.0
    with pytest.raises(ValueError, match="add_label_axes.py"):
        label_side_data(ds)


def test_cli_fits_a_label_side_chooser_that_the_model_and_estimator_run(synthetic_root, tiny_grid_checkpoint, tmp_path):
    from vihope.cli.chooser import main as chooser_main
    from vihope.estimator import ViHOPE

    out = tmp_path / "side.pt"
    assert chooser_main(["fit", "--checkpoint", str(tiny_grid_checkpoint), "--data", str(synthetic_root), "--eval",
                         f"{synthetic_root}:val", "--out", str(out), "--cells", "2", "--extent", "0.15",
                         "--epochs", "2", "--batch-size", "16", "--threads", "1", "--label-side",
                         "--label-side-epochs", "1"]) == 0
    model, mc, _, meta = load_model(out)
    assert mc.mode_chooser_label_side and isinstance(model.mode_chooser.label_side, LabelSideNet)
    assert [h["fold"] for h in meta["mode_chooser"]["label_side"]] == [0, 1]
    chooser = model.mode_chooser
    assert chooser.net[0].weight.shape[1] == chooser_feature_dim(2) + LABEL_SIDE_COLUMNS
    val = VisuoTactileDataset(synthetic_root, "val", compute_targets=False, voxel=mc.voxel)
    inputs = label_side_inputs(chooser_inputs(model, val, 3, 2, 0.15, batch_size=16), chooser.label_side, val, 2)
    batch = val.batch(np.arange(len(val)))
    with torch.no_grad():
        picked = model(batch)["rotation_mode"]        # the eval forward: crops made from the batch itself
    assert torch.equal(picked, chooser_scores(chooser, inputs).argmax(1))
    pose = np.array([0.0, 0.01, 0.4, 0.9, 0.1, 0.3, 0.2])
    pose[3:] /= np.linalg.norm(pose[3:])
    frame = render_frame(synthetic_objects()[0], pose, K[0].double().numpy(), 64, np.random.default_rng(0), 0.2)[0]
    plain, traced = (ViHOPE.from_checkpoint(out, trace=t).estimate(frame) for t in (False, True))
    assert plain.valid and abs(np.linalg.norm(plain.quaternion) - 1.0) < 1e-5
    assert np.allclose(plain.quaternion, traced.quaternion, atol=1e-5)
