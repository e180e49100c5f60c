"""``vihope-data``: ``generate`` rolls scripted in-hand trajectories and writes ViHOPE training shards;
``merge`` joins dataset folders (e.g. more train seeds generated later) into one."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from typing import Callable


def main(argv: list[str] | None = None) -> int:
    from vihope_env.datagen import SCALES, GeneratorConfig, generate_dataset

    parser = argparse.ArgumentParser(prog="vihope-data", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    g = sub.add_parser("generate", help="generate (or resume) a dataset folder")
    g.add_argument("--out", required=True, help="dataset folder (created; re-run to resume)")
    g.add_argument("--scale", choices=sorted(SCALES), default="default",
                   help="trajectory counts: tiny=0.1x, small=0.5x, default, paper=20x (~20K poses/object)")
    g.add_argument("--objects", nargs="*", default=None, help="object names (default: all 11)")
    g.add_argument("--workers", type=int, default=2)
    g.add_argument("--seed", type=int, default=0, help="base trajectory seed")
    g.add_argument("--frames-per-trajectory", type=int, default=None)
    g.add_argument("--tactile-resolution", type=int, default=None)
    g.add_argument("--mask-noise", type=float, default=None)
    g.add_argument("--depth-noise", type=float, default=None,
                   help="depth-sensor noise: axial spread (m) at 1 m, growing with depth squared")
    g.add_argument("--depth-dropout", type=float, default=None, help="share of depth returns read as 0")
    g.add_argument("--splits", default="train,val,test",
                   help="comma-separated splits to write (e.g. 'test' for the test split alone; the others "
                        "get no trajectories, and each written split has the same seeds and frames as in "
                        "the full dataset)")
    m = sub.add_parser("merge", help="merge dataset folders with disjoint trajectory seeds into a new folder "
                                      "(shards hard-linked, not copied)")
    m.add_argument("--out", required=True, help="new dataset folder")
    m.add_argument("sources", nargs="+", help="two or more dataset folders (same objects and preprocessing)")
    args = parser.parse_args(argv)
    if args.command == "merge":
        return _merge(args)

    overrides = {k: v for k, v in dict(objects=tuple(args.objects) if args.objects else None,
                                       base_seed=args.seed,
                                       frames_per_trajectory=args.frames_per_trajectory,
                                       tactile_resolution=args.tactile_resolution,
                                       mask_noise=args.mask_noise, depth_noise=args.depth_noise,
                                       depth_dropout=args.depth_dropout).items() if v is not None}
    splits = [x.strip() for x in args.splits.split(",") if x.strip()]
    unknown = sorted(set(splits) - {"train", "val", "test"})
    if unknown or not splits:
        parser.error(f"--splits: expected a comma-separated subset of train,val,test, got {args.splits!r}")

    def generate() -> dict:
        config = dataclasses.replace(GeneratorConfig(), **overrides).scaled(SCALES[args.scale])
        config = dataclasses.replace(config, **{f"{s}_trajectories": 0 for s in ("train", "val", "test")
                                                if s not in splits})
        return generate_dataset(args.out, config, workers=args.workers)

    return _report(generate)


def _merge(args: argparse.Namespace) -> int:
    from vihope.data.merge import merge_datasets

    return _report(lambda: merge_datasets(args.out, args.sources))


def _report(job: Callable[[], dict]) -> int:
    """Run ``job``; print its counts (+ seconds) as JSON and return 0, or its error and return 2."""
    t0 = time.perf_counter()
    try:
        counts = job()
    except (ValueError, FileNotFoundError, FileExistsError) as e:
        print(f"vihope-data: error: {e}", file=sys.stderr)
        return 2
    counts["seconds"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(counts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
