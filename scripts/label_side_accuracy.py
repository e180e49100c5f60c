"""How often a chooser's label-side CNNs (:mod:`vihope.models.label_side`) get the label side's sign right.

Per ``--eval`` pair: the share of frames (with a label axis) whose predicted cosine has the sign of
the true one, over all objects and per object, with the share among frames seen at least 0.3 off
edge-on (``|cos| > 0.3``), and the root-mean-square error of the cosine. Session 36, release 24:

    python scripts/label_side_accuracy.py \\
        --eval data/vihope_extra1200:train,data/vihope_default:val,data/vihope_default:test
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from vihope.checkpoint import load_model_payload, resolve_checkpoint
from vihope.data.dataset import VisuoTactileDataset
from vihope.train.chooser_fit import chooser_from_payload
from vihope.train.label_side_fit import label_side_data, predict_label_side


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default=None,
                   help="a checkpoint whose chooser has label-side CNNs (default: the shipped one)")
    p.add_argument("--eval", required=True, help="root:split pairs, comma-separated")
    args = p.parse_args()
    torch.set_num_threads(2)
    chooser = chooser_from_payload(load_model_payload(resolve_checkpoint(args.checkpoint)))
    if chooser is None or chooser.label_side is None:
        raise SystemExit("the checkpoint's chooser has no label-side CNNs (vihope-chooser fit --label-side)")
    for item in filter(None, args.eval.split(",")):
        root, _, split = item.rpartition(":")
        ds = VisuoTactileDataset(root, split, compute_targets=False)
        crops, cos, known, _ = label_side_data(ds)
        c, cos, known = predict_label_side(chooser.label_side, crops).numpy(), cos.numpy(), known.numpy()
        right, clear = np.sign(c) == np.sign(cos), np.abs(cos) > 0.3
        oid = ds.data["object_id"].numpy()
        rmse = float(np.sqrt(np.mean((c - cos)[known] ** 2)))
        print(f"{item} ({int(known.sum())} frames): sign right {right[known].mean():.1%} (|cos| > 0.3: "
              f"{right[known & clear].mean():.1%}), cosine RMSE {rmse:.3f}")
        per = (f"{ds.object_names[o]} {right[known & (oid == o)].mean():.0%}" for o in np.unique(oid[known]))
        print("  " + ", ".join(per))


if __name__ == "__main__":
    main()
