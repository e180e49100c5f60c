"""Image augmentations in torch, drawn from an explicit ``torch.Generator``: colour jitter and blur.

(The paper's centre crop is the preprocessing crop around the mask.)
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

__all__ = ["augment_images"]

_GRAY = (0.299, 0.587, 0.114)


def _uniform(n: int, lo: float, hi: float, generator: torch.Generator) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(n, generator=generator)


def _blur(x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """Separable Gaussian blur of ``(B, C, H, W)`` with a per-sample ``sigma (B,)`` (5-tap kernels)."""
    b, c, h, w = x.shape
    taps = torch.arange(-2, 3, dtype=x.dtype)
    k = torch.exp(-0.5 * (taps[None, :] / sigma[:, None]) ** 2)
    k = k / k.sum(dim=1, keepdim=True)                                   # (B, 5)
    k = k.repeat_interleave(c, dim=0)                                    # (B*C, 5)
    y = x.reshape(1, b * c, h, w)
    y = F.conv2d(F.pad(y, (2, 2, 0, 0), mode="replicate"), k[:, None, None, :], groups=b * c)
    y = F.conv2d(F.pad(y, (0, 0, 2, 2), mode="replicate"), k[:, None, :, None], groups=b * c)
    return y.reshape(b, c, h, w)


def augment_images(rgb: torch.Tensor, generator: torch.Generator, jitter: float = 0.3,
                   blur_prob: float = 0.3) -> torch.Tensor:
    """Colour jitter (brightness, contrast, saturation) and random Gaussian blur.

    Args:
        rgb: ``(B, S, S, 3)`` uint8 or float in [0, 1].
        generator: the source of every random draw.
    Returns:
        ``(B, S, S, 3)`` float in [0, 1].
    """
    x = rgb.float() / 255.0 if not rgb.is_floating_point() else rgb.float()
    x = x.permute(0, 3, 1, 2)
    b = x.shape[0]
    lo, hi = 1.0 - jitter, 1.0 + jitter
    x = x * _uniform(b, lo, hi, generator)[:, None, None, None]
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = (x - mean) * _uniform(b, lo, hi, generator)[:, None, None, None] + mean
    gray = (x * torch.tensor(_GRAY).view(1, 3, 1, 1)).sum(dim=1, keepdim=True)
    x = (x - gray) * _uniform(b, lo, hi, generator)[:, None, None, None] + gray
    x = x.clamp(0.0, 1.0)
    do_blur = torch.rand(b, generator=generator) < blur_prob
    sigma = _uniform(b, 0.3, 1.5, generator)
    if bool(do_blur.any()):
        x = torch.where(do_blur[:, None, None, None], _blur(x, sigma), x)
    return x.permute(0, 2, 3, 1).contiguous()
