"""``VisuoTactileDataset``: one split of a dataset folder, in memory, with complete-shape targets.

Loading reads every complete shard of the split (the manifest's list), keeps the chosen objects,
computes each sample's partial-cloud normalisation ``(mu^p, sigma^p)`` for the chosen modalities
(the same function the model uses), drops samples with fewer than ``MIN_POINTS`` usable points,
and caches the complete-shape voxels ``V^c`` bit-packed (4 KiB per sample at 32^3). A shard is
filtered as it is read and copied into arrays allocated once, so a split takes about 32 KiB a
sample in memory (at the default 1,024 depth and 256 tactile points and 64-pixel crops).
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from vihope.data.library import ObjectLibrary
from vihope.data.manifest import read_manifest
from vihope.data.shards import SPLITS, read_shard
from vihope.data.splits import check_disjoint_seeds, resolve_object_ids
from vihope.data.targets import complete_voxels
from vihope.models.inputs import partial_cloud
from vihope.preprocess import PreprocessConfig
from vihope.voxels import VoxelConfig

__all__ = ["VisuoTactileDataset", "TENSOR_KEYS", "check_outlier_radius", "outlier_radius_problem"]

#: Per-sample keys returned by :meth:`VisuoTactileDataset.batch` (plus ``complete_voxels`` with targets).
TENSOR_KEYS = ("rgb_crop", "depth_points", "depth_count", "tactile_points", "tactile_count", "crop_box", "K",
               "pose", "object_id", "occlusion", "n_tactile", "traj_seed", "frame_index", "mu", "sigma")
_CHUNK = 64


class VisuoTactileDataset(Dataset):
    """One split of a dataset folder as tensors.

    Args:
        root: dataset folder (``manifest.json``, ``objects.npz``, shards).
        split: "train" | "val" | "test".
        objects: names or ids to keep (held-out-object splits: train on some, test on others);
            None = all.
        use_depth, use_tactile: which modalities form the partial cloud (match the model's config).
        voxel: the occupancy grid of the targets.
        tactile_limit: keep at most this many tactile points per sample (a fixed random subset
            drawn with ``seed``; for the tactile-resolution study), None = all.
        seed: seed of that subset.
        compute_targets: cache ``V^c`` (turn off for pose-only evaluation).
        max_target_points: cap on the object samples used for ``V^c`` (None = all).
    """

    def __init__(self, root: str | os.PathLike, split: str, objects: Iterable[str | int] | None = None, *,
                 use_depth: bool = True, use_tactile: bool = True, voxel: VoxelConfig = VoxelConfig(),
                 tactile_limit: int | None = None, seed: int = 0, compute_targets: bool = True,
                 max_target_points: int | None = None) -> None:
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        if not (use_depth or use_tactile):
            raise ValueError("use_depth and use_tactile are both False: the partial cloud would be empty")
        if tactile_limit is not None and tactile_limit < 0:
            raise ValueError(f"tactile_limit must be >= 0 or None, got {tactile_limit}")
        self.root = Path(root)
        self.split = split
        self.manifest = read_manifest(self.root)
        self.object_names: list[str] = list(self.manifest["object_names"])
        self.preprocess_config = PreprocessConfig.from_dict(self.manifest["preprocess_config"])
        self.voxel = voxel
        self.use_depth, self.use_tactile = use_depth, use_tactile
        self.object_ids = resolve_object_ids(self.object_names, objects)
        self.library = ObjectLibrary.load(self.root, max_target_points)
        self._check_splits()
        self.data, self.n_loaded = self._load_shards(tactile_limit, seed)
        self.n_dropped = self.n_loaded - len(self)
        self._packed: np.ndarray | None = self._compute_targets() if compute_targets else None

    # ----------------------------------------------------------------- loading
    def _check_splits(self) -> None:
        seeds: dict[str, set[int]] = {s: set() for s in SPLITS}
        for e in self.manifest["shards"]:
            seeds[e["split"]].update(e.get("traj_seeds", []))
        check_disjoint_seeds({k: np.array(sorted(v), dtype=np.int64) for k, v in seeds.items()})

    def _load_shards(self, tactile_limit: int | None, seed: int) -> tuple[dict[str, torch.Tensor], int]:
        """Read the split's shards into arrays allocated once, keeping the chosen objects' usable samples.

        Each shard is normalised and filtered as it is read and copied into place, so loading holds the
        kept samples plus one shard (concatenating per-shard copies held about twice the split).

        Returns:
            the tensors (``TENSOR_KEYS``, ``mu`` ``(N, 3)``, ``sigma`` ``(N,)``) and the number of samples
            of the chosen objects before the usability filter.
        """
        keep_ids = set(self.object_ids)
        entries = [e for e in self.manifest["shards"]
                   if e["split"] == self.split and keep_ids.intersection(e.get("object_ids", keep_ids))]
        if not entries:
            raise ValueError(f"dataset {self.root} has no complete {self.split!r} shards for objects "
                             f"{[self.object_names[i] for i in self.object_ids]}; generate them first")
        uncounted = [e.get("file") for e in entries if not isinstance(e.get("count"), int)]
        if uncounted:
            raise ValueError(f"the manifest of {self.root} gives no sample count for shards {uncounted[:3]}: it was not "
                             "written by vihope-data; regenerate the dataset")
        capacity = sum(int(e["count"]) for e in entries)
        rng = None if tactile_limit is None else np.random.default_rng(seed)
        out: dict[str, np.ndarray] = {}
        n_loaded = n_kept = 0
        for entry in entries:
            rows = self._read_rows(entry)
            if rng is not None:
                _limit_tactile(rows, tactile_limit, rng)
            n_loaded += int(rows["object_id"].shape[0])
            if n_loaded > capacity:
                raise ValueError(f"the {self.split!r} shards of {self.root} hold more samples than the manifest's "
                                 f"counts (their sum is {capacity}; {n_loaded} read by {entry['file']}): the manifest "
                                 "does not describe these shards; regenerate the dataset")
            rows = self._usable_rows(rows)
            if not out:
                out = {k: np.empty((capacity,) + v.shape[1:], dtype=v.dtype) for k, v in rows.items()}
            m = int(rows["object_id"].shape[0])
            for key, value in rows.items():
                out[key][n_kept:n_kept + m] = value
            n_kept += m
        if n_kept == 0:
            raise ValueError(f"every {self.split!r} sample of {self.root} has fewer than the minimum number of "
                             "partial-cloud points for the chosen modalities")
        return {k: torch.from_numpy(v[:n_kept]) for k, v in out.items()}, n_loaded

    def _read_rows(self, entry: dict) -> dict[str, np.ndarray]:
        """The chosen objects' rows of one manifest entry's shard (``TENSOR_KEYS`` present in it)."""
        shard = read_shard(self.root / entry["file"])
        if shard["split"] != self.split:
            raise ValueError(f"shard {entry['file']} says split {shard['split']!r}, the manifest {self.split!r}")
        keep = np.isin(shard["object_id"], self.object_ids)
        return {key: shard[key][keep] for key in TENSOR_KEYS if key in shard}

    def _usable_rows(self, rows: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``rows`` with ``mu``/``sigma`` added, less the samples with too few partial-cloud points."""
        arrays = {k: torch.from_numpy(rows[k]) for k in ("depth_points", "depth_count", "tactile_points", "tactile_count")}
        cloud = partial_cloud(arrays, self.use_depth, self.use_tactile, self.voxel.outlier_radius)
        usable = cloud.usable.numpy()
        rows = {**rows, "mu": cloud.mu.numpy(), "sigma": cloud.sigma.numpy()}
        return rows if usable.all() else {k: v[usable] for k, v in rows.items()}

    def _compute_targets(self) -> np.ndarray:
        r = self.voxel.resolution
        packed = np.empty((len(self), (r ** 3 + 7) // 8), dtype=np.uint8)
        for s in range(0, len(self), _CHUNK):
            sl = slice(s, s + _CHUNK)
            v = complete_voxels(self.library, self.data["object_id"][sl], self.data["pose"][sl],
                                self.data["mu"][sl], self.data["sigma"][sl], self.voxel)
            packed[sl] = np.packbits(v.bool().reshape(v.shape[0], -1).numpy(), axis=1)
        return packed

    # ----------------------------------------------------------------- access
    def __len__(self) -> int:
        return int(self.data["object_id"].shape[0])

    def batch(self, indices: Sequence[int] | torch.Tensor | np.ndarray) -> dict[str, torch.Tensor]:
        """Vectorised samples ``indices`` as a dict of stacked tensors (``complete_voxels (B,R,R,R)`` bool)."""
        idx = torch.as_tensor(np.asarray(indices), dtype=torch.long)
        out = {k: v[idx] for k, v in self.data.items()}
        if self._packed is not None:
            r = self.voxel.resolution
            bits = np.unpackbits(self._packed[idx.numpy()], axis=1, count=r ** 3)
            out["complete_voxels"] = torch.from_numpy(bits.astype(bool)).reshape(-1, r, r, r)
        return out

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if not -len(self) <= int(i) < len(self):
            raise IndexError(f"index {i} out of range for a dataset of {len(self)} samples")
        return {k: v[0] for k, v in self.batch([int(i) % len(self)]).items()}

    def evenly_spaced(self, n: int | None) -> "VisuoTactileDataset":
        """A view of ``n`` samples spread evenly over the split (None or ``n >= len``: the whole split).

        A split's samples are ordered by object, so its first ``n`` can hold a few objects only;
        these ``n`` cover every object in proportion (validation during training uses them).
        """
        if n is None or n >= len(self):
            return self
        if n < 1:
            raise ValueError(f"n must be >= 1 or None, got {n}")
        idx = np.floor(np.arange(n) * (len(self) / n)).astype(np.int64)
        view = copy.copy(self)
        view.data = {k: v[torch.from_numpy(idx)] for k, v in self.data.items()}
        view._packed = None if self._packed is None else self._packed[idx]
        return view

    @property
    def has_targets(self) -> bool:
        """Whether ``complete_voxels`` are cached."""
        return self._packed is not None


def _longest_object(dataset: VisuoTactileDataset) -> tuple[str, float]:
    """The name and diameter (m) of the longest object that ``dataset``'s samples show."""
    ids = np.asarray(dataset.object_ids, dtype=np.int64)
    diameters = dataset.library.diameters()[ids]
    worst = int(np.argmax(diameters))
    return dataset.object_names[ids[worst]], float(diameters[worst])


def _radius_problem(dataset: VisuoTactileDataset, radius: float) -> tuple[str, float] | None:
    """:func:`outlier_radius_problem`'s text and the longest object's diameter (m), or ``None``."""
    if radius <= 0:
        return None
    name, size = _longest_object(dataset)
    if size <= radius:
        return None
    return (f"object {name!r} of {dataset.root} is {size:.3f} m across, more than the partial cloud's outlier "
            f"radius {radius} m (VoxelConfig.outlier_radius): depth points of the object itself would be left "
            "out"), size


def outlier_radius_problem(dataset: VisuoTactileDataset, radius: float) -> str | None:
    """What is wrong with ``radius`` (m), the partial cloud's outlier gate (``VoxelConfig.outlier_radius``),
    for ``dataset``: the text names its longest object when that is longer than the radius (its own depth
    points could then lie farther than that from their median and be left out); ``None`` when every
    object fits or ``radius <= 0`` (no gate)."""
    found = _radius_problem(dataset, radius)
    return None if found is None else found[0]


def check_outlier_radius(dataset: VisuoTactileDataset, radius: float) -> None:
    """Raise ``ValueError`` when :func:`outlier_radius_problem` finds one, naming the training flag's value
    that fixes it (1.2 times the longest object, rounded up to the centimetre)."""
    found = _radius_problem(dataset, radius)
    if found is not None:
        problem, size = found
        raise ValueError(f"{problem}. Train with --outlier-radius {np.ceil(size * 120) / 100:.2f} "
                         "(or 0 to keep every point)")


def _limit_tactile(arrays: dict[str, np.ndarray], limit: int, rng: np.random.Generator) -> None:
    """Keep a random subset of at most ``limit`` tactile points per sample (in place)."""
    pts, cnt = arrays["tactile_points"], arrays["tactile_count"]
    for i in np.flatnonzero(cnt > limit):
        keep = np.sort(rng.choice(int(cnt[i]), size=limit, replace=False))
        row = np.zeros_like(pts[i])
        row[:limit] = pts[i][keep]
        pts[i] = row
    arrays["tactile_count"] = np.minimum(cnt, limit).astype(np.int32)
