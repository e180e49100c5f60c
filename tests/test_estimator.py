"""Checkpoint files and the inference API: round trip, invalid frames, bad inputs, latency, eval CLI."""

import json

import numpy as np
import pytest
import torch

from vihope.checkpoint import CHECKPOINT_FORMAT_VERSION, load_checkpoint, model_payload, save_checkpoint
from vihope.cli.eval import main as eval_main
from vihope.data.synthetic import make_synthetic_dataset, render_frame, synthetic_objects
from vihope.estimator import ViHOPE, load_estimator, measure_latency, resolve_checkpoint, shipped_checkpoints
from vihope.frame import VisuoTactileFrame
from vihope.models import ModelConfig, build_model
from vihope.preprocess import PreprocessConfig
from vihope.train import TrainConfig, Trainer

PC = PreprocessConfig(crop_size=32, max_depth_points=256, max_tactile_points=64)
K = np.array([[115.2, 0.0, 31.5], [0.0, 115.2, 31.5], [0.0, 0.0, 1.0]])


def _save(path, config: ModelConfig, seed: int = 0):
    model = build_model(config, seed=seed)
    model.eval()
    save_checkpoint(path, model_payload(model, config, PC, {"object_names": ["box"], "symmetries": [{}]}))
    return model


def _frames(n: int = 4) -> list[VisuoTactileFrame]:
    obj = synthetic_objects()[0]
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        pose = np.array([0.0, 0.01 * i, 0.4, 0.9, 0.1, 0.3, 0.2])
        pose[3:] /= np.linalg.norm(pose[3:])
        out.append(render_frame(obj, pose, K, 64, rng, 0.2)[0])
    return out


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    path = tmp_path_factory.mktemp("ck") / "vihope.pt"
    _save(path, ModelConfig())
    return path


def test_round_trip_gives_identical_outputs(ckpt):
    frames = _frames(2)
    model = build_model(ModelConfig(), seed=0).eval()
    direct = ViHOPE(model, ModelConfig(), PC).estimate(frames[0])
    loaded = ViHOPE.from_checkpoint(ckpt).estimate(frames[0])
    np.testing.assert_array_equal(direct.position, loaded.position)
    np.testing.assert_array_equal(direct.quaternion, loaded.quaternion)
    np.testing.assert_array_equal(direct.voxels, loaded.voxels)


def test_estimate_outputs(ckpt):
    est = load_estimator(ckpt)
    out = est.estimate(_frames(1)[0])
    assert out.valid and out.reason == ""
    assert out.position.shape == (3,) and out.quaternion.shape == (4,)
    assert out.quaternion[0] >= 0 and np.linalg.norm(out.quaternion) == pytest.approx(1.0)
    assert out.voxels.shape == (32, 32, 32) and out.voxels.dtype == bool
    assert out.latent.shape == (128,) and out.centroid.shape == (3,) and out.scale > 0 and out.latency_ms > 0
    assert est.object_names == ["box"] and est.predicts_pose and est.predicts_shape


def test_batch_matches_single(ckpt):
    est = ViHOPE.from_checkpoint(ckpt)
    frames = _frames(3)
    batch = est.estimate_batch(frames)
    for f, b in zip(frames, batch):
        s = est.estimate(f)
        np.testing.assert_allclose(s.position, b.position, atol=1e-5)
        np.testing.assert_allclose(s.quaternion, b.quaternion, atol=1e-5)
    assert est.estimate_batch([]) == []


