"""Compiled per-step helpers of :class:`vihope_env.env.InHandEnv` and :class:`vihope_env.sim.InHandSim`.

A physics + tactile step is about half MuJoCo and half the Python around it, where each small
numpy call costs a microsecond or more with the caches cold after ``mj_step``. These loops replace
the busiest of those calls (see :mod:`vihope_env.jit` for the fallback without numba):

- :func:`substep_wrist_poses`: the wrist targets of one control step's substeps. Bit for bit what
  the numpy expression it replaced computed on these machines, so rollouts are unchanged.
- :func:`pose_in_camera`: a world pose into the camera frame by one quaternion product (it was two
  matrix conversions); the result agrees with the matrix route to ~1e-16.
- :func:`object_dropped`: the drop test of every step in one pass (it was ten array calls), on
  :func:`object_offset_in_palm`, which also gives the held offset it is measured from.
"""

from __future__ import annotations

import math

import numpy as np

from vihope_env.jit import njit

__all__ = ["substep_wrist_poses", "pose_in_camera", "object_offset_in_palm", "object_dropped"]


@njit
def substep_wrist_poses(pos0, quat0, target, fractions):
    """Wrist poses ``(n, 7)`` of the substeps: position linear and quaternion nlerp from the current
    mocap pose ``pos0 (3,)``, ``quat0 (4,)`` toward ``target (7,)`` at ``fractions (n,)`` in (0, 1].

    The squared norm is summed as ``(w² + y²) + (x² + z²)``, the order of numpy's
    ``einsum("ij,ij->i")`` on four columns (two-lane SIMD) that the physics was recorded with.
    """
    n = fractions.shape[0]
    out = np.empty((n, 7))
    for i in range(n):
        u = fractions[i]
        for j in range(3):
            out[i, j] = pos0[j] + u * (target[j] - pos0[j])
        for j in range(4):
            out[i, 3 + j] = quat0[j] + u * (target[3 + j] - quat0[j])
        w, x, y, z = out[i, 3], out[i, 4], out[i, 5], out[i, 6]
        norm = math.sqrt((w * w + y * y) + (x * x + z * z))
        for j in range(3, 7):
            out[i, j] /= norm
    return out


@njit
def pose_in_camera(rot_cw, t_cw, q_cw, pos, quat):
    """Camera-frame pose ``(7,)`` (position m + unit wxyz quaternion, ``w >= 0``) of a world pose.

    Args:
        rot_cw, t_cw, q_cw: camera-from-world rotation ``(3, 3)``, translation ``(3,)`` (m) and the
            rotation as a unit quaternion ``(4,)``.
        pos, quat: the world position ``(3,)`` and wxyz quaternion ``(4,)`` (any non-zero norm).
    """
    out = np.empty(7)
    for i in range(3):
        out[i] = rot_cw[i, 0] * pos[0] + rot_cw[i, 1] * pos[1] + rot_cw[i, 2] * pos[2] + t_cw[i]
    aw, ax, ay, az = q_cw[0], q_cw[1], q_cw[2], q_cw[3]
    bw, bx, by, bz = quat[0], quat[1], quat[2], quat[3]
    w = aw * bw - ax * bx - ay * by - az * bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        norm = -norm
    out[3], out[4], out[5], out[6] = w / norm, x / norm, y / norm, z / norm
    return out


@njit
def object_offset_in_palm(obj_pos, palm_pos, palm_rot, center_in_palm):
    """``(3,)`` object centre ``obj_pos (3,)`` minus the palm's grasp centre ``center_in_palm (3,)``,
    in the palm frame (m); the palm's world position ``(3,)`` and row-major rotation ``(9,)``."""
    centre = np.empty(3)
    for i in range(3):
        centre[i] = palm_pos[i] + (palm_rot[3 * i] * center_in_palm[0] + palm_rot[3 * i + 1] * center_in_palm[1]
                                   + palm_rot[3 * i + 2] * center_in_palm[2])
    out = np.empty(3)
    for j in range(3):   # R^T (p - centre)
        off = 0.0
        for i in range(3):
            off += palm_rot[3 * i + j] * (obj_pos[i] - centre[i])
        out[j] = off
    return out


@njit
def object_dropped(obj_pos, palm_pos, palm_rot, center_in_palm, held_offset, drop_distance, geom_xpos, hand_geoms,
                   object_radius):
    """True when the object's centre ``obj_pos (3,)`` has moved more than ``drop_distance`` (m) from
    where the palm held it (``held_offset (3,)``, :func:`object_offset_in_palm` at the grasp), or
    lies more than ``object_radius`` below every hand geom.

    Args:
        palm_pos, palm_rot, center_in_palm: as :func:`object_offset_in_palm`.
        geom_xpos, hand_geoms: MuJoCo's ``data.geom_xpos (G, 3)`` and the hand's geom ids ``(H,)``.
    """
    offset = object_offset_in_palm(obj_pos, palm_pos, palm_rot, center_in_palm)
    moved2 = 0.0
    for j in range(3):
        moved2 += (offset[j] - held_offset[j]) ** 2
    if math.sqrt(moved2) > drop_distance:
        return True
    lowest = math.inf
    for g in hand_geoms:
        lowest = min(lowest, geom_xpos[g, 2])
    return obj_pos[2] < lowest - object_radius
