"""Point samples of an object: surface (with normals), interior, ADD model points, and a k-d tree.

Deterministic: the same ``seed`` gives the same points (one ``numpy.random.Generator`` per call,
no global RNG). Cached per spec instance and arguments.
"""

from __future__ import annotations

import dataclasses
import weakref
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from vihope_env.objects.spec import ObjectSpec
from vihope_env.objects.texture import texture_colors

__all__ = ["ObjectSamples", "object_samples", "N_MODEL_POINTS", "sample_surface", "surface_colors"]

N_MODEL_POINTS = 500
_CACHE: "weakref.WeakKeyDictionary[ObjectSpec, dict[tuple[int, int, int], ObjectSamples]]" = weakref.WeakKeyDictionary()


@dataclass(frozen=True, eq=False)
class ObjectSamples:
    """Object-frame samples (metres).

    Attributes:
        surface_points: ``(Ns, 3)`` float64, area-uniform on the mesh surface.
        surface_normals: ``(Ns, 3)`` unit outward normals of the faces the points lie on.
        interior_points: ``(Ni, 3)`` uniform in the enclosed volume (voxel occupancy targets).
        model_points: ``(500, 3)`` a random subset of the surface points (for ADD / ADD-S).
        kdtree: ``scipy.spatial.cKDTree`` over ``surface_points``.
        label_axis: the spec's :attr:`~vihope_env.objects.spec.ObjectSpec.label_axis` (written to
            a dataset's ``objects.npz``), or None.
    """

    surface_points: np.ndarray
    surface_normals: np.ndarray
    interior_points: np.ndarray
    model_points: np.ndarray
    kdtree: cKDTree
    label_axis: tuple[float, float, float] | None = None


def object_samples(spec: ObjectSpec, n_surface: int = 20000, n_interior: int = 20000, seed: int = 0) -> ObjectSamples:
    """Samples of ``spec`` (cached on the spec instance and the arguments).

    Raises:
        ValueError: ``n_surface < 500`` or ``n_interior < 1``.
    """
    if int(n_surface) < N_MODEL_POINTS:
        raise ValueError(f"n_surface must be >= {N_MODEL_POINTS} (the model points are drawn from it), got {n_surface}")
    if int(n_interior) < 1:
        raise ValueError(f"n_interior must be >= 1, got {n_interior}")
    key = (int(n_surface), int(n_interior), int(seed))
    per_spec = _CACHE.setdefault(spec, {})
    if key not in per_spec:
        per_spec[key] = dataclasses.replace(_compute(spec.mesh, *key), label_axis=spec.label_axis)
    return per_spec[key]


def sample_surface(mesh: trimesh.Trimesh, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` area-uniform surface points ``(n, 3)`` and their face normals ``(n, 3)``."""
    areas = np.asarray(mesh.area_faces, dtype=np.float64)
    faces = rng.choice(len(areas), size=n, p=areas / areas.sum())
    tri = np.asarray(mesh.triangles)[faces]
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    points = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    return points, np.asarray(mesh.face_normals, dtype=np.float64)[faces]


def _compute(mesh: trimesh.Trimesh, n_surface: int, n_interior: int, seed: int) -> ObjectSamples:
    rng = np.random.default_rng(seed)
    points, normals = sample_surface(mesh, n_surface, rng)
    model = points[rng.choice(n_surface, size=N_MODEL_POINTS, replace=False)]
    interior = _sample_interior(mesh, n_interior, rng)
    for a in (points, normals, interior, model):
        a.setflags(write=False)
    return ObjectSamples(surface_points=points, surface_normals=normals, interior_points=interior,
                         model_points=model, kdtree=cKDTree(points))


def _sample_interior(mesh: trimesh.Trimesh, n: int, rng: np.random.Generator) -> np.ndarray:
    """Rejection sampling in the bounding box with ``mesh.contains``."""
    lo, hi = mesh.bounds
    fill = max(float(mesh.volume) / float(np.prod(hi - lo)), 1e-3)
    chunks, have = [], 0
    for _ in range(1000):
        batch = int(min(2_000_000, max(1024, 1.3 * (n - have) / fill)))
        cand = lo + rng.random((batch, 3)) * (hi - lo)
        inside = cand[mesh.contains(cand)]
        chunks.append(inside)
        have += len(inside)
        if have >= n:
            break
    else:
        raise RuntimeError("interior sampling did not converge; is the mesh watertight?")
    return np.concatenate(chunks)[:n]


def surface_colors(spec: ObjectSpec, points: np.ndarray, samples_per_part: int = 20000, seed: int = 0) -> np.ndarray:
    """``(N, 3)`` RGB in [0, 1] of object-frame surface ``points``: the colour of the visual part
    (:attr:`ObjectSpec.visual_parts`) nearest to each point, or of the texture of a textured YCB
    mesh (:func:`vihope_env.objects.texture.texture_colors`).

    Each part is sampled densely; a point on the outer surface is nearest to samples of the part it
    lies on (the flat faces where the parts were cut apart lie inside the object and only meet the
    surface along the part boundaries).
    """
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {points.shape}")
    if spec.visual_texture is not None:
        return texture_colors(spec.visual_texture, points)
    rng = np.random.default_rng(seed)
    rgb = np.array([c[:3] for _, c in spec.visual_parts], np.float64)
    if len(spec.visual_parts) == 1:
        return np.repeat(rgb, len(points), axis=0)
    parts = [sample_surface(mesh, samples_per_part, rng)[0] for mesh, _ in spec.visual_parts]
    labels = np.repeat(np.arange(len(parts)), [len(p) for p in parts])
    _, nearest = cKDTree(np.concatenate(parts)).query(points, workers=-1)
    return rgb[labels[nearest]]
