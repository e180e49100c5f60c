"""Input statistics of the pose heads, measured on frozen features when a heads-only stage starts.

The pose MLPs see ``concat(l̂^c, f_i, mu^p, sigma^p, l^p)``: learned features of order 1, and the
partial cloud's centroid ``mu^p`` and scale ``sigma^p`` in metres (a spread of 2-3 cm), which an MLP
initialised for unit inputs barely sees. ``TrainConfig.standardize_head_inputs`` z-scores those
metric columns (the model's ``head_geometry_columns``) with statistics of the training set, measured
at the start of ViHOPE's ``pose`` and ``refit`` stages and of the baselines' ``direct`` stage. In
the ``refit`` stage every module has been trained and is frozen, and
``TrainConfig.standardize_frozen_features`` z-scores the learned features too (``all_columns``).
Not in the ``pose`` stage: a module may still be untrained there (No-Shape-Completion's image
encoder is first trained end to end), and its eval-mode output, about 0.003 wide, would be
amplified once the end-to-end stage trains it (measured: 2.4 cm after that stage instead of 0.7).
Nor in the ``direct`` stage, which trains the features from scratch (see
:mod:`vihope.models.pose_heads`). The samples are evenly spaced over the train
split: no random draw, so the training RNG stream is the same with and without it.
"""

from __future__ import annotations

import torch
from torch import nn

from vihope.data.dataset import VisuoTactileDataset
from vihope.models.pose_heads import MIN_FEATURE_STD

__all__ = ["set_head_input_statistics", "standardize_frozen_inputs"]


@torch.no_grad()
def set_head_input_statistics(model: nn.Module, dataset: VisuoTactileDataset, max_samples: int = 4096,
                              batch_size: int = 64, all_columns: bool = False) -> int:
    """Measure the inputs of ``model.heads`` (a :class:`~vihope.models.pose_heads.PoseHeads`) on
    ``dataset`` with the model in eval mode, and store their mean/std in the heads.

    Args:
        model: a network with pose heads (ViHOPE and its ablations; the ViTa/DenseFusion baselines).
        dataset: the train split (un-augmented samples).
        max_samples: samples measured, evenly spaced over the split.
        batch_size: samples per forward pass.
        all_columns: z-score every input column (for heads on trained, frozen features: the
            ``refit`` stage), not only the model's ``head_geometry_columns``; the learned
            columns' std is floored at :data:`~vihope.models.pose_heads.MIN_FEATURE_STD`.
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
    geometry = getattr(model, "head_geometry_columns", None)
    if not all_columns:
        heads.set_input_statistics(torch.cat(feats), geometry)
        return take
    standardize_frozen_inputs(heads, torch.cat(feats), geometry)
    return take


def standardize_frozen_inputs(heads: nn.Module, features: torch.Tensor, geometry: tuple[int, int] | None) -> None:
    """z-score every column of the heads' input from ``features (N, D)`` (the refit stage's rule):
    the learned columns' std is floored at :data:`~vihope.models.pose_heads.MIN_FEATURE_STD`, the
    metric columns ``geometry = [start, stop)`` (None = none) are not floored."""
    floor = torch.full((heads.in_dim,), MIN_FEATURE_STD)    # learned columns: never amplified past 1 / 0.1
    if geometry is not None:
        floor[geometry[0]:geometry[1]] = 0.0
    heads.set_input_statistics(features, None, min_std=floor)
