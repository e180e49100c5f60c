"""The rotation-mode chooser: mode extraction, pose-conditioned features, fitting, checkpoint and inference path."""

import numpy as np
import pytest
import torch

from vihope.checkpoint import load_model, load_model_payload, save_checkpoint
from vihope.data.dataset import VisuoTactileDataset
from vihope.metrics import angular_error_deg
from vihope.models import ModelConfig
from vihope.models.mode_chooser import ModeChooser, candidate_features, chooser_feature_dim
from vihope.models.rotation_bins import rotation_grid, soft_bin_targets
from vihope.models.rotation_modes import top_modes
from vihope.symmetry import Symmetry
from vihope.train.chooser_fit import (ChooserInputs, chooser_from_payload, chooser_inputs, chosen_errors,
                                      fit_mode_chooser, with_mode_chooser)

BINS = 4096
Q1 = np.array([1.0, 0.0, 0.0, 0.0])
Q2 = np.array([0.0, 1.0, 0.0, 0.0])                 # Q1 turned over: 180 deg about x


def _bumps(weights=(0.6, 0.4)) -> np.ndarray:
    t = soft_bin_targets(torch.tensor(np.stack([Q1, Q2])), torch.zeros(2, dtype=torch.long), [Symmetry()], BINS)
    return (weights[0] * t[0] + weights[1] * t[1]).double().numpy()[None]


def test_top_modes_finds_both_bumps_in_order_of_mass():
    modes, desc, valid = top_modes(_bumps(), BINS, 2)
    assert valid.all()
    assert angular_error_deg(Q1[None], modes[:, 0])[0] < 1.0 and angular_error_deg(Q2[None], modes[:, 1])[0] < 1.0
    assert desc[0, 0, 1] > desc[0, 1, 1]                           # log mass: the first mode holds more
    assert np.isclose(np.exp(desc[0, 0, 1]) + np.exp(desc[0, 1, 1]), 1.0, atol=0.02)
    swapped, _, _ = top_modes(_bumps((0.3, 0.7)), BINS, 2)
    assert angular_error_deg(Q2[None], swapped[:, 0])[0] < 1.0    # the larger bump comes first


def test_top_modes_marks_modes_that_do_not_exist():
    p = np.zeros((1, len(rotation_grid(BINS))))
    p[0, 17] = 1.0
    modes, desc, valid = top_modes(p, BINS, 3)
    assert valid.tolist() == [[True, False, False]]
    assert np.array_equal(modes[0, 1], modes[0, 0]) and np.array_equal(desc[0, 2], desc[0, 0])


def test_top_modes_rejects_bad_input():
    with pytest.raises(ValueError, match="expects \\(B, \\d+\\) probabilities"):
        top_modes(np.ones((2, 10)), BINS, 2)
    with pytest.raises(ValueError, match="count >= 1"):
        top_modes(_bumps(), BINS, 0)


