"""Fit a :class:`~vihope.models.pose_refiner.PoseRefiner` on a trained ViHOPE checkpoint (``vihope-refiner fit``).

The network, its heads and its mode chooser stay frozen. Per frame of the given datasets: the
model's pose (chosen mode, before any refiner already in the checkpoint), the cloud in that pose's
object frame (:func:`~vihope.models.pose_refiner.refiner_points`, ``stored`` rows) and the residual
to the truth (:func:`residual_targets`). The refiner is trained on the frames whose estimate is
within ``max_deg`` of the truth, each step on a random ``points`` of the stored rows per frame
(which the even strides of inference resemble), with the smooth-L1 loss in the output units
(:data:`~vihope.models.pose_refiner.ROTATION_UNIT`, :data:`~vihope.models.pose_refiner.TRANSLATION_UNIT`).
Fit it on frames the heads never saw, as the chooser.

Example::

    model = load_model("assets/checkpoints/vihope_default.pt")[0]
    inputs = refiner_inputs(model, VisuoTactileDataset("data/vihope_extra960", "train", compute_targets=False))
    refiner, history = fit_pose_refiner(inputs, epochs=12)
    payload = with_pose_refiner(load_model_payload("assets/checkpoints/vihope_default.pt"), refiner)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from vihope.data.dataset import VisuoTactileDataset
from vihope.geometry import quat_conjugate, quat_multiply, quat_to_matrix, quat_to_rotvec
from vihope.models import ModelConfig
from vihope.models.color_grid import cloud_colors
from vihope.models.inputs import model_cloud
from vihope.models.pose_refiner import ROTATION_UNIT, TRANSLATION_UNIT, PoseRefiner, refiner_points
from vihope.models.rotation import (quat_from_rotvec_torch, quat_multiply_torch, quat_to_matrix_torch,
                                    quat_to_rotvec_torch)
from vihope.symmetry import Symmetry, fold_to_reference
from vihope.train.rows import RowTable
from vihope.train.validate import angular_sym_errors, eval_mode

__all__ = ["RefinerInputs", "residual_targets", "refiner_inputs", "perturbed", "fit_pose_refiner",
           "refined_poses", "with_pose_refiner"]


@dataclass(frozen=True)
class RefinerInputs(RowTable):
    """Per frame: ``points (N, S, 7)`` float16 refiner rows at the estimate, ``target (N, 6)`` float32
    residual in output units, ``angle (N,)`` the estimate's Angular-S (deg), ``object_id (N,)``, ``traj_seed (N,)``."""

    points: torch.Tensor
    target: torch.Tensor
    angle: np.ndarray
    object_id: np.ndarray
    traj_seed: np.ndarray


def residual_targets(q_est: np.ndarray, t_est: np.ndarray, pose_true: np.ndarray, object_id: np.ndarray,
                     symmetries: Sequence[Symmetry | None]) -> np.ndarray:
    """``(N, 6)`` residual of estimates ``q_est (N, 4)``, ``t_est (N, 3)`` m to ``pose_true (N, 7)``, in
    the estimate's object frame: the rotation vector of ``R_est^T R_true`` (rad) and ``R_est^T (t_true - t_est)``
    (m). For a symmetric object (not a near-symmetric one, whose flip is an error) the truth is first
    folded onto its equivalent nearest the estimate (:func:`vihope.symmetry.fold_to_reference`), so the
    residual is the one the symmetric angular error measures."""
    q_true = np.array(pose_true[:, 3:], dtype=np.float64)
    for i, o in enumerate(object_id):
        sym = symmetries[int(o)]
        if sym is not None and sym.is_symmetric and not sym.near_symmetric:
            q_true[i] = fold_to_reference(q_true[i], q_est[i], sym)
    rotvec = quat_to_rotvec(quat_multiply(quat_conjugate(q_est), q_true))
    shift = np.einsum("nji,nj->ni", quat_to_matrix(q_est), pose_true[:, :3] - t_est)
    return np.concatenate([rotvec, shift], axis=1)


