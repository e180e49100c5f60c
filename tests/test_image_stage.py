"""ViHOPE's image stage: planned only with the auxiliary head, trains the image encoder and that head
alone, learns rotation from the crop, logs its validation error, and the CLI reaches it."""

import pytest
import torch

from vihope.cli.train import main as train_main
from vihope.data.dataset import VisuoTactileDataset
from vihope.models import ModelConfig, build_model
from vihope.train import TrainConfig, Trainer, plan_stages
from vihope.train.stages import Stage, configure_stage, train_step


def test_the_image_stage_is_planned_with_its_head_only():
    tc = TrainConfig(image_epochs=3)
    names = [s.name for s in plan_stages(ModelConfig(image_pose_head=True), tc)]
    assert names == ["ae", "image", "gan", "pose", "e2e"]
    assert "image" not in [s.name for s in plan_stages(ModelConfig(image_pose_head=True), TrainConfig())]
    with pytest.raises(ValueError, match="image pose head"):
        plan_stages(ModelConfig(), tc)
    with pytest.raises(ValueError, match="image_pose_head"):
        ModelConfig(kind="vita", image_pose_head=True)
    assert "image_pose_head" not in dict(build_model(ModelConfig(), seed=0).named_children())


def test_only_the_image_encoder_and_its_head_learn(synthetic_root):
    ds = VisuoTactileDataset(synthetic_root, "train")
    model = build_model(ModelConfig(image_pose_head=True), seed=0)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    opts = configure_stage(model, Stage("image", 1, 1e-3))
    logs = train_step(model, "image", ds.batch(torch.arange(8)), opts, ds.library, TrainConfig(), torch.Generator())
    assert logs["loss"] > 0 and "rotation" in logs
    for k, v in model.state_dict().items():
        changed = not torch.equal(before[k], v)
        trainable = k.startswith(("image_encoder.", "image_pose_head."))
        if not trainable:
            assert not changed, k
    assert any(not torch.equal(before[k], v) for k, v in model.state_dict().items() if k.startswith("image_pose_head."))


def test_the_image_stage_lowers_its_loss_and_logs_validation(synthetic_root, tmp_path):
    tc = TrainConfig(ae_epochs=0, image_epochs=6, gan_epochs=0, pose_epochs=0, e2e_epochs=0, batch_size=16,
                     samples_per_epoch=64, val_samples=16, augment=False)
    trainer = Trainer(ModelConfig(image_pose_head=True), tc, synthetic_root, tmp_path / "run", progress=False)
    trainer.run()
    hist = trainer.history
    assert [r["stage"] for r in hist] == ["image"] * 6
    assert hist[-1]["loss"] < hist[0]["loss"]
    assert 0.0 <= hist[-1]["val_image_angular_sym_deg"] <= 180.0
    assert "val_image_angular_sym_deg" in (tmp_path / "run" / "metrics.csv").read_text().splitlines()[0]


def test_cli_flags(synthetic_root, tmp_path, capsys):
    code = train_main(["--data", str(synthetic_root), "--out", str(tmp_path / "cli"), "--preset", "tiny", "--image-pose-head",
                       "--image-epochs", "1", "--lr-image", "5e-4", "--rotation-hypotheses", "2", "--ae-epochs", "0",
                       "--gan-epochs", "0", "--pose-epochs", "1", "--e2e-epochs", "0", "--no-progress"])
    assert code == 0
    from vihope.checkpoint import load_model
    _, mc, _, meta = load_model(tmp_path / "cli" / "model.pt")
    assert mc.image_pose_head and mc.rotation_hypotheses == 2
    assert meta["train_config"]["image_epochs"] == 1 and meta["train_config"]["lr_image"] == 5e-4
    assert train_main(["--data", str(synthetic_root), "--out", str(tmp_path / "bad"), "--preset", "tiny",
                       "--image-epochs", "1", "--no-progress"]) == 2
    assert "image pose head" in capsys.readouterr().err
