"""Warm starts: initialise a model from another run's checkpoint before training.

The ablations share stages with the full model (No-Vis-MLP has ViHOPE's autoencoder and cGAN;
No-Vis-GAN and No-Point-Cloud its autoencoder). ``vihope-train --init-from RUN/stage_ae.pt
--init-modules encoder,decoder --ae-epochs 0`` reuses them instead of retraining, which is both
cheaper and a cleaner ablation (only the switched part differs).
"""

from __future__ import annotations

import os
from typing import Sequence

from torch import nn

from vihope.checkpoint import load_checkpoint

__all__ = ["load_initial_weights"]


def load_initial_weights(model: nn.Module, path: str | os.PathLike, modules: Sequence[str] | None = None) -> dict:
    """Copy the tensors of checkpoint ``path`` into ``model`` where names and shapes match.

    Args:
        model: the freshly built network.
        path: a ``model.pt`` / ``stage_*.pt`` / ``checkpoint.pt`` file (its ``state_dict``).
        modules: top-level submodules to take (``("encoder", "decoder")``); None = every matching tensor.
    Returns:
        ``{"loaded": [names], "skipped": [names whose shape differs or that are not in the checkpoint]}``.
    Raises:
        ValueError: a named module is not a submodule of ``model``, or nothing could be loaded.
    """
    own = model.state_dict()
    if modules is not None:
        children = {name for name, _ in model.named_children()}
        missing = [m for m in modules if m not in children]
        if missing:
            raise ValueError(f"--init-modules {missing} are not modules of this model; choose from {sorted(children)}")
        wanted = {k for k in own if k.split(".", 1)[0] in set(modules)}
    else:
        wanted = set(own)
    source = load_checkpoint(path)["state_dict"]
    loaded, skipped = [], []
    for k in sorted(wanted):
        if k in source and source[k].shape == own[k].shape:
            own[k] = source[k].clone()
            loaded.append(k)
        else:
            skipped.append(k)
    if not loaded:
        raise ValueError(f"{path} has no tensor matching this model's {sorted(modules) if modules else 'parameters'} "
                         "by name and shape; is it a checkpoint of the same model kind?")
    model.load_state_dict(own)
    return {"loaded": loaded, "skipped": skipped}
