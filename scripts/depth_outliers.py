"""How far the depth points lie from their median, and what the outlier gate changes, per dataset split.

Per ``root:split`` pair: the largest distance of a frame's depth points from their coordinate-wise
median (percentiles over frames, cm), the frames the gate (:func:`vihope.voxels.gate_outliers`, radius
``--radius``) changes, and ``sigma^p``'s percentiles without and with it. Exact masks should change no
frame; a mask that bleeds onto the background puts points 0.3-0.6 m behind the object
(:data:`vihope.voxels.DEFAULT_OUTLIER_RADIUS`). Session 39:

    python scripts/depth_outliers.py --eval data/vihope_default:val,data/vihope_default:test,data/vihope_noise:val
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from vihope.data.dataset import VisuoTactileDataset
from vihope.models.inputs import partial_cloud
from vihope.voxels import DEFAULT_OUTLIER_RADIUS, distances_from_median, gate_outliers


def split_summary(ds: VisuoTactileDataset, radius: float, chunk: int = 4096) -> dict[str, np.ndarray | int]:
    """``farthest (N,)`` m of each frame's depth points from their median, ``gated`` (frames changed),
    ``sigma_plain (N,)`` and ``sigma_gated (N,)`` m."""
    farthest, sigma_plain, sigma_gated, gated = [], [], [], 0
    for s in range(0, len(ds), chunk):
        batch = ds.batch(np.arange(s, min(s + chunk, len(ds))))
        plain = partial_cloud(batch, outlier_radius=0.0)
        points, valid, _ = plain.visible_depth()
        farthest.append(distances_from_median(points, valid).masked_fill(~valid, 0.0).amax(dim=1).numpy())
        gated += int((gate_outliers(points, valid, radius) != valid).any(dim=1).sum())
        sigma_plain.append(plain.sigma.numpy())
        sigma_gated.append(partial_cloud(batch, outlier_radius=radius).sigma.numpy())
    return {"farthest": np.concatenate(farthest), "gated": gated, "sigma_plain": np.concatenate(sigma_plain),
            "sigma_gated": np.concatenate(sigma_gated)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--eval", required=True, help="root:split pairs, comma-separated")
    p.add_argument("--radius", type=float, default=DEFAULT_OUTLIER_RADIUS, help="gate radius (m)")
    args = p.parse_args()
    torch.set_num_threads(2)
    for item in filter(None, args.eval.split(",")):
        root, _, split = item.rpartition(":")
        ds = VisuoTactileDataset(root, split, compute_targets=False)
        r = split_summary(ds, args.radius)
        far = np.percentile(r["farthest"], [50, 99, 99.9, 100]) * 100
        print(f"{item} ({len(ds)} frames): farthest from the median p50/p99/p99.9/max {far.round(1)} cm; "
              f"gated at {args.radius} m: {r['gated']} frames; sigma p90/p99 "
              f"{np.percentile(r['sigma_plain'], [90, 99]).round(3)} m without, "
              f"{np.percentile(r['sigma_gated'], [90, 99]).round(3)} m with the gate")


if __name__ == "__main__":
    main()
