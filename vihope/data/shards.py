"""One shard = one ``.npz`` of per-sample arrays stacked on axis 0, written atomically, checksummed.

Required keys (``N`` samples; ``S``, ``Pd``, ``Pt`` from the :class:`~vihope.preprocess.PreprocessConfig`):

============== ================ ===================================================
key            shape / dtype    meaning
============== ================ ===================================================
rgb_crop       (N,S,S,3) uint8  :func:`vihope.preprocess.preprocess_frame` output
depth_points   (N,Pd,3) float32 masked depth cloud, camera frame (m), zero padded
depth_count    (N,) int32       valid rows of ``depth_points``
tactile_points (N,Pt,3) float32 tactile contact points, camera frame (m), padded
tactile_count  (N,) int32       valid rows of ``tactile_points``
crop_box       (N,4) int32      ``(u0, v0, u1, v1)`` of the crop in the image
K              (N,3,3) float32  intrinsics
pose           (N,7) float64    true ``T_cam_obj``: position (m) + wxyz quaternion
object_id      (N,) int32       index into the manifest's ``object_names``
occlusion      (N,) float32     occluded fraction of the object's silhouette, [0, 1]
n_tactile      (N,) int32       tactile contacts before subsampling
traj_seed      (N,) int64       seed of the trajectory the frame comes from
frame_index    (N,) int32       index of the frame in its trajectory
split          str              "train" | "val" | "test" (one per shard)
============== ================ ===================================================

Extra per-sample keys are stored and read back unchanged. The file also holds
``__format_version__`` and ``__checksum__`` (SHA-256 over every array's name, dtype, shape and
bytes): :func:`read_shard` recomputes it, so a truncated or corrupted file raises ``ValueError``.
"""

from __future__ import annotations

import hashlib
import io
import os
import zipfile
from pathlib import Path
from typing import BinaryIO, Callable, Mapping

import numpy as np

__all__ = ["SHARD_FORMAT_VERSION", "REQUIRED_KEYS", "SPLITS", "write_shard", "read_shard",
           "validate_shard_arrays", "file_sha256", "arrays_sha256", "temp_path_for", "fsync_dir"]

SHARD_FORMAT_VERSION = 1
SPLITS = ("train", "val", "test")

#: key -> (dtype, trailing shape; None = any size along that axis, checked for consistency elsewhere)
REQUIRED_KEYS: dict[str, tuple[np.dtype, tuple]] = {
    "rgb_crop": (np.dtype(np.uint8), (None, None, 3)),
    "depth_points": (np.dtype(np.float32), (None, 3)),
    "depth_count": (np.dtype(np.int32), ()),
    "tactile_points": (np.dtype(np.float32), (None, 3)),
    "tactile_count": (np.dtype(np.int32), ()),
    "crop_box": (np.dtype(np.int32), (4,)),
    "K": (np.dtype(np.float32), (3, 3)),
    "pose": (np.dtype(np.float64), (7,)),
    "object_id": (np.dtype(np.int32), ()),
    "occlusion": (np.dtype(np.float32), ()),
    "n_tactile": (np.dtype(np.int32), ()),
    "traj_seed": (np.dtype(np.int64), ()),
    "frame_index": (np.dtype(np.int32), ()),
}
_META_KEYS = ("__format_version__", "__checksum__", "split")


def temp_path_for(path: Path) -> Path:
    """Hidden temporary name in ``path``'s folder, tagged with this process id (never ``*.npz``)."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def write_atomic(path: str | os.PathLike, write: "Callable[[BinaryIO], None]") -> None:
    """Write a file so that readers see either nothing/the old file or the complete new one.

    ``write(f)`` fills a hidden temporary file in the same folder (binary mode); it is fsynced and
    renamed over ``path``, and the folder entry is flushed. A failure leaves no temporary behind.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path_for(path)
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    fsync_dir(path.parent)


