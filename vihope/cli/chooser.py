"""``vihope-chooser fit | merge``: train a rotation-mode chooser (:mod:`vihope.models.mode_chooser`) on grid heads.

Example (release 22's chooser; README, "Choosing among the rotation modes")::

    vihope-chooser fit --checkpoint runs/r21.pt --out runs/r22.pt \\
        --data data/vihope_extra960,data/vihope_extra1080 --eval data/vihope_extra1200:train,data/vihope_default:val

``--data``: datasets whose ``--split`` (default train) the heads never saw; ``--eval``: ``root:split``
pairs scored after training (first mode against the chosen one, paired over trajectories, per object).
``--label-side``: the chooser also reads which way the label side faces from crop CNNs cross-fitted
on the same frames first (:mod:`vihope.models.label_side`, :mod:`vihope.train.label_side_fit`; the
``--data`` folders must give label axes: ``scripts/add_label_axes.py`` adds them to older ones).
The written checkpoint is the input's with the chooser added (``ModelConfig.mode_chooser``); its
metadata records the command, the data and the scores.

``vihope-chooser merge --out F A.pt B.pt ...``: one chooser averaging the scores of the given
checkpoints' choosers (``ModelConfig.mode_chooser_members``); they must share the heads, the grid, the
input standardisation and the label-side CNNs, as refits under other seeds do (``scripts/chooser_seeds.py``).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch

from vihope.checkpoint import load_model_payload, model_from_payload, resolve_checkpoint
from vihope.cli.post_heads import add_fit_arguments, eval_pairs, run_checkpoint_command
from vihope.data.dataset import VisuoTactileDataset
from vihope.metrics import clustered_mean_ci95
from vihope.models.config import MAX_COLOR_GRID
from vihope.models.label_side import LabelSideNet
from vihope.models.mode_chooser import merge_choosers
from vihope.train.chooser_fit import (FEATURE_DTYPES, ChooserInputs, chooser_from_payload, chooser_inputs,
                                      chosen_errors, fit_mode_chooser, with_mode_chooser)
from vihope.train.label_side_fit import cross_fit_label_side, label_side_data, label_side_inputs, with_label_side

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``vihope-chooser``."""
    p = argparse.ArgumentParser(prog="vihope-chooser", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    f = sub.add_parser("fit", help="train a chooser and write the checkpoint with it")
    add_fit_arguments(f, "grid-head ViHOPE checkpoint (default: the shipped one)")
    f.add_argument("--cells", type=int, default=8, help=f"object-frame colour grid cells per axis (1-{MAX_COLOR_GRID})")
    f.add_argument("--candidates", type=int, default=3, help="modes to choose among (2-8)")
    f.add_argument("--extent", type=float, default=0.12, help="half side (m) of the object-frame grid")
    f.add_argument("--epochs", type=int, default=20)
    f.add_argument("--batch-size", type=int, default=256)
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--feature-dtype", choices=sorted(FEATURE_DTYPES), default="float32",
                   help="storage of the training features (float16: half the memory, for many batches)")
    f.add_argument("--label-side", action="store_true",
                   help="add the label-side crop CNNs (cross-fitted on --data first) to the chooser")
    f.add_argument("--label-side-epochs", type=int, default=5, help="epochs of each label-side CNN")
    f.add_argument("--threads", type=int, default=2, help="torch threads (a process-wide setting)")
    m = sub.add_parser("merge", help="one checkpoint whose chooser averages the scores of several choosers' MLPs")
    m.add_argument("checkpoints", nargs="+", help="checkpoints with choosers on the same heads, fitted on the same "
                                                  "inputs under different seeds (scripts/chooser_seeds.py)")
    m.add_argument("--out", required=True, help="checkpoint file to write (atomically)")
    return p


def _dataset(model: torch.nn.Module, spec: tuple[str, str]) -> VisuoTactileDataset:
    return VisuoTactileDataset(spec[0], spec[1], compute_targets=False, voxel=model.config.voxel)


def _inputs(model: torch.nn.Module, spec: tuple[str, str], args: argparse.Namespace,
            dtype: torch.dtype = torch.float32, label_side: LabelSideNet | None = None) -> ChooserInputs:
    """The chooser inputs of ``spec``'s frames (with ``label_side``'s columns when given)."""
    ds = _dataset(model, spec)
    inputs = chooser_inputs(model, ds, args.candidates, args.cells, args.extent, progress=True, feature_dtype=dtype)
    return inputs if label_side is None else label_side_inputs(inputs, label_side, ds, args.cells)


def _label_side_training(model: torch.nn.Module, roots: list[str], args: argparse.Namespace, dtype: torch.dtype
                         ) -> tuple[ChooserInputs, LabelSideNet, list[dict]]:
    """Cross-fit the label-side CNNs on ``roots``, then their chooser inputs with the out-of-fold columns."""
    parts = [label_side_data(_dataset(model, (r, args.split))) for r in roots]
    crops = torch.cat([p[0] for p in parts])
    cos, known = torch.cat([p[1] for p in parts]), torch.cat([p[2] for p in parts])
    traj = np.concatenate([p[3] for p in parts])
    sizes = [len(p[1]) for p in parts]
    del parts
    net, out_of_fold, history = cross_fit_label_side(crops, cos, known, traj, args.label_side_epochs, args.seed,
                                                     progress=True)
    del crops
    sign = (torch.sign(out_of_fold) == torch.sign(cos))[known].float().mean().item()
    print(f"label side: sign of c right on {sign:.1%} of {int(known.sum())} training frames (out of fold)")
    starts = np.cumsum([0] + sizes)
    train = ChooserInputs.concat([with_label_side(_inputs(model, (r, args.split), args, dtype),
                                                  out_of_fold[starts[i]:starts[i + 1]], args.cells)
                                  for i, r in enumerate(roots)])
    return train, net, history


