"""Probe: rotation as a classification over a grid of SO(3), on a checkpoint's frozen head inputs.

The shipped heads regress a 6-D rotation under a symmetric loss. Where the frozen features leave
two or more rotations plausible, a regression can land between them; release 18's validation
errors have a median of 14 deg but a mean of 29 deg, with a quarter of the frames over 30 deg. This
probe trains, on the same cached inputs as the refit stage (release 18's: latents, image feature,
colour grid, surface orientation), a head that scores ``N`` rotations of a super-Fibonacci grid
(Alexa, CVPR 2022) and is trained by cross-entropy against a soft target: each grid rotation
weighted by ``exp(-d^2 / 2 s^2)``, ``d`` its angle to the nearest symmetry-equivalent of the
truth (the declared symmetry, a continuous axis sampled every 10 deg; none for near-symmetric
objects, as Angular-S), ``s`` the grid's spacing. The estimate starts at the top-scoring rotation
and takes five mean shifts (the score-weighted mean of the grid within 4 spacings; on exact targets its
median error is 2.6 deg at 4,096 rotations). Angular-S on val per object,
with its median and share over 30 deg, as ``probe_rotation.py oracle`` prints them.

    python scripts/probe_rotation_bins.py --data data/vihope_default [--grid 4096] [--epochs 60]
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
from vihope.geometry import quat_multiply
from vihope.train.config import preset, stage_lr
from vihope.train.feature_cache import head_feature_cache
from vihope.train.validate import angular_sym_errors

PSI = 1.533751168755204288118041   # the real root of psi^4 = psi + 4 (Alexa 2022)


def super_fibonacci(n: int) -> torch.Tensor:
    """``(m, 4)`` float64 wxyz unit quaternions with ``w >= 0``, about ``n`` of them, near-uniform on SO(3)."""
    s = np.arange(2 * n) + 0.5
    r, big_r = np.sqrt(s / (2 * n)), np.sqrt(1.0 - s / (2 * n))
    alpha, beta = 2 * np.pi * s / math.sqrt(2.0), 2 * np.pi * s / PSI
    q = np.stack([r * np.sin(alpha), r * np.cos(alpha), big_r * np.sin(beta), big_r * np.cos(beta)], axis=1)
    return torch.from_numpy(q[q[:, 0] >= 0])


def spacing_rad(grid: torch.Tensor) -> float:
    """Median angle (rad) from a grid rotation to its nearest neighbour."""
    cos = (grid[:2048] @ grid.T).abs()
    cos[torch.arange(min(2048, len(grid))), torch.arange(min(2048, len(grid)))] = 0.0
    return float(2.0 * torch.arccos(cos.max(dim=1).values.clamp(max=1.0)).median())


def equivalents(symmetries: list, n_max: int) -> torch.Tensor:
    """``(objects, n_max, 4)`` each object's symmetry rotations (Angular-S's), padded by repeating the identity."""
    out = []
    for sym in symmetries:
        rot = np.array([[1.0, 0.0, 0.0, 0.0]]) if (not sym.is_symmetric or sym.near_symmetric) else sym.rotations(36)
        out.append(np.concatenate([rot, np.repeat(rot[:1], n_max - len(rot), axis=0)]))
    return torch.from_numpy(np.stack(out))


def soft_targets(q_true: torch.Tensor, oid: torch.Tensor, eq: torch.Tensor, grid: torch.Tensor, s: float
                 ) -> torch.Tensor:
    """``(B, N)`` target distribution over the grid for ``(B, 4)`` true rotations."""
    b, k = q_true.shape[0], eq.shape[1]
    e = torch.from_numpy(quat_multiply(np.repeat(q_true.numpy(), k, axis=0), eq[oid].reshape(-1, 4).numpy()))
    cos = (e.reshape(b, k, 4).float() @ grid.float().T).abs().amax(dim=1).clamp(max=1.0)    # (B, N)
    d = 2.0 * torch.arccos(cos)
    logits = -0.5 * (d / s) ** 2
    return torch.softmax(logits, dim=1)


def decode(logits: torch.Tensor, grid: torch.Tensor, s: float, window: float = 4.0, steps: int = 5) -> np.ndarray:
    """``(B, 4)`` estimates: from the top-scoring rotation, ``steps`` mean shifts, each the score-weighted
    mean of the grid rotations within ``window`` spacings of the current estimate."""
    p = torch.softmax(logits.double(), dim=1)
    est = grid[p.argmax(dim=1)]                                                  # (B, 4)
    for _ in range(steps):
        dots = est @ grid.T                                                      # (B, N)
        near = (2.0 * torch.arccos(dots.abs().clamp(max=1.0)) <= window * s).double()
        mean = ((p * near * torch.sign(dots)) @ grid)                            # sign-aligned to est
        est = mean / mean.norm(dim=1, keepdim=True)
    return est.numpy()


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
    grid = super_fibonacci(args.grid)
    s = spacing_rad(grid)
    print(f"grid: {len(grid)} rotations, spacing {math.degrees(s):.1f} deg; train {len(ctr)}, val {len(cva)} frames")
    syms = tr.library.symmetries
    eq = equivalents(syms, max(len(x.rotations(36)) for x in syms))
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
            target = soft_targets(ctr.pose[i, 3:].double(), ctr.object_id[i], eq, grid, s)
            loss = -(target * F.log_softmax(head(x_tr[i]), dim=1)).sum(dim=1).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += loss.item() * len(i)
        if epoch % 10 == 9 or epoch == args.epochs - 1:
            print(f"epoch {epoch + 1}: loss {total / len(idx):.3f}", flush=True)
    head.eval()
    with torch.no_grad():
        q = np.concatenate([decode(head(x_va[st:st + 512]), grid, s) for st in range(0, len(cva), 512)])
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
