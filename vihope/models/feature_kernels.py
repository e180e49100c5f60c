"""Compiled loops of the pose heads' weight-free features: the surface orientation
(:mod:`vihope.models.surface_features`) and the colour grid (:mod:`vihope.models.color_grid`).

Written with tensors, these features were a few hundred small array operations a frame: the surface
feature alone about 180 of them, some 3 ms of a 16 ms batch-1 ViHOPE estimate on this project's 2-core
CPU (a throwaway profile, session 25). These loops (numba, compiled once per machine and cached on disk) visit each point
once, and for the normals each of its ``(2 r + 1)^2`` image neighbours once, in a fraction of that
time. Float32 inputs; pixel and cell lookups, plane fits and colour interpolation run in float32 as
the tensor code did (so a point lands in the same pixel and cell), sums over points in float64.
"""

from __future__ import annotations

import numpy as np
import torch

from vihope.jit import njit

__all__ = ["kernel_array", "normals_kernel", "surface_feature_kernel", "cell_index", "point_colors_kernel",
           "binned_colors_kernel"]


def kernel_array(x: torch.Tensor, dtype: torch.dtype) -> np.ndarray:
    """``x`` as the kernels take it: a contiguous CPU NumPy array (a view where it can be) in ``dtype``."""
    return np.ascontiguousarray(x.detach().to("cpu", dtype).numpy())


@njit
def normals_kernel(points: np.ndarray, valid: np.ndarray, K: np.ndarray, crop_box: np.ndarray, side: int,
                   radius: int, depth_jump: float) -> tuple[np.ndarray, np.ndarray]:
    """Plane-fit normals of depth points from their image neighbours (see
    :func:`vihope.models.surface_features.surface_normals`).

    Args:
        points: ``(B, N, 3)`` float32 camera frame (m). valid: ``(B, N)`` bool. K: ``(B, 3, 3)`` float32.
        crop_box: ``(B, 4)`` int64. side: the crop side (pixels) past which a point counts as outside.
        radius: half side of the neighbour window (pixels). depth_jump: neighbours farther in depth (m) are left out.
    Returns:
        ``(normals (B, N, 3) float32, unit, toward the camera; ok (B, N) bool)``; zeros where not ok.
    """
    nb, n = valid.shape
    normals = np.zeros((nb, n, 3), np.float32)
    ok = np.zeros((nb, n), np.bool_)
    padded = side + 2 * radius
    grid = np.empty(padded * padded, np.int64)
    cells = np.full(n, -1, np.int64)
    one, tiny, jump = np.float32(1.0), np.float32(1e-6), np.float32(depth_jump)
    for b in range(nb):
        grid[:] = -1
        fx, fy, cx, cy = K[b, 0, 0], K[b, 1, 1], K[b, 0, 2], K[b, 1, 2]
        for i in range(n):
            cells[i] = -1
            if not valid[b, i]:
                continue
            z = max(points[b, i, 2], tiny)
            u = np.int64(np.rint(fx * points[b, i, 0] / z + cx)) - crop_box[b, 0]
            v = np.int64(np.rint(fy * points[b, i, 1] / z + cy)) - crop_box[b, 1]
            if 0 <= u < side and 0 <= v < side:
                cells[i] = (v + radius) * padded + (u + radius)
                grid[cells[i]] = i
        for i in range(n):
            if cells[i] < 0:
                continue
            px, py, pz = points[b, i, 0], points[b, i, 1], points[b, i, 2]
            count = np.float32(0.0)
            sx, sy, sz = np.float32(0.0), np.float32(0.0), np.float32(0.0)
            qxx, qyy, qxy = np.float32(0.0), np.float32(0.0), np.float32(0.0)
            qxz, qyz = np.float32(0.0), np.float32(0.0)
            for dv in range(-radius, radius + 1):
                row = cells[i] + dv * padded
                for du in range(-radius, radius + 1):
                    j = grid[row + du]
                    if j < 0:
                        continue
                    dz = points[b, j, 2] - pz
                    if not abs(dz) < jump:
                        continue
                    dx, dy = points[b, j, 0] - px, points[b, j, 1] - py
                    count += one
                    sx += dx
                    sy += dy
                    sz += dz
                    qxx += dx * dx
                    qyy += dy * dy
                    qxy += dx * dy
                    qxz += dx * dz
                    qyz += dy * dz
            c = max(count, one)
            mx, my, mz = sx / c, sy / c, sz / c
            sxx, syy = qxx - count * mx * mx, qyy - count * my * my
            sxz, syz, sxy = qxz - count * mx * mz, qyz - count * my * mz, qxy - count * mx * my
            det = sxx * syy - sxy * sxy
            trace = max(sxx + syy, np.float32(1e-30))
            if count >= 3 and det > np.float32(1e-6) * trace * trace:
                a = (syy * sxz - sxy * syz) / det
                bb = (sxx * syz - sxy * sxz) / det
                norm = np.sqrt(a * a + bb * bb + one)
                normals[b, i, 0], normals[b, i, 1], normals[b, i, 2] = a / norm, bb / norm, -one / norm
                ok[b, i] = True
    return normals, ok


