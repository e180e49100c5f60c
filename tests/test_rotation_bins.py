"""Rotation scored over a grid of SO(3): the grid, the soft targets, the decoding, the heads, the loss, training."""

import math

import numpy as np
import pytest
import torch

from vihope.checkpoint import load_model, model_payload, save_checkpoint
from vihope.data.library import ObjectLibrary
from vihope.geometry import quat_from_axis_angle, quat_multiply
from vihope.metrics import angular_error_deg, angular_error_sym_deg
from vihope.models import ModelConfig
from vihope.models.head_ensemble import PoseHeadEnsemble
from vihope.models.pose_heads import PoseHeads
from vihope.models.rotation_bins import (bins_for_width, bins_to_quat, grid_spacing, probabilities_to_quat,
                                         rotation_grid, soft_bin_targets, symmetry_equivalents)
from vihope.preprocess import PreprocessConfig
from vihope.symmetry import Symmetry
from vihope.train import TrainConfig, Trainer
from vihope.train.stages import pose_loss


def _random_quats(n: int, seed: int = 0) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _targets(q: np.ndarray, sym: Symmetry | None, n: int = 1024) -> torch.Tensor:
    eq = symmetry_equivalents([sym])[np.zeros(len(q), dtype=int)]
    return soft_bin_targets(torch.from_numpy(q), eq, n)


def test_grid_is_unit_canonical_deterministic_and_covers_so3():
    g = rotation_grid(1024)
    assert abs(len(g) - 1024) <= 8 and g.dtype == torch.float64
    torch.testing.assert_close(g.norm(dim=1), torch.ones(len(g), dtype=torch.float64))
    assert bool((g[:, 0] >= 0).all())
    assert torch.equal(g, rotation_grid(1024)) and bins_for_width(len(g)) == 1024
    # every random rotation is near a grid rotation: a ball of the measured spacing holds ~1/N of SO(3)
    s = grid_spacing(1024)
    nearest = np.degrees(2 * np.arccos(np.minimum(np.abs(_random_quats(500) @ g.numpy().T).max(axis=1), 1)))
    assert nearest.max() < 1.5 * math.degrees(s) + 10 and np.median(nearest) < math.degrees(s) + 5
    for bad in (10, 10 ** 6, 4096.0, True):
        with pytest.raises(ValueError, match="rotation grid size must be an integer"):
            rotation_grid(bad)
    with pytest.raises(ValueError, match="no rotation grid has 3 rotations"):
        bins_for_width(3)


def test_exact_targets_decode_to_the_truth():
    q = _random_quats(100, seed=1)
    t = _targets(q, None)
    torch.testing.assert_close(t.sum(dim=1), torch.ones(100))
    # the target's peak is the grid rotation nearest the truth
    g = rotation_grid(1024).numpy()
    assert np.array_equal(t.argmax(dim=1).numpy(), np.abs(q @ g.T).argmax(axis=1))
    est = probabilities_to_quat(t, 1024).numpy()
    assert np.all(est[:, 0] >= 0)
    assert np.median(angular_error_deg(q, est)) < 0.5 * math.degrees(grid_spacing(1024))
    # two modes (60/40, the truth and its 180 deg flip about z): the estimate keeps the larger one
    flip = quat_multiply(q, np.tile([0.0, 0.0, 0.0, 1.0], (100, 1)))
    mixed = 0.6 * t + 0.4 * _targets(flip, None)
    est2 = bins_to_quat(torch.log(mixed), 1024).numpy()
    assert np.median(angular_error_deg(q, est2)) < 0.5 * math.degrees(grid_spacing(1024))
    with pytest.raises(ValueError, match="grid probabilities"):
        probabilities_to_quat(t[:, :10], 1024)


def test_targets_follow_the_symmetry_angular_s_counts():
    q = _random_quats(20, seed=2)
    can = Symmetry(axis=(0.0, 0.0, 1.0))
    turned = quat_multiply(q, quat_from_axis_angle(np.tile([0.0, 0.0, 1.0], (20, 1)), np.full(20, 1.0)))
    # turning a can about its axis leaves its target alone (up to the axis' 10 deg sampling)
    a, b = _targets(q, can), _targets(turned, can)
    assert float((a - b).abs().sum(dim=1).max()) < 0.5
    # the decoded estimate may sit anywhere about the axis: its Angular-S is small, its plain error not
    est = probabilities_to_quat(a, 1024).numpy()
    assert np.median(angular_error_sym_deg(q, est, can)) < 6.0
    # a near-symmetric object keeps its faces apart: its target is the plain one
    near = Symmetry(discrete=((0.0, 0.0, 0.0, 1.0),), near_symmetric=True)
    torch.testing.assert_close(_targets(q, near), _targets(q, None))
    with pytest.raises(ValueError, match="soft_bin_targets expects"):
        soft_bin_targets(torch.from_numpy(q), symmetry_equivalents([can]), 1024)


