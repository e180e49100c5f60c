"""The maximum-likelihood rotation of grid probabilities (vihope.models.rotation_fit) and its place in the decoder."""

import math

import numpy as np
import pytest
import torch

from vihope.geometry import quat_multiply
from vihope.metrics import angular_error_deg
from vihope.models.rotation_bins import bin_distances, grid_spacing, probabilities_to_quat, rotation_grid
from vihope.models.rotation_fit import fit_rotation


def _random_quats(n: int, seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(q[:, :1] < 0, -q, q)


def _gaussian_targets(q: np.ndarray, n: int, width: float) -> torch.Tensor:
    """The training target's form, ``width`` spacings wide (1 = the target itself)."""
    d = bin_distances(torch.from_numpy(q), torch.zeros(len(q), dtype=torch.long), (None,), n)
    return torch.softmax(-0.5 * (d / (width * grid_spacing(n))) ** 2, dim=1)


@pytest.mark.parametrize("n", [1024, 4096])
def test_exact_targets_fit_to_the_truth_where_the_mean_shift_is_biased(n):
    q = _random_quats(200, seed=n)
    t = _gaussian_targets(q, n, 1.0)
    fitted = angular_error_deg(q, probabilities_to_quat(t, n).numpy())
    shifted = angular_error_deg(q, probabilities_to_quat(t, n, fit=False).numpy())
    spacing = math.degrees(grid_spacing(n))
    # the mean shift is pulled by the grid's irregularity (about a quarter of a spacing); the fit is not
    assert np.median(shifted) > 0.15 * spacing
    assert np.median(fitted) < 0.02 * spacing and np.mean(fitted) < np.mean(shifted) / 3


def test_a_wider_distribution_than_the_target_still_fits_near_the_truth():
    q = _random_quats(200, seed=5)
    for width in (1.5, 2.0):
        t = _gaussian_targets(q, 1024, width)
        fitted = angular_error_deg(q, probabilities_to_quat(t, 1024).numpy())
        shifted = angular_error_deg(q, probabilities_to_quat(t, 1024, fit=False).numpy())
        assert np.median(fitted) < 0.15 * math.degrees(grid_spacing(1024))
        assert np.mean(fitted) < 1.5 * np.mean(shifted)


def test_the_fit_stays_on_the_mode_the_mean_shift_chose():
    q = _random_quats(100, seed=2)
    flip = quat_multiply(q, np.tile([0.0, 0.0, 0.0, 1.0], (100, 1)))
    mixed = 0.6 * _gaussian_targets(q, 1024, 1.0) + 0.4 * _gaussian_targets(flip, 1024, 1.0)
    est = probabilities_to_quat(mixed, 1024).numpy()
    shifted = probabilities_to_quat(mixed, 1024, fit=False).numpy()
    spacing = math.degrees(grid_spacing(1024))
    assert np.all(est[:, 0] >= 0) and np.allclose(np.linalg.norm(est, axis=1), 1.0)
    # the fit moves within a spacing of the mean shift's estimate, never to the other mode ...
    assert np.max(angular_error_deg(shifted, est)) < spacing
    # ... and where that was the larger mode (most rows), it lands on the truth
    larger = angular_error_deg(q, shifted) < 90.0
    assert larger.mean() > 0.75 and np.max(angular_error_deg(q[larger], est[larger])) < 0.1 * spacing


def test_a_window_without_probability_keeps_its_start_and_bad_input_is_refused():
    grid = rotation_grid(1024).numpy()
    spacing = grid_spacing(1024)
    p = np.zeros((2, len(grid)))
    p[1, 0] = 1.0                                                  # mass far from the second start
    start = np.array([[-2.0, 0.0, 0.0, 0.0], quat_multiply(grid[0], [0.0, 1.0, 0.0, 0.0])])   # 180 deg from the mass
    out = fit_rotation(p, grid, spacing, start)
    np.testing.assert_allclose(out[0], [1.0, 0.0, 0.0, 0.0])     # normalised, w >= 0
    np.testing.assert_allclose(np.abs(out[1] @ start[1]), 1.0)
    with pytest.raises(ValueError, match=rf"expects \(B, {len(grid)}\) probabilities and \(B, 4\) starts"):
        fit_rotation(p[:, :10], grid, spacing, start)
    with pytest.raises(ValueError, match=rf"got \(2, {len(grid)}\) and \(3, 4\)"):
        fit_rotation(p, grid, spacing, np.ones((3, 4)))
    for window, iterations in ((0.0, 4), (6.0, 0), (6.0, True), (6.0, 2.5)):
        with pytest.raises(ValueError, match="window > 0 and an integer iterations >= 1"):
            fit_rotation(p, grid, spacing, start, window=window, iterations=iterations)
