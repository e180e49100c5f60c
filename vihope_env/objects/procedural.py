"""Procedural models of the default YCB objects, built from convex parts.

MuJoCo collides a mesh geom through its convex hull, so every non-convex object (banana, wrench,
scissors, mug) is made of convex pieces; the object's mesh is the watertight union of the pieces
(``trimesh.boolean.union`` with the manifold3d engine).

Object frame: origin at the volume centroid of the union (uniform density, so the centre of mass);
axes along the principal dimensions, as listed in ``ycb_catalog``:

- mustard_bottle: x depth (front label faces +x), y width, z up (cap at +z);
- gelatin_box, pudding_box, foam_brick: x thickness (front face +x), y width, z height;
- potted_meat_can: x depth, y width (rounded-rectangle section), z height;
- tomato_soup_can, tuna_fish_can: z the can axis, label front +x;
- mug: z up (open top at +z), handle toward +y, label front +x;
- banana: x along the chord, y the bow (the banana bends toward +y at its ends), z thickness;
- adjustable_wrench: x along the length (head and open jaw at +x), y across, z thickness;
- scissors: x along the length (blade tips at +x, finger loops at -x), y across, z thickness.

Visual colouring: the surface is split by a plane through the origin into a coloured "label" side
(``front_axis`` positive) with a stripe across it and a differently coloured back, so the front
and the back look different in images even where the geometry is symmetric.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import trimesh

__all__ = ["ProceduralObject", "build_procedural", "procedural_names", "split_visual_parts"]

RGBA = tuple[float, float, float, float]


@dataclass(frozen=True, eq=False)
class ProceduralObject:
    """A procedural object in its object frame (metres).

    Attributes:
        parts: convex pieces, centred on the union's volume centroid.
        mesh: watertight union of ``parts``.
        front_axis: ``(3,)`` unit normal of the label side.
        stripe_axis: ``(3,)`` unit axis across which the label stripe runs.
        colors: (label, stripe, back) RGBA colours.
    """

    parts: tuple[trimesh.Trimesh, ...]
    mesh: trimesh.Trimesh
    front_axis: tuple[float, float, float]
    stripe_axis: tuple[float, float, float]
    colors: tuple[RGBA, RGBA, RGBA]


# ----------------------------------------------------------------------------------------------
# convex building blocks


def _hull(points: np.ndarray) -> trimesh.Trimesh:
    """Convex hull of ``(N, 3)`` points."""
    return trimesh.convex.convex_hull(np.asarray(points, dtype=np.float64))


def _ellipse(center: np.ndarray, e1: np.ndarray, e2: np.ndarray, a: float, b: float,
             n: int = 32) -> np.ndarray:
    """``(n, 3)`` points of the ellipse ``center + a cos(t) e1 + b sin(t) e2``."""
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return (np.asarray(center, float)[None] + a * np.cos(t)[:, None] * e1[None]
            + b * np.sin(t)[:, None] * e2[None])


_X, _Y, _Z = np.eye(3)


def _elliptic_cylinder(rx: float, ry: float, z0: float, z1: float, n: int = 48) -> trimesh.Trimesh:
    """Elliptic cylinder about z from ``z0`` to ``z1`` with semi-axes ``rx``, ``ry``."""
    return _hull(np.vstack([_ellipse((0, 0, z0), _X, _Y, rx, ry, n), _ellipse((0, 0, z1), _X, _Y, rx, ry, n)]))


def _prism(polygon_xy: np.ndarray, z0: float, z1: float) -> trimesh.Trimesh:
    """Convex prism: the hull of a planar ``(K, 2)`` polygon extruded from ``z0`` to ``z1``."""
    p = np.asarray(polygon_xy, float)
    return _hull(np.vstack([np.c_[p, np.full(len(p), z0)], np.c_[p, np.full(len(p), z1)]]))


def _ring_segments(center: np.ndarray, e1: np.ndarray, e2: np.ndarray, r_in: float, r_out: float,
                   half_thickness: float, a0: float, a1: float, n: int) -> list[trimesh.Trimesh]:
    """Convex annular sectors approximating a ring (or an arc of it) in the plane ``(e1, e2)``.

    The ring is centred at ``center``, radii ``r_in``..``r_out``, spans angles ``a0``..``a1`` (rad)
    in ``n`` sectors, and is ``2 * half_thickness`` thick along ``e1 x e2``. Neighbouring sectors
    overlap by a small angle so that their union is one solid.
    """
    e3 = np.cross(e1, e2)
    edges = np.linspace(a0, a1, n + 1)
    overlap = 0.05 * (a1 - a0) / n
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        angles = np.linspace(lo - overlap, hi + overlap, 3)
        pts = []
        for ang in angles:
            radial = np.cos(ang) * e1 + np.sin(ang) * e2
            for r in (r_in, r_out):
                for s in (-half_thickness, half_thickness):
                    pts.append(center + r * radial + s * e3)
        out.append(_hull(np.array(pts)))
    return out


def _bar(p0: np.ndarray, p1: np.ndarray, width: float, thickness: float, normal: np.ndarray) -> trimesh.Trimesh:
    """Box-like convex bar from ``p0`` to ``p1``: ``width`` across (in-plane), ``thickness`` along ``normal``."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = (p1 - p0) / np.linalg.norm(p1 - p0)
    side = np.cross(normal, d)
    side /= np.linalg.norm(side)
    pts = [p + sw * 0.5 * width * side + st * 0.5 * thickness * np.asarray(normal, float)
           for p in (p0, p1) for sw in (-1, 1) for st in (-1, 1)]
    return _hull(np.array(pts))


