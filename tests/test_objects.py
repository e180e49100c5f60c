"""The object set: default objects, symmetry metadata, samples, user/YCB meshes and the MJCF model."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest
import trimesh
from dm_control import mjcf
from scipy.spatial import cKDTree

from vihope.geometry import quat_to_matrix
from vihope_env.objects import (YCB_CATALOG, default_object_names, load_object, object_mjcf,
                                object_samples)
from vihope_env.objects.loading import DEFAULT_DENSITY
from vihope_env.objects.mjcf import COLLISION_GROUP, VISUAL_GROUP

NAMES = default_object_names()
SYMMETRIC = [n for n in NAMES if load_object(n).symmetry.is_symmetric]


def _symmetry_residuals(mesh_points: np.ndarray, tree: cKDTree, rotations: np.ndarray) -> np.ndarray:
    """Per rotation, the 95th-percentile distance (m) from rotated points to the nearest sample."""
    return np.array([np.percentile(tree.query(mesh_points @ quat_to_matrix(q).T)[0], 95) for q in rotations])


def test_default_names_fixed_order():
    assert len(NAMES) == 11 and len(set(NAMES)) == 11
    assert NAMES[0] == "mustard_bottle" and NAMES[1] == "gelatin_box"
    assert {"adjustable_wrench", "scissors", "tomato_soup_can", "potted_meat_can", "tuna_fish_can",
            "pudding_box", "banana"} <= set(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_default_object_geometry(name):
    spec = load_object(name)
    entry = YCB_CATALOG[name]
    assert spec.source == "procedural" and spec.name == name
    assert spec.mesh.is_watertight and spec.mesh.volume > 0
    np.testing.assert_allclose(spec.mesh.extents, entry.extents, rtol=0.10)
    np.testing.assert_allclose(spec.mesh.center_mass, 0.0, atol=1e-6)   # origin at the centre of mass
    assert spec.mass == pytest.approx(entry.mass)
    assert all(p.is_convex and p.is_watertight for p in spec.collision_parts)
    # the convex parts cover the mesh: every mesh vertex lies in (or on) some part
    verts = spec.mesh.vertices
    dist = np.min([_outside_distance(p, verts) for p in spec.collision_parts], axis=0)
    assert dist.max() < 1e-4
    assert spec.radius == pytest.approx(np.linalg.norm(verts, axis=1).max(), rel=0.05)


def _outside_distance(convex: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Distance (m) of points outside a convex mesh to its face planes (0 inside)."""
    normals = convex.face_normals
    offsets = np.einsum("ij,ij->i", normals, convex.triangles[:, 0])
    return np.maximum((points @ normals.T - offsets).max(axis=1), 0.0)


@pytest.mark.parametrize("name", NAMES)
def test_visual_parts_front_differs_from_back(name):
    spec = load_object(name)
    colors = {rgba for _, rgba in spec.visual_parts}
    assert len(spec.visual_parts) == 3 and len(colors) == 3
    assert all(len(c) == 4 and c[3] == 1.0 for c in colors)
    total = sum(m.area for m, _ in spec.visual_parts)
    assert total >= spec.mesh.area * 0.999   # pieces cover the surface (plus the internal cut faces)
    assert sum(m.volume for m, _ in spec.visual_parts) == pytest.approx(spec.mesh.volume, rel=1e-3)


@pytest.mark.parametrize("name", NAMES)
def test_samples_on_and_inside_the_mesh(name):
    spec = load_object(name)
    s = object_samples(spec, n_surface=4000, n_interior=2000, seed=3)
    assert s.surface_points.shape == (4000, 3) and s.surface_normals.shape == (4000, 3)
    assert s.interior_points.shape == (2000, 3) and s.model_points.shape == (500, 3)
    np.testing.assert_allclose(np.linalg.norm(s.surface_normals, axis=1), 1.0, atol=1e-9)
    sub = s.surface_points[:300]
    _, dist, _ = trimesh.proximity.closest_point(spec.mesh, sub)
    assert dist.max() < 1e-6
    # normals point outward: a step along the normal leaves the solid
    assert not spec.mesh.contains(sub + 5e-4 * s.surface_normals[:300]).any()
    assert spec.mesh.contains(s.interior_points).all()
    assert s.kdtree.n == 4000


