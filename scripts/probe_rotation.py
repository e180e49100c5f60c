"""Probes of where a ViHOPE checkpoint loses rotation (the model card's "where rotation is lost").

``heads``: fresh pose heads trained on a checkpoint's frozen head inputs (as the refit stage does,
60 epochs of 6,144 samples, cosine learning rate), scored per object on the val split. Variants:
``--latent true`` replaces the completed latent l̂^c by the encoding of the TRUE complete shape
(perfect completion: an upper bound of what better completion can give the heads);
``--hypotheses M`` trains M rotation hypotheses; ``--rotation-bins N`` heads that score a grid of
about N rotations (:mod:`vihope.models.rotation_bins`), with ``--hidden`` MLP widths (default: the
checkpoint's); ``--roll-copies K`` adds K rolled copies of the
train split (:mod:`vihope.train.roll_augment`); ``--surface G`` appends the depth cloud's surface
orientation (:mod:`vihope.models.surface_features`, per-cell normals on G^3 cells; 0 = global terms
alone), z-scored on the train split.

``face``: how well the frozen features tell which side of a near-symmetric object faces the camera
(its label side, ``front`` axis in the object frame), by a small classifier trained on the train
split and scored on val. That is the cue the heads need to tell a mustard bottle's front from its back.

``oracle``: the checkpoint's own heads on val, per object: Angular-S (mean, median and the share of
frames over 30 deg: gross errors against imprecision), its flip rate (> 90 deg),
and Angular-S with a perfect face decision (the best of the declared symmetry's rotations applied to
the estimate, for the near-symmetric objects, whose Angular-S does not fold them): how much of the
error a face classifier could take at most.

``decode``: the checkpoint's grid probabilities decoded by the mean shift alone and with the rotation
fit (:mod:`vihope.models.rotation_fit`), per object and paired over trajectories.

``modes``: the two largest modes of the grid probabilities, the better of them per frame (a perfect
choice), and a learned choice between them fitted on train seeds the heads never saw.

    python scripts/probe_rotation.py heads --data data/vihope_default [--latent true] [--hypotheses 2]
    python scripts/probe_rotation.py heads --data data/vihope_default --rotation-bins 4096 --hidden 512,256
    python scripts/probe_rotation.py face --data data/vihope_default [--checkpoint PATH]
    python scripts/probe_rotation.py oracle --data data/vihope_default [--checkpoint PATH]
    python scripts/probe_rotation.py decode --data data/vihope_default [--split test] [--modes 2] [--checkpoint PATH]
    python scripts/probe_rotation.py modes --data data/vihope_default --train-data data/vihope_extra960
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import torch

from vihope.checkpoint import load_model
from vihope.data.dataset import VisuoTactileDataset
from vihope.geometry import quat_multiply
from vihope.metrics import angular_error_deg, clustered_mean_ci95
from vihope.models.inputs import partial_cloud
from vihope.models.pose_heads import PoseHeads
from vihope.models.rotation_bins import probabilities_to_quat
from vihope.models.rotation_modes import top_modes
from vihope.models.surface_features import surface_feature
from vihope.models.rotation import quat_to_matrix_torch
from vihope.train.config import preset, stage_lr
from vihope.train.feature_cache import HeadFeatureCache, cached_pose_step, head_feature_cache
from vihope.train.head_stats import standardize_frozen_inputs
from vihope.train.roll_augment import random_roll_angles, roll_batch
from vihope.train.validate import angular_sym_errors

#: Label-side axes (object frame) of the near-symmetric default objects (vihope_env/objects/procedural.py).
FRONT_AXES = {"mustard_bottle": (1.0, 0.0, 0.0), "adjustable_wrench": (0.0, 0.0, 1.0), "scissors": (0.0, 0.0, 1.0)}


def _true_latents(model, ds: VisuoTactileDataset, cache: HeadFeatureCache) -> HeadFeatureCache:
    with torch.no_grad():
        lat = [model.encoder(ds.batch(np.arange(s, min(s + 128, len(cache))))["complete_voxels"].float())
               for s in range(0, len(cache), 128)]
    features = cache.features.clone()
    features[:, :model.config.latent_dim] = torch.cat(lat)
    return dataclasses.replace(cache, features=features)


def _surface(batch: dict[str, torch.Tensor], cells: int) -> torch.Tensor:
    return surface_feature(batch, partial_cloud(batch), cells)


def _with_surface(cache: HeadFeatureCache, ds: VisuoTactileDataset, cells: int) -> HeadFeatureCache:
    """``cache`` with :func:`vihope.models.surface_features.surface_feature` appended (same sample order)."""
    parts = [_surface(ds.batch(np.arange(s, min(s + 128, len(cache)))), cells)
             for s in range(0, len(cache), 128)]
    return dataclasses.replace(cache, features=torch.cat([cache.features, torch.cat(parts).float()], dim=1))


def _per_object(heads: PoseHeads, cache: HeadFeatureCache, ds: VisuoTactileDataset) -> dict[str, float]:
    """Angular-S (deg) per object, with ``mean``, ``median`` and ``over30`` (share of frames) over all."""
    with torch.no_grad():
        _, q = heads(cache.features, cache.mu, cache.sigma)
    oid = cache.object_id.numpy()
    errors = angular_sym_errors(cache.pose[:, 3:].double().numpy(), q.double().numpy(), oid, ds.library.symmetries)
    out = {ds.object_names[o]: float(errors[oid == o].mean()) for o in np.unique(oid)}
    out.update(mean=float(errors.mean()), median=float(np.median(errors)), over30=float(np.mean(errors > 30)))
    return out


def probe_heads(args: argparse.Namespace) -> None:
    model, mc, _, _ = load_model(args.checkpoint)
    tr, va = (VisuoTactileDataset(args.data, s, voxel=mc.voxel) for s in ("train", "val"))
    ctr, cva = head_feature_cache(model, tr), head_feature_cache(model, va)
    if args.latent == "true":
        ctr, cva = _true_latents(model, tr, ctr), _true_latents(model, va, cva)
    if args.roll_copies:
        g = torch.Generator().manual_seed(args.seed + 1)
        copies = [head_feature_cache(model, tr, transform=lambda b: roll_batch(
            b, random_roll_angles(b["pose"].shape[0], 180.0, g))) for _ in range(args.roll_copies)]
        ctr = HeadFeatureCache.concat([ctr, *copies])
    if args.surface >= 0:
        ctr, cva = _with_surface(ctr, tr, args.surface), _with_surface(cva, va, args.surface)
        mean, std = ctr.features.mean(0), ctr.features.std(0).clamp_min(1e-3)
        cut = model.heads.in_dim
        for c in (ctr, cva):   # z-score the surface columns here: the refit's 0.1 floor would shrink them
            c.features[:, cut:] = (c.features[:, cut:] - mean[cut:]) / std[cut:]
    torch.manual_seed(args.seed)
    hidden = mc.head_hidden if args.hidden is None else tuple(int(w) for w in args.hidden.split(","))
    representation = "bins" if args.rotation_bins else "6d"
    model.heads = PoseHeads(ctr.features.shape[1], hidden, representation, args.hypotheses,
                            bins=args.rotation_bins or mc.rotation_bins)
    standardize_frozen_inputs(model.heads, ctr.features[::max(1, len(ctr) // 4096)], model.head_geometry_columns)
    tc = preset("default")
    opt = torch.optim.Adam(model.heads.parameters(), lr=tc.lr_pose)
    gen = torch.Generator().manual_seed(args.seed)
    for epoch in range(args.epochs):
        for group in opt.param_groups:
            group["lr"] = stage_lr(tc.lr_pose, epoch, args.epochs, "cosine")
        idx = torch.randperm(len(ctr), generator=gen)[:tc.samples_per_epoch]
        for s in range(0, len(idx), tc.batch_size):
            cached_pose_step(model, ctr.batch(idx[s:s + tc.batch_size]), opt, tr.library, tc, gen)
    model.heads.eval()
    sel = torch.linspace(0, len(tr) - 1, 2048).long()
    train_sub = HeadFeatureCache(*(getattr(ctr, f.name)[sel] for f in dataclasses.fields(HeadFeatureCache)))
    for name, cache, ds in (("train (2,048 evenly spaced)", train_sub, tr), ("val", cva, va)):
        scores = _per_object(model.heads, cache, ds)
        print(f"{name}: Angular-S mean {scores.pop('mean'):.1f} deg (median {scores.pop('median'):.1f}, over 30 deg "
              f"{scores.pop('over30'):.1%}); per object " + ", ".join(f"{k} {v:.1f}" for k, v in scores.items()))


def probe_face(args: argparse.Namespace) -> None:
    model, mc, _, _ = load_model(args.checkpoint)
    tr, va = (VisuoTactileDataset(args.data, s, objects=list(FRONT_AXES), voxel=mc.voxel) for s in ("train", "val"))

    def labels(cache: HeadFeatureCache, ds: VisuoTactileDataset) -> torch.Tensor:
        front = torch.tensor([FRONT_AXES[ds.object_names[int(o)]] for o in cache.object_id])
        facing = (quat_to_matrix_torch(cache.pose[:, 3:]) @ front[..., None])[..., 0]
        return ((facing * -cache.pose[:, :3]).sum(dim=1) > 0).float()      # label side toward the camera

    ctr, cva = head_feature_cache(model, tr), head_feature_cache(model, va)
    ytr, yva = labels(ctr, tr), labels(cva, va)
    lat, width = mc.latent_dim, mc.image_feature_dim
    for name, cols in (("image feature f_i", slice(lat, lat + width)), ("all head inputs", slice(None))):
        xtr, xva = ctr.features[:, cols], cva.features[:, cols]
        mean, std = xtr.mean(0), xtr.std(0).clamp_min(1e-3)
        xtr, xva = (xtr - mean) / std, (xva - mean) / std
        torch.manual_seed(args.seed)
        net = torch.nn.Sequential(torch.nn.Linear(xtr.shape[1], 128), torch.nn.ReLU(), torch.nn.Linear(128, 1))
        opt = torch.optim.Adam(net.parameters(), 1e-3, weight_decay=1e-4)
        gen = torch.Generator().manual_seed(args.seed)
        for _ in range(30):
            perm = torch.randperm(len(xtr), generator=gen)
            for s in range(0, len(xtr), 64):
                b = perm[s:s + 64]
                loss = torch.nn.functional.binary_cross_entropy_with_logits(net(xtr[b])[:, 0], ytr[b])
                opt.zero_grad()
                loss.backward()
                opt.step()
        with torch.no_grad():
            right = ((net(xva)[:, 0] > 0).float() == yva)
        per = ", ".join(f"{va.object_names[o]} {float(right[cva.object_id == o].float().mean()):.0%}"
                        for o in va.object_ids)
        print(f"{name}: val accuracy {float(right.float().mean()):.0%} (label side toward the camera in "
              f"{float(yva.mean()):.0%} of val frames); per object {per}")


def probe_oracle(args: argparse.Namespace) -> None:
    model, mc, _, _ = load_model(args.checkpoint)
    va = VisuoTactileDataset(args.data, "val", compute_targets=False, voxel=mc.voxel)
    cache = head_feature_cache(model, va)
    with torch.no_grad():
        _, q = model.heads(cache.features, cache.mu, cache.sigma)
    q, q_true, oid = q.double().numpy(), cache.pose[:, 3:].double().numpy(), cache.object_id.numpy()
    errors = angular_sym_errors(q_true, q, oid, va.library.symmetries)
    best = errors.copy()
    for o in np.unique(oid):
        sym, sel = va.library.symmetries[int(o)], oid == o
        if sym.near_symmetric:   # the estimate turned by each symmetry rotation; the nearest to the truth
            turned = [angular_error_deg(q_true[sel], quat_multiply(q[sel], np.broadcast_to(r, q[sel].shape)))
                      for r in sym.rotations()]
            best[sel] = np.min(turned, axis=0)
        print(f"{va.object_names[int(o)]:18s} Angular-S {errors[sel].mean():5.1f} deg (median {np.median(errors[sel]):5.1f}, "
              f"over 30 deg {np.mean(errors[sel] > 30):4.0%}), flips {np.mean(errors[sel] > 90):4.0%}, "
              f"perfect face {best[sel].mean():5.1f} deg")
    print(f"val ({len(errors)} frames): Angular-S {errors.mean():.2f} deg (median {np.median(errors):.2f}, over 30 deg "
          f"{np.mean(errors > 30):.1%}), flips {np.mean(errors > 90):.1%}; with a perfect face decision {best.mean():.2f} deg")


def probe_decode(args: argparse.Namespace) -> None:
    """The checkpoint's averaged grid probabilities decoded two ways, on one split: the mean shift
    alone (``fit=False``, releases 19-21 as first shipped) and with the rotation fit
    (:mod:`vihope.models.rotation_fit`, the default since session 33); per object, and paired."""
    model, mc, _, _ = load_model(args.checkpoint)
    if mc.rotation_representation != "bins":
        raise SystemExit(f"decode: {args.checkpoint} regresses its rotation ({mc.rotation_representation!r}); "
                         "only grid heads ('bins') are decoded")
    ds = VisuoTactileDataset(args.data, args.split, compute_targets=False, voxel=mc.voxel)
    cache = head_feature_cache(model, ds)
    with torch.no_grad():
        _, probs = model.heads.rotation_probabilities(cache.features, cache.mu, cache.sigma)   # members' mean
    q_true, oid = cache.pose[:, 3:].double().numpy(), cache.object_id.numpy()
    groups = oid * 10**6 + ds.data["traj_seed"].numpy().astype(np.int64)
    shift, fit = (angular_sym_errors(q_true, probabilities_to_quat(probs, mc.rotation_bins, fit=f).numpy(), oid,
                                     ds.library.symmetries) for f in (False, True))
    for o in np.unique(oid):
        sel = oid == o
        print(f"{ds.object_names[int(o)]:18s} Angular-S mean shift {shift[sel].mean():5.1f} deg, fitted {fit[sel].mean():5.1f} "
              f"(median {np.median(shift[sel]):4.1f} -> {np.median(fit[sel]):4.1f})")
    diff, half, n = clustered_mean_ci95(fit - shift, groups)
    print(f"{args.split} ({len(fit)} frames, {n} trajectories): Angular-S {shift.mean():.3f} -> {fit.mean():.3f} deg "
          f"(median {np.median(shift):.2f} -> {np.median(fit):.2f}; paired {diff:+.3f} +- {half:.3f}, 95% over trajectories)")
    if args.modes > 1:     # tried in session 33, not shipped: the mode of least expected error
        least = angular_sym_errors(q_true, _least_expected_error(probs.numpy(), mc.rotation_bins, args.modes), oid,
                                   ds.library.symmetries)
        diff, half, _ = clustered_mean_ci95(least - fit, groups)
        print(f"least expected error among {args.modes} modes: Angular-S {least.mean():.3f} deg "
              f"(paired against the fit {diff:+.3f} +- {half:.3f})")
        for o in np.unique(oid):
            sel = oid == o
            d, h, _ = clustered_mean_ci95(least[sel] - fit[sel], groups[sel])
            print(f"  {ds.object_names[int(o)]:18s} {d:+.2f} +- {h:.2f} deg")


def _least_expected_error(p: np.ndarray, bins: int, modes: int) -> np.ndarray:
    """``(B, 4)``: of :func:`~vihope.models.rotation_modes.top_modes`' ``modes`` largest modes, the one whose expected angle to the
    grid under ``p`` is least."""
    found, per, valid = top_modes(p, bins, modes)
    expected = np.where(valid, per[:, :, 2], np.inf)
    return found[np.arange(len(p)), expected.argmin(axis=1)]


def probe_modes(args: argparse.Namespace) -> None:
    """Whether a learned rule can choose between the two largest modes of the grid probabilities
    (tried in session 33, not shipped). Both modes from :func:`~vihope.models.rotation_modes.top_modes`; the
    rule is a cost-weighted logistic regression (weight: the angle the choice is worth) on each
    mode's log peak, log mass and expected error, their differences and the modes' angle apart,
    fitted on ``--train-data``'s train splits (comma-separated; seeds the heads never saw) and scored on ``--data``'s
    ``--split``. Also prints the better of the two modes per frame: what a perfect choice would give."""
    model, mc, _, _ = load_model(args.checkpoint)
    if mc.rotation_representation != "bins" or mc.head_members < 2:
        raise SystemExit(f"modes: {args.checkpoint} is not a grid-head ensemble")
    if args.train_data is None:
        raise SystemExit("modes: --train-data (a dataset of train seeds the heads never saw) is required")

    def scored(root: str, split: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        ds = VisuoTactileDataset(root, split, compute_targets=False, voxel=mc.voxel)
        cache = head_feature_cache(model, ds)
        with torch.no_grad():
            probs = model.heads.rotation_probabilities(cache.features, cache.mu, cache.sigma)[1].numpy()
        modes, desc = _two_modes(probs, mc.rotation_bins)
        q_true, oid = cache.pose[:, 3:].double().numpy(), cache.object_id.numpy()
        err = np.stack([angular_sym_errors(q_true, modes[:, j], oid, ds.library.symmetries) for j in (0, 1)], 1)
        groups = oid * 10**6 + ds.data["traj_seed"].numpy().astype(np.int64)
        if args.chooser == "mlp":
            desc = np.concatenate([desc, cache.features.double().numpy()], 1)
        return desc, err, groups, oid, np.array(ds.object_names)

    fitted = [scored(root, "train") for root in args.train_data.split(",")]
    x_tr, e_tr = np.concatenate([f[0] for f in fitted]), np.concatenate([f[1] for f in fitted])
    x_va, e_va, groups, oid, names = scored(args.data, args.split)
    mean, std = x_tr.mean(0), x_tr.std(0) + 1e-6
    x, y = torch.from_numpy((x_tr - mean) / std).float(), torch.from_numpy((e_tr[:, 1] < e_tr[:, 0]).astype(np.float32))
    w = torch.from_numpy(np.abs(e_tr[:, 1] - e_tr[:, 0]).astype(np.float32))
    print(f"{args.split}: first mode {e_va[:, 0].mean():.3f} deg, the better of two {e_va.min(1).mean():.3f} deg")
    for l2 in ((1e-3,) if args.chooser == "mlp" else (1e-1, 1e-2, 1e-3)):
        if args.chooser == "mlp":        # 900 inputs -> 64 -> 1, Adam, weight decay l2, 400 full-batch steps
            torch.manual_seed(0)
            lin = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 64), torch.nn.ReLU(), torch.nn.Linear(64, 1))
            adam = torch.optim.Adam(lin.parameters(), lr=1e-3, weight_decay=l2)
            for _ in range(400):
                adam.zero_grad()
                loss = (w * torch.nn.functional.binary_cross_entropy_with_logits(lin(x)[:, 0], y, reduction="none")).sum()
                (loss / w.sum()).backward()
                adam.step()
        else:
            lin = torch.nn.Linear(x.shape[1], 1)
            opt = torch.optim.LBFGS(lin.parameters(), max_iter=200)

            def closure() -> torch.Tensor:
                opt.zero_grad()
                loss = (w * torch.nn.functional.binary_cross_entropy_with_logits(lin(x)[:, 0], y, reduction="none")).sum()
                loss = loss / w.sum() + l2 * (lin.weight ** 2).sum()
                loss.backward()
                return loss

            opt.step(closure)
        with torch.no_grad():
            switch = lin(torch.from_numpy((x_va - mean) / std).float())[:, 0].numpy() > 0
        chosen = np.where(switch, e_va[:, 1], e_va[:, 0])
        d, h, _ = clustered_mean_ci95(chosen - e_va[:, 0], groups)
        per = ", ".join(f"{names[o]} {(chosen - e_va[:, 0])[oid == o].mean():+.1f}" for o in np.unique(oid))
        print(f"l2 {l2:g}: {e_va[:, 0].mean():.3f} -> {chosen.mean():.3f} deg (paired {d:+.3f} +- {h:.3f}), "
              f"switched {switch.mean():.1%}; {per}")


def _two_modes(p: np.ndarray, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """``(B, 2, 4)`` :func:`~vihope.models.rotation_modes.top_modes`' two largest modes and ``(B, 10)`` descriptors: per mode log
    peak, log mass, expected angle; their differences; the angle between the modes."""
    modes, per, _ = top_modes(p, bins, 2)
    apart_rad = 2.0 * np.arccos(np.minimum(np.abs((modes[:, 0] * modes[:, 1]).sum(1)), 1.0))
    return modes, np.concatenate([per[:, 0], per[:, 1], per[:, 1] - per[:, 0], apart_rad[:, None]], 1)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("probe", choices=("heads", "face", "oracle", "decode", "modes"))
    p.add_argument("--chooser", choices=("linear", "mlp"), default="linear",
                   help="modes: a logistic regression on the modes' descriptors (three regularisations), or an MLP "
                        "that also reads the heads' input features")
    p.add_argument("--train-data", default=None, help="modes: datasets (comma-separated) whose train splits the heads never saw")
    p.add_argument("--split", default="val", help="decode: the split to score (default val)")
    p.add_argument("--modes", type=int, default=0,
                   help="decode: also the least-expected-error choice among this many modes (tried, not shipped)")
    p.add_argument("--data", required=True)
    p.add_argument("--checkpoint", default="assets/checkpoints/vihope_default.pt")
    p.add_argument("--latent", choices=("predicted", "true"), default="predicted")
    p.add_argument("--hypotheses", type=int, default=1)
    p.add_argument("--rotation-bins", type=int, default=0,
                   help="heads: score a grid of about this many rotations (vihope.models.rotation_bins; "
                        "default 0 = regress a 6-D rotation)")
    p.add_argument("--hidden", default=None,
                   help="heads: hidden widths of the fresh MLPs, comma-separated (default: the checkpoint's)")
    p.add_argument("--roll-copies", type=int, default=0)
    p.add_argument("--surface", type=int, default=-1,
                   help="append the depth cloud's surface orientation (vihope.models.surface_features) with this "
                        "many cells per axis for per-cell normals (0 = global only; -1 = off)")
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    {"heads": probe_heads, "face": probe_face, "oracle": probe_oracle, "decode": probe_decode,
     "modes": probe_modes}[args.probe](args)


if __name__ == "__main__":
    main()
