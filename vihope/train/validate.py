"""Run a model over a dataset and score it (validation during training, and the eval CLI).

:func:`predict_dataset` returns per-sample numpy arrays; :func:`score_predictions` turns them into
the paper's metrics with :mod:`vihope.metrics`.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator, Sequence

import numpy as np
import torch
from torch import nn

from vihope.data.dataset import VisuoTactileDataset
from vihope.metrics import (add, add_s, angular_error_deg, angular_error_sym_deg, position_error, voxel_chamfer,
                            voxel_iou)
from vihope.models.rotation import matrix_to_quat_torch
from vihope.symmetry import Symmetry

__all__ = ["predict_dataset", "score_predictions", "validate", "mean_scores", "validate_image_rotation",
           "eval_mode", "angular_sym_errors"]


@contextmanager
def eval_mode(model: nn.Module) -> Iterator[nn.Module]:
    """``model`` in eval mode inside the block; every submodule's train/eval flag is restored after."""
    modes = [(m, m.training) for m in model.modules()]
    model.eval()
    try:
        yield model
    finally:
        for m, mode in modes:
            m.training = mode


def angular_sym_errors(q_true: np.ndarray, q_est: np.ndarray, object_id: np.ndarray,
                       symmetries: Sequence[Symmetry]) -> np.ndarray:
    """``(N,)`` symmetric angular errors (deg) of wxyz quaternions ``(N, 4)``, each row with the
    symmetry of its object (:func:`vihope.metrics.angular_error_sym_deg`; ``symmetries`` indexed by id)."""
    out = np.zeros(len(q_true))
    for o in np.unique(object_id):
        sel = object_id == o
        out[sel] = angular_error_sym_deg(q_true[sel], q_est[sel], symmetries[int(o)])
    return out


@torch.no_grad()
def predict_dataset(model: nn.Module, dataset: VisuoTactileDataset, batch_size: int = 64,
                    max_samples: int | None = None) -> dict[str, np.ndarray]:
    """Model outputs over (the first ``max_samples`` of) ``dataset``.

    Returns:
        ``index (N,)``, ``object_id``, ``pose_true (N,7)``, ``occlusion``, ``n_tactile``,
        ``tactile_count``, ``traj_seed``, ``frame_index``, and where the model predicts them ``pose_est (N,7)`` (canonical
        quaternion), ``voxels (N,R,R,R) bool`` (threshold 0.5) with ``voxels_true``.
    """
    n = len(dataset) if max_samples is None else min(len(dataset), max_samples)
    cols: dict[str, list[np.ndarray]] = {}
    cfg = model.config
    with eval_mode(model):
        for s in range(0, n, batch_size):
            idx = np.arange(s, min(s + batch_size, n))
            batch = dataset.batch(idx)
            out = model(batch, decode=cfg.predicts_shape)
            row = {"index": idx, "object_id": batch["object_id"].numpy(), "pose_true": batch["pose"].numpy(),
                   "occlusion": batch["occlusion"].numpy(), "n_tactile": batch["n_tactile"].numpy(),
                   "tactile_count": batch["tactile_count"].numpy(), "traj_seed": batch["traj_seed"].numpy(),
                   "frame_index": batch["frame_index"].numpy()}
            if cfg.predicts_pose:
                q = out["quaternion"].double()
                q = torch.where(q[:, :1] < 0, -q, q)
                row["pose_est"] = torch.cat([out["position"].double(), q], dim=1).numpy()
            if cfg.predicts_shape:
                row["voxels"] = (out["voxel_logits"] > 0).numpy()
                if dataset.has_targets:
                    row["voxels_true"] = batch["complete_voxels"].numpy()
            for k, v in row.items():
                cols.setdefault(k, []).append(v)
    return {k: np.concatenate(v) for k, v in cols.items()}


def score_predictions(pred: dict[str, np.ndarray], model_points: np.ndarray, extent: float,
                      symmetries: Sequence[Symmetry] | None = None) -> dict[str, np.ndarray]:
    """Per-sample metrics: ``position_cm``, ``angular_deg``, ``angular_sym_deg`` (with ``symmetries``),
    ``add_cm``, ``add_s_cm``, ``iou``, ``cd``.

    Args:
        model_points: ``(O, M, 3)`` per-object model points (m), indexed by ``object_id``.
        extent: the voxel grid's half-width (for the Chamfer distance).
        symmetries: per-object symmetry metadata, indexed by ``object_id``, for the symmetric
            angular error (:func:`vihope.metrics.angular_error_sym_deg`); None skips it.
    """
    out: dict[str, np.ndarray] = {}
    if "pose_est" in pred:
        t, e, oid = pred["pose_true"], pred["pose_est"], pred["object_id"]
        out["position_cm"] = 100.0 * position_error(t[:, :3], e[:, :3])
        out["angular_deg"] = angular_error_deg(t[:, 3:], e[:, 3:])
        out["add_cm"] = np.zeros(len(t))
        out["add_s_cm"] = np.zeros(len(t))
        if symmetries is not None:
            out["angular_sym_deg"] = angular_sym_errors(t[:, 3:], e[:, 3:], oid, symmetries)
        for o in np.unique(oid):
            sel = oid == o
            out["add_cm"][sel] = 100.0 * add(model_points[o], t[sel], e[sel])
            out["add_s_cm"][sel] = 100.0 * add_s(model_points[o], t[sel], e[sel])
    if "voxels" in pred and "voxels_true" in pred:
        out["iou"] = voxel_iou(pred["voxels"], pred["voxels_true"])
        out["cd"] = voxel_chamfer(pred["voxels"], pred["voxels_true"], extent=extent)
    return out


def validate(model: nn.Module, dataset: VisuoTactileDataset, batch_size: int = 64,
             max_samples: int | None = None) -> dict[str, float]:
    """Mean validation metrics (``val_`` prefixed) of ``model`` on ``dataset``."""
    pred = predict_dataset(model, dataset, batch_size, max_samples)
    scores = score_predictions(pred, dataset.library.model_points.numpy(), model.config.voxel.extent,
                               dataset.library.symmetries)
    return mean_scores(scores)


def mean_scores(scores: dict[str, np.ndarray]) -> dict[str, float]:
    """``val_``-prefixed means of per-sample metrics (non-finite values left out; nan when none is finite)."""
    result = {}
    for k, v in scores.items():
        finite = v[np.isfinite(v)]
        result[f"val_{k}"] = float(finite.mean()) if finite.size else float("nan")
    return result


@torch.no_grad()
def validate_image_rotation(model: nn.Module, dataset: VisuoTactileDataset, batch_size: int = 128,
                            max_samples: int | None = None) -> dict[str, float]:
    """``val_image_angular_sym_deg``: mean symmetric angular error (deg) of the rotation the auxiliary
    image head reads from the crop alone (ViHOPE's ``image`` stage), on the first ``max_samples``."""
    n = len(dataset) if max_samples is None else min(len(dataset), max_samples)
    est, true, oid = [], [], []
    with eval_mode(model):
        for s in range(0, n, batch_size):
            batch = dataset.batch(np.arange(s, min(s + batch_size, n)))
            est.append(matrix_to_quat_torch(model.image_rotation(batch)).double().numpy())
            true.append(batch["pose"].double().numpy()[:, 3:])
            oid.append(batch["object_id"].numpy())
    errors = angular_sym_errors(np.concatenate(true), np.concatenate(est), np.concatenate(oid),
                                dataset.library.symmetries)
    return {"val_image_angular_sym_deg": float(errors.mean())}
