"""Checkpoint files: versioned, checksummed, written atomically.

Layout: a first line ``VIHOPE-CHECKPOINT``, a second line of JSON ``{"format_version", "sha256",
"payload_bytes"}``, then a ``torch.save`` payload (a dict of tensors, numbers, strings, lists):

- ``format_version``; ``model_config`` (:meth:`ModelConfig.to_dict`); ``preprocess_config``;
  ``state_dict`` (the model's); ``metadata`` (command, data seed/folder, object names, metrics, ...);
- training checkpoints also hold ``train_state`` (optimisers, stage, epoch, generator state).

Loading checks the magic line, the version, the length and the SHA-256 before unpickling (with
``weights_only=True``), so a truncated or corrupted file or another version raises a clear error.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from vihope.data.shards import write_atomic
from vihope.models import ModelConfig, build_model
from vihope.preprocess import PreprocessConfig
from vihope.resources import resource_path

__all__ = ["CHECKPOINT_FORMAT_VERSION", "DEFAULT_CHECKPOINT", "save_checkpoint", "load_checkpoint", "model_payload",
           "model_from_payload", "load_model_payload", "load_model", "resolve_checkpoint", "shipped_checkpoints"]

CHECKPOINT_FORMAT_VERSION = 1
_MAGIC = b"VIHOPE-CHECKPOINT\n"


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> None:
    """Write ``payload`` (with ``format_version`` set) to ``path`` atomically (temp file, fsync, replace)."""
    path = Path(path)
    payload = {**payload, "format_version": CHECKPOINT_FORMAT_VERSION}
    buf = io.BytesIO()
    torch.save(payload, buf)
    data = buf.getvalue()
    header = json.dumps({"format_version": CHECKPOINT_FORMAT_VERSION, "sha256": hashlib.sha256(data).hexdigest(),
                         "payload_bytes": len(data)}).encode() + b"\n"
    write_atomic(path, lambda f: f.write(_MAGIC + header + data))


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read and verify a checkpoint written by :func:`save_checkpoint`.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a ViHOPE checkpoint, another format version, truncated, or corrupted.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    raw = path.read_bytes()
    if not raw.startswith(_MAGIC):
        raise ValueError(f"{path} is not a ViHOPE checkpoint (no {_MAGIC.strip().decode()} header); "
                         "checkpoints are written by vihope-train / vihope.checkpoint.save_checkpoint")
    end = raw.find(b"\n", len(_MAGIC))
    try:
        header = json.loads(raw[len(_MAGIC):end])
    except (json.JSONDecodeError, ValueError) as e:
        raise ValueError(f"checkpoint {path} has a corrupted header ({e})") from e
    version = header.get("format_version")
    if version != CHECKPOINT_FORMAT_VERSION:
        raise ValueError(f"checkpoint {path} has format_version {version!r}; this code reads version "
                         f"{CHECKPOINT_FORMAT_VERSION}. Retrain with this version (vihope-train) or use the "
                         "matching vihope release")
    data = raw[end + 1:]
    if len(data) != header.get("payload_bytes"):
        raise ValueError(f"checkpoint {path} is truncated: {len(data)} payload bytes of {header.get('payload_bytes')}")
    if hashlib.sha256(data).hexdigest() != header.get("sha256"):
        raise ValueError(f"checkpoint {path} is corrupted: its SHA-256 does not match the header")
    try:
        return torch.load(io.BytesIO(data), map_location=map_location, weights_only=True)
    except Exception as e:  # unpickling errors come in many types
        raise ValueError(f"checkpoint {path} could not be unpickled ({type(e).__name__}: {e})") from e


def model_payload(model: nn.Module, model_config: ModelConfig, preprocess_config: PreprocessConfig,
                  metadata: dict[str, Any] | None = None) -> dict[str, Any]:
    """The inference part of a checkpoint."""
    return {"model_config": model_config.to_dict(), "preprocess_config": preprocess_config.to_dict(),
            "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
            "metadata": dict(metadata or {})}


def load_model_payload(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """:func:`load_checkpoint`, checked to hold a model (``model_config``, ``preprocess_config``, ``state_dict``)."""
    payload = load_checkpoint(path, map_location=map_location)
    for key in ("model_config", "preprocess_config", "state_dict"):
        if key not in payload:
            raise ValueError(f"checkpoint {path} lacks {key!r}; it is not a model checkpoint")
    return payload


def load_model(path: str | os.PathLike | None, device: str | torch.device = "cpu"
               ) -> tuple[nn.Module, ModelConfig, PreprocessConfig, dict[str, Any]]:
    """``(model in eval mode, model config, preprocess config, metadata)`` from a checkpoint file
    (``path`` as :func:`resolve_checkpoint` reads it: None = the shipped ViHOPE, a bare name = that
    shipped checkpoint)."""
    path = resolve_checkpoint(path)
    return model_from_payload(load_model_payload(path, map_location=device), path, device)


def model_from_payload(payload: dict[str, Any], path: str | os.PathLike = "<payload>",
                       device: str | torch.device = "cpu"
                       ) -> tuple[nn.Module, ModelConfig, PreprocessConfig, dict[str, Any]]:
    """:func:`load_model`'s result from a payload already read (:func:`load_model_payload`); ``path``
    names it in errors."""
    config = ModelConfig.from_dict(payload["model_config"])
    model = build_model(config)
    try:
        model.load_state_dict(payload["state_dict"])
    except RuntimeError as e:
        raise ValueError(f"checkpoint {path}: weights do not fit the model its config describes ({e})") from e
    model.to(device).eval()
    return model, config, PreprocessConfig.from_dict(payload["preprocess_config"]), dict(payload.get("metadata", {}))


#: The shipped checkpoint, relative to ``assets/``.
DEFAULT_CHECKPOINT = "checkpoints/vihope_default.pt"


def shipped_checkpoints() -> list[str]:
    """Names of the checkpoints shipped under ``assets/checkpoints`` (``vihope_default``, ``no_vis_gan``, ...)."""
    return sorted(p.stem for p in resource_path("assets", "checkpoints").glob("*.pt"))


def resolve_checkpoint(path: str | os.PathLike | None) -> str | os.PathLike:
    """The file to load for ``path``: None = the shipped default; an existing file as given; a bare
    name without suffix or folder (``"no_vis_gan"``) = that shipped checkpoint.

    Raises:
        FileNotFoundError: a bare name that is neither a file nor shipped (the message lists the
            shipped names). Other paths are passed on, and :func:`load_model` reports them.
    """
    if path is None:
        return resource_path("assets", DEFAULT_CHECKPOINT)
    text = os.fspath(path)
    if os.path.exists(text) or os.path.dirname(text) or os.path.splitext(text)[1]:
        return path
    names = shipped_checkpoints()
    if text not in names:
        raise FileNotFoundError(f"checkpoint {text!r} is neither a file nor a shipped checkpoint; "
                                f"shipped: {', '.join(names)} (or give a path to a .pt file)")
    return resource_path("assets", f"checkpoints/{text}.pt")
