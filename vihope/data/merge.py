"""Merge dataset folders into one: more trajectories without regenerating the ones you have.

A dataset grows by generating more trajectory seeds into a second folder (``vihope-data generate
--out data/extra --seed 120 --splits train`` writes train seeds 120-239 of every object, beside
a default folder's 0-119) and merging the two::

    vihope-data merge --out data/x2 data/vihope_default data/extra

The merged folder is an ordinary dataset folder (every reader takes it). Its shards are hard links
to the sources' files where the file system allows it (copies otherwise), renumbered per split, so
merging costs no disk space and no source is changed. The sources must agree on the object names,
their symmetries, the preprocessing and the object library (``objects.npz``, byte for byte), and no
trajectory seed may appear twice, within a split (it would duplicate frames) or across splits (it
would leak a trajectory between train and test): each breach is a ``ValueError`` naming the sources.
Every shard's checksum is verified before it is taken, and the manifest is written last and
atomically, so a killed merge leaves a folder that no reader takes as complete. The merged
manifest's ``generator_config`` lists each source's path and generator config, so the data stays
reproducible; ``vihope-data generate`` refuses to resume into a merged folder.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Sequence

import numpy as np

from vihope.data.manifest import (MANIFEST_FORMAT_VERSION, MANIFEST_NAME, OBJECTS_NAME, read_manifest,
                                  shard_file_name, shard_is_intact, write_json_atomic)
from vihope.data.shards import SPLITS, file_sha256, write_atomic
from vihope.data.splits import check_disjoint_seeds

__all__ = ["merge_datasets", "data_seed"]

_MUST_AGREE = ("object_names", "symmetries", "preprocess_config")


def merge_datasets(out: str | os.PathLike, sources: Sequence[str | os.PathLike]) -> dict[str, int]:
    """Write dataset folder ``out`` holding every complete shard of ``sources``.

    Args:
        out: new folder (must not exist, or be empty).
        sources: two or more dataset folders written with the same objects and preprocessing.

    Returns:
        samples per split of the merged folder, e.g. ``{"train": 49663, "val": 1672, "test": 2090}``.

    Raises:
        ValueError: fewer than two sources, a source that disagrees with the first, a trajectory
            seed in two places, or a shard whose bytes do not match its checksum.
        FileNotFoundError: a source without a manifest or an object library.
        FileExistsError: ``out`` exists and is not empty.
    """
    roots = [Path(s) for s in sources]
    if len(roots) < 2:
        raise ValueError(f"merge needs at least two source folders, got {len(roots)}")
    out = Path(out)
    if out.resolve() in {r.resolve() for r in roots}:
        raise ValueError(f"the output folder {out} is one of the sources; merge into a new folder")
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"output folder {out} exists and is not empty; merge into a new folder")
    manifests = [read_manifest(r) for r in roots]
    _check_agreement(roots, manifests)
    _check_seeds(roots, manifests)
    out.mkdir(parents=True, exist_ok=True)
    _place(roots[0] / OBJECTS_NAME, out / OBJECTS_NAME)
    shards, counts, index = [], {s: 0 for s in SPLITS}, {s: 0 for s in SPLITS}
    for root, manifest in zip(roots, manifests):
        for entry in sorted(manifest["shards"], key=lambda e: (SPLITS.index(e["split"]), e["file"])):
            src = root / entry["file"]
            if not shard_is_intact(root, entry):
                raise ValueError(f"shard {src} is missing or does not match its checksum in {root / MANIFEST_NAME}; "
                                 "resume that source's generation first (vihope-data generate with its settings)")
            name = shard_file_name(entry["split"], index[entry["split"]])
            index[entry["split"]] += 1
            _place(src, out / name)
            shards.append({**entry, "file": name})
            counts[entry["split"]] += int(entry["count"])
    first = manifests[0]
    write_json_atomic(out / MANIFEST_NAME, {
        "format_version": MANIFEST_FORMAT_VERSION, **{k: first[k] for k in _MUST_AGREE},
        "generator_config": {"merged_from": [{"path": str(r.resolve()), "generator_config": m.get("generator_config")}
                                             for r, m in zip(roots, manifests)]},
        "shards": shards})
    return counts


def data_seed(generator_config: dict) -> int | list | None:
    """The base seed a dataset's manifest ``generator_config`` names; for a merged folder, the list of
    its sources' seeds (e.g. ``[0, 120]``); None when the generator records none."""
    if "merged_from" in generator_config:
        return [data_seed(m.get("generator_config") or {}) for m in generator_config["merged_from"]]
    return generator_config.get("seed", generator_config.get("base_seed"))


def _check_agreement(roots: list[Path], manifests: list[dict]) -> None:
    for key in _MUST_AGREE:
        for root, manifest in zip(roots[1:], manifests[1:]):
            if manifest[key] != manifests[0][key]:
                raise ValueError(f"{root} has another {key} than {roots[0]} ({manifest[key]!r} against "
                                 f"{manifests[0][key]!r}); only folders generated with the same objects and "
                                 "preprocessing can be merged")
    digests = []
    for root in roots:
        path = root / OBJECTS_NAME
        if not path.is_file():
            raise FileNotFoundError(f"object library {path} does not exist")
        digests.append(file_sha256(path))
    for root, digest in zip(roots[1:], digests[1:]):
        if digest != digests[0]:
            raise ValueError(f"{root / OBJECTS_NAME} differs from {roots[0] / OBJECTS_NAME}; the sources' object "
                             "samples must be identical (generate them with the same code and objects)")


def _check_seeds(roots: list[Path], manifests: list[dict]) -> None:
    """No seed twice in a split across sources; no seed in two splits."""
    owner: dict[tuple[str, int], Path] = {}
    for root, manifest in zip(roots, manifests):
        for entry in manifest["shards"]:
            for seed in entry.get("traj_seeds", []):
                key = (entry["split"], int(seed))
                if key in owner and owner[key] != root:
                    raise ValueError(f"{entry['split']} trajectory seed {seed} is in both {owner[key]} and {root}; "
                                     "merging would duplicate its frames (generate the second folder with another "
                                     "--seed)")
                owner[key] = root
    by_split = {s: np.array(sorted(seed for sp, seed in owner if sp == s), dtype=np.int64) for s in SPLITS}
    check_disjoint_seeds(by_split)


def _place(src: Path, dst: Path) -> None:
    """Hard-link ``src`` to ``dst``; where links are impossible, copy it atomically (:func:`write_atomic`)."""
    try:
        os.link(src, dst)
    except OSError:
        with open(src, "rb") as fh:
            write_atomic(dst, lambda f: shutil.copyfileobj(fh, f))
