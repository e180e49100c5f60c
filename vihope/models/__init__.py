"""ViHOPE's networks and the baselines; :func:`build_model` makes one from a :class:`ModelConfig`."""

from __future__ import annotations

import torch
from torch import nn

from vihope.models.config import ABLATIONS, MODEL_KINDS, ModelConfig
from vihope.models.point_fusion import PointFusionNet
from vihope.models.vihope_net import ViHOPENet
from vihope.models.voxel_cnn import VoxelCompletionCNN

__all__ = ["ABLATIONS", "MODEL_KINDS", "ModelConfig", "PointFusionNet", "ViHOPENet", "VoxelCompletionCNN",
           "build_model"]


def build_model(config: ModelConfig, seed: int = 0) -> nn.Module:
    """The network for ``config.kind``, initialised from ``seed`` (global torch RNG state is restored)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return _build(config)


def _build(config: ModelConfig) -> nn.Module:
    if config.kind == "vihope":
        return ViHOPENet(config)
    if config.kind in ("vita", "densefusion"):
        return PointFusionNet(config)
    if config.kind == "voxel_cnn":
        return VoxelCompletionCNN(config)
    raise ValueError(f"unknown model kind {config.kind!r}; choose one of {MODEL_KINDS}")
