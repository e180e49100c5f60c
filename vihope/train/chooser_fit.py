"""Fit a :class:`~vihope.models.mode_chooser.ModeChooser` on a trained grid-head checkpoint (``vihope-chooser fit``).

The network and its heads stay frozen. Per frame of the given datasets: the heads' grid
probabilities, their ``K`` largest modes (:func:`~vihope.models.rotation_modes.top_modes`), each
mode's Angular-S against the truth (:func:`vihope.train.validate.angular_sym_errors`: near-symmetric
objects keep the plain angle, so their flipped face is an error) and its
:func:`~vihope.models.mode_chooser.candidate_features`. The chooser is trained to minimise the
expected error ``sum_k softmax(scores)_k * error_k`` (frames whose candidates are equally good carry
no gradient; a frame weighs what the choice is worth there). Fit it on frames the heads never saw
(train seeds beyond theirs): on the heads' own training frames the first mode is right more often
than it will be at test time.

Example::

    inputs = chooser_inputs(model, VisuoTactileDataset("data/vihope_extra960", "train", compute_targets=False), 3, 8, 0.12)
    chooser, history = fit_mode_chooser(inputs, cells=8, candidates=3, extent=0.12, epochs=20, seed=0)
    payload = with_mode_chooser(load_model_payload("assets/checkpoints/vihope_default.pt"), chooser)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from vihope.data.dataset import VisuoTactileDataset
from vihope.models import ModelConfig
from vihope.models.color_grid import visible_colors
from vihope.models.inputs import model_cloud
from vihope.models.label_side import LabelSideNet
from vihope.models.mode_chooser import ModeChooser, candidate_features, mode_candidates
from vihope.train.rows import RowTable
from vihope.train.validate import angular_sym_errors, eval_mode

__all__ = ["FEATURE_DTYPES", "ChooserInputs", "chooser_inputs", "fit_mode_chooser", "chooser_scores", "chosen_errors",
           "chooser_from_payload", "with_mode_chooser"]

#: Storage types of :attr:`ChooserInputs.features`, by name (``vihope-chooser fit --feature-dtype``).
FEATURE_DTYPES = {"float32": torch.float32, "float16": torch.float16}


@dataclass(frozen=True)
class ChooserInputs(RowTable):
    """Per frame: ``features (N, K, F)`` float32 or float16 (storage only: the fit and the scoring
    compute in float32), ``errors (N, K)`` Angular-S (deg) of each mode, ``valid (N, K)`` bool,
    ``object_id (N,)``, ``traj_seed (N,)``."""

    features: torch.Tensor
    errors: torch.Tensor
    valid: torch.Tensor
    object_id: np.ndarray
    traj_seed: np.ndarray


@torch.no_grad()
def chooser_inputs(model: torch.nn.Module, dataset: VisuoTactileDataset, candidates: int, cells: int, extent: float,
                   batch_size: int = 256, progress: bool = False, feature_dtype: torch.dtype = torch.float32
                   ) -> ChooserInputs:
    """:class:`ChooserInputs` of every frame of ``dataset`` under ``model`` (a ViHOPE with grid heads).

    ``feature_dtype``: how the features are stored, float32 or float16 (half the memory: 200,000
    frames of 3 candidates on an 8^3 grid take 4.9 GB in float32)."""
    if feature_dtype not in FEATURE_DTYPES.values():
        raise ValueError(f"feature_dtype must be one of {sorted(FEATURE_DTYPES)}, got {feature_dtype!r}")
    cfg = model.config
    if cfg.kind != "vihope" or cfg.rotation_representation != "bins":
        raise ValueError(f"a mode chooser needs a ViHOPE with grid heads (rotation 'bins'), got kind {cfg.kind!r}, "
                         f"rotation {cfg.rotation_representation!r}")
    cols: dict[str, list] = {k: [] for k in ("features", "modes", "valid")}
    starts = range(0, len(dataset), batch_size)
    with eval_mode(model):
        for s in tqdm(starts, desc="chooser inputs", disable=not progress):
            batch = dataset.batch(np.arange(s, min(s + batch_size, len(dataset))))
            enc = model.encode_inputs(batch)
            latent = model.complete(enc["latent_partial"], enc["image_feature"])
            position, probs = model.heads.rotation_probabilities(model.head_features(latent, enc), enc["mu"], enc["sigma"])
            modes, desc, valid = mode_candidates(probs, cfg.rotation_bins, candidates)
            cloud = model_cloud(batch, cfg)
            points, visible, _, colors = visible_colors(batch, cloud)
            cols["features"].append(candidate_features(modes, desc, position, points, visible, colors, cells,
                                                       extent).to(feature_dtype))
            cols["modes"].append(modes)
            cols["valid"].append(valid)
    modes = torch.cat(cols["modes"]).numpy()
    q_true, oid = dataset.data["pose"][:, 3:].double().numpy(), dataset.data["object_id"].numpy()
    errors = np.stack([angular_sym_errors(q_true, modes[:, j], oid, dataset.library.symmetries)
                       for j in range(candidates)], axis=1)
    return ChooserInputs(torch.cat(cols["features"]), torch.from_numpy(errors).float(), torch.cat(cols["valid"]),
                         oid, dataset.data["traj_seed"].numpy().astype(np.int64))


def fit_mode_chooser(inputs: ChooserInputs, cells: int, candidates: int, extent: float, epochs: int = 20,
                     batch_size: int = 256, lr: float = 1e-3, weight_decay: float = 1e-4, seed: int = 0,
                     progress: bool = False, label_side: LabelSideNet | None = None
                     ) -> tuple[ModeChooser, list[dict[str, float]]]:
    """A chooser trained on ``inputs`` (AdamW, one-cycle learning rate peaking at ``lr``, ``epochs``
    passes in batches of ``batch_size``); every draw from ``seed`` (the global torch RNG state is
    restored). Returns it in eval mode and the per-epoch history (``epoch``, ``loss`` = mean expected
    error in degrees). ``label_side``: trained label-side CNNs (:mod:`vihope.train.label_side_fit`),
    copied into the chooser; ``inputs`` must then carry their columns (``with_label_side``)."""
    if inputs.features.shape[1] != candidates:
        raise ValueError(f"inputs hold {inputs.features.shape[1]} candidates per frame, the chooser {candidates}")
    if len(inputs) < batch_size:
        raise ValueError(f"fit_mode_chooser needs at least batch_size = {batch_size} frames, got {len(inputs)}")
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise ValueError(f"epochs must be a positive integer, got {epochs!r}")
    history = []
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        chooser = ModeChooser(cells, candidates, extent, label_side=label_side is not None)
        if inputs.features.shape[2] != chooser.feature_dim:
            raise ValueError(f"inputs hold {inputs.features.shape[2]} features per candidate, the chooser reads "
                             f"{chooser.feature_dim}" + (" (with_label_side adds the label-side columns)"
                                                         if label_side is not None else ""))
        if label_side is not None:
            chooser.label_side.load_state_dict(label_side.state_dict())
        mean, std = _column_statistics(inputs.features.reshape(-1, inputs.features.shape[-1]))
        chooser.input_mean.copy_(mean.float())
        chooser.input_std.copy_((std + 1e-3).float())
        opt = torch.optim.AdamW(chooser.net.parameters(), lr, weight_decay=weight_decay)
        per_epoch = len(inputs) // batch_size
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=epochs * per_epoch)
        gen = torch.Generator().manual_seed(seed)
        chooser.train()
        for epoch in tqdm(range(epochs), desc="chooser", disable=not progress):
            perm, total = torch.randperm(len(inputs), generator=gen), 0.0
            for i in range(per_epoch):
                rows = perm[i * batch_size:(i + 1) * batch_size]
                weights = torch.softmax(chooser.scores(inputs.features[rows].float(), inputs.valid[rows]), dim=1)
                loss = (weights * inputs.errors[rows]).sum(dim=1).mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                sched.step()
                total += loss.item()
            history.append({"epoch": epoch + 1, "loss": total / per_epoch})
    return chooser.eval(), history


@torch.no_grad()
def _column_statistics(rows: torch.Tensor, chunk: int = 65536) -> tuple[torch.Tensor, torch.Tensor]:
    """``(mean, std)`` (float64, ``(F,)``; unbiased std) of ``(M, F)`` rows, summed in float64 chunks so
    that no float64 copy of all rows is made (200,000 frames of 3 candidates: 9.9 GB)."""
    total = torch.zeros(rows.shape[1], dtype=torch.float64)
    squares = torch.zeros_like(total)
    for s in range(0, len(rows), chunk):
        block = rows[s:s + chunk].double()
        total += block.sum(0)
        squares += (block * block).sum(0)
    mean = total / len(rows)
    return mean, ((squares - len(rows) * mean * mean) / (len(rows) - 1)).clamp_min(0.0).sqrt()


@torch.no_grad()
def chooser_scores(chooser: ModeChooser, inputs: ChooserInputs, batch_size: int = 4096) -> torch.Tensor:
    """``(N, K)`` scores of every frame's candidates (invalid ones ``-inf``), in float32 chunks."""
    return torch.cat([chooser.scores(inputs.features[s:s + batch_size].float(), inputs.valid[s:s + batch_size])
                      for s in range(0, len(inputs), batch_size)])