# ----------------------------------------------------------------------------------------------
# the objects (design frame; re-centred on the centroid afterwards)


def _mustard_bottle() -> list[trimesh.Trimesh]:
    """Elliptic body, tapering shoulder, cap and nozzle; 50 x 85 x 175 mm."""
    rx, ry = 0.025, 0.0425
    body = _elliptic_cylinder(rx, ry, 0.0, 0.125)
    shoulder = _hull(np.vstack([_ellipse((0, 0, 0.124), _X, _Y, rx, ry, 48),
                                _ellipse((0, 0, 0.150), _X, _Y, 0.013, 0.017, 48)]))
    cap = _elliptic_cylinder(0.0115, 0.0115, 0.148, 0.166, 32)
    nozzle = _hull(np.vstack([_ellipse((0, 0, 0.165), _X, _Y, 0.006, 0.006, 24),
                              _ellipse((0, 0, 0.175), _X, _Y, 0.003, 0.003, 24)]))
    return [body, shoulder, cap, nozzle]


def _box(extents: tuple[float, float, float]) -> Callable[[], list[trimesh.Trimesh]]:
    def build() -> list[trimesh.Trimesh]:
        return [trimesh.creation.box(extents=extents)]
    return build


def _round_can(radius: float, height: float, rim: float) -> Callable[[], list[trimesh.Trimesh]]:
    """Cylinder along z with stepped, slightly narrower end lids (the rims) of height ``rim``."""
    def build() -> list[trimesh.Trimesh]:
        h = 0.5 * height
        body = _elliptic_cylinder(radius, radius, -h + rim, h - rim, 64)
        lid_r = radius - 0.0015
        top = _elliptic_cylinder(lid_r, lid_r, h - rim - 0.0005, h, 64)
        bottom = _elliptic_cylinder(lid_r, lid_r, -h, -h + rim + 0.0005, 64)
        return [body, top, bottom]
    return build


def _potted_meat_can() -> list[trimesh.Trimesh]:
    """Rounded-rectangle can 50 x 97 x 82 mm with lids on both ends."""
    def rounded(hx: float, hy: float, r: float, z0: float, z1: float) -> trimesh.Trimesh:
        pts = [_ellipse((sx * (hx - r), sy * (hy - r), z), _X, _Y, r, r, 16)
               for sx in (-1, 1) for sy in (-1, 1) for z in (z0, z1)]
        return _hull(np.vstack(pts))
    body = rounded(0.025, 0.0485, 0.012, -0.039, 0.039)
    top = rounded(0.0235, 0.047, 0.011, 0.0385, 0.041)
    bottom = rounded(0.0235, 0.047, 0.011, -0.041, -0.0385)
    return [body, top, bottom]


