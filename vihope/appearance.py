"""Appearance check between poses the geometry cannot tell apart (not in the paper).

A near-symmetric object (a mustard bottle's front and back, scissors turned over) fits the
visuotactile cloud equally well in two poses; only its appearance differs. When the object's
surface colours are known (the default objects are painted in a label colour, a stripe and a back
colour), :func:`appearance_cost` scores a pose by how well the colours its visible surface should
show agree with the image: each model point that faces the camera, projects onto the object mask and
lies on the observed depth surface (so it is not hidden by a finger) is compared with its pixel.

Colours are compared as unit RGB vectors (chromaticity), so a brighter or dimmer light does not
change the score. The cost is the mean Euclidean distance between the unit vectors, in ``[0, 2]``.
"""

from __future__ import annotations

import numpy as np

from vihope.frame import VisuoTactileFrame
from vihope.geometry import camera_facing_pixels

__all__ = ["appearance_cost", "unit_colors"]


def unit_colors(rgb: np.ndarray) -> np.ndarray:
    """``(N, 3)`` colours (any positive scale) as unit vectors; black stays (0, 0, 0)."""
    rgb = np.asarray(rgb, np.float64)
    norm = np.linalg.norm(rgb, axis=-1, keepdims=True)
    return np.divide(rgb, norm, out=np.zeros_like(rgb), where=norm > 1e-9)


def appearance_cost(pose: np.ndarray, points: np.ndarray, normals: np.ndarray, colors: np.ndarray,
                    frame: VisuoTactileFrame, depth_tolerance: float = 0.005,
                    min_points: int = 20) -> tuple[float, int]:
    """Colour disagreement of ``pose`` with ``frame``'s image.

    Args:
        pose: ``(7,)`` ``T_cam_obj`` (position m + wxyz).
        points, normals: ``(M, 3)`` object-frame surface samples (m) and unit outward normals.
        colors: ``(M, 3)`` their surface colours (RGB in [0, 1]).
        frame: the frame (its ``rgb``, ``depth``, ``mask``, ``K``).
        depth_tolerance: a point counts as seen when the observed depth at its pixel is within this
            many metres of its own depth.
        min_points: fewer seen points give ``nan`` (no evidence).
    Returns:
        ``(cost in [0, 2] or nan, number of seen points)``.
    """
    index, u, v, z = camera_facing_pixels(pose, points, normals, frame.K, frame.depth.shape)
    d = frame.depth[v, u]
    seen = (frame.mask[v, u] > 0) & (np.abs(d - z) <= depth_tolerance)
    n = int(np.count_nonzero(seen))
    if n < min_points:
        return float("nan"), n
    observed = unit_colors(frame.rgb[v[seen], u[seen]].astype(np.float64))
    expected = unit_colors(colors[index[seen]])
    return float(np.linalg.norm(observed - expected, axis=1).mean()), n
