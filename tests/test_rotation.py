"""Differentiable rotation helpers: 6-D representation and matrix -> quaternion."""

import numpy as np
import pytest
import torch

from vihope.geometry import random_quaternion
from vihope.models.pose_heads import PoseHeads
from vihope.models.rotation import matrix_to_quat_torch, quat_to_matrix_torch, rotation_6d_to_matrix


def test_matrix_to_quat_round_trip_up_to_sign():
    q = torch.tensor(random_quaternion(np.random.default_rng(0), 500))
    q2 = matrix_to_quat_torch(quat_to_matrix_torch(q))
    err = torch.minimum((q - q2).abs().amax(-1), (q + q2).abs().amax(-1))
    assert err.max() < 1e-9


def test_6d_gives_proper_rotations_with_finite_gradients():
    x = torch.randn(64, 6, dtype=torch.float64, requires_grad=True)
    r = rotation_6d_to_matrix(x)
    assert torch.allclose(r @ r.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(64, 3, 3), atol=1e-12)
    assert torch.allclose(torch.det(r), torch.ones(64, dtype=torch.float64))
    matrix_to_quat_torch(r).sum().backward()
    assert torch.isfinite(x.grad).all()


@pytest.mark.parametrize("rep", ["6d", "quaternion"])
def test_pose_heads_start_at_identity(rep):
    heads = PoseHeads(10, (16,), rep)
    with torch.no_grad():
        heads.rotation[-1].weight.zero_()
    _, q = heads(torch.randn(3, 10), torch.zeros(3, 3), torch.ones(3))
    assert torch.allclose(q.abs(), torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(3, 4), atol=1e-6)
    with pytest.raises(ValueError, match="rotation_representation"):
        PoseHeads(10, (16,), "euler")