def fsync_dir(folder: Path) -> None:
    """Flush a directory entry (after ``os.replace``) where the OS allows it."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def arrays_sha256(arrays: Mapping[str, np.ndarray]) -> str:
    """SHA-256 hex digest of named arrays: each name, dtype, shape and bytes, in name order."""
    h = hashlib.sha256()
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(key.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def validate_shard_arrays(arrays: Mapping[str, object]) -> tuple[dict[str, np.ndarray], str]:
    """Check keys, dtypes and shapes of a shard's arrays; returns ``(arrays cast to the dtypes, split)``.

    Raises:
        ValueError: a missing key, a bad split, inconsistent sample counts, or a bad shape.
    """
    missing = [k for k in (*REQUIRED_KEYS, "split") if k not in arrays]
    if missing:
        raise ValueError(f"shard arrays are missing keys {missing}; required: {sorted((*REQUIRED_KEYS, 'split'))} "
                         "(preprocess_frame output stacked on axis 0, plus K, pose, object_id, ...)")
    split = str(np.asarray(arrays["split"]).item()) if np.asarray(arrays["split"]).ndim == 0 else None
    if split not in SPLITS:
        raise ValueError(f"shard 'split' must be one of {SPLITS}, got {arrays['split']!r}")
    out: dict[str, np.ndarray] = {}
    n = None
    for key, value in arrays.items():
        if key == "split":
            continue
        if key.startswith("__"):
            raise ValueError(f"shard key {key!r} is reserved (keys starting with '__')")
        a = np.asarray(value)
        if key in REQUIRED_KEYS:
            dtype, trailing = REQUIRED_KEYS[key]
            if a.ndim != 1 + len(trailing) or any(t is not None and t != s for t, s in zip(trailing, a.shape[1:])):
                raise ValueError(f"shard array {key!r} must have shape (N, {', '.join('*' if t is None else str(t) for t in trailing)}) "
                                 f"with N samples on axis 0, got {a.shape}")
            if a.dtype != dtype:
                if not np.can_cast(a.dtype, dtype, casting="same_kind"):
                    raise ValueError(f"shard array {key!r} must have dtype {dtype}, got {a.dtype}")
                a = a.astype(dtype)
        if a.ndim == 0:
            raise ValueError(f"shard array {key!r} must have the samples on axis 0, got a scalar")
        if n is None:
            n = a.shape[0]
        elif a.shape[0] != n:
            raise ValueError(f"shard arrays must all have the same number of samples on axis 0: "
                             f"{key!r} has {a.shape[0]}, others have {n}")
        out[key] = a
    if not n:
        raise ValueError("a shard must hold at least one sample, got 0")
    for key in ("depth_count", "tactile_count"):
        cap = out[key.replace("count", "points")].shape[1]
        if np.any(out[key] < 0) or np.any(out[key] > cap):
            raise ValueError(f"shard {key!r} values must be in [0, {cap}], got range "
                             f"[{out[key].min()}, {out[key].max()}]")
    if np.any(out["object_id"] < 0):
        raise ValueError("shard 'object_id' must be >= 0 (index into the manifest's object_names)")
    return out, split


def write_shard(path: str | os.PathLike, arrays: Mapping[str, object]) -> None:
    """Write one shard atomically: a temporary file in the same folder, fsync, then ``os.replace``.

    Args:
        path: destination ``.npz`` path.
        arrays: the keys of the module docstring (``split`` as a str); extra per-sample keys allowed.
    A killed writer leaves at most a hidden ``.<name>.<pid>.tmp`` file, never a readable shard.
    """
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"shard path must end in .npz, got {path}")
    data, split = validate_shard_arrays(arrays)
    payload = dict(data)
    payload["split"] = np.array(split)
    payload["__format_version__"] = np.array(SHARD_FORMAT_VERSION, dtype=np.int64)
    payload["__checksum__"] = np.array(arrays_sha256({**data, "split": payload["split"]}))
    write_atomic(path, lambda f: np.savez_compressed(f, **payload))


def read_shard(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read and verify a shard written by :func:`write_shard`.

    Returns:
        the per-sample arrays, plus ``split`` as a Python ``str``.
    Raises:
        FileNotFoundError: no such file.
        ValueError: truncated/corrupted file, checksum mismatch, or another format version.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"shard {path} does not exist")
    try:
        with open(path, "rb") as f:
            raw = f.read()
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            loaded = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError) as e:
        raise ValueError(f"shard {path} is truncated or corrupted ({type(e).__name__}: {e}); delete it and "
                         "re-run the generator, which rewrites incomplete shards") from e
    for key in _META_KEYS:
        if key not in loaded:
            raise ValueError(f"shard {path} has no {key!r} entry: it was not written by vihope.data.write_shard")
    version = int(loaded.pop("__format_version__"))
    if version != SHARD_FORMAT_VERSION:
        raise ValueError(f"shard {path} has format version {version}, this code reads version "
                         f"{SHARD_FORMAT_VERSION}; regenerate the dataset with this version")
    stored = str(loaded.pop("__checksum__"))
    if arrays_sha256(loaded) != stored:
        raise ValueError(f"shard {path} failed its checksum (corrupted contents); delete it and re-run the generator")
    out: dict[str, np.ndarray] = dict(loaded)
    out["split"] = str(loaded["split"])  # type: ignore[assignment]
    return out
