"""The pose refiner: row sampling, object-frame inputs, residual targets, augmentation, fitting, and the model path."""

import copy
import math

import numpy as np
import pytest
import torch

from vihope.checkpoint import load_model, load_model_payload, save_checkpoint
from vihope.data.dataset import VisuoTactileDataset
from vihope.data.synthetic import render_frame, synthetic_objects
from vihope.geometry import (angular_error, quat_from_rotvec, quat_multiply, quat_to_matrix, quat_to_rotvec,
                             random_quaternion)
from vihope.models import ModelConfig
from vihope.models.inputs import MIN_POINTS
from vihope.models.point_fusion import even_point_subset
from vihope.models.pose_refiner import REFINER_SCALE, ROTATION_UNIT, TRANSLATION_UNIT, PoseRefiner, refiner_points
from vihope.models.rotation import quat_from_rotvec_torch, quat_multiply_torch, quat_to_rotvec_torch
from vihope.symmetry import Symmetry
from vihope.train.refiner_fit import (RefinerInputs, fit_pose_refiner, perturbed, refined_poses, refiner_inputs,
                                      residual_targets, with_pose_refiner)

_X180 = (0.0, 1.0, 0.0, 0.0)


def test_centred_strides_take_the_valid_rows_evenly_and_repeat_them_when_few():
    valid = torch.zeros(3, 10, dtype=torch.bool)
    valid[0, [0, 2, 3, 7]] = True
    valid[1, :] = True
    rows, ok = even_point_subset(valid, 8, centred=True)                       # the refiner's rows
    assert rows[0].tolist() == [0, 0, 2, 2, 3, 3, 7, 7]             # four valid rows, each twice, in order
    assert rows[1].tolist() == [0, 1, 3, 4, 5, 6, 8, 9]             # ten rows at strides of 10/8
    assert rows[2].tolist() == [0] * 8 and not ok[2].any()          # no valid row: row 0, marked invalid
    assert even_point_subset(valid, 2, centred=True)[0][0].tolist() == [2, 7]
    assert even_point_subset(valid, 2)[0][0].tolist() == [0, 3]     # not centred: each stride's start
    with pytest.raises(ValueError, match="n >= 1"):
        even_point_subset(valid, 0, centred=True)


def test_refiner_points_put_the_cloud_in_the_estimates_object_frame():
    rng = np.random.default_rng(0)
    q = random_quaternion(rng, 2)
    t = np.array([[0.01, -0.02, 0.4], [0.0, 0.03, 0.5]])
    local = rng.uniform(-0.05, 0.05, (2, 6, 3))
    cam = np.einsum("bij,bnj->bni", quat_to_matrix(q), local) + t[:, None]
    colors = torch.rand(2, 6, 3, generator=torch.Generator().manual_seed(0))
    tactile = torch.tensor([[False] * 4 + [True] * 2] * 2)
    x = refiner_points(torch.tensor(cam), torch.ones(2, 6, dtype=torch.bool), tactile, colors, torch.tensor(q),
                       torch.tensor(t), 6)
    assert x.shape == (2, 6, 7) and x.dtype == torch.float32
    assert np.allclose(x[..., :3].numpy() * REFINER_SCALE, local, atol=1e-6)
    assert torch.equal(x[..., 3:6], colors) and torch.equal(x[..., 6], tactile.float())
    with pytest.raises(ValueError, match="expected points \\(B, N, 3\\)"):
        refiner_points(torch.tensor(cam), torch.ones(2, 6, dtype=torch.bool), tactile, colors, torch.tensor(q)[:, :3],
                       torch.tensor(t), 6)


def test_torch_rotation_helpers_match_the_numpy_ones():
    rng = np.random.default_rng(1)
    a, b = random_quaternion(rng, 5), random_quaternion(rng, 5)
    r = rng.normal(size=(5, 3))
    assert np.allclose(quat_multiply_torch(torch.tensor(a), torch.tensor(b)).numpy(), quat_multiply(a, b))
    assert np.allclose(quat_from_rotvec_torch(torch.tensor(r)).numpy(), quat_from_rotvec(r))
    assert np.allclose(quat_to_rotvec_torch(torch.tensor(a)).numpy(), quat_to_rotvec(a))
    assert torch.equal(quat_from_rotvec_torch(torch.zeros(1, 3)), torch.tensor([[1.0, 0.0, 0.0, 0.0]]))


