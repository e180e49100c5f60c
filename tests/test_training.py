"""Training: stage plans, frozen modules, a tiny run that lowers the losses, logs, checkpoints, resume, CLI."""

import csv
import dataclasses
import json

import numpy as np
import pytest
import torch

from vihope.checkpoint import load_checkpoint
from vihope.cli.train import main as train_main
from vihope.data.dataset import VisuoTactileDataset
from vihope.models import ModelConfig, build_model
from vihope.models.pose_heads import MIN_FEATURE_STD
from vihope.train import TrainConfig, Trainer, plan_stages, preset
from vihope.train.stages import Stage, configure_stage, set_stage_lr, train_step
from vihope.train.feature_cache import head_feature_cache
from vihope.voxels import VoxelConfig

TINY = TrainConfig(ae_epochs=4, gan_epochs=1, pose_epochs=4, e2e_epochs=1, batch_size=16, samples_per_epoch=96,
                   val_samples=16)


@pytest.fixture(scope="module")
def trained(synthetic_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    trainer = Trainer(ModelConfig(), TINY, synthetic_root, out, progress=False, threads=1)
    trainer.run()
    return out, trainer


def test_stage_plans():
    tc = preset("tiny")
    assert [s.name for s in plan_stages(ModelConfig(), tc)] == ["ae", "gan", "pose", "e2e"]
    assert [s.name for s in plan_stages(ModelConfig(no_shape_completion=True), tc)] == ["ae", "pose", "e2e"]
    assert [s.name for s in plan_stages(ModelConfig(kind="vita"), tc)] == ["direct"]
    default = preset("default")
    assert [s.name for s in plan_stages(ModelConfig(), default)] == ["ae", "gan", "pose", "e2e", "refit"]
    assert [s.name for s in plan_stages(ModelConfig(kind="vita"), default)] == ["direct"]
    assert plan_stages(ModelConfig(), default)[-1].lr == default.lr_pose
    assert [s.name for s in plan_stages(ModelConfig(kind="voxel_cnn"), tc)] == ["completion"]
    lrs = {s.name: s.lr for s in plan_stages(ModelConfig(), TrainConfig())}
    assert lrs == {"ae": 1e-3, "gan": 5e-4, "pose": 1e-3, "e2e": 5e-5}


def test_frozen_modules_do_not_change(synthetic_root):
    ds = VisuoTactileDataset(synthetic_root, "train")
    model = build_model(ModelConfig())
    g = torch.Generator().manual_seed(0)
    opts = configure_stage(model, Stage("gan", 1, 5e-4))
    assert set(opts) == {"g", "d"}
    before = {k: v.clone() for k, v in model.state_dict().items()}
    train_step(model, "gan", ds.batch(torch.arange(8)), opts, ds.library, TINY, g)
    after = model.state_dict()
    for name in before:
        changed = not torch.equal(before[name], after[name])
        frozen = name.startswith(("encoder.", "decoder.", "heads."))
        assert changed != frozen or "num_batches" in name or not before[name].is_floating_point(), name


def test_rotation_weight_adds_the_symmetric_rotation_loss(synthetic_root):
    ds = VisuoTactileDataset(synthetic_root, "train")
    batch = ds.batch(torch.arange(8))
    lib = ds.library
    totals = []
    for weight in (0.0, 10.0):
        model = build_model(ModelConfig(), seed=0)  # same initial weights for both weights
        opts = configure_stage(model, Stage("pose", 1, 1e-9))
        tc = TrainConfig(batch_size=8, rotation_weight=weight)
        logs = train_step(model, "pose", batch, opts, lib, tc, torch.Generator().manual_seed(0))
        totals.append(logs)
    # the point-cloud term is the same; the total grows by weight * rotation loss (> 0 for an untrained head)
    assert totals[0]["point"] == pytest.approx(totals[1]["point"], rel=1e-5)
    assert totals[0]["loss"] == pytest.approx(TrainConfig().beta * totals[0]["point"], rel=1e-5)
    assert totals[1]["loss"] > totals[0]["loss"] + 1.0


def test_e2e_completion_learning_rate_scale(synthetic_root):
    ds = VisuoTactileDataset(synthetic_root, "train")
    batch = ds.batch(torch.arange(8))
    model = build_model(ModelConfig(), seed=0)
    opts = configure_stage(model, Stage("e2e", 1, 2e-4), completion_lr_scale=0.0)
    rates = sorted(g["lr"] for o in opts.values() for g in o.param_groups)
    assert rates == [0.0, 0.0, 2e-4]                      # generator and discriminator frozen by lr 0
    before = {k: v.clone() for k, v in model.state_dict().items()}
    train_step(model, "e2e", batch, opts, ds.library, TrainConfig(batch_size=8), torch.Generator().manual_seed(0))
    after = model.state_dict()
    for name in before:
        if not before[name].is_floating_point() or "running" in name or name.startswith("heads.input_"):
            continue                                   # buffers: batch-norm statistics, input standardisation
        changed = not torch.equal(before[name], after[name])
        assert changed == name.startswith(("heads.", "image_encoder.")), name
    set_stage_lr(opts, 1e-3)
    assert sorted(g["lr"] for o in opts.values() for g in o.param_groups) == [0.0, 0.0, 1e-3]
    # scale 1 (the paper's) keeps one parameter group per optimiser, as before the option existed
    paper = configure_stage(build_model(ModelConfig(), seed=0), Stage("e2e", 1, 2e-4))
    assert [len(o.param_groups) for o in paper.values()] == [1, 1]
    old_state = paper["g"].state_dict()                  # a run saved before the option: no lr_scale
    for group in old_state["param_groups"]:
        del group["lr_scale"]
    paper["g"].load_state_dict(old_state)
    set_stage_lr(paper, 3e-4)
    assert [g["lr"] for o in paper.values() for g in o.param_groups] == [3e-4, 3e-4]
    with pytest.raises(ValueError, match="completion_lr_scale"):
        configure_stage(model, Stage("e2e", 1, 2e-4), completion_lr_scale=-1.0)
    with pytest.raises(ValueError, match="e2e_completion_lr_scale"):
        TrainConfig(e2e_completion_lr_scale=-0.5)


def test_alpha_e2e_weights_the_reconstruction_of_the_e2e_stage_only(synthetic_root):
    ds = VisuoTactileDataset(synthetic_root, "train")
    batch = ds.batch(torch.arange(8))
    logs = {}
    for alpha_e2e in (0.0, 100.0):
        for stage in ("gan", "e2e"):
            model = build_model(ModelConfig(), seed=0)
            opts = configure_stage(model, Stage(stage, 1, 1e-9))
            tc = TrainConfig(batch_size=8, alpha_e2e=alpha_e2e)
            with torch.random.fork_rng():
                torch.manual_seed(0)                   # outside a Trainer, the dropout on f_i draws from the global RNG
                logs[alpha_e2e, stage] = train_step(model, stage, batch, opts, ds.library, tc,
                                                    torch.Generator().manual_seed(0))
    gan0, gan100 = logs[0.0, "gan"], logs[100.0, "gan"]
    assert gan0["loss"] == pytest.approx(gan100["loss"], rel=1e-6)          # the cGAN stage keeps alpha
    assert gan0["loss"] == pytest.approx(gan0["g_adv"] + TrainConfig().alpha * gan0["jaccard"], rel=1e-5)
    e0, e100 = logs[0.0, "e2e"], logs[100.0, "e2e"]
    assert e100["loss"] - e0["loss"] == pytest.approx(100.0 * e0["jaccard"], rel=1e-4)
    with pytest.raises(ValueError, match="alpha_e2e"):
        TrainConfig(alpha_e2e=-1.0)


def test_stage_snapshots_and_warm_start_of_an_ablation(trained, synthetic_root, tmp_path):
    out, trainer = trained
    for name in ("ae", "gan", "pose", "e2e"):
        assert (out / f"stage_{name}.pt").exists(), name
    tc = TrainConfig(ae_epochs=0, gan_epochs=0, pose_epochs=1, e2e_epochs=0, batch_size=8, samples_per_epoch=8,
                     val_samples=8)
    warm = Trainer(ModelConfig(no_vis_mlp=True), tc, synthetic_root, tmp_path / "nvm", progress=False, threads=1,
                   init_from=out / "stage_gan.pt", init_modules=["encoder", "decoder", "generator", "image_encoder"])
    source = load_checkpoint(out / "stage_gan.pt")["state_dict"]
    own = warm.model.state_dict()
    assert torch.equal(own["encoder.fc.weight"], source["encoder.fc.weight"])
    assert not any(k.startswith("heads.") for k in warm.warm_start["loaded"])   # not asked for (and another shape)
    warm.run()
    after = warm.model.state_dict()
    gen = [k for k in after if k.startswith("generator.") and after[k].is_floating_point()]
    assert gen and all(torch.equal(after[k], source[k]) for k in gen)     # taken, and frozen in the pose stage
    with pytest.raises(ValueError, match="not modules of this model"):
        Trainer(ModelConfig(), tc, synthetic_root, tmp_path / "bad", progress=False, init_from=out / "stage_gan.pt",
                init_modules=["encoderz"])


def test_tiny_run_lowers_the_losses_and_writes_logs(trained):
    out, trainer = trained
    hist = trainer.history
    ae = [r["jaccard"] for r in hist if r["stage"] == "ae"]
    pose = [r["point"] for r in hist if r["stage"] == "pose"]
    assert ae[-1] < ae[0] - 0.02, ae
    assert pose[-1] < pose[0], pose
    assert len(hist) == 10 and hist[-1]["stage"] == "e2e"
    assert "val_position_cm" in hist[-1] and "val_iou" in hist[-1]
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert len(rows) == 10 and rows[0]["stage"] == "ae"
    assert json.loads((out / "metrics.json").read_text())[-1]["epoch"] == 10
    assert (out / "model.pt").stat().st_size < 20e6


def test_resume_matches_uninterrupted_run(synthetic_root, tmp_path):
    tc = TrainConfig(ae_epochs=1, gan_epochs=1, pose_epochs=2, e2e_epochs=0, batch_size=8, samples_per_epoch=16,
                     val_samples=8)
    full = Trainer(ModelConfig(), tc, synthetic_root, tmp_path / "full", progress=False)
    full.run()
    part = Trainer(ModelConfig(), tc, synthetic_root, tmp_path / "part", progress=False)
    part.run(stop_after=3)                                 # "killed" in the middle of the pose stage
    assert len(part.history) == 3
    resumed = Trainer(ModelConfig(), tc, synthetic_root, tmp_path / "part", progress=False)
    resumed.run(resume=True)
    assert len(resumed.history) == 4
    for (k, a), b in zip(full.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.equal(a, b), k
    with pytest.raises(FileExistsError, match="resume"):
        Trainer(ModelConfig(), tc, synthetic_root, tmp_path / "part", progress=False).run()
    other = TrainConfig(ae_epochs=2, batch_size=8, samples_per_epoch=16)
    with pytest.raises(ValueError, match="another model/train config"):
        Trainer(ModelConfig(), other, synthetic_root, tmp_path / "part", progress=False).run(resume=True)


@pytest.mark.parametrize("kind", ["vita", "densefusion", "voxel_cnn"])
def test_baselines_train(synthetic_root, tmp_path, kind):
    tc = TrainConfig(ae_epochs=1, gan_epochs=0, pose_epochs=1, e2e_epochs=0, batch_size=8, samples_per_epoch=16,
                     val_samples=8)
    trainer = Trainer(ModelConfig(kind=kind), tc, synthetic_root, tmp_path, progress=False)
    last = trainer.run()
    assert last["stage"] == ("completion" if kind == "voxel_cnn" else "direct")
    assert ("val_iou" in last) == (kind == "voxel_cnn")
    if kind != "voxel_cnn":   # the direct stage standardises the heads' inputs too (mu^p, sigma^p in metres)
        std = trainer.model.heads.input_std
        assert not torch.equal(std, torch.ones_like(std))


def test_train_config_validation():
    with pytest.raises(ValueError, match="batch_size"):
        TrainConfig(batch_size=1)
    with pytest.raises(ValueError, match="lr_gan"):
        TrainConfig(lr_gan=0.0)
    with pytest.raises(ValueError, match="unknown preset"):
        preset("huge")
    with pytest.raises(ValueError, match="rotation_weight"):
        TrainConfig(rotation_weight=-1.0)
    assert preset("paper").rotation_weight == 0.0 and preset("default").rotation_weight > 0
    assert TrainConfig.from_dict(TINY.to_dict()) == TINY


def test_cli(synthetic_root, tmp_path, capsys):
    rc = train_main(["--data", str(synthetic_root), "--out", str(tmp_path / "r"), "--preset", "tiny", "--ablation", "no_tactile",
                     "--ae-epochs", "1", "--gan-epochs", "1", "--pose-epochs", "1", "--e2e-epochs", "0",
                     "--samples-per-epoch", "16", "--no-progress", "--export", str(tmp_path / "exp" / "m.pt")])
    assert rc == 0 and (tmp_path / "exp" / "m.pt").exists()
    assert "vihope-no_tactile" in capsys.readouterr().out
    assert train_main(["--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    assert "no dataset manifest" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_main(["--data", str(synthetic_root), "--out", str(tmp_path / "y"), "--ablation", "no_hands"])


def test_training_refuses_objects_longer_than_the_outlier_radius(synthetic_root, tmp_path, capsys):
    size = float(VisuoTactileDataset(synthetic_root, "val", compute_targets=False).library.diameters().max())
    small = ModelConfig(voxel=VoxelConfig(outlier_radius=size / 2))
    with pytest.raises(ValueError, match="m across, more than the partial cloud's outlier radius"):
        Trainer(small, TINY, synthetic_root, tmp_path / "small", progress=False)
    Trainer(ModelConfig(voxel=VoxelConfig(outlier_radius=0.0)), TINY, synthetic_root, tmp_path / "off", progress=False)
    args = ["--data", str(synthetic_root), "--preset", "tiny", "--no-progress"]
    assert train_main(args + ["--out", str(tmp_path / "c1"), "--outlier-radius", f"{size / 2}"]) == 2
    assert "--outlier-radius" in capsys.readouterr().err               # the message names the flag that fixes it
    assert train_main(args + ["--out", str(tmp_path / "c2"), "--outlier-radius", "-1"]) == 2
    assert "VoxelConfig.outlier_radius must be" in capsys.readouterr().err


def test_outlier_radius_problem_names_the_longest_object_only_when_it_does_not_fit(synthetic_root):
    from vihope.data.dataset import outlier_radius_problem

    ds = VisuoTactileDataset(synthetic_root, "val", compute_targets=False)
    diameters = ds.library.diameters()
    longest = ds.object_names[int(np.argmax(diameters))]
    size = float(diameters.max())
    problem = outlier_radius_problem(ds, size / 2)
    assert problem is not None and repr(longest) in problem and f"{size:.3f} m across" in problem
    assert outlier_radius_problem(ds, size * 1.01) is None          # every object fits
    assert outlier_radius_problem(ds, 0.0) is None                  # no gate


def test_pose_heads_standardise_the_metric_inputs(trained, synthetic_root):
    out, trainer = trained
    heads, model = trainer.model.heads, trainer.model
    lo, hi = model.head_geometry_columns            # mu^p (3), sigma^p (1), in metres
    assert hi - lo == 4
    assert torch.all(heads.input_std[lo:hi] < 0.5) and torch.all(heads.input_std[lo:hi] > 0)
    others = torch.cat([heads.input_std[:lo], heads.input_std[hi:]])
    assert torch.equal(others, torch.ones_like(others))    # the pose stage leaves learned features alone
    from vihope.checkpoint import load_model
    loaded, _, _, _ = load_model(out / "model.pt")
    assert torch.equal(loaded.heads.input_mean, heads.input_mean)
    ds = VisuoTactileDataset(synthetic_root, "train")
    assert abs(float(heads.input_mean[lo + 2]) - float(ds.data["mu"][:, 2].float().mean())) < 0.02
    tc = TrainConfig(**{**TINY.to_dict(), "standardize_head_inputs": False, "ae_epochs": 0, "gan_epochs": 0,
                                          "e2e_epochs": 0, "pose_epochs": 1})
    plain = Trainer(ModelConfig(), tc, synthetic_root, out.parent / "plain_heads", progress=False)
    plain.run()
    assert torch.equal(plain.model.heads.input_std, torch.ones_like(plain.model.heads.input_std))
    with pytest.raises(ValueError, match="standardize_head_inputs must be a bool"):
        TrainConfig(standardize_head_inputs=1)
    with pytest.raises(ValueError, match="standardize_frozen_features must be a bool"):
        TrainConfig(standardize_frozen_features="yes")


def test_cli_sets_stage_learning_rates_and_head_standardisation(synthetic_root, tmp_path):
    out = tmp_path / "r"
    rc = train_main(["--data", str(synthetic_root), "--out", str(out), "--preset", "tiny", "--ae-epochs", "1",
                     "--gan-epochs", "1", "--pose-epochs", "1", "--e2e-epochs", "1", "--refit-epochs", "1",
                     "--samples-per-epoch", "16", "--lr-pose", "3e-4", "--lr-e2e", "2e-4",
                     "--no-frozen-feature-standardization", "--no-progress"])
    assert rc == 0
    with open(out / "metrics.csv") as f:
        lrs = {row["stage"]: float(row["lr"]) for row in csv.DictReader(f)}
    assert lrs["pose"] == pytest.approx(3e-4) and lrs["e2e"] == pytest.approx(2e-4) and lrs["ae"] == pytest.approx(1e-3)
    assert lrs["refit"] == pytest.approx(3e-4)                    # the refit stage runs at the pose stage's rate
    from vihope.checkpoint import load_model
    model, _, _, _ = load_model(out / "model.pt")
    lo, hi = model.head_geometry_columns
    std = model.heads.input_std
    assert torch.equal(torch.cat([std[:lo], std[hi:]]), torch.ones(std.shape[0] - (hi - lo)))


def test_refit_stage_trains_fresh_heads_on_the_final_frozen_features(trained, synthetic_root, tmp_path):
    out, _ = trained
    tc = TrainConfig(**{**TINY.to_dict(), "ae_epochs": 0, "gan_epochs": 0, "pose_epochs": 0, "e2e_epochs": 0,
                        "refit_epochs": 3})
    refit = Trainer(ModelConfig(), tc, synthetic_root, tmp_path / "refit", progress=False, threads=1,
                    init_from=out / "stage_e2e.pt")
    start = {k: v.clone() for k, v in refit.model.state_dict().items()}
    refit.run()
    assert [r["stage"] for r in refit.history] == ["refit"] * 3 and (tmp_path / "refit" / "stage_refit.pt").exists()
    assert "val_angular_sym_deg" in refit.history[-1] and "val_iou" in refit.history[-1]
    after = refit.model.state_dict()
    for k, v in after.items():
        if k.startswith("heads."):
            continue
        assert torch.equal(v, start[k]), k                            # everything but the heads is frozen
    assert not torch.equal(after["heads.rotation.0.weight"], start["heads.rotation.0.weight"])
    # the heads restart from the seeded fresh draw, not from the end-to-end heads
    fresh = Trainer(ModelConfig(), tc, synthetic_root, tmp_path / "fresh", progress=False, init_from=out / "stage_e2e.pt")
    fresh.model.heads.reset_parameters(seed=tc.seed + 1)
    assert not torch.equal(fresh.model.heads.rotation[0].weight, start["heads.rotation.0.weight"])
    # and read z-scored frozen features, every column: the statistics are those of the end-to-end
    # network (all samples measured), a learned column never divided by less than MIN_FEATURE_STD
    ds = VisuoTactileDataset(synthetic_root, "train")
    assert len(ds) <= 4096
    feats = head_feature_cache(fresh.model, ds).features
    heads = refit.model.heads
    lo, hi = refit.model.head_geometry_columns
    spread = feats.std(dim=0)
    varying = spread > 1e-3
    z = (feats - heads.input_mean) / heads.input_std
    assert varying.sum() > 100
    assert torch.allclose(z[:, varying].mean(dim=0), torch.zeros(int(varying.sum())), atol=1e-3)
    wide = spread >= MIN_FEATURE_STD
    wide[lo:hi] = True                               # mu^p, sigma^p are always scaled to unit spread
    assert torch.allclose(z[:, wide].std(dim=0), torch.ones(int(wide.sum())), atol=1e-2)
    narrow = varying & ~wide
    assert torch.allclose(heads.input_std[narrow], torch.full((int(narrow.sum()),), MIN_FEATURE_STD))
    metric_only = dataclasses.replace(tc, standardize_frozen_features=False, refit_epochs=1)
    metric = Trainer(ModelConfig(), metric_only, synthetic_root, tmp_path / "metric", progress=False,
                     init_from=out / "stage_e2e.pt")
    metric.run()
    std = metric.model.heads.input_std
    assert torch.equal(torch.cat([std[:lo], std[hi:]]), torch.ones(std.shape[0] - (hi - lo)))


def test_resume_in_the_refit_stage_matches_uninterrupted_run(synthetic_root, tmp_path):
    tc = TrainConfig(ae_epochs=0, gan_epochs=0, pose_epochs=1, e2e_epochs=1, refit_epochs=2, batch_size=8,
                     samples_per_epoch=16, val_samples=8)
    full = Trainer(ModelConfig(), tc, synthetic_root, tmp_path / "full", progress=False)
    full.run()
    part = Trainer(ModelConfig(), tc, synthetic_root, tmp_path / "part", progress=False)
    part.run(stop_after=3)                                 # "killed" after the first refit epoch
    resumed = Trainer(ModelConfig(), tc, synthetic_root, tmp_path / "part", progress=False)
    resumed.run(resume=True)
    assert [r["stage"] for r in resumed.history] == ["pose", "e2e", "refit", "refit"]
    for (k, a), b in zip(full.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.equal(a, b), k
    # a finished run without the refit stage, extended by it on resume: the same weights again
    short = dataclasses.replace(tc, refit_epochs=0)
    Trainer(ModelConfig(), short, synthetic_root, tmp_path / "ext", progress=False).run()
    extended = Trainer(ModelConfig(), tc, synthetic_root, tmp_path / "ext", progress=False)
    extended.run(resume=True)
    assert [r["stage"] for r in extended.history] == ["pose", "e2e", "refit", "refit"]
    for (k, a), b in zip(full.model.state_dict().items(), extended.model.state_dict().values()):
        assert torch.equal(a, b), k
    longer_e2e = dataclasses.replace(tc, e2e_epochs=2, refit_epochs=3)    # the e2e stage had started
    with pytest.raises(ValueError, match="only stages that have not started"):
        Trainer(ModelConfig(), longer_e2e, synthetic_root, tmp_path / "ext", progress=False).run(resume=True)
    with pytest.raises(ValueError, match="another model/train config"):
        Trainer(ModelConfig(), dataclasses.replace(tc, refit_epochs=3, lr_pose=1e-4), synthetic_root, tmp_path / "ext",
                progress=False).run(resume=True)
