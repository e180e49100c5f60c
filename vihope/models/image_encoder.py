"""Image feature extractor ``FE_I``: a small ResNet trained from scratch, or a local ResNet-34.

The default is ResNet-style (stride-2 stem, three stages of one BasicBlock each, global average
pool, linear to ``feature_dim``, dropout on the feature during training). Pretrained ImageNet
weights cannot be downloaded here; pass ``resnet34_weights`` (a local torchvision state-dict file)
to use torchvision's ResNet-34 instead (torchvision must be installed).
"""

from __future__ import annotations

import os

import torch
from torch import nn

__all__ = ["SeededDropout", "BasicBlock", "ImageEncoder", "ResNet34Encoder", "build_image_encoder"]


class SeededDropout(nn.Module):
    """Dropout whose mask is drawn from ``self.generator`` (a ``torch.Generator`` the trainer sets).

    ``nn.Dropout`` can only use torch's global RNG; this keeps training reproducible from an
    explicit generator. With ``generator = None`` the global RNG is used. Identity in eval mode.
    """

    def __init__(self, p: float) -> None:
        super().__init__()
        self.p = float(p)
        self.generator: torch.Generator | None = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        keep = torch.rand(x.shape, generator=self.generator, device=x.device, dtype=x.dtype) >= self.p
        return x * keep / (1.0 - self.p)


class BasicBlock(nn.Module):
    """Two 3x3 convs with BN/ReLU and a projected shortcut; ``stride`` 2 halves the map."""

    def __init__(self, c_in: int, c_out: int, stride: int = 2) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.short = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.bn1(self.conv1(x)))
        return torch.relu(self.bn2(self.conv2(y)) + self.short(x))


class ImageEncoder(nn.Module):
    """``(B, 3, S, S)`` normalised image -> ``f_i (B, feature_dim)``; ``feature_map`` gives the ``S/4`` map too."""

    def __init__(self, channels: tuple[int, int, int, int], feature_dim: int, dropout: float) -> None:
        super().__init__()
        c0, c1, c2, c3 = channels
        self.stem = nn.Sequential(nn.Conv2d(3, c0, 3, 2, 1, bias=False), nn.BatchNorm2d(c0), nn.ReLU(inplace=True))
        self.stage1 = BasicBlock(c0, c1)
        self.stage2 = BasicBlock(c1, c2)
        self.stage3 = BasicBlock(c2, c3)
        self.fc = nn.Linear(c3, feature_dim)
        self.dropout = SeededDropout(dropout)
        self.map_channels = c1
        self.feature_dim = feature_dim

    def feature_map(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(f_i (B, F), stage-1 map (B, c1, S/4, S/4))``."""
        if image.ndim != 4 or image.shape[1] != 3:
            raise ValueError(f"ImageEncoder expects (B, 3, S, S) images, got {tuple(image.shape)}")
        m = self.stage1(self.stem(image))
        x = self.stage3(self.stage2(m))
        f = self.dropout(self.fc(x.mean(dim=(2, 3))))
        return f, m

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.feature_map(image)[0]


class ResNet34Encoder(nn.Module):
    """torchvision ResNet-34 trunk with local weights, linear to ``feature_dim``, dropout."""

    def __init__(self, weights_path: str, feature_dim: int, dropout: float) -> None:
        super().__init__()
        try:
            import torchvision  # noqa: PLC0415 - optional dependency, imported lazily
        except ImportError as e:
            raise ImportError("resnet34_weights needs torchvision, which is not installed; install a torchvision "
                              "matching your torch, or leave resnet34_weights=None for the from-scratch encoder") from e
        if not os.path.isfile(weights_path):
            raise FileNotFoundError(f"ResNet-34 weights file {weights_path} does not exist")
        net = torchvision.models.resnet34(weights=None)
        net.load_state_dict(torch.load(weights_path, map_location="cpu", weights_only=True))
        self.stem = nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool)
        self.layer1, self.layer2, self.layer3, self.layer4 = net.layer1, net.layer2, net.layer3, net.layer4
        self.fc = nn.Linear(512, feature_dim)
        self.dropout = SeededDropout(dropout)
        self.map_channels = 64
        self.feature_dim = feature_dim

    def feature_map(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        m = self.layer1(self.stem(image))
        x = self.layer4(self.layer3(self.layer2(m)))
        return self.dropout(self.fc(x.mean(dim=(2, 3)))), m

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.feature_map(image)[0]


def build_image_encoder(channels: tuple[int, int, int, int], feature_dim: int, dropout: float,
                        resnet34_weights: str | None = None) -> nn.Module:
    """The from-scratch :class:`ImageEncoder`, or :class:`ResNet34Encoder` when weights are given."""
    if resnet34_weights:
        return ResNet34Encoder(resnet34_weights, feature_dim, dropout)
    return ImageEncoder(channels, feature_dim, dropout)
