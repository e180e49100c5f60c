"""Per-step geometry helpers for single poses, bit-identical to their ``vihope.geometry`` counterparts.

``vihope.geometry`` works on batches (validation, ``moveaxis``, ``stack``), which costs tens of
microseconds per call; the env calls these on one pose several times per step. Each function here
does the same floating-point operations in the same order on Python floats (IEEE double, as NumPy),
so results match bit for bit (tested in ``tests/test_fastgeom.py``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["canonical_quat", "pose_matrix"]


def _unit(q: np.ndarray, what: str) -> tuple[float, float, float, float]:
    w, x, y, z = np.asarray(q, dtype=np.float64).tolist()
    norm = math.sqrt(w * w + x * x + y * y + z * z)   # sequential sum, as numpy's add.reduce of 4
    if not norm >= 1e-12 or not math.isfinite(norm):
        raise ValueError(f"{what} has zero or non-finite norm; expected a unit (w, x, y, z) quaternion")
    return w / norm, x / norm, y / norm, z / norm


def canonical_quat(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) with ``w >= 0`` of a wxyz quaternion (4,) (= ``vihope.geometry.quat_canonical``)."""
    w, x, y, z = _unit(q, "quaternion")
    if w < 0.0:
        return np.array([-w, -x, -y, -z])
    return np.array([w, x, y, z])


def pose_matrix(pose: np.ndarray) -> np.ndarray:
    """4x4 matrix of a (7,) pose, position (m) + wxyz quaternion (= ``vihope.geometry.pose_to_matrix``)."""
    w, x, y, z = _unit(pose[3:], "pose quaternion")
    px, py, pz = np.asarray(pose[:3], dtype=np.float64).tolist()
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y), px],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x), py],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y), pz],
                     [0.0, 0.0, 0.0, 1.0]])