def test_residual_targets_recover_a_known_offset_and_fold_only_true_symmetries():
    rng = np.random.default_rng(2)
    q_true, t_true = random_quaternion(rng, 3), rng.normal(0, 0.02, (3, 3)) + [0, 0, 0.4]
    delta, shift = rng.normal(0, 0.05, (3, 3)), rng.normal(0, 0.004, (3, 3))
    q_est = quat_multiply(q_true, quat_from_rotvec(-delta))            # q_true = q_est * exp(delta)
    t_est = t_true - np.einsum("nij,nj->ni", quat_to_matrix(q_est), shift)
    pose = np.concatenate([t_true, q_true], 1)
    res = residual_targets(q_est, t_est, pose, np.zeros(3, int), [None])
    assert np.allclose(res[:, :3], delta, atol=1e-9) and np.allclose(res[:, 3:], shift, atol=1e-9)
    # the truth turned over about x: the same residual for a box, a flip for a near-symmetric object
    flipped = np.concatenate([t_true, quat_multiply(q_true, np.tile(_X180, (3, 1)))], 1)
    box = residual_targets(q_est, t_est, flipped, np.zeros(3, int), [Symmetry(discrete=(_X180,))])
    near = residual_targets(q_est, t_est, flipped, np.zeros(3, int), [Symmetry(discrete=(_X180,), near_symmetric=True)])
    assert np.allclose(box[:, :3], delta, atol=1e-7)
    assert np.all(np.linalg.norm(near[:, :3], axis=1) > math.radians(150))


def _fixed_refiner(output: list[float], iterations: int = 1) -> PoseRefiner:
    """A refiner whose every output is ``output`` (output units): last layer zero, bias set."""
    refiner = PoseRefiner(width=8, points=8, iterations=iterations)
    with torch.no_grad():
        refiner.head[-1].weight.zero_()
        refiner.head[-1].bias.copy_(torch.tensor(output))
    return refiner.eval()


def test_refine_applies_the_correction_in_the_object_frame_and_skips_frames_without_points():
    rng = np.random.default_rng(3)
    q, t = random_quaternion(rng, 2), np.array([[0.0, 0.0, 0.4], [0.01, 0.0, 0.5]])
    out = [1.0, -0.5, 0.25, 2.0, 0.0, -1.0]                          # 5/-2.5/1.25 deg; 10/0/-5 mm
    points = torch.tensor(rng.normal(0, 0.03, (2, 20, 3)) + t[:, None])
    valid = torch.ones(2, 20, dtype=torch.bool)
    valid[1, MIN_POINTS - 1:] = False                                 # the second frame: too few points
    args = (points, valid, torch.zeros(2, 20, dtype=torch.bool), torch.zeros(2, 20, 3))
    q1, t1 = _fixed_refiner(out).refine(torch.tensor(q), torch.tensor(t), *args)
    assert q1.dtype == torch.float64 and t1.dtype == torch.float64
    rv, dt = np.array(out[:3]) * ROTATION_UNIT, np.array(out[3:]) * TRANSLATION_UNIT
    assert angular_error(quat_multiply(q[0], quat_from_rotvec(rv)), q1[0].numpy()) < 1e-5
    assert np.allclose(t1[0].numpy(), t[0] + quat_to_matrix(q[0]) @ dt, atol=1e-6)
    assert torch.equal(q1[1], torch.tensor(q[1])) and torch.equal(t1[1], torch.tensor(t[1]))
    q2, _ = _fixed_refiner(out, iterations=2).refine(torch.tensor(q), torch.tensor(t), *args)
    assert angular_error(quat_multiply(q[0], quat_from_rotvec(2 * rv)), q2[0].numpy()) < 1e-5   # the same turn twice
    with pytest.raises(ValueError, match="iterations must be an integer >= 1"):
        PoseRefiner(iterations=0)
    with pytest.raises(ValueError, match="expects \\(B, S, 7\\) point features"):
        PoseRefiner()(torch.zeros(2, 5, 3))


def test_perturbed_rows_and_targets_describe_one_rigid_pose():
    rng = np.random.default_rng(4)
    model = rng.uniform(-0.05, 0.05, (3, 30, 3))                     # object-frame points (m)
    delta, shift = rng.normal(0, 0.05, (3, 3)), rng.normal(0, 0.004, (3, 3))
    seen = np.einsum("nij,nkj->nki", quat_to_matrix(quat_from_rotvec(delta)), model) + shift[:, None]
    x = torch.tensor(np.concatenate([seen / REFINER_SCALE, np.zeros((3, 30, 4))], 2)).float()
    y = torch.tensor(np.concatenate([delta / ROTATION_UNIT, shift / TRANSLATION_UNIT], 1)).float()
    x2, y2 = perturbed(x, y, 10.0, torch.Generator().manual_seed(0))
    d2 = y2.double().numpy()
    rebuilt = (np.einsum("nij,nkj->nki", quat_to_matrix(quat_from_rotvec(d2[:, :3] * ROTATION_UNIT)), model)
               + d2[:, None, 3:] * TRANSLATION_UNIT)
    assert np.allclose(x2[..., :3].double().numpy() * REFINER_SCALE, rebuilt, atol=1e-5)
    assert not np.allclose(d2[:, :3], y[:, :3].numpy(), atol=0.1)       # the turn moved the target


