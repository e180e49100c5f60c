"""The world around the hand: table, background wall, two lights, the fixed camera ``"main"``,
the hand and the object (free joint); and the appearance randomisation applied at reset.

Layout (world frame, z up): the camera looks at ``SceneConfig.grasp_center`` (where the hand holds
the object at its home pose) from ``camera_distance``; the wall stands behind that point as seen
from the camera; the table top is below it. Colour and pattern of table and wall and the lights are
randomised through model fields only (``mat_rgba``, ``mat_texid``, ``mat_texrepeat``,
``light_pos/dir/diffuse``), so no re-compilation or texture upload is needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from dm_control import mjcf

from vihope.geometry import matrix_to_quat
from vihope_env.hand import constants as HC
from vihope_env.hand.hand_mjcf import HandConfig, add_hand, add_menagerie_hand
from vihope_env.objects.mjcf import object_mjcf
from vihope_env.objects.spec import ObjectSpec

__all__ = ["SceneConfig", "SceneIds", "build_scene", "home_wrist_pose", "camera_frame", "randomize_appearance",
           "appearance_fields", "set_appearance_fields", "OBJECT_BODY", "CAMERA_NAME", "TABLE_GEOM", "WALL_GEOM",
           "LIGHT_NAMES", "PATTERN_NAMES"]

CAMERA_NAME = "main"
OBJECT_BODY = "object/object"  # compiled name of the object's body (its free joint is on the parent frame)
TABLE_GEOM = "table"
WALL_GEOM = "wall"
LIGHT_NAMES = ("key_light", "fill_light")
PATTERN_NAMES = ("plain", "checker", "gradient", "dots", "grid")
# Convex hulls of the object's collision parts are capped at this many vertices: the narrow phase
# (GJK over hull vertices) dominates the step time; 32 vertices keep a 66 mm can within 0.7 mm.
MAX_HULL_VERTICES = 32
OBJECT_CONTYPE, OBJECT_CONAFFINITY = 1, 1 | 2  # collides with the hand (bit 2) and the table/wall (bit 1)


def _check(name: str, value: float, lo: float, hi: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"SceneConfig.{name} must be in [{lo}, {hi}], got {value!r}")


@dataclass(frozen=True)
class SceneConfig:
    """Scene layout and appearance randomisation (image size lives in the camera config).

    Attributes:
        grasp_center: (3,) world point (m) where the held object is at the home wrist pose; the
            camera looks at it.
        camera_distance: camera to ``grasp_center`` (m).
        camera_fovy_deg: vertical field of view (deg).
        camera_azimuth_deg: direction the camera looks, about world z (0: looking along +y).
        camera_elevation_deg: camera height angle above ``grasp_center`` (deg, > 0 looks down).
        hand_home_yaw_deg: home palm normal about world z relative to the camera (0: palm toward it).
        hand_home_pitch_deg: home palm tilt upward (deg); gravity then presses the object into the palm.
        table_height: table top z (m), below ``grasp_center``.
        wall_distance: wall behind ``grasp_center`` along the camera's horizontal view direction (m).
        shadows: lights cast shadows (about 20x render time on the CPU).
        randomize_background: randomise table/wall colour, pattern and pattern scale at reset.
        randomize_lighting: randomise light positions, directions and intensity at reset.
    """

    grasp_center: tuple[float, float, float] = (0.0, 0.0, 0.30)
    camera_distance: float = 0.45
    camera_fovy_deg: float = 38.0
    camera_azimuth_deg: float = 0.0
    camera_elevation_deg: float = 15.0
    hand_home_yaw_deg: float = 0.0
    hand_home_pitch_deg: float = 25.0
    table_height: float = 0.05
    wall_distance: float = 0.45
    shadows: bool = False
    randomize_background: bool = True
    randomize_lighting: bool = True

    def __post_init__(self) -> None:
        gc = tuple(self.grasp_center)
        if len(gc) != 3 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in gc):
            raise ValueError(f"SceneConfig.grasp_center must be 3 finite numbers (m), got {self.grasp_center!r}")
        _check("camera_distance", self.camera_distance, 0.15, 3.0)
        _check("camera_fovy_deg", self.camera_fovy_deg, 5.0, 120.0)
        _check("camera_azimuth_deg", self.camera_azimuth_deg, -180.0, 180.0)
        _check("camera_elevation_deg", self.camera_elevation_deg, -80.0, 80.0)
        _check("hand_home_yaw_deg", self.hand_home_yaw_deg, -180.0, 180.0)
        _check("hand_home_pitch_deg", self.hand_home_pitch_deg, -90.0, 90.0)
        _check("wall_distance", self.wall_distance, 0.2, 5.0)
        if not (isinstance(self.table_height, (int, float)) and self.table_height < gc[2] - 0.1):
            raise ValueError(f"SceneConfig.table_height must be at least 0.1 m below grasp_center z = {gc[2]}, "
                             f"got {self.table_height!r}")
        for name in ("shadows", "randomize_background", "randomize_lighting"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"SceneConfig.{name} must be a bool, got {getattr(self, name)!r}")


def _rot_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])


def camera_frame(config: SceneConfig) -> tuple[np.ndarray, np.ndarray]:
    """World position (3,) and MuJoCo camera axes (3, 3) (columns x right, y up, z back) of "main"."""
    az, el = math.radians(config.camera_azimuth_deg), math.radians(config.camera_elevation_deg)
    forward = np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), -math.sin(el)])
    pos = np.asarray(config.grasp_center, float) - config.camera_distance * forward
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return pos, np.stack([right, up, -forward], axis=1)


def home_wrist_pose(config: SceneConfig) -> np.ndarray:
    """(7,) world pose of the palm frame at home: palm toward the camera (turned by
    ``hand_home_yaw_deg``), fingers up, tilted up by ``hand_home_pitch_deg``; the palm's
    ``GRASP_CENTER_IN_PALM`` lands on ``grasp_center``."""
    az, p = math.radians(config.camera_azimuth_deg), math.radians(config.hand_home_pitch_deg)
    toward_cam = -np.array([math.sin(az), math.cos(az), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    x = math.cos(p) * toward_cam + math.sin(p) * up  # palm normal
    z = -math.sin(p) * toward_cam + math.cos(p) * up  # fingers
    r = _rot_z(config.hand_home_yaw_deg) @ np.stack([x, np.cross(z, x), z], axis=1)
    pos = np.asarray(config.grasp_center, float) - r @ HC.GRASP_CENTER_IN_PALM
    return np.concatenate([pos, matrix_to_quat(r)])


def _add_environment(root: mjcf.RootElement, config: SceneConfig) -> None:
    """Table, wall, pattern textures + materials, lights and the camera."""
    white, grey = (1.0, 1.0, 1.0), (0.55, 0.55, 0.55)
    textures = [
        root.asset.add("texture", name="pattern_plain", type="2d", builtin="flat", rgb1=white, width=8, height=8),
        root.asset.add("texture", name="pattern_checker", type="2d", builtin="checker", rgb1=white, rgb2=grey,
                       width=64, height=64),
        root.asset.add("texture", name="pattern_gradient", type="2d", builtin="gradient", rgb1=white, rgb2=grey,
                       width=64, height=64),
        root.asset.add("texture", name="pattern_dots", type="2d", builtin="flat", rgb1=white, mark="random",
                       random=0.15, markrgb=grey, width=64, height=64),
        root.asset.add("texture", name="pattern_grid", type="2d", builtin="flat", rgb1=white, mark="edge",
                       markrgb=grey, width=64, height=64),
    ]
    table_mat = root.asset.add("material", name="table_mat", texture=textures[1], texrepeat=(4, 4),
                               texuniform=True, rgba=(0.6, 0.5, 0.4, 1.0))
    wall_mat = root.asset.add("material", name="wall_mat", texture=textures[0], texrepeat=(3, 3),
                              texuniform=True, rgba=(0.7, 0.72, 0.75, 1.0))
    gc = np.asarray(config.grasp_center, float)
    az = math.radians(config.camera_azimuth_deg)
    forward_h = np.array([math.sin(az), math.cos(az), 0.0])
    root.worldbody.add("geom", name=TABLE_GEOM, type="box", size=(0.8, 0.8, 0.02), material=table_mat,
                       pos=(gc[0], gc[1], config.table_height - 0.02), contype=1, conaffinity=1)
    wall_pos = gc + config.wall_distance * forward_h
    wall_pos[2] = config.table_height + 0.6
    wall_quat = matrix_to_quat(np.stack([np.cross(forward_h, [0, 0, 1]), [0.0, 0.0, 1.0], -forward_h], axis=1))
    root.worldbody.add("geom", name=WALL_GEOM, type="box", size=(1.0, 0.65, 0.01), material=wall_mat,
                       pos=wall_pos, quat=wall_quat, contype=1, conaffinity=1)
    cam_pos, cam_axes = camera_frame(config)
    for name, offset in zip(LIGHT_NAMES, ((-0.4, -0.5, 0.6), (0.5, -0.3, 0.3))):
        pos = gc + _rot_z(config.camera_azimuth_deg) @ np.asarray(offset)
        d = gc - pos
        root.worldbody.add("light", name=name, pos=pos, dir=d / np.linalg.norm(d), directional=False,
                           castshadow=config.shadows, diffuse=(0.6, 0.6, 0.6), specular=(0.2, 0.2, 0.2),
                           cutoff=60, attenuation=(1, 0, 0))
    root.worldbody.add("camera", name=CAMERA_NAME, pos=cam_pos, fovy=config.camera_fovy_deg, mode="fixed",
                       xyaxes=np.concatenate([cam_axes[:, 0], cam_axes[:, 1]]))
    root.visual.headlight.set_attributes(ambient=(0.25, 0.25, 0.25), diffuse=(0.2, 0.2, 0.2),
                                         specular=(0.0, 0.0, 0.0))


def _add_object(root: mjcf.RootElement, obj: ObjectSpec, hand_config: HandConfig) -> None:
    obj_root = object_mjcf(obj, friction=(hand_config.friction, hand_config.torsional_friction, 1e-4))
    collision = obj_root.find("default", "collision")
    collision.geom.contype, collision.geom.conaffinity = OBJECT_CONTYPE, OBJECT_CONAFFINITY
    collision.geom.solimp = hand_config.solimp  # hard contacts on both sides: no creep out of the grasp
    for mesh in obj_root.asset.find_all("mesh"):
        if mesh.name.startswith("collision"):
            mesh.maxhullvert = MAX_HULL_VERTICES
    frame = root.attach(obj_root)
    frame.add("freejoint", name="object_root")


def build_scene(obj: ObjectSpec, hand_config: HandConfig = HandConfig(), scene_config: SceneConfig = SceneConfig(),
                menagerie_path: str | None = None) -> mjcf.RootElement:
    """The full scene as a dm_control ``mjcf.RootElement`` (compile it once).

    Args:
        obj: the object; its body is ``OBJECT_BODY``, fixed in an attachment frame with the free joint.
        hand_config: hand physics (gains, force limit, friction).
        scene_config: layout and appearance.
        menagerie_path: optional root of a local mujoco_menagerie checkout; uses its Allegro hand.
    """
    root = mjcf.RootElement(model="vihope_scene")
    root.compiler.set_attributes(angle="radian", autolimits=True)
    root.visual.quality.shadowsize = 1024 if scene_config.shadows else 0
    _add_environment(root, scene_config)
    home = home_wrist_pose(scene_config)
    if menagerie_path is None:
        add_hand(root, hand_config, home)
    else:
        add_menagerie_hand(root, menagerie_path, hand_config, home)
    _add_object(root, obj, hand_config)
    return root


@dataclass(frozen=True)
class SceneIds:
    """MuJoCo ids of the randomised scene elements (cached once after compiling)."""

    table_mat: int
    wall_mat: int
    pattern_tex: np.ndarray  # (5,) texture ids, PATTERN_NAMES order
    lights: np.ndarray  # (2,) light ids
    light_pos0: np.ndarray  # (2, 3) compiled positions
    target: np.ndarray  # (3,) point the lights aim at

    @staticmethod
    def from_model(model: mujoco.MjModel, config: SceneConfig) -> "SceneIds":
        def idx(kind: mujoco.mjtObj, name: str) -> int:
            i = mujoco.mj_name2id(model, kind, name)
            if i < 0:
                raise ValueError(f"scene element {name!r} not found in the model; was it built by build_scene?")
            return i
        lights = np.array([idx(mujoco.mjtObj.mjOBJ_LIGHT, n) for n in LIGHT_NAMES])
        return SceneIds(
            table_mat=idx(mujoco.mjtObj.mjOBJ_MATERIAL, "table_mat"),
            wall_mat=idx(mujoco.mjtObj.mjOBJ_MATERIAL, "wall_mat"),
            pattern_tex=np.array([idx(mujoco.mjtObj.mjOBJ_TEXTURE, f"pattern_{n}") for n in PATTERN_NAMES]),
            lights=lights, light_pos0=model.light_pos[lights].copy(),
            target=np.asarray(config.grasp_center, float))


def randomize_appearance(model: mujoco.MjModel, ids: SceneIds, config: SceneConfig,
                         rng: np.random.Generator) -> None:
    """Draw table/wall colour, pattern and scale, and light placement/intensity, into ``model``.

    Always draws the same number of variates (whatever the flags), so the rest of the episode's
    random stream does not depend on them.
    """
    rgb = rng.uniform(0.1, 1.0, size=(2, 3))
    pattern = rng.integers(len(PATTERN_NAMES), size=2)
    repeat = rng.uniform(1.0, 8.0, size=(2, 2))
    light_shift = rng.uniform(-0.25, 0.25, size=(2, 3))
    aim_shift = rng.uniform(-0.05, 0.05, size=(2, 3))
    intensity = rng.uniform(0.25, 0.85, size=(2, 1)) * rng.uniform(0.85, 1.0, size=(2, 3))
    rgb_role = int(mujoco.mjtTextureRole.mjTEXROLE_RGB)
    if config.randomize_background:
        for k, mat in enumerate((ids.table_mat, ids.wall_mat)):
            model.mat_rgba[mat, :3] = rgb[k]
            model.mat_texid[mat, rgb_role] = ids.pattern_tex[pattern[k]]
            model.mat_texrepeat[mat] = repeat[k]
    if config.randomize_lighting:
        pos = ids.light_pos0 + light_shift
        d = ids.target + aim_shift - pos
        model.light_pos[ids.lights] = pos
        model.light_dir[ids.lights] = d / np.linalg.norm(d, axis=1, keepdims=True)
        model.light_diffuse[ids.lights] = intensity


def appearance_fields(model: mujoco.MjModel, ids: SceneIds) -> dict[str, np.ndarray]:
    """Copies of the randomised model fields (for saving a state)."""
    mats = [ids.table_mat, ids.wall_mat]
    return {"mat_rgba": model.mat_rgba[mats].copy(), "mat_texid": model.mat_texid[mats].copy(),
            "mat_texrepeat": model.mat_texrepeat[mats].copy(), "light_pos": model.light_pos[ids.lights].copy(),
            "light_dir": model.light_dir[ids.lights].copy(),
            "light_diffuse": model.light_diffuse[ids.lights].copy()}


def set_appearance_fields(model: mujoco.MjModel, ids: SceneIds, fields: dict[str, np.ndarray]) -> None:
    """Inverse of :func:`appearance_fields`."""
    mats = [ids.table_mat, ids.wall_mat]
    model.mat_rgba[mats] = fields["mat_rgba"]
    model.mat_texid[mats] = fields["mat_texid"]
    model.mat_texrepeat[mats] = fields["mat_texrepeat"]
    model.light_pos[ids.lights] = fields["light_pos"]
    model.light_dir[ids.lights] = fields["light_dir"]
    model.light_diffuse[ids.lights] = fields["light_diffuse"]

