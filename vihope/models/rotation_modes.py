"""The largest modes of a rotation grid's probabilities (``ModelConfig.rotation_representation = "bins"``).

:func:`~vihope.models.rotation_bins.probabilities_to_quat` decodes one mode, the most probable one.
Where the heads split their mass between a pose and its near-symmetric twin (a wrench turned over,
scissors flipped: the two faces that colour alone tells apart), the right rotation is often the
second or third mode: on release 21's validation split the first mode reads Angular-S 9.3 deg, the
better of the first two 4.7 deg and the best of three 4.1 deg (``python scripts/probe_rotation.py
oracle`` and :mod:`vihope.models.mode_chooser`, which chooses among them).

Shapes: probabilities ``(B, N)`` over :func:`~vihope.models.rotation_bins.rotation_grid` ``(bins)``;
modes ``(B, K, 4)`` unit wxyz with ``w >= 0``; descriptors ``(B, K, 3)``.
"""

from __future__ import annotations

import math

import numpy as np

from vihope.jit import njit
from vihope.models.rotation_bins import grid_spacing, rotation_grid
from vihope.models.rotation_fit import _MARGIN, _SIGMA_RANGE, FIT_ITERATIONS, FIT_WINDOW, _fit_row

__all__ = ["MODE_DESCRIPTORS", "top_modes"]

#: Per mode: log of its peak probability, log of the probability mass within ``apart`` spacings of
#: the peak, and the expected angle (rad) from the mode to the grid under the probabilities.
MODE_DESCRIPTORS = ("log_peak", "log_mass", "expected_angle")
#: :func:`~vihope.models.rotation_bins.probabilities_to_quat`'s mean shift: window (spacings) and steps.
_SHIFT_WINDOW, _SHIFT_STEPS = 4.0, 5


def top_modes(p: np.ndarray, bins: int, count: int, apart: float = 8.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``count`` largest modes of ``(B, N)`` grid probabilities ``p``.

    Mode ``j`` peaks at the most probable rotation more than ``apart`` grid spacings from modes
    ``0..j-1``; it is decoded from the probabilities within ``apart`` spacings of its peak: the mean
    shift of :func:`~vihope.models.rotation_bins.probabilities_to_quat` (``fit=False``) on them, then
    :func:`~vihope.models.rotation_fit.fit_rotation`. Mode 0 is the estimate
    :func:`~vihope.models.rotation_bins.probabilities_to_quat` gives, to within 1e-5 deg on release 21's
    validation frames. Returns ``(modes (B, count, 4), descriptors (B, count, 3)``
    (:data:`MODE_DESCRIPTORS`), ``valid (B, count) bool)``; a mode that does not exist (no
    probability left) repeats mode 0 and is not valid. One compiled loop a frame (numba).

    Raises:
        ValueError: ``p`` is not ``(B, N)`` for this grid, ``count < 1`` or ``apart <= 0``.
    """
    grid, spacing = rotation_grid(bins).numpy(), grid_spacing(bins)
    p = np.ascontiguousarray(p, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != len(grid):
        raise ValueError(f"top_modes expects (B, {len(grid)}) probabilities for a {bins}-rotation grid, got {p.shape}")
    if isinstance(count, bool) or not isinstance(count, int) or count < 1 or not apart > 0:
        raise ValueError(f"top_modes needs an integer count >= 1 and apart > 0, got count={count!r}, apart={apart!r}")
    lo, hi = (_SIGMA_RANGE[0] * spacing) ** 2, (_SIGMA_RANGE[1] * spacing) ** 2
    modes, per = np.empty((len(p), count, 4)), np.empty((len(p), count, 3))
    valid = np.zeros((len(p), count), bool)
    for b in range(len(p)):
        _modes_row(p[b], grid, count, math.cos(0.5 * apart * spacing), math.cos(0.5 * _SHIFT_WINDOW * spacing),
                   _SHIFT_STEPS, float(spacing), FIT_WINDOW, FIT_ITERATIONS, lo, hi, _MARGIN, modes[b], per[b], valid[b])
    return modes, per, valid


@njit
def _modes_row(p: np.ndarray, grid: np.ndarray, count: int, reach: float, shift_reach: float, steps: int,
               spacing: float, window: float, iterations: int, sigma_lo: float, sigma_hi: float, margin: float,
               modes: np.ndarray, per: np.ndarray, valid: np.ndarray) -> None:
    """One row of :func:`top_modes` into ``modes (count, 4)``, ``per (count, 3)``, ``valid (count,)``:
    scalar loops (numba; plain Python without it, same arithmetic)."""
    n = grid.shape[0]
    left = p.copy()
    region = np.empty(n, np.int64)
    for j in range(count):
        peak = 0
        for i in range(n):
            if left[i] > left[peak]:
                peak = i
        if not left[peak] > 0.0:
            modes[j] = modes[0]
            per[j] = per[0]
            continue
        k = 0
        best = -1
        mass = 0.0
        gw, gx, gy, gz = grid[peak, 0], grid[peak, 1], grid[peak, 2], grid[peak, 3]
        for i in range(n):
            if abs(grid[i, 0] * gw + grid[i, 1] * gx + grid[i, 2] * gy + grid[i, 3] * gz) >= reach:
                region[k] = i
                k += 1
                mass += p[i]
                if best < 0 or p[i] > p[best]:
                    best = i
        ew, ex, ey, ez = grid[best, 0], grid[best, 1], grid[best, 2], grid[best, 3]
        for _ in range(steps):          # probabilities_to_quat's mean shift, on the region's probabilities
            mw = mx = my = mz = 0.0
            for r in range(k):
                i = region[r]
                dot = ew * grid[i, 0] + ex * grid[i, 1] + ey * grid[i, 2] + ez * grid[i, 3]
                if abs(dot) >= shift_reach and dot != 0.0:
                    w = p[i] if dot > 0.0 else -p[i]
                    mw += w * grid[i, 0]
                    mx += w * grid[i, 1]
                    my += w * grid[i, 2]
                    mz += w * grid[i, 3]
            norm = max(math.sqrt(mw * mw + mx * mx + my * my + mz * mz), 1e-12)
            ew, ex, ey, ez = mw / norm, mx / norm, my / norm, mz / norm
        sign = -1.0 if ew < 0.0 else 1.0
        est = np.array([sign * ew, sign * ex, sign * ey, sign * ez])
        mode = _fit_row(p, grid, spacing, est, window, iterations, sigma_lo, sigma_hi, margin)
        expected = 0.0
        for i in range(n):
            dot = abs(mode[0] * grid[i, 0] + mode[1] * grid[i, 1] + mode[2] * grid[i, 2] + mode[3] * grid[i, 3])
            expected += p[i] * 2.0 * math.acos(min(dot, 1.0))
        modes[j] = mode
        per[j, 0] = math.log(left[peak] + 1e-12)
        per[j, 1] = math.log(mass + 1e-12)
        per[j, 2] = expected
        valid[j] = True
        for r in range(k):
            left[region[r]] = 0.0
