"""The full ViHOPE network (paper Fig. 2) with the Table II ablation switches.

``forward(batch)`` runs: partial cloud -> normalise (mu^p, sigma^p) -> voxels V^p -> E_AE -> l^p;
image -> FE_I -> f_i; G(l^p, f_i) -> l̂^c (skipped by No-Shape-Completion, which uses l^p);
D_AE(l̂^c) -> completed voxel logits; pose heads on concat(l̂^c, f_i, mu^p, sigma^p, l^p), and the
colour layout of :mod:`vihope.models.color_grid` after them when ``ModelConfig.color_grid > 0``.
With ``ModelConfig.surface_grid >= 0`` the surface orientation of
:mod:`vihope.models.surface_features` follows ``sigma^p``: like ``mu^p, sigma^p`` it has no weights
and is z-scored, unfloored, as one of the heads' metric columns (:attr:`ViHOPENet.head_geometry_columns`).
With ``ModelConfig.mode_chooser > 0`` the rotation in eval mode is the grid mode that
:mod:`vihope.models.mode_chooser` picks from the coloured depth points (in training, the heads' own).
With ``ModelConfig.pose_refiner > 0`` the pose in eval mode is then corrected by
:mod:`vihope.models.pose_refiner` from the coloured cloud in the pose's object frame.
"""

from __future__ import annotations

from concurrent.futures import Executor

import torch
from torch import nn

from vihope.models.autoencoder import VoxelDecoder, VoxelEncoder
from vihope.models.color_grid import cloud_colors, color_grid_dim, color_grid_feature, visible_colors
from vihope.models.concurrency import run_on
from vihope.models.config import ModelConfig
from vihope.models.gan import LatentDiscriminator, LatentGenerator
from vihope.models.image_encoder import build_image_encoder
from vihope.models.inputs import image_tensor, model_cloud
from vihope.models.rotation import rotation_6d_to_matrix
from vihope.models.surface_features import surface_feature, surface_feature_dim
from vihope.models.head_ensemble import build_pose_heads
from vihope.models.label_side import label_side_crops
from vihope.models.mode_chooser import ModeChooser
from vihope.models.pose_heads import head_outputs, mlp
from vihope.models.pose_refiner import PoseRefiner

__all__ = ["ViHOPENet"]


