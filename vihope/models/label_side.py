"""Which way the label side faces: crop CNNs for the mode chooser (``ModelConfig.mode_chooser_label_side``).

Not in the paper.

The chooser's hardest choice is a near-symmetric object's face: the adjustable wrench's light and
dark grey sides trade places under randomised light intensity, so the colours of its own points
alone are ambiguous. The whole RGB crop also shows the fingers, lit by the same lights: a small CNN
on the crop (plus a fourth channel marking the pixels the depth points project to) regresses ``c``,
the cosine between the object's label-side normal (``ObjectLibrary.label_axes``) and the direction
to the camera, both in the object frame. The chooser then gets ``c`` and ``c`` times each
candidate's view direction (:func:`label_side_columns`): a candidate whose view direction agrees
with the CNN's sign of ``c`` on the label axis is consistent.

Cross-fitted (:mod:`vihope.train.label_side_fit`): :data:`LABEL_SIDE_FOLDS` CNNs, each trained on the
frames of half the trajectories, so that the chooser trains on predictions for frames their CNN
never saw; at inference ``c`` is the mean of the CNNs. Session 35's prototype
(``scripts/chooser_cnn_prototype.py front``) measured -0.36 deg Angular-S on held-out trajectories.

Shapes: crops ``(B, 4, S, S)`` uint8 (RGB, point mask 0/255), ``c (B,)`` in [-1, 1].
"""

from __future__ import annotations

import torch
from torch import nn

from vihope.models.derived_weights import DerivedWeights
from vihope.models.point_fusion import project_to_crop
from vihope.models.rotation import quat_to_matrix_torch

__all__ = ["LABEL_SIDE_FOLDS", "LABEL_SIDE_WIDTH", "LABEL_SIDE_COLUMNS", "label_side_crops", "label_side_columns",
           "label_cosines", "crop_cnn", "fused_crop_cnns", "LabelSideNet"]

#: CNNs of the cross-fit (each trained on the trajectories of one fold).
LABEL_SIDE_FOLDS = 2
#: Channels of the first conv block (then 2x, 2x, 4x).
LABEL_SIDE_WIDTH = 32
#: Feature columns :func:`label_side_columns` adds: ``c`` and ``c`` times the view direction.
LABEL_SIDE_COLUMNS = 4


@torch.no_grad()
def label_side_crops(batch: dict[str, torch.Tensor], chunk: int = 1024) -> torch.Tensor:
    """``(B, 4, S, S)`` uint8: the batch's ``rgb_crop`` and a channel that is 255 at the pixels its
    depth points (``depth_points``, ``depth_count``, ``K``, ``crop_box``) project to."""
    rgb = batch["rgb_crop"]
    if rgb.ndim != 4 or rgb.shape[3] != 3 or rgb.shape[1] != rgb.shape[2]:
        raise ValueError(f"label_side_crops expects rgb_crop (B, S, S, 3), got {tuple(rgb.shape)}")
    n, size = rgb.shape[0], rgb.shape[1]
    mask = torch.zeros(n, size, size, dtype=torch.uint8, device=rgb.device)
    for s in range(0, n, chunk):
        sl = slice(s, min(s + chunk, n))
        g = project_to_crop(batch["depth_points"][sl].float(), batch["K"][sl].float(), batch["crop_box"][sl])
        ij = ((g + 1) / 2 * size).long().clamp(0, size - 1)
        valid = torch.arange(g.shape[1], device=g.device)[None] < batch["depth_count"][sl][:, None]
        rows = torch.arange(s, sl.stop, device=g.device)[:, None].expand_as(valid)
        mask[rows[valid], ij[..., 1][valid], ij[..., 0][valid]] = 255
    return torch.cat([rgb.permute(0, 3, 1, 2).to(torch.uint8), mask[:, None]], 1).contiguous()


def label_cosines(quaternion: torch.Tensor, position: torch.Tensor, axes: torch.Tensor) -> torch.Tensor:
    """``(B,)`` cosine between ``axes (B, 3)`` (object frame) and the direction to the camera
    ``-t / |t|`` in the object frame, for poses ``quaternion (B, 4)`` wxyz cam <- obj, ``position (B, 3)``."""
    rot = quat_to_matrix_torch(quaternion.double())
    t = position.double()
    view = -t / t.norm(dim=1, keepdim=True).clamp_min(1e-9)
    return torch.einsum("bij,bj,bi->b", rot, axes.double(), view).float()


def label_side_columns(features: torch.Tensor, cosine: torch.Tensor, cells: int) -> torch.Tensor:
    """``(B, K, F + 4)``: chooser features ``(B, K, F)`` (:func:`~vihope.models.mode_chooser.candidate_features`
    on a ``cells^3`` grid) with ``c`` and ``c`` times each candidate's object-frame view direction."""
    if cosine.shape != features.shape[:1]:
        raise ValueError(f"label_side_columns: expected one cosine per frame ({features.shape[0]},), "
                         f"got {tuple(cosine.shape)}")
    start = 4 * cells ** 3
    view = features[:, :, start:start + 3].float()
    c = cosine.float()[:, None, None].expand(-1, features.shape[1], 1)
    return torch.cat([features, c.to(features.dtype), (view * c).to(features.dtype)], dim=2)


