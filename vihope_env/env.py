"""``ViHOPE-InHand-v0``: a tactile four-fingered hand holding an object in front of an RGB-D camera.

Example:
    >>> import gymnasium as gym, vihope_env
    >>> env = gym.make("ViHOPE-InHand-v0", object_name="mustard_bottle")
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample() * 0)
"""

from __future__ import annotations

import copy
import warnings
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

import mujoco

from vihope.geometry import quat_from_rotvec, quat_multiply, quat_normalize
from vihope_env.camera import (CameraConfig, CameraRenderer, corrupt_depth, corrupt_mask, intrinsics_from_fovy,
                               mujoco_to_opencv_camera)
from vihope_env.config import EnvConfig
from vihope_env.hand.constants import PAD_HALF_SIZES, PAD_NAMES
from vihope_env.objects.samples import object_samples
from vihope_env.objects.spec import ObjectSpec, load_object
from vihope_env.objects.ycb_catalog import default_object_names
from vihope_env.observations import build_observation_space, overlay_tactile
from vihope_env.scene import SceneConfig
from vihope_env.sim import InHandSim, SimConfig
from vihope_env.step_kernels import pose_in_camera
from vihope_env.tactile import TactileConfig, TactileSensor
from vihope_env.trajectory import InHandTrajectory, TrajectoryConfig

__all__ = ["InHandEnv", "N_FINGER_JOINTS", "N_WRIST_DOF"]

N_FINGER_JOINTS = 16
N_WRIST_DOF = 6


@dataclass
class _World:
    """One compiled object world: physics, renderer, tactile samples."""

    spec: ObjectSpec
    sim: InHandSim
    renderer: CameraRenderer | None
    samples: Any
    ctrl_lo: np.ndarray   # (16,) finger target limits (rad), cached from ``sim.finger_ctrl_range``
    ctrl_hi: np.ndarray