def test_samples_cached_and_deterministic():
    spec = load_object("banana")
    a = object_samples(spec, n_surface=2000, n_interior=1000, seed=7)
    assert object_samples(spec, n_surface=2000, n_interior=1000, seed=7) is a
    b = object_samples(dataclasses.replace(spec), n_surface=2000, n_interior=1000, seed=7)   # new instance
    assert b is not a
    for f in ("surface_points", "surface_normals", "interior_points", "model_points"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    c = object_samples(spec, n_surface=2000, n_interior=1000, seed=8)
    assert not np.array_equal(a.surface_points, c.surface_points)
    with pytest.raises(ValueError, match="n_surface must be >= 500"):
        object_samples(spec, n_surface=100)


@pytest.mark.parametrize("name", SYMMETRIC)
def test_declared_symmetries_map_the_mesh_onto_itself(name):
    spec = load_object(name)
    s = object_samples(spec, n_surface=20000, n_interior=100, seed=0)
    rots = spec.symmetry.rotations(n_continuous=6)
    assert len(rots) > 1
    res = _symmetry_residuals(s.surface_points[::10], s.kdtree, rots)
    assert res.max() < 0.003, f"symmetry residuals (m): {res}"


@pytest.mark.parametrize("name", ["banana", "mug"])
def test_asymmetric_objects_are_not_self_similar(name):
    """Negative control for the symmetry check: a 180 deg turn moves these objects off themselves."""
    spec = load_object(name)
    assert not spec.symmetry.is_symmetric
    s = object_samples(spec, n_surface=20000, n_interior=100, seed=0)
    turns = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    assert _symmetry_residuals(s.surface_points[::10], s.kdtree, turns).min() > 0.004


def test_near_symmetric_flags():
    for name in ("mustard_bottle", "scissors", "adjustable_wrench"):
        assert load_object(name).symmetry.near_symmetric
    for name in ("tomato_soup_can", "gelatin_box"):
        assert not load_object(name).symmetry.near_symmetric
    assert load_object("tuna_fish_can").symmetry.axis == (0.0, 0.0, 1.0)


def test_names_scale_mass_and_caching():
    assert load_object("006_mustard_bottle") is load_object("mustard_bottle")
    big = load_object("gelatin_box", scale=2.0, mass=1.5)
    np.testing.assert_allclose(big.mesh.extents, 2 * np.array(YCB_CATALOG["gelatin_box"].extents), rtol=1e-6)
    assert big.mass == 1.5
    with pytest.raises(ValueError, match="unknown object 'teapot'.*mustard_bottle.*mug"):
        load_object("teapot")
    with pytest.raises(ValueError, match="scale must be a positive"):
        load_object("mug", scale=0.0)
    with pytest.raises(ValueError, match="mass must be None or a positive"):
        load_object("mug", mass=-1.0)
    with pytest.raises(ValueError, match="default-object name or mesh_path"):
        load_object()


# ---------------------------------------------------------------------------------------------- files


def test_missing_mesh_file(tmp_path):
    path = tmp_path / "nope.stl"
    with pytest.raises(FileNotFoundError, match="nope.stl"):
        load_object(mesh_path=path)


def test_non_watertight_mesh(tmp_path):
    box = trimesh.creation.box(extents=(0.04, 0.03, 0.02))
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-1], process=False)   # one triangle missing
    path = tmp_path / "open_box.stl"
    open_box.export(path)
    with pytest.raises(ValueError, match="not watertight.*repair=True"):
        load_object(mesh_path=path)
    with pytest.warns(UserWarning, match="convex hull"):
        spec = load_object(mesh_path=path, repair=True)
    assert spec.mesh.is_watertight
    assert spec.mesh.volume == pytest.approx(0.04 * 0.03 * 0.02, rel=1e-6)


def test_user_mesh_is_recentred_with_default_density(tmp_path):
    shifted = trimesh.creation.box(extents=(0.06, 0.04, 0.02))
    shifted.apply_translation((0.10, -0.02, 0.30))
    path = tmp_path / "widget.ply"
    shifted.export(path)
    with pytest.warns(UserWarning, match="collisions use the mesh's convex hull"):
        spec = load_object(mesh_path=path)
    assert spec.source == "mesh" and spec.name == "widget"
    np.testing.assert_allclose(spec.mesh.center_mass, 0.0, atol=1e-9)
    np.testing.assert_allclose(spec.origin_offset, (-0.10, 0.02, -0.30), atol=1e-9)
    assert spec.mass == pytest.approx(0.06 * 0.04 * 0.02 * DEFAULT_DENSITY)
    assert not spec.symmetry.is_symmetric
    assert len(spec.collision_parts) == 1 and spec.collision_parts[0].is_convex
    with pytest.warns(UserWarning):
        assert load_object("part", mesh_path=path, mass=0.3).mass == 0.3
    with pytest.raises(ValueError, match="either mesh_path= or ycb_root="):
        load_object("mustard_bottle", mesh_path=path, ycb_root=tmp_path)


def _write_fake_ycb(root, folder: str, sub: str, mesh: trimesh.Trimesh):
    d = root / folder / sub
    d.mkdir(parents=True)
    mesh.export(d / "textured.obj")
    return d