def test_candidate_features_put_the_points_in_each_candidates_object_frame():
    t = torch.tensor([[0.0, 0.0, 0.5]], dtype=torch.float64)
    points = t[:, None] + torch.tensor([[[0.05, 0.02, 0.03]]], dtype=torch.float64)
    colors = torch.tensor([[[0.1, 0.2, 0.3]]])
    modes = torch.tensor([[[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]], dtype=torch.float64)   # identity, 180 about x
    desc = torch.tensor([[[-1.0, -0.5, 0.2], [-2.0, -1.5, 0.9]]], dtype=torch.float64)
    f = candidate_features(modes, desc, t, points, torch.ones(1, 1, dtype=torch.bool), colors, cells=2, extent=0.1)
    assert f.shape == (1, 2, chooser_feature_dim(2)) and f.dtype == torch.float32
    grid = f[0, :, :32].reshape(2, 8, 4)
    # identity: (+x, +y, +z) -> cell (1, 1, 1) = 7; flipped about x: (+x, -y, -z) -> cell (1, 0, 0) = 4
    assert grid[0, 7].tolist() == pytest.approx([0.1, 0.2, 0.3, 1.0]) and grid[0].abs().sum() == pytest.approx(1.6)
    assert grid[1, 4].tolist() == pytest.approx([0.1, 0.2, 0.3, 1.0]) and grid[1].abs().sum() == pytest.approx(1.6)
    view = f[0, :, 32:35]
    assert view[0].tolist() == pytest.approx([0.0, 0.0, -1.0]) and view[1].tolist() == pytest.approx([0.0, 0.0, 1.0])
    assert f[0, 1, 35:44].tolist() == pytest.approx([1, 0, 0, 0, -1, 0, 0, 0, -1])
    assert f[0, 1, 44:47].tolist() == pytest.approx([-2.0, -1.5, 0.9])
    assert f[0, 1, 47:50].tolist() == pytest.approx([-1.0, -1.0, 0.7])           # relative to the first mode
    with pytest.raises(ValueError, match="expected modes \\(B, K, 4\\)"):
        candidate_features(modes[:, :, :3], desc, t, points, torch.ones(1, 1, dtype=torch.bool), colors, 2, 0.1)


def _learnable(n: int, rng: np.random.Generator) -> ChooserInputs:
    """Three candidates; feature 0 of the right one is 1 (error 0), the others' 0 (error 90 deg)."""
    right = rng.integers(3, size=n)
    feats = rng.normal(size=(n, 3, chooser_feature_dim(1))).astype(np.float32)
    feats[..., 0] = 0.0
    feats[np.arange(n), right, 0] = 1.0
    errors = np.full((n, 3), 90.0, np.float32)
    errors[np.arange(n), right] = 0.0
    return ChooserInputs(torch.from_numpy(feats), torch.from_numpy(errors), torch.ones(n, 3, dtype=torch.bool),
                         np.zeros(n, np.int64), np.arange(n))


def test_fit_learns_a_choice_the_features_carry_and_is_seeded():
    rng = np.random.default_rng(0)
    train, held = _learnable(2048, rng), _learnable(512, rng)
    state = torch.random.get_rng_state()
    chooser, history = fit_mode_chooser(train, cells=1, candidates=3, extent=0.1, epochs=4, batch_size=64, seed=3)
    assert torch.equal(torch.random.get_rng_state(), state)            # the global RNG is left alone
    assert history[-1]["loss"] < 0.2 * history[0]["loss"]
    chosen, index = chosen_errors(chooser, held)
    assert held.errors[:, 0].mean() > 50 and chosen.mean() < 5
    again, _ = fit_mode_chooser(train, cells=1, candidates=3, extent=0.1, epochs=4, batch_size=64, seed=3)
    assert all(torch.equal(a, b) for a, b in zip(chooser.state_dict().values(), again.state_dict().values()))
    with pytest.raises(ValueError, match="candidates per frame"):
        fit_mode_chooser(train, cells=1, candidates=2, extent=0.1)
    with pytest.raises(ValueError, match="batch_size"):
        fit_mode_chooser(_learnable(10, rng), cells=1, candidates=3, extent=0.1)


def test_config_refuses_a_chooser_without_grid_heads():
    with pytest.raises(ValueError, match="mode_chooser chooses among a rotation grid"):
        ModelConfig(mode_chooser=4)
    with pytest.raises(ValueError, match="mode_chooser_candidates"):
        ModelConfig(rotation_representation="bins", mode_chooser=4, mode_chooser_candidates=1)
    with pytest.raises(ValueError, match="mode_chooser_extent"):
        ModelConfig(rotation_representation="bins", mode_chooser=4, mode_chooser_extent=0.0)


@pytest.fixture(scope="module")
def grid_model(tiny_grid_checkpoint, tmp_path_factory):
    """The shared tiny grid-head ViHOPE and a folder for this module's outputs."""
    return tiny_grid_checkpoint, tmp_path_factory.mktemp("chooser")


def test_a_fitted_chooser_round_trips_and_the_eval_forward_returns_its_chosen_mode(synthetic_root, grid_model):
    from vihope.cli.chooser import main as chooser_main
    from vihope.estimator import ViHOPE

    path, out = grid_model
    model, mc, _, _ = load_model(path)
    val = VisuoTactileDataset(synthetic_root, "val", compute_targets=False, voxel=mc.voxel)
    inputs = chooser_inputs(model, val, candidates=3, cells=2, extent=0.15, batch_size=16)
    assert inputs.features.shape == (len(val), 3, chooser_feature_dim(2)) and inputs.errors.shape == (len(val), 3)
    assert chooser_main(["fit", "--checkpoint", str(path), "--data", str(synthetic_root), "--eval",
                         f"{synthetic_root}:val", "--out", str(out / "chosen.pt"), "--cells", "2", "--extent", "0.15",
                         "--epochs", "2", "--batch-size", "16", "--threads", "1"]) == 0
    chosen_model, cmc, _, meta = load_model(out / "chosen.pt")
    assert (cmc.mode_chooser, cmc.mode_chooser_candidates, cmc.mode_chooser_extent) == (2, 3, 0.15)
    assert meta["mode_chooser"]["epochs"] == 2 and f"{synthetic_root}:val" in meta["mode_chooser"]["scores"]
    batch = val.batch(np.arange(len(val)))
    with torch.no_grad():
        base = model(batch)                                   # the heads' first mode (load_model: eval mode)
        out_eval = chosen_model(batch)
        chosen_model.train()
        out_train = chosen_model(batch)
        chosen_model.eval()
        probs = chosen_model.heads.rotation_probabilities(chosen_model.head_features(out_eval["latent"], out_eval),
                                                          out_eval["mu"], out_eval["sigma"])[1]
    assert "rotation_mode" in out_eval and "rotation_mode" not in out_train
    assert np.allclose(out_eval["position"].numpy(), base["position"].numpy(), atol=1e-6)   # position: the heads'
    picked = out_eval["rotation_mode"].numpy()
    modes = top_modes(probs.numpy(), 256, 3)[0]
    q_eval = out_eval["quaternion"].double().numpy()
    assert angular_error_deg(modes[np.arange(len(picked)), picked], q_eval).max() < 1e-3
    first = picked == 0                                        # the first mode is the heads' own decode
    assert angular_error_deg(base["quaternion"].double().numpy()[first], q_eval[first]).max(initial=0.0) < 1e-3
    # the estimator loads it and runs the same path
    est = ViHOPE.from_checkpoint(out / "chosen.pt", trace=False)
    assert est.model_config.mode_chooser == 2
    # a chooser replaces an earlier one in the payload
    again = with_mode_chooser(load_model_payload(out / "chosen.pt"), ModeChooser(1, 2, 0.1))
    save_checkpoint(out / "again.pt", again)
    again_model, again_mc, _, _ = load_model(out / "again.pt")
    assert (again_mc.mode_chooser, again_mc.mode_chooser_candidates) == (1, 2)
    assert again_model.mode_chooser.net[0].weight.shape[1] == chooser_feature_dim(1)


def test_float16_features_store_the_float32_ones_rounded_and_fit_alike(synthetic_root, grid_model):
    path, out = grid_model
    model, mc, _, _ = load_model(path)
    val = VisuoTactileDataset(synthetic_root, "val", compute_targets=False, voxel=mc.voxel)
    full = chooser_inputs(model, val, candidates=3, cells=2, extent=0.15, batch_size=16)
    half = chooser_inputs(model, val, candidates=3, cells=2, extent=0.15, batch_size=16, feature_dtype=torch.float16)
    assert half.features.dtype == torch.float16 and full.features.dtype == torch.float32
    assert torch.equal(half.features, full.features.half()) and torch.equal(half.errors, full.errors)
    a, _ = fit_mode_chooser(full, cells=2, candidates=3, extent=0.15, epochs=2, batch_size=4, seed=1)
    b, _ = fit_mode_chooser(half, cells=2, candidates=3, extent=0.15, epochs=2, batch_size=4, seed=1)
    assert torch.allclose(a.input_mean, b.input_mean, atol=1e-2)
    assert all(torch.allclose(x, y, atol=0.05) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    chosen, _ = chosen_errors(b, half)
    assert chosen.shape == (len(val),) and np.all(chosen >= half.errors.min(1).values.numpy() - 1e-6)
    with pytest.raises(ValueError, match="feature_dtype must be one of"):
        chooser_inputs(model, val, candidates=3, cells=2, extent=0.15, feature_dtype=torch.int8)


def test_cli_names_a_bad_eval_pair(synthetic_root, grid_model, capsys):
    from vihope.cli.chooser import main as chooser_main

    assert chooser_main(["fit", "--checkpoint", str(grid_model[0]), "--data", str(synthetic_root), "--eval", "val",
                         "--out", str(grid_model[1] / "x.pt")]) == 2
    assert "root:split" in capsys.readouterr().err


def test_heads_give_the_grid_probabilities_they_decode():
    from vihope.models.head_ensemble import PoseHeadEnsemble
    from vihope.models.pose_heads import PoseHeads
    from vihope.models.rotation_bins import probabilities_to_quat

    torch.manual_seed(0)
    f, mu, sigma = torch.randn(5, 12), torch.randn(5, 3), torch.rand(5) + 0.5
    ens = PoseHeadEnsemble(2, 12, (16,), "bins", bins=256)
    with torch.no_grad():
        position, p = ens(f, mu, sigma, probabilities=True)
        members = [torch.softmax(m(f, mu, sigma, all_hypotheses=True)["rotation_logits"].double(), dim=1)
                   for m in ens.members]
        pos_default, q_default = ens(f, mu, sigma)
    assert p.dtype == torch.float64 and torch.allclose(p.sum(1), torch.ones(5, dtype=torch.float64))
    assert torch.allclose(p, (members[0] + members[1]) / 2, atol=1e-6)
    assert torch.allclose(position, pos_default)
    assert angular_error_deg(probabilities_to_quat(p, 256).numpy(), q_default.double().numpy()).max() < 1e-3
    single = PoseHeads(12, (16,), "bins", bins=256)
    with torch.no_grad():
        assert torch.allclose(single(f, mu, sigma, probabilities=True)[1].sum(1), torch.ones(5, dtype=torch.float64))
    with pytest.raises(ValueError, match="needs grid \\('bins'\\) heads"):
        PoseHeads(12, (16,))(f, mu, sigma, probabilities=True)


def test_merged_choosers_average_their_scores_and_refuse_strangers(synthetic_root, grid_model, capsys):
    from vihope.cli.chooser import main as chooser_main
    from vihope.models.mode_chooser import merge_choosers

    path, out = grid_model
    model, mc, _, _ = load_model(path)
    val = VisuoTactileDataset(synthetic_root, "val", compute_targets=False, voxel=mc.voxel)
    inputs = chooser_inputs(model, val, candidates=3, cells=2, extent=0.15, batch_size=16)
    a, _ = fit_mode_chooser(inputs, cells=2, candidates=3, extent=0.15, epochs=1, batch_size=4, seed=1)
    b, _ = fit_mode_chooser(inputs, cells=2, candidates=3, extent=0.15, epochs=1, batch_size=4, seed=2)
    merged = merge_choosers([a, b])
    assert merged.members == 2
    with torch.no_grad():
        sa, sb, sm = (c.scores(inputs.features, inputs.valid) for c in (a, b, merged))
    valid = inputs.valid
    assert torch.allclose(sm[valid], (sa[valid] + sb[valid]) / 2, atol=1e-5) and torch.all(torch.isinf(sm[~valid]))
    assert merge_choosers([merged, a]).members == 3
    sub = ChooserInputs(inputs.features[:8], inputs.errors[:8], inputs.valid[:8], inputs.object_id[:8],
                        inputs.traj_seed[:8])
    other, _ = fit_mode_chooser(sub, cells=2, candidates=3, extent=0.15, epochs=1, batch_size=4, seed=1)
    with pytest.raises(ValueError, match="standardises its features otherwise"):
        merge_choosers([a, other])
    with pytest.raises(ValueError, match="cells, candidates, extent"):
        merge_choosers([a, ModeChooser(1, 3, 0.15)])
    with pytest.raises(ValueError, match="mode_chooser_members"):
        ModelConfig(rotation_representation="bins", mode_chooser_members=2)
    # the CLI: one checkpoint whose eval forward picks the merged scores' best candidate
    files = []
    for name, chooser in (("a", a), ("b", b)):
        save_checkpoint(out / f"m_{name}.pt", with_mode_chooser(load_model_payload(path), chooser))
        files.append(str(out / f"m_{name}.pt"))
    assert chooser_main(["merge", "--out", str(out / "merged.pt"), *files]) == 0
    merged_model, mmc, _, meta = load_model(out / "merged.pt")
    assert mmc.mode_chooser_members == 2 and meta["mode_chooser"]["members"] == files
    alone = chooser_from_payload(load_model_payload(out / "merged.pt"))   # the chooser without the network
    with torch.no_grad():
        assert torch.equal(alone.scores(inputs.features, inputs.valid), sm)
    assert chooser_from_payload(load_model_payload(path)) is None
    with torch.no_grad():
        picked = merged_model(val.batch(np.arange(len(val))))["rotation_mode"]
    assert torch.equal(picked, sm.argmax(1))
    stranger = load_model_payload(out / "m_b.pt")
    key = next(k for k in stranger["state_dict"] if not k.startswith("mode_chooser."))
    stranger["state_dict"][key] = stranger["state_dict"][key] + 1
    save_checkpoint(out / "stranger.pt", stranger)
    assert chooser_main(["merge", "--out", str(out / "x.pt"), files[0], str(out / "stranger.pt")]) == 2
    assert "another network" in capsys.readouterr().err
