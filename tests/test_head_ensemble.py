"""Pose-head ensembles: the rotation average and vote, the ensemble module, merging refit checkpoints,
and the trainer's refusal to train one."""

import math

import numpy as np
import pytest
import torch

from vihope.checkpoint import load_checkpoint, load_model, model_payload, save_checkpoint
from vihope.cli.ensemble import main as ensemble_main
from vihope.data.synthetic import render_frame, synthetic_objects
from vihope.ensemble import extract_head_member, merge_head_members
from vihope.estimator import ViHOPE
from vihope.geometry import quat_from_axis_angle
from vihope.metrics import angular_error_deg
from vihope.models import ModelConfig, build_model
from vihope.models.head_ensemble import PoseHeadEnsemble, robust_mean_rotation
from vihope.models.pose_heads import PoseHeads
from vihope.models.rotation import mean_quat_torch
from vihope.preprocess import PreprocessConfig
from vihope.train import TrainConfig, Trainer

PC = PreprocessConfig(crop_size=32, max_depth_points=256, max_tactile_points=64)
K = np.array([[115.2, 0.0, 31.5], [0.0, 115.2, 31.5], [0.0, 0.0, 1.0]])


def _axis_angle(axis, deg) -> torch.Tensor:
    return torch.from_numpy(quat_from_axis_angle(np.asarray(axis, dtype=float), math.radians(deg)))


