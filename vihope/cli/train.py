"""``vihope-train``: train ViHOPE (four stages), an ablation or a baseline on a dataset folder.

Examples::

    vihope-train --data data/ --out runs/vihope --preset default
    vihope-train --data data/ --out runs/no_tactile --ablation no_tactile
    vihope-train --data data/ --out runs/vita --model vita
    vihope-train --data data/ --out runs/vihope --resume          # continue after the last epoch
    vihope-train --data data/ --out runs/vihope --export assets/checkpoints/vihope_default.pt
    vihope-train --data data/ --out runs/no_vis_mlp --ablation no_vis_mlp --ae-epochs 0 --gan-epochs 0 \
        --init-from runs/vihope/stage_gan.pt --init-modules encoder,decoder,generator,discriminator,image_encoder
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

from vihope.models import ABLATIONS, MODEL_KINDS, ModelConfig
from vihope.train.config import LR_SCHEDULES, PRESETS, preset
from vihope.train.trainer import Trainer
from vihope.voxels import DEFAULT_OUTLIER_RADIUS, VoxelConfig

__all__ = ["main", "build_parser"]


def _preset_values(key: str) -> str:
    """Each preset's value of a TrainConfig field, for help texts ("default 32, paper 32, tiny 16")."""
    return ", ".join(f"{name} {PRESETS[name].get(key) or 'the whole train split'}" for name in sorted(PRESETS))


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``vihope-train``."""
    p = argparse.ArgumentParser(prog="vihope-train", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="dataset folder (manifest.json, objects.npz, shards)")
    p.add_argument("--out", required=True, help="output folder (checkpoint.pt, model.pt, metrics.csv/json)")
    p.add_argument("--preset", default="default", choices=sorted(PRESETS), help="epochs/batching preset")
    p.add_argument("--model", default="vihope", choices=MODEL_KINDS, help="network kind")
    p.add_argument("--ablation", action="append", default=[], choices=ABLATIONS,
                   help="ablation switch (repeatable); no_tactile also applies to baselines")
    p.add_argument("--objects", default=None, help="comma-separated object names to train on (held-out split)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out after its last complete epoch")
    p.add_argument("--seed", type=int, default=None, help="training seed (default: the preset's, 0)")
    for stage in ("ae", "image", "gan", "pose", "e2e", "refit"):
        p.add_argument(f"--{stage}-epochs", type=int, default=None, help=f"override the {stage} stage's epochs")
    p.add_argument("--rotation-weight", type=float, default=None,
                   help="weight of the auxiliary symmetric rotation loss (default: the preset's; paper: 0)")
    p.add_argument("--roll-deg", type=float, default=None,
                   help="roll augmentation: turn each training scene about the optical axis by up to this many "
                        "degrees (0-180; default: the preset's, 0 = off)")
    p.add_argument("--roll-copies", type=int, default=None,
                   help="rolled copies of the train split in the cached heads-only stages (needs --roll-deg > 0)")
    p.add_argument("--no-head-standardization", action="store_true",
                   help="do not z-score the pose heads' metric inputs (mu^p, sigma^p) at the start of the pose stage")
    p.add_argument("--no-frozen-feature-standardization", action="store_true",
                   help="in ViHOPE's refit stage z-score only mu^p, sigma^p, not the frozen latents and image feature")
    p.add_argument("--no-feature-cache", action="store_true",
                   help="run the pose stage on the full network each step instead of on cached frozen head inputs")
    p.add_argument("--feature-cache-dir", default=None,
                   help="share the heads-only stages' frozen-input caches through this folder: refit runs of one "
                        "snapshot (several --seed values) compute them once (results unchanged)")
    p.add_argument("--image-pose-head", action="store_true",
                   help="ViHOPE with the auxiliary image rotation head that the image stage (--image-epochs) trains")
    p.add_argument("--rotation-hypotheses", type=int, default=1,
                   help="rotation hypotheses of the pose heads, each with a score (default 1, the paper's)")
    p.add_argument("--rotation-bins", type=int, default=0,
                   help="score the rotation over a grid of about this many rotations, trained by cross-entropy "
                        "(vihope.models.rotation_bins; e.g. 4096; default 0 = regress a 6-D rotation)")
    p.add_argument("--head-hidden", default=None,
                   help="hidden widths of both pose MLPs, comma-separated (default 512,256,32, the paper's)")
    p.add_argument("--bins-weight", type=float, default=None,
                   help="weight of the rotation grid's cross-entropy (with --rotation-bins; default 1)")
    p.add_argument("--color-grid", type=int, default=0,
                   help="ViHOPE: append the depth points' colours binned on this many cells per axis of the "
                        "normalised frame to the pose heads' input (0-8; default 0 = off, the paper's heads)")
    p.add_argument("--surface-grid", type=int, default=-1,
                   help="ViHOPE: append the depth points' surface orientation (normal histogram and moments; with "
                        "G > 0 also each cell's mean normal on G^3 cells) to the pose heads' input (-1-8; default "
                        "-1 = off, the paper's heads)")
    for stage in ("ae", "image", "gan", "pose", "e2e"):
        p.add_argument(f"--lr-{stage}", type=float, default=None,
                       help=f"Adam learning rate of the {stage} stage (default: the preset's)")
    p.add_argument("--alpha-e2e", type=float, default=None,
                   help="Jaccard (reconstruction) weight of the end-to-end stage alone (default: alpha, the paper's 30)")
    p.add_argument("--e2e-completion-lr-scale", type=float, default=None,
                   help="the generator's and discriminator's learning rate in the end-to-end stage, as a multiple "
                        "of --lr-e2e (default 1, the paper's; 0 freezes the completion there)")
    p.add_argument("--lr-schedule", default=None, choices=LR_SCHEDULES,
                   help="per-stage learning-rate schedule (default: the preset's, constant)")
    p.add_argument("--batch-size", type=int, default=None,
                   help=f"samples per optimiser step (default: the preset's: {_preset_values('batch_size')})")
    p.add_argument("--samples-per-epoch", type=int, default=None,
                   help=f"samples drawn per epoch (default: the preset's: {_preset_values('samples_per_epoch')}). With "
                        "a fixed count an epoch is that many samples whatever the split's size, so the same epochs "
                        "on a larger dataset are the same number of steps")
    p.add_argument("--outlier-radius", type=float, default=DEFAULT_OUTLIER_RADIUS,
                   help="depth points farther than this (m) from the depth cloud's median are left out of the partial "
                        "cloud (a mask bleeding onto the background); must exceed the largest object; 0 keeps every "
                        f"point (default {DEFAULT_OUTLIER_RADIUS})")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: fastest on a shared 2-core CPU)")
    p.add_argument("--resnet34-weights", default=None, help="local torchvision ResNet-34 state dict (needs torchvision)")
    p.add_argument("--init-from", default=None,
                   help="initialise matching weights from this checkpoint (e.g. RUN/stage_ae.pt of the full model)")
    p.add_argument("--init-modules", default=None,
                   help="comma-separated top-level modules taken from --init-from (default: all that match)")
    p.add_argument("--export", default=None, help="copy the final model.pt to this path when training ends")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def _widths(text: str) -> tuple[int, ...]:
    """``"512,256"`` -> ``(512, 256)``; a clear error for anything else."""
    try:
        widths = tuple(int(w) for w in text.split(",") if w.strip())
    except ValueError:
        raise ValueError(f"--head-hidden must be comma-separated positive integers, got {text!r}") from None
    if not widths or min(widths) < 1:
        raise ValueError(f"--head-hidden must be comma-separated positive integers, got {text!r}")
    return widths


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = build_parser().parse_args(argv)
    overrides = {k: v for k, v in {"ae_epochs": args.ae_epochs, "gan_epochs": args.gan_epochs,
                                   "pose_epochs": args.pose_epochs, "e2e_epochs": args.e2e_epochs,
                                   "refit_epochs": args.refit_epochs, "image_epochs": args.image_epochs,
                                   "lr_image": args.lr_image,
                                   "batch_size": args.batch_size, "samples_per_epoch": args.samples_per_epoch,
                                   "seed": args.seed, "rotation_weight": args.rotation_weight,
                                   "roll_deg": args.roll_deg, "roll_copies": args.roll_copies,
                                   "lr_schedule": args.lr_schedule, "lr_ae": args.lr_ae, "lr_gan": args.lr_gan,
                                   "lr_pose": args.lr_pose, "lr_e2e": args.lr_e2e, "alpha_e2e": args.alpha_e2e,
                                   "e2e_completion_lr_scale": args.e2e_completion_lr_scale,
                                   "bins_weight": args.bins_weight}.items()
                 if v is not None}
    if args.no_head_standardization:
        overrides["standardize_head_inputs"] = False
    if args.no_frozen_feature_standardization:
        overrides["standardize_frozen_features"] = False
    if args.no_feature_cache:
        overrides["cache_pose_features"] = False
    try:
        train_config = preset(args.preset, **overrides)
        model_config = ModelConfig(kind=args.model, resnet34_weights=args.resnet34_weights,
                                   image_pose_head=args.image_pose_head, rotation_hypotheses=args.rotation_hypotheses,
                                   color_grid=args.color_grid, surface_grid=args.surface_grid,
                                   voxel=VoxelConfig(outlier_radius=args.outlier_radius),
                                   **({} if args.head_hidden is None else {"head_hidden": _widths(args.head_hidden)}),
                                   **({"rotation_representation": "bins", "rotation_bins": args.rotation_bins}
                                      if args.rotation_bins else {}),
                                   **{a: True for a in args.ablation})
        objects = None if args.objects is None else [o.strip() for o in args.objects.split(",") if o.strip()]
        trainer = Trainer(model_config, train_config, args.data, args.out, objects=objects,
                          command="vihope-train " + " ".join(argv if argv is not None else sys.argv[1:]),
                          progress=not args.no_progress, threads=args.threads, init_from=args.init_from,
                          init_modules=None if args.init_modules is None else
                          [m.strip() for m in args.init_modules.split(",") if m.strip()],
                          feature_cache_dir=args.feature_cache_dir)
        if args.init_from is not None:
            ws = trainer.warm_start
            print(f"warm start from {args.init_from}: {len(ws['loaded'])} tensors loaded, "
                  f"{len(ws['skipped'])} left at their initial values")
        final = trainer.run(resume=args.resume)
    except (ValueError, FileNotFoundError, FileExistsError) as e:
        print(f"vihope-train: error: {e}", file=sys.stderr)
        return 2
    if args.export:
        dest = Path(args.export)
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(f".{dest.name}.tmp")
        shutil.copyfile(Path(args.out) / "model.pt", tmp)
        os.replace(tmp, dest)
        print(f"exported {dest}")
    print(f"done: {model_config.name} -> {Path(args.out) / 'model.pt'}; last epoch: {final}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