@njit
def surface_feature_kernel(points: np.ndarray, visible: np.ndarray, normalized: np.ndarray, K: np.ndarray,
                           crop_box: np.ndarray, side: int, radius: int, depth_jump: float, directions: np.ndarray,
                           kappa: float, cells: int) -> np.ndarray:
    """``(B, D + 6 + 6 + 10 + 3 G^3)`` float32 surface feature (layout of
    :func:`vihope.models.surface_features.surface_feature`).

    Args: as :func:`normals_kernel`, with ``normalized (B, N, 3)`` float32 the points in the cloud's
    normalised frame, ``directions (D, 3)`` float32 the histogram's unit directions, ``kappa`` its
    concentration and ``cells`` = G (0: no per-cell normals).
    """
    normals, ok = normals_kernel(points, visible, K, crop_box, side, radius, depth_jump)
    nb, n = visible.shape
    nd = directions.shape[0]
    g3 = cells ** 3
    out = np.zeros((nb, nd + 22 + 3 * g3), np.float64)
    logits = np.empty(nd, np.float32)
    k32 = np.float32(kappa)
    cell_sums = np.zeros((g3, 3), np.float64)
    cell_counts = np.zeros(g3, np.float64)
    one32 = np.float32(1.0)
    for b in range(nb):
        n_ok, n_vis = 0, 0
        mean = np.zeros(3)
        for i in range(n):
            n_ok += ok[b, i]
            if visible[b, i]:
                n_vis += 1
                for k in range(3):
                    mean[k] += normalized[b, i, k]
        w_ok, w_vis = 1.0 / max(n_ok, 1), 1.0 / max(n_vis, 1)
        mean *= w_vis
        cell_sums[:] = 0.0
        cell_counts[:] = 0.0
        for i in range(n):
            if ok[b, i]:      # the normal's soft histogram (a softmax over the directions) and E[n n^T]
                n0, n1, n2 = normals[b, i, 0], normals[b, i, 1], normals[b, i, 2]
                top = np.float32(-np.inf)
                for d in range(nd):
                    logits[d] = k32 * (n0 * directions[d, 0] + n1 * directions[d, 1] + n2 * directions[d, 2])
                    top = max(top, logits[d])
                total = np.float32(0.0)
                for d in range(nd):
                    logits[d] = np.exp(logits[d] - top)
                    total += logits[d]
                share = w_ok / total
                for d in range(nd):
                    out[b, d] += share * logits[d]
                col = nd
                for r in range(3):
                    for c in range(r, 3):
                        out[b, col] += w_ok * normals[b, i, r] * normals[b, i, c]
                        col += 1
                if cells > 0:   # the cell of the point in the normalised frame, as binned_colors finds it
                    flat = cell_index(normalized[b, i, 0], normalized[b, i, 1], normalized[b, i, 2], cells, one32)
                    cell_counts[flat] += 1.0
                    for k in range(3):
                        cell_sums[flat, k] += normals[b, i, k]
            if visible[b, i]:   # the cloud's central second and third moments
                c0 = normalized[b, i, 0] - mean[0]
                c1 = normalized[b, i, 1] - mean[1]
                c2 = normalized[b, i, 2] - mean[2]
                cc = (c0, c1, c2)
                col = nd + 6
                for r in range(3):
                    for c in range(r, 3):
                        out[b, col] += w_vis * cc[r] * cc[c]
                        col += 1
                for r in range(3):
                    for c in range(r, 3):
                        for e in range(c, 3):
                            out[b, col] += w_vis * cc[r] * cc[c] * cc[e]
                            col += 1
        for cell in range(g3):
            for k in range(3):
                out[b, nd + 22 + 3 * cell + k] = cell_sums[cell, k] / max(cell_counts[cell], 1.0)
    return out.astype(np.float32)