class ViHOPENet(nn.Module):
    """ViHOPE: shape completion in latent space + pose MLPs. Outputs are dicts of tensors.

    Output keys of :meth:`forward`: ``position (B,3)`` m, ``quaternion (B,4)`` unit wxyz,
    ``quaternions (B,M,4)`` and ``rotation_scores (B,M)`` (with M > 1 rotation hypotheses),
    ``voxel_logits (B,R,R,R)`` (when ``decode``), ``latent (B,L)`` = l̂^c, ``latent_partial (B,L)``,
    ``image_feature (B,F)``, ``mu (B,3)``, ``sigma (B,)``, ``usable (B,)`` bool; with a mode chooser in
    eval mode also ``rotation_mode (B,)`` (the chosen mode's index, 0 = the heads' first) and the
    chooser's inputs ``visible_points (B,Nd,3)``, ``visible (B,Nd)``, ``visible_colors (B,Nd,3)``; with a
    pose refiner in eval mode ``position`` and ``quaternion`` are the refined pose, ``unrefined_position``
    and ``unrefined_quaternion`` the pose before it, and the refiner's inputs ``cloud_points (B,N,3)``,
    ``cloud_valid (B,N)``, ``cloud_tactile (B,N)``, ``cloud_colors (B,N,3)``.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if config.kind != "vihope":
            raise ValueError(f"ViHOPENet needs ModelConfig(kind='vihope'), got kind {config.kind!r}")
        self.config = config
        r, ch, lat = config.voxel.resolution, config.ae_channels, config.latent_dim
        self.encoder = VoxelEncoder(r, ch, lat)
        self.decoder = VoxelDecoder(r, ch, lat)
        self.image_encoder = build_image_encoder(config.image_channels, config.image_feature_dim,
                                                 config.image_dropout, config.resnet34_weights)
        cond = 0 if config.no_vis_gan else config.image_feature_dim
        self.generator = LatentGenerator(lat, cond, config.gan_hidden)
        self.discriminator = LatentDiscriminator(lat, cond, config.gan_hidden)
        if config.image_pose_head:   # the image stage's auxiliary head: f_i -> 6-D rotation
            self.image_pose_head = mlp(config.image_feature_dim, (256,), 6)
        f_dim = 0 if config.no_vis_mlp else config.image_feature_dim
        self.heads = build_pose_heads(2 * lat + f_dim + 4 + surface_feature_dim(config.surface_grid)
                                      + color_grid_dim(config.color_grid), config)
        self.mode_chooser = ModeChooser.from_config(config)
        self.pose_refiner = (PoseRefiner(config.pose_refiner, config.pose_refiner_points, config.pose_refiner_iterations)
                             if config.pose_refiner else None)

    def image_rotation(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """``(B, 3, 3)`` rotation the auxiliary image head reads from the RGB crop alone (``image`` stage)."""
        if not self.config.image_pose_head:
            raise ValueError("this ViHOPE has no image pose head; build it with ModelConfig(image_pose_head=True)")
        return rotation_6d_to_matrix(self.image_pose_head(self.image_encoder(image_tensor(batch["rgb_crop"]))))

    def gan_condition(self, image_feature: torch.Tensor) -> torch.Tensor | None:
        """The cGAN's condition: ``f_i``, or None for No-Vis-GAN."""
        return None if self.config.no_vis_gan else image_feature

    def encode_inputs(self, batch: dict[str, torch.Tensor], executor: Executor | None = None
                      ) -> dict[str, torch.Tensor]:
        """Partial latent, image feature and normalisation of a batch (E_AE on ``executor``'s thread
        while the rest runs, when one is given: :mod:`vihope.models.concurrency`)."""
        cfg = self.config
        cloud = model_cloud(batch, cfg)
        vp = cloud.voxels(cfg.voxel.resolution, cfg.voxel.extent)
        image = image_tensor(batch["rgb_crop"])
        latent_partial = run_on(executor, self.encoder, vp)
        image_feature = self.image_encoder(image)
        extra = {}
        choosing = bool(cfg.mode_chooser) and not self.training
        refining = self.pose_refiner is not None and not self.training
        if refining:   # every row coloured once: the refiner's, and the depth rows' for the others
            colors = cloud_colors(batch, cloud, image)
            seen = (*cloud.visible_depth(), colors[:, :cloud.depth_rows])
            extra.update(cloud_points=cloud.points, cloud_valid=cloud.valid, cloud_tactile=cloud.is_tactile,
                         cloud_colors=colors)
        else:
            seen = visible_colors(batch, cloud, image) if cfg.color_grid or choosing else None   # coloured once, for both
        if cfg.color_grid:
            extra["color_grid"] = color_grid_feature(batch, cloud, cfg.color_grid, image, seen)
        if cfg.surface_grid >= 0:
            extra["surface"] = surface_feature(batch, cloud, cfg.surface_grid)
        if choosing:
            extra.update(visible_points=seen[0], visible=seen[1], visible_colors=seen[3])
            if cfg.mode_chooser_label_side:
                extra["label_crops"] = label_side_crops(batch)
        return {"latent_partial": latent_partial.result(), "image_feature": image_feature, "mu": cloud.mu,
                "sigma": cloud.sigma, "usable": cloud.usable, "partial_voxels": vp, **extra}

    def complete(self, latent_partial: torch.Tensor, image_feature: torch.Tensor) -> torch.Tensor:
        """``l̂^c``: the generator's output (or ``l^p`` itself for No-Shape-Completion)."""
        if self.config.no_shape_completion:
            return latent_partial
        return self.generator(latent_partial, self.gan_condition(image_feature))

    @property
    def head_geometry_columns(self) -> tuple[int, int]:
        """``[start, stop)`` of ``mu^p, sigma^p`` (metres) and the surface orientation (when on) in
        :meth:`head_features`: the weight-free columns z-scored without a floor."""
        start = self.config.latent_dim + (0 if self.config.no_vis_mlp else self.config.image_feature_dim)
        return start, start + 4 + surface_feature_dim(self.config.surface_grid)

    def head_features(self, latent: torch.Tensor, enc: dict[str, torch.Tensor]) -> torch.Tensor:
        """``(B, D)`` pose-head input ``concat(l̂^c, f_i, mu^p, sigma^p[, surface], l^p[, colour grid])``
        (no ``f_i`` for No-Vis-MLP)."""
        parts = [latent]
        if not self.config.no_vis_mlp:
            parts.append(enc["image_feature"])
        parts += [enc["mu"], enc["sigma"][:, None]]
        if self.config.surface_grid >= 0:
            parts.append(enc["surface"].to(latent.dtype))
        parts.append(enc["latent_partial"])
        if self.config.color_grid:
            parts.append(enc["color_grid"].to(latent.dtype))
        return torch.cat(parts, dim=1)

    def pose(self, latent: torch.Tensor, enc: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Pose heads on :meth:`head_features`: ``(position (B, 3) m, quaternion (B, 4))``."""
        return self.heads(self.head_features(latent, enc), enc["mu"], enc["sigma"])

    def pose_outputs(self, latent: torch.Tensor, enc: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """:func:`head_outputs` of the pose heads on :meth:`head_features` (every hypothesis, for the losses)."""
        return head_outputs(self.heads, self.head_features(latent, enc), enc["mu"], enc["sigma"])

    def chosen_pose(self, latent: torch.Tensor, enc: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The heads' position and the rotation mode the chooser picks: ``position (B, 3)``,
        ``quaternion (B, 4)``, ``rotation_mode (B,)`` (needs a mode chooser and :meth:`encode_inputs` in eval mode)."""
        if self.mode_chooser is None or "visible_points" not in enc:
            raise ValueError("chosen_pose needs ModelConfig.mode_chooser > 0 and encode_inputs run in eval mode")
        position, probs = self.heads(self.head_features(latent, enc), enc["mu"], enc["sigma"], probabilities=True)
        quaternion, chosen = self.mode_chooser(probs, self.config.rotation_bins, position, enc["visible_points"],
                                               enc["visible"], enc["visible_colors"], enc.get("label_crops"))
        return {"position": position, "quaternion": quaternion, "rotation_mode": chosen}

    def forward(self, batch: dict[str, torch.Tensor], decode: bool = True, executor: Executor | None = None
                ) -> dict[str, torch.Tensor]:
        """The outputs of the class docstring. ``executor`` (inference): E_AE and D_AE run on its
        thread beside the image encoder and the pose heads (:mod:`vihope.models.concurrency`; the same
        outputs bit for bit)."""
        enc = self.encode_inputs(batch, executor)
        latent = self.complete(enc["latent_partial"], enc["image_feature"])
        voxels = run_on(executor, self.decoder, latent) if decode else None
        chosen = self.mode_chooser is not None and not self.training
        out = {**enc, "latent": latent, **(self.chosen_pose(latent, enc) if chosen else self.pose_outputs(latent, enc))}
        if self.pose_refiner is not None and not self.training:
            out["unrefined_position"], out["unrefined_quaternion"] = out["position"], out["quaternion"]
            out["quaternion"], out["position"] = self.pose_refiner.refine(
                out["quaternion"], out["position"], enc["cloud_points"], enc["cloud_valid"], enc["cloud_tactile"],
                enc["cloud_colors"])
        if voxels is not None:
            out["voxel_logits"] = voxels.result()
        return out