def test_fake_ycb_root(tmp_path):
    # a YCB-like file: the procedural bottle turned and shifted, so the file frame differs from ours
    rot = trimesh.transformations.rotation_matrix(0.7, (0.3, -0.5, 0.8))
    rot[:3, 3] = (0.01, 0.02, 0.08)
    mesh = load_object("mustard_bottle").mesh.copy()
    mesh.apply_transform(rot)
    d = _write_fake_ycb(tmp_path, "006_mustard_bottle", "google_16k", mesh)
    with pytest.warns(UserWarning, match="convex hull"):
        spec = load_object("mustard_bottle", ycb_root=tmp_path)
    assert spec.source == "ycb" and spec.name == "mustard_bottle"
    assert spec.mass == pytest.approx(YCB_CATALOG["mustard_bottle"].mass)
    assert spec.texture_path is None
    np.testing.assert_allclose(spec.mesh.center_mass, 0.0, atol=1e-6)
    # the catalog symmetry (180 deg about the bottle axis) is carried into the file's frame
    assert spec.symmetry.near_symmetric
    s = object_samples(spec, n_surface=20000, n_interior=100)
    assert _symmetry_residuals(s.surface_points[::10], s.kdtree, spec.symmetry.rotations()).max() < 0.003
    axis = np.asarray(spec.symmetry.discrete[0][1:])
    np.testing.assert_allclose(abs(axis @ rot[:3, 2]), 1.0, atol=1e-3)   # it is the turned z axis

    (d / "texture_map.png").write_bytes(b"\x89PNG")
    with pytest.warns(UserWarning):
        spec2 = load_object("006_mustard_bottle", ycb_root=tmp_path)
    assert spec2.texture_path == str(d / "texture_map.png")


def test_fake_ycb_tsdf_fallback_and_missing(tmp_path):
    _write_fake_ycb(tmp_path, "005_tomato_soup_can", "tsdf", load_object("tomato_soup_can").mesh)
    with pytest.warns(UserWarning):
        spec = load_object("tomato_soup_can", ycb_root=tmp_path)
    assert spec.source == "ycb" and spec.symmetry.axis is not None
    with pytest.raises(FileNotFoundError, match="tried: .*009_gelatin_box/google_16k/textured.obj.*tsdf"):
        load_object("gelatin_box", ycb_root=tmp_path)
    with pytest.raises(FileNotFoundError, match="not a folder"):
        load_object("gelatin_box", ycb_root=tmp_path / "missing")


# ---------------------------------------------------------------------------------------------- MJCF


def _scene_with(spec) -> mjcf.Physics:
    arena = mjcf.RootElement(model="arena")
    arena.worldbody.add("geom", type="plane", size=(1, 1, 0.1))
    site = arena.worldbody.add("site", name="mount", pos=(0.0, 0.0, 0.3))
    frame = site.attach(object_mjcf(spec))
    frame.add("freejoint")
    return mjcf.Physics.from_mjcf_model(arena)


@pytest.mark.parametrize("name", NAMES)
def test_object_mjcf_mass_inertia_groups(name):
    spec = load_object(name)
    physics = _scene_with(spec)
    model = physics.model.ptr
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object/object")
    assert body > 0
    assert model.body_mass[body] == pytest.approx(spec.mass, rel=0.01)
    assert np.linalg.norm(model.body_ipos[body]) < 1e-3
    np.testing.assert_allclose(np.sort(model.body_inertia[body]), np.sort(np.linalg.eigvalsh(spec.inertia)), rtol=1e-3)
    geoms = np.nonzero(model.geom_bodyid == body)[0]
    col = geoms[model.geom_group[geoms] == COLLISION_GROUP]
    vis = geoms[model.geom_group[geoms] == VISUAL_GROUP]
    assert len(col) == len(spec.collision_parts) and len(vis) == len(spec.visual_parts)
    assert np.all(model.geom_contype[col] == 1) and np.all(model.geom_conaffinity[col] == 1)
    assert np.all(model.geom_rgba[col, 3] == 0.0)
    assert np.all(model.geom_contype[vis] == 0) and np.all(model.geom_conaffinity[vis] == 0)
    np.testing.assert_allclose(model.geom_rgba[vis], [rgba for _, rgba in spec.visual_parts], atol=1e-6)
    np.testing.assert_allclose(model.geom_friction[col], np.tile((1.0, 0.01, 0.001), (len(col), 1)))


@pytest.mark.parametrize("name", ["gelatin_box", "tomato_soup_can", "banana", "scissors"])
def test_object_rests_on_the_floor(name):
    """Collision geoms work: dropped from 30 cm, the object comes to rest on the plane."""
    spec = load_object(name)
    physics = _scene_with(spec)
    with physics.reset_context():
        physics.data.qpos[3:7] = (0.9239, 0.3827, 0.0, 0.0)
    for _ in range(1500):
        physics.step()
    z = physics.data.qpos[2]
    half_min = 0.5 * min(YCB_CATALOG[name].extents)
    assert 0.3 * half_min < z < spec.radius
    assert np.linalg.norm(physics.data.qvel[:3]) < 0.05


def test_object_mjcf_rejects_bad_friction():
    with pytest.raises(ValueError, match="friction must be 3 non-negative"):
        object_mjcf(load_object("mug"), friction=(1.0, -0.1, 0.0))
