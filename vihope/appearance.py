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

import math
from typing import Mapping

import numpy as np
from scipy.spatial import cKDTree

from vihope.frame import VisuoTactileFrame
from vihope.geometry import camera_facing_pixels, quat_multiply
from vihope.registration import ICPResult, icp_point_to_plane, subsample_cloud
from vihope.symmetry import Symmetry

__all__ = ["AppearanceCheck", "appearance_cost", "unit_colors"]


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


class AppearanceCheck:
    """Chooses, among the flips of a fitted pose that the geometry cannot tell apart, the one whose
    colours agree best with the image (used by the ICP refiner and the ICP tracker).

    Only objects whose symmetry is ``near_symmetric`` (geometrically symmetric, told apart by their
    appearance) and whose model has colours are checked. Each geometrically equivalent flip of the
    fit is refitted by a short ICP, and it replaces the fit when its colour cost is lower by more
    than ``margin``.

    Args:
        colored: object name -> ``(points (M, 3), normals (M, 3), colours (M, 3) RGB in [0, 1])``
            object-frame surface samples (subsampled evenly to ``points`` of them here).
        symmetries: object name -> :class:`Symmetry`.
        iterations, distance, max_rms: ICP iterations, correspondence distance (m) and the largest
            trimmed RMS (m) of a refitted flip.
        margin: cost margin (cost in [0, 2], :func:`appearance_cost`).
        points: model points the colour cost is measured on.
    """

    def __init__(self, colored: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
                 symmetries: Mapping[str, Symmetry | None], iterations: int = 5, distance: float = 0.01,
                 max_rms: float = 0.005, margin: float = 0.02, points: int = 3000) -> None:
        self.iterations, self.distance, self.max_rms, self.margin = iterations, distance, max_rms, margin
        self._colored = {name: tuple(subsample_cloud(np.asarray(a, np.float64), points) for a in model)
                         for name, model in colored.items()}
        self._symmetries = dict(symmetries)

    def applies_to(self, name: str) -> bool:
        """Whether ``name`` is checked (near-symmetric with a coloured model)."""
        sym = self._symmetries.get(name)
        return name in self._colored and sym is not None and sym.near_symmetric

    def choose(self, name: str, frame: VisuoTactileFrame, cloud: np.ndarray, fit: ICPResult,
               model: tuple[np.ndarray, np.ndarray, cKDTree]) -> tuple[ICPResult, str]:
        """``fit`` or the refit of an equivalent flip whose colours agree better, with a note.

        Args:
            cloud: ``(N, 3)`` camera-frame visuotactile cloud the fit was made on.
            model: the object's ``(points, normals, k-d tree)`` used for the refits.
        """
        if not self.applies_to(name):
            return fit, ""
        from vihope.refine import flip_classes   # refine imports this module

        equivalent = flip_classes(self._symmetries[name])[0][1:]   # flips the geometry cannot tell apart
        cp, cn, cc = self._colored[name]
        best_cost, _ = appearance_cost(fit.pose, cp, cn, cc, frame)
        if not equivalent.size or not math.isfinite(best_cost):
            return fit, ""
        pts, nrm, tree = model
        best, note = fit, "; appearance kept the estimator's flip"
        for f in equivalent:
            init = np.concatenate([fit.pose[:3], quat_multiply(fit.pose[3:], f)])
            alt = icp_point_to_plane(cloud, tree, pts, nrm, init, self.iterations, self.distance)
            if not (alt.rms <= self.max_rms and np.all(np.isfinite(alt.pose))):
                continue
            cost, _ = appearance_cost(alt.pose, cp, cn, cc, frame)
            if math.isfinite(cost) and cost < best_cost - self.margin:
                best, best_cost, note = alt, cost, "; appearance chose another flip"
        return best, note