def _synthetic_inputs(n: int, seed: int) -> RefinerInputs:
    """Frames of one box-like cloud under small known residual turns: what a refiner can learn."""
    rng = np.random.default_rng(seed)
    model = rng.uniform(-1, 1, (64, 3)) * [0.1, 0.05, 0.02]
    delta = rng.normal(0, math.radians(8), (n, 3))
    seen = np.einsum("nij,kj->nki", quat_to_matrix(quat_from_rotvec(delta)), model)
    points = np.concatenate([seen / REFINER_SCALE, np.zeros((n, 64, 4))], 2)
    target = np.concatenate([delta / ROTATION_UNIT, np.zeros((n, 3))], 1)
    return RefinerInputs(torch.tensor(points).half(), torch.tensor(target).float(),
                         np.degrees(np.linalg.norm(delta, axis=1)), np.zeros(n, int), np.arange(n))


def test_fit_learns_a_residual_the_points_carry_and_is_seeded():
    inputs = _synthetic_inputs(512, 0)
    a, hist = fit_pose_refiner(inputs, width=32, points=32, epochs=20, batch_size=32, lr=3e-3, seed=1)
    assert hist[-1]["loss"] < 0.5 * hist[0]["loss"]
    b, c = (fit_pose_refiner(inputs, width=32, points=32, epochs=1, batch_size=32, augment_deg=5.0, seed=2)[0]
            for _ in range(2))
    assert all(torch.equal(x, y) for x, y in zip(b.state_dict().values(), c.state_dict().values()))
    test = _synthetic_inputs(128, 9)
    with torch.no_grad():
        pred = a(test.points[:, :32].float())[:, :3]
    err, base = (pred - test.target[:, :3]).norm(dim=1).mean(), test.target[:, :3].norm(dim=1).mean()
    assert err < 0.6 * base                                           # unseen frames: most of the turn recovered
    with pytest.raises(ValueError, match="at least batch_size = 32 frames within 1.0 deg"):
        fit_pose_refiner(inputs, epochs=1, batch_size=32, max_deg=1.0)
    with pytest.raises(ValueError, match="the inputs store 64"):
        fit_pose_refiner(inputs, points=128, epochs=1, batch_size=32)
    with pytest.raises(ValueError, match="augment_deg must be in"):
        fit_pose_refiner(inputs, epochs=1, batch_size=32, augment_deg=90.0)


def test_config_refuses_a_bad_refiner():
    with pytest.raises(ValueError, match="pose_refiner must be 0 \\(off\\) or a width in \\[8, 1024\\], got 4"):
        ModelConfig(pose_refiner=4)
    with pytest.raises(ValueError, match="pose_refiner must be 0 \\(off\\) or a width"):
        ModelConfig(pose_refiner=True)
    with pytest.raises(ValueError, match="pose_refiner reads the coloured cloud .* got kind 'vita'"):
        ModelConfig(kind="vita", pose_refiner=64)
    with pytest.raises(ValueError, match="pose_refiner_iterations must be an integer in \\[1, 8\\]"):
        ModelConfig(pose_refiner=64, pose_refiner_iterations=0)


