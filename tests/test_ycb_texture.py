"""Real YCB meshes keep their texture: UVs and image reach MuJoCo's renderer and the surface colours."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from vihope_env.objects import load_object, object_samples
from vihope_env.objects.mjcf import object_mjcf
from vihope_env.objects.samples import surface_colors

RED, GREEN, GREY = (220, 30, 30), (30, 200, 40), (128, 128, 128)


def _write_textured_box(folder, half: np.ndarray) -> None:
    """A YCB-style ``google_16k`` folder: a box whose +z face maps to the red third of the texture,
    its -z face to the green third and the four sides to the grey third (24 vertices, UV per face)."""
    folder.mkdir(parents=True)
    image = np.zeros((8, 24, 3), np.uint8)
    image[:, :8], image[:, 8:16], image[:, 16:] = RED, GREEN, GREY
    Image.fromarray(image).save(folder / "texture_map.png")
    (folder / "textured.mtl").write_text("newmtl mat\nmap_Kd texture_map.png\n")
    lines, uvs = ["mtllib textured.mtl", "usemtl mat"], []
    faces = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            u0 = {(2, 1.0): 0.0, (2, -1.0): 1 / 3}.get((axis, sign), 2 / 3)
            a, b = [i for i in range(3) if i != axis]
            base = len(uvs)
            for k, (sa, sb) in enumerate([(-1, -1), (1, -1), (1, 1), (-1, 1)]):
                p = np.zeros(3)
                p[axis], p[a], p[b] = sign * half[axis], sa * half[a], sb * half[b]
                lines.append("v %.6f %.6f %.6f" % tuple(p))
                uvs.append((u0 + 0.05 + 0.23 * (k in (1, 2)), 0.2 + 0.6 * (k in (2, 3))))
            quad = [base, base + 1, base + 2, base + 3]
            if sign * (1 if (a, b) in ((0, 1), (1, 2), (2, 0)) else -1) < 0:
                quad = quad[::-1]   # outward winding
            faces += [(quad[0], quad[1], quad[2]), (quad[0], quad[2], quad[3])]
    lines += ["vt %.6f %.6f" % uv for uv in uvs]
    lines += ["f " + " ".join(f"{i + 1}/{i + 1}" for i in f) for f in faces]
    (folder / "textured.obj").write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def ycb_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("ycb")
    half = np.asarray(load_object("gelatin_box").mesh.extents) / 2
    _write_textured_box(root / "009_gelatin_box" / "google_16k", half)
    return root


def _textured_spec(ycb_root):
    with pytest.warns(UserWarning, match="convex hull"):
        return load_object("gelatin_box", ycb_root=ycb_root)


def test_texture_is_read_and_colours_follow_it(ycb_root):
    spec = _textured_spec(ycb_root)
    tex = spec.visual_texture
    assert tex is not None and tex.uv.shape == (24, 2) and tex.image.shape == (8, 24, 3)
    assert spec.mesh.is_watertight and len(spec.mesh.vertices) == 8     # the physics mesh is merged
    np.testing.assert_allclose(tex.vertices.mean(axis=0), 0.0, atol=1e-6)   # moved with the mesh
    s = object_samples(spec, n_surface=4000, n_interior=100)
    z = s.surface_points[:, 2]
    top, bottom = z > z.max() - 1e-4, z < z.min() + 1e-4
    colors = surface_colors(spec, s.surface_points)
    np.testing.assert_allclose(colors[top].mean(axis=0), np.array(RED) / 255, atol=0.02)
    np.testing.assert_allclose(colors[bottom].mean(axis=0), np.array(GREEN) / 255, atol=0.02)
    root = object_mjcf(spec)
    geom = root.find("geom", "visual_0")
    assert geom.material is not None and root.find("mesh", "visual_0").texcoord is not None


def test_textured_object_renders_in_colour(ycb_root):
    import gymnasium as gym
    import vihope_env  # noqa: F401

    with pytest.warns(UserWarning, match="convex hull"):
        env = gym.make("ViHOPE-InHand-v0", object_name="gelatin_box", ycb_root=str(ycb_root),
                       modalities=("rgb", "mask"))
    saturated = 0
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        for _ in range(10):
            obs, *_ = env.step(np.zeros(env.action_space.shape, np.float32))
        px = obs["rgb"][obs["mask"] > 0].astype(int)
        saturated += int(((px.max(axis=1) - px.min(axis=1)) > 60).sum())   # red or green, not grey
    env.close()
    assert saturated > 20


def test_unreadable_texture_falls_back_to_grey(tmp_path):
    folder = tmp_path / "009_gelatin_box" / "google_16k"
    _write_textured_box(folder, np.asarray(load_object("gelatin_box").mesh.extents) / 2)
    (folder / "texture_map.png").write_bytes(b"\x89PNG")
    with pytest.warns(UserWarning) as record:
        spec = load_object("gelatin_box", ycb_root=tmp_path)
    assert any("could not be read" in str(w.message) for w in record)
    assert spec.visual_texture is None and spec.texture_path == str(folder / "texture_map.png")
