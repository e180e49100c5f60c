"""Losses against hand-computed values."""

import math

import pytest
import torch

from vihope.data.library import _symmetry_tables
from vihope.losses import (jaccard_loss, lsgan_discriminator_loss, lsgan_generator_loss, point_cloud_distances,
                           point_cloud_loss, symmetric_rotation_loss)
from vihope.models.rotation import quat_to_matrix_torch
from vihope.symmetry import Symmetry


def test_jaccard_hand_computed():
    pred = torch.tensor([[1.0, 0.5, 0.0, 0.0]])
    target = torch.tensor([[1.0, 1.0, 0.0, 1.0]])
    # intersection = 1 + 0.5 = 1.5; union = 1 + 1 + 0 + 1 = 3
    assert float(jaccard_loss(pred, target)) == pytest.approx(0.5, abs=1e-5)
    assert float(jaccard_loss(target, target)) == pytest.approx(0.0, abs=1e-6)
    assert float(jaccard_loss(torch.zeros(2, 4), torch.zeros(2, 4))) == pytest.approx(0.0, abs=1e-6)
    # batch mean: (0.5 + 1.0) / 2 (second sample disjoint)
    pred2 = torch.cat([pred, torch.tensor([[0.0, 0.0, 1.0, 0.0]])])
    target2 = torch.cat([target, torch.tensor([[1.0, 0.0, 0.0, 0.0]])])
    assert float(jaccard_loss(pred2, target2)) == pytest.approx(0.75, abs=1e-5)
    with pytest.raises(ValueError, match="same shape"):
        jaccard_loss(torch.zeros(1, 3), torch.zeros(1, 4))


def test_lsgan_hand_computed():
    real, fake = torch.tensor([1.0, 0.5]), torch.tensor([0.0, 0.5])
    assert float(lsgan_discriminator_loss(real, fake)) == pytest.approx(0.125 + 0.125)
    assert float(lsgan_generator_loss(fake)) == pytest.approx((1.0 + 0.25) / 2)


def _q(axis, angle):
    axis = torch.tensor(axis, dtype=torch.float32)
    return torch.cat([torch.tensor([math.cos(angle / 2)]), math.sin(angle / 2) * axis])[None]


