"""Dataset generation: roll scripted in-hand trajectories and write ViHOPE training shards.

One shard holds the sampled frames of ``trajectories_per_shard`` trajectories of one object in one
split. Trajectory seeds come from :func:`vihope.data.splits.trajectory_seeds`, so the splits never
share a trajectory. Shards are written atomically and listed in the manifest only when complete:
re-running the same command after a kill skips finished shards and rewrites the rest.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["GeneratorConfig", "ShardJob", "plan_jobs", "generate_dataset", "roll_trajectory",
           "object_seeds", "OBJECT_SEED_STRIDE"]

#: Object ``k``'s trajectories of a split use the seeds ``split_start + base + k * OBJECT_SEED_STRIDE + j``.
OBJECT_SEED_STRIDE = 10_000

SCALES = {"tiny": 0.1, "small": 0.5, "default": 1.0, "paper": 20.0}


@dataclass(frozen=True)
class GeneratorConfig:
    """What to generate.

    Attributes:
        objects: object names (default: all 11 default objects).
        train_trajectories, val_trajectories, test_trajectories: trajectories per object and split.
        frames_per_trajectory: frames sampled evenly from each trajectory of ``n_steps`` steps.
        n_steps: control steps per trajectory.
        trajectories_per_shard: trajectories in one shard file (the resume granularity).
        tactile_resolution: taxels per pad side.
        image_size: (width, height) of the camera.
        mask_noise: segmentation noise of the camera (0 = exact masks).
        depth_noise, depth_dropout: depth-sensor noise of the camera (``CameraConfig``; 0 = exact
            depth). Left out of :meth:`to_dict` at 0, so datasets written before they existed resume.
        min_points: frames with fewer depth + tactile points are skipped (nothing to estimate from).
        base_seed: offset of every trajectory seed.
    """

    objects: tuple[str, ...] = ()
    train_trajectories: int = 120
    val_trajectories: int = 8
    test_trajectories: int = 10
    frames_per_trajectory: int = 20
    n_steps: int = 100
    trajectories_per_shard: int = 4
    tactile_resolution: int = 8
    image_size: tuple[int, int] = (128, 128)
    mask_noise: float = 0.0
    depth_noise: float = 0.0
    depth_dropout: float = 0.0
    min_points: int = 10
    base_seed: int = 0

    def __post_init__(self) -> None:
        from vihope_env.objects.ycb_catalog import default_object_names

        names = default_object_names()
        objs = tuple(self.objects) or names
        unknown = [o for o in objs if o not in names]
        if unknown:
            raise ValueError(f"GeneratorConfig.objects: unknown {unknown}; available: {', '.join(names)}")
        object.__setattr__(self, "objects", objs)
        object.__setattr__(self, "image_size", tuple(int(v) for v in self.image_size))
        for name in ("train_trajectories", "val_trajectories", "test_trajectories"):
            if getattr(self, name) < 0:
                raise ValueError(f"GeneratorConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 1 <= self.frames_per_trajectory <= self.n_steps + 1:
            raise ValueError(f"GeneratorConfig.frames_per_trajectory must be in [1, n_steps + 1 = "
                             f"{self.n_steps + 1}], got {self.frames_per_trajectory}")
        from vihope_env.camera import CameraConfig

        CameraConfig(mask_noise=self.mask_noise, depth_noise=self.depth_noise,   # the camera's own checks
                     depth_dropout=self.depth_dropout)
        if self.trajectories_per_shard < 1:
            raise ValueError(f"GeneratorConfig.trajectories_per_shard must be >= 1, got "
                             f"{self.trajectories_per_shard}")

    def scaled(self, factor: float) -> "GeneratorConfig":
        """The same config with every split's trajectory count multiplied by ``factor`` (>= 1 each)."""
        def s(n: int) -> int:
            return max(1, int(round(n * factor))) if n else 0
        return dataclasses.replace(self, train_trajectories=s(self.train_trajectories),
                                   val_trajectories=s(self.val_trajectories),
                                   test_trajectories=s(self.test_trajectories))

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (stored in the manifest)."""
        d = dataclasses.asdict(self)
        for key in ("depth_noise", "depth_dropout"):   # newer fields: absent at their default
            if d[key] == 0.0:
                del d[key]
        d["objects"] = list(self.objects)
        d["image_size"] = list(self.image_size)
        return d


@dataclass(frozen=True)
class ShardJob:
    """One shard to write: an object, a split, and its trajectory seeds."""

    file: str
    split: str
    object_name: str
    object_id: int
    seeds: tuple[int, ...]


def object_seeds(split: str, object_id: int, count: int, base_seed: int = 0) -> np.ndarray:
    """``(count,)`` trajectory seeds of one object in one split (disjoint across splits and objects)."""
    from vihope.data.splits import trajectory_seeds

    if not 0 <= count <= OBJECT_SEED_STRIDE:
        raise ValueError(f"count must be in [0, {OBJECT_SEED_STRIDE}], got {count}")
    return trajectory_seeds(split, count, base_seed + int(object_id) * OBJECT_SEED_STRIDE)


def plan_jobs(config: GeneratorConfig) -> list[ShardJob]:
    """Every shard of the dataset, in a fixed order (the same config gives the same plan)."""
    from vihope.data import shard_file_name
    from vihope_env.objects.ycb_catalog import default_object_names

    names = default_object_names()
    jobs = []
    for split, count in (("train", config.train_trajectories), ("val", config.val_trajectories),
                         ("test", config.test_trajectories)):
        index = 0
        for obj in config.objects:
            oid = names.index(obj)
            seeds = object_seeds(split, oid, count, config.base_seed)
            for start in range(0, count, config.trajectories_per_shard):
                chunk = tuple(int(s) for s in seeds[start:start + config.trajectories_per_shard])
                jobs.append(ShardJob(shard_file_name(split, index), split, obj, oid, chunk))
                index += 1
    return jobs


def roll_trajectory(env, seed: int, config: GeneratorConfig, preprocess_config) -> list[dict[str, Any]]:
    """Samples (preprocessed arrays + labels) of one scripted trajectory of ``env``."""
    from vihope.preprocess import preprocess_frame
    from vihope_env.frames import frame_from_obs

    keep = set(np.linspace(0, config.n_steps, config.frames_per_trajectory).round().astype(int).tolist())
    obs, info = env.reset(seed=int(seed))
    rng = np.random.default_rng([int(seed), 7])
    zero = np.zeros(env.action_space.shape, np.float32)
    out = []
    for step in range(config.n_steps + 1):
        if step in keep:
            frame = frame_from_obs(obs, info)
            s = preprocess_frame(frame, preprocess_config, rng=rng)
            if int(s["depth_count"]) + int(s["tactile_count"]) >= config.min_points:
                s.update(K=info["intrinsics"].astype(np.float32), pose=info["object_pose"],
                         occlusion=np.float32(np.nan_to_num(info["occlusion"], nan=1.0)),
                         n_tactile=np.int32(info["n_tactile_contacts"]), traj_seed=np.int64(seed),
                         frame_index=np.int32(step))
                out.append(s)
        if step == config.n_steps:
            break
        obs, _, terminated, truncated, info = env.step(zero)
        if terminated or truncated:
            break
    return out


_ENV_CACHE: dict[tuple, Any] = {}


def _make_env(object_name: str, config: GeneratorConfig):
    """The process's env for ``object_name`` with ``config``'s sensor settings (made once per process
    and setting: a cache keyed by the object alone served a second config the first one's env)."""
    kwargs = dict(object_name=object_name, tactile_resolution=config.tactile_resolution,
                  image_size=config.image_size, mask_noise=config.mask_noise, depth_noise=config.depth_noise,
                  depth_dropout=config.depth_dropout, modalities=("rgb", "depth", "mask", "tactile"),
                  max_episode_steps=config.n_steps + 1)
    key = tuple(sorted(kwargs.items()))   # everything the env is made with, and nothing else
    if key not in _ENV_CACHE:
        import gymnasium as gym
        import vihope_env  # noqa: F401

        _ENV_CACHE[key] = gym.make("ViHOPE-InHand-v0", **kwargs)
    return _ENV_CACHE[key]


def _run_job(args: tuple[str, GeneratorConfig, ShardJob]) -> tuple[str, int]:
    root, config, job = args
    writer = _open_writer(root, config)
    if writer.is_complete(job.file):
        return job.file, -1
    env = _make_env(job.object_name, config)
    samples = []
    for seed in job.seeds:
        samples.extend(roll_trajectory(env, seed, config, writer.preprocess_config))
    arrays = {k: np.stack([s[k] for s in samples]) for k in samples[0]} if samples else None
    if arrays is None:
        return job.file, 0
    arrays["object_id"] = np.full(len(samples), job.object_id, np.int32)
    arrays["split"] = job.split
    writer.write_shard(job.file, arrays)
    return job.file, len(samples)


_WRITERS: dict[str, Any] = {}


def _open_writer(root: str, config: GeneratorConfig):
    """The process's DatasetWriter of ``root`` (objects and samples are built once per process)."""
    if root in _WRITERS:
        return _WRITERS[root]
    from vihope.data import DatasetWriter
    from vihope.preprocess import PreprocessConfig
    from vihope_env.objects.samples import object_samples
    from vihope_env.objects.spec import load_object
    from vihope_env.objects.ycb_catalog import default_object_names

    names = default_object_names()
    specs = [load_object(n) for n in names]
    writer = DatasetWriter(root, names, [s.symmetry for s in specs], [object_samples(s) for s in specs],
                           generator_config=config.to_dict(), preprocess_config=PreprocessConfig())
    _WRITERS[root] = writer
    return writer


def generate_dataset(root: str | os.PathLike, config: GeneratorConfig, workers: int = 1,
                     progress: bool = True) -> dict[str, int]:
    """Generate (or resume) the dataset at ``root``; returns counts per split of written samples.

    ``workers``: processes rolling shards (1 = in this process).
    """
    from tqdm import tqdm

    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1 (1 = no worker processes), got {workers!r}")

    root = str(Path(root))
    writer = _open_writer(root, config)
    writer.remove_stale_temp_files()
    plan = plan_jobs(config)
    jobs = [j for j in plan if not writer.is_complete(j.file)]
    counts: dict[str, int] = {"train": 0, "val": 0, "test": 0, "skipped_shards": len(plan) - len(jobs)}
    args = [(root, config, j) for j in jobs]
    bar = tqdm(total=len(jobs), desc="shards", disable=not progress)
    split_of = {j.file: j.split for j in jobs}
    if workers <= 1:
        results = map(_run_job, args)
        for file, n in results:
            _tally(counts, split_of[file], n)
            bar.update(1)
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            for file, n in pool.imap_unordered(_run_job, args):
                _tally(counts, split_of[file], n)
                bar.update(1)
    bar.close()
    return counts


def _tally(counts: dict[str, int], split: str, n: int) -> None:
    if n < 0:
        counts["skipped_shards"] += 1
    else:
        counts[split] += n
