"""The mode chooser's fit under other seeds, and all of them with the checkpoint's own chooser as one (mean score).

The training inputs are computed once (``vihope.train.chooser_fit.chooser_inputs`` on ``--data``, the
checkpoint's heads; for a chooser with label-side CNNs, their out-of-fold cosines as its fit saw them:
:func:`vihope.train.label_side_fit.out_of_fold_label_side`), then one chooser is fitted per ``--seeds``
entry with the checkpoint chooser's grid (and its CNNs) and ``--epochs``; each is written to
``--out-dir/seedS.pt`` (the checkpoint with that chooser). On each ``--eval`` pair: the checkpoint's
chooser, each seed alone and the mean of all their scores, as mean Angular-S, paired against the
checkpoint's chooser and against ``--baseline``'s (a chooser without CNNs on the same heads and
candidates; 95% intervals over trajectories). Session 36:

    python scripts/chooser_seeds.py --checkpoint assets/checkpoints/vihope_default.pt --seeds 1,2,3 \\
        --data data/vihope_extra960,...,data/vihope_extra1920 --out-dir runs/s36/seeds \\
        --eval data/vihope_extra1200:train,data/vihope_default:val
    python scripts/chooser_seeds.py --checkpoint runs/s36/r24.pt --baseline assets/checkpoints/vihope_default.pt \\
        --seeds 1,2,3 --data ... --out-dir runs/s36/side_seeds --eval ...
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from vihope.checkpoint import load_model, load_model_payload, save_checkpoint
from vihope.data.dataset import VisuoTactileDataset
from vihope.metrics import clustered_mean_ci95
from vihope.models.mode_chooser import ModeChooser
from vihope.train.chooser_fit import ChooserInputs, chooser_inputs, chooser_scores, fit_mode_chooser, with_mode_chooser
from vihope.train.label_side_fit import label_side_data, label_side_inputs, out_of_fold_label_side, with_label_side


def _training_inputs(model: torch.nn.Module, ref: ModeChooser, root: str) -> ChooserInputs:
    ds = VisuoTactileDataset(root, "train", compute_targets=False)
    inputs = chooser_inputs(model, ds, ref.candidates, ref.cells, ref.extent)
    if ref.label_side is None:
        return inputs
    crops, _, _, traj = label_side_data(ds)
    return with_label_side(inputs, out_of_fold_label_side(ref.label_side, crops, traj), ref.cells)


def _chooser(path: str) -> tuple[torch.nn.Module, ModeChooser]:
    model = load_model(path)[0]
    if model.mode_chooser is None:
        raise SystemExit(f"{path} holds no mode chooser (ModelConfig.mode_chooser = 0)")
    return model, model.mode_chooser


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="a checkpoint with a mode chooser")
    p.add_argument("--baseline", default=None, help="a checkpoint with a chooser without CNNs, on the same heads")
    p.add_argument("--data", required=True, help="dataset folders (their train split), comma-separated")
    p.add_argument("--seeds", required=True, help="comma-separated fit seeds")
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--out-dir", required=True)
    p.add_argument("--eval", required=True, help="root:split pairs, comma-separated")
    args = p.parse_args()
    torch.set_num_threads(2)
    model, ref = _chooser(args.checkpoint)
    base = None if args.baseline is None else _chooser(args.baseline)[1]
    if base is not None and (base.label_side is not None or (base.candidates, base.cells, base.extent)
                             != (ref.candidates, ref.cells, ref.extent)):
        raise SystemExit(f"--baseline needs a chooser without CNNs on {args.checkpoint}'s candidates and grid")
    t0 = time.time()
    train = ChooserInputs.concat([_training_inputs(model, ref, r) for r in args.data.split(",") if r])
    print(f"{len(train)} training frames, inputs in {time.time() - t0:.0f} s", flush=True)
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    members = {"checkpoint": ref}
    for seed in (int(s) for s in args.seeds.split(",")):
        chooser, history = fit_mode_chooser(train, ref.cells, ref.candidates, ref.extent, args.epochs,
                                            batch_size=args.batch_size, seed=seed, label_side=ref.label_side)
        save_checkpoint(out / f"seed{seed}.pt", with_mode_chooser(load_model_payload(args.checkpoint), chooser, {
            "data": args.data.split(","), "epochs": args.epochs, "seed": seed, "history": history}))
        members[f"seed {seed}"] = chooser
        print(f"seed {seed} fitted, {time.time() - t0:.0f} s, last loss {history[-1]['loss']:.3f}", flush=True)
    del train
    for item in filter(None, args.eval.split(",")):
        root, _, split = item.rpartition(":")
        ds = VisuoTactileDataset(root, split, compute_targets=False)
        plain = chooser_inputs(model, ds, ref.candidates, ref.cells, ref.extent)
        inputs = plain if ref.label_side is None else label_side_inputs(plain, ref.label_side, ds, ref.cells)
        scores = {k: chooser_scores(c, inputs) for k, c in members.items()}
        scores["all (mean score)"] = torch.stack(list(scores.values())).mean(0)
        if base is not None:
            scores["baseline"] = chooser_scores(base, plain)
        errors = inputs.errors.double().numpy()
        groups = inputs.object_id.astype(np.int64) * 10**6 + inputs.traj_seed
        chosen = {k: errors[np.arange(len(errors)), s.argmax(1).numpy()] for k, s in scores.items()}
        print(f"{item} ({len(errors)} frames):")
        for k, e in chosen.items():
            line = f"  {k}: {e.mean():.3f} deg"
            for against in ("checkpoint", "baseline") if base is not None else ("checkpoint",):
                diff, half, n = clustered_mean_ci95(e - chosen[against], groups)
                line += f"; against the {against}'s {diff:+.3f} +- {half:.3f}"
            print(line + f" ({len(np.unique(groups))} trajectories)")


if __name__ == "__main__":
    main()