def test_cli_fits_a_refiner_on_a_chooser_that_the_model_and_estimator_run(synthetic_root, tiny_grid_checkpoint,
                                                                          tmp_path, capsys):
    from vihope.cli.chooser import main as chooser_main
    from vihope.cli.refiner import main as refiner_main
    from vihope.estimator import ViHOPE

    chosen, refined = tmp_path / "chosen.pt", tmp_path / "refined.pt"
    assert chooser_main(["fit", "--checkpoint", str(tiny_grid_checkpoint), "--data", str(synthetic_root), "--out",
                         str(chosen), "--cells", "2", "--extent", "0.15", "--epochs", "1", "--batch-size", "16",
                         "--threads", "1"]) == 0
    assert refiner_main(["fit", "--checkpoint", str(chosen), "--data", str(synthetic_root), "--eval",
                         f"{synthetic_root}:val", "--out", str(refined), "--width", "16", "--points", "16", "--stored",
                         "32", "--max-deg", "180", "--epochs", "2", "--batch-size", "16", "--threads", "1"]) == 0
    assert "Angular-S" in capsys.readouterr().out
    base, _, _, _ = load_model(chosen)
    model, mc, _, meta = load_model(refined)
    assert (mc.pose_refiner, mc.pose_refiner_points, mc.pose_refiner_iterations) == (16, 16, 1)
    assert meta["pose_refiner"]["epochs"] == 2 and f"{synthetic_root}:val" in meta["pose_refiner"]["scores"]
    val = VisuoTactileDataset(synthetic_root, "val", compute_targets=False, voxel=mc.voxel)
    batch = val.batch(np.arange(len(val)))
    with torch.no_grad():
        before, after = base(batch), model(batch)
        training = copy.deepcopy(model).train()(batch)     # a copy: a training forward moves batch-norm statistics
    assert torch.equal(after["rotation_mode"], before["rotation_mode"])          # the chooser sees the same colours
    assert torch.allclose(after["unrefined_quaternion"], before["quaternion"], atol=1e-6)
    assert torch.allclose(after["unrefined_position"], before["position"], atol=1e-6)
    assert "unrefined_position" not in training
    again = model.pose_refiner.refine(before["quaternion"], before["position"], after["cloud_points"],
                                      after["cloud_valid"], after["cloud_tactile"], after["cloud_colors"])
    assert torch.allclose(again[0], after["quaternion"]) and torch.allclose(again[1], after["position"])
    poses = refined_poses(model, val, batch_size=7)                              # batches of another size: same poses
    assert np.allclose(poses["quaternion"], after["quaternion"].double().numpy(), atol=1e-5)
    inputs = refiner_inputs(model, val, stored=32, batch_size=7)                 # the pose before the refiner
    assert inputs.points.shape == (len(val), 32, 7) and np.all(inputs.angle >= 0)
    assert np.allclose(inputs.points[:, :, :3].float().numpy(), refiner_inputs(base, val, stored=32).points[:, :, :3]
                       .float().numpy(), atol=1e-2)
    # the estimator runs it, traced or not, and a second refiner replaces the first in the payload
    pose = np.array([0.0, 0.01, 0.4, 0.9, 0.1, 0.3, 0.2])
    pose[3:] /= np.linalg.norm(pose[3:])
    K = np.array([[100.0, 0.0, 32.0], [0.0, 100.0, 32.0], [0.0, 0.0, 1.0]])
    frame = render_frame(synthetic_objects()[0], pose, K, 64, np.random.default_rng(0), 0.2)[0]
    est, traced = ViHOPE.from_checkpoint(refined, trace=False), ViHOPE.from_checkpoint(refined, trace=True)
    assert est.model_config.pose_refiner == 16
    a, b = est.estimate(frame), traced.estimate(frame)
    assert a.valid and abs(np.linalg.norm(a.quaternion) - 1.0) < 1e-5
    assert np.allclose(a.quaternion, b.quaternion, atol=1e-5) and np.allclose(a.position, b.position, atol=1e-6)
    off, plain_chooser = (ViHOPE.from_checkpoint(refined, trace=False, refine_pose=False).estimate(frame),
                          ViHOPE.from_checkpoint(chosen, trace=False).estimate(frame))
    assert np.allclose(off.quaternion, plain_chooser.quaternion, atol=1e-6)       # refine_pose=False: the pose before it
    assert np.allclose(off.position, plain_chooser.position, atol=1e-7)
    assert not np.allclose(a.position, plain_chooser.position, atol=1e-6)        # ... and the refiner moves it
    assert est.model.pose_refiner is not None                                      # only the inference copy loses it
    from vihope_env.bench.scoring import make_method
    from vihope_env.bench.suite import MethodSpec

    spec = MethodSpec("unrefined", "checkpoint", {"path": str(refined), "refine_pose": False, "trace": False})
    assert np.allclose(make_method(spec, ["a"]).estimate(frame).position, plain_chooser.position, atol=1e-7)
    save_checkpoint(tmp_path / "again.pt", with_pose_refiner(load_model_payload(refined), PoseRefiner(8, 8, 2)))
    assert load_model(tmp_path / "again.pt")[1].pose_refiner_iterations == 2
    assert refiner_main(["fit", "--checkpoint", str(chosen), "--data", str(synthetic_root), "--out",
                         str(tmp_path / "x.pt"), "--points", "64", "--stored", "32"]) == 2
    assert "--points 64 must not exceed --stored 32" in capsys.readouterr().err
