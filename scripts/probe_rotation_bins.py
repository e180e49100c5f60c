"""Probe: rotation as a classification over a grid of SO(3), on a checkpoint's frozen head inputs.

The shipped heads (release 18) regress a 6-D rotation under a symmetric loss. Where the frozen
features leave two or more rotations plausible, a regression can land between them; release 18's
validation errors have a median of 14 deg but a mean of 29 deg, a quarter of the frames over 30 deg.
This probe trains, on the same cached inputs as the refit stage (the checkpoint's: latents, image
feature, colour grid, surface orientation), one MLP (``--hidden``, then ``N`` scores) over the grid of
:mod:`vihope.models.rotation_bins`, by cross-entropy against its soft targets, and decodes it as the
shipped grid heads do. It prints Angular-S on val per object, with its median and share over 30 deg,
as ``probe_rotation.py oracle`` does. The rotation only: no translation head.

    python scripts/probe_rotation_bins.py --data data/vihope_default [--grid 4096] [--epochs 60] [--hidden 512,256]
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from vihope.checkpoint import load_model
from vihope.data.dataset import VisuoTactileDataset
from vihope.models.rotation_bins import grid_spacing, probabilities_to_quat, rotation_grid, soft_bin_targets
from vihope.train.config import preset, stage_lr
from vihope.train.feature_cache import head_feature_cache
from vihope.train.validate import angular_sym_errors


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True)
    p.add_argument("--checkpoint", default="assets/checkpoints/vihope_default.pt")
    p.add_argument("--grid", type=int, default=4096, help="about this many rotations in the grid")
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--hidden", default="512,256")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    model, mc, _, _ = load_model(args.checkpoint)
    tr, va = (VisuoTactileDataset(args.data, s, compute_targets=False, voxel=mc.voxel) for s in ("train", "val"))
    ctr, cva = head_feature_cache(model, tr), head_feature_cache(model, va)
    grid = rotation_grid(args.grid)
    print(f"grid: {len(grid)} rotations, spacing {math.degrees(grid_spacing(args.grid)):.1f} deg; "
          f"train {len(ctr)}, val {len(cva)} frames")
    syms = tr.library.symmetries
    mean, std = ctr.features.mean(0), ctr.features.std(0).clamp_min(0.1)
    torch.manual_seed(args.seed)
    dims = [ctr.features.shape[1], *(int(h) for h in args.hidden.split(","))]
    layers: list[nn.Module] = []
    for a, b in zip(dims[:-1], dims[1:]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    head = nn.Sequential(*layers, nn.Linear(dims[-1], len(grid)))
    tc = preset("default")
    opt = torch.optim.Adam(head.parameters(), lr=tc.lr_pose)
    gen = torch.Generator().manual_seed(args.seed)
    x_tr, x_va = (ctr.features - mean) / std, (cva.features - mean) / std
    for epoch in range(args.epochs):
        for group in opt.param_groups:
            group["lr"] = stage_lr(tc.lr_pose, epoch, args.epochs, "cosine")
        idx = torch.randperm(len(ctr), generator=gen)[:tc.samples_per_epoch or len(ctr)]
        total = 0.0
        for st in range(0, len(idx), tc.batch_size):
            i = idx[st:st + tc.batch_size]
            target = soft_bin_targets(ctr.pose[i, 3:].double(), ctr.object_id[i], syms, args.grid)
            loss = -(target * F.log_softmax(head(x_tr[i]), dim=1)).sum(dim=1).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += loss.item() * len(i)
        if epoch % 10 == 9 or epoch == args.epochs - 1:
            print(f"epoch {epoch + 1}: loss {total / len(idx):.3f}", flush=True)
    head.eval()
    with torch.no_grad():
        q = np.concatenate([probabilities_to_quat(torch.softmax(head(x_va[st:st + 512]).double(), dim=1), args.grid).numpy()
                            for st in range(0, len(cva), 512)])
    oid = cva.object_id.numpy()
    errors = angular_sym_errors(cva.pose[:, 3:].double().numpy(), q, oid, va.library.symmetries)
    for o in np.unique(oid):
        e = errors[oid == o]
        print(f"{va.object_names[int(o)]:18s} Angular-S {e.mean():5.1f} deg (median {np.median(e):5.1f}, "
              f"over 30 deg {np.mean(e > 30):4.0%})")
    print(f"val ({len(errors)} frames): Angular-S {errors.mean():.2f} deg (median {np.median(errors):.2f}, "
          f"over 30 deg {np.mean(errors > 30):.1%})")


if __name__ == "__main__":
    main()