def test_heads_score_the_grid_and_the_loss_trains_them():
    torch.manual_seed(0)
    heads = PoseHeads(16, (32, 16), "bins", bins=256)
    x, mu, sigma = torch.randn(8, 16), torch.zeros(8, 3), torch.ones(8)
    out = heads(x, mu, sigma, all_hypotheses=True)
    assert out["rotation_logits"].shape == (8, len(rotation_grid(256)))
    torch.testing.assert_close(out["quaternion"].norm(dim=1), torch.ones(8))
    position, quaternion = heads(x, mu, sigma)
    assert torch.equal(quaternion, out["quaternion"])
    with pytest.raises(ValueError, match="hypotheses must be 1"):
        PoseHeads(16, (32, 16), "bins", hypotheses=2, bins=256)
    # the loss: the translation with the true rotation, plus the cross-entropy against the soft targets
    lib = _library()
    q = torch.from_numpy(_random_quats(8, seed=3)).float()
    batch = {"object_id": torch.zeros(8, dtype=torch.long), "pose": torch.cat([torch.full((8, 3), 0.01), q], dim=1)}
    tc = TrainConfig(beta=1.0, bins_weight=2.0)
    loss, point = pose_loss(out, batch, lib, tc, torch.Generator().manual_seed(0))
    translation = (out["position"] - batch["pose"][:, :3]).norm(dim=1)
    targets = soft_bin_targets(q.double(), symmetry_equivalents(lib.symmetries)[batch["object_id"]], 256)
    ce = -(targets * torch.log_softmax(out["rotation_logits"], dim=1)).sum(dim=1)
    torch.testing.assert_close(point, translation.mean())
    torch.testing.assert_close(loss, (translation + 2.0 * ce).mean(), rtol=1e-4, atol=1e-4)   # float32 targets
    # training lowers the cross-entropy towards its floor, the targets' entropy, and the rotation error
    entropy = -(targets * torch.log(targets.clamp_min(1e-30))).sum(dim=1)
    first = float((ce - entropy).mean().detach())
    opt = torch.optim.Adam(heads.parameters(), lr=1e-2)
    for _ in range(60):
        loss, _ = pose_loss(heads(x, mu, sigma, all_hypotheses=True), batch, lib, tc, torch.Generator().manual_seed(0))
        opt.zero_grad()
        loss.backward()
        opt.step()
    logits = heads(x, mu, sigma, all_hypotheses=True)["rotation_logits"]
    kl = float((-(targets * torch.log_softmax(logits, dim=1)).sum(dim=1) - entropy).mean().detach())
    assert kl < 0.2 * first
    assert np.median(angular_error_deg(q.numpy(), heads(x, mu, sigma)[1].detach().numpy())) < 10.0


def _library() -> ObjectLibrary:
    pts = np.random.default_rng(0).normal(size=(64, 3)) * 0.02
    obj = {"surface_points": pts, "interior_points": pts * 0.5, "model_points": pts}
    return ObjectLibrary.from_arrays(["thing"], (Symmetry(),), [obj])


def test_ensemble_averages_the_members_probabilities():
    torch.manual_seed(0)
    ens = PoseHeadEnsemble(3, 16, (32, 16), "bins", bins=1024).eval()
    x, mu, sigma = torch.randn(4, 16), torch.zeros(4, 3), torch.ones(4)
    with torch.no_grad():
        for m in ens.members[1:]:
            m.load_state_dict(ens.members[0].state_dict())
        torch.testing.assert_close(ens(x, mu, sigma)[1], ens.members[0](x, mu, sigma)[1])   # identical: one member
        # members whose scores ignore the input: two put the truth first, one another rotation
        q, other = _random_quats(1, seed=4), _random_quats(1, seed=5)
        targets = [_targets(t, None)[0] for t in (q, q, other)]
        for member, target in zip(ens.members, targets):
            member.rotation[-1].weight.zero_()
            member.rotation[-1].bias.copy_(torch.log(target))
        est = ens(x, mu, sigma)[1]
    expected = probabilities_to_quat(torch.stack(targets).mean(dim=0)[None], 1024).float()
    torch.testing.assert_close(est, expected.expand(4, 4), atol=1e-5, rtol=0)
    assert angular_error_deg(np.repeat(q, 4, axis=0), est.numpy()).max() < 0.5 * math.degrees(grid_spacing(1024))


def test_config_checkpoint_round_trip_and_a_tiny_refit(synthetic_root, tmp_path):
    with pytest.raises(ValueError, match="rotation_representation must be '6d', 'quaternion' or 'bins'"):
        ModelConfig(rotation_representation="euler")
    with pytest.raises(ValueError, match="rotation_bins must be an integer in"):
        ModelConfig(rotation_representation="bins", rotation_bins=8)
    with pytest.raises(ValueError, match="needs rotation_hypotheses = 1"):
        ModelConfig(rotation_representation="bins", rotation_hypotheses=2)
    config = ModelConfig(rotation_representation="bins", rotation_bins=256)
    tc = TrainConfig(ae_epochs=0, gan_epochs=0, pose_epochs=3, e2e_epochs=0, batch_size=16, samples_per_epoch=96,
                     val_samples=16, lr_pose=3e-3)
    trainer = Trainer(config, tc, synthetic_root, tmp_path / "run", progress=False, threads=1)
    trainer.run()
    losses = [r["loss"] for r in trainer.history]
    assert losses[-1] < losses[0] and "val_angular_sym_deg" in trainer.history[-1]
    model = trainer.model.eval()
    save_checkpoint(tmp_path / "bins.pt", model_payload(model, config, PreprocessConfig(), {"object_names": ["a"],
                                                                                           "symmetries": [{}]}))
    loaded, loaded_config, _, _ = load_model(tmp_path / "bins.pt")
    assert loaded_config.rotation_representation == "bins" and loaded_config.rotation_bins == 256
    x = torch.randn(5, model.heads.in_dim)
    mu, sigma = torch.zeros(5, 3), torch.ones(5)
    with torch.no_grad():
        for a, b in zip(model.heads(x, mu, sigma), loaded.heads(x, mu, sigma)):
            assert torch.equal(a, b)
