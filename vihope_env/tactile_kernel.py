"""Compiled inner loops of the tactile pads (numba), used by :class:`vihope_env.tactile.TactileSensor`.

The numpy implementation in :mod:`vihope_env.tactile` makes some sixty small array calls per
control step; between MuJoCo steps, with cold caches, that cost about 0.7 ms for 12 pads of 8 x 8
taxels, as much as the physics. These two loops do the same arithmetic per taxel in one pass each:

1. :func:`taxel_cells`: input checks, the object pose's matrix, which pads can reach the object,
   taxel centres into the object frame and their lookup-grid cell values; it reads the pad poses
   straight from MuJoCo's ``site_xpos`` / ``site_xmat`` arrays;
2. :func:`taxel_readings`: pressure, contact test and contact point of every taxel whose cell holds
   a sample, written straight into the reading's arrays (world frame, and a camera frame when asked).

Between them the sensor fills grid cells not yet filled (k-d tree queries, in Python), only when
the first loop reports that it read one. Results equal
the numpy path's up to floating-point summation order (differences of order 1e-16 m), which can
flip a taxel lying exactly on a threshold; each path on its own is deterministic.

numba is a dependency of the package; where it cannot be imported (:data:`AVAILABLE` False) the
sensor uses the numpy path. ``VIHOPE_ENV_NUMBA=0`` in the environment also selects it.
"""

from __future__ import annotations

import math
import os

import numpy as np

from vihope_env.jit import AVAILABLE
from vihope_env.jit import njit as _jit
from vihope_env.tactile_field import UNFILLED

__all__ = ["AVAILABLE", "enabled_by_default", "taxel_cells", "taxel_readings", "NONFINITE_PADS", "NONFINITE_POSE",
           "ZERO_QUATERNION"]


def enabled_by_default() -> bool:
    """True when numba imports and ``VIHOPE_ENV_NUMBA`` is not ``0``."""
    return AVAILABLE and os.environ.get("VIHOPE_ENV_NUMBA", "1") != "0"


# Status codes of :func:`taxel_cells` below 0 (>= 0: the number of unfilled cells read).
NONFINITE_PADS = -1
NONFINITE_POSE = -2
ZERO_QUATERNION = -3


