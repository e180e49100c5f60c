"""Which part of the sensor noise costs the estimator its rotation, frame by frame.

Pairs each frame of a noisy dataset split with the same frame (trajectory seed, frame index, object) of an
exact one, scores a checkpoint on both (Angular-S, :func:`vihope.train.evaluation.evaluate_checkpoint`),
and puts each noisy frame in one group, by what its mask did:

- **foreign points**: more than ``--foreign`` of the depth points the model sees (after the outlier gate)
  lie farther than ``--threshold`` from the object's surface at its true pose: finger (or near
  background) pixels that a dilated mask took in;
- **lost points**: otherwise, fewer than ``--kept`` times the exact frame's depth points are left (an
  eroded mask, or a dropped blob). Counts are capped at the dataset's ``max_depth_points``, so a loss
  above the cap goes unseen;
- **depth noise only**: the rest.

Per group: frames, mean Angular-S on noisy and exact frames, and its share of the noisy excess
``sum(noisy - exact)`` over all paired frames; for the foreign group, where its foreign points lie.
Session 40:

    python scripts/noise_breakdown.py --noisy data/vihope_noise --exact data/vihope_default --split val
"""

from __future__ import annotations

import argparse
import os
from typing import NamedTuple

import numpy as np
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from vihope.checkpoint import resolve_checkpoint
from vihope.data.dataset import VisuoTactileDataset
from vihope.models.inputs import partial_cloud
from vihope.train.evaluation import evaluate_checkpoint, frame_keys
from vihope.voxels import DEFAULT_OUTLIER_RADIUS

FrameKey = tuple[int, int, int]                   # (object id, trajectory seed, frame index): frame_keys


class FramePoints(NamedTuple):
    """A frame's gated depth points against the object's surface at its true pose."""

    foreign: float              # share of them farther than the threshold from the surface
    count: int                  # how many there are
    in_front: float             # share of the foreign ones nearer the camera than their closest surface point
    distance: float             # median distance (m) of the foreign ones from the surface; NaN if none


def depth_point_shares(root: str | os.PathLike, split: str, threshold: float, radius: float,
                       chunk: int = 2048) -> dict[FrameKey, FramePoints]:
    """Per frame: its gated depth points against the object's surface at the true pose, the points
    farther than ``threshold`` (m) from it being foreign (:class:`FramePoints`)."""
    ds = VisuoTactileDataset(root, split, compute_targets=False)
    samples = ds.library.target_points.numpy().astype(np.float64)       # surface + interior samples
    surfaces = [cKDTree(p) for p in samples]
    out: dict[FrameKey, FramePoints] = {}
    for s in range(0, len(ds), chunk):
        batch = ds.batch(np.arange(s, min(s + chunk, len(ds))))
        points, visible, _ = partial_cloud(batch, outlier_radius=radius).visible_depth()
        poses, objects = batch["pose"].numpy().astype(np.float64), batch["object_id"].numpy()
        for i, key in enumerate(frame_keys(batch)):
            p = points[i][visible[i]].numpy().astype(np.float64)
            if len(p) == 0:
                out[key] = FramePoints(0.0, 0, float("nan"), float("nan"))
                continue
            o, rotation = int(objects[i]), Rotation.from_quat(poses[i, 3:], scalar_first=True).as_matrix()
            distance, nearest = surfaces[o].query((p - poses[i, :3]) @ rotation)   # in the object frame
            far = distance > threshold
            surface_z = (samples[o][nearest[far]] @ rotation.T + poses[i, :3])[:, 2]
            out[key] = FramePoints(float(np.mean(far)), len(p),
                                   float(np.mean(p[far, 2] < surface_z)) if far.any() else float("nan"),
                                   float(np.median(distance[far])) if far.any() else float("nan"))
    return out


def angular_errors(checkpoint: str, root: str | os.PathLike, split: str) -> dict[FrameKey, float]:
    """Angular-S (deg) of ``checkpoint`` on every usable frame of the split."""
    s = evaluate_checkpoint(checkpoint, root, split, tactile_sweep=())["samples"]
    return dict(zip(frame_keys(s), np.asarray(s["angular_sym_deg"], dtype=np.float64).tolist()))