@torch.no_grad()
def refiner_inputs(model: nn.Module, dataset: VisuoTactileDataset, stored: int = 256, batch_size: int = 256,
                   progress: bool = False) -> RefinerInputs:
    """:class:`RefinerInputs` of every frame of ``dataset`` at ``model``'s pose (a ViHOPE; the pose
    before its own refiner when it has one), ``stored`` rows a frame."""
    if model.config.kind != "vihope":
        raise ValueError(f"a pose refiner needs a ViHOPE model, got kind {model.config.kind!r}")
    cfg = model.config
    cols: dict[str, list] = {"points": [], "q": [], "t": []}
    with eval_mode(model):
        for s in tqdm(range(0, len(dataset), batch_size), desc="refiner inputs", disable=not progress):
            batch = dataset.batch(np.arange(s, min(s + batch_size, len(dataset))))
            out = model(batch, decode=False)
            q, t = out.get("unrefined_quaternion", out["quaternion"]), out.get("unrefined_position", out["position"])
            cloud = model_cloud(batch, cfg)
            cols["points"].append(refiner_points(cloud.points, cloud.valid, cloud.is_tactile,
                                                 cloud_colors(batch, cloud), q, t, stored).half())
            cols["q"].append(q.double())
            cols["t"].append(t.double())
    q_est, t_est = torch.cat(cols["q"]).numpy(), torch.cat(cols["t"]).numpy()
    pose, oid = dataset.data["pose"].double().numpy(), dataset.data["object_id"].numpy()
    residual = residual_targets(q_est, t_est, pose, oid, dataset.library.symmetries)
    units = np.array([ROTATION_UNIT] * 3 + [TRANSLATION_UNIT] * 3)
    return RefinerInputs(torch.cat(cols["points"]), torch.from_numpy(residual / units).float(),
                         angular_sym_errors(pose[:, 3:], q_est, oid, dataset.library.symmetries), oid,
                         dataset.data["traj_seed"].numpy().astype(np.int64))


def perturbed(points: torch.Tensor, target: torch.Tensor, deg: float, generator: torch.Generator
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """Rows and targets (output units) as if each estimate had been turned by a further random rotation
    ``E`` about its object origin (rotation vector normal, ``deg`` RMS): the points go to ``E^T x``, the
    residual rotation to ``E^T dR`` and the shift to ``E^T dt``."""
    eps = torch.randn(len(points), 3, generator=generator) * (math.radians(deg) / math.sqrt(3.0))
    q_eps = quat_from_rotvec_torch(eps)
    rot = quat_to_matrix_torch(q_eps)                                          # E
    xyz = torch.einsum("nji,nkj->nki", rot, points[..., :3])
    q_res = quat_multiply_torch(q_eps * torch.tensor([1.0, -1.0, -1.0, -1.0]),
                                quat_from_rotvec_torch(target[:, :3] * ROTATION_UNIT))
    shift = torch.einsum("nji,nj->ni", rot, target[:, 3:])
    return (torch.cat([xyz, points[..., 3:]], dim=2),
            torch.cat([quat_to_rotvec_torch(q_res) / ROTATION_UNIT, shift], dim=1))


def fit_pose_refiner(inputs: RefinerInputs, width: int = 256, points: int = 128, iterations: int = 1,
                     epochs: int = 12, batch_size: int = 256, lr: float = 1e-3, weight_decay: float = 1e-4,
                     max_deg: float = 25.0, augment_deg: float = 0.0, seed: int = 0, progress: bool = False
                     ) -> tuple[PoseRefiner, list[dict[str, float]]]:
    """A refiner trained on the frames of ``inputs`` within ``max_deg`` (AdamW, one-cycle learning rate
    peaking at ``lr``, ``epochs`` passes in batches of ``batch_size``; with ``augment_deg > 0`` each
    step's estimates are turned further by :func:`perturbed`); every draw from ``seed`` (the global
    torch RNG state is restored). Returns it in eval mode and the per-epoch history (``epoch``,
    ``loss`` = mean smooth-L1 in output units)."""
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise ValueError(f"epochs must be a positive integer, got {epochs!r}")
    if not 0 < max_deg <= 180:
        raise ValueError(f"max_deg must be in (0, 180] degrees, got {max_deg!r}")
    if not 0 <= augment_deg <= 45:
        raise ValueError(f"augment_deg must be in [0, 45] degrees, got {augment_deg!r}")
    keep = torch.from_numpy(np.flatnonzero(inputs.angle < max_deg))
    if len(keep) < batch_size:
        raise ValueError(f"fit_pose_refiner needs at least batch_size = {batch_size} frames within {max_deg} deg, "
                         f"got {len(keep)} of {len(inputs)}")
    stored = inputs.points.shape[1]
    if points > stored:
        raise ValueError(f"the refiner reads {points} rows a frame, the inputs store {stored}: compute them with "
                         f"refiner_inputs(..., stored >= {points})")
    history = []
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        refiner = PoseRefiner(width, points, iterations)
        opt = torch.optim.AdamW(refiner.parameters(), lr, weight_decay=weight_decay)
        per_epoch = len(keep) // batch_size
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=epochs * per_epoch)
        gen = torch.Generator().manual_seed(seed)
        refiner.train()
        for epoch in tqdm(range(epochs), desc="refiner", disable=not progress):
            perm, total = keep[torch.randperm(len(keep), generator=gen)], 0.0
            for i in range(per_epoch):
                rows = perm[i * batch_size:(i + 1) * batch_size]
                sub = torch.randint(0, stored, (points,), generator=gen)
                x, y = inputs.points[rows][:, sub].float(), inputs.target[rows]
                if augment_deg > 0:
                    x, y = perturbed(x, y, augment_deg, gen)
                loss = nn.functional.smooth_l1_loss(refiner(x), y)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                sched.step()
                total += loss.item()
            history.append({"epoch": epoch + 1, "loss": total / per_epoch})
    return refiner.eval(), history