def _banana() -> list[trimesh.Trimesh]:
    """Chain of tapered elliptic frusta along an arc in the xy plane, plus a stem; bows toward +y."""
    radius, half_angle, n = 0.1143, 0.852, 10
    ts = np.linspace(0.0, 1.0, n + 1)
    eps = 0.01

    def frame(t: float) -> tuple[np.ndarray, np.ndarray]:
        ang = -half_angle + 2 * half_angle * t
        # arc centre at (0, radius): the middle is at y = 0, the ends curl up toward +y
        center = np.array([radius * np.sin(ang), radius * (1.0 - np.cos(ang)), 0.0])
        radial = np.array([np.sin(ang), -np.cos(ang), 0.0])
        return center, radial

    def section(t: float) -> np.ndarray:
        # thickest at 40 % of the length: the blossom end (t = 0) is blunt, the stem end tapers longer
        taper = 0.3 + 0.7 * np.sin(np.pi * np.clip(t, 0.0, 1.0) ** 0.76) ** 0.6
        center, radial = frame(t)
        return _ellipse(center, radial, _Z, 0.019 * taper, 0.018 * taper, 24)

    parts = [_hull(np.vstack([section(a - eps), section(b + eps)])) for a, b in zip(ts[:-1], ts[1:])]
    # stem: a short thin frustum continuing the arc's tangent past t = 1
    c1, r1 = frame(1.0)
    tangent = np.cross(_Z, r1)
    tangent /= np.linalg.norm(tangent)
    if np.dot(tangent, c1 - frame(0.95)[0]) < 0:
        tangent = -tangent
    stem = _hull(np.vstack([_ellipse(c1 - 0.004 * tangent, r1, _Z, 0.0045, 0.0045, 16),
                            _ellipse(c1 + 0.014 * tangent, r1, _Z, 0.0035, 0.0035, 16)]))
    return parts + [stem]


def _adjustable_wrench() -> list[trimesh.Trimesh]:
    """Flat wrench 205 x 55 x 5 mm: tapered handle with a rounded end, head with an open jaw at +x."""
    hz = 0.0025
    end = _ellipse((-0.0915, 0, 0), _X, _Y, 0.011, 0.011, 24)[:, :2]
    handle = _prism(np.vstack([end, [[0.052, 0.0095], [0.052, -0.0095]]]), -hz, hz)
    back = _prism(np.array([[0.046, -0.018], [0.046, 0.018], [0.056, 0.0275], [0.074, 0.0275],
                            [0.074, -0.0275], [0.056, -0.0275]]), -hz, hz)
    jaw_up = _prism(np.array([[0.072, 0.009], [0.072, 0.0275], [0.1025, 0.0235], [0.1025, 0.009]]), -hz, hz)
    jaw_dn = _prism(np.array([[0.072, -0.009], [0.072, -0.0275], [0.1025, -0.0235], [0.1025, -0.009]]), -hz, hz)
    return [handle, back, jaw_up, jaw_dn]


def _scissors() -> list[trimesh.Trimesh]:
    """Scissors 200 x 87 x 14 mm: two crossing blades on a pivot, two arms and two finger loops.

    Built to be exactly symmetric under a 180 deg turn about x, (x, y, z) -> (x, -y, -z): the
    upper blade/arm/loop (z > 0 side, +y loop) maps onto the lower one.
    """
    parts = []
    blade = np.array([[-0.006, -0.002], [-0.006, 0.009], [0.03, 0.008], [0.1, 0.0015], [0.1, -0.0005]])
    for s in (1.0, -1.0):
        z0, z1 = sorted((s * -0.0002, s * 0.0022))
        parts.append(_prism(blade * np.array([1.0, s]), z0, z1))
        loop_c = np.array([-0.08, s * 0.0235, 0.0])
        parts += _ring_segments(loop_c, _X, _Y, 0.012, 0.020, 0.007, 0.0, 2 * np.pi, 12)
        toward_pivot = -loop_c / np.linalg.norm(loop_c)
        arm_end = loop_c + 0.016 * toward_pivot
        arm = _bar(np.array([0.0, 0.0, 0.5 * (z0 + z1)]), arm_end + np.array([0, 0, 0.5 * (z0 + z1)]),
                   0.008, 0.0045, _Z)
        parts.append(arm)
    parts.append(_elliptic_cylinder(0.0045, 0.0045, -0.003, 0.003, 24))
    return parts


