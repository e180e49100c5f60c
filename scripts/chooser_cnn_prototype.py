"""Session 35's prototype: a small CNN on the whole RGB crop as an illumination reference for the mode chooser.

The wrench's faces are light and dark grey under randomised light intensity; the fingers in the same
crop (dark links, white pads) are lit by the same lights. Two questions, each on the crops of the
datasets behind ``scripts/chooser_prototype.py``'s extracts (the object's depth points projected into
the crop give a 4th, mask channel):

``faces``: does a CNN tell a near-symmetric object's face toward the camera better than the colour
statistics of ``chooser_prototype.py faces`` (given the true view angle, as there)?
``fit``: the chooser of ``chooser_prototype.py fit`` with the CNN's 64-d embedding of the crop joined to
every candidate's features, trained end to end with the same expected-error loss.
``front``: two stages instead: a CNN regresses the cosine between the label side's normal and the view
direction (every default object has a label side, ``vihope_env/objects/procedural.py``), cross-fitted
on two halves of the train batches so that the chooser trains on out-of-fold predictions; the chooser
then gets that cosine ``c`` and ``c`` times each candidate's view direction in its object frame.
``--no-front`` fits the same chooser without them (the baseline on the same extracts). Session 36 built
``front`` into the chooser: :mod:`vihope.models.label_side`, ``vihope-chooser fit --label-side``.

    python scripts/chooser_cnn_prototype.py faces --train data/vihope_extra960,data/vihope_extra1080 --eval data/vihope_extra1200
    python scripts/chooser_cnn_prototype.py fit --train runs/s34/x960.npz:data/vihope_extra960:train \\
        --eval runs/s34/x1200.npz:data/vihope_extra1200:train --epochs 12
    python scripts/chooser_cnn_prototype.py front --train runs/s34/x960.npz:data/vihope_extra960:train,... \\
        --eval runs/s34/x1200.npz:data/vihope_extra1200:train
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))
from chooser_prototype import FRONT_AXES, _features  # noqa: E402

from vihope.data.dataset import VisuoTactileDataset  # noqa: E402
from vihope.metrics import clustered_mean_ci95  # noqa: E402
from vihope.models.label_side import LabelSideNet, crop_cnn, label_cosines  # noqa: E402
from vihope.train.label_side_fit import dataset_crops, predict_label_side, train_fold  # noqa: E402
from vihope.train.chooser_fit import _column_statistics  # noqa: E402


crops = dataset_crops      # (B, 4, S, S) uint8: the RGB crop and a mask of the pixels the depth points project to
_as_input = LabelSideNet.as_input


def _cosines(q: np.ndarray, t: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """``(B,)`` float32 :func:`~vihope.models.label_side.label_cosines` of numpy poses and ``(B, 3)`` axes."""
    return label_cosines(*(torch.from_numpy(np.ascontiguousarray(a, np.float64)) for a in (q, t, axes))).numpy()


def _face_set(root: str, split: str, name: str, front: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    ds = VisuoTactileDataset(root, split, compute_targets=False)
    rows = np.flatnonzero(ds.data["object_id"].numpy() == list(ds.object_names).index(name))
    pose = ds.data["pose"][rows].double().numpy()
    cos = _cosines(pose[:, 3:], pose[:, :3], np.repeat(front[None], len(rows), 0))
    return crops(ds, rows), torch.tensor(np.abs(cos), dtype=torch.float32)[:, None], torch.tensor(cos > 0).float()


def faces(args: argparse.Namespace) -> None:
    front = np.array(FRONT_AXES[args.object] if args.front_axis is None else [float(v) for v in args.front_axis.split(",")])
    parts = [_face_set(r, args.split, args.object, front) for r in args.train.split(",")]
    x, ac, y = (torch.cat([p[i] for p in parts]) for i in range(3))
    xv, acv, yv = _face_set(args.eval, args.split, args.object, front)
    torch.manual_seed(0)
    cnn, head = crop_cnn(32, 128), nn.Sequential(nn.Linear(129, 64), nn.ReLU(), nn.Linear(64, 1))
    params = list(cnn.parameters()) + list(head.parameters())
    per_epoch = max(1, len(x) // 128)
    opt = torch.optim.AdamW(params, 2e-3, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, 2e-3, total_steps=args.epochs * per_epoch)
    gen = torch.Generator().manual_seed(0)
    for _ in range(args.epochs):
        cnn.train()
        perm = torch.randperm(len(x), generator=gen)
        for i in range(per_epoch):
            r = perm[i * 128:(i + 1) * 128]
            logit = head(torch.cat([cnn(_as_input(x[r])), ac[r]], 1))[:, 0]
            loss = nn.functional.binary_cross_entropy_with_logits(logit, y[r])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    cnn.eval()
    with torch.no_grad():
        logit = torch.cat([head(torch.cat([cnn(_as_input(xv[i:i + 512])), acv[i:i + 512]], 1))[:, 0]
                           for i in range(0, len(xv), 512)])
    right, a = ((logit > 0).float() == yv).numpy(), acv[:, 0].numpy()
    bins = [(0.0, 0.15), (0.15, 0.3), (0.3, 0.6), (0.6, 1.01)]
    per = ", ".join(f"|cos| {lo}-{hi} {right[(a >= lo) & (a < hi)].mean():.0%}" for lo, hi in bins)
    print(f"{args.object}: face told on {right.mean():.1%} of {len(right)} held-out frames ({len(x)} train); {per}")


def _train_expected_error(scores, params, n: int, errors: torch.Tensor, valid: torch.Tensor, epochs: int) -> None:
    """The chooser's loss (expected Angular-S of the softmax over candidates) minimised over ``n`` frames:
    ``scores(rows)`` gives ``(len(rows), K)``; AdamW, one-cycle 1e-3, batches of 256, seed 0."""
    batch = min(256, n)
    per_epoch = n // batch
    opt = torch.optim.AdamW(params, 1e-3, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, 1e-3, total_steps=epochs * per_epoch)
    gen = torch.Generator().manual_seed(0)
    for _ in range(epochs):
        perm = torch.randperm(n, generator=gen)
        for i in range(per_epoch):
            r = perm[i * batch:(i + 1) * batch]
            w = torch.softmax(scores(r).masked_fill(~valid[r], -1e9), 1)
            loss = (w * errors[r]).sum(1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()


def _report(spec: str, d: dict, scores: torch.Tensor) -> None:
    """The chosen candidates' Angular-S on an extract against its first mode, paired by trajectory, per object."""
    pick = scores.masked_fill(~torch.from_numpy(d["valid"]), -1e9).argmax(1).numpy()
    chosen = d["err"][np.arange(len(pick)), pick]
    diff, half, n = clustered_mean_ci95(chosen - d["err"][:, 0], d["oid"] * 10**6 + d["traj"])
    print(f"{spec}: first {d['err'][:, 0].mean():.3f} chosen {chosen.mean():.3f} (paired {diff:+.3f} +- "
          f"{half:.3f}, {n} trajectories), best of {d['err'].shape[1]} {d['err'].min(1).mean():.3f}")
    print("  " + ", ".join(f"{d['names'][o]} {chosen[d['oid'] == o].mean():.1f}" for o in np.unique(d["oid"])))


