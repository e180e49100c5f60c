"""Frame preprocessing shared by data generation and inference (train and test see the same thing).

``preprocess_frame`` turns a :class:`~vihope.frame.VisuoTactileFrame` into fixed-size arrays:

- ``rgb_crop (S, S, 3) uint8``: a square crop around the mask's bounding box, enlarged by
  ``crop_margin`` of the box side on every side, resized bilinearly to ``crop_size``; pixels of the
  crop outside the image are black. An empty mask gives the largest centred square of the image.
- ``crop_box (4,) int32``: ``(u0, v0, u1, v1)`` pixel bounds of that square in the input image
  (``u1``/``v1`` exclusive; may lie outside the image).
- ``depth_points (Pd, 3) float32`` and ``depth_count int32``: the masked depth back-projected to the
  camera frame (m), subsampled to at most ``max_depth_points`` and zero padded.
- ``tactile_points (Pt, 3) float32`` and ``tactile_count int32``: the same for the tactile points.

Subsampling is random without replacement when an ``rng`` is given, else deterministic and evenly
spaced (the order of the kept points follows the input order in both cases). Stacking the dicts of
many frames along a new axis 0 gives a batch.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from vihope.frame import VisuoTactileFrame
from vihope.geometry import backproject_depth
from vihope.jit import njit

__all__ = ["PreprocessConfig", "preprocess_frame", "crop_box_from_mask", "crop_and_resize",
           "subsample_points", "PREPROCESS_KEYS"]

#: Keys of the dict returned by :func:`preprocess_frame`.
PREPROCESS_KEYS = ("rgb_crop", "depth_points", "depth_count", "tactile_points", "tactile_count", "crop_box")

_MIN_CROP_SIDE = 8


@dataclass(frozen=True)
class PreprocessConfig:
    """How a frame becomes network input.

    Attributes:
        crop_size: side ``S`` (pixels) of the square RGB crop, in [16, 512].
        crop_margin: margin added on every side of the mask's bounding box, as a fraction of the
            box's longer side, in [0, 2].
        max_depth_points: ``Pd``, depth points kept, in [1, 65536].
        max_tactile_points: ``Pt``, tactile points kept, in [1, 65536].
    """

    crop_size: int = 64
    crop_margin: float = 0.15
    max_depth_points: int = 1024
    max_tactile_points: int = 256

    def __post_init__(self) -> None:
        _check_int("crop_size", self.crop_size, 16, 512)
        if not (isinstance(self.crop_margin, (int, float)) and 0.0 <= float(self.crop_margin) <= 2.0):
            raise ValueError(f"PreprocessConfig.crop_margin must be a number in [0, 2], got {self.crop_margin!r}")
        _check_int("max_depth_points", self.max_depth_points, 1, 65536)
        _check_int("max_tactile_points", self.max_tactile_points, 1, 65536)

    def to_dict(self) -> dict:
        """JSON-friendly form."""
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "PreprocessConfig":
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        return _from_dict(PreprocessConfig, d)


def _check_int(name: str, value: object, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= int(value) <= hi:
        raise ValueError(f"PreprocessConfig.{name} must be an integer in [{lo}, {hi}], got {value!r}")


def _from_dict(cls: type, d: dict):
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(d) - names
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown keys {sorted(unknown)}; expected a subset of {sorted(names)}")
    return cls(**d)


def crop_box_from_mask(mask: np.ndarray, margin: float) -> np.ndarray:
    """Square crop box ``(u0, v0, u1, v1)`` int32 around the non-zero pixels of ``mask (H, W)``.

    The side is the bounding box's longer side times ``1 + 2 * margin`` (at least 8 px); an empty
    mask gives the largest square centred in the image.
    """
    mask = np.asarray(mask)
    h, w = mask.shape
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        side = float(min(h, w))
        cu, cv = w / 2.0, h / 2.0
    else:
        cols = np.flatnonzero(mask.any(axis=0))
        v0, v1 = rows[0], rows[-1] + 1
        u0, u1 = cols[0], cols[-1] + 1
        side = max(float(max(u1 - u0, v1 - v0)) * (1.0 + 2.0 * margin), _MIN_CROP_SIDE)
        cu, cv = (u0 + u1) / 2.0, (v0 + v1) / 2.0
    s = int(round(side))
    u0 = int(np.floor(cu - s / 2.0 + 0.5))
    v0 = int(np.floor(cv - s / 2.0 + 0.5))
    return np.array([u0, v0, u0 + s, v0 + s], dtype=np.int32)


def crop_and_resize(image: np.ndarray, box: np.ndarray, size: int) -> np.ndarray:
    """Bilinear resample of the square ``box`` of ``image (H, W, C) uint8`` to ``(size, size, C) uint8``.

    Pixels of the box outside the image read as 0. Output pixel ``(r, c)`` samples the image at
    ``(u0 + (c + 0.5) (u1 - u0) / size - 0.5, v0 + (r + 0.5) (v1 - v0) / size - 0.5)`` (pixel
    centres); the interpolation runs in float32 and rounds to the nearest integer
    (:func:`_crop_kernel`, compiled).
    """
    img = np.asarray(image)
    if img.ndim != 3:
        raise ValueError(f"crop_and_resize expects an (H, W, C) image, got shape {img.shape}")
    u0, v0, u1, v1 = (int(x) for x in box)
    return _crop_kernel(np.ascontiguousarray(img), u0, v0, u1, v1, int(size))


@njit
def _crop_kernel(img: np.ndarray, u0: int, v0: int, u1: int, v1: int, size: int) -> np.ndarray:
    """:func:`crop_and_resize`'s loops: sample coordinates in float64, clipped to a one-pixel black
    border around the image; the 2 x 2 interpolation in float32 (rows, then between them)."""
    h, w, channels = img.shape
    out = np.empty((size, size, channels), np.uint8)
    ui, vi = np.empty(size, np.int64), np.empty(size, np.int64)
    fu, fv = np.empty(size, np.float32), np.empty(size, np.float32)
    step_u, step_v = (u1 - u0) / size, (v1 - v0) / size
    for k in range(size):   # coordinates in the image padded by the border, as indices + fractions
        uc = min(max(u0 + (k + 0.5) * step_u - 0.5 + 1.0, 0.0), w + 1.0)
        vc = min(max(v0 + (k + 0.5) * step_v - 0.5 + 1.0, 0.0), h + 1.0)
        ui[k], vi[k] = min(np.int64(np.floor(uc)), w), min(np.int64(np.floor(vc)), h)
        fu[k], fv[k] = np.float32(uc - ui[k]), np.float32(vc - vi[k])
    one, zero, top_value = np.float32(1.0), np.float32(0.0), np.float32(255.0)
    for r in range(size):
        y0 = vi[r] - 1                      # image rows of the padded rows vi, vi + 1
        in0, in1 = 0 <= y0 < h, 0 <= y0 + 1 < h
        for c in range(size):
            x0 = ui[c] - 1
            left, right = 0 <= x0 < w, 0 <= x0 + 1 < w
            for k in range(channels):
                a = np.float32(img[y0, x0, k]) if in0 and left else zero
                b = np.float32(img[y0, x0 + 1, k]) if in0 and right else zero
                cc = np.float32(img[y0 + 1, x0, k]) if in1 and left else zero
                d = np.float32(img[y0 + 1, x0 + 1, k]) if in1 and right else zero
                top = a * (one - fu[c]) + b * fu[c]
                bottom = cc * (one - fu[c]) + d * fu[c]
                value = np.rint(top * (one - fv[r]) + bottom * fv[r])
                out[r, c, k] = np.uint8(min(max(value, zero), top_value))
    return out


def subsample_points(points: np.ndarray, max_points: int,
                     rng: np.random.Generator | None = None) -> tuple[np.ndarray, int]:
    """Keep at most ``max_points`` of ``points (N, 3)``; returns ``(padded (max_points, 3) float32, count)``.

    Random without replacement when ``rng`` is given, else evenly spaced indices; kept points keep
    their input order; rows past ``count`` are zero.
    """
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    n = pts.shape[0]
    out = np.zeros((max_points, 3), dtype=np.float32)
    if n > max_points:
        if rng is not None:
            idx = np.sort(rng.choice(n, size=max_points, replace=False))
        else:
            idx = np.floor(np.arange(max_points) * (n / max_points)).astype(np.int64)
        pts = pts[idx]
    count = min(n, max_points)
    out[:count] = pts[:count]
    return out, count


def preprocess_frame(frame: VisuoTactileFrame, config: PreprocessConfig = PreprocessConfig(),
                     rng: np.random.Generator | None = None) -> dict[str, np.ndarray]:
    """Fixed-size network input arrays of one frame (see the module docstring for the keys).

    Args:
        frame: the observation (camera frame, metres).
        config: crop size/margin and point budgets.
        rng: when given, points are subsampled at random (training data); else deterministically.
    Returns:
        dict with ``rgb_crop (S,S,3) uint8``, ``depth_points (Pd,3) float32``, ``depth_count int32``,
        ``tactile_points (Pt,3) float32``, ``tactile_count int32``, ``crop_box (4,) int32``.
    """
    if not isinstance(frame, VisuoTactileFrame):
        raise ValueError(f"preprocess_frame expects a VisuoTactileFrame, got {type(frame).__name__}; "
                         "build one with VisuoTactileFrame(rgb, depth, mask, K, tactile_points)")
    if not isinstance(config, PreprocessConfig):
        raise ValueError(f"config must be a PreprocessConfig, got {type(config).__name__}")
    mask = frame.mask != 0
    box = crop_box_from_mask(mask, float(config.crop_margin))
    rgb_crop = crop_and_resize(frame.rgb, box, config.crop_size)
    depth_pts = backproject_depth(frame.depth, frame.K, mask)
    depth_points, depth_count = subsample_points(depth_pts, config.max_depth_points, rng)
    tactile_points, tactile_count = subsample_points(frame.tactile_points, config.max_tactile_points, rng)
    return {
        "rgb_crop": rgb_crop,
        "depth_points": depth_points,
        "depth_count": np.int32(depth_count),
        "tactile_points": tactile_points,
        "tactile_count": np.int32(tactile_count),
        "crop_box": box,
    }
