"""Training configuration and presets.

The paper trains ViHOPE in four stages with Adam: (i) autoencoder, lr 1e-3, 500 epochs; (ii) cGAN
with E/D frozen, 5e-4, 1000; (iii) pose heads with completion frozen, 1e-3, 1000; (iv) end to end,
5e-5, 2000; alpha = 30, beta = 5000. Presets: ``paper`` (those epochs, the paper's loss alone),
``default`` (sized to train the shipped model within ~30 min on a 2-core CPU, with the auxiliary
symmetric rotation loss at weight 30: on this budget the point-cloud loss alone leaves rotation at
chance level), ``tiny`` (smoke tests).

A fifth ViHOPE stage, not in the paper, ``refit`` (``refit_epochs``, lr ``lr_pose``, 0 = off; the
``default`` preset runs it): after the end-to-end stage, the pose heads are re-initialised and
trained alone on the final frozen features. The end-to-end stage changes the generator and the
image encoder, but at its learning rate (5e-5) and on a CPU budget of epochs the heads cannot follow;
fresh heads on those features read the rotation much better (see the model card).

Baselines: ``vita``/``densefusion`` train in one "direct" stage (lr ``lr_pose``, epochs
``pose_epochs + e2e_epochs``); ``voxel_cnn`` in one "completion" stage (lr ``lr_ae``, epochs
``ae_epochs + gan_epochs``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

__all__ = ["TrainConfig", "PRESETS", "preset", "LR_SCHEDULES", "stage_lr"]

LR_SCHEDULES = ("constant", "cosine")


def _int_in(name: str, v: object, lo: int, hi: int) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ValueError(f"TrainConfig.{name} must be an integer in [{lo}, {hi}], got {v!r}")


def _float_in(name: str, v: object, lo: float, hi: float) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= float(v) <= hi:
        raise ValueError(f"TrainConfig.{name} must be a number in [{lo}, {hi}], got {v!r}")


@dataclass(frozen=True)
class TrainConfig:
    """Epochs, learning rates, loss weights, batching and augmentation.

    Attributes:
        ae_epochs, gan_epochs, pose_epochs, e2e_epochs: epochs of the four stages (0 skips one).
        image_epochs: epochs of ViHOPE's ``image`` stage (not in the paper; 0 = off): after the
            autoencoder and before the cGAN, the image encoder alone learns to read the object's
            rotation from the RGB crop through the auxiliary head of ``ModelConfig.image_pose_head``
            (symmetric rotation loss; lr ``lr_image``).
        refit_epochs: epochs of the ``refit`` stage after them (fresh pose heads on the final
            frozen features, lr ``lr_pose``; ViHOPE and its ablations only; 0 = off).
        lr_ae, lr_gan, lr_pose, lr_e2e: Adam learning rates of the stages.
        alpha: reconstruction (Jaccard) weight; beta: point-cloud loss weight (loss in metres).
        alpha_e2e: the Jaccard weight of the ``e2e`` stage alone (None = ``alpha``, the paper's).
            Not in the paper: there the point-cloud term (beta * ~2 cm = ~100) outweighs the
            reconstruction term (30 * ~0.4 = ~12) and pulls the completion away from the shape.
        e2e_completion_lr_scale: in the ``e2e`` stage, the generator's and discriminator's learning
            rate as a multiple of ``lr_e2e`` (1 = the paper's one learning rate; 0 freezes them).
        rotation_weight: weight of the auxiliary symmetric rotation loss
            (:func:`vihope.losses.symmetric_rotation_loss`) added to the pose loss; 0 = the paper's
            loss alone (the ``paper`` preset). Not in the paper: see the model card for its effect.
        batch_size: samples per step.
        samples_per_epoch: samples drawn per epoch (with replacement across epochs), None = one
            pass over the train split.
        val_samples: validation samples per epoch (spread evenly over the val split, which is ordered
            by object; before session 7 the first ones), None = all.
        loss_points: model points used per sample by the point-cloud loss (random subset).
        augment: colour jitter + Gaussian blur on the image during training.
        jitter: strength of brightness/contrast/saturation jitter, in [0, 1).
        blur_prob: probability of blurring an image.
        standardize_head_inputs: at the start of the ``pose`` (``direct``) stage, z-score the pose
            heads' metric inputs ``mu^p, sigma^p`` with training-set statistics (:mod:`vihope.train.head_stats`).
        standardize_frozen_features: in the ``refit`` stage, where every module has been trained
            and is frozen, z-score the latents and the image feature too (every head input; with
            ``standardize_head_inputs``). The ``pose`` and ``direct`` stages keep the metric
            columns only (see :mod:`vihope.train.head_stats`). Not in the paper.
        cache_pose_features: in ViHOPE's ``pose`` stage (heads only, the rest frozen), compute the
            heads' inputs once per split and train on them (:mod:`vihope.train.feature_cache`; about
            2.5x cheaper per sample; no image augmentation in that stage).
        lr_schedule: "constant" (each stage at its learning rate) or "cosine" (each stage decays
            from its learning rate to 0 over its epochs, half a cosine, set per epoch).
        hypothesis_weight: weight of the cross-entropy that trains the scores of rotation
            hypotheses (``ModelConfig.rotation_hypotheses > 1``; see :func:`vihope.train.stages.pose_loss`).
        hypothesis_relax: share of the mean loss over all hypotheses mixed into the winner's, in
            [0, 1) (0 = pure winner-takes-all).
        bins_weight: weight of the cross-entropy that trains a rotation grid's scores
            (``ModelConfig.rotation_representation = "bins"``; see :func:`vihope.train.stages.pose_loss`).
        roll_deg: the roll augmentation (:mod:`vihope.train.roll_augment`; not in the paper): each
            training sample's scene turned about the camera's optical axis by an angle uniform in
            ``[-roll_deg, roll_deg]`` degrees, drawn per sample and step in every stage that reads
            poses or images (not the autoencoder's, whose shapes are randomly rotated anyway);
            0 = off.
        roll_copies: in cached heads-only stages (``pose``, ``refit``), rolled copies of the train
            split added to the cache (each sample turned once more by a fresh angle; the cache then
            holds ``1 + roll_copies`` times the split); needs ``roll_deg > 0``.
        seed: seeds the torch.Generator behind every random draw of training (and the model init).
        max_target_points: cap on object samples for the voxel targets (None = all).
    """

    ae_epochs: int = 6
    gan_epochs: int = 6
    pose_epochs: int = 6
    e2e_epochs: int = 6
    image_epochs: int = 0
    refit_epochs: int = 0
    lr_ae: float = 1e-3
    lr_gan: float = 5e-4
    lr_pose: float = 1e-3
    lr_e2e: float = 5e-5
    lr_image: float = 1e-3
    alpha: float = 30.0
    alpha_e2e: float | None = None
    e2e_completion_lr_scale: float = 1.0
    beta: float = 5000.0
    rotation_weight: float = 0.0
    batch_size: int = 32
    samples_per_epoch: int | None = None
    val_samples: int | None = 1024
    loss_points: int = 200
    augment: bool = True
    jitter: float = 0.3
    blur_prob: float = 0.3
    standardize_head_inputs: bool = True
    standardize_frozen_features: bool = True
    cache_pose_features: bool = True
    lr_schedule: str = "constant"
    hypothesis_weight: float = 10.0
    hypothesis_relax: float = 0.05
    bins_weight: float = 1.0
    roll_deg: float = 0.0
    roll_copies: int = 0
    seed: int = 0
    max_target_points: int | None = None

    def __post_init__(self) -> None:
        for name in ("ae_epochs", "gan_epochs", "pose_epochs", "e2e_epochs", "refit_epochs", "image_epochs"):
            _int_in(name, getattr(self, name), 0, 100_000)
        for name in ("lr_ae", "lr_gan", "lr_pose", "lr_e2e", "lr_image"):
            _float_in(name, getattr(self, name), 1e-9, 1.0)
        _float_in("alpha", self.alpha, 0.0, 1e6)
        if self.alpha_e2e is not None:
            _float_in("alpha_e2e", self.alpha_e2e, 0.0, 1e6)
        _float_in("e2e_completion_lr_scale", self.e2e_completion_lr_scale, 0.0, 1e3)
        _float_in("beta", self.beta, 0.0, 1e7)
        _float_in("rotation_weight", self.rotation_weight, 0.0, 1e7)
        _int_in("batch_size", self.batch_size, 2, 4096)
        if self.samples_per_epoch is not None:
            _int_in("samples_per_epoch", self.samples_per_epoch, 1, 10 ** 9)
        if self.val_samples is not None:
            _int_in("val_samples", self.val_samples, 1, 10 ** 9)
        _int_in("loss_points", self.loss_points, 1, 100_000)
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"TrainConfig.lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        for name in ("augment", "standardize_head_inputs", "standardize_frozen_features", "cache_pose_features"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"TrainConfig.{name} must be a bool, got {getattr(self, name)!r}")
        _float_in("jitter", self.jitter, 0.0, 0.99)
        _float_in("blur_prob", self.blur_prob, 0.0, 1.0)
        _float_in("hypothesis_weight", self.hypothesis_weight, 0.0, 1e6)
        _float_in("hypothesis_relax", self.hypothesis_relax, 0.0, 0.99)
        _float_in("bins_weight", self.bins_weight, 0.0, 1e6)
        _float_in("roll_deg", self.roll_deg, 0.0, 180.0)
        _int_in("roll_copies", self.roll_copies, 0, 64)
        if self.roll_copies > 0 and self.roll_deg == 0:
            raise ValueError(f"TrainConfig.roll_copies is {self.roll_copies} but roll_deg is 0: rolled copies need "
                             "a roll range; set roll_deg > 0 or roll_copies = 0")
        _int_in("seed", self.seed, 0, 2 ** 63 - 1)
        if self.max_target_points is not None:
            _int_in("max_target_points", self.max_target_points, 100, 10 ** 8)

    def to_dict(self) -> dict:
        """JSON-friendly form."""
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "TrainConfig":
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        names = {f.name for f in dataclasses.fields(TrainConfig)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"TrainConfig: unknown keys {sorted(unknown)}; expected a subset of {sorted(names)}")
        return TrainConfig(**d)


PRESETS: dict[str, dict] = {
    "tiny": {"ae_epochs": 2, "gan_epochs": 2, "pose_epochs": 2, "e2e_epochs": 2, "batch_size": 16,
             "samples_per_epoch": 64, "val_samples": 32},
    "default": {"ae_epochs": 6, "gan_epochs": 6, "pose_epochs": 8, "e2e_epochs": 8, "refit_epochs": 8, "batch_size": 32,
                "samples_per_epoch": 6144, "val_samples": 1024, "rotation_weight": 30.0},
    "paper": {"ae_epochs": 500, "gan_epochs": 1000, "pose_epochs": 1000, "e2e_epochs": 2000, "batch_size": 32,
              "samples_per_epoch": None, "val_samples": None, "rotation_weight": 0.0},
}


def stage_lr(base_lr: float, epoch: int, epochs: int, schedule: str) -> float:
    """Learning rate of 0-based ``epoch`` of a stage of ``epochs`` epochs starting at ``base_lr``."""
    if schedule == "constant":
        return base_lr
    if schedule == "cosine":
        return base_lr * 0.5 * (1.0 + math.cos(math.pi * epoch / max(epochs, 1)))
    raise ValueError(f"lr schedule must be one of {LR_SCHEDULES}, got {schedule!r}")


def preset(name: str, **overrides: object) -> TrainConfig:
    """A :class:`TrainConfig` from a preset name, with keyword overrides."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return TrainConfig(**{**PRESETS[name], **overrides})
