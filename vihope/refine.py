"""Geometric refinement of any estimator's poses: flip hypotheses + point-to-plane ICP (not in the paper).

A learned estimator on this project's CPU budget gets an object's position to about a centimetre
and its long axis roughly right, but often picks the wrong one of the four in-hand "flips" (180 deg
about an object axis), which the geometry of the visuotactile cloud can tell apart. The
:class:`ICPRefiner` wraps an estimator: from its estimate ``(t, R)`` it fits the object model to
the frame's cloud (masked depth + contact taxels, :func:`vihope.registration.visuotactile_cloud`) from
``R @ F`` for each hypothesis ``F`` (:func:`flip_hypotheses`), ranks the fits by trimmed RMS plus
the free-space term of :func:`vihope.registration.free_space_violation`, and refines the best one. This is
the classical "estimate, then ICP" of pose-estimation pipelines (PoseCNN+ICP, DenseFusion's
refiner), applied after the estimator and usable with any of them.

Flips that the object's declared symmetry makes geometrically identical are never tried against
each other by the geometry: for a near-symmetric object (a mustard bottle's front/back, scissors
turned over) it cannot choose. That choice is the estimator's, which sees the image, unless the
object model carries surface colours: then the appearance check (:mod:`vihope.appearance`) refits
each geometrically equivalent flip of the final pose and keeps the one whose visible colours agree
best with the image (by more than ``appearance_margin``; else the estimator's choice stands).

If the cloud is too small, the base estimate is invalid, or the refined fit's RMS exceeds
``max_rms``, the base estimate is returned unchanged; :attr:`ICPRefiner.last_status` says which.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from scipy.spatial import cKDTree

from vihope.appearance import AppearanceCheck
from vihope.frame import PoseEstimate, VisuoTactileFrame
from vihope.geometry import quat_canonical, quat_multiply, quat_to_matrix
from vihope.registration import best_hypothesis, icp_point_to_plane, subsample_cloud, visuotactile_cloud
from vihope.symmetry import Symmetry, fold_to_reference

__all__ = ["RefineConfig", "ICPRefiner", "flip_classes", "flip_hypotheses", "FLIPS"]

#: The identity and the 180 deg turns about the object's x, y, z axes (wxyz).
FLIPS = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _check(name: str, ok: bool, value: object, allowed: str) -> None:
    if not ok:
        raise ValueError(f"RefineConfig.{name} must be {allowed}, got {value!r}")


def _int_in(v: object, lo: int, hi: int) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool) and lo <= v <= hi


def _positive(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0


@dataclass(frozen=True)
class RefineConfig:
    """Settings of :class:`ICPRefiner` (distances in metres).

    Attributes:
        hypothesis_iterations, hypothesis_points, hypothesis_distance: ICP iterations, cloud
            subsample and correspondence distance per flip hypothesis.
        iterations, points, distance: the same for the final fit of the best hypothesis.
        free_space_weight: metres of RMS a 100 % free-space violation costs a hypothesis.
        min_points: fewer cloud points leave the base estimate unchanged.
        max_rms: a final fit with a larger trimmed RMS is rejected (the base estimate is kept).
        model_points: each object model is subsampled (evenly) to at most this many surface points
            (the k-d tree queries dominate the cost; but on the quick suite 3,000 instead of all
            20,000 default samples lost most of the gain on the banana: 12 -> 54 deg).
        appearance: run the appearance check on near-symmetric objects whose model has colours.
        appearance_margin: the check replaces the estimator's flip only when another one's colour
            cost (:func:`vihope.appearance.appearance_cost`, in [0, 2]) is lower by more than this.
        appearance_iterations: ICP iterations refitting each alternative flip.
        appearance_points: model points (evenly subsampled) the colour cost is measured on.
    """

    hypothesis_iterations: int = 8
    hypothesis_points: int = 200
    hypothesis_distance: float = 0.02
    iterations: int = 15
    points: int = 600
    distance: float = 0.01
    free_space_weight: float = 0.02
    min_points: int = 30
    max_rms: float = 0.005
    model_points: int = 20000
    appearance: bool = True
    appearance_margin: float = 0.02
    appearance_iterations: int = 5
    appearance_points: int = 3000

    def __post_init__(self) -> None:
        _check("appearance", isinstance(self.appearance, bool), self.appearance, "a bool")
        m = self.appearance_margin
        _check("appearance_margin", isinstance(m, (int, float)) and not isinstance(m, bool) and math.isfinite(m)
               and 0 <= m <= 2, m, "a number in [0, 2]")
        for name, hi in (("hypothesis_iterations", 1000), ("iterations", 1000), ("appearance_iterations", 1000)):
            _check(name, _int_in(getattr(self, name), 1, hi), getattr(self, name), f"an integer in [1, {hi}]")
        for name in ("hypothesis_points", "points", "min_points", "model_points", "appearance_points"):
            _check(name, _int_in(getattr(self, name), 6, 10 ** 7), getattr(self, name), "an integer >= 6")
        for name in ("hypothesis_distance", "distance", "max_rms"):
            _check(name, _positive(getattr(self, name)), getattr(self, name), "a finite distance > 0 m")
        w = self.free_space_weight
        _check("free_space_weight", isinstance(w, (int, float)) and math.isfinite(w) and w >= 0, w,
               "a finite weight >= 0 m")


def flip_classes(symmetry: Symmetry | None) -> list[np.ndarray]:
    """:data:`FLIPS` grouped into classes the declared symmetry (near-symmetric ones included: they
    are geometric) makes equivalent: a list of ``(k, 4)`` member arrays, the identity's class first."""
    return [m.copy() for m in _flip_classes(symmetry)]


