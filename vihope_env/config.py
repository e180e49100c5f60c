"""Configuration of the in-hand environment: which modalities, action scaling, the object source."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["MODALITIES", "EnvConfig"]

#: Observation groups ``modalities=`` can select. "tactile" gives tactile_pressure,
#: tactile_points and tactile_mask; "proprio" gives hand_qpos and wrist_pose.
MODALITIES = ("rgb", "depth", "mask", "tactile", "proprio")
CAMERA_MODALITIES = ("rgb", "depth", "mask")


@dataclass(frozen=True)
class EnvConfig:
    """Options of :class:`vihope_env.env.InHandEnv` that are not sub-configs.

    Attributes:
        modalities: observation groups to produce (subset of :data:`MODALITIES`). With no camera
            modality no renderer is created and rendering costs nothing.
        finger_action_scale: radians a full action (+-1) adds to each finger joint target.
        wrist_translation_scale: metres a full action adds to the wrist position target.
        wrist_rotation_scale: radians a full action turns the wrist target (rotation vector).
        compute_occlusion: render the hand-free silhouette each step for ``info["occlusion"]``;
            None = whenever a camera modality is on.
    """

    modalities: tuple[str, ...] = MODALITIES
    finger_action_scale: float = 0.3
    wrist_translation_scale: float = 0.05
    wrist_rotation_scale: float = 0.5
    compute_occlusion: bool | None = None

    def __post_init__(self) -> None:
        mods = tuple(self.modalities)
        unknown = [m for m in mods if m not in MODALITIES]
        if unknown:
            raise ValueError(f"EnvConfig.modalities: unknown {unknown}; choose from {MODALITIES}")
        if len(set(mods)) != len(mods):
            raise ValueError(f"EnvConfig.modalities has duplicates: {mods}")
        if not mods:
            raise ValueError(f"EnvConfig.modalities must not be empty; choose from {MODALITIES}")
        object.__setattr__(self, "modalities", mods)
        for name in ("finger_action_scale", "wrist_translation_scale", "wrist_rotation_scale"):
            v = getattr(self, name)
            if not v >= 0:
                raise ValueError(f"EnvConfig.{name} must be >= 0, got {v}")

    @property
    def uses_camera(self) -> bool:
        """True when any camera modality is requested."""
        return any(m in CAMERA_MODALITIES for m in self.modalities)

    @property
    def occlusion_enabled(self) -> bool:
        """Whether info['occlusion'] is measured."""
        return self.uses_camera if self.compute_occlusion is None else bool(self.compute_occlusion)