@torch.no_grad()
def refined_poses(model: nn.Module, dataset: VisuoTactileDataset, batch_size: int = 256
                  ) -> dict[str, np.ndarray]:
    """A model with a pose refiner on every frame of ``dataset``: ``quaternion (N, 4)``, ``position (N, 3)``
    (refined) and ``unrefined_quaternion``, ``unrefined_position``, through :meth:`ViHOPENet.forward`."""
    if getattr(model, "pose_refiner", None) is None:
        raise ValueError("refined_poses needs a ViHOPE with a pose refiner (ModelConfig.pose_refiner > 0)")
    keys = ("quaternion", "position", "unrefined_quaternion", "unrefined_position")
    cols: dict[str, list] = {k: [] for k in keys}
    with eval_mode(model):
        for s in range(0, len(dataset), batch_size):
            out = model(dataset.batch(np.arange(s, min(s + batch_size, len(dataset)))), decode=False)
            for k in keys:
                cols[k].append(out[k].double())
    return {k: torch.cat(v).numpy() for k, v in cols.items()}


def with_pose_refiner(payload: dict[str, Any], refiner: PoseRefiner, metadata: dict[str, Any] | None = None
                      ) -> dict[str, Any]:
    """A copy of the model ``payload`` (:func:`vihope.checkpoint.load_model_payload`) with ``refiner``
    in it (``ModelConfig.pose_refiner*`` set, weights under ``pose_refiner.*``, ``metadata`` under
    ``metadata["pose_refiner"]``). A refiner already in the payload is replaced."""
    config = ModelConfig.from_dict({**payload["model_config"], "pose_refiner": refiner.width,
                                    "pose_refiner_points": refiner.points,
                                    "pose_refiner_iterations": refiner.iterations})
    state = {k: v for k, v in payload["state_dict"].items() if not k.startswith("pose_refiner.")}
    state.update({f"pose_refiner.{k}": v.detach().cpu() for k, v in refiner.state_dict().items()})
    meta = {**payload.get("metadata", {}), "pose_refiner": dict(metadata or {})}
    return {**payload, "model_config": config.to_dict(), "state_dict": state, "metadata": meta}
