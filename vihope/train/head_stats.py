"""Input statistics of the pose heads, measured on the frozen features at the start of the ``pose`` stage.

The pose MLPs see ``concat(l̂^c, f_i, mu^p, sigma^p, l^p)``, whose parts differ in scale by orders of
magnitude (``mu^p`` in metres, ``sigma^p`` of a few cm, latents of order 1-10). Z-scoring them with
statistics of the training features (``TrainConfig.standardize_head_inputs``) lets one learning
rate fit all inputs; on this project's CPU budget it lowered the validation Angular-S error (see the
model card). The samples are evenly spaced over the train split: no random draw, so the training
RNG stream is the same with and without it.
"""

from __future__ import annotations

import torch
from torch import nn

from vihope.data.dataset import VisuoTactileDataset

__all__ = ["set_head_input_statistics"]


@torch.no_grad()
def set_head_input_statistics(model: nn.Module, dataset: VisuoTactileDataset, max_samples: int = 4096,
                              batch_size: int = 64) -> int:
    """Measure the pose-head inputs of ``model`` (eval mode) on ``dataset`` and store their mean/std.

    Args:
        model: a ViHOPE network (has ``head_features`` and ``heads.set_input_statistics``).
        dataset: the train split (un-augmented samples).
        max_samples: samples measured, evenly spaced over the split.
        batch_size: samples per forward pass.
    Returns:
        the number of samples measured. The model is left in eval mode (configure the stage after).
    """
    if not hasattr(model, "head_features"):
        raise ValueError(f"{type(model).__name__} has no pose-head features to standardise (ViHOPE models only)")
    n = len(dataset)
    take = min(max_samples, n)
    idx = torch.floor(torch.arange(take, dtype=torch.float64) * (n / take)).long()
    model.eval()
    feats = []
    for s in range(0, take, batch_size):
        batch = dataset.batch(idx[s:s + batch_size])
        enc = model.encode_inputs(batch)
        latent = model.complete(enc["latent_partial"], enc["image_feature"])
        feats.append(model.head_features(latent, enc))
    model.heads.set_input_statistics(torch.cat(feats))
    return take
