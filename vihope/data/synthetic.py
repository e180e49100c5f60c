"""A tiny synthetic visuotactile dataset (trimesh ray casting, no simulator) for tests and examples.

Objects are primitive meshes (a box, a cylinder, a flat box); each trajectory turns the object
smoothly in front of a pinhole camera; a rectangular "hand" hides part of it (the occlusion); the
RGB image colours the object's +x half and -x half differently (so appearance tells sides apart);
tactile points are object-surface samples on the side facing away from the camera around a few
random contact centres. Frames go through :func:`vihope.preprocess.preprocess_frame` and
:class:`vihope.data.DatasetWriter`, exactly like the simulator's generator.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from vihope.data.manifest import DatasetWriter, shard_file_name
from vihope.data.splits import trajectory_seeds
from vihope.frame import VisuoTactileFrame
from vihope.geometry import (quat_from_axis_angle, quat_multiply, quat_to_matrix, random_quaternion,
                             transform_points)
from vihope.preprocess import PreprocessConfig, preprocess_frame
from vihope.symmetry import Symmetry

__all__ = ["SyntheticObject", "synthetic_objects", "render_frame", "make_synthetic_dataset"]

_HALF_TURNS = ((0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))


@dataclass(frozen=True, eq=False)
class SyntheticObject:
    """A primitive object with the samples a dataset folder stores."""

    name: str
    mesh: trimesh.Trimesh
    symmetry: Symmetry
    surface_points: np.ndarray
    surface_normals: np.ndarray
    interior_points: np.ndarray
    model_points: np.ndarray
    label_axis: tuple[float, float, float] = (1.0, 0.0, 0.0)   # the red side (:func:`render_frame`)


def synthetic_objects(seed: int = 0, n_surface: int = 4000, n_interior: int = 8000) -> list[SyntheticObject]:
    """Box, cylinder and flat box with surface/interior/model samples (object frame, m)."""
    rng = np.random.default_rng(seed)
    meshes = [("box", trimesh.creation.box((0.05, 0.035, 0.09)), Symmetry(discrete=_HALF_TURNS)),
              ("cylinder", trimesh.creation.cylinder(radius=0.03, height=0.08, sections=32),
               Symmetry(discrete=((0.0, 1.0, 0.0, 0.0),), axis=(0.0, 0.0, 1.0))),
              ("flat_box", trimesh.creation.box((0.08, 0.05, 0.02)), Symmetry(discrete=_HALF_TURNS, near_symmetric=True))]
    out = []
    for name, mesh, sym in meshes:
        surf, face = trimesh.sample.sample_surface(mesh, n_surface, seed=int(rng.integers(1 << 31)))
        lo, hi = mesh.bounds
        cand = rng.uniform(lo, hi, size=(n_interior * 2, 3))
        inside = cand[mesh.contains(cand)][:n_interior]
        model = surf[rng.choice(len(surf), 500, replace=False)]
        out.append(SyntheticObject(name, mesh, sym, surf.astype(np.float32), mesh.face_normals[face],
                                   inside.astype(np.float32), model.astype(np.float32)))
    return out


def render_frame(obj: SyntheticObject, pose: np.ndarray, K: np.ndarray, image_size: int,
                 rng: np.random.Generator, occlusion_target: float) -> tuple[VisuoTactileFrame, float, int]:
    """Ray-cast one frame; returns ``(frame, occlusion fraction, tactile contacts)``."""
    h = w = image_size
    v, u = np.mgrid[0:h, 0:w]
    dirs = np.stack([(u.ravel() - K[0, 2]) / K[0, 0], (v.ravel() - K[1, 2]) / K[1, 1], np.ones(h * w)], axis=1)
    rot = quat_to_matrix(pose[3:])
    # Cast in the object frame: origin = camera centre, directions rotated.
    origin_obj = (-pose[:3]) @ rot
    dirs_obj = dirs @ rot
    locs, ray_idx, tri_idx = obj.mesh.ray.intersects_location(np.tile(origin_obj, (h * w, 1)), dirs_obj,
                                                              multiple_hits=False)
    depth = np.zeros(h * w, np.float32)
    side = np.zeros(h * w, np.float32)
    cam = transform_points(pose, locs)
    depth[ray_idx] = cam[:, 2]
    side[ray_idx] = np.where(locs[:, 0] > 0, 1.0, -1.0)
    normal_z = (obj.mesh.face_normals[tri_idx] @ rot.T)[:, 2]
    shade = np.zeros(h * w, np.float32)
    shade[ray_idx] = np.clip(-normal_z, 0.2, 1.0)
    depth, side, shade = depth.reshape(h, w), side.reshape(h, w), shade.reshape(h, w)
    mask = depth > 0
    rgb = np.empty((h, w, 3), np.float32)
    rgb[:] = rng.uniform(40, 200, size=3)
    rgb += rng.normal(0, 8, size=(h, w, 3))
    front = np.array([220.0, 60.0, 40.0]) * shade[..., None]
    back = np.array([40.0, 90.0, 220.0]) * shade[..., None]
    rgb = np.where((side > 0)[..., None], front, np.where((side < 0)[..., None], back, rgb))
    # Occluding "hand": a rectangle covering about occlusion_target of the object's box.
    occluded = np.zeros((h, w), bool)
    if mask.any() and occlusion_target > 0:
        rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
        top, height = rows[0], rows[-1] + 1 - rows[0]
        cut = int(round(height * occlusion_target))
        if rng.random() < 0.5:
            occluded[top:top + cut, :] = True
        else:
            occluded[rows[-1] + 1 - cut:rows[-1] + 1, :] = True
        occluded[:, :max(cols[0] - 2, 0)] = False
        occluded[:, cols[-1] + 3:] = False
    n_obj = int(mask.sum())
    hidden = occluded & mask
    occlusion = float(hidden.sum() / n_obj) if n_obj else 1.0
    rgb[occluded] = [200.0, 170.0, 150.0]
    depth = np.where(occluded, np.where(mask, depth - 0.03, float(pose[2]) - 0.05), depth).astype(np.float32)
    mask = mask & ~occluded
    # Tactile contacts on the far side around 1-3 centres.
    n_cam = obj.surface_points @ rot.T
    away = (obj.surface_normals @ rot.T)[:, 2] > 0.2
    tactile = np.zeros((0, 3), np.float32)
    if away.any():
        centres = obj.surface_points[rng.choice(np.flatnonzero(away), size=int(rng.integers(1, 4)))]
        near = np.zeros(len(obj.surface_points), bool)
        for c in centres:
            near |= np.linalg.norm(obj.surface_points - c, axis=1) < 0.012
        tactile = (n_cam[near] + pose[:3]).astype(np.float32)
    frame = VisuoTactileFrame(np.clip(rgb, 0, 255).astype(np.uint8), depth, mask, K, tactile, obj.name)
    return frame, occlusion, int(tactile.shape[0])


def make_synthetic_dataset(root: str | os.PathLike, trajectories: dict[str, int] | None = None,
                           frames_per_trajectory: int = 8, image_size: int = 64, seed: int = 0,
                           preprocess_config: PreprocessConfig = PreprocessConfig(crop_size=32, max_depth_points=256,
                                                                                   max_tactile_points=64)) -> Path:
    """Write a synthetic dataset folder; one shard per (split, object). Returns ``root``.

    Args:
        trajectories: trajectories per object and split, default ``{"train": 6, "val": 2, "test": 2}``.
    """
    trajectories = trajectories or {"train": 6, "val": 2, "test": 2}
    objs = synthetic_objects(seed)
    f = 1.8 * image_size
    K = np.array([[f, 0.0, image_size / 2 - 0.5], [0.0, f, image_size / 2 - 0.5], [0.0, 0.0, 1.0]])
    config = {"kind": "synthetic", "trajectories": trajectories, "frames_per_trajectory": frames_per_trajectory,
              "image_size": image_size, "seed": seed}
    writer = DatasetWriter(root, [o.name for o in objs], [o.symmetry for o in objs], objs, config, preprocess_config)
    shard = 0
    for split, n_traj in trajectories.items():
        seeds = trajectory_seeds(split, n_traj * len(objs), base_seed=seed)
        for oid, obj in enumerate(objs):
            name = shard_file_name(split, shard)
            shard += 1
            if writer.is_complete(name):
                continue
            rows: list[dict] = []
            for traj_seed in seeds[oid * n_traj:(oid + 1) * n_traj]:
                rng = np.random.default_rng(int(traj_seed))
                q = random_quaternion(rng)
                axis = rng.normal(size=3)
                pos = np.array([rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), rng.uniform(0.36, 0.44)])
                occ_level = rng.uniform(0.0, 0.7)
                for k in range(frames_per_trajectory):
                    qk = quat_multiply(quat_from_axis_angle(axis, 0.25 * k), q)
                    pose = np.concatenate([pos, qk / np.linalg.norm(qk)])
                    frame, occ, n_tac = render_frame(obj, pose, K, image_size, rng, occ_level)
                    row = preprocess_frame(frame, preprocess_config, rng)
                    row.update(K=K.astype(np.float32), pose=pose, object_id=np.int32(oid), occlusion=np.float32(occ),
                               n_tactile=np.int32(n_tac), traj_seed=np.int64(traj_seed), frame_index=np.int32(k))
                    rows.append(row)
            arrays = {key: np.stack([r[key] for r in rows]) for key in rows[0]}
            arrays["split"] = split
            writer.write_shard(name, arrays)
    return Path(root)
