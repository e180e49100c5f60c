"""``ViHOPEObservation``: add a pose estimate (and shape) to the observation, optionally filtered.

Example:
    >>> import gymnasium as gym, vihope_env
    >>> from vihope_env.wrappers import ViHOPEObservation
    >>> env = ViHOPEObservation(gym.make("ViHOPE-InHand-v0"), filter=True)
    >>> obs, info = env.reset(seed=0)
    >>> obs["pose_estimate"].shape, info["estimate_latency_ms"] >= 0
    ((7,), True)
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

from vihope.filter import PoseFilter, PoseFilterConfig, load_filter_config
from vihope.frame import PoseEstimate
from vihope.resources import resource_path
from vihope.symmetry import Symmetry
from vihope_env.frames import frame_from_obs

__all__ = ["ViHOPEObservation", "OUTPUTS"]

#: What the wrapper can add besides ``pose_estimate`` / ``pose_valid``.
OUTPUTS = ("pose", "shape_latent", "completed_voxels")
_REQUIRED_KEYS = ("rgb", "depth", "mask")
#: The shipped ViHOPE's filter parameters, under ``assets/`` (``vihope-bench tune-filter --method ViHOPE``).
SHIPPED_VIHOPE_FILTER = "filter/pose_filter_vihope.json"


class ViHOPEObservation(gym.ObservationWrapper):
    """Adds the estimator's answer to each observation.

    Args:
        env: an env with ``rgb``, ``depth``, ``mask`` (and ideally tactile) observations and the
            ``ViHOPE-InHand-v0`` info keys.
        estimator: anything with ``estimate(frame) -> PoseEstimate``; None loads the shipped ViHOPE
            checkpoint (decoding voxels only when ``outputs`` asks for ``completed_voxels``).
            Estimators with ``uses_ground_truth`` (the oracle) get the true pose first.
        filter: True = a :class:`vihope.filter.PoseFilter` (symmetry from the episode's object)
            with, for the shipped ViHOPE (``estimator=None``), the parameters tuned for it on
            validation (``assets/filter/pose_filter_vihope.json``) and otherwise PoseFilterConfig's
            defaults; a PoseFilterConfig to choose its parameters; or False for raw estimates.
        outputs: subset of :data:`OUTPUTS`; "pose" is always on.

    Added observation keys: ``pose_estimate`` (7,) float32 (position m + wxyz, camera frame),
    ``pose_valid`` (1,) uint8, and on request ``shape_latent`` (L,) float32, ``completed_voxels``
    (R,R,R) uint8. Added info: ``estimate_latency_ms``, ``pose_estimate_raw`` (7,), ``filter_status``.
    """

    def __init__(self, env: gym.Env, estimator: Any = None, filter: bool | PoseFilterConfig = True,
                 outputs: tuple[str, ...] = ("pose", "shape_latent")) -> None:
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict):
            raise TypeError(f"ViHOPEObservation needs a Dict observation space, got {type(space).__name__}")
        missing = [k for k in _REQUIRED_KEYS if k not in space.spaces]
        if missing:
            raise ValueError(f"ViHOPEObservation needs observation keys {missing}; make the env with "
                             f"modalities including rgb, depth, mask (and tactile)")
        unknown = [o for o in outputs if o not in OUTPUTS]
        if unknown:
            raise ValueError(f"outputs: unknown {unknown}; choose from {OUTPUTS}")
        shipped = estimator is None
        if estimator is None:   # the shape decoder (~1.3 ms a frame) runs only when its voxels are wanted
            from vihope.estimator import ViHOPE
            estimator = ViHOPE.from_checkpoint(decode_voxels="completed_voxels" in outputs)
        if not callable(getattr(estimator, "estimate", None)):
            raise TypeError(f"estimator must have an estimate(frame) method, got {type(estimator).__name__}")
        if "completed_voxels" in outputs and getattr(estimator, "decode_voxels", True) is False:
            raise ValueError("outputs asks for completed_voxels but the estimator was loaded with "
                             "decode_voxels=False; load it with decode_voxels=True or drop that output")
        self.estimator = estimator
        self.outputs = tuple(outputs)
        if filter is True and shipped:
            self._filter_config: PoseFilterConfig | None = load_filter_config(
                resource_path("assets", SHIPPED_VIHOPE_FILTER), dt=self._control_dt(env))
        elif filter is True:
            self._filter_config = PoseFilterConfig(dt=self._control_dt(env))
        elif filter is False or filter is None:
            self._filter_config = None
        elif isinstance(filter, PoseFilterConfig):
            self._filter_config = filter
        else:
            raise TypeError(f"filter must be a bool or a PoseFilterConfig, got {filter!r}")
        self._filter: PoseFilter | None = None
        spaces = dict(space.spaces)
        spaces["pose_estimate"] = gym.spaces.Box(-10.0, 10.0, (7,), np.float32)
        spaces["pose_valid"] = gym.spaces.Box(0, 1, (1,), np.uint8)
        if "shape_latent" in self.outputs:
            dim = int(getattr(estimator, "latent_dim", 128))
            spaces["shape_latent"] = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        if "completed_voxels" in self.outputs:
            r = int(getattr(estimator, "voxel_resolution", 32))
            spaces["completed_voxels"] = gym.spaces.Box(0, 1, (r, r, r), np.uint8)
        self.observation_space = gym.spaces.Dict(spaces)
        self._info: dict[str, Any] = {}
        self._step_info: dict[str, Any] = {}

    @staticmethod
    def _control_dt(env: gym.Env) -> float:
        cfg = getattr(env.unwrapped, "sim_config", None)
        if cfg is None:
            return PoseFilterConfig().dt
        return float(cfg.timestep * cfg.n_substeps)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if hasattr(self.estimator, "reset"):
            self.estimator.reset()
        self._filter = None
        obs, info = self.env.reset(seed=seed, options=options)
        if self._filter_config is not None:
            sym = info.get("symmetry")
            self._filter = PoseFilter(Symmetry.from_dict(sym) if sym else None, self._filter_config)
        self._info = info
        obs = self.observation(obs)
        info.update(self._step_info)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._info = info
        obs = self.observation(obs)
        info.update(self._step_info)
        return obs, reward, terminated, truncated, info

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        info = self._info
        frame = frame_from_obs(observation, info)
        if getattr(self.estimator, "uses_ground_truth", False):
            self.estimator.set_ground_truth(info["object_pose"])
        t0 = time.perf_counter()
        raw: PoseEstimate = self.estimator.estimate(frame)
        est = self._filter.update(raw) if self._filter is not None else raw
        latency = (time.perf_counter() - t0) * 1e3
        out = dict(observation)
        out["pose_estimate"] = est.pose.astype(np.float32)
        out["pose_valid"] = np.array([1 if est.valid else 0], np.uint8)
        if "shape_latent" in self.outputs:
            dim = self.observation_space["shape_latent"].shape[0]
            lat = np.zeros(dim, np.float32) if est.latent is None else np.asarray(est.latent, np.float32)
            out["shape_latent"] = lat
        if "completed_voxels" in self.outputs:
            shape = self.observation_space["completed_voxels"].shape
            vox = np.zeros(shape, np.uint8) if est.voxels is None else np.asarray(est.voxels, np.uint8)
            out["completed_voxels"] = vox
        self._step_info = {"estimate_latency_ms": latency, "pose_estimate_raw": raw.pose,
                           "pose_valid_raw": bool(raw.valid),
                           "filter_status": self._filter.status if self._filter is not None else "off"}
        return out
