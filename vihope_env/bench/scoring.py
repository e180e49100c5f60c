"""Run a method over recorded trajectories (raw and filtered) and turn its answers into errors."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from vihope.filter import PoseFilter, PoseFilterConfig
from vihope.frame import PoseEstimate, VisuoTactileFrame
from vihope.metrics import (add, add_s, angular_error_deg, angular_error_sym_deg, paired_difference_ci95,
                            position_error)
from vihope.symmetry import Symmetry

__all__ = ["FrameErrors", "trajectory_labels", "run_on_trajectory", "raw_estimates", "frame_errors", "filter_effect",
           "subsample_tactile", "make_method"]


@dataclass
class FrameErrors:
    """Per-frame errors of one method on one trajectory (NaN where the estimate was invalid).

    Attributes (all (T,)): position (m), angular (deg, the paper's plain sign-invariant error),
    angular_sym (deg, the error left after the object's declared symmetry: the estimate is replaced
    by its symmetry-equivalent nearest the truth, except for near-symmetric objects, whose
    appearance tells the symmetric poses apart), add (m), add_s (m), valid (bool), latency_ms.
    """

    position: np.ndarray
    angular: np.ndarray
    angular_sym: np.ndarray
    add: np.ndarray
    add_s: np.ndarray
    valid: np.ndarray
    latency_ms: np.ndarray

    @staticmethod
    def concat(items: list["FrameErrors"]) -> "FrameErrors":
        """Stack the frames of several trajectories."""
        return FrameErrors(*(np.concatenate([getattr(e, f.name) for e in items])
                             for f in dataclasses.fields(FrameErrors)))

    def select(self, keep: np.ndarray) -> "FrameErrors":
        """The frames where ``keep`` (T,) is True."""
        return FrameErrors(*(getattr(self, f.name)[keep] for f in dataclasses.fields(FrameErrors)))


def trajectory_labels(errs: list[FrameErrors]) -> np.ndarray:
    """``(sum T,)`` index of each frame's trajectory in ``errs``, in :meth:`FrameErrors.concat` order."""
    return np.concatenate([np.full(len(e.valid), i) for i, e in enumerate(errs)]) if errs else np.zeros(0, int)


def run_on_trajectory(estimator: Any, traj, filter_config: PoseFilterConfig | None
                      ) -> tuple[list[PoseEstimate], list[PoseEstimate] | None]:
    """Estimate every frame of ``traj`` (raw), and filter the sequence when a config is given.

    The latency of the filtered estimates includes the filter update.
    """
    if hasattr(estimator, "reset"):
        estimator.reset()
    flt = PoseFilter(traj.symmetry, filter_config) if filter_config is not None else None
    raw, filtered = [], [] if flt is not None else None
    for frame, pose in zip(traj.frames, traj.poses):
        if getattr(estimator, "uses_ground_truth", False):
            estimator.set_ground_truth(pose)
        t0 = time.perf_counter()
        est = estimator.estimate(frame)
        t_est = (time.perf_counter() - t0) * 1e3
        est = dataclasses.replace(est, latency_ms=t_est)
        raw.append(est)
        if flt is not None:
            t1 = time.perf_counter()
            f = flt.update(est)
            filtered.append(dataclasses.replace(f, latency_ms=t_est + (time.perf_counter() - t1) * 1e3))
    return raw, filtered


def raw_estimates(estimator: Any, traj, chunk: int = 64) -> list[PoseEstimate]:
    """Raw estimates of every frame of ``traj``, for the sweeps (no filter, latency not reported).

    An estimator with ``estimate_batch`` (ViHOPE, the baselines, the ICP refiner over them) treats
    frames independently, so they go through it in chunks of ``chunk`` frames (about 3x the batch-1
    throughput; poses agree with batch 1 to ~1e-6). Stateful trackers (the ICP tracker) and
    estimators that need the truth (the oracle) run frame by frame, as in :func:`run_on_trajectory`.
    """
    if not hasattr(estimator, "estimate_batch") or getattr(estimator, "uses_ground_truth", False):
        return run_on_trajectory(estimator, traj, None)[0]
    if hasattr(estimator, "reset"):
        estimator.reset()
    out: list[PoseEstimate] = []
    for i in range(0, len(traj.frames), chunk):
        out.extend(estimator.estimate_batch(traj.frames[i:i + chunk]))
    return out


def frame_errors(estimates: list[PoseEstimate], true_poses: np.ndarray, model_points: np.ndarray,
                 symmetry: Symmetry | None = None) -> FrameErrors:
    """Errors of ``estimates`` against ``true_poses`` (T, 7) with the object's model points (M, 3)
    and symmetry metadata (for ``angular_sym``)."""
    est = np.stack([e.pose for e in estimates])
    valid = np.array([e.valid for e in estimates], bool)
    pos = position_error(true_poses[:, :3], est[:, :3])
    ang = angular_error_deg(true_poses[:, 3:], est[:, 3:])
    ang_sym = angular_error_sym_deg(true_poses[:, 3:], est[:, 3:], symmetry)
    a = add(model_points, true_poses, est)
    s = add_s(model_points, true_poses, est)
    nan = ~valid
    for arr in (pos, ang, ang_sym, a, s):
        arr[nan] = np.nan
    return FrameErrors(pos, ang, ang_sym, a, s, valid, np.array([e.latency_ms for e in estimates], float))


def filter_effect(raw: list[FrameErrors], filtered: list[FrameErrors]) -> dict[str, Any]:
    """Filtered minus raw error, frame by frame, with 95% intervals over trajectories.

    Args:
        raw, filtered: one :class:`FrameErrors` per trajectory, the same frames in both.
    Returns:
        ``{"position" (cm), "angular_sym" (deg), "add_s" (cm): {"mean", "ci95"}, "trajectories"}``;
        negative means the filter lowered the error. Frames invalid in either are left out.
    """
    if not raw or len(raw) != len(filtered) or any(len(a.valid) != len(b.valid) for a, b in zip(raw, filtered)):
        raise ValueError("filter_effect needs the raw and filtered errors of the same frames of one or more "
                         f"trajectories, got {len(raw)} raw and {len(filtered)} filtered trajectories")
    groups = trajectory_labels(raw)
    r, f = FrameErrors.concat(raw), FrameErrors.concat(filtered)
    # a trajectory counts when a frame of it is valid in both (invalid frames carry NaN errors)
    out: dict[str, Any] = {"trajectories": int(np.unique(groups[r.valid & f.valid]).size)}
    for key, scale in (("position", 100.0), ("angular_sym", 1.0), ("add_s", 100.0)):
        mean, half, _ = paired_difference_ci95(getattr(r, key) * scale, getattr(f, key) * scale, groups)
        out[key] = {"mean": mean, "ci95": half}
    return out


def subsample_tactile(frame: VisuoTactileFrame, budget: int, rng: np.random.Generator) -> VisuoTactileFrame:
    """The frame with at most ``budget`` tactile points (random subset; 0 removes the modality)."""
    pts = frame.tactile_points
    if len(pts) > budget:
        pts = pts[np.sort(rng.choice(len(pts), budget, replace=False))] if budget > 0 else pts[:0]
    return dataclasses.replace(frame, tactile_points=pts)


def make_method(spec, object_names) -> Any:
    """Build the estimator a suite's :class:`MethodSpec` describes.

    Raises FileNotFoundError for a missing checkpoint (the caller skips ``optional`` methods).
    """
    kind, params = spec.kind, dict(spec.params)
    refine = params.pop("refine", None)
    if refine is not None:
        if kind not in ("checkpoint", "oracle"):
            raise ValueError(f"method {spec.name!r}: 'refine' applies to kinds 'checkpoint' and 'oracle', not {kind!r}")
        if not isinstance(refine, (bool, dict)):
            raise ValueError(f"method {spec.name!r}: 'refine' must be true/false or a table of RefineConfig "
                             f"fields, got {refine!r}")
        base = make_method(dataclasses.replace(spec, params=params), object_names)
        if refine is False:
            return base
        from vihope.refine import RefineConfig
        from vihope_env.estimators import make_icp_refiner

        return make_icp_refiner(base, object_names, RefineConfig(**refine) if isinstance(refine, dict) else None)
    if kind == "checkpoint":
        from vihope.estimator import load_estimator
        from vihope.resources import resource_path

        path = params.pop("path", None)
        if path is None:
            raise ValueError(f"method {spec.name!r}: kind 'checkpoint' needs a 'path' (relative to assets/)")
        from pathlib import Path
        p = Path(path)
        return load_estimator(p if p.is_absolute() else resource_path("assets", path), **params)
    if kind == "icp":
        from vihope.icp import ICPConfig
        from vihope_env.estimators import make_icp_tracker

        appearance = params.pop("appearance", True)
        return make_icp_tracker(object_names, ICPConfig(**params) if params else None, appearance=appearance)
    if kind == "oracle":
        from vihope_env.estimators import OracleConfig, OracleEstimator

        seed = int(params.pop("seed", 0))
        if "flip_axis" in params:
            params["flip_axis"] = tuple(params["flip_axis"])
        return OracleEstimator(OracleConfig(**params), seed=seed)
    raise ValueError(f"unknown method kind {kind!r}")
