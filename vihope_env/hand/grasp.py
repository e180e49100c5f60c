"""The scripted grasp: where the object sits in the palm, and the finger targets that close on it.

The object is pinched between the fingers (closing from the palm's +z side, over the top) and the
opposed thumb (from below), backed by the palm: its longest extent lies across the fingers (palm
y), its shortest along the fingers (palm z), the middle one along the palm normal (palm x).
A random flip (4 choices), a small tilt, a spin about a continuous symmetry axis and a small offset
vary the in-hand pose. All poses are in the palm frame (see ``constants``).
"""

from __future__ import annotations

import math

import numpy as np

from vihope.geometry import quat_from_rotvec, quat_to_matrix
from vihope_env.hand import constants as C

__all__ = ["GraspPlanner", "FLEXION_MASK"]

# Joints that close a finger onto the object (flexion; thumb opposition is held, not squeezed).
FLEXION_MASK = np.array([k != 0 for _ in range(4) for k in range(4)])
FLEXION_MASK[13] = False  # thumb j1 rotates the thumb about its own axis
_THUMB_TWIST = 0.4  # thumb j1: its flexion curls toward the middle of the fingers
_THUMB_OPEN_FLEX = -0.15  # thumb j2, j3 at pre-grasp: bent slightly away from the object
_THUMB_CLEARANCE_Z = -0.056  # lowest palm z an object may reach above the opposed open thumb
_GAP_TOP_Z = 0.015  # an object whose top is higher does not fit between thumb and finger bases
_PRECLOSE_OUTER = 0.3  # rad, medial/distal targets while the proximal links fold
_PALM_GAP = 0.002  # m between the palm face and the object at placement
_FLIPS = (np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]))


class GraspPlanner:
    """Object placement in the palm and the grasp's finger targets (16, ``JOINT_NAMES`` order).

    Args:
        vertices: (N, 3) object-frame points of the collision geometry (m).
        symmetry_axis: (3,) continuous symmetry axis of the object (object frame) or None.
        ctrl_range: (16, 2) finger target limits (rad).
        squeeze: rad past the contact configuration for the flexion targets.
        position_noise: m, uniform offset along palm y and of the top face along palm z.
        rotation_noise_deg: deg, uniform tilt about each palm axis.
    """

    def __init__(self, vertices: np.ndarray, symmetry_axis: np.ndarray | None, ctrl_range: np.ndarray,
                 squeeze: float, position_noise: float, rotation_noise_deg: float) -> None:
        v = np.asarray(vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
            raise ValueError(f"vertices must be (N >= 4, 3) object-frame points, got shape {v.shape}")
        self.vertices = v
        self.symmetry_axis = None if symmetry_axis is None else np.asarray(symmetry_axis, float)
        self.ctrl_range = np.asarray(ctrl_range, dtype=np.float64)
        self.squeeze = float(squeeze)
        self.position_noise = float(position_noise)
        self.rotation_noise = math.radians(rotation_noise_deg)
        self.base_rotation = self._base_rotation(v)
        lo, hi = self.ctrl_range[:, 0], self.ctrl_range[:, 1]
        open_q = np.zeros(16)
        open_q[12], open_q[13] = hi[12], _THUMB_TWIST  # thumb opposed, below the object
        open_q[14:16] = _THUMB_OPEN_FLEX
        self.open_targets = np.clip(open_q, lo, hi)
        close = self.open_targets.copy()
        close[FLEXION_MASK] = hi[FLEXION_MASK] - 0.05
        self.close_targets = close
        # First the fingers' proximal links fold onto the object, the outer links only slightly
        # curved (flat pad contacts instead of a fingertip claw); the thumb waits below, so it does
        # not push the object up into half-closed fingers.
        pre = close.copy()
        for f in range(3):
            pre[4 * f + 2:4 * f + 4] = _PRECLOSE_OUTER
        self.preclose_together_targets = np.clip(pre, lo, hi)  # for objects taller than the gap
        pre[14:16] = self.open_targets[14:16]
        self.preclose_targets = np.clip(pre, lo, hi)

    @staticmethod
    def _base_rotation(v: np.ndarray) -> np.ndarray:
        """R (3, 3), palm <- object: longest object axis -> palm y, shortest -> z, middle -> x."""
        extents = v.max(axis=0) - v.min(axis=0)
        short, mid, long_ = np.argsort(extents, kind="stable")
        r = np.zeros((3, 3))
        r[0, mid], r[1, long_], r[2, short] = 1.0, 1.0, 1.0
        if np.linalg.det(r) < 0:
            r[0, mid] = -1.0
        return r

    def sample_grasp(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A random graspable pose of the object in the palm, and the pre-grasp finger targets.

        The object's top sits just under the finger bases, its bottom above the opposed thumb
        (objects taller than that gap, ~6 cm, are raised: the fingers then close on their top edge).
        Always draws the same number of variates from ``rng``.

        Returns:
            T_palm_obj (4, 4), pre-grasp targets (16,) rad, pre-close targets (16,) rad (the first
            half of the close: the proximal links fold; the thumb waits, except for an object taller
            than the thumb-finger gap, which it lifts into the fingers).
        """
        flip = _FLIPS[int(rng.integers(len(_FLIPS)))]
        tilt = quat_to_matrix(quat_from_rotvec(rng.uniform(-1.0, 1.0, 3) * self.rotation_noise))
        spin_angle = rng.uniform(0.0, 2.0 * math.pi)
        y_offset, z_top = rng.uniform(-1.0, 1.0, 2) * self.position_noise
        r = tilt @ flip @ self.base_rotation
        if self.symmetry_axis is not None:
            r = r @ quat_to_matrix(quat_from_rotvec(self.symmetry_axis / np.linalg.norm(self.symmetry_axis)
                                                    * spin_angle))
        pts = self.vertices @ r.T
        t = np.eye(4)
        t[:3, :3] = r
        t[0, 3] = C.PALM_FACE_X + _PALM_GAP - pts[:, 0].min()
        t[1, 3] = y_offset - 0.5 * (pts[:, 1].max() + pts[:, 1].min())
        height = pts[:, 2].max() - pts[:, 2].min()
        top = max(z_top, _THUMB_CLEARANCE_Z + height)
        t[2, 3] = top - pts[:, 2].max()
        tall = top > _GAP_TOP_Z
        return t, self.open_targets.copy(), (self.preclose_together_targets if tall else self.preclose_targets).copy()

    def squeeze_targets(self, contact_q: np.ndarray) -> np.ndarray:
        """Grasp targets (16,): the contact configuration with the flexion joints ``squeeze`` further."""
        q = self.close_targets.copy()
        q[FLEXION_MASK] = np.asarray(contact_q, dtype=np.float64)[FLEXION_MASK] + self.squeeze
        return np.clip(q, self.ctrl_range[:, 0], self.ctrl_range[:, 1])