def crop_cnn(width: int = LABEL_SIDE_WIDTH, out: int = 1) -> nn.Sequential:
    """Four stride-2 conv + batch-norm + ReLU blocks on ``(B, 4, S, S)``, global average pool, linear to ``out``."""
    def block(a: int, b: int, k: int) -> list[nn.Module]:
        return [nn.Conv2d(a, b, k, 2, k // 2), nn.BatchNorm2d(b), nn.ReLU()]
    w = width
    return nn.Sequential(*block(4, w, 5), *block(w, 2 * w, 3), *block(2 * w, 2 * w, 3), *block(2 * w, 4 * w, 3),
                         nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(4 * w, out))


def _folded(conv: nn.Conv2d, bn: nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
    """``conv`` then ``bn`` (a batch norm, eval statistics; or an identity, where one was folded already)
    as one convolution's weight and bias."""
    if not isinstance(bn, nn.BatchNorm2d):
        return conv.weight, conv.bias
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    return conv.weight * scale[:, None, None, None], (conv.bias - bn.running_mean) * scale + bn.bias


def _crop_cnn_parts(cnn: nn.Sequential) -> tuple[list[tuple[nn.Conv2d, nn.Module]], list[nn.Linear]]:
    """``[(conv, the module after it)]`` and the linear layers of a :func:`crop_cnn` (its batch norms may
    have been folded into identities, as :func:`vihope.models.fusion.fuse_batchnorm` does)."""
    mods = list(cnn)
    convs = [(m, mods[i + 1]) for i, m in enumerate(mods[:-1]) if isinstance(m, nn.Conv2d)]
    return convs, [m for m in mods if isinstance(m, nn.Linear)]


@torch.no_grad()
def fused_crop_cnns(cnns: "list[nn.Sequential] | nn.ModuleList") -> nn.Sequential:
    """``K`` :func:`crop_cnn` networks (eval mode) as one: ``(B, 4, S, S)`` -> ``(B, K)``, column ``k``
    network ``k``'s output to float rounding (each batch norm folded into its convolution, the first
    convolution's filters stacked, the later ones grouped ``K`` ways, the last linear block-diagonal).
    At batch 1 it runs a third of the operations of ``K`` separate calls (session 38: 0.83 -> 0.56 ms
    for release 25's two CNNs, caches evicted between calls)."""
    parts = [_crop_cnn_parts(c) for c in cnns]
    k = len(parts)
    if k == 0 or any(len(p[0]) != len(parts[0][0]) or not p[0] or len(p[1]) != 1 or p[1][0].out_features != 1
                     for p in parts):
        raise ValueError("fused_crop_cnns expects crop_cnn networks (conv + batch norm blocks, one linear to 1 output)")
    layers: list[nn.Module] = []
    for j, (first, _) in enumerate(parts[0][0]):
        weights, biases = zip(*[_folded(*p[0][j]) for p in parts])
        conv = nn.Conv2d(first.in_channels * (1 if j == 0 else k), first.out_channels * k, first.kernel_size,
                         first.stride, first.padding, groups=1 if j == 0 else k)
        conv.weight.copy_(torch.cat(weights))
        conv.bias.copy_(torch.cat(biases))
        layers += [conv, nn.ReLU()]
    width = parts[0][1][0].in_features
    linear = nn.Linear(width * k, k)
    linear.weight.zero_()
    for i, p in enumerate(parts):
        linear.weight[i, i * width:(i + 1) * width] = p[1][0].weight[0]
    linear.bias.copy_(torch.cat([p[1][0].bias for p in parts]))
    return nn.Sequential(*layers, nn.AdaptiveAvgPool2d(1), nn.Flatten(), linear).eval()


def _fuse(net: "LabelSideNet") -> nn.Sequential:
    return fused_crop_cnns(net.cnns)


class LabelSideNet(nn.Module):
    """:data:`LABEL_SIDE_FOLDS` crop CNNs; :meth:`forward` is the mean of their ``tanh`` outputs.

    In eval mode without gradients :meth:`forward` runs them as one network (:func:`fused_crop_cnns`,
    rebuilt whenever the weights change: :class:`~vihope.models.derived_weights.DerivedWeights`);
    ``fused_inference = False`` keeps the separate CNNs (for checks)."""

    #: In eval mode without gradients, run the CNNs as one fused network.
    fused_inference: bool = True

    def __init__(self, folds: int = LABEL_SIDE_FOLDS, width: int = LABEL_SIDE_WIDTH) -> None:
        super().__init__()
        self.cnns = nn.ModuleList([crop_cnn(width) for _ in range(folds)])
        self._fused = DerivedWeights(_fuse)

    def freeze(self) -> None:
        """Fuse the CNNs now and keep the fused network for good (later weight changes are not seen)."""
        self._fused.freeze(self)

    @staticmethod
    def as_input(crops: torch.Tensor) -> torch.Tensor:
        """uint8 ``(B, 4, S, S)`` -> float in [-0.5, 0.5]."""
        if crops.ndim != 4 or crops.shape[1] != 4 or crops.dtype != torch.uint8:
            raise ValueError(f"LabelSideNet expects (B, 4, S, S) uint8 crops (label_side_crops), got "
                             f"{tuple(crops.shape)} {crops.dtype}")
        return crops.float() / 255.0 - 0.5

    def fold(self, index: int, crops: torch.Tensor) -> torch.Tensor:
        """``(B,)`` ``c`` of CNN ``index`` alone."""
        return torch.tanh(self.cnns[index](self.as_input(crops))[:, 0])

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        """``(B,)`` mean ``c`` of the CNNs."""
        x = self.as_input(crops)
        if self.fused_inference and not self.training and not torch.is_grad_enabled():
            return torch.tanh(self._fused.get(self)(x)).mean(1)
        return torch.stack([torch.tanh(cnn(x)[:, 0]) for cnn in self.cnns]).mean(0)
