"""Roll augmentation: the scene turned about the optical axis stays a consistent sample (points,
pose, image and crop box agree), a zero roll changes nothing, and bad input is refused."""

import math

import pytest
import torch

from vihope.data.dataset import VisuoTactileDataset
from vihope.data.synthetic import make_synthetic_dataset
from vihope.data.targets import complete_voxels
from vihope.models.point_fusion import project_to_crop
from vihope.models.rotation import quat_to_matrix_torch
from vihope.train.roll_augment import random_roll_angles, roll_batch, roll_matrices


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = make_synthetic_dataset(tmp_path_factory.mktemp("syn_roll"), {"train": 2, "val": 1, "test": 1},
                                  frames_per_trajectory=3)
    return VisuoTactileDataset(root, "train")


def test_points_and_pose_turn_together(dataset):
    batch = dataset.batch(torch.arange(4))
    angles = torch.tensor([0.3, -1.2, 2.5, math.pi], dtype=torch.float64)
    out = roll_batch(batch, angles)
    rz = roll_matrices(angles)
    # Any object point: R' p + t' == R_z (R p + t).
    p = torch.tensor([[0.01, -0.02, 0.03], [0.0, 0.04, -0.01]], dtype=torch.float64)
    pose, new = batch["pose"].double(), out["pose"].double()
    before = p @ quat_to_matrix_torch(pose[:, 3:]).transpose(1, 2) + pose[:, None, :3]
    after = p @ quat_to_matrix_torch(new[:, 3:]).transpose(1, 2) + new[:, None, :3]
    torch.testing.assert_close(after, before @ rz.transpose(1, 2), atol=1e-6, rtol=0)
    assert bool((new[:, 3] >= 0).all())
    n = int(batch["depth_count"][0])
    torch.testing.assert_close(out["depth_points"][0, :n].double(), batch["depth_points"][0, :n].double() @ rz[0].T,
                               atol=1e-6, rtol=0)
    assert bool((out["depth_points"][0, n:] == 0).all())                  # padding stays padding
    # z (depth) is unchanged by a roll, and so is every point's distance to the optical axis.
    torch.testing.assert_close(out["tactile_points"][..., 2], batch["tactile_points"][..., 2])
    torch.testing.assert_close(out["mu"].double(), (rz @ batch["mu"].double()[..., None])[..., 0], atol=1e-6, rtol=0)
    assert "complete_voxels" not in out


def test_the_rolled_target_is_the_rolled_shape(dataset):
    """V^c recomputed at the turned pose equals the turned cloud's frame: its occupancy is that of the
    original target turned about the grid's z axis (compared through the voxel centres' counts)."""
    batch = dataset.batch(torch.arange(2))
    out = roll_batch(batch, torch.tensor([math.pi / 2, -math.pi / 2], dtype=torch.float64))
    v0 = complete_voxels(dataset.library, batch["object_id"], batch["pose"], batch["mu"], batch["sigma"], dataset.voxel)
    v1 = complete_voxels(dataset.library, out["object_id"], out["pose"], out["mu"], out["sigma"], dataset.voxel)
    # A quarter turn about z maps the grid onto itself: (i, j, k) -> (R-1-j, i, k) for +90 deg (x right, y down).
    turned = torch.stack([torch.rot90(v0[0], 1, dims=(0, 1)), torch.rot90(v0[1], -1, dims=(0, 1))])
    agree = (turned == v1).float().mean()
    assert float(agree) > 0.995
    assert float(v1.sum()) == pytest.approx(float(v0.sum()), rel=0.05)


def test_image_and_crop_box_follow_the_points():
    """A bright dot where a point projects lands where the rolled point projects in the rolled crop."""
    s = 64
    K = torch.tensor([[[100.0, 0.0, 64.0], [0.0, 100.0, 64.0], [0.0, 0.0, 1.0]]])
    point = torch.tensor([[[0.03, -0.02, 0.4]]])
    box = torch.tensor([[60, 50, 108, 98]], dtype=torch.int32)         # the point lies inside this crop
    g = project_to_crop(point, K, box)[0, 0]
    px = ((g + 1) / 2 * s - 0.5).round().long()
    rgb = torch.zeros(1, s, s, 3, dtype=torch.uint8)
    rgb[0, px[1] - 1:px[1] + 2, px[0] - 1:px[0] + 2] = 255
    batch = {"rgb_crop": rgb, "crop_box": box, "K": K, "depth_points": point, "tactile_points": point.clone(),
             "pose": torch.tensor([[0.03, -0.02, 0.4, 1.0, 0.0, 0.0, 0.0]])}
    for angle in (0.7, -2.0, math.pi / 2):
        out = roll_batch(batch, torch.tensor([angle], dtype=torch.float64))
        g2 = project_to_crop(out["depth_points"], K, out["crop_box"])[0, 0]
        want = ((g2 + 1) / 2 * s - 0.5)
        img = out["rgb_crop"][0, ..., 0].float()
        vv, uu = torch.meshgrid(torch.arange(s), torch.arange(s), indexing="ij")
        centroid = torch.stack([(uu * img).sum(), (vv * img).sum()]) / img.sum()
        # within the rounding of the integer crop box (half a pixel of the image = 0.7 crop pixels a side)
        assert float(torch.linalg.vector_norm(centroid - want)) < 2.0, (angle, centroid, want)


