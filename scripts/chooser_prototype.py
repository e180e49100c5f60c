"""Session 34's prototype of the rotation-mode chooser: the figures behind its design (docs/results_history.md,
"Session 34: the mode chooser"). The shipped chooser is :mod:`vihope.models.mode_chooser`, fitted by
``vihope-chooser fit``; this script only reproduces the comparisons that chose its grid, data and inputs.

``extract``: per frame of a split, a checkpoint's three largest grid modes (their errors and descriptors),
its position, up to 256 visible depth points with their colours (a seeded subsample), the image feature
``f_i`` and the whole crop's colour statistics, into one ``.npz``.
``fit``: a chooser trained on extracted train files and scored on others, with optional extra inputs
(``--extra inter,fi,crop``: mean colour and colour-times-view products, ``f_i``, the crop statistics).
``faces``: how well a near-symmetric object's face toward the camera is told from the visible colours
given the true view angle (a small classifier; the wrench's light and dark grey faces vs the scissors').

    python scripts/chooser_prototype.py extract --data data/vihope_extra960 --split train --out runs/s34/x960.npz
    python scripts/chooser_prototype.py fit --train runs/s34/x960.npz,runs/s34/x1080.npz --eval runs/s34/x1200.npz --cells 8
    python scripts/chooser_prototype.py faces --train runs/s34/x960.npz,runs/s34/x1080.npz --eval runs/s34/x1200.npz
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from vihope.checkpoint import load_model
from vihope.data.dataset import VisuoTactileDataset
from vihope.geometry import quat_to_matrix
from vihope.metrics import clustered_mean_ci95
from vihope.models.color_grid import visible_colors
from vihope.models.inputs import image_tensor, model_cloud
from vihope.models.mode_chooser import candidate_features
from vihope.models.rotation_modes import top_modes
from vihope.train.validate import angular_sym_errors, eval_mode

#: Label-side axes (object frame) of the default near-symmetric objects (vihope_env/objects/procedural.py).
FRONT_AXES = {"adjustable_wrench": (0.0, 0.0, 1.0), "scissors": (0.0, 0.0, 1.0), "mustard_bottle": (1.0, 0.0, 0.0)}


def extract(args: argparse.Namespace) -> None:
    model, mc, _, _ = load_model(args.checkpoint)
    ds = VisuoTactileDataset(args.data, args.split, compute_targets=False, voxel=mc.voxel)
    rng, keep = np.random.default_rng(0), args.points
    cols: dict[str, list] = {k: [] for k in ("t_est", "modes", "per", "valid", "pts", "rgb", "npts", "fi", "crop")}
    with torch.no_grad(), eval_mode(model):
        for s in range(0, len(ds), 256):
            batch = ds.batch(np.arange(s, min(s + 256, len(ds))))
            enc = model.encode_inputs(batch)
            feats = model.head_features(model.complete(enc["latent_partial"], enc["image_feature"]), enc)
            position, probs = model.heads(feats, enc["mu"], enc["sigma"], probabilities=True)
            modes, per, valid = top_modes(probs.numpy(), mc.rotation_bins, args.candidates)
            image = image_tensor(batch["rgb_crop"])
            pts, vis, _, rgb = visible_colors(batch, model_cloud(batch, mc), image)
            sp, sc = np.zeros((len(pts), keep, 3), np.float32), np.zeros((len(pts), keep, 3), np.float32)
            count = np.zeros(len(pts), np.int32)
            for b in range(len(pts)):
                idx = np.flatnonzero(vis[b].numpy())
                if len(idx) > keep:
                    idx = np.sort(rng.choice(idx, keep, replace=False))
                count[b] = len(idx)
                sp[b, :len(idx)], sc[b, :len(idx)] = pts[b, idx].numpy(), rgb[b, idx].numpy()
            flat = image.flatten(2)
            quantiles = torch.quantile(flat.mean(1), torch.tensor([0.05, 0.25, 0.5, 0.75, 0.95]), dim=1).T
            for k, v in (("t_est", position.double().numpy()), ("modes", modes), ("per", per), ("valid", valid),
                         ("pts", sp), ("rgb", sc), ("npts", count), ("fi", enc["image_feature"].numpy()),
                         ("crop", torch.cat([flat.mean(2), flat.std(2), quantiles], 1).numpy())):
                cols[k].append(v)
    d = {k: np.concatenate(v) for k, v in cols.items()}
    q_true, oid = ds.data["pose"][:, 3:].double().numpy(), ds.data["object_id"].numpy()
    d["err"] = np.stack([angular_sym_errors(q_true, d["modes"][:, j], oid, ds.library.symmetries)
                         for j in range(args.candidates)], 1)
    d.update(q_true=q_true, t_true=ds.data["pose"][:, :3].double().numpy(), oid=oid,
             traj=ds.data["traj_seed"].numpy().astype(np.int64), names=np.array(ds.object_names))
    np.savez(args.out, **d)
    print(f"{args.out}: {len(oid)} frames; first mode {d['err'][:, 0].mean():.3f} deg, best of two "
          f"{d['err'][:, :2].min(1).mean():.3f}, best of {d['err'].shape[1]} {d['err'].min(1).mean():.3f}")


def _features(d: dict, cells: int, extra: set[str]) -> np.ndarray:
    """``(B, K, F)``: :func:`candidate_features` of the extracted points, with the ``extra`` inputs appended."""
    t = torch.from_numpy(d["t_est"])
    valid = torch.from_numpy(np.arange(d["pts"].shape[1])[None] < d["npts"][:, None])
    f = candidate_features(torch.from_numpy(d["modes"]), torch.from_numpy(d["per"]), t, torch.from_numpy(d["pts"]),
                           valid, torch.from_numpy(d["rgb"]), cells, 0.12).numpy()
    parts = [f]
    if "inter" in extra:
        v = valid.numpy()[..., None]
        mean = (d["rgb"] * v).sum(1) / np.maximum(v.sum(1), 1)
        view = f[:, :, 4 * cells ** 3:4 * cells ** 3 + 3]
        k = f.shape[1]
        parts += [np.repeat(mean[:, None], k, 1), (view[..., :, None] * mean[:, None, None, :]).reshape(len(f), k, 9)]
    for key in ("fi", "crop"):
        if key in extra:
            parts.append(np.repeat(d[key][:, None], f.shape[1], 1))
    return np.concatenate(parts, 2).astype(np.float32)


def fit(args: argparse.Namespace) -> None:
    extra = set(filter(None, args.extra.split(",")))
    train = [dict(np.load(p)) for p in args.train.split(",")]
    x = np.concatenate([_features(d, args.cells, extra) for d in train])
    e = torch.from_numpy(np.concatenate([d["err"] for d in train])).float()
    v = torch.from_numpy(np.concatenate([d["valid"] for d in train]))
    mean, std = x.reshape(-1, x.shape[-1]).mean(0), x.reshape(-1, x.shape[-1]).std(0) + 1e-3
    xs = torch.from_numpy((x - mean) / std)
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[-1], 256), torch.nn.ReLU(), torch.nn.Dropout(0.1),
                              torch.nn.Linear(256, 256), torch.nn.ReLU(), torch.nn.Linear(256, 1))
    batch = min(256, len(xs))
    steps = args.epochs * (len(xs) // batch)
    opt = torch.optim.AdamW(net.parameters(), 1e-3, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, 1e-3, total_steps=steps)
    gen = torch.Generator().manual_seed(0)
    for _ in range(args.epochs):
        perm = torch.randperm(len(xs), generator=gen)
        for i in range(len(xs) // batch):
            rows = perm[i * batch:(i + 1) * batch]
            w = torch.softmax(net(xs[rows])[..., 0].masked_fill(~v[rows], -1e9), 1)
            loss = (w * e[rows]).sum(1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    net.eval()
    for path in args.eval.split(","):
        d = dict(np.load(path))
        with torch.no_grad():
            s = net(torch.from_numpy((_features(d, args.cells, extra) - mean) / std))[..., 0]
        c = s.masked_fill(~torch.from_numpy(d["valid"]), -1e9).argmax(1).numpy()
        chosen = d["err"][np.arange(len(c)), c]
        diff, half, n = clustered_mean_ci95(chosen - d["err"][:, 0], d["oid"] * 10**6 + d["traj"])
        print(f"{path}: first {d['err'][:, 0].mean():.3f} chosen {chosen.mean():.3f} (paired {diff:+.3f} +- {half:.3f}, "
              f"{n} trajectories), best of {d['err'].shape[1]} {d['err'].min(1).mean():.3f}")
        print("  " + ", ".join(f"{d['names'][o]} {d['err'][d['oid'] == o, 0].mean():.1f} -> {chosen[d['oid'] == o].mean():.1f}"
                                for o in np.unique(d["oid"])))


def _face_data(d: dict, name: str, front: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    sel = d["oid"] == list(d["names"]).index(name)
    rot, t = quat_to_matrix(d["q_true"][sel]), d["t_true"][sel]
    cos = np.einsum("bij,j,bi->b", rot, front, -t / np.linalg.norm(t, axis=1, keepdims=True))
    valid = np.arange(d["pts"].shape[1])[None] < d["npts"][sel][:, None]
    rgb, n = d["rgb"][sel], np.maximum(valid.sum(1), 1)[:, None]
    mean = (rgb * valid[..., None]).sum(1) / n
    spread = np.sqrt((((rgb - mean[:, None]) ** 2) * valid[..., None]).sum(1) / n)
    lum = np.where(valid, rgb.mean(2), np.nan)
    quant = np.nan_to_num(np.stack([np.nanquantile(lum, q, axis=1) for q in (0.1, 0.5, 0.9)], 1))
    ac = np.abs(cos)[:, None]
    return np.concatenate([mean, spread, quant, ac, mean * ac], 1), (cos > 0).astype(np.float32), ac[:, 0]


def faces(args: argparse.Namespace) -> None:
    train = [dict(np.load(p)) for p in args.train.split(",")]
    held = dict(np.load(args.eval))
    for name in args.objects.split(","):
        front = np.array(FRONT_AXES[name] if args.front_axis is None else [float(v) for v in args.front_axis.split(",")])
        parts = [_face_data(d, name, front) for d in train]
        x, y = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
        xv, yv, acv = _face_data(held, name, front)
        mean, std = x.mean(0), x.std(0) + 1e-6
        torch.manual_seed(0)
        net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 64), torch.nn.ReLU(), torch.nn.Linear(64, 1))
        opt = torch.optim.Adam(net.parameters(), 1e-2)
        xt, yt = torch.tensor((x - mean) / std).float(), torch.tensor(y)
        for _ in range(500):
            opt.zero_grad()
            torch.nn.functional.binary_cross_entropy_with_logits(net(xt)[:, 0], yt).backward()
            opt.step()
        with torch.no_grad():
            right = (net(torch.tensor((xv - mean) / std).float())[:, 0].numpy() > 0) == (yv > 0)
        bins = [(0.0, 0.15), (0.15, 0.3), (0.3, 0.6), (0.6, 1.01)]
        per = ", ".join(f"|cos| {lo}-{hi} {right[(acv >= lo) & (acv < hi)].mean():.0%}" for lo, hi in bins)
        print(f"{name}: face told on {right.mean():.1%} of {len(right)} held-out frames; {per}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    e = sub.add_parser("extract")
    e.add_argument("--checkpoint", default="assets/checkpoints/vihope_default.pt")
    e.add_argument("--data", required=True)
    e.add_argument("--split", default="train")
    e.add_argument("--out", required=True)
    e.add_argument("--points", type=int, default=256)
    e.add_argument("--candidates", type=int, default=3, help="modes kept a frame (the shipped chooser: 3)")
    f = sub.add_parser("fit")
    f.add_argument("--train", required=True)
    f.add_argument("--eval", required=True)
    f.add_argument("--cells", type=int, default=8)
    f.add_argument("--epochs", type=int, default=20)
    f.add_argument("--extra", default="")
    c = sub.add_parser("faces")
    c.add_argument("--train", required=True)
    c.add_argument("--eval", required=True)
    c.add_argument("--objects", default="adjustable_wrench,scissors")
    c.add_argument("--front-axis", default=None, help="x,y,z of the label side for --objects (default: the defaults')")
    args = p.parse_args()
    torch.set_num_threads(2)
    {"extract": extract, "fit": fit, "faces": faces}[args.command](args)


if __name__ == "__main__":
    main()
