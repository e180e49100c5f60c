"""The mode chooser's member MLPs evaluated over the occupied input columns only (inference; not in the paper).

The chooser's features (:func:`~vihope.models.mode_chooser.candidate_features`) are mostly the colour
grid's ``4 G^3`` values, and a frame's points fill few of the grid's cells: on validation the union
over a frame's three candidates has 5.9% of release 24's 2,048 grid columns nonzero (median; p90
9.4%). The first layer of each member, ``W ((x - m) / s) + b``, then reads a weight column for every
empty cell that only ever multiplies the same constant ``-m / s``. This module folds that constant
into the bias once, ``b0 = b + W (-m / s)``, and at each call reads only the columns where some row
of the batch is nonzero:

    W ((x - m) / s) + b = b0 + W[:, S] ((x - m) / s - (-m / s))[S],   S = {j : x_j != 0 in some row}

which is the dense result up to the order of the float sums (the tests hold it to 1e-4 of the
dense scores). The members' layers are packed so that one product serves all of them. At batch 1
this reads about a fourteenth of the 9.6 MB the dense first layers read per call; when more than
half the columns are occupied (large batches) the packed dense product runs instead.

``ModeChooser`` keeps one, rebuilt whenever its weights change
(:class:`~vihope.models.derived_weights.DerivedWeights`).

Shapes: ``features (R, F)`` raw (unstandardised) rows, one per candidate; scores ``(R,)``, the mean over
members of each member's last layer, as :meth:`~vihope.models.mode_chooser.ModeChooser.scores`.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

__all__ = ["SparseMembers", "DENSE_FRACTION"]

#: Above this share of occupied columns in a batch the packed dense product runs.
DENSE_FRACTION = 0.5


def _member_layers(net: nn.Sequential) -> tuple[nn.Linear, nn.Linear, nn.Linear]:
    """The three Linear layers of a chooser member (Linear, ReLU, Dropout, Linear, ReLU, Linear)."""
    layers = [m for m in net if isinstance(m, nn.Linear)]
    if len(layers) != 3 or layers[2].out_features != 1:
        raise ValueError(f"SparseMembers expects members of three Linear layers ending in one output, got "
                         f"{[tuple(m.weight.shape) for m in layers]}")
    return layers[0], layers[1], layers[2]


class SparseMembers:
    """Inference-only evaluation of a chooser's member MLPs (module docstring): the members' weights
    packed once at construction (a copy: build a new one after the weights change, as
    :class:`~vihope.models.derived_weights.DerivedWeights` does for ``ModeChooser``).

    Args:
        members: the member MLPs (``ModeChooser.net`` and ``extra_nets``).
        mean, std: ``(F,)`` the chooser's input standardisation buffers.
    """

    @torch.no_grad()
    def __init__(self, members: Sequence[nn.Sequential], mean: torch.Tensor, std: torch.Tensor) -> None:
        layers = [_member_layers(m) for m in members]
        self.members = len(layers)
        self.mean, self.std = mean.detach().clone(), std.detach().clone()
        self.zero = (0.0 - self.mean) / self.std                                    # x of an all-zero feature
        w1 = torch.cat([l1.weight for l1, _, _ in layers], dim=0)                    # (M H1, F)
        self.w1 = w1.t().contiguous()                                              # (F, M H1): rows gathered
        self.b0 = torch.cat([l1.bias for l1, _, _ in layers]) + w1 @ self.zero      # empty-input constant folded
        self.w2 = torch.stack([l2.weight.t() for _, l2, _ in layers]).contiguous()  # (M, H1, H2)
        self.b2 = torch.stack([l2.bias for _, l2, _ in layers])[:, None, :]         # (M, 1, H2)
        self.w3 = torch.stack([l3.weight.t() for _, _, l3 in layers]).contiguous()  # (M, H2, 1)
        self.b3 = torch.cat([l3.bias for _, _, l3 in layers])                       # (M,)

    @torch.no_grad()
    def scores(self, features: torch.Tensor) -> torch.Tensor:
        """``(R,)`` mean member score of each raw feature row of ``(R, F)`` (module docstring)."""
        if features.ndim != 2 or features.shape[1] != self.mean.shape[0]:
            raise ValueError(f"SparseMembers.scores expects (R, {self.mean.shape[0]}) features, got "
                             f"{tuple(features.shape)}")
        features = features.to(self.w1.dtype)
        occupied = (features != 0).any(dim=0).nonzero()[:, 0]
        if len(occupied) > DENSE_FRACTION * features.shape[1]:
            h1 = self.b0 + ((features - self.mean) / self.std - self.zero) @ self.w1
        else:
            x = (features[:, occupied] - self.mean[occupied]) / self.std[occupied] - self.zero[occupied]
            h1 = torch.addmm(self.b0, x, self.w1.index_select(0, occupied))
        h1 = h1.clamp_min(0.0).reshape(len(features), self.members, -1).transpose(0, 1)   # (M, R, H1)
        h2 = torch.baddbmm(self.b2, h1, self.w2).clamp_min(0.0)                           # (M, R, H2)
        out = torch.bmm(h2, self.w3)[..., 0] + self.b3[:, None]                           # (M, R)
        return out.mean(dim=0)