def _angle_deg(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(angular_error_deg(a.detach().double().numpy()[None], b.detach().double().numpy()[None])[0])


def test_mean_quat_is_sign_invariant_and_symmetric():
    q = _axis_angle([0.3, -0.5, 0.8], 40.0)
    same = mean_quat_torch(torch.stack([q, -q, q])[None])[0]
    assert _angle_deg(same, q) < 1e-6 and same[0] >= 0
    # +-20 deg about z average to the identity; a weight of 0 drops a member
    pair = torch.stack([_axis_angle([0, 0, 1], 20.0), _axis_angle([0, 0, 1], -20.0), _axis_angle([1, 0, 0], 170.0)])
    assert _angle_deg(mean_quat_torch(pair[None], torch.tensor([[1.0, 1.0, 0.0]]))[0], _axis_angle([1, 0, 0], 0)) < 1e-6
    with pytest.raises(ValueError, match=r"\(\.\.\., K, 4\)"):
        mean_quat_torch(torch.zeros(3, 3))
    with pytest.raises(ValueError, match="weights must be"):
        mean_quat_torch(pair[None], torch.ones(1, 2))


def test_robust_mean_rotation_outvotes_a_wrong_member():
    near = [_axis_angle([0, 0, 1], 10.0), _axis_angle([0, 0, 1], -10.0)]
    wrong = _axis_angle([1, 0, 0], 120.0)
    quats = torch.stack([wrong, *near])[None]
    identity = _axis_angle([1, 0, 0], 0.0)
    # the plain average is pulled far off by the one wrong member
    assert _angle_deg(mean_quat_torch(quats)[0], identity) > 20.0
    voted = robust_mean_rotation(quats, inlier_deg=90.0)[0]
    assert _angle_deg(voted, identity) < 1e-6
    # inlier 0 keeps the medoid alone (the first of the two tied near members); 180 averages all
    assert _angle_deg(robust_mean_rotation(quats, 0.0)[0], near[0]) < 1e-6
    np.testing.assert_allclose(robust_mean_rotation(quats, 180.0), mean_quat_torch(quats), atol=1e-9)
    with pytest.raises(ValueError, match=r"\(B, K, 4\)"):
        robust_mean_rotation(quats[0], 90.0)


def test_ensemble_of_copies_equals_one_head_and_positions_average():
    torch.manual_seed(0)
    one = PoseHeads(12, (16, 8))
    ens = PoseHeadEnsemble(3, 12, (16, 8))
    for m in ens.members:
        m.load_state_dict(one.state_dict())
    x, mu, sigma = torch.randn(5, 12), torch.randn(5, 3), torch.rand(5) + 0.5
    with torch.no_grad():
        p1, q1 = one(x, mu, sigma)
        pe, qe = ens(x, mu, sigma)
    torch.testing.assert_close(pe, p1)
    assert max(_angle_deg(a, b) for a, b in zip(qe.double(), q1.double())) < 0.05
    ens.members[1].reset_parameters(seed=7)
    ens.members[2].input_mean.fill_(0.3)
    with torch.no_grad():
        positions, quats = ens.member_outputs(x, mu, sigma)
        for k, member in enumerate(ens.members):     # the batched pass equals each member's own
            p_k, q_k = member(x, mu, sigma)
            torch.testing.assert_close(positions[:, k], p_k)
            torch.testing.assert_close(quats[:, k], q_k)
        torch.testing.assert_close(ens(x, mu, sigma)[0], positions.mean(dim=1))
        one_row = ens.member_outputs(x[:1], mu[:1], sigma[:1])    # batch 1 takes one wide product instead
        torch.testing.assert_close(one_row[0], positions[:1])
        torch.testing.assert_close(one_row[1], quats[:1])
    ens.double()        # the stacked weights follow a change of dtype (or device)
    with torch.no_grad():
        torch.testing.assert_close(ens(x.double(), mu.double(), sigma.double())[0], positions.double().mean(dim=1))
    with pytest.raises(ValueError, match=r"expects \(B, 12\) features"):
        ens(torch.zeros(2, 5), mu[:2], sigma[:2])
    with pytest.raises(ValueError, match="not trained as one"):
        ens.reset_parameters(seed=1)
    with pytest.raises(ValueError, match=">= 2 members"):
        PoseHeadEnsemble(1, 12, (16, 8))
    with pytest.raises(ValueError, match="at least one hidden layer"):
        PoseHeadEnsemble(2, 12, ())


@pytest.mark.parametrize("kw, match", [
    (dict(head_members=0), "head_members must be an integer"),
    (dict(head_members=2, rotation_hypotheses=2), "needs rotation_hypotheses = 1"),
    (dict(head_members=2, kind="voxel_cnn"), "needs a pose model"),
    (dict(head_inlier_deg=200.0), "head_inlier_deg must be a number in"),
])
def test_model_config_rejects_bad_ensembles(kw, match):
    with pytest.raises(ValueError, match=match):
        ModelConfig(**kw)


def _refit_like(path, seed: int, base_seed: int = 0, config: ModelConfig = ModelConfig()):
    """A checkpoint sharing ``base_seed``'s network with heads drawn from ``seed`` (as refit runs give)."""
    model = build_model(config, seed=base_seed).eval()
    model.heads.reset_parameters(seed=seed)
    save_checkpoint(path, model_payload(model, config, PC, {"object_names": ["box"], "symmetries": [{}],
                                                            "command": f"refit --seed {seed}"}))
    return model


def _frame():
    pose = np.array([0.0, 0.01, 0.4, 0.9, 0.1, 0.3, 0.2])
    pose[3:] /= np.linalg.norm(pose[3:])
    return render_frame(synthetic_objects()[0], pose, K, 64, np.random.default_rng(0), 0.2)[0]


def test_merge_gives_the_members_combined_outputs(tmp_path):
    members = [_refit_like(tmp_path / f"m{s}.pt", s) for s in (1, 2, 3)]
    payload = merge_head_members([tmp_path / f"m{s}.pt" for s in (1, 2, 3)], inlier_deg=45.0)
    save_checkpoint(tmp_path / "ens.pt", payload)
    model, config, _, meta = load_model(tmp_path / "ens.pt")
    assert config.head_members == 3 and config.head_inlier_deg == 45.0
    assert [m["checkpoint"] for m in meta["ensemble_members"]] == [str(tmp_path / f"m{s}.pt") for s in (1, 2, 3)]
    assert [m["command"] for m in meta["ensemble_members"]] == [f"refit --seed {s}" for s in (1, 2, 3)]
    assert meta["object_names"] == ["box"] and meta["command"] is None
    est = ViHOPE(model, config, PC)
    batch = est._batch([_frame()])
    with torch.no_grad():
        out = model(batch, decode=False)
        enc = members[0].encode_inputs(batch)
        latent = members[0].complete(enc["latent_partial"], enc["image_feature"])
        each = [m.pose(latent, enc) for m in members]
    torch.testing.assert_close(out["position"], torch.stack([p for p, _ in each]).mean(dim=0))
    expected = robust_mean_rotation(torch.stack([q for _, q in each], dim=1), 45.0)
    torch.testing.assert_close(out["quaternion"], expected)
    assert est.estimate(_frame()).valid


def test_merge_rejects_members_of_different_networks(tmp_path):
    _refit_like(tmp_path / "a.pt", 1)
    _refit_like(tmp_path / "b.pt", 2, base_seed=5)
    _refit_like(tmp_path / "c.pt", 3, config=ModelConfig(no_vis_mlp=True))
    with pytest.raises(ValueError, match="outside the pose heads; .* differs"):
        merge_head_members([tmp_path / "a.pt", tmp_path / "b.pt"])
    with pytest.raises(ValueError, match=r"share one model config; .*\['no_vis_mlp'\]"):
        merge_head_members([tmp_path / "a.pt", tmp_path / "c.pt"])
    with pytest.raises(ValueError, match="needs 2..16 member checkpoints, got 1"):
        merge_head_members([tmp_path / "a.pt"])
    with pytest.raises(ValueError, match="head_inlier_deg"):
        merge_head_members([tmp_path / "a.pt", tmp_path / "a.pt"], inlier_deg=-1.0)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        merge_head_members([tmp_path / "a.pt", tmp_path / "missing.pt"])
    save_checkpoint(tmp_path / "ens.pt", merge_head_members([tmp_path / "a.pt", tmp_path / "a.pt"]))
    with pytest.raises(ValueError, match="cannot be an ensemble member.*head_members=2"):
        merge_head_members([tmp_path / "a.pt", tmp_path / "ens.pt"])


def test_ensemble_cli_writes_a_loadable_file_and_reports_errors(tmp_path, capsys):
    for s in (1, 2):
        _refit_like(tmp_path / f"m{s}.pt", s)
    assert ensemble_main(["--out", str(tmp_path / "ens.pt"), str(tmp_path / "m1.pt"), str(tmp_path / "m2.pt")]) == 0
    payload = load_checkpoint(tmp_path / "ens.pt")
    assert payload["model_config"]["head_members"] == 2
    assert payload["metadata"]["command"].startswith("vihope-ensemble --out ")
    assert ensemble_main(["--out", str(tmp_path / "bad.pt"), str(tmp_path / "m1.pt")]) == 2
    assert "vihope-ensemble: an ensemble needs 2..16" in capsys.readouterr().err
    assert not (tmp_path / "bad.pt").exists()


def test_extract_gives_back_the_member_the_merge_took(tmp_path):
    members = [_refit_like(tmp_path / f"m{s}.pt", s) for s in (1, 2, 3)]
    save_checkpoint(tmp_path / "ens.pt", merge_head_members([tmp_path / f"m{s}.pt" for s in (1, 2, 3)]))
    assert ensemble_main(["--extract", "1", "--out", str(tmp_path / "one.pt"), str(tmp_path / "ens.pt")]) == 0
    model, config, _, meta = load_model(tmp_path / "one.pt")
    assert config.head_members == 1
    assert meta["command"] == "refit --seed 2" and meta["extracted_from"]["member"] == 1
    assert meta["extract_command"].startswith("vihope-ensemble --extract 1")
    batch = ViHOPE(model, config, PC)._batch([_frame()])
    with torch.no_grad():
        out, want = model(batch, decode=False), members[1](batch, decode=False)
    torch.testing.assert_close(out["position"], want["position"])
    torch.testing.assert_close(out["quaternion"], want["quaternion"])
    # the extracted member merges again with the others into the same ensemble
    again = merge_head_members([tmp_path / "m1.pt", tmp_path / "one.pt", tmp_path / "m3.pt"])
    for k, v in load_checkpoint(tmp_path / "ens.pt")["state_dict"].items():
        torch.testing.assert_close(again["state_dict"][k], v)


def test_extract_rejects_a_single_head_and_a_bad_index(tmp_path, capsys):
    _refit_like(tmp_path / "a.pt", 1)
    save_checkpoint(tmp_path / "ens.pt", merge_head_members([tmp_path / "a.pt", tmp_path / "a.pt"]))
    with pytest.raises(ValueError, match="not a pose-head ensemble"):
        extract_head_member(tmp_path / "a.pt", 0)
    with pytest.raises(ValueError, match=r"integer in \[0, 2\).*got 2"):
        extract_head_member(tmp_path / "ens.pt", 2)
    assert ensemble_main(["--extract", "0", "--out", str(tmp_path / "x.pt"), str(tmp_path / "ens.pt"),
                          str(tmp_path / "a.pt")]) == 2
    assert "--extract takes one ensemble checkpoint, got 2" in capsys.readouterr().err
    assert not (tmp_path / "x.pt").exists()


def test_trainer_refuses_to_train_an_ensemble(tmp_path):
    with pytest.raises(ValueError, match="not trained as one.*vihope-ensemble"):
        Trainer(ModelConfig(head_members=2), TrainConfig(), tmp_path / "no_data", tmp_path / "run", progress=False)


def test_numpy_6d_conversion_equals_the_torch_one():
    from vihope.models.head_ensemble import _quats_from_6d
    from vihope.models.pose_heads import rotation_output_to_quat

    r = torch.randn(256, 6, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    np.testing.assert_allclose(_quats_from_6d(r.numpy()), rotation_output_to_quat(r, "6d").numpy(), atol=1e-12)


def test_frozen_ensemble_keeps_its_weights_and_the_estimator_runs_a_frozen_copy():
    from vihope.models.fusion import inference_copy

    torch.manual_seed(0)
    ens = PoseHeadEnsemble(2, 12, (16, 8))
    x, mu, sigma = torch.randn(3, 12), torch.randn(3, 3), torch.rand(3) + 0.5
    with torch.no_grad():
        before = ens(x, mu, sigma)
        ens.freeze()
        ens.members[0].translation[0].weight.add_(1.0)           # not seen once frozen
        torch.testing.assert_close(ens(x, mu, sigma), before)
        ens._frozen = None                                       # unfrozen again: the change shows
        assert not torch.allclose(ens(x, mu, sigma)[0], before[0])
    config = ModelConfig(head_members=2)
    model = build_model(config, seed=0).eval()
    copy_ = inference_copy(model)
    assert copy_.heads._frozen is not None and getattr(model.heads, "_frozen", None) is None
    est = ViHOPE(model, config, PC)
    assert est._net.heads._frozen is not None
    batch = est._batch([_frame()])
    with torch.no_grad():
        for a, b in zip(model(batch).values(), est._net(batch).values()):
            torch.testing.assert_close(a.float(), b.float(), atol=2e-4, rtol=1e-4)