def breakdown(noisy_err: dict[FrameKey, float], exact_err: dict[FrameKey, float],
              noisy_pts: dict[FrameKey, FramePoints], exact_pts: dict[FrameKey, FramePoints],
              foreign: float, kept: float) -> list[dict]:
    """One row per group (see the module docstring): ``group, frames, noisy_deg, exact_deg, share``; the
    foreign group's row also has ``in_front`` (frames' mean share of their foreign points in front of the
    surface) and ``distance`` (median over its frames of their foreign points' median distance, m)."""
    keys = sorted(set(noisy_err) & set(exact_err) & set(noisy_pts) & set(exact_pts))
    if not keys:
        raise ValueError("no frame of the noisy split has a partner in the exact one: were both generated "
                         "with the same --seed and splits?")
    noisy = np.array([noisy_err[k] for k in keys])
    exact = np.array([exact_err[k] for k in keys])
    share = np.array([noisy_pts[k].foreign for k in keys])
    ratio = np.array([noisy_pts[k].count / max(exact_pts[k].count, 1) for k in keys])
    is_foreign = share > foreign
    is_lost = ~is_foreign & (ratio < kept)
    excess = float(np.sum(noisy - exact))
    rows = []
    for group, m in [("foreign points", is_foreign), ("lost points", is_lost),
                     ("depth noise only", ~is_foreign & ~is_lost), ("all", np.ones(len(keys), bool))]:
        rows.append({"group": group, "frames": int(m.sum()),
                     "noisy_deg": float(noisy[m].mean()) if m.any() else float("nan"),
                     "exact_deg": float(exact[m].mean()) if m.any() else float("nan"),
                     "share": float(np.sum(noisy[m] - exact[m]) / excess) if excess != 0 else float("nan")})
    heavy = [noisy_pts[k] for k, f in zip(keys, is_foreign) if f]
    rows[0]["in_front"] = float(np.mean([f.in_front for f in heavy])) if heavy else float("nan")
    rows[0]["distance"] = float(np.median([f.distance for f in heavy])) if heavy else float("nan")
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--noisy", required=True, help="dataset folder generated with sensor noise")
    p.add_argument("--exact", required=True, help="the same seed and splits, generated with exact sensors")
    p.add_argument("--split", default="val")
    p.add_argument("--checkpoint", default=None, help="default: the shipped checkpoint")
    p.add_argument("--threshold", type=float, default=0.008, help="distance from the surface (m) that makes a "
                   "depth point foreign; keep it above ~3 times the depth noise")
    p.add_argument("--foreign", type=float, default=0.05, help="share of foreign points that puts a frame in "
                   "the 'foreign points' group")
    p.add_argument("--kept", type=float, default=0.9, help="a frame keeping fewer than this times the exact "
                   "frame's depth points is in 'lost points'")
    p.add_argument("--radius", type=float, default=DEFAULT_OUTLIER_RADIUS, help="outlier gate radius (m)")
    args = p.parse_args()
    if not args.threshold > 0:
        p.error(f"--threshold must be a positive distance in metres, got {args.threshold}")
    if not 0 <= args.foreign < 1:
        p.error(f"--foreign must be a share in [0, 1), got {args.foreign}")
    if not args.kept > 0:
        p.error(f"--kept must be a positive ratio of point counts, got {args.kept}")
    torch.set_num_threads(2)
    checkpoint = str(resolve_checkpoint(args.checkpoint))
    noisy_err, exact_err = (angular_errors(checkpoint, root, args.split) for root in (args.noisy, args.exact))
    noisy_pts, exact_pts = (depth_point_shares(root, args.split, args.threshold, args.radius)
                            for root in (args.noisy, args.exact))
    rows = breakdown(noisy_err, exact_err, noisy_pts, exact_pts, args.foreign, args.kept)
    print(f"{checkpoint} on {args.noisy}:{args.split} against {args.exact}:{args.split}")
    print("| group | frames | Angular-S noisy (deg) | exact (deg) | share of the noisy excess |")
    print("| --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['group']} | {r['frames']} | {r['noisy_deg']:.2f} | {r['exact_deg']:.2f} | {r['share']:.2f} |")
    foreign = rows[0]
    if foreign["frames"]:
        print(f"foreign points of those {foreign['frames']} frames: {foreign['in_front']:.0%} in front of the surface "
              f"(frames' mean), median distance from it {foreign['distance'] * 100:.2f} cm")


if __name__ == "__main__":
    main()
