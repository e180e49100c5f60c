"""Model shapes, gradients, ablation switches, configs, augmentation and seeded dropout."""

import numpy as np
import pytest
import torch

from vihope.models import ABLATIONS, MODEL_KINDS, ModelConfig, build_model
from vihope.models.autoencoder import VoxelDecoder, VoxelEncoder
from vihope.models.image_encoder import SeededDropout, build_image_encoder
from vihope.models.point_fusion import even_point_subset, project_to_crop
from vihope.train.augment import augment_images
from vihope.voxels import VoxelConfig

B = 3


def _batch(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    depth = torch.randn(B, 64, 3, generator=g) * 0.03 + torch.tensor([0.0, 0.0, 0.45])
    tactile = torch.randn(B, 16, 3, generator=g) * 0.03 + torch.tensor([0.0, 0.0, 0.48])
    return {"rgb_crop": torch.randint(0, 256, (B, 32, 32, 3), generator=g, dtype=torch.uint8),
            "depth_points": depth, "depth_count": torch.tensor([64, 40, 10]),
            "tactile_points": tactile, "tactile_count": torch.tensor([16, 0, 5]),
            "K": torch.tensor([[100.0, 0, 32], [0, 100.0, 32], [0, 0, 1]]).expand(B, 3, 3),
            "crop_box": torch.tensor([10, 10, 54, 54]).expand(B, 4)}


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_forward_shapes_and_gradients(kind):
    cfg = ModelConfig(kind=kind)
    model = build_model(cfg).train()
    out = model(_batch())
    if cfg.predicts_pose:
        assert out["position"].shape == (B, 3) and out["quaternion"].shape == (B, 4)
        np.testing.assert_allclose(out["quaternion"].norm(dim=1).detach().numpy(), 1.0, atol=1e-5)
    if cfg.predicts_shape:
        assert out["voxel_logits"].shape == (B, 32, 32, 32)
    assert out["mu"].shape == (B, 3) and out["sigma"].shape == (B,)
    loss = sum(v.float().sum() for k, v in out.items() if v.requires_grad)
    loss.backward()
    skip = ("discriminator",)  # not part of forward(); trained on its own loss
    missing = [n for n, p in model.named_parameters() if p.grad is None and not n.startswith(skip)]
    assert not missing, missing


def _with_background(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``batch`` with four depth points 0.4 m behind each object appended (a mask bled onto the background)."""
    depth = torch.cat([batch["depth_points"], torch.zeros(B, 4, 3)], dim=1)
    count = batch["depth_count"].clone()
    for i in range(B):
        n = int(count[i])
        depth[i, n + 4:] = depth[i, n:-4].clone()
        depth[i, n:n + 4] = torch.tensor([0.0, 0.0, 0.85]) + 0.01 * torch.arange(4.0)[:, None]
    return {**batch, "depth_points": depth, "depth_count": count + 4}


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_models_leave_out_depth_points_far_behind_the_object(kind):
    clean, bled = _batch(), _with_background(_batch())
    gated = _out(ModelConfig(kind=kind), bled)
    torch.testing.assert_close(gated["mu"], _out(ModelConfig(kind=kind), clean)["mu"])
    kept = _out(ModelConfig(kind=kind, voxel=VoxelConfig(outlier_radius=0.0)), bled)
    assert (kept["sigma"] > 2 * gated["sigma"]).all()


def test_vihope_latent_and_voxel_sizes():
    model = build_model(ModelConfig()).eval()
    with torch.no_grad():
        out = model(_batch())
    assert out["latent"].shape == (B, 128) and out["latent_partial"].shape == (B, 128)
    assert out["image_feature"].shape == (B, 128)


def _out(cfg: ModelConfig, batch: dict) -> dict:
    model = build_model(cfg, seed=1).eval()
    with torch.no_grad():
        return model(batch)


def test_ablation_no_shape_completion_uses_partial_latent():
    out = _out(ModelConfig(no_shape_completion=True), _batch())
    torch.testing.assert_close(out["latent"], out["latent_partial"])


def test_ablation_no_vis_gan_latent_ignores_image():
    a, b = _batch(), _batch()
    b["rgb_crop"] = 255 - b["rgb_crop"]
    cfg = ModelConfig(no_vis_gan=True)
    torch.testing.assert_close(_out(cfg, a)["latent"], _out(cfg, b)["latent"])
    full = ModelConfig()
    assert not torch.allclose(_out(full, a)["latent"], _out(full, b)["latent"])


def test_ablation_no_vis_mlp_pose_ignores_image_features():
    model = build_model(ModelConfig(no_vis_mlp=True)).eval()
    assert model.heads.in_dim == 2 * 128 + 4


@pytest.mark.parametrize("ablation, key", [("no_tactile", "tactile_points"), ("no_point_cloud", "depth_points")])
def test_modality_ablations_ignore_their_points(ablation, key):
    a, b = _batch(), _batch()
    b[key] = b[key] + 0.05
    cfg = ModelConfig(**{ablation: True})
    oa, ob = _out(cfg, a), _out(cfg, b)
    torch.testing.assert_close(oa["position"], ob["position"])
    torch.testing.assert_close(oa["voxel_logits"], ob["voxel_logits"])


def test_densefusion_ignores_tactile():
    a, b = _batch(), _batch()
    b["tactile_points"] = b["tactile_points"] + 0.05
    cfg = ModelConfig(kind="densefusion")
    torch.testing.assert_close(_out(cfg, a)["position"], _out(cfg, b)["position"])


def test_voxel_shuffle_places_sub_cells():
    dec = VoxelDecoder(8, (4, 4), 16).eval()
    with torch.no_grad():
        dec.shuffle.weight.zero_()
        dec.shuffle.bias.copy_(torch.arange(8, dtype=torch.float32))
        out = dec(torch.zeros(1, 16))
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                assert float(out[0, 2 + dx, 4 + dy, 6 + dz]) == 4 * dx + 2 * dy + dz


def test_encoder_rejects_bad_shapes():
    enc = VoxelEncoder(32, (8, 16), 128)
    with pytest.raises(ValueError, match=r"\(B, 1, 32, 32, 32\)"):
        enc(torch.zeros(2, 1, 16, 16, 16))


def test_build_model_is_seeded_and_keeps_global_rng():
    state = torch.random.get_rng_state()
    a = build_model(ModelConfig(kind="vita"), seed=3)
    b = build_model(ModelConfig(kind="vita"), seed=3)
    assert torch.equal(torch.random.get_rng_state(), state)
    for (n, p), (_, q) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(p, q), n


def test_config_round_trip_and_names():
    cfg = ModelConfig(no_tactile=True, ae_channels=(8, 16, 32))
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.name == "vihope-no_tactile" and not cfg.use_tactile and cfg.use_depth
    assert not ModelConfig(kind="densefusion").use_tactile
    assert not ModelConfig(kind="voxel_cnn").predicts_pose


@pytest.mark.parametrize("kwargs, match", [
    ({"kind": "posecnn"}, "kind"),
    ({"no_tactile": True, "no_point_cloud": True}, "no_tactile and no_point_cloud"),
    ({"kind": "vita", "no_vis_gan": True}, "apply to kind 'vihope'"),
    ({"ae_channels": (8, 8, 8, 8, 8)}, "ae_channels"),
    ({"image_dropout": 1.0}, "image_dropout"),
    ({"no_vis_mlp": 1}, "no_vis_mlp"),
])
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ModelConfig(**kwargs)
    assert set(ABLATIONS) <= set(ModelConfig().to_dict())


def test_resnet34_option_needs_torchvision_or_a_file(tmp_path):
    try:
        import torchvision  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="torchvision"):
            build_image_encoder((16, 32, 64, 128), 128, 0.1, str(tmp_path / "r34.pth"))
    else:
        with pytest.raises(FileNotFoundError, match="r34.pth"):
            build_image_encoder((16, 32, 64, 128), 128, 0.1, str(tmp_path / "r34.pth"))


def test_seeded_dropout_is_reproducible():
    d = SeededDropout(0.5).train()
    x = torch.ones(4, 100)
    d.generator = torch.Generator().manual_seed(0)
    a = d(x)
    d.generator = torch.Generator().manual_seed(0)
    torch.testing.assert_close(a, d(x))
    assert set(a.unique().tolist()) <= {0.0, 2.0}
    torch.testing.assert_close(d.eval()(x), x)


def test_augment_images_seeded_and_in_range():
    img = torch.randint(0, 256, (4, 16, 16, 3), dtype=torch.uint8)
    a = augment_images(img, torch.Generator().manual_seed(1), blur_prob=1.0)
    b = augment_images(img, torch.Generator().manual_seed(1), blur_prob=1.0)
    torch.testing.assert_close(a, b)
    assert a.shape == (4, 16, 16, 3) and a.min() >= 0 and a.max() <= 1
    assert not torch.allclose(a, img.float() / 255)


def test_point_helpers():
    valid = torch.tensor([[True, False, True, True], [False, False, False, False]])
    idx, ok = even_point_subset(valid, 6)
    assert set(idx[0].tolist()) == {0, 2, 3} and ok[0].all() and not ok[1].any()
    pts = torch.tensor([[[0.0, 0.0, 1.0]]])
    K = torch.tensor([[[100.0, 0, 31.5], [0, 100.0, 31.5], [0, 0, 1]]])
    g = project_to_crop(pts, K, torch.tensor([[0, 0, 64, 64]]))
    torch.testing.assert_close(g, torch.zeros(1, 1, 2))


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_batchnorm_fusion_keeps_outputs(kind):
    from vihope.models.fusion import fuse_batchnorm

    model = build_model(ModelConfig(kind=kind)).train()
    model(_batch())                                   # give BatchNorm non-trivial running statistics
    model.eval()
    fused = fuse_batchnorm(model)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.image_encoder.modules()) if kind != "voxel_cnn" else True
    with torch.no_grad():
        a, b = model(_batch(1)), fused(_batch(1))
    for k in a:
        torch.testing.assert_close(a[k].float(), b[k].float(), atol=2e-4, rtol=1e-4)
