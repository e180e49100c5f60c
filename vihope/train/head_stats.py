"""Input statistics of the pose heads, measured on the frozen features at the start of the ``pose`` stage.

The pose MLPs see ``concat(l̂^c, f_i, mu^p, sigma^p, l^p)``: learned features of order 1, and the
partial cloud's centroid ``mu^p`` and scale ``sigma^p`` in metres (a spread of 2-3 cm), which an MLP
initialised for unit inputs barely sees. ``TrainConfig.standardize_head_inputs`` z-scores those
metric columns (the model's ``head_geometry_columns``) with statistics of the training set, measured
at the start of ViHOPE's ``pose`` stage and of the baselines' ``direct`` stage. Learned features are
not rescaled (see :mod:`vihope.models.pose_heads`). The samples are evenly spaced over the train
split: no random draw, so the training RNG stream is the same with and without it.
"""

from __future__ import annotations

import torch
from torch import nn

from vihope.data.dataset import VisuoTactileDataset

__all__ = ["set_head_input_statistics"]


@torch.no_grad()
def set_head_input_statistics(model: nn.Module, dataset: VisuoTactileDataset, max_samples: int = 4096,
                              batch_size: int = 64) -> int:
    """Measure the inputs of ``model.heads`` (a :class:`~vihope.models.pose_heads.PoseHeads`) on
    ``dataset`` with the model in eval mode, and store their mean/std in the heads.

    Args:
        model: a network with pose heads (ViHOPE and its ablations; the ViTa/DenseFusion baselines).
        dataset: the train split (un-augmented samples).
        max_samples: samples measured, evenly spaced over the split.
        batch_size: samples per forward pass.
    Returns:
        the number of samples measured. The model is left in eval mode (configure the stage after).
    """
    heads = getattr(model, "heads", None)
    if heads is None or not hasattr(heads, "set_input_statistics"):
        raise ValueError(f"{type(model).__name__} has no pose heads to standardise")
    n = len(dataset)
    take = min(max_samples, n)
    idx = torch.floor(torch.arange(take, dtype=torch.float64) * (n / take)).long()
    model.eval()
    feats: list[torch.Tensor] = []
    hook = heads.register_forward_pre_hook(lambda _module, args: feats.append(args[0].detach()))
    try:
        for s in range(0, take, batch_size):
            model(dataset.batch(idx[s:s + batch_size]), decode=False)
    finally:
        hook.remove()
    heads.set_input_statistics(torch.cat(feats), getattr(model, "head_geometry_columns", None))
    return take
