"""The cached pose stage: same features and the same loss as the uncached stage, a run that learns,
frozen shape metrics, resume, and the per-stage learning-rate schedule."""

import math

import pytest
import torch

from vihope.data.dataset import VisuoTactileDataset
from vihope.models import ModelConfig, build_model
from vihope.train import TrainConfig, Trainer
from vihope.train.config import stage_lr
from vihope.train.feature_cache import (cached_pose_step, head_feature_cache, supports_feature_cache,
                                        validate_cached)
from vihope.train.stages import Stage, configure_stage, train_step

NO_AUG = TrainConfig(batch_size=8, augment=False)


def test_cached_features_are_the_heads_inputs(synthetic_root):
    ds = VisuoTactileDataset(synthetic_root, "train")
    model = build_model(ModelConfig(), seed=0)
    model.train()
    cache = head_feature_cache(model, ds, batch_size=5)
    assert len(cache) == len(ds) and cache.features.shape == (len(ds), model.heads.in_dim)
    assert model.training and model.image_encoder.training            # modes restored
    model.eval()
    with torch.no_grad():
        batch = ds.batch(torch.arange(6))
        enc = model.encode_inputs(batch)
        direct = model.head_features(model.complete(enc["latent_partial"], enc["image_feature"]), enc)
    torch.testing.assert_close(cache.features[:6], direct, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(cache.pose[:6], batch["pose"].float())
    assert torch.equal(cache.object_id[:6], batch["object_id"].long())
    assert len(head_feature_cache(model, ds, max_samples=4)) == 4


def test_cached_step_matches_the_uncached_pose_step(synthetic_root):
    ds = VisuoTactileDataset(synthetic_root, "train")
    idx = torch.arange(8)
    results = []
    for cached in (False, True):
        model = build_model(ModelConfig(), seed=0)
        opts = configure_stage(model, Stage("pose", 1, 1e-3))
        g = torch.Generator().manual_seed(3)
        if cached:
            cache = head_feature_cache(model, ds)
            logs = cached_pose_step(model, cache.batch(idx), opts["g"], ds.library, NO_AUG, g)
        else:
            logs = train_step(model, "pose", ds.batch(idx), opts, ds.library, NO_AUG, g)
        results.append((logs, {k: v.clone() for k, v in model.heads.state_dict().items()}))
    (plain, w_plain), (fast, w_fast) = results
    assert fast["loss"] == pytest.approx(plain["loss"], rel=1e-5)
    assert fast["point"] == pytest.approx(plain["point"], rel=1e-5)
    for k in w_plain:
        torch.testing.assert_close(w_fast[k], w_plain[k], rtol=0, atol=1e-4)   # a tenth of one Adam step


def test_cached_pose_stage_learns_and_keeps_shape_metrics(synthetic_root, tmp_path):
    tc = TrainConfig(ae_epochs=2, gan_epochs=1, pose_epochs=6, e2e_epochs=0, batch_size=8, samples_per_epoch=48,
                     val_samples=8, lr_schedule="cosine")
    trainer = Trainer(ModelConfig(), tc, synthetic_root, tmp_path / "run", progress=False, threads=1)
    trainer.run()
    pose = [r for r in trainer.history if r["stage"] == "pose"]
    assert len(pose) == 6 and pose[-1]["point"] < pose[0]["point"]
    assert len({r["val_iou"] for r in pose}) == 1                     # completion is frozen in this stage
    assert [r["lr"] for r in pose] == pytest.approx([stage_lr(1e-3, e, 6, "cosine") for e in range(6)])
    # the logged validation equals a full validation pass of the trained model
    val = VisuoTactileDataset(synthetic_root, "val").evenly_spaced(8)      # val_samples, spread over the split
    cache = head_feature_cache(trainer.model, val)
    assert validate_cached(trainer.model, cache, val.library)["val_position_cm"] == \
        pytest.approx(pose[-1]["val_position_cm"], rel=1e-6)


def test_cached_pose_stage_resumes_bit_for_bit(synthetic_root, tmp_path):
    tc = TrainConfig(ae_epochs=1, gan_epochs=0, pose_epochs=3, e2e_epochs=0, batch_size=8, samples_per_epoch=16,
                     val_samples=8, lr_schedule="cosine")
    full = Trainer(ModelConfig(no_shape_completion=True), tc, synthetic_root, tmp_path / "full", progress=False)
    full.run()
    part = Trainer(ModelConfig(no_shape_completion=True), tc, synthetic_root, tmp_path / "part", progress=False)
    part.run(stop_after=2)
    resumed = Trainer(ModelConfig(no_shape_completion=True), tc, synthetic_root, tmp_path / "part", progress=False)
    resumed.run(resume=True)
    for (k, a), b in zip(full.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.equal(a, b), k


def test_baselines_have_no_cache_and_config_checks():
    assert supports_feature_cache(build_model(ModelConfig()))
    assert not supports_feature_cache(build_model(ModelConfig(kind="vita")))
    with pytest.raises(ValueError, match="no frozen-input/pose-head split"):
        head_feature_cache(build_model(ModelConfig(kind="vita")), None)
    with pytest.raises(ValueError, match="lr_schedule must be one of"):
        TrainConfig(lr_schedule="step")
    with pytest.raises(ValueError, match="cache_pose_features must be a bool"):
        TrainConfig(cache_pose_features="yes")
    assert stage_lr(0.1, 0, 10, "constant") == stage_lr(0.1, 9, 10, "constant") == 0.1
    assert stage_lr(0.1, 0, 10, "cosine") == 0.1 and stage_lr(0.1, 5, 10, "cosine") == pytest.approx(0.05)
    assert stage_lr(0.1, 9, 10, "cosine") == pytest.approx(0.1 * 0.5 * (1 + math.cos(math.pi * 0.9)))


def test_a_run_from_before_the_new_fields_resumes(synthetic_root, tmp_path):
    import json

    from vihope.checkpoint import load_checkpoint, save_checkpoint

    tc = TrainConfig(ae_epochs=2, gan_epochs=0, pose_epochs=0, e2e_epochs=0, batch_size=8, samples_per_epoch=16,
                     val_samples=8)
    Trainer(ModelConfig(no_shape_completion=True), tc, synthetic_root, tmp_path / "old", progress=False).run(stop_after=1)
    path = tmp_path / "old" / "checkpoint.pt"
    payload = load_checkpoint(path)
    identity = json.loads(payload["train_state"]["identity"])
    for key in ("cache_pose_features", "lr_schedule"):             # as written by release 3
        del identity["train_config"][key]
    payload["train_state"]["identity"] = json.dumps(identity)
    save_checkpoint(path, payload)
    resumed = Trainer(ModelConfig(no_shape_completion=True), tc, synthetic_root, tmp_path / "old", progress=False)
    resumed.run(resume=True)
    assert len(resumed.history) == 2
