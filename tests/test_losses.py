"""Losses against hand-computed values."""

import math

import pytest
import torch

from vihope.losses import (jaccard_loss, lsgan_discriminator_loss, lsgan_generator_loss, point_cloud_distances,
                           point_cloud_loss)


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