def _mug() -> list[trimesh.Trimesh]:
    """Mug: 80 mm body (bottom disc + 16 wall sectors), 82 mm tall, C-shaped handle toward +y."""
    r_out, r_in, height = 0.040, 0.0355, 0.082
    parts = [_elliptic_cylinder(r_out, r_out, 0.0, 0.007, 64)]
    half = 0.5 * height
    parts += _ring_segments(np.array([0, 0, half]), _X, _Y, r_in, r_out, half, 0.0, 2 * np.pi, 16)
    zc, yc, arc_r = 0.043, 0.0515, 0.0215
    # arc in the yz plane, bulging toward +y; e1 = +y, e2 = +z, thickness along x
    parts += _ring_segments(np.array([0, yc, zc]), _Y, _Z, arc_r - 0.004, arc_r + 0.004, 0.006,
                            -0.5 * np.pi, 0.5 * np.pi, 8)
    for sz in (-1.0, 1.0):
        parts.append(_bar(np.array([0, r_in + 0.001, zc + sz * arc_r]), np.array([0, yc + 0.002, zc + sz * arc_r]),
                          0.008, 0.012, _X))
    return parts


# name -> (builder, front axis, stripe axis, (label, stripe, back) colours)
_BUILDERS: dict[str, tuple[Callable[[], list[trimesh.Trimesh]], tuple, tuple, tuple[RGBA, RGBA, RGBA]]] = {
    "mustard_bottle": (_mustard_bottle, (1, 0, 0), (0, 0, 1),
                       ((0.95, 0.78, 0.05, 1), (0.80, 0.10, 0.10, 1), (0.98, 0.92, 0.55, 1))),
    "gelatin_box": (_box((0.028, 0.085, 0.073)), (1, 0, 0), (0, 0, 1),
                    ((0.85, 0.15, 0.20, 1), (0.95, 0.95, 0.95, 1), (0.55, 0.10, 0.40, 1))),
    "adjustable_wrench": (_adjustable_wrench, (0, 0, 1), (1, 0, 0),
                          ((0.70, 0.72, 0.75, 1), (0.15, 0.30, 0.80, 1), (0.40, 0.40, 0.42, 1))),
    "scissors": (_scissors, (0, 0, 1), (1, 0, 0),
                 ((0.10, 0.35, 0.85, 1), (0.95, 0.55, 0.10, 1), (0.20, 0.20, 0.25, 1))),
    "tomato_soup_can": (_round_can(0.033, 0.101, 0.003), (1, 0, 0), (0, 0, 1),
                        ((0.85, 0.10, 0.10, 1), (0.95, 0.85, 0.30, 1), (0.95, 0.95, 0.92, 1))),
    "potted_meat_can": (_potted_meat_can, (1, 0, 0), (0, 0, 1),
                        ((0.15, 0.25, 0.65, 1), (0.90, 0.80, 0.20, 1), (0.75, 0.75, 0.80, 1))),
    "tuna_fish_can": (_round_can(0.0425, 0.033, 0.002), (1, 0, 0), (0, 0, 1),
                      ((0.20, 0.45, 0.80, 1), (0.95, 0.95, 0.95, 1), (0.70, 0.70, 0.72, 1))),
    "pudding_box": (_box((0.035, 0.110, 0.089)), (1, 0, 0), (0, 0, 1),
                    ((0.50, 0.30, 0.15, 1), (0.95, 0.85, 0.60, 1), (0.25, 0.45, 0.75, 1))),
    "banana": (_banana, (0, 0, 1), (1, 0, 0),
               ((0.95, 0.85, 0.20, 1), (0.45, 0.30, 0.10, 1), (0.70, 0.80, 0.25, 1))),
    "foam_brick": (_box((0.050, 0.075, 0.050)), (1, 0, 0), (0, 0, 1),
                   ((0.85, 0.15, 0.12, 1), (0.95, 0.95, 0.95, 1), (0.55, 0.08, 0.08, 1))),
    "mug": (_mug, (1, 0, 0), (0, 0, 1),
            ((0.90, 0.30, 0.10, 1), (0.95, 0.95, 0.95, 1), (0.30, 0.30, 0.35, 1))),
}