class CropChooser(nn.Module):
    """The prototype chooser's MLP on each candidate's features joined with the crop's CNN embedding."""

    def __init__(self, features: int, embedding: int = 64) -> None:
        super().__init__()
        self.cnn = crop_cnn(32, embedding)
        self.mlp = nn.Sequential(nn.Linear(features + embedding, 256), nn.ReLU(), nn.Dropout(0.1),
                                 nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 1))

    def forward(self, x: torch.Tensor, img: torch.Tensor) -> torch.Tensor:
        e = self.cnn(_as_input(img))
        return self.mlp(torch.cat([x, e[:, None].expand(-1, x.shape[1], -1)], 2))[..., 0]


def _chooser_set(spec: str) -> tuple[torch.Tensor, dict, torch.Tensor]:
    npz, root, split = spec.split(":")
    d = dict(np.load(npz))
    return torch.from_numpy(_features(d, 8, set())), d, crops(VisuoTactileDataset(root, split, compute_targets=False))


def fit(args: argparse.Namespace) -> None:
    t0 = time.time()
    feats, imgs, errs, valids = [], [], [], []
    for spec in args.train.split(","):
        f, d, c = _chooser_set(spec)
        feats.append(f)
        imgs.append(c)
        errs.append(d["err"])
        valids.append(d["valid"])
    x, img = torch.cat(feats), torch.cat(imgs)
    del feats, imgs
    e, v = torch.from_numpy(np.concatenate(errs)).float(), torch.from_numpy(np.concatenate(valids))
    mean, std = _column_statistics(x.reshape(-1, x.shape[-1]))
    mean, std = mean.float(), (std + 1e-3).float()
    for s in range(0, len(x), 8192):       # standardised in place: one copy of the features
        x[s:s + 8192] -= mean
        x[s:s + 8192] /= std
    print(f"{len(x)} frames, inputs in {time.time() - t0:.0f} s", flush=True)
    torch.manual_seed(0)
    net = CropChooser(x.shape[-1])
    net.train()
    _train_expected_error(lambda r: net(x[r], img[r]), net.parameters(), len(x), e, v, args.epochs)
    net.eval()
    print(f"trained in {time.time() - t0:.0f} s")
    for spec in args.eval.split(","):
        f, d, c = _chooser_set(spec)
        with torch.no_grad():
            scores = torch.cat([net((f[i:i + 512] - mean) / std, c[i:i + 512]) for i in range(0, len(f), 512)])
        _report(spec, d, scores)


