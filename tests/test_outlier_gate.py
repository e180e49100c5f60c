"""The depth outlier gate on a simulated frame: a mask that bleeds onto the background does not move the estimate."""

from __future__ import annotations

import copy
import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from scipy.ndimage import binary_dilation

import vihope_env  # noqa: F401
from vihope.checkpoint import load_model_payload, model_from_payload, resolve_checkpoint
from vihope.estimator import ViHOPE
from vihope.geometry import backproject_depth
from vihope.metrics import angular_error_deg
from vihope_env.frames import frame_from_obs


@pytest.fixture(scope="module")
def frames():
    """``(exact frame, the same frame with its mask dilated by a pixel, true pose)``, mustard bottle (the
    sensor-noise suite's ``mask_noise`` dilates by one pixel too)."""
    env = gym.make("ViHOPE-InHand-v0", object_name="mustard_bottle", image_size=(128, 128))
    obs, info = env.reset(seed=3)
    zero = np.zeros(env.action_space.shape, np.float32)
    for _ in range(5):
        obs, _, _, _, info = env.step(zero)
    env.close()
    exact = frame_from_obs(obs, info)
    bled = dataclasses.replace(exact, mask=binary_dilation(exact.mask != 0, iterations=1).astype(exact.mask.dtype))
    return exact, bled, info["object_pose"]


def _estimators() -> tuple[ViHOPE, ViHOPE]:
    """The shipped ViHOPE as it is (the gate on) and the same weights with ``outlier_radius`` 0."""
    payload = load_model_payload(resolve_checkpoint(None))
    off = copy.deepcopy(payload)
    off["model_config"]["voxel"]["outlier_radius"] = 0.0
    return tuple(ViHOPE(*model_from_payload(p), num_threads=1, decode_voxels=False) for p in (payload, off))


def test_a_bled_mask_takes_in_background_far_behind_the_object(frames):
    exact, bled, _ = frames
    points = backproject_depth(bled.depth, bled.K, bled.mask)
    far = np.linalg.norm(points - np.median(points, axis=0), axis=1) > 0.25
    assert far.sum() >= 3                                  # the premise of the next test
    inside = backproject_depth(exact.depth, exact.K, exact.mask)
    assert np.linalg.norm(inside - np.median(inside, axis=0), axis=1).max() < 0.25


def test_the_gate_keeps_the_estimate_of_a_bled_mask_near_the_exact_one(frames):
    exact, bled, truth = frames
    gated, plain = _estimators()
    reference = gated.estimate(exact)
    assert np.linalg.norm(reference.position - truth[:3]) < 0.01   # the exact frame is estimated well
    with_gate, without = gated.estimate(bled), plain.estimate(bled)
    shift_gated = np.linalg.norm(with_gate.position - reference.position)
    shift_plain = np.linalg.norm(without.position - reference.position)
    assert shift_gated < 0.005 and shift_plain > 3 * shift_gated       # measured: 2.7 mm against 22 mm
    # the bled mask also takes in finger pixels, which no gate removes: the rotation moves a little
    assert float(angular_error_deg(truth[None, 3:], with_gate.quaternion[None])[0]) < 15.0    # measured 5.9 deg
    np.testing.assert_array_equal(plain.estimate(exact).position, reference.position)   # exact masks: no change


def test_evaluation_warns_when_the_checkpoints_radius_would_cut_the_objects(tiny_grid_checkpoint, synthetic_root,
                                                                             tmp_path):
    from vihope.checkpoint import save_checkpoint
    from vihope.train.evaluation import evaluate_checkpoint

    payload = load_model_payload(tiny_grid_checkpoint)
    payload["model_config"]["voxel"]["outlier_radius"] = 0.01      # smaller than any synthetic object
    save_checkpoint(tmp_path / "small.pt", payload)
    with pytest.warns(UserWarning, match="outlier radius 0.01 m"):
        result = evaluate_checkpoint(tmp_path / "small.pt", synthetic_root, "val", tactile_sweep=())
    assert len(result["samples"]["object_id"]) > 0                # it still scores, and says so


def test_depth_outliers_script_reports_no_gated_frame_on_exact_data(synthetic_root):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "depth_outliers.py"
    run = subprocess.run([sys.executable, str(script), "--eval", f"{synthetic_root}:train,{synthetic_root}:val"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    lines = [line for line in run.stdout.splitlines() if "frames)" in line]
    assert len(lines) == 2 and all("gated at 0.25 m: 0 frames" in line for line in lines)
    tight = subprocess.run([sys.executable, str(script), "--eval", f"{synthetic_root}:val", "--radius", "0.001"],
                           capture_output=True, text=True, timeout=300)
    assert tight.returncode == 0 and "gated at 0.001 m: 0 frames" not in tight.stdout   # a radius inside the objects cuts
