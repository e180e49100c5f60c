"""The network copy an estimator runs: BatchNorm folded into the preceding convolutions, pose-head
ensembles frozen (same outputs up to float rounding, fewer ops per frame).

Folding saved roughly 1 ms of the ~9 ms batch-1 ViHOPE forward on a 2-core CPU (release 1).
"""

from __future__ import annotations

import copy

from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from vihope.models.head_ensemble import PoseHeadEnsemble
from vihope.models.image_encoder import BasicBlock
from vihope.models.mode_chooser import ModeChooser

__all__ = ["fuse_batchnorm", "inference_copy"]

_CONVS = (nn.Conv1d, nn.Conv2d, nn.Conv3d, nn.ConvTranspose3d)
_NORMS = (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d)


def fuse_batchnorm(model: nn.Module) -> nn.Module:
    """An eval-mode deep copy of ``model`` with every ``conv -> BatchNorm`` pair folded into the conv.

    Covers consecutive pairs inside ``nn.Sequential`` containers and the convolutions of
    :class:`BasicBlock`; the original model is untouched. Use for inference only.
    """
    fused = copy.deepcopy(model).eval()
    for mod in fused.modules():
        if isinstance(mod, nn.Sequential):
            for i in range(len(mod) - 1):
                conv, bn = mod[i], mod[i + 1]
                if isinstance(conv, _CONVS) and isinstance(bn, _NORMS):
                    mod[i] = fuse_conv_bn_eval(conv, bn, transpose=isinstance(conv, nn.ConvTranspose3d))
                    mod[i + 1] = nn.Identity()
        if isinstance(mod, BasicBlock):
            mod.conv1, mod.bn1 = fuse_conv_bn_eval(mod.conv1, mod.bn1), nn.Identity()
            mod.conv2, mod.bn2 = fuse_conv_bn_eval(mod.conv2, mod.bn2), nn.Identity()
    return fused


def inference_copy(model: nn.Module) -> nn.Module:
    """:func:`fuse_batchnorm` of ``model``, with every :class:`PoseHeadEnsemble` and
    :class:`~vihope.models.mode_chooser.ModeChooser` in it frozen (their ``freeze``: packed weights
    built once, no weight checks per call): for inference only, as it will not see later weight changes."""
    copy_ = fuse_batchnorm(model)
    for mod in copy_.modules():
        if isinstance(mod, (PoseHeadEnsemble, ModeChooser)):
            mod.freeze()
    return copy_