def _score(name: str, chooser, inputs: ChooserInputs, names: list[str]) -> dict:
    chosen, index = chosen_errors(chooser, inputs)
    first = inputs.errors[:, 0].double().numpy()
    groups = inputs.object_id.astype(np.int64) * 10**6 + inputs.traj_seed
    diff, half, n = clustered_mean_ci95(chosen - first, groups)
    per = {(names[o] if o < len(names) else str(o)): [float(first[inputs.object_id == o].mean()), float(chosen[inputs.object_id == o].mean())]
           for o in np.unique(inputs.object_id)}
    print(f"{name} ({len(first)} frames, {n} trajectories): Angular-S first mode {first.mean():.3f} deg, chosen "
          f"{chosen.mean():.3f} (paired {diff:+.3f} +- {half:.3f}, 95% over trajectories), best of "
          f"{inputs.errors.shape[1]} {inputs.errors.min(dim=1).values.double().mean():.3f}; another mode chosen in "
          f"{np.mean(index > 0):.1%}")
    print("  " + ", ".join(f"{k} {a:.1f} -> {b:.1f}" for k, (a, b) in per.items()))
    return {"frames": len(first), "trajectories": n, "first_deg": float(first.mean()), "chosen_deg": float(chosen.mean()),
            "paired_deg": float(diff), "paired_ci95_deg": float(half), "per_object": per}


def _merge(args: argparse.Namespace, command: str) -> dict:
    """The first checkpoint's payload with the merged chooser (every other tensor must be the same in all)."""
    paths = [resolve_checkpoint(c) for c in args.checkpoints]
    payloads = [load_model_payload(p) for p in paths]
    first = payloads[0]
    mine = {k: v for k, v in first["state_dict"].items() if not k.startswith("mode_chooser.")}
    for path, payload in zip(paths[1:], payloads[1:]):
        heads = {k: v for k, v in payload["state_dict"].items() if not k.startswith("mode_chooser.")}
        if heads.keys() != mine.keys() or not all(torch.equal(heads[k], mine[k]) for k in heads):
            raise ValueError(f"{path} holds another network than {paths[0]}: merge choosers fitted on the same heads")
    choosers = [chooser_from_payload(p) for p in payloads]
    for path, chooser in zip(paths, choosers):
        if chooser is None:
            raise ValueError(f"{path} holds no mode chooser (ModelConfig.mode_chooser = 0)")
    merged = merge_choosers(choosers)
    return with_mode_chooser(first, merged, {
        "command": command, "members": [str(p) for p in paths],
        "member_metadata": [p.get("metadata", {}).get("mode_chooser", {}) for p in payloads]})


def _fit(args: argparse.Namespace, command: str) -> tuple[dict, str]:
    """The input checkpoint's payload with a chooser fitted on ``--data``, and the line to print."""
    torch.set_num_threads(args.threads)
    path = resolve_checkpoint(args.checkpoint)
    source = load_model_payload(path)               # read once: the model below, and the payload written
    model, _, _, meta = model_from_payload(source, path)
    evals = eval_pairs(args.eval)
    roots = [r for r in args.data.split(",") if r]
    if not roots:
        raise ValueError("--data names no dataset folder")
    t0 = time.perf_counter()
    dtype = FEATURE_DTYPES[args.feature_dtype]   # the training features' storage; --eval is scored in float32
    label_side, side_history = None, []
    if args.label_side:
        train, label_side, side_history = _label_side_training(model, roots, args, dtype)
    else:
        train = ChooserInputs.concat([_inputs(model, (r, args.split), args, dtype) for r in roots])
    chooser, history = fit_mode_chooser(train, args.cells, args.candidates, args.extent, args.epochs,
                                        batch_size=args.batch_size, seed=args.seed, progress=True,
                                        label_side=label_side)
    seconds = time.perf_counter() - t0
    del train
    names = list(meta.get("object_names", []))
    scores = {f"{r}:{s}": _score(f"{r}:{s}", chooser, _inputs(model, (r, s), args, label_side=chooser.label_side),
                                 names) for r, s in evals}
    payload = with_mode_chooser(source, chooser, {
        "command": command, "checkpoint": str(path), "data": roots, "split": args.split, "epochs": args.epochs,
        "feature_dtype": args.feature_dtype, "seed": args.seed, "label_side": side_history,
        "seconds": round(seconds, 1), "history": history, "scores": scores})
    return payload, f"{args.candidates}-mode chooser, {args.cells}^3 cells, trained in {seconds:.0f} s"


def _run(args: argparse.Namespace, command: str) -> tuple[dict, str]:
    if args.command == "merge":
        payload = _merge(args, command)
        return payload, f"a chooser of {payload['model_config']['mode_chooser_members']} MLPs"
    return _fit(args, command)


def main(argv: list[str] | None = None) -> int:
    return run_checkpoint_command("vihope-chooser", build_parser(), argv, _run)


if __name__ == "__main__":
    sys.exit(main())
