"""The mode chooser's inference over occupied columns (vihope.models.sparse_members) against its dense members."""

import pytest
import torch

from vihope.models.mode_chooser import ModeChooser
from vihope.models.sparse_members import DENSE_FRACTION, SparseMembers


def _chooser(members: int = 3, seed: int = 0) -> ModeChooser:
    """A 4^3-cell chooser with random weights and a standardisation away from (0, 1)."""
    torch.manual_seed(seed)
    chooser = ModeChooser(4, 3, 0.1, label_side=False, members=members)
    gen = torch.Generator().manual_seed(seed)
    chooser.input_mean.copy_(torch.rand(chooser.feature_dim, generator=gen) * 0.2)
    chooser.input_std.copy_(torch.rand(chooser.feature_dim, generator=gen) + 0.5)
    return chooser.eval()


def _features(rows: int, occupied: int, seed: int = 1) -> torch.Tensor:
    """``(1, rows, F)`` features whose grid is empty but for ``occupied`` random cells' columns."""
    f = ModeChooser(4, 3, 0.1).feature_dim
    grid = 4 * 4 ** 3
    gen = torch.Generator().manual_seed(seed)
    x = torch.zeros(1, rows, f)
    cols = torch.randperm(grid, generator=gen)[:occupied]
    x[:, :, cols] = torch.rand(1, rows, occupied, generator=gen)
    x[:, :, grid:] = torch.randn(1, rows, f - grid, generator=gen)
    return x


def _dense(chooser: ModeChooser, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    chooser.sparse_inference = False
    try:
        with torch.no_grad():
            return chooser.scores(x, valid)
    finally:
        chooser.sparse_inference = True


@pytest.mark.parametrize("occupied", [0, 12, 250])
def test_sparse_scores_equal_the_dense_members_mean(occupied):
    chooser = _chooser()
    x = _features(3, occupied)
    valid = torch.tensor([[True, False, True]])
    with torch.no_grad():
        sparse = chooser.scores(x, valid)
    dense = _dense(chooser, x, valid)
    assert torch.isinf(sparse[0, 1]) and torch.isinf(dense[0, 1])
    assert torch.allclose(sparse[valid], dense[valid], rtol=1e-5, atol=1e-5)
    # 250 occupied grid columns (of 274) are over DENSE_FRACTION: the packed dense product runs, the same scores
    over = (x[0] != 0).any(dim=0).sum().item() > DENSE_FRACTION * chooser.feature_dim
    assert over == (occupied == 250)


def test_training_and_gradients_keep_the_dense_layers():
    chooser = _chooser()
    x = _features(3, 12)
    valid = torch.ones(1, 3, dtype=torch.bool)
    scores = chooser.scores(x, valid)                 # gradients on: the dense layers
    scores.sum().backward()
    assert chooser.net[0].weight.grad is not None and chooser.net[0].weight.grad.abs().sum() > 0


def test_weights_changed_in_place_or_replaced_are_repacked():
    chooser = _chooser()
    x, valid = _features(3, 20), torch.ones(1, 3, dtype=torch.bool)
    with torch.no_grad():
        before = chooser.scores(x, valid)
        chooser.net[0].bias.add_(1.0)                 # in place, as load_state_dict copies
        after = chooser.scores(x, valid)
    assert not torch.allclose(before, after)
    assert torch.allclose(after, _dense(chooser, x, valid), rtol=1e-5, atol=1e-5)
    chooser.load_state_dict(_chooser(seed=5).state_dict())
    with torch.no_grad():
        loaded = chooser.scores(x, valid)
    assert torch.allclose(loaded, _dense(_chooser(seed=5), x, valid), rtol=1e-5, atol=1e-5)
    chooser.input_std = chooser.input_std * 2          # a replaced buffer
    with torch.no_grad():
        replaced = chooser.scores(x, valid)
    assert torch.allclose(replaced, _dense(chooser, x, valid), rtol=1e-5, atol=1e-5)


def test_bad_shapes_and_members_are_refused():
    chooser = _chooser()
    members = SparseMembers([chooser.net], chooser.input_mean, chooser.input_std)
    with pytest.raises(ValueError, match=r"expects \(R, 274\) features"):
        members.scores(torch.zeros(2, 3, 274))
    with pytest.raises(ValueError, match="three Linear layers"):
        SparseMembers([torch.nn.Sequential(torch.nn.Linear(4, 1))], torch.zeros(4), torch.ones(4))


def test_derived_weights_follow_a_dtype_move_and_a_deep_copy():
    import copy

    from vihope.models.derived_weights import DerivedWeights

    builds = []

    def total(module: torch.nn.Module) -> torch.Tensor:
        builds.append(1)
        return sum(p.sum() for p in module.parameters())

    lin = torch.nn.Linear(3, 2)
    derived = DerivedWeights(total)
    first = derived.get(lin)
    assert derived.get(lin) is first and len(builds) == 1              # unchanged weights: the cached value
    lin.double()                                                         # Module.to swaps param.data
    assert derived.get(lin).dtype == torch.float64 and len(builds) == 2
    twin = copy.deepcopy(lin)
    twin.weight.data.mul_(2.0)
    assert torch.allclose(derived.get(twin), total(twin))                # a copy's own weights, not the cache
    chooser = _chooser().double()
    x, valid = _features(3, 20), torch.ones(1, 3, dtype=torch.bool)
    with torch.no_grad():
        assert torch.allclose(chooser.scores(x, valid), _dense(chooser, x, valid), rtol=1e-9, atol=1e-9)


def test_the_estimators_copy_freezes_the_packed_members_and_fused_cnns():
    from vihope.models.fusion import inference_copy

    torch.manual_seed(0)
    holder = torch.nn.ModuleList([ModeChooser(4, 3, 0.1, label_side=True, members=2)]).eval()
    frozen = inference_copy(holder)[0]
    x, valid = _features(3, 20), torch.ones(1, 3, dtype=torch.bool)
    x = torch.cat([x, torch.rand(1, 3, 4)], dim=2)                 # the label-side columns
    crops = torch.randint(0, 256, (1, 4, 32, 32), dtype=torch.uint8)
    with torch.no_grad():
        before, cos = frozen.scores(x, valid), frozen.label_side(crops)
        assert torch.allclose(before, _dense(holder[0], x, valid), rtol=1e-5, atol=1e-5)
        holder[0].label_side.fused_inference = False
        assert torch.allclose(cos, holder[0].label_side(crops), atol=1e-6)
        frozen.net[0].bias.add_(1.0)                                 # frozen: later changes are not seen
        assert torch.equal(frozen.scores(x, valid), before)
