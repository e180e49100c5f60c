"""Camera conventions: intrinsics, MuJoCo->OpenCV conversion, projection of a known point."""

import mujoco
import numpy as np
import pytest

from vihope.geometry import backproject_depth, project_points
from vihope_env.camera import CameraConfig, CameraRenderer, intrinsics_from_fovy, mujoco_to_opencv_camera

XML = """
<mujoco>
  <visual><global offwidth="160" offheight="120"/></visual>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1"/>
    <camera name="cam" pos="0.05 -0.6 0.1" xyaxes="1 0 0 0 0.2 1" fovy="50"/>
    <geom name="ball" type="sphere" size="0.01" pos="{x} {y} {z}" rgba="1 0 0 1"/>
    <geom name="wall" type="box" size="0.05 0.005 0.05" pos="0.0 0.2 0.0" rgba="0 0 1 1"/>
  </worldbody>
</mujoco>
"""


def _model(point):
    m = mujoco.MjModel.from_xml_string(XML.format(x=point[0], y=point[1], z=point[2]))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, d


def test_intrinsics_from_fovy_centre_and_focal():
    K = intrinsics_from_fovy(90.0, 160, 120)
    assert K[0, 0] == pytest.approx(60.0)
    assert K[1, 1] == pytest.approx(60.0)
    assert K[0, 2] == pytest.approx(79.5) and K[1, 2] == pytest.approx(59.5)


def test_mujoco_to_opencv_camera_axes():
    # A MuJoCo camera at the origin with identity orientation looks down -z with y up.
    t = mujoco_to_opencv_camera(np.zeros(3), np.eye(3))
    assert np.allclose(t[:3, 2], [0, 0, -1])   # OpenCV z (forward) = MuJoCo -z
    assert np.allclose(t[:3, 1], [0, -1, 0])   # OpenCV y (down) = MuJoCo -y


@pytest.mark.parametrize("point", [(0.0, 0.0, 0.0), (0.06, 0.05, -0.04), (-0.08, -0.1, 0.05)])
def test_known_point_projects_to_its_pixel(point):
    m, d = _model(point)
    cam = m.camera("cam").id
    ball = m.geom("ball").id
    r = CameraRenderer(m, cam, np.array([ball]), np.array([], dtype=int), CameraConfig(width=160, height=120))
    out = r.render(d, rgb=False, depth=True, mask=True, occlusion=False)
    t_world_cam = mujoco_to_opencv_camera(d.cam_xpos[cam], d.cam_xmat[cam])
    p_cam = np.linalg.inv(t_world_cam) @ np.array([*point, 1.0])
    assert p_cam[2] > 0, "the point must be in front of the camera"
    uv = project_points(p_cam[None, :3], r.K)[0]
    v, u = np.nonzero(out["mask"])
    assert len(u) > 5
    # The centroid of a small sphere's pixels is its centre's projection (to within half a pixel).
    assert abs(u.mean() - uv[0]) < 0.5 and abs(v.mean() - uv[1]) < 0.5
    # Depth back-projected through K lands on the sphere's surface (radius 1 cm) within 2 mm.
    pts = backproject_depth(out["depth"], r.K, out["mask"])
    dist = np.linalg.norm(pts - p_cam[:3], axis=1)
    assert np.all(np.abs(dist - 0.01) < 0.002)
    r.close()


def test_camera_config_validation():
    with pytest.raises(ValueError, match="width"):
        CameraConfig(width=0)
    with pytest.raises(ValueError, match="mask_noise"):
        CameraConfig(mask_noise=2.0)
    with pytest.raises(ValueError, match="depth_noise must be a spread"):
        CameraConfig(depth_noise=-0.001)
    with pytest.raises(ValueError, match="depth_noise"):
        CameraConfig(depth_noise=float("nan"))
    with pytest.raises(ValueError, match="depth_dropout must be a share"):
        CameraConfig(depth_dropout=1.0)


