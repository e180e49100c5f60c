"""``vihope-refiner fit``: train a pose refiner (:mod:`vihope.models.pose_refiner`) on a ViHOPE checkpoint.

Example (release 25's refiner; README, "The pose refiner")::

    vihope-refiner fit --checkpoint runs/r24.pt --out runs/r25.pt \\
        --data data/vihope_extra960,data/vihope_extra1080 --eval data/vihope_extra1200:train,data/vihope_default:val

``--data``: datasets whose ``--split`` (default train) the heads never saw; ``--eval``: ``root:split``
pairs scored after training through the written model (Angular-S and position before and after the
refiner, paired over trajectories, per object). The written checkpoint is the input's with the refiner
added (``ModelConfig.pose_refiner``; one already there is replaced, and the new one is trained on the
pose before it); its metadata records the command, the data and the scores.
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
from vihope.train.refiner_fit import (RefinerInputs, fit_pose_refiner, refined_poses, refiner_inputs,
                                      with_pose_refiner)
from vihope.train.validate import angular_sym_errors

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``vihope-refiner``."""
    p = argparse.ArgumentParser(prog="vihope-refiner", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    f = sub.add_parser("fit", help="train a pose refiner and write the checkpoint with it")
    add_fit_arguments(f, "ViHOPE checkpoint (default: the shipped one)")
    f.add_argument("--width", type=int, default=256, help="channels of the point MLP's last layer (8-1024)")
    f.add_argument("--points", type=int, default=128, help="cloud rows read per frame")
    f.add_argument("--stored", type=int, default=256, help="cloud rows kept per training frame (>= --points)")
    f.add_argument("--iterations", type=int, default=1, help="corrections applied at inference (1-8)")
    f.add_argument("--max-deg", type=float, default=25.0, help="train on frames whose estimate is within this")
    f.add_argument("--augment-deg", type=float, default=5.0,
                   help="RMS angle (deg) of a random further turn of each training estimate (0 = off)")
    f.add_argument("--epochs", type=int, default=12)
    f.add_argument("--batch-size", type=int, default=256)
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--threads", type=int, default=2, help="torch threads (a process-wide setting)")
    return p


def refiner_report(name: str, model: torch.nn.Module, ds: VisuoTactileDataset) -> dict:
    """Print and return the Angular-S and position of ``model``'s pose before and after its refiner on ``ds``."""
    poses = refined_poses(model, ds)
    truth, oid = ds.data["pose"].double().numpy(), ds.data["object_id"].numpy()
    groups = oid.astype(np.int64) * 10**6 + ds.data["traj_seed"].numpy()
    sym = ds.library.symmetries
    before = angular_sym_errors(truth[:, 3:], poses["unrefined_quaternion"], oid, sym)
    after = angular_sym_errors(truth[:, 3:], poses["quaternion"], oid, sym)
    pos_before = np.linalg.norm(poses["unrefined_position"] - truth[:, :3], axis=1) * 100
    pos_after = np.linalg.norm(poses["position"] - truth[:, :3], axis=1) * 100
    diff, half, n = clustered_mean_ci95(after - before, groups)
    pdiff, phalf, _ = clustered_mean_ci95(pos_after - pos_before, groups)
    print(f"{name} ({len(before)} frames, {n} trajectories): Angular-S {before.mean():.3f} -> {after.mean():.3f} deg "
          f"(paired {diff:+.3f} +- {half:.3f}, 95% over trajectories), median {np.median(before):.2f} -> "
          f"{np.median(after):.2f}; position {pos_before.mean():.3f} -> {pos_after.mean():.3f} cm "
          f"({pdiff:+.3f} +- {phalf:.3f})")
    per = {ds.object_names[o]: [float(before[oid == o].mean()), float(after[oid == o].mean())] for o in np.unique(oid)}
    print("  " + ", ".join(f"{k} {a:.1f} -> {b:.1f}" for k, (a, b) in per.items()))
    return {"frames": len(before), "trajectories": n, "before_deg": float(before.mean()),
            "after_deg": float(after.mean()),
            "paired_deg": float(diff), "paired_ci95_deg": float(half), "position_before_cm": float(pos_before.mean()),
            "position_after_cm": float(pos_after.mean()), "position_paired_cm": float(pdiff),
            "position_paired_ci95_cm": float(phalf), "per_object": per}


def _fit(args: argparse.Namespace, command: str) -> tuple[dict, str]:
    """The input checkpoint's payload with a refiner fitted on ``--data``, and the line to print."""
    torch.set_num_threads(args.threads)
    path = resolve_checkpoint(args.checkpoint)
    source = load_model_payload(path)               # read once: the model below, and the payload written
    model = model_from_payload(source, path)[0]
    evals = eval_pairs(args.eval)
    roots = [r for r in args.data.split(",") if r]
    if not roots:
        raise ValueError("--data names no dataset folder")
    if args.points > args.stored:
        raise ValueError(f"--points {args.points} must not exceed --stored {args.stored}")
    t0 = time.perf_counter()
    train = RefinerInputs.concat([
        refiner_inputs(model, VisuoTactileDataset(r, args.split, compute_targets=False, voxel=model.config.voxel),
                       stored=args.stored, progress=True) for r in roots])
    refiner, history = fit_pose_refiner(train, args.width, args.points, args.iterations, args.epochs,
                                        batch_size=args.batch_size, max_deg=args.max_deg,
                                        augment_deg=args.augment_deg, seed=args.seed, progress=True)
    seconds = time.perf_counter() - t0
    kept = int((train.angle < args.max_deg).sum())
    del train
    meta = {"command": command, "checkpoint": str(path), "data": roots, "split": args.split, "epochs": args.epochs,
            "max_deg": args.max_deg, "augment_deg": args.augment_deg, "stored": args.stored, "seed": args.seed,
            "training_frames": kept, "seconds": round(seconds, 1), "history": history}
    payload = with_pose_refiner(source, refiner, meta)
    if evals:
        refined = model_from_payload(payload, path)[0]
        meta["scores"] = {f"{r}:{s}": refiner_report(f"{r}:{s}", refined, VisuoTactileDataset(
            r, s, compute_targets=False, voxel=refined.config.voxel)) for r, s in evals}
        payload = with_pose_refiner(source, refiner, meta)
    return payload, f"pose refiner of width {args.width} on {kept} frames, trained in {seconds:.0f} s"


def main(argv: list[str] | None = None) -> int:
    return run_checkpoint_command("vihope-refiner", build_parser(), argv, _fit)


if __name__ == "__main__":
    sys.exit(main())