@functools.lru_cache(maxsize=256)
def _flip_classes(symmetry: Symmetry | None) -> tuple[np.ndarray, ...]:
    """:func:`flip_classes`, computed once per symmetry (it runs for every refined frame)."""
    classes: list[list[np.ndarray]] = []
    for f in FLIPS:
        for members in classes:
            if abs(abs(float(np.dot(fold_to_reference(f, members[0], symmetry), members[0]))) - 1.0) < 1e-6:
                members.append(f)
                break
        else:
            classes.append([f])
    out = tuple(np.stack(m) for m in classes)
    for m in out:
        m.setflags(write=False)
    return out


def flip_hypotheses(symmetry: Symmetry | None, view_dir: np.ndarray | None = None) -> np.ndarray:
    """``(K, 4)`` flips to try, one per class of :func:`flip_classes` (the identity first).

    Within a class the geometry cannot choose; the member kept is the one that leaves the object's
    camera-facing side facing the camera (largest ``(F v) . v`` for the object-frame direction to
    the camera ``view_dir``), so the estimator's appearance-based choice between geometrically
    identical poses (a mustard bottle's front or back) carries over. Without ``view_dir``: the first.
    """
    out = []
    for k, members in enumerate(_flip_classes(symmetry)):
        if k == 0 or view_dir is None or len(members) == 1:
            out.append(members[0])
            continue
        v = np.asarray(view_dir, np.float64)
        keep = [float((quat_to_matrix(m) @ v) @ v) for m in members]
        out.append(members[int(np.argmax(keep))])
    return np.stack(out)


