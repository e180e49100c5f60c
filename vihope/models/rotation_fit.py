"""The rotation whose training target best explains a grid's probabilities (not in the paper).

The grid heads (:mod:`vihope.models.rotation_bins`) are trained by cross-entropy against a soft target
``T_q(G) = exp(-d(G, q)^2 / 2 s^2) / Z_q(s)`` over the grid rotations ``G`` (``d`` the angle, ``s`` the
grid's spacing). A weighted mean of grid rotations does not invert that target: the grid is only
near-uniform, so its points do not sit symmetrically about the truth, and the mean is pulled by
about a quarter of a spacing (median 2.3 deg on exact targets at 4,096 rotations). :func:`fit_rotation`
instead fits the target family to the probabilities ``p`` near a start rotation, by maximum
likelihood over the rotation ``q`` and the width ``sigma``::

    L(q, sigma) = sum_G p(G) log T_q(G; sigma)        (the target's own cross-entropy, negated)

which on exact targets is maximal at the truth (Gibbs' inequality). In the tangent space at the
current estimate (``v_G`` the rotation vector from it to ``G``), its stationary point is where the
probability-weighted mean ``m = sum p v`` equals the template-weighted mean ``u = sum r v`` of the
grid (``r = softmax(-|v|^2 / 2 sigma^2)``, the grid's own bias), and where the two second moments
agree; each iteration takes the Newton step ``sigma^2 Cov_r^-1 (m - u)`` there and rescales
``sigma^2`` by the ratio of the moments.

Release 21 on the whole validation split (1,672 frames; ``python scripts/probe_rotation.py decode
--data data/vihope_default``): Angular-S 9.92 -> 9.30 deg, median
3.63 -> 2.84 deg, with the mean shift of :func:`~vihope.models.rotation_bins.probabilities_to_quat`
as the start (it picks the mode; the fit stays on it). README, "Estimator on the test split".
"""

from __future__ import annotations

import math

import numpy as np

from vihope.jit import njit

__all__ = ["fit_rotation", "FIT_WINDOW", "FIT_ITERATIONS"]

#: Half-width, in grid spacings, of the grid rotations whose probabilities are fitted (chosen on the
#: validation split among 3-8: 5-6 best, 8 picks up a second mode).
FIT_WINDOW = 6.0
#: Newton iterations (4 and 15 agree to 0.001 deg on the validation split's mean).
FIT_ITERATIONS = 4
#: The template's normaliser reads this many spacings beyond the window (2-6 agree on validation).
_MARGIN = 2.0
#: The fitted width is kept within these multiples of the spacing.
_SIGMA_RANGE = (0.3, 4.0)