def test_depth_noise_grows_with_depth_squared_and_dropout_removes_returns():
    from vihope_env.camera import corrupt_depth

    depth = np.zeros((200, 400), np.float32)
    depth[:, :200], depth[:, 200:300] = 0.5, 1.0          # a quarter of the image has no return
    out = corrupt_depth(depth, np.random.default_rng(0), noise=0.002, dropout=0.0)
    assert out.dtype == np.float32 and np.all(out[:, 300:] == 0) and np.all(out[:, :300] > 0)
    assert np.std(out[:, :200] - 0.5) == pytest.approx(0.002 * 0.25, rel=0.03)   # 0.5 mm at 0.5 m
    assert np.std(out[:, 200:300] - 1.0) == pytest.approx(0.002, rel=0.03)       # 2 mm at 1 m
    assert abs(float(np.mean(out[:, :200] - 0.5))) < 2e-5                          # unbiased
    dropped = corrupt_depth(depth, np.random.default_rng(1), noise=0.0, dropout=0.1)
    lost = (dropped == 0) & (depth > 0)
    assert lost.sum() / (depth > 0).sum() == pytest.approx(0.1, abs=0.01)
    np.testing.assert_array_equal(dropped[~lost], depth[~lost])                     # the rest untouched
    np.testing.assert_array_equal(corrupt_depth(depth, np.random.default_rng(2), 0.002, 0.02),
                                  corrupt_depth(depth, np.random.default_rng(2), 0.002, 0.02))


def _reference_object_pixels(idcolor: np.ndarray, scn: mujoco.MjvScene, is_object: np.ndarray) -> np.ndarray:
    """The straightforward decode: segid = r + 256 g + 65536 b - 1, looked up per scene geom."""
    img = idcolor.astype(np.int64)
    segid = img[..., 0] + img[..., 1] * 256 + img[..., 2] * 65536 - 1
    lut = np.zeros(scn.ngeom + 1, dtype=bool)
    for i in range(scn.ngeom):
        g = scn.geoms[i]
        if g.objtype == int(mujoco.mjtObj.mjOBJ_GEOM) and 0 <= g.segid < scn.ngeom:
            lut[g.segid] = is_object[g.objid]
    return lut[np.clip(segid, -1, scn.ngeom - 1)]


@pytest.mark.parametrize("objects", [("ball",), ("ball", "wall"), ("ball", "ball2")])
def test_object_pixels_decode_id_colours(objects):
    """The packed 24-bit decode matches the per-channel one, for real passes and arbitrary codes
    (background, every geom, codes past the last geom), with contiguous and scattered object ids."""
    xml = XML.format(x=0.05, y=0.0, z=0.1).replace(
        "</worldbody>", '<geom name="ball2" type="sphere" size="0.01" pos="-0.05 0 0.1"/></worldbody>')
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    ids = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in objects])
    r = CameraRenderer(m, 0, ids, np.array([], dtype=int), CameraConfig(width=160, height=120))
    try:
        out = r.render(d, rgb=False, depth=False, mask=True, occlusion=True)
        assert out["mask"].any() and out["occlusion"] == 0.0
        rng = np.random.default_rng(0)
        codes = rng.integers(0, r._scene.ngeom + 3, size=(120, 160))
        codes[0, 0] = 70000                                   # uses the g and b channels
        r._rgb[:] = np.stack([codes & 255, (codes >> 8) & 255, (codes >> 16) & 255], axis=-1).astype(np.uint8)
        expected = _reference_object_pixels(r._rgb[::-1], r._scene, r._is_object)
        np.testing.assert_array_equal(r._object_pixels(), expected)
        assert expected.any()
    finally:
        r.close()


@pytest.mark.parametrize("how", ["close", "drop"])
def test_freeing_one_renderer_leaves_another_intact(how):
    """Two renderers in one process (two envs, a vector env's sync copies): closing or dropping one
    must not touch the other's GL objects (it once freed them under the other's context, and the
    survivor's depth came back negative and its colours wrong)."""
    m, d = _model((0.05, 0.0, 0.1))
    ids = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ball")])
    cfg = CameraConfig(width=160, height=120)
    keep = CameraRenderer(m, 0, ids, np.array([], dtype=int), cfg)
    try:
        before = keep.render(d)
        other = CameraRenderer(m, 0, ids, np.array([], dtype=int), cfg)
        other.render(d)
        keep.render(d)                      # keep's GL context is the current one when other goes
        if how == "close":
            other.close()
        del other
        after = keep.render(d)
        assert before["depth"].min() >= 0 and before["mask"].any()
        for key in ("rgb", "depth", "mask"):
            np.testing.assert_array_equal(after[key], before[key], err_msg=key)
    finally:
        keep.close()
