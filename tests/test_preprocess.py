"""Preprocessing: crop box and resampling, point back-projection and subsampling, config validation."""

import numpy as np
import pytest

from vihope.frame import VisuoTactileFrame
from vihope.preprocess import (PreprocessConfig, crop_and_resize, crop_box_from_mask, preprocess_frame,
                               subsample_points)

K = np.array([[100.0, 0.0, 63.5], [0.0, 100.0, 47.5], [0.0, 0.0, 1.0]])


def _frame(mask: np.ndarray, depth_value: float = 0.5, tactile: np.ndarray | None = None,
           colour=(10, 200, 30)) -> VisuoTactileFrame:
    h, w = mask.shape
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[:] = colour
    depth = np.where(mask, depth_value, 0.0).astype(np.float32)
    return VisuoTactileFrame(rgb, depth, mask, K, np.zeros((0, 3), np.float32) if tactile is None else tactile)


def test_crop_box_is_square_around_mask_with_margin():
    mask = np.zeros((96, 128), bool)
    mask[40:70, 50:90] = True                      # 30 rows x 40 cols, centre (u=70, v=55)
    box = crop_box_from_mask(mask, 0.15)
    u0, v0, u1, v1 = box
    assert u1 - u0 == v1 - v0 == 52                # 40 * (1 + 2 * 0.15)
    assert (u0 + u1) / 2 == pytest.approx(70, abs=0.5) and (v0 + v1) / 2 == pytest.approx(55, abs=0.5)
    assert box.dtype == np.int32


def test_empty_mask_gives_centred_square_of_the_image():
    box = crop_box_from_mask(np.zeros((96, 128), bool), 0.15)
    np.testing.assert_array_equal(box, [16, 0, 112, 96])


def test_crop_and_resize_identity_and_outside_pixels_black():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
    np.testing.assert_array_equal(crop_and_resize(img, np.array([0, 0, 32, 32]), 32), img)
    out = crop_and_resize(np.full((32, 32, 3), 200, np.uint8), np.array([-32, 0, 32, 64]), 16)
    assert np.all(out[:7, 9:] == 200)              # inside the image
    assert np.all(out[:, :7] == 0)                 # left half lies outside the image
    assert np.all(out[9:, :] == 0)                 # bottom half lies outside the image


def test_crop_and_resize_interpolates_by_hand_and_checks_the_image():
    # a 2 x 2 one-channel image upsampled to 4 x 4: samples at -0.25, 0.25, 0.75, 1.25 along each axis
    img = np.array([[0, 100], [200, 255]], np.uint8)[..., None]
    out = crop_and_resize(img, np.array([0, 0, 2, 2]), 4)[..., 0]
    # (0.25, 0.25): rows 0 * 0.75 + 100 * 0.25 = 25 and 200 * 0.75 + 255 * 0.25 = 213.75 -> 72.19
    assert out[1, 1] == 72
    # (u, v) = (-0.25, 0.25): a quarter pixel into the black border; 37.5 rounds to the even 38
    assert out[1, 0] == 38
    with pytest.raises(ValueError, match=r"expects an \(H, W, C\) image, got shape \(4, 4\)"):
        crop_and_resize(np.zeros((4, 4), np.uint8), np.array([0, 0, 4, 4]), 2)


def test_preprocess_outputs_shapes_dtypes_and_points():
    mask = np.zeros((96, 128), bool)
    mask[40:50, 60:70] = True                      # 100 pixels
    tac = np.random.default_rng(1).normal(size=(300, 3)).astype(np.float32)
    cfg = PreprocessConfig(crop_size=32, max_depth_points=64, max_tactile_points=256)
    out = preprocess_frame(_frame(mask, 0.5, tac), cfg)
    assert out["rgb_crop"].shape == (32, 32, 3) and out["rgb_crop"].dtype == np.uint8
    assert np.all(out["rgb_crop"][12:20, 12:20] == [10, 200, 30])
    assert out["depth_points"].shape == (64, 3) and out["depth_points"].dtype == np.float32
    assert int(out["depth_count"]) == 64 and out["depth_count"].dtype == np.int32
    np.testing.assert_allclose(out["depth_points"][:, 2], 0.5)
    u = out["depth_points"][:, 0] * 100.0 / 0.5 + 63.5
    assert u.min() >= 60 - 1e-4 and u.max() <= 69 + 1e-4
    assert int(out["tactile_count"]) == 256
    # Fewer points than the budget: kept in order, zero padded.
    out2 = preprocess_frame(_frame(mask, 0.5, tac[:5]), cfg)
    np.testing.assert_array_equal(out2["tactile_points"][:5], tac[:5])
    assert np.all(out2["tactile_points"][5:] == 0) and int(out2["tactile_count"]) == 5


def test_subsampling_deterministic_and_random():
    pts = np.arange(30, dtype=np.float32).reshape(10, 3)
    out, n = subsample_points(pts, 4)
    assert n == 4
    np.testing.assert_array_equal(out[:, 0], pts[[0, 2, 5, 7], 0])   # evenly spaced floor(k * 2.5)
    a, _ = subsample_points(pts, 4, np.random.default_rng(3))
    b, _ = subsample_points(pts, 4, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    rows = a[:, 0] / 3
    assert len(set(rows)) == 4 and np.all(np.diff(rows) > 0)        # no repeats, input order kept


def test_preprocess_empty_mask_has_no_depth_points():
    out = preprocess_frame(_frame(np.zeros((96, 128), bool)))
    assert int(out["depth_count"]) == 0 and np.all(out["depth_points"] == 0)
    np.testing.assert_array_equal(out["crop_box"], [16, 0, 112, 96])


@pytest.mark.parametrize("kwargs, match", [
    ({"crop_size": 8}, "crop_size"),
    ({"crop_margin": -0.1}, "crop_margin"),
    ({"max_depth_points": 0}, "max_depth_points"),
    ({"max_tactile_points": 2.5}, "max_tactile_points"),
])
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PreprocessConfig(**kwargs)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="VisuoTactileFrame"):
        preprocess_frame({"rgb": None})
    with pytest.raises(ValueError, match="unknown keys"):
        PreprocessConfig.from_dict({"crop": 3})