def _label_cos(d: dict, axis: np.ndarray | None = None) -> np.ndarray:
    """``(B,)`` cosine between each frame's label-side normal (``axis`` for every object, else each default
    object's own) and the direction to the camera (object frame)."""
    from vihope_env.objects import load_object

    axes = np.array([axis if axis is not None else load_object(str(n)).label_axis for n in d["names"]], np.float64)
    return _cosines(d["q_true"], d["t_true"], axes[d["oid"]])


def _train_front_cnn(img: torch.Tensor, target: torch.Tensor, epochs: int, seed: int) -> LabelSideNet:
    """One CNN (a one-fold :class:`LabelSideNet`, initialised from ``seed``) trained on all of ``img``."""
    torch.manual_seed(seed)
    net = LabelSideNet(folds=1)
    train_fold(net, 0, img, target, np.arange(len(img)), epochs, seed)
    return net.eval()


def _predict_front(nets: list[LabelSideNet], img: torch.Tensor) -> np.ndarray:
    return torch.stack([predict_label_side(n, img) for n in nets]).mean(0).numpy()


def _with_front(f: np.ndarray, c: np.ndarray, cells: int) -> np.ndarray:
    view = f[:, :, 4 * cells ** 3:4 * cells ** 3 + 3]
    k = f.shape[1]
    return np.concatenate([f, np.repeat(c[:, None, None], k, 1), view * c[:, None, None]], 2).astype(np.float32)


