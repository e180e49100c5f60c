"""Merge the pose heads of several refit runs into one checkpoint (``vihope-ensemble``).

The members must be one network with different pose heads: the same model and preprocessing
configs (one rotation hypothesis, not themselves ensembles) and equal weights everywhere outside
``heads.*`` — what refit runs of one snapshot with different ``--seed`` values give. The merged
model (``ModelConfig.head_members = K``) averages the members' outputs
(:mod:`vihope.models.head_ensemble`). :func:`extract_head_member` takes one member back out (to
score it alone, or to warm-start a training run from it).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import torch

from vihope.checkpoint import load_model_payload, resolve_checkpoint
from vihope.models import ModelConfig, build_model
from vihope.models.config import MAX_HEAD_MEMBERS

__all__ = ["merge_head_members", "extract_head_member"]

_HEADS = "heads."

#: Member metadata that describes one training run: kept per member, not at the ensemble's top level.
_RUN_KEYS = ("command", "init_from", "init_modules", "train_config", "history", "final_metrics")


def _member(path: str | os.PathLike) -> tuple[dict[str, Any], ModelConfig]:
    payload = load_model_payload(resolve_checkpoint(path))
    config = ModelConfig.from_dict(payload["model_config"])
    if config.head_members != 1 or config.rotation_hypotheses != 1 or not config.predicts_pose:
        raise ValueError(f"checkpoint {path} cannot be an ensemble member: it needs one pose head with one rotation "
                         f"hypothesis, got head_members={config.head_members}, rotation_hypotheses="
                         f"{config.rotation_hypotheses}, kind={config.kind!r}")
    return payload, config


def merge_head_members(paths: Sequence[str | os.PathLike], inlier_deg: float = 90.0,
                       command: str | None = None) -> dict[str, Any]:
    """The model payload (for :func:`vihope.checkpoint.save_checkpoint`) combining the heads of ``paths``
    (``ModelConfig.head_members = len(paths)``, ``head_inlier_deg = inlier_deg``). Its metadata keeps
    the first member's data description (objects, symmetries, data seed) and ``command``; each
    member's run (command, warm start, training config, final metrics) is in ``ensemble_members``.

    Raises:
        ValueError: fewer than 2 or more than ``MAX_HEAD_MEMBERS`` members; ``inlier_deg`` outside
            [0, 180]; members that differ outside
            their pose heads (configs or weights; the message names the first difference); a member
            that is not a single-head pose model.
        FileNotFoundError: a member file that does not exist.
    """
    if not 2 <= len(paths) <= MAX_HEAD_MEMBERS:
        raise ValueError(f"an ensemble needs 2..{MAX_HEAD_MEMBERS} member checkpoints, got {len(paths)}")
    ModelConfig(head_inlier_deg=inlier_deg)     # checks the value before any file is read
    first, config = _member(paths[0])
    base = first["state_dict"]
    state = {k: v for k, v in base.items() if not k.startswith(_HEADS)}
    members_meta = []
    for i, path in enumerate(paths):
        payload, cfg = (first, config) if i == 0 else _member(path)
        if cfg != config:
            diff = sorted(k for k, v in cfg.to_dict().items() if config.to_dict()[k] != v)
            raise ValueError(f"ensemble members must share one model config; {path} differs from {paths[0]} in {diff}")
        if payload["preprocess_config"] != first["preprocess_config"]:
            raise ValueError(f"ensemble members must share one preprocess config; {path} differs from {paths[0]}")
        sd = payload["state_dict"]
        if set(sd) != set(base):
            raise ValueError(f"ensemble members must have the same weights; {path} and {paths[0]} have different keys")
        for k, v in sd.items():
            if k.startswith(_HEADS):
                state[f"{_HEADS}members.{i}.{k[len(_HEADS):]}"] = v
            elif not torch.equal(v, base[k]):
                raise ValueError(f"ensemble members must share every weight outside the pose heads; {path} differs "
                                 f"from {paths[0]} in {k!r}. Merge refit runs of one snapshot (different --seed)")
        meta = payload.get("metadata", {})
        members_meta.append({"checkpoint": os.fspath(path),
                             **{k: meta[k] for k in _RUN_KEYS if k in meta and k != "history"}})
    merged = ModelConfig.from_dict({**config.to_dict(), "head_members": len(paths), "head_inlier_deg": inlier_deg})
    build_model(merged).load_state_dict(state)     # the merged weights fit the ensemble model (strict)
    metadata = {k: v for k, v in first.get("metadata", {}).items() if k not in _RUN_KEYS}
    metadata.update(command=command, ensemble_members=members_meta)
    return {"model_config": merged.to_dict(), "preprocess_config": first["preprocess_config"], "state_dict": state,
            "metadata": metadata}


def extract_head_member(path: str | os.PathLike, index: int, command: str | None = None) -> dict[str, Any]:
    """The single-head model payload of member ``index`` of the ensemble checkpoint ``path``: the
    shared network with that member's pose heads (``ModelConfig.head_members = 1``), the metadata of
    the ensemble with that member's run (command, warm start, training config, final metrics) put back
    at the top level, and ``extracted_from = {"checkpoint": path, "member": index}``.

    Raises:
        ValueError: ``path`` is not an ensemble (``head_members`` < 2), or ``index`` is outside
            ``[0, head_members)``.
        FileNotFoundError: no such checkpoint.
    """
    payload = load_model_payload(resolve_checkpoint(path))
    config = ModelConfig.from_dict(payload["model_config"])
    if config.head_members < 2:
        raise ValueError(f"checkpoint {path} is not a pose-head ensemble (head_members={config.head_members}); "
                         "there is no member to extract")
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < config.head_members:
        raise ValueError(f"member index must be an integer in [0, {config.head_members}) for {path}, got {index!r}")
    prefix = f"{_HEADS}members.{index}."
    state = {}
    for k, v in payload["state_dict"].items():
        if k.startswith(prefix):
            state[_HEADS + k[len(prefix):]] = v
        elif not k.startswith(_HEADS):
            state[k] = v
    single = ModelConfig.from_dict({**config.to_dict(), "head_members": 1})
    build_model(single).load_state_dict(state)     # strict: the member's weights fit a one-head model
    # the ensemble's own run keys (its merge command) do not describe the member: the member's replace them
    metadata = {k: v for k, v in payload.get("metadata", {}).items() if k != "ensemble_members" and k not in _RUN_KEYS}
    members = payload.get("metadata", {}).get("ensemble_members", [])
    if index < len(members):
        metadata.update({k: v for k, v in members[index].items() if k != "checkpoint"})
    metadata["extracted_from"] = {"checkpoint": os.fspath(path), "member": index}
    if command is not None:
        metadata["extract_command"] = command
    return {"model_config": single.to_dict(), "preprocess_config": payload["preprocess_config"], "state_dict": state,
            "metadata": metadata}
