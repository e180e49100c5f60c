"""One frozen config for every model: ViHOPE (with the paper's ablation switches) and the baselines.

``kind``:

- ``"vihope"``: voxel autoencoder + image encoder + latent cGAN + pose MLPs (the paper's Fig. 2).
- ``"vita"``: ViTa-style baseline — PointNet-like per-point features of the visuotactile cloud fused
  with global image features, pose regressed directly, no shape completion.
- ``"densefusion"``: DenseFusion-style baseline — per-point geometry features fused with per-pixel
  colour features at each point's projection, RGB + depth only (no tactile).
- ``"voxel_cnn"``: Watkins-Valls-style voxel-to-voxel 3D CNN shape completion (no pose; Table I).

Ablation switches (ViHOPE only; the rows of the paper's Table II): ``no_shape_completion`` (pose
heads read the partial latent instead of the completed one), ``no_vis_gan`` (cGAN not conditioned
on the image), ``no_vis_mlp`` (pose heads without image features), ``no_tactile`` (tactile points
dropped), ``no_point_cloud`` (depth points dropped). "Vision Only" completion of Table I is
``no_tactile``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from vihope.voxels import VoxelConfig

__all__ = ["ModelConfig", "MODEL_KINDS", "ABLATIONS", "MAX_HYPOTHESES", "MAX_HEAD_MEMBERS", "MAX_COLOR_GRID", "MAX_SURFACE_GRID",
           "MIN_BINS", "MAX_BINS"]

#: Most rotation hypotheses a pose head may have (``ModelConfig.rotation_hypotheses``).
MAX_HYPOTHESES = 8

#: Most pose heads an ensemble may average (``ModelConfig.head_members``).
MAX_HEAD_MEMBERS = 16
#: Largest ``ModelConfig.color_grid`` (8 cells per axis: 2,048 head inputs).
MAX_COLOR_GRID = 8
#: Largest ``ModelConfig.surface_grid`` (8 cells per axis: 1,536 per-cell normal values).
MAX_SURFACE_GRID = 8

MODEL_KINDS = ("vihope", "vita", "densefusion", "voxel_cnn")
ABLATIONS = ("no_shape_completion", "no_vis_gan", "no_vis_mlp", "no_tactile", "no_point_cloud")


#: Smallest and largest rotation grid (``ModelConfig.rotation_bins``).
MIN_BINS, MAX_BINS = 64, 65536


def _positive_int(name: str, v: object, lo: int = 1, hi: int = 4096) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ValueError(f"ModelConfig.{name} must be an integer in [{lo}, {hi}], got {v!r}")


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of one model (see the module docstring for ``kind`` and the ablations).

    Attributes:
        kind: one of :data:`MODEL_KINDS`.
        no_shape_completion, no_vis_gan, no_vis_mlp, no_tactile, no_point_cloud: ablation switches.
        latent_dim: shape latent ``n_l`` (paper: 128).
        image_feature_dim: visual feature ``f_i`` size.
        ae_channels: channels of the 3D conv encoder layers (the decoder mirrors them); each layer
            halves the grid, so ``len(ae_channels) <= log2(resolution) - 1``.
        image_channels: channels of the image encoder's stem and its three residual stages.
        image_dropout: dropout on ``f_i`` during training, in [0, 1).
        image_pose_head: give ViHOPE an auxiliary rotation head on ``f_i`` (a small MLP, trained in
            the ``image`` stage only and unused at inference; not in the paper), so the from-scratch
            image encoder learns what the paper's ImageNet-pretrained one brings: which side of the
            object faces the camera.
        gan_hidden: hidden width of the generator and discriminator MLPs.
        head_hidden: hidden layers of both pose MLPs (paper: 512, 256, 32; outputs 3 and 4).
        rotation_representation: what ``T^r`` outputs: "6d" (default, continuous; see
            :mod:`vihope.models.pose_heads` for why), "quaternion" (the paper's) or "bins" (scores over
            ``rotation_bins`` rotations of a grid, trained by cross-entropy; not in the paper, see
            :mod:`vihope.models.rotation_bins`).
        rotation_bins: the grid's size for "bins" (about this many rotations; unused otherwise).
        rotation_hypotheses: rotations ``T^r`` outputs, each with a score (1 = the paper's one
            rotation; more let near-symmetric objects' two poses be told apart: see
            :mod:`vihope.models.pose_heads`).
        head_members: pose heads whose outputs are averaged (1 = the paper's one pair of MLPs; more =
            an ensemble of refit heads, inference only: see :mod:`vihope.models.head_ensemble`).
        head_inlier_deg: an ensemble's rotation averages the members within this angle of the
            medoid member (0 = the medoid alone, 180 = all).
        color_grid: cells per axis of the colour layout appended to ViHOPE's pose-head input
            (0 = off, the paper's heads; see :mod:`vihope.models.color_grid`, not in the paper).
        surface_grid: the depth cloud's surface orientation in ViHOPE's pose-head input (-1 = off,
            the paper's heads; 0 = normal histogram and moments; G > 0 = also each cell's mean normal
            on a G^3 grid; see :mod:`vihope.models.surface_features`, not in the paper).
        mode_chooser: cells per axis of the object-frame colour grid of a learned choice among the
            grid heads' largest rotation modes (0 = off: the first mode; needs "bins"; see
            :mod:`vihope.models.mode_chooser`, not in the paper).
        mode_chooser_candidates: modes the chooser considers (2..8).
        mode_chooser_extent: half side (m) of the chooser's object-frame grid (0.01..1).
        mode_chooser_label_side: the chooser also reads which way the label side faces from a crop
            CNN (:mod:`vihope.models.label_side`; needs ``mode_chooser > 0``).
        mode_chooser_members: MLPs whose scores the chooser averages (1..16; ``vihope-chooser merge``).
        pose_refiner: width of a PointNet that corrects the estimated pose from the cloud seen in its
            object frame (0 = off; 8..1024; see :mod:`vihope.models.pose_refiner`, not in the paper).
        pose_refiner_points: cloud rows the refiner reads per frame (8..4096).
        pose_refiner_iterations: corrections the refiner applies (1..8).
        point_feature_dim: per-point feature width of the point baselines.
        point_samples: points of the partial cloud the point baselines embed (evenly spaced over
            the valid points, so inference is deterministic).
        voxel: the occupancy grid (resolution, extent).
        resnet34_weights: optional local path of torchvision ResNet-34 weights; the image encoder
            is then a ResNet-34 (needs torchvision) instead of the small from-scratch ResNet.
    """

    kind: str = "vihope"
    no_shape_completion: bool = False
    no_vis_gan: bool = False
    no_vis_mlp: bool = False
    no_tactile: bool = False
    no_point_cloud: bool = False
    latent_dim: int = 128
    image_feature_dim: int = 128
    ae_channels: tuple[int, ...] = (8, 16, 32, 64)
    image_channels: tuple[int, int, int, int] = (16, 32, 64, 128)
    image_dropout: float = 0.2
    image_pose_head: bool = False
    gan_hidden: int = 256
    head_hidden: tuple[int, ...] = (512, 256, 32)
    rotation_representation: str = "6d"
    rotation_hypotheses: int = 1
    rotation_bins: int = 4096
    head_members: int = 1
    head_inlier_deg: float = 90.0
    color_grid: int = 0
    surface_grid: int = -1
    mode_chooser: int = 0
    mode_chooser_candidates: int = 3
    mode_chooser_extent: float = 0.12
    mode_chooser_label_side: bool = False
    mode_chooser_members: int = 1
    pose_refiner: int = 0
    pose_refiner_points: int = 128
    pose_refiner_iterations: int = 1
    point_feature_dim: int = 128
    point_samples: int = 256
    voxel: VoxelConfig = field(default_factory=VoxelConfig)
    resnet34_weights: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in MODEL_KINDS:
            raise ValueError(f"ModelConfig.kind must be one of {MODEL_KINDS}, got {self.kind!r}")
        for name in ABLATIONS:
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ModelConfig.{name} must be a bool, got {getattr(self, name)!r}")
        if self.kind != "vihope" and any(getattr(self, a) for a in ABLATIONS if a not in ("no_tactile", "no_point_cloud")):
            raise ValueError(f"ablations {ABLATIONS[:3]} apply to kind 'vihope' only, got kind {self.kind!r}")
        if self.no_tactile and self.no_point_cloud:
            raise ValueError("no_tactile and no_point_cloud together leave no points; choose at most one")
        if self.image_pose_head and self.kind != "vihope":
            raise ValueError(f"ModelConfig.image_pose_head is for ViHOPE (kind 'vihope'), got kind {self.kind!r}")
        if self.kind == "densefusion" and self.no_point_cloud:
            raise ValueError("densefusion uses RGB + depth; no_point_cloud leaves it without points")
        if self.rotation_representation not in ("6d", "quaternion", "bins"):
            raise ValueError(f"ModelConfig.rotation_representation must be '6d', 'quaternion' or 'bins', "
                             f"got {self.rotation_representation!r}")
        _positive_int("rotation_hypotheses", self.rotation_hypotheses, 1, MAX_HYPOTHESES)
        _positive_int("rotation_bins", self.rotation_bins, MIN_BINS, MAX_BINS)
        if self.rotation_representation == "bins" and self.rotation_hypotheses > 1:
            raise ValueError(f"ModelConfig.rotation_representation 'bins' scores every rotation of its grid and "
                             f"needs rotation_hypotheses = 1, got {self.rotation_hypotheses}")
        _positive_int("head_members", self.head_members, 1, MAX_HEAD_MEMBERS)
        if self.head_members > 1 and self.rotation_hypotheses > 1:
            raise ValueError(f"ModelConfig.head_members > 1 needs rotation_hypotheses = 1, got "
                             f"{self.rotation_hypotheses} (an ensemble averages one rotation per member)")
        if isinstance(self.head_inlier_deg, bool) or not isinstance(self.head_inlier_deg, (int, float)) \
                or not 0.0 <= float(self.head_inlier_deg) <= 180.0:
            raise ValueError(f"ModelConfig.head_inlier_deg must be a number in [0, 180], got {self.head_inlier_deg!r}")
        if self.head_members > 1 and not self.predicts_pose:
            raise ValueError(f"ModelConfig.head_members > 1 needs a pose model, got kind {self.kind!r}")
        if isinstance(self.color_grid, bool) or not isinstance(self.color_grid, int) \
                or not 0 <= self.color_grid <= MAX_COLOR_GRID:
            raise ValueError(f"ModelConfig.color_grid must be an integer in [0, {MAX_COLOR_GRID}] (0 = off), "
                             f"got {self.color_grid!r}")
        if self.color_grid and (self.kind != "vihope" or self.no_point_cloud):
            raise ValueError("ModelConfig.color_grid colours the depth points for ViHOPE's pose heads; it needs kind "
                             f"'vihope' with depth points, got kind {self.kind!r}, no_point_cloud={self.no_point_cloud}")
        if isinstance(self.surface_grid, bool) or not isinstance(self.surface_grid, int) \
                or not -1 <= self.surface_grid <= MAX_SURFACE_GRID:
            raise ValueError(f"ModelConfig.surface_grid must be an integer in [-1, {MAX_SURFACE_GRID}] (-1 = off), "
                             f"got {self.surface_grid!r}")
        if self.surface_grid >= 0 and (self.kind != "vihope" or self.no_point_cloud):
            raise ValueError("ModelConfig.surface_grid reads the depth points' normals for ViHOPE's pose heads; it needs "
                             f"kind 'vihope' with depth points, got kind {self.kind!r}, no_point_cloud={self.no_point_cloud}")
        _positive_int("mode_chooser", self.mode_chooser, 0, MAX_COLOR_GRID)
        _positive_int("mode_chooser_candidates", self.mode_chooser_candidates, 2, 8)
        if isinstance(self.mode_chooser_extent, bool) or not isinstance(self.mode_chooser_extent, (int, float)) \
                or not 0.01 <= float(self.mode_chooser_extent) <= 1.0:
            raise ValueError(f"ModelConfig.mode_chooser_extent must be a number of metres in [0.01, 1], "
                             f"got {self.mode_chooser_extent!r}")
        if self.mode_chooser and (self.kind != "vihope" or self.rotation_representation != "bins" or self.no_point_cloud):
            raise ValueError("ModelConfig.mode_chooser chooses among a rotation grid's modes from the coloured depth "
                             f"points: it needs kind 'vihope', rotation_representation 'bins' and depth points, got kind "
                             f"{self.kind!r}, rotation_representation {self.rotation_representation!r}, "
                             f"no_point_cloud={self.no_point_cloud}")
        if not isinstance(self.mode_chooser_label_side, bool):
            raise ValueError(f"ModelConfig.mode_chooser_label_side must be True or False, "
                             f"got {self.mode_chooser_label_side!r}")
        if self.mode_chooser_label_side and not self.mode_chooser:
            raise ValueError("ModelConfig.mode_chooser_label_side adds a crop CNN to the mode chooser: it needs "
                             "mode_chooser > 0")
        _positive_int("mode_chooser_members", self.mode_chooser_members, 1, 16)
        if self.mode_chooser_members > 1 and not self.mode_chooser:
            raise ValueError("ModelConfig.mode_chooser_members > 1 averages a mode chooser's MLPs: it needs "
                             "mode_chooser > 0")
        if isinstance(self.pose_refiner, bool) or not isinstance(self.pose_refiner, int) \
                or not (self.pose_refiner == 0 or 8 <= self.pose_refiner <= 1024):
            raise ValueError(f"ModelConfig.pose_refiner must be 0 (off) or a width in [8, 1024], got {self.pose_refiner!r}")
        _positive_int("pose_refiner_points", self.pose_refiner_points, 8, 4096)
        _positive_int("pose_refiner_iterations", self.pose_refiner_iterations, 1, 8)
        if self.pose_refiner and (self.kind != "vihope" or self.no_point_cloud):
            raise ValueError("ModelConfig.pose_refiner reads the coloured cloud in the estimate's object frame: it needs "
                             f"kind 'vihope' with depth points, got kind {self.kind!r}, no_point_cloud={self.no_point_cloud}")
        _positive_int("latent_dim", self.latent_dim)
        _positive_int("image_feature_dim", self.image_feature_dim)
        _positive_int("gan_hidden", self.gan_hidden)
        _positive_int("point_feature_dim", self.point_feature_dim)
        _positive_int("point_samples", self.point_samples, 8, 65536)
        if not isinstance(self.voxel, VoxelConfig):
            raise ValueError(f"ModelConfig.voxel must be a VoxelConfig, got {type(self.voxel).__name__}")
        max_layers = self.voxel.resolution.bit_length() - 2
        if not 1 <= len(self.ae_channels) <= max_layers:
            raise ValueError(f"ModelConfig.ae_channels must have 1..{max_layers} layers for resolution "
                             f"{self.voxel.resolution}, got {self.ae_channels!r}")
        if self.voxel.resolution % (2 ** len(self.ae_channels)):
            raise ValueError(f"voxel resolution {self.voxel.resolution} must be divisible by 2**len(ae_channels) "
                             f"= {2 ** len(self.ae_channels)}")
        for name in ("ae_channels", "image_channels", "head_hidden"):
            for c in getattr(self, name):
                _positive_int(f"{name} entries", c)
        if len(self.image_channels) != 4:
            raise ValueError(f"ModelConfig.image_channels must have 4 entries (stem + 3 stages), got {self.image_channels!r}")
        if not isinstance(self.image_dropout, (int, float)) or not 0.0 <= float(self.image_dropout) < 1.0:
            raise ValueError(f"ModelConfig.image_dropout must be in [0, 1), got {self.image_dropout!r}")

    @property
    def use_depth(self) -> bool:
        """Whether the depth cloud ``P^D`` is an input."""
        return not self.no_point_cloud

    @property
    def use_tactile(self) -> bool:
        """Whether the tactile cloud ``P^T`` is an input."""
        return not self.no_tactile and self.kind != "densefusion"

    @property
    def predicts_pose(self) -> bool:
        """False for the completion-only ``voxel_cnn``."""
        return self.kind != "voxel_cnn"

    @property
    def predicts_shape(self) -> bool:
        """True for models that output completed voxels."""
        return self.kind in ("vihope", "voxel_cnn")

    @property
    def name(self) -> str:
        """Short display name, e.g. ``vihope``, ``vihope-no_tactile``, ``vita``."""
        abl = [a for a in ABLATIONS if getattr(self, a)]
        if self.kind == "vihope" and abl:
            return "vihope-" + "+".join(abl)
        if self.kind != "vihope" and self.no_tactile:
            return f"{self.kind}-no_tactile"
        return self.kind

    def to_dict(self) -> dict:
        """JSON-friendly form (tuples become lists)."""
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "ModelConfig":
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        names = {f.name for f in dataclasses.fields(ModelConfig)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"ModelConfig: unknown keys {sorted(unknown)}; expected a subset of {sorted(names)}")
        kw = dict(d)
        for key in ("ae_channels", "image_channels", "head_hidden"):
            if key in kw:
                kw[key] = tuple(kw[key])
        if isinstance(kw.get("voxel"), dict):
            kw["voxel"] = VoxelConfig(**kw["voxel"])
        return ModelConfig(**kw)
