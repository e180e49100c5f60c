"""Inference API: ``ViHOPE.from_checkpoint(path).estimate(frame) -> PoseEstimate``, for any model kind.

The same class serves ViHOPE, its ablations and the baselines (the checkpoint's model config says
which network to build), so benchmarks load any checkpoint with :func:`load_estimator`.

Example::

    est = ViHOPE.from_checkpoint()            # the shipped assets/checkpoints/vihope_default.pt
    alt = ViHOPE.from_checkpoint("no_vis_gan")  # another shipped checkpoint, by name
    out = est.estimate(frame)                 # PoseEstimate: position (m), canonical wxyz, voxels, latent
    if not out.valid:
        print(out.reason)                     # e.g. too few partial-cloud points
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Sequence

import numpy as np
import torch
from torch import nn

from vihope.checkpoint import DEFAULT_CHECKPOINT, load_model, resolve_checkpoint, shipped_checkpoints
from vihope.frame import PoseEstimate, VisuoTactileFrame
from vihope.models import ModelConfig
from vihope.models.fusion import inference_copy
from vihope.models.inputs import MIN_POINTS
from vihope.models.traced import trace_for_inference
from vihope.preprocess import PreprocessConfig, preprocess_frame
from vihope.symmetry import Symmetry
from vihope.timing import measure_latency

__all__ = ["ViHOPE", "load_estimator", "example_frame", "measure_latency", "resolve_checkpoint",
           "shipped_checkpoints", "DEFAULT_CHECKPOINT"]


_BATCH_KEYS = ("rgb_crop", "depth_points", "depth_count", "tactile_points", "tactile_count", "crop_box")


class ViHOPE:
    """A trained estimator (ViHOPE or a baseline) behind ``estimate(frame)``.

    Args:
        model: the network (eval mode is set here; inference runs a copy with BatchNorm folded in and
            pose-head ensembles frozen, :func:`vihope.models.fusion.inference_copy`).
        model_config, preprocess_config: from the checkpoint.
        metadata: training metadata (object names, symmetries, metrics, command).
        device: torch device for inference.
        num_threads: ``torch.set_num_threads`` (a process-wide setting) when given; 1 is fastest
            at batch 1 on a small CPU.
        decode_voxels: decode the completed voxels into ``PoseEstimate.voxels`` (about 2 ms of the
            batch-1 time); the pose does not depend on them.
        trace: for a ViHOPE network, run E_AE, the image encoder, the generator and D_AE as frozen
            TorchScript graphs traced here (:func:`vihope.models.traced.trace_for_inference`: the
            same outputs bit for bit, in less time at batch 1); False runs every module eagerly.
        concurrent: for one frame on the CPU, run E_AE and D_AE on a worker thread beside the image
            encoder and the pose heads (:mod:`vihope.models.concurrency`; the same estimates bit for
            bit, in less batch-1 time on a 2-core CPU: README "Speed"). Batches run on one thread of
            work, since their modules already keep both cores busy. The attribute can be set later;
            :func:`vihope.timing.stage_times` turns it off while it times stages.
        refine_pose: apply the checkpoint's pose refiner (``ModelConfig.pose_refiner``, release 25); False
            returns the pose before it (the mode chooser's), for a sensor unlike the training images'
            (README, "Tracking benchmark under sensor noise"). No effect on a model without one.
    """

    def __init__(self, model: nn.Module, model_config: ModelConfig, preprocess_config: PreprocessConfig,
                 metadata: dict | None = None, device: str | torch.device = "cpu", num_threads: int | None = None,
                 decode_voxels: bool = True, trace: bool = True, concurrent: bool = True,
                 refine_pose: bool = True) -> None:
        if num_threads is not None:
            if not isinstance(num_threads, int) or num_threads < 1:
                raise ValueError(f"num_threads must be a positive int or None, got {num_threads!r}")
            torch.set_num_threads(num_threads)
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self._net = inference_copy(self.model)  # BatchNorm folded, heads frozen: same outputs, fewer ops
        if not refine_pose and getattr(self._net, "pose_refiner", None) is not None:
            self._net.pose_refiner = None       # the copy only: self.model keeps its refiner
        self.model_config = model_config
        self.preprocess_config = preprocess_config
        self.metadata = dict(metadata or {})
        self.decode_voxels = bool(decode_voxels) and model_config.predicts_shape
        self.name = model_config.name
        #: per traced module, "traced" or why it runs eagerly (empty: nothing traced)
        self.traced: dict[str, str] = {}
        #: run two branches of the network at once (ViHOPE networks on the CPU; see the class docstring)
        self.concurrent = bool(concurrent)
        self._executor: tuple[int, ThreadPoolExecutor] | None = None
        if trace and model_config.kind == "vihope":
            with torch.inference_mode(False):
                self.traced = trace_for_inference(self._net, self._batch([example_frame()]))

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike | None = None, device: str | torch.device = "cpu",
                        num_threads: int | None = None, decode_voxels: bool = True, trace: bool = True,
                        concurrent: bool = True, refine_pose: bool = True) -> "ViHOPE":
        """Load a checkpoint: ``None`` = the shipped ``assets/checkpoints/vihope_default.pt`` (the
        paper's model); a shipped name such as ``"no_vis_gan"`` or ``"densefusion"``
        (:func:`shipped_checkpoints`); or a path to a file ``vihope-train`` wrote.

        Raises:
            FileNotFoundError: the file (or the shipped checkpoint) does not exist.
            ValueError: not a checkpoint, another format version, truncated or corrupted.
        """
        model, mc, pc, meta = load_model(resolve_checkpoint(path), device)
        return cls(model, mc, pc, meta, device, num_threads, decode_voxels, trace, concurrent, refine_pose)

    # ------------------------------------------------------------ info
    @property
    def predicts_pose(self) -> bool:
        """False for completion-only models (their estimates are invalid, with voxels)."""
        return self.model_config.predicts_pose

    @property
    def predicts_shape(self) -> bool:
        """True when estimates carry completed voxels."""
        return self.model_config.predicts_shape

    @property
    def object_names(self) -> list[str]:
        """Objects of the training data (may be empty for hand-built estimators)."""
        return list(self.metadata.get("object_names", []))

    @property
    def symmetries(self) -> dict[str, Symmetry]:
        """Symmetry metadata of the training objects, by name."""
        return {n: Symmetry.from_dict(s) for n, s in zip(self.object_names, self.metadata.get("symmetries", []))}

    def reset(self) -> None:
        """No state between frames (present for the tracker interface)."""

    # ------------------------------------------------------------ inference
    def _batch(self, frames: Sequence[VisuoTactileFrame]) -> dict[str, torch.Tensor]:
        rows = []
        for f in frames:
            if not isinstance(f, VisuoTactileFrame):
                raise ValueError(f"estimate expects VisuoTactileFrame objects, got {type(f).__name__}")
            rows.append(preprocess_frame(f, self.preprocess_config))
        batch = {k: torch.from_numpy(np.stack([r[k] for r in rows])).to(self.device) for k in _BATCH_KEYS}
        batch["K"] = torch.from_numpy(np.stack([f.K for f in frames]).astype(np.float32)).to(self.device)
        return batch

    def _invalid_reason(self, depth_count: int, tactile_count: int) -> str:
        cfg = self.model_config
        d = depth_count if cfg.use_depth else 0
        t = tactile_count if cfg.use_tactile else 0
        if d + t >= MIN_POINTS:
            return ""
        return (f"only {d + t} partial-cloud points (depth {d}{'' if cfg.use_depth else ' (unused)'}, tactile {t}"
                f"{'' if cfg.use_tactile else ' (unused)'}); need at least {MIN_POINTS}: the object is hidden "
                "(empty mask or no depth) and barely touched")

    def estimate_batch(self, frames: Sequence[VisuoTactileFrame]) -> list[PoseEstimate]:
        """Estimates for several frames in one forward pass (``latency_ms`` = batch time / batch size)."""
        frames = list(frames)
        if not frames:
            return []
        t0 = time.perf_counter()
        batch = self._batch(frames)
        with torch.inference_mode():
            executor = self._worker() if len(frames) == 1 else None
            if executor is None:
                out = self._net(batch, decode=self.decode_voxels)
            else:
                out = self._net(batch, decode=self.decode_voxels, executor=executor)
        pos = out["position"].double().cpu().numpy() if "position" in out else None
        quat = out["quaternion"].double().cpu().numpy() if "quaternion" in out else None
        vox = (out["voxel_logits"] > 0).cpu().numpy() if "voxel_logits" in out else None
        latent = out["latent"].float().cpu().numpy() if "latent" in out else None
        mu, sigma = out["mu"].double().cpu().numpy(), out["sigma"].double().cpu().numpy()
        dc, tc = batch["depth_count"].cpu().numpy(), batch["tactile_count"].cpu().numpy()
        ms = (time.perf_counter() - t0) * 1e3 / len(frames)
        results = []
        for i in range(len(frames)):
            reason = self._invalid_reason(int(dc[i]), int(tc[i]))
            if reason:
                results.append(PoseEstimate.invalid(reason, latency_ms=ms))
                continue
            extras = dict(latency_ms=ms, voxels=None if vox is None else vox[i],
                          latent=None if latent is None else latent[i], centroid=mu[i], scale=float(sigma[i]))
            if pos is None:
                results.append(PoseEstimate(mu[i], np.array([1.0, 0.0, 0.0, 0.0]), valid=False,
                                            reason=f"model kind {self.model_config.kind!r} predicts shape only",
                                            **extras))
                continue
            q = quat[i] / np.linalg.norm(quat[i])
            q = -q if q[0] < 0 else q
            results.append(PoseEstimate(pos[i], q, **extras))
        return results

    def _worker(self) -> ThreadPoolExecutor | None:
        """The one-thread executor of :attr:`concurrent` (made per process: a forked child gets its
        own), or None when the network runs on one thread."""
        if not (self.concurrent and self.model_config.kind == "vihope" and self.device.type == "cpu"):
            return None
        if self._executor is None or self._executor[0] != os.getpid():
            self._executor = (os.getpid(), ThreadPoolExecutor(1, thread_name_prefix="vihope-branch"))
        return self._executor[1]

    def estimate(self, frame: VisuoTactileFrame) -> PoseEstimate:
        """Pose (and completed shape) of one frame; too few points gives ``valid=False`` with a reason."""
        return self.estimate_batch([frame])[0]


def load_estimator(path: str | os.PathLike | None = None, device: str | torch.device = "cpu",
                   num_threads: int | None = None, decode_voxels: bool = True, trace: bool = True,
                   concurrent: bool = True, refine_pose: bool = True) -> ViHOPE:
    """Any checkpoint written by ``vihope-train`` as an estimator (see :meth:`ViHOPE.from_checkpoint`; a
    benchmark suite's ``kind = "checkpoint"`` method passes its other keys here, ``refine_pose = false`` too)."""
    return ViHOPE.from_checkpoint(path, device=device, num_threads=num_threads, decode_voxels=decode_voxels,
                                  trace=trace, concurrent=concurrent, refine_pose=refine_pose)


def example_frame(size: int = 64) -> VisuoTactileFrame:
    """A synthetic ``size`` x ``size`` frame: a tilted 6 x 6 cm plate 30 cm in front of the camera, seen and
    touched (:func:`vihope.models.traced.trace_for_inference` traces the network's shapes on it; not a real view)."""
    f = size * 1.2
    K = np.array([[f, 0.0, size / 2], [0.0, f, size / 2], [0.0, 0.0, 1.0]])
    v, u = np.mgrid[0:size, 0:size]
    inside = (np.abs(u - size / 2) < size / 4) & (np.abs(v - size / 2) < size / 4)
    depth = np.where(inside, 0.3 + 0.002 * (u - size / 2), 0.0).astype(np.float32)
    rgb = np.where(inside[..., None], np.array([200, 80, 40], np.uint8), np.uint8(30)).astype(np.uint8)
    tactile = np.array([[0.01, 0.0, 0.3], [-0.01, 0.01, 0.3]], np.float32)
    return VisuoTactileFrame(rgb, depth, inside.astype(np.uint8), K, tactile)