def test_invalid_frame_and_bad_inputs(ckpt):
    est = ViHOPE.from_checkpoint(ckpt)
    h = w = 64
    empty = VisuoTactileFrame(np.zeros((h, w, 3), np.uint8), np.zeros((h, w), np.float32), np.zeros((h, w), bool), K)
    out = est.estimate(empty)
    assert not out.valid and "points" in out.reason
    few = VisuoTactileFrame(empty.rgb, empty.depth, empty.mask, K, np.full((2, 3), 0.4, np.float32))
    assert not est.estimate(few).valid
    with pytest.raises(ValueError, match="VisuoTactileFrame"):
        est.estimate(np.zeros((64, 64, 3)))
    with pytest.raises(ValueError, match="intrinsics"):
        VisuoTactileFrame(empty.rgb, empty.depth, empty.mask, np.full((3, 3), np.nan))
    with pytest.raises(TypeError):
        load_estimator(ckpt, colour="red")
    with pytest.raises(ValueError, match="num_threads"):
        ViHOPE.from_checkpoint(ckpt, num_threads=0)


def test_checkpoint_errors(ckpt, tmp_path):
    raw = ckpt.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(raw[:-100])
    with pytest.raises(ValueError, match="truncated"):
        ViHOPE.from_checkpoint(tmp_path / "trunc.pt")
    flipped = bytearray(raw)
    flipped[-50] ^= 0xFF
    (tmp_path / "flip.pt").write_bytes(bytes(flipped))
    with pytest.raises(ValueError, match="corrupted"):
        load_checkpoint(tmp_path / "flip.pt")
    first, rest = raw.split(b"\n", 1)
    header, payload = rest.split(b"\n", 1)
    h = json.loads(header)
    h["format_version"] = CHECKPOINT_FORMAT_VERSION + 1
    (tmp_path / "v2.pt").write_bytes(first + b"\n" + json.dumps(h).encode() + b"\n" + payload)
    with pytest.raises(ValueError, match="format_version 2.*v2.pt|v2.pt.*format_version 2"):
        ViHOPE.from_checkpoint(tmp_path / "v2.pt")
    torch.save({"a": 1}, tmp_path / "plain.pt")
    with pytest.raises(ValueError, match="not a ViHOPE checkpoint"):
        ViHOPE.from_checkpoint(tmp_path / "plain.pt")
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        ViHOPE.from_checkpoint(tmp_path / "missing.pt")
    save_checkpoint(tmp_path / "nomodel.pt", {"metadata": {}})
    with pytest.raises(ValueError, match="model_config"):
        ViHOPE.from_checkpoint(tmp_path / "nomodel.pt")


def test_default_checkpoint_resolves_or_names_the_path():
    try:
        est = ViHOPE.from_checkpoint()
    except FileNotFoundError as e:
        assert "checkpoints/vihope_default.pt" in str(e)
    else:
        assert est.predicts_pose


def test_shipped_checkpoints_load_by_name(monkeypatch, tmp_path):
    names = shipped_checkpoints()
    assert {"vihope_default", "no_vis_gan", "densefusion", "vita"} <= set(names)
    est = ViHOPE.from_checkpoint("no_vis_gan")
    assert est.model_config.no_vis_gan and est.predicts_pose
    assert resolve_checkpoint("vihope_default") == resolve_checkpoint(None)
    with pytest.raises(FileNotFoundError, match="'no_such_model'.*shipped: .*no_vis_gan"):
        ViHOPE.from_checkpoint("no_such_model")
    from vihope.checkpoint import load_model          # the model loader reads paths the same way
    assert load_model("no_vis_gan")[1].no_vis_gan and load_model(None)[1] == ViHOPE.from_checkpoint().model_config
    with pytest.raises(FileNotFoundError, match="shipped: "):
        load_model("no_such_model")
    from vihope.train.evaluation import evaluate_checkpoint
    with pytest.raises(FileNotFoundError, match="shipped: "):      # vihope-eval --checkpoint takes names too
        evaluate_checkpoint("no_such_model", tmp_path)
    monkeypatch.chdir(tmp_path)        # a file in the working folder wins over a shipped name
    (tmp_path / "no_vis_gan").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a ViHOPE checkpoint|truncated|corrupted"):
        ViHOPE.from_checkpoint("no_vis_gan")


def test_shape_only_model_gives_invalid_pose_with_voxels(tmp_path):
    path = tmp_path / "vc.pt"
    _save(path, ModelConfig(kind="voxel_cnn"))
    out = load_estimator(path).estimate(_frames(1)[0])
    assert not out.valid and "shape only" in out.reason and out.voxels.shape == (32, 32, 32)


