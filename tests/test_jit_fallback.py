"""Without numba the compiled helpers run as plain Python (:mod:`vihope.jit`) and give the same estimates."""

import json
import subprocess
import sys

import numpy as np

# Run twice: in a child process where ``import numba`` fails, and here. It prints the estimates and a
# crop as JSON. The model reads both compiled features (surface orientation, colour grid); the grid
# decoder's rotation fit (vihope.models.rotation_fit) and the mode chooser's mode loop
# (vihope.models.rotation_modes) run on random grid probabilities.
ESTIMATE = """
import json, sys
import numpy as np
from vihope import jit
from vihope.data.synthetic import render_frame, synthetic_objects
from vihope.estimator import ViHOPE
from vihope.models import ModelConfig, build_model
from vihope.preprocess import PreprocessConfig, crop_and_resize

K = np.array([[115.2, 0.0, 31.5], [0.0, 115.2, 31.5], [0.0, 0.0, 1.0]])
frames = []
for seed in (0, 1):
    q = np.random.default_rng(seed).normal(size=4)
    pose = np.concatenate([[0.0, 0.01, 0.4], q / np.linalg.norm(q)])
    frames.append(render_frame(synthetic_objects()[2], pose, K, 64, np.random.default_rng(0), 0.2)[0])
config = ModelConfig(surface_grid=1, color_grid=2)
est = ViHOPE(build_model(config, seed=0).eval(), config,
             PreprocessConfig(crop_size=32, max_depth_points=256, max_tactile_points=64))
outs = est.estimate_batch(frames) + [est.estimate(frames[0])]
crop = crop_and_resize(frames[0].rgb, np.array([5, 7, 50, 41]), 24)
import torch
from vihope.models.rotation_bins import probabilities_to_quat
probs = torch.softmax(torch.from_numpy(np.random.default_rng(3).normal(size=(3, 1027)) * 4.0), dim=1)
fitted = probabilities_to_quat(probs, 1024)                 # the grid decoder's compiled rotation fit
from vihope.models.rotation_modes import top_modes
modes, descriptors, _ = top_modes(probs.numpy(), 1024, 3)   # the mode chooser's compiled mode loop
print(json.dumps({"numba": jit.AVAILABLE, "position": [o.position.tolist() for o in outs],
                  "quaternion": [o.quaternion.tolist() for o in outs], "crop": crop.tolist(),
                  "fitted": fitted.tolist(), "modes": modes.tolist(), "descriptors": descriptors.tolist()}))
"""


def _run(block_numba: bool) -> dict:
    prelude = "import sys; sys.modules['numba'] = None\n" if block_numba else ""
    done = subprocess.run([sys.executable, "-c", prelude + ESTIMATE], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_estimates_without_numba_match_the_compiled_ones():
    plain, compiled = _run(block_numba=True), _run(block_numba=False)
    assert plain["numba"] is False and compiled["numba"] is True
    np.testing.assert_allclose(plain["position"], compiled["position"], atol=1e-7)
    np.testing.assert_allclose(plain["quaternion"], compiled["quaternion"], atol=1e-5)
    assert plain["crop"] == compiled["crop"]                       # the resample's rounding, exactly
    np.testing.assert_allclose(plain["fitted"], compiled["fitted"], atol=1e-9)
    np.testing.assert_allclose(plain["modes"], compiled["modes"], atol=1e-9)
    np.testing.assert_allclose(plain["descriptors"], compiled["descriptors"], atol=1e-9)
