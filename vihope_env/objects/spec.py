"""``ObjectSpec`` (one graspable object: mesh, convex collision parts, coloured visual parts, mass,
symmetry) and ``load_object``, the one entry point that builds it.

Specs of the default objects are cached (same arguments -> the same ``ObjectSpec`` instance, which
also lets ``object_samples`` reuse its cache): treat their meshes as read-only.
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import trimesh

from vihope.symmetry import Symmetry
from vihope_env.objects.procedural import build_procedural, split_visual_parts
from vihope_env.objects.symmetries import default_symmetry
from vihope_env.objects.texture import TexturedVisual
from vihope_env.objects.ycb_catalog import catalog_entry

__all__ = ["ObjectSpec", "load_object", "SOURCES"]

RGBA = tuple[float, float, float, float]
SOURCES = ("procedural", "mesh", "ycb")


@dataclass(frozen=True, eq=False)
class ObjectSpec:
    """A graspable object, in its object frame (metres, origin at the centre of mass).

    Attributes:
        name: short name (``"mustard_bottle"``) or the user mesh's file stem.
        mesh: watertight surface, object frame.
        collision_parts: convex pieces whose union approximates ``mesh`` (MuJoCo collides each
            mesh geom through its convex hull).
        visual_parts: ``(mesh piece, RGBA)`` pairs covering the surface; for the default objects a
            coloured label side with a stripe and a differently coloured back.
        mass: kg.
        symmetry: rotational symmetry metadata (object frame).
        source: ``"procedural"``, ``"mesh"`` or ``"ycb"``.
        texture_path: texture image of a real YCB mesh, if found (None otherwise).
        visual_texture: the textured surface drawn instead of ``visual_parts`` when the texture was
            read (:class:`vihope_env.objects.texture.TexturedVisual`); None otherwise.
        origin_offset: ``(3,)`` translation (m) that was added to the file's coordinates to put the
            centre of mass at the origin (zeros for procedural objects).
        label_axis: ``(3,)`` object-frame unit normal of the default objects' label side (the
            coloured side that tells a near-symmetric object's faces apart); None for file meshes.
    """

    name: str
    mesh: trimesh.Trimesh
    collision_parts: tuple[trimesh.Trimesh, ...]
    visual_parts: tuple[tuple[trimesh.Trimesh, RGBA], ...]
    mass: float
    symmetry: Symmetry
    source: str
    texture_path: str | None = None
    origin_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    visual_texture: TexturedVisual | None = None
    label_axis: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"ObjectSpec.source must be one of {SOURCES}, got {self.source!r}")
        if not (math.isfinite(self.mass) and self.mass > 0):
            raise ValueError(f"ObjectSpec.mass must be a positive finite number of kg, got {self.mass}")
        if not self.collision_parts:
            raise ValueError("ObjectSpec.collision_parts is empty; expected at least one convex part")
        if not self.visual_parts:
            raise ValueError("ObjectSpec.visual_parts is empty; expected at least one (mesh, rgba) pair")

    @cached_property
    def radius(self) -> float:
        """Bounding-sphere radius (m) about the object-frame origin, over mesh and collision parts."""
        verts = [self.mesh.vertices] + [p.vertices for p in self.collision_parts]
        return float(max(np.linalg.norm(v, axis=1).max() for v in verts))

    @property
    def volume(self) -> float:
        """Mesh volume (m^3)."""
        return float(self.mesh.volume)

    @property
    def inertia(self) -> np.ndarray:
        """``(3, 3)`` inertia tensor (kg m^2) about the origin, uniform density ``mass / volume``."""
        return np.asarray(self.mesh.moment_inertia) * (self.mass / self.mesh.volume) / float(self.mesh.density)


def load_object(name: str | None = None, *, mesh_path: str | os.PathLike | None = None,
                ycb_root: str | os.PathLike | None = None, scale: float = 1.0, mass: float | None = None,
                repair: bool = False) -> ObjectSpec:
    """Build an object spec.

    Three ways:

    - ``load_object("mustard_bottle")``: a default object (see ``default_object_names()``), built
      procedurally from the YCB published dimensions, with its catalog mass and symmetry;
    - ``load_object(mesh_path="part.stl")``: any trimesh-readable, watertight mesh in metres; it is
      re-centred on its centre of mass (``spec.origin_offset`` records the shift); collision parts
      from ``coacd`` when installed, else the convex hull (with a warning); no symmetry; mass from
      ``mass`` or volume x 500 kg/m^3;
    - ``load_object("mustard_bottle", ycb_root=root)``: a real YCB mesh from
      ``<root>/006_mustard_bottle/google_16k/textured.obj`` (or ``tsdf/textured.obj``), re-centred
      like a user mesh, with the catalog mass and the catalog symmetry carried over by matching
      principal axes of inertia.

    Args:
        name: default-object name (``"mustard_bottle"`` or ``"006_mustard_bottle"``); optional with
            ``mesh_path`` (defaults to the file stem).
        scale: uniform scale applied to the geometry (> 0); the mass is not rescaled.
        mass: kg, overrides the default.
        repair: try to make a non-watertight file mesh watertight (merge vertices, fill holes, fix normals).

    Raises:
        ValueError: unknown name (lists the available ones), bad scale/mass, non-watertight mesh.
        FileNotFoundError: missing mesh file or YCB folder (names the paths tried).
    """
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive finite number, got {scale!r}")
    if mass is not None and not (isinstance(mass, (int, float)) and math.isfinite(mass) and mass > 0):
        raise ValueError(f"mass must be None or a positive finite number of kg, got {mass!r}")
    if mesh_path is not None and ycb_root is not None:
        raise ValueError("pass either mesh_path= or ycb_root=, not both")
    from vihope_env.objects import loading  # local: loading imports ObjectSpec from here
    if mesh_path is not None:
        return loading.load_mesh_object(mesh_path, name=name, scale=float(scale), mass=mass, repair=repair)
    if name is None:
        raise ValueError("load_object needs a default-object name or mesh_path=; "
                         "see vihope_env.objects.default_object_names()")
    if ycb_root is not None:
        return loading.load_ycb_object(name, ycb_root, scale=float(scale), mass=mass, repair=repair)
    return _procedural_spec(catalog_entry(name).name, float(scale), None if mass is None else float(mass))


@functools.lru_cache(maxsize=64)
def _procedural_spec(name: str, scale: float, mass: float | None) -> ObjectSpec:
    """Cached default object (see :func:`load_object`)."""
    obj = build_procedural(name)
    parts = [p.copy() for p in obj.parts]
    mesh = obj.mesh.copy()
    if scale != 1.0:
        for m in [mesh, *parts]:
            m.apply_scale(scale)
    visual = split_visual_parts(mesh, np.asarray(obj.front_axis), np.asarray(obj.stripe_axis), obj.colors)
    return ObjectSpec(name=name, mesh=mesh, collision_parts=tuple(parts), visual_parts=visual,
                      mass=catalog_entry(name).mass if mass is None else mass,
                      symmetry=default_symmetry(name), source="procedural", label_axis=tuple(obj.front_axis))