@_jit
def taxel_cells(taxels_local, pad_pos, pad_rot, pad_rows, pad_radius, obj_pose, obj_radius, sensing, lo, inv_cell,
                hi_index, strides, index):
    """Object-frame taxel centres of the pads that can reach the object, and their grid cells.

    Args:
        taxels_local: ``(P, n, 3)`` taxel centres in the pad frames (m).
        pad_pos, pad_rot: ``(S, 3)`` positions and ``(S, 9)`` row-major rotations (pad-to-world),
            e.g. MuJoCo's ``data.site_xpos`` / ``data.site_xmat``; pad_rows: ``(P,)`` int64, the row
            of each pad in them.
        pad_radius: ``(P,)`` bounding radius of each pad (m); obj_pose: ``(7,)`` object pose in the
            world (position m + wxyz quaternion); obj_radius, sensing: m. Pad ``p`` is read when its
            centre is within ``obj_radius + pad_radius[p] + sensing`` of the object's origin.
        lo, inv_cell, hi_index, strides, index: the lookup grid (``NearestSampleField``).
    Returns:
        ``(status, q (A*n, 3), flat (A*n,) int64, vals (A*n,) int32, active (A,) int64, rot (3, 3),
        pos (3,))``: object-frame points, their cells and cell values, the pads read, and the
        object-to-world rotation and position (``fastgeom.pose_matrix``'s arithmetic). ``status``
        is the number of unfilled cells read (>= 0), or ``NONFINITE_PADS``, ``NONFINITE_POSE`` or
        ``ZERO_QUATERNION`` (then nothing else is computed).
    """
    n_pads, n = taxels_local.shape[0], taxels_local.shape[1]
    rot_wo = np.empty((3, 3))
    pos_wo = np.empty(3)
    empty_q, empty_i, empty_v = np.empty((0, 3)), np.empty(0, np.int64), np.empty(0, np.int32)
    for p in range(n_pads):
        r = pad_rows[p]
        for i in range(3):
            if not math.isfinite(pad_pos[r, i]):
                return NONFINITE_PADS, empty_q, empty_i, empty_v, empty_i, rot_wo, pos_wo
        for i in range(9):
            if not math.isfinite(pad_rot[r, i]):
                return NONFINITE_PADS, empty_q, empty_i, empty_v, empty_i, rot_wo, pos_wo
    for i in range(7):
        if not math.isfinite(obj_pose[i]):
            return NONFINITE_POSE, empty_q, empty_i, empty_v, empty_i, rot_wo, pos_wo
    w, x, y, z = obj_pose[3], obj_pose[4], obj_pose[5], obj_pose[6]
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if not norm >= 1e-12:
        return ZERO_QUATERNION, empty_q, empty_i, empty_v, empty_i, rot_wo, pos_wo
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    rot_wo[0, 0], rot_wo[0, 1], rot_wo[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    rot_wo[1, 0], rot_wo[1, 1], rot_wo[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    rot_wo[2, 0], rot_wo[2, 1], rot_wo[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    pos_wo[0], pos_wo[1], pos_wo[2] = obj_pose[0], obj_pose[1], obj_pose[2]
    keep = np.empty(n_pads, np.int64)
    n_active = 0
    for p in range(n_pads):
        r = pad_rows[p]
        gx, gy, gz = pad_pos[r, 0] - pos_wo[0], pad_pos[r, 1] - pos_wo[1], pad_pos[r, 2] - pos_wo[2]
        if math.sqrt(gx * gx + gy * gy + gz * gz) <= obj_radius + pad_radius[p] + sensing:
            keep[n_active] = p
            n_active += 1
    active = keep[:n_active].copy()
    m = n_active * n
    q = np.empty((m, 3))
    flat = np.empty(m, np.int64)
    vals = np.empty(m, np.int32)
    rot = np.empty((3, 3))
    off = np.empty(3)
    unfilled = 0
    for a in range(n_active):
        p = active[a]
        r = pad_rows[p]
        for i in range(3):               # rot = R_wo^T R_pad, off = R_wo^T (t_pad - t_wo)
            off[i] = 0.0
            for k in range(3):
                off[i] += rot_wo[k, i] * (pad_pos[r, k] - pos_wo[k])
            for j in range(3):
                acc = 0.0
                for k in range(3):
                    acc += rot_wo[k, i] * pad_rot[r, 3 * k + j]
                rot[i, j] = acc
        for t in range(n):
            row = a * n + t
            cell = 0
            for i in range(3):
                v = off[i] + rot[i, 0] * taxels_local[p, t, 0] + rot[i, 1] * taxels_local[p, t, 1] \
                    + rot[i, 2] * taxels_local[p, t, 2]
                q[row, i] = v
                c = int((v - lo[i]) * inv_cell)
                c = min(max(c, 0), hi_index[i])
                cell += c * strides[i]
            flat[row] = cell
            vals[row] = index[cell]
            if vals[row] == UNFILLED:
                unfilled += 1
    return unfilled, q, flat, vals, active, rot_wo, pos_wo


@_jit
def taxel_readings(q, vals, active, n, planes, tolerance, spacing, sensing, threshold, obj_rot, obj_pos,
                   pressure, points, contact, cam, points_cam):
    """Pressures, contacts and world contact points of the taxels whose cell holds a sample.

    Args:
        q, vals: from :func:`taxel_cells` (after filling; ``vals < 0`` rows read 0 and are skipped).
        active, n: the active pads and taxels per pad (row ``a*n + t`` is taxel ``t`` of ``active[a]``).
        planes: ``(S, 6)`` sample points and outward normals; tolerance, spacing: the grid's (m).
        sensing, threshold: ``TactileConfig.sensing_distance`` (m) and ``threshold``.
        obj_rot, obj_pos: object-to-world rotation and position.
        pressure, points, contact: ``(P*n,)`` float32, ``(P*n, 3)`` float32, ``(P*n,)`` bool
            outputs, written in place (zero-initialised by the caller).
        cam, points_cam: ``(3, 4)`` camera-from-world transform and ``(P*n, 3)`` float32 output of
            the contact points in that frame (from the float32 world points); ``points_cam`` with 0
            rows: not wanted.
    """
    with_cam = points_cam.shape[0] > 0
    tol2 = tolerance * tolerance
    sp2 = spacing * spacing
    half_inv = 0.5 / sensing
    foot = np.empty(3)
    for row in range(q.shape[0]):
        s = vals[row]
        if s < 0:
            continue
        dx = q[row, 0] - planes[s, 0]
        dy = q[row, 1] - planes[s, 1]
        dz = q[row, 2] - planes[s, 2]
        nx, ny, nz = planes[s, 3], planes[s, 4], planes[s, 5]
        d_n = dx * nx + dy * ny + dz * nz
        t2 = (dx * dx + dy * dy + dz * dz) - d_n * d_n
        d = d_n
        if t2 > tol2:
            excess = math.sqrt(t2) - tolerance
            d = math.copysign(math.sqrt(d_n * d_n + excess * excess), d_n)
        p = min(max((sensing - d) * half_inv, 0.0), 1.0)
        out = active[row // n] * n + row % n
        p32 = np.float32(p)
        pressure[out] = p32
        if p32 > threshold:
            foot[0] = q[row, 0] - d_n * nx
            foot[1] = q[row, 1] - d_n * ny
            foot[2] = q[row, 2] - d_n * nz
            if t2 > sp2:
                scale = spacing / math.sqrt(t2)
                for i in range(3):
                    foot[i] = planes[s, i] + (foot[i] - planes[s, i]) * scale
            for i in range(3):
                points[out, i] = obj_rot[i, 0] * foot[0] + obj_rot[i, 1] * foot[1] + obj_rot[i, 2] * foot[2] \
                    + obj_pos[i]
            contact[out] = True
            if with_cam:
                wx, wy, wz = np.float64(points[out, 0]), np.float64(points[out, 1]), np.float64(points[out, 2])
                for i in range(3):
                    points_cam[out, i] = cam[i, 0] * wx + cam[i, 1] * wy + cam[i, 2] * wz + cam[i, 3]
