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
from vihope.models.rotation_bins import (bin_distances, bins_for_width, bins_to_quat, grid_spacing,
                                         probabilities_to_quat, rotation_grid, soft_bin_targets)
from vihope.preprocess import PreprocessConfig
from vihope.symmetry import Symmetry
from vihope.train import TrainConfig, Trainer
from vihope.train.stages import pose_loss


def _random_quats(n: int, seed: int = 0) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _targets(q: np.ndarray, sym: Symmetry | None, n: int = 1024) -> torch.Tensor:
    return soft_bin_targets(torch.from_numpy(q), torch.zeros(len(q), dtype=torch.long), (sym,), n)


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
    can = Symmetry(discrete=((0.0, 1.0, 0.0, 0.0),), axis=(0.0, 0.0, 1.0))
    box = Symmetry(discrete=((0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
    near = Symmetry(discrete=((0.0, 0.0, 0.0, 1.0),), near_symmetric=True)
    syms = (None, can, box, near)
    oid = torch.arange(20) % 4
    # the grid's angles are Angular-S's (vihope.metrics), object by object, can axis in closed form
    d = np.degrees(bin_distances(torch.from_numpy(q), oid, syms, 1024).numpy())
    g = rotation_grid(1024).numpy()
    for i in range(20):
        ref = angular_error_sym_deg(np.repeat(q[i:i + 1], len(g), axis=0), g, syms[int(oid[i])])
        np.testing.assert_allclose(d[i], ref, atol=1e-6)
    # turning a can about its axis leaves its target alone; the estimate's Angular-S is small
    turned = quat_multiply(q, quat_from_axis_angle(np.tile([0.0, 0.0, 1.0], (20, 1)), np.full(20, 1.0)))
    torch.testing.assert_close(_targets(q, can), _targets(turned, can), atol=1e-5, rtol=0)
    est = probabilities_to_quat(_targets(q, can), 1024).numpy()
    assert np.median(angular_error_sym_deg(q, est, can)) < 0.5 * math.degrees(grid_spacing(1024))
    # a near-symmetric object keeps its faces apart: its target is the plain one
    torch.testing.assert_close(_targets(q, near), _targets(q, None))
    with pytest.raises(ValueError, match="bin_distances expects"):
        bin_distances(torch.from_numpy(q), oid[:3], syms, 1024)
    with pytest.raises(ValueError, match="object id 3 has no symmetry entry"):
        bin_distances(torch.from_numpy(q), oid, syms[:3], 1024)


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
    targets = soft_bin_targets(q.double(), batch["object_id"], lib.symmetries, 256)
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


def test_cli_trains_grid_heads_and_refuses_bad_options(synthetic_root, tmp_path, capsys):
    from vihope.cli.train import main as train_main

    base = ["--data", str(synthetic_root), "--preset", "tiny", "--ae-epochs", "0", "--gan-epochs", "0",
            "--pose-epochs", "1", "--e2e-epochs", "0", "--samples-per-epoch", "16", "--no-progress"]
    rc = train_main(base + ["--out", str(tmp_path / "r"), "--rotation-bins", "256", "--head-hidden", "64,32",
                            "--bins-weight", "3"])
    assert rc == 0
    model, config, _, _ = load_model(tmp_path / "r" / "model.pt")
    assert (config.rotation_representation, config.rotation_bins, config.head_hidden) == ("bins", 256, (64, 32))
    assert model.heads.rotation[-1].out_features == len(rotation_grid(256))
    for option, value, message in (("--head-hidden", "64,x", "--head-hidden must be comma-separated positive"),
                                   ("--rotation-bins", "8", "rotation_bins must be an integer in")):
        capsys.readouterr()
        assert train_main(base + ["--out", str(tmp_path / option), option, value]) == 2
        assert message in capsys.readouterr().err


def test_estimator_runs_grid_heads_alone_and_in_an_ensemble():
    from vihope.data.synthetic import render_frame, synthetic_objects
    from vihope.estimator import ViHOPE
    from vihope.models import build_model

    K = np.array([[115.2, 0.0, 31.5], [0.0, 115.2, 31.5], [0.0, 0.0, 1.0]])
    frames = [render_frame(synthetic_objects()[2], np.concatenate([[0.0, 0.01, 0.4], q]), K, 64,
                           np.random.default_rng(0), 0.2)[0] for q in _random_quats(3, seed=6)]
    pc = PreprocessConfig(crop_size=32, max_depth_points=256, max_tactile_points=64)
    for config in (ModelConfig(rotation_representation="bins", rotation_bins=256),
                   ModelConfig(rotation_representation="bins", rotation_bins=256, head_members=2)):
        est = ViHOPE(build_model(config, seed=0).eval(), config, pc)
        one, batch = [est.estimate(f) for f in frames], est.estimate_batch(frames)
        for a, b in zip(one, batch):
            assert a.valid and abs(np.linalg.norm(a.quaternion) - 1) < 1e-6 and a.quaternion[0] >= 0
            np.testing.assert_allclose(a.quaternion, b.quaternion, atol=1e-5)
            np.testing.assert_allclose(a.position, b.position, atol=1e-6)