@pytest.mark.parametrize("kind", ["vita", "densefusion"])
def test_baseline_checkpoints_load_generically(tmp_path, kind):
    path = tmp_path / f"{kind}.pt"
    _save(path, ModelConfig(kind=kind))
    out = load_estimator(path).estimate(_frames(1)[0])
    assert out.valid and out.voxels is None and out.quaternion[0] >= 0


def test_measure_latency(ckpt):
    res = measure_latency(ViHOPE.from_checkpoint(ckpt), _frames(4), n=5, warmup=1)
    assert set(res) >= {"median_ms_batch1", "throughput_fps_batch_B", "batch_size"}
    assert res["median_ms_batch1"] > 0 and res["throughput_fps_batch_B"] > 0 and res["batch_size"] == 4
    with pytest.raises(ValueError, match="at least one frame"):
        measure_latency(ViHOPE.from_checkpoint(ckpt), [])


def test_compare_latency_names_the_slower_estimator(ckpt):
    import time

    from vihope.timing import compare_latency

    est = ViHOPE.from_checkpoint(ckpt)

    class Slower:
        """The same estimator, 100 ms slower a call: a margin that a loaded machine's noise (the test
        suite on 2 busy cores: 47 +- 15 ms a call seen) cannot close."""

        def estimate(self, frame):
            time.sleep(0.1)
            return est.estimate(frame)

        def estimate_batch(self, frames):
            time.sleep(0.1)
            return est.estimate_batch(frames)

    frames = _frames(3)
    res = compare_latency(est, Slower(), frames, rounds=3, per_round=4, warmup=1)
    assert res["baseline"]["median_ms_batch1"] >= res["candidate"]["median_ms_batch1"] + 50
    assert res["ratio_range"][1] < 1 and res["ratio_range"][0] <= res["ratio_median"] <= res["ratio_range"][1]
    assert len(res["candidate"]["round_medians_ms"]) == 3 and res["batch_size"] == 3
    with pytest.raises(ValueError, match="rounds must be a positive integer"):
        compare_latency(est, est, frames, rounds=0)
    with pytest.raises(ValueError, match="at least one frame"):
        compare_latency(est, est, [])


def test_eval_cli_writes_tables(tmp_path, capsys):
    root = make_synthetic_dataset(tmp_path / "data", {"train": 2, "val": 1, "test": 1}, frames_per_trajectory=3)
    tc = TrainConfig(ae_epochs=1, gan_epochs=1, pose_epochs=1, e2e_epochs=0, batch_size=8, samples_per_epoch=16,
                     val_samples=8)
    Trainer(ModelConfig(), tc, root, tmp_path / "v", progress=False).run()
    Trainer(ModelConfig(kind="voxel_cnn"), tc, root, tmp_path / "c", progress=False).run()
    Trainer(ModelConfig(no_point_cloud=True), tc, root, tmp_path / "npc", progress=False).run()
    rc = eval_main(["--data", str(root), "--out", str(tmp_path / "rep"), "--tactile-sweep", "0,10",
                    "--checkpoint", str(tmp_path / "v" / "model.pt"), str(tmp_path / "c" / "model.pt"),
                    str(tmp_path / "npc" / "model.pt")])
    assert rc == 0
    text = (tmp_path / "rep" / "report.md").read_text()
    # No-Point-Cloud has no 0-tactile-point run (nothing would be left): its cell reads "-"
    assert "| No-Point-Cloud | - |" in text
    assert "Table I" in text and "Watkins-Valls-style" in text and "Table II" in text and "±" in text
    assert (tmp_path / "rep" / "occlusion_position.png").stat().st_size > 0
    res = json.loads((tmp_path / "rep" / "results.json").read_text())
    assert res["methods"][0]["name"] == "ViHOPE" and "0" in res["methods"][0]["tactile_sweep"]
    pos = res["methods"][0]["position_cm"]              # the interval as a number beside its printed form
    assert pos["ci95_half"] > 0 and pos["ci95"] == f"{pos['mean']:.3f} ± {pos['ci95_half']:.3f}"
    assert "Paired against ViHOPE" in text and 0 < res["paired"]["No-Point-Cloud"]["frames"] <= res["methods"][0]["n"]
    assert eval_main(["--data", str(root), "--out", str(tmp_path / "r2"), "--checkpoint", "nope.pt"]) == 2


