"""``vihope-eval``: score checkpoints on a dataset split in the paper's layout.

Writes ``report.md`` (Table I: IoU/CD; Table II: position/angular/ADD/ADD-S, mean ± 95% CI, with the
modalities; per-object results; error against occlusion and against tactile points), ``results.json``
and PNG plots into ``--out``.

Example::

    vihope-eval --data data/ --split test --out reports/ \\
        --checkpoint runs/vihope/model.pt runs/vita/model.pt runs/voxel_cnn/model.pt
"""

from __future__ import annotations

import argparse
import sys

from vihope.data.shards import SPLITS
from vihope.train.evaluation import DEFAULT_TACTILE_SWEEP, build_report, evaluate_checkpoint

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``vihope-eval``."""
    p = argparse.ArgumentParser(prog="vihope-eval", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="dataset folder")
    p.add_argument("--split", default="test", choices=SPLITS)
    p.add_argument("--checkpoint", nargs="+", required=True,
                   help="one or more checkpoint files (model.pt) or shipped names (vihope_default, no_vis_gan, ...)")
    p.add_argument("--out", required=True, help="output folder for report.md, results.json, PNGs")
    p.add_argument("--objects", default=None, help="comma-separated objects to evaluate on (held-out split)")
    p.add_argument("--max-samples", type=int, default=None, help="evaluate only the first N samples")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--tactile-sweep", default=",".join(map(str, DEFAULT_TACTILE_SWEEP)),
                   help="comma-separated tactile point limits for the Fig. 6 study ('' = skip)")
    p.add_argument("--threads", type=int, default=None, help="torch threads")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = build_parser().parse_args(argv)
    if args.threads:
        import torch  # noqa: PLC0415

        torch.set_num_threads(args.threads)
    try:
        sweep = [int(x) for x in args.tactile_sweep.split(",") if x.strip()]
    except ValueError:
        print(f"vihope-eval: error: --tactile-sweep must be comma-separated integers, got {args.tactile_sweep!r}",
              file=sys.stderr)
        return 2
    objects = None if args.objects is None else [o.strip() for o in args.objects.split(",") if o.strip()]
    try:
        results = [evaluate_checkpoint(c, args.data, args.split, objects, args.batch_size, args.max_samples, sweep)
                   for c in args.checkpoint]
        text = build_report(results, args.out, args.split)
    except (ValueError, FileNotFoundError) as e:
        print(f"vihope-eval: error: {e}", file=sys.stderr)
        return 2
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
