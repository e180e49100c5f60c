"""An on-disk store of the heads-only stages' feature caches, shared between training runs.

Several refit runs of one snapshot (``--init-from RUN/stage_e2e.pt --seed N``, the shipped
ensembles' members) compute the same frozen head inputs from the same data before their first
epoch: on ``data/vihope_x3`` that is some minutes a run. With ``vihope-train --feature-cache-dir
DIR`` the first run writes each split's :class:`~vihope.train.feature_cache.HeadFeatureCache` to
``DIR/<key>.pt`` and later runs read it back instead.

The key is a SHA-256 of everything the cached inputs depend on: the model's configuration and every
weight and buffer outside the pose heads (which the stage re-initialises and trains), the split's
shard checksums, the dataset's options, and its frames' true poses and object ids (which also pin a
subset such as validation's evenly spaced samples). A changed snapshot, dataset or option gives
another key, never a stale cache. Files are written atomically through
:func:`vihope.checkpoint.save_checkpoint`, so a run killed mid-write leaves no file that is read as
complete; a file that fails its checksum is recomputed and replaced, with a warning.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import fields
from pathlib import Path
from typing import Callable

from torch import nn

from vihope.checkpoint import load_checkpoint, save_checkpoint
from vihope.data.dataset import VisuoTactileDataset
from vihope.data.shards import arrays_sha256
from vihope.train.feature_cache import HeadFeatureCache

__all__ = ["feature_cache_key", "cached_features"]

_KIND = "head_feature_cache"
_KEY_VERSION = b"vihope-head-feature-cache-v1"


def feature_cache_key(model: nn.Module, model_config: object, dataset: VisuoTactileDataset,
                      max_samples: int | None) -> str:
    """Hex SHA-256 naming the head inputs ``model`` gives for ``dataset`` (first ``max_samples``).

    ``model_config``: its repr enters the key (it decides what the head inputs are, e.g. the colour
    grid).
    """
    frozen = {name: t.detach().cpu().numpy() for name, t in model.state_dict().items() if not name.startswith("heads.")}
    shards = [(e["file"], e.get("sha256")) for e in dataset.manifest["shards"] if e["split"] == dataset.split]
    described = json.dumps({"config": repr(model_config), "split": dataset.split, "shards": shards,
                            "objects": list(map(int, dataset.object_ids)), "use_depth": dataset.use_depth,
                            "use_tactile": dataset.use_tactile, "voxel": repr(dataset.voxel), "n": len(dataset),
                            "max_samples": max_samples}, sort_keys=True)
    frames = {key: dataset.data[key].numpy() for key in ("pose", "object_id")}
    h = hashlib.sha256(_KEY_VERSION)
    for part in (described, arrays_sha256(frozen), arrays_sha256(frames)):
        h.update(part.encode())
    return h.hexdigest()


def cached_features(store: str | Path | None, key: str, compute: Callable[[], HeadFeatureCache]) -> HeadFeatureCache:
    """``compute()``'s cache, read from ``store/<key>.pt`` when a run has written it (``store`` None:
    always computed, nothing written)."""
    if store is None:
        return compute()
    path = Path(store) / f"{key}.pt"
    if path.is_file():
        try:
            payload = load_checkpoint(path)
            if payload.get("kind") == _KIND and payload.get("key") == key:
                return HeadFeatureCache(**{f.name: payload[f.name] for f in fields(HeadFeatureCache)})
            warnings.warn(f"{path} is not the feature cache of key {key[:12]}...; recomputing it", stacklevel=2)
        except (ValueError, OSError, KeyError) as e:
            warnings.warn(f"feature cache {path} is unreadable ({e}); recomputing it", stacklevel=2)
    cache = compute()
    Path(store).mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, {"kind": _KIND, "key": key, **{f.name: getattr(cache, f.name) for f in fields(HeadFeatureCache)}})
    return cache
