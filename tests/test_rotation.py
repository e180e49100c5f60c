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


def test_pose_head_standardisation_and_old_checkpoints():
    torch.manual_seed(0)
    heads = PoseHeads(6, (16,), "6d")
    feats = torch.randn(64, 6) * torch.tensor([1.0, 10.0, 0.01, 1.0, 3.0, 0.5]) + 2.0
    mu, sigma = torch.zeros(64, 3), torch.full((64,), 0.05)
    ref = PoseHeads(6, (16,), "6d")
    ref.load_state_dict({k: v for k, v in heads.state_dict().items() if not k.startswith("input_")})  # old format
    assert torch.equal(ref.input_mean, torch.zeros(6)) and torch.equal(ref.input_std, torch.ones(6))
    heads.set_input_statistics(feats)
    z = (feats - feats.mean(0)) / feats.std(0)
    for a, b in zip(heads(feats, mu, sigma), ref(z, mu, sigma)):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    heads.set_input_statistics(feats, columns=(2, 4))            # only those columns
    z = feats.clone()
    z[:, 2:4] = (feats[:, 2:4] - feats[:, 2:4].mean(0)) / feats[:, 2:4].std(0)
    for a, b in zip(heads(feats, mu, sigma), ref(z, mu, sigma)):
        torch.testing.assert_close(a, b, rtol=1e-3, atol=2e-4)   # float32 rounding of a 0.01-wide column
    const = feats.clone()
    const[:, 0] = 3.0
    heads.set_input_statistics(const)
    assert heads.input_std[0] == 1.0                 # a constant input keeps std 1, not 0
    with pytest.raises(ValueError, match=r"expects \(N >= 2, 6\)"):
        heads.set_input_statistics(feats[:1])
    with pytest.raises(ValueError, match="columns must be a range"):
        heads.set_input_statistics(feats, columns=(4, 9))


def test_pose_heads_reset_parameters_is_seeded_and_keeps_global_rng():
    heads = PoseHeads(6, (16,), "6d")
    heads.set_input_statistics(torch.randn(32, 6, generator=torch.Generator().manual_seed(1)) * 3 + 1)
    torch.manual_seed(123)
    before = torch.random.get_rng_state()
    heads.reset_parameters(seed=7)
    assert torch.equal(torch.random.get_rng_state(), before)               # global RNG untouched
    first = {k: v.clone() for k, v in heads.state_dict().items()}
    assert torch.equal(first["input_mean"], torch.zeros(6)) and torch.equal(first["input_std"], torch.ones(6))
    heads.reset_parameters(seed=7)
    assert all(torch.equal(first[k], v) for k, v in heads.state_dict().items())
    heads.reset_parameters(seed=8)
    assert not torch.equal(first["rotation.0.weight"], heads.state_dict()["rotation.0.weight"])
    position, quaternion = heads(torch.zeros(2, 6), torch.ones(2, 3), torch.full((2,), 0.05))
    torch.testing.assert_close(quaternion[:, 0].abs(), torch.ones(2), atol=0.3, rtol=0)  # near the identity again
    assert torch.all((position - 1.0).abs() < 0.05)                                       # small residual


def test_input_statistics_floor_never_amplifies_a_narrow_column():
    heads = PoseHeads(4, (8,), "6d")
    feats = torch.randn(256, 4, generator=torch.Generator().manual_seed(0)) * torch.tensor([0.002, 0.02, 1.0, 3.0])
    heads.set_input_statistics(feats, min_std=torch.tensor([0.1, 0.0, 0.1, 0.1]))
    spread = feats.std(dim=0)
    torch.testing.assert_close(heads.input_std, torch.stack([torch.tensor(0.1), spread[1], spread[2], spread[3]]))
    with pytest.raises(ValueError, match=r"min_std must be \(4,\)"):
        heads.set_input_statistics(feats, min_std=torch.zeros(3))


def test_quat_multiply_composes_rotations_and_broadcasts():
    from vihope.geometry import quat_multiply, quat_to_matrix
    rng = np.random.default_rng(3)
    a, b = random_quaternion(rng, 6), random_quaternion(rng, 6)
    ab = quat_multiply(a, b)
    assert np.allclose(quat_to_matrix(ab), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-12)
    # the scalar path (two (4,) inputs) and the broadcast path give the same bits
    singles = np.stack([quat_multiply(a[i], b[i]) for i in range(6)])
    assert singles.tobytes() == ab.tobytes()
    grid = quat_multiply(a[:, None], b[None, :])
    assert grid.shape == (6, 6, 4)
    assert grid[2, 4].tobytes() == quat_multiply(a[2], b[4]).tobytes()
    assert quat_multiply(a[0], b).shape == (6, 4)


def test_quat_multiply_rejects_non_quaternions():
    from vihope.geometry import quat_multiply
    with pytest.raises(ValueError, match="last dimension 4"):
        quat_multiply(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))


def test_matrix_to_quat_torch_matches_shepperds_method_near_every_branch():
    """Rotations by close to 180 deg about x, y and z pick the x, y and z candidates; the identity w."""
    from vihope.geometry import matrix_to_quat, quat_from_axis_angle, quat_to_matrix

    axes = np.eye(3)
    q = np.stack([quat_from_axis_angle(axes[i % 3], a) for i, a in enumerate(np.linspace(0.0, np.pi, 40))])
    m = quat_to_matrix(q)
    ours = matrix_to_quat_torch(torch.from_numpy(m)).numpy()
    ref = matrix_to_quat(m)                                          # NumPy, one matrix at a time, w >= 0
    err = np.minimum(np.abs(ours - ref).max(-1), np.abs(ours + ref).max(-1))
    assert err.max() < 1e-12
    assert matrix_to_quat_torch(torch.from_numpy(m.reshape(5, 8, 3, 3))).shape == (5, 8, 4)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3\) matrices"):
        matrix_to_quat_torch(torch.zeros(4, 9))