def procedural_names() -> tuple[str, ...]:
    """Names that :func:`build_procedural` knows."""
    return tuple(_BUILDERS)


def build_procedural(name: str) -> ProceduralObject:
    """Build a default object: convex parts and their union, centred on the volume centroid.

    Raises:
        ValueError: unknown name.
        RuntimeError: the union is not watertight (a modelling bug).
    """
    if name not in _BUILDERS:
        raise ValueError(f"no procedural model for {name!r}; expected one of {', '.join(_BUILDERS)}")
    builder, front, stripe, colors = _BUILDERS[name]
    parts = builder()
    mesh = _union(parts)
    offset = -np.asarray(mesh.center_mass)
    mesh.apply_translation(offset)
    for p in parts:
        p.apply_translation(offset)
    return ProceduralObject(parts=tuple(parts), mesh=mesh, front_axis=tuple(float(v) for v in front),
                            stripe_axis=tuple(float(v) for v in stripe), colors=colors)


def _union(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Watertight union of convex parts (manifold3d)."""
    mesh = parts[0].copy() if len(parts) == 1 else trimesh.boolean.union(parts, engine="manifold")
    if not mesh.is_watertight or mesh.volume <= 0:
        raise RuntimeError(f"union of {len(parts)} parts is not a watertight solid (volume {mesh.volume})")
    return mesh


def split_visual_parts(mesh: trimesh.Trimesh, front_axis: np.ndarray, stripe_axis: np.ndarray,
                       colors: tuple[RGBA, RGBA, RGBA], stripe_fraction: float = 0.2
                       ) -> tuple[tuple[trimesh.Trimesh, RGBA], ...]:
    """Split a watertight mesh into closed, coloured pieces: label side, stripe, back.

    The plane through the origin with normal ``front_axis`` separates the label side from the back;
    on the label side a band ``|p . stripe_axis| < stripe_fraction * extent / 2`` is the stripe.
    Each piece is the (watertight) intersection of the mesh with a half-space or slab.
    """
    front_axis = np.asarray(front_axis, float) / np.linalg.norm(front_axis)
    stripe_axis = np.asarray(stripe_axis, float) / np.linalg.norm(stripe_axis)
    big = 4.0 * float(np.max(np.abs(mesh.bounds))) + 1.0
    along = mesh.vertices @ stripe_axis
    half_band = 0.5 * stripe_fraction * float(along.max() - along.min())
    front_box = _oriented_box(front_axis, stripe_axis, center_along_n=0.5 * big, size_n=big, size=big)
    band = _oriented_box(stripe_axis, front_axis, center_along_n=0.0, size_n=2 * half_band, size=big)
    front = trimesh.boolean.intersection([mesh, front_box], engine="manifold")
    back = trimesh.boolean.difference([mesh, front_box], engine="manifold")
    stripe = trimesh.boolean.intersection([front, band], engine="manifold")
    label = trimesh.boolean.difference([front, band], engine="manifold")
    pieces = ((label, colors[0]), (stripe, colors[1]), (back, colors[2]))
    return tuple((m, tuple(float(c) for c in rgba)) for m, rgba in pieces if len(m.faces) > 0)


def _oriented_box(n: np.ndarray, u: np.ndarray, center_along_n: float, size_n: float, size: float) -> trimesh.Trimesh:
    """Box with one axis along ``n`` (size ``size_n``, centre at ``center_along_n * n``), others ``size``."""
    w = np.cross(n, u)
    if np.linalg.norm(w) < 1e-9:
        w = np.cross(n, _X if abs(n[0]) < 0.9 else _Y)
    w /= np.linalg.norm(w)
    v = np.cross(w, n)
    tf = np.eye(4)
    tf[:3, :3] = np.column_stack([n, v, w])
    tf[:3, 3] = center_along_n * n
    return trimesh.creation.box(extents=(size_n, size, size), transform=tf)
