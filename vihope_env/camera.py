"""The RGB-D camera: intrinsics, the MuJoCo->OpenCV frame conversion, and rendering of RGB, depth, mask.

MuJoCo cameras look down their -z axis with y up; OpenCV cameras look down +z with y down. The
conversion happens once, in :func:`mujoco_to_opencv_camera`, and everything after it is OpenCV.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from vihope_env.gl_backend import ensure_llvmpipe_threads

__all__ = [
    "CameraConfig",
    "CameraRenderer",
    "intrinsics_from_fovy",
    "mujoco_to_opencv_camera",
    "corrupt_mask",
    "corrupt_depth",
]

# Rotation taking OpenCV camera axes to MuJoCo camera axes (x same, y and z flipped).
_CV_TO_MJ = np.diag([1.0, -1.0, -1.0])

#: geom group the hand is moved into so one render can hide it (for the occlusion measure).
HAND_GEOM_GROUP = 5


@dataclass(frozen=True)
class CameraConfig:
    """Image settings of the main camera.

    Attributes:
        width, height: image size in pixels (16..1024).
        mask_noise: imitate a segmentation network: 0 = exact mask; p in (0, 1] = probability per
            frame of an erode/dilate by ``mask_noise_pixels`` and of dropping small blobs.
        mask_noise_pixels: erosion/dilation radius in pixels (>= 1).
        depth_far: depth beyond this (m) reads as 0 (no return).
        depth_noise: imitate a depth sensor: axial Gaussian noise whose standard deviation is
            ``depth_noise * z**2`` (m) at depth ``z`` (m), i.e. ``depth_noise`` is the spread at 1 m
            (structured-light and stereo sensors grow quadratically with range; about 0.002 is a
            Kinect-class sensor, 0.6-1.6 mm over this scene's 0.55-0.9 m). 0 = exact depth.
        depth_dropout: share of the pixels with a return that read 0 (no return), each independently.
    """

    width: int = 128
    height: int = 128
    mask_noise: float = 0.0
    mask_noise_pixels: int = 1
    depth_far: float = 3.0
    depth_noise: float = 0.0
    depth_dropout: float = 0.0

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or not 16 <= v <= 1024:
                raise ValueError(f"CameraConfig.{name} must be an int in [16, 1024], got {v!r}")
        if not 0.0 <= self.mask_noise <= 1.0:
            raise ValueError(f"CameraConfig.mask_noise must be in [0, 1], got {self.mask_noise}")
        if self.mask_noise_pixels < 1:
            raise ValueError(f"CameraConfig.mask_noise_pixels must be >= 1, got {self.mask_noise_pixels}")
        if self.depth_far <= 0:
            raise ValueError(f"CameraConfig.depth_far must be > 0 m, got {self.depth_far}")
        if not (isinstance(self.depth_noise, (int, float)) and math.isfinite(self.depth_noise)
                and 0.0 <= self.depth_noise <= 0.1):
            raise ValueError(f"CameraConfig.depth_noise must be a spread in [0, 0.1] m at 1 m, got "
                             f"{self.depth_noise!r}")
        if not (isinstance(self.depth_dropout, (int, float)) and 0.0 <= self.depth_dropout < 1.0):
            raise ValueError(f"CameraConfig.depth_dropout must be a share in [0, 1), got {self.depth_dropout!r}")


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """OpenCV ``K`` (3, 3) of a MuJoCo camera with vertical field of view ``fovy_deg`` and square pixels.

    The principal point is the image centre; with OpenCV's convention (centre of the top-left
    pixel at (0, 0)) that is ``((W - 1) / 2, (H - 1) / 2)``.
    """
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def mujoco_to_opencv_camera(cam_pos: np.ndarray, cam_xmat: np.ndarray) -> np.ndarray:
    """``T_world_cam`` (4, 4) in the OpenCV convention from a MuJoCo camera's world position and
    orientation matrix (``data.cam_xpos[i]``, ``data.cam_xmat[i].reshape(3, 3)``)."""
    t = np.eye(4)
    t[:3, :3] = np.asarray(cam_xmat, dtype=np.float64).reshape(3, 3) @ _CV_TO_MJ
    t[:3, 3] = cam_pos
    return t


def corrupt_mask(mask: np.ndarray, rng: np.random.Generator, prob: float, pixels: int) -> np.ndarray:
    """Imitate segmentation errors: with probability ``prob`` erode or dilate by ``pixels`` and
    with probability ``prob`` drop a random connected blob. Returns a new uint8 mask."""
    from scipy import ndimage

    out = mask.astype(bool)
    if prob <= 0 or not out.any():
        return out.astype(np.uint8)
    if rng.random() < prob:
        struct = ndimage.generate_binary_structure(2, 1)
        if rng.random() < 0.5:
            out = ndimage.binary_erosion(out, struct, iterations=pixels)
        else:
            out = ndimage.binary_dilation(out, struct, iterations=pixels)
    if rng.random() < prob:
        labels, n = ndimage.label(out)
        if n > 1:
            out[labels == rng.integers(1, n + 1)] = False
    return out.astype(np.uint8)


def corrupt_depth(depth: np.ndarray, rng: np.random.Generator, noise: float, dropout: float) -> np.ndarray:
    """Imitate a depth sensor (see :class:`CameraConfig`): axial noise of spread ``noise * z**2``
    (m) on every pixel with a return, and a share ``dropout`` of those pixels set to 0. Pixels
    without a return stay 0, and no noisy value goes below 0. Returns a new float32 image."""
    out = depth.astype(np.float32, copy=True)
    valid = out > 0
    n = int(np.count_nonzero(valid))
    if n == 0:
        return out
    z = out[valid].astype(np.float64)
    if noise > 0:
        z = np.maximum(z + rng.normal(0.0, 1.0, n) * (noise * z * z), 1e-4)
    if dropout > 0:
        z[rng.random(n) < dropout] = 0.0
    out[valid] = z.astype(np.float32)
    return out


#: geom group of collision-only geoms (invisible; never rendered).
COLLISION_GEOM_GROUP = 3


class CameraRenderer:
    """Renders RGB, depth, the object mask and the occlusion measure from one MuJoCo camera.

    Two GL passes per frame: (A) the full scene, reading RGB and depth together; (B) a segmentation
    pass with the hand hidden, reading geom ids and depth. Pass B gives the object's unoccluded
    silhouette; the visible mask is the silhouette where the full scene's depth is not in front of
    the object's (so the hand hides exactly what it covers). Occlusion = 1 - visible / silhouette.

    Args:
        model: compiled model; the hand's geoms are moved to :data:`HAND_GEOM_GROUP` here so pass B
            can hide them (groups only affect visualisation). Render quality settings of the model
            (MSAA samples, primitive tessellation) are lowered here for CPU speed.
        camera_id: id of the camera to render.
        object_geom_ids, hand_geom_ids: geoms of the object and of the hand.
        config: image settings.
        shadows: render shadows (about 20x slower on the CPU).
    """

    def __init__(self, model: mujoco.MjModel, camera_id: int, object_geom_ids: np.ndarray,
                 hand_geom_ids: np.ndarray, config: CameraConfig, shadows: bool = False) -> None:
        self.config = config
        self.camera_id = int(camera_id)
        self._model = model
        model.geom_group[np.asarray(hand_geom_ids, dtype=np.int64)] = HAND_GEOM_GROUP
        vis = model.vis
        vis.global_.offwidth = max(vis.global_.offwidth, config.width)
        vis.global_.offheight = max(vis.global_.offheight, config.height)
        vis.quality.offsamples = 0          # no MSAA: the resolve dominates small CPU renders
        vis.quality.numslices = min(vis.quality.numslices, 12)
        vis.quality.numstacks = min(vis.quality.numstacks, 8)
        ensure_llvmpipe_threads(config.width, config.height)   # small software renders: one thread is faster
        self._gl = mujoco.GLContext(config.width, config.height)
        self._gl.make_current()
        self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._reverse_z = hasattr(mujoco, "mjtDepthMap")
        if self._reverse_z:
            self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=1000)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = self.camera_id
        self._rect = mujoco.MjrRect(0, 0, config.width, config.height)
        self._opt_all = mujoco.MjvOption()
        self._opt_all.geomgroup[:] = 1
        self._opt_all.geomgroup[COLLISION_GEOM_GROUP] = 0
        self._opt_no_hand = mujoco.MjvOption()
        self._opt_no_hand.geomgroup[:] = self._opt_all.geomgroup
        self._opt_no_hand.geomgroup[HAND_GEOM_GROUP] = 0
        self.K = intrinsics_from_fovy(float(model.cam_fovy[self.camera_id]), config.width, config.height)
        self._is_object = np.zeros(model.ngeom + 1, dtype=bool)
        self._is_object[np.asarray(object_geom_ids, dtype=np.int64)] = True
        h, w = config.height, config.width
        self._rgb_bytes = np.zeros(h * w * 3 + 1, np.uint8)   # one spare byte for _object_pixels' reads
        self._rgb = self._rgb_bytes[:-1].reshape(h, w, 3)
        self._depth = np.empty((h, w), np.float32)

    def _pass(self, data: mujoco.MjData, option: mujoco.MjvOption, segment: bool) -> tuple[np.ndarray, np.ndarray]:
        """One GL pass; returns views (top row first) of the read-back buffers, valid until the next
        pass: rgb or id-colour image (H,W,3) uint8 and raw depth (H,W) float32."""
        scn = self._scene
        mujoco.mjv_updateScene(self._model, data, option, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, scn)
        scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = segment
        scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = segment
        mujoco.mjr_render(self._rect, scn, self._ctx)
        mujoco.mjr_readPixels(self._rgb, self._depth, self._rect, self._ctx)
        return self._rgb[::-1], self._depth[::-1]

    def _metric_depth(self, raw: np.ndarray) -> np.ndarray:
        """Metric depth float32 m (0 = no return) of raw depth-buffer values float32 (any shape)."""
        extent = self._model.stat.extent
        near = np.float32(self._model.vis.map.znear * extent)
        far = np.float32(self._model.vis.map.zfar * extent)
        z = raw.astype(np.float64)
        if self._reverse_z:  # MuJoCo >= 3.3 renders with reversed Z
            c = -(far + near) / (far - near)
            d = -(np.float32(2) * far * near) / (far - near)
            c = np.float32(-0.5) * c - np.float32(0.5)
            d = np.float32(-0.5) * d
            z += c
            np.divide(d, z, out=z)              # d / (z + c), in place
        else:
            z *= 1.0 - near / far
            np.subtract(1.0, z, out=z)
            np.divide(near, z, out=z)           # near / (1 - z (1 - near / far)), in place
        out = z.astype(np.float32)
        bad = ~np.isfinite(out)
        bad |= out >= self.config.depth_far
        out[bad] = 0.0
        return out

    def _object_pixels(self) -> np.ndarray:
        """(H,W) bool, top row first: pixels of the last pass's id-colour image that show an object geom."""
        # segid + 1 = r + 256 g + 65536 b (0 = background): each pixel's 3 bytes read as one
        # little-endian uint32 (the 4th byte, the next pixel's r, masked off)
        codes = np.ndarray((self._rgb.size // 3,), dtype="<u4", buffer=self._rgb_bytes, strides=(3,))
        segid = (codes & 0xFFFFFF).astype(np.int32).reshape(self._rgb.shape[:2])[::-1]
        scn = self._scene
        lut = np.zeros(scn.ngeom + 1, dtype=bool)  # entry 0: background; entry k: segid k - 1
        for i in range(scn.ngeom):
            g = scn.geoms[i]
            if g.objtype == int(mujoco.mjtObj.mjOBJ_GEOM) and 0 <= g.segid < scn.ngeom:
                lut[g.segid + 1] = self._is_object[g.objid]
        hits = np.flatnonzero(lut)
        if hits.size and hits[-1] < scn.ngeom and hits[-1] - hits[0] + 1 == hits.size:
            return (segid >= hits[0]) & (segid <= hits[-1])    # one contiguous run of object segids
        np.minimum(segid, scn.ngeom, out=segid)
        return np.take(lut, segid)

    def render(self, data: mujoco.MjData, rgb: bool = True, depth: bool = True, mask: bool = True,
               occlusion: bool = True) -> dict[str, np.ndarray | float]:
        """Render the requested images of the current state.

        Returns:
            dict with any of ``rgb`` (H,W,3) uint8, ``depth`` (H,W) float32 m (0 = no return),
            ``mask`` (H,W) uint8 0/1, ``occlusion`` float in [0, 1] (share of the hand-free
            object silhouette hidden by the hand; NaN when the object is out of view).
        """
        self._gl.make_current()
        out: dict[str, np.ndarray | float] = {}
        color, raw_all = self._pass(data, self._opt_all, segment=False)
        if rgb:
            out["rgb"] = color.copy()
        depth_all = self._metric_depth(raw_all)
        if depth:
            out["depth"] = depth_all
        if mask or occlusion:
            _, raw_obj = self._pass(data, self._opt_no_hand, segment=True)
            full = self._object_pixels()
            # Visible where nothing (the hand) is in front of the object's own surface (the object's
            # depth is only needed on its silhouette).
            visible = full.copy()
            visible[full] = (depth_all[full] >= self._metric_depth(raw_obj[full]) - 1e-4) & (depth_all[full] > 0)
            if mask:
                out["mask"] = visible.astype(np.uint8)
            if occlusion:
                n_full = int(np.count_nonzero(full))
                out["occlusion"] = float("nan") if n_full == 0 else 1.0 - np.count_nonzero(visible) / n_full
        return out

    def close(self) -> None:
        """Free the MuJoCo render context and the GL context (idempotent).

        The render context's GL objects are deleted by name in whatever GL context is current, and
        every context numbers its objects from 1: freeing it while another renderer's context is
        current would delete *that* renderer's framebuffers (its later frames came back as garbage
        depth and colour). So this renderer's own context is made current first.
        """
        if getattr(self, "_gl", None) is not None:
            self._gl.make_current()
            self._ctx.free()
            self._gl.free()
            self._gl = None

    def __del__(self) -> None:
        # An env dropped without close() must not free its GL objects under another env's context.
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown: GL may already be gone
            pass
