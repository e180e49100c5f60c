"""Estimators that need the simulator's knowledge: the oracle (true pose + controlled errors), and
factories for the model-based ICP tracker and the ICP refiner (:mod:`vihope.refine`) over the env's
objects.

Any object with ``estimate(frame) -> PoseEstimate`` (and optionally ``reset()``) plugs into
:class:`vihope_env.wrappers.ViHOPEObservation` and the tracking benchmark.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vihope.frame import PoseEstimate, VisuoTactileFrame
from vihope.geometry import quat_canonical, quat_from_axis_angle, quat_from_rotvec, quat_multiply

__all__ = ["OracleConfig", "OracleEstimator", "make_icp_tracker", "make_icp_refiner"]


@dataclass(frozen=True)
class OracleConfig:
    """Errors the oracle adds to the true pose.

    Attributes:
        position_noise: std of Gaussian position noise (m, >= 0).
        rotation_noise_deg: std of the rotation-vector noise (degrees, >= 0).
        flip_rate: probability per frame of a 180 deg flip about ``flip_axis`` (object frame), in [0, 1].
        flip_axis: object-frame axis of the flips.
    """

    position_noise: float = 0.0
    rotation_noise_deg: float = 0.0
    flip_rate: float = 0.0
    flip_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        if self.position_noise < 0:
            raise ValueError(f"OracleConfig.position_noise must be >= 0 m, got {self.position_noise}")
        if self.rotation_noise_deg < 0:
            raise ValueError(f"OracleConfig.rotation_noise_deg must be >= 0, got {self.rotation_noise_deg}")
        if not 0.0 <= self.flip_rate <= 1.0:
            raise ValueError(f"OracleConfig.flip_rate must be in [0, 1], got {self.flip_rate}")


class OracleEstimator:
    """The true pose plus configurable noise and flips, for controlled studies.

    The wrapper/benchmark calls :meth:`set_ground_truth` with ``info["object_pose"]`` before each
    :meth:`estimate` (``uses_ground_truth`` tells them to).

    Example:
        >>> oracle = OracleEstimator(OracleConfig(rotation_noise_deg=2.0, flip_rate=0.1), seed=0)
    """

    uses_ground_truth = True
    name = "oracle"

    def __init__(self, config: OracleConfig = OracleConfig(), seed: int = 0) -> None:
        self.config = config
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        self._truth: np.ndarray | None = None

    def reset(self) -> None:
        """Nothing to forget except the last truth (the noise stream continues)."""
        self._truth = None

    def set_ground_truth(self, pose: np.ndarray) -> None:
        """The true ``T_cam_obj`` (7,) of the frame about to be estimated."""
        self._truth = np.asarray(pose, dtype=np.float64).copy()

    def estimate(self, frame: VisuoTactileFrame) -> PoseEstimate:
        t0 = time.perf_counter()
        if self._truth is None:
            raise RuntimeError("OracleEstimator.estimate needs set_ground_truth(pose) first")
        c, rng = self.config, self._rng
        pos = self._truth[:3] + rng.normal(0.0, c.position_noise, 3) if c.position_noise else self._truth[:3].copy()
        q = self._truth[3:]
        if c.rotation_noise_deg:
            q = quat_multiply(q, quat_from_rotvec(rng.normal(0.0, np.deg2rad(c.rotation_noise_deg), 3)))
        if c.flip_rate and rng.random() < c.flip_rate:
            q = quat_multiply(q, quat_from_axis_angle(np.asarray(c.flip_axis, float), np.pi))
        return PoseEstimate(pos, quat_canonical(q), latency_ms=(time.perf_counter() - t0) * 1e3)

    def estimate_batch(self, frames: Sequence[VisuoTactileFrame]) -> list[PoseEstimate]:
        return [self.estimate(f) for f in frames]


def _object_models(object_names: Sequence[str] | None, colors: bool = False):
    """``({name: (surface points, normals[, colours])}, {name: Symmetry})`` of default objects (all
    when None); ``colors`` adds each sample's surface colour (RGB in [0, 1])."""
    from vihope_env.objects.samples import object_samples, surface_colors
    from vihope_env.objects.spec import load_object
    from vihope_env.objects.ycb_catalog import default_object_names

    models, symmetries = {}, {}
    for name in object_names or default_object_names():
        spec = load_object(name)
        s = object_samples(spec)
        models[name] = (s.surface_points, s.surface_normals)
        if colors:
            models[name] += (surface_colors(spec, s.surface_points),)
        symmetries[name] = spec.symmetry
    return models, symmetries


def make_icp_tracker(object_names: Sequence[str] | None = None, config=None, appearance: bool = True):
    """A :class:`vihope.icp.ICPTracker` knowing the surface samples of the given default objects;
    with ``appearance`` (default) the near-symmetric ones' flips are settled by their surface colours
    (:class:`vihope.appearance.AppearanceCheck`, the ICP refiner's check with its defaults)."""
    from vihope.appearance import AppearanceCheck
    from vihope.icp import ICPConfig, ICPTracker

    if not isinstance(appearance, bool):
        raise ValueError(f"appearance must be true or false, got {appearance!r}")
    models, symmetries = _object_models(object_names, colors=appearance)
    check = AppearanceCheck(models, symmetries) if appearance else None
    return ICPTracker({n: m[:2] for n, m in models.items()}, config or ICPConfig(), appearance=check)


def make_icp_refiner(base, object_names: Sequence[str] | None = None, config=None):
    """``base`` wrapped in a :class:`vihope.refine.ICPRefiner` with the default objects' surface
    samples, their colours (for the appearance check of near-symmetric flips) and symmetry metadata."""
    from vihope.refine import ICPRefiner, RefineConfig

    config = config or RefineConfig()
    models, symmetries = _object_models(object_names, colors=config.appearance)
    return ICPRefiner(base, models, symmetries, config)
