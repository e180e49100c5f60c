"""Episode videos: RGB, depth, mask and the 12 tactile pads side by side."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["compose_panel", "write_video"]


def _colormap(x: np.ndarray) -> np.ndarray:
    """Map values in [0, 1] (H, W) to a blue-yellow uint8 image (H, W, 3)."""
    x = np.clip(x, 0.0, 1.0)
    r = np.clip(1.5 * x, 0, 1)
    g = np.clip(1.5 * x - 0.25, 0, 1)
    b = np.clip(0.6 - 0.8 * x, 0, 1) * (x > 0)
    return (np.stack([r, g, b], axis=-1) * 255).astype(np.uint8)


def _depth_image(depth: np.ndarray) -> np.ndarray:
    valid = depth > 0
    if not valid.any():
        return np.zeros(depth.shape + (3,), np.uint8)
    lo, hi = np.percentile(depth[valid], [2, 98])
    norm = np.where(valid, 1.0 - (depth - lo) / max(hi - lo, 1e-6), 0.0)
    return _colormap(norm)


def _pads_image(pressure: np.ndarray, height: int) -> np.ndarray:
    """12 pads (P, r, r) laid out as fingers (columns) x links (rows), scaled to ``height``."""
    p, r, _ = pressure.shape
    cols = 4
    rows = int(np.ceil(p / cols))
    cell = max(1, height // (rows * (r + 1)))
    tile = r * cell
    gap = max(1, cell)
    img = np.full((rows * (tile + gap), cols * (tile + gap), 3), 40, np.uint8)
    for i in range(p):
        f, link = divmod(i, rows)
        pad = np.kron(pressure[i], np.ones((cell, cell)))
        y0, x0 = link * (tile + gap), f * (tile + gap)
        img[y0:y0 + tile, x0:x0 + tile] = _colormap(pad)
    out = np.zeros((height, img.shape[1], 3), np.uint8)
    out[: min(height, img.shape[0])] = img[:height]
    return out


def compose_panel(obs: dict[str, np.ndarray]) -> np.ndarray:
    """One video frame (H, W_total, 3) uint8 from an observation with rgb/depth/mask/tactile keys."""
    parts = []
    h = None
    if "rgb" in obs:
        parts.append(obs["rgb"])
        h = obs["rgb"].shape[0]
    if "depth" in obs:
        parts.append(_depth_image(obs["depth"]))
        h = obs["depth"].shape[0]
    if "mask" in obs:
        parts.append(np.repeat(obs["mask"][..., None] * 255, 3, axis=-1).astype(np.uint8))
        h = obs["mask"].shape[0]
    if "tactile_pressure" in obs:
        parts.append(_pads_image(obs["tactile_pressure"], h or 128))
    if not parts:
        raise ValueError("observation has none of rgb, depth, mask, tactile_pressure to draw")
    sep = np.full((parts[0].shape[0], 2, 3), 255, np.uint8)
    out = []
    for i, p in enumerate(parts):
        if i:
            out.append(sep)
        out.append(p)
    return np.concatenate(out, axis=1)


def write_video(frames: list[np.ndarray], path: str | Path, fps: int = 10) -> Path:
    """Write frames as a GIF (or MP4 when the path ends in .mp4 and imageio-ffmpeg is installed)."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".mp4":
        imageio.mimwrite(path, frames, fps=fps)
    else:
        imageio.mimwrite(path, frames, duration=1000.0 / fps, loop=0)
    return path