def test_point_cloud_loss_translation_and_symmetric_flip():
    pts = torch.tensor([[[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]])
    ident = _q([0.0, 0.0, 1.0], 0.0)
    t0 = torch.zeros(1, 3)
    shifted = torch.tensor([[0.01, 0.0, 0.0]])
    assert float(point_cloud_loss(pts, ident, t0, ident, shifted)) == pytest.approx(0.01, abs=1e-6)
    flip = _q([0.0, 0.0, 1.0], math.pi)
    assert float(point_cloud_loss(pts, ident, t0, flip, t0)) == pytest.approx(2.0, abs=1e-5)       # ADD
    sym = torch.tensor([True])
    assert float(point_cloud_loss(pts, ident, t0, flip, t0, sym)) == pytest.approx(0.0, abs=1e-5)  # ADD-S
    # q and -q are one rotation
    assert float(point_cloud_loss(pts, ident, t0, -ident, t0)) == pytest.approx(0.0, abs=1e-6)


def test_point_cloud_distances_mixed_batch_and_gradient():
    pts = torch.tensor([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]).expand(2, 2, 3)
    ident = _q([0.0, 0.0, 1.0], 0.0).expand(2, 4)
    flip = _q([0.0, 0.0, 1.0], math.pi).expand(2, 4).clone().requires_grad_(True)
    d = point_cloud_distances(pts, ident, torch.zeros(2, 3), flip, torch.zeros(2, 3), torch.tensor([False, True]))
    assert d[0].item() == pytest.approx(2.0, abs=1e-5) and d[1].item() == pytest.approx(0.0, abs=1e-5)
    q = _q([0.0, 0.0, 1.0], 0.3).requires_grad_(True)
    point_cloud_loss(pts[:1], ident[:1], torch.zeros(1, 3), q, torch.zeros(1, 3)).backward()
    assert q.grad is not None and torch.isfinite(q.grad).all() and q.grad.abs().sum() > 0
    with pytest.raises(ValueError, match=r"\(B, M, 3\)"):
        point_cloud_loss(torch.zeros(2, 3), ident, torch.zeros(2, 3), ident, torch.zeros(2, 3))


def _rot(axis: tuple[float, float, float], deg: float) -> torch.Tensor:
    a = torch.tensor(axis, dtype=torch.float32)
    h = math.radians(deg) / 2
    return quat_to_matrix_torch(torch.cat([torch.tensor([math.cos(h)]), math.sin(h) * a])[None])[0]


def test_symmetric_rotation_loss_hand_computed():
    box = Symmetry(discrete=((0.0, 1.0, 0.0, 0.0),))                       # 180 deg about x
    can = Symmetry(axis=(0.0, 0.0, 1.0))
    near = Symmetry(discrete=((0.0, 1.0, 0.0, 0.0),), near_symmetric=True)   # flips are errors
    rots, axis, has_axis = _symmetry_tables((Symmetry(), box, can, near))
    assert rots.shape == (4, 2, 3, 3) and has_axis.tolist() == [False, False, True, False]
    r_true = _rot((0.3, -0.5, 0.8), 70.0)[None].repeat(4, 1, 1)
    flip_x = _rot((1.0, 0.0, 0.0), 180.0)
    spin_z = _rot((0.0, 0.0, 1.0), 123.0)

    def loss(i: int, r_est: torch.Tensor) -> float:
        return float(symmetric_rotation_loss(r_est[None], r_true[i:i + 1], rots[i:i + 1], axis[i:i + 1],
                                             has_axis[i:i + 1]))

    assert loss(0, r_true[0]) == pytest.approx(0.0, abs=1e-6)
    assert loss(0, r_true[0] @ flip_x) == pytest.approx(8.0, abs=1e-4)      # ||R - R F||^2 = 2 * 4 for a half turn
    assert loss(1, r_true[1] @ flip_x) == pytest.approx(0.0, abs=1e-5)      # the box's symmetry: no error
    assert loss(2, r_true[2] @ spin_z) == pytest.approx(0.0, abs=1e-5)      # any turn about the can's axis
    assert loss(3, r_true[3] @ flip_x) == pytest.approx(8.0, abs=1e-4)      # near-symmetric: the flip counts
    tilt = _rot((1.0, 0.0, 0.0), 90.0)
    assert loss(2, r_true[2] @ tilt) == pytest.approx(3.0 * 2.0, abs=1e-4)  # axis turned by 90 deg: 3 * |a - a'|^2
    r_est = (r_true[0] @ _rot((0.0, 1.0, 0.0), 40.0)).requires_grad_(True)
    symmetric_rotation_loss(r_est[None], r_true[:1], rots[:1], axis[:1], has_axis[:1]).backward()
    assert torch.isfinite(r_est.grad).all() and float(r_est.grad.abs().sum()) > 0
    with pytest.raises(ValueError, match="sym_rotations"):
        symmetric_rotation_loss(r_true, r_true, rots[:2], axis, has_axis)


def test_add_s_of_identical_clouds_far_from_the_camera_is_zero():
    """ADD-S via cdist keeps its precision at 0.4 m (both clouds are moved to the true position first)."""
    g = torch.Generator().manual_seed(0)
    pts = (torch.rand(4, 300, 3, generator=g) - 0.5) * 0.1
    q = torch.nn.functional.normalize(torch.randn(4, 4, generator=g), dim=1)
    t = torch.tensor([[0.02, -0.03, 0.4]]).repeat(4, 1)
    d = point_cloud_distances(pts, q, t, q, t, torch.ones(4, dtype=torch.bool))
    assert float(d.max()) < 5e-6
    shifted = point_cloud_distances(pts, q, t, q, t + torch.tensor([0.01, 0.0, 0.0]), torch.ones(4, dtype=torch.bool))
    assert float(shifted.min()) > 1e-3                 # a real offset still counts
