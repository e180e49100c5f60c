"""Compiled inner loops of the tactile pads (numba), used by :class:`vihope_env.tactile.TactileSensor`.

The numpy implementation in :mod:`vihope_env.tactile` makes some sixty small array calls per
control step; between MuJoCo steps, with cold caches, that cost about 0.7 ms for 12 pads of 8 x 8
taxels, as much as the physics. These two loops do the same arithmetic per taxel in one pass each:

1. :func:`taxel_cells`: taxel centres into the object frame and their lookup-grid cell values;
2. :func:`taxel_readings`: pressure, contact test and contact point of every taxel whose cell holds
   a sample, written straight into the reading's arrays.

Between them the sensor fills grid cells not yet filled (k-d tree queries, in Python). Results equal
the numpy path's up to floating-point summation order (differences of order 1e-16 m), which can
flip a taxel lying exactly on a threshold; each path on its own is deterministic.

numba is a dependency of the package; where it cannot be imported (:data:`AVAILABLE` False) the
sensor uses the numpy path. ``VIHOPE_ENV_NUMBA=0`` in the environment also selects it.
"""

from __future__ import annotations

import math
import os

import numpy as np

__all__ = ["AVAILABLE", "enabled_by_default", "taxel_cells", "taxel_readings"]

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; this is the fallback for odd platforms
    numba = None

AVAILABLE = numba is not None


def enabled_by_default() -> bool:
    """True when numba imports and ``VIHOPE_ENV_NUMBA`` is not ``0``."""
    return AVAILABLE and os.environ.get("VIHOPE_ENV_NUMBA", "1") != "0"


def _jit(fn):
    return numba.njit(cache=True, nogil=True)(fn) if AVAILABLE else fn


@_jit
def taxel_cells(taxels_local, pads, active, obj_rot, obj_pos, lo, inv_cell, hi_index, strides, index):
    """Object-frame taxel centres and their grid cells.

    Args:
        taxels_local: ``(P, n, 3)`` taxel centres in the pad frames (m).
        pads: ``(P, 4, 4)`` pad-to-world transforms; active: ``(A,)`` int64 pads to read.
        obj_rot, obj_pos: ``(3, 3)``, ``(3,)`` object-to-world rotation and position.
        lo, inv_cell, hi_index, strides, index: the lookup grid (``NearestSampleField``).
    Returns:
        ``q (A*n, 3)`` object-frame points, ``flat (A*n,)`` int64 cells, ``vals (A*n,)`` int32 cell values.
    """
    n = taxels_local.shape[1]
    m = active.shape[0] * n
    q = np.empty((m, 3))
    flat = np.empty(m, np.int64)
    vals = np.empty(m, np.int32)
    rot = np.empty((3, 3))
    off = np.empty(3)
    for a in range(active.shape[0]):
        p = active[a]
        for i in range(3):               # rot = R_wo^T R_pad, off = R_wo^T (t_pad - t_wo)
            off[i] = 0.0
            for k in range(3):
                off[i] += obj_rot[k, i] * (pads[p, k, 3] - obj_pos[k])
            for j in range(3):
                acc = 0.0
                for k in range(3):
                    acc += obj_rot[k, i] * pads[p, k, j]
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
    return q, flat, vals


@_jit
def taxel_readings(q, vals, active, n, planes, tolerance, spacing, sensing, threshold, obj_rot, obj_pos,
                   pressure, points, contact):
    """Pressures, contacts and world contact points of the taxels whose cell holds a sample.

    Args:
        q, vals: from :func:`taxel_cells` (after filling; ``vals < 0`` rows read 0 and are skipped).
        active, n: the active pads and taxels per pad (row ``a*n + t`` is taxel ``t`` of ``active[a]``).
        planes: ``(S, 6)`` sample points and outward normals; tolerance, spacing: the grid's (m).
        sensing, threshold: ``TactileConfig.sensing_distance`` (m) and ``threshold``.
        obj_rot, obj_pos: object-to-world rotation and position.
        pressure, points, contact: ``(P*n,)`` float32, ``(P*n, 3)`` float32, ``(P*n,)`` bool
            outputs, written in place (zero-initialised by the caller).
    """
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