@torch.no_grad()
def chosen_errors(chooser: ModeChooser, inputs: ChooserInputs, batch_size: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """``(errors (N,) deg of the chosen modes, chosen index (N,))``."""
    chosen = chooser_scores(chooser, inputs, batch_size).argmax(1)
    return inputs.errors[torch.arange(len(inputs)), chosen].double().numpy(), chosen.numpy()


def chooser_from_payload(payload: dict[str, Any]) -> ModeChooser | None:
    """The mode chooser of a model ``payload`` (:func:`vihope.checkpoint.load_model_payload`), in eval
    mode, without building the rest of the network; None when it has none. Inverse of
    :func:`with_mode_chooser`."""
    chooser = ModeChooser.from_config(ModelConfig.from_dict(payload["model_config"]))
    if chooser is not None:
        prefix = "mode_chooser."
        chooser.load_state_dict({k[len(prefix):]: v for k, v in payload["state_dict"].items() if k.startswith(prefix)})
        chooser.eval()
    return chooser


def with_mode_chooser(payload: dict[str, Any], chooser: ModeChooser, metadata: dict[str, Any] | None = None
                      ) -> dict[str, Any]:
    """A copy of the model ``payload`` (:func:`vihope.checkpoint.load_model_payload`) with ``chooser``
    in it (``ModelConfig.mode_chooser`` set, weights under ``mode_chooser.*``, ``metadata`` under
    ``metadata["mode_chooser"]``). A chooser already in the payload is replaced."""
    config = ModelConfig.from_dict({**payload["model_config"], "mode_chooser": chooser.cells,
                                    "mode_chooser_candidates": chooser.candidates,
                                    "mode_chooser_extent": chooser.extent,
                                    "mode_chooser_label_side": chooser.label_side is not None,
                                    "mode_chooser_members": chooser.members})
    state = {k: v for k, v in payload["state_dict"].items() if not k.startswith("mode_chooser.")}
    state.update({f"mode_chooser.{k}": v.detach().cpu() for k, v in chooser.state_dict().items()})
    meta = {**payload.get("metadata", {}), "mode_chooser": dict(metadata or {})}
    return {**payload, "model_config": config.to_dict(), "state_dict": state, "metadata": meta}
