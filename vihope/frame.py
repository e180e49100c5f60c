"""The estimator's input and output types: a visuotactile frame and a pose estimate.

These types know nothing of the simulator: a frame can come from ``vihope_env``, a dataset or a
real robot, as long as it follows the conventions of DESIGN.md (OpenCV camera frame, metres,
scalar-first quaternions).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["VisuoTactileFrame", "PoseEstimate"]


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


@dataclass(frozen=True, eq=False)
class VisuoTactileFrame:
    """One visuotactile observation in the camera frame.

    Attributes:
        rgb: ``(H, W, 3)`` uint8 image.
        depth: ``(H, W)`` float32 depth in metres, 0 where there is no return.
        mask: ``(H, W)`` object segmentation, non-zero on the object.
        K: ``(3, 3)`` pinhole intrinsics of the image (OpenCV convention).
        tactile_points: ``(M, 3)`` float32 camera-frame positions (m) of the taxels in contact
            (the paper's ``P^T``); ``M`` may be 0.
        object_name: optional name of the held object (instance-level estimators may use it).
    """

    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    K: np.ndarray
    tactile_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    object_name: str | None = None

    def __post_init__(self) -> None:
        rgb, depth, mask = np.asarray(self.rgb), np.asarray(self.depth), np.asarray(self.mask)
        _check(rgb.ndim == 3 and rgb.shape[2] == 3,
               f"rgb must have shape (H, W, 3), got {rgb.shape}")
        _check(rgb.dtype == np.uint8, f"rgb must be uint8, got {rgb.dtype}")
        h, w = rgb.shape[:2]
        _check(depth.shape == (h, w),
               f"depth must have the image shape {(h, w)}, got {depth.shape}")
        _check(mask.shape == (h, w), f"mask must have the image shape {(h, w)}, got {mask.shape}")
        _check(bool(np.all(np.isfinite(depth))), "depth contains NaN or inf; use 0 for 'no return'")
        _check(bool(np.all(depth >= 0)), "depth must be >= 0 metres (0 = no return)")
        K = np.asarray(self.K, dtype=np.float64)
        _check(K.shape == (3, 3), f"intrinsics K must have shape (3, 3), got {K.shape}")
        _check(bool(np.all(np.isfinite(K))), "intrinsics K contain NaN or inf")
        _check(K[0, 0] > 0 and K[1, 1] > 0,
               f"intrinsics K must have positive focal lengths, got fx={K[0, 0]}, fy={K[1, 1]}")
        tp = np.asarray(self.tactile_points, dtype=np.float32).reshape(-1, 3) \
            if np.asarray(self.tactile_points).size else np.zeros((0, 3), np.float32)
        _check(bool(np.all(np.isfinite(tp))), "tactile_points contain NaN or inf")
        object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "depth", depth.astype(np.float32, copy=False))
        object.__setattr__(self, "mask", mask)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "tactile_points", tp)

    @property
    def image_size(self) -> tuple[int, int]:
        """``(H, W)`` of the image."""
        return self.rgb.shape[0], self.rgb.shape[1]


@dataclass(frozen=True, eq=False)
class PoseEstimate:
    """An estimator's answer for one frame.

    Attributes:
        position: ``(3,)`` object position in the camera frame (m).
        quaternion: ``(4,)`` unit wxyz rotation of ``T_cam_obj``, canonical ``w >= 0``.
        valid: False when the frame held no usable evidence (then the pose is a placeholder).
        reason: why the estimate is invalid ('' when valid).
        latency_ms: wall time spent on this frame.
        voxels: ``(R, R, R)`` bool completed shape in the normalised frame, or None.
        latent: ``(L,)`` completed shape latent, or None.
        centroid: ``(3,)`` normalisation centroid mu^p (m), or None.
        scale: normalisation scale sigma^p (m), or None.
    """

    position: np.ndarray
    quaternion: np.ndarray
    valid: bool = True
    reason: str = ""
    latency_ms: float = 0.0
    voxels: np.ndarray | None = None
    latent: np.ndarray | None = None
    centroid: np.ndarray | None = None
    scale: float | None = None

    @property
    def pose(self) -> np.ndarray:
        """``(7,)`` position + wxyz quaternion."""
        return np.concatenate([np.asarray(self.position, np.float64), np.asarray(self.quaternion, np.float64)])

    @staticmethod
    def invalid(reason: str, latency_ms: float = 0.0) -> "PoseEstimate":
        """A placeholder estimate for a frame without usable evidence."""
        return PoseEstimate(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), valid=False,
                            reason=reason, latency_ms=latency_ms)
