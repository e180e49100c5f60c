"""Cross-fit the mode chooser's label-side CNNs (:mod:`vihope.models.label_side`; ``vihope-chooser fit --label-side``).

Per frame: the crop (:func:`~vihope.models.label_side.label_side_crops`) and the target ``c``, the
cosine between the object's label axis (``ObjectLibrary.label_axes``) and the direction to the
camera at the true pose. Frames are split into :data:`~vihope.models.label_side.LABEL_SIDE_FOLDS`
folds by trajectory seed (``traj_seed % folds``: frames of one trajectory stay together); CNN ``f``
trains on fold ``f`` (mean squared error of ``tanh`` output against ``c``; AdamW, one-cycle
learning rate, batches of 128). Each frame's out-of-fold ``c`` is the mean of the CNNs that did not
see it: the chooser trains on those, so that it learns how far to trust ``c`` on unseen frames.

Example::

    crops, cos, known, traj = label_side_data(dataset)
    net, out_of_fold, history = cross_fit_label_side(crops, cos, known, traj, epochs=5, seed=0)
    inputs = with_label_side(chooser_inputs(model, dataset, 3, 8, 0.12), out_of_fold, cells=8)
"""

from __future__ import annotations

import numpy as np
import torch
from tqdm import tqdm

from vihope.data.dataset import VisuoTactileDataset
from vihope.models.label_side import LABEL_SIDE_FOLDS, LabelSideNet, label_cosines, label_side_columns, label_side_crops
from vihope.train.chooser_fit import ChooserInputs

__all__ = ["dataset_crops", "label_side_data", "train_fold", "cross_fit_label_side", "out_of_fold_label_side",
           "predict_label_side", "with_label_side", "label_side_inputs"]

_CROP_KEYS = ("rgb_crop", "depth_points", "depth_count", "K", "crop_box")


def dataset_crops(dataset: VisuoTactileDataset, rows: np.ndarray | None = None) -> torch.Tensor:
    """``(N, 4, S, S)`` uint8 :func:`~vihope.models.label_side.label_side_crops` of the dataset's frames
    (``rows``, or all)."""
    data = dataset.data if rows is None else {k: dataset.data[k][rows] for k in _CROP_KEYS}
    return label_side_crops({k: data[k] for k in _CROP_KEYS})


def label_side_data(dataset: VisuoTactileDataset) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, np.ndarray]:
    """``(crops (N, 4, S, S) uint8, c (N,) float32, known (N,) bool, traj_seed (N,) int64)`` of every frame;
    ``known`` is False (and ``c`` 0) for objects whose label axis the folder does not give.

    Raises:
        ValueError: no object of the dataset has a label axis (a folder written before they were
            stored: ``python scripts/add_label_axes.py ROOT`` adds the default objects').
    """
    axes = dataset.library.label_axes
    if not bool((axes.norm(dim=1) > 0).any()):
        raise ValueError(f"dataset {dataset.root} gives no object a label axis (objects.npz has no label_axis_*); "
                         f"add the default objects' with: python scripts/add_label_axes.py {dataset.root}")
    data = dataset.data
    frame_axes = axes[data["object_id"].long()]
    known = frame_axes.norm(dim=1) > 0
    pose = data["pose"]
    cos = torch.where(known, label_cosines(pose[:, 3:], pose[:, :3], frame_axes), torch.zeros(len(known)))
    return dataset_crops(dataset), cos.float(), known, data["traj_seed"].numpy().astype(np.int64)