def test_paired_section_matches_frames_across_models_and_clusters_by_trajectory():
    from vihope.train.evaluation import _paired_section

    rng = np.random.default_rng(0)
    n = 12                                               # 3 trajectories x 4 frames, one object
    ref = {"object_id": np.zeros(n, np.int64), "traj_seed": np.repeat([5, 6, 7], 4),
           "frame_index": np.tile(np.arange(4), 3)}
    for m in ("position_cm", "angular_sym_deg", "add_s_cm"):
        ref[m] = rng.uniform(0.0, 10.0, n)
    order = rng.permutation(n)[:-1]                      # the other model: shuffled, one frame dropped
    other = {k: v[order] for k, v in ref.items()}
    other["angular_sym_deg"] = other["angular_sym_deg"] - 2.0
    md, out = _paired_section([{"name": "A", "samples": ref}, {"name": "B", "samples": other}])
    b = out["B"]
    assert out["reference"] == "A" and b["frames"] == n - 1 and b["trajectories"] == 3
    assert b["position_cm"]["mean"] == pytest.approx(0.0) and b["position_cm"]["ci95"] == pytest.approx(0.0)
    assert b["angular_sym_deg"]["mean"] == pytest.approx(-2.0)
    assert "Paired against A" in "".join(md) and "-2.000 ± 0.000" in "".join(md)
    assert _paired_section([{"name": "A", "samples": ref}]) == ([], {})


def test_report_tells_two_checkpoints_of_one_model_apart():
    from vihope.train.evaluation import _with_unique_names

    rs = [{"name": "ViHOPE", "shape_name": "ViHOPE", "checkpoint": "runs/a/model.pt"},
          {"name": "ViHOPE", "shape_name": "ViHOPE", "checkpoint": "runs/b/model.pt"},
          {"name": "ViHOPE", "shape_name": "ViHOPE", "checkpoint": "runs/b/model.pt"},
          {"name": "ViTa-style", "shape_name": "ViTa-style", "checkpoint": "runs/c/model.pt"}]
    names = [r["name"] for r in _with_unique_names(rs)]
    assert names == ["ViHOPE (a/model.pt)", "ViHOPE (b/model.pt) #1", "ViHOPE (b/model.pt) #2", "ViTa-style"]
    assert rs[0]["name"] == "ViHOPE"          # the caller's results are left as they were


def test_stage_times_attributes_time_to_the_stage_that_spends_it(ckpt):
    import time

    from vihope.timing import stage_times

    est = ViHOPE.from_checkpoint(ckpt)
    slow = est._net.generator.register_forward_hook(lambda module, args, output: time.sleep(0.05))
    try:
        res = stage_times(est, _frames(2), n=3, warmup=1)
    finally:
        slow.remove()
    stages = res["stages_ms"]
    assert {"preprocess", "encoder", "image_encoder", "generator", "heads", "decoder", "rest"} <= set(stages)
    assert stages["generator"] >= 50 and res["median_ms_batch1"] >= 50
    assert all(0 <= ms < 50 for name, ms in stages.items() if name != "generator")
    assert "_batch" not in vars(est) and not est._net.generator._forward_hooks     # everything put back
    est.decode_voxels = False
    assert "decoder" not in stage_times(est, _frames(1), n=1, warmup=0)["stages_ms"]
    with pytest.raises(ValueError, match="needs a ViHOPE estimator"):
        stage_times(object(), _frames(1))
