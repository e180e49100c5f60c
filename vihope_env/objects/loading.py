"""Objects from mesh files: a user's mesh or a real YCB model folder."""

from __future__ import annotations

import importlib.util
import os
import warnings
from pathlib import Path

import numpy as np
import trimesh

from vihope.symmetry import Symmetry
from vihope_env.objects.procedural import build_procedural
from vihope_env.objects.spec import ObjectSpec
from vihope_env.objects.symmetries import default_symmetry, rotate_symmetry
from vihope_env.objects.texture import load_textured_visual
from vihope_env.objects.ycb_catalog import catalog_entry

__all__ = ["load_mesh_object", "load_ycb_object", "ycb_mesh_candidates", "DEFAULT_DENSITY"]

DEFAULT_DENSITY = 500.0  # kg/m^3, for user meshes without a mass
_GREY = (0.7, 0.7, 0.7, 1.0)


def load_mesh_object(path: str | os.PathLike, *, name: str | None, scale: float, mass: float | None,
                     repair: bool) -> ObjectSpec:
    """An object from a trimesh-readable mesh file (metres); see ``load_object``."""
    mesh, offset = _read_watertight(Path(path), scale, repair)
    return ObjectSpec(name=name or Path(path).stem, mesh=mesh, collision_parts=_collision_parts(mesh),
                      visual_parts=((mesh, _GREY),),
                      mass=float(mass) if mass is not None else float(mesh.volume) * DEFAULT_DENSITY,
                      symmetry=Symmetry(), source="mesh", origin_offset=offset)


def ycb_mesh_candidates(root: str | os.PathLike, name: str) -> list[Path]:
    """Paths tried, in order, for a YCB object's mesh under ``root``."""
    folder = Path(root) / catalog_entry(name).folder_name
    return [folder / "google_16k" / "textured.obj", folder / "tsdf" / "textured.obj"]


def load_ycb_object(name: str, root: str | os.PathLike, *, scale: float, mass: float | None,
                    repair: bool) -> ObjectSpec:
    """A real YCB mesh with the catalog mass and symmetry; see ``load_object``."""
    entry = catalog_entry(name)
    if not Path(root).is_dir():
        raise FileNotFoundError(f"YCB root {str(root)!r} is not a folder; expected a folder holding "
                                f"e.g. {entry.folder_name}/google_16k/textured.obj")
    tried = ycb_mesh_candidates(root, name)
    path = next((p for p in tried if p.is_file()), None)
    if path is None:
        raise FileNotFoundError(f"no YCB mesh for {name!r}; tried: {', '.join(str(p) for p in tried)}")
    mesh, offset = _read_watertight(path, scale, repair)
    texture = path.parent / "texture_map.png"
    texture = texture if texture.is_file() else None
    visual = None if texture is None else load_textured_visual(path, texture, scale, offset)
    symmetry = _symmetry_for(entry.name, mesh)
    return ObjectSpec(name=entry.name, mesh=mesh, collision_parts=_collision_parts(mesh),
                      visual_parts=((mesh, _GREY),), mass=entry.mass if mass is None else float(mass),
                      symmetry=symmetry, source="ycb", texture_path=None if texture is None else str(texture),
                      origin_offset=offset, visual_texture=visual)


def _read_watertight(path: Path, scale: float, repair: bool) -> tuple[trimesh.Trimesh, tuple[float, float, float]]:
    """Load, scale, check (or repair) watertightness and re-centre on the centre of mass."""
    if not path.is_file():
        raise FileNotFoundError(f"mesh file {str(path)!r} not found; expected a trimesh-readable .obj/.stl/.ply")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=True)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise ValueError(f"could not read mesh {str(path)!r} ({exc}); expected a trimesh-readable .obj/.stl/.ply") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"mesh {str(path)!r} has no triangles; expected a closed triangle mesh")
    # geometry only: with texture coordinates, trimesh keeps the vertices on UV seams apart (not watertight)
    mesh = trimesh.Trimesh(vertices=mesh.vertices, faces=mesh.faces, process=True)
    if scale != 1.0:
        mesh.apply_scale(scale)
    if not mesh.is_watertight and repair:
        mesh.merge_vertices()
        trimesh.repair.fill_holes(mesh)
        trimesh.repair.fix_normals(mesh)
    if not mesh.is_watertight:
        hint = "repair=True could not fix it; close the mesh in a mesh editor" if repair else \
            "pass repair=True to try to fix it (merge vertices, fill holes)"
        raise ValueError(f"mesh {str(path)!r} is not watertight (open or non-manifold edges); "
                         f"a closed surface is needed for volume, mass and inside tests; {hint}")
    if mesh.volume < 0:
        mesh.invert()
    if mesh.volume <= 0:
        raise ValueError(f"mesh {str(path)!r} encloses no volume; expected a closed solid")
    size = float(np.max(mesh.extents))
    if size > 2.0:
        warnings.warn(f"mesh {str(path)!r} is {size:.3g} m across; meshes are read in metres "
                      f"(pass scale=0.001 for millimetres)", stacklevel=4)
    offset = -np.asarray(mesh.center_mass, dtype=np.float64)
    mesh.apply_translation(offset)
    return mesh, tuple(float(v) for v in offset)


def _collision_parts(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, ...]:
    """Convex decomposition with coacd when installed, else the convex hull (with a warning)."""
    if importlib.util.find_spec("coacd") is not None:
        import coacd
        parts = coacd.run_coacd(coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)))
        hulls = tuple(trimesh.Trimesh(v, f).convex_hull for v, f in parts)
        if hulls:
            return hulls
    warnings.warn("coacd is not installed: collisions use the mesh's convex hull "
                  "(pip install coacd for a convex decomposition)", stacklevel=4)
    return (mesh.convex_hull,)


def _symmetry_for(name: str, mesh: trimesh.Trimesh) -> Symmetry:
    """The catalog symmetry carried into ``mesh``'s frame by matching principal axes of inertia.

    The catalog symmetry is given in the procedural object's frame; both frames are brought to
    principal axes sorted by moment, and the rotation between them maps the symmetry axes. Axis signs
    do not matter (180 deg turns and continuous axes are sign-free); where two moments are equal
    (cans, the brick's square section) the in-plane choice is arbitrary, which is harmless for a
    continuous axis but may misplace the brick's diagonal turns.
    """
    symmetry = default_symmetry(name)
    if not symmetry.is_symmetric:
        return symmetry
    a_proc = _principal_frame(build_procedural(name).mesh)
    a_mesh = _principal_frame(mesh)
    return rotate_symmetry(symmetry, a_mesh @ a_proc.T)


def _principal_frame(mesh: trimesh.Trimesh) -> np.ndarray:
    """``(3, 3)`` proper rotation whose columns are the principal axes, sorted by ascending moment."""
    moments, vectors = np.linalg.eigh(np.asarray(mesh.moment_inertia))
    frame = vectors[:, np.argsort(moments)]
    if np.linalg.det(frame) < 0:
        frame[:, 2] *= -1.0
    return frame