def train_fold(net: LabelSideNet, index: int, crops: torch.Tensor, target: torch.Tensor, rows: np.ndarray,
               epochs: int, seed: int, batch_size: int = 128, lr: float = 2e-3, progress: bool = False) -> list[float]:
    """Train ``net``'s CNN ``index`` on ``crops[rows]`` against ``target[rows]`` (mean squared error of
    its ``tanh`` output; AdamW, weight decay 1e-4, one-cycle learning rate peaking at ``lr``; batches
    drawn from ``seed``); returns the per-epoch mean loss and leaves the CNN in eval mode."""
    cnn = net.cnns[index]
    batch = min(batch_size, len(rows))
    per_epoch = len(rows) // batch
    opt = torch.optim.AdamW(cnn.parameters(), lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=epochs * per_epoch)
    gen = torch.Generator().manual_seed(seed)
    order = torch.from_numpy(rows)
    losses = []
    cnn.train()
    for _ in tqdm(range(epochs), desc=f"label side {index}", disable=not progress):
        perm, total = order[torch.randperm(len(order), generator=gen)], 0.0
        for i in range(per_epoch):
            r = perm[i * batch:(i + 1) * batch]
            loss = ((net.fold(index, crops[r]) - target[r]) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item()
        losses.append(total / per_epoch)
    cnn.eval()
    return losses


def cross_fit_label_side(crops: torch.Tensor, cosine: torch.Tensor, known: torch.Tensor, traj_seed: np.ndarray,
                         epochs: int = 5, seed: int = 0, batch_size: int = 128, lr: float = 2e-3,
                         folds: int = LABEL_SIDE_FOLDS, progress: bool = False
                         ) -> tuple[LabelSideNet, torch.Tensor, list[dict[str, float]]]:
    """``(net in eval mode, out-of-fold c (N,), history)`` (module docstring); ``history`` holds each
    fold's per-epoch training loss. Every draw from ``seed`` (the global torch RNG state is restored).

    Raises:
        ValueError: mismatched lengths, ``epochs < 1``, or a fold with fewer than two frames with a label axis.
    """
    n = len(crops)
    if not (len(cosine) == len(known) == len(traj_seed) == n):
        raise ValueError(f"cross_fit_label_side: crops, cosine, known and traj_seed need one row per frame, got "
                         f"{n}, {len(cosine)}, {len(known)}, {len(traj_seed)}")
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise ValueError(f"epochs must be a positive integer, got {epochs!r}")
    fold = np.asarray(traj_seed) % folds
    usable = known.numpy()
    history = []
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = LabelSideNet(folds)
        for f in range(folds):
            rows = np.flatnonzero((fold == f) & usable)
            if len(rows) < 2:
                raise ValueError(f"label-side fold {f} (trajectory seeds = {f} mod {folds}) has {len(rows)} frames "
                                 "with a label axis; it needs at least 2: give more trajectories")
            losses = train_fold(net, f, crops, cosine, rows, epochs, seed + f, batch_size, lr, progress)
            history.append({"fold": f, "frames": int(len(rows)), "loss": losses})
    net.eval()
    return net, out_of_fold_label_side(net, crops, traj_seed), history


@torch.no_grad()
def out_of_fold_label_side(net: LabelSideNet, crops: torch.Tensor, traj_seed: np.ndarray, batch_size: int = 512
                           ) -> torch.Tensor:
    """``(N,)`` each frame's ``c`` from the mean of the CNNs not trained on its fold (``traj_seed % folds``):
    what :func:`cross_fit_label_side` returns for the frames it was fitted on."""
    folds = len(net.cnns)
    fold = np.asarray(traj_seed) % folds
    was = net.training
    net.eval()
    out = torch.zeros(len(crops))
    for f in range(folds):
        rows = np.flatnonzero(fold == f)
        others = [g for g in range(folds) if g != f]
        for s in range(0, len(rows), batch_size):
            r = torch.from_numpy(rows[s:s + batch_size])
            out[r] = torch.stack([net.fold(g, crops[r]) for g in others]).mean(0)
    net.train(was)
    return out


@torch.no_grad()
def predict_label_side(net: LabelSideNet, crops: torch.Tensor, batch_size: int = 512) -> torch.Tensor:
    """``(N,)`` mean ``c`` of the net's CNNs (eval mode) on ``crops (N, 4, S, S)`` uint8."""
    was = net.training
    net.eval()
    out = torch.cat([net(crops[s:s + batch_size]) for s in range(0, len(crops), batch_size)]) if len(crops) \
        else torch.zeros(0)
    net.train(was)
    return out


def with_label_side(inputs: ChooserInputs, cosine: torch.Tensor, cells: int, chunk: int = 8192) -> ChooserInputs:
    """``inputs`` with :func:`~vihope.models.label_side.label_side_columns` appended to its features
    (same storage dtype; built in chunks)."""
    if cosine.shape != (len(inputs),):
        raise ValueError(f"with_label_side: expected one cosine per frame ({len(inputs)},), got {tuple(cosine.shape)}")
    features = torch.cat([label_side_columns(inputs.features[s:s + chunk], cosine[s:s + chunk], cells)
                          for s in range(0, len(inputs), chunk)])
    return ChooserInputs(features, inputs.errors, inputs.valid, inputs.object_id, inputs.traj_seed)


def label_side_inputs(inputs: ChooserInputs, net: LabelSideNet, dataset: VisuoTactileDataset, cells: int
                      ) -> ChooserInputs:
    """``inputs`` of ``dataset``'s frames with the label-side columns of ``net``'s mean ``c`` (for scoring)."""
    return with_label_side(inputs, predict_label_side(net, dataset_crops(dataset)), cells)
