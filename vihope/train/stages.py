"""The training stages: which modules learn, their optimisers, and one optimisation step each.

ViHOPE (paper Sec. III-B): ``ae`` (E_AE + D_AE, Jaccard on randomly rotated complete shapes),
optionally ``image`` (not in the paper: FE_I + an auxiliary rotation head, symmetric rotation loss
on the crop alone),
``gan`` (G + F + FE_I with E/D frozen; LSGAN + alpha * Jaccard), ``pose`` (T^t + T^r with the
completion frozen; beta * point-cloud loss), ``e2e`` (G + F + FE_I + heads, E/D still frozen;
LSGAN + alpha * Jaccard + beta * point-cloud loss; every pose loss adds ``rotation_weight`` times the
symmetric rotation loss when that weight is > 0; ``TrainConfig.alpha_e2e`` and
``e2e_completion_lr_scale`` can give the completion side of ``e2e`` its own Jaccard weight and learning
rate, not in the paper). No-Shape-Completion has no ``gan`` stage and no
adversarial terms. Baselines: ``direct`` (ViTa/DenseFusion, everything, beta * point-cloud loss) and
``completion`` (voxel CNN, everything, Jaccard).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from vihope.data.library import ObjectLibrary
from vihope.data.targets import random_rotation_voxels
from vihope.losses import (jaccard_loss, lsgan_discriminator_loss, lsgan_generator_loss, point_cloud_distances,
                           symmetric_rotation_errors)
from vihope.models import ModelConfig
from vihope.models.rotation import quat_to_matrix_torch
from vihope.models.rotation_bins import bins_for_width, soft_bin_targets
from vihope.train.config import TrainConfig

__all__ = ["Stage", "HEAD_STAGES", "plan_stages", "configure_stage", "set_stage_lr", "train_step", "pose_loss"]


#: ViHOPE stages that train the pose heads alone, on frozen inputs.
HEAD_STAGES = ("pose", "refit")


@dataclass(frozen=True)
class Stage:
    """One stage: name, epochs, Adam learning rate."""

    name: str
    epochs: int
    lr: float


def plan_stages(model_config: ModelConfig, tc: TrainConfig) -> list[Stage]:
    """The stages (with > 0 epochs) for a model kind and its ablations."""
    kind = model_config.kind
    if kind == "vihope":
        stages = [Stage("ae", tc.ae_epochs, tc.lr_ae)]
        if tc.image_epochs > 0:
            if not model_config.image_pose_head:
                raise ValueError(f"TrainConfig.image_epochs is {tc.image_epochs} but the model has no image pose head; "
                                 "build it with ModelConfig(image_pose_head=True) (--image-pose-head) or set 0")
            stages.append(Stage("image", tc.image_epochs, tc.lr_image))
        if not model_config.no_shape_completion:
            stages.append(Stage("gan", tc.gan_epochs, tc.lr_gan))
        stages += [Stage("pose", tc.pose_epochs, tc.lr_pose), Stage("e2e", tc.e2e_epochs, tc.lr_e2e),
                   Stage("refit", tc.refit_epochs, tc.lr_pose)]
    elif kind in ("vita", "densefusion"):
        stages = [Stage("direct", tc.pose_epochs + tc.e2e_epochs, tc.lr_pose)]
    elif kind == "voxel_cnn":
        stages = [Stage("completion", tc.ae_epochs + tc.gan_epochs, tc.lr_ae)]
    else:
        raise ValueError(f"no training plan for model kind {kind!r}")
    return [s for s in stages if s.epochs > 0]


def _trainable(model: nn.Module, stage: str) -> tuple[list[nn.Module], list[nn.Module]]:
    """``(generator-side modules, discriminator modules)`` trained in ``stage``."""
    if stage in ("direct", "completion"):
        return [model], []
    adversarial = not model.config.no_shape_completion
    if stage == "ae":
        return [model.encoder, model.decoder], []
    if stage == "image":
        return [model.image_encoder, model.image_pose_head], []
    if stage == "gan":
        return [model.generator, model.image_encoder], [model.discriminator]
    if stage in HEAD_STAGES:
        return [model.heads], []
    if stage == "e2e":
        g = [model.generator, model.image_encoder, model.heads] if adversarial else [model.image_encoder, model.heads]
        return g, [model.discriminator] if adversarial else []
    raise ValueError(f"unknown stage {stage!r}")


def configure_stage(model: nn.Module, stage: Stage, completion_lr_scale: float = 1.0) -> dict[str, torch.optim.Optimizer]:
    """Freeze everything but the stage's modules (frozen ones in eval mode) and build Adam optimisers.

    Returns ``{"g": ...}`` plus ``"d"`` for adversarial stages. Each parameter group carries an
    ``lr_scale`` (its learning rate is ``lr_scale`` times the stage's, see :func:`set_stage_lr`):
    ``completion_lr_scale`` for the generator and the discriminator in the ``e2e`` stage, 1 otherwise.
    """
    if not 0.0 <= completion_lr_scale <= 1e3:
        raise ValueError(f"completion_lr_scale must be in [0, 1000], got {completion_lr_scale!r}")
    g_mods, d_mods = _trainable(model, stage.name)
    model.eval()
    model.requires_grad_(False)
    for m in g_mods + d_mods:
        m.train()
        m.requires_grad_(True)
    completion = (model.generator,) if stage.name == "e2e" and hasattr(model, "generator") else ()

    def groups(mods: list[nn.Module], scale_of) -> list[dict]:
        # one group per distinct scale, in module order (one group when every scale is 1)
        by_scale: dict[float, list[nn.Parameter]] = {}
        for m in mods:
            by_scale.setdefault(scale_of(m), []).extend(m.parameters())
        return [{"params": ps, "lr_scale": sc} for sc, ps in by_scale.items() if ps]

    e2e_scale = completion_lr_scale if stage.name == "e2e" else 1.0
    opts = {"g": torch.optim.Adam(groups(g_mods, lambda m: e2e_scale if m in completion else 1.0), lr=stage.lr)}
    if d_mods:
        opts["d"] = torch.optim.Adam(groups(d_mods, lambda m: e2e_scale), lr=stage.lr)
    set_stage_lr(opts, stage.lr)
    return opts


def set_stage_lr(opts: dict[str, torch.optim.Optimizer], lr: float) -> None:
    """Set every parameter group's learning rate to ``lr`` times its ``lr_scale`` (1 if it has none)."""
    for o in opts.values():
        for group in o.param_groups:
            group["lr"] = lr * group.get("lr_scale", 1.0)


def pose_loss(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], library: ObjectLibrary,
               tc: TrainConfig, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """``(weighted total, point-cloud term in metres)``: ``beta * point + rotation_weight * rotation``.

    With rotation hypotheses (``out`` has ``quaternions (B, M, 4)`` and ``rotation_scores (B, M)``),
    each sample's loss is that of its best hypothesis (winner takes all), relaxed by
    ``hypothesis_relax`` times the mean over all of them (so none is left untrained), plus
    ``hypothesis_weight`` times the cross-entropy of the scores against the winner; the point term
    reported is the winner's.

    With a rotation grid (``out`` has ``rotation_logits (B, N)``, rotation "bins"), the point term
    takes the true rotation, so it trains the translation alone, and the rotation's loss is
    ``bins_weight`` times the cross-entropy of the grid's scores against
    :func:`vihope.models.rotation_bins.soft_bin_targets` (the symmetries Angular-S counts).
    """
    oid = batch["object_id"].long()
    m = library.model_points.shape[1]
    sel = torch.randperm(m, generator=generator)[:min(tc.loss_points, m)]
    pts = library.model_points[oid][:, sel]
    pose = batch["pose"].float()
    logits = out.get("rotation_logits")
    if logits is not None:
        point = point_cloud_distances(pts, pose[:, 3:], pose[:, :3], pose[:, 3:], out["position"],
                                      library.use_add_s[oid])
        targets = soft_bin_targets(pose[:, 3:], oid, library.symmetries, bins_for_width(logits.shape[1]))
        ce = -(targets * F.log_softmax(logits, dim=1)).sum(dim=1)
        return (tc.beta * point + tc.bins_weight * ce).mean(), point.mean()
    quats = out.get("quaternions")
    k = 1 if quats is None else quats.shape[1]
    q_est = out["quaternion"][:, None] if quats is None else quats
    rep = (lambda x: x) if k == 1 else (lambda x: x.repeat_interleave(k, dim=0))
    point = point_cloud_distances(rep(pts), rep(pose[:, 3:]), rep(pose[:, :3]), q_est.reshape(-1, 4),
                                  rep(out["position"]), rep(library.use_add_s[oid])).reshape(-1, k)
    per = tc.beta * point
    if tc.rotation_weight > 0:
        rot = symmetric_rotation_errors(quat_to_matrix_torch(q_est.reshape(-1, 4)), rep(quat_to_matrix_torch(pose[:, 3:])),
                                        rep(library.symmetry_rotations[oid]), rep(library.symmetry_axis[oid]),
                                        rep(library.has_symmetry_axis[oid]))
        per = per + tc.rotation_weight * rot.reshape(-1, k)
    if k == 1:
        return per.mean(), point.mean()
    best = per.detach().argmin(dim=1)
    win = per.gather(1, best[:, None])[:, 0]
    total = ((1.0 - tc.hypothesis_relax) * win + tc.hypothesis_relax * per.mean(dim=1)).mean()
    total = total + tc.hypothesis_weight * F.cross_entropy(out["rotation_scores"], best)
    return total, point.gather(1, best[:, None]).mean()


def _step(opt: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()


def train_step(model: nn.Module, stage: str, batch: dict[str, torch.Tensor], opts: dict[str, torch.optim.Optimizer],
               library: ObjectLibrary, tc: TrainConfig, generator: torch.Generator) -> dict[str, float]:
    """One optimisation step of ``stage`` on ``batch``; returns the loss terms (floats), ``loss`` = total."""
    cfg: ModelConfig = model.config
    logs: dict[str, float] = {}
    if stage == "ae":
        target = random_rotation_voxels(library, batch["object_id"], batch["pose"], batch["mu"], batch["sigma"],
                                        cfg.voxel, generator)
        loss = jaccard_loss(torch.sigmoid(model.decoder(model.encoder(target))), target)
        _step(opts["g"], loss)
        return {"loss": loss.item(), "jaccard": loss.item()}
    if stage == "image":
        oid = batch["object_id"].long()
        loss = symmetric_rotation_errors(model.image_rotation(batch), quat_to_matrix_torch(batch["pose"][:, 3:].float()),
                                         library.symmetry_rotations[oid], library.symmetry_axis[oid],
                                         library.has_symmetry_axis[oid]).mean()
        _step(opts["g"], loss)
        return {"loss": loss.item(), "rotation": loss.item()}
    if stage == "completion":
        out = model(batch)
        loss = jaccard_loss(torch.sigmoid(out["voxel_logits"]), batch["complete_voxels"])
        _step(opts["g"], loss)
        return {"loss": loss.item(), "jaccard": loss.item()}
    if stage == "direct":
        lp, point = pose_loss(model(batch), batch, library, tc, generator)
        _step(opts["g"], lp)
        return {"loss": lp.item(), "point": point.item()}
    if stage in HEAD_STAGES:
        with torch.no_grad():
            enc = model.encode_inputs(batch)
            latent = model.complete(enc["latent_partial"], enc["image_feature"])
        lp, point = pose_loss(model.pose_outputs(latent, enc), batch, library, tc, generator)
        _step(opts["g"], lp)
        return {"loss": lp.item(), "point": point.item()}
    if stage not in ("gan", "e2e"):
        raise ValueError(f"unknown stage {stage!r}")
    target = batch["complete_voxels"].float()
    enc = model.encode_inputs(batch)
    latent = model.complete(enc["latent_partial"], enc["image_feature"])
    total = torch.zeros(())
    if "d" in opts:
        cond = model.gan_condition(enc["image_feature"])
        with torch.no_grad():
            real = model.encoder(target)
        c_det = None if cond is None else cond.detach()
        d_loss = lsgan_discriminator_loss(model.discriminator(real, c_det), model.discriminator(latent.detach(), c_det))
        _step(opts["d"], d_loss)
        g_adv = lsgan_generator_loss(model.discriminator(latent, cond))
        recon = jaccard_loss(torch.sigmoid(model.decoder(latent)), target)
        alpha = tc.alpha if stage == "gan" or tc.alpha_e2e is None else tc.alpha_e2e
        total = total + g_adv + alpha * recon
        logs.update(d_loss=d_loss.item(), g_adv=g_adv.item(), jaccard=recon.item())
    if stage == "e2e":
        lp, point = pose_loss(model.pose_outputs(latent, enc), batch, library, tc, generator)
        total = total + lp
        logs["point"] = point.item()
    _step(opts["g"], total)
    logs["loss"] = total.item()
    return logs