def front(args: argparse.Namespace) -> None:
    t0 = time.time()
    axis = None if args.front_axis is None else np.array([float(v) for v in args.front_axis.split(",")])
    sets = []
    for spec in args.train.split(","):
        npz, root, split = spec.split(":")
        d = dict(np.load(npz))
        sets.append((d, None if args.no_front else crops(VisuoTactileDataset(root, split, compute_targets=False))))
    evals = []
    for spec in args.eval.split(","):
        npz, root, split = spec.split(":")
        d = dict(np.load(npz))
        evals.append((spec, d, None if args.no_front else crops(VisuoTactileDataset(root, split, compute_targets=False))))
    if args.no_front:
        c_train = [None] * len(sets)
        c_eval = [None] * len(evals)
    else:
        halves = [list(range(0, len(sets), 2)), list(range(1, len(sets), 2))]
        cnns, c_train = [], [None] * len(sets)
        for h, rows in enumerate(halves):
            img = torch.cat([sets[i][1] for i in rows])
            target = torch.from_numpy(np.concatenate([_label_cos(sets[i][0], axis) for i in rows])).float()
            cnns.append(_train_front_cnn(img, target, args.cnn_epochs, h))
            del img
            print(f"front CNN {h} trained on {len(target)} frames, {time.time() - t0:.0f} s", flush=True)
        for h, rows in enumerate(halves):
            for i in halves[1 - h]:
                c_train[i] = _predict_front([cnns[h]], sets[i][1])
        c_eval = [_predict_front(cnns, img) for _, _, img in evals]
        for (spec, d, _), c in zip(evals, c_eval):
            cos = _label_cos(d, axis)
            wrench = d["oid"] == list(d["names"]).index("adjustable_wrench") if "adjustable_wrench" in d["names"] else None
            sign = np.sign(c) == np.sign(cos)
            print(f"{spec}: label side's sign right on {sign.mean():.1%}"
                  + ("" if wrench is None else f" (wrench {sign[wrench].mean():.1%})"), flush=True)
    x = np.concatenate([_features(d, 8, set()) if c is None else _with_front(_features(d, 8, set()), c, 8)
                        for (d, _), c in zip(sets, c_train)])
    e = torch.from_numpy(np.concatenate([d["err"] for d, _ in sets])).float()
    v = torch.from_numpy(np.concatenate([d["valid"] for d, _ in sets]))
    sets = [(d, None) for d, _ in sets]
    mean, std = x.reshape(-1, x.shape[-1]).mean(0), x.reshape(-1, x.shape[-1]).std(0) + 1e-3
    x -= mean
    x /= std
    xs = torch.from_numpy(x)
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(x.shape[-1], 256), nn.ReLU(), nn.Dropout(0.1), nn.Linear(256, 256), nn.ReLU(),
                        nn.Linear(256, 1))
    _train_expected_error(lambda r: net(xs[r])[..., 0], net.parameters(), len(xs), e, v, args.epochs)
    net.eval()
    print(f"chooser trained, {time.time() - t0:.0f} s")
    for (spec, d, _), c in zip(evals, c_eval):
        f = _features(d, 8, set()) if c is None else _with_front(_features(d, 8, set()), c, 8)
        with torch.no_grad():
            _report(spec, d, net(torch.from_numpy((f - mean) / std))[..., 0])

def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser("faces")
    c.add_argument("--train", required=True, help="dataset folders (their train split), comma-separated")
    c.add_argument("--eval", required=True, help="a dataset folder (its train split)")
    c.add_argument("--split", default="train")
    c.add_argument("--object", default="adjustable_wrench")
    c.add_argument("--front-axis", default=None, help="x,y,z of the label side (default: the default object's)")
    c.add_argument("--epochs", type=int, default=15)
    f = sub.add_parser("fit")
    f.add_argument("--train", required=True, help="extract.npz:dataset:split triples, comma-separated")
    f.add_argument("--eval", required=True, help="as --train")
    f.add_argument("--epochs", type=int, default=12)
    g = sub.add_parser("front")
    g.add_argument("--train", required=True, help="extract.npz:dataset:split triples, comma-separated (>= 2)")
    g.add_argument("--eval", required=True, help="as --train")
    g.add_argument("--cnn-epochs", type=int, default=5)
    g.add_argument("--epochs", type=int, default=20)
    g.add_argument("--no-front", action="store_true", help="the chooser without the label-side cosine")
    g.add_argument("--front-axis", default=None, help="x,y,z label side for every object (default: each default object's)")
    args = p.parse_args()
    torch.set_num_threads(2)
    {"faces": faces, "fit": fit, "front": front}[args.command](args)


if __name__ == "__main__":
    main()