class ICPRefiner:
    """An estimator wrapper: the base estimate refined by flip hypotheses and ICP (see the module).

    Args:
        base: any object with ``estimate(frame) -> PoseEstimate`` (ViHOPE, a baseline, an oracle).
        models: object name -> ``(points (M, 3), normals (M, 3))`` object-frame surface samples (m),
            optionally with a third element ``colors (M, 3)`` (RGB in [0, 1]) for the appearance check.
        symmetries: object name -> :class:`Symmetry` (objects not listed: no symmetry).
        config: :class:`RefineConfig`.

    Example:
        >>> refined = ICPRefiner(ViHOPE.from_checkpoint(), {"banana": (pts, nrm)})   # doctest: +SKIP
        >>> est = refined.estimate(frame)   # frame.object_name selects the model     # doctest: +SKIP
    """

    def __init__(self, base: Any, models: Mapping[str, tuple[np.ndarray, ...]],
                 symmetries: Mapping[str, Symmetry] | None = None, config: RefineConfig = RefineConfig()) -> None:
        if not hasattr(base, "estimate"):
            raise ValueError(f"base must have estimate(frame), got {type(base).__name__}")
        if not isinstance(config, RefineConfig):
            raise ValueError(f"config must be a RefineConfig, got {type(config).__name__}")
        if not models:
            raise ValueError("models is empty: give {object_name: (points (M, 3), normals (M, 3))}")
        self.base, self.config = base, config
        self._models: dict[str, tuple[np.ndarray, np.ndarray, cKDTree, Symmetry | None]] = {}
        colored: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        for name, model in models.items():
            if len(model) not in (2, 3):
                raise ValueError(f"model {name!r} must be (points, normals) or (points, normals, colors), "
                                 f"got {len(model)} arrays")
            pts, nrm = np.asarray(model[0], np.float64), np.asarray(model[1], np.float64)
            if pts.ndim != 2 or pts.shape[1] != 3 or nrm.shape != pts.shape or len(pts) < 6:
                raise ValueError(f"model {name!r} must be (points (M, 3), normals (M, 3)) with M >= 6, "
                                 f"got {pts.shape} and {nrm.shape}")
            nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
            if len(model) == 3:
                col = np.asarray(model[2], np.float64)
                if col.shape != pts.shape or not np.all(np.isfinite(col)) or col.min() < 0 or col.max() > 1:
                    raise ValueError(f"model {name!r} colors must be (M, 3) = {pts.shape} RGB in [0, 1], "
                                     f"got shape {col.shape}")
                colored[name] = (pts, nrm, col)
            pts, nrm = subsample_cloud(pts, config.model_points), subsample_cloud(nrm, config.model_points)
            self._models[name] = (pts, nrm, cKDTree(pts), (symmetries or {}).get(name))
        self._appearance = AppearanceCheck(
            colored, symmetries or {}, config.appearance_iterations, config.distance, config.max_rms,
            config.appearance_margin, config.appearance_points) if config.appearance and colored else None
        #: what the last :meth:`refine` did: "refined", "rejected: ..." or "not refined: ...".
        self.last_status = ""

    @property
    def uses_ground_truth(self) -> bool:
        """As the base's (an oracle base needs :meth:`set_ground_truth` before each frame)."""
        return bool(getattr(self.base, "uses_ground_truth", False))

    def set_ground_truth(self, pose: np.ndarray) -> None:
        """Pass the true pose on to an oracle base."""
        self.base.set_ground_truth(pose)

    def reset(self) -> None:
        """Reset the base estimator's state (if it has any)."""
        if hasattr(self.base, "reset"):
            self.base.reset()

    def _name_for(self, name: str | None) -> str:
        if name is None and len(self._models) == 1:
            return next(iter(self._models))
        if name not in self._models:
            raise ValueError(f"unknown object {name!r}: the refiner has models for {sorted(self._models)}; "
                             "set frame.object_name to one of them")
        return name

    def refine(self, frame: VisuoTactileFrame, est: PoseEstimate) -> PoseEstimate:
        """Refine ``est`` (the base estimate of ``frame``); returns a new estimate (or ``est``)."""
        start = time.perf_counter()
        if not isinstance(frame, VisuoTactileFrame):
            raise ValueError(f"refine expects a VisuoTactileFrame, got {type(frame).__name__}")
        name = self._name_for(frame.object_name)
        pts, nrm, tree, symmetry = self._models[name]
        c = self.config
        if not est.valid:
            self.last_status = "not refined: the base estimate is invalid"
            return est
        cloud = visuotactile_cloud(frame, c.points)
        if len(cloud) < c.min_points:
            self.last_status = f"not refined: {len(cloud)} cloud points < min_points {c.min_points}"
            return est
        to_camera = -quat_to_matrix(est.quaternion).T @ np.asarray(est.position, np.float64)
        flips = flip_hypotheses(symmetry, to_camera / max(float(np.linalg.norm(to_camera)), 1e-9))
        inits = [np.concatenate([est.position, quat_multiply(est.quaternion, f)]) for f in flips]
        best = best_hypothesis(subsample_cloud(cloud, c.hypothesis_points), tree, pts, nrm, inits, c.hypothesis_iterations,
                               c.hypothesis_distance, frame, c.free_space_weight)
        final = icp_point_to_plane(cloud, tree, pts, nrm, best.pose, c.iterations, c.distance)
        if not (final.rms <= c.max_rms and np.all(np.isfinite(final.pose))):
            self.last_status = f"rejected: RMS {final.rms * 1e3:.1f} mm > max_rms {c.max_rms * 1e3:.1f} mm"
            return dataclasses.replace(est, latency_ms=est.latency_ms + (time.perf_counter() - start) * 1e3)
        note = ""
        if self._appearance is not None:
            final, note = self._appearance.choose(name, frame, cloud, final, (pts, nrm, tree))
        ms = est.latency_ms + (time.perf_counter() - start) * 1e3
        self.last_status = "refined" + note
        return dataclasses.replace(est, position=final.pose[:3].copy(), quaternion=quat_canonical(final.pose[3:]),
                                   latency_ms=ms)

    def estimate(self, frame: VisuoTactileFrame) -> PoseEstimate:
        """The base estimate of ``frame``, refined."""
        return self.refine(frame, self.base.estimate(frame))

    def estimate_batch(self, frames: Sequence[VisuoTactileFrame]) -> list[PoseEstimate]:
        """Base estimates of ``frames`` (batched when the base can), each refined."""
        base = self.base.estimate_batch(frames) if hasattr(self.base, "estimate_batch") \
            else [self.base.estimate(f) for f in frames]
        return [self.refine(f, e) for f, e in zip(frames, base)]
