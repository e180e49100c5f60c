"""A learned choice among the grid heads' largest rotation modes (``ModelConfig.mode_chooser``; not in the paper).

The grid heads often put the right rotation in their second or third mode rather than the first:
a flat wrench or scissors turned over fits the visuotactile cloud as well as the true pose, and
only the colours of the two faces tell them apart (release 21, validation: Angular-S 9.3 deg from
the first mode, 4.1 deg from the best of three; :mod:`vihope.models.rotation_modes`). The heads see
the colours only in the normalised frame, where the two poses look alike. This module asks, per
candidate rotation ``R_k`` (with the heads' position ``t``), whether the colours of the visible
depth points make sense *in that candidate's object frame*: each point ``p`` goes to
``R_k^T (p - t)``, the coloured points are binned on a ``G^3`` grid over ``[-extent, extent]^3``
metres of the object frame (mean colour and point fraction per cell,
:func:`~vihope.models.color_grid.binned_colors`), and the view direction ``-t / |t|`` goes to the
object frame too. A wrench's light front seen from its front side is a consistent candidate; the
same pixels under the flipped candidate put the light colour on the back. An MLP scores each
candidate from that, the candidate's rotation and its mode descriptors
(:data:`~vihope.models.rotation_modes.MODE_DESCRIPTORS`, also relative to the first mode); the
highest score wins. The object's identity and model are never given: the chooser learns appearance
from the training objects, as the heads do.

Options (release 24 uses both): ``label_side`` adds the cosine a crop CNN reads for which way the
object's label side faces (:mod:`vihope.models.label_side`), and ``members`` averages the scores of
several MLPs fitted under different seeds on the same inputs (:func:`merge_choosers`). In eval mode
without gradients :meth:`ModeChooser.scores` reads only the first-layer columns of occupied grid cells
(:mod:`vihope.models.sparse_members`; the same scores up to float summation order).

Trained after the heads (:mod:`vihope.train.chooser_fit`, ``vihope-chooser fit``) on frames the heads never saw,
by minimising the expected angular error of the softmax over the candidates. Inference only in the
network (``ViHOPENet.forward`` in eval mode); the heads' training never sees it.

Shapes: ``modes (B, K, 4)`` wxyz cam <- obj, ``descriptors (B, K, 3)``, ``position (B, 3)`` m,
``points (B, N, 3)`` camera frame m, ``visible (B, N)`` bool, ``colors (B, N, 3)``;
features ``(B, K, F)`` with ``F = 4 G^3 + 18`` (+ 4 with the label side).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from vihope.models.color_grid import binned_colors
from vihope.models.derived_weights import DerivedWeights
from vihope.models.label_side import LABEL_SIDE_COLUMNS, LabelSideNet, label_side_columns
from vihope.models.rotation import quat_to_matrix_torch
from vihope.models.rotation_modes import top_modes
from vihope.models.sparse_members import SparseMembers

if TYPE_CHECKING:
    from vihope.models.config import ModelConfig

__all__ = ["CHOOSER_HIDDEN", "chooser_feature_dim", "candidate_features", "mode_candidates", "ModeChooser",
           "merge_choosers"]

#: Hidden widths of the chooser's MLP.
CHOOSER_HIDDEN = (256, 256)


def chooser_feature_dim(cells: int) -> int:
    """``F``: the colour grid's ``4 G^3`` values, the view direction (3), the rotation (9), the mode
    descriptors (3) and their differences to the first mode's (3)."""
    return 4 * cells ** 3 + 18


def candidate_features(modes: torch.Tensor, descriptors: torch.Tensor, position: torch.Tensor, points: torch.Tensor,
                       visible: torch.Tensor, colors: torch.Tensor, cells: int, extent: float) -> torch.Tensor:
    """``(B, K, F)`` float32 features of each candidate rotation (module docstring)."""
    b, k = modes.shape[:2]
    if modes.shape != (b, k, 4) or descriptors.shape != (b, k, 3) or position.shape != (b, 3) \
            or points.ndim != 3 or points.shape[0] != b or points.shape[2] != 3 \
            or visible.shape != points.shape[:2] or colors.shape != points.shape:
        raise ValueError(f"candidate_features: expected modes (B, K, 4), descriptors (B, K, 3), position (B, 3), "
                         f"points (B, N, 3), visible (B, N), colors (B, N, 3); got {tuple(modes.shape)}, "
                         f"{tuple(descriptors.shape)}, {tuple(position.shape)}, {tuple(points.shape)}, "
                         f"{tuple(visible.shape)}, {tuple(colors.shape)}")
    rot = quat_to_matrix_torch(modes.double().reshape(-1, 4)).reshape(b, k, 3, 3)          # cam <- obj
    t = position.double()
    rel = points.double() - t[:, None, :]                                                     # (B, N, 3)
    obj = torch.einsum("bkji,bnj->bkni", rot, rel)                                            # R_k^T (p - t)
    grid = binned_colors((obj / extent).float().reshape(b * k, -1, 3), visible.repeat_interleave(k, dim=0),
                         colors.float().repeat_interleave(k, dim=0), cells, 1.0).reshape(b, k, -1)
    view = -t / t.norm(dim=1, keepdim=True).clamp_min(1e-9)
    view_obj = torch.einsum("bkji,bj->bki", rot, view)
    desc = descriptors.double()
    parts = [grid.double(), view_obj, rot.reshape(b, k, 9), desc, desc - desc[:, :1]]
    return torch.cat(parts, dim=2).float()


