"""Cached pose-head inputs for ViHOPE's ``pose`` stage.

In the paper's third stage only the pose MLPs ``T^t``, ``T^r`` train; the encoder, the image encoder
and the generator are frozen and in eval mode (no dropout, batch-norm running statistics). Their
outputs for a sample do not change during the stage, so :func:`head_feature_cache` computes the
heads' input ``concat(l̂^c, f_i, mu^p, sigma^p, l^p)`` once per split and the stage's epochs run the
MLPs alone: about 2.5x cheaper per sample on 2 shared CPU cores (validation and checkpoint
included), so the same minutes buy several times the optimisation steps
(``TrainConfig.cache_pose_features``, on by default).

What changes against the uncached stage: the images are not colour-jittered or blurred in this
stage (the features are those of the original crops, as at inference); the end-to-end stage, which
trains the image encoder, still augments. Validation in the cached stage scores the pose on cached
validation features; IoU and Chamfer distance are measured once at the start of the stage (the
completion path is frozen, so they cannot change).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch import nn

from vihope.data.dataset import VisuoTactileDataset
from vihope.data.library import ObjectLibrary
from vihope.models.pose_heads import head_outputs
from vihope.train.config import TrainConfig
from vihope.train.rows import RowTable
from vihope.train.stages import pose_loss
from vihope.train.validate import eval_mode, mean_scores, score_predictions

__all__ = ["HeadFeatureCache", "supports_feature_cache", "head_feature_cache", "cached_pose_step",
           "validate_cached"]


@dataclass(frozen=True)
class HeadFeatureCache(RowTable):
    """Frozen pose-head inputs of one split.

    Attributes:
        features: ``(N, D)`` float32 head inputs. mu: ``(N, 3)`` m. sigma: ``(N,)`` m.
        pose: ``(N, 7)`` true ``T_cam_obj`` (position m + wxyz). object_id: ``(N,)`` int64.
    """

    features: torch.Tensor
    mu: torch.Tensor
    sigma: torch.Tensor
    pose: torch.Tensor
    object_id: torch.Tensor

    def batch(self, indices: torch.Tensor) -> dict[str, torch.Tensor]:
        """Rows ``indices`` as the keys the pose loss reads (``pose``, ``object_id``) plus the heads' inputs."""
        return {"features": self.features[indices], "mu": self.mu[indices], "sigma": self.sigma[indices],
                "pose": self.pose[indices], "object_id": self.object_id[indices]}


def supports_feature_cache(model: nn.Module) -> bool:
    """Whether ``model`` splits into frozen inputs and pose heads (ViHOPE and its ablations)."""
    return all(hasattr(model, name) for name in ("encode_inputs", "complete", "head_features", "heads"))


@torch.no_grad()
def head_feature_cache(model: nn.Module, dataset: VisuoTactileDataset, batch_size: int = 128,
                       max_samples: int | None = None,
                       transform: Callable[[dict[str, torch.Tensor]], dict[str, torch.Tensor]] | None = None
                       ) -> HeadFeatureCache:
    """The heads' inputs for the first ``max_samples`` (None = all) samples of ``dataset``, with the
    model in eval mode (its train/eval flags are restored afterwards). ``transform`` (None = none)
    maps each batch before the forward pass (an augmentation: the cached pose is the transformed
    batch's)."""
    if not supports_feature_cache(model):
        raise ValueError(f"{type(model).__name__} has no frozen-input/pose-head split to cache")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    n = len(dataset) if max_samples is None else min(len(dataset), int(max_samples))
    cols: dict[str, list[torch.Tensor]] = {k: [] for k in ("features", "mu", "sigma", "pose", "object_id")}
    with eval_mode(model):
        for s in range(0, n, batch_size):
            batch = dataset.batch(np.arange(s, min(s + batch_size, n)))
            if transform is not None:
                batch = transform(batch)
            enc = model.encode_inputs(batch)
            latent = model.complete(enc["latent_partial"], enc["image_feature"])
            cols["features"].append(model.head_features(latent, enc).float())
            cols["mu"].append(enc["mu"].float())
            cols["sigma"].append(enc["sigma"].float())
            cols["pose"].append(batch["pose"].float())
            cols["object_id"].append(batch["object_id"].long())
    return HeadFeatureCache(**{k: torch.cat(v) for k, v in cols.items()})


def cached_pose_step(model: nn.Module, batch: dict[str, torch.Tensor], opt: torch.optim.Optimizer,
                     library: ObjectLibrary, tc: TrainConfig, generator: torch.Generator) -> dict[str, float]:
    """One optimisation step of the pose heads on a :meth:`HeadFeatureCache.batch` (same loss as the
    uncached ``pose`` stage)."""
    out = head_outputs(model.heads, batch["features"], batch["mu"], batch["sigma"])
    loss, point = pose_loss(out, batch, library, tc, generator)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    return {"loss": loss.item(), "point": point.item()}


@torch.no_grad()
def validate_cached(model: nn.Module, cache: HeadFeatureCache, library: ObjectLibrary,
                    batch_size: int = 1024) -> dict[str, float]:
    """Mean pose metrics (``val_`` prefixed, as :func:`vihope.train.validate.validate`) of the heads
    on cached validation features."""
    was_training = model.heads.training
    model.heads.eval()
    try:
        est = []
        for s in range(0, len(cache), batch_size):
            p, q = model.heads(cache.features[s:s + batch_size], cache.mu[s:s + batch_size],
                               cache.sigma[s:s + batch_size])
            q = torch.where(q[:, :1] < 0, -q, q)
            est.append(torch.cat([p, q], dim=1).double())
    finally:
        model.heads.train(was_training)
    pred = {"pose_true": cache.pose.double().numpy(), "pose_est": torch.cat(est).numpy(),
            "object_id": cache.object_id.numpy()}
    return mean_scores(score_predictions(pred, library.model_points.numpy(), model.config.voxel.extent,
                                         library.symmetries))