@dataclass(frozen=True)
class _CameraFrame:
    """The camera-from-world transform ``T_cam_world`` (4, 4), with the pieces
    :func:`~vihope_env.step_kernels.pose_in_camera` takes, computed once per reset (the camera is
    fixed in the world)."""

    matrix: np.ndarray   # (4, 4)
    rot: np.ndarray      # (3, 3), contiguous
    t: np.ndarray        # (3,) m
    quat: np.ndarray     # (4,) wxyz, the rotation of ``rot``

    @classmethod
    def from_matrix(cls, t_cam_world: np.ndarray) -> "_CameraFrame":
        rot = np.ascontiguousarray(t_cam_world[:3, :3])
        q = np.empty(4)
        mujoco.mju_mat2Quat(q, rot.reshape(9))
        return cls(t_cam_world, rot, np.ascontiguousarray(t_cam_world[:3, 3]), q)

    def pose(self, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """(7,) camera-frame pose (canonical unit quaternion) of a world position (3,) and quaternion (4,)."""
        return pose_in_camera(self.rot, self.t, self.quat, pos, quat)


class InHandEnv(gym.Env):
    """Gymnasium environment of in-hand visuotactile perception.

    Args:
        object_name: a default object (see ``vihope_env.objects.default_object_names()``), or None
            to let each reset's seed pick one of them.
        object_mesh: path of a user mesh (watertight) to hold instead of a default object.
        ycb_root: folder in the standard YCB layout; ``object_name`` then names a YCB object.
        render_mode: None, "rgb_array" (camera image with tactile contacts overlaid) or "human".
        modalities: observation groups (see :data:`vihope_env.config.MODALITIES`).
        tactile_resolution, tactile_threshold: shorthands for ``tactile_config``.
        image_size: ``(width, height)`` shorthand for ``camera_config``.
        mask_noise: shorthand for ``CameraConfig.mask_noise``.
        depth_noise, depth_dropout: shorthands for ``CameraConfig.depth_noise`` (axial spread at
            1 m, growing with depth squared) and ``CameraConfig.depth_dropout``; 0 = exact depth.
        trajectory: "mixed" (default), "rotate", "regrasp", "static", a TrajectoryConfig, or None
            (no scripted motion: the action is a residual about the grasp and home wrist pose).
        sim_config, scene_config, camera_config, tactile_config, env_config: full configs.

    Observation (Dict; keys depend on ``modalities``): ``rgb`` (H,W,3) uint8, ``depth`` (H,W)
    float32 m, ``mask`` (H,W) uint8, ``tactile_pressure`` (12,r,r) float32, ``tactile_points``
    (12·r·r,3) float32 camera frame (zeros where no contact), ``tactile_mask`` (12·r·r,) uint8,
    ``hand_qpos`` (16,) float32 rad, ``wrist_pose`` (7,) float32 (camera frame).
    Action: Box(-1, 1, (22,)): 16 finger-target residuals then 6 wrist residuals (translation,
    rotation vector), scaled by ``EnvConfig``; zero follows the scripted trajectory exactly.
    Info: ``object_pose`` (7,) T_cam_obj, ``object_name``, ``intrinsics`` (3,3), ``occlusion``,
    ``n_tactile_contacts``, ``symmetry`` (dict), ``reward_terms``.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 25}

    def __init__(self, object_name: str | None = "mustard_bottle", *, object_mesh: str | None = None,
                 ycb_root: str | None = None, render_mode: str | None = None,
                 modalities: tuple[str, ...] | None = None, tactile_resolution: int | None = None,
                 tactile_threshold: float | None = None, image_size: tuple[int, int] | None = None,
                 mask_noise: float | None = None, depth_noise: float | None = None,
                 depth_dropout: float | None = None, trajectory: str | TrajectoryConfig | None = "mixed",
                 sim_config: SimConfig | None = None, scene_config: SceneConfig | None = None,
                 camera_config: CameraConfig | None = None, tactile_config: TactileConfig | None = None,
                 env_config: EnvConfig | None = None) -> None:
        self._init_kwargs = dict(object_name=object_name, object_mesh=object_mesh, ycb_root=ycb_root,
                                 render_mode=render_mode, modalities=modalities,
                                 tactile_resolution=tactile_resolution, tactile_threshold=tactile_threshold,
                                 image_size=image_size, mask_noise=mask_noise, depth_noise=depth_noise,
                                 depth_dropout=depth_dropout, trajectory=trajectory,
                                 sim_config=sim_config, scene_config=scene_config,
                                 camera_config=camera_config, tactile_config=tactile_config,
                                 env_config=env_config)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, "
                             f"got {render_mode!r}")
        if render_mode == "human":
            import os
            if not os.environ.get("DISPLAY"):
                raise RuntimeError("render_mode='human' needs a display, but DISPLAY is not set; "
                                   "use render_mode='rgb_array' on a headless machine")
        self.render_mode = render_mode
        env_config = env_config or EnvConfig()
        if modalities is not None:
            env_config = EnvConfig(**{**env_config.__dict__, "modalities": tuple(modalities)})
        self.env_config = env_config
        tc = tactile_config or TactileConfig()
        if tactile_resolution is not None or tactile_threshold is not None:
            tc = TactileConfig(**{**tc.__dict__,
                                  **({"resolution": tactile_resolution} if tactile_resolution is not None else {}),
                                  **({"threshold": tactile_threshold} if tactile_threshold is not None else {})})
        self.tactile_config = tc
        cc = camera_config or CameraConfig()
        shorthands = {k: v for k, v in (("mask_noise", mask_noise), ("depth_noise", depth_noise),
                                        ("depth_dropout", depth_dropout)) if v is not None}
        if image_size is not None or shorthands:
            w, h = image_size if image_size is not None else (cc.width, cc.height)
            cc = CameraConfig(**{**cc.__dict__, "width": int(w), "height": int(h), **shorthands})
        self.camera_config = cc
        self.sim_config = sim_config or SimConfig()
        self.scene_config = scene_config or SceneConfig()
        self.trajectory_config = self._parse_trajectory(trajectory)
        self._object_choices = self._resolve_object_choices(object_name, object_mesh, ycb_root)
        self._object_source = dict(object_mesh=object_mesh, ycb_root=ycb_root)
        self._worlds: dict[str, _World] = {}
        self._tactile = TactileSensor(tc, np.asarray(PAD_HALF_SIZES, dtype=np.float64))
        self.observation_space = build_observation_space(env_config, cc, tc.resolution, len(PAD_NAMES))
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(N_FINGER_JOINTS + N_WRIST_DOF,), dtype=np.float32)
        self._world: _World | None = None
        self._trajectory: InHandTrajectory | None = None
        self._step_index = 0
        self._last_obs: dict[str, np.ndarray] | None = None
        self._last_info: dict[str, Any] = {}
        self._last_tactile = None
        self._world_for(self._object_choices[0])  # fail fast on a bad object/mesh

    # ----- construction helpers -------------------------------------------------------------
    @staticmethod
    def _parse_trajectory(trajectory: str | TrajectoryConfig | None) -> TrajectoryConfig | None:
        if trajectory is None or isinstance(trajectory, TrajectoryConfig):
            return trajectory
        if isinstance(trajectory, str):
            return TrajectoryConfig(kind=trajectory)
        raise ValueError(f"trajectory must be a kind name, a TrajectoryConfig or None, got {trajectory!r}")

    @staticmethod
    def _resolve_object_choices(object_name, object_mesh, ycb_root) -> tuple[str, ...]:
        if object_mesh is not None:
            return (str(object_mesh),)
        if object_name is None:
            return default_object_names()
        if ycb_root is None and object_name not in default_object_names():
            raise ValueError(f"unknown object_name {object_name!r}; available: "
                             f"{', '.join(default_object_names())} (or pass object_mesh= / ycb_root=)")
        return (object_name,)

    def _world_for(self, key: str) -> _World:
        if key in self._worlds:
            return self._worlds[key]
        if self._object_source["object_mesh"] is not None:
            spec = load_object(mesh_path=key)
        elif self._object_source["ycb_root"] is not None:
            spec = load_object(key, ycb_root=self._object_source["ycb_root"])
        else:
            spec = load_object(key)
        sim = InHandSim(spec, self.sim_config, self.scene_config)
        need_render = self.env_config.uses_camera or self.env_config.occlusion_enabled \
            or self.render_mode is not None
        renderer = CameraRenderer(sim.model, sim.camera_id, sim.object_geom_ids, sim.hand_geom_ids,
                                  self.camera_config, shadows=self.scene_config.shadows) if need_render else None
        limits = sim.finger_ctrl_range
        world = _World(spec, sim, renderer, object_samples(spec), limits[:, 0].copy(), limits[:, 1].copy())
        self._tactile.prepare(world.samples)   # the filled lookup grid, from the disk cache after the first time
        self._worlds[key] = world
        return world

    # ----- Gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        key = self._object_choices[int(rng.integers(len(self._object_choices)))] \
            if len(self._object_choices) > 1 else self._object_choices[0]
        self._world = self._world_for(key)
        sim = self._world.sim
        sim.reset(rng)
        if self.trajectory_config is not None:
            self._trajectory = InHandTrajectory.sample(rng, self.trajectory_config, sim.home_wrist_pose,
                                                       sim.grasp_targets, sim.finger_ctrl_range)
        else:
            self._trajectory = None
        self._step_index = 0
        self._camera_frame = _CameraFrame.from_matrix(np.linalg.inv(self.camera_pose_world()))
        self._K = self.intrinsics()
        obs, info = self._observe(rng)
        return obs, info

    def step(self, action):
        if self._world is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError("action contains NaN or inf; expected finite values in [-1, 1]")
        a = np.minimum(np.maximum(a, -1.0), 1.0)   # = np.clip for finite values, without its overhead
        world = self._world
        sim = world.sim
        fingers, wrist = self._scripted_targets(self._step_index)
        cfg = self.env_config
        fingers = np.minimum(np.maximum(fingers + cfg.finger_action_scale * a[:N_FINGER_JOINTS], world.ctrl_lo),
                             world.ctrl_hi)
        wrist = np.array(wrist, dtype=np.float64)
        wrist[:3] += cfg.wrist_translation_scale * a[N_FINGER_JOINTS:N_FINGER_JOINTS + 3]
        if a[-3:].any():
            wrist[3:] = quat_normalize(quat_multiply(quat_from_rotvec(cfg.wrist_rotation_scale * a[-3:]),
                                                     wrist[3:]))
        sim.set_targets(fingers, wrist)
        bad_before = sim.bad_state_warnings()
        sim.step()
        self._step_index += 1
        # MuJoCo resets the state itself on a NaN/inf (and counts a warning): catch both cases.
        if sim.bad_state_warnings() > bad_before or sim.is_unstable():
            warnings.warn("physics became unstable (NaN or runaway state); ending the episode",
                          RuntimeWarning, stacklevel=2)
            info = dict(copy.deepcopy(self._last_info), unstable=True)   # a new info, sharing nothing
            obs = {k: v.copy() for k, v in (self._last_obs or {}).items()}
            return obs, 0.0, True, False, info
        obs, info = self._observe(self.np_random)
        dropped = sim.object_dropped()
        terms = {"in_hand": 0.0 if dropped else 1.0}
        info["reward_terms"] = terms
        info["dropped"] = dropped
        truncated = self._trajectory is not None and self._step_index >= self._trajectory.n_steps
        return obs, float(sum(terms.values())), bool(dropped), bool(truncated and not dropped), info

    def _scripted_targets(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        sim = self._world.sim
        if self._trajectory is None:
            return np.array(sim.grasp_targets, dtype=np.float64), np.array(sim.home_wrist_pose, dtype=np.float64)
        f, w = self._trajectory.targets(min(step, self._trajectory.n_steps - 1))
        return np.asarray(f, dtype=np.float64), np.asarray(w, dtype=np.float64)

    # ----- observations ----------------------------------------------------------------------
    def camera_pose_world(self) -> np.ndarray:
        """``T_world_cam`` (4, 4) of the main camera, OpenCV convention."""
        t = self._world.sim.camera_pose_world()
        return mujoco_to_opencv_camera(t[:3, 3], t[:3, :3])

    def _observe(self, rng: np.random.Generator) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        world = self._world
        sim, mods = world.sim, self.env_config.modalities
        cam = self._camera_frame
        pose_world = sim.object_pose_world()
        pose_cam = cam.pose(pose_world[:3], pose_world[3:])
        obs: dict[str, np.ndarray] = {}
        info: dict[str, Any] = {}
        occlusion = float("nan")
        if world.renderer is not None and (self.env_config.uses_camera or self.env_config.occlusion_enabled):
            imgs = world.renderer.render(sim.data, rgb="rgb" in mods, depth="depth" in mods,
                                         mask="mask" in mods, occlusion=self.env_config.occlusion_enabled)
            for k in ("rgb", "depth", "mask"):
                if k in imgs:
                    obs[k] = imgs[k]
            cc = self.camera_config
            if "mask" in obs and cc.mask_noise > 0:
                obs["mask"] = corrupt_mask(obs["mask"], rng, cc.mask_noise, cc.mask_noise_pixels)
            if "depth" in obs and (cc.depth_noise > 0 or cc.depth_dropout > 0):   # mask, occlusion: exact depth
                obs["depth"] = corrupt_depth(obs["depth"], rng, cc.depth_noise, cc.depth_dropout)
            occlusion = float(imgs.get("occlusion", float("nan")))
        data = sim.data
        reading = self._tactile.measure_sites(data.site_xpos, data.site_xmat, sim.pad_site_ids, pose_world,
                                              world.samples, world.spec.radius,
                                              cam.matrix if "tactile" in mods else None)
        self._last_tactile = reading
        if "tactile" in mods:   # fresh arrays of this reading: float32 pressures, camera-frame points
            obs["tactile_pressure"] = reading.pressure
            obs["tactile_points"] = reading.points_camera
            obs["tactile_mask"] = reading.contact_mask.astype(np.uint8)
        if "proprio" in mods:
            obs["hand_qpos"] = np.asarray(sim.hand_qpos(), dtype=np.float32)
            palm = sim.palm_body_id
            obs["wrist_pose"] = cam.pose(data.xpos[palm], data.xquat[palm]).astype(np.float32)
        info.update(object_pose=pose_cam, object_name=world.spec.name, intrinsics=self._K.copy(),
                    occlusion=occlusion, n_tactile_contacts=int(reading.n_contacts),
                    symmetry=world.spec.symmetry.to_dict(), step=self._step_index)
        self._last_obs, self._last_info = obs, info
        return obs, info

    def intrinsics(self) -> np.ndarray:
        """``K`` (3, 3) of the main camera (OpenCV convention)."""
        sim = (self._world or self._worlds[self._object_choices[0]]).sim
        return intrinsics_from_fovy(float(sim.model.cam_fovy[sim.camera_id]),
                                    self.camera_config.width, self.camera_config.height)

    @property
    def sim(self) -> InHandSim:
        """The physics of the current episode's object (after reset)."""
        if self._world is None:
            raise RuntimeError("call reset() first")
        return self._world.sim

    @property
    def camera(self) -> CameraRenderer | None:
        """The current episode's camera renderer (after reset; None when nothing is rendered)."""
        if self._world is None:
            raise RuntimeError("call reset() first")
        return self._world.renderer

    @property
    def object_spec(self) -> ObjectSpec:
        """The object of the current episode (after reset)."""
        if self._world is None:
            raise RuntimeError("call reset() first")
        return self._world.spec

    def render(self):
        if self.render_mode is None or self._world is None:
            return None
        last = self._last_obs or {}
        rgb = last.get("rgb")
        if rgb is None:
            rgb = self._world.renderer.render(self._world.sim.data, rgb=True, depth=False, mask=False,
                                              occlusion=False)["rgb"]
        frame = overlay_tactile(rgb, self._last_obs.get("tactile_points") if self._last_obs else None,
                                self._last_obs.get("tactile_mask") if self._last_obs else None, self.intrinsics())
        if self.render_mode == "human":  # pragma: no cover - needs a display
            raise RuntimeError("render_mode='human' is not supported by this build; use 'rgb_array'")
        return frame

    def close(self) -> None:
        for w in self._worlds.values():
            if w.renderer is not None:
                w.renderer.close()
        self._worlds.clear()
        self._world = None

    # ----- pickling: rebuild from the constructor arguments and restore the physics state ------
    def __getstate__(self) -> dict[str, Any]:
        state: dict[str, Any] = {"kwargs": self._init_kwargs, "rng": None, "episode": None}
        if self._np_random is not None:
            state["rng"] = self._np_random.bit_generator.state
        if self._world is not None:
            key = next(k for k, w in self._worlds.items() if w is self._world)
            state["episode"] = dict(key=key, sim=self._world.sim.get_state(), step=self._step_index,
                                    trajectory=self._trajectory, last=(self._last_obs, self._last_info))
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(**state["kwargs"])
        ep = state["episode"]
        if ep is not None:
            self._world = self._world_for(ep["key"])
            self._world.sim.set_state(ep["sim"])
            self._step_index = ep["step"]
            self._trajectory = ep["trajectory"]
            self._camera_frame = _CameraFrame.from_matrix(np.linalg.inv(self.camera_pose_world()))
            self._K = self.intrinsics()
            # Rebuild the tactile reading; its sensor-noise draws come from a throwaway generator,
            # and the original's last observation is restored as it was.
            self._observe(np.random.default_rng(0))
            if "last" in ep:
                self._last_obs, self._last_info = ep["last"]
        if state["rng"] is not None:   # last: nothing above may advance the episode's stream
            self._np_random = np.random.Generator(np.random.PCG64())
            self._np_random.bit_generator.state = state["rng"]
