"""Two mode choosers on the same frames, and the pair scoring each candidate by the mean of their scores.

Both checkpoints must hold the same heads (a chooser refitted with ``vihope-chooser fit`` on the same
input checkpoint) and choosers with the same grid; the candidates and their features are computed once,
under the first, for the larger of the two choosers' candidate counts (the other sees the first ones;
a chooser with a label-side CNN gets its columns added: :mod:`vihope.models.label_side`).
Prints each dataset's mean Angular-S of ``--a``'s choice, ``--b``'s and the pair's, with
the paired change against ``--a`` (95% interval over trajectories). Session 35's comparison of release
22's chooser with the sixteen-batch refit (docs/results_history.md, "Session 35"):

    python scripts/chooser_pair.py --a assets/checkpoints/vihope_default.pt --b runs/s35/r23.pt \\
        --eval data/vihope_extra1200:train,data/vihope_default:val
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from vihope.checkpoint import load_model
from vihope.data.dataset import VisuoTactileDataset
from vihope.metrics import clustered_mean_ci95
from vihope.models.mode_chooser import ModeChooser
from vihope.train.chooser_fit import ChooserInputs, chooser_inputs, chooser_scores
from vihope.train.label_side_fit import label_side_inputs


def _first(inputs: ChooserInputs, k: int) -> ChooserInputs:
    """The first ``k`` candidates of every frame (the modes are found largest first, so they are the
    ``k`` a ``k``-candidate chooser sees)."""
    return ChooserInputs(inputs.features[:, :k], inputs.errors[:, :k], inputs.valid[:, :k], inputs.object_id,
                         inputs.traj_seed)


def _padded(scores: torch.Tensor, count: int) -> torch.Tensor:
    """``(N, count)``: scores of fewer candidates with ``-inf`` for the ones that chooser does not see."""
    return torch.nn.functional.pad(scores, (0, count - scores.shape[1]), value=float("-inf"))


def _own_inputs(chooser: ModeChooser, inputs: ChooserInputs, ds: VisuoTactileDataset) -> ChooserInputs:
    """What ``chooser`` scores: its candidates, with its label-side columns when it has a CNN."""
    mine = _first(inputs, chooser.candidates)
    return mine if chooser.label_side is None else label_side_inputs(mine, chooser.label_side, ds, chooser.cells)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--a", required=True, help="checkpoint with a mode chooser (the reference)")
    p.add_argument("--b", required=True, help="checkpoint with another chooser on the same heads")
    p.add_argument("--eval", required=True, help="root:split pairs, comma-separated")
    args = p.parse_args()
    torch.set_num_threads(2)
    a, b = load_model(args.a)[0], load_model(args.b)[0]
    for m, name in ((a, args.a), (b, args.b)):
        if m.mode_chooser is None:
            raise SystemExit(f"{name} holds no mode chooser (ModelConfig.mode_chooser = 0)")
    ca, cb = a.mode_chooser, b.mode_chooser
    if (ca.cells, ca.extent) != (cb.cells, cb.extent):
        raise SystemExit(f"the choosers differ in grid: {(ca.cells, ca.extent)} against {(cb.cells, cb.extent)}")
    count = max(ca.candidates, cb.candidates)
    for item in filter(None, args.eval.split(",")):
        root, _, split = item.rpartition(":")
        ds = VisuoTactileDataset(root, split, compute_targets=False, voxel=a.config.voxel)
        inputs = chooser_inputs(a, ds, count, ca.cells, ca.extent)
        sa, sb = (_padded(chooser_scores(c, _own_inputs(c, inputs, ds)), count) for c in (ca, cb))
        errors = inputs.errors.double().numpy()
        groups = inputs.object_id.astype(np.int64) * 10**6 + inputs.traj_seed
        rows = np.arange(len(errors))
        chosen = {k: errors[rows, s.argmax(1).numpy()] for k, s in (("a", sa), ("b", sb), ("pair", (sa + sb) / 2))}
        print(f"{item} ({len(errors)} frames): a {chosen['a'].mean():.3f} deg, b {chosen['b'].mean():.3f}, "
              f"pair {chosen['pair'].mean():.3f}")
        for k in ("a", "b"):
            per = (f"{ds.object_names[o]} {chosen[k][inputs.object_id == o].mean():.2f}"
                   for o in np.unique(inputs.object_id))
            print(f"  {k} per object: " + ", ".join(per))
        for k in ("b", "pair"):
            diff, half, n = clustered_mean_ci95(chosen[k] - chosen["a"], groups)
            print(f"  {k} - a: {diff:+.3f} +- {half:.3f} deg ({n} trajectories)")


if __name__ == "__main__":
    main()
