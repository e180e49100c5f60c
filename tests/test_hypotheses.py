"""Rotation hypotheses: shapes and selection, the winner-takes-all loss, learning both poses of an
ambiguous target, and a model with hypotheses trained and run as an estimator."""

import dataclasses

import pytest
import torch

from vihope.data.dataset import VisuoTactileDataset
from vihope.data.synthetic import make_synthetic_dataset
from vihope.estimator import ViHOPE
from vihope.metrics import angular_error_deg
from vihope.models import ModelConfig
from vihope.models.pose_heads import PoseHeads, head_outputs
from vihope.models.rotation import quat_to_matrix_torch
from vihope.train import TrainConfig, Trainer
from vihope.train.stages import pose_loss

X180 = torch.tensor([0.0, 1.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return make_synthetic_dataset(tmp_path_factory.mktemp("syn_hyp"), {"train": 2, "val": 1, "test": 1},
                                  frames_per_trajectory=3)


def test_heads_return_every_hypothesis_and_pick_the_best_scored():
    heads = PoseHeads(10, (16,), "6d", hypotheses=3)
    f, mu, sigma = torch.randn(5, 10), torch.zeros(5, 3), torch.ones(5)
    out = head_outputs(heads, f, mu, sigma)
    assert out["quaternions"].shape == (5, 3, 4) and out["rotation_scores"].shape == (5, 3)
    torch.testing.assert_close(out["quaternions"].norm(dim=-1), torch.ones(5, 3))
    best = out["rotation_scores"].argmax(dim=1)
    torch.testing.assert_close(out["quaternion"], out["quaternions"][torch.arange(5), best])
    position, quaternion = heads(f, mu, sigma)
    torch.testing.assert_close(quaternion, out["quaternion"])
    one = head_outputs(PoseHeads(10, (16,), "6d"), f, mu, sigma)
    assert set(one) == {"position", "quaternion"}
    with pytest.raises(ValueError, match="hypotheses"):
        PoseHeads(10, (16,), "6d", hypotheses=0)
    with pytest.raises(ValueError, match="rotation_hypotheses"):
        ModelConfig(rotation_hypotheses=9)
    assert ModelConfig.from_dict({k: v for k, v in ModelConfig().to_dict().items()
                                  if k != "rotation_hypotheses"}).rotation_hypotheses == 1


def test_the_loss_is_the_winners(root):
    ds = VisuoTactileDataset(root, "train")
    batch = ds.batch(torch.arange(4))
    pose = batch["pose"].float()
    from vihope.models.rotation import matrix_to_quat_torch
    flipped = matrix_to_quat_torch(quat_to_matrix_torch(pose[:, 3:]) @ quat_to_matrix_torch(X180)[None])
    tc = TrainConfig(rotation_weight=30.0, hypothesis_relax=0.0, hypothesis_weight=0.0)
    single, _ = pose_loss({"position": pose[:, :3], "quaternion": pose[:, 3:]}, batch, ds.library, tc,
                          torch.Generator().manual_seed(0))
    assert float(single) < 0.05                                   # the truth costs nothing (5000 x ~2 um of cdist)
    scores = torch.tensor([[2.0, 0.0]]).repeat(4, 1)
    out = {"position": pose[:, :3], "quaternion": flipped, "quaternions": torch.stack([flipped, pose[:, 3:]], 1),
           "rotation_scores": scores}
    wta, point = pose_loss(out, batch, ds.library, tc, torch.Generator().manual_seed(0))
    assert float(wta) == pytest.approx(float(single), abs=1e-6) and float(point) < 1e-5   # the right one wins
    with_ce, _ = pose_loss(out, batch, ds.library, dataclasses.replace(tc, hypothesis_weight=1.0),
                           torch.Generator().manual_seed(0))
    ce = torch.nn.functional.cross_entropy(scores, torch.ones(4, dtype=torch.long))
    assert float(with_ce) == pytest.approx(float(ce) + float(single), abs=1e-5)   # the scores learn the winner


def test_two_hypotheses_learn_both_poses_of_an_ambiguous_target(root):
    """The same input with two true rotations (a 180 deg flip, half the samples each): one
    regression lands between them; two hypotheses find both."""
    ds = VisuoTactileDataset(root, "train")
    n = 64
    base = ds.data["pose"][:1].float().repeat(n, 1)
    r = quat_to_matrix_torch(base[:, 3:])
    from vihope.models.rotation import matrix_to_quat_torch
    flip = torch.arange(n) % 2 == 1
    q_true = torch.where(flip[:, None], matrix_to_quat_torch(r @ quat_to_matrix_torch(X180)[None]), base[:, 3:])
    batch = {"pose": torch.cat([base[:, :3], q_true], 1), "object_id": torch.full((n,), 2, dtype=torch.long)}   # flat_box: near-symmetric, flips count
    features = torch.randn(1, 6).repeat(n, 1)
    mu, sigma = base[:, :3].clone(), torch.full((n,), 0.05)
    tc = TrainConfig(rotation_weight=30.0)
    errors = {}
    for m in (1, 2):
        torch.manual_seed(0)
        heads = PoseHeads(6, (32, 32), "6d", hypotheses=m)
        opt = torch.optim.Adam(heads.parameters(), lr=3e-3)
        g = torch.Generator().manual_seed(0)
        for _ in range(300):
            loss, _ = pose_loss(head_outputs(heads, features, mu, sigma), batch, ds.library, tc, g)
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            out = head_outputs(heads, features, mu, sigma)
        quats = out.get("quaternions", out["quaternion"][:, None])
        err = torch.stack([torch.as_tensor(angular_error_deg(q_true.numpy(), quats[:, k].numpy()))
                           for k in range(quats.shape[1])], 1)
        errors[m] = float(err.min(dim=1).values.max())              # the worst sample's nearest hypothesis
    assert errors[2] < 10.0 < errors[1]


def test_a_model_with_hypotheses_trains_and_estimates(root, tmp_path):
    tc = TrainConfig(ae_epochs=1, gan_epochs=1, pose_epochs=1, e2e_epochs=1, refit_epochs=1, batch_size=8,
                     samples_per_epoch=16, val_samples=8)
    Trainer(ModelConfig(rotation_hypotheses=2), tc, root, tmp_path / "run", progress=False).run()
    est = ViHOPE.from_checkpoint(tmp_path / "run" / "model.pt")
    assert est.model_config.rotation_hypotheses == 2
    Trainer(ModelConfig(kind="vita", rotation_hypotheses=2), dataclasses.replace(tc, refit_epochs=0), root,
            tmp_path / "vita", progress=False).run()
