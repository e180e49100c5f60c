"""MJCF model of an object (dm_control ``mjcf``), meshes passed in memory.

The model is named ``"object"``; its worldbody holds one body ``"object"`` without a joint (the
scene builder attaches it and adds the freejoint). The body carries:

- the collision parts: mesh geoms of class ``"collision"`` — ``group=3``, invisible (alpha 0),
  ``contype=conaffinity=1``, the given friction;
- the visual parts: mesh geoms of class ``"visual"`` — ``group=2`` (MuJoCo Menagerie's convention:
  visible in the default viewer and renderer, which show groups 0-2), ``contype=conaffinity=0``,
  mass-less, the part's RGBA; for a real YCB mesh whose texture was read, one textured mesh geom
  instead (vertices, faces and ``texcoord`` in memory, a 2-D texture material);
- an explicit ``inertial``: the spec's mass at the origin (the centre of mass) and the full inertia
  tensor of the mesh at uniform density, so geoms do not contribute mass.
"""

from __future__ import annotations

import numpy as np
import trimesh
from dm_control import mjcf

from vihope_env.objects.spec import ObjectSpec

__all__ = ["object_mjcf", "COLLISION_GROUP", "VISUAL_GROUP", "BODY_NAME"]

COLLISION_GROUP = 3
VISUAL_GROUP = 2
BODY_NAME = "object"


def object_mjcf(spec: ObjectSpec, *, friction: tuple[float, float, float] = (1.0, 0.01, 0.001)) -> mjcf.RootElement:
    """MJCF ``RootElement`` of ``spec`` (see the module docstring for its layout).

    Args:
        spec: the object.
        friction: sliding, torsional, rolling coefficients of the collision geoms (each >= 0).

    Raises:
        ValueError: bad friction.
    """
    fr = np.asarray(friction, dtype=np.float64)
    if fr.shape != (3,) or not np.all(np.isfinite(fr)) or np.any(fr < 0):
        raise ValueError(f"friction must be 3 non-negative numbers (sliding, torsional, rolling), got {friction!r}")
    root = mjcf.RootElement(model="object")
    col = root.default.add("default", dclass="collision")
    col.geom.set_attributes(type="mesh", group=COLLISION_GROUP, rgba=(0.5, 0.5, 0.5, 0.0),
                            contype=1, conaffinity=1, friction=fr)
    vis = root.default.add("default", dclass="visual")
    vis.geom.set_attributes(type="mesh", group=VISUAL_GROUP, contype=0, conaffinity=0, mass=0.0)

    body = root.worldbody.add("body", name=BODY_NAME)
    inertia = spec.inertia
    body.add("inertial", pos=(0.0, 0.0, 0.0), mass=float(spec.mass),
             fullinertia=(inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]))
    for i, part in enumerate(spec.collision_parts):
        asset = root.asset.add("mesh", name=f"collision_{i}", file=_stl_asset(part))
        body.add("geom", name=f"collision_{i}", dclass=col, mesh=asset)
    tex = spec.visual_texture
    if tex is not None:   # a real YCB mesh with its texture map
        image = root.asset.add("texture", name="object_texture", type="2d",
                               file=mjcf.Asset(contents=tex.png, extension=".png"))
        material = root.asset.add("material", name="object_material", texture=image)
        asset = root.asset.add("mesh", name="visual_0", vertex=tex.vertices.reshape(-1), face=tex.faces.reshape(-1),
                               texcoord=tex.uv.reshape(-1))
        body.add("geom", name="visual_0", dclass=vis, mesh=asset, material=material, rgba=(1.0, 1.0, 1.0, 1.0))
        return root
    for i, (part, rgba) in enumerate(spec.visual_parts):
        asset = root.asset.add("mesh", name=f"visual_{i}", file=_stl_asset(part))
        body.add("geom", name=f"visual_{i}", dclass=vis, mesh=asset, rgba=tuple(float(c) for c in rgba))
    return root


def _stl_asset(mesh: trimesh.Trimesh) -> mjcf.Asset:
    """In-memory binary STL asset of a mesh (no file is written)."""
    return mjcf.Asset(contents=mesh.export(file_type="stl"), extension=".stl")