def _pack_members(chooser: "ModeChooser") -> SparseMembers:
    return SparseMembers((chooser.net, *chooser.extra_nets), chooser.input_mean, chooser.input_std)


def mode_candidates(probs: torch.Tensor, bins: int, count: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(modes (B, K, 4), descriptors (B, K, 3), valid (B, K))`` of ``(B, N)`` grid probabilities
    (:func:`~vihope.models.rotation_modes.top_modes`), as tensors on ``probs``' device."""
    modes, desc, valid = top_modes(probs.detach().double().cpu().numpy(), bins, count)
    return tuple(torch.from_numpy(np.ascontiguousarray(a)).to(probs.device) for a in (modes, desc, valid))


class ModeChooser(nn.Module):
    """Scores ``candidates`` rotation modes of a grid head from pose-conditioned colour features.

    Args:
        cells: ``G``, cells per axis of the object-frame colour grid (>= 1).
        candidates: ``K``, modes considered (>= 2).
        extent: half side (m) of the object-frame grid; the largest object's half length or a bit more.
        dropout: after the first hidden layer, in training.
        label_side: with a :class:`~vihope.models.label_side.LabelSideNet` on the crop, whose label-side
            cosine adds :data:`~vihope.models.label_side.LABEL_SIDE_COLUMNS` features
            (:func:`~vihope.models.label_side.label_side_columns`); :meth:`forward` then needs ``crops``.
        members: MLPs whose scores are averaged (``net``, then ``extra_nets``; fitted under different
            seeds on the same inputs and joined by :func:`merge_choosers`).

    ``input_mean`` / ``input_std`` (buffers, ``(F,)``) standardise the features; :mod:`vihope.train.chooser_fit`
    sets them from the training features.
    """

    #: In eval mode without gradients, score through :class:`~vihope.models.sparse_members.SparseMembers`
    #: (False: the members' dense layers, as in training; for checks).
    sparse_inference: bool = True

    def __init__(self, cells: int, candidates: int, extent: float, dropout: float = 0.1,
                 label_side: bool = False, members: int = 1) -> None:
        super().__init__()
        self.cells, self.candidates, self.extent = int(cells), int(candidates), float(extent)
        self.label_side = LabelSideNet() if label_side else None
        dim = self.feature_dim
        self.register_buffer("input_mean", torch.zeros(dim))
        self.register_buffer("input_std", torch.ones(dim))
        if isinstance(members, bool) or not isinstance(members, int) or members < 1:
            raise ValueError(f"ModeChooser members must be a positive integer, got {members!r}")
        h1, h2 = CHOOSER_HIDDEN

        def mlp() -> nn.Sequential:
            return nn.Sequential(nn.Linear(dim, h1), nn.ReLU(), nn.Dropout(dropout), nn.Linear(h1, h2), nn.ReLU(),
                                 nn.Linear(h2, 1))
        self.net = mlp()
        self.extra_nets = nn.ModuleList([mlp() for _ in range(members - 1)])
        self._sparse_cache = DerivedWeights(_pack_members)

    @staticmethod
    def from_config(config: "ModelConfig") -> "ModeChooser | None":
        """The chooser ``config`` describes (``mode_chooser`` cells and the ``mode_chooser_*`` fields), or
        None when ``mode_chooser`` is 0."""
        if not config.mode_chooser:
            return None
        return ModeChooser(config.mode_chooser, config.mode_chooser_candidates, config.mode_chooser_extent,
                           label_side=config.mode_chooser_label_side, members=config.mode_chooser_members)

    @property
    def members(self) -> int:
        """MLPs whose scores :meth:`scores` averages."""
        return 1 + len(self.extra_nets)

    @property
    def feature_dim(self) -> int:
        """``F`` of :meth:`scores`: :func:`chooser_feature_dim`, plus the label-side columns when on."""
        return chooser_feature_dim(self.cells) + (LABEL_SIDE_COLUMNS if self.label_side is not None else 0)

    def scores(self, features: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """``(B, K)`` scores of ``(B, K, F)`` candidate features; invalid candidates ``-inf``."""
        if features.ndim != 3 or features.shape[2] != self.feature_dim or valid.shape != features.shape[:2]:
            raise ValueError(f"ModeChooser.scores expects (B, K, {self.feature_dim}) features and (B, K) valid, got "
                             f"{tuple(features.shape)} and {tuple(valid.shape)}")
        if self.sparse_inference and not self.training and not torch.is_grad_enabled():
            b, k, f = features.shape
            s = self._sparse_members().scores(features.reshape(b * k, f)).reshape(b, k)
            return s.masked_fill(~valid, float("-inf"))
        x = (features - self.input_mean) / self.input_std
        s = self.net(x)[..., 0]
        for net in self.extra_nets:
            s = s + net(x)[..., 0]
        return (s / self.members).masked_fill(~valid, float("-inf"))

    def freeze(self) -> None:
        """For an inference-only copy: pack the members (and fuse the label-side CNNs) now and keep them
        for good, without checking the weights on each call (:meth:`DerivedWeights.freeze`; later weight
        changes are not seen). :func:`vihope.models.fusion.inference_copy` freezes the estimator's copy."""
        self._sparse_cache.freeze(self)
        if self.label_side is not None:
            self.label_side.freeze()

    def _sparse_members(self) -> SparseMembers:
        """The members' inference path over occupied columns (:mod:`vihope.models.sparse_members`),
        packed again whenever the chooser's weights change."""
        return self._sparse_cache.get(self)

    @torch.no_grad()
    def forward(self, probs: torch.Tensor, bins: int, position: torch.Tensor, points: torch.Tensor,
                visible: torch.Tensor, colors: torch.Tensor, crops: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(quaternion (B, 4) wxyz w >= 0, chosen mode index (B,))`` for ``(B, N)`` grid probabilities
        (``crops``: :func:`~vihope.models.label_side.label_side_crops` of the batch, with ``label_side``)."""
        modes, desc, valid = mode_candidates(probs, bins, self.candidates)
        feats = candidate_features(modes, desc, position, points, visible, colors, self.cells, self.extent)
        if self.label_side is not None:
            if crops is None:
                raise ValueError("this ModeChooser has a label-side CNN: pass crops (label_side_crops of the batch)")
            feats = label_side_columns(feats, self.label_side(crops), self.cells)
        chosen = self.scores(feats, valid).argmax(dim=1)
        q = modes[torch.arange(len(chosen), device=modes.device), chosen]
        return torch.where(q[:, :1] < 0, -q, q).to(position.dtype), chosen


def merge_choosers(choosers: "list[ModeChooser]") -> ModeChooser:
    """One chooser averaging the scores of ``choosers``' MLPs (each chooser's members, in order).

    They must share the grid, candidates, input standardisation and label-side CNNs (choosers fitted
    under different seeds on the same inputs: ``scripts/chooser_seeds.py``); else ``ValueError``."""
    if not choosers:
        raise ValueError("merge_choosers needs at least one chooser")
    first = choosers[0]
    for i, c in enumerate(choosers[1:], 1):
        if (c.cells, c.candidates, c.extent) != (first.cells, first.candidates, first.extent):
            raise ValueError(f"chooser {i} has cells, candidates, extent {(c.cells, c.candidates, c.extent)}, chooser "
                             f"0 {(first.cells, first.candidates, first.extent)}")
        if (c.label_side is None) != (first.label_side is None) or (c.label_side is not None and not all(
                torch.equal(a, b) for a, b in zip(c.label_side.state_dict().values(),
                                                  first.label_side.state_dict().values()))):
            raise ValueError(f"chooser {i} has other label-side CNNs than chooser 0; merge choosers fitted on the same "
                             "label-side cosines")
        if not (torch.allclose(c.input_mean, first.input_mean, rtol=1e-5, atol=1e-6)
                and torch.allclose(c.input_std, first.input_std, rtol=1e-5, atol=1e-6)):
            raise ValueError(f"chooser {i} standardises its features otherwise than chooser 0: merge choosers "
                             "fitted on the same inputs")
    nets = [n for c in choosers for n in (c.net, *c.extra_nets)]
    merged = ModeChooser(first.cells, first.candidates, first.extent, label_side=first.label_side is not None,
                         members=len(nets))
    merged.input_mean.copy_(first.input_mean)
    merged.input_std.copy_(first.input_std)
    if first.label_side is not None:
        merged.label_side.load_state_dict(first.label_side.state_dict())
    for target, source in zip((merged.net, *merged.extra_nets), nets):
        target.load_state_dict(source.state_dict())
    return merged.eval()
