"""A dataset folder: ``manifest.json`` + ``objects.npz`` + shards, written resumably.

``manifest.json``::

    {"format_version": 1,
     "object_names": [...],                 # object_id = index
     "symmetries": [Symmetry.to_dict(), ...],
     "preprocess_config": {...},            # PreprocessConfig.to_dict()
     "generator_config": {...},             # whatever the generator needs to reproduce the data
     "shards": [{"file": "train_00000.npz", "split": "train", "count": 500, "sha256": "...",
                 "object_ids": [0, 3], "traj_seeds": [0, 1, 2]}, ...]}

Only shards listed in the manifest are complete: :class:`DatasetWriter` writes a shard atomically
first and lists it second (under a file lock, manifest replaced atomically), so a killed
generator leaves either nothing, a hidden temp file, or an unlisted shard that the next run rewrites.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from pathlib import Path
from typing import Iterator, Mapping, Sequence

import numpy as np

from vihope.data.shards import (file_sha256, validate_shard_arrays, write_atomic,
                                write_shard)
from vihope.preprocess import PreprocessConfig
from vihope.symmetry import Symmetry

__all__ = ["MANIFEST_FORMAT_VERSION", "MANIFEST_NAME", "OBJECTS_NAME", "DatasetWriter", "read_manifest",
           "write_objects", "read_objects", "write_json_atomic", "shard_file_name", "shard_is_intact"]

MANIFEST_FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
OBJECTS_NAME = "objects.npz"
_LOCK_NAME = ".manifest.lock"


def shard_file_name(split: str, index: int) -> str:
    """Conventional shard file name, e.g. ``train_00012.npz``."""
    return f"{split}_{int(index):05d}.npz"


def shard_is_intact(root: str | os.PathLike, entry: Mapping) -> bool:
    """True when the shard of manifest ``entry`` exists under ``root`` and its bytes match the entry's checksum."""
    path = Path(root) / entry["file"]
    return path.is_file() and file_sha256(path) == entry["sha256"]


def write_json_atomic(path: Path, obj: object) -> None:
    """Write JSON to ``path`` via a temporary file + fsync + ``os.replace``."""
    write_atomic(path, lambda f: f.write(json.dumps(obj, indent=1).encode()))


def read_manifest(root: str | os.PathLike) -> dict:
    """Parse and check ``<root>/manifest.json``.

    Raises:
        FileNotFoundError: no manifest in ``root``.
        ValueError: unreadable JSON or another format version.
    """
    path = Path(root) / MANIFEST_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no dataset manifest at {path}; generate a dataset first "
                                f"(vihope-data generate --out {root})")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"dataset manifest {path} is not valid JSON ({e})") from e
    version = manifest.get("format_version")
    if version != MANIFEST_FORMAT_VERSION:
        raise ValueError(f"dataset manifest {path} has format_version {version!r}, this code reads "
                         f"{MANIFEST_FORMAT_VERSION}; regenerate the dataset")
    for key in ("object_names", "symmetries", "preprocess_config", "shards"):
        if key not in manifest:
            raise ValueError(f"dataset manifest {path} lacks the {key!r} field")
    return manifest


def write_objects(path: str | os.PathLike, object_names: Sequence[str], samples: Sequence[object]) -> None:
    """Write ``objects.npz``: per object id, surface/interior/model points (object frame, m).

    Args:
        samples: one object per name with attributes ``surface_points (Ns,3)``,
            ``interior_points (Ni,3)`` and ``model_points (M,3)`` (e.g. ``vihope_env`` ObjectSamples),
            and optionally ``label_axis`` (3,): the object-frame normal of its label side (the side
            whose colour tells a near-symmetric object's faces apart; None where it has none),
            the target of :mod:`vihope.models.label_side`.
    """
    if len(samples) != len(object_names):
        raise ValueError(f"need one samples object per object name: {len(object_names)} names, {len(samples)} samples")
    arrays: dict[str, np.ndarray] = {"object_names": np.array(list(object_names))}
    for i, s in enumerate(samples):
        for attr in ("surface_points", "interior_points", "model_points"):
            a = np.asarray(getattr(s, attr), dtype=np.float32)
            if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] == 0:
                raise ValueError(f"{object_names[i]}: {attr} must have shape (N>0, 3), got {a.shape}")
            arrays[f"{attr}_{i}"] = a
        axis = getattr(s, "label_axis", None)
        if axis is not None:
            arrays[f"label_axis_{i}"] = _unit_label_axis(object_names[i], axis)
    write_atomic(path, lambda f: np.savez_compressed(f, **arrays))


def _unit_label_axis(name: str, axis: object) -> np.ndarray:
    a = np.asarray(axis, dtype=np.float64)
    norm = float(np.linalg.norm(a)) if a.shape == (3,) and np.all(np.isfinite(a)) else 0.0
    if norm < 1e-9:
        raise ValueError(f"{name}: label_axis must be a finite non-zero (3,) vector or None, got {axis!r}")
    return (a / norm).astype(np.float32)


