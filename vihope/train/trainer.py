"""The trainer: stages in order, per-epoch validation, CSV/JSON logs, atomic checkpoints, resume.

Output folder:

- ``checkpoint.pt``: everything needed to resume (model, optimisers, stage/epoch, generator state,
  history), rewritten atomically after every epoch;
- ``model.pt``: the inference checkpoint (model + configs + metadata), same schedule;
- ``stage_<name>.pt``: the inference checkpoint at the end of each stage (warm starts of ablations);
- ``metrics.csv`` / ``metrics.json``: one row per epoch (train losses, validation metrics, time).

Resuming (``resume=True``) continues after the last complete epoch; since every random draw comes
from one ``torch.Generator`` whose state is checkpointed, a resumed run matches an uninterrupted one.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Iterable, Sequence

import torch
from tqdm.auto import tqdm

from vihope.checkpoint import load_checkpoint, model_payload, save_checkpoint
from vihope.data.dataset import VisuoTactileDataset, check_outlier_radius
from vihope.data.merge import data_seed
from vihope.data.targets import complete_voxels
from vihope.data.shards import write_atomic
from vihope.models import ModelConfig, build_model
from vihope.train.augment import augment_images
from vihope.train.config import TrainConfig, stage_lr
from vihope.train.cache_store import cached_features, feature_cache_key
from vihope.train.feature_cache import (HeadFeatureCache, cached_pose_step, head_feature_cache, supports_feature_cache,
                                        validate_cached)
from vihope.train.head_stats import set_head_input_statistics
from vihope.train.roll_augment import random_roll_angles, roll_batch
from vihope.train.stages import HEAD_STAGES, Stage, configure_stage, plan_stages, set_stage_lr, train_step
from vihope.train.validate import validate, validate_image_rotation
from vihope.train.warm_start import load_initial_weights

__all__ = ["Trainer", "CSV_COLUMNS"]

CSV_COLUMNS = ("stage", "stage_epoch", "epoch", "lr", "seconds", "samples", "loss", "jaccard", "d_loss", "g_adv",
               "point", "rotation", "val_position_cm", "val_angular_deg", "val_angular_sym_deg", "val_add_cm",
               "val_add_s_cm", "val_iou", "val_cd", "val_image_angular_sym_deg")
_IMAGE_STAGES = ("image", "gan", "pose", "e2e", "refit", "direct")
#: Stages whose batches the roll augmentation turns (all that read poses or images).
_ROLL_STAGES = ("image", "gan", "pose", "e2e", "refit", "direct", "completion")
#: Offset of the seed of the rolled copies in a cached stage's feature cache (one generator per stage).
_ROLL_CACHE_SEED = 7919


class Trainer:
    """Trains one model on a dataset folder into ``out_dir``.

    Args:
        model_config: the architecture (kind + ablations).
        train_config: epochs, learning rates, batching, seed.
        data_root: dataset folder (train split; val split for validation when present).
        out_dir: output folder (created).
        objects: object names/ids to train on (held-out-object experiments), None = all.
        command: the command line, stored in the checkpoint metadata.
        progress: show tqdm progress bars.
        threads: ``torch.set_num_threads`` for training (None leaves it).
        init_from: checkpoint to initialise matching weights from (:mod:`vihope.train.warm_start`).
        init_modules: the top-level modules taken from ``init_from`` (None = all that match).
    """

    def __init__(self, model_config: ModelConfig, train_config: TrainConfig, data_root: str | os.PathLike,
                 out_dir: str | os.PathLike, objects: Iterable[str | int] | None = None, command: str | None = None,
                 progress: bool = True, threads: int | None = None, init_from: str | os.PathLike | None = None,
                 init_modules: Sequence[str] | None = None, feature_cache_dir: str | os.PathLike | None = None) -> None:
        self.model_config, self.train_config = model_config, train_config
        # where the heads-only stages' input caches are shared between runs (vihope.train.cache_store)
        self.feature_cache_dir = None if feature_cache_dir is None else Path(feature_cache_dir)
        self.data_root, self.out_dir = Path(data_root), Path(out_dir)
        self.objects = None if objects is None else list(objects)
        self.command = command if command is not None else " ".join(sys.argv)
        self.progress = progress
        if threads is not None:
            torch.set_num_threads(int(threads))
        if model_config.head_members > 1:
            raise ValueError(f"ModelConfig.head_members = {model_config.head_members}: pose-head ensembles are not "
                             "trained as one; train single-head refit runs with different --seed values and merge them with "
                             "vihope-ensemble")
        self.stages: list[Stage] = plan_stages(model_config, train_config)
        if not self.stages:
            raise ValueError("every stage of this model has 0 epochs; raise the epochs of the TrainConfig")
        mc, tc = model_config, train_config
        kw = dict(objects=self.objects, use_depth=mc.use_depth, use_tactile=mc.use_tactile, voxel=mc.voxel,
                  max_target_points=tc.max_target_points)
        self.train_set = VisuoTactileDataset(self.data_root, "train", **kw)
        try:
            # validation reads val_samples spread over the split (it is ordered by object)
            self.val_set: VisuoTactileDataset | None = VisuoTactileDataset(self.data_root, "val", **kw).evenly_spaced(
                train_config.val_samples)
        except ValueError:
            self.val_set = None
        if len(self.train_set) < 2:
            raise ValueError(f"the train split of {self.data_root} has {len(self.train_set)} usable samples; need >= 2")
        check_outlier_radius(self.train_set, mc.voxel.outlier_radius)
        self.generator = torch.Generator().manual_seed(tc.seed)
        self.model = build_model(mc, seed=tc.seed)
        self.init_from = None if init_from is None else str(Path(init_from).resolve())
        self.init_modules = None if init_modules is None else list(init_modules)
        if init_from is not None:
            if not Path(init_from).exists():
                raise FileNotFoundError(f"--init-from checkpoint {init_from} does not exist")
            self.warm_start = load_initial_weights(self.model, init_from, init_modules)
        if hasattr(self.model, "image_encoder"):
            self.model.image_encoder.dropout.generator = self.generator
        self.history: list[dict] = []

    # ------------------------------------------------------------ checkpoint
    def _identity(self) -> dict:
        return {"model_config": self.model_config.to_dict(), "train_config": self.train_config.to_dict(),
                "data_root": str(self.data_root.resolve()), "objects": self.objects,
                "init_from": self.init_from, "init_modules": self.init_modules}

    def _metadata(self) -> dict:
        manifest = self.train_set.manifest
        gen = manifest.get("generator_config", {})
        return {"command": self.command, "data_root": str(self.data_root.resolve()),
                "init_from": self.init_from, "init_modules": self.init_modules,
                "data_seed": data_seed(gen), "generator_config": gen,
                "object_names": self.train_set.object_names, "symmetries": manifest["symmetries"],
                "train_objects": [self.train_set.object_names[i] for i in self.train_set.object_ids],
                "train_config": self.train_config.to_dict(), "train_samples": len(self.train_set),
                "history": self.history, "final_metrics": self.history[-1] if self.history else {}}

    def _save(self, stage_index: int, epochs_done: int, opts: dict[str, torch.optim.Optimizer],
              stage_snapshot: str | None = None) -> None:
        """Write checkpoint.pt and model.pt (and ``stage_<stage_snapshot>.pt`` at the end of a stage)."""
        meta = self._metadata()
        state = {"stage_index": stage_index, "epochs_done": epochs_done,
                 "optimizers": {k: o.state_dict() for k, o in opts.items()},
                 "generator_state": self.generator.get_state(), "identity": json.dumps(self._identity())}
        base = model_payload(self.model, self.model_config, self.train_set.preprocess_config, meta)
        save_checkpoint(self.out_dir / "checkpoint.pt", {**base, "train_state": state})
        save_checkpoint(self.out_dir / "model.pt", base)
        if stage_snapshot is not None:
            save_checkpoint(self.out_dir / f"stage_{stage_snapshot}.pt", base)

    def _resume(self) -> tuple[int, int, dict | None]:
        path = self.out_dir / "checkpoint.pt"
        if not path.exists():
            return 0, 0, None
        payload = load_checkpoint(path)
        state = payload.get("train_state")
        if state is None:
            raise ValueError(f"{path} has no training state; it cannot be resumed")
        stored = json.loads(state["identity"])
        try:   # runs written before a TrainConfig field existed resume with its default
            stored["train_config"] = TrainConfig.from_dict(stored["train_config"]).to_dict()
        except (KeyError, TypeError, ValueError):
            pass
        if not self._continues(stored, int(state["stage_index"])):
            raise ValueError(f"{path} was trained with another model/train config or dataset; resume with the same "
                             "arguments (only stages that have not started may be given epochs), or use a new "
                             "--out folder")
        self.model.load_state_dict(payload["state_dict"])
        self.generator.set_state(state["generator_state"])
        self.history = list(payload["metadata"].get("history", []))
        return int(state["stage_index"]), int(state["epochs_done"]), state["optimizers"]

    def _continues(self, stored: dict, stage_index: int) -> bool:
        """Whether this trainer continues the run of identity ``stored`` (stopped in stage ``stage_index``):
        the same identity, or one that differs only in the epochs of stages that had not started
        (e.g. a finished run extended by a ``refit`` stage)."""
        stored, own = json.loads(json.dumps(stored)), json.loads(json.dumps(self._identity()))
        if stored == own:
            return True
        s_tc, o_tc = stored.pop("train_config"), own.pop("train_config")
        if stored != own or set(s_tc) != set(o_tc):
            return False
        changed = {k for k in s_tc if s_tc[k] != o_tc[k]}
        if not all(k.endswith("_epochs") for k in changed):
            return False
        done = plan_stages(self.model_config, TrainConfig.from_dict(s_tc))[:stage_index + 1]
        return self.stages[:len(done)] == done

    # ------------------------------------------------------------ logging
    def _write_logs(self) -> None:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(CSV_COLUMNS), extrasaction="ignore")
        w.writeheader()
        for row in self.history:
            w.writerow({k: row.get(k, "") for k in CSV_COLUMNS})
        for name, text in (("metrics.csv", buf.getvalue()), ("metrics.json", json.dumps(self.history, indent=1))):
            write_atomic(self.out_dir / name, lambda f, text=text: f.write(text.encode()))

    # ------------------------------------------------------------ training
    def _epoch_indices(self) -> torch.Tensor:
        n = len(self.train_set)
        want = self.train_config.samples_per_epoch or n
        reps = math.ceil(want / n)
        return torch.cat([torch.randperm(n, generator=self.generator) for _ in range(reps)])[:want]

    def _run_epoch(self, stage: Stage, opts: dict[str, torch.optim.Optimizer], label: str,
                   cache: HeadFeatureCache | None = None) -> dict[str, float]:
        tc = self.train_config
        idx = self._epoch_indices()
        bs = tc.batch_size
        batches = [idx[s:s + bs] for s in range(0, len(idx), bs)]
        batches = [b for b in batches if len(b) >= 2]  # BatchNorm needs two samples
        sums: dict[str, float] = {}
        bar = tqdm(batches, desc=label, disable=not self.progress, leave=False, file=sys.stderr)
        for b in bar:
            if cache is not None:
                logs = cached_pose_step(self.model, cache.batch(b), opts["g"], self.train_set.library, tc,
                                        self.generator)
            else:
                batch = self.train_set.batch(b)
                if tc.roll_deg > 0 and stage.name in _ROLL_STAGES:
                    batch = self._rolled(batch, self.generator)
                if tc.augment and stage.name in _IMAGE_STAGES:
                    batch["rgb_crop"] = augment_images(batch["rgb_crop"], self.generator, tc.jitter, tc.blur_prob)
                logs = train_step(self.model, stage.name, batch, opts, self.train_set.library, tc, self.generator)
            for k, v in logs.items():
                sums[k] = sums.get(k, 0.0) + v
            bar.set_postfix(loss=f"{logs['loss']:.4f}")
        means = {k: v / max(len(batches), 1) for k, v in sums.items()}
        return {**means, "samples": int(sum(len(b) for b in batches))}

    def _rolled(self, batch: dict[str, torch.Tensor], generator: torch.Generator) -> dict[str, torch.Tensor]:
        """``batch`` turned about the optical axis by random angles (targets recomputed at the new pose)."""
        angles = random_roll_angles(int(batch["pose"].shape[0]), self.train_config.roll_deg, generator)
        out = roll_batch(batch, angles)
        if "complete_voxels" in batch:
            out["complete_voxels"] = complete_voxels(self.train_set.library, out["object_id"], out["pose"], out["mu"],
                                                     out["sigma"], self.train_set.voxel).bool()
        return out

    def _uses_feature_cache(self, stage: Stage) -> bool:
        return (stage.name in HEAD_STAGES and self.train_config.cache_pose_features
                and supports_feature_cache(self.model))

    def _feature_caches(self, stage_index: int) -> tuple[HeadFeatureCache, HeadFeatureCache | None, dict[str, float]]:
        """Train and val head-input caches, and the validation shape metrics (frozen in this stage).

        The train cache holds the split and ``roll_copies`` rolled copies of it, their angles drawn
        from a generator of the stage's own (so a resumed stage rebuilds the same cache)."""
        train = self._stored_cache(self.train_set, None)
        if self.train_config.roll_copies > 0:
            g = torch.Generator().manual_seed(self.train_config.seed + _ROLL_CACHE_SEED + stage_index)
            copies = [head_feature_cache(self.model, self.train_set, transform=lambda b: self._rolled(_without_targets(b), g))
                      for _ in range(self.train_config.roll_copies)]
            train = HeadFeatureCache.concat([train, *copies])
        if self.val_set is None:
            return train, None, {}
        val = self._stored_cache(self.val_set, self.train_config.val_samples)
        shape = {k: v for k, v in validate(self.model, self.val_set, max_samples=self.train_config.val_samples).items()
                 if k in ("val_iou", "val_cd")}
        return train, val, shape

    def _stored_cache(self, dataset: VisuoTactileDataset, max_samples: int | None) -> HeadFeatureCache:
        """``head_feature_cache`` of ``dataset``, through the shared store when ``feature_cache_dir`` is set."""
        compute = lambda: head_feature_cache(self.model, dataset, max_samples=max_samples)  # noqa: E731
        if self.feature_cache_dir is None:
            return compute()
        key = feature_cache_key(self.model, self.model_config, dataset, max_samples)
        return cached_features(self.feature_cache_dir, key, compute)

    def run(self, resume: bool = False, stop_after: int | None = None) -> dict:
        """Train all stages (continuing from ``checkpoint.pt`` when ``resume``); returns the last log row.

        Args:
            stop_after: stop after this many epochs of THIS call (the run can be resumed later);
                None = train to the end.
        """
        self.out_dir.mkdir(parents=True, exist_ok=True)
        start_stage, start_epoch, opt_states = self._resume() if resume else (0, 0, None)
        if not resume and (self.out_dir / "checkpoint.pt").exists():
            raise FileExistsError(f"{self.out_dir} already holds a training run; pass resume=True (--resume) to "
                                  "continue it, or choose a new output folder")
        global_epoch = sum(s.epochs for s in self.stages[:start_stage]) + start_epoch
        done_here = 0
        for si in range(start_stage, len(self.stages)):
            stage = self.stages[si]
            first = start_epoch if si == start_stage else 0
            if first >= stage.epochs:
                continue
            if stage.name == "refit" and first == 0:
                self.model.heads.reset_parameters(seed=self.train_config.seed + 1)
            if stage.name in (*HEAD_STAGES, "direct") and first == 0 and self.train_config.standardize_head_inputs:
                frozen = stage.name == "refit" and self.train_config.standardize_frozen_features
                set_head_input_statistics(self.model, self.train_set, all_columns=frozen)
            opts = configure_stage(self.model, stage, self.train_config.e2e_completion_lr_scale)
            if opt_states is not None and si == start_stage and first > 0:
                for k, o in opts.items():
                    o.load_state_dict(opt_states[k])
            caches = self._feature_caches(si) if self._uses_feature_cache(stage) else None
            for epoch in range(first, stage.epochs):
                if stop_after is not None and done_here >= stop_after:
                    return self.history[-1] if self.history else {}
                done_here += 1
                t0 = time.perf_counter()
                global_epoch += 1
                lr = stage_lr(stage.lr, epoch, stage.epochs, self.train_config.lr_schedule)
                set_stage_lr(opts, lr)
                logs = self._run_epoch(stage, opts, f"{stage.name} {epoch + 1}/{stage.epochs}",
                                       None if caches is None else caches[0])
                if caches is not None and caches[1] is not None:
                    logs.update(validate_cached(self.model, caches[1], self.train_set.library))
                    logs.update(caches[2])
                elif self.val_set is not None and stage.name == "image":
                    logs.update(validate_image_rotation(self.model, self.val_set,
                                                        max_samples=self.train_config.val_samples))
                elif self.val_set is not None:
                    logs.update(validate(self.model, self.val_set, max_samples=self.train_config.val_samples))
                row = {"stage": stage.name, "stage_epoch": epoch + 1, "epoch": global_epoch, "lr": lr,
                       "seconds": round(time.perf_counter() - t0, 3), **logs}
                self.history.append(row)
                self._save(si, epoch + 1, opts, stage.name if epoch + 1 == stage.epochs else None)
                self._write_logs()
                if self.progress:
                    shown = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}
                    tqdm.write(json.dumps(shown), file=sys.stderr)
        return self.history[-1] if self.history else {}



def _without_targets(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A batch without ``complete_voxels`` (the cached heads-only stages need no shape target)."""
    return {k: v for k, v in batch.items() if k != "complete_voxels"}