def test_zero_roll_changes_nothing(dataset):
    batch = dataset.batch(torch.arange(3))
    out = roll_batch(batch, torch.zeros(3, dtype=torch.float64))
    for key in ("depth_points", "tactile_points", "mu", "crop_box", "rgb_crop"):
        torch.testing.assert_close(out[key], batch[key], atol=1e-6, rtol=0)
    torch.testing.assert_close(out["pose"], batch["pose"], atol=1e-6, rtol=0)


def test_random_angles_are_seeded_and_bounded():
    a = random_roll_angles(1000, 30.0, torch.Generator().manual_seed(1))
    b = random_roll_angles(1000, 30.0, torch.Generator().manual_seed(1))
    assert torch.equal(a, b)
    assert float(a.abs().max()) <= math.radians(30.0) and float(a.abs().max()) > math.radians(29.0)
    with pytest.raises(ValueError, match="max_deg"):
        random_roll_angles(3, 200.0, torch.Generator())


def test_angles_must_match_the_batch(dataset):
    with pytest.raises(ValueError, match="angles must be"):
        roll_batch(dataset.batch(torch.arange(3)), torch.zeros(2))


# ---------------------------------------------------------------- in the trainer
from vihope.models import ModelConfig                      # noqa: E402
from vihope.train import TrainConfig, Trainer               # noqa: E402

ROLL = TrainConfig(ae_epochs=0, gan_epochs=1, pose_epochs=2, e2e_epochs=1, refit_epochs=1, batch_size=8,
                   samples_per_epoch=16, val_samples=8, roll_deg=180.0, roll_copies=2)


def test_rolled_copies_fill_the_cache_and_a_run_resumes_bit_for_bit(dataset, tmp_path):
    root = dataset.root
    full = Trainer(ModelConfig(), ROLL, root, tmp_path / "full", progress=False)
    train, _, _ = full._feature_caches(0)
    n = len(full.train_set)
    assert len(train) == 3 * n
    # the copies are the split turned about z: same depth of the pose, other positions and rotations
    torch.testing.assert_close(train.pose[n:2 * n, 2], train.pose[:n, 2], atol=1e-6, rtol=0)
    assert float((train.pose[n:2 * n, :2] - train.pose[:n, :2]).abs().max()) > 1e-3
    assert not torch.equal(train.features[n:2 * n], train.features[:n])
    full.run()
    part = Trainer(ModelConfig(), ROLL, root, tmp_path / "part", progress=False)
    part.run(stop_after=2)                                 # "killed" inside the cached pose stage
    resumed = Trainer(ModelConfig(), ROLL, root, tmp_path / "part", progress=False)
    resumed.run(resume=True)
    assert [r["stage"] for r in resumed.history] == ["gan", "pose", "pose", "e2e", "refit"]
    for (k, a), b in zip(full.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.equal(a, b), k


def test_uncached_stages_train_on_rolled_batches_with_matching_targets(dataset, tmp_path, monkeypatch):
    seen = []
    import vihope.train.trainer as trainer_module
    real = trainer_module.train_step

    def spy(model, stage, batch, *args, **kwargs):
        seen.append((stage, batch))
        return real(model, stage, batch, *args, **kwargs)

    monkeypatch.setattr(trainer_module, "train_step", spy)
    tc = TrainConfig(ae_epochs=0, gan_epochs=1, pose_epochs=0, e2e_epochs=0, batch_size=8, samples_per_epoch=8,
                     val_samples=8, roll_deg=90.0, augment=False)
    Trainer(ModelConfig(), tc, dataset.root, tmp_path / "run", progress=False).run()
    stage, batch = seen[0]
    assert stage == "gan"
    from vihope.data.targets import complete_voxels as cv
    want = cv(dataset.library, batch["object_id"], batch["pose"], batch["mu"], batch["sigma"], dataset.voxel)
    assert torch.equal(batch["complete_voxels"], want.bool())
    # each pose in the batch is one of the split's poses turned about z (its depth is unchanged)
    zs = dataset.data["pose"][:, 2]
    assert all(bool(torch.isclose(zs, z, atol=1e-6).any()) for z in batch["pose"][:, 2])
    originals = {tuple(p[:2].round(decimals=5).tolist()) for p in dataset.data["pose"]}
    assert any(tuple(p[:2].round(decimals=5).tolist()) not in originals for p in batch["pose"])


def test_roll_options_are_validated():
    with pytest.raises(ValueError, match="roll_deg"):
        TrainConfig(roll_deg=270.0)
    with pytest.raises(ValueError, match="roll_copies"):
        TrainConfig(roll_copies=2)
