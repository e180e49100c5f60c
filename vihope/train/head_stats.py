"""Input statistics of the pose heads, measured on the frozen features at the start of the ``pose`` stage.

The pose MLPs see ``concat(l̂^c, f_i, mu^p, sigma^p, l^p)``, whose parts differ in scale by orders of
magnitude (``mu^p`` in metres, ``sigma^p`` of a few cm, latents of order 1-10). Z-scoring them with
statistics of the training features (``TrainConfig.standardize_head_inputs``) lets one learning
rate fit all inputs. ViHOPE measures them at the start of its ``pose`` stage (frozen features); the
ViTa/DenseFusion baselines at the start of their single ``direct`` stage (features of the freshly
initialised network: the statistics matter for ``mu^p``/``sigma^p``, the rest the network adapts to).
The samples are evenly spaced over the train split: no random draw, so the training RNG stream is
the same with and without it.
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
    heads.set_input_statistics(torch.cat(feats))
    return take