@njit
def _fit_row(p: np.ndarray, grid: np.ndarray, spacing: float, start: np.ndarray, window: float,
             iterations: int, sigma_lo: float, sigma_hi: float, margin: float) -> np.ndarray:
    """One row of :func:`fit_rotation`: ``(N,)`` probabilities, ``(N, 4)`` grid, ``(4,)`` start ->
    ``(4,)`` wxyz. Scalar loops (compiled by numba; plain Python without it, same arithmetic)."""
    n = grid.shape[0]
    reach_fit = math.cos(0.5 * window * spacing)
    reach_norm = math.cos(0.5 * (window + margin) * spacing)
    norm0 = math.sqrt(start[0] ** 2 + start[1] ** 2 + start[2] ** 2 + start[3] ** 2)
    ew, ex, ey, ez = start[0] / norm0, start[1] / norm0, start[2] / norm0, start[3] / norm0
    near = np.empty(n, np.int64)
    weight = np.empty(n)
    k = 0
    total = 0.0
    for i in range(n):
        d = abs(grid[i, 0] * ew + grid[i, 1] * ex + grid[i, 2] * ey + grid[i, 3] * ez)
        if d >= reach_norm:
            near[k] = i
            weight[k] = p[i] if d >= reach_fit else 0.0          # the window's probabilities, inside the support
            total += weight[k]
            k += 1
    out = np.empty(4)
    if not total > 0.0:
        out[0], out[1], out[2], out[3] = ew, ex, ey, ez
    else:
        v = np.empty((k, 3))
        sq = np.empty(k)
        r = np.empty(k)
        sigma2 = spacing * spacing
        for _ in range(iterations):
            for j in range(k):                                      # rotation vector from est to each G
                g = grid[near[j]]
                rw = ew * g[0] + ex * g[1] + ey * g[2] + ez * g[3]            # conj(est) * G
                rx = ew * g[1] - ex * g[0] - ey * g[3] + ez * g[2]
                ry = ew * g[2] + ex * g[3] - ey * g[0] - ez * g[1]
                rz = ew * g[3] - ex * g[2] + ey * g[1] - ez * g[0]
                if rw < 0.0:
                    rw, rx, ry, rz = -rw, -rx, -ry, -rz
                s = math.sqrt(rx * rx + ry * ry + rz * rz)
                scale = 2.0 * math.atan2(s, rw) / s if s > 1e-12 else 2.0
                v[j, 0], v[j, 1], v[j, 2] = rx * scale, ry * scale, rz * scale
                sq[j] = v[j, 0] ** 2 + v[j, 1] ** 2 + v[j, 2] ** 2
            a_max = -1e300
            for j in range(k):
                r[j] = -0.5 * sq[j] / sigma2
                a_max = max(a_max, r[j])
            m = np.zeros(3)
            u = np.zeros(3)
            moment_p = 0.0
            moment_r = 0.0
            r_sum = 0.0
            for j in range(k):
                r[j] = math.exp(r[j] - a_max)
                r_sum += r[j]
            for j in range(k):
                r[j] /= r_sum
                w = weight[j] / total
                for c in range(3):
                    m[c] += w * v[j, c]
                    u[c] += r[j] * v[j, c]
                moment_p += w * sq[j]
                moment_r += r[j] * sq[j]
            cov = np.zeros((3, 3))
            for j in range(k):
                for c in range(3):
                    for e in range(3):
                        cov[c, e] += r[j] * (v[j, c] - u[c]) * (v[j, e] - u[e])
            for c in range(3):
                cov[c, c] += 1e-12
            step = sigma2 * np.linalg.solve(cov, m - u)
            length = math.sqrt(step[0] ** 2 + step[1] ** 2 + step[2] ** 2)
            if length > spacing:                                    # a trust region of one spacing
                step = step * (spacing / length)
                length = spacing
            half = 0.5 * length
            f = math.sin(half) / length if length > 1e-12 else 0.5
            qw, qx, qy, qz = math.cos(half), step[0] * f, step[1] * f, step[2] * f
            ew, ex, ey, ez = (ew * qw - ex * qx - ey * qy - ez * qz, ew * qx + ex * qw + ey * qz - ez * qy,
                              ew * qy - ex * qz + ey * qw + ez * qx, ew * qz + ex * qy - ey * qx + ez * qw)
            norm = math.sqrt(ew * ew + ex * ex + ey * ey + ez * ez)
            ew, ex, ey, ez = ew / norm, ex / norm, ey / norm, ez / norm
            sigma2 = min(max(sigma2 * moment_p / max(moment_r, 1e-300), sigma_lo), sigma_hi)
        out[0], out[1], out[2], out[3] = ew, ex, ey, ez
    if out[0] < 0.0:
        out *= -1.0
    return out


def fit_rotation(p: np.ndarray, grid: np.ndarray, spacing: float, start: np.ndarray,
                 window: float = FIT_WINDOW, iterations: int = FIT_ITERATIONS) -> np.ndarray:
    """``(B, 4)`` float64 unit wxyz quaternions (``w >= 0``): the maximum-likelihood rotation of each row.

    Args:
        p: ``(B, N)`` grid probabilities (rows need not sum to 1; only the window's are read).
        grid: ``(N, 4)`` the grid's unit quaternions. spacing: its spacing (rad).
        start: ``(B, 4)`` start rotations (the mode to refine, e.g. the mean shift's).
        window: half-width of the fitted neighbourhood, in spacings (> 0). iterations: >= 1.
    A row whose window holds no probability keeps its start rotation (normalised, ``w >= 0``).
    """
    if not window > 0 or isinstance(iterations, bool) or int(iterations) != iterations or iterations < 1:
        raise ValueError(f"fit_rotation needs window > 0 and an integer iterations >= 1, got {window!r}, {iterations!r}")
    p = np.ascontiguousarray(p, np.float64)
    start = np.ascontiguousarray(start, np.float64)
    grid = np.ascontiguousarray(grid, np.float64)
    if p.ndim != 2 or p.shape[1] != len(grid) or start.shape != (len(p), 4):
        raise ValueError(f"fit_rotation expects (B, {len(grid)}) probabilities and (B, 4) starts, got "
                         f"{p.shape} and {start.shape}")
    lo, hi = (_SIGMA_RANGE[0] * spacing) ** 2, (_SIGMA_RANGE[1] * spacing) ** 2
    out = np.empty_like(start)
    for b in range(len(p)):
        out[b] = _fit_row(p[b], grid, float(spacing), start[b], float(window), int(iterations), lo, hi, _MARGIN)
    return out
