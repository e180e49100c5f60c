"""Record the benchmark's trajectories once, so every method is scored on identical frames."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from vihope.frame import VisuoTactileFrame
from vihope.symmetry import Symmetry

__all__ = ["RecordedTrajectory", "record_trajectories", "suite_seeds"]


@dataclass
class RecordedTrajectory:
    """Frames and ground truth of one scripted trajectory.

    Attributes:
        frames: estimator inputs, one per step (reset included).
        poses: (T, 7) true T_cam_obj. occlusion: (T,) in [0, 1] (NaN out of view).
        n_tactile: (T,) taxels in contact. step_ms: (T,) env wall time per step (rendering included).
    """

    object_name: str
    seed: int
    tactile_resolution: int
    symmetry: Symmetry
    frames: list[VisuoTactileFrame]
    poses: np.ndarray
    occlusion: np.ndarray
    n_tactile: np.ndarray
    step_ms: np.ndarray
    dropped: bool


def suite_seeds(suite, object_name: str) -> list[int]:
    """The suite's trajectory seeds of one object: held-out (val/test) seeds of the data generator."""
    from vihope_env.datagen import object_seeds
    from vihope_env.objects.ycb_catalog import default_object_names

    oid = default_object_names().index(object_name)
    return [int(s) for s in object_seeds(suite.seed_split, oid, suite.trajectories_per_object, suite.base_seed)]


def record_trajectories(suite, tactile_resolution: int, progress=None,
                        per_object: int | None = None) -> list[RecordedTrajectory]:
    """Roll every (object, seed) of ``suite`` with zero actions at one tactile resolution.

    ``per_object``: only each object's first that many seeds (None = all ``trajectories_per_object``).
    """
    import gymnasium as gym
    import vihope_env  # noqa: F401
    from vihope_env.frames import frame_from_obs

    out = []
    for name in suite.objects:
        env = gym.make(suite.env_id, object_name=name, trajectory=suite.trajectory_kind,
                       tactile_resolution=tactile_resolution, image_size=suite.image_size,
                       max_episode_steps=suite.steps + 1, **suite.env_options)
        zero = np.zeros(env.action_space.shape, np.float32)
        for seed in suite_seeds(suite, name)[:per_object]:
            t0 = time.perf_counter()
            obs, info = env.reset(seed=seed)
            times = [(time.perf_counter() - t0) * 1e3]
            frames, poses, occ, ntac = [frame_from_obs(obs, info)], [info["object_pose"]], \
                [info["occlusion"]], [info["n_tactile_contacts"]]
            dropped = False
            for _ in range(suite.steps):
                t0 = time.perf_counter()
                obs, _, term, trunc, info = env.step(zero)
                times.append((time.perf_counter() - t0) * 1e3)
                frames.append(frame_from_obs(obs, info))
                poses.append(info["object_pose"])
                occ.append(info["occlusion"])
                ntac.append(info["n_tactile_contacts"])
                if term or trunc:
                    dropped = bool(term)
                    break
            out.append(RecordedTrajectory(name, seed, tactile_resolution,
                                          Symmetry.from_dict(info["symmetry"]), frames, np.asarray(poses),
                                          np.asarray(occ, float), np.asarray(ntac), np.asarray(times), dropped))
            if progress is not None:
                progress.update(1)
        env.close()
    return out