def read_objects(path: str | os.PathLike) -> tuple[list[str], list[dict[str, np.ndarray]]]:
    """Inverse of :func:`write_objects`: ``(names, [{surface_points, interior_points, model_points,
    label_axis}])``; ``label_axis`` is ``(3,)`` or None (not written, or a folder older than it)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"object library {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            names = [str(n) for n in z["object_names"]]
            objs = [{**{a: z[f"{a}_{i}"] for a in ("surface_points", "interior_points", "model_points")},
                     "label_axis": z[f"label_axis_{i}"] if f"label_axis_{i}" in z.files else None}
                    for i in range(len(names))]
    except Exception as e:  # zip/npz errors come in many types
        raise ValueError(f"object library {path} is truncated or corrupted ({type(e).__name__}: {e})") from e
    return names, objs


class DatasetWriter:
    """Writes a dataset folder shard by shard; safe to resume after a kill.

    Example::

        w = DatasetWriter(root, names, symmetries, samples, generator_config, PreprocessConfig())
        for split, k in jobs:
            name = shard_file_name(split, k)
            if w.is_complete(name):
                continue                      # resumed run: already done
            w.write_shard(name, arrays)       # arrays include split=... (see vihope.data.shards)

    Opening a folder that already has a manifest checks that object names, preprocess config and
    generator config are the same (else ``ValueError``), and keeps its shards. Several processes
    may write shards of one folder at once (the manifest update holds an ``flock``).
    """

    def __init__(self, root: str | os.PathLike, object_names: Sequence[str],
                 symmetries: Sequence[Symmetry | Mapping], object_samples: Sequence[object] | None,
                 generator_config: Mapping, preprocess_config: PreprocessConfig = PreprocessConfig()) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        syms = [s.to_dict() if isinstance(s, Symmetry) else Symmetry.from_dict(dict(s)).to_dict() for s in symmetries]
        if len(syms) != len(object_names):
            raise ValueError(f"need one symmetry per object: {len(object_names)} names, {len(syms)} symmetries")
        self.preprocess_config = preprocess_config
        header = {"format_version": MANIFEST_FORMAT_VERSION, "object_names": list(object_names),
                  "symmetries": syms, "preprocess_config": preprocess_config.to_dict(),
                  "generator_config": json.loads(json.dumps(dict(generator_config)))}
        with self._locked():
            if (self.root / MANIFEST_NAME).exists():
                manifest = read_manifest(self.root)
                for key in ("object_names", "symmetries", "preprocess_config", "generator_config"):
                    if manifest.get(key) != header[key]:
                        raise ValueError(f"dataset folder {self.root} was written with another {key} "
                                         f"({manifest.get(key)!r}, now {header[key]!r}); use a new --out "
                                         "folder or the same settings to resume")
            else:
                write_json_atomic(self.root / MANIFEST_NAME, {**header, "shards": []})
        if not (self.root / OBJECTS_NAME).exists():
            if object_samples is None:
                raise ValueError(f"{self.root / OBJECTS_NAME} does not exist yet: pass object_samples")
            write_objects(self.root / OBJECTS_NAME, object_names, object_samples)
        self._n_objects = len(object_names)

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        with open(self.root / _LOCK_NAME, "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)

    def complete_shards(self) -> list[dict]:
        """Manifest entries of the shards written so far."""
        return list(read_manifest(self.root)["shards"])

    def is_complete(self, shard_file: str, verify: bool = True) -> bool:
        """True when ``shard_file`` is listed in the manifest and (``verify``) its bytes match the checksum."""
        for entry in self.complete_shards():
            if entry["file"] == shard_file:
                return shard_is_intact(self.root, entry) if verify else (self.root / shard_file).is_file()
        return False

    def write_shard(self, shard_file: str, arrays: Mapping[str, object]) -> dict:
        """Write ``<root>/<shard_file>`` atomically, then list it in the manifest; returns the entry.

        A shard of the same name already listed is replaced (its entry too), so re-running never
        duplicates samples.
        """
        if Path(shard_file).name != shard_file or not shard_file.endswith(".npz"):
            raise ValueError(f"shard_file must be a bare file name ending in .npz, got {shard_file!r}")
        data, split = validate_shard_arrays(arrays)
        pc = self.preprocess_config
        expect = {"rgb_crop": (pc.crop_size, pc.crop_size, 3), "depth_points": (pc.max_depth_points, 3),
                  "tactile_points": (pc.max_tactile_points, 3)}
        for key, shape in expect.items():
            if data[key].shape[1:] != shape:
                raise ValueError(f"shard array {key!r} has per-sample shape {data[key].shape[1:]}, but the "
                                 f"dataset's PreprocessConfig gives {shape}; preprocess with the same config")
        if np.any(data["object_id"] >= self._n_objects):
            raise ValueError(f"object_id must be < {self._n_objects} (number of objects), got {data['object_id'].max()}")
        path = self.root / shard_file
        write_shard(path, {**data, "split": split})
        entry = {"file": shard_file, "split": split, "count": int(data["object_id"].shape[0]),
                 "sha256": file_sha256(path), "object_ids": sorted({int(i) for i in data["object_id"]}),
                 "traj_seeds": sorted({int(i) for i in data["traj_seed"]})}
        with self._locked():
            manifest = read_manifest(self.root)
            manifest["shards"] = [e for e in manifest["shards"] if e["file"] != shard_file] + [entry]
            write_json_atomic(self.root / MANIFEST_NAME, manifest)
        return entry

    def remove_stale_temp_files(self) -> list[Path]:
        """Delete temp files left by writer processes that are no longer alive; returns what was removed."""
        removed = []
        for p in self.root.glob(".*.tmp"):
            try:
                pid = int(p.name.rsplit(".", 2)[-2])
            except (ValueError, IndexError):
                continue
            if pid != os.getpid() and _pid_alive(pid):
                continue
            p.unlink(missing_ok=True)
            removed.append(p)
        return removed


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
