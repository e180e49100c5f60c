"""The mode chooser's parts timed alone at batch 1: the crop mask, the label-side CNNs and the MLP scores.

Each part runs ``-n`` times on inputs of one frame's shapes (3 candidates' features, a 64x64 crop,
1,024 depth points); medians in ms, once with the caches warm and once with a 64 MB buffer written
between calls (the weights then come from memory, as in the pipeline, where the other networks run
between two chooser calls). ``vihope-bench latency --stages`` gives the chooser's stage in the pipeline.
The MLP scores are timed both ways: over the occupied columns only (inference,
:mod:`vihope.models.sparse_members`) and through the dense layers. The features are random in
``--occupied`` of the colour grid's columns (by default validation's median share, session 38: 120 of
release 25's 2,048 grid columns; the 22 others always) and 0 elsewhere, as an empty cell's are. Session 38, release 25:

    python scripts/chooser_latency.py -n 200
"""

from __future__ import annotations

import argparse
import time
from typing import Callable

import numpy as np
import torch

from vihope.checkpoint import load_model_payload, resolve_checkpoint
from vihope.models.label_side import label_side_crops
from vihope.train.chooser_fit import chooser_from_payload


def _median_ms(run: Callable[[], object], n: int, evict: torch.Tensor | None) -> float:
    times = []
    with torch.no_grad():
        for i in range(n + 10):
            if evict is not None:
                evict.add_(1.0)
            start = time.perf_counter()
            run()
            if i >= 10:
                times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default=None, help="checkpoint with a mode chooser (default: the shipped one)")
    p.add_argument("-n", type=int, default=200, help="timed calls per part")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--occupied", type=int, default=None,
                   help="nonzero colour-grid columns of the features (default: validation's median share, 120/2048)")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    chooser = chooser_from_payload(load_model_payload(resolve_checkpoint(args.checkpoint)))
    if chooser is None:
        raise SystemExit("the checkpoint holds no mode chooser")
    gen = torch.Generator().manual_seed(0)
    grid = 4 * chooser.cells ** 3
    if args.occupied is None:
        args.occupied = round(grid * 120 / 2048)
    if not 0 <= args.occupied <= grid:
        raise SystemExit(f"--occupied must be in [0, {grid}], got {args.occupied}")
    features = torch.randn(1, chooser.candidates, chooser.feature_dim, generator=gen)
    features[:, :, :grid] *= torch.randperm(grid, generator=gen) < args.occupied
    valid = torch.ones(1, chooser.candidates, dtype=torch.bool)
    points = torch.randn(1, 1024, 3, generator=gen) * 0.03 + torch.tensor([0.0, 0.0, 0.45])
    batch = {"rgb_crop": torch.randint(0, 256, (1, 64, 64, 3), dtype=torch.uint8, generator=gen),
             "depth_points": points, "depth_count": torch.tensor([1024]), "crop_box": torch.tensor([[0, 0, 128, 128]]),
             "K": torch.tensor([[[120.0, 0.0, 64.0], [0.0, 120.0, 64.0], [0.0, 0.0, 1.0]]])}
    crops = label_side_crops(batch)
    def dense_scores() -> torch.Tensor:
        chooser.sparse_inference = False
        try:
            return chooser.scores(features, valid)
        finally:
            chooser.sparse_inference = True
    parts = {f"MLP scores ({chooser.members} members, occupied columns)": lambda: chooser.scores(features, valid),
             f"MLP scores ({chooser.members} members, dense)": dense_scores}
    if chooser.label_side is not None:
        parts = {"crop mask": lambda: label_side_crops(batch),
                 f"label-side CNNs ({len(chooser.label_side.cnns)})": lambda: chooser.label_side(crops), **parts}
    evict = torch.empty(16 * 2**20)
    for name, run in parts.items():
        print(f"{name}: {_median_ms(run, args.n, None):.3f} ms warm, {_median_ms(run, args.n, evict):.3f} ms evicted")


if __name__ == "__main__":
    main()
