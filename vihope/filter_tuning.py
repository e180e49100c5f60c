"""Tuning the temporal filter on validation trajectories, and reading tuned filter files.

``score_filter`` is the objective, ``tune_filter`` a grid search over it, ``load_filter_config`` reads
the JSON that ``vihope-bench tune-filter`` writes. All three are re-exported by :mod:`vihope.filter`.
"""

from __future__ import annotations

import itertools
import json
import math
import os
from dataclasses import fields, replace
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from vihope.filter import PoseFilter, PoseFilterConfig
from vihope.frame import PoseEstimate
from vihope.geometry import angular_error
from vihope.symmetry import Symmetry, fold_to_reference

__all__ = ["score_filter", "score_candidates", "best_candidate", "tune_filter", "load_filter_config"]


def load_filter_config(path: str | os.PathLike, dt: float | None = None) -> PoseFilterConfig:
    """A PoseFilterConfig from a JSON of its fields, as ``vihope-bench tune-filter`` writes them.

    Keys starting with ``_`` are notes and ignored; ``dt`` (s), when given, replaces the file's.
    Raises FileNotFoundError, or ValueError for a file that is not such a JSON.
    """
    try:
        raw = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not a JSON file ({e})") from e
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: expected a JSON object of PoseFilterConfig fields, got {type(raw).__name__}")
    d = {k: v for k, v in raw.items() if not k.startswith("_")}
    if dt is not None:
        d["dt"] = dt
    unknown = sorted(set(d) - {f.name for f in fields(PoseFilterConfig)})
    if unknown:
        raise ValueError(f"{path}: not a PoseFilterConfig JSON: unknown fields {unknown}")
    return PoseFilterConfig(**d)


# A validation trajectory: (true_poses (T, 7), estimates Sequence[PoseEstimate][, Symmetry | None]).
Trajectory = Sequence


def _unpack(traj: Sequence, index: int) -> tuple[np.ndarray, Sequence[PoseEstimate], Symmetry | None]:
    if len(traj) not in (2, 3):
        raise ValueError(f"trajectory {index} must be (true_poses, estimates) or "
                         f"(true_poses, estimates, symmetry), got {len(traj)} items")
    poses = np.asarray(traj[0], dtype=np.float64)
    estimates = traj[1]
    symmetry = traj[2] if len(traj) == 3 else None
    if poses.ndim != 2 or poses.shape[1] != 7 or len(estimates) != poses.shape[0]:
        raise ValueError(f"trajectory {index}: true poses must be (T, 7) with one estimate per frame, "
                         f"got poses {poses.shape} and {len(estimates)} estimates")
    return poses, estimates, symmetry


def score_filter(config: PoseFilterConfig | None, trajectories: Sequence[Trajectory],
                 cm_per_deg: float = 1.0, invalid_penalty_deg: float = 180.0) -> float:
    """Tuning objective (lower is better) of ``config`` on validation trajectories.

    Per frame: rotation error in degrees (symmetry-folded unless the object is ``near_symmetric``)
    plus ``1 / cm_per_deg`` times the position error in cm; an invalid output costs
    ``invalid_penalty_deg``. Returns the mean over all frames of all trajectories. ``config=None``
    scores the unfiltered estimates (what a filter has to beat).
    """
    total, count = 0.0, 0
    for i, traj in enumerate(trajectories):
        poses, estimates, symmetry = _unpack(traj, i)
        flt = None if config is None else PoseFilter(symmetry=symmetry, config=config)
        fold_sym = symmetry if (symmetry is not None and not symmetry.near_symmetric) else None
        for pose, est in zip(poses, estimates):
            out = est if flt is None else flt.update(est)
            count += 1
            if not out.valid:
                total += invalid_penalty_deg
                continue
            q = fold_to_reference(out.quaternion, pose[3:], fold_sym)
            ang = math.degrees(float(angular_error(pose[3:], q)))
            pos_cm = 100.0 * float(np.linalg.norm(out.position - pose[:3]))
            total += ang + pos_cm / cm_per_deg
    if count == 0:
        raise ValueError("no frames to score: pass at least one non-empty trajectory")
    return total / count


def _expand_candidates(candidates: Sequence[PoseFilterConfig] | Mapping[str, Sequence],
                       base: PoseFilterConfig) -> list[PoseFilterConfig]:
    if isinstance(candidates, Mapping):
        names = {f.name for f in fields(PoseFilterConfig)}
        unknown = sorted(set(candidates) - names)
        if unknown:
            raise ValueError(f"unknown PoseFilterConfig fields in candidates: {unknown}; "
                             f"valid fields: {sorted(names)}")
        keys = list(candidates)
        return [replace(base, **dict(zip(keys, values)))
                for values in itertools.product(*(candidates[k] for k in keys))]
    out = list(candidates)
    for c in out:
        if not isinstance(c, PoseFilterConfig):
            raise ValueError(f"candidates must be PoseFilterConfig instances or a field -> values grid, "
                             f"got an item of type {type(c).__name__}")
    return out


def score_candidates(trajectories: Sequence[Trajectory],
                     candidates: Sequence[PoseFilterConfig] | Mapping[str, Sequence],
                     base: PoseFilterConfig = PoseFilterConfig(), workers: int = 1
                     ) -> list[tuple[PoseFilterConfig, float]]:
    """Every candidate config with its :func:`score_filter` on ``trajectories``, in the candidates'
    order (arguments as :func:`tune_filter`): the margin by which the best one wins.

    ``workers`` > 1 scores the candidates in that many worker processes (started with "spawn", each
    sent the trajectories once); the scores are the same as with one, candidate for candidate.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    configs = _expand_candidates(candidates, base)
    if not configs:
        raise ValueError("candidates is empty: give at least one PoseFilterConfig or one value per field")
    if not trajectories:
        raise ValueError("trajectories is empty: give validation (true_poses, estimates) pairs")
    for i, traj in enumerate(trajectories):     # malformed input fails here, not inside a worker
        _unpack(traj, i)
    workers = min(workers, len(configs))
    if workers == 1:
        return [(c, score_filter(c, trajectories)) for c in configs]
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    with ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_keep_trajectories,
                             initargs=(list(trajectories),)) as pool:
        return list(zip(configs, pool.map(_score_kept, configs)))


_KEPT: list = []


def _keep_trajectories(trajectories: list) -> None:
    """Worker initialiser of :func:`score_candidates`: the trajectories every candidate is scored on."""
    _KEPT[:] = trajectories


def _score_kept(config: PoseFilterConfig) -> float:
    return score_filter(config, _KEPT)


def best_candidate(scored: Sequence[tuple[PoseFilterConfig, float]]) -> tuple[PoseFilterConfig, float]:
    """The ``(config, score)`` of :func:`score_candidates` with the lowest score (the first among ties)."""
    return min(scored, key=lambda config_score: config_score[1])


def tune_filter(trajectories: Sequence[Trajectory],
                candidates: Sequence[PoseFilterConfig] | Mapping[str, Sequence],
                base: PoseFilterConfig = PoseFilterConfig()) -> PoseFilterConfig:
    """Grid search: the candidate config with the lowest :func:`score_filter` on ``trajectories``.

    Args:
        trajectories: validation trajectories ``(true_poses (T, 7), estimates[, symmetry])``; use the
            validation split only.
        candidates: a list of configs, or a grid ``{field: [values, ...]}`` expanded over ``base``.
        base: the config the grid varies (ignored for a list of configs).
    Returns:
        The best config (the first one among ties).
    """
    return best_candidate(score_candidates(trajectories, candidates, base))[0]