@njit
def cell_index(x: float, y: float, z: float, cells: int, extent: float) -> int:
    """Flat index ``(i G + j) G + k`` of the ``G^3`` grid cell over ``[-extent, extent]^3`` holding a
    float32 point (float32 arithmetic; a point outside goes to the nearest border cell)."""
    flat = 0
    for value in (x, y, z):
        idx = np.int64(np.floor((value / extent + np.float32(1.0)) * np.float32(0.5) * np.float32(cells)))
        flat = flat * cells + min(max(idx, 0), cells - 1)
    return flat


@njit
def point_colors_kernel(points: np.ndarray, image: np.ndarray, K: np.ndarray, crop_box: np.ndarray) -> np.ndarray:
    """``(B, N, 3)`` float32 colours of ``image (B, 3, S, S)`` float32 where camera points ``(B, N, 3)``
    (m) project through ``K (B, 3, 3)`` into the crop ``crop_box (B, 4)`` ``(u0, v0, u1, v1)``:
    bilinear, a point outside the crop takes the nearest border pixel (``grid_sample`` with
    ``align_corners=False``, ``padding_mode="border"``)."""
    nb, n = points.shape[0], points.shape[1]
    height, width = image.shape[2], image.shape[3]
    out = np.zeros((nb, n, 3), np.float32)
    one, two, half, tiny = np.float32(1.0), np.float32(2.0), np.float32(0.5), np.float32(1e-6)
    for b in range(nb):
        fx, fy, cx, cy = K[b, 0, 0], K[b, 1, 1], K[b, 0, 2], K[b, 1, 2]
        u0, v0 = np.float32(crop_box[b, 0]), np.float32(crop_box[b, 1])
        du, dv = np.float32(crop_box[b, 2]) - u0, np.float32(crop_box[b, 3]) - v0
        for i in range(n):
            z = max(points[b, i, 2], tiny)
            gu = (fx * points[b, i, 0] / z + cx + half - u0) / du * two - one      # crop coordinates in [-1, 1]
            gv = (fy * points[b, i, 1] / z + cy + half - v0) / dv * two - one
            ix = min(max(((gu + one) * np.float32(width) - one) / two, np.float32(0.0)), np.float32(width - 1))
            iy = min(max(((gv + one) * np.float32(height) - one) / two, np.float32(0.0)), np.float32(height - 1))
            x0, y0 = np.int64(np.floor(ix)), np.int64(np.floor(iy))
            wx, wy = ix - np.float32(x0), iy - np.float32(y0)
            x1, y1 = min(x0 + 1, width - 1), min(y0 + 1, height - 1)     # a weight-0 corner past the edge
            for k in range(3):
                out[b, i, k] = ((image[b, k, y0, x0] * ((one - wx) * (one - wy)) + image[b, k, y0, x1] * (wx * (one - wy)))
                                + (image[b, k, y1, x0] * ((one - wx) * wy) + image[b, k, y1, x1] * (wx * wy)))
    return out


@njit
def binned_colors_kernel(normalized: np.ndarray, valid: np.ndarray, colors: np.ndarray, cells: int,
                         extent: float) -> np.ndarray:
    """``(B, 4 G^3)`` float32: per cell of a ``G^3`` grid over ``[-extent, extent]^3`` (:func:`cell_index`),
    the mean colour of the valid points in it and their share of all valid points; zeros where empty."""
    nb, n = valid.shape
    g3 = cells ** 3
    out = np.zeros((nb, 4 * g3), np.float64)
    sums = np.zeros((g3, 3), np.float64)
    counts = np.zeros(g3, np.float64)
    extent32 = np.float32(extent)
    for b in range(nb):
        sums[:] = 0.0
        counts[:] = 0.0
        total = 0.0
        for i in range(n):
            if not valid[b, i]:
                continue
            flat = cell_index(normalized[b, i, 0], normalized[b, i, 1], normalized[b, i, 2], cells, extent32)
            counts[flat] += 1.0
            total += 1.0
            for k in range(3):
                sums[flat, k] += colors[b, i, k]
        for cell in range(g3):
            for k in range(3):
                out[b, 4 * cell + k] = sums[cell, k] / max(counts[cell], 1.0)
            out[b, 4 * cell + 3] = counts[cell] / max(total, 1.0)
    return out.astype(np.float32)
